"""V2V layer: who receives whom, latency, packet loss (hold-last + age), range, resets, packing."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.env.neighbours import find_neighbours
from cavshield.env.sensing.sensors import detections_from_neighbours
from cavshield.env.sensing.v2v import DEFAULT_BACKEND, N_SENDERS, OracleFeatures, V2VChannel, V2VConfig
from tests.env._states import make_state

N_LANES = 3


def platoon(s_values, lanes, is_cav, batch=1, speed=20.0):
    """A state with the given (N,) positions / lanes / CAV flags repeated over the batch."""
    s = np.tile(np.asarray(s_values, dtype=float), (batch, 1))
    return make_state(s, np.tile(lanes, (batch, 1)), is_cav=np.tile(is_cav, (batch, 1)), speed=speed)


def step(channel, state, n_cav, rng=None, source=OracleFeatures(), restart=None):
    """One V2V step on ``state``; the vision of past steps comes from the channel's history + the source."""
    rng = np.random.default_rng(0) if rng is None else rng
    channel.step(state, find_neighbours(state, N_LANES), rng, restart=restart)

    def vision_at(tick):
        past, neighbours = channel.history(tick)
        return source(past, detections_from_neighbours(past, neighbours, n_egos=n_cav), rng)

    return channel.received(vision_at)


def test_receives_own_and_side_cav_leaders_only():
    """Receiver 0 gets its CAV leaders in own (slot 1) and left lane (slot 2); the HDV leader is ignored."""
    # slot 0 ego lane 1 at 100; slot 1 CAV lane 1 at 130; slot 2 CAV lane 0 at 120; slot 3 HDV lane 2 at 110.
    state = platoon([100.0, 130.0, 120.0, 110.0], [1, 1, 0, 2], [True, True, True, False])
    channel = V2VChannel(V2VConfig(latency_steps=0), batch_size=1, n_cav=3)
    rec = step(channel, state, 3)
    np.testing.assert_array_equal(rec.sender[0, 0], [1, 2, -1])  # own, left, right (HDV)
    np.testing.assert_array_equal(rec.age[0, 0], [0, 0, 0])
    assert rec.s[0, 0, 0] == pytest.approx(130.0) and rec.s[0, 0, 1] == pytest.approx(120.0)
    assert not rec.present[0, 0, 2]
    # The sender's shared vision is its own detections: CAV 1 sees the ego 30 m behind in its lane.
    vis = rec.vision
    assert vis.present[0, 0, 0, 3] and vis.arc_offset[0, 0, 0, 3] == pytest.approx(-30.0)


def test_latency_delivers_message_sent_l_steps_earlier():
    """With latency 2 nothing arrives for two steps, then the message sent two steps earlier (age 2)."""
    channel = V2VChannel(V2VConfig(latency_steps=2), batch_size=1, n_cav=2)
    positions = [130.0, 131.0, 132.0, 133.0]
    held = []
    for t, lead in enumerate(positions):
        rec = step(channel, platoon([100.0 + t, lead], [0, 0], [True, True]), 2)
        held.append((bool(rec.present[0, 0, 0]), float(rec.s[0, 0, 0]), int(rec.age[0, 0, 0])))
    assert held[0][0] is False and held[1][0] is False
    assert held[2] == (True, pytest.approx(130.0), 2)  # sent at step 0
    assert held[3] == (True, pytest.approx(131.0), 2)  # sent at step 1


def test_comm_range():
    """A CAV leader beyond comm_range (centre distance) is not heard; one within it is."""
    channel = V2VChannel(V2VConfig(comm_range=50.0, latency_steps=0), batch_size=2, n_cav=2)
    s = np.array([[0.0, 50.0], [0.0, 50.5]])
    state = make_state(s, [[0, 0], [0, 0]], is_cav=True)
    rec = step(channel, state, 2)
    assert rec.present[0, 0, 0] and not rec.present[1, 0, 0]


def test_total_loss_holds_last_message_until_max_age():
    """After the link dies (loss 1) the last message is kept and ages by one per step, then dropped."""
    cfg = V2VConfig(latency_steps=0, max_age_steps=3)
    channel = V2VChannel(cfg, batch_size=1, n_cav=2)
    step(channel, platoon([0.0, 40.0], [0, 0], [True, True]), 2)
    channel.config = dataclasses.replace(cfg, loss_prob=1.0)  # the link dies from now on
    ages, s_held = [], []
    for t in range(1, 6):
        rec = step(channel, platoon([0.0, 40.0 + t], [0, 0], [True, True]), 2)
        ages.append(int(rec.age[0, 0, 0]) if rec.present[0, 0, 0] else None)
        s_held.append(float(rec.s[0, 0, 0]))
    assert ages == [1, 2, 3, None, None]
    assert s_held[:3] == [40.0, 40.0, 40.0]  # the stale message, not the current position


