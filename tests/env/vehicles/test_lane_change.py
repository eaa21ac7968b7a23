"""Minimum-jerk lateral profile and lane bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.vehicles.lane_change import advance_lane_change, minimum_jerk_fraction, minimum_jerk_rate


def test_profile_endpoints_and_symmetry():
    """f(0)=0, f(1)=1, f(τ) + f(1-τ) = 1 (point symmetry of the quintic), f' = 0 at both ends."""
    tau = np.linspace(0, 1, 101)
    f = minimum_jerk_fraction(tau)
    assert f[0] == 0.0 and f[-1] == 1.0
    np.testing.assert_allclose(f + f[::-1], 1.0, atol=1e-12)
    assert minimum_jerk_rate(0.0) == 0.0 and minimum_jerk_rate(1.0) == 0.0
    assert np.all(np.diff(f) >= 0)


def test_rate_is_derivative():
    """minimum_jerk_rate equals the central finite difference of minimum_jerk_fraction."""
    tau = np.linspace(0.01, 0.99, 50)
    h = 1e-6
    fd = (minimum_jerk_fraction(tau + h) - minimum_jerk_fraction(tau - h)) / (2 * h)
    np.testing.assert_allclose(minimum_jerk_rate(tau), fd, atol=1e-6)


def test_change_takes_exactly_duration():
    """A 2 s change at dt = 0.1 s runs 20 steps: both lanes occupied for 19 step ends, done on the 20th."""
    lane, target, elapsed = np.array([[1]]), np.array([[1]]), np.zeros((1, 1))
    offsets = [np.array([[-1]])] + [np.array([[0]])] * 19
    for k, offset in enumerate(offsets):
        lane, target, elapsed, d, started, completed = advance_lane_change(lane, target, elapsed, offset, 0.1, 2.0, 4.0)
        assert started[0, 0] == (k == 0)
        if k < 19:
            assert lane[0, 0] == 1 and target[0, 0] == 0 and not completed[0, 0]
            assert 0.0 < d[0, 0] < 4.0
    assert completed[0, 0] and lane[0, 0] == 0 and target[0, 0] == 0 and d[0, 0] == 0.0
    assert elapsed[0, 0] == 0.0


def test_halfway_is_mid_lane():
    """After 1 s of a 2 s change from lane 0 to 1 the offset is 2 m (f(1/2) = 1/2)."""
    lane, target, elapsed = np.array([[0]]), np.array([[1]]), np.array([[0.9]])
    _, _, _, d, _, _ = advance_lane_change(lane, target, elapsed, np.array([[0]]), 0.1, 2.0, 4.0)
    assert d[0, 0] == pytest.approx(2.0)
