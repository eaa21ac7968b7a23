"""Broadcast lane-change commitments: a CAV executing a verified plan sends its committed acceleration profile.

A CAV whose lane change runs on a verified plan (:mod:`cavshield.shield.lane_change_plan`, executed by
:class:`cavshield.env.safety.proven_shield.ShieldedHook`) adds the rest of its profile to every V2V message::

    message sent at t_send:   a_c(t_send + j dt), j = 0 .. n - 1     (NaN past the manoeuvre's end)  [m/s^2]

where ``a_c(t_send)`` is the acceleration it commits to for the control period that starts at ``t_send``. A
receiver holding that message ``age`` seconds later reads ``a_c(t_send + age)``, index
``j = round(age / dt)``: the acceleration its leader applies *now* if the commitment still stands, with none
of the two-step lag of the message's own ``accel`` (what the leader applied in the period before sending).

The commitment is withdrawn (``valid`` False, nothing sent) from the first step at which the sender did not
execute its planned acceleration (the re-check failed: Φ's clip or ES took over); a message older than the
cooperative law's ``max_message_age``, from another sender than the receiver's current leader, or whose index
is past the profile's end carries no commitment (:func:`committed_accelerations` gives NaN).

**Soundness.** A commitment is a *prediction* only: the sender re-verifies every step and may abandon it at any
step (ES fallback, Lemma L17), and the message is at least one V2V latency old. Hence it is used as the
cooperative law's feed-forward (:func:`cavshield.env.vehicles.cooperative.cooperative_acceleration`) and never
by a safety predicate: the follower's shield still assumes its leader may brake at its declared bound
(b_ego of a fresh declaration, else b_other; Lemma L11). The shield's inputs and so its safe set are the
same with and without a received commitment (tested bit-identically).

The profiles travel in a ring aligned with the :class:`cavshield.env.sensing.v2v.V2VChannel`'s history ring
(:class:`CommitmentRing`, recorded right after each ``channel.step``), so that latency, loss and message age are
exactly the channel's.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class CommitmentRing:
    """The committed profiles each vehicle sent, per V2V step, in the slots of a channel's history ring.

    Arrays: ``profile`` ``(R, B, N, n)`` float64 [m/s^2] (NaN where nothing is committed), ``valid`` ``(R, B, N)``
    bool, R = ``channel.depth``; created at the first :meth:`record`.
    """

    def __init__(self, channel: Any) -> None:
        self.channel = channel
        self.profile: np.ndarray | None = None
        self.valid: np.ndarray | None = None

    def record(self, profile: np.ndarray, valid: np.ndarray) -> None:
        """Record the profiles sent at the channel's current tick (call right after ``channel.step``).

        Args:
            profile: ``(B, N, n)`` committed accelerations from the send time on, NaN past the end. [m/s^2]
            valid: bool ``(B, N)``: the vehicle broadcasts a standing commitment.
        """
        profile = np.asarray(profile, dtype=np.float64)
        valid = np.asarray(valid, dtype=bool)
        if profile.ndim != 3 or valid.shape != profile.shape[:2]:
            raise ValueError(
                f"CommitmentRing.record: profile must be (B, N, n) and valid (B, N), got {profile.shape}, {valid.shape}"
            )
        if profile.shape[0] != self.channel.batch_size:
            raise ValueError(
                f"CommitmentRing.record: profile batch {profile.shape[0]} != channel batch {self.channel.batch_size}"
            )
        depth = self.channel.depth
        if self.profile is None or self.profile.shape[1:] != profile.shape:
            self.profile = np.full((depth,) + profile.shape, np.nan)
            self.valid = np.zeros((depth,) + valid.shape, dtype=bool)
        slot = self.channel.tick % depth
        self.profile[slot] = profile
        self.valid[slot] = valid

    def record_hook(self, hook: Any, state: Any) -> None:
        """Record what a :class:`cavshield.env.safety.proven_shield.ShieldedHook` broadcasts at ``state``
        (``hook.commitment_broadcast``), the state the channel was just stepped with."""
        self.record(*hook.commitment_broadcast(state))


def committed_accelerations(channel: Any, ring: CommitmentRing | None, step_seconds: float, dt: float) -> np.ndarray:
    """float64 ``(B, C, 3)``: the committed acceleration of each held message's sender now, NaN where none.

    Slots (own, left, right lane) and links are the channel's (:meth:`cavshield.env.sensing.v2v.V2VChannel.links`);
    index ``j = round(age * step_seconds / dt)`` of the profile sent (module docstring). The receiver-side checks
    (sender is the current leader, CAV, fresh) are the cooperative law's.

    Args:
        channel: the V2V channel.
        ring: its :class:`CommitmentRing`; None: no commitments (all NaN).
        step_seconds: length of one V2V step. [s]
        dt: control period (the profile's step). [s]
    """
    for name, value in (("step_seconds", step_seconds), ("dt", dt)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"committed_accelerations: {name} must be > 0, got {value!r}")
    sender, age, slot, _, _ = channel.links()
    out = np.full(sender.shape, np.nan)
    if ring is None or ring.profile is None:
        return out
    n = ring.profile.shape[-1]
    index = np.rint(age * float(step_seconds) / float(dt)).astype(np.int64)
    b = np.broadcast_to(np.arange(sender.shape[0])[:, None, None], sender.shape)
    who = np.maximum(sender, 0)
    ok = (sender >= 0) & (index < n) & ring.valid[slot, b, who]
    value = ring.profile[slot, b, who, np.clip(index, 0, n - 1)]
    return np.where(ok & np.isfinite(value), value, np.nan)
