"""Lemmas L9 and L12: the safe action mapping Φ (:func:`cavshield.proofs.model.phi_acceleration`).

L9: inside the invariant w.r.t. both leaders (the lanes of a running change), Φ's applied acceleration
held for ε keeps the invariant at the next instant (the induction step). L12: Φ's applied acceleration
is >= -b_ego for every input, emergency stop included (the bound a CAV declares over V2V).
"""

from __future__ import annotations

from typing import Any

from cavshield.proofs.lemmas.base import Obligation, _inst, _vars
from cavshield.proofs.lemmas.facts import f_safe_congruence
from cavshield.proofs.lemmas.longitudinal import _l3, _l5_brake
from cavshield.proofs.model import (
    ParamEnv,
    leader_reachable,
    phi_acceleration,
    speed_after,
    travel,
)
from cavshield.shield import emergency as em
from cavshield.shield import safe_distance as sd


def _phi_sound(ops: Any, p: Any, leaders: list, ve: Any, desired: Any) -> Obligation:
    hyps = [ve >= 0] + [c for g, vl in leaders for c in (vl >= 0, sd.invariant_holds(g, ve, vl, p, ops))]
    a = phi_acceleration(leaders, ve, desired, p, ops)
    rho = 0 * ve + p.response_time
    return hyps, ops.all_(a >= 0 - p.brake_ego, *[sd.is_safe_distance(g, ve, vl, a, rho, p, ops) for g, vl in leaders])


def _l9_vars(ops: Any) -> tuple[list, Any, Any, list]:
    g1, v1, g2, v2, ve, desired, x1, w1, x2, w2 = _vars(
        ops, "gap_1", "v_l1", "gap_2", "v_l2", "v_e", "desired", "x_l1", "w_l1", "x_l2", "w_l2"
    )
    return [(g1, v1), (g2, v2)], ve, desired, [(x1, w1), (x2, w2)]


def l9_phi_accepts_safe(ops: Any, p: ParamEnv) -> Obligation:
    """L9 (Φ): inside the invariant w.r.t. both leaders, Φ's acceleration is >= -b_ego and safe w.r.t. each."""
    leaders, ve, desired, _ = _l9_vars(ops)
    return _phi_accepts_safe(ops, p, leaders, ve, desired)


def _phi_accepts_safe(ops: Any, p: ParamEnv, leaders: list, ve: Any, desired: Any) -> Obligation:
    """:func:`_phi_sound` for ``leaders``, with the L5 / F9 instances that decide it linearly."""
    hyps, concl = _phi_sound(ops, p, leaders, ve, desired)
    rho = 0 * ve + p.response_time
    sups = [sd.max_safe_acceleration(g, ve, vl, rho, p, ops) for g, vl in leaders]
    sup = sups[0] if len(sups) == 1 else ops.minimum(*sups)
    a = phi_acceleration(leaders, ve, desired, p, ops)
    branches = (
        em.normal_range_acceleration(desired, sup, p, ops),
        em.emergency_acceleration(desired, sup, p, ops),
        0 * ve - p.brake_ego,
    )
    facts = [_inst(ops, _l5_brake(ops, p, g, ve, vl)) for g, vl in leaders]
    facts += [_inst(ops, f_safe_congruence(ops, g, ve, vl, a, x, rho, p)) for g, vl in leaders for x in branches]
    return p.assumptions() + hyps + facts, concl


def _inside_the_invariants(ops: Any, p: ParamEnv, leaders: list, ve: Any, states: list) -> list[Any]:
    """Premises of an induction step: the ego (speed v_e >= 0) inside the invariant w.r.t. each leader
    ``(gap, v_l)``, and each leader at ε at a state ``(x_l, w)`` that L1 allows (braking at most b_other)."""
    eps = p.control_period
    premises = [ve >= 0]
    for (g, vl), (xl, w) in zip(leaders, states):
        premises += [vl >= 0, sd.invariant_holds(g, ve, vl, p, ops)]
        premises += leader_reachable(ops, vl, eps, xl, w, p.brake_other)
    return premises


