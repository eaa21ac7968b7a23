"""Helpers that build small TrafficStates for the env tests (not a test module)."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import strategies as st

from cavshield.env.state import LANE_WIDTH, TrafficState
from cavshield.shield.actions import Behaviour


def make_state(
    s,
    lane,
    *,
    road_length=1000.0,
    speed=None,
    target_lane=None,
    length=None,
    valid=None,
    is_cav=None,
    desired_speed=None,
    lane_change_elapsed=None,
    readonly=True,
) -> TrafficState:
    """A TrafficState from (B, N) array-likes; unspecified fields get simple defaults."""
    s = np.atleast_2d(np.asarray(s, dtype=np.float64))
    shape = s.shape
    full = lambda v, default, dtype: (
        np.full(shape, default, dtype=dtype) if v is None else np.broadcast_to(np.asarray(v, dtype=dtype), shape).copy()
    )
    lane = full(lane, 0, np.int64)
    target = full(target_lane, 0, np.int64) if target_lane is not None else lane.copy()
    behaviour = np.where(
        target < lane, int(Behaviour.CL), np.where(target > lane, int(Behaviour.CR), int(Behaviour.KL))
    )
    elapsed = full(lane_change_elapsed, 0.0, np.float64)
    state = TrafficState(
        s=s,
        d=lane * LANE_WIDTH,
        speed=full(speed, 20.0, np.float64),
        accel=np.zeros(shape),
        lane=lane,
        target_lane=target,
        lane_change_elapsed=np.where(target != lane, elapsed, 0.0),
        length=full(length, 5.0, np.float64),
        width=np.full(shape, 2.0),
        desired_speed=full(desired_speed, 30.0, np.float64),
        behaviour=behaviour.astype(np.int64),
        is_cav=full(is_cav, False, bool),
        valid=full(valid, True, bool),
        road_length=np.broadcast_to(np.asarray(road_length, dtype=np.float64), shape[:1]).copy(),
        time=np.zeros(shape[0]),
    )
    if readonly:
        freeze(state)
    return state


def freeze(state: TrafficState) -> TrafficState:
    """Mark every array of ``state`` read-only (any in-place write then raises)."""
    for name in state.__dataclass_fields__:
        getattr(state, name).flags.writeable = False
    return state


def assert_backends_agree(start: TrafficState, config, steps: int, info_fields: tuple[str, ...]) -> list:
    """Run ``steps`` unshielded steps with random proposals (same seeds) on ``backend="numba"`` and ``"numpy"``.

    Asserts that every state field and every info field named in ``info_fields`` is bit-identical at every
    step, and returns the numba run's ``[(state, info), ...]`` for further checks.
    """
    from cavshield.env.safety.hook import Unshielded
    from cavshield.env.simulator import step

    runs = {}
    for backend in ("numba", "numpy"):
        rng, proposals = np.random.default_rng(1), np.random.default_rng(2)
        state, trace = start, []
        for _ in range(steps):
            proposed = proposals.integers(0, 3, size=state.shape)
            state, info = step(freeze(state), proposed, config, rng, Unshielded(), backend=backend)
            trace.append((state, info))
        runs[backend] = trace
    for (sa, ia), (sb, ib) in zip(runs["numba"], runs["numpy"]):
        for field in dataclasses.fields(sa):
            np.testing.assert_array_equal(getattr(sa, field.name), getattr(sb, field.name), err_msg=field.name)
        for name in info_fields:
            np.testing.assert_array_equal(getattr(ia, name), getattr(ib, name), err_msg=name)
    return runs["numba"]


@st.composite
def random_states(draw, max_batch=3, max_vehicles=8, n_lanes=3, integer_positions=False):
    """Random ring-road states: positions anywhere (overlaps and ties allowed), random lane changes."""
    batch = draw(st.integers(1, max_batch))
    n = draw(st.integers(0, max_vehicles))
    road_length = draw(st.lists(st.floats(20.0, 300.0), min_size=batch, max_size=batch))
    if integer_positions:  # many exact ties in s
        frac = draw(st.lists(st.integers(0, 9), min_size=batch * n, max_size=batch * n))
        s = np.array(frac, dtype=float).reshape(batch, n) / 10.0 * np.array(road_length)[:, None]
    else:
        frac = draw(st.lists(st.floats(0.0, 1.0, exclude_max=True), min_size=batch * n, max_size=batch * n))
        s = np.array(frac, dtype=float).reshape(batch, n) * np.array(road_length)[:, None]
    s = np.minimum(s, np.array(road_length)[:, None] * (1 - 1e-12))
    lane = np.array(
        draw(st.lists(st.integers(0, n_lanes - 1), min_size=batch * n, max_size=batch * n)), dtype=np.int64
    ).reshape(batch, n)
    move = np.array(
        draw(st.lists(st.sampled_from([-1, 0, 0, 1]), min_size=batch * n, max_size=batch * n)), dtype=np.int64
    ).reshape(batch, n)
    target = np.clip(lane + move, 0, n_lanes - 1)
    length = np.array(
        draw(st.lists(st.floats(3.0, 12.0), min_size=batch * n, max_size=batch * n)), dtype=float
    ).reshape(batch, n)
    valid = np.array(draw(st.lists(st.booleans(), min_size=batch * n, max_size=batch * n)), dtype=bool).reshape(
        batch, n
    )
    return make_state(
        s.reshape(batch, n),
        lane,
        road_length=road_length,
        target_lane=target,
        length=length,
        valid=valid,
        lane_change_elapsed=0.5,
    )


def without_neighbours(nb, leaders: np.ndarray, followers: np.ndarray):
    """The neighbour table ``nb`` with the leaders where ``leaders`` and the followers where ``followers`` is
    true removed (index -1, gap +inf: "no vehicle"); both masks have the table's shape."""
    import dataclasses

    return dataclasses.replace(
        nb,
        leader_index=np.where(leaders, -1, nb.leader_index),
        leader_gap=np.where(leaders, np.inf, nb.leader_gap),
        follower_index=np.where(followers, -1, nb.follower_index),
        follower_gap=np.where(followers, np.inf, nb.follower_gap),
    )
