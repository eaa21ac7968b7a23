"""Scene description seen from one ego vehicle, and scene samplers.

A :class:`Scene` is what the synthetic sensors render: the road's lane boundaries and the other
vehicles' 3D boxes, all in the **ego frame** (origin on the ground below the sensor mount, ``x``
forward, ``y`` left, ``z`` up; SI units). It is independent of the simulator so that perception can be
trained on its own sampled scenes; :func:`scene_from_traffic` converts a simulator
:class:`cavshield.env.state.TrafficState` (one batch index, one ego slot) into the same description.

Road geometry (parabolic small-angle approximation of a road of constant curvature κ, ego heading ψ
relative to the road, ego lateral position ``d_ego``; road lateral coordinate ``d`` increases to the
right, lane ``k`` is centred at ``d = k w``, lane 0 is leftmost, as in ``docs/design.md``)::

    y(x; d) = -(d - d_ego) - ψ x + κ x² / 2          (a point of lateral road coordinate d)
    boundary j (j = 0 … K) lies at d = (j - 1/2) w    → coefficients (c0, c1, c2) of y = c0 + c1 x + c2 x²

Boundary 0 is the left road edge, boundary K the right edge; the inner ones separate lanes.

**Occluding wall** (optional, ``Scene.wall``): on a curve, a vertical wall of height :data:`WALL_HEIGHT`
(buildings, a cutting) on the inside of the bend at lateral distance e from the inner lane's centre,
``y = w0 + w1 x + w2 x²`` in the same parabolic model. It is the occluder of the simulator's own-sensor line
of sight (:mod:`cavshield.env.sensing.occlusion`, ``OcclusionConfig.boundary_offset`` = e = 4 m), so the
camera and the LIDAR hide what the simulator's sensors cannot see (:func:`cavshield.perception.sensors.ray_wall_intersection`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Lane width (``docs/design.md``; equal to ``cavshield.env.state.LANE_WIDTH``). [m]
LANE_WIDTH = 4.0
#: Default vehicle height; the simulator's state has no height. [m]
VEHICLE_HEIGHT = 1.5
#: Height of the occluding wall on the inside of a curve (module docstring). [m]
WALL_HEIGHT = 4.0
#: Default distance from the inner lane's centre to the wall (``cavshield.env.sensing.occlusion.OcclusionConfig``). [m]
WALL_OFFSET = 4.0


@dataclasses.dataclass(frozen=True)
class Scene:
    """Ground truth of one ego view.

    Fields:
        lane_coeffs: float64 (K + 1, 3): boundary ``j`` is ``y = c0 + c1 x + c2 x²`` in the ego frame
            (c0 [m], c1 [-], c2 [1/m]); row 0 is the left road edge.
        boxes: float64 (M, 7): ``x, y, z, length, width, height, yaw`` of each other vehicle, centre of
            the box (``z`` = height / 2 on flat ground) [m], yaw relative to the ego heading [rad, left +].
        lane: int64 (M,): absolute lane index of the lane holding each box centre (0 = leftmost).
        ego_lane: absolute lane index of the ego vehicle.
        dash_phase: phase of the dashed inner lane marks along ``x``. [m]
        wall: float64 (3,) or None, coefficients (w0, w1, w2) of the occluding wall's base ``y = w0 + w1 x + w2 x²``
            (module docstring); None: no wall.
    """

    lane_coeffs: np.ndarray
    boxes: np.ndarray
    lane: np.ndarray
    ego_lane: int
    dash_phase: float = 0.0
    wall: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.lane_coeffs.ndim != 2 or self.lane_coeffs.shape[1] != 3 or len(self.lane_coeffs) < 2:
            raise ValueError(f"Scene.lane_coeffs must have shape (K+1, 3), got {self.lane_coeffs.shape}")
        if self.boxes.ndim != 2 or self.boxes.shape[1] != 7:
            raise ValueError(f"Scene.boxes must have shape (M, 7), got {self.boxes.shape}")
        if self.lane.shape != (len(self.boxes),):
            raise ValueError(f"Scene.lane must have shape ({len(self.boxes)},), got {self.lane.shape}")
        if not (np.all(np.isfinite(self.boxes)) and np.all(np.isfinite(self.lane_coeffs))):
            raise ValueError("Scene.boxes and Scene.lane_coeffs must be finite")
        if not 0 <= self.ego_lane < self.n_lanes:
            raise ValueError(f"Scene.ego_lane must be in [0, {self.n_lanes}), got {self.ego_lane}")
        if self.wall is not None and (np.shape(self.wall) != (3,) or not np.all(np.isfinite(self.wall))):
            raise ValueError(f"Scene.wall must be None or 3 finite coefficients, got {self.wall!r}")

    @property
    def n_lanes(self) -> int:
        """Number of lanes K."""
        return len(self.lane_coeffs) - 1

    def boundary_y(self, x: np.ndarray) -> np.ndarray:
        """Lateral position of every boundary at longitudinal positions ``x`` [m]: shape (K+1, *x.shape) [m]."""
        x = np.asarray(x, dtype=np.float64)
        c = self.lane_coeffs.reshape((-1, 3) + (1,) * x.ndim)
        return c[:, 0] + c[:, 1] * x + c[:, 2] * x * x


def road_lane_coeffs(
    n_lanes: int, ego_d: float, heading: float, curvature: float, lane_width: float = LANE_WIDTH
) -> np.ndarray:
    """Boundary coefficients (K+1, 3) of the road in the ego frame (module docstring formula).

    Args:
        n_lanes: number of lanes K.
        ego_d: lateral road coordinate of the ego centre. [m]
        heading: ego heading relative to the road, left positive. [rad]
        curvature: road curvature, left turn positive. [1/m]
        lane_width: [m]

    >>> road_lane_coeffs(3, 0.0, 0.0, 0.0)[:, 0]   # ego centred in lane 0: edges at +2, -2, -6, -10 m
    array([  2.,  -2.,  -6., -10.])
    """
    d_boundary = (np.arange(n_lanes + 1) - 0.5) * lane_width
    coeffs = np.zeros((n_lanes + 1, 3))
    coeffs[:, 0] = -(d_boundary - ego_d)
    coeffs[:, 1] = -np.tan(heading)
    coeffs[:, 2] = 0.5 * curvature
    return coeffs


def wall_coeffs(
    n_lanes: int,
    ego_d: float,
    heading: float,
    curvature: float,
    offset: float = WALL_OFFSET,
    lane_width: float = LANE_WIDTH,
) -> np.ndarray | None:
    """Coefficients (3,) of the occluding wall on the inside of a curve (module docstring); None on a straight.

    A left bend (κ > 0) has its inside at lane 0 (the wall at d = -e), a right bend at lane K - 1 (d = (K - 1) w + e).

    >>> wall_coeffs(3, 0.0, 0.0, 1 / 80)  # ego in lane 0 of a left bend: the wall 4 m to its left
    array([4.     , 0.     , 0.00625])
    """
    if curvature == 0:
        return None
    if not offset > 0:
        raise ValueError(f"wall_coeffs: offset must be > 0, got {offset!r}")
    d_wall = -offset if curvature > 0 else (n_lanes - 1) * lane_width + offset
    return np.array([-(d_wall - ego_d), 0.0 - np.tan(heading), 0.5 * curvature])


def place_on_road(
    s_rel: np.ndarray, d: np.ndarray, ego_d: float, heading: float, curvature: float, rel_yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ego-frame ``(x, y, yaw)`` of points at road coordinates (``s_rel`` ahead [m], ``d`` [m]).

    ``rel_yaw`` [rad] is each vehicle's heading relative to the road tangent. Uses the parabolic road
    model of the module docstring (``x = s_rel``).
    """
    x = np.asarray(s_rel, dtype=np.float64)
    y = -(np.asarray(d, dtype=np.float64) - ego_d) - np.tan(heading) * x + 0.5 * curvature * x * x
    yaw = np.arctan(-np.tan(heading) + curvature * x) + rel_yaw
    return x, y, yaw


