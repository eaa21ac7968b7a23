"""Shared configuration and initial-state sampler of the ring scenarios with obstacles or mixed vehicles.

:class:`TrafficConfig` holds the fields every such scenario has (those of every ring scenario,
:class:`cavshield.env.scenarios.freeway.RingConfig`, plus ``clearance`` and ``extra_obstacles``);
the scenarios (``lane-drop``, ``trucks``, ``obstacle-corner``) subclass it and add their geometry.
:func:`sample_traffic` draws their initial states:

* slots: CAVs ``0 .. n_cav - 1``, then the HDVs, then one slot per obstacle
  (:mod:`cavshield.env.scenarios.obstacles`), so ``n_slots = N + M``; ρ and the ring length
  ``10 N / ρ`` count the N moving vehicles only;
* the *free part* of lane k is the ring minus, for every obstacle in that lane, the stretch from
  ``clearance + L_max / 2`` upstream of its start to ``min_initial_headway + L_max / 2`` past its end
  (``L_max`` the longest vehicle), so that every vehicle starts at least ``clearance`` behind an obstacle
  in its lane (IDM, starting at most at ``sqrt(b · gap)``, needs about half its comfortable
  deceleration b to stop behind it);
* vehicles are dealt to lanes in proportion to the lanes' free lengths ℓ_k (largest remainders; a tie
  goes to the lower lane), slots at random (a uniform permutation; a scenario's
  :meth:`TrafficConfig.lane_preference` puts given slots in given lanes); within a lane they are equally
  spaced in the free-length coordinate ``u ∈ [0, ℓ_k)`` with a random phase and a jitter of at most
  ``jitter`` of the free space (reduced, as in ``freeway``, so that headways stay >= D_s + 1 m when the
  spacing allows it), and ``u`` maps to ``s`` by skipping the blocked stretches;
* speeds: ``min(v0, v_eq(gap), v_stop) · U(speed_factor_low, 1)`` with ``v_eq`` the IDM equilibrium
  speed at the headway to the leader (IDM distance ``gap + ℓ``, :func:`cavshield.env.vehicles.idm.idm_distance`) and, behind an
  obstacle, ``v_stop = sqrt(b · gap)`` (b = ``idm.decel_comfort``); then CAV speeds are lowered into the
  shield's invariant towards their leader, exactly as in ``freeway``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cavshield.env.scenarios.freeway import (
    INVARIANT_SLACK,
    RingConfig,
    check_finite,
    check_non_negative,
    check_sampler_arguments,
    idm_equilibrium_speed,
    lower_into_invariant,
    own_lane_leaders,
    place_by_permutation,
)
from cavshield.env.scenarios.obstacles import Obstacle, obstacle_fields, validate_obstacles
from cavshield.env.state import TrafficState
from cavshield.env.vehicles.idm import REFERENCE_LENGTH
from cavshield.shield.actions import Behaviour


@dataclasses.dataclass(frozen=True)
class TrafficConfig(RingConfig):
    """Fields shared by the ring scenarios with obstacles / mixed vehicles (:class:`RingConfig`, plus these)."""

    clearance: float = 150.0  # [m]
    """Free road kept at t = 0 upstream of every obstacle in its lane (module docstring)."""
    extra_obstacles: tuple[Obstacle, ...] = ()
    """Obstacles added to the scenario's own (tests, variants)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_finite(self, "clearance")
        check_non_negative(self, "clearance")

    def check_placement(self) -> None:
        """Raise ``ValueError`` unless the obstacles fit and every lane's spacing leaves ``min_initial_headway``.

        Subclasses call it at the end of their ``__post_init__`` (once their own geometry is validated).
        """
        owner = type(self).__name__
        validate_obstacles(self.obstacles, self.road_length, self.n_lanes, self.lane_width, owner)
        free = lane_free_lengths(self)
        if np.any(free <= 0):
            raise ValueError(f"{owner}: the obstacles and their clearance leave no free road in some lane")
        counts = lane_counts(free, self.n_vehicles)
        spacing = np.where(counts > 0, free / np.maximum(counts, 1), np.inf)
        if np.any(spacing - self.max_vehicle_length < self.min_initial_headway):
            raise ValueError(
                f"{owner}.density {self.density} is too high: lanes of free length "
                f"{np.round(free, 1).tolist()} m holding {counts.tolist()} vehicles of up to "
                f"{self.max_vehicle_length} m leave less than min_initial_headway={self.min_initial_headway} m"
            )

    # ----- derived -------------------------------------------------------------------------------
    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """Every obstacle of the scenario (its own, then ``extra_obstacles``)."""
        return self.scenario_obstacles() + tuple(self.extra_obstacles)

    def scenario_obstacles(self) -> tuple[Obstacle, ...]:
        """The scenario's own obstacles (none here; subclasses add theirs)."""
        return ()

    @property
    def n_slots(self) -> int:
        """Vehicle slots of the state: N moving vehicles + one per obstacle."""
        return self.n_vehicles + len(self.obstacles)

    @property
    def max_vehicle_length(self) -> float:
        """Longest moving vehicle [m] (placement validation)."""
        return float(self.vehicle_length)

    def lane_preference(self) -> tuple[np.ndarray, tuple[int, ...]] | None:
        """``(slots, lanes)``: those slots start in those lanes (None here: every slot anywhere)."""
        return None

    def vehicle_properties(self, batch_size: int, rng: np.random.Generator):
        """``(length [m], width [m], desired speed [m/s])``, each ``(B, N)``: cars, desired speeds drawn."""
        shape = (batch_size, self.n_vehicles)
        desired = self.desired_speed.sample(rng, shape)
        return np.full(shape, float(self.vehicle_length)), np.full(shape, float(self.vehicle_width)), desired


