"""Scenario ``freeway``: N vehicles on a multi-lane ring road at density ρ with a CAV ratio.

Initial state (random but physically sensible):

* ring length ``10 N / ρ`` (``docs/design.md``); vehicles are dealt to lanes round-robin after a random
  permutation (lanes hold ⌈N/K⌉ or ⌊N/K⌋ vehicles), equally spaced within a lane with a random phase
  per lane and a random jitter of ±``jitter`` of the free space between neighbours (reduced so that
  headways stay >= D_s + 1 m whenever equal spacing leaves more than that);
* desired speeds from :class:`DesiredSpeed` (heterogeneous, CAVs and HDVs alike);
* initial speed = ``min(v0, v_eq(gap)) * U(speed_factor_low, 1)`` where ``v_eq`` is the IDM equilibrium
  speed for the initial headway (so dense traffic starts slow); then every CAV's speed is lowered,
  where needed, until the shield's invariant ``gap > D_s + max(0, v_e²/(2 b_ego) - v_l²/(2 b_other))``
  holds towards its leader (a fixed-point iteration, speeds only decrease). This is possible exactly
  when the headway exceeds D_s (18.5 m), i.e. for every density whose equal spacing leaves more than
  D_s + 1 m between bumpers (ρ < 10 N / (⌈N/K⌉ (L + D_s + 1)) ≈ 1.22 for the defaults). Above that a
  CAV may start at speed 0 outside the invariant, and the shield has to act (ES) from the first step;
* CAV slots first: slots ``0 .. n_cav - 1`` are CAVs, ``n_cav = round(cav_ratio * N)``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.env.road import RingRoad, ring_length_from_density
from cavshield.env.state import LANE_WIDTH, VEHICLE_LENGTH, VEHICLE_WIDTH, TrafficState
from cavshield.env.vehicles.idm import IDMParams, desired_gap, free_road_acceleration
from cavshield.shield.actions import Behaviour
from cavshield.shield.params import ShieldParams

#: Bisection iterations for the IDM equilibrium speed (resolution ~ v0 / 2^40). []
_EQUILIBRIUM_ITERATIONS = 40
#: Fixed-point passes that lower CAV speeds into the shield's invariant (speed changes propagate one
#: vehicle per pass; a lane holds at most ~N/K vehicles). []
_INVARIANT_PASSES = 64
#: Headway kept above D_s by the placement jitter when the density allows it. [m]
INVARIANT_SLACK = 1.0


@dataclasses.dataclass(frozen=True)
class DesiredSpeed:
    """Distribution of desired speeds: ``uniform`` on [low, high] or ``normal(mean, std)`` clipped to [low, high]."""

    kind: str = "uniform"
    """``"uniform"`` or ``"normal"``."""
    low: float = 20.0  # [m/s]
    """Lower bound (72 km/h)."""
    high: float = 30.0  # [m/s]
    """Upper bound (108 km/h)."""
    mean: float = 25.0  # [m/s]
    """Mean of the normal distribution."""
    std: float = 2.5  # [m/s]
    """Standard deviation of the normal distribution."""

    def __post_init__(self) -> None:
        if self.kind not in ("uniform", "normal"):
            raise ValueError(f"DesiredSpeed.kind must be 'uniform' or 'normal', got {self.kind!r}")
        for name in ("low", "high", "mean", "std"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"DesiredSpeed.{name} must be a finite number, got {value!r}")
        if not 0 < self.low <= self.high:
            raise ValueError(f"DesiredSpeed needs 0 < low <= high, got low={self.low!r}, high={self.high!r}")
        if self.std < 0:
            raise ValueError(f"DesiredSpeed.std must be >= 0, got {self.std!r}")

    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Draw desired speeds [m/s] of the given shape."""
        if self.kind == "uniform":
            return rng.uniform(self.low, self.high, size=shape)
        return np.clip(rng.normal(self.mean, self.std, size=shape), self.low, self.high)


