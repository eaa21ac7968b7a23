"""Observation vector: size, layout anchors, masks, ranges, sharing flags."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.sensing import observation_layout as sizes
from cavshield.env.sensing.observation_layout import ObservationConfig, obs_size
from cavshield.env.sensing.sensors import SensorConfig
from cavshield.env.sensing.v2v import V2VConfig
from cavshield.env.state import LANE_WIDTH
from tests.env._states import make_state

N_LANES = 3
LC_DURATION = 2.0


def observe(state, n_cav, config=ObservationConfig(), steps=1):
    """Run the sensing + V2V layer ``steps`` times on a fixed state and build the observation."""
    from cavshield.env.agents.sensing_v2v import SensingAndV2V

    rng = np.random.default_rng(0)
    layer = SensingAndV2V(config, state.shape[0], n_cav, N_LANES, LC_DURATION, LANE_WIDTH)
    layer.reset()
    neighbours = find_neighbours(state, N_LANES)
    for _ in range(steps):
        layer.step(state, neighbours, rng)
    return layer.observe(state), layer.detections


def test_size_and_layout_constants():
    """obs_size = 14 own + 6 slots x 7 + 3 senders x (11 + 6 x 7) = 215 and the blocks tile it."""
    assert sizes.OBS_SIZE == obs_size() == ObservationConfig().obs_size == 14 + 6 * 7 + 3 * (11 + 6 * 7) == 215
    assert sizes.DESIRED_SPEED_INDEX == 13 and sizes.OWN_SIZE == 14 and sizes.SENSOR_START == sizes.OWN_SIZE
    assert sizes.V2V_START == sizes.SENSOR_START + 6 * sizes.SENSOR_FEATURES
    assert sizes.OBS_SIZE == sizes.V2V_START + 3 * sizes.SENDER_SIZE


def test_own_state_and_sensor_anchors():
    """Own speed 20 m/s -> 0.5, lane 1 of 3 -> 0.5; ahead-own slot: present, distance 30/100, gap 25/100."""
    state = make_state([[100.0, 130.0]], [[1, 1]], is_cav=True, speed=[[20.0, 24.0]])
    obs, _ = observe(state, 2, ObservationConfig(v2v=V2VConfig(latency_steps=0)))
    f = obs.features[0, 0]
    assert f[0] == pytest.approx(20.0 / 40.0) and f[2] == pytest.approx(0.5)
    assert f[9] == 1.0 and f[10:13].sum() == 0  # behaviour KL one-hot
    assert f[7] == 1.0 and f[8] == 1.0  # lanes exist on both sides of lane 1
    slot = f[sizes.SENSOR_START : sizes.V2V_START].reshape(sizes.SENSOR_FEATURES, 6)[:, 0]  # feature-major, slot 0
    np.testing.assert_allclose(slot[:5], [1.0, 0.3, 0.25, 0.3, 4.0 / 40.0], rtol=1e-6)
    # V2V own-lane sender (vehicle 1): present, age 0, offset 30 / (200 + 100), same lane, +4 m/s.
    sender = f[sizes.V2V_START : sizes.V2V_START + sizes.SENDER_HEADER]
    np.testing.assert_allclose(sender[:5], [1.0, 0.0, 30.0 / 300.0, 0.0, 4.0 / 40.0], rtol=1e-6)
    # Vehicle 1 sees the ego 30 m behind: shared detection slot 3 (behind own) at offset 30 - 30 = 0
    # from the receiver, relative speed to the receiver (20 - 24) + 24 - 20 = 0.
    shared = f[sizes.V2V_START + sizes.SENDER_HEADER : sizes.V2V_START + sizes.SENDER_SIZE].reshape(
        sizes.SHARED_FEATURES, 6
    )[:, 3]
    np.testing.assert_allclose(shared[:5], [1.0, 0.0, 0.0, 0.3, 0.0], atol=1e-6)


def _ring_state(rng, shape, n_cav, road_length, hdv, invalid, **fields):
    """Random sorted positions on a ring of ``road_length`` [m] in random lanes at speeds in [0, 35) m/s; the
    first ``n_cav`` slots of each scene are CAVs except slot ``hdv`` (b, i), and slot ``invalid`` is absent."""
    s = np.sort(rng.uniform(0, road_length, shape), axis=1)
    is_cav = np.zeros(shape, dtype=bool)
    is_cav[:, :n_cav] = True
    is_cav[hdv] = False
    valid = np.ones(shape, dtype=bool)
    valid[invalid] = False
    lanes = rng.integers(0, N_LANES, shape)
    speed = rng.uniform(0, 35, shape)
    return make_state(s, lanes, is_cav=is_cav, valid=valid, speed=speed, road_length=road_length, **fields)


def test_masks_zero_and_range():
    """Features are finite, within [-1, 1], zero for absent parts and for HDV / invalid agent slots."""
    rng = np.random.default_rng(5)
    state = _ring_state(rng, (4, 12), 6, 600.0, hdv=(0, 5), invalid=(1, 2))
    config = ObservationConfig(sensors=SensorConfig(distance_noise_std=0.3, angle_noise_std=0.01))
    obs, det = observe(state, 6, config, steps=3)
    assert obs.features.shape == (4, 6, sizes.OBS_SIZE) and obs.features.dtype == np.float32
    assert np.all(np.isfinite(obs.features)) and np.abs(obs.features).max() <= 1.0
    assert not obs.mask[0, 5] and not obs.mask[1, 2] and obs.mask.sum() == 4 * 6 - 2
    assert np.all(obs.features[~obs.mask] == 0)
    presence = obs.features[..., sizes.SENSOR_START : sizes.SENSOR_START + 6]  # feature 0 (present) of the 6 slots
    np.testing.assert_array_equal(presence.astype(bool), det.present & obs.mask[..., None])


def test_sharing_flags_zero_their_blocks():
    """share_vision / share_actions False zero the shared detections / the action one-hot only."""
    state = make_state([[0.0, 30.0, 60.0]], [[0, 0, 0]], is_cav=True)
    cfg = ObservationConfig(v2v=V2VConfig(latency_steps=0))
    full, _ = observe(state, 3, cfg)
    off, _ = observe(state, 3, ObservationConfig(v2v=cfg.v2v, share_vision=False, share_actions=False))
    sender = slice(sizes.V2V_START, sizes.V2V_START + sizes.SENDER_SIZE)
    a, b = full.features[0, 0, sender], off.features[0, 0, sender]
    assert a[7] == 1.0 and b[7:11].sum() == 0  # KL one-hot of the shared action
    assert np.any(a[sizes.SENDER_HEADER :] != 0) and np.all(b[sizes.SENDER_HEADER :] == 0)
    np.testing.assert_array_equal(a[:7], b[:7])


def test_no_v2v_when_disabled():
    """With V2V disabled the whole V2V block is zero while the own-sensor block is unchanged."""
    state = make_state([[0.0, 30.0]], [[0, 0]], is_cav=True)
    on, _ = observe(state, 2, ObservationConfig(v2v=V2VConfig(latency_steps=0)))
    off, _ = observe(state, 2, ObservationConfig(v2v=V2VConfig(latency_steps=0, enabled=False)))
    assert np.any(on.features[..., sizes.V2V_START :] != 0) and np.all(off.features[..., sizes.V2V_START :] == 0)
    np.testing.assert_array_equal(on.features[..., : sizes.V2V_START], off.features[..., : sizes.V2V_START])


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
    desired = rng.uniform(15.0, 38.0, shape)
    desired[0, 0] = 50.0  # above speed_scale = 40: clipped to 1
    state = _ring_state(rng, shape, n_cav, 500.0, hdv=(2, 4), invalid=(1, 1), desired_speed=desired)
    is_cav, valid = state.is_cav, state.valid
    config = ObservationConfig(speed_scale=40.0, v2v=V2VConfig(latency_steps=0))
    from cavshield.env.agents.sensing_v2v import SensingAndV2V

    layer = SensingAndV2V(config, shape[0], n_cav, N_LANES, LC_DURATION, LANE_WIDTH)
    layer.reset()
    layer.step(state, find_neighbours(state, N_LANES), np.random.default_rng(0))
    obs = layer.observe(state, backend=backend)
    live = is_cav[:, :n_cav] & valid[:, :n_cav]
    expected = np.where(live, np.clip(desired[:, :n_cav] / 40.0, -1.0, 1.0), 0.0)
    np.testing.assert_allclose(obs.features[..., sizes.DESIRED_SPEED_INDEX], expected, rtol=1e-6, atol=0)
    assert obs.features[0, 0, sizes.DESIRED_SPEED_INDEX] == 1.0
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
    import importlib

    names = ("sensing.sensors", "sensing.detections", "sensing.v2v", "agents.batched", "agents.sensing_v2v")
    names += ("sensing.observation", "sensing.observation_layout")
    for name in names:
        module = importlib.import_module(f"cavshield.env.{name}")
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.failed == 0, module.__name__
    assert doctest.testmod(importlib.import_module("cavshield.env.sensing.detections")).attempted >= 3


# ---- ObservationLayout / decode ---------------------------------------------------------------------

ROUND_TRIP_CONFIGS = [
    ObservationConfig(),
    ObservationConfig(
        sensors=SensorConfig(distance_noise_std=0.4, angle_noise_std=0.02, speed_noise_std=0.3),
        v2v=V2VConfig(loss_prob=0.3, latency_steps=2, max_age_steps=5),
    ),
    ObservationConfig(share_vision=False, share_actions=False, speed_scale=30.0, accel_scale=4.0),
    ObservationConfig(sensors=SensorConfig(sensor_range=60.0), v2v=V2VConfig(comm_range=150.0, latency_steps=0)),
]


def moving_layer(config, seed, batch=3):
    """A sensing + V2V layer that has followed 12 control steps of moving freeway traffic (random actions)."""
    from cavshield.env.agents.batched import BatchedEnv
    from cavshield.env.agents.sensing_v2v import SensingAndV2V
    from cavshield.env.scenarios.freeway import FreewayConfig

    freeway = FreewayConfig(n_vehicles=20, cav_ratio=0.6, density=0.4)
    env = BatchedEnv(freeway=freeway, batch_size=batch, shielded=False, seed=seed)
    layer = SensingAndV2V(config, batch, freeway.n_cav, N_LANES, LC_DURATION, LANE_WIDTH)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    layer.reset()
    for t in range(12):  # messages of several send times are held
        if t % 3 == 0:
            env.step(rng.integers(0, 3, (batch, freeway.n_cav)))
        layer.step(env.state, find_neighbours(env.state, N_LANES), rng)
    return env.state, layer


def saturated(value, scale):
    """What the encoder's [-1, 1] clip leaves of ``value`` after decoding with ``scale``."""
    return np.clip(np.asarray(value, dtype=np.float64) / scale, -1.0, 1.0) * scale


