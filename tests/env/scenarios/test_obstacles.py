"""Stationary obstacles and lane closures: they never move, they lead everyone behind them (neighbour
table, IDM, MOBIL, the shield), MOBIL merges out of a closing lane and never into it, the shield never
lets a CAV into the closed stretch, both backends agree, and the audit stays clean on every scenario."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.env.neighbours import DEFAULT_BACKEND, find_neighbours
from cavshield.env.safety.audit import audit_executed_actions
from cavshield.env.safety.hook import Unshielded
from cavshield.env.safety.proven_shield import ShieldedHook
from cavshield.env.safety.shield_inputs import build_inputs, role_table
from cavshield.env.scenarios import registry
from cavshield.env.scenarios.lane_drop import LaneDropConfig
from cavshield.env.scenarios.obstacles import Obstacle, forced_merge, lane_closure, validate_obstacles
from cavshield.env.simulator import SimConfig, step
from cavshield.env.vehicles.idm import IDMParams, idm_acceleration
from cavshield.env.vehicles.mobil import MOBILParams, mobil_decision
from cavshield.env.vehicles.occupied_lanes import occupied_lane_idm
from cavshield.shield.actions import Behaviour
from cavshield.shield.params import ShieldParams
from tests.env._states import assert_backends_agree, freeze, make_state, random_states
from tests.env.test_neighbours import brute_force

KL, CL, CR, ES = (int(b) for b in Behaviour)
BACKENDS = ["numpy"] + (["numba"] if DEFAULT_BACKEND == "numba" else [])
needs_numba = pytest.mark.skipif(DEFAULT_BACKEND != "numba", reason="numba not installed: only the numpy path exists")


def with_obstacles(state, mask):
    """``state`` with the slots in ``mask`` turned into obstacles (speed 0, no lane change), read-only."""
    mask = np.asarray(mask, dtype=bool)
    return freeze(
        dataclasses.replace(
            state,
            is_obstacle=mask.copy(),
            speed=np.where(mask, 0.0, state.speed),
            desired_speed=np.where(mask, 0.0, state.desired_speed),
            target_lane=np.where(mask, state.lane, state.target_lane),
            lane_change_elapsed=np.where(mask, 0.0, state.lane_change_elapsed),
            is_cav=state.is_cav & ~mask,
        )
    )


def closure_scene(ego_s, ego_lane, ego_speed=20.0, is_cav=False, others=()):
    """A 1000 m ring, lane 2 closed over [500, 700): slot 0 the ego, then ``others`` (s, lane), last the closure."""
    s = [ego_s] + [o[0] for o in others] + [600.0]
    lane = [ego_lane] + [o[1] for o in others] + [2]
    n = len(s)
    length = [5.0] * (n - 1) + [200.0]
    cav = [is_cav] + [False] * (n - 1)
    state = make_state([s], [lane], speed=[[ego_speed] + [25.0] * (n - 2) + [0.0]], length=[length], is_cav=[cav])
    return with_obstacles(state, [[False] * (n - 1) + [True]])


# ----- the obstacle dataclass ---------------------------------------------------------------------------
def test_obstacle_validation():
    """Bad lanes, extents, kinds and overlapping obstacles raise ValueError naming the problem."""
    for kwargs, word in (
        ({"lane": -1, "start": 0.0}, "lane"),
        ({"lane": 0, "start": -1.0}, "start"),
        ({"lane": 0, "start": 0.0, "length": 0.0}, "length"),
        ({"lane": 0, "start": 0.0, "kind": "cone"}, "kind"),
    ):
        with pytest.raises(ValueError, match=word):
            Obstacle(**kwargs)
    a, b = Obstacle(0, 990.0, 20.0), Obstacle(0, 5.0)  # a wraps past s = 0 onto b
    with pytest.raises(ValueError, match="overlap"):
        validate_obstacles((a, b), 1000.0, 3, 4.0, "X")
    validate_obstacles((a, Obstacle(1, 5.0)), 1000.0, 3, 4.0, "X")  # other lane: fine
    with pytest.raises(ValueError, match="lanes"):
        validate_obstacles((Obstacle(3, 0.0),), 1000.0, 3, 4.0, "X")
    closure = lane_closure(1, 100.0, 50.0, 4.0)
    assert (closure.centre, closure.end, closure.width, closure.kind) == (125.0, 150.0, 4.0, "closure")


def test_state_rejects_moving_or_cav_obstacles():
    """TrafficState.validate refuses an obstacle that moves or is a CAV."""
    state = make_state([[0.0, 50.0]], [[0, 0]], readonly=False)
    moving = dataclasses.replace(state, is_obstacle=np.array([[False, True]]))
    with pytest.raises(ValueError, match="stand still"):
        moving.validate()
    cav = with_obstacles(state, [[False, True]])
    with pytest.raises(ValueError, match="CAV"):
        dataclasses.replace(cav, is_cav=np.array([[True, True]])).validate()
    cav.validate()


# ----- neighbours ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=80, deadline=None)
@given(state=random_states(max_vehicles=10), data=st.data())
def test_obstacles_are_neighbours_like_any_vehicle(backend, state, data):
    """With some slots turned into (long) obstacles, the table still equals the brute-force scan: an obstacle is
    the leader of whoever is next behind it in its lane."""
    mask = np.array(data.draw(st.lists(st.booleans(), min_size=state.s.size, max_size=state.s.size)), bool)
    mask = mask.reshape(state.shape)
    long = np.where(mask, state.length * data.draw(st.floats(1.0, 8.0)), state.length)
    state = with_obstacles(dataclasses.replace(state, length=long), mask)
    nb = find_neighbours(state, 3, backend=backend)
    for key, expected in brute_force(state, 3).items():
        np.testing.assert_allclose(getattr(nb, key), expected, rtol=0, atol=1e-9, err_msg=key)


# ----- the step: obstacles never move ---------------------------------------------------------------------
@pytest.mark.parametrize("name", ["lane-drop", "obstacle-corner", "obstacle-corner-random"])
def test_obstacles_never_move(name):
    """Over 200 steps with hard braking and random proposals, every obstacle's fields stay exactly as they were."""
    config = registry.make_config(name)
    state = registry.initial_state(config, 3, np.random.default_rng(0))
    start = state
    sim = SimConfig(hard_brake_rate=0.3)
    rng, proposals = np.random.default_rng(1), np.random.default_rng(2)
    for _ in range(200):
        state, info = step(freeze(state), proposals.integers(0, 3, state.shape), sim, rng, Unshielded())
        ob = state.is_obstacle
        assert not info.lane_change_started[ob].any() and not info.hard_braking[ob].any()
    ob = start.is_obstacle
    for field in ("s", "d", "speed", "lane", "target_lane", "length"):
        np.testing.assert_array_equal(getattr(state, field)[ob], getattr(start, field)[ob], err_msg=field)
    assert np.all(state.accel[ob] == 0) and np.all(state.behaviour[ob] == KL)


