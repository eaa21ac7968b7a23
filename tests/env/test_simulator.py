"""The pure batched step: purity, determinism, decision semantics, lane changes, highway-env platoon."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.safety.hook import Unshielded
from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
from cavshield.env.simulator import SimConfig, step
from cavshield.shield.actions import Behaviour
from tests.env._highway import add_vehicle, highway_road
from tests.env._states import assert_backends_agree, freeze, make_state

KL, CL, CR, ES = (int(b) for b in Behaviour)


def run(state, config, steps, seed, proposed=None, hook=None):
    """Run ``steps`` steps with read-only inputs; return the final state and the list of infos."""
    rng = np.random.default_rng(seed)
    hook = hook or Unshielded()
    proposed = np.zeros(state.shape, np.int64) if proposed is None else proposed
    proposed.flags.writeable = False
    infos = []
    for _ in range(steps):
        state, info = step(freeze(state), proposed, config, rng, hook)
        infos.append(info)
    return state, infos


def test_pure_and_deterministic_under_seed():
    """Read-only inputs are never written; the same seed gives the same run, another seed a different one."""
    config = SimConfig(hard_brake_rate=0.05)
    start = initial_state(FreewayConfig(), 4, np.random.default_rng(0))
    a, _ = run(start, config, 80, seed=1)
    b, _ = run(start, config, 80, seed=1)
    c, _ = run(start, config, 80, seed=2)
    for field in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name), err_msg=field.name)
    assert not np.array_equal(a.s, c.s)
    a.validate()


def test_reusing_neighbours_gives_the_same_step():
    """Passing StepInfo.neighbours_after to the next step equals recomputing the neighbours."""
    config = SimConfig()
    state = initial_state(FreewayConfig(), 2, np.random.default_rng(3))
    s1, info = step(state, np.zeros(state.shape, np.int64), config, np.random.default_rng(0), Unshielded())
    s2a, _ = step(s1, np.zeros(state.shape, np.int64), config, np.random.default_rng(0), Unshielded())
    s2b, _ = step(
        s1,
        np.zeros(state.shape, np.int64),
        config,
        np.random.default_rng(0),
        Unshielded(),
        neighbours=info.neighbours_after,
    )
    np.testing.assert_array_equal(s2a.s, s2b.s)
    np.testing.assert_array_equal(s2a.lane, s2b.lane)


def test_cav_lane_change_only_at_decision_steps_and_lasts_duration():
    """A CAV's CL starts only at a decision step, occupies both lanes for 2 s, and ends in lane - 1."""
    state = make_state(
        [[0.0, 500.0]],
        [[1, 1]],
        is_cav=[[True, False]],
        speed=[[20.0, 20.0]],
        desired_speed=[[20.0, 20.0]],
        readonly=False,
    )
    state = dataclasses.replace(state, time=np.array([0.1]))  # step 1: not a decision step
    config = SimConfig(hdv_lane_changes=False)
    proposed = np.array([[CL, KL]], np.int64)
    state, infos = run(state, config, 9, 0, proposed)  # steps 1..9
    assert not any(i.lane_change_started.any() for i in infos) and state.lane[0, 0] == 1
    state, infos = run(state, config, 1, 0, proposed)  # step 10: decision
    assert infos[0].lane_change_started[0, 0] and infos[0].decision_step[0]
    assert state.lane[0, 0] == 1 and state.target_lane[0, 0] == 0
    state, infos = run(state, config, 19, 0, np.array([[CR, KL]], np.int64))  # proposals ignored meanwhile
    assert all(i.proposed[0, 0] == CL for i in infos)
    assert infos[-1].lane_change_completed[0, 0] and state.lane[0, 0] == 0 and state.d[0, 0] == 0.0
    assert sum(i.lane_change_completed[0, 0] for i in infos) == 1


def test_infeasible_lane_change_is_keep_lane():
    """CL in lane 0 (no lane to the left) is executed as KL."""
    state = make_state([[0.0]], [[0]], is_cav=[[True]])
    _, infos = run(state, SimConfig(), 1, 0, np.array([[CL]], np.int64))
    assert infos[0].behaviour[0, 0] == KL and not infos[0].lane_change_started.any()


