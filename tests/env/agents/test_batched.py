"""BatchedEnv: shapes, info keys, determinism, auto-reset, lane-change rule, reward, audit."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.agents.sensing_v2v import lateral_speed
from cavshield.env.scenarios.freeway import FreewayConfig
from cavshield.env.sensing.observation_layout import OBS_SIZE, V2V_START, ObservationConfig
from cavshield.env.sensing.v2v import V2VConfig
from cavshield.env.simulator import SimConfig
from cavshield.shield.actions import Behaviour

SMALL = FreewayConfig(n_vehicles=12, cav_ratio=0.5, density=0.3)
INFO_KEYS = {
    "executed_action": ((2, 6), np.int64),
    "shield_changed": ((2, 6), bool),
    "emergency": ((2, 6), bool),
    "unsafe": ((2, 6), np.int64),
    "collision": ((2,), bool),
    "cav_at_fault_collision": ((2,), bool),
    "mean_speed": ((2,), np.float64),
    "comfort": ((2,), np.float64),
    "min_headway": ((2,), np.float64),
}


def make_env(**kwargs):
    kwargs.setdefault("freeway", SMALL)
    kwargs.setdefault("batch_size", 2)
    kwargs.setdefault("episode_steps", 50)
    return BatchedEnv(**kwargs)


def random_actions(rng, env):
    return rng.integers(0, 3, (env.batch_size, env.n_agents))


def run(env, seed, steps):
    """Reset with ``seed`` and take ``steps`` seeded random actions; returns all outputs."""
    rng = np.random.default_rng(seed + 1)
    out = [env.reset(seed=seed).features]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(random_actions(rng, env))
        out += [obs.features, reward, terminated, truncated] + [np.asarray(info[k]) for k in sorted(INFO_KEYS)]
    return out


@pytest.mark.parametrize("shielded", [True, False])
def test_shapes_dtypes_and_info_keys(shielded):
    """reset/step return the U1 shapes and dtypes, and info holds every U1 key with its shape."""
    env = make_env(shielded=shielded)
    assert env.n_agents == 6 and env.obs_size == OBS_SIZE
    obs = env.reset()
    assert obs.features.shape == (2, 6, OBS_SIZE) and obs.features.dtype == np.float32
    assert obs.mask.shape == (2, 6) and obs.mask.all()
    obs, reward, terminated, truncated, info = env.step(np.zeros((2, 6), dtype=np.int64))
    assert reward.shape == (2,) and reward.dtype == np.float32
    assert terminated.shape == truncated.shape == (2,) and terminated.dtype == truncated.dtype == bool
    for key, (shape, dtype) in INFO_KEYS.items():
        value = np.asarray(info[key])
        assert value.shape == shape, key
        assert value.dtype == dtype, key
    assert info["final_obs"].features.shape == obs.features.shape
    assert np.all(np.isfinite(obs.features)) and np.abs(obs.features).max() <= 1.0
    assert env.state.shape == (2, 12)
    assert np.all(env.state.time == pytest.approx(1.0))  # one decision period = 10 x 0.1 s


def test_deterministic_under_seed():
    """Two envs with the same seed and actions give identical outputs; another seed differs."""
    a = run(make_env(shielded=False, observation=ObservationConfig(v2v=V2VConfig(loss_prob=0.2))), 3, 4)
    b = run(make_env(shielded=False, observation=ObservationConfig(v2v=V2VConfig(loss_prob=0.2))), 3, 4)
    c = run(make_env(shielded=False, observation=ObservationConfig(v2v=V2VConfig(loss_prob=0.2))), 4, 4)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_auto_reset_and_final_obs():
    """After episode_steps decisions every episode is truncated, reset to time 0, final_obs is the old one."""
    env = make_env(shielded=False, episode_steps=2)
    env.reset(seed=0)
    zeros = np.zeros((2, 6), dtype=np.int64)
    _, _, _, truncated, info = env.step(zeros)
    assert not truncated.any() and np.all(info["episode_step"] == 1)
    obs, _, terminated, truncated, info = env.step(zeros)
    assert truncated.all() and not terminated.any()
    assert np.all(env.state.time == 0.0) and np.all(info["episode_step"] == 0)
    assert not np.array_equal(info["final_obs"].features, obs.features)
    # The first observation of the new episode carries no V2V message yet (latency 1 step).
    assert np.all(obs.features[..., V2V_START] == 0)
    _, _, _, truncated, _ = env.step(zeros)
    assert not truncated.any()


def test_partial_reset_only_touches_finished_rows():
    """A reset of some rows leaves the other rows' state untouched (row-wise merge)."""
    env = make_env(shielded=False, episode_steps=3)
    env.reset(seed=1)
    env.step(np.zeros((2, 6), dtype=np.int64))
    env._episode_step[1] = 0  # row 1 is one decision behind: only row 0 finishes below
    env.step(np.zeros((2, 6), dtype=np.int64))
    before = env.state
    obs, _, _, truncated, info = env.step(np.zeros((2, 6), dtype=np.int64))
    np.testing.assert_array_equal(truncated, [True, False])
    assert env.state.time[0] == 0.0 and env.state.time[1] == pytest.approx(before.time[1] + 1.0)
    # The running episode's observation is not disturbed by its neighbour's reset.
    np.testing.assert_array_equal(obs.features[1], info["final_obs"].features[1])
    assert not np.array_equal(obs.features[0], info["final_obs"].features[0])


