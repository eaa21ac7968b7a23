"""Lane-change incentive features derived from a CAV's own observation (``--incentive-features``).

MOBIL (Kesting, Treiber & Helbing, TRR 1999, 2007) decides a lane change from a handful of IDM
accelerations: the ego's own behind its current leader and behind the leader of the target lane, and the
deceleration the target lane's follower would need behind the ego. A recurrent network can in principle
compute these from the raw observation, but from the few thousand gradient steps a run affords here it
learns them poorly (a critic's lane-change advantages came out ~40 times smaller than counterfactual
roll-outs measure, README "Fourth round"). These features give both networks the quantities directly. They are a deterministic
function of the observation vector itself (``env.observation`` layout: own speed and desired speed, and
the own-sensor slots ahead/behind in the own/left/right lane), so the policy stays decentralised and uses
exactly what its own sensors report, noise included — not the ground truth the rule baselines read.

Appended features (``INCENTIVE_SIZE`` = 5, each divided by ``accel_scale`` and clipped to [-1, 1]):

====  =====================================================================================
+0    a_own: IDM acceleration of the ego behind its current leader (free road if none sensed)
+1    a_left - a_own: the gain of being behind the left lane's leader (-1 if there is no left lane)
+2    a_right - a_own: the same to the right (-1 if there is no right lane)
+3    -a (d*/d)^2 of the left lane's follower behind the ego: the IDM interaction term it would get
      after a cut-in (0 if none sensed or no lane), d* = d0 + v_f T + v_f (v_f - v) / (2 sqrt(ab))
+4    the same for the right lane's follower
====  =====================================================================================
"""
from __future__ import annotations

import numpy as np

from env.idm import IDMParams, centre_distance, desired_gap, idm_acceleration, not_zero
from env.observation import DESIRED_SPEED_INDEX, SENSOR_START, ObservationConfig
from env.sensors import N_SLOTS, SLOT_NAMES
from env.state import VEHICLE_LENGTH

#: Number of appended incentive features.
INCENTIVE_SIZE = 5
_AHEAD_OWN, _AHEAD_LEFT, _AHEAD_RIGHT, _BEHIND_LEFT, _BEHIND_RIGHT = (
    SLOT_NAMES.index(name) for name in ("ahead_own", "ahead_left", "ahead_right", "behind_left", "behind_right"))
#: Per-slot features used (``env.observation`` layout: 0 present, 2 gap / R_s, 4 rel_speed / speed_scale).
_PRESENT, _GAP, _REL_SPEED = 0, 2, 4
#: Own-state flags: a lane exists to the left, to the right.
_LEFT_EXISTS, _RIGHT_EXISTS = 7, 8


def _slot(features: np.ndarray, feature: int, slot: int) -> np.ndarray:
    """Feature ``feature`` of own-sensor slot ``slot`` (feature-major block at ``SENSOR_START``)."""
    return features[..., SENSOR_START + N_SLOTS * feature + slot]


