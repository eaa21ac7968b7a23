"""Own sensors: brute-force reference on random states, occlusion rule, range, KITTI angles, noise bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.env.neighbours import find_neighbours
from cavshield.env.road import RingRoad
from cavshield.env.sensing.detections import N_SLOTS, SLOT_AHEAD, SLOT_LANE_OFFSET, to_kitti, wrap_angle
from cavshield.env.sensing.sensors import (
    DEFAULT_BACKEND,
    SensorConfig,
    apply_range,
    detections_from_neighbours,
    perturb,
    sense,
)
from cavshield.env.state import LANE_WIDTH
from tests.env._states import make_state, random_states

N_LANES = 3


def reference_detections(state, n_lanes, sensor_range, lateral_speed=None):
    """Brute force: scan every other vehicle for each (ego, slot); geometry with scalar math."""
    batch, n = state.s.shape
    present = np.zeros((batch, n, N_SLOTS), dtype=bool)
    index = np.full((batch, n, N_SLOTS), -1)
    feats = {
        k: np.zeros((batch, n, N_SLOTS)) for k in ("distance", "alpha", "rotation", "rel_speed", "gap", "arc_offset")
    }
    lat = np.zeros((batch, n)) if lateral_speed is None else lateral_speed
    for b in range(batch):
        road = state.road_length[b]
        for i in range(n):
            if not state.valid[b, i]:
                continue
            for slot in range(N_SLOTS):
                k = state.lane[b, i] + SLOT_LANE_OFFSET[slot]
                if not 0 <= k < n_lanes:
                    continue
                best = None
                for j in range(n):
                    if j == i or not state.valid[b, j] or k not in (state.lane[b, j], state.target_lane[b, j]):
                        continue
                    after = (state.s[b, j], j) > (state.s[b, i], i)
                    if SLOT_AHEAD[slot]:
                        key = (0 if after else 1, state.s[b, j], j)
                        offset = state.s[b, j] - state.s[b, i] + (0.0 if after else road)
                    else:
                        key = (0 if not after else 1, -state.s[b, j], -j)
                        offset = -(state.s[b, i] - state.s[b, j] + (road if after else 0.0))
                    if best is None or key < best[0]:
                        best = (key, j, offset)
                if best is None:
                    continue
                _, j, offset = best
                forward = offset
                left = state.d[b, i] - state.d[b, j]
                distance = math.hypot(forward, left)
                if distance > sensor_range:
                    continue
                yaw_i = math.atan2(-lat[b, i], max(state.speed[b, i], 1e-9))
                yaw_j = math.atan2(-lat[b, j], max(state.speed[b, j], 1e-9))
                rotation = (yaw_j - yaw_i + math.pi) % (2 * math.pi) - math.pi
                bearing = math.atan2(left, forward)
                present[b, i, slot] = True
                index[b, i, slot] = j
                feats["distance"][b, i, slot] = distance
                feats["rotation"][b, i, slot] = rotation
                feats["alpha"][b, i, slot] = (rotation - bearing + math.pi) % (2 * math.pi) - math.pi
                feats["rel_speed"][b, i, slot] = state.speed[b, j] - state.speed[b, i]
                feats["gap"][b, i, slot] = abs(offset) - (state.length[b, i] + state.length[b, j]) / 2
                feats["arc_offset"][b, i, slot] = offset
    return present, index, feats


def angle_close(a, b, atol):
    """Angles equal modulo 2 pi."""
    return np.abs(wrap_angle(np.asarray(a) - np.asarray(b))) <= atol


BACKENDS = ["numpy"] + (["numba"] if DEFAULT_BACKEND == "numba" else [])


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=60, deadline=None)
@given(
    state=random_states(max_vehicles=7),
    sensor_range=st.floats(10.0, 200.0),
    seed=st.integers(0, 2**31 - 1),
    with_lateral=st.booleans(),
)
def test_matches_brute_force(backend, state, sensor_range, seed, with_lateral):
    """Every slot's detection (who, and all features) equals the brute-force scan with scalar geometry."""
    lateral = np.random.default_rng(seed).uniform(-2, 2, state.shape) if with_lateral else None
    nb = find_neighbours(state, N_LANES)
    det = apply_range(detections_from_neighbours(state, nb, lateral_speed=lateral, backend=backend), sensor_range)
    present, index, feats = reference_detections(state, N_LANES, sensor_range, lateral)
    np.testing.assert_array_equal(det.present, present)
    np.testing.assert_array_equal(det.index, index)
    for key, expected in feats.items():
        got = np.where(present, getattr(det, key), 0.0)
        if key in ("alpha", "rotation"):
            assert np.all(angle_close(got, expected, 1e-9)), key
        else:
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9, err_msg=key)


