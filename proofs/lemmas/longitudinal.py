"""Lemmas L1–L7 (and the facts F0, F5 stated with them): the longitudinal invariant and its induction.

L1 worst-case neighbour (braking at b_other reaches least far); L2 the ego's stopping point within a
period; L4 headway > D_s at every instant (F5: its generic form with free brakes, proved by four case
steps); L3 the invariant at every instant of a period; L5 the emergency stop is admissible from every
invariant state; L6 the closed form is RSS (Def. 1, arXiv:1708.06374v6) + D_s and the invariant /
acceleration rule are Loos–Platzer's (FM 2011); L7 the admissible accelerations are the interval
[-b_ego, a*) and the envelope is exact.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cavshield.proofs.lemmas.base import Obligation, _brakes, _inst, _vars
from cavshield.proofs.lemmas.facts import (
    f_braking_speed_order,
    f_braking_stop_point,
    f_plan_stop_point,
    f_slower_rear_travels_less,
    f_stopping_distance_order,
    f_travel_semigroup,
)
from cavshield.proofs.model import (
    ParamEnv,
    ego_plan_travel,
    leader_reachable,
    speed_after,
    travel,
)
from cavshield.shield import emergency as em
from cavshield.shield import lane_change as lc
from cavshield.shield import safe_distance as sd


def l1_base_case(ops: Any, p: ParamEnv) -> Obligation:
    """L1 (base): at T = 0 the neighbour's own state (x = 0, w = v0) satisfies the three bounds."""
    (v0,) = _vars(ops, "v0")
    premises = p.assumptions() + [v0 >= 0]
    claim = ops.all_(*leader_reachable(ops, v0, 0 * v0, 0 * v0, v0, p.brake_other))
    return premises, claim


def l1_worst_case_neighbour(ops: Any, p: ParamEnv) -> Obligation:
    """L1: one piece of any admissible behaviour preserves the braking-trajectory bounds (induction step).

    A neighbour that started at speed v0 and, at time T >= 0, is at x >= travel(v0, -b, T) with speed
    w >= speed_after(v0, -b, T) and worst-case stopping point x + w^2/(2b) >= v0^2/(2b), holding any
    u ∈ [-b_other, a_other_max] for any τ >= 0 (speed clamped at 0), satisfies the same bounds at T + τ.
    With the base case T = 0, by induction over the pieces every piecewise-constant behaviour stays at
    or ahead of braking at b_other at every instant (τ is arbitrary, so every instant inside a piece is
    covered), and never moves its worst-case stopping point backwards.
    """
    v0, t0, x, w, u, tau = _vars(ops, "v0", "T", "x", "w", "u", "tau")
    b = p.brake_other
    premises = (
        p.assumptions()
        + [v0 >= 0, t0 >= 0, tau >= 0, u >= 0 - b, u <= p.accel_other_max]
        + leader_reachable(ops, v0, t0, x, w, b)
    )
    x1 = x + travel(w, u, tau, ops)
    w1 = speed_after(w, u, tau, ops)
    return premises, ops.all_(*leader_reachable(ops, v0, t0 + tau, x1, w1, b))


def _l2(ops: Any, b: Any, v: Any, a: Any, t: Any, tau: Any) -> Obligation:
    hyps = [b > 0, v >= 0, a >= 0 - b, t >= 0, t <= tau]
    position = travel(v, a, t, ops)
    shield_t = sd.distance_accelerate_then_brake(v, a, t, b, ops)
    shield_0 = sd.distance_accelerate_then_brake(v, a, 0 * t, b, ops)
    concl = ops.all_(
        position + sd.stopping_distance(speed_after(v, a, t, ops), b, ops) == shield_t,
        sd.stopping_distance(v, b, ops) == shield_0,
        shield_0 <= shield_t,
        shield_t <= sd.distance_accelerate_then_brake(v, a, tau, b, ops),
        position <= shield_t,
    )
    return hyps, concl


