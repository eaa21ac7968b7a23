"""The proven shield as the simulator's :class:`cavshield.env.safety.hook.ShieldHook`, and the ground-truth audit.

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

:func:`audit_executed_actions` re-checks, on the ground-truth state before the step and with margin 0,
what each CAV executed (the exact predicate, not what the CAV perceived): see :class:`Audit`; given the
same per-leader declarations it audits with the same b_l per leader.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cavshield.env.compiled import resolve_backend
from cavshield.env.neighbours import Neighbours, gather
from cavshield.env.safety.hook import ShieldOutput, hook_inputs
from cavshield.env.state import TrafficState
from cavshield.shield.actions import Behaviour
from cavshield.shield.lane_change import is_safe_cut_in, is_safe_cut_in_shielded, lane_change_leader_safe
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import ShieldInput
from cavshield.shield.priority import SceneDecision, map_scene
from cavshield.shield.reachability import Box, braking_travel
from cavshield.shield.safe_distance import (
    distance_accelerate_then_brake,
    invariant_holds,
    is_safe_distance,
    leader_brake_bound,
    stopping_distance,
)
from cavshield.shield.uncertainty import UncertaintyBounds, own_gap_box

_KL, _CL, _CR, _ES = (int(b) for b in Behaviour)
#: Lane of each role relative to the vehicle's (source) lane.
_ROLE_OFFSET = np.array([0, -1, +1, -1, +1], dtype=np.int64)
#: Which roles are leaders (their gap shrinks when the ego's own position is over-estimated).
_ROLE_OFFSET_IS_LEADER = np.array([True, True, True, False, False])
#: Tolerance of the audit's comparisons of accelerations with their bounds (float noise only). [m/s^2]
AUDIT_ACCEL_TOLERANCE = 1e-9


def running_code(state: TrafficState) -> np.ndarray:
    """int64 ``(B, N)``: CL / CR for a running lane change (target below / above the lane), else KL."""
    return np.where(state.target_lane < state.lane, _CL, np.where(state.target_lane > state.lane, _CR, _KL))


def cav_slots(state: TrafficState) -> int:
    """The number of leading vehicle slots that hold every valid CAV of the batch (CAV slots come first, so
    usually ``n_cav``); at least 1 (unless there are no slots). Φ and the audit only need these slots: every other slot passes through."""
    used = np.flatnonzero(np.any(state.is_cav & state.valid, axis=0))
    return min(max(int(used[-1]) + 1 if used.size else 0, 1), state.shape[1])


def role_table(
    state: TrafficState, neighbours: Neighbours, backend: str | None = None, slots: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gap ``(B, N, 5)`` [m], speed ``(B, N, 5)`` [m/s] and slot index ``(B, N, 5)`` of every role's neighbour.

    Absent neighbours (no vehicle, or the lane does not exist) have gap +inf, speed 0 and index -1.
    ``backend``: ``"numpy"`` (this function's body, the reference), ``"numba"``
    (:func:`cavshield.env.safety.kernels.role_table_compiled`, equal values), None: numba when installed.
    ``slots``: the roles of the first ``slots`` vehicle slots only (arrays ``(B, slots, 5)``); None: all ``N``.
    """
    from cavshield.env.safety import kernels

    if resolve_backend("role_table", backend, kernels._role_table_nb) == "numba":
        return kernels.role_table_compiled(state, neighbours, slots)
    if slots is not None:
        return tuple(x[:, :slots] for x in role_table(state, neighbours, "numpy"))  # type: ignore[return-value]
    k = neighbours.n_lanes
    role_lane = state.lane[..., None] + _ROLE_OFFSET
    exists = (role_lane >= 0) & (role_lane < k)
    lane_idx = np.clip(role_lane, 0, k - 1)
    lead = np.take_along_axis(neighbours.leader_gap, lane_idx[..., :3], -1)
    foll = np.take_along_axis(neighbours.follower_gap, lane_idx[..., 3:], -1)
    lead_i = np.take_along_axis(neighbours.leader_index, lane_idx[..., :3], -1)
    foll_i = np.take_along_axis(neighbours.follower_index, lane_idx[..., 3:], -1)
    gap = np.where(exists, np.concatenate([lead, foll], -1), np.inf)
    index = np.where(exists, np.concatenate([lead_i, foll_i], -1), -1)
    gap = np.where(index >= 0, gap, np.inf)
    speed = gather(state.speed, index, 0.0)
    return gap, speed, index


