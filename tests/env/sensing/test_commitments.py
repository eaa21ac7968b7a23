"""Broadcast lane-change commitments (issue 21): transport over V2V, use as feed-forward, no effect on the shield."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.proven_shield import ShieldedHook
from cavshield.env.safety.shield_inputs import build_inputs
from cavshield.env.sensing.commitments import CommitmentRing, committed_accelerations
from cavshield.env.sensing.v2v import V2VChannel, V2VConfig
from cavshield.env.vehicles.cooperative import (
    CooperativeParams,
    LeaderBroadcast,
    cooperative_acceleration,
    following_acceleration,
    limit_acceleration,
)
from cavshield.shield.params import ShieldParams
from cavshield.shield.uncertainty import UncertaintyBounds
from tests.env._states import make_state

P = CooperativeParams()
DT = 0.1
N_PLAN = round(ShieldParams().lane_change_duration / ShieldParams().control_period)  # steps of a manoeuvre


def _pair(gap=30.0, speed=20.0):
    """CAV follower slot 0 behind CAV leader slot 1 in lane 1 of a 1000 m ring, both at ``speed``."""
    state = make_state([[0.0, gap + 5.0]], [[1, 1]], speed=[[speed, speed]], is_cav=[[True, True]])
    return state, find_neighbours(state, 3)


def _profile(values):
    """Profiles ``(1, 2, n)``: slot 1 (the leader) commits to ``values`` (NaN padded), slot 0 to nothing."""
    out = np.full((1, 2, N_PLAN), np.nan)
    out[0, 1, : len(values)] = values
    return out


def _channel_with_commitment(valid_leader=True, latency=1, steps=2):
    """A channel stepped ``steps`` times; the leader broadcasts profile a_j = -0.1 j (j = 0 .. 9) every step."""
    state, nb = _pair()
    channel = V2VChannel(V2VConfig(latency_steps=latency, max_age_steps=3), 1, 2)
    ring = CommitmentRing(channel)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        channel.step(state, nb, rng)
        ring.record(_profile(-0.1 * np.arange(10)), np.array([[False, valid_leader]]))
    return state, nb, channel, ring


def test_ring_delivers_the_committed_acceleration_at_the_receive_time():
    """Sent at t_send with age one latency: the receiver reads a_c(t_send + age) = profile[age / dt]."""
    _, _, channel, ring = _channel_with_commitment(latency=2, steps=3)
    got = committed_accelerations(channel, ring, DT, DT)
    assert got[0, 0, 0] == pytest.approx(-0.2)  # age 2 steps -> index 2
    assert np.isnan(got[0, 1]).all()  # the leader holds no message from anyone ahead
    b = LeaderBroadcast.from_channel(channel, DT, commitments=ring, control_period=DT)
    assert b.committed_accel[0, 0, 0] == pytest.approx(-0.2)
    assert b.accel[0, 0, 0] == 0.0  # the message's own (applied) acceleration is unchanged
    with pytest.raises(ValueError, match="control_period"):
        LeaderBroadcast.from_channel(channel, DT, commitments=ring)
    with pytest.raises(ValueError, match="dt"):
        committed_accelerations(channel, ring, DT, 0.0)


def test_withdrawn_or_finished_commitment_is_not_delivered():
    """valid False (abandoned at the sender) or an index past the profile's end gives NaN."""
    _, _, channel, ring = _channel_with_commitment(valid_leader=False)
    assert np.isnan(committed_accelerations(channel, ring, DT, DT)).all()
    _, _, channel, ring = _channel_with_commitment(latency=1)
    ring.profile[..., 1:] = np.nan  # only the send period's acceleration was left: it is over on receipt
    assert np.isnan(committed_accelerations(channel, ring, DT, DT)).all()


def _broadcast(committed, age=0.1, sender=1):
    """The follower (slot 0) holds a message of ``sender`` of ``age`` with applied accel -0.6 and ``committed``."""
    shape = (1, 2, 3)
    s, a, g, c = np.full(shape, -1), np.zeros(shape), np.zeros(shape), np.full(shape, np.nan)
    s[0, 0, 0], a[0, 0, 0], g[0, 0, 0], c[0, 0, 0] = sender, -0.6, age, committed
    return LeaderBroadcast(sender=s, accel=a, age=g, committed_accel=c)


def test_follower_uses_the_committed_acceleration_as_feedforward():
    """A fresh commitment replaces k_ff a_l by k_c a_c in the following law (and changes the law's output)."""
    state, nb = _pair(gap=26.0)
    v0 = np.full(state.shape, 30.0)
    got = cooperative_acceleration(state, nb, v0, P, DT, _broadcast(-1.5))[0, 0]
    raw = following_acceleration(26.0, 20.0, 20.0, 0.0, True, P) + P.gain_commitment * -1.5
    assert got == pytest.approx(float(limit_acceleration(raw, 0.0, DT, P)))
    lagged = cooperative_acceleration(state, nb, v0, P, DT, _broadcast(np.nan))[0, 0]
    assert lagged == pytest.approx(
        float(limit_acceleration(following_acceleration(26.0, 20.0, 20.0, -0.6, True, P), 0.0, DT, P))
    )
    assert got < lagged


@pytest.mark.parametrize("age, sender", [(P.max_message_age + 0.1, 1), (0.1, 0)])
def test_stale_or_foreign_commitment_is_not_used(age, sender):
    """A commitment in a stale message, or from another vehicle than the leader, is ignored entirely."""
    state, nb = _pair(gap=26.0)
    v0 = np.full(state.shape, 30.0)
    with_c = cooperative_acceleration(state, nb, v0, P, DT, _broadcast(-1.5, age=age, sender=sender))
    without = cooperative_acceleration(state, nb, v0, P, DT, _broadcast(np.nan, age=age, sender=sender))
    np.testing.assert_array_equal(with_c, without)


