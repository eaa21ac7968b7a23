"""Tests of :mod:`cavshield.shield.lane_change_plan` (the per-step check) and :mod:`cavshield.shield.lane_change_planner` (the planner), Φ's rule 1'."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield.actions import Behaviour
from cavshield.shield.lane_change import follower_rule_holds, lane_change_leader_safe
from cavshield.shield.lane_change_plan import (
    Neighbours,
    PlanConfig,
    adaptation_acceleration,
    adaptation_step_safe,
    commitment_step_safe,
    committed_acceleration,
    plan_passes_per_step,
)
from cavshield.shield.lane_change_planner import LaneChangePlanner
from cavshield.shield.mapping import map_actions
from cavshield.shield.mpc_problem import rollout
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import Constraint, Role, make_input, reason_code
from cavshield.shield.safe_distance import distance_accelerate_then_brake, stopping_distance

P = ShieldParams()
N = 20


@pytest.fixture(scope="module")
def planner() -> LaneChangePlanner:
    return LaneChangePlanner(P)


def test_refused_by_rule1_planned(planner):
    """30 m/s, 35 m behind a leader at 30 m/s: rule 1 refuses, the plan passes its per-step check."""
    assert not lane_change_leader_safe(35.0, 30.0, 30.0, P, margin=P.numeric_margin)
    nb = Neighbours(35.0, 30.0, np.inf, 0.0)
    plan = planner.plan(30.0, 0.0, nb)
    assert plan.accepted and plan_passes_per_step(plan.accel, 30.0, nb, P)


def test_too_close_is_refused(planner):
    """A leader 19 m ahead at 30 m/s, ego 30 m/s: even the prediction's comfortable braking leaves no plan."""
    plan = planner.plan(30.0, 0.0, Neighbours(19.0, 20.0, np.inf, 0.0))
    assert not plan.accepted


def test_planning_brake_b_other_is_rule1_like(planner):
    """With planning_brake = b_other the check is the worst case: braking throughout passes where rule 1 does."""
    config = PlanConfig(planning_brake=P.brake_other)
    for gap in (40.0, 52.0, 60.0):
        rule1 = bool(lane_change_leader_safe(gap, 30.0, 30.0, P, margin=P.numeric_margin))
        braking = plan_passes_per_step(np.full(N, -P.brake_normal), 30.0, Neighbours(gap, 30.0, np.inf, 0.0), P, config)
        assert braking or not rule1


@pytest.mark.parametrize(
    "bad",
    [np.full(N, np.nan), np.full(N, -P.brake_normal - 0.1), np.full(N, P.accel_max + 0.1), np.zeros(N - 1)],
)
def test_invalid_plans_fail(bad):
    """Non-finite, out-of-range or wrongly shaped plans never pass."""
    assert not plan_passes_per_step(bad, 20.0, Neighbours(np.inf, 0.0, np.inf, 0.0), P)


def test_jerk_limit():
    """A jump of the acceleration beyond jerk_max ε fails; a free road otherwise passes."""
    accel = np.zeros(N)
    assert plan_passes_per_step(accel, 20.0, Neighbours(np.inf, 0.0, np.inf, 0.0), P)
    accel[5] = 2.0
    assert not plan_passes_per_step(accel, 20.0, Neighbours(np.inf, 0.0, np.inf, 0.0), P)


def test_invalid_config():
    """Bad settings raise ValueError naming the field."""
    with pytest.raises(ValueError, match="planning_brake"):
        PlanConfig(planning_brake=-1.0)
    with pytest.raises(ValueError, match="planning_brake"):
        LaneChangePlanner(P, PlanConfig(planning_brake=P.brake_other + 1))
    with pytest.raises(ValueError, match="speed"):
        LaneChangePlanner(P).plan(-1.0, 0.0, Neighbours(np.inf, 0.0, np.inf, 0.0))


