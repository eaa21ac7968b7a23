"""The highway-env adapter: Euler-to-exact mapping, road snapshot, per-step override, preset, premise monitor."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("highway_env")
import gymnasium  # noqa: E402
import highway_env  # noqa: E402, F401
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

from cavshield.env import highway_env_adapter as hw  # noqa: E402
from cavshield.env import highway_env_episodes as episodes  # noqa: E402

FAST = {"lanes_count": 3, "vehicles_count": 12, "simulation_frequency": 10, "policy_frequency": 1, "duration": 4}


def make(redraw=False, **config):
    env = gymnasium.make("highway-v0", config=dict(FAST, **config))
    return hw.shield_highway_env(env, redraw_unsafe_spawns=redraw)


def test_shifted_position_of_an_euler_vehicle_follows_the_exact_integrator():
    """p = x + v dt/2 of highway-env's Euler step obeys p' = p + v dt + a dt²/2 exactly (lane keeping)."""
    dt = 0.1
    rng = np.random.default_rng(0)
    vehicle = Vehicle(None, np.array([0.0, 0.0]), heading=0.0, speed=20.0)
    for _ in range(200):
        a = float(rng.uniform(-6.0, 3.0)) if vehicle.speed > 6.0 * dt else 1.0
        p, v = vehicle.position[0] + vehicle.speed * dt / 2, vehicle.speed
        vehicle.action = {"steering": 0.0, "acceleration": a}
        vehicle.step(dt)
        assert vehicle.position[0] + vehicle.speed * dt / 2 == pytest.approx(p + v * dt + a * dt * dt / 2, abs=1e-9)


def test_a_steering_ego_lags_the_exact_model():
    """With a heading and a steering angle the ego's shifted position never runs ahead of the exact model."""
    dt = 0.1
    rng = np.random.default_rng(1)
    vehicle = Vehicle(None, np.array([0.0, 0.0]), heading=0.0, speed=25.0)
    for _ in range(100):
        a, steer = float(rng.uniform(-6.0, 3.0)), float(rng.uniform(-0.3, 0.3))
        p, v = vehicle.position[0] + vehicle.speed * dt / 2, vehicle.speed
        vehicle.action = {"steering": steer, "acceleration": a}
        vehicle.step(dt)
        assert vehicle.position[0] + vehicle.speed * dt / 2 <= p + v * dt + a * dt * dt / 2 + 1e-9
        vehicle.heading = float(np.clip(vehicle.heading, -0.3, 0.3))


def test_preset_accounts_for_euler_and_matches_highway_vehicles():
    """ε = ρ = 1/f, b = 6 m/s² (IDMVehicle.ACC_MAX), D = 2 m + v_max dt/2 + b dt²/8, T_lc whole steps."""
    params = hw.highway_params(10.0)
    assert params.control_period == pytest.approx(0.1) and params.response_time == pytest.approx(0.1)
    assert params.brake_other == params.brake_ego == params.accel_other_max == 6.0
    assert params.min_headway == pytest.approx(2.0 + 40.0 * 0.1 / 2 + 6.0 * 0.01 / 8)  # 4.0075 m
    steps = params.lane_change_duration / params.control_period
    assert steps == pytest.approx(round(steps))
    with pytest.raises(ValueError, match="simulation_frequency"):
        hw.highway_params(0.0)


def test_snapshot_lanes_gaps_and_lane_changes():
    """Snapshot: lane ids, bumper gaps, both lanes occupied between lanes, speed along the lane v cos ψ."""
    env = make()
    env.reset(seed=3)
    road = env.unwrapped.road
    ego = env.unwrapped.controlled_vehicles[0]
    ego.position = np.array([100.0, 6.0])  # between lane 1 (y = 4) and lane 2 (y = 8)
    ego.lane_index = ego.target_lane_index = (ego.lane_index[0], ego.lane_index[1], 2)  # changing 1 -> 2
    ego.heading = 0.1
    ego.speed = 20.0
    others = [v for v in road.vehicles if v is not ego]
    others[0].position = np.array([130.0, 4.0])
    others[0].heading = 0.0
    for v in others[1:]:
        v.position = np.array([1000.0 + 20 * road.vehicles.index(v), 0.0])
    snap, vehicles = hw.traffic_state(road, [ego], env.params)
    state = snap.state
    assert vehicles[0] is ego and snap.controlled[0] and not snap.controlled[1:].any()
    assert (int(state.lane[0, 0]), int(state.target_lane[0, 0])) == (1, 2)  # occupies both lanes, leaves 1
    # Leader in lane 1, 30 m ahead centre to centre: gap 30 - 5 = 25 m, plus the Euler shift (v_l - v_e) dt / 2.
    v_leader = others[0].speed
    lane1 = snap.neighbours.leader_gap[0, 0, 1]
    assert lane1 == pytest.approx(25.0 + (v_leader - 20.0) * 0.1 / 2)
    assert snap.lane_speed[0] == pytest.approx(20.0 * math.cos(0.1))
    assert state.speed[0, 0] == pytest.approx(20.0)  # the ego keeps its full speed (conservative)


