"""Time-weighted speed-gain lane choice on a CAV's own observation (``--policy-prior speed-gain``).

MOBIL (``cavshield.planner.incentive_features.mobil_proposals``) scores a lane change by instantaneous IDM accelerations. On
the evaluated objective — the mean speed of *all* vehicles over a T-step episode at a comfort that every
lane change lowers (paper Eq. 5: c = 1 for the 2 s of a change instead of 3) — two things it does not see
decide what a change is worth:

* **how long the gain lasts**: a change that lets a vehicle go Δv faster for the τ seconds left in the
  episode adds Δv·τ metres to the distance driven, so the same change is worth less near the end;
* **speeds, not accelerations**: a vehicle already crawling behind a slow leader has a small IDM
  acceleration advantage although the speed it could drive is far higher, and a CAV that is slower than
  its follower gains nothing itself by moving aside but frees the follower.

The rule therefore values a change of CAV i to the adjacent lane k as the distance gained in the time left,

    V_k = τ · ( G_k + p · (g_f − l_f') ),    τ = (T − t) · Δt_decision  [s],

and proposes the best lane with ``V_k > θ`` (``threshold`` θ [m]), else KL. The terms use the anticipated
speed of a vehicle with desired speed v0 behind a leader at bumper gap g driving u:

    ū(v0, g, u) = min(v0, u) if g < L (``look_ahead``), else v0,

* G_k = ū(v0_i, leader in k) − ū(v0_i, own leader): the CAV's own gain (it knows its desired speed);
* g_f = ū(v̂0_f, own leader at the gap f would get) − min(v̂0_f, ū_i): what the old follower f gains when i
  leaves (counted when f is within L behind);
* l_f' = max(0, ū(v̂0_f', leader in k) − min(v̂0_f', ū_k)): what the new follower f' loses behind i;
* p: politeness (MOBIL's factor, on speeds).

A follower's desired speed is not observed; v̂0 inverts IDM's steady state behind its current leader
(0 = 1 − (v/v0)^4 − (d*/d)^2, so v0 = v / (1 − (d*/d)^2)^(1/4) with d* the IDM desired distance at the
sensed closing speed), clipped to [v, v + ``speed_cap``]; a follower closer than d* is held up by at
least ``speed_cap``. Safety (as MOBIL's b_safe): neither the CAV behind the new leader nor the new
follower behind the CAV may need to brake harder than ``max_braking`` (IDM accelerations; Φ still checks
every change). Everything comes from the own sensor slots (read with
``cavshield.env.sensing.observation_layout.ObservationLayout.decode``), noise and range included, so this is a rule a CAV runs without ground truth; the sensor range (100 m) covers L.

On validation scenarios (seed 777, 256 episodes) the same rule on the ground truth with the true desired
speeds is +0.0245 m/s faster than IDM + MOBIL at +0.0005 of gap acceptance's comfort; from the own
observation, with v̂0, it is +0.0254 / +0.0005.
"""

from __future__ import annotations

import numpy as np

from cavshield.env.sensing.detections import Slot
from cavshield.env.sensing.observation_layout import OBS_SIZE, DecodedObservation, ObservationConfig, ObservationLayout
from cavshield.env.state import VEHICLE_LENGTH
from cavshield.env.vehicles.idm import IDMParams, centre_distance, desired_gap, idm_acceleration
from cavshield.planner.incentive_features import sensed_neighbour
from cavshield.shield.actions import Behaviour

#: Default θ: distance [m] a change must gain in the time left (chosen on the validation scenarios, seed 777).
DEFAULT_THRESHOLD = 120.0
#: Default look-ahead L [m] within which a leader caps the anticipated speed.
DEFAULT_LOOK_AHEAD = 80.0
#: Default cap [m/s] on how much faster than its speed a follower is estimated to want to drive.
DEFAULT_SPEED_CAP = 8.0


