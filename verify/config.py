"""Configuration of a verification run: shield parameters, uncertainty bounds and the grid's extent.

A configuration file is JSON (``.json``) or TOML (``.toml``), the one shield configuration format of every
command (:mod:`cavshield.shield.config`, which reads it): its top-level keys are the fields of
:class:`cavshield.shield.params.ShieldParams` (``min_headway``, ``brake_ego``, ...), the uncertainty bounds
(``perception_position_error`` [m], ``perception_speed_error`` [m/s], ``v2v_max_age`` [s], read into the
fields ``position_error``, ``speed_error``, ``message_age`` of :class:`cavshield.shield.uncertainty.UncertaintyBounds`:
:data:`cavshield.shield.config.BOUND_KEYS`), ``preset = "paper" | "realistic"`` (start from a shipped preset) and an optional ``grid``
table with the fields of :class:`GridSpec` (only ``verify`` reads it). Every key is optional (defaults: the
shield's defaults, no uncertainty, the default grid). An unknown key or a bad value raises
``ValueError`` naming the key and the file. ``--config`` also takes a preset name. Example (TOML)::

    min_headway = 18.5        # [m]
    brake_ego = 6.0           # [m/s^2]
    perception_position_error = 0.5   # [m]
    [grid]
    n_speed = 101

Side conditions: the shield's own (:meth:`ShieldParams.side_condition_violations`) plus those of this
module (:func:`side_condition_violations`). A configuration that violates one is refused with an error
naming it, unless it sets ``allow_unsound = true`` -- which exists only for planted-bug runs, whose
proofs part then fails.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from typing import Any

from cavshield.shield.config import BOUND_KEYS as BOUND_KEYS  # re-exported: the file keys of the bounds
from cavshield.shield.config import PRESETS, ShieldConfig, read_config_file, shield_config_from_mapping
from cavshield.shield.params import MAX_ACTUATION_DELAY, ShieldParams
from cavshield.shield.uncertainty import UncertaintyBounds

#: Offsets [m] added to each boundary gap of the grid (see :class:`GridSpec.boundary_offsets`).
DEFAULT_BOUNDARY_OFFSETS = (-1e-3, -1e-6, 0.0, 1e-9, 1e-6, 1e-4, 1e-2, 1e-1)


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """Extent and resolution of the exhaustive grid (defaults give >= 10^7 longitudinal points).

    Longitudinal axes: ego speed and neighbour speed on ``n_speed`` uniform values in ``[0, speed_max]``;
    gap on ``n_gap`` uniform values in ``[0, gap_max]`` plus, for every speed pair, each boundary gap
    (the invariant's and the acceptance boundaries of the shield's formula) shifted by each of
    ``boundary_offsets`` -- uniform gaps almost never land within 10^-6 m of a boundary, where float
    round-off decides. Lane-change axes (ego speed, source leader, target leader and target follower
    gap/speed) use the coarser ``lc_*`` resolutions.
    """

    speed_max: float = 40.0  # [m/s]
    """Largest ego / neighbour speed on the grid (40 m/s = 89.5 mph)."""
    n_speed: int = 213
    """Number of uniform speed values (213^2 x 224 gaps = 1.02 x 10^7 points)."""
    gap_max: float = 200.0  # [m]
    """Largest uniform gap (beyond the invariant boundary at speed_max for brake_ego = 6: 151.8 m)."""
    n_gap: int = 200
    """Number of uniform gap values."""
    boundary_offsets: tuple[float, ...] = DEFAULT_BOUNDARY_OFFSETS  # [m]
    """Offsets added to each boundary gap."""
    switch_fractions: tuple[float, ...] = (0.25, 0.5, 0.75)
    """Fractions of the control period at which a bang-bang neighbour switches between its corners."""
    substeps: int = 20
    """Number of equally spaced instants inside a control period at which the headway is checked."""
    chunk_points: int = 32768
    """Grid points per work unit (memory per unit stays well below 2 GiB)."""
    lc_n_speed: int = 7
    """Lane-change grid: values of each speed axis (ego, source leader, target leader, target follower)."""
    lc_n_gap: int = 7
    """Lane-change grid: values of each gap axis (source leader, target leader, target follower), plus
    "absent" (7^4 x 8^3 = 1.2 x 10^6 lane-change points)."""
    lc_gap_max: float = 120.0  # [m]
    """Lane-change grid: largest gap."""
    delays: tuple[float, ...] = (0.1, 0.3, 0.5)  # [s]
    """Actuation delays δ of the delay grid (:mod:`cavshield.verify.delay_grid`); empty: no delay grid."""
    delay_fraction: float = 0.25
    """Delay grid resolution: this fraction of ``n_speed`` and ``n_gap`` (at least 2 values each)."""
    lc_plan_samples: int = 64
    """Lane-change grid with ``shield.lane_change_plans``: grid points per chunk and desired acceleration, drawn
    (seeded by the chunk) among those where the fixed-profile rule refuses CL and a plan can pass step 0, that
    the planner plans; every accepted plan is checked step by step
    (:func:`cavshield.verify.lane_grid.plan_margins`). 0: none."""

    def __post_init__(self) -> None:
        for name in ("speed_max", "gap_max", "lc_gap_max"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"grid.{name} must be a finite number > 0, got {value!r}")
        for name in ("n_speed", "n_gap", "substeps", "chunk_points", "lc_n_speed", "lc_n_gap"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"grid.{name} must be an integer >= 1, got {value!r}")
        if (
            isinstance(self.lc_plan_samples, bool)
            or not isinstance(self.lc_plan_samples, int)
            or self.lc_plan_samples < 0
        ):
            raise ValueError(f"grid.lc_plan_samples must be an integer >= 0, got {self.lc_plan_samples!r}")
        for name in ("n_speed", "n_gap", "lc_n_speed", "lc_n_gap"):
            if getattr(self, name) < 2:
                raise ValueError(f"grid.{name} must be >= 2, got {getattr(self, name)!r}")
        for name in ("boundary_offsets", "switch_fractions"):
            values = getattr(self, name)
            if not isinstance(values, tuple) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values
            ):
                raise ValueError(f"grid.{name} must be a list of finite numbers, got {values!r}")
        if not isinstance(self.delays, tuple) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= MAX_ACTUATION_DELAY
            for v in self.delays
        ):
            raise ValueError(
                f"grid.delays must be a list of delays in [0, {MAX_ACTUATION_DELAY}] s, got {self.delays!r}"
            )
        fraction = self.delay_fraction
        if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
            raise ValueError(f"grid.delay_fraction must be a number in (0, 1], got {fraction!r}")
        if not all(0 < f < 1 for f in self.switch_fractions):
            raise ValueError(f"grid.switch_fractions must lie in (0, 1), got {self.switch_fractions!r}")


#: The ``--quick`` grid (about 1.5 x 10^5 longitudinal points).
QUICK_GRID = GridSpec(n_speed=41, n_gap=60, substeps=10, lc_n_speed=5, lc_n_gap=5)


@dataclasses.dataclass(frozen=True)
class VerifyConfig:
    """Everything a verification run checks: the shield's parameters, the uncertainty bounds, the grid."""

    shield: ShieldParams = ShieldParams()
    bounds: UncertaintyBounds = UncertaintyBounds()
    grid: GridSpec = GridSpec()

    def to_dict(self) -> dict[str, Any]:
        """Flat JSON-serialisable form, the same shape as a configuration file."""
        out: dict[str, Any] = self.shield_config.to_dict()
        grid = dataclasses.asdict(self.grid)
        out["grid"] = {k: list(v) if isinstance(v, tuple) else v for k, v in grid.items()}
        return out

    @property
    def shield_config(self) -> ShieldConfig:
        """The shield configuration (parameters and bounds) without the grid: what the other commands use."""
        return ShieldConfig(shield=self.shield, bounds=self.bounds)


