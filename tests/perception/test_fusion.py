"""Fusion of boxes and lane marks on constructed scenes."""

import numpy as np
import pytest

from cavshield.perception.fusion import (
    fit_boundaries,
    fuse,
    lane_index_of,
    match_by_centre,
    perception_error_statistics,
)
from cavshield.perception.lanes import LaneDetector, boundary_columns
from cavshield.perception.scene import SceneSampler
from tests.perception._tiny import TINY_LANES


def _gt_lane_points(scene, config):
    cols, exist = boundary_columns(scene, config.camera, config.row_anchors, config.lane_range)
    return LaneDetector(config).ground_points(cols, exist)


@pytest.mark.parametrize("seed", range(6))
def test_fused_lane_index_equals_truth_with_exact_lane_marks(seed):
    """With the true lane-mark pixels, every vehicle within 60 m ahead gets its true absolute lane."""
    scene = SceneSampler().sample(np.random.default_rng(seed))
    pts, ok = _gt_lane_points(scene, TINY_LANES)
    ahead = (scene.boxes[:, 0] > 3) & (scene.boxes[:, 0] < 60)
    boxes = scene.boxes[ahead]
    fused, ego_lane = fuse(boxes, np.ones(len(boxes)), pts, ok)
    assert ego_lane == scene.ego_lane
    # Lane-changing vehicles sit up to 0.45 w from their source lane centre: still inside the source lane.
    assert np.array_equal(fused.lane, scene.lane[ahead])


def test_missing_boundary_is_filled_from_a_neighbour():
    """Dropping every point of the left road edge still gives the right lanes (edge = next boundary + w)."""
    scene = SceneSampler().sample(np.random.default_rng(11))
    pts, ok = _gt_lane_points(scene, TINY_LANES)
    ok[:, 0] = False
    coeffs, found, _ = fit_boundaries(pts, ok)
    assert found.all()
    assert coeffs[0, 0] == pytest.approx(scene.lane_coeffs[0, 0], abs=0.3)


def test_lane_index_of_straight_road_closed_form():
    """Boundaries y = 2, -2, -6, -10: y = 0 → lane 0, y = -4 → lane 1, y = -8 → lane 2, y = 5 clipped to 0."""
    coeffs = np.array([[2.0, 0, 0], [-2.0, 0, 0], [-6.0, 0, 0], [-10.0, 0, 0]])
    lanes = lane_index_of(
        np.full(4, 20.0), np.array([0.0, -4, -8, 5]), coeffs, np.ones(4, bool), np.tile([3.0, 80.0], (4, 1))
    )
    assert list(lanes) == [0, 1, 2, 0]


def test_features_follow_the_env_convention():
    """A vehicle at (10, 10) with yaw 0: distance 10√2, rotation 0, alpha = -bearing = -π/4."""
    coeffs_pts = np.zeros((2, 4, 2))
    fused, _ = fuse(np.array([[10.0, 10.0, 0.75, 4, 2, 1.5, 0.0]]), np.ones(1), coeffs_pts, np.zeros((2, 4), bool))
    assert fused.distance[0] == pytest.approx(10 * np.sqrt(2))
    assert fused.alpha[0] == pytest.approx(-np.pi / 4) and fused.rotation[0] == 0.0
    assert fused.lane[0] == -1  # no lane marks → unknown


def test_matching_and_error_statistics():
    """Greedy centre matching respects the gate; quantiles of |errors| are computed on absolute values."""
    m = match_by_centre(np.array([[0.0, 0], [10, 0]]), np.array([[0.5, 0], [30, 0]]), 2.0)
    assert list(m) == [0, -1]
    stats = perception_error_statistics({"x": [-1.0, 1.0, 3.0]})
    assert stats["x"]["max"] == 3.0 and stats["x"]["p50"] == 1.0


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("drop", [0.0, 0.5, 0.85, 0.97, 1.0])
def test_batched_boundary_fit_equals_the_reference(seed, drop):
    """The batched fit gives np.polyfit's coefficients (to 1e-9), the same found flags, ranges and lanes."""
    from cavshield.perception.fusion import fit_boundaries_reference, fuse_reference

    rng = np.random.default_rng(seed)
    scene = SceneSampler().sample(rng)
    pts, ok = _gt_lane_points(scene, TINY_LANES)
    pts = pts + rng.normal(0, 0.05, pts.shape)  # a lane net's noise: no exact fit
    ok = ok & (rng.random(ok.shape) >= drop)
    for fast, ref in zip(fit_boundaries(pts, ok), fit_boundaries_reference(pts, ok)):
        assert fast.shape == ref.shape and np.allclose(fast, ref, rtol=1e-9, atol=1e-9)
    boxes = scene.boxes
    fused, ego = fuse(boxes, np.ones(len(boxes)), pts, ok)
    fused_ref, ego_ref = fuse_reference(boxes, np.ones(len(boxes)), pts, ok)
    assert ego == ego_ref and np.array_equal(fused.lane, fused_ref.lane)
