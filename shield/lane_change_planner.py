"""The OSQP planner of lane changes that rule 1 refuses, and its adapter to Φ (rule 1').

**Planner** (:class:`LaneChangePlanner`): a QP over the longitudinal accelerations a_0..a_{N-1} (N = T_lc / ε;
convex for the fixed lane timing), solved by OSQP: cost ``Σ w_track (a_k - a_des)^2 + w_jerk (a_k - a_{k-1})^2``;
the leader constraints with the secant upper bound of ``z_k^2`` (``z_k = v_k + ρ a_k``, as in
:mod:`cavshield.shield.mpc_problem`), the follower's with the tangent lower bound of ``v_k^2`` (both inner
approximations: every QP-feasible plan satisfies the nonlinear constraint); a second solve re-centres both
on the first solution. Candidates that fail the per-step check
(:func:`cavshield.shield.lane_change_plan.plan_passes_per_step`) are discarded; the constant desired
acceleration and braking at ``-b_normal`` are tried last. Only an accepted plan counts.

**Adapter** (:class:`RefusedPlanner`): the :data:`cavshield.shield.mapping.LaneChangePlannerFn` that
:func:`cavshield.shield.mapping.map_actions` calls for the proposals rule 1 refused, one QP per refused
proposal, keyed by the worst-case row (:func:`row_key`, :func:`row_neighbours`). The prediction, the
per-step check and the commitment: :mod:`cavshield.shield.lane_change_plan`. OSQP and scipy are imported
inside :class:`LaneChangePlanner` only.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cavshield.shield.lane_change import follower_rule_holds
from cavshield.shield.lane_change_plan import (
    _NO_BOUND,
    Neighbours,
    PlanConfig,
    follower_prediction_accel,
    plan_passes_per_step,
    predicted_follower,
    predicted_leader,
)
from cavshield.shield.mpc_problem import lane_change_steps, rollout
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import (
    distance_accelerate_then_brake,
    ego_distance_to_standstill,
    is_safe_distance,
)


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
        self.calls_plannable = 0
        """Refused proposals for which some plan can pass step 0 (:meth:`LaneChangePlanner.step_zero_possible`:
        rule 2 at the start, and both leaders' terms at a_0 = -b_normal, their best case). Every accepted plan is
        among them, so ``calls_plannable / calls`` bounds the acceptance share of any plan that starts at the
        proposal's step, whatever the solver."""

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
            self.calls_plannable += int(self.planner.step_zero_possible(float(speed[i]), nb))
            plan = self.planner.plan(float(speed[i]), float(desired[i]), nb)
            if plan.accepted:
                self.plans[key] = plan.accel
                self.accepted += 1
                self.accepted_cut_in_ok += int(cut_in_ok)
                out[j] = True
        return out
