"""Tests of cavshield.env.safety.proven_shield: the ShieldedHook adapter, the ground-truth audit, and the closed loop in env."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.audit import audit_executed_actions
from cavshield.env.safety.hook import ShieldOutput, Unshielded
from cavshield.env.safety.proven_shield import ShieldedHook, check_sim_config
from cavshield.env.safety.shield_inputs import build_inputs, role_table
from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
from cavshield.env.simulator import SimConfig, step
from cavshield.shield.actions import Behaviour
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import Role
from cavshield.shield.uncertainty import UncertaintyBounds
from tests.env._states import make_state

P = ShieldParams()
KL, CL, CR, ES = (int(b) for b in Behaviour)


def test_role_table_reads_the_neighbour_table():
    """Vehicle 0 in lane 1: leader in lane 1 (50 m centres: 45 m gap), left leader, right follower."""
    state = make_state([[100.0, 150.0, 130.0, 80.0]], [[1, 1, 0, 2]], speed=[[20, 18, 25, 30]])
    gap, speed, index = role_table(state, find_neighbours(state, 3))
    assert gap[0, 0, Role.LEADER_SOURCE] == pytest.approx(45.0) and index[0, 0, Role.LEADER_SOURCE] == 1
    assert gap[0, 0, Role.LEADER_LEFT] == pytest.approx(25.0) and speed[0, 0, Role.LEADER_LEFT] == 25.0
    assert gap[0, 0, Role.FOLLOWER_RIGHT] == pytest.approx(15.0) and speed[0, 0, Role.FOLLOWER_RIGHT] == 30.0
    # Vehicle 2 is in lane 0: it has no left lane at all.
    assert np.isinf(gap[0, 2, Role.LEADER_LEFT]) and index[0, 2, Role.FOLLOWER_LEFT] == -1


def test_perception_bounds_widen_the_boxes():
    """Error bounds and message age widen gap and speed boxes around the truth (which stays inside)."""
    state = make_state([[100.0, 150.0]], [[1, 1]], speed=[[20.0, 18.0]])
    nb = find_neighbours(state, 3)
    bounds = UncertaintyBounds(position_error=1.0, speed_error=0.5, message_age=0.2)
    inputs = build_inputs(state, nb, np.zeros((1, 2), np.int64), np.zeros((1, 2)), P, bounds)
    lo, hi = inputs.gap.lo[0, 0, 0], inputs.gap.hi[0, 0, 0]
    spread = 18.5 * 0.2 + 3 * 0.04 / 2 - (17.5 * 0.2 - 6 * 0.04 / 2)  # accelerate vs brake from the speed box
    assert lo == pytest.approx(45.0 - 1.0 - spread) and hi == pytest.approx(45.0 + 1.0 + spread)
    assert inputs.neighbour_speed.lo[0, 0, 0] == pytest.approx(18.0 - 0.5 - 6 * 0.2)
    assert inputs.neighbour_speed.hi[0, 0, 0] == pytest.approx(18.0 + 0.5 + 3 * 0.2)


def test_hook_protocol_and_pass_through():
    """The hook returns (B, N) outputs; HDV entries are passed through untouched."""
    state = make_state([[100.0, 125.0, 300.0]], [[1, 1, 2]], speed=[[25.0, 0.0, 20.0]], is_cav=[[True, False, False]])
    nb = find_neighbours(state, 3)
    out = ShieldedHook(P)(state, nb, np.array([[CL, CR, KL]]), np.array([[2.0, 1.0, -1.0]]))
    assert isinstance(out, ShieldOutput)
    assert out.behaviour.tolist() == [[ES, CR, KL]]  # a stopped car 20 m ahead at 25 m/s: ES
    assert out.accel[0, 1] == 1.0 and out.accel[0, 2] == -1.0
    assert out.emergency.tolist() == [[True, False, False]]


def test_sim_config_mismatch_raises():
    """A simulator step or lane-change time that differs from the shield's parameters is refused."""
    with pytest.raises(ValueError, match="dt"):
        check_sim_config(P, SimConfig(dt=0.05, decision_period=1.0, lane_change_duration=2.0))
    with pytest.raises(ValueError, match="lane_change_duration"):
        ShieldedHook(P, sim_config=SimConfig(lane_change_duration=3.0))
    check_sim_config(P, SimConfig())


