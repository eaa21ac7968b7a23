"""The delay grid (cavshield.verify.delay_grid): the delayed physics against brute force, soundness of the
shield told δ, and the negative control (the shield told δ = 0) caught with a counterexample that replays."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.shield.params import ShieldParams
from cavshield.verify.config import GridSpec, UncertaintyBounds, VerifyConfig
from cavshield.verify.delay_grid import (
    DELAY_CHECKS,
    check_delay_chunk,
    delay_boundary_gaps,
    delay_grid_shape,
    delay_grid_size,
    delayed_invariant_margin,
    pending_commands,
    replay_delay_case,
)
from cavshield.verify.grid import run_grid

SMALL = GridSpec(n_speed=41, n_gap=60, substeps=10, lc_n_speed=3, lc_n_gap=3, chunk_points=20_000)


def _brute_min_headway(gap, v_e, v_l, pending, accel, delay, leader_accel, horizon, dt=1e-4):
    """Smallest headway [m] over ``horizon`` seconds by explicit small steps (exact per step for constant
    acceleration, speed clamped at 0): the ego holds ``pending`` for ``delay``, then ``accel`` for the
    control period, then brakes at b_ego; the leader follows ``leader_accel(t)``. Independent of the oracle."""
    params = ShieldParams()
    x_e, x_l, low = 0.0, gap, gap
    for k in range(int(round(horizon / dt))):
        t = k * dt
        a_e = (
            pending if t < delay - 1e-12 else accel if t < delay + params.control_period - 1e-12 else -params.brake_ego
        )
        a_l = leader_accel(t)
        for a, which in ((a_e, "e"), (a_l, "l")):
            v = v_e if which == "e" else v_l
            stop = v + a * dt < 0
            dx = v * v / (2 * -a) if stop else v * dt + a * dt * dt / 2
            v_new = 0.0 if stop else v + a * dt
            if which == "e":
                x_e, v_e = x_e + dx, v_new
            else:
                x_l, v_l = x_l + dx, v_new
        low = min(low, x_l - x_e)
    return low


@pytest.mark.parametrize("delay", [0.1, 0.3, 0.5])
def test_delayed_invariant_matches_brute_force_braking(delay):
    """Just inside the delayed invariant, a_max held for δ and then braking at b_ego keeps the headway above D_s
    against a leader braking at b_other; just outside it does not (states where the max term is active)."""
    params = ShieldParams()
    rng = np.random.default_rng(7)
    for _ in range(6):
        v_e, v_l = rng.uniform(10, 35), rng.uniform(0, 10)
        boundary = float(delay_boundary_gaps(np.array([v_e]), np.array([v_l]), params, delay)[0, 0])
        assert delayed_invariant_margin(boundary, v_e, v_l, params, delay) == pytest.approx(0, abs=1e-9)
        horizon = delay + params.control_period + (v_e + params.accel_max * delay) / params.brake_ego + 1
        # ES issued now: a_max acts for δ, then -b_ego (the control period's command is ES itself).
        low_in = _brute_min_headway(boundary + 0.05, v_e, v_l, 3.0, -6.0, delay, lambda t: -6.0, horizon, 1e-3)
        low_out = _brute_min_headway(boundary - 0.2, v_e, v_l, 3.0, -6.0, delay, lambda t: -6.0, horizon, 1e-3)
        assert low_in > params.min_headway and low_out < params.min_headway


def test_default_delay_grid_size():
    """The default delay grid: 53^2 speed pairs x (50 uniform + 4 boundaries x 8 offsets) gaps for each of 3 δ."""
    assert delay_grid_shape(GridSpec()) == (53, 53, 82)
    assert delay_grid_size(GridSpec()) == 53 * 53 * 82 * 3


@pytest.mark.parametrize("bounds", [UncertaintyBounds(), UncertaintyBounds(0.5, 0.3, 0.2)], ids=["exact", "uncertain"])
def test_shield_told_the_delay_passes_every_case(bounds):
    """The default shield told δ: no violation at any δ, pending command, measurement corner or leader corner;
    every check has cases and the smallest margin is the shield's numeric margin (1e-6 m), not below."""
    config = VerifyConfig(grid=SMALL, bounds=bounds)
    size = int(np.prod(delay_grid_shape(SMALL)))
    for i in range(len(SMALL.delays)):
        out = check_delay_chunk(config, i, 0, size)
        assert out["violations"] == dict.fromkeys(DELAY_CHECKS, 0), out["worst"]
        assert all(out["counts"][c] > 0 for c in DELAY_CHECKS)
        assert 0 < out["min_margin"] < 1e-3


def test_shield_ignoring_the_delay_fails_and_its_counterexample_replays():
    """Negative control: the shield told δ = 0 in a world with δ = 0.3 s keeps actions that break the headway;
    the worst case, re-simulated by brute force with its leader behaviour, violates D_s or the end invariant."""
    config = VerifyConfig(grid=SMALL)
    out = check_delay_chunk(config, 1, 0, int(np.prod(delay_grid_shape(SMALL))), told_delay=0.0)
    assert out["violations"]["delay_accepted"] > 0
    case = out["worst"]
    assert (
        case["check"] == "delay_accepted"
        and case["margin"] < 0
        and case["pending_accel"] in pending_commands(config.shield)
    )
    profile = case["neighbour"]

    def leader(t):
        return profile["accel_first"] if t < profile["switch_time"] - 1e-12 else profile["accel_second"]

    params = ShieldParams()
    # After the horizon the ego brakes at b_ego and the leader keeps its last corner or brakes: take braking.
    low = _brute_min_headway(
        case["gap"], case["speed_ego"], case["speed_leader"], case["pending_accel"], case["accel"], 0.3,
        lambda t: leader(t) if t < 0.4 else -params.brake_other, 0.4 + 60 / params.brake_ego,
    )  # fmt: skip
    assert low < params.min_headway
    assert replay_delay_case(config, case, told_delay=0.0)  # the saved case replays
    assert not replay_delay_case(config, case)  # the shield told δ decides differently there


def test_run_grid_reports_the_delay_checks():
    """``verify``'s grid part runs the delay grid beside the longitudinal and lane-change grids; an empty
    ``grid.delays`` turns it off."""
    tiny = dataclasses.replace(SMALL, n_speed=9, n_gap=12)
    result = run_grid(VerifyConfig(grid=tiny), progress=False)
    assert result.violations == 0, result.counterexample
    assert all(result.details["cases_by_check"][c] > 0 for c in DELAY_CHECKS)
    assert result.details["delays"] == [0.1, 0.3, 0.5]
    off = run_grid(VerifyConfig(grid=dataclasses.replace(tiny, delays=())), progress=False)
    assert not any(c in off.details["cases_by_check"] for c in DELAY_CHECKS)


@pytest.mark.parametrize(
    "field, value", [("delays", (0.1, 0.6)), ("delays", (-0.1,)), ("delay_fraction", 0.0), ("delay_fraction", 1.5)]
)
def test_bad_delay_grid_settings_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"grid.{field}"):
        GridSpec(**{field: value})
