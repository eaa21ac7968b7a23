"""Tests of cavshield.shield.mpc (and mpc_problem, mpc_reference): accepted plans pass the exact per-step check; lateral manoeuvre; fallback; config."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield import ops
from cavshield.shield.actions import Behaviour
from cavshield.shield.lane_change import lane_change_leader_safe
from cavshield.shield.mapping import map_actions
from cavshield.shield.mpc import LaneChangeMPC, plan_is_safe
from cavshield.shield.mpc_problem import MPCConfig, lane_change_cost, rollout
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import make_input
from cavshield.shield.reachability import Box
from tests.strategies import exact_params, finite_floats, speeds

P = ShieldParams()
F = Fraction
MPC = LaneChangeMPC(P)


def exact_rollout(v0: Fraction, accel: list[Fraction], dt: Fraction) -> tuple[list[Fraction], list[Fraction]]:
    """Exact double integrator with the speed clamped at 0, in rationals."""
    s, v = [F(0)], [v0]
    for a in accel:
        v_end = v[-1] + a * dt
        if v_end >= 0:
            s.append(s[-1] + dt * (v[-1] + v_end) / 2)
            v.append(v_end)
        else:
            s.append(s[-1] + v[-1] * v[-1] / (2 * -a))
            v.append(F(0))
    return s, v


def leader(gap: float, width: float, speed: float, speed_width: float) -> tuple[Box, Box]:
    return Box(gap, gap + width), Box(speed, speed + speed_width)


@settings(max_examples=40, deadline=None)
@given(
    speeds(35.0),
    finite_floats(-3, 3),
    finite_floats(15, 160),
    finite_floats(0, 2),
    speeds(35.0),
    finite_floats(0, 1),
    st.one_of(st.just(np.inf), finite_floats(15, 160)),
    speeds(35.0),
)
def test_accepted_plans_pass_the_exact_check(v0, desired, g_s, w, v_s, vw, g_t, v_t):
    """Every plan the MPC accepts passes the per-step predicate in exact rational arithmetic."""
    src_gap, src_speed = leader(g_s, w, v_s, vw)
    tgt_gap, tgt_speed = (Box(np.inf, np.inf), Box(0.0, 0.0)) if np.isinf(g_t) else leader(g_t, w, v_t, vw)
    plan = MPC.plan(v0, desired, src_gap, src_speed, tgt_gap, tgt_speed)
    if not plan.accepted:
        return
    ep = exact_params(P)
    accel = [F(float(a)) for a in plan.accel]
    pos, vel = exact_rollout(F(v0), accel, ep.control_period)
    gaps = [Box(F(g_s), None), Box(None if np.isinf(g_t) else F(g_t), None)]
    spds = [Box(F(v_s), None), Box(F(v_t), None)]
    assert plan_is_safe(pos, vel, accel, gaps, spds, gaps[1], spds[1], ep, ops.EXACT, F(0))


@settings(max_examples=40, deadline=None)
@given(speeds(35.0), finite_floats(15, 160), speeds(35.0), finite_floats(15, 160), speeds(35.0))
def test_rule_one_implies_a_verified_plan(v0, g_s, v_s, g_t, v_t):
    """Where rule 1 holds for both leaders, the MPC always returns an accepted plan (QP or braking fallback)."""
    if not (
        bool(lane_change_leader_safe(g_s, v0, v_s, P, margin=P.numeric_margin))
        and bool(lane_change_leader_safe(g_t, v0, v_t, P, margin=P.numeric_margin))
    ):
        return
    plan = MPC.plan(v0, 0.0, Box.point(g_s), Box.point(v_s), Box.point(g_t), Box.point(v_t))
    assert plan.accepted, plan.source


def test_free_road_plan_is_a_lane_change():
    """On a free road the QP plan moves 4 m sideways, rest to rest, within the lateral bound."""
    plan = MPC.plan(25.0, 1.0, Box.point(np.inf), Box.point(0.0), Box.point(np.inf), Box.point(0.0))
    assert plan.accepted and plan.source == "qp"
    assert plan.lateral[-1] == pytest.approx(4.0, abs=1e-3)
    lateral_speed = np.cumsum(plan.lateral_accel) * P.control_period
    assert lateral_speed[-1] == pytest.approx(0.0, abs=1e-3)
    assert np.all(np.abs(plan.lateral_accel) <= MPCConfig().lateral_accel_max + 1e-6)
    np.testing.assert_allclose(plan.accel, 1.0, atol=1e-3)  # tracks the desired acceleration


def exact_recheck(plan, v0, source, target) -> bool:
    """The plan re-checked per step in exact rationals (independent rollout), leaders given as (gap, speed)."""
    ep = exact_params(P)
    accel = [F(float(a)) for a in plan.accel]
    pos, vel = exact_rollout(F(v0), accel, ep.control_period)
    gaps = [Box(F(source[0]), None), Box(F(target[0]), None)]
    spds = [Box(F(source[1]), None), Box(F(target[1]), None)]
    return plan_is_safe(pos, vel, accel, gaps, spds, gaps[1], spds[1], ep, ops.EXACT, F(0))


def test_slow_leader_rejects_then_forces_braking_plan():
    """A 30 m/s ego behind a 20 m/s leader: at 50 m no plan exists, at 120 m the accepted plan brakes.

    Rule 1 (braking at -b_normal = -3 for T_lc + rho = 2.1 s, then -6): the ego needs
    30*2.1 - 1.5*2.1^2 + (30 - 6.3)^2/12 = 103.2 m to stop, the leader 20^2/12 = 33.3 m, so the gap must
    exceed 18.5 + 103.2 - 33.3 = 88.4 m: 50 m fails, 120 m passes.
    """
    rejected = MPC.plan(30.0, 2.0, Box.point(50.0), Box.point(20.0), Box.point(100.0), Box.point(30.0))
    assert not rejected.accepted
    plan = MPC.plan(30.0, 2.0, Box.point(120.0), Box.point(20.0), Box.point(200.0), Box.point(30.0))
    assert plan.accepted
    assert plan.accel.min() < 0  # the desired +2 m/s^2 cannot be held behind the slower leader
    assert exact_recheck(plan, 30.0, (120.0, 20.0), (200.0, 30.0))


@pytest.mark.parametrize("bad_gap", [np.nan, -np.inf])
def test_non_finite_gaps_are_never_certified(bad_gap):
    """NaN or -inf gaps raise on plan() and are never accepted by plan_is_safe or the verifier."""
    with pytest.raises(ValueError, match="gap"):
        MPC.plan(30.0, 0.0, Box(bad_gap, bad_gap), Box.point(20.0), Box.point(100.0), Box.point(30.0))
    free = MPC.plan(25.0, 0.0, Box.point(np.inf), Box.point(0.0), Box.point(np.inf), Box.point(0.0))
    assert free.accepted
    for leaders in ([Box(bad_gap, bad_gap), Box.point(np.inf)], [Box.point(np.inf), Box(bad_gap, bad_gap)]):
        assert not plan_is_safe(
            free.position, free.speed, free.accel, leaders, [Box.point(20.0)] * 2, leaders[1], Box.point(20.0), P
        )
    inputs = make_input(
        np.array([25.0]), np.array([int(Behaviour.CL)]), left_leader_gap=np.array([bad_gap]), left_leader_speed=25.0
    )
    assert not MPC.verifier()(np.array([0]), inputs, int(Behaviour.CL)).any()


def test_negative_speed_is_refused():
    """A negative ego speed raises ValueError naming the speed."""
    with pytest.raises(ValueError, match="speed"):
        MPC.plan(-30.0, 0.0, Box.point(np.inf), Box.point(0.0), Box.point(np.inf), Box.point(0.0))


def test_infeasible_is_rejected():
    """A stopped car 20 m ahead in the target lane: no plan is accepted."""
    plan = MPC.plan(25.0, 0.0, Box.point(np.inf), Box.point(0.0), Box.point(20.0), Box.point(0.0))
    assert not plan.accepted


def test_rollout_clamps_at_zero():
    """rollout stops the ego inside a step: 1 m/s braking at 3 m/s^2 stops after 1/6 m."""
    s, v = rollout(1.0, np.array([-3.0, -3.0]), 0.5)
    assert v[1] == 0.0 and s[1] == pytest.approx(1 / 6) and s[2] == pytest.approx(1 / 6)


def test_verifier_in_map_actions():
    """With the MPC as rule-4 verifier, a free-road CL is kept and a blocked one falls back to KL."""
    verifier = MPC.verifier()
    d = map_actions(
        make_input(
            np.array([25.0, 25.0]),
            np.array([int(Behaviour.CL)] * 2),
            left_leader_gap=np.array([np.inf, 200.0]),
            left_leader_speed=25.0,
        ),
        P,
        lane_change_verifier=verifier,
    )
    assert d.behaviour.tolist() == [int(Behaviour.CL)] * 2
    # A stopped car 20 m ahead in the left lane: CL is rejected, the free own lane keeps KL.
    d = map_actions(
        make_input(
            np.array([25.0]), np.array([int(Behaviour.CL)]), left_leader_gap=np.array([20.0]), left_leader_speed=0.0
        ),
        P,
        lane_change_verifier=verifier,
    )
    assert d.behaviour.tolist() == [int(Behaviour.KL)]
    assert d.changed.tolist() == [True]


def test_config_validation():
    """Bad MPC settings and a lane-change time that is not a whole number of periods raise ValueError."""
    with pytest.raises(ValueError, match="lateral_accel_max"):
        MPCConfig(lateral_accel_max=0.0)
    with pytest.raises(ValueError, match="lane_change_duration"):
        LaneChangeMPC(ShieldParams(lane_change_duration=2.05))


def test_ipopt_form_agrees_with_the_qp_form():
    """The nonlinear (casadi + ipopt) form accepts the same lane changes, and its plans pass the exact check."""
    nlp = LaneChangeMPC(P, MPCConfig(solver="ipopt"))
    ep = exact_params(P)
    cases = [
        (25.0, 1.0, 120.0, 25.0, 150.0, 25.0),
        (30.0, 0.0, 48.0, 30.0, 48.0, 30.0),
        (20.0, 2.0, 60.0, 15.0, 80.0, 20.0),
        (25.0, 0.0, 30.0, 0.0, 200.0, 30.0),
    ]
    for v0, desired, g_s, v_s, g_t, v_t in cases:
        boxes = (Box.point(g_s), Box.point(v_s), Box.point(g_t), Box.point(v_t))
        qp, nl = MPC.plan(v0, desired, *boxes), nlp.plan(v0, desired, *boxes)
        assert qp.accepted == nl.accepted, (v0, g_s, qp.source, nl.source)
        if nl.accepted:
            accel = [F(float(a)) for a in nl.accel]
            pos, vel = exact_rollout(F(v0), accel, ep.control_period)
            gaps, spds = [Box(F(g_s), None), Box(F(g_t), None)], [Box(F(v_s), None), Box(F(v_t), None)]
            assert plan_is_safe(pos, vel, accel, gaps, spds, gaps[1], spds[1], ep, ops.EXACT, F(0))


def random_qp_instances(mpc: LaneChangeMPC, count: int, seed: int) -> list:
    """Seeded random QP data: highway states (some leaders absent), first-solve boxes or re-centred ones."""
    import dataclasses

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        v0, desired = rng.uniform(0, 35), rng.uniform(-4, 3)
        g_s, g_t = (np.inf if rng.random() < 0.2 else g for g in rng.uniform(5, 200, 2))
        v_s, v_t = rng.uniform(0, 35, 2)
        data = mpc.qp_data(v0, desired, Box.point(g_s), Box.point(v_s), Box.point(g_t), Box.point(v_t))
        if rng.random() < 0.3:  # a second-solve box: half-width 0.5 m/s around a random profile in the first box
            z = rng.uniform(data.z_lo, data.z_hi)
            vn = rng.uniform(data.vn_lo, data.vn_hi)
            data = dataclasses.replace(
                data, z_lo=np.maximum(z - 0.5, 1e-3), z_hi=z + 0.5, vn_lo=max(vn - 0.5, 0.0), vn_hi=vn + 0.5
            )
        out.append(data)
    return out


def test_cvxpy_reference_is_a_dpp_qp():
    """The cvxpy statement of the lane-change QP is a QP and DPP (canonicalised once, re-solved per decision)."""
    from cavshield.shield.mpc_reference import CvxpyLaneChangeQP

    problem = CvxpyLaneChangeQP(P).problem
    assert problem.is_qp() and problem.is_dpp()


def test_cvxpy_reference_agrees_with_the_osqp_path():
    """On seeded random instances the cvxpy reference (Clarabel) and the OSQP path agree on feasibility and,
    where feasible, on the optimal plan and cost to 1e-6 (both solved to tight tolerances: the cost is
    strongly convex, so the optimum is unique)."""
    from cavshield.shield.mpc_reference import CvxpyLaneChangeQP

    config = MPCConfig(eps=1e-10, max_iter=100_000)
    tight = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-12}
    osqp_path, reference = LaneChangeMPC(P, config), CvxpyLaneChangeQP(P, config, solver_options=tight)
    feasible = infeasible = 0
    n = osqp_path.n
    for i, data in enumerate(random_qp_instances(osqp_path, 120, seed=3)):
        x_osqp, x_ref = osqp_path.solve_qp(data), reference.solve(data)
        assert (x_osqp is None) == (x_ref is None), (i, reference.problem.status)
        if x_osqp is None:
            infeasible += 1
            continue
        feasible += 1
        np.testing.assert_allclose(x_osqp, x_ref, rtol=0, atol=1e-6, err_msg=str(i))
        cost = lane_change_cost(x_osqp[:n], x_osqp[n:], data.desired_accel, config)
        assert abs(cost - reference.objective) <= 1e-6, (i, cost, reference.objective)
    assert feasible >= 40 and infeasible >= 10  # both outcomes are exercised


def test_cvxpy_reference_re_solves_with_new_data():
    """Re-solving one cvxpy problem with new parameter values gives what a fresh problem gives (no stale data),
    also when a bound switches between a leader and none."""
    from cavshield.shield.mpc_reference import CvxpyLaneChangeQP

    with_leader = MPC.qp_data(25.0, 0.0, Box.point(60.0), Box.point(25.0), Box.point(60.0), Box.point(25.0))
    free = MPC.qp_data(7.4, -3.0, Box.point(np.inf), Box.point(0.0), Box.point(np.inf), Box.point(0.0))
    tight = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-12}
    reused = CvxpyLaneChangeQP(P, solver_options=tight)
    reused.solve(with_leader)
    x_reused = reused.solve(free)
    x_fresh = CvxpyLaneChangeQP(P, solver_options=tight).solve(free)
    assert x_reused is not None and x_fresh is not None
    np.testing.assert_allclose(x_reused, x_fresh, atol=1e-6)
    assert reused.problem.status == "optimal"


def test_lane_change_cost_is_the_osqp_objective():
    """lane_change_cost equals OSQP's objective ½xᵀPx + qᵀx plus the constant (w_track N + w_jerk) a_des²."""
    data = MPC.qp_data(20.0, 1.0, Box.point(80.0), Box.point(20.0), Box.point(90.0), Box.point(22.0))
    x = MPC.solve_qp(data)
    assert x is not None
    n, c = MPC.n, MPCConfig()
    q = np.zeros(2 * n)
    q[:n] = -2 * c.weight_track * data.desired_accel
    q[0] -= 2 * c.weight_jerk * data.desired_accel
    osqp_objective = 0.5 * x @ (MPC._p @ x) + q @ x
    constant = (c.weight_track * n + c.weight_jerk) * data.desired_accel**2
    assert lane_change_cost(x[:n], x[n:], data.desired_accel, c) == pytest.approx(osqp_objective + constant, abs=1e-9)
