"""The world model the lemmas quantify over, and the parameters (symbolic or concrete).

Everything here is written against :class:`cavshield.shield.ops.Ops`, like the shield, so the numpy twin tests
evaluate exactly the functions the lemmas use.

World model (``proofs/README.md``): every vehicle is a point mass on a lane; over a piece of duration
``t`` it holds a constant acceleration ``u``, with the speed clamped at 0 (the simulator's exact double
integrator)::

    travel(v, u, t) = v t + u t^2 / 2        if v + u t >= 0
                    = v^2 / (2 |u|)          otherwise (it stops inside the piece)
    speed_after(v, u, t) = max(0, v + u t)
"""

from __future__ import annotations

import dataclasses
from typing import Any

from cavshield.shield import emergency as em
from cavshield.shield import lane_change_plan as lcp
from cavshield.shield import safe_distance as sd
from cavshield.shield.ops import NUMPY, Ops
from cavshield.shield.params import BOOL_FIELDS, ShieldParams

#: The actuation delay δ: kept apart (:class:`ParamEnv`): L1-L13 are about the shield's formulas at δ = 0
#: (the model from the instant a command acts), L14 reduces the delayed check to them.
DELAY_FIELD = "actuation_delay"
#: ShieldParams fields that are numbers (the symbolic parameter set mirrors them), δ aside.
PARAM_FIELDS = tuple(
    f.name for f in dataclasses.fields(ShieldParams) if f.name not in BOOL_FIELDS and f.name != DELAY_FIELD
)

#: Short symbol of each parameter in counterexample models.
SYMBOL = {
    "control_period": "eps",
    "response_time": "rho",
    "min_headway": "D_s",
    "brake_ego": "b_ego",
    "brake_other": "b_other",
    "brake_normal": "b_normal",
    "accel_max": "a_max",
    "accel_other_max": "a_other_max",
    "lane_change_duration": "T_lc",
    "follower_response_time": "rho_f",
    "follower_brake": "b_f",
    "follower_min_headway": "D_f",
    "numeric_margin": "margin",
    "declared_brake_max_age": "T_decl",
    DELAY_FIELD: "delta",
}


class ParamEnv:
    """Duck-typed :class:`ShieldParams` whose fields are solver terms, plus the side conditions.

    Symbolic: every field is a free real and :attr:`conditions` holds the proof's side conditions by
    name (``"brake_order"``: b_ego <= b_other, ...). Concrete: every field is the exact rational value
    of the float in a :class:`ShieldParams` and :attr:`conditions` only fixes nothing (the values are
    what they are; a configuration that breaks a side condition then fails the lemmas that need it).

    The actuation delay: ``actuation_delay`` is the plain number 0 (every formula is then the undelayed
    one, exactly as the shield evaluates it at δ = 0), and :attr:`delay` holds δ (a free real >= 0, or the
    configured value): L14 and L15 use ``with_delay()``, the same parameters with δ in place.
    """

    def __init__(self, ops: Any, params: ShieldParams | None = None) -> None:
        self.symbolic = params is None
        self.conditions: dict[str, Any] = {}
        for name in PARAM_FIELDS:
            value = ops.real(SYMBOL[name]) if params is None else ops.const(getattr(params, name))
            setattr(self, name, value)
        self.actuation_delay: Any = 0
        self.delay = ops.real(SYMBOL[DELAY_FIELD]) if params is None else ops.const(params.actuation_delay)
        if params is None:
            p = self
            self.conditions = {
                "delay_nonnegative": p.delay >= 0,
                "period_positive": p.control_period > 0,
                "response_covers_period": p.response_time >= p.control_period,
                "min_headway_nonnegative": p.min_headway >= 0,
                "brake_ego_positive": p.brake_ego > 0,
                "brake_other_positive": p.brake_other > 0,
                "brake_order": p.brake_ego <= p.brake_other,
                "brake_normal_positive": p.brake_normal > 0,
                "brake_normal_order": p.brake_normal <= p.brake_ego,
                "accel_max_nonnegative": p.accel_max >= 0,
                "accel_other_nonnegative": p.accel_other_max >= 0,
                "lane_change_positive": p.lane_change_duration > 0,
                "follower_response_nonnegative": p.follower_response_time >= 0,
                "follower_brake_positive": p.follower_brake > 0,
                "follower_headway_nonnegative": p.follower_min_headway >= 0,
                "margin_nonnegative": p.numeric_margin >= 0,
                "declared_age_nonnegative": p.declared_brake_max_age >= 0,
            }

    def assumptions(self, *, drop: tuple[str, ...] = ()) -> list[Any]:
        """The side conditions as premises, without those named in ``drop``."""
        unknown = set(drop) - set(self.conditions) if self.symbolic else set()
        if unknown:
            raise ValueError(f"unknown side condition(s) {sorted(unknown)}")
        return [c for name, c in self.conditions.items() if name not in drop]

    def with_delay(self, delay: Any = None) -> ParamEnv:
        """These parameters with ``actuation_delay`` = ``delay`` (default :attr:`delay`): the shield's delayed formulas."""
        return self.replace(actuation_delay=self.delay if delay is None else delay)

    def replace(self, **fields: Any) -> ParamEnv:
        """A copy with some fields replaced by other terms (conditions keep referring to the old ones)."""
        new = object.__new__(ParamEnv)
        new.__dict__.update(self.__dict__)
        new.conditions = dict(self.conditions)
        for name, value in fields.items():
            if name not in PARAM_FIELDS + (DELAY_FIELD,):
                raise ValueError(f"unknown parameter {name!r}")
            setattr(new, name, value)
        return new


