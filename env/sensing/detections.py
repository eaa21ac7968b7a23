"""The sensors' slot layout and detection arrays: :class:`Slot`, :class:`VisionArrays`, :class:`Detections`.

Every ego has ``N_SLOTS = 6`` detection slots, the nearest vehicle ahead and behind in its own lane and in the
two neighbouring lanes (the occlusion rule of :mod:`cavshield.env.sensing.sensors`)::

    slot 0 ahead_own    slot 1 ahead_left    slot 2 ahead_right
    slot 3 behind_own   slot 4 behind_left   slot 5 behind_right

Angles are counter-clockwise in the ego frame, wrapped to ``[-pi, pi]`` (:func:`wrap_angle`); :func:`to_kitti`
converts them to KITTI's camera convention.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import numpy as np


class Slot(enum.IntEnum):
    """Index of each detection slot of an ego: {ahead, behind} x {own, left, right} lane."""

    AHEAD_OWN = 0
    AHEAD_LEFT = 1
    AHEAD_RIGHT = 2
    BEHIND_OWN = 3
    BEHIND_LEFT = 4
    BEHIND_RIGHT = 5


#: Number of detection slots per ego: {ahead, behind} x {own, left, right} lane.
N_SLOTS = len(Slot)
#: Slot names, in slot order.
SLOT_NAMES = tuple(slot.name.lower() for slot in Slot)
#: Lane offset of every slot relative to the ego's lane (left = -1, lane 0 is leftmost).
SLOT_LANE_OFFSET = np.array([0, -1, 1, 0, -1, 1], dtype=np.int64)
#: True for the slots that look ahead.
SLOT_AHEAD = np.array([True, True, True, False, False, False])
#: Lane offsets of the three lane slots (own, left, right), in the order of the ahead / behind blocks.
LANE_SLOT_OFFSET = SLOT_LANE_OFFSET[:3]
_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to ``[-pi, pi]`` (``a - 2 pi rint(a / 2 pi)``; cheaper than a float modulo). [rad]

    >>> round(float(wrap_angle(np.array(3 * np.pi / 2))), 12)
    -1.570796326795
    """
    angle = np.asarray(angle)
    return angle - _TWO_PI * np.rint(angle * (1.0 / _TWO_PI))


def to_kitti(rotation: np.ndarray, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convert (rotation, alpha) of this module to KITTI's camera convention ``(rotation_y, alpha)``.

    KITTI's camera frame has ``x`` right, ``y`` down, ``z`` forward, angles about ``y`` (clockwise seen
    from above) and ``rotation_y = 0`` for an object facing the camera's ``x`` axis, so
    ``rotation_y = -rotation - pi/2`` and ``alpha_kitti = -alpha - pi/2`` (both wrapped). A car straight
    ahead driving away from the camera has ``rotation_y = alpha = -pi/2`` in KITTI:

    >>> ry, a = to_kitti(np.array(0.0), np.array(0.0))
    >>> round(float(ry), 6), round(float(a), 6)
    (-1.570796, -1.570796)
    """
    half_pi = 0.5 * math.pi
    return wrap_angle(-np.asarray(rotation) - half_pi), wrap_angle(-np.asarray(alpha) - half_pi)


@dataclasses.dataclass(frozen=True)
class VisionArrays:
    """Per-slot vision of :class:`Detections` (an ego's own) and :class:`cavshield.env.sensing.v2v.SharedVision`.

    Array fields, one entry per (…, slot), zero where ``present`` is False:
        present: bool, a vehicle is detected in the slot (use it as the mask of every other field).
        lane: int64, absolute lane index of the slot (``ego lane + SLOT_LANE_OFFSET``).
        distance: float64, centre-to-centre Euclidean distance. [m]
        alpha: float64, observation angle. [rad]
        rotation: float64, yaw of the detected vehicle relative to the ego heading. [rad]
        rel_speed: float64, ``speed_obj - speed_ego``. [m/s]
        gap: float64, bumper-to-bumper headway along the road (>= 0 unless footprints overlap). [m]
        arc_offset: float64, signed centre offset along the road, > 0 ahead. [m]
    Scalar (or broadcastable) error bounds, ``|reported - true|`` for every present entry:
        distance_error_bound [m] (distance, gap, arc_offset), angle_error_bound [rad] (alpha, rotation),
        speed_error_bound [m/s] (rel_speed).
    """

    present: np.ndarray
    lane: np.ndarray
    distance: np.ndarray
    alpha: np.ndarray
    rotation: np.ndarray
    rel_speed: np.ndarray
    gap: np.ndarray
    arc_offset: np.ndarray
    distance_error_bound: Any = 0.0
    angle_error_bound: Any = 0.0
    speed_error_bound: Any = 0.0


@dataclasses.dataclass(frozen=True)
class Detections(VisionArrays):
    """Detections of ``E`` egos (the first ``E`` vehicle slots), ``S = N_SLOTS`` slots each.

    The :class:`VisionArrays` fields are ``(B, E, S)``, relative to the ego; and (keyword only):
        index: int64 ``(B, E, S)``, ground-truth slot of the detected vehicle (``-1`` if none). Bookkeeping
            for the V2V oracle, the shield audit and tests; never part of an agent's observation.
    """

    index: np.ndarray = dataclasses.field(kw_only=True)

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(B, E, S)``."""
        return self.present.shape  # type: ignore[return-value]
