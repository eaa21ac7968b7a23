"""Lemmas L14 and L15: the ego's own imperfections (actuation delay δ, own-state error).

L14: with pending commands each at most a_max over δ, the ego travels at most X_δ = ``delay_travel`` at
a speed at most W_δ = ``delayed_speed``; the shield's delayed check keeps the headway > D_s during the
delay and implies the undelayed check after it. L15: a check the shield passes at the corners of the
own-state box (true speed in [v_m - e_v, v_m + e_v], true gaps >= measured - e_s) holds at the true state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cavshield.proofs.lemmas.base import Obligation, _inst, _vars
from cavshield.proofs.lemmas.facts import (
    f_accelerating_plan,
    f_distance_monotone_in_speed,
    f_scale_order,
    f_stopping_distance_order,
)
from cavshield.proofs.lemmas.longitudinal import _l2, _l4
from cavshield.proofs.model import (
    ParamEnv,
    speed_after,
    travel,
)
from cavshield.shield import lane_change as lc
from cavshield.shield import safe_distance as sd
from cavshield.shield import uncertainty as unc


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