@pytest.mark.parametrize("backend", BACKENDS)
def test_closure_end_is_a_stationary_leader_for_idm(backend):
    """IDM of a vehicle in the closed lane is IDM behind a standing leader at the closure's start (gap + 5 m)."""
    state = closure_scene(ego_s=400.0, ego_lane=2)
    nb = find_neighbours(state, 3)
    gap = 500.0 - 402.5
    assert nb.leader_index[0, 0, 2] == 1 and nb.leader_gap[0, 0, 2] == pytest.approx(gap)
    accel = occupied_lane_idm(state, nb, state.desired_speed, IDMParams(), backend=backend)
    assert accel[0, 0] == pytest.approx(float(idm_acceleration(20.0, 30.0, gap + 5.0, 0.0, IDMParams())))


def test_hdvs_stop_before_the_closure_without_lane_changes():
    """HDVs that may not change lane stop in front of the closure: no collision, 5 m IDM jam gap kept."""
    config = LaneDropConfig(cav_ratio=0.0, density=0.2)
    state = registry.initial_state(config, 2, np.random.default_rng(4))
    sim = SimConfig(hdv_lane_changes=False)
    rng = np.random.default_rng(0)
    for _ in range(900):
        state, info = step(state, np.zeros(state.shape, np.int64), sim, rng, Unshielded())
        assert not info.collision.any()
    nb = info.neighbours_after
    closure = int(np.flatnonzero(state.is_obstacle[0])[0])
    behind = (nb.leader_index[..., 2] == closure) & (state.lane == 2) & ~state.is_obstacle
    assert behind.any() and np.all(state.speed[behind] < 0.5)
    assert np.all(nb.leader_gap[..., 2][behind] > 4.0)  # IDM's jam gap d0 - 5 m = 5 m, approached from above