def test_actions_ignored_mid_lane_change():
    """A CAV that started a 2 s lane change keeps executing it in the next 1 s period whatever it proposes."""
    env = make_env(shielded=False)
    env.reset(seed=2)
    lane0 = env.state.lane[:, :6].copy()
    cl_possible = lane0 > 0
    actions = np.where(cl_possible, int(Behaviour.CL), int(Behaviour.CR))
    _, _, _, _, info = env.step(actions)
    started = info["lane_changes"] == 1
    assert started.any()
    changing = started & env.state.changing_lane[:, :6]
    assert changing.any()
    opposite = np.where(actions == int(Behaviour.CL), int(Behaviour.CR), int(Behaviour.CL))
    _, _, _, _, info = env.step(opposite)
    np.testing.assert_array_equal(info["executed_action"][changing], actions[changing])
    assert np.all(info["lane_changes"][changing] == 0)


@pytest.mark.parametrize("penalty", [0.0, 5.0])
def test_reward_is_w_speed_plus_comfort(penalty):
    """reward = w * mean_speed + comfort - penalty * collision, per episode."""
    env = make_env(shielded=False, reward_weight=0.2, collision_penalty=penalty)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        _, reward, terminated, _, info = env.step(random_actions(rng, env))
        expected = 0.2 * info["mean_speed"] + info["comfort"] - penalty * info["collision"]
        np.testing.assert_allclose(reward, expected, rtol=1e-6)
        assert not terminated.any() or env.terminate_on_collision


def test_terminate_on_collision_follows_collision_flag():
    """With terminate_on_collision, terminated equals the period's collision flag (dense unshielded run)."""
    env = make_env(
        shielded=False,
        terminate_on_collision=True,
        batch_size=4,
        freeway=FreewayConfig(n_vehicles=12, cav_ratio=1.0, density=0.6),
    )
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(4):
        _, _, terminated, _, info = env.step(rng.integers(0, 3, (4, 12)))
        np.testing.assert_array_equal(terminated, info["collision"])


def audited_run(shielded, steps=6):
    """Totals of unsafe actions and shield interventions over a seeded random-action run."""
    env = make_env(shielded=shielded, batch_size=3)
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    unsafe = changed = 0
    for _ in range(steps):
        _, _, _, _, info = env.step(random_actions(rng, env))
        unsafe += int(info["unsafe"].sum())
        changed += int(info["shield_changed"].sum())
        assert set(np.unique(info["executed_action"])) <= {0, 1, 2, 3}
    return unsafe, changed


def test_shielded_executes_no_unsafe_action():
    """Through the shield, random proposals never execute an action the ground-truth audit rejects,
    while the same proposals without the shield do (the audit is not vacuous)."""
    unsafe, changed = audited_run(shielded=True)
    assert unsafe == 0 and changed > 0
    unsafe_raw, changed_raw = audited_run(shielded=False)
    assert unsafe_raw > 0 and changed_raw == 0


