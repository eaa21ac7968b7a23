"""Cooperative car following: closed forms, bounds, V2V freshness, string stability, and safety under the shield."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.audit import audit_executed_actions
from cavshield.env.safety.proven_shield import ShieldedHook
from cavshield.env.sensing.v2v import V2VChannel, V2VConfig
from cavshield.env.simulator import SimConfig, step
from cavshield.env.vehicles.cooperative import (
    CooperativeParams,
    LeaderBroadcast,
    cooperative_acceleration,
    cruise_acceleration,
    desired_gap,
    following_acceleration,
    limit_acceleration,
)
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import safe_distance
from tests.env._states import make_state

P = CooperativeParams()
DT = 0.1
#: Cruise speed of the platoon tests. [m/s]
V_PLATOON = 25.0
#: Vehicles of the platoon tests: one leader and ten CAV followers.
N_PLATOON = 11


# ----- closed forms --------------------------------------------------------------------------------------
def test_desired_gap_anchor():
    """At equal speeds g* = D_s + v ρ + m0 + h v: 20 m/s, m0 = 1 m, h = 0.2 s -> 18.5 + 2 + 1 + 4 = 25.5 m."""
    assert desired_gap(20.0, 20.0, 0.2, P) == pytest.approx(25.5, abs=1e-12)


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_desired_gap_is_the_shield_distance_plus_margin(shape):
    """g* equals shield.safe_distance(v, v_l, 0, ρ) + m0 + h v over random speeds, any batch shape."""
    rng = np.random.default_rng(1)
    v, v_l, h = rng.uniform(0, 40, shape), rng.uniform(0, 40, shape), rng.uniform(0.05, 2.0, shape)
    expected = safe_distance(v, v_l, 0.0 * v, P.shield.response_time, P.shield) + P.comfort_margin + h * v
    np.testing.assert_allclose(desired_gap(v, v_l, h, P), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("cooperative", [True, False])
def test_steady_state_of_the_following_law_is_the_target_gap(cooperative):
    """At v = v_l, a_l = 0 the following law is 0 exactly at gap = g*, and grows with the gap at rate k_p."""
    v = np.linspace(0.0, 35.0, 36)
    h = P.time_gap_cacc if cooperative else P.time_gap_acc
    g_star = desired_gap(v, v, h, P)
    np.testing.assert_allclose(following_acceleration(g_star, v, v, 0.0, cooperative, P), 0.0, atol=1e-12)
    np.testing.assert_allclose(following_acceleration(g_star + 2.0, v, v, 0.0, cooperative, P), 2 * P.gain_gap)


def test_feedforward_only_with_a_fresh_message():
    """The leader's acceleration enters with weight k_ff in CACC mode and not at all in sensor-only mode."""
    g = desired_gap(20.0, 20.0, P.time_gap_cacc, P)
    assert following_acceleration(g, 20.0, 20.0, -2.0, True, P) == pytest.approx(-2.0 * P.gain_feedforward)
    g_acc = desired_gap(20.0, 20.0, P.time_gap_acc, P)
    assert following_acceleration(g_acc, 20.0, 20.0, -2.0, False, P) == pytest.approx(0.0, abs=1e-12)


def test_no_leader_means_no_following_constraint():
    """Without a leader (gap +inf) the following law is +inf: the free-road law decides."""
    assert following_acceleration(np.inf, 20.0, 0.0, 0.0, False, P) == np.inf
    assert cruise_acceleration(20.0, 25.0, P) == pytest.approx(P.gain_cruise * 5.0)


def test_limits_and_jerk():
    """Output in [-b_c, a_c] and within J dt of the previous acceleration clipped into that range."""
    rng = np.random.default_rng(2)
    raw, prev = rng.uniform(-20, 20, 1000), rng.uniform(-8, 8, 1000)
    out = limit_acceleration(raw, prev, DT, P)
    assert np.all(out >= -P.brake_limit) and np.all(out <= P.accel_limit)
    assert np.all(np.abs(out - np.clip(prev, -P.brake_limit, P.accel_limit)) <= P.jerk_limit * DT + 1e-12)
    # where the raw value is reachable within the limits it is passed through unchanged
    inside = (np.abs(raw - np.clip(prev, -P.brake_limit, P.accel_limit)) <= P.jerk_limit * DT) & (
        (raw >= -P.brake_limit) & (raw <= P.accel_limit)
    )
    np.testing.assert_array_equal(out[inside], raw[inside])


