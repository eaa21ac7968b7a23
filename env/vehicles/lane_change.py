"""Lane changes: a fixed-duration minimum-jerk lateral trajectory and the lane bookkeeping.

A lane change from lane ``l`` to lane ``l' = l ± 1`` lasts ``T`` seconds (``lane_change_duration``).
With ``τ = elapsed / T ∈ [0, 1]`` the lateral offset follows the quintic minimum-jerk profile (zero
lateral speed and acceleration at both ends; Flash & Hogan 1985)::

    d(τ) = w l + w (l' - l) (10 τ^3 - 15 τ^4 + 6 τ^5)

While it runs (``target_lane != lane``) the vehicle occupies both lanes (``cavshield.env.neighbours``). When
``elapsed`` reaches ``T`` the change completes: ``lane = target_lane``, ``elapsed = 0``, ``d = w l'``.
A running change is never aborted. Longitudinal motion is independent of the lateral one (the Frenet
model: the small heading angle of the manoeuvre is neglected in ``s``).
"""

from __future__ import annotations

import numpy as np

#: Slack on the completion test so that accumulating dt = 0.1 s twenty times completes a 2 s change. [s]
COMPLETION_SLACK = 1e-9


def minimum_jerk_fraction(tau: np.ndarray) -> np.ndarray:
    """Fraction 10 τ^3 - 15 τ^4 + 6 τ^5 of the lateral displacement done at normalised time τ (clipped to [0, 1]).

    >>> float(minimum_jerk_fraction(0.5)), float(minimum_jerk_fraction(1.0))
    (0.5, 1.0)
    """
    tau = np.clip(tau, 0.0, 1.0)
    return tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))


def minimum_jerk_rate(tau: np.ndarray) -> np.ndarray:
    """d/dτ of :func:`minimum_jerk_fraction`: 30 τ^2 (1 - τ)^2 (0 outside [0, 1])."""
    tau = np.asarray(tau, dtype=np.float64)
    inside = (tau >= 0) & (tau <= 1)
    return np.where(inside, 30.0 * tau * tau * (1 - tau) * (1 - tau), 0.0)


def advance_lane_change(
    lane: np.ndarray,
    target_lane: np.ndarray,
    elapsed: np.ndarray,
    start_offset: np.ndarray,
    dt: float,
    duration: float,
    lane_width: float,
):
    """Start new lane changes, advance running ones by ``dt`` and complete those that reach ``duration``.

    Args:
        lane: int ``(B, N)`` current (source) lane.
        target_lane: int ``(B, N)`` target lane (== lane when no change runs).
        elapsed: float ``(B, N)`` time since the running change started [s].
        start_offset: int ``(B, N)`` in {-1, 0, +1}: start a change now (only where none runs; the caller
            guarantees the target lane exists).
        dt: step [s]; duration: T [s]; lane_width: w [m].

    Returns:
        ``(lane, target_lane, elapsed, d, started, completed)``; ``d`` the lateral offset [m] at the end of
        the step, ``started``/``completed`` bool ``(B, N)``.
    """
    running = target_lane != lane
    started = (~running) & (start_offset != 0)
    target_lane = np.where(started, lane + start_offset, target_lane)
    changing = running | started
    elapsed = np.where(changing, elapsed + dt, 0.0)
    completed = changing & (elapsed >= duration - COMPLETION_SLACK)
    fraction = minimum_jerk_fraction(elapsed / duration)
    d = lane_width * (lane + (target_lane - lane) * fraction)
    lane = np.where(completed, target_lane, lane)
    elapsed = np.where(completed, 0.0, elapsed)
    d = np.where(completed, lane_width * lane, d)
    return lane, target_lane, elapsed, d, started, completed