def test_sender_change_drops_held_message():
    """When the leader changes and the new sender's packet is lost, the old sender's message is not kept."""
    channel = V2VChannel(V2VConfig(latency_steps=0, loss_prob=0.0), batch_size=1, n_cav=3)
    step(channel, platoon([0.0, 40.0, 80.0], [0, 0, 0], [True, True, True]), 3)
    channel.config = V2VConfig(latency_steps=0, loss_prob=1.0)
    # Vehicle 1 leaves to lane 2: the own-lane leader of vehicle 0 is now vehicle 2.
    rec = step(channel, platoon([0.0, 40.0, 80.0], [0, 2, 0], [True, True, True]), 3)
    assert not rec.present[0, 0, 0]


def test_no_cross_episode_messages_after_reset():
    """reset(rows) empties those episodes' slots and their first message obeys the latency again."""
    channel = V2VChannel(V2VConfig(latency_steps=1), batch_size=2, n_cav=2)
    state = platoon([0.0, 40.0], [0, 0], [True, True], batch=2)
    for _ in range(3):
        rec = step(channel, state, 2)
    assert rec.present[:, 0, 0].all()
    channel.reset(np.array([True, False]))
    rec = step(channel, state, 2)
    assert not rec.present[0, 0, 0] and rec.present[1, 0, 0]
    rec = step(channel, state, 2)
    assert rec.present[0, 0, 0] and rec.age[0, 0, 0] == 1


def test_restart_redoes_current_step_for_rows_only():
    """restart= makes the current step the first of the given episodes without advancing the others."""
    channel = V2VChannel(V2VConfig(latency_steps=0), batch_size=2, n_cav=2)
    step(channel, platoon([0.0, 40.0], [0, 0], [True, True], batch=2), 2)
    moved = make_state([[0.0, 60.0], [0.0, 99.0]], [[0, 0], [0, 0]], is_cav=True)
    rec = step(channel, moved, 2, restart=np.array([True, False]))
    assert rec.s[0, 0, 0] == pytest.approx(60.0) and rec.age[0, 0, 0] == 0
    assert rec.s[1, 0, 0] == pytest.approx(40.0)  # row 1 untouched


def test_loss_rate_statistics():
    """With loss p = 0.3 and latency 0 the fraction of fresh (age 0) receptions is 0.7 ± 5 sigma."""
    p, batch, steps = 0.3, 64, 60
    channel = V2VChannel(V2VConfig(latency_steps=0, loss_prob=p, max_age_steps=steps), batch, n_cav=2)
    state = platoon([0.0, 40.0], [0, 0], [True, True], batch=batch)
    rng = np.random.default_rng(123)
    fresh = []
    for _ in range(steps):
        rec = step(channel, state, 2, rng=rng)
        fresh.append(rec.present[:, 0, 0] & (rec.age[:, 0, 0] == 0))
    rate = np.mean(fresh)
    n = batch * steps
    sigma = math.sqrt(p * (1 - p) / n)  # binomial std of the success fraction
    assert abs(rate - (1 - p)) < 5 * sigma
    # Age after loss is geometric: P(age >= 1 | present) = p (one more loss in a row each step).
    aged = np.mean([~f for f in fresh[1:]])
    assert abs(aged - p) < 5 * math.sqrt(p * (1 - p) / (batch * (steps - 1)))


def test_disabled_channel_receives_nothing():
    """enabled=False (no-sharing ablation) never delivers a message."""
    channel = V2VChannel(V2VConfig(latency_steps=0, enabled=False), batch_size=1, n_cav=2)
    rec = step(channel, platoon([0.0, 40.0], [0, 0], [True, True]), 2)
    assert not rec.present.any()
    assert np.all(rec.s == 0)


