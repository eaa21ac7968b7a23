"""Cooperative CAV car following at the shield's certified gap, with V2V feed-forward (CACC), batched.

Model (one follower behind one leader in a lane; SI units)::

    follower --->   gap   leader --->
    v, a_prev             v_l, a_l (broadcast over V2V, when the leader is a CAV and the message is fresh)

The controller tracks the desired speed v0 on a free road and, behind a leader, a target gap equal to the
shield's own safe distance for the current speeds plus a comfort margin and a time gap::

    g*(v, v_l)  = S(v, v_l) + m0 + h v                                             [m]
    S(v, v_l)   = D_s + max(0, v ρ + v² / (2 b_ego) - v_l² / (2 b_l))               [m]
    a_free      = k_v (v0 - v)                                                      [m/s²]
    a_follow    = k_p (gap - g*) + k_d (v_l - v) + k_ff a_l                         [m/s²]
    a_raw       = min(a_free, min over occupied lanes of a_follow)
    a           = clip(a_raw, [a_prev - J dt, a_prev + J dt] ∩ [-b_c, a_c])

b_l is the leader's braking bound as the shield uses it: b_other, or the bound a CAV leader declared in a
fresh V2V message (its own b_ego, :func:`declared_leader_brake`; Lemma L11 of ``proofs/``). With
b_other > b_ego (human leaders braking up to 8-9 m/s²) a CAV behind a CAV that declares b_ego follows at
D_s + v ρ + m0 + h v, while behind an HDV it keeps the b_other gap: CAV platoons close up where mixed
traffic cannot.

``S`` is :func:`cavshield.shield.safe_distance.safe_distance` with ``accel = 0`` held for ``duration = ρ``
(``response_time``): the smallest headway from which cruising for one response time keeps every future
headway above D_s whatever the leader does. Behind a leader at the same speed S = D_s + v ρ (20.5 m at
20 m/s with the defaults), a third of IDM's desired gap; when the follower is faster, S grows with
(v² - v_l²) / (2 b), which acts as extra damping k_p v / b_other on the relative speed.

The time gap ``h`` depends on what the follower knows about its leader:

* **CACC** (h = ``time_gap_cacc``, feed-forward k_ff a_l): the leader is a CAV and its latest V2V message
  (sent by that very vehicle, see :class:`LeaderBroadcast`) is at most ``max_message_age`` old. With an
  undelayed feed-forward of the leader's acceleration (k_ff = 1) the platoon is string stable for any
  h > 0 (Ploeg et al., "Design and experimental evaluation of cooperative adaptive cruise control", ITSC
  2011; Naus et al., IEEE TVT 59(9), 2010): the transfer function from v_l to v is (k_ff s² + k_d s +
  k_p) / (s² + (k_d + k_p h) s + k_p), of magnitude <= 1 at every frequency when k_ff = 1. Our message
  is older: it carries the acceleration the leader applied in the period before sending, and arrives
  one V2V latency later, so the feed-forward lags the leader by two control steps (0.2 s), and the jerk
  limit adds lag. Measured on the 10-CAV platoon (tests): k_ff = 1 amplifies (last / first peak speed
  deviation 1.49 at h = 0.2 s), k_ff = 0.5 does not (0.91); hence the default k_ff = 0.5.
* **ACC, sensor only** (h = ``time_gap_acc``, no feed-forward): behind an HDV, or a CAV whose message is
  stale, lost or from another sender. The constant-time-gap law on a double integrator has
  |G(jω)|² <= 1 for all ω iff k_p h² + 2 k_d h >= 2 (the transfer function (k_d s + k_p) / (s² + (k_d +
  k_p h) s + k_p)); :class:`CooperativeParams` enforces it for ``time_gap_acc`` (with the 1-step holds of
  the simulator the margin matters; the platoon test checks the sampled system).

* **Committed feed-forward**: where the fresh message of the leader carries a standing lane-change commitment
  (``LeaderBroadcast.committed_accel``, :mod:`cavshield.env.sensing.commitments`: the acceleration its
  verified plan applies now), the feed-forward is ``gain_commitment`` times it instead of k_ff a_l: no lag.
  It only shapes the law's request; the shield's bound on the leader stays its declared b_l (or b_other),
  since the leader may abandon the plan (ES) at any step.

A lost or stale message therefore only lengthens the target gap and drops the feed-forward: it never
asks for anything the shield has not checked — the shield clips every acceleration to its envelope.

Bounds: the law's own output lies in [-b_c, a_c] = [-``brake_limit``, ``accel_limit``] (inside the shield's
normal range [-b_normal, a_max]; both below the comfort threshold Θ = 2 m/s² so that following, closing
gaps and recovering speed never count as uncomfortable; where the certified envelope needs harder braking
the shield applies it) and changes by at most ``jerk_limit`` · dt per
step against the acceleration applied in the previous step (``state.accel``, clipped into [-b_c, a_c]
first, so that after an emergency stop the law resumes from its own range). During a lane change the
follower occupies two lanes; a_follow is taken towards the leader of each and the minimum wins (as
:func:`cavshield.env.vehicles.occupied_lanes.occupied_lane_idm` does for IDM).

**Stationary obstacles** (a stalled vehicle, the end of a closed lane) are not followed with the gap law,
whose relative-speed term would brake at b_c from far upstream; the CAV cruises until stopping at
``D_s + m0`` behind the obstacle needs b_s, then brakes just enough to stop there::

    a_stop = -v² / (2 (gap - D_s - m0))   where it is <= -b_s, else no constraint           [m/s²]

so a vehicle that must merge keeps its speed (and the gap it is offered) as long as it can. Where the law's
-b_c is not enough the shield brakes harder (its envelope is over every leader, the obstacle included).

No Python loop runs over vehicles; the numpy path is the only one (a few ``(B, N)`` operations per
lane, cheaper than the neighbour search).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.env.neighbours import Neighbours, gather
from cavshield.env.state import TrafficState
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import leader_brake_bound, safe_distance

#: Number of V2V sender slots per receiver: the leader in the (own, left, right) lane (as V2VChannel).
N_SENDER_SLOTS = 3


@dataclasses.dataclass(frozen=True)
class CooperativeParams:
    """Parameters of the cooperative car-following law (module docstring); validated in ``__post_init__``.

    Defaults were tuned on the freeway sweep (``cavshield simulate --sweep``) and the 10-CAV platoon
    test: the smallest time gaps for which both laws stay string stable on the sampled system (with the
    gains that satisfy k_p h_acc² + 2 k_d h_acc >= 2), and acceleration / braking limits below Θ = 2 m/s²
    so that the law itself never drives uncomfortably (only the shield may brake harder). The
    sensor-only gap at 14 m/s, D_s + 1.4 + m0 + 0.5·14 = 27.9 m, is about IDM's equilibrium gap there
    (27.4 m), so a CAV behind an HDV does not slow dense mixed traffic.
    """

    comfort_margin: float = 1.0  # [m]
    """m0: headway kept on top of the shield's safe distance S(v, v_l)."""
    time_gap_cacc: float = 0.2  # [s]
    """h behind a CAV leader with a fresh V2V message (CACC; string stable for any h > 0)."""
    time_gap_acc: float = 0.5  # [s]
    """h with own sensors only (behind an HDV, or a stale / lost message); k_p h² + 2 k_d h >= 2."""
    gain_gap: float = 0.4  # [1/s^2]
    """k_p: acceleration per metre of gap error gap - g*."""
    gain_speed: float = 2.0  # [1/s]
    """k_d: acceleration per m/s of relative speed v_l - v."""
    gain_feedforward: float = 0.5  # []
    """k_ff: weight of the leader's broadcast acceleration (CACC only)."""
    gain_commitment: float = 1.0  # []
    """Weight of a leader's broadcast *committed* acceleration (a verified lane-change plan,
    :mod:`cavshield.env.sensing.commitments`), which replaces k_ff a_l where a fresh message carries one: it is
    the leader's acceleration now, without the two-step lag of a_l, so the undelayed feed-forward k_ff = 1 of
    the string-stability result applies. Performance only: the shield never reads it."""
    gain_cruise: float = 0.4  # [1/s]
    """k_v: acceleration per m/s below the desired speed on a free road."""
    accel_limit: float = 1.5  # [m/s^2]
    """a_c: largest acceleration the law asks for (<= the shield's a_max; below Θ = 2 m/s² for comfort)."""
    brake_limit: float = 1.9  # [m/s^2]
    """b_c: hardest braking the law asks for (<= the shield's b_normal; ES is the shield's alone)."""
    jerk_limit: float = 4.0  # [m/s^3]
    """J: largest change of the asked acceleration per second, against the last applied one."""
    max_message_age: float = 0.3  # [s]
    """Oldest V2V message whose broadcast acceleration is still used (older: sensor-only law)."""
    obstacle_brake_start: float = 1.2  # [m/s^2]
    """b_s: a stationary obstacle ahead is approached at cruise until stopping before it needs this
    deceleration, then with the constant deceleration that stops at D_s + m0 behind it."""
    shield: ShieldParams = ShieldParams()
    """Shield parameters of the safe distance S (D_s, b_ego, b_other, ρ)."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            if field.name == "shield":
                continue
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"CooperativeParams.{field.name} must be a finite number, got {value!r}")
            if value < 0:
                raise ValueError(f"CooperativeParams.{field.name} must be >= 0, got {value!r}")
        for name in ("time_gap_cacc", "time_gap_acc", "gain_gap", "gain_cruise", "accel_limit", "brake_limit"):
            if getattr(self, name) <= 0:
                raise ValueError(f"CooperativeParams.{name} must be > 0, got {getattr(self, name)!r}")
        if not isinstance(self.shield, ShieldParams):
            raise ValueError("CooperativeParams.shield must be ShieldParams")
        if self.accel_limit > self.shield.accel_max:
            raise ValueError(
                f"CooperativeParams.accel_limit ({self.accel_limit}) exceeds the shield's a_max ({self.shield.accel_max})"
            )
        if self.brake_limit > self.shield.brake_normal:
            raise ValueError(
                f"CooperativeParams.brake_limit ({self.brake_limit}) exceeds the shield's b_normal "
                f"({self.shield.brake_normal})"
            )
        if self.time_gap_cacc > self.time_gap_acc:
            raise ValueError(
                f"CooperativeParams.time_gap_cacc ({self.time_gap_cacc}) must not exceed time_gap_acc "
                f"({self.time_gap_acc}): a lost message must never shorten the gap"
            )
        criterion = self.gain_gap * self.time_gap_acc**2 + 2 * self.gain_speed * self.time_gap_acc
        if criterion < 2:
            raise ValueError(
                f"CooperativeParams: the sensor-only law is not string stable: k_p h_acc² + 2 k_d h_acc = "
                f"{criterion:.3f} < 2 (gain_gap={self.gain_gap}, gain_speed={self.gain_speed}, "
                f"time_gap_acc={self.time_gap_acc})"
            )


@dataclasses.dataclass(frozen=True)
class LeaderBroadcast:
    """The leaders' broadcast accelerations as a receiver holds them; arrays ``(B, C, 3)``.

    Slot axis: the sender in the receiver's (own, left, right) lane, exactly
    :class:`cavshield.env.sensing.v2v.V2VChannel`'s sender slots (relative to ``state.lane``, the source lane
    during a lane change). Receivers are the slots ``0 .. C-1`` (CAVs first).

    Fields:
        sender: int64, vehicle slot of the held message's sender, ``-1`` if none.
        accel: float64, the sender's acceleration in its message (``state.accel`` at the send time: the
            acceleration it applied during the control period before sending). [m/s^2]
        age: float64, time since the message was sent. [s]
        declared_brake: optional float64, the braking bound declared in the message (the sender's shield's
            b_ego), NaN where none; None: no message declares a bound. [m/s^2]
        committed_accel: optional float64, the acceleration the sender committed to for *now* in a verified
            lane-change plan (:mod:`cavshield.env.sensing.commitments`), NaN where none or withdrawn; None: no
            commitments are broadcast. A prediction for the feed-forward only, never a safety bound. [m/s^2]
    """

    sender: np.ndarray
    accel: np.ndarray
    age: np.ndarray
    declared_brake: np.ndarray | None = None
    committed_accel: np.ndarray | None = None

    def __post_init__(self) -> None:
        shape = np.shape(self.sender)
        if len(shape) != 3 or shape[2] != N_SENDER_SLOTS:
            raise ValueError(f"LeaderBroadcast.sender must have shape (B, C, {N_SENDER_SLOTS}), got {shape}")
        names = ("accel", "age") + tuple(
            name for name in ("declared_brake", "committed_accel") if getattr(self, name) is not None
        )
        for name in names:
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"LeaderBroadcast.{name} must have shape {shape}, got {np.shape(getattr(self, name))}")

    @classmethod
    def from_channel(
        cls, channel: Any, step_seconds: float, commitments: Any = None, control_period: float | None = None
    ) -> LeaderBroadcast:
        """What a :class:`cavshield.env.sensing.v2v.V2VChannel` delivers now (its links and history ring).

        Args:
            channel: the channel, stepped with the latest state (latency, loss and age are its own).
            step_seconds: length of one V2V step (``period_steps * dt``). [s]
            commitments: optional :class:`cavshield.env.sensing.commitments.CommitmentRing` of the channel: the
                broadcast then carries ``committed_accel``.
            control_period: the profiles' step dt (required with ``commitments``). [s]
        """
        if commitments is not None:
            from cavshield.env.sensing.commitments import committed_accelerations

            if control_period is None:
                raise ValueError("LeaderBroadcast.from_channel: control_period is required with commitments")
            committed = committed_accelerations(channel, commitments, step_seconds, control_period)
            out = cls.from_channel(channel, step_seconds)
            return dataclasses.replace(out, committed_accel=committed)
        if not (math.isfinite(step_seconds) and step_seconds > 0):
            raise ValueError(f"LeaderBroadcast.from_channel: step_seconds must be > 0, got {step_seconds!r}")
        sender, age, slot, _, _ = channel.links()
        history = channel.history_arrays
        declared = channel.declared_brakes() if getattr(channel, "declared_brake", None) is not None else None
        if history is None:
            none = np.full(sender.shape, np.nan) if declared is not None else None
            return cls(
                sender=np.full(sender.shape, -1),
                accel=np.zeros(sender.shape),
                age=np.zeros(sender.shape),
                declared_brake=none,
            )
        accel_ring = history["accel"]  # (R, B, N)
        batch, n_vehicles = accel_ring.shape[1:]
        flat = (slot * batch + np.arange(batch)[:, None, None]) * n_vehicles + np.maximum(sender, 0)
        accel = np.where(sender >= 0, np.take(accel_ring, flat), 0.0)
        if getattr(channel, "guard", None) is not None:  # accepted attacker content (authentication off)
            accel = channel.guard.override_field("accel", accel)
        return cls(sender=sender.copy(), accel=accel, age=age * float(step_seconds), declared_brake=declared)


#: Tolerance of the message-age comparisons (ages are step counts times dt: 3 * 0.1 > 0.3 in floats). [s]
_AGE_TOLERANCE = 1e-9


def declared_leader_brake(
    state: TrafficState, neighbours: Neighbours, broadcast: LeaderBroadcast | None, params: ShieldParams
) -> np.ndarray:
    """float64 ``(B, N, 3)``: the braking bound the leader in the (own, left, right) lane declared, NaN where unusable.

    A declaration counts only if the held message is from that very leader (the current
    ``neighbours.leader_index`` of the lane, relative to ``state.lane``), the leader and the receiver are
    valid CAVs, the message is at most ``params.declared_brake_max_age`` old and
    ``params.use_declared_brake``; anything else -- a stale, lost or other-sender message, an HDV, no
    V2V -- gives NaN, which :func:`cavshield.shield.safe_distance.leader_brake_bound` turns into b_other.
    Rows ``C .. N-1`` (no receivers) are NaN. [m/s^2]
    """
    out = np.full(state.shape + (N_SENDER_SLOTS,), np.nan)
    if broadcast is None or broadcast.declared_brake is None or not params.use_declared_brake:
        return out
    c = broadcast.sender.shape[1]
    if c == 0:
        return out
    k = neighbours.n_lanes
    lanes = state.lane[:, :c, None] + np.array([0, -1, 1])
    exists = (lanes >= 0) & (lanes < k)
    leader = np.take_along_axis(neighbours.leader_index[:, :c], np.clip(lanes, 0, k - 1), -1)
    leader = np.where(exists, leader, -1)
    cav = state.is_cav & state.valid
    ok = (
        (broadcast.sender >= 0)
        & (broadcast.sender == leader)
        & (broadcast.age <= params.declared_brake_max_age + _AGE_TOLERANCE)
        & gather(cav, leader, False).astype(bool)
        & cav[:, :c, None]
    )
    out[:, :c] = np.where(ok, broadcast.declared_brake, np.nan)
    return out


def desired_gap(
    speed: Any, leader_speed: Any, time_gap: Any, params: CooperativeParams, brake_leader: Any = None
) -> Any:
    """Target headway g* [m] = S(v, v_l) + m0 + h v (module docstring); ``time_gap`` h [s].

    ``brake_leader``: the leader's bound b_l [m/s^2] in S (the shield's own, from a fresh declaration:
    :func:`declared_leader_brake` through :func:`cavshield.shield.safe_distance.leader_brake_bound`), so
    that a CAV platoon follows at the gap its shield certifies; None: b_other.

    >>> p = CooperativeParams()
    >>> round(float(desired_gap(20.0, 20.0, 0.2, p)), 6)  # D_s + v ρ + m0 + h v = 18.5 + 2 + 1 + 4
    25.5
    """
    speed = np.asarray(speed, dtype=np.float64)
    shield = params.shield
    certified = safe_distance(speed, leader_speed, 0.0 * speed, shield.response_time, shield, brake_leader=brake_leader)
    return certified + params.comfort_margin + time_gap * speed


def cruise_acceleration(speed: Any, desired_speed: Any, params: CooperativeParams) -> Any:
    """Free-road law a_free = k_v (v0 - v) [m/s^2] (unclipped).

    >>> float(cruise_acceleration(20.0, 25.0, CooperativeParams()))  # 0.4 * 5
    2.0
    """
    return params.gain_cruise * (np.asarray(desired_speed, dtype=np.float64) - speed)


def following_acceleration(
    gap: Any,
    speed: Any,
    leader_speed: Any,
    leader_accel: Any,
    cooperative: Any,
    params: CooperativeParams,
    brake_leader: Any = None,
    committed_accel: Any = None,
) -> Any:
    """Following law a_follow = k_p (gap - g*) + k_d (v_l - v) + k_ff a_l [m/s^2] (unclipped).

    Where ``committed_accel`` a_c is finite (and ``cooperative``) the feed-forward is k_c a_c instead
    (``gain_commitment``): the leader's committed acceleration now (:mod:`cavshield.env.sensing.commitments`).

    Args:
        gap: bumper-to-bumper headway to the leader [m]; ``+inf`` without a leader (gives ``+inf``).
        speed: follower speed v [m/s].
        leader_speed: leader speed v_l [m/s] (own sensors).
        leader_accel: the leader's broadcast acceleration a_l [m/s^2] (used only where ``cooperative``).
        cooperative: bool, a fresh message of this leader is held: h = h_cacc and feed-forward; else
            h = h_acc and no feed-forward.
        params: :class:`CooperativeParams`.
        brake_leader: the leader's bound b_l in g* (:func:`desired_gap`); None: b_other. [m/s^2]
        committed_accel: the leader's broadcast committed acceleration, NaN where none; None: none. [m/s^2]

    >>> p = CooperativeParams()
    >>> float(following_acceleration(25.5, 20.0, 20.0, 0.0, True, p))  # steady state: gap = g*
    0.0
    """
    gap = np.asarray(gap, dtype=np.float64)
    cooperative = np.asarray(cooperative, dtype=bool)
    present = np.isfinite(gap)
    v_l = np.where(present, leader_speed, 0.0)
    time_gap = np.where(cooperative, params.time_gap_cacc, params.time_gap_acc)
    error = np.where(present, gap, 0.0) - desired_gap(speed, v_l, time_gap, params, brake_leader)
    feedforward = np.where(cooperative, params.gain_feedforward * np.asarray(leader_accel, dtype=np.float64), 0.0)
    if committed_accel is not None:
        committed = np.asarray(committed_accel, dtype=np.float64)
        use = cooperative & np.isfinite(committed)
        feedforward = np.where(use, params.gain_commitment * np.where(use, committed, 0.0), feedforward)
    accel = params.gain_gap * error + params.gain_speed * (v_l - speed) + feedforward
    return np.where(present, accel, np.inf)


def limit_acceleration(accel: Any, previous: Any, dt: float, params: CooperativeParams) -> Any:
    """Clip to [-b_c, a_c] and to [a_prev - J dt, a_prev + J dt] with a_prev clipped into [-b_c, a_c] [m/s^2].

    >>> p = CooperativeParams()
    >>> float(limit_acceleration(3.0, 0.0, 0.1, p)), float(limit_acceleration(-9.0, -6.0, 0.1, p))
    (0.4, -1.9)
    """
    lo, hi = -params.brake_limit, params.accel_limit
    previous = np.clip(previous, lo, hi)
    step = params.jerk_limit * dt
    return np.clip(np.clip(accel, previous - step, previous + step), lo, hi)


def cooperative_acceleration(
    state: TrafficState,
    neighbours: Neighbours,
    desired_speed: np.ndarray,
    params: CooperativeParams,
    dt: float,
    broadcast: LeaderBroadcast | None = None,
) -> np.ndarray:
    """The cooperative law's acceleration [m/s^2] ``(B, N)`` for every slot (module docstring).

    Args:
        state: current state (the previous applied acceleration is ``state.accel``).
        neighbours: its neighbour table (leaders in every lane).
        desired_speed: v0 ``(B, N)`` [m/s] (already clipped to the speed limit).
        params: :class:`CooperativeParams`.
        dt: control period (jerk limit) [s].
        broadcast: the leaders' V2V messages held by the receivers ``0 .. C-1``; None: no V2V (every
            vehicle follows with its own sensors only).

    A message is used for the leader in lane k only if its sender is that very leader (the current
    neighbour table's ``leader_index``), it is a CAV, and the message is at most ``max_message_age`` old.
    A declared braking bound in it shortens the target gap exactly as it loosens the shield
    (:func:`declared_leader_brake`, with the shield's ``declared_brake_max_age``).
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"cooperative_acceleration: dt must be > 0, got {dt!r}")
    batch, n_vehicles = state.shape
    n_lanes = neighbours.n_lanes
    if broadcast is not None:
        b_shape = broadcast.sender.shape
        if b_shape[0] != batch or b_shape[1] > n_vehicles:
            raise ValueError(
                f"cooperative_acceleration: broadcast shape {b_shape} does not fit the state {state.shape}"
            )
    speed = state.speed
    accel = cruise_acceleration(speed, desired_speed, params)
    changing = state.target_lane != state.lane
    declared = declared_leader_brake(state, neighbours, broadcast, params.shield)
    for side in (0, 1):
        lane = state.lane if side == 0 else state.target_lane
        lane_c = np.clip(lane, 0, n_lanes - 1)[..., None]
        leader = np.take_along_axis(neighbours.leader_index, lane_c, -1)[..., 0]
        gap = np.take_along_axis(neighbours.leader_gap, lane_c, -1)[..., 0]
        gap = np.where(leader >= 0, gap, np.inf)
        leader_speed = gather(speed, leader, 0.0)
        fresh = np.zeros(state.shape, dtype=bool)
        leader_accel = np.zeros(state.shape)
        leader_declared = np.full(state.shape, np.nan)
        leader_committed = np.full(state.shape, np.nan)
        if broadcast is not None and b_shape[1] > 0:
            c = b_shape[1]
            offset = lane[:, :c] - state.lane[:, :c]
            slot = np.where(offset == 0, 0, np.where(offset < 0, 1, 2))[..., None]
            sender = np.take_along_axis(broadcast.sender, slot, -1)[..., 0]
            age = np.take_along_axis(broadcast.age, slot, -1)[..., 0]
            lead_c = leader[:, :c]
            ok = (
                (sender >= 0)
                & (sender == lead_c)
                & (np.abs(offset) <= 1)
                & (age <= params.max_message_age + 1e-9)
                & gather(state.is_cav & state.valid, lead_c, False).astype(bool)
            )
            fresh[:, :c] = ok
            leader_accel[:, :c] = np.where(ok, np.take_along_axis(broadcast.accel, slot, -1)[..., 0], 0.0)
            if broadcast.committed_accel is not None:  # a standing commitment replaces the lagged a_l
                committed = np.take_along_axis(broadcast.committed_accel, slot, -1)[..., 0]
                leader_committed[:, :c] = np.where(ok, committed, np.nan)
            in_range = np.abs(offset) <= 1
            leader_declared[:, :c] = np.where(in_range, np.take_along_axis(declared[:, :c], slot, -1)[..., 0], np.nan)
        brake_leader = leader_brake_bound(leader_declared, params.shield)
        follow = following_acceleration(
            gap, speed, leader_speed, leader_accel, fresh, params, brake_leader, committed_accel=leader_committed
        )
        stationary = gather(state.is_obstacle & state.valid, leader, False).astype(bool)
        if stationary.any():
            follow = np.where(stationary, stopping_acceleration(gap, speed, params), follow)
        if side == 1:
            follow = np.where(changing, follow, np.inf)
        accel = np.minimum(accel, follow)
    return limit_acceleration(accel, state.accel, dt, params)


def stopping_acceleration(gap: Any, speed: Any, params: CooperativeParams) -> Any:
    """a_stop [m/s^2] towards a stationary obstacle ``gap`` [m] ahead (module docstring); +inf while the
    constant deceleration that stops at D_s + m0 behind it is milder than b_s.

    >>> p = CooperativeParams()  # 20 m/s, 120 m ahead: stop within 120 - 18.5 - 1 = 100.5 m
    >>> round(float(stopping_acceleration(120.0, 20.0, p)), 4), float(stopping_acceleration(300.0, 20.0, p))
    (-1.99, inf)
    """
    room = np.maximum(np.asarray(gap, dtype=np.float64) - params.shield.min_headway - params.comfort_margin, 0.1)
    need = np.asarray(speed, dtype=np.float64) ** 2 / (2 * room)
    return np.where(need >= params.obstacle_brake_start, -need, np.inf)
