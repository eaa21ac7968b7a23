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

**Planner** (:class:`LaneChangePlanner`): a QP over the longitudinal accelerations (convex for the fixed
lane timing), solved by OSQP: cost ``Σ w_track (a_k - a_des)^2 + w_jerk (a_k - a_{k-1})^2``; the leader
constraints with the secant upper bound of ``z_k^2`` (``z_k = v_k + ρ a_k``, as in
:mod:`cavshield.shield.mpc_problem`), the follower's with the tangent lower bound of ``v_k^2`` (both
inner approximations: every QP-feasible plan satisfies the nonlinear constraint); a second solve
re-centres both on the first solution. Candidates that fail the per-step check are discarded; the
constant desired acceleration and braking at ``-b_normal`` are tried last. Only an accepted plan counts.

**Commitment** (:func:`committed_acceleration`): during the change the CAV executes the planned ``a_k``
when it passes the shield's re-check on the *fresh* inputs (:func:`commitment_step_safe`: normal range,
``is_safe_distance`` with ``numeric_margin`` against the leaders of both lanes, their worst case b_other);
otherwise Φ's own running-change decision stands (the envelope clip, or ES). Lemma L17 (``proofs/``): a
plan that passes the per-step check starts inside the invariant w.r.t. both lanes' leaders, and each
committed step, executed or replaced by Φ's decision, keeps it (ES at any step as the fallback); NC10: the
plan executed without the re-check leaves it. numpy at import; OSQP and scipy inside
:class:`LaneChangePlanner` only.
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
    distance_accelerate_then_brake,
    ego_distance_to_standstill,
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
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"PlanConfig.{name} must be finite and >= 0, got {value!r}")
        for name in (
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
    (:meth:`LaneChangePlanner.step_zero_possible`'s conditions: the target leader safe at -b_normal for ρ, Φ's
    rule 2 for the follower) and rule 1 holds w.r.t. the source leader (braking at -b_normal through the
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


@dataclasses.dataclass(frozen=True)
class Plan:
    """A planned lane change: ``accel`` ``(N,)`` [m/s^2], whether the per-step check accepted it, its source
    (``"qp"``, ``"qp-refined"``, ``"desired"``, ``"braking"``, or ``"none"`` when nothing passed)."""

    accel: np.ndarray
    accepted: bool
    source: str


class LaneChangePlanner:
    """OSQP planner of lane changes that rule 1 refuses (module docstring). Not thread-safe.

    >>> planner = LaneChangePlanner(ShieldParams())
    >>> # 30 m/s behind a leader at 30 m/s, 35 m ahead: rule 1 refuses (needs ~51 m), the plan passes.
    >>> planner.plan(30.0, 0.0, Neighbours(35.0, 30.0, np.inf, 0.0)).accepted
    True
    """

    def __init__(self, params: ShieldParams, config: PlanConfig = PlanConfig()) -> None:
        if config.planning_brake > params.brake_other:
            raise ValueError(
                f"PlanConfig.planning_brake ({config.planning_brake}) must be <= brake_other ({params.brake_other})"
            )
        self.params, self.config = params, config
        n = self.n = lane_change_steps(params)
        dt = params.control_period
        k = np.arange(n + 1)[:, None]
        j = np.arange(n)[None, :]
        # Condensed double integrator: s = S0 v0 + Su a, v = V0 v0 + Vu a (no clamping: v_k >= 0 is a constraint).
        self._s0, self._v0 = k[:, 0] * dt, np.ones(n + 1)
        self._su = np.where(j < k, dt * dt * (k - j - 0.5), 0.0)
        self._vu = np.where(j < k, dt, 0.0)
        self._t = np.arange(n + 1) * dt
        diff = np.eye(n) - np.eye(n, k=-1)
        self._p = 2 * (config.weight_track * np.eye(n) + config.weight_jerk * diff.T @ diff)
        self._zu = self._vu[:n] + params.response_time * np.eye(n)
        self._solvers: dict[tuple[bool, ...], Any] = {}  # one OSQP workspace per constraint structure

    def _rows(self, v0: float, desired: float, nb: Neighbours, z_box: tuple, v_ref: np.ndarray) -> tuple:
        """Dense ``(A, l, u)`` of the QP for one decision (secant box ``z_box``, tangent points ``v_ref``)."""
        p, c, n = self.params, self.config, self.n
        rho, b_e, b_o, dt = p.response_time, p.brake_ego, p.brake_other, p.control_period
        t = self._t
        rows: list[Any] = [np.eye(n)]
        lo: list[Any] = [np.full(n, -p.brake_normal)]
        hi: list[Any] = [np.full(n, p.accel_max)]
        jerk = c.jerk_max * dt
        rows.append((np.eye(n) - np.eye(n, k=-1))[1:])
        lo.append(np.full(n - 1, -jerk))
        hi.append(np.full(n - 1, jerk))
        rows.append(self._vu[1:])
        lo.append(c.speed_backoff - v0 * self._v0[1:])
        hi.append(np.full(n, _NO_BOUND))
        z_lo, z_hi = z_box
        rows.append(self._zu)
        lo.append(z_lo - v0)
        hi.append(z_hi - v0)
        for gap, v_l in ((nb.source_gap, nb.source_speed), (nb.target_gap, nb.target_speed)):
            if np.isposinf(gap):
                continue
            g_l, w_l = predicted_leader(gap, v_l, t, c.planning_brake)
            stop = g_l + w_l * w_l / (2 * b_o)  # the leader's worst-case stop point seen from t_k
            rows.append(self._su[:n])
            lo.append(np.full(n, -_NO_BOUND))
            hi.append(g_l[:n] - p.min_headway - c.backoff - v0 * self._s0[:n])
            # s_k + ρ (v_k + z_k)/2 + ((lo+hi) z_k - lo hi)/(2 b_e) <= stop_k - D_s - backoff
            secant = (z_lo + z_hi) / (2 * b_e)
            rows.append(self._su[:n] + rho * (self._vu[:n] + self._zu) / 2 + secant[:, None] * self._zu)
            const = v0 * self._s0[:n] + rho * v0 + secant * v0 - z_lo * z_hi / (2 * b_e)
            lo.append(np.full(n, -_NO_BOUND))
            hi.append(stop[:n] - p.min_headway - c.backoff - const)
        if not np.isposinf(nb.target_gap):
            g_l, w_l = predicted_leader(nb.target_gap, nb.target_speed, t[n:], c.planning_brake)
            stop = g_l[0] + w_l[0] ** 2 / (2 * b_o)
            vn_lo = max(v0 - p.brake_normal * n * dt, 0.0)
            vn_hi = v0 + p.accel_max * n * dt
            rows.append(self._su[n:])
            lo.append([-_NO_BOUND])
            hi.append([g_l[0] - p.min_headway - c.backoff - v0 * self._s0[n]])
            rows.append(self._su[n:] + (vn_lo + vn_hi) / (2 * b_e) * self._vu[n:])
            const = v0 * self._s0[n] + ((vn_lo + vn_hi) * v0 - vn_lo * vn_hi) / (2 * b_e)
            lo.append([-_NO_BOUND])
            hi.append([stop - p.min_headway - c.backoff - const])
        if not np.isposinf(nb.follower_gap):
            x_f, w_f = predicted_follower(nb.follower_speed, t, follower_prediction_accel(nb, p, c))
            if nb.follower_shielded and p.shielded_followers:  # rule 2': the follower's KL predicate at a_max
                headway, b_cut = p.min_headway, b_o
                d_f = ego_distance_to_standstill(w_f, p.accel_max, p.response_time, p)
            else:  # the RSS cut-in rule
                headway, b_cut = p.follower_min_headway, b_e
                d_f = distance_accelerate_then_brake(w_f, p.accel_other_max, p.follower_response_time, p.follower_brake)
            v_f0 = v0 if nb.ego_speed_lo is None else min(float(nb.ego_speed_lo), v0)  # the ego's lowest speed
            v_bar = np.maximum(v_ref - (v0 - v_f0), 0.0)
            need = x_f - nb.follower_gap + headway + c.backoff  # s_k >= need (+ the distance term)
            rows.append(self._su)
            lo.append(need - v_f0 * self._s0)
            hi.append(np.full(n + 1, _NO_BOUND))
            # s_k + (2 v̄ v_k - v̄^2)/(2 b) >= need + d_f  (tangent of v_k^2 at v̄: a lower bound)
            rows.append(self._su + (v_bar / b_cut)[:, None] * self._vu)
            const = v_f0 * self._s0 + (2 * v_bar * v_f0 - v_bar * v_bar) / (2 * b_cut)
            lo.append(need + d_f - const)
            hi.append(np.full(n + 1, _NO_BOUND))
        return np.vstack(rows), np.concatenate(lo), np.concatenate(hi)

    def _solve(self, v0: float, desired: float, nb: Neighbours, z_box: tuple, v_ref: np.ndarray) -> np.ndarray | None:
        a_mat, lo, hi = self._rows(v0, desired, nb, z_box, v_ref)
        if np.any(lo > hi) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            return None
        n, c = self.n, self.config
        q = np.full(n, -2 * c.weight_track * desired)
        q[0] -= 2 * c.weight_jerk * desired
        lo, hi = np.maximum(lo, -_NO_BOUND), np.minimum(hi, _NO_BOUND)
        # The rows present depend only on which neighbours are (the QP's structure): one workspace each, set up
        # once on the structural sparsity pattern of A (explicit zeros kept), then updated (a numeric
        # re-factorisation): no symbolic analysis and no allocation per decision.
        key = tuple(not np.isposinf(g) for g in (nb.source_gap, nb.target_gap, nb.follower_gap))
        entry = self._solvers.get(key)
        if entry is None:
            entry = self._setup(key, nb, a_mat, q, lo, hi)
        solver, (rows, cols) = entry
        if np.count_nonzero(a_mat) != np.count_nonzero(a_mat[rows, cols]):  # outside the pattern: never expected
            return None
        solver.update(q=q, l=lo, u=hi, Ax=a_mat[rows, cols])
        res = solver.solve(raise_error=False)
        if res.info.status_val not in (1, 2) or res.x is None or not np.all(np.isfinite(res.x)):
            return None
        return np.clip(res.x, -self.params.brake_normal, self.params.accel_max)

    def _setup(
        self, key: tuple, nb: Neighbours, a_mat: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[Any, tuple[np.ndarray, np.ndarray]]:
        """Set up (and cache under ``key``) the OSQP workspace of one constraint structure.

        The pattern is that of A built at generic values (v0 = 10 m/s, secant box [1, 2], tangent speeds 10 m/s:
        every coefficient that multiplies a block is then > 0 and every block entry >= 0 or a ±1 difference, so
        no entry cancels): a superset of the nonzeros of A at any decision with this structure.
        """
        import osqp
        from scipy import sparse

        n, c = self.n, self.config
        generic = self._rows(10.0, 0.0, nb, (np.ones(n), np.full(n, 2.0)), np.full(n + 1, 10.0))[0]
        mask = (generic != 0) | (a_mat != 0)
        cols, rows = np.nonzero(mask.T)  # column-major: CSC order
        pattern = sparse.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=a_mat.shape)
        pattern.data[:] = a_mat[rows, cols]  # explicit zeros stay in the pattern
        solver = osqp.OSQP()
        solver.setup(
            sparse.csc_matrix(self._p),
            q,
            pattern,
            lo,
            hi,
            verbose=False,
            eps_abs=c.eps,
            eps_rel=c.eps,
            max_iter=c.max_iter,
            adaptive_rho_interval=c.rho_interval,
            polishing=True,
            warm_starting=False,  # a plan is a function of its decision's inputs, not of the previous solve
        )
        entry = (solver, (rows, cols))
        self._solvers[key] = entry
        return entry

    def step_zero_possible(self, speed: float, nb: Neighbours) -> bool:
        """Whether any plan can pass step 0 of :func:`plan_passes_per_step`: step 0 does not depend on the plan
        but through a_0, and the leaders' terms are monotone in it (L7), so braking at ``-b_normal`` is its best
        case; the follower's term (Φ's rule 2) does not depend on the plan at all. False: no plan exists."""
        p, m = self.params, self.params.numeric_margin
        for gap, v_l in ((nb.source_gap, nb.source_speed), (nb.target_gap, nb.target_speed)):
            if np.isposinf(gap):
                continue
            if not bool(is_safe_distance(gap, speed, v_l, -p.brake_normal, p.response_time, p, margin=m)):
                return False
        if np.isposinf(nb.follower_gap):
            return True
        v_lo = speed if nb.ego_speed_lo is None else nb.ego_speed_lo
        return bool(follower_rule_holds(nb.follower_gap, v_lo, nb.follower_speed, nb.follower_shielded, p, margin=m))

    def plan(self, speed: float, desired_accel: float, nb: Neighbours) -> Plan:
        """Plan a lane change starting now; accepted only if :func:`plan_passes_per_step` holds.

        Args:
            speed: ego speed, finite and >= 0. [m/s]
            desired_accel: the controller's acceleration (tracked by the cost). [m/s^2]
            nb: the neighbours' worst-case corners.
        """
        if not (np.isfinite(speed) and speed >= 0):
            raise ValueError(f"LaneChangePlanner.plan: speed must be finite and >= 0, got {speed!r}")
        if not np.isfinite(desired_accel):
            raise ValueError(f"LaneChangePlanner.plan: desired_accel must be finite, got {desired_accel!r}")
        p, c, n = self.params, self.config, self.n
        v0 = float(speed)
        desired = float(np.clip(desired_accel, -p.brake_normal, p.accel_max))
        horizon = self._t[:n] + p.response_time
        z_box = (np.maximum(v0 - p.brake_normal * horizon, 0.0) + c.speed_backoff, v0 + p.accel_max * horizon)
        v_ref = np.maximum(v0 + desired * self._t, 0.0)

        def check(accel: np.ndarray) -> bool:
            return plan_passes_per_step(accel, v0, nb, p, c)

        if not self.step_zero_possible(v0, nb):  # nothing can pass: skip the solver
            return Plan(np.full(n, -p.brake_normal), False, "none")
        x = self._solve(v0, desired, nb, z_box, v_ref)
        if x is not None:
            if check(x):
                return Plan(x, True, "qp")
            _, v = rollout(v0, x, p.control_period)
            z = v[:n] + p.response_time * x
            half = 0.5  # [m/s] re-centred secant box half-width
            box = (np.maximum(z - half, c.speed_backoff), np.maximum(z + half, c.speed_backoff))
            x2 = self._solve(v0, desired, nb, box, v)
            if x2 is not None and check(x2):
                return Plan(x2, True, "qp-refined")
        for source, accel in (("desired", np.full(n, desired)), ("braking", np.full(n, -p.brake_normal))):
            if check(accel):
                return Plan(accel, True, source)
        return Plan(np.full(n, -p.brake_normal), False, "none")

    def refused_planner(self) -> RefusedPlanner:
        """A :data:`cavshield.shield.mapping.LaneChangePlannerFn` for ``map_actions`` / ``map_scene``."""
        return RefusedPlanner(self)


def _row_speed_lo(rows: Any, i: int) -> float | None:
    """The low end of ego ``i``'s speed box (``_Rows.speed_lo``), None without own-speed error."""
    if getattr(rows, "speed_lo", None) is None:
        return None
    return float(np.asarray(rows.speed_lo, dtype=np.float64).reshape(-1)[i])


def _row_shielded(rows: Any, i: int) -> np.ndarray:
    """bool ``(2,)``: ego ``i``'s left / right followers are shielded CAVs (``_Rows.follower_shielded``)."""
    if getattr(rows, "follower_shielded", None) is None:
        return np.zeros(2, dtype=bool)
    return np.asarray(rows.follower_shielded, dtype=bool).reshape(-1, 2)[i]


def row_key(rows: Any, i: int, action: int) -> bytes:
    """Key of ego ``i`` (flat index) of worst-case rows ``rows`` for ``action``: speed (and its low end),
    desired acceleration, every role's gap and speeds, which followers are shielded (the plan and its
    acceptance are a function of them)."""
    speed_lo = _row_speed_lo(rows, i)
    parts = [
        np.asarray(rows.speed, dtype=np.float64).reshape(-1)[i : i + 1],
        np.array([np.nan if speed_lo is None else speed_lo]),
        np.asarray(rows.desired, dtype=np.float64).reshape(-1)[i : i + 1],
        np.asarray(rows.gap, dtype=np.float64).reshape(-1, 5)[i],
        np.asarray(rows.leader_speed, dtype=np.float64).reshape(-1, 5)[i],
        np.asarray(rows.follower_speed, dtype=np.float64).reshape(-1, 5)[i],
        _row_shielded(rows, i).astype(np.float64),
        np.array([float(action)]),
    ]
    return np.concatenate(parts).tobytes()


def row_neighbours(rows: Any, i: int, action: int) -> Neighbours:
    """The :class:`Neighbours` of ego ``i`` (flat index) of worst-case rows for ``action`` (CL = 1, CR = 2)."""
    gap = np.asarray(rows.gap, dtype=np.float64).reshape(-1, 5)[i]
    v_lo = np.asarray(rows.leader_speed, dtype=np.float64).reshape(-1, 5)[i]
    v_hi = np.asarray(rows.follower_speed, dtype=np.float64).reshape(-1, 5)[i]
    lead, follow = (1, 3) if action == 1 else (2, 4)
    return Neighbours(
        float(gap[0]),
        float(v_lo[0]),
        float(gap[lead]),
        float(v_lo[lead]),
        float(gap[follow]),
        float(v_hi[follow]),
        follower_shielded=bool(_row_shielded(rows, i)[follow - 3]),
        ego_speed_lo=_row_speed_lo(rows, i),
    )


class RefusedPlanner:
    """Callable ``(indices, rows, action) -> accepted`` over a :class:`LaneChangePlanner`; the accepted
    plans of the latest decisions are kept in ``plans`` (key: :func:`row_key`) until :meth:`clear`.
    With declared leader bounds b_l < b_other the plan still assumes b_other beyond the prediction
    (conservative)."""

    def __init__(self, planner: LaneChangePlanner) -> None:
        self.planner = planner
        self.plans: dict[bytes, np.ndarray] = {}
        self.calls = 0
        """Refused proposals planned (diagnostics)."""
        self.accepted = 0
        """Plans accepted (diagnostics)."""
        self.calls_cut_in_ok = 0
        """Refused proposals that pass rule 2 at the start (the RSS cut-in rule, or rule 2' for a shielded
        follower: :func:`cavshield.shield.lane_change.follower_rule_holds`); no plan can help the others."""
        self.accepted_cut_in_ok = 0
        """Plans accepted among those."""

    def clear(self) -> None:
        """Forget the stored plans (call once per control step)."""
        self.plans.clear()

    def __call__(self, indices: np.ndarray, rows: Any, action: int) -> np.ndarray:
        speed = np.asarray(rows.speed, dtype=np.float64).reshape(-1)
        desired = np.asarray(rows.desired, dtype=np.float64).reshape(-1)
        out = np.zeros(len(indices), dtype=bool)
        for j, i in enumerate(indices):  # one QP per refused proposal, a small subset of the egos
            key = row_key(rows, int(i), action)
            if key in self.plans:
                out[j] = True
                continue
            self.calls += 1
            nb = row_neighbours(rows, int(i), action)
            v_lo = speed[i] if nb.ego_speed_lo is None else nb.ego_speed_lo
            cut_in_ok = np.isposinf(nb.follower_gap) or bool(
                follower_rule_holds(
                    nb.follower_gap,
                    v_lo,
                    nb.follower_speed,
                    nb.follower_shielded,
                    self.planner.params,
                    margin=self.planner.params.numeric_margin,
                )
            )
            self.calls_cut_in_ok += int(cut_in_ok)
            plan = self.planner.plan(float(speed[i]), float(desired[i]), nb)
            if plan.accepted:
                self.plans[key] = plan.accel
                self.accepted += 1
                self.accepted_cut_in_ok += int(cut_in_ok)
                out[j] = True
        return out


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