def l2_stopping_point_within_period(ops: Any, p: ParamEnv) -> Obligation:
    """L2: over a period, the ego's stopping point lies between its values at the period's ends.

    Holding a >= -b_ego for τ >= 0 (speed clamped at 0), the stopping point at t ∈ [0, τ],
    SP(t) = travel(v, a, t) + v(t)^2 / (2 b_ego) (where it stands still if it brakes at b_ego from t),
    equals the shield's ``distance_accelerate_then_brake(v, a, t, b_ego)`` and is non-decreasing:
    SP(0) = v^2/(2 b_ego) <= SP(t) <= SP(τ); and the ego's position travel(v, a, t) <= SP(t).
    """
    v, a, t, tau = _vars(ops, "v_e", "a", "t", "tau")
    hyps, concl = _l2(ops, p.brake_ego, v, a, t, tau)
    return p.assumptions() + hyps, concl


def _l4(ops: Any, q: Any, g: Any, vr: Any, vf: Any, a: Any, h: Any, t: Any, xf: Any) -> Obligation:
    """Generic L4 for a rear vehicle (brake q.brake_ego) behind a front one (worst braking q.brake_other)."""
    hyps = [
        q.brake_ego > 0,
        q.brake_ego <= q.brake_other,
        vr >= 0,
        vf >= 0,
        h >= 0,
        t >= 0,
        a >= 0 - q.brake_ego,
        sd.is_safe_distance(g, vr, vf, a, h, q, ops),
        xf >= travel(vf, 0 - q.brake_other, t, ops),
    ]
    concl = g + xf - ego_plan_travel(vr, a, h, q.brake_ego, t, ops) > q.min_headway
    return hyps, concl


_L4_NAMES = ("gap", "v_e", "v_l", "a", "hold", "t", "x_l")


def _l4_generic(ops: Any) -> tuple[Any, list[Any]]:
    q = _brakes(*_vars(ops, "b_rear", "b_front", "D"))
    return q, _vars(ops, *_L4_NAMES)


def l4_headway_every_instant(ops: Any, p: ParamEnv) -> Obligation:
    """L4: a safe acceleration keeps the headway > D_s at every instant t >= 0, not only at samples.

    If a >= -b_ego and ``is_safe_distance(gap, v_e, v_l, a, ρ)``, then for every real t >= 0, with the
    ego on the predicate's plan (hold a for ρ, then brake at b_ego; exact, stopping inside either phase)
    and the leader anywhere L1 allows (x_l(t) >= travel(v_l, -b_other, t)):
    gap + x_l(t) - x_e(t) > D_s. The control period t ∈ [0, ε] ⊆ [0, ρ] is included.
    """
    g, ve, vl, a, t, xl = _vars(ops, "gap", "v_e", "v_l", "a", "t", "x_l")
    hyps, concl = _l4(ops, p, g, ve, vl, a, p.response_time, t, xl)
    # F5's own brake hypotheses (0 < b_rear <= b_front) are side conditions here: in p.assumptions() when
    # symbolic; with concrete values they are facts that hold or not (and then L4 may be refuted).
    return p.assumptions() + hyps[2:], concl


