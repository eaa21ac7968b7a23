"""IDM on the occupied lanes: the car-following acceleration of a vehicle that may straddle two lanes.

A vehicle mid-lane-change occupies its source and its target lane; its IDM acceleration
(:mod:`cavshield.env.vehicles.idm`) is the minimum over the leaders of the (one or two) lanes it occupies
(highway-env's rule). :func:`occupied_lane_idm` has a numpy path (the reference) and a numba loop through
``idm_scalar_jit`` (bit-identical, tested).
"""

from __future__ import annotations

import numpy as np

from cavshield.env.compiled import backend_of, compile_kernel, resolve_backend
from cavshield.env.neighbours import Neighbours
from cavshield.env.state import TrafficState
from cavshield.env.vehicles.idm import REFERENCE_LENGTH, IDMParams, idm_acceleration, idm_scalar_jit


def occupied_lane_idm(
    state: TrafficState,
    neighbours: Neighbours,
    desired_speed: np.ndarray,
    params: IDMParams,
    backend: str | None = None,
) -> np.ndarray:
    """IDM acceleration [m/s^2] ``(B, N)``: the minimum over the (one or two) lanes the vehicle occupies.

    ``backend``: ``"numba"`` (compiled loop, bit-identical), ``"numpy"`` or None (numba when installed).
    """
    backend = resolve_backend("occupied_lane_idm", backend, _idm_kernel)
    if backend == "numba":
        out = np.empty(state.shape)
        _idm_kernel(
            state.speed,
            state.length,
            np.ascontiguousarray(desired_speed, np.float64),
            state.lane,
            state.target_lane,
            neighbours.leader_index,
            neighbours.leader_gap,
            float(params.accel_comfort),
            float(params.decel_comfort),
            float(params.distance_wanted),
            float(params.time_wanted),
            float(params.delta),
            bool(params.clamp_desired_gap),
            REFERENCE_LENGTH,
            out,
        )
        return out
    batch, n_vehicles = state.shape
    n_lanes = neighbours.n_lanes
    base = (np.arange(batch * n_vehicles, dtype=np.int64) * n_lanes).reshape(batch, n_vehicles)
    row = (np.arange(batch, dtype=np.int64) * n_vehicles)[:, None]
    speed_flat = state.speed.ravel()
    leader_flat, gap_flat = neighbours.leader_index.ravel(), neighbours.leader_gap.ravel()

    def in_lane(lane: np.ndarray) -> np.ndarray:
        at = base + np.minimum(np.maximum(lane, 0), n_lanes - 1)
        leader = leader_flat[at]
        safe = np.maximum(leader, 0) + row
        # IDM distance gap + ℓ (cavshield.env.vehicles.idm.idm_distance); +inf without a leader (gap +inf)
        distance = gap_flat[at] + REFERENCE_LENGTH
        return idm_acceleration(state.speed, desired_speed, distance, speed_flat[safe], params)

    accel = in_lane(state.lane)
    changing = state.target_lane != state.lane
    if changing.any():
        accel = np.where(changing, np.minimum(accel, in_lane(state.target_lane)), accel)
    return accel


def _idm_kernel_py(
    speed, length, v0, lane, target, lead_i, lead_g, a, b, d0, t_wanted, delta, clamp, reference_length, out
):  # pragma: no cover - compiled by numba
    """Compiled :func:`occupied_lane_idm`: IDM towards the leader in the lane and (if changing) the target lane."""
    n_batch, n_vehicles = speed.shape
    n_lanes = lead_i.shape[2]
    for bb in range(n_batch):
        for i in range(n_vehicles):
            best = 0.0
            for side in range(2):
                k = lane[bb, i] if side == 0 else target[bb, i]
                if side == 1 and k == lane[bb, i]:
                    break
                k = min(max(k, 0), n_lanes - 1)
                j = lead_i[bb, i, k]
                jj = max(j, 0)
                distance = lead_g[bb, i, k] + reference_length
                value = idm_scalar_jit(
                    speed[bb, i],
                    v0[bb, i],
                    distance,
                    speed[bb, jj] if j >= 0 else 0.0,
                    a,
                    b,
                    d0,
                    t_wanted,
                    delta,
                    clamp,
                )
                best = value if side == 0 else min(best, value)
            out[bb, i] = best
    return out


# Optional compiled IDM over the neighbour table; the numpy path is the fallback and the reference.
_idm_kernel = compile_kernel(_idm_kernel_py) if idm_scalar_jit is not None else None
#: Backend of :func:`occupied_lane_idm` when None: numba when installed, else numpy.
DEFAULT_BACKEND = backend_of(_idm_kernel)
