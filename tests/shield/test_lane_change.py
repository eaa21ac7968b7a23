"""Tests of cavshield.shield.lane_change: the RSS safe distance, the cut-in rule and the lane-change leader rule."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings

from cavshield.shield import ops
from cavshield.shield.lane_change import (
    cut_in_implies_follower_invariant,
    is_safe_cut_in,
    lane_change_leader_safe,
    rss_safe_longitudinal_distance_same_direction,
)
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import invariant_holds
from tests.strategies import exact_params, finite_floats, gaps, shield_params, speeds

P = ShieldParams()
F = Fraction


def test_rss_anchor_equal_speeds():
    """100 km/h both, ρ = 1 s, a = 3, b_min = 4, b_max = 6: 27.78 + 1.5 + 30.78^2/8 - 64.30 = 83.39 m."""
    v = 100 / 3.6
    expected = v * 1.0 + 1.5 + (v + 3.0) ** 2 / 8 - v * v / 12
    assert float(rss_safe_longitudinal_distance_same_direction(v, v, 1.0, 3.0, 4.0, 6.0)) == pytest.approx(expected)
    assert expected == pytest.approx(83.39, abs=0.01)


def test_rss_clamps_at_zero():
    """A slow rear vehicle behind a fast front one needs no distance: [.]_+ = 0."""
    assert float(rss_safe_longitudinal_distance_same_direction(0.0, 40.0, 1.0, 3.0, 4.0, 6.0)) == 0.0


@settings(max_examples=300)
@given(speeds(), speeds(), finite_floats(0, 2), finite_floats(0, 4), finite_floats(1, 8), finite_floats(1, 8))
def test_rss_closed_form_sweep(v_r, v_f, rho, a, b_min, b_max):
    """The RSS distance equals Definition 1's closed form."""
    closed = max(0.0, v_r * rho + a * rho**2 / 2 + (v_r + rho * a) ** 2 / (2 * b_min) - v_f**2 / (2 * b_max))
    got = float(rss_safe_longitudinal_distance_same_direction(v_r, v_f, rho, a, b_min, b_max))
    assert got == pytest.approx(closed, rel=1e-9, abs=1e-9)


@settings(max_examples=300)
@given(
    speeds(),
    speeds(),
    finite_floats(0, 2),
    finite_floats(0, 4),
    finite_floats(1, 8),
    finite_floats(1, 8),
    finite_floats(0, 5),
)
def test_rss_monotone(v_r, v_f, rho, a, b_min, b_max, dv):
    """The RSS distance grows with the rear speed and shrinks with the front speed."""
    base = float(rss_safe_longitudinal_distance_same_direction(v_r, v_f, rho, a, b_min, b_max))
    assert float(rss_safe_longitudinal_distance_same_direction(v_r + dv, v_f, rho, a, b_min, b_max)) >= base
    assert float(rss_safe_longitudinal_distance_same_direction(v_r, v_f + dv, rho, a, b_min, b_max)) <= base


def test_cut_in_rule_anchor():
    """At 20 m/s both: gap must exceed 18.5 + 54.292 m (20 + 1.5 + 23^2/8 - 20^2/12)."""
    need = 18.5 + 20 + 1.5 + 23**2 / 8 - 400 / 12
    assert bool(is_safe_cut_in(need + 0.01, 20.0, 20.0, P))
    assert not bool(is_safe_cut_in(need - 0.01, 20.0, 20.0, P))


@settings(max_examples=300)
@given(gaps(), speeds(40.0), speeds(40.0))
def test_cut_in_implies_cav_follower_invariant(gap, v_e, v_f):
    """With the default parameters, the cut-in rule implies a shielded CAV follower's invariant."""
    assert cut_in_implies_follower_invariant(P)
    if bool(is_safe_cut_in(gap, v_e, v_f, P)):
        assert bool(invariant_holds(gap, v_f, v_e, P))


@settings(max_examples=300)
@given(gaps(), speeds(), speeds(), shield_params())
def test_float_rules_never_accept_what_exact_rejects(gap, v_e, v_o, params):
    """With ``numeric_margin`` both lane-change rules are never true in floats where exact rationals say false."""
    m, ep = params.numeric_margin, exact_params(params)
    if bool(lane_change_leader_safe(gap, v_e, v_o, params, ops.NUMPY, m)):
        assert lane_change_leader_safe(F(gap), F(v_e), F(v_o), ep, ops.EXACT)
    if bool(is_safe_cut_in(gap, v_e, v_o, params, ops.NUMPY, m)):
        assert is_safe_cut_in(F(gap), F(v_e), F(v_o), ep, ops.EXACT)


def test_leader_rule_is_braking_profile():
    """Rule 1 at 30 m/s behind a 30 m/s leader: -3 m/s^2 for 2.1 s then -6: gap > 18.5 + 103.2 - 75 m."""
    v1 = 30 - 3 * 2.1  # 23.7 m/s after the manoeuvre and the response time
    need = 18.5 + 2.1 * (30 + v1) / 2 + v1**2 / 12 - 30**2 / 12
    assert bool(lane_change_leader_safe(need + 0.01, 30.0, 30.0, P))
    assert not bool(lane_change_leader_safe(need - 0.01, 30.0, 30.0, P))


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_batch_shapes(shape):
    """The lane-change rules broadcast over any batch shape."""
    g = np.full(shape, 80.0)
    v = np.full(shape, 20.0)
    assert np.shape(is_safe_cut_in(g, v, v, P)) == shape
    assert np.shape(lane_change_leader_safe(g, v, v, P)) == shape
