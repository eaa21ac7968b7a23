"""Single-lane closed loop of the shield against a scripted leader, checked between control instants.

One *scenario* (batched over ``B``): an initial state inside the invariant, the leader's acceleration at
every control step (within [-b_other, a_other_max]), the ego controller's desired acceleration at every
step, and the perception error at every step as fractions in [-1, 1] of the configured bounds. Each
step the shield (:func:`cavshield.shield.mapping.map_actions`, via :mod:`cavshield.verify.adapter`) is told the
*measured* gap and leader speed -- taken ``floor(v2v_max_age / ε)`` periods ago when a V2V age is
configured (stale information, with the ego's own travel since), off by the perception error -- and its own
speed and position off by the own-state error (fractions of ``own_speed_error`` / ``own_position_error``;
the measured gap shifts with the own position) --, decides, and both vehicles move exactly (:mod:`cavshield.verify.kinematics`)
for one control period ε; the headway is checked at ``substeps`` instants of every period and the
invariant at every control instant, on the true state.

Margin of a scenario: min over all instants of (headway - D_s) and of the invariant's slack [m];
the closed-loop property is margin > 0.

:func:`run_multilane_closed_loop` is the same closed loop on a road of several lanes, with lane changes:
one shielded ego among non-reacting neighbours (one per lane at most, each driven by its own scripted
acceleration profile, never changing lane), the ego proposing a behaviour of A and a desired acceleration
at every step, all told to the shield exactly (true state, no perception error). The ego occupies the
source and the target lane while a change runs (``lane_change_duration``). The forward headway to every
neighbour ahead in an occupied lane is checked at ``substeps + 1`` instants of every period (its start
included: a change that starts must already be clear of the target lane's leader).

A neighbour that is *behind* the ego in a lane the ego occupies is the ego's follower: under the RSS
cut-in rule it is responsible for keeping its distance, which a non-reacting profile does not do, so it
may drive through the ego. Such a neighbour is excluded from the forward-headway check until it is in a
lane the ego does not occupy (it is not a forward neighbour that the shield is responsible for).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.shield.actions import LANE_OFFSET, Behaviour
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import NUM_ROLES, Role, ShieldInput
from cavshield.shield.reachability import Box
from cavshield.shield.uncertainty import UncertaintyBounds
from cavshield.verify.adapter import measured_shield_input
from cavshield.verify.kinematics import advance, invariant_margin


@dataclasses.dataclass(frozen=True)
class Scenarios:
    """A batch of closed-loop scenarios; arrays ``(B,)`` or ``(B, T)``."""

    gap: np.ndarray  # [m]
    """Initial true headway."""
    speed_ego: np.ndarray  # [m/s]
    """Initial ego speed."""
    speed_leader: np.ndarray  # [m/s]
    """Initial leader speed."""
    leader_accel: np.ndarray  # [m/s^2]
    """(B, T) leader acceleration held during each control period."""
    desired_accel: np.ndarray  # [m/s^2]
    """(B, T) acceleration the ego's controller asks the shield for."""
    gap_error: np.ndarray
    """(B, T) perception error of the gap, as a fraction in [-1, 1] of the position bound."""
    speed_error: np.ndarray
    """(B, T) perception error of the leader speed, as a fraction in [-1, 1] of the speed bound."""
    own_speed_error: np.ndarray | None = None
    """(B, T) error of the ego's measured own speed, as a fraction in [-1, 1] of the own-speed bound (None: 0)."""
    own_position_error: np.ndarray | None = None
    """(B, T) error of the ego's measured own position, a fraction in [-1, 1] of the own-position bound (None: 0);
    positive: measured ahead, so the measured gap to the leader is shorter."""

    @property
    def n_steps(self) -> int:
        """T."""
        return self.leader_accel.shape[1]

    def to_dict(self, index: int) -> dict[str, Any]:
        """Scenario ``index`` as JSON-serialisable lists (exact float64 round trip)."""
        return {
            f.name: getattr(self, f.name)[index].tolist()
            for f in dataclasses.fields(self)
            if getattr(self, f.name) is not None
        }

    @staticmethod
    def from_dicts(items: list[dict[str, Any]]) -> Scenarios:
        """Stack scenarios given as :meth:`to_dict` dictionaries."""
        return Scenarios(
            **{
                f.name: np.array([item[f.name] for item in items], dtype=np.float64)
                for f in dataclasses.fields(Scenarios)
                if all(f.name in item for item in items)  # own-state errors: optional (older files have none)
            }
        )


