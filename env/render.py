"""Top-down rendering of a ring road and its traffic into ``(H, W, 3)`` uint8 frames (numpy only), and videos.

Views (:class:`TopDownRenderer`, chosen from the road):

* ``"folded"`` — a straight ring (no curved sections) is the strip ``x = s``; it is cut into rows of
  ``row_length`` metres drawn one under the other, like lines of text: pixel
  ``x = (s mod row_length) · scale``, ``y = row · row_pitch + (d + w/2) · scale`` with
  ``row = floor(s / row_length)``; every vehicle points right (heading 0);
* ``"cartesian"`` — a road with curves (:meth:`cavshield.env.road.RingRoad.stadium`) is drawn in the plane
  through :meth:`cavshield.env.road.RingRoad.to_cartesian`, fitted into the frame with a margin, ``y`` up.

What a frame shows (:meth:`TopDownRenderer.render`):

* the road surface sampled on a grid of ``(s, d)`` points (spacing half a pixel) and splatted into the
  image once per renderer (cached), lane markings dashed between lanes and solid at the edges, and
  closed-lane stretches ``(lane, s_start, s_end)`` hatched red and white;
* every valid vehicle as a rotated box of its length × width, filled by kind — :data:`CAV_COLOUR`,
  :data:`HDV_COLOUR`, :data:`OBSTACLE_COLOUR` — and outlined where the shield acted: :data:`ES_COLOUR`
  for an emergency stop, :data:`OVERRIDE_COLOUR` where Φ replaced the proposal, :data:`HIGHLIGHT_COLOUR`
  for highlighted slots (e.g. the learning agent);
* optionally the V2V links (a CAV receives the broadcasts of its immediate CAV leaders in its own and the
  neighbouring lanes within ``comm_range``, DESIGN.md) as lines, the shared detections (a dot on every
  vehicle that some CAV senses: the nearest vehicle ahead and behind in each lane within
  ``sensor_range``) and the occluded road (lane stretches that no CAV sees, darkened).

Rasterisation is vectorised over vehicles: each box is tested on a square patch of pixels around its
centre, all patches at once, then scattered into the frame. :func:`frame_rate` measures frames per
second on the default freeway scene (``python -m cavshield.env.render`` prints it).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cavshield.env.road import RingRoad
from cavshield.shield.files import require_parent_folder

#: Fill colours by vehicle kind (RGB).
CAV_COLOUR = (40, 110, 230)
HDV_COLOUR = (235, 190, 40)
OBSTACLE_COLOUR = (120, 60, 160)
#: Outline colours: emergency stop, shield override, highlighted slot (RGB).
ES_COLOUR = (230, 30, 30)
OVERRIDE_COLOUR = (255, 140, 0)
HIGHLIGHT_COLOUR = (255, 255, 255)
#: Road and overlay colours (RGB).
BACKGROUND_COLOUR = (96, 140, 96)
ASPHALT_COLOUR = (70, 70, 70)
OCCLUDED_COLOUR = (38, 38, 38)
MARKING_COLOUR = (225, 225, 225)
CLOSED_COLOUR = (200, 40, 40)
LINK_COLOUR = (0, 230, 230)
DETECTION_COLOUR = (0, 235, 0)
#: Lane-marking dash and period along the road. [m]
DASH_LENGTH = 3.0
DASH_PERIOD = 9.0
#: Width of a lane marking and of a vehicle outline. [px]
MARKING_WIDTH_PX = 1.0
OUTLINE_PX = 1.5
#: Hatch period of a closed lane. [px]
HATCH_PERIOD_PX = 6


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Frame geometry."""

    width: int = 1024  # [px]
    """Frame width (a multiple of 16 keeps video encoders from rescaling)."""
    height: int = 768  # [px]
    """Largest frame height of the cartesian view (fitted to the road; the folded view derives its own)."""
    row_length: float = 256.0  # [m]
    """Road length per row of the folded view."""
    row_gap: float = 4.0  # [m]
    """Space between two rows of the folded view."""
    margin: float = 8.0  # [m]
    """Margin around the road in the cartesian view."""

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 16 <= value <= 8192:
                raise ValueError(f"RenderConfig.{name} must be an int in [16, 8192], got {value!r}")
        for name in ("row_length", "row_gap", "margin"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"RenderConfig.{name} must be a finite number >= 0, got {value!r}")
        if self.row_length <= 0:
            raise ValueError(f"RenderConfig.row_length must be > 0, got {self.row_length!r}")


