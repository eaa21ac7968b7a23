"""Lemma L17: verified lane-change plans (:mod:`cavshield.shield.lane_change_plan`).

A plan that passes the per-step check starts inside the invariant w.r.t. both lanes' leaders, and each
committed step (re-checked by ``commitment_step_safe``, Φ's decision as the fallback) keeps it over ε.
"""

from __future__ import annotations

from typing import Any

from cavshield.proofs.lemmas.base import Obligation, _inst, _vars
from cavshield.proofs.lemmas.facts import f_safe_congruence, f_stopping_distance_order
from cavshield.proofs.lemmas.longitudinal import _l2, _l3
from cavshield.proofs.lemmas.phi import (
    _inside_the_invariants,
    _invariants_after_one_period,
    _phi_accepts_safe,
    _phi_sound,
)
from cavshield.proofs.model import (
    ParamEnv,
    committed_step_acceleration,
    phi_acceleration,
)
from cavshield.shield import lane_change_plan as lcp
from cavshield.shield import safe_distance as sd


def _l17_vars(ops: Any) -> tuple[list, Any, Any, Any, list]:
    """Two leaders (source and target lane), the ego speed, the plan's a_k, the hook's extra condition, the
    leaders' states at ε."""
    g1, v1, g2, v2, ve, planned, execute, x1, w1, x2, w2 = _vars(
        ops, "gap_1", "v_l1", "gap_2", "v_l2", "v_e", "a_plan", "execute", "x_l1", "w_l1", "x_l2", "w_l2"
    )
    return [(g1, v1), (g2, v2)], ve, planned, execute > 0, [(x1, w1), (x2, w2)]


def _l17_start(ops: Any, p: ParamEnv) -> Obligation:
    """L17 (start): step 0 of the per-step check w.r.t. a leader ⇒ the invariant w.r.t. it now."""
    g, vl, ve, a0 = _vars(ops, "gap", "v_l", "v_e", "a_0")
    premises = p.assumptions() + [
        ve >= 0,
        vl >= 0,
        a0 >= 0 - p.brake_normal,
        a0 <= 0 * a0 + p.accel_max,
        # plan_passes_per_step at k = 0: the prediction is the leader's state now (g_L(0) = g, v_L(0) = v_l)
        sd.is_safe_distance(g, ve, vl, a0, 0 * a0 + p.response_time, p, ops, p.numeric_margin),
    ]
    return premises, sd.invariant_holds(g, ve, vl, p, ops)


def _l17_step(ops: Any, p: ParamEnv, checked: bool = True) -> Obligation:
    """The committed step: inside the invariant w.r.t. both leaders, the hook's acceleration (``checked``) or
    the plan's a_k executed without the re-check (negative control) held for ε, leaders as L1 allows."""
    leaders, ve, planned, execute, states = _l17_vars(ops)
    premises = p.assumptions() + _inside_the_invariants(ops, p, leaders, ve, states)
    if checked:
        a = committed_step_acceleration(leaders, ve, planned, execute, p, ops)
    else:  # the plan's step executed as planned: normal range, no re-check
        premises += [planned >= 0 - p.brake_normal, planned <= 0 * planned + p.accel_max]
        a = planned
    return premises, _invariants_after_one_period(ops, p, leaders, ve, states, a)


