"""Speed-dependent safe longitudinal distance and the admissible acceleration envelope.

Model (one ego behind one forward neighbour, point masses on a lane, SI units)::

    ego --->  gap  leader --->
    s_e, v_e       s_l, v_l          gap = bumper-to-bumper headway [m]

* The ego holds an acceleration ``accel`` for ``duration`` seconds (speed clamped at 0), then brakes
  at ``brake_ego`` to a standstill.
* The leader, worst case, brakes at ``brake_other`` from now to a standstill (Lemma L1: no admissible
  behaviour reaches less far).

With ``brake_ego <= brake_other`` the relative speed is non-increasing while both move, so the gap is
unimodal and its minimum over all time is at t = 0 or at the final standstill (Lemmas L3/L4). Hence the
headway stays > D_s for all time iff::

    gap > D_s + max(0, d_ego(v_e, accel, duration) - v_l^2 / (2 b_other))

where ``d_ego`` is the distance the ego covers to a standstill. For ``accel = accel_max`` and
``duration = ρ`` this is the RSS safe longitudinal distance (Definition 1, Shalev-Shwartz et al.,
arXiv:1708.06374v6) plus D_s; for ``duration = 0`` it is the Loos-Platzer invariant (Loos, Platzer,
Nistor, "Adaptive cruise control: hybrid, distributed, and now formally verified", FM 2011).

Every function takes an ``ops`` back-end (:mod:`cavshield.shield.ops`) so that numpy, exact rationals and z3
evaluate the very same code. Symbols map to arguments: ε/ρ → ``duration``, b_ego → ``params.brake_ego``,
b_other → ``params.brake_other``, D_s → ``params.min_headway``.

Per-leader braking bound b_l (``brake_leader``): every function that uses the leader's worst-case braking
takes an optional ``brake_leader`` that replaces b_other for that leader (None: b_other). It must satisfy
b_ego <= b_l <= b_other (:func:`leader_brake_bound` enforces it): with b_ego <= b_l the argument above
holds with b_other replaced by b_l (Lemmas L3/L4 instantiated, Lemma L11), and a leader whose braking
is bounded by b_l is covered. A CAV leader running this shield never applies an acceleration below
-b_ego, emergency stop included (Lemma L12), so its own b_ego is the bound it declares over V2V.

Actuation delay δ (``params.actuation_delay``): a command takes effect δ seconds after it is issued, and
during those δ seconds the ego still executes the commands issued before, each in [-b_ego, a_max]. Their
worst case for every distance below is holding a_max for δ (travel and speed are monotone in every
earlier acceleration; Lemma L14), so the ego's part of every formula starts from the predicted state::

    X_δ = v_e δ + a_max δ^2 / 2   [m]      (delay_travel: the extra distance)
    W_δ = v_e + a_max δ           [m/s]    (delayed_speed)
    d_ego = X_δ + d(W_δ, accel, duration)  (ego_distance_to_standstill)

i.e. the safe distance grows by X_δ + d(W_δ, ·) - d(v_e, ·) metres; a* is the same closed form with the
budget R - X_δ and the speed W_δ. With δ = 0 every formula is exactly (bit-for-bit) the undelayed one.
"""

from __future__ import annotations

from fractions import Fraction
from typing import Any

from cavshield.shield.ops import NUMPY, Ops
from cavshield.shield.params import ShieldParams


def leader_brake_bound(declared: Any, params: ShieldParams, ops: Ops = NUMPY) -> Any:
    """The leader braking bound b_l [m/s^2] the shield uses for one leader, from a declared bound.

    Equation: b_l = ``declared`` if b_ego <= ``declared`` <= b_other, else b_other (the side condition
    of Lemma L11). Anything else -- a bound below b_ego (the gap would no longer be unimodal), above
    b_other (the world model's worst case), NaN (no fresh message) -- falls back to b_other.

    >>> p = ShieldParams(brake_other=9.0)
    >>> [float(leader_brake_bound(x, p)) for x in (6.0, 7.5, 5.0, 10.0, float("nan"))]
    [6.0, 7.5, 9.0, 9.0, 9.0]
    """
    accepted = ops.and_(declared >= params.brake_ego, declared <= params.brake_other)
    return ops.where(accepted, declared, params.brake_other)