def _invariants_after_one_period(ops: Any, p: ParamEnv, leaders: list, ve: Any, states: list, a: Any) -> Any:
    """Claim of an induction step: a >= -b_ego and, with the ego holding a for ε,
    ``invariant_holds(gap_i + x_li - travel(v_e, a, ε), v_e(ε), w_i)`` w.r.t. each leader."""
    eps = p.control_period
    v_next = speed_after(ve, a, eps, ops)
    return ops.all_(
        a >= 0 - p.brake_ego,
        *[
            sd.invariant_holds(g + xl - travel(ve, a, eps, ops), v_next, w, p, ops)
            for (g, vl), (xl, w) in zip(leaders, states)
        ],
    )


def l9_induction_step(ops: Any, p: ParamEnv) -> Obligation:
    """L9: invariant + Φ's applied acceleration + any admissible leaders over ε ⇒ invariant at the next instant.

    Two leaders (the lanes of a running lane change; one leader is the instance gap_1 = gap_2,
    v_l1 = v_l2): with a = Φ's acceleration (:func:`cavshield.proofs.model.phi_acceleration`, the composition of
    ``map_actions`` incl. its re-check with margin >= 0 and the -b_ego fallback) held for ε and each leader
    anywhere L1 allows at ε: a >= -b_ego and ``invariant_holds(gap_i + x_li - travel(v_e, a, ε), v_e(ε),
    w_i)`` for both. By induction over control steps (L5: Φ always has an admissible acceleration inside
    the invariant; L3/L4: every instant in between), headway > D_s forever.
    """
    leaders, ve, desired, states = _l9_vars(ops)
    premises = p.assumptions() + _inside_the_invariants(ops, p, leaders, ve, states)
    a = phi_acceleration(leaders, ve, desired, p, ops)
    return premises, _invariants_after_one_period(ops, p, leaders, ve, states, a)


def l9_from_facts(ops: Any, p: ParamEnv) -> Obligation:
    """L9 from L9 (Φ) and L3 at t = ε with Φ's acceleration, for each leader."""
    premises, claim = l9_induction_step(ops, p)
    leaders, ve, desired, states = _l9_vars(ops)
    a = phi_acceleration(leaders, ve, desired, p, ops)
    facts = [_inst(ops, _phi_sound(ops, p, leaders, ve, desired))]
    facts += [
        _inst(ops, _l3(ops, p, g, ve, vl, a, 0 * ve + p.control_period, xl, w))
        for (g, vl), (xl, w) in zip(leaders, states)
    ]
    return premises + facts, claim


def _l12_vars(ops: Any) -> tuple[list, Any, Any]:
    g1, v1, b1, g2, v2, b2, ve, desired = _vars(ops, "gap_1", "v_l1", "d_1", "gap_2", "v_l2", "d_2", "v_e", "desired")
    return [(g1, v1, b1), (g2, v2, b2)], ve, desired


def l12_phi_never_below_brake_ego(ops: Any, p: ParamEnv) -> Obligation:
    """L12: Φ's applied acceleration is >= -b_ego for every input, emergency stop included.

    For any two leaders (any gaps, speeds >= 0, and any per-leader bounds b_l = ``leader_brake_bound(d_i)``),
    any ego speed >= 0 and any desired acceleration -- inside the invariant or not -- the acceleration
    ``phi_acceleration`` (the composition of ``map_actions``: normal range, ES, the re-check, the -b_ego
    fallback) is >= -b_ego. Hence a CAV running this shield brakes no harder than its b_ego, which is the
    bound it declares over V2V (L11's premise for its followers).
    """
    leaders, ve, desired = _l12_vars(ops)
    leaders = [(g, vl, sd.leader_brake_bound(d, p, ops)) for g, vl, d in leaders]
    premises = p.assumptions() + [ve >= 0] + [vl >= 0 for _, vl, _ in leaders]
    a = phi_acceleration(leaders, ve, desired, p, ops)
    return premises, a >= 0 - p.brake_ego
