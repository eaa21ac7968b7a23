"""Cells of the reproduction grid: frozen configurations, their hashes, and the pure functions that run them.

A cell is one run of our library — a simulation sweep cell, a training run, an evaluation, a headway trace,
the perception benchmark — described completely by a frozen dataclass. Its identity is
:func:`cell_hash`, the SHA-256 of its canonical JSON (kind, :data:`CELL_FORMAT` and every field, nested
cells included), so any field change gives a new hash and an unchanged cell is found again in the cache.

:func:`run_cell` runs one cell and returns a JSON-ready dict. A cell that needs another's result (an
evaluation of a trained policy) names that cell in a field and receives its result in ``deps``; a trained
policy travels inside the training cell's result (its actor weights, base64), so an evaluation runs on any
machine of a cluster, not only where the training ran.

===============  ====================================================================================
``simulate``     :func:`cavshield.env.sweep.run_sweep` for one (controller, CAV ratio, ρ): rule CAVs
                 (cooperative longitudinal law, MOBIL proposals through the shield Φ), per-episode metrics
``train``        :func:`cavshield.planner.train_maddpg.main` in ``<workdir>/runs/<hash>``: per-episode
                 training log (return, unsafe actions, collisions, minimum headway), the summary, the policy
``evaluate``     :func:`cavshield.planner.evaluate.evaluate` of a baseline or of a ``train`` cell's policy
``headway``      one environment stepped by a trained policy: minimum CAV headway of every decision period
``perception``   ``python -m cavshield.perception.bench --json`` in ``<workdir>/perception`` (trains the models)
===============  ====================================================================================
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import io
import json
import math
from pathlib import Path
from typing import Any, ClassVar

#: Bumped when a runner's output changes for the same configuration (invalidates every cached cell).
CELL_FORMAT = "cavshield-reproduce-cell-v1"

JSONScalar = str | int | float | bool | None


def _check_int(cls: str, name: str, value: Any, least: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ValueError(f"{cls}.{name} must be an int >= {least}, got {value!r}")


def _check_unit(cls: str, name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{cls}.{name} must be a number in [0, 1], got {value!r}")


def _as_floats(cell: Any, *names: str) -> None:
    """Store the real-valued fields ``names`` of a frozen cell as floats (one value, one hash)."""
    for name in names:
        object.__setattr__(cell, name, float(getattr(cell, name)))


def _check_density(cls: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{cls}.density must be a finite number > 0 [vehicles / 10 m], got {value!r}")


@dataclasses.dataclass(frozen=True)
class SimulateCell:
    """One (controller, CAV ratio, ρ) cell of :mod:`cavshield.env.sweep` (rule CAVs, no learning)."""

    kind: ClassVar[str] = "simulate"
    cav_ratio: float
    """CAV fraction in [0, 1]."""
    density: float  # [vehicles / 10 m]
    """Traffic density ρ."""
    episodes: int
    """Episodes (the sweep's batch; standard errors are over them)."""
    steps: int
    """Control steps of 0.1 s per episode."""
    seed: int = 0
    """Episode e starts from ``default_rng(seed + e)``."""
    controller: str = "cooperative"
    """CAV longitudinal controller (``cavshield.env.sweep.CONTROLLERS``)."""
    cav_lanes: str = "mobil"
    """CAV lane policy (``cavshield.env.sweep.CAV_LANE_POLICIES``)."""
    n_vehicles: int = 30
    """Vehicles on the ring."""

    def __post_init__(self) -> None:
        _check_unit("SimulateCell", "cav_ratio", self.cav_ratio)
        _check_density("SimulateCell", self.density)
        _as_floats(self, "cav_ratio", "density")
        for name, least in (("episodes", 1), ("steps", 1), ("seed", 0), ("n_vehicles", 1)):
            _check_int("SimulateCell", name, getattr(self, name), least)

    def label(self) -> str:
        """Short human-readable name."""
        return f"simulate {self.controller} ratio={self.cav_ratio:.3g} rho={self.density:g}"


@dataclasses.dataclass(frozen=True)
class TrainCell:
    """One training run of ``cavshield train`` (``Args`` fields; everything not listed keeps ``Args``' default)."""

    kind: ClassVar[str] = "train"
    algo: str
    """``safe-ac`` or ``maddpg`` (``cavshield.planner.args_checks.ALGORITHMS``)."""
    density: float  # [vehicles / 10 m]
    """Traffic density ρ."""
    seed: int
    """Training seed."""
    episodes: int
    """Training episodes."""
    steps: int
    """Decision steps (1 s) per episode."""
    num_envs: int
    """Environments stepped together."""
    cav_ratio: float = 0.6
    """CAV fraction."""
    n_vehicles: int = 30
    """Vehicles per environment."""
    overrides: tuple[tuple[str, JSONScalar], ...] = ()
    """Further ``Args`` fields as sorted ``(name, value)`` pairs (e.g. ``("hidden_size", 16)``)."""

    def __post_init__(self) -> None:
        if self.algo not in ("safe-ac", "maddpg"):
            raise ValueError(f"TrainCell.algo must be 'safe-ac' or 'maddpg', got {self.algo!r}")
        _check_density("TrainCell", self.density)
        _check_unit("TrainCell", "cav_ratio", self.cav_ratio)
        _as_floats(self, "cav_ratio", "density")
        for name, least in (("seed", 0), ("episodes", 1), ("steps", 1), ("num_envs", 1), ("n_vehicles", 1)):
            _check_int("TrainCell", name, getattr(self, name), least)
        if not isinstance(self.overrides, tuple) or any(
            not (isinstance(p, tuple) and len(p) == 2 and isinstance(p[0], str)) for p in self.overrides
        ):
            raise ValueError(f"TrainCell.overrides must be a tuple of (name, value) pairs, got {self.overrides!r}")
        if list(self.overrides) != sorted(self.overrides, key=lambda p: p[0]):
            raise ValueError("TrainCell.overrides must be sorted by name (one cell, one hash)")
        reserved = {"algo", "density", "seed", "episodes", "steps", "num_envs", "cav_ratio", "n_vehicles", "out"}
        reserved |= {"resume", "progress", "torch_threads", "decision_period"}  # the report counts 1 s periods
        for name, _ in self.overrides:
            if name in reserved:
                raise ValueError(f"TrainCell.overrides may not set {name!r} (a field of the cell or of the runner)")

    def label(self) -> str:
        """Short human-readable name."""
        return f"train {self.algo} rho={self.density:g} seed={self.seed}"

    def args(self, out: str):
        """The ``cavshield.planner.train_maddpg.Args`` of this cell, writing to ``out``."""
        from cavshield.planner.train_maddpg import Args

        return Args(
            algo=self.algo,
            density=float(self.density),
            seed=self.seed,
            episodes=self.episodes,
            steps=self.steps,
            num_envs=self.num_envs,
            cav_ratio=float(self.cav_ratio),
            n_vehicles=self.n_vehicles,
            out=out,
            progress=False,
            torch_threads=1,
            **dict(self.overrides),
        )


@dataclasses.dataclass(frozen=True)
class EvalCell:
    """One ``cavshield evaluate`` run: a baseline by name, or the policy of a :class:`TrainCell`."""

    kind: ClassVar[str] = "evaluate"
    policy: str | TrainCell
    """A baseline of ``cavshield.planner.baselines.BASELINES`` or the training cell whose policy is evaluated."""
    density: float  # [vehicles / 10 m]
    """Traffic density ρ."""
    episodes: int
    """Evaluation episodes."""
    steps: int
    """Decision steps per episode (a trained policy: its training ``steps``)."""
    num_envs: int
    """Environments stepped together."""
    cav_ratio: float = 0.6
    """CAV fraction."""
    seed: int = 12345
    """Scenario seed (the same for every policy: paired comparisons)."""
    scenario: str | None = None
    """Scenario name of the registry (None: the freeway); needs a build with ``cavshield.env.scenarios.registry``."""
    sharing: bool | None = None
    """With / without shared vision (``EvalConfig.v2v`` ``on`` / ``off``; None: no occlusion, the default)."""

    def __post_init__(self) -> None:
        if not isinstance(self.policy, (str, TrainCell)):
            raise ValueError(f"EvalCell.policy must be a baseline name or a TrainCell, got {self.policy!r}")
        _check_density("EvalCell", self.density)
        _check_unit("EvalCell", "cav_ratio", self.cav_ratio)
        _as_floats(self, "cav_ratio", "density")
        for name, least in (("episodes", 1), ("steps", 1), ("num_envs", 1), ("seed", 0)):
            _check_int("EvalCell", name, getattr(self, name), least)

    def label(self) -> str:
        """Short human-readable name."""
        who = self.policy if isinstance(self.policy, str) else f"{self.policy.algo}(seed {self.policy.seed})"
        extra = f" {self.scenario}" if self.scenario else ""
        extra += "" if self.sharing is None else f" sharing={'on' if self.sharing else 'off'}"
        return f"evaluate {who} rho={self.density:g}{extra}"

    def dependencies(self) -> tuple:
        """Cells whose results this one needs."""
        return (self.policy,) if isinstance(self.policy, TrainCell) else ()


@dataclasses.dataclass(frozen=True)
class HeadwayCell:
    """Minimum CAV headway of each decision period of one episode driven by a trained policy."""

    kind: ClassVar[str] = "headway"
    policy: TrainCell
    """The training cell whose policy drives (shielded for safe-ac, unshielded for maddpg, as trained)."""
    density: float  # [vehicles / 10 m]
    """Traffic density ρ."""
    steps: int
    """Decision periods traced."""
    seed: int = 12345
    """Scenario seed (the same for every policy)."""

    def __post_init__(self) -> None:
        if not isinstance(self.policy, TrainCell):
            raise ValueError(f"HeadwayCell.policy must be a TrainCell, got {self.policy!r}")
        _check_density("HeadwayCell", self.density)
        _as_floats(self, "density")
        _check_int("HeadwayCell", "steps", self.steps, 1)
        _check_int("HeadwayCell", "seed", self.seed, 0)

    def label(self) -> str:
        """Short human-readable name."""
        return f"headway {self.policy.algo}(seed {self.policy.seed}) rho={self.density:g}"

    def dependencies(self) -> tuple:
        """Cells whose results this one needs."""
        return (self.policy,)


@dataclasses.dataclass(frozen=True)
class PerceptionCell:
    """The perception benchmark (``cavshield.perception.bench``), which trains the four models first."""

    kind: ClassVar[str] = "perception"
    heldout: int = 200
    """Held-out frames evaluated."""
    repeats: int = 30
    """Timed runs per variant."""

    def __post_init__(self) -> None:
        _check_int("PerceptionCell", "heldout", self.heldout, 1)
        _check_int("PerceptionCell", "repeats", self.repeats, 1)

    def label(self) -> str:
        """Short human-readable name."""
        return f"perception bench heldout={self.heldout}"


Cell = SimulateCell | TrainCell | EvalCell | HeadwayCell | PerceptionCell
#: Cell classes by ``kind``.
CELL_TYPES: dict[str, type] = {c.kind: c for c in (SimulateCell, TrainCell, EvalCell, HeadwayCell, PerceptionCell)}


def canonical(cell: Any) -> Any:
    """JSON-ready canonical form of a cell: ``{"kind": ..., field: value, ...}``, nested cells likewise."""
    if dataclasses.is_dataclass(cell) and not isinstance(cell, type):
        out: dict[str, Any] = {"kind": type(cell).kind}
        for f in dataclasses.fields(cell):
            out[f.name] = canonical(getattr(cell, f.name))
        return out
    if isinstance(cell, (tuple, list)):
        return [canonical(x) for x in cell]
    return cell


def cell_hash(cell: Any) -> str:
    """SHA-256 (hex, 16 characters) of the cell's canonical JSON with :data:`CELL_FORMAT`.

    Real-valued fields are stored as floats by the cells' validation, so ``density=1`` and ``density=1.0``
    are one cell.

    >>> a = SimulateCell(cav_ratio=0.5, density=0.3, episodes=2, steps=10)
    >>> cell_hash(a) == cell_hash(SimulateCell(cav_ratio=0.5, density=0.3, episodes=2, steps=10))
    True
    >>> cell_hash(a) == cell_hash(dataclasses.replace(a, seed=1))
    False
    """
    text = json.dumps({"format": CELL_FORMAT, "cell": canonical(cell)}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


# ----- runners ---------------------------------------------------------------------------------------------------
def _finite(x: Any) -> Any:
    """Replace NaN / inf floats (not JSON) by None, recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def run_simulate(cell: SimulateCell) -> dict[str, Any]:
    """Run the sweep cell; per-episode metrics (:class:`cavshield.env.sweep.CellResult`) and their means."""
    from cavshield.env.sweep import SweepConfig, run_sweep

    config = SweepConfig(
        cav_ratios=(float(cell.cav_ratio),),
        densities=(float(cell.density),),
        controllers=(cell.controller,),
        episodes=cell.episodes,
        steps=cell.steps,
        seed=cell.seed,
        n_vehicles=cell.n_vehicles,
        cav_lanes=cell.cav_lanes,
    )
    result = run_sweep(config).cells[0]
    per_episode = {k: [float(v) for v in values] for k, values in result.per_episode.items()}
    return {"per_episode": per_episode, "mean": {k: result.mean(k) for k in per_episode}}


def _policy_bytes(run_dir: Path) -> bytes:
    """The run's policy (``best_policy.pt`` when it kept one, else the final actor) as a policy-only checkpoint."""
    import torch

    from cavshield.planner.checkpoint import BEST_POLICY_FILE, CHECKPOINT_FILE, CHECKPOINT_FORMAT, load_checkpoint

    best = run_dir / BEST_POLICY_FILE
    saved = load_checkpoint(best if best.exists() else run_dir / CHECKPOINT_FILE)
    policy = {
        "format": CHECKPOINT_FORMAT,
        "kind": "policy",
        "args": saved["args"],
        "obs_size": saved["obs_size"],
        "hidden_size": saved["hidden_size"],
        "learner": {"actor": saved["learner"]["actor"]},
    }
    buffer = io.BytesIO()
    torch.save(policy, buffer)
    return buffer.getvalue()


def run_train(cell: TrainCell, workdir: Path) -> dict[str, Any]:
    """Train in ``workdir/runs/<hash>`` (resuming a run an interrupted reproduce left there); the per-episode
    log, the summary and the policy (base64 of a policy-only checkpoint)."""
    import csv

    from cavshield.planner.checkpoint import CHECKPOINT_FILE
    from cavshield.planner.logger import EPISODES_FILE
    from cavshield.planner.train_maddpg import main

    run_dir = Path(workdir) / "runs" / cell_hash(cell)
    args = cell.args(str(run_dir))
    if (run_dir / CHECKPOINT_FILE).exists():
        args.resume = True
    summary = main(args)
    with open(run_dir / EPISODES_FILE, encoding="utf-8") as handle:
        rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]
    return {
        "summary": summary,
        "episodes": rows,
        "n_agents": int(args.n_agents),
        "run_dir": str(run_dir),
        "policy_b64": base64.b64encode(_policy_bytes(run_dir)).decode("ascii"),
    }


def _policy_file(dep: dict[str, Any], directory: Path) -> Path:
    path = directory / "policy.pt"
    path.write_bytes(base64.b64decode(dep["policy_b64"]))
    return path


def run_evaluate(cell: EvalCell, deps: tuple[dict[str, Any], ...]) -> dict[str, Any]:
    """``cavshield.planner.evaluate.evaluate`` of the cell's policy (a temporary copy of a trained one)."""
    import tempfile

    from cavshield.planner.evaluate import EvalConfig, evaluate

    fields = {f.name for f in dataclasses.fields(EvalConfig)}
    extra: dict[str, Any] = {}
    for name, field in (("scenario", "scenario"), ("sharing", "v2v")):
        value = getattr(cell, name)
        if value is not None:
            if field not in fields:
                raise ValueError(f"EvalCell.{name}={value!r}: this build's EvalConfig has no field {field!r}")
            extra[field] = ("on" if value else "off") if name == "sharing" else value
    with tempfile.TemporaryDirectory(prefix="cavshield-eval-") as tmp:
        policy = cell.policy if isinstance(cell.policy, str) else str(_policy_file(deps[0], Path(tmp)))
        config = EvalConfig(
            policy=policy,
            cav_ratio=float(cell.cav_ratio),
            density=float(cell.density),
            episodes=cell.episodes,
            steps=cell.steps,
            num_envs=cell.num_envs,
            seed=cell.seed,
            **extra,
        )
        metrics = evaluate(config)
    metrics["policy"] = cell.policy if isinstance(cell.policy, str) else f"{cell.policy.algo}:{cell_hash(cell.policy)}"
    return _finite(metrics)


def run_headway(cell: HeadwayCell, deps: tuple[dict[str, Any], ...]) -> dict[str, Any]:
    """Step one environment with the trained policy for ``steps`` decision periods (greedy, shielded as trained);
    per period the minimum forward one-hop headway of the CAVs [m] and whether a collision happened.

    A collision ends the episode under ``terminate_on_collision`` (the environment then resets): the trace
    records ``episode_end`` so that the plot can mark it."""
    import tempfile

    import numpy as np
    import torch

    from cavshield.planner.environments import make_env, task_args
    from cavshield.planner.evaluate import load_policy

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="cavshield-headway-") as tmp:
        policy, saved = load_policy(str(_policy_file(deps[0], Path(tmp))))
    algo = saved["args"]["algo"]
    args = task_args(saved["args"], num_envs=1, density=float(cell.density))
    shielded = algo != "maddpg"
    env = make_env(args, batch_size=1, seed=cell.seed, shielded=shielded)
    obs = env.reset(seed=cell.seed)
    policy.reset(1)
    prev_action = np.full((1, int(env.n_agents)), -1, dtype=np.int64)
    start = np.ones(1, dtype=bool)
    headway, collision, ends = [], [], []
    for _ in range(cell.steps):
        actions = np.asarray(policy.act(env, obs, start, prev_action), dtype=np.int64)
        obs, _, terminated, truncated, info = env.step(actions)
        done = np.asarray(terminated, bool) | np.asarray(truncated, bool)
        headway.append(float(np.asarray(info["min_headway"])[0]))
        collision.append(bool(np.asarray(info["collision"])[0]))
        ends.append(bool(done[0]))
        prev_action = np.where(done[:, None], -1, np.asarray(info["executed_action"], dtype=np.int64))
        start = done.copy()
    return _finite(
        {
            "algo": algo,
            "shielded": shielded,
            "decision_period_s": float(args.decision_period),
            "min_headway_m": headway,
            "collision": collision,
            "episode_end": ends,
        }
    )


