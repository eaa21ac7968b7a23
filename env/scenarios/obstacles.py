"""Stationary obstacles: stalled vehicles, debris and lane closures (work zones), as vehicle slots.

An :class:`Obstacle` occupies one lane over the arc ``[start, start + length)`` of the ring (``start``
is its upstream edge, i.e. its rear bumper; the stretch may wrap past ``s = 0``)::

    lane k   ---> traffic --->   [#### obstacle ####]   ---> traffic --->
                                 ^start             ^end = start + length

In the state it is one slot with ``is_obstacle = True`` (:class:`cavshield.env.state.TrafficState`):
centre ``s = start + length / 2`` (mod the ring length), ``d = k w``, the obstacle's length and width,
speed 0, desired speed 0, never a CAV. The simulator never moves it (:mod:`cavshield.env.simulator`), and
because it is an ordinary slot of the neighbour table it is the leader of everyone behind it in lane
``k`` — for IDM, for MOBIL (which adds the mandatory-change rules of :mod:`cavshield.env.vehicles.mobil`)
and for the shield, whose existing leader logic then treats it soundly as a leader at speed 0 (a
stationary leader is one behaviour of the worst case it already covers: any braking, speed >= 0).

A *lane closure* (work zone, lane drop) is an obstacle of kind ``"closure"`` as long as the closed
stretch and as wide as the lane: vehicles in the closed lane see its upstream end as a stationary
leader (the "virtual standing obstacle at the lane end" of Treiber & Kesting, *Traffic Flow Dynamics*,
Sec. 14.4), vehicles beside it see it as a leader or follower with a negative gap (an overlap), so no
lane change into the closed stretch passes MOBIL or the shield's rules 1 / 2. Downstream of ``end``
the lane is open again (a work zone on a ring).

Kinds (documentation and metrics only; the simulator treats them alike): ``"stalled"`` (a broken-down
vehicle, 5 m × 2 m by default), ``"debris"``, ``"closure"``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.env.state import VEHICLE_LENGTH, VEHICLE_WIDTH

#: Obstacle kinds.
KINDS = ("stalled", "debris", "closure")


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A stationary obstacle in ``lane`` over the arc ``[start, start + length)`` (module docstring)."""

    lane: int
    """Lane index k (0 = leftmost)."""
    start: float  # [m]
    """Arc position of the upstream edge (rear bumper), in ``[0, road length)``."""
    length: float = VEHICLE_LENGTH  # [m]
    """Extent along the lane (> 0)."""
    width: float = VEHICLE_WIDTH  # [m]
    """Lateral extent (> 0, at most the lane width)."""
    kind: str = "stalled"
    """One of :data:`KINDS`."""

    def __post_init__(self) -> None:
        if isinstance(self.lane, bool) or not isinstance(self.lane, (int, np.integer)) or self.lane < 0:
            raise ValueError(f"Obstacle.lane must be an int >= 0, got {self.lane!r}")
        for name in ("start", "length", "width"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"Obstacle.{name} must be a finite number, got {value!r}")
        if self.start < 0:
            raise ValueError(f"Obstacle.start must be >= 0, got {self.start!r}")
        for name in ("length", "width"):
            if getattr(self, name) <= 0:
                raise ValueError(f"Obstacle.{name} must be > 0, got {getattr(self, name)!r}")
        if self.kind not in KINDS:
            raise ValueError(f"Obstacle.kind must be one of {KINDS}, got {self.kind!r}")

    @property
    def end(self) -> float:
        """Arc position of the downstream edge, ``start + length`` (not wrapped). [m]"""
        return self.start + self.length

    @property
    def centre(self) -> float:
        """Arc position of the centre, ``start + length / 2`` (not wrapped). [m]"""
        return self.start + self.length / 2


def lane_closure(lane: int, start: float, length: float, lane_width: float) -> Obstacle:
    """A work zone: ``lane`` closed over ``[start, start + length)`` [m], the full lane width [m] wide."""
    return Obstacle(lane=lane, start=start, length=length, width=lane_width, kind="closure")


