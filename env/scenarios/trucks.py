"""Scenario ``trucks``: a share of the HDVs are slow, long trucks, so that the lane choice matters.

Geometry: a straight ring of length ``10 N / ρ`` (N all moving vehicles, trucks included), K lanes.
Of the ``N - n_cav`` HDVs, ``round(truck_share · (N - n_cav))`` are trucks (slots ``n_cav ..
n_cav + n_trucks - 1``): length U(``truck_length_low``, ``truck_length_high``) (12–16 m: a rigid truck
to a short semi-trailer), width ``truck_width`` (2.5 m), desired speed U(``truck_speed_low``,
``truck_speed_high``) (22–25 m/s, 80–90 km/h: the European truck limiter). Cars (CAVs and the other
HDVs) want U(26, 34) m/s by default, so every truck is a moving bottleneck that a car gains from
overtaking; on ``freeway`` every lane becomes a platoon behind its slowest car and lane choice buys
~0.5 %. The trucks start in ``truck_lanes`` (default: the rightmost lane, as trucks keep right), the
other vehicles anywhere, so at the start the right lane is slow and the others are not; MOBIL may later
move a truck left like any HDV. Trucks drive with the same IDM / MOBIL parameters as cars (one
``IDMParams`` per simulator); they differ in length and desired speed.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.env.scenarios.freeway import DesiredSpeed
from cavshield.env.scenarios.traffic import TrafficConfig


@dataclasses.dataclass(frozen=True)
class TrucksConfig(TrafficConfig):
    """The ``trucks`` scenario (module docstring); validated in ``__post_init__``."""

    desired_speed: DesiredSpeed = DesiredSpeed(low=26.0, high=34.0)
    """Distribution of the cars' desired speeds (faster than the trucks)."""
    truck_share: float = 0.3  # []
    """Fraction of the HDVs that are trucks, in [0, 1]."""
    truck_length_low: float = 12.0  # [m]
    """Shortest truck."""
    truck_length_high: float = 16.0  # [m]
    """Longest truck."""
    truck_width: float = 2.5  # [m]
    """Truck width (<= lane width)."""
    truck_speed_low: float = 22.0  # [m/s]
    """Lowest desired truck speed."""
    truck_speed_high: float = 25.0  # [m/s]
    """Highest desired truck speed."""
    truck_lanes: tuple[int, ...] | None = None
    """Lanes the trucks start in (None: the rightmost lane, K - 1: trucks keep right)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        names = (
            "truck_share",
            "truck_length_low",
            "truck_length_high",
            "truck_width",
            "truck_speed_low",
            "truck_speed_high",
        )
        for name in names:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"TrucksConfig.{name} must be a finite number, got {value!r}")
        if not 0.0 <= self.truck_share <= 1.0:
            raise ValueError(f"TrucksConfig.truck_share must be in [0, 1], got {self.truck_share!r}")
        if not 0 < self.truck_length_low <= self.truck_length_high:
            raise ValueError(
                f"TrucksConfig needs 0 < truck_length_low <= truck_length_high, got "
                f"{self.truck_length_low!r}, {self.truck_length_high!r}"
            )
        if not 0 < self.truck_speed_low <= self.truck_speed_high:
            raise ValueError(
                f"TrucksConfig needs 0 < truck_speed_low <= truck_speed_high, got "
                f"{self.truck_speed_low!r}, {self.truck_speed_high!r}"
            )
        if not 0 < self.truck_width <= self.lane_width:
            raise ValueError(f"TrucksConfig.truck_width must be in (0, lane_width], got {self.truck_width!r}")
        lanes = self.truck_lanes
        if lanes is not None and (
            not isinstance(lanes, tuple)
            or not lanes
            or not all(isinstance(k, int) and not isinstance(k, bool) and 0 <= k < self.n_lanes for k in lanes)
        ):
            raise ValueError(
                f"TrucksConfig.truck_lanes must be None or a tuple of lanes in [0, {self.n_lanes}), got {lanes!r}"
            )
        self.check_placement()
        from cavshield.env.scenarios.traffic import lane_counts, lane_free_lengths

        room = lane_counts(lane_free_lengths(self), self.n_vehicles)[list(self.lanes_of_trucks)].sum()
        if room < self.n_trucks:
            raise ValueError(
                f"TrucksConfig: {self.n_trucks} trucks do not fit the {room} places of lanes {self.lanes_of_trucks}"
            )

    @property
    def lanes_of_trucks(self) -> tuple[int, ...]:
        """The lanes the trucks start in."""
        return (self.n_lanes - 1,) if self.truck_lanes is None else self.truck_lanes

    def lane_preference(self):
        """The trucks start in :attr:`lanes_of_trucks`."""
        return np.arange(self.n_cav, self.n_cav + self.n_trucks), self.lanes_of_trucks

    @property
    def n_trucks(self) -> int:
        """Trucks = round(truck_share · HDVs)."""
        return int(round(self.truck_share * (self.n_vehicles - self.n_cav)))

    @property
    def max_vehicle_length(self) -> float:
        """Longest vehicle [m]: a truck if there is one."""
        return float(max(self.vehicle_length, self.truck_length_high if self.n_trucks else 0.0))

    def vehicle_properties(self, batch_size: int, rng: np.random.Generator):
        """``(length [m], width [m], desired speed [m/s])`` ``(B, N)``: cars, then trucks in slots n_cav.. ."""
        length, width, desired = super().vehicle_properties(batch_size, rng)
        trucks = slice(self.n_cav, self.n_cav + self.n_trucks)
        shape = (batch_size, self.n_trucks)
        length[:, trucks] = rng.uniform(self.truck_length_low, self.truck_length_high, size=shape)
        width[:, trucks] = self.truck_width
        desired[:, trucks] = rng.uniform(self.truck_speed_low, self.truck_speed_high, size=shape)
        return length, width, desired

    def geometry(self) -> str:
        """One line: ring, lanes, trucks."""
        return (
            f"straight ring {self.road_length:.0f} m, {self.n_lanes} lanes x {self.lane_width:g} m; "
            f"{self.n_trucks} of {self.n_vehicles - self.n_cav} HDVs are trucks "
            f"({self.truck_length_low:g}-{self.truck_length_high:g} m, {self.truck_speed_low:g}-"
            f"{self.truck_speed_high:g} m/s), cars want {self.desired_speed.low:g}-{self.desired_speed.high:g} m/s"
        )
