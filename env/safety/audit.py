"""The ground-truth audit of the CAVs' executed actions (:func:`audit_executed_actions`, :class:`Audit`).

It re-checks, on the ground-truth state before the step and with margin 0, what each CAV executed (the exact
predicate, not what the CAV perceived); given the same per-leader declarations as the hook
(:func:`cavshield.env.safety.shield_inputs.declared_leader_brake`) it audits with the same b_l per leader.
Actions still in an actuation pipeline are covered by their travel (:func:`pending_travel`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cavshield.env.compiled import resolve_backend
from cavshield.env.neighbours import Neighbours, gather
from cavshield.env.safety.hook import ShieldOutput
from cavshield.env.safety.shield_inputs import (
    cav_slots,
    role_table,
    running_code,
    shielded_followers,
)
from cavshield.env.state import TrafficState
from cavshield.shield.actions import Behaviour
from cavshield.shield.lane_change import is_safe_cut_in, is_safe_cut_in_shielded, lane_change_leader_safe
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import (
    distance_accelerate_then_brake,
    invariant_holds,
    is_safe_distance,
    leader_brake_bound,
    stopping_distance,
)

_KL, _CL, _CR, _ES = (int(b) for b in Behaviour)
#: Tolerance of the audit's comparisons of accelerations with their bounds (float noise only). [m/s^2]
AUDIT_ACCEL_TOLERANCE = 1e-9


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
