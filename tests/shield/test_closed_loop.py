"""Closed-loop property: from the safe set, Φ keeps every forward headway > D_s for 200+ steps.

A minimal exact simulator (not env/: the shield is standalone): one shielded ego on a multi-lane road
and at most one neighbour per lane, never changing lane, each driven by an acceleration profile within
``[-b_other, a_other_max]`` (random or adversarial: hard braking to a stop, brake–release cycles,
bang-bang). The ego proposes random actions (or always a lane change) and a desired acceleration that
pushes to the envelope's top. Headways are checked at every control instant *and* at 10 sub-samples of
the exact trajectory inside every control period.

The neighbours do not react to the ego. A neighbour that is *behind* the ego in a lane the ego occupies
is the ego's follower: under the RSS cut-in rule it is responsible for keeping its distance, which a
non-reacting profile does not do, so it may drive through the ego. Such a neighbour is excluded from the
forward-headway check until it is in a lane the ego does not occupy (it is not a forward neighbour that
the shield is responsible for). One neighbour per lane keeps neighbours from driving through each other.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield.actions import LANE_OFFSET, Behaviour
from cavshield.shield.mapping import NUM_ROLES, Role, ShieldInput, map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.reachability import Box
from cavshield.shield.safe_distance import invariant_holds
from tests.strategies import invariant_states, leader_accel_profiles, speeds

P = ShieldParams()
DT = P.control_period
N_LC = int(round(P.lane_change_duration / DT))
SUB = np.linspace(0.0, DT, 11)  # sub-sample instants inside a control period [s]
LENGTH = 5.0  # [m]


def advance(s: np.ndarray, v: np.ndarray, a: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact double integrator with speed clamped at 0: (s, v) after t (broadcast)."""
    v_end = v + a * t
    moving = v_end >= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        stopped_s = s + np.where(a < 0, v * v / (2 * np.where(a < 0, -a, 1.0)), 0.0)
    return np.where(moving, s + t * (v + v_end) / 2, stopped_s), np.maximum(v_end, 0.0)


def run_closed_loop(ego_v, others, profiles, n_lanes, ego_lane, rng, steps, always_change=False):
    """Simulate; returns the smallest forward headway seen (at instants and sub-samples) and ES count.

    ``others``: list of (centre position relative to the ego centre, speed, lane).
    """
    s_o = np.array([o[0] for o in others], dtype=float)
    v_o = np.array([o[1] for o in others], dtype=float)
    lane_o = np.array([o[2] for o in others])
    s_e, v_e = 0.0, float(ego_v)
    lane, target, elapsed = ego_lane, ego_lane, 0.0
    min_headway, n_es = np.inf, 0
    follower = np.zeros(len(s_o), dtype=bool)  # behind the ego in a lane it occupies (see module docstring)
    for k in range(steps):
        occupied_now = np.isin(lane_o, [lane, target])
        follower = occupied_now & (follower | (s_o <= s_e))
        # Neighbour roles from the exact state (ring-free straight road).
        gap_lo = np.full(NUM_ROLES, np.inf)
        v_lo = np.zeros(NUM_ROLES)
        v_hi = np.zeros(NUM_ROLES)
        rel = s_o - s_e
        for role, lane_k, ahead in (
            (Role.LEADER_SOURCE, lane, True),
            (Role.LEADER_LEFT, lane - 1, True),
            (Role.LEADER_RIGHT, lane + 1, True),
            (Role.FOLLOWER_LEFT, lane - 1, False),
            (Role.FOLLOWER_RIGHT, lane + 1, False),
        ):
            mask = (lane_o == lane_k) & ((rel > 0) if ahead else (rel <= 0))
            if not mask.any():
                continue
            j = np.flatnonzero(mask)[np.argmin(np.abs(rel[mask]))]
            gap_lo[role] = abs(rel[j]) - LENGTH
            v_lo[role] = v_hi[role] = v_o[j]
        running = Behaviour.KL if target == lane else (Behaviour.CL if target < lane else Behaviour.CR)
        proposed = running if running != Behaviour.KL else (rng.integers(1, 3) if always_change else rng.integers(0, 3))
        inputs = ShieldInput(
            speed=np.array(v_e),
            lane=np.array(lane),
            n_lanes=np.array(n_lanes),
            running=np.array(int(running)),
            gap=Box(gap_lo, gap_lo.copy()),
            neighbour_speed=Box(v_lo, v_hi),
            proposed=np.array(int(proposed)),
            desired_accel=np.array(rng.choice([P.accel_max, rng.uniform(-1, P.accel_max)])),
        )
        d = map_actions(inputs, P)
        beh, a_e = int(d.behaviour), float(d.accel)
        n_es += beh == Behaviour.ES
        if beh in (Behaviour.CL, Behaviour.CR) and running == Behaviour.KL:
            target, elapsed = lane + int(LANE_OFFSET[beh]), 0.0
        occupied = {lane, target}
        a_o = profiles[:, k]
        # Exact trajectories at sub-samples of this period.
        se, _ = advance(np.array(s_e), np.array(v_e), np.array(a_e), SUB)
        so, _ = advance(s_o[:, None], v_o[:, None], a_o[:, None], SUB[None, :])
        for j in range(len(s_o)):
            if lane_o[j] in occupied and s_o[j] > s_e and not follower[j]:
                headway = so[j] - se - LENGTH
                min_headway = min(min_headway, float(headway.min()))
        s_e, v_e = (float(x) for x in advance(np.array(s_e), np.array(v_e), np.array(a_e), np.array(DT)))
        s_o, v_o = advance(s_o, v_o, a_o, DT)
        if target != lane:
            elapsed += DT
            if elapsed >= P.lane_change_duration - 1e-9:
                lane, elapsed = target, 0.0
    return min_headway, n_es


