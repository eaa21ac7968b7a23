"""One shield configuration for every command: the file format ``cavshield verify`` reads, and named presets.

A configuration file is JSON (``.json``) or TOML (``.toml``). Its top-level keys are the fields of
:class:`cavshield.shield.params.ShieldParams` (``min_headway``, ``brake_ego``, ..., the switches
``use_declared_brake`` and ``allow_unsound`` as booleans), the uncertainty bounds (:data:`BOUND_KEYS`:
``perception_position_error`` [m], ``perception_speed_error`` [m/s], ``v2v_max_age`` [s], ``own_speed_error`` [m/s], ``own_position_error`` [m],
the fields of
:class:`cavshield.shield.uncertainty.UncertaintyBounds`), and ``preset = "paper" | "realistic"``: start from
that preset, the file's other keys override it. Tables of other readers (``grid`` of ``cavshield verify``)
are handed back to them untouched. Every key is optional; an unknown key or a bad value raises
``ValueError`` naming the key and the file.

Presets (:data:`PRESETS`, shipped as ``cavshield/shield/presets/<name>.toml``):

* ``paper``: today's defaults (b_ego = b_other = 6 m/s², Han et al., AAAI-23 as reproduced here);
* ``realistic``: human / unknown leaders brake up to b_other = 9 m/s² (8-9 m/s² is a passenger car's
  emergency braking on a dry road), b_ego = 6; a CAV leader's fresh declared bound replaces b_other
  (Lemma L11). Actuation delay and own-state error stay 0 in both presets (one change at a time); a file
  sets ``actuation_delay`` [s] (Lemma L14) and ``own_speed_error`` [m/s], ``own_position_error`` [m]
  (Lemma L15).

Every command takes the same specification (``--shield-config PATH|paper|realistic``,
:func:`load_shield_config`): verify a configuration, then simulate, train and evaluate with exactly it.

>>> load_shield_config("realistic").shield.brake_other
9.0
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

import tomllib

from cavshield.shield.params import BOOL_FIELDS, ShieldParams
from cavshield.shield.uncertainty import UncertaintyBounds

#: Names of the shipped presets.
PRESETS = ("paper", "realistic")
#: Configuration-file key -> field of :class:`cavshield.shield.uncertainty.UncertaintyBounds`.
BOUND_KEYS = {
    "perception_position_error": "position_error",
    "perception_speed_error": "speed_error",
    "v2v_max_age": "message_age",
    "own_speed_error": "own_speed_error",
    "own_position_error": "own_position_error",
}
#: ShieldParams fields, in order (every one is a file key).
SHIELD_KEYS = tuple(f.name for f in dataclasses.fields(ShieldParams))


@dataclasses.dataclass(frozen=True)
class ShieldConfig:
    """A shield configuration: the shield's parameters and the uncertainty bounds of its inputs."""

    shield: ShieldParams = ShieldParams()
    """Parameters of the shield (and of the proofs' side conditions)."""
    bounds: UncertaintyBounds = UncertaintyBounds()
    """Perception error bounds and V2V age of the neighbours' information."""

    def to_dict(self) -> dict[str, Any]:
        """Flat JSON-serialisable form, the same keys as a configuration file (stored in run directories)."""
        out: dict[str, Any] = dataclasses.asdict(self.shield)
        out.update({key: getattr(self.bounds, field) for key, field in BOUND_KEYS.items()})
        return out

    def differences(self, other: ShieldConfig) -> list[str]:
        """``"key: mine != theirs"`` for every key where the two configurations differ (empty: equal)."""
        mine, theirs = self.to_dict(), other.to_dict()
        return [f"{k}: {mine[k]!r} != {theirs[k]!r}" for k in mine if mine[k] != theirs[k]]


