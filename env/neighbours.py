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

Geometry (bumper-to-bumper, ``docs/design.md``)::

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
O(B N log N + B K N), all flat gathers and integer arithmetic.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cavshield.env.compiled import backend_of, compile_kernel, resolve_backend
from cavshield.env.state import TrafficState

#: Sentinel index meaning "no neighbour".
NO_VEHICLE = -1


def _sweep_py(
    b, order, wrap_rank, upcoming, leaders, valid, s, length, ring, occupies, out_index, out_gap
):  # pragma: no cover - compiled by numba
    """One sweep of :func:`_kernel` over the ranks of episode ``b``: for ``leaders`` from the last rank down,
    the neighbour is the next occupied rank after r (else ``wrap_rank[k]``, the first); otherwise from the
    first rank up, the previous occupied rank (else the last). Gap = s_front − s_rear (+ ring if it wraps)
    − (l_front + l_rear) / 2, the front being the leader, or ``i`` itself for a follower."""
    n, n_lanes = order.shape[0], upcoming.shape[0]
    for k in range(n_lanes):
        upcoming[k] = -1
    for step in range(n):
        r = n - 1 - step if leaders else step
        i = order[r]
        for k in range(n_lanes):
            out_index[b, i, k] = -1
            out_gap[b, i, k] = np.inf
            if valid[b, i] and wrap_rank[k] >= 0:
                wraps = upcoming[k] < 0
                other_rank = wrap_rank[k] if wraps else upcoming[k]
                if other_rank != r:
                    j = order[other_rank]
                    front, rear = (j, i) if leaders else (i, j)
                    out_index[b, i, k] = j
                    out_gap[b, i, k] = (
                        s[b, front] - s[b, rear] + (ring if wraps else 0.0) - (length[b, front] + length[b, rear]) / 2
                    )
        for k in range(n_lanes):
            if occupies[b, i, k]:
                upcoming[k] = r


_sweep = compile_kernel(_sweep_py)


def _kernel(
    s,
    lane,
    target,
    valid,
    length,
    road_length,
    n_lanes,
    leader_index,
    leader_gap,
    follower_index,
    follower_gap,
    occupies,
):  # pragma: no cover - compiled by numba
    """Compiled neighbour search, one episode at a time: stable insertion sort, then a backward sweep
    (leaders) and a forward sweep (followers) over the ranks, all lanes at once.

    The float expressions are written in the same order as the numpy path so that results are
    bit-identical (numba does not use fast-math here).
    """
    batch, n = s.shape
    key = np.empty(n)
    order = np.empty(n, np.int64)
    first = np.empty(n_lanes, np.int64)
    last = np.empty(n_lanes, np.int64)
    upcoming = np.empty(n_lanes, np.int64)
    for b in range(batch):
        # Stable insertion sort of (key, slot): ties stay in slot order; N is a few dozen.
        for i in range(n):
            value = s[b, i] if valid[b, i] else np.inf
            for k in range(n_lanes):
                occupies[b, i, k] = valid[b, i] and (lane[b, i] == k or target[b, i] == k)
            pos = i
            while pos > 0 and key[pos - 1] > value:
                key[pos] = key[pos - 1]
                order[pos] = order[pos - 1]
                pos -= 1
            key[pos] = value
            order[pos] = i
        ring = road_length[b]
        # First / last occupied rank of every lane (for the wrap-around).
        for k in range(n_lanes):
            first[k] = -1
            last[k] = -1
        for r in range(n):
            j = order[r]
            for k in range(n_lanes):
                if occupies[b, j, k]:
                    if first[k] < 0:
                        first[k] = r
                    last[k] = r
        # Backward sweep: the leader is the next occupied rank strictly after r (else wrap to the first).
        _sweep(b, order, first, upcoming, True, valid, s, length, ring, occupies, leader_index, leader_gap)
        # Forward sweep: the follower is the previous occupied rank strictly before r (else wrap to the last).
        _sweep(b, order, last, upcoming, False, valid, s, length, ring, occupies, follower_index, follower_gap)


_numba_kernel = compile_kernel(_kernel)  # optional; the numpy path is the reference

#: Backend used when ``find_neighbours(..., backend=None)``: numba when installed, else numpy.
DEFAULT_BACKEND = backend_of(_numba_kernel)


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