def validate_obstacles(
    obstacles: tuple[Obstacle, ...], road_length: float, n_lanes: int, lane_width: float, owner: str
) -> None:
    """Raise ``ValueError`` (naming ``owner``) unless every obstacle fits the road and none overlap in a lane."""
    if not isinstance(obstacles, tuple) or not all(isinstance(o, Obstacle) for o in obstacles):
        raise ValueError(f"{owner}.obstacles must be a tuple of Obstacle")
    for index, o in enumerate(obstacles):
        if o.lane >= n_lanes:
            raise ValueError(f"{owner}: obstacle {index} is in lane {o.lane}, the road has {n_lanes} lanes")
        if o.start >= road_length:
            raise ValueError(f"{owner}: obstacle {index} starts at {o.start} m, beyond the ring ({road_length} m)")
        if o.length >= road_length:
            raise ValueError(f"{owner}: obstacle {index} ({o.length} m) is not shorter than the ring")
        if o.width > lane_width:
            raise ValueError(f"{owner}: obstacle {index} is wider ({o.width} m) than the lane ({lane_width} m)")
    for i, a in enumerate(obstacles):
        for j in range(i + 1, len(obstacles)):
            b = obstacles[j]
            if a.lane == b.lane and _ring_overlap(a.start, a.length, b.start, b.length, road_length):
                raise ValueError(f"{owner}: obstacles {i} and {j} overlap in lane {a.lane}")


def _ring_overlap(start_a: float, length_a: float, start_b: float, length_b: float, ring: float) -> bool:
    """Whether arcs ``[start_a, +length_a)`` and ``[start_b, +length_b)`` of a ring of length ``ring`` overlap."""
    ahead = (start_b - start_a) % ring  # b's start seen from a's start
    return ahead < length_a or (ring - ahead) < length_b


def obstacle_fields(obstacles: tuple[Obstacle, ...], road_length: float, lane_width: float) -> dict[str, np.ndarray]:
    """The state fields ``(M,)`` of the obstacle slots: ``s`` (centre, wrapped) [m], ``d`` [m], ``lane``,
    ``length`` [m], ``width`` [m]."""
    centre = np.array([o.centre for o in obstacles], dtype=np.float64) % road_length
    lane = np.array([o.lane for o in obstacles], dtype=np.int64)
    return {
        "s": centre,
        "d": lane * float(lane_width),
        "lane": lane,
        "length": np.array([o.length for o in obstacles], dtype=np.float64),
        "width": np.array([o.width for o in obstacles], dtype=np.float64),
    }


#: Default reach of the forced-merge rule (MOBIL's ``mandatory_horizon``). [m]
MERGE_HORIZON = 300.0


def lane_blocked(state, neighbours, lane: np.ndarray, n_agents: int, horizon: float = MERGE_HORIZON) -> np.ndarray:
    """bool ``(B, C)``: for CAV slots ``0 .. C-1``, ``lane`` is blocked — it does not exist, its leader there is
    an obstacle less than ``horizon`` [m] ahead, or an obstacle there overlaps the CAV's position."""
    from cavshield.env.neighbours import gather

    n_lanes = neighbours.n_lanes
    exists = (lane >= 0) & (lane < n_lanes)
    column = np.clip(lane, 0, n_lanes - 1)[..., None]
    leader = np.take_along_axis(neighbours.leader_index[:, :n_agents], column, -1)[..., 0]
    leader_gap = np.take_along_axis(neighbours.leader_gap[:, :n_agents], column, -1)[..., 0]
    follower = np.take_along_axis(neighbours.follower_index[:, :n_agents], column, -1)[..., 0]
    follower_gap = np.take_along_axis(neighbours.follower_gap[:, :n_agents], column, -1)[..., 0]
    ahead = gather(state.is_obstacle, leader, False) & (leader_gap < horizon)
    overlap = gather(state.is_obstacle, follower, False) & (follower_gap < 0)
    return ~exists | ahead | overlap