@settings(max_examples=60, deadline=None)
@given(
    v0=st.floats(0.0, 35.0),
    gap=st.floats(18.6, 120.0),
    v_l=st.floats(0.0, 35.0),
    levels=st.lists(st.floats(-P.brake_normal, P.accel_max), min_size=N, max_size=N),
    leader_brake=st.floats(0.0, 3.0),
)
def test_accepted_plans_keep_headway(v0, gap, v_l, levels, leader_brake):
    """Random plans (most fail the check): an accepted plan, executed against a leader that brakes no harder
    than the prediction, keeps every step's acceleration admissible (worst case b_other beyond) and the
    headway > D_s at every step; a plan the check rejects is never certified."""
    accel = np.clip(np.cumsum(np.clip(np.diff(np.asarray(levels), prepend=0.0), -1.0, 1.0)), -3.0, 3.0)
    nb = Neighbours(gap, v_l, np.inf, 0.0)
    if not plan_passes_per_step(accel, v0, nb, P):
        return
    s, v = rollout(v0, accel, P.control_period)
    t = np.arange(N + 1) * P.control_period
    x_l = (
        np.where(
            t < v_l / max(leader_brake, 1e-12),
            v_l * t - leader_brake * t * t / 2,
            v_l**2 / max(2 * leader_brake, 1e-12),
        )
        if leader_brake > 0
        else v_l * t
    )
    w_l = np.maximum(v_l - leader_brake * t, 0.0)
    headway = gap + x_l - s
    assert np.all(headway > P.min_headway)
    ego = distance_accelerate_then_brake(v[:N], accel, P.response_time, P.brake_ego)
    assert np.all(headway[:N] > P.min_headway + np.maximum(ego - stopping_distance(w_l[:N], P.brake_other), 0.0))


def test_phi_rule_1_prime():
    """Φ: without the planner a rule-1 refusal stays refused; with it the proposal is executed."""
    inputs = make_input(30.0, int(Behaviour.CL), leader_gap=35.0, leader_speed=30.0)
    without = map_actions(inputs, P)
    assert int(without.behaviour) == Behaviour.KL
    assert int(without.reason[Behaviour.CL]) == int(reason_code(Constraint.LANE_CHANGE_LEADER, Role.LEADER_SOURCE))
    planner = LaneChangePlanner(P).refused_planner()
    with_plan = map_actions(inputs, P, lane_change_planner=planner)
    assert int(with_plan.behaviour) == Behaviour.CL and int(with_plan.reason[Behaviour.CL]) == 0
    assert planner.accepted == 1 and len(planner.plans) == 1


def test_committed_acceleration_recheck():
    """A committed step passes only if admissible w.r.t. both leaders now; a leader braking hard breaks it."""
    speed = np.array([30.0, 30.0])
    gap = np.array([[35.0, np.inf], [20.0, np.inf]])
    v_l = np.array([[30.0, 0.0], [10.0, 0.0]])
    ok = committed_acceleration(speed, gap, v_l, np.array([-1.0, -1.0]), P)
    assert ok.tolist() == [True, False]


def _cut_in_case() -> tuple[np.ndarray, Neighbours]:
    """20 m/s, a free road ahead and a follower 30 m behind at 20 m/s: the RSS rule needs 72.8 m, rule 2'
    21.5 m (``follower_rule_holds``' doctest), so cruising passes the per-step check only for a shielded CAV."""
    return np.zeros(N), Neighbours(np.inf, 0.0, np.inf, 0.0, 30.0, 20.0)


def test_follower_term_is_rule_2_prime_for_a_shielded_follower():
    """The per-step follower term accepts rule 2' for a shielded CAV follower, only for it, and only while
    ``ShieldParams.shielded_followers`` is on (the same predicate as Φ's rule 2)."""
    accel, nb = _cut_in_case()
    assert not plan_passes_per_step(accel, 20.0, nb, P)
    shielded = dataclasses.replace(nb, follower_shielded=True)
    assert plan_passes_per_step(accel, 20.0, shielded, P)
    assert not plan_passes_per_step(accel, 20.0, shielded, dataclasses.replace(P, shielded_followers=False))
    tight = dataclasses.replace(shielded, follower_gap=21.0)  # below rule 2''s 21.5 m at step 0
    assert not plan_passes_per_step(accel, 20.0, tight, P)


def test_follower_term_at_step_zero_is_phis_rule_2():
    """Sweep of the follower gap: the per-step follower term at step 0 (an absent leader, a follower that the
    prediction lets fall back) accepts exactly where Φ's rule 2 (``follower_rule_holds``) does."""
    for shielded in (False, True):
        for gap in np.linspace(18.0, 80.0, 63):
            nb = Neighbours(np.inf, 0.0, np.inf, 0.0, float(gap), 20.0, follower_shielded=shielded)
            rule2 = bool(follower_rule_holds(gap, 20.0, 20.0, shielded, P, margin=P.numeric_margin))
            # both cruise at 20 m/s (the prediction's follower_accel = 0): every step repeats step 0
            assert plan_passes_per_step(np.zeros(N), 20.0, nb, P) == rule2


