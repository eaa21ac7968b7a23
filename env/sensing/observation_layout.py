"""Layout of the per-CAV observation vector (feature indices, block sizes, the :class:`ObservationConfig` scales)
and its reader (:class:`ObservationLayout`, :class:`DecodedObservation`).

Scales (fields of :class:`ObservationConfig`): speeds by ``speed_scale`` (40 m/s), accelerations by
``accel_scale`` (6 m/s^2), own-sensor lengths by the sensor range ``R_s``, V2V lengths by
``R_c + R_s`` (the comm range plus the sensor range: the farthest a shared detection can be), angles by
pi, ages by ``max_age_steps``, lane differences by 2 (the farthest lane a shared detection can be in,
relative to the receiver, on any road).

Layout (``F = obs_size = 14 + 6*7 + 3*(11 + 6*7) = 215``):

============  ====  ===========================================================================
index         size  content
============  ====  ===========================================================================
0             1     own speed / speed_scale
1             1     own acceleration / accel_scale
2             1     lane / (K - 1) (0 leftmost, 1 rightmost; 0 on a one-lane road)
3             1     lateral offset from the source lane centre / lane width
4             1     lane-change progress, elapsed / lane_change_duration (0 when keeping lane)
5, 6          2     changing left, changing right (0/1)
7, 8          2     a lane exists to the left, to the right (0/1)
9 .. 12       4     executed behaviour one-hot (KL, CL, CR, ES)
13            1     own desired (cruise set) speed / speed_scale
14 .. 55      7x6   own sensors, feature-major: feature ``f`` of slot ``k`` (``cavshield.env.sensing.detections.SLOT_NAMES``:
                    ahead own/left/right, behind own/left/right) at ``14 + 6f + k``; features
                    f = 0 present, 1 distance / R_s, 2 gap / R_s, 3 arc_offset / R_s,
                    4 rel_speed / speed_scale, 5 alpha / pi, 6 rotation / pi
56 .. 214     3x53  V2V sender ``m`` (``cavshield.env.sensing.v2v.SENDER_NAMES``: leader in own/left/right lane) at
                    ``56 + 53m``:
  +0          1       present (a message is held)
  +1          1       age / max_age_steps
  +2          1       sender's arc offset to the receiver (sent s - own s, wrapped) / (R_c + R_s)
  +3          1       (sender lane - own lane) / 2
  +4          1       (sender speed - own speed) / speed_scale
  +5          1       sender acceleration / accel_scale
  +6          1       sender lane-change progress
  +7 .. +10   4       shared action one-hot (KL, CL, CR, ES), zeros if ``share_actions`` is False
  +11 .. +52  7x6     shared detections, feature-major: feature ``f`` of the sender's slot ``k`` at
                      ``+11 + 6f + k`` (zeros if ``share_vision`` is False); f = 0 present,
                      1 (lane - own lane) / 2, 2 arc offset to the receiver / (R_c + R_s),
                      3 distance from the sender / R_s, 4 speed relative to the receiver /
                      speed_scale, 5 alpha / pi, 6 rotation / pi
============  ====  ===========================================================================

The builders are in :mod:`cavshield.env.sensing.observation`.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math

import numpy as np

from cavshield.env.sensing.detections import N_SLOTS
from cavshield.env.sensing.sensors import SensorConfig
from cavshield.env.sensing.v2v import N_SENDERS, V2VConfig
from cavshield.env.state import LANE_WIDTH
from cavshield.shield.actions import Behaviour


class OwnFeature(enum.IntEnum):
    """Index of each own-state feature in the observation vector (module docstring, rows 0 .. 13)."""

    SPEED = 0
    ACCEL = 1
    LANE = 2
    LATERAL_OFFSET = 3
    LANE_CHANGE_PROGRESS = 4
    CHANGING_LEFT = 5
    CHANGING_RIGHT = 6
    LEFT_LANE_EXISTS = 7
    RIGHT_LANE_EXISTS = 8
    BEHAVIOUR = 9
    """First of the ``N_BEHAVIOURS`` entries of the executed behaviour's one-hot (KL, CL, CR, ES)."""
    DESIRED_SPEED = 13


class SensorFeature(enum.IntEnum):
    """Feature ``f`` of an own-sensor slot (the slot's value sits at ``SENSOR_START + N_SLOTS * f + slot``)."""

    PRESENT = 0
    DISTANCE = 1
    GAP = 2
    ARC_OFFSET = 3
    REL_SPEED = 4
    ALPHA = 5
    ROTATION = 6