def preset_mapping(name: str) -> dict[str, Any]:
    """The parsed preset file ``presets/<name>.toml`` (its own ``preset`` key resolved)."""
    if name not in PRESETS:
        raise ValueError(f"unknown shield configuration preset {name!r} (known: {', '.join(PRESETS)})")
    text = importlib.resources.files("cavshield.shield").joinpath("presets", f"{name}.toml").read_text("utf-8")
    data = tomllib.loads(text)
    base = data.pop("preset", None)
    if base is not None:
        if base == name:
            raise ValueError(f"preset {name!r} names itself as its preset")
        data = preset_mapping(base) | data
    return data


def shield_config_from_mapping(
    data: Mapping[str, Any], source: str = "config", tables: Sequence[str] = ()
) -> tuple[ShieldConfig, dict[str, Any]]:
    """Build a :class:`ShieldConfig` from a parsed configuration; errors name the key and ``source``.

    Args:
        data: the parsed file (module docstring).
        source: the file's name, for the errors.
        tables: keys of other readers' tables (e.g. ``("grid",)``), returned untouched.

    Returns:
        ``(config, extra)``: ``extra`` maps each present key of ``tables`` to its value.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: the configuration must be a table/object, got {type(data).__name__}")
    data = dict(data)
    preset = data.pop("preset", None)
    if preset is not None:
        if not isinstance(preset, str) or preset not in PRESETS:
            raise ValueError(f"{source}: key 'preset' must be one of {', '.join(PRESETS)}, got {preset!r}")
        data = preset_mapping(preset) | data
    shield_kwargs: dict[str, Any] = {}
    bound_kwargs: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    for key, value in data.items():
        if key in SHIELD_KEYS:
            if key in BOOL_FIELDS:
                if not isinstance(value, bool):
                    raise ValueError(f"{source}: key {key!r} must be true or false, got {value!r}")
                shield_kwargs[key] = value
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{source}: key {key!r} must be a number, got {value!r}")
            shield_kwargs[key] = float(value)
        elif key in BOUND_KEYS:
            try:  # validated one by one so that the error names the file's key
                UncertaintyBounds(**{BOUND_KEYS[key]: value})
            except ValueError as error:
                raise ValueError(f"{source}: key {key!r}: {error}") from None
            bound_kwargs[BOUND_KEYS[key]] = value
        elif key in tables:
            extra[key] = value
        else:
            known = ", ".join(SHIELD_KEYS + tuple(BOUND_KEYS) + ("preset",) + tuple(tables))
            raise ValueError(f"{source}: unknown key {key!r} (known: {known})")
    try:
        shield = ShieldParams(**shield_kwargs)
    except ValueError as error:
        raise ValueError(f"{source}: {error}") from None
    return ShieldConfig(shield=shield, bounds=UncertaintyBounds(**bound_kwargs)), extra


def read_config_file(path: str | os.PathLike[str], flag: str = "--config") -> dict[str, Any]:
    """Parse a ``.json`` / ``.toml`` configuration file; errors name ``flag`` and the path."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"{flag}: no such file: {path}")
    with open(path, "rb") as handle:
        raw = handle.read()
    try:
        if path.endswith(".toml"):
            return tomllib.loads(raw.decode("utf-8"))
        if path.endswith(".json"):
            return json.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{flag}: {path}: not valid {path.rsplit('.', 1)[-1].upper()}: {error}") from None
    raise ValueError(f"{flag}: {path}: expected a .json or .toml file")


def load_shield_config(spec: str | os.PathLike[str] | None, flag: str = "--shield-config") -> ShieldConfig:
    """The configuration named by ``spec``: a preset name (:data:`PRESETS`), a ``.json`` / ``.toml`` file,
    or None (the ``paper`` defaults, :class:`ShieldParams()`). Tables of other readers (``grid``) are
    ignored, so a ``cavshield verify`` file drives every command as it is."""
    if spec is None:
        return ShieldConfig()
    if isinstance(spec, str) and spec in PRESETS:
        config, _ = shield_config_from_mapping({"preset": spec}, source=f"preset {spec!r}")
        return config
    config, _ = shield_config_from_mapping(read_config_file(spec, flag), source=os.fspath(spec), tables=("grid",))
    return config
