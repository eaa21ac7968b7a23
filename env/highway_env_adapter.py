"""The proven shield on highway-env: inputs from its road, an acceleration override at every simulation step,
a parameter preset that accounts for its Euler integrator, and a run-time monitor of the shield's premises.

highway-env is imported lazily (inside the functions and classes that need it); ``import cavshield.shield``
stays numpy-only. Use::

    env = shield_highway_env(gymnasium.make("highway-v0", config={"simulation_frequency": 10}))
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(action)   # info["shield"]: monitor counts

**Road and state** (:func:`traffic_state`). Supported roads: parallel straight lanes with a common origin
(``highway-v0``, ``highway-fast-v0``); lane ``k`` has its centre at lateral offset ``k w`` of lane 0's
frame, lane 0 leftmost (highway-env's and cavshield's convention). For every vehicle: ``s`` = its
longitudinal coordinate in lane 0's frame, ``d`` its lateral one; the lanes its footprint overlaps
(lateral half-extent ``|L/2 sin ψ| + |W/2 cos ψ|``, ψ the heading relative to the lane) plus the lane its
controller targets are the lanes it occupies (``lane`` = the one it leaves, ``target_lane`` = the one it
enters): a lane change is *running* as long as the footprint has not left the source lane, however long
highway-env's lateral controller takes. Gaps are bumper to bumper (:func:`cavshield.env.neighbours.find_neighbours`).

**Euler integration** (:func:`highway_params`). highway-env advances every vehicle with
``x_{k+1} = x_k + v_k dt`` and ``v_{k+1} = v_k + a_k dt`` (``Vehicle.step``), while the shield's proofs use the
exact double integrator ``p_{k+1} = p_k + v_k dt + a_k dt²/2``. The shifted position ``p = s + v dt / 2``
of an Euler vehicle moving along the lane satisfies the exact recursion *exactly*
(``s_{k+1} + v_{k+1} dt/2 = s_k + v_k dt/2 + v_k dt + a_k dt²/2``), so the adapter gives the shield every
vehicle at ``p`` instead of ``s``, with ``ε = dt = 1 / simulation_frequency`` and ``ρ = ε`` (the command
acts within the step it is given). For a controlled vehicle the shield uses the full speed ``v`` in both
``p`` and the speed: its longitudinal displacement ``v cos(ψ + β) dt <= v dt`` makes it lag the exact model
(so it is dominated, tested). For the neighbours the shield uses the speed along the lane ``v cos ψ``; that
they are no worse than its worst case (``p`` and the speed along the lane falling by at most ``b_other``
worth per step) is a *premise*, checked by the monitor. In ``p`` coordinates the shield guarantees a
headway ``> D``; in the true ones the headway differs by ``(v_e - v_l) dt / 2 >= -v_max dt / 2``, so the
preset raises ``D`` by ``v_max dt / 2`` (2 m at 10 Hz, ``v_max`` = highway-env's 40 m/s), and by
``b_ego dt² / 8`` for the last braking step (the override never commands a speed below 0: a step that
stops the vehicle travels ``v dt / 2`` in ``p``, at most ``b_ego dt² / 8`` more than braking at ``b_ego``).

**Control** (:class:`ShieldedVehicle`, highway-env's ``MDPVehicle`` with an acceleration override).
Meta-actions map to behaviours (LANE_LEFT → CL, LANE_RIGHT → CR, IDLE / FASTER / SLOWER → KL and the
target speed); a lane change starts only when Φ accepts it, and a meta lane action during a running change
is ignored (highway-env would otherwise re-target two lanes away). At every simulation step the adapter
runs the scene-level Φ for all controlled vehicles at once (priority = order in ``env.controlled_vehicles``)
and replaces the speed controller's unclipped ``KP_A (v_target - v)`` by the admissible acceleration, never
below ``-v / dt`` (no reversing).

**Monitor** (:class:`PremiseMonitor`): at every step, on the exact predicate of the *true* state, it counts
(a) controlled vehicles outside the invariant at reset (``spawn_outside_invariant``), (b) forward one-hop
neighbours whose shifted position or speed along the lane fell faster than ``b_other`` allows
(``leader_decel``), (c) cut-ins (the invariant broken by an uncontrolled vehicle moving in front), separately
from (d) shield failures: executed actions the audit rejects (``unsafe``) and crashes in which the
controlled vehicle hit a vehicle ahead in a lane it occupies with no premise violation active
(``at_fault_crashes``). :class:`ShieldedHighwayEnv`'s ``redraw_unsafe_spawns`` re-draws a reset whose
controlled vehicles start outside the invariant.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.env.neighbours import Neighbours, find_neighbours
from cavshield.env.safety.audit import audit_executed_actions
from cavshield.env.safety.hook import ShieldOutput
from cavshield.env.safety.shield_inputs import build_inputs, role_table
from cavshield.env.state import TrafficState
from cavshield.shield.actions import Behaviour
from cavshield.shield.params import ShieldParams
from cavshield.shield.priority import map_scene

_KL, _CL, _CR, _ES = (int(b) for b in Behaviour)
#: highway-env's ``Vehicle.MAX_SPEED``: the fastest any vehicle goes there. [m/s]
HIGHWAY_MAX_SPEED = 40.0
#: highway-env's ``IDMVehicle.ACC_MAX``: the clip of its IDM accelerations, both ways. [m/s^2]
HIGHWAY_ACC_MAX = 6.0
#: Headway the preset guarantees in true (Euler) coordinates, before the Euler allowance. [m]
HIGHWAY_MIN_HEADWAY = 2.0
#: Lane-change duration of the preset: about the time highway-env's lateral controller (TAU_LATERAL =
#: 0.6 s) needs to move the footprint out of the source lane. Timing only affects availability: a change
#: counts as running for as long as the footprint touches the source lane. [s]
HIGHWAY_LANE_CHANGE_DURATION = 2.0
#: Offset added to every ``s`` so that the straight road maps into a ring that never wraps. [m]
_S_OFFSET = 1.0e4
_RING_LENGTH = 1.0e7
#: Float tolerance of the monitor's premise checks. [m, m/s]
_PREMISE_TOLERANCE = 1e-6


def highway_params(simulation_frequency: float = 10.0, **overrides: Any) -> ShieldParams:
    """The shield preset for highway-env vehicles simulated at ``simulation_frequency`` [Hz] (module docstring).

    ``ε = ρ = 1 / f``; ``b_ego = b_other = a_other_max = 6 m/s²`` (IDMVehicle.ACC_MAX); ``D = 2 m +
    v_max dt / 2 + b_ego dt² / 8`` (Euler allowance); ``T_lc`` a whole number of steps near 2 s.

    >>> params = highway_params(10.0)  # 2 m + 40 m/s * 0.1 s / 2 + 6 m/s² * (0.1 s)² / 8
    >>> round(params.min_headway, 4), params.control_period, params.brake_other
    (4.0075, 0.1, 6.0)
    """
    if not (isinstance(simulation_frequency, (int, float)) and math.isfinite(simulation_frequency)):
        raise ValueError(f"highway_params: simulation_frequency must be a finite number, got {simulation_frequency!r}")
    if simulation_frequency <= 0:
        raise ValueError(f"highway_params: simulation_frequency must be > 0, got {simulation_frequency!r}")
    dt = 1.0 / simulation_frequency
    brake = HIGHWAY_ACC_MAX
    values = dict(
        control_period=dt,
        response_time=dt,
        min_headway=HIGHWAY_MIN_HEADWAY + HIGHWAY_MAX_SPEED * dt / 2 + brake * dt * dt / 8,
        brake_ego=brake,
        brake_other=brake,
        brake_normal=3.0,
        accel_max=3.0,
        accel_other_max=HIGHWAY_ACC_MAX,
        lane_change_duration=max(1, round(HIGHWAY_LANE_CHANGE_DURATION / dt)) * dt,
        follower_min_headway=HIGHWAY_MIN_HEADWAY,
    )
    values.update(overrides)
    return ShieldParams(**values)


def _lanes(road: Any) -> list[Any]:
    """The parallel straight lanes of ``road`` (lane 0 first); ValueError for another road."""
    from highway_env.road.lane import StraightLane

    graph = road.network.graph
    if len(graph) != 1 or len(next(iter(graph.values()))) != 1:
        raise ValueError("highway-env adapter: the road must be one straight section of parallel lanes (highway-v0)")
    lanes = next(iter(next(iter(graph.values())).values()))
    if not all(isinstance(lane, StraightLane) for lane in lanes):
        raise ValueError("highway-env adapter: every lane must be a StraightLane")
    ref = lanes[0]
    for k, lane in enumerate(lanes):
        s0, d0 = ref.local_coordinates(lane.start)
        if abs(lane.heading - ref.heading) > 1e-9 or abs(s0) > 1e-6 or abs(d0 - k * ref.width) > 1e-6:
            raise ValueError(f"highway-env adapter: lane {k} is not parallel to lane 0 at offset {k} * width")
    return lanes


def _lane_id(index: Any) -> int:
    return int(index[2])


@dataclasses.dataclass(frozen=True)
class Snapshot:
    """The road as the shield sees it at one step (batch of one episode, ``N`` vehicles).

    Fields:
        state: :class:`cavshield.env.state.TrafficState` in shifted coordinates ``p = s + v dt / 2``.
        neighbours: its neighbour table.
        true_s: ``(N,)`` unshifted longitudinal centre positions. [m]
        lane_speed: ``(N,)`` speed along the lane ``v cos ψ``. [m/s]
        controlled: ``(N,)`` bool, the slot is a controlled vehicle (slots ``0 .. M-1``).
        crashed: ``(N,)`` bool, highway-env's crash flag.
        keys: ``(N,)`` the vehicles' ``id()`` (slots may be re-ordered between steps).
    """

    state: TrafficState
    neighbours: Neighbours
    true_s: np.ndarray
    lane_speed: np.ndarray
    controlled: np.ndarray
    crashed: np.ndarray
    keys: tuple[int, ...]


def traffic_state(road: Any, controlled: list[Any], params: ShieldParams) -> tuple[Snapshot, list[Any]]:
    """:class:`Snapshot` of ``road`` with the ``controlled`` vehicles in slots ``0 .. M-1`` (module docstring).

    Returns the snapshot and the vehicles in slot order.
    """
    lanes = _lanes(road)
    ref, width, k = lanes[0], float(lanes[0].width), len(lanes)
    ids = {id(v) for v in controlled}
    vehicles = list(controlled) + [v for v in road.vehicles if id(v) not in ids]
    n = len(vehicles)
    pos = np.array([v.position for v in vehicles], dtype=np.float64).reshape(n, 2)
    heading = np.array([v.heading for v in vehicles], dtype=np.float64) - ref.heading
    speed = np.maximum(np.array([v.speed for v in vehicles], dtype=np.float64), 0.0)
    length = np.array([v.LENGTH for v in vehicles], dtype=np.float64)
    vwidth = np.array([v.WIDTH for v in vehicles], dtype=np.float64)
    rel = pos - np.asarray(ref.start, dtype=np.float64)
    direction = np.array([math.cos(ref.heading), math.sin(ref.heading)])
    normal = np.array([-direction[1], direction[0]])
    s = rel @ direction
    d = rel @ normal
    is_controlled = np.arange(n) < len(controlled)
    lane_speed = speed * np.cos(heading)
    used_speed = np.where(is_controlled, speed, np.maximum(lane_speed, 0.0))
    # Lanes the footprint overlaps, and the lane the controller targets.
    extent = np.abs(length / 2 * np.sin(heading)) + np.abs(vwidth / 2 * np.cos(heading))
    low = np.clip(np.floor((d - extent) / width + 0.5), 0, k - 1).astype(np.int64)
    high = np.clip(np.floor((d + extent) / width + 0.5), 0, k - 1).astype(np.int64)
    centre = np.clip(np.floor(d / width + 0.5), 0, k - 1).astype(np.int64)
    target = np.array([_lane_id(getattr(v, "target_lane_index", v.lane_index)) for v in vehicles], dtype=np.int64)
    target = np.clip(target, 0, k - 1)
    # Source: the occupied lane farthest from the target; a change runs while it differs from the target.
    source = np.where(np.abs(low - target) >= np.abs(high - target), low, high)
    # A target two lanes away (never for a shielded vehicle) counts as the neighbouring lane towards it: the
    # footprint spans at most two adjacent lanes, so those are the lanes occupied.
    target = np.where(np.abs(target - source) > 1, source + np.sign(target - source), target)
    lane = np.where(source != target, source, centre)
    target_lane = np.where(source != target, target, np.where(high != low, np.where(centre == low, high, low), lane))
    dt = params.control_period
    p = s + used_speed * dt / 2 + _S_OFFSET
    changing = target_lane != lane
    state = TrafficState(
        s=p[None],
        d=d[None],
        speed=used_speed[None],
        accel=np.zeros((1, n)),
        lane=lane[None],
        target_lane=target_lane[None],
        lane_change_elapsed=np.where(changing, dt, 0.0)[None],
        length=length[None],
        width=vwidth[None],
        desired_speed=np.array([getattr(v, "target_speed", v.speed) for v in vehicles], dtype=np.float64)[None],
        behaviour=np.where(target_lane < lane, _CL, np.where(target_lane > lane, _CR, _KL)).astype(np.int64)[None],
        is_cav=is_controlled[None],
        valid=np.ones((1, n), dtype=bool),
        road_length=np.array([_RING_LENGTH]),
        time=np.zeros(1),
    )
    snap = Snapshot(
        state=state,
        neighbours=find_neighbours(state, k),
        true_s=s,
        lane_speed=lane_speed,
        controlled=is_controlled,
        crashed=np.array([bool(v.crashed) for v in vehicles]),
        keys=tuple(id(v) for v in vehicles),
    )
    return snap, vehicles


def speed_control_accel(vehicle: Any) -> float:
    """highway-env's speed controller ``KP_A (v_target - v)`` [m/s²] (unclipped, as ``ControlledVehicle`` uses it)."""
    return float(vehicle.KP_A * (vehicle.target_speed - vehicle.speed))


