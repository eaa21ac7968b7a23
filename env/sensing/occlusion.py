"""Line-of-sight occlusion of the own sensors: how far along each lane a CAV sees the road.

Model (``docs/design.md`` "Unknown road is not free road"). The sensor sits at the ego's front bumper
centre ``E = X(s_i + L_i / 2, d_i)`` (Cartesian map of :class:`cavshield.env.road.RingRoad`). A point
``Q(Δ) = X(s_i + L_i / 2 + Δ, k w)`` of lane ``k``, ``Δ`` [m] ahead along the reference arc, is *visible*
iff ``|Q - E| <= sensor_range`` and the segment ``E Q`` does not cross an occluder. The **visible distance**
of (ego, lane) is the contiguous visible stretch: ``sup{Δ : Q(δ) visible for every δ in [0, Δ]}``, capped at
``max_arc = sensor_range · π / 2`` (the arc of a half circle whose diameter is the range).

* **Occluders: the inside of every curve.** Each curved section of the road carries an occluding
  boundary on its inner side (buildings, a cutting): the arc at lateral offset ``e = boundary_offset``
  beyond the inner lane's centre (left of lane 0 on a left bend, right of lane K-1 on a right bend),
  of radius ``r_b = R_inner - e`` about the bend's centre, and everything between it and the centre
  (the disc sector spanned by the section). Points of the lanes are outside that sector, so a sight
  line is blocked iff it crosses the boundary arc or one of the sector's radial edges. Sections are
  split into pieces of at most π/2 so that "on the arc" is two cross-product signs.
* **Vehicles hide what is behind them** (same lane): :func:`lane_visibility` also caps each lane's
  stretch at the first vehicle ahead in that lane (its rear bumper, ``neighbours.leader_gap``); a
  vehicle is detected iff its rear lies within the geometric stretch. Occlusion of one lane by a
  vehicle in another lane is not modelled.

Closed form on a curve (the anchor of the tests; derived from the circle geometry). Ego and target on the
same circle of radius ``R`` (the ego's lane), occluding circle of radius ``R - e``: the sight line is
tangent to the occluding circle at its mid-point, so the half-angle ``φ`` it spans satisfies
``cos φ = (R - e) / R``, the chord is ``2 R sin φ = 2 sqrt(2 R e - e^2)`` and the visible arc is::

    Δ_curve = 2 R acos(1 - e / R)        (≈ 2 sqrt(2 R e) for e << R)

In general (target lane radius ``R_k``): ``φ = acos(r_b / R) + acos(r_b / R_k)``, ``Δ = φ R_ref`` along
the reference arc. :func:`curve_sight_distance` evaluates it.

Algorithm (batched): march ``Δ = m h`` (``h = march_step``) until the first invisible sample, then
bisect ``bisect_iterations`` times between the last visible and the first invisible sample and return
the visible end (never an over-estimate up to the bisection tolerance on the visible side: the result is
always a visible point). A blocked stretch shorter than ``h`` that starts and ends between two samples
would be missed; with the convex occluders here a lane, once hidden, stays hidden for much longer than
``h`` (checked against a brute-force reference in the tests). Backends: :func:`visible_distance` has a
vectorised numpy path (the reference) and a numba kernel of the same operations in the same order.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.env.compiled import backend_of, compile_kernel, resolve_backend


@dataclasses.dataclass(frozen=True)
class OcclusionConfig:
    """Own-sensor line of sight (module docstring)."""

    sensor_range: float = 100.0  # [m]
    """Euclidean reach of the sight line from the front bumper centre."""
    boundary_offset: float = 4.0  # [m]
    """e: distance from the inner lane's centre to the occluding boundary on the inside of a curve
    (4 m: 2 m beyond the edge of a 4 m lane, a wall or a cutting at the hard shoulder)."""
    march_step: float = 5.0  # [m]
    """h: spacing of the march along the lane before the bisection."""
    bisect_iterations: int = 12
    """Bisection steps after the march (resolution h / 2^n)."""

    def __post_init__(self) -> None:
        for name in ("sensor_range", "boundary_offset", "march_step"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"OcclusionConfig.{name} must be a finite number > 0, got {value!r}")
        n = self.bisect_iterations
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 0 <= n <= 60:
            raise ValueError(f"OcclusionConfig.bisect_iterations must be an int in [0, 60], got {n!r}")

    @property
    def max_arc(self) -> float:
        """Largest visible distance along a lane, ``sensor_range · π / 2``. [m]"""
        return self.sensor_range * math.pi / 2


def curve_sight_distance(radius: Any, offset: Any, target_radius: Any = None, reference_radius: Any = None) -> Any:
    """Visible arc [m] on a long curve: ego on a circle of ``radius`` R [m], occluder at ``offset`` e [m] inside.

    Same lane: ``2 R acos(1 - e / R)``; another lane of radius ``target_radius`` R_k [m]: ``(acos(r_b / R)
    + acos(r_b / R_k)) R_ref`` with ``r_b = R - e`` and the arc measured on ``reference_radius`` R_ref [m]
    (default R). Module docstring for the derivation.

    >>> round(float(curve_sight_distance(79.577, 4.0)), 2)  # lane 0 of obstacle-corner's bend, wall 4 m inside
    50.68
    """
    radius = np.asarray(radius, dtype=np.float64)
    offset = np.asarray(offset, dtype=np.float64)
    if np.any(radius <= 0) or np.any(offset <= 0) or np.any(offset >= radius):
        raise ValueError("curve_sight_distance: need radius > offset > 0")
    target = radius if target_radius is None else np.asarray(target_radius, dtype=np.float64)
    reference = radius if reference_radius is None else np.asarray(reference_radius, dtype=np.float64)
    r_b = radius - offset
    return (np.arccos(r_b / radius) + np.arccos(r_b / target)) * reference


@dataclasses.dataclass(frozen=True)
class Occluders:
    """Occluding pieces of a road ``(P,)`` each: centre ``(cx, cy)`` [m], radius ``r`` [m], arc end points
    ``(ax, ay)`` (start) and ``(bx, by)`` (end) [m], orientation ``o`` (+1: the arc turns counter-clockwise
    from a to b, -1 clockwise). Plus the road's segment table for the Cartesian map (``seg_*``)."""

    cx: np.ndarray
    cy: np.ndarray
    r: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    bx: np.ndarray
    by: np.ndarray
    o: np.ndarray
    seg_start: np.ndarray
    seg_kappa: np.ndarray
    seg_x0: np.ndarray
    seg_y0: np.ndarray
    seg_theta0: np.ndarray
    road_length: float
    lane_width: float


