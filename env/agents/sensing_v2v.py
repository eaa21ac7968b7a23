"""The CAVs' sensing and V2V layer of :class:`cavshield.env.agents.batched.BatchedEnv` (:class:`SensingAndV2V`).

Per control step the layer updates the V2V links (:class:`cavshield.env.sensing.v2v.V2VChannel`); per decision
it builds the observation vectors (:mod:`cavshield.env.sensing.observation`) from the CAVs' own sensing and the
messages they hold. :func:`lateral_speed` is the minimum-jerk lane change's ``d_dot`` the sensors see as yaw;
:func:`sensors_v2v_step_cost` times the layer (the figures of env/README.md, "Cost").
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cavshield.env.neighbours import Neighbours, find_neighbours
from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
from cavshield.env.sensing.observation import AgentObs, build_observation
from cavshield.env.sensing.observation_layout import ObservationConfig
from cavshield.env.sensing.sensors import detections_from_neighbours
from cavshield.env.sensing.v2v import FeatureSource, OracleFeatures, V2VChannel
from cavshield.env.simulator import SimConfig
from cavshield.env.state import TrafficState
from cavshield.env.vehicles.lane_change import minimum_jerk_rate


def lateral_speed(state: TrafficState, lane_change_duration: float, lane_width: float) -> np.ndarray:
    """``d_dot`` [m/s] ``(B, N)`` of the minimum-jerk lane change (:mod:`cavshield.env.vehicles.lane_change`), 0 when keeping lane.

    ``d(τ) = w l + w (l' - l) f(τ)`` with ``τ = elapsed / T`` gives ``d_dot = w (l' - l) f'(τ) / T``.
    """
    direction = state.target_lane - state.lane
    return (
        (lane_width / lane_change_duration)
        * direction
        * minimum_jerk_rate(state.lane_change_elapsed / lane_change_duration)
    )


class SensingAndV2V:
    """Per-control-step V2V bookkeeping of the CAVs, and the observation built from sensing + messages.

    This is the part of the full model that :mod:`cavshield.env.bench` times on top of the simulator step:
    ``layer.step(state, neighbours, rng)`` once per V2V step (reusing the simulator's
    ``StepInfo.neighbours_after``), ``layer.observe(state)`` once per decision. The processed vision
    (geometry of :func:`cavshield.env.sensing.sensors.detections_from_neighbours` + the feature source) of a V2V step is
    computed lazily and cached: for the observing CAVs at the current step, and for every send time of
    a message held by some receiver (:class:`cavshield.env.sensing.v2v.V2VChannel`'s lazy evaluation), so a sender's
    shared vision is exactly its own processed vision at the send time.
    """

    def __init__(
        self,
        config: ObservationConfig,
        batch_size: int,
        n_cav: int,
        n_lanes: int,
        lane_change_duration: float,
        lane_width: float,
        road: Any | None = None,
        feature_source: FeatureSource | None = None,
        declared_brake: float | None = None,
    ) -> None:
        self.config = config
        self.n_cav = int(n_cav)
        self.n_lanes = int(n_lanes)
        self.lane_change_duration = float(lane_change_duration)
        self.lane_width = float(lane_width)
        self.road = road
        self.feature_source = OracleFeatures(config.sensors) if feature_source is None else feature_source
        self.channel = V2VChannel(config.v2v, batch_size, n_cav, road=road, declared_brake=declared_brake)
        self._cache: dict[int, Any] = {}
        self._pending_merge: tuple[int, Any, np.ndarray] | None = None
        self._rng: np.random.Generator | None = None
        self._live: tuple[TrafficState, Neighbours] | None = None

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Forget the V2V history of ``rows`` (all when None)."""
        self.channel.reset(rows)
        if rows is None:
            self._cache.clear()

    def step(
        self, state: TrafficState, neighbours: Neighbours, rng: np.random.Generator, restart: np.ndarray | None = None
    ) -> None:
        """One V2V step at ``state`` (``restart``: redo the current step for the reset rows only)."""
        self._rng = rng
        tick = self.channel.tick
        if restart is not None and tick in self._cache:
            # Keep the running episodes' vision of this step; recompute the reset rows lazily.
            self._pending_merge = (tick, self._cache.pop(tick), np.asarray(restart, dtype=bool))
        self._live = (state, neighbours)  # before the channel step: an authentication layer signs this step's vision
        self.channel.step(state, neighbours, rng, restart=restart)
        oldest = self.channel.tick - self.channel.depth
        for old in [k for k in self._cache if k <= oldest]:
            del self._cache[old]

    def vision_at(self, tick: int):
        """The CAVs' processed vision (:class:`cavshield.env.sensing.detections.Detections`) at V2V step ``tick`` (cached)."""
        if tick in self._cache:
            return self._cache[tick]
        if tick == self.channel.tick and self._live is not None:
            state, neighbours = self._live
        else:
            state, neighbours = self.channel.history(tick)
        lateral = lateral_speed(state, self.lane_change_duration, self.lane_width)
        geometry = detections_from_neighbours(
            state, neighbours, n_egos=self.n_cav, road=self.road, lateral_speed=lateral
        )
        detections = self.feature_source(state, geometry, self._rng)
        if self._pending_merge is not None and self._pending_merge[0] == tick:
            _, old, rows = self._pending_merge
            merged = {}
            for f in dataclasses.fields(detections):
                value = getattr(detections, f.name)
                if isinstance(value, np.ndarray) and value.ndim == 3:
                    merged[f.name] = np.where(rows[:, None, None], value, getattr(old, f.name))
            detections = dataclasses.replace(detections, **merged)
            self._pending_merge = None
        self._cache[tick] = detections
        return detections

    @property
    def detections(self):
        """The CAVs' own processed vision at the current V2V step."""
        return self.vision_at(self.channel.tick)

    def observe(self, state: TrafficState, backend: str | None = None) -> AgentObs:
        """Observation of the CAVs at ``state`` (the state of the latest :meth:`step`).

        ``backend``: ``"numba"`` (one compiled pass, :func:`cavshield.env.sensing.observation.fused_observation`),
        ``"numpy"`` (:func:`cavshield.env.sensing.observation.build_observation` over :meth:`cavshield.env.sensing.v2v.V2VChannel.received`,
        the reference) or None for :data:`cavshield.env.sensing.observation.DEFAULT_BACKEND`; the two agree to float32
        round-off (tested).
        """
        from cavshield.env.sensing import observation as obs_module

        backend = obs_module.DEFAULT_BACKEND if backend is None else backend
        own = self.vision_at(self.channel.tick)
        history = self.channel.history_arrays
        if (
            backend == "numba"
            and history is not None
            and (self.channel.guard is None or not self.channel.guard.overridden().any())
        ):
            sender, age, slot, ticks, tick_index = self.channel.links()
            visions = [self.vision_at(tick) for tick in ticks]
            return obs_module.fused_observation(
                state,
                own,
                sender,
                age,
                slot,
                history,
                visions,
                tick_index,
                self.config,
                self.n_lanes,
                self.lane_change_duration,
            )
        received = self.channel.received(self.vision_at)
        return build_observation(state, own, received, self.config, self.n_lanes, self.lane_change_duration)


def sensors_v2v_step_cost(
    batch_size: int = 256,
    freeway: FreewayConfig = FreewayConfig(),
    sim: SimConfig = SimConfig(),
    observation: ObservationConfig = ObservationConfig(),
    repeats: int = 20,
    seed: int = 0,
) -> dict[str, float]:
    """Median CPU time [s] of the sensing + V2V layer on a freeway state (the figures of env/README.md, "Cost").

    Returns ``{"layer_step": CPU s per control step (history copy + V2V link update), "observe": CPU s
    per decision (own sensing, the processed vision of the held send times, V2V gather, observation
    vector), "per_control_step": layer_step + observe / decision_steps}``, medians over ``repeats``
    decision periods of the real call pattern (``decision_steps`` layer steps, then one observation).
    The neighbour table is reused (the simulator's ``StepInfo.neighbours_after``), so it is not
    included; the state is held fixed (the simulator is not part of this figure).
    """
    import time

    rng = np.random.default_rng(seed)
    state = initial_state(freeway, batch_size, rng)
    neighbours = find_neighbours(state, sim.n_lanes)
    layer = SensingAndV2V(observation, batch_size, freeway.n_cav, sim.n_lanes, sim.lane_change_duration, sim.lane_width)
    layer.reset()
    layer.step(state, neighbours, rng)

    step_times, observe_times = [], []
    for _ in range(repeats):  # the real pattern: decision_steps V2V steps, then one observation
        for _ in range(sim.decision_steps):
            start = time.process_time()
            layer.step(state, neighbours, rng)
            step_times.append(time.process_time() - start)
        start = time.process_time()
        layer.observe(state)
        observe_times.append(time.process_time() - start)
    step_s = float(np.median(step_times))
    observe_s = float(np.median(observe_times))
    return {"layer_step": step_s, "observe": observe_s, "per_control_step": step_s + observe_s / sim.decision_steps}
