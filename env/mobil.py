"""MOBIL lane-change decisions for human-driven vehicles, batched, as in highway-env.

MOBIL: A. Kesting, M. Treiber, D. Helbing, "General lane-changing model MOBIL for car-following
models", Transportation Research Record 1999, 86-94 (2007). A vehicle ``i`` changes to an adjacent
lane when

* safety: the new follower ``f'`` would not brake harder than ``b_safe``:
  ``a_IDM(f' behind i) >= -b_safe``;
* incentive: ``a_IDM(i behind p') - a_IDM(i behind p) + politeness * (Δa_f' + Δa_f) >= Δa_th``,
  with ``Δa_f' = a(f' behind i) - a(f' behind p')`` and ``Δa_f = a(f behind p) - a(f behind i)``
  (``p``/``f`` old leader/follower, ``p'``/``f'`` new ones).

Symbols → :class:`MOBILParams`: b_safe → ``max_braking_imposed``, politeness → ``politeness``,
Δa_th → ``min_accel_gain``. This is highway-env's ``IDMVehicle.mobil`` without routes (tested against it
on random neighbourhoods): accelerations are the unclipped IDM values with the deciding vehicle's IDM
parameters; a missing follower counts as acceleration 0, a missing leader as a free road; vehicles
slower than ``min_speed`` never change lane; when both sides are acceptable the right lane (lane + 1)
wins, because highway-env checks left then right and keeps the last accepted lane.

Decision timing: highway-env re-decides every ``LANE_CHANGE_DELAY = 1 s`` with a per-vehicle phase. We
decide every ``decision_interval`` with the phase given by the slot index (see ``env.simulator``), so a
decision costs O(N / steps per interval) per step.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from env.idm import IDMParams, centre_distance, idm_acceleration
from env.neighbours import Neighbours, gather
from env.state import TrafficState


@dataclasses.dataclass(frozen=True)
class MOBILParams:
    """MOBIL parameters; defaults are highway-env's ``IDMVehicle`` constants (v1.10)."""

    politeness: float = 0.0  # []
    """Weight of the followers' acceleration changes (``POLITENESS``), in [0, 1]."""
    min_accel_gain: float = 0.2  # [m/s^2]
    """Δa_th: smallest total acceleration advantage that triggers a change (``LANE_CHANGE_MIN_ACC_GAIN``)."""
    max_braking_imposed: float = 2.0  # [m/s^2]
    """b_safe: hardest braking a change may impose on the new follower (``LANE_CHANGE_MAX_BRAKING_IMPOSED``)."""
    decision_interval: float = 1.0  # [s]
    """Time between two lane-change decisions of one vehicle (``LANE_CHANGE_DELAY``)."""
    min_speed: float = 1.0  # [m/s]
    """Vehicles slower than this never start a lane change (highway-env: ``abs(speed) < 1``)."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"MOBILParams.{field.name} must be a finite number, got {value!r}")
        if not 0.0 <= self.politeness <= 1.0:
            raise ValueError(f"MOBILParams.politeness must be in [0, 1], got {self.politeness!r}")
        if self.decision_interval <= 0:
            raise ValueError(f"MOBILParams.decision_interval must be > 0, got {self.decision_interval!r}")
        for name in ("max_braking_imposed", "min_speed"):
            if getattr(self, name) < 0:
                raise ValueError(f"MOBILParams.{name} must be >= 0, got {getattr(self, name)!r}")


def _batched_slots(slots: np.ndarray, batch: int) -> np.ndarray:
    """Slot indices as an int64 ``(B, M)`` array (a ``(M,)`` array is used in every episode)."""
    slots = np.asarray(slots, dtype=np.int64)
    return np.broadcast_to(slots, (batch, slots.shape[-1])) if slots.ndim == 1 else slots


def _lane_column(array: np.ndarray, lane: np.ndarray) -> np.ndarray:
    """``array[b, m, lane[b, m]]`` for a ``(B, M, K)`` array and a ``(B, M)`` lane index (clipped)."""
    k = np.clip(lane, 0, array.shape[-1] - 1)
    return np.take_along_axis(array, k[..., None], axis=-1)[..., 0]


def mobil_accepts(state: TrafficState, neighbours: Neighbours, slots: np.ndarray, target_lane: np.ndarray,
                  desired_speed: np.ndarray, idm: IDMParams, mobil: MOBILParams) -> np.ndarray:
    """Whether MOBIL accepts moving vehicles ``slots`` into ``target_lane`` (module docstring).

    Args:
        state: state before the decision.
        neighbours: :func:`env.neighbours.find_neighbours` of ``state``.
        slots: int ``(B, M)`` slot indices of the deciding vehicles (or ``(M,)``: the same in every episode).
        target_lane: int ``(B, M)`` candidate lane of each deciding vehicle (must exist on the road).
        desired_speed: float ``(B, N)`` effective desired speed of every vehicle (speed-limit clipped). [m/s]
        idm: IDM parameters used for every acceleration.
        mobil: MOBIL parameters.

    Returns:
        bool ``(B, M)``: safety and incentive criteria both hold (the speed rule is not applied here).
    """
    speed, length, v0 = state.speed, state.length, desired_speed
    slots = _batched_slots(slots, speed.shape[0])
    ego_speed = np.take_along_axis(speed, slots, 1)
    ego_length = np.take_along_axis(length, slots, 1)
    ego_v0 = np.take_along_axis(v0, slots, 1)
    own_lane = np.take_along_axis(state.lane, slots, 1)

    def lane_data(lane):
        def column(table):
            return _lane_column(np.take_along_axis(table, slots[..., None], 1), lane)
        return (column(neighbours.leader_index), column(neighbours.leader_gap),
                column(neighbours.follower_index), column(neighbours.follower_gap))

    def acc(ego, ego_gap_speed, ego_gap_v0, distance, front_speed):
        """a_IDM of a (possibly missing: index -1 → 0) vehicle."""
        value = idm_acceleration(ego_gap_speed, ego_gap_v0, distance, front_speed, idm)
        return np.where(ego >= 0, value, 0.0)

    # New lane: preceding p', following f'.
    p_new, gap_p_new, f_new, gap_f_new = lane_data(target_lane)
    # Old lane: preceding p, following f.
    p_old, gap_p_old, f_old, gap_f_old = lane_data(own_lane)

    def dist_to_ego_front(lead, gap):
        """Centre distance from the ego to its leader ``lead`` (inf if none)."""
        return np.where(lead >= 0, centre_distance(gap, ego_length, gather(length, lead, 0.0)), np.inf)

    def dist_behind(follow, gap):
        """Centre distance from follower ``follow`` to the ego."""
        return centre_distance(gap, gather(length, follow, 0.0), ego_length)

    speed_p_new = gather(speed, p_new, 0.0)
    speed_p_old = gather(speed, p_old, 0.0)
    speed_f_new, v0_f_new = gather(speed, f_new, 0.0), gather(v0, f_new, 1.0)
    speed_f_old, v0_f_old = gather(speed, f_old, 0.0), gather(v0, f_old, 1.0)

    d_ego_p_new = dist_to_ego_front(p_new, gap_p_new)
    d_ego_p_old = dist_to_ego_front(p_old, gap_p_old)
    d_fnew_ego = dist_behind(f_new, gap_f_new)
    d_fold_ego = dist_behind(f_old, gap_f_old)

    new_following_a = acc(f_new, speed_f_new, v0_f_new, d_fnew_ego + d_ego_p_new, speed_p_new)
    new_following_pred_a = acc(f_new, speed_f_new, v0_f_new, d_fnew_ego, ego_speed)
    safe = ~(new_following_pred_a < -mobil.max_braking_imposed)

    self_pred_a = idm_acceleration(ego_speed, ego_v0, d_ego_p_new, speed_p_new, idm)
    self_a = idm_acceleration(ego_speed, ego_v0, d_ego_p_old, speed_p_old, idm)
    old_following_a = acc(f_old, speed_f_old, v0_f_old, d_fold_ego, ego_speed)
    old_following_pred_a = acc(f_old, speed_f_old, v0_f_old, d_fold_ego + d_ego_p_old, speed_p_old)
    gain = self_pred_a - self_a + mobil.politeness * (
        new_following_pred_a - new_following_a + old_following_pred_a - old_following_a)
    incentive = ~(gain < mobil.min_accel_gain)
    return safe & incentive


def mobil_decision(state: TrafficState, neighbours: Neighbours, slots: np.ndarray, n_lanes: int,
                   desired_speed: np.ndarray, idm: IDMParams, mobil: MOBILParams) -> np.ndarray:
    """Lane offset int64 ``(B, M)`` chosen by MOBIL for vehicles ``slots``: -1 (left), 0, +1 (right).

    Only vehicles that are valid, not changing lane and at least ``min_speed`` fast may change; a lane
    must exist; right wins over left when both are accepted (highway-env's order).
    """
    slots = _batched_slots(slots, state.s.shape[0])
    lane = np.take_along_axis(state.lane, slots, 1)
    may_change = (np.take_along_axis(state.valid, slots, 1)
                  & (np.take_along_axis(state.target_lane, slots, 1) == lane)
                  & ~(np.abs(np.take_along_axis(state.speed, slots, 1)) < mobil.min_speed))
    left_ok = may_change & (lane - 1 >= 0) & mobil_accepts(
        state, neighbours, slots, lane - 1, desired_speed, idm, mobil)
    right_ok = may_change & (lane + 1 < n_lanes) & mobil_accepts(
        state, neighbours, slots, lane + 1, desired_speed, idm, mobil)
    return np.where(right_ok, 1, np.where(left_ok, -1, 0)).astype(np.int64)
