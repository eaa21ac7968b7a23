"""Known-free road per (CAV, lane): own line of sight, memory, and shared free-space reports over V2V.

What a CAV knows to be free of *stationary* obstacles (``docs/design.md`` "Unknown road is not free road"),
as a distance ``F[b, c, k]`` [m] ahead of its front bumper in every lane ``k``. Stationary obstacles do not
appear, so road once known to be free stays free; moving vehicles are the shield's real leaders.

* **Own sight.** Every ``sight_update_steps`` control steps the CAV measures its visible stretch per lane
  (:func:`cavshield.env.sensing.occlusion.lane_visibility`: range, inside-of-curve boundaries, the first
  vehicle ahead in that lane).
* **Memory.** Between measurements and afterwards the known-free end keeps its absolute position:
  ``F(t) = max(F(t - 1) - travel, fresh)``, with ``travel`` the CAV's arc travel over the step. So
  ``F(t + 1) >= F(t) - travel`` always: the premise of the visibility lemma (L13, ``proofs/README.md``).
* **Shared free space** (``share=True``; the ``--v2v on`` case). Every step each CAV broadcasts, per lane,
  the interval it knows to be free: ``[rear, front + F]`` in its own lane (its body covers the road under
  it) and ``[front, front + F]`` in the others, in absolute arc position, with the known obstacles it has
  detected. A CAV receives the messages of its immediate leaders in every lane that are CAVs within
  ``comm_range`` (centre arc distance), sent ``latency_steps`` ago; each link loses its packet with
  probability ``loss_prob``. A report's both ends move back by the position error bound (its end is then
  a lower bound, its start one the truth cannot precede by more) and it counts only
  when it is contiguous with what the receiver already knows (its start lies within the receiver's known-
  free stretch): then ``F = max(F, end - front)``. With ``hops = h`` a message carries the sender's
  knowledge after ``h - 1`` relays (``h = 1``: own sight and memory only), so a CAV can learn of road seen
  ``h`` CAVs ahead of it.
* **Obstacle knowledge** ``known[b, c, j]``: CAV ``c`` has detected obstacle slot ``j`` (its rear within a
  lane's geometric sight stretch while it is the first vehicle ahead there), or a received message
  carried it. ``own_known`` counts the own sensors only. Memory: once known, known.

All arrays are ``(B, C, K)`` / ``(B, C, N)``; no Python loop over vehicles (loops over the ``K`` lanes and
the ``hops`` levels only).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.env.sensing.occlusion import OcclusionConfig, lane_visibility, occluders


@dataclasses.dataclass(frozen=True)
class FreeSpaceConfig:
    """Own sight and free-space sharing (module docstring)."""

    share: bool = True
    """Broadcast and use free-space reports (``--v2v on``); False: own sensors and memory only."""
    hops: int = 2
    """Relays a report may take (1: the immediate CAV leaders' own sight only)."""
    comm_range: float = 200.0  # [m]
    """Largest centre arc distance from which a leader's report is received."""
    latency_steps: int = 1  # [steps]
    """Age of a report on reception, in control steps (>= 1: a step's broadcasts are read the next step)."""
    loss_prob: float = 0.0
    """Probability that one link's packet is lost at one step (independent Bernoulli draws)."""
    position_error: float = 0.0  # [m]
    """Bound on the sender's position error: every report is shrunk by it at both ends."""
    sight_update_steps: int = 5  # [steps]
    """Control steps between two own-sight measurements (memory covers the steps between: sound)."""

    def __post_init__(self) -> None:
        if not isinstance(self.share, bool):
            raise ValueError(f"FreeSpaceConfig.share must be a bool, got {self.share!r}")
        for name in ("hops", "sight_update_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"FreeSpaceConfig.{name} must be an int >= 1, got {value!r}")
        value = self.latency_steps
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"FreeSpaceConfig.latency_steps must be an int >= 1, got {value!r}")
        for name in ("comm_range", "position_error"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"FreeSpaceConfig.{name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(self.loss_prob, (int, float)) and 0.0 <= self.loss_prob <= 1.0):
            raise ValueError(f"FreeSpaceConfig.loss_prob must be in [0, 1], got {self.loss_prob!r}")


def _wrap(x: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Signed ring offset in ``[-L/2, L/2)``. [m]"""
    return np.mod(x + ring / 2, ring) - ring / 2


class KnownFreeRoad:
    """Per-step known-free distances of ``C`` CAVs (slots ``0 .. C-1``) in ``B`` episodes (module docstring).

    Call :meth:`reset` at episode start and :meth:`update` once per control step (before the shield).
    """

    def __init__(
        self,
        road: Any,
        batch_size: int,
        n_cav: int,
        config: FreeSpaceConfig = FreeSpaceConfig(),
        occlusion: OcclusionConfig = OcclusionConfig(),
        backend: str | None = None,
        seed: int = 0,
    ) -> None:
        if not isinstance(config, FreeSpaceConfig):
            raise ValueError(f"KnownFreeRoad: config must be a FreeSpaceConfig, got {type(config).__name__}")
        if batch_size < 1 or n_cav < 0:
            raise ValueError(f"KnownFreeRoad: batch_size must be >= 1 and n_cav >= 0, got {batch_size}, {n_cav}")
        self.road = road
        self.config = config
        self.occlusion = occlusion
        self.occ = occluders(road, occlusion)
        self.backend = backend
        self.batch_size, self.n_cav, self.n_lanes = int(batch_size), int(n_cav), int(road.n_lanes)
        self._rng = np.random.default_rng(seed)
        self._history: list[dict[str, np.ndarray]] = []
        self.reset()

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Forget the episodes ``rows`` (bool ``(B,)``; all when None)."""
        shape = (self.batch_size, self.n_cav, self.n_lanes)
        if rows is None or not hasattr(self, "free"):
            self.levels = [np.zeros(shape) for _ in range(self.config.hops)]
            self.free = self.levels[-1]
            self.known = None
            self.own_known = None
            self._front = None
            self._steps = np.zeros(self.batch_size, dtype=np.int64)
            self._history = []
            return
        rows = np.asarray(rows, dtype=bool)
        for level in self.levels:
            level[rows] = 0.0
        self.free[rows] = 0.0
        if self.known is not None:
            self.known[rows] = False
            self.own_known[rows] = False
        self._steps[rows] = 0
        for entry in self._history:  # no report crosses an episode boundary
            entry["sender_ok"][rows] = False

    def update(self, state: Any, neighbours: Any) -> np.ndarray:
        """Advance one control step; returns ``free`` ``(B, C, K)`` [m] (also kept as ``self.free``)."""
        b, c, k = self.batch_size, self.n_cav, self.n_lanes
        cfg = self.config
        ring = state.road_length[:, None]
        front = (state.s + state.length / 2)[:, :c]
        rear = (state.s - state.length / 2)[:, :c]
        cav = (state.valid & state.is_cav)[:, :c]
        n_slots = state.shape[1]
        if self.known is None or self.known.shape[-1] != n_slots:
            self.known = np.zeros((b, c, n_slots), dtype=bool)
            self.own_known = np.zeros((b, c, n_slots), dtype=bool)
        travel = np.zeros((b, c)) if self._front is None else np.maximum(_wrap(front - self._front, ring), 0.0)
        self._front = front.copy()
        fresh_rows = (self._steps % cfg.sight_update_steps) == 0
        self._steps += 1
        own = np.maximum(self.levels[0] - travel[..., None], 0.0)
        if np.any(fresh_rows):
            sight, stretch = lane_visibility(state, neighbours, c, self.occ, self.occlusion, self.backend)
            own = np.where(fresh_rows[:, None, None], np.maximum(own, stretch), own)
            # Detections: the first vehicle ahead in a lane, if its rear lies within the geometric sight.
            lead = neighbours.leader_index[:, :c]
            seen = (lead >= 0) & (neighbours.leader_gap[:, :c] <= sight) & fresh_rows[:, None, None]
            hit = np.zeros((b, c, n_slots + 1), dtype=bool)
            np.put_along_axis(hit, np.where(seen, lead, n_slots).reshape(b, c, k), True, axis=-1)
            obstacle = np.asarray(state.is_obstacle, dtype=bool)[:, None, :]
            self.own_known |= hit[..., :n_slots] & obstacle & cav[..., None]
        own = np.where(cav[..., None], own, 0.0)
        new_levels = [own]
        free = own
        if cfg.share:
            reports = self._reports(state, neighbours, ring, front, cav)
            for h in range(1, cfg.hops):
                new_levels.append(self._combine(np.maximum(self.levels[h] - travel[..., None], own), reports, h - 1))
            free = self._combine(np.maximum(self.free - travel[..., None], own), reports, cfg.hops - 1)
            if reports is not None:
                self.known |= reports["known"]
        self.known |= self.own_known
        self.known &= cav[..., None]
        self.levels = [np.where(cav[..., None], lv, 0.0) for lv in new_levels]
        self.free = np.where(cav[..., None], free, 0.0)
        self._history.append(
            {
                "front": front.copy(),
                "rear": rear.copy(),
                "lane": state.lane[:, :c].copy(),
                "sender_ok": cav.copy(),
                "ends": [front[..., None] + lv for lv in self.levels],
                "known": self.known.copy(),
            }
        )
        del self._history[: max(0, len(self._history) - (cfg.latency_steps + 1))]
        return self.free

    def _reports(self, state: Any, neighbours: Any, ring, front, cav) -> dict[str, Any] | None:
        """The messages received now: per receiver and sender lane ``m`` (its leader in lane m), the sender's
        broadcast of ``latency_steps`` ago, or None when nothing is held yet."""
        cfg = self.config
        if len(self._history) < cfg.latency_steps:
            return None
        sent = self._history[-cfg.latency_steps]  # broadcast latency_steps ago
        b, c, k = self.batch_size, self.n_cav, self.n_lanes
        lead = neighbours.leader_index[:, :c]  # (B, C, K): the sender of each lane
        ok = (lead >= 0) & (lead < c) & cav[..., None]
        j = np.clip(lead, 0, max(c - 1, 0))
        take = lambda a: np.take_along_axis(a, j.reshape(b, -1), 1).reshape(b, c, k)  # noqa: E731
        ok &= take(sent["sender_ok"]) & take(cav)
        centre = state.s[:, :c]
        dist = np.abs(_wrap(take(centre) - centre[..., None], ring[..., None]))
        ok &= dist <= cfg.comm_range
        if cfg.loss_prob > 0:
            ok &= self._rng.random(ok.shape) >= cfg.loss_prob
        ends = []
        for level in sent["ends"][: cfg.hops]:
            # level: (B, C, K) absolute ends per sender and lane -> (B, C, K_sender, K_lane)
            e = np.take_along_axis(level, j.reshape(b, -1)[..., None], 1).reshape(b, c, k, k)
            ends.append(e - cfg.position_error)
        s_front = take(sent["front"])[..., None]
        s_rear = take(sent["rear"])[..., None]
        s_lane = take(sent["lane"])[..., None]
        start = np.where(np.arange(k) == s_lane, s_rear, s_front) - cfg.position_error
        known = np.take_along_axis(sent["known"], j.reshape(b, -1)[..., None], 1).reshape(b, c, k, -1)
        known = np.any(known & ok[..., None], axis=2)
        return {"ok": ok, "start": start, "ends": ends, "known": known, "ring": ring, "front": front}

    def _combine(self, base: np.ndarray, reports: dict[str, Any] | None, level: int) -> np.ndarray:
        """Extend ``base`` (B, C, K) by the contiguous reports of ``level`` (two passes over the senders)."""
        if reports is None:
            return base
        ring, front = reports["ring"], reports["front"]
        ok = reports["ok"][..., None]  # (B, C, K_sender, 1)
        r3 = ring[..., None, None]
        start = _wrap(reports["start"] - front[..., None, None], r3)
        end = _wrap(reports["ends"][level] - front[..., None, None], r3)
        free = base.copy()
        for _ in range(2):
            for m in range(self.n_lanes):
                usable = ok[:, :, m] & (start[:, :, m] <= free) & (end[:, :, m] > free)
                free = np.where(usable, end[:, :, m], free)
        return free

    def obstacle_ahead(self, state: Any, neighbours: Any) -> np.ndarray:
        """bool ``(B, C)``: the CAV's immediate leader in its own lane is an obstacle it knows of (own sight, or
        with sharing received reports): the ``known`` of :func:`cavshield.env.scenarios.obstacles.forced_merge`."""
        c = self.n_cav
        if self.known is None:
            return np.zeros((state.shape[0], c), dtype=bool)
        lead = np.take_along_axis(neighbours.leader_index[:, :c], state.lane[:, :c, None], -1)[..., 0]
        known = np.concatenate([self.known, np.zeros(self.known.shape[:2] + (1,), bool)], -1)
        return np.take_along_axis(known, np.where(lead >= 0, lead, known.shape[-1] - 1)[..., None], -1)[..., 0]

    def role_distances(self, state: Any) -> np.ndarray:
        """``(B, N, 3)`` [m] known-free distance in the (source, left, right) lane of every slot; +inf for
        slots that are not tracked CAVs (non-CAVs, slots >= C) and for lanes that do not exist (Φ refuses
        those by rule 3)."""
        b, n = state.shape
        c, k = self.n_cav, self.n_lanes
        out = np.full((b, n, 3), np.inf)
        lane = state.lane[:, :c, None] + np.array([0, -1, 1])
        exists = (lane >= 0) & (lane < k)
        vals = np.take_along_axis(self.free, np.clip(lane, 0, k - 1), -1)
        cav = (state.valid & state.is_cav)[:, :c, None]
        out[:, :c] = np.where(exists & cav, vals, np.inf)
        return out