@dataclasses.dataclass(frozen=True)
class RingConfig:
    """Fields every ring scenario has (``freeway`` and :class:`cavshield.env.scenarios.traffic.TrafficConfig`).

    Validated in ``__post_init__``; errors name the concrete class (``FreewayConfig.density ...``). A
    scenario's own obstacles are extra vehicle slots: N, ρ and the ring length count moving vehicles only.
    """

    n_vehicles: int = 30
    """N, moving vehicles on the ring (CAVs + HDVs; a scenario's obstacles are extra slots)."""
    cav_ratio: float = 0.5
    """CAVs / moving vehicles, in [0, 1]; n_cav = round(cav_ratio * N)."""
    density: float = 0.3  # [vehicles / 10 m]
    """ρ, moving vehicles per 10 m of road, all lanes together (``docs/design.md``)."""
    n_lanes: int = 3
    """Number of lanes K."""
    vehicle_length: float = VEHICLE_LENGTH  # [m]
    """Footprint length of the cars."""
    vehicle_width: float = VEHICLE_WIDTH  # [m]
    """Footprint width of the cars (<= lane width)."""
    lane_width: float = LANE_WIDTH  # [m]
    """Lane width w."""
    desired_speed: DesiredSpeed = DesiredSpeed()
    """Distribution of the cars' desired speeds."""
    jitter: float = 0.3  # []
    """Random shift of each vehicle, as a fraction of the free space to its lane neighbours, in [0, 0.5)."""
    speed_factor_low: float = 0.9  # []
    """Initial speed is min(v0, v_eq) (and, behind an obstacle, v_stop) times U(speed_factor_low, 1), in (0, 1]."""
    min_initial_headway: float = 2.0  # [m]
    """Smallest bumper-to-bumper headway the placement may produce (validation of N, ρ, K)."""
    idm: IDMParams = IDMParams()
    """IDM used for the equilibrium initial speeds."""
    shield: ShieldParams = ShieldParams()
    """Shield parameters whose invariant the initial CAV speeds satisfy (where the headway allows it)."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("n_vehicles", "n_lanes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{owner}.{name} must be an int >= 1, got {value!r}")
        for name in (
            "cav_ratio",
            "density",
            "vehicle_length",
            "vehicle_width",
            "lane_width",
            "jitter",
            "speed_factor_low",
            "min_initial_headway",
        ):
            check_finite(self, name)
        if not 0.0 <= self.cav_ratio <= 1.0:
            raise ValueError(f"{owner}.cav_ratio must be in [0, 1], got {self.cav_ratio!r}")
        for name in ("density", "vehicle_length", "vehicle_width", "lane_width"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{owner}.{name} must be > 0, got {getattr(self, name)!r}")
        if self.vehicle_width > self.lane_width:
            raise ValueError(
                f"{owner}.vehicle_width ({self.vehicle_width}) must not exceed lane_width ({self.lane_width})"
            )
        if not 0.0 <= self.jitter < 0.5:
            raise ValueError(f"{owner}.jitter must be in [0, 0.5), got {self.jitter!r}")
        if not 0.0 < self.speed_factor_low <= 1.0:
            raise ValueError(f"{owner}.speed_factor_low must be in (0, 1], got {self.speed_factor_low!r}")
        check_non_negative(self, "min_initial_headway")
        if not isinstance(self.desired_speed, DesiredSpeed):
            raise ValueError(f"{owner}.desired_speed must be a DesiredSpeed")
        if not isinstance(self.idm, IDMParams) or not isinstance(self.shield, ShieldParams):
            raise ValueError(f"{owner}.idm must be IDMParams and {owner}.shield ShieldParams")

    @property
    def road_length(self) -> float:
        """Ring length [m] = 10 N / ρ (N moving vehicles)."""
        return ring_length_from_density(self.n_vehicles, self.density)

    @property
    def road(self) -> RingRoad:
        """The road map: the straight :class:`cavshield.env.road.RingRoad` (length, lanes, lane width)."""
        return RingRoad.straight(self.road_length, self.n_lanes, self.lane_width)

    @property
    def n_cav(self) -> int:
        """Number of CAVs = round(cav_ratio * N)."""
        return int(round(self.cav_ratio * self.n_vehicles))


def check_finite(config: object, name: str) -> None:
    """Raise ``ValueError`` naming ``Class.name`` unless ``config.name`` is a finite real number (not a bool)."""
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{type(config).__name__}.{name} must be a finite number, got {value!r}")


def check_non_negative(config: object, name: str) -> None:
    """Raise ``ValueError`` naming ``Class.name`` if ``config.name`` < 0."""
    if getattr(config, name) < 0:
        raise ValueError(f"{type(config).__name__}.{name} must be >= 0, got {getattr(config, name)!r}")


def check_sampler_arguments(batch_size: int, rng: np.random.Generator) -> None:
    """Raise ``ValueError`` unless ``batch_size`` is an int >= 1 and ``rng`` a ``numpy.random.Generator``."""
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"initial_state: batch_size must be an int >= 1, got {batch_size!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError("initial_state: rng must be a numpy.random.Generator")


def own_lane_leaders(state: TrafficState, n_lanes: int) -> tuple[np.ndarray, np.ndarray]:
    """``(leader slot, bumper headway [m])`` of every vehicle in its own lane, ``(B, N)`` each (-1 / inf if none)."""
    from cavshield.env.neighbours import find_neighbours  # local: keeps the module import light

    nb = find_neighbours(state, n_lanes)
    lane_col = state.lane[..., None]
    leader = np.take_along_axis(nb.leader_index, lane_col, -1)[..., 0]
    gap = np.take_along_axis(nb.leader_gap, lane_col, -1)[..., 0]
    return leader, gap


def place_by_permutation(
    s_pos: np.ndarray, lane_pos: np.ndarray, perm: np.ndarray, road_length: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(s [m], lane)`` ``(B, N)``: slot ``perm[b, p]`` takes position ``(s_pos, lane_pos)[b, p]``; s wrapped to [0, L)."""
    s = np.empty(perm.shape)
    lane = np.empty(perm.shape, dtype=np.int64)
    np.put_along_axis(s, perm, s_pos, axis=1)
    np.put_along_axis(lane, perm, lane_pos, axis=1)
    return np.where(s >= road_length, s - road_length, s), lane


