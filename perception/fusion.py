"""Fusion of 3D boxes with lane marks into the shared-vision features (Han et al., AAAI-23).

For each detected vehicle the fusion reports {lane index, distance, observation angle, rotation}:

1. The lane net's boundary points (row anchors) are lifted to the flat ground with the inverse
   pinhole model (``x = f_y h / (v − c_y)``, ``y = (c_x − u) x / f_x``) and each boundary gets a
   least-squares quadratic ``y = c0 + c1 x + c2 x²`` (linear with 2–3 points, ``c2`` shared from the
   other boundaries' mean when too few points; a boundary with < 2 points is filled in from a
   detected neighbour shifted by whole lane widths).
2. A vehicle at ``(x, y)`` lies in lane ``k`` when ``y_{k+1}(x) < y ≤ y_k(x)`` (boundary 0 is the
   left road edge); outside the road it is clipped to the nearest lane. Evaluated at ``x`` clipped to
   the fitted range, as a quadratic extrapolates badly.
3. ``distance = |(x, y)|``, ``bearing = atan2(y, x)``, ``rotation = yaw`` (relative to the ego
   heading), ``alpha = wrap(rotation − bearing)`` — the convention of :mod:`cavshield.env.sensing.sensors` (KITTI's
   observation angle in a counter-clockwise, heading-referenced frame).

:func:`perception_error_statistics` turns matched detections into the error quantiles that the
shield receives as perception bounds.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cavshield.perception import boxes as bx
from cavshield.perception.scene import LANE_WIDTH

#: Fitting range limits of the boundary polynomials (nearest/farthest lane points used). [m]
FIT_X_MIN = 3.0
FIT_X_MAX = 80.0
#: Least x span of a boundary's points for a quadratic fit (a line below it). [m]
QUADRATIC_SPAN = 10.0


@dataclasses.dataclass(frozen=True)
class FusedVehicle:
    """Shared-vision features of the detected vehicles of one frame, arrays (D,).

    Fields: ``lane`` int64 absolute lane index (0 leftmost; -1 when no boundary was found),
    ``distance`` [m], ``alpha`` observation angle [rad], ``rotation`` [rad], ``x``, ``y`` ego-frame
    centre [m], ``score`` detector confidence.
    """

    lane: np.ndarray
    distance: np.ndarray
    alpha: np.ndarray
    rotation: np.ndarray
    x: np.ndarray
    y: np.ndarray
    score: np.ndarray


def fit_boundaries(
    points: np.ndarray, valid: np.ndarray, lane_width: float = LANE_WIDTH
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quadratic fit of every boundary (module docstring step 1), all boundaries in one batch.

    A boundary with ``n ≥ 4`` usable points spanning more than ``QUADRATIC_SPAN`` gets
    ``y = c0 + c1 x + c2 x²``, one with 2–3 points (or a shorter span) the line ``c0 + c1 x``; both
    are least-squares fits solved together as masked, column-scaled Vandermonde systems (unused
    points are zero rows, the x² column is zero for a line) through a batched pseudo-inverse, as
    ``np.polyfit`` scales and solves its one system (:func:`fit_boundaries_reference`; equal up to
    rounding).

    Args:
        points: (R, L, 2) ground points ``x, y`` [m].
        valid: (R, L) bool.

    Returns:
        coefficients (L, 3), ``found`` (L,) bool (fitted from its own points or filled in), and the
        x range (L, 2) of the points used [m].
    """
    R, L, _ = points.shape
    x, y = points[..., 0].T, points[..., 1].T  # (L, R)
    ok = (valid.T & (x >= FIT_X_MIN) & (x <= FIT_X_MAX)).astype(float)
    n = ok.sum(axis=1)
    own = n >= 2
    x_lo = np.where(ok > 0, x, np.inf).min(axis=1)
    x_hi = np.where(ok > 0, x, -np.inf).max(axis=1)
    quadratic = own & (n >= 4) & (x_hi - x_lo > QUADRATIC_SPAN)
    xs = np.where(ok > 0, x, 0.0)
    A = np.stack([ok, ok * xs, ok * xs * xs * quadratic[:, None]], axis=-1)  # (L, R, 3)
    scale = np.sqrt((A * A).sum(axis=1))
    scale = np.where(scale > 0, scale, 1.0)
    coeffs = (np.linalg.pinv(A / scale[:, None, :]) @ (ok * np.where(ok > 0, y, 0.0))[..., None])[..., 0] / scale
    coeffs[:, 2] = np.where(quadratic, coeffs[:, 2], 0.0)
    coeffs = np.where(own[:, None], coeffs, 0.0)
    x_range = np.where(own[:, None], np.stack([x_lo, x_hi], axis=1), np.array([FIT_X_MIN, FIT_X_MAX], float))
    if not own.any():
        return coeffs, own, x_range
    shared_c2 = coeffs[own, 2].mean()
    own_idx = np.flatnonzero(own)
    # Boundary j lies (j - k) lane widths right of its nearest fitted boundary k (first on ties).
    k = own_idx[np.argmin(np.abs(own_idx[None, :] - np.arange(L)[:, None]), axis=1)]
    filled = coeffs[k].copy()
    filled[:, 0] -= (np.arange(L) - k) * lane_width
    filled[:, 2] = shared_c2
    coeffs = np.where(own[:, None], coeffs, filled)
    x_range = np.where(own[:, None], x_range, x_range[k])
    return coeffs, np.ones(L, bool), x_range