@st.composite
def scenes(draw):
    """A safe initial scene: the ego inside the invariant w.r.t. its leader; neighbours in other lanes anywhere."""
    gap, v_e, v_l = draw(invariant_states(P, max_speed=35.0))
    steps = draw(st.integers(200, 260))
    n_lanes = draw(st.integers(1, 3))
    ego_lane = draw(st.integers(0, n_lanes - 1))
    others = [(gap + LENGTH, v_l, ego_lane)]
    for lane_k in range(n_lanes):
        if lane_k != ego_lane and draw(st.booleans()):  # at most one neighbour per lane
            others.append((draw(st.floats(-150, 150)), draw(speeds(35.0)), lane_k))
    profiles = np.stack([draw(leader_accel_profiles(steps, P)) for _ in others])
    return v_e, others, profiles, n_lanes, ego_lane, steps, draw(st.integers(0, 2**32 - 1))


@settings(max_examples=25, deadline=None)
@given(scenes(), st.booleans())
def test_closed_loop_keeps_headway(scene, always_change):
    """Under any neighbour accelerations within bounds, every forward headway stays > D_s, also between steps."""
    v_e, others, profiles, n_lanes, ego_lane, steps, seed = scene
    min_headway, _ = run_closed_loop(
        v_e, others, profiles, n_lanes, ego_lane, np.random.default_rng(seed), steps, always_change
    )
    assert min_headway > P.min_headway, min_headway


def test_adversarial_hard_brake_to_stop_at_boundary():
    """Ego at 30 m/s on the invariant's boundary (+1 mm) behind a leader that brakes at b_other to a stop."""
    v = 30.0
    gap = P.min_headway + 1e-3  # equal speeds, equal braking: the invariant needs only D_s
    assert bool(invariant_holds(gap, v, v, P))
    profiles = np.full((1, 300), -P.brake_other)
    min_headway, n_es = run_closed_loop(v, [(gap + LENGTH, v, 0)], profiles, 1, 0, np.random.default_rng(0), 300)
    assert min_headway > P.min_headway
    assert n_es > 0  # the leader's hard braking forces an emergency stop


def test_brake_release_cycles():
    """Brake–release cycles of the leader (1 s at -6, 1 s at +3) never break the headway over 400 steps."""
    phase = (np.arange(400) // 10) % 2
    profiles = np.where(phase == 0, -P.brake_other, P.accel_other_max)[None, :]
    min_headway, _ = run_closed_loop(
        25.0, [(P.min_headway + 10 + LENGTH, 25.0, 1)], profiles, 3, 1, np.random.default_rng(1), 400
    )
    assert min_headway > P.min_headway