def test_history_round_trip():
    """history(t) gives back exactly the state and neighbour table recorded at step t."""
    rng = np.random.default_rng(1)
    channel = V2VChannel(V2VConfig(max_age_steps=3), batch_size=2, n_cav=4)
    states = []
    for _ in range(5):
        s = np.sort(rng.uniform(0, 800, (2, 6)), axis=1)
        states.append(make_state(s, rng.integers(0, N_LANES, (2, 6)), is_cav=True, speed=rng.uniform(5, 30, (2, 6))))
        channel.step(states[-1], find_neighbours(states[-1], N_LANES), rng)
    for tick in (2, 3, 4, 5):  # the ring holds max_age + 1 = 4 steps
        past, nb = channel.history(tick)
        np.testing.assert_array_equal(past.s, states[tick - 1].s)
        np.testing.assert_array_equal(past.lane, states[tick - 1].lane)
        np.testing.assert_array_equal(nb.leader_index, find_neighbours(states[tick - 1], N_LANES).leader_index)
    with pytest.raises(ValueError, match="ring"):
        channel.history(1)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"comm_range": 0.0}, "comm_range"),
        ({"latency_steps": -1}, "latency_steps"),
        ({"latency_steps": 1.5}, "latency_steps"),
        ({"loss_prob": 1.5}, "loss_prob"),
        ({"latency_steps": 5, "max_age_steps": 2}, "max_age_steps"),
    ],
)
def test_config_validation(kwargs, field):
    """Bad channel parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        V2VConfig(**kwargs)


def reference_channel(states, n_cav, cfg, seed):
    """Scalar re-implementation of the channel semantics, link by link (Python loops)."""
    rng = np.random.default_rng(seed)
    batch = states[0].shape[0]
    held = {}  # (b, i, m) -> (sender, sent_tick)
    out = []
    for t, state in enumerate(states, start=1):  # first broadcast of the episode at t = 1
        geometry = detections_from_neighbours(state, find_neighbours(state, N_LANES), n_egos=n_cav)
        draws = rng.random((batch, n_cav, N_SENDERS)) if cfg.loss_prob > 0 else None
        step_out = {}
        for b in range(batch):
            for i in range(n_cav):
                for m in range(N_SENDERS):
                    j = int(geometry.index[b, i, m])
                    ok = (
                        j >= 0
                        and geometry.present[b, i, m]
                        and geometry.distance[b, i, m] <= cfg.comm_range
                        and j < n_cav
                        and state.is_cav[b, j]
                        and state.is_cav[b, i]
                    )
                    sender = j if ok else -1
                    available = sender >= 0 and t - cfg.latency_steps >= 1
                    success = available and (draws is None or draws[b, i, m] >= cfg.loss_prob)
                    old = held.get((b, i, m))
                    if success:
                        held[(b, i, m)] = (sender, t - cfg.latency_steps)
                    elif not (sender >= 0 and old is not None and old[0] == sender):
                        held.pop((b, i, m), None)
                    if (b, i, m) in held and t - held[(b, i, m)][1] > cfg.max_age_steps:
                        held.pop((b, i, m))
                    step_out[(b, i, m)] = held.get((b, i, m))
        out.append(step_out)
    return out


@pytest.mark.parametrize("backend", ["numpy"] + (["numba"] if DEFAULT_BACKEND == "numba" else []))
@settings(max_examples=10, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    latency=st.integers(0, 3),
    loss=st.sampled_from([0.0, 0.3, 0.8]),
    max_age=st.integers(3, 6),
    comm_range=st.floats(30.0, 300.0),
)
def test_matches_scalar_reference(backend, seed, latency, loss, max_age, comm_range):
    """Held sender, age and the delivered content equal a scalar link-by-link reference on random traffic."""
    max_age = max(max_age, latency)
    cfg = V2VConfig(comm_range=comm_range, latency_steps=latency, loss_prob=loss, max_age_steps=max_age)
    gen = np.random.default_rng(seed)
    batch, n, n_cav, steps = 2, 7, 4, 10
    states = []
    lanes = gen.integers(0, N_LANES, (batch, n))
    s = np.sort(gen.uniform(0, 400, (batch, n)), axis=1)
    is_cav = np.zeros((batch, n), dtype=bool)
    is_cav[:, :n_cav] = gen.random((batch, n_cav)) < 0.8
    for _ in range(steps):  # vehicles jump around: the leader sets change often
        s = np.mod(s + gen.uniform(-30, 60, (batch, n)), 400.0)
        lanes = np.where(gen.random((batch, n)) < 0.3, gen.integers(0, N_LANES, (batch, n)), lanes)
        states.append(make_state(s, lanes, is_cav=is_cav, road_length=400.0))
    expected = reference_channel(states, n_cav, cfg, seed)
    channel = V2VChannel(cfg, batch, n_cav, backend=backend)
    rng = np.random.default_rng(seed)
    for t, state in enumerate(states, start=1):
        rec = step(channel, state, n_cav, rng=rng)
        for (b, i, m), held in expected[t - 1].items():
            if held is None:
                assert not rec.present[b, i, m], (t, b, i, m)
                continue
            sender, sent = held
            assert rec.present[b, i, m] and rec.sender[b, i, m] == sender, (t, b, i, m)
            assert rec.age[b, i, m] == t - sent
            assert rec.s[b, i, m] == states[sent - 1].s[b, sender]  # the content sent at `sent`
