"""Ring road: length from density, curvature profile, Frenet -> Cartesian map, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cavshield.env.road import CurveSection, RingRoad, ring_length_from_density


def test_length_from_density():
    """length = 10 N / ρ: 30 vehicles at ρ = 0.3 -> 1000 m; at 0.9 -> 333.3 m."""
    assert ring_length_from_density(30, 0.3) == pytest.approx(1000.0)
    assert ring_length_from_density(30, 0.9) == pytest.approx(1000.0 / 3)
    with pytest.raises(ValueError, match="density"):
        ring_length_from_density(30, 0.0)


def test_straight_ring_is_the_unrolled_strip():
    """Without curves, (s, d) -> (x, y) = (s, -d), heading 0."""
    road = RingRoad.straight(500.0)
    x, y, th = road.to_cartesian(np.array([0.0, 123.0]), np.array([0.0, 8.0]))
    np.testing.assert_allclose(x, [0.0, 123.0])
    np.testing.assert_allclose(y, [0.0, -8.0])
    np.testing.assert_allclose(th, 0.0)


@pytest.mark.parametrize("straight_fraction", [0.0, 0.4, 0.8])
def test_stadium_closes_and_has_arc_length(straight_fraction):
    """The stadium loop closes (p(L) = p(0), heading +2π) and its polyline length equals L."""
    road = RingRoad.stadium(1000.0, straight_fraction)
    s = np.linspace(0, 1000.0, 20001)
    x, y, th = road.to_cartesian(s[:-1], np.zeros(s.size - 1))
    # closure: the point just before L approaches p(0)
    gap = math.hypot(x[-1] - x[0], y[-1] - y[0])
    assert gap == pytest.approx(1000.0 / 20000, rel=1e-3)  # one sample spacing
    length = np.sum(np.hypot(np.diff(x), np.diff(y))) + gap
    assert length == pytest.approx(1000.0, rel=1e-6)
    assert np.max(np.abs(np.diff(np.unwrap(th)))) < 1e-2  # heading is continuous


def test_lateral_offset_is_perpendicular_distance():
    """The point at (s, d) lies |d| from (s, 0), perpendicular to the heading, to the right for d > 0."""
    road = RingRoad.stadium(800.0, 0.5)
    s = np.linspace(0, 800, 97)
    x0, y0, th = road.to_cartesian(s, np.zeros_like(s))
    x1, y1, _ = road.to_cartesian(s, np.full_like(s, 4.0))
    np.testing.assert_allclose(np.hypot(x1 - x0, y1 - y0), 4.0)
    cross = np.cos(th) * (y1 - y0) - np.sin(th) * (x1 - x0)  # < 0: to the right of travel
    assert np.all(cross < 0)


def test_curvature_and_lane_scale():
    """κ is the section's on it and 0 elsewhere; a lane 4 m right of a left bend of radius 100 m is 4 % longer."""
    road = RingRoad(1000.0, curves=(CurveSection(100.0, 50.0, 0.01),))
    np.testing.assert_allclose(
        road.curvature(np.array([50.0, 120.0, 149.9, 150.0, 1100.0])), [0.0, 0.01, 0.01, 0.0, 0.01]
    )  # 1100 m wraps to 100 m: on the bend
    assert float(road.lane_scale(np.array(120.0), np.array(4.0))) == pytest.approx(1.04)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(length=-1.0), "length"),
        (dict(length=100.0, n_lanes=0), "n_lanes"),
        (dict(length=100.0, curves=(CurveSection(50.0, 60.0, 0.01),)), "beyond"),
        (dict(length=100.0, curves=(CurveSection(10.0, 20.0, 0.01), CurveSection(20.0, 5.0, 0.01))), "overlaps"),
        (dict(length=100.0, curves=(CurveSection(10.0, 20.0, 0.2),)), "too tight"),
    ],
)
def test_validation(kwargs, match):
    """Bad lengths, lane counts and curve sections raise ValueError."""
    with pytest.raises(ValueError, match=match):
        RingRoad(**kwargs)