def test_shield_runs_at_every_simulation_step(monkeypatch):
    """One decision at 10 Hz / 1 Hz runs Φ 10 times (per simulation step, not once per decision)."""
    env = make()
    env.reset(seed=0)
    calls = []
    original = hw.HighwayShield.decide
    monkeypatch.setattr(hw.HighwayShield, "decide", lambda self: (calls.append(1), original(self))[1])
    env.step(1)
    assert len(calls) == 10
    assert env.shield.monitor.counts["steps"] == 10


def test_second_lane_change_mid_change_is_ignored():
    """LANE_LEFT while a change runs does not re-target two lanes away."""
    env = make()
    env.reset(seed=1)
    ego = env.unwrapped.controlled_vehicles[0]
    ego.target_lane_index = (ego.lane_index[0], ego.lane_index[1], 0)
    ego.lane_index = (ego.lane_index[0], ego.lane_index[1], 1)
    ego.act("LANE_LEFT")
    assert ego.proposed == hw._KL


def test_monitor_flags_a_leader_braking_harder_than_b_other():
    """A leader whose speed along the lane falls by more than b_other dt in a step is a premise violation."""
    env = make()
    env.reset(seed=0)
    road, ego = env.unwrapped.road, env.unwrapped.controlled_vehicles[0]
    leader = next(v for v in road.vehicles if v is not ego)
    leader.position = ego.position + np.array([40.0, 0.0])
    leader.heading = ego.heading
    env.shield.decide()
    leader.speed -= 2.0  # 20 m/s² for one 0.1 s step
    env.shield.decide()
    assert env.shield.monitor.counts["leader_decel"] >= 1


def test_redraw_of_spawns_outside_the_invariant():
    """Dense spawns start the ego outside the invariant on some seeds; redraw_unsafe_spawns re-draws them."""
    dense = dict(vehicles_density=2.5, vehicles_count=20)
    plain = make(**dense)
    outside = []
    for seed in range(12):
        plain.reset(seed=seed)
        outside.append(plain._spawn_outside())
    assert any(outside), "no dense seed started outside the invariant"
    seed = int(np.argmax(outside))
    redrawn = make(redraw=True, **dense)
    _, info = redrawn.reset(seed=seed)
    assert info["shield"]["redraws"] >= 1 and redrawn._spawn_outside() == 0


@pytest.mark.parametrize("policy", ["random", "aggressive"])
def test_shielded_episodes_have_no_at_fault_crash_and_no_unsafe_action(policy):
    """Two short highway-v0 episodes through the adapter: no crash with the controlled vehicle at fault."""
    for seed in (0, 1):
        result = episodes.run_highway_episode(policy, seed, shielded=True, config={"duration": 8})
        assert result["at_fault"] == 0 and result["unsafe"] == 0
        assert result["steps"] == result["decisions"] * 10 or result["crashed"]


def test_bad_input():
    """Unknown policy, a road the adapter does not support, mismatched frequency: ValueError naming them."""
    with pytest.raises(ValueError, match="--policy"):
        episodes.run_highway_episode("mystery", 0, True)
    merge = gymnasium.make("merge-v0")
    merge.reset(seed=0)
    with pytest.raises(ValueError, match="road"):
        hw.traffic_state(merge.unwrapped.road, merge.unwrapped.controlled_vehicles, hw.highway_params(15))
    with pytest.raises(ValueError, match="control_period"):
        hw.shield_highway_env(gymnasium.make("highway-v0", config=FAST), params=hw.highway_params(15.0))


def test_readme_example_is_short_and_runs():
    """The README's highway-env example has <= 10 lines of code and runs as written."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    block = text.split("<!-- example:highway-env -->")[1].split("<!-- /example:highway-env -->")[0]
    code = block.split("```python")[1].split("```")[0]
    lines = [line for line in code.splitlines() if line.strip()]
    assert len(lines) <= 10
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)  # noqa: S102
    assert scope["info"]["shield"]["steps"] == 100 and scope["info"]["shield"]["unsafe"] == 0


def test_evaluation_cache_resumes_and_reuses_episodes(tmp_path, monkeypatch):
    """With ``cache``, each finished episode is kept: a rerun runs nothing and returns the same sums; a longer
    run runs only the missing episodes; a torn cache file is run again."""
    short = {"duration": 2}
    first = episodes.evaluate_highway("aggressive", 2, seed=5, config=short, cache=tmp_path)
    assert len(list(tmp_path.glob("*.json"))) == 4  # 2 seeds, shielded and unshielded
    calls = []
    real = episodes.run_highway_episode

    def counted(*job):
        calls.append(job[1:3])
        return real(*job)

    monkeypatch.setattr(episodes, "run_highway_episode", counted)
    assert episodes.evaluate_highway("aggressive", 2, seed=5, config=short, cache=tmp_path) == first
    assert calls == []
    longer = episodes.evaluate_highway("aggressive", 3, seed=5, config=short, cache=tmp_path)
    assert sorted(calls) == [(7, False), (7, True)]
    assert longer["shielded"]["episodes"] == 3
    key = episodes.episode_key("aggressive", 5, True, short)
    (tmp_path / f"{key}.json").write_text("{torn")
    calls.clear()
    episodes.evaluate_highway("aggressive", 1, seed=5, config=short, cache=tmp_path)
    assert calls == [(5, True)]
    assert episodes.episode_key("aggressive", 5, True, short) != episodes.episode_key("aggressive", 5, True, None)
