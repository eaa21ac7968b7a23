"""Synthetic sensors against closed-form geometry."""

import math

import numpy as np
import pytest

from cavshield.perception.scene import Scene, SceneSampler, road_lane_coeffs
from cavshield.perception.sensors import (
    CameraConfig,
    LidarConfig,
    _camera_candidates,
    _lidar_candidates,
    first_hits,
    points_in_boxes,
    ray_box_intersection,
    render_camera,
    scan_lidar,
)


def _scene(boxes, ego_lane=1):
    boxes = np.asarray(boxes, float).reshape(-1, 7)
    return Scene(road_lane_coeffs(3, 4.0 * ego_lane, 0.0, 0.0), boxes, np.full(len(boxes), ego_lane), ego_lane)


def test_projection_matches_pinhole_closed_form():
    """A ground point at distance x projects to row cy + fy*h/x and column cx - fx*y/x."""
    cam = CameraConfig()
    x, y = 20.0, 3.0
    u, v = cam.project(np.array([x, y, 0.0]))
    # Resized intrinsics: fx = 721.5*256/1242, fy = 721.5*96/375, cx = 609.6*256/1242, cy = 172.9*96/375.
    fx, fy = 721.5 * 256 / 1242, 721.5 * 96 / 375
    cx, cy = 609.6 * 256 / 1242, 172.9 * 96 / 375
    assert u == pytest.approx(cx - fx * y / x)
    assert v == pytest.approx(cy + fy * 1.65 / x)
    assert cam.ground_distance_of_row(v) == pytest.approx(x)


def test_box_renders_where_the_pinhole_model_says():
    """The rear face of a box straight ahead covers exactly the pixels inside its projected rectangle."""
    cam = CameraConfig(noise_std=0.0, brightness_jitter=0.0)
    box = [15.0, 0.0, 0.75, 4.0, 2.0, 1.5, 0.0]
    img = render_camera(_scene([box]), cam, np.random.default_rng(0))
    empty = render_camera(_scene([]), cam, np.random.default_rng(0))
    changed = np.any(np.abs(img - empty) > 1e-6, axis=0)
    # Rear face at x = 13 m, |y| <= 1, 0 <= z <= 1.5: columns cx -/+ fx*1/13, rows cy + fy*(1.65-z)/13.
    rear = 15.0 - 2.0
    u0, u1 = cam.cx - cam.fx * 1.0 / rear, cam.cx + cam.fx * 1.0 / rear
    v0, v1 = cam.cy + cam.fy * (1.65 - 1.5) / rear, cam.cy + cam.fy * 1.65 / rear
    centre_col, centre_row = int((u0 + u1) / 2), int((v0 + v1) / 2)
    assert changed[centre_row, centre_col]
    cols = np.flatnonzero(changed[centre_row])
    # Contact shadow widens the changed region only below the box; on the centre row: the face itself.
    assert cols.min() == pytest.approx(u0 - 0.5, abs=1.0) and cols.max() == pytest.approx(u1 - 0.5, abs=1.0)
    assert not changed[int(v0) - 2, centre_col]  # above the roof: sky unchanged