@dataclasses.dataclass(frozen=True)
class SceneSampler:
    """Random freeway scenes around an ego vehicle (perception's own training distribution).

    Vehicles are placed lane by lane with random bumper-to-bumper gaps; a fraction is caught mid
    lane change (centre between two lanes, yawed towards the target lane).
    """

    n_lanes: int = 3
    """Number of lanes K."""
    lane_width: float = LANE_WIDTH
    """[m]"""
    s_min: float = -12.0
    """Rear-most vehicle centre relative to the ego. [m]"""
    s_max: float = 60.0
    """Front-most vehicle centre relative to the ego. [m]"""
    gap_min: float = 4.0
    """Smallest bumper-to-bumper gap between consecutive vehicles in a lane. [m]"""
    gap_max: float = 30.0
    """Largest gap. [m]"""
    curvature_max: float = 1.0 / 800.0
    """Largest |road curvature| (radius 800 m, a fast freeway curve). [1/m]"""
    heading_max: float = 0.02
    """Largest |ego heading relative to the road|. [rad]"""
    ego_offset_max: float = 0.4
    """Largest |ego lateral offset from its lane centre|. [m]"""
    lateral_jitter: float = 0.3
    """Largest |lateral offset of another vehicle from its lane centre|. [m]"""
    yaw_jitter: float = 0.03
    """Largest |yaw of another vehicle relative to the road| when keeping its lane. [rad]"""
    lane_change_prob: float = 0.1
    """Probability that a vehicle is mid lane change."""
    length_range: tuple[float, float] = (4.4, 5.2)
    """Vehicle length range. [m]"""
    width_range: tuple[float, float] = (1.8, 2.1)
    """Vehicle width range. [m]"""
    height_range: tuple[float, float] = (1.4, 1.7)
    """Vehicle height range. [m]"""

    def __post_init__(self) -> None:
        if self.n_lanes < 1:
            raise ValueError(f"SceneSampler.n_lanes must be >= 1, got {self.n_lanes}")
        if not self.s_min < self.s_max:
            raise ValueError("SceneSampler.s_min must be < s_max")
        if not 0 < self.gap_min <= self.gap_max:
            raise ValueError("SceneSampler.gap_min must be in (0, gap_max]")
        if not 0.0 <= self.lane_change_prob <= 1.0:
            raise ValueError("SceneSampler.lane_change_prob must be in [0, 1]")

    def sample(self, rng: np.random.Generator) -> Scene:
        """One scene drawn with ``rng`` (same generator state → same scene)."""
        w = self.lane_width
        ego_lane = int(rng.integers(self.n_lanes))
        ego_d = ego_lane * w + rng.uniform(-self.ego_offset_max, self.ego_offset_max)
        heading = rng.uniform(-self.heading_max, self.heading_max)
        curvature = rng.uniform(-self.curvature_max, self.curvature_max)
        s_list, d_list, yaw_list, dims = [], [], [], []
        for lane in range(self.n_lanes):
            s = self.s_min + rng.uniform(0.0, self.gap_max)
            while s < self.s_max:
                length = rng.uniform(*self.length_range)
                width = rng.uniform(*self.width_range)
                height = rng.uniform(*self.height_range)
                d = lane * w + rng.uniform(-self.lateral_jitter, self.lateral_jitter)
                rel_yaw = rng.uniform(-self.yaw_jitter, self.yaw_jitter)
                if rng.random() < self.lane_change_prob:
                    direction = rng.choice([-1.0, 1.0])
                    if 0 <= lane + direction < self.n_lanes:
                        progress = rng.uniform(0.1, 0.45)  # fraction of a lane width crossed
                        d = lane * w + direction * progress * w
                        rel_yaw = -direction * rng.uniform(0.03, 0.08)  # right = +d = negative yaw
                overlaps_ego = abs(s) < (length / 2 + 2.5 + 1.0) and abs(d - ego_d) < w * 0.75
                if not overlaps_ego:
                    s_list.append(s)
                    d_list.append(d)
                    yaw_list.append(rel_yaw)
                    dims.append((length, width, height))
                s += length + rng.uniform(self.gap_min, self.gap_max)
        s_arr = np.asarray(s_list, dtype=np.float64)
        d_arr = np.asarray(d_list, dtype=np.float64)
        x, y, yaw = place_on_road(s_arr, d_arr, ego_d, heading, curvature, np.asarray(yaw_list))
        dims_arr = np.asarray(dims, dtype=np.float64).reshape(-1, 3)
        boxes = (
            np.stack([x, y, dims_arr[:, 2] / 2, dims_arr[:, 0], dims_arr[:, 1], dims_arr[:, 2], yaw], axis=1)
            if len(x)
            else np.zeros((0, 7))
        )
        lane_of = np.clip(np.round(d_arr / w), 0, self.n_lanes - 1).astype(np.int64)
        return Scene(
            lane_coeffs=road_lane_coeffs(self.n_lanes, ego_d, heading, curvature, w),
            boxes=boxes,
            lane=lane_of,
            ego_lane=ego_lane,
            dash_phase=float(rng.uniform(0.0, 12.0)),
        )


