"""Metrics of ``docs/design.md`` / the paper (Han et al., AAAI-23, Eq. 5-6, Sec. "Experiment"), per step and episode.

Per control step, for every episode of a batch (all ``(B,)`` arrays):

* average velocity v̄ [m/s] (and mph, 1 mph = 0.44704 m/s) over all valid vehicles;
* comfort c(v̇, a) per vehicle (paper Eq. 5): 3 if |v̇| < Θ and a = KL, 2 if |v̇| ≥ Θ and a = KL, 1 for
  CL/CR, 0 in ES; v̇ is the realised acceleration (v' - v)/dt of the step, ``a`` the executed behaviour.
  Θ = :data:`COMFORT_THRESHOLD` = 2 m/s² by default (≈ 0.2 g, the usual bound of comfortable
  longitudinal acceleration). HDVs in a hard-braking event count as ES. c̄ is the mean over all valid
  vehicles (the paper averages "among all the vehicles");
* reward r = w · v̄ + c̄ (paper Eq. 6), ``w`` = :data:`REWARD_WEIGHT` = 0.1 s/m by default (so that
  25 m/s weighs 2.5, comparable with c̄ ≤ 3);
* traffic flow ρ · v̄ with ρ in vehicles per 10 m (``docs/design.md``) — unit [vehicles / 10 m × m/s];
* unsafe actions executed: the count of CAVs the ground-truth audit (``cavshield.env.safety.proven_shield``) flags;
* CAV-steps outside the invariant (the audit's ``outside_invariant``), counted separately from unsafe
  actions: a CAV can be outside without acting unsafely (an initial state outside the safe set, an HDV
  cutting in); ``outside_invariant_start`` counts the CAVs outside at an episode's first step (the
  scenario's start state puts them there);
* minimum headway [m]: the smallest bumper-to-bumper headway of a CAV to a forward one-hop neighbour
  (its leader in every lane it occupies), +inf without CAV leaders; also over all vehicles;
* collisions: any vehicle overlapping (bool) and a CAV at fault (bool), from ``StepInfo``;
* lane changes started, ES count (CAVs executing ES), shield interventions (CAVs whose proposal the
  hook replaced);
* time lost against free flow [vehicle-seconds]: ``Σ_i dt (1 - v_i / v0_i)`` over the moving vehicles,
  v0_i the vehicle's desired (free-flow) speed; summed over an episode it is, for each vehicle,
  ``T - D_i / v0_i``, the time it lost against driving its distance D_i at its desired speed (speeds
  after each step: a rectangle rule of the distance);
* jam [vehicle-seconds]: ``Σ_i dt [v_i < 5 m/s]`` over the moving vehicles (:data:`JAM_SPEED`).

"All vehicles" means the moving ones: stationary obstacles (``TrafficState.is_obstacle``) are never part
of a mean, a density or a headway minimum. For scenarios with obstacles, :class:`FirstKnowledge` records
the distance upstream at which each CAV first knows of each obstacle, per source of information (own
sensors now, :func:`own_sensor_knowledge`; shared information is a second source of the same form).

:class:`EpisodeAccumulator` sums these over an episode (per batch entry) and reports means, minima,
counts, and collision *onsets* (a vehicle newly in contact).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cavshield.env.neighbours import Neighbours
from cavshield.env.road import DENSITY_UNIT_LENGTH
from cavshield.env.state import TrafficState
from cavshield.shield.actions import Behaviour

#: Metres per second in one mile per hour (exact). [m/s]
MPH = 0.44704
#: Default comfort threshold Θ on |v̇| (≈ 0.2 g, comfortable longitudinal acceleration). [m/s^2]
COMFORT_THRESHOLD = 2.0
#: Default reward trade-off weight w in r = w v̄ + c̄. [s/m]
REWARD_WEIGHT = 0.1
#: A vehicle slower than this is in a jam (the usual congestion threshold, 18 km/h). [m/s]
JAM_SPEED = 5.0
#: Control period assumed when a caller gives none (SimConfig's default dt). [s]
DEFAULT_DT = 0.1


def to_mph(speed: np.ndarray) -> np.ndarray:
    """Convert m/s to mph.

    >>> round(float(to_mph(26.8224)), 6)
    60.0
    """
    return np.asarray(speed) / MPH


def moving(state: TrafficState) -> np.ndarray:
    """bool ``(B, N)``: valid vehicles that are not stationary obstacles (the "vehicles" of every metric)."""
    return state.valid & ~state.is_obstacle


def average_velocity(state: TrafficState) -> np.ndarray:
    """v̄ [m/s] ``(B,)``: mean speed of the moving vehicles (0 for an empty episode)."""
    mask = moving(state)
    count = mask.sum(axis=1)
    return np.where(count > 0, np.where(mask, state.speed, 0.0).sum(axis=1) / np.maximum(count, 1), 0.0)


def comfort(behaviour: np.ndarray, realised_accel: np.ndarray, threshold: float = COMFORT_THRESHOLD) -> np.ndarray:
    """Paper Eq. 5 per vehicle: 3 (KL, |v̇| < Θ), 2 (KL, |v̇| ≥ Θ), 1 (CL/CR), 0 (ES); int64 array.

    >>> comfort(np.array([0, 0, 1, 2, 3]), np.array([0.5, 2.5, 0.0, 0.0, -6.0])).tolist()
    [3, 2, 1, 1, 0]
    """
    keep = behaviour == int(Behaviour.KL)
    change = (behaviour == int(Behaviour.CL)) | (behaviour == int(Behaviour.CR))
    smooth = np.abs(realised_accel) < threshold
    return np.where(keep, np.where(smooth, 3, 2), np.where(change, 1, 0)).astype(np.int64)


def mean_comfort(
    state: TrafficState, behaviour: np.ndarray, realised_accel: np.ndarray, threshold: float = COMFORT_THRESHOLD
) -> np.ndarray:
    """c̄ ``(B,)``: mean of :func:`comfort` over the moving vehicles."""
    mask = moving(state)
    values = np.where(mask, comfort(behaviour, realised_accel, threshold), 0)
    return values.sum(axis=1) / np.maximum(mask.sum(axis=1), 1)


def reward(mean_speed: np.ndarray, comfort_mean: np.ndarray, weight: float = REWARD_WEIGHT) -> np.ndarray:
    """r = w v̄ + c̄ (paper Eq. 6); ``mean_speed`` [m/s], ``weight`` [s/m].

    >>> float(reward(np.array(25.0), np.array(3.0), 0.1))
    5.5
    """
    return weight * np.asarray(mean_speed) + np.asarray(comfort_mean)


def density(state: TrafficState) -> np.ndarray:
    """ρ ``(B,)`` [vehicles / 10 m]: moving vehicles per 10 m of ring (all lanes together)."""
    return DENSITY_UNIT_LENGTH * moving(state).sum(axis=1) / state.road_length


def traffic_flow(state: TrafficState) -> np.ndarray:
    """ρ · v̄ ``(B,)`` [vehicles / 10 m × m/s] (the paper's flow)."""
    return density(state) * average_velocity(state)


def forward_headway(state: TrafficState, neighbours: Neighbours) -> np.ndarray:
    """``(B, N)`` [m]: smallest headway to the leader in any lane the vehicle occupies (+inf if none)."""
    gaps = np.where(neighbours.occupies, neighbours.leader_gap, np.inf)
    return np.where(state.valid, gaps.min(axis=-1), np.inf)


def min_headway(state: TrafficState, neighbours: Neighbours, cav_only: bool = True) -> np.ndarray:
    """``(B,)`` [m]: minimum forward one-hop headway over the CAVs (or over all vehicles)."""
    headway = forward_headway(state, neighbours)
    mask = moving(state) & (state.is_cav if cav_only else True)
    return np.where(mask, headway, np.inf).min(axis=1, initial=np.inf)


def time_lost(state: TrafficState, dt: float = DEFAULT_DT) -> np.ndarray:
    """``(B,)`` [vehicle-seconds]: ``Σ_i dt (1 - v_i / v0_i)`` over the moving vehicles of one step (module docstring).

    >>> from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
    >>> s = initial_state(FreewayConfig(n_vehicles=3, density=0.1), 1, np.random.default_rng(0))
    >>> s = dataclasses.replace(s, speed=s.desired_speed / 2)  # everyone at half its desired speed
    >>> round(float(time_lost(s, 0.1)[0]), 6)  # 3 vehicles x 0.1 s x 1/2
    0.15
    """
    mask = moving(state) & (state.desired_speed > 0)
    lost = dt * (1.0 - state.speed / np.where(mask, state.desired_speed, 1.0))
    return np.where(mask, lost, 0.0).sum(axis=1)


def jam_time(state: TrafficState, dt: float = DEFAULT_DT, jam_speed: float = JAM_SPEED) -> np.ndarray:
    """``(B,)`` [vehicle-seconds]: ``dt`` times the moving vehicles slower than ``jam_speed`` [m/s] in one step."""
    return dt * (moving(state) & (state.speed < jam_speed)).sum(axis=1)


def own_sensor_knowledge(
    state: TrafficState, neighbours: Neighbours, n_cav: int, sensor_range: float = 100.0, road=None
) -> np.ndarray:
    """bool ``(B, C, N)``: CAV ``c`` sees vehicle ``j`` ahead with its own sensors at this step.

    The occlusion rule of :mod:`cavshield.env.sensing.sensors` (the nearest vehicle ahead in the own and
    the two neighbouring lanes, read from the neighbour table by
    :func:`cavshield.env.sensing.sensors.ahead_candidates`), with the range ``sensor_range`` [m] measured
    to the object's near end (centre distance - L_j / 2): the sensors' centre distance would see a
    200 m closed stretch only once the CAV is beside it.
    """
    from cavshield.env.sensing.sensors import ahead_candidates

    batch, n_slots = state.shape
    index, distance = ahead_candidates(state, neighbours, n_cav, road)
    half = np.take_along_axis(state.length, np.maximum(index, 0).reshape(batch, -1), 1).reshape(index.shape) / 2
    seen = (index >= 0) & (distance - half <= sensor_range) & state.valid[:, :n_cav, None]
    out = np.zeros((batch, n_cav, n_slots + 1), dtype=bool)  # the last column absorbs "none"
    np.put_along_axis(out, np.where(seen, index, n_slots), True, axis=-1)
    return out[..., :n_slots]


def upstream_distance(state: TrafficState, n_cav: int) -> np.ndarray:
    """``(B, C, N)`` [m]: from CAV ``c``'s front bumper to vehicle ``j``'s rear bumper along the ring, in [-L/2, L/2)."""
    ring = state.road_length[:, None, None]
    front = (state.s + state.length / 2)[:, :n_cav, None]
    rear = (state.s - state.length / 2)[:, None, :]
    return np.mod(rear - front + ring / 2, ring) - ring / 2


class FirstKnowledge:
    """The distance upstream [m] at which each CAV first knows of each obstacle, on its first approach, per source.

    ``update(state, known, source)`` at every step, with ``known`` bool ``(B, C, N)`` (CAV ``c`` knows of
    vehicle ``j`` from that source: :func:`own_sensor_knowledge` for ``"own"``). An *approach* of a
    (CAV, obstacle) pair is the stretch of the ring while the obstacle lies ahead of the CAV's front
    bumper (:func:`upstream_distance` d >= 0); it ends when the CAV passes it (d jumps from >= 0 to < 0
    by less than L/4) and the next one starts a lap later. Only the *first* approach of each pair counts
    (on a ring the CAV meets the same obstacle every lap, and what it learnt on the last lap is memory, not
    sight): its first step at which the CAV knows of the obstacle records d then (a pair known from the
    start records its initial distance, a lower bound); a CAV just past an obstacle at the start makes its
    first approach a lap later. ``summary()`` gives, per source and episode, the mean recorded distance
    over the pairs with a record (approach completed or running) and the fraction of first approaches
    with one.
    """

    def __init__(self, batch_size: int, n_cav: int, n_slots: int, sources: tuple[str, ...] = ("own",)) -> None:
        if batch_size < 1 or n_cav < 0 or n_slots < 0 or not sources:
            raise ValueError(f"FirstKnowledge: bad batch_size {batch_size} / n_cav {n_cav} / n_slots {n_slots}")
        self.shape = (int(batch_size), int(n_cav), int(n_slots))
        self.sources = tuple(sources)
        self.distance = {source: np.full(self.shape, np.nan) for source in self.sources}
        self._previous = {source: np.full(self.shape, np.nan) for source in self.sources}
        self._total = {source: np.zeros(self.shape[0]) for source in self.sources}
        self._known = {source: np.zeros(self.shape[0]) for source in self.sources}
        self._passes = {source: np.zeros(self.shape[0]) for source in self.sources}
        self._done = {source: np.zeros(self.shape, dtype=bool) for source in self.sources}
        self._pairs = np.zeros(self.shape, dtype=bool)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the episodes where ``mask`` (bool ``(B,)``) is true (all when None)."""
        rows = np.ones(self.shape[0], bool) if mask is None else np.asarray(mask, dtype=bool)
        for source in self.sources:
            self.distance[source][rows] = np.nan
            self._previous[source][rows] = np.nan
            self._done[source][rows] = False
            for table in (self._total, self._known, self._passes):
                table[source][rows] = 0.0
        self._pairs[rows] = False

    def update(self, state: TrafficState, known: np.ndarray, source: str = "own") -> None:
        """Record the first knowledge of every (CAV, obstacle) pair from ``source`` at ``state``."""
        if source not in self.distance:
            raise ValueError(f"FirstKnowledge.update: unknown source {source!r}, one of {self.sources}")
        known = np.asarray(known, dtype=bool)
        if known.shape != self.shape:
            raise ValueError(f"FirstKnowledge.update: known must have shape {self.shape}, got {known.shape}")
        c = self.shape[1]
        pairs = (state.is_obstacle & state.valid)[:, None, :] & (state.valid & state.is_cav)[:, :c, None]
        self._pairs |= pairs
        d = upstream_distance(state, c)
        previous, record = self._previous[source], self.distance[source]
        quarter = state.road_length[:, None, None] / 4
        with np.errstate(invalid="ignore"):
            passed = pairs & ~self._done[source] & (previous >= 0) & (d < 0) & (previous - d < quarter)
        if passed.any():
            recorded = passed & ~np.isnan(record)
            self._total[source] += np.where(recorded, record, 0.0).sum(axis=(1, 2))
            self._known[source] += recorded.sum(axis=(1, 2))
            self._passes[source] += passed.sum(axis=(1, 2))
            record = np.where(passed, np.nan, record)
            self._done[source] |= passed
        first = known & pairs & ~self._done[source] & np.isnan(record) & (d >= 0)
        self.distance[source] = np.where(first, d, record)
        self._previous[source] = np.where(pairs, d, np.nan)

    def summary(self) -> dict[str, np.ndarray]:
        """``{f"first_known_{source}_m": mean distance (B,) (nan if none known), f"known_{source}": fraction (B,)}``."""
        out = {}
        for source, distance in self.distance.items():
            running = (self._pairs & ~self._done[source]).sum(axis=(1, 2))
            current = ~np.isnan(distance)
            count = self._known[source] + current.sum(axis=(1, 2))
            total = self._total[source] + np.where(current, distance, 0.0).sum(axis=(1, 2))
            out[f"first_known_{source}_m"] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
            out[f"known_{source}"] = count / np.maximum(self._passes[source] + running, 1)
        return out


@dataclasses.dataclass(frozen=True)
class StepMetrics:
    """Metrics of one control step; every field ``(B,)``.

    Fields:
        mean_speed: v̄ [m/s]; mean_speed_mph: v̄ [mph]; comfort: c̄ []; reward: w v̄ + c̄;
        flow: ρ v̄ [veh/10 m × m/s]; min_headway: CAVs' minimum forward headway [m];
        min_headway_all: all vehicles' [m]; collision: bool; cav_at_fault_collision: bool;
        lane_changes: int, started this step; es_count: int, CAVs in ES; interventions: int, CAV
        proposals replaced by the hook; unsafe: int, audit-flagged CAVs (0 when no audit was given);
        time_lost: vehicle-seconds lost against free flow [s]; jam: vehicle-seconds below
        :data:`JAM_SPEED` [s]; n_moving: int, moving vehicles.
        outside_invariant: int, CAVs outside the invariant before the step (0 when no audit was given).
    """

    mean_speed: np.ndarray
    mean_speed_mph: np.ndarray
    comfort: np.ndarray
    reward: np.ndarray
    flow: np.ndarray
    min_headway: np.ndarray
    min_headway_all: np.ndarray
    collision: np.ndarray
    cav_at_fault_collision: np.ndarray
    lane_changes: np.ndarray
    es_count: np.ndarray
    interventions: np.ndarray
    unsafe: np.ndarray
    time_lost: np.ndarray
    jam: np.ndarray
    n_moving: np.ndarray
    outside_invariant: np.ndarray | None = None


def step_metrics(
    state_after: TrafficState,
    info,
    unsafe: np.ndarray | None = None,
    comfort_threshold: float = COMFORT_THRESHOLD,
    reward_weight: float = REWARD_WEIGHT,
    dt: float = DEFAULT_DT,
) -> StepMetrics:
    """All per-step metrics from the state after a step and its ``cavshield.env.simulator.StepInfo``.

    Args:
        state_after: the state returned by ``step``.
        info: its ``StepInfo``.
        unsafe: optional bool ``(B, N)`` audit flags (``cavshield.env.safety.audit.audit_executed_actions(...).unsafe``),
            or the whole ``Audit`` (then its ``outside_invariant`` is counted too).
        comfort_threshold: Θ [m/s^2]; reward_weight: w [s/m]; dt: the step's control period [s] (``SimConfig.dt``).
    """
    outside = getattr(unsafe, "outside_invariant", None)
    unsafe = getattr(unsafe, "unsafe", unsafe)
    speed = average_velocity(state_after)
    comfort_mean = mean_comfort(state_after, info.behaviour, info.realised_accel, comfort_threshold)
    cav = state_after.is_cav & state_after.valid
    unsafe_count = (
        np.zeros(speed.shape, dtype=np.int64) if unsafe is None else (np.asarray(unsafe, dtype=bool) & cav).sum(axis=1)
    )
    return StepMetrics(
        mean_speed=speed,
        mean_speed_mph=to_mph(speed),
        comfort=comfort_mean,
        reward=reward(speed, comfort_mean, reward_weight),
        flow=density(state_after) * speed,
        min_headway=min_headway(state_after, info.neighbours_after, cav_only=True),
        min_headway_all=min_headway(state_after, info.neighbours_after, cav_only=False),
        collision=info.collision.any(axis=1),
        cav_at_fault_collision=info.cav_at_fault.any(axis=1),
        lane_changes=info.lane_change_started.sum(axis=1),
        es_count=(cav & (info.behaviour == int(Behaviour.ES))).sum(axis=1),
        interventions=(cav & info.changed).sum(axis=1),
        unsafe=unsafe_count,
        time_lost=time_lost(state_after, dt),
        jam=jam_time(state_after, dt),
        n_moving=moving(state_after).sum(axis=1),
        outside_invariant=(
            np.zeros(speed.shape, dtype=np.int64) if outside is None else (np.asarray(outside, bool) & cav).sum(axis=1)
        ),
    )


class EpisodeAccumulator:
    """Running per-episode totals for a batch of ``B`` episodes (reset per entry on auto-reset)."""

    _SUMS = ("mean_speed", "comfort", "reward", "flow")
    _COUNTS = ("lane_changes", "es_count", "interventions", "unsafe", "outside_invariant")
    _TOTALS = ("time_lost", "jam")

    def __init__(self, batch_size: int, n_vehicles: int):
        if batch_size < 1 or n_vehicles < 0:
            raise ValueError(f"EpisodeAccumulator: bad batch_size {batch_size} / n_vehicles {n_vehicles}")
        self.batch_size = int(batch_size)
        self.n_vehicles = int(n_vehicles)
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Zero the totals of the episodes where ``mask`` (bool ``(B,)``) is true (all when None)."""
        b, n = self.batch_size, self.n_vehicles
        mask = np.ones(b, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if not hasattr(self, "steps"):
            self.steps = np.zeros(b, dtype=np.int64)
            self.sums = {k: np.zeros(b) for k in self._SUMS}
            self.counts = {k: np.zeros(b, dtype=np.int64) for k in self._COUNTS}
            self.totals = {k: np.zeros(b) for k in self._TOTALS}
            self.n_moving = np.zeros(b, dtype=np.int64)
            self.min_headway = np.full(b, np.inf)
            self.min_headway_all = np.full(b, np.inf)
            self.collision = np.zeros(b, dtype=bool)
            self.cav_at_fault_collision = np.zeros(b, dtype=bool)
            self.collision_onsets = np.zeros(b, dtype=np.int64)
            self.outside_invariant_start = np.zeros(b, dtype=np.int64)
            self._in_contact = np.zeros((b, n), dtype=bool)
        self.steps = np.where(mask, 0, self.steps)
        for k in self._SUMS:
            self.sums[k] = np.where(mask, 0.0, self.sums[k])
        for k in self._COUNTS:
            self.counts[k] = np.where(mask, 0, self.counts[k])
        for k in self._TOTALS:
            self.totals[k] = np.where(mask, 0.0, self.totals[k])
        self.n_moving = np.where(mask, 0, self.n_moving)
        self.min_headway = np.where(mask, np.inf, self.min_headway)
        self.min_headway_all = np.where(mask, np.inf, self.min_headway_all)
        self.collision = np.where(mask, False, self.collision)
        self.cav_at_fault_collision = np.where(mask, False, self.cav_at_fault_collision)
        self.collision_onsets = np.where(mask, 0, self.collision_onsets)
        self.outside_invariant_start = np.where(mask, 0, self.outside_invariant_start)
        self._in_contact = np.where(mask[:, None], False, self._in_contact)

    def add(self, metrics: StepMetrics, collided: np.ndarray | None = None) -> None:
        """Add one step; ``collided`` bool ``(B, N)`` (``StepInfo.collision``) counts collision onsets."""
        self.steps = self.steps + 1
        for k in self._SUMS:
            self.sums[k] = self.sums[k] + getattr(metrics, k)
        outside = getattr(metrics, "outside_invariant", None)  # None: no audit
        if outside is not None:
            self.outside_invariant_start = np.where(self.steps == 1, outside, self.outside_invariant_start)
        for k in self._COUNTS:
            value = getattr(metrics, k, None)
            self.counts[k] = self.counts[k] + (0 if value is None else value)
        for k in self._TOTALS:
            self.totals[k] = self.totals[k] + getattr(metrics, k)
        self.n_moving = np.asarray(metrics.n_moving)
        self.min_headway = np.minimum(self.min_headway, metrics.min_headway)
        self.min_headway_all = np.minimum(self.min_headway_all, metrics.min_headway_all)
        self.collision = self.collision | metrics.collision
        self.cav_at_fault_collision = self.cav_at_fault_collision | metrics.cav_at_fault_collision
        if collided is not None:
            onset = collided & ~self._in_contact
            # a pair is two vehicles; count vehicles newly in contact / 2, at least 1 per new contact step
            self.collision_onsets = self.collision_onsets + (onset.sum(axis=1) + 1) // 2
            self._in_contact = np.asarray(collided, dtype=bool).copy()

    def summary(self) -> dict[str, np.ndarray]:
        """Per-episode results ``(B,)``: means of the per-step values, minima, totals and flags."""
        steps = np.maximum(self.steps, 1)
        out = {f"{k}": self.sums[k] / steps for k in self._SUMS}
        out["mean_speed_mph"] = to_mph(out["mean_speed"])
        out["total_reward"] = self.sums["reward"].copy()
        out.update({k: self.counts[k].copy() for k in self._COUNTS})
        out.update({k: self.totals[k].copy() for k in self._TOTALS})
        out["time_lost_per_vehicle"] = self.totals["time_lost"] / np.maximum(self.n_moving, 1)
        out["min_headway"] = self.min_headway.copy()
        out["min_headway_all"] = self.min_headway_all.copy()
        out["collision"] = self.collision.copy()
        out["cav_at_fault_collision"] = self.cav_at_fault_collision.copy()
        out["collision_onsets"] = self.collision_onsets.copy()
        out["outside_invariant_start"] = self.outside_invariant_start.copy()
        out["steps"] = self.steps.copy()
        return out
