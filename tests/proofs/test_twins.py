"""Twin property tests: each lemma, evaluated on the numpy functions the shield runs (floats, sampled).

Each test evaluates, with numpy, the same shield function the lemma evaluates symbolically, against
an independent exact-kinematics simulation; tolerances cover float round-off only (1e-6 m, the shield's
``numeric_margin`` scale). Counterexamples found during development are pinned with ``@example``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from cavshield.proofs.lemmas.longitudinal import rss_reference
from cavshield.proofs.model import ego_plan_travel, phi_acceleration_one_leader, speed_after, travel
from cavshield.shield import emergency as em
from cavshield.shield import lane_change as lc
from cavshield.shield import safe_distance as sd
from cavshield.shield.actions import Behaviour
from cavshield.shield.mapping import map_actions
from cavshield.shield.ops import NUMPY
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import make_input
from cavshield.shield.reachability import braking_travel
from cavshield.verify.strategies import invariant_states, leader_accel_profiles
from tests.proofs.strategies import TWIN_MAX_SPEED, ego_holds, safe_states
from tests.strategies import finite_floats, shield_params, speeds

TOL = 1e-6  # [m] float round-off allowance (the shield's numeric_margin)
SETTINGS = settings(max_examples=60, deadline=None)
DEFAULT = ShieldParams()


def _simulate(v0: float, accels: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact piecewise-constant-acceleration trajectory (speed clamped at 0): positions and speeds at k dt."""
    x, w = [0.0], [v0]
    for u in accels:
        x.append(x[-1] + float(travel(w[-1], u, dt)))
        w.append(float(speed_after(w[-1], u, dt)))
    return np.array(x), np.array(w)


def _ego_inside_the_invariant_of_two_leaders(data, params: ShieldParams) -> tuple[float, list[tuple[float, float]]]:
    """Draw an ego speed [m/s] and two leaders ``(gap [m], speed [m/s])`` with the invariant w.r.t. each:
    gap = D_s + max(0, v_e^2/(2 b_ego) - v_l^2/(2 b_other)) + slack, slack in [1 mm, 60 m]."""
    v_e = data.draw(speeds(TWIN_MAX_SPEED))
    states = []
    for _ in range(2):
        v_l = data.draw(speeds(TWIN_MAX_SPEED))
        slack = data.draw(finite_floats(1e-3, 60.0))
        gap = params.min_headway + max(0.0, v_e**2 / (2 * params.brake_ego) - v_l**2 / (2 * params.brake_other)) + slack
        states.append((gap, v_l))
    return v_e, states


def _running_change_decision(v_e: float, states: list[tuple[float, float]], desired: float, params: ShieldParams):
    """map_actions for an ego in the middle lane during a running CL: source leader ``states[0]``, target
    leader ``states[1]``, desired acceleration ``desired`` [m/s^2]."""
    (g1, v1), (g2, v2) = states
    inputs = make_input(
        v_e,
        Behaviour.CL,
        lane=1,
        n_lanes=3,
        running=Behaviour.CL,
        leader_gap=g1,
        leader_speed=v1,
        left_leader_gap=g2,
        left_leader_speed=v2,
        desired_accel=desired,
    )
    return map_actions(inputs, params)


def _assert_invariant_after_one_period(data, params: ShieldParams, states, v_e: float, accel: float) -> None:
    """The ego holding ``accel`` [m/s^2] for ε is inside the invariant w.r.t. each leader at ε, whatever
    piecewise-constant behaviour in [-b_other, a_other_max] (5 pieces) the leader drew."""
    eps = params.control_period
    x_e, v = float(travel(v_e, accel, eps)), float(speed_after(v_e, accel, eps))
    for gap, v_l in states:
        accels = data.draw(leader_accel_profiles(params, 5))
        x_l, w = _simulate(v_l, accels, eps / 5)
        assert bool(sd.invariant_holds(gap + x_l[-1] - x_e + TOL, v, w[-1], params))