def test_lidar_ranges_match_analytic_ray_box_hits():
    """Noise-free returns on a box ahead lie on its rear face (x = x_c - l/2) or roof; ground returns at h/tan(-elev)."""
    lidar = LidarConfig(n_beams=16, n_azimuth=360, elevation_min=math.radians(-10), elevation_max=0.0)
    box = [12.0, 0.0, 0.8, 4.0, 2.0, 1.6, 0.0]
    pts = scan_lidar(_scene([box]), lidar, np.random.default_rng(0), noiseless=True)
    on_box = points_in_boxes(pts, np.array([box]), margin=1e-4)
    assert on_box[0] > 10
    # The sensor (1.73 m) is above the roof (1.6 m): every box return lies on the rear face x = 10 or
    # on the roof z = 1.6; the range along each ray is then the analytic slab entry.
    rear = np.abs(pts[:, 0] - 10.0) < 1e-3
    roof = (np.abs(pts[:, 2] - 1.6) < 1e-3) & (pts[:, 0] > 10.0 - 1e-3)
    assert rear.sum() > 0 and roof.sum() > 0
    assert (rear | roof).sum() == on_box[0]
    inside = rear | roof
    # Ground returns: range = h / sin(-elevation) for the lowest beam straight ahead is past the box,
    # so check a backward ray instead: azimuth 180°, elevation -10° hits the ground at x = -h/tan(10°).
    back = (pts[:, 0] < 0) & (np.abs(pts[:, 1]) < 1e-6)
    expected = -1.73 / math.tan(math.radians(10))
    assert np.max(pts[back, 0]) == pytest.approx(expected, rel=1e-5)  # the lowest beam lands nearest
    assert np.allclose(pts[~inside, 2], 0.0, atol=1e-5)  # all other returns are on the ground


def test_culled_ray_casting_equals_brute_force():
    """The per-box candidate culling returns exactly the brute-force first hits (camera and LIDAR)."""
    rng = np.random.default_rng(3)
    for _ in range(3):
        scene = SceneSampler().sample(rng)
        lidar = LidarConfig(n_beams=16, n_azimuth=256)
        dirs = lidar.ray_directions()
        o = np.array([0, 0, lidar.mount_height])
        brute = ray_box_intersection(o, dirs, scene.boxes)
        culled = first_hits(o, dirs, scene.boxes, _lidar_candidates(scene.boxes, lidar))
        assert all(np.array_equal(a, b) for a, b in zip(brute, culled))
        cam = CameraConfig(height_px=48, width_px=128)
        rays = cam.pixel_rays().reshape(-1, 3)
        o = np.array([0, 0, cam.mount_height])
        brute = ray_box_intersection(o, rays, scene.boxes)
        culled = first_hits(o, rays, scene.boxes, _camera_candidates(scene.boxes, cam))
        assert all(np.array_equal(a, b) for a, b in zip(brute, culled))


def test_ray_box_intersection_rotated_box():
    """A ray along x hits a box rotated by 90° at x_c - w/2 (its side)."""
    t, idx, axis = ray_box_intersection(
        np.zeros(3), np.array([[1.0, 0, 0]]), np.array([[10.0, 0, 0, 4.0, 2.0, 2.0, math.pi / 2]])
    )
    assert t[0] == pytest.approx(9.0) and idx[0] == 0 and axis[0] == 1


def test_sensors_are_deterministic_under_a_seed():
    """Same seed → identical image and point cloud; another seed → different noise."""
    scene = SceneSampler().sample(np.random.default_rng(5))
    cam, lidar = CameraConfig(height_px=48, width_px=128), LidarConfig(n_beams=8, n_azimuth=128)
    a = render_camera(scene, cam, np.random.default_rng(1)), scan_lidar(scene, lidar, np.random.default_rng(1))
    b = render_camera(scene, cam, np.random.default_rng(1)), scan_lidar(scene, lidar, np.random.default_rng(1))
    c = scan_lidar(scene, lidar, np.random.default_rng(2))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not (len(c) == len(a[1]) and np.array_equal(c, a[1]))


def test_lidar_dropout_rate():
    """About `dropout` of the returns are lost (binomial 5-sigma band)."""
    scene = _scene([])
    lidar = LidarConfig(n_beams=32, n_azimuth=512, dropout=0.2, elevation_max=-0.05)
    n_rays = 32 * 512  # every ray hits the ground within range
    pts = scan_lidar(scene, lidar, np.random.default_rng(0))
    sd = math.sqrt(n_rays * 0.2 * 0.8)
    assert abs((n_rays - len(pts)) - 0.2 * n_rays) < 5 * sd


def test_invalid_configs_raise():
    """Bad sensor parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match="dropout"):
        LidarConfig(dropout=1.5)
    with pytest.raises(ValueError, match="height_px"):
        CameraConfig(height_px=2)