def test_audit_flags_unshielded_violation():
    """An unshielded CAV accelerating at 3 m/s^2 towards a stopped car 20 m ahead is flagged unsafe."""
    state = make_state([[100.0, 125.0]], [[1, 1]], speed=[[25.0, 0.0]], is_cav=[[True, False]])
    nb = find_neighbours(state, 3)
    out = Unshielded()(state, nb, np.array([[KL, KL]]), np.array([[3.0, 0.0]]))
    audit = audit_executed_actions(state, nb, out, P)
    assert audit.unsafe.tolist() == [[True, False]]
    assert audit.outside_invariant[0, 0] and audit.cut_in[0, 0]  # an HDV leader inside the D_s + ... zone
    shielded = ShieldedHook(P)(state, nb, np.array([[KL, KL]]), np.array([[3.0, 0.0]]))
    assert not audit_executed_actions(state, nb, shielded, P).unsafe.any()  # full braking: best effort


def run_freeway(
    density, cav_ratio, steps, batch, seed, bounds=UncertaintyBounds(), noise_seed=None, hard_brake_rate=0.0, hook=None
):
    """Closed loop in env with uniformly random CAV proposals through the hook; returns the counters."""
    fw = FreewayConfig(n_vehicles=30, cav_ratio=cav_ratio, density=density, shield=P)
    sim = SimConfig(hard_brake_rate=hard_brake_rate)
    rng = np.random.default_rng(seed)
    state = initial_state(fw, batch, rng)
    hook = ShieldedHook(P, bounds, sim_config=sim, noise_seed=noise_seed) if hook is None else hook
    nb = None
    counts = dict(
        unsafe=0, cav_at_fault=0, lost_invariant=0, cut_in=0, outside=0, es=0, lane_changes=0, min_headway=np.inf
    )
    was_outside = None
    for _ in range(steps):
        proposed = rng.integers(0, 3, state.shape)
        new_state, info = step(state, proposed, sim, rng, hook, nb)
        audit = audit_executed_actions(state, info.neighbours, info.shield_output, P)
        counts["unsafe"] += int(audit.unsafe.sum())
        counts["cav_at_fault"] += int(info.cav_at_fault.sum())
        counts["cut_in"] += int(audit.cut_in.sum())
        counts["outside"] += int(audit.outside_invariant.sum())
        counts["es"] += int(info.emergency.sum())
        counts["lane_changes"] += int((info.lane_change_started & state.is_cav).sum())
        if was_outside is not None:
            # Inside before, outside now, and not an HDV in front: the shield lost its invariant.
            counts["lost_invariant"] += int((audit.outside_invariant & ~audit.cut_in & ~was_outside).sum())
        was_outside = audit.outside_invariant
        # CAV headway (all occupied lanes) where the invariant held before the step.
        cav = state.is_cav & state.valid & ~audit.outside_invariant
        nb_after = info.neighbours_after
        lanes = np.stack([new_state.lane, new_state.target_lane], -1)
        gaps = np.take_along_axis(nb_after.leader_gap, np.clip(lanes, 0, 2), -1).min(-1)
        if cav.any():
            counts["min_headway"] = min(counts["min_headway"], float(gaps[cav].min()))
        state, nb = new_state, info.neighbours_after
    return counts


@pytest.mark.parametrize("cav_ratio", [1.0, 0.5])
@pytest.mark.parametrize("density", [0.1, 0.3, 0.5, 0.7, 0.9])
def test_freeway_random_proposals_are_never_unsafe(density, cav_ratio):
    """Random CAV proposals through Φ on the freeway: 0 unsafe actions, 0 CAV-at-fault collisions,
    no invariant lost by a CAV (other than HDV cut-ins), CAV headway > D_s where the invariant held."""
    counts = run_freeway(density, cav_ratio, steps=150, batch=2, seed=int(density * 10) + int(cav_ratio * 100))
    print(f"rho={density} cav_ratio={cav_ratio}: {counts}")
    assert counts["unsafe"] == 0
    assert counts["cav_at_fault"] == 0
    assert counts["lost_invariant"] == 0
    assert counts["min_headway"] > P.min_headway


