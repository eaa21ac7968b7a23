"""Small training configurations shared by the planner tests (seconds per run)."""

from __future__ import annotations

from cavshield.planner.train_maddpg import Args

#: The smallest training run of the learner tests on ``fake_env.SlowLeaderEnv``: 4 episodes of 10 steps over
#: 4 envs, a 16-unit network, windows of 6 steps (2 of burn-in), updates from step 5; tests override fields.
TINY = dict(
    episodes=4,
    steps=10,
    num_envs=4,
    hidden_size=16,
    batch_size=8,
    sequence_length=6,
    burn_in=2,
    learning_starts=5,
    progress=False,
    buffer_size=10_000,
)


def tiny_args(tmp_path, name: str = "run", **overrides) -> Args:
    """``Args`` of :data:`TINY` with ``out = tmp_path / name`` and ``overrides`` applied."""
    return Args(**{"out": str(tmp_path / name), **TINY, **overrides})
