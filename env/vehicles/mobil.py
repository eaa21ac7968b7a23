"""MOBIL lane-change decisions for human-driven vehicles, batched, as in highway-env.

MOBIL: A. Kesting, M. Treiber, D. Helbing, "General lane-changing model MOBIL for car-following
models", Transportation Research Record 1999, 86-94 (2007). A vehicle ``i`` changes to an adjacent
lane when

* safety: the new follower ``f'`` would not brake harder than ``b_safe``:
  ``a_IDM(f' behind i) >= -b_safe``;
* incentive: ``a_IDM(i behind p') - a_IDM(i behind p) + politeness * (Δa_f' + Δa_f) >= Δa_th``,
  with ``Δa_f' = a(f' behind i) - a(f' behind p')`` and ``Δa_f = a(f behind p) - a(f behind i)``
  (``p``/``f`` old leader/follower, ``p'``/``f'`` new ones).

Distances are IDM's ``gap + ℓ`` (:func:`cavshield.env.vehicles.idm.idm_distance`); the follower's distance to the
predecessor once the ego has left is ``d(f, e) + d(e, p) + L_e − ℓ`` (the ego's length ``L_e`` freed).

Symbols → :class:`MOBILParams`: b_safe → ``max_braking_imposed``, politeness → ``politeness``,
Δa_th → ``min_accel_gain``. This is highway-env's ``IDMVehicle.mobil`` without routes (tested against it
on random neighbourhoods): accelerations are the unclipped IDM values with the deciding vehicle's IDM
parameters; a missing follower counts as acceleration 0, a missing leader as a free road; vehicles
slower than ``min_speed`` never change lane; when both sides are acceptable the right lane (lane + 1)
wins, because highway-env checks left then right and keeps the last accepted lane.

Stationary obstacles and mandatory changes (``TrafficState.is_obstacle``: stalled vehicles, debris, the
closed stretch of a lane closure). The end of a lane that must be left is a standing virtual obstacle
(Treiber & Kesting, *Traffic Flow Dynamics*, Springer 2013, Sec. 14.4: lane drops and on-ramps), so IDM
and MOBIL see it as a leader at speed 0; on top of the rules above:

* *mandatory change*: a vehicle whose leader in its own lane is an obstacle less than
  ``mandatory_horizon`` ahead adds the bias ``a_bias = mandatory_bias`` to the incentive of leaving
  that lane (Kesting et al. 2007's bias term, used there for asymmetric passing rules and, as they note,
  for mandatory changes), accepts to make the new follower brake up to ``mandatory_max_braking``
  instead of b_safe (a merging driver forces its way in, as drivers at a lane drop do), and may change
  lane at any speed (``min_speed`` does not apply: a vehicle stopped at the end of its lane must still
  be able to merge);
* *closed lanes*: a lane is refused when its leader there is an obstacle less than ``mandatory_horizon``
  ahead, or when an obstacle there overlaps the vehicle's position (negative gap to it as leader or
  follower) — so HDVs never change into a closed lane;
* an obstacle behind the vehicle is no follower (it never brakes): its terms are 0, as for a missing one.

Without obstacles these rules do not apply and the decisions are exactly highway-env's (tested).

Decision timing: highway-env re-decides every ``LANE_CHANGE_DELAY = 1 s`` with a per-vehicle phase. We
decide every ``decision_interval`` with the phase given by the slot index (see ``cavshield.env.simulator``), so a
decision costs O(N / steps per interval) per step.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.env.compiled import backend_of, compile_kernel, resolve_backend
from cavshield.env.neighbours import Neighbours, gather
from cavshield.env.state import TrafficState
from cavshield.env.vehicles.idm import REFERENCE_LENGTH, IDMParams, idm_acceleration, idm_distance, idm_scalar_jit


@dataclasses.dataclass(frozen=True)
class MOBILParams:
    """MOBIL parameters; defaults are highway-env's ``IDMVehicle`` constants (v1.10), plus the mandatory-change
    terms (ours; they act only where there are obstacles)."""

    politeness: float = 0.0  # []
    """Weight of the followers' acceleration changes (``POLITENESS``), in [0, 1]."""
    min_accel_gain: float = 0.2  # [m/s^2]
    """Δa_th: smallest total acceleration advantage that triggers a change (``LANE_CHANGE_MIN_ACC_GAIN``)."""
    max_braking_imposed: float = 2.0  # [m/s^2]
    """b_safe: hardest braking a change may impose on the new follower (``LANE_CHANGE_MAX_BRAKING_IMPOSED``)."""
    decision_interval: float = 1.0  # [s]
    """Time between two lane-change decisions of one vehicle (``LANE_CHANGE_DELAY``)."""
    min_speed: float = 1.0  # [m/s]
    """Vehicles slower than this never start a lane change (highway-env: ``abs(speed) < 1``), except mandatory ones."""
    mandatory_bias: float = 2.0  # [m/s^2]
    """a_bias added to the incentive of leaving a lane blocked by an obstacle ahead (module docstring): 10 Δa_th,
    so that a safe gap is taken even into a somewhat slower lane."""
    mandatory_max_braking: float = 4.0  # [m/s^2]
    """b_safe of a mandatory change: the braking it may impose on the new follower (IDM's comfortable 5 m/s² is
    the follower's own limit of comfort; 4 m/s² stays below it and well below the 6 m/s² physical bound)."""
    mandatory_horizon: float = 300.0  # [m]
    """An obstacle closer than this ahead in a lane makes leaving that lane mandatory and entering it forbidden
    (a work zone is signed several hundred metres ahead; 300 m is 10-15 s at highway speed)."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"MOBILParams.{field.name} must be a finite number, got {value!r}")
        if not 0.0 <= self.politeness <= 1.0:
            raise ValueError(f"MOBILParams.politeness must be in [0, 1], got {self.politeness!r}")
        if self.decision_interval <= 0:
            raise ValueError(f"MOBILParams.decision_interval must be > 0, got {self.decision_interval!r}")
        names = ("max_braking_imposed", "min_speed", "mandatory_bias", "mandatory_max_braking", "mandatory_horizon")
        for name in names:
            if getattr(self, name) < 0:
                raise ValueError(f"MOBILParams.{name} must be >= 0, got {getattr(self, name)!r}")


def _batched_slots(slots: np.ndarray, batch: int) -> np.ndarray:
    """Slot indices as an int64 ``(B, M)`` array (a ``(M,)`` array is used in every episode)."""
    slots = np.asarray(slots, dtype=np.int64)
    return np.broadcast_to(slots, (batch, slots.shape[-1])) if slots.ndim == 1 else slots


class _Deciders:
    """Flat-index views of the deciding vehicles (B, M) into (B, N) fields and (B, N, K) neighbour tables."""

    def __init__(self, state: TrafficState, neighbours: Neighbours, slots: np.ndarray):
        batch, n_vehicles = state.s.shape
        self.n_lanes = neighbours.n_lanes
        self.row = (np.arange(batch, dtype=np.int64) * n_vehicles)[:, None]
        self.flat = slots + self.row  # (B, M) flat slot index
        self.state = state
        self.neighbours = neighbours
        # Stationary obstacles: None when the batch has none (then no rule of theirs applies).
        self.obstacle = state.is_obstacle if state.is_obstacle.any() else None

    def field(self, values: np.ndarray) -> np.ndarray:
        """``values[b, slots[b, m]]``."""
        return values.ravel()[self.flat]

    def lane_entry(self, table: np.ndarray, lane: np.ndarray) -> np.ndarray:
        """``table[b, slots[b, m], lane[b, m]]`` (lane clipped into range)."""
        k = np.minimum(np.maximum(lane, 0), self.n_lanes - 1)
        return table.ravel()[self.flat * self.n_lanes + k]

    def lane_data(self, lane: np.ndarray):
        """(leader, leader gap, follower, follower gap) in ``lane``; an obstacle as follower counts as none."""
        nb = self.neighbours
        follower, follower_gap = self.lane_entry(nb.follower_index, lane), self.lane_entry(nb.follower_gap, lane)
        if self.obstacle is not None:
            behind = gather(self.obstacle, follower, False)
            follower = np.where(behind, -1, follower)
            follower_gap = np.where(behind, np.inf, follower_gap)
        return self.lane_entry(nb.leader_index, lane), self.lane_entry(nb.leader_gap, lane), follower, follower_gap

    def obstacle_ahead(self, lane: np.ndarray, horizon: float) -> np.ndarray:
        """bool ``(B, M)``: the decider's leader in ``lane`` is an obstacle less than ``horizon`` [m] ahead."""
        nb = self.neighbours
        leader, leader_gap = self.lane_entry(nb.leader_index, lane), self.lane_entry(nb.leader_gap, lane)
        return gather(self.obstacle, leader, False) & (leader_gap < horizon)

    def blocked(self, lane: np.ndarray, horizon: float) -> np.ndarray:
        """bool ``(B, M)``: :meth:`obstacle_ahead`, or an obstacle behind in ``lane`` overlaps the decider there."""
        nb = self.neighbours
        follower, follower_gap = self.lane_entry(nb.follower_index, lane), self.lane_entry(nb.follower_gap, lane)
        overlap = gather(self.obstacle, follower, False) & (follower_gap < 0)
        return self.obstacle_ahead(lane, horizon) | overlap


