"""Authenticated, plausible V2V: signatures, a replay window and plausibility checks between channel and readers.

Model (``docs/design.md`` "Shared information (V2V)"; in the spirit of IEEE 1609.2, the security services
of WAVE / DSRC, and of the plausibility checks of ETSI TS 103 759 misbehaviour detection):

* **Certificates.** A simulated :class:`CertificateAuthority` (seeded, so runs are reproducible) issues each
  CAV an Ed25519 key pair (RFC 8032, ``cryptography.hazmat.primitives.asymmetric.ed25519``) and a
  :class:`Certificate` binding ``(vehicle_id, public key, validity)`` under the CA's own Ed25519 signature.
  ``vehicle_id = b * N + j`` names vehicle slot ``j`` of episode ``b`` (:func:`vehicle_id`).
* **Messages.** One broadcast is the canonical little-endian record :data:`RECORD` of its fields: sender
  id, sequence number, timestamp, state (:data:`cavshield.env.sensing.v2v.MESSAGE_FIELDS`, the behaviour
  action included: the sender's commitment) and shared content (its processed vision,
  ``N_SLOTS x`` :data:`cavshield.env.sensing.v2v.VISION_FIELDS`). The sequence number is the V2V step
  index of the send (one broadcast per step, so it grows by one per broadcast of a sender); the timestamp
  is ``seq * step_seconds``. The sender signs :data:`DOMAIN` + record; the packet carries its certificate.
* **Reception** (:meth:`AuthenticationLayer.filter`, called by :meth:`cavshield.env.sensing.v2v.V2VChannel.step`
  for the packets that arrive on the ``(B, C, 3)`` links at a step). A packet is *accepted* iff

  1. its certificate verifies under the CA key and is valid at the reception step;
  2. the certificate's vehicle id equals the id the packet claims and the one in its record;
  3. the Ed25519 signature verifies over the record;
  4. replay window, per (receiver, sender): ``seq`` greater than the last accepted one and
     ``0 <= now - timestamp <= freshness_steps * step_seconds`` (freshness bound; by default the channel's
     latency, which is deterministic here, so a packet that arrives older is a replay or a relay);
  5. plausibility (:func:`plausible`, vectorised over the links) against the receiver's own sensors and
     kinematics.

  A rejected packet counts as lost: the link keeps the last accepted message of the same sender (aging)
  or is empty, exactly as after packet loss, so every reader (observation, cooperative feed-forward, the
  shield's use of messages) falls back to its own sensors and ``b_other`` for that neighbour by itself.

  Crypto is per message (inherent). Each message a sender broadcasts is signed once, when some receiver
  first receives it (messages are lazy, :mod:`cavshield.env.sensing.v2v`: one nobody receives is never
  built), and verified once: results are cached per (sender, send step), the same bytes every receiver
  gets. ``V2VConfig.authenticate`` switches the layer on; with it off nothing is signed or checked.

Plausibility (:func:`plausible`). With ``a_up`` / ``a_dn`` the largest acceleration / braking of any vehicle
(:class:`PlausibilityBounds`) and ``τ`` the message's age [s], a vehicle that was at ``s`` with speed
``v`` is now within ``[s + D_brake(v, a_dn, τ), s + v τ + a_up τ² / 2]`` (``D_brake`` the braking
travel, stopping included) with speed within ``[v - a_dn τ, v + a_up τ]``. The receiver checks, for the
sender slot's lane:

* own detection (the sensors' ahead slot of that lane within ``sensor_range``): the predicted arc
  offset to the receiver must contain the detected one and the predicted speed the detected speed,
  both widened by the sensor's error bound and a float tolerance; no detection: the claimed vehicle
  must be able to lie beyond ``sensor_range`` (else the sensor would see it);
* the last accepted message of the same sender to this receiver: position and speed reachable from it
  over the time between the two (a speed jump beyond ``a · Δt`` is rejected even out of sensor range);
* finite fields, ``speed >= 0``, ``-a_dn <= accel <= a_up``.

The own detection is evaluated on the sensors' geometry (ground truth within range, as the oracle
feature source measures it); a noisy sensor lies within its error bound of it, which the tolerance
covers. The lateral position is not checked.

An attacker model (:class:`Attacker`, :class:`AttackKind`) puts packets on links, replacing the genuine
packet of the link at that step: forged (self-made certificate), replayed (an authentic old packet
verbatim), refreshed replay (an old packet with a rewritten header), spoofed id (an insider's valid
key and certificate claiming another vehicle's id) and implausible content under the sender's own
(compromised) key. With ``verify=False`` the packets are trusted (the negative control): their content
reaches the readers.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from typing import Any

import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from cavshield.env.sensing.attacks import Attacker, AttackKind
from cavshield.env.sensing.certificates import (
    RECORD,
    STATE_INDEX,
    Certificate,
    CertificateAuthority,
    decode_message,
    encode_messages,
    sign_message,
    vehicle_id,
    verify_signature,
)
from cavshield.env.sensing.detections import N_SLOTS
from cavshield.env.sensing.plausibility import PlausibilityBounds, plausible
from cavshield.env.sensing.sensors import SensorConfig, ahead_candidates
from cavshield.env.sensing.v2v import MESSAGE_FIELDS, N_SENDERS, VISION_FIELDS
from cavshield.shield.params import ShieldParams

#: Float tolerance of the timestamp comparisons (timestamps are multiples of the V2V step). [s]
TIME_TOLERANCE = 1e-9


class Rejection(enum.IntEnum):
    """Why a packet was rejected (first failing check, in the order of the module docstring)."""

    CERTIFICATE = 0
    IDENTITY = 1
    SIGNATURE = 2
    REPLAY = 3
    IMPLAUSIBLE = 4


class AuthenticationLayer:
    """The layer between a :class:`cavshield.env.sensing.v2v.V2VChannel` and its readers (module docstring).

    Args:
        channel: the channel (``channel.guard`` is set to this layer).
        bounds: :class:`PlausibilityBounds`.
        step_seconds: length of one V2V step (``period_steps * dt``). [s]
        ca: the certificate authority (default: seeded with 0).
        verify: check packets (True) or trust them (False: the negative control of an attack).
        attacker: optional :class:`Attacker`.
        vision_at: the senders' processed vision at a V2V step (signed with the state); None signs zeros.
        freshness_steps: largest age of an arriving packet (default: the channel's latency, which is
            deterministic, so an older packet is a replay or a relay). [V2V steps]

    Counters (``counts``): ``verified`` / ``signed`` messages, ``rejected_<reason>`` per :class:`Rejection`,
    ``attack_<kind>`` packets put on links and ``accepted_<kind>`` of them accepted, ``crypto_seconds`` (CPU time
    in encoding + Ed25519).
    """

    def __init__(
        self,
        channel: Any,
        bounds: PlausibilityBounds,
        step_seconds: float,
        ca: CertificateAuthority | None = None,
        verify: bool = True,
        attacker: Attacker | None = None,
        vision_at: Any = None,
        freshness_steps: int | None = None,
    ) -> None:
        if not isinstance(bounds, PlausibilityBounds):
            raise ValueError(f"AuthenticationLayer.bounds must be PlausibilityBounds, got {bounds!r}")
        if not (isinstance(step_seconds, (int, float)) and math.isfinite(step_seconds) and step_seconds > 0):
            raise ValueError(f"AuthenticationLayer.step_seconds must be a number > 0, got {step_seconds!r}")
        latency = channel.config.latency_steps
        freshness_steps = latency if freshness_steps is None else freshness_steps
        if isinstance(freshness_steps, bool) or not isinstance(freshness_steps, int) or freshness_steps < latency:
            raise ValueError(
                f"AuthenticationLayer.freshness_steps must be an int >= latency_steps ({latency}), got {freshness_steps!r}"
            )
        self.freshness_steps = freshness_steps
        self.channel = channel
        self.bounds = bounds
        self.step_seconds = float(step_seconds)
        self.ca = CertificateAuthority(0) if ca is None else ca
        self.verify = bool(verify)
        self.attacker = attacker
        self.vision_at = vision_at
        self.counts: dict[str, float] = {"verified": 0, "signed": 0, "crypto_seconds": 0.0}
        for reason in Rejection:
            self.counts[f"rejected_{reason.name.lower()}"] = 0
        for kind in AttackKind:
            self.counts[f"attack_{kind.name.lower()}"] = 0
            self.counts[f"accepted_{kind.name.lower()}"] = 0
        self._signed: dict[tuple[int, int, int], tuple[bytes, bytes]] = {}
        self._verified: dict[tuple[int, bytes, bytes], int] = {}
        self._cert_ok: dict[bytes, bool] = {}
        self._shape: tuple[int, int, int] | None = None
        channel.guard = self

    # --- state ------------------------------------------------------------------------------------------
    def _allocate(self, n_vehicles: int) -> None:
        b, c = self.channel.batch_size, self.channel.n_cav
        self.n_vehicles = int(n_vehicles)
        self._shape = (b, c, N_SENDERS)
        self._last_seq = np.full((b, c, n_vehicles), -1, dtype=np.int64)
        self._last_s = np.zeros((b, c, n_vehicles))
        self._last_speed = np.zeros((b, c, n_vehicles))
        self._last_stamp = np.zeros((b, c, n_vehicles))
        self._ov_active = np.zeros(self._shape, dtype=bool)
        self._ov_sender = np.full(self._shape, -1, dtype=np.int64)
        self._ov_tick = np.zeros(self._shape, dtype=np.int64)
        self._ov_state = np.zeros(self._shape + (len(MESSAGE_FIELDS),))
        self._ov_vision = np.zeros(self._shape + (N_SLOTS, len(VISION_FIELDS)))

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Forget the replay windows and trusted attacker content of the episodes ``rows`` (all when None)."""
        if self._shape is None:
            return
        rows = slice(None) if rows is None else np.asarray(rows, dtype=bool)
        self._last_seq[rows] = -1
        self._ov_active[rows] = False
        tick = self.channel.tick
        oldest = tick - self.channel.depth
        for key in [k for k in self._signed if k[2] <= oldest]:
            del self._signed[key]

    # --- keys and genuine messages ------------------------------------------------------------------------
    def key_of(self, b: int, j: int) -> tuple[Ed25519PrivateKey, Certificate]:
        """Key and certificate of vehicle slot ``j`` of episode ``b`` (issued by the CA on first use)."""
        return self.ca.issue(int(vehicle_id(b, j, self.n_vehicles)))

    def _content(
        self, tick: int, rows: np.ndarray, slots: np.ndarray, with_vision: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """State ``(P, 8)`` and vision ``(P, N_SLOTS, 8)`` of the messages of ``(rows, slots)`` sent at ``tick``."""
        state, _ = self.channel.history(tick)
        fields = np.stack([getattr(state, name)[rows, slots].astype(np.float64) for name in MESSAGE_FIELDS], -1)
        vision = np.zeros((len(rows), N_SLOTS, len(VISION_FIELDS)))
        if self.vision_at is not None and with_vision:
            det = self.vision_at(tick)
            cav = slots < self.channel.n_cav
            r, j = rows[cav], slots[cav]
            vision[cav] = np.stack([getattr(det, name)[r, j].astype(np.float64) for name in VISION_FIELDS], -1)
            vision[cav] *= vision[cav][..., :1]  # zero where no detection (VISION_FIELDS[0] = present)
        return fields, vision

    def sign_messages(self, tick: int, rows: np.ndarray, slots: np.ndarray) -> None:
        """Sign (once, batched encoding) the messages vehicles ``(rows, slots)`` broadcast at V2V step ``tick``."""
        todo = [(int(b), int(j)) for b, j in zip(rows, slots) if (int(b), int(j), int(tick)) not in self._signed]
        if not todo:
            return
        rows_t, slots_t = np.array([t[0] for t in todo]), np.array([t[1] for t in todo])
        fields, vision = self._content(tick, rows_t, slots_t)
        n = len(todo)
        payloads = encode_messages(
            vehicle_id(rows_t, slots_t, self.n_vehicles),
            np.full(n, tick),
            np.full(n, tick * self.step_seconds),
            fields,
            vision,
        )
        for (b, j), payload in zip(todo, payloads):
            key = self.key_of(b, j)[0]
            began = time.process_time()
            self._signed[(b, j, int(tick))] = (payload, sign_message(key, payload))
            self.counts["crypto_seconds"] += time.process_time() - began
        self.counts["signed"] += n

    def signed_message(self, b: int, j: int, tick: int) -> tuple[bytes, bytes, Certificate]:
        """The message vehicle ``(b, j)`` broadcast at V2V step ``tick``: record, signature, certificate."""
        self.sign_messages(tick, np.array([b]), np.array([j]))
        payload, signature = self._signed[(int(b), int(j), int(tick))]
        return payload, signature, self.key_of(b, j)[1]

    def _check(self, b: int, claimed: int, payload: bytes, signature: bytes, cert: Certificate | None) -> int:
        """-1 if the packet passes checks 1-3 of the module docstring, else the :class:`Rejection` code."""
        if cert is None:
            return int(Rejection.CERTIFICATE)
        cache = (
            int(vehicle_id(b, claimed, self.n_vehicles)),
            payload,
            signature + cert.to_be_signed() + cert.signature,
        )
        if cache in self._verified:
            return self._verified[cache]
        began = time.process_time()
        record = decode_message(payload)
        tbs = cert.to_be_signed() + cert.signature
        if tbs not in self._cert_ok:
            self._cert_ok[tbs] = self.ca.verify_certificate(cert, self.channel.tick)
        if not self._cert_ok[tbs]:
            result = int(Rejection.CERTIFICATE)
        elif not cert.vehicle_id == int(record["sender"]) == int(vehicle_id(b, claimed, self.n_vehicles)):
            result = int(Rejection.IDENTITY)
        elif not verify_signature(cert.public_key, signature, payload):
            result = int(Rejection.SIGNATURE)
        else:
            result = -1
        self.counts["crypto_seconds"] += time.process_time() - began
        self.counts["verified"] += 1
        self._verified[cache] = result
        if len(self._verified) > 16 * max(1, np.prod(self._shape)):
            self._verified.clear()  # bounded: only recent messages recur
        return result

    # --- the channel's hook -----------------------------------------------------------------------------
    def filter(
        self,
        channel: Any,
        state: Any,
        neighbours: Any,
        sender: np.ndarray,
        success: np.ndarray,
        rows: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Accept or reject the packets arriving at this step (module docstring).

        Args:
            channel: the channel (already advanced to this step, the state recorded).
            state, neighbours: ground truth at this step (the receivers' own sensors).
            sender: int64 ``(B, C, 3)`` the link's genuine sender (-1 none).
            success: bool ``(B, C, 3)`` the genuine packet arrived (not lost).
            rows: bool ``(B,)`` episodes of a restart step, or None (all).

        Returns:
            ``(accepted (B, C, 3) bool, claimed sender (B, C, 3) int64, claimed send step (B, C, 3) int64)``.
        """
        if self._shape is None:
            self._allocate(state.shape[1])
        tick = channel.tick
        sent = tick - channel.config.latency_steps
        live = np.ones(channel.batch_size, dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        genuine = success & live[:, None, None]
        claimed = sender.copy()
        seq = np.full(self._shape, sent, dtype=np.int64)
        stamp = seq * self.step_seconds
        code = np.full(self._shape, -1, dtype=np.int64)  # Rejection of checks 1-3, -1 passed
        kind = np.full(self._shape, -1, dtype=np.int64)
        attacked = np.zeros(self._shape, dtype=bool)
        content = np.zeros(self._shape + (len(MESSAGE_FIELDS),))
        vision = np.zeros(self._shape + (N_SLOTS, len(VISION_FIELDS)))
        packets = None if self.attacker is None else self.attacker.packets(self, state, neighbours, sender)
        if packets is not None:
            attacked = packets.link & live[:, None, None]
            genuine &= ~packets.link
            entries = list(zip(*np.nonzero(packets.link)))
            for (b, i, m), payload, sig, cert in zip(entries, packets.payload, packets.signature, packets.certificate):
                if not live[b] or payload is None:
                    attacked[b, i, m] = False  # a jammed link: the packet is lost
                    continue
                record = decode_message(payload)
                claimed[b, i, m] = packets.claimed[b, i, m]
                kind[b, i, m] = packets.kind[b, i, m]
                seq[b, i, m] = record["seq"]
                stamp[b, i, m] = record["timestamp"]
                content[b, i, m] = record["state"]
                vision[b, i, m] = record["vision"]
                if self.verify:
                    code[b, i, m] = self._check(b, claimed[b, i, m], payload, sig, cert)
            for k in AttackKind:
                self.counts[f"attack_{k.name.lower()}"] += int(np.count_nonzero(attacked & (kind == int(k))))
        if genuine.any():
            gb, gi, gm = np.nonzero(genuine)
            gj = sender[gb, gi, gm]
            fields, _ = self._content(sent, gb, gj, with_vision=False)
            content[gb, gi, gm] = fields
            if self.verify:  # once per distinct message (sender, send step), shared by its receivers
                pairs, where = np.unique(gb * self.n_vehicles + gj, return_inverse=True)
                self.sign_messages(sent, pairs // self.n_vehicles, pairs % self.n_vehicles)
                result = np.empty(len(pairs), dtype=np.int64)
                for k, pair in enumerate(pairs):
                    b, j = divmod(int(pair), self.n_vehicles)
                    result[k] = self._check(b, j, *self.signed_message(b, j, sent))
                code[gb, gi, gm] = result[where.ravel()]
        arriving = genuine | attacked
        if not self.verify:
            accepted = arriving
        else:
            accepted = arriving & (code < 0)
            b_idx = np.arange(self._shape[0])[:, None, None]
            i_idx = np.arange(self._shape[1])[None, :, None]
            j = np.clip(claimed, 0, self.n_vehicles - 1)
            last = self._last_seq[b_idx, i_idx, j]
            now = tick * self.step_seconds
            age = now - stamp
            fresh = (age >= -TIME_TOLERANCE) & (age <= self.freshness_steps * self.step_seconds + TIME_TOLERANCE)
            window = fresh & (seq > last) & (claimed >= 0)
            code = np.where(accepted & ~window, int(Rejection.REPLAY), code)
            accepted &= window
            ok = self._plausible(state, neighbours, claimed, age, content, last >= 0, j, stamp)
            code = np.where(accepted & ~ok, int(Rejection.IMPLAUSIBLE), code)
            accepted &= ok
            for reason in Rejection:
                self.counts[f"rejected_{reason.name.lower()}"] += int(
                    np.count_nonzero(arriving & (code == int(reason)))
                )
            ab, ai, am = np.nonzero(accepted)
            aj = j[ab, ai, am]
            self._last_seq[ab, ai, aj] = seq[ab, ai, am]
            self._last_s[ab, ai, aj] = content[ab, ai, am, STATE_INDEX["s"]]
            self._last_speed[ab, ai, aj] = content[ab, ai, am, STATE_INDEX["speed"]]
            self._last_stamp[ab, ai, aj] = stamp[ab, ai, am]
        for k in AttackKind:
            self.counts[f"accepted_{k.name.lower()}"] += int(np.count_nonzero(accepted & attacked & (kind == int(k))))
        trusted = accepted & attacked
        self._ov_active = np.where(accepted, trusted, self._ov_active)
        self._ov_sender = np.where(trusted, claimed, self._ov_sender)
        self._ov_tick = np.where(trusted, seq, self._ov_tick)
        self._ov_state = np.where(trusted[..., None], content, self._ov_state)
        self._ov_vision = np.where(trusted[..., None, None], vision, self._ov_vision)
        return accepted, claimed, seq

    def _plausible(
        self,
        state: Any,
        neighbours: Any,
        claimed: np.ndarray,
        age: np.ndarray,
        content: np.ndarray,
        prev_valid: np.ndarray,
        j: np.ndarray,
        stamp: np.ndarray,
    ) -> np.ndarray:
        """:func:`plausible` for every link ``(B, C, 3)`` (own detection of the slot's lane, last accepted message)."""
        c = self.channel.n_cav
        leaders, distance = ahead_candidates(state, neighbours, c, self.channel.road)
        b_idx = np.arange(self._shape[0])[:, None, None]
        i_idx = np.arange(c)[None, :, None]
        k = neighbours.n_lanes
        lane3 = state.lane[:, :c, None] + np.array([0, -1, 1])
        gap = neighbours.leader_gap[b_idx, i_idx, np.clip(lane3, 0, k - 1)]
        lead = np.maximum(leaders, 0)
        arc = gap + 0.5 * (state.length[:, :c, None] + state.length[b_idx, lead])
        detected = (leaders >= 0) & (distance <= self.bounds.sensor_range)
        last_stamp = self._last_stamp[b_idx, i_idx, j]
        return plausible(
            self.bounds,
            state.s[:, :c, None],
            state.road_length[:, None, None],
            age,
            content[..., STATE_INDEX["s"]],
            content[..., STATE_INDEX["speed"]],
            content[..., STATE_INDEX["accel"]],
            detected,
            np.where(detected, arc, 0.0),
            np.where(detected, state.speed[b_idx, lead], 0.0),
            prev_valid,
            stamp - last_stamp,
            self._last_s[b_idx, i_idx, j],
            self._last_speed[b_idx, i_idx, j],
        )

    # --- the readers' side ------------------------------------------------------------------------------
    def overridden(self) -> np.ndarray:
        """bool ``(B, C, 3)``: the link holds attacker content that was accepted (trusted)."""
        if self._shape is None:
            return np.zeros((self.channel.batch_size, self.channel.n_cav, N_SENDERS), dtype=bool)
        held_sender, held_tick = self.channel.held()
        return self._ov_active & (held_sender >= 0) & (held_sender == self._ov_sender) & (held_tick == self._ov_tick)

    def override_field(self, name: str, value: np.ndarray) -> np.ndarray:
        """``value`` ``(B, C, 3)`` of message field ``name`` with the trusted attacker content where held."""
        return np.where(self.overridden(), self._ov_state[..., STATE_INDEX[name]], value)

    def apply(self, received: Any) -> Any:
        """:class:`cavshield.env.sensing.v2v.Received` with the trusted attacker content where held."""
        active = self.overridden()
        if not active.any():
            return received
        fields = {}
        for name in MESSAGE_FIELDS:
            value = np.where(active, self._ov_state[..., STATE_INDEX[name]], getattr(received, name))
            fields[name] = value.astype(getattr(received, name).dtype)
        shared = {}
        present = active[..., None] & (self._ov_vision[..., 0] > 0.5)
        for k, name in enumerate(VISION_FIELDS):
            old = getattr(received.vision, name)
            new = present if k == 0 else np.where(present, self._ov_vision[..., k], 0).astype(old.dtype)
            shared[name] = np.where(active[..., None], new, old)
        return dataclasses.replace(received, vision=dataclasses.replace(received.vision, **shared), **fields)


def protect(
    channel: Any,
    params: ShieldParams,
    sensors: SensorConfig,
    step_seconds: float,
    vision_at: Any = None,
    attacker: Attacker | None = None,
    verify: bool | None = None,
    ca: CertificateAuthority | None = None,
) -> AuthenticationLayer:
    """Attach an :class:`AuthenticationLayer` to ``channel`` (``verify`` defaults to ``config.authenticate``)."""
    verify = channel.config.authenticate if verify is None else verify
    return AuthenticationLayer(
        channel,
        PlausibilityBounds.from_shield(params, sensors),
        step_seconds,
        ca=ca,
        verify=verify,
        attacker=attacker,
        vision_at=vision_at,
    )


def crypto_cost(messages: int = 200, seed: int = 0) -> dict[str, float]:
    """Median CPU time per message [µs] of encoding + Ed25519 signing and of checks 1-3 (uncached)."""
    ca = CertificateAuthority(seed)
    key, cert = ca.issue(1)
    rng = np.random.default_rng(seed)
    payloads = encode_messages(
        np.ones(messages, dtype=np.int64),
        np.arange(messages),
        np.arange(messages) * 0.1,
        rng.random((messages, len(MESSAGE_FIELDS))),
        rng.random((messages, N_SLOTS, len(VISION_FIELDS))),
    )
    sign_t, verify_t, cert_t = [], [], []
    signatures = []
    for payload in payloads:
        began = time.process_time()
        signatures.append(sign_message(key, payload))
        sign_t.append(time.process_time() - began)
    for payload, sig in zip(payloads, signatures):
        began = time.process_time()
        ok = verify_signature(cert.public_key, sig, payload)
        verify_t.append(time.process_time() - began)
        began = time.process_time()
        ok &= ca.verify_certificate(cert, 0)
        cert_t.append(time.process_time() - began)
        if not ok:
            raise RuntimeError("crypto_cost: a genuine message failed to verify")
    return {
        "sign_us": 1e6 * float(np.median(sign_t)),
        "verify_us": 1e6 * float(np.median(verify_t)),
        "certificate_us": 1e6 * float(np.median(cert_t)),
        "record_bytes": float(RECORD.itemsize),
    }


def channel_cost(batch_size: int = 64, steps: int = 20, seed: int = 0) -> dict[str, float]:
    """CPU time per V2V step [s] of the plain channel and of the authenticated one, on the same freeway state.

    Both step a :class:`cavshield.env.sensing.v2v.V2VChannel` (numpy link update, the path the layer uses)
    ``steps`` times on one freeway state (30 vehicles, half CAVs; the state is held fixed, the messages
    are new every step). Returns ``{"plain_step_s", "authenticated_step_s", "ratio", "messages_per_step",
    "crypto_share"}`` (medians; ``crypto_share``: fraction of the authenticated step spent in Ed25519).
    """
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
    from cavshield.env.sensing.v2v import V2VChannel, V2VConfig

    freeway = FreewayConfig(n_vehicles=30, cav_ratio=0.5, density=0.45)
    rng = np.random.default_rng(seed)
    state = initial_state(freeway, batch_size, rng)
    neighbours = find_neighbours(state, freeway.n_lanes)
    out: dict[str, float] = {}
    for name, guarded in (("plain_step_s", False), ("authenticated_step_s", True)):
        channel = V2VChannel(V2VConfig(authenticate=guarded), batch_size, freeway.n_cav, backend="numpy")
        layer = protect(channel, freeway.shield, SensorConfig(), 0.1) if guarded else None
        channel.step(state, neighbours, rng)
        if layer is not None:
            layer.counts.update(verified=0, crypto_seconds=0.0)
        times = []
        for _ in range(steps):
            began = time.process_time()
            channel.step(state, neighbours, rng)
            times.append(time.process_time() - began)
        out[name] = float(np.median(times))
        if layer is not None:
            out["messages_per_step"] = layer.counts["verified"] / steps
            out["crypto_share"] = layer.counts["crypto_seconds"] / max(sum(times), 1e-12)
    out["ratio"] = out["authenticated_step_s"] / out["plain_step_s"]
    return out
