"""The pure, batched simulator step: one control period of every episode in a batch.

``step(state, proposed, config, rng, shield) -> (state', StepInfo)`` advances ``B`` ring-road episodes
with ``N`` vehicle slots by one control period ``dt = ε`` (default 0.1 s). Everything is vectorised
over ``(B, N)``: numpy, plus compiled numba loops (when installed) for the hot spots — neighbour
search, occupied-lane IDM, MOBIL, collisions, and steps 5-6 below — each with a bit-identical numpy
reference path (``step(..., backend="numpy")`` or ``CAVSHIELD_NO_NUMBA=1``). No Python loop runs over
vehicles. Order of operations:

1. neighbours of the current state (``cavshield.env.neighbours``; may be passed in, e.g. from the last step);
2. IDM accelerations (``cavshield.env.vehicles.idm``) of every vehicle w.r.t. the leader in each lane it occupies, the
   minimum over those lanes (highway-env's rule for vehicles mid-lane-change);
3. HDVs: clip to ``[-accel_limit, accel_limit]`` (6 m/s², highway-env's ACC_MAX); optional stochastic
   hard-braking events; MOBIL lane decisions (``cavshield.env.vehicles.mobil``) every ``mobil.decision_interval`` per
   vehicle, the phase staggered by slot index (slot ``i`` decides when ``(step + i) % I == 0``, ``I`` the
   interval in steps); simultaneous conflicting starts into the same lane are resolved below;
4. CAVs: the car-following controller ``cav_controller`` gives ``desired_accel``: IDM with its
   parameters (:class:`IDMParams`, the control case), or the cooperative law
   (:class:`cavshield.env.vehicles.cooperative.CooperativeParams`: the shield's certified gap plus a margin,
   with the leaders' V2V accelerations ``broadcast`` as feed-forward where fresh); behaviour proposals count only at *decision steps* (every ``decision_period``,
   i.e. when ``round(time / dt) % (decision_period / dt) == 0``); between decision steps the proposal is
   KL, and for a vehicle mid-lane-change it is always its running CL/CR (proposals are ignored while a
   change runs). The shield hook maps proposals and clips ``desired_accel`` — it runs every step;
5. a lane change starts where the executed behaviour is CL/CR, no change runs and the target lane
   exists (an executed CL in lane 0 or CR in the last lane is recorded as KL); HDV starts are cancelled
   when another vehicle starts into the same lane in the same step closer than ``d0 + v T`` (IDM
   jam distance plus time gap at the faster speed) — a stand-in for highway-env's abort rule;
6. exact double-integrator update (``cavshield.env.vehicles.dynamics``) with the speed limit, lateral minimum-jerk
   progress (``cavshield.env.vehicles.lane_change``), ``time += dt``;
7. collisions of the new state (``cavshield.env.safety.collision``).

Stationary obstacles (``state.is_obstacle``: stalled vehicles, debris, closed stretches of a lane; see
:mod:`cavshield.env.scenarios.obstacles`) are HDV slots that never move: their acceleration is 0 (so
speed 0 and ``s`` stay exactly as they are), they never brake hard, never decide with MOBIL and never
change lane. Every other rule treats them as vehicles — so they are leaders at speed 0 for IDM, MOBIL
(which adds its mandatory-change rules, :mod:`cavshield.env.vehicles.mobil`) and the shield hook, and
collisions with them are detected (the mover is at fault).

The input state is never written (tests mark its arrays read-only); the result is
``dataclasses.replace(state, ...)``. Randomness (hard braking only) comes from ``rng``.

Hard braking (stress tests): every HDV not already braking starts an event with probability
``hard_brake_rate * dt`` per step (a Poisson process of rate ``hard_brake_rate`` [1/s]); an event ends
with probability ``dt / hard_brake_mean_duration`` per step (geometric duration). During an event the
HDV's acceleration is ``min(IDM, -hard_brake_decel)`` and its ``behaviour`` is ES; ``hard_brake_decel``
never exceeds the HDV acceleration bound (6 m/s² = the shield's b_other).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.env.neighbours import Neighbours, find_neighbours
from cavshield.env.safety.collision import detect_collisions
from cavshield.env.safety.hook import ShieldHook, ShieldOutput
from cavshield.env.state import LANE_WIDTH, TrafficState
from cavshield.env.step_advance import ADVANCE, running_behaviour
from cavshield.env.vehicles.cooperative import CooperativeParams, LeaderBroadcast, cooperative_acceleration
from cavshield.env.vehicles.idm import IDMParams
from cavshield.env.vehicles.mobil import MOBILParams, mobil_decision
from cavshield.env.vehicles.occupied_lanes import DEFAULT_BACKEND, occupied_lane_idm
from cavshield.shield.actions import Behaviour
from cavshield.shield.params import ShieldParams

_KL, _CL, _CR, _ES = int(Behaviour.KL), int(Behaviour.CL), int(Behaviour.CR), int(Behaviour.ES)
#: Tolerance when checking that one period is an integer number of steps. []
_PERIOD_TOLERANCE = 1e-9


def _steps(period: float, dt: float) -> int:
    """``period / dt`` as an int (the caller validated the ratio)."""
    return int(round(period / dt))


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Simulator parameters (SI units); validated in ``__post_init__``."""

    dt: float = 0.1  # [s]
    """Control period ε = simulator step; the shield runs every step."""
    decision_period: float = 1.0  # [s]
    """Time between behaviour decisions of the CAVs (an integer number of steps)."""
    lane_change_duration: float = 2.0  # [s]
    """Fixed duration of a lane change (an integer number of steps)."""
    n_lanes: int = 3
    """Number of lanes K."""
    lane_width: float = LANE_WIDTH  # [m]
    """Lane width w."""
    speed_limit: float = 40.0  # [m/s]
    """Speed limit v_max of the double integrator (highway-env's Vehicle.MAX_SPEED); desired speeds are clipped to it."""
    idm: IDMParams = IDMParams()
    """IDM parameters of the human-driven vehicles (highway-env's)."""
    mobil: MOBILParams = MOBILParams()
    """MOBIL parameters of the human-driven vehicles (highway-env's)."""
    cav_controller: IDMParams | CooperativeParams = IDMParams()
    """Car-following controller of the CAVs, its output clipped by the shield hook: IDM (:class:`IDMParams`,
    the control case and the library default) or the cooperative law (:class:`CooperativeParams`)."""
    hdv_lane_changes: bool = True
    """HDVs change lane with MOBIL (False: they keep their lane)."""
    hard_brake_rate: float = 0.0  # [1/s]
    """Rate of stochastic hard-braking events per HDV (0 disables them)."""
    hard_brake_decel: float = 6.0  # [m/s^2]
    """Deceleration during a hard-braking event (<= idm.accel_limit, the shield's b_other)."""
    hard_brake_mean_duration: float = 2.0  # [s]
    """Mean duration of a hard-braking event."""
    actuation_delay: float = 0.0  # [s]
    """δ: a CAV's commanded acceleration acts δ / dt steps later (a command pipeline per CAV,
    :mod:`cavshield.env.vehicles.actuation`; ``step`` then needs its ``actuation``); an integer multiple of
    ``dt`` (a rounded-up pipeline would be a longer delay than the shield is told). 0: immediate."""

    def __post_init__(self) -> None:
        numbers = (
            "dt",
            "decision_period",
            "lane_change_duration",
            "lane_width",
            "speed_limit",
            "hard_brake_rate",
            "hard_brake_decel",
            "hard_brake_mean_duration",
            "actuation_delay",
        )
        for name in numbers:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"SimConfig.{name} must be a finite number, got {value!r}")
        for name in (
            "dt",
            "decision_period",
            "lane_change_duration",
            "lane_width",
            "speed_limit",
            "hard_brake_decel",
            "hard_brake_mean_duration",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"SimConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.actuation_delay < 0:
            raise ValueError(f"SimConfig.actuation_delay must be >= 0, got {self.actuation_delay!r}")
        delay_ratio = self.actuation_delay / self.dt  # m = round(δ / dt) must be δ itself, not a longer delay
        if abs(delay_ratio - round(delay_ratio)) > 1e-6 * max(1.0, delay_ratio):
            raise ValueError(
                f"SimConfig.actuation_delay ({self.actuation_delay} s) must be an integer multiple of dt ({self.dt} s)"
            )
        if self.hard_brake_rate < 0:
            raise ValueError(f"SimConfig.hard_brake_rate must be >= 0, got {self.hard_brake_rate!r}")
        if isinstance(self.n_lanes, bool) or not isinstance(self.n_lanes, int) or self.n_lanes < 1:
            raise ValueError(f"SimConfig.n_lanes must be an int >= 1, got {self.n_lanes!r}")
        if not isinstance(self.idm, IDMParams):
            raise ValueError("SimConfig.idm must be IDMParams")
        if not isinstance(self.cav_controller, (IDMParams, CooperativeParams)):
            raise ValueError(
                "SimConfig.cav_controller must be IDMParams or CooperativeParams, "
                f"got {type(self.cav_controller).__name__}"
            )
        if not isinstance(self.mobil, MOBILParams):
            raise ValueError("SimConfig.mobil must be MOBILParams")
        if not isinstance(self.hdv_lane_changes, bool):
            raise ValueError(f"SimConfig.hdv_lane_changes must be a bool, got {self.hdv_lane_changes!r}")
        for name, period in (
            ("decision_period", self.decision_period),
            ("lane_change_duration", self.lane_change_duration),
            ("mobil.decision_interval", self.mobil.decision_interval),
        ):
            ratio = period / self.dt
            if ratio < 1 - _PERIOD_TOLERANCE or abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio):
                raise ValueError(
                    f"SimConfig.{name} ({period} s) must be a positive integer multiple of dt ({self.dt} s)"
                )
        if self.hard_brake_decel > self.idm.accel_limit:
            raise ValueError(
                f"SimConfig.hard_brake_decel ({self.hard_brake_decel}) must not exceed the "
                f"HDV acceleration bound idm.accel_limit ({self.idm.accel_limit}) = b_other"
            )
        if self.hard_brake_rate * self.dt > 1:
            raise ValueError(f"SimConfig.hard_brake_rate * dt must be <= 1, got {self.hard_brake_rate * self.dt}")

    @property
    def decision_steps(self) -> int:
        """Control steps per CAV decision period."""
        return _steps(self.decision_period, self.dt)

    @property
    def actuation_delay_steps(self) -> int:
        """m = round(actuation_delay / dt): length of each CAV's command pipeline."""
        return int(round(self.actuation_delay / self.dt))

    @property
    def lane_change_steps(self) -> int:
        """Control steps per lane change."""
        return _steps(self.lane_change_duration, self.dt)