def _l4_case(which: str) -> Callable[[Any, ParamEnv], Obligation]:
    """Case steps of F5 = generic L4 (free brakes b_rear <= b_front, headway D, hold h)."""

    def step(ops: Any, p: ParamEnv) -> Obligation:
        q, (g, vr, vf, a, h, t, xf) = _l4_generic(ops)
        hyps, concl = _l4(ops, q, g, vr, vf, a, h, t, xf)
        br, bf = q.brake_ego, q.brake_other
        v_front = speed_after(vf, 0 - bf, t, ops)
        if which.startswith("hold"):
            hyps = hyps + [t <= h]
            v_rear = speed_after(vr, a, t, ops)
        else:
            hyps = hyps + [t > h]
            v_rear = speed_after(speed_after(vr, a, h, ops), 0 - br, t - h, ops)
        faster = v_rear >= v_front
        if which in ("hold/rear-faster", "brake/rear-faster"):  # the stopping points are ordered
            rear_stop = (
                _l2(ops, br, vr, a, t, h) if which.startswith("hold") else f_plan_stop_point(ops, br, vr, a, h, t)
            )
            hyps += [
                faster,
                _inst(ops, rear_stop),
                _inst(ops, f_braking_stop_point(ops, bf, vf, t)),
                _inst(ops, f_stopping_distance_order(ops, br, bf, v_rear, v_front)),
            ]
        elif which == "hold/rear-slower":
            hyps += [ops.not_(faster), _inst(ops, f_slower_rear_travels_less(ops, br, bf, vr, vf, a, t))]
        elif which == "brake/rear-slower":
            v_h = speed_after(vr, a, h, ops)
            vf_h = speed_after(vf, 0 - bf, h, ops)
            hyps += [
                ops.not_(faster),
                _inst(ops, f_travel_semigroup(ops, vf, 0 - bf, h, t - h)),
                _inst(ops, f_braking_speed_order(ops, br, bf, v_h, vf_h, t - h)),
                _inst(ops, f_slower_rear_travels_less(ops, br, bf, vr, vf, a, h)),
                _inst(ops, f_slower_rear_travels_less(ops, br, bf, v_h, vf_h, 0 - br, t - h)),
            ]
        else:  # pragma: no cover
            raise ValueError(which)
        return hyps, concl

    step.__name__ = f"l4_case_{which.replace('/', '_').replace('-', '_')}"
    step.__doc__ = f"F5 (generic L4), case {which}."
    return step


def f_headway(ops: Any, p: ParamEnv) -> Obligation:
    """F5: generic L4 for free brakes 0 < b_rear <= b_front, headway D and hold h >= 0 (L4, L8 use it)."""
    q, (g, vr, vf, a, h, t, xf) = _l4_generic(ops)
    return _l4(ops, q, g, vr, vf, a, h, t, xf)


def l4_from_f5(ops: Any, p: ParamEnv) -> Obligation:
    """L4 from F5 at b_rear = b_ego, b_front = b_other, D = D_s, h = ρ."""
    premises, claim = l4_headway_every_instant(ops, p)
    g, ve, vl, a, t, xl = _vars(ops, "gap", "v_e", "v_l", "a", "t", "x_l")
    return premises + [_inst(ops, _l4(ops, p, g, ve, vl, a, p.response_time, t, xl))], claim


def _l3(
    ops: Any, p: Any, g: Any, ve: Any, vl: Any, a: Any, t: Any, xl: Any, w: Any, leader_brake: Any = None
) -> Obligation:
    b_true = p.brake_other if leader_brake is None else leader_brake
    hyps = [
        ve >= 0,
        vl >= 0,
        t >= 0,
        t <= p.control_period,
        sd.invariant_holds(g, ve, vl, p, ops),
        a >= 0 - p.brake_ego,
        sd.is_safe_distance(g, ve, vl, a, 0 * g + p.response_time, p, ops),
    ] + leader_reachable(ops, vl, t, xl, w, b_true)
    gap_t = g + xl - travel(ve, a, t, ops)
    return hyps, sd.invariant_holds(gap_t, speed_after(ve, a, t, ops), w, p, ops)


def l3_invariant_within_period(ops: Any, p: ParamEnv, leader_brake: Any = None) -> Obligation:
    """L3: invariant at the period's start + a Φ-accepted acceleration ⇒ invariant at every t ∈ [0, ε].

    Φ accepts (re-checks) an applied acceleration a iff a >= -b_ego and
    ``is_safe_distance(gap, v_e, v_l, a, ρ)``. The leader's state (x_l, w) at t is any state L1 allows;
    the ego holds a (exact, clamped). Claim: ``invariant_holds(gap + x_l - travel(v_e, a, t), v_e(t), w)``.

    ``leader_brake`` replaces the leader's true braking bound (negative control: harder than b_other).
    """
    g, ve, vl, a, t, xl, w = _vars(ops, "gap", "v_e", "v_l", "a", "t", "x_l", "w_l")
    hyps, concl = _l3(ops, p, g, ve, vl, a, t, xl, w, leader_brake)
    return p.assumptions() + hyps, concl


