"""Lane-change safety formulas: the leaders over the whole manoeuvre, and the RSS cut-in rule.

Geometry of a lane change to the left (lane 0 is the leftmost lane)::

    target lane:   follower --->  gap_f   [ego moves in] --->  gap_t  leader_t --->
    source lane:                           ego --->            gap_s  leader_s --->

While the lane change runs (``lane_change_duration`` T_lc seconds) the ego occupies both lanes, so its
forward one-hop neighbours are the leaders of both lanes. A lane change is accepted only if

1. w.r.t. each leader (source and target lane), braking at ``-brake_normal`` for the whole manoeuvre
   plus the response time, then at ``brake_ego`` to a standstill, keeps every headway > D_s under the
   leader's worst case (:func:`lane_change_leader_safe`). The distance to a standstill grows with the
   acceleration profile, so this is the weakest requirement under which *some* normal-range profile
   exists for the whole manoeuvre: the one that brakes at ``-brake_normal`` throughout;
2. it does not cut in: the target lane's follower, reacting after ``follower_response_time`` with
   acceleration at most ``accel_other_max`` and then braking at ``follower_brake``, keeps
   ``follower_min_headway`` behind the ego, which may brake at ``brake_ego``
   (:func:`is_safe_cut_in`, the RSS safe longitudinal distance of Shalev-Shwartz et al.);
   For a follower that is itself a *shielded CAV* (``ShieldInput.follower_shielded``, with the same
   :class:`cavshield.shield.params.ShieldParams`) rule 2 may be met instead by rule 2'
   (:func:`is_safe_cut_in_shielded`): the follower, holding any acceleration up to ``accel_max`` for its
   response time ρ while the ego brakes at most b_other, stays inside its own shield's safe set w.r.t. the
   ego. Its shield takes over from there (Lemma L16, ``proofs/``);
3. the target lane exists (checked in :mod:`cavshield.shield.mapping`);
4. an MPC plan exists that the exact per-step predicate accepts (:mod:`cavshield.shield.mpc`).

Every formula takes an ``ops`` back-end (:mod:`cavshield.shield.ops`), as :mod:`cavshield.shield.safe_distance` does.

Relation to the follower's own invariant: if the follower is a shielded CAV with ``b_ego <= b_f``
(``follower_brake``), ``follower_min_headway >= D_s`` and ``brake_ego = brake_other``, rule 2 implies the
follower's invariant w.r.t. the ego (its stopping distance ``v_f^2 / (2 b_f)`` bounds
``v_f^2 / (2 b_ego)`` from above only if ``b_f <= b_ego``; see :func:`cut_in_implies_follower_invariant`).
"""

from __future__ import annotations

from typing import Any

from cavshield.shield.ops import NUMPY, Ops
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import distance_accelerate_then_brake, is_safe_distance, stopping_distance


def rss_safe_longitudinal_distance_same_direction(
    speed_rear: Any,
    speed_front: Any,
    response_time: Any,
    accel_max: Any,
    brake_min: Any,
    brake_max: Any,
    ops: Ops = NUMPY,
) -> Any:
    """RSS safe longitudinal distance, same direction [m] (Definition 1, Shalev-Shwartz et al., arXiv:1708.06374v6).

    Geometry: ``rear --->   d   front --->``. The rear vehicle accelerates at most ``accel_max`` during its
    response time ρ, then brakes at least ``brake_min``; the front vehicle brakes at most ``brake_max``::

        d_min = [ v_r ρ + a_max,accel ρ^2 / 2 + (v_r + ρ a_max,accel)^2 / (2 a_min,brake)
                  - v_f^2 / (2 a_max,brake) ]_+

    Symbols → arguments: v_r → ``speed_rear``, v_f → ``speed_front``, ρ → ``response_time``,
    a_max,accel → ``accel_max``, a_min,brake → ``brake_min``, a_max,brake → ``brake_max``.
    The minimum safety distance is *not* included: :func:`is_safe_cut_in` adds it explicitly, as
    ad-rss-lib's ``RssFormulas.cpp`` does.

    Example (20 m/s both; 20 + 1.5 + 23^2/8 - 20^2/12 = 21.5 + 66.125 - 33.333 = 54.292 m):

    >>> round(float(rss_safe_longitudinal_distance_same_direction(20.0, 20.0, 1.0, 3.0, 4.0, 6.0)), 3)
    54.292
    """
    rear = distance_accelerate_then_brake(speed_rear, accel_max, response_time, brake_min, ops)
    front = stopping_distance(speed_front, brake_max, ops)
    return ops.maximum(rear - front, 0 * rear)


def is_safe_cut_in(
    follower_gap: Any, speed_ego: Any, speed_follower: Any, params: ShieldParams, ops: Ops = NUMPY, margin: Any = 0
) -> Any:
    """The RSS cut-in rule: the target lane's follower keeps its headway behind the cutting-in ego.

    ``follower_gap > follower_min_headway + rss_safe_longitudinal_distance_same_direction(
    v_f, v_e, ρ_f, a_other_max, b_f, b_ego) + margin``; worst case: the lowest gap and the highest
    follower speed of their boxes.

    Args:
        follower_gap: headway from the follower's front bumper to the ego's rear bumper. [m]
        speed_ego: the ego's speed. [m/s]
        speed_follower: the follower's speed. [m/s]
        params: ρ_f → ``follower_response_time``, b_f → ``follower_brake``, D_f → ``follower_min_headway``.
        margin: numeric margin. [m]
    """
    distance = rss_safe_longitudinal_distance_same_direction(
        speed_follower,
        speed_ego,
        params.follower_response_time,
        params.accel_other_max,
        params.follower_brake,
        params.brake_ego,
        ops,
    )
    return follower_gap > params.follower_min_headway + distance + margin


