"""Synthetic sensors: a forward pinhole camera and a rotating LIDAR, ray-cast against a :class:`Scene`.

Both are vectorised numpy ray casters over the same geometry: the flat ground ``z = 0``, the
vehicles' yawed 3D boxes (:func:`ray_box_intersection`, slab method in each box's frame) and, on a curve,
the occluding wall on its inside (``Scene.wall``, :func:`ray_wall_intersection`: the simulator's
own-sensor occluder), which hides what lies beyond it.

**Camera** (pinhole, KITTI-like). The intrinsics are those of a KITTI colour camera on the original
375×1242 image (focal 721.5 px, principal point (609.6, 172.9) px, mounted 1.65 m above the ground,
zero pitch), resized to ``height_px × width_px`` (paper: 288×800; default 96×256 here for speed)::

    u = cx - fx · y / x,        v = cy + fy · (z_cam - z) / x          (ego frame x fwd, y left, z up)

Pixel (column i, row j) covers ``u ∈ [i, i+1)``, ``v ∈ [j, j+1)``; its ray goes through its centre.
The image shows sky, grass, asphalt, lane marks (solid white road edges, dashed 3 m / 9 m inner marks,
0.15 m wide, anti-aliased across the mark), shaded vehicle boxes with a contact shadow, plus
brightness jitter and Gaussian pixel noise.

**LIDAR** (HDL-64-like): ``n_beams`` elevations evenly spaced in [-24.9°, +2°], ``n_azimuth`` steps over
360°, origin ``mount_height`` above the ground; each return is the first hit of its ray; range noise
N(0, σ²), dropout with probability ``dropout``, no return past ``max_range``. Points are
``(x, y, z, reflectance)`` in the ego frame (origin on the ground below the sensor: z up, ground at
z = 0). Reflectance: asphalt ≈ 0.1, lane paint ≈ 0.6, each vehicle its own value in [0.3, 0.9].
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.perception.scene import WALL_HEIGHT, Scene

#: Width of a painted lane mark. [m]
MARK_WIDTH = 0.15
#: Dash and gap length of inner lane marks (US freeway: 10 ft mark, 30 ft gap). [m]
DASH_LENGTH = 3.0
DASH_GAP = 9.0
#: Asphalt shoulder beyond the outer lane marks before the grass starts. [m]
SHOULDER = 1.0
#: Lane marks and ground are not rendered beyond this distance (haze). [m]
RENDER_RANGE = 150.0


def ray_box_intersection(
    origin: np.ndarray, dirs: np.ndarray, boxes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First hit of rays ``origin + t · dirs`` (t > 0) with yawed boxes.

    Args:
        origin: (3,) ray origin [m].
        dirs: (R, 3) ray directions (any length; ``t`` is in units of that length).
        boxes: (M, 7) ``x, y, z, l, w, h, yaw`` [m, rad].

    Returns:
        ``t`` (R,) nearest entry parameter (``inf`` when no box is hit), ``index`` (R,) int64 box
        index (-1 when none), ``axis`` (R,) int64 local axis (0 = x face, 1 = y face, 2 = top/bottom)
        of the face that was hit (-1 when none).

    Rays starting inside a box are not counted as hits of that box.
    """
    R = len(dirs)
    if len(boxes) == 0 or R == 0:
        return np.full(R, np.inf), np.full(R, -1, np.int64), np.full(R, -1, np.int64)
    cos, sin = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    rel = origin[None, :] - boxes[:, :3]  # (M, 3)
    o_local = np.stack(
        [cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1], rel[:, 2]], axis=1
    )  # (M, 3)
    d_local = np.stack(
        [
            dirs[:, None, 0] * cos + dirs[:, None, 1] * sin,
            -dirs[:, None, 0] * sin + dirs[:, None, 1] * cos,
            np.broadcast_to(dirs[:, None, 2], (R, len(boxes))),
        ],
        axis=2,
    )  # (R, M, 3)
    half = boxes[:, 3:6] / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d_local
        t1 = (-half[None] - o_local[None]) * inv
        t2 = (half[None] - o_local[None]) * inv
    # Parallel rays: inside the slab → (-inf, inf), outside → empty; NaN arises from 0 * inf.
    parallel = d_local == 0
    inside_slab = np.abs(o_local[None]) <= half[None]
    lo = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2))
    hi = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2))
    t_enter = lo.max(axis=2)
    t_exit = hi.min(axis=2)
    hit = (t_exit >= t_enter) & (t_enter > 0)
    t_box = np.where(hit, t_enter, np.inf)  # (R, M)
    index = np.argmin(t_box, axis=1)
    t = t_box[np.arange(R), index]
    axis = np.argmax(lo[np.arange(R), index], axis=1)
    none = ~np.isfinite(t)
    index = np.where(none, -1, index)
    axis = np.where(none, -1, axis)
    return t, index.astype(np.int64), axis.astype(np.int64)