def travel(speed: Any, accel: Any, t: Any, ops: Ops = NUMPY) -> Any:
    """Distance [m] covered in ``t`` >= 0 [s] from ``speed`` >= 0 [m/s] holding ``accel`` [m/s^2] (clamped at 0).

    >>> float(travel(12.0, -6.0, 5.0))  # stops after 2 s: 144 / 12
    12.0
    """
    still_moving = speed + accel * t >= 0
    moving = speed * t + accel * t * t / 2
    stopped = ops.guarded_div(speed * speed, 2 * (0 - accel), ops.not_(still_moving))
    return ops.where(still_moving, moving, stopped)


def speed_after(speed: Any, accel: Any, t: Any, ops: Ops = NUMPY) -> Any:
    """Speed [m/s] after holding ``accel`` for ``t`` seconds from ``speed``: ``max(0, v + u t)``."""
    return ops.maximum(speed + accel * t, 0 * speed)


def ego_plan_travel(speed: Any, accel: Any, hold: Any, brake: Any, t: Any, ops: Ops = NUMPY) -> Any:
    """Distance [m] after ``t`` >= 0 s of the safety predicate's plan: hold ``accel`` for ``hold``, then brake.

    ``travel(v, a, t)`` for ``t <= hold``; ``travel(v, a, hold) + travel(v_1, -brake, t - hold)`` after,
    with ``v_1 = speed_after(v, a, hold)``.
    """
    first = travel(speed, accel, t, ops)
    v_1 = speed_after(speed, accel, hold, ops)
    second = travel(speed, accel, hold, ops) + travel(v_1, 0 - brake, t - hold, ops)
    return ops.where(t <= hold, first, second)


def leader_reachable(ops: Any, speed0: Any, t: Any, x: Any, w: Any, brake: Any) -> list[Any]:
    """Lemma L1's reachable-set facts for a neighbour at time ``t`` (position ``x`` from 0, speed ``w``).

    Any piecewise-constant acceleration in ``[-brake, a_other_max]`` from speed ``speed0`` keeps
    ``w >= 0``, ``x >= travel(v0, -brake, t)``, ``w >= speed_after(v0, -brake, t)`` and the worst-case
    stopping point ``x + w^2/(2 brake) >= v0^2/(2 brake)`` (L1 proves these are preserved by every piece).
    """
    return [
        w >= 0,
        x >= travel(speed0, 0 - brake, t, ops),
        w >= speed_after(speed0, 0 - brake, t, ops),
        x + sd.stopping_distance(w, brake, ops) >= sd.stopping_distance(speed0, brake, ops),
    ]


