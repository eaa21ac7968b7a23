"""The lane-change problem that the MPC's solvers state: model, settings, per-decision data, cost.

Model (N = round(T_lc / ε) steps of ε, decision variables ``a_k`` longitudinal and ``u_k`` lateral
acceleration, double integrators on both axes, lateral coordinate measured towards the target lane)::

    s_{k+1} = s_k + ε v_k + ε^2 a_k / 2      v_{k+1} = v_k + ε a_k
    d_{k+1} = d_k + ε w_k + ε^2 u_k / 2      w_{k+1} = w_k + ε u_k
    d_0 = w_0 = 0,  d_N = lane_width,  w_N = 0,  0 <= d_k <= lane_width,  |u_k| <= lateral_accel_max
    -b_normal <= a_k <= a_max,  v_k >= 0

Safety constraints, for k = 0..N-1 against both leaders (source and target lane: the ego occupies both
while the change lasts, :func:`cavshield.shield.reachability.lane_change_occupancy`), with the leader's reachable
lower bounds ``s_L(t) = g_0 + braking_travel(v_L, b_other, t)``, ``v_L(t) = max(0, v_L - b_other t)``:

* gap:    ``s_k <= s_L(t_k) - D_s - backoff``
* envelope (holding ``a_k`` for ρ, then braking at b_ego): with ``z_k = v_k + ρ a_k >= 0``,
  ``s_k + ρ (v_k + z_k) / 2 + z_k^2 / (2 b_ego) <= g_0 + v_L^2 / (2 b_other) - D_s - backoff``
  (the leader's worst-case stopping point ``s_L(t) + v_L(t)^2 / (2 b_other)`` is constant in t).

``z_k^2`` is replaced by its secant over a box ``[lo_k, hi_k] ∋ z_k`` (``z^2 <= (lo + hi) z - lo hi``
there), an *upper* bound, so every feasible point of the QP satisfies the nonlinear constraint. The
first solve uses the box of all normal-range profiles; a second solve re-centres a box of half-width
``refine_halfwidth`` on the first solution (sequential convexification; each step sound on its own).
The terminal state must lie in the target lane's safe set (the invariant, with the same secant). Cost:
``Σ w_track (a_k - a_desired)^2 + w_jerk (a_k - a_{k-1})^2 + w_lateral u_k^2``.

The target-lane *follower* enters through the RSS cut-in rule at the start (:mod:`cavshield.shield.lane_change`),
not through the plan: under RSS it is the follower's duty to respond.

Three statements of this problem exist: the condensed QP that OSQP solves and the nonlinear form that
ipopt solves (:class:`cavshield.shield.mpc.LaneChangeMPC`), and the uncondensed cvxpy reference
(:class:`cavshield.shield.mpc_reference.CvxpyLaneChangeQP`). This module holds what they share: the settings
(:class:`MPCConfig`), the state-dependent data of one solve (:class:`LaneChangeQPData`), the plan
(:class:`LaneChangePlan`), the horizon, the cost, the exact roll-out and the condensed prediction
matrices. numpy only at import (casadi inside :func:`condensed_matrices`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cavshield.shield.params import ShieldParams


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """Lane-change MPC settings."""

    lane_width: float = 4.0  # [m]
    """Lateral distance between the source and target lane centres."""
    lateral_accel_max: float = 6.0  # [m/s^2]
    """Bound on the lateral acceleration; rest-to-rest over 4 m in 2 s needs at least 4 m/s^2."""
    weight_track: float = 1.0  # [1/(m/s^2)^2]
    """Weight of tracking the controller's desired acceleration."""
    weight_jerk: float = 0.5  # [1/(m/s^2)^2]
    """Weight of changes of the longitudinal acceleration between steps."""
    weight_lateral: float = 0.1  # [1/(m/s^2)^2]
    """Weight of the lateral acceleration."""
    backoff: float = 0.05  # [m]
    """Tightening of the position constraints, so OSQP's tolerance never breaks the exact re-check."""
    speed_backoff: float = 1e-3  # [m/s]
    """Tightening of the speed constraints (v_k >= backoff, z_k >= backoff)."""
    refine_halfwidth: float = 0.5  # [m/s]
    """Half-width of the secant box around the first solution in the second solve (0: one solve only)."""
    eps: float = 1e-5
    """OSQP absolute and relative tolerance."""
    max_iter: int = 4000
    """OSQP iteration limit."""
    solver: str = "osqp"
    """``"osqp"``: the QP form (secant-linearised, OSQP); ``"ipopt"``: the nonlinear form (exact quadratic
    envelope constraints) solved by casadi + ipopt (slower, ~10 ms; no second solve needed)."""

    def __post_init__(self) -> None:
        for name in ("lane_width", "lateral_accel_max", "eps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MPCConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("weight_track", "weight_jerk", "weight_lateral", "backoff", "speed_backoff", "refine_halfwidth"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"MPCConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.solver not in ("osqp", "ipopt"):
            raise ValueError(f"MPCConfig.solver must be 'osqp' or 'ipopt', got {self.solver!r}")
        if self.max_iter < 1:
            raise ValueError(f"MPCConfig.max_iter must be >= 1, got {self.max_iter!r}")


@dataclasses.dataclass(frozen=True)
class LaneChangePlan:
    """A planned lane change (N steps).

    Fields:
        accel: ``(N,)`` longitudinal accelerations. [m/s^2]
        lateral_accel: ``(N,)`` lateral accelerations. [m/s^2]
        position: ``(N + 1,)`` longitudinal positions relative to the start. [m]
        speed: ``(N + 1,)`` longitudinal speeds. [m/s]
        lateral: ``(N + 1,)`` lateral offsets towards the target lane. [m]
        solved: the QP solver reported success.
        accepted: the per-step check (:func:`plan_is_safe`) accepted the plan.
        source: ``"qp"`` (first QP solve), ``"qp-refined"`` (second solve with re-centred secant boxes),
            ``"ipopt"`` (the nonlinear form) or
            ``"braking"`` (no QP plan passed: the rule-1 certificate, braking at ``-b_normal`` throughout,
            with the minimum-effort rest-to-rest lateral profile).
    """

    accel: np.ndarray
    lateral_accel: np.ndarray
    position: np.ndarray
    speed: np.ndarray
    lateral: np.ndarray
    solved: bool
    accepted: bool
    source: str


@dataclasses.dataclass(frozen=True)
class LaneChangeQPData:
    """The state-dependent data of one lane-change QP (everything else is fixed per :class:`LaneChangeMPC`).

    Fields:
        speed: ego speed v_0 >= 0. [m/s]
        desired_accel: the controller's acceleration clipped to ``[-b_normal, a_max]`` (tracked by the cost). [m/s^2]
        gap_bound: ``(N,)`` the bound on ``s_k``: ``min over leaders s_L(t_k) - D_s - backoff``; +inf: no leader. [m]
        stop_bound: the bound of the envelope constraint, ``min over leaders g_0 + v_L^2/(2 b_other) - D_s -
            backoff``; +inf: no leader. [m]
        terminal_bound: the same for the target-lane leader alone (terminal safe set); +inf: none. [m]
        z_lo, z_hi: ``(N,)`` secant box of ``z_k = v_k + ρ a_k``. [m/s]
        vn_lo, vn_hi: secant box of the terminal speed ``v_N``. [m/s]
    """

    speed: float
    desired_accel: float
    gap_bound: np.ndarray
    stop_bound: float
    terminal_bound: float
    z_lo: np.ndarray
    z_hi: np.ndarray
    vn_lo: float
    vn_hi: float


def lane_change_steps(params: ShieldParams) -> int:
    """N = T_lc / ε, the MPC horizon in control periods; ``ValueError`` unless T_lc is a whole number of periods."""
    n = int(round(params.lane_change_duration / params.control_period))
    if n < 1 or abs(n * params.control_period - params.lane_change_duration) > 1e-9:
        raise ValueError(
            "LaneChangeMPC needs lane_change_duration to be a whole number of control "
            f"periods, got {params.lane_change_duration} / {params.control_period}"
        )
    return n


def lane_change_cost(accel: np.ndarray, lateral_accel: np.ndarray, desired_accel: float, config: MPCConfig) -> float:
    """The MPC's cost ``Σ w_track (a_k - a_des)^2 + w_jerk (a_k - a_{k-1})^2 + w_lateral u_k^2`` with
    ``a_{-1} = a_des`` (``desired_accel``, already clipped to the normal range). [(m/s^2)^2 weighted]"""
    accel = np.asarray(accel, dtype=np.float64)
    jerk = np.diff(np.concatenate([[desired_accel], accel]))
    return float(
        config.weight_track * np.sum((accel - desired_accel) ** 2)
        + config.weight_jerk * np.sum(jerk**2)
        + config.weight_lateral * np.sum(np.asarray(lateral_accel) ** 2)
    )


def rollout(speed: float, accel: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact double integrator with the speed clamped at 0: positions and speeds ``(N + 1,)`` [m, m/s]."""
    n = len(accel)
    s = np.zeros(n + 1)
    v = np.zeros(n + 1)
    v[0] = speed
    for k in range(n):
        v_end = v[k] + accel[k] * dt
        if v_end >= 0:
            s[k + 1] = s[k] + dt * (v[k] + v_end) / 2
            v[k + 1] = v_end
        else:
            s[k + 1] = s[k] + v[k] * v[k] / (2 * -accel[k])
            v[k + 1] = 0.0
    return s, v


def condensed_matrices(n: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """casadi roll-out of the double integrator: ``s = S0 * v0 + Su @ a``, ``v = V0 * v0 + Vu @ a``.

    Returns ``(S0, Su, V0, Vu)`` with ``S0, V0`` of shape ``(N + 1,)`` and ``Su, Vu`` of ``(N + 1, N)``.
    """
    import casadi as ca

    x = ca.SX.sym("x", 2)  # (position, speed)
    u = ca.SX.sym("u")
    step = ca.Function("step", [x, u], [ca.vertcat(x[0] + dt * x[1] + dt * dt * u / 2, x[1] + dt * u)])
    v0 = ca.SX.sym("v0")
    us = ca.SX.sym("a", n)
    state = ca.vertcat(0, v0)
    positions, speeds = [state[0]], [state[1]]
    for k in range(n):
        state = step(state, us[k])
        positions.append(state[0])
        speeds.append(state[1])
    pos, vel = ca.vertcat(*positions), ca.vertcat(*speeds)
    jac = ca.Function(
        "condensed", [v0, us], [ca.jacobian(pos, v0), ca.jacobian(pos, us), ca.jacobian(vel, v0), ca.jacobian(vel, us)]
    )
    s0, su, vv0, vu = (np.asarray(m, dtype=np.float64) for m in jac(0.0, np.zeros(n)))
    return s0.ravel(), su, vv0.ravel(), vu
