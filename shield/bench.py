"""Shield benchmark: batched Φ throughput and single-decision latency, against the control period.

Run ``python -m cavshield.shield.bench [--json PATH] [--batch 10000] [--repeats 20]``. Printed figures:

* batched Φ (:func:`cavshield.shield.mapping.map_actions`, fast path and checked API) on the numpy reference and,
  when numba is installed, on the compiled kernel (:mod:`cavshield.shield.compiled`, one core, bit-identical), with
  the compiled / numpy ratio of the same run; and scene-level Φ
  (:func:`cavshield.shield.priority.map_scene`, 30 CAVs per scene) throughput in decisions/s at the given batch, the
  median over repeats, with the time of one batch as a fraction of the control period ε = 0.1 s, and the
  ratio to a pass-through baseline measured in the same run (clipping the desired accelerations, what
  ``cavshield.env.safety.hook.Unshielded`` does);
* single-decision latency (median, p99) of the analytic path (batch shape ``()``) and of the MPC
  lane-change verification (QP form; the ipopt form is timed too, on fewer samples) (:meth:`cavshield.shield.mpc.LaneChangeMPC.verify`) on lane changes that pass rules 1–3
  (the only ones Φ sends to the MPC), as fractions of ε;
* time per solve of the lane-change QP on the same cases' first-solve data, through the direct OSQP path
  (:meth:`cavshield.shield.mpc.LaneChangeMPC.solve_qp`) and through the cvxpy reference
  (:class:`cavshield.shield.mpc_reference.CvxpyLaneChangeQP`, Clarabel, DPP re-solve), median and p99 per repeat, the
  medians over repeats, and the cvxpy / OSQP ratio of each (both at their default tolerances).

* the lane-change planner of rule 1' (:class:`cavshield.shield.lane_change_planner.LaneChangePlanner`, OSQP) per
  decision on proposals that rule 1 refuses (the only ones Φ sends to it; a random half of the target-lane
  followers are shielded CAVs: rule 2'), median and p99, beside the fixed rule's cost on the same cases (rules
  1 and 2 as Φ evaluates them, scalar numpy), with the planner / fixed-rule ratios of the medians and p99s
  measured in the same run, interleaved; and one Φ decision (``map_actions``, a single ego) on those cases
  with the planner and without it (numpy path both, and the default backend without).

Targets: >= 1e6 analytic decisions/s batched (issue 3), >= 1e7 on the compiled path (issue 20), at batch 10^4;
MPC verification p99 <= 10 ms; lane-change planner p99 <= 10 ms per decision (issue 21). ``--phi-only`` skips
the single-decision, MPC, QP and planner parts; ``--plans-only`` measures the planner part alone.
Inputs are random but seeded (``--seed``).
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from cavshield.shield.actions import Behaviour
from cavshield.shield.compiled import default_backend
from cavshield.shield.files import write_json_atomic
from cavshield.shield.lane_change import follower_rule_holds, is_safe_cut_in, lane_change_leader_safe
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import NUM_ROLES, Constraint, Role, ShieldInput, make_input, reason_code
from cavshield.shield.priority import map_scene
from cavshield.shield.reachability import Box

if TYPE_CHECKING:
    from cavshield.shield.mpc import LaneChangeMPC


def random_inputs(shape: tuple[int, ...], rng: np.random.Generator) -> ShieldInput:
    """Highway-like random inputs: speeds 0–35 m/s, gaps 0–200 m (30 % of roles absent), mixed proposals."""
    role_shape = shape + (NUM_ROLES,)
    gap = np.where(rng.random(role_shape) < 0.3, np.inf, rng.uniform(0.0, 200.0, role_shape))
    width = rng.uniform(0.0, 2.0, role_shape)
    v = rng.uniform(0.0, 35.0, role_shape)
    running = np.where(rng.random(shape) < 0.1, rng.integers(1, 3, shape), int(Behaviour.KL))
    return ShieldInput(
        speed=rng.uniform(0.0, 35.0, shape),
        lane=rng.integers(0, 3, shape),
        n_lanes=np.int64(3),
        running=np.asarray(running, dtype=np.int64),
        gap=Box(gap, gap + width),
        neighbour_speed=Box(v, v + rng.uniform(0, 1, role_shape)),
        proposed=rng.integers(0, 3, shape),
        desired_accel=rng.uniform(-4.0, 3.0, shape),
    )


#: Best (minimum) wall time and median CPU time (``time.process_time``) of each :func:`median_time` call,
#: by call order: both are less sensitive than the wall-time median to other processes sharing the cores.
_BEST: list[float] = []
_CPU: list[float] = []


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time [s] of ``fn`` over ``repeats`` calls (after one warm-up call); the best goes to _BEST."""
    fn()
    times, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    _BEST.append(float(np.min(times)))
    _CPU.append(float(np.median(cpu)))
    return float(np.median(times))


