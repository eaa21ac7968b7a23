"""LearnedFeatures: slot association with the env's V2V FeatureSource protocol."""

import numpy as np

import cavshield.perception.features as features
from cavshield.env.neighbours import find_neighbours
from cavshield.env.sensing.sensors import detections_from_neighbours
from cavshield.perception.features import LearnedFeatures, PerceptionBounds
from cavshield.perception.fusion import fuse
from cavshield.perception.lanes import LaneDetector, boundary_columns
from tests.perception._tiny import TINY_LANES
from tests.perception.test_scene import _state


def test_learned_features_fill_ahead_slots_from_fused_detections(monkeypatch, tmp_path):
    """With a pipeline that reports the true boxes, ahead slots carry the fused lane / distance and the bounds."""

    def perfect_step(lanes, detector, image, cloud):
        scene = perfect_step.scene
        cols, exist = boundary_columns(scene, TINY_LANES.camera, TINY_LANES.row_anchors, TINY_LANES.lane_range)
        pts, ok = LaneDetector(TINY_LANES).ground_points(cols, exist)
        ahead = scene.boxes[:, 0] > 0
        return fuse(scene.boxes[ahead], np.ones(int(ahead.sum())), pts, ok)

    real_scene = features.scene_from_traffic

    def recording_scene(*args, **kwargs):
        perfect_step.scene = real_scene(*args, **kwargs)
        return perfect_step.scene

    monkeypatch.setattr(features, "shared_vision_step", perfect_step)
    monkeypatch.setattr(features, "scene_from_traffic", recording_scene)
    state = _state([10.0, 40.0, 30.0, 0.0], [4.0, 4.0, 0.0, 8.0])  # ego 0 in lane 1
    nb = find_neighbours(state, 3)
    geometry = detections_from_neighbours(state, nb, n_egos=1)
    bounds = PerceptionBounds(0.3, 0.3, 0.1, 0.02, 0.01, 0.05)
    bounds.save(tmp_path / "b.json")
    assert PerceptionBounds.load(tmp_path / "b.json") == bounds

    class _Cam:
        config = TINY_LANES

    src = LearnedFeatures(_Cam(), None, bounds)
    out = src(state, geometry, np.random.default_rng(0))
    # slot 0 ahead_own: vehicle 1 (30 m ahead, lane 1); slot 1 ahead_left: vehicle 2 (20 m, lane 0).
    assert out.present[0, 0, 0] and out.index[0, 0, 0] == 1 and out.lane[0, 0, 0] == 1
    assert np.isclose(out.distance[0, 0, 0], 30.0)
    assert out.present[0, 0, 1] and out.lane[0, 0, 1] == 0 and np.isclose(out.distance[0, 0, 1], np.hypot(20, 4))
    assert np.all(np.asarray(out.distance_error_bound)[:3] == 0.3)


def test_bounds_from_fusion_evaluation():
    """Bounds are the p99 entries; angle bound = max(alpha, rotation); rates from accuracy and recall; none matched → ValueError."""
    import pytest

    errors = {
        k: {"p50": 0.1, "p99": v, "max": 1.0, "n": 10}
        for k, v in (("x", 0.6), ("y", 0.3), ("distance", 0.4), ("alpha", 0.1), ("rotation", 0.08))
    }
    b = PerceptionBounds.from_fusion_evaluation({"errors": errors, "lane_accuracy": 0.98, "recall": 0.9, "matched": 10})
    assert (b.distance_error_bound, b.longitudinal_error_bound, b.angle_error_bound) == (0.4, 0.6, 0.1)
    assert b.lane_error_rate == pytest.approx(0.02) and b.miss_rate == pytest.approx(0.1)
    with pytest.raises(ValueError, match="cannot be measured"):
        PerceptionBounds.from_fusion_evaluation({"errors": errors, "lane_accuracy": 1, "recall": 0, "matched": 0})
    worst = PerceptionBounds.from_fusion_evaluation(
        {"errors": errors, "lane_accuracy": 0.98, "recall": 0.9, "matched": 10}, worst_case=True
    )
    assert worst.distance_error_bound == 1.0 and worst.quantile == 1.0  # the "max" entries


def test_bounds_hand_the_position_bound_to_the_shield():
    """The shield's position error is the larger of the distance and longitudinal quantiles; speed and age are the caller's."""
    from cavshield.shield.uncertainty import UncertaintyBounds

    b = PerceptionBounds(0.4, 0.6, 0.3, 0.1, 0.0, 0.05)
    assert b.position_error_bound == 0.6
    assert b.uncertainty_bounds() == UncertaintyBounds(position_error=0.6)
    assert b.uncertainty_bounds(speed_error=0.5, message_age=0.2) == UncertaintyBounds(0.6, 0.5, 0.2)
    assert PerceptionBounds(0.7, 0.6, 0.3, 0.1, 0.0, 0.05).uncertainty_bounds().position_error == 0.7