def test_params_validation():
    """Bad parameters raise ValueError naming the field; the sensor-only law must satisfy the ACC criterion."""
    for kwargs, match in (
        ({"gain_gap": 0.0}, "gain_gap"),
        ({"comfort_margin": -1.0}, "comfort_margin"),
        ({"jerk_limit": float("nan")}, "jerk_limit"),
        ({"accel_limit": 3.5}, "accel_limit"),
        ({"brake_limit": 4.0}, "brake_limit"),
        ({"time_gap_cacc": 2.0}, "time_gap_cacc"),
        ({"time_gap_acc": 0.3}, "string stable"),
    ):
        with pytest.raises(ValueError, match=match):
            CooperativeParams(**kwargs)
    with pytest.raises(ValueError, match="cav_controller"):
        SimConfig(cav_controller="cooperative")
    assert isinstance(SimConfig(cav_controller=P).cav_controller, CooperativeParams)


# ----- batched law on states, V2V freshness ----------------------------------------------------------------
def _pair(gap=30.0, speed=20.0, leader_speed=20.0, prev_accel=0.0, is_cav=(True, True)):
    """Follower slot 0 behind leader slot 1 in lane 0 of a 1000 m ring."""
    state = make_state([[0.0, gap + 5.0]], [[0, 0]], speed=[[speed, leader_speed]], is_cav=[list(is_cav)])
    state = dataclasses.replace(state, accel=np.array([[prev_accel, 0.0]]))
    return state, find_neighbours(state, 3)


def _broadcast(sender, accel, age):
    sender_arr = np.full((1, 2, 3), -1)
    sender_arr[0, 0, 0] = sender
    accel_arr = np.zeros((1, 2, 3))
    accel_arr[0, 0, 0] = accel
    age_arr = np.zeros((1, 2, 3))
    age_arr[0, 0, 0] = age
    return LeaderBroadcast(sender=sender_arr, accel=accel_arr, age=age_arr)


def test_fresh_message_gives_the_cacc_law():
    """With a fresh message of the leader the law is CACC (h_cacc + feed-forward), else sensor-only (h_acc)."""
    state, nb = _pair(gap=26.0, prev_accel=-0.5)
    v0 = np.full(state.shape, 30.0)
    coop = cooperative_acceleration(state, nb, v0, P, DT, _broadcast(1, -0.6, 0.1))[0, 0]
    raw = following_acceleration(26.0, 20.0, 20.0, -0.6, True, P)
    assert coop == pytest.approx(float(limit_acceleration(raw, -0.5, DT, P)))
    sensor = cooperative_acceleration(state, nb, v0, P, DT, None)[0, 0]
    raw_acc = following_acceleration(26.0, 20.0, 20.0, 0.0, False, P)
    assert sensor == pytest.approx(float(limit_acceleration(raw_acc, -0.5, DT, P)))
    assert coop != sensor


@pytest.mark.parametrize(
    "sender, age, is_cav",
    [
        (1, P.max_message_age + 0.1, (True, True)),  # stale
        (-1, 0.1, (True, True)),  # lost (nothing held)
        (0, 0.1, (True, True)),  # from another vehicle than the current leader
        (1, 0.1, (True, False)),  # the leader is not a CAV
    ],
)
def test_stale_or_foreign_messages_fall_back_to_sensor_only(sender, age, is_cav):
    """A stale, lost or foreign message, or an HDV leader, gives exactly the sensor-only law."""
    state, nb = _pair(gap=26.0, is_cav=is_cav)
    v0 = np.full(state.shape, 30.0)
    with_message = cooperative_acceleration(state, nb, v0, P, DT, _broadcast(sender, -2.0, age))
    np.testing.assert_array_equal(with_message, cooperative_acceleration(state, nb, v0, P, DT, None))


def test_lane_change_takes_the_minimum_over_both_lanes():
    """Mid-lane-change the follower obeys the tighter of the leaders in its source and target lanes."""
    state = make_state(
        [[0.0, 60.0, 30.0]], [[0, 0, 1]], target_lane=[[1, 0, 1]], lane_change_elapsed=[[0.5, 0, 0]], speed=20.0
    )
    nb = find_neighbours(state, 3)
    v0 = np.full(state.shape, 30.0)
    a = cooperative_acceleration(state, nb, v0, P, DT)[0, 0]
    tight = following_acceleration(nb.leader_gap[0, 0, 1], 20.0, 20.0, 0.0, False, P)
    assert a == pytest.approx(float(limit_acceleration(tight, 0.0, DT, P)))


