"""Held-out evaluation of the perception models on generated frames (metrics in :mod:`cavshield.perception.metrics`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cavshield.perception.data import Frame
from cavshield.perception.detector import Detector
from cavshield.perception.metrics import detection_ap
from cavshield.perception.voxel import PillarConfig

#: A ground-truth vehicle with fewer LIDAR points than this is "don't care" (not detectable). [-]
MIN_POINTS = 5
#: Ground-truth boxes whose centre lies within this margin outside the detection range are don't care. [m]
RANGE_MARGIN = 2.0


def detection_ground_truth(
    frame: Frame, pillars: PillarConfig, min_points: int = MIN_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (M', 7) near the detection range and their don't-care flags (M',)."""
    b = frame.scene.boxes
    (x0, x1), (y0, y1) = pillars.x_range, pillars.y_range
    inside = (b[:, 0] >= x0) & (b[:, 0] < x1) & (b[:, 1] >= y0) & (b[:, 1] < y1)
    near = (
        (b[:, 0] >= x0 - RANGE_MARGIN)
        & (b[:, 0] < x1 + RANGE_MARGIN)
        & (b[:, 1] >= y0 - RANGE_MARGIN)
        & (b[:, 1] < y1 + RANGE_MARGIN)
    )
    ignore = ~inside | (frame.box_points < min_points)
    return b[near], ignore[near]


def evaluate_detector(
    detector: Detector, frames: Sequence[Frame], min_points: int = MIN_POINTS, batch_size: int = 8
) -> dict:
    """BEV and 3D AP11 / AP_R40 at IoU 0.7 on frames, plus the detections themselves."""
    dets = []
    for k in range(0, len(frames), batch_size):
        dets += detector.detect([f.cloud for f in frames[k : k + batch_size]])
    gts = [detection_ground_truth(f, detector.config.pillars, min_points) for f in frames]
    ap = detection_ap([d[0] for d in dets], [d[1] for d in dets], [g[0] for g in gts], [g[1] for g in gts], 0.7)
    return {"ap": ap, "detections": dets, "n_gt": int(sum((~g[1]).sum() for g in gts))}


def evaluate_lanes(lanes, frames: Sequence[Frame], batch_size: int = 32) -> dict:
    """TuSimple lane accuracy (threshold scaled from 20 px @ 1280) on held-out frames."""
    from cavshield.perception.lanes import boundary_columns
    from cavshield.perception.metrics import lane_accuracy, tusimple_threshold

    cfg = lanes.config
    cols, exist = [], []
    for k in range(0, len(frames), batch_size):
        c, e = lanes.detect(np.stack([f.image for f in frames[k : k + batch_size]]))
        cols.append(c)
        exist.append(e)
    cols, exist = np.concatenate(cols), np.concatenate(exist)
    gt = [boundary_columns(f.scene, cfg.camera, cfg.row_anchors, cfg.lane_range) for f in frames]
    gt_cols = np.stack([g[0] for g in gt])
    gt_exist = np.stack([g[1] for g in gt])
    threshold = tusimple_threshold(cfg.camera.width_px)
    false_pos = float((exist & ~gt_exist).sum() / max(1, exist.sum()))
    return {
        "accuracy": lane_accuracy(cols, exist, gt_cols, gt_exist, threshold),
        "threshold_px": threshold,
        "false_positive_rate": false_pos,
        "cols": cols,
        "exist": exist,
    }


#: Largest centre distance at which a detection is associated with a ground-truth vehicle. [m]
MATCH_GATE = 2.0


def shared_vision_step(lanes, detector, image: np.ndarray, cloud: np.ndarray):
    """One shared-vision step: lane net + detector + fusion on one camera image and LIDAR cloud.

    Returns ``(FusedVehicle, ego_lane)``.
    """
    from cavshield.perception.fusion import fuse

    cols, exist = lanes.detect(image[None])
    pts, ok = lanes.ground_points(cols[0], exist[0])
    boxes, scores = detector.detect([cloud])[0]
    return fuse(boxes, scores, pts, ok)


def evaluate_fusion(lanes, detector, frames: Sequence[Frame], min_points: int = MIN_POINTS) -> dict:
    """Lane-index accuracy of the fused features and the error statistics of the matched vehicles.

    Every ground-truth vehicle inside the detection range with at least ``min_points`` LIDAR points
    is matched to the nearest detected centre within :data:`MATCH_GATE`; lane accuracy = matched
    vehicles with the correct absolute lane index / matched vehicles; ``recall`` = matched / counted.
    """
    from cavshield.perception.boxes import wrap_angle
    from cavshield.perception.fusion import match_by_centre, perception_error_statistics

    correct = matched = counted = ego_ok = 0
    err = {"x": [], "y": [], "distance": [], "alpha": [], "rotation": []}
    for f in frames:
        fused, ego_lane = shared_vision_step(lanes, detector, f.image, f.cloud)
        ego_ok += int(ego_lane == f.scene.ego_lane)
        gt, ignore = detection_ground_truth(f, detector.config.pillars, min_points)
        near = (f.scene.boxes[:, None, :2] == gt[None, :, :2]).all(axis=2).any(axis=1)
        gt_lane = f.scene.lane[near]
        keep = ~ignore
        gt, gt_lane = gt[keep], gt_lane[keep]
        counted += len(gt)
        m = match_by_centre(np.column_stack([fused.x, fused.y]), gt[:, :2], MATCH_GATE)
        hit = m >= 0
        matched += int(hit.sum())
        correct += int((fused.lane[m[hit]] == gt_lane[hit]).sum())
        g = gt[hit]
        p = m[hit]
        err["x"] += list(fused.x[p] - g[:, 0])
        err["y"] += list(fused.y[p] - g[:, 1])
        err["distance"] += list(fused.distance[p] - np.hypot(g[:, 0], g[:, 1]))
        rot = wrap_angle(g[:, 6])
        err["rotation"] += list(wrap_angle(fused.rotation[p] - rot))
        err["alpha"] += list(wrap_angle(fused.alpha[p] - wrap_angle(rot - np.arctan2(g[:, 1], g[:, 0]))))
    return {
        "lane_accuracy": correct / max(1, matched),
        "recall": matched / max(1, counted),
        "ego_lane_accuracy": ego_ok / max(1, len(frames)),
        "matched": matched,
        "counted": counted,
        "errors": perception_error_statistics(err),
    }