def test_occlusion_only_nearest_per_lane_and_side():
    """In a lane with three vehicles ahead and two behind, only the nearest of each side is detected."""
    # ego (slot 0) at 500 in lane 1; ahead in lane 1 at 530, 560, 590; behind at 470, 440; lane 0: 520.
    s = [[500.0, 530.0, 560.0, 590.0, 470.0, 440.0, 520.0]]
    lane = [[1, 1, 1, 1, 1, 1, 0]]
    state = make_state(s, lane)
    det = sense(state, find_neighbours(state, N_LANES), SensorConfig(sensor_range=150.0), n_egos=1)
    # slots: ahead own/left/right, behind own/left/right
    np.testing.assert_array_equal(det.index[0, 0], [1, 6, -1, 4, -1, -1])
    # gap ahead own = 30 - (5 + 5)/2 = 25 m; behind own = 30 - 5 = 25 m; arc offsets +30 / -30 m.
    np.testing.assert_allclose(det.gap[0, 0, [0, 3]], [25.0, 25.0])
    np.testing.assert_allclose(det.arc_offset[0, 0, [0, 3]], [30.0, -30.0])


def test_range_limit_is_inclusive_centre_distance():
    """A vehicle 100 m ahead (centre to centre) is detected with range 100 m, one 100.5 m ahead is not."""
    state = make_state([[0.0, 100.0], [0.0, 100.5]], [[0, 0], [0, 0]])
    det = sense(state, find_neighbours(state, N_LANES), SensorConfig(sensor_range=100.0), n_egos=1)
    assert det.present[0, 0, 0] and not det.present[1, 0, 0]
    assert det.index[1, 0, 0] == -1


def test_left_lane_angles_anchor():
    """A parallel car 20 m ahead, one lane left: bearing atan2(4, 20), rotation 0, alpha = -bearing."""
    state = make_state([[100.0, 120.0]], [[1, 0]])
    det = sense(state, find_neighbours(state, N_LANES), SensorConfig(), n_egos=1)
    bearing = math.atan2(LANE_WIDTH, 20.0)  # 0.1974 rad: 4 m to the left at 20 m
    assert det.present[0, 0, 1] and det.lane[0, 0, 1] == 0
    assert det.distance[0, 0, 1] == pytest.approx(math.hypot(20.0, 4.0))
    assert det.rotation[0, 0, 1] == pytest.approx(0.0)
    assert det.alpha[0, 0, 1] == pytest.approx(-bearing)
    ry, alpha_k = to_kitti(det.rotation[0, 0, 1], det.alpha[0, 0, 1])
    # KITTI: alpha = ry - atan2(x, z) with x = -4 (left is negative x), z = 20.
    assert float(alpha_k) == pytest.approx(float(wrap_angle(ry - math.atan2(-4.0, 20.0))))