@dataclasses.dataclass(frozen=True)
class FreewayConfig(RingConfig):
    """The ``freeway`` scenario (fields: :class:`RingConfig`); validated in ``__post_init__``."""

    def __post_init__(self) -> None:
        super().__post_init__()
        per_lane = -(-self.n_vehicles // self.n_lanes)
        spacing = self.road_length / per_lane
        if spacing - self.vehicle_length < self.min_initial_headway:
            max_density = 10.0 * self.n_vehicles / (per_lane * (self.vehicle_length + self.min_initial_headway))
            raise ValueError(
                f"FreewayConfig.density {self.density} is too high: {per_lane} vehicles per lane "
                f"on a {self.road_length:.1f} m ring leave less than min_initial_headway="
                f"{self.min_initial_headway} m between bumpers (max density {max_density:.3f})"
            )


def idm_equilibrium_speed(gap: np.ndarray, desired_speed: np.ndarray, length: float, idm: IDMParams) -> np.ndarray:
    """Speed v [m/s] at which IDM holds a steady platoon at bumper headway ``gap`` [m] (bisection).

    Solves a (1 - (v/v0)^δ) = a (d*(v, v) / d)^2 with d = gap + length the centre distance.
    """
    distance = gap + length
    low = np.zeros_like(gap)
    high = np.asarray(desired_speed, dtype=np.float64) * np.ones_like(gap)
    for _ in range(_EQUILIBRIUM_ITERATIONS):
        mid = (low + high) / 2
        ratio = desired_gap(mid, mid, idm) / distance
        net = free_road_acceleration(mid, desired_speed, idm) - idm.accel_comfort * ratio * ratio
        low = np.where(net > 0, mid, low)
        high = np.where(net > 0, high, mid)
    return low


def initial_state(config: FreewayConfig, batch_size: int, rng: np.random.Generator) -> TrafficState:
    """Sample ``batch_size`` independent initial states of the scenario (module docstring)."""
    check_sampler_arguments(batch_size, rng)
    n, k, b = config.n_vehicles, config.n_lanes, int(batch_size)
    road_length = config.road_length
    # Lanes: a random permutation of slots dealt round-robin; position index within the lane.
    perm = np.argsort(rng.random((b, n)), axis=1)  # perm[b, r] = slot dealt at round-robin position r
    positions = np.arange(n)
    lane_of_pos = positions % k
    rank_in_lane = positions // k
    count_in_lane = (n - lane_of_pos + k - 1) // k  # vehicles in that lane
    spacing = road_length / count_in_lane  # (n,) per position
    free = spacing - config.vehicle_length
    phase = rng.uniform(0, road_length, size=(b, k))
    # Jitter amplitude: a fraction of the free space, but never so large that two neighbours end up
    # closer than D_s + 1 m when equal spacing leaves more than that (keeps CAVs' invariant reachable).
    keep = config.shield.min_headway + INVARIANT_SLACK
    amplitude = np.minimum(config.jitter * free, np.maximum((free - keep) / 2, 0.0))
    amplitude = np.where(free > keep, amplitude, config.jitter * free)
    jitter = rng.uniform(-1.0, 1.0, size=(b, n)) * amplitude[None, :]
    s_pos = np.mod(phase[:, lane_of_pos] + rank_in_lane[None, :] * spacing[None, :] + jitter, road_length)
    lane_pos = np.broadcast_to(lane_of_pos, (b, n))
    s, lane = place_by_permutation(s_pos, lane_pos, perm, road_length)

    desired = config.desired_speed.sample(rng, (b, n))
    length = np.full((b, n), float(config.vehicle_length))
    is_cav = np.zeros((b, n), dtype=bool)
    is_cav[:, : config.n_cav] = True
    state = TrafficState(
        s=s,
        d=lane * config.lane_width,
        speed=np.zeros((b, n)),
        accel=np.zeros((b, n)),
        lane=lane,
        target_lane=lane.copy(),
        lane_change_elapsed=np.zeros((b, n)),
        length=length,
        width=np.full((b, n), float(config.vehicle_width)),
        desired_speed=desired,
        behaviour=np.full((b, n), int(Behaviour.KL), dtype=np.int64),
        is_cav=is_cav,
        valid=np.ones((b, n), dtype=bool),
        road_length=np.full(b, road_length),
        time=np.zeros(b),
    )

    leader, gap = own_lane_leaders(state, k)
    finite_gap = np.where(np.isfinite(gap), gap, road_length)
    v_eq = idm_equilibrium_speed(np.maximum(finite_gap, 0.0), desired, config.vehicle_length, config.idm)
    speed = np.minimum(desired, v_eq) * rng.uniform(config.speed_factor_low, 1.0, size=(b, n))
    speed = lower_into_invariant(speed, finite_gap, leader, is_cav, config.shield)
    return dataclasses.replace(state, speed=speed)


def lower_into_invariant(
    speed: np.ndarray, gap: np.ndarray, leader: np.ndarray, is_cav: np.ndarray, params: ShieldParams
) -> np.ndarray:
    """CAV speeds [m/s] lowered (never raised) until ``gap > D_s + max(0, v_e²/(2 b_ego) - v_l²/(2 b_other))``.

    A fixed-point iteration over the leaders (a lowered leader speed can lower its follower's bound):
    ``gap > D_s + v_e²/(2 b_ego) − v_l²/(2 b_other)`` ⇔ ``v_e² < 2 b_ego (gap − D_s + v_l²/(2 b_other))``;
    ``gap`` [m] is each vehicle's headway to ``leader`` (slot, -1 for none). Used by every scenario.
    """
    from cavshield.env.neighbours import gather  # local: keeps the module import light

    for _ in range(_INVARIANT_PASSES):
        leader_speed = gather(speed, leader, 0.0)
        budget = gap - params.min_headway - 2 * params.numeric_margin + leader_speed**2 / (2 * params.brake_other)
        v_max = np.sqrt(np.maximum(2 * params.brake_ego * budget, 0.0)) * (1 - 1e-9)
        lowered = np.where(is_cav & (leader >= 0), np.minimum(speed, v_max), speed)
        if np.array_equal(lowered, speed):
            break
        speed = lowered
    return speed
