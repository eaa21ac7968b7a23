"""Scripted adversarial HDVs (cavshield.env.vehicles.scripted) and the simulator's hook."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.hook import Unshielded
from cavshield.env.simulator import SimConfig, step
from cavshield.env.vehicles.scripted import (
    AdversarialDrivers,
    AdversaryParams,
    Mode,
    ScriptedCommand,
    adversarial_command,
    draw_adversaries,
)
from tests.env._states import make_state


def _table(shape, mode, **values):
    base = dict(
        start=0.0, min_gap=1.0, brake_delay=1.0, brake=5.0, brake_on=1.0, brake_off=1.0, cycles=2.0, cooldown=1.0
    )
    base.update(values)
    table = {k: np.full(shape, float(v)) for k, v in base.items()}
    table["mode"] = np.asarray(mode)
    return table


def _scene():
    """HDV (slot 0) in lane 1 at s = 50; CAVs behind in lane 0 (s = 30, gap 15 m) and lane 2 (s = 40, gap 5 m)."""
    state = make_state(
        [[50.0, 30.0, 40.0, 200.0, 210.0]], [[1, 0, 2, 0, 2]], is_cav=[[False, True, True, False, False]]
    )
    return state, find_neighbours(state, 3)


def test_cut_in_picks_the_smallest_gap_and_then_brake_checks():
    """The HDV cuts into lane 2 (CAV gap 5 m < 15 m), then brakes at 5 m/s^2 in [1, 2) s and [3, 4) s after."""
    state, nb = _scene()
    table = _table(state.shape, [[int(Mode.CUT_IN)] + [int(Mode.NONE)] * 4])
    command, cut = adversarial_command(table, np.full(state.shape, -np.inf), state, nb)
    assert command.lane_offset[0].tolist() == [1, 0, 0, 0, 0] and command.active[0, 0] and np.isnan(command.accel[0, 0])
    assert cut[0, 0] == 0.0 and not command.active[0, 1:].any()
    for t, braking in ((0.5, False), (1.5, True), (2.5, False), (3.5, True), (4.5, False)):
        later = make_state(
            [[50.0, 30.0, 40.0, 200.0, 210.0]], [[2, 0, 2, 0, 2]], is_cav=[[False, True, True, False, False]]
        )
        later = dataclasses.replace(later, time=np.array([t]))
        cmd, _ = adversarial_command(table, cut, later, find_neighbours(later, 3))
        assert bool(cmd.active[0, 0]) == braking, t
        assert cmd.lane_offset[0, 0] == 0
        if braking:
            assert cmd.accel[0, 0] == -5.0


def test_cut_in_respects_min_gap_and_needs_a_cav_follower():
    """No adjacent CAV follower with both gaps >= min_gap: no cut-in."""
    state, nb = _scene()
    table = _table(state.shape, [[int(Mode.CUT_IN)] + [int(Mode.NONE)] * 4], min_gap=20.0)
    command, cut = adversarial_command(table, np.full(state.shape, -np.inf), state, nb)
    assert not command.active.any() and not np.isfinite(cut).any()


def test_speed_up_into_a_closing_gap():
    """An HDV behind a slower CAV speeds up (accel +inf, clipped by the simulator to a_other_max); behind a faster
    one it does not."""
    state = make_state([[0.0, 30.0]], [[0, 0]], speed=[[25.0, 20.0]], is_cav=[[False, True]])
    table = _table(state.shape, [[int(Mode.SPEED_UP), int(Mode.NONE)]])
    command, _ = adversarial_command(table, np.full(state.shape, -np.inf), state, find_neighbours(state, 1))
    assert command.active[0, 0] and command.accel[0, 0] == np.inf
    slow = make_state([[0.0, 30.0]], [[0, 0]], speed=[[15.0, 20.0]], is_cav=[[False, True]])
    command, _ = adversarial_command(table, np.full(slow.shape, -np.inf), slow, find_neighbours(slow, 1))
    assert not command.active.any()


def test_simulator_applies_commands_within_hdv_bounds():
    """The hook's accelerations are clipped to [-idm.accel_limit, idm.accel_comfort]; CAV entries are ignored;
    a commanded lane change starts."""
    state = make_state([[0.0, 100.0, 300.0]], [[0, 1, 1]], is_cav=[[False, False, True]])
    sim = SimConfig(n_lanes=3, hdv_lane_changes=False)

    def hook(s, nb, config):
        return ScriptedCommand(
            active=np.array([[True, True, True]]),
            accel=np.array([[-50.0, np.nan, -50.0]]),
            lane_offset=np.array([[0, 1, 1]]),
        )

    new, info = step(state, np.zeros((1, 3), np.int64), sim, np.random.default_rng(0), Unshielded(), scripted=hook)
    assert info.accel[0, 0] == -sim.idm.accel_limit
    assert info.lane_change_started[0].tolist() == [False, True, False]
    assert info.accel[0, 2] != -sim.idm.accel_limit  # the CAV is not scripted
    plain, plain_info = step(state, np.zeros((1, 3), np.int64), sim, np.random.default_rng(0), Unshielded())
    assert info.accel[0, 1] == plain_info.accel[0, 1]  # NaN keeps IDM


def test_draw_is_seeded_and_picks_hdvs():
    """Same seed, same table; only valid HDVs are scripted, at most n per episode."""
    state = make_state(np.zeros((4, 10)), np.zeros((4, 10)), is_cav=np.arange(10) < 4)
    a = AdversarialDrivers(state, n_adversaries=3, seed=1)
    b = AdversarialDrivers(state, n_adversaries=3, seed=1)
    assert all(np.array_equal(a.table[k], b.table[k]) for k in a.table)
    scripted = a.table["mode"] != int(Mode.NONE)
    assert np.all(scripted.sum(axis=1) == 3) and not scripted[:, :4].any()
    with pytest.raises(ValueError, match="n_adversaries"):
        draw_adversaries(state, -1, AdversaryParams(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="brake_on"):
        AdversaryParams(brake_on=(2.0, 1.0))
