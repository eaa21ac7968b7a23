"""The lane-change grid: exact all-time minimum, soundness of Φ's lane changes, planted blind spots."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import Role
from cavshield.verify import lane_grid
from cavshield.verify.config import GridSpec, VerifyConfig
from cavshield.verify.kinematics import advance, advance_bang_bang
from cavshield.verify.lane_grid import check_lane_chunk, lane_grid_size, min_gap_all_time, replay_lane_case

#: 5 speeds x 6 gaps (5 + absent) per axis: 5^4 x 6^3 = 135,000 points.
SMALL = GridSpec(n_speed=5, n_gap=5, substeps=5, lc_n_speed=5, lc_n_gap=5, chunk_points=150_000)


def test_min_gap_matches_dense_sampling():
    """The exact piecewise minimum equals a 1 ms sampled minimum (to its resolution) on random cases."""
    rng = np.random.default_rng(0)
    n = 300
    gap = rng.uniform(0, 80, n)
    v_r, v_f = rng.uniform(0, 40, n), rng.uniform(0, 40, n)
    a1 = rng.uniform(-3, 3, n)
    switch = rng.uniform(0, 2.5, n)
    exact = min_gap_all_time(gap, v_r, a1, switch, np.full(n, -6.0), v_f, 6.0)
    t = np.arange(0.0, 25.0, 1e-3)[:, None]
    x_r, _ = advance_bang_bang(v_r, a1, np.full(n, -6.0), switch, t)
    x_f, _ = advance(v_f, -6.0, t)
    sampled = np.min(gap + x_f - x_r, axis=0)
    assert np.all(exact <= sampled + 1e-9)  # never above a sampled value: it is the minimum
    np.testing.assert_allclose(exact, sampled, atol=2e-3)  # and within the sampling resolution of it


def test_lane_grid_size():
    """7 speeds and 7 + 1 gaps per axis by default: 7^4 x 8^3 points."""
    assert lane_grid_size(GridSpec()) == 7**4 * 8**3


def test_sound_default_lane_changes_pass():
    """The default shield: every executed lane change passes the period, manoeuvre and follower checks."""
    result = check_lane_chunk(VerifyConfig(grid=SMALL), 0, lane_grid_size(SMALL))
    assert result["counts"]["lane_change_period"] > 0
    assert sum(result["violations"].values()) == 0, result["worst"]


@pytest.mark.parametrize(
    "role, check", [(Role.LEADER_LEFT, "lane_change_manoeuvre"), (Role.FOLLOWER_LEFT, "lane_change_follower")]
)
def test_planted_blind_spot_is_found(monkeypatch, role, check):
    """A shield that does not see the target lane's leader (or follower) makes unsafe lane changes."""
    original = lane_grid.lane_change_input

    def blind(points, desired):
        inputs = original(points, desired)
        inputs.gap.lo[:, role] = np.inf
        inputs.gap.hi[:, role] = np.inf
        return inputs

    monkeypatch.setattr(lane_grid, "lane_change_input", blind)
    config = VerifyConfig(grid=SMALL)
    result = check_lane_chunk(config, 0, lane_grid_size(SMALL))
    assert result["violations"][check] > 0
    assert replay_lane_case(config, result["worst"]) is True


def test_planted_epsilon_bug_in_lane_keeping_is_found():
    """With the ε term removed the lane-keeping period check fails too."""
    config = VerifyConfig(shield=ShieldParams(response_time=0.0, allow_unsound=True), grid=SMALL)
    result = check_lane_chunk(config, 0, lane_grid_size(SMALL))
    assert result["violations"]["lane_keep_period"] + result["violations"]["lane_change_period"] > 0


#: The small grid with planned changes of up to 40 refused points per desired acceleration.
PLANS = VerifyConfig(shield=ShieldParams(lane_change_plans=True), grid=dataclasses.replace(SMALL, lc_plan_samples=40))


def test_plan_margins_match_the_per_step_check_on_random_plans():
    """The oracle's per-step margins agree with the shield's per-step check on random plans (drawn near the
    boundary): a plan passes the check only where every margin is >= 0 (the check may be stricter by its
    numeric margin)."""
    from cavshield.shield.lane_change_plan import Neighbours, plan_passes_per_step

    params = ShieldParams()
    rng = np.random.default_rng(1)
    n = round(params.lane_change_duration / params.control_period)
    passed = 0
    for _ in range(200):
        speed = rng.uniform(5, 30)
        nb = Neighbours(
            rng.uniform(20, 80),
            rng.uniform(5, 30),
            rng.uniform(20, 80),
            rng.uniform(5, 30),
            rng.uniform(5, 60),
            rng.uniform(5, 30),
        )
        level = rng.uniform(-params.brake_normal, params.accel_max)
        accel = np.clip(level + np.cumsum(rng.uniform(-0.3, 0.3, n)), -params.brake_normal, params.accel_max)
        ok = plan_passes_per_step(accel, speed, nb, params)
        low = float(np.min(lane_grid.plan_margins(accel, speed, nb, params, SMALL)))
        passed += ok
        if ok:
            assert low > -1e-9, (speed, nb, accel)
    assert passed > 0


def test_grid_plans_refused_changes_and_every_accepted_plan_passes():
    """With lane_change_plans the grid plans sampled refused points; the accepted plans have 0 violations."""
    result = check_lane_chunk(PLANS, 0, lane_grid_size(SMALL))
    assert result["counts"][lane_grid.PLAN_CHECK] > 0
    assert sum(result["violations"].values()) == 0, result["worst"]
    off = check_lane_chunk(VerifyConfig(grid=SMALL), 0, lane_grid_size(SMALL))
    assert lane_grid.PLAN_CHECK not in off["counts"]


def test_planted_skipped_per_step_check_is_found(monkeypatch):
    """A planner that accepts its plans without the per-step re-check makes violating plans, and the grid finds
    them (the saved case replays)."""
    from cavshield.shield import lane_change_planner

    monkeypatch.setattr(lane_change_planner, "plan_passes_per_step", lambda *args, **kwargs: True)
    result = check_lane_chunk(PLANS, 0, lane_grid_size(SMALL))
    assert result["violations"][lane_grid.PLAN_CHECK] > 0
    assert result["worst"]["check"] == lane_grid.PLAN_CHECK or result["violations"][lane_grid.PLAN_CHECK] > 0
    assert replay_lane_case(PLANS, result["worst"]) is True
