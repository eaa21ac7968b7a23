"""Interval (box) reachable sets in (s, v) of a neighbour, and the ego's lane occupancy.

A neighbour's state is known only up to a box: position ``s ∈ [s.lo, s.hi]`` and speed
``v ∈ [v.lo, v.hi]`` (perception error bounds), possibly ``age`` seconds old (V2V latency). Under any
acceleration in ``[-brake, accel]`` with the speed clamped at 0 (the simulator's exact double
integrator), the neighbour at time ``t`` lies in::

    s(t) ∈ [s.lo + braking_travel(v.lo, brake, t),  s.hi + v.hi t + accel t^2 / 2]
    v(t) ∈ [max(0, v.lo - brake t),                  v.hi + accel t]

    braking_travel(v, b, t) = v t - b t^2 / 2   if t < v / b   (still moving)
                            = v^2 / (2 b)       otherwise      (stopped)

The lower bounds are the braking-to-a-standstill trajectory from the lowest state (a trajectory that
brakes less can never be behind it: ``s'' >= -brake`` and ``v >= 0``), the upper bounds the
full-acceleration trajectory from the highest state (no speed cap: conservative). This is highway-env's
``IntervalVehicle`` idea (interval observer) for a double integrator with known input bounds.

Positions here are *gaps* (relative to the ego's position at the current time) whenever the caller
passes gaps: a box on a gap ``g = s_neighbour - s_ego`` propagates the same way for the neighbour's
part; the ego's own travel is known exactly and subtracted by the caller (``ego_travel``).

Every interval operation is one function with its rule in the docstring (highway-env's ``Interval``):
the numpy back-end only (boxes are data, not formulas; the proofs use the closed forms above).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class Box:
    """Closed interval ``[lo, hi]``, element-wise over arrays of any (equal, broadcastable) shape.

    ``lo = hi = +inf`` is the "no such vehicle" sentinel of a gap box (an absent leader is infinitely
    far). A box is *proper* where ``lo <= hi``.

    >>> b = Box(np.array([1.0]), np.array([2.0]))
    >>> box_sub(b, Box.point(np.array([0.5]))).lo
    array([0.5])
    """

    lo: Any
    """Lower bound (array or scalar), in the unit of the boxed quantity."""
    hi: Any
    """Upper bound, same shape and unit as ``lo``."""

    @staticmethod
    def point(x: Any) -> Box:
        """The degenerate box ``[x, x]``."""
        x = np.asarray(x, dtype=np.float64)
        return Box(x, x)

    @property
    def shape(self) -> tuple[int, ...]:
        """Broadcast shape of ``lo`` and ``hi``."""
        return np.broadcast_shapes(np.shape(self.lo), np.shape(self.hi))

    @property
    def width(self) -> Any:
        """``hi - lo``."""
        return np.asarray(self.hi) - np.asarray(self.lo)

    def __getitem__(self, index: Any) -> Box:
        """Index both bounds (e.g. pick one neighbour role ``box[..., role]``)."""
        return Box(np.asarray(self.lo)[index], np.asarray(self.hi)[index])


def box_add(a: Box, b: Box) -> Box:
    """Sum of two boxes: ``[a.lo + b.lo, a.hi + b.hi]``."""
    return Box(a.lo + b.lo, a.hi + b.hi)


def box_sub(a: Box, b: Box) -> Box:
    """Difference of two boxes: ``[a.lo - b.hi, a.hi - b.lo]``."""
    return Box(a.lo - b.hi, a.hi - b.lo)


def box_widen(a: Box, radius: Any) -> Box:
    """Widen by ``radius >= 0`` on both sides: ``[a.lo - r, a.hi + r]``."""
    return Box(a.lo - radius, a.hi + radius)


def box_clip_below(a: Box, floor: Any) -> Box:
    """Intersect with ``[floor, +inf)``: ``[max(a.lo, floor), max(a.hi, floor)]`` (e.g. speeds >= 0)."""
    return Box(np.maximum(a.lo, floor), np.maximum(a.hi, floor))


def box_hull(a: Box, b: Box) -> Box:
    """Smallest box containing both: ``[min(a.lo, b.lo), max(a.hi, b.hi)]``."""
    return Box(np.minimum(a.lo, b.lo), np.maximum(a.hi, b.hi))


def box_intersect(a: Box, b: Box) -> Box:
    """Intersection ``[max(a.lo, b.lo), min(a.hi, b.hi)]`` (improper, lo > hi, where they are disjoint)."""
    return Box(np.maximum(a.lo, b.lo), np.minimum(a.hi, b.hi))


def box_contains(a: Box, x: Any, tolerance: Any = 0.0) -> Any:
    """Whether ``a.lo - tolerance <= x <= a.hi + tolerance`` (boolean array)."""
    return (np.asarray(a.lo) - tolerance <= x) & (x <= np.asarray(a.hi) + tolerance)


def braking_travel(speed: Any, brake: float, t: Any) -> Any:
    """Distance [m] covered in ``t`` [s] from ``speed`` [m/s] braking at ``brake`` [m/s^2] > 0, stopping at 0.

    Equation: ``v t - b t^2 / 2`` while ``t < v / b``, else ``v^2 / (2 b)``.

    >>> float(braking_travel(12.0, 6.0, 1.0))  # 12 - 3 = 9 m, still moving at 6 m/s
    9.0
    >>> float(braking_travel(12.0, 6.0, 5.0))  # stopped after 2 s: 144 / 12 = 12 m
    12.0
    """
    speed = np.asarray(speed, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    stop_time = speed / brake
    moving = t < stop_time
    return np.where(moving, speed * t - brake * t * t / 2, speed * speed / (2 * brake))


def reachable_box(position: Box, speed: Box, t: Any, brake: float, accel: float) -> tuple[Box, Box]:
    """Reachable ``(position, speed)`` boxes after ``t >= 0`` seconds (rule: module docstring).

    Args:
        position: initial position (or gap) box. [m]
        speed: initial speed box, ``lo >= 0``. [m/s]
        t: elapsed time, broadcast against the boxes (e.g. ``t[:, None]`` for a horizon axis). [s]
        brake: hardest braking of the vehicle, > 0. [m/s^2]
        accel: largest acceleration of the vehicle, >= 0. [m/s^2]

    Returns:
        ``(position_box, speed_box)`` at time ``t``; absent-vehicle sentinels (+inf) stay +inf.

    >>> p, v = reachable_box(Box.point(0.0), Box.point(20.0), 1.0, brake=6.0, accel=3.0)
    >>> float(p.lo), float(p.hi), float(v.lo), float(v.hi)  # 20 - 3 = 17 m; 20 + 1.5 = 21.5 m
    (17.0, 21.5, 14.0, 23.0)
    """
    t = np.asarray(t, dtype=np.float64)
    v_lo = np.maximum(np.asarray(speed.lo, dtype=np.float64), 0.0)
    v_hi = np.asarray(speed.hi, dtype=np.float64)
    with np.errstate(invalid="ignore"):  # +inf sentinels: inf + finite stays inf
        s_lo = position.lo + braking_travel(v_lo, brake, t)
        s_hi = position.hi + v_hi * t + accel * t * t / 2
    return Box(s_lo, s_hi), Box(np.maximum(v_lo - brake * t, 0.0), v_hi + accel * t)


def measurement_box(value: Any, error_bound: Any, nonnegative: bool = False) -> Box:
    """Box around a measured ``value`` with a symmetric ``error_bound >= 0``: ``[x - e, x + e]``.

    With ``nonnegative`` (speeds) the lower bound is clipped at 0. +inf (no vehicle) stays +inf.
    """
    value = np.asarray(value, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        box = box_widen(Box(value, value), error_bound)
    box = Box(np.where(np.isposinf(value), np.inf, box.lo), np.where(np.isposinf(value), np.inf, box.hi))
    return box_clip_below(box, 0.0) if nonnegative else box


def neighbour_box_now(
    gap: Any,
    speed: Any,
    position_error: Any,
    speed_error: Any,
    age: Any,
    brake: float,
    accel: float,
    ego_travel: Any = 0.0,
) -> tuple[Box, Box]:
    """Current gap and speed boxes of a neighbour from a measurement that is ``age`` seconds old.

    The measured gap / speed are widened by the perception error bounds, then propagated over ``age``
    with :func:`reachable_box`, and the ego's own (exactly known) travel since the measurement is
    subtracted from the gap: ``gap_now ∈ reach(gap_then) - ego_travel``.

    Args:
        gap: measured bumper-to-bumper gap (+inf: no vehicle). [m]
        speed: measured speed of the neighbour. [m/s]
        position_error: bound on the gap error, >= 0. [m]
        speed_error: bound on the speed error, >= 0. [m/s]
        age: age of the measurement (V2V latency), >= 0. [s]
        brake: the neighbour's hardest braking (b_other). [m/s^2]
        accel: the neighbour's largest acceleration (a_other_max). [m/s^2]
        ego_travel: distance the ego travelled since the measurement. [m]

    Returns:
        ``(gap_box, speed_box)`` now.
    """
    gap_box = measurement_box(gap, position_error)
    speed_box = measurement_box(speed, speed_error, nonnegative=True)
    gap_now, speed_now = reachable_box(gap_box, speed_box, age, brake, accel)
    with np.errstate(invalid="ignore"):
        gap_now = box_sub(gap_now, Box.point(ego_travel))
    absent = np.isposinf(np.asarray(gap, dtype=np.float64))
    return (Box(np.where(absent, np.inf, gap_now.lo), np.where(absent, np.inf, gap_now.hi)), speed_now)


def lane_change_occupancy(elapsed: Any, duration: float, t: Any) -> tuple[Any, Any]:
    """Which lanes the ego occupies at time ``t`` [s] ahead, for a lane change ``elapsed`` [s] in.

    A lane change of ``duration`` seconds occupies both the source and the target lane from its start
    until it completes (``docs/design.md``: forward one-hop neighbours are the leaders in *both* lanes); from then
    on only the target lane. ``elapsed < 0`` means "no lane change": the source lane only.

    Returns:
        ``(in_source, in_target)`` boolean arrays broadcast over ``elapsed`` and ``t``.

    >>> s, g = lane_change_occupancy(0.0, 2.0, np.array([0.0, 1.9, 2.0]))
    >>> s.tolist(), g.tolist()
    ([True, True, False], [True, True, True])
    """
    elapsed = np.asarray(elapsed, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(elapsed.shape, t.shape)
    changing = np.broadcast_to(elapsed >= 0, shape)
    running = changing & (elapsed + t < duration)
    return ~changing | running, changing.copy()
