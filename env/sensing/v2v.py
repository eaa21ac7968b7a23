"""V2V layer: every CAV broadcasts every step; a CAV receives its immediate CAV leaders' broadcasts.

Semantics (``docs/design.md`` "Shared information (V2V)"; Han et al., AAAI-23, Sec. "Information sharing"):

* **Broadcast.** At every V2V step ``t`` every CAV ``j`` broadcasts one message: its state (``s``,
  ``d``, speed, acceleration, lane, target lane, lane-change time), its behaviour action (the executed
  ``state.behaviour``: the *shared action*) and its processed vision, i.e. its :class:`Detections` as
  produced by a :class:`FeatureSource` (default :class:`OracleFeatures`: ground truth + bounded noise;
  the perception issue plugs a learned source into the same protocol) on the state at ``t``.
* **Lazy evaluation (same semantics, cheaper).** A message is a pure function of the world at its send
  time, so the channel keeps a ring buffer of the last ``max_age_steps + 1`` ground-truth states and
  neighbour tables instead of the messages. The processed vision of step ``τ`` is computed (once, by
  the caller's ``vision_at(τ)``, cached: every receiver of the same message gets the same content) only
  when a message sent at ``τ`` is actually read, at observation time. Per step the channel only copies
  the state (a few ``(B, N)`` arrays) and updates the ``(B, C, 3)`` links; the feature source runs once
  per distinct send time held at a decision (one when nothing is lost) instead of at every step.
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
* **Declared braking bound.** With ``declared_brake`` every message also declares the sender's braking
  bound [m/s^2]: its own shield's ``ShieldParams.brake_ego``, which its Φ never exceeds, emergency stop
  included (Lemma L12 of ``proofs/``). A follower's shield may use it for that one leader in place of
  b_other while the message is fresh (:func:`cavshield.env.safety.shield_inputs.declared_leader_brake`,
  Lemma L11). ``Received.declared_brake`` is NaN where no message is held.

The V2V step is the control step by default (period ε = 0.1 s, i.e. 10 Hz, the DSRC basic-safety-message
rate) when driven by :class:`cavshield.env.agents.batched.BatchedEnv`; ``period_steps`` makes it coarser. Everything is
arrays (``(B, C, 3)`` links, ``(R, B, N)`` history); no Python loop over vehicles.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from cavshield.env.compiled import backend_of, compile_kernel
from cavshield.env.neighbours import Neighbours
from cavshield.env.sensing.detections import N_SLOTS, Detections, VisionArrays
from cavshield.env.sensing.sensors import SensorConfig, ahead_candidates, apply_range, perturb, road_is_planar_loop
from cavshield.env.state import TrafficState

#: Number of sender slots per receiver: immediate leader in the (own, left, right) lane.
N_SENDERS = 3
#: Sender slot names, in order (same lane order as the sensors' ahead slots 0, 1, 2).
SENDER_NAMES = ("own", "left", "right")

#: State fields of a message, in order.
MESSAGE_FIELDS = ("s", "d", "speed", "accel", "lane", "target_lane", "lane_change_elapsed", "behaviour")
#: Fields of one shared detection, in order.
VISION_FIELDS = ("present", "lane", "distance", "alpha", "rotation", "rel_speed", "gap", "arc_offset")
#: Neighbour-table fields kept in the history.
_NEIGHBOUR_FIELDS = ("leader_index", "leader_gap", "follower_index", "follower_gap", "occupies")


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
    """Control steps per V2V step in :class:`cavshield.env.agents.batched.BatchedEnv` (1: broadcast every 0.1 s, the
    DSRC rate; the decision period's step count: one V2V step per decision, a coarser channel model).
    Latency and ages count V2V steps."""
    authenticate: bool = False
    """Sign every broadcast and accept only authentic, fresh, plausible packets
    (:mod:`cavshield.env.sensing.authentication`; a rejected packet counts as lost). Costs Ed25519 crypto per message."""

    def __post_init__(self) -> None:
        if (
            isinstance(self.comm_range, bool)
            or not isinstance(self.comm_range, (int, float))
            or not math.isfinite(self.comm_range)
            or self.comm_range <= 0
        ):
            raise ValueError(f"V2VConfig.comm_range must be a finite number > 0, got {self.comm_range!r}")
        if (
            isinstance(self.period_steps, bool)
            or not isinstance(self.period_steps, (int, np.integer))
            or self.period_steps < 1
        ):
            raise ValueError(f"V2VConfig.period_steps must be an int >= 1, got {self.period_steps!r}")
        for name in ("latency_steps", "max_age_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"V2VConfig.{name} must be an int >= 0, got {value!r}")
        if self.max_age_steps < self.latency_steps:
            raise ValueError(
                f"V2VConfig.max_age_steps ({self.max_age_steps}) must be >= latency_steps ({self.latency_steps})"
            )
        if (
            isinstance(self.loss_prob, bool)
            or not isinstance(self.loss_prob, (int, float))
            or not 0.0 <= self.loss_prob <= 1.0
        ):
            raise ValueError(f"V2VConfig.loss_prob must be in [0, 1], got {self.loss_prob!r}")
        if not isinstance(self.enabled, bool):
            raise ValueError(f"V2VConfig.enabled must be a bool, got {self.enabled!r}")
        if not isinstance(self.authenticate, bool):
            raise ValueError(f"V2VConfig.authenticate must be a bool, got {self.authenticate!r}")


class FeatureSource(Protocol):
    """Produces every CAV's processed vision (its detections), shared over V2V and used by itself."""

    def __call__(self, state: TrafficState, geometry: Detections, rng: np.random.Generator) -> Detections:
        """Detections of the ``E`` egos of ``geometry``.

        Args:
            state: ground-truth state ``(B, N)``.
            geometry: :func:`cavshield.env.sensing.sensors.detections_from_neighbours` (exact, unranged candidates of the
                occlusion rule) for the egos.
            rng: the env's generator (the only source of randomness).

        Returns:
            :class:`cavshield.env.sensing.detections.Detections` of the same shape, with honest error bounds.
        """
        ...


@dataclasses.dataclass(frozen=True)
class OracleFeatures:
    """Ground-truth features within the sensor range plus the bounded noise of ``sensors`` (default)."""

    sensors: SensorConfig = SensorConfig()
    """Range and noise model."""

    def __call__(self, state: TrafficState, geometry: Detections, rng: np.random.Generator) -> Detections:
        """Range-limit ``geometry`` and add the configured noise."""
        return perturb(apply_range(geometry, self.sensors.sensor_range), self.sensors, rng)


@dataclasses.dataclass(frozen=True)
class SharedVision(VisionArrays):
    """Detections received from the senders; array fields ``(B, C, N_SENDERS, N_SLOTS)``.

    The fields of :class:`cavshield.env.sensing.detections.VisionArrays` (as in
    :class:`cavshield.env.sensing.detections.Detections`) but *relative to the sender* (``distance``, ``alpha``,
    ``rotation``, ``rel_speed``, ``gap``, ``arc_offset``) and as sent (``age`` steps ago). ``lane`` is the
    absolute lane index. Zero where ``present`` is False.
    """


@dataclasses.dataclass(frozen=True)
class Received:
    """What every CAV holds from its senders; arrays ``(B, C, N_SENDERS)`` unless noted.

    Fields:
        present: bool, the slot holds a message (use as mask of everything else; zeros elsewhere).
        sender: int64, vehicle slot of the sender, ``-1`` if none (bookkeeping, not an observation).
        age: int64, steps since the held message was sent. [steps]
        s, d, speed, accel, lane_change_elapsed: float64, the sender's state when sent. [m, m, m/s,
            m/s^2, s]
        lane, target_lane, behaviour: int64, the sender's lanes and shared behaviour action.
        vision: :class:`SharedVision` ``(B, C, N_SENDERS, N_SLOTS)``.
        declared_brake: float64, the braking bound the sender declared (its shield's b_ego); NaN where
            no message is held or the channel declares none. [m/s^2]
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
    declared_brake: np.ndarray | None = None


VisionAt = Callable[[int], Detections]
"""``vision_at(tick)``: the CAVs' processed vision ``(B, C, N_SLOTS)`` at V2V step ``tick`` (cached)."""


def _link_kernel(
    n_cav,
    lane,
    d,
    length,
    connected,
    leader_index,
    leader_gap,
    comm_range,
    enabled,
    tick,
    latency,
    max_age,
    episode_start,
    draws,
    loss_prob,
    use_draws,
    rows,
    held_sender,
    held_tick,
):
    """Scalar loop form of the sender search + link update of :meth:`V2VChannel.step` (road frame).

    Updates ``held_sender`` / ``held_tick`` in place for the episodes in ``rows``; compiled with numba.
    """
    batch = lane.shape[0]
    n_lanes = leader_index.shape[2]
    sent = tick - latency
    for b in range(batch):
        if not rows[b]:
            continue
        for i in range(n_cav):
            for m in range(3):
                sender = -1
                if enabled and connected[b, i]:
                    lane_k = lane[b, i] + (0 if m == 0 else (-1 if m == 1 else 1))
                    if 0 <= lane_k < n_lanes:
                        j = leader_index[b, i, lane_k]
                        if 0 <= j < n_cav and connected[b, j]:
                            g = leader_gap[b, i, lane_k]
                            if not g < 1e9:
                                g = 1e9
                            forward = g + 0.5 * (length[b, i] + length[b, j])
                            left = d[b, i] - d[b, j]
                            if math.sqrt(forward * forward + left * left) <= comm_range:
                                sender = j
                success = sender >= 0 and sent >= episode_start[b]
                if success and use_draws:
                    success = draws[b, i, m] >= loss_prob
                if success:
                    held_sender[b, i, m] = sender
                    held_tick[b, i, m] = sent
                elif not (sender >= 0 and sender == held_sender[b, i, m]):
                    held_sender[b, i, m] = -1
                if held_sender[b, i, m] >= 0 and tick - held_tick[b, i, m] > max_age:
                    held_sender[b, i, m] = -1


_numba_links = compile_kernel(_link_kernel)  # optional; the numpy path is the reference

#: Backend of the link update when ``V2VChannel(backend=None)``: numba when installed, else numpy.
DEFAULT_BACKEND = backend_of(_numba_links)


class V2VChannel:
    """Stateful V2V channel for ``B`` episodes with ``C`` CAVs (slots ``0 .. C-1``).

    Call :meth:`reset` at episode start, :meth:`step` once per V2V step (history + link update) and
    :meth:`received` whenever an observation is built.

    ``declared_brake``: the braking bound every CAV declares in its messages [m/s^2] (its own shield's
    ``brake_ego``; every CAV of a channel runs the same shield); None: messages declare no bound.
    """

    def __init__(
        self,
        config: V2VConfig,
        batch_size: int,
        n_cav: int,
        road: Any | None = None,
        backend: str | None = None,
        declared_brake: float | None = None,
    ) -> None:
        if declared_brake is not None and (
            isinstance(declared_brake, bool)
            or not isinstance(declared_brake, (int, float))
            or not math.isfinite(declared_brake)
            or declared_brake <= 0
        ):
            raise ValueError(f"V2VChannel: declared_brake must be None or a finite number > 0, got {declared_brake!r}")
        self.declared_brake = None if declared_brake is None else float(declared_brake)
        if batch_size < 1 or n_cav < 0:
            raise ValueError(f"V2VChannel: batch_size must be >= 1 and n_cav >= 0, got {batch_size}, {n_cav}")
        backend = DEFAULT_BACKEND if backend is None else backend
        if backend not in ("numba", "numpy") or (backend == "numba" and _numba_links is None):
            raise ValueError(f"V2VChannel: backend must be 'numpy' or (with numba installed) 'numba', got {backend!r}")
        self.backend = backend
        self.config = config
        self.batch_size = int(batch_size)
        self.n_cav = int(n_cav)
        self.road = road
        self.depth = config.max_age_steps + 1
        self._history: dict[str, np.ndarray] | None = None  # field -> (R, B, ...) ring of states
        self._tick = 0  # global V2V step counter (ring slot = tick % depth)
        self._episode_start = np.zeros(batch_size, dtype=np.int64)
        self._held_sender = np.full((batch_size, n_cav, N_SENDERS), -1, dtype=np.int64)
        self._held_tick = np.zeros((batch_size, n_cav, N_SENDERS), dtype=np.int64)
        #: Optional packet filter between the links and the readers (cavshield.env.sensing.authentication).
        self.guard: Any = None
        self.reset()

    @property
    def tick(self) -> int:
        """Index of the current V2V step (global over episodes)."""
        return self._tick

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Forget everything of the episodes in ``rows`` (bool ``(B,)``; all when None).

        The next :meth:`step` is their first broadcast.
        """
        rows = np.ones(self.batch_size, dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        self._episode_start[rows] = self._tick + 1
        self._held_sender[rows] = -1
        self._held_tick[rows] = 0
        if self.guard is not None:
            self.guard.reset(rows)

    @property
    def episode_start(self) -> np.ndarray:
        """int64 ``(B,)``: V2V step of each episode's first broadcast."""
        return self._episode_start

    def held(self) -> tuple[np.ndarray, np.ndarray]:
        """``(B, C, 3)`` int64 sender (-1 none) and send step of the message each link holds. Read-only use."""
        return self._held_sender, self._held_tick

    def senders(self, state: TrafficState, neighbours: Neighbours) -> np.ndarray:
        """int64 ``(B, C, N_SENDERS)``: the CAV leader in (own, left, right) lane within range, else -1."""
        c = self.n_cav
        leaders, distance = ahead_candidates(state, neighbours, c, self.road)
        n_vehicles = state.shape[1]
        flat = np.arange(self.batch_size)[:, None, None] * n_vehicles + np.maximum(leaders, 0)
        ok = (leaders >= 0) & (leaders < c) & np.take(state.is_cav & state.valid, flat)
        ok &= distance <= self.config.comm_range
        ok &= (state.is_cav[:, :c] & state.valid[:, :c])[:, :, None]
        if not self.config.enabled:
            ok[...] = False
        return np.where(ok, leaders, -1)

    def _record(self, state: TrafficState, neighbours: Neighbours, rows: np.ndarray | None) -> None:
        """Copy the world at the current tick into the history ring (only ``rows`` when given)."""
        if self._history is None:
            self._history = {}
            for f in dataclasses.fields(state):
                value = getattr(state, f.name)
                self._history[f.name] = np.zeros((self.depth,) + value.shape, dtype=value.dtype)
            for name in _NEIGHBOUR_FIELDS:
                value = getattr(neighbours, name)
                self._history["nb_" + name] = np.zeros((self.depth,) + value.shape, dtype=value.dtype)
        slot = self._tick % self.depth
        for f in dataclasses.fields(state):
            target = self._history[f.name][slot]
            if rows is None:
                target[...] = getattr(state, f.name)
            else:
                target[rows] = getattr(state, f.name)[rows]
        for name in _NEIGHBOUR_FIELDS:
            target = self._history["nb_" + name][slot]
            if rows is None:
                target[...] = getattr(neighbours, name)
            else:
                target[rows] = getattr(neighbours, name)[rows]

    def history(self, tick: int) -> tuple[TrafficState, Neighbours]:
        """The ground-truth state and neighbour table recorded at V2V step ``tick`` (within the ring)."""
        if self._history is None or not self._tick - self.depth < tick <= self._tick:
            raise ValueError(
                f"V2VChannel.history: tick {tick} is not in the ring (now {self._tick}, depth {self.depth})"
            )
        slot = tick % self.depth
        h = self._history
        state = TrafficState(**{f.name: h[f.name][slot] for f in dataclasses.fields(TrafficState)})
        neighbours = Neighbours(**{name: h["nb_" + name][slot] for name in _NEIGHBOUR_FIELDS})
        return state, neighbours

    def step(
        self, state: TrafficState, neighbours: Neighbours, rng: np.random.Generator, restart: np.ndarray | None = None
    ) -> None:
        """One V2V step: every CAV broadcasts (recorded), every link receives (or loses) one packet.

        Args:
            state: ground-truth state at this step.
            neighbours: its neighbour table (the senders are leaders; reused, not recomputed).
            rng: generator for the packet-loss draws (drawn only when ``loss_prob > 0``).
            restart: bool ``(B,)``: instead of advancing time, redo the current step for these episodes
                only, as their first step after a reset (used by auto-reset). Other rows are untouched.
        """
        if state.shape[0] != self.batch_size or state.shape[1] < self.n_cav:
            raise ValueError(
                f"V2VChannel.step: state shape {state.shape} does not fit B = {self.batch_size}, C = {self.n_cav}"
            )
        if restart is None:
            self._tick += 1
            rows = None
        else:
            rows = np.asarray(restart, dtype=bool)
            self._episode_start[rows] = self._tick
            self._held_sender[rows] = -1
            if self.guard is not None:
                self.guard.reset(rows)
        self._record(state, neighbours, rows)

        cfg = self.config
        draws = rng.random(self._held_sender.shape) if cfg.loss_prob > 0 else None
        if self.backend == "numba" and self.guard is None and not road_is_planar_loop(self.road):
            c = np.ascontiguousarray
            _numba_links(
                self.n_cav,
                c(state.lane, dtype=np.int64),
                c(state.d, dtype=np.float64),
                c(state.length, dtype=np.float64),
                c(state.is_cav & state.valid),
                c(neighbours.leader_index, dtype=np.int64),
                c(neighbours.leader_gap, dtype=np.float64),
                float(cfg.comm_range),
                bool(cfg.enabled),
                self._tick,
                cfg.latency_steps,
                cfg.max_age_steps,
                self._episode_start,
                np.zeros((1, 1, 1)) if draws is None else draws,
                float(cfg.loss_prob),
                draws is not None,
                np.ones(self.batch_size, dtype=np.bool_) if rows is None else rows,
                self._held_sender,
                self._held_tick,
            )
            return
        sender = self.senders(state, neighbours)
        sent_tick = self._tick - cfg.latency_steps
        available = (sender >= 0) & (sent_tick >= self._episode_start)[:, None, None]
        success = available if draws is None else available & (draws >= cfg.loss_prob)
        claimed = sender
        if self.guard is not None:  # a rejected packet counts as lost; an accepted one names its claimed sender
            success, claimed, sent_tick = self.guard.filter(self, state, neighbours, sender, success, rows)
        keep = ~success & (sender >= 0) & (sender == self._held_sender)
        new_sender = np.where(success, claimed, np.where(keep, self._held_sender, -1))
        new_tick = np.where(success, sent_tick, self._held_tick)
        new_sender = np.where((self._tick - new_tick) > cfg.max_age_steps, -1, new_sender)
        if rows is None:
            self._held_sender = new_sender
            self._held_tick = new_tick
        else:
            self._held_sender[rows] = new_sender[rows]
            self._held_tick[rows] = new_tick[rows]

    def links(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int], np.ndarray]:
        """Raw link table for compiled consumers (:func:`cavshield.env.sensing.observation.fused_observation`).

        Returns ``(sender, age, history_slot, ticks, tick_index)``: ``(B, C, 3)`` int64 held sender (-1
        none), age [steps] and ring slot of its send time, the distinct send times held (ascending), and
        ``(B, C, 3)`` the index of each link's send time in ``ticks`` (-1 none).
        """
        present = self._held_sender >= 0
        ticks = self.held_ticks()
        tick_index = np.full(present.shape, -1, dtype=np.int64)
        for k, tick in enumerate(ticks):
            tick_index[present & (self._held_tick == tick)] = k
        age = np.where(present, self._tick - self._held_tick, 0)
        return self._held_sender, age, self._held_tick % self.depth, ticks, tick_index

    @property
    def history_arrays(self) -> dict[str, np.ndarray] | None:
        """The history ring (field -> ``(R, B, ...)``), None before the first step. Read-only use."""
        return self._history

    def held_ticks(self) -> list[int]:
        """Distinct send times of the messages currently held (ascending)."""
        present = self._held_sender >= 0
        return [int(x) for x in np.unique(self._held_tick[present])]

    def received(self, vision_at: VisionAt) -> Received:
        """Messages currently held by every CAV (zeros where ``present`` is False).

        Args:
            vision_at: the CAVs' processed vision at a past V2V step (see :data:`VisionAt`); called once
                per distinct send time held.
        """
        b, c = self.batch_size, self.n_cav
        present = self._held_sender >= 0
        sender = self._held_sender
        j = np.maximum(sender, 0)
        age = np.where(present, self._tick - self._held_tick, 0)
        h = self._history
        fields: dict[str, np.ndarray] = {}
        if h is None:
            zeros = np.zeros(present.shape)
            fields = {name: zeros for name in MESSAGE_FIELDS}
        else:
            n_vehicles = h["s"].shape[2]
            flat = ((self._held_tick % self.depth) * b + np.arange(b)[:, None, None]) * n_vehicles + j
            for name in MESSAGE_FIELDS:
                fields[name] = np.where(present, np.take(h[name], flat), 0)
        flat_det = ((np.arange(b)[:, None, None] * c + np.minimum(j, c - 1)) * N_SLOTS)[..., None] + np.arange(N_SLOTS)
        ticks = self.held_ticks()
        vision: dict[str, np.ndarray] = {}
        bounds: list[Any] = [0.0, 0.0, 0.0]
        for k, tick in enumerate(ticks):
            det = vision_at(tick)
            here = None if len(ticks) == 1 else (present & (self._held_tick == tick))[..., None]
            for name in VISION_FIELDS:
                value = np.take(getattr(det, name), flat_det)
                vision[name] = value if k == 0 else np.where(here, value, vision[name])
            bounds = [
                np.maximum(bounds[0], det.distance_error_bound),
                np.maximum(bounds[1], det.angle_error_bound),
                np.maximum(bounds[2], det.speed_error_bound),
            ]
        if not ticks:
            shape = present.shape + (N_SLOTS,)
            vision = {
                name: np.zeros(shape, dtype=bool if name == "present" else (np.int64 if name == "lane" else np.float64))
                for name in VISION_FIELDS
            }
        v_present = vision["present"] & present[..., None]
        for name in VISION_FIELDS[1:]:  # np.where: a learned source may leave inf / NaN at absent entries
            vision[name] = np.where(v_present, vision[name], 0)
        vision["present"] = v_present
        shared = SharedVision(
            **vision, distance_error_bound=bounds[0], angle_error_bound=bounds[1], speed_error_bound=bounds[2]
        )
        out = Received(
            present=present,
            sender=sender,
            age=age,
            s=fields["s"],
            d=fields["d"],
            speed=fields["speed"],
            accel=fields["accel"],
            lane=fields["lane"].astype(np.int64),
            target_lane=fields["target_lane"].astype(np.int64),
            lane_change_elapsed=fields["lane_change_elapsed"],
            behaviour=fields["behaviour"].astype(np.int64),
            vision=shared,
            declared_brake=self.declared_brakes(),
        )
        if self.guard is not None:  # a rejected message counts as lost: no declared bound either
            out = self.guard.apply(out)
            out = dataclasses.replace(out, declared_brake=np.where(out.present, out.declared_brake, np.nan))
        return out

    def declared_brakes(self) -> np.ndarray:
        """float64 ``(B, C, N_SENDERS)``: the braking bound declared in each held message, NaN where none. [m/s^2]"""
        present = self._held_sender >= 0
        value = np.nan if self.declared_brake is None else self.declared_brake
        return np.where(present, value, np.nan)
