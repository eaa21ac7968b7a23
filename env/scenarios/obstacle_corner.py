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

Placement per episode (``random_lane``, ``random_bend``, ``offset_range``; all off by default: the fixed
placement above). With them each episode b of a batch draws, from the environment's seeded generator,

    lane_b   ~ U{0, .., K - 1}                    (else ``obstacle_lane``)
    bend_b   ~ U{1, 2}                            (else bend 1; bend 2 ends at s = L ≡ 0)
    x_b      ~ U[lo, hi],  (lo, hi) = offset_range  (else ``obstacle_offset``)
    start_b  = (end of bend_b + x_b) mod L        rear bumper of the stalled car [m]

so that a CAV cannot tell from its own lane feature where the car stands; only what it (or a leader, over
V2V) sees does. :data:`HIDDEN_OFFSET_RANGE` keeps it within 40 m of the bend's end, where the bend still
hides it from a CAV more than ~50 m upstream (the sight distance of lane 0 on the bend,
:func:`cavshield.env.sensing.occlusion.curve_sight_distance`). :func:`sample_obstacle_corner` draws the
initial states: the traffic of each drawn lane is sampled by :func:`cavshield.env.scenarios.traffic.sample_traffic`
with the car at its nominal place, then every slot of episode b is rotated along the ring by
``start_b - nominal start`` (the sampler is invariant under a rotation of the ring: its lanes' phases are
uniform and its free stretches are placed relative to the obstacle). The registry's ``obstacle-corner-random``
is :class:`RandomObstacleCornerConfig`: all three draws on.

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

import numpy as np

from cavshield.env.road import RingRoad
from cavshield.env.scenarios.freeway import check_sampler_arguments
from cavshield.env.scenarios.obstacles import Obstacle
from cavshield.env.scenarios.traffic import TrafficConfig, sample_traffic
from cavshield.env.state import VEHICLE_LENGTH, VEHICLE_WIDTH, TrafficState