def test_broadcast_from_channel_follows_v2v_latency_and_loss():
    """from_channel gives the leader's acceleration as broadcast one latency ago; total loss ages it out."""
    state, nb = _pair()
    channel = V2VChannel(V2VConfig(latency_steps=1), 1, 2)
    rng = np.random.default_rng(0)
    channel.step(state, nb, rng)
    assert (LeaderBroadcast.from_channel(channel, DT).sender == -1).all()  # nothing sent before the first step
    later = dataclasses.replace(state, accel=np.array([[0.0, -1.25]]))
    channel.step(later, nb, rng)
    got = LeaderBroadcast.from_channel(channel, DT)
    assert got.sender[0, 0, 0] == 1 and got.accel[0, 0, 0] == 0.0 and got.age[0, 0, 0] == pytest.approx(DT)
    channel.step(state, nb, rng)
    assert LeaderBroadcast.from_channel(channel, DT).accel[0, 0, 0] == -1.25  # sent at the previous step
    lossy = V2VChannel(V2VConfig(latency_steps=1, loss_prob=1.0, max_age_steps=3), 1, 2)
    for _ in range(5):
        lossy.step(state, nb, rng)
    assert (LeaderBroadcast.from_channel(lossy, DT).sender == -1).all()


# ----- string stability -------------------------------------------------------------------------------------
class _LeaderProfile:
    """Hook wrapper: slot 0 asks for the acceleration profile(t); the shield still checks everyone."""

    def __init__(self, inner, profile):
        self.inner, self.profile = inner, profile

    def __call__(self, state, neighbours, proposed, desired_accel):
        desired = np.array(desired_accel, dtype=float)
        desired[:, 0] = self.profile(float(state.time[0]))
        return self.inner(state, neighbours, proposed, desired)


def brake_and_recover(t: float) -> float:
    """Leader: -2 m/s² for 2 s (25 -> 21 m/s), hold 2 s, +1 m/s² for 4 s (back to 25), then cruise. [m/s^2]"""
    if 1.0 <= t < 3.0:
        return -2.0
    if 5.0 <= t < 9.0:
        return 1.0
    return 0.0


def platoon_run(
    params: CooperativeParams,
    feed_forward: bool,
    duration: float = 60.0,
    profile=brake_and_recover,
    n_vehicles: int = N_PLATOON,
    gap_offset: float = 0.0,
):
    """Speeds ``(T, 11)`` [m/s] of a 10-CAV platoon behind a braking leader on a one-lane ring, and the audits.

    The platoon starts at the law's steady state (gap g*(25 m/s) of the mode it will use, plus
    ``gap_offset``); the shield
    (ShieldedHook) clips every acceleration; feed-forward comes from a V2VChannel (latency 1 step).
    """
    h = params.time_gap_cacc if feed_forward else params.time_gap_acc
    gap = float(desired_gap(V_PLATOON, V_PLATOON, h, params))
    s = 2500.0 - np.arange(n_vehicles) * (gap + gap_offset + 5.0)
    state = make_state(
        s[None],
        np.zeros((1, n_vehicles), dtype=int),
        road_length=3000.0,
        speed=V_PLATOON,
        is_cav=True,
        desired_speed=30.0,
        readonly=False,
    )
    sim = SimConfig(n_lanes=1, cav_controller=params)
    shield = ShieldParams()
    hook = _LeaderProfile(ShieldedHook(shield, sim_config=sim, mpc=False), profile)
    channel = V2VChannel(V2VConfig(latency_steps=1), 1, n_vehicles)
    rng = np.random.default_rng(0)
    neighbours = find_neighbours(state, 1)
    channel.step(state, neighbours, rng)
    speeds, gaps, unsafe = [state.speed[0].copy()], [], 0
    proposed = np.zeros(state.shape, dtype=np.int64)
    for _ in range(int(round(duration / DT))):
        broadcast = LeaderBroadcast.from_channel(channel, DT) if feed_forward else None
        new, info = step(state, proposed, sim, rng, hook, neighbours=neighbours, broadcast=broadcast)
        unsafe += int(audit_executed_actions(state, info.neighbours, info.shield_output, shield).unsafe.sum())
        state, neighbours = new, info.neighbours_after
        channel.step(state, neighbours, rng)
        speeds.append(state.speed[0].copy())
        gaps.append(neighbours.leader_gap[0, :, 0].copy())
    if gap_offset:
        return np.array(speeds), np.array(gaps)
    return np.array(speeds), unsafe