def _old_lane_terms(deciders: _Deciders, desired_speed: np.ndarray, idm: IDMParams):
    """IDM terms of the current lane: (self_a, old_following_a, old_following_pred_a)."""
    state = deciders.state
    speed, length = state.speed, state.length
    ego_speed, ego_length, ego_v0 = (deciders.field(speed), deciders.field(length), deciders.field(desired_speed))
    p_old, gap_p_old, f_old, gap_f_old = deciders.lane_data(deciders.field(state.lane))
    d_ego_p_old = np.where(p_old >= 0, idm_distance(gap_p_old), np.inf)
    d_fold_ego = idm_distance(gap_f_old)
    speed_p_old = gather(speed, p_old, 0.0)
    speed_f_old, v0_f_old = gather(speed, f_old, 0.0), gather(desired_speed, f_old, 1.0)
    self_a = idm_acceleration(ego_speed, ego_v0, d_ego_p_old, speed_p_old, idm)
    old_following_a = np.where(f_old >= 0, idm_acceleration(speed_f_old, v0_f_old, d_fold_ego, ego_speed, idm), 0.0)
    old_following_pred_a = np.where(
        f_old >= 0,
        idm_acceleration(
            speed_f_old, v0_f_old, d_fold_ego + d_ego_p_old + (ego_length - REFERENCE_LENGTH), speed_p_old, idm
        ),
        0.0,
    )
    return self_a, old_following_a, old_following_pred_a


