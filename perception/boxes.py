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
#: Margin of the NMS pre-filter: a pair is skipped only when its IoU bound is below the threshold by
#: more than rounding.
_BOUND_MARGIN = 1e-9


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


#: Index of the next corner of a quadrilateral.
_NEXT = np.array([1, 2, 3, 0])


def _boundary_inside(
    poly: np.ndarray, other: np.ndarray, keep_same_direction: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Part of each edge of ``poly`` inside the convex ``other`` (both (P, 4, 2), counter-clockwise).

    Cyrus–Beck clipping: edge ``p + t r``, ``t ∈ [0, 1]``, against the half-planes
    ``d_k(x) = e_k × (x − o_k) ≥ 0`` of ``other``; ``d_k`` is linear in ``t``, so each half-plane
    bounds ``t`` from below (entering, ``d_k(0) < 0 ≤ d_k(1)``) or above (leaving) at
    ``t* = d_k(0) / (d_k(0) − d_k(1))``. An edge lying on an edge line of ``other`` (both distances
    exactly 0) counts as inside only where ``keep_same_direction`` (P,) and the two edges point the
    same way, so that a shared boundary piece is counted once, from one side, and a boundary that the
    two polygons touch from opposite sides not at all.

    Returns the edges' starts (P, 4, 2), vectors (P, 4, 2) and the inside interval ``[lo, hi]``
    (P, 4) each; empty when ``lo >= hi``.
    """
    vec = poly[:, _NEXT] - poly
    o = other[:, None, :, :]  # (P, 1, K, 2)
    e = (other[:, _NEXT] - other)[:, None, :, :]
    d0 = _cross2(e, poly[:, :, None, :] - o)  # (P, I, K)
    d1 = _cross2(e, poly[:, _NEXT][:, :, None, :] - o)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = d0 / (d0 - d1)
    lo = np.where((d0 < 0) & (d1 >= 0), t, 0.0).max(axis=2)
    hi = np.where((d0 >= 0) & (d1 < 0), t, 1.0).min(axis=2)
    same_way = ((vec[:, :, None, :] * e).sum(axis=-1) > 0) & keep_same_direction[:, None, None]
    empty = np.any(((d0 < 0) & (d1 < 0)) | ((d0 == 0) & (d1 == 0) & ~same_way), axis=2)
    return poly, vec, np.where(empty, 1.0, lo), np.where(empty, 0.0, hi)


def polygon_intersection_area_clipped(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Area of the intersection of counter-clockwise convex quads a, b (P, 4, 2): (P,). [m²]

    Green's theorem: the boundary of ``a ∩ b`` is the part of ``a``'s edges inside ``b`` plus the
    part of ``b``'s edges inside ``a`` (:func:`_boundary_inside`, both in one batch), so
    ``area = ½ Σ_segments (P₀ × P₁)`` over those segments — no vertex ordering needed. Coordinates
    are taken relative to the first corner of ``b`` for rounding. Equal, up to rounding, to the
    reference :func:`polygon_intersection_area` (vertex set sorted by angle).
    """
    P = len(a)
    if P == 0:
        return np.zeros(0)
    origin = b[:, :1, :]
    a, b = a - origin, b - origin
    keep = np.arange(2 * P) < P  # a's edges keep a shared, same-direction boundary piece
    start, vec, lo, hi = _boundary_inside(np.concatenate([a, b]), np.concatenate([b, a]), keep)
    p0 = start + lo[..., None] * vec
    p1 = start + hi[..., None] * vec
    seg = np.where(hi > lo, _cross2(p0, p1), 0.0).sum(axis=1)
    return np.maximum(0.5 * (seg[:P] + seg[P:]), 0.0)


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


def bev_iou_lower_bound(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Lower bound (P,) of the rotated BEV IoU of the box pairs (P, 7), (P, 7).

    Let ``Δθ`` be the yaw of b relative to a, taken modulo π into ``[-π/2, π/2)``, ``c = |cos Δθ|``,
    ``s = |sin Δθ|``. The rectangle aligned with a's axes, centred at b's centre, with half-extents

        l' = (c·l_b/2 − s·w_b/2) / (c² − s²),   w' = (c·w_b/2 − s·l_b/2) / (c² − s²)

    is the largest such rectangle inside b (its corners touch b's edges: ``c l' + s w' = l_b/2``,
    ``s l' + c w' = w_b/2``); it exists when ``|Δθ| < π/4`` and both are > 0, else the bound is 0.
    Its intersection with a is a product of interval overlaps in a's frame and lies inside
    ``a ∩ b``, so ``I' ≤ I`` and ``I' / (A_a + A_b − I') ≤ IoU``.
    """
    dth = np.mod(boxes_b[:, 6] - boxes_a[:, 6] + np.pi / 2, np.pi) - np.pi / 2
    c, s = np.abs(np.cos(dth)), np.abs(np.sin(dth))
    det = c * c - s * s
    with np.errstate(divide="ignore", invalid="ignore"):
        hl = (c * boxes_b[:, 3] - s * boxes_b[:, 4]) / (2 * det)
        hw = (c * boxes_b[:, 4] - s * boxes_b[:, 3]) / (2 * det)
    ok = (det > 0) & (hl > 0) & (hw > 0)
    hl, hw = np.where(ok, hl, 0.0), np.where(ok, hw, 0.0)
    ca, sa = np.cos(boxes_a[:, 6]), np.sin(boxes_a[:, 6])
    dx, dy = boxes_b[:, 0] - boxes_a[:, 0], boxes_b[:, 1] - boxes_a[:, 1]
    u, v = ca * dx + sa * dy, -sa * dx + ca * dy  # b's centre in a's frame
    la, wa = boxes_a[:, 3] / 2, boxes_a[:, 4] / 2
    ox = np.maximum(np.minimum(la, u + hl) - np.maximum(-la, u - hl), 0.0)
    oy = np.maximum(np.minimum(wa, v + hw) - np.maximum(-wa, v - hw), 0.0)
    inter = ox * oy
    union = boxes_a[:, 3] * boxes_a[:, 4] + boxes_b[:, 3] * boxes_b[:, 4] - inter
    return inter / np.maximum(union, _EPS)


def _check_nms_threshold(iou_threshold: float) -> None:
    if not 0.0 <= iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold must be in [0, 1], got {iou_threshold}")


def nms_bev(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy non-maximum suppression with rotated BEV IoU; indices of kept boxes, best first.

    A box is dropped when its IoU with an already kept, higher-scoring box exceeds ``iou_threshold``.
    Boxes sorted by score, box ``i`` *may* suppress a later ``j`` unless the upper bound
    ``I ≤ min(area of the intersection of the bounding rectangles, area_i, area_j)`` already gives
    ``IoU ≤ I / (area_i + area_j − I) < threshold`` (an exact pre-filter, one (n, n) batch). The
    greedy result is then built in rounds: every undecided box that no undecided higher-scoring box
    may suppress is certainly kept (the kept ones have already removed what they suppress); the
    keepers suppress the undecided boxes whose IoU lower bound (:func:`bev_iou_lower_bound`) with
    one of them already exceeds the threshold, and the exact rotated IoUs of the remaining pairs are
    computed in one vectorised batch (:func:`polygon_intersection_area_clipped`).
    The first undecided box is always certain, so every round decides at least one box; clusters
    of overlapping boxes take a few rounds, not one per kept box. Same kept indices
    as :func:`nms_bev_reference` (which uses the reference intersection
    :func:`polygon_intersection_area`; the two differ only by rounding, so only a pair whose IoU lies
    within rounding of the threshold could be decided differently).
    """
    _check_nms_threshold(iou_threshold)
    order = np.argsort(-scores, kind="stable")
    n = len(order)
    if n == 0:
        return order.astype(np.int64)
    b = boxes[order]
    area = b[:, 3] * b[:, 4]
    corners = box_corners_bev(b)
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    # Exact pre-filter: a ∩ b lies inside the intersection of the bounding rectangles, so that area
    # (and the smaller box's area) bounds the intersection, and IoU is increasing in it.
    bound = np.prod(np.maximum(np.minimum(hi[:, None], hi[None]) - np.maximum(lo[:, None], lo[None]), 0.0), axis=2)
    bound = np.minimum(bound, np.minimum(area[:, None], area[None]))
    possible = bound / np.maximum(area[:, None] + area[None] - bound, _EPS) >= iou_threshold - _BOUND_MARGIN
    possible = np.triu(possible, 1)  # possible[i, j]: i (higher score) may suppress j
    undecided = np.ones(n, bool)
    kept = np.zeros(n, bool)
    while undecided.any():
        # Certainly kept: no undecided, higher-scoring box may suppress it (the kept ones already have).
        certain = undecided & ~np.any(possible & undecided[:, None], axis=0)
        kept |= certain
        undecided &= ~certain
        ci, uj = np.nonzero(possible & certain[:, None] & undecided[None, :])
        if len(ci):
            # Pairs whose IoU lower bound already exceeds the threshold suppress without the exact IoU.
            sure = bev_iou_lower_bound(b[ci], b[uj]) > iou_threshold + _BOUND_MARGIN
            undecided[uj[sure]] = False
            ci, uj = ci[~sure], uj[~sure]
            ci, uj = ci[undecided[uj]], uj[undecided[uj]]
        if len(ci):
            inter = polygon_intersection_area_clipped(corners[ci], corners[uj])
            iou = inter / np.maximum(area[uj] + area[ci] - inter, _EPS)
            undecided[uj[iou > iou_threshold]] = False
    return order[np.flatnonzero(kept)]


def nms_bev_reference(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Reference implementation of :func:`nms_bev` (one IoU batch per kept box).

    A box is dropped when its IoU with an already kept, higher-scoring box exceeds ``iou_threshold``.
    IoUs are computed lazily, only between each newly kept box and the remaining boxes whose
    circumscribed circle overlaps its own (all other pairs have IoU 0): the same result as the full
    greedy algorithm at a fraction of the cost.
    """
    _check_nms_threshold(iou_threshold)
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
