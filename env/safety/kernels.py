"""Compiled (numba) twins of the shield hook's glue and of the ground-truth audit (:mod:`cavshield.env.safety.proven_shield`).

* :func:`role_table_compiled` -- :func:`cavshield.env.safety.shield_inputs.role_table`: each role's gap, speed and
  slot index read straight from the neighbour table into three ``(B, N, 5)`` arrays, one pass, no temporaries.
* :func:`shield_inputs_compiled` -- :func:`cavshield.env.safety.shield_inputs.build_inputs` without noise and
  message age: role table, boxes, shielded followers, running code and proposals in one pass (equal values).
* :func:`audit_compiled` -- the arithmetic of :func:`cavshield.env.safety.audit.audit_executed_actions`
  (invariant, re-check of the executed acceleration, normal range, rules 1 / 2, missing lane), per vehicle
  slot, through the shield's own scalar formulas (:mod:`cavshield.shield.phi_kernel`, compiled by
  :func:`cavshield.shield.compiled.phi_kernels`). The RSS responsibility refinement stays on numpy.

The numpy functions stay the reference; both twins agree with them exactly (``tests/env/safety/test_kernels.py``).
``CAVSHIELD_NO_NUMBA=1`` or a missing numba selects the reference (:data:`DEFAULT_BACKEND`).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from cavshield.env.compiled import backend_of, compile_kernel
from cavshield.shield import phi_kernel as _pk

_KL, _CL, _CR, _ES = 0, 1, 2, 3


def _role_neighbour(lane, leader_gap, leader_index, follower_gap, follower_index, b, i, r, k):
    """``(slot, gap)`` of role ``r`` (source leader, left / right leader, left / right follower) of vehicle ``i``
    in episode ``b``: ``(-1, +inf)`` where the lane does not exist or nobody is there."""
    offset = 0 if r == 0 else (-1 if r == 1 or r == 3 else 1)
    lane_r = lane[b, i] + offset
    if not 0 <= lane_r < k:
        return -1, math.inf
    if r < 3:
        j, g = leader_index[b, i, lane_r], leader_gap[b, i, lane_r]
    else:
        j, g = follower_index[b, i, lane_r], follower_gap[b, i, lane_r]
    if j < 0:
        return -1, math.inf
    return j, g


_role_neighbour_nb = compile_kernel(_role_neighbour) or _role_neighbour


def _role_table_kernel(
    lane, leader_gap, leader_index, follower_gap, follower_index, speed, gap, role_speed, index
):  # pragma: no cover - compiled by numba
    """Roles (source leader, left / right leader, left / right follower) of the first ``gap.shape[1]`` slots."""
    batch, n = gap.shape[0], gap.shape[1]
    k = leader_gap.shape[2]
    for b in range(batch):
        for i in range(n):
            for r in range(5):
                j, g = _role_neighbour_nb(lane, leader_gap, leader_index, follower_gap, follower_index, b, i, r, k)
                gap[b, i, r] = g
                index[b, i, r] = j
                role_speed[b, i, r] = speed[b, j] if j >= 0 else 0.0


_role_table_nb = compile_kernel(_role_table_kernel)
#: Backend of the hook's glue and the audit when none is asked for: numba when installed, else numpy.
DEFAULT_BACKEND = backend_of(_role_table_nb)


def _neighbour_arrays(state, neighbours) -> tuple[np.ndarray, ...]:
    """``(leader_gap, leader_index, follower_gap, follower_index, speed)`` as contiguous kernel arguments."""
    return (
        np.ascontiguousarray(neighbours.leader_gap, dtype=np.float64),
        np.ascontiguousarray(neighbours.leader_index, dtype=np.int64),
        np.ascontiguousarray(neighbours.follower_gap, dtype=np.float64),
        np.ascontiguousarray(neighbours.follower_index, dtype=np.int64),
        np.ascontiguousarray(state.speed, dtype=np.float64),
    )


def role_table_compiled(state, neighbours, slots: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`cavshield.env.safety.shield_inputs.role_table` on the compiled kernel (same arrays, same values);
    ``slots``: only the first ``slots`` vehicle slots (arrays ``(B, slots, 5)``), None: all."""
    batch, n = state.shape
    shape = (batch, n if slots is None else slots, 5)
    gap, speed, index = np.empty(shape), np.empty(shape), np.empty(shape, dtype=np.int64)
    _role_table_nb(
        np.ascontiguousarray(state.lane, dtype=np.int64),
        *_neighbour_arrays(state, neighbours),
        gap,
        speed,
        index,
    )
    return gap, speed, index