@dataclasses.dataclass(frozen=True)
class ClosedLoopResult:
    """Per-scenario outcome, all ``(B,)``."""

    margin: np.ndarray  # [m]
    """Smallest of (headway - D_s) at every sampled instant and the invariant slack at every control instant."""
    step: np.ndarray
    """Control step at whose period the margin was smallest."""
    min_headway: np.ndarray  # [m]
    """Smallest sampled headway."""
    emergency_steps: np.ndarray
    """Number of control steps the shield applied ES."""


def run_closed_loop(
    scenarios: Scenarios,
    params: ShieldParams,
    bounds: UncertaintyBounds,
    substeps: int = 10,
    stop_on_violation: bool = True,
) -> ClosedLoopResult:
    """Run every scenario for its ``T`` control steps (semantics: module docstring)."""
    gap = scenarios.gap.astype(np.float64).copy()
    v_e = scenarios.speed_ego.astype(np.float64).copy()
    v_l = scenarios.speed_leader.astype(np.float64).copy()
    batch = gap.shape[0]
    period = params.control_period
    times = period * np.arange(1, substeps + 1) / substeps
    margin = invariant_margin(gap, v_e, v_l, params)
    step_of_min = np.zeros(batch, dtype=np.int64)
    min_headway = gap.copy()
    emergency = np.zeros(batch, dtype=np.int64)
    age_steps = int(math.floor(bounds.message_age / period + 1e-9))
    history_gap, history_speed, history_travel = [], [], []
    ego_travel = np.zeros(batch)
    for t in range(scenarios.n_steps):
        history_gap.append(gap)
        history_speed.append(v_l)
        history_travel.append(ego_travel)
        lag = min(age_steps, t)  # the information is `lag` periods old (none older exists at the start)
        measured_gap = history_gap[t - lag] + scenarios.gap_error[:, t] * bounds.position_error
        measured_speed = np.maximum(history_speed[t - lag] + scenarios.speed_error[:, t] * bounds.speed_error, 0.0)
        own_speed = v_e
        if scenarios.own_speed_error is not None:
            own_speed = np.maximum(v_e + scenarios.own_speed_error[:, t] * bounds.own_speed_error, 0.0)
        if scenarios.own_position_error is not None:
            measured_gap = measured_gap - scenarios.own_position_error[:, t] * bounds.own_position_error
        inputs = measured_shield_input(
            measured_gap,
            measured_speed,
            own_speed,
            scenarios.desired_accel[:, t],
            params,
            bounds,
            age=lag * period,
            ego_travel=ego_travel - history_travel[t - lag],
        )
        decision = map_actions(inputs, params, check=False)
        emergency += decision.behaviour == int(Behaviour.ES)
        x_e, s_e = advance(v_e[:, None], decision.accel[:, None], times[None, :])
        x_l, s_l = advance(v_l[:, None], scenarios.leader_accel[:, t, None], times[None, :])
        headway = gap[:, None] + x_l - x_e
        gap, v_e, v_l = headway[:, -1], s_e[:, -1], s_l[:, -1]
        ego_travel = ego_travel + x_e[:, -1]
        slack = invariant_margin(gap, v_e, v_l, params)
        step_margin = np.minimum(np.min(headway, axis=1) - params.min_headway, slack)
        min_headway = np.minimum(min_headway, np.min(headway, axis=1))
        better = step_margin < margin
        margin = np.where(better, step_margin, margin)
        step_of_min = np.where(better, t, step_of_min)
        if stop_on_violation and np.any(margin <= 0):
            break
    return ClosedLoopResult(margin=margin, step=step_of_min, min_headway=min_headway, emergency_steps=emergency)


#: Length of every vehicle of a :class:`MultiLaneScene` (``docs/design.md``: 5 m x 2 m). [m]
VEHICLE_LENGTH = 5.0


