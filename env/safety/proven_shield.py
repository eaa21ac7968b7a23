"""The proven shield as the simulator's :class:`cavshield.env.safety.hook.ShieldHook` (:class:`ShieldedHook`).

:class:`ShieldedHook` builds the shield's inputs (:class:`cavshield.shield.mapping.ShieldInput`) from the neighbour
table of the state, for every vehicle slot at once: for vehicle ``i`` in lane ``l`` the roles are the
leader in ``l`` (``LEADER_SOURCE``), the leaders in ``l - 1`` / ``l + 1`` and the followers there
(absent where the lane does not exist). Gaps are bumper-to-bumper (:mod:`cavshield.env.neighbours`), speeds are
the neighbours' speeds. It then runs the scene-level Φ (:func:`cavshield.shield.priority.map_scene`) over the slots
in slot order with the valid CAVs participating (CAV slots come first: slot order = priority).

Uncertainty (:class:`cavshield.shield.uncertainty.UncertaintyBounds`): every neighbour's gap and speed become boxes widened by the
perception error bounds; a V2V age ``message_age`` widens them further by the reachable spread of a
neighbour over that age (the box a CAV would get from a measurement that old, propagated to now,
contains the true state, and is contained in the truth widened by that spread on both sides). With
``noise_seed`` the hook *measures*: it perturbs every gap / speed uniformly within the bounds (seeded,
reproducible) and centres the boxes on the measurement, so the shield never sees the truth. The state
that an earlier CAV shares about its committed lane change (scene-level Φ) is widened by the same
position / speed error bounds.

Own-state error (``own_speed_error`` e_v, ``own_position_error`` e_s of the bounds): with ``noise_seed`` the
ego's own speed is measured within ±e_v and its own position within ±e_s (one error per vehicle and step,
shifting all its gaps: leaders' by -Δs, followers' by +Δs); Φ gets the measured speed with
``speed_error = e_v`` and every gap box widened by e_s more (:func:`cavshield.shield.uncertainty.own_gap_box`).
``noise_bounds`` (default: the bounds) sets the errors the measurements really have, so that a run can
give the shield smaller bounds than the world's (the negative control of ``cavshield verify --sensitivity``).

Declared leader bounds: with a :class:`cavshield.env.vehicles.cooperative.LeaderBroadcast` that carries
``declared_brake`` (the simulator passes the step's broadcast to a hook with ``accepts_broadcast``), each
leader role whose fresh message is from that very leader (:func:`declared_leader_brake`) gets its declared
bound as ``ShieldInput.brake_leader`` (the shield keeps it only if b_ego <= it <= b_other; Lemma L11),
also for the V2V-age widening of its box; a stale, lost or other-sender message leaves b_other, i.e. the
same inputs as without a message (tested).

The ground-truth audit of what the CAVs executed is :mod:`cavshield.env.safety.audit`; the role table and
the inputs are built in :mod:`cavshield.env.safety.shield_inputs`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cavshield.env.neighbours import Neighbours
from cavshield.env.safety.hook import ShieldOutput, hook_inputs
from cavshield.env.safety.shield_inputs import (
    build_inputs,
    cav_slots,
    running_code,
)
from cavshield.env.state import TrafficState
from cavshield.shield.actions import Behaviour
from cavshield.shield.params import ShieldParams
from cavshield.shield.priority import SceneDecision, map_scene
from cavshield.shield.uncertainty import UncertaintyBounds

_KL, _CL, _CR, _ES = (int(b) for b in Behaviour)


def check_sim_config(params: ShieldParams, sim_config: Any) -> None:
    """Raise ``ValueError`` if the simulator's timing or HDV bounds break the shield's assumptions.

    Checks ``dt == control_period``, ``lane_change_duration`` equal, HDV braking (``idm.accel_limit``,
    ``hard_brake_decel``) ``<= brake_other`` and the HDV IDM's largest acceleration ``idm.accel_comfort``
    (IDM never exceeds its ``a``) ``<= accel_other_max``.
    """

    def close(a: float, b: float) -> bool:
        return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))

    if not close(sim_config.dt, params.control_period):
        raise ValueError(f"SimConfig.dt ({sim_config.dt}) != ShieldParams.control_period ({params.control_period})")
    if not close(sim_config.lane_change_duration, params.lane_change_duration):
        raise ValueError(
            f"SimConfig.lane_change_duration ({sim_config.lane_change_duration}) != "
            f"ShieldParams.lane_change_duration ({params.lane_change_duration})"
        )
    if sim_config.idm.accel_limit > params.brake_other or sim_config.hard_brake_decel > params.brake_other:
        raise ValueError(
            f"HDV braking (SimConfig.idm.accel_limit={sim_config.idm.accel_limit}, hard_brake_decel="
            f"{sim_config.hard_brake_decel}) exceeds ShieldParams.brake_other ({params.brake_other})"
        )
    if sim_config.idm.accel_comfort > params.accel_other_max:
        raise ValueError(
            f"SimConfig.idm.accel_comfort ({sim_config.idm.accel_comfort}) exceeds "
            f"ShieldParams.accel_other_max ({params.accel_other_max})"
        )


class ShieldedHook:
    """The proven shield for every CAV, every control step (implements :class:`cavshield.env.safety.hook.ShieldHook`).

    Args:
        params: shield parameters.
        bounds: perception error bounds / message age of the neighbours' information.
        sim_config: optional :class:`cavshield.env.simulator.SimConfig`, checked with :func:`check_sim_config`.
        mpc: plan and verify every lane change with :class:`cavshield.shield.mpc.LaneChangeMPC` (rule 4, on by
            default as ``docs/design.md`` asks). Rule 1 already exhibits a verified plan (braking at -b_normal), so
            the MPC never rejects what rules 1-3 accept (tested); it adds the planned trajectory at ~1 ms per
            change (measured: +15-35 % per batched env step under random proposals). ``mpc=False`` skips it.
            The MPC plans against b_other for every leader, so with a declared bound b_l < b_other it may
            reject a change that rules 1-3 accept with b_l (conservative: the change is not taken).
        noise_seed: perturb the measurements within the bounds (see the module docstring).
        noise_bounds: the errors the measurements really have when ``noise_seed`` is set (default: ``bounds``,
            what the shield is told); smaller ``bounds`` than these make a run unsound on purpose.
        visibility: optional known-free road (:class:`cavshield.env.sensing.free_space.KnownFreeRoad`), updated
            at every call; its per-role distances become ``ShieldInput.visible_distance`` (the phantom
            stationary obstacle beyond them). None: no occlusion (every road known free).
        plan_config: the lane-change planner's settings (:class:`cavshield.shield.lane_change_plan.PlanConfig`)
            when ``params.lane_change_plans`` is on. Its speed adaptation (``adaptation_horizon`` > 0): a CAV
            whose proposed CL / CR Φ refused keeps, for ``PlanConfig.adaptation_hold`` seconds (until the next
            decision) and while it keeps lane outside ES, the acceleration of
            :func:`cavshield.shield.lane_change_plan.adaptation_acceleration` (re-planned every step on fresh
            inputs, towards the refused target lane) instead of Φ's, where that passes the re-check w.r.t. its
            lane's leader (:func:`~cavshield.shield.lane_change_plan.adaptation_step_safe` on the worst-case
            rows: normal range, safe distance held for the phase's hold + ρ with margin, b_other); elsewhere Φ's stands.

    The attribute ``last`` holds the :class:`cavshield.shield.priority.SceneDecision` of the latest call (diagnostics).
    """

    name = "SHIELDED"
    accepts_broadcast = True
    """The simulator passes the step's V2V broadcast (declared leader bounds) to ``__call__``."""

    def __init__(
        self,
        params: ShieldParams = ShieldParams(),
        bounds: UncertaintyBounds = UncertaintyBounds(),
        *,
        sim_config: Any = None,
        mpc: bool = True,
        noise_seed: int | None = None,
        visibility: Any = None,
        noise_bounds: UncertaintyBounds | None = None,
        plan_config: Any = None,
    ) -> None:
        if not isinstance(params, ShieldParams):
            raise ValueError(f"ShieldedHook: params must be ShieldParams, got {type(params).__name__}")
        if not isinstance(bounds, UncertaintyBounds):
            raise ValueError(f"ShieldedHook: bounds must be UncertaintyBounds, got {type(bounds).__name__}")
        if sim_config is not None:
            check_sim_config(params, sim_config)
        self.params = params
        self.bounds = bounds
        if noise_bounds is not None and not isinstance(noise_bounds, UncertaintyBounds):
            raise ValueError(f"ShieldedHook: noise_bounds must be UncertaintyBounds, got {type(noise_bounds).__name__}")
        self.noise_bounds = noise_bounds
        self._rng = None if noise_seed is None else np.random.default_rng(noise_seed)
        self.mpc = bool(mpc)
        self._verifier = None  # created on first use in each process (an OSQP solver does not pickle)
        self.visibility = visibility
        self.last: SceneDecision | None = None
        self._planner = None  # the refused-lane-change planner (params.lane_change_plans), built lazily
        self.plan_config = plan_config
        self._adapt_until: np.ndarray | None = None  # (B, N) end time of the adaptation phase, NaN: none
        self._adapt_action: np.ndarray | None = None  # (B, N) the refused action it prepares (CL / CR)
        self.adapted_steps = 0
        """CAV-steps that held the speed-adaptation acceleration before a refused change (diagnostics)."""
        self._plan: np.ndarray | None = None  # (B, N, n) committed accelerations
        self._plan_start: np.ndarray | None = None  # (B, N) start time of the committed change, NaN: none
        self._plan_kept: np.ndarray | None = None  # (B, N) every step of the commitment so far was executed
        self.committed_steps = 0
        """Control steps executed on a committed plan (diagnostics)."""
        self.commitments = 0
        """Lane changes started on a plan that rule 1 had refused (diagnostics)."""
        self.last_planned: np.ndarray | None = None
        """bool ``(B, N)``: the latest call started a change on a plan (its accelerations: ``plans``)."""

    @property
    def planned_changes(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(mask, accel)`` of the lane changes the latest call started on a verified plan, the ``planned`` input
        of :func:`cavshield.env.safety.audit.audit_executed_actions` (which then checks them per step against
        their plan instead of rule 1's fixed profile); None before any plan."""
        return None if self.last_planned is None else (self.last_planned, self._plan)

    @property
    def plans(self) -> np.ndarray | None:
        """``(B, N, n)`` the committed accelerations per slot (valid where a commitment runs). [m/s^2]"""
        return self._plan

    def commitment_broadcast(self, state: TrafficState) -> tuple[np.ndarray, np.ndarray]:
        """What each CAV broadcasts of its commitment at ``state`` (after the step that led to it):
        ``(profile (B, N, n), valid (B, N))``, ``profile[..., j]`` the planned acceleration of the control
        period starting at ``state.time + j dt`` (NaN past the manoeuvre's end) [m/s^2]; ``valid``: a
        commitment runs and every one of its steps so far executed the plan (one not executed -- re-check
        failed, Φ's clip or ES -- withdraws it for good). See :mod:`cavshield.env.sensing.commitments`:
        a prediction for the followers' feed-forward, never a safety bound."""
        n = int(round(self.params.lane_change_duration / self.params.control_period))
        if self._plan is None or self._plan.shape[:2] != state.shape:
            return np.full(state.shape + (n,), np.nan), np.zeros(state.shape, dtype=bool)
        committed, k = self._committed(state)
        valid = committed & self._plan_kept
        index = k[..., None] + np.arange(n)
        profile = np.take_along_axis(self._plan, np.minimum(index, n - 1), -1)
        profile = np.where((index < n) & valid[..., None], profile, np.nan)
        return profile, valid

    @property
    def lane_change_planner(self):
        """The :class:`cavshield.shield.lane_change_planner.RefusedPlanner` (None unless ``params.lane_change_plans``)."""
        if self.params.lane_change_plans and self._planner is None:
            from cavshield.shield.lane_change_plan import PlanConfig
            from cavshield.shield.lane_change_planner import LaneChangePlanner

            config = PlanConfig() if self.plan_config is None else self.plan_config
            self._planner = LaneChangePlanner(self.params, config).refused_planner()
        return self._planner

    def _committed(self, state: TrafficState) -> tuple[np.ndarray, np.ndarray]:
        """``(committed, k)`` ``(B, N)``: a running change started on a plan, and its step index."""
        if self._plan is None or self._plan.shape[:2] != state.shape:
            return np.zeros(state.shape, dtype=bool), np.zeros(state.shape, dtype=np.int64)
        dt = self.params.control_period
        k = np.rint(state.lane_change_elapsed / dt).astype(np.int64)
        start = state.time[:, None] - state.lane_change_elapsed
        with np.errstate(invalid="ignore"):
            same = np.abs(start - self._plan_start) < dt / 2
        committed = (state.target_lane != state.lane) & same & (k >= 1) & (k < self._plan.shape[-1])
        return committed & state.valid & state.is_cav, np.clip(k, 0, self._plan.shape[-1] - 1)

    @property
    def lane_change_verifier(self):
        """The MPC's :data:`cavshield.shield.mapping.LaneChangeVerifier` (None without ``mpc``), built lazily."""
        if self.mpc and self._verifier is None:
            from cavshield.shield.mpc import LaneChangeMPC

            self._verifier = LaneChangeMPC(self.params).verifier()
        return self._verifier

    def __getstate__(self) -> dict:
        """Pickle without the solver (re-created lazily after unpickling) and without ``last``."""
        state = self.__dict__.copy()
        state["_verifier"] = None
        state["_planner"] = None
        state["_adapt_until"] = None
        state["last"] = None
        return state

    def __call__(
        self,
        state: TrafficState,
        neighbours: Neighbours,
        proposed: np.ndarray,
        desired_accel: np.ndarray,
        broadcast: Any = None,
    ) -> ShieldOutput:
        """Φ for every CAV (scene-level, slot order); non-CAV entries pass through unchanged. ``broadcast``:
        the V2V messages the CAVs hold (:class:`cavshield.env.vehicles.cooperative.LeaderBroadcast`), whose
        declared bounds the shield uses for those leaders (module docstring)."""
        proposed, desired_accel = hook_inputs("ShieldedHook", state, proposed, desired_accel)
        cav = state.is_cav & state.valid
        planner = self.lane_change_planner
        committed, k = self._committed(state)
        planned = np.zeros(state.shape)
        if np.any(committed):  # the commitment's acceleration is the controller's for Φ (clip / ES as fallback)
            planned = np.take_along_axis(self._plan, k[..., None], -1)[..., 0]
            desired_accel = np.where(committed, planned, desired_accel)
        if planner is not None:
            planner.clear()
        # Φ runs over the leading CAV slots only (all slots with plans, whose bookkeeping is per slot).
        c = state.shape[1] if planner is not None else cav_slots(state)
        inputs = build_inputs(
            state,
            neighbours,
            proposed,
            desired_accel,
            self.params,
            self.bounds,
            self._rng,
            broadcast=broadcast,
            noise_bounds=self.noise_bounds,
            slots=c,
        )
        if self.visibility is not None:
            self.visibility.update(state, neighbours)
            visible = self.visibility.role_distances(state)  # known free up to there, less the own position error
            visible = np.maximum(visible[:, :c] - self.bounds.own_position_error, 0.0)
            inputs = dataclasses.replace(inputs, visible_distance=visible)
        scene = map_scene(
            inputs,
            state.s[:, :c],
            state.length[:, :c],
            state.road_length,
            self.params,
            participates=cav[:, :c],
            check=False,
            lane_change_verifier=self.lane_change_verifier,
            lane_change_planner=planner,
            shared_position_error=self.bounds.position_error + 2 * self.bounds.own_position_error,
            shared_speed_error=self.bounds.speed_error + self.bounds.own_speed_error,
        )
        self.last = scene
        d = scene.decision
        sub = cav[:, :c]
        behaviour, accel = proposed.copy(), desired_accel.copy()
        changed, emergency = np.zeros(state.shape, dtype=bool), np.zeros(state.shape, dtype=bool)
        behaviour[:, :c] = np.where(sub, d.behaviour, proposed[:, :c])
        accel[:, :c] = np.where(sub, d.accel, desired_accel[:, :c])
        changed[:, :c] = sub & d.changed
        emergency[:, :c] = sub & d.emergency
        if planner is not None:
            accel = self._execute_plans(state, scene, behaviour, accel, committed, planned, planner)
            if planner.planner.config.adaptation_horizon > 0:
                accel = self._adapt_speed(state, scene, proposed, behaviour, accel, planner)
        return ShieldOutput(behaviour=behaviour, accel=accel, changed=changed, emergency=emergency)

    def _adapt_speed(self, state, scene, proposed, behaviour, accel, planner) -> np.ndarray:
        """The speed-adaptation phase (``plan_config``): refused CL / CR kept in lane get
        :func:`adaptation_acceleration` where it passes the shield's re-check w.r.t. the lane's leader."""
        from cavshield.shield.lane_change_plan import adaptation_acceleration, adaptation_step_safe
        from cavshield.shield.lane_change_planner import row_neighbours
        from cavshield.shield.phi_rules import worst_case_rows

        d = scene.decision
        running = running_code(state)
        keeping = state.is_cav & state.valid & (running == _KL) & (behaviour == _KL) & ~d.emergency
        if self._adapt_until is None or self._adapt_until.shape != state.shape:
            self._adapt_until = np.full(state.shape, np.nan)
            self._adapt_action = np.zeros(state.shape, dtype=np.int64)
        now = np.broadcast_to(state.time[:, None], state.shape)
        start = keeping & ((proposed == _CL) | (proposed == _CR))  # refused now: (re)start the phase
        self._adapt_until = np.where(start, now + planner.planner.config.adaptation_hold, self._adapt_until)
        self._adapt_action = np.where(start, proposed, self._adapt_action)
        with np.errstate(invalid="ignore"):
            refused = keeping & (now < self._adapt_until - 1e-9)
        self._adapt_until = np.where(keeping, self._adapt_until, np.nan)  # a change, ES or a gap ends it
        if not np.any(refused):
            return accel
        rows = worst_case_rows(scene.inputs, self.params)
        accel = np.array(accel, dtype=np.float64, copy=True)
        flat_accel = accel.reshape(-1)
        speed = np.asarray(rows.speed, dtype=np.float64).reshape(-1)
        desired = np.asarray(rows.desired, dtype=np.float64).reshape(-1)
        gap = np.asarray(rows.gap, dtype=np.float64).reshape(-1, 5)[:, 0]
        v_l = np.asarray(rows.leader_speed, dtype=np.float64).reshape(-1, 5)[:, 0]
        config = planner.planner.config
        for flat in np.flatnonzero(refused):  # the few refused proposals of this step
            nb = row_neighbours(rows, int(flat), int(self._adapt_action.reshape(-1)[flat]))
            target = adaptation_acceleration(float(speed[flat]), float(desired[flat]), nb, self.params, config)
            if target is None:
                continue
            present = np.isfinite(gap[flat])
            passes = adaptation_step_safe(
                gap[flat] if present else 1e9, speed[flat], v_l[flat] if present else 0.0, target, self.params, config
            )
            if bool(passes):
                flat_accel[flat] = target
                self.adapted_steps += 1
        return accel

    def _execute_plans(self, state, scene, behaviour, accel, committed, planned, planner) -> np.ndarray:
        """Start new commitments and execute committed steps that pass the re-check (else Φ's decision)."""
        from cavshield.shield.lane_change_plan import committed_acceleration
        from cavshield.shield.lane_change_planner import row_key
        from cavshield.shield.phi_rules import worst_case_rows

        rows = worst_case_rows(scene.inputs, self.params)
        running = running_code(state)
        lane_code = np.where(running != _KL, running, behaviour)
        role = np.where(lane_code == _CL, 1, 2)
        gap = np.stack([rows.gap[..., 0], np.take_along_axis(rows.gap, role[..., None], -1)[..., 0]], -1)
        v_l = np.stack(
            [rows.leader_speed[..., 0], np.take_along_axis(rows.leader_speed, role[..., None], -1)[..., 0]], -1
        )
        new = state.is_cav & state.valid & (running == _KL) & ((behaviour == _CL) | (behaviour == _CR))
        self.last_planned = np.zeros(state.shape, dtype=bool)
        if self._plan is None or self._plan.shape[:2] != state.shape:
            n = int(round(self.params.lane_change_duration / self.params.control_period))
            self._plan = np.zeros(state.shape + (n,))
            self._plan_start = np.full(state.shape, np.nan)
            self._plan_kept = np.zeros(state.shape, dtype=bool)
        if planner.plans and np.any(new):
            for flat in np.flatnonzero(new):
                b, i = np.unravel_index(flat, state.shape)
                plan = planner.plans.get(row_key(rows, int(flat), int(behaviour[b, i])))
                if plan is None:
                    continue
                self._plan[b, i] = plan
                self._plan_start[b, i] = state.time[b]
                self._plan_kept[b, i] = True
                committed[b, i] = True
                self.last_planned[b, i] = True
                planned[b, i] = plan[0]
                self.commitments += 1
        passes = committed_acceleration(rows.speed, gap, v_l, planned, self.params)
        execute = committed & passes & (behaviour != _ES)
        self._plan_kept &= ~(committed & ~execute)  # a step not executed withdraws the broadcast commitment
        self.committed_steps += int(np.count_nonzero(execute))
        return np.where(execute, planned, accel)
