"""Perception metrics: detection AP (KITTI AP11 and AP_R40), lane accuracy, fusion accuracy, speed.

**Detection AP** (Geiger et al., KITTI 2012; Simonelli et al. 2019 for R40). Detections of all frames
are sorted by score; each is matched to the unmatched ground-truth box of its frame with the highest
IoU (rotated BEV or 3D) if that IoU ≥ the threshold (0.7 for cars). A match with a *don't-care*
ground truth (too few LIDAR points to be detectable, see ``min_points``) is neither a true nor a false
positive; a don't-care box is never counted as missed. Interpolated precision
``p̂(r) = max_{r' ≥ r} p(r')``; AP11 averages p̂ over r ∈ {0, 0.1, …, 1}, AP_R40 over
r ∈ {1/40, 2/40, …, 1}. Reported in percent.

**Lane accuracy** (TuSimple / Ultra-Fast-Lane-Detection): over all row anchors of all lanes of all
images, correct points / ground-truth points, where a ground-truth point is an anchor at which the
lane exists and a prediction is correct when the lane is predicted present there with a column
within ``threshold_px`` of the truth (TuSimple: 20 px on 1280-px-wide images, scaled with the image
width here).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from cavshield.perception import boxes as bx

#: TuSimple's pixel threshold on its 1280-pixel-wide images. [px]
TUSIMPLE_THRESHOLD_PX = 20.0
TUSIMPLE_WIDTH_PX = 1280


def tusimple_threshold(width_px: int) -> float:
    """TuSimple's 20 px threshold scaled to an image ``width_px`` wide. [px]

    >>> tusimple_threshold(256)
    4.0
    """
    return TUSIMPLE_THRESHOLD_PX * width_px / TUSIMPLE_WIDTH_PX


def match_detections(
    det_boxes: Sequence[np.ndarray],
    det_scores: Sequence[np.ndarray],
    gt_boxes: Sequence[np.ndarray],
    gt_ignore: Sequence[np.ndarray],
    iou_threshold: float = 0.7,
    mode: str = "bev",
) -> tuple[np.ndarray, np.ndarray, int]:
    """Scores (D,), true-positive flags (D,) of the counted detections, and the number of counted GTs."""
    if mode not in ("bev", "3d"):
        raise ValueError(f"mode must be 'bev' or '3d', got {mode!r}")
    iou_fn = bx.bev_iou if mode == "bev" else bx.iou_3d
    all_scores, all_tp = [], []
    n_gt = 0
    for boxes, scores, gt, ign in zip(det_boxes, det_scores, gt_boxes, gt_ignore):
        ign = np.asarray(ign, bool)
        n_gt += int((~ign).sum())
        if len(boxes) == 0:
            continue
        order = np.argsort(-scores, kind="stable")
        iou = iou_fn(boxes[order], gt) if len(gt) else np.zeros((len(boxes), 0))
        taken = np.zeros(len(gt), bool)
        for k, d in enumerate(order):
            cand = np.where(~taken & (iou[k] >= iou_threshold), iou[k], -1.0)
            j = int(np.argmax(cand)) if len(gt) else -1
            if j >= 0 and cand[j] >= 0:
                taken[j] = True
                if ign[j]:
                    continue  # matched a don't-care box: not counted
                all_scores.append(scores[d])
                all_tp.append(True)
            else:
                all_scores.append(scores[d])
                all_tp.append(False)
    return np.asarray(all_scores, float), np.asarray(all_tp, bool), n_gt


def average_precision(scores: np.ndarray, tp: np.ndarray, n_gt: int) -> dict:
    """``{"AP11", "AP_R40"}`` in percent from matched detections (module docstring).

    >>> average_precision(np.array([0.9, 0.8]), np.array([True, True]), 2)["AP_R40"]
    100.0
    >>> round(average_precision(np.array([0.9, 0.8]), np.array([True, False]), 2)["AP11"], 2)  # p̂=1 for r<=0.5
    54.55
    """
    if n_gt <= 0:
        return {"AP11": float("nan"), "AP_R40": float("nan")}
    order = np.argsort(-scores, kind="stable")
    hits = tp[order].astype(float)
    ctp = np.cumsum(hits)
    recall = ctp / n_gt
    precision = ctp / np.arange(1, len(hits) + 1)

    def interp(levels):
        out = []
        for r in levels:
            ok = recall >= r - 1e-12
            out.append(precision[ok].max() if np.any(ok) else 0.0)
        return 100.0 * float(np.mean(out))

    return {"AP11": interp(np.linspace(0, 1, 11)), "AP_R40": interp(np.arange(1, 41) / 40)}


def detection_ap(det_boxes, det_scores, gt_boxes, gt_ignore, iou_threshold: float = 0.7) -> dict:
    """``{"bev": {AP11, AP_R40}, "3d": {AP11, AP_R40}}`` at ``iou_threshold``."""
    out = {}
    for mode in ("bev", "3d"):
        out[mode] = average_precision(
            *match_detections(det_boxes, det_scores, gt_boxes, gt_ignore, iou_threshold, mode)
        )
    return out


def lane_accuracy(
    pred_cols: np.ndarray, pred_exist: np.ndarray, gt_cols: np.ndarray, gt_exist: np.ndarray, threshold_px: float
) -> float:
    """TuSimple accuracy (module docstring) of arrays (..., rows, lanes) of columns [px] and existence."""
    gt_exist = np.asarray(gt_exist, bool)
    n = gt_exist.sum()
    if n == 0:
        return float("nan")
    correct = gt_exist & np.asarray(pred_exist, bool) & (np.abs(pred_cols - gt_cols) <= threshold_px)
    return float(correct.sum() / n)


def throughput(fn: Callable[[], object], repeats: int = 10, warmup: int = 2) -> dict:
    """Median latency [s] and frames/s of a callable processing one frame (wall clock, medians)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    median = float(np.median(times))
    return {"latency_s": median, "fps": 1.0 / median if median > 0 else float("inf")}