# ----- MOBIL --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
def test_mobil_never_enters_a_closed_lane(backend):
    """Beside the closure, or within the horizon upstream of it, MOBIL refuses lane 2 even with a slow leader
    ahead in lane 1; far upstream (beyond the horizon) the same incentive is accepted."""
    mobil = MOBILParams()
    for ego_s, allowed in ((550.0, False), (650.0, False), (300.0, False), (100.0, True)):
        state = closure_scene(ego_s=ego_s, ego_lane=1, others=[(ego_s + 25.0, 1)])  # a slow leader in lane 1
        state = freeze(dataclasses.replace(state, speed=np.array([[20.0, 2.0, 0.0]])))
        nb = find_neighbours(state, 3)
        offset = mobil_decision(state, nb, np.array([0]), 3, state.desired_speed, IDMParams(), mobil, backend=backend)
        assert (offset[0, 0] == 1) == allowed, ego_s  # (lane 0 may be taken instead: it is free)


@pytest.mark.parametrize("backend", BACKENDS)
def test_mobil_mandatory_merge(backend):
    """Within the horizon of the closure MOBIL leaves lane 2 even without a speed gain, and even standing still;
    without the closure (or beyond the horizon) the same vehicle keeps its lane."""
    for ego_s, speed, expected in ((400.0, 20.0, -1), (480.0, 0.0, -1), (100.0, 20.0, 0)):
        state = closure_scene(ego_s=ego_s, ego_lane=2, ego_speed=speed, others=[(ego_s + 60.0, 1)])
        nb = find_neighbours(state, 3)
        offset = mobil_decision(
            state, nb, np.array([0]), 3, state.desired_speed, IDMParams(), MOBILParams(), backend=backend
        )
        assert offset[0, 0] == expected, (ego_s, speed)
    no_mandatory = MOBILParams(mandatory_horizon=0.0)  # plain MOBIL: a standing vehicle never changes lane
    state = closure_scene(ego_s=480.0, ego_lane=2, ego_speed=0.0, others=[(540.0, 1)])
    nb = find_neighbours(state, 3)
    offset = mobil_decision(
        state, nb, np.array([0]), 3, state.desired_speed, IDMParams(), no_mandatory, backend=backend
    )
    assert offset[0, 0] == 0


@needs_numba
@settings(max_examples=80, deadline=None)
@given(state=random_states(max_vehicles=10), data=st.data())
def test_mobil_backends_agree_with_obstacles(state, data):
    """MOBIL's compiled kernel and numpy path give the same decisions with obstacles anywhere."""
    mask = np.array(data.draw(st.lists(st.booleans(), min_size=state.s.size, max_size=state.s.size)), bool)
    state = with_obstacles(state, mask.reshape(state.shape))
    nb = find_neighbours(state, 3)
    slots = np.arange(state.shape[1])
    mobil = MOBILParams(politeness=data.draw(st.sampled_from([0.0, 0.5])), mandatory_horizon=100.0)
    speed = np.maximum(state.desired_speed, 0.0)
    a = mobil_decision(state, nb, slots, 3, speed, IDMParams(), mobil, backend="numba")
    b = mobil_decision(state, nb, slots, 3, speed, IDMParams(), mobil, backend="numpy")
    np.testing.assert_array_equal(a, b)


def test_hdvs_merge_out_before_the_end():
    """All-HDV lane drop: MOBIL's mandatory change takes nearly every vehicle of the closing lane out of it before
    the end, and no HDV ever enters the closed stretch (no collision)."""
    config = LaneDropConfig(cav_ratio=0.0, density=0.15)
    state = registry.initial_state(config, 4, np.random.default_rng(2))
    sim = SimConfig()
    rng = np.random.default_rng(0)
    in_lane_2 = (state.lane == 2) & ~state.is_obstacle
    left_lane_2 = np.zeros_like(in_lane_2)
    for _ in range(1000):
        before = state
        state, info = step(state, np.zeros(state.shape, np.int64), sim, rng, Unshielded())
        assert not info.collision.any()
        left_lane_2 |= info.lane_change_started & (before.lane == 2)
    # at >= 20 m/s every vehicle reaches the zone within 100 s on the 2000 m ring
    assert in_lane_2.sum() >= 20 and left_lane_2[in_lane_2].mean() >= 0.9