def declared_leader_brake(
    state: TrafficState, neighbours: Neighbours, broadcast: Any, params: ShieldParams
) -> np.ndarray | None:
    """float64 ``(B, N, 5)``: each role's fresh declared braking bound (leaders only), NaN elsewhere; None
    without declarations. The freshness rule is :func:`cavshield.env.vehicles.cooperative.declared_leader_brake`
    (the leader roles 0..2 are its (own, left, right) sender slots). [m/s^2]"""
    from cavshield.env.vehicles.cooperative import declared_leader_brake as per_lane

    if broadcast is None or getattr(broadcast, "declared_brake", None) is None or not params.use_declared_brake:
        return None
    declared = per_lane(state, neighbours, broadcast, params)
    return np.concatenate([declared, np.full(state.shape + (2,), np.nan)], axis=-1)


def build_inputs(
    state: TrafficState,
    neighbours: Neighbours,
    proposed: np.ndarray,
    desired_accel: np.ndarray,
    params: ShieldParams,
    bounds: UncertaintyBounds = UncertaintyBounds(),
    rng: np.random.Generator | None = None,
    broadcast: Any = None,
    noise_bounds: UncertaintyBounds | None = None,
    slots: int | None = None,
) -> ShieldInput:
    """The shield's inputs for every slot ``(B, N)`` (module docstring); ``rng`` perturbs the measurements
    within ``noise_bounds`` (default ``bounds``), ``broadcast`` (a
    :class:`cavshield.env.vehicles.cooperative.LeaderBroadcast`) gives the declared bounds. ``slots``: the
    inputs of the first ``slots`` vehicle slots only, shape ``(B, slots)`` (the noise is still drawn for all
    ``N`` slots, so that a seed gives the same measurements either way); None: all. Without noise and message
    age, and with numba, one compiled pass builds everything (:func:`cavshield.env.safety.kernels.shield_inputs_compiled`,
    equal values); else the numpy steps below (the reference)."""
    from cavshield.env.safety import kernels

    c = state.shape[1] if slots is None else slots
    brake_leader = declared_leader_brake(state, neighbours, broadcast, params)
    if brake_leader is not None:
        brake_leader = brake_leader[:, :c]
    noise = bounds if noise_bounds is None else noise_bounds
    noisy = rng is not None and (
        noise.position_error > 0 or noise.speed_error > 0 or noise.own_position_error > 0 or noise.own_speed_error > 0
    )
    if not noisy and bounds.message_age == 0 and kernels._role_table_nb is not None:
        # One compiled pass: role table, boxes, shielded followers, running code, proposals (equal values).
        gap_lo, gap_hi, v_lo, v_hi, shielded, running, proposed = kernels.shield_inputs_compiled(
            state, neighbours, proposed, c, bounds, params.shielded_followers
        )
        return ShieldInput(
            speed=state.speed if slots is None else np.ascontiguousarray(state.speed[:, :c]),
            lane=state.lane if slots is None else np.ascontiguousarray(state.lane[:, :c]),
            n_lanes=np.int64(neighbours.n_lanes),
            running=running,
            gap=Box(gap_lo, gap_hi),
            neighbour_speed=Box(v_lo, v_hi),
            proposed=proposed,
            desired_accel=np.ascontiguousarray(np.asarray(desired_accel, dtype=np.float64)[:, :c]),
            brake_leader=brake_leader,
            speed_error=None if bounds.own_speed_error == 0 else np.float64(bounds.own_speed_error),
            follower_shielded=shielded,
        )
    gap, speed, index = role_table(state, neighbours, slots=slots)
    present = index >= 0
    pos_err, spd_err, age = bounds.position_error, bounds.speed_error, bounds.message_age
    own_speed = state.speed[:, :c]
    roles = state.shape + (5,)
    if rng is not None and (noise.position_error > 0 or noise.speed_error > 0):
        gap_noise = rng.uniform(-noise.position_error, noise.position_error, roles)[:, :c]
        gap = np.where(present, gap + gap_noise, gap)
        speed = np.maximum(speed + rng.uniform(-noise.speed_error, noise.speed_error, roles)[:, :c], 0.0)
    if rng is not None and (noise.own_position_error > 0 or noise.own_speed_error > 0):
        shift = rng.uniform(-noise.own_position_error, noise.own_position_error, state.shape)[:, :c]
        gap = np.where(present, gap + np.where(_ROLE_OFFSET_IS_LEADER, -1.0, 1.0) * shift[..., None], gap)
        own_speed = np.maximum(
            own_speed + rng.uniform(-noise.own_speed_error, noise.own_speed_error, state.shape)[:, :c], 0.0
        )
    v_lo = np.maximum(speed - spd_err, 0.0)
    v_hi = speed + spd_err
    spread = 0.0
    if age > 0:
        brake = params.brake_other if brake_leader is None else leader_brake_bound(brake_leader, params)
        spread = v_hi * age + params.accel_other_max * age * age / 2 - braking_travel(v_lo, brake, age)
        v_lo = np.maximum(v_lo - brake * age, 0.0)
        v_hi = v_hi + params.accel_other_max * age
    with np.errstate(invalid="ignore"):
        gap_lo, gap_hi = own_gap_box(gap, bounds.own_position_error)
        gap_lo = np.where(present, gap_lo - pos_err - spread, np.inf)
        gap_hi = np.where(present, gap_hi + pos_err + spread, np.inf)
    proposed = np.asarray(proposed, dtype=np.int64)[:, :c]
    proposed = np.where((proposed >= 0) & (proposed <= _CR), proposed, _KL)
    lane = state.lane if slots is None else np.ascontiguousarray(state.lane[:, :c])
    return ShieldInput(
        speed=own_speed if slots is None else np.ascontiguousarray(own_speed),
        lane=lane,
        n_lanes=np.int64(neighbours.n_lanes),
        running=running_code(state) if slots is None else np.ascontiguousarray(running_code(state)[:, :c]),
        gap=Box(gap_lo, gap_hi),
        neighbour_speed=Box(v_lo, v_hi),
        proposed=proposed,
        desired_accel=np.ascontiguousarray(np.asarray(desired_accel, dtype=np.float64)[:, :c]),
        brake_leader=brake_leader,
        speed_error=None if bounds.own_speed_error == 0 else np.float64(bounds.own_speed_error),
        follower_shielded=shielded_followers(state, index) if params.shielded_followers else None,
    )