def estimated_desired_speed(
    speed: np.ndarray,
    distance: np.ndarray,
    leader_speed: np.ndarray,
    idm: IDMParams = IDMParams(),
    speed_cap: float = DEFAULT_SPEED_CAP,
) -> np.ndarray:
    """v̂0 [m/s] of an IDM vehicle at ``speed`` [m/s], ``distance`` [m] (centre to centre, inf: no leader)
    behind a leader at ``leader_speed`` [m/s], assuming it is in IDM's steady state: the v0 that makes its
    IDM acceleration zero, clipped to [v, v + speed_cap] (v + speed_cap where d <= d*, v without a leader).

    >>> p = IDMParams()  # v = 20 behind a leader at 20 m/s, 80 m away: d* = 40, (d*/d)^2 = 1/4
    >>> round(float(estimated_desired_speed(20.0, 80.0, 20.0, p)), 4)  # 20 / 0.75^(1/4)
    21.4914
    >>> float(idm_acceleration(20.0, 21.49140, 80.0, 20.0, p)) < 1e-4
    True
    """
    speed = np.asarray(speed, dtype=np.float64)
    finite = np.isfinite(distance)
    d = np.where(finite, distance, 1.0)
    ratio = np.where(
        finite, np.maximum(desired_gap(speed, np.where(finite, leader_speed, 0.0), idm), 0.0) / np.maximum(d, 1e-3), 0.0
    )
    base = 1.0 - ratio * ratio
    estimate = np.where(base > 1e-6, speed / np.maximum(base, 1e-6) ** 0.25, speed + speed_cap)
    return np.clip(estimate, speed, speed + speed_cap)


def speed_gain_values(
    features: np.ndarray,
    remaining_time: np.ndarray,
    politeness: float = 1.0,
    look_ahead: float = DEFAULT_LOOK_AHEAD,
    speed_cap: float = DEFAULT_SPEED_CAP,
    max_braking: float = 2.0,
    min_own_gain: float = 0.0,
    config: ObservationConfig = ObservationConfig(),
    idm: IDMParams = IDMParams(),
    vehicle_length: float = VEHICLE_LENGTH,
) -> np.ndarray:
    """``(..., 2)`` float64: V_left, V_right [m] of the module docstring for observations ``(..., F)``
    (columns after the first F are ignored);
    ``-inf`` where the lane does not exist or the change fails the braking test. ``remaining_time`` τ [s]
    broadcasts against ``features.shape[:-1]``; a change whose own gain G_k is below ``min_own_gain`` [m/s]
    is not considered."""
    obs = ObservationLayout(config).decode(features[..., :OBS_SIZE])
    return _speed_gain_values(
        obs, remaining_time, politeness, look_ahead, speed_cap, max_braking, min_own_gain, idm, vehicle_length
    )


