"""The shield's inputs from the simulator's state: role table, per-role boxes and declared leader bounds.

For vehicle ``i`` in lane ``l`` the roles (:func:`role_table`) are the leader in ``l`` (``LEADER_SOURCE``), the
leaders in ``l - 1`` / ``l + 1`` and the followers there (absent where the lane does not exist); gaps are
bumper-to-bumper (:mod:`cavshield.env.neighbours`), speeds the neighbours' speeds. :func:`build_inputs` turns
them into one :class:`cavshield.shield.mapping.ShieldInput` per slot, widened by the perception and V2V-age
bounds (:class:`cavshield.shield.uncertainty.UncertaintyBounds`; the model is in
:mod:`cavshield.env.safety.proven_shield`), with the declared bound of a leader whose fresh message is its own
(:func:`declared_leader_brake`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cavshield.env.compiled import resolve_backend
from cavshield.env.neighbours import Neighbours, gather
from cavshield.env.state import TrafficState
from cavshield.shield.actions import Behaviour
from cavshield.shield.mapping import ShieldInput
from cavshield.shield.params import ShieldParams
from cavshield.shield.reachability import Box, braking_travel
from cavshield.shield.safe_distance import leader_brake_bound
from cavshield.shield.uncertainty import UncertaintyBounds, own_gap_box

_KL, _CL, _CR, _ES = (int(b) for b in Behaviour)
#: Lane of each role relative to the vehicle's (source) lane.
_ROLE_OFFSET = np.array([0, -1, +1, -1, +1], dtype=np.int64)
#: Which roles are leaders (their gap shrinks when the ego's own position is over-estimated).
_ROLE_OFFSET_IS_LEADER = np.array([True, True, True, False, False])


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
    # The fields both paths share: road, commands, declared bounds, the own-speed error.
    common = dict(
        n_lanes=np.int64(neighbours.n_lanes),
        desired_accel=np.ascontiguousarray(np.asarray(desired_accel, dtype=np.float64)[:, :c]),
        brake_leader=brake_leader,
        speed_error=None if bounds.own_speed_error == 0 else np.float64(bounds.own_speed_error),
    )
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
            running=running,
            gap=Box(gap_lo, gap_hi),
            neighbour_speed=Box(v_lo, v_hi),
            proposed=proposed,
            follower_shielded=shielded,
            **common,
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
        running=running_code(state) if slots is None else np.ascontiguousarray(running_code(state)[:, :c]),
        gap=Box(gap_lo, gap_hi),
        neighbour_speed=Box(v_lo, v_hi),
        proposed=proposed,
        follower_shielded=shielded_followers(state, index) if params.shielded_followers else None,
        **common,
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