def ray_wall_intersection(origin: np.ndarray, dirs: np.ndarray, wall: np.ndarray | None) -> np.ndarray:
    """Smallest t > 0 [m per unit direction] at which rays ``origin + t · dirs`` meet the wall surface
    ``y = w0 + w1 x + w2 x²``, ``0 <= z <= WALL_HEIGHT``; +inf where they do not (or ``wall`` is None).

    Along a ray, f(t) = y(t) - (w0 + w1 x(t) + w2 x(t)²) = A t² + B t + C with A = -w2 dx²,
    B = dy - w1 dx - 2 w2 o_x dx, C = o_y - w0 - w1 o_x - w2 o_x²: both roots are tried, the smaller
    valid one is the hit.
    """
    r = len(dirs)
    if wall is None or r == 0:
        return np.full(r, np.inf)
    w0, w1, w2 = (float(c) for c in wall)
    ox, oy, oz = (float(c) for c in origin)
    dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    a = -w2 * dx * dx
    b = dy - w1 * dx - 2 * w2 * ox * dx
    c = oy - w0 - w1 * ox - w2 * ox * ox
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4 * a * c
        root = np.sqrt(np.where(disc >= 0, disc, np.nan))
        quadratic = np.abs(a) > 1e-12
        t1 = np.where(quadratic, (-b - root) / (2 * a), np.where(b != 0, -c / b, np.nan))
        t2 = np.where(quadratic, (-b + root) / (2 * a), np.nan)
    best = np.full(r, np.inf)
    for cand in (t1, t2):
        z = oz + cand * dz
        ok = np.isfinite(cand) & (cand > 1e-9) & (z >= 0) & (z <= WALL_HEIGHT)
        best = np.where(ok & (cand < best), cand, best)
    return best