def test_lateral_speed_of_minimum_jerk_change():
    """Half-way through a change to the right, d_dot = w f'(1/2) / T = 4 * 1.875 / 2 = 3.75 m/s."""
    from tests.env._states import make_state

    state = make_state([[0.0, 50.0]], [[0, 1]], target_lane=[[1, 1]], lane_change_elapsed=1.0)
    np.testing.assert_allclose(lateral_speed(state, 2.0, 4.0), [[3.75, 0.0]])


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"batch_size": 0}, "batch_size"),
        ({"episode_steps": 0}, "episode_steps"),
        ({"collision_penalty": -1.0}, "collision_penalty"),
        ({"sim": SimConfig(n_lanes=2)}, "n_lanes"),
        ({"reward_weight": float("nan")}, "reward_weight"),
    ],
)
def test_constructor_validation(kwargs, match):
    """Bad constructor arguments raise ValueError naming the argument."""
    with pytest.raises(ValueError, match=match):
        make_env(**kwargs)


def test_step_validation():
    """Actions of the wrong shape, dtype or range raise ValueError."""
    env = make_env(shielded=False)
    env.reset(seed=0)
    for bad in (np.zeros((2, 5), dtype=np.int64), np.full((2, 6), 3), np.zeros((2, 6)) + 0.5):
        with pytest.raises(ValueError, match="actions"):
            env.step(bad)


def test_v2v_period_counts_latency_in_v2v_steps():
    """With one V2V step per decision and latency 1, the first message arrives one decision after reset,
    with age 1; with the default 10 Hz channel it is already there after the first decision."""
    coarse = make_env(shielded=False, observation=ObservationConfig(v2v=V2VConfig(period_steps=10)))
    fine = make_env(shielded=False)
    for env in (coarse, fine):
        obs = env.reset(seed=0)
        assert np.all(obs.features[..., V2V_START] == 0)
    zeros = np.zeros((2, 6), dtype=np.int64)
    obs_c = coarse.step(zeros)[0]
    obs_f = fine.step(zeros)[0]
    held_c = obs_c.features[..., V2V_START] > 0
    assert held_c.any() and held_c.sum() == (obs_f.features[..., V2V_START] > 0).sum()
    # age / max_age: 1 V2V step of max 10 in both cases (messages are one V2V step old).
    np.testing.assert_allclose(obs_c.features[..., V2V_START + 1][held_c], 0.1, rtol=1e-6)


def test_v2v_period_must_divide_decision_period():
    """A V2V period that does not divide the decision period is rejected."""
    with pytest.raises(ValueError, match="period_steps"):
        make_env(observation=ObservationConfig(v2v=V2VConfig(period_steps=3)))


def test_feature_source_is_pluggable():
    """A FeatureSource that detects nothing empties the own-sensor and shared-vision blocks, nothing else."""
    import dataclasses

    from cavshield.env.sensing.observation_layout import SENDER_HEADER, SENDER_SIZE, SENSOR_START

    def blind(state, geometry, rng):
        return dataclasses.replace(geometry, present=np.zeros_like(geometry.present))

    env = make_env(shielded=False, feature_source=blind)
    env.reset(seed=0)
    obs = env.step(np.zeros((2, 6), dtype=np.int64))[0]
    f = obs.features
    assert np.all(f[..., SENSOR_START:V2V_START] == 0)
    blocks = f[..., V2V_START:].reshape(2, 6, 3, SENDER_SIZE)
    assert np.any(blocks[..., 0] > 0)  # messages still arrive (state and action) ...
    assert np.all(blocks[..., SENDER_HEADER:] == 0)  # ... but carry no vision


def test_curved_road_geometry_and_validation():
    """On a closed stadium loop the env runs with Cartesian sensing; a road of the wrong length is rejected."""
    from cavshield.env.road import RingRoad

    length = SMALL.road_length
    env = make_env(shielded=False, road=RingRoad.stadium(length))
    env.reset(seed=0)
    obs = env.step(np.zeros((2, 6), dtype=np.int64))[0]
    assert np.all(np.isfinite(obs.features))
    with pytest.raises(ValueError, match="road"):
        make_env(road=RingRoad.stadium(length + 10.0))


