"""Scenario ``obstacle-corner``: a stalled vehicle in one lane just past a bend of a closed stadium loop.

Geometry (:meth:`cavshield.env.road.RingRoad.stadium`, length ``L = 10 N / ρ``, K lanes, all bends
turning left, so lane 0 is the inner lane)::

            bend 1: s in [L f/2, L/2)                    f = straight_fraction
         .-------------------------.
        (                           )  <- stalled vehicle in ``obstacle_lane``, its rear at
         '-------------------------'      s = L/2 + obstacle_offset, just past the end of bend 1
    straight s in [0, L f/2)   bend 2: s in [L (1 + f)/2, L)

With the defaults (N = 30, ρ = 0.3, f = 0.5): a 1000 m loop, two 250 m straights, two 250 m bends of
radius 79.6 m (reference line), the stalled 5 m × 2 m car in lane 0 with its rear 20 m past bend 1. The
obstacle is a stationary leader for its lane (IDM, MOBIL's mandatory change, the shield).

With ``--v2v on|off`` (``cavshield simulate``, ``cavshield evaluate``; ``BatchedEnv(shared_vision=...)``) the
bends' inside boundary and the vehicles occlude the CAVs' own sight
(:mod:`cavshield.env.sensing.occlusion`), Φ assumes a stationary obstacle at the end of the known-free road
(Lemma L13), and with ``on`` the CAVs share what they see to be free and the obstacles they detect
(:mod:`cavshield.env.sensing.free_space`). :class:`cavshield.env.metrics.FirstKnowledge` measures how far
upstream each CAV first knows of the obstacle, from each source.
"""

from __future__ import annotations

import dataclasses
import math

from cavshield.env.road import RingRoad
from cavshield.env.scenarios.obstacles import Obstacle
from cavshield.env.scenarios.traffic import TrafficConfig
from cavshield.env.state import VEHICLE_LENGTH, VEHICLE_WIDTH


@dataclasses.dataclass(frozen=True)
class ObstacleCornerConfig(TrafficConfig):
    """The ``obstacle-corner`` scenario (module docstring); validated in ``__post_init__``."""

    cav_ratio: float = 1.0
    """CAVs / moving vehicles: all CAVs by default, as in the paper's obstacle-at-corner scenario ("the vehicles
    on the road are autonomous vehicles"); lower it for mixed traffic."""

    straight_fraction: float = 0.5  # []
    """Fraction of the loop that is straight (two equal straights), in [0, 1)."""
    obstacle_lane: int = 0
    """Lane of the stalled vehicle (0: the inner lane of the bends)."""
    obstacle_offset: float = 20.0  # [m]
    """Distance from the end of bend 1 to the stalled vehicle's rear bumper (>= 0)."""
    obstacle_length: float = VEHICLE_LENGTH  # [m]
    """Stalled vehicle's length."""
    obstacle_width: float = VEHICLE_WIDTH  # [m]
    """Stalled vehicle's width."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("straight_fraction", "obstacle_offset", "obstacle_length", "obstacle_width"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"ObstacleCornerConfig.{name} must be a finite number, got {value!r}")
        if not 0.0 <= self.straight_fraction < 1.0:
            raise ValueError(
                f"ObstacleCornerConfig.straight_fraction must be in [0, 1), got {self.straight_fraction!r}"
            )
        lane = self.obstacle_lane
        if isinstance(lane, bool) or not isinstance(lane, int) or not 0 <= lane < self.n_lanes:
            raise ValueError(f"ObstacleCornerConfig.obstacle_lane must be an int in [0, {self.n_lanes}), got {lane!r}")
        if self.n_lanes < 2:
            raise ValueError("ObstacleCornerConfig.n_lanes must be >= 2 (traffic must be able to pass the obstacle)")
        if self.obstacle_offset < 0 or self.obstacle_offset + self.obstacle_length >= self.road_length / 2:
            raise ValueError(
                f"ObstacleCornerConfig.obstacle_offset must be in [0, L/2 - length), got {self.obstacle_offset!r}"
            )
        self.road  # noqa: B018 - validates the bends against the lanes (RingRoad raises ValueError)
        self.check_placement()

    @property
    def road(self) -> RingRoad:
        """The stadium loop (module docstring)."""
        return RingRoad.stadium(self.road_length, self.straight_fraction, self.n_lanes, self.lane_width)

    @property
    def bend_end(self) -> float:
        """Arc position where bend 1 ends, L/2. [m]"""
        return self.road_length / 2

    def scenario_obstacles(self) -> tuple[Obstacle, ...]:
        """The stalled vehicle just past bend 1."""
        return (
            Obstacle(
                lane=self.obstacle_lane,
                start=self.bend_end + self.obstacle_offset,
                length=self.obstacle_length,
                width=self.obstacle_width,
                kind="stalled",
            ),
        )

    def geometry(self) -> str:
        """One line: loop, bends, obstacle."""
        straight = self.road_length * self.straight_fraction / 2
        bend = self.road_length * (1 - self.straight_fraction) / 2
        return (
            f"stadium loop {self.road_length:.0f} m, {self.n_lanes} lanes x {self.lane_width:g} m: straights "
            f"{straight:.0f} m, left bends {bend:.0f} m (radius {bend / math.pi:.1f} m); stalled "
            f"{self.obstacle_length:g} m vehicle in lane {self.obstacle_lane} at s = "
            f"{self.bend_end + self.obstacle_offset:.0f} m, {self.obstacle_offset:g} m past bend 1"
        )
