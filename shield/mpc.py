"""Lane-change MPC: a QP (OSQP) whose matrices casadi builds, and the per-step check that accepts a plan.

The MPC is a *proposal*: :meth:`LaneChangeMPC.verify` accepts a lane change only after
:func:`plan_is_safe` re-checks every planned step against the leaders' reachable boxes with the float
predicate plus ``numeric_margin`` (and tests re-check accepted plans in exact rational arithmetic).

The problem (double-integrator model, the gap and envelope constraints against both leaders, the secant
bound of ``z_k^2``, the terminal safe set and the cost) is written out in :mod:`cavshield.shield.mpc_problem`,
with the settings :class:`~cavshield.shield.mpc_problem.MPCConfig` and the per-decision data
:class:`~cavshield.shield.mpc_problem.LaneChangeQPData`. The first solve uses the secant box of all
normal-range profiles; a second solve re-centres a box of half-width ``refine_halfwidth`` on the first
solution (sequential convexification; each step sound on its own).

``MPCConfig(solver="ipopt")`` selects the nonlinear form instead: the same problem with the exact
``z_k^2`` term, built with casadi and solved by ipopt (slower; same acceptance check).

casadi builds the condensed prediction matrices once per (N, ε) symbolically
(:func:`~cavshield.shield.mpc_problem.condensed_matrices`: the dynamics are written once as a casadi function
and rolled out; the QP matrices are its Jacobians). OSQP is set up once per :class:`LaneChangeMPC`; each
call only updates vectors and the secant coefficients (``Ax``) and warm starts
(:meth:`LaneChangeMPC.solve_qp` on a :class:`~cavshield.shield.mpc_problem.LaneChangeQPData`).

:class:`cavshield.shield.mpc_reference.CvxpyLaneChangeQP` states the same QP once in cvxpy as the readable
reference. casadi, OSQP and cvxpy are imported inside functions only, never by ``import cavshield.shield``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from cavshield.shield.mpc_problem import (
    LaneChangePlan,
    LaneChangeQPData,
    MPCConfig,
    condensed_matrices,
    lane_change_steps,
    rollout,
)
from cavshield.shield.params import ShieldParams
from cavshield.shield.reachability import Box, braking_travel, lane_change_occupancy
from cavshield.shield.safe_distance import invariant_holds, is_safe_distance

#: Stand-in for "no bound" in the solvers' bound vectors (OSQP treats |bound| >= 1e20 as infinite).
_NO_BOUND = 1e20


#: The nonlinear form built by casadi: ``(nlpsol solver, lbg, ubg, lbx, ubx)``.
_NonlinearForm = tuple[Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _finite(bound: Any) -> Any:
    """``bound`` capped at :data:`_NO_BOUND` (+inf, no constraint, becomes the solvers' "infinite" bound)."""
    return np.minimum(bound, _NO_BOUND)


def plan_is_safe(
    position: Any,
    speed: Any,
    accel: Any,
    leader_gaps: list[Box],
    leader_speeds: list[Box],
    target_gap: Box,
    target_speed: Box,
    params: ShieldParams,
    ops: Any = None,
    margin: Any = None,
) -> bool:
    """The per-step predicate on a plan: every step's acceleration is admissible w.r.t. every leader.

    For every step k (time ``t_k = k ε``) and every leader box ``(g, v)`` (source and target lane), with the
    reachable lower bounds ``g_L = g.lo + braking_travel(v.lo, b_other, t_k) - position[k]`` and
    ``v_L = max(0, v.lo - b_other t_k)``: ``-b_normal <= accel[k] <= a_max`` and
    ``is_safe_distance(g_L, speed[k], v_L, accel[k], ρ, margin)``; at the end, the invariant w.r.t. the
    target leader. ``ops`` / ``margin`` default to numpy / ``numeric_margin``; pass ``ops.EXACT`` and
    ``Fraction`` inputs for the exact re-check (then the reachable bounds are computed exactly too).
    """
    from cavshield.shield import ops as ops_module

    exact = ops is ops_module.EXACT
    ops = ops_module.NUMPY if ops is None else ops
    margin = params.numeric_margin if margin is None else margin
    n = len(accel)
    b_o, dt = params.brake_other, params.control_period
    if not exact:
        accel = np.asarray(accel, dtype=np.float64)
        position = np.asarray(position, dtype=np.float64)
        speed = np.asarray(speed, dtype=np.float64)
        if not (
            np.all(np.isfinite(accel)) and np.all(accel >= -params.brake_normal) and np.all(accel <= params.accel_max)
        ):
            return False
        t = np.arange(n) * dt
        # Lanes occupied at each step: source and target while the change lasts (leader_gaps[0] is the
        # source lane's leader, the others are target-lane leaders).
        in_source, in_target = lane_change_occupancy(0.0, params.lane_change_duration, t)
        for which, (gap, vel) in enumerate(zip(leader_gaps, leader_speeds)):
            g0, v0 = float(gap.lo), float(vel.lo)
            if np.isposinf(g0):  # no leader in that lane
                continue
            if not (np.isfinite(g0) and np.isfinite(v0) and v0 >= 0):
                return False  # never certify on non-finite or negative information
            g_l = g0 + braking_travel(v0, b_o, t) - position[:n]
            v_l = np.maximum(v0 - b_o * t, 0.0)
            safe = is_safe_distance(g_l, speed[:n], v_l, accel, params.response_time, params, ops, margin)
            if not np.all(safe | ~(in_source if which == 0 else in_target)):
                return False
        g0, v0 = float(target_gap.lo), float(target_speed.lo)
        if np.isposinf(g0):
            return True
        if not (np.isfinite(g0) and np.isfinite(v0) and v0 >= 0):
            return False
        g_l = g0 + float(braking_travel(v0, b_o, n * dt)) - position[n]
        return bool(invariant_holds(g_l, speed[n], max(v0 - b_o * n * dt, 0.0), params, ops, margin))

    # Exact rational re-check (Fractions in, Fractions throughout).
    def lower_bounds(gap: Box, vel: Box, t: Any) -> tuple[Any, Any]:
        g0, v0 = gap.lo, vel.lo
        travel = v0 * t - b_o * t * t / 2 if t < v0 / b_o else v0 * v0 / (2 * b_o)
        return g0 + travel, max(v0 - b_o * t, 0 * v0)

    for k in range(n):
        a = accel[k]
        if not (-params.brake_normal <= a <= params.accel_max):
            return False
        t_k = k * dt
        for gap, vel in zip(leader_gaps, leader_speeds):
            if gap.lo is None:  # absent leader (exact callers pass None)
                continue
            g_l, v_l = lower_bounds(gap, vel, t_k)
            if not is_safe_distance(
                g_l - position[k], speed[k], v_l, a, params.response_time + 0 * a, params, ops, margin
            ):
                return False
    if target_gap.lo is None:
        return True
    g_l, v_l = lower_bounds(target_gap, target_speed, n * dt)
    return bool(invariant_holds(g_l - position[n], speed[n], v_l, params, ops, margin))


class LaneChangeMPC:
    """Lane-change planner and verifier (QP via OSQP; matrices from casadi). Not thread-safe.

    >>> from cavshield.shield.params import ShieldParams
    >>> mpc = LaneChangeMPC(ShieldParams())
    >>> plan = mpc.plan(20.0, 0.0, Box.point(80.0), Box.point(20.0), Box.point(80.0), Box.point(20.0))
    >>> plan.accepted
    True
    """

    def __init__(self, params: ShieldParams, config: MPCConfig = MPCConfig()) -> None:
        import osqp
        from scipy import sparse

        self.params = params
        self.config = config
        n = lane_change_steps(params)
        self.n = n
        dt = params.control_period
        rho = params.response_time
        self._s0, self._su, self._v0, self._vu = condensed_matrices(n, dt)
        # Lateral: same double integrator, d0 = w0 = 0 (no free term).
        _, self._du, _, self._wu = self._s0, self._su, self._v0, self._vu
        nv = 2 * n  # [a_0..a_{n-1}, u_0..u_{n-1}]
        ia, iu = slice(0, n), slice(n, 2 * n)
        # Cost: w_t |a - a_des|^2 + w_j |D a|^2 + w_l |u|^2 (D: first differences, a_{-1} := a_des).
        diff = np.eye(n) - np.eye(n, k=-1)
        p_mat = np.zeros((nv, nv))
        p_mat[ia, ia] = config.weight_track * np.eye(n) + config.weight_jerk * diff.T @ diff
        p_mat[iu, iu] = config.weight_lateral * np.eye(n)
        self._p = sparse.csc_matrix(2 * p_mat)
        self._diff = diff
        # z_k = v_k + rho a_k = v0 * V0[k] + (Vu[k] + rho e_k) @ a
        self._zu = self._vu[:n] + rho * np.eye(n)
        rows = []
        rows.append(np.hstack([np.eye(n), np.zeros((n, n))]))  # a bounds
        rows.append(np.hstack([np.zeros((n, n)), np.eye(n)]))  # u bounds
        rows.append(np.hstack([self._vu[1:], np.zeros((n, n))]))  # v_k >= 0, k = 1..n
        rows.append(np.hstack([self._zu, np.zeros((n, n))]))  # z_k in secant box
        rows.append(np.hstack([self._su[:n], np.zeros((n, n))]))  # gap, k = 0..n-1
        rows.append(np.hstack([self._su[:n], np.zeros((n, n))]))  # envelope (placeholder)
        rows.append(np.hstack([self._su[n:], np.zeros((1, n))]))  # terminal (placeholder)
        rows.append(np.hstack([np.zeros((n + 1, n)), self._du]))  # 0 <= d_k <= width
        rows.append(np.hstack([np.zeros((1, n)), self._wu[n:]]))  # w_N = 0
        self._a_template = np.vstack(rows)
        self._row = {}
        start = 0
        for name, count in (
            ("a", n),
            ("u", n),
            ("v", n),
            ("z", n),
            ("gap", n),
            ("env", n),
            ("term", 1),
            ("d", n + 1),
            ("w", 1),
        ):
            self._row[name] = slice(start, start + count)
            start += count
        self._m = start
        # Sparsity pattern: the template plus every entry the secant coefficients can touch.
        pattern = self._a_template != 0
        pattern[self._row["env"], ia] |= (np.abs(self._su[:n]) + np.abs(self._zu) + np.abs(self._vu[:n])) > 0
        pattern[self._row["term"], ia] |= (np.abs(self._su[n:]) + np.abs(self._vu[n:])) > 0
        self._pattern = pattern
        self._pattern_t = pattern.T
        a_dense = self._a_matrix(np.ones(n), 1.0)
        self._osqp = osqp.OSQP()
        self._osqp.setup(
            self._p,
            np.zeros(nv),
            self._csc(a_dense, sparse),
            -np.ones(self._m),
            np.ones(self._m),
            verbose=False,
            eps_abs=config.eps,
            eps_rel=config.eps,
            max_iter=config.max_iter,
            polishing=True,
            warm_starting=True,
        )
        self._last_x: np.ndarray | None = None
        self._nlp: _NonlinearForm | None = self._build_ipopt() if config.solver == "ipopt" else None
        # Bang-bang rest-to-rest lateral profile (4 w / T^2 then -4 w / T^2) for the braking fallback.
        half = n // 2
        lateral_level = 4 * config.lane_width / (n * dt) ** 2
        self._fallback_lateral = np.where(np.arange(n) < half, lateral_level, -lateral_level)
        if n % 2:
            self._fallback_lateral[half] = 0.0

    # --- QP pieces ----------------------------------------------------------------------------------
    def _csc(self, dense: np.ndarray, sparse: Any) -> Any:
        rows, cols = np.nonzero(self._pattern)
        mat = sparse.csc_matrix((dense[rows, cols], (rows, cols)), shape=dense.shape)
        mat.sort_indices()
        if mat.nnz != int(self._pattern.sum()):  # explicit zeros must stay in the pattern
            mat = sparse.csc_matrix((dense[rows, cols] + 0.0, (rows, cols)), shape=dense.shape)
        return mat

    def _a_values(self, dense: np.ndarray) -> np.ndarray:
        """CSC data vector (column-major over the fixed pattern)."""
        return dense.T[self._pattern_t]

    def _a_matrix(self, secant_sum: np.ndarray, terminal_secant_sum: float) -> np.ndarray:
        """Constraint matrix for secant coefficients ``lo + hi`` of z_k and of v_N."""
        n, rho, b_e = self.n, self.params.response_time, self.params.brake_ego
        dense = self._a_template.copy()
        ia = slice(0, n)
        # s_k + rho (v_k + z_k)/2 + (lo+hi) z_k / (2 b_e)
        dense[self._row["env"], ia] = (
            self._su[:n] + rho * (self._vu[:n] + self._zu) / 2 + (secant_sum / (2 * b_e))[:, None] * self._zu
        )
        dense[self._row["term"], ia] = self._su[n:] + (terminal_secant_sum / (2 * b_e)) * self._vu[n:]
        return dense

    def _qp_data(
        self, v0: float, desired: float, leaders: list[tuple[float, float]], target: tuple[float, float]
    ) -> LaneChangeQPData:
        """The first solve's data: bounds from the leaders' ``(gap.lo, speed.lo)``, secant boxes over every
        normal-range profile (``z_k`` between braking at -b_normal and accelerating at a_max from v_0)."""
        p, c, n = self.params, self.config, self.n
        b_o = p.brake_other
        t = np.arange(n) * p.control_period
        gap_bound = np.full(n, np.inf)
        stop_bound = np.inf
        for g0, vl in leaders:
            if not np.isfinite(g0):
                continue
            gap_bound = np.minimum(gap_bound, g0 + braking_travel(vl, b_o, t) - p.min_headway - c.backoff)
            stop_bound = min(stop_bound, g0 + vl * vl / (2 * b_o) - p.min_headway - c.backoff)
        g0, vl = target
        terminal_bound = g0 + vl * vl / (2 * b_o) - p.min_headway - c.backoff if np.isfinite(g0) else np.inf
        horizon = t + p.response_time
        z_hi = v0 + p.accel_max * horizon
        z_lo = np.minimum(np.maximum(v0 - p.brake_normal * horizon, 0.0) + c.speed_backoff, z_hi)
        return LaneChangeQPData(
            speed=v0,
            desired_accel=float(np.clip(desired, -p.brake_normal, p.accel_max)),
            gap_bound=gap_bound,
            stop_bound=float(stop_bound),
            terminal_bound=float(terminal_bound),
            z_lo=z_lo,
            z_hi=z_hi,
            vn_lo=max(v0 - p.brake_normal * n * p.control_period, 0.0),
            vn_hi=v0 + p.accel_max * n * p.control_period,
        )

    def _bounds(self, data: LaneChangeQPData) -> tuple[np.ndarray, np.ndarray]:
        """OSQP's ``l <= A x <= u`` bound vectors for ``data`` (the free terms of v_0 moved to the bounds)."""
        p, c, n = self.params, self.config, self.n
        v0, z_lo, z_hi, vn_lo, vn_hi = data.speed, data.z_lo, data.z_hi, data.vn_lo, data.vn_hi
        rho, b_e = p.response_time, p.brake_ego
        lo = np.full(self._m, -_NO_BOUND)
        hi = np.full(self._m, _NO_BOUND)
        r = self._row
        lo[r["a"]], hi[r["a"]] = -p.brake_normal, p.accel_max
        lo[r["u"]], hi[r["u"]] = -c.lateral_accel_max, c.lateral_accel_max
        lo[r["v"]] = c.speed_backoff - v0 * self._v0[1:]
        # v_N inside the terminal secant box.
        lo[r["v"].stop - 1] = max(c.speed_backoff, vn_lo) - v0 * self._v0[n]
        hi[r["v"].stop - 1] = vn_hi - v0 * self._v0[n]
        lo[r["z"]] = z_lo - v0 * self._v0[:n]
        hi[r["z"]] = z_hi - v0 * self._v0[:n]
        hi[r["gap"]] = _finite(data.gap_bound) - v0 * self._s0[:n]
        # envelope: s_k + rho (v_k + z_k)/2 + ((lo+hi) z_k - lo hi)/(2 b_e) <= stop_bound
        const_env = (
            v0 * self._s0[:n]
            + rho * (v0 * self._v0[:n] + v0 * self._v0[:n]) / 2
            + (z_lo + z_hi) * v0 * self._v0[:n] / (2 * b_e)
            - z_lo * z_hi / (2 * b_e)
        )
        hi[r["env"]] = _finite(data.stop_bound) - const_env
        if np.isfinite(data.terminal_bound):
            const_term = v0 * self._s0[n] + ((vn_lo + vn_hi) * v0 * self._v0[n] - vn_lo * vn_hi) / (2 * b_e)
            hi[r["term"]] = data.terminal_bound - const_term
        lo[r["d"]], hi[r["d"]] = 0.0, c.lane_width
        lo[r["d"].stop - 1] = hi[r["d"].stop - 1] = c.lane_width  # d_N = width
        lo[r["w"]] = hi[r["w"]] = 0.0
        return lo, hi

    def qp_data(
        self, speed: float, desired_accel: float, source_gap: Box, source_speed: Box, target_gap: Box, target_speed: Box
    ) -> LaneChangeQPData:
        """The data of the first QP solve of :meth:`plan` (same arguments, validated the same way)."""
        _check_plan_inputs(
            speed,
            desired_accel,
            source_gap=source_gap,
            source_speed=source_speed,
            target_gap=target_gap,
            target_speed=target_speed,
        )
        leaders = [(float(source_gap.lo), float(source_speed.lo)), (float(target_gap.lo), float(target_speed.lo))]
        return self._qp_data(float(speed), desired_accel, leaders, leaders[1])

    def solve_qp(self, data: LaneChangeQPData) -> np.ndarray | None:
        """Solve the QP for ``data`` with OSQP (warm-started from the previous solution).

        Returns:
            the optimal ``x = [a_0..a_{N-1}, u_0..u_{N-1}]`` ([m/s^2]), or ``None`` when the bounds are
            contradictory, OSQP reports anything but (inaccurately) solved, or the solution is not finite.
        """
        n = self.n
        q = np.zeros(2 * n)
        a_des = data.desired_accel
        # w_t (a - a_des)^2 -> linear term -2 w_t a_des; jerk w.r.t. a_{-1} = a_des: -2 w_j a_des on a_0.
        q[:n] = -2 * self.config.weight_track * a_des
        q[0] += -2 * self.config.weight_jerk * a_des
        lo, hi = self._bounds(data)
        if np.any(lo > hi):
            return None
        secants = self._a_matrix(data.z_lo + data.z_hi, data.vn_lo + data.vn_hi)
        self._osqp.update(q=q, l=lo, u=hi, Ax=self._a_values(secants))
        if self._last_x is not None:
            self._osqp.warm_start(x=self._last_x)
        res = self._osqp.solve(raise_error=False)
        if res.info.status_val not in (1, 2) or res.x is None or not np.all(np.isfinite(res.x)):
            return None
        x: np.ndarray = res.x
        self._last_x = x
        return x

    def _build_ipopt(self) -> _NonlinearForm:
        """The nonlinear form: same dynamics, cost and constraints, with the exact ``z_k^2`` term (casadi)."""
        import casadi as ca

        p, c, n = self.params, self.config, self.n
        rho, b_e = p.response_time, p.brake_ego
        x = ca.SX.sym("x", 2 * n)
        a, u = x[:n], x[n:]
        # parameters: v0, a_des, stop_bound, term_bound, gap_bound (n)
        par = ca.SX.sym("p", 4 + n)
        v0, a_des, stop_bound, term_bound, gap_bound = par[0], par[1], par[2], par[3], par[4:]
        s_pos = v0 * ca.DM(self._s0) + ca.DM(self._su) @ a
        vel = v0 * ca.DM(self._v0) + ca.DM(self._vu) @ a
        z = vel[:n] + rho * a
        lat = ca.DM(self._du) @ u
        lat_speed = ca.DM(self._wu) @ u
        diff = ca.DM(self._diff)
        jerk = diff @ a - ca.vertcat(a_des, ca.DM.zeros(n - 1))
        cost = c.weight_track * ca.sumsqr(a - a_des) + c.weight_jerk * ca.sumsqr(jerk) + c.weight_lateral * ca.sumsqr(u)
        g = ca.vertcat(
            vel[1:],
            z,
            s_pos[:n] - gap_bound,
            s_pos[:n] + rho * (vel[:n] + z) / 2 + z * z / (2 * b_e) - stop_bound,
            s_pos[n] + vel[n] * vel[n] / (2 * b_e) - term_bound,
            lat,
            lat_speed[n],
        )
        big = _NO_BOUND
        lbg = np.concatenate(
            [
                np.full(n, c.speed_backoff),
                np.full(n, c.speed_backoff),
                np.full(n, -big),
                np.full(n, -big),
                [-big],
                np.zeros(n + 1),
                [0.0],
            ]
        )
        ubg = np.concatenate(
            [np.full(n, big), np.full(n, big), np.zeros(n), np.zeros(n), [0.0], np.full(n + 1, c.lane_width), [0.0]]
        )
        lbg[4 * n + 1 + n] = c.lane_width  # d_N = width
        solver = ca.nlpsol(
            "lane_change",
            "ipopt",
            {"x": x, "p": par, "f": cost, "g": g},
            {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-9, "ipopt.max_iter": 200},
        )
        lbx = np.concatenate([np.full(n, -p.brake_normal), np.full(n, -c.lateral_accel_max)])
        ubx = np.concatenate([np.full(n, p.accel_max), np.full(n, c.lateral_accel_max)])
        return solver, lbg, ubg, lbx, ubx

    def _solve_ipopt(self, nlp: _NonlinearForm, data: LaneChangeQPData) -> np.ndarray | None:
        """The nonlinear form for ``data`` (its secant boxes are not used: the ``z_k^2`` term is exact)."""
        solver, lbg, ubg, lbx, ubx = nlp
        a_des = data.desired_accel
        x0 = np.concatenate([np.full(self.n, min(a_des, 0.0)), self._fallback_lateral])
        bounds = [_finite(data.stop_bound), _finite(data.terminal_bound)]
        res = solver(
            x0=x0,
            p=np.concatenate([[data.speed, a_des, *bounds], _finite(data.gap_bound)]),
            lbx=lbx,
            ubx=ubx,
            lbg=lbg,
            ubg=ubg,
        )
        if not solver.stats()["success"]:
            return None
        x = np.asarray(res["x"], dtype=np.float64).ravel()
        return x if np.all(np.isfinite(x)) else None

    # --- public API -----------------------------------------------------------------------------------
    def plan(
        self, speed: float, desired_accel: float, source_gap: Box, source_speed: Box, target_gap: Box, target_speed: Box
    ) -> LaneChangePlan:
        """Plan a lane change starting now and check it (the plan is accepted only if :func:`plan_is_safe`).

        Args:
            speed: ego speed v_0 >= 0. [m/s]
            desired_accel: the controller's desired acceleration (tracked by the cost). [m/s^2]
            source_gap, source_speed: scalar boxes of the source-lane leader (gap +inf: none). [m, m/s]
            target_gap, target_speed: scalar boxes of the target-lane leader. [m, m/s]
        """
        data = self.qp_data(speed, desired_accel, source_gap, source_speed, target_gap, target_speed)
        p, c, n = self.params, self.config, self.n
        v0 = data.speed
        boxes = ([source_gap, target_gap], [source_speed, target_speed], target_gap, target_speed)

        def candidate(x: np.ndarray | None, source: str) -> LaneChangePlan:
            """The plan of solver output ``x`` (``None``: the braking certificate), checked per step."""
            if x is None:
                accel, lateral_accel = np.full(n, -p.brake_normal), self._fallback_lateral
            else:
                accel, lateral_accel = np.clip(x[:n], -p.brake_normal, p.accel_max), x[n:]
            position, vel = rollout(v0, accel, p.control_period)
            lateral = np.concatenate([[0.0], self._du[1:] @ lateral_accel])
            accepted = plan_is_safe(position, vel, accel, *boxes, p)
            return LaneChangePlan(accel, lateral_accel, position, vel, lateral, x is not None, bool(accepted), source)

        if self._nlp is not None:
            x = self._solve_ipopt(self._nlp, data)
            if x is not None:
                plan = candidate(x, "ipopt")
                if plan.accepted:
                    return plan
            return candidate(None, "braking")
        x = self.solve_qp(data)
        if x is not None:
            plan = candidate(x, "qp")
            if plan.accepted:
                return plan
            if c.refine_halfwidth > 0:
                z = plan.speed[:n] + p.response_time * plan.accel
                refined = dataclasses.replace(
                    data,
                    z_lo=np.maximum(z - c.refine_halfwidth, c.speed_backoff),
                    z_hi=np.maximum(z + c.refine_halfwidth, c.speed_backoff),
                    vn_lo=max(plan.speed[n] - c.refine_halfwidth, 0.0),
                    vn_hi=plan.speed[n] + c.refine_halfwidth,
                )
                x2 = self.solve_qp(refined)
                if x2 is not None:
                    plan = candidate(x2, "qp-refined")
                    if plan.accepted:
                        return plan
        # Fallback: the certificate of rule 1 (brake at -b_normal throughout), checked the same way.
        return candidate(None, "braking")

    def verify(
        self, speed: float, desired_accel: float, source_gap: Box, source_speed: Box, target_gap: Box, target_speed: Box
    ) -> bool:
        """Rule 4: whether a plan exists that the per-step predicate accepts."""
        return self.plan(speed, desired_accel, source_gap, source_speed, target_gap, target_speed).accepted

    def verifier(self) -> Callable[[np.ndarray, Any, int], np.ndarray]:
        """A :data:`cavshield.shield.mapping.LaneChangeVerifier` for :func:`cavshield.shield.mapping.map_actions`."""
        from cavshield.shield.actions import Behaviour
        from cavshield.shield.phi_types import Role

        def verify_batch(indices: np.ndarray, inputs: Any, action: int) -> np.ndarray:
            role = Role.LEADER_LEFT if action == Behaviour.CL else Role.LEADER_RIGHT
            speed = np.asarray(inputs.speed, dtype=np.float64).reshape(-1)
            desired = np.asarray(inputs.desired_accel, dtype=np.float64).reshape(-1)
            n_roles = np.shape(inputs.gap.lo)[-1]
            g_lo = np.asarray(inputs.gap.lo, dtype=np.float64).reshape(-1, n_roles)
            g_hi = np.asarray(inputs.gap.hi, dtype=np.float64).reshape(-1, n_roles)
            v_lo = np.asarray(inputs.neighbour_speed.lo, dtype=np.float64).reshape(-1, n_roles)
            v_hi = np.asarray(inputs.neighbour_speed.hi, dtype=np.float64).reshape(-1, n_roles)
            out = np.zeros(len(indices), dtype=bool)
            # Rows with non-finite or negative information are never certified (and never reach the solver).
            finite = (
                np.isfinite(speed)
                & (speed >= 0)
                & np.isfinite(desired)
                & ~np.isnan(g_lo).any(axis=1)
                & ~np.isneginf(g_lo).any(axis=1)
                & np.isfinite(v_lo).all(axis=1)
                & (v_lo >= 0).all(axis=1)
            )
            # One OSQP solve per lane-change *candidate* (not per vehicle): candidates are the CAVs proposing
            # or falling back to CL / CR at this step, a small subset.
            for j, i in enumerate(indices):
                if not finite[i]:
                    continue
                out[j] = self.verify(
                    speed[i],
                    desired[i],
                    Box(g_lo[i, 0], g_hi[i, 0]),
                    Box(v_lo[i, 0], v_hi[i, 0]),
                    Box(g_lo[i, role], g_hi[i, role]),
                    Box(v_lo[i, role], v_hi[i, role]),
                )
            return out

        return verify_batch


def _check_plan_inputs(speed: float, desired_accel: float, **boxes: Box) -> None:
    """Raise ``ValueError`` naming the first bad argument of :meth:`LaneChangeMPC.plan`.

    Speeds must be finite and >= 0; gaps finite or +inf (no leader), never NaN or -inf; ``lo <= hi``.
    """
    if not (np.isfinite(speed) and speed >= 0):
        raise ValueError(f"LaneChangeMPC.plan: speed must be finite and >= 0, got {speed!r}")
    if not np.isfinite(desired_accel):
        raise ValueError(f"LaneChangeMPC.plan: desired_accel must be finite, got {desired_accel!r}")
    for name, box in boxes.items():
        lo, hi = float(box.lo), float(box.hi)
        if np.isnan(lo) or np.isnan(hi):
            raise ValueError(f"LaneChangeMPC.plan: {name} holds NaN")
        if name.endswith("_gap"):
            if np.isneginf(lo) or np.isneginf(hi):
                raise ValueError(f"LaneChangeMPC.plan: {name} must be finite or +inf (no leader), got [{lo}, {hi}]")
        elif not (np.isfinite(lo) and np.isfinite(hi) and lo >= 0):
            raise ValueError(f"LaneChangeMPC.plan: {name} must be finite and >= 0, got [{lo}, {hi}]")
        if lo > hi:
            raise ValueError(f"LaneChangeMPC.plan: {name} has lo > hi ([{lo}, {hi}])")
