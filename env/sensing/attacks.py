"""The V2V attacker model: packet kinds (:class:`AttackKind`) and the seeded, batched :class:`Attacker`.

The attacker puts packets on links, replacing the genuine packet of the link at that step: forged (self-made
certificate), replayed (an authentic old packet verbatim), refreshed replay (an old packet with a rewritten
header), spoofed id (an insider's valid key and certificate claiming another vehicle's id) and implausible
content under the sender's own (compromised) key; :class:`cavshield.env.sensing.authentication.AuthenticationLayer`
is the defence.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import TYPE_CHECKING, Any

import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from cavshield.env.sensing.certificates import (
    NO_EXPIRY,
    STATE_INDEX,
    Certificate,
    decode_message,
    encode_messages,
    raw_public_bytes,
    sign_message,
    vehicle_id,
)
from cavshield.env.sensing.sensors import ahead_candidates

if TYPE_CHECKING:
    from cavshield.env.sensing.authentication import AuthenticationLayer


class AttackKind(enum.IntEnum):
    """The attacker's packet types (:class:`Attacker`)."""

    FORGED = 0
    """A "road is clear" report (no detections) under a self-made certificate (not the CA's)."""
    REPLAYED = 1
    """An authentic older packet of the slot's sender, re-sent verbatim (a stale commitment)."""
    REFRESHED = 2
    """An authentic older packet with its sequence number and timestamp rewritten to look fresh."""
    SPOOFED = 3
    """An insider's valid key claiming the slot sender's id (with its own or the victim's certificate)."""
    SPEED_JUMP = 4
    """The sender's own (compromised) key, its speed raised beyond ``a_max * age``."""
    POSITION_SHIFT = 5
    """The sender's own (compromised) key, its position moved ahead, inconsistent with the own detection."""


@dataclasses.dataclass
class Packets:
    """Packets put on links at one V2V step; each replaces the genuine packet of its link.

    Fields:
        link: bool ``(B, C, 3)``, the link carries an attacker's packet.
        claimed: int64 ``(B, C, 3)``, the vehicle slot the packet claims as sender.
        kind: int64 ``(B, C, 3)``, :class:`AttackKind` (-1 where no packet).
        payload, signature, certificate: one per True entry of ``link`` in ``np.nonzero`` order; a
            payload of ``None`` means the link's packet is lost (a jammer: :attr:`Attacker.deliver`).
    """

    link: np.ndarray
    claimed: np.ndarray
    kind: np.ndarray
    payload: list[bytes | None]
    signature: list[bytes]
    certificate: list[Certificate | None]


