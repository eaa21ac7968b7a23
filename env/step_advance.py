"""The second half of the simulator step (:func:`cavshield.env.simulator.step`, steps 5-6 of its docstring).

Given the shield's output for the CAVs and the HDVs' IDM / MOBIL commands: sanitise CAV lane changes (an
executed CL in lane 0 or CR in the last lane becomes KL), merge CAV and HDV commands, cancel conflicting HDV
starts (another start into the same lane closer than ``d0 + v T``), integrate the double integrator
(:mod:`cavshield.env.vehicles.dynamics`), advance the lane changes (:mod:`cavshield.env.vehicles.lane_change`)
and record the executed behaviour. :data:`ADVANCE` runs the numpy reference (``_advance_numpy``) or the
compiled kernel (``_advance_kernel_py``), bit-identical (tested).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from cavshield.env.compiled import compile_kernel
from cavshield.env.safety.hook import ShieldOutput
from cavshield.env.state import TrafficState
from cavshield.env.vehicles.dynamics import advance_longitudinal
from cavshield.env.vehicles.lane_change import COMPLETION_SLACK, advance_lane_change
from cavshield.env.vehicles.occupied_lanes import DEFAULT_BACKEND as IDM_BACKEND
from cavshield.shield.actions import Behaviour

if TYPE_CHECKING:
    from cavshield.env.simulator import SimConfig

_KL, _CL, _CR, _ES = int(Behaviour.KL), int(Behaviour.CL), int(Behaviour.CR), int(Behaviour.ES)


def running_behaviour(state: TrafficState) -> np.ndarray:
    """int64 ``(B, N)``: CL / CR for vehicles mid-lane-change (from lane vs target lane), else KL."""
    return np.where(state.target_lane < state.lane, _CL, np.where(state.target_lane > state.lane, _CR, _KL)).astype(
        np.int64
    )


def _cancel_conflicting_hdv_starts(state: TrafficState, start_offset: np.ndarray, config: SimConfig) -> np.ndarray:
    """Cancel HDV starts with another start into the same lane, in this step, closer than d0 + v T."""
    starting = start_offset != 0
    hdv_starting = starting & ~state.is_cav
    if not hdv_starting.any():
        return start_offset
    b, i = np.nonzero(hdv_starting)  # few per step: O(starters x N)
    target = state.lane + start_offset
    same = starting[b] & (target[b] == target[b, i][:, None])  # (S, N)
    same[np.arange(len(b)), i] = False
    length = state.road_length[b][:, None]
    ds = np.abs(state.s[b] - state.s[b, i][:, None])
    ds = np.minimum(ds, length - ds)
    threshold = config.idm.distance_wanted + config.idm.time_wanted * np.maximum(
        state.speed[b], state.speed[b, i][:, None]
    )
    conflict = (same & (ds < threshold)).any(axis=1)
    out = start_offset.copy()
    out[b[conflict], i[conflict]] = 0
    return out


def _advance_numpy(
    state: TrafficState,
    output: ShieldOutput,
    hdv_accel: np.ndarray,
    braking: np.ndarray,
    hdv_offset: np.ndarray,
    config: SimConfig,
):
    """Second half of the step (numpy reference): sanitise CAV lane changes, merge CAV/HDV commands,
    cancel conflicting HDV starts, integrate, advance lane changes, record the executed behaviour."""
    dt = config.dt
    is_cav, valid = state.is_cav, state.valid
    hdv = valid & ~is_cav
    changing = state.target_lane != state.lane
    cav_behaviour = np.asarray(output.behaviour, dtype=np.int64)
    cav_offset = np.where(changing, 0, np.where(cav_behaviour == _CL, -1, np.where(cav_behaviour == _CR, 1, 0)))
    cav_target = state.lane + cav_offset
    infeasible = (cav_offset != 0) & ((cav_target < 0) | (cav_target >= config.n_lanes))
    cav_behaviour = np.where(infeasible, _KL, cav_behaviour)
    cav_offset = np.where(infeasible, 0, cav_offset)
    cav_mask = is_cav & valid
    start_offset = np.where(cav_mask, cav_offset, np.where(hdv, hdv_offset, 0))
    start_offset = _cancel_conflicting_hdv_starts(state, start_offset, config)
    accel = np.where(cav_mask, np.asarray(output.accel, dtype=np.float64), np.where(hdv, hdv_accel, 0.0))
    s_new, speed_new = advance_longitudinal(state.s, state.speed, accel, dt, config.speed_limit, state.road_length)
    s_new = np.where(valid, s_new, state.s)
    speed_new = np.where(valid, speed_new, state.speed)
    lane, target_lane, elapsed, d, started, completed = advance_lane_change(
        state.lane,
        state.target_lane,
        state.lane_change_elapsed,
        start_offset,
        dt,
        config.lane_change_duration,
        config.lane_width,
    )
    lane = np.where(valid, lane, state.lane)
    target_lane = np.where(valid, target_lane, state.target_lane)
    elapsed = np.where(valid, elapsed, state.lane_change_elapsed)
    d = np.where(valid, d, state.d)
    # What an HDV drove during the step: ES in a hard-braking event, else the change it started or ran.
    during = np.where(start_offset < 0, _CL, np.where(start_offset > 0, _CR, running_behaviour(state)))
    hdv_behaviour = np.where(braking, _ES, during)
    behaviour = np.where(cav_mask, cav_behaviour, np.where(hdv, hdv_behaviour, state.behaviour)).astype(np.int64)
    return s_new, d, speed_new, accel, lane, target_lane, elapsed, behaviour, started, completed


def _advance_kernel_py(
    s,
    d,
    speed,
    lane,
    target,
    elapsed,
    behaviour,
    is_cav,
    valid,
    road_length,
    cav_beh,
    cav_acc,
    hdv_accel,
    braking,
    hdv_offset,
    dt,
    speed_limit,
    n_lanes,
    duration,
    lane_width,
    d0,
    t_wanted,
    slack,
    s_out,
    d_out,
    speed_out,
    accel_out,
    lane_out,
    target_out,
    elapsed_out,
    beh_out,
    started_out,
    completed_out,
    start_offset,
    pre_offset,
):  # pragma: no cover - numba
    """Compiled :func:`_advance_numpy`, one episode at a time, with the same float expressions."""
    n_batch, n_vehicles = s.shape
    for b in range(n_batch):
        ring = road_length[b]
        # pass 1: executed lane-change starts before conflict resolution
        for i in range(n_vehicles):
            off = 0
            if valid[b, i]:
                if is_cav[b, i]:
                    if target[b, i] == lane[b, i]:
                        code = cav_beh[b, i]
                        off = -1 if code == 1 else (1 if code == 2 else 0)
                        if off != 0 and (lane[b, i] + off < 0 or lane[b, i] + off >= n_lanes):
                            off = 0
                else:
                    off = hdv_offset[b, i]
            pre_offset[b, i] = off
        # pass 2: an HDV start yields to any other start into the same lane closer than d0 + v T
        for i in range(n_vehicles):
            off = pre_offset[b, i]
            if off != 0 and not is_cav[b, i]:
                goal = lane[b, i] + off
                for j in range(n_vehicles):
                    if j == i or pre_offset[b, j] == 0 or lane[b, j] + pre_offset[b, j] != goal:
                        continue
                    ds = abs(s[b, j] - s[b, i])
                    ds = min(ds, ring - ds)
                    if ds < d0 + t_wanted * max(speed[b, j], speed[b, i]):
                        off = 0
                        break
            start_offset[b, i] = off
        # pass 3: integrate, lane changes, behaviour
        for i in range(n_vehicles):
            v = speed[b, i]
            if not valid[b, i]:
                s_out[b, i] = s[b, i]
                d_out[b, i] = d[b, i]
                speed_out[b, i] = v
                accel_out[b, i] = 0.0
                lane_out[b, i] = lane[b, i]
                target_out[b, i] = target[b, i]
                elapsed_out[b, i] = elapsed[b, i]
                beh_out[b, i] = behaviour[b, i]
                started_out[b, i] = False
                completed_out[b, i] = False
                continue
            cav = is_cav[b, i]
            a = cav_acc[b, i] if cav else hdv_accel[b, i]
            # exact clamped double integrator (cavshield.env.vehicles.dynamics.step_distance)
            free_speed = v + a * dt
            free_distance = dt * (v + free_speed) / 2
            if free_speed < 0:
                distance = v * v / (2 * (-a))
                v_new = 0.0
            elif a > 0 and free_speed > speed_limit:
                below = v < speed_limit
                t_lim = (speed_limit - v) / a if below else 0.0
                cap_speed = speed_limit if below else v
                distance = v * t_lim + a * t_lim * t_lim / 2 + cap_speed * (dt - t_lim)
                v_new = cap_speed
            else:
                distance = free_distance
                v_new = free_speed
            x = np.fmod(s[b, i] + distance, ring)
            if x < 0:
                x += ring
            if x >= ring:
                x -= ring
            s_out[b, i] = x
            speed_out[b, i] = v_new
            accel_out[b, i] = a
            # lane change (cavshield.env.vehicles.lane_change.advance_lane_change)
            off = start_offset[b, i]
            ln = lane[b, i]
            tg = target[b, i]
            running = tg != ln
            started = (not running) and off != 0
            if started:
                tg = ln + off
            el = elapsed[b, i] + dt if (running or started) else 0.0
            done = (running or started) and el >= duration - slack
            tau = min(max(el / duration, 0.0), 1.0)
            fraction = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
            dd = lane_width * (ln + (tg - ln) * fraction)
            if done:
                ln = tg
                el = 0.0
                dd = lane_width * ln
            lane_out[b, i] = ln
            target_out[b, i] = tg
            elapsed_out[b, i] = el
            d_out[b, i] = dd
            started_out[b, i] = started
            completed_out[b, i] = done
            # executed behaviour
            if cav:
                code = cav_beh[b, i]
                if target[b, i] == lane[b, i] and (code == 1 or code == 2) and pre_offset[b, i] == 0:
                    code = 0  # infeasible lane change: executed as KL
                beh_out[b, i] = code
            elif braking[b, i]:
                beh_out[b, i] = 3
            elif off < 0:
                beh_out[b, i] = 1
            elif off > 0:
                beh_out[b, i] = 2
            else:
                beh_out[b, i] = 1 if target[b, i] < lane[b, i] else (2 if target[b, i] > lane[b, i] else 0)


_advance_kernel = compile_kernel(_advance_kernel_py) if IDM_BACKEND == "numba" else None


def _advance_numba(
    state: TrafficState,
    output: ShieldOutput,
    hdv_accel: np.ndarray,
    braking: np.ndarray,
    hdv_offset: np.ndarray,
    config: SimConfig,
):
    """:func:`_advance_numpy` through the compiled kernel (identical results, tested)."""
    shape = state.shape
    out_f = [np.empty(shape) for _ in range(5)]  # s, d, speed, accel, elapsed
    lane, target, behaviour = (np.empty(shape, np.int64) for _ in range(3))
    started, completed = np.empty(shape, np.bool_), np.empty(shape, np.bool_)
    start_offset, pre_offset = np.empty(shape, np.int64), np.empty(shape, np.int64)
    _advance_kernel(
        state.s,
        state.d,
        state.speed,
        state.lane,
        state.target_lane,
        state.lane_change_elapsed,
        state.behaviour,
        state.is_cav,
        state.valid,
        state.road_length,
        np.ascontiguousarray(output.behaviour, np.int64),
        np.ascontiguousarray(output.accel, np.float64),
        hdv_accel,
        braking,
        hdv_offset,
        float(config.dt),
        float(config.speed_limit),
        int(config.n_lanes),
        float(config.lane_change_duration),
        float(config.lane_width),
        float(config.idm.distance_wanted),
        float(config.idm.time_wanted),
        COMPLETION_SLACK,
        out_f[0],
        out_f[1],
        out_f[2],
        out_f[3],
        lane,
        target,
        out_f[4],
        behaviour,
        started,
        completed,
        start_offset,
        pre_offset,
    )
    return out_f[0], out_f[1], out_f[2], out_f[3], lane, target, out_f[4], behaviour, started, completed


#: The second half of the step by backend: ``ADVANCE[backend](state, output, hdv_accel, braking, hdv_offset,
#: config)`` returns ``(s, d, speed, accel, lane, target_lane, elapsed, behaviour, started, completed)``, each
#: ``(B, N)`` (``"numba"``: the compiled kernel, ``"numpy"``: the reference; identical results).
ADVANCE = {"numba": _advance_numba, "numpy": _advance_numpy}