def run_perception(cell: PerceptionCell, workdir: Path) -> dict[str, Any]:
    """The perception bench's JSON (models trained into ``workdir/perception`` when absent)."""
    import tempfile

    from cavshield.perception import bench

    models = Path(workdir) / "perception"
    with tempfile.TemporaryDirectory(prefix="cavshield-bench-") as tmp:
        out = Path(tmp) / "bench.json"
        argv = ["--models", str(models), "--heldout", str(cell.heldout), "--repeats", str(cell.repeats)]
        status = bench.main(argv + ["--threads", "1", "--no-progress", "--json", str(out)])
        if status != 0:
            raise RuntimeError(f"perception bench exited with status {status}")
        return _finite(json.loads(out.read_text(encoding="utf-8")))


def run_cell(cell: Cell, workdir: str | Path, deps: tuple[dict[str, Any], ...] = ()) -> dict[str, Any]:
    """Run one cell (its ``deps``: the results of ``cell.dependencies()``, in order); the JSON-ready result."""
    workdir = Path(workdir)
    if isinstance(cell, SimulateCell):
        return run_simulate(cell)
    if isinstance(cell, TrainCell):
        return run_train(cell, workdir)
    if isinstance(cell, EvalCell):
        return run_evaluate(cell, deps)
    if isinstance(cell, HeadwayCell):
        return run_headway(cell, deps)
    if isinstance(cell, PerceptionCell):
        return run_perception(cell, workdir)
    raise ValueError(f"run_cell: not a cell: {cell!r}")


def dependencies(cell: Any) -> tuple:
    """The cells ``cell`` needs the results of (none for most kinds)."""
    deps = getattr(cell, "dependencies", None)
    return tuple(deps()) if deps is not None else ()
