"""The merge variants of the frontier on scenarios with obstacles: upper bounds on what knowing the obstacles is
worth to the rule policies (:mod:`cavshield.planner.frontier`).

Every baseline of ``cavshield evaluate`` is wrapped in :class:`cavshield.planner.baselines.ForcedMerge`: the
immediate follower of an obstacle it knows of (own sight or received reports) within ``MERGE_HORIZON`` = 300 m
leaves the lane. The variants change what that rule knows and how far it looks, everything else equal:

* (a) ``sensed`` knowledge (the environment's, the baselines' own) at other horizons than 300 m;
* (b) ``omniscient`` knowledge: every obstacle within the horizon, hidden or not;
* reach ``lane``: every CAV with the obstacle within the horizon in its lane leaves, whatever vehicles lie
  between (with sensed knowledge: the obstacles it has seen or received reports of), not only the obstacle's
  immediate follower;
* (c) speed-gain with no forced merge at all (what the merge rule itself is worth).

The rules' other inputs stay as they are (MOBIL and gap acceptance read the ground-truth state, MOBIL with its
own mandatory change within 300 m; speed-gain reads the CAV's observation); the refusal to enter a lane
blocked by its leader there reads the ground truth in every variant (``forced_merge``'s ``refuse``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

#: Evaluation set-up of a scenario with obstacles: the obstacle cells of the learning criteria
#: (:func:`cavshield.reproduce.grids.learning_artefact`: all CAVs, V2V on with shared vision, 16 envs).
OBSTACLE_SETUP = {"cav_ratio": 1.0, "num_envs": 16, "v2v": "on"}
#: Evaluation set-up of a scenario without obstacles (the freeway's figures of this benchmark).
FREEWAY_SETUP = {"cav_ratio": 0.6, "num_envs": 8, "v2v": None}
#: Rules that :func:`merge_grid` wraps, and the merge horizons [m] it gives them by default.
MERGE_RULES = ("speed-gain", "idm-mobil", "idm-gap")
MERGE_HORIZONS = (150.0, 300.0, 600.0)  # [m]
#: Reaches of the forced merge (:class:`cavshield.planner.baselines.ForcedMerge` ``reach``) in the merge variants.
MERGE_REACHES = ("leader", "lane")


def has_obstacles(scenario: str | None) -> bool:
    """Whether the registered ``scenario`` (None: the freeway) places stationary obstacles (more state slots
    than moving vehicles); ``ValueError`` naming ``--scenario`` for an unknown name."""
    from cavshield.env.scenarios import registry

    if scenario is None:
        return False
    try:
        config = registry.make_config(scenario)
    except ValueError as error:
        raise ValueError(f"--scenario: {error}") from None
    return registry.n_slots(config) > config.n_vehicles


def merge_variant_name(rule: str, knowledge: str | None, horizon: float | None, reach: str = "leader") -> str:
    """The table name of a merge variant (``knowledge`` None: no forced merge; ``reach`` of ForcedMerge).

    >>> merge_variant_name("speed-gain", "omniscient", 600.0)
    'speed-gain, merge omniscient 600 m'
    >>> merge_variant_name("idm-gap", "sensed", 300.0, "lane")
    'idm-gap, merge sensed 300 m, whole lane'
    >>> merge_variant_name("speed-gain", None, None)
    'speed-gain, no forced merge'
    """
    if knowledge is None:
        return f"{rule}, no forced merge"
    return f"{rule}, merge {knowledge} {horizon:g} m" + (", whole lane" if reach == "lane" else "")


def merge_grid(
    steps: int = 60,
    rules: Sequence[str] = MERGE_RULES,
    horizons: Sequence[float] = MERGE_HORIZONS,
    reaches: Sequence[str] = MERGE_REACHES,
) -> list[tuple[str, Callable[[int, int], Any]]]:
    """``(name, factory(n_agents, n_lanes))`` of the merge variants (module docstring) of ``rules`` (names of
    :data:`cavshield.planner.baselines.BASELINES`) for episodes of ``steps`` decisions: each rule with
    :class:`cavshield.planner.baselines.ForcedMerge` at every horizon of ``horizons`` [m] and every reach of
    ``reaches``, with ``sensed`` and with ``omniscient`` knowledge, except the sensed leader-reach one at
    ``MERGE_HORIZON``, which is the baseline itself; and speed-gain (when in ``rules``) with no forced merge."""
    from cavshield.env.scenarios.obstacles import MERGE_HORIZON
    from cavshield.planner.baselines import BASELINES, ForcedMerge, bare_baseline

    unknown = [r for r in rules if r not in BASELINES]
    if unknown:
        raise ValueError(f"--merge-rules: unknown rule(s) {unknown}, one of {sorted(BASELINES)}")
    bad = [h for h in horizons if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0)]
    if bad:
        raise ValueError(f"--merge-horizons: every horizon must be a finite number > 0 [m], got {bad}")
    if not reaches or any(r not in ForcedMerge.REACH for r in reaches):
        raise ValueError(f"--merge-reach: one or more of {ForcedMerge.REACH}, got {list(reaches)}")

    def bare(rule: str, n_agents: int, n_lanes: int):
        return bare_baseline(rule, n_agents, n_lanes, steps)

    def wrapped(rule: str, knowledge: str, horizon: float, reach: str):
        def build(n_agents: int, n_lanes: int):
            policy = ForcedMerge(bare(rule, n_agents, n_lanes), n_agents, horizon, knowledge, reach)
            policy.name = merge_variant_name(rule, knowledge, horizon, reach)
            return policy

        return build

    grid = []
    for rule in rules:
        for reach in reaches:
            for knowledge in ForcedMerge.KNOWLEDGE:
                for horizon in horizons:
                    if (reach, knowledge, float(horizon)) == ("leader", "sensed", MERGE_HORIZON):
                        continue  # the baseline itself (the reference point of the table)
                    name = merge_variant_name(rule, knowledge, horizon, reach)
                    grid.append((name, wrapped(rule, knowledge, float(horizon), reach)))
        if rule == "speed-gain":
            grid.append((merge_variant_name(rule, None, None), lambda n, k, rule=rule: bare(rule, n, k)))
    return grid
