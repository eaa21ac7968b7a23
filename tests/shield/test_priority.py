"""Tests of cavshield.shield.priority: priority order, commitments injected, no two CAVs claim the same gap."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield.actions import Behaviour
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import Role, make_input
from cavshield.shield.priority import inject_commitments, map_scene

P = ShieldParams()
KL, CL, CR, ES = (int(b) for b in Behaviour)
RING = 1000.0  # [m]
LENGTH = 5.0  # [m]


def two_cavs(lanes, proposals, positions, speeds=(25.0, 25.0)):
    inputs = make_input(np.array([speeds]), np.array([proposals]), lane=np.array([lanes]), n_lanes=3)
    return inputs, np.array([positions], dtype=float), np.full((1, 2), LENGTH), np.array([RING])


def test_two_cavs_never_claim_the_same_gap():
    """CAVs in lanes 0 and 2 side by side both propose lane 1: only the first (priority) CAV gets it."""
    inputs, pos, length, ring = two_cavs([0, 2], [CR, CL], [100.0, 100.0])
    alone = map_actions(inputs, P)
    assert alone.behaviour.tolist() == [[CR, CL]]  # independently, both would go
    scene = map_scene(inputs, pos, length, ring, P)
    assert scene.decision.behaviour.tolist() == [[CR, KL]]
    assert scene.rounds >= 1


def test_priority_is_axis_order():
    """Swapping the CAV order swaps who gets the gap."""
    inputs, pos, length, ring = two_cavs([2, 0], [CL, CR], [100.0, 100.0])
    scene = map_scene(inputs, pos, length, ring, P)
    assert scene.decision.behaviour.tolist() == [[CL, KL]]


def test_earlier_cav_becomes_leader_of_later():
    """A CAV changing into lane 1 30 m ahead of a CAV in lane 1 becomes the later CAV's source leader.

    (The inputs deliberately omit the later CAV from the earlier one's follower role, so the earlier one
    commits; the later, at 25 m/s behind a 15 m/s leader at 30 m, is outside its invariant:
    18.5 + 625/12 - 225/12 = 51.8 m > 30 m, so it must brake in ES.)"""
    inputs, pos, length, ring = two_cavs([0, 1], [CR, KL], [135.0, 100.0], speeds=(15.0, 25.0))
    scene = map_scene(inputs, pos, length, ring, P)
    injected = scene.inputs
    assert float(injected.gap.lo[0, 1, Role.LEADER_SOURCE]) == pytest.approx(30.0)  # 35 m centres - 5 m
    assert float(injected.neighbour_speed.lo[0, 1, Role.LEADER_SOURCE]) == 15.0
    assert scene.decision.behaviour.tolist() == [[CR, ES]]
    assert float(scene.decision.accel[0, 1]) == -P.brake_ego


def test_far_commitment_does_not_replace_a_closer_neighbour():
    """An injected CAV farther away than the existing neighbour leaves the role's box unchanged."""
    inputs, pos, length, ring = two_cavs([0, 1], [CR, KL], [300.0, 100.0])
    inputs = make_input(
        np.array([[25.0, 25.0]]),
        np.array([[CR, KL]]),
        lane=np.array([[0, 1]]),
        leader_gap=np.array([[np.inf, 40.0]]),
        leader_speed=20.0,
    )
    commits = np.array([[True, False]])
    out = inject_commitments(inputs, commits, np.array([[1, 1]]), pos, length, ring, np.ones((1, 2), bool))
    assert float(out.gap.lo[0, 1, Role.LEADER_SOURCE]) == 40.0
    assert float(out.neighbour_speed.lo[0, 1, Role.LEADER_SOURCE]) == 20.0


def test_ring_wrap_pairs():
    """Across the ring seam, an earlier CAV at s = 5 m is 20 m ahead of a later one at s = 980 m."""
    inputs, pos, length, ring = two_cavs([0, 1], [CR, KL], [5.0, 980.0])
    commits = np.array([[True, False]])
    out = inject_commitments(inputs, commits, np.array([[1, 1]]), pos, length, ring, np.ones((1, 2), bool))
    assert float(out.gap.lo[0, 1, Role.LEADER_SOURCE]) == pytest.approx(1000 - 980 + 5 - 5)


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 6), st.integers(0, 2**32 - 1))
def test_no_shared_gap_in_random_scenes(n_cav, seed):
    """In random scenes, no two CAVs committing into the same lane end up closer than the cut-in rule allows."""
    rng = np.random.default_rng(seed)
    b = 4
    lanes = rng.integers(0, 3, (b, n_cav))
    pos = rng.uniform(0, 300, (b, n_cav))
    speed = rng.uniform(10, 30, (b, n_cav))
    inputs = make_input(speed, rng.integers(0, 3, (b, n_cav)), lane=lanes, n_lanes=3)
    scene = map_scene(inputs, pos, np.full((b, n_cav), LENGTH), np.full(b, RING), P)
    beh = scene.decision.behaviour
    target = lanes + np.where(beh == CL, -1, np.where(beh == CR, 1, 0))
    new = (beh == CL) | (beh == CR)
    for k in range(b):
        idx = np.flatnonzero(new[k])
        for x in idx:
            for y in idx:
                if x < y and target[k, x] == target[k, y]:
                    gap = abs(pos[k, x] - pos[k, y]) - LENGTH
                    assert gap > P.follower_min_headway, (k, x, y, gap)
