"""The steps of Φ that decide which actions of A are safe (``docs/design.md`` "Safe action mapping Φ").

In the order :func:`cavshield.shield.mapping.map_actions` composes them: :func:`worst_case_rows` (the inputs
as arrays, each neighbour at its worst case: a leader at its lowest gap and lowest speed, a follower at its
lowest gap and highest speed; the domain check), :func:`admissible_envelopes` (a*_min per action of A over
the leaders of the lanes it occupies: KL the source leader, CL / CR the source and the target leader),
:func:`lane_change_leader_rule` (rule 1: braking at -b_normal for T_lc + ρ, then at b_ego, is safe) and
:func:`cut_in_rule` (rule 2: the RSS cut-in rule, or rule 2' for a shielded CAV follower), then
:func:`keep_lane_rejection` and :func:`lane_change_rejection`: why an action is unsafe, as a reason code
(0 = safe). Every predicate is the shield's float formula with ``numeric_margin``
(:mod:`cavshield.shield.safe_distance`, :mod:`cavshield.shield.lane_change`), with the ego's distance to a
standstill computed once per ego (:func:`gap_exceeds_safe_distance`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cavshield.shield.actions import NUM_PROPOSABLE, Behaviour
from cavshield.shield.emergency import ACCEL_MARGIN
from cavshield.shield.lane_change import follower_rule_holds
from cavshield.shield.ops import NUMPY
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import NO_ROLE, Constraint, Role, ShieldInput, reason_code
from cavshield.shield.safe_distance import (
    ego_distance_to_standstill,
    leader_brake_bound,
    max_safe_acceleration,
    stopping_distance,
)
from cavshield.shield.uncertainty import own_speed_bounds
from cavshield.shield.visibility import phantom_leader

#: Placeholder gap for absent neighbours inside the formulas (their a* is then replaced by +inf). [m]
_ABSENT_GAP = 1e9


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
