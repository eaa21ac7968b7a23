"""Tests of cavshield.shield.safe_distance: hand anchors, closed-form sweeps, a* correctness, float vs exact."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from cavshield.shield import ops
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import (
    acceleration_envelope,
    distance_accelerate_then_brake,
    invariant_holds,
    is_safe_distance,
    max_safe_acceleration,
    safe_distance,
    stopping_distance,
)
from cavshield.verify.strategies import invariant_states
from tests.strategies import exact_params, finite_floats, gaps, shield_params, speeds

P = ShieldParams()
F = Fraction


def test_stopping_distance_anchor():
    """100 km/h at 6 m/s^2 stops in 64.3 m (ad-rss-lib's anchor: (100/3.6)^2 / 12)."""
    assert float(stopping_distance(100 / 3.6, 6.0)) == pytest.approx(64.30, abs=0.005)


def test_accelerate_then_brake_anchor():
    """20 m/s held for 2 s covers 40 m, then 400/12 m to stop (highway-env style anchor)."""
    assert float(distance_accelerate_then_brake(20.0, 0.0, 2.0, 6.0)) == pytest.approx(40 + 400 / 12)


def test_stop_inside_phase():
    """Braking at 10 m/s^2 for 5 s from 10 m/s stops inside the phase after 100/20 = 5 m."""
    assert float(distance_accelerate_then_brake(10.0, -10.0, 5.0, 6.0)) == pytest.approx(5.0)


@settings(max_examples=200)
@given(speeds(), finite_floats(-8, 4), finite_floats(0, 3))
def test_distance_closed_form_sweep(v, a, tau):
    """distance_accelerate_then_brake equals a numeric integration of the two-phase profile."""
    n = 4000
    dt = tau / n if tau > 0 else 0.0
    s, vel = 0.0, v
    for _ in range(n):
        v_end = max(vel + a * dt, 0.0)
        if vel + a * dt >= 0:
            s += dt * (vel + v_end) / 2
        else:
            s += vel * vel / (2 * -a)
        vel = v_end
    s += vel * vel / (2 * 6.0)
    assert float(distance_accelerate_then_brake(v, a, tau, 6.0)) == pytest.approx(s, rel=1e-6, abs=1e-6)


@settings(max_examples=300)
@given(gaps(), speeds(40.0), speeds(40.0), shield_params())
@example(19.0, 0.0, 0.0, ShieldParams())
@example(18.5 + 1e-9, 30.0, 30.0, ShieldParams())
@example(3.9297027162081065e-173, 1.0, 0.0, ShieldParams(min_headway=0.0, accel_max=0.0))
@example(0.00390625, 1.0, 0.0, ShieldParams(min_headway=0.0, accel_max=0.0))
def test_sup_acceleration_separates_safe_from_unsafe(gap, v_e, v_l, params):
    """Accelerations a bit below a* are safe to hold for ρ, a bit above are not (Lemma L7).

    The float a* is judged by exact rational arithmetic, and "a bit" is relative: a tiny gap gives an a*
    of -1e172 m/s^2, where an absolute step of 1e-3 is lost to round-off and a fixed tolerance on the
    distance would be meaningless.
    """
    tau = params.response_time
    sup = float(max_safe_acceleration(gap, v_e, v_l, tau, params))
    exact = exact_params(params)
    if gap <= params.min_headway:
        assert not is_safe_distance(F(gap), F(v_e), F(v_l), F(sup) - 1, F(tau), exact, ops.EXACT)
        return
    step = F(1, 1000) * max(F(1), abs(F(sup)))
    assert is_safe_distance(F(gap), F(v_e), F(v_l), F(sup) - step, F(tau), exact, ops.EXACT)
    assert not is_safe_distance(F(gap), F(v_e), F(v_l), F(sup) + step, F(tau), exact, ops.EXACT)


@settings(max_examples=300)
@given(shield_params().flatmap(lambda p: st.tuples(st.just(p), invariant_states(p))))
def test_invariant_implies_nonempty_envelope(case):
    """Inside the invariant the envelope [-b_ego, a*) is non-empty (Lemma L5)."""
    params, (gap, v_e, v_l) = case
    upper, nonempty = acceleration_envelope(gap, v_e, v_l, params.response_time, params)
    assert bool(nonempty)
    assert bool(is_safe_distance(gap, v_e, v_l, -params.brake_ego, params.response_time, params))


@settings(max_examples=400)
@given(gaps(), speeds(), speeds(), finite_floats(-8, 4), st.sampled_from([0.0, 0.1, 0.2, 2.1]), shield_params())
def test_float_predicate_never_accepts_what_exact_rejects(gap, v_e, v_l, a, tau, params):
    """With ``numeric_margin`` the float safe-distance test is never true where exact rationals say false."""
    m = params.numeric_margin
    if bool(is_safe_distance(gap, v_e, v_l, a, tau, params, ops.NUMPY, m)):
        assert is_safe_distance(F(gap), F(v_e), F(v_l), F(a), F(tau), exact_params(params), ops.EXACT)
    if bool(invariant_holds(gap, v_e, v_l, params, ops.NUMPY, m)):
        assert invariant_holds(F(gap), F(v_e), F(v_l), exact_params(params), ops.EXACT)


@settings(max_examples=300)
@given(speeds(), speeds(), finite_floats(-3, 3), st.sampled_from([0.0, 0.1, 2.1]), st.integers(-4, 4))
def test_float_predicate_at_the_boundary(v_e, v_l, a, tau, ulps):
    """Gaps a few ulps from the float safe distance: with the margin, float acceptance implies exact acceptance.

    Without the margin (numeric_margin = 0) round-off does certify states that exact arithmetic rejects
    (see test_margin_is_needed_at_the_boundary), so this is where the margin earns its keep.
    """
    params = ShieldParams()
    boundary = float(safe_distance(v_e, v_l, a, tau, params)) + params.numeric_margin
    gap = float(np.nextafter(boundary, np.inf if ulps > 0 else -np.inf)) if ulps else boundary
    for _ in range(abs(ulps) - 1):
        gap = float(np.nextafter(gap, np.inf if ulps > 0 else -np.inf))
    if bool(is_safe_distance(gap, v_e, v_l, a, tau, params, ops.NUMPY, params.numeric_margin)):
        assert is_safe_distance(F(gap), F(v_e), F(v_l), F(a), F(tau), exact_params(params), ops.EXACT)


def test_margin_is_needed_at_the_boundary():
    """With margin 0, some gap one ulp above the float safe distance is accepted in float but rejected exactly.

    This is the mutation that the boundary test above guards against: it shows the exact comparison can fail.
    """
    params = ShieldParams()
    rng = np.random.default_rng(0)
    wrongly_accepted = 0
    for v_e, v_l, a in zip(rng.uniform(0, 40, 2000), rng.uniform(0, 40, 2000), rng.uniform(-3, 3, 2000)):
        gap = float(np.nextafter(float(safe_distance(v_e, v_l, a, 0.1, params)), np.inf))
        if bool(is_safe_distance(gap, v_e, v_l, a, 0.1, params, ops.NUMPY, 0.0)) and not is_safe_distance(
            F(gap), F(float(v_e)), F(float(v_l)), F(float(a)), F(0.1), exact_params(params), ops.EXACT
        ):
            wrongly_accepted += 1
    assert wrongly_accepted > 0


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_batch_shapes(shape):
    """The formulas broadcast over any batch shape."""
    g = np.full(shape, 50.0)
    v = np.full(shape, 20.0)
    assert np.shape(safe_distance(v, v, 0.0 * v, 0.1 + 0 * v, P)) == shape
    upper, nonempty = acceleration_envelope(g, v, v, 0.1, P)
    assert np.shape(upper) == shape and np.shape(nonempty) == shape


def test_params_validation():
    """Bad parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match="brake_ego"):
        ShieldParams(brake_ego=-1.0)
    with pytest.raises(ValueError, match="response_time"):
        ShieldParams(response_time=0.05)
    with pytest.raises(ValueError, match="control_period"):
        ShieldParams(control_period=float("nan"))


# --- per-leader braking bound b_l (declared over V2V) ----------------------------------------------
REALISTIC = ShieldParams(brake_other=9.0)


@pytest.mark.parametrize(
    "declared, expected",
    [
        (6.0, 6.0),  # b_ego itself: accepted
        (7.5, 7.5),  # inside [b_ego, b_other]
        (9.0, 9.0),  # b_other
        (5.999, 9.0),  # below b_ego: the gap would not be unimodal, falls back
        (9.5, 9.0),  # above b_other: outside the world model, falls back
        (float("nan"), 9.0),  # no fresh message
        (float("inf"), 9.0),
        (-6.0, 9.0),
    ],
)
def test_leader_brake_bound_accepts_only_the_side_condition(declared, expected):
    """leader_brake_bound returns the declared bound iff b_ego <= it <= b_other, else b_other."""
    from cavshield.shield.safe_distance import leader_brake_bound

    assert float(leader_brake_bound(declared, REALISTIC)) == expected


def test_declared_bound_anchor():
    """Behind a leader at 20 m/s, b_l = 6 instead of 9 shortens S by 400/12 - 400/18 = 11.11 m."""
    v = 20.0
    long = safe_distance(v, v, 0.0, 0.1, REALISTIC)
    short = safe_distance(v, v, 0.0, 0.1, REALISTIC, brake_leader=6.0)
    # ego: 2 m in ρ + 400/12 = 35.33 m; leader 400/18 = 22.22 m (b_other) or 33.33 m (b_l = b_ego)
    assert float(long) == pytest.approx(18.5 + 2 + 400 / 12 - 400 / 18)
    assert float(short) == pytest.approx(18.5 + 2.0)
    assert float(long) - float(short) == pytest.approx(400 / 12 - 400 / 18)


@settings(max_examples=200, deadline=None)
@given(gaps(), speeds(), speeds(), st.floats(6.0, 9.0))
def test_brake_leader_default_is_b_other_and_smaller_bound_is_looser(gap, v_e, v_l, b_l):
    """brake_leader=None equals brake_leader=b_other bit for bit; a smaller b_l never rejects what b_other accepts."""
    for fn in (invariant_holds,):
        assert bool(fn(gap, v_e, v_l, REALISTIC)) == bool(fn(gap, v_e, v_l, REALISTIC, brake_leader=9.0))
    sup_other = max_safe_acceleration(gap, v_e, v_l, 0.1, REALISTIC)
    assert float(sup_other) == float(max_safe_acceleration(gap, v_e, v_l, 0.1, REALISTIC, brake_leader=9.0))
    if invariant_holds(gap, v_e, v_l, REALISTIC):
        assert invariant_holds(gap, v_e, v_l, REALISTIC, brake_leader=b_l)
    for accel in (-6.0, -3.0, 0.0, 3.0):
        if is_safe_distance(gap, v_e, v_l, accel, 0.1, REALISTIC):
            assert is_safe_distance(gap, v_e, v_l, accel, 0.1, REALISTIC, brake_leader=b_l)


def test_brake_leader_batch_shapes():
    """A per-leader bound broadcasts like every other argument ((2, 4) leaders, one bound each)."""
    rng = np.random.default_rng(0)
    gap = rng.uniform(20, 80, (2, 4))
    b_l = rng.uniform(6, 9, (2, 4))
    sup = max_safe_acceleration(gap, 20.0, 15.0, 0.1, REALISTIC, brake_leader=b_l)
    assert sup.shape == (2, 4)
    for i in range(2):
        for j in range(4):
            one = max_safe_acceleration(gap[i, j], 20.0, 15.0, 0.1, REALISTIC, brake_leader=b_l[i, j])
            assert float(one) == float(sup[i, j])