def test_hard_braking_never_exceeds_b_other():
    """With frequent hard-braking events no HDV brakes harder than 6 m/s^2 and some events happen."""
    config = SimConfig(hard_brake_rate=0.5, hard_brake_decel=6.0)
    state = initial_state(FreewayConfig(cav_ratio=0.0), 4, np.random.default_rng(0))
    _, infos = run(state, config, 50, 0)
    accel = np.stack([i.accel for i in infos])
    assert accel.min() >= -6.0 and any(i.hard_braking.any() for i in infos)
    assert all((i.behaviour[i.hard_braking] == ES).all() for i in infos)


def test_hdvs_change_lanes_and_stay_consistent():
    """On the default freeway HDVs do change lanes; lanes stay in range and d follows the lane bookkeeping."""
    state = initial_state(FreewayConfig(), 4, np.random.default_rng(1))
    state, infos = run(state, SimConfig(), 100, 0)
    assert sum(i.lane_change_started.sum() for i in infos) > 0
    assert state.lane.min() >= 0 and state.lane.max() <= 2
    steady = state.target_lane == state.lane
    np.testing.assert_allclose(state.d[steady], 4.0 * state.lane[steady])


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(dt=0.0), "dt"),
        (dict(decision_period=0.15), "decision_period"),
        (dict(lane_change_duration=0.05), "lane_change_duration"),
        (dict(n_lanes=0), "n_lanes"),
        (dict(hard_brake_decel=7.0), "hard_brake_decel"),
        (dict(hard_brake_rate=-1.0), "hard_brake_rate"),
        (dict(speed_limit=float("inf")), "speed_limit"),
    ],
)
def test_config_validation(kwargs, match):
    """Bad simulator values raise ValueError naming the field."""
    with pytest.raises(ValueError, match=match):
        SimConfig(**kwargs)


def test_bad_proposals_rejected():
    """Proposals of the wrong shape or with unknown codes raise ValueError."""
    state = make_state([[0.0, 50.0]], [[0, 1]], is_cav=[[True, True]])
    with pytest.raises(ValueError, match="shape"):
        step(state, np.zeros((1, 3), np.int64), SimConfig(), np.random.default_rng(0), Unshielded())
    with pytest.raises(ValueError, match="codes"):
        step(state, np.array([[0, 7]]), SimConfig(), np.random.default_rng(0), Unshielded())


def _platoon():
    xs = np.array([0.0, 30.0, 55.0, 90.0, 120.0])
    speeds = np.array([25.0, 22.0, 20.0, 24.0, 15.0])
    targets = np.array([30.0, 28.0, 30.0, 26.0, 18.0])
    return xs, speeds, targets


def test_one_step_equals_highway_env_up_to_the_integrator():
    """One step from the same platoon: speeds equal highway-env's (v + a dt); our position is ahead by a dt^2/2.

    highway-env integrates s += v dt (old speed), v += a dt; the exact integrator adds a dt^2 / 2.
    """
    xs, speeds, targets = _platoon()
    road = highway_road(n_lanes=1)
    vehicles = [add_vehicle(road, x, 0, v, t, enable_lane_change=False) for x, v, t in zip(xs, speeds, targets)]
    road.act()
    road.step(0.1)
    state = make_state([xs], [[0] * 5], speed=[speeds], desired_speed=[targets], road_length=1e7)
    new, info = step(
        state,
        np.zeros((1, 5), np.int64),
        SimConfig(n_lanes=1, hdv_lane_changes=False, speed_limit=1000.0),
        np.random.default_rng(0),
        Unshielded(),
    )
    hw_x = np.array([v.position[0] for v in vehicles])
    hw_v = np.array([v.speed for v in vehicles])
    np.testing.assert_allclose(new.speed[0], hw_v, atol=1e-9)
    np.testing.assert_allclose(new.s[0] - hw_x, info.accel[0] * 0.1**2 / 2, atol=1e-9)


def test_platoon_trajectory_matches_highway_env():
    """A 5-car single-lane platoon over 30 s stays within 0.75 m and 0.25 m/s of highway-env's.

    Tolerance: highway-env's Euler step lags the exact integrator by a dt^2/2 per step, i.e. by
    (dt/2) (v(t) - v(0)) in total; the speeds here change by up to 10 m/s -> 0.5 m, plus 0.25 m for the
    feedback of that offset through IDM. Speeds then differ by the IDM response to that offset (measured
    0.13 m/s).
    """
    xs, speeds, targets = _platoon()
    road = highway_road(n_lanes=1)
    vehicles = [add_vehicle(road, x, 0, v, t, enable_lane_change=False) for x, v, t in zip(xs, speeds, targets)]
    state = make_state([xs], [[0] * 5], speed=[speeds], desired_speed=[targets], road_length=1e7)
    config = SimConfig(n_lanes=1, hdv_lane_changes=False, speed_limit=1000.0)
    rng = np.random.default_rng(0)
    worst_s = worst_v = 0.0
    for _ in range(300):
        road.act()
        road.step(0.1)
        state, _ = step(state, np.zeros((1, 5), np.int64), config, rng, Unshielded())
        worst_s = max(worst_s, np.abs(np.array([v.position[0] for v in vehicles]) - state.s[0]).max())
        worst_v = max(worst_v, np.abs(np.array([v.speed for v in vehicles]) - state.speed[0]).max())
    assert worst_s < 0.75 and worst_v < 0.25


