"""Lane-change incentive features derived from a CAV's own observation (``--incentive-features``).

MOBIL (Kesting, Treiber & Helbing, TRR 1999, 2007) decides a lane change from a handful of IDM
accelerations: the ego's own behind its current leader and behind the leader of the target lane, and the
deceleration the target lane's follower would need behind the ego. A recurrent network can in principle
compute these from the raw observation, but from the few thousand gradient steps a run affords here it
learns them poorly (a critic's lane-change advantages came out ~40 times smaller than counterfactual
roll-outs measure). These features give both networks the quantities directly. They are a deterministic
function of the observation vector itself, read through ``cavshield.env.sensing.observation_layout.ObservationLayout.decode``
(own speed and desired speed, and the own-sensor slots ahead/behind in the own/left/right lane), so the policy stays decentralised and uses
exactly what its own sensors report, noise included — not the ground truth the rule baselines read.

Appended features (``INCENTIVE_SIZE`` = 8, each divided by ``accel_scale`` and clipped to [-1, 1]):

====  =====================================================================================
+0    a_own: IDM acceleration of the ego behind its current leader (free road if none sensed)
+1    a_left - a_own: the gain of being behind the left lane's leader (-1 if there is no left lane)
+2    a_right - a_own: the same to the right (-1 if there is no right lane)
+3    -a (d*/d)^2 of the left lane's follower behind the ego: the IDM interaction term it would get
      after a cut-in (0 if none sensed or no lane), d* = d0 + v_f T + v_f (v_f - v) / (2 sqrt(ab)); a
      lower bound on its acceleration ã_f' (the free-road term, which needs its unknown desired speed, is
      >= 0 below that speed), so ``>= -b_safe`` is MOBIL's safety criterion made conservative
+4    the same for the right lane's follower
+5    ã_f' - a_f': the acceleration change a cut-in imposes on the left lane's follower (behind the ego
      instead of behind the left leader; 0 if no follower sensed or no lane), MOBIL's Δa_f'
+6    the same for the right lane
+7    ã_f - a_f: the acceleration the own lane's follower gains when the ego leaves (behind the ego's
      leader instead of the ego; 0 if no follower sensed), MOBIL's Δa_f
====  =====================================================================================

In +5 .. +7 both accelerations share the follower's speed and desired speed, so its free-road term
cancels and only the interaction terms ``-a (d*/d)^2`` remain: with the leader's distance ``d`` and speed
read from the sensor slots (a follower's distance to a side leader is the sum of the two centre
distances to the ego), these are MOBIL's politeness terms exactly, not an approximation. With them,
:func:`mobil_proposals` is MOBIL (Kesting et al. 2007, ``cavshield.env.vehicles.mobil``) on the CAV's own sensor readings.
"""

from __future__ import annotations

import numpy as np

from cavshield.env.sensing.detections import Slot
from cavshield.env.sensing.observation_layout import OBS_SIZE, DecodedObservation, ObservationConfig, ObservationLayout
from cavshield.env.state import VEHICLE_LENGTH
from cavshield.env.vehicles.idm import IDMParams, centre_distance, desired_gap, idm_acceleration, not_zero

#: Number of appended incentive features.
INCENTIVE_SIZE = 8


def sensed_neighbour(obs: DecodedObservation, slot: int):
    """``(present, bumper gap [m], speed [m/s])`` of the vehicle in own-sensor ``slot``
    (``cavshield.env.sensing.detections.Slot``) of decoded observations (float64, shape ``(...)``); the gap is
    ``+inf`` where nothing is sensed, the speed is own speed plus the sensed relative speed."""
    present = obs.sensor_present[..., slot]
    gap = np.where(present, obs.sensor_gap[..., slot], np.inf)
    return present, gap, obs.speed + obs.sensor_rel_speed[..., slot]


def incentive_features(
    features: np.ndarray,
    config: ObservationConfig = ObservationConfig(),
    idm: IDMParams = IDMParams(),
    vehicle_length: float = VEHICLE_LENGTH,
) -> np.ndarray:
    """``(..., INCENTIVE_SIZE)`` float32 incentive features (module docstring) of observations ``(..., F)``
    (columns after the first F, such as the planner's appended features, are ignored).

    ``config`` must be the observation's configuration (its scales and sensor range decode the vector);
    ``vehicle_length`` [m] turns sensed bumper-to-bumper gaps into IDM's centre distances.
    """
    return _incentives(
        ObservationLayout(config).decode(features[..., :OBS_SIZE]), config.accel_scale, idm, vehicle_length
    )


