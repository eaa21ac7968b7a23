"""Emergency stop (ES): the controller and its proof obligation.

ES is applied by the shield only, when no action of A = {KL, CL, CR} admits an acceleration in the
normal range ``[-b_normal, a_max]``. Its acceleration is::

    a_ES = max(-b_ego, min(desired, a*_min - δ))    if a*_min - δ > -b_ego   (envelope non-empty)
    a_ES = -b_ego                                   otherwise (full braking)

where ``a*_min`` is the smallest :func:`cavshield.shield.safe_distance.max_safe_acceleration` over the ego's
forward one-hop neighbours (hold time = ``response_time``) and δ = :data:`ACCEL_MARGIN`. So a_ES always
lies in ``[-b_ego, a*_min)`` whenever that set is non-empty, and ES never brakes harder than needed
(it follows the car-following controller's wish when that is already admissible); when ES is applied
because no action of A is safe, ``a*_min <= -b_normal + δ`` and so ``a_ES < -b_normal + δ``: it brakes.

Proof obligation (Lemma L5 of ``proofs/``, on :func:`cavshield.shield.safe_distance.acceleration_envelope`): from
every state inside the invariant ``gap > D_s + max(0, v_e^2/(2 b_ego) - v_l^2/(2 b_other))`` the
acceleration ``-b_ego`` is safe to hold, i.e. ``a* > -b_ego`` and the envelope is non-empty; hence the
``otherwise`` branch is only ever taken outside the invariant (an HDV cut in, or non-finite input), where
full braking minimises the distance to a standstill. :func:`emergency_obligation_holds` states the
obligation for one state so that tests (and the z3 back-end) can check it.
"""

from __future__ import annotations

from typing import Any

from cavshield.shield.ops import NUMPY, Ops
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import invariant_holds, is_safe_distance, max_safe_acceleration

#: δ: the applied acceleration stays this far below the supremum a* of the safe accelerations, so that
#: float round-off in a* (relative ~1e-15) can never put it on the unsafe side. The distance to a
#: standstill grows by at least δ ρ² / 2 = 5e-6 m (ρ = 0.1 s) when a grows by δ (while the ego keeps
#: moving), which exceeds ``numeric_margin`` = 1e-6 m; every applied acceleration is re-checked with the
#: float predicate and ``numeric_margin`` anyway (:mod:`cavshield.shield.mapping`). [m/s^2]
ACCEL_MARGIN = 1e-3


def emergency_acceleration(
    desired: Any, sup_accel: Any, params: ShieldParams, ops: Ops = NUMPY, accel_margin: Any = ACCEL_MARGIN
) -> Any:
    """ES acceleration [m/s^2]: ``max(-b_ego, min(desired, a* - δ))`` if that is >= -b_ego, else ``-b_ego``.

    Args:
        desired: the car-following controller's acceleration. [m/s^2]
        sup_accel: a*_min, the smallest supremum of safe accelerations over the forward neighbours. [m/s^2]
        params: ``brake_ego`` is the ES braking limit.
        accel_margin: δ. [m/s^2]

    >>> p = ShieldParams()
    >>> float(emergency_acceleration(1.0, -4.0, p))   # follows a* - δ
    -4.001
    >>> float(emergency_acceleration(1.0, -7.0, p))   # empty envelope: full braking
    -6.0
    """
    brake = 0 * desired - params.brake_ego
    capped = ops.minimum(desired, sup_accel - accel_margin)
    return ops.where(sup_accel - accel_margin > brake, ops.maximum(brake, capped), brake)


def normal_range_acceleration(
    desired: Any, sup_accel: Any, params: ShieldParams, ops: Ops = NUMPY, accel_margin: Any = ACCEL_MARGIN
) -> Any:
    """Acceleration [m/s^2] applied inside an action of A: ``clip(desired, -b_normal, min(a_max, a* - δ))``.

    Only meaningful where the action is safe (``a* - δ >= -b_normal``); then it lies in
    ``[-b_normal, min(a_max, a*))``.

    >>> p = ShieldParams()
    >>> float(normal_range_acceleration(2.0, 10.0, p)), float(normal_range_acceleration(-9.0, 10.0, p))
    (2.0, -3.0)
    """
    upper = ops.minimum(0 * desired + params.accel_max, sup_accel - accel_margin)
    return ops.maximum(0 * desired - params.brake_normal, ops.minimum(desired, upper))


def emergency_obligation_holds(
    gap: Any, speed_ego: Any, speed_leader: Any, desired: Any, params: ShieldParams, ops: Ops = NUMPY
) -> Any:
    """The ES proof obligation for one leader: invariant ⇒ a_ES is safe to hold for ρ and >= -b_ego.

    Returns ``not invariant or (a_ES >= -b_ego and is_safe_distance(gap, v_e, v_l, a_ES, ρ))`` with
    ``a_ES = emergency_acceleration(desired, a*)``. Its truth for every state is Lemma L5 plus the
    correctness of a* (Lemma L7); tests check it on samples and in exact arithmetic.
    """
    duration = 0 * gap + params.response_time
    sup = max_safe_acceleration(gap, speed_ego, speed_leader, duration, params, ops)
    accel = emergency_acceleration(desired, sup, params, ops)
    holds = ops.and_(
        accel >= 0 * accel - params.brake_ego,
        is_safe_distance(gap, speed_ego, speed_leader, accel, duration, params, ops),
    )
    return ops.or_(ops.not_(invariant_holds(gap, speed_ego, speed_leader, params, ops)), holds)
