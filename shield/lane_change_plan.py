"""Verified lane-change plans where the fixed-profile rule refuses: an OSQP planner, the per-step check, the commitment.

The fixed-profile rule (rule 1, :func:`cavshield.shield.lane_change.lane_change_leader_safe`) certifies a lane
change only if braking at ``-b_normal`` for the whole manoeuvre stays safe when every leader brakes at
b_other *from now on*: the change must complete without ES under the worst case. Safety itself needs less:
the shield re-checks the executed acceleration at every control step against fresh measurements and
falls back to ES (Lemma L17). This module plans the change for a proposal that rule 1 refuses:

**Prediction** (the planning assumption; :class:`PlanConfig`): over the manoeuvre each leader decelerates at
most ``planning_brake`` (lower bounds of its reachable set under ``[-planning_brake, a_other_max]``):
``g_L(t) = g_0 + braking_travel(v_L, planning_brake, t)``, ``v_L(t) = max(0, v_L - planning_brake t)``; the
target lane's follower accelerates at most ``follower_accel`` from its highest speed:
``x_f(t) = v_f t + follower_accel t^2 / 2``, ``v_f(t) = v_f + follower_accel t``; a shielded CAV follower is
predicted to answer the cut-in braking at ``shielded_follower_brake`` (its own shield answers for it, L16; the
follower term at step 0 does not depend on the prediction). A stationary leader (the end
of a closed lane, the phantom obstacle at the visibility limit) stays where it is for every value.

**Per-step check** (:func:`plan_passes_per_step`, the shield's own predicates with ``numeric_margin``): the
ego's exact roll-out (:func:`cavshield.shield.mpc_problem.rollout`) of the plan ``a_0..a_{N-1}`` (N = T_lc / ε)
satisfies, for every step k::

    -b_normal <= a_k <= a_max,   |a_k - a_{k-1}| <= jerk_max ε                      (normal range, jerk)
    is_safe_distance(g_L(t_k) - s_k, v_k, v_L(t_k), a_k, ρ)     source and target leader, k < N
    invariant_holds(g_T(t_N) - s_N, v_N, v_T(t_N))                   target leader at the end
    follower_rule_holds(g_f + s'_k - x_f(t_k), v'_k, v_f(t_k))       target follower, k <= N

where each leader's future beyond ``t_k`` is still its worst case (braking at b_other): a plan that passes
never needs ES while the leaders decelerate no harder than ``planning_brake``. With ``planning_brake =
b_other`` and no follower term this is the rule-1 certificate (braking throughout passes where rule 1 does).
The follower term is Φ's rule 2 itself (:func:`cavshield.shield.lane_change.follower_rule_holds`): the RSS
cut-in rule, or rule 2' (the follower's own KL predicate at a_max, Lemma L16) where the follower is a
shielded CAV (``Neighbours.follower_shielded``) and ``ShieldParams.shielded_followers`` is on; ``s'_k, v'_k``
roll the plan out from the low end of the ego's speed box (``Neighbours.ego_speed_lo``, own-speed error
L15), the follower's worst case. At k = 0 it is exactly the rule-2 check that Φ skips for a planned change
(Φ's refusal reason was rule 1, which the plan replaces).

**Planner**: :class:`cavshield.shield.lane_change_planner.LaneChangePlanner` (an OSQP QP over the
accelerations a_0..a_{N-1}); only a plan that passes the per-step check counts.

**Commitment** (:func:`committed_acceleration`): during the change the CAV executes the planned ``a_k``
when it passes the shield's re-check on the *fresh* inputs (:func:`commitment_step_safe`: normal range,
``is_safe_distance`` with ``numeric_margin`` against the leaders of both lanes, their worst case b_other);
otherwise Φ's own running-change decision stands (the envelope clip, or ES). Lemma L17 (``proofs/``): a
plan that passes the per-step check starts inside the invariant w.r.t. both lanes' leaders, and each
committed step, executed or replaced by Φ's decision, keeps it (ES at any step as the fallback); NC10: the
plan executed without the re-check leaves it. numpy only.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cavshield.shield.lane_change import follower_rule_holds, lane_change_leader_safe
from cavshield.shield.mpc_problem import lane_change_steps, rollout
from cavshield.shield.ops import NUMPY, Ops
from cavshield.shield.params import ShieldParams
from cavshield.shield.reachability import braking_travel
from cavshield.shield.safe_distance import (
    invariant_holds,
    is_safe_distance,
)

#: OSQP's "no bound".
_NO_BOUND = 1e20


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """Settings of the lane-change planner (prediction, comfort, solver)."""

    planning_brake: float = 3.0  # [m/s^2]
    """Deceleration of each leader assumed by the prediction (<= b_other); 3 m/s^2 = comfortable braking,
    b_normal of the default parameters. Safety never rests on it (the per-step re-check and ES do)."""
    follower_accel: float = 0.0  # [m/s^2]
    """Acceleration of the target lane's follower assumed by the prediction (<= a_other_max)."""
    shielded_follower_brake: float = 1.5  # [m/s^2]
    """Deceleration a *shielded CAV* follower is predicted to answer the cut-in with (instead of
    ``follower_accel``): half of b_normal, a comfortable response. The prediction only shapes the plan: at
    step 0 the follower term is Φ's rule 2' itself, and from there the follower's own shield answers for its
    safety (Lemma L16); an HDV follower is held to ``follower_accel``."""
    jerk_max: float = 10.0  # [m/s^3]
    """Largest change of the planned acceleration per second (1 m/s^2 per 0.1 s step)."""
    weight_track: float = 1.0  # [1/(m/s^2)^2]
    """Weight of tracking the controller's desired acceleration."""
    weight_jerk: float = 0.5  # [1/(m/s^2)^2]
    """Weight of the step-to-step acceleration change."""
    backoff: float = 0.05  # [m]
    """Tightening of the QP's position constraints (OSQP tolerance must not break the per-step check)."""
    speed_backoff: float = 1e-3  # [m/s]
    """Tightening of the speed constraints (v_k >= backoff)."""
    eps: float = 1e-5
    """OSQP absolute and relative tolerance."""
    max_iter: int = 400
    """OSQP iteration limit (a solve that reaches it counts as no plan; the constant candidates are still tried).
    400 iterations are ~2 ms of CPU time; on the bench's rule-1 refusals no accepted plan needs more."""
    adaptation_horizon: float = 5.0  # [s]
    """Longest speed-adaptation phase searched before a refused change (:func:`adaptation_acceleration`);
    0 disables it. 5 s at 3 m/s^2 shifts the ego by up to 37.5 m against a target-lane vehicle."""
    adaptation_step: float = 0.5  # [s]
    """Time grid of the adaptation search (the phase lengths tried: step, 2 step, ..., horizon)."""
    adaptation_levels: int = 6
    """Number of constant accelerations tried in [-adaptation_brake, a_max] (6: steps of 1 m/s^2 by default)."""
    adaptation_brake: float = 2.0  # [m/s^2]
    """Strongest deceleration of the adaptation phase (<= b_normal, checked by the planner). Milder than
    b_normal: a CAV following the adapting one at its certified gap then keeps a normal-range response
    (measured on lane-drop: -3 m/s^2 doubled the followers' ES steps)."""
    adaptation_weight: float = 1.0  # [s/(m/s^2)]
    """Cost of departing from the controller's acceleration in the adaptation search, in seconds of delay per
    m/s^2: the search minimises τ + weight |a - a_des| (1: one second sooner is worth 1 m/s^2 harder)."""
    adaptation_hold: float = 1.0  # [s]
    """How long a refused proposal keeps its adaptation phase going (re-planned at every control step): the
    simulator takes proposals once per decision period (1 s by default), so the phase lasts until the next."""
    vehicle_length: float = 5.0  # [m]
    """Length assumed for the ego and a target-lane vehicle when the prediction lets one pass the other
    (the roles' gaps are bumper to bumper; 5 m: the design's vehicle)."""
    rho_interval: int = 25
    """OSQP's adaptive-rho interval in iterations, fixed: OSQP's default (0) derives it from the measured setup
    time, so that the same decision could get different plans on different machines."""

    def __post_init__(self) -> None:
        for name in (
            "planning_brake",
            "follower_accel",
            "shielded_follower_brake",
            "weight_track",
            "weight_jerk",
            "backoff",
            "speed_backoff",
            "adaptation_horizon",
            "adaptation_step",
            "adaptation_weight",
            "adaptation_hold",
            "adaptation_brake",
            "vehicle_length",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"PlanConfig.{name} must be finite and >= 0, got {value!r}")
        if self.adaptation_horizon > 0 and not self.adaptation_step > 0:
            raise ValueError(f"PlanConfig.adaptation_step must be > 0, got {self.adaptation_step!r}")
        if not (isinstance(self.adaptation_levels, int) and self.adaptation_levels >= 2):
            raise ValueError(f"PlanConfig.adaptation_levels must be an int >= 2, got {self.adaptation_levels!r}")
        for name in ("jerk_max", "eps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PlanConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("max_iter", "rho_interval"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"PlanConfig.{name} must be an int >= 1, got {getattr(self, name)!r}")


@dataclasses.dataclass(frozen=True)
class Neighbours:
    """The worst-case corners of one ego's neighbours for a lane change (scalars; +inf gap: absent).

    Fields:
        source_gap, source_speed: the source lane's leader, lowest gap and speed. [m, m/s]
        target_gap, target_speed: the target lane's leader, lowest gap and speed. [m, m/s]
        follower_gap, follower_speed: the target lane's follower, lowest gap and *highest* speed. [m, m/s]
        follower_shielded: the follower is a CAV running this shield with the same parameters: rule 2' may
            replace the RSS cut-in rule (:func:`cavshield.shield.lane_change.follower_rule_holds`).
        ego_speed_lo: the low end of the ego's speed box (own-speed error), the follower term's worst case;
            None: the ego's speed is exact. [m/s]
    """

    source_gap: float
    source_speed: float
    target_gap: float
    target_speed: float
    follower_gap: float = np.inf
    follower_speed: float = 0.0
    follower_shielded: bool = False
    ego_speed_lo: float | None = None


def predicted_leader(gap: float, speed: float, t: np.ndarray, brake: float) -> tuple[np.ndarray, np.ndarray]:
    """A leader's predicted lower bounds at times ``t`` [s]: gap from the ego's start position [m], speed [m/s]."""
    if brake <= 0:
        return gap + speed * t, np.full(np.shape(t), float(speed))
    return gap + braking_travel(speed, brake, t), np.maximum(speed - brake * t, 0.0)


def predicted_follower(speed: float, t: np.ndarray, accel: float) -> tuple[np.ndarray, np.ndarray]:
    """The follower's predicted state at ``t`` [s] holding ``accel`` [m/s^2] (speed clamped at 0): travel from
    its start [m], speed [m/s]."""
    if accel < 0:
        return braking_travel(speed, -accel, t), np.maximum(speed + accel * t, 0.0)
    return speed * t + accel * t * t / 2, speed + accel * t


def follower_prediction_accel(nb: Neighbours, params: ShieldParams, config: PlanConfig) -> float:
    """The follower's predicted acceleration [m/s^2]: ``-shielded_follower_brake`` for a shielded CAV follower
    (with ``params.shielded_followers``), else ``follower_accel``."""
    if nb.follower_shielded and params.shielded_followers:
        return -config.shielded_follower_brake
    return config.follower_accel


def plan_passes_per_step(
    accel: Any, speed: float, nb: Neighbours, params: ShieldParams, config: PlanConfig = PlanConfig()
) -> bool:
    """The per-step check of a plan (module docstring): every step, every neighbour, the shield's predicates.

    Args:
        accel: ``(N,)`` planned accelerations, N = T_lc / ε. [m/s^2]
        speed: ego speed at the start, >= 0. [m/s]
        nb: the neighbours' worst-case corners now.
    """
    n = lane_change_steps(params)
    accel = np.asarray(accel, dtype=np.float64)
    if accel.shape != (n,) or not np.all(np.isfinite(accel)) or not (np.isfinite(speed) and speed >= 0):
        return False
    if np.any(accel < -params.brake_normal) or np.any(accel > params.accel_max):
        return False
    if np.any(np.abs(np.diff(accel)) > config.jerk_max * params.control_period + 1e-12):
        return False
    dt, m = params.control_period, params.numeric_margin
    s, v = rollout(float(speed), accel, dt)
    t = np.arange(n + 1) * dt
    rho = params.response_time
    for gap, v_l in ((nb.source_gap, nb.source_speed), (nb.target_gap, nb.target_speed)):
        if np.isposinf(gap):
            continue
        if not (np.isfinite(gap) and np.isfinite(v_l) and v_l >= 0):
            return False
        g_l, w_l = predicted_leader(gap, v_l, t, config.planning_brake)
        if not np.all(is_safe_distance(g_l[:n] - s[:n], v[:n], w_l[:n], accel, rho, params, margin=m)):
            return False
    if not np.isposinf(nb.target_gap):
        g_l, w_l = predicted_leader(nb.target_gap, nb.target_speed, t[n:], config.planning_brake)
        if not bool(invariant_holds(g_l[0] - s[n], v[n], w_l[0], params, margin=m)):
            return False
    if not np.isposinf(nb.follower_gap):
        if not (np.isfinite(nb.follower_gap) and np.isfinite(nb.follower_speed) and nb.follower_speed >= 0):
            return False
        s_lo, v_lo = s, v
        if nb.ego_speed_lo is not None:
            if not (np.isfinite(nb.ego_speed_lo) and 0 <= nb.ego_speed_lo <= speed):
                return False
            s_lo, v_lo = rollout(float(nb.ego_speed_lo), accel, dt)
        x_f, w_f = predicted_follower(nb.follower_speed, t, follower_prediction_accel(nb, params, config))
        gap_f = nb.follower_gap + s_lo - x_f
        if not np.all(follower_rule_holds(gap_f, v_lo, w_f, bool(nb.follower_shielded), params, margin=m)):
            return False
    return True


def adaptation_acceleration(
    speed: float, desired_accel: float, nb: Neighbours, params: ShieldParams, config: PlanConfig = PlanConfig()
) -> float | None:
    """Speed adaptation before a refused lane change: the constant acceleration [m/s^2] that makes the change
    startable soonest (drop back behind a target-lane vehicle, or speed up into a gap), or None.

    Grid search over accelerations a in ``adaptation_levels`` values of [-min(adaptation_brake, b_normal),
    a_max] and phase lengths
    τ = ``adaptation_step``, 2 ``adaptation_step``, ..., ``adaptation_horizon``. Prediction (a phase that is
    re-planned at every control step): the ego holds a (speed clamped at 0: travel s(τ), speed v(τ)), every
    neighbour keeps its speed. The target lane's follower at ``g_f(τ) = g_f + s(τ) - v_f τ`` is then

    * still behind (g_f(τ) >= 0): the follower;
    * alongside (-2 L < g_f(τ) < 0, L = ``vehicle_length``): the change cannot start;
    * passed (g_f(τ) <= -2 L): the target leader at headway ``-g_f(τ) - 2 L`` (the nearer one: it was behind
      the old target leader), its own follower unknown (treated as absent: optimistic, re-planned next step).

    The change is *startable* at τ when step 0 of the per-step check can pass there w.r.t. the target lane
    (the conditions of :meth:`cavshield.shield.lane_change_planner.LaneChangePlanner.step_zero_possible`: the
    target leader safe at -b_normal for ρ, Φ's rule 2 for the follower) and rule 1 holds w.r.t. the source leader (braking at -b_normal through the
    change suffices: the phase never aims at a state where only ES stops the ego before the end of a closed
    lane). Returns the a of the startable (a, τ) of least cost ``τ + adaptation_weight |a -
    desired_accel|`` (ties: the smaller τ, then the smaller a); None when nothing is startable within the
    horizon (or the horizon is 0). The result is a *proposal* for a KL step: the caller applies it only after
    the shield's re-check w.r.t. the source leader (:func:`adaptation_step_safe`), so safety never rests on
    this prediction.
    """
    c, p = config, params
    if c.adaptation_horizon <= 0:
        return None
    if not (np.isfinite(speed) and speed >= 0 and np.isfinite(desired_accel)):
        raise ValueError(f"adaptation_acceleration: speed must be finite and >= 0, got {speed!r}")
    m = p.numeric_margin
    accel = np.linspace(-min(c.adaptation_brake, p.brake_normal), p.accel_max, c.adaptation_levels)[:, None]
    steps = max(int(np.floor(c.adaptation_horizon / c.adaptation_step + 1e-9)), 1)
    tau = (np.arange(1, steps + 1) * c.adaptation_step)[None, :]
    v_end = speed + accel * tau
    with np.errstate(divide="ignore", invalid="ignore"):
        travel = np.where(v_end >= 0, speed * tau + accel * tau * tau / 2, speed * speed / (2 * np.abs(accel)))
    v = np.maximum(v_end, 0.0)
    ok = np.ones(v.shape, dtype=bool)
    brake_hold = np.full(v.shape, -p.brake_normal)
    leaders = [(nb.source_gap, nb.source_speed)]
    target_gap = nb.target_gap + nb.target_speed * tau - travel
    target_speed = np.full(v.shape, float(nb.target_speed))
    follower_present = not np.isposinf(nb.follower_gap)
    if follower_present:
        gap_f = nb.follower_gap + travel - nb.follower_speed * tau
        passed = gap_f <= -2 * c.vehicle_length
        ok &= (gap_f >= 0) | passed
        target_gap = np.where(passed, -gap_f - 2 * c.vehicle_length, target_gap)
        target_speed = np.where(passed, float(nb.follower_speed), target_speed)
        rule2 = follower_rule_holds(
            np.maximum(gap_f, 0.0), v, np.full(v.shape, float(nb.follower_speed)), nb.follower_shielded, p, margin=m
        )
        ok &= passed | rule2
    for gap, v_l in leaders:  # the source leader (or the lane end): rule 1 there, braking at -b_normal suffices
        if not np.isposinf(gap):
            ok &= lane_change_leader_safe(gap + v_l * tau - travel, v, np.full(v.shape, float(v_l)), p, margin=m)
    target_present = ~np.isposinf(target_gap)
    finite_target = np.where(target_present, target_gap, 1e9)
    ok &= ~target_present | is_safe_distance(finite_target, v, target_speed, brake_hold, p.response_time, p, margin=m)
    if not np.any(ok):
        return None
    cost = np.where(ok, tau + c.adaptation_weight * np.abs(accel - desired_accel), np.inf)
    best = np.unravel_index(np.argmin(cost.T), cost.T.shape)  # τ-major: ties go to the smaller τ, then a
    return float(accel[best[1], 0])


def adaptation_step_safe(
    gap: Any, speed: Any, leader_speed: Any, accel: Any, params: ShieldParams, config: PlanConfig = PlanConfig()
) -> Any:
    """The re-check of one adaptation step w.r.t. the source lane's leader (boolean): ``-b_normal <= a <= a_max``
    and ``is_safe_distance(g, v_e, v_l, a, max(ε, adaptation_hold) + ρ, margin)`` (leader's worst case b_other).

    Holding a for T + ρ (T >= ε) covers "a for ε, then -b_normal for ρ" (the distance to a standstill is
    non-decreasing in the held acceleration and the hold composes, L7 and F4): the step is safe (L3), and
    for T more the normal range stays admissible, so the phase never drives the ego to the envelope's edge
    w.r.t. its leader, where only ES is left (a bare ``is_safe_distance(a, ρ)`` would let it).
    """
    hold = max(params.control_period, config.adaptation_hold) + params.response_time
    normal = (accel >= -params.brake_normal) & (accel <= params.accel_max)
    safe = is_safe_distance(gap, speed, leader_speed, accel, hold, params, margin=params.numeric_margin)
    return np.asarray(normal & safe)


def commitment_step_safe(
    gap: Any, speed: Any, leader_speed: Any, planned: Any, params: ShieldParams, ops: Ops = NUMPY
) -> Any:
    """The re-check of one committed plan step w.r.t. one leader, on fresh inputs (boolean).

    ``-b_normal <= a_k <= a_max`` and ``is_safe_distance(g, v_e, v_l, a_k, ρ, margin=numeric_margin)`` (the
    leader's worst case b_other): the planned acceleration is admissible now, exactly as Φ's own acceptance
    of an action of A. :func:`committed_acceleration` applies it to the leader of each occupied lane; the
    proofs (L17) call it with the symbolic back-end.

    Args:
        gap: lowest headway to the leader. [m]
        speed: ego speed (the top of its box). [m/s]
        leader_speed: the leader's lowest speed. [m/s]
        planned: the plan's acceleration for this step. [m/s^2]
    """
    normal = ops.and_(planned >= 0 * planned - params.brake_normal, planned <= 0 * planned + params.accel_max)
    rho = 0 * planned + params.response_time
    safe = is_safe_distance(gap, speed, leader_speed, planned, rho, params, ops, params.numeric_margin)
    return ops.and_(normal, safe)


def committed_acceleration(
    speed: np.ndarray,
    leader_gap: np.ndarray,
    leader_speed: np.ndarray,
    planned: np.ndarray,
    params: ShieldParams,
) -> np.ndarray:
    """Whether each committed plan step passes the shield's re-check on fresh inputs (bool ``S``).

    :func:`commitment_step_safe` (``-b_normal <= a_k <= a_max`` and ``is_safe_distance(g_i, v_e, v_li, a_k, ρ)``
    with ``numeric_margin``) against the leader of each occupied lane (source and target; worst case
    b_other); absent leaders (+inf gap) are skipped. Where it passes the CAV executes ``a_k``; elsewhere Φ's
    running-change decision stands (clip or ES).

    Args:
        speed: ``S`` ego speeds. [m/s]
        leader_gap: ``S + (2,)`` lowest gaps of the source and target leaders, +inf where absent. [m]
        leader_speed: ``S + (2,)`` their lowest speeds. [m/s]
        planned: ``S`` the plan's acceleration for this step. [m/s^2]
    """
    present = np.isfinite(leader_gap)
    gap = np.where(present, leader_gap, 1e9)
    planned = np.asarray(planned, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        safe = commitment_step_safe(
            gap, speed[..., None], np.where(present, leader_speed, 0.0), planned[..., None], params
        )
    normal = (planned >= -params.brake_normal) & (planned <= params.accel_max) & np.isfinite(planned)
    return np.asarray(np.all(safe | ~present, axis=-1) & normal & np.isfinite(speed))