def _is_zero(value: Any) -> bool:
    """Whether ``value`` is a plain number equal to 0 (a solver term never is: it gets the general formula)."""
    return isinstance(value, (int, float, Fraction)) and not isinstance(value, bool) and value == 0


def _actuation_delay(params: Any) -> Any:
    """δ of ``params`` (0 for stand-ins without the field, e.g. the proofs' generic facts). [s]"""
    return getattr(params, "actuation_delay", 0)


def delay_travel(speed: Any, params: ShieldParams, ops: Ops = NUMPY) -> Any:
    """X_δ [m]: the farthest the ego travels during the actuation delay δ from ``speed`` [m/s].

    Equation: X_δ = v δ + a_max δ^2 / 2 (the commands already issued act during δ, each at most a_max;
    holding a_max is their worst case, Lemma L14). 0 when δ = 0.

    >>> round(float(delay_travel(30.0, ShieldParams(actuation_delay=0.3))), 3)  # 9 m + 0.135 m
    9.135
    """
    delay = _actuation_delay(params)
    if _is_zero(delay):
        return 0 * speed
    return speed * delay + params.accel_max * delay * delay / 2


def delayed_speed(speed: Any, params: ShieldParams, ops: Ops = NUMPY) -> Any:
    """W_δ [m/s]: the highest ego speed when a command issued now takes effect: v + a_max δ (``speed`` if δ = 0).

    >>> float(delayed_speed(30.0, ShieldParams(actuation_delay=0.3)))
    30.9
    """
    delay = _actuation_delay(params)
    if _is_zero(delay):
        return speed
    return speed + params.accel_max * delay


def ego_distance_to_standstill(speed: Any, accel: Any, duration: Any, params: ShieldParams, ops: Ops = NUMPY) -> Any:
    """d_ego [m]: the ego's worst-case distance to a standstill when it commands ``accel`` now for ``duration``.

    Equation: X_δ + d(W_δ, a, τ) with d = :func:`distance_accelerate_then_brake` at ``brake = b_ego``
    (module docstring); with δ = 0 it is d(v, a, τ) itself.

    Args:
        speed: the ego's speed v >= 0 now. [m/s]
        accel: commanded acceleration a. [m/s^2]
        duration: hold time τ >= 0 of the command once it acts. [s]

    >>> p = ShieldParams(actuation_delay=0.3)  # 9.135 m, then 30.9 m/s braking at 6: 79.5675 m
    >>> round(float(ego_distance_to_standstill(30.0, -6.0, 0.0, p)), 4)
    88.7025
    """
    delay = _actuation_delay(params)
    if _is_zero(delay):
        return distance_accelerate_then_brake(speed, accel, duration, params.brake_ego, ops)
    after = distance_accelerate_then_brake(delayed_speed(speed, params, ops), accel, duration, params.brake_ego, ops)
    return delay_travel(speed, params, ops) + after


def _leader_brake(params: ShieldParams, brake_leader: Any) -> Any:
    """b_l: ``brake_leader`` where given, else b_other."""
    return params.brake_other if brake_leader is None else brake_leader


def stopping_distance(speed: Any, brake: Any, ops: Ops = NUMPY) -> Any:
    """Distance to a standstill from ``speed`` [m/s] braking at ``brake`` [m/s^2] > 0; returns [m].

    Equation: d = v^2 / (2 b).

    >>> round(float(stopping_distance(100 / 3.6, brake=6.0)), 1)  # 100 km/h at 6 m/s^2
    64.3
    """
    return speed * speed / (2 * brake)


