"""Own sensors of every CAV: range-limited detections under the occlusion rule, KITTI-style features.

Sensor model (``docs/design.md`` "Shared information (V2V)"):

* **Occlusion rule.** In each lane only the nearest vehicle ahead and the nearest vehicle behind the
  ego is visible. The sensor looks at the ego's own lane (its source lane ``state.lane`` while a lane
  change runs) and at the two neighbouring lanes, so every ego has ``N_SLOTS = 6`` detection slots::

      slot 0 ahead_own    slot 1 ahead_left    slot 2 ahead_right
      slot 3 behind_own   slot 4 behind_left   slot 5 behind_right

  "Nearest ahead/behind in lane k" is exactly the leader/follower of :func:`cavshield.env.neighbours.find_neighbours`
  (cyclic (s, slot) order on the ring; a vehicle changing lane occupies both lanes and can therefore
  appear in two slots). The sensor reuses that table: no second neighbour search.
* **Range.** A vehicle is detected iff it is the slot's candidate and its centre lies within
  ``sensor_range`` (Euclidean centre-to-centre distance) of the ego's centre.
* **Features** per detection (the paper's processed vision, Han et al. AAAI-23 Sec. "Information
  sharing": {lane index, distance, observation angle, rotation} + relative speed), computed
  geometrically from Cartesian poses (the road map's ``to_cartesian`` when the road is a closed loop
  with curved sections, :func:`road_is_planar_loop`; the unrolled road frame otherwise, exact on
  straight roads). Ego frame: ``x`` forward along the ego heading,
  ``y`` to the left; angles counter-clockwise, wrapped to ``[-pi, pi]``::

      p = R(-yaw_ego) (X_obj - X_ego)            relative centre position in the ego frame [m]
      distance = |p|                              [m]
      bearing  = atan2(p_y, p_x)                  direction of the ray ego -> object [rad]
      rotation = wrap(yaw_obj - yaw_ego)          yaw relative to the ego heading [rad]
      alpha    = wrap(rotation - bearing)         observation angle [rad]

  This is KITTI's relation ``alpha = rotation_y - atan2(x, z)`` (Geiger et al., CVPR 2012, devkit
  ``readme.txt``) written in a counter-clockwise, heading-referenced frame; :func:`to_kitti` converts
  to KITTI's camera convention (``y`` down, ``rotation_y = 0`` facing the camera's ``x`` axis).
  ``rel_speed = speed_obj - speed_ego`` (longitudinal speeds) [m/s]; ``gap`` is the bumper-to-bumper
  headway along the road (leader gap for ahead slots, follower gap for behind slots) [m];
  ``arc_offset`` the signed centre-to-centre offset along the road (> 0 ahead) [m]; ``lane`` the absolute
  lane index of the slot.
* **Yaw.** A vehicle's yaw is the road heading at its position plus ``atan2(-d_dot, v)`` (``d`` grows to
  the right, so a lateral speed to the right turns the heading clockwise); pass the lateral speed of
  the lane-change trajectory as ``lateral_speed`` (zero when omitted).
* **Noise** (optional, :func:`perturb`): truncated Gaussian errors, so every reported value lies within
  a known bound of the truth: ``|distance - true| <= distance_error_bound`` (the same range error is
  applied to ``gap`` and ``arc_offset``), ``|alpha - true|, |rotation - true| <= angle_error_bound``
  (before wrapping), ``|rel_speed - true| <= speed_error_bound``. Lane indices are exact; missed
  detections and false positives are not modelled here (a learned source, issue "perception", adds
  them through :class:`cavshield.env.sensing.v2v.FeatureSource`).

Values at entries whose ``present`` mask is False are unspecified but finite; every consumer must use
the mask (the observation and the V2V read zero them).

Backends: :func:`detections_from_neighbours` has a vectorised numpy path (the reference) and a
numba-compiled scalar loop of the same formulas (default when numba is installed;
``CAVSHIELD_NO_NUMBA=1`` disables it); they agree exactly on indices and to round-off on values.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.env.compiled import backend_of, compile_kernel, resolve_backend
from cavshield.env.neighbours import Neighbours
from cavshield.env.sensing.detections import LANE_SLOT_OFFSET, N_SLOTS, SLOT_AHEAD, Detections, wrap_angle
from cavshield.env.state import TrafficState

#: Finite stand-in for the +inf gap of an absent neighbour (keeps every feature finite). [m]
_FAR = 1e9
_SLOT_SIGN = np.where(SLOT_AHEAD, 1.0, -1.0)


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """Own-sensor model of a CAV (range, noise)."""

    sensor_range: float = 100.0  # [m]
    """Detection range: centre-to-centre Euclidean distance up to which a visible vehicle is detected."""
    distance_noise_std: float = 0.0  # [m]
    """Std of the range error (applied to distance, gap and arc offset alike)."""
    angle_noise_std: float = 0.0  # [rad]
    """Std of the error of the observation angle and of the rotation (independent draws)."""
    speed_noise_std: float = 0.0  # [m/s]
    """Std of the relative-speed error."""
    noise_clip: float = 3.0  # [std]
    """Truncation of every error at ``noise_clip`` standard deviations (makes the error bounded)."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"SensorConfig.{field.name} must be a finite number, got {value!r}")
            if value < 0:
                raise ValueError(f"SensorConfig.{field.name} must be >= 0, got {value!r}")
        if self.sensor_range <= 0:
            raise ValueError(f"SensorConfig.sensor_range must be > 0, got {self.sensor_range!r}")

    @property
    def noisy(self) -> bool:
        """Some error std is positive."""
        return (
            self.distance_noise_std > 0 or self.angle_noise_std > 0 or self.speed_noise_std > 0
        ) and self.noise_clip > 0

    @property
    def distance_error_bound(self) -> float:
        """Bound on ``|reported - true|`` of distance, gap and arc offset. [m]"""
        return self.noise_clip * self.distance_noise_std

    @property
    def angle_error_bound(self) -> float:
        """Bound on ``|reported - true|`` of alpha and rotation (before wrapping). [rad]"""
        return self.noise_clip * self.angle_noise_std

    @property
    def speed_error_bound(self) -> float:
        """Bound on ``|reported - true|`` of the relative speed. [m/s]"""
        return self.noise_clip * self.speed_noise_std


