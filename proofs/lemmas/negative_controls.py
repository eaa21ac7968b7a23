"""Negative controls NC1–NC10: broken variants of the lemmas' premises that must yield counterexamples.

Each drops one condition the shield's guarantee rests on (the brake order, the period term, the declared
bound's check, the phantom obstacle, the delay, the own-state inflation, rule 2''s a_max, the per-step
re-check) and states the same claim; a solver model refuting it shows the condition is needed.
"""

from __future__ import annotations

from typing import Any

from cavshield.proofs.lemmas.base import Obligation, _vars
from cavshield.proofs.lemmas.delay import _l15
from cavshield.proofs.lemmas.lane_change import _l16
from cavshield.proofs.lemmas.longitudinal import _l3, _l4, l3_invariant_within_period
from cavshield.proofs.lemmas.perception import _L11_NAMES, _declared, _l3_declared, _l4_declared, _l13_premises
from cavshield.proofs.lemmas.plans import _l17_step
from cavshield.proofs.model import (
    ParamEnv,
    speed_after,
    travel,
)
from cavshield.shield import safe_distance as sd


def nc_brake_order_violated(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: L4 with b_ego > b_other (the ego out-brakes the worst-case leader) must fail."""
    g, ve, vl, a, t, xl = _vars(ops, "gap", "v_e", "v_l", "a", "t", "x_l")
    b_ego = p.brake_ego if p.symbolic else ops.real("b_ego_unsound")
    q = p.replace(brake_ego=b_ego)
    hyps, concl = _l4(ops, q, g, ve, vl, a, q.response_time, t, xl)
    hyps = [h for h in hyps if h is not hyps[1]]  # drop b_ego <= b_other ...
    premises = q.assumptions(drop=("brake_order",)) + hyps + [b_ego > q.brake_other]  # ... assume the converse
    return premises, concl


def nc_neighbour_brakes_harder(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: L3 with a leader braking harder than b_other (b_true > b_other) must fail."""
    b_true = ops.real("b_true")
    premises, claim = l3_invariant_within_period(ops, p, leader_brake=b_true)
    return premises + [b_true > p.brake_other], claim


def nc_no_period_term(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: L3 when the shield's hold time is 0 (no ε term) while a is held for ε must fail."""
    q = p.replace(response_time=0 * p.control_period)
    g, ve, vl, a, t, xl, w = _vars(ops, "gap", "v_e", "v_l", "a", "t", "x_l", "w_l")
    hyps, concl = _l3(ops, q, g, ve, vl, a, t, xl, w)
    return q.assumptions(drop=("response_covers_period",)) + hyps, concl


def nc_declared_bound_below_brake_ego(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: L4 with a declared bound b_l < b_ego used unchecked (no ``leader_brake_bound``) must fail."""
    b_l = ops.real("b_declared")
    g, ve, vl, a, t, xl, _ = _vars(ops, *_L11_NAMES)
    hyps, concl = _l4_declared(ops, p, b_l, g, ve, vl, a, p.response_time, t, xl)
    return p.assumptions() + hyps + [b_l > 0, b_l < p.brake_ego], concl


def nc_leader_brakes_harder_than_declared(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: L11's L3 with a leader braking harder than the bound it declared must fail."""
    _, b_l = _declared(ops, p)
    b_true = ops.real("b_true")
    hyps, concl = _l3_declared(ops, p, b_l, *_vars(ops, *_L11_NAMES), b_true=b_true)
    return p.assumptions() + hyps + [b_true > b_l], concl


def nc_unknown_road_free(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: a shield that treats unknown road as free (no phantom) is refuted: a stationary
    obstacle just beyond the visibility limit is not stoppable for, although Φ's leader invariant held."""
    premises, a, _, (g_o, _, ve) = _l13_premises(ops, p, phantom=False)
    eps = p.control_period
    claim = sd.invariant_holds(g_o - travel(ve, a, eps, ops), speed_after(ve, a, eps, ops), 0 * ve, p, ops)
    return premises, claim


def nc_delay_ignored(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: a shield that ignores the delay (its check at δ = 0) while the ego's pending
    commands hold a_max for δ > 0 and the leader brakes at b_other: the check after the delay fails."""
    g, ve, vl, a, delay = _vars(ops, "gap", "v_e", "v_l", "a", "delta_world")  # the world's delay, free
    q = p.with_delay(delay)
    premises = p.assumptions() + [
        delay > 0,
        ve >= 0,
        vl >= 0,
        a >= 0 - p.brake_ego,
        sd.is_safe_distance(g, ve, vl, a, p.response_time, p, ops),
    ]
    xl, wl = travel(vl, 0 - p.brake_other, delay, ops), speed_after(vl, 0 - p.brake_other, delay, ops)
    x, w = sd.delay_travel(ve, q, ops), sd.delayed_speed(ve, q, ops)
    return premises, sd.is_safe_distance(g + xl - x, w, wl, a, p.response_time, p, ops)


def nc_own_error_ignored(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: a shield that takes its measured own speed and position as exact (no inflation)
    is refuted: a true state in the box fails the check the measurement passed."""
    return _l15(ops, p, inflate=False)


def nc_follower_assumed_cruising(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: rule 2' evaluated as if the follower cruised (a = 0) during its response time, while
    it may hold up to a_max, is refuted: the follower can leave its invariant."""
    return _l16(ops, p, cruising=True)


def nc_plan_without_recheck(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: a committed plan executed without the per-step check (a_k in the normal range,
    applied whatever the fresh state) is refuted: from inside the invariant it can leave it."""
    return _l17_step(ops, p, checked=False)
