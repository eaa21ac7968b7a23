"""AP and lane accuracy on hand-made cases."""

import numpy as np
import pytest

from cavshield.perception.metrics import average_precision, detection_ap, lane_accuracy, tusimple_threshold


def _box(x, y=0.0):
    return [x, y, 0.75, 4.0, 2.0, 1.5, 0.0]


def test_perfect_detections_give_100():
    """Detections equal to every ground truth: AP11 = AP_R40 = 100."""
    gt = [np.array([_box(10), _box(20)])]
    ap = detection_ap(gt, [np.array([0.9, 0.8])], gt, [np.zeros(2, bool)])
    assert ap["bev"]["AP_R40"] == pytest.approx(100) and ap["3d"]["AP11"] == pytest.approx(100)


def test_half_recall_and_false_positive_ranking():
    """GT 2 boxes, dets: TP (0.9), FP (0.8), TP (0.7): p̂ = 1 up to r = 0.5, 2/3 up to r = 1.

    AP11 = (6·1 + 5·2/3) / 11; AP_R40 = (20·1 + 20·2/3) / 40.
    """
    gt = [np.array([_box(10), _box(20)])]
    det = [np.array([_box(10), _box(40), _box(20.05)])]
    ap = detection_ap(det, [np.array([0.9, 0.8, 0.7])], gt, [np.zeros(2, bool)])["bev"]
    assert ap["AP11"] == pytest.approx(100 * (6 + 5 * 2 / 3) / 11)
    assert ap["AP_R40"] == pytest.approx(100 * (20 + 20 * 2 / 3) / 40)


def test_iou_below_threshold_is_a_false_positive_and_dont_care_is_ignored():
    """A box shifted 1 m (BEV IoU 0.6 < 0.7) is a miss; a detection on a don't-care box counts for nothing."""
    gt = [np.array([_box(10), _box(30)])]
    det = [np.array([_box(11), _box(30)])]
    ap = detection_ap(det, [np.array([0.9, 0.8])], gt, [np.array([False, True])])["bev"]
    assert ap["AP_R40"] == pytest.approx(0.0)  # the only counted GT is missed
    ap = detection_ap(det, [np.array([0.5, 0.9])], gt, [np.array([True, False])])["bev"]
    assert ap["AP_R40"] == pytest.approx(100.0)  # box 30 found; box 11 matches nothing counted?
    # (the 11 m box overlaps the don't-care GT at 10 m with IoU 0.6 < 0.7, so it is a false positive
    #  ranked below the true positive: precision stays 1 until full recall.)


def test_average_precision_without_detections_is_zero():
    """No detections and one GT: AP = 0."""
    assert average_precision(np.zeros(0), np.zeros(0, bool), 1)["AP11"] == 0.0


def test_lane_accuracy_counts_ground_truth_points():
    """3 GT points, one predicted 5 px off (> 4 px) and one missing: accuracy 1/3; extra predictions do not count."""
    gt_cols = np.array([[10.0, 20.0, 30.0, -1.0]])
    gt_exist = np.array([[True, True, True, False]])
    pred_cols = np.array([[11.0, 25.0, 30.0, 50.0]])
    pred_exist = np.array([[True, True, False, True]])
    assert lane_accuracy(pred_cols, pred_exist, gt_cols, gt_exist, tusimple_threshold(256)) == pytest.approx(1 / 3)