@pytest.mark.parametrize("config_index", range(len(ROUND_TRIP_CONFIGS)))
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_decode_returns_what_build_observation_encoded(config_index, backend):
    """decode(observe(state)) gives back, in SI units, the own state, detections and received messages that were
    encoded (up to float32 round-off and the [-1, 1] clip), for several configurations, on both backends."""
    from cavshield.env.sensing import observation
    from cavshield.env.sensing.observation_layout import ObservationLayout

    if backend == "numba" and observation.DEFAULT_BACKEND != "numba":
        pytest.skip("numba is not installed or disabled: only the numpy observation exists")
    config = ROUND_TRIP_CONFIGS[config_index]
    state, layer = moving_layer(config, seed=5 + config_index)
    obs = layer.observe(state, backend=backend)
    det, rec = layer.detections, layer.channel.received(layer.vision_at)
    layout = ObservationLayout(config)
    got = layout.decode(obs.features)
    n_cav = det.shape[1]
    alive = obs.mask
    c = slice(0, n_cav)
    v_s, a_s, r_s, r_v = config.speed_scale, config.accel_scale, layout.sensor_length_scale, layout.v2v_length_scale

    def check(name, expected, scale=1.0, where=None, fill=0):
        """Decoded field ``name`` equals ``expected``, and ``fill`` where the agent slot is empty or ``where`` is False."""
        where = alive if where is None else where
        keep = where & np.reshape(alive, alive.shape + (1,) * (where.ndim - alive.ndim))
        expected = np.where(keep, expected, fill)
        actual = getattr(got, name)
        assert actual.shape == expected.shape, name
        if actual.dtype == bool or actual.dtype == np.int64:
            np.testing.assert_array_equal(actual, expected, err_msg=name)
        else:
            np.testing.assert_allclose(actual, expected, rtol=2e-6, atol=2e-6 * scale, err_msg=name)

    lane, own_speed = state.lane[:, c], state.speed[:, c]
    check("speed", saturated(own_speed, v_s), v_s)
    check("accel", saturated(state.accel[:, c], a_s), a_s)
    check("lane_position", lane / (N_LANES - 1))
    check("lateral_offset", saturated(state.d[:, c] - lane * LANE_WIDTH, LANE_WIDTH), LANE_WIDTH)
    check("lane_change_progress", saturated(state.lane_change_elapsed[:, c] / LC_DURATION, 1.0))
    check("changing_left", state.target_lane[:, c] < lane)
    check("changing_right", state.target_lane[:, c] > lane)
    check("left_lane_exists", lane > 0)
    check("right_lane_exists", lane < N_LANES - 1)
    check("behaviour", np.clip(state.behaviour[:, c], 0, 3), fill=-1)
    check("desired_speed", saturated(state.desired_speed[:, c], v_s), v_s)

    m = det.present
    check("sensor_present", m, where=m)
    for name, scale in (("distance", r_s), ("gap", r_s), ("arc_offset", r_s), ("rel_speed", v_s)):
        check(f"sensor_{name}", saturated(getattr(det, name), scale), scale, where=m)
    check("sensor_alpha", det.alpha, math.pi, where=m)
    check("sensor_rotation", det.rotation, math.pi, where=m)

    p = rec.present
    length = state.road_length[:, None, None]
    offset = (rec.s - state.s[:, c, None] + 0.5 * length) % length - 0.5 * length
    check("sender_present", p, where=p)
    check("sender_age", saturated(rec.age, layout.age_scale), layout.age_scale, where=p)
    check("sender_arc_offset", saturated(offset, r_v), r_v, where=p)
    check("sender_lane_offset", rec.lane - lane[..., None], 2.0, where=p)
    check("sender_rel_speed", saturated(rec.speed - own_speed[..., None], v_s), v_s, where=p)
    check("sender_accel", saturated(rec.accel, a_s), a_s, where=p)
    check("sender_lane_change_progress", saturated(rec.lane_change_elapsed / LC_DURATION, 1.0), where=p)
    check("shared_action", np.clip(rec.behaviour, 0, 3), where=p & config.share_actions, fill=-1)

    vis = rec.vision
    vm = vis.present & p[..., None] & config.share_vision
    check("shared_present", vm, where=vm)
    check("shared_lane_offset", vis.lane - lane[..., None, None], 2.0, where=vm)
    check("shared_arc_offset", saturated(offset[..., None] + vis.arc_offset, r_v), r_v, where=vm)
    check("shared_distance", saturated(vis.distance, r_s), r_s, where=vm)
    rel = vis.rel_speed + (rec.speed - own_speed[..., None])[..., None]
    check("shared_rel_speed", saturated(rel, v_s), v_s, where=vm)
    check("shared_alpha", vis.alpha, math.pi, where=vm)
    check("shared_rotation", vis.rotation, math.pi, where=vm)
    # not vacuous: vehicles were sensed, messages held, and (when shared) detections received
    assert (m & alive[..., None]).any() and (p & alive[..., None]).any()
    assert (vm & alive[..., None, None]).any() == config.share_vision


