"""Batched collision detection between vehicle footprints, and the CAV-at-fault rule.

Footprints are rectangles ``length × width`` aligned with the road in the Frenet frame, centred at
``(s, d)`` (the heading of a lane change, a few degrees, is neglected). Two vehicles collide when the
rectangles overlap with positive area::

    |Δs|_ring < (L_i + L_j) / 2   and   |d_i - d_j| < (W_i + W_j) / 2

where ``|Δs|_ring`` is the forward distance along the ring from the rear vehicle's centre to the front
one's (the cyclic order of :mod:`cavshield.env.neighbours`). Touching is not a collision.

Search without an O(N²) pair table: if widths do not exceed the lane width, overlapping vehicles
share a lane (lanes are ``w`` apart and a vehicle spans at most the lanes it occupies), and every
vehicle between them in that lane's cyclic order is also within ``(L_i + L_max) / 2`` ahead. So from
each vehicle we walk its leader chain in every lane it occupies while the centre distance is below
``(L_i + L_max) / 2``; the walk is a loop over chain depth (usually 1-2), vectorised over (B, N, K).

Fault (documented choice): in a colliding pair the rear vehicle is at fault, unless the front vehicle
was cutting in — changing lane into a lane the rear vehicle was driving in while the rear one was not
itself changing lane — then the front vehicle is at fault. ``cav_at_fault`` flags CAVs at fault.

With the RSS responsibility state (``responsible``, :class:`cavshield.env.safety.responsibility.CutInResponsibility`)
the cut-in test is the pair's state instead: the front vehicle is at fault iff it entered the rear one's
lane inside the rear one's safe distance and the distance has not been restored since (also after its
lane change completed); the rear one is then not at fault as long as it brakes (``proper``: its proper
response), else both are. Pairs in ``excused`` (the start state put them inside the safe distance, or they
were revealed when the vehicle between left the lane or was driven through: ``inherited`` / ``revealed`` of
the responsibility state) have nobody responsible for the danger: the rear vehicle is not at fault as long
as it brakes, the front one is not at fault. A rear vehicle that changes lane into the lane the front one
keeps moved sideways into it and is at fault (also when it is slower: the front one passed it in its own
lane while the rear one was not yet across). A rear vehicle responsible towards the front one (a *flipped*
pair, ``responsible[b, rear, front]``: it cut in ahead of the faster one, which then passed it alongside) is at
fault, the front one only if it was not braking. Otherwise a front vehicle faster than the rear one in an
overlapping pair (faster over the step: ``mean_speed``) arrived from behind within the step (it overtook into the other, or passed through it: this
simulator does not stop colliding vehicles), so it is the striking vehicle and at fault alone.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cavshield.env.compiled import backend_of, compile_kernel, resolve_backend
from cavshield.env.neighbours import Neighbours
from cavshield.env.state import LANE_WIDTH, TrafficState


@dataclasses.dataclass(frozen=True)
class Collisions:
    """Collision flags, all ``(B, N)`` bool.

    Fields:
        collided: the vehicle's footprint overlaps another one.
        at_fault: it is at fault in at least one of its collisions (module docstring).
        cav_at_fault: ``at_fault & is_cav``.
    """

    collided: np.ndarray
    at_fault: np.ndarray
    cav_at_fault: np.ndarray


def detect_collisions(
    state: TrafficState,
    neighbours: Neighbours,
    lane_width: float = LANE_WIDTH,
    backend: str | None = None,
    responsible: np.ndarray | None = None,
    proper: np.ndarray | None = None,
    excused: np.ndarray | None = None,
    mean_speed: np.ndarray | None = None,
) -> Collisions:
    """Overlapping footprints and fault (module docstring), using the neighbour table of ``state``.

    Args:
        state: traffic state (widths must not exceed ``lane_width``).
        neighbours: :func:`cavshield.env.neighbours.find_neighbours` of the same state.
        lane_width: lane width w [m].
        backend: ``"numba"`` (compiled chain walk), ``"numpy"`` or None (numba when installed); same result.
        responsible: optional bool ``(B, N, N)`` ``[episode, front, rear]`` RSS cut-in responsibility
            (module docstring); None: the stateless cut-in rule.
        proper: bool ``(B, N)``, the vehicle brakes (its proper response); required with ``responsible``.
        excused: optional bool ``(B, N, N)`` ``[episode, front, rear]``, pairs inside the safe distance that nobody
            is responsible for (module docstring); only with ``responsible``. None: no such pair.
        mean_speed: optional float ``(B, N)``, each vehicle's distance covered in the step over dt [m/s]: the
            came-from-behind rule compares these (which one closed the gap during the step) instead of the
            speeds at its end (a rear vehicle that braked hard while ramming can end slower than the front one).
    """
    use_resp = responsible is not None
    if use_resp:
        responsible = np.asarray(responsible, dtype=bool)
        if responsible.shape != state.shape + state.shape[1:] or proper is None:
            raise ValueError(
                f"detect_collisions: responsible must have shape {state.shape + state.shape[1:]} and comes with proper"
            )
        proper = np.asarray(proper, dtype=bool)
        if excused is None:
            excused = np.zeros_like(responsible)
        excused = np.asarray(excused, dtype=bool)
        if excused.shape != responsible.shape:
            raise ValueError(f"detect_collisions: excused must have shape {responsible.shape}")
    elif excused is not None:
        raise ValueError("detect_collisions: excused needs responsible and proper")
    compared = state.speed if mean_speed is None else np.asarray(mean_speed, dtype=np.float64)
    if compared.shape != state.shape:
        raise ValueError(f"detect_collisions: mean_speed must have shape {state.shape}")
    backend = resolve_backend("detect_collisions", backend, _collision_kernel)
    batch, n_vehicles = state.s.shape
    collided = np.zeros((batch, n_vehicles), dtype=bool)
    at_fault = np.zeros((batch, n_vehicles), dtype=bool)
    if n_vehicles == 0 or not state.valid.any():
        return Collisions(collided, at_fault, at_fault.copy())
    if np.any(state.width[state.valid] > lane_width):
        raise ValueError("detect_collisions: vehicle widths must not exceed the lane width")
    if backend == "numba":
        _collision_kernel(
            compared,
            state.s,
            state.d,
            state.length,
            state.width,
            state.lane,
            state.target_lane,
            state.valid,
            neighbours.leader_index,
            neighbours.leader_gap,
            neighbours.occupies,
            collided,
            at_fault,
            use_resp,
            responsible if use_resp else np.zeros((1, 1, 1), dtype=bool),
            proper if use_resp else np.zeros((1, 1), dtype=bool),
            excused if use_resp else np.zeros((1, 1, 1), dtype=bool),
        )
        return Collisions(collided, at_fault, at_fault & state.is_cav)
    n_lanes = neighbours.n_lanes
    bidx = np.arange(batch)[:, None, None]
    lane_idx = np.arange(n_lanes)[None, None, :]
    max_length = np.max(np.where(state.valid, state.length, 0.0), axis=1)[:, None, None]  # (B, 1, 1)
    length_i = state.length[:, :, None]
    width_i = state.width[:, :, None]
    d_i = state.d[:, :, None]
    reach = (length_i + max_length) / 2  # no overlap possible beyond this centre distance

    current = neighbours.leader_index  # (B, N, K)
    # centre distance from i to its leader: gap + (L_i + L_j) / 2
    distance = neighbours.leader_gap + (length_i + state.length[bidx, np.maximum(current, 0)]) / 2
    active = neighbours.occupies & (current >= 0) & (distance < reach)
    self_index = np.arange(n_vehicles)[None, :, None]
    rear_changing = state.target_lane != state.lane
    while active.any():
        j = np.maximum(current, 0)
        overlap = (
            active
            & (distance < (length_i + state.length[bidx, j]) / 2)
            & (np.abs(d_i - state.d[bidx, j]) < (width_i + state.width[bidx, j]) / 2)
        )
        if overlap.any():
            b, i, k = np.nonzero(overlap)
            front = current[b, i, k]
            collided[b, i] = True
            collided[b, front] = True
            # Cut-in: the front vehicle changes into a lane the rear one drives in; the rear one does not change.
            front_cuts_in = (
                (state.target_lane[b, front] != state.lane[b, front])
                & (
                    (state.target_lane[b, front] == state.lane[b, i])
                    | (state.target_lane[b, front] == state.target_lane[b, i])
                )
                & ~rear_changing[b, i]
            )
            rear_fault = ~front_cuts_in
            if use_resp:
                # The rear one changes into the lane the front one keeps: it moved sideways into it.
                sideways = (
                    rear_changing[b, i]
                    & (state.target_lane[b, front] == state.lane[b, front])
                    & (state.target_lane[b, i] == state.lane[b, front])
                )
                # The rear one had cut in ahead of the front one, which then passed it alongside (a flipped pair).
                flipped = responsible[b, i, front]
                overtook = (compared[b, front] > compared[b, i]) & ~sideways & ~flipped  # the front came from behind
                front_cuts_in = responsible[b, front, i] | overtook | (flipped & ~proper[b, front])
                covered = responsible[b, front, i] | excused[b, front, i]
                rear_fault = sideways | flipped | (~overtook & (~covered | ~proper[b, i]))
            at_fault[b[front_cuts_in], front[front_cuts_in]] = True
            at_fault[b[rear_fault], i[rear_fault]] = True
        # Next vehicle of the chain in lane k: the leader of j in lane k.
        nxt = neighbours.leader_index[bidx, j, lane_idx]
        step_gap = neighbours.leader_gap[bidx, j, lane_idx]
        nxt_len = state.length[bidx, np.maximum(nxt, 0)]
        distance = distance + step_gap + (state.length[bidx, j] + nxt_len) / 2
        current = nxt
        active = active & (current >= 0) & (current != self_index) & (distance < reach)
    at_fault &= state.valid
    return Collisions(collided & state.valid, at_fault, at_fault & state.is_cav)


def _collision_kernel_py(
    speed,
    s,
    d,
    length,
    width,
    lane,
    target,
    valid,
    lead_i,
    lead_g,
    occupies,
    collided,
    at_fault,
    use_resp,
    resp,
    proper,
    excused,
):  # pragma: no cover - compiled by numba
    """Compiled chain walk: the numpy algorithm above, one (episode, vehicle, lane) at a time."""
    n_batch, n_vehicles, n_lanes = lead_i.shape
    for b in range(n_batch):
        max_length = 0.0
        for i in range(n_vehicles):
            if valid[b, i] and length[b, i] > max_length:
                max_length = length[b, i]
        for i in range(n_vehicles):
            if not valid[b, i]:
                continue
            reach = (length[b, i] + max_length) / 2
            rear_changing = target[b, i] != lane[b, i]
            for k in range(n_lanes):
                if not occupies[b, i, k]:
                    continue
                cur = lead_i[b, i, k]
                if cur < 0:
                    continue
                distance = lead_g[b, i, k] + (length[b, i] + length[b, cur]) / 2
                while cur >= 0 and distance < reach:
                    if (
                        distance < (length[b, i] + length[b, cur]) / 2
                        and abs(d[b, i] - d[b, cur]) < (width[b, i] + width[b, cur]) / 2
                    ):
                        collided[b, i] = True
                        collided[b, cur] = True
                        front_target = target[b, cur]
                        cuts_in = (
                            (front_target != lane[b, cur])
                            and (front_target == lane[b, i] or front_target == target[b, i])
                            and not rear_changing
                        )
                        rear_fault = not cuts_in
                        if use_resp:
                            sideways = rear_changing and target[b, cur] == lane[b, cur] and target[b, i] == lane[b, cur]
                            flipped = resp[b, i, cur]
                            overtook = speed[b, cur] > speed[b, i] and not sideways and not flipped
                            cuts_in = resp[b, cur, i] or overtook or (flipped and not proper[b, cur])
                            covered = resp[b, cur, i] or excused[b, cur, i]
                            rear_fault = (
                                sideways or flipped or ((not overtook) and ((not covered) or (not proper[b, i])))
                            )
                        if cuts_in:
                            at_fault[b, cur] = valid[b, cur]
                        if rear_fault:
                            at_fault[b, i] = True
                    nxt = lead_i[b, cur, k]
                    nxt_length = length[b, nxt] if nxt >= 0 else length[b, 0]
                    distance = distance + lead_g[b, cur, k] + (length[b, cur] + nxt_length) / 2
                    cur = nxt
                    if cur == i:
                        break


_collision_kernel = compile_kernel(_collision_kernel_py)  # optional; the numpy path is the reference

#: Backend of :func:`detect_collisions` when None: numba when installed, else numpy.
DEFAULT_BACKEND = backend_of(_collision_kernel)
