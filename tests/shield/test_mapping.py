"""Tests of cavshield.shield.mapping (Φ): semantics, order, reasons, totality, exact soundness, bad inputs, shapes."""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield import ops
from cavshield.shield.actions import Behaviour
from cavshield.shield.lane_change import is_safe_cut_in, lane_change_leader_safe
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import NO_ROLE, Constraint, Role, ShieldInput, decode_reason, make_input, reason_code
from cavshield.shield.reachability import Box
from cavshield.shield.safe_distance import is_safe_distance
from tests.shield.random_inputs import random_neighbours
from tests.strategies import exact_params, shield_inputs

P = ShieldParams()
F = Fraction
KL, CL, CR, ES = (int(b) for b in Behaviour)


def decide(**kwargs):
    return map_actions(make_input(**kwargs), P)


def test_free_road_keeps_every_proposal():
    """With no neighbour at all, every proposal whose target lane exists is executed unchanged."""
    for action in (KL, CL, CR):
        d = decide(speed=25.0, proposed=action, lane=1, n_lanes=3, desired_accel=1.0)
        assert int(d.behaviour) == action and not bool(d.changed)
        assert float(d.accel) == 1.0  # desired is inside [-b_normal, a_max]


def test_missing_lane_falls_back_to_keep_lane():
    """CL from the leftmost lane is rejected with NO_LANE and Φ falls back to KL (first in the order)."""
    d = decide(speed=25.0, proposed=CL, lane=0, n_lanes=3)
    assert int(d.behaviour) == KL and bool(d.changed)
    assert decode_reason(int(d.reason[CL])) == "NO_LANE"


def test_cut_in_rejected_with_reason():
    """A close, fast follower in the right lane rejects CR with reason CUT_IN (FOLLOWER_RIGHT)."""
    d = decide(speed=20.0, proposed=CR, right_follower_gap=30.0, right_follower_speed=25.0)
    assert int(d.behaviour) == KL
    assert int(d.reason[CR]) == int(reason_code(Constraint.CUT_IN, Role.FOLLOWER_RIGHT))
    assert bool(d.safe[CL]) and bool(d.safe[KL])


def test_target_leader_rejects_lane_change():
    """A slow leader 30 m ahead in the left lane rejects CL by rule 1 w.r.t. LEADER_LEFT."""
    d = decide(speed=20.0, proposed=CL, left_leader_gap=30.0, left_leader_speed=10.0)
    assert int(d.behaviour) == KL
    assert decode_reason(int(d.reason[CL])) in ("LANE_CHANGE_LEADER (LEADER_LEFT)", "ENVELOPE (LEADER_LEFT)")


def test_emergency_stop_when_nothing_is_safe():
    """A stopped leader 30 m ahead of a 25 m/s ego leaves no safe action: ES, braking within [-b_ego, a*)."""
    d = decide(speed=25.0, proposed=KL, leader_gap=30.0, leader_speed=0.0, desired_accel=1.0)
    assert int(d.behaviour) == ES and bool(d.emergency)
    assert -P.brake_ego <= float(d.accel) < -P.brake_normal
    assert decode_reason(int(d.reason[KL])) == "ENVELOPE (LEADER_SOURCE)"


def test_keep_lane_clips_to_envelope():
    """Behind a leader, KL's acceleration is the desired one clipped to min(a_max, a* - δ)."""
    d = decide(speed=20.0, proposed=KL, leader_gap=21.0, leader_speed=20.0, desired_accel=3.0)
    assert int(d.behaviour) == KL
    assert float(d.accel) < float(d.accel_upper) <= P.accel_max
    assert bool(is_safe_distance(21.0, 20.0, 20.0, float(d.accel), P.response_time, P))
    assert float(d.accel_upper) < P.accel_max  # 21 m at equal speeds: a* is well below 3 m/s^2


def test_running_lane_change_only_candidate():
    """During a running CL, KL and CR are BUSY and CL continues while its envelope admits the normal range."""
    d = decide(speed=20.0, proposed=CL, running=CL)
    assert int(d.behaviour) == CL
    assert decode_reason(int(d.reason[KL])) == "BUSY" and decode_reason(int(d.reason[CR])) == "BUSY"
    # A stopped car 25 m ahead in the target lane: the running change must give way to ES.
    d = decide(speed=20.0, proposed=CL, running=CL, left_leader_gap=25.0, left_leader_speed=0.0)
    assert int(d.behaviour) == ES
    assert float(d.accel) <= -P.brake_normal


