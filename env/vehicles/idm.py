"""Intelligent Driver Model (IDM) car following, batched, with highway-env's parameters.

IDM: M. Treiber, A. Hennecke, D. Helbing, "Congested traffic states in empirical observations and
microscopic simulations", Phys. Rev. E 62, 1805 (2000). Acceleration of a follower at speed v behind a
leader at speed v_l, distance d, desired speed v0::

    a_IDM = a (1 - (v / v0)^δ - (d* / d)^2),     d* = d0 + v T + v (v - v_l) / (2 sqrt(a b))

Symbols → fields of :class:`IDMParams`: a → ``accel_comfort``, b → ``decel_comfort``, d0 →
``distance_wanted``, T → ``time_wanted``, δ → ``delta``. Without a leader the interaction term is 0
(free-road acceleration ``a (1 - (v / v0)^δ)``).

We reproduce highway-env's ``IDMVehicle.acceleration`` exactly (tested to 1e-6), which departs from the
textbook in two documented ways:

* ``d`` is the *centre-to-centre* distance along the lane and the jam distance includes a car length:
  ``DISTANCE_WANTED = 5 m + LENGTH = 10 m`` (so for 5 m cars the bumper-to-bumper jam gap is 5 m).
  :func:`centre_distance` converts our bumper-to-bumper headways. The simulator and MOBIL pass
  :func:`idm_distance` instead, ``d = gap + ℓ`` with highway-env's car length ℓ =
  :data:`REFERENCE_LENGTH` = 5 m: the same number for two 5 m cars, and a jam gap of ``d0 − ℓ = 5 m``
  behind a vehicle of any length (a 16 m truck, a 200 m closed stretch of a lane), where the centre
  distance would let the follower drive into a long leader.
* ``d*`` is not clamped at 0 (Treiber's paper uses ``max(0, v T + v Δv / (2 sqrt(ab)))``); set
  ``clamp_desired_gap=True`` for the textbook form. Divisions use highway-env's ``not_zero`` (|x| ≥
  0.01).

The raw IDM value is not clipped here; the simulator clips HDV accelerations to ``[-accel_limit,
accel_limit]`` (highway-env's ``ACC_MAX = 6``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.env.compiled import compile_kernel

#: highway-env's ``utils.not_zero`` threshold: values closer to 0 are replaced by ±0.01. []
NOT_ZERO_EPS = 1e-2


@dataclasses.dataclass(frozen=True)
class IDMParams:
    """IDM parameters; defaults are highway-env's ``IDMVehicle`` class constants (v1.10)."""

    accel_comfort: float = 3.0  # [m/s^2]
    """a: desired maximum acceleration (``COMFORT_ACC_MAX``)."""
    decel_comfort: float = 5.0  # [m/s^2]
    """b: desired (comfortable) deceleration, positive (``-COMFORT_ACC_MIN``)."""
    distance_wanted: float = 10.0  # [m]
    """d0: centre-to-centre jam distance (``DISTANCE_WANTED = 5 m + car length 5 m``)."""
    time_wanted: float = 1.5  # [s]
    """T: desired time gap (``TIME_WANTED``)."""
    delta: float = 4.0  # []
    """δ: exponent of the free-road term (``DELTA``)."""
    accel_limit: float = 6.0  # [m/s^2]
    """Physical bound: accelerations are clipped to ``[-accel_limit, accel_limit]`` (``ACC_MAX``)."""
    clamp_desired_gap: bool = False
    """Use ``d0 + max(0, v T + v Δv / (2 sqrt(ab)))`` (Treiber 2000) instead of highway-env's unclamped form."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            if field.name == "clamp_desired_gap":
                if not isinstance(self.clamp_desired_gap, bool):
                    raise ValueError(f"IDMParams.clamp_desired_gap must be a bool, got {self.clamp_desired_gap!r}")
                continue
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"IDMParams.{field.name} must be a finite number, got {value!r}")
        for name in ("accel_comfort", "decel_comfort", "delta", "accel_limit"):
            if getattr(self, name) <= 0:
                raise ValueError(f"IDMParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("distance_wanted", "time_wanted"):
            if getattr(self, name) < 0:
                raise ValueError(f"IDMParams.{name} must be >= 0, got {getattr(self, name)!r}")


def not_zero(x: np.ndarray, eps: float = NOT_ZERO_EPS) -> np.ndarray:
    """highway-env's ``utils.not_zero``: ``x`` if ``|x| > eps``, else ``eps`` with the sign of x (0 → +eps)."""
    return np.where(np.abs(x) > eps, x, np.where(x >= 0, eps, -eps))


#: IDM's reference vehicle length ℓ: highway-env's car length, folded into its DISTANCE_WANTED. [m]
REFERENCE_LENGTH = 5.0


