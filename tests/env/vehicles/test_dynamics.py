"""Exact clamped double integrator: closed forms, stopping inside a step, speed limit, batch shapes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.env.vehicles.dynamics import advance_longitudinal, step_distance


def numeric_distance(v0, a, dt, vmax, n=200_000):
    """Midpoint quadrature of v(t) = clip(v0 + a t, 0, vmax) (independent reference)."""
    t = (np.arange(n) + 0.5) * dt / n
    return np.clip(v0 + a * t, 0.0, vmax).sum() * dt / n


@settings(max_examples=150, deadline=None)
@given(st.floats(0, 40), st.floats(-8, 8), st.floats(0.01, 3.0), st.floats(1.0, 45.0))
def test_matches_quadrature(v0, a, dt, vmax):
    """Distance equals the integral of clip(v0 + a t, 0, vmax) for v0 <= vmax; final speed is the clip."""
    v0 = min(v0, vmax)
    d, v = step_distance(np.array(v0), np.array(a), dt, vmax)
    assert float(d) == pytest.approx(numeric_distance(v0, a, dt, vmax), abs=1e-6 * max(1.0, v0 * dt))
    assert float(v) == pytest.approx(min(max(v0 + a * dt, 0.0), vmax), abs=1e-12)


def test_constant_acceleration_closed_form_over_many_steps():
    """50 steps of 0.1 s at +1 m/s^2 from 10 m/s: s = 10*5 + 5^2/2 = 62.5 m, v = 15 m/s (exact, no drift)."""
    s, v = np.zeros((1, 1)), np.full((1, 1), 10.0)
    for _ in range(50):
        s, v = advance_longitudinal(s, v, np.ones((1, 1)), 0.1, np.inf, np.array([1e6]))
    assert s[0, 0] == pytest.approx(62.5, abs=1e-9) and v[0, 0] == pytest.approx(15.0, abs=1e-9)


def test_stopping_distance_anchor():
    """Braking at 6 m/s^2 from 100 km/h stops after (100/3.6)^2 / 12 = 64.30 m, then stays (never reverses)."""
    s, v = np.zeros((1, 1)), np.full((1, 1), 100 / 3.6)
    for _ in range(100):
        s, v = advance_longitudinal(s, v, np.full((1, 1), -6.0), 0.1, np.inf, np.array([1e6]))
    assert s[0, 0] == pytest.approx((100 / 3.6) ** 2 / 12, abs=1e-9)
    assert v[0, 0] == 0.0


def test_speed_limit_reached_inside_step():
    """From 29 m/s at +3 m/s^2 with v_max=30 for 1 s: 1/3 s accelerating (29/3 + 1/6 m) then 2/3 s at 30."""
    d, v = step_distance(np.array(29.0), np.array(3.0), 1.0, 30.0)
    t_lim = 1 / 3
    assert float(d) == pytest.approx(29 * t_lim + 1.5 * t_lim**2 + 30 * (1 - t_lim))
    assert float(v) == 30.0


def test_above_limit_holds_speed():
    """A vehicle above the limit that accelerates keeps its speed (the limit never brakes)."""
    d, v = step_distance(np.array(35.0), np.array(2.0), 0.1, 30.0)
    assert float(v) == 35.0 and float(d) == pytest.approx(3.5)


def test_ring_wraps_into_range():
    """Crossing the seam wraps s into [0, L): 95 + 10 on a 100 m ring -> 5."""
    s, _ = advance_longitudinal(
        np.array([[95.0]]), np.array([[10.0]]), np.zeros((1, 1)), 1.0, np.inf, np.array([100.0])
    )
    assert s[0, 0] == pytest.approx(5.0)


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_batch_shapes(shape):
    """step_distance broadcasts over any batch shape."""
    d, v = step_distance(np.full(shape, 10.0), np.full(shape, -2.0), 0.1, 40.0)
    assert d.shape == shape and v.shape == shape
    np.testing.assert_allclose(d, 10 * 0.1 - 0.01)  # v dt + a dt^2 / 2