def mirror(inputs: ShieldInput) -> ShieldInput:
    """Swap left and right: lanes mirrored, CL <-> CR, left roles <-> right roles."""
    swap = np.array([KL, CR, CL])
    perm = [Role.LEADER_SOURCE, Role.LEADER_RIGHT, Role.LEADER_LEFT, Role.FOLLOWER_RIGHT, Role.FOLLOWER_LEFT]
    return dataclasses.replace(
        inputs,
        lane=np.asarray(inputs.n_lanes) - 1 - inputs.lane,
        running=swap[inputs.running],
        proposed=swap[inputs.proposed],
        gap=Box(inputs.gap.lo[..., perm], inputs.gap.hi[..., perm]),
        neighbour_speed=Box(inputs.neighbour_speed.lo[..., perm], inputs.neighbour_speed.hi[..., perm]),
    )


@settings(max_examples=150, deadline=None)
@given(shield_inputs((6,)))
def test_left_right_symmetry(inputs):
    """Mirroring the road (left <-> right) mirrors Φ's decisions and leaves the accelerations unchanged."""
    d, m = map_actions(inputs, P), map_actions(mirror(inputs), P)
    swap = np.array([KL, CR, CL, ES])
    np.testing.assert_array_equal(swap[d.behaviour], m.behaviour)
    np.testing.assert_array_equal(d.accel, m.accel)
    np.testing.assert_array_equal(d.safe[..., [0, 2, 1]], m.safe)


@settings(max_examples=200, deadline=None)
@given(shield_inputs((8,)))
def test_total_on_finite_inputs(inputs):
    """Φ returns an action and a finite acceleration in [-b_ego, a_max] for every finite input."""
    d = map_actions(inputs, P)
    assert np.all(np.isin(d.behaviour, [KL, CL, CR, ES]))
    assert np.all(np.isfinite(d.accel))
    assert np.all((d.accel >= -P.brake_ego) & (d.accel <= P.accel_max))
    assert np.all(d.emergency == (d.behaviour == ES))
    # A non-ES action is safe, lies in the normal range, and changed tells the truth.
    non_es = d.behaviour != ES
    assert np.all(d.safe[non_es, d.behaviour[non_es]])
    assert np.all(d.accel[non_es] >= -P.brake_normal)
    np.testing.assert_array_equal(d.changed, d.behaviour != inputs.proposed)
    for code in np.unique(d.reason):
        decode_reason(int(code))


@settings(max_examples=200, deadline=None)
@given(shield_inputs((8,)))
def test_applied_accelerations_pass_the_exact_predicate(inputs):
    """Every acceleration Φ certifies is safe in exact rational arithmetic w.r.t. each occupied lane's leader,
    and every lane change it starts satisfies rules 1 and 2 exactly."""
    d = map_actions(inputs, P)
    ep = exact_params(P)
    for i in range(inputs.shape[0]):
        beh, run = int(d.behaviour[i]), int(inputs.running[i])
        if beh == ES and not bool(d.envelope_nonempty[i]):
            continue  # outside the invariant: full braking, nothing certified
        lanes = {KL: [0], CL: [0, 1], CR: [0, 2]}[beh if beh != ES else run]
        a, v = F(float(d.accel[i])), F(float(inputs.speed[i]))
        for role in lanes:
            g = float(inputs.gap.lo[i, role])
            if np.isinf(g):
                continue
            vl = F(float(inputs.neighbour_speed.lo[i, role]))
            assert is_safe_distance(F(g), v, vl, a, ep.response_time, ep, ops.EXACT), (i, role)
        if beh in (CL, CR) and run == KL:
            lead, fol = (
                (Role.LEADER_LEFT, Role.FOLLOWER_LEFT) if beh == CL else (Role.LEADER_RIGHT, Role.FOLLOWER_RIGHT)
            )
            for role in (Role.LEADER_SOURCE, lead):
                g = float(inputs.gap.lo[i, role])
                if np.isfinite(g):
                    assert lane_change_leader_safe(F(g), v, F(float(inputs.neighbour_speed.lo[i, role])), ep, ops.EXACT)
            g = float(inputs.gap.lo[i, fol])
            if np.isfinite(g):
                assert is_safe_cut_in(F(g), v, F(float(inputs.neighbour_speed.hi[i, fol])), ep, ops.EXACT)


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_batch_shapes(shape):
    """Φ accepts any batch shape and returns arrays of that shape (and shape + (3,) for safe / reason)."""
    d = map_actions(
        make_input(np.full(shape, 20.0), np.zeros(shape, dtype=np.int64), leader_gap=40.0, leader_speed=20.0), P
    )
    assert d.behaviour.shape == shape and d.accel.shape == shape and d.safe.shape == shape + (3,)