def _round16(value: float) -> int:
    return int(16 * math.ceil(value / 16))


class TopDownRenderer:
    """Draws one episode of a :class:`cavshield.env.state.TrafficState` on ``road`` (module docstring)."""

    def __init__(self, road: RingRoad, config: RenderConfig = RenderConfig()) -> None:
        if not isinstance(road, RingRoad):
            raise ValueError(f"TopDownRenderer.road must be a RingRoad, got {type(road).__name__}")
        if not isinstance(config, RenderConfig):
            raise ValueError("TopDownRenderer.config must be a RenderConfig")
        self.road = road
        self.config = config
        w = road.lane_width
        self._d_lo, self._d_hi = -w / 2, (road.n_lanes - 0.5) * w
        if road.curves:
            self.view = "cartesian"
            s = np.linspace(0.0, road.length, 2049)
            xs, ys = [], []
            for d in (self._d_lo, self._d_hi):
                x, y, _ = road.to_cartesian(s, np.full_like(s, d))
                xs.append(x)
                ys.append(y)
            x, y = np.concatenate(xs), np.concatenate(ys)
            self._x0, self._y1 = x.min() - config.margin, y.max() + config.margin
            span_x = x.max() - x.min() + 2 * config.margin
            span_y = y.max() - y.min() + 2 * config.margin
            self.scale = min(config.width / span_x, config.height / span_y)  # [px/m]
            self.width, self.height = config.width, min(config.height, _round16(span_y * self.scale))
        else:
            self.view = "folded"
            self.scale = config.width / config.row_length
            self.rows = int(math.ceil(road.length / config.row_length - 1e-9))
            self.row_pitch = (road.n_lanes * w + config.row_gap) * self.scale  # [px]
            self.width, self.height = config.width, _round16(self.rows * self.row_pitch)
        self._build_road()

    # ----- projection --------------------------------------------------------------------------------
    def project(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x [px], y [px], heading [rad, image frame: clockwise from +x])`` of road points ``(s, d)`` [m]."""
        s = np.mod(np.asarray(s, dtype=np.float64), self.road.length)
        d = np.asarray(d, dtype=np.float64)
        if self.view == "folded":
            row = np.floor(s / self.config.row_length)
            x = (s - row * self.config.row_length) * self.scale
            y = row * self.row_pitch + (d - self._d_lo) * self.scale
            return x, y, np.zeros(np.broadcast(s, d).shape)
        x, y, theta = self.road.to_cartesian(s, d)
        return (x - self._x0) * self.scale, (self._y1 - y) * self.scale, -theta

    def _splat(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Flat pixel index of each point, -1 outside the frame."""
        xi, yi = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
        inside = (xi >= 0) & (xi < self.width) & (yi >= 0) & (yi < self.height)
        return np.where(inside, yi * self.width + xi, -1)

    def _build_road(self) -> None:
        """Sample the surface once: pixel, lane and arc position of every sample; the base frame."""
        step = 0.5 / self.scale  # [m] half a pixel
        s = np.arange(0.0, self.road.length, step)
        d = np.arange(self._d_lo, self._d_hi, step)
        ss, dd = np.meshgrid(s, d, indexing="ij")
        pix = self._splat(*self.project(ss.ravel(), dd.ravel())[:2])
        keep = pix >= 0
        self._pix = pix[keep]
        self._s = ss.ravel()[keep]
        self._d = dd.ravel()[keep]
        w = self.road.lane_width
        self._lane = np.clip(np.floor((self._d - self._d_lo) / w), 0, self.road.n_lanes - 1).astype(np.int64)
        frame = np.empty((self.height * self.width, 3), dtype=np.uint8)
        frame[:] = BACKGROUND_COLOUR
        frame[self._pix] = ASPHALT_COLOUR
        # Markings: offset from the nearest lane boundary below half a marking width.
        rel = (self._d - self._d_lo) / w
        boundary_distance = np.abs(rel - np.round(rel)) * w * self.scale  # [px]
        edge = (np.round(rel) == 0) | (np.round(rel) == self.road.n_lanes)
        dashed = np.mod(self._s, DASH_PERIOD) < DASH_LENGTH
        marking = (boundary_distance < MARKING_WIDTH_PX / 2) & (edge | dashed)
        self._marking = marking
        frame[self._pix[marking]] = MARKING_COLOUR
        self._base = frame

    # ----- frame -------------------------------------------------------------------------------------
    def render(
        self,
        state: Any,
        episode: int = 0,
        *,
        emergency: np.ndarray | None = None,
        override: np.ndarray | None = None,
        highlight: Sequence[int] = (),
        obstacle: np.ndarray | None = None,
        closed_lanes: Sequence[tuple[int, float, float]] = (),
        neighbours: Any = None,
        links: bool = False,
        detections: bool = False,
        occlusion: bool = False,
        comm_range: float = 200.0,
        sensor_range: float = 100.0,
    ) -> np.ndarray:
        """One frame ``(H, W, 3)`` uint8 of episode ``episode`` of ``state``.

        Args:
            state: :class:`cavshield.env.state.TrafficState` (``(B, N)`` arrays).
            episode: batch row to draw.
            emergency, override: bool ``(C,)`` or ``(N,)`` per slot (CAV slots first): ES / Φ changed the proposal.
            highlight: slots outlined in :data:`HIGHLIGHT_COLOUR`.
            obstacle: bool ``(N,)``: slots drawn as obstacles (default none).
            closed_lanes: ``(lane, s_start [m], s_end [m])`` stretches drawn closed.
            neighbours: :class:`cavshield.env.neighbours.Neighbours` of ``state`` (computed when needed and None).
            links, detections, occlusion: draw V2V links, shared detections, occluded road.
            comm_range: V2V range for the links. [m]
            sensor_range: own-sensor range for detections and occlusion. [m]
        """
        n_slots = state.s.shape[1]
        if not 0 <= episode < state.s.shape[0]:
            raise ValueError(f"render: episode must be in [0, {state.s.shape[0]}), got {episode!r}")
        row = {name: np.asarray(getattr(state, name))[episode] for name in ("s", "d", "length", "width", "is_cav")}
        valid = np.asarray(state.valid)[episode]
        frame = self._base.copy()
        need_table = links or detections or occlusion
        if need_table and neighbours is None:
            from cavshield.env.neighbours import find_neighbours

            neighbours = find_neighbours(state, self.road.n_lanes)
        seen = None
        if detections or occlusion:
            seen, cover = self._visibility(state, neighbours, episode, sensor_range)
            if occlusion:
                dark = ~cover[self._lane, np.clip((self._s / self._bin).astype(np.int64), 0, cover.shape[1] - 1)]
                dark &= ~self._marking
                frame[self._pix[dark]] = OCCLUDED_COLOUR
        if closed_lanes:
            self._draw_closed(frame, closed_lanes)
        x, y, heading = self.project(row["s"], row["d"])
        if links:
            self._draw_links(frame, state, neighbours, episode, x, y, comm_range)
        fill = np.where(row["is_cav"][:, None], CAV_COLOUR, HDV_COLOUR).astype(np.uint8)
        if obstacle is not None:
            fill = np.where(_per_slot(obstacle, n_slots, "obstacle")[:, None], OBSTACLE_COLOUR, fill).astype(np.uint8)
        outline = np.zeros((n_slots, 3), dtype=np.uint8)
        has_outline = np.zeros(n_slots, dtype=bool)
        for mask, colour in (
            (override, OVERRIDE_COLOUR),
            (emergency, ES_COLOUR),
        ):
            if mask is not None:
                m = _per_slot(mask, n_slots, "emergency/override")
                outline[m] = colour
                has_outline |= m
        if len(highlight):
            h = np.zeros(n_slots, dtype=bool)
            h[np.asarray(highlight, dtype=np.int64)] = True
            outline[h & ~has_outline] = HIGHLIGHT_COLOUR
            has_outline |= h
        self._draw_boxes(frame, x, y, heading, row["length"], row["width"], valid, fill, outline, has_outline)
        if detections and seen is not None:
            dot = seen & valid
            r = max(1.0, 0.5 * self.scale)
            self._draw_points(frame, x[dot], y[dot], r, DETECTION_COLOUR)
        return frame.reshape(self.height, self.width, 3)

    def _draw_boxes(self, frame, x, y, heading, length, width, valid, fill, outline, has_outline) -> None:
        """Rotated boxes, all vehicles at once on square patches around their centres."""
        hl = length * self.scale / 2
        hw = width * self.scale / 2
        sel = valid & np.isfinite(x) & np.isfinite(y)
        if not sel.any():
            return
        radius = int(math.ceil(float(np.max(np.hypot(hl[sel], hw[sel]))))) + 1
        offsets = np.arange(-radius, radius + 1)
        cx, cy = np.floor(x[sel]).astype(np.int64), np.floor(y[sel]).astype(np.int64)
        px = cx[:, None, None] + offsets[None, None, :]
        py = cy[:, None, None] + offsets[None, :, None]
        rx = px + 0.5 - x[sel][:, None, None]
        ry = py + 0.5 - y[sel][:, None, None]
        c, s = np.cos(heading[sel])[:, None, None], np.sin(heading[sel])[:, None, None]
        u = rx * c + ry * s
        v = -rx * s + ry * c
        a, b = hl[sel][:, None, None], hw[sel][:, None, None]
        inside = (np.abs(u) <= a) & (np.abs(v) <= b)
        border = (
            inside & ((np.abs(u) > a - OUTLINE_PX) | (np.abs(v) > b - OUTLINE_PX)) & has_outline[sel][:, None, None]
        )
        on_frame = (px >= 0) & (px < self.width) & (py >= 0) & (py < self.height)
        flat = py * self.width + px
        colour = np.where(border[..., None], outline[sel][:, None, None, :], fill[sel][:, None, None, :])
        draw = inside & on_frame
        frame[flat[draw]] = colour[draw]

    def _draw_points(self, frame, x, y, radius, colour) -> None:
        r = int(math.ceil(radius))
        offsets = np.arange(-r, r + 1)
        px = np.floor(x)[:, None, None].astype(np.int64) + offsets[None, None, :]
        py = np.floor(y)[:, None, None].astype(np.int64) + offsets[None, :, None]
        disc = (px + 0.5 - x[:, None, None]) ** 2 + (py + 0.5 - y[:, None, None]) ** 2 <= radius * radius
        disc &= (px >= 0) & (px < self.width) & (py >= 0) & (py < self.height)
        frame[(py * self.width + px)[disc]] = colour

    def _draw_segments(self, frame, x0, y0, x1, y1, colour) -> None:
        """Straight lines from ``(x0, y0)`` to ``(x1, y1)`` [px], sampled at half-pixel steps."""
        if len(x0) == 0:
            return
        n = int(math.ceil(float(np.max(np.hypot(x1 - x0, y1 - y0))) * 2)) + 2
        t = np.linspace(0.0, 1.0, n)[None, :]
        pix = self._splat(x0[:, None] + t * (x1 - x0)[:, None], y0[:, None] + t * (y1 - y0)[:, None]).ravel()
        frame[pix[pix >= 0]] = colour

    def _draw_links(self, frame, state, neighbours, episode, x, y, comm_range) -> None:
        """V2V links: each CAV to its CAV leaders in its own and the neighbouring lanes within ``comm_range``."""
        is_cav = np.asarray(state.is_cav)[episode] & np.asarray(state.valid)[episode]
        lane = np.asarray(state.lane)[episode]
        leader = neighbours.leader_index[episode]  # (N, K)
        gap = neighbours.leader_gap[episode]
        k = self.road.n_lanes
        lanes = lane[:, None] + np.array([-1, 0, 1])[None, :]
        ok = (lanes >= 0) & (lanes < k)
        lanes = np.clip(lanes, 0, k - 1)
        sender = np.take_along_axis(leader, lanes, 1)
        dist = np.take_along_axis(gap, lanes, 1)
        sender_cav = np.where(sender >= 0, is_cav[np.maximum(sender, 0)], False)
        link = ok & sender_cav & is_cav[:, None] & (dist <= comm_range)
        recv, col = np.nonzero(link)
        send = sender[recv, col]
        if self.view == "folded":  # a link that crosses a row boundary (or the seam) is not drawn
            short = np.abs(y[send] - y[recv]) < self.row_pitch / 2
        else:
            short = np.ones(len(send), dtype=bool)
        self._draw_segments(frame, x[recv][short], y[recv][short], x[send][short], y[send][short], LINK_COLOUR)

    def _visibility(self, state, neighbours, episode, sensor_range):
        """Vehicles some CAV senses ``(N,)`` and lane coverage ``(K, bins)`` of the CAVs' sensing."""
        valid = np.asarray(state.valid)[episode]
        is_cav = np.asarray(state.is_cav)[episode] & valid
        s = np.asarray(state.s)[episode]
        lead, foll = neighbours.leader_index[episode], neighbours.follower_index[episode]
        lead_gap, foll_gap = neighbours.leader_gap[episode], neighbours.follower_gap[episode]
        seen = np.zeros(len(s), dtype=bool)
        for index, gap in ((lead, lead_gap), (foll, foll_gap)):  # two roles, vectorised over CAVs × lanes
            hit = is_cav[:, None] & (index >= 0) & (gap <= sensor_range)
            seen[index[hit]] = True
        # Coverage of lane k by CAV i: from its follower (or sensor range) behind to its leader ahead.
        self._bin = max(0.5, 1.0 / self.scale)  # [m]
        n_bins = int(math.ceil(self.road.length / self._bin))
        ahead = np.minimum(np.where(np.isfinite(lead_gap), lead_gap, np.inf), sensor_range)
        behind = np.minimum(np.where(np.isfinite(foll_gap), foll_gap, np.inf), sensor_range)
        cav_rows = np.nonzero(is_cav)[0]
        lo = (s[cav_rows, None] - behind[cav_rows]) / self._bin
        hi = (s[cav_rows, None] + ahead[cav_rows]) / self._bin
        k = self.road.n_lanes
        diff = np.zeros((k, 2 * n_bins + 2))
        lanes = np.broadcast_to(np.arange(k)[None, :], lo.shape)
        lo_i = np.floor(lo).astype(np.int64) + n_bins  # shift so that negative starts (before the seam) index
        hi_i = np.ceil(hi).astype(np.int64) + n_bins
        lo_i, hi_i = np.clip(lo_i, 0, 2 * n_bins + 1), np.clip(hi_i, 0, 2 * n_bins + 1)
        np.add.at(diff, (lanes.ravel(), lo_i.ravel()), 1.0)
        np.add.at(diff, (lanes.ravel(), hi_i.ravel()), -1.0)
        covered = np.cumsum(diff, axis=1)[:, :-1] > 0
        unrolled = covered.reshape(k, -1)
        cover = np.zeros((k, n_bins), dtype=bool)
        for part in range(0, unrolled.shape[1], n_bins):  # fold the unrolled ring (<= 3 periods)
            chunk = unrolled[:, part : part + n_bins]
            cover[:, : chunk.shape[1]] |= chunk
        return seen, cover

    def _draw_closed(self, frame, closed_lanes) -> None:
        for index, item in enumerate(closed_lanes):
            try:
                lane, start, end = int(item[0]), float(item[1]), float(item[2])
            except (TypeError, ValueError, IndexError) as error:
                raise ValueError(
                    f"render: closed_lanes[{index}] must be (lane, s_start, s_end), got {item!r}"
                ) from error
            if not 0 <= lane < self.road.n_lanes:
                raise ValueError(f"render: closed_lanes[{index}] lane {lane} outside [0, {self.road.n_lanes})")
            s_rel = np.mod(self._s - start, self.road.length)
            inside = (self._lane == lane) & (s_rel <= np.mod(end - start, self.road.length)) & ~self._marking
            pix = self._pix[inside]
            stripe = ((pix % self.width + pix // self.width) // (HATCH_PERIOD_PX // 2)) % 2 == 0
            frame[pix[stripe]] = CLOSED_COLOUR
            frame[pix[~stripe]] = MARKING_COLOUR


def _per_slot(mask: Any, n_slots: int, name: str) -> np.ndarray:
    """A per-slot bool ``(N,)`` from a ``(C,)`` (CAV slots first) or ``(N,)`` mask."""
    mask = np.asarray(mask, dtype=bool).reshape(-1)
    if mask.size > n_slots:
        raise ValueError(f"render: {name} has {mask.size} entries for {n_slots} vehicle slots")
    out = np.zeros(n_slots, dtype=bool)
    out[: mask.size] = mask
    return out


@functools.lru_cache(maxsize=8)
def renderer_for(road: RingRoad, config: RenderConfig = RenderConfig()) -> TopDownRenderer:
    """A cached :class:`TopDownRenderer` per (road, config): the road surface is sampled once."""
    return TopDownRenderer(road, config)


def render_core(
    core: Any,
    episode: int = 0,
    last_info: dict | None = None,
    highlight: Sequence[int] = (),
    config: RenderConfig = RenderConfig(),
    **options: Any,
) -> np.ndarray:
    """Frame of episode ``episode`` of a :class:`cavshield.env.agents.batched.BatchedEnv` (after ``reset``).

    ``last_info``: the ``info`` of the core's latest ``step`` (marks ES and shield overrides of that
    period); ``options`` go to :meth:`TopDownRenderer.render` (links, detections, occlusion, ...).
    """
    road = core.layer.road if core.layer.road is not None else core.freeway.road
    renderer = renderer_for(road, config)
    emergency = override = None
    if last_info is not None:
        emergency = np.asarray(last_info["emergency"])[episode]
        override = np.asarray(last_info["shield_changed"])[episode]
    options.setdefault("comm_range", core.observation_config.v2v.comm_range)
    options.setdefault("sensor_range", core.observation_config.sensors.sensor_range)
    return renderer.render(
        core.state,
        episode,
        emergency=emergency,
        override=override,
        highlight=highlight,
        neighbours=core.neighbours,
        **options,
    )


class VideoWriter:
    """Frames to a GIF (pillow) or MP4 (ffmpeg) through imageio, streamed frame by frame.

    Raises ``ValueError`` for another suffix or a missing parent folder (naming ``flag``), before any
    simulation runs; the file is written where asked, with the process's umask.
    """

    SUFFIXES = (".gif", ".mp4")

    def __init__(self, path: str | Path, fps: float = 10.0, flag: str = "--video") -> None:
        path = Path(path)
        if path.suffix.lower() not in self.SUFFIXES:
            raise ValueError(f"{flag} must end in .gif or .mp4, got {str(path)!r}")
        require_parent_folder(path, flag)
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"{flag}: fps must be > 0, got {fps!r}")
        self.path, self.fps, self.flag = path, float(fps), flag
        self._writer = None
        self.frames = 0

    def append(self, frame: np.ndarray) -> None:
        """Add one ``(H, W, 3)`` uint8 frame."""
        import imageio.v2 as imageio

        if self._writer is None:
            if self.path.suffix.lower() == ".gif":
                self._writer = imageio.get_writer(self.path, mode="I", duration=1000.0 / self.fps, loop=0)
            else:
                self._writer = imageio.get_writer(self.path, fps=self.fps, macro_block_size=16)
        self._writer.append_data(np.asarray(frame, dtype=np.uint8))
        self.frames += 1

    def close(self) -> None:
        """Finish the file."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def frame_rate(frames: int = 50, seed: int = 0, **options: Any) -> float:
    """Frames per second [1/s] of :func:`render_core` on the default freeway (30 vehicles, 1000 m), one core."""
    from cavshield.env.agents.batched import BatchedEnv

    env = BatchedEnv(seed=seed)
    env.reset()
    render_core(env, **options)  # builds and caches the road surface
    start = time.perf_counter()
    for _ in range(frames):
        render_core(env, **options)
    return frames / (time.perf_counter() - start)


def main() -> None:
    """Print the rendering frame rate (plain, and with every overlay)."""
    plain = frame_rate()
    full = frame_rate(links=True, detections=True, occlusion=True)
    print(f"render: {plain:.1f} frames/s (vehicles), {full:.1f} frames/s (+ V2V links, detections, occlusion)")


if __name__ == "__main__":
    main()
