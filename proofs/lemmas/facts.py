"""Facts F1–F4, F6–F12: generic kinematics, proved for free (symbolic) physical constants.

Each fact is ``f_*(ops, *terms) -> (hypotheses, conclusion)`` over the terms it is given, so that a
lemma instantiates it at its own terms (:func:`cavshield.proofs.lemmas.base._inst`); :func:`_f_generic`
states it over fresh variables for its own proof. Motion model (:mod:`cavshield.proofs.model`): holding
an acceleration u for t from speed v, clamped at standstill: ``travel(v, u, t)``, ``speed_after(v, u, t)``;
``stopping_distance(v, b) = v^2 / (2 b)``; ``d(v, a, h, b)`` = ``distance_accelerate_then_brake``.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from cavshield.proofs.lemmas.base import Obligation, _brakes, _vars
from cavshield.proofs.model import (
    ParamEnv,
    ego_plan_travel,
    speed_after,
    travel,
)
from cavshield.shield import safe_distance as sd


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