def find_neighbours(state: TrafficState, n_lanes: int, backend: str | None = None) -> Neighbours:
    """Immediate leader and follower of every vehicle in every lane (see the module docstring).

    Args:
        state: batched traffic state; ``s`` must lie in ``[0, road_length)``.
        n_lanes: number of lanes ``K >= 1``.
        backend: ``"numba"`` (compiled kernel), ``"numpy"`` (pure numpy) or None for
            :data:`DEFAULT_BACKEND`. Both give bit-identical results (tested).

    Returns:
        :class:`Neighbours` with ``(B, N, K)`` arrays; invalid vehicles get ``-1`` / ``+inf`` rows.
    """
    if isinstance(n_lanes, bool) or not isinstance(n_lanes, (int, np.integer)) or n_lanes < 1:
        raise ValueError(f"find_neighbours: n_lanes must be an int >= 1, got {n_lanes!r}")
    backend = resolve_backend("find_neighbours", backend, _numba_kernel)
    batch, n = state.s.shape
    k_lanes = int(n_lanes)
    if n == 0:
        empty_i = np.full((batch, 0, k_lanes), NO_VEHICLE, dtype=np.int64)
        empty_g = np.full((batch, 0, k_lanes), np.inf)
        return Neighbours(empty_i, empty_g, empty_i.copy(), empty_g.copy(), np.zeros((batch, 0, k_lanes), bool))
    if backend == "numba":
        shape = (batch, n, k_lanes)
        out_li, out_fi = np.empty(shape, np.int64), np.empty(shape, np.int64)
        out_lg, out_fg = np.empty(shape), np.empty(shape)
        occupies = np.empty(shape, np.bool_)
        _numba_kernel(
            np.ascontiguousarray(state.s, np.float64),
            np.ascontiguousarray(state.lane, np.int64),
            np.ascontiguousarray(state.target_lane, np.int64),
            np.ascontiguousarray(state.valid, np.bool_),
            np.ascontiguousarray(state.length, np.float64),
            np.ascontiguousarray(state.road_length, np.float64),
            k_lanes,
            out_li,
            out_lg,
            out_fi,
            out_fg,
            occupies,
        )
        return Neighbours(out_li, out_lg, out_fi, out_fg, occupies)
    return _find_neighbours_numpy(state, k_lanes)


