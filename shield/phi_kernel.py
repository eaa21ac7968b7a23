"""Scalar kernels of Φ (:func:`cavshield.shield.mapping.map_actions`), one ego per loop iteration, for numba.

This module imports nothing but ``math`` and numpy: :func:`cavshield.shield.compiled.phi_kernels` compiles
it with numba on first use (``import cavshield.shield`` never loads numba). The numpy functions of
:mod:`cavshield.shield.mapping` are the reference; every function here repeats their float operations in
the same order, with numpy's NaN and signed-zero rules for ``maximum`` / ``minimum`` (:func:`_maximum`), so
that the compiled decision is bit-identical to the reference (tested with hypothesis, every rejection
reason and ES included). The steps map one to one:

=============================================  ===================================================
kernel                                         reference (:mod:`cavshield.shield.mapping`)
=============================================  ===================================================
``ok`` / sanitising in :func:`phi_rows`         ``worst_case_rows`` (``_row_ok``, ``phantom_leader``)
:func:`_sup_acceleration`                      ``leader_sup_acceleration`` (``max_safe_acceleration``)
:func:`_distance_accelerate_then_brake`        ``safe_distance.distance_accelerate_then_brake``
:func:`_gap_exceeds`                           ``gap_exceeds_safe_distance`` (rule 1, the re-check)
:func:`_cut_in_holds`                          ``cut_in_rule`` (``is_safe_cut_in``)
:func:`_shielded_cut_in_holds`                 ``cut_in_rule`` (``is_safe_cut_in_shielded``, rule 2')
reason codes in :func:`phi_rows`               ``keep_lane_rejection``, ``lane_change_rejection``
:func:`_select`                                ``select_action``
:func:`_execute`                               ``_execute`` (the acceleration clip and the re-check)
=============================================  ===================================================

Parameters travel as one float64 vector (:func:`param_vector`, indices ``P_*``) so that the compiled code
does not depend on the :class:`cavshield.shield.params.ShieldParams` class.

The helpers are called through the ``*_nb`` names: they are the plain functions until the loader replaces
them with their compiled dispatchers (the pattern of ``cavshield.env.sensing.occlusion``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cavshield.shield.emergency import ACCEL_MARGIN
from cavshield.shield.params import ShieldParams

#: Indices into the parameter vector of :func:`param_vector`.
(
    P_RHO,
    P_DS,
    P_B_EGO,
    P_B_OTHER,
    P_B_NORMAL,
    P_A_MAX,
    P_A_OTHER,
    P_T_LC,
    P_RHO_F,
    P_B_F,
    P_D_F,
    P_MARGIN,
    P_DELTA,
    P_SHIELDED_FOLLOWERS,
) = range(14)

#: Placeholder gap of an absent neighbour inside the formulas (``mapping._ABSENT_GAP``). [m]
ABSENT_GAP = 1e9
#: Behaviour codes (``cavshield.shield.actions.Behaviour``).
KL, CL, CR, ES = 0, 1, 2, 3
#: Reason codes ``constraint << 3 | role`` (``mapping.reason_code``): constraint numbers of ``mapping.Constraint``.
R_NON_FINITE = 1 << 3 | 7
R_NO_LANE = 2 << 3 | 7
R_ENVELOPE = 3 << 3
R_LANE_CHANGE_LEADER = 4 << 3
R_CUT_IN = 5 << 3
R_BUSY = 7 << 3 | 7
R_ACCEL_RECHECK = 8 << 3 | 7
#: ``mode`` of :func:`phi_rows`: all of Φ; only the reasons and the selection; Φ from given reasons on.
MODE_FULL, MODE_REASONS, MODE_FROM_REASONS = 0, 1, 2


def param_vector(params: ShieldParams) -> np.ndarray:
    """The float64 parameter vector the kernels read (indices ``P_*``; δ = ``ACCEL_MARGIN``)."""
    return np.array(
        [
            params.response_time,
            params.min_headway,
            params.brake_ego,
            params.brake_other,
            params.brake_normal,
            params.accel_max,
            params.accel_other_max,
            params.lane_change_duration,
            params.follower_response_time,
            params.follower_brake,
            params.follower_min_headway,
            params.numeric_margin,
            ACCEL_MARGIN,
            1.0 if params.shielded_followers else 0.0,
        ],
        dtype=np.float64,
    )


def _maximum(a: float, b: float) -> float:
    """``np.maximum`` of two floats: NaN if either is NaN, else ``a`` if ``a > b`` else ``b`` (ties give ``b``)."""
    if a != a:
        return a
    return a if a > b else b


def _minimum(a: float, b: float) -> float:
    """``np.minimum`` of two floats: NaN if either is NaN, else ``a`` if ``a < b`` else ``b`` (ties give ``b``)."""
    if a != a:
        return a
    return a if a < b else b


def _distance_accelerate_then_brake(speed: float, accel: float, duration: float, brake: float) -> float:
    """``safe_distance.distance_accelerate_then_brake`` of one ego [m] (same operations, same order)."""
    speed_end = speed + accel * duration
    if speed_end >= 0:
        return duration * (speed + speed_end) / 2 + speed_end * speed_end / (2 * brake)
    return speed * speed / (2 * (0 - accel))


def _gap_exceeds(gap: float, distance: float, leader_stop: float, min_headway: float, margin: float) -> bool:
    """``mapping.gap_exceeds_safe_distance``: ``gap > D_s + max(distance - leader_stop, 0 distance) + margin``."""
    return gap > min_headway + _maximum_nb(distance - leader_stop, 0 * distance) + margin


def _sup_acceleration(gap: float, speed: float, leader_stop: float, p: np.ndarray) -> float:
    """``mapping.leader_sup_acceleration`` of one leader [m/s^2] (+inf absent, -inf at gap <= D_s).

    ``leader_stop`` is the leader's ``stopping_distance(v_l, b_l)`` (the same value the reference computes
    inside ``distance_budget``; the sanitised ``v_l`` is always finite).
    """
    if not math.isfinite(gap):
        return math.inf
    rho, b_ego = p[P_RHO], p[P_B_EGO]
    budget = gap - p[P_DS] + leader_stop
    half_b_tau = b_ego * rho / 2
    if budget >= rho * speed / 2:
        x = half_b_tau * half_b_tau + 2 * b_ego * (budget - rho * speed / 2)
        speed_end = (0 - half_b_tau) + math.sqrt(_maximum_nb(x, 0.0))
        sup = (speed_end - speed) / rho
    elif budget > 0:
        sup = 0 - speed * speed / (2 * budget)
    else:
        sup = 0 - (speed + 1) / rho - b_ego
    return sup if gap > p[P_DS] else -math.inf


def _cut_in_holds(gap: float, speed: float, follower_speed: float, p: np.ndarray) -> bool:
    """``mapping.cut_in_rule`` for one follower role: the RSS cut-in rule with ``numeric_margin`` (true if absent)."""
    if not math.isfinite(gap):
        return True
    rear = _distance_accelerate_then_brake_nb(follower_speed, p[P_A_OTHER], p[P_RHO_F], p[P_B_F])
    front = speed * speed / (2 * p[P_B_EGO])
    distance = _maximum_nb(rear - front, 0 * rear)
    return gap > p[P_D_F] + distance + p[P_MARGIN]


def _shielded_cut_in_holds(gap: float, speed: float, follower_speed: float, p: np.ndarray) -> bool:
    """``mapping.cut_in_rule``'s rule 2' for one shielded follower: the follower's KL predicate at a_max (true if
    absent)."""
    if not math.isfinite(gap):
        return True
    distance = _distance_accelerate_then_brake_nb(follower_speed, p[P_A_MAX], p[P_RHO], p[P_B_EGO])
    stop = speed * speed / (2 * p[P_B_OTHER])
    return _gap_exceeds_nb(gap, distance, stop, p[P_DS], p[P_MARGIN])


def _select(r0: int, r1: int, r2: int, proposed: int) -> int:
    """``mapping.select_action`` of one ego: the proposal if safe, else KL, CL, CR in turn, else ES."""
    best, best_rank = ES, 4
    for action in range(3):
        r = r0 if action == 0 else (r1 if action == 1 else r2)
        if r != 0:
            continue
        rank = 0 if action == proposed else action + 1
        if rank < best_rank:
            best, best_rank = action, rank
    return best


def _execute(
    behaviour: int,
    running: int,
    speed: float,
    desired: float,
    upper: np.ndarray,
    lead_gap: np.ndarray,
    lead_stop: np.ndarray,
    lead_present: np.ndarray,
    ok: bool,
    p: np.ndarray,
) -> tuple[float, float, bool]:
    """``mapping._execute`` of one ego: ``(accel, upper, passes)`` of ``behaviour`` (clip, envelope, re-check)."""
    left = behaviour == CL or (behaviour == ES and running == CL)
    right = behaviour == CR or (behaviour == ES and running == CR)
    up = upper[1] if left else (upper[2] if right else upper[0])
    delta = p[P_DELTA]
    if behaviour == ES:
        brake = 0 * desired - p[P_B_EGO]
        capped = _minimum_nb(desired, up - delta)
        accel = _maximum_nb(brake, capped) if up - delta > brake else brake
    else:
        cap = _minimum_nb(0 * desired + p[P_A_MAX], up - delta)
        accel = _maximum_nb(0 * desired - p[P_B_NORMAL], _minimum_nb(desired, cap))
    passes = ok and accel >= -p[P_B_EGO]
    distance = math.nan  # the ego's distance to a standstill under ``accel``, computed on first use
    for r in range(3):
        if not passes or not lead_present[r] or (r == 1 and not left) or (r == 2 and not right):
            continue
        if distance != distance:
            distance = _distance_accelerate_then_brake_nb(speed, accel, p[P_RHO], p[P_B_EGO])
        if not _gap_exceeds_nb(lead_gap[r], distance, lead_stop[r], p[P_DS], p[P_MARGIN]):
            passes = False
    return accel, up, passes


def phi_rows(
    speed: Any,
    desired: Any,
    lane: Any,
    n_lanes: Any,
    proposed: Any,
    running: Any,
    gap_lo: Any,
    gap_hi: Any,
    v_lo: Any,
    v_hi: Any,
    has_brake: Any,
    brake_declared: Any,
    has_visible: Any,
    visible: Any,
    has_shielded: Any,
    shielded: Any,
    p: Any,
    mode: Any,
    behaviour: Any,
    accel: Any,
    emergency: Any,
    changed: Any,
    accel_lower: Any,
    accel_upper: Any,
    envelope_nonempty: Any,
    safe: Any,
    reason: Any,
) -> None:  # pragma: no cover - compiled by numba (the bit-identity tests run it)
    """Φ over ``n`` flat egos (``speed (n,)``, boxes ``(n, 5)``, ``brake_declared (n, 5)``, ``visible (n, 3)``,
    ``shielded (n, 5)`` bool: ``ShieldInput.follower_shielded``).

    Writes the fields of :class:`cavshield.shield.mapping.ShieldDecision` into the output arrays. ``mode``:
    :data:`MODE_FULL` all of Φ; :data:`MODE_REASONS` only ``reason`` and the selected ``behaviour`` (before the
    re-check), for rule 4 (the MPC verifier, asked in Python); :data:`MODE_FROM_REASONS` reads the ``(n, 3)``
    ``reason`` array (as rule 4 left it) instead of computing it and goes on from :func:`_select`.
    """
    n = speed.shape[0]
    g = np.empty(5)
    vl = np.empty(5)
    vh = np.empty(5)
    b_l = np.empty(3)
    sup = np.empty(3)
    upper = np.empty(3)
    worst = np.zeros(3, dtype=np.int64)
    lead_gap = np.empty(3)
    lead_stop = np.empty(3)
    lead_present = np.zeros(3, dtype=np.bool_)
    rs = np.zeros(3, dtype=np.int64)
    b_ego, b_other = p[P_B_EGO], p[P_B_OTHER]
    for i in range(n):
        # worst_case_rows: the domain check, the phantom leader, the sanitised worst cases.
        sp, de = speed[i], desired[i]
        ln, nl, pr, ru = lane[i], n_lanes[i], proposed[i], running[i]
        ok = math.isfinite(sp) and sp >= 0 and math.isfinite(de)
        ok = ok and 0 <= ln < nl and 0 <= pr < 3 and 0 <= ru < 3
        for r in range(5):
            glo, ghi, lo, hi = gap_lo[i, r], gap_hi[i, r], v_lo[i, r], v_hi[i, r]
            present = math.isfinite(glo)
            nb_ok = present and lo >= 0 and math.isfinite(hi) and lo <= hi and glo <= ghi
            if not (nb_ok or glo == math.inf):
                ok = False
            g[r], vl[r], vh[r] = glo, lo, hi
        if has_visible:
            for k in range(3):
                if not visible[i, k] >= 0:
                    ok = False
                if visible[i, k] < g[k]:
                    g[k] = visible[i, k]
                    vl[k] = 0 * vl[k]
        if not ok:
            sp, de = 0.0, 0.0
        for r in range(5):
            if not ok:
                g[r] = math.inf
            if not (ok and math.isfinite(vl[r])):
                vl[r] = 0.0
            if not (ok and math.isfinite(vh[r])):
                vh[r] = 0.0
        for r in range(3):
            b_l[r] = b_other
            if has_brake:
                d = brake_declared[i, r]
                if d >= b_ego and d <= b_other:
                    b_l[r] = d
        # admissible_envelopes and the leaders prepared for the distance checks.
        for r in range(3):
            lead_present[r] = math.isfinite(g[r])
            lead_gap[r] = g[r] if lead_present[r] else ABSENT_GAP
            lead_stop[r] = vl[r] * vl[r] / (2 * b_l[r]) if lead_present[r] else 0.0  # read only where present
            sup[r] = _sup_acceleration_nb(g[r], sp, lead_stop[r], p)
        upper[0] = sup[0]
        upper[1] = _minimum_nb(sup[0], sup[1])
        upper[2] = _minimum_nb(sup[0], sup[2])
        worst[1] = 1 if sup[1] < sup[0] else 0
        worst[2] = 2 if sup[2] < sup[0] else 0
        if mode == MODE_FROM_REASONS:
            for a in range(3):
                rs[a] = reason[i, a]
        else:
            # keep_lane_rejection, lane_change_rejection; rules 1 and 2 are evaluated only where reached.
            admits0 = upper[0] - p[P_DELTA] >= -p[P_B_NORMAL]
            if not ok:
                rs[0] = R_NON_FINITE
            elif ru != KL:
                rs[0] = R_BUSY
            elif not admits0:
                rs[0] = R_ENVELOPE  # role LEADER_SOURCE = 0
            else:
                rs[0] = 0
            new = ru == KL
            dist1 = math.nan  # the ego's distance under rule 1's braking profile, computed on first use
            for a in range(1, 3):
                target = ln + (-1 if a == CL else 1)
                if not ok:
                    rs[a] = R_NON_FINITE
                    continue
                if (not new) and ru != a:
                    rs[a] = R_BUSY
                    continue
                if new and (target < 0 or target >= nl):
                    rs[a] = R_NO_LANE
                    continue
                if not (upper[a] - p[P_DELTA] >= -p[P_B_NORMAL]):
                    rs[a] = R_ENVELOPE | worst[a]
                    continue
                rs[a] = 0
                if not new:
                    continue
                if dist1 != dist1:
                    dist1 = _distance_accelerate_then_brake_nb(sp, -p[P_B_NORMAL], p[P_T_LC] + p[P_RHO], b_ego)
                if lead_present[0] and not _gap_exceeds_nb(lead_gap[0], dist1, lead_stop[0], p[P_DS], p[P_MARGIN]):
                    rs[a] = R_LANE_CHANGE_LEADER  # role LEADER_SOURCE = 0
                elif lead_present[a] and not _gap_exceeds_nb(lead_gap[a], dist1, lead_stop[a], p[P_DS], p[P_MARGIN]):
                    rs[a] = R_LANE_CHANGE_LEADER | a  # LEADER_LEFT = 1 for CL, LEADER_RIGHT = 2 for CR
                elif not _cut_in_holds_nb(g[2 + a], sp, vh[2 + a], p) and not (
                    has_shielded
                    and p[P_SHIELDED_FOLLOWERS] != 0
                    and shielded[i, 2 + a]
                    and _shielded_cut_in_holds_nb(g[2 + a], sp, vh[2 + a], p)
                ):
                    rs[a] = R_CUT_IN | (a + 2)  # FOLLOWER_LEFT = 3 for CL, FOLLOWER_RIGHT = 4 for CR
        beh = _select_nb(rs[0], rs[1], rs[2], pr)
        if mode == MODE_REASONS:
            behaviour[i] = beh
            for a in range(3):
                reason[i, a] = rs[a]
            continue
        # The applied acceleration; an action whose acceleration fails the re-check becomes ES.
        acc, up, passes = _execute_nb(beh, ru, sp, de, upper, lead_gap, lead_stop, lead_present, ok, p)
        if beh != ES and not passes:
            if rs[beh] == 0:
                rs[beh] = R_ACCEL_RECHECK
            beh = ES
            acc, up, passes = _execute_nb(beh, ru, sp, de, upper, lead_gap, lead_stop, lead_present, ok, p)
        nonempty = up - p[P_DELTA] > -b_ego and ok
        if beh == ES and not (passes and nonempty):
            acc = -b_ego
        if not ok:
            beh = ES
            acc = -b_ego
        behaviour[i] = beh
        accel[i] = acc
        emergency[i] = beh == ES
        changed[i] = beh != pr
        accel_lower[i] = -b_ego if beh == ES else -p[P_B_NORMAL]
        accel_upper[i] = _minimum_nb(p[P_A_MAX], up) if ok else -math.inf
        envelope_nonempty[i] = nonempty
        for a in range(3):
            reason[i, a] = rs[a]
            safe[i, a] = rs[a] == 0 and ok


# The compiled dispatchers replace these names (cavshield.shield.compiled.phi_kernels); until then, plain Python.
_maximum_nb = _maximum
_minimum_nb = _minimum
_distance_accelerate_then_brake_nb = _distance_accelerate_then_brake
_gap_exceeds_nb = _gap_exceeds
_sup_acceleration_nb = _sup_acceleration
_cut_in_holds_nb = _cut_in_holds
_shielded_cut_in_holds_nb = _shielded_cut_in_holds
_select_nb = _select
_execute_nb = _execute

#: Helpers in compilation order (each only calls those before it), then the kernels.
HELPERS = (
    "_maximum",
    "_minimum",
    "_distance_accelerate_then_brake",
    "_gap_exceeds",
    "_sup_acceleration",
    "_cut_in_holds",
    "_shielded_cut_in_holds",
    "_select",
    "_execute",
)
KERNELS = ("phi_rows",)