class SenderFeature(enum.IntEnum):
    """Offset of each header feature inside a V2V sender block (``V2V_START + SENDER_SIZE * m``)."""

    PRESENT = 0
    AGE = 1
    ARC_OFFSET = 2
    LANE_OFFSET = 3
    REL_SPEED = 4
    ACCEL = 5
    LANE_CHANGE_PROGRESS = 6
    ACTION = 7
    """First of the ``N_BEHAVIOURS`` entries of the shared action's one-hot (KL, CL, CR, ES)."""


class SharedFeature(enum.IntEnum):
    """Feature ``f`` of a shared detection (at ``SENDER_HEADER + N_SLOTS * f + slot`` inside the sender block)."""

    PRESENT = 0
    LANE_OFFSET = 1
    ARC_OFFSET = 2
    DISTANCE = 3
    REL_SPEED = 4
    ALPHA = 5
    ROTATION = 6


#: Index of the own desired (cruise set) speed / speed_scale, the last feature of the own-state block.
DESIRED_SPEED_INDEX = int(OwnFeature.DESIRED_SPEED)
#: Own-state block size.
OWN_SIZE = DESIRED_SPEED_INDEX + 1
#: Features per own-sensor slot.
SENSOR_FEATURES = len(SensorFeature)
#: Features of a sender's header (state + shared action).
SENDER_HEADER = int(SenderFeature.ACTION) + len(Behaviour)
#: Features per shared detection.
SHARED_FEATURES = len(SharedFeature)
#: Size of one sender block.
SENDER_SIZE = SENDER_HEADER + N_SLOTS * SHARED_FEATURES
#: Start of the own-sensor block.
SENSOR_START = OWN_SIZE
#: Start of the V2V block.
V2V_START = SENSOR_START + N_SLOTS * SENSOR_FEATURES
#: Observation size.
OBS_SIZE = V2V_START + N_SENDERS * SENDER_SIZE
#: Every feature is clipped to ``[-OBS_BOUND, OBS_BOUND]``.
OBS_BOUND = 1.0
#: Number of behaviour codes (KL, CL, CR, ES) in the one-hot blocks.
N_BEHAVIOURS = len(Behaviour)


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    """What a CAV observes and how it is scaled (the sensor and V2V models live here too)."""

    sensors: SensorConfig = SensorConfig()
    """Own sensors (range, noise); also the default :class:`cavshield.env.sensing.v2v.OracleFeatures` model."""
    v2v: V2VConfig = V2VConfig()
    """V2V channel (range, latency, loss)."""
    share_vision: bool = True
    """Include the received shared vision (False: zeros, the "no shared vision" ablation)."""
    share_actions: bool = True
    """Include the received shared actions (False: zeros)."""
    speed_scale: float = 40.0  # [m/s]
    """Speeds are divided by this (40 m/s = 89.5 mph, above every desired speed of the scenarios)."""
    accel_scale: float = 6.0  # [m/s^2]
    """Accelerations are divided by this (the physical clip of the simulator)."""

    def __post_init__(self) -> None:
        if not isinstance(self.sensors, SensorConfig):
            raise ValueError(f"ObservationConfig.sensors must be a SensorConfig, got {self.sensors!r}")
        if not isinstance(self.v2v, V2VConfig):
            raise ValueError(f"ObservationConfig.v2v must be a V2VConfig, got {self.v2v!r}")
        for name in ("share_vision", "share_actions"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ObservationConfig.{name} must be a bool, got {getattr(self, name)!r}")
        for name in ("speed_scale", "accel_scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"ObservationConfig.{name} must be a finite number > 0, got {value!r}")

    @property
    def obs_size(self) -> int:
        """Length ``F`` of the observation vector (independent of the flags: absent parts are zero)."""
        return OBS_SIZE


def obs_size(config: ObservationConfig | None = None) -> int:
    """Length of the observation vector.

    >>> obs_size()
    215
    """
    return OBS_SIZE


#: A flag or one-hot entry counts as set above this value (encoded as exactly 0 or 1).
FLAG_THRESHOLD = 0.5
#: Lane differences are divided by this (the farthest lane a shared detection can be in). [lanes]
LANE_OFFSET_SCALE = 2.0


def _one_hot_code(block: np.ndarray) -> np.ndarray:
    """int64 index of the set entry of one-hot ``block`` ``(..., n)``, -1 where none is set."""
    return np.where(block.max(axis=-1) > FLAG_THRESHOLD, block.argmax(axis=-1), -1).astype(np.int64)


@dataclasses.dataclass(frozen=True)
class ObservationLayout:
    """Where every quantity sits in the observation vector of ``config``, and how to read it back.

    The layout (module docstring) is fixed; ``config`` supplies the scales (``speed_scale``,
    ``accel_scale``, the sensor range ``R_s``, ``R_c + R_s``, ``max_age_steps``). Index helpers return
    positions in the ``F``-vector, so callers never hard-code offsets; :meth:`decode` inverts
    :func:`cavshield.env.sensing.observation.build_observation` (up to float32 round-off and the ``[-1, 1]`` clip).

    >>> layout = ObservationLayout()
    >>> layout.sensor_index(SensorFeature.GAP, 0), layout.sender_index(1, SenderFeature.PRESENT), layout.size
    (26, 109, 215)
    """

    config: ObservationConfig = ObservationConfig()
    """Scales and sharing flags of the encoded observation."""

    def __post_init__(self) -> None:
        if not isinstance(self.config, ObservationConfig):
            raise ValueError(f"ObservationLayout.config must be an ObservationConfig, got {self.config!r}")

    # ---- blocks --------------------------------------------------------------------------------
    @property
    def size(self) -> int:
        """Length ``F`` of the observation vector."""
        return OBS_SIZE

    @property
    def own(self) -> slice:
        """Own-state block (:class:`OwnFeature` indices)."""
        return slice(0, OWN_SIZE)

    @property
    def behaviour(self) -> slice:
        """The executed behaviour's one-hot (KL, CL, CR, ES) inside the own-state block."""
        return slice(int(OwnFeature.BEHAVIOUR), int(OwnFeature.BEHAVIOUR) + N_BEHAVIOURS)

    @property
    def sensors(self) -> slice:
        """Own-sensor block, feature-major ``(SENSOR_FEATURES, N_SLOTS)``."""
        return slice(SENSOR_START, V2V_START)

    @property
    def v2v(self) -> slice:
        """All V2V sender blocks, ``(N_SENDERS, SENDER_SIZE)``."""
        return slice(V2V_START, OBS_SIZE)

    # ---- indices -------------------------------------------------------------------------------
    @staticmethod
    def _check(name: str, value: int, limit: int) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < limit:
            raise ValueError(f"ObservationLayout: {name} must be an integer in [0, {limit}), got {value!r}")
        return int(value)

    def sensor_index(self, feature: int, slot: int) -> int:
        """Index of :class:`SensorFeature` ``feature`` of own-sensor ``slot`` (``cavshield.env.sensing.detections.Slot``)."""
        return (
            SENSOR_START
            + N_SLOTS * self._check("feature", feature, SENSOR_FEATURES)
            + self._check("slot", slot, N_SLOTS)
        )

    def sender(self, sender: int) -> slice:
        """Block of V2V ``sender`` (``cavshield.env.sensing.v2v.SENDER_NAMES`` order)."""
        start = V2V_START + SENDER_SIZE * self._check("sender", sender, N_SENDERS)
        return slice(start, start + SENDER_SIZE)

    def sender_index(self, sender: int, feature: int) -> int:
        """Index of header :class:`SenderFeature` ``feature`` of V2V ``sender``."""
        return self.sender(sender).start + self._check("feature", feature, SENDER_HEADER)

    def shared_action(self, sender: int) -> slice:
        """The shared action's one-hot (KL, CL, CR, ES) of V2V ``sender``."""
        start = self.sender(sender).start + int(SenderFeature.ACTION)
        return slice(start, start + N_BEHAVIOURS)

    def shared_vision(self, sender: int) -> slice:
        """Shared-vision block of V2V ``sender``, feature-major ``(SHARED_FEATURES, N_SLOTS)``."""
        block = self.sender(sender)
        return slice(block.start + SENDER_HEADER, block.stop)

    def shared_index(self, sender: int, feature: int, slot: int) -> int:
        """Index of :class:`SharedFeature` ``feature`` of V2V ``sender``'s detection slot ``slot``."""
        feature = self._check("feature", feature, SHARED_FEATURES)
        return self.shared_vision(sender).start + N_SLOTS * feature + self._check("slot", slot, N_SLOTS)

    # ---- scales --------------------------------------------------------------------------------
    @property
    def sensor_length_scale(self) -> float:
        """Own-sensor lengths (and shared distances from the sender) are divided by this: ``R_s``. [m]"""
        return float(self.config.sensors.sensor_range)

    @property
    def v2v_length_scale(self) -> float:
        """V2V offsets to the receiver are divided by this: ``R_c + R_s``. [m]"""
        return float(self.config.v2v.comm_range + self.config.sensors.sensor_range)

    @property
    def age_scale(self) -> int:
        """Message ages are divided by this: ``max(max_age_steps, 1)``. [steps]"""
        return max(self.config.v2v.max_age_steps, 1)

    # ---- decoder -------------------------------------------------------------------------------
    def decode(self, features: np.ndarray) -> DecodedObservation:
        """Read observation vectors ``(..., F)`` back into SI quantities (:class:`DecodedObservation`).

        Each quantity is its feature (as float64) times its scale: speeds ``speed_scale`` [m/s],
        accelerations ``accel_scale`` [m/s^2], own-sensor lengths and shared distances ``R_s`` [m], V2V
        offsets ``R_c + R_s`` [m], angles pi [rad], lane differences 2 [lanes], ages ``max_age_steps``
        [steps], the lateral offset the lane width [m]; flags are ``> 0.5``. Quantities are computed when
        first read, so a caller pays only for what it uses.

        Raises:
            ValueError: when the last axis is not ``F``.
        """
        f = np.asarray(features, dtype=np.float64)
        if f.ndim < 1 or f.shape[-1] != OBS_SIZE:
            raise ValueError(f"ObservationLayout.decode: features must have shape (..., {OBS_SIZE}), got {f.shape}")
        return DecodedObservation(f, self)


@dataclasses.dataclass(frozen=True, eq=False)
class DecodedObservation:
    """Observation vectors ``(..., F)`` read back into named quantities in SI units (:meth:`ObservationLayout.decode`).

    Each quantity is a property, computed on first access and cached: its feature (as float64) times its
    scale, with the leading shape ``...`` of the decoded vectors. Flags are bool (``> 0.5``), behaviour codes
    int64 (``cavshield.shield.actions.Behaviour``, -1 where none is set). Entries of absent slots, senders
    and detections are 0 (False, -1 for a code): mask them with the matching ``*_present`` flag. Values that
    were clipped to ``[-1, 1]`` when encoded come back saturated at ± their scale (a speed above
    ``speed_scale`` decodes to ``speed_scale``).

    Groups: own state ``(...)`` (``speed`` ... ``desired_speed``); own sensors ``(..., N_SLOTS)`` in
    ``cavshield.env.sensing.detections.Slot`` order (``sensor_*``); V2V senders ``(..., N_SENDERS)`` in
    ``cavshield.env.sensing.v2v.SENDER_NAMES`` order (``sender_*``, ``shared_action``); shared vision
    ``(..., N_SENDERS, N_SLOTS)``, each sender's detections by its slots (``shared_*``).
    """

    features: np.ndarray
    """float64 ``(..., F)``: the decoded vectors."""
    layout: ObservationLayout
    """Layout and scales they were encoded with."""

    # ---- helpers -------------------------------------------------------------------------------
    def _own(self, feature: int) -> np.ndarray:
        return self.features[..., feature]

    def _sensor(self, feature: int) -> np.ndarray:
        start = SENSOR_START + N_SLOTS * feature
        return self.features[..., start : start + N_SLOTS]

    def _header(self, feature: int) -> np.ndarray:
        return self.features[..., V2V_START + feature : OBS_SIZE : SENDER_SIZE]

    def _shared(self, feature: int) -> np.ndarray:
        blocks = np.reshape(self.features[..., V2V_START:], self.features.shape[:-1] + (N_SENDERS, SENDER_SIZE))
        start = SENDER_HEADER + N_SLOTS * feature
        return blocks[..., start : start + N_SLOTS]

    @property
    def _v(self) -> float:
        return float(self.layout.config.speed_scale)

    @property
    def _a(self) -> float:
        return float(self.layout.config.accel_scale)

    # ---- own state (...) -----------------------------------------------------------------------
    @functools.cached_property
    def speed(self) -> np.ndarray:
        """Own speed ``(...)``. [m/s]"""
        return self._own(OwnFeature.SPEED) * self._v

    @functools.cached_property
    def accel(self) -> np.ndarray:
        """Own acceleration ``(...)``. [m/s^2]"""
        return self._own(OwnFeature.ACCEL) * self._a

    @functools.cached_property
    def lane_position(self) -> np.ndarray:
        """lane / (K - 1) ``(...)``: 0 leftmost, 1 rightmost (0 on a one-lane road). [-]"""
        return self._own(OwnFeature.LANE).copy()

    @functools.cached_property
    def lateral_offset(self) -> np.ndarray:
        """Lateral offset from the source lane's centre ``(...)``. [m]"""
        return self._own(OwnFeature.LATERAL_OFFSET) * LANE_WIDTH

    @functools.cached_property
    def lane_change_progress(self) -> np.ndarray:
        """elapsed / lane_change_duration of a running lane change ``(...)`` (0 keeping lane). [-]"""
        return self._own(OwnFeature.LANE_CHANGE_PROGRESS).copy()

    @functools.cached_property
    def changing_left(self) -> np.ndarray:
        """bool ``(...)``: a lane change to the left runs."""
        return self._own(OwnFeature.CHANGING_LEFT) > FLAG_THRESHOLD

    @functools.cached_property
    def changing_right(self) -> np.ndarray:
        """bool ``(...)``: a lane change to the right runs."""
        return self._own(OwnFeature.CHANGING_RIGHT) > FLAG_THRESHOLD

    @functools.cached_property
    def left_lane_exists(self) -> np.ndarray:
        """bool ``(...)``: a lane exists to the left."""
        return self._own(OwnFeature.LEFT_LANE_EXISTS) > FLAG_THRESHOLD

    @functools.cached_property
    def right_lane_exists(self) -> np.ndarray:
        """bool ``(...)``: a lane exists to the right."""
        return self._own(OwnFeature.RIGHT_LANE_EXISTS) > FLAG_THRESHOLD

    @functools.cached_property
    def behaviour(self) -> np.ndarray:
        """int64 ``(...)``: executed behaviour code, -1 if none is set."""
        return _one_hot_code(self.features[..., self.layout.behaviour])

    @functools.cached_property
    def desired_speed(self) -> np.ndarray:
        """Own desired (cruise set) speed ``(...)``. [m/s]"""
        return self._own(OwnFeature.DESIRED_SPEED) * self._v

    # ---- own sensors (..., N_SLOTS) ------------------------------------------------------------
    @functools.cached_property
    def sensor_present(self) -> np.ndarray:
        """bool ``(..., N_SLOTS)``: a vehicle is detected in the slot."""
        return self._sensor(SensorFeature.PRESENT) > FLAG_THRESHOLD

    @functools.cached_property
    def sensor_distance(self) -> np.ndarray:
        """Centre-to-centre distance ``(..., N_SLOTS)``. [m]"""
        return self._sensor(SensorFeature.DISTANCE) * self.layout.sensor_length_scale

    @functools.cached_property
    def sensor_gap(self) -> np.ndarray:
        """Bumper-to-bumper gap along the road ``(..., N_SLOTS)``. [m]"""
        return self._sensor(SensorFeature.GAP) * self.layout.sensor_length_scale

    @functools.cached_property
    def sensor_arc_offset(self) -> np.ndarray:
        """Signed centre offset along the road, > 0 ahead ``(..., N_SLOTS)``. [m]"""
        return self._sensor(SensorFeature.ARC_OFFSET) * self.layout.sensor_length_scale

    @functools.cached_property
    def sensor_rel_speed(self) -> np.ndarray:
        """Detected speed minus own speed ``(..., N_SLOTS)``. [m/s]"""
        return self._sensor(SensorFeature.REL_SPEED) * self._v

    @functools.cached_property
    def sensor_alpha(self) -> np.ndarray:
        """Observation angle ``(..., N_SLOTS)``. [rad]"""
        return self._sensor(SensorFeature.ALPHA) * math.pi

    @functools.cached_property
    def sensor_rotation(self) -> np.ndarray:
        """Yaw of the detected vehicle relative to the own heading ``(..., N_SLOTS)``. [rad]"""
        return self._sensor(SensorFeature.ROTATION) * math.pi

    # ---- V2V senders (..., N_SENDERS) ----------------------------------------------------------
    @functools.cached_property
    def sender_present(self) -> np.ndarray:
        """bool ``(..., N_SENDERS)``: a message from this sender is held."""
        return self._header(SenderFeature.PRESENT) > FLAG_THRESHOLD

    @functools.cached_property
    def sender_age(self) -> np.ndarray:
        """Age of the held message ``(..., N_SENDERS)``. [steps]"""
        return self._header(SenderFeature.AGE) * self.layout.age_scale

    @functools.cached_property
    def sender_arc_offset(self) -> np.ndarray:
        """Sender's position when sent minus own position, along the road (wrapped) ``(..., N_SENDERS)``. [m]"""
        return self._header(SenderFeature.ARC_OFFSET) * self.layout.v2v_length_scale

    @functools.cached_property
    def sender_lane_offset(self) -> np.ndarray:
        """Sender's lane minus own lane ``(..., N_SENDERS)``. [lanes]"""
        return self._header(SenderFeature.LANE_OFFSET) * LANE_OFFSET_SCALE

    @functools.cached_property
    def sender_rel_speed(self) -> np.ndarray:
        """Sender's speed when sent minus own speed ``(..., N_SENDERS)``. [m/s]"""
        return self._header(SenderFeature.REL_SPEED) * self._v

    @functools.cached_property
    def sender_accel(self) -> np.ndarray:
        """Sender's acceleration when sent ``(..., N_SENDERS)``. [m/s^2]"""
        return self._header(SenderFeature.ACCEL) * self._a

    @functools.cached_property
    def sender_lane_change_progress(self) -> np.ndarray:
        """Sender's lane-change progress when sent ``(..., N_SENDERS)``. [-]"""
        return self._header(SenderFeature.LANE_CHANGE_PROGRESS).copy()

    @functools.cached_property
    def shared_action(self) -> np.ndarray:
        """int64 ``(..., N_SENDERS)``: behaviour code the sender shared, -1 if none (or ``share_actions`` off)."""
        blocks = np.reshape(self.features[..., V2V_START:], self.features.shape[:-1] + (N_SENDERS, SENDER_SIZE))
        return _one_hot_code(blocks[..., SenderFeature.ACTION : SenderFeature.ACTION + N_BEHAVIOURS])

    # ---- shared vision (..., N_SENDERS, N_SLOTS) -----------------------------------------------
    @functools.cached_property
    def shared_present(self) -> np.ndarray:
        """bool ``(..., N_SENDERS, N_SLOTS)``: the sender detected a vehicle in the slot."""
        return self._shared(SharedFeature.PRESENT) > FLAG_THRESHOLD

    @functools.cached_property
    def shared_lane_offset(self) -> np.ndarray:
        """Detected vehicle's lane minus own lane ``(..., N_SENDERS, N_SLOTS)``. [lanes]"""
        return self._shared(SharedFeature.LANE_OFFSET) * LANE_OFFSET_SCALE

    @functools.cached_property
    def shared_arc_offset(self) -> np.ndarray:
        """Detected vehicle's offset along the road from the receiver ``(..., N_SENDERS, N_SLOTS)``. [m]"""
        return self._shared(SharedFeature.ARC_OFFSET) * self.layout.v2v_length_scale

    @functools.cached_property
    def shared_distance(self) -> np.ndarray:
        """Detected vehicle's distance from the sender ``(..., N_SENDERS, N_SLOTS)``. [m]"""
        return self._shared(SharedFeature.DISTANCE) * self.layout.sensor_length_scale

    @functools.cached_property
    def shared_rel_speed(self) -> np.ndarray:
        """Detected vehicle's speed minus own speed ``(..., N_SENDERS, N_SLOTS)``. [m/s]"""
        return self._shared(SharedFeature.REL_SPEED) * self._v

    @functools.cached_property
    def shared_alpha(self) -> np.ndarray:
        """Observation angle seen by the sender ``(..., N_SENDERS, N_SLOTS)``. [rad]"""
        return self._shared(SharedFeature.ALPHA) * math.pi

    @functools.cached_property
    def shared_rotation(self) -> np.ndarray:
        """Yaw relative to the sender's heading ``(..., N_SENDERS, N_SLOTS)``. [rad]"""
        return self._shared(SharedFeature.ROTATION) * math.pi