@pytest.mark.parametrize(
    "field, mutate",
    [
        ("speed", lambda i: dataclasses.replace(i, speed=np.array([np.nan, 1.0]))),
        ("speed", lambda i: dataclasses.replace(i, speed=np.array([-1.0, 1.0]))),
        ("desired_accel", lambda i: dataclasses.replace(i, desired_accel=np.array([np.inf, 0.0]))),
        ("proposed", lambda i: dataclasses.replace(i, proposed=np.array([3, 0]))),
        ("proposed", lambda i: dataclasses.replace(i, proposed=np.array([0, 0, 0]))),
        ("lane", lambda i: dataclasses.replace(i, lane=np.array([5, 0]))),
        ("gap", lambda i: dataclasses.replace(i, gap=Box(i.gap.lo[:, :3], i.gap.hi[:, :3]))),
        ("gap", lambda i: dataclasses.replace(i, gap=Box(i.gap.lo + 1.0, i.gap.lo))),
        ("gap", lambda i: dataclasses.replace(i, gap=Box(np.where(i.gap.lo > 0, np.nan, 0), i.gap.hi))),
        (
            "neighbour_speed",
            lambda i: dataclasses.replace(i, neighbour_speed=Box(i.neighbour_speed.lo - 100.0, i.neighbour_speed.hi)),
        ),
    ],
)
def test_bad_inputs_raise_naming_the_field(field, mutate):
    """The checked API raises ValueError naming the bad field."""
    good = make_input(
        np.array([20.0, 10.0]),
        np.array([0, 1]),
        leader_gap=50.0,
        leader_speed=10.0,
        left_follower_gap=40.0,
        left_follower_speed=5.0,
    )
    map_actions(good, P)
    with pytest.raises(ValueError, match=field):
        map_actions(mutate(good), P)


def test_fast_path_never_certifies_non_finite():
    """Without validation, a NaN / inf / negative row gets ES at -b_ego and no action is marked safe."""
    inputs = make_input(
        np.array([np.nan, 20.0, -3.0, 20.0]),
        np.zeros(4, dtype=np.int64),
        leader_gap=np.array([50.0, 50.0, 50.0, np.nan]),
        leader_speed=20.0,
    )
    d = map_actions(inputs, P, check=False)
    assert np.all(d.behaviour == ES) or (d.behaviour[1] == KL and np.all(d.behaviour[[0, 2, 3]] == ES))
    assert np.all(d.behaviour[[0, 2, 3]] == ES) and np.all(d.accel[[0, 2, 3]] == -P.brake_ego)
    assert not d.safe[[0, 2, 3]].any()
    assert int(d.reason[0, 0]) == int(reason_code(Constraint.NON_FINITE, NO_ROLE))
    assert int(d.behaviour[1]) == KL


def test_verifier_rejection_falls_back():
    """A rule-4 verifier that rejects everything turns a safe CL into KL with reason MPC."""
    calls = []

    def reject_all(indices, inputs, action):
        calls.append((tuple(indices), action))
        return np.zeros(len(indices), dtype=bool)

    d = map_actions(make_input(np.array([20.0, 20.0]), np.array([CL, KL])), P, lane_change_verifier=reject_all)
    assert d.behaviour.tolist() == [KL, KL]
    assert decode_reason(int(d.reason[0, CL])) == "MPC"
    assert calls == [((0,), CL)]


@settings(max_examples=100, deadline=None)
@given(shield_inputs((16,)), st.floats(-6, 3))
def test_hoisted_predicates_are_bit_identical(inputs, accel):
    """Φ's hoisted checks equal lane_change_leader_safe / is_safe_distance bit for bit."""
    from cavshield.shield.phi_rules import gap_exceeds_safe_distance
    from cavshield.shield.safe_distance import distance_accelerate_then_brake, stopping_distance

    g = np.where(np.isfinite(inputs.gap.lo[:, :3]), inputs.gap.lo[:, :3], 1e9)
    v, vl = inputs.speed[:, None], inputs.neighbour_speed.lo[:, :3]
    stop = stopping_distance(vl, P.brake_other)
    d1 = distance_accelerate_then_brake(
        inputs.speed, -P.brake_normal, P.lane_change_duration + P.response_time, P.brake_ego
    )
    np.testing.assert_array_equal(
        gap_exceeds_safe_distance(g, d1[:, None], stop, P, P.numeric_margin),
        lane_change_leader_safe(g, v, vl, P, ops.NUMPY, P.numeric_margin),
    )
    da = distance_accelerate_then_brake(inputs.speed, accel, P.response_time, P.brake_ego)
    np.testing.assert_array_equal(
        gap_exceeds_safe_distance(g, da[:, None], stop, P, P.numeric_margin),
        is_safe_distance(g, v, vl, accel, P.response_time, P, ops.NUMPY, P.numeric_margin),
    )