def road_is_planar_loop(road: Any | None) -> bool:
    """True when ``road`` has curved sections and its Cartesian map closes (a loop in the plane).

    Only then are Cartesian differences valid across the ring's seam. A straight ring (no curved
    sections: the periodic strip ``x = s``) and a ring whose curves do not add up to a closed loop use
    the unrolled road frame instead (forward = arc offset, left = lateral offset difference), which is
    exact on straight roads.
    """
    if road is None:
        return False
    if hasattr(road, "has_curves"):
        curved = bool(road.has_curves)
    else:
        curved = bool(getattr(road, "curves", True))
    if not curved:
        return False
    length = float(getattr(road, "length", 0.0) or 0.0)
    if length <= 0:
        return True  # no length to test closure with: trust the map
    x, y, heading = road.to_cartesian(np.array([0.0, length * (1 - 1e-12)]), np.zeros(2))
    closes = math.hypot(float(x[1] - x[0]), float(y[1] - y[0])) < 1e-6 * max(length, 1.0) + 1e-6
    return closes and abs(float(wrap_angle(heading[1] - heading[0]))) < 1e-6


def vehicle_poses(
    state: TrafficState, road: Any | None = None, lateral_speed: np.ndarray | None = None
) -> tuple[np.ndarray, ...] | None:
    """Cartesian poses ``(x, y, yaw)`` of all vehicles, ``(B, N)`` each, or ``None`` for the road frame.

    With ``road`` a planar loop (:func:`road_is_planar_loop`; an object with ``to_cartesian(s, d) ->
    (x, y, heading)``, e.g. :meth:`cavshield.env.road.RingRoad.stadium`) the poses are the map's, with the yaw
    offset ``atan2(-d_dot, v)`` of a lateral motion added. Otherwise ``None``: the geometry is computed
    in the unrolled road frame by :func:`detections_from_neighbours`.
    """
    if not road_is_planar_loop(road):
        return None
    x, y, heading = road.to_cartesian(state.s, state.d)
    yaw = np.asarray(heading, dtype=np.float64)
    if lateral_speed is not None:
        yaw = yaw + np.arctan2(-lateral_speed, np.maximum(state.speed, 1e-9))
    return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), yaw


