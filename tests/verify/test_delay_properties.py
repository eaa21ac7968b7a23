"""Property tests of the shield with an actuation delay δ (Lemma L14), hypothesis over random states, delays and
pending commands, against exact delayed physics (:mod:`cavshield.verify.kinematics`): what the shield told δ
accepts stays safe, ES is available inside the delayed invariant, and a shield told δ = 0 is caught."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cavshield.shield.actions import Behaviour
from cavshield.shield.params import ShieldParams
from cavshield.verify.adapter import longitudinal_decision
from cavshield.verify.delay_grid import delayed_invariant_margin
from cavshield.verify.kinematics import advance, advance_bang_bang, invariant_margin

PARAMS = ShieldParams()
SAMPLES = 48  # headway samples over the horizon δ + ε


def _floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def delayed_margin(gap, v_e, v_l, pending, accel, delay, leader_brakes_at, params=PARAMS):
    """The smallest of (headway - D_s) at SAMPLES instants of (0, δ + ε] and the invariant's slack at δ + ε [m]: the
    ego holds ``pending`` for δ, then ``accel`` for ε; the leader holds a_other_max until ``leader_brakes_at``
    (a fraction of the horizon), then brakes at b_other (the next decision's ES acts from δ + ε)."""
    horizon = delay + params.control_period
    t = horizon * np.arange(1, SAMPLES + 1) / SAMPLES
    x_e, v_e_end = advance_bang_bang(v_e, pending, accel, delay, t)
    x_l, v_l_end = advance_bang_bang(v_l, params.accel_other_max, -params.brake_other, leader_brakes_at * horizon, t)
    headway = gap + x_l - x_e
    end = invariant_margin(headway[-1], v_e_end[-1], v_l_end[-1], params)
    return min(float(np.min(headway)) - params.min_headway, float(end))


STATES = st.tuples(
    _floats(0.0, 40.0),  # v_e [m/s]
    _floats(0.0, 40.0),  # v_l [m/s]
    _floats(0.0, 30.0),  # gap beyond the delayed invariant's boundary [m]
    _floats(-PARAMS.brake_ego, PARAMS.accel_max),  # the command acting during δ [m/s^2]
    _floats(-PARAMS.brake_normal, PARAMS.accel_max),  # desired acceleration [m/s^2]
    _floats(0.0, 0.5),  # δ [s]
    _floats(0.0, 1.0),  # when the leader starts braking (fraction of δ + ε)
)


def _boundary(v_e, v_l, delay):
    return 100.0 - float(delayed_invariant_margin(100.0, v_e, v_l, PARAMS, delay))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(STATES)
def test_shield_told_the_delay_keeps_every_accepted_action_safe_and_es_available(case):
    """From any state inside the delayed invariant, with any command in [-b_ego, a_max] still acting during δ: the
    action the shield told δ keeps (KL, in the normal range) and its ES both keep headway > D_s over δ + ε and the
    invariant at δ + ε, against a leader accelerating then braking at any instant."""
    v_e, v_l, beyond, pending, desired, delay, switch = case
    gap = _boundary(v_e, v_l, delay) + max(beyond, 1e-6)
    told = ShieldParams(actuation_delay=delay)
    behaviour, accel = longitudinal_decision([gap], [v_e], [v_l], [desired], told)
    a = float(accel[0])
    if int(behaviour[0]) == int(Behaviour.KL):
        assert -PARAMS.brake_normal <= a <= PARAMS.accel_max
    assert delayed_margin(gap, v_e, v_l, pending, a, delay, switch) > -1e-9
    assert delayed_margin(gap, v_e, v_l, pending, -PARAMS.brake_ego, delay, switch) > -1e-9


def test_shield_told_no_delay_is_caught():
    """Negative control: the shield told δ = 0 in a world with δ = 0.4 s accepts a_max where the delayed physics
    breaks the headway (found by a search over the same state space; the property above must be able to fail)."""
    found = []
    rng = np.random.default_rng(0)
    for _ in range(400):
        v_e, v_l = rng.uniform(10, 40), rng.uniform(0, 30)
        gap = 100.0 - float(invariant_margin(100.0, v_e, v_l, PARAMS)) + rng.uniform(0, 3)  # undelayed boundary
        behaviour, accel = longitudinal_decision([gap], [v_e], [v_l], [PARAMS.accel_max], PARAMS)
        if int(behaviour[0]) == int(Behaviour.KL):
            found.append(delayed_margin(gap, v_e, v_l, PARAMS.accel_max, float(accel[0]), 0.4, 0.0))
    assert found and min(found) < -1.0


def test_delayed_margin_matches_a_direct_integration():
    """The oracle used above agrees with stepping the motion in 10^-4 s steps (constant acceleration per step)."""
    gap, v_e, v_l, pending, accel, delay = 40.0, 25.0, 10.0, 3.0, -2.0, 0.3
    dt, horizon = 1e-4, delay + PARAMS.control_period
    x_e = x_l = 0.0
    ve, vl, low = v_e, v_l, gap
    for k in range(int(round(horizon / dt))):
        a_e = pending if k * dt < delay else accel
        a_l = PARAMS.accel_other_max if k * dt < 0.5 * horizon else -PARAMS.brake_other
        x_e, ve = x_e + advance(ve, a_e, dt)[0], float(advance(ve, a_e, dt)[1])
        x_l, vl = x_l + advance(vl, a_l, dt)[0], float(advance(vl, a_l, dt)[1])
        low = min(low, gap + x_l - x_e)
    expected = min(low - PARAMS.min_headway, float(invariant_margin(gap + x_l - x_e, ve, vl, PARAMS)))
    assert abs(delayed_margin(gap, v_e, v_l, pending, accel, delay, 0.5) - expected) < 0.05
