"""Tests of :mod:`cavshield.shield.lane_change_plan`: the per-step check, the planner, Φ's rule 1'."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield.actions import Behaviour
from cavshield.shield.lane_change import lane_change_leader_safe
from cavshield.shield.lane_change_plan import (
    LaneChangePlanner,
    Neighbours,
    PlanConfig,
    committed_acceleration,
    plan_passes_per_step,
)
from cavshield.shield.mapping import Constraint, Role, make_input, map_actions, reason_code
from cavshield.shield.mpc_problem import rollout
from cavshield.shield.params import ShieldParams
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