def test_curved_road_chord_geometry():
    """On a circular ring, a car dθ ahead in the same lane is at chord 2 r sin(dθ/2), alpha dθ/2, rotation dθ."""
    r0, ds = 100.0, 40.0
    road = RingRoad.stadium(2 * math.pi * r0, straight_fraction=0.0, n_lanes=3)  # circle of radius r0
    state = make_state([[10.0, 10.0 + ds]], [[0, 0]], road_length=road.length)
    det = sense(state, find_neighbours(state, N_LANES), SensorConfig(), n_egos=1, road=road)
    dtheta = ds / r0  # 0.4 rad
    assert det.distance[0, 0, 0] == pytest.approx(2 * r0 * math.sin(dtheta / 2))
    assert det.rotation[0, 0, 0] == pytest.approx(dtheta)
    # The chord leaves the tangent at dθ/2 to the left (bearing), so alpha = dθ - dθ/2.
    assert det.alpha[0, 0, 0] == pytest.approx(dtheta / 2)
    assert det.gap[0, 0, 0] == pytest.approx(ds - 5.0)  # the road-frame headway is unchanged


def test_curved_road_across_the_seam():
    """On a closed loop the pair straddling s = 0 gets the same chord as any other pair dθ apart."""
    r0 = 100.0
    road = RingRoad.stadium(2 * math.pi * r0, straight_fraction=0.0, n_lanes=3)
    state = make_state([[road.length - 20.0, 20.0]], [[1, 1]], road_length=road.length)
    det = sense(state, find_neighbours(state, N_LANES), SensorConfig(), n_egos=1, road=road)
    radius = r0 + 4.0  # lane 1 is 4 m outside the reference line (d grows to the right = outwards)
    assert det.distance[0, 0, 0] == pytest.approx(2 * radius * math.sin(40.0 / r0 / 2))


def test_straight_ring_road_equals_road_frame():
    """A RingRoad without curves (periodic strip) gives exactly the road-frame geometry, seam included."""
    road = RingRoad.straight(300.0)
    state = make_state([[290.0, 15.0, 5.0]], [[0, 1, 0]], road_length=300.0)
    nb = find_neighbours(state, N_LANES)
    a = sense(state, nb, SensorConfig(), road=road)
    b = sense(state, nb, SensorConfig())
    np.testing.assert_array_equal(a.distance, b.distance)
    assert a.present[0, 0, 0] and a.distance[0, 0, 0] == pytest.approx(15.0)  # 290 -> 5 across s = 0


@settings(max_examples=40, deadline=None)
@given(random_states(max_vehicles=6), st.integers(0, 2**31 - 1))
def test_noise_within_error_bounds(state, seed):
    """Noisy detections keep the mask and differ from the truth by at most the advertised bounds."""
    config = SensorConfig(
        sensor_range=80.0, distance_noise_std=0.5, angle_noise_std=0.02, speed_noise_std=0.3, noise_clip=2.0
    )
    nb = find_neighbours(state, N_LANES)
    truth = apply_range(detections_from_neighbours(state, nb), config.sensor_range)
    noisy = perturb(truth, config, np.random.default_rng(seed))
    m = truth.present
    np.testing.assert_array_equal(noisy.present, m)
    assert noisy.distance_error_bound == pytest.approx(1.0)  # 2 std x 0.5 m
    assert noisy.angle_error_bound == pytest.approx(0.04)
    assert noisy.speed_error_bound == pytest.approx(0.6)
    tol = 1e-9
    for key, bound in (("distance", 1.0), ("gap", 1.0), ("arc_offset", 1.0), ("rel_speed", 0.6)):
        assert np.all(np.abs(getattr(noisy, key)[m] - getattr(truth, key)[m]) <= bound + tol), key
    for key in ("alpha", "rotation"):
        assert np.all(angle_close(getattr(noisy, key)[m], getattr(truth, key)[m], 0.04 + tol)), key
    assert np.all(noisy.distance[m] >= 0)


def test_noise_is_seeded_and_not_trivial():
    """Same seed gives the same noise; the noise actually changes values; no draws without noise."""
    state = make_state([[0.0, 30.0, 60.0]], [[1, 1, 0]])
    nb = find_neighbours(state, N_LANES)
    config = SensorConfig(distance_noise_std=1.0)
    a = sense(state, nb, config, np.random.default_rng(3))
    b = sense(state, nb, config, np.random.default_rng(3))
    exact = sense(state, nb, SensorConfig())
    np.testing.assert_array_equal(a.distance, b.distance)
    assert np.any(np.abs(a.distance - exact.distance)[a.present] > 1e-6)
    rng = np.random.default_rng(0)
    sense(state, nb, SensorConfig(), rng)
    assert rng.random() == np.random.default_rng(0).random()  # noise-free sensing drew nothing