_ROWS_CACHE: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]] = {}


def _flat_rows(batch: int, n_vehicles: int, n_egos: int) -> tuple[np.ndarray, np.ndarray]:
    """Cached ``(b N + e, b N)`` index arrays of shape ``(B, E, 1)`` (read-only)."""
    key = (batch, n_vehicles, n_egos)
    if key not in _ROWS_CACHE:
        if len(_ROWS_CACHE) > 64:
            _ROWS_CACHE.clear()
        base = np.arange(batch, dtype=np.int64)[:, None, None] * n_vehicles
        rows = base + np.arange(n_egos, dtype=np.int64)[None, :, None]
        base = np.broadcast_to(base, rows.shape).copy()
        rows.flags.writeable = False
        base.flags.writeable = False
        _ROWS_CACHE[key] = (rows, base)
    return _ROWS_CACHE[key]


def _geometry_kernel(
    n_egos,
    lane,
    d,
    speed,
    length,
    x,
    y,
    yaw,
    use_poses,
    leader_index,
    leader_gap,
    follower_index,
    follower_gap,
    out_index,
    out_lane,
    out_present,
    out_gap,
    out_arc,
    out_distance,
    out_alpha,
    out_rotation,
    out_rel_speed,
):
    """Scalar loop form of :func:`detections_from_neighbours` (compiled with numba when installed).

    Same formulas as the numpy path; ``yaw`` is the vehicles' yaw (road-frame mode: the lateral yaw
    ``atan2(-d_dot, v)``, zeros without lateral motion), ``x, y`` are used only with ``use_poses``.
    """
    batch = lane.shape[0]
    n_lanes = leader_index.shape[2]
    two_pi = 2.0 * math.pi
    for b in range(batch):
        for e in range(n_egos):
            for slot in range(6):
                offset = 0 if slot % 3 == 0 else (-1 if slot % 3 == 1 else 1)
                lane_k = lane[b, e] + offset
                out_lane[b, e, slot] = lane_k
                j = -1
                g = _FAR
                if 0 <= lane_k < n_lanes:
                    if slot < 3:
                        j = leader_index[b, e, lane_k]
                        g = leader_gap[b, e, lane_k]
                    else:
                        j = follower_index[b, e, lane_k]
                        g = follower_gap[b, e, lane_k]
                if not g < _FAR:
                    g = _FAR
                present = j >= 0
                jj = j if present else 0
                out_index[b, e, slot] = j
                out_present[b, e, slot] = present
                out_gap[b, e, slot] = g
                half = 0.5 * (length[b, e] + length[b, jj])
                arc = g + half if slot < 3 else -(g + half)
                out_arc[b, e, slot] = arc
                out_rel_speed[b, e, slot] = speed[b, jj] - speed[b, e]
                rotation = yaw[b, jj] - yaw[b, e]
                if use_poses:
                    dx = x[b, jj] - x[b, e]
                    dy = y[b, jj] - y[b, e]
                    c = math.cos(yaw[b, e])
                    s = math.sin(yaw[b, e])
                    px = c * dx + s * dy
                    py = -s * dx + c * dy
                    rotation = rotation - two_pi * math.floor(rotation / two_pi + 0.5)
                else:
                    px = arc
                    py = d[b, e] - d[b, jj]
                out_distance[b, e, slot] = math.sqrt(px * px + py * py)
                a = rotation - math.atan2(py, px)
                out_alpha[b, e, slot] = a - two_pi * math.floor(a / two_pi + 0.5)
                out_rotation[b, e, slot] = rotation


_numba_geometry = compile_kernel(_geometry_kernel)  # optional; the numpy path is the reference

#: Backend of :func:`detections_from_neighbours` when ``backend=None``: numba when installed, else numpy.
DEFAULT_BACKEND = backend_of(_numba_geometry)


