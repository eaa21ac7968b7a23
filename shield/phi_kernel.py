"""Scalar kernels of Φ (:func:`cavshield.shield.mapping.map_actions`), one ego per loop iteration, for numba.

This module imports nothing but ``math`` and numpy: :func:`cavshield.shield.compiled.phi_kernels` compiles
it with numba on first use (``import cavshield.shield`` never loads numba). The numpy functions of
:mod:`cavshield.shield.phi_rules` and :mod:`cavshield.shield.mapping` are the reference; every function here
repeats their float operations in the same order, with numpy's NaN and signed-zero rules for ``maximum`` / ``minimum`` (:func:`_maximum`), so
that the compiled decision is bit-identical to the reference (tested with hypothesis, every rejection
reason and ES included). The steps map one to one:

=============================================  ===================================================
kernel                                         reference (``phi_rules``, ``mapping``)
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

#: Placeholder gap of an absent neighbour inside the formulas (``phi_rules._ABSENT_GAP``). [m]
ABSENT_GAP = 1e9
#: Behaviour codes (``cavshield.shield.actions.Behaviour``).
KL, CL, CR, ES = 0, 1, 2, 3
#: Reason codes ``constraint << 3 | role`` (``phi_types.reason_code``): constraint numbers of ``phi_types.Constraint``.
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
    """``phi_rules.gap_exceeds_safe_distance``: ``gap > D_s + max(distance - leader_stop, 0 distance) + margin``."""
    return gap > min_headway + _maximum_nb(distance - leader_stop, 0 * distance) + margin


def _sup_acceleration(gap: float, speed: float, leader_stop: float, rho: float, d_s: float, b_ego: float) -> float:
    """``phi_rules.leader_sup_acceleration`` of one leader [m/s^2] (+inf absent, -inf at gap <= D_s).

    ``leader_stop`` is the leader's ``stopping_distance(v_l, b_l)`` (the same value the reference computes
    inside ``distance_budget``; the sanitised ``v_l`` is always finite); ``rho`` = ρ [s], ``d_s`` = D_s [m],
    ``b_ego`` [m/s^2].
    """
    if not math.isfinite(gap):
        return math.inf
    budget = gap - d_s + leader_stop
    half_b_tau = b_ego * rho / 2
    if budget >= rho * speed / 2:
        x = half_b_tau * half_b_tau + 2 * b_ego * (budget - rho * speed / 2)
        speed_end = (0 - half_b_tau) + math.sqrt(_maximum_nb(x, 0.0))
        sup = (speed_end - speed) / rho
    elif budget > 0:
        sup = 0 - speed * speed / (2 * budget)
    else:
        sup = 0 - (speed + 1) / rho - b_ego
    return sup if gap > d_s else -math.inf


def _cut_in_holds(
    gap: float, speed: float, follower_speed: float, a_other: float, rho_f: float, b_f: float, d_f: float,
    margin: float, b_ego: float,
) -> bool:  # fmt: skip
    """``phi_rules.cut_in_rule`` for one follower role: the RSS cut-in rule with ``numeric_margin`` (true if absent)."""
    if not math.isfinite(gap):
        return True
    rear = _distance_accelerate_then_brake_nb(follower_speed, a_other, rho_f, b_f)
    front = speed * speed / (2 * b_ego)
    distance = _maximum_nb(rear - front, 0 * rear)
    return gap > d_f + distance + margin


def _shielded_cut_in_holds(
    gap: float, speed: float, follower_speed: float, a_max: float, rho: float, b_ego: float, b_other: float,
    d_s: float, margin: float,
) -> bool:  # fmt: skip
    """``phi_rules.cut_in_rule``'s rule 2' for one shielded follower: the follower's KL predicate at a_max (true if
    absent)."""
    if not math.isfinite(gap):
        return True
    distance = _distance_accelerate_then_brake_nb(follower_speed, a_max, rho, b_ego)
    stop = speed * speed / (2 * b_other)
    return _gap_exceeds_nb(gap, distance, stop, d_s, margin)


def _neighbour_ok(gap_lo: float, gap_hi: float, v_lo: float, v_hi: float) -> bool:
    """``worst_case_rows``' domain check of one role: a finite, well-ordered box with speeds >= 0, or absent (+inf)."""
    # Bitwise & and | (no short circuit): the same truth value, without a branch per comparison.
    nb_ok = math.isfinite(gap_lo) & (v_lo >= 0) & math.isfinite(v_hi) & (v_lo <= v_hi) & (gap_lo <= gap_hi)
    return nb_ok | (gap_lo == math.inf)


