"""3D box geometry: rotated BEV / 3D IoU, non-maximum suppression, SECOND / PointPillars box coding.

Boxes are ``(…, 7)`` arrays ``x, y, z, l, w, h, yaw`` (centre [m], size [m], yaw [rad] about z, left +).

Rotated BEV intersection of two convex quadrilaterals (vectorised over pairs): the intersection
polygon's vertices are the corners of each box inside the other plus the edge–edge crossings; they
are ordered by angle about their mean and the shoelace formula gives the area. Invalid slots are
replaced by the last valid vertex so that they add zero area.

Box coding (Yan et al., SECOND, 2018; Lang et al., PointPillars, 2019), anchor ``a``, box ``g``,
``d_a = sqrt(l_a² + w_a²)``::

    Δx = (x_g - x_a) / d_a   Δy = (y_g - y_a) / d_a   Δz = (z_g - z_a) / h_a
    Δl = log(l_g / l_a)      Δw = log(w_g / w_a)      Δh = log(h_g / h_a)     Δθ = θ_g - θ_a
"""

from __future__ import annotations

import numpy as np

from cavshield.perception.sensors import box_corners_bev

_EPS = 1e-9


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _inside_convex(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """points (P, K, 2) inside the counter-clockwise quad poly (P, 4, 2) (boundary counts): (P, K) bool."""
    edges = np.roll(poly, -1, axis=1) - poly  # (P, 4, 2)
    rel = points[:, :, None, :] - poly[:, None, :, :]  # (P, K, 4, 2)
    return np.all(_cross2(edges[:, None], rel) >= -1e-9, axis=2)


def polygon_intersection_area(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Area of the intersection of counter-clockwise convex quads a, b (P, 4, 2): (P,). [m²]"""
    P = len(a)
    if P == 0:
        return np.zeros(0)
    a_in_b = _inside_convex(a, b)
    b_in_a = _inside_convex(b, a)
    # Edge-edge crossings: segment p + t r (edges of a) with q + u s (edges of b).
    p = a[:, :, None, :]
    r = (np.roll(a, -1, axis=1) - a)[:, :, None, :]
    q = b[:, None, :, :]
    s = (np.roll(b, -1, axis=1) - b)[:, None, :, :]
    denom = _cross2(r, s)
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross2(qp, s) / denom
        u = _cross2(qp, r) / denom
    cross_ok = (np.abs(denom) > _EPS) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    cross_pts = (p + np.where(cross_ok, t, 0.0)[..., None] * r).reshape(P, 16, 2)
    pts = np.concatenate([a, b, cross_pts], axis=1)  # (P, 24, 2)
    valid = np.concatenate([a_in_b, b_in_a, cross_ok.reshape(P, 16)], axis=1)
    count = valid.sum(axis=1)
    centre = np.where(valid[..., None], pts, 0.0).sum(axis=1) / np.maximum(count, 1)[:, None]
    ang = np.arctan2(pts[..., 1] - centre[:, None, 1], pts[..., 0] - centre[:, None, 0])
    ang = np.where(valid, ang, np.inf)
    order = np.argsort(ang, axis=1)
    pts = np.take_along_axis(pts, order[..., None], axis=1)
    valid = np.take_along_axis(valid, order, axis=1)
    last = pts[np.arange(P), np.maximum(count - 1, 0)]
    pts = np.where(valid[..., None], pts, last[:, None, :])
    area = 0.5 * np.abs(_cross2(pts, np.roll(pts, -1, axis=1)).sum(axis=1))
    return np.where(count >= 3, area, 0.0)


def bev_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Rotated bird's-eye-view IoU matrix (A, B) of boxes (A, 7) and (B, 7).

    >>> b = np.array([[0.0, 0, 0, 4, 2, 1.5, 0]])
    >>> float(bev_iou(b, b + np.array([2.0, 0, 0, 0, 0, 0, 0]))[0, 0])   # overlap 2x2=4, union 8+8-4
    0.3333333333333333
    """
    A, B = len(boxes_a), len(boxes_b)
    if A == 0 or B == 0:
        return np.zeros((A, B))
    ca = np.repeat(box_corners_bev(boxes_a), B, axis=0)
    cb = np.tile(box_corners_bev(boxes_b), (A, 1, 1))
    inter = polygon_intersection_area(ca, cb).reshape(A, B)
    area_a = boxes_a[:, 3] * boxes_a[:, 4]
    area_b = boxes_b[:, 3] * boxes_b[:, 4]
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, _EPS)


def iou_3d(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """3D IoU matrix (A, B): rotated BEV intersection × vertical overlap / union volume."""
    A, B = len(boxes_a), len(boxes_b)
    if A == 0 or B == 0:
        return np.zeros((A, B))
    ca = np.repeat(box_corners_bev(boxes_a), B, axis=0)
    cb = np.tile(box_corners_bev(boxes_b), (A, 1, 1))
    inter_bev = polygon_intersection_area(ca, cb).reshape(A, B)
    top = np.minimum((boxes_a[:, 2] + boxes_a[:, 5] / 2)[:, None], (boxes_b[:, 2] + boxes_b[:, 5] / 2)[None])
    bot = np.maximum((boxes_a[:, 2] - boxes_a[:, 5] / 2)[:, None], (boxes_b[:, 2] - boxes_b[:, 5] / 2)[None])
    inter = inter_bev * np.maximum(top - bot, 0.0)
    vol_a = np.prod(boxes_a[:, 3:6], axis=1)
    vol_b = np.prod(boxes_b[:, 3:6], axis=1)
    return inter / np.maximum(vol_a[:, None] + vol_b[None, :] - inter, _EPS)


def standup_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Axis-aligned IoU (A, B) of the boxes' BEV bounding rectangles (SECOND's fast anchor matching)."""

    def rect(b):
        corners = box_corners_bev(b)
        return corners.min(axis=1), corners.max(axis=1)

    (a0, a1), (b0, b1) = rect(boxes_a), rect(boxes_b)
    lo = np.maximum(a0[:, None], b0[None])
    hi = np.minimum(a1[:, None], b1[None])
    inter = np.prod(np.maximum(hi - lo, 0.0), axis=2)
    area_a = np.prod(a1 - a0, axis=1)
    area_b = np.prod(b1 - b0, axis=1)
    return inter / np.maximum(area_a[:, None] + area_b[None] - inter, _EPS)


def nms_bev(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy non-maximum suppression with rotated BEV IoU; indices of kept boxes, best first.

    A box is dropped when its IoU with an already kept, higher-scoring box exceeds ``iou_threshold``.
    IoUs are computed lazily, only between each newly kept box and the remaining boxes whose
    circumscribed circle overlaps its own (all other pairs have IoU 0): the same result as the full
    greedy algorithm at a fraction of the cost.
    """
    if not 0.0 <= iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold must be in [0, 1], got {iou_threshold}")
    order = np.argsort(-scores, kind="stable")
    if len(order) == 0:
        return order.astype(np.int64)
    b = boxes[order]
    corners = box_corners_bev(b)
    radius = 0.5 * np.hypot(b[:, 3], b[:, 4])
    area = b[:, 3] * b[:, 4]
    alive = np.ones(len(b), bool)
    keep = []
    for i in range(len(b)):
        if not alive[i]:
            continue
        keep.append(order[i])
        alive[i] = False
        rest = np.flatnonzero(alive)
        near = rest[np.hypot(b[rest, 0] - b[i, 0], b[rest, 1] - b[i, 1]) < radius[rest] + radius[i]]
        if len(near):
            inter = polygon_intersection_area(np.repeat(corners[i : i + 1], len(near), axis=0), corners[near])
            iou = inter / np.maximum(area[near] + area[i] - inter, _EPS)
            alive[near[iou > iou_threshold]] = False
    return np.asarray(keep, dtype=np.int64)


def encode_boxes(boxes: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Regression targets (..., 7) of boxes relative to anchors (module docstring)."""
    da = np.sqrt(anchors[..., 3] ** 2 + anchors[..., 4] ** 2)
    return np.stack(
        [
            (boxes[..., 0] - anchors[..., 0]) / da,
            (boxes[..., 1] - anchors[..., 1]) / da,
            (boxes[..., 2] - anchors[..., 2]) / anchors[..., 5],
            np.log(boxes[..., 3] / anchors[..., 3]),
            np.log(boxes[..., 4] / anchors[..., 4]),
            np.log(boxes[..., 5] / anchors[..., 5]),
            boxes[..., 6] - anchors[..., 6],
        ],
        axis=-1,
    )


def decode_boxes(deltas: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_boxes`: boxes (..., 7) from regression outputs and anchors.

    >>> a = np.array([[10.0, 2, 0.8, 4.8, 1.95, 1.55, 0]])
    >>> g = np.array([[11.0, 1.5, 0.7, 4.5, 2.0, 1.4, 0.1]])
    >>> bool(np.allclose(decode_boxes(encode_boxes(g, a), a), g))
    True
    """
    da = np.sqrt(anchors[..., 3] ** 2 + anchors[..., 4] ** 2)
    return np.stack(
        [
            deltas[..., 0] * da + anchors[..., 0],
            deltas[..., 1] * da + anchors[..., 1],
            deltas[..., 2] * anchors[..., 5] + anchors[..., 2],
            np.exp(deltas[..., 3]) * anchors[..., 3],
            np.exp(deltas[..., 4]) * anchors[..., 4],
            np.exp(deltas[..., 5]) * anchors[..., 5],
            deltas[..., 6] + anchors[..., 6],
        ],
        axis=-1,
    )


def limit_period(angle: np.ndarray, offset: float = 0.0, period: float = np.pi) -> np.ndarray:
    """``angle`` mapped into ``[-offset·period, (1-offset)·period)``. [rad]"""
    return angle - np.floor(angle / period + offset) * period


def direction_label(yaw: np.ndarray, dir_offset: float) -> np.ndarray:
    """Direction-classifier target: 1 when ``(yaw - dir_offset) mod 2π >= π`` else 0 (int64)."""
    return (np.mod(yaw - dir_offset, 2 * np.pi) >= np.pi).astype(np.int64)


def apply_direction(yaw: np.ndarray, dir_label: np.ndarray, dir_offset: float) -> np.ndarray:
    """Resolve the π ambiguity of a regressed yaw with the direction bin (PointPillars decoding). [rad]"""
    return limit_period(yaw - dir_offset, 0.0, np.pi) + dir_offset + np.pi * dir_label


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angle wrapped into ``[-π, π)``. [rad]"""
    return np.mod(np.asarray(angle) + np.pi, 2 * np.pi) - np.pi
