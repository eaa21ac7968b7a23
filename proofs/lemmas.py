"""The lemmas behind the shield's guarantee, one function each, returning ``(premises, claim)``.

Every lemma is built by *calling the shield's own functions* (:mod:`cavshield.shield.safe_distance`,
:mod:`cavshield.shield.emergency`, :mod:`cavshield.shield.lane_change`) with a symbolic back-end
(:class:`cavshield.proofs.z3_ops.SmtOps`) and symbolic (or concrete) parameters (:class:`cavshield.proofs.model.ParamEnv`).
The shield modules are looked up at call time (``sd.is_safe_distance``), so a test that replaces a shield
formula by a broken variant changes what the lemmas prove.

Signature of every lemma: ``lemma(ops, p) -> (premises, claim)``: the claim follows from the premises
(and ``ops.side_constraints``) for all reals. A lemma whose single query is too hard for the solvers is
proved through :class:`Step`s (:data:`LEMMAS`): case splits (always binary, ``c`` / ``¬c``, so they are
exhaustive by construction) and *fact instances*: a proved formula ``∀x. H(x) ⇒ C(x)`` added as the
premise ``H(t) ⇒ C(t)`` at particular terms ``t``. A fact is itself a lemma with its own steps, proved in
the same run; facts ``F*`` hold for symbolic (free) physical constants, so they instantiate soundly at
any parameter values. Combination steps marked ``linear`` are decided on the linear abstraction
(:func:`cavshield.proofs.prove.linear_abstraction`): sound, and a ``sat`` there is reported as ``unknown``.

Statements in math: ``proofs/README.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from cavshield.proofs.model import (
    ParamEnv,
    committed_step_acceleration,
    ego_plan_travel,
    leader_reachable,
    phi_acceleration,
    speed_after,
    travel,
)
from cavshield.shield import emergency as em
from cavshield.shield import lane_change as lc
from cavshield.shield import lane_change_plan as lcp
from cavshield.shield import safe_distance as sd
from cavshield.shield import uncertainty as unc
from cavshield.shield import visibility as vis

Obligation = tuple[list[Any], Any]


def _vars(ops: Any, *names: str) -> list[Any]:
    return [ops.real(n) for n in names]


@dataclasses.dataclass(frozen=True)
class Fact:
    """A premise that is an instance of a proved (valid) formula.

    Valid formulas do not change satisfiability, so :func:`cavshield.proofs.prove.check` leaves them out of the
    non-vacuity check (which would otherwise have to solve them) and uses them only to refute ``¬claim``.
    """

    term: Any


def _inst(ops: Any, obligation: Obligation) -> Fact:
    """A proved fact ``H ⇒ C`` instantiated at the terms it was built with, as one premise."""
    hyps, concl = obligation
    return Fact(ops.implies(ops.all_(*hyps), concl))


def _brakes(brake_rear: Any, brake_front: Any, headway: Any) -> Any:
    """A ShieldParams stand-in for :func:`cavshield.shield.safe_distance.is_safe_distance` (the 3 fields it reads)."""
    return SimpleNamespace(brake_ego=brake_rear, brake_other=brake_front, min_headway=headway)


# =================================================================================================
# Facts (generic kinematics; free physical constants)
# =================================================================================================
def f_braking_stop_point(ops: Any, b: Any, v: Any, t: Any) -> Obligation:
    """F1: braking at b, travel(v, -b, t) + v(t)^2/(2b) = v^2/(2b): the stopping point never moves."""
    hyps = [b > 0, v >= 0, t >= 0]
    concl = travel(v, 0 - b, t, ops) + sd.stopping_distance(
        speed_after(v, 0 - b, t, ops), b, ops
    ) == sd.stopping_distance(v, b, ops)
    return hyps, concl


def f_stopping_distance_order(ops: Any, b_rear: Any, b_front: Any, x: Any, y: Any) -> Obligation:
    """F2: 0 < b_rear <= b_front and x >= y >= 0 ⇒ x^2/(2 b_rear) >= y^2/(2 b_front)."""
    hyps = [b_rear > 0, b_rear <= b_front, y >= 0, x >= y]
    return hyps, sd.stopping_distance(x, b_rear, ops) >= sd.stopping_distance(y, b_front, ops)


def f_plan_stop_point(ops: Any, b: Any, v: Any, a: Any, h: Any, t: Any) -> Obligation:
    """F3: on the plan (hold a for h, then brake at b), for t >= h the stopping point is d(v, a, h, b)."""
    hyps = [b > 0, v >= 0, h >= 0, t >= h]
    v_h = speed_after(v, a, h, ops)
    speed_t = speed_after(v_h, 0 - b, t - h, ops)
    concl = ego_plan_travel(v, a, h, b, t, ops) + sd.stopping_distance(
        speed_t, b, ops
    ) == sd.distance_accelerate_then_brake(v, a, h, b, ops)
    return hyps, concl


def f_hold_semigroup(ops: Any, b: Any, v: Any, a: Any, t: Any, tau: Any) -> Obligation:
    """F4: holding a for t then for τ is holding it for t + τ: travel(v,a,t) + d(v(t), a, τ) = d(v, a, t+τ)."""
    hyps = [b > 0, v >= 0, t >= 0, tau >= 0]
    concl = travel(v, a, t, ops) + sd.distance_accelerate_then_brake(
        speed_after(v, a, t, ops), a, tau, b, ops
    ) == sd.distance_accelerate_then_brake(v, a, t + tau, b, ops)
    return hyps, concl


def f_slower_rear_travels_less(ops: Any, b_rear: Any, b_front: Any, vr: Any, vf: Any, a: Any, t: Any) -> Obligation:
    """F6: a rear vehicle holding a >= -b_rear that is slower than the front one braking at b_front >= b_rear
    at time t was slower all along (relative speed is monotone), so it travelled no further."""
    hyps = [
        b_rear > 0,
        b_rear <= b_front,
        a >= 0 - b_rear,
        vr >= 0,
        vf >= 0,
        t >= 0,
        speed_after(vr, a, t, ops) < speed_after(vf, 0 - b_front, t, ops),
    ]
    return hyps, travel(vr, a, t, ops) <= travel(vf, 0 - b_front, t, ops)


def f_travel_semigroup(ops: Any, v: Any, u: Any, t1: Any, t2: Any) -> Obligation:
    """F7: holding u for t1 then t2 is holding it for t1 + t2 (position and speed), for u <= 0."""
    hyps = [v >= 0, u <= 0, t1 >= 0, t2 >= 0]
    v1 = speed_after(v, u, t1, ops)
    return hyps, ops.all_(
        travel(v, u, t1, ops) + travel(v1, u, t2, ops) == travel(v, u, t1 + t2, ops),
        speed_after(v1, u, t2, ops) == speed_after(v, u, t1 + t2, ops),
    )


def f_braking_speed_order(ops: Any, b_rear: Any, b_front: Any, x: Any, y: Any, t: Any) -> Obligation:
    """F8: x >= y >= 0 and b_rear <= b_front ⇒ braking keeps the order: x(t) >= y(t) for t >= 0."""
    hyps = [b_rear > 0, b_rear <= b_front, y >= 0, x >= y, t >= 0]
    return hyps, speed_after(x, 0 - b_rear, t, ops) >= speed_after(y, 0 - b_front, t, ops)


def f_safe_congruence(ops: Any, g: Any, ve: Any, vl: Any, a: Any, b: Any, tau: Any, q: Any) -> Obligation:
    """F9: ``is_safe_distance`` is a function of the acceleration: a = b ⇒ safe(a) ⇔ safe(b)."""
    return [a == b], sd.is_safe_distance(g, ve, vl, a, tau, q, ops) == sd.is_safe_distance(g, ve, vl, b, tau, q, ops)


def f_safe_congruence_free(ops: Any, p: ParamEnv) -> Obligation:
    """F9 with free variables and free brakes / headway / margin."""
    g, ve, vl, a, b, tau = _vars(ops, "gap", "v_e", "v_l", "a", "b", "tau")
    return f_safe_congruence(ops, g, ve, vl, a, b, tau, _brakes(*_vars(ops, "b_rear", "b_front", "D")))


def _f_generic(build: Callable[..., Obligation], names: tuple[str, ...]) -> Callable[[Any, ParamEnv], Obligation]:
    def lemma(ops: Any, p: ParamEnv) -> Obligation:
        return build(ops, *_vars(ops, *names))

    lemma.__doc__ = build.__doc__
    lemma.__name__ = build.__name__
    return lemma


# =================================================================================================
# L1 worst-case neighbour
# =================================================================================================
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


# =================================================================================================
# L2 the ego's stopping point within a period
# =================================================================================================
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


# =================================================================================================
# L4 headway at every instant (stated first: L3 uses it)
# =================================================================================================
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
        if which == "hold/rear-faster":
            hyps += [
                faster,
                _inst(ops, _l2(ops, br, vr, a, t, h)),
                _inst(ops, f_braking_stop_point(ops, bf, vf, t)),
                _inst(ops, f_stopping_distance_order(ops, br, bf, v_rear, v_front)),
            ]
        elif which == "hold/rear-slower":
            hyps += [ops.not_(faster), _inst(ops, f_slower_rear_travels_less(ops, br, bf, vr, vf, a, t))]
        elif which == "brake/rear-faster":
            hyps += [
                faster,
                _inst(ops, f_plan_stop_point(ops, br, vr, a, h, t)),
                _inst(ops, f_braking_stop_point(ops, bf, vf, t)),
                _inst(ops, f_stopping_distance_order(ops, br, bf, v_rear, v_front)),
            ]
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


# =================================================================================================
# L3 invariant at every instant of a period
# =================================================================================================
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


# =================================================================================================
# L5 emergency stop admissible
# =================================================================================================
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


# =================================================================================================
# L6 literature
# =================================================================================================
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


# =================================================================================================
# L7 the admissible accelerations are an interval, the envelope is exact
# =================================================================================================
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


# =================================================================================================
# L8 lane changes
# =================================================================================================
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


# =================================================================================================
# L9 induction step with Φ
# =================================================================================================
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
    eps = p.control_period
    premises = p.assumptions() + [ve >= 0]
    for (g, vl), (xl, w) in zip(leaders, states):
        premises += [vl >= 0, sd.invariant_holds(g, ve, vl, p, ops)] + leader_reachable(
            ops, vl, eps, xl, w, p.brake_other
        )
    a = phi_acceleration(leaders, ve, desired, p, ops)
    v_next = speed_after(ve, a, eps, ops)
    claim = ops.all_(
        a >= 0 - p.brake_ego,
        *[
            sd.invariant_holds(g + xl - travel(ve, a, eps, ops), v_next, w, p, ops)
            for (g, vl), (xl, w) in zip(leaders, states)
        ],
    )
    return premises, claim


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


# =================================================================================================
# L10 perception / V2V boxes: the worst-case corners are sound
# =================================================================================================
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


# =================================================================================================
# L11 a declared leader bound b_l replaces b_other; L12 Φ never brakes harder than b_ego (ES included)
# =================================================================================================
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


def l11_headway_from_f5(ops: Any, p: ParamEnv) -> Obligation:
    """L11 (L4 at b_l) from F5 at b_rear = b_ego, b_front = b_l (b_ego <= b_l: L11's side condition)."""
    premises, claim = l11_headway(ops, p)
    _, b_l = _declared(ops, p)
    g, ve, vl, a, t, xl, _ = _vars(ops, *_L11_NAMES)
    q = p.replace(brake_other=b_l)
    return premises + [
        _inst(ops, l11_bound_in_range(ops, p)),
        _inst(ops, _l4(ops, q, g, ve, vl, a, p.response_time, t, xl)),
    ], claim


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
    _, b_l = _declared(ops, p)
    g, ve, vl, a, t, xl, _ = _vars(ops, *_L11_NAMES)
    q = p.replace(brake_other=b_l)
    return premises + [
        _inst(ops, l11_bound_in_range(ops, p)),
        _inst(ops, _l4(ops, q, g, ve, vl, a, p.response_time, t, xl)),
        _inst(ops, _l2(ops, p.brake_ego, ve, a, t, p.response_time)),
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


# =================================================================================================
# Negative controls (must yield counterexamples)
# =================================================================================================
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


# =================================================================================================
# L13 visibility: unknown road is not free road
# =================================================================================================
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


def nc_unknown_road_free(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: a shield that treats unknown road as free (no phantom) is refuted: a stationary
    obstacle just beyond the visibility limit is not stoppable for, although Φ's leader invariant held."""
    premises, a, _, (g_o, _, ve) = _l13_premises(ops, p, phantom=False)
    eps = p.control_period
    claim = sd.invariant_holds(g_o - travel(ve, a, eps, ops), speed_after(ve, a, eps, ops), 0 * ve, p, ops)
    return premises, claim


# =================================================================================================
# L14 actuation delay, L15 own-state error (and their negative controls NC7, NC8)
# =================================================================================================
def f_distance_monotone_in_speed(ops: Any, b: Any, w: Any, w_hi: Any, a: Any, tau: Any) -> Obligation:
    """F10: d(w, a, τ) <= d(w_hi, a, τ) for 0 <= w <= w_hi (any a, τ >= 0, brake b > 0)."""
    hyps = [b > 0, w >= 0, w <= w_hi, tau >= 0]
    concl = sd.distance_accelerate_then_brake(w, a, tau, b, ops) <= sd.distance_accelerate_then_brake(
        w_hi, a, tau, b, ops
    )
    return hyps, concl


def f_scale_order(ops: Any, x: Any, y: Any, c: Any) -> Obligation:
    """F11: x <= y and c >= 0 ⇒ x c <= y c."""
    return [x <= y, c >= 0], x * c <= y * c


def _delay_params(delay: Any, accel: Any) -> SimpleNamespace:
    """A ShieldParams stand-in for :func:`cavshield.shield.safe_distance.delay_travel` (the 2 fields it reads)."""
    return SimpleNamespace(actuation_delay=delay, accel_max=accel)


def f_accelerating_plan(ops: Any, b: Any, v: Any, a: Any, h: Any, t: Any) -> Obligation:
    """F12: for a >= 0 the plan "hold a for h, then brake at b" has travelled X_t = v t + a t^2 / 2
    (``delay_travel`` at δ = t) at every t ∈ [0, h], and d(v, a, h) = X_h + (v + a h)^2 / (2 b)."""
    hyps = [b > 0, v >= 0, a >= 0, t >= 0, t <= h]
    concl = ops.all_(
        ego_plan_travel(v, a, h, b, t, ops) == sd.delay_travel(v, _delay_params(t, a), ops),
        sd.distance_accelerate_then_brake(v, a, h, b, ops)
        == sd.delay_travel(v, _delay_params(h, a), ops)
        + sd.stopping_distance(sd.delayed_speed(v, _delay_params(h, a), ops), b, ops),
    )
    return hyps, concl


def l14_pipeline_step(ops: Any, p: ParamEnv) -> Obligation:
    """L14 (pipeline, induction step over the pending commands): if after T >= 0 s of the delay the ego
    has travelled x <= X_T = ``delay_travel(v, δ=T)`` at a speed 0 <= w <= W_T = ``delayed_speed(v, δ=T)``,
    then after holding any command u <= a_max for τ >= 0 more (clamped at 0) it has travelled
    <= X_{T+τ} at a speed <= W_{T+τ}. Base T = 0: x = 0, w = v. So over δ, any pending commands each at
    most a_max leave the ego at or behind X_δ, no faster than W_δ."""
    v, t_done, tau, u, x, w = _vars(ops, "v_e", "T", "tau", "u", "x", "w")
    before, after = p.with_delay(t_done), p.with_delay(t_done + tau)
    hyps = p.assumptions() + [
        v >= 0,
        t_done >= 0,
        tau >= 0,
        u <= p.accel_max,
        w >= 0,
        w <= sd.delayed_speed(v, before, ops),
        x <= sd.delay_travel(v, before, ops),
    ]
    concl = ops.all_(
        x + travel(w, u, tau, ops) <= sd.delay_travel(v, after, ops),
        speed_after(w, u, tau, ops) <= sd.delayed_speed(v, after, ops),
    )
    return hyps, concl


def _l14_check(ops: Any, p: ParamEnv, g: Any, ve: Any, vl: Any, a: Any) -> list[Any]:
    """The premises: a >= -b_ego is accepted by the shield's *delayed* check (δ = ``p.delay``)."""
    return [
        ve >= 0,
        vl >= 0,
        a >= 0 - p.brake_ego,
        sd.is_safe_distance(g, ve, vl, a, p.response_time, p.with_delay(), ops),
    ]


def l14_window(ops: Any, p: ParamEnv) -> Obligation:
    """L14 (during the delay): for every t ∈ [0, δ], with the ego at x <= X_t (pipeline step) and the
    leader anywhere L1 allows, the headway is > D_s."""
    g, ve, vl, a, t, x, xl = _vars(ops, "gap", "v_e", "v_l", "a", "t", "x", "x_l")
    premises = p.assumptions() + _l14_check(ops, p, g, ve, vl, a)
    premises += [
        t >= 0,
        t <= p.delay,
        x <= sd.delay_travel(ve, p.with_delay(t), ops),
        xl >= travel(vl, 0 - p.brake_other, t, ops),
    ]
    return premises, g + xl - x > p.min_headway


def l14_window_from_f5(ops: Any, p: ParamEnv) -> Obligation:
    """L14 window from F5 (plan: hold a_max for δ, then brake; it coincides with X_t on [0, δ]) and F0
    (W_δ^2 / (2 b_ego) <= d(W_δ, a, ρ): the delayed check implies F5's premise), F12 and F11."""
    premises, claim = l14_window(ops, p)
    g, ve, vl, a, t, _, xl = _vars(ops, "gap", "v_e", "v_l", "a", "t", "x", "x_l")
    w_delta = sd.delayed_speed(ve, p.with_delay(), ops)
    premises = premises + [
        _inst(ops, _l4(ops, p, g, ve, vl, p.accel_max, p.delay, t, xl)),
        _inst(ops, _l2(ops, p.brake_ego, w_delta, a, 0 * w_delta, p.response_time)),
        _inst(ops, f_accelerating_plan(ops, p.brake_ego, ve, p.accel_max, p.delay, t)),
        _inst(ops, f_scale_order(ops, 0 * p.delay, p.accel_max, p.delay)),  # a_max δ >= 0, so W_δ >= 0
    ]
    return premises, claim


def l14_after_delay(ops: Any, p: ParamEnv) -> Obligation:
    """L14 (actuation delay): if the shield's delayed check accepts a >= -b_ego (``is_safe_distance`` with
    ``actuation_delay`` = δ: the pending commands' worst case X_δ, W_δ first), then when a acts, after δ,
    with the ego at x <= X_δ, speed 0 <= w <= W_δ (pipeline step), the leader at (x_l, w_l) as L1 allows
    (x_l + w_l^2/(2 b_other) >= v_l^2/(2 b_other)) and the headway then > D_s (window step), the undelayed
    check holds: ``is_safe_distance(g + x_l - x, w, w_l, a, ρ)`` -- from then on L3, L4, L9 apply."""
    g, ve, vl, a, x, w, xl, wl = _vars(ops, "gap", "v_e", "v_l", "a", "x", "w", "x_l", "w_l")
    q = p.with_delay()
    premises = p.assumptions() + _l14_check(ops, p, g, ve, vl, a)
    premises += [
        x <= sd.delay_travel(ve, q, ops),
        w >= 0,
        w <= sd.delayed_speed(ve, q, ops),
        wl >= 0,
        xl + sd.stopping_distance(wl, p.brake_other, ops) >= sd.stopping_distance(vl, p.brake_other, ops),
        g + xl - x > p.min_headway,
    ]
    return premises, sd.is_safe_distance(g + xl - x, w, wl, a, p.response_time, p, ops)


def l14_after_from_f10(ops: Any, p: ParamEnv) -> Obligation:
    """L14 after the delay from F10 (d is monotone in the speed: d(w, a, ρ) <= d(W_δ, a, ρ))."""
    premises, claim = l14_after_delay(ops, p)
    _, ve, _, a, _, w, _, _ = _vars(ops, "gap", "v_e", "v_l", "a", "x", "w", "x_l", "w_l")
    w_delta = sd.delayed_speed(ve, p.with_delay(), ops)
    return premises + [
        _inst(ops, f_distance_monotone_in_speed(ops, p.brake_ego, w, w_delta, a, p.response_time))
    ], claim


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


def _l15_vars(ops: Any) -> tuple[Any, ...]:
    return tuple(_vars(ops, "gap_m", "gap", "gap_f_m", "gap_f", "v_m", "v_e", "e_v", "e_s", "v_l", "v_f", "a"))


#: The three checks of L15: the safe distance (envelope, re-check), rule 1, rule 2 (cut-in).
_L15_PARTS = ("safe distance", "rule 1", "cut-in rule")


def _l15(ops: Any, p: ParamEnv, inflate: bool, part: str | None = None) -> Obligation:
    g_m, g, gf_m, gf, v_m, v, e_v, e_s, vl, vf, a = _l15_vars(ops)
    q = p.with_delay()  # with the actuation delay: the two compose
    premises = p.assumptions() + [
        e_v >= 0,
        e_s >= 0,
        v_m >= 0,
        v >= 0,
        v >= v_m - e_v,
        v <= v_m + e_v,
        g >= g_m - e_s,
        gf >= gf_m - e_s,
        vl >= 0,
        vf >= 0,
    ]
    if inflate:  # the shield's corners: Φ's leader rules at the box's top speed, the cut-in rule at its bottom
        v_lo, v_hi = unc.own_speed_bounds(v_m, e_v, ops)
        g_lo, gf_lo = unc.own_gap_box(g_m, e_s)[0], unc.own_gap_box(gf_m, e_s)[0]
    else:
        v_lo, v_hi, g_lo, gf_lo = v_m, v_m, g_m, gf_m
    parts = {
        "safe distance": ops.implies(
            sd.is_safe_distance(g_lo, v_hi, vl, a, p.response_time, q, ops),
            sd.is_safe_distance(g, v, vl, a, p.response_time, q, ops),
        ),
        "rule 1": ops.implies(
            lc.lane_change_leader_safe(g_lo, v_hi, vl, q, ops), lc.lane_change_leader_safe(g, v, vl, q, ops)
        ),
        "cut-in rule": ops.implies(lc.is_safe_cut_in(gf_lo, v_lo, vf, q, ops), lc.is_safe_cut_in(gf, v, vf, q, ops)),
    }
    return premises, parts[part] if part is not None else ops.all_(*parts.values())


def l15_own_state_error(ops: Any, p: ParamEnv) -> Obligation:
    """L15 (own-state error): with the ego's true speed v ∈ [v_m - e_v, v_m + e_v], v >= 0, and true gaps
    >= measured - e_s, a check that the shield passes at its corners (``own_speed_bounds``: the top speed
    for the safe distance and rule 1, the bottom speed for the cut-in rule; ``own_gap_box``: the lowest
    gaps) also holds at the true state -- with the actuation delay δ in place."""
    return _l15(ops, p, inflate=True)


def _l15_step(part: str) -> Callable[[Any, ParamEnv], Obligation]:
    """One check of L15 (:data:`_L15_PARTS`) from the facts (:func:`l15_from_facts`)."""

    def step(ops: Any, p: ParamEnv) -> Obligation:
        return l15_from_facts(ops, p, part)

    step.__name__ = f"l15_{part.replace(' ', '_').replace('-', '_')}"
    step.__doc__ = f"L15, the {part}, from F10, F11, F2."
    return step


def l15_from_facts(ops: Any, p: ParamEnv, part: str | None = None) -> Obligation:
    """L15 from F10 (d monotone in the speed), F11 (v δ <= v_hi δ) and F2 (v^2 >= v_lo^2)."""
    premises, claim = _l15(ops, p, inflate=True, part=part)
    g_m, g, gf_m, gf, v_m, v, e_v, e_s, vl, vf, a = _l15_vars(ops)
    q = p.with_delay()
    v_lo, v_hi = unc.own_speed_bounds(v_m, e_v, ops)
    w, w_hi = sd.delayed_speed(v, q, ops), sd.delayed_speed(v_hi, q, ops)
    rule1 = p.lane_change_duration + p.response_time
    premises = premises + [
        _inst(ops, f_distance_monotone_in_speed(ops, p.brake_ego, w, w_hi, a, p.response_time)),
        _inst(ops, f_distance_monotone_in_speed(ops, p.brake_ego, w, w_hi, 0 - p.brake_normal, rule1)),
        _inst(ops, f_scale_order(ops, v, v_hi, p.delay)),
        _inst(ops, f_stopping_distance_order(ops, p.brake_ego, p.brake_ego, v, v_lo)),
    ]
    return premises, claim


def nc_own_error_ignored(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: a shield that takes its measured own speed and position as exact (no inflation)
    is refuted: a true state in the box fails the check the measurement passed."""
    return _l15(ops, p, inflate=False)


# =================================================================================================
# Registry
# =================================================================================================
# =================================================================================================
# L16 rule 2': a shielded CAV follower (and its negative control NC9)
# =================================================================================================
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


def nc_follower_assumed_cruising(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: rule 2' evaluated as if the follower cruised (a = 0) during its response time, while
    it may hold up to a_max, is refuted: the follower can leave its invariant."""
    return _l16(ops, p, cruising=True)


# =================================================================================================
# L17 verified lane-change plans: the per-step check, the commitment, ES at any step (and NC10)
# =================================================================================================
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
    eps = p.control_period
    premises = p.assumptions() + [ve >= 0]
    for (g, vl), (xl, w) in zip(leaders, states):
        premises += [vl >= 0, sd.invariant_holds(g, ve, vl, p, ops)] + leader_reachable(
            ops, vl, eps, xl, w, p.brake_other
        )
    if checked:
        a = committed_step_acceleration(leaders, ve, planned, execute, p, ops)
    else:  # the plan's step executed as planned: normal range, no re-check
        premises += [planned >= 0 - p.brake_normal, planned <= 0 * planned + p.accel_max]
        a = planned
    v_next = speed_after(ve, a, eps, ops)
    claim = ops.all_(
        a >= 0 - p.brake_ego,
        *[
            sd.invariant_holds(g + xl - travel(ve, a, eps, ops), v_next, w, p, ops)
            for (g, vl), (xl, w) in zip(leaders, states)
        ],
    )
    return premises, claim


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


def nc_plan_without_recheck(ops: Any, p: ParamEnv) -> Obligation:
    """Negative control: a committed plan executed without the per-step check (a_k in the normal range,
    applied whatever the fresh state) is refuted: from inside the invariant it can leave it."""
    return _l17_step(ops, p, checked=False)


@dataclasses.dataclass(frozen=True)
class Step:
    """One solver query of a lemma's proof: ``build(ops, p) -> (premises, claim)``; ``linear``: decide it
    on the linear abstraction (combination of fact instances)."""

    name: str
    build: Callable[[Any, ParamEnv], Obligation]
    linear: bool = False


@dataclasses.dataclass(frozen=True)
class Lemma:
    """A lemma: its statement (``statement`` builds it as one query), the steps that prove it, and whether
    it is a negative control (``expect = "counterexample"``)."""

    id: str
    title: str
    statement: Callable[[Any, ParamEnv], Obligation]
    steps: tuple[Step, ...]
    expect: str = "proved"
    generic: bool = False
    """Facts on free physical constants: proved once, independent of the configured parameters."""
    uses: tuple[str, ...] = ()
    """Lemmas whose instances the steps use as premises: this lemma is proved only if they are."""


def _single(fn: Callable[[Any, ParamEnv], Obligation]) -> tuple[Step, ...]:
    return (Step("direct", fn),)


_L4_CASES = ("hold/rear-faster", "hold/rear-slower", "brake/rear-faster", "brake/rear-slower")

LEMMAS: tuple[Lemma, ...] = (
    Lemma(
        "F0",
        "L2 with a free brake (for the generic facts)",
        _f_generic(_l2, ("b", "v", "a", "t", "tau")),
        _single(_f_generic(_l2, ("b", "v", "a", "t", "tau"))),
        generic=True,
    ),
    Lemma(
        "F1",
        "braking at b keeps the stopping point fixed",
        _f_generic(f_braking_stop_point, ("b", "v", "t")),
        _single(_f_generic(f_braking_stop_point, ("b", "v", "t"))),
        generic=True,
    ),
    Lemma(
        "F2",
        "x >= y >= 0, b_rear <= b_front => x^2/2b_rear >= y^2/2b_front",
        _f_generic(f_stopping_distance_order, ("b_rear", "b_front", "x", "y")),
        _single(_f_generic(f_stopping_distance_order, ("b_rear", "b_front", "x", "y"))),
        generic=True,
    ),
    Lemma(
        "F3",
        "after the hold, the plan's stopping point is d(v, a, h)",
        _f_generic(f_plan_stop_point, ("b", "v", "a", "h", "t")),
        _single(_f_generic(f_plan_stop_point, ("b", "v", "a", "h", "t"))),
        generic=True,
    ),
    Lemma(
        "F4",
        "holding a for t then tau = holding it for t + tau",
        _f_generic(f_hold_semigroup, ("b", "v", "a", "t", "tau")),
        _single(_f_generic(f_hold_semigroup, ("b", "v", "a", "t", "tau"))),
        generic=True,
    ),
    Lemma(
        "F5",
        "generic headway lemma (free brakes, headway, hold)",
        f_headway,
        tuple(Step(c, _l4_case(c), linear=True) for c in _L4_CASES),
        generic=True,
        uses=("F0", "F1", "F2", "F3", "F6", "F7", "F8"),
    ),
    Lemma(
        "F6",
        "a rear vehicle slower at t (relative speed monotone) travelled no further",
        _f_generic(f_slower_rear_travels_less, ("b_rear", "b_front", "v_r", "v_f", "a", "t")),
        _single(_f_generic(f_slower_rear_travels_less, ("b_rear", "b_front", "v_r", "v_f", "a", "t"))),
        generic=True,
    ),
    Lemma(
        "F7",
        "braking for t1 then t2 = braking for t1 + t2 (position, speed)",
        _f_generic(f_travel_semigroup, ("v", "u", "t1", "t2")),
        _single(_f_generic(f_travel_semigroup, ("v", "u", "t1", "t2"))),
        generic=True,
    ),
    Lemma(
        "F8",
        "braking preserves the speed order when b_rear <= b_front",
        _f_generic(f_braking_speed_order, ("b_rear", "b_front", "x", "y", "t")),
        _single(_f_generic(f_braking_speed_order, ("b_rear", "b_front", "x", "y", "t"))),
        generic=True,
    ),
    Lemma(
        "F9",
        "is_safe_distance is a function of the acceleration (congruence)",
        f_safe_congruence_free,
        _single(f_safe_congruence_free),
        generic=True,
    ),
    Lemma(
        "F10",
        "d(v, a, tau) is non-decreasing in the speed v",
        _f_generic(f_distance_monotone_in_speed, ("b", "w", "w_hi", "a", "tau")),
        _single(_f_generic(f_distance_monotone_in_speed, ("b", "w", "w_hi", "a", "tau"))),
        generic=True,
    ),
    Lemma(
        "F11",
        "x <= y, c >= 0 => x c <= y c",
        _f_generic(f_scale_order, ("x", "y", "c")),
        _single(_f_generic(f_scale_order, ("x", "y", "c"))),
        generic=True,
    ),
    Lemma(
        "F12",
        "holding a >= 0: plan travel = v t + a t^2/2 on [0, h]; d = X_h + W_h^2/2b",
        _f_generic(f_accelerating_plan, ("b", "v", "a", "h", "t")),
        _single(_f_generic(f_accelerating_plan, ("b", "v", "a", "h", "t"))),
        generic=True,
    ),
    Lemma(
        "L1",
        "worst-case neighbour: braking at b_other reaches least far",
        l1_worst_case_neighbour,
        (Step("base", l1_base_case), Step("step", l1_worst_case_neighbour)),
    ),
    Lemma(
        "L2",
        "ego stopping point within a period is monotone between its end values",
        l2_stopping_point_within_period,
        _single(l2_stopping_point_within_period),
    ),
    Lemma(
        "L3",
        "invariant + accepted accel => invariant at every t in [0, eps]",
        l3_invariant_within_period,
        (Step("from L2, L4", l3_from_facts, linear=True),),
        uses=("F0", "F5"),
    ),
    Lemma(
        "L4",
        "headway > D_s at every instant t >= 0 (period and braking after)",
        l4_headway_every_instant,
        (Step("from F5", l4_from_f5, linear=True),),
        uses=("F5",),
    ),
    Lemma(
        "L5",
        "emergency stop admissible from every invariant state (2 leaders)",
        l5_emergency_stop_admissible,
        (Step("core: -b_ego safe", l5_full_brake_safe), Step("from core, L7", l5_from_facts, linear=True)),
        uses=("L7",),
    ),
    Lemma(
        "L6",
        "closed form = RSS (Def. 1) + D_s; invariant/accel rule = Loos-Platzer",
        l6_literature,
        _single(l6_literature),
    ),
    Lemma(
        "L7",
        "safe(a) <=> a < a*: interval [-b_ego, a*), exact envelope, monotone",
        l7_safe_iff_below_sup,
        (
            Step("safe <=> a < a*", l7_safe_iff_below_sup),
            Step("monotone", l7_monotone),
            Step("gap <= D_s: empty", l7_no_gap_no_action),
            Step("envelope exact", l7_envelope_from_exact, linear=True),
        ),
    ),
    Lemma(
        "L8",
        "lane change: leaders (rule 1) and target follower (RSS cut-in)",
        l8_lane_change_leaders,
        (
            Step("leaders", l8_leaders_from_facts, linear=True),
            Step("follower (RSS)", l8_follower_from_f5, linear=True),
            Step("CAV follower invariant", l8_cut_in_follower_invariant),
        ),
        uses=("F0", "F4", "F5"),
    ),
    Lemma(
        "L9",
        "induction: invariant + Phi + admissible leaders (2 lanes) => invariant next",
        l9_induction_step,
        (
            Step("Phi applies a safe accel", l9_phi_accepts_safe, linear=True),
            Step("from Phi, L3", l9_from_facts, linear=True),
        ),
        uses=("L3", "L5", "F9"),
    ),
    Lemma(
        "L10",
        "perception boxes: worst-case corners sound (monotone predicates, upper reach)",
        l10_box_worst_case,
        tuple(Step(part, _l10_step(part)) for part in ("leader box", "follower box", "upper travel", "upper speed")),
    ),
    Lemma(
        "L11",
        "declared leader bound b_ego <= b_l <= b_other replaces b_other (L3/L4 at b_l)",
        l11_declared_leader_bound,
        (
            Step("b_l in [b_ego, b_other]", l11_bound_in_range),
            Step("L4 at b_l, from F5", l11_headway_from_f5, linear=True),
            Step("L3 at b_l, from L2, F5", l11_invariant_from_facts, linear=True),
            Step("L5 core at b_l", l11_full_brake),
        ),
        uses=("F0", "F5"),
    ),
    Lemma(
        "L12",
        "Phi's applied acceleration >= -b_ego for every input, ES included",
        l12_phi_never_below_brake_ego,
        _single(l12_phi_never_below_brake_ego),
    ),
    Lemma(
        "L13",
        "visibility: phantom stationary obstacle at the known-free limit => stoppable, invariant next",
        l13_visibility,
        (
            Step("monotone in the gap", l13_monotone),
            Step("the phantom leads", l13_phantom_leads),
            Step("Phi safe w.r.t. the phantom", l13_phi_safe, linear=True),
            Step("from Phi, L3, monotone", l13_from_facts, linear=True),
        ),
        uses=("L3", "L5", "F9"),
    ),
    Lemma(
        "NC1",
        "negative control: b_ego > b_other",
        nc_brake_order_violated,
        _single(nc_brake_order_violated),
        expect="counterexample",
    ),
    Lemma(
        "NC2",
        "negative control: neighbour brakes harder than b_other",
        nc_neighbour_brakes_harder,
        _single(nc_neighbour_brakes_harder),
        expect="counterexample",
    ),
    Lemma(
        "NC3",
        "negative control: shield without its eps term (rho = 0)",
        nc_no_period_term,
        _single(nc_no_period_term),
        expect="counterexample",
    ),
    Lemma(
        "NC4",
        "negative control: declared bound below b_ego used unchecked",
        nc_declared_bound_below_brake_ego,
        _single(nc_declared_bound_below_brake_ego),
        expect="counterexample",
    ),
    Lemma(
        "NC5",
        "negative control: leader brakes harder than its declared bound",
        nc_leader_brakes_harder_than_declared,
        _single(nc_leader_brakes_harder_than_declared),
        expect="counterexample",
    ),
    Lemma(
        "NC6",
        "negative control: unknown road treated as free (no phantom obstacle)",
        nc_unknown_road_free,
        _single(nc_unknown_road_free),
        expect="counterexample",
    ),
    Lemma(
        "L14",
        "actuation delay: pending commands <= a_max; headway during the delay; check after it",
        l14_after_delay,
        (
            Step("pipeline step", l14_pipeline_step),
            Step("during the delay, from F5, F0, F12", l14_window_from_f5, linear=True),
            Step("after the delay, from F10", l14_after_from_f10, linear=True),
        ),
        uses=("F0", "F5", "F10", "F11", "F12"),
    ),
    Lemma(
        "L15",
        "own-state error: checks at the box's corners hold at every true own state",
        l15_own_state_error,
        tuple(Step(f"{part}, from F10, F11, F2", _l15_step(part)) for part in _L15_PARTS),
        uses=("F2", "F10", "F11"),
    ),
    Lemma(
        "L16",
        "rule 2': shielded follower safe at a_max => its invariant behind the ego",
        l16_shielded_follower,
        (
            Step("start: safe braking => invariant", l16_start_invariant),
            Step("from L7, the start, L3", l16_from_facts, linear=True),
        ),
        uses=("L3", "L7"),
    ),
    Lemma(
        "NC9",
        "negative control: rule 2' with the follower assumed cruising",
        nc_follower_assumed_cruising,
        _single(nc_follower_assumed_cruising),
        expect="counterexample",
    ),
    Lemma(
        "L17",
        "lane-change plan: checked start, re-checked steps, ES fallback => invariant",
        l17_plan_commitment,
        (
            Step("start: step 0 of the check => invariant, from F0", l17_start_from_f0, linear=True),
            Step("re-check => safe for rho", l17_recheck_safe),
            Step("fallback: Phi's decision safe (as L9)", l17_phi_fallback, linear=True),
            Step("step k: from the re-check, Phi, F9, L3", l17_step_from_facts, linear=True),
        ),
        uses=("F0", "F2", "L3", "L5", "F9"),
    ),
    Lemma(
        "NC10",
        "negative control: a committed plan executed without the per-step check",
        nc_plan_without_recheck,
        _single(nc_plan_without_recheck),
        expect="counterexample",
    ),
    Lemma(
        "NC7",
        "negative control: shield without the actuation-delay term",
        nc_delay_ignored,
        _single(nc_delay_ignored),
        expect="counterexample",
    ),
    Lemma(
        "NC8",
        "negative control: shield without the own-state error inflation",
        nc_own_error_ignored,
        _single(nc_own_error_ignored),
        expect="counterexample",
    ),
)


def lemma_by_id(lemma_id: str) -> Lemma:
    """The :class:`Lemma` named ``lemma_id`` (``"L4"``, ``"NC1"``, ...)."""
    for lemma in LEMMAS:
        if lemma.id == lemma_id:
            return lemma
    raise ValueError(f"unknown lemma {lemma_id!r}; known: {[lemma.id for lemma in LEMMAS]}")