#: ``offset_range`` of ``obstacle-corner-random`` [m]: the rear bumper 0–40 m past the bend's end, around the
#: fixed placement's 20 m; within it the bend hides the car from a CAV ~50 m or more upstream (module docstring).
HIDDEN_OFFSET_RANGE = (0.0, 40.0)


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
    random_lane: bool = False
    """Draw the stalled vehicle's lane per episode uniformly from all K lanes (module docstring); False: always
    ``obstacle_lane``."""
    random_bend: bool = False
    """Put the stalled vehicle past bend 1 or bend 2, each with probability 1/2 per episode; False: bend 1."""
    offset_range: tuple[float, float] | None = None  # [m]
    """``(lo, hi)``: draw the distance from the bend's end to the rear bumper per episode uniformly from
    [lo, hi]; None: always ``obstacle_offset``."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("random_lane", "random_bend"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ObstacleCornerConfig.{name} must be a bool, got {getattr(self, name)!r}")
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
        if self.offset_range is not None:
            self._check_offset_range()
        self.road  # noqa: B018 - validates the bends against the lanes (RingRoad raises ValueError)
        self.check_placement()
        if self.random_lane:  # every lane the draw can block must leave room for the traffic (its own counts)
            for lane in range(self.n_lanes):
                if lane != self.obstacle_lane:
                    self.placed(lane, self.bend_end + self.obstacle_offset).check_placement()

    def _check_offset_range(self) -> None:
        bounds = self.offset_range
        if (
            not isinstance(bounds, tuple)
            or len(bounds) != 2
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in bounds)
        ):
            raise ValueError(
                f"ObstacleCornerConfig.offset_range must be None or a pair of finite numbers, got {bounds!r}"
            )
        low, high = bounds
        if not 0 <= low <= high or high + self.obstacle_length >= self.road_length / 2:
            raise ValueError(
                f"ObstacleCornerConfig.offset_range must satisfy 0 <= lo <= hi < L/2 - length "
                f"({self.road_length / 2 - self.obstacle_length:g} m), got {bounds!r}"
            )

    @property
    def randomised(self) -> bool:
        """Whether any of the placement draws is on (module docstring)."""
        return self.random_lane or self.random_bend or self.offset_range is not None

    def placed(self, lane: int, start: float) -> ObstacleCornerConfig:
        """This config with the draws off and the stalled vehicle fixed in ``lane`` with its rear at arc ``start``
        [m] of bend 1's straight (``obstacle_offset = start - L/2``)."""
        return dataclasses.replace(
            self,
            obstacle_lane=int(lane),
            obstacle_offset=float(start - self.bend_end),
            random_lane=False,
            random_bend=False,
            offset_range=None,
        )

    def draw_placement(self, batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``(lane int64 (B,), start [m] float64 (B,))`` of the stalled vehicle in each of ``batch_size`` episodes:
        the draws of the module docstring, in the order lane, bend, offset (each only when switched on)."""
        b = int(batch_size)
        lane = rng.integers(0, self.n_lanes, size=b) if self.random_lane else np.full(b, self.obstacle_lane)
        bend = rng.integers(0, 2, size=b) if self.random_bend else np.zeros(b, dtype=np.int64)
        if self.offset_range is not None:
            offset = rng.uniform(self.offset_range[0], self.offset_range[1], size=b)
        else:
            offset = np.full(b, float(self.obstacle_offset))
        start = np.mod(self.bend_end * (1 + bend) + offset, self.road_length)
        return lane.astype(np.int64), np.where(start >= self.road_length, start - self.road_length, start)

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
        lane = f"a random lane of {self.n_lanes}" if self.random_lane else f"lane {self.obstacle_lane}"
        if self.offset_range is not None:
            offset = f"{self.offset_range[0]:g}-{self.offset_range[1]:g} m (uniform)"
        else:
            offset = f"{self.obstacle_offset:g} m"
        where = "bend 1 or 2 (random)" if self.random_bend else "bend 1"
        at = "" if self.randomised else f" at s = {self.bend_end + self.obstacle_offset:.0f} m"
        return (
            f"stadium loop {self.road_length:.0f} m, {self.n_lanes} lanes x {self.lane_width:g} m: straights "
            f"{straight:.0f} m, left bends {bend:.0f} m (radius {bend / math.pi:.1f} m); stalled "
            f"{self.obstacle_length:g} m vehicle in {lane}{at}, its rear {offset} past {where}"
        )


@dataclasses.dataclass(frozen=True)
class RandomObstacleCornerConfig(ObstacleCornerConfig):
    """``obstacle-corner-random``: :class:`ObstacleCornerConfig` with the lane, the bend and the offset (in
    :data:`HIDDEN_OFFSET_RANGE`) of the stalled vehicle drawn per episode."""

    random_lane: bool = True
    random_bend: bool = True
    offset_range: tuple[float, float] | None = HIDDEN_OFFSET_RANGE  # [m]


def sample_obstacle_corner(config: ObstacleCornerConfig, batch_size: int, rng: np.random.Generator) -> TrafficState:
    """``batch_size`` initial states of ``config`` (module docstring): :func:`sample_traffic` itself for the fixed
    placement (the same states for the same seed); otherwise the placements of :meth:`~ObstacleCornerConfig.draw_placement`,
    each lane's episodes sampled with the car at the nominal place and rotated along the ring onto theirs."""
    if not config.randomised:
        return sample_traffic(config, batch_size, rng)
    check_sampler_arguments(batch_size, rng)
    ring = config.road_length
    lane, start = config.draw_placement(int(batch_size), rng)
    nominal = config.bend_end + config.obstacle_offset
    order = np.argsort(lane, kind="stable")  # episodes grouped by lane, ascending: the loop's order below
    groups = [sample_traffic(config.placed(k, nominal), int(np.sum(lane == k)), rng) for k in np.unique(lane)]
    rows = np.argsort(order)  # row of episode b in the concatenated groups
    fields = {
        f.name: np.concatenate([getattr(g, f.name) for g in groups], axis=0)[rows]
        for f in dataclasses.fields(TrafficState)
    }
    s = np.mod(fields["s"] + (start - nominal)[:, None], ring)
    fields["s"] = np.where(s >= ring, s - ring, s)
    return TrafficState(**fields)