def _accepts(
    deciders: _Deciders,
    target_lane: np.ndarray,
    desired_speed: np.ndarray,
    idm: IDMParams,
    mobil: MOBILParams,
    old_terms,
    mandatory=None,
) -> np.ndarray:
    """MOBIL's safety and incentive criteria (module docstring); ``mandatory``: bool ``(B, M)`` or None (no obstacles)."""
    state = deciders.state
    speed, length = state.speed, state.length
    ego_speed, ego_length, ego_v0 = (deciders.field(speed), deciders.field(length), deciders.field(desired_speed))
    p_new, gap_p_new, f_new, gap_f_new = deciders.lane_data(target_lane)
    d_ego_p_new = np.where(p_new >= 0, idm_distance(gap_p_new), np.inf)
    d_fnew_ego = idm_distance(gap_f_new)
    speed_p_new = gather(speed, p_new, 0.0)
    speed_f_new, v0_f_new = gather(speed, f_new, 0.0), gather(desired_speed, f_new, 1.0)
    has_f_new = f_new >= 0
    # Safety: the new follower behind the ego must not brake harder than b_safe (missing follower: a = 0).
    new_following_pred_a = np.where(has_f_new, idm_acceleration(speed_f_new, v0_f_new, d_fnew_ego, ego_speed, idm), 0.0)
    b_safe = (
        mobil.max_braking_imposed
        if mandatory is None
        else np.where(mandatory, mobil.mandatory_max_braking, mobil.max_braking_imposed)
    )
    safe = ~(new_following_pred_a < -b_safe)
    self_pred_a = idm_acceleration(ego_speed, ego_v0, d_ego_p_new, speed_p_new, idm)
    self_a, old_following_a, old_following_pred_a = old_terms
    gain = self_pred_a - self_a
    if mobil.politeness != 0.0:
        new_following_a = np.where(
            has_f_new,
            idm_acceleration(
                speed_f_new, v0_f_new, d_fnew_ego + d_ego_p_new + (ego_length - REFERENCE_LENGTH), speed_p_new, idm
            ),
            0.0,
        )
        gain = gain + mobil.politeness * (
            new_following_pred_a - new_following_a + old_following_pred_a - old_following_a
        )
    if mandatory is not None:  # mandatory change: a_bias towards leaving the blocked lane
        gain = gain + np.where(mandatory, mobil.mandatory_bias, 0.0)
    incentive = ~(gain < mobil.min_accel_gain)
    accepted = safe & incentive
    if deciders.obstacle is not None:
        accepted = accepted & ~deciders.blocked(target_lane, mobil.mandatory_horizon)
    return accepted


