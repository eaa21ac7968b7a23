"""The scenario registry: name → (validated config dataclass, initial-state sampler, description).

Every command and API that builds traffic takes a scenario name from here (``cavshield simulate /
train / evaluate --scenario``, :class:`cavshield.env.agents.batched.BatchedEnv` and the PettingZoo env's
``scenario=``, the verification run's ``EpisodeSpec.scenario``); ``cavshield simulate
--list-scenarios`` prints :func:`describe`.

=================  =================================================================================
``freeway``        :mod:`cavshield.env.scenarios.freeway` (unchanged: the same seed gives the same
                   states as ``freeway.initial_state``)
``lane-drop``      :mod:`cavshield.env.scenarios.lane_drop`: a work zone closes a lane over 200 m
``trucks``         :mod:`cavshield.env.scenarios.trucks`: 30 % of the HDVs are slow 12–16 m trucks
``obstacle-corner`` :mod:`cavshield.env.scenarios.obstacle_corner`: a stalled car just past a bend
``obstacle-corner-random`` the same with the car's lane, bend and offset drawn per episode
                   (:class:`cavshield.env.scenarios.obstacle_corner.RandomObstacleCornerConfig`)
=================  =================================================================================

Every config has the common fields ``n_vehicles``, ``cav_ratio``, ``density``, ``n_lanes``,
``lane_width`` and ``shield`` and the properties ``road_length``, ``road``, ``n_cav``; :func:`n_slots`
gives the state's slot count (moving vehicles + obstacles).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from cavshield.env.scenarios import freeway, lane_drop, obstacle_corner, traffic, trucks
from cavshield.env.state import TrafficState

#: Fields every scenario config has, carried over when one scenario's config is rebuilt as another's.
COMMON_FIELDS = ("n_vehicles", "cav_ratio", "density", "n_lanes", "lane_width", "shield")


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One registered scenario."""

    name: str
    """Registry key (``--scenario`` value)."""
    config_type: type
    """Its frozen, validated config dataclass."""
    sampler: Callable[[Any, int, np.random.Generator], TrafficState]
    """``sampler(config, batch_size, rng) -> TrafficState`` of its initial states."""
    description: str
    """One sentence: what it is for."""
    geometry: Callable[[Any], str]
    """``geometry(config)``: one line of geometry with the config's numbers."""


def _freeway_geometry(config: freeway.FreewayConfig) -> str:
    return (
        f"straight ring {config.road_length:.0f} m, {config.n_lanes} lanes x {config.lane_width:g} m, "
        f"no obstacles; desired speeds {config.desired_speed.low:g}-{config.desired_speed.high:g} m/s"
    )


SCENARIOS: dict[str, Scenario] = {
    scenario.name: scenario
    for scenario in (
        Scenario(
            "freeway",
            freeway.FreewayConfig,
            freeway.initial_state,
            "multi-lane ring at density rho, every vehicle visible within 100 m; nothing is ever hidden",
            _freeway_geometry,
        ),
        Scenario(
            "lane-drop",
            lane_drop.LaneDropConfig,
            traffic.sample_traffic,
            "work zone: one lane is closed over a stretch, its traffic must merge before the end",
            lane_drop.LaneDropConfig.geometry,
        ),
        Scenario(
            "trucks",
            trucks.TrucksConfig,
            traffic.sample_traffic,
            "a share of the HDVs are slow, long trucks: overtaking them is what lane choice buys",
            trucks.TrucksConfig.geometry,
        ),
        Scenario(
            "obstacle-corner",
            obstacle_corner.ObstacleCornerConfig,
            obstacle_corner.sample_obstacle_corner,
            "stadium loop with a stalled vehicle in one lane just past a bend (the paper's obstacle-at-corner)",
            obstacle_corner.ObstacleCornerConfig.geometry,
        ),
        Scenario(
            "obstacle-corner-random",
            obstacle_corner.RandomObstacleCornerConfig,
            obstacle_corner.sample_obstacle_corner,
            "obstacle-corner with the stalled vehicle's lane, bend and offset drawn per episode: only what is "
            "seen or shared tells where it is",
            obstacle_corner.ObstacleCornerConfig.geometry,
        ),
    )
}


def scenario_names() -> list[str]:
    """Registered names, in registration order."""
    return list(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The registered scenario ``name``; ``ValueError`` listing the valid names otherwise."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}: one of {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


def scenario_of(config: Any) -> Scenario:
    """The registered scenario whose config type ``config`` is; ``ValueError`` otherwise."""
    for scenario in SCENARIOS.values():
        if type(config) is scenario.config_type:
            return scenario
    raise ValueError(
        f"not a registered scenario config: {type(config).__name__} (one of "
        + ", ".join(s.config_type.__name__ for s in SCENARIOS.values())
        + ")"
    )


def make_config(name: str, **fields: Any) -> Any:
    """The config of scenario ``name`` with ``fields`` (its other fields at their defaults).

    Raises ``ValueError`` for an unknown name, an unknown field or an invalid value.
    """
    scenario = get_scenario(name)
    known = {f.name for f in dataclasses.fields(scenario.config_type)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ValueError(f"scenario {name!r} has no field(s) {', '.join(unknown)}")
    return scenario.config_type(**fields)


def convert(config: Any, name: str) -> Any:
    """The config of scenario ``name`` with the :data:`COMMON_FIELDS` of ``config`` (any registered config)."""
    scenario_of(config)
    return make_config(name, **{field: getattr(config, field) for field in COMMON_FIELDS})


def initial_state(config: Any, batch_size: int, rng: np.random.Generator) -> TrafficState:
    """``batch_size`` initial states of the scenario that ``config`` belongs to."""
    return scenario_of(config).sampler(config, batch_size, rng)


def n_slots(config: Any) -> int:
    """Vehicle slots of the scenario's states: moving vehicles + obstacles."""
    scenario_of(config)
    return int(getattr(config, "n_slots", config.n_vehicles))


def describe(config_fields: dict[str, Any] | None = None) -> str:
    """The table of ``--list-scenarios``: name, description and geometry of the default (or given) config."""
    lines = []
    for scenario in SCENARIOS.values():
        try:
            config = scenario.config_type(**(config_fields or {}))
            geometry = scenario.geometry(config)
        except ValueError as error:  # e.g. a density the scenario cannot place
            geometry = f"(not valid with these settings: {error})"
        lines.append(f"{scenario.name}\n    {scenario.description}\n    geometry: {geometry}")
    return "\n".join(lines)