def shielded_followers(state: TrafficState, index: np.ndarray) -> np.ndarray:
    """bool ``(B, N, 5)``: the follower roles (3, 4) whose vehicle is a valid CAV, i.e. runs this very shield
    (every CAV of the simulation does, with the same parameters: rule 2' of
    :func:`cavshield.shield.lane_change.is_safe_cut_in_shielded`); False for the leader roles and absent roles."""
    cav = state.is_cav & state.valid
    if state.is_obstacle is not None:
        cav = cav & ~state.is_obstacle
    out = gather(cav, index, False).astype(bool)
    out[..., :3] = False
    return out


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
        self.committed_steps = 0
        """Control steps executed on a committed plan (diagnostics)."""
        self.commitments = 0
        """Lane changes started on a plan that rule 1 had refused (diagnostics)."""
        self.last_planned: np.ndarray | None = None
        """bool ``(B, N)``: the latest call started a change on a plan (its accelerations: ``plans``)."""

    @property
    def plans(self) -> np.ndarray | None:
        """``(B, N, n)`` the committed accelerations per slot (valid where a commitment runs). [m/s^2]"""
        return self._plan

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
        if planner.plans and np.any(new):
            for flat in np.flatnonzero(new):
                b, i = np.unravel_index(flat, state.shape)
                plan = planner.plans.get(row_key(rows, int(flat), int(behaviour[b, i])))
                if plan is None:
                    continue
                self._plan[b, i] = plan
                self._plan_start[b, i] = state.time[b]
                committed[b, i] = True
                self.last_planned[b, i] = True
                planned[b, i] = plan[0]
                self.commitments += 1
        passes = committed_acceleration(rows.speed, gap, v_l, planned, self.params)
        execute = committed & passes & (behaviour != _ES)
        self.committed_steps += int(np.count_nonzero(execute))
        return np.where(execute, planned, accel)