def _leader(
    gap: float, v_lo: float, brake: float, speed: float, rho: float, d_s: float, b_ego: float
) -> tuple[bool, float, float, float]:
    """``(present, gap or ABSENT_GAP, stopping distance [m], a* [m/s^2])`` of one sanitised leader role
    (``phi_rules._leaders`` and ``leader_sup_acceleration``)."""
    present = math.isfinite(gap)
    lead_gap = gap if present else ABSENT_GAP
    lead_stop = v_lo * v_lo / (2 * brake) if present else 0.0  # read only where present
    return present, lead_gap, lead_stop, _sup_acceleration_nb(gap, speed, lead_stop, rho, d_s, b_ego)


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
    behaviour: int, running: int, speed: float, desired: float, ok: bool,
    up0: float, up1: float, up2: float,
    present0: bool, present1: bool, present2: bool,
    gap0: float, gap1: float, gap2: float,
    stop0: float, stop1: float, stop2: float,
    rho: float, d_s: float, b_ego: float, b_normal: float, a_max: float, margin: float, delta: float,
) -> tuple[float, float, bool]:  # fmt: skip
    """``mapping._execute`` of one ego: ``(accel, upper, passes)`` of ``behaviour`` (clip, envelope, re-check)
    against the three leaders (``present*``, ``gap*`` [m], stopping distance ``stop*`` [m]) and the per-action
    envelope upper ends ``up*`` [m/s^2]."""
    left = behaviour == CL or (behaviour == ES and running == CL)
    right = behaviour == CR or (behaviour == ES and running == CR)
    up = up1 if left else (up2 if right else up0)
    if behaviour == ES:
        brake = 0 * desired - b_ego
        capped = _minimum_nb(desired, up - delta)
        accel = _maximum_nb(brake, capped) if up - delta > brake else brake
    else:
        cap = _minimum_nb(0 * desired + a_max, up - delta)
        accel = _maximum_nb(0 * desired - b_normal, _minimum_nb(desired, cap))
    passes = ok and accel >= -b_ego
    check1, check2 = present1 and left, present2 and right
    if passes and (present0 or check1 or check2):
        distance = _distance_accelerate_then_brake_nb(speed, accel, rho, b_ego)
        if present0 and not _gap_exceeds_nb(gap0, distance, stop0, d_s, margin):
            passes = False
        if passes and check1 and not _gap_exceeds_nb(gap1, distance, stop1, d_s, margin):
            passes = False
        if passes and check2 and not _gap_exceeds_nb(gap2, distance, stop2, d_s, margin):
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
    brake_declared: Any,
    visible: Any,
    shielded: Any,
    p: Any,
    mode: Any,
    ints: Any,
    floats: Any,
    flags: Any,
) -> int:  # pragma: no cover - compiled by numba (the bit-identity tests run it)
    """Φ over ``n`` flat egos: ``speed, desired, lane, proposed, running (n,)``, ``n_lanes`` ``(n,)`` or ``(1,)``
    (one for all), boxes ``(n, 5)``; the optional inputs ``brake_declared (n, 5)``, ``visible (n, 3)``,
    ``shielded (n, 5)`` bool (``ShieldInput.follower_shielded``) have 0 rows where absent.

    Writes the fields of :class:`cavshield.shield.phi_types.ShieldDecision` into three flat output buffers (the
    layout :func:`cavshield.shield.compiled.map_actions_compiled` unpacks into views): ``ints (4n,)`` int64 =
    ``behaviour (n,)`` then ``reason (n, 3)``; ``floats (3n,)`` = ``accel, accel_lower, accel_upper`` ``(n,)``
    each; ``flags (6n,)`` bool = ``emergency, changed, envelope_nonempty`` ``(n,)`` each, then ``safe (n, 3)``.
    ``mode``: :data:`MODE_FULL` all of Φ; :data:`MODE_REASONS` only ``reason`` and the selected ``behaviour``
    (before the re-check), for rule 4 (the MPC verifier, asked in Python); :data:`MODE_FROM_REASONS` reads
    ``reason`` (as rule 4 left it) instead of computing it and goes on from :func:`_select`.

    Returns the number of egos whose selected action (before the re-check) is a new lane change (CL / CR with
    ``running`` KL): the ones rule 4 would ask its verifier about; none means that rule 4 changes nothing.
    """
    n = speed.shape[0]
    lane_stride = 1 if n_lanes.shape[0] == n else 0
    has_brake = brake_declared.shape[0] > 0
    has_visible = visible.shape[0] > 0
    rho, d_s, b_ego, b_other = p[P_RHO], p[P_DS], p[P_B_EGO], p[P_B_OTHER]
    b_normal, a_max, a_other, t_lc = p[P_B_NORMAL], p[P_A_MAX], p[P_A_OTHER], p[P_T_LC]
    rho_f, b_f, d_f, margin, delta = p[P_RHO_F], p[P_B_F], p[P_D_F], p[P_MARGIN], p[P_DELTA]
    use_shielded = shielded.shape[0] > 0 and p[P_SHIELDED_FOLLOWERS] != 0
    pending = 0
    for i in range(n):
        # worst_case_rows: the domain check, the phantom leader, the sanitised worst cases.
        sp, de = speed[i], desired[i]
        ln, nl, pr, ru = lane[i], n_lanes[i * lane_stride], proposed[i], running[i]
        ok = math.isfinite(sp) & (sp >= 0) & math.isfinite(de)
        ok = ok & (0 <= ln) & (ln < nl) & (0 <= pr) & (pr < 3) & (0 <= ru) & (ru < 3)
        ok = ok & _neighbour_ok_nb(gap_lo[i, 0], gap_hi[i, 0], v_lo[i, 0], v_hi[i, 0])
        ok = ok & _neighbour_ok_nb(gap_lo[i, 1], gap_hi[i, 1], v_lo[i, 1], v_hi[i, 1])
        ok = ok & _neighbour_ok_nb(gap_lo[i, 2], gap_hi[i, 2], v_lo[i, 2], v_hi[i, 2])
        ok = ok & _neighbour_ok_nb(gap_lo[i, 3], gap_hi[i, 3], v_lo[i, 3], v_hi[i, 3])
        ok = ok & _neighbour_ok_nb(gap_lo[i, 4], gap_hi[i, 4], v_lo[i, 4], v_hi[i, 4])
        g0, g1, g2, g3, g4 = gap_lo[i, 0], gap_lo[i, 1], gap_lo[i, 2], gap_lo[i, 3], gap_lo[i, 4]
        vl0, vl1, vl2 = v_lo[i, 0], v_lo[i, 1], v_lo[i, 2]
        vh3, vh4 = v_hi[i, 3], v_hi[i, 4]
        if has_visible:
            w0, w1, w2 = visible[i, 0], visible[i, 1], visible[i, 2]
            if not (w0 >= 0 and w1 >= 0 and w2 >= 0):
                ok = False
            if w0 < g0:
                g0, vl0 = w0, 0 * vl0
            if w1 < g1:
                g1, vl1 = w1, 0 * vl1
            if w2 < g2:
                g2, vl2 = w2, 0 * vl2
        if not ok:
            sp, de = 0.0, 0.0
            g0 = g1 = g2 = g3 = g4 = math.inf
        vl0 = vl0 if ok and math.isfinite(vl0) else 0.0
        vl1 = vl1 if ok and math.isfinite(vl1) else 0.0
        vl2 = vl2 if ok and math.isfinite(vl2) else 0.0
        vh3 = vh3 if ok and math.isfinite(vh3) else 0.0
        vh4 = vh4 if ok and math.isfinite(vh4) else 0.0
        bl0 = bl1 = bl2 = b_other
        if has_brake:
            d = brake_declared[i, 0]
            if d >= b_ego and d <= b_other:
                bl0 = d
            d = brake_declared[i, 1]
            if d >= b_ego and d <= b_other:
                bl1 = d
            d = brake_declared[i, 2]
            if d >= b_ego and d <= b_other:
                bl2 = d
        # admissible_envelopes and the leaders prepared for the distance checks.
        pres0, lg0, ls0, sup0 = _leader_nb(g0, vl0, bl0, sp, rho, d_s, b_ego)
        pres1, lg1, ls1, sup1 = _leader_nb(g1, vl1, bl1, sp, rho, d_s, b_ego)
        pres2, lg2, ls2, sup2 = _leader_nb(g2, vl2, bl2, sp, rho, d_s, b_ego)
        up0 = sup0
        up1 = _minimum_nb(sup0, sup1)
        up2 = _minimum_nb(sup0, sup2)
        if mode == MODE_FROM_REASONS:
            rs0, rs1, rs2 = ints[n + 3 * i], ints[n + 3 * i + 1], ints[n + 3 * i + 2]
        else:
            # keep_lane_rejection, lane_change_rejection; rules 1 and 2 are evaluated only where reached.
            if not ok:
                rs0 = R_NON_FINITE
            elif ru != KL:
                rs0 = R_BUSY
            elif not (up0 - delta >= -b_normal):
                rs0 = R_ENVELOPE  # role LEADER_SOURCE = 0
            else:
                rs0 = 0
            new = ru == KL
            dist1 = 0.0  # the ego's distance under rule 1's braking profile (read only where ok and new)
            if ok and new:
                dist1 = _distance_accelerate_then_brake_nb(sp, -b_normal, t_lc + rho, b_ego)
            rs1 = rs2 = 0
            for a in range(1, 3):
                target = ln + (-1 if a == CL else 1)
                up_a = up1 if a == CL else up2
                if not ok:
                    r = R_NON_FINITE
                elif (not new) and ru != a:
                    r = R_BUSY
                elif new and (target < 0 or target >= nl):
                    r = R_NO_LANE
                elif not (up_a - delta >= -b_normal):
                    worst = (1 if sup1 < sup0 else 0) if a == CL else (2 if sup2 < sup0 else 0)
                    r = R_ENVELOPE | worst
                elif not new:
                    r = 0
                elif pres0 and not _gap_exceeds_nb(lg0, dist1, ls0, d_s, margin):
                    r = R_LANE_CHANGE_LEADER  # role LEADER_SOURCE = 0
                elif (
                    (pres1 and not _gap_exceeds_nb(lg1, dist1, ls1, d_s, margin))
                    if a == CL
                    else (pres2 and not _gap_exceeds_nb(lg2, dist1, ls2, d_s, margin))
                ):
                    r = R_LANE_CHANGE_LEADER | a  # LEADER_LEFT = 1 for CL, LEADER_RIGHT = 2 for CR
                else:
                    gf, vf = (g3, vh3) if a == CL else (g4, vh4)
                    if not _cut_in_holds_nb(gf, sp, vf, a_other, rho_f, b_f, d_f, margin, b_ego) and not (
                        use_shielded
                        and shielded[i, 2 + a]
                        and _shielded_cut_in_holds_nb(gf, sp, vf, a_max, rho, b_ego, b_other, d_s, margin)
                    ):
                        r = R_CUT_IN | (a + 2)  # FOLLOWER_LEFT = 3 for CL, FOLLOWER_RIGHT = 4 for CR
                    else:
                        r = 0
                if a == CL:
                    rs1 = r
                else:
                    rs2 = r
        beh = _select_nb(rs0, rs1, rs2, pr)
        if (beh == CL or beh == CR) and ru == KL:
            pending += 1
        if mode == MODE_REASONS:
            ints[i] = beh
            ints[n + 3 * i] = rs0
            ints[n + 3 * i + 1] = rs1
            ints[n + 3 * i + 2] = rs2
            continue
        # The applied acceleration; an action whose acceleration fails the re-check becomes ES.
        acc, up, passes = _execute_nb(
            beh, ru, sp, de, ok, up0, up1, up2, pres0, pres1, pres2, lg0, lg1, lg2, ls0, ls1, ls2,
            rho, d_s, b_ego, b_normal, a_max, margin, delta,
        )  # fmt: skip
        if beh != ES and not passes:
            if beh == KL and rs0 == 0:
                rs0 = R_ACCEL_RECHECK
            elif beh == CL and rs1 == 0:
                rs1 = R_ACCEL_RECHECK
            elif beh == CR and rs2 == 0:
                rs2 = R_ACCEL_RECHECK
            beh = ES
            acc, up, passes = _execute_nb(
                beh, ru, sp, de, ok, up0, up1, up2, pres0, pres1, pres2, lg0, lg1, lg2, ls0, ls1, ls2,
                rho, d_s, b_ego, b_normal, a_max, margin, delta,
            )  # fmt: skip
        nonempty = up - delta > -b_ego and ok
        if beh == ES and not (passes and nonempty):
            acc = -b_ego
        if not ok:
            beh = ES
            acc = -b_ego
        ints[i] = beh
        ints[n + 3 * i] = rs0
        ints[n + 3 * i + 1] = rs1
        ints[n + 3 * i + 2] = rs2
        floats[i] = acc
        floats[n + i] = -b_ego if beh == ES else -b_normal
        floats[2 * n + i] = _minimum_nb(a_max, up) if ok else -math.inf
        flags[i] = beh == ES
        flags[n + i] = beh != pr
        flags[2 * n + i] = nonempty
        flags[3 * n + 3 * i] = rs0 == 0 and ok
        flags[3 * n + 3 * i + 1] = rs1 == 0 and ok
        flags[3 * n + 3 * i + 2] = rs2 == 0 and ok
    return pending


# The compiled dispatchers replace these names (cavshield.shield.compiled.phi_kernels); until then, plain Python.
_maximum_nb = _maximum
_minimum_nb = _minimum
_distance_accelerate_then_brake_nb = _distance_accelerate_then_brake
_gap_exceeds_nb = _gap_exceeds
_sup_acceleration_nb = _sup_acceleration
_cut_in_holds_nb = _cut_in_holds
_shielded_cut_in_holds_nb = _shielded_cut_in_holds
_neighbour_ok_nb = _neighbour_ok
_leader_nb = _leader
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
    "_neighbour_ok",
    "_leader",
    "_select",
    "_execute",
)
KERNELS = ("phi_rows",)