class HighwayShield:
    """Φ for every controlled vehicle of a highway-env road, once per simulation step (module docstring)."""

    def __init__(self, params: ShieldParams, controlled: list[Any], road: Any) -> None:
        self.params = params
        self.controlled = controlled
        self.road = road
        self.monitor = PremiseMonitor(params)
        self._decisions: dict[int, tuple[int, float]] = {}

    def decide(self) -> None:
        """Build the snapshot, run the scene-level Φ and the monitor; store each vehicle's (behaviour, accel)."""
        active = [v for v in self.controlled if v in self.road.vehicles]
        snap, _ = traffic_state(self.road, active, self.params)
        state, neighbours = snap.state, snap.neighbours
        n, m = state.shape[1], len(active)
        proposed = np.zeros((1, n), dtype=np.int64)
        desired = np.zeros((1, n))
        for i, v in enumerate(active):
            proposed[0, i] = v.proposed
            desired[0, i] = speed_control_accel(v)
        inputs = build_inputs(state, neighbours, proposed, desired, self.params)
        # Neighbours enter with their speed along the lane (a controlled neighbour too), never more.
        _, _, index = role_table(state, neighbours)
        lane_speed = np.where(index >= 0, np.maximum(snap.lane_speed, 0.0)[np.maximum(index, 0)], 0.0)
        inputs = dataclasses.replace(
            inputs, neighbour_speed=dataclasses.replace(inputs.neighbour_speed, lo=lane_speed, hi=lane_speed)
        )
        participates = snap.controlled[None] & ~snap.crashed[None]
        scene = map_scene(
            inputs, state.s, state.length, state.road_length, self.params, participates=participates, check=False
        )
        d = scene.decision
        behaviour = np.where(participates, d.behaviour, proposed)
        speed = state.speed[0]
        accel = np.where(participates[0], np.maximum(d.accel[0], -speed / self.params.control_period), desired[0])
        output = ShieldOutput(
            behaviour=behaviour,
            accel=accel[None],
            changed=participates & d.changed,
            emergency=participates & d.emergency,
        )
        self.monitor.observe(snap, output)
        self._decisions = {id(v): (int(behaviour[0, i]), float(accel[i])) for i, v in enumerate(active[:m])}

    def decision(self, vehicle: Any) -> tuple[int, float]:
        """(behaviour, acceleration [m/s²]) of ``vehicle`` at this step (computed by the first controlled vehicle)."""
        first = next((v for v in self.road.vehicles if getattr(v, "shield", None) is self and not v.crashed), None)
        if vehicle is first or id(vehicle) not in self._decisions:
            self.decide()
        return self._decisions[id(vehicle)]


