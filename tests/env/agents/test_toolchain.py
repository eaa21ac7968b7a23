"""The standard RL tool chain: pickling, supersuit vectorisation, the gymnasium env, the SB3 example."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cavshield.env  # noqa: F401  (registers cavshield/Freeway-v0)
from cavshield.env.agents.gym_env import ENV_ID, FreewayGymEnv
from cavshield.env.agents.pettingzoo_env import parallel_env
from cavshield.env.safety.proven_shield import ShieldedHook
from cavshield.env.scenarios.freeway import FreewayConfig

TINY = dict(freeway=FreewayConfig(n_vehicles=8, cav_ratio=0.5, density=0.3), episode_steps=5)
ROOT = Path(__file__).resolve().parents[3]


def test_shielded_hook_pickles_without_its_solver_and_rebuilds_it():
    """A ShieldedHook pickles (the OSQP solver is dropped) and builds a working verifier after unpickling."""
    hook = ShieldedHook()
    assert hook.lane_change_verifier is not None  # solver built in this process
    copy = pickle.loads(pickle.dumps(hook))
    assert copy._verifier is None and copy.mpc
    assert callable(copy.lane_change_verifier)
    assert ShieldedHook(mpc=False).lane_change_verifier is None


def test_pickled_shielded_env_continues_the_same_run():
    """An unpickled copy of a shielded PettingZoo env in mid-episode steps exactly like the original."""
    env = parallel_env(**TINY)
    env.reset(seed=4)
    env.step({a: 1 for a in env.agents})  # lane changes: the MPC solver exists now
    copy = pickle.loads(pickle.dumps(env))
    for actions in ({a: 2 for a in env.agents}, {a: 0 for a in env.agents}):
        a, b = env.step(actions), copy.step(actions)
        assert all(np.array_equal(a[0][k], b[0][k]) for k in a[0])
        assert a[1] == b[1] and a[4] == b[4]


def test_supersuit_vectorisation_across_processes():
    """supersuit's pettingzoo_env_to_vec_env_v1 + concat_vec_envs_v1 run the shielded env in 2 processes."""
    import supersuit as ss

    vec = ss.pettingzoo_env_to_vec_env_v1(parallel_env(**TINY))
    vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=2, base_class="gymnasium")
    try:
        obs, _ = vec.reset(seed=0)
        assert obs.shape == (2 * 4, 215) and vec.num_envs == 8
        for _ in range(6):  # past the episode end: supersuit resets the finished copies
            obs, reward, terminated, truncated, infos = vec.step(np.ones(vec.num_envs, dtype=np.int64))
        assert obs.shape == (8, 215) and np.all(np.isfinite(reward))
    finally:
        vec.close()


def test_registered_gymnasium_env_passes_check_env():
    """gymnasium.make("cavshield/Freeway-v0") works after import cavshield.env and passes check_env."""
    env = gymnasium.make(ENV_ID, render_mode="rgb_array", **TINY)
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


@pytest.mark.parametrize("others", ["idm-mobil", "keep-lane", "random"])
def test_gym_env_same_seed_same_run(others):
    """The same seed and actions give the same observations and rewards, for every other-CAV policy."""
    runs = []
    for _ in range(2):
        env = FreewayGymEnv(others=others, **TINY)
        obs, _ = env.reset(seed=9)
        trace = [obs]
        for t in range(4):
            obs, reward, *_ = env.step(t % 3)
            trace += [obs, np.array([reward])]
        runs.append(np.concatenate(trace))
    assert np.array_equal(runs[0], runs[1])


def test_gym_env_episode_end_and_bad_input():
    """Truncation after episode_steps; bad others / render_mode / action raise ValueError naming them."""
    env = FreewayGymEnv(others=lambda core: np.zeros(core.n_agents, dtype=np.int64), **TINY)
    env.reset(seed=0)
    for _ in range(TINY["episode_steps"]):
        obs, reward, terminated, truncated, info = env.step(0)
        assert set(info) >= {"executed_action", "shield_changed", "emergency", "unsafe", "collision"}
        assert info["unsafe"] == 0
    assert truncated and not terminated
    with pytest.raises(ValueError, match="others"):
        FreewayGymEnv(others="mystery")
    with pytest.raises(ValueError, match="render_mode"):
        FreewayGymEnv(render_mode="human")
    with pytest.raises(ValueError, match="action"):
        env.step(3)


def test_sb3_example_trains_through_the_shield():
    """examples/train_sb3.py (<= 40 lines) trains PPO for a few steps and reports no unsafe action."""
    example = ROOT / "examples" / "train_sb3.py"
    assert len(example.read_text().splitlines()) <= 40
    pytest.importorskip("stable_baselines3")
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    args = ["--timesteps", "16", "--vehicles", "8", "--episode-steps", "4", "--n-steps", "16"]
    result = subprocess.run([sys.executable, str(example), *args], capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0, result.stderr
    assert "unsafe actions executed: 0" in result.stdout
