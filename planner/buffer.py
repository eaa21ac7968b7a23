"""Replay buffer of sequences for recurrent multi-agent actor-critic training.

Storage is time-major and preallocated (numpy): row ``t`` holds one decision step of every one of the
``E`` environments stepped as a batch, so each column is a contiguous trajectory of one environment.
A *transition* is one decision step of one environment (all its CAVs together); capacity is given in
transitions (paper: 10^6) and rounded down to whole rows (``rows = capacity // E``). ``np.zeros``
reserves the memory lazily, so an unfilled 10^6 buffer costs only the rows actually written.
Observations are stored as float16 (they are scaled to [-1, 1] by ``cavshield.env.sensing.observation``; float16 keeps
~3 significant digits, i.e. about 5 cm at a 100 m sensor range) and returned as float32: with
F = 215 features and 18 CAVs a transition then costs 7.7 kB instead of 15.5 kB.

Per row and environment it stores: observations ``features (C, F)`` and ``mask (C,)``, the
``proposed`` action (0..2, what the policy or the random exploration asked for), the ``executed`` action
(0..3 after the safe action mapping Φ; 3 = ES), ``changed`` (Φ replaced the proposal), the previous
executed action (the actor's history input; -1 at an episode's first step), ``start`` (first step of an
episode), the per-CAV training ``reward``, ``terminated`` (collision: no bootstrap), ``truncated`` (time limit: the step's
successor belongs to the next episode, so its TD target is masked out of the loss instead of being
bootstrapped from the wrong observation), and the per-CAV ``unsafe`` count the ground-truth audit gave.

Sampling (R2D2 / ``ppo_atari_lstm`` style, never a flat batch): a minibatch is ``K`` windows of
``length`` consecutive rows of one environment each; the recurrent state starts at zero at the window's
first row and is warmed up on the first ``burn_in`` rows without gradient; inside the window it is reset
wherever ``start`` is set, i.e. at episode boundaries. Windows never cross the write pointer of the ring.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

#: Fields stored per row, with dtype and per-environment trailing shape (filled in by ``__init__``).
_FIELDS = (
    "features",
    "mask",
    "proposed",
    "executed",
    "changed",
    "prev_action",
    "start",
    "reward",
    "terminated",
    "truncated",
    "unsafe",
)


@dataclasses.dataclass(frozen=True)
class SequenceBatch:
    """A minibatch of ``K`` windows of ``L`` steps, time-major.

    Fields: ``features`` float32 (L, K, C, F); ``mask``, ``changed`` bool (L, K, C); ``proposed``,
    ``executed``, ``prev_action`` int64 (L, K, C); ``start``, ``terminated``, ``truncated`` bool (L, K);
    ``reward`` float32 (L, K, C); ``unsafe`` int64 (L, K, C); ``env_index`` int64 (K,); ``rows`` int64
    (L, K) physical rows sampled.
    """

    features: np.ndarray
    mask: np.ndarray
    proposed: np.ndarray
    executed: np.ndarray
    changed: np.ndarray
    prev_action: np.ndarray
    start: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    unsafe: np.ndarray
    env_index: np.ndarray
    rows: np.ndarray


class SequenceReplayBuffer:
    """Ring buffer of per-environment trajectories, sampled as windows of consecutive steps."""

    def __init__(self, capacity: int, num_envs: int, num_agents: int, obs_size: int) -> None:
        if num_envs <= 0:
            raise ValueError(f"SequenceReplayBuffer.num_envs must be > 0, got {num_envs}")
        if capacity < num_envs:
            raise ValueError(f"SequenceReplayBuffer.capacity must be >= num_envs ({num_envs}), got {capacity}")
        if num_agents < 0:
            raise ValueError(f"SequenceReplayBuffer.num_agents must be >= 0, got {num_agents}")
        if obs_size <= 0:
            raise ValueError(f"SequenceReplayBuffer.obs_size must be > 0, got {obs_size}")
        self.num_envs, self.num_agents, self.obs_size = num_envs, num_agents, obs_size
        self.rows = capacity // num_envs
        e, c = num_envs, num_agents
        self._spec = {
            "features": (np.float16, (e, c, obs_size)),
            "mask": (np.bool_, (e, c)),
            "proposed": (np.int8, (e, c)),
            "executed": (np.int8, (e, c)),
            "changed": (np.bool_, (e, c)),
            "prev_action": (np.int8, (e, c)),
            "start": (np.bool_, (e,)),
            "reward": (np.float32, (e, c)),
            "terminated": (np.bool_, (e,)),
            "truncated": (np.bool_, (e,)),
            "unsafe": (np.int32, (e, c)),
        }
        self.data = {name: np.zeros((self.rows,) + shape, dtype=dtype) for name, (dtype, shape) in self._spec.items()}
        self.ptr = 0
        """Physical row the next ``add`` writes."""
        self.size = 0
        """Rows filled (≤ ``rows``)."""

    @property
    def transitions(self) -> int:
        """Number of stored transitions (rows × environments)."""
        return self.size * self.num_envs

    def add(self, **row: np.ndarray) -> None:
        """Append one decision step of every environment; every field of ``_FIELDS`` must be given."""
        missing = set(_FIELDS) - set(row)
        extra = set(row) - set(_FIELDS)
        if missing or extra:
            raise ValueError(f"SequenceReplayBuffer.add: missing fields {sorted(missing)}, unknown {sorted(extra)}")
        for name, value in row.items():
            dtype, shape = self._spec[name]
            value = np.asarray(value)
            if value.shape != shape:
                raise ValueError(f"SequenceReplayBuffer.add: {name} must have shape {shape}, got {value.shape}")
            self.data[name][self.ptr] = value
        self.ptr = (self.ptr + 1) % self.rows
        self.size = min(self.size + 1, self.rows)

    def can_sample(self, length: int) -> bool:
        """Enough consecutive rows for one window of ``length`` steps."""
        return self.size >= length

    def sample(self, batch_size: int, length: int, rng: np.random.Generator) -> SequenceBatch:
        """``batch_size`` windows of ``length`` consecutive steps, each from one environment.

        Window start offsets are uniform over the ``size - length + 1`` admissible starts (in logical,
        oldest-first order) and environments uniform over ``num_envs``.
        """
        if length <= 0 or batch_size <= 0:
            raise ValueError(f"sample: batch_size and length must be > 0, got {batch_size}, {length}")
        if not self.can_sample(length):
            raise ValueError(f"sample: {self.size} rows stored, a window needs {length}")
        oldest = (self.ptr - self.size) % self.rows
        offsets = rng.integers(0, self.size - length + 1, size=batch_size)
        envs = rng.integers(0, self.num_envs, size=batch_size)
        rows = (oldest + offsets[None, :] + np.arange(length)[:, None]) % self.rows  # (L, K)
        out = {}
        for name in _FIELDS:
            array = self.data[name][rows, envs[None, :]]
            if name in ("proposed", "executed", "prev_action", "unsafe"):
                array = array.astype(np.int64)
            elif name == "features":
                array = array.astype(np.float32)
            out[name] = array
        return SequenceBatch(env_index=envs, rows=rows, **out)

    # --- checkpointing -------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Filled rows in logical (oldest-first) order plus the sizes; small when the buffer is not full."""
        order = (self.ptr - self.size + np.arange(self.size)) % self.rows
        return {
            "shape": np.array([self.rows, self.num_envs, self.num_agents, self.obs_size], dtype=np.int64),
            "size": np.array(self.size, dtype=np.int64),
            **{name: self.data[name][order] for name in _FIELDS},
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore from :meth:`state_dict`; the buffer must have the same shape."""
        shape = tuple(int(x) for x in np.asarray(state["shape"]))
        mine = (self.rows, self.num_envs, self.num_agents, self.obs_size)
        if shape != mine:
            raise ValueError(f"replay buffer shape {shape} (rows, envs, agents, features) does not match {mine}")
        size = int(np.asarray(state["size"]))
        for name in _FIELDS:
            self.data[name][:size] = state[name]
        self.size = size
        self.ptr = size % self.rows


def add_rollout(
    buffer: SequenceReplayBuffer,
    env: Any,
    obs: Any,
    steps: int,
    propose: Callable[[Any, int, np.ndarray], np.ndarray],
    features_of: Callable[[Any, int], np.ndarray],
) -> Any:
    """Drive ``env`` from observation ``obs`` for ``steps`` decision steps and store each one in ``buffer``.

    Step ``t`` proposes ``propose(obs, t, start)`` (``start``: ``(E,)`` first step of the roll-out) and stores
    ``features_of(obs, t)``, the env's executed / changed / unsafe info, the previous executed actions (-1 at
    the first step) and the team reward repeated for every agent. Returns the observation after the last step.
    For fixtures and benchmarks; training stores its per-agent rewards itself (``train_maddpg``).
    """
    n_envs = len(obs.mask)
    prev, start = np.full((n_envs, env.n_agents), -1), np.ones(n_envs, dtype=bool)
    for t in range(steps):
        proposal = propose(obs, t, start)
        next_obs, reward, terminated, truncated, info = env.step(proposal)
        buffer.add(
            features=features_of(obs, t),
            mask=obs.mask,
            proposed=proposal,
            executed=info["executed_action"],
            changed=info["shield_changed"],
            prev_action=prev,
            start=start,
            reward=np.repeat(np.asarray(reward)[:, None], env.n_agents, axis=1),
            terminated=terminated,
            truncated=truncated,
            unsafe=info["unsafe"],
        )
        obs, prev, start = next_obs, info["executed_action"], np.zeros(n_envs, dtype=bool)
    return obs
