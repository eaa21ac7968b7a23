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

Steps (:func:`map_actions` composes them in this order), deciding which actions of A are safe in
:mod:`cavshield.shield.phi_rules`: ``worst_case_rows`` (arrays, worst cases, the domain check),
``admissible_envelopes`` (a*_min per action of A), ``lane_change_leader_rule`` and ``cut_in_rule`` (rules 1,
2), ``keep_lane_rejection`` and ``lane_change_rejection`` (why an action is unsafe; 0 = safe); then, in this
module, choosing and executing one: :func:`select_action` (proposal, fallback order, ES),
:func:`verify_lane_changes` (rule 4), :func:`plan_refused_lane_changes` (rule 1'),
:func:`applied_acceleration` (the acceleration clip), :func:`passes_recheck` (the float re-check) and
:func:`demote_to_emergency` (an action that fails it becomes ES).

The input and decision types (:class:`cavshield.shield.phi_types.ShieldInput`, ``ShieldDecision``, the
roles and the rejection reason codes ``constraint << 3 | role``) are in :mod:`cavshield.shield.phi_types`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cavshield.shield.actions import NUM_PROPOSABLE, Behaviour
from cavshield.shield.emergency import ACCEL_MARGIN, emergency_acceleration, normal_range_acceleration
from cavshield.shield.ops import NUMPY
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_rules import (
    _LANE_CHANGE_ROLES,
    Envelopes,
    _Leaders,
    _leaders,
    _reason,
    _Rows,
    admissible_envelopes,
    cut_in_rule,
    gap_exceeds_safe_distance,
    keep_lane_rejection,
    lane_change_leader_rule,
    lane_change_rejection,
    worst_case_rows,
)
from cavshield.shield.phi_types import Constraint, Role, ShieldDecision, ShieldInput, validate_input
from cavshield.shield.safe_distance import ego_distance_to_standstill

#: Signature of the optional lane-change verifier: ``(indices, inputs, action_code) -> accepted``;
#: ``indices`` are flat indices into the batch of the egos to verify, ``accepted`` a bool array.
LaneChangeVerifier = Callable[[np.ndarray, "ShieldInput", int], np.ndarray]
#: Signature of the optional planner of refused lane changes: ``(indices, rows, action_code) -> accepted``;
#: ``rows`` are the worst-case rows (:func:`worst_case_rows`) of the whole batch, ``indices`` flat indices of
#: the egos whose proposal ``action_code`` rule 1 refused (:func:`plan_refused_lane_changes`).
LaneChangePlannerFn = Callable[[np.ndarray, "_Rows", int], np.ndarray]


# --- Φ, step by step ------------------------------------------------------------------------------
# map_actions composes the functions below in the order of the definition (module docstring):
# rows → admissible envelopes → which actions of A are safe (KL, lane changes, rule 4) → selection
# (proposal, then FALLBACK_ORDER, else ES) → applied acceleration → float re-check (failures → ES).

#: Φ's fallback order: after an unsafe proposal the other actions of A are tried in this order.
FALLBACK_ORDER = (Behaviour.KL, Behaviour.CL, Behaviour.CR)
#: Rank of each action code in :data:`FALLBACK_ORDER` plus one (rank 0 is the proposal's).
_FALLBACK_RANK = 1 + np.argsort(np.asarray(FALLBACK_ORDER, dtype=np.int64))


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
            (:func:`plan_refused_lane_changes`; e.g. :meth:`cavshield.shield.lane_change_planner.LaneChangePlanner.refused_planner`).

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