def obstacle_in_lane_ahead(
    state, lane: np.ndarray, n_agents: int, horizon: float = MERGE_HORIZON, known: np.ndarray | None = None
) -> np.ndarray:
    """bool ``(B, C)``: for CAV slots ``0 .. C-1``, some obstacle in ``lane`` (int ``(B, C)``) has its rear less
    than ``horizon`` [m] ahead of the CAV's front bumper along the ring, whatever vehicles lie between::

        lane k   [CAV]-->  [car]  [car]   [## obstacle ##]
                      |<---- gap < horizon -->|

    gap = (s_j − L_j / 2 − (s_c + L_c / 2)) mod road length; ``known`` (bool ``(B, C, N)``, optional: CAV c
    knows of slot j, :class:`cavshield.env.sensing.free_space.KnownFreeRoad` ``known``) limits it to the
    obstacles each CAV knows of."""
    c = n_agents
    front = (state.s + state.length / 2)[:, :c, None]
    rear = (state.s - state.length / 2)[:, None, :]
    gap = np.mod(rear - front, state.road_length[:, None, None])
    hit = (state.is_obstacle & state.valid)[:, None, :] & (state.lane[:, None, :] == lane[..., None]) & (gap < horizon)
    if known is not None:
        hit &= np.asarray(known, dtype=bool)
    return hit.any(-1)


def forced_merge(
    state,
    neighbours,
    n_agents: int,
    horizon: float = MERGE_HORIZON,
    known: np.ndarray | None = None,
    through_traffic: bool = False,
    known_slots: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The forced-merge rule of a CAV planner: ``(offset int64 (B, C), refuse bool (B, 3, C))``.

    ``offset`` is -1 / +1 for a CAV (not mid-change) whose own lane is blocked (:func:`lane_blocked`): the
    adjacent lane that is not, the one with the longer gap to its leader (left on a tie); 0 otherwise
    (also when both neighbours are blocked: it waits). ``refuse[b, a, c]`` is True where action ``a``
    (KL, CL, CR) would *enter* a blocked lane, so a planner never proposes moving into a closed lane.
    ``known`` (bool ``(B, C)``, optional) limits the rule to CAVs that know of the obstacle ahead (None:
    a work zone is signed and a stalled vehicle announced within ``horizon``).

    ``through_traffic``: a lane also counts as blocked where an obstacle lies within ``horizon`` ahead behind
    other vehicles (:func:`obstacle_in_lane_ahead`), so the whole queue behind it leaves, not only its
    immediate follower; ``known_slots`` (bool ``(B, C, N)``, optional) limits that part to the obstacles each
    CAV knows of, in all three lanes.
    """
    c = n_agents
    lane = state.lane[:, :c]
    free = state.target_lane[:, :c] == lane
    own = lane_blocked(state, neighbours, lane, c, horizon)
    left = lane_blocked(state, neighbours, lane - 1, c, horizon)
    right = lane_blocked(state, neighbours, lane + 1, c, horizon)
    if known is not None:
        own = own & np.asarray(known, dtype=bool)
    if through_traffic:
        own = own | obstacle_in_lane_ahead(state, lane, c, horizon, known_slots)
        left = left | obstacle_in_lane_ahead(state, lane - 1, c, horizon, known_slots)
        right = right | obstacle_in_lane_ahead(state, lane + 1, c, horizon, known_slots)
    column = np.clip(lane - 1, 0, neighbours.n_lanes - 1)[..., None]
    gap_left = np.take_along_axis(neighbours.leader_gap[:, :c], column, -1)[..., 0]
    column = np.clip(lane + 1, 0, neighbours.n_lanes - 1)[..., None]
    gap_right = np.take_along_axis(neighbours.leader_gap[:, :c], column, -1)[..., 0]
    must = free & own
    go_right = must & ~right & (left | (gap_right > gap_left))
    go_left = must & ~left & ~go_right
    offset = np.where(go_left, -1, np.where(go_right, 1, 0)).astype(np.int64)
    refuse = np.stack([np.zeros_like(left), left, right], axis=1)
    return offset, refuse
