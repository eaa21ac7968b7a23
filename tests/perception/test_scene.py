"""Scene description: road geometry and the converter from the simulator state."""

import numpy as np
import pytest

from cavshield.env.state import TrafficState
from cavshield.perception.scene import SceneSampler, road_lane_coeffs, scene_from_traffic


def _state(s, d, road_length=500.0):
    s = np.asarray(s, float)[None]
    d = np.asarray(d, float)[None]
    z = np.zeros_like(s)
    lane = np.round(d / 4).astype(np.int64)
    return TrafficState(
        s=s,
        d=d,
        speed=z + 20,
        accel=z,
        lane=lane,
        target_lane=lane.copy(),
        lane_change_elapsed=z,
        length=z + 5,
        width=z + 2,
        desired_speed=z + 25,
        behaviour=np.zeros_like(lane),
        is_cav=np.ones_like(lane, bool),
        valid=np.ones_like(lane, bool),
        road_length=np.array([road_length]),
        time=np.zeros(1),
    )


def test_lane_coefficients_closed_form():
    """Ego centred in lane 1 of 3: boundaries at y = +6, +2, -2, -6 m; curvature enters as kappa/2."""
    c = road_lane_coeffs(3, 4.0, 0.0, 0.002)
    assert np.allclose(c[:, 0], [6, 2, -2, -6]) and np.allclose(c[:, 2], 0.001)


def test_scene_from_traffic_wraps_the_ring_and_maps_lanes():
    """A vehicle 10 m behind across the ring seam appears at x = -10; y = -(d - d_ego); lanes round(d/4)."""
    state = _state([495.0, 5.0, 30.0], [4.0, 4.0, 8.0])  # ego slot 1 at s = 5 (lane 1)
    scene = scene_from_traffic(state, 0, 1, n_lanes=3)
    assert scene.ego_lane == 1
    assert np.allclose(scene.boxes[:, 0], [-10.0, 25.0])
    assert np.allclose(scene.boxes[:, 1], [0.0, -4.0])
    assert list(scene.lane) == [1, 2]
    with pytest.raises(ValueError, match="ego slot"):
        scene_from_traffic(state, 0, 7, n_lanes=3)


def test_sampler_is_deterministic_and_valid():
    """Same generator seed → same scene; boxes keep clear of the ego and lanes are in range."""
    a = SceneSampler().sample(np.random.default_rng(9))
    b = SceneSampler().sample(np.random.default_rng(9))
    assert np.array_equal(a.boxes, b.boxes)
    assert np.all((a.lane >= 0) & (a.lane < 3))
    assert not np.any((np.abs(a.boxes[:, 0]) < 2.5) & (np.abs(a.boxes[:, 1]) < 1.0))


def test_scene_from_env_freeway_scenario_renders():
    """A scene converted from env's freeway scenario holds every other vehicle within range, with lanes matching d."""
    from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
    from cavshield.perception.sensors import CameraConfig, LidarConfig, render_camera, scan_lidar

    cfg = FreewayConfig()
    state = initial_state(cfg, 2, np.random.default_rng(0))
    scene = scene_from_traffic(state, 1, 0, n_lanes=cfg.n_lanes)
    L = state.road_length[1]
    ds = (state.s[1] - state.s[1, 0] + L / 2) % L - L / 2
    expected = state.valid[1] & (np.abs(ds) <= 120.0)
    expected[0] = False
    assert len(scene.boxes) == int(expected.sum())
    assert np.array_equal(np.sort(scene.boxes[:, 0]), np.sort(ds[expected]))
    img = render_camera(scene, CameraConfig(height_px=48, width_px=128), np.random.default_rng(0))
    pts = scan_lidar(scene, LidarConfig(n_beams=8, n_azimuth=128), np.random.default_rng(0))
    assert img.shape == (3, 48, 128) and pts.shape[1] == 4