def _detections_numba(
    state: TrafficState, neighbours: Neighbours, n_egos: int, road: Any | None, lateral_speed: np.ndarray | None
) -> Detections:
    """:func:`detections_from_neighbours` through the compiled kernel."""
    batch, n_vehicles = state.shape
    poses = vehicle_poses(state, road, lateral_speed)
    if poses is None:
        x = y = state.d  # unused
        yaw = (
            np.zeros(state.shape)
            if lateral_speed is None
            else np.arctan2(-np.asarray(lateral_speed, dtype=np.float64), np.maximum(state.speed, 1e-9))
        )
        use_poses = False
    else:
        x, y, yaw = poses
        use_poses = True
    shape = (batch, n_egos, N_SLOTS)
    out_index = np.empty(shape, dtype=np.int64)
    out_lane = np.empty(shape, dtype=np.int64)
    out_present = np.empty(shape, dtype=np.bool_)
    floats = [np.empty(shape) for _ in range(6)]
    c = np.ascontiguousarray
    _numba_geometry(
        n_egos,
        c(state.lane, dtype=np.int64),
        c(state.d, dtype=np.float64),
        c(state.speed, dtype=np.float64),
        c(state.length, dtype=np.float64),
        c(x, dtype=np.float64),
        c(y, dtype=np.float64),
        c(yaw, dtype=np.float64),
        use_poses,
        c(neighbours.leader_index, dtype=np.int64),
        c(neighbours.leader_gap, dtype=np.float64),
        c(neighbours.follower_index, dtype=np.int64),
        c(neighbours.follower_gap, dtype=np.float64),
        out_index,
        out_lane,
        out_present,
        *floats,
    )
    gap, arc, distance, alpha, rotation, rel_speed = floats
    return Detections(
        present=out_present,
        index=out_index,
        lane=out_lane,
        distance=distance,
        alpha=alpha,
        rotation=rotation,
        rel_speed=rel_speed,
        gap=gap,
        arc_offset=arc,
    )


