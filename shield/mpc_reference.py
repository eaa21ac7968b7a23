"""The lane-change QP stated once in cvxpy: the readable reference of the OSQP path.

:class:`CvxpyLaneChangeQP` states the QP of :class:`cavshield.shield.mpc.LaneChangeMPC` (model in
:mod:`cavshield.shield.mpc_problem`) uncondensed, with the state-dependent data as ``cp.Parameter`` (DPP: built
once, re-solved per decision). Tests check that it and the OSQP path agree on feasibility and on the optimal
plan and cost, and ``python -m cavshield.shield.bench`` times both. cvxpy is imported inside
:class:`CvxpyLaneChangeQP` only (``cvxpy`` is part of the ``[mpc]`` extra), never by ``import cavshield.shield``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cavshield.shield.mpc_problem import LaneChangeQPData, MPCConfig, lane_change_steps
from cavshield.shield.params import ShieldParams


class CvxpyLaneChangeQP:
    """The lane-change QP of :class:`LaneChangeMPC` stated once in cvxpy: the readable reference.

    The same problem as the OSQP path (:mod:`cavshield.shield.mpc_problem`), written in the uncondensed form: the states are
    variables tied by the dynamics, so each constraint reads as in the model::

        minimise   Σ w_track (a_k - a_des)^2 + w_jerk (a_k - a_{k-1})^2 + w_lateral u_k^2      (a_{-1} = a_des)
        subject to s_0 = 0, v_0 = v0, s_{k+1} = s_k + ε v_k + ε^2 a_k / 2, v_{k+1} = v_k + ε a_k
                   d_0 = w_0 = 0, d_{k+1} = d_k + ε w_k + ε^2 u_k / 2, w_{k+1} = w_k + ε u_k
                   -b_normal <= a_k <= a_max, |u_k| <= lateral_accel_max, 0 <= d_k <= lane_width,
                   d_N = lane_width, w_N = 0, v_k >= speed_backoff (k >= 1), vn_lo' <= v_N <= vn_hi
                   z_k = v_k + ρ a_k in [z_lo_k, z_hi_k]
                   s_k <= gap_bound_k                                                  (gap)
                   s_k + ρ (v_k + z_k) / 2 + ((z_lo + z_hi)_k z_k - (z_lo z_hi)_k) / (2 b_ego) <= stop_bound
                   s_N + ((vn_lo + vn_hi) v_N - vn_lo vn_hi) / (2 b_ego) <= terminal_bound

    with ``vn_lo' = max(speed_backoff, vn_lo)``. Every state-dependent number is a ``cp.Parameter``; the
    problem is built once and re-solved per decision with new values. It is DPP (disciplined parametrised
    programming): the secant terms multiply a parameter with a parameter-free expression, and the
    secant sums and products are parameters of their own (set from :class:`LaneChangeQPData`), so cvxpy
    canonicalises once and each solve only maps the new parameter values. Where a leader is absent
    (bound +inf) the parameter gets a finite bound that the other constraints already imply
    (:meth:`implied_bounds`): parameters must be finite, and Clarabel drops rows with bounds >= 1e20 in its
    presolve, after which cvxpy's cached solver mis-maps updated data when a bound switches between
    finite and infinite from one solve to the next. cvxpy is imported here only (``cvxpy`` is part of the
    ``[mpc]`` extra), never by ``import cavshield.shield``.

    Args:
        params: shield parameters (ε, ρ, b_ego, b_normal, a_max, T_lc).
        config: the MPC settings (weights, lane width, lateral bound, speed backoff).
        solver: the cvxpy solver name (default Clarabel, an interior-point method independent of OSQP).
    """

    def __init__(
        self,
        params: ShieldParams,
        config: MPCConfig = MPCConfig(),
        solver: str = "CLARABEL",
        solver_options: dict[str, Any] | None = None,
    ) -> None:
        import cvxpy as cp

        self.params, self.config, self.solver = params, config, solver
        self.solver_options = dict(solver_options or {})
        n = self.n = lane_change_steps(params)
        dt, rho, b_e = params.control_period, params.response_time, params.brake_ego
        a, u = cp.Variable(n, name="accel"), cp.Variable(n, name="lateral_accel")
        s, v = cp.Variable(n + 1, name="position"), cp.Variable(n + 1, name="speed")
        d, w = cp.Variable(n + 1, name="lateral"), cp.Variable(n + 1, name="lateral_speed")
        self.speed = cp.Parameter(name="v0", nonneg=True)
        self.desired_accel = cp.Parameter(name="a_des")
        self.gap_bound = cp.Parameter(n, name="gap_bound")
        self.stop_bound = cp.Parameter(name="stop_bound")
        self.terminal_bound = cp.Parameter(name="terminal_bound")
        self.z_lo, self.z_hi = cp.Parameter(n, name="z_lo"), cp.Parameter(n, name="z_hi")
        self.secant_sum, self.secant_product = cp.Parameter(n, name="z_lo+z_hi"), cp.Parameter(n, name="z_lo*z_hi")
        self.vn_lo, self.vn_hi = cp.Parameter(name="vn_lo'"), cp.Parameter(name="vn_hi")
        self.terminal_secant_sum = cp.Parameter(name="vn_lo+vn_hi")
        self.terminal_secant_product = cp.Parameter(name="vn_lo*vn_hi")
        z = v[:n] + rho * a
        jerk = cp.hstack([a[0] - self.desired_accel, a[1:] - a[:-1]])
        cost = (
            config.weight_track * cp.sum_squares(a - self.desired_accel)
            + config.weight_jerk * cp.sum_squares(jerk)
            + config.weight_lateral * cp.sum_squares(u)
        )
        constraints = [
            s[0] == 0,
            v[0] == self.speed,
            s[1:] == s[:-1] + dt * v[:-1] + dt * dt / 2 * a,
            v[1:] == v[:-1] + dt * a,
            d[0] == 0,
            w[0] == 0,
            d[1:] == d[:-1] + dt * w[:-1] + dt * dt / 2 * u,
            w[1:] == w[:-1] + dt * u,
            a >= -params.brake_normal,
            a <= params.accel_max,
            cp.abs(u) <= config.lateral_accel_max,
            d >= 0,
            d <= config.lane_width,
            d[n] == config.lane_width,
            w[n] == 0,
            v[1:] >= config.speed_backoff,
            v[n] >= self.vn_lo,
            v[n] <= self.vn_hi,
            z >= self.z_lo,
            z <= self.z_hi,
            s[:n] <= self.gap_bound,
            s[:n] + rho * (v[:n] + z) / 2 + (cp.multiply(self.secant_sum, z) - self.secant_product) / (2 * b_e)
            <= self.stop_bound,
            s[n] + (self.terminal_secant_sum * v[n] - self.terminal_secant_product) / (2 * b_e) <= self.terminal_bound,
        ]
        self.problem = cp.Problem(cp.Minimize(cost), constraints)
        self._accel, self._lateral_accel = a, u
        self._optimal = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)

    def implied_bounds(self, data: LaneChangeQPData) -> tuple[float, float, float]:
        """Upper bounds [m] of the gap, envelope and terminal left-hand sides implied by the other constraints.

        With ``a_k <= a_max``: ``s_k <= s_max = v0 T + a_max T^2 / 2`` and ``v_k <= v_max = v0 + a_max T``
        (T = N ε); with ``z_k <= max z_hi`` and the secant ``(lo + hi) z - lo hi <= hi^2`` on ``z <= hi``
        (increasing in z), the envelope side is at most ``s_max + ρ (v_max + max z_hi) / 2 + (max z_hi)^2 /
        (2 b_ego)``, the terminal side at most ``s_max + vn_hi^2 / (2 b_ego)``; 1 m is added to each.
        """
        p, horizon = self.params, self.n * self.params.control_period
        s_max = data.speed * horizon + p.accel_max * horizon * horizon / 2
        v_max = data.speed + p.accel_max * horizon
        z_max = float(np.max(data.z_hi))
        envelope = s_max + p.response_time * (v_max + z_max) / 2 + z_max * z_max / (2 * p.brake_ego)
        terminal = s_max + data.vn_hi * data.vn_hi / (2 * p.brake_ego)
        return s_max + 1.0, envelope + 1.0, terminal + 1.0

    def set_data(self, data: LaneChangeQPData) -> None:
        """Load ``data`` into the parameters (the secant sums and products are computed here)."""
        position, envelope, terminal = self.implied_bounds(data)
        self.speed.value = data.speed
        self.desired_accel.value = data.desired_accel
        self.gap_bound.value = np.minimum(data.gap_bound, position)
        self.stop_bound.value = min(data.stop_bound, envelope)
        self.terminal_bound.value = min(data.terminal_bound, terminal)
        self.z_lo.value, self.z_hi.value = data.z_lo, data.z_hi
        self.secant_sum.value, self.secant_product.value = data.z_lo + data.z_hi, data.z_lo * data.z_hi
        self.vn_lo.value, self.vn_hi.value = max(self.config.speed_backoff, data.vn_lo), data.vn_hi
        self.terminal_secant_sum.value = data.vn_lo + data.vn_hi
        self.terminal_secant_product.value = data.vn_lo * data.vn_hi

    def solve(self, data: LaneChangeQPData) -> np.ndarray | None:
        """Solve for ``data``: ``x = [a_0..a_{N-1}, u_0..u_{N-1}]`` ([m/s^2]) like :meth:`LaneChangeMPC.solve_qp`,
        or ``None`` when the solver reports the problem infeasible (or fails)."""
        from cvxpy.error import SolverError

        self.set_data(data)
        try:
            self.problem.solve(solver=self.solver, **self.solver_options)
        except SolverError:  # the solver itself failed (not an infeasibility certificate)
            return None
        if self.problem.status not in self._optimal:
            return None
        x = np.concatenate([self._accel.value, self._lateral_accel.value])
        return x if np.all(np.isfinite(x)) else None

    @property
    def objective(self) -> float:
        """The optimal cost of the latest solve (:func:`lane_change_cost` of its solution)."""
        return float(self.problem.value)