def mobil_accepts(
    state: TrafficState,
    neighbours: Neighbours,
    slots: np.ndarray,
    target_lane: np.ndarray,
    desired_speed: np.ndarray,
    idm: IDMParams,
    mobil: MOBILParams,
) -> np.ndarray:
    """Whether MOBIL accepts moving vehicles ``slots`` into ``target_lane`` (module docstring).

    Args:
        state: state before the decision.
        neighbours: :func:`cavshield.env.neighbours.find_neighbours` of ``state``.
        slots: int ``(B, M)`` slot indices of the deciding vehicles (or ``(M,)``: the same in every episode).
        target_lane: int ``(B, M)`` candidate lane of each deciding vehicle (must exist on the road).
        desired_speed: float ``(B, N)`` effective desired speed of every vehicle (speed-limit clipped). [m/s]
        idm: IDM parameters used for every acceleration.
        mobil: MOBIL parameters.

    Returns:
        bool ``(B, M)``: safety and incentive criteria both hold and the target lane is not closed (the
        mandatory bias included; the speed rule is not applied here).
    """
    deciders = _Deciders(state, neighbours, _batched_slots(slots, state.s.shape[0]))
    old_terms = _old_lane_terms(deciders, desired_speed, idm)
    mandatory = None
    if deciders.obstacle is not None:
        mandatory = deciders.obstacle_ahead(deciders.field(state.lane), mobil.mandatory_horizon)
    return _accepts(deciders, np.asarray(target_lane), desired_speed, idm, mobil, old_terms, mandatory)