def fit_boundaries_reference(
    points: np.ndarray, valid: np.ndarray, lane_width: float = LANE_WIDTH
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference of :func:`fit_boundaries` (same arguments and returns): one ``np.polyfit`` per boundary."""
    R, L, _ = points.shape
    coeffs = np.zeros((L, 3))
    own = np.zeros(L, bool)
    x_range = np.tile([FIT_X_MIN, FIT_X_MAX], (L, 1)).astype(float)
    ok_all = valid & (points[..., 0] >= FIT_X_MIN) & (points[..., 0] <= FIT_X_MAX)
    for j in range(L):
        ok = ok_all[:, j]
        n = int(ok.sum())
        if n < 2:
            continue
        x, y = points[ok, j, 0], points[ok, j, 1]
        x_range[j] = (x.min(), x.max())
        if n >= 4 and x.max() - x.min() > QUADRATIC_SPAN:
            coeffs[j] = np.polyfit(x, y, 2)[::-1]
        else:
            coeffs[j, :2] = np.polyfit(x, y, 1)[::-1]
        own[j] = True
    if not own.any():
        return coeffs, own, x_range
    shared_c2 = coeffs[own, 2].mean()
    found = own.copy()
    for j in np.flatnonzero(~own):
        k = int(np.flatnonzero(own)[np.argmin(np.abs(np.flatnonzero(own) - j))])
        coeffs[j] = coeffs[k]
        coeffs[j, 0] -= (j - k) * lane_width  # boundary j lies (j - k) lane widths to the right
        coeffs[j, 2] = shared_c2
        x_range[j] = x_range[k]
        found[j] = True
    return coeffs, found, x_range


def lane_index_of(
    x: np.ndarray, y: np.ndarray, coeffs: np.ndarray, found: np.ndarray, x_range: np.ndarray
) -> np.ndarray:
    """Absolute lane index (D,) of points (module docstring step 2); -1 when no boundary is known."""
    L = len(coeffs)
    if not found.any():
        return np.full(len(x), -1, np.int64)
    xe = np.clip(np.asarray(x, float)[None, :], x_range[:, :1], x_range[:, 1:])  # (L, D)
    by = coeffs[:, :1] + coeffs[:, 1:2] * xe + coeffs[:, 2:3] * xe * xe
    left_of = (by >= np.asarray(y, float)[None, :]) & found[:, None]  # boundary is left of the point
    lane = left_of.sum(axis=0) - 1
    return np.clip(lane, 0, L - 2).astype(np.int64)


def fuse(
    boxes: np.ndarray,
    scores: np.ndarray,
    lane_points: np.ndarray,
    lane_valid: np.ndarray,
    lane_width: float = LANE_WIDTH,
    fit=fit_boundaries,
) -> tuple[FusedVehicle, int]:
    """Fused features of one frame and the ego's own lane index (-1 when unknown).

    Args:
        boxes: (D, 7) detected boxes in the ego frame.
        scores: (D,) detection scores.
        lane_points: (R, L, 2) ground points of the boundaries from the lane net [m].
        lane_valid: (R, L) bool.
        fit: the boundary fit, :func:`fit_boundaries` or its reference :func:`fit_boundaries_reference`.
    """
    coeffs, found, x_range = fit(lane_points, lane_valid, lane_width)
    x, y, yaw = boxes[:, 0], boxes[:, 1], boxes[:, 6]
    lane = lane_index_of(x, y, coeffs, found, x_range)
    ego_lane = int(lane_index_of(np.zeros(1), np.zeros(1), coeffs, found, x_range)[0])
    bearing = np.arctan2(y, x)
    rotation = bx.wrap_angle(yaw)
    fused = FusedVehicle(
        lane=lane,
        distance=np.hypot(x, y),
        alpha=bx.wrap_angle(rotation - bearing),
        rotation=rotation,
        x=x.copy(),
        y=y.copy(),
        score=np.asarray(scores, float),
    )
    return fused, ego_lane


def fuse_reference(
    boxes: np.ndarray,
    scores: np.ndarray,
    lane_points: np.ndarray,
    lane_valid: np.ndarray,
    lane_width: float = LANE_WIDTH,
) -> tuple[FusedVehicle, int]:
    """:func:`fuse` with the reference boundary fit :func:`fit_boundaries_reference`."""
    return fuse(boxes, scores, lane_points, lane_valid, lane_width, fit=fit_boundaries_reference)


def match_by_centre(pred_xy: np.ndarray, gt_xy: np.ndarray, gate: float) -> np.ndarray:
    """Greedy nearest-centre matching: for each GT (M,) the index of its prediction or -1."""
    out = np.full(len(gt_xy), -1, np.int64)
    if len(pred_xy) == 0 or len(gt_xy) == 0:
        return out
    dist = np.hypot(gt_xy[:, None, 0] - pred_xy[None, :, 0], gt_xy[:, None, 1] - pred_xy[None, :, 1])
    taken = np.zeros(len(pred_xy), bool)
    for flat in np.argsort(dist, axis=None, kind="stable"):
        g, p = divmod(int(flat), len(pred_xy))
        if dist[g, p] > gate:
            break
        if out[g] < 0 and not taken[p]:
            out[g] = p
            taken[p] = True
    return out


def perception_error_statistics(errors: dict, quantile: float = 0.99) -> dict:
    """Quantiles of absolute errors: ``{name: {"p50", "p<q>", "max", "n"}}`` for each error array."""
    out = {}
    key = f"p{int(round(quantile * 100))}"
    for name, values in errors.items():
        v = np.abs(np.asarray(values, float))
        if len(v) == 0:
            out[name] = {"p50": float("nan"), key: float("nan"), "max": float("nan"), "n": 0}
            continue
        out[name] = {
            "p50": float(np.quantile(v, 0.5)),
            key: float(np.quantile(v, quantile)),
            "max": float(v.max()),
            "n": int(len(v)),
        }
    return out
