"""Critical-gap formulas and the gap-acceptance decision of cavshield.planner.baselines (hand-built states)."""

import doctest

import numpy as np
import pytest

import cavshield.planner.baselines
import cavshield.planner.cli
import cavshield.planner.exploration
import cavshield.planner.frontier
import cavshield.planner.incentive_features
import cavshield.planner.losses
import cavshield.planner.merge_variants
import cavshield.planner.networks
import cavshield.planner.rewards
import cavshield.planner.selection
import cavshield.planner.train_maddpg
from cavshield.env.state import TrafficState
from cavshield.planner.baselines import (
    GapAcceptanceParams,
    critical_lag_gap,
    critical_lead_gap,
    gap_acceptance_decision,
)


@pytest.mark.parametrize(
    "module",
    [
        cavshield.planner.baselines,
        cavshield.planner.incentive_features,
        cavshield.planner.frontier,
        cavshield.planner.merge_variants,
        cavshield.planner.networks,
        cavshield.planner.train_maddpg,
        cavshield.planner.losses,
        cavshield.planner.exploration,
        cavshield.planner.rewards,
        cavshield.planner.selection,
        cavshield.planner.cli,
    ],
)
def test_doctests(module):
    """The planner's doctests pass (planner/ is not in pytest's doctest paths)."""
    assert doctest.testmod(module).failed == 0


def _state(s, lane, speed, v0, road=1000.0):
    """A one-episode state with vehicles at arc positions ``s`` [m]; slot 0 is the only CAV."""
    n = len(s)
    f = lambda x: np.asarray(x, dtype=float).reshape(1, n)  # noqa: E731
    i = lambda x: np.asarray(x, dtype=np.int64).reshape(1, n)  # noqa: E731
    return TrafficState(
        s=f(s),
        d=f(np.asarray(lane) * 4.0),
        speed=f(speed),
        accel=f(np.zeros(n)),
        lane=i(lane),
        target_lane=i(lane),
        lane_change_elapsed=f(np.zeros(n)),
        length=f(np.full(n, 5.0)),
        width=f(np.full(n, 2.0)),
        desired_speed=f(v0),
        behaviour=i(np.zeros(n)),
        is_cav=np.arange(n).reshape(1, n) == 0,
        valid=np.ones((1, n), bool),
        road_length=np.array([road]),
        time=np.zeros(1),
    )


def test_critical_gaps_grow_with_closing_speed():
    """G_lead grows by t_lead per m/s of ego excess speed and never drops below g_lead_min; likewise G_lag."""
    p = GapAcceptanceParams()
    assert critical_lead_gap(np.array(20.0), np.array(25.0), p) == p.lead_gap_base  # opening: base value
    assert critical_lead_gap(np.array(25.0), np.array(20.0), p) == p.lead_gap_base + 5 * p.lead_gap_time
    assert critical_lag_gap(np.array(25.0), np.array(30.0), p) == p.lag_gap_base + 5 * p.lag_gap_time
    q = GapAcceptanceParams(lead_gap_base=0.0, lead_gap_min=7.0)
    assert critical_lead_gap(np.array(10.0), np.array(30.0), q) == 7.0


def test_blocked_cav_changes_to_the_free_lane():
    """A CAV (v0 30) 30 m behind a 15 m/s leader in lane 1 with an empty lane 0 changes left (-1)."""
    state = _state(s=[100.0, 135.0], lane=[1, 1], speed=[20.0, 15.0], v0=[30.0, 15.0])
    assert gap_acceptance_decision(state, 1, 3, GapAcceptanceParams()).tolist() == [[-1]]


def test_no_change_when_the_lag_gap_is_too_small():
    """The same CAV keeps its lane when a fast follower in lane 0 is only 8 m behind (G_lag ≥ 10 m)."""
    state = _state(
        s=[100.0, 135.0, 87.0, 500.0], lane=[1, 1, 0, 2], speed=[20.0, 15.0, 25.0, 15.0], v0=[30.0, 15.0, 25.0, 15.0]
    )
    # lane 0: lag gap = 100 - 2.5 - (87 + 2.5) = 8 m < 15 + 1.5 * 5; lane 2: its leader (15 m/s at 500 m)
    # is beyond look_ahead, so lane 2 is free: the CAV changes right instead
    assert gap_acceptance_decision(state, 1, 3, GapAcceptanceParams()).tolist() == [[1]]
    state = _state(s=[100.0, 135.0, 87.0], lane=[1, 1, 0], speed=[20.0, 15.0, 25.0], v0=[30.0, 15.0, 25.0])
    assert gap_acceptance_decision(state, 1, 2, GapAcceptanceParams()).tolist() == [[0]]  # 2 lanes: nowhere


def test_unconstrained_cav_keeps_lane():
    """A CAV whose leader is beyond look_ahead keeps its lane (no incentive)."""
    state = _state(s=[100.0, 300.0], lane=[1, 1], speed=[20.0, 15.0], v0=[30.0, 15.0])
    assert gap_acceptance_decision(state, 1, 3, GapAcceptanceParams()).tolist() == [[0]]


def test_quiet_ending_keeps_lane_in_the_last_decisions_of_each_episode():
    """QuietEnding(horizon 5, quiet 2): the wrapped actions at t = 0..2 of each env's episode, KL at t = 3, 4."""
    import numpy as np

    from cavshield.planner.baselines import QuietEnding

    class AlwaysLeft:
        name = "left"

        def reset(self, batch_size):
            self.resets = batch_size

        def act(self, env, obs, start):
            return np.ones((len(start), 2), dtype=np.int64)  # CL for both CAV slots

    policy = QuietEnding(AlwaysLeft(), horizon=5, quiet_steps=2)
    policy.reset(2)
    assert policy.policy.resets == 2 and "last 2 of 5" in policy.name
    starts = [[True, True], [False, False], [False, False], [False, True], [False, False], [True, False]]
    got = [policy.act(None, None, np.array(s))[:, 0].tolist() for s in starts]
    # env 0: t = 0, 1, 2, 3, 4, then a new episode (t = 0); env 1 restarts at the 4th decision
    assert got == [[1, 1], [1, 1], [1, 1], [0, 1], [0, 1], [1, 1]]
    with pytest.raises(ValueError, match="quiet_steps"):
        QuietEnding(AlwaysLeft(), horizon=5, quiet_steps=6)
