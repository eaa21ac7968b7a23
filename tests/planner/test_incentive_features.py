"""cavshield.planner.incentive_features: the incentive features, decoded from the observation, against the ground truth."""

import numpy as np
import pytest

from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.neighbours import find_neighbours
from cavshield.env.scenarios.freeway import FreewayConfig
from cavshield.env.sensing.detections import Slot
from cavshield.env.sensing.observation_layout import ObservationLayout
from cavshield.env.state import VEHICLE_LENGTH
from cavshield.env.vehicles.idm import IDMParams, centre_distance, desired_gap, idm_acceleration
from cavshield.planner.incentive_features import (
    INCENTIVE_SIZE,
    incentive_features,
    mobil_proposals,
    policy_features,
)
from tests.env._states import without_neighbours


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_incentives_equal_idm_on_the_true_neighbours(seed):
    """Noise-free sensors: every feature equals IDM evaluated on the ground-truth neighbour table."""
    env = BatchedEnv(FreewayConfig(n_vehicles=30, cav_ratio=0.6, density=0.3), batch_size=4, seed=seed)
    obs = env.reset(seed=seed)
    for _ in range(8):
        obs, *_ = env.step(np.zeros((4, env.n_agents), dtype=np.int64))
    state, idm = env.state, IDMParams()
    nb = find_neighbours(state, 3)
    got = incentive_features(obs.features)
    assert got.shape == (4, env.n_agents, INCENTIVE_SIZE) and got.dtype == np.float32
    checked = 0
    for b in range(4):
        for i in range(env.n_agents):
            lane = int(state.lane[b, i])
            if state.target_lane[b, i] != lane:
                continue  # the sensor slots are relative to a lane being left
            v, v0 = state.speed[b, i], state.desired_speed[b, i]

            def accel_behind(k, b=b, i=i, v=v, v0=v0):
                j, gap = nb.leader_index[b, i, k], nb.leader_gap[b, i, k]
                d = centre_distance(gap, VEHICLE_LENGTH, VEHICLE_LENGTH)
                if j < 0 or d > 99.0:  # beyond the 100 m sensor range (Euclidean): not sensed
                    return None if j >= 0 and d < 101.0 else float(idm_acceleration(v, v0, np.inf, 0.0, idm))
                return float(idm_acceleration(v, v0, d, state.speed[b, j], idm))

            own = accel_behind(lane)
            if own is None:
                continue
            want = [own / 6.0]
            for k in (lane - 1, lane + 1):
                if not 0 <= k < 3:
                    want.append(-1.0)
                    continue
                side = accel_behind(k)
                want.append(np.nan if side is None else (side - own) / 6.0)

            def follower(k, b=b, i=i):
                """(slot, centre distance) of i's follower in lane k; None if near the sensor range's edge."""
                j, gap = nb.follower_index[b, i, k], nb.follower_gap[b, i, k]
                d = centre_distance(gap, VEHICLE_LENGTH, VEHICLE_LENGTH)
                if j >= 0 and 99.0 < d < 101.0:
                    return None
                return (j, d) if j >= 0 and d <= 99.0 else (-1, np.inf)

            def leader(k, b=b, i=i):
                j, gap = nb.leader_index[b, i, k], nb.leader_gap[b, i, k]
                d = centre_distance(gap, VEHICLE_LENGTH, VEHICLE_LENGTH)
                return (j, d) if j >= 0 and d <= 99.0 else (-1, np.inf)

            def accel(j, d, leader_slot, b=b):
                """j's full IDM acceleration (its true desired speed) at centre distance d behind leader_slot."""
                lead_speed = state.speed[b, leader_slot] if leader_slot >= 0 else 0.0
                return float(idm_acceleration(state.speed[b, j], state.desired_speed[b, j], d, lead_speed, idm))

            cut_in, change = [], []
            for k in (lane - 1, lane + 1):
                if not 0 <= k < 3:
                    cut_in.append(0.0)
                    change.append(0.0)
                    continue
                f = follower(k)
                if f is None:
                    cut_in.append(np.nan)
                    change.append(np.nan)
                    continue
                j, d = f
                if j < 0:
                    cut_in.append(0.0)
                    change.append(0.0)
                    continue
                ratio = desired_gap(state.speed[b, j], v, idm) / d
                cut_in.append(-idm.accel_comfort * ratio * ratio / 6.0)
                lj, ld = leader(k)
                # MOBIL's Δa_f' = a(f' behind i) - a(f' behind p'), each with f''s own desired speed
                change.append((accel(j, d, i) - accel(j, d + ld, lj)) / 6.0)
            f = follower(lane)
            if f is None:
                old_gain = np.nan
            elif f[0] < 0:
                old_gain = 0.0
            else:
                j, d = f
                lj, ld = leader(lane)
                old_gain = (accel(j, d + ld, lj) - accel(j, d, i)) / 6.0  # Δa_f: behind p instead of behind i
            want += cut_in + change + [old_gain]
            want = np.clip(np.array(want), -1, 1)
            known = ~np.isnan(want)
            assert np.allclose(got[b, i][known], want[known], atol=2e-3), (b, i, got[b, i], want)
            checked += 1
    assert checked > 30