# --- per-leader braking bound (ShieldInput.brake_leader) -------------------------------------------
REALISTIC = ShieldParams(brake_other=9.0)


def _fields(d):
    return {f.name: np.asarray(getattr(d, f.name)) for f in dataclasses.fields(d)}


@pytest.mark.parametrize("declared", [np.nan, 9.0, 5.0, 12.0])
def test_no_usable_declaration_equals_no_message(declared):
    """A NaN, b_other, below-b_ego or above-b_other declaration gives exactly the no-message decision."""
    rng = np.random.default_rng(1)
    n = 400
    kw = dict(
        speed=rng.uniform(0, 35, n),
        proposed=rng.integers(0, 3, n),
        **random_neighbours(rng, n, gap=(15, 120), speed=(0, 35), roles=("leader", "left_leader")),
        desired_accel=rng.uniform(-3, 3, n),
    )
    base = map_actions(make_input(**kw), REALISTIC)
    with_msg = map_actions(make_input(**kw, leader_brake=declared, left_leader_brake=declared), REALISTIC)
    for name, value in _fields(base).items():
        np.testing.assert_array_equal(value, _fields(with_msg)[name], err_msg=name)


def test_declared_bound_lets_a_follower_close_up():
    """At 25 m/s behind a leader at 25 m/s, 30 m are unsafe with b_other = 9 but safe with b_l = b_ego = 6.

    Invariant: D_s + max(0, 625/12 - 625/18) = 18.5 + 17.36 = 35.86 m > 30 m with b_other; 18.5 m with b_l = 6.
    """
    kw = dict(speed=25.0, proposed=KL, leader_gap=30.0, leader_speed=25.0, desired_accel=0.0)
    assert int(map_actions(make_input(**kw), REALISTIC).behaviour) == ES
    d = map_actions(make_input(**kw, leader_brake=6.0), REALISTIC)
    assert int(d.behaviour) == KL and float(d.accel) == 0.0


def test_declared_bound_is_used_for_its_role_only():
    """A declaration of the left leader does not loosen the source leader's constraint."""
    kw = dict(speed=25.0, proposed=KL, leader_gap=30.0, leader_speed=25.0)
    d = map_actions(make_input(**kw, left_leader_brake=6.0, right_leader_brake=6.0), REALISTIC)
    assert int(d.behaviour) == ES


def test_brake_leader_shape_is_checked():
    """A brake_leader of the wrong shape raises ValueError naming ShieldInput.brake_leader."""
    inputs = make_input(20.0, KL, leader_gap=50.0, leader_speed=20.0)
    bad = dataclasses.replace(inputs, brake_leader=np.full((3,), 6.0))
    with pytest.raises(ValueError, match="brake_leader"):
        map_actions(bad, REALISTIC)


@settings(max_examples=150, deadline=None)
@given(
    st.floats(0, 35),
    st.floats(0, 35),
    st.floats(0, 150),
    st.floats(6.0, 9.0),
    st.floats(-3, 3),
)
def test_declared_accel_is_safe_under_the_declared_bound_exactly(v_e, v_l, gap, b_l, desired):
    """Inside the b_l invariant, Φ's acceleration is >= -b_ego and safe under b_l in exact arithmetic."""
    d = map_actions(
        make_input(v_e, KL, leader_gap=gap, leader_speed=v_l, desired_accel=desired, leader_brake=b_l), REALISTIC
    )
    a = float(d.accel)
    assert a >= -REALISTIC.brake_ego
    q = exact_params(REALISTIC)
    if is_safe_distance(F(gap), F(v_e), F(v_l), F(0), F(0), q, ops.EXACT, brake_leader=F(b_l)):
        assert is_safe_distance(
            F(gap), F(v_e), F(v_l), F(a), F(REALISTIC.response_time), q, ops.EXACT, brake_leader=F(b_l)
        )