def test_noisy_sensors_shielded_run():
    """With noisy sensors the shield measures within their bounds, executes nothing unsafe, and the run
    (sensor noise, shield measurement noise) is reproducible from the reset seed alone."""
    from cavshield.env.sensing.sensors import SensorConfig

    sensors = SensorConfig(distance_noise_std=0.3, speed_noise_std=0.1)
    runs = []
    for construct_seed in (None, 7):
        env = make_env(shielded=True, observation=ObservationConfig(sensors=sensors), seed=construct_seed)
        env.reset(seed=3)
        rng = np.random.default_rng(3)
        out = []
        for _ in range(3):
            obs, _, _, _, info = env.step(random_actions(rng, env))
            assert info["unsafe"].sum() == 0
            out += [obs.features, info["executed_action"], info["shield_changed"]]
        runs.append(out)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


def test_absent_entries_may_hold_nan():
    """A FeatureSource that leaves NaN / inf at absent detections still gives finite observations."""
    import dataclasses

    from cavshield.env.sensing.v2v import OracleFeatures

    oracle = OracleFeatures()

    def sloppy(state, geometry, rng):
        det = oracle(state, geometry, rng)
        junk = lambda x: np.where(det.present, x, np.nan)  # noqa: E731
        return dataclasses.replace(
            det,
            distance=junk(det.distance),
            gap=np.where(det.present, det.gap, np.inf),
            alpha=junk(det.alpha),
            rel_speed=junk(det.rel_speed),
        )

    env = make_env(shielded=False, feature_source=sloppy)
    env.reset(seed=0)
    for _ in range(2):
        obs = env.step(np.zeros((2, 6), dtype=np.int64))[0]
        assert np.all(np.isfinite(obs.features))


def test_shared_vision_is_the_senders_own_noisy_vision():
    """With latency 0 a receiver's shared vision from sender j is exactly j's own (noisy) detections."""
    from cavshield.env.agents.sensing_v2v import SensingAndV2V
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.scenarios.freeway import initial_state
    from cavshield.env.sensing.sensors import SensorConfig

    config = ObservationConfig(
        sensors=SensorConfig(distance_noise_std=0.5, angle_noise_std=0.01), v2v=V2VConfig(latency_steps=0)
    )
    rng = np.random.default_rng(4)
    fw = FreewayConfig(n_vehicles=12, cav_ratio=1.0, density=0.3)
    state = initial_state(fw, 3, rng)
    layer = SensingAndV2V(config, 3, 12, 3, 2.0, 4.0)
    layer.reset()
    layer.step(state, find_neighbours(state, 3), rng)
    layer.observe(state)
    own = layer.detections
    rec = layer.channel.received(layer.vision_at)
    b, i, m = np.nonzero(rec.present)
    assert len(b) > 0
    j = rec.sender[b, i, m]
    np.testing.assert_array_equal(rec.vision.distance[b, i, m], np.where(own.present[b, j], own.distance[b, j], 0))
    np.testing.assert_array_equal(rec.vision.present[b, i, m], own.present[b, j])


def test_one_step_is_one_decision_period_of_simulator_steps():
    """env.step equals 10 simulator steps with the same proposals: final state, v̄, c̄ and min headway."""
    from cavshield.env import metrics
    from cavshield.env.safety.hook import Unshielded
    from cavshield.env.simulator import step as simulator_step

    env = make_env(shielded=False)
    env.reset(seed=8)
    state = env.state
    actions = np.random.default_rng(8).integers(0, 3, (2, 6))
    proposed = np.zeros((2, 12), dtype=np.int64)
    proposed[:, :6] = actions
    _, _, _, _, info = env.step(actions)
    hook = Unshielded(brake_max=env.shield_params.brake_ego, accel_max=env.shield_params.accel_max)
    rng = np.random.default_rng(0)  # unused: no hard braking, no sensor noise, no packet loss
    speeds, comforts, headways = [], [], []
    for _ in range(env.sim.decision_steps):
        state, step_info = simulator_step(state, proposed, env.sim, rng, hook)
        speeds.append(metrics.average_velocity(state))
        comforts.append(metrics.mean_comfort(state, step_info.behaviour, step_info.realised_accel))
        headways.append(metrics.min_headway(state, step_info.neighbours_after))
    np.testing.assert_array_equal(env.state.s, state.s)
    np.testing.assert_array_equal(env.state.lane, state.lane)
    np.testing.assert_allclose(info["mean_speed"], np.mean(speeds, axis=0), rtol=1e-12)
    np.testing.assert_allclose(info["comfort"], np.mean(comforts, axis=0), rtol=1e-12)
    np.testing.assert_array_equal(info["min_headway"], np.min(headways, axis=0))


