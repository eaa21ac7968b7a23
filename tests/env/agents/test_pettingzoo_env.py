"""PettingZoo boundary: the official parallel API and seed tests, spaces, agents, seeding."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from cavshield.env.agents.pettingzoo_env import ENV_NAME, CavHighwayEnv, parallel_env
from cavshield.env.scenarios.freeway import FreewayConfig

TINY = dict(freeway=FreewayConfig(n_vehicles=8, cav_ratio=0.5, density=0.3), episode_steps=6)


@pytest.mark.parametrize("shielded", [True, False])
def test_parallel_api(shielded):
    """PettingZoo's parallel_api_test passes (shielded and unshielded cores)."""
    env = parallel_env(shielded=shielded, **TINY)
    parallel_api_test(env, num_cycles=20)


def test_parallel_seed():
    """PettingZoo's parallel_seed_test passes: same seed, same trajectory."""
    parallel_seed_test(lambda: parallel_env(shielded=False, **TINY), num_cycles=10)


def test_agents_spaces_and_episode_end():
    """Agents cav_0..cav_3, cached spaces, observations in the space, all agents leave at truncation."""
    env = CavHighwayEnv(shielded=False, **TINY)
    assert env.metadata["name"] == ENV_NAME == "cavshield_highway_v0"
    assert env.possible_agents == ["cav_0", "cav_1", "cav_2", "cav_3"]
    obs, infos = env.reset(seed=3)
    assert env.agents == env.possible_agents and env.agents is not env.possible_agents
    assert set(infos) == set(env.agents)
    space = env.observation_space("cav_0")
    assert space is env.observation_space("cav_0") and env.action_space("cav_1").n == 3
    assert all(space.contains(o) for o in obs.values())
    for _ in range(TINY["episode_steps"]):
        obs, rewards, terms, truncs, infos = env.step({a: 0 for a in env.agents})
        assert set(obs) == set(rewards) == set(infos) == set(env.possible_agents)
        assert len(set(rewards.values())) == 1  # one global reward
        assert all(space.contains(o) for o in obs.values())
    assert all(truncs.values()) and env.agents == []
    with pytest.raises(RuntimeError):
        env.step({})


def test_reset_seed_reproducible():
    """reset(seed=s) twice gives identical observations; another seed gives different ones."""
    env = parallel_env(shielded=False, **TINY)
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not all(np.array_equal(a[k], c[k]) for k in a)


def test_render_mode_rejected():
    """Asking for a render mode that does not exist is a clear error."""
    with pytest.raises(ValueError, match="render_mode"):
        CavHighwayEnv(render_mode="human", **TINY)


def test_shield_config_parameter_reaches_the_shield():
    """parallel_env(shield_config="realistic") runs its CAVs under b_other = 9 (a core keyword argument)."""
    env = parallel_env(freeway=FreewayConfig(n_vehicles=10, density=0.3), shield_config="realistic")
    env.reset(seed=1)
    assert env.core.shield_params.brake_other == 9.0 and env.core.hook.params.brake_other == 9.0
    env.step({agent: 0 for agent in env.agents})