def incentive_features(features: np.ndarray, config: ObservationConfig = ObservationConfig(),
                       idm: IDMParams = IDMParams(), vehicle_length: float = VEHICLE_LENGTH) -> np.ndarray:
    """``(..., INCENTIVE_SIZE)`` float32 incentive features (module docstring) of observations ``(..., F)``.

    ``config`` must be the observation's configuration (its scales and sensor range decode the vector);
    ``vehicle_length`` [m] turns sensed bumper-to-bumper gaps into IDM's centre distances.
    """
    f = np.asarray(features, dtype=np.float64)
    v_scale, a_scale, r_s = config.speed_scale, config.accel_scale, config.sensors.sensor_range
    speed = f[..., 0] * v_scale
    desired = np.maximum(f[..., DESIRED_SPEED_INDEX] * v_scale, 1e-3)

    def neighbour(slot):
        present = _slot(f, _PRESENT, slot) > 0.5
        distance = np.where(present, centre_distance(_slot(f, _GAP, slot) * r_s, vehicle_length, vehicle_length),
                            np.inf)
        return present, distance, speed + _slot(f, _REL_SPEED, slot) * v_scale

    def behind_leader(slot):
        _, distance, lead_speed = neighbour(slot)
        return idm_acceleration(speed, desired, distance, lead_speed, idm)

    own = behind_leader(_AHEAD_OWN)
    left_exists, right_exists = f[..., _LEFT_EXISTS] > 0.5, f[..., _RIGHT_EXISTS] > 0.5
    gain_left = np.where(left_exists, (behind_leader(_AHEAD_LEFT) - own) / a_scale, -1.0)
    gain_right = np.where(right_exists, (behind_leader(_AHEAD_RIGHT) - own) / a_scale, -1.0)

    def follower_interaction(slot, exists):
        present, distance, follower_speed = neighbour(slot)
        ratio = desired_gap(follower_speed, speed, idm) / not_zero(np.where(present, distance, 1.0))
        return np.where(present & exists, -idm.accel_comfort * ratio * ratio / a_scale, 0.0)

    out = np.stack([own / a_scale, gain_left, gain_right, follower_interaction(_BEHIND_LEFT, left_exists),
                    follower_interaction(_BEHIND_RIGHT, right_exists)], axis=-1)
    return np.clip(np.nan_to_num(out, nan=0.0), -1.0, 1.0).astype(np.float32)


class EpisodeClock:
    """Decisions taken since each environment's episode started, ``(B,)`` int64, from the ``start`` flags a
    policy receives (the clock of the time feature and of ``planner.baselines.QuietEnding``).

    >>> clock = EpisodeClock()
    >>> [clock.tick(np.array(s)).tolist() for s in ([True, True], [False, False], [False, True])]
    [[0, 0], [1, 1], [2, 0]]
    """

    def __init__(self) -> None:
        self.step = np.zeros(0, dtype=np.int64)

    def reset(self, batch_size: int) -> None:
        """All clocks to 0."""
        self.step = np.zeros(batch_size, dtype=np.int64)

    def tick(self, start: np.ndarray) -> np.ndarray:
        """Advance one decision (0 where ``start``) and return the clocks."""
        start = np.asarray(start, dtype=bool)
        if self.step.shape != start.shape:
            self.step = np.zeros(start.shape, dtype=np.int64)
        self.step = np.where(start, 0, self.step + 1)
        return self.step


def policy_features(features: np.ndarray, episode_step: np.ndarray, incentives: bool,
                    time_horizon) -> np.ndarray:
    """The networks' input ``(B, C, F')``: the observation, then the incentive features (if ``incentives``),
    then the remaining episode fraction (if ``time_horizon`` is not None; ``episode_step`` ``(B,)``)."""
    out = np.asarray(features, dtype=np.float32)
    if incentives:
        out = np.concatenate([out, incentive_features(out)], axis=-1)
    if time_horizon is not None:
        out = with_time_feature(out, episode_step, time_horizon)
    return out


def with_time_feature(features: np.ndarray, episode_step: np.ndarray, horizon: int) -> np.ndarray:
    """``features`` ``(B, C, F)`` with the remaining episode fraction ``clip((T - t) / T, 0, 1)`` appended
    as feature F (``Args.time_feature``); ``episode_step`` t ``(B,)`` decisions taken, ``horizon`` T.

    >>> with_time_feature(np.zeros((2, 1, 1), np.float32), np.array([0, 45]), 60)[:, 0, 1].tolist()
    [1.0, 0.25]
    """
    remaining = np.clip((horizon - np.asarray(episode_step, dtype=np.float64)) / horizon, 0.0, 1.0)
    column = np.broadcast_to(remaining.astype(features.dtype)[:, None, None], features.shape[:2] + (1,))
    return np.concatenate([features, column], axis=-1)