@SETTINGS
@given(data=st.data(), params=shield_params(), v0=speeds(TWIN_MAX_SPEED))
def test_l1_any_admissible_neighbour_stays_ahead_of_braking(data, params, v0):
    """L1 twin: a piecewise-constant leader in [-b_other, a_other_max] is at/ahead of the braking trajectory at every step."""
    n, dt = 40, 0.1
    accels = data.draw(leader_accel_profiles(params, n))
    x, w = _simulate(v0, accels, dt)
    t = dt * np.arange(n + 1)
    b = params.brake_other
    assert np.all(x >= braking_travel(v0, b, t) - TOL)
    assert np.all(w >= np.maximum(v0 - b * t, 0.0) - TOL)
    assert np.all(x + w * w / (2 * b) >= v0 * v0 / (2 * b) - TOL)


@SETTINGS
@given(v=speeds(TWIN_MAX_SPEED), b=finite_floats(0.5, 10.0), t=finite_floats(0.0, 20.0))
def test_l1_model_braking_equals_shield_reachability(v, b, t):
    """The proofs' braking trajectory travel(v, -b, t) is the shield's reachable-set lower bound braking_travel."""
    assert np.isclose(float(travel(v, -b, t)), float(braking_travel(v, b, t)), rtol=1e-12, atol=1e-9)


@SETTINGS
@given(data=st.data(), params=shield_params())
def test_l2_stopping_point_monotone(data, params):
    """L2 twin: SP(t) = d(v, a, t) and d(v, a, 0) <= d(v, a, t) <= d(v, a, τ) for a >= -b_ego."""
    v, a, t, tau = data.draw(ego_holds(params.brake_ego, params.accel_max))
    b = params.brake_ego
    d0, dt_, dtau = (float(sd.distance_accelerate_then_brake(v, a, s, b)) for s in (0.0, t, tau))
    sp = float(travel(v, a, t)) + float(sd.stopping_distance(float(speed_after(v, a, t)), b))
    assert np.isclose(sp, dt_, rtol=1e-9, atol=1e-9)
    assert d0 <= dt_ + TOL and dt_ <= dtau + TOL
    assert np.isclose(d0, v * v / (2 * b), rtol=1e-12, atol=1e-12)


@SETTINGS
@given(data=st.data(), params=shield_params(), desired=finite_floats(-8.0, 5.0))
def test_l3_l9_closed_loop_period_with_map_actions(data, params, desired):
    """L3/L9 twin: from an invariant state, Φ's (map_actions') acceleration keeps the invariant at 20 sub-steps of the period."""
    gap, v_e, v_l = data.draw(invariant_states(params))
    decision = map_actions(
        make_input(v_e, Behaviour.KL, lane=0, n_lanes=1, leader_gap=gap, leader_speed=v_l, desired_accel=desired),
        params,
    )
    a = float(decision.accel)
    model = float(phi_acceleration_one_leader(gap, v_e, v_l, desired, params, NUMPY))
    assert np.isclose(a, model, rtol=0, atol=1e-12), "the proofs' model of Φ differs from map_actions"
    n = 20
    dt = params.control_period / n
    accels = data.draw(leader_accel_profiles(params, n))
    x_l, w = _simulate(v_l, accels, dt)
    x_e, v = _simulate(v_e, np.full(n, a), dt)
    assert a >= -params.brake_ego - 1e-12
    assert np.all(sd.invariant_holds(gap + x_l - x_e + TOL, v, w, params))


@SETTINGS
@given(data=st.data(), params=shield_params())
def test_l4_headway_every_instant_of_the_plan(data, params):
    """L4 twin: a safe a held for ρ then braking at b_ego keeps headway > D_s on a fine time grid, leader braking at b_other."""
    gap, v_e, v_l, a = data.draw(safe_states(params))
    t_end = params.response_time + (v_e + max(a, 0.0) * params.response_time) / params.brake_ego + 1.0
    t = np.linspace(0.0, t_end, 2001)
    x_e = ego_plan_travel(v_e, a, params.response_time, params.brake_ego, t)
    x_l = braking_travel(v_l, params.brake_other, t)
    assert np.all(gap + x_l - x_e > params.min_headway - TOL)


