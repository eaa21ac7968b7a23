"""The ground-truth oracle: exact piecewise-constant-acceleration motion on a lane, speed clamped at 0.

This is the simulator's longitudinal model (``cavshield.env.vehicles.dynamics``; ``docs/design.md``), written
independently of the shield so that the grid check compares the shield's decisions with physics, not with itself.
Every function takes an ``ops`` back-end of :mod:`cavshield.shield.ops`: numpy arrays for the bulk of the grid,
:class:`fractions.Fraction` (``EXACT``) to decide, without round-off, the few cases whose float margin
is within :data:`ORACLE_TOLERANCE` of zero.

Equations (constant acceleration a from speed v >= 0 for time t >= 0)::

    v(t) = max(v + a t, 0)
    x(t) = v t + a t^2 / 2          if v + a t >= 0
         = v^2 / (2 |a|)            otherwise (stopped inside the interval)

A bang-bang neighbour holds ``a1`` on ``[0, t_switch)`` and ``a2`` on ``[t_switch, ε)``.

The invariant the shield maintains (``docs/design.md``, "Behaviour, control and the shield"), written out
independently::

    gap > D_s + max(0, v_e^2 / (2 b_ego) - v_l^2 / (2 b_other))
"""

from __future__ import annotations

from typing import Any

from cavshield.shield.ops import NUMPY, Ops
from cavshield.shield.params import ShieldParams

#: Float results of the oracle within this distance of zero are re-decided in exact arithmetic: the
#: float64 evaluation error of the oracle on headways up to 10^3 m is below 10^-11 m. [m]
ORACLE_TOLERANCE = 1e-9


def advance(speed: Any, accel: Any, duration: Any, ops: Ops = NUMPY) -> tuple[Any, Any]:
    """Distance [m] covered and speed [m/s] after holding ``accel`` [m/s^2] for ``duration`` [s].

    >>> [float(x) for x in advance(10.0, -5.0, 3.0)]  # stops after 2 s: 10^2 / (2 * 5) = 10 m
    [10.0, 0.0]
    >>> [float(x) for x in advance(10.0, 2.0, 1.0)]  # 10 + 1 = 11 m, 12 m/s
    [11.0, 12.0]
    """
    speed_end = speed + accel * duration
    moving = speed_end >= 0
    moving_distance = speed * duration + accel * duration * duration / 2
    stopped_distance = ops.guarded_div(speed * speed, 2 * (0 - accel), ops.not_(moving))
    distance = ops.where(moving, moving_distance, stopped_distance)
    return distance, ops.maximum(speed_end, 0 * speed)  # speed >= 0: +0.0, never -0.0


def advance_bang_bang(
    speed: Any, accel_first: Any, accel_second: Any, switch_time: Any, duration: Any, ops: Ops = NUMPY
) -> tuple[Any, Any]:
    """Distance [m] and speed [m/s] at time ``duration`` [s] of a profile that holds ``accel_first`` until
    ``switch_time`` [s] and ``accel_second`` after it (both [m/s^2]).

    >>> [float(x) for x in advance_bang_bang(10.0, -6.0, 3.0, 0.5, 1.0)]  # 5 - 0.75 = 4.25 m at 7 m/s,
    ... # then 3.5 + 0.375 m, ending at 8.5 m/s
    [8.125, 8.5]
    """
    first_time = ops.minimum(duration, switch_time)
    distance_first, speed_first = advance(speed, accel_first, first_time, ops)
    second_time = ops.maximum(duration - switch_time, 0 * duration)
    distance_second, speed_second = advance(speed_first, accel_second, second_time, ops)
    return distance_first + distance_second, speed_second


def invariant_margin(gap: Any, speed_ego: Any, speed_leader: Any, params: ShieldParams, ops: Ops = NUMPY) -> Any:
    """gap - D_s - max(0, v_e^2/(2 b_ego) - v_l^2/(2 b_other)) [m]: > 0 exactly inside the invariant.

    >>> float(invariant_margin(30.0, 12.0, 0.0, ShieldParams()))  # 30 - 18.5 - 144/12
    -0.5
    """
    excess = speed_ego * speed_ego / (2 * params.brake_ego) - speed_leader * speed_leader / (2 * params.brake_other)
    return gap - params.min_headway - ops.maximum(excess, 0 * excess)
