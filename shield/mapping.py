"""The safe action mapping Φ, batched over arrays of egos (``docs/design.md`` "Behaviour, control and the shield").

Inputs per ego (any batch shape ``S``; neighbour boxes have a trailing role axis of length 5):

==================  =====================================================================
role                neighbour
==================  =====================================================================
``LEADER_SOURCE``   immediate leader in the ego's lane (the source lane of a running change)
``LEADER_LEFT``     immediate leader in lane ``lane - 1`` (target of CL)
``LEADER_RIGHT``    immediate leader in lane ``lane + 1`` (target of CR)
``FOLLOWER_LEFT``   immediate follower in lane ``lane - 1``
``FOLLOWER_RIGHT``  immediate follower in lane ``lane + 1``
==================  =====================================================================

Each neighbour is a gap box and a speed box (:class:`cavshield.shield.reachability.Box`); an absent neighbour has
``gap = [+inf, +inf]``. Worst cases: a leader is taken at its lowest gap and lowest speed, a follower at
its lowest gap and highest speed (every predicate is monotone in these directions).

Per-leader braking bound: ``ShieldInput.brake_leader`` (optional, per role) is the braking bound a leader
declared (a CAV leader's V2V message: its own b_ego). Each leader role uses
b_l = :func:`cavshield.shield.safe_distance.leader_brake_bound` of it -- the declared value if
b_ego <= value <= b_other, else b_other (NaN: no fresh message) -- in place of b_other in every formula
about that leader (envelope, rules 1, the re-check); without ``brake_leader`` every leader uses b_other.

Predicates (hold time of an acceleration: ``response_time`` ρ >= ε, conservative):

* **KL** is safe iff for every forward one-hop neighbour (the leaders of all lanes the ego occupies) the
  envelope is non-empty and admits the normal range: ``min_leaders a* - δ >= -b_normal``.
* **CL / CR** (not during a running change) are safe iff (3) the target lane exists; the envelope over
  the source and target leaders admits the normal range; (1) :func:`cavshield.shield.lane_change.lane_change_leader_safe`
  w.r.t. both leaders; (2) :func:`cavshield.shield.lane_change.is_safe_cut_in` w.r.t. the target-lane follower;
  (4) if an MPC verifier is given, it finds a plan that the per-step predicate accepts.
* During a running lane change (``running = CL/CR``) new proposals are ignored: only the running action
  is a candidate (others get ``BUSY``), and it is safe iff the envelope over both lanes' leaders admits
  the normal range.

Φ (the safe action mapping of Han et al., AAAI-23; DESIGN.md "Safe action mapping Φ"): the proposal if it
is safe; else the other actions of A in the fixed order KL, CL, CR (:data:`FALLBACK_ORDER`, skipping the
proposal); none safe → ES. (Every constraint of KL is also a constraint of CL and CR — a lane change
occupies the source lane too — so when KL is unsafe no lane change is safe either: an unsafe proposal
falls back to KL or to ES.) Applied acceleration: for an action of A,
:func:`cavshield.shield.emergency.normal_range_acceleration` over the leaders of the lanes that action occupies;
for ES, :func:`cavshield.shield.emergency.emergency_acceleration`. Every applied acceleration is then re-checked
with the float predicate :func:`cavshield.shield.safe_distance.is_safe_distance` plus ``numeric_margin`` against
every such leader; an action whose acceleration fails the re-check becomes ES, an ES acceleration that
fails it becomes ``-b_ego`` (so nothing is certified on round-off).

Own-state error (``ShieldInput.speed_error`` e_v, from :class:`cavshield.shield.uncertainty.UncertaintyBounds`):
the ego's true speed lies in ``[max(v - e_v, 0), v + e_v]`` (:func:`cavshield.shield.uncertainty.own_speed_bounds`);
every formula about a leader (envelopes, rule 1, the re-check) uses the upper end, the cut-in rule (rule 2,
the ego in front of a follower) the lower end: each predicate is monotone in the ego's speed (Lemma L15).
The ego's position error enters the gap boxes (built by the caller). Actuation delay δ enters only through
the safe-distance functions (``params.actuation_delay``; :func:`cavshield.shield.safe_distance.ego_distance_to_standstill`).

Totality: every finite input gives an action. Non-finite or out-of-domain inputs raise ``ValueError`` on
the checked API (:func:`map_actions`, ``check=True``); on the fast path (``check=False``) such rows are
never certified: all actions are rejected with reason ``NON_FINITE`` and the ego gets ES at ``-b_ego``.

Steps (:func:`map_actions` composes them in this order): :func:`worst_case_rows` (arrays, worst cases, the
domain check), :func:`admissible_envelopes` (a*_min per action of A), :func:`lane_change_leader_rule` and
:func:`cut_in_rule` (rules 1, 2), :func:`keep_lane_rejection` and :func:`lane_change_rejection` (why an action
is unsafe; 0 = safe), :func:`select_action` (proposal, fallback order, ES), :func:`verify_lane_changes`
(rule 4), :func:`applied_acceleration` (the acceleration clip), :func:`passes_recheck` (the float re-check)
and :func:`demote_to_emergency` (an action that fails it becomes ES).

Rejection reasons are ``int64`` codes ``constraint << 3 | role`` (role ``NO_ROLE`` = 7 when no neighbour
is involved); :func:`decode_reason` turns one into text.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable
from typing import Any

import numpy as np

from cavshield.shield.actions import NUM_PROPOSABLE, Behaviour
from cavshield.shield.emergency import ACCEL_MARGIN, emergency_acceleration, normal_range_acceleration
from cavshield.shield.lane_change import follower_rule_holds
from cavshield.shield.ops import NUMPY
from cavshield.shield.params import ShieldParams
from cavshield.shield.reachability import Box
from cavshield.shield.safe_distance import (
    ego_distance_to_standstill,
    leader_brake_bound,
    max_safe_acceleration,
    stopping_distance,
)
from cavshield.shield.uncertainty import own_speed_bounds
from cavshield.shield.visibility import phantom_leader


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


#: Placeholder gap for absent neighbours inside the formulas (their a* is then replaced by +inf). [m]
_ABSENT_GAP = 1e9

#: Signature of the optional lane-change verifier: ``(indices, inputs, action_code) -> accepted``;
#: ``indices`` are flat indices into the batch of the egos to verify, ``accepted`` a bool array.
LaneChangeVerifier = Callable[[np.ndarray, "ShieldInput", int], np.ndarray]
#: Signature of the optional planner of refused lane changes: ``(indices, rows, action_code) -> accepted``;
#: ``rows`` are the worst-case rows (:func:`worst_case_rows`) of the whole batch, ``indices`` flat indices of
#: the egos whose proposal ``action_code`` rule 1 refused (:func:`plan_refused_lane_changes`).
LaneChangePlannerFn = Callable[[np.ndarray, "_Rows", int], np.ndarray]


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


# --- Φ, step by step ------------------------------------------------------------------------------
# map_actions composes the functions below in the order of the definition (module docstring):
# rows → admissible envelopes → which actions of A are safe (KL, lane changes, rule 4) → selection
# (proposal, then FALLBACK_ORDER, else ES) → applied acceleration → float re-check (failures → ES).

#: Φ's fallback order: after an unsafe proposal the other actions of A are tried in this order.
FALLBACK_ORDER = (Behaviour.KL, Behaviour.CL, Behaviour.CR)
#: Rank of each action code in :data:`FALLBACK_ORDER` plus one (rank 0 is the proposal's).
_FALLBACK_RANK = 1 + np.argsort(np.asarray(FALLBACK_ORDER, dtype=np.int64))


@dataclasses.dataclass(frozen=True)
class _Rows:
    """The inputs as float64 / int64 arrays (batch shape ``S``), with the rows outside the domain sanitised.

    Fields:
        ok: bool ``S``, the row lies in the domain (finite, speeds >= 0, valid codes); other rows are
            never certified, and their values below are replaced so the formulas stay finite.
        speed, desired: ``S`` ego speed (the upper end of its box: the leaders' worst case) [m/s] and
            desired acceleration [m/s^2].
        lane, n_lanes, proposed, running: int64 ``S``.
        gap: ``S + (5,)`` lowest gap per role, +inf where absent. [m]
        leader_speed: ``S + (5,)`` lowest speed per role (the leaders' worst case), 0 where absent. [m/s]
        follower_speed: ``S + (5,)`` highest speed per role (the followers' worst case), 0 where absent. [m/s]
        leader_brake: ``S + (3,)`` (or scalar b_other) the braking bound b_l of each leader role
            (:func:`cavshield.shield.safe_distance.leader_brake_bound`). [m/s^2]
        speed_lo: ``S`` lower end of the ego's speed box (the followers' worst case); None: ``speed``. [m/s]
        follower_shielded: bool ``S + (2,)`` (FOLLOWER_LEFT, FOLLOWER_RIGHT) or None: ``ShieldInput.follower_shielded``.
    """

    ok: np.ndarray
    speed: np.ndarray
    desired: np.ndarray
    lane: np.ndarray
    n_lanes: np.ndarray
    proposed: np.ndarray
    running: np.ndarray
    gap: np.ndarray
    leader_speed: np.ndarray
    follower_speed: np.ndarray
    leader_brake: Any
    speed_lo: Any = None
    follower_shielded: Any = None


def _row_ok(
    speed: np.ndarray,
    desired: np.ndarray,
    gap_lo: np.ndarray,
    gap_hi: np.ndarray,
    v_lo: np.ndarray,
    v_hi: np.ndarray,
    lane: np.ndarray,
    n_lanes: np.ndarray,
    proposed: np.ndarray,
    running: np.ndarray,
) -> np.ndarray:
    """Fast-path domain check: rows outside the domain are never certified (→ ES)."""
    present = np.isfinite(gap_lo)
    absent_ok = np.isposinf(gap_lo)
    nb_ok = (present & (v_lo >= 0) & np.isfinite(v_hi) & (v_lo <= v_hi) & (gap_lo <= gap_hi)) | absent_ok
    # A follower's worst case uses the speed's upper bound, a leader's the lower: both must be finite.
    return np.asarray(
        np.isfinite(speed)
        & (speed >= 0)
        & np.isfinite(desired)
        & np.all(nb_ok, axis=-1)
        & (lane >= 0)
        & (lane < n_lanes)
        & (proposed >= 0)
        & (proposed < NUM_PROPOSABLE)
        & (running >= 0)
        & (running < NUM_PROPOSABLE)
    )


def worst_case_rows(inputs: ShieldInput, params: ShieldParams | None = None) -> _Rows:
    """The inputs as arrays, each neighbour at its worst case, rows outside the domain sanitised (``ok`` false).

    ``params`` (needed only with ``inputs.brake_leader``) turns the declared bounds into b_l per leader.
    """
    shape = np.shape(inputs.speed)
    speed = np.asarray(inputs.speed, dtype=np.float64)
    desired = np.asarray(inputs.desired_accel, dtype=np.float64)
    lane = np.asarray(inputs.lane, dtype=np.int64)
    n_lanes = np.broadcast_to(np.asarray(inputs.n_lanes, dtype=np.int64), shape)
    proposed = np.asarray(inputs.proposed, dtype=np.int64)
    running = np.asarray(inputs.running, dtype=np.int64)
    gap_lo = np.asarray(inputs.gap.lo, dtype=np.float64)
    gap_hi = np.asarray(inputs.gap.hi, dtype=np.float64)
    v_lo = np.asarray(inputs.neighbour_speed.lo, dtype=np.float64)
    v_hi = np.asarray(inputs.neighbour_speed.hi, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = _row_ok(speed, desired, gap_lo, gap_hi, v_lo, v_hi, lane, n_lanes, proposed, running)
    speed_lo = None
    if inputs.speed_error is not None:  # own-speed error: leaders at the upper end, followers at the lower
        error = np.broadcast_to(np.asarray(inputs.speed_error, dtype=np.float64), shape)
        with np.errstate(invalid="ignore"):
            ok = ok & np.isfinite(error) & (error >= 0)
            speed_lo, speed = own_speed_bounds(speed, error, NUMPY)
    shielded = None
    if inputs.follower_shielded is not None:
        shielded = np.asarray(inputs.follower_shielded, dtype=bool)[..., 3:]
    if inputs.brake_leader is None:
        leader_brake: Any = np.nan if params is None else params.brake_other
    else:
        if params is None:
            raise ValueError("worst_case_rows: ShieldInput.brake_leader needs the ShieldParams")
        declared = np.asarray(inputs.brake_leader, dtype=np.float64)[..., :3]
        with np.errstate(invalid="ignore"):
            leader_brake = np.asarray(leader_brake_bound(declared, params, NUMPY), dtype=np.float64)
    if inputs.visible_distance is not None:  # the phantom stationary obstacle at the visibility limit
        visible = np.asarray(inputs.visible_distance, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            ok = ok & np.all(visible >= 0, axis=-1)  # NaN or negative: never certified
        lead_gap, lead_v = phantom_leader(gap_lo[..., :3], v_lo[..., :3], visible)
        gap_lo = np.concatenate([lead_gap, gap_lo[..., 3:]], axis=-1)
        v_lo = np.concatenate([lead_v, v_lo[..., 3:]], axis=-1)
    if np.all(ok) and np.all(np.isfinite(v_lo)) and np.all(np.isfinite(v_hi)):
        return _Rows(
            ok, speed, desired, lane, n_lanes, proposed, running, gap_lo, v_lo, v_hi, leader_brake, speed_lo, shielded
        )
    # Absent neighbours' speeds are ignored (every use is masked by the gap's +inf), so they are zeroed too.
    ok_role = ok[..., None]
    return _Rows(
        ok=ok,
        speed=np.where(ok, speed, 0.0),
        desired=np.where(ok, desired, 0.0),
        lane=lane,
        n_lanes=n_lanes,
        proposed=proposed,
        running=running,
        gap=np.where(ok_role, gap_lo, np.inf),
        leader_speed=np.where(ok_role & np.isfinite(v_lo), v_lo, 0.0),
        follower_speed=np.where(ok_role & np.isfinite(v_hi), v_hi, 0.0),
        leader_brake=leader_brake,
        speed_lo=None if speed_lo is None else np.where(ok, speed_lo, 0.0),
        follower_shielded=shielded,
    )


def leader_sup_acceleration(
    gap_lo: np.ndarray,
    speed_ego: np.ndarray,
    speed_leader_lo: np.ndarray,
    params: ShieldParams,
    brake_leader: Any = None,
) -> np.ndarray:
    """a* per leader [m/s^2] (hold time ρ), +inf for an absent leader, -inf where gap <= D_s.

    Args:
        gap_lo: ``(..., L)`` lowest gaps. [m]
        speed_ego: ``(...)`` ego speed. [m/s]
        speed_leader_lo: ``(..., L)`` lowest leader speeds. [m/s]
        brake_leader: ``(..., L)`` (broadcastable) leader bounds b_l, already through
            :func:`cavshield.shield.safe_distance.leader_brake_bound`; None: b_other. [m/s^2]
    """
    absent = ~np.isfinite(gap_lo)
    gap = np.where(absent, _ABSENT_GAP, gap_lo)
    v_l = np.where(absent, 0.0, np.where(np.isfinite(speed_leader_lo), speed_leader_lo, 0.0))
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        sup = max_safe_acceleration(gap, speed_ego[..., None], v_l, params.response_time, params, NUMPY, brake_leader)
    sup = np.where(gap > params.min_headway, sup, -np.inf)
    return np.asarray(np.where(absent, np.inf, sup))


@dataclasses.dataclass(frozen=True)
class Envelopes:
    """The admissible acceleration envelope ``[., a*_min)`` of each action of A (all ``S + (3,)``, by action code).

    Fields:
        upper: a*_min over the leaders of the lanes the action occupies: KL the source lane's leader, CL
            (CR) the source and the left (right) leader. +inf on a free road. [m/s^2]
        worst_role: int64, the :class:`Role` of the leader that attains ``upper`` (the source leader on a tie).
    """

    upper: np.ndarray
    worst_role: np.ndarray


def admissible_envelopes(
    gap: np.ndarray, speed: np.ndarray, leader_speed: np.ndarray, params: ShieldParams, brake_leader: Any = None
) -> Envelopes:
    """Per-action envelope upper ends from the per-leader a* (:func:`leader_sup_acceleration`) of roles 0..2.

    ``upper[KL] = a*_source``, ``upper[CL] = min(a*_source, a*_left)``, ``upper[CR] = min(a*_source, a*_right)``.

    Args:
        gap: ``S + (5,)`` lowest gaps, +inf where absent. [m]
        speed: ``S`` ego speed. [m/s]
        leader_speed: ``S + (5,)`` lowest neighbour speeds. [m/s]
        brake_leader: ``S + (3,)`` (broadcastable) leader bounds b_l (``_Rows.leader_brake``); None: b_other. [m/s^2]
    """
    sup = leader_sup_acceleration(gap[..., :3], speed, leader_speed[..., :3], params, brake_leader)
    source, left, right = sup[..., Role.LEADER_SOURCE], sup[..., Role.LEADER_LEFT], sup[..., Role.LEADER_RIGHT]
    upper = np.stack([source, np.minimum(source, left), np.minimum(source, right)], axis=-1)
    worst_role = np.stack(
        [
            np.full(np.shape(source), int(Role.LEADER_SOURCE), dtype=np.int64),
            np.where(left < source, Role.LEADER_LEFT, Role.LEADER_SOURCE),
            np.where(right < source, Role.LEADER_RIGHT, Role.LEADER_SOURCE),
        ],
        axis=-1,
    ).astype(np.int64)
    return Envelopes(upper=upper, worst_role=worst_role)


def admits_normal_range(upper: np.ndarray, params: ShieldParams) -> np.ndarray:
    """The envelope admits the normal range: ``a*_min - δ >= -b_normal`` (δ = ``ACCEL_MARGIN``)."""
    return np.asarray(upper - ACCEL_MARGIN >= -params.brake_normal)


def gap_exceeds_safe_distance(
    gap: Any, ego_distance: Any, leader_stop: Any, params: ShieldParams, margin: Any = 0
) -> Any:
    """:func:`cavshield.shield.safe_distance.is_safe_distance` with the ego's distance to a standstill precomputed.

    ``gap > D_s + max(ego_distance - leader_stop, 0) + margin``: the same float operations in the same
    order as ``is_safe_distance`` (so bit-identical results; tested), with ``ego_distance`` from
    :func:`cavshield.shield.safe_distance.distance_accelerate_then_brake` computed once per ego instead of once per
    leader, and ``leader_stop = stopping_distance(v_l, b_l)`` (b_l: the leader's bound, b_other by default).
    """
    return gap > params.min_headway + np.maximum(ego_distance - leader_stop, 0 * ego_distance) + margin


@dataclasses.dataclass(frozen=True)
class _Leaders:
    """The forward neighbours (roles 0..2) prepared once per ego for the distance checks (``S + (3,)``).

    Fields:
        present: bool, a leader exists.
        gap: lowest gap, ``_ABSENT_GAP`` where absent. [m]
        stop: the leader's worst-case distance to a standstill ``v_l^2 / (2 b_l)`` (b_l = ``_Rows.leader_brake``). [m]
    """

    present: np.ndarray
    gap: np.ndarray
    stop: np.ndarray


def _leaders(rows: _Rows, params: ShieldParams) -> _Leaders:
    """The forward neighbours of ``rows`` at their worst case (lowest gap, lowest speed)."""
    present = np.isfinite(rows.gap[..., :3])
    return _Leaders(
        present=present,
        gap=np.where(present, rows.gap[..., :3], _ABSENT_GAP),
        stop=np.asarray(stopping_distance(rows.leader_speed[..., :3], rows.leader_brake, NUMPY)),
    )


def lane_change_leader_rule(rows: _Rows, leaders: _Leaders, params: ShieldParams) -> np.ndarray:
    """Rule 1 per leader role (``S + (3,)``): braking at -b_normal for ``T_lc + ρ``, then at b_ego, is safe.

    Bit-identical to :func:`cavshield.shield.lane_change.lane_change_leader_safe` with ``numeric_margin``
    (the ego's distance is hoisted: :func:`gap_exceeds_safe_distance`); true where the leader is absent.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        distance = ego_distance_to_standstill(
            rows.speed,
            -params.brake_normal,
            params.lane_change_duration + params.response_time,
            params,
            NUMPY,
        )
        holds = gap_exceeds_safe_distance(leaders.gap, distance[..., None], leaders.stop, params, params.numeric_margin)
    return np.asarray(holds | ~leaders.present)


def cut_in_rule(rows: _Rows, params: ShieldParams) -> np.ndarray:
    """Rule 2 per follower role (``S + (2,)``: FOLLOWER_LEFT, FOLLOWER_RIGHT): the RSS cut-in rule
    (:func:`cavshield.shield.lane_change.is_safe_cut_in` with ``numeric_margin``, follower at its highest speed),
    or, for a shielded CAV follower (``_Rows.follower_shielded`` and ``params.shielded_followers``), rule 2'
    (:func:`cavshield.shield.lane_change.is_safe_cut_in_shielded`); true where the follower is absent. The ego
    is at the lower end of its speed box (``_Rows.speed_lo``)."""
    present = np.isfinite(rows.gap[..., 3:])
    gap = np.where(present, rows.gap[..., 3:], _ABSENT_GAP)
    speed = rows.speed if rows.speed_lo is None else rows.speed_lo
    with np.errstate(invalid="ignore", over="ignore"):
        holds = follower_rule_holds(
            gap,
            speed[..., None],
            rows.follower_speed[..., 3:],
            rows.follower_shielded,
            params,
            NUMPY,
            params.numeric_margin,
        )
    return np.asarray(holds | ~present)


def _reason(constraint: Constraint, role: int = NO_ROLE) -> int:
    """One reason code as a Python int (:func:`reason_code`)."""
    return int(reason_code(constraint, role))


def keep_lane_rejection(rows: _Rows, envelopes: Envelopes, params: ShieldParams) -> np.ndarray:
    """Why KL is unsafe, as a reason code ``S`` (0: KL is safe); the first failing constraint in this order:

    row outside the domain (``NON_FINITE``); a lane change is running (``BUSY``); the envelope w.r.t. the
    source lane's leader does not admit the normal range (``ENVELOPE (LEADER_SOURCE)``).
    """
    return np.asarray(
        np.select(
            [
                ~rows.ok,
                rows.running != Behaviour.KL,
                ~admits_normal_range(envelopes.upper[..., Behaviour.KL], params),
            ],
            [
                _reason(Constraint.NON_FINITE),
                _reason(Constraint.BUSY),
                _reason(Constraint.ENVELOPE, Role.LEADER_SOURCE),
            ],
            0,
        )
    )


#: Per lane change: target lane offset, target-lane leader and follower roles.
_LANE_CHANGE_ROLES = {
    Behaviour.CL: (-1, Role.LEADER_LEFT, Role.FOLLOWER_LEFT),
    Behaviour.CR: (+1, Role.LEADER_RIGHT, Role.FOLLOWER_RIGHT),
}


def lane_change_rejection(
    action: Behaviour,
    rows: _Rows,
    envelopes: Envelopes,
    rule1: np.ndarray,
    rule2: np.ndarray,
    params: ShieldParams,
) -> np.ndarray:
    """Why the lane change ``action`` (CL or CR) is unsafe, as a reason code ``S`` (0: safe, up to rule 4).

    The first failing constraint in this order: row outside the domain (``NON_FINITE``); another change
    is running (``BUSY``); and, for a new change, (3) the target lane does not exist (``NO_LANE``); the
    envelope over the source and target leaders does not admit the normal range (``ENVELOPE``, with the
    leader attaining a*_min; also checked for the running change itself); rule 1 w.r.t. the source, then
    the target leader (``LANE_CHANGE_LEADER``); rule 2 w.r.t. the target-lane follower (``CUT_IN``).

    Args:
        rule1: ``S + (3,)`` from :func:`lane_change_leader_rule`.
        rule2: ``S + (2,)`` from :func:`cut_in_rule`.
    """
    offset, lead_role, follower_role = _LANE_CHANGE_ROLES[action]
    changing = rows.running != Behaviour.KL
    new = ~changing
    target = rows.lane + offset
    return np.asarray(
        np.select(
            [
                ~rows.ok,
                changing & (rows.running != action),
                new & ((target < 0) | (target >= rows.n_lanes)),
                ~admits_normal_range(envelopes.upper[..., action], params),
                new & ~rule1[..., Role.LEADER_SOURCE],
                new & ~rule1[..., lead_role],
                new & ~rule2[..., follower_role - Role.FOLLOWER_LEFT],
            ],
            [
                _reason(Constraint.NON_FINITE),
                _reason(Constraint.BUSY),
                _reason(Constraint.NO_LANE),
                reason_code(Constraint.ENVELOPE, envelopes.worst_role[..., action]),
                _reason(Constraint.LANE_CHANGE_LEADER, Role.LEADER_SOURCE),
                _reason(Constraint.LANE_CHANGE_LEADER, lead_role),
                _reason(Constraint.CUT_IN, follower_role),
            ],
            0,
        )
    )


def select_action(safe: np.ndarray, proposed: np.ndarray) -> np.ndarray:
    """Φ's choice ``S`` (int64): the proposal if safe, else the first safe action in :data:`FALLBACK_ORDER`, else ES.

    Args:
        safe: bool ``S + (3,)``, which of KL, CL, CR is safe.
        proposed: int64 ``S``, the proposed action code.
    """
    actions = np.arange(NUM_PROPOSABLE)
    rank = np.where(actions == proposed[..., None], 0, _FALLBACK_RANK)
    rank = np.where(safe, rank, NUM_PROPOSABLE + 1)
    choice = np.argmin(rank, axis=-1)
    return np.where(np.any(safe, axis=-1), choice, Behaviour.ES).astype(np.int64)


def verify_lane_changes(
    behaviour: np.ndarray,
    reason: np.ndarray,
    rows: _Rows,
    inputs: ShieldInput,
    verifier: LaneChangeVerifier,
    skip: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rule 4: ask ``verifier`` about the new lane changes Φ would execute; a rejection (reason ``MPC``)
    re-runs :func:`select_action`, at most twice (CL and CR are each verified at most once per ego).
    ``skip``: bool ``S``, egos whose change already carries a verified plan (:func:`plan_refused_lane_changes`).

    Returns:
        ``(behaviour, reason)`` after the verification (``reason`` is a new array).
    """
    shape = behaviour.shape
    reason = reason.copy()
    changing = rows.running != Behaviour.KL
    verified = np.zeros(shape + (NUM_PROPOSABLE,), dtype=bool)
    for _ in range(2):
        todo = ((behaviour == Behaviour.CL) | (behaviour == Behaviour.CR)) & ~changing
        if skip is not None:
            todo &= ~skip
        todo &= ~np.take_along_axis(verified, np.minimum(behaviour, 2)[..., None], -1)[..., 0]
        if not np.any(todo):
            break
        for action in (Behaviour.CL, Behaviour.CR):
            idx = np.flatnonzero(todo & (behaviour == action))
            if idx.size == 0:
                continue
            accepted = np.asarray(verifier(idx, inputs, int(action)), dtype=bool)
            flat_reason = reason[..., action].reshape(-1)
            flat_reason[idx[~accepted]] = _reason(Constraint.MPC)
            reason[..., action] = flat_reason.reshape(shape)
            flat_verified = verified[..., action].reshape(-1)
            flat_verified[idx] = True
            verified[..., action] = flat_verified.reshape(shape)
        behaviour = select_action(reason == 0, rows.proposed)
    return behaviour, reason


def plan_refused_lane_changes(
    rows: _Rows, reason: np.ndarray, planner: LaneChangePlannerFn
) -> tuple[np.ndarray, np.ndarray]:
    """Rule 1': a proposed CL / CR that only rule 1 refused (reason ``LANE_CHANGE_LEADER``, a new change) is
    safe if ``planner`` finds a plan that passes the per-step check
    (:func:`cavshield.shield.lane_change_plan.plan_passes_per_step`; executed as a commitment, re-checked at
    every step, ES as the fallback: Lemma L17). Φ's rule 2 is not evaluated for such a proposal (its reason
    is rule 1's); the per-step check contains it at step 0, through the same
    :func:`cavshield.shield.lane_change.follower_rule_holds` (rule 2' for a shielded CAV follower included).

    Returns:
        ``(reason, planned)``: a new reason array with 0 where a plan was accepted, and bool ``S`` planned.
    """
    reason = reason.copy()
    planned = np.zeros(rows.speed.shape, dtype=bool)
    for action in (Behaviour.CL, Behaviour.CR):
        _, lead_role, _ = _LANE_CHANGE_ROLES[action]
        refused = (reason[..., action] == _reason(Constraint.LANE_CHANGE_LEADER, Role.LEADER_SOURCE)) | (
            reason[..., action] == _reason(Constraint.LANE_CHANGE_LEADER, lead_role)
        )
        refused &= rows.ok & (rows.proposed == action) & (rows.running == Behaviour.KL)
        idx = np.flatnonzero(refused)
        if idx.size == 0:
            continue
        accepted = np.asarray(planner(idx, rows, int(action)), dtype=bool)
        flat = reason[..., action].reshape(-1)
        flat[idx[accepted]] = 0
        reason[..., action] = flat.reshape(rows.speed.shape)
        flat_planned = planned.reshape(-1)
        flat_planned[idx[accepted]] = True
    return reason, planned


def occupied_lanes(behaviour: np.ndarray, running: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether the executed behaviour occupies the left / the right lane (``S`` each); ES keeps the lanes
    of a running change (it brakes, the lateral motion goes on)."""
    left = (behaviour == Behaviour.CL) | ((behaviour == Behaviour.ES) & (running == Behaviour.CL))
    right = (behaviour == Behaviour.CR) | ((behaviour == Behaviour.ES) & (running == Behaviour.CR))
    return left, right


def executed_envelope_upper(envelopes: Envelopes, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """a*_min over the leaders of the occupied lanes ``S``: the CL, CR or KL envelope. [m/s^2]"""
    upper = envelopes.upper
    return np.where(left, upper[..., Behaviour.CL], np.where(right, upper[..., Behaviour.CR], upper[..., Behaviour.KL]))


def applied_acceleration(
    behaviour: np.ndarray, desired: np.ndarray, upper: np.ndarray, params: ShieldParams
) -> np.ndarray:
    """The acceleration clip ``S`` [m/s^2]: :func:`cavshield.shield.emergency.normal_range_acceleration` for an
    action of A, :func:`cavshield.shield.emergency.emergency_acceleration` for ES (``upper`` = a*_min)."""
    return np.where(
        behaviour == Behaviour.ES,
        emergency_acceleration(desired, upper, params),
        normal_range_acceleration(desired, upper, params),
    )


def passes_recheck(
    accel: np.ndarray,
    rows: _Rows,
    leaders: _Leaders,
    left: np.ndarray,
    right: np.ndarray,
    params: ShieldParams,
) -> np.ndarray:
    """The float re-check ``S``: ``accel >= -b_ego`` and, held for ρ, safe (``is_safe_distance`` plus
    ``numeric_margin``) w.r.t. the leader of every occupied lane; false on rows outside the domain."""
    with np.errstate(invalid="ignore", over="ignore"):
        distance = ego_distance_to_standstill(rows.speed, accel, params.response_time, params, NUMPY)
        passes = gap_exceeds_safe_distance(
            leaders.gap, distance[..., None], leaders.stop, params, params.numeric_margin
        )
    passes[..., Role.LEADER_SOURCE] |= ~leaders.present[..., Role.LEADER_SOURCE]
    passes[..., Role.LEADER_LEFT] |= ~leaders.present[..., Role.LEADER_LEFT] | ~left
    passes[..., Role.LEADER_RIGHT] |= ~leaders.present[..., Role.LEADER_RIGHT] | ~right
    return np.all(passes, axis=-1) & (accel >= -params.brake_ego) & rows.ok


def _execute(
    behaviour: np.ndarray, rows: _Rows, envelopes: Envelopes, leaders: _Leaders, params: ShieldParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(accel, upper, passes)`` of a behaviour: its acceleration clip, the envelope used, the re-check."""
    left, right = occupied_lanes(behaviour, rows.running)
    upper = executed_envelope_upper(envelopes, left, right)
    accel = applied_acceleration(behaviour, rows.desired, upper, params)
    return accel, upper, passes_recheck(accel, rows, leaders, left, right, params)


def demote_to_emergency(behaviour: np.ndarray, reason: np.ndarray, demote: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ES where ``demote`` (an action of A whose acceleration failed :func:`passes_recheck`), recording
    ``ACCEL_RECHECK`` as that action's reason (where it has none yet). Returns new ``(behaviour, reason)``."""
    reason = reason.copy()
    failed = np.minimum(behaviour, 2)
    for action in range(NUM_PROPOSABLE):
        fresh = demote & (failed == action) & (reason[..., action] == 0)
        reason[..., action] = np.where(fresh, _reason(Constraint.ACCEL_RECHECK), reason[..., action])
    return np.where(demote, Behaviour.ES, behaviour), reason


def map_actions(
    inputs: ShieldInput,
    params: ShieldParams,
    *,
    check: bool = True,
    lane_change_verifier: LaneChangeVerifier | None = None,
    backend: str | None = None,
    lane_change_planner: LaneChangePlannerFn | None = None,
) -> ShieldDecision:
    """Φ over a batch of egos (semantics: module docstring).

    Args:
        inputs: the egos, their neighbours' boxes and their proposals.
        params: shield parameters.
        check: validate ``inputs`` and raise ``ValueError`` naming the bad field (checked API); with
            ``False`` (simulator fast path) bad rows are never certified and get ES.
        lane_change_verifier: optional rule-4 verifier (e.g. :meth:`cavshield.shield.mpc.LaneChangeMPC.verifier`),
            called only for the lane changes that Φ would otherwise execute.
        backend: ``"numpy"`` (the reference: the steps of this module), ``"numba"`` (the compiled kernel
            :func:`cavshield.shield.compiled.map_actions_compiled`, bit-identical), or None: numba when it is
            installed and ``CAVSHIELD_NO_NUMBA`` is not set (:func:`cavshield.shield.compiled.default_backend`).
        lane_change_planner: optional planner of the proposals that rule 1 refuses (Φ then runs the numpy path,
            as it does with ``inputs.speed_error`` or ``params.actuation_delay > 0``)
            (:func:`plan_refused_lane_changes`; e.g. :meth:`cavshield.shield.lane_change_plan.LaneChangePlanner.refused_planner`).

    Returns:
        :class:`ShieldDecision`.
    """
    from cavshield.shield import compiled  # numpy-only module; it imports numba only when compiling

    if check:
        validate_input(inputs)
    if (
        compiled.resolve_backend("map_actions", backend) == "numba"
        and lane_change_planner is None
        and inputs.speed_error is None
        and params.actuation_delay == 0
    ):  # the kernel covers the ideal own state; plans, own-speed error and δ > 0 take the numpy path
        return compiled.map_actions_compiled(inputs, params, lane_change_verifier)
    rows = worst_case_rows(inputs, params)
    envelopes = admissible_envelopes(rows.gap, rows.speed, rows.leader_speed, params, rows.leader_brake)
    leaders = _leaders(rows, params)
    rule1, rule2 = lane_change_leader_rule(rows, leaders, params), cut_in_rule(rows, params)

    # Which actions of A are safe: reason 0.
    reason = np.empty(rows.speed.shape + (NUM_PROPOSABLE,), dtype=np.int64)
    reason[..., Behaviour.KL] = keep_lane_rejection(rows, envelopes, params)
    for action in (Behaviour.CL, Behaviour.CR):
        reason[..., action] = lane_change_rejection(action, rows, envelopes, rule1, rule2, params)
    planned = None
    if lane_change_planner is not None:
        reason, planned = plan_refused_lane_changes(rows, reason, lane_change_planner)
    behaviour = select_action(reason == 0, rows.proposed)
    if lane_change_verifier is not None:
        behaviour, reason = verify_lane_changes(behaviour, reason, rows, inputs, lane_change_verifier, planned)

    # The applied acceleration; an action whose acceleration fails the float re-check becomes ES.
    accel, upper, passes = _execute(behaviour, rows, envelopes, leaders, params)
    demote = (behaviour != Behaviour.ES) & ~passes
    if np.any(demote):
        behaviour, reason = demote_to_emergency(behaviour, reason, demote)
        accel, upper, passes = _execute(behaviour, rows, envelopes, leaders, params)

    # ES whose acceleration is not certified (empty envelope, or a failed re-check) brakes at -b_ego.
    ok = rows.ok
    envelope_nonempty = (upper - ACCEL_MARGIN > -params.brake_ego) & ok
    accel = np.where((behaviour == Behaviour.ES) & ~(passes & envelope_nonempty), -params.brake_ego, accel)
    behaviour = np.where(ok, behaviour, Behaviour.ES).astype(np.int64)
    emergency = behaviour == Behaviour.ES
    accel = np.where(ok, accel, -params.brake_ego)
    return ShieldDecision(
        behaviour=behaviour,
        accel=accel.astype(np.float64),
        emergency=emergency,
        changed=behaviour != rows.proposed,
        accel_lower=np.where(emergency, -params.brake_ego, -params.brake_normal).astype(np.float64),
        accel_upper=np.where(ok, np.minimum(params.accel_max, upper), -np.inf).astype(np.float64),
        envelope_nonempty=envelope_nonempty,
        safe=(reason == 0) & ok[..., None],
        reason=reason,
    )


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
