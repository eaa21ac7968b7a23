"""Longitudinal vehicle model: the exact constant-acceleration double integrator, speed in [0, v_max].

Forward dynamics over one control period ``dt`` with the acceleration ``a`` held constant (the model the
shield's proofs assume)::

    v(t) = clip(v0 + a t, 0, v_max),     0 <= t <= dt
    s(dt) = s0 + ∫_0^dt v(t) dt           (exact, piecewise: the clamp may engage inside the step)
    v(dt) = clip(v0 + a dt, 0, v_max)

* Braking (a < 0): if the vehicle would stop inside the step (t_stop = v0 / |a| < dt) it covers
  v0^2 / (2 |a|) and stands still for the rest of the step; speed never becomes negative.
* Accelerating (a > 0): if it reaches the speed limit at t_lim = (v_max - v0) / a < dt it covers
  v0 t_lim + a t_lim^2 / 2 + v_max (dt - t_lim). The limit only stops acceleration; it never brakes
  (a vehicle already above ``v_max`` keeps its speed under a > 0).

The ring position is wrapped into ``[0, road_length)``.
"""

from __future__ import annotations

import numpy as np


def advance_longitudinal(
    s: np.ndarray, speed: np.ndarray, accel: np.ndarray, dt: float, speed_limit: float, road_length: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact double-integrator step (module docstring); returns ``(s_new [m], speed_new [m/s])``.

    Args:
        s: position on the ring [m], ``(B, N)``.
        speed: speed >= 0 [m/s].
        accel: acceleration held for the step [m/s^2].
        dt: step length > 0 [s].
        speed_limit: v_max > 0 [m/s] (``np.inf`` for none).
        road_length: ring length [m], ``(B,)``.

    >>> s, v = advance_longitudinal(np.array([[0.0]]), np.array([[20.0]]), np.array([[0.0]]), 2.0,
    ...                             np.inf, np.array([1000.0]))
    >>> float(s[0, 0]), float(v[0, 0])  # 20 m/s for 2 s -> 40 m
    (40.0, 20.0)
    """
    distance, speed_new = step_distance(speed, accel, dt, speed_limit)
    s_new = np.mod(s + distance, road_length[:, None])
    # np.mod can return road_length itself for tiny negative round-off; fold it back.
    s_new = np.where(s_new >= road_length[:, None], s_new - road_length[:, None], s_new)
    return s_new, speed_new


def step_distance(speed: np.ndarray, accel: np.ndarray, dt: float, speed_limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Distance covered [m] and final speed [m/s] of the clamped double integrator over ``dt`` [s].

    >>> d, v = step_distance(np.array(10.0), np.array(-6.0), 2.0, np.inf)  # stops after 10/6 s
    >>> round(float(d), 4), float(v)  # 10^2 / (2 * 6)
    (8.3333, 0.0)
    """
    speed = np.asarray(speed, dtype=np.float64)
    accel = np.asarray(accel, dtype=np.float64)
    free_speed = speed + accel * dt
    free_distance = dt * (speed + free_speed) / 2
    # Braking to a standstill inside the step.
    stops = free_speed < 0
    stop_distance = speed * speed / (2 * np.where(stops, -accel, 1.0))
    # Reaching the speed limit inside the step (only when accelerating from below it).
    accelerating = accel > 0
    capped = accelerating & (free_speed > speed_limit)
    below = speed < speed_limit
    t_lim = np.where(capped & below, (speed_limit - speed) / np.where(accelerating, accel, 1.0), 0.0)
    cap_speed = np.where(below, speed_limit, speed)  # above the limit: hold the current speed
    cap_distance = speed * t_lim + accel * t_lim * t_lim / 2 + cap_speed * (dt - t_lim)
    distance = np.where(stops, stop_distance, np.where(capped, cap_distance, free_distance))
    speed_new = np.where(stops, 0.0, np.where(capped, cap_speed, free_speed))
    return distance, speed_new