@SETTINGS
@given(data=st.data(), params=shield_params(), desired=finite_floats(-8.0, 5.0))
def test_l5_emergency_obligation(data, params, desired):
    """L5 twin: inside the invariant the envelope is non-empty and the ES acceleration is >= -b_ego and safe."""
    gap, v_e, v_l = data.draw(invariant_states(params))
    _, nonempty = sd.acceleration_envelope(gap, v_e, v_l, params.response_time, params)
    assert bool(nonempty)
    assert bool(em.emergency_obligation_holds(gap, v_e, v_l, desired, params))


@SETTINGS
@given(params=shield_params(), v_e=speeds(TWIN_MAX_SPEED), v_l=speeds(TWIN_MAX_SPEED))
def test_l6_closed_form_is_rss_plus_min_headway(params, v_e, v_l):
    """L6 twin: safe_distance(v_e, v_l, a_max, ρ) = D_s + RSS Def. 1 (independent formula), and the shield's RSS function agrees."""
    ref = float(
        rss_reference(v_e, v_l, params.response_time, params.accel_max, params.brake_ego, params.brake_other, NUMPY)
    )
    got = float(sd.safe_distance(v_e, v_l, params.accel_max, params.response_time, params))
    assert np.isclose(got, params.min_headway + ref, rtol=1e-12, atol=1e-9)
    shield_rss = float(
        lc.rss_safe_longitudinal_distance_same_direction(
            v_e, v_l, params.response_time, params.accel_max, params.brake_ego, params.brake_other
        )
    )
    assert np.isclose(shield_rss, ref, rtol=1e-12, atol=1e-9)


def test_l6_hand_anchor():
    """L6 anchor: 20 m/s both, ρ = 1 s, a = 3, b_min = 4, b_max = 6: 20 + 1.5 + 23²/8 − 20²/12 = 54.292 m."""
    assert round(float(rss_reference(20.0, 20.0, 1.0, 3.0, 4.0, 6.0, NUMPY)), 3) == 54.292


@SETTINGS
@given(
    params=shield_params(),
    v_e=speeds(TWIN_MAX_SPEED),
    v_l=speeds(TWIN_MAX_SPEED),
    extra=finite_floats(1e-3, 150.0),
    a=finite_floats(-12.0, 6.0),
)
@example(params=DEFAULT, v_e=0.0, v_l=0.0, extra=1.0, a=-1.0)  # standstill: every a < a* safe
def test_l7_safe_iff_below_sup(params, v_e, v_l, extra, a):
    """L7 twin: away from the boundary (|a - a*| > 1e-6), is_safe_distance(a) ⇔ a < a*."""
    gap = params.min_headway + extra
    sup = float(sd.max_safe_acceleration(gap, v_e, v_l, params.response_time, params))
    if abs(a - sup) <= 1e-6 * (1 + abs(sup)):
        return
    assert bool(sd.is_safe_distance(gap, v_e, v_l, a, params.response_time, params)) == (a < sup)


@SETTINGS
@given(
    data=st.data(),
    params=shield_params(),
    v_e=speeds(TWIN_MAX_SPEED),
    v_l=speeds(TWIN_MAX_SPEED),
    slack=finite_floats(1e-3, 30.0),
)
def test_l8_leader_rule_keeps_normal_braking_admissible(data, params, v_e, v_l, slack):
    """L8 twin: rule 1 ⇒ invariant now, and braking at -b_normal stays safe at every step of the manoeuvre."""
    total = params.lane_change_duration + params.response_time
    gap = float(sd.safe_distance(v_e, v_l, -params.brake_normal, total, params)) + slack
    assert bool(lc.lane_change_leader_safe(gap, v_e, v_l, params))
    assert bool(sd.invariant_holds(gap, v_e, v_l, params))
    n = int(round(params.lane_change_duration / params.control_period))
    accels = data.draw(leader_accel_profiles(params, n))
    x_l, w = _simulate(v_l, accels, params.control_period)
    x_e, v = _simulate(v_e, np.full(n, -params.brake_normal), params.control_period)
    assert np.all(sd.is_safe_distance(gap + x_l - x_e + TOL, v, w, -params.brake_normal, params.response_time, params))


