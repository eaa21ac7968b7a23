"""A two-lane "slow leader" decision task with the ``cavshield.env.agents.batched.BatchedEnv`` interface.

It is a test fixture for the learner, not a traffic simulator: no kinematics, just the decision problem
whose optimal behaviour is known. Each CAV drives in lane 0 (behind a slow leader, speed 10 m/s) or
lane 1 (free, 20 m/s). CR in lane 0 moves to lane 1, CL in lane 1 moves to lane 0 (one step, comfort 1);
CL in lane 0 and CR in lane 1 would leave the road: the fixture's "shield" (``shielded=True``) replaces
them by KL (``shield_changed``), without it they are unsafe actions that crash (``collision``,
``terminated``). Reward r = w·v̄ + c̄ with w = 0.1 over the valid CAVs, comfort 3 for KL, 1 for a change.

Optimal policy (γ = 0.9): lane 0 → CR, lane 1 → KL. Derivation: staying in lane 0 earns 0.1·10 + 3 = 4
per step; changing earns 0.1·20 + 1 = 3 once, then 0.1·20 + 3 = 5 per step, so changing loses 1 now and
gains 1 at every later step (worth Σ_{k≥1} 0.9^k = 9 > 1).
"""

from __future__ import annotations

import dataclasses

import numpy as np

SLOW, FAST = 10.0, 20.0  # [m/s]
WEIGHT = 0.1  # [1/(m/s)]


@dataclasses.dataclass(frozen=True)
class AgentObs:
    features: np.ndarray
    mask: np.ndarray


class SlowLeaderEnv:
    """Batched fixture env: ``C`` CAVs per environment, observation = [lane 0, lane 1, blocked, bias]."""

    obs_size = 4

    def __init__(
        self,
        batch_size: int,
        n_agents: int = 2,
        seed: int = 0,
        shielded: bool = True,
        episode_length: int = 1000,
        drop_agent: bool = True,
        collision_penalty: float = 0.0,
    ) -> None:
        self.collision_penalty = collision_penalty
        self.batch_size, self.n_agents, self.shielded = batch_size, n_agents, shielded
        self.episode_length = episode_length
        self.drop_agent = drop_agent
        self.rng = np.random.default_rng(seed)
        self.lane = np.zeros((batch_size, n_agents), dtype=np.int64)
        self.valid = np.ones((batch_size, n_agents), dtype=bool)
        self.t = np.zeros(batch_size, dtype=np.int64)

    def _reset_rows(self, rows: np.ndarray) -> None:
        n = int(rows.sum())
        self.lane[rows] = self.rng.integers(0, 2, size=(n, self.n_agents))
        valid = np.ones((n, self.n_agents), dtype=bool)
        if self.drop_agent and self.n_agents > 1:
            valid[:, -1] = self.rng.random(n) < 0.5  # the last slot is sometimes absent (mask test)
        self.valid[rows] = valid
        self.t[rows] = 0

    def _obs(self) -> AgentObs:
        f = np.zeros((self.batch_size, self.n_agents, self.obs_size), dtype=np.float32)
        f[..., 0] = self.lane == 0
        f[..., 1] = self.lane == 1
        f[..., 2] = self.lane == 0
        f[..., 3] = 1.0
        f[~self.valid] = 0.0
        return AgentObs(f, self.valid.copy())

    def reset(self, seed: int | None = None) -> AgentObs:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._reset_rows(np.ones(self.batch_size, dtype=bool))
        return self._obs()

    def step(self, actions: np.ndarray):
        actions = np.asarray(actions, dtype=np.int64)
        assert actions.shape == (self.batch_size, self.n_agents)
        off_road = ((actions == 1) & (self.lane == 0)) | ((actions == 2) & (self.lane == 1))
        off_road &= self.valid
        executed = actions.copy()
        changed = np.zeros_like(off_road)
        unsafe = np.zeros(actions.shape, dtype=np.int64)
        if self.shielded:
            executed[off_road] = 0
            changed = off_road
        else:
            unsafe[off_road] = 1
        collision = (unsafe > 0).any(axis=1)
        moves = (executed == 2) & (self.lane == 0) | (executed == 1) & (self.lane == 1)
        self.lane = np.where(moves, 1 - self.lane, self.lane)
        speed = np.where(self.lane == 1, FAST, SLOW)
        comfort = np.where(moves, 1.0, 3.0)
        n_valid = np.maximum(1, self.valid.sum(1))
        mean_speed = (speed * self.valid).sum(1) / n_valid
        mean_comfort = (comfort * self.valid).sum(1) / n_valid
        reward = (WEIGHT * mean_speed + mean_comfort - self.collision_penalty * collision).astype(np.float32)
        self.t += 1
        terminated = collision.copy()
        truncated = (self.t >= self.episode_length) & ~terminated
        info = {
            "executed_action": executed,
            "shield_changed": changed,
            "emergency": np.zeros(actions.shape, dtype=bool),
            "unsafe": unsafe,
            "collision": collision,
            "cav_at_fault_collision": collision.copy(),
            "mean_speed": mean_speed,
            "comfort": mean_comfort,
            "min_headway": np.full(self.batch_size, 50.0),
            "lane_changes": moves.astype(np.int64),
        }
        done = terminated | truncated
        info["final_obs"] = self._obs()
        if done.any():
            self._reset_rows(done)
        return self._obs(), reward, terminated, truncated, info


def factory(n_agents: int = 2, drop_agent: bool = True):
    """``env_factory`` for ``cavshield.planner.train_maddpg.main`` and ``cavshield.planner.evaluate.evaluate``."""

    def make(args, batch_size=None, seed=None, shielded=None):
        return SlowLeaderEnv(
            batch_size or args.num_envs,
            n_agents=n_agents,
            seed=args.seed if seed is None else seed,
            shielded=args.shielded if shielded is None else shielded,
            drop_agent=drop_agent,
            collision_penalty=args.collision_penalty,
        )

    return make
