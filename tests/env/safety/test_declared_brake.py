"""Declared leader braking bounds (issue 15): V2V declaration, the shield's fallback, and the closed loop.

A CAV declares its shield's b_ego in its V2V messages; a follower's shield uses a fresh declaration of
that very leader in place of b_other (Lemma L11), and falls back to b_other when the message is stale,
lost or from another vehicle. The closed-loop test runs CAV platoons among HDVs that brake up to 9 m/s^2
under the ``realistic`` preset and audits on ground truth with the same per-leader bounds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.audit import audit_executed_actions
from cavshield.env.safety.proven_shield import ShieldedHook
from cavshield.env.safety.shield_inputs import build_inputs, declared_leader_brake
from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
from cavshield.env.sensing.v2v import V2VChannel, V2VConfig
from cavshield.env.simulator import SimConfig, step
from cavshield.env.vehicles.cooperative import CooperativeParams, LeaderBroadcast
from cavshield.env.vehicles.idm import IDMParams
from cavshield.shield.config import load_shield_config
from cavshield.shield.mapping import map_actions
from cavshield.shield.safe_distance import invariant_holds
from tests.env._states import make_state

REALISTIC = load_shield_config("realistic").shield  # b_ego = 6, b_other = 9
KL = 0


def _platoon(gap=30.0, speed=25.0, n=3):
    """n CAVs in lane 1, one behind the other at ``gap`` (5 m long), all at ``speed``."""
    s = [100.0 + k * (gap + 5.0) for k in range(n)][::-1]  # slot 0 leads
    return make_state([s], [[1] * n], speed=[[speed] * n], is_cav=[[True] * n], road_length=2000.0)


def _broadcast(state, neighbours, age_steps=1, sender=None, declared=6.0):
    """What the channel delivers after ``age_steps`` V2V steps of latency (built by hand)."""
    b, n = state.shape
    own_leader = np.take_along_axis(neighbours.leader_index, state.lane[..., None], -1)[..., 0]
    senders = np.full((b, n, 3), -1)
    senders[..., 0] = own_leader if sender is None else sender
    present = senders >= 0
    return LeaderBroadcast(
        sender=senders,
        accel=np.zeros((b, n, 3)),
        age=np.where(present, 0.1 * age_steps, 0.0),
        declared_brake=np.where(present, declared, np.nan),
    )


def test_channel_messages_declare_the_senders_brake_ego():
    """V2VChannel(declared_brake=b_ego): every held message declares it; none is NaN, no bound is NaN."""
    state = _platoon()
    nb = find_neighbours(state, 3)
    rng = np.random.default_rng(0)
    for declared in (6.0, None):
        channel = V2VChannel(V2VConfig(), 1, 3, declared_brake=declared)
        channel.step(state, nb, rng)
        channel.step(state, nb, rng)
        bc = LeaderBroadcast.from_channel(channel, 0.1)
        held = bc.sender >= 0
        assert held[0, 1, 0] and held[0, 2, 0] and not held[0, 0, 0]  # slots 1, 2 follow a CAV
        if declared is None:
            assert bc.declared_brake is None
        else:
            assert np.all(bc.declared_brake[held] == 6.0) and np.all(np.isnan(bc.declared_brake[~held]))
    with pytest.raises(ValueError, match="declared_brake"):
        V2VChannel(V2VConfig(), 1, 3, declared_brake=-1.0)


@pytest.mark.parametrize(
    "kind",
    ["stale", "other sender", "lost", "disabled"],
)
def test_stale_or_lost_message_falls_back_to_b_other(kind):
    """A stale (age > declared_brake_max_age), other-sender, lost or disabled declaration gives exactly the
    shield inputs and the decision of the no-message case (the safe set equals it); a fresh one loosens it."""
    state = _platoon(gap=30.0, speed=25.0)
    nb = find_neighbours(state, 3)
    params = REALISTIC
    proposed, desired = np.zeros(state.shape, dtype=np.int64), np.zeros(state.shape)
    if kind == "stale":
        bc = _broadcast(state, nb, age_steps=4)  # 0.4 s > 0.3 s
    elif kind == "other sender":
        bc = _broadcast(state, nb, sender=np.array([[-1, 2, 0]]))  # slot 1 holds slot 2's message, ...
    elif kind == "lost":
        bc = _broadcast(state, nb, sender=np.full((1, 3), -1))
    else:
        bc = _broadcast(state, nb)
        params = dataclasses.replace(REALISTIC, use_declared_brake=False)
    none = map_actions(build_inputs(state, nb, proposed, desired, params), params)
    fallback = map_actions(build_inputs(state, nb, proposed, desired, params, broadcast=bc), params)
    for field in dataclasses.fields(none):
        np.testing.assert_array_equal(getattr(none, field.name), getattr(fallback, field.name), err_msg=field.name)
    assert none.behaviour[0, 1] == 3  # 30 m at 25 m/s is outside the b_other = 9 invariant: ES
    fresh = map_actions(
        build_inputs(state, nb, proposed, desired, REALISTIC, broadcast=_broadcast(state, nb)), REALISTIC
    )
    assert fresh.behaviour[0, 1] == KL and fresh.behaviour[0, 2] == KL  # inside the b_l = 6 invariant


def test_declared_bound_of_an_hdv_slot_is_ignored():
    """A message that claims to come from an HDV leader never counts (only CAVs run the shield)."""
    state = dataclasses.replace(_platoon(), is_cav=np.array([[False, True, True]]))
    nb = find_neighbours(state, 3)
    declared = declared_leader_brake(state, nb, _broadcast(state, nb), REALISTIC)
    assert np.isnan(declared[0, 1, 0]) and declared[0, 2, 0] == 6.0


def _closed_loop(use_declared: bool, steps: int, seed: int, cav_ratio: float, density: float):
    """Freeway, realistic preset, cooperative CAVs with V2V, HDVs braking up to 9 m/s^2 (hard-brake events)."""
    params = dataclasses.replace(REALISTIC, use_declared_brake=use_declared)
    fw = FreewayConfig(n_vehicles=30, cav_ratio=cav_ratio, density=density, shield=params)
    sim = SimConfig(
        idm=IDMParams(accel_limit=9.0),
        hard_brake_decel=9.0,
        hard_brake_rate=0.05,
        cav_controller=CooperativeParams(shield=params),
    )
    rng = np.random.default_rng(seed)
    state = initial_state(fw, 2, rng)
    hook = ShieldedHook(params, sim_config=sim, mpc=False)
    nb = find_neighbours(state, sim.n_lanes)
    channel = V2VChannel(V2VConfig(), 2, state.shape[1], declared_brake=params.brake_ego)
    channel.step(state, nb, rng)
    out = dict(unsafe=0, cav_at_fault=0, min_headway=np.inf, closer_than_b_other=0, hard_braking=0)
    platoon_gaps, speeds = [], []
    for _ in range(steps):
        bc = LeaderBroadcast.from_channel(channel, sim.dt)
        new_state, info = step(state, np.zeros(state.shape, dtype=np.int64), sim, rng, hook, nb, broadcast=bc)
        declared = declared_leader_brake(state, info.neighbours, bc, params)
        audit = audit_executed_actions(state, info.neighbours, info.shield_output, params, declared)
        out["unsafe"] += int(audit.unsafe.sum())
        out["cav_at_fault"] += int(info.cav_at_fault.sum())
        out["hard_braking"] += int(info.hard_braking.sum())
        cav = state.is_cav & state.valid
        lead = np.take_along_axis(info.neighbours.leader_gap, state.lane[..., None], -1)[..., 0]
        lead_i = np.take_along_axis(info.neighbours.leader_index, state.lane[..., None], -1)[..., 0]
        # the shield's claim: headway > D_s for a CAV inside its invariant (an HDV cutting in breaks it)
        kept = cav & (lead_i >= 0) & ~audit.outside_invariant
        out["min_headway"] = min(out["min_headway"], float(np.where(kept, lead, np.inf).min()))
        v_l = np.take_along_axis(state.speed, np.maximum(lead_i, 0), -1)
        outside_b_other = ~invariant_holds(np.where(lead_i >= 0, lead, 1e9), state.speed, v_l, params)
        out["closer_than_b_other"] += int((cav & (lead_i >= 0) & outside_b_other & ~audit.outside_invariant).sum())
        behind_cav = cav & (lead_i >= 0) & np.take_along_axis(cav, np.maximum(lead_i, 0), -1)
        platoon_gaps.append(lead[behind_cav])
        speeds.append(float(state.speed[state.valid].mean()))
        state, nb = new_state, info.neighbours_after
        channel.step(state, nb, rng)
    out["platoon_gap"] = float(np.mean(np.concatenate(platoon_gaps)))
    out["mean_speed"] = float(np.mean(speeds[len(speeds) // 2 :]))  # second half: after the start-up
    return out


@pytest.mark.parametrize("cav_ratio, density", [(1.0, 0.6), (0.6, 0.9)])
def test_realistic_platoons_with_declared_bounds_are_safe(cav_ratio, density):
    """Realistic preset (b_other = 9), HDVs braking up to 9, cooperative CAV platoons using declared bounds:
    0 unsafe actions (audited with the same per-leader bounds on ground truth), 0 CAV-at-fault collisions,
    minimum CAV headway >= D_s where the CAV's invariant held (HDV cut-ins excluded, as the shield claims);
    and CAVs do follow closer than the b_other invariant allows (not vacuous)."""
    out = _closed_loop(True, steps=300, seed=int(cav_ratio * 10 + density * 100), cav_ratio=cav_ratio, density=density)
    print(out)
    assert out["unsafe"] == 0
    assert out["cav_at_fault"] == 0
    assert out["min_headway"] >= REALISTIC.min_headway
    assert out["closer_than_b_other"] > 0  # the declared bound was used: inside b_l's safe set, outside b_other's
    assert out["hard_braking"] > 0 or cav_ratio == 1.0  # HDVs did brake hard (at 9 m/s^2)


def test_declared_bounds_close_up_cav_platoons():
    """All-CAV ring at rho = 0.9 (28.3 m per vehicle and lane), same seed: the b_other gap caps the speed,
    the declared b_l = b_ego gap does not, so the mean speed is higher with declared bounds; both are safe.

    Target gap at 15 m/s: 18.5 + 1.5 + 225 (1/12 - 1/18) + 1 + 3 = 30.25 m > 28.3 m with b_other = 9;
    18.5 + 1.5 + 1 + 3 = 24 m with b_l = 6. (On a ring the mean gap itself is fixed: the speed shows it.)"""
    with_bound = _closed_loop(True, steps=300, seed=3, cav_ratio=1.0, density=0.9)
    without = _closed_loop(False, steps=300, seed=3, cav_ratio=1.0, density=0.9)
    print(with_bound, without)
    for out in (with_bound, without):
        assert out["unsafe"] == 0 and out["cav_at_fault"] == 0 and out["min_headway"] >= REALISTIC.min_headway
    assert with_bound["mean_speed"] > without["mean_speed"] + 1.0