def _shielded_vehicle_class():
    from highway_env.vehicle.controller import MDPVehicle

    class _ShieldedVehicle(MDPVehicle):
        """highway-env's MDPVehicle whose lane changes and accelerations pass through the shield (module docstring)."""

        shield: HighwayShield | None = None
        proposed: int = _KL

        def act(self, action: Any = None) -> None:
            if self.crashed or self.shield is None:
                super().act(action)
                return
            if action is not None:  # a meta-action at a decision step: a proposal, applied below
                if action in ("LANE_LEFT", "LANE_RIGHT"):
                    running = _lane_id(self.target_lane_index) != _lane_id(self.lane_index)
                    self.proposed = _KL if running else (_CL if action == "LANE_LEFT" else _CR)
                    return
                self.proposed = _KL
                if action in ("FASTER", "SLOWER"):
                    MDPVehicle.act(self, action)
                return
            behaviour, accel = self.shield.decision(self)
            self.proposed = _KL  # a proposal counts at its decision step only
            if behaviour in (_CL, _CR) and _lane_id(self.target_lane_index) == _lane_id(self.lane_index):
                side = -1 if behaviour == _CL else +1
                _from, _to, lane_id = self.target_lane_index
                candidate = (_from, _to, int(np.clip(lane_id + side, 0, len(self.road.network.graph[_from][_to]) - 1)))
                self.target_lane_index = candidate
            MDPVehicle.act(self)  # steering towards the target lane, and the speed controller's command
            self.action["acceleration"] = accel

    return _ShieldedVehicle