def _shield_inputs_kernel(
    lane, target_lane, leader_gap, leader_index, follower_gap, follower_index, speed, shields, proposed_in,
    own_position_error, position_error, speed_error, want_shielded,
    gap_lo, gap_hi, v_lo, v_hi, shielded, running, proposed,
):  # fmt: skip  # pragma: no cover - compiled by numba
    """The role table and the boxes of ``build_inputs`` without noise and message age, one pass over the first
    ``gap_lo.shape[1]`` slots: ``gap_lo = (g - e_s) - e_p - 0``, ``gap_hi = (g + e_s) + e_p + 0`` where present
    (+inf elsewhere), ``v_lo = max(v - e_v, 0)``, ``v_hi = v + e_v``, the follower roles' ``shielded`` flags,
    the running code and the sanitised proposal."""
    batch, n = gap_lo.shape[0], gap_lo.shape[1]
    k = leader_gap.shape[2]
    for b in range(batch):
        for i in range(n):
            for r in range(5):
                j, g = _role_neighbour_nb(lane, leader_gap, leader_index, follower_gap, follower_index, b, i, r, k)
                present = j >= 0
                v = speed[b, j] if present else 0.0
                v_lo[b, i, r] = _pk._maximum_nb(v - speed_error, 0.0)
                v_hi[b, i, r] = v + speed_error
                gap_lo[b, i, r] = (g - own_position_error) - position_error - 0.0 if present else math.inf
                gap_hi[b, i, r] = (g + own_position_error) + position_error + 0.0 if present else math.inf
                if want_shielded:
                    shielded[b, i, r] = r >= 3 and present and shields[b, j]
            tl, ln = target_lane[b, i], lane[b, i]
            running[b, i] = _CL if tl < ln else (_CR if tl > ln else _KL)
            p = proposed_in[b, i]
            proposed[b, i] = p if 0 <= p <= _CR else _KL


@functools.cache
def _shield_inputs_nb():
    """The compiled kernel of :func:`shield_inputs_compiled` (the shield's scalar helpers compiled first)."""
    from cavshield.shield.compiled import phi_kernels

    phi_kernels()
    return compile_kernel(_shield_inputs_kernel)


def shield_inputs_compiled(state, neighbours, proposed, slots, bounds, want_shielded):
    """``(gap_lo, gap_hi, v_lo, v_hi, shielded or None, running, proposed)`` of the first ``slots`` slots: what
    :func:`cavshield.env.safety.shield_inputs.build_inputs` computes without noise and message age (equal values)."""
    batch = state.shape[0]
    roles = (batch, slots, 5)
    gap_lo, gap_hi, v_lo, v_hi = np.empty(roles), np.empty(roles), np.empty(roles), np.empty(roles)
    shielded = np.empty(roles if want_shielded else (1, 1, 5), dtype=np.bool_)
    running, out_proposed = np.empty((batch, slots), dtype=np.int64), np.empty((batch, slots), dtype=np.int64)
    shields = state.is_cav & state.valid
    if state.is_obstacle is not None:
        shields = shields & ~state.is_obstacle
    _shield_inputs_nb()(
        np.ascontiguousarray(state.lane, dtype=np.int64),
        np.ascontiguousarray(state.target_lane, dtype=np.int64),
        *_neighbour_arrays(state, neighbours),
        shields,
        np.ascontiguousarray(proposed, dtype=np.int64),
        float(bounds.own_position_error),
        float(bounds.position_error),
        float(bounds.speed_error),
        bool(want_shielded),
        gap_lo,
        gap_hi,
        v_lo,
        v_hi,
        shielded,
        running,
        out_proposed,
    )
    return gap_lo, gap_hi, v_lo, v_hi, (shielded if want_shielded else None), running, out_proposed


