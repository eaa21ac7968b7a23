"""Scene-level Φ: several CAVs decide in a fixed priority order and see the commitments of earlier ones.

Priority is the CAV axis order (slot 0 first; the simulator puts CAVs in slots ``0 .. n_cav-1``). When a
CAV ``i`` commits to a *new* lane change into lane ``k``, it occupies ``k`` from this step on, so every
later CAV ``j > i`` must treat ``i`` as a neighbour in lane ``k``: as a leader ahead of it (gap measured
forward along the ring) and as a follower behind it (gap measured backward), with ``i``'s shared
position and speed (a point box, optionally widened by ``shared_position_error`` /
``shared_speed_error``). An injected neighbour replaces the role's box only where it is *closer* than the
neighbour already there (the immediate one-hop neighbour is what the predicates need). Thus two CAVs
never claim the same gap in one step: the later one sees the earlier one in it.

Algorithm (vectorised over the batch and the CAVs): evaluate Φ for all CAVs; then repeat "inject the
committed new lane changes of all earlier CAVs, re-evaluate Φ for the CAVs whose inputs changed" until
no decision changes. By
induction on the priority rank, CAV ``r``'s decision is final after round ``r`` (CAV 0 never receives
injections), so at most ``C`` rounds are needed; in practice one or two (a later CAV's decision only
changes when an earlier one takes a gap it wanted). The loop over rounds is the only Python loop; each
round costs one batched Φ and an O(B C M · 5) pair table, M the largest number of committing CAVs
in one scene (packed with a stable sort, so the pair table is small when few CAVs change lane).

Injected roles for ``j`` (lanes relative to ``j``'s lane): a CAV changing into ``lane_j`` ahead of ``j`` is
``j``'s source-lane leader; into ``lane_j - 1`` / ``lane_j + 1`` it is ``j``'s left / right leader or
follower. An earlier CAV already mid-lane-change is in the neighbour table anyway (it occupies both lanes).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cavshield.shield.actions import LANE_OFFSET, Behaviour
from cavshield.shield.mapping import LaneChangePlannerFn, LaneChangeVerifier, map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import NUM_ROLES, ShieldDecision, ShieldInput, validate_input
from cavshield.shield.reachability import Box

#: Lane of each role relative to the ego's lane, and whether the role is a leader.
_ROLE_LANE_OFFSET = np.array([0, -1, +1, -1, +1], dtype=np.int64)
_ROLE_IS_LEADER = np.array([True, True, True, False, False])


@dataclasses.dataclass(frozen=True)
class SceneDecision:
    """:class:`cavshield.shield.mapping.ShieldDecision` of every CAV ``(B, C)`` plus the rounds used.

    Fields:
        decision: the final Φ of every CAV, with the committed lane changes of earlier CAVs injected.
        inputs: the inputs of the final round (with injections), e.g. for auditing.
        rounds: number of re-evaluation rounds after the first Φ (0: no conflicts at all).
    """

    decision: ShieldDecision
    inputs: ShieldInput
    rounds: int


def inject_commitments(
    inputs: ShieldInput,
    commits: np.ndarray,
    target_lane: np.ndarray,
    position: np.ndarray,
    length: np.ndarray,
    road_length: np.ndarray,
    participates: np.ndarray,
    shared_position_error: float = 0.0,
    shared_speed_error: float = 0.0,
) -> ShieldInput:
    """Inputs of every CAV with the new lane changes of all *earlier* CAVs inserted as neighbours.

    Args:
        inputs: ``(B, C)`` inputs without injections.
        commits: bool ``(B, C)``, CAV starts a new lane change in this step.
        target_lane: int ``(B, C)``, the lane it changes into (ignored where not committing).
        position: ``(B, C)`` centre positions along the ring, in ``[0, road_length)``. [m]
        length: ``(B, C)`` footprint lengths. [m]
        road_length: ``(B,)`` ring lengths. [m]
        participates: bool ``(B, C)``, valid CAV slots.
        shared_position_error, shared_speed_error: widening of the shared state. [m, m/s]
    """
    b, c = np.shape(inputs.speed)
    commits = np.asarray(commits, dtype=bool) & np.asarray(participates, dtype=bool)
    gap_lo = np.array(inputs.gap.lo, dtype=np.float64, copy=True)
    gap_hi = np.array(inputs.gap.hi, dtype=np.float64, copy=True)
    v_lo = np.array(inputs.neighbour_speed.lo, dtype=np.float64, copy=True)
    v_hi = np.array(inputs.neighbour_speed.hi, dtype=np.float64, copy=True)
    brake_leader = None if inputs.brake_leader is None else np.array(inputs.brake_leader, dtype=np.float64, copy=True)
    shielded = None if inputs.follower_shielded is None else np.array(inputs.follower_shielded, dtype=bool, copy=True)
    n_commit = commits.sum(axis=1)
    m = int(n_commit.max()) if b else 0
    if m == 0:
        return inputs
    # Pack the committing CAVs of every scene into the first m columns (slot order kept: stable sort).
    order = np.argsort(~commits, axis=1, kind="stable")[:, :m]  # (B, m) slot of the k-th committer
    real = np.arange(m)[None, :] < n_commit[:, None]  # (B, m) column holds a committer
    bidx = np.arange(b)[:, None]
    pos_i, len_i = position[bidx, order], length[bidx, order]  # (B, m)
    speed_i = np.asarray(inputs.speed, dtype=np.float64)[bidx, order]
    target_i = np.asarray(target_lane, dtype=np.int64)[bidx, order]
    ring = np.asarray(road_length, dtype=np.float64)[:, None, None]
    # Pair table over (B, j, k): committer k (slot order[k]) is earlier than CAV j.
    fwd = np.mod(pos_i[:, None, :] - position[:, :, None], ring)  # from j forward to the committer
    half_lengths = (len_i[:, None, :] + length[:, :, None]) / 2
    pair = (
        real[:, None, :]
        & (order[:, None, :] < np.arange(c)[None, :, None])
        & np.asarray(participates, dtype=bool)[:, :, None]
    )
    rel = np.where(pair, target_i[:, None, :] - np.asarray(inputs.lane, dtype=np.int64)[:, :, None], 99)
    gap_ahead = fwd - half_lengths - shared_position_error
    gap_behind = (ring - fwd) - half_lengths - shared_position_error
    for role in range(NUM_ROLES):
        cand = np.where(rel == _ROLE_LANE_OFFSET[role], gap_ahead if _ROLE_IS_LEADER[role] else gap_behind, np.inf)
        nearest = np.argmin(cand, axis=-1)  # (B, j)
        best = np.take_along_axis(cand, nearest[..., None], -1)[..., 0]
        closer = best < gap_lo[..., role]
        if not np.any(closer):
            continue
        v_i = np.take_along_axis(speed_i, nearest, -1)
        gap_lo[..., role] = np.where(closer, best, gap_lo[..., role])
        gap_hi[..., role] = np.where(closer, best + 2 * shared_position_error, gap_hi[..., role])
        v_lo[..., role] = np.where(closer, np.maximum(v_i - shared_speed_error, 0.0), v_lo[..., role])
        v_hi[..., role] = np.where(closer, v_i + shared_speed_error, v_hi[..., role])
        if brake_leader is not None:  # an injected neighbour declared nothing to this CAV: b_other
            brake_leader[..., role] = np.where(closer, np.nan, brake_leader[..., role])
        if shielded is not None and not _ROLE_IS_LEADER[role]:  # a committer is a shielded CAV
            shielded[..., role] = np.where(closer, True, shielded[..., role])
    return dataclasses.replace(
        inputs,
        gap=Box(gap_lo, gap_hi),
        neighbour_speed=Box(v_lo, v_hi),
        brake_leader=brake_leader,
        follower_shielded=shielded,
    )


def take_rows(inputs: ShieldInput, rows: np.ndarray) -> ShieldInput:
    """The flat rows ``rows`` of a ``(B, C)`` input, as a 1-D batch (boxes keep their role axis)."""
    shape = np.shape(inputs.speed)

    def flat(x: Any, trailing: tuple[int, ...] = ()) -> np.ndarray:
        x = np.broadcast_to(np.asarray(x), shape + trailing)
        return x.reshape((-1,) + trailing)[rows]

    roles = (NUM_ROLES,)
    return ShieldInput(
        speed=flat(inputs.speed),
        lane=flat(inputs.lane),
        n_lanes=flat(inputs.n_lanes),
        running=flat(inputs.running),
        gap=Box(flat(inputs.gap.lo, roles), flat(inputs.gap.hi, roles)),
        neighbour_speed=Box(flat(inputs.neighbour_speed.lo, roles), flat(inputs.neighbour_speed.hi, roles)),
        proposed=flat(inputs.proposed),
        desired_accel=flat(inputs.desired_accel),
        brake_leader=None if inputs.brake_leader is None else flat(inputs.brake_leader, roles),
        visible_distance=None if inputs.visible_distance is None else flat(inputs.visible_distance, (3,)),
        speed_error=None if inputs.speed_error is None else flat(inputs.speed_error),
        follower_shielded=None if inputs.follower_shielded is None else flat(inputs.follower_shielded, roles),
    )


def replace_rows(decision: ShieldDecision, rows: np.ndarray, sub: ShieldDecision) -> ShieldDecision:
    """``decision`` with its flat rows ``rows`` replaced by the 1-D decision ``sub``."""
    fields = {}
    for field in dataclasses.fields(ShieldDecision):
        full = np.array(getattr(decision, field.name), copy=True)
        part = np.asarray(getattr(sub, field.name))
        view = full.reshape((-1,) + full.shape[len(np.shape(decision.behaviour)) :])
        view[rows] = part
        fields[field.name] = full
    return ShieldDecision(**fields)


def map_scene(
    inputs: ShieldInput,
    position: Any,
    length: Any,
    road_length: Any,
    params: ShieldParams,
    *,
    participates: Any | None = None,
    check: bool = True,
    max_rounds: int | None = None,
    shared_position_error: float = 0.0,
    shared_speed_error: float = 0.0,
    lane_change_verifier: LaneChangeVerifier | None = None,
    backend: str | None = None,
    lane_change_planner: LaneChangePlannerFn | None = None,
) -> SceneDecision:
    """Φ for ``B`` scenes of ``C`` CAVs each, in priority (axis) order (module docstring).

    Args:
        inputs: ``(B, C)`` per-CAV inputs built from the neighbour table (without this step's commitments).
        position: ``(B, C)`` centre positions on the ring. [m]
        length: ``(B, C)`` footprint lengths. [m]
        road_length: ``(B,)`` ring lengths. [m]
        params: shield parameters.
        participates: bool ``(B, C)``, slots that are valid CAVs (default: all).
        check: validate ``inputs`` (``ValueError`` naming the field).
        max_rounds: cap on re-evaluation rounds (default ``C``, enough for the fixed point).
        shared_position_error, shared_speed_error: bounds on the shared CAV state. [m, m/s]
        lane_change_verifier: optional rule-4 verifier passed to :func:`cavshield.shield.mapping.map_actions`.
        backend: Φ's backend (``"numpy"``, ``"numba"``, None: the default), passed to ``map_actions``.
        lane_change_planner: optional planner of rule-1 refusals, passed to :func:`cavshield.shield.mapping.map_actions`.
    """
    if check:
        validate_input(inputs)
        if len(np.shape(inputs.speed)) != 2:
            raise ValueError(f"map_scene: ShieldInput.speed must have shape (B, C), got {np.shape(inputs.speed)}")
    shape = np.shape(inputs.speed)
    position = np.asarray(position, dtype=np.float64)
    length = np.asarray(length, dtype=np.float64)
    road_length = np.asarray(road_length, dtype=np.float64)
    if check:
        for name, value, want in (
            ("position", position, shape),
            ("length", length, shape),
            ("road_length", road_length, shape[:1]),
        ):
            if value.shape != want:
                raise ValueError(f"map_scene: {name} must have shape {want}, got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"map_scene: {name} holds non-finite values")
        if np.any(road_length <= 0):
            raise ValueError("map_scene: road_length must be > 0")
    participates = np.ones(shape, dtype=bool) if participates is None else np.asarray(participates, dtype=bool)
    running = np.asarray(inputs.running, dtype=np.int64)
    lane = np.asarray(inputs.lane, dtype=np.int64)
    base = inputs
    decision = first = map_actions(
        base,
        params,
        check=False,
        lane_change_verifier=lane_change_verifier,
        lane_change_planner=lane_change_planner,
        backend=backend,
    )
    current = base
    limit = shape[1] if max_rounds is None else max_rounds
    rounds = 0
    for _ in range(limit):
        commits = (
            ((decision.behaviour == Behaviour.CL) | (decision.behaviour == Behaviour.CR))
            & (running == Behaviour.KL)
            & participates
        )
        if not np.any(commits):
            break
        target = lane + LANE_OFFSET[np.minimum(decision.behaviour, 3)]
        current = inject_commitments(
            base,
            commits,
            target,
            position,
            length,
            road_length,
            participates,
            shared_position_error,
            shared_speed_error,
        )
        # Only CAVs whose inputs received an injection can decide differently from Φ(base).
        touched = np.any(
            (current.gap.lo != base.gap.lo)
            | (current.gap.hi != base.gap.hi)
            | (current.neighbour_speed.lo != base.neighbour_speed.lo)
            | (current.neighbour_speed.hi != base.neighbour_speed.hi),
            axis=-1,
        )
        rows = np.flatnonzero(touched)
        sub = map_actions(
            take_rows(current, rows),
            params,
            check=False,
            lane_change_verifier=lane_change_verifier,
            lane_change_planner=lane_change_planner,
            backend=backend,
        )
        new = replace_rows(first, rows, sub)
        rounds += 1
        if np.array_equal(new.behaviour, decision.behaviour) and np.array_equal(new.accel, decision.accel):
            decision = new
            break
        decision = new
    return SceneDecision(decision=decision, inputs=current, rounds=rounds)