def mobil_decision(
    state: TrafficState,
    neighbours: Neighbours,
    slots: np.ndarray,
    n_lanes: int,
    desired_speed: np.ndarray,
    idm: IDMParams,
    mobil: MOBILParams,
    backend: str | None = None,
) -> np.ndarray:
    """Lane offset int64 ``(B, M)`` chosen by MOBIL for vehicles ``slots``: -1 (left), 0, +1 (right).

    Only vehicles that are valid, not obstacles, not changing lane and at least ``min_speed`` fast (or
    under a mandatory change) may change; a lane must exist and not be closed; right wins over left when
    both are accepted (highway-env's order). ``backend``:
    ``"numba"`` (compiled loop, same float expressions), ``"numpy"``, or None for :data:`DEFAULT_BACKEND`.
    """
    backend = resolve_backend("mobil_decision", backend, _mobil_kernel)
    slots_b = np.ascontiguousarray(_batched_slots(slots, state.s.shape[0]))
    if backend == "numba":
        out = np.zeros(slots_b.shape, dtype=np.int64)
        _mobil_kernel(
            state.speed,
            state.length,
            np.ascontiguousarray(desired_speed, np.float64),
            state.lane,
            state.target_lane,
            state.valid,
            neighbours.leader_index,
            neighbours.leader_gap,
            neighbours.follower_index,
            neighbours.follower_gap,
            slots_b,
            int(n_lanes),
            float(idm.accel_comfort),
            float(idm.decel_comfort),
            float(idm.distance_wanted),
            float(idm.time_wanted),
            float(idm.delta),
            bool(idm.clamp_desired_gap),
            float(mobil.politeness),
            float(mobil.min_accel_gain),
            float(mobil.max_braking_imposed),
            float(mobil.min_speed),
            state.is_obstacle,
            float(mobil.mandatory_horizon),
            float(mobil.mandatory_bias),
            float(mobil.mandatory_max_braking),
            REFERENCE_LENGTH,
            out,
        )
        return out
    deciders = _Deciders(state, neighbours, slots_b)
    lane = deciders.field(state.lane)
    may_change = (
        deciders.field(state.valid)
        & (deciders.field(state.target_lane) == lane)
        & ~(np.abs(deciders.field(state.speed)) < mobil.min_speed)
    )
    mandatory = None
    if deciders.obstacle is not None:
        mandatory = deciders.obstacle_ahead(lane, mobil.mandatory_horizon)
        may_change = (
            deciders.field(state.valid)
            & ~deciders.field(deciders.obstacle)
            & (deciders.field(state.target_lane) == lane)
            & (mandatory | ~(np.abs(deciders.field(state.speed)) < mobil.min_speed))
        )
    old_terms = _old_lane_terms(deciders, desired_speed, idm)
    left_ok = (
        may_change & (lane - 1 >= 0) & _accepts(deciders, lane - 1, desired_speed, idm, mobil, old_terms, mandatory)
    )
    right_ok = (
        may_change
        & (lane + 1 < n_lanes)
        & _accepts(deciders, lane + 1, desired_speed, idm, mobil, old_terms, mandatory)
    )
    return np.where(right_ok, 1, np.where(left_ok, -1, 0)).astype(np.int64)