@dataclasses.dataclass
class Attacker:
    """Puts attacker packets (:class:`AttackKind`) on links; seeded and batched over the links.

    At every V2V step, each link ``(b, i, m)`` whose lane has a leader within ``comm_range`` carries an
    attacker's packet with probability ``rate`` (claiming that leader's id), its kind drawn uniformly from
    ``kinds``; kinds that need the claimed vehicle's key or old packets (replays, implausible content) fall
    back to :attr:`AttackKind.FORGED` where the leader is not a CAV or no older packet exists.
    ``deliver=False`` jams instead: the same links lose their packet (the no-message reference).
    """

    kinds: tuple[AttackKind, ...] = tuple(AttackKind)
    """Packet types to use."""
    rate: float = 0.2
    """Probability per link and V2V step of an attacker's packet."""
    seed: int = 0
    """Seed of the attacker's generator (and of its own Ed25519 key)."""
    replay_lag: int = 5  # [V2V steps]
    """Age of the authentic packet a replay re-sends."""
    speed_jump: float = 8.0  # [m/s]
    """Added to the claimed speed (SPEED_JUMP)."""
    position_shift: float = 25.0  # [m]
    """Added to the claimed position (POSITION_SHIFT)."""
    forged_accel: float = 2.0  # [m/s^2]
    """Acceleration a forged / spoofed report claims (a cooperative follower's feed-forward)."""
    deliver: bool = True
    """False: jam the chosen links instead (their packets are lost)."""

    def __post_init__(self) -> None:
        if not self.kinds or any(not isinstance(k, AttackKind) for k in self.kinds):
            raise ValueError(f"Attacker.kinds must be a non-empty tuple of AttackKind, got {self.kinds!r}")
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"Attacker.rate must be in [0, 1], got {self.rate!r}")
        if isinstance(self.replay_lag, bool) or not isinstance(self.replay_lag, int) or self.replay_lag < 1:
            raise ValueError(f"Attacker.replay_lag must be an int >= 1, got {self.replay_lag!r}")
        self._rng = np.random.default_rng([self.seed, 1])
        self._key = Ed25519PrivateKey.from_private_bytes(np.random.default_rng([self.seed, 2]).bytes(32))

    def _self_signed(self, vehicle: int) -> Certificate:
        unsigned = Certificate(vehicle, raw_public_bytes(self._key.public_key()), 0, NO_EXPIRY, b"")
        return dataclasses.replace(unsigned, signature=self._key.sign(unsigned.to_be_signed()))

    def packets(self, layer: AuthenticationLayer, state: Any, neighbours: Any, sender: np.ndarray) -> Packets:
        """The packets of this V2V step (the draws are the same for the same call sequence and states)."""
        channel = layer.channel
        c = channel.n_cav
        shape = layer._shape
        leaders, distance = ahead_candidates(state, neighbours, c, channel.road)
        target = (leaders >= 0) & (distance <= channel.config.comm_range) & (state.is_cav & state.valid)[:, :c, None]
        draws = self._rng.random(shape)
        kinds = np.asarray(self.kinds, dtype=np.int64)[self._rng.integers(len(self.kinds), size=shape)]
        link = target & (draws < self.rate)
        kind = np.where(link, kinds, -1)
        tick = channel.tick
        sent = tick - channel.config.latency_steps
        old = sent - self.replay_lag
        start = channel.episode_start
        payloads: list[bytes | None] = []
        signatures: list[bytes] = []
        certificates: list[Certificate | None] = []
        for b, i, m in zip(*np.nonzero(link)):
            j = int(leaders[b, i, m])
            k = int(kind[b, i, m])
            is_cav = j < c and bool(state.is_cav[b, j])
            has_old = is_cav and old >= start[b] and old > tick - channel.depth and sent >= start[b]
            needs_key = k in (
                AttackKind.SPEED_JUMP,
                AttackKind.POSITION_SHIFT,
                AttackKind.REPLAYED,
                AttackKind.REFRESHED,
            )
            if needs_key and not (has_old if k in (AttackKind.REPLAYED, AttackKind.REFRESHED) else is_cav):
                k = int(AttackKind.FORGED)
            if k == AttackKind.SPOOFED and c < 2:
                k = int(AttackKind.FORGED)
            if sent < start[b]:
                k = int(AttackKind.FORGED)
            kind[b, i, m] = k
            if not self.deliver:
                payloads.append(None)
                signatures.append(b"")
                certificates.append(None)
                continue
            victim = int(vehicle_id(b, j, layer.n_vehicles))
            if k in (AttackKind.REPLAYED, AttackKind.REFRESHED):
                payload, sig, cert = layer.signed_message(b, j, old)
                if k == AttackKind.REFRESHED:
                    record = decode_message(payload).copy()
                    record["seq"] = sent
                    record["timestamp"] = sent * layer.step_seconds
                    payload = record.tobytes()
            else:
                fields, vision = layer._content(max(sent, int(start[b])), np.array([b]), np.array([j]))
                fields = fields[0]
                if k in (AttackKind.FORGED, AttackKind.SPOOFED):
                    fields[STATE_INDEX["accel"]] = self.forged_accel
                    vision = np.zeros_like(vision)  # "the road is clear": no detections
                elif k == AttackKind.SPEED_JUMP:
                    fields[STATE_INDEX["speed"]] += self.speed_jump
                else:
                    fields[STATE_INDEX["s"]] = np.mod(
                        fields[STATE_INDEX["s"]] + self.position_shift, state.road_length[b]
                    )
                payload = encode_messages(
                    np.array([victim]), np.array([sent]), np.array([sent * layer.step_seconds]), fields[None], vision
                )[0]
                if k == AttackKind.FORGED:
                    cert = self._self_signed(victim)
                    sig = sign_message(self._key, payload)
                elif k == AttackKind.SPOOFED:
                    insider = 0 if j != 0 else 1
                    key, insider_cert = layer.key_of(b, insider)
                    sig = sign_message(key, payload)
                    cert = insider_cert if (b + i + m) % 2 == 0 else layer.key_of(b, j)[1]
                else:
                    key, cert = layer.key_of(b, j)
                    sig = sign_message(key, payload)
            payloads.append(payload)
            signatures.append(sig)
            certificates.append(cert)
        return Packets(
            link=link,
            claimed=np.where(link, leaders, -1),
            kind=kind,
            payload=payloads,
            signature=signatures,
            certificate=certificates,
        )
