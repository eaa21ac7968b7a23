"""Scenario ``lane-drop``: a work zone closes one lane of the ring over a stretch; its traffic must merge.

Geometry (straight ring of length ``10 N / ρ``, K lanes of width w, lane 0 leftmost)::

    lane 0      ---->  ---->  ---->  ---->  ---->  ---->
    lane 1      ---->  ---->  ---->  ---->  ---->  ---->
    lane K-1    ---->  ---->  [######## closed ########]  ---->
                              ^closure_start           ^closure_start + closure_length

The closed lane (default the rightmost, K - 1) is one stationary obstacle of kind ``"closure"``
(:func:`cavshield.env.scenarios.obstacles.lane_closure`): its upstream end is a standing leader for
everyone in that lane, so IDM stops HDVs in front of it and the shield treats it as a stationary leader;
MOBIL makes leaving the lane mandatory within ``mobil.mandatory_horizon`` (300 m) of the closure and
never lets an HDV into it (:mod:`cavshield.env.vehicles.mobil`); a CAV's planner must propose the merge
(the rule policies do, :mod:`cavshield.planner.baselines`), and the shield refuses a change into the
closed stretch or close upstream of it (its rules 1 and 2 see the closure as a leader or follower with
a negative or too short gap). Past the closed stretch the lane is open again.

Defaults: 30 vehicles at ρ = 0.3 (a 1000 m ring), 3 lanes, a 200 m closure of lane 2 from s = 0; at
t = 0 no vehicle is within ``clearance`` (150 m) upstream of the closure in its lane.
"""

from __future__ import annotations

import dataclasses
import math

from cavshield.env.scenarios.obstacles import Obstacle, lane_closure
from cavshield.env.scenarios.traffic import TrafficConfig


@dataclasses.dataclass(frozen=True)
class LaneDropConfig(TrafficConfig):
    """The ``lane-drop`` scenario (module docstring); validated in ``__post_init__``."""

    closed_lane: int | None = None
    """Lane closed by the work zone (None: the rightmost, K - 1)."""
    closure_start: float = 0.0  # [m]
    """Arc position where the closed stretch begins (its upstream end), in [0, ring length)."""
    closure_length: float = 200.0  # [m]
    """Length of the closed stretch (> 0)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        lane = self.closed_lane
        if lane is not None and (isinstance(lane, bool) or not isinstance(lane, int) or not 0 <= lane < self.n_lanes):
            raise ValueError(f"LaneDropConfig.closed_lane must be None or an int in [0, {self.n_lanes}), got {lane!r}")
        if self.n_lanes < 2:
            raise ValueError(
                "LaneDropConfig.n_lanes must be >= 2 (the closed lane's traffic needs a lane to merge into)"
            )
        for name in ("closure_start", "closure_length"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"LaneDropConfig.{name} must be a finite number, got {value!r}")
        if self.closure_length <= 0:
            raise ValueError(f"LaneDropConfig.closure_length must be > 0, got {self.closure_length!r}")
        self.check_placement()

    @property
    def lane_closed(self) -> int:
        """The closed lane's index."""
        return self.n_lanes - 1 if self.closed_lane is None else self.closed_lane

    def scenario_obstacles(self) -> tuple[Obstacle, ...]:
        """The work zone: one closure obstacle."""
        return (lane_closure(self.lane_closed, self.closure_start, self.closure_length, self.lane_width),)

    def geometry(self) -> str:
        """One line: ring, lanes, the closed stretch."""
        return (
            f"straight ring {self.road_length:.0f} m, {self.n_lanes} lanes x {self.lane_width:g} m; lane "
            f"{self.lane_closed} closed over s = [{self.closure_start:g}, {self.closure_start + self.closure_length:g}) m"
        )
