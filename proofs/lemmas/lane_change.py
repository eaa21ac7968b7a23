"""Lemmas L8 and L16: lane changes w.r.t. the leaders (rule 1) and the target-lane follower.

L8: rule 1 (``lane_change_leader_safe``) keeps braking at -b_normal admissible all manoeuvre long; the
RSS cut-in rule (``is_safe_cut_in``) keeps the follower > D_f behind at every t >= 0, and implies a CAV
follower's own invariant. L16 (rule 2'): a shielded CAV follower whose KL predicate holds at a_max stays
inside its invariant w.r.t. the ego.
"""

from __future__ import annotations

from typing import Any

from cavshield.proofs.lemmas.base import Obligation, _brakes, _inst, _vars
from cavshield.proofs.lemmas.facts import f_hold_semigroup
from cavshield.proofs.lemmas.longitudinal import _l2, _l3, _l4
from cavshield.proofs.model import (
    ParamEnv,
    ego_plan_travel,
    leader_reachable,
    speed_after,
    travel,
)
from cavshield.shield import lane_change as lc
from cavshield.shield import safe_distance as sd


def l8_lane_change_leaders(ops: Any, p: ParamEnv) -> Obligation:
    """L8 (leaders): rule 1 w.r.t. a leader ⇒ the invariant now, and -b_normal admissible all manoeuvre long.

    ``lane_change_leader_safe(gap, v_e, v_l)`` (applied by Φ to the source- and the target-lane leader)
    implies ``invariant_holds(gap, v_e, v_l)``, and, while the ego brakes at -b_normal for t ∈ [0, T_lc]
    and the leader does anything L1 allows: ``is_safe_distance(gap(t), v_e(t), v_l(t), -b_normal, ρ)``,
    so braking at -b_normal stays admissible (and, by L3/L4, the invariant and headway > D_s hold).
    """
    g, ve, vl, t, xl, w = _vars(ops, "gap", "v_e", "v_l", "t", "x_l", "w_l")
    premises = (
        p.assumptions()
        + [ve >= 0, vl >= 0, t >= 0, t <= p.lane_change_duration, lc.lane_change_leader_safe(g, ve, vl, p, ops)]
        + leader_reachable(ops, vl, t, xl, w, p.brake_other)
    )
    bn = 0 * g - p.brake_normal
    gap_t = g + xl - travel(ve, bn, t, ops)
    claim = ops.all_(
        sd.invariant_holds(g, ve, vl, p, ops),
        sd.is_safe_distance(gap_t, speed_after(ve, bn, t, ops), w, bn, 0 * g + p.response_time, p, ops),
    )
    return premises, claim


def l8_leaders_from_facts(ops: Any, p: ParamEnv) -> Obligation:
    """L8 (leaders) from L2, F4 (hold semigroup) and F5 (generic L4) at the manoeuvre's terms."""
    premises, claim = l8_lane_change_leaders(ops, p)
    g, ve, vl, t, xl, w = _vars(ops, "gap", "v_e", "v_l", "t", "x_l", "w_l")
    bn = 0 * g - p.brake_normal
    total = p.lane_change_duration + p.response_time
    b = p.brake_ego
    return premises + [
        _inst(ops, _l2(ops, b, ve, bn, 0 * t, 0 * g + total)),
        _inst(ops, _l2(ops, b, ve, bn, t + p.response_time, 0 * g + total)),
        _inst(ops, f_hold_semigroup(ops, b, ve, bn, t, p.response_time)),
        _inst(ops, _l4(ops, p, g, ve, vl, bn, 0 * g + total, t, xl)),
    ], claim


def _l8_follower(ops: Any, p: Any, gf: Any, ve: Any, vf: Any, t: Any, xe: Any) -> Obligation:
    hyps = [
        ve >= 0,
        vf >= 0,
        t >= 0,
        p.follower_brake <= p.brake_ego,
        lc.is_safe_cut_in(gf, ve, vf, p, ops),
        xe >= travel(ve, 0 - p.brake_ego, t, ops),
    ]
    xf = ego_plan_travel(vf, 0 * vf + p.accel_other_max, p.follower_response_time, p.follower_brake, t, ops)
    return hyps, gf + xe - xf > p.follower_min_headway


def l8_cut_in_follower(ops: Any, p: ParamEnv) -> Obligation:
    """L8 (follower): the RSS cut-in rule keeps the target-lane follower > D_f behind the ego at every t >= 0.

    If ``is_safe_cut_in(gap_f, v_e, v_f)`` and b_f <= b_ego (RSS's b_min <= b_max), then for every t >= 0,
    with the follower on RSS's worst case (a_other_max for ρ_f, then braking at b_f; exact) and the ego
    anywhere L1 allows with braking <= b_ego (x_e(t) >= travel(v_e, -b_ego, t)):
    gap_f + x_e(t) - x_f(t) > D_f.
    """
    gf, ve, vf, t, xe = _vars(ops, "gap_f", "v_e", "v_f", "t", "x_e")
    hyps, concl = _l8_follower(ops, p, gf, ve, vf, t, xe)
    return p.assumptions() + hyps, concl


