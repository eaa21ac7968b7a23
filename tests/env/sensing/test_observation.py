"""Observation vector: size, layout anchors, masks, ranges, sharing flags."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.sensing.observation import (
    DESIRED_SPEED_INDEX,
    OBS_SIZE,
    OWN_SIZE,
    SENDER_HEADER,
    SENDER_SIZE,
    SENSOR_FEATURES,
    SENSOR_START,
    SHARED_FEATURES,
    V2V_START,
    ObservationConfig,
    obs_size,
)
from cavshield.env.sensing.sensors import SensorConfig
from cavshield.env.sensing.v2v import V2VConfig
from cavshield.env.state import LANE_WIDTH
from tests.env._states import make_state

N_LANES = 3
LC_DURATION = 2.0


def observe(state, n_cav, config=ObservationConfig(), steps=1):
    """Run the sensing + V2V layer ``steps`` times on a fixed state and build the observation."""
    from cavshield.env.agents.batched import SensingAndV2V

    rng = np.random.default_rng(0)
    layer = SensingAndV2V(config, state.shape[0], n_cav, N_LANES, LC_DURATION, LANE_WIDTH)
    layer.reset()
    neighbours = find_neighbours(state, N_LANES)
    for _ in range(steps):
        layer.step(state, neighbours, rng)
    return layer.observe(state), layer.detections


def test_size_and_layout_constants():
    """obs_size = 14 own + 6 slots x 7 + 3 senders x (11 + 6 x 7) = 215 and the blocks tile it."""
    assert OBS_SIZE == obs_size() == ObservationConfig().obs_size == 14 + 6 * 7 + 3 * (11 + 6 * 7) == 215
    assert DESIRED_SPEED_INDEX == 13 and OWN_SIZE == 14 and SENSOR_START == OWN_SIZE
    assert V2V_START == SENSOR_START + 6 * SENSOR_FEATURES
    assert OBS_SIZE == V2V_START + 3 * SENDER_SIZE


def test_own_state_and_sensor_anchors():
    """Own speed 20 m/s -> 0.5, lane 1 of 3 -> 0.5; ahead-own slot: present, distance 30/100, gap 25/100."""
    state = make_state([[100.0, 130.0]], [[1, 1]], is_cav=True, speed=[[20.0, 24.0]])
    obs, _ = observe(state, 2, ObservationConfig(v2v=V2VConfig(latency_steps=0)))
    f = obs.features[0, 0]
    assert f[0] == pytest.approx(20.0 / 40.0) and f[2] == pytest.approx(0.5)
    assert f[9] == 1.0 and f[10:13].sum() == 0  # behaviour KL one-hot
    assert f[7] == 1.0 and f[8] == 1.0  # lanes exist on both sides of lane 1
    slot = f[SENSOR_START:V2V_START].reshape(SENSOR_FEATURES, 6)[:, 0]  # feature-major, slot 0
    np.testing.assert_allclose(slot[:5], [1.0, 0.3, 0.25, 0.3, 4.0 / 40.0], rtol=1e-6)
    # V2V own-lane sender (vehicle 1): present, age 0, offset 30 / (200 + 100), same lane, +4 m/s.
    sender = f[V2V_START : V2V_START + SENDER_HEADER]
    np.testing.assert_allclose(sender[:5], [1.0, 0.0, 30.0 / 300.0, 0.0, 4.0 / 40.0], rtol=1e-6)
    # Vehicle 1 sees the ego 30 m behind: shared detection slot 3 (behind own) at offset 30 - 30 = 0
    # from the receiver, relative speed to the receiver (20 - 24) + 24 - 20 = 0.
    shared = f[V2V_START + SENDER_HEADER : V2V_START + SENDER_SIZE].reshape(SHARED_FEATURES, 6)[:, 3]
    np.testing.assert_allclose(shared[:5], [1.0, 0.0, 0.0, 0.3, 0.0], atol=1e-6)


def test_masks_zero_and_range():
    """Features are finite, within [-1, 1], zero for absent parts and for HDV / invalid agent slots."""
    rng = np.random.default_rng(5)
    shape = (4, 12)
    s = np.sort(rng.uniform(0, 600, shape), axis=1)
    is_cav = np.zeros(shape, dtype=bool)
    is_cav[:, :6] = True
    is_cav[0, 5] = False
    valid = np.ones(shape, dtype=bool)
    valid[1, 2] = False
    state = make_state(
        s,
        rng.integers(0, N_LANES, shape),
        is_cav=is_cav,
        valid=valid,
        speed=rng.uniform(0, 35, shape),
        road_length=600.0,
    )
    config = ObservationConfig(sensors=SensorConfig(distance_noise_std=0.3, angle_noise_std=0.01))
    obs, det = observe(state, 6, config, steps=3)
    assert obs.features.shape == (4, 6, OBS_SIZE) and obs.features.dtype == np.float32
    assert np.all(np.isfinite(obs.features)) and np.abs(obs.features).max() <= 1.0
    assert not obs.mask[0, 5] and not obs.mask[1, 2] and obs.mask.sum() == 4 * 6 - 2
    assert np.all(obs.features[~obs.mask] == 0)
    presence = obs.features[..., SENSOR_START : SENSOR_START + 6]  # feature 0 (present) of the 6 slots
    np.testing.assert_array_equal(presence.astype(bool), det.present & obs.mask[..., None])


def test_sharing_flags_zero_their_blocks():
    """share_vision / share_actions False zero the shared detections / the action one-hot only."""
    state = make_state([[0.0, 30.0, 60.0]], [[0, 0, 0]], is_cav=True)
    cfg = ObservationConfig(v2v=V2VConfig(latency_steps=0))
    full, _ = observe(state, 3, cfg)
    off, _ = observe(state, 3, ObservationConfig(v2v=cfg.v2v, share_vision=False, share_actions=False))
    sender = slice(V2V_START, V2V_START + SENDER_SIZE)
    a, b = full.features[0, 0, sender], off.features[0, 0, sender]
    assert a[7] == 1.0 and b[7:11].sum() == 0  # KL one-hot of the shared action
    assert np.any(a[SENDER_HEADER:] != 0) and np.all(b[SENDER_HEADER:] == 0)
    np.testing.assert_array_equal(a[:7], b[:7])


def test_no_v2v_when_disabled():
    """With V2V disabled the whole V2V block is zero while the own-sensor block is unchanged."""
    state = make_state([[0.0, 30.0]], [[0, 0]], is_cav=True)
    on, _ = observe(state, 2, ObservationConfig(v2v=V2VConfig(latency_steps=0)))
    off, _ = observe(state, 2, ObservationConfig(v2v=V2VConfig(latency_steps=0, enabled=False)))
    assert np.any(on.features[..., V2V_START:] != 0) and np.all(off.features[..., V2V_START:] == 0)
    np.testing.assert_array_equal(on.features[..., :V2V_START], off.features[..., :V2V_START])


def test_lane_change_progress():
    """Half-way through a CL lane change: progress 0.5, changing-left flag set, CL one-hot."""
    state = make_state([[0.0]], [[2]], target_lane=[[1]], lane_change_elapsed=1.0, is_cav=True)
    obs, _ = observe(state, 1)
    f = obs.features[0, 0]
    assert f[4] == pytest.approx(0.5) and f[5] == 1.0 and f[6] == 0.0
    assert f[10] == 1.0  # behaviour CL one-hot


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_own_desired_speed_feature(backend):
    """Feature 13 is each CAV's own desired speed / speed_scale (clipped to [-1, 1]), on both backends.

    The expected value comes from the state (the per-vehicle ``desired_speed`` field), not from the other
    implementation; HDV and invalid agent slots are 0.
    """
    from cavshield.env.sensing import observation

    if backend == "numba" and observation.DEFAULT_BACKEND != "numba":
        pytest.skip("numba is not installed or disabled: only the numpy observation exists")
    rng = np.random.default_rng(11)
    shape = (3, 8)
    n_cav = 5
    s = np.sort(rng.uniform(0, 500, shape), axis=1)
    desired = rng.uniform(15.0, 38.0, shape)
    desired[0, 0] = 50.0  # above speed_scale = 40: clipped to 1
    is_cav = np.zeros(shape, dtype=bool)
    is_cav[:, :n_cav] = True
    is_cav[2, 4] = False
    valid = np.ones(shape, dtype=bool)
    valid[1, 1] = False
    state = make_state(
        s,
        rng.integers(0, N_LANES, shape),
        is_cav=is_cav,
        valid=valid,
        road_length=500.0,
        speed=rng.uniform(0, 35, shape),
        desired_speed=desired,
    )
    config = ObservationConfig(speed_scale=40.0, v2v=V2VConfig(latency_steps=0))
    from cavshield.env.agents.batched import SensingAndV2V

    layer = SensingAndV2V(config, shape[0], n_cav, N_LANES, LC_DURATION, LANE_WIDTH)
    layer.reset()
    layer.step(state, find_neighbours(state, N_LANES), np.random.default_rng(0))
    obs = layer.observe(state, backend=backend)
    live = is_cav[:, :n_cav] & valid[:, :n_cav]
    expected = np.where(live, np.clip(desired[:, :n_cav] / 40.0, -1.0, 1.0), 0.0)
    np.testing.assert_allclose(obs.features[..., DESIRED_SPEED_INDEX], expected, rtol=1e-6, atol=0)
    assert obs.features[0, 0, DESIRED_SPEED_INDEX] == 1.0
    # The feature is its own column: the own speed (index 0) is unaffected.
    np.testing.assert_allclose(obs.features[..., 0], np.where(live, state.speed[:, :n_cav] / 40.0, 0.0), rtol=1e-6)


@pytest.mark.parametrize(
    "field,value", [("speed_scale", 0.0), ("accel_scale", math.inf), ("share_vision", 1), ("sensors", None)]
)
def test_config_validation(field, value):
    """Bad observation parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        ObservationConfig(**{field: value})


def test_module_doctests():
    """The doctests of the env-comm modules pass (env/ is outside pytest's doctest paths)."""
    import doctest

    import cavshield.env.agents.batched
    import cavshield.env.sensing.sensors
    import cavshield.env.sensing.v2v

    for module in (
        cavshield.env.sensing.sensors,
        cavshield.env.sensing.v2v,
        cavshield.env.agents.batched,
        __import__("cavshield.env.sensing.observation", fromlist=["x"]),
    ):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.failed == 0, module.__name__
    assert doctest.testmod(cavshield.env.sensing.sensors).attempted >= 3