@dataclasses.dataclass(frozen=True)
class StepInfo:
    """What happened during one control step; arrays ``(B, N)`` unless noted.

    Fields:
        behaviour: int64, executed behaviour of every vehicle (CAVs: the hook's, sanitised; HDVs:
            KL / running CL, CR / ES during a hard-braking event).
        accel: float64, acceleration held during the step. [m/s^2]
        changed: bool, the hook replaced the CAV's proposal (False for HDVs).
        emergency: bool, the CAV executed ES (False for HDVs).
        proposed: int64, the proposal passed to the hook (after the decision-step / running-change rule).
        desired_accel: float64, the car-following controller's acceleration passed to the hook. [m/s^2]
        shield_output: the hook's raw :class:`ShieldOutput`.
        neighbours: neighbour table of the state *before* the step (the one the hook saw).
        neighbours_after: neighbour table of the returned state (pass it to the next ``step``).
        collision: bool, footprint overlaps another vehicle after the step.
        at_fault: bool, at fault in a collision (``cavshield.env.safety.collision``).
        cav_at_fault: bool, a CAV at fault in a collision.
        lane_change_started: bool, a lane change started in this step.
        lane_change_completed: bool, a lane change completed in this step.
        hard_braking: bool, the HDV is in a hard-braking event.
        realised_accel: float64, (v' - v) / dt (differs from ``accel`` when the speed clamps). [m/s^2]
        decision_step: bool ``(B,)``, CAV proposals were taken into account in this step.
        responsibility: the RSS cut-in responsibility after the step
            (:class:`cavshield.env.safety.responsibility.CutInResponsibility`), None unless ``step`` got one.
        actuation: the CAVs' command pipeline after the step
            (:class:`cavshield.env.vehicles.actuation.ActuationPipeline`), None unless ``step`` got one. With a
            delay, ``accel`` is what acted (a command issued earlier); ``shield_output.accel`` what was commanded.
    """

    behaviour: np.ndarray
    accel: np.ndarray
    changed: np.ndarray
    emergency: np.ndarray
    proposed: np.ndarray
    desired_accel: np.ndarray
    shield_output: ShieldOutput
    neighbours: Neighbours
    neighbours_after: Neighbours
    collision: np.ndarray
    at_fault: np.ndarray
    cav_at_fault: np.ndarray
    lane_change_started: np.ndarray
    lane_change_completed: np.ndarray
    hard_braking: np.ndarray
    realised_accel: np.ndarray
    decision_step: np.ndarray
    responsibility: Any = None
    actuation: Any = None


