"""Shared vision in the batched environment and ``cavshield evaluate --v2v / --compare-v2v``."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.scenarios import registry
from cavshield.planner.baselines import build_baseline
from cavshield.planner.evaluate import EvalConfig, compare_v2v


def _obstacle_env(shared_vision: str | None) -> BatchedEnv:
    config = registry.make_config("obstacle-corner", cav_ratio=1.0)
    return BatchedEnv(config, batch_size=2, seed=3, shared_vision=shared_vision, episode_steps=20)


def test_shared_vision_is_validated():
    """A bad value, a road without curves and an unshielded environment are refused, naming the field."""
    with pytest.raises(ValueError, match="shared_vision must be"):
        _obstacle_env("maybe")
    with pytest.raises(ValueError, match="needs a road with curves"):
        BatchedEnv(registry.make_config("freeway"), shared_vision="on")
    with pytest.raises(ValueError, match="needs shielded=True"):
        BatchedEnv(registry.make_config("obstacle-corner"), shared_vision="on", shielded=False)
    with pytest.raises(ValueError, match="EvalConfig.v2v"):
        EvalConfig(v2v="yes")


def test_sharing_makes_the_cavs_know_more_and_the_rule_policy_merge_earlier():
    """Same seeds, all CAVs: with sharing every CAV knows of the stalled car within a few steps, without it only the
    few that see it; the forced-merge rule policy acts on that knowledge (it merges from farther upstream) and the
    shield keeps every executed action safe in both runs."""
    knowledge, merge_distance = {}, {}
    for mode in ("off", "on"):
        env = _obstacle_env(mode)
        policy = build_baseline("keep-lane", env.n_agents, env.sim.n_lanes, 20, 1.0)
        obs = env.reset(seed=5)
        policy.reset(env.batch_size)
        start = np.ones(env.batch_size, dtype=bool)
        unsafe, distances = 0, []
        obstacle = np.flatnonzero(env.state.is_obstacle[0])[0]
        for _ in range(8):
            actions = policy.act(env, obs, start)
            state = env.state
            ahead = np.mod(state.s[:, obstacle, None] - state.s[:, : env.n_agents], state.road_length[:, None])
            distances += ahead[actions != 0].tolist()
            obs, _, _, _, info = env.step(actions)
            start = np.zeros(env.batch_size, dtype=bool)
            unsafe += int(info["unsafe"].sum())
        assert unsafe == 0 and not info["cav_at_fault_collision"].any()
        knowledge[mode] = env.visibility.known[..., obstacle].mean()
        merge_distance[mode] = max(distances) if distances else 0.0
    assert knowledge["on"] == 1.0 and knowledge["off"] < 0.5
    assert merge_distance["on"] > 2 * merge_distance["off"]


def test_compare_v2v_pairs_the_two_runs():
    """compare_v2v evaluates off and on on the same scenarios and reports the paired relative gain."""
    result = compare_v2v(
        EvalConfig(policy="keep-lane", scenario="obstacle-corner", cav_ratio=1.0, episodes=2, steps=5, num_envs=2)
    )
    off, on = result["off"], result["on"]
    assert off["v2v"] == "off" and on["v2v"] == "on"
    gains = np.asarray(on["per_episode_velocity_mps"]) - np.asarray(off["per_episode_velocity_mps"])
    assert result["velocity_gain"] == pytest.approx(gains.mean() / off["average_velocity_mps"])
    assert off["unsafe_actions"] == on["unsafe_actions"] == 0


def test_evaluate_cli_compare_v2v_prints_the_table():
    """``cavshield evaluate --compare-v2v`` prints both columns; with --v2v it refuses (one run or two)."""
    base = [sys.executable, "-m", "cavshield.cli", "evaluate", "--policy", "keep-lane", "--scenario", "obstacle-corner"]
    small = ["--episodes", "1", "--steps", "3", "--num-envs", "1"]
    done = subprocess.run(base + small + ["--compare-v2v"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "shared vision off vs on" in done.stdout and "v̄ with sharing" in done.stdout
    bad = subprocess.run(base + small + ["--compare-v2v", "--v2v", "on"], capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "--compare-v2v" in bad.stderr


def test_share_vision_flag_zeroes_the_shared_vision_features():
    """``Args.share_vision = False`` (``train --no-share-vision``) builds the environment whose observation has the
    received shared vision zeroed (the "no shared features" ablation); the default keeps it."""
    from cavshield.env.sensing.observation import N_SENDERS
    from cavshield.env.sensing.observation_layout import ObservationLayout
    from cavshield.planner.environments import make_env, task_args

    layout = ObservationLayout()
    shared = np.zeros(layout.size, dtype=bool)
    for sender in range(N_SENDERS):
        shared[layout.shared_vision(sender)] = True
    nonzero = {}
    for share in (True, False):
        env = make_env(task_args({}, scenario="freeway", share_vision=share), batch_size=2, seed=1, shielded=True)
        obs = env.reset(seed=4)
        for _ in range(2):
            obs, *_ = env.step(np.zeros((2, env.n_agents), dtype=np.int64))
        assert env.layer.config.share_vision is share
        nonzero[share] = int(np.count_nonzero(obs.features[..., shared]))
    assert nonzero[True] > 0 and nonzero[False] == 0