def test_layout_indices_address_what_decode_reads():
    """Each index helper points at the feature that decode reads into the matching named field."""
    from cavshield.env.sensing.detections import Slot
    from cavshield.env.sensing.observation_layout import (
        ObservationLayout,
        OwnFeature,
        SenderFeature,
        SensorFeature,
        SharedFeature,
    )

    layout = ObservationLayout(ObservationConfig(sensors=SensorConfig(sensor_range=80.0)))
    f = np.zeros(sizes.OBS_SIZE, np.float32)
    f[OwnFeature.DESIRED_SPEED] = 0.75  # 30 m/s at speed_scale 40
    f[layout.sensor_index(SensorFeature.GAP, Slot.BEHIND_LEFT)] = 0.25  # 20 m at R_s = 80 m
    f[layout.sender_index(2, SenderFeature.ACCEL)] = -0.5  # -3 m/s^2 at accel_scale 6
    f[layout.shared_action(1).start + 2] = 1.0  # sender 1 shares CR
    f[layout.shared_index(0, SharedFeature.DISTANCE, Slot.AHEAD_RIGHT)] = 0.5  # 40 m from the sender
    f[layout.behaviour.start + 3] = 1.0  # own ES
    got = layout.decode(f)
    assert got.desired_speed == pytest.approx(30.0)
    assert got.sensor_gap[Slot.BEHIND_LEFT] == pytest.approx(20.0) and np.count_nonzero(got.sensor_gap) == 1
    assert got.sender_accel.tolist() == [0.0, 0.0, -3.0]
    assert got.shared_action.tolist() == [-1, 2, -1] and int(got.behaviour) == 3
    assert (
        got.shared_distance[0, Slot.AHEAD_RIGHT] == pytest.approx(40.0) and np.count_nonzero(got.shared_distance) == 1
    )
    # the blocks tile the vector
    assert layout.own.stop == layout.sensors.start and layout.sensors.stop == layout.v2v.start
    assert layout.sender(2).stop == layout.v2v.stop == layout.size
    assert layout.shared_vision(0).stop == layout.sender(1).start


@pytest.mark.parametrize(
    "call, pattern",
    [
        (lambda layout: layout.sensor_index(7, 0), "feature"),
        (lambda layout: layout.sensor_index(0, 6), "slot"),
        (lambda layout: layout.sender(3), "sender"),
        (lambda layout: layout.sender_index(0, 11), "feature"),
        (lambda layout: layout.shared_index(0, 0, -1), "slot"),
        (lambda layout: layout.decode(np.zeros((2, 214))), r"\(\.\.\., 215\)"),
        (lambda layout: layout.decode(np.float32(0.0)), r"\(\.\.\., 215\)"),
    ],
)
def test_layout_rejects_bad_indices_and_shapes(call, pattern):
    """Out-of-range indices and vectors of the wrong length raise ValueError naming what is wrong."""
    from cavshield.env.sensing.observation_layout import ObservationLayout

    with pytest.raises(ValueError, match=pattern):
        call(ObservationLayout())
    with pytest.raises(ValueError, match="config"):
        ObservationLayout(config=None)