def first_hits(
    origin: np.ndarray, dirs: np.ndarray, boxes: np.ndarray, candidates: list
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`ray_box_intersection` restricted to candidate rays per box (a culling speed-up).

    ``candidates[m]`` is an index array of the rays that may hit box ``m`` (a superset of the true
    hits, e.g. the rays inside the box's angular or image-space bounding range). Returns the same
    triple as :func:`ray_box_intersection` for all R rays. The loop runs over boxes (tens), each
    step vectorised over its rays.
    """
    R = len(dirs)
    t = np.full(R, np.inf)
    index = np.full(R, -1, np.int64)
    axis = np.full(R, -1, np.int64)
    for m, rays in enumerate(candidates):
        if len(rays) == 0:
            continue
        tm, _, am = ray_box_intersection(origin, dirs[rays], boxes[m : m + 1])
        closer = tm < t[rays]
        sel = rays[closer]
        t[sel] = tm[closer]
        index[sel] = m
        axis[sel] = am[closer]
    return t, index, axis


def box_corners_bev(boxes: np.ndarray) -> np.ndarray:
    """BEV corners (M, 4, 2) of yawed boxes (M, >=7) ``x, y, z, l, w, h, yaw``, counter-clockwise. [m]"""
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    lx = boxes[:, 3:4] / 2 * np.array([1, -1, -1, 1])
    ly = boxes[:, 4:5] / 2 * np.array([1, 1, -1, -1])
    x = boxes[:, 0:1] + c[:, None] * lx - s[:, None] * ly
    y = boxes[:, 1:2] + s[:, None] * lx + c[:, None] * ly
    return np.stack([x, y], axis=-1)


def lane_mark_coverage(scene: Scene, x: np.ndarray, y: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Fraction of a ground pixel at (x, y) covered by lane paint.

    ``footprint`` is the pixel's lateral extent on the ground [m]; the coverage of a mark of width
    ``MARK_WIDTH`` centred on each boundary is the overlap length / footprint (box filter across the
    mark). Inner boundaries are dashed along x with the scene's dash phase.
    """
    by = scene.boundary_y(x)  # (K+1, ...)
    dist = np.abs(y[None] - by)
    half_sum = (MARK_WIDTH + footprint[None]) / 2
    overlap = np.clip(half_sum - dist, 0.0, np.minimum(MARK_WIDTH, footprint)[None])
    cover = overlap / np.maximum(footprint[None], 1e-9)
    dashed_on = ((x + scene.dash_phase) % (DASH_LENGTH + DASH_GAP)) < DASH_LENGTH
    cover[1:-1] = cover[1:-1] * dashed_on[None]
    return np.clip(cover.sum(axis=0), 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Forward pinhole camera (module docstring for the model)."""

    height_px: int = 96
    """Image height (paper: 288, resized from 375). [px]"""
    width_px: int = 256
    """Image width (paper: 800, resized from 1242). [px]"""
    focal_orig: float = 721.5
    """Focal length on the original 375×1242 image (KITTI). [px]"""
    cx_orig: float = 609.6
    """Principal point column on the original image. [px]"""
    cy_orig: float = 172.9
    """Principal point row on the original image (the horizon row at zero pitch). [px]"""
    mount_height: float = 1.65
    """Camera height above the ground. [m]"""
    noise_std: float = 0.02
    """Gaussian pixel noise, image values in [0, 1]."""
    brightness_jitter: float = 0.15
    """Largest relative change of the global brightness."""

    ORIG_HEIGHT = 375  # [px] original KITTI image height
    ORIG_WIDTH = 1242  # [px] original KITTI image width

    def __post_init__(self) -> None:
        if self.height_px < 8 or self.width_px < 8:
            raise ValueError("CameraConfig.height_px and width_px must be >= 8")
        if self.focal_orig <= 0 or self.mount_height <= 0:
            raise ValueError("CameraConfig.focal_orig and mount_height must be > 0")
        if self.noise_std < 0 or not 0 <= self.brightness_jitter < 1:
            raise ValueError("CameraConfig.noise_std must be >= 0 and brightness_jitter in [0, 1)")

    @property
    def fx(self) -> float:
        """Horizontal focal length after resizing. [px]"""
        return self.focal_orig * self.width_px / self.ORIG_WIDTH

    @property
    def fy(self) -> float:
        """Vertical focal length after resizing (the resize is anisotropic, as in UFLD). [px]"""
        return self.focal_orig * self.height_px / self.ORIG_HEIGHT

    @property
    def cx(self) -> float:
        """[px]"""
        return self.cx_orig * self.width_px / self.ORIG_WIDTH

    @property
    def cy(self) -> float:
        """[px]"""
        return self.cy_orig * self.height_px / self.ORIG_HEIGHT

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) ``(u, v)`` of ego-frame points (..., 3) in front (x > 0). [px]

        >>> cam = CameraConfig(height_px=375, width_px=1242)
        >>> cam.project(np.array([10.0, 0.0, 0.0])).round(2)   # v = 172.9 + 721.5 * 1.65 / 10
        array([609.6 , 291.95])
        """
        p = np.asarray(points, dtype=np.float64)
        u = self.cx - self.fx * p[..., 1] / p[..., 0]
        v = self.cy + self.fy * (self.mount_height - p[..., 2]) / p[..., 0]
        return np.stack([u, v], axis=-1)

    def ground_distance_of_row(self, v: np.ndarray) -> np.ndarray:
        """Forward distance x of the flat-ground point seen at image row coordinate ``v`` (inf above the horizon). [m]"""
        dv = np.asarray(v, dtype=np.float64) - self.cy
        with np.errstate(divide="ignore"):
            return np.where(dv > 0, self.fy * self.mount_height / np.where(dv > 0, dv, 1.0), np.inf)

    def pixel_rays(self) -> np.ndarray:
        """Ray directions (H, W, 3) through every pixel centre, normalised to unit forward component."""
        u = np.arange(self.width_px) + 0.5
        v = np.arange(self.height_px) + 0.5
        uu, vv = np.meshgrid(u, v)
        return np.stack([np.ones_like(uu), -(uu - self.cx) / self.fx, -(vv - self.cy) / self.fy], axis=-1)


def _camera_candidates(boxes: np.ndarray, config: CameraConfig) -> list:
    """Per box, the flat pixel indices inside the image-space bounding rectangle of its 8 corners."""
    H, W = config.height_px, config.width_px
    out = []
    corners = box_corners_bev(boxes)
    for m in range(len(boxes)):
        xy = corners[m]
        if np.all(xy[:, 0] <= 0.05):
            out.append(np.zeros(0, np.int64))  # behind the camera
            continue
        if np.any(xy[:, 0] <= 0.05):
            out.append(np.arange(H * W))  # straddles the image plane: test every pixel
            continue
        z = np.array([boxes[m, 2] - boxes[m, 5] / 2, boxes[m, 2] + boxes[m, 5] / 2])
        pts = np.concatenate([np.column_stack([xy, np.full(4, zz)]) for zz in z])
        uv = config.project(pts)
        u0, u1 = int(np.clip(np.floor(uv[:, 0].min()), 0, W)), int(np.clip(np.ceil(uv[:, 0].max()) + 1, 0, W))
        v0, v1 = int(np.clip(np.floor(uv[:, 1].min()), 0, H)), int(np.clip(np.ceil(uv[:, 1].max()) + 1, 0, H))
        if u1 <= u0 or v1 <= v0:
            out.append(np.zeros(0, np.int64))
            continue
        vv, uu = np.meshgrid(np.arange(v0, v1), np.arange(u0, u1), indexing="ij")
        out.append((vv * W + uu).ravel())
    return out


def render_camera(scene: Scene, config: CameraConfig, rng: np.random.Generator) -> np.ndarray:
    """RGB image float32 (3, H, W) in [0, 1] of ``scene`` seen by the camera (module docstring)."""
    H, W = config.height_px, config.width_px
    rays = config.pixel_rays().reshape(-1, 3)
    origin = np.array([0.0, 0.0, config.mount_height])
    img = np.empty((H * W, 3))
    # Sky gradient.
    up = np.clip(rays[:, 2] * 3.0, 0.0, 1.0)[:, None]
    img[:] = (1 - up) * np.array([0.75, 0.82, 0.9]) + up * np.array([0.45, 0.6, 0.85])
    # Ground.
    ground = rays[:, 2] < 0
    t_ground = np.where(ground, config.mount_height / np.where(ground, -rays[:, 2], 1.0), np.inf)
    ground &= t_ground < RENDER_RANGE
    gx = t_ground[ground]
    gy = rays[ground, 1] * gx
    footprint = gx / config.fx  # lateral extent of a pixel on the ground [m]
    by = scene.boundary_y(gx)
    on_road = (gy <= by[0] + SHOULDER) & (gy >= by[-1] - SHOULDER)
    asphalt = np.array([0.33, 0.33, 0.35])
    grass = np.array([0.25, 0.42, 0.2])
    color = np.where(on_road[:, None], asphalt, grass)
    paint = lane_mark_coverage(scene, gx, gy, footprint)[:, None]
    color = (1 - paint) * color + paint * np.array([0.95, 0.95, 0.92])
    # Contact shadow under each vehicle (footprint enlarged by 0.3 m).
    if len(scene.boxes):
        b = scene.boxes
        dx = gx[:, None] - b[None, :, 0]
        dy = gy[:, None] - b[None, :, 1]
        c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
        lx = np.abs(c * dx + s * dy)
        ly = np.abs(-s * dx + c * dy)
        shadow = np.any((lx < b[:, 3] / 2 + 0.3) & (ly < b[:, 4] / 2 + 0.3), axis=1)
        color = np.where(shadow[:, None], color * 0.45, color)
    img[ground] = color
    # The wall on the inside of a curve (it occludes ground and sky behind it).
    t_wall = ray_wall_intersection(origin, rays, scene.wall)
    wall_hit = np.isfinite(t_wall) & (t_wall < t_ground)
    if np.any(wall_hit):
        wz = origin[2] + t_wall[wall_hit] * rays[wall_hit, 2]
        img[wall_hit] = np.array([0.55, 0.5, 0.45]) * (0.8 + 0.2 * (wz / WALL_HEIGHT))[:, None]
    t_ground = np.minimum(t_ground, t_wall)
    # Vehicles (they occlude ground, sky and the wall).
    t_box, index, axis = first_hits(origin, rays, scene.boxes, _camera_candidates(scene.boxes, config))
    hit = np.isfinite(t_box) & (t_box < t_ground)
    if np.any(hit):
        body = rng.uniform(0.1, 0.95, size=(len(scene.boxes), 3))
        shade = np.array([1.0, 0.75, 0.55])[axis[hit]]  # rear/front, side, roof
        img[hit] = body[index[hit]] * shade[:, None]
        # Dark windows band in the upper part of each box.
        hz = origin[2] + t_box[hit] * rays[hit, 2]
        zrel = (hz - (scene.boxes[index[hit], 2] - scene.boxes[index[hit], 5] / 2)) / scene.boxes[index[hit], 5]
        window = (zrel > 0.6) & (zrel < 0.95) & (axis[hit] != 2)
        img[np.flatnonzero(hit)[window]] = np.array([0.08, 0.1, 0.12])
    gain = 1.0 + rng.uniform(-config.brightness_jitter, config.brightness_jitter)
    img = img * gain + rng.normal(0.0, config.noise_std, size=img.shape)
    return np.clip(img, 0.0, 1.0).reshape(H, W, 3).transpose(2, 0, 1).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    """Rotating LIDAR (module docstring for the model)."""

    n_beams: int = 64
    """Number of lasers (elevations). [-]"""
    n_azimuth: int = 1024
    """Firings per revolution. [-]"""
    elevation_min: float = math.radians(-24.9)
    """Lowest beam elevation. [rad]"""
    elevation_max: float = math.radians(2.0)
    """Highest beam elevation. [rad]"""
    mount_height: float = 1.73
    """Sensor height above the ground (KITTI). [m]"""
    max_range: float = 100.0
    """Largest measured range. [m]"""
    range_noise_std: float = 0.02
    """Standard deviation of the range noise. [m]"""
    dropout: float = 0.05
    """Probability that a return is lost."""

    def __post_init__(self) -> None:
        if self.n_beams < 1 or self.n_azimuth < 1:
            raise ValueError("LidarConfig.n_beams and n_azimuth must be >= 1")
        if not self.elevation_min < self.elevation_max:
            raise ValueError("LidarConfig.elevation_min must be < elevation_max")
        if self.max_range <= 0 or self.range_noise_std < 0:
            raise ValueError("LidarConfig.max_range must be > 0 and range_noise_std >= 0")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError("LidarConfig.dropout must be in [0, 1)")

    def ray_directions(self) -> np.ndarray:
        """Unit ray directions (n_beams · n_azimuth, 3) in the ego frame."""
        elevation = np.linspace(self.elevation_min, self.elevation_max, self.n_beams)
        azimuth = np.arange(self.n_azimuth) * (2 * np.pi / self.n_azimuth)
        ee, aa = np.meshgrid(elevation, azimuth, indexing="ij")
        return np.stack([np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)], axis=-1).reshape(-1, 3)


def _lidar_candidates(boxes: np.ndarray, config: LidarConfig) -> list:
    """Per box, the ray indices whose azimuth column lies within the box's angular span (+1 column)."""
    step = 2 * np.pi / config.n_azimuth
    beams = np.arange(config.n_beams)[:, None] * config.n_azimuth
    out = []
    corners = box_corners_bev(boxes)
    for m in range(len(boxes)):
        centre = math.atan2(boxes[m, 1], boxes[m, 0])
        delta = np.angle(np.exp(1j * (np.arctan2(corners[m, :, 1], corners[m, :, 0]) - centre)))
        if np.hypot(boxes[m, 0], boxes[m, 1]) <= np.hypot(boxes[m, 3], boxes[m, 4]) / 2:
            cols = np.arange(config.n_azimuth)  # the sensor may be inside the footprint's circle
        else:
            c0 = int(np.floor((centre + delta.min()) / step)) - 1
            c1 = int(np.ceil((centre + delta.max()) / step)) + 1
            cols = np.arange(c0, c1 + 1) % config.n_azimuth
        out.append((beams + cols[None, :]).ravel())
    return out


def scan_lidar(scene: Scene, config: LidarConfig, rng: np.random.Generator, noiseless: bool = False) -> np.ndarray:
    """Point cloud float32 (P, 4) ``x, y, z, reflectance`` of one revolution (module docstring).

    ``noiseless=True`` disables range noise and dropout (used by the geometry tests).
    """
    dirs = config.ray_directions()
    origin = np.array([0.0, 0.0, config.mount_height])
    t_box, index, _ = first_hits(origin, dirs, scene.boxes, _lidar_candidates(scene.boxes, config))
    down = dirs[:, 2] < 0
    t_ground = np.where(down, config.mount_height / np.where(down, -dirs[:, 2], 1.0), np.inf)
    t_wall = ray_wall_intersection(origin, dirs, scene.wall)
    t = np.minimum(np.minimum(t_box, t_ground), t_wall)
    on_box = (t_box <= t_ground) & (t_box <= t_wall)
    on_wall = (t_wall < t_box) & (t_wall < t_ground)
    keep = t <= config.max_range
    if not noiseless:
        keep &= rng.random(len(t)) >= config.dropout
    t = t[keep]
    dirs_k = dirs[keep]
    on_box = on_box[keep]
    on_wall = on_wall[keep]
    index = index[keep]
    if not noiseless:
        t = t + rng.normal(0.0, config.range_noise_std, size=t.shape)
    points = origin[None] + t[:, None] * dirs_k
    refl = np.full(len(t), 0.1)
    if len(scene.boxes):
        box_refl = rng.uniform(0.3, 0.9, size=len(scene.boxes))
        refl = np.where(on_box, box_refl[np.maximum(index, 0)], refl)
    refl = np.where(on_wall, 0.25, refl)  # concrete
    ground_pts = ~on_box & ~on_wall
    if np.any(ground_pts):
        gp = points[ground_pts]
        paint = lane_mark_coverage(scene, gp[:, 0], gp[:, 1], np.full(len(gp), MARK_WIDTH)) > 0.5
        refl[ground_pts] = np.where(paint, 0.6, 0.1)
    if not noiseless:
        refl = np.clip(refl + rng.normal(0.0, 0.03, size=refl.shape), 0.0, 1.0)
    return np.concatenate([points, refl[:, None]], axis=1).astype(np.float32)


def points_in_boxes(points: np.ndarray, boxes: np.ndarray, margin: float = 0.05) -> np.ndarray:
    """Count of points (P, >=3) inside each box (M, 7), the box enlarged by ``margin`` [m]: (M,) int64."""
    if len(boxes) == 0:
        return np.zeros(0, np.int64)
    dx = points[:, None, 0] - boxes[None, :, 0]
    dy = points[:, None, 1] - boxes[None, :, 1]
    dz = points[:, None, 2] - boxes[None, :, 2]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    inside = (
        (np.abs(c * dx + s * dy) <= boxes[:, 3] / 2 + margin)
        & (np.abs(-s * dx + c * dy) <= boxes[:, 4] / 2 + margin)
        & (np.abs(dz) <= boxes[:, 5] / 2 + margin)
    )
    return inside.sum(axis=0).astype(np.int64)
