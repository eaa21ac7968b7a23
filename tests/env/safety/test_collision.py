"""Collision detection against an all-pairs brute force, and the fault rule."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.collision import DEFAULT_BACKEND, detect_collisions
from tests.env._states import freeze, make_state, random_states

BACKENDS = ["numpy"] + (["numba"] if DEFAULT_BACKEND == "numba" else [])


def brute_force(state):
    """All ordered pairs (rear i, front j) in the cyclic (s, slot) order; rectangles overlap strictly."""
    batch, n = state.s.shape
    collided = np.zeros((batch, n), bool)
    at_fault = np.zeros((batch, n), bool)
    for b in range(batch):
        for i in range(n):
            for j in range(n):
                if i == j or not (state.valid[b, i] and state.valid[b, j]):
                    continue
                after = (state.s[b, j], j) > (state.s[b, i], i)
                ahead = state.s[b, j] - state.s[b, i] + (0.0 if after else state.road_length[b])
                if (
                    ahead < (state.length[b, i] + state.length[b, j]) / 2
                    and abs(state.d[b, i] - state.d[b, j]) < (state.width[b, i] + state.width[b, j]) / 2
                ):
                    collided[b, [i, j]] = True
                    front_changing = state.target_lane[b, j] != state.lane[b, j]
                    rear_changing = state.target_lane[b, i] != state.lane[b, i]
                    cuts_in = front_changing and not rear_changing and state.target_lane[b, j] == state.lane[b, i]
                    at_fault[b, j if cuts_in else i] = True
    return collided, at_fault


@st.composite
def lateral_states(draw):
    """Random states whose d lies on the lane-change path between lane and target lane."""
    state = draw(random_states(max_vehicles=8))
    frac = np.array(draw(st.lists(st.floats(0, 1), min_size=state.s.size, max_size=state.s.size))).reshape(state.shape)
    d = 4.0 * (state.lane + (state.target_lane - state.lane) * frac)
    width = np.array(draw(st.lists(st.floats(1.5, 2.5), min_size=state.s.size, max_size=state.s.size))).reshape(
        state.shape
    )
    is_cav = np.array(draw(st.lists(st.booleans(), min_size=state.s.size, max_size=state.s.size)), bool).reshape(
        state.shape
    )
    return freeze(dataclasses.replace(state, d=d, width=width, is_cav=is_cav))


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=200, deadline=None)
@given(state=lateral_states())
def test_matches_brute_force(backend, state):
    """Collided and at-fault flags equal the all-pairs scan; cav_at_fault = at_fault & is_cav."""
    out = detect_collisions(state, find_neighbours(state, 3), backend=backend)
    collided, at_fault = brute_force(state)
    np.testing.assert_array_equal(out.collided, collided)
    np.testing.assert_array_equal(out.at_fault, at_fault)
    np.testing.assert_array_equal(out.cav_at_fault, at_fault & state.is_cav)


def test_rear_end_anchor():
    """Cars 4.9 m apart centre to centre (5 m long) collide, the rear one at fault; 5.0 m only touch."""
    state = make_state([[0.0, 4.9, 50.0, 55.0]], [[0, 0, 1, 1]], is_cav=[[True, False, True, False]])
    out = detect_collisions(state, find_neighbours(state, 2))
    assert out.collided[0].tolist() == [True, True, False, False]
    assert out.at_fault[0].tolist() == [True, False, False, False]
    assert out.cav_at_fault[0].tolist() == [True, False, False, False]


def test_cut_in_front_vehicle_at_fault():
    """A car changing 1 -> 0 just ahead of a car keeping lane 0 is at fault (it cut in)."""
    state = dataclasses.replace(
        make_state([[0.0, 3.0]], [[0, 1]], target_lane=[[0, 0]], readonly=False), d=np.array([[0.0, 1.0]])
    )
    out = detect_collisions(freeze(state), find_neighbours(state, 2))
    assert out.collided[0].all() and out.at_fault[0].tolist() == [False, True]


def test_across_the_seam():
    """On a 100 m ring, s = 98 and s = 1 (5 m cars) are 3 m apart across the seam: collision."""
    state = make_state([[98.0, 1.0]], [[0, 0]], road_length=100.0)
    out = detect_collisions(state, find_neighbours(state, 1))
    assert out.collided[0].all() and out.at_fault[0].tolist() == [True, False]