def _audit_kernel(
    gap, role_speed, index, is_cav, valid, lane, target_lane, speed, behaviour, accel, k_lanes,
    has_brake, brake_declared, p, tolerance, unsafe, outside, cut_in,
):  # fmt: skip  # pragma: no cover - compiled by numba
    """Per slot: ``unsafe``, ``outside`` (invariant broken before the step), ``cut_in`` (the HDV-leader rule)."""
    batch, n = gap.shape[0], gap.shape[1]  # the first n slots (the role table's); the rest stay False
    rho, d_s, b_ego, b_other = p[_pk.P_RHO], p[_pk.P_DS], p[_pk.P_B_EGO], p[_pk.P_B_OTHER]
    b_normal, a_max = p[_pk.P_B_NORMAL], p[_pk.P_A_MAX]
    lc_duration = p[_pk.P_T_LC] + rho
    for b in range(batch):
        for i in range(n):
            cav = is_cav[b, i] and valid[b, i]
            if not cav:  # every flag is False for a non-CAV slot (each is ``cav and ...``)
                unsafe[b, i] = outside[b, i] = cut_in[b, i] = False
                continue
            beh, acc, v_e = behaviour[b, i], accel[b, i], speed[b, i]
            running = _CL if target_lane[b, i] < lane[b, i] else (_CR if target_lane[b, i] > lane[b, i] else _KL)
            new_change = running == _KL and (beh == _CL or beh == _CR)
            lane_code = running if running != _KL else (beh if new_change else _KL)
            all_inv = True
            hdv_violation = False
            accel_ok = math.isfinite(acc) and acc >= -b_ego - tolerance
            rule1_all = True
            for r in range(3):
                g_raw = gap[b, i, r]
                present = math.isfinite(g_raw)
                g = g_raw if present else _pk.ABSENT_GAP
                v_l = role_speed[b, i, r]
                b_l = b_other
                if has_brake:
                    d = brake_declared[b, i, r]
                    if d >= b_ego and d <= b_other:
                        b_l = d
                stop = v_l * v_l / (2 * b_l)
                before = r == 0 or (r == 1 and running == _CL) or (r == 2 and running == _CR)
                occupied = r == 0 or (r == 1 and lane_code == _CL) or (r == 2 and lane_code == _CR)
                # invariant_holds: is_safe_distance with accel = duration = 0 * gap, margin 0.
                zero = 0 * g
                d_inv = _pk._distance_accelerate_then_brake_nb(v_e, zero, zero, b_ego)
                inv = _pk._gap_exceeds_nb(g, d_inv, stop, d_s, 0.0) or not present or not before
                if not inv:
                    all_inv = False
                    j = index[b, i, r]
                    if j >= 0 and not is_cav[b, j]:
                        hdv_violation = True
                if present and occupied:
                    d_acc = _pk._distance_accelerate_then_brake_nb(v_e, acc, rho, b_ego)
                    if not _pk._gap_exceeds_nb(g, d_acc, stop, d_s, 0.0):
                        accel_ok = False
                    d_lc = _pk._distance_accelerate_then_brake_nb(v_e, zero - b_normal, zero + lc_duration, b_ego)
                    if not _pk._gap_exceeds_nb(g, d_lc, stop, d_s, 0.0):
                        rule1_all = False
            out = cav and not all_inv
            normal_ok = acc >= -b_normal - tolerance and acc <= a_max + tolerance
            offset = -1 if beh == _CL else (1 if beh == _CR else 0)
            target = lane[b, i] + offset
            lane_ok = 0 <= target < k_lanes
            rule2_used = True
            if beh == _CL or beh == _CR:
                f = 3 if beh == _CL else 4
                f_gap = gap[b, i, f]
                if math.isfinite(f_gap):
                    rear = _pk._distance_accelerate_then_brake_nb(
                        role_speed[b, i, f], p[_pk.P_A_OTHER], p[_pk.P_RHO_F], p[_pk.P_B_F]
                    )
                    front = v_e * v_e / (2 * b_ego)
                    distance = _pk._maximum_nb(rear - front, 0 * rear)
                    rule2_used = f_gap > p[_pk.P_D_F] + distance + 0.0
                    j = index[b, i, f]
                    if not rule2_used and p[_pk.P_SHIELDED_FOLLOWERS] != 0 and j >= 0 and is_cav[b, j] and valid[b, j]:
                        # rule 2' (is_safe_cut_in_shielded, margin 0): the follower's KL predicate at a_max
                        d_f = _pk._distance_accelerate_then_brake_nb(role_speed[b, i, f], a_max, rho, b_ego)
                        rule2_used = _pk._gap_exceeds_nb(f_gap, d_f, v_e * v_e / (2 * b_other), d_s, 0.0)
            change_ok = (not new_change) or (lane_ok and rule1_all and rule2_used)
            action_ok = (accel_ok and normal_ok and change_ok) if beh != _ES else accel_ok
            best_effort = out and beh == _ES and acc <= -b_ego + tolerance
            unsafe[b, i] = cav and not action_ok and not best_effort
            outside[b, i] = out
            cut_in[b, i] = out and hdv_violation


@functools.cache
def _audit_nb():
    """The compiled audit kernel (the shield's scalar helpers compiled first, then this kernel)."""
    from cavshield.shield.compiled import phi_kernels

    phi_kernels()
    return compile_kernel(_audit_kernel)


def audit_compiled(state, neighbours, behaviour, accel, params, brake_leader, gap, speed, index, tolerance):
    """``(unsafe, outside_invariant, cut_in)`` of :func:`cavshield.env.safety.audit.audit_executed_actions`
    without the responsibility refinement, on the compiled kernel; ``(gap, speed, index)`` is the role table of
    the first ``gap.shape[1]`` slots (the CAV slots: every flag of a slot after them is False)."""
    shape = state.shape
    unsafe, outside, cut_in = np.zeros(shape, bool), np.zeros(shape, bool), np.zeros(shape, bool)
    has_brake = brake_leader is not None
    declared = np.zeros((1, 1, 5)) if not has_brake else np.ascontiguousarray(brake_leader, dtype=np.float64)
    _audit_nb()(
        gap,
        speed,
        index,
        np.ascontiguousarray(state.is_cav, dtype=bool),
        np.ascontiguousarray(state.valid, dtype=bool),
        np.ascontiguousarray(state.lane, dtype=np.int64),
        np.ascontiguousarray(state.target_lane, dtype=np.int64),
        np.ascontiguousarray(state.speed, dtype=np.float64),
        np.ascontiguousarray(behaviour, dtype=np.int64),
        np.ascontiguousarray(accel, dtype=np.float64),
        int(neighbours.n_lanes),
        has_brake,
        declared,
        _pk.param_vector(params),
        float(tolerance),
        unsafe,
        outside,
        cut_in,
    )
    return unsafe, outside, cut_in