@SETTINGS
@given(params=shield_params(), v_e=speeds(TWIN_MAX_SPEED), v_f=speeds(TWIN_MAX_SPEED), slack=finite_floats(1e-3, 30.0))
def test_l8_cut_in_rule_keeps_follower_behind(params, v_e, v_f, slack):
    """L8 twin: the RSS cut-in rule ⇒ the follower (a_other_max for ρ_f, then b_f) stays > D_f behind an ego braking at b_ego."""
    if params.follower_brake > params.brake_ego:
        params = ShieldParams(**{**params.__dict__, "follower_brake": params.brake_ego})
    d = float(
        lc.rss_safe_longitudinal_distance_same_direction(
            v_f, v_e, params.follower_response_time, params.accel_other_max, params.follower_brake, params.brake_ego
        )
    )
    gap_f = params.follower_min_headway + d + slack
    assert bool(lc.is_safe_cut_in(gap_f, v_e, v_f, params))
    t = np.linspace(0.0, params.follower_response_time + 60.0, 4001)
    x_f = ego_plan_travel(v_f, params.accel_other_max, params.follower_response_time, params.follower_brake, t)
    x_e = braking_travel(v_e, params.brake_ego, t)
    assert np.all(gap_f + x_e - x_f > params.follower_min_headway - TOL)


def test_nc1_brake_order_counterexample_numerically():
    """NC1 twin: with b_ego = 8 > b_other = 6 the formula certifies a gap whose braking headway dips below D_s.

    v_e = 30, v_l = 28: required gap D_s + max(0, 900/16 - 784/12) = D_s (the ego stops shorter); both
    braking, the relative speed 2 - 2t closes ∫_0^1 (2 - 2t) dt = 1 m by t = 1 s (both still moving), so
    a gap of D_s + 0.5 m passes the formula but the headway dips to D_s - 0.5 m.
    """
    params = ShieldParams(brake_ego=8.0, brake_other=6.0, allow_unsound=True)
    gap = float(sd.safe_distance(30.0, 28.0, -8.0, 0.0, params)) + 0.5
    assert bool(sd.invariant_holds(gap, 30.0, 28.0, params))
    t = np.linspace(0.0, 6.0, 601)
    headway = gap + braking_travel(28.0, 6.0, t) - braking_travel(30.0, 8.0, t)
    assert np.isclose(headway.min(), params.min_headway - 0.5)
    assert headway.min() < params.min_headway


def test_nc3_no_period_term_counterexample_numerically():
    """NC3 twin: accepting a = a_max with hold 0 from a tight invariant state, and holding it for ε, breaks the invariant."""
    p = DEFAULT
    v_e = v_l = 20.0
    gap = float(sd.safe_distance(v_e, v_l, 0.0, 0.0, p)) + 1e-4  # invariant holds with 0.1 mm to spare
    assert bool(sd.is_safe_distance(gap, v_e, v_l, p.accel_max, 0.0, p))  # the ε-less check accepts a_max
    x_e, v = travel(v_e, p.accel_max, p.control_period), speed_after(v_e, p.accel_max, p.control_period)
    x_l, w = braking_travel(v_l, p.brake_other, p.control_period), v_l - p.brake_other * p.control_period
    assert not bool(sd.invariant_holds(gap + x_l - x_e, v, w, p))


@SETTINGS
@given(
    params=shield_params(),
    v_e=speeds(TWIN_MAX_SPEED),
    v_l=speeds(TWIN_MAX_SPEED),
    a=finite_floats(-6.0, 4.0),
    gap=finite_floats(0.0, 200.0),
    dg=finite_floats(0.0, 20.0),
    dv=finite_floats(0.0, 10.0),
)
def test_l10_leader_box_corner_is_worst_case(params, v_e, v_l, a, gap, dg, dv):
    """L10 twin: safe at the box's lowest gap / leader speed ⇒ safe at any larger gap / speed."""
    if bool(sd.is_safe_distance(gap, v_e, v_l, a, params.response_time, params)):
        assert bool(sd.is_safe_distance(gap + dg, v_e, v_l + dv, a, params.response_time, params))


