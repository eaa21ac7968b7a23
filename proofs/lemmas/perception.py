"""Lemmas L10, L11 and L13: what the shield knows about its neighbours (perception boxes, V2V, visibility).

L10: the worst-case corners of perception / V2V boxes are sound (the predicates are monotone, the
reachable box's upper ends bound the travel and the speed). L11: a leader's declared braking bound
b_l = ``leader_brake_bound(d)`` may replace b_other for that leader (L3, L4, L5's core at b_l). L13:
unknown road is not free road: with the phantom stationary obstacle at the visibility limit, Φ keeps
the ego able to stop for every hidden stationary obstacle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cavshield.proofs.lemmas.base import Fact, Obligation, _inst, _vars
from cavshield.proofs.lemmas.longitudinal import _l2, _l3, _l4
from cavshield.proofs.lemmas.phi import _phi_accepts_safe, _phi_sound
from cavshield.proofs.model import (
    ParamEnv,
    ego_plan_travel,
    leader_reachable,
    phi_acceleration,
    speed_after,
    travel,
)
from cavshield.shield import lane_change as lc
from cavshield.shield import safe_distance as sd
from cavshield.shield import visibility as vis


def l10_box_worst_case(ops: Any, p: ParamEnv) -> Obligation:
    """L10: the worst-case corners of perception boxes are sound (the shield evaluates only the corners).

    (a) ``is_safe_distance`` is monotone: safe at (gap, v_l) ⇒ safe at every (gap', v_l') with
        gap' >= gap, v_l' >= v_l >= 0 (a leader's box is taken at its lowest gap and speed; this covers
        ``invariant_holds`` and ``lane_change_leader_safe``, which are instances);
    (b) ``is_safe_cut_in`` is monotone: true at (gap_f, v_f) ⇒ true at gap_f' >= gap_f, 0 <= v_f' <= v_f
        (a follower's box is taken at its lowest gap and highest speed);
    (c) the reachable box's upper bounds (``cavshield.shield.reachability.reachable_box``) are sound: holding any
        u <= a_other_max for τ >= 0 from speed w <= w_hi, travel <= w_hi τ + a_other_max τ^2/2 and
        speed <= w_hi + a_other_max τ (its lower bounds are L1).
    """
    g, g2, ve, vl, vl2, a, tau = _vars(ops, "gap", "gap_2", "v_e", "v_l", "v_l2", "a", "tau")
    gf, gf2, vf, vf2 = _vars(ops, "gap_f", "gap_f2", "v_f", "v_f2")
    w, w_hi, u = _vars(ops, "w", "w_hi", "u")
    premises = p.assumptions() + [
        ve >= 0,
        vl >= 0,
        vl2 >= vl,
        g2 >= g,
        tau >= 0,
        vf2 >= 0,
        vf2 <= vf,
        gf2 >= gf,
        w >= 0,
        w <= w_hi,
        u <= p.accel_other_max,
    ]
    parts = _l10_parts(ops, p, g, g2, ve, vl, vl2, a, tau, gf, gf2, vf, vf2, w, w_hi, u)
    return premises, ops.all_(*parts.values())


def _l10_parts(ops, p, g, g2, ve, vl, vl2, a, tau, gf, gf2, vf, vf2, w, w_hi, u) -> dict[str, Any]:
    return {
        "leader box": ops.implies(
            sd.is_safe_distance(g, ve, vl, a, tau, p, ops), sd.is_safe_distance(g2, ve, vl2, a, tau, p, ops)
        ),
        "follower box": ops.implies(lc.is_safe_cut_in(gf, ve, vf, p, ops), lc.is_safe_cut_in(gf2, ve, vf2, p, ops)),
        "upper travel": travel(w, u, tau, ops) <= w_hi * tau + p.accel_other_max * tau * tau / 2,
        "upper speed": speed_after(w, u, tau, ops) <= w_hi + p.accel_other_max * tau,
    }


def _l10_step(part: str) -> Callable[[Any, ParamEnv], Obligation]:
    def step(ops: Any, p: ParamEnv) -> Obligation:
        premises, _ = l10_box_worst_case(ops, p)
        names = ("gap", "gap_2", "v_e", "v_l", "v_l2", "a", "tau", "gap_f", "gap_f2", "v_f", "v_f2", "w", "w_hi", "u")
        return premises, _l10_parts(ops, p, *_vars(ops, *names))[part]

    step.__name__ = "l10_" + part.replace(" ", "_")
    step.__doc__ = f"L10, part {part!r}."
    return step


def _declared(ops: Any, p: ParamEnv) -> tuple[Any, Any]:
    """``(d, b_l)``: a free declared bound d and the shield's bound b_l = ``leader_brake_bound(d)``."""
    declared = ops.real("b_declared")
    return declared, sd.leader_brake_bound(declared, p, ops)


def _l4_declared(ops: Any, p: Any, b_l: Any, g: Any, ve: Any, vl: Any, a: Any, h: Any, t: Any, xl: Any) -> Obligation:
    """L4 through the shield's ``brake_leader`` path: safe w.r.t. b_l, the leader brakes no harder than b_l."""
    hyps = [
        ve >= 0,
        vl >= 0,
        h >= 0,
        t >= 0,
        a >= 0 - p.brake_ego,
        sd.is_safe_distance(g, ve, vl, a, h, p, ops, 0, b_l),
        xl >= travel(vl, 0 - b_l, t, ops),
    ]
    return hyps, g + xl - ego_plan_travel(ve, a, h, p.brake_ego, t, ops) > p.min_headway


def _l3_declared(
    ops: Any, p: Any, b_l: Any, g: Any, ve: Any, vl: Any, a: Any, t: Any, xl: Any, w: Any, b_true: Any = None
) -> Obligation:
    """L3 through the shield's ``brake_leader`` path; the leader's true bound is ``b_true`` (default b_l)."""
    hyps = [
        ve >= 0,
        vl >= 0,
        t >= 0,
        t <= p.control_period,
        sd.invariant_holds(g, ve, vl, p, ops, 0, b_l),
        a >= 0 - p.brake_ego,
        sd.is_safe_distance(g, ve, vl, a, 0 * g + p.response_time, p, ops, 0, b_l),
    ] + leader_reachable(ops, vl, t, xl, w, b_l if b_true is None else b_true)
    gap_t = g + xl - travel(ve, a, t, ops)
    return hyps, sd.invariant_holds(gap_t, speed_after(ve, a, t, ops), w, p, ops, 0, b_l)


def l11_bound_in_range(ops: Any, p: ParamEnv) -> Obligation:
    """L11 (side condition): for every declared d (any real), b_l = ``leader_brake_bound(d)`` has
    b_ego <= b_l <= b_other, and b_l is d or b_other."""
    declared, b_l = _declared(ops, p)
    claim = ops.all_(
        b_l >= p.brake_ego,
        b_l <= p.brake_other,
        ops.or_(b_l == declared, b_l == p.brake_other),
    )
    return p.assumptions(), claim


_L11_NAMES = ("gap", "v_e", "v_l", "a", "t", "x_l", "w_l")


def l11_headway(ops: Any, p: ParamEnv) -> Obligation:
    """L11 (L4 at b_l): safe w.r.t. b_l and a leader braking no harder than b_l ⇒ headway > D_s for all t >= 0."""
    _, b_l = _declared(ops, p)
    g, ve, vl, a, t, xl, _ = _vars(ops, *_L11_NAMES)
    hyps, concl = _l4_declared(ops, p, b_l, g, ve, vl, a, p.response_time, t, xl)
    return p.assumptions() + hyps, concl


def _f5_at_declared_bound(ops: Any, p: ParamEnv) -> list[Fact]:
    """L11's side condition (b_ego <= b_l <= b_other) and F5 at b_rear = b_ego, b_front = b_l, D = D_s, h = ρ,
    instantiated at the terms of :data:`_L11_NAMES`."""
    _, b_l = _declared(ops, p)
    g, ve, vl, a, t, xl, _ = _vars(ops, *_L11_NAMES)
    q = p.replace(brake_other=b_l)
    return [_inst(ops, l11_bound_in_range(ops, p)), _inst(ops, _l4(ops, q, g, ve, vl, a, p.response_time, t, xl))]


def l11_headway_from_f5(ops: Any, p: ParamEnv) -> Obligation:
    """L11 (L4 at b_l) from F5 at b_rear = b_ego, b_front = b_l (b_ego <= b_l: L11's side condition)."""
    premises, claim = l11_headway(ops, p)
    return premises + _f5_at_declared_bound(ops, p), claim


def l11_full_brake(ops: Any, p: ParamEnv) -> Obligation:
    """L11 (L5 core at b_l): the invariant w.r.t. b_l ⇒ braking at -b_ego is safe to hold for ρ w.r.t. b_l."""
    _, b_l = _declared(ops, p)
    g, ve, vl = _vars(ops, "gap", "v_e", "v_l")
    premises = p.assumptions() + [ve >= 0, vl >= 0, sd.invariant_holds(g, ve, vl, p, ops, 0, b_l)]
    return premises, sd.is_safe_distance(g, ve, vl, 0 * g - p.brake_ego, 0 * g + p.response_time, p, ops, 0, b_l)


def l11_invariant(ops: Any, p: ParamEnv) -> Obligation:
    """L11 (L3 at b_l): invariant + accepted acceleration w.r.t. b_l ⇒ invariant w.r.t. b_l for t ∈ [0, ε]."""
    _, b_l = _declared(ops, p)
    hyps, concl = _l3_declared(ops, p, b_l, *_vars(ops, *_L11_NAMES))
    return p.assumptions() + hyps, concl


def l11_invariant_from_facts(ops: Any, p: ParamEnv) -> Obligation:
    """L11 (L3 at b_l) from L11's side condition, F5 at b_front = b_l and L2."""
    premises, claim = l11_invariant(ops, p)
    _, ve, _, a, t, _, _ = _vars(ops, *_L11_NAMES)
    return premises + _f5_at_declared_bound(ops, p) + [
        _inst(ops, _l2(ops, p.brake_ego, ve, a, t, p.response_time))
    ], claim


def l11_declared_leader_bound(ops: Any, p: ParamEnv) -> Obligation:
    """L11: a leader's declared braking bound may replace b_other for that leader.

    For every declared d, b_l = ``leader_brake_bound(d)`` (d if b_ego <= d <= b_other, else b_other)
    satisfies b_ego <= b_l <= b_other; and with b_l in place of b_other (the shield's ``brake_leader``
    argument) L4 and L3 hold for a leader whose braking is at most b_l (L1 at b_l: any behaviour in
    [-b_l, a_other_max]): a safe acceleration keeps headway > D_s at every t >= 0, and an accepted one
    keeps the b_l invariant over the period; inside the b_l invariant braking at -b_ego is safe (L5's core,
    so when the declaration goes stale, ES at -b_ego remains the safe response). With L12 (a CAV leader running this shield never brakes
    harder than its b_ego, which it declares), a follower may use a fresh declaration of its leader.
    """
    _, b_l = _declared(ops, p)
    g, ve, vl, a, t, xl, w = _vars(ops, *_L11_NAMES)
    _, in_range = l11_bound_in_range(ops, p)
    h_hyps, headway = _l4_declared(ops, p, b_l, g, ve, vl, a, p.response_time, t, xl)
    i_hyps, invariant = _l3_declared(ops, p, b_l, g, ve, vl, a, t, xl, w)
    b_hyps, brake = l11_full_brake(ops, p)
    return p.assumptions(), ops.all_(
        in_range,
        ops.implies(ops.all_(*h_hyps), headway),
        ops.implies(ops.all_(*i_hyps), invariant),
        ops.implies(ops.all_(*b_hyps), brake),
    )


def _l13_vars(ops: Any) -> tuple[Any, ...]:
    return tuple(_vars(ops, "gap", "v_l", "visible", "visible_next", "gap_obstacle", "v_e", "desired"))


def _l13_premises(ops: Any, p: ParamEnv, phantom: bool) -> tuple[list[Any], Any, Any, Any]:
    """Premises of L13 / NC6 and ``(a, leader)``: Φ with (``phantom``) or without the phantom leader."""
    g, vl, f, f_next, g_o, ve, desired = _l13_vars(ops)
    leader = vis.phantom_leader(g, vl, f, ops) if phantom else (g, vl)
    a = phi_acceleration([leader], ve, desired, p, ops)
    eps = p.control_period
    premises = p.assumptions() + [
        ve >= 0,
        vl >= 0,
        f >= 0,
        f < g,  # the real leader (if any) lies beyond the visibility limit: the obstacle may be hidden
        g_o >= f,  # a stationary obstacle anywhere beyond the known-free road
        f_next >= f - travel(ve, a, eps, ops),  # road once known free stays known free (memory)
        sd.invariant_holds(leader[0], ve, leader[1], p, ops),
    ]
    return premises, a, leader, (g_o, f_next, ve)


def l13_visibility(ops: Any, p: ParamEnv) -> Obligation:
    """L13: with the phantom stationary obstacle at the visibility limit, Φ keeps the ego able to stop in
    the known-free road, and safe w.r.t. every hidden stationary obstacle.

    Ego in the invariant w.r.t. Φ's leader of its lane, :func:`cavshield.shield.visibility.phantom_leader`
    (real leader at ``gap`` beyond the known-free distance ``F``: the phantom at F, speed 0, is the
    leader); a = Φ's applied acceleration (:func:`cavshield.proofs.model.phi_acceleration`) held for ε; a
    stationary obstacle at any gap g_o >= F; the next known-free distance F' >= F - travel. Claim: a >=
    -b_ego, ``invariant_holds(g_o - travel, v_e(ε), 0)`` (the hidden obstacle stays stoppable for) and
    ``invariant_holds(F', v_e(ε), 0)`` (the invariant w.r.t. the next phantom: the induction goes on).
    """
    premises, a, _, (g_o, f_next, ve) = _l13_premises(ops, p, phantom=True)
    eps = p.control_period
    v_next = speed_after(ve, a, eps, ops)
    moved = travel(ve, a, eps, ops)
    claim = ops.all_(
        a >= 0 - p.brake_ego,
        sd.invariant_holds(g_o - moved, v_next, 0 * ve, p, ops),
        sd.invariant_holds(f_next, v_next, 0 * ve, p, ops),
    )
    return premises, claim


def l13_phantom_leads(ops: Any, p: ParamEnv) -> Obligation:
    """L13 (phantom): a real leader beyond the visibility limit F ⇒ Φ's leader is (F, 0), and standing
    still there (x = w = 0 at t = ε) is a behaviour L1 allows."""
    g, vl, f, *_ = _l13_vars(ops)
    gap, speed = vis.phantom_leader(g, vl, f, ops)
    zero = 0 * g
    premises = p.assumptions() + [vl >= 0, f >= 0, f < g]
    reach = leader_reachable(ops, speed, zero + p.control_period, zero, zero, p.brake_other)
    return premises, ops.all_(gap == f, speed == zero, *reach)


def l13_phi_safe(ops: Any, p: ParamEnv) -> Obligation:
    """L13 (Φ): in the invariant w.r.t. Φ's leader (the phantom), Φ's acceleration is >= -b_ego and safe."""
    premises, _, leader, (_, _, ve) = _l13_premises(ops, p, phantom=True)
    desired = _l13_vars(ops)[-1]
    hyps, concl = _phi_accepts_safe(ops, p, [leader], ve, desired)
    return hyps, concl


def l13_from_facts(ops: Any, p: ParamEnv) -> Obligation:
    """L13 from its phantom steps, L3 at the phantom (x_l = w = 0) and the invariant's monotonicity in the gap."""
    premises, claim = l13_visibility(ops, p)
    _, a, leader, (g_o, f_next, ve) = _l13_premises(ops, p, phantom=True)
    desired = _l13_vars(ops)[-1]
    zero = 0 * ve
    eps = zero + p.control_period
    moved = travel(ve, a, p.control_period, ops)
    v_next = speed_after(ve, a, p.control_period, ops)
    facts = [_inst(ops, l13_phantom_leads(ops, p)), _inst(ops, _phi_sound(ops, p, [leader], ve, desired))]
    facts += [_inst(ops, _l3(ops, p, leader[0], ve, leader[1], a, eps, zero, zero))]
    facts += [Fact(v_next >= 0)]
    after = leader[0] + zero - moved  # the phantom's gap at ε (it stands still)
    for gap in (g_o - moved, f_next):  # instances of the step "monotone in the gap"
        facts.append(
            Fact(
                ops.implies(
                    ops.all_(v_next >= 0, gap >= after, sd.invariant_holds(after, v_next, zero, p, ops)),
                    sd.invariant_holds(gap, v_next, zero, p, ops),
                )
            )
        )
    return premises + facts, claim


def l13_monotone(ops: Any, p: ParamEnv) -> Obligation:
    """L13 (monotonicity fact): ``invariant_holds(g, v, 0)`` and g' >= g ⇒ ``invariant_holds(g', v, 0)``."""
    g, g2, v = _vars(ops, "gap", "gap_2", "v_e")
    premises = p.assumptions() + [v >= 0, g2 >= g, sd.invariant_holds(g, v, 0 * v, p, ops)]
    return premises, sd.invariant_holds(g2, v, 0 * v, p, ops)