def test_follower_term_uses_the_low_end_of_the_own_speed_box():
    """With own-speed error the follower term is evaluated from the ego's lowest speed (the cut-in rule's
    worst case, L15): a gap that passes at the measured speed fails from 1 m/s less."""
    accel = np.zeros(N)
    gap = 21.6  # rule 2' at 20 m/s both needs 21.5225 m; from 19 m/s (the ego) 18.5 + ... > 21.6
    nb = Neighbours(np.inf, 0.0, np.inf, 0.0, gap, 20.0, follower_shielded=True)
    assert plan_passes_per_step(accel, 20.0, nb, P)
    assert not plan_passes_per_step(accel, 20.0, dataclasses.replace(nb, ego_speed_lo=19.0), P)
    assert not plan_passes_per_step(accel, 20.0, dataclasses.replace(nb, ego_speed_lo=21.0), P)  # above speed


def test_planner_meets_rule_2_prime(planner):
    """A refusal of rule 1 (leader 35 m ahead at 30 m/s, ego 30 m/s) with a CAV follower 60 m behind at 30 m/s:
    the RSS rule needs 18.5 + 30 + 1.5 + 33^2/8 - 30^2/12 = 111 m, rule 2' 18.5 + 3.15 + 30.3^2/12 - 75 =
    22.2 m, and the plan brakes (about -1.9 m/s^2, the follower keeps 30 m/s): planned only for a shielded one."""
    nb = Neighbours(35.0, 30.0, np.inf, 0.0, 60.0, 30.0)
    assert not planner.plan(30.0, 0.0, nb).accepted
    plan = planner.plan(30.0, 0.0, dataclasses.replace(nb, follower_shielded=True))
    assert plan.accepted and plan_passes_per_step(plan.accel, 30.0, dataclasses.replace(nb, follower_shielded=True), P)


def test_phi_plans_with_a_shielded_follower():
    """Φ with the planner: a rule-1 refusal with a CAV follower close behind is planned only when the input
    marks that follower shielded (``ShieldInput.follower_shielded``), and never for an HDV there."""
    inputs = make_input(
        30.0, int(Behaviour.CL), leader_gap=35.0, leader_speed=30.0, left_follower_gap=60.0, left_follower_speed=30.0
    )
    roles = np.zeros(5, dtype=bool)
    roles[Role.FOLLOWER_LEFT] = True
    decisions = {}
    for label, shielded in (("hdv", None), ("cav", roles)):
        planner = LaneChangePlanner(P).refused_planner()
        d = map_actions(dataclasses.replace(inputs, follower_shielded=shielded), P, lane_change_planner=planner)
        decisions[label] = int(d.behaviour)
    assert decisions == {"hdv": int(Behaviour.KL), "cav": int(Behaviour.CL)}


def test_commitment_step_safe_matches_committed_acceleration():
    """The scalar re-check (the proofs' L17 calls it) and the batched one agree on a sweep of gaps."""
    gaps = np.linspace(19.0, 60.0, 42)
    for a in (-3.0, -1.0, 0.0, 1.5, 3.5):
        batched = committed_acceleration(
            np.full(42, 25.0), np.stack([gaps, np.full(42, np.inf)], -1), np.full((42, 2), 20.0), np.full(42, a), P
        )
        scalar = [bool(commitment_step_safe(g, 25.0, 20.0, a, P)) for g in gaps]
        assert batched.tolist() == scalar


@settings(max_examples=80, deadline=None)
@given(
    v0=st.floats(0.0, 35.0),
    gaps=st.lists(st.floats(5.0, 120.0), min_size=3, max_size=3),
    speeds=st.lists(st.floats(0.0, 35.0), min_size=3, max_size=3),
    shielded=st.booleans(),
    level=st.floats(-P.brake_normal, P.accel_max),
)
def test_step_zero_screen_never_rejects_a_passing_plan(v0, gaps, speeds, shielded, level):
    """The planner's step-0 screen (which skips the solver) is implied by the per-step check: a constant plan
    that passes is never screened out."""
    nb = Neighbours(gaps[0], speeds[0], gaps[1], speeds[1], gaps[2], speeds[2], follower_shielded=shielded)
    planner = LaneChangePlanner(P)
    if plan_passes_per_step(np.full(N, level), v0, nb, P) or plan_passes_per_step(
        np.full(N, -P.brake_normal), v0, nb, P
    ):
        assert planner.step_zero_possible(v0, nb)