def l3_from_facts(ops: Any, p: ParamEnv) -> Obligation:
    """L3 from L4 (headway part) and L2 (stopping point part) at the same terms."""
    premises, claim = l3_invariant_within_period(ops, p)
    g, ve, vl, a, t, xl, w = _vars(ops, "gap", "v_e", "v_l", "a", "t", "x_l", "w_l")
    premises = premises + [
        _inst(ops, _l4(ops, p, g, ve, vl, a, p.response_time, t, xl)),
        _inst(ops, _l2(ops, p.brake_ego, ve, a, t, p.response_time)),
    ]
    return premises, claim


def _l5_brake(ops: Any, p: Any, g: Any, ve: Any, vl: Any) -> Obligation:
    hyps = [ve >= 0, vl >= 0, sd.invariant_holds(g, ve, vl, p, ops)]
    return hyps, sd.is_safe_distance(g, ve, vl, 0 * g - p.brake_ego, 0 * g + p.response_time, p, ops)


def l5_full_brake_safe(ops: Any, p: ParamEnv) -> Obligation:
    """L5 (core): invariant ⇒ braking at -b_ego is safe to hold for ρ (d(v, -b_ego, ρ) = v^2/(2 b_ego))."""
    g, ve, vl = _vars(ops, "gap", "v_e", "v_l")
    hyps, concl = _l5_brake(ops, p, g, ve, vl)
    return p.assumptions() + hyps, concl


def l5_emergency_stop_admissible(ops: Any, p: ParamEnv) -> Obligation:
    """L5: from every invariant state w.r.t. two leaders, ES's envelope is non-empty and its acceleration safe.

    With a*_i = ``max_safe_acceleration(gap_i, v_e, v_l_i, ρ)`` and a*_min = min(a*_1, a*_2) (the shield's
    ES over the leaders of both lanes of a running change), for any desired acceleration: both
    ``acceleration_envelope``s are non-empty, -b_ego is safe w.r.t. each leader, and
    a_ES = ``emergency_acceleration(desired, a*_min)`` has a_ES >= -b_ego and is safe w.r.t. each
    leader; and the shield's own ``emergency_obligation_holds`` is true.
    """
    g1, g2, ve, v1, v2, desired = _vars(ops, "gap_1", "gap_2", "v_e", "v_l1", "v_l2", "desired")
    rho = 0 * ve + p.response_time
    premises = p.assumptions() + [
        ve >= 0,
        v1 >= 0,
        v2 >= 0,
        sd.invariant_holds(g1, ve, v1, p, ops),
        sd.invariant_holds(g2, ve, v2, p, ops),
    ]
    sup1 = sd.max_safe_acceleration(g1, ve, v1, rho, p, ops)
    sup2 = sd.max_safe_acceleration(g2, ve, v2, rho, p, ops)
    a_es = em.emergency_acceleration(desired, ops.minimum(sup1, sup2), p, ops)
    brake = 0 * ve - p.brake_ego
    claim = ops.all_(
        sd.acceleration_envelope(g1, ve, v1, rho, p, ops)[1],
        sd.acceleration_envelope(g2, ve, v2, rho, p, ops)[1],
        sd.is_safe_distance(g1, ve, v1, brake, rho, p, ops),
        sd.is_safe_distance(g2, ve, v2, brake, rho, p, ops),
        a_es >= brake,
        sd.is_safe_distance(g1, ve, v1, a_es, rho, p, ops),
        sd.is_safe_distance(g2, ve, v2, a_es, rho, p, ops),
        em.emergency_obligation_holds(g1, ve, v1, desired, p, ops),
    )
    return premises, claim


def l5_from_facts(ops: Any, p: ParamEnv) -> Obligation:
    """L5 from its core (-b_ego safe) and L7 (safe ⇔ a < a*) at a = -b_ego and at both ES accelerations."""
    premises, claim = l5_emergency_stop_admissible(ops, p)
    g1, g2, ve, v1, v2, desired = _vars(ops, "gap_1", "gap_2", "v_e", "v_l1", "v_l2", "desired")
    rho = 0 * ve + p.response_time
    sup1 = sd.max_safe_acceleration(g1, ve, v1, rho, p, ops)
    sup2 = sd.max_safe_acceleration(g2, ve, v2, rho, p, ops)
    a_es = em.emergency_acceleration(desired, ops.minimum(sup1, sup2), p, ops)
    a_es_1 = em.emergency_acceleration(desired, sup1, p, ops)
    brake = 0 * ve - p.brake_ego
    facts = [_inst(ops, _l5_brake(ops, p, g1, ve, v1)), _inst(ops, _l5_brake(ops, p, g2, ve, v2))]
    for g, vl in ((g1, v1), (g2, v2)):
        for a in (brake, a_es, a_es_1):
            facts.append(_inst(ops, _l7_exact(ops, p, g, ve, vl, a, rho)))
    return premises + facts, claim