@dataclasses.dataclass(frozen=True)
class Audit:
    """Ground-truth re-check of one control step; all ``(B, N)`` bool, False for non-CAV slots.

    Fields:
        unsafe: the CAV executed an action of A that the exact predicate rejects on the true state (the
            acceleration outside ``[-b_normal, min(a_max, a*))`` of the lanes it occupies, or not finite, or a new lane change that
            breaks rule 1 / rule 2 / a missing lane), or an ES acceleration outside ``[-b_ego, a*)``, except
            when the invariant was already broken and the CAV brakes fully in ES (nothing better exists).
        outside_invariant: the invariant w.r.t. some forward one-hop neighbour was already broken before
            the step (HDV cut-in, or an initial state outside the safe set).
        cut_in: ``outside_invariant`` where a violated neighbour is an HDV (an HDV moved in front); with the
            RSS responsibility state: where a violated neighbour holds cut-in responsibility towards the CAV.
        start_state: ``outside_invariant`` where a violated pair was already outside in the initial state
            and has not been restored since (needs the responsibility state; else False).
        cav_attributable: ``outside_invariant`` where a violated pair is the CAV's own (no HDV's cut-in
            responsibility, not inherited from the start state, not revealed by a vehicle leaving the lane
            between) or a CAV's cut-in.
    """

    unsafe: np.ndarray
    outside_invariant: np.ndarray
    cut_in: np.ndarray
    start_state: np.ndarray | None = None
    cav_attributable: np.ndarray | None = None