#: Largest angle of one occluding piece (sections are split). [rad]
_PIECE_ANGLE = math.pi / 2


def occluders(road: Any, config: OcclusionConfig) -> Occluders:
    """The inside-of-curve boundaries of ``road`` (a :class:`cavshield.env.road.RingRoad`), split into pieces."""
    starts, kappa, x0, y0, theta0 = road._segments()
    width, k = road.lane_width, road.n_lanes
    pieces: list[tuple[float, ...]] = []
    for section in road.curves:
        kap = section.curvature
        if abs(kap) < 1e-12:
            continue
        inner_d = -config.boundary_offset if kap > 0 else (k - 1) * width + config.boundary_offset
        radius = 1.0 / abs(kap) + (inner_d if kap > 0 else -inner_d)
        if radius <= 0:
            raise ValueError(
                f"OcclusionConfig.boundary_offset {config.boundary_offset} puts the boundary beyond the centre of "
                f"the curve at s = {section.start}"
            )
        n = max(1, math.ceil(abs(kap) * section.length / _PIECE_ANGLE - 1e-9))
        edges = np.linspace(section.start, section.start + section.length, n + 1)
        xs, ys, th = road.to_cartesian(edges, np.full(n + 1, inner_d))
        _, _, th_ref = road.to_cartesian(edges[:1], np.zeros(1))
        # Centre: from the reference line, 1/κ to the left of the heading (κ > 0) or to the right.
        xr, yr, _ = road.to_cartesian(edges[:1], np.zeros(1))
        cx = float(xr[0] - math.sin(th_ref[0]) / kap)
        cy = float(yr[0] + math.cos(th_ref[0]) / kap)
        for i in range(n):
            pieces.append((cx, cy, radius, xs[i], ys[i], xs[i + 1], ys[i + 1], 1.0 if kap > 0 else -1.0))
    arr = np.array(pieces, dtype=np.float64).reshape(-1, 8)
    return Occluders(
        *(np.ascontiguousarray(arr[:, i]) for i in range(8)),
        seg_start=starts,
        seg_kappa=kappa,
        seg_x0=x0,
        seg_y0=y0,
        seg_theta0=theta0,
        road_length=float(road.length),
        lane_width=float(road.lane_width),
    )


