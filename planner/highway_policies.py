"""Planner policies on highway-env: the speed-gain rule and trained checkpoints, on cavshield's own observation.

``cavshield evaluate --backend highway-env --policy speed-gain|RUN_DIR`` drives highway-v0's controlled
vehicle with a policy that needs cavshield's observation (the own-sensor slots, and for a checkpoint the
features it was trained with). At every decision, :class:`ObservationDecider` converts the road to the
adapter's :class:`cavshield.env.highway_env_adapter.Snapshot` (the controlled vehicle in slot 0, the only
CAV; positions along the lane, speeds along the lane, lanes and running changes), builds the 215-feature
observation of that vehicle with the simulator's own sensing layer
(:class:`cavshield.env.agents.sensing_v2v.SensingAndV2V`: sensor range, noise, the decoded slots; no V2V, as
there is no other CAV) and maps the policy's behaviour to a highway-env meta-action: CL → LANE_LEFT,
CR → LANE_RIGHT, KL → FASTER (the shield does the following, as for ``idm-mobil``).

The episode length the time-aware policies see is highway-v0's ``duration`` in decisions of
1 / ``policy_frequency`` seconds.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class ObservationDecider:
    """Picklable decision rule ``decider(env, t, params) -> meta-action`` for the adapter's episodes.

    ``policy``: ``"speed-gain"`` or a run directory / checkpoint of ``cavshield train``; ``horizon``: decisions
    per episode; ``decision_period``: seconds between decisions. Built lazily in each worker process.
    """

    def __init__(self, policy: str, horizon: int, decision_period: float, seed: int = 0) -> None:
        self.policy, self.horizon, self.decision_period, self.seed = policy, int(horizon), float(decision_period), seed
        self._planner: Any = None
        self._rng = np.random.default_rng(seed)
        self._previous = -1

    def _build(self) -> Any:
        from cavshield.planner.baselines import SpeedGainPolicy
        from cavshield.planner.evaluate import BaselinePolicy, load_policy

        if self.policy == "speed-gain":
            return BaselinePolicy(SpeedGainPolicy(1, 3, self.horizon, self.decision_period))
        planner, _ = load_policy(self.policy)
        return planner

    def observe(self, env: Any, params: Any) -> Any:
        """cavshield's observation ``AgentObs`` (B = 1, C = 1) of highway-env's controlled vehicle."""
        from cavshield.env.agents.sensing_v2v import SensingAndV2V
        from cavshield.env.highway_env_adapter import traffic_state
        from cavshield.env.sensing.observation_layout import ObservationConfig

        base = env.unwrapped
        snap, _ = traffic_state(base.road, base.controlled_vehicles[:1], params)
        layer = SensingAndV2V(
            ObservationConfig(),
            1,
            1,
            snap.neighbours.n_lanes,
            params.lane_change_duration,
            float(base.road.network.get_lane(base.vehicle.lane_index).width),
        )
        layer.reset()
        layer.step(snap.state, snap.neighbours, self._rng)
        return layer.observe(snap.state)

    def __call__(self, env: Any, t: int, params: Any) -> int:
        if self._planner is None:
            self._planner = self._build()
        start = np.array([t == 0])
        if t == 0:
            self._planner.reset(1)
            self._previous = -1
        obs = self.observe(env, params)
        prev = np.full((1, 1), self._previous, dtype=np.int64)
        behaviour = int(np.asarray(self._planner.act(None, obs, start, prev)).reshape(-1)[0])
        self._previous = behaviour
        from cavshield.env.highway_env_episodes import META_ACTION

        return META_ACTION[behaviour]