def l17_plan_commitment(ops: Any, p: ParamEnv) -> Obligation:
    """L17 (verified lane-change plans): a plan that passes the per-step check keeps the invariant over the
    whole manoeuvre, with the ES fallback at any step.

    Start: step 0 of :func:`cavshield.shield.lane_change_plan.plan_passes_per_step` w.r.t. a leader
    (``is_safe_distance(g, v_e, v_l, a_0, ρ, margin)``, a_0 in the normal range; the prediction at t = 0 is the
    leader's state itself) ⇒ ``invariant_holds(g, v_e, v_l)``: the change starts inside the invariant w.r.t.
    both lanes' leaders (what rule 1 gave through L8; the target follower: step 0's follower term is Φ's rule
    2, L8 / L16). Step k: inside the invariant w.r.t. both leaders, the applied acceleration a =
    :func:`cavshield.proofs.model.committed_step_acceleration` (a_k where the hook executes it and the fresh
    re-check ``commitment_step_safe`` passes w.r.t. both leaders, else Φ's decision: clip, ES or -b_ego),
    held for ε, with both leaders anywhere L1 allows: a >= -b_ego and ``invariant_holds(g_i + x_li -
    travel(v_e, a, ε), v_e(ε), w_i)`` for both. By induction over the N = T_lc / ε steps (and L9 after
    it), the headway stays > D_s; the prediction (``planning_brake``) never enters: a leader braking harder
    only turns a step into Φ's decision (ES at worst).
    """
    start_premises, start_claim = _l17_start(ops, p)
    step_premises, step_claim = _l17_step(ops, p)
    assumptions = p.assumptions()
    n = len(assumptions)
    start = ops.implies(ops.all_(*start_premises[n:]), start_claim)
    step = ops.implies(ops.all_(*step_premises[n:]), step_claim)
    return assumptions, ops.all_(start, step)


def l17_start_from_f0(ops: Any, p: ParamEnv) -> Obligation:
    """L17 (start) from F0 at (b_ego, v_e, a_0, 0, ρ): v_e^2/(2 b_ego) = d(v_e, a_0, 0) <= d(v_e, a_0, ρ)."""
    premises, claim = _l17_start(ops, p)
    g, vl, ve, a0 = _vars(ops, "gap", "v_l", "v_e", "a_0")
    zero = 0 * ve
    return premises + [
        _inst(ops, _l2(ops, p.brake_ego, ve, a0, zero, zero + p.response_time)),
        _inst(ops, f_stopping_distance_order(ops, p.brake_ego, p.brake_ego, ve, ve)),
    ], claim


def _l17_recheck(ops: Any, p: Any, g: Any, ve: Any, vl: Any, planned: Any) -> Obligation:
    hyps = [ve >= 0, vl >= 0, lcp.commitment_step_safe(g, ve, vl, planned, p, ops)]
    rho = 0 * ve + p.response_time
    return hyps, ops.all_(planned >= 0 - p.brake_ego, sd.is_safe_distance(g, ve, vl, planned, rho, p, ops))


def l17_recheck_safe(ops: Any, p: ParamEnv) -> Obligation:
    """L17 (re-check): a committed step that passes ``commitment_step_safe`` w.r.t. a leader is >= -b_ego and
    safe to hold for ρ w.r.t. it (the shield's acceptance, margin >= 0 dropped)."""
    g, vl, ve, planned = _vars(ops, "gap", "v_l", "v_e", "a_plan")
    hyps, concl = _l17_recheck(ops, p, g, ve, vl, planned)
    return p.assumptions() + hyps, concl


def l17_phi_fallback(ops: Any, p: ParamEnv) -> Obligation:
    """L17 (fallback): inside the invariant w.r.t. both leaders, Φ's decision with a_k as the desired
    acceleration is >= -b_ego and safe w.r.t. each (L9's Φ step at these terms)."""
    leaders, ve, planned, _, _ = _l17_vars(ops)
    return _phi_accepts_safe(ops, p, leaders, ve, planned)


def l17_step_from_facts(ops: Any, p: ParamEnv) -> Obligation:
    """L17 (step) from the re-check, the fallback, F9 (congruence in a) and L3 at t = ε for each leader."""
    premises, claim = _l17_step(ops, p)
    leaders, ve, planned, execute, states = _l17_vars(ops)
    a = committed_step_acceleration(leaders, ve, planned, execute, p, ops)
    phi = phi_acceleration(leaders, ve, planned, p, ops)
    rho, eps = 0 * ve + p.response_time, 0 * ve + p.control_period
    facts = [_inst(ops, _phi_sound(ops, p, leaders, ve, planned))]
    facts += [_inst(ops, _l17_recheck(ops, p, g, ve, vl, planned)) for g, vl in leaders]
    facts += [_inst(ops, f_safe_congruence(ops, g, ve, vl, a, x, rho, p)) for g, vl in leaders for x in (planned, phi)]
    facts += [_inst(ops, _l3(ops, p, g, ve, vl, a, eps, xl, w)) for (g, vl), (xl, w) in zip(leaders, states)]
    return premises + facts, claim