def test_policy_features_order_and_size():
    """Observation, then the 8 incentives, then the time feature."""
    features = np.zeros((2, 3, 215), np.float32)
    out = policy_features(features, np.array([0, 30]), True, 60)
    assert out.shape == (2, 3, 215 + INCENTIVE_SIZE + 1)
    assert np.allclose(out[:, 0, -1], [1.0, 0.5])
    assert np.array_equal(out[..., 215:-1], incentive_features(features))
    assert policy_features(features, np.array([0, 30]), False, None).shape == features.shape


def _crafted(left_follower_gap=None):
    """One CAV at 20 m/s (desired 30) 20 m behind a leader 5 m/s slower; a free left lane, no right lane."""
    f = np.zeros(215, np.float32)
    f[0], f[13], f[7] = 20 / 40, 30 / 40, 1.0  # speed, desired speed, a lane exists to the left
    ahead_own = 0
    f[14 + 6 * 0 + ahead_own], f[14 + 6 * 2 + ahead_own], f[14 + 6 * 4 + ahead_own] = 1.0, 20 / 100, -5 / 40
    if left_follower_gap is not None:  # a follower in the left lane, 10 m/s faster
        behind_left = 4
        f[14 + behind_left], f[14 + 12 + behind_left], f[14 + 24 + behind_left] = 1.0, left_follower_gap / 100, 10 / 40
    return f[None, None]


def test_mobil_proposals_change_to_the_free_lane_unless_a_follower_would_brake():
    """MOBIL on the observation: CL into the free left lane; KL when the left follower is close and fast."""
    from cavshield.planner.incentive_features import mobil_proposals

    free = incentive_features(_crafted())[0, 0]
    assert free[0] < -0.3 and free[1] > 0.3 and free[2] == -1.0  # braking behind the slow leader; left pays
    assert mobil_proposals(_crafted()).tolist() == [[1]]  # CL
    blocked = incentive_features(_crafted(left_follower_gap=8.0))[0, 0]
    assert blocked[3] < -0.5
    assert mobil_proposals(_crafted(left_follower_gap=8.0)).tolist() == [[0]]  # KL


def _range_limited(nb, sensor_range):
    """The neighbour table with every leader / follower beyond ``sensor_range`` (centre distance) removed."""
    far_leaders = centre_distance(nb.leader_gap, VEHICLE_LENGTH, VEHICLE_LENGTH) > sensor_range
    far_followers = centre_distance(nb.follower_gap, VEHICLE_LENGTH, VEHICLE_LENGTH) > sensor_range
    return without_neighbours(nb, far_leaders, far_followers)


@pytest.mark.parametrize("politeness,threshold", [(1.0, 0.5), (0.0, 0.2), (1.0, 0.2)])
def test_mobil_proposals_equal_env_mobil_within_the_sensor_range(politeness, threshold):
    """Noise-free sensors: MOBIL on the observation decides as ``cavshield.env.vehicles.mobil.mobil_decision`` on the true state
    (neighbours beyond the sensor range removed), except where its conservative safety bound rejects a change
    the true one (the follower's free-road term included) accepts."""
    from cavshield.env.vehicles.mobil import MOBILParams, mobil_decision
    from cavshield.planner.baselines import offsets_to_actions
    from cavshield.planner.incentive_features import mobil_proposals

    env = BatchedEnv(FreewayConfig(n_vehicles=30, cav_ratio=0.6, density=0.3), batch_size=16, seed=3)
    obs = env.reset(seed=3)
    params = MOBILParams(politeness=politeness, min_accel_gain=threshold)
    agree = compared = conservative = changes = 0
    for _ in range(30):
        state = env.state
        full = find_neighbours(state, 3)
        nb = _range_limited(full, 99.0)
        near_edge = np.zeros(obs.mask.shape, dtype=bool)  # a neighbour 99-101 m away: sensed or not is ambiguous
        for gap in (full.leader_gap, full.follower_gap):
            d = centre_distance(gap, VEHICLE_LENGTH, VEHICLE_LENGTH)[:, : env.n_agents]
            near_edge |= ((d > 99.0) & (d < 101.0)).any(-1)
        truth = offsets_to_actions(
            mobil_decision(state, nb, np.arange(env.n_agents), 3, state.desired_speed, IDMParams(), params)
        )
        got = mobil_proposals(obs.features, politeness, threshold)
        use = obs.mask & ~near_edge & (state.target_lane == state.lane)[:, : env.n_agents]
        compared += int(use.sum())
        agree += int((use & (truth == got)).sum())
        changes += int((use & (truth != 0)).sum())
        inc = incentive_features(obs.features) * 6.0
        side_cut_in = np.where(truth == 1, inc[..., 3], np.where(truth == 2, inc[..., 4], 0.0))
        conservative += int((use & (truth != got) & (got == 0) & (side_cut_in < -params.max_braking_imposed)).sum())
        obs, *_ = env.step(truth)
    assert compared > 500 and changes >= 20, (compared, changes)
    assert agree + conservative == compared, (agree, conservative, compared)
    assert agree > 0.98 * compared