@dataclasses.dataclass(frozen=True)
class MultiLaneScene:
    """One shielded ego among non-reacting neighbours on a straight road of ``n_lanes`` lanes (``M`` neighbours).

    Validated in ``__post_init__`` (``ValueError`` naming the field).
    """

    speed_ego: float  # [m/s]
    """Initial ego speed, >= 0."""
    lane_ego: int
    """Initial ego lane in ``[0, n_lanes)`` (lane 0 is leftmost)."""
    n_lanes: int
    """Lanes of the road, >= 1."""
    position: np.ndarray  # [m]
    """(M,) neighbour centre positions relative to the ego's centre at t = 0."""
    speed: np.ndarray  # [m/s]
    """(M,) initial neighbour speeds, >= 0."""
    lane: np.ndarray
    """(M,) neighbour lanes in ``[0, n_lanes)`` (neighbours never change lane)."""
    accel: np.ndarray  # [m/s^2]
    """(M, T) neighbour accelerations, each held for one control period."""
    proposed: np.ndarray
    """(T,) Behaviour code in {KL, CL, CR} the ego proposes at step t (ignored while a change runs)."""
    desired_accel: np.ndarray  # [m/s^2]
    """(T,) acceleration the ego's controller asks the shield for."""

    def __post_init__(self) -> None:
        if not (isinstance(self.n_lanes, (int, np.integer)) and self.n_lanes >= 1):
            raise ValueError(f"MultiLaneScene.n_lanes must be an int >= 1, got {self.n_lanes!r}")
        if not 0 <= self.lane_ego < self.n_lanes:
            raise ValueError(f"MultiLaneScene.lane_ego must be in [0, {self.n_lanes}), got {self.lane_ego!r}")
        if not (math.isfinite(self.speed_ego) and self.speed_ego >= 0):
            raise ValueError(f"MultiLaneScene.speed_ego must be finite and >= 0, got {self.speed_ego!r}")
        m, t = np.shape(self.accel) if np.ndim(self.accel) == 2 else (-1, -1)
        if m < 0:
            raise ValueError(f"MultiLaneScene.accel must be (M, T), got shape {np.shape(self.accel)}")
        for name in ("position", "speed", "lane"):
            if np.shape(getattr(self, name)) != (m,):
                raise ValueError(f"MultiLaneScene.{name} must have shape ({m},), got {np.shape(getattr(self, name))}")
        for name in ("proposed", "desired_accel"):
            if np.shape(getattr(self, name)) != (t,):
                raise ValueError(f"MultiLaneScene.{name} must have shape ({t},), got {np.shape(getattr(self, name))}")
        if np.any((np.asarray(self.lane) < 0) | (np.asarray(self.lane) >= self.n_lanes)):
            raise ValueError(f"MultiLaneScene.lane must lie in [0, {self.n_lanes}), got {self.lane!r}")
        if not (np.all(np.isfinite(self.speed)) and np.all(np.asarray(self.speed) >= 0)):
            raise ValueError("MultiLaneScene.speed must be finite and >= 0")
        if not np.all(np.isin(self.proposed, [int(Behaviour.KL), int(Behaviour.CL), int(Behaviour.CR)])):
            raise ValueError("MultiLaneScene.proposed must hold Behaviour codes KL, CL or CR")

    @property
    def n_steps(self) -> int:
        """T."""
        return int(np.shape(self.accel)[1])


@dataclasses.dataclass(frozen=True)
class MultiLaneResult:
    """Outcome of one :class:`MultiLaneScene`."""

    min_headway: float  # [m]
    """Smallest sampled forward headway (+inf if the ego never had a forward neighbour)."""
    emergency_steps: int
    """Control steps at which the shield applied ES."""
    lane_changes: int
    """Lane changes the shield let the ego start."""