def _incentives(obs: DecodedObservation, a_scale: float, idm: IDMParams, vehicle_length: float) -> np.ndarray:
    """:func:`incentive_features` of decoded observations; ``a_scale`` [m/s^2] divides the accelerations."""
    speed = obs.speed
    desired = np.maximum(obs.desired_speed, 1e-3)

    def neighbour(slot):
        present, gap, neighbour_speed = sensed_neighbour(obs, slot)
        return present, centre_distance(gap, vehicle_length, vehicle_length), neighbour_speed

    def behind_leader(slot):
        _, distance, lead_speed = neighbour(slot)
        return idm_acceleration(speed, desired, distance, lead_speed, idm)

    own = behind_leader(Slot.AHEAD_OWN)
    left_exists, right_exists = obs.left_lane_exists, obs.right_lane_exists
    gain_left = np.where(left_exists, (behind_leader(Slot.AHEAD_LEFT) - own) / a_scale, -1.0)
    gain_right = np.where(right_exists, (behind_leader(Slot.AHEAD_RIGHT) - own) / a_scale, -1.0)

    def interaction(follower_speed, distance, leader_speed):
        """-a (d*/d)^2 of a follower at ``distance`` behind a leader (0 for a free road, d = inf)."""
        finite = np.isfinite(distance)
        ratio = desired_gap(follower_speed, leader_speed, idm) / not_zero(np.where(finite, distance, 1.0))
        return np.where(finite, -idm.accel_comfort * ratio * ratio, 0.0)

    def follower_terms(behind_slot, ahead_slot, exists):
        """(ã_f' lower bound, ã_f' - a_f') of the follower in ``behind_slot``'s lane if the ego cuts in there."""
        present, d_follower, follower_speed = neighbour(behind_slot)
        _, d_leader, leader_speed = neighbour(ahead_slot)
        counted = present & exists
        after = interaction(follower_speed, np.where(counted, d_follower, np.inf), speed)
        before = interaction(follower_speed, np.where(counted, d_follower + d_leader, np.inf), leader_speed)
        return np.where(counted, after, 0.0) / a_scale, np.where(counted, after - before, 0.0) / a_scale

    cut_in_left, change_left = follower_terms(Slot.BEHIND_LEFT, Slot.AHEAD_LEFT, left_exists)
    cut_in_right, change_right = follower_terms(Slot.BEHIND_RIGHT, Slot.AHEAD_RIGHT, right_exists)
    present, d_old, old_speed = neighbour(Slot.BEHIND_OWN)
    _, d_lead, lead_speed = neighbour(Slot.AHEAD_OWN)
    old_gain = (
        np.where(
            present,
            interaction(old_speed, np.where(present, d_old + d_lead, np.inf), lead_speed)
            - interaction(old_speed, d_old, speed),
            0.0,
        )
        / a_scale
    )
    out = np.stack(
        [own / a_scale, gain_left, gain_right, cut_in_left, cut_in_right, change_left, change_right, old_gain], axis=-1
    )
    return np.clip(np.nan_to_num(out, nan=0.0), -1.0, 1.0).astype(np.float32)


def mobil_proposals(
    features: np.ndarray,
    politeness: float = 1.0,
    threshold: float = 0.5,
    max_braking: float = 2.0,
    config: ObservationConfig = ObservationConfig(),
) -> np.ndarray:
    """``(..., )`` int64 behaviour proposals of MOBIL (``cavshield.env.vehicles.mobil``) on the CAV's own observation ``(..., F)``.

    A side lane is accepted if it exists, the follower there would not need to brake harder than
    ``max_braking`` b_safe [m/s^2] (feature +3/+4, conservative) and ``gain + politeness (Δa_f' + Δa_f) >=
    threshold`` Δa_th [m/s^2]; right wins when both are (MOBIL's order in highway-env). Everything is read
    from the sensor slots, noise and range included, so this is the rule a CAV without ground truth can run.

    >>> from cavshield.env.sensing.observation_layout import OwnFeature as Own, SensorFeature as Sensor
    >>> layout = ObservationLayout(); f = np.zeros(layout.size, np.float32)
    >>> f[Own.SPEED], f[Own.DESIRED_SPEED], f[Own.LEFT_LANE_EXISTS] = 0.5, 0.75, 1.0  # 20 m/s, wants 30, a left lane
    >>> for feature, value in ((Sensor.PRESENT, 1.0), (Sensor.GAP, 0.2), (Sensor.REL_SPEED, -5 / 40)):
    ...     f[layout.sensor_index(feature, Slot.AHEAD_OWN)] = value  # a leader 20 m ahead, 5 m/s slower
    >>> mobil_proposals(f[None]).tolist()  # the free left lane pays: CL
    [1]
    """
    from cavshield.shield.actions import Behaviour

    obs = ObservationLayout(config).decode(features[..., :OBS_SIZE])
    inc = _incentives(obs, config.accel_scale, IDMParams(), VEHICLE_LENGTH).astype(np.float64) * config.accel_scale
    polite_left = politeness * (inc[..., 5] + inc[..., 7])
    polite_right = politeness * (inc[..., 6] + inc[..., 7])
    left_ok = obs.left_lane_exists & (inc[..., 3] >= -max_braking) & (inc[..., 1] + polite_left >= threshold)
    right_ok = obs.right_lane_exists & (inc[..., 4] >= -max_braking) & (inc[..., 2] + polite_right >= threshold)
    proposal = np.where(right_ok, int(Behaviour.CR), np.where(left_ok, int(Behaviour.CL), int(Behaviour.KL)))
    return proposal.astype(np.int64)