def _speed_gain_values(
    obs: DecodedObservation,
    remaining_time: np.ndarray,
    politeness: float,
    look_ahead: float,
    speed_cap: float,
    max_braking: float,
    min_own_gain: float,
    idm: IDMParams,
    vehicle_length: float,
) -> np.ndarray:
    """:func:`speed_gain_values` of decoded observations."""
    speed = obs.speed
    desired = np.maximum(obs.desired_speed, 1e-3)

    def sensed(slot):
        return sensed_neighbour(obs, slot)

    def anticipated(v0, gap, leader_speed):
        return np.where(gap < look_ahead, np.minimum(v0, leader_speed), v0)

    def centre(gap):
        return centre_distance(gap, vehicle_length, vehicle_length)

    _, lead_gap, lead_speed = sensed(Slot.AHEAD_OWN)
    own_now = anticipated(desired, lead_gap, lead_speed)
    # the old follower: now behind the CAV, after the change behind the CAV's leader
    fol_present, fol_gap, fol_speed = sensed(Slot.BEHIND_OWN)
    fol_v0 = estimated_desired_speed(fol_speed, centre(fol_gap), speed, idm, speed_cap)
    gap_after = fol_gap + vehicle_length + lead_gap  # inf without a leader
    old_gain = np.where(
        fol_present & (fol_gap < look_ahead),
        anticipated(fol_v0, gap_after, lead_speed) - np.minimum(fol_v0, own_now),
        0.0,
    )
    tau = np.asarray(remaining_time, dtype=np.float64)
    values = []
    for exists, ahead, behind in (
        (obs.left_lane_exists, Slot.AHEAD_LEFT, Slot.BEHIND_LEFT),
        (obs.right_lane_exists, Slot.AHEAD_RIGHT, Slot.BEHIND_RIGHT),
    ):
        _, k_gap, k_speed = sensed(ahead)
        new_present, new_gap, new_speed = sensed(behind)
        own_k = anticipated(desired, k_gap, k_speed)
        new_v0 = estimated_desired_speed(new_speed, centre(new_gap + vehicle_length + k_gap), k_speed, idm, speed_cap)
        new_before = anticipated(new_v0, new_gap + vehicle_length + k_gap, k_speed)
        new_loss = np.where(
            new_present & (new_gap < look_ahead), np.maximum(0.0, new_before - np.minimum(new_v0, own_k)), 0.0
        )
        # braking test: the CAV behind the new leader, the new follower behind the CAV
        own_accel = idm_acceleration(speed, desired, centre(k_gap), k_speed, idm)
        new_accel = idm_acceleration(new_speed, new_v0, centre(new_gap), speed, idm)
        safe = (
            (own_accel >= -max_braking)
            & (~new_present | (new_accel >= -max_braking))
            & (own_k - own_now >= min_own_gain)
        )
        value = tau * ((own_k - own_now) + politeness * (old_gain - new_loss))
        values.append(np.where(exists & safe, value, -np.inf))
    return np.stack(values, axis=-1)


def speed_gain_proposals(
    features: np.ndarray,
    remaining_time: np.ndarray,
    threshold: float = DEFAULT_THRESHOLD,
    politeness: float = 1.0,
    look_ahead: float = DEFAULT_LOOK_AHEAD,
    speed_cap: float = DEFAULT_SPEED_CAP,
    max_braking: float = 2.0,
    min_own_gain: float = 0.0,
    config: ObservationConfig = ObservationConfig(),
) -> np.ndarray:
    """``(..., )`` int64 behaviour proposals: the adjacent lane with the largest V_k if V_k > ``threshold`` θ
    [m] (left on a tie), else KL; CAVs already changing lane keep proposing KL.

    >>> from cavshield.env.sensing.observation_layout import OwnFeature as Own, SensorFeature as Sensor
    >>> layout = ObservationLayout(); f = np.zeros(layout.size, np.float32)
    >>> f[Own.SPEED], f[Own.DESIRED_SPEED], f[Own.LEFT_LANE_EXISTS] = 0.5, 0.75, 1.0  # 20 m/s, wants 30, a left lane
    >>> f[layout.sensor_index(Sensor.PRESENT, Slot.AHEAD_OWN)] = 1.0  # a leader 20 m ahead at 20 m/s
    >>> f[layout.sensor_index(Sensor.GAP, Slot.AHEAD_OWN)] = 0.2
    >>> speed_gain_proposals(f[None], np.array([50.0])).tolist()  # 50 s x 10 m/s = 500 m > 120 m: CL
    [1]
    >>> speed_gain_proposals(f[None], np.array([10.0])).tolist()  # 10 s x 10 m/s = 100 m: KL
    [0]
    """
    obs = ObservationLayout(config).decode(features[..., :OBS_SIZE])
    values = _speed_gain_values(
        obs, remaining_time, politeness, look_ahead, speed_cap, max_braking, min_own_gain, IDMParams(), VEHICLE_LENGTH
    )
    changing = obs.changing_left | obs.changing_right
    best = np.where(values[..., 1] > values[..., 0], 1, 0)
    best_value = np.take_along_axis(values, best[..., None], axis=-1)[..., 0]
    accept = (best_value > threshold) & ~changing
    proposal = np.where(accept, np.where(best == 1, int(Behaviour.CR), int(Behaviour.CL)), int(Behaviour.KL))
    return proposal.astype(np.int64)