# ----- compiled kernel (numba), the same float expressions as the numpy path -------------------------------
def _mobil_kernel_py(
    speed,
    length,
    v0,
    lane,
    target,
    valid,
    lead_i,
    lead_g,
    foll_i,
    foll_g,
    slots,
    n_lanes,
    a,
    b,
    d0,
    t_wanted,
    delta,
    clamp,
    politeness,
    min_gain,
    max_braking,
    min_speed,
    obstacle,
    horizon,
    bias,
    mandatory_braking,
    reference_length,
    out,
):  # pragma: no cover - compiled by numba
    """Compiled :func:`mobil_decision` for every (episode, decider): same rules and float expressions."""
    n_batch, n_deciders = slots.shape
    for bb in range(n_batch):
        for m in range(n_deciders):
            i = slots[bb, m]
            own = lane[bb, i]
            out[bb, m] = 0
            p_old = lead_i[bb, i, own]
            mandatory = p_old >= 0 and obstacle[bb, p_old] and lead_g[bb, i, own] < horizon
            if not valid[bb, i] or obstacle[bb, i] or target[bb, i] != own:
                continue
            if abs(speed[bb, i]) < min_speed and not mandatory:
                continue
            v_e = speed[bb, i]
            len_e = length[bb, i]
            v0_e = v0[bb, i]
            f_old = foll_i[bb, i, own]
            if f_old >= 0 and obstacle[bb, f_old]:
                f_old = -1  # an obstacle behind never brakes: no follower
            d_ego_p_old = lead_g[bb, i, own] + reference_length if p_old >= 0 else np.inf
            speed_p_old = speed[bb, p_old] if p_old >= 0 else 0.0
            self_a = idm_scalar_jit(v_e, v0_e, d_ego_p_old, speed_p_old, a, b, d0, t_wanted, delta, clamp)
            of_a = 0.0
            of_pred_a = 0.0
            if f_old >= 0:
                d_fold_ego = foll_g[bb, i, own] + reference_length
                of_a = idm_scalar_jit(
                    speed[bb, f_old], v0[bb, f_old], d_fold_ego, v_e, a, b, d0, t_wanted, delta, clamp
                )
                of_pred_a = idm_scalar_jit(
                    speed[bb, f_old],
                    v0[bb, f_old],
                    d_fold_ego + d_ego_p_old + (len_e - reference_length),
                    speed_p_old,
                    a,
                    b,
                    d0,
                    t_wanted,
                    delta,
                    clamp,
                )
            for side in range(2):
                k = own - 1 if side == 0 else own + 1
                if k < 0 or k >= n_lanes:
                    continue
                p_new = lead_i[bb, i, k]
                f_new = foll_i[bb, i, k]
                if p_new >= 0 and obstacle[bb, p_new] and lead_g[bb, i, k] < horizon:
                    continue  # closed lane: an obstacle ahead within the horizon
                if f_new >= 0 and obstacle[bb, f_new]:
                    if foll_g[bb, i, k] < 0:
                        continue  # the obstacle overlaps the decider's position
                    f_new = -1
                d_ego_p_new = lead_g[bb, i, k] + reference_length if p_new >= 0 else np.inf
                speed_p_new = speed[bb, p_new] if p_new >= 0 else 0.0
                nf_pred_a = 0.0
                d_fnew_ego = np.inf
                if f_new >= 0:
                    d_fnew_ego = foll_g[bb, i, k] + reference_length
                    nf_pred_a = idm_scalar_jit(
                        speed[bb, f_new], v0[bb, f_new], d_fnew_ego, v_e, a, b, d0, t_wanted, delta, clamp
                    )
                if nf_pred_a < -(mandatory_braking if mandatory else max_braking):
                    continue
                self_pred_a = idm_scalar_jit(v_e, v0_e, d_ego_p_new, speed_p_new, a, b, d0, t_wanted, delta, clamp)
                gain = self_pred_a - self_a
                if politeness != 0.0:
                    nf_a = 0.0
                    if f_new >= 0:
                        nf_a = idm_scalar_jit(
                            speed[bb, f_new],
                            v0[bb, f_new],
                            d_fnew_ego + d_ego_p_new + (len_e - reference_length),
                            speed_p_new,
                            a,
                            b,
                            d0,
                            t_wanted,
                            delta,
                            clamp,
                        )
                    gain = gain + politeness * (nf_pred_a - nf_a + of_pred_a - of_a)
                if mandatory:
                    gain = gain + bias
                if gain < min_gain:
                    continue
                out[bb, m] = -1 if side == 0 else 1  # right (side 1) overrides left
    return out


# Optional compiled kernel (module level, so numba can cache it); the numpy path is the reference.
_mobil_kernel = compile_kernel(_mobil_kernel_py) if idm_scalar_jit is not None else None

#: Backend used when ``mobil_decision(..., backend=None)``: numba when installed, else numpy.
DEFAULT_BACKEND = backend_of(_mobil_kernel)
