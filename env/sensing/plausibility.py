"""Plausibility of a V2V message against the receiver's own sensors and vehicle kinematics.

With ``a_up`` / ``a_dn`` the largest acceleration / braking of any vehicle (:class:`PlausibilityBounds`) and
``τ`` the message's age [s], a vehicle that was at ``s`` with speed ``v`` is now within
``[s + D_brake(v, a_dn, τ), s + v τ + a_up τ² / 2]`` with speed within ``[v - a_dn τ, v + a_up τ]``
(:func:`plausible`; the checks are listed in :mod:`cavshield.env.sensing.authentication`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.env.sensing.sensors import SensorConfig
from cavshield.shield.params import ShieldParams
from cavshield.shield.reachability import braking_travel

#: Float tolerance of the plausibility comparisons of positions. [m]
POSITION_TOLERANCE = 1e-3
#: Float tolerance of the plausibility comparisons of speeds. [m/s]
SPEED_TOLERANCE = 1e-6


@dataclasses.dataclass(frozen=True)
class PlausibilityBounds:
    """Kinematic bounds of every vehicle for the plausibility checks (module docstring)."""

    accel_max: float = 6.0  # [m/s^2]
    """a_up: largest acceleration of any vehicle."""
    brake_max: float = 6.0  # [m/s^2]
    """a_dn: largest braking of any vehicle."""
    position_error: float = 0.0  # [m]
    """Error bound of the own sensor's distances (gap, arc offset)."""
    speed_error: float = 0.0  # [m/s]
    """Error bound of the own sensor's (relative) speeds."""
    sensor_range: float = 100.0  # [m]
    """Own detection range (centre-to-centre)."""
    lateral_max: float = 8.0  # [m]
    """Largest lateral offset of a neighbouring lane's leader (two lane widths: both may be changing lane)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"PlausibilityBounds.{f.name} must be a finite number >= 0, got {value!r}")
        if self.brake_max <= 0 or self.sensor_range <= 0:
            raise ValueError("PlausibilityBounds.brake_max and sensor_range must be > 0")

    @classmethod
    def from_shield(cls, params: ShieldParams, sensors: SensorConfig = SensorConfig()) -> PlausibilityBounds:
        """Bounds of the shield's model: a_up = max(a_max, a_other_max), a_dn = max(b_ego, b_other)."""
        return cls(
            accel_max=max(params.accel_max, params.accel_other_max),
            brake_max=max(params.brake_ego, params.brake_other),
            position_error=sensors.distance_error_bound,
            speed_error=sensors.speed_error_bound,
            sensor_range=sensors.sensor_range,
        )


def _reach(s: np.ndarray, v: np.ndarray, tau: np.ndarray, bounds: PlausibilityBounds):
    """Position interval ``[lo, hi]`` [m] and speed interval [m/s] after ``tau`` [s] (module docstring)."""
    tau = np.maximum(tau, 0.0)
    v = np.maximum(v, 0.0)
    lo = s + braking_travel(v, bounds.brake_max, tau)
    hi = s + v * tau + bounds.accel_max * tau * tau / 2
    return lo, hi, np.maximum(v - bounds.brake_max * tau, 0.0), v + bounds.accel_max * tau


def _signed_wrap(x: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """``x`` wrapped to ``[-ring/2, ring/2)``. [m]"""
    return np.mod(x + ring / 2, ring) - ring / 2


def plausible(
    bounds: PlausibilityBounds,
    receiver_s: np.ndarray,
    ring: np.ndarray,
    age: np.ndarray,
    msg_s: np.ndarray,
    msg_speed: np.ndarray,
    msg_accel: np.ndarray,
    detected: np.ndarray,
    detected_arc: np.ndarray,
    detected_speed: np.ndarray,
    prev_valid: np.ndarray,
    prev_dt: np.ndarray,
    prev_s: np.ndarray,
    prev_speed: np.ndarray,
) -> np.ndarray:
    """Plausibility of messages against own sensors and kinematics (module docstring); bool, broadcast shape.

    Args:
        bounds: :class:`PlausibilityBounds`.
        receiver_s: receiver's position now [m]; ring: road length [m].
        age: now - the message's timestamp [s].
        msg_s, msg_speed, msg_accel: the message's claim [m, m/s, m/s^2].
        detected: the own sensor detects a vehicle ahead in the slot's lane within range.
        detected_arc, detected_speed: its arc offset from the receiver (> 0 ahead) [m] and speed [m/s].
        prev_valid: a message of the same sender was accepted before; prev_dt: time since its
            timestamp to this one's [s]; prev_s, prev_speed: its claim [m, m/s].
    """
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.isfinite(msg_s) & np.isfinite(msg_speed) & np.isfinite(msg_accel)
        ok = finite & (msg_speed >= 0) & (msg_accel >= -bounds.brake_max - SPEED_TOLERANCE)
        ok &= msg_accel <= bounds.accel_max + SPEED_TOLERANCE
        s0 = np.where(finite, msg_s, 0.0)
        v0 = np.where(finite, msg_speed, 0.0)
        offset = _signed_wrap(s0 - receiver_s, ring)
        lo, hi, v_lo, v_hi = _reach(offset, v0, age, bounds)
        pos_tol = bounds.position_error + POSITION_TOLERANCE
        spd_tol = bounds.speed_error + SPEED_TOLERANCE
        seen = (detected_arc >= lo - pos_tol) & (detected_arc <= hi + pos_tol)
        seen &= (detected_speed >= v_lo - spd_tol) & (detected_speed <= v_hi + spd_tol)
        # Not detected: the claimed vehicle must be able to lie out of range (Euclidean, lateral offset counted).
        unseen = np.hypot(np.maximum(hi, 0.0), bounds.lateral_max) + pos_tol >= bounds.sensor_range
        ok &= np.where(detected, seen, unseen)
        p_lo, p_hi, pv_lo, pv_hi = _reach(np.zeros_like(offset), np.where(prev_valid, prev_speed, 0.0), prev_dt, bounds)
        moved = _signed_wrap(s0 - np.where(prev_valid, prev_s, 0.0), ring)
        chain = (moved >= p_lo - POSITION_TOLERANCE) & (moved <= p_hi + POSITION_TOLERANCE)
        chain &= (v0 >= pv_lo - SPEED_TOLERANCE) & (v0 <= pv_hi + SPEED_TOLERANCE)
        ok &= ~prev_valid | chain
    return ok