_GRID_KEYS = tuple(f.name for f in dataclasses.fields(GridSpec))


def side_condition_violations(config: VerifyConfig) -> list[str]:
    """Every side condition of the shield's proof that ``config`` breaks, as readable sentences.

    The shield's own (:meth:`ShieldParams.side_condition_violations`: b_ego <= b_other,
    b_normal <= b_ego, response_time >= control_period) and the one the lane-change model needs as
    well: lane_change_duration >= control_period (a lane change lasts at least one period).
    """
    params = config.shield
    violations = list(params.side_condition_violations())
    if params.lane_change_duration < params.control_period:
        violations.append(
            f"lane_change_duration ({params.lane_change_duration}) < control_period ({params.control_period})"
        )
    return violations


def config_from_mapping(data: Mapping[str, Any], source: str = "config") -> VerifyConfig:
    """Build a :class:`VerifyConfig` from a parsed configuration file; errors name the key and ``source``."""
    shield_config, extra = shield_config_from_mapping(data, source, tables=("grid",))
    shield, bounds = shield_config.shield, shield_config.bounds
    grid_kwargs: dict[str, Any] = {}
    if "grid" in extra:
        value = extra["grid"]
        if not isinstance(value, Mapping):
            raise ValueError(f"{source}: key 'grid' must be a table/object, got {value!r}")
        for grid_key, grid_value in value.items():
            if grid_key not in _GRID_KEYS:
                raise ValueError(f"{source}: unknown key 'grid.{grid_key}' (known: {', '.join(_GRID_KEYS)})")
            grid_kwargs[grid_key] = tuple(grid_value) if isinstance(grid_value, list) else grid_value
    try:
        grid = GridSpec(**grid_kwargs)
    except (ValueError, TypeError) as error:
        raise ValueError(f"{source}: key {error}") from None
    config = VerifyConfig(shield=shield, bounds=bounds, grid=grid)
    extra = [v for v in side_condition_violations(config) if v not in shield.side_condition_violations()]
    if extra and not shield.allow_unsound:
        raise ValueError(f"{source}: side condition violated: " + "; ".join(extra))
    return config


def load_config(path: str | os.PathLike[str] | None) -> VerifyConfig:
    """Read a JSON or TOML configuration file, or a preset by name (``paper``, ``realistic``; ``None``: the defaults)."""
    if path is None:
        return VerifyConfig()
    if isinstance(path, str) and path in PRESETS:
        return config_from_mapping({"preset": path}, source=f"preset {path!r}")
    path = os.fspath(path)
    return config_from_mapping(read_config_file(path, "--config"), source=path)


@dataclasses.dataclass(frozen=True)
class CampaignTraffic:
    """The traffic of a campaign episode (the cut-in and the sensitivity campaigns): a short ring, half CAVs,
    scripted adversarial HDVs."""

    n_vehicles: int = 18
    """Vehicles on the ring."""
    cav_ratio: float = 0.5
    """CAVs / all vehicles."""
    density: float = 0.45  # [vehicles / 10 m]
    """Traffic density (ring length 10 N / ρ = 400 m, 6 vehicles per lane)."""
    n_lanes: int = 3
    """Lanes."""
    steps: int = 200
    """Control steps per episode (20 s at ε = 0.1 s)."""
    n_adversaries: int = 4
    """Scripted adversarial HDVs per episode."""