@pytest.mark.parametrize(
    "config",
    [
        ObservationConfig(),
        ObservationConfig(v2v=V2VConfig(loss_prob=0.4, latency_steps=2, max_age_steps=5)),
        ObservationConfig(share_vision=False, share_actions=False),
    ],
)
def test_fused_observation_equals_numpy_reference(config):
    """The compiled one-pass observation equals build_observation over received() (float32 round-off)."""
    from cavshield.env.agents.sensing_v2v import SensingAndV2V
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.scenarios.freeway import initial_state
    from cavshield.env.sensing import observation
    from cavshield.env.sensing.sensors import SensorConfig

    if observation.DEFAULT_BACKEND != "numba":
        pytest.skip("numba is not installed: only the numpy observation exists")
    config = ObservationConfig(
        sensors=SensorConfig(distance_noise_std=0.4, angle_noise_std=0.02),
        v2v=config.v2v,
        share_vision=config.share_vision,
        share_actions=config.share_actions,
    )
    rng = np.random.default_rng(2)
    fw = FreewayConfig(n_vehicles=20, cav_ratio=0.6, density=0.4)
    layer = SensingAndV2V(config, 4, fw.n_cav, 3, 2.0, 4.0)
    layer.reset()
    state = initial_state(fw, 4, rng)
    env = make_env(shielded=False, freeway=fw, batch_size=4)
    env.reset(seed=2)
    for t in range(12):  # a moving state, so that messages of different send times are held
        if t % 3 == 0:
            env.step(rng.integers(0, 3, (4, fw.n_cav)))
        state = env.state
        layer.step(state, find_neighbours(state, 3), rng)
    a = layer.observe(state, backend="numpy")
    b = layer.observe(state, backend="numba")
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_allclose(b.features, a.features, rtol=0, atol=1e-6)
    assert np.count_nonzero(a.features[..., V2V_START:]) > 0


def test_lane_change_plans_are_broadcast_and_audited_in_the_batched_env():
    """Shielded with ``lane_change_plans``: CAVs leaving the dropped lane start verified plans, the env broadcasts
    them as commitments over its V2V channel (a follower's feed-forward), and its audit passes every planned step."""
    from cavshield.env.scenarios.registry import make_config
    from cavshield.env.vehicles.cooperative import CooperativeParams
    from cavshield.shield.params import ShieldParams

    params = ShieldParams(lane_change_plans=True)
    freeway = make_config("lane-drop", density=0.3, cav_ratio=0.5, shield=params)
    env = BatchedEnv(
        freeway=freeway, sim=SimConfig(n_lanes=freeway.n_lanes, cav_controller=CooperativeParams()),
        batch_size=4, episode_steps=60, shield_params=params,
    )  # fmt: skip
    env.reset(seed=3)
    broadcasting = unsafe = 0
    for _ in range(40):
        lane = env._state.lane[:, : env.n_agents]
        actions = np.where(lane == freeway.lane_closed, int(Behaviour.CL), int(Behaviour.KL))
        _, _, _, _, info = env.step(actions)
        unsafe += int(np.asarray(info["unsafe"]).sum())
        broadcasting += int(env._commitments.valid.any(axis=(1, 2)).sum())
    assert env.hook.commitments > 0 and broadcasting > 0
    assert unsafe == 0