def detections_from_neighbours(
    state: TrafficState,
    neighbours: Neighbours,
    n_egos: int | None = None,
    road: Any | None = None,
    lateral_speed: np.ndarray | None = None,
    backend: str | None = None,
) -> Detections:
    """Ground-truth slot candidates of the occlusion rule with exact features, **before** the range limit.

    ``present`` here means "the slot has a candidate" (a leader / follower exists in that lane); apply
    :func:`apply_range` (and :func:`perturb`) to get what a sensor reports. The V2V layer uses this
    unranged geometry to find its senders (its communication range differs from the sensor range).

    Args:
        state: ground-truth state ``(B, N)``.
        neighbours: :func:`cavshield.env.neighbours.find_neighbours` of ``state``.
        n_egos: compute for the first ``n_egos`` slots only (the CAVs); default all ``N``.
        road: optional road map with ``to_cartesian`` (see :func:`vehicle_poses`).
        lateral_speed: optional ``(B, N)`` lateral speed ``d_dot`` of every vehicle. [m/s]
        backend: ``"numba"`` (compiled loop), ``"numpy"`` (vectorised) or None for
            :data:`DEFAULT_BACKEND`; both give the same values at present entries (tested).

    Returns:
        :class:`Detections` ``(B, E, N_SLOTS)`` with zero error bounds.
    """
    batch, n_vehicles = state.shape
    n_egos = n_vehicles if n_egos is None else int(n_egos)
    if not 0 <= n_egos <= n_vehicles:
        raise ValueError(f"detections_from_neighbours: n_egos must be in [0, {n_vehicles}], got {n_egos}")
    n_lanes = neighbours.leader_index.shape[-1]
    if neighbours.leader_index.shape[:2] != (batch, n_vehicles):
        raise ValueError(
            f"detections_from_neighbours: neighbours shape {neighbours.leader_index.shape} "
            f"does not match the state {state.shape}"
        )
    if lateral_speed is not None and np.shape(lateral_speed) != state.shape:
        raise ValueError(f"detections_from_neighbours: lateral_speed must have shape {state.shape}")
    backend = resolve_backend("detections_from_neighbours", backend, _numba_geometry)
    if backend == "numba":
        return _detections_numba(state, neighbours, n_egos, road, lateral_speed)
    # Flat indexing (np.take on raveled arrays) is several times cheaper than 2-D fancy indexing.
    rows, row_base = _flat_rows(batch, n_vehicles, n_egos)  # (B, E, 1): flat ego slot, flat row start
    lanes3 = state.lane[:, :n_egos, None] + LANE_SLOT_OFFSET  # (B, E, 3): own, left, right
    lane_ok3 = (lanes3 >= 0) & (lanes3 < n_lanes)
    table_pos = rows * n_lanes + np.clip(lanes3, 0, n_lanes - 1)
    index = np.empty(lanes3.shape[:2] + (N_SLOTS,), dtype=np.int64)
    gap = np.empty(index.shape, dtype=np.float64)
    np.take(neighbours.leader_index, table_pos, out=index[..., :3], mode="clip")
    np.take(neighbours.follower_index, table_pos, out=index[..., 3:], mode="clip")
    np.take(neighbours.leader_gap, table_pos, out=gap[..., :3], mode="clip")
    np.take(neighbours.follower_gap, table_pos, out=gap[..., 3:], mode="clip")
    lanes = np.concatenate([lanes3, lanes3], axis=2)
    exists = index >= 0  # invalid egos have no neighbours (find_neighbours contract)
    exists[..., :3] &= lane_ok3
    exists[..., 3:] &= lane_ok3
    np.copyto(index, -1, where=~exists)
    np.minimum(gap, _FAR, out=gap)  # finite everywhere; absent entries are masked by `exists`

    j_flat = row_base + np.maximum(index, 0)
    ego = lambda field: field[:, :n_egos, None]  # noqa: E731
    other = lambda field: np.take(field, j_flat)  # noqa: E731
    half = 0.5 * (ego(state.length) + other(state.length))
    arc_offset = (gap + half) * _SLOT_SIGN  # centre offset along the road, > 0 ahead
    rel_speed = other(state.speed) - ego(state.speed)

    poses = vehicle_poses(state, road, lateral_speed)
    if poses is None:  # road frame: forward = arc offset, left = -(d_j - d_i)
        px = arc_offset
        py = ego(state.d) - other(state.d)
        if lateral_speed is None:
            yaw_rel = None
        else:
            yaw = np.arctan2(-lateral_speed, np.maximum(state.speed, 1e-9))  # in [-pi/2, pi/2]
            yaw_rel = other(yaw) - ego(yaw)  # in [-pi, pi]: no wrap needed
    else:
        x, y, yaw = poses
        yaw_i = ego(yaw)
        dx = other(x) - ego(x)
        dy = other(y) - ego(y)
        c, s = np.cos(yaw_i), np.sin(yaw_i)
        px, py = c * dx + s * dy, -s * dx + c * dy
        yaw_rel = wrap_angle(other(yaw) - yaw_i)
    distance = np.sqrt(px * px + py * py)
    bearing = np.arctan2(py, px)
    if yaw_rel is None:  # parallel headings: rotation 0, alpha = -bearing (already in [-pi, pi])
        yaw_rel = np.zeros_like(bearing)
        alpha = -bearing
    else:
        alpha = wrap_angle(yaw_rel - bearing)
    lane = lanes
    return Detections(
        present=exists,
        index=index,
        lane=lane,
        distance=distance,
        alpha=alpha,
        rotation=yaw_rel,
        rel_speed=rel_speed,
        gap=gap,
        arc_offset=arc_offset,
    )