#: CPU times (``time.process_time``) of the latest :func:`latencies` call.
_LAST_CPU: list[np.ndarray] = []


def latencies(fn: Callable[[int], object], count: int) -> np.ndarray:
    """Wall times [s] of ``fn(i)`` for ``i < count`` (after one warm-up call); CPU times go to _LAST_CPU."""
    fn(0)
    out = np.empty(count)
    cpu = np.empty(count)
    for i in range(count):
        c0, t0 = time.process_time(), time.perf_counter()
        fn(i)
        out[i] = time.perf_counter() - t0
        cpu[i] = time.process_time() - c0
    _LAST_CPU.append(cpu)
    return out


def qp_solve_times(mpc: LaneChangeMPC, cases: list[tuple], repeats: int) -> dict[str, float]:
    """Per-solve times [s] of the lane-change QP through OSQP and through the cvxpy reference on ``cases``.

    Each repeat solves every case's first-solve data once per path (the two paths interleaved case by case,
    so load from other processes hits both alike); the median and p99 of each repeat are reduced by the
    median over repeats.
    """
    from cavshield.shield.mpc_reference import CvxpyLaneChangeQP  # cvxpy only here

    reference = CvxpyLaneChangeQP(mpc.params, mpc.config)
    data = [mpc.qp_data(*case) for case in cases]
    reference.solve(data[0])  # the first solve canonicalises (DPP): not a per-decision cost
    stats: dict[str, list[float]] = {"osqp_median": [], "osqp_p99": [], "cvxpy_median": [], "cvxpy_p99": []}
    agree = 0
    for _ in range(repeats):
        osqp_times, cvxpy_times = np.empty(len(data)), np.empty(len(data))
        for i, d in enumerate(data):
            t0 = time.perf_counter()
            x_osqp = mpc.solve_qp(d)
            t1 = time.perf_counter()
            x_ref = reference.solve(d)
            t2 = time.perf_counter()
            osqp_times[i], cvxpy_times[i] = t1 - t0, t2 - t1
            agree += int((x_osqp is None) == (x_ref is None))
        for name, times in (("osqp", osqp_times), ("cvxpy", cvxpy_times)):
            stats[f"{name}_median"].append(float(np.median(times)))
            stats[f"{name}_p99"].append(float(np.percentile(times, 99)))
    out = {key: float(np.median(values)) for key, values in stats.items()}
    out["cvxpy_vs_osqp_median"] = out["cvxpy_median"] / out["osqp_median"]
    out["cvxpy_vs_osqp_p99"] = out["cvxpy_p99"] / out["osqp_p99"]
    out["feasibility_agreement"] = agree / (repeats * len(data))
    return out


#: Φ's reason codes of a CL that rule 1 refuses (source or target leader): the proposals it plans.
_RULE_1_REASONS = tuple(
    int(reason_code(Constraint.LANE_CHANGE_LEADER, role)) for role in (Role.LEADER_SOURCE, Role.LEADER_LEFT)
)