def test_adaptation_drops_behind_a_target_lane_leader():
    """Target leader 10 m ahead at 20 m/s, a shielded follower 60 m behind: slowing down (the phase's strongest
    braking, -2 m/s^2) opens the gap ahead within 3 s (10 + τ^2 > 18.5 m) while the follower keeps rule 2'."""
    nb = Neighbours(np.inf, 0.0, 10.0, 20.0, 60.0, 20.0, follower_shielded=True)
    a = adaptation_acceleration(20.0, 0.0, nb, P)
    assert a is not None and a < 0 and a >= -PlanConfig().adaptation_brake


def test_adaptation_speeds_up_into_a_gap():
    """A slower shielded follower 2 m behind, the target leader 80 m ahead: speeding up opens the gap behind."""
    nb = Neighbours(np.inf, 0.0, 80.0, 25.0, 2.0, 18.0, follower_shielded=True)
    a = adaptation_acceleration(20.0, 0.0, nb, P)
    assert a is not None and a > 0


def test_adaptation_lets_a_faster_vehicle_alongside_pass():
    """A faster target-lane vehicle alongside (gap -4 m), the lane end 150 m ahead: the phase does not
    accelerate against the lane end; it lets the vehicle pass (a <= 0)."""
    nb = Neighbours(150.0, 0.0, np.inf, 0.0, -4.0, 22.0, follower_shielded=True)
    a = adaptation_acceleration(20.0, 0.0, nb, P)
    assert a is not None and a <= 0


def test_adaptation_none_when_nothing_is_startable_or_disabled():
    """The lane end 25 m ahead at 20 m/s (rule 1 w.r.t. it fails at every phase), or a horizon of 0: None."""
    alongside = Neighbours(25.0, 0.0, np.inf, 0.0, -4.0, 20.0, follower_shielded=True)
    assert adaptation_acceleration(20.0, 0.0, alongside, P) is None
    free = Neighbours(np.inf, 0.0, 10.0, 20.0, 60.0, 20.0, follower_shielded=True)
    assert adaptation_acceleration(20.0, 0.0, free, P, PlanConfig(adaptation_horizon=0.0)) is None
    with pytest.raises(ValueError, match="adaptation_brake"):
        PlanConfig(adaptation_brake=-1.0)
    with pytest.raises(ValueError, match="adaptation_levels"):
        PlanConfig(adaptation_levels=1)


def test_adaptation_step_recheck_looks_ahead():
    """A standing leader 40 m ahead at 10 m/s: -2 m/s^2 passes the adaptation re-check (18.5 + d(10, -2, 1.1) =
    33.4 m); +3 m/s^2 fails it (46.0 m) although the bare one-step predicate accepts it (28.4 m), because the
    ego would then have to leave the normal range within the phase."""
    assert bool(adaptation_step_safe(40.0, 10.0, 0.0, -2.0, P))
    assert not bool(adaptation_step_safe(40.0, 10.0, 0.0, 3.0, P))
    assert bool(commitment_step_safe(40.0, 10.0, 0.0, 3.0, P))
    assert not bool(adaptation_step_safe(40.0, 10.0, 0.0, -3.5, P))  # outside the normal range


def test_shielded_follower_is_predicted_to_answer_the_cut_in():
    """Braking at -2 m/s^2 for the change in front of a shielded follower 25 m behind (both 20 m/s): rule 2' holds
    at step 0; the plan passes when the follower is predicted to answer at -1.5 m/s^2 (the default), not when it
    is predicted to keep its speed; an HDV follower is never given that prediction."""
    accel = np.full(N, -2.0)
    nb = Neighbours(np.inf, 0.0, np.inf, 0.0, 25.0, 20.0, follower_shielded=True)
    assert plan_passes_per_step(accel, 20.0, nb, P)
    assert not plan_passes_per_step(accel, 20.0, nb, P, PlanConfig(shielded_follower_brake=0.0))
    assert not plan_passes_per_step(accel, 20.0, dataclasses.replace(nb, follower_shielded=False), P)
