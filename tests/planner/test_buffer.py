"""Sequence replay buffer: shapes, windows of consecutive steps of one environment, ring wrap, round trip."""

import numpy as np
import pytest

from cavshield.planner.buffer import SequenceReplayBuffer

E, C, F = 3, 2, 4


def _row(t, e=E):
    """A row whose features encode (time, env) so that sampled windows can be checked."""
    features = np.zeros((e, C, F), np.float32)
    features[..., 0] = t
    features[..., 1] = np.arange(e)[:, None]
    return dict(
        features=features,
        mask=np.ones((e, C), bool),
        proposed=np.full((e, C), t % 3),
        executed=np.full((e, C), t % 4),
        changed=np.zeros((e, C), bool),
        prev_action=np.full((e, C), -1),
        start=np.full(e, t % 5 == 0),
        reward=np.full((e, C), float(t)),
        terminated=np.zeros(e, bool),
        truncated=np.zeros(e, bool),
        unsafe=np.zeros((e, C), int),
    )


def test_capacity_is_counted_in_transitions():
    """capacity 10 transitions with 3 envs → 3 rows (floor(10 / 3))."""
    assert SequenceReplayBuffer(10, E, C, F).rows == 3


def test_sample_shapes_and_dtypes():
    """sample(K, L) returns time-major (L, K, ...) arrays with int64 actions."""
    buf = SequenceReplayBuffer(100, E, C, F)
    for t in range(10):
        buf.add(**_row(t))
    batch = buf.sample(7, 5, np.random.default_rng(0))
    assert batch.features.shape == (5, 7, C, F) and batch.mask.shape == (5, 7, C)
    assert batch.reward.shape == (5, 7, C) and batch.start.shape == (5, 7)
    assert batch.executed.dtype == np.int64 and batch.env_index.shape == (7,)


def test_windows_are_consecutive_steps_of_one_env_even_after_wrap():
    """Every window holds times t0..t0+L-1 of a single env, only from the last `rows` steps (ring wrap)."""
    buf = SequenceReplayBuffer(8 * E, E, C, F)  # 8 rows
    for t in range(21):
        buf.add(**_row(t))
    batch = buf.sample(200, 4, np.random.default_rng(1))
    times = batch.features[:, :, 0, 0]
    envs = batch.features[:, :, 0, 1]
    assert np.all(np.diff(times, axis=0) == 1)  # consecutive, never across the write pointer
    assert times.min() >= 21 - 8 and times.max() <= 20  # only retained rows
    assert np.all(envs == batch.env_index[None, :])
    assert set(np.unique(times[0])) == set(range(13, 18))  # all 8 - 4 + 1 = 5 admissible starts are drawn


def test_state_dict_round_trip():
    """A restored buffer samples exactly what the original samples with the same generator."""
    buf = SequenceReplayBuffer(8 * E, E, C, F)
    for t in range(11):
        buf.add(**_row(t))
    other = SequenceReplayBuffer(8 * E, E, C, F)
    other.load_state_dict(buf.state_dict())
    a, b = buf.sample(9, 3, np.random.default_rng(5)), other.sample(9, 3, np.random.default_rng(5))
    assert np.array_equal(a.features, b.features) and np.array_equal(a.reward, b.reward)
    other.add(**_row(11)), buf.add(**_row(11))
    assert np.array_equal(
        buf.sample(9, 3, np.random.default_rng(6)).features, other.sample(9, 3, np.random.default_rng(6)).features
    )


def test_bad_input_raises():
    """Wrong field shapes, missing fields, too few rows and mismatched restores raise ValueError."""
    buf = SequenceReplayBuffer(100, E, C, F)
    row = _row(0)
    row["reward"] = np.zeros(E + 1)
    with pytest.raises(ValueError, match="reward"):
        buf.add(**row)
    row = _row(0)
    del row["mask"]
    with pytest.raises(ValueError, match="mask"):
        buf.add(**row)
    with pytest.raises(ValueError, match="window"):
        buf.sample(2, 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape"):
        SequenceReplayBuffer(100, E, C + 1, F).load_state_dict(buf.state_dict())
    with pytest.raises(ValueError, match="capacity"):
        SequenceReplayBuffer(2, E, C, F)