def _blocked_stretches(config: TrafficConfig, lane: int) -> list[tuple[float, float]]:
    """``[(a, b)]`` arcs (unwrapped, a < b, a in [0, L)) of ``lane`` where no vehicle centre may start."""
    half = config.max_vehicle_length / 2
    ring = config.road_length
    out = []
    for o in config.obstacles:
        if o.lane == lane:
            a = o.start - config.clearance - half
            b = o.end + config.min_initial_headway + half
            out.append((a % ring, a % ring + (b - a)))
    return sorted(out)


def _free_segments(config: TrafficConfig, lane: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Free segments of ``lane``: (u starts, s starts, free length ℓ); u ∈ [0, ℓ) maps to s = s0 + (u - u0)."""
    ring = config.road_length
    blocked = _blocked_stretches(config, lane)
    if not blocked:
        return np.zeros(1), np.zeros(1), ring
    # Merge overlapping blocked arcs (sorted by start; the last may wrap onto the first).
    merged: list[list[float]] = []
    for a, b in blocked:
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    if len(merged) > 1 and merged[-1][1] - ring >= merged[0][0]:
        merged[0][0] = merged[-1][0] - ring
        merged[0][1] = max(merged[0][1], merged[-1][1] - ring)
        merged.pop()
    u_starts, s_starts, u = [], [], 0.0
    for index, (_, b) in enumerate(merged):
        next_a = merged[index + 1][0] if index + 1 < len(merged) else merged[0][0] + ring
        length = next_a - b
        if length > 0:
            u_starts.append(u)
            s_starts.append(b)
            u += length
    if not u_starts:
        return np.zeros(1), np.zeros(1), 0.0
    return np.array(u_starts), np.array(s_starts), u


def lane_free_lengths(config: TrafficConfig) -> np.ndarray:
    """ℓ_k [m] ``(K,)``: length of each lane where vehicle centres may start (module docstring)."""
    return np.array([_free_segments(config, k)[2] for k in range(config.n_lanes)])


def lane_counts(free_length: np.ndarray, n_vehicles: int) -> np.ndarray:
    """Vehicles per lane ``(K,)`` int64, proportional to ``free_length`` [m] (largest remainders, ties low lane).

    >>> lane_counts(np.array([1000.0, 1000.0, 700.0]), 30).tolist()  # quotas 11.11, 11.11, 7.78
    [11, 11, 8]
    """
    quota = n_vehicles * free_length / free_length.sum()
    counts = np.floor(quota).astype(np.int64)
    order = np.argsort(-(quota - counts), kind="stable")
    counts[order[: n_vehicles - counts.sum()]] += 1
    return counts


def sample_traffic(config: TrafficConfig, batch_size: int, rng: np.random.Generator) -> TrafficState:
    """Sample ``batch_size`` initial states of ``config`` (module docstring); ``n_slots`` slots each."""
    check_sampler_arguments(batch_size, rng)
    b, n, k_lanes = int(batch_size), config.n_vehicles, config.n_lanes
    ring = config.road_length
    length, width, desired = config.vehicle_properties(b, rng)

    # Positions: lane by lane, equally spaced in the free-length coordinate u, mapped to s.
    segments = [_free_segments(config, k) for k in range(k_lanes)]
    counts = lane_counts(np.array([seg[2] for seg in segments]), n)
    keep = config.shield.min_headway + INVARIANT_SLACK
    position_lane, position_s = [], []
    phase = rng.random((b, k_lanes))
    jitter_draw = rng.uniform(-1.0, 1.0, size=(b, n))
    start = 0
    for k, (u_starts, s_starts, free_length) in enumerate(segments):  # a loop over lanes, not vehicles
        count = int(counts[k])
        if count == 0:
            continue
        spacing = free_length / count
        free = spacing - config.max_vehicle_length
        amplitude = min(config.jitter * free, max((free - keep) / 2, 0.0)) if free > keep else config.jitter * free
        u = phase[:, k : k + 1] * spacing + np.arange(count)[None, :] * spacing
        u = np.mod(u + jitter_draw[:, start : start + count] * amplitude, free_length)
        segment = np.searchsorted(u_starts, u, side="right") - 1
        position_s.append(np.mod(s_starts[segment] + (u - u_starts[segment]), ring))
        position_lane.append(np.full((b, count), k, dtype=np.int64))
        start += count
    s_pos = np.concatenate(position_s, axis=1)
    lane_pos = np.concatenate(position_lane, axis=1)
    perm = np.argsort(rng.random((b, n)), axis=1)  # perm[b, p] = slot that takes position p
    preference = config.lane_preference()
    if preference is not None:  # those slots take random positions in those lanes, the rest any other
        slots, lanes = preference
        allowed = np.isin(lane_pos, lanes)
        order = np.argsort(rng.random((b, n)) + 2.0 * ~allowed, axis=1)  # allowed positions first
        rest = np.setdiff1d(np.arange(n), slots)
        rest = np.take_along_axis(np.broadcast_to(rest, (b, rest.size)), np.argsort(rng.random((b, rest.size))), 1)
        ranked = np.concatenate([np.broadcast_to(slots, (b, len(slots))), rest], axis=1)
        perm = np.empty((b, n), dtype=np.int64)
        np.put_along_axis(perm, order, ranked, axis=1)
    s, lane = place_by_permutation(s_pos, lane_pos, perm, ring)

    # Obstacle slots after the moving vehicles.
    obstacles = config.obstacles
    m = len(obstacles)
    fields = obstacle_fields(obstacles, ring, config.lane_width) if m else None

    def with_obstacles(moving: np.ndarray, key: str | None, fill=0.0) -> np.ndarray:
        if m == 0:
            return moving
        extra = np.broadcast_to(fields[key] if key else np.full(m, fill, dtype=moving.dtype), (b, m))
        return np.concatenate([moving, extra.astype(moving.dtype)], axis=1)

    lane_all = with_obstacles(lane, "lane")
    is_cav = np.zeros((b, n), dtype=bool)
    is_cav[:, : config.n_cav] = True
    is_obstacle = np.zeros((b, n + m), dtype=bool)
    is_obstacle[:, n:] = True
    state = TrafficState(
        s=with_obstacles(s, "s"),
        d=lane_all * config.lane_width,
        speed=np.zeros((b, n + m)),
        accel=np.zeros((b, n + m)),
        lane=lane_all,
        target_lane=lane_all.copy(),
        lane_change_elapsed=np.zeros((b, n + m)),
        length=with_obstacles(length, "length"),
        width=with_obstacles(width, "width"),
        desired_speed=with_obstacles(desired, None, 0.0),
        behaviour=np.full((b, n + m), int(Behaviour.KL), dtype=np.int64),
        is_cav=with_obstacles(is_cav, None, False),
        valid=np.ones((b, n + m), dtype=bool),
        road_length=np.full(b, ring),
        time=np.zeros(b),
        is_obstacle=is_obstacle,
    )

    from cavshield.env.neighbours import gather  # local: keeps the module import light

    leader, gap = own_lane_leaders(state, k_lanes)
    finite_gap = np.maximum(np.where(np.isfinite(gap), gap, ring), 0.0)
    v_eq = idm_equilibrium_speed(finite_gap, state.desired_speed, REFERENCE_LENGTH, config.idm)
    behind_obstacle = gather(is_obstacle, leader, False)
    v_stop = np.where(behind_obstacle, np.sqrt(config.idm.decel_comfort * finite_gap), np.inf)
    factor = np.concatenate([rng.uniform(config.speed_factor_low, 1.0, size=(b, n)), np.zeros((b, m))], axis=1)
    speed = np.minimum(np.minimum(state.desired_speed, v_eq), v_stop) * factor
    speed = lower_into_invariant(speed, finite_gap, leader, state.is_cav, config.shield)
    return dataclasses.replace(state, speed=speed)