def l8_follower_from_f5(ops: Any, p: ParamEnv) -> Obligation:
    """L8 (follower) from F5 with the follower as the rear vehicle (b_f, b_ego, D_f, hold ρ_f)."""
    premises, claim = l8_cut_in_follower(ops, p)
    gf, ve, vf, t, xe = _vars(ops, "gap_f", "v_e", "v_f", "t", "x_e")
    q = _brakes(p.follower_brake, p.brake_ego, p.follower_min_headway)
    fact = _l4(ops, q, gf, vf, ve, 0 * vf + p.accel_other_max, 0 * vf + p.follower_response_time, t, xe)
    return premises + [_inst(ops, fact)], claim


def l8_cut_in_follower_invariant(ops: Any, p: ParamEnv) -> Obligation:
    """L8 (CAV follower): under ``cut_in_implies_follower_invariant``'s conditions the cut-in rule implies
    the follower's own shield invariant w.r.t. the ego: D_f >= D_s, b_f <= b_ego, b_ego >= b_other ⇒
    (``is_safe_cut_in(gap_f, v_e, v_f)`` ⇒ ``invariant_holds(gap_f, v_f, v_e)``)."""
    gf, ve, vf = _vars(ops, "gap_f", "v_e", "v_f")
    premises = p.assumptions() + [
        ve >= 0,
        vf >= 0,
        p.follower_min_headway >= p.min_headway,
        p.follower_brake <= p.brake_ego,
        p.brake_ego >= p.brake_other,
        lc.is_safe_cut_in(gf, ve, vf, p, ops),
    ]
    return premises, sd.invariant_holds(gf, vf, ve, p, ops)


_L16_NAMES = ("gap_f", "v_f", "v_e", "a", "t", "x_e", "w_e")


def _l16(ops: Any, p: ParamEnv, cruising: bool = False) -> Obligation:
    """L16's obligation; ``cruising``: rule 2' evaluated as if the follower held a = 0 (negative control)."""
    g, vf, ve, a, t, xe, we = _vars(ops, *_L16_NAMES)
    assumed = 0 * g if cruising else 0 * g + p.accel_max
    rule = sd.is_safe_distance(g, vf, ve, assumed, 0 * g + p.response_time, p, ops)
    hyps = [
        vf >= 0,
        ve >= 0,
        t >= 0,
        t <= p.control_period,
        a >= 0 - p.brake_ego,
        a <= 0 * g + p.accel_max,
        rule,
    ] + leader_reachable(ops, ve, t, xe, we, p.brake_other)
    gap_t = g + xe - travel(vf, a, t, ops)
    return p.assumptions() + hyps, sd.invariant_holds(gap_t, speed_after(vf, a, t, ops), we, p, ops)


def l16_shielded_follower(ops: Any, p: ParamEnv) -> Obligation:
    """L16 (rule 2'): the ego cuts in at a follower gap where the follower's own KL predicate holds at a_max
    (``is_safe_distance(g_f, v_f, v_e, a_max, ρ)``, :func:`cavshield.shield.lane_change.is_safe_cut_in_shielded`).
    The follower, a CAV running the same shield, holds any acceleration a ∈ [-b_ego, a_max] it committed to
    before it sees the ego, for t ∈ [0, ε]; the ego (its new leader) does anything L1 allows with braking
    <= b_other. Claim: the follower is inside its invariant w.r.t. the ego at every t ∈ [0, ε] (so the
    headway is > D_s, and from its next decision on its own shield keeps it there: L9)."""
    return _l16(ops, p)


def l16_start_invariant(ops: Any, p: ParamEnv) -> Obligation:
    """L16 (start): braking at -b_ego is safe to hold for ρ ⇒ the invariant holds (both say v^2 / (2 b_ego))."""
    g, vf, ve = _vars(ops, "gap_f", "v_f", "v_e")
    rho = 0 * g + p.response_time
    premises = p.assumptions() + [vf >= 0, ve >= 0, sd.is_safe_distance(g, vf, ve, 0 * g - p.brake_ego, rho, p, ops)]
    return premises, sd.invariant_holds(g, vf, ve, p, ops)


def _l7_at(ops: Any, p: ParamEnv, g: Any, ve: Any, vl: Any, a1: Any, a2: Any, tau: Any) -> Obligation:
    """L7 (monotonicity) at given terms: a_1 <= a_2 and a_2 safe to hold for τ ⇒ a_1 safe."""
    premises = [ve >= 0, vl >= 0, tau >= 0, a1 <= a2, sd.is_safe_distance(g, ve, vl, a2, tau, p, ops)]
    return premises, sd.is_safe_distance(g, ve, vl, a1, tau, p, ops)


def l16_from_facts(ops: Any, p: ParamEnv) -> Obligation:
    """L16 from L7 at a and at -b_ego (a_max safe ⇒ both safe), the start invariant and L3 at the follower."""
    premises, claim = l16_shielded_follower(ops, p)
    g, vf, ve, a, t, xe, we = _vars(ops, *_L16_NAMES)
    rho, a_max = 0 * g + p.response_time, 0 * g + p.accel_max
    return premises + [
        _inst(ops, _l7_at(ops, p, g, vf, ve, a, a_max, rho)),
        _inst(ops, _l7_at(ops, p, g, vf, ve, 0 * g - p.brake_ego, a_max, rho)),
        _inst(ops, l16_start_invariant(ops, p)),
        _inst(ops, _l3(ops, p, g, vf, ve, a, t, xe, we)),
    ], claim
