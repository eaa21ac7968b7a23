"""Single-lane closed loop of the shield against a scripted leader, checked between control instants.

One *scenario* (batched over ``B``): an initial state inside the invariant, the leader's acceleration at
every control step (within [-b_other, a_other_max]), the ego controller's desired acceleration at every
step, and the perception error at every step as fractions in [-1, 1] of the configured bounds. Each
step the shield (:func:`cavshield.shield.mapping.map_actions`, via :mod:`cavshield.verify.adapter`) is told the
*measured* gap and leader speed -- taken ``floor(v2v_max_age / ε)`` periods ago when a V2V age is
configured (stale information, with the ego's own travel since), off by the perception error --, decides, and both vehicles move exactly (:mod:`cavshield.verify.kinematics`)
for one control period ε; the headway is checked at ``substeps`` instants of every period and the
invariant at every control instant, on the true state.

Margin of a scenario: min over all instants of (headway - D_s) and of the invariant's slack [m];
the closed-loop property is margin > 0.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.shield.actions import Behaviour
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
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

    @property
    def n_steps(self) -> int:
        """T."""
        return self.leader_accel.shape[1]

    def to_dict(self, index: int) -> dict[str, Any]:
        """Scenario ``index`` as JSON-serialisable lists (exact float64 round trip)."""
        return {f.name: (getattr(self, f.name)[index].tolist()) for f in dataclasses.fields(self)}

    @staticmethod
    def from_dicts(items: list[dict[str, Any]]) -> Scenarios:
        """Stack scenarios given as :meth:`to_dict` dictionaries."""
        return Scenarios(
            **{
                f.name: np.array([item[f.name] for item in items], dtype=np.float64)
                for f in dataclasses.fields(Scenarios)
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
        inputs = measured_shield_input(
            measured_gap,
            measured_speed,
            v_e,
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