def _find_neighbours_numpy(state: TrafficState, k_lanes: int) -> Neighbours:
    """The pure-numpy implementation of :func:`find_neighbours` (``n >= 1``)."""
    batch, n = state.s.shape
    # Layout note: numpy is slow on (B, N, K) broadcasts (inner loops of length K = 3) and on np.where;
    # the work is done in rank space with shape (N, K, B) (B innermost) using integer arithmetic, and
    # only the final gathers produce the (B, N, K) contract arrays.
    b_idx = np.arange(batch, dtype=np.int64)
    k_idx = np.arange(k_lanes, dtype=np.int64)
    lanes = k_idx[:, None, None]
    occ_k = ((state.lane[None] == lanes) | (state.target_lane[None] == lanes)) & state.valid[None]  # (K, B, N)

    # Ranks in the (s, slot) order; invalid slots sort last (key +inf).
    sort_key = np.where(state.valid, state.s, np.inf)
    order = np.argsort(sort_key, axis=1, kind="stable")  # (B, N): slot at each rank
    rank = np.empty((batch, n), dtype=np.int64)
    rank.ravel()[(order + (b_idx * n)[:, None]).ravel()] = np.tile(np.arange(n, dtype=np.int64), batch)
    n_valid = state.valid.sum(axis=1)  # (B,)

    # Occupancy in rank space: occ_r[r, k, b] = occ_k[k, b, order[b, r]].
    gather_occ = order.T[:, None, :] + (k_idx * (batch * n))[None, :, None] + (b_idx * n)[None, None, :]
    occ_r = occ_k.ravel()[gather_occ].astype(np.int64)  # (N, K, B) 0/1
    r_col = np.arange(n, dtype=np.int64)[:, None, None]  # (N, 1, 1)
    big = np.int64(n)  # rank "none"
    # next_at_or_after[r] = min{r' >= r occupied} (n if none); prev_at_or_before[r] = max{r' <= r occupied} (-1).
    next_incl = np.minimum.accumulate((big - occ_r * (big - r_col))[::-1], axis=0)[::-1]
    prev_incl = np.maximum.accumulate(occ_r * (r_col + 1) - 1, axis=0)
    next_strict = np.concatenate([next_incl[1:], np.full((1, k_lanes, batch), big)], axis=0)
    prev_strict = np.concatenate([np.full((1, k_lanes, batch), -1, dtype=np.int64), prev_incl[:-1]], axis=0)
    leader_wraps = next_strict == big
    follower_wraps = prev_strict == -1
    leader_rank = next_strict - leader_wraps * (big - next_incl[:1])  # wrap: the first occupied rank
    follower_rank = prev_strict + follower_wraps * (prev_incl[-1:] + 1)  # wrap: the last occupied rank
    # None: empty lane, the wrap returns to the vehicle itself, or the query vehicle is invalid.
    query_invalid = r_col >= n_valid[None, None, :]  # (N, 1, B)
    leader_none = (leader_rank == big) | (leader_rank == r_col) | query_invalid
    follower_none = (follower_rank < 0) | (follower_rank == r_col) | query_invalid
    leader_rank = leader_rank + leader_none * (big - leader_rank)
    follower_rank = follower_rank + follower_none * (big - follower_rank)

    # Per-rank fields with a sentinel rank n (slot -1, s = +inf, length 0).
    stride = n + 1
    order_ext = np.concatenate([order, np.full((batch, 1), NO_VEHICLE, dtype=np.int64)], axis=1).ravel()
    s_sorted = np.concatenate([np.take_along_axis(state.s, order, 1), np.full((batch, 1), np.inf)], axis=1)
    len_sorted = np.concatenate([np.take_along_axis(state.length, order, 1), np.zeros((batch, 1))], axis=1)
    s_flat, len_flat = s_sorted.ravel(), len_sorted.ravel()
    row_ext = (b_idx * stride)[None, None, :]
    lead_at = leader_rank + row_ext
    follow_at = follower_rank + row_ext
    s_i = s_sorted[:, :n].T[:, None, :]  # (N, 1, B)
    len_i = len_sorted[:, :n].T[:, None, :]
    ring = state.road_length[None, None, :]
    leader_gap_r = s_flat[lead_at] - s_i + leader_wraps * ring - (len_flat[lead_at] + len_i) / 2
    follower_gap_r = s_i - s_flat[follow_at] + follower_wraps * ring - (len_i + len_flat[follow_at]) / 2
    # s_flat is +inf at the sentinel: "none" gaps are +inf (inf - inf cannot occur: s_i is finite for
    # valid queries; invalid queries are fixed below).
    leader_gap_r = np.where(leader_none, np.inf, leader_gap_r)
    follower_gap_r = np.where(follower_none, np.inf, follower_gap_r)

    # Per slot: out[b, i, k] = table[rank[b, i], k, b].
    to_slot = rank[:, :, None] * (k_lanes * batch) + (k_idx * batch)[None, None, :] + b_idx[:, None, None]
    return Neighbours(
        leader_index=order_ext[lead_at.ravel()[to_slot]],
        leader_gap=leader_gap_r.ravel()[to_slot],
        follower_index=order_ext[follow_at.ravel()[to_slot]],
        follower_gap=follower_gap_r.ravel()[to_slot],
        occupies=np.ascontiguousarray(occ_k.transpose(1, 2, 0)),
    )


def gather(values: np.ndarray, index: np.ndarray, fill: float = np.nan) -> np.ndarray:
    """``values[b, index[b, ...]]`` for a ``(B, N)`` field and a ``(B, ...)`` slot index; ``fill`` where -1.

    Used to read a neighbour's speed, length, ... (e.g. ``gather(state.speed, nb.leader_index)``).
    """
    batch, n_vehicles = values.shape
    if n_vehicles == 0:
        return np.full(index.shape, fill)
    row = (np.arange(batch, dtype=np.int64) * n_vehicles).reshape((batch,) + (1,) * (index.ndim - 1))
    out = values.ravel()[np.maximum(index, 0) + row]
    return np.where(index >= 0, out, fill)