def test_the_shield_is_unchanged_by_a_received_commitment():
    """The follower's shield inputs and decisions are bit-identical with and without a commitment: its safety
    bound still lets the leader brake at its declared bound (or b_other)."""
    params = ShieldParams(lane_change_plans=True)
    state, nb = _pair(gap=22.0)
    shape = (1, 2, 3)
    base = LeaderBroadcast(
        sender=np.array([[[1, -1, -1], [-1, -1, -1]]]),
        accel=np.zeros(shape),
        age=np.full(shape, 0.1),
        declared_brake=np.full(shape, params.brake_ego),
    )
    committed = dataclasses.replace(base, committed_accel=np.full(shape, 1.0))
    proposed, desired = np.zeros(state.shape, dtype=np.int64), np.full(state.shape, 1.0)
    ins = [
        build_inputs(state, nb, proposed, desired, params, UncertaintyBounds(), None, broadcast=b)
        for b in (base, committed)
    ]
    for field in dataclasses.fields(ins[0]):
        a, b = getattr(ins[0], field.name), getattr(ins[1], field.name)
        if hasattr(a, "lo"):
            np.testing.assert_array_equal(a.lo, b.lo)
            np.testing.assert_array_equal(a.hi, b.hi)
        elif a is None:
            assert b is None
        else:
            np.testing.assert_array_equal(a, b)
    outs = [ShieldedHook(params, mpc=False)(state, nb, proposed, desired, broadcast=b) for b in (base, committed)]
    for field in ("behaviour", "accel", "changed", "emergency"):
        np.testing.assert_array_equal(getattr(outs[0], field), getattr(outs[1], field))


def test_hook_broadcasts_its_standing_commitment_and_withdraws_an_abandoned_one():
    """ShieldedHook.commitment_broadcast: the rest of the plan from the current step, valid while every step
    so far was executed; a step not executed (ES, Φ's clip) withdraws it for good."""
    params = ShieldParams(lane_change_plans=True)
    hook = ShieldedHook(params, mpc=False)
    state = make_state(
        [[0.0, 100.0]], [[1, 1]], target_lane=[[0, 1]], lane_change_elapsed=[[0.3, 0.0]], is_cav=[[True, True]]
    )
    state = dataclasses.replace(state, time=np.array([2.3]))
    profile, valid = hook.commitment_broadcast(state)
    assert not valid.any() and np.isnan(profile).all()  # nothing committed yet
    plan = -0.05 * np.arange(N_PLAN)
    hook._plan = np.zeros((1, 2, N_PLAN))
    hook._plan[0, 0] = plan
    hook._plan_start = np.array([[2.0, np.nan]])
    hook._plan_kept = np.array([[True, False]])
    profile, valid = hook.commitment_broadcast(state)
    assert valid.tolist() == [[True, False]]
    np.testing.assert_array_equal(profile[0, 0, : N_PLAN - 3], plan[3:])  # from step k = 3 on
    assert np.isnan(profile[0, 0, N_PLAN - 3 :]).all() and np.isnan(profile[0, 1]).all()
    hook._plan_kept[0, 0] = False  # a step was not executed
    assert not hook.commitment_broadcast(state)[1].any()
    other = dataclasses.replace(state, time=np.array([2.5]))  # a different change (start 2.2 != 2.0)
    hook._plan_kept[0, 0] = True
    assert not hook.commitment_broadcast(other)[1].any()


def test_closed_loop_commitment_predicts_the_leaders_acceleration():
    """Freeway with plans and V2V (latency 1): wherever a follower holds a commitment of its leader and the leader
    keeps it through the step, the leader applies exactly the delivered acceleration (index alignment of send
    time, latency and plan step); an abandoned one is withdrawn from the next message on."""
    from cavshield.env.scenarios.registry import initial_state, make_config
    from cavshield.env.simulator import bounded_hdv_sim_config, step

    params = ShieldParams(lane_change_plans=True)
    config = make_config("freeway", density=0.3, cav_ratio=0.5, shield=params)
    sim = bounded_hdv_sim_config(params, config.n_lanes, cooperative=True)
    rng = np.random.default_rng(3)
    state = initial_state(config, 2, rng)
    hook = ShieldedHook(params, sim_config=sim, mpc=False)
    n_cav = int(np.max(np.sum(state.is_cav, axis=1)))
    channel = V2VChannel(V2VConfig(latency_steps=1), state.shape[0], n_cav)
    ring = CommitmentRing(channel)
    nb = find_neighbours(state, config.n_lanes)
    proposals = np.random.default_rng(4)
    checked = dropped = 0
    for _ in range(150):
        channel.step(state, nb, rng)
        ring.record_hook(hook, state)
        broadcast = LeaderBroadcast.from_channel(channel, DT, commitments=ring, control_period=DT)
        proposed = proposals.integers(0, 3, state.shape).astype(np.int64)
        new_state, info = step(state, proposed, sim, rng, hook, nb, broadcast=broadcast)
        held = np.isfinite(broadcast.committed_accel)
        if np.any(held):
            b, i, k = np.nonzero(held)
            sender = broadcast.sender[b, i, k]
            kept = hook._plan_kept[b, sender]
            got, want = new_state.accel[b, sender][kept], broadcast.committed_accel[b, i, k][kept]
            np.testing.assert_allclose(got, want, atol=1e-12)
            checked += int(kept.sum())
            dropped += int((~kept).sum())
        state, nb = new_state, info.neighbours_after
    assert hook.commitments > 0 and checked > 0 and checked >= dropped
