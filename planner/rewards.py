"""Per-CAV training reward: the global reward mixed with each CAV's own speed, comfort and politeness term.

``r_i = (1 - λ) r + λ (w v_i + c_i + p G_i)`` (:func:`agent_rewards`), with ``G_i`` the speed the vehicles
behind CAV i gain or lose in one second (:func:`follower_speed_gains`, MOBIL's politeness term).
"""

from __future__ import annotations

import numpy as np


def agent_rewards(
    reward: np.ndarray,
    env,
    executed: np.ndarray,
    reward_mix: float,
    politeness: float = 0.0,
    politeness_range: float = 50.0,
) -> np.ndarray:
    """Per-CAV training reward ``(E, C)``: ``(1 - λ) r + λ (w v_i + c_i + p G_i)``.

    ``v_i`` is CAV i's speed and ``c_i`` its comfort (``cavshield.env.metrics.comfort`` of its executed action and
    last acceleration) at the end of the period, read from ``env.state``; ``w = env.reward_weight``;
    ``G_i`` is :func:`follower_speed_gains` within ``politeness_range`` (only computed when ``p > 0``).
    With λ = 0, or an environment without ``state``, every CAV gets the global reward ``r``. Rows that
    were auto-reset hold the new episode's state: those steps end an episode (truncated steps are
    masked out of the loss, terminated ones are not bootstrapped), so only collision steps are affected.
    """
    shared = np.repeat(np.asarray(reward, dtype=np.float32)[:, None], executed.shape[1], axis=1)
    state = getattr(env, "state", None)
    if reward_mix == 0.0 or state is None:
        return shared
    from cavshield.env.metrics import comfort

    c = executed.shape[1]
    own_speed = np.asarray(state.speed)[:, :c]
    own_comfort = comfort(executed, np.asarray(state.accel)[:, :c])
    local = env.reward_weight * own_speed + own_comfort
    if politeness > 0:
        local = local + politeness * follower_speed_gains(state, c, env.reward_weight, politeness_range)
    return ((1.0 - reward_mix) * shared + reward_mix * local).astype(np.float32)


def follower_speed_gains(state, n_agents: int, weight: float, distance: float) -> np.ndarray:
    """``(B, C)``: ``w · Σ_j a_j · 1 s`` over the valid vehicles j ≠ i, any lane, whose position lies within
    ``distance`` metres behind CAV slot i on the ring (0 < s_i - s_j <= distance, wrapped); ``a_j`` [m/s²]
    is j's current acceleration, so each term is the speed j gains (or, braking, loses) in one second,
    weighted like a speed in the reward. It is MOBIL's politeness term (Kesting et al. 2007: the
    acceleration changes of the new and the old follower) as a reward: a cut-in that makes the new follower
    brake costs the CAV that cuts in, leaving a lane to a faster follower that then accelerates pays.
    Accelerations, not speed deficits: a queue that a CAV has just overtaken is behind it and slow, but it
    does not brake because of it (a deficit-based term charged the overtaking CAV for that queue).
    ``weight`` w [s/m], ``distance`` [m].

    >>> from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
    >>> s = initial_state(FreewayConfig(n_vehicles=6, cav_ratio=0.5, density=0.3), 1, np.random.default_rng(0))
    >>> follower_speed_gains(s, 3, 0.5, 0.0).tolist()   # nobody within 0 m
    [[0.0, 0.0, 0.0]]
    """
    s = np.asarray(state.s, dtype=np.float64)
    length = np.asarray(state.road_length, dtype=np.float64).reshape(-1, 1, 1)
    behind = np.mod(s[:, :n_agents, None] - s[:, None, :], length)  # (B, C, N) ring distance of j behind i
    counted = (behind > 0) & (behind <= distance) & np.asarray(state.valid, dtype=bool)[:, None, :]
    gain = weight * np.asarray(state.accel, dtype=np.float64) * 1.0  # [s/m] × [m/s²] × 1 s
    return np.where(counted, gain[:, None, :], 0.0).sum(axis=-1)
