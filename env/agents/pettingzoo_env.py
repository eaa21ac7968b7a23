"""PettingZoo ``ParallelEnv`` ``cavshield_highway_v0``: one agent per CAV on a ring-road scenario (default freeway).

==================  ==========================================================================
Import              ``from cavshield.env.agents.pettingzoo_env import parallel_env``
Actions             Discrete
Parallel API        Yes
Manual control      No
Agents              ``agents = ["cav_0", ..., "cav_{C-1}"]``, ``C = round(cav_ratio * N)`` (default 15)
Agents count        C (constant; all agents leave together when the episode ends)
Action shape        ``()``, ``Discrete(3)``
Action values       0 KL (keep lane), 1 CL (change left), 2 CR (change right); mapped by the shield
Observation shape   ``(215,)`` float32 (layout: :mod:`cavshield.env.sensing.observation`)
Observation values  ``[-1, 1]``
Reward              global ``w v̄ + c̄`` of the decision period (Han et al., AAAI-23), same for all
Episode end         truncation after ``episode_steps`` decisions; termination on a collision when
                    ``terminate_on_collision``
==================  ==========================================================================

One ``step`` is one decision period (1 s = 10 control steps of 0.1 s); the shield runs at every
control step. The environment wraps the same core as :class:`cavshield.env.agents.batched.BatchedEnv` with batch size
1 (auto-reset disabled: when the episode ends every agent leaves, and the final observations are
returned). Agent dicts exist only at this boundary; inside, everything stays arrays. The scenario is
the core's: ``parallel_env(scenario="lane-drop")`` (any name of :mod:`cavshield.env.scenarios.registry`)
or ``parallel_env(freeway=LaneDropConfig(...))``.
Keyword arguments go to the core, e.g. ``parallel_env(shield_config="realistic")`` (a preset or a file of
``cavshield verify``'s format: the shield configuration the CAVs run under).

Seeding: ``reset(seed=s)`` re-creates the generator as ``np.random.default_rng(s)``; ``reset()``
without a seed continues the current generator. ``infos[agent]`` holds the agent's executed
behaviour (``executed_action``, ES = 3), ``shield_changed``, ``emergency`` and ``unsafe`` (count of
control steps with an action the exact predicate rejects), plus the episode-level ``collision``.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.sensing.observation_layout import OBS_BOUND
from cavshield.shield.actions import NUM_PROPOSABLE, Behaviour

ENV_NAME = "cavshield_highway_v0"


class CavHighwayEnv(ParallelEnv):
    """A registered scenario (``scenario=`` / ``freeway=``, default freeway) as a PettingZoo parallel environment."""

    metadata = {"name": ENV_NAME, "render_modes": ["rgb_array"], "is_parallelizable": True, "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **core_kwargs: Any) -> None:
        """Build the environment; ``core_kwargs`` go to :class:`cavshield.env.agents.batched.BatchedEnv` (batch size 1).

        Raises:
            ValueError: a render mode other than ``"rgb_array"`` is requested or a core argument is bad.
        """
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"CavHighwayEnv.render_mode must be None or 'rgb_array', got {render_mode!r}")
        if "batch_size" in core_kwargs:
            raise ValueError("CavHighwayEnv: batch_size is fixed to 1")
        core_kwargs.setdefault("seed", None)
        self.render_mode = render_mode
        self._core = BatchedEnv(batch_size=1, **core_kwargs)
        self.possible_agents = [f"cav_{i}" for i in range(self._core.n_agents)]
        self.agents: list[str] = []
        self._obs_size = self._core.obs_size

    @functools.cache
    def observation_space(self, agent: str) -> spaces.Box:
        """``Box(-1, 1, (215,), float32)`` for every agent."""
        return spaces.Box(low=-OBS_BOUND, high=OBS_BOUND, shape=(self._obs_size,), dtype=np.float32)

    @functools.cache
    def action_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(3)``: KL, CL, CR."""
        return spaces.Discrete(NUM_PROPOSABLE)

    @property
    def core(self) -> BatchedEnv:
        """The wrapped batch-1 :class:`cavshield.env.agents.batched.BatchedEnv` (ground-truth state, configs)."""
        return self._core

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; returns ``(observations, infos)`` for every agent."""
        obs = self._core.reset(seed=seed)
        self.agents = self.possible_agents[:]
        observations = {agent: obs.features[0, i] for i, agent in enumerate(self.agents)}
        infos = {agent: {} for agent in self.agents}
        return observations, infos

    def step(self, actions: dict[str, Any]):
        """Apply the agents' actions for one decision period (absent agents propose KL)."""
        if not self.agents:
            raise RuntimeError("CavHighwayEnv.step: the episode is over, call reset()")
        joint = np.full((1, len(self.possible_agents)), int(Behaviour.KL), dtype=np.int64)
        for i, agent in enumerate(self.possible_agents):
            if agent in actions and actions[agent] is not None:
                joint[0, i] = int(actions[agent])
        obs, reward, terminated, truncated, info = self._core.step(joint)
        done = bool(terminated[0] or truncated[0])
        features = info["final_obs"].features if done else obs.features
        agents = self.agents
        observations = {agent: features[0, i] for i, agent in enumerate(agents)}
        rewards = {agent: float(reward[0]) for agent in agents}
        terminations = {agent: bool(terminated[0]) for agent in agents}
        truncations = {agent: bool(truncated[0]) for agent in agents}
        collision = bool(info["collision"][0])
        infos = {
            agent: {
                "executed_action": int(info["executed_action"][0, i]),
                "shield_changed": bool(info["shield_changed"][0, i]),
                "emergency": bool(info["emergency"][0, i]),
                "unsafe": int(info["unsafe"][0, i]),
                "collision": collision,
            }
            for i, agent in enumerate(agents)
        }
        if done:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global state for centralised critics: all agents' observations concatenated, ``(C * 215,)``."""
        obs = self._core.layer.observe(self._core.state)
        return obs.features[0].reshape(-1)

    def render(self) -> np.ndarray | None:
        """Top-down view ``(H, W, 3)`` uint8 (:mod:`cavshield.env.render`) in ``"rgb_array"`` mode, else None."""
        return self._core.render() if self.render_mode == "rgb_array" and self._core._state is not None else None

    def close(self) -> None:
        """Nothing to release."""


def parallel_env(**kwargs: Any) -> CavHighwayEnv:
    """Factory in PettingZoo style: ``parallel_env(freeway=FreewayConfig(...), ...)`` or ``parallel_env(scenario="trucks")``."""
    return CavHighwayEnv(**kwargs)
