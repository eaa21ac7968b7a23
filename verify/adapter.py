"""What the verification runs ask the shield: its batched safe action mapping Φ on single-lane states.

:func:`longitudinal_decision` answers, for arrays of true states (gap, ego speed, leader speed) and
desired accelerations: which behaviour :func:`cavshield.shield.mapping.map_actions` executes when the ego proposes
KL on a one-lane road (no lane change possible), and which acceleration it applies for the next control
period -- given what the shield is *told* about the leader.

What the shield is told (:class:`MeasurementCorner`): with no uncertainty, the true state. With
perception error bounds (e_p, e_v) and a V2V age τ, the measurement is taken τ seconds ago and is off by
± the bounds, the leader having either braked at b_other or held its speed since (the true current
state is then reachable from the true state at measurement time; back-propagated exactly); the shield
receives the measured values widened by its own :func:`cavshield.shield.reachability.neighbour_box_now`. The
corners (signs of both errors x both behaviours during the age) are the extreme measurements.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import numpy as np

from cavshield.shield.actions import Behaviour
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import NUM_ROLES, Role, ShieldInput
from cavshield.shield.reachability import Box, neighbour_box_now
from cavshield.shield.uncertainty import UncertaintyBounds, own_gap_box

#: Which decision function the verification runs call.
DECISION_SOURCE = "cavshield.shield.mapping.map_actions (single lane, proposal KL)"


@dataclasses.dataclass(frozen=True)
class MeasurementCorner:
    """One extreme measurement of the leader: error signs and the leader's behaviour during the age."""

    name: str
    gap_sign: int
    """-1 / 0 / +1: the measured gap is the true one minus / plus the perception bound."""
    speed_sign: int
    """-1 / 0 / +1: the measured speed is the true one minus / plus the perception bound."""
    braked_during_age: bool
    """The leader braked at b_other since the measurement (else it held its speed)."""
    own_speed_sign: int = 0
    """-1 / 0 / +1: the ego's own speed is measured low / high by the own-speed bound e_v."""
    own_position_sign: int = 0
    """-1 / 0 / +1: the ego's own position is measured behind / ahead by the own-position bound e_s (the
    measured gap to the leader is then longer / shorter by e_s)."""


def measurement_corners(bounds: UncertaintyBounds) -> list[MeasurementCorner]:
    """The extreme measurements for these bounds (one exact corner when there is no uncertainty)."""
    if bounds.is_zero:
        return [MeasurementCorner("exact", 0, 0, False)]
    gap_signs = (-1, 1) if bounds.position_error > 0 else (0,)
    speed_signs = (-1, 1) if bounds.speed_error > 0 else (0,)
    ages = (False, True) if bounds.message_age > 0 else (False,)
    own_speed_signs = (-1, 1) if bounds.own_speed_error > 0 else (0,)
    own_position_signs = (-1, 1) if bounds.own_position_error > 0 else (0,)
    corners = []
    for gs, vs, braked, os, ps in itertools.product(gap_signs, speed_signs, ages, own_speed_signs, own_position_signs):
        name = f"gap{gs:+d}e,speed{vs:+d}e" + ((",braked" if braked else ",held") if bounds.message_age > 0 else "")
        name += f",own_speed{os:+d}e" if bounds.own_speed_error > 0 else ""
        name += f",own_position{ps:+d}e" if bounds.own_position_error > 0 else ""
        corners.append(MeasurementCorner(name, gs, vs, braked, os, ps))
    return corners


