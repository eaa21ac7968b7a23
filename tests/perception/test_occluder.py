"""The occluding wall on the inside of a curve in the synthetic camera and LIDAR (the simulator's occluder)."""

from __future__ import annotations

import numpy as np

from cavshield.env.sensing.occlusion import OcclusionConfig, curve_sight_distance
from cavshield.perception.scene import WALL_HEIGHT, WALL_OFFSET, Scene, road_lane_coeffs, wall_coeffs
from cavshield.perception.sensors import (
    CameraConfig,
    LidarConfig,
    points_in_boxes,
    ray_wall_intersection,
    render_camera,
    scan_lidar,
)

KAPPA = 1 / 80.0  # left bend of radius 80 m (about obstacle-corner's)


def _bend_scene(box_x: float, wall: bool) -> Scene:
    """Ego in lane 0 (the inner lane) of a 3-lane left bend, one car in lane 0 ``box_x`` metres ahead."""
    y = 0.5 * KAPPA * box_x**2  # lane 0's centre at x
    boxes = np.array([[box_x, y, 0.75, 4.5, 1.9, 1.5, np.arctan(KAPPA * box_x)]])
    return Scene(
        lane_coeffs=road_lane_coeffs(3, 0.0, 0.0, KAPPA),
        boxes=boxes,
        lane=np.array([0]),
        ego_lane=0,
        wall=wall_coeffs(3, 0.0, 0.0, KAPPA) if wall else None,
    )


def test_wall_offset_is_the_simulators_occluder():
    assert WALL_OFFSET == OcclusionConfig().boundary_offset


def test_ray_wall_intersection_matches_a_brute_force_march():
    """Random rays against a random wall: the solver's first hit agrees with a fine march over t for the sign change
    of y(t) - wall(x(t)) with 0 <= z <= H (brute force)."""
    rng = np.random.default_rng(0)
    wall = np.array([3.0, 0.05, 0.01])
    origin = np.array([0.0, 0.0, 1.73])
    dirs = rng.normal(size=(120, 3))
    dirs[:, 2] *= 0.1
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t = ray_wall_intersection(origin, dirs, wall)
    grid = np.linspace(1e-6, 120.0, 60_001)
    for k in range(len(dirs)):
        p = origin[None] + grid[:, None] * dirs[k][None]
        f = p[:, 1] - (wall[0] + wall[1] * p[:, 0] + wall[2] * p[:, 0] ** 2)
        inside = (p[:, 2] >= 0) & (p[:, 2] <= WALL_HEIGHT)
        cross = np.flatnonzero((np.sign(f[:-1]) != np.sign(f[1:])) & inside[1:])
        if len(cross) == 0:
            assert not np.isfinite(t[k]) or t[k] > 119.9
        else:
            assert abs(t[k] - grid[cross[0] + 1]) < 3e-3


def test_lidar_and_camera_hide_a_car_behind_the_inside_of_the_bend():
    """A car in the inner lane beyond the wall's sight line returns no LIDAR points and shows in no pixel with the
    wall, and is seen without it; a car inside the sight distance is seen either way. The sight distance is the
    simulator's closed form (:func:`cavshield.env.sensing.occlusion.curve_sight_distance`)."""
    sight = float(curve_sight_distance(1 / KAPPA, WALL_OFFSET))  # about 50.7 m
    lidar = LidarConfig(dropout=0.0, range_noise_std=0.0)
    rng = np.random.default_rng(1)
    for x, hidden in ((0.6 * sight, False), (1.6 * sight, True)):
        counts = {}
        for wall in (False, True):
            scene = _bend_scene(x, wall)
            points = scan_lidar(scene, lidar, rng, noiseless=True)
            counts[wall] = int(points_in_boxes(points[:, :3], scene.boxes).sum())
        assert counts[False] > 0
        assert (counts[True] == 0) if hidden else (counts[True] > 0)
    camera = CameraConfig(noise_std=0.0, brightness_jitter=0.0)
    hidden_car = _bend_scene(1.6 * sight, True)
    no_car = Scene(hidden_car.lane_coeffs, np.zeros((0, 7)), np.zeros(0, dtype=np.int64), 0, wall=hidden_car.wall)
    image = render_camera(hidden_car, camera, np.random.default_rng(2))
    assert np.array_equal(image, render_camera(no_car, camera, np.random.default_rng(2)))  # not one pixel of it
    seen = render_camera(_bend_scene(1.6 * sight, False), camera, np.random.default_rng(2))
    assert not np.array_equal(image, seen)  # without the wall the car (and no wall) is drawn
