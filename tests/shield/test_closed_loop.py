"""Closed-loop property: from the safe set, Φ keeps every forward headway > D_s for 200+ steps.

The closed loop is verify's multi-lane one (:func:`cavshield.verify.closed_loop.run_multilane_closed_loop`:
exact motion by :mod:`cavshield.verify.kinematics`, the shield told the true state): one shielded ego on a
road of 1–3 lanes and at most one neighbour per lane, never changing lane, each driven by one of verify's
leader profiles (:func:`cavshield.verify.strategies.leader_accel_profiles`: random, hard braking to a stop,
brake–release cycles, accelerate-then-brake, bang-bang) within ``[-b_other, a_other_max]``. The ego proposes
random actions (or always a lane change) and a desired acceleration that pushes to the envelope's top
half of the time. Headways are checked at every control instant *and* at 10 sub-samples of the exact
trajectory inside every control period. Followers that drive through the ego (they are responsible under
the RSS cut-in rule, and the profiles do not react) are excluded as the closed loop's docstring says.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield.actions import Behaviour
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import invariant_holds
from cavshield.verify.closed_loop import VEHICLE_LENGTH, MultiLaneScene, run_multilane_closed_loop
from cavshield.verify.strategies import invariant_states, leader_accel_profiles
from tests.strategies import speeds

P = ShieldParams()


def ego_schedule(seed: int, steps: int, always_change: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per-step proposals (KL/CL/CR uniformly, or CL/CR only) and desired accelerations (a_max or uniform in
    [-1, a_max] [m/s^2], each half of the time), from ``seed``."""
    rng = np.random.default_rng(seed)
    proposed = rng.integers(1, 3, steps) if always_change else rng.integers(0, 3, steps)
    desired = np.where(rng.random(steps) < 0.5, P.accel_max, rng.uniform(-1.0, P.accel_max, steps))
    return proposed, desired


def scene(speed_ego, others, profiles, n_lanes, ego_lane, proposed, desired) -> MultiLaneScene:
    """A :class:`MultiLaneScene` from ``others`` = [(centre position relative to the ego [m], speed [m/s], lane)]."""
    return MultiLaneScene(
        speed_ego=float(speed_ego),
        lane_ego=ego_lane,
        n_lanes=n_lanes,
        position=np.array([o[0] for o in others], dtype=float),
        speed=np.array([o[1] for o in others], dtype=float),
        lane=np.array([o[2] for o in others]),
        accel=np.asarray(profiles, dtype=float),
        proposed=np.asarray(proposed),
        desired_accel=np.asarray(desired, dtype=float),
    )


@st.composite
def scenes(draw, always_change: bool) -> MultiLaneScene:
    """A safe initial scene: the ego inside the invariant w.r.t. its leader; neighbours in other lanes anywhere."""
    gap, v_e, v_l = draw(invariant_states(P, max_speed=35.0))
    steps = draw(st.integers(200, 260))
    n_lanes = draw(st.integers(1, 3))
    ego_lane = draw(st.integers(0, n_lanes - 1))
    others = [(gap + VEHICLE_LENGTH, v_l, ego_lane)]
    for lane_k in range(n_lanes):
        if lane_k != ego_lane and draw(st.booleans()):  # at most one neighbour per lane
            others.append((draw(st.floats(-150, 150)), draw(speeds(35.0)), lane_k))
    profiles = np.stack([draw(leader_accel_profiles(P, steps)) for _ in others])
    proposed, desired = ego_schedule(draw(st.integers(0, 2**32 - 1)), steps, always_change)
    return scene(v_e, others, profiles, n_lanes, ego_lane, proposed, desired)


@settings(max_examples=25, deadline=None)
@given(st.booleans().flatmap(scenes))
def test_closed_loop_keeps_headway(case):
    """Under any neighbour accelerations within bounds, every forward headway stays > D_s, also between steps."""
    result = run_multilane_closed_loop(case, P)
    assert result.min_headway > P.min_headway, result


def test_adversarial_hard_brake_to_stop_at_boundary():
    """Ego at 30 m/s on the invariant's boundary (+1 mm) behind a leader that brakes at b_other to a stop."""
    v = 30.0
    gap = P.min_headway + 1e-3  # equal speeds, equal braking: the invariant needs only D_s
    assert bool(invariant_holds(gap, v, v, P))
    profiles = np.full((1, 300), -P.brake_other)
    proposed, desired = ego_schedule(0, 300, always_change=False)
    result = run_multilane_closed_loop(scene(v, [(gap + VEHICLE_LENGTH, v, 0)], profiles, 1, 0, proposed, desired), P)
    assert result.min_headway > P.min_headway
    assert result.emergency_steps > 0  # the leader's hard braking forces an emergency stop


def test_brake_release_cycles():
    """Brake–release cycles of the leader (1 s at -6, 1 s at +3) never break the headway over 400 steps."""
    phase = (np.arange(400) // 10) % 2
    profiles = np.where(phase == 0, -P.brake_other, P.accel_other_max)[None, :]
    proposed, desired = ego_schedule(1, 400, always_change=False)
    others = [(P.min_headway + 10 + VEHICLE_LENGTH, 25.0, 1)]
    result = run_multilane_closed_loop(scene(25.0, others, profiles, 3, 1, proposed, desired), P)
    assert result.min_headway > P.min_headway


def test_bang_bang_leader_with_lane_changes():
    """A bang-bang leader (2 s at -b_other, 2 s at +a_other_max) ahead and neighbours in both other lanes while the
    ego always proposes a lane change: lane changes happen and every forward headway stays > D_s."""
    steps = 400
    level = (np.arange(steps) // 20) % 2
    bang_bang = np.where(level == 0, -P.brake_other, P.accel_other_max)
    profiles = np.stack([bang_bang, np.full(steps, -P.brake_other), np.roll(bang_bang, 10)])
    others = [(40.0, 25.0, 1), (60.0, 25.0, 0), (-30.0, 28.0, 2)]
    proposed, desired = ego_schedule(2, steps, always_change=True)
    result = run_multilane_closed_loop(scene(25.0, others, profiles, 3, 1, proposed, desired), P)
    assert result.lane_changes > 0
    assert result.min_headway > P.min_headway


def test_closed_loop_check_can_fail():
    """Negative control: the same closed loop sees a headway <= D_s when the shield is configured without its
    period term (ρ = 0, allow_unsound) against a leader braking hard to a stop."""
    broken = ShieldParams(response_time=0.0, allow_unsound=True)
    v = 30.0
    profiles = np.full((1, 300), -broken.brake_other)
    proposed = np.full(300, int(Behaviour.KL))
    desired = np.full(300, broken.accel_max)
    result = run_multilane_closed_loop(
        scene(v, [(broken.min_headway + 1e-3 + VEHICLE_LENGTH, v, 0)], profiles, 1, 0, proposed, desired), broken
    )
    assert result.min_headway <= broken.min_headway