@pytest.mark.parametrize("delta,clamp", [(4.0, False), (3.5, True)])
def test_idm_backends_agree(delta, clamp):
    """Compiled and numpy occupied-lane IDM agree: bit-identical for δ = 4, to 1e-14 relative otherwise (pow)."""
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.vehicles.idm import IDMParams
    from cavshield.env.vehicles.occupied_lanes import DEFAULT_BACKEND, occupied_lane_idm

    if DEFAULT_BACKEND != "numba":
        pytest.skip("numba not installed: only the numpy path exists")
    rng = np.random.default_rng(4)
    lanes = rng.integers(0, 3, size=(5, 20))
    state = make_state(
        rng.uniform(0, 300, (5, 20)),
        lanes,
        road_length=300.0,
        speed=rng.uniform(0, 35, (5, 20)),
        desired_speed=rng.uniform(0, 35, (5, 20)),
        target_lane=np.where(rng.random((5, 20)) < 0.3, np.clip(lanes - 1, 0, 2), lanes),
        valid=rng.random((5, 20)) < 0.9,
    )
    nb = find_neighbours(state, 3)
    params = IDMParams(delta=delta, clamp_desired_gap=clamp)
    a = occupied_lane_idm(state, nb, state.desired_speed, params, backend="numba")
    b = occupied_lane_idm(state, nb, state.desired_speed, params, backend="numpy")
    valid = state.valid
    if delta == 4.0:
        np.testing.assert_array_equal(a[valid], b[valid])
    else:
        np.testing.assert_allclose(a[valid], b[valid], rtol=1e-14, atol=1e-12)


def test_simultaneous_starts_into_one_lane_are_cancelled_for_hdvs():
    """Two HDVs starting into lane 1 in the same step 10 m apart both yield (< d0 + v T = 10 + 1.5*20 m);
    500 m apart both go; a CAV start is never cancelled (the shield decides for CAVs)."""
    from cavshield.env.step_advance import _cancel_conflicting_hdv_starts

    config = SimConfig()
    near = make_state([[0.0, 10.0]], [[0, 2]], speed=[[20.0, 20.0]])
    assert _cancel_conflicting_hdv_starts(near, np.array([[1, -1]]), config).tolist() == [[0, 0]]
    far = make_state([[0.0, 500.0]], [[0, 2]], speed=[[20.0, 20.0]])
    assert _cancel_conflicting_hdv_starts(far, np.array([[1, -1]]), config).tolist() == [[1, -1]]
    mixed = make_state([[0.0, 10.0]], [[0, 2]], speed=[[20.0, 20.0]], is_cav=[[True, False]])
    assert _cancel_conflicting_hdv_starts(mixed, np.array([[1, -1]]), config).tolist() == [[1, 0]]


@pytest.mark.parametrize("density", [0.2, 0.8])
def test_backends_give_identical_runs(density):
    """step(backend="numba") and the pure-numpy reference path produce identical trajectories and infos
    (random CAV proposals incl. impossible lane changes, MOBIL, hard braking, conflicts, collisions)."""
    from cavshield.env.vehicles.occupied_lanes import DEFAULT_BACKEND

    if DEFAULT_BACKEND != "numba":
        pytest.skip("numba not installed: only the numpy path exists")
    config = SimConfig(hard_brake_rate=0.2)
    start = initial_state(FreewayConfig(density=density), 6, np.random.default_rng(9))
    info_fields = (
        "behaviour",
        "accel",
        "collision",
        "at_fault",
        "lane_change_started",
        "lane_change_completed",
        "hard_braking",
        "realised_accel",
    )
    trace = assert_backends_agree(start, config, 120, info_fields)
    started = sum(int(info.lane_change_started.sum()) for _, info in trace)
    assert started > 0