def refused_cases(params: ShieldParams, rng: np.random.Generator, count: int) -> list[dict]:
    """``count`` lane-change proposals whose refusal reason in Φ is rule 1 (source or target leader): what Φ
    sends to the planner. Ego 5–35 m/s, leaders 19–120 m
    ahead, follower 5–120 m behind (a shielded CAV with probability 1/2), every speed 0–35 m/s."""
    cases: list[dict] = []
    while len(cases) < count:
        v0 = rng.uniform(5.0, 35.0)
        g_s, g_t = rng.uniform(19.0, 120.0, 2)
        g_f = rng.uniform(5.0, 120.0)
        v_s, v_t, v_f = rng.uniform(0.0, 35.0, 3)
        rule1 = lane_change_leader_safe(
            np.array([g_s, g_t]), v0, np.array([v_s, v_t]), params, margin=params.numeric_margin
        )
        if np.all(rule1):
            continue
        case = dict(v0=v0, desired=rng.uniform(-2.0, 2.0), g_s=g_s, v_s=v_s, g_t=g_t, v_t=v_t, g_f=g_f, v_f=v_f)
        case["shielded"] = bool(rng.random() < 0.5)
        reason = int(map_actions(_case_input(case), params, check=False, backend="numpy").reason[Behaviour.CL])
        if reason in _RULE_1_REASONS:  # Φ plans exactly these
            cases.append(case)
    return cases


def _case_input(case: dict) -> ShieldInput:
    """One ego proposing CL in lane 1 of 3 (:func:`refused_cases`' case)."""
    inputs = make_input(
        case["v0"],
        int(Behaviour.CL),
        desired_accel=case["desired"],
        leader_gap=case["g_s"],
        leader_speed=case["v_s"],
        left_leader_gap=case["g_t"],
        left_leader_speed=case["v_t"],
        left_follower_gap=case["g_f"],
        left_follower_speed=case["v_f"],
    )
    shielded = np.zeros(NUM_ROLES, dtype=bool)
    shielded[Role.FOLLOWER_LEFT] = case["shielded"]
    return ShieldInput(**{**inputs.__dict__, "follower_shielded": shielded})