def phi_acceleration(
    leaders: Any, speed_ego: Any, desired: Any, params: Any, ops: Ops = NUMPY, accel_margin: Any = em.ACCEL_MARGIN
) -> Any:
    """The acceleration [m/s^2] :func:`cavshield.shield.mapping.map_actions` applies w.r.t. the leaders of the lanes
    the executed behaviour occupies (one: KL; two: a running lane change, or ES during one).

    ``leaders`` is a sequence of ``(gap, speed_leader)`` or ``(gap, speed_leader, brake_leader)``: b_l of
    that leader (``ShieldInput.brake_leader`` after :func:`cavshield.shield.safe_distance.leader_brake_bound`;
    b_other when omitted). The composition of ``map_actions`` written with the shield's own functions (a
    twin test checks it against ``map_actions`` on samples):

    1. a*_min = min over leaders of ``max_safe_acceleration(gap, v_e, v_l, ρ)``; the action is safe
       (normal range) iff ``a*_min - δ >= -b_normal``;
    2. candidate: ``normal_range_acceleration(desired, a*_min)`` if so, else ES's
       ``emergency_acceleration(desired, a*_min)``;
    3. re-check against every leader: ``is_safe_distance(gap, v_e, v_l, a, ρ, margin) and a >= -b_ego``;
       a normal-range candidate that fails becomes the ES acceleration, re-checked again;
    4. an ES acceleration that fails the re-check, or whose envelope is empty (``a*_min - δ <= -b_ego``),
       becomes ``-b_ego``.
    """
    leaders = [tuple(leader) + (None,) * (3 - len(leader)) for leader in leaders]
    zero = 0 * speed_ego
    rho = zero + params.response_time
    sup = None
    for gap, v_l, b_l in leaders:
        s = sd.max_safe_acceleration(gap, speed_ego, v_l, rho, params, ops, b_l)
        sup = s if sup is None else ops.minimum(sup, s)
    brake = zero - params.brake_ego

    def passes(a: Any) -> Any:
        ok = a >= brake
        for gap, v_l, b_l in leaders:
            ok = ops.and_(ok, sd.is_safe_distance(gap, speed_ego, v_l, a, rho, params, ops, params.numeric_margin, b_l))
        return ok

    normal_ok = sup - accel_margin >= zero - params.brake_normal
    normal = em.normal_range_acceleration(desired, sup, params, ops, accel_margin)
    emergency = em.emergency_acceleration(desired, sup, params, ops, accel_margin)
    kept = ops.and_(normal_ok, passes(normal))
    es_ok = ops.and_(passes(emergency), sup - accel_margin > brake)
    return ops.where(kept, normal, ops.where(es_ok, emergency, brake))


def committed_step_acceleration(
    leaders: Any, speed_ego: Any, planned: Any, execute: Any, params: Any, ops: Ops = NUMPY
) -> Any:
    """The acceleration [m/s^2] a CAV applies at a step of a committed lane-change plan
    (:meth:`cavshield.env.safety.proven_shield.ShieldedHook.__call__`): the plan's ``planned`` a_k where
    ``execute`` (any further condition of the hook, e.g. Φ's behaviour is not ES) and the fresh re-check
    :func:`cavshield.shield.lane_change_plan.commitment_step_safe` passes w.r.t. every leader ``(gap, v_l)``
    of the occupied lanes; elsewhere Φ's own decision for the running change with a_k as the desired
    acceleration (:func:`phi_acceleration`: the envelope clip, ES, or -b_ego)."""
    passes = execute
    for gap, v_l in leaders:
        passes = ops.and_(passes, lcp.commitment_step_safe(gap, speed_ego, v_l, planned, params, ops))
    return ops.where(passes, planned, phi_acceleration(leaders, speed_ego, planned, params, ops))


def phi_acceleration_one_leader(
    gap: Any,
    speed_ego: Any,
    speed_leader: Any,
    desired: Any,
    params: Any,
    ops: Ops = NUMPY,
    accel_margin: Any = em.ACCEL_MARGIN,
) -> Any:
    """:func:`phi_acceleration` with one leader (KL in the ego's lane)."""
    return phi_acceleration([(gap, speed_leader)], speed_ego, desired, params, ops, accel_margin)