def is_safe_cut_in_shielded(
    follower_gap: Any, speed_ego: Any, speed_follower: Any, params: ShieldParams, ops: Ops = NUMPY, margin: Any = 0
) -> Any:
    """Rule 2' for a shielded CAV follower: the ego cuts in where the follower's own KL predicate holds at a_max.

    ``is_safe_distance(follower_gap, v_f, v_e, accel_max, ρ, params, margin)``, i.e.::

        follower_gap > D_s + max(0, d(v_f, a_max, ρ) - v_e^2 / (2 b_other)) + margin

    with d the follower's distance to a standstill holding a_max for ρ, then braking at b_ego
    (:func:`cavshield.shield.safe_distance.safe_distance`, δ included). The follower may have committed to any
    acceleration <= a_max before it sees the ego (monotone in the acceleration, Lemma L7); the ego brakes at
    most b_ego <= b_other. Then the headway stays > D_s for the whole hold and the follower is inside its
    invariant at its next decision (L4, L3), from where its own shield keeps it so (L9): Lemma L16. Worst
    case: the lowest gap, the follower's highest speed and the ego's lowest speed. Sound only for a follower
    that runs the shield with these parameters; for any other the RSS rule :func:`is_safe_cut_in` applies.

    >>> p = ShieldParams()  # 20 m/s both: 18.5 + 20 ρ + a ρ²/2 + ((20 + a ρ)² - 20²)/(2 b) = 21.5225 m
    >>> bool(is_safe_cut_in_shielded(21.6, 20.0, 20.0, p)), bool(is_safe_cut_in_shielded(21.5, 20.0, 20.0, p))
    (True, False)
    """
    return is_safe_distance(
        follower_gap, speed_follower, speed_ego, params.accel_max, params.response_time, params, ops, margin
    )


def follower_rule_holds(
    follower_gap: Any,
    speed_ego: Any,
    speed_follower: Any,
    shielded: Any,
    params: ShieldParams,
    ops: Ops = NUMPY,
    margin: Any = 0,
) -> Any:
    """Rule 2 as Φ applies it to one target-lane follower: the RSS cut-in rule, or rule 2' for a shielded one.

    ``is_safe_cut_in(...) or (shielded and params.shielded_followers and is_safe_cut_in_shielded(...))``,
    both with ``margin``. ``shielded``: the follower is a CAV running this shield with the same parameters
    (``ShieldInput.follower_shielded``; a bool, array or back-end boolean, or None: not shielded). Worst
    case: the lowest gap, the follower's highest speed and the ego's lowest speed (L10, L15). One definition
    for :func:`cavshield.shield.mapping.cut_in_rule` and the lane-change planner's follower term
    (:func:`cavshield.shield.lane_change_plan.plan_passes_per_step`), so both accept the same cut-ins.

    >>> p = ShieldParams()  # 20 m/s both, 30 m behind: the RSS rule needs 72.8 m, rule 2' 21.5 m
    >>> bool(follower_rule_holds(30.0, 20.0, 20.0, False, p)), bool(follower_rule_holds(30.0, 20.0, 20.0, True, p))
    (False, True)
    """
    holds = is_safe_cut_in(follower_gap, speed_ego, speed_follower, params, ops, margin)
    if shielded is None or not params.shielded_followers:
        return holds
    shielded_ok = is_safe_cut_in_shielded(follower_gap, speed_ego, speed_follower, params, ops, margin)
    return ops.or_(holds, ops.and_(shielded, shielded_ok))


def lane_change_leader_safe(
    gap: Any,
    speed_ego: Any,
    speed_leader: Any,
    params: ShieldParams,
    ops: Ops = NUMPY,
    margin: Any = 0,
    brake_leader: Any = None,
) -> Any:
    """Rule 1: braking at ``-brake_normal`` for ``T_lc + ρ``, then at ``brake_ego``, is safe w.r.t. a leader.

    ``is_safe_distance(gap, v_e, v_l, -b_normal, lane_change_duration + response_time)``; worst case:
    the lowest gap and the lowest leader speed of their boxes. Because the distance to a standstill is
    non-decreasing in the hold time for accelerations >= -b_ego, this implies that ``-b_normal`` is
    admissible (``a* > -b_normal``) at every control step of the manoeuvre if the ego keeps braking at
    ``-b_normal``. ``brake_leader``: the leader's bound b_l replacing b_other
    (:func:`cavshield.shield.safe_distance.leader_brake_bound`).
    """
    duration = params.lane_change_duration + params.response_time
    return is_safe_distance(
        gap,
        speed_ego,
        speed_leader,
        0 * gap - params.brake_normal,
        0 * gap + duration,
        params,
        ops,
        margin,
        brake_leader,
    )


def cut_in_implies_follower_invariant(params: ShieldParams) -> bool:
    """Whether, for these parameters, rule 2 implies a shielded CAV follower's invariant w.r.t. the ego.

    Sufficient condition: ``follower_min_headway >= min_headway``, ``follower_brake <= brake_ego``,
    ``brake_ego >= brake_other`` (then ``v_f^2/(2 b_ego) <= d_rss_rear`` and the subtracted ego term is the
    follower's ``v_l^2 / (2 b_other)``, so the rule's right-hand side bounds the invariant's).
    """
    return (
        params.follower_min_headway >= params.min_headway
        and params.follower_brake <= params.brake_ego
        and params.brake_ego >= params.brake_other
    )
