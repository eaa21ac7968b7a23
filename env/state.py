"""Batched simulator state: a frozen dataclass of ``(batch, vehicles)`` arrays (waymax style).

Shapes: ``B`` independent episodes, ``N`` vehicle slots each. Absent vehicles are ``valid == False``.
Frame: road-aligned (Frenet) on a ring road of length ``road_length``: ``s`` is the arc position of
the vehicle's *centre*, ``d`` the lateral offset of its centre; lane ``k`` is centred at ``d = k * w``
(``w = 4 m``), lane 0 leftmost. During a lane change a vehicle occupies both ``lane`` (source) and
``target_lane``.

``frozen=True`` does not freeze the arrays: the step functions never write in place, they return
``dataclasses.replace(state, ...)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Lane width. [m]
LANE_WIDTH = 4.0
#: Default vehicle footprint (``docs/design.md``). [m]
VEHICLE_LENGTH = 5.0
VEHICLE_WIDTH = 2.0


@dataclasses.dataclass(frozen=True)
class TrafficState:
    """State of ``B`` ring-road episodes with ``N`` vehicle slots each.

    Fields (all ``(B, N)`` unless noted):
        s: float64, arc position of the vehicle centre in ``[0, road_length)``. [m]
        d: float64, lateral offset of the vehicle centre. [m]
        speed: float64, longitudinal speed, ``>= 0``. [m/s]
        accel: float64, longitudinal acceleration applied during the last control period. [m/s^2]
        lane: int64, current lane (the source lane while a lane change runs).
        target_lane: int64, lane being changed to; equals ``lane`` when no lane change runs.
        lane_change_elapsed: float64, time since the running lane change started, 0 if none. [s]
        length: float64, footprint length. [m]
        width: float64, footprint width. [m]
        desired_speed: float64, desired (free-road) speed of the car-following model. [m/s]
        behaviour: int64, behaviour action being executed (``cavshield.shield.actions.Behaviour`` codes).
        is_cav: bool, connected autonomous vehicle (else human-driven, IDM + MOBIL).
        valid: bool, the slot holds a vehicle.
        road_length: float64 ``(B,)``, ring length. [m]
        time: float64 ``(B,)``, simulated time since reset. [s]
        is_obstacle: bool, a stationary obstacle (a stalled vehicle, debris, or the closed stretch of a
            lane closure, :mod:`cavshield.env.scenarios.obstacles`): never moves, never changes lane, is
            never a CAV. It is an ordinary slot for the neighbour table, so it is the forward neighbour
            of everyone behind it in its lane (IDM, MOBIL and the shield see a leader at speed 0).
            Optional in the constructor (None: no obstacle, all False).
    """

    s: np.ndarray
    d: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    lane: np.ndarray
    target_lane: np.ndarray
    lane_change_elapsed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    desired_speed: np.ndarray
    behaviour: np.ndarray
    is_cav: np.ndarray
    valid: np.ndarray
    road_length: np.ndarray
    time: np.ndarray
    is_obstacle: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.is_obstacle is None:  # frozen: set once, here (states without obstacles need not name it)
            object.__setattr__(self, "is_obstacle", np.zeros(np.shape(self.s), dtype=bool))

    @property
    def shape(self) -> tuple[int, int]:
        """``(B, N)``."""
        return self.s.shape  # type: ignore[return-value]

    @property
    def changing_lane(self) -> np.ndarray:
        """bool ``(B, N)``: a lane change is running (the vehicle occupies two lanes)."""
        return self.target_lane != self.lane

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field whose shape, dtype or values are wrong."""
        batch_vehicle = self.s.shape
        if len(batch_vehicle) != 2:
            raise ValueError(f"TrafficState.s must have shape (B, N), got {self.s.shape}")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            expected = batch_vehicle[:1] if field.name in ("road_length", "time") else batch_vehicle
            if not isinstance(value, np.ndarray) or value.shape != expected:
                shape = getattr(value, "shape", None)
                raise ValueError(f"TrafficState.{field.name} must have shape {expected}, got {shape}")
            if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
                raise ValueError(f"TrafficState.{field.name} holds non-finite values")
        if np.any(self.speed[self.valid] < 0):
            raise ValueError("TrafficState.speed must be >= 0 for valid vehicles")
        if np.any(self.road_length <= 0):
            raise ValueError("TrafficState.road_length must be > 0")
        if self.is_obstacle.dtype != np.bool_:
            raise ValueError(f"TrafficState.is_obstacle must be bool, got dtype {self.is_obstacle.dtype}")
        obstacle = self.is_obstacle & self.valid
        if np.any(obstacle & self.is_cav):
            raise ValueError("TrafficState.is_obstacle: an obstacle cannot be a CAV")
        if np.any(self.speed[obstacle] != 0) or np.any(self.target_lane[obstacle] != self.lane[obstacle]):
            raise ValueError("TrafficState.is_obstacle: obstacles must stand still (speed 0) and keep their lane")
