"""planner.features: the incentive features, decoded from the observation, against the ground truth."""
import numpy as np
import pytest

from env.batched import BatchedEnv
from env.idm import IDMParams, centre_distance, desired_gap, idm_acceleration
from env.neighbours import find_neighbours
from env.scenarios.freeway import FreewayConfig
from env.state import VEHICLE_LENGTH
from planner.features import INCENTIVE_SIZE, incentive_features, policy_features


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

            def accel_behind(k):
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
            for k in (lane - 1, lane + 1):
                if not 0 <= k < 3:
                    want.append(0.0)
                    continue
                j, gap = nb.follower_index[b, i, k], nb.follower_gap[b, i, k]
                d = centre_distance(gap, VEHICLE_LENGTH, VEHICLE_LENGTH)
                if j < 0 or d > 99.0:
                    want.append(np.nan if j >= 0 and d < 101.0 else 0.0)
                    continue
                ratio = desired_gap(state.speed[b, j], v, idm) / d
                want.append(-idm.accel_comfort * ratio * ratio / 6.0)
            want = np.clip(np.array(want), -1, 1)
            known = ~np.isnan(want)
            assert np.allclose(got[b, i][known], want[known], atol=2e-3), (b, i, got[b, i], want)
            checked += 1
    assert checked > 30


def test_policy_features_order_and_size():
    """Observation, then the 5 incentives, then the time feature."""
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


def test_incentive_guide_changes_to_the_free_lane_unless_a_follower_would_brake():
    """The MOBIL-like exploration guide: CL into the free left lane; KL when the left follower is close and fast."""
    from planner.train_maddpg import incentive_guide

    free = incentive_features(_crafted())[0, 0]
    assert free[0] < -0.3 and free[1] > 0.3 and free[2] == -1.0  # braking behind the slow leader; left pays
    assert incentive_guide(_crafted()).tolist() == [[1]]  # CL
    blocked = incentive_features(_crafted(left_follower_gap=8.0))[0, 0]
    assert blocked[3] < -0.5
    assert incentive_guide(_crafted(left_follower_gap=8.0)).tolist() == [[0]]  # KL


def test_select_actions_takes_the_guide_when_exploring():
    """ε = 1 and guide fraction 1: every proposal is the guide's; fraction 0: uniform draws over A."""
    import torch

    from planner.networks import RecurrentActor
    from planner.train_maddpg import select_actions

    actor = RecurrentActor(3, 8)
    obs = np.zeros((4, 5, 3), np.float32)
    prev, start = np.full((4, 5), -1), np.ones(4, bool)
    guide = np.random.default_rng(0).integers(0, 3, (4, 5))
    with torch.no_grad():
        got, _ = select_actions(actor, obs, prev, start, None, 1.0, np.random.default_rng(1), guide, 1.0)
        uniform, _ = select_actions(actor, obs, prev, start, None, 1.0, np.random.default_rng(1), guide, 0.0)
    assert np.array_equal(got, guide) and not np.array_equal(uniform, guide)