# ---- scalar geometry (shared by the kernel; the numpy path repeats the same operations) --------------
def _pose_scalar(s, d, seg_start, seg_kappa, seg_x0, seg_y0, seg_theta0, length):
    """``(x, y)`` of the road point ``(s, d)``: :meth:`cavshield.env.road.RingRoad.to_cartesian`, one point."""
    sw = s - length * math.floor(s / length)
    i = np.searchsorted(seg_start, sw, side="right") - 1
    dist = sw - seg_start[i]
    kap = seg_kappa[i]
    th0 = seg_theta0[i]
    th = th0 + kap * dist
    if abs(kap) > 1e-12:
        x = seg_x0[i] + (math.sin(th) - math.sin(th0)) / kap
        y = seg_y0[i] - (math.cos(th) - math.cos(th0)) / kap
    else:
        x = seg_x0[i] + dist * math.cos(th0)
        y = seg_y0[i] + dist * math.sin(th0)
    return x + d * math.sin(th), y - d * math.cos(th)


def _blocked_scalar(ex, ey, qx, qy, cx, cy, r, ax, ay, bx, by, o):
    """Whether the sight line E->Q crosses one occluding piece (its arc, or a radial edge)."""
    dx = qx - ex
    dy = qy - ey
    fx = ex - cx
    fy = ey - cy
    a = dx * dx + dy * dy
    if a <= 0.0:
        return False
    bq = dx * fx + dy * fy
    c = fx * fx + fy * fy - r * r
    disc = bq * bq - a * c
    if disc > 0.0:
        sq = math.sqrt(disc)
        for t in ((-bq - sq) / a, (-bq + sq) / a):
            if 0.0 <= t <= 1.0:
                px = fx + t * dx
                py = fy + t * dy
                if o * ((ax - cx) * py - (ay - cy) * px) >= 0.0 and o * (px * (by - cy) - py * (bx - cx)) >= 0.0:
                    return True
    for tx, ty in ((ax, ay), (bx, by)):  # radial edges C -> A, C -> B (proper crossings)
        d1 = dx * (cy - ey) - dy * (cx - ex)
        d2 = dx * (ty - ey) - dy * (tx - ex)
        ux = tx - cx
        uy = ty - cy
        d3 = ux * (ey - cy) - uy * (ex - cx)
        d4 = ux * (qy - cy) - uy * (qx - cx)
        if d1 * d2 < 0.0 and d3 * d4 < 0.0:
            return True
    return False


def _visible_scalar(s0, d0, dk, sensor_range, max_arc, step, n_bisect, occ, seg, length):
    """Visible distance of one ray (module docstring's algorithm)."""
    cx, cy, r, ax, ay, bx, by, o = occ
    seg_start, seg_kappa, seg_x0, seg_y0, seg_theta0 = seg
    ex, ey = _pose_nb(s0, d0, seg_start, seg_kappa, seg_x0, seg_y0, seg_theta0, length)
    near = np.zeros(cx.shape[0], dtype=np.bool_)
    for p in range(cx.shape[0]):
        near[p] = math.sqrt((ex - cx[p]) ** 2 + (ey - cy[p]) ** 2) - r[p] <= sensor_range
    lo = 0.0
    hi = -1.0
    m = 1
    while True:
        delta = min(m * step, max_arc)
        if not _visible_point_nb(ex, ey, s0 + delta, dk, sensor_range, near, occ, seg, length):
            hi = delta
            break
        lo = delta
        if delta >= max_arc:
            break
        m += 1
    if hi < 0.0:
        return lo
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        if _visible_point_nb(ex, ey, s0 + mid, dk, sensor_range, near, occ, seg, length):
            lo = mid
        else:
            hi = mid
    return lo


def _visible_point(ex, ey, s, dk, sensor_range, near, occ, seg, length):
    cx, cy, r, ax, ay, bx, by, o = occ
    seg_start, seg_kappa, seg_x0, seg_y0, seg_theta0 = seg
    qx, qy = _pose_nb(s, dk, seg_start, seg_kappa, seg_x0, seg_y0, seg_theta0, length)
    if math.sqrt((qx - ex) ** 2 + (qy - ey) ** 2) > sensor_range:
        return False
    for p in range(cx.shape[0]):
        if near[p] and _blocked_nb(ex, ey, qx, qy, cx[p], cy[p], r[p], ax[p], ay[p], bx[p], by[p], o[p]):
            return False
    return True


