"""Episodes of the shielded highway-env (:func:`cavshield.env.highway_env_adapter.shield_highway_env`) under
simple policies of the controlled vehicle, and the table of their monitor counts (``cavshield evaluate
--highway``).

:data:`HIGHWAY_CONFIG` is highway-v0 as the acceptance run uses it; :data:`HIGHWAY_POLICIES` names the
policies (``random``, ``aggressive``, ``idm-mobil``); :func:`evaluate_highway` runs seeded episodes of each and
sums the :class:`cavshield.env.highway_env_adapter.PremiseMonitor` counts.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from cavshield.env.highway_env_adapter import (
    PremiseMonitor,
    ShieldedHighwayEnv,
    highway_params,
    traffic_state,
)
from cavshield.shield.actions import Behaviour
from cavshield.shield.files import write_json_atomic
from cavshield.shield.params import ShieldParams

_KL, _CL, _CR, _ES = (int(b) for b in Behaviour)

#: highway-v0 as the acceptance run uses it: 3 lanes, 30 vehicles, 10 Hz simulation, one decision per second.
HIGHWAY_CONFIG = {
    "lanes_count": 3,
    "vehicles_count": 30,
    "simulation_frequency": 10,
    "policy_frequency": 1,
    "duration": 40,
}
#: Policies of the controlled vehicle on highway-env (DiscreteMetaAction indices: 0 LANE_LEFT, 1 IDLE,
#: 2 LANE_RIGHT, 3 FASTER, 4 SLOWER): ``random`` uniform; ``aggressive`` FASTER with a lane change every
#: other decision (left, then right); ``idm-mobil`` MOBIL's lane choice on the adapter's snapshot
#: (:func:`cavshield.env.vehicles.mobil.mobil_decision`), FASTER otherwise (the shield does the following).
HIGHWAY_POLICIES = ("random", "aggressive", "idm-mobil")
#: The meta-action of each behaviour code KL, CL, CR (KL: FASTER, the shield does the following).
META_ACTION = {_KL: 3, _CL: 0, _CR: 2}
_AGGRESSIVE_CYCLE = (3, 0, 3, 2)


def _policy_action(policy: str, env: Any, t: int, rng: np.random.Generator, params: ShieldParams) -> int:
    if policy == "random":
        return int(rng.integers(5))
    if policy == "aggressive":
        return _AGGRESSIVE_CYCLE[t % len(_AGGRESSIVE_CYCLE)]
    from cavshield.env.vehicles.idm import IDMParams
    from cavshield.env.vehicles.mobil import MOBILParams, mobil_decision

    base = env.unwrapped
    snap, _ = traffic_state(base.road, base.controlled_vehicles[:1], params)
    offset = mobil_decision(
        snap.state,
        snap.neighbours,
        np.zeros(1, dtype=np.int64),
        snap.neighbours.n_lanes,
        snap.state.desired_speed,
        IDMParams(),
        MOBILParams(),
    )[0, 0]
    return META_ACTION[_CL if offset < 0 else _CR if offset > 0 else _KL]


def run_highway_episode(
    policy: str, seed: int, shielded: bool, config: dict | None = None, decider: Any = None
) -> dict[str, float]:
    """One highway-v0 episode of ``policy`` (:data:`HIGHWAY_POLICIES`) on seed ``seed``; its metrics.

    ``decider``: instead of a named policy, a picklable ``decider(env, t, params) -> meta-action`` (``policy``
    is then only its label; e.g. :class:`cavshield.planner.highway_policies.ObservationDecider`).

    Returns ``crashed`` (0/1), ``at_fault`` (0/1: the controlled vehicle hit a vehicle ahead in a lane it
    occupies, with no premise violation active when shielded), ``mean_speed`` [m/s] of the controlled
    vehicle, ``decisions``, and, when shielded, the :class:`PremiseMonitor` counts.
    """
    import gymnasium
    import highway_env  # noqa: F401  (registers highway-v0)

    if decider is None and policy not in HIGHWAY_POLICIES:
        raise ValueError(f"--policy with --backend highway-env must be one of {HIGHWAY_POLICIES}, got {policy!r}")
    cfg = dict(HIGHWAY_CONFIG, **(config or {}))
    env = gymnasium.make("highway-v0", config=cfg)
    params = highway_params(float(cfg["simulation_frequency"]))
    if shielded:
        env = ShieldedHighwayEnv(env, params)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    speeds, info, t = [], {}, 0
    done = False
    while not done:
        action = decider(env, t, params) if decider is not None else _policy_action(policy, env, t, rng, params)
        _, _, terminated, truncated, info = env.step(action)
        speeds.append(float(env.unwrapped.vehicle.speed))
        done, t = terminated or truncated, t + 1
    crashed = bool(env.unwrapped.vehicle.crashed)
    result = {"crashed": float(crashed), "mean_speed": float(np.mean(speeds)), "decisions": float(t)}
    if shielded:
        counts = info["shield"]
        result.update({key: float(value) for key, value in counts.items()})
        result["at_fault"] = float(counts["at_fault_crashes"] > 0)
    else:
        monitor = PremiseMonitor(params)
        if crashed:
            snap, _ = traffic_state(env.unwrapped.road, env.unwrapped.controlled_vehicles, params)
            monitor.crash(0, snap)
        result["at_fault"] = float(monitor.counts["at_fault_crashes"] > 0)
    env.close()
    return result


def episode_key(policy: str, seed: int, shielded: bool, config: dict | None) -> str:
    """The cache key of one episode: a SHA-256 prefix of the policy label, seed, shielded flag and the full
    highway-env configuration (:data:`HIGHWAY_CONFIG` updated by ``config``)."""
    cfg = dict(HIGHWAY_CONFIG, **(config or {}))
    text = json.dumps([policy, int(seed), bool(shielded), cfg], sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _cached_episode(cache: Path, key: str) -> dict[str, float] | None:
    """The cached result of episode ``key``, or None (missing or unreadable: run it again)."""
    try:
        row = json.loads((cache / f"{key}.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return row if isinstance(row, dict) else None


def evaluate_highway(
    policy: str,
    episodes: int = 200,
    seed: int = 0,
    workers: int = 1,
    config: dict | None = None,
    decider: Any = None,
    cache: str | Path | None = None,
    progress: bool = False,
) -> dict[str, dict[str, float]]:
    """Shielded and unshielded runs of ``policy`` (or of ``decider``, :func:`run_highway_episode`) on the same
    ``episodes`` seeds; sums / means per run.

    ``cache``: a folder where each finished episode is written atomically as ``<key>.json``
    (:func:`episode_key`); episodes found there are not run again, so an interrupted evaluation resumes
    where it stopped and a longer one reuses the shorter one's episodes. ``progress``: a tqdm bar of the
    episodes (cached ones counted as done).
    """
    from tqdm import tqdm

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"--episodes must be an int >= 1, got {episodes!r}")
    if decider is None and policy not in HIGHWAY_POLICIES:
        raise ValueError(f"--policy with --backend highway-env must be one of {HIGHWAY_POLICIES}, got {policy!r}")
    folder = None if cache is None else Path(cache)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    jobs = [(policy, seed + e, shielded, config, decider) for shielded in (True, False) for e in range(episodes)]
    keys = [episode_key(policy, job[1], job[2], config) for job in jobs]
    rows: list[dict[str, float] | None] = [None if folder is None else _cached_episode(folder, key) for key in keys]
    todo = [index for index, row in enumerate(rows) if row is None]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="episode", disable=not progress, desc=policy)

    def finished(position: int, row: dict[str, float]) -> None:
        index = todo[position]
        rows[index] = row
        if folder is not None:
            write_json_atomic(folder / f"{keys[index]}.json", row)
        bar.update(1)

    try:
        if workers > 1 and len(todo) > 1:
            from cavshield.env.ray_pool import map_tasks

            map_tasks(run_highway_episode, [jobs[i] for i in todo], workers, on_result=finished)
        else:
            for position, index in enumerate(todo):
                finished(position, run_highway_episode(*jobs[index]))
    finally:
        bar.close()
    out = {}
    for half, shielded in enumerate((True, False)):
        part = [row for row in rows[half * episodes : (half + 1) * episodes] if row is not None]
        total = {key: float(sum(row[key] for row in part)) for key in part[0]}
        total["mean_speed"] = float(np.mean([row["mean_speed"] for row in part]))
        total["episodes"] = float(episodes)
        out["shielded" if shielded else "unshielded"] = total
    return out


def format_highway(policy: str, result: dict[str, dict[str, float]]) -> str:
    """The acceptance table: shielded beside unshielded on the same seeds."""
    shielded, plain = result["shielded"], result["unshielded"]
    n = int(shielded["episodes"])
    steps = max(shielded["steps"], 1.0)
    rows = [
        ("episodes (same seeds)", f"{n}", f"{int(plain['episodes'])}"),
        ("episodes with a crash", f"{int(shielded['crashed'])}", f"{int(plain['crashed'])}"),
        ("crashes, controlled vehicle at fault", f"{int(shielded['at_fault'])}", f"{int(plain['at_fault'])}"),
        ("mean speed [m/s]", f"{shielded['mean_speed']:.2f}", f"{plain['mean_speed']:.2f}"),
        ("shield override rate (per control step)", f"{shielded['interventions'] / steps:.3f}", "-"),
        ("emergency-stop steps", f"{int(shielded['emergency'])}", "-"),
        ("unsafe actions executed (audit)", f"{int(shielded['unsafe'])}", "-"),
        ("premise: spawns outside the invariant", f"{int(shielded['spawn_outside_invariant'])}", "-"),
        ("premise: leader decel > b_other (steps)", f"{int(shielded['leader_decel'])}", "-"),
        ("premise: cut-ins (steps)", f"{int(shielded['cut_in'])}", "-"),
        ("crashes after a premise violation", f"{int(shielded['crashes_after_premise_violation'])}", "-"),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [
        f"highway-v0 {HIGHWAY_CONFIG}, policy {policy}",
        f"{'metric':<{width}}  {'shielded':>10}  {'unshielded':>10}",
    ]
    lines += [f"{name:<{width}}  {a:>10}  {b:>10}" for name, a, b in rows]
    return "\n".join(lines)