@pytest.mark.parametrize("shape", [(1, 1), (3, 5), (2, 30)])
def test_shapes(shape):
    """Detections are (B, E, 6) for any batch / vehicle count; n_egos selects the first E slots."""
    rng = np.random.default_rng(0)
    s = np.sort(rng.uniform(0, 1000, shape), axis=1)
    state = make_state(s, rng.integers(0, N_LANES, shape))
    nb = find_neighbours(state, N_LANES)
    n_egos = max(shape[1] // 2, 1)
    det = sense(state, nb, SensorConfig(), n_egos=n_egos)
    assert det.shape == (shape[0], n_egos, N_SLOTS)
    full = sense(state, nb, SensorConfig())
    np.testing.assert_array_equal(full.index[:, :n_egos], det.index)


def test_outer_lane_slots_absent():
    """An ego in lane 0 has no left-lane detections; one in the last lane has no right-lane ones."""
    state = make_state([[0.0, 20.0, 40.0, 60.0]], [[0, 2, 1, 1]])
    det = sense(state, find_neighbours(state, N_LANES), SensorConfig())
    assert not det.present[0, 0, [1, 4]].any()
    assert not det.present[0, 1, [2, 5]].any()


@pytest.mark.parametrize(
    "field,value",
    [
        ("sensor_range", 0.0),
        ("sensor_range", float("inf")),
        ("distance_noise_std", -1.0),
        ("noise_clip", float("nan")),
        ("angle_noise_std", True),
    ],
)
def test_config_validation(field, value):
    """Bad sensor parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        SensorConfig(**{field: value})


def test_noisy_sense_needs_rng():
    """Asking for noisy detections without a generator is an error, not silent ground truth."""
    state = make_state([[0.0, 30.0]], [[0, 0]])
    with pytest.raises(ValueError, match="rng"):
        sense(state, find_neighbours(state, N_LANES), SensorConfig(speed_noise_std=1.0))


@pytest.mark.skipif(DEFAULT_BACKEND != "numba", reason="numba is not installed: only the numpy path exists")
@pytest.mark.parametrize("curved", [False, True])
def test_numba_backend_equals_numpy(curved):
    """The compiled kernel gives the numpy path's detections (indices exact, features to 1e-12)."""
    rng = np.random.default_rng(11)
    shape = (4, 20)
    road = RingRoad.stadium(600.0) if curved else None
    s = rng.uniform(0, 600.0, shape)
    state = make_state(
        s,
        rng.integers(0, N_LANES, shape),
        road_length=600.0,
        speed=rng.uniform(0, 30, shape),
        target_lane=np.clip(rng.integers(0, N_LANES, shape), 0, N_LANES - 1),
        valid=rng.random(shape) < 0.9,
    )
    nb = find_neighbours(state, N_LANES)
    lateral = rng.uniform(-1.5, 1.5, shape)
    a = detections_from_neighbours(state, nb, 12, road, lateral, backend="numpy")
    b = detections_from_neighbours(state, nb, 12, road, lateral, backend="numba")
    np.testing.assert_array_equal(a.present, b.present)
    np.testing.assert_array_equal(a.index, b.index)
    np.testing.assert_array_equal(a.lane, b.lane)
    m = a.present
    for key in ("distance", "gap", "arc_offset", "rel_speed"):
        np.testing.assert_allclose(getattr(b, key)[m], getattr(a, key)[m], rtol=0, atol=1e-12, err_msg=key)
    for key in ("alpha", "rotation"):
        assert np.all(angle_close(getattr(b, key)[m], getattr(a, key)[m], 1e-12)), key