def _validate_inputs(state: TrafficState, proposed: np.ndarray, config: SimConfig) -> np.ndarray:
    proposed = np.asarray(proposed)
    if proposed.shape != state.shape:
        raise ValueError(f"step: proposed must have the state's shape {state.shape}, got {proposed.shape}")
    if not np.issubdtype(proposed.dtype, np.integer):
        raise ValueError(f"step: proposed must hold integer behaviour codes, got dtype {proposed.dtype}")
    bad = state.is_cav & state.valid & ((proposed < _KL) | (proposed > _ES))
    if bad.any():
        raise ValueError(f"step: proposed holds codes outside Behaviour (0..3): {np.unique(proposed[bad])}")
    lanes_bad = state.valid & (
        (state.lane < 0)
        | (state.lane >= config.n_lanes)
        | (state.target_lane < 0)
        | (state.target_lane >= config.n_lanes)
    )
    if lanes_bad.any():
        raise ValueError(f"step: state.lane / target_lane outside 0..{config.n_lanes - 1}")
    return proposed.astype(np.int64, copy=False)


def _hdv_mobil_starts(
    state: TrafficState,
    neighbours: Neighbours,
    config: SimConfig,
    step_index: np.ndarray,
    desired_speed: np.ndarray,
    eligible: np.ndarray,
    backend: str | None = None,
) -> np.ndarray:
    """int64 ``(B, N)`` lane offset started by MOBIL in this step (only the slots whose phase is due)."""
    batch, n_vehicles = state.shape
    interval = _steps(config.mobil.decision_interval, config.dt)
    n_due = -(-n_vehicles // interval)  # ceil(N / I) slots share each phase
    first = np.mod(-step_index, interval)  # (B,): slot i is due when (step + i) % I == 0
    slots = first[:, None] + interval * np.arange(n_due)[None, :]  # (B, M)
    in_range = slots < n_vehicles
    slots_c = np.minimum(slots, n_vehicles - 1)
    offset = mobil_decision(
        state, neighbours, slots_c, config.n_lanes, desired_speed, config.idm, config.mobil, backend=backend
    )
    offset = np.where(in_range & np.take_along_axis(eligible, slots_c, 1), offset, 0)
    out = np.zeros((batch, n_vehicles + 1), dtype=np.int64)  # last column absorbs out-of-range slots
    np.put_along_axis(out, np.where(in_range, slots, n_vehicles), offset, axis=1)
    return out[:, :n_vehicles]


def step(
    state: TrafficState,
    proposed: np.ndarray,
    config: SimConfig,
    rng: np.random.Generator,
    shield: ShieldHook,
    neighbours: Neighbours | None = None,
    backend: str | None = None,
    broadcast: LeaderBroadcast | None = None,
    scripted: Any = None,
    responsibility: Any = None,
    actuation: Any = None,
) -> tuple[TrafficState, StepInfo]:
    """Advance every episode by one control period (module docstring). Pure: ``state`` is not modified.

    Args:
        state: current state (CAV slots ``0 .. n_cav-1`` by convention; only ``is_cav`` matters here).
        proposed: int ``(B, N)`` behaviour proposals (``Behaviour`` codes; HDV entries are ignored).
        config: :class:`SimConfig`.
        rng: generator for the stochastic hard-braking events (unused when the rate is 0).
        shield: the :class:`cavshield.env.safety.hook.ShieldHook` applied to the CAVs.
        neighbours: optional neighbour table of ``state`` (``StepInfo.neighbours_after`` of the previous
            step) to skip recomputing it; it must belong to this very state.
        backend: ``"numba"`` (compiled kernels), ``"numpy"`` (the pure-numpy reference path) or None
            (:data:`DEFAULT_BACKEND`); both give identical results (tested).
        broadcast: the leaders' V2V accelerations held by the CAVs (e.g.
            ``LeaderBroadcast.from_channel(channel, dt)``), used by a cooperative ``cav_controller`` as
            feed-forward; None: no V2V, the cooperative law follows with its own sensors only. IDM ignores it.
            A hook with ``accepts_broadcast`` (``ShieldedHook``) gets it too: the leaders' declared braking bounds.
        scripted: optional :class:`cavshield.env.vehicles.scripted.ScriptedDrivers`: overrides the acceleration
            (clipped to the HDV bounds ``[-idm.accel_limit, idm.accel_comfort]``; NaN keeps it) and lane-change starts of
            the HDVs it selects, after IDM / MOBIL / hard braking (adversarial drivers).
        responsibility: optional :class:`cavshield.env.safety.responsibility.CutInResponsibility` of ``state``:
            collisions are attributed with the RSS cut-in rule and ``StepInfo.responsibility`` is its update
            (its inherited and revealed pairs excuse a braking follower; a CAV brakes when its command does).
        actuation: the CAVs' :class:`cavshield.env.vehicles.actuation.ActuationPipeline` (``(B, N, m)``,
            m = ``config.actuation_delay_steps``; required when m > 0): the CAVs apply its oldest command and
            the hook's command joins it (``StepInfo.actuation``). None with m = 0: commands act at once.

    Returns:
        ``(new_state, info)``.
    """
    backend = DEFAULT_BACKEND if backend is None else backend
    if backend not in ("numba", "numpy"):
        raise ValueError(f"step: backend must be 'numba' or 'numpy', got {backend!r}")
    proposed = _validate_inputs(state, proposed, config)
    if neighbours is None:
        neighbours = find_neighbours(state, config.n_lanes, backend=backend)
    dt = config.dt
    is_cav, valid = state.is_cav, state.valid
    hdv = valid & ~is_cav
    obstacle = state.is_obstacle & valid
    if not obstacle.any():
        obstacle = None  # the common case: no obstacle rule costs anything
    step_index = np.rint(state.time / dt).astype(np.int64)  # (B,)
    desired_speed = np.minimum(state.desired_speed, config.speed_limit)
    changing = state.target_lane != state.lane

    # --- human drivers: IDM (+ hard braking) and MOBIL ------------------------------------------------
    idm_raw = occupied_lane_idm(state, neighbours, desired_speed, config.idm, backend=backend)
    hdv_accel = np.clip(idm_raw, -config.idm.accel_limit, config.idm.accel_limit)
    braking = hdv & (state.behaviour == _ES)
    if config.hard_brake_rate > 0:
        draws = rng.random((2,) + state.shape)
        starts = hdv & ~braking & (draws[0] < config.hard_brake_rate * dt)
        ends = braking & (draws[1] < dt / config.hard_brake_mean_duration)
        braking = (braking & ~ends) | starts
    if obstacle is not None:  # obstacles stand still: a = 0 from speed 0
        braking = braking & ~obstacle
    hdv_accel = np.where(braking, np.minimum(hdv_accel, -config.hard_brake_decel), hdv_accel)
    if obstacle is not None:
        hdv_accel = np.where(obstacle, 0.0, hdv_accel)
    if config.hdv_lane_changes:
        eligible = hdv & ~braking & ~changing
        if obstacle is not None:
            eligible = eligible & ~obstacle
        hdv_offset = _hdv_mobil_starts(state, neighbours, config, step_index, desired_speed, eligible, backend)
    else:
        hdv_offset = np.zeros(state.shape, dtype=np.int64)
    if scripted is not None:  # adversarial human drivers (cavshield.env.vehicles.scripted)
        command = scripted(state, neighbours, config)
        on = hdv & command.active
        limits = (-config.idm.accel_limit, config.idm.accel_comfort)
        hdv_accel = np.where(on & ~np.isnan(command.accel), np.clip(command.accel, *limits), hdv_accel)
        hdv_offset = np.where(on & ~changing, command.lane_offset, np.where(on, 0, hdv_offset)).astype(np.int64)

    # --- CAVs: car following through the shield hook ---------------------------------------------------
    if isinstance(config.cav_controller, CooperativeParams):
        desired_accel = cooperative_acceleration(
            state, neighbours, desired_speed, config.cav_controller, dt, broadcast=broadcast
        )
    elif config.cav_controller == config.idm:
        desired_accel = idm_raw
    else:
        desired_accel = occupied_lane_idm(state, neighbours, desired_speed, config.cav_controller, backend=backend)
    desired_accel = np.where(is_cav & valid, desired_accel, 0.0)
    decision = (np.mod(step_index, config.decision_steps) == 0)[:, None]
    hook_proposed = np.where(changing, running_behaviour(state), np.where(decision, proposed, _KL))
    hook_proposed = np.where(is_cav & valid, hook_proposed, _KL).astype(np.int64)
    if broadcast is not None and getattr(shield, "accepts_broadcast", False):  # declared leader bounds
        output = shield(state, neighbours, hook_proposed, desired_accel, broadcast=broadcast)
    else:
        output = shield(state, neighbours, hook_proposed, desired_accel)
    for field in ("behaviour", "accel", "changed", "emergency"):
        if np.shape(getattr(output, field)) != state.shape:
            raise ValueError(f"step: shield output {field} must have shape {state.shape}")
    commanded = output
    if actuation is not None or config.actuation_delay_steps > 0:  # the command pipeline (actuation delay)
        if actuation is None or actuation.steps != config.actuation_delay_steps:
            raise ValueError(
                f"step: SimConfig.actuation_delay = {config.actuation_delay} s needs actuation, an "
                f"ActuationPipeline of {config.actuation_delay_steps} steps"
            )
        applied, actuation = actuation.push(np.where(is_cav & valid, output.accel, 0.0))
        output = dataclasses.replace(output, accel=np.where(is_cav & valid, applied, output.accel))
    advanced = ADVANCE[backend](state, output, hdv_accel, braking, hdv_offset, config)
    s_new, d, speed_new, accel, lane, target_lane, elapsed, behaviour, started, completed = advanced
    cav_mask = is_cav & valid
    new_state = dataclasses.replace(
        state,
        s=s_new,
        d=d,
        speed=speed_new,
        accel=accel,
        lane=lane,
        target_lane=target_lane,
        lane_change_elapsed=elapsed,
        behaviour=behaviour,
        time=state.time + dt,
    )
    neighbours_after = find_neighbours(new_state, config.n_lanes, backend=backend)
    fault: dict[str, Any] = {}
    if responsibility is not None:
        from cavshield.env.safety.responsibility import proper_response

        seen = np.clip(new_state.target_lane, 0, config.n_lanes - 1)[..., None]  # target-lane leader at the decision
        chosen = np.take_along_axis(neighbours.leader_index, seen, -1)[..., 0]
        responsibility = responsibility.update(new_state, neighbours_after, started & valid, chosen=chosen)
        # A CAV whose command brakes responds properly while its actuator still applies older commands (delay).
        proper = proper_response(accel) | (cav_mask & proper_response(commanded.accel))
        excused = responsibility.inherited
        if responsibility.revealed is not None:
            excused = excused | responsibility.revealed
        moved = np.mod(s_new - state.s, state.road_length[:, None])  # distance covered in the step (ring)
        fault = {
            "responsible": responsibility.responsible,
            "proper": proper,
            "excused": excused,
            "mean_speed": moved / dt,
        }
    collisions = detect_collisions(new_state, neighbours_after, config.lane_width, backend=backend, **fault)
    info = StepInfo(
        behaviour=behaviour,
        accel=accel,
        changed=np.asarray(output.changed, dtype=bool) & cav_mask,
        emergency=np.asarray(output.emergency, dtype=bool) & cav_mask,
        proposed=hook_proposed,
        desired_accel=desired_accel,
        shield_output=commanded,
        neighbours=neighbours,
        neighbours_after=neighbours_after,
        collision=collisions.collided,
        at_fault=collisions.at_fault,
        cav_at_fault=collisions.cav_at_fault,
        lane_change_started=started & valid,
        lane_change_completed=completed & valid,
        hard_braking=braking,
        realised_accel=(speed_new - state.speed) / dt,
        decision_step=decision[:, 0].copy(),
        responsibility=responsibility,
        actuation=actuation,
    )
    return new_state, info


def bounded_hdv_sim_config(params: ShieldParams, n_lanes: int, cooperative: bool) -> SimConfig:
    """The simulator of the closed-loop campaigns and studies: ``params``' control period and lane-change
    duration, HDVs whose IDM brakes and accelerates no harder than the shield assumes of other vehicles (a_max ≤ b_other,
    comfort ≤ a_other_max), no random hard braking (the campaigns script their adversaries), CAVs following
    with the cooperative law (``cooperative``) or the HDVs' IDM."""
    limit = min(IDMParams().accel_limit, params.brake_other)
    idm = dataclasses.replace(
        IDMParams(), accel_limit=limit, accel_comfort=min(IDMParams().accel_comfort, params.accel_other_max, limit)
    )
    return SimConfig(
        dt=params.control_period,
        lane_change_duration=params.lane_change_duration,
        n_lanes=n_lanes,
        idm=idm,
        cav_controller=CooperativeParams(shield=params) if cooperative else IDMParams(),
        hard_brake_rate=0.0,
        hard_brake_decel=limit,
    )