class EpisodeClock:
    """Decisions taken since each environment's episode started, ``(B,)`` int64, from the ``start`` flags a
    policy receives (the clock of the time feature and of ``cavshield.planner.baselines.QuietEnding``).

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


#: Shared detections within this distance along the road of the receiver are alongside it, not ahead of it. [m]
ALONGSIDE = VEHICLE_LENGTH
#: Own-sensor ahead slots and their lane offsets (detected lane - own lane; left is lane - 1).
AHEAD_SLOTS = ((Slot.AHEAD_OWN, 0), (Slot.AHEAD_LEFT, -1), (Slot.AHEAD_RIGHT, 1))


def with_shared_leaders(
    features: np.ndarray, config: ObservationConfig = ObservationConfig(), vehicle_length: float = VEHICLE_LENGTH
) -> np.ndarray:
    """Observations ``(..., F)`` whose own-sensor *ahead* slots (own, left, right lane) hold the nearest vehicle
    ahead in that lane that the own sensors or the leaders' shared detections report (``Args.shared_leaders``).

    A shared detection counts for the lane offset ``o`` if it is present, its lane offset rounds to ``o`` and
    its centre is more than :data:`ALONGSIDE` ahead of the receiver's (arc offset ``x``); its bumper gap is
    ``x - vehicle_length`` (both 5 m long) and its speed the receiver's plus the shared relative speed. Where
    it is nearer than the own slot's vehicle (or the slot is empty) it replaces the slot's present flag, gap,
    distance, arc offset and relative speed (angles are left as they are). Without shared detections
    (``share_vision`` False, no V2V) the observation is returned unchanged, so the "no shared features" ablation
    keeps exactly its own sensors. What the leaders share can so reach the MOBIL / speed-gain quantities the
    prior rule and the incentive features compute from the own-sensor slots: a stalled car hidden behind a bend.
    """
    from cavshield.env.sensing.observation_layout import SensorFeature

    out = np.array(features, dtype=np.float32, copy=True)
    layout = ObservationLayout(config)
    obs = layout.decode(out[..., :OBS_SIZE])
    present = obs.shared_present
    if not np.any(present):
        return out
    arc, lane = obs.shared_arc_offset, obs.shared_lane_offset
    flat = present.shape[:-2] + (-1,)
    for slot, offset in AHEAD_SLOTS:
        candidate = present & (np.abs(lane - offset) < 0.5) & (arc > ALONGSIDE)
        gap = np.where(candidate, arc - vehicle_length, np.inf).reshape(flat)
        best = np.argmin(gap, axis=-1)
        shared_gap = np.take_along_axis(gap, best[..., None], -1)[..., 0]
        shared_arc = np.take_along_axis(arc.reshape(flat), best[..., None], -1)[..., 0]
        shared_rel = np.take_along_axis(obs.shared_rel_speed.reshape(flat), best[..., None], -1)[..., 0]
        own_gap = np.where(obs.sensor_present[..., slot], obs.sensor_gap[..., slot], np.inf)
        nearer = np.isfinite(shared_gap) & (shared_gap < own_gap)
        scale = layout.sensor_length_scale
        values = {
            SensorFeature.PRESENT: 1.0,
            SensorFeature.GAP: shared_gap / scale,
            SensorFeature.DISTANCE: shared_arc / scale,
            SensorFeature.ARC_OFFSET: shared_arc / scale,
            SensorFeature.REL_SPEED: shared_rel / config.speed_scale,
        }
        for feature, value in values.items():
            index = layout.sensor_index(feature, slot)
            out[..., index] = np.where(nearer, value, out[..., index])
    return out


def policy_features(
    features: np.ndarray, episode_step: np.ndarray, incentives: bool, time_horizon, shared_leaders: bool = False
) -> np.ndarray:
    """The networks' input ``(B, C, F')``: the observation (with :func:`with_shared_leaders` if ``shared_leaders``),
    then the incentive features (if ``incentives``), then the remaining episode fraction (if ``time_horizon`` is
    not None; ``episode_step`` ``(B,)``)."""
    out = np.asarray(features, dtype=np.float32)
    if shared_leaders:
        out = with_shared_leaders(out)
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