def _visibility_kernel(s0, d0, dk, sensor_range, max_arc, step, n_bisect, cx, cy, r, ax, ay, bx, by, o, seg_start,
                       seg_kappa, seg_x0, seg_y0, seg_theta0, length, out):  # fmt: skip
    """Scalar loop over rays ``(R,)`` (compiled with numba when installed)."""
    occ = (cx, cy, r, ax, ay, bx, by, o)
    seg = (seg_start, seg_kappa, seg_x0, seg_y0, seg_theta0)
    for i in range(s0.shape[0]):
        out[i] = _visible_scalar_nb(s0[i], d0[i], dk[i], sensor_range, max_arc, step, n_bisect, occ, seg, length)


_pose_nb = compile_kernel(_pose_scalar) or _pose_scalar
_blocked_nb = compile_kernel(_blocked_scalar) or _blocked_scalar
_visible_point_nb = compile_kernel(_visible_point) or _visible_point
_visible_scalar_nb = compile_kernel(_visible_scalar) or _visible_scalar
_numba_visibility = compile_kernel(_visibility_kernel)

#: Backend of :func:`visible_distance` when ``backend=None``: numba when installed, else numpy.
DEFAULT_BACKEND = backend_of(_numba_visibility)


# ---- numpy reference -------------------------------------------------------------------------------
def _poses(occ: Occluders, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`_pose_scalar` (same operations)."""
    length = occ.road_length
    sw = s - length * np.floor(s / length)
    i = np.searchsorted(occ.seg_start, sw, side="right") - 1
    dist = sw - occ.seg_start[i]
    kap = occ.seg_kappa[i]
    th0 = occ.seg_theta0[i]
    th = th0 + kap * dist
    curved = np.abs(kap) > 1e-12
    safe = np.where(curved, kap, 1.0)
    x = np.where(curved, occ.seg_x0[i] + (np.sin(th) - np.sin(th0)) / safe, occ.seg_x0[i] + dist * np.cos(th0))
    y = np.where(curved, occ.seg_y0[i] - (np.cos(th) - np.cos(th0)) / safe, occ.seg_y0[i] + dist * np.sin(th0))
    return x + d * np.sin(th), y - d * np.cos(th)


def _visible_points(occ: Occluders, ex, ey, near, s, dk, sensor_range: float) -> np.ndarray:
    """Vectorised :func:`_visible_point`: ``ex, ey, s, dk`` broadcast to ``(R, M)``, ``near`` ``(R, P)``."""
    qx, qy = _poses(occ, s, dk)
    visible = np.sqrt((qx - ex) ** 2 + (qy - ey) ** 2) <= sensor_range
    dx, dy = qx - ex, qy - ey
    a = dx * dx + dy * dy
    for p in range(occ.cx.shape[0]):
        cx, cy, r, ax, ay, bx, by, o = (
            float(getattr(occ, f)[p]) for f in ("cx", "cy", "r", "ax", "ay", "bx", "by", "o")
        )
        fx, fy = ex - cx, ey - cy
        bq = dx * fx + dy * fy
        c = fx * fx + fy * fy - r * r
        disc = bq * bq - a * c
        hit = np.zeros(np.shape(a), dtype=bool)
        with np.errstate(invalid="ignore", divide="ignore"):
            sq = np.sqrt(np.where(disc > 0.0, disc, 0.0))
            for sign in (-1.0, 1.0):
                t = (-bq + sign * sq) / a
                px, py = fx + t * dx, fy + t * dy
                on_arc = (o * ((ax - cx) * py - (ay - cy) * px) >= 0.0) & (o * (px * (by - cy) - py * (bx - cx)) >= 0.0)
                hit |= (disc > 0.0) & (t >= 0.0) & (t <= 1.0) & on_arc
        for tx, ty in ((ax, ay), (bx, by)):
            d1 = dx * (cy - ey) - dy * (cx - ex)
            d2 = dx * (ty - ey) - dy * (tx - ex)
            ux, uy = tx - cx, ty - cy
            d3 = ux * (ey - cy) - uy * (ex - cx)
            d4 = ux * (qy - cy) - uy * (qx - cx)
            hit |= (d1 * d2 < 0.0) & (d3 * d4 < 0.0)
        visible &= ~(hit & (a > 0.0) & near[:, p : p + 1])
    return visible


def _visible_numpy(occ: Occluders, s0, d0, dk, config: OcclusionConfig) -> np.ndarray:
    """Vectorised :func:`_visible_scalar`: the march as one ``(R, M)`` block, then the bisection."""
    step, max_arc, rng = float(config.march_step), config.max_arc, float(config.sensor_range)
    ex, ey = _poses(occ, s0, d0)
    near = np.sqrt((ex[:, None] - occ.cx) ** 2 + (ey[:, None] - occ.cy) ** 2) - occ.r <= rng
    n_march = int(math.ceil(max_arc / step - 1e-12))
    m = np.arange(1, n_march + 1, dtype=np.float64)
    deltas = np.minimum(m * step, max_arc)
    vis = _visible_points(occ, ex[:, None], ey[:, None], near, s0[:, None] + deltas, dk[:, None], rng)
    first = np.argmin(vis, axis=1)  # first invisible sample (0 if all visible: masked below)
    all_visible = np.all(vis, axis=1)
    lo = np.where(first > 0, deltas[np.maximum(first - 1, 0)], 0.0)
    lo = np.where(all_visible, deltas[-1], lo)
    hi = deltas[first]
    for _ in range(config.bisect_iterations if not np.all(all_visible) else 0):
        mid = 0.5 * (lo + hi)
        ok = _visible_points(occ, ex[:, None], ey[:, None], near, (s0 + mid)[:, None], dk[:, None], rng)[:, 0]
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    return np.where(all_visible, deltas[-1], lo)


def visible_distance(
    occ: Occluders, s0: Any, d0: Any, dk: Any, config: OcclusionConfig, backend: str | None = None
) -> np.ndarray:
    """Visible distance [m] along the lane at offset ``dk`` [m] ahead of sensor origins ``(s0, d0)`` [m].

    All arguments broadcast to one shape; the result has that shape. ``backend``: ``"numba"``,
    ``"numpy"`` or None (:data:`DEFAULT_BACKEND`); they agree to round-off (tested).
    """
    s0, d0, dk = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (s0, d0, dk)))
    shape = s0.shape
    backend = resolve_backend("visible_distance", backend, _numba_visibility)
    flat = [np.ascontiguousarray(x.reshape(-1)) for x in (s0, d0, dk)]
    if backend == "numba":
        out = np.empty(flat[0].shape[0])
        _numba_visibility(
            *flat,
            float(config.sensor_range),
            float(config.max_arc),
            float(config.march_step),
            int(config.bisect_iterations),
            occ.cx, occ.cy, occ.r, occ.ax, occ.ay, occ.bx, occ.by, occ.o,
            occ.seg_start, occ.seg_kappa, occ.seg_x0, occ.seg_y0, occ.seg_theta0,
            occ.road_length,
            out,
        )  # fmt: skip
        return out.reshape(shape)
    if flat[0].size == 0:
        return np.zeros(shape)
    return _visible_numpy(occ, *flat, config).reshape(shape)


def lane_visibility(
    state: Any, neighbours: Any, n_egos: int, occ: Occluders, config: OcclusionConfig, backend: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per (ego, lane): ``(sight (B, E, K), stretch (B, E, K))`` [m] ahead of the ego's front bumper.

    ``sight`` is the geometric visible distance (range and curves); ``stretch = min(sight, max(gap, 0))``
    also stops at the first vehicle ahead in that lane (``neighbours.leader_gap``), which hides the rest.
    Invalid egos get 0.
    """
    k = neighbours.leader_gap.shape[-1]
    e = int(n_egos)
    front = (state.s + state.length / 2)[:, :e]
    lanes_d = np.arange(k, dtype=np.float64) * occ.lane_width
    s0 = np.broadcast_to(front[..., None], front.shape + (k,))
    d0 = np.broadcast_to(state.d[:, :e, None], s0.shape)
    dk = np.broadcast_to(lanes_d, s0.shape)
    sight = visible_distance(occ, s0, d0, dk, config, backend)
    valid = state.valid[:, :e, None]
    sight = np.where(valid, sight, 0.0)
    stretch = np.minimum(sight, np.maximum(neighbours.leader_gap[:, :e], 0.0))
    return sight, stretch