def ahead_candidates(
    state: TrafficState, neighbours: Neighbours, n_egos: int, road: Any | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Leaders of the first ``n_egos`` vehicles in their (own, left, right) lane and their centre distance.

    The cheap subset of :func:`detections_from_neighbours` (slots 0..2, index and distance only) that
    the V2V layer needs at every step to know who it hears.

    Returns:
        ``(index int64 (B, E, 3), -1 if none; distance float64 (B, E, 3) [m], unspecified where -1)``.
    """
    batch, n_vehicles = state.shape
    n_lanes = neighbours.leader_index.shape[-1]
    rows, row_base = _flat_rows(batch, n_vehicles, n_egos)
    lanes3 = state.lane[:, :n_egos, None] + LANE_SLOT_OFFSET
    table_pos = rows * n_lanes + np.clip(lanes3, 0, n_lanes - 1)
    index = np.take(neighbours.leader_index, table_pos, mode="clip")
    index = np.where((lanes3 >= 0) & (lanes3 < n_lanes), index, -1)
    j_flat = row_base + np.maximum(index, 0)
    poses = vehicle_poses(state, road)
    if poses is None:
        gap = np.minimum(np.take(neighbours.leader_gap, table_pos, mode="clip"), _FAR)
        forward = gap + 0.5 * (state.length[:, :n_egos, None] + np.take(state.length, j_flat))
        left = state.d[:, :n_egos, None] - np.take(state.d, j_flat)
    else:
        x, y, _ = poses
        forward = np.take(x, j_flat) - x[:, :n_egos, None]
        left = np.take(y, j_flat) - y[:, :n_egos, None]
    return index, np.sqrt(forward * forward + left * left)


def apply_range(detections: Detections, sensor_range: float) -> Detections:
    """Keep only the detections whose true centre distance is ``<= sensor_range``. [m]"""
    if not sensor_range > 0:
        raise ValueError(f"apply_range: sensor_range must be > 0, got {sensor_range!r}")
    present = detections.present & (detections.distance <= sensor_range)
    return dataclasses.replace(detections, present=present, index=np.where(present, detections.index, -1))


def bounded_normal(rng: np.random.Generator, shape: tuple[int, ...], clip: float) -> np.ndarray:
    """Standard normal draws truncated (clipped) to ``[-clip, clip]``."""
    return np.clip(rng.standard_normal(shape), -clip, clip)


def perturb(detections: Detections, config: SensorConfig, rng: np.random.Generator) -> Detections:
    """Add the bounded perception noise of ``config`` (no random draws when ``config`` is noise-free).

    Errors (each truncated at ``noise_clip`` std): one range error ``e_r`` shared by distance, gap and
    arc offset (distance clamped at 0, which never increases the error), independent angle errors on
    alpha and rotation (then wrapped), and a speed error on the relative speed. The returned detections
    carry the bounds of ``config`` (added to any bounds ``detections`` already carried).
    """
    if not config.noisy:
        return detections
    shape = detections.shape
    e = bounded_normal(rng, (4,) + shape, config.noise_clip)
    e_range = config.distance_noise_std * e[0]
    toward = np.where(detections.arc_offset >= 0, 1.0, -1.0)
    return dataclasses.replace(
        detections,
        distance=np.maximum(detections.distance + e_range, 0.0),
        gap=detections.gap + e_range,
        arc_offset=detections.arc_offset + toward * e_range,
        alpha=wrap_angle(detections.alpha + config.angle_noise_std * e[1]),
        rotation=wrap_angle(detections.rotation + config.angle_noise_std * e[2]),
        rel_speed=detections.rel_speed + config.speed_noise_std * e[3],
        distance_error_bound=detections.distance_error_bound + config.distance_error_bound,
        angle_error_bound=detections.angle_error_bound + config.angle_error_bound,
        speed_error_bound=detections.speed_error_bound + config.speed_error_bound,
    )


def sense(
    state: TrafficState,
    neighbours: Neighbours,
    config: SensorConfig,
    rng: np.random.Generator | None = None,
    n_egos: int | None = None,
    road: Any | None = None,
    lateral_speed: np.ndarray | None = None,
) -> Detections:
    """What the own sensors of the first ``n_egos`` vehicles report: occlusion rule, range, noise.

    ``rng`` is needed only when ``config`` has noise.
    """
    geometry = detections_from_neighbours(state, neighbours, n_egos=n_egos, road=road, lateral_speed=lateral_speed)
    detections = apply_range(geometry, config.sensor_range)
    if config.noisy:
        if rng is None:
            raise ValueError("sense: a noisy SensorConfig needs an rng")
        detections = perturb(detections, config, rng)
    return detections
