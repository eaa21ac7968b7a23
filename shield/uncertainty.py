"""Bounds on the uncertainty of what the shield is told about its neighbours.

DESIGN.md: "perception error bounds and V2V age widen the reachable sets; the shield never uses a shared
value without its bound." :class:`UncertaintyBounds` is the one place these numbers live. Their use:

* a measured gap ``g`` stands for a true gap in ``[g - position_error, g + position_error]`` and a measured
  speed ``v`` for one in ``[max(v - speed_error, 0), v + speed_error]``
  (:func:`cavshield.shield.reachability.measurement_box`);
* information up to ``message_age`` old is propagated to now under the neighbour's worst case
  (``[-b_other, a_other_max]``, speed >= 0: :func:`cavshield.shield.reachability.neighbour_box_now`);
* the ego's *own* state (odometry, localisation) is measured with error too: its true speed lies in
  ``[max(v - own_speed_error, 0), v + own_speed_error]`` (:func:`own_speed_bounds`; Φ takes the upper end
  against leaders and the lower end against the cut-in rule's follower, ``ShieldInput.speed_error``) and its
  true position along the lane within ``own_position_error`` of the measured one, so every gap box to a
  neighbour is widened by that much on both sides (:func:`own_gap_box`). Lemma L15: a decision checked at
  those corners is safe for every true own state in the box.

Every user reads them from here: the simulator's shield hook
(:class:`cavshield.env.safety.proven_shield.ShieldedHook`), the verification runs
(:class:`cavshield.verify.config.VerifyConfig`, whose file keys ``perception_position_error``,
``perception_speed_error`` and ``v2v_max_age`` are these three fields) and the measured perception
quantiles (:meth:`cavshield.perception.features.PerceptionBounds.uncertainty_bounds`).

>>> UncertaintyBounds(position_error=0.5, message_age=0.1).is_zero
False
>>> UncertaintyBounds(own_speed_error=0.5, own_position_error=0.2).gap_error
0.2
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from cavshield.shield.ops import NUMPY, Ops


@dataclasses.dataclass(frozen=True)
class UncertaintyBounds:
    """Perception error bounds and the largest message age of a neighbour's information (module docstring)."""

    position_error: float = 0.0  # [m]
    """Largest error of a perceived gap (headway) or position, either sign."""
    speed_error: float = 0.0  # [m/s]
    """Largest error of a perceived neighbour speed, either sign."""
    message_age: float = 0.0  # [s]
    """Largest age of the information the shield still uses (V2V latency): the boxes are widened by the
    neighbour's reachable spread over this time."""
    own_speed_error: float = 0.0  # [m/s]
    """e_v: largest error of the ego's own measured speed, either sign."""
    own_position_error: float = 0.0  # [m]
    """e_s: largest error of the ego's own measured position along the lane, either sign."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"UncertaintyBounds.{field.name} must be a finite number >= 0, got {value!r}")

    @property
    def is_zero(self) -> bool:
        """No perception error, no own-state error and no message age (the shield sees the exact, current state)."""
        return all(getattr(self, field.name) == 0 for field in dataclasses.fields(self))

    @property
    def gap_error(self) -> float:
        """Half-width of a measured gap's box before any age widening: ``position_error + own_position_error``. [m]"""
        return self.position_error + self.own_position_error


def own_speed_bounds(speed: Any, speed_error: Any, ops: Ops = NUMPY) -> tuple[Any, Any]:
    """The box ``(lo, hi)`` [m/s] of the ego's true speed from its measured ``speed`` [m/s] and error bound e_v [m/s].

    Equation: ``[max(v - e_v, 0), v + e_v]`` (speeds are >= 0).

    >>> lo, hi = own_speed_bounds(0.3, 0.5)
    >>> float(lo), float(hi)
    (0.0, 0.8)
    """
    return ops.maximum(speed - speed_error, 0 * speed), speed + speed_error


def own_gap_box(gap: Any, own_position_error: Any) -> tuple[Any, Any]:
    """The box ``(lo, hi)`` [m] of a true gap from a gap ``gap`` [m] that the ego's own position error e_s [m]
    affects: ``[g - e_s, g + e_s]`` (the gap is a difference of the neighbour's and the ego's positions).

    >>> own_gap_box(30.0, 0.5)
    (29.5, 30.5)
    """
    return gap - own_position_error, gap + own_position_error
