"""Batched leader / follower queries in every lane of the ring road, with wrap-around.

Lane occupancy: lane ``k`` is occupied by every valid vehicle with ``lane == k`` or ``target_lane == k``
(a vehicle changing lane occupies both lanes). Every valid vehicle gets, for every lane ``k`` (occupied
by it or not, i.e. its position projected on lane ``k``), its immediate leader and follower among the
*other* occupants of lane ``k``.

Order on the ring: vehicles are totally ordered by ``(s, slot index)`` (ties in ``s`` broken by the slot
index), cyclically. The leader of ``i`` in lane ``k`` is the next occupant after ``i`` in that cyclic
order, the follower the previous one; a vehicle is never its own neighbour, so a lane with only ``i``
in it gives no neighbour (index -1, gap +inf). With one other occupant ``j``, ``j`` is both leader and
follower (the ring wraps).

Geometry (bumper-to-bumper, DESIGN.md)::

    follower --->   gap_f   i --->   gap_l   leader --->
    gap_l = (s_leader - s_i) mod L - (len_leader + len_i) / 2
    gap_f = (s_i - s_follower) mod L - (len_i + len_follower) / 2

where the "mod L" is taken in the cyclic order above (a leader that sorts after ``i`` is ahead by
``s_leader - s_i >= 0``; one reached by wrapping is ahead by ``s_leader - s_i + L > 0``). Negative gaps
mean overlapping footprints.

Algorithm (no Python loop over vehicles): one stable ``argsort`` of ``s`` per episode gives every
vehicle its rank; for every lane, a reversed running minimum (``np.minimum.accumulate``) over the
occupancy mask in rank order gives "the next occupied rank at or after r", a running maximum gives
"the previous occupied rank at or before r"; the first / last occupied rank handles the wrap. Cost
O(B N log N + B K N).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from env.state import TrafficState

#: Sentinel index meaning "no neighbour".
NO_VEHICLE = -1


@dataclasses.dataclass(frozen=True)
class Neighbours:
    """Leader and follower of every vehicle in every lane; all fields ``(B, N, K)``.

    Fields:
        leader_index: int64, slot of the immediate leader in lane ``k``, ``-1`` if none.
        leader_gap: float64, bumper-to-bumper headway from ``i``'s front bumper to the leader's rear
            bumper, ``+inf`` if none. [m]
        follower_index: int64, slot of the immediate follower in lane ``k``, ``-1`` if none.
        follower_gap: float64, headway from the follower's front bumper to ``i``'s rear bumper, ``+inf``
            if none. [m]
        occupies: bool, vehicle ``i`` occupies lane ``k`` (``lane == k`` or ``target_lane == k``, valid).
    """

    leader_index: np.ndarray
    leader_gap: np.ndarray
    follower_index: np.ndarray
    follower_gap: np.ndarray
    occupies: np.ndarray

    @property
    def n_lanes(self) -> int:
        """Number of lanes ``K``."""
        return int(self.leader_index.shape[-1])


def lane_occupancy(state: TrafficState, n_lanes: int) -> np.ndarray:
    """bool ``(B, N, K)``: vehicle ``i`` is valid and occupies lane ``k`` (its lane or target lane)."""
    lanes = np.arange(n_lanes, dtype=np.int64)
    in_lane = state.lane[..., None] == lanes
    in_target = state.target_lane[..., None] == lanes
    return (in_lane | in_target) & state.valid[..., None]


def find_neighbours(state: TrafficState, n_lanes: int) -> Neighbours:
    """Immediate leader and follower of every vehicle in every lane (see the module docstring).

    Args:
        state: batched traffic state; ``s`` must lie in ``[0, road_length)``.
        n_lanes: number of lanes ``K >= 1``.

    Returns:
        :class:`Neighbours` with ``(B, N, K)`` arrays; invalid vehicles get ``-1`` / ``+inf`` rows.
    """
    if isinstance(n_lanes, bool) or not isinstance(n_lanes, (int, np.integer)) or n_lanes < 1:
        raise ValueError(f"find_neighbours: n_lanes must be an int >= 1, got {n_lanes!r}")
    batch, n_vehicles = state.s.shape
    occupies = lane_occupancy(state, n_lanes)  # (B, N, K)
    if n_vehicles == 0:
        empty_i = np.full((batch, 0, n_lanes), NO_VEHICLE, dtype=np.int64)
        empty_g = np.full((batch, 0, n_lanes), np.inf)
        return Neighbours(empty_i, empty_g, empty_i.copy(), empty_g.copy(), occupies)

    # Rank of every vehicle in the (s, slot) order; invalid slots sort last and never occupy a lane.
    sort_key = np.where(state.valid, state.s, np.inf)
    order = np.argsort(sort_key, axis=1, kind="stable")  # (B, N): slot at each rank
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(n_vehicles, dtype=np.int64)[None, :].repeat(batch, 0), axis=1)

    # Occupancy in rank order, lanes first: (B, K, N).
    occ_ranked = np.take_along_axis(occupies, order[:, :, None], axis=1).transpose(0, 2, 1)
    ranks = np.arange(n_vehicles, dtype=np.int64)
    big = np.int64(n_vehicles)  # "none" for the running minimum
    # next_at_or_after[r] = min{r' >= r : occupied}; prev_at_or_before[r] = max{r' <= r : occupied}.
    candidates_min = np.where(occ_ranked, ranks, big)
    next_at_or_after = np.minimum.accumulate(candidates_min[..., ::-1], axis=-1)[..., ::-1]
    candidates_max = np.where(occ_ranked, ranks, np.int64(-1))
    prev_at_or_before = np.maximum.accumulate(candidates_max, axis=-1)
    first_occupied = next_at_or_after[..., :1]  # (B, K, 1), == big if the lane is empty
    last_occupied = prev_at_or_before[..., -1:]  # (B, K, 1), == -1 if empty

    # Strictly after / before each rank r (shift by one).
    next_strict = np.concatenate([next_at_or_after[..., 1:], np.full_like(first_occupied, big)], axis=-1)
    prev_strict = np.concatenate([np.full_like(last_occupied, -1), prev_at_or_before[..., :-1]], axis=-1)
    leader_wraps = next_strict == big
    follower_wraps = prev_strict == -1
    leader_rank = np.where(leader_wraps, first_occupied, next_strict)
    follower_rank = np.where(follower_wraps, last_occupied, prev_strict)
    # No neighbour: the lane is empty, or the wrap comes back to the vehicle itself (only occupant).
    leader_none = (leader_rank == big) | (leader_rank == ranks)
    follower_none = (follower_rank == -1) | (follower_rank == ranks)

    # Back from "per rank" to "per slot": gather at each vehicle's own rank. -> (B, N, K)
    rank_idx = np.broadcast_to(rank[:, None, :], (batch, n_lanes, n_vehicles))

    def per_slot(values: np.ndarray) -> np.ndarray:
        return np.take_along_axis(values, rank_idx, axis=-1).transpose(0, 2, 1)

    leader_rank_s = per_slot(leader_rank)
    follower_rank_s = per_slot(follower_rank)
    leader_none_s = per_slot(leader_none) | ~state.valid[:, :, None]
    follower_none_s = per_slot(follower_none) | ~state.valid[:, :, None]
    leader_wraps_s = per_slot(leader_wraps)
    follower_wraps_s = per_slot(follower_wraps)

    bidx = np.arange(batch)[:, None, None]
    leader_slot = order[bidx, np.clip(leader_rank_s, 0, n_vehicles - 1)]
    follower_slot = order[bidx, np.clip(follower_rank_s, 0, n_vehicles - 1)]

    length = state.road_length[:, None, None]
    s_i = state.s[:, :, None]
    len_i = state.length[:, :, None]
    s_leader = state.s[bidx, leader_slot]
    len_leader = state.length[bidx, leader_slot]
    s_follower = state.s[bidx, follower_slot]
    len_follower = state.length[bidx, follower_slot]
    ahead = s_leader - s_i + np.where(leader_wraps_s, length, 0.0)
    behind = s_i - s_follower + np.where(follower_wraps_s, length, 0.0)
    leader_gap = np.where(leader_none_s, np.inf, ahead - (len_leader + len_i) / 2)
    follower_gap = np.where(follower_none_s, np.inf, behind - (len_i + len_follower) / 2)
    leader_index = np.where(leader_none_s, NO_VEHICLE, leader_slot).astype(np.int64)
    follower_index = np.where(follower_none_s, NO_VEHICLE, follower_slot).astype(np.int64)
    return Neighbours(leader_index=leader_index, leader_gap=leader_gap, follower_index=follower_index,
                      follower_gap=follower_gap, occupies=occupies)


def gather(values: np.ndarray, index: np.ndarray, fill: float = np.nan) -> np.ndarray:
    """``values[b, index[b, ...]]`` for a ``(B, N)`` field and a ``(B, ...)`` slot index; ``fill`` where -1.

    Used to read a neighbour's speed, length, ... (e.g. ``gather(state.speed, nb.leader_index)``).
    """
    batch, n_vehicles = values.shape
    bidx = np.arange(batch).reshape((batch,) + (1,) * (index.ndim - 1))
    out = values[bidx, np.clip(index, 0, max(n_vehicles - 1, 0))]
    return np.where(index >= 0, out, fill)
