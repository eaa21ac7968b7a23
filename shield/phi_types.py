"""Φ's inputs and outputs: neighbour roles, rejection reason codes, :class:`ShieldInput`, :class:`ShieldDecision`.

:func:`validate_input` is the checked API's domain check (bad input raises ``ValueError`` naming the field);
:func:`make_input` builds a :class:`ShieldInput` from exact (point) neighbour values. Reason codes are
``int64`` ``constraint << 3 | role`` (role ``NO_ROLE`` = 7 when no neighbour is involved); :func:`decode_reason`
turns one into text. Φ itself: :func:`cavshield.shield.mapping.map_actions`.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import numpy as np

from cavshield.shield.actions import NUM_PROPOSABLE, Behaviour
from cavshield.shield.reachability import Box


class Role(enum.IntEnum):
    """Neighbour roles along the trailing axis of the neighbour boxes."""

    LEADER_SOURCE = 0
    LEADER_LEFT = 1
    LEADER_RIGHT = 2
    FOLLOWER_LEFT = 3
    FOLLOWER_RIGHT = 4


#: Number of neighbour roles (length of the trailing axis of the boxes).
NUM_ROLES = 5
#: Role code meaning "no neighbour involved".
NO_ROLE = 7


class Constraint(enum.IntEnum):
    """Which constraint rejected an action (high bits of a reason code)."""

    OK = 0
    """The action is safe."""
    NON_FINITE = 1
    """Non-finite or out-of-domain input (fast path only): nothing is certified."""
    NO_LANE = 2
    """The target lane does not exist."""
    ENVELOPE = 3
    """The acceleration envelope w.r.t. this leader does not admit the normal range."""
    LANE_CHANGE_LEADER = 4
    """Braking at -b_normal through the manoeuvre is not safe w.r.t. this leader (rule 1)."""
    CUT_IN = 5
    """The RSS cut-in rule fails w.r.t. this follower (rule 2)."""
    MPC = 6
    """The MPC found no plan that the per-step predicate accepts (rule 4)."""
    BUSY = 7
    """A lane change is running: only the running action is a candidate."""
    ACCEL_RECHECK = 8
    """The applied acceleration failed the float re-check (round-off guard)."""


_ROLE_NAMES = {int(r): r.name for r in Role} | {NO_ROLE: "none"}


def reason_code(constraint: Any, role: Any) -> Any:
    """Pack a reason: ``constraint << 3 | role`` (int64)."""
    return (np.asarray(constraint, dtype=np.int64) << 3) | np.asarray(role, dtype=np.int64)


def decode_reason(code: int) -> str:
    """Text of one reason code, e.g. ``'CUT_IN (FOLLOWER_LEFT)'``; ``'OK'`` for 0.

    >>> decode_reason(int(reason_code(Constraint.CUT_IN, Role.FOLLOWER_LEFT)))
    'CUT_IN (FOLLOWER_LEFT)'
    >>> decode_reason(0)
    'OK'
    """
    code = int(code)
    constraint, role = Constraint(code >> 3), code & 7
    if constraint is Constraint.OK:
        return "OK"
    return constraint.name if role == NO_ROLE else f"{constraint.name} ({_ROLE_NAMES[role]})"


@dataclasses.dataclass(frozen=True)
class ShieldInput:
    """Everything Φ needs about a batch of egos (shape ``S``; boxes ``S + (5,)``).

    Fields:
        speed: float64 ``S``, the ego's measured speed, >= 0 (own odometry). [m/s]
        lane: int64 ``S``, current lane (the source lane of a running change); lane 0 is leftmost.
        n_lanes: int64 ``S`` (or scalar), number of lanes of the road.
        running: int64 ``S``, Behaviour code of a running lane change (CL / CR), KL if none.
        gap: :class:`Box` ``S + (5,)``, bumper-to-bumper gap to each role's neighbour; +inf if absent. [m]
        neighbour_speed: :class:`Box` ``S + (5,)``, each role's speed; ignored where absent. [m/s]
        proposed: int64 ``S``, proposed Behaviour code in {KL, CL, CR}.
        desired_accel: float64 ``S``, the car-following controller's acceleration. [m/s^2]
        brake_leader: optional float64 ``S + (5,)``, the braking bound each leader declared (NaN: none;
            follower roles ignored); None: every leader brakes up to b_other (module docstring). [m/s^2]
        visible_distance: float64 ``S + (3,)`` or None, the road known to be free of stationary obstacles
            ahead of the ego's front bumper in the (source, left, right) lane, >= 0 (+inf: all of it; None:
            +inf everywhere, the behaviour without occlusion). Beyond it Φ assumes a stationary obstacle:
            :func:`cavshield.shield.visibility.phantom_leader` on the leader roles. [m]
        speed_error: float64 ``S`` (or scalar) or None, bound e_v >= 0 on the error of ``speed`` (None: exact);
            Φ is sound for every true speed in ``[max(v - e_v, 0), v + e_v]`` (module docstring). [m/s]
        follower_shielded: optional bool ``S + (5,)``, the follower of each follower role is a CAV running this
            shield with the same parameters (leader roles ignored); with ``params.shielded_followers`` rule 2
            then also accepts rule 2' (:func:`cavshield.shield.lane_change.is_safe_cut_in_shielded`, Lemma L16).
            None: every follower is held to the RSS rule.
    """

    speed: Any
    lane: Any
    n_lanes: Any
    running: Any
    gap: Box
    neighbour_speed: Box
    proposed: Any
    desired_accel: Any
    brake_leader: Any = None
    visible_distance: Any = None
    speed_error: Any = None
    follower_shielded: Any = None

    @property
    def shape(self) -> tuple[int, ...]:
        """Batch shape ``S``."""
        return np.shape(self.speed)


@dataclasses.dataclass(frozen=True)
class ShieldDecision:
    """Φ's answer for a batch (all shape ``S`` unless noted).

    Fields:
        behaviour: int64, executed Behaviour code (KL / CL / CR / ES).
        accel: float64, applied acceleration (held for one control period). [m/s^2]
        emergency: bool, ``behaviour == ES``.
        changed: bool, the executed behaviour differs from the proposal.
        accel_lower: float64, lower end of the admissible interval used (-b_normal or -b_ego). [m/s^2]
        accel_upper: float64, ``min(a_max, a*_min)`` over the executed lanes' leaders (open end). [m/s^2]
        envelope_nonempty: bool, the ES envelope ``[-b_ego, a*_min)`` is non-empty (always, inside the
            invariant; false after an HDV cut-in or on non-finite input).
        safe: bool ``S + (3,)``, which of KL, CL, CR is safe.
        reason: int64 ``S + (3,)``, why each action was rejected (0 if safe), see :func:`decode_reason`.
    """

    behaviour: np.ndarray
    accel: np.ndarray
    emergency: np.ndarray
    changed: np.ndarray
    accel_lower: np.ndarray
    accel_upper: np.ndarray
    envelope_nonempty: np.ndarray
    safe: np.ndarray
    reason: np.ndarray


def _as_float(name: str, value: Any) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"ShieldInput.{name} must be numeric: {exc}") from None


def validate_input(inputs: ShieldInput) -> None:
    """Raise ``ValueError`` naming the first bad field (shape, NaN / inf, negative speed, bad code)."""
    shape = np.shape(inputs.speed)
    speed = _as_float("speed", inputs.speed)
    if not np.all(np.isfinite(speed)):
        raise ValueError("ShieldInput.speed holds non-finite values")
    if np.any(speed < 0):
        raise ValueError("ShieldInput.speed must be >= 0")
    for name in ("lane", "running", "proposed", "desired_accel"):
        if np.shape(getattr(inputs, name)) != shape:
            raise ValueError(f"ShieldInput.{name} must have shape {shape}, got {np.shape(getattr(inputs, name))}")
    try:
        np.broadcast_to(np.asarray(inputs.n_lanes), shape)
    except ValueError:
        raise ValueError(f"ShieldInput.n_lanes must broadcast to {shape}, got {np.shape(inputs.n_lanes)}") from None
    for name in ("lane", "running", "proposed", "n_lanes"):
        value = np.asarray(getattr(inputs, name))
        if value.dtype.kind not in "iu":
            raise ValueError(f"ShieldInput.{name} must be an integer array, got dtype {value.dtype}")
    lane, n_lanes = np.asarray(inputs.lane), np.asarray(inputs.n_lanes)
    if np.any(n_lanes < 1):
        raise ValueError("ShieldInput.n_lanes must be >= 1")
    if np.any((lane < 0) | (lane >= n_lanes)):
        raise ValueError("ShieldInput.lane must lie in [0, n_lanes)")
    proposed = np.asarray(inputs.proposed)
    if np.any((proposed < 0) | (proposed >= NUM_PROPOSABLE)):
        raise ValueError("ShieldInput.proposed must be a code of A = {KL, CL, CR}")
    running = np.asarray(inputs.running)
    if np.any((running < 0) | (running >= NUM_PROPOSABLE)):
        raise ValueError("ShieldInput.running must be KL (none), CL or CR")
    if not np.all(np.isfinite(_as_float("desired_accel", inputs.desired_accel))):
        raise ValueError("ShieldInput.desired_accel holds non-finite values")
    role_shape = shape + (NUM_ROLES,)
    for name in ("gap", "neighbour_speed"):
        box = getattr(inputs, name)
        if not isinstance(box, Box):
            raise ValueError(f"ShieldInput.{name} must be a Box, got {type(box).__name__}")
        for side in ("lo", "hi"):
            if np.shape(getattr(box, side)) != role_shape:
                raise ValueError(
                    f"ShieldInput.{name}.{side} must have shape {role_shape}, got {np.shape(getattr(box, side))}"
                )
            if np.any(np.isnan(_as_float(f"{name}.{side}", getattr(box, side)))):
                raise ValueError(f"ShieldInput.{name}.{side} holds NaN")
    if inputs.brake_leader is not None:
        _as_float("brake_leader", inputs.brake_leader)
        if np.shape(inputs.brake_leader) != role_shape:
            raise ValueError(
                f"ShieldInput.brake_leader must have shape {role_shape}, got {np.shape(inputs.brake_leader)}"
            )
    gap_lo, gap_hi = _as_float("gap.lo", inputs.gap.lo), _as_float("gap.hi", inputs.gap.hi)
    if np.any(gap_lo > gap_hi):
        raise ValueError("ShieldInput.gap must have lo <= hi")
    if np.any(np.isinf(gap_lo) & ~np.isposinf(gap_hi)) or np.any(np.isneginf(gap_lo)):
        raise ValueError("ShieldInput.gap.lo must be finite, or +inf (absent neighbour) with hi = +inf")
    present = np.isfinite(gap_lo)
    v_lo = _as_float("neighbour_speed.lo", inputs.neighbour_speed.lo)
    v_hi = _as_float("neighbour_speed.hi", inputs.neighbour_speed.hi)
    if np.any(present & ~(np.isfinite(v_lo) & np.isfinite(v_hi))):
        raise ValueError("ShieldInput.neighbour_speed holds non-finite values for a present neighbour")
    if np.any(present & (v_lo < 0)):
        raise ValueError("ShieldInput.neighbour_speed.lo must be >= 0")
    if np.any(present & (v_lo > v_hi)):
        raise ValueError("ShieldInput.neighbour_speed must have lo <= hi")
    if inputs.speed_error is not None:
        error = _as_float("speed_error", inputs.speed_error)
        try:
            np.broadcast_to(error, shape)
        except ValueError:
            raise ValueError(f"ShieldInput.speed_error must broadcast to {shape}, got {error.shape}") from None
        if not np.all(np.isfinite(error)) or np.any(error < 0):
            raise ValueError("ShieldInput.speed_error must be finite and >= 0")
    if inputs.follower_shielded is not None:
        shielded = np.asarray(inputs.follower_shielded)
        if shielded.dtype != np.bool_ or shielded.shape != role_shape:
            raise ValueError(
                f"ShieldInput.follower_shielded must be a bool array of shape {role_shape}, got "
                f"{shielded.dtype} {shielded.shape}"
            )
    if inputs.visible_distance is not None:
        visible = _as_float("visible_distance", inputs.visible_distance)
        if visible.shape != shape + (3,):
            raise ValueError(f"ShieldInput.visible_distance must have shape {shape + (3,)}, got {visible.shape}")
        if np.any(np.isnan(visible)) or np.any(visible < 0):
            raise ValueError("ShieldInput.visible_distance must be >= 0 (no NaN)")


def make_input(
    speed: Any,
    proposed: Any,
    *,
    lane: Any = 1,
    n_lanes: Any = 3,
    running: Any = None,
    desired_accel: Any = None,
    leader_gap: Any = np.inf,
    leader_speed: Any = 0.0,
    left_leader_gap: Any = np.inf,
    left_leader_speed: Any = 0.0,
    right_leader_gap: Any = np.inf,
    right_leader_speed: Any = 0.0,
    left_follower_gap: Any = np.inf,
    left_follower_speed: Any = 0.0,
    right_follower_gap: Any = np.inf,
    right_follower_speed: Any = 0.0,
    leader_brake: Any = None,
    left_leader_brake: Any = None,
    right_leader_brake: Any = None,
) -> ShieldInput:
    """Convenience constructor from exact (point) neighbour values, broadcast to one batch shape.

    ``*leader_brake``: declared braking bounds of the leaders [m/s^2] (None: not declared, NaN in
    ``brake_leader``); all None gives ``brake_leader = None``.

    >>> from cavshield.shield.mapping import map_actions
    >>> from cavshield.shield.params import ShieldParams
    >>> d = map_actions(make_input(20.0, 1, leader_gap=60.0, leader_speed=20.0), ShieldParams())
    >>> Behaviour(int(d.behaviour)).name
    'CL'
    """
    gaps = [leader_gap, left_leader_gap, right_leader_gap, left_follower_gap, right_follower_gap]
    speeds = [leader_speed, left_leader_speed, right_leader_speed, left_follower_speed, right_follower_speed]
    shape = np.broadcast_shapes(
        *(np.shape(x) for x in [speed, proposed, lane] + gaps + speeds),
        *(np.shape(x) for x in (leader_brake, left_leader_brake, right_leader_brake) if x is not None),
    )
    b = lambda x, dt=np.float64: np.broadcast_to(np.asarray(x, dtype=dt), shape).copy()  # noqa: E731
    gap = np.stack([b(g) for g in gaps], axis=-1)
    nspeed = np.stack([b(v) for v in speeds], axis=-1)
    declared = [leader_brake, left_leader_brake, right_leader_brake]
    brake_leader = None
    if any(x is not None for x in declared):
        declared = [np.nan if x is None else x for x in declared] + [np.nan, np.nan]
        brake_leader = np.stack([b(x) for x in declared], axis=-1)
    return ShieldInput(
        speed=b(speed),
        lane=b(lane, np.int64),
        n_lanes=b(n_lanes, np.int64),
        running=b(Behaviour.KL if running is None else running, np.int64),
        gap=Box(gap, gap.copy()),
        neighbour_speed=Box(nspeed, nspeed.copy()),
        proposed=b(proposed, np.int64),
        desired_accel=b(0.0 if desired_accel is None else desired_accel),
        brake_leader=brake_leader,
    )