def distance_accelerate_then_brake(speed: Any, accel: Any, duration: Any, brake: Any, ops: Ops = NUMPY) -> Any:
    """Distance [m] to a standstill when holding ``accel`` for ``duration``, then braking at ``brake``.

    Args:
        speed: initial speed v >= 0 [m/s].
        accel: acceleration a held during the first phase (may be negative) [m/s^2].
        duration: length τ >= 0 of the first phase [s].
        brake: braking b > 0 of the second phase [m/s^2].

    Returns:
        If v + a τ >= 0: v τ + a τ^2 / 2 + (v + a τ)^2 / (2 b);
        else the ego stops inside the first phase: v^2 / (2 |a|). [m]

    >>> round(float(distance_accelerate_then_brake(20.0, 0.0, 2.0, 6.0)), 3)  # 40 m in 2 s + 400/12 m
    73.333
    """
    speed_end = speed + accel * duration
    still_moving = speed_end >= 0
    moving_distance = duration * (speed + speed_end) / 2 + speed_end * speed_end / (2 * brake)
    stopped_distance = ops.guarded_div(speed * speed, 2 * (0 - accel), ops.not_(still_moving))
    return ops.where(still_moving, moving_distance, stopped_distance)


def safe_distance(
    speed_ego: Any,
    speed_leader: Any,
    accel: Any,
    duration: Any,
    params: ShieldParams,
    ops: Ops = NUMPY,
    brake_leader: Any = None,
) -> Any:
    """Smallest headway [m] from which holding ``accel`` for ``duration`` keeps every future headway > D_s.

    Equation: D_s + max(0, d_ego - v_l^2 / (2 b_other)), d_ego from :func:`ego_distance_to_standstill`
    (:func:`distance_accelerate_then_brake` with ``brake = b_ego``, after the actuation delay's X_δ;
    geometry and proof: module docstring).
    The headway must be *strictly* greater than this value. ``brake_leader``: b_l replacing b_other
    (module docstring; pass it through :func:`leader_brake_bound`). [m/s^2]

    >>> p = ShieldParams()
    >>> float(safe_distance(20.0, 20.0, 0.0, 0.0, p))  # equal speeds, equal braking: D_s
    18.5
    """
    ego_distance = ego_distance_to_standstill(speed_ego, accel, duration, params, ops)
    leader_distance = stopping_distance(speed_leader, _leader_brake(params, brake_leader), ops)
    return params.min_headway + ops.maximum(ego_distance - leader_distance, 0 * ego_distance)


def is_safe_distance(
    gap: Any,
    speed_ego: Any,
    speed_leader: Any,
    accel: Any,
    duration: Any,
    params: ShieldParams,
    ops: Ops = NUMPY,
    margin: Any = 0,
    brake_leader: Any = None,
) -> Any:
    """Whether ``gap`` [m] exceeds :func:`safe_distance` by more than ``margin`` [m] (boolean)."""
    return gap > safe_distance(speed_ego, speed_leader, accel, duration, params, ops, brake_leader) + margin


def invariant_holds(
    gap: Any,
    speed_ego: Any,
    speed_leader: Any,
    params: ShieldParams,
    ops: Ops = NUMPY,
    margin: Any = 0,
    brake_leader: Any = None,
) -> Any:
    """The shield's invariant: gap > D_s + max(0, v_e^2/(2 b_ego) - v_l^2/(2 b_other)) (+ margin).

    It is :func:`is_safe_distance` with ``duration = 0``: from a state inside it, braking at b_ego keeps
    every headway > D_s whatever the leader does (Lemma L5: emergency stop is always admissible); with
    ``brake_leader`` b_l replaces b_other.
    """
    return is_safe_distance(gap, speed_ego, speed_leader, 0 * gap, 0 * gap, params, ops, margin, brake_leader)


