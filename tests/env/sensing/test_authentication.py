"""Authenticated, plausible V2V (cavshield.env.sensing.authentication): crypto, plausibility, attacks in closed loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.scenarios.freeway import FreewayConfig
from cavshield.env.sensing.attacks import Attacker, AttackKind
from cavshield.env.sensing.authentication import AuthenticationLayer, Rejection, crypto_cost, protect
from cavshield.env.sensing.certificates import (
    RECORD,
    CertificateAuthority,
    decode_message,
    encode_messages,
    sign_message,
    verify_signature,
)
from cavshield.env.sensing.observation_layout import ObservationConfig
from cavshield.env.sensing.plausibility import PlausibilityBounds, plausible
from cavshield.env.sensing.v2v import MESSAGE_FIELDS, V2VChannel, V2VConfig
from cavshield.env.simulator import SimConfig
from cavshield.env.vehicles.cooperative import CooperativeParams, LeaderBroadcast

# ------------------------------------------------------------------------------------------------- crypto


def _payload(seq: int = 3) -> bytes:
    rng = np.random.default_rng(seq)
    return encode_messages(
        np.array([7]), np.array([seq]), np.array([seq * 0.1]), rng.random((1, 8)), rng.random((1, 6, 8))
    )[0]


def test_certificate_binds_id_and_key():
    """A CA certificate verifies; one with another key, another id or outside its validity does not."""
    ca = CertificateAuthority(seed=1)
    key, cert = ca.issue(5)
    assert ca.verify_certificate(cert, now=10)
    other_key, _ = ca.issue(6)
    assert not ca.verify_certificate(dataclasses.replace(cert, vehicle_id=6), now=10)
    assert not ca.verify_certificate(dataclasses.replace(cert, public_key=ca.issue(6)[1].public_key), now=10)
    assert not ca.verify_certificate(dataclasses.replace(cert, not_after=9), now=10)
    assert not CertificateAuthority(seed=2).verify_certificate(cert, now=10)  # another CA
    # Same seed, same keys (reproducible runs); another seed, other keys.
    assert CertificateAuthority(seed=1).issue(5)[1] == cert
    assert CertificateAuthority(seed=3).issue(5)[1].public_key != cert.public_key


def test_message_round_trip_and_signature():
    """Encoding is canonical (fixed size, decodes to the fields); a signature fails on any changed byte or key."""
    payload = _payload()
    assert len(payload) == RECORD.itemsize == 3 * 8 + 8 * 8 + 6 * 8 * 8
    record = decode_message(payload)
    assert int(record["sender"]) == 7 and int(record["seq"]) == 3
    ca = CertificateAuthority(0)
    key, cert = ca.issue(7)
    sig = sign_message(key, payload)
    assert verify_signature(cert.public_key, sig, payload)
    tampered = bytearray(payload)
    tampered[40] ^= 1
    assert not verify_signature(cert.public_key, sig, bytes(tampered))
    assert not verify_signature(ca.issue(8)[1].public_key, sig, payload)
    with pytest.raises(ValueError, match="payload"):
        decode_message(payload[:-1])


def test_crypto_cost_is_measured():
    """crypto_cost returns positive per-message figures for signing, verification and the certificate check."""
    cost = crypto_cost(messages=20)
    assert cost["sign_us"] > 0 and cost["verify_us"] > 0 and cost["certificate_us"] > 0
    assert cost["record_bytes"] == RECORD.itemsize


# ------------------------------------------------------------------------------------------------- plausibility

BOUNDS = PlausibilityBounds(accel_max=2.0, brake_max=6.0, sensor_range=100.0)


def _check(shape=(), **overrides):
    """plausible() for a leader 30 m ahead at 20 m/s, message 0.1 s old, detected exactly where it drove."""
    tau = 0.1
    args = dict(
        receiver_s=np.full(shape, 100.0),
        ring=np.full(shape, 1000.0),
        age=np.full(shape, tau),
        msg_s=np.full(shape, 128.0),  # then 28 m ahead; it drove 20 * 0.1 = 2 m since: 30 m now
        msg_speed=np.full(shape, 20.0),
        msg_accel=np.zeros(shape),
        detected=np.full(shape, True),
        detected_arc=np.full(shape, 30.0),
        detected_speed=np.full(shape, 20.0),
        prev_valid=np.full(shape, False),
        prev_dt=np.full(shape, 0.1),
        prev_s=np.zeros(shape),
        prev_speed=np.zeros(shape),
    )
    args.update({k: np.broadcast_to(np.asarray(v, dtype=type(args[k].flat[0])), shape) for k, v in overrides.items()})
    return plausible(BOUNDS, **args)


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_plausible_accepts_the_truth(shape):
    """A message whose vehicle is detected where constant speed takes it is plausible, for any batch shape."""
    ok = _check(shape)
    assert ok.shape == shape and np.all(ok)


def test_plausible_position_window():
    """Detected arc must lie in [28 + D_brake, 28 + 2 + a tau^2/2]: 28 + 2 - 6*0.01/2 = 29.97 .. 30.01 m."""
    assert _check(detected_arc=29.971)
    assert _check(detected_arc=30.0099)
    assert not _check(detected_arc=29.96)  # would need braking harder than 6 m/s^2
    assert not _check(detected_arc=30.02)  # would need accelerating harder than 2 m/s^2
    assert not _check(detected_arc=55.0)  # a position 25 m off the own detection


def test_plausible_speed_jump():
    """A claimed speed more than a_max tau away from the detected speed is rejected (tau = 0.1 s)."""
    assert _check(detected_speed=20.19)  # within 20 + 2 * 0.1 = 20.2
    assert not _check(detected_speed=20.21)
    assert not _check(msg_speed=28.0, detected_speed=20.0)
    assert _check(detected_speed=19.41) and not _check(detected_speed=19.39)  # 20 - 6 * 0.1 = 19.4


def test_plausible_undetected_vehicle_inside_range():
    """No own detection: a claim inside the sensor range (hypot(hi, 8 m) < 100 m) is rejected, beyond it accepted."""
    assert not _check(detected=False)
    assert _check(detected=False, msg_s=200.0)


def test_plausible_chain_with_previous_message():
    """Against the last accepted message of the sender (0.1 s before): speed jumps and teleports are rejected."""
    base = dict(detected=False, msg_s=200.0, prev_valid=True, prev_s=198.0, prev_speed=20.0)
    assert _check(**base)
    assert not _check(**{**base, "msg_speed": 30.0})
    assert not _check(**{**base, "prev_s": 180.0})


def test_plausible_rejects_non_finite_and_bad_accel():
    """NaN, negative speed and an acceleration outside [-a_dn, a_up] are rejected."""
    assert not _check(msg_s=np.nan)
    assert not _check(msg_speed=-1.0)
    assert not _check(msg_accel=2.5)


def test_bounds_validation():
    """Bad bounds raise ValueError naming the field."""
    with pytest.raises(ValueError, match="accel_max"):
        PlausibilityBounds(accel_max=-1.0)
    with pytest.raises(ValueError, match="rate"):
        Attacker(rate=1.5)
    with pytest.raises(ValueError, match="authenticate"):
        V2VConfig(authenticate=1)
    channel = V2VChannel(V2VConfig(latency_steps=2, max_age_steps=4), 1, 2)
    with pytest.raises(ValueError, match="freshness_steps"):
        AuthenticationLayer(channel, BOUNDS, 0.1, freshness_steps=1)


# ------------------------------------------------------------------------------------------------- closed loop

FREEWAY = FreewayConfig(n_vehicles=18, cav_ratio=0.5, density=0.45)
SIM = SimConfig(cav_controller=CooperativeParams())


def _run(authenticate: bool, attacker: Attacker | None, decisions: int = 3, seed: int = 5):
    """Observations, states, held messages and feed-forward of a cooperative BatchedEnv under an attacker."""
    observation = ObservationConfig(v2v=V2VConfig(authenticate=authenticate))
    env = BatchedEnv(freeway=FREEWAY, sim=SIM, batch_size=2, seed=seed, observation=observation)
    if attacker is not None:
        protect(
            env.layer.channel,
            env.shield_params,
            observation.sensors,
            SIM.dt,
            env.layer.vision_at,
            attacker=attacker,
            verify=authenticate,
        )
    rng = np.random.default_rng(seed)
    trace = [env.reset().features.copy()]
    for _ in range(decisions):
        obs, *_ = env.step(rng.integers(0, 3, (2, env.n_agents)))
        trace += [obs.features.copy(), env.state.s.copy(), env.state.speed.copy()]
    received = env.layer.channel.received(env.layer.vision_at)
    broadcast = LeaderBroadcast.from_channel(env.layer.channel, SIM.dt)
    return env, trace, received, broadcast


def _same(a, b) -> bool:
    _, trace_a, rec_a, ff_a = a
    _, trace_b, rec_b, ff_b = b
    same = all(np.array_equal(x, y) for x, y in zip(trace_a, trace_b))
    for name in MESSAGE_FIELDS + ("present", "sender", "age"):
        same &= np.array_equal(getattr(rec_a, name), getattr(rec_b, name))
    same &= np.array_equal(rec_a.vision.present, rec_b.vision.present)
    same &= np.array_equal(rec_a.vision.distance, rec_b.vision.distance)
    same &= np.array_equal(ff_a.accel, ff_b.accel) and np.array_equal(ff_a.sender, ff_b.sender)
    return bool(same)


def test_authentication_accepts_every_genuine_message():
    """With no attacker, authentication on changes nothing: every genuine message verifies and is plausible."""
    plain = _run(False, None)
    signed = _run(True, None)
    assert _same(plain, signed)
    counts = signed[0].layer.channel.guard.counts
    assert counts["verified"] > 0 and counts["signed"] > 0
    assert all(counts[f"rejected_{r.name.lower()}"] == 0 for r in Rejection)
    assert signed[2].present.any()


#: The check that rejects each attack (FORGED always comes with its certificate).
EXPECTED = {
    AttackKind.FORGED: {Rejection.CERTIFICATE},
    AttackKind.REPLAYED: {Rejection.REPLAY},
    AttackKind.REFRESHED: {Rejection.SIGNATURE},
    AttackKind.SPOOFED: {Rejection.IDENTITY, Rejection.SIGNATURE},
    AttackKind.SPEED_JUMP: {Rejection.IMPLAUSIBLE},
    AttackKind.POSITION_SHIFT: {Rejection.IMPLAUSIBLE},
}


@pytest.mark.parametrize("kind", list(AttackKind), ids=lambda k: k.name.lower())
def test_attack_leaves_the_view_as_without_the_message(kind):
    """Each attack (forged "road is clear", replayed / refreshed stale commitment, spoofed id, implausible content)
    leaves observation, held messages, cooperative feed-forward and the closed loop (so the shield's input) exactly
    as when the attacked packets are lost; trusting unsigned messages instead lets the content through."""
    attacker = Attacker(kinds=(kind,), rate=0.3, seed=2)
    attacked = _run(True, attacker)
    jammed = _run(True, dataclasses.replace(attacker, deliver=False))
    counts = attacked[0].layer.channel.guard.counts
    assert counts[f"attack_{kind.name.lower()}"] > 0
    assert sum(counts[f"accepted_{k.name.lower()}"] for k in AttackKind) == 0
    rejected = {r for r in Rejection if counts[f"rejected_{r.name.lower()}"] > 0}
    assert EXPECTED[kind] <= rejected <= EXPECTED[kind] | EXPECTED[AttackKind.FORGED]
    assert jammed[2].present.any()  # genuine messages still flow on the other links
    assert _same(attacked, jammed)
    # Negative control: authentication off, the attacker's content is trusted and changes the view.
    trusted = _run(False, attacker)
    assert trusted[0].layer.channel.guard.counts[f"accepted_{kind.name.lower()}"] > 0
    assert not _same(trusted, _run(False, dataclasses.replace(attacker, deliver=False)))


def test_forged_road_clear_report_reaches_a_trusting_receiver():
    """Negative control in detail: a trusted forged report shows up as a present message without detections."""
    env, _, received, broadcast = _run(False, Attacker(kinds=(AttackKind.FORGED,), rate=1.0, seed=1), decisions=1)
    forged = env.layer.channel.guard.overridden()
    assert forged.any()
    assert np.all(received.present[forged])
    assert not received.vision.present[forged].any()  # "the road is clear"
    assert np.allclose(broadcast.accel[forged], Attacker().forged_accel)