def scene_from_traffic(
    state,
    batch: int,
    ego: int,
    n_lanes: int,
    curvature: float = 0.0,
    height: float = VEHICLE_HEIGHT,
    max_range: float = 120.0,
    wall_offset: float | None = None,
) -> Scene:
    """The :class:`Scene` seen by vehicle ``ego`` of episode ``batch`` of a simulator state.

    Args:
        state: ``cavshield.env.state.TrafficState``.
        batch: episode index b.
        ego: vehicle slot of the observer.
        n_lanes: number of lanes of the road.
        curvature: road curvature at the ego (0 on straight sections). [1/m]
        height: box height given to every vehicle (the state has none). [m]
        max_range: vehicles farther than this along the road (either way) are left out. [m]
        wall_offset: on a curve, the occluding wall at this distance inside the inner lane's centre
            (:func:`wall_coeffs`; :data:`WALL_OFFSET` is the simulator's occluder); None: no wall. [m]

    The ring wrap-around is resolved (``Δs`` in ``[-L/2, L/2)``); the simulator has no yaw, so
    vehicles are aligned with the road (ego heading 0). Each vehicle's lane is the lane holding its
    centre, ``round(d / w)``.
    """
    b = int(batch)
    B, N = state.shape
    if not 0 <= b < B:
        raise ValueError(f"batch must be in [0, {B}), got {batch}")
    if not 0 <= ego < N or not bool(state.valid[b, ego]):
        raise ValueError(f"ego slot {ego} is not a valid vehicle of episode {b}")
    road_length = float(state.road_length[b])
    ds = (state.s[b] - state.s[b, ego] + road_length / 2) % road_length - road_length / 2
    keep = state.valid[b].copy()
    keep[ego] = False
    keep &= np.abs(ds) <= max_range
    ego_d = float(state.d[b, ego])
    d = state.d[b][keep]
    x, y, yaw = place_on_road(ds[keep], d, ego_d, 0.0, curvature, np.zeros(int(keep.sum())))
    boxes = np.stack(
        [x, y, np.full_like(x, height / 2), state.length[b][keep], state.width[b][keep], np.full_like(x, height), yaw],
        axis=1,
    )
    ego_lane = int(np.clip(np.round(ego_d / LANE_WIDTH), 0, n_lanes - 1))
    lane = np.clip(np.round(d / LANE_WIDTH), 0, n_lanes - 1).astype(np.int64)
    return Scene(
        lane_coeffs=road_lane_coeffs(n_lanes, ego_d, 0.0, curvature),
        boxes=boxes,
        lane=lane,
        ego_lane=ego_lane,
        dash_phase=float(state.s[b, ego] % 12.0),
        wall=None if wall_offset is None else wall_coeffs(n_lanes, ego_d, 0.0, curvature, wall_offset),
    )