def measured_shield_input(
    measured_gap: np.ndarray,
    measured_speed: np.ndarray,
    speed_ego: np.ndarray,
    desired_accel: np.ndarray,
    params: ShieldParams,
    bounds: UncertaintyBounds,
    age: Any = 0.0,
    ego_travel: Any = 0.0,
) -> ShieldInput:
    """The shield's input on a one-lane road from a leader measurement ``age`` seconds old (proposal KL).

    The measurement is widened by the configured perception bounds and propagated over ``age`` with the
    shield's :func:`cavshield.shield.reachability.neighbour_box_now`; ``ego_travel`` [m] is the ego's own travel since.
    ``speed_ego`` is the ego's *measured* own speed; with own-state bounds the shield is told them as
    :class:`cavshield.env.safety.proven_shield.ShieldedHook` tells it: ``speed_error = e_v`` and the gap box
    widened by e_s on both sides (:func:`cavshield.shield.uncertainty.own_gap_box`).
    """
    gap_box, speed_box = neighbour_box_now(
        measured_gap,
        measured_speed,
        bounds.position_error,
        bounds.speed_error,
        age,
        params.brake_other,
        params.accel_other_max,
        ego_travel,
    )
    shape = np.shape(speed_ego)
    gap_lo = np.full(shape + (NUM_ROLES,), np.inf)
    gap_hi = np.full(shape + (NUM_ROLES,), np.inf)
    v_lo = np.zeros(shape + (NUM_ROLES,))
    v_hi = np.zeros(shape + (NUM_ROLES,))
    role = int(Role.LEADER_SOURCE)
    e_s = bounds.own_position_error  # the own position error widens the gap box on both sides (own_gap_box)
    gap_lo[..., role], gap_hi[..., role] = own_gap_box(gap_box.lo, e_s)[0], own_gap_box(gap_box.hi, e_s)[1]
    v_lo[..., role], v_hi[..., role] = speed_box.lo, speed_box.hi
    zeros = np.zeros(shape, dtype=np.int64)
    return ShieldInput(
        speed=np.asarray(speed_ego, dtype=np.float64),
        lane=zeros,
        n_lanes=np.ones(shape, dtype=np.int64),
        running=zeros + int(Behaviour.KL),
        gap=Box(gap_lo, gap_hi),
        neighbour_speed=Box(v_lo, v_hi),
        proposed=zeros + int(Behaviour.KL),
        desired_accel=np.asarray(desired_accel, dtype=np.float64),
        speed_error=None if bounds.own_speed_error == 0 else np.float64(bounds.own_speed_error),
    )


def shield_input(
    gap: np.ndarray,
    speed_ego: np.ndarray,
    speed_leader: np.ndarray,
    desired_accel: np.ndarray,
    params: ShieldParams,
    bounds: UncertaintyBounds,
    corner: MeasurementCorner,
) -> ShieldInput:
    """The shield's input for true single-lane states and one measurement corner."""
    age = bounds.message_age
    if corner.braked_during_age:
        speed_then = speed_leader + params.brake_other * age
        travel = speed_then * age - params.brake_other * age * age / 2
    else:
        speed_then = speed_leader
        travel = speed_leader * age
    ego_travel = speed_ego * age  # the ego held its speed during the age (any known value is exact)
    gap_then = gap - travel + ego_travel
    measured_gap = (
        gap_then + corner.gap_sign * bounds.position_error - corner.own_position_sign * bounds.own_position_error
    )
    measured_speed = np.maximum(speed_then + corner.speed_sign * bounds.speed_error, 0.0)
    own_speed = np.maximum(speed_ego + corner.own_speed_sign * bounds.own_speed_error, 0.0)
    return measured_shield_input(
        measured_gap, measured_speed, own_speed, desired_accel, params, bounds, age, ego_travel
    )


def longitudinal_decision(
    gap: Any,
    speed_ego: Any,
    speed_leader: Any,
    desired_accel: Any,
    params: ShieldParams,
    bounds: UncertaintyBounds = UncertaintyBounds(),
    corner: MeasurementCorner | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Executed behaviour codes (KL or ES) and applied accelerations [m/s^2] for true single-lane states.

    Args:
        gap: true bumper-to-bumper headway to the leader, shape (P,). [m]
        speed_ego: ego speed, (P,). [m/s]
        speed_leader: true leader speed, (P,). [m/s]
        desired_accel: acceleration the car-following controller asks for, (P,). [m/s^2]
        params: the shield's parameters.
        bounds: perception / V2V bounds the shield is configured with.
        corner: the measurement corner (default: the first of :func:`measurement_corners`).

    Returns:
        ``(behaviour int64 (P,), accel float64 (P,))``.
    """
    gap, speed_ego, speed_leader, desired_accel = (
        np.asarray(x, dtype=np.float64) for x in (gap, speed_ego, speed_leader, desired_accel)
    )
    corner = corner if corner is not None else measurement_corners(bounds)[0]
    inputs = shield_input(gap, speed_ego, speed_leader, desired_accel, params, bounds, corner)
    decision = map_actions(inputs, params, check=False)
    return decision.behaviour, decision.accel