def distance_budget(
    gap: Any, speed_leader: Any, params: ShieldParams, ops: Ops = NUMPY, brake_leader: Any = None
) -> Any:
    """R = gap - D_s + v_l^2 / (2 b_other) [m]: how far the ego may travel to a standstill (b_l: ``brake_leader``)."""
    return gap - params.min_headway + stopping_distance(speed_leader, _leader_brake(params, brake_leader), ops)


def max_safe_acceleration(
    gap: Any,
    speed_ego: Any,
    speed_leader: Any,
    duration: Any,
    params: ShieldParams,
    ops: Ops = NUMPY,
    brake_leader: Any = None,
) -> Any:
    """Supremum a* [m/s^2] of the accelerations that are safe to hold for ``duration`` > 0 seconds.

    ``is_safe_distance(gap, v_e, v_l, a, duration)`` holds exactly for ``a < a*`` when gap > D_s
    (the distance to a standstill grows strictly with ``a``; Lemma L7). Closed form, with the budget
    R = gap - D_s + v_l^2 / (2 b_other):

    * R >= τ v_e / 2 (the ego can still be moving at the end of the period): solve
      (v_1)^2 / (2 b_ego) + τ (v_e + v_1) / 2 = R for v_1 = v_e + a τ >= 0:
      v_1 = -b_ego τ / 2 + sqrt((b_ego τ / 2)^2 + 2 b_ego (R - τ v_e / 2)), a* = (v_1 - v_e) / τ;
    * 0 < R < τ v_e / 2 (it must stop inside the period): v_e^2 / (2 |a|) < R, a* = -v_e^2 / (2 R);
    * R <= 0: no acceleration is safe; a* is returned as -(v_e + 1) / τ - b_ego, below every usable value.

    It is not clipped to ``[-b_ego, a_max]``: :func:`acceleration_envelope` does that. With
    ``brake_leader``, b_l replaces b_other in R. With an actuation delay δ the same closed form holds for
    the state at which the command takes effect: R - X_δ in place of R and W_δ in place of v_e (module
    docstring).
    """
    budget = distance_budget(gap, speed_leader, params, ops, brake_leader)
    if not _is_zero(_actuation_delay(params)):
        budget = budget - delay_travel(speed_ego, params, ops)
        speed_ego = delayed_speed(speed_ego, params, ops)
    half_b_tau = params.brake_ego * duration / 2
    can_keep_moving = budget >= duration * speed_ego / 2
    speed_end = (
        0 - half_b_tau + ops.sqrt(half_b_tau * half_b_tau + 2 * params.brake_ego * (budget - duration * speed_ego / 2))
    )
    moving_accel = (speed_end - speed_ego) / duration
    stopping_accel = 0 - ops.guarded_div(speed_ego * speed_ego, 2 * budget, budget > 0)
    none_accel = 0 - (speed_ego + 1) / duration - params.brake_ego
    return ops.where(can_keep_moving, moving_accel, ops.where(budget > 0, stopping_accel, none_accel))


def acceleration_envelope(
    gap: Any,
    speed_ego: Any,
    speed_leader: Any,
    duration: Any,
    params: ShieldParams,
    ops: Ops = NUMPY,
    brake_leader: Any = None,
) -> tuple[Any, Any]:
    """Admissible accelerations [-b_ego, upper) for one leader, and whether that set is non-empty.

    Returns:
        ``(upper, nonempty)``: ``upper = min(a_max, a*)`` [m/s^2] with a* from
        :func:`max_safe_acceleration`; ``nonempty`` is ``gap > D_s and a* > -b_ego``. Inside the
        invariant, ``nonempty`` is always true (Lemma L5). ``brake_leader``: b_l replacing b_other.
    """
    sup_accel = max_safe_acceleration(gap, speed_ego, speed_leader, duration, params, ops, brake_leader)
    nonempty = ops.and_(gap > params.min_headway, sup_accel > 0 - params.brake_ego)
    return ops.minimum(sup_accel, 0 * sup_accel + params.accel_max), nonempty