def multilane_shield_input(
    position_ego: float,
    speed_ego: float,
    lane: int,
    target: int,
    n_lanes: int,
    position: np.ndarray,
    speed: np.ndarray,
    neighbour_lane: np.ndarray,
    proposed: int,
    desired_accel: float,
) -> ShieldInput:
    """The shield's exact input for one ego: in each role's lane (source, left, right) the nearest neighbour
    ahead (leaders) or behind (followers), gap = |centre distance| - :data:`VEHICLE_LENGTH` [m]; ``target`` !=
    ``lane`` means a change to ``target`` is running (the proposal is then that change)."""
    gap = np.full(NUM_ROLES, np.inf)
    v = np.zeros(NUM_ROLES)
    rel = position - position_ego
    for role, lane_k, ahead in (
        (Role.LEADER_SOURCE, lane, True),
        (Role.LEADER_LEFT, lane - 1, True),
        (Role.LEADER_RIGHT, lane + 1, True),
        (Role.FOLLOWER_LEFT, lane - 1, False),
        (Role.FOLLOWER_RIGHT, lane + 1, False),
    ):
        mask = (neighbour_lane == lane_k) & ((rel > 0) if ahead else (rel <= 0))
        if mask.any():
            j = np.flatnonzero(mask)[np.argmin(np.abs(rel[mask]))]
            gap[role], v[role] = abs(rel[j]) - VEHICLE_LENGTH, speed[j]
    running = Behaviour.KL if target == lane else (Behaviour.CL if target < lane else Behaviour.CR)
    return ShieldInput(
        speed=np.array(float(speed_ego)),
        lane=np.array(lane),
        n_lanes=np.array(n_lanes),
        running=np.array(int(running)),
        gap=Box(gap, gap.copy()),
        neighbour_speed=Box(v, v.copy()),
        proposed=np.array(int(running) if running != Behaviour.KL else int(proposed)),
        desired_accel=np.array(float(desired_accel)),
    )


def run_multilane_closed_loop(scene: MultiLaneScene, params: ShieldParams, substeps: int = 10) -> MultiLaneResult:
    """Run ``scene`` for its ``T`` control steps (semantics: module docstring); motion by
    :func:`cavshield.verify.kinematics.advance` (exact, speed clamped at 0)."""
    period = params.control_period
    times = period * np.arange(substeps + 1) / substeps  # the period's start included
    s_o = np.asarray(scene.position, dtype=np.float64).copy()
    v_o = np.asarray(scene.speed, dtype=np.float64).copy()
    lane_o = np.asarray(scene.lane)
    s_e, v_e = 0.0, float(scene.speed_ego)
    lane = target = int(scene.lane_ego)
    elapsed = 0.0
    min_headway, n_es, n_changes = math.inf, 0, 0
    follower = np.zeros(len(s_o), dtype=bool)
    for k in range(scene.n_steps):
        follower = np.isin(lane_o, [lane, target]) & (follower | (s_o <= s_e))
        inputs = multilane_shield_input(
            s_e, v_e, lane, target, scene.n_lanes, s_o, v_o, lane_o, scene.proposed[k], scene.desired_accel[k]
        )
        decision = map_actions(inputs, params)
        behaviour, a_e = int(decision.behaviour), float(decision.accel)
        n_es += behaviour == int(Behaviour.ES)
        if behaviour in (int(Behaviour.CL), int(Behaviour.CR)) and target == lane:
            target, elapsed = lane + int(LANE_OFFSET[behaviour]), 0.0
            n_changes += 1
        x_e, speed_e = advance(v_e, a_e, times)
        x_o, speed_o = advance(v_o[:, None], scene.accel[:, k, None], times[None, :])
        ahead = np.isin(lane_o, [lane, target]) & (s_o > s_e) & ~follower
        if ahead.any():
            headway = (s_o[ahead, None] + x_o[ahead]) - (s_e + x_e) - VEHICLE_LENGTH
            min_headway = min(min_headway, float(headway.min()))
        s_e, v_e = s_e + float(x_e[-1]), float(speed_e[-1])
        s_o, v_o = s_o + x_o[:, -1], speed_o[:, -1]
        if target != lane:
            elapsed += period
            if elapsed >= params.lane_change_duration - 1e-9:
                lane, elapsed = target, 0.0
    return MultiLaneResult(min_headway=min_headway, emergency_steps=n_es, lane_changes=n_changes)