def rss_reference(v_rear: Any, v_front: Any, rho: Any, accel: Any, brake_min: Any, brake_max: Any, ops: Any) -> Any:
    """RSS safe longitudinal distance, written independently of the shield (Def. 1, arXiv:1708.06374v6).

    d_min = [v_r ρ + a ρ^2/2 + (v_r + ρ a)^2 / (2 b_min) - v_f^2 / (2 b_max)]_+ .
    """
    v_end = v_rear + rho * accel
    d = v_rear * rho + accel * rho * rho / 2 + v_end * v_end / (2 * brake_min) - v_front * v_front / (2 * brake_max)
    return ops.maximum(d, 0 * d)


def l6_literature(ops: Any, p: ParamEnv) -> Obligation:
    """L6: the shield's closed form is RSS + D_s, and its invariant / accel rule are Loos–Platzer's.

    For v_e, v_l >= 0, every gap and every a with v_e + a ε >= 0:
    (a) ``safe_distance(v_e, v_l, a_max, ρ) = D_s + d_RSS(v_e, v_l; ρ, a_max, b_ego, b_other)``;
    (b) ``rss_safe_longitudinal_distance_same_direction`` = d_RSS for ρ_f, a_other_max, b_f, b_ego;
    (c) ``invariant_holds`` ⇔ gap > D_s ∧ x_f + v_e^2/(2 b_ego) < x_l + v_l^2/(2 b_other), with
        x_l - x_f = gap - D_s (Loos–Platzer's safe distance, FM 2011, shifted by D_s);
    (d) ``is_safe_distance(gap, v_e, v_l, a, ε)`` ⇔ gap > D_s ∧ x_f + v_e^2/(2b) + (a/b + 1)(a ε^2/2 + ε v_e)
        < x_l + v_l^2/(2B) (Loos–Platzer's acceleration condition, b = b_ego, B = b_other).
    """
    g, ve, vl, a = _vars(ops, "gap", "v_e", "v_l", "a")
    eps, b, big_b, dsafe = p.control_period, p.brake_ego, p.brake_other, p.min_headway
    premises = p.assumptions() + [ve >= 0, vl >= 0, ve + a * eps >= 0]
    rss = rss_reference(ve, vl, p.response_time, p.accel_max, b, big_b, ops)
    rss_f = rss_reference(ve, vl, p.follower_response_time, p.accel_other_max, p.follower_brake, b, ops)
    lp_margin = g - dsafe  # x_l - x_f, measured past D_s
    lp_invariant = ops.all_(g > dsafe, ve * ve / (2 * b) < lp_margin + vl * vl / (2 * big_b))
    lp_accel = ops.all_(
        g > dsafe, ve * ve / (2 * b) + (a / b + 1) * (a * eps * eps / 2 + eps * ve) < lp_margin + vl * vl / (2 * big_b)
    )
    claim = ops.all_(
        sd.safe_distance(ve, vl, 0 * ve + p.accel_max, 0 * ve + p.response_time, p, ops) == dsafe + rss,
        lc.rss_safe_longitudinal_distance_same_direction(
            ve, vl, p.follower_response_time, p.accel_other_max, p.follower_brake, b, ops
        )
        == rss_f,
        sd.invariant_holds(g, ve, vl, p, ops) == lp_invariant,
        sd.is_safe_distance(g, ve, vl, a, 0 * ve + eps, p, ops) == lp_accel,
    )
    return premises, claim


