"""Line-of-sight occlusion (:mod:`cavshield.env.sensing.occlusion`) against a brute-force reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.env.road import RingRoad
from cavshield.env.sensing import occlusion as oc
from cavshield.env.sensing.occlusion import OcclusionConfig, curve_sight_distance, occluders, visible_distance

#: Brute-force resolution along the lane [m] and of the boundary polylines [points per piece].
_BRUTE_STEP = 0.1
_POLY_POINTS = 2000


def _brute_visible(road: RingRoad, config: OcclusionConfig, s0: float, d0: float, dk: float) -> float:
    """Dense samples along the lane; a sample is visible iff within range and its segment from the ego crosses
    no edge of the occluders drawn as fine polylines (boundary arc + the two radial edges of each section)."""
    e = np.array(road.to_cartesian(np.array([s0]), np.array([d0]))[:2])[:, 0]
    edges = []
    for section in road.curves:
        kap = section.curvature
        inner = -config.boundary_offset if kap > 0 else (road.n_lanes - 1) * road.lane_width + config.boundary_offset
        s = np.linspace(section.start, section.start + section.length, _POLY_POINTS)
        x, y, _ = road.to_cartesian(s, np.full_like(s, inner))
        xr, yr, th = road.to_cartesian(s[:1], np.zeros(1))
        centre = np.array([xr[0] - math.sin(th[0]) / kap, yr[0] + math.cos(th[0]) / kap])
        pts = np.stack([x, y], 1)
        edges += [np.stack([pts[:-1], pts[1:]], 1), np.array([[centre, pts[0]], [centre, pts[-1]]])]
    edges = np.concatenate(edges)
    a, b = edges[:, 0], edges[:, 1]
    deltas = np.arange(_BRUTE_STEP, config.max_arc + 1e-9, _BRUTE_STEP)
    q = np.stack(road.to_cartesian(s0 + deltas, np.full_like(deltas, dk))[:2], 1)

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    d = q - e  # (M, 2)
    d1 = cross(d[:, None], a[None] - e)
    d2 = cross(d[:, None], b[None] - e)
    d3 = cross((b - a)[None], e - a[None])
    d4 = cross((b - a)[None], q[:, None] - a[None])
    blocked = np.any((d1 * d2 < 0) & (d3 * d4 < 0), axis=1)
    visible = ~blocked & (np.hypot(d[:, 0], d[:, 1]) <= config.sensor_range)
    if visible.all():
        return float(deltas[-1])
    first = int(np.argmin(visible))
    return float(deltas[first - 1]) if first > 0 else 0.0


@settings(max_examples=40, deadline=None)
@given(
    length=st.floats(600.0, 1400.0),
    straight=st.floats(0.2, 0.7),
    offset=st.floats(1.0, 8.0),
    s0=st.floats(0.0, 1.0),
    lanes=st.tuples(st.integers(0, 2), st.integers(0, 2)),
)
def test_visible_distance_matches_brute_force_line_of_sight(length, straight, offset, s0, lanes):
    """On stadium loops the kernel's visible distance equals the brute-force line-of-sight distance
    (within the brute force's 0.1 m sampling plus the polyline's chord error)."""
    road = RingRoad.stadium(length, straight, 3)
    config = OcclusionConfig(boundary_offset=offset)
    s0 = s0 * length
    d0, dk = lanes[0] * road.lane_width, lanes[1] * road.lane_width
    got = float(visible_distance(occluders(road, config), s0, d0, dk, config, backend="numpy"))
    want = _brute_visible(road, config, s0, d0, dk)
    assert abs(got - want) <= 0.25, (got, want)


def test_closed_form_on_a_long_curve():
    """Ego in the middle of a long bend: the visible arc is 2 R acos(1 - e / R) in its lane and
    (acos(r_b/R) + acos(r_b/R_k)) R_ref in another (module docstring), to the bisection's resolution."""
    road = RingRoad.stadium(2000.0, 0.2, 3)  # bends of 800 m, radius 254.6 m: the sight line stays in the bend
    config = OcclusionConfig(boundary_offset=4.0, sensor_range=300.0)
    occ = occluders(road, config)
    r_ref = 800.0 / math.pi
    s0 = 200.0 + 400.0 - 100.0  # well inside bend 1 (it starts at s = 200)
    got = visible_distance(occ, [s0, s0], [0.0, 0.0], [0.0, 8.0], config)
    want_own = curve_sight_distance(r_ref, 4.0)
    want_right = curve_sight_distance(r_ref, 4.0, target_radius=r_ref + 8.0)
    resolution = config.march_step / 2**config.bisect_iterations
    assert want_own - resolution <= got[0] <= want_own
    assert want_right - resolution <= got[1] <= want_right


def test_straight_road_sees_to_the_range():
    """Without curves only the range limits the sight: Δ = sqrt(range² - Δd²) along a straight lane."""
    road = RingRoad.stadium(4000.0, 0.9, 3)
    config = OcclusionConfig()
    got = visible_distance(occluders(road, config), [10.0, 10.0], [0.0, 0.0], [0.0, 8.0], config)
    resolution = config.march_step / 2**config.bisect_iterations
    np.testing.assert_allclose(got, [100.0, math.sqrt(100.0**2 - 64.0)], atol=resolution)


@pytest.mark.skipif(oc._numba_visibility is None, reason="numba not installed")
@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_numba_equals_numpy(shape):
    """The compiled kernel returns the numpy reference's values bit for bit, for any batch shape."""
    road = RingRoad.stadium(1000.0, 0.5, 3)
    config = OcclusionConfig()
    occ = occluders(road, config)
    rng = np.random.default_rng(3)
    s0 = rng.uniform(0, 1000, shape)
    d0 = rng.integers(0, 3, shape) * 4.0
    dk = rng.integers(0, 3, shape) * 4.0
    a = visible_distance(occ, s0, d0, dk, config, backend="numpy")
    b = visible_distance(occ, s0, d0, dk, config, backend="numba")
    assert a.shape == shape and np.array_equal(a, b)


def test_invalid_config():
    """Bad parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match="boundary_offset"):
        OcclusionConfig(boundary_offset=-1.0)
    with pytest.raises(ValueError, match="bisect_iterations"):
        OcclusionConfig(bisect_iterations=-1)
    with pytest.raises(ValueError, match="backend"):
        visible_distance(occluders(RingRoad.stadium(1000.0), OcclusionConfig()), 0.0, 0.0, 0.0, OcclusionConfig(), "x")
