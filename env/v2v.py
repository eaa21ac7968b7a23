"""V2V layer: every CAV broadcasts every step; a CAV receives its immediate CAV leaders' broadcasts.

Semantics (DESIGN.md "Shared information (V2V)"; Han et al., AAAI-23, Sec. "Information sharing"):

* **Broadcast.** At every V2V step ``t`` every CAV ``j`` broadcasts one message: its state (``s``,
  ``d``, speed, acceleration, lane, target lane, lane-change time), its behaviour action (the executed
  ``state.behaviour``: the *shared action*) and its processed vision, i.e. its :class:`Detections` as
  produced by a :class:`FeatureSource` (default :class:`OracleFeatures`: ground truth + bounded noise;
  the perception issue plugs a learned source into the same protocol). Messages are packed into one
  float32 row (layout :data:`MESSAGE_FIELDS`, then :data:`VISION_FIELDS` x ``N_SLOTS``, field-major) and kept in a ring
  buffer of the last ``max_age_steps + 1`` steps.
* **Who receives what.** Receiver ``i`` (a CAV) has three sender slots, (own, left, right) lane: its
  immediate leader in its own lane and in each neighbouring lane (``neighbours.leader_index``; the same
  candidates as the sensors' ahead slots), when that leader is a CAV and its centre is within
  ``comm_range`` of ``i``'s centre (Euclidean).
* **Latency.** A message received at step ``t`` was sent at ``t - latency_steps`` by the vehicle that is
  the slot's sender at ``t``; nothing is received before the sender's first broadcast of the episode.
* **Packet loss.** Each (receiver, slot) link loses its packet at each step with probability
  ``loss_prob`` (independent Bernoulli draws from the env's ``numpy.random.Generator``). On loss the slot
  keeps the last message it received *from the same sender*, and that message's age grows by one; if
  the sender changed (or vanished, or left the range) the slot is empty.
* **Age.** ``age = t - t_sent`` in V2V steps (``latency_steps`` for a fresh message). A message older
  than ``max_age_steps`` is dropped. The age is part of the output (and of the observation).

The V2V step is the control step by default (period ε = 0.1 s, i.e. 10 Hz, the DSRC basic-safety-message
rate) when driven by :class:`env.batched.BatchedEnv`; ``period_steps`` makes it coarser. Everything is arrays: ``(B, C, 3)`` links, ``(R, B, C, M)``
ring; no Python loop over vehicles. Cost per step: one packed write of ``(B, C, M)`` and the ``(B, C, 3)``
link update; the ``(B, C, 3, M)`` gather happens only in :meth:`V2VChannel.received` (once per decision).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional, Protocol

import numpy as np

from env.sensors import N_SLOTS, Detections, SensorConfig, apply_range, perturb
from env.state import TrafficState

#: Number of sender slots per receiver: immediate leader in the (own, left, right) lane.
N_SENDERS = 3
#: Sender slot names, in order (same lane order as the sensors' ahead slots 0, 1, 2).
SENDER_NAMES = ("own", "left", "right")

#: Columns of the state part of a message, in order.
MESSAGE_FIELDS = ("s", "d", "speed", "accel", "lane", "target_lane", "lane_change_elapsed", "behaviour")
#: Columns of one shared detection, in order (``N_SLOTS`` of them follow the state part).
VISION_FIELDS = ("present", "lane", "distance", "alpha", "rotation", "rel_speed", "gap", "arc_offset")
#: Width of one packed message.
MESSAGE_SIZE = len(MESSAGE_FIELDS) + N_SLOTS * len(VISION_FIELDS)


@dataclasses.dataclass(frozen=True)
class V2VConfig:
    """Channel model of the V2V layer."""

    comm_range: float = 200.0  # [m]
    """Largest centre-to-centre distance at which a leader's broadcast is received."""
    latency_steps: int = 1  # [steps]
    """Delay between broadcast and reception, in V2V steps (control steps of 0.1 s in BatchedEnv)."""
    loss_prob: float = 0.0
    """Probability that one packet on one link is lost (Bernoulli, independent per link and step)."""
    max_age_steps: int = 10  # [steps]
    """Messages older than this are discarded (must be >= latency_steps)."""
    enabled: bool = True
    """False disables all reception (the "no sharing" ablation); observations keep their size."""
    period_steps: int = 1  # [control steps]
    """Control steps per V2V step in :class:`env.batched.BatchedEnv` (1: broadcast every 0.1 s, the
    DSRC rate; the decision period's step count: sense and broadcast once per decision, ~10x cheaper).
    Latency and ages count V2V steps."""

    def __post_init__(self) -> None:
        if isinstance(self.comm_range, bool) or not isinstance(self.comm_range, (int, float)) \
                or not math.isfinite(self.comm_range) or self.comm_range <= 0:
            raise ValueError(f"V2VConfig.comm_range must be a finite number > 0, got {self.comm_range!r}")
        if isinstance(self.period_steps, bool) or not isinstance(self.period_steps, (int, np.integer)) \
                or self.period_steps < 1:
            raise ValueError(f"V2VConfig.period_steps must be an int >= 1, got {self.period_steps!r}")
        for name in ("latency_steps", "max_age_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"V2VConfig.{name} must be an int >= 0, got {value!r}")
        if self.max_age_steps < self.latency_steps:
            raise ValueError(f"V2VConfig.max_age_steps ({self.max_age_steps}) must be >= latency_steps "
                             f"({self.latency_steps})")
        if isinstance(self.loss_prob, bool) or not isinstance(self.loss_prob, (int, float)) \
                or not 0.0 <= self.loss_prob <= 1.0:
            raise ValueError(f"V2VConfig.loss_prob must be in [0, 1], got {self.loss_prob!r}")
        if not isinstance(self.enabled, bool):
            raise ValueError(f"V2VConfig.enabled must be a bool, got {self.enabled!r}")


class FeatureSource(Protocol):
    """Produces every CAV's processed vision (its detections), shared over V2V and used by itself."""

    def __call__(self, state: TrafficState, geometry: Detections,
                 rng: np.random.Generator) -> Detections:
        """Detections of the ``E`` egos of ``geometry``.

        Args:
            state: ground-truth state ``(B, N)``.
            geometry: :func:`env.sensors.detections_from_neighbours` (exact, unranged candidates of the
                occlusion rule) for the egos.
            rng: the env's generator (the only source of randomness).

        Returns:
            :class:`env.sensors.Detections` of the same shape, with honest error bounds.
        """
        ...


@dataclasses.dataclass(frozen=True)
class OracleFeatures:
    """Ground-truth features within the sensor range plus the bounded noise of ``sensors`` (default)."""

    sensors: SensorConfig = SensorConfig()
    """Range and noise model."""

    def __call__(self, state: TrafficState, geometry: Detections,
                 rng: np.random.Generator) -> Detections:
        """Range-limit ``geometry`` and add the configured noise."""
        return perturb(apply_range(geometry, self.sensors.sensor_range), self.sensors, rng)


@dataclasses.dataclass(frozen=True)
class SharedVision:
    """Detections received from the senders; array fields ``(B, C, N_SENDERS, N_SLOTS)``.

    Same meaning as :class:`env.sensors.Detections` but *relative to the sender* (``distance``,
    ``alpha``, ``rotation``, ``rel_speed``, ``gap``, ``arc_offset``) and as sent (``age`` steps ago).
    ``lane`` is the absolute lane index. float32 except ``present`` (bool) and ``lane`` (int64).
    """

    present: np.ndarray
    lane: np.ndarray
    distance: np.ndarray
    alpha: np.ndarray
    rotation: np.ndarray
    rel_speed: np.ndarray
    gap: np.ndarray
    arc_offset: np.ndarray
    distance_error_bound: Any = 0.0
    angle_error_bound: Any = 0.0
    speed_error_bound: Any = 0.0


@dataclasses.dataclass(frozen=True)
class Received:
    """What every CAV holds from its senders; arrays ``(B, C, N_SENDERS)`` unless noted.

    Fields:
        present: bool, the slot holds a message (use as mask of everything else; zeros elsewhere).
        sender: int64, vehicle slot of the sender, ``-1`` if none (bookkeeping, not an observation).
        age: int64, steps since the held message was sent. [steps]
        s, d, speed, accel, lane_change_elapsed: float32, the sender's state when sent. [m, m, m/s,
            m/s^2, s]
        lane, target_lane, behaviour: int64, the sender's lanes and shared behaviour action.
        vision: :class:`SharedVision` ``(B, C, N_SENDERS, N_SLOTS)``.
    """

    present: np.ndarray
    sender: np.ndarray
    age: np.ndarray
    s: np.ndarray
    d: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    lane: np.ndarray
    target_lane: np.ndarray
    lane_change_elapsed: np.ndarray
    behaviour: np.ndarray
    vision: SharedVision


def pack_messages(state: TrafficState, detections: Detections, out: Optional[np.ndarray] = None) -> np.ndarray:
    """Pack the broadcasts of the ``C`` CAVs of ``detections`` into float32 ``(B, C, MESSAGE_SIZE)``.

    Detection columns of absent detections hold whatever values the source left there;
    :func:`unpack_messages` zeroes them (once per read instead of once per broadcast).
    """
    batch, n_cav, n_slots = detections.shape
    if n_slots != N_SLOTS:
        raise ValueError(f"pack_messages: detections must have {N_SLOTS} slots, got {n_slots}")
    if out is None:
        out = np.empty((batch, n_cav, MESSAGE_SIZE), dtype=np.float32)
    for k, name in enumerate(MESSAGE_FIELDS):
        out[:, :, k] = getattr(state, name)[:, :n_cav]
    # Field-major vision block (B, C, field, slot): each write moves contiguous runs of N_SLOTS values.
    vision = np.reshape(out[:, :, len(MESSAGE_FIELDS):], (batch, n_cav, len(VISION_FIELDS), N_SLOTS), copy=False)
    vision[:, :, 0, :] = detections.present
    for k, name in enumerate(VISION_FIELDS[1:], start=1):
        vision[:, :, k, :] = getattr(detections, name)  # absent entries are zeroed when unpacked
    return out


def unpack_messages(messages: np.ndarray, present: np.ndarray, sender: np.ndarray, age: np.ndarray,
                    bounds: tuple[Any, Any, Any] = (0.0, 0.0, 0.0)) -> Received:
    """Inverse of :func:`pack_messages` for gathered ``(B, C, N_SENDERS, MESSAGE_SIZE)`` rows."""
    col = {name: messages[..., k] for k, name in enumerate(MESSAGE_FIELDS)}
    vision = messages[..., len(MESSAGE_FIELDS):].reshape(messages.shape[:-1] + (len(VISION_FIELDS), N_SLOTS))
    v_present = (vision[..., 0, :] > 0.5) & present[..., None]
    # Zero the absent detections (np.where, not a product: a learned source may leave inf / NaN there).
    vision = np.where(v_present[..., None, :], vision, np.float32(0.0))
    v = {name: vision[..., k, :] for k, name in enumerate(VISION_FIELDS)}
    shared = SharedVision(present=v_present, lane=np.rint(v["lane"]).astype(np.int64), distance=v["distance"],
                          alpha=v["alpha"], rotation=v["rotation"], rel_speed=v["rel_speed"], gap=v["gap"],
                          arc_offset=v["arc_offset"], distance_error_bound=bounds[0],
                          angle_error_bound=bounds[1], speed_error_bound=bounds[2])
    as_int = lambda x: np.rint(x).astype(np.int64)  # noqa: E731
    return Received(present=present, sender=sender, age=age, s=col["s"], d=col["d"], speed=col["speed"],
                    accel=col["accel"], lane=as_int(col["lane"]), target_lane=as_int(col["target_lane"]),
                    lane_change_elapsed=col["lane_change_elapsed"], behaviour=as_int(col["behaviour"]),
                    vision=shared)


class V2VChannel:
    """Stateful V2V channel for ``B`` episodes with ``C`` CAVs (slots ``0 .. C-1``).

    Call :meth:`reset` at episode start, :meth:`step` once per V2V step (broadcast + link update) and
    :meth:`received` whenever an observation is built.
    """

    def __init__(self, config: V2VConfig, batch_size: int, n_cav: int) -> None:
        if batch_size < 1 or n_cav < 0:
            raise ValueError(f"V2VChannel: batch_size must be >= 1 and n_cav >= 0, got {batch_size}, {n_cav}")
        self.config = config
        self.batch_size = int(batch_size)
        self.n_cav = int(n_cav)
        self.depth = config.max_age_steps + 1
        self._ring = np.zeros((self.depth, batch_size, n_cav, MESSAGE_SIZE), dtype=np.float32)
        self._tick = 0  # global V2V step counter (ring slot = tick % depth)
        self._episode_start = np.zeros(batch_size, dtype=np.int64)
        self._held_sender = np.full((batch_size, n_cav, N_SENDERS), -1, dtype=np.int64)
        self._held_tick = np.zeros((batch_size, n_cav, N_SENDERS), dtype=np.int64)
        self._bounds: tuple[Any, Any, Any] = (0.0, 0.0, 0.0)
        self._scratch = np.empty((batch_size, n_cav, MESSAGE_SIZE), dtype=np.float32)
        self.reset()

    def reset(self, rows: Optional[np.ndarray] = None) -> None:
        """Forget everything of the episodes in ``rows`` (bool ``(B,)``; all when None).

        The next :meth:`step` is their first broadcast.
        """
        rows = np.ones(self.batch_size, dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        self._episode_start[rows] = self._tick + 1
        self._held_sender[rows] = -1
        self._held_tick[rows] = 0

    def senders(self, state: TrafficState, geometry: Detections) -> np.ndarray:
        """int64 ``(B, C, N_SENDERS)``: the CAV leader in (own, left, right) lane within range, else -1."""
        c = self.n_cav
        leaders = geometry.index[:, :c, :N_SENDERS]
        in_range = geometry.present[:, :c, :N_SENDERS] & (geometry.distance[:, :c, :N_SENDERS]
                                                          <= self.config.comm_range)
        n_vehicles = state.shape[1]
        flat = np.arange(self.batch_size)[:, None, None] * n_vehicles + np.maximum(leaders, 0)
        is_cav_sender = (leaders < c) & np.take(state.is_cav & state.valid, flat)
        receiver_ok = (state.is_cav[:, :c] & state.valid[:, :c])[:, :, None]
        ok = in_range & is_cav_sender & receiver_ok
        if not self.config.enabled:
            ok = np.zeros_like(ok)
        return np.where(ok, leaders, -1)

    def step(self, state: TrafficState, geometry: Detections, detections: Detections,
             rng: np.random.Generator, restart: Optional[np.ndarray] = None) -> None:
        """One V2V step: every CAV broadcasts, every link receives (or loses) one packet.

        Args:
            state: ground-truth state at this step.
            geometry: unranged exact candidates (:func:`env.sensors.detections_from_neighbours`) of the
                ``C`` CAVs, used to find the senders and the communication distance.
            detections: the CAVs' processed vision at this step (what they broadcast).
            rng: generator for the packet-loss draws (drawn only when ``loss_prob > 0``).
            restart: bool ``(B,)``: instead of advancing time, redo the current step for these episodes
                only, as their first step after a reset (used by auto-reset). Other rows are untouched.
        """
        if detections.shape[:2] != (self.batch_size, self.n_cav):
            raise ValueError(f"V2VChannel.step: detections shape {detections.shape} does not match "
                             f"(B, C) = {(self.batch_size, self.n_cav)}")
        if restart is None:
            self._tick += 1
            rows = None
        else:
            rows = np.asarray(restart, dtype=bool)
            self._episode_start[rows] = self._tick
            self._held_sender[rows] = -1
        slot = self._tick % self.depth
        messages = pack_messages(state, detections, out=self._scratch)
        if rows is None:
            self._ring[slot] = messages
        else:
            self._ring[slot, rows] = messages[rows]
        self._bounds = (detections.distance_error_bound, detections.angle_error_bound,
                        detections.speed_error_bound)

        cfg = self.config
        sender = self.senders(state, geometry)
        sent_tick = self._tick - cfg.latency_steps
        available = (sender >= 0) & (sent_tick >= self._episode_start)[:, None, None]
        if cfg.loss_prob > 0:
            success = available & (rng.random(sender.shape) >= cfg.loss_prob)
        else:
            success = available
        keep = ~success & (sender >= 0) & (sender == self._held_sender)
        new_sender = np.where(success, sender, np.where(keep, self._held_sender, -1))
        new_tick = np.where(success, sent_tick, self._held_tick)
        too_old = (self._tick - new_tick) > cfg.max_age_steps
        new_sender = np.where(too_old, -1, new_sender)
        if rows is None:
            self._held_sender = new_sender
            self._held_tick = new_tick
        else:
            self._held_sender[rows] = new_sender[rows]
            self._held_tick[rows] = new_tick[rows]

    def received(self) -> Received:
        """Messages currently held by every CAV (zeros where ``present`` is False)."""
        present = self._held_sender >= 0
        sender = self._held_sender
        age = np.where(present, self._tick - self._held_tick, 0)
        b, c = self.batch_size, self.n_cav
        flat = ((self._held_tick % self.depth) * b + np.arange(b)[:, None, None]) * c + np.maximum(sender, 0)
        rows = np.take(self._ring.reshape(-1, MESSAGE_SIZE), flat, axis=0)  # (B, C, 3, M)
        rows = np.where(present[..., None], rows, np.float32(0.0))
        return unpack_messages(rows, present, sender, age, self._bounds)
