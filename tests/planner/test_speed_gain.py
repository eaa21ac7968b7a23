"""cavshield.planner.speed_gain: the time-weighted speed-gain rule, decoded from the observation, against the ground truth."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.neighbours import find_neighbours
from cavshield.env.scenarios.freeway import FreewayConfig
from cavshield.env.state import VEHICLE_LENGTH
from cavshield.env.vehicles.idm import IDMParams, centre_distance, idm_acceleration
from cavshield.planner.speed_gain import (
    DEFAULT_LOOK_AHEAD,
    DEFAULT_SPEED_CAP,
    estimated_desired_speed,
    speed_gain_proposals,
    speed_gain_values,
)
from cavshield.shield.actions import Behaviour

IDM = IDMParams()


def bisected_desired_speed(v, d, vl, cap=DEFAULT_SPEED_CAP):
    """The v0 in [v, v + cap] that zeroes the IDM acceleration, by bisection (an independent route to v̂0)."""
    if not np.isfinite(d):
        return v
    lo, hi = v, v + cap
    if idm_acceleration(v, hi, d, vl, IDM) < 0:  # still braking at v0 = v + cap: held up by more than cap
        return hi
    if idm_acceleration(v, lo, d, vl, IDM) >= 0:
        return lo
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if idm_acceleration(v, mid, d, vl, IDM) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


@settings(max_examples=200, deadline=None)
@given(v=st.floats(1.0, 35.0), gap=st.floats(2.0, 150.0), dv=st.floats(-8.0, 8.0))
def test_estimated_desired_speed_is_the_root_of_idm(v, gap, dv):
    """v̂0 is the steady-state v0 (IDM acceleration 0) clipped to [v, v + cap], as bisection finds it."""
    d = centre_distance(gap, VEHICLE_LENGTH, VEHICLE_LENGTH)
    got = float(estimated_desired_speed(v, d, v - dv))
    assert got == pytest.approx(bisected_desired_speed(v, d, v - dv), abs=1e-6)
    assert v <= got <= v + DEFAULT_SPEED_CAP


def test_estimated_desired_speed_without_a_leader_is_the_speed():
    assert float(estimated_desired_speed(22.0, np.inf, 0.0)) == 22.0


def reference_values(state, nb, b, i, tau, politeness=1.0, look=DEFAULT_LOOK_AHEAD, max_braking=2.0, min_own_gain=0.0):
    """V_left, V_right of the module docstring, scalar, from the ground-truth state and neighbour table; None
    when a neighbour sits at the sensor range's edge (sensed or not depends on the Euclidean distance)."""
    lane, v, v0 = int(state.lane[b, i]), state.speed[b, i], state.desired_speed[b, i]

    def sensed(kind, k):
        index = nb.leader_index if kind == "lead" else nb.follower_index
        gaps = nb.leader_gap if kind == "lead" else nb.follower_gap
        j, gap = index[b, i, k], gaps[b, i, k]
        d = centre_distance(gap, VEHICLE_LENGTH, VEHICLE_LENGTH)
        if j >= 0 and 99.0 < d < 101.0:
            raise LookupError
        return (j, gap, state.speed[b, j]) if j >= 0 and d <= 99.0 else (-1, np.inf, 0.0)

    def anticipated(desired, gap, u):
        return min(desired, u) if gap < look else desired

    def centre(gap):
        return centre_distance(gap, VEHICLE_LENGTH, VEHICLE_LENGTH)

    try:
        lead, lead_gap, lead_v = sensed("lead", lane)
        own_now = anticipated(v0, lead_gap, lead_v)
        fol, fol_gap, fol_v = sensed("follow", lane)
        old_gain = 0.0
        if fol >= 0 and fol_gap < look:
            fol_v0 = bisected_desired_speed(fol_v, centre(fol_gap), v)
            old_gain = anticipated(fol_v0, fol_gap + VEHICLE_LENGTH + lead_gap, lead_v) - min(fol_v0, own_now)
        out = []
        for k in (lane - 1, lane + 1):
            if not 0 <= k < 3:
                out.append(-np.inf)
                continue
            _, k_gap, k_v = sensed("lead", k)
            new, new_gap, new_v = sensed("follow", k)
            own_k = anticipated(v0, k_gap, k_v)
            new_v0 = bisected_desired_speed(new_v, centre(new_gap + VEHICLE_LENGTH + k_gap), k_v) if new >= 0 else 0.0
            new_loss = 0.0
            if new >= 0 and new_gap < look:
                new_loss = max(0.0, anticipated(new_v0, new_gap + VEHICLE_LENGTH + k_gap, k_v) - min(new_v0, own_k))
            safe = idm_acceleration(v, v0, centre(k_gap), k_v, IDM) >= -max_braking
            if new >= 0:
                safe &= idm_acceleration(new_v, new_v0, centre(new_gap), v, IDM) >= -max_braking
            out.append(
                tau * ((own_k - own_now) + politeness * (old_gain - new_loss))
                if safe and own_k - own_now >= min_own_gain
                else -np.inf
            )
        return out
    except LookupError:
        return None