# ----- the shield ----------------------------------------------------------------------------------------
def test_shield_sees_the_closure_as_a_stationary_leader():
    """The shield's input for a CAV in the closed lane has the closure as its source-lane leader at speed 0, and
    a CAV beside the closure has it in the target lane with a negative gap."""
    state = closure_scene(ego_s=400.0, ego_lane=2, is_cav=True)
    gap, speed, index = role_table(state, find_neighbours(state, 3))
    assert index[0, 0, 0] == 1 and speed[0, 0, 0] == 0 and gap[0, 0, 0] == pytest.approx(97.5)
    state = closure_scene(ego_s=650.0, ego_lane=1, is_cav=True)
    gap, speed, index = role_table(state, find_neighbours(state, 3))
    assert index[0, 0, 4] == 1 and gap[0, 0, 4] < 0  # right follower: the closure, overlapping
    inputs = build_inputs(state, find_neighbours(state, 3), np.array([[CR, KL]]), np.zeros((1, 2)), ShieldParams())
    assert inputs.gap.lo[0, 0, 4] < 0


@pytest.mark.parametrize("ego_s", [450.0, 550.0, 650.0])
def test_shield_refuses_a_change_into_the_closed_stretch(ego_s):
    """A CAV beside the closure or close upstream of it that proposes CR into lane 2 keeps its lane."""
    state = closure_scene(ego_s=ego_s, ego_lane=1, is_cav=True)
    hook = ShieldedHook(ShieldParams(), mpc=False)
    out = hook(state, find_neighbours(state, 3), np.array([[CR, KL]]), np.zeros((1, 2)))
    assert out.behaviour[0, 0] == KL and out.changed[0, 0]


@pytest.mark.parametrize("name", ["lane-drop", "trucks", "obstacle-corner", "obstacle-corner-random"])
def test_shielded_audit_is_clean(name):
    """Random CAV proposals through the shield: 0 unsafe actions, 0 CAV-at-fault collisions, and no CAV ever
    overlaps an obstacle."""
    config = registry.make_config(name)
    sim = SimConfig()
    params = ShieldParams()
    hook = ShieldedHook(params, sim_config=sim, mpc=False)
    state = registry.initial_state(config, 2, np.random.default_rng(5))
    rng, proposals = np.random.default_rng(0), np.random.default_rng(1)
    nb = find_neighbours(state, sim.n_lanes)
    for _ in range(300):
        before = state
        state, info = step(state, proposals.integers(0, 3, state.shape), sim, rng, hook, neighbours=nb)
        nb = info.neighbours_after
        audit = audit_executed_actions(before, info.neighbours, info.shield_output, params)
        assert not audit.unsafe.any() and not info.cav_at_fault.any()
        assert not (info.collision & state.is_cav).any()


# ----- backends --------------------------------------------------------------------------------------------
@needs_numba
@pytest.mark.parametrize("name", ["lane-drop", "trucks", "obstacle-corner"])
def test_backends_give_identical_runs_with_obstacles(name):
    """step(backend="numba") and the numpy reference are bit-identical on the new scenarios (MOBIL's mandatory
    changes, closures, trucks, hard braking, random proposals)."""
    config = registry.make_config(name, cav_ratio=0.5)  # mixed traffic: the HDVs use MOBIL
    start = registry.initial_state(config, 3, np.random.default_rng(11))
    info_fields = ("behaviour", "accel", "collision", "at_fault", "lane_change_started")
    trace = assert_backends_agree(start, SimConfig(hard_brake_rate=0.1), 150, info_fields)
    changes = sum(int(info.lane_change_started[~state.is_cav].sum()) for state, info in trace)
    assert changes > 0  # MOBIL decided something


# ----- the forced-merge rule ---------------------------------------------------------------------------------
def test_forced_merge_leaves_a_blocked_lane_and_refuses_entering_one():
    """A CAV in the closing lane is sent left (the only free side); a CAV in lane 1 next to the zone may not
    propose CR; far from the zone nothing is forced or refused."""
    state = closure_scene(ego_s=400.0, ego_lane=2, is_cav=True, others=[(420.0, 1)])
    state = freeze(dataclasses.replace(state, is_cav=np.array([[True, True, False]])))
    offset, refuse = forced_merge(state, find_neighbours(state, 3), 2)
    assert offset[0].tolist() == [-1, 0]
    assert refuse[0, :, 1].tolist() == [False, False, True]  # the CAV in lane 1: CR refused
    far = closure_scene(ego_s=100.0, ego_lane=2, is_cav=True)
    offset, refuse = forced_merge(far, find_neighbours(far, 3), 1)
    assert offset[0, 0] == 0 and not refuse[0, 1, 0]  # CL allowed; CR leaves the road (refused, infeasible anyway)