def _l7_exact(ops: Any, p: Any, g: Any, ve: Any, vl: Any, a: Any, tau: Any) -> Obligation:
    hyps = [g > p.min_headway, ve >= 0, vl >= 0, tau > 0]
    sup = sd.max_safe_acceleration(g, ve, vl, tau, p, ops)
    return hyps, sd.is_safe_distance(g, ve, vl, a, tau, p, ops) == (a < sup)


def l7_safe_iff_below_sup(ops: Any, p: ParamEnv) -> Obligation:
    """L7: for gap > D_s, v_e, v_l >= 0, τ > 0 and every real a: safe(a, τ) ⇔ a < a* (the closed form)."""
    g, ve, vl, a, tau = _vars(ops, "gap", "v_e", "v_l", "a", "tau")
    hyps, concl = _l7_exact(ops, p, g, ve, vl, a, tau)
    return p.assumptions() + hyps, concl


def l7_envelope_exact(ops: Any, p: ParamEnv) -> Obligation:
    """L7 (envelope): for a ∈ [-b_ego, a_max): safe ⇔ (non-empty ∧ a < upper) of ``acceleration_envelope``;
    for a ∈ [-b_ego, a_max]: (non-empty ∧ a < upper) ⇒ safe (the open end at a_max is conservative)."""
    g, ve, vl, a, tau = _vars(ops, "gap", "v_e", "v_l", "a", "tau")
    premises = p.assumptions() + [ve >= 0, vl >= 0, tau > 0, a >= 0 - p.brake_ego, a <= p.accel_max]
    safe = sd.is_safe_distance(g, ve, vl, a, tau, p, ops)
    upper, nonempty = sd.acceleration_envelope(g, ve, vl, tau, p, ops)
    accepted = ops.all_(nonempty, a < upper)
    claim = ops.all_(ops.implies(accepted, safe), ops.implies(a < p.accel_max, safe == accepted))
    return premises, claim


def l7_envelope_from_exact(ops: Any, p: ParamEnv) -> Obligation:
    """L7 (envelope) from L7 (safe ⇔ a < a*) at a and at -b_ego, and from L7 (empty case)."""
    premises, claim = l7_envelope_exact(ops, p)
    g, ve, vl, a, tau = _vars(ops, "gap", "v_e", "v_l", "a", "tau")
    return premises + [
        _inst(ops, _l7_exact(ops, p, g, ve, vl, a, tau)),
        _inst(ops, _l7_exact(ops, p, g, ve, vl, 0 * a - p.brake_ego, tau)),
        _inst(ops, _l7_empty(ops, p, g, ve, vl, a, tau)),
    ], claim


def l7_monotone(ops: Any, p: ParamEnv) -> Obligation:
    """L7 (monotonicity): a_1 <= a_2 and a_2 safe ⇒ a_1 safe, for any hold τ >= 0 (no square root)."""
    g, ve, vl, a1, a2, tau = _vars(ops, "gap", "v_e", "v_l", "a_1", "a_2", "tau")
    premises = p.assumptions() + [ve >= 0, vl >= 0, tau >= 0, a1 <= a2, sd.is_safe_distance(g, ve, vl, a2, tau, p, ops)]
    return premises, sd.is_safe_distance(g, ve, vl, a1, tau, p, ops)


def _l7_empty(ops: Any, p: Any, g: Any, ve: Any, vl: Any, a: Any, tau: Any) -> Obligation:
    hyps = [g <= p.min_headway, ve >= 0, vl >= 0, tau > 0]
    return hyps, ops.all_(
        ops.not_(sd.is_safe_distance(g, ve, vl, a, tau, p, ops)),
        ops.not_(sd.acceleration_envelope(g, ve, vl, tau, p, ops)[1]),
    )


def l7_no_gap_no_action(ops: Any, p: ParamEnv) -> Obligation:
    """L7 (empty case): gap <= D_s ⇒ no acceleration is safe and the envelope is empty."""
    g, ve, vl, a, tau = _vars(ops, "gap", "v_e", "v_l", "a", "tau")
    hyps, concl = _l7_empty(ops, p, g, ve, vl, a, tau)
    return p.assumptions() + hyps, concl
