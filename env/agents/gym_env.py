"""Single-agent gymnasium env ``cavshield/Freeway-v0``: one CAV learns, the other CAVs follow a fixed policy.

==================  ==========================================================================
Import              ``import cavshield.env; gymnasium.make("cavshield/Freeway-v0", others="idm-mobil")``
Agent               the CAV in slot 0 (the first in the shield's priority order)
Others              the other CAVs: ``"idm-mobil"`` (MOBIL lane changes), ``"keep-lane"``, ``"random"``
                    (seeded from the env's ``np_random``) or a callable ``others(core) -> int (C,)``
                    behaviour codes (slot 0's entry is ignored); HDVs drive IDM + MOBIL
Action space        ``Discrete(3)``: 0 KL, 1 CL, 2 CR, mapped by the shield (Φ) at every control step
Observation space   ``Box(-1, 1, (215,), float32)``, slot 0's row of :mod:`cavshield.env.sensing.observation`
Reward              global ``w v̄ + c̄`` of the decision period (Han et al., AAAI-23, Eq. 6)
Episode end         truncation after ``episode_steps`` decisions; termination on a collision when
                    ``terminate_on_collision``
Render modes        ``"rgb_array"``: the top-down view of :mod:`cavshield.env.render`
==================  ==========================================================================

One ``step`` is one decision period of :class:`cavshield.env.agents.batched.BatchedEnv` (batch size 1,
shielded by default): ``core_kwargs`` go to it unchanged. ``info`` holds the learning CAV's
``executed_action`` (ES = 3), ``shield_changed``, ``emergency`` and ``unsafe`` and the episode-level
``collision`` and ``cav_at_fault_collision``.

Seeding follows gymnasium: ``reset(seed=s)`` re-seeds both the core's generator and ``np_random``
(which only the ``"random"`` other-CAV policy uses); ``reset()`` continues them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.neighbours import find_neighbours
from cavshield.env.sensing.observation_layout import OBS_BOUND
from cavshield.env.vehicles.idm import IDMParams
from cavshield.env.vehicles.mobil import MOBILParams, mobil_decision
from cavshield.shield.actions import NUM_PROPOSABLE, Behaviour

ENV_ID = "cavshield/Freeway-v0"
#: Policies of the other CAVs, by name.
OTHER_POLICIES = ("idm-mobil", "keep-lane", "random")
_KL, _CL, _CR = int(Behaviour.KL), int(Behaviour.CL), int(Behaviour.CR)


def mobil_actions(core: BatchedEnv) -> np.ndarray:
    """Behaviour codes int64 ``(C,)`` of MOBIL (highway-env's parameters) for every CAV of episode 0."""
    state = core.state
    n_lanes = core.sim.n_lanes
    offset = mobil_decision(
        state,
        find_neighbours(state, n_lanes),
        np.arange(core.n_agents),
        n_lanes,
        state.desired_speed,
        IDMParams(),
        MOBILParams(),
    )[0]
    return np.where(offset < 0, _CL, np.where(offset > 0, _CR, _KL)).astype(np.int64)


class FreewayGymEnv(gymnasium.Env):
    """The freeway scenario for one learning CAV (module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        others: str | Callable[[BatchedEnv], np.ndarray] = "idm-mobil",
        render_mode: str | None = None,
        **core_kwargs: Any,
    ) -> None:
        """Build the env; ``core_kwargs`` go to :class:`cavshield.env.agents.batched.BatchedEnv` (batch size 1).

        Raises:
            ValueError: unknown ``others`` or ``render_mode``, a ``batch_size``, a scenario without CAVs,
                or a bad core argument.
        """
        if not callable(others) and others not in OTHER_POLICIES:
            raise ValueError(f"FreewayGymEnv.others must be one of {OTHER_POLICIES} or a callable, got {others!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"FreewayGymEnv.render_mode must be None or 'rgb_array', got {render_mode!r}")
        if "batch_size" in core_kwargs:
            raise ValueError("FreewayGymEnv: batch_size is fixed to 1")
        core_kwargs.setdefault("seed", None)
        self.core = BatchedEnv(batch_size=1, **core_kwargs)
        if self.core.n_agents < 1:
            raise ValueError("FreewayGymEnv: the scenario has no CAV to learn (raise freeway.cav_ratio)")
        self.others = others
        self.render_mode = render_mode
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(self.core.obs_size,), dtype=np.float32)
        self.action_space = spaces.Discrete(NUM_PROPOSABLE)

    def _other_actions(self) -> np.ndarray:
        c = self.core.n_agents
        if callable(self.others):
            actions = np.asarray(self.others(self.core), dtype=np.int64)
            if actions.shape != (c,) or actions.min() < 0 or actions.max() >= NUM_PROPOSABLE:
                raise ValueError(f"FreewayGymEnv.others must return {c} behaviour codes in {{0, 1, 2}}")
            return actions
        if self.others == "idm-mobil":
            return mobil_actions(self.core)
        if self.others == "random":
            return self.np_random.integers(0, NUM_PROPOSABLE, size=c).astype(np.int64)
        return np.full(c, _KL, dtype=np.int64)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; returns ``(observation, info)``."""
        super().reset(seed=seed)
        obs = self.core.reset(seed=seed)
        return obs.features[0, 0].copy(), {}

    def step(self, action: Any):
        """One decision period with the learning CAV proposing ``action``."""
        if not self.action_space.contains(action):
            raise ValueError(f"FreewayGymEnv.step: action must be in Discrete(3), got {action!r}")
        joint = self._other_actions()
        joint[0] = int(action)
        obs, reward, terminated, truncated, info = self.core.step(joint[None, :])
        done = bool(terminated[0] or truncated[0])
        features = info["final_obs"].features if done else obs.features
        out = {
            "executed_action": int(info["executed_action"][0, 0]),
            "shield_changed": bool(info["shield_changed"][0, 0]),
            "emergency": bool(info["emergency"][0, 0]),
            "unsafe": int(info["unsafe"][0, 0]),
            "collision": bool(info["collision"][0]),
            "cav_at_fault_collision": bool(info["cav_at_fault_collision"][0]),
        }
        return features[0, 0].copy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]), out

    def render(self):
        """The top-down view (``(H, W, 3)`` uint8) in ``"rgb_array"`` mode; None without a render mode."""
        if self.render_mode is None or self.core._state is None:
            return None
        return self.core.render(highlight=(0,))


def register_envs() -> None:
    """Register ``cavshield/Freeway-v0`` with gymnasium (idempotent)."""
    if ENV_ID not in gymnasium.envs.registry:
        gymnasium.register(id=ENV_ID, entry_point="cavshield.env.agents.gym_env:FreewayGymEnv")
