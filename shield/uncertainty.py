"""Bounds on the uncertainty of what the shield is told about its neighbours.

DESIGN.md: "perception error bounds and V2V age widen the reachable sets; the shield never uses a shared
value without its bound." :class:`UncertaintyBounds` is the one place these numbers live. Their use:

* a measured gap ``g`` stands for a true gap in ``[g - position_error, g + position_error]`` and a measured
  speed ``v`` for one in ``[max(v - speed_error, 0), v + speed_error]``
  (:func:`cavshield.shield.reachability.measurement_box`);
* information up to ``message_age`` old is propagated to now under the neighbour's worst case
  (``[-b_other, a_other_max]``, speed >= 0: :func:`cavshield.shield.reachability.neighbour_box_now`).

Every user reads them from here: the simulator's shield hook
(:class:`cavshield.env.safety.proven_shield.ShieldedHook`), the verification runs
(:class:`cavshield.verify.config.VerifyConfig`, whose file keys ``perception_position_error``,
``perception_speed_error`` and ``v2v_max_age`` are these three fields) and the measured perception
quantiles (:meth:`cavshield.perception.features.PerceptionBounds.uncertainty_bounds`).

>>> UncertaintyBounds(position_error=0.5, message_age=0.1).is_zero
False
"""

from __future__ import annotations

import dataclasses
import math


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

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"UncertaintyBounds.{field.name} must be a finite number >= 0, got {value!r}")

    @property
    def is_zero(self) -> bool:
        """No perception error and no message age (the shield sees the exact, current state)."""
        return self.position_error == 0 and self.speed_error == 0 and self.message_age == 0
