"""Neighbour queries: brute-force reference on random states, closed-form wrap-around anchors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

from cavshield.env.neighbours import DEFAULT_BACKEND, NO_VEHICLE, find_neighbours, gather
from tests.env._states import make_state, random_states

BACKENDS = ["numpy"] + (["numba"] if DEFAULT_BACKEND == "numba" else [])


def brute_force(state, n_lanes):
    """Reference: for every (b, i, k), scan all j != i occupying k; order is cyclic in (s, slot)."""
    batch, n = state.s.shape
    out = {
        key: np.full((batch, n, n_lanes), NO_VEHICLE if "index" in key else np.inf)
        for key in ("leader_index", "leader_gap", "follower_index", "follower_gap")
    }
    for b in range(batch):
        road = state.road_length[b]
        for i in range(n):
            if not state.valid[b, i]:
                continue
            for k in range(n_lanes):
                best_lead = best_follow = None
                for j in range(n):
                    if j == i or not state.valid[b, j]:
                        continue
                    if k not in (state.lane[b, j], state.target_lane[b, j]):
                        continue
                    after = (state.s[b, j], j) > (state.s[b, i], i)
                    ahead = state.s[b, j] - state.s[b, i] + (0.0 if after else road)
                    behind = state.s[b, i] - state.s[b, j] + (road if after else 0.0)
                    lead_key = (0 if after else 1, state.s[b, j], j)  # next in cyclic order
                    follow_key = (0 if not after else 1, -state.s[b, j], -j)  # previous in cyclic order
                    if best_lead is None or lead_key < best_lead[0]:
                        best_lead = (lead_key, j, ahead)
                    if best_follow is None or follow_key < best_follow[0]:
                        best_follow = (follow_key, j, behind)
                if best_lead is not None:
                    j = best_lead[1]
                    out["leader_index"][b, i, k] = j
                    out["leader_gap"][b, i, k] = best_lead[2] - (state.length[b, i] + state.length[b, j]) / 2
                if best_follow is not None:
                    j = best_follow[1]
                    out["follower_index"][b, i, k] = j
                    out["follower_gap"][b, i, k] = best_follow[2] - (state.length[b, i] + state.length[b, j]) / 2
    return out


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=150, deadline=None)
@given(state=random_states())
def test_matches_brute_force(backend, state):
    """Leader/follower index and gap equal the brute-force scan on random states (float positions)."""
    nb = find_neighbours(state, 3, backend=backend)
    ref = brute_force(state, 3)
    for key, expected in ref.items():
        np.testing.assert_allclose(getattr(nb, key), expected, rtol=0, atol=1e-9, err_msg=key)


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=100, deadline=None)
@given(state=random_states(integer_positions=True))
def test_matches_brute_force_with_ties(backend, state):
    """With many exactly equal positions, ties are broken by slot index as the reference does."""
    nb = find_neighbours(state, 3, backend=backend)
    ref = brute_force(state, 3)
    for key, expected in ref.items():
        np.testing.assert_allclose(getattr(nb, key), expected, rtol=0, atol=1e-9, err_msg=key)


@pytest.mark.skipif(DEFAULT_BACKEND != "numba", reason="numba not installed: only the numpy path exists")
@settings(max_examples=100, deadline=None)
@given(state=random_states(max_vehicles=12))
def test_backends_bit_identical(state):
    """The compiled kernel and the numpy path return identical arrays (same float expressions)."""
    a = find_neighbours(state, 3, backend="numba")
    b = find_neighbours(state, 3, backend="numpy")
    for key in ("leader_index", "leader_gap", "follower_index", "follower_gap", "occupies"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)


def test_ring_wrap_around_anchor():
    """On a 100 m ring, cars at s=10 and s=95 (5 m long) lead each other: gaps 80 m and 10 m."""
    state = make_state([[10.0, 95.0]], [[0, 0]], road_length=100.0)
    nb = find_neighbours(state, 1)
    # car 0 -> car 1: 95 - 10 - 5 = 80 m; car 1 -> car 0 across the seam: 10 + 100 - 95 - 5 = 10 m
    assert nb.leader_index[0, :, 0].tolist() == [1, 0]
    np.testing.assert_allclose(nb.leader_gap[0, :, 0], [80.0, 10.0])
    assert nb.follower_index[0, :, 0].tolist() == [1, 0]
    np.testing.assert_allclose(nb.follower_gap[0, :, 0], [10.0, 80.0])


def test_lane_change_occupies_both_lanes():
    """A car changing from lane 0 to 1 is the leader of a car behind it in both lanes."""
    state = make_state([[0.0, 50.0, 30.0]], [[0, 0, 1]], target_lane=[[0, 1, 1]], road_length=1000.0)
    nb = find_neighbours(state, 2)
    assert nb.leader_index[0, 0].tolist() == [1, 2]  # car 0: car 1 in lane 0, car 2 (s=30) in lane 1
    assert nb.leader_index[0, 2].tolist() == [1, 1]  # car 2 (lane 1) sees car 1 in lane 1: 50 - 30 - 5 = 15
    assert nb.leader_gap[0, 2, 1] == pytest.approx(15.0)
    assert nb.occupies[0, 1].tolist() == [True, True]


def test_alone_has_no_neighbour():
    """A single vehicle is never its own neighbour; invalid slots get -1 / inf."""
    state = make_state([[5.0, 7.0]], [[0, 0]], valid=[[True, False]])
    nb = find_neighbours(state, 2)
    assert (nb.leader_index == -1).all() and np.isinf(nb.leader_gap).all()
    assert (nb.follower_index == -1).all() and np.isinf(nb.follower_gap).all()


def test_gather_fills_missing():
    """gather reads a neighbour's field and fills missing neighbours."""
    state = make_state([[10.0, 95.0]], [[0, 1]], speed=[[3.0, 4.0]], road_length=100.0)
    nb = find_neighbours(state, 2)
    speeds = gather(state.speed, nb.leader_index, fill=np.inf)
    assert speeds[0, 0].tolist() == [np.inf, 4.0] and speeds[0, 1].tolist() == [3.0, np.inf]


def test_rejects_bad_lane_count_and_backend():
    """n_lanes must be a positive int; the backend must be known."""
    state = make_state([[0.0]], [[0]])
    with pytest.raises(ValueError, match="n_lanes"):
        find_neighbours(state, 0)
    with pytest.raises(ValueError, match="backend"):
        find_neighbours(state, 1, backend="cuda")