def audit_executed_actions(
    state_before: TrafficState,
    neighbours: Neighbours,
    output: ShieldOutput,
    params: ShieldParams,
    brake_leader: np.ndarray | None = None,
    responsibility: Any = None,
    backend: str | None = None,
    planned: tuple[np.ndarray, np.ndarray] | None = None,
    pending: np.ndarray | None = None,
) -> Audit:
    """Re-check what every CAV executed against the *true* state before the step (see :class:`Audit`).

    ``brake_leader``: ``(B, N, 5)`` declared bounds (:func:`declared_leader_brake` of the step's broadcast);
    each leader is then audited with b_l = ``leader_brake_bound`` of it, as the shield used it. None: b_other.

    ``responsibility``: the :class:`cavshield.env.safety.responsibility.CutInResponsibility` of ``state_before``
    (RSS cut-in responsibility, kept after a lane change completes); None: the stateless HDV-leader rule.

    ``backend``: ``"numpy"`` (this function's body, the reference), ``"numba"``
    (:func:`cavshield.env.safety.kernels.audit_compiled`, the same flags; with ``responsibility`` it serves the
    steps where no CAV is outside the invariant, where every refined flag is False, and hands the others to the
    numpy body, whose refinement needs the per-role invariant), None: numba when installed.
    ``planned``: ``(mask (B, N), accel (B, N, n))`` of the changes started on a plan (``ShieldedHook.last_planned``,
    ``ShieldedHook.plans``): such a new change is audited with the per-step check of its plan on the true
    state (:func:`cavshield.shield.lane_change_plan.plan_passes_per_step`) in place of rule 1.
    ``pending``: ``(B, N, m)`` the commands in each CAV's actuation pipeline
    (:attr:`cavshield.env.vehicles.actuation.ActuationPipeline.pending`, m = δ / ε): with an actuation delay the
    pipeline is part of the true state, so the invariant and the executed acceleration's safe distance are
    evaluated with those very commands acting during δ (:func:`pending_travel`) instead of the shield's worst
    case a_max (``ShieldParams.actuation_delay``); None: the worst case. The worst case is not forward
    invariant under an accepted a < a_max (the next step assumes a_max again where a acts), so without
    ``pending`` a delayed CAV shows steps outside the invariant that are its own yet safe.
    """
    from cavshield.env.safety import kernels

    backend = resolve_backend("audit_executed_actions", backend, kernels._role_table_nb)
    if backend == "numba" and planned is None and params.actuation_delay == 0:
        # Only the leading CAV slots are audited (every flag of another slot is False).
        gap, speed, index = role_table(state_before, neighbours, backend, slots=cav_slots(state_before))
        unsafe, outside, cut_in = kernels.audit_compiled(
            state_before,
            neighbours,
            output.behaviour,
            output.accel,
            params,
            brake_leader,
            gap,
            speed,
            index,
            AUDIT_ACCEL_TOLERANCE,
        )
        if responsibility is not None and np.any(outside):
            # The responsibility refinement needs the per-role invariant: the numpy steps below (rare: only in
            # steps where some CAV is outside the invariant; every refined flag is ``outside & ...``).
            return audit_executed_actions(
                state_before, neighbours, output, params, brake_leader, responsibility, "numpy", planned
            )
        return Audit(
            unsafe=unsafe,
            outside_invariant=outside,
            cut_in=cut_in,
            start_state=np.zeros_like(outside),
            cav_attributable=outside & ~cut_in,
        )
    gap, speed, index = role_table(state_before, neighbours, backend)
    b_l = None if brake_leader is None else leader_brake_bound(np.asarray(brake_leader)[..., :3], params)
    cav = state_before.is_cav & state_before.valid
    behaviour = np.asarray(output.behaviour, dtype=np.int64)
    accel = np.asarray(output.accel, dtype=np.float64)
    v_e = state_before.speed
    running = running_code(state_before)
    new_change = (running == _KL) & ((behaviour == _CL) | (behaviour == _CR))
    lane_code = np.where(running != _KL, running, np.where(new_change, behaviour, _KL))
    occupied = np.stack([np.ones_like(cav), lane_code == _CL, lane_code == _CR], -1)  # leader roles 0..2
    before = np.stack([np.ones_like(cav), running == _CL, running == _CR], -1)
    lead_gap = gap[..., :3]
    present = np.isfinite(lead_gap)
    g = np.where(present, lead_gap, 1e9)
    v_l = speed[..., :3]
    known = None
    if pending is not None:
        known = _known_pipeline_check(g, v_e, v_l, pending, params, b_l)
        inv = known(0.0, 0.0) | ~present | ~before
    else:
        inv = invariant_holds(g, v_e[..., None], v_l, params, brake_leader=b_l) | ~present | ~before
    outside = cav & ~np.all(inv, -1)
    hdv_leader = (index[..., :3] >= 0) & ~gather(state_before.is_cav, index[..., :3], 0).astype(bool)
    cut_in = outside & np.any(~inv & hdv_leader, -1)
    start_state = np.zeros_like(outside)
    cav_attributable = outside & ~cut_in
    if responsibility is not None:
        lead = index[..., :3]
        b_idx = np.arange(lead.shape[0])[:, None, None]
        e_idx = np.arange(lead.shape[1])[None, :, None]
        j = np.maximum(lead, 0)
        resp = (lead >= 0) & responsibility.responsible[b_idx, j, e_idx]
        inherited = (lead >= 0) & responsibility.inherited[b_idx, j, e_idx]
        if responsibility.revealed is not None:  # a vehicle between left the lane: not the CAV's gap either
            revealed = (lead >= 0) & responsibility.revealed[b_idx, j, e_idx]
        else:
            revealed = np.zeros_like(inherited)
        violated = ~inv & (lead >= 0)
        cut_in = outside & np.any(violated & resp, -1)
        start_state = outside & np.any(violated & inherited, -1)
        excused = (resp & hdv_leader) | inherited | revealed
        cav_attributable = outside & np.any(violated & ~excused, -1)
    if known is not None:
        accel_safe = known(accel[..., None], params.response_time)
    else:
        accel_safe = is_safe_distance(
            g, v_e[..., None], v_l, accel[..., None], params.response_time, params, brake_leader=b_l
        )
    accel_ok = (
        np.all(accel_safe | ~present | ~occupied, -1)
        & np.isfinite(accel)
        & (accel >= -params.brake_ego - AUDIT_ACCEL_TOLERANCE)
    )
    in_a = behaviour != _ES
    # Actions of A drive inside the normal range [-b_normal, a_max] (``docs/design.md``), with or without a leader.
    normal_ok = (accel >= -params.brake_normal - AUDIT_ACCEL_TOLERANCE) & (
        accel <= params.accel_max + AUDIT_ACCEL_TOLERANCE
    )
    # New lane changes: target lane exists, rule 1 (source and target leaders), rule 2 (target follower).
    k = neighbours.n_lanes
    target = state_before.lane + np.where(behaviour == _CL, -1, np.where(behaviour == _CR, 1, 0))
    lane_ok = (target >= 0) & (target < k)
    rule1 = lane_change_leader_safe(g, v_e[..., None], v_l, params, brake_leader=b_l) | ~present | ~occupied
    f_gap = gap[..., 3:]
    f_present = np.isfinite(f_gap)
    rule2 = is_safe_cut_in(np.where(f_present, f_gap, 1e9), v_e[..., None], speed[..., 3:], params)
    if params.shielded_followers:  # rule 2' for a shielded CAV follower (true state: exact speeds)
        shielded = shielded_followers(state_before, index)[..., 3:]
        rule2 = rule2 | (
            shielded & is_safe_cut_in_shielded(np.where(f_present, f_gap, 1e9), v_e[..., None], speed[..., 3:], params)
        )
    rule2 = rule2 | ~f_present
    rule2_used = np.where(behaviour == _CL, rule2[..., 0], np.where(behaviour == _CR, rule2[..., 1], True))
    rule1_all = np.all(rule1, -1)
    if planned is not None and np.any(planned[0] & new_change):
        from cavshield.shield.lane_change_plan import Neighbours, plan_passes_per_step

        rule1_all = rule1_all.copy()
        follower_cav = shielded_followers(state_before, index) if params.shielded_followers else None
        for b, i in zip(*np.nonzero(planned[0] & new_change)):
            lead, follow = (1, 3) if behaviour[b, i] == _CL else (2, 4)
            nb = Neighbours(
                float(gap[b, i, 0]),
                float(speed[b, i, 0]),
                float(gap[b, i, lead]),
                float(speed[b, i, lead]),
                float(gap[b, i, follow]),
                float(speed[b, i, follow]),
                follower_shielded=follower_cav is not None and bool(follower_cav[b, i, follow]),
            )
            rule1_all[b, i] = plan_passes_per_step(planned[1][b, i], float(v_e[b, i]), nb, params)
    change_ok = ~new_change | (lane_ok & rule1_all & rule2_used)
    action_ok = np.where(in_a, accel_ok & normal_ok & change_ok, accel_ok)
    best_effort = outside & (behaviour == _ES) & (accel <= -params.brake_ego + AUDIT_ACCEL_TOLERANCE)
    unsafe = cav & ~action_ok & ~best_effort
    return Audit(
        unsafe=unsafe,
        outside_invariant=outside,
        cut_in=cut_in,
        start_state=start_state,
        cav_attributable=cav_attributable,
    )


