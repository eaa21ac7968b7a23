"""The falsification part: closed-loop simulator episodes with adversarial neighbours.

Each episode runs the freeway scenario (:mod:`cavshield.env.scenarios.freeway`) in the env simulator
(:func:`cavshield.env.simulator.step`) with the proven shield (:class:`cavshield.env.safety.proven_shield.ShieldedHook`) on every CAV,
the CAVs proposing uniformly random behaviour actions (lane changes included). An *adversary* scripts two
human-driven vehicles (HDVs) around one target CAV, with parameters θ (:data:`PARAMETERS`):

* the target CAV's HDV leader brakes at b_other (the simulator's hard-braking event, ``hard_brake_decel``
  = b_other) from ``brake_start`` for ``brake_duration``, releases (IDM) for ``release_duration``, for
  ``cycles`` cycles -- hard braking to a stop and brake-release cycles;
* an HDV in a lane next to the target CAV cuts in front of it from ``cut_in_time`` on, at the first
  control step at which MOBIL's safety criterion (:func:`cavshield.env.vehicles.mobil.mobil_accepts`, incentive ignored: an
  aggressive driver) accepts the gap -- the smallest gap MOBIL accepts -- and then brakes hard after
  ``cut_in_brake_delay`` for ``cut_in_brake_duration``;
* perception error at the configured bounds (every measured gap / speed off by exactly ± the bound,
  random sign) and information age at ``v2v_max_age`` (the hook widens its boxes by the reachable spread).

The adversary acts by editing the state between simulator steps (an HDV's ``behaviour = ES`` makes the
simulator apply its hard-braking event; a lane change starts by setting ``target_lane``): the simulator
itself is unchanged.

Measured, on the ground truth, at ``SUBSTEPS`` instants of every control period: the headway of every
CAV to its leader in each lane it occupies, while the CAV is *responsible* for it -- the invariant held
with that very leader at some earlier instant without that leader changing since, or the CAV started the
lane change that made it its leader (a headway lost to an HDV cutting in is not the CAV's; once the CAV
is back inside the invariant it is again). Violations: a
responsible headway <= D_s, an action the audit (:func:`cavshield.env.safety.audit.audit_executed_actions`) finds
unsafe on the true state, or a CAV-at-fault collision.

Search: random search, then the cross-entropy method over θ ∈ [0, 1]^D (normalised): generation 0 is
uniform; each next generation samples a normal distribution fitted to the elite quarter (smallest margins)
of all episodes so far, smoothed, clipped to the box. Episodes are run in fixed units of
:data:`UNIT_EPISODES` (one simulator batch each) with seeds derived from (seed, generation, unit):
results are identical for any ``--workers``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from cavshield.env.simulator import bounded_hdv_sim_config
from cavshield.verify.config import VerifyConfig
from cavshield.verify.kinematics import invariant_margin
from cavshield.verify.parallel import run_units
from cavshield.verify.report import PartResult

#: Episodes per work unit (one simulator batch).
UNIT_EPISODES = 8
#: Headway samples per control period.
SUBSTEPS = 5
#: Fraction of the episodes so far that forms the elite of the cross-entropy method.
ELITE_FRACTION = 0.25
#: Smoothing of the cross-entropy update (weight of the new estimate).
SMOOTHING = 0.7
#: Smallest standard deviation of the cross-entropy sampler (normalised units).
MIN_STD = 0.05

#: Adversary parameters (normalised to [0, 1] by the search) and their physical ranges.
PARAMETERS = (
    ("brake_start", 0.0, 1.0),  # fraction of the episode
    ("brake_duration", 0.2, 7.0),  # [s]
    ("release_duration", 0.2, 5.0),  # [s]
    ("cycles", 1.0, 6.0),  # [] (rounded)
    ("cut_in_time", 0.0, 1.25),  # fraction of the episode (> 1: no cut-in)
    ("cut_in_brake_delay", 0.0, 3.0),  # [s]
    ("cut_in_brake_duration", 0.0, 5.0),  # [s]
    ("target_cav", 0.0, 1.0),  # which CAV (fraction of the CAV slots)
)


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """The traffic of a falsification episode."""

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
    scenario: str = "freeway"
    """Scenario name (``cavshield.env.scenarios.registry``); the traffic fields above are its common fields."""


def physical_parameters(theta: np.ndarray, spec: EpisodeSpec, period: float) -> dict[str, np.ndarray]:
    """θ ∈ [0, 1]^D (rows) to physical adversary parameters (see :data:`PARAMETERS`)."""
    theta = np.clip(np.asarray(theta, dtype=np.float64), 0.0, 1.0)
    out = {}
    for column, (name, lo, hi) in enumerate(PARAMETERS):
        out[name] = lo + (hi - lo) * theta[:, column]
    horizon = spec.steps * period
    out["brake_start"] = out["brake_start"] * horizon
    out["cut_in_time"] = out["cut_in_time"] * horizon
    out["cycles"] = np.rint(out["cycles"])
    return out


class ExtremeErrors:
    """Stands in for the hook's measurement generator: every error is exactly at a bound (random sign)."""

    def __init__(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def uniform(self, low: Any, high: Any, size: Any = None) -> np.ndarray:
        """``low`` or ``high`` with probability 1/2 each (the extremes of ``uniform(low, high)``)."""
        pick = self._rng.random(size) < 0.5
        return np.where(pick, low, high)


def _stack_states(states: list[Any]) -> Any:
    from cavshield.env.state import TrafficState

    return TrafficState(
        **{
            f.name: np.concatenate([getattr(s, f.name) for s in states], axis=0)
            for f in dataclasses.fields(TrafficState)
        }
    )


def run_unit(config: VerifyConfig, spec: EpisodeSpec, thetas: np.ndarray, seed: int) -> dict[str, Any]:
    """Run ``len(thetas)`` adversarial episodes as one simulator batch; per-episode results (lists)."""
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.safety.audit import audit_executed_actions
    from cavshield.env.safety.proven_shield import ShieldedHook
    from cavshield.env.scenarios import registry
    from cavshield.env.simulator import step
    from cavshield.env.vehicles.dynamics import step_distance
    from cavshield.env.vehicles.mobil import MOBILParams, mobil_accepts
    from cavshield.shield.actions import Behaviour

    params, bounds = config.shield, config.bounds
    thetas = np.atleast_2d(np.asarray(thetas, dtype=np.float64))
    batch = thetas.shape[0]
    sim = bounded_hdv_sim_config(config.shield, spec.n_lanes, cooperative=False)
    freeway = registry.make_config(
        spec.scenario,
        n_vehicles=spec.n_vehicles,
        cav_ratio=spec.cav_ratio,
        density=spec.density,
        n_lanes=spec.n_lanes,
        shield=params,
    )
    seeds = np.random.SeedSequence(seed).spawn(batch + 3)
    state = _stack_states([registry.initial_state(freeway, 1, np.random.default_rng(s)) for s in seeds[:batch]])
    proposal_rng = np.random.default_rng(seeds[batch])
    sim_rng = np.random.default_rng(seeds[batch + 1])
    hook = ShieldedHook(params, bounds, sim_config=sim)
    if bounds.position_error > 0 or bounds.speed_error > 0:
        hook._rng = ExtremeErrors(int(seeds[batch + 2].generate_state(1)[0]))  # errors at the bounds
    adv = physical_parameters(thetas, spec, params.control_period)
    n_cav = freeway.n_cav
    rows = np.arange(batch)
    k_lanes = spec.n_lanes
    es, kl = int(Behaviour.ES), int(Behaviour.KL)
    mobil_safety_only = MOBILParams(min_accel_gain=-1e9)  # incentive ignored: only the safety criterion

    # Target CAV, its HDV leader (braker) and an HDV leader in a lane next to it (cutter).
    neighbours = find_neighbours(state, k_lanes)
    # The target: among the CAVs whose leader is an HDV (if any), the one θ's ``target_cav`` picks.
    own_leader = np.take_along_axis(neighbours.leader_index[:, :n_cav], state.lane[:, :n_cav, None], -1)[..., 0]
    movable = ~state.is_cav & ~state.is_obstacle  # HDVs the adversary can script (obstacles never move)
    hdv_led = (own_leader >= 0) & np.take_along_axis(movable, np.maximum(own_leader, 0), -1)
    target = np.zeros(batch, dtype=np.int64)
    for b in range(batch):  # once per episode, not per step
        pool = np.flatnonzero(hdv_led[b]) if np.any(hdv_led[b]) else np.arange(n_cav)
        target[b] = pool[min(int(adv["target_cav"][b] * len(pool)), len(pool) - 1)]
    target_lane = state.lane[rows, target]
    braker = neighbours.leader_index[rows, target, target_lane]
    braker = np.where((braker >= 0) & movable[rows, np.maximum(braker, 0)], braker, -1)
    cutter = np.full(batch, -1, dtype=np.int64)
    for offset in (-1, 1):
        lane = target_lane + offset
        ok = (lane >= 0) & (lane < k_lanes)
        cand = neighbours.leader_index[rows, target, np.clip(lane, 0, k_lanes - 1)]
        cand = np.where(ok & (cand >= 0), cand, -1)
        cand = np.where((cand >= 0) & movable[rows, np.maximum(cand, 0)] & (cand != braker), cand, -1)
        cutter = np.where(cutter < 0, cand, cutter)
    cut_started = np.full(batch, -1.0)  # time the cut-in started, -1 if not (yet)

    responsible = np.zeros((batch, n_cav, 2), dtype=bool)
    previous_leader = np.full((batch, n_cav, 2), -2, dtype=np.int64)
    previous_target = state.target_lane[:, :n_cav].copy()
    margin = np.full(batch, np.inf)
    margin_step = np.full(batch, -1, dtype=np.int64)
    min_headway = np.full(batch, np.inf)
    unsafe = np.zeros(batch, dtype=np.int64)
    at_fault = np.zeros(batch, dtype=np.int64)
    emergencies = np.zeros(batch, dtype=np.int64)
    cut_ins = np.zeros(batch, dtype=np.int64)
    taus = params.control_period * np.arange(1, SUBSTEPS + 1) / SUBSTEPS

    def in_windows(t: float, start: np.ndarray, on: np.ndarray, off: np.ndarray, cycles: np.ndarray) -> np.ndarray:
        period = on + off
        phase = t - start
        index = np.floor(np.where(period > 0, phase / np.where(period > 0, period, 1.0), 0.0))
        return (phase >= 0) & (index < cycles) & (phase - index * period < on)

    for t_index in range(spec.steps):
        t = t_index * params.control_period
        behaviour = state.behaviour.copy()
        lane_now, target_now = state.lane.copy(), state.target_lane.copy()
        elapsed = state.lane_change_elapsed.copy()
        # Braker: hard-braking windows (ES = the simulator's hard-braking event), else back to IDM.
        has_braker = braker >= 0
        brake_on = in_windows(t, adv["brake_start"], adv["brake_duration"], adv["release_duration"], adv["cycles"])
        b_idx = np.maximum(braker, 0)
        braker_changing = target_now[rows, b_idx] != lane_now[rows, b_idx]
        new_b = np.where(brake_on, es, np.where(braker_changing, behaviour[rows, b_idx], kl))
        behaviour[rows[has_braker], b_idx[has_braker]] = new_b[has_braker]
        # Cutter: start the cut-in at the first step MOBIL's safety criterion accepts, then brake.
        has_cutter = cutter >= 0
        c_idx = np.maximum(cutter, 0)
        want = has_cutter & (cut_started < 0) & (t >= adv["cut_in_time"])
        lane_cav = target_now[rows, target]  # the CAV's (target) lane
        c_lane = lane_now[rows, c_idx]
        free = (target_now[rows, c_idx] == c_lane) & (np.abs(c_lane - lane_cav) == 1)
        follower_is_cav = neighbours.follower_index[rows, c_idx, np.clip(lane_cav, 0, k_lanes - 1)] == target
        candidates = want & free & follower_is_cav
        if np.any(candidates):
            desired_speed = np.minimum(state.desired_speed, sim.speed_limit)
            accepts = mobil_accepts(
                state, neighbours, c_idx[:, None], lane_cav[:, None], desired_speed, sim.idm, mobil_safety_only
            )[:, 0]
            start = candidates & accepts
            target_now[rows[start], c_idx[start]] = lane_cav[start]
            elapsed[rows[start], c_idx[start]] = 0.0
            behaviour[rows[start], c_idx[start]] = np.where(
                lane_cav[start] < c_lane[start], int(Behaviour.CL), int(Behaviour.CR)
            )
            cut_started = np.where(start, t, cut_started)
            cut_ins += start
        cut_brake = (
            (cut_started >= 0)
            & (t >= cut_started + adv["cut_in_brake_delay"])
            & (t < cut_started + adv["cut_in_brake_delay"] + adv["cut_in_brake_duration"])
        )
        cut_brake &= has_cutter
        behaviour[rows[cut_brake], c_idx[cut_brake]] = es
        ended = (
            has_cutter
            & (cut_started >= 0)
            & ~cut_brake
            & (behaviour[rows, c_idx] == es)
            & ~(has_braker & (braker == cutter))
        )
        changing_c = target_now[rows, c_idx] != lane_now[rows, c_idx]
        behaviour[rows[ended], c_idx[ended]] = np.where(
            changing_c[ended],
            np.where(
                target_now[rows[ended], c_idx[ended]] < lane_now[rows[ended], c_idx[ended]],
                int(Behaviour.CL),
                int(Behaviour.CR),
            ),
            kl,
        )
        state = dataclasses.replace(state, behaviour=behaviour, target_lane=target_now, lane_change_elapsed=elapsed)
        neighbours = find_neighbours(state, k_lanes)

        # Ground truth before the step: each CAV's leader in each lane it occupies.
        lanes = np.stack([state.lane[:, :n_cav], state.target_lane[:, :n_cav]], axis=-1)  # (B, C, 2)
        leader = np.take_along_axis(neighbours.leader_index[:, :n_cav], lanes, axis=-1)
        gap = np.take_along_axis(neighbours.leader_gap[:, :n_cav], lanes, axis=-1)
        present = (leader >= 0) & state.valid[:, :n_cav, None]
        l_idx = np.maximum(leader, 0)
        v_c = state.speed[:, :n_cav, None]
        v_l = np.take_along_axis(state.speed[:, None, :].repeat(n_cav, 1), l_idx, axis=-1)
        inside = present & (invariant_margin(np.where(present, gap, 1e9), v_c, v_l, params) > 0)
        responsible = (responsible & (leader == previous_leader)) | inside
        # A lane change the CAV itself started: it chose its new leader, it answers for that headway.
        started = (state.target_lane[:, :n_cav] != state.lane[:, :n_cav]) & (
            state.target_lane[:, :n_cav] != previous_target
        )
        responsible[:, :, 1] |= started
        responsible &= present
        previous_leader = np.where(present, leader, -1)
        previous_target = state.target_lane[:, :n_cav].copy()

        proposed = proposal_rng.integers(0, 3, state.shape).astype(np.int64)
        new_state, info = step(state, proposed, sim, sim_rng, hook, neighbours)
        audit = audit_executed_actions(state, neighbours, info.shield_output, params)
        unsafe += np.count_nonzero(audit.unsafe[:, :n_cav], axis=1)
        at_fault += np.any(info.cav_at_fault[:, :n_cav], axis=1)
        emergencies += np.count_nonzero(info.emergency[:, :n_cav], axis=1)

        # Headway at sub-steps (exact clamped double integrator, the simulator's speed limit included).
        a_c = info.accel[:, :n_cav, None]
        a_l = np.take_along_axis(info.accel[:, None, :].repeat(n_cav, 1), l_idx, axis=-1)
        d_c, _ = step_distance(
            np.broadcast_to(v_c, a_l.shape)[..., None],
            np.broadcast_to(a_c, a_l.shape)[..., None],
            taus,
            sim.speed_limit,
        )
        d_l, _ = step_distance(v_l[..., None], a_l[..., None], taus, sim.speed_limit)
        headway = np.where(present[..., None], gap[..., None] + d_l - d_c, np.inf)  # (B, C, 2, S)
        low = np.min(headway, axis=(1, 2, 3))
        min_headway = np.minimum(min_headway, np.minimum(low, np.min(np.where(present, gap, np.inf), axis=(1, 2))))
        cav_low = np.min(np.where(responsible[..., None], headway, np.inf), axis=(1, 2, 3)) - params.min_headway
        better = cav_low < margin
        margin = np.where(better, cav_low, margin)
        margin_step = np.where(better, t_index, margin_step)
        state = new_state

    violation = (margin <= 0) | (unsafe > 0) | (at_fault > 0)
    return {
        "margin": margin.tolist(),
        "margin_step": margin_step.tolist(),
        "min_headway": min_headway.tolist(),
        "unsafe": unsafe.tolist(),
        "cav_at_fault": at_fault.tolist(),
        "emergency_steps": emergencies.tolist(),
        "cut_ins": cut_ins.tolist(),
        "violation": violation.tolist(),
        "target_cav": target.tolist(),
        "braker": braker.tolist(),
        "cutter": cutter.tolist(),
    }


def _unit_seed(seed: int, generation: int, unit: int) -> int:
    return int(np.random.SeedSequence([seed, generation, unit]).generate_state(1)[0])


def population_size(n_episodes: int) -> int:
    """Episodes per generation: a multiple of :data:`UNIT_EPISODES`, about sqrt(N) x 3, 8 .. 64."""
    size = int(min(64, max(UNIT_EPISODES, 3 * math.sqrt(n_episodes))))
    return max(UNIT_EPISODES, size - size % UNIT_EPISODES)


def run_falsify(
    config: VerifyConfig,
    n_episodes: int,
    workers: int = 1,
    seed: int = 0,
    progress: bool = True,
    spec: EpisodeSpec = EpisodeSpec(),
) -> PartResult:
    """Random search + cross-entropy over the adversary's parameters; ``n_episodes`` episodes in all."""
    began = time.perf_counter()
    dims = len(PARAMETERS)
    population = population_size(n_episodes)
    all_theta: list[np.ndarray] = []
    all_results: list[dict[str, Any]] = []
    all_units: list[tuple[int, int, int]] = []  # (generation, unit, index in unit) of each episode
    mean, std = np.full(dims, 0.5), np.full(dims, 0.5)
    generation, done = 0, 0
    while done < n_episodes:
        size = min(population, n_episodes - done)
        rng = np.random.default_rng([seed, generation, 7])
        if generation == 0:
            theta = rng.random((size, dims))  # random search
        else:
            theta = np.clip(rng.normal(mean, std, (size, dims)), 0.0, 1.0)
        units = [
            (config, spec, theta[i : i + UNIT_EPISODES], _unit_seed(seed, generation, u))
            for u, i in enumerate(range(0, size, UNIT_EPISODES))
        ]
        outs = run_units(
            run_unit,
            units,
            workers,
            f"falsify gen {generation}",
            unit_weights=[len(u[2]) for u in units],
            progress=progress,
            unit="episode",
        )
        for u, out in enumerate(outs):
            for j in range(len(out["margin"])):
                all_theta.append(units[u][2][j])
                all_results.append({key: value[j] for key, value in out.items()})
                all_units.append((generation, u, j))
        done += size
        # Cross-entropy update from the elite of all episodes so far.
        margins = np.array([r["margin"] if math.isfinite(r["margin"]) else 1e6 for r in all_results])
        n_elite = max(2, int(ELITE_FRACTION * len(margins)))
        elite = np.array(all_theta)[np.argsort(margins, kind="stable")[:n_elite]]
        mean = SMOOTHING * elite.mean(axis=0) + (1 - SMOOTHING) * mean
        std = np.maximum(SMOOTHING * elite.std(axis=0) + (1 - SMOOTHING) * std, MIN_STD)
        generation += 1

    margins = np.array([r["margin"] for r in all_results])
    violations = [i for i, r in enumerate(all_results) if r["violation"]]
    worst = int(np.argmin(margins))
    details: dict[str, Any] = {
        "episodes": len(all_results),
        "generations": generation,
        "population": population,
        "episode": dataclasses.asdict(spec),
        "unsafe_actions": int(sum(r["unsafe"] for r in all_results)),
        "cav_at_fault_collisions": int(sum(r["cav_at_fault"] for r in all_results)),
        "cut_ins": int(sum(r["cut_ins"] for r in all_results)),
        "smallest_cav_headway_any_cause": float(min(r["min_headway"] for r in all_results)),
        "smallest_margin_episode": {"theta": np.asarray(all_theta[worst]).tolist(), **all_results[worst]},
        "generation_best_margin": [],
    }
    counterexample = None
    if violations:
        pick = min(violations, key=lambda i: (all_results[i]["margin"], i))
        generation_i, unit_i, index_i = all_units[pick]
        unit_theta = [
            np.asarray(all_theta[k]).tolist()
            for k in range(len(all_units))
            if all_units[k][:2] == (generation_i, unit_i)
        ]
        case = {
            "generation": generation_i,
            "unit": unit_i,
            "index": index_i,
            "unit_seed": _unit_seed(seed, generation_i, unit_i),
            "unit_theta": unit_theta,
            "episode": dataclasses.asdict(spec),
            "result": all_results[pick],
            "adversary": {
                name: float(
                    physical_parameters(np.array([all_theta[pick]]), spec, config.shield.control_period)[name][0]
                )
                for name, _, _ in PARAMETERS
            },
        }
        counterexample = {"part": "falsify", "config": config.to_dict(), "case": case}
        r = all_results[pick]
        details["counterexample_summary"] = (
            f"episode {pick}: CAV margin {r['margin']:.4g} m at step {r['margin_step']}, unsafe actions "
            f"{r['unsafe']}, CAV-at-fault collision steps {r['cav_at_fault']}; adversary "
            + ", ".join(f"{k} {v:.3g}" for k, v in case["adversary"].items())
        )
    return PartResult(
        "falsify",
        len(all_results),
        len(violations),
        float(np.min(margins)),
        time.perf_counter() - began,
        details,
        counterexample,
    )


def replay_episode(config: VerifyConfig, case: dict[str, Any]) -> bool:
    """Re-run the unit of a saved falsification counterexample and show its episode; True if it still fails."""
    spec = EpisodeSpec(**case["episode"])
    out = run_unit(config, spec, np.array(case["unit_theta"]), int(case["unit_seed"]))
    j = int(case["index"])
    result = {key: value[j] for key, value in out.items()}
    print(
        f"falsify episode (generation {case['generation']}, unit {case['unit']}, index {j}); adversary "
        f"{case['adversary']}"
    )
    print(
        f"  CAV-caused margin {result['margin']:.6g} m at step {result['margin_step']}; unsafe actions "
        f"{result['unsafe']}; CAV-at-fault collision steps {result['cav_at_fault']}; cut-ins {result['cut_ins']}; "
        f"smallest CAV headway (any cause) {result['min_headway']:.6g} m"
    )
    return bool(result["violation"])