def plan_figures(params: ShieldParams, seed: int, samples: int = 500, n_cases: int = 64) -> dict:
    """The lane-change planner's cost per decision beside the fixed rule's (module docstring); seconds → ms."""
    from cavshield.shield.lane_change_plan import Neighbours
    from cavshield.shield.lane_change_planner import LaneChangePlanner, Plan

    planner = LaneChangePlanner(params)
    cases = refused_cases(params, np.random.default_rng(seed + 11), n_cases)
    neighbours = [
        Neighbours(c["g_s"], c["v_s"], c["g_t"], c["v_t"], c["g_f"], c["v_f"], follower_shielded=c["shielded"])
        for c in cases
    ]
    m = params.numeric_margin

    def fixed(i: int) -> object:  # rules 1 and 2 as Φ evaluates them for one proposal
        c = cases[i % len(cases)]
        rule1 = lane_change_leader_safe(
            np.array([c["g_s"], c["g_t"]]), c["v0"], np.array([c["v_s"], c["v_t"]]), params, margin=m
        )
        return bool(np.all(rule1)) and bool(
            follower_rule_holds(c["g_f"], c["v0"], c["v_f"], c["shielded"], params, margin=m)
        )

    def plan(i: int) -> Plan:
        c = cases[i % len(cases)]
        return planner.plan(c["v0"], c["desired"], neighbours[i % len(cases)])

    accepted = [plan(i).accepted for i in range(len(cases))]
    # Interleave the two in rounds so that load from other processes hits both alike.
    rounds: dict[str, list[np.ndarray]] = {"plan": [], "fixed": [], "plan_cpu": []}
    per_round = max(samples // 5, len(cases))
    for _ in range(5):
        rounds["plan"].append(latencies(plan, per_round))
        rounds["plan_cpu"].append(_LAST_CPU[-1])
        rounds["fixed"].append(latencies(fixed, per_round))
    plan_t, fixed_t = np.concatenate(rounds["plan"]), np.concatenate(rounds["fixed"])
    plan_cpu = np.concatenate(rounds["plan_cpu"])
    inputs = [_case_input(c) for c in cases]
    refused = planner.refused_planner()

    def phi_with(i: int) -> object:
        refused.clear()  # every decision plans afresh (the hook clears once per control step)
        return map_actions(inputs[i % len(cases)], params, check=False, lane_change_planner=refused)

    phi_plan = latencies(phi_with, per_round)
    phi_plan_cpu = _LAST_CPU[-1]
    phi_numpy = latencies(
        lambda i: map_actions(inputs[i % len(cases)], params, check=False, backend="numpy"), per_round
    )
    phi_numpy_cpu = _LAST_CPU[-1]
    phi_default = latencies(lambda i: map_actions(inputs[i % len(cases)], params, check=False), per_round)
    ms = 1e3
    return {
        "plan_cases": len(cases),
        "plan_accept_rate": float(np.mean(accepted)),
        "plan_median_ms": ms * float(np.median(plan_t)),
        "plan_p99_ms": ms * float(np.percentile(plan_t, 99)),
        "plan_p99_fraction_of_period": float(np.percentile(plan_t, 99)) / params.control_period,
        "plan_cpu_median_ms": ms * float(np.median(plan_cpu)),
        "plan_cpu_p99_ms": ms * float(np.percentile(plan_cpu, 99)),
        "fixed_rule_median_ms": ms * float(np.median(fixed_t)),
        "fixed_rule_p99_ms": ms * float(np.percentile(fixed_t, 99)),
        "plan_vs_fixed_rule_median": float(np.median(plan_t) / np.median(fixed_t)),
        "plan_vs_fixed_rule_p99": float(np.percentile(plan_t, 99) / np.percentile(fixed_t, 99)),
        "phi_with_plans_median_ms": ms * float(np.median(phi_plan)),
        "phi_with_plans_p99_ms": ms * float(np.percentile(phi_plan, 99)),
        "phi_without_plans_numpy_median_ms": ms * float(np.median(phi_numpy)),
        "phi_without_plans_default_median_ms": ms * float(np.median(phi_default)),
        "phi_with_vs_without_plans_median": float(np.median(phi_plan) / np.median(phi_numpy)),
        "phi_with_plans_cpu_median_ms": ms * float(np.median(phi_plan_cpu)),
        "phi_without_plans_numpy_cpu_median_ms": ms * float(np.median(phi_numpy_cpu)),
    }


def run(
    batch: int = 10_000,
    repeats: int = 20,
    latency_samples: int = 2000,
    mpc_samples: int = 300,
    seed: int = 0,
    qp_repeats: int = 5,
    phi_only: bool = False,
) -> dict:
    """Measure everything; returns the figures (seconds, decisions/s, ratios)."""
    params = ShieldParams()
    period = params.control_period
    load = os.getloadavg()[0]
    rng = np.random.default_rng(seed)
    inputs = random_inputs((batch,), rng)
    baseline = median_time(lambda: np.clip(inputs.desired_accel, -params.brake_ego, params.accel_max), repeats)
    fast = median_time(lambda: map_actions(inputs, params, check=False, backend="numpy"), repeats)
    fast_best, fast_cpu = _BEST[-1], _CPU[-1]
    checked = median_time(lambda: map_actions(inputs, params, check=True, backend="numpy"), repeats)
    compiled_figures: dict = {"phi_backend": default_backend()}
    if default_backend() == "numba":
        map_actions(inputs, params, check=False, backend="numba")  # compile (or load the cache) outside the timing
        # Interleave the two paths over several rounds so that load from other processes hits both alike.
        rounds: dict[str, list[float]] = {
            "numba": [],
            "numpy": [],
            "numba_cpu": [],
            "numpy_cpu": [],
            "numba_checked": [],
        }
        for _ in range(5):
            rounds["numba"].append(
                median_time(lambda: map_actions(inputs, params, check=False, backend="numba"), repeats)
            )
            rounds["numba_cpu"].append(_CPU[-1])
            rounds["numpy"].append(
                median_time(lambda: map_actions(inputs, params, check=False, backend="numpy"), repeats)
            )
            rounds["numpy_cpu"].append(_CPU[-1])
            rounds["numba_checked"].append(
                median_time(lambda: map_actions(inputs, params, check=True, backend="numba"), repeats)
            )
        compiled_s = float(np.median(rounds["numba"]))
        numpy_s = float(np.median(rounds["numpy"]))
        compiled_figures |= {
            "phi_compiled_s": compiled_s,
            "phi_compiled_decisions_per_s": batch / compiled_s,
            "phi_compiled_cpu_decisions_per_s": batch / float(np.median(rounds["numba_cpu"])),
            "phi_compiled_numpy_same_rounds_decisions_per_s": batch / numpy_s,
            "phi_compiled_vs_numpy": numpy_s / compiled_s,
            "phi_compiled_vs_numpy_cpu": float(np.median(rounds["numpy_cpu"])) / float(np.median(rounds["numba_cpu"])),
            "phi_compiled_checked_decisions_per_s": batch / float(np.median(rounds["numba_checked"])),
        }
    n_cav = 30
    scene_inputs = random_inputs((batch // n_cav, n_cav), rng)
    positions = rng.uniform(0.0, 1000.0, (batch // n_cav, n_cav))
    lengths = np.full((batch // n_cav, n_cav), 5.0)
    ring = np.full(batch // n_cav, 1000.0)
    scene = median_time(
        lambda: map_scene(scene_inputs, positions, lengths, ring, params, check=False, backend="numpy"), repeats
    )
    scene_compiled = median_time(
        lambda: map_scene(scene_inputs, positions, lengths, ring, params, check=False), repeats
    )
    scene_result = map_scene(scene_inputs, positions, lengths, ring, params, check=False)
    beh = scene_result.decision.behaviour
    commits_per_scene = float(np.mean(np.sum((beh == Behaviour.CL) | (beh == Behaviour.CR), axis=1)))
    scene_decisions = (batch // n_cav) * n_cav

    singles = [random_inputs((), np.random.default_rng(seed + 1 + i)) for i in range(64)]
    single = latencies(lambda i: map_actions(singles[i % 64], params, check=False), latency_samples)
    single_cpu = _LAST_CPU[-1]
    head = {
        "batch": batch,
        "control_period_s": period,
        "load_average_1min": load,
        "cpu_count": os.cpu_count(),
        "baseline_clip_s": baseline,
        "phi_fast_s": fast,
        "phi_fast_decisions_per_s": batch / fast,
        "phi_fast_vs_baseline": fast / baseline,
        "phi_fast_fraction_of_period": fast / period,
        "phi_fast_best_decisions_per_s": batch / fast_best,
        "phi_fast_cpu_decisions_per_s": batch / fast_cpu,
        "phi_checked_s": checked,
        "phi_checked_decisions_per_s": batch / checked,
        "phi_checked_fraction_of_period": checked / period,
        **compiled_figures,
        "scene_s": scene,
        "scene_rounds": scene_result.rounds,
        "scene_lane_changes_per_scene": commits_per_scene,
        "scene_decisions_per_s": scene_decisions / scene,
        "scene_fraction_of_period": scene / period,
        "scene_default_backend_decisions_per_s": scene_decisions / scene_compiled,
        "single_median_ms": 1e3 * float(np.median(single)),
        "single_p99_ms": 1e3 * float(np.percentile(single, 99)),
        "single_p99_fraction_of_period": float(np.percentile(single, 99)) / period,
        "single_cpu_median_ms": 1e3 * float(np.median(single_cpu)),
        "single_cpu_p99_ms": 1e3 * float(np.percentile(single_cpu, 99)),
    }
    if phi_only:
        return head

    from cavshield.shield.mpc import LaneChangeMPC  # casadi / OSQP only here

    mpc = LaneChangeMPC(params)
    cases: list[tuple[float, float, Box, Box, Box, Box]] = []
    case_rng = np.random.default_rng(seed + 7)
    while len(cases) < 64:
        v0, g_s, g_t, g_f = case_rng.uniform(0, 35), *case_rng.uniform(15, 200, 3)
        v_s, v_t, v_f = case_rng.uniform(0, 35, 3)
        if (
            lane_change_leader_safe(g_s, v0, v_s, params, margin=params.numeric_margin)
            and lane_change_leader_safe(g_t, v0, v_t, params, margin=params.numeric_margin)
            and is_safe_cut_in(g_f, v0, v_f, params, margin=params.numeric_margin)
        ):
            cases.append((v0, case_rng.uniform(-2, 2), Box.point(g_s), Box.point(v_s), Box.point(g_t), Box.point(v_t)))
    accepted = [mpc.verify(*c) for c in cases]
    mpc_times = latencies(lambda i: mpc.verify(*cases[i % len(cases)]), mpc_samples)
    mpc_cpu = _LAST_CPU[-1]
    from cavshield.shield.mpc_problem import MPCConfig

    nlp = LaneChangeMPC(params, MPCConfig(solver="ipopt"))
    nlp_times = latencies(lambda i: nlp.verify(*cases[i % len(cases)]), max(mpc_samples // 10, 10))
    qp = qp_solve_times(mpc, cases, qp_repeats)

    def ms(x: float) -> float:
        return 1e3 * x

    return {
        **head,
        **plan_figures(params, seed),
        "mpc_median_ms": ms(float(np.median(mpc_times))),
        "mpc_p99_ms": ms(float(np.percentile(mpc_times, 99))),
        "mpc_p99_fraction_of_period": float(np.percentile(mpc_times, 99)) / period,
        "mpc_cpu_median_ms": ms(float(np.median(mpc_cpu))),
        "mpc_cpu_p99_ms": ms(float(np.percentile(mpc_cpu, 99))),
        "mpc_accept_rate": float(np.mean(accepted)),
        "mpc_ipopt_median_ms": ms(float(np.median(nlp_times))),
        "mpc_ipopt_p99_ms": ms(float(np.percentile(nlp_times, 99))),
        "qp_repeats": qp_repeats,
        "qp_cases": len(cases),
        "qp_osqp_median_ms": ms(qp["osqp_median"]),
        "qp_osqp_p99_ms": ms(qp["osqp_p99"]),
        "qp_cvxpy_median_ms": ms(qp["cvxpy_median"]),
        "qp_cvxpy_p99_ms": ms(qp["cvxpy_p99"]),
        "qp_cvxpy_vs_osqp_median": qp["cvxpy_vs_osqp_median"],
        "qp_cvxpy_vs_osqp_p99": qp["cvxpy_vs_osqp_p99"],
        "qp_feasibility_agreement": qp["feasibility_agreement"],
    }


def plan_report(r: dict) -> list[str]:
    """The planner part of :func:`report` (empty without it)."""
    if "plan_median_ms" not in r:
        return []
    return [
        f"  lane-change planner, rule 1' ({r['plan_cases']} rule-1 refusals, accepted"
        f" {100 * r['plan_accept_rate']:.0f} %)  median {r['plan_median_ms']:.3f} ms  p99 {r['plan_p99_ms']:.3f} ms"
        f" = {r['plan_p99_fraction_of_period']:.4f} ε (CPU time: median {r['plan_cpu_median_ms']:.3f},"
        f" p99 {r['plan_cpu_p99_ms']:.3f} ms);  fixed rule (rules 1, 2) median {r['fixed_rule_median_ms']:.4f} ms"
        f"  p99 {r['fixed_rule_p99_ms']:.4f} ms;  planner / fixed rule: {r['plan_vs_fixed_rule_median']:.0f}x (medians),"
        f" {r['plan_vs_fixed_rule_p99']:.0f}x (p99s)",
        f"  one Φ decision on those cases: with the planner median {r['phi_with_plans_median_ms']:.3f} ms"
        f"  p99 {r['phi_with_plans_p99_ms']:.3f} ms; without it {r['phi_without_plans_numpy_median_ms']:.3f} ms (numpy),"
        f" {r['phi_without_plans_default_median_ms']:.3f} ms (default backend);"
        f" with / without (numpy): {r['phi_with_vs_without_plans_median']:.1f}x (medians; CPU time: with"
        f" {r['phi_with_plans_cpu_median_ms']:.3f} ms, without {r['phi_without_plans_numpy_cpu_median_ms']:.3f} ms)",
    ]


def report(r: dict) -> str:
    """Human-readable figures."""
    lines = [
        f"shield benchmark (batch {r['batch']}, control period ε = {r['control_period_s']} s; medians; "
        f"{r['cpu_count']} cores, load average {r['load_average_1min']:.1f} at the start)",
        f"  pass-through baseline (clip)      {r['baseline_clip_s'] * 1e3:9.3f} ms / batch",
        f"  Φ fast path, numpy reference  {r['phi_fast_decisions_per_s']:12.3e} decisions/s"
        f"  {r['phi_fast_s'] * 1e3:8.2f} ms/batch = {r['phi_fast_fraction_of_period']:.3f} ε"
        f"  ({r['phi_fast_vs_baseline']:.0f}x baseline; best of repeats {r['phi_fast_best_decisions_per_s']:.3e}/s;"
        f" by CPU time {r['phi_fast_cpu_decisions_per_s']:.3e}/s)",
        f"  Φ checked, numpy reference    {r['phi_checked_decisions_per_s']:12.3e} decisions/s"
        f"  {r['phi_checked_s'] * 1e3:8.2f} ms/batch = {r['phi_checked_fraction_of_period']:.3f} ε",
    ]
    if "phi_compiled_s" in r:
        lines += [
            f"  Φ fast path, compiled (numba, one core) {r['phi_compiled_decisions_per_s']:12.3e} decisions/s"
            f"  {r['phi_compiled_s'] * 1e3:8.3f} ms/batch = {r['phi_compiled_vs_numpy']:.1f}x the numpy path"
            f" ({r['phi_compiled_numpy_same_rounds_decisions_per_s']:.3e}/s in the same interleaved rounds);"
            f" by CPU time {r['phi_compiled_cpu_decisions_per_s']:.3e}/s ="
            f" {r['phi_compiled_vs_numpy_cpu']:.1f}x the numpy path's CPU time; bit-identical (tests)",
            f"  Φ checked, compiled (numpy validation + kernel) {r['phi_compiled_checked_decisions_per_s']:12.3e} decisions/s",
        ]
    else:
        lines.append("  Φ compiled: numba not installed or CAVSHIELD_NO_NUMBA set (numpy reference only)")
    lines += [
        f"  scene Φ (30 CAVs/scene), numpy {r['scene_decisions_per_s']:10.3e} decisions/s  {r['scene_s'] * 1e3:8.2f} ms"
        f" = {r['scene_fraction_of_period']:.3f} ε; default backend ({r['phi_backend']})"
        f" {r['scene_default_backend_decisions_per_s']:10.3e} decisions/s  ({r['scene_rounds']} re-evaluation rounds,"
        f" {r['scene_lane_changes_per_scene']:.1f} lane changes per scene: random proposals, a worst case)",
        f"  single decision (analytic, {r['phi_backend']})  median {r['single_median_ms']:.3f} ms"
        f"  p99 {r['single_p99_ms']:.3f} ms = {r['single_p99_fraction_of_period']:.4f} ε"
        f"  (CPU time: median {r['single_cpu_median_ms']:.3f}, p99 {r['single_cpu_p99_ms']:.3f} ms)",
    ]
    if "mpc_median_ms" in r:
        lines += [
            f"  MPC lane-change verification  median {r['mpc_median_ms']:.3f} ms  p99 {r['mpc_p99_ms']:.3f} ms"
            f" = {r['mpc_p99_fraction_of_period']:.4f} ε  (accepted {100 * r['mpc_accept_rate']:.0f} % of rule-1..3"
            f" cases; CPU time: median {r['mpc_cpu_median_ms']:.3f}, p99 {r['mpc_cpu_p99_ms']:.3f} ms)",
            f"  MPC verification, nonlinear form (casadi + ipopt)  median {r['mpc_ipopt_median_ms']:.2f} ms"
            f"  p99 {r['mpc_ipopt_p99_ms']:.2f} ms",
            f"  lane-change QP per solve ({r['qp_cases']} cases, medians over {r['qp_repeats']} repeats):"
            f" OSQP path median {r['qp_osqp_median_ms']:.3f} ms  p99 {r['qp_osqp_p99_ms']:.3f} ms (1x);"
            f" cvxpy reference (Clarabel) median {r['qp_cvxpy_median_ms']:.3f} ms"
            f" ({r['qp_cvxpy_vs_osqp_median']:.1f}x OSQP)  p99 {r['qp_cvxpy_p99_ms']:.3f} ms"
            f" ({r['qp_cvxpy_vs_osqp_p99']:.1f}x OSQP); same feasibility verdict in"
            f" {100 * r['qp_feasibility_agreement']:.0f} % of solves",
        ]
    lines += plan_report(r)
    targets = [f">= 1e6 decisions/s numpy: {'met' if r['phi_fast_decisions_per_s'] >= 1e6 else 'NOT met'}"]
    if "phi_compiled_s" in r:
        targets.append(f">= 1e7 compiled: {'met' if r['phi_compiled_decisions_per_s'] >= 1e7 else 'NOT met'}")
    if "mpc_p99_ms" in r:
        targets.append(f"MPC p99 <= 10 ms: {'met' if r['mpc_p99_ms'] <= 10 else 'NOT met'}")
    if "plan_p99_ms" in r:
        targets.append(f"planner p99 <= 10 ms: {'met' if r['plan_p99_ms'] <= 10 else 'NOT met'}")
    lines.append("  targets (on medians, batch 10^4 on one core): " + "; ".join(targets))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    parser.add_argument("--batch", type=int, default=10_000, help="batch size of the throughput runs")
    parser.add_argument("--repeats", type=int, default=20, help="repeats per throughput median")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random inputs")
    parser.add_argument("--qp-repeats", type=int, default=5, help="repeats of the OSQP / cvxpy QP timing")
    parser.add_argument("--phi-only", action="store_true", help="only Φ's throughput (skip the MPC and the QP)")
    parser.add_argument("--plans-only", action="store_true", help="only the lane-change planner vs the fixed rule")
    args = parser.parse_args(argv)
    from cavshield.shield.files import require_output_folder

    require_output_folder(parser, args.json, "--json")  # a missing folder fails now, not after the work
    if args.batch < 30 or args.repeats < 1 or args.qp_repeats < 1:
        raise SystemExit("--batch must be >= 30, --repeats >= 1 and --qp-repeats >= 1")
    if args.plans_only:
        params = ShieldParams()
        r = {"control_period_s": params.control_period, "load_average_1min": os.getloadavg()[0]}
        r |= plan_figures(params, args.seed)
        print(f"shield benchmark, planner part (load average {r['load_average_1min']:.1f} at the start)")
        print("\n".join(plan_report(r)))
        print(
            f"  target: planner p99 <= 10 ms: {'met' if r['plan_p99_ms'] <= 10 else 'NOT met'} (wall time);"
            f" {'met' if r['plan_cpu_p99_ms'] <= 10 else 'NOT met'} (CPU time)"
        )
        if args.json:
            write_json_atomic(args.json, r)
        return 0
    r = run(batch=args.batch, repeats=args.repeats, seed=args.seed, qp_repeats=args.qp_repeats, phi_only=args.phi_only)
    print(report(r))
    if args.json:
        write_json_atomic(args.json, r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
