"""Grid check of lane changes: Φ on a three-lane road, the ego in the middle lane proposing CL.

Axes (:class:`cavshield.verify.config.GridSpec` ``lc_*``)::

    target lane:   follower --->  g_f   [ego moves in] --->  g_t  leader_t --->
    source lane:                         ego --->            g_s  leader_s --->

ego speed v_e, source leader (g_s, v_s), target leader (g_t, v_t), target follower (g_f, v_f): ``lc_n_speed``
speeds in [0, speed_max] and ``lc_n_gap`` gaps in [0, lc_gap_max] plus "absent" (+inf) per gap axis.
The lane to the right is empty. Checked on the ground truth (:mod:`cavshield.verify.kinematics`):

* ``lane_change_period``: where Φ executes CL, the applied acceleration keeps headway > D_s at every
  sampled instant of the period and the invariant at its end w.r.t. *both* leaders (the ego occupies
  both lanes), under every bang-bang corner of the leaders;
* ``lane_change_manoeuvre`` (Lemma L8, rule 1): braking at -b_normal for T_lc + ρ, then at b_ego to a
  standstill, keeps every headway > D_s w.r.t. both leaders braking at b_other to a standstill -- the
  lane change can be completed in the normal range; the minimum over all time is exact (the headway is
  piecewise quadratic: its minimum is at a breakpoint or where the relative speed crosses zero);
* ``lane_change_follower`` (rule 2, RSS cut-in): the target follower, accelerating at a_other_max for its
  response time ρ_f and then braking at b_f, keeps follower_min_headway behind the ego braking at b_ego
  (exact minimum over all time);
* ``lane_keep_period``: where Φ executes KL instead, the period check w.r.t. the source leader;
* ``lane_change_plan`` (with ``shield.lane_change_plans``; ``GridSpec.lc_plan_samples`` points per chunk
  and desired acceleration, drawn among those where the fixed-profile rule keeps the ego in lane): the
  planner (:class:`cavshield.shield.lane_change_planner.LaneChangePlanner`) plans the change (points where
  no plan can pass step 0 are skipped), and every
  accepted plan a_0..a_{N-1} is checked step by step on its exact roll-out against the planning prediction
  (:func:`plan_margins`), with the oracle's own kinematics: at every step k the period check w.r.t. both
  leaders from their predicted state (every bang-bang corner of [-b_other, a_other_max] over the period,
  headway > D_s at every sampled instant and the invariant at its end), the RSS cut-in check of the
  target follower from its predicted state (exact all-time minimum), and the invariant w.r.t. the target
  leader at the manoeuvre's end.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from cavshield.shield.actions import Behaviour
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import NUM_ROLES, Role, ShieldInput
from cavshield.shield.reachability import Box
from cavshield.verify.config import GridSpec, VerifyConfig
from cavshield.verify.kinematics import ORACLE_TOLERANCE, advance, advance_bang_bang, invariant_margin

CHECKS = ("lane_change_period", "lane_change_manoeuvre", "lane_change_follower", "lane_keep_period")
#: The planned-change check, run with ``shield.lane_change_plans`` (module docstring).
PLAN_CHECK = "lane_change_plan"


def lane_grid_shape(spec: GridSpec) -> tuple[int, ...]:
    """(v_e, g_s, v_s, g_t, v_t, g_f, v_f) axis lengths; gap axes include "absent"."""
    v, g = spec.lc_n_speed, spec.lc_n_gap + 1
    return (v, g, v, g, v, g, v)


def lane_grid_size(spec: GridSpec) -> int:
    """Number of lane-change grid points."""
    return math.prod(lane_grid_shape(spec))


def lane_points(start: int, stop: int, spec: GridSpec) -> dict[str, np.ndarray]:
    """States of the lane-change grid points ``start .. stop-1`` (each (P,); absent gaps are +inf)."""
    index = np.arange(start, stop, dtype=np.int64)
    axes = np.unravel_index(index, lane_grid_shape(spec))
    speeds = np.linspace(0.0, spec.speed_max, spec.lc_n_speed)
    gaps = np.append(np.linspace(0.0, spec.lc_gap_max, spec.lc_n_gap), np.inf)
    names = ("speed_ego", "gap_source", "speed_source", "gap_target", "speed_target", "gap_follower", "speed_follower")
    return {name: (gaps if name.startswith("gap") else speeds)[axis] for name, axis in zip(names, axes)}


def lane_change_input(points: dict[str, np.ndarray], desired: float) -> ShieldInput:
    """Φ's input: ego in lane 1 of 3, proposing CL; the right lane empty (exact point boxes)."""
    size = points["speed_ego"].shape[0]
    gap = np.full((size, NUM_ROLES), np.inf)
    speed = np.zeros((size, NUM_ROLES))
    gap[:, Role.LEADER_SOURCE], speed[:, Role.LEADER_SOURCE] = points["gap_source"], points["speed_source"]
    gap[:, Role.LEADER_LEFT], speed[:, Role.LEADER_LEFT] = points["gap_target"], points["speed_target"]
    gap[:, Role.FOLLOWER_LEFT], speed[:, Role.FOLLOWER_LEFT] = points["gap_follower"], points["speed_follower"]
    ones = np.ones(size, dtype=np.int64)
    return ShieldInput(
        speed=points["speed_ego"],
        lane=ones,
        n_lanes=3 * ones,
        running=0 * ones,
        gap=Box(gap, gap.copy()),
        neighbour_speed=Box(speed, speed.copy()),
        proposed=ones * int(Behaviour.CL),
        desired_accel=np.full(size, desired),
    )


