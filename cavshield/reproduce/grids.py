"""The artefacts of ``cavshield reproduce`` as grids of cells, for each preset.

An :class:`Artefact` is one table or figure of the paper: its cells, each with the coordinates the report
reads it by (``{"rho": 0.6, "policy": "maddpg", "seed": 1}``). Cells shared by several artefacts (the
training runs behind the density figure, the unsafe-action table, the headway trace and the reward curves)
are the same cell, so they run once.

Presets (:data:`PRESETS`) fix the sizes; the grid's shape is the same for all of them:

* ``quick``: tiny cells through the same code (CI: the report's structure and the safety invariants);
* ``standard``: four of the paper's densities (light, medium, the paper's 0.6, saturated), 3 seeds, short
  training runs: the shapes with error bars in about an hour and a half on 2 cores;
* ``full``: the paper's grid at our default training length, 5 seeds: meant for a cluster.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from cavshield.reproduce import paper
from cavshield.reproduce.cells import EvalCell, HeadwayCell, PerceptionCell, SimulateCell, TrainCell

#: Rule baselines of the density figure (``cavshield.planner.baselines``): the paper's IDM + gap acceptance,
#: and IDM + MOBIL, the speed-gain rule and keep-lane beside it.
DENSITY_BASELINES = ("idm-gap", "idm-mobil", "speed-gain", "keep-lane")
#: ρ of the standard preset's density figure [vehicles / 10 m]: the ends, the paper's headway density and a light one.
STANDARD_DENSITIES = (0.1, 0.3, paper.HEADWAY_DENSITY, 0.9)
#: Algorithms trained (``cavshield train --algo``).
ALGORITHMS = ("safe-ac", "maddpg")
#: The paper's CAV ratios, k/30 CAVs of 30 vehicles (Table "tbl:mixed_setting"), exact fractions.
RATIOS = tuple(k / paper.RATIO_TABLE_VEHICLES for k in range(0, paper.RATIO_TABLE_VEHICLES + 1, 5))


@dataclasses.dataclass(frozen=True)
class Preset:
    """Sizes of every artefact's cells; validated in ``__post_init__``."""

    name: str
    """``quick``, ``standard`` or ``full``."""
    ratio_density: float  # [vehicles / 10 m]
    """ρ of the ratio table (the paper does not state it)."""
    ratio_episodes: int
    """Episodes per ratio (the sweep's standard errors are over them)."""
    ratio_steps: int
    """Control steps of 0.1 s per ratio-table episode."""
    densities: tuple[float, ...]
    """ρ of the density figure and the unsafe-action table."""
    seeds: tuple[int, ...]
    """Training seeds per (algorithm, ρ) (the trained cells' standard errors are over them)."""
    train_episodes: int
    """Training episodes per run."""
    train_steps: int
    """Decisions (1 s) per training episode (and per evaluation episode of a trained policy)."""
    train_envs: int
    """Environments per training run."""
    eval_episodes: int
    """Evaluation episodes per cell."""
    eval_envs: int
    """Environments stepped together in an evaluation."""
    headway_steps: int
    """Decision periods of the headway trace."""
    headway_density: float = paper.HEADWAY_DENSITY  # [vehicles / 10 m]
    """ρ of the headway trace and of the reward curves (the paper's 0.6)."""
    train_overrides: tuple[tuple[str, Any], ...] = ()
    """Further ``Args`` fields of every training run (sorted pairs)."""
    perception: PerceptionCell | None = None
    """The perception benchmark cell, or None to skip it (it trains its models: 20+ minutes)."""
    cav_ratio: float = paper.DENSITY_FIGURE_CAV_RATIO
    """CAV ratio of the trained cells and of the density figure."""
    learning_train_episodes: int = 12
    """Training episodes of the obstacle-corner policies of the learning criteria (with and without the shared
    features in the observation)."""
    learning_eval_episodes: int = 256
    """Paired evaluation scenarios of each obstacle-corner policy in the learning criteria."""
    learning_eval_envs: int = 16
    """Environments stepped together in those evaluations."""

    def __post_init__(self) -> None:
        for name in ("ratio_episodes", "ratio_steps", "train_episodes", "train_steps", "train_envs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"Preset.{name} must be an int >= 1, got {value!r}")
        for name in ("eval_episodes", "eval_envs", "headway_steps", "learning_train_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"Preset.{name} must be an int >= 1, got {value!r}")
        for name in ("learning_eval_episodes", "learning_eval_envs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"Preset.{name} must be an int >= 1, got {value!r}")
        if not self.densities or not self.seeds:
            raise ValueError("Preset.densities and Preset.seeds must be non-empty")
        if self.headway_density not in self.densities:
            raise ValueError(f"Preset.headway_density {self.headway_density} must be one of Preset.densities")


#: Training fields of the quick preset: a network and buffer small enough to train in seconds, no validation.
_QUICK_TRAINING = (
    ("batch_size", 16),
    ("buffer_size", 2000),
    ("burn_in", 2),
    ("eval_every", 0),
    ("hidden_size", 16),
    ("learning_starts", 5),
    ("save_buffer", False),
    ("sequence_length", 6),
)

#: The presets of ``cavshield reproduce --quick / --standard / --full``.
PRESETS: dict[str, Preset] = {
    "quick": Preset(
        name="quick",
        ratio_density=0.6,
        ratio_episodes=2,
        ratio_steps=100,
        densities=(0.3, 0.6),
        seeds=(1, 2),
        train_episodes=3,
        train_steps=10,
        train_envs=2,
        eval_episodes=2,
        eval_envs=2,
        headway_steps=10,
        train_overrides=_QUICK_TRAINING,
        learning_train_episodes=3,
        learning_eval_episodes=2,
        learning_eval_envs=2,
    ),
    "standard": Preset(
        name="standard",
        ratio_density=0.6,
        ratio_episodes=8,
        ratio_steps=1200,
        densities=STANDARD_DENSITIES,
        seeds=(1, 2, 3),
        train_episodes=20,
        train_steps=60,
        train_envs=8,
        eval_episodes=32,
        eval_envs=8,
        headway_steps=60,
        train_overrides=(("eval_episodes", 32), ("eval_every", 10), ("save_buffer", False)),
        perception=PerceptionCell(heldout=200, repeats=30),
    ),
    "full": Preset(
        name="full",
        ratio_density=0.6,
        ratio_episodes=16,
        ratio_steps=3000,
        densities=paper.DENSITY_FIGURE_RHO,
        seeds=(1, 2, 3, 4, 5),
        train_episodes=60,
        train_steps=60,
        train_envs=16,
        eval_episodes=96,
        eval_envs=16,
        headway_steps=60,
        train_overrides=(("save_buffer", False),),
        perception=PerceptionCell(heldout=200, repeats=30),
        learning_train_episodes=20,
        learning_eval_episodes=512,
    ),
}


@dataclasses.dataclass(frozen=True)
class Entry:
    """One cell of an artefact and its coordinates."""

    coords: dict[str, Any]
    cell: Any


@dataclasses.dataclass(frozen=True)
class Artefact:
    """One table or figure: its cells, or why it is not available in this build / preset."""

    name: str
    """Key (file names of its data and plot)."""
    title: str
    """Heading in REPORT.md."""
    entries: tuple[Entry, ...]
    """Its cells; empty when ``unavailable``."""
    unavailable: str | None = None
    """Why the artefact is not produced (None: it is)."""


def train_cell(preset: Preset, algo: str, density: float, seed: int) -> TrainCell:
    """The training run of (algorithm, ρ, seed) in ``preset``."""
    return TrainCell(
        algo=algo,
        density=density,
        seed=seed,
        episodes=preset.train_episodes,
        steps=preset.train_steps,
        num_envs=preset.train_envs,
        cav_ratio=preset.cav_ratio,
        overrides=tuple(sorted(preset.train_overrides)),
    )


def obstacle_scenario_status() -> str | None:
    """None when this build can run the obstacle-corner artefact, else the reason it cannot.

    It needs the scenario registry (``cavshield.env.scenarios.registry`` with ``"obstacle-corner"`` in
    ``SCENARIOS``) and ``cavshield.planner.evaluate.EvalConfig`` fields ``scenario`` and ``v2v`` (shared vision
    on / off)."""
    try:
        registry = importlib.import_module("cavshield.env.scenarios.registry")
    except ImportError:
        return "scenario obstacle-corner not in this build (no scenario registry cavshield.env.scenarios.registry)"
    if "obstacle-corner" not in getattr(registry, "SCENARIOS", {}):
        return "scenario obstacle-corner not in this build (not in cavshield.env.scenarios.registry.SCENARIOS)"
    from cavshield.planner.evaluate import EvalConfig

    missing = [f for f in ("scenario", "v2v") if f not in {x.name for x in dataclasses.fields(EvalConfig)}]
    if missing:
        return f"scenario obstacle-corner is registered, but EvalConfig has no field {', '.join(missing)}"
    return None


def build_artefacts(preset: Preset) -> list[Artefact]:
    """Every artefact of ``preset`` (module docstring)."""
    p = preset
    ratio = Artefact(
        "ratio",
        "Average velocity and comfort vs CAV ratio (Table 'tbl:mixed_setting')",
        tuple(
            Entry(
                {"ratio": r},
                SimulateCell(cav_ratio=r, density=p.ratio_density, episodes=p.ratio_episodes, steps=p.ratio_steps),
            )
            for r in RATIOS
        ),
    )
    trained = {(a, d, s): train_cell(p, a, d, s) for a in ALGORITHMS for d in p.densities for s in p.seeds}

    def evaluation(policy, density: float) -> EvalCell:
        return EvalCell(
            policy=policy,
            density=density,
            episodes=p.eval_episodes,
            steps=p.train_steps,
            num_envs=p.eval_envs,
            cav_ratio=p.cav_ratio,
        )

    density_entries = [
        Entry({"rho": d, "policy": a, "seed": s}, evaluation(cell, d)) for (a, d, s), cell in trained.items()
    ]
    density_entries += [
        Entry({"rho": d, "policy": b}, evaluation(b, d)) for d in p.densities for b in DENSITY_BASELINES
    ]
    density = Artefact(
        "density",
        f"Traffic flow and comfort vs density at CAV ratio {p.cav_ratio:g} (Fig. 'idm')",
        tuple(density_entries),
    )
    unsafe = Artefact(
        "unsafe",
        "Unsafe actions executed vs density (Table 'tbl:number_feedback')",
        tuple(Entry({"rho": d, "policy": a, "seed": s}, cell) for (a, d, s), cell in trained.items()),
    )
    headway = Artefact(
        "headway",
        f"Minimum headway, first decision periods at rho = {p.headway_density:g} (Fig. 'headway')",
        tuple(
            Entry(
                {"policy": a, "seed": s},
                HeadwayCell(trained[(a, p.headway_density, s)], p.headway_density, p.headway_steps),
            )
            for a in ALGORITHMS
            for s in p.seeds
        ),
    )
    reward = Artefact(
        "reward",
        f"Episode reward during training at rho = {p.headway_density:g} (Fig. 'reward_result')",
        tuple(Entry({"policy": a, "seed": s}, trained[(a, p.headway_density, s)]) for a in ALGORITHMS for s in p.seeds),
    )
    reason = obstacle_scenario_status()
    if reason is None:
        policies: list[Any] = [trained[("safe-ac", p.densities[0], s)] for s in p.seeds] + ["speed-gain"]
        obstacle_entries = tuple(
            Entry(
                {
                    "sharing": share,
                    "policy": pol if isinstance(pol, str) else "safe-ac",
                    "seed": getattr(pol, "seed", None),
                },
                dataclasses.replace(  # all CAVs, as the paper's scenario (its Fig. 'obstacle')
                    evaluation(pol, p.densities[0]), scenario="obstacle-corner", sharing=share, cav_ratio=1.0
                ),
            )
            for share in (False, True)
            for pol in policies
        )
        obstacle = Artefact(
            "obstacle", "Obstacle at corner, with and without sharing (Fig. 'lanechanging_corner')", obstacle_entries
        )
    else:
        obstacle = Artefact(
            "obstacle", "Obstacle at corner (Fig. 'lanechanging_corner')", (), f"not available: {reason}"
        )
    if p.perception is not None:
        perception = Artefact(
            "perception", "Shared vision: accuracy / AP and speed (Table 'vision_result')", (Entry({}, p.perception),)
        )
    else:
        perception = Artefact(
            "perception",
            "Shared vision: accuracy / AP and speed (Table 'vision_result')",
            (),
            f"skipped in --{p.name}: the perception bench trains its three models first (20+ minutes); "
            "run --standard or --full, or `python -m cavshield.perception.bench`",
        )
    learning = learning_artefact(p, trained, evaluation) if reason is None else None
    if learning is None:
        learning = Artefact("learning", "Learning what the rules cannot: the criteria", (), f"not available: {reason}")
    return [ratio, density, unsafe, headway, reward, obstacle, learning, perception]


def learning_artefact(preset: Preset, trained: dict, evaluation) -> Artefact:
    """The cells of the learning criteria (:mod:`cavshield.reproduce.learning`): the freeway density figure's
    safe-ac and rule evaluations at ρ = 0.3 and 0.6 (the same cells, run once), the reward curves at the headway
    density, and policies trained on obstacle-corner with the stalled car placed at random per episode
    (``OBSTACLE_SCENARIO``; all CAVs, V2V on) with and without the shared features in their observation,
    evaluated beside the rules on ``learning_eval_episodes`` paired scenarios."""
    from cavshield.reproduce.learning import FREEWAY_DENSITIES, LEARNING_RULES, OBSTACLE_DENSITY, OBSTACLE_SCENARIO

    p = preset
    entries = []
    for rho in (r for r in FREEWAY_DENSITIES if r in p.densities):
        entries += [
            Entry(
                {"world": "freeway", "rho": rho, "policy": "safe-ac", "seed": s},
                evaluation(trained[("safe-ac", rho, s)], rho),
            )
            for s in p.seeds
        ]
        entries += [Entry({"world": "freeway", "rho": rho, "policy": b}, evaluation(b, rho)) for b in LEARNING_RULES]
    entries += [
        Entry({"curve": f"freeway ρ = {p.headway_density:g}", "seed": s}, trained[("safe-ac", p.headway_density, s)])
        for s in p.seeds
    ]
    obstacle_eval = dict(
        density=OBSTACLE_DENSITY,
        episodes=p.learning_eval_episodes,
        steps=p.train_steps,
        num_envs=p.learning_eval_envs,
        cav_ratio=1.0,
        scenario=OBSTACLE_SCENARIO,
        sharing=True,
    )
    for share in (True, False):
        overrides = dict(p.train_overrides) | {"scenario": OBSTACLE_SCENARIO, "v2v": "on", "share_vision": share}
        for s in p.seeds:
            cell = TrainCell(
                algo="safe-ac",
                density=OBSTACLE_DENSITY,
                seed=s,
                episodes=p.learning_train_episodes,
                steps=p.train_steps,
                num_envs=p.train_envs,
                cav_ratio=1.0,
                overrides=tuple(sorted(overrides.items())),
            )
            if share:
                entries.append(Entry({"curve": OBSTACLE_SCENARIO, "seed": s}, cell))
            policy = "safe-ac" if share else "safe-ac without shared features"
            entries.append(
                Entry({"world": "obstacle", "policy": policy, "seed": s}, EvalCell(policy=cell, **obstacle_eval))
            )
    entries += [Entry({"world": "obstacle", "policy": b}, EvalCell(policy=b, **obstacle_eval)) for b in LEARNING_RULES]
    return Artefact("learning", "Learning what the rules cannot: the criteria", tuple(entries))


def all_cells(artefacts: list[Artefact]) -> list[Any]:
    """Every distinct cell of the artefacts and their dependencies, each once, dependencies first."""
    from cavshield.reproduce.cells import cell_hash, dependencies

    seen: dict[str, Any] = {}

    def visit(cell: Any) -> None:
        for dep in dependencies(cell):
            visit(dep)
        seen.setdefault(cell_hash(cell), cell)

    for artefact in artefacts:
        for entry in artefact.entries:
            visit(entry.cell)
    return list(seen.values())