_CLASS_CACHE: dict[str, type] = {}


def __getattr__(name: str) -> Any:
    """``ShieldedVehicle`` is built on first use (it subclasses highway-env's MDPVehicle, imported lazily)."""
    if name == "ShieldedVehicle":
        if name not in _CLASS_CACHE:
            _CLASS_CACHE[name] = _shielded_vehicle_class()
        return _CLASS_CACHE[name]
    raise AttributeError(name)


@dataclasses.dataclass
class PremiseMonitor:
    """Counts premise violations and shield failures at every step (module docstring); ``counts`` is the total."""

    params: ShieldParams
    counts: dict[str, int] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Start an episode."""
        self.counts = {
            "steps": 0,
            "spawn_outside_invariant": 0,
            "leader_decel": 0,
            "cut_in": 0,
            "outside_invariant_steps": 0,
            "unsafe": 0,
            "interventions": 0,
            "emergency": 0,
            "crashes": 0,
            "at_fault_crashes": 0,
            "crashes_after_premise_violation": 0,
        }
        self._previous: tuple[dict[int, tuple[float, float]], list[set[int]]] | None = None
        self._violated: set[int] = set()  # controlled slots with a premise violation not yet cleared
        self._crashed: set[int] = set()

    def observe(self, snap: Snapshot, output: ShieldOutput) -> None:
        """Account one step: the snapshot before it and what the shield executed."""
        state, neighbours, params = snap.state, snap.neighbours, self.params
        m = int(snap.controlled.sum())
        audit = audit_executed_actions(state, neighbours, output, params)
        outside = audit.outside_invariant[0, :m]
        c = self.counts
        if c["steps"] == 0:
            c["spawn_outside_invariant"] += int(outside.sum())
        c["steps"] += 1
        c["outside_invariant_steps"] += int(outside.sum())
        c["cut_in"] += int(audit.cut_in[0, :m].sum())
        c["unsafe"] += int(audit.unsafe[0, :m].sum())
        c["interventions"] += int(np.asarray(output.changed)[0, :m].sum())
        c["emergency"] += int(np.asarray(output.emergency)[0, :m].sum())
        # Leaders of the previous step: did they stay above the worst case (p, v falling by at most b_other)?
        dt, b = params.control_period, params.brake_other
        keys = snap.keys
        now = {keys[j]: (float(state.s[0, j]), float(state.speed[0, j])) for j in range(len(keys))}
        if self._previous is not None:
            before, leaders = self._previous
            for i, ids in enumerate(leaders[:m]):
                for key in ids:
                    if key not in before or key not in now:
                        continue
                    p0, v0 = before[key]
                    p1, v1 = now[key]
                    v_worst = max(v0 - b * dt, 0.0)
                    p_worst = p0 + (v0 * dt - b * dt * dt / 2 if v0 >= b * dt else v0 * v0 / (2 * b))
                    if v1 < v_worst - _PREMISE_TOLERANCE or p1 < p_worst - _PREMISE_TOLERANCE:
                        c["leader_decel"] += 1
                        self._violated.add(i)
        for i in np.nonzero(audit.cut_in[0, :m])[0]:
            self._violated.add(int(i))
        for i in range(m):
            if not outside[i] and i in self._violated:
                self._violated.discard(i)
        occupied = neighbours.occupies[0]
        leader_index = neighbours.leader_index[0]
        self._previous = (
            now,
            [{keys[j] for j in leader_index[i][occupied[i]] if j >= 0} for i in range(m)],
        )
        self._lead_index, self._occupied = leader_index, occupied

    def crash(self, slot: int, snap: Snapshot) -> None:
        """Classify the first crash of controlled slot ``slot`` (``snap``: the road right after it)."""
        if slot in self._crashed:
            return
        self._crashed.add(slot)
        c = self.counts
        c["crashes"] += 1
        s, lane, target = snap.true_s, snap.state.lane[0], snap.state.target_lane[0]
        others = np.nonzero(snap.crashed & (np.arange(len(s)) != slot))[0]
        if len(others) == 0:
            return
        partner = others[np.argmin(np.abs(s[others] - s[slot]))]
        ego_lanes = {int(lane[slot]), int(target[slot])}
        partner_lanes = {int(lane[partner]), int(target[partner])}
        ahead = s[partner] > s[slot]
        if ahead and ego_lanes & partner_lanes:
            if slot in self._violated:
                c["crashes_after_premise_violation"] += 1
            else:
                c["at_fault_crashes"] += 1


def shield_highway_env(env: Any, params: ShieldParams | None = None, redraw_unsafe_spawns: bool = False, **kw: Any):
    """Wrap a highway-env gymnasium env so that its controlled vehicles drive through the shield.

    ``params`` default to :func:`highway_params` at the env's ``simulation_frequency``; see
    :class:`ShieldedHighwayEnv`.
    """
    return ShieldedHighwayEnv(env, params=params, redraw_unsafe_spawns=redraw_unsafe_spawns, **kw)


def _wrapper_base():
    import gymnasium

    return gymnasium.Wrapper


class ShieldedHighwayEnv(_wrapper_base()):
    """A gymnasium wrapper: after each reset, the controlled vehicles are replaced by shielded ones.

    Args:
        env: a highway-env env (``gymnasium.make("highway-v0", ...)``) with ``DiscreteMetaAction`` or
            ``MultiAgentAction`` of it.
        params: shield parameters (default :func:`highway_params` at the env's simulation frequency, checked
            against it: ``control_period`` must equal ``1 / simulation_frequency``).
        redraw_unsafe_spawns: re-draw a reset whose controlled vehicles start outside the invariant (at most
            ``max_redraws`` times; ``info["shield"]["redraws"]`` says how many were needed).
        max_redraws: bound on the re-draws per reset.

    ``info["shield"]`` holds the :class:`PremiseMonitor` counts of the episode so far.
    """

    def __init__(
        self, env: Any, params: ShieldParams | None = None, redraw_unsafe_spawns: bool = False, max_redraws: int = 20
    ) -> None:
        super().__init__(env)
        frequency = float(env.unwrapped.config["simulation_frequency"])
        self.params = highway_params(frequency) if params is None else params
        if not isinstance(self.params, ShieldParams):
            raise ValueError(f"ShieldedHighwayEnv.params must be ShieldParams, got {self.params!r}")
        if abs(self.params.control_period * frequency - 1.0) > 1e-9:
            raise ValueError(
                f"ShieldedHighwayEnv: params.control_period ({self.params.control_period}) must be "
                f"1 / simulation_frequency ({1 / frequency})"
            )
        self.redraw_unsafe_spawns = bool(redraw_unsafe_spawns)
        self.max_redraws = int(max_redraws)
        self.shield: HighwayShield | None = None
        self.redraws = 0

    def _install(self) -> None:
        cls = __getattr__("ShieldedVehicle")
        base = self.env.unwrapped
        road = base.road
        replaced = []
        for vehicle in base.controlled_vehicles:
            new = cls(
                road,
                vehicle.position,
                vehicle.heading,
                vehicle.speed,
                target_lane_index=vehicle.target_lane_index,
                target_speed=vehicle.target_speed,
                route=vehicle.route,
                target_speeds=vehicle.target_speeds,
            )
            road.vehicles[road.vehicles.index(vehicle)] = new
            replaced.append(new)
        base.controlled_vehicles = replaced
        self.shield = HighwayShield(self.params, replaced, road)
        for vehicle in replaced:
            vehicle.shield = self.shield

    def _spawn_outside(self) -> int:
        snap, _ = traffic_state(self.shield.road, self.shield.controlled, self.params)
        m = len(self.shield.controlled)
        out = ShieldOutput(
            behaviour=np.zeros(snap.state.shape, dtype=np.int64),
            accel=np.full(snap.state.shape, -self.params.brake_ego),
            changed=np.zeros(snap.state.shape, dtype=bool),
            emergency=np.zeros(snap.state.shape, dtype=bool),
        )
        return int(audit_executed_actions(snap.state, snap.neighbours, out, self.params).outside_invariant[0, :m].sum())

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset the env, install the shielded vehicles (re-drawing unsafe spawns when asked)."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._install()
        self.redraws = 0
        while self.redraw_unsafe_spawns and self.redraws < self.max_redraws and self._spawn_outside() > 0:
            self.redraws += 1
            obs, info = self.env.reset(options=options)
            self._install()
        info = dict(info, shield=self._counts())
        return obs, info

    def _counts(self) -> dict[str, int]:
        return dict(self.shield.monitor.counts, redraws=self.redraws)

    def step(self, action: Any):
        """One decision (``policy_frequency``); the shield acts at every simulation step inside it."""
        if self.shield is None:
            raise RuntimeError("ShieldedHighwayEnv.step: call reset() first")
        obs, reward, terminated, truncated, info = self.env.step(action)
        for slot, vehicle in enumerate(self.shield.controlled):
            if vehicle.crashed:
                snap, _ = traffic_state(self.shield.road, self.shield.controlled, self.params)
                self.shield.monitor.crash(slot, snap)
        return obs, reward, terminated, truncated, dict(info, shield=self._counts())
