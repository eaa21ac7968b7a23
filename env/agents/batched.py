"""Batched multi-agent array API over the simulator core, used by the planner.

::

    env = BatchedEnv(freeway=FreewayConfig(...), sim=SimConfig(...), batch_size=B, seed=0,
                     shielded=True, observation=ObservationConfig(...), reward_weight=w,
                     scenario=None)           # or "lane-drop", "trucks", "obstacle-corner"

The scenario (:mod:`cavshield.env.scenarios.registry`): ``freeway`` may be any registered scenario's
config; ``scenario="lane-drop"`` (a name) builds that scenario's config from the common fields of
``freeway`` (N, CAV ratio, ρ, lanes, lane width, shield). The state has ``n_slots`` vehicle slots (the
moving vehicles, then the scenario's stationary obstacles); the agents are always the CAV slots.
    obs = env.reset(seed=None)                    # AgentObs(features float32 (B, C, F), mask bool (B, C))
    obs, reward, terminated, truncated, info = env.step(actions)   # actions int64 (B, C) in {0, 1, 2}

``C = env.n_agents`` CAVs (vehicle slots ``0 .. C-1``, the shield's priority order), ``F = env.obs_size``
(layout: :mod:`cavshield.env.sensing.observation`).

One ``step`` is one decision period (``sim.decision_period``, default 1 s = 10 control steps of ε):

1. the actions are the CAVs' behaviour proposals (KL / CL / CR); :func:`cavshield.env.simulator.step` uses them at
   the period's first control step (the decision step) and proposes KL afterwards; a CAV in the middle
   of a lane change keeps its running CL / CR and its action is ignored;
2. every control step the shield hook maps the proposals and clips the car-following acceleration
   (``cavshield.env.safety.proven_shield.ShieldedHook`` when ``shielded``, else :class:`cavshield.env.safety.hook.Unshielded`, which
   claims no safety), and ``cavshield.env.safety.audit.audit_executed_actions`` checks what was executed against the
   exact predicate on the ground-truth state (counted in ``info["unsafe"]`` — for the unshielded
   baseline too);
3. every control step (every ``observation.v2v.period_steps`` control steps) each CAV broadcasts and
   the V2V channel (:mod:`cavshield.env.sensing.v2v`) delivers with latency and loss counted in those V2V steps; the
   processed vision in a message (:mod:`cavshield.env.sensing.sensors` through the :class:`cavshield.env.sensing.v2v.FeatureSource`) is
   the sender's at the send time, evaluated lazily when the message is read;
4. after the last control step the observation is built from the final state's sensing and the
   messages held.

Reward ``r = w v̄ + c̄`` (Han et al., AAAI-23, Eq. 6; :func:`cavshield.env.metrics.reward`, default
``w = cavshield.env.metrics.REWARD_WEIGHT`` = 0.1 s/m), with ``v̄`` (all valid vehicles, :func:`cavshield.env.metrics.average_velocity`) and ``c̄`` (Eq. 5,
:func:`cavshield.env.metrics.mean_comfort`) at every control step, averaged over the period, minus ``collision_penalty`` in a
period with a collision (0 by default; the unshielded MADDPG baseline of the paper uses a penalty).
Global: one value per episode, shared by all its agents.

``terminated`` = a collision happened in the period and ``terminate_on_collision`` is set;
``truncated`` = ``episode_steps`` decision steps reached without termination. Finished episodes are reset automatically
(their rows only, Brax-style ``np.where`` merge); the observation returned for them is the first of
the new episode, the last one of the old episode is ``info["final_obs"]`` (an :class:`AgentObs` over
the whole batch; rows that did not finish hold the returned observation).

``info`` arrays: ``time_lost`` (B,) and ``jam`` (B,) [vehicle-seconds] of the period
(:func:`cavshield.env.metrics.time_lost`, :func:`cavshield.env.metrics.jam_time`); ``executed_action`` (B, C) int64 — the behaviour the shield executed at the decision
step, or ES (3) if an emergency stop happened at any control step of the period; ``shield_changed``
(B, C) bool (Φ replaced the proposal at some control step); ``emergency`` (B, C) bool; ``unsafe`` (B, C)
int64 (control steps of the period in which the CAV executed an action or acceleration the exact
predicate rejects); ``cut_in`` (B, C) int64 (steps where the invariant was already broken by a vehicle
that holds RSS cut-in responsibility towards the CAV, :mod:`cavshield.env.safety.responsibility`; collisions
are attributed with the same pair state); ``collision`` (B,) bool; ``cav_at_fault_collision`` (B,) bool; ``mean_speed`` (B,)
[m/s]; ``comfort`` (B,); ``min_headway`` (B,) [m] (CAVs' smallest forward one-hop headway over the period); ``lane_changes`` (B, C) int64 (lane changes started);
``final_obs``; ``episode_step`` (B,) int64 (decision steps done in the returned episode).

Determinism: every random draw (initial states, hard braking, perception noise, packet loss) comes
from one ``numpy.random.Generator`` seeded by ``seed`` (or by ``reset(seed=...)``), in a fixed order,
so the same seed and actions give the same run.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.env import metrics
from cavshield.env.agents.sensing_v2v import SensingAndV2V
from cavshield.env.metrics import REWARD_WEIGHT
from cavshield.env.neighbours import Neighbours, find_neighbours
from cavshield.env.safety.hook import ShieldOutput, Unshielded
from cavshield.env.safety.responsibility import CutInResponsibility
from cavshield.env.scenarios import registry
from cavshield.env.scenarios.freeway import FreewayConfig
from cavshield.env.sensing.observation import AgentObs
from cavshield.env.sensing.observation_layout import ObservationConfig
from cavshield.env.sensing.v2v import FeatureSource
from cavshield.env.simulator import SimConfig
from cavshield.env.simulator import step as simulator_step
from cavshield.env.state import TrafficState
from cavshield.env.vehicles.cooperative import CooperativeParams, LeaderBroadcast
from cavshield.shield.actions import NUM_PROPOSABLE, Behaviour
from cavshield.shield.params import ShieldParams

_ES = int(Behaviour.ES)


def _replace_rows(state: TrafficState, rows: np.ndarray, new: TrafficState) -> TrafficState:
    """``state`` with the episodes ``rows`` (bool ``(B,)``) replaced by ``new`` (one row per True)."""
    fields = {}
    for field in dataclasses.fields(state):
        value = np.array(getattr(state, field.name), copy=True)
        value[rows] = getattr(new, field.name)
        fields[field.name] = value
    return TrafficState(**fields)


class BatchedEnv:
    """``B`` freeway episodes with ``C`` CAV agents each, stepped together (module docstring)."""

    def __init__(
        self,
        freeway: FreewayConfig = FreewayConfig(),
        sim: SimConfig = SimConfig(),
        batch_size: int = 1,
        seed: int | None = 0,
        shielded: bool = True,
        observation: ObservationConfig = ObservationConfig(),
        reward_weight: float = REWARD_WEIGHT,
        episode_steps: int = 100,
        terminate_on_collision: bool = False,
        collision_penalty: float = 0.0,
        shield_params: ShieldParams | None = None,
        feature_source: FeatureSource | None = None,
        road: Any | None = None,
        scenario: str | None = None,
        shield_config: Any = None,
        shared_vision: str | None = None,
    ) -> None:
        """Build the environment.

        Args:
            freeway: scenario (N vehicles, CAV ratio, density, lanes, ...).
            sim: simulator parameters (dt = ε, decision period, lane-change duration, ...).
            batch_size: number of independent episodes B.
            seed: seed of the environment's generator (``None``: fresh OS entropy).
            shielded: CAVs act through the proven shield (``cavshield.env.safety.proven_shield.ShieldedHook``, checked against
                ``sim``; with noisy sensors it measures its neighbours within the sensors' error bounds);
                False uses :class:`cavshield.env.safety.hook.Unshielded` (no safety claimed).
            observation: sensors, V2V and observation scaling.
            reward_weight: w in ``r = w v̄ + c̄``. [s/m]
            episode_steps: episode length in decision steps (truncation).
            terminate_on_collision: end an episode in a period with a collision.
            collision_penalty: subtracted from the reward of a period with a collision.
            shield_params: bounds of the shield and of the audit (default ``freeway.shield``, which the
                initial CAV speeds satisfy).
            feature_source: processed-vision source (default :class:`cavshield.env.sensing.v2v.OracleFeatures` with
                ``observation.sensors``).
            road: road map for the sensors' geometry (default: the scenario's road when it has curved
                sections, else the straight ring).
            scenario: a registered scenario name: its config is built from the common fields of
                ``freeway`` (None: ``freeway`` itself, any registered scenario config).
            shield_config: the shield configuration (:mod:`cavshield.shield.config`): a preset name
                (``"paper"``, ``"realistic"``), a ``.toml`` / ``.json`` file of ``cavshield verify``'s format,
                or a :class:`cavshield.shield.config.ShieldConfig`; its parameters replace ``shield_params``
                (give one of the two) and its uncertainty bounds widen the shield's boxes (the larger of
                them and the sensors' error bounds). Stored as ``self.shield_config``. The initial states are
                placed inside ``freeway.shield``'s invariant: give ``FreewayConfig(shield=...)`` the same
                parameters (``cavshield.planner.environments.make_env`` does).
            shared_vision: on a road with curves, ``"on"`` or ``"off"`` turns on line-of-sight occlusion for the
                CAVs' own sight and the shield (unknown road is not free road: Φ's phantom obstacle, Lemma L13)
                with (``"on"``) or without (``"off"``) the shared free-space and obstacle reports
                (:class:`cavshield.env.sensing.free_space.KnownFreeRoad`, kept as ``self.visibility``; rule
                policies read what each CAV knows from it); None: no occlusion. Needs ``shielded``.

        Every CAV declares its shield's b_ego in its V2V messages; with ``shielded`` the shield (and the
        audit) use a fresh declaration of a CAV leader in place of b_other (``use_declared_brake``).
        """
        if scenario is not None:
            if not isinstance(scenario, str):
                raise ValueError(f"BatchedEnv.scenario must be a scenario name or None, got {scenario!r}")
            if registry.scenario_of(freeway).name != registry.get_scenario(scenario).name:
                freeway = registry.convert(freeway, scenario)
        if not isinstance(sim, SimConfig):
            raise ValueError("BatchedEnv: sim must be a SimConfig")
        registry.scenario_of(freeway)  # ValueError unless a registered scenario's config
        if not isinstance(observation, ObservationConfig):
            raise ValueError(f"BatchedEnv.observation must be an ObservationConfig, got {observation!r}")
        if freeway.n_lanes != sim.n_lanes:
            raise ValueError(f"BatchedEnv: freeway.n_lanes ({freeway.n_lanes}) != sim.n_lanes ({sim.n_lanes})")
        if freeway.lane_width != sim.lane_width:
            raise ValueError(
                f"BatchedEnv: freeway.lane_width ({freeway.lane_width}) != sim.lane_width ({sim.lane_width})"
            )
        if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
            raise ValueError(f"BatchedEnv.batch_size must be an int >= 1, got {batch_size!r}")
        if isinstance(episode_steps, bool) or not isinstance(episode_steps, (int, np.integer)) or episode_steps < 1:
            raise ValueError(f"BatchedEnv.episode_steps must be an int >= 1, got {episode_steps!r}")
        for name, value in (("reward_weight", reward_weight), ("collision_penalty", collision_penalty)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"BatchedEnv.{name} must be a finite number, got {value!r}")
        if collision_penalty < 0:
            raise ValueError(f"BatchedEnv.collision_penalty must be >= 0, got {collision_penalty!r}")
        if road is not None and not math.isclose(
            float(getattr(road, "length", freeway.road_length)), freeway.road_length
        ):
            raise ValueError(
                f"BatchedEnv.road: its length ({road.length}) must equal the freeway ring length "
                f"({freeway.road_length})"
            )
        if sim.decision_steps % observation.v2v.period_steps != 0:
            raise ValueError(
                f"BatchedEnv: observation.v2v.period_steps ({observation.v2v.period_steps}) must "
                f"divide the decision period's {sim.decision_steps} control steps"
            )
        from cavshield.shield.config import ShieldConfig, load_shield_config

        if shield_config is not None:
            if shield_params is not None:
                raise ValueError("BatchedEnv: give shield_params or shield_config, not both")
            if not isinstance(shield_config, ShieldConfig):
                shield_config = load_shield_config(shield_config, flag="BatchedEnv.shield_config")
            shield_params = shield_config.shield
        params = freeway.shield if shield_params is None else shield_params
        if not isinstance(params, ShieldParams):
            raise ValueError(f"BatchedEnv.shield_params must be ShieldParams, got {params!r}")
        if not math.isclose(params.control_period, sim.dt) or not math.isclose(
            params.lane_change_duration, sim.lane_change_duration
        ):
            raise ValueError(
                f"BatchedEnv: shield_params.control_period / lane_change_duration "
                f"({params.control_period}, {params.lane_change_duration}) must equal sim.dt / "
                f"sim.lane_change_duration ({sim.dt}, {sim.lane_change_duration})"
            )
        self.freeway = freeway
        self.sim = sim
        self.batch_size = int(batch_size)
        self.shielded = bool(shielded)
        self.observation_config = observation
        self.reward_weight = float(reward_weight)
        self.episode_steps = int(episode_steps)
        self.terminate_on_collision = bool(terminate_on_collision)
        self.collision_penalty = float(collision_penalty)
        self.shield_params = params
        self.shield_config = ShieldConfig(shield=params) if shield_config is None else shield_config
        self.n_agents = freeway.n_cav
        self.obs_size = observation.obs_size
        self.n_vehicles = registry.n_slots(freeway)  # vehicle slots: moving vehicles + obstacles
        if road is None and freeway.road.curves:
            road = freeway.road
        self.visibility = None
        if shared_vision is not None:
            if shared_vision not in ("on", "off"):
                raise ValueError(f"BatchedEnv.shared_vision must be 'on', 'off' or None, got {shared_vision!r}")
            if not freeway.road.curves:
                raise ValueError(
                    f"BatchedEnv.shared_vision needs a road with curves (occlusion); scenario "
                    f"{registry.scenario_of(freeway).name!r} has none"
                )
            if not self.shielded:
                raise ValueError("BatchedEnv.shared_vision needs shielded=True (occlusion acts through the shield)")
            from cavshield.env.sensing.free_space import FreeSpaceConfig, KnownFreeRoad

            self.visibility = KnownFreeRoad(
                freeway.road, self.batch_size, freeway.n_cav, FreeSpaceConfig(share=shared_vision == "on")
            )
        self._noisy_shield = False
        if self.shielded:
            from cavshield.env.safety.proven_shield import ShieldedHook
            from cavshield.shield.uncertainty import UncertaintyBounds

            sensors = observation.sensors
            self._noisy_shield = sensors.noisy
            configured = self.shield_config.bounds
            self._shield_bounds = configured
            if sensors.noisy:  # the shield measures its neighbours within the own sensors' error bounds
                self._shield_bounds = UncertaintyBounds(
                    position_error=max(sensors.distance_error_bound, configured.position_error),
                    speed_error=max(sensors.speed_error_bound, configured.speed_error),
                    message_age=configured.message_age,
                )
            # replaced by a seeded noisy hook in reset()
            self.hook = ShieldedHook(params, self._shield_bounds, sim_config=sim, visibility=self.visibility)
        else:
            self.hook = Unshielded(brake_max=params.brake_ego, accel_max=params.accel_max)
        self.layer = SensingAndV2V(
            observation,
            self.batch_size,
            self.n_agents,
            sim.n_lanes,
            sim.lane_change_duration,
            sim.lane_width,
            road=road,
            feature_source=feature_source,
            declared_brake=params.brake_ego if self.shielded else None,  # only a shielded CAV can keep it
        )
        if observation.v2v.authenticate:
            from cavshield.env.sensing.authentication import protect

            protect(
                self.layer.channel,
                params,
                observation.sensors,
                sim.dt * observation.v2v.period_steps,
                self.layer.vision_at,
            )
        self._rng = np.random.default_rng(seed)
        self._state: TrafficState | None = None
        self._neighbours: Neighbours | None = None
        self._episode_step = np.zeros(self.batch_size, dtype=np.int64)
        self._last_info: dict[str, Any] | None = None
        #: Called as ``callback(state, step_info)`` after every control step (e.g. to record video frames).
        self.control_step_callback: Any | None = None

    def render(self, episode: int = 0, **options: Any) -> np.ndarray:
        """Top-down frame ``(H, W, 3)`` uint8 of one episode (:func:`cavshield.env.render.render_core`; ES and
        shield overrides of the latest step marked; ``options``: links, detections, occlusion, ...)."""
        from cavshield.env.render import render_core

        return render_core(self, episode, self._last_info if self._state is not None else None, **options)

    # ------------------------------------------------------------------------------------------------
    @property
    def state(self) -> TrafficState:
        """Current ground-truth :class:`TrafficState` (for baselines and evaluation)."""
        if self._state is None:
            raise RuntimeError("BatchedEnv.state: call reset() first")
        return self._state

    @property
    def neighbours(self) -> Neighbours:
        """Neighbour table of :attr:`state` (the renderer's V2V links and detections read it)."""
        if self._neighbours is None:
            raise RuntimeError("BatchedEnv.neighbours: call reset() first")
        return self._neighbours

    def reset(self, seed: int | None = None) -> AgentObs:
        """Start ``B`` new episodes (reseeding the generator when ``seed`` is given)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if self._noisy_shield:  # its measurement noise is seeded from the env's generator: same seed, same run
            from cavshield.env.safety.proven_shield import ShieldedHook

            self.hook = ShieldedHook(
                self.shield_params,
                self._shield_bounds,
                sim_config=self.sim,
                noise_seed=int(self._rng.integers(2**63 - 1)),
                visibility=self.visibility,
            )
        self._state = registry.initial_state(self.freeway, self.batch_size, self._rng)
        self._neighbours = find_neighbours(self._state, self.sim.n_lanes)
        self._responsibility = CutInResponsibility.start(self._state, self._neighbours, self.shield_params)
        self._episode_step[:] = 0
        self._last_info = None
        if self.visibility is not None:
            self.visibility.reset()
        self.layer.reset()
        self.layer.step(self._state, self._neighbours, self._rng)
        self._commitments = None
        if self.shielded and self.shield_params.lane_change_plans:
            from cavshield.env.sensing.commitments import CommitmentRing

            self._commitments = CommitmentRing(self.layer.channel)  # verified plans broadcast with the messages
            self._record_commitments(self._state)
        return self.layer.observe(self._state)

    def _record_commitments(self, state: TrafficState) -> None:
        """After a V2V step: what each CAV executing a verified lane-change plan broadcasts of it
        (:mod:`cavshield.env.sensing.commitments`; the followers' cooperative feed-forward, never the shield's)."""
        if self._commitments is not None:
            self._commitments.record(*self.hook.commitment_broadcast(state))

    def _broadcast(self, seconds: float) -> LeaderBroadcast:
        """What the CAVs hold from the V2V channel now, commitments included when plans run."""
        if self._commitments is None:
            return LeaderBroadcast.from_channel(self.layer.channel, seconds)
        return LeaderBroadcast.from_channel(
            self.layer.channel, seconds, commitments=self._commitments, control_period=self.sim.dt
        )

    def _validate_actions(self, actions: Any) -> np.ndarray:
        actions = np.asarray(actions)
        if actions.shape != (self.batch_size, self.n_agents):
            raise ValueError(
                f"BatchedEnv.step: actions must have shape (B, C) = "
                f"{(self.batch_size, self.n_agents)}, got {actions.shape}"
            )
        if actions.size and not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"BatchedEnv.step: actions must be integers, got dtype {actions.dtype}")
        if actions.size and (actions.min() < 0 or actions.max() >= NUM_PROPOSABLE):
            raise ValueError(f"BatchedEnv.step: actions must be in {{0, .., {NUM_PROPOSABLE - 1}}} (KL, CL, CR)")
        return actions.astype(np.int64, copy=False)

    def step(self, actions: Any) -> tuple[AgentObs, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every episode by one decision period (module docstring)."""
        from cavshield.env.safety.audit import audit_executed_actions
        from cavshield.env.safety.shield_inputs import declared_leader_brake

        if self._state is None:
            raise RuntimeError("BatchedEnv.step: call reset() first")
        actions = self._validate_actions(actions)
        b, c, n = self.batch_size, self.n_agents, self.n_vehicles
        proposed = np.zeros((b, n), dtype=np.int64)
        proposed[:, :c] = actions
        state, neighbours, rng, responsibility = self._state, self._neighbours, self._rng, self._responsibility
        n_control = self.sim.decision_steps
        comm_period = self.observation_config.v2v.period_steps

        executed = np.zeros((b, c), dtype=np.int64)
        changed = np.zeros((b, c), dtype=bool)
        emergency = np.zeros((b, c), dtype=bool)
        unsafe = np.zeros((b, c), dtype=np.int64)
        cut_in = np.zeros((b, c), dtype=np.int64)
        lane_changes = np.zeros((b, c), dtype=np.int64)
        collision = np.zeros(b, dtype=bool)
        cav_fault = np.zeros(b, dtype=bool)
        speed_sum = np.zeros(b)
        comfort_sum = np.zeros(b)
        min_headway = np.full(b, np.inf)
        lost = np.zeros(b)
        jam = np.zeros(b)
        # A cooperative CAV controller reads its leaders' accelerations from the V2V channel (feed-forward).
        # The shield reads the leaders' declared braking bounds from it (ShieldedHook.accepts_broadcast).
        cooperative = isinstance(self.sim.cav_controller, CooperativeParams)
        with_broadcast = cooperative or self.shielded
        for k in range(n_control):
            broadcast = self._broadcast(self.sim.dt * comm_period) if with_broadcast else None
            new_state, info = simulator_step(
                state,
                proposed,
                self.sim,
                rng,
                self.hook,
                neighbours=neighbours,
                broadcast=broadcast,
                responsibility=responsibility,
            )
            executed_out = ShieldOutput(
                behaviour=info.behaviour, accel=info.accel, changed=info.changed, emergency=info.emergency
            )
            declared = declared_leader_brake(state, info.neighbours, broadcast, self.shield_params)
            planned = getattr(self.hook, "planned_changes", None)  # changes started on a verified plan
            audit = audit_executed_actions(
                state,
                info.neighbours,
                executed_out,
                self.shield_params,
                declared,
                responsibility=responsibility,
                planned=planned,
            )
            unsafe += audit.unsafe[:, :c]
            cut_in += audit.cut_in[:, :c]
            if k == 0:
                executed = info.behaviour[:, :c].copy()
            changed |= info.changed[:, :c]
            emergency |= info.emergency[:, :c]
            lane_changes += info.lane_change_started[:, :c]
            # The metrics of cavshield.env.metrics that the reward and info need (a subset of step_metrics).
            speed_sum += metrics.average_velocity(new_state)
            comfort_sum += metrics.mean_comfort(new_state, info.behaviour, info.realised_accel)
            min_headway = np.minimum(min_headway, metrics.min_headway(new_state, info.neighbours_after))
            lost += metrics.time_lost(new_state, self.sim.dt)
            jam += metrics.jam_time(new_state, self.sim.dt)
            collision |= info.collision.any(axis=1)
            cav_fault |= info.cav_at_fault.any(axis=1)
            state, neighbours, responsibility = new_state, info.neighbours_after, info.responsibility
            if self.control_step_callback is not None:
                self.control_step_callback(state, info)
            if (k + 1) % comm_period == 0:  # the decision state is always a V2V step (validated)
                self.layer.step(state, neighbours, rng)
                self._record_commitments(state)
        executed = np.where(emergency, _ES, executed)
        mean_speed = speed_sum / n_control
        comfort = comfort_sum / n_control
        reward = metrics.reward(mean_speed, comfort, self.reward_weight) - self.collision_penalty * collision
        self._episode_step += 1
        terminated = collision & self.terminate_on_collision
        truncated = (self._episode_step >= self.episode_steps) & ~terminated
        obs = self.layer.observe(state)
        final_obs = obs
        done = terminated | truncated
        if done.any():
            final_obs = AgentObs(features=obs.features.copy(), mask=obs.mask.copy())
            fresh = registry.initial_state(self.freeway, int(done.sum()), rng)
            state = _replace_rows(state, done, fresh)
            neighbours = find_neighbours(state, self.sim.n_lanes)
            responsibility = responsibility.restart(state, neighbours, done)
            if self.visibility is not None:
                self.visibility.reset(done)
            self._episode_step[done] = 0
            self.layer.step(state, neighbours, rng, restart=done)
            self._record_commitments(state)
            obs = self.layer.observe(state)
        self._state, self._neighbours, self._responsibility = state, neighbours, responsibility
        info_out: dict[str, Any] = {
            "executed_action": executed,
            "shield_changed": changed,
            "emergency": emergency,
            "unsafe": unsafe,
            "cut_in": cut_in,
            "collision": collision,
            "cav_at_fault_collision": cav_fault,
            "mean_speed": mean_speed,
            "comfort": comfort,
            "min_headway": min_headway,
            "lane_changes": lane_changes,
            "time_lost": lost,
            "jam": jam,
            "final_obs": final_obs,
            "episode_step": self._episode_step.copy(),
        }
        self._last_info = info_out
        return obs, reward.astype(np.float32), terminated, truncated, info_out