def test_freeway_with_perception_noise_and_hard_braking():
    """With measurement noise inside the bounds, V2V age and HDV hard braking, nothing unsafe is executed."""
    bounds = UncertaintyBounds(position_error=1.0, speed_error=0.5, message_age=0.1)
    counts = run_freeway(0.3, 0.5, steps=150, batch=2, seed=7, bounds=bounds, noise_seed=3, hard_brake_rate=0.05)
    print(counts)
    assert counts["unsafe"] == 0 and counts["cav_at_fault"] == 0 and counts["lost_invariant"] == 0


def test_audit_is_not_vacuous_on_the_freeway():
    """The same closed loop with the unshielded hook does execute unsafe actions (the audit can fail)."""
    counts = run_freeway(0.3, 1.0, steps=100, batch=2, seed=3, hook=Unshielded())
    assert counts["unsafe"] > 0


def test_freeway_with_mpc_verified_lane_changes():
    """With the MPC as rule-4 verifier the closed loop changes lanes and still executes nothing unsafe."""
    hook = ShieldedHook(P, sim_config=SimConfig(), mpc=True)
    counts = run_freeway(0.1, 1.0, steps=100, batch=2, seed=1, hook=hook)
    assert counts["lane_changes"] > 0
    assert counts["unsafe"] == 0 and counts["cav_at_fault"] == 0 and counts["lost_invariant"] == 0


def test_hook_two_cavs_never_take_the_same_gap():
    """Two CAVs side by side in lanes 0 and 2 both propose lane 1: the hook lets only slot 0 change."""
    state = make_state([[100.0, 100.0]], [[0, 2]], speed=[[25.0, 25.0]], is_cav=[[True, True]])
    nb = find_neighbours(state, 3)
    out = ShieldedHook(P)(state, nb, np.array([[CR, CL]]), np.zeros((1, 2)))
    assert out.behaviour.tolist() == [[CR, KL]]
    assert out.changed.tolist() == [[False, True]]


def test_hdv_cut_in_is_flagged_and_full_braking_is_not_unsafe():
    """An HDV changing into the CAV's lane 10 m ahead breaks the invariant: cut_in, and ES at -b_ego is not unsafe."""
    state = make_state(
        [[100.0, 115.0]],
        [[1, 0]],
        target_lane=[[1, 1]],
        speed=[[25.0, 20.0]],
        is_cav=[[True, False]],
        lane_change_elapsed=[[0.0, 0.5]],
    )
    nb = find_neighbours(state, 3)
    out = ShieldedHook(P)(state, nb, np.array([[KL, KL]]), np.array([[1.0, 0.0]]))
    assert out.behaviour[0, 0] == ES and out.accel[0, 0] == -P.brake_ego
    audit = audit_executed_actions(state, nb, out, P)
    assert audit.cut_in[0, 0] and audit.outside_invariant[0, 0] and not audit.unsafe[0, 0]
    # Keeping the lane at a comfortable -1 m/s^2 instead would be unsafe.
    soft = ShieldOutput(
        behaviour=np.array([[KL, KL]]),
        accel=np.array([[-1.0, 0.0]]),
        changed=np.zeros((1, 2), bool),
        emergency=np.zeros((1, 2), bool),
    )
    assert audit_executed_actions(state, nb, soft, P).unsafe[0, 0]


@pytest.mark.parametrize("accel", [np.inf, np.nan, 50.0, P.accel_max + 1e-3])
def test_audit_flags_accelerations_above_the_normal_range_on_a_free_road(accel):
    """KL on an empty road with an acceleration above a_max (or non-finite) is unsafe; a_max itself is not."""
    state = make_state([[100.0]], [[1]], speed=[[20.0]], is_cav=[[True]])
    nb = find_neighbours(state, 3)

    def audit(a):
        out = ShieldOutput(
            behaviour=np.array([[KL]]),
            accel=np.array([[a]]),
            changed=np.zeros((1, 1), bool),
            emergency=np.zeros((1, 1), bool),
        )
        return bool(audit_executed_actions(state, nb, out, P).unsafe[0, 0])

    assert audit(accel)
    assert not audit(P.accel_max)