def pending_travel(speed: np.ndarray, pending: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(travel [m], speed_after [m/s])`` ``(B, N)``: the distance covered and the speed reached while the
    commands ``pending`` ``(B, N, m)`` [m/s^2] act for ``dt`` [s] each, oldest first, from ``speed`` [m/s]
    (the speed stops at 0: a braking command brings the vehicle to a standstill and holds it there)."""
    v = np.asarray(speed, dtype=np.float64)
    travel = np.zeros_like(v)
    for j in range(pending.shape[-1]):  # m <= 5 pipeline stages, vectorised over the vehicles
        u = pending[..., j]
        end = v + u * dt
        with np.errstate(divide="ignore", invalid="ignore"):
            stopped = np.where(u < 0, v * v / (2 * np.abs(u)), 0.0)
        travel = travel + np.where(end >= 0, dt * (v + end) / 2, stopped)
        v = np.maximum(end, 0.0)
    return travel, v


def _known_pipeline_check(g, v_e, v_l, pending, params: ShieldParams, b_l):
    """``check(accel, duration)``: gap > D_s + max(0, X + d(v_δ, a, τ) - v_l^2 / (2 b_l)) per leader role, where
    X, v_δ are :func:`pending_travel` of the CAV's own pipeline (the closed form of
    :func:`cavshield.shield.safe_distance.safe_distance` with the known commands in place of a_max during δ;
    exact because every command is >= -b_ego >= -b_l: the speed difference to a braking leader never
    decreases, so the smallest gap is at the start or at the ego's standstill)."""
    pending = np.asarray(pending, dtype=np.float64)
    m = int(round(params.actuation_delay / params.control_period))
    if pending.shape != v_e.shape + (m,):
        raise ValueError(
            f"audit_executed_actions: pending must have shape {v_e.shape + (m,)} (m = δ / ε), got {pending.shape}"
        )
    travel, v_after = pending_travel(v_e, pending, params.control_period)
    leader = stopping_distance(v_l, params.brake_other if b_l is None else b_l)

    def check(accel, duration):
        ego = travel[..., None] + distance_accelerate_then_brake(v_after[..., None], accel, duration, params.brake_ego)
        return g > params.min_headway + np.maximum(ego - leader, 0.0)

    return check