@pytest.mark.parametrize("seed, min_own_gain, max_braking", [(0, 0.0, 2.0), (1, 0.0, 2.0), (2, -np.inf, 100.0)])
def test_values_equal_the_rule_on_the_true_neighbours(seed, min_own_gain, max_braking):
    """Noise-free sensors: V_left, V_right from the observation equal the rule on the ground-truth neighbours
    (the last case without the own-gain and braking tests, so that nearly every existing lane gets a value)."""
    env = BatchedEnv(FreewayConfig(n_vehicles=30, cav_ratio=0.6, density=0.3), batch_size=4, seed=seed)
    obs = env.reset(seed=seed)
    for _ in range(8):
        obs, *_ = env.step(np.zeros((4, env.n_agents), dtype=np.int64))
    state = env.state
    nb = find_neighbours(state, 3)
    tau = 37.0
    got = speed_gain_values(obs.features, tau, max_braking=max_braking, min_own_gain=min_own_gain)
    assert got.shape == (4, env.n_agents, 2)
    checked, finite = 0, 0
    for b in range(4):
        for i in range(env.n_agents):
            if state.target_lane[b, i] != state.lane[b, i]:
                continue  # the sensor slots are relative to a lane being left
            want = reference_values(state, nb, b, i, tau, max_braking=max_braking, min_own_gain=min_own_gain)
            if want is None:
                continue
            np.testing.assert_allclose(got[b, i], want, rtol=1e-4, atol=2e-3 * tau)
            checked += 1
            finite += int(np.isfinite(want).sum())
    assert checked > 40 and finite > (5 if max_braking == 2.0 else 60)


def lone_cav(speed, desired, left_lane=True):
    """One CAV observation: own speed and desired speed [m/s], lanes to the left / right (no neighbours)."""
    f = np.zeros(215, np.float32)
    f[0], f[13], f[7], f[8] = speed / 40.0, desired / 40.0, float(left_lane), 0.0
    return f


def with_slot(f, slot, gap, rel_speed):
    """Add a sensed vehicle in own-sensor slot ``slot`` (0 ahead own, 1 ahead left, 3 behind own, 4 behind left)."""
    f = f.copy()
    f[14 + slot], f[14 + 12 + slot], f[14 + 24 + slot] = 1.0, gap / 100.0, rel_speed / 40.0
    return f


def test_the_gain_is_weighted_by_the_time_left():
    """Held up by 5 m/s with a free left lane: worth 5 τ metres, so it changes early and keeps its lane late."""
    f = with_slot(lone_cav(20.0, 25.0), 0, 30.0, 0.0)  # a leader at 20 m/s, 30 m ahead
    values = speed_gain_values(f[None], np.array([40.0]))
    assert values[0, 0] == pytest.approx(5.0 * 40.0, rel=1e-5)
    assert values[0, 1] == -np.inf  # no right lane
    assert speed_gain_proposals(f[None], np.array([40.0]), threshold=120.0).tolist() == [int(Behaviour.CL)]
    assert speed_gain_proposals(f[None], np.array([20.0]), threshold=120.0).tolist() == [int(Behaviour.KL)]


def test_a_slow_cav_moves_aside_for_a_faster_follower_only_when_polite():
    """At its desired speed, a follower held up close behind: no own gain, the follower's gain counts with p > 0."""
    f = with_slot(lone_cav(20.0, 20.0), 3, 25.0, 0.0)  # follower 25 m behind at 20 m/s: d* = 40 > d, held up
    polite = speed_gain_values(f[None], np.array([50.0]), politeness=1.0)
    selfish = speed_gain_values(f[None], np.array([50.0]), politeness=0.0)
    assert polite[0, 0] == pytest.approx(50.0 * DEFAULT_SPEED_CAP, rel=1e-5)  # the follower gains its cap
    assert selfish[0, 0] == 0.0
    assert speed_gain_proposals(f[None], np.array([50.0]), politeness=1.0).tolist() == [int(Behaviour.CL)]
    assert speed_gain_proposals(f[None], np.array([50.0]), politeness=0.0).tolist() == [int(Behaviour.KL)]


def test_a_cut_in_that_makes_the_new_follower_brake_hard_is_refused():
    """A new follower 5 m behind at the same speed would need to brake far beyond b_safe = 2 m/s²."""
    f = with_slot(with_slot(lone_cav(20.0, 25.0), 0, 30.0, 0.0), 4, 5.0, 0.0)
    assert speed_gain_values(f[None], np.array([50.0]))[0, 0] == -np.inf
    assert speed_gain_proposals(f[None], np.array([50.0])).tolist() == [int(Behaviour.KL)]


def test_a_cav_already_changing_lane_proposes_keep_lane():
    f = with_slot(lone_cav(20.0, 25.0), 0, 30.0, 0.0)
    f[5] = 1.0  # changing left
    assert speed_gain_proposals(f[None], np.array([50.0])).tolist() == [int(Behaviour.KL)]
