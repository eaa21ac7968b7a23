"""Multi-lane ring road: periodic arc length ``s``, lanes at lateral offsets, optional curved sections.

Frame (``docs/design.md``): ``s`` is the arc length of the reference line (the centre of lane 0) in
``[0, length)``, periodic; ``d`` is the lateral offset to the *right* of it; lane ``k`` is centred at
``d = k w`` (``w = 4 m``), lane 0 leftmost. The road's shape is a curvature profile ``κ(s)`` [1/m]
(positive = turning left), piecewise constant: zero except on :class:`CurveSection` s. Heading and
Cartesian position of the reference line follow by integration (closed form per section)::

    θ(s) = θ(s0) + κ (s - s0)
    κ = 0: x = x0 + (s - s0) cos θ0,            y = y0 + (s - s0) sin θ0
    κ ≠ 0: x = x0 + (sin θ - sin θ0) / κ,       y = y0 - (cos θ - cos θ0) / κ
    point at offset d: (x + d sin θ, y - d cos θ), heading θ (lanes are parallel curves)

The traffic model runs in ``(s, d)``: every lane shares the reference arc length ``s`` (a lane at offset
``d`` on a curve is really ``1 + κ d`` times as long per unit ``s``; :meth:`RingRoad.lane_scale` gives
that factor, which the longitudinal dynamics neglect — the usual Frenet simplification for lane-level
traffic). The Cartesian map serves sensors, line-of-sight and plots. A ring whose sections turn by a
total of ±2π closes in the plane (:meth:`RingRoad.stadium`); a straight ring (no sections) is the
unrolled strip ``x = s``, periodic in ``x``.

Length from density (``docs/design.md``): ρ is vehicles per 10 m of road, all lanes together, so
``length = 10 N / ρ`` (:func:`ring_length_from_density`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.env.state import LANE_WIDTH

#: Road length per unit of density: ρ counts vehicles per 10 m of road (``docs/design.md``). [m]
DENSITY_UNIT_LENGTH = 10.0


def ring_length_from_density(n_vehicles: int, density: float) -> float:
    """Ring length [m] = 10 N / ρ for ``n_vehicles`` N and density ρ [vehicles / 10 m].

    >>> ring_length_from_density(30, 0.3)  # 30 vehicles at 0.3 per 10 m
    1000.0
    """
    if isinstance(n_vehicles, bool) or not isinstance(n_vehicles, (int, np.integer)) or n_vehicles < 1:
        raise ValueError(f"n_vehicles must be an int >= 1, got {n_vehicles!r}")
    if isinstance(density, bool) or not isinstance(density, (int, float)) or not math.isfinite(density) or density <= 0:
        raise ValueError(f"density must be a finite number > 0, got {density!r}")
    return DENSITY_UNIT_LENGTH * n_vehicles / density


@dataclasses.dataclass(frozen=True)
class CurveSection:
    """A section of constant curvature on the reference line."""

    start: float  # [m]
    """Arc position where the section begins."""
    length: float  # [m]
    """Arc length of the section (> 0)."""
    curvature: float  # [1/m]
    """κ, positive turning left; the radius of the reference line is 1 / |κ|."""


@dataclasses.dataclass(frozen=True)
class RingRoad:
    """A ring road of ``n_lanes`` parallel lanes; geometry in the module docstring."""

    length: float  # [m]
    """Ring length L (period of s)."""
    n_lanes: int = 3
    """Number of lanes K."""
    lane_width: float = LANE_WIDTH  # [m]
    """Lane width w."""
    curves: tuple[CurveSection, ...] = ()
    """Curved sections, sorted by start, non-overlapping, inside [0, length]."""

    def __post_init__(self) -> None:
        if (
            isinstance(self.length, bool)
            or not isinstance(self.length, (int, float))
            or not math.isfinite(self.length)
            or self.length <= 0
        ):
            raise ValueError(f"RingRoad.length must be a finite number > 0, got {self.length!r}")
        if isinstance(self.n_lanes, bool) or not isinstance(self.n_lanes, (int, np.integer)) or self.n_lanes < 1:
            raise ValueError(f"RingRoad.n_lanes must be an int >= 1, got {self.n_lanes!r}")
        if not (isinstance(self.lane_width, (int, float)) and math.isfinite(self.lane_width) and self.lane_width > 0):
            raise ValueError(f"RingRoad.lane_width must be a finite number > 0, got {self.lane_width!r}")
        end = 0.0
        for index, section in enumerate(self.curves):
            if not isinstance(section, CurveSection):
                raise ValueError(f"RingRoad.curves[{index}] must be a CurveSection, got {section!r}")
            values = (section.start, section.length, section.curvature)
            if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
                raise ValueError(f"RingRoad.curves[{index}] has non-finite values: {section!r}")
            if section.length <= 0:
                raise ValueError(f"RingRoad.curves[{index}].length must be > 0, got {section.length!r}")
            if section.start < end - 1e-9:
                raise ValueError(f"RingRoad.curves[{index}] overlaps the previous section or is unsorted")
            end = section.start + section.length
            if end > self.length + 1e-9:
                raise ValueError(f"RingRoad.curves[{index}] ends at {end} m, beyond the ring length {self.length}")
            if abs(section.curvature) * (self.n_lanes - 1) * self.lane_width >= 1:
                raise ValueError(
                    f"RingRoad.curves[{index}].curvature {section.curvature} is too tight for "
                    f"{self.n_lanes} lanes (radius must exceed the road width)"
                )

    # ----- constructors ------------------------------------------------------------------------
    @classmethod
    def straight(cls, length: float, n_lanes: int = 3, lane_width: float = LANE_WIDTH) -> RingRoad:
        """A ring without curvature (the unrolled strip)."""
        return cls(length=length, n_lanes=n_lanes, lane_width=lane_width)

    @classmethod
    def stadium(
        cls, length: float, straight_fraction: float = 0.5, n_lanes: int = 3, lane_width: float = LANE_WIDTH
    ) -> RingRoad:
        """A closed stadium loop: straight, left half-circle, straight, left half-circle.

        ``straight_fraction`` of the length is straight (two equal straights), the rest two bends of
        curvature π / (bend length) each, so the total turning is 2π and the loop closes.
        """
        if not 0 <= straight_fraction < 1:
            raise ValueError(f"straight_fraction must be in [0, 1), got {straight_fraction!r}")
        straight = length * straight_fraction / 2
        bend = length * (1 - straight_fraction) / 2
        kappa = math.pi / bend
        curves = (CurveSection(straight, bend, kappa), CurveSection(2 * straight + bend, bend, kappa))
        return cls(length=length, n_lanes=n_lanes, lane_width=lane_width, curves=curves)

    # ----- geometry ----------------------------------------------------------------------------
    def _segments(self):
        """Breakpoints of the piecewise-constant curvature: (starts, curvatures, x0, y0, θ0) arrays."""
        starts, kappas = [], []
        cursor = 0.0
        for section in self.curves:
            if section.start > cursor:
                starts.append(cursor)
                kappas.append(0.0)
            starts.append(section.start)
            kappas.append(section.curvature)
            cursor = section.start + section.length
        if cursor < self.length or not starts:
            starts.append(cursor)
            kappas.append(0.0)
        starts_a = np.array(starts, dtype=np.float64)
        kappa_a = np.array(kappas, dtype=np.float64)
        ends = np.append(starts_a[1:], self.length)
        x0 = np.zeros_like(starts_a)
        y0 = np.zeros_like(starts_a)
        theta0 = np.zeros_like(starts_a)
        for i in range(1, len(starts_a)):  # a handful of sections, once per call
            x, y, th = _arc_point(x0[i - 1], y0[i - 1], theta0[i - 1], kappa_a[i - 1], ends[i - 1] - starts_a[i - 1])
            x0[i], y0[i], theta0[i] = x, y, th
        return starts_a, kappa_a, x0, y0, theta0

    def curvature(self, s: np.ndarray) -> np.ndarray:
        """κ(s) [1/m] of the reference line at arc positions ``s`` [m] (periodic)."""
        starts, kappa, *_ = self._segments()
        index = np.searchsorted(starts, np.mod(s, self.length), side="right") - 1
        return kappa[index]

    def lane_scale(self, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        """1 + κ(s) d: true arc length per unit reference arc length at lateral offset ``d`` [m] ([])."""
        return 1.0 + self.curvature(s) * d

    def to_cartesian(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frenet → Cartesian: ``(x [m], y [m], heading [rad])`` of the point at ``(s, d)`` (broadcast).

        >>> road = RingRoad.stadium(400.0, straight_fraction=0.0, n_lanes=1)  # a circle of radius 400/2π
        >>> x, y, th = road.to_cartesian(np.array([200.0]), np.array([0.0]))  # half-way round
        >>> round(abs(float(x[0])), 6), round(float(y[0]), 3), round(float(th[0]), 6)  # top of the circle
        (0.0, 127.324, 3.141593)
        """
        s = np.asarray(s, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        starts, kappa, x0, y0, theta0 = self._segments()
        s_wrapped = np.mod(s, self.length)
        index = np.searchsorted(starts, s_wrapped, side="right") - 1
        x, y, theta = _arc_point(x0[index], y0[index], theta0[index], kappa[index], s_wrapped - starts[index])
        return x + d * np.sin(theta), y - d * np.cos(theta), theta

    def heading(self, s: np.ndarray) -> np.ndarray:
        """Heading θ(s) [rad] of the lanes at arc position ``s`` [m]."""
        return self.to_cartesian(s, np.zeros_like(np.asarray(s, dtype=np.float64)))[2]


def _arc_point(x0, y0, theta0, kappa, distance):
    """Point and heading after ``distance`` [m] along an arc of curvature ``kappa`` [1/m] (0: straight)."""
    kappa = np.asarray(kappa, dtype=np.float64)
    distance = np.asarray(distance, dtype=np.float64)
    theta = theta0 + kappa * distance
    curved = np.abs(kappa) > 1e-12
    safe_kappa = np.where(curved, kappa, 1.0)
    x_arc = x0 + (np.sin(theta) - np.sin(theta0)) / safe_kappa
    y_arc = y0 - (np.cos(theta) - np.cos(theta0)) / safe_kappa
    x_line = x0 + distance * np.cos(theta0)
    y_line = y0 + distance * np.sin(theta0)
    return np.where(curved, x_arc, x_line), np.where(curved, y_arc, y_line), theta