@pytest.mark.parametrize("feed_forward", [True, False], ids=["cacc", "sensor-only"])
def test_closed_loop_settles_at_the_target_gap(feed_forward):
    """Behind a leader cruising at 25 m/s, a follower that starts 8 m too far back settles at g*(25, 25)."""
    speeds, gaps = platoon_run(P, feed_forward, duration=60.0, profile=lambda t: 0.0, n_vehicles=2, gap_offset=8.0)
    h = P.time_gap_cacc if feed_forward else P.time_gap_acc
    assert gaps[-1, 1] == pytest.approx(float(desired_gap(V_PLATOON, V_PLATOON, h, P)), abs=0.05)
    assert speeds[-1, 1] == pytest.approx(V_PLATOON, abs=0.01)


def amplification(speeds: np.ndarray) -> tuple[float, float]:
    """(last follower / first follower, last follower / leader) of the peak |v - 25 m/s|."""
    peak = np.abs(speeds - V_PLATOON).max(axis=0)
    return float(peak[-1] / peak[1]), float(peak[-1] / peak[0])


@pytest.mark.parametrize("feed_forward", [True, False], ids=["cacc", "sensor-only"])
def test_platoon_is_string_stable(feed_forward):
    """A 10-CAV platoon does not amplify the leader's brake-and-recover disturbance (last / first <= 1)."""
    speeds, unsafe = platoon_run(P, feed_forward)
    ratio, to_leader = amplification(speeds)
    mode = "CACC (V2V feed-forward)" if feed_forward else "sensor-only ACC"
    print(f"\n{mode}: peak speed deviation last/first follower = {ratio:.3f}, last/leader = {to_leader:.3f}")
    assert unsafe == 0
    assert ratio <= 1.0
    assert to_leader <= 1.0


def test_full_weight_feedforward_of_a_delayed_message_amplifies():
    """Negative control: k_ff = 1 on the 2-step-old broadcast acceleration amplifies down the platoon (> 1)."""
    speeds, _ = platoon_run(dataclasses.replace(P, gain_feedforward=1.0), feed_forward=True)
    ratio, _ = amplification(speeds)
    print(f"\nk_ff = 1 at h = {P.time_gap_cacc} s: last/first = {ratio:.3f}")
    assert ratio > 1.0


# ----- the full simulator with the shield ------------------------------------------------------------------
@pytest.mark.parametrize("density", [0.6, 0.9])
def test_freeway_with_the_shield_is_safe(density):
    """Freeway, CAV ratios 0.5 and 1, cooperative law + V2V + MOBIL proposals through the shield: the audit
    finds 0 unsafe actions, no CAV is at fault in a collision, and the minimum CAV headway stays >= D_s."""
    from cavshield.env.sweep import SweepConfig, run_sweep

    config = SweepConfig(
        cav_ratios=(0.5, 1.0), densities=(density,), controllers=("cooperative",), episodes=2, steps=300
    )
    result = run_sweep(config)
    for cell in result.cells:
        assert cell.per_episode["unsafe"].sum() == 0
        assert cell.per_episode["cav_at_fault_collision"].sum() == 0
        assert np.min(cell.per_episode["min_headway"]) >= ShieldParams().min_headway


def test_batched_env_feeds_the_channel_to_a_cooperative_controller(monkeypatch):
    """BatchedEnv with a cooperative cav_controller passes its V2V channel's broadcasts to every step, and the
    shielded run stays safe (audit: 0 unsafe actions)."""
    import cavshield.env.agents.batched as batched
    from cavshield.env.scenarios.freeway import FreewayConfig

    seen = []
    real_step = batched.simulator_step

    def spy(*args, **kwargs):
        seen.append(kwargs.get("broadcast"))
        return real_step(*args, **kwargs)

    monkeypatch.setattr(batched, "simulator_step", spy)
    env = batched.BatchedEnv(
        FreewayConfig(cav_ratio=1.0, density=0.9), SimConfig(cav_controller=P), batch_size=2, seed=3, episode_steps=5
    )
    env.reset()
    for _ in range(3):
        _, _, _, _, info = env.step(np.zeros((2, env.n_agents), dtype=np.int64))
        assert np.asarray(info["unsafe"]).sum() == 0
    assert all(isinstance(b, LeaderBroadcast) for b in seen)
    assert any((b.sender >= 0).any() for b in seen)  # messages did arrive