@SETTINGS
@given(data=st.data(), params=shield_params(), w=speeds(TWIN_MAX_SPEED), dw=finite_floats(0.0, 5.0))
def test_l10_reachable_box_contains_every_admissible_trajectory(data, params, w, dw):
    """L10/L1 twin: every admissible trajectory stays inside cavshield.shield.reachability.reachable_box at every step."""
    from cavshield.shield.reachability import Box, reachable_box

    n, dt = 30, 0.1
    accels = data.draw(leader_accel_profiles(params, n))
    x, v = _simulate(w, accels, dt)
    t = dt * np.arange(n + 1)
    pos, spd = reachable_box(Box(0.0, 0.0), Box(w, w + dw), t, params.brake_other, params.accel_other_max)
    assert np.all(x >= pos.lo - TOL) and np.all(x <= pos.hi + TOL)
    assert np.all(v >= spd.lo - TOL) and np.all(v <= spd.hi + TOL)


@SETTINGS
@given(data=st.data(), params=shield_params(), desired=finite_floats(-8.0, 5.0))
def test_l9_two_leaders_running_lane_change_with_map_actions(data, params, desired):
    """L9 twin: during a running CL, map_actions' acceleration equals the proofs' Φ model over both lanes'
    leaders, and keeps the invariant w.r.t. both at the next control instant."""
    from cavshield.proofs.model import phi_acceleration

    v_e, states = _ego_inside_the_invariant_of_two_leaders(data, params)
    decision = _running_change_decision(v_e, states, desired, params)
    a = float(decision.accel)
    assert np.isclose(a, float(phi_acceleration(states, v_e, desired, params, NUMPY)), rtol=0, atol=1e-12)
    _assert_invariant_after_one_period(data, params, states, v_e, a)


@SETTINGS
@given(
    params=shield_params(),
    v_e=speeds(TWIN_MAX_SPEED),
    v_l=speeds(TWIN_MAX_SPEED),
    gap=finite_floats(0.0, 200.0),
    u=finite_floats(0.0, 1.0),
)
# Pinned: the first, wrong, L7 envelope claim (safe ⇔ accepted on the closed [-b_ego, a_max]) was refuted by
# z3 at a = a_max = 0 < a* (v_e = v_l = 0, gap = 15/8, D_s = 0): a_max is safe but not < upper = a_max.
@example(params=ShieldParams(min_headway=0.0, accel_max=0.0), v_e=0.0, v_l=0.0, gap=15 / 8, u=1.0)
def test_l7_envelope_is_exact_below_a_max_and_conservative_at_it(params, v_e, v_l, gap, u):
    """L7 twin: for a in [-b_ego, a_max), safe ⇔ (non-empty ∧ a < upper); at a = a_max only ⇐ holds."""
    a = -params.brake_ego + u * (params.accel_max + params.brake_ego)
    upper, nonempty = sd.acceleration_envelope(gap, v_e, v_l, params.response_time, params)
    accepted = bool(nonempty) and a < float(upper)
    safe = bool(sd.is_safe_distance(gap, v_e, v_l, a, params.response_time, params))
    if accepted:
        assert safe
    sup = float(sd.max_safe_acceleration(gap, v_e, v_l, params.response_time, params))
    if a < params.accel_max and abs(a - sup) > 1e-6 * (1 + abs(sup)) and gap > params.min_headway:
        assert safe == accepted


def test_nc2_harder_braking_leader_counterexample_numerically():
    """NC2 twin: a leader braking at 9 > b_other = 6 m/s² breaks a tight invariant within one period."""
    p = DEFAULT
    v_e, v_l = 20.0, 20.0
    gap = float(sd.safe_distance(v_e, v_l, 0.0, 0.0, p)) + 1e-3  # = D_s + 1 mm
    a = -p.brake_ego  # the safest action: full braking
    assert bool(sd.is_safe_distance(gap, v_e, v_l, a, p.response_time, p))
    eps = p.control_period
    x_e, v = float(travel(v_e, a, eps)), float(speed_after(v_e, a, eps))
    x_l, w = float(travel(v_l, -9.0, eps)), float(speed_after(v_l, -9.0, eps))
    assert not bool(sd.invariant_holds(gap + x_l - x_e, v, w, p))


