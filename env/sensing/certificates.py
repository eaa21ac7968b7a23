"""V2V keys, certificates and signed message records (the crypto of :mod:`cavshield.env.sensing.authentication`).

A simulated :class:`CertificateAuthority` (seeded, so runs are reproducible) issues each CAV an Ed25519 key
pair (RFC 8032) and a :class:`Certificate` binding ``(vehicle_id, public key, validity)`` under the CA's own
Ed25519 signature; ``vehicle_id = b * N + j`` names vehicle slot ``j`` of episode ``b``. One broadcast is the
canonical little-endian record :data:`RECORD`; the sender signs :data:`DOMAIN` + record.
"""

from __future__ import annotations

import dataclasses
import struct
from typing import Any

import numpy as np
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from cavshield.env.sensing.detections import N_SLOTS
from cavshield.env.sensing.v2v import MESSAGE_FIELDS, VISION_FIELDS

#: Domain-separation prefix of every signed V2V record (a signature can never be reused out of context).
DOMAIN = b"cavshield-v2v-message-v1"
#: Domain-separation prefix of the CA's certificate signatures.
CERT_DOMAIN = b"cavshield-v2v-certificate-v1"
#: Canonical byte layout of one message (little-endian; ``state`` in MESSAGE_FIELDS order, ``vision`` in
#: VISION_FIELDS order per detection slot, booleans and lanes as float64).
RECORD = np.dtype(
    [
        ("sender", "<i8"),
        ("seq", "<i8"),
        ("timestamp", "<f8"),
        ("state", "<f8", (len(MESSAGE_FIELDS),)),
        ("vision", "<f8", (N_SLOTS, len(VISION_FIELDS))),
    ]
)
#: Last validity step of the certificates the CA issues by default (no expiry within a simulation). [V2V steps]
NO_EXPIRY = 2**62
#: Index of each :data:`cavshield.env.sensing.v2v.MESSAGE_FIELDS` entry in a record's ``state``.
STATE_INDEX = {name: k for k, name in enumerate(MESSAGE_FIELDS)}


def vehicle_id(batch_row: Any, slot: Any, n_vehicles: int) -> Any:
    """The vehicle id ``b * N + j`` of slot ``j`` of episode ``b`` (ids unique within a batch)."""
    return np.asarray(batch_row, dtype=np.int64) * int(n_vehicles) + np.asarray(slot, dtype=np.int64)


def raw_public_bytes(key: Ed25519PublicKey) -> bytes:
    return key.public_bytes(encoding=serialization.Encoding.Raw, format=serialization.PublicFormat.Raw)


@dataclasses.dataclass(frozen=True)
class Certificate:
    """A vehicle's certificate: the CA's signature over ``(vehicle_id, public_key, not_before, not_after)``.

    Fields:
        vehicle_id: the id the key is bound to (:func:`vehicle_id`).
        public_key: raw Ed25519 public key (32 bytes).
        not_before, not_after: validity, inclusive. [V2V steps]
        signature: the issuer's Ed25519 signature over :meth:`to_be_signed` (64 bytes).
    """

    vehicle_id: int
    public_key: bytes
    not_before: int
    not_after: int
    signature: bytes

    def to_be_signed(self) -> bytes:
        """The bytes the issuer signs: domain, id, key, validity."""
        return CERT_DOMAIN + struct.pack("<q32sqq", self.vehicle_id, self.public_key, self.not_before, self.not_after)


class CertificateAuthority:
    """Simulated CA: seeded Ed25519 keys per vehicle id, certificates signed by the CA key.

    Keys are derived from ``(seed, vehicle_id)`` so that every run with the same seed uses the same keys
    (reproducible simulation; a real CA draws them from a secure generator). ``issue`` caches: one key per id.
    """

    def __init__(self, seed: int = 0) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"CertificateAuthority.seed must be an int >= 0, got {seed!r}")
        self.seed = int(seed)
        self._key = Ed25519PrivateKey.from_private_bytes(np.random.default_rng([self.seed, 2**32]).bytes(32))
        self.public_key = self._key.public_key()
        self._issued: dict[int, tuple[Ed25519PrivateKey, Certificate]] = {}

    def issue(self, vehicle: int) -> tuple[Ed25519PrivateKey, Certificate]:
        """The key pair and certificate of ``vehicle`` (a :func:`vehicle_id`), valid from step 0 on."""
        vehicle = int(vehicle)
        if vehicle < 0:
            raise ValueError(f"CertificateAuthority.issue: vehicle id must be >= 0, got {vehicle}")
        if vehicle not in self._issued:
            key = Ed25519PrivateKey.from_private_bytes(np.random.default_rng([self.seed, vehicle]).bytes(32))
            unsigned = Certificate(vehicle, raw_public_bytes(key.public_key()), 0, NO_EXPIRY, b"")
            cert = dataclasses.replace(unsigned, signature=self._key.sign(unsigned.to_be_signed()))
            self._issued[vehicle] = (key, cert)
        return self._issued[vehicle]

    def verify_certificate(self, cert: Certificate, now: int) -> bool:
        """The CA signed ``cert`` and ``not_before <= now <= not_after``."""
        if not cert.not_before <= now <= cert.not_after:
            return False
        try:
            self.public_key.verify(cert.signature, cert.to_be_signed())
        except InvalidSignature:
            return False
        return True


def encode_messages(
    sender: np.ndarray, seq: np.ndarray, timestamp: np.ndarray, state: np.ndarray, vision: np.ndarray
) -> list[bytes]:
    """Canonical records (:data:`RECORD`) of ``P`` messages; ``state (P, 8)``, ``vision (P, N_SLOTS, 8)``."""
    records = np.zeros(len(sender), dtype=RECORD)
    records["sender"] = sender
    records["seq"] = seq
    records["timestamp"] = timestamp
    records["state"] = state
    records["vision"] = vision
    raw = records.tobytes()
    size = RECORD.itemsize
    return [raw[k * size : (k + 1) * size] for k in range(len(records))]


def decode_message(payload: bytes) -> np.ndarray:
    """The :data:`RECORD` of one encoded message (raises ``ValueError`` on a wrong length)."""
    if len(payload) != RECORD.itemsize:
        raise ValueError(f"decode_message: payload must have {RECORD.itemsize} bytes, got {len(payload)}")
    return np.frombuffer(payload, dtype=RECORD)[0]


def sign_message(key: Ed25519PrivateKey, payload: bytes) -> bytes:
    """Ed25519 signature (64 bytes) over :data:`DOMAIN` + ``payload``."""
    return key.sign(DOMAIN + payload)


def verify_signature(public_key: bytes, signature: bytes, payload: bytes) -> bool:
    """The Ed25519 ``signature`` over :data:`DOMAIN` + ``payload`` verifies under the raw ``public_key``."""
    try:
        Ed25519PublicKey.from_public_bytes(public_key).verify(signature, DOMAIN + payload)
    except (InvalidSignature, ValueError):
        return False
    return True