def test_select_actions_takes_the_guide_when_exploring():
    """ε = 1 and guide fraction 1: every proposal is the guide's; fraction 0: uniform draws over A."""
    import torch

    from cavshield.planner.exploration import select_actions
    from cavshield.planner.networks import RecurrentActor

    actor = RecurrentActor(3, 8)
    obs = np.zeros((4, 5, 3), np.float32)
    prev, start = np.full((4, 5), -1), np.ones(4, bool)
    guide = np.random.default_rng(0).integers(0, 3, (4, 5))
    with torch.no_grad():
        got, _ = select_actions(actor, obs, prev, start, None, 1.0, np.random.default_rng(1), guide, 1.0)
        uniform, _ = select_actions(actor, obs, prev, start, None, 1.0, np.random.default_rng(1), guide, 0.0)
    assert np.array_equal(got, guide) and not np.array_equal(uniform, guide)


def _observation_with_shared(own_leader_gap=None, shared=()):
    """One observation: own speed 20 m/s (wants 30), a left and a right lane; an own-lane leader ``own_leader_gap``
    m ahead at 20 m/s (None: nothing sensed); ``shared``: (sender, slot, lane offset, arc offset [m], relative
    speed [m/s]) detections received from the leaders."""
    from cavshield.env.sensing.observation_layout import OwnFeature, SensorFeature, SharedFeature

    layout = ObservationLayout()
    f = np.zeros(layout.size, np.float32)
    f[OwnFeature.SPEED], f[OwnFeature.DESIRED_SPEED] = 0.5, 0.75
    f[OwnFeature.LEFT_LANE_EXISTS] = f[OwnFeature.RIGHT_LANE_EXISTS] = 1.0
    if own_leader_gap is not None:
        f[layout.sensor_index(SensorFeature.PRESENT, Slot.AHEAD_OWN)] = 1.0
        f[layout.sensor_index(SensorFeature.GAP, Slot.AHEAD_OWN)] = own_leader_gap / layout.sensor_length_scale
    for sender, slot, lane, arc, rel in shared:
        for feature, value in (
            (SharedFeature.PRESENT, 1.0),
            (SharedFeature.LANE_OFFSET, lane / 2.0),
            (SharedFeature.ARC_OFFSET, arc / layout.v2v_length_scale),
            (SharedFeature.REL_SPEED, rel / 40.0),
        ):
            f[layout.shared_index(sender, feature, slot)] = value
    return f[None]


def test_shared_leaders_fill_the_ahead_slots_only_where_nearer():
    """A car standing 120 m ahead in the own lane, reported only by a leader, becomes the own-lane leader (gap
    115 m, speed 0); one reported farther than the own-sensed leader, one alongside (arc 3 m) and one behind are
    ignored; without shared detections the observation is returned bit for bit."""
    from cavshield.planner.incentive_features import sensed_neighbour, with_shared_leaders

    alone = _observation_with_shared(None)
    assert np.array_equal(with_shared_leaders(alone), alone)
    hidden = with_shared_leaders(_observation_with_shared(None, [(0, 0, 0, 120.0, -20.0)]))
    present, gap, speed = sensed_neighbour(ObservationLayout().decode(hidden), Slot.AHEAD_OWN)
    assert present[0] and gap[0] == pytest.approx(115.0, abs=1e-3) and speed[0] == pytest.approx(0.0, abs=1e-4)
    far = _observation_with_shared(40.0, [(0, 0, 0, 120.0, -20.0), (1, 2, -1, 3.0, -20.0), (2, 3, 1, -30.0, 0.0)])
    merged = ObservationLayout().decode(with_shared_leaders(far))
    assert sensed_neighbour(merged, Slot.AHEAD_OWN)[1][0] == pytest.approx(40.0, abs=1e-3)  # own leader nearer
    assert not merged.sensor_present[0, Slot.AHEAD_LEFT] and not merged.sensor_present[0, Slot.AHEAD_RIGHT]


def test_mobil_leaves_a_lane_blocked_out_of_sight_only_with_shared_leaders():
    """The own lane is blocked 60 m ahead by a standing car that only a leader's detection reports: MOBIL on the
    completed slots changes lane, on the own sensors alone (the ablation) it keeps its lane."""
    from cavshield.planner.incentive_features import with_shared_leaders
    from cavshield.shield.actions import Behaviour

    observation = _observation_with_shared(None, [(0, 0, 0, 60.0, -20.0)])
    assert mobil_proposals(observation).tolist() == [int(Behaviour.KL)]
    assert mobil_proposals(with_shared_leaders(observation)).tolist() in ([int(Behaviour.CL)], [int(Behaviour.CR)])