@SETTINGS
@given(data=st.data(), params=shield_params(), desired=finite_floats(-8.0, 5.0))
def test_l11_l12_declared_bound_with_map_actions(data, params, desired):
    """L11/L12 twin: with a declared bound b_l in [b_ego, b_other], map_actions' acceleration equals the
    proofs' Φ model with b_l, is >= -b_ego, and keeps headway > D_s against a leader braking at b_l."""
    from cavshield.proofs.model import phi_acceleration

    b_l = data.draw(finite_floats(params.brake_ego, params.brake_other))
    v_e, v_l = data.draw(speeds(TWIN_MAX_SPEED)), data.draw(speeds(TWIN_MAX_SPEED))
    slack = data.draw(finite_floats(1e-3, 60.0))
    gap = params.min_headway + max(0.0, v_e**2 / (2 * params.brake_ego) - v_l**2 / (2 * b_l)) + slack
    decision = map_actions(
        make_input(v_e, Behaviour.KL, leader_gap=gap, leader_speed=v_l, desired_accel=desired, leader_brake=b_l),
        params,
    )
    a = float(decision.accel)
    bound = float(sd.leader_brake_bound(b_l, params))
    assert bound == b_l
    assert np.isclose(a, float(phi_acceleration([(gap, v_l, b_l)], v_e, desired, params, NUMPY)), rtol=0, atol=1e-12)
    assert a >= -params.brake_ego
    # the ego holds a for ε then brakes at b_ego; the leader brakes at b_l from now (its worst case under L11)
    t = np.linspace(0.0, 40.0, 4001)
    x_e = np.array([float(ego_plan_travel(v_e, a, params.response_time, params.brake_ego, ti)) for ti in t])
    x_l = braking_travel(v_l, b_l, t)
    assert np.all(gap + x_l - x_e > params.min_headway - TOL)


@SETTINGS
@given(
    data=st.data(),
    params=shield_params(),
    planned=finite_floats(-4.0, 4.0),
    execute=st.booleans(),
)
def test_l17_committed_step_with_the_hooks_recheck_and_map_actions(data, params, planned, execute):
    """L17 twin (step): inside the invariant w.r.t. both lanes' leaders, the proofs' committed-step model equals
    the hook's composition (``committed_acceleration``'s re-check, else map_actions' running-change decision
    with a_k as the desired acceleration), is >= -b_ego, and keeps the invariant w.r.t. both at ε."""
    from cavshield.proofs.model import committed_step_acceleration
    from cavshield.shield.lane_change_plan import committed_acceleration

    v_e, states = _ego_inside_the_invariant_of_two_leaders(data, params)
    (g1, v1), (g2, v2) = states
    decision = _running_change_decision(v_e, states, planned, params)
    passes = committed_acceleration(
        np.array([v_e]), np.array([[g1, g2]]), np.array([[v1, v2]]), np.array([planned]), params
    )[0]
    executes = execute and int(decision.behaviour) != Behaviour.ES  # the hook's extra condition
    hook = planned if (executes and passes) else float(decision.accel)
    model = float(committed_step_acceleration(states, v_e, planned, executes, params, NUMPY))
    assert np.isclose(hook, model, rtol=0, atol=1e-12), "the proofs' committed step differs from the hook"
    assert hook >= -params.brake_ego - 1e-12
    _assert_invariant_after_one_period(data, params, states, v_e, hook)


@SETTINGS
@given(
    params=shield_params(),
    v_e=speeds(TWIN_MAX_SPEED),
    v_l=speeds(TWIN_MAX_SPEED),
    gap=finite_floats(0.0, 150.0),
    a0=finite_floats(-6.0, 4.0),
)
def test_l17_start_step_zero_implies_the_invariant(params, v_e, v_l, gap, a0):
    """L17 twin (start): a plan whose step 0 passes the per-step check w.r.t. a leader (normal range, safe for
    ρ with the margin) starts inside the invariant w.r.t. it."""
    normal = -params.brake_normal <= a0 <= params.accel_max
    step0 = bool(sd.is_safe_distance(gap, v_e, v_l, a0, params.response_time, params, margin=params.numeric_margin))
    if normal and step0:
        assert bool(sd.invariant_holds(gap, v_e, v_l, params))
