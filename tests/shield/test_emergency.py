"""Tests of cavshield.shield.emergency: ES is admissible from every invariant state (L5 twin), clipping rules."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield import ops
from cavshield.shield.emergency import (
    ACCEL_MARGIN,
    emergency_acceleration,
    emergency_obligation_holds,
    normal_range_acceleration,
)
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import is_safe_distance, max_safe_acceleration
from cavshield.verify.strategies import invariant_states
from tests.strategies import exact_params, finite_floats, gaps, shield_params, speeds

F = Fraction


@settings(max_examples=400)
@given(shield_params().flatmap(lambda p: st.tuples(st.just(p), invariant_states(p))), finite_floats(-10, 10))
def test_es_admissible_from_the_invariant_exactly(case, desired):
    """From every invariant state, the ES acceleration is >= -b_ego and safe to hold for ρ, in exact arithmetic."""
    params, (gap, v_e, v_l) = case
    assert bool(emergency_obligation_holds(gap, v_e, v_l, desired, params))
    sup = max_safe_acceleration(gap, v_e, v_l, params.response_time, params)
    a = float(emergency_acceleration(desired, sup, params))
    ep = exact_params(params)
    assert F(a) >= -ep.brake_ego
    assert is_safe_distance(F(gap), F(v_e), F(v_l), F(a), ep.response_time, ep, ops.EXACT)


@settings(max_examples=300)
@given(gaps(), speeds(), speeds(), finite_floats(-10, 10))
def test_es_obligation_everywhere(gap, v_e, v_l, desired):
    """The obligation (invariant ⇒ ES admissible) holds on arbitrary states, inside or outside the invariant."""
    assert bool(emergency_obligation_holds(gap, v_e, v_l, desired, ShieldParams()))


@given(finite_floats(-10, 10), finite_floats(-20, 20))
def test_es_lies_in_the_envelope(desired, sup):
    """a_ES ∈ [-b_ego, a* - δ] when that is non-empty, else a_ES = -b_ego."""
    p = ShieldParams()
    a = float(emergency_acceleration(desired, sup, p))
    if sup - ACCEL_MARGIN > -p.brake_ego:
        assert -p.brake_ego <= a <= sup - ACCEL_MARGIN
    else:
        assert a == -p.brake_ego


@given(finite_floats(-10, 10), finite_floats(-2.9, 20))
def test_normal_range_clip(desired, sup):
    """Inside an action the acceleration is clipped to [-b_normal, min(a_max, a* - δ)]."""
    p = ShieldParams()
    a = float(normal_range_acceleration(desired, sup, p))
    assert -p.brake_normal <= a <= min(p.accel_max, sup - ACCEL_MARGIN)
    if -p.brake_normal <= desired <= min(p.accel_max, sup - ACCEL_MARGIN):
        assert a == desired


def test_batch_shapes():
    """The ES controller broadcasts over batch shapes ((), (3,), (2, 4))."""
    p = ShieldParams()
    for shape in [(), (3,), (2, 4)]:
        assert np.shape(emergency_acceleration(np.zeros(shape), np.full(shape, -1.0), p)) == shape