def idm_distance(gap: np.ndarray) -> np.ndarray:
    """IDM distance d [m] = bumper-to-bumper ``gap`` [m] + ℓ (module docstring; highway-env's d for 5 m cars).

    >>> float(idm_distance(35.0))  # = centre distance of two 5 m cars 35 m apart
    40.0
    """
    return gap + REFERENCE_LENGTH


def centre_distance(gap: np.ndarray, length_follower: np.ndarray, length_leader: np.ndarray) -> np.ndarray:
    """Centre-to-centre distance [m] from a bumper-to-bumper ``gap`` [m] and the two lengths [m]."""
    return gap + (length_follower + length_leader) / 2


def desired_gap(speed: np.ndarray, leader_speed: np.ndarray, params: IDMParams) -> np.ndarray:
    """IDM desired distance d* [m] = d0 + v T + v (v - v_l) / (2 sqrt(a b)) (highway-env: unclamped).

    >>> float(desired_gap(20.0, 20.0, IDMParams()))  # equal speeds: d0 + v T = 10 + 30
    40.0
    """
    dynamic = speed * params.time_wanted + speed * (speed - leader_speed) / (
        2 * math.sqrt(params.accel_comfort * params.decel_comfort)
    )
    if params.clamp_desired_gap:
        dynamic = np.maximum(dynamic, 0.0)
    return params.distance_wanted + dynamic


def free_road_acceleration(speed: np.ndarray, desired_speed: np.ndarray, params: IDMParams) -> np.ndarray:
    """IDM free-road term a (1 - (max(v, 0) / |v0|)^δ) [m/s^2].

    >>> float(free_road_acceleration(0.0, 30.0, IDMParams()))  # standing start: a = 3
    3.0
    """
    ratio = np.maximum(speed, 0.0) / np.abs(not_zero(desired_speed))
    if params.delta == 4.0:
        squared = ratio * ratio
        power = squared * squared  # same value as ratio**4, faster than np.power
    else:
        power = np.power(ratio, params.delta)
    return params.accel_comfort * (1 - power)


def idm_acceleration(
    speed: np.ndarray, desired_speed: np.ndarray, distance: np.ndarray, leader_speed: np.ndarray, params: IDMParams
) -> np.ndarray:
    """IDM acceleration [m/s^2] (module docstring), unclipped, broadcasting over all arguments.

    Args:
        speed: follower speed v [m/s].
        desired_speed: desired speed v0 [m/s].
        distance: centre-to-centre distance d to the leader [m]; ``+inf`` when there is no leader.
        leader_speed: leader speed v_l [m/s] (ignored where ``distance`` is inf; pass any finite value).
        params: :class:`IDMParams`.

    Returns:
        a (1 - (v/v0)^δ - (d*/d)^2) [m/s^2].

    >>> p = IDMParams()
    >>> float(idm_acceleration(20.0, 20.0, np.inf, 0.0, p))  # at desired speed on a free road
    0.0
    >>> float(idm_acceleration(20.0, 40.0, 40.0, 20.0, p))  # d = d*: 3 (1 - 1/16) - 3
    -0.1875
    """
    acceleration = free_road_acceleration(speed, desired_speed, params)
    has_leader = np.isfinite(distance)
    leader_speed = np.where(has_leader, leader_speed, 0.0)
    ratio = desired_gap(speed, leader_speed, params) / not_zero(np.where(has_leader, distance, 1.0))
    return acceleration - np.where(has_leader, params.accel_comfort * ratio * ratio, 0.0)


# ----- scalar form for compiled kernels (numba), the same float expressions as idm_acceleration -------------
def _not_zero_scalar(x):
    """Scalar :func:`not_zero`."""
    if abs(x) > NOT_ZERO_EPS:
        return x
    return NOT_ZERO_EPS if x >= 0 else -NOT_ZERO_EPS


def _idm_scalar(v, v0, d, vl, a, b, d0, t_wanted, delta, clamp):
    """Scalar :func:`idm_acceleration` (d = inf: no leader); compiled, it is bit-identical to the numpy path."""
    ratio = max(v, 0.0) / abs(_not_zero_jit(v0))
    if delta == 4.0:
        squared = ratio * ratio
        power = squared * squared
    else:
        power = ratio**delta
    free = a * (1 - power)
    if not np.isfinite(d):
        return free - 0.0
    dynamic = v * t_wanted + v * (v - vl) / (2 * math.sqrt(a * b))
    if clamp:
        dynamic = max(dynamic, 0.0)
    r = (d0 + dynamic) / _not_zero_jit(d)
    return free - a * r * r


# Optional: used by the compiled kernels of cavshield.env.vehicles.mobil and cavshield.env.simulator (module level: cacheable).
_not_zero_jit = compile_kernel(_not_zero_scalar, nogil=False)
idm_scalar_jit = compile_kernel(_idm_scalar, nogil=False) if _not_zero_jit is not None else None