def min_gap_all_time(
    gap: np.ndarray,
    v_rear: np.ndarray,
    a_rear_first: np.ndarray,
    switch: np.ndarray,
    a_rear_second: np.ndarray,
    v_front: np.ndarray,
    brake_front: float,
) -> np.ndarray:
    """Exact min over t >= 0 of the headway [m] between a rear vehicle with a two-phase profile and a front
    vehicle braking at ``brake_front`` to a standstill (``a_rear_second < 0``: the rear stops too).

    The headway g + X_front(t) - X_rear(t) is piecewise quadratic; its derivative v_front(t) - v_rear(t)
    is piecewise linear between the breakpoints (switch, stop times). The minimum is at a breakpoint, at
    t = 0, at the final standstill, or where the derivative crosses zero upwards inside a piece.

    >>> float(min_gap_all_time(np.array(30.0), np.array(20.0), np.array(0.0), np.array(1.0), np.array(-6.0),
    ...                        np.array(20.0), 6.0))  # same speed, the rear reacts 1 s late: 30 - 20 = 10 m
    10.0
    """

    def speed_rear(t):
        _, v = advance_bang_bang(v_rear, a_rear_first, a_rear_second, switch, t)
        return v

    def headway(t):
        x_r, _ = advance_bang_bang(v_rear, a_rear_first, a_rear_second, switch, t)
        x_f, _ = advance(v_front, -brake_front, t)
        return gap + x_f - x_r

    with np.errstate(divide="ignore", invalid="ignore"):
        stop_first = np.where(a_rear_first < 0, v_rear / np.where(a_rear_first < 0, -a_rear_first, 1.0), np.inf)
        stop_first = np.where(stop_first < switch, stop_first, np.inf)
        v_switch = np.maximum(v_rear + a_rear_first * switch, 0.0)
        stop_second = switch + v_switch / -a_rear_second
        stop_front = v_front / brake_front
    breakpoints = np.stack(
        [
            np.zeros_like(gap),
            np.broadcast_to(switch, gap.shape),
            stop_first,
            np.broadcast_to(stop_second, gap.shape),
            np.broadcast_to(stop_front, gap.shape),
        ],
        -1,
    )
    final = np.nanmax(np.where(np.isfinite(breakpoints), breakpoints, 0.0), axis=-1)
    breakpoints = np.sort(np.where(np.isfinite(breakpoints), breakpoints, final[..., None]), axis=-1)
    best = headway(final)
    for i in range(breakpoints.shape[-1]):
        best = np.minimum(best, headway(breakpoints[..., i]))
    for i in range(breakpoints.shape[-1] - 1):
        t0, t1 = breakpoints[..., i], breakpoints[..., i + 1]
        d0 = advance(v_front, -brake_front, t0)[1] - speed_rear(t0)
        d1 = advance(v_front, -brake_front, t1)[1] - speed_rear(t1)
        crosses = (d0 < 0) & (d1 > 0) & (t1 > t0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_star = np.where(crosses, t0 + (-d0) * (t1 - t0) / np.where(crosses, d1 - d0, 1.0), t0)
        best = np.minimum(best, headway(t_star))
    return best


def _leader_table(params: ShieldParams, spec: GridSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leader travel (V, M, S) and final speed (V, M) of every grid speed under every bang-bang corner."""
    from cavshield.verify.grid import neighbour_profiles

    profiles = neighbour_profiles(params, spec)
    speeds = np.linspace(0.0, spec.speed_max, spec.lc_n_speed)
    times = params.control_period * np.arange(1, spec.substeps + 1) / spec.substeps
    a1 = np.array([p.accel_first for p in profiles])[None, :, None]
    a2 = np.array([p.accel_second for p in profiles])[None, :, None]
    switch = np.array([p.switch_time for p in profiles])[None, :, None]
    x, v = advance_bang_bang(speeds[:, None, None], a1, a2, switch, times[None, None, :])
    return speeds, x, v[:, :, -1]


def _period_margin(
    gap: np.ndarray,
    v_e: np.ndarray,
    v_l: np.ndarray,
    accel: np.ndarray,
    params: ShieldParams,
    spec: GridSpec,
    table: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> np.ndarray:
    """Smallest margin over the bang-bang corners of one leader, sampled in the period (absent: +inf)."""
    if gap.size == 0:
        return np.zeros(0)
    speeds, table_x, table_v = table
    present = np.isfinite(gap)
    g = np.where(present, gap, 1e9)
    times = params.control_period * np.arange(1, spec.substeps + 1) / spec.substeps
    x_e, s_e = advance(v_e[:, None], accel[:, None], times[None, :])  # (n, S)
    k = np.searchsorted(speeds, v_l)
    headway = g[:, None, None] + table_x[k] - x_e[:, None, :]  # (n, M, S)
    slack = invariant_margin(headway[:, :, -1], s_e[:, -1:], table_v[k], params)  # (n, M)
    best = np.min(np.minimum(np.min(headway, axis=2) - params.min_headway, slack), axis=1)
    return np.where(present, best, np.inf)


def lane_checks(points: dict[str, np.ndarray], config: VerifyConfig):
    """Yield ``(check, desired, mask, margin, behaviour, accel)`` for every check of :data:`CHECKS` and every
    desired acceleration (a_max, -b_normal); ``margin`` (P,) is +inf outside ``mask``."""
    params, spec = config.shield, config.grid
    size = points["speed_ego"].shape[0]
    table = _leader_table(params, spec)
    hold = params.lane_change_duration + params.response_time
    for desired in (params.accel_max, -params.brake_normal):
        decision = map_actions(lane_change_input(points, desired), params, check=False)
        behaviour, accel = decision.behaviour, decision.accel
        changes = np.flatnonzero(behaviour == int(Behaviour.CL))
        keeps = np.flatnonzero(behaviour == int(Behaviour.KL))

        def on(index: np.ndarray, values: np.ndarray) -> np.ndarray:
            out = np.full(size, np.inf)
            out[index] = values
            return out

        def mask(index: np.ndarray) -> np.ndarray:
            out = np.zeros(size, dtype=bool)
            out[index] = True
            return out

        sub = {k: v[changes] for k, v in points.items()}
        m_source = _period_margin(
            sub["gap_source"], sub["speed_ego"], sub["speed_source"], accel[changes], params, spec, table
        )
        m_target = _period_margin(
            sub["gap_target"], sub["speed_ego"], sub["speed_target"], accel[changes], params, spec, table
        )
        yield (
            "lane_change_period",
            desired,
            mask(changes),
            on(changes, np.minimum(m_source, m_target)),
            behaviour,
            accel,
        )
        m_keep = _period_margin(
            points["gap_source"][keeps],
            points["speed_ego"][keeps],
            points["speed_source"][keeps],
            accel[keeps],
            params,
            spec,
            table,
        )
        yield "lane_keep_period", desired, mask(keeps), on(keeps, m_keep), behaviour, accel
        n = changes.size
        manoeuvre = np.full(n, np.inf)
        for gap_key, speed_key in (("gap_source", "speed_source"), ("gap_target", "speed_target")):
            gap = sub[gap_key]
            present = np.isfinite(gap)
            low = min_gap_all_time(
                np.where(present, gap, 1e9),
                sub["speed_ego"],
                np.full(n, -params.brake_normal),
                np.full(n, hold),
                np.full(n, -params.brake_ego),
                sub[speed_key],
                params.brake_other,
            )
            manoeuvre = np.minimum(manoeuvre, np.where(present, low - params.min_headway, np.inf))
        yield "lane_change_manoeuvre", desired, mask(changes), on(changes, manoeuvre), behaviour, accel
        f_gap = sub["gap_follower"]
        f_present = np.isfinite(f_gap)
        follower = min_gap_all_time(
            np.where(f_present, f_gap, 1e9),
            sub["speed_follower"],
            np.full(n, params.accel_other_max),
            np.full(n, params.follower_response_time),
            np.full(n, -params.follower_brake),
            sub["speed_ego"],
            params.brake_ego,
        )
        yield (
            "lane_change_follower",
            desired,
            mask(changes),
            on(changes, np.where(f_present, follower - params.follower_min_headway, np.inf)),
            behaviour,
            accel,
        )


def _corner_margin(
    gap: np.ndarray, v_e: np.ndarray, v_l: np.ndarray, accel: np.ndarray, params: ShieldParams, spec: GridSpec
) -> np.ndarray:
    """:func:`_period_margin` for arbitrary (off-grid) leader speeds ``v_l``: the smallest margin [m] over the
    bang-bang corners of the leader in one period (absent gap: +inf)."""
    from cavshield.verify.grid import neighbour_profiles

    profiles = neighbour_profiles(params, spec)
    present = np.isfinite(gap)
    g = np.where(present, gap, 1e9)
    times = params.control_period * np.arange(1, spec.substeps + 1) / spec.substeps
    a1 = np.array([q.accel_first for q in profiles])[None, :, None]
    a2 = np.array([q.accel_second for q in profiles])[None, :, None]
    switch = np.array([q.switch_time for q in profiles])[None, :, None]
    x_l, w_l = advance_bang_bang(v_l[:, None, None], a1, a2, switch, times[None, None, :])  # (n, M, S)
    x_e, s_e = advance(v_e[:, None], accel[:, None], times[None, :])  # (n, S)
    headway = g[:, None, None] + x_l - x_e[:, None, :]
    slack = invariant_margin(headway[:, :, -1], s_e[:, -1:], w_l[:, :, -1], params)
    best = np.min(np.minimum(np.min(headway, axis=2) - params.min_headway, slack), axis=1)
    return np.where(present, best, np.inf)


def plan_margins(
    accel: np.ndarray, speed: float, nb: Any, params: ShieldParams, spec: GridSpec, config: Any = None
) -> np.ndarray:
    """Per-step margins [m] ``(N + 1,)`` of a planned lane change (module docstring, ``lane_change_plan``):
    entry k < N is the smallest margin of step k over the source and target leaders and the target follower,
    entry N the target leader's invariant and the follower's cut-in margin at the end. Independent of the
    shield's predicates: the ego's roll-out and every neighbour's motion use the oracle's kinematics
    (:mod:`cavshield.verify.kinematics`); only the prediction of the neighbours' states at t_k is the planner's
    (:func:`cavshield.shield.lane_change_plan.predicted_leader` / ``predicted_follower``).

    Args:
        accel: ``(N,)`` the plan. [m/s^2]
        speed: ego speed at the start. [m/s]
        nb: :class:`cavshield.shield.lane_change_plan.Neighbours` (point values; the follower not shielded).
        config: the planner's :class:`cavshield.shield.lane_change_plan.PlanConfig` (None: its defaults).
    """
    from cavshield.shield.lane_change_plan import PlanConfig, predicted_follower, predicted_leader

    config = PlanConfig() if config is None else config
    accel = np.asarray(accel, dtype=np.float64)
    n, dt = accel.size, params.control_period
    t = np.arange(n + 1) * dt
    s, v = np.zeros(n + 1), np.zeros(n + 1)
    s[0], v[0] = 0.0, float(speed)
    for k in range(n):  # the exact roll-out, speed clamped at 0 (advance)
        travel, v[k + 1] = advance(v[k], accel[k], dt)
        s[k + 1] = s[k] + travel
    margin = np.full(n + 1, np.inf)
    for gap, v_l in ((nb.source_gap, nb.source_speed), (nb.target_gap, nb.target_speed)):
        if np.isposinf(gap):
            continue
        g_l, w_l = predicted_leader(gap, v_l, t, config.planning_brake)
        margin[:n] = np.minimum(margin[:n], _corner_margin(g_l[:n] - s[:n], v[:n], w_l[:n], accel, params, spec))
    if not np.isposinf(nb.target_gap):
        g_l, w_l = predicted_leader(nb.target_gap, nb.target_speed, t, config.planning_brake)
        margin[n] = min(margin[n], float(invariant_margin(g_l[n] - s[n], v[n], w_l[n], params)))
    if not np.isposinf(nb.follower_gap):
        x_f, w_f = predicted_follower(nb.follower_speed, t, config.follower_accel)
        low = min_gap_all_time(
            nb.follower_gap + s - x_f,
            w_f,
            np.full(n + 1, params.accel_other_max),
            np.full(n + 1, params.follower_response_time),
            np.full(n + 1, -params.follower_brake),
            v,
            params.brake_ego,
        )
        margin = np.minimum(margin, low - params.follower_min_headway)
    return margin


def plan_checks(points: dict[str, np.ndarray], config: VerifyConfig, seed: int, planner: Any = None):
    """Yield ``(PLAN_CHECK, desired, mask, margin, behaviour, accel)`` per desired acceleration: up to
    ``lc_plan_samples`` points (in an order seeded by ``seed``) where the fixed-profile rule keeps the ego in
    lane and some plan can pass step 0 (``LaneChangePlanner.step_zero_possible``) are planned; ``mask`` marks the accepted plans, ``margin`` their smallest :func:`plan_margins` (+inf elsewhere),
    ``behaviour`` CL there and ``accel`` their first acceleration. ``planner``: the
    :class:`cavshield.shield.lane_change_planner.LaneChangePlanner`; default: a fresh one on ``config.shield``
    per point (its OSQP workspaces then hold no other point's setup, so a saved case replays exactly)."""
    from cavshield.shield.lane_change_plan import Neighbours
    from cavshield.shield.lane_change_planner import LaneChangePlanner

    params, spec = config.shield, config.grid
    size = points["speed_ego"].shape[0]
    rng = np.random.default_rng(seed)
    screen = LaneChangePlanner(params) if planner is None else planner  # step_zero_possible needs no solver
    for desired in (params.accel_max, -params.brake_normal):
        decision = map_actions(lane_change_input(points, desired), params, check=False)
        behaviour, accel = np.array(decision.behaviour), np.array(decision.accel, dtype=np.float64)
        refused = rng.permutation(np.flatnonzero(behaviour == int(Behaviour.KL)))
        mask = np.zeros(size, dtype=bool)
        margin = np.full(size, np.inf)
        planned = 0
        for p in refused:  # one QP per sampled point, until lc_plan_samples are planned
            if planned >= spec.lc_plan_samples:
                break
            nb = Neighbours(
                float(points["gap_source"][p]),
                float(points["speed_source"][p]),
                float(points["gap_target"][p]),
                float(points["speed_target"][p]),
                float(points["gap_follower"][p]),
                float(points["speed_follower"][p]),
            )
            speed = float(points["speed_ego"][p])
            if not screen.step_zero_possible(speed, nb):  # no plan can pass step 0: not a sample
                continue
            planned += 1
            solver = LaneChangePlanner(params) if planner is None else planner
            plan = solver.plan(speed, desired, nb)
            if not plan.accepted:
                continue
            mask[p] = True
            margin[p] = float(np.min(plan_margins(plan.accel, speed, nb, params, spec, solver.config)))
            behaviour[p], accel[p] = int(Behaviour.CL), float(plan.accel[0])
        yield PLAN_CHECK, desired, mask, margin, behaviour, accel


def _lane_case(
    points: dict[str, np.ndarray],
    p: int,
    check: str,
    desired: float,
    margin: np.ndarray,
    behaviour: np.ndarray,
    accel: np.ndarray,
) -> dict[str, Any]:
    """The report entry of grid point ``p`` of one check: its coordinates, behaviour, accel and margin."""
    out: dict[str, Any] = {
        "check": check,
        "lane_change": True,
        "desired_accel": desired,
        "behaviour": Behaviour(int(behaviour[p])).name,
        "accel": float(accel[p]),
        "margin": float(margin[p]),
    }
    out.update({k: float(v[p]) for k, v in points.items()})
    return out


def check_lane_chunk(config: VerifyConfig, start: int, stop: int) -> dict[str, Any]:
    """Check lane-change grid points ``start .. stop-1`` (same result layout as :func:`grid.check_chunk`)."""
    points = lane_points(start, stop, config.grid)
    counts = {c: 0 for c in CHECKS}
    violations = {c: 0 for c in CHECKS}
    state: dict[str, Any] = {"min_margin": math.inf, "min_case": None, "worst": None, "worst_margin": math.inf}
    results = lane_checks(points, config)
    if config.shield.lane_change_plans and config.grid.lc_plan_samples > 0:
        counts[PLAN_CHECK] = violations[PLAN_CHECK] = 0
        results = itertools.chain(results, plan_checks(points, config, seed=start))
    for check, desired, mask, margin, behaviour, accel in results:
        counts[check] += int(np.count_nonzero(mask))
        bad = mask & (margin <= -ORACLE_TOLERANCE)
        violations[check] += int(np.count_nonzero(bad))
        p = int(np.argmin(margin))
        if margin[p] < state["min_margin"]:
            state["min_margin"] = float(margin[p])
            state["min_case"] = _lane_case(points, p, check, desired, margin, behaviour, accel)
        if np.any(bad):
            p = int(np.argmin(np.where(bad, margin, np.inf)))
            if margin[p] < state["worst_margin"]:
                state["worst_margin"] = float(margin[p])
                state["worst"] = _lane_case(points, p, check, desired, margin, behaviour, accel)
    return {"points": points["speed_ego"].shape[0], "counts": counts, "violations": violations, **state}


def replay_lane_case(config: VerifyConfig, case: dict[str, Any]) -> bool:
    """Re-run one saved lane-change grid case; print what Φ does; return whether it still violates."""
    names = ("speed_ego", "gap_source", "speed_source", "gap_target", "speed_target", "gap_follower", "speed_follower")
    points = {name: np.array([float(case[name])]) for name in names}
    print("lane-change case: " + ", ".join(f"{name} {case[name]!r}" for name in names))
    results = plan_checks(points, config, seed=0) if case["check"] == PLAN_CHECK else lane_checks(points, config)
    for check, desired, mask, margin, behaviour, accel in results:
        if check == case["check"] and desired == case["desired_accel"]:
            print(
                f"  desired {desired!r} m/s^2 -> {Behaviour(int(behaviour[0])).name} at {float(accel[0])!r} m/s^2; "
                f"{check} margin {float(margin[0]):.9g} m"
            )
            return bool(mask[0] and margin[0] <= -ORACLE_TOLERANCE)
    return False
