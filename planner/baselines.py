"""Rule-based behaviour planners in the same framework as the learned policy.

Both read the ground-truth ``env.state`` (a :class:`cavshield.env.state.TrafficState`) and return one behaviour
action per CAV slot, ``(B, C)`` int64 in A = {KL, CL, CR}; like the learned policy's proposals these go
through the environment, i.e. through the shield Φ when the environment is shielded. Longitudinal
control is the simulator's CAV car-following controller in every case, so the baselines differ from the
learned policy only in the lane behaviour they propose.

* **IDM, keep lane** (:class:`KeepLanePolicy`): never proposes a lane change; the reference that shows
  what lane changes buy at all.
* **IDM + MOBIL** (:class:`IDMMobilPolicy`): the lane-change decision of MOBIL (Kesting, Treiber,
  Helbing, TRR 1999, 2007) exactly as the human drivers use it — :func:`cavshield.env.vehicles.mobil.mobil_decision` with
  highway-env's parameters, not re-implemented here.
* **IDM + gap acceptance** (:class:`IDMGapAcceptancePolicy`): the classic critical-gap lane-change model
  used by the paper's IDM baseline, after V. A. Butakov and P. A. Ioannou, "Personalized Driver/Vehicle
  Lane Change Models for ADAS", IEEE Trans. Vehicular Technology 64(10):4422-4431, 2015 (early access
  2014), which models a lane change as the acceptance of a lead and a lag gap in the target lane whose
  critical values grow with the relative speed (the form of Ahmed 1999 / Toledo et al. 2003):

      g_lead ≥ G_lead = max(g_lead_min, g_lead_0 + t_lead · max(0, v_ego − v_lead'))
      g_lag  ≥ G_lag  = max(g_lag_min,  g_lag_0  + t_lag  · max(0, v_lag' − v_ego))

  with bumper-to-bumper gaps to the target lane's leader (lead) and follower (lag). A CAV *wants* to
  change when its current leader is close (``gap < look_ahead``) and slower than its own desired speed
  by at least ``speed_gain``, and the target lane offers at least ``speed_gain`` more anticipated speed
  (the target leader's speed, or the desired speed when that leader is beyond ``look_ahead``). Of two
  acceptable lanes the faster is chosen, the left one on a tie (overtaking on the left).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavshield.env.neighbours import find_neighbours, gather
from cavshield.env.scenarios.obstacles import MERGE_HORIZON, forced_merge
from cavshield.env.state import TrafficState
from cavshield.env.vehicles.idm import IDMParams
from cavshield.env.vehicles.mobil import MOBILParams, mobil_decision
from cavshield.shield.actions import Behaviour


def offsets_to_actions(offset: np.ndarray) -> np.ndarray:
    """Lane offset -1 / 0 / +1 → behaviour code CL / KL / CR (lane 0 is leftmost).

    >>> offsets_to_actions(np.array([-1, 0, 1])).tolist()
    [1, 0, 2]
    """
    return np.where(offset < 0, int(Behaviour.CL), np.where(offset > 0, int(Behaviour.CR), int(Behaviour.KL)))


@dataclasses.dataclass(frozen=True)
class GapAcceptanceParams:
    """Critical-gap lane-change model parameters (module docstring; our choice of values)."""

    lead_gap_min: float = 10.0  # [m]
    """g_lead_min: smallest acceptable bumper-to-bumper gap to the target lane's leader."""
    lead_gap_base: float = 15.0  # [m]
    """g_lead_0: critical lead gap at zero closing speed."""
    lead_gap_time: float = 1.0  # [s]
    """t_lead: extra lead gap per m/s by which the ego is faster than the target leader."""
    lag_gap_min: float = 10.0  # [m]
    """g_lag_min: smallest acceptable gap to the target lane's follower."""
    lag_gap_base: float = 15.0  # [m]
    """g_lag_0: critical lag gap at zero closing speed."""
    lag_gap_time: float = 1.5  # [s]
    """t_lag: extra lag gap per m/s by which the target follower is faster than the ego."""
    look_ahead: float = 60.0  # [m]
    """A leader closer than this constrains the speed (incentive test)."""
    speed_gain: float = 1.0  # [m/s]
    """Anticipated speed advantage a lane change must bring."""
    min_speed: float = 1.0  # [m/s]
    """No lane change below this speed (as MOBIL's ``min_speed``)."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"GapAcceptanceParams.{field.name} must be a finite number >= 0, got {value!r}")


def critical_lead_gap(ego_speed: np.ndarray, lead_speed: np.ndarray, params: GapAcceptanceParams) -> np.ndarray:
    """G_lead [m] = max(g_lead_min, g_lead_0 + t_lead · max(0, v_ego − v_lead)).

    >>> float(critical_lead_gap(30.0, 20.0, GapAcceptanceParams()))  # 15 + 1.0 * 10
    25.0
    """
    return np.maximum(
        params.lead_gap_min, params.lead_gap_base + params.lead_gap_time * np.maximum(0.0, ego_speed - lead_speed)
    )


def critical_lag_gap(ego_speed: np.ndarray, lag_speed: np.ndarray, params: GapAcceptanceParams) -> np.ndarray:
    """G_lag [m] = max(g_lag_min, g_lag_0 + t_lag · max(0, v_lag − v_ego)).

    >>> float(critical_lag_gap(20.0, 30.0, GapAcceptanceParams()))  # 15 + 1.5 * 10
    30.0
    """
    return np.maximum(
        params.lag_gap_min, params.lag_gap_base + params.lag_gap_time * np.maximum(0.0, lag_speed - ego_speed)
    )


def gap_acceptance_decision(
    state: TrafficState, n_agents: int, n_lanes: int, params: GapAcceptanceParams
) -> np.ndarray:
    """Lane offset int64 ``(B, C)`` (-1 left, 0 keep, +1 right) of the gap-acceptance model for CAV slots.

    Vehicles that are absent, changing lane or slower than ``min_speed`` keep their lane.
    """
    neighbours = find_neighbours(state, n_lanes)
    slots = np.arange(n_agents)
    lane = state.lane[:, slots]
    speed = state.speed[:, slots]
    v0 = state.desired_speed[:, slots]
    may_change = state.valid[:, slots] & (state.target_lane[:, slots] == lane) & (speed >= params.min_speed)

    def column(array, k):
        return np.take_along_axis(array[:, slots], np.clip(k, 0, n_lanes - 1)[..., None], axis=-1)[..., 0]

    def anticipated_speed(k):
        lead, gap = column(neighbours.leader_index, k), column(neighbours.leader_gap, k)
        lead_speed = gather(state.speed, lead, np.inf)
        constrained = (lead >= 0) & (gap < params.look_ahead)
        return np.where(constrained, np.minimum(lead_speed, v0), v0)

    own = anticipated_speed(lane)
    wants = may_change & (own <= v0 - params.speed_gain)
    best_offset = np.zeros_like(lane)
    best_speed = own + params.speed_gain  # a change must beat the current lane by speed_gain
    for offset in (-1, 1):  # left first: on a tie the left lane (overtaking) is kept
        k = lane + offset
        exists = (k >= 0) & (k < n_lanes)
        lead, lead_gap = column(neighbours.leader_index, k), column(neighbours.leader_gap, k)
        lag, lag_gap = column(neighbours.follower_index, k), column(neighbours.follower_gap, k)
        lead_ok = (lead < 0) | (lead_gap >= critical_lead_gap(speed, gather(state.speed, lead, 0.0), params))
        lag_ok = (lag < 0) | (lag_gap >= critical_lag_gap(speed, gather(state.speed, lag, 0.0), params))
        target_speed = anticipated_speed(k)
        better = target_speed > best_speed if offset == 1 else target_speed >= best_speed
        accept = wants & exists & lead_ok & lag_ok & better
        best_offset = np.where(accept, offset, best_offset)
        best_speed = np.where(accept, target_speed, best_speed)
    return best_offset.astype(np.int64)


class IDMGapAcceptancePolicy:
    """IDM car following + critical-gap lane changes (Butakov & Ioannou 2014) for the CAVs."""

    name = "idm-gap"

    def __init__(self, n_agents: int, n_lanes: int, params: GapAcceptanceParams = GapAcceptanceParams()) -> None:
        self.n_agents, self.n_lanes, self.params = n_agents, n_lanes, params

    def reset(self, batch_size: int) -> None:
        """No internal state."""

    def act(self, env, obs, start) -> np.ndarray:
        """Actions ``(B, C)`` from the ground-truth state ``env.state``."""
        return offsets_to_actions(gap_acceptance_decision(env.state, self.n_agents, self.n_lanes, self.params))


class KeepLanePolicy:
    """IDM car following without lane changes: every CAV proposes KL."""

    name = "keep-lane"

    def __init__(self, n_agents: int, n_lanes: int) -> None:
        self.n_agents, self.n_lanes = n_agents, n_lanes

    def reset(self, batch_size: int) -> None:
        """No internal state."""

    def act(self, env, obs, start) -> np.ndarray:
        """``(B, C)`` KL codes."""
        return np.full((np.asarray(obs.mask).shape[0], self.n_agents), int(Behaviour.KL), dtype=np.int64)


class IDMMobilPolicy:
    """IDM car following + MOBIL lane changes (``cavshield.env.vehicles.mobil.mobil_decision``) for the CAVs."""

    name = "idm-mobil"

    def __init__(
        self, n_agents: int, n_lanes: int, idm: IDMParams = IDMParams(), mobil: MOBILParams = MOBILParams()
    ) -> None:
        self.n_agents, self.n_lanes, self.idm, self.mobil = n_agents, n_lanes, idm, mobil

    def reset(self, batch_size: int) -> None:
        """No internal state."""

    def act(self, env, obs, start) -> np.ndarray:
        """Actions ``(B, C)``: MOBIL's lane offset for every CAV slot, as behaviour codes."""
        state = env.state
        neighbours = find_neighbours(state, self.n_lanes)
        offset = mobil_decision(
            state, neighbours, np.arange(self.n_agents), self.n_lanes, state.desired_speed, self.idm, self.mobil
        )
        return offsets_to_actions(offset)


class ObservedMobilPolicy:
    """MOBIL on each CAV's own observation (``cavshield.planner.incentive_features.mobil_proposals``: politeness 1, Δa_th 0.5 m/s²,
    every term read from the own sensors, noise and range included): the prior of ``--policy-prior mobil``,
    and what a CAV without ground truth can run."""

    name = "obs-mobil"

    def __init__(self, n_agents: int, n_lanes: int, politeness: float = 1.0, threshold: float = 0.5) -> None:
        self.n_agents, self.n_lanes, self.politeness, self.threshold = n_agents, n_lanes, politeness, threshold

    def reset(self, batch_size: int) -> None:
        """No internal state."""

    def act(self, env, obs, start) -> np.ndarray:
        """``(B, C)`` behaviour codes from the observation alone."""
        from cavshield.planner.incentive_features import mobil_proposals

        return mobil_proposals(obs.features, self.politeness, self.threshold)


class SpeedGainPolicy:
    """The time-weighted speed-gain lane choice on each CAV's own observation
    (:func:`cavshield.planner.speed_gain.speed_gain_proposals`): a change must gain more than θ metres in the time left
    of a ``horizon``-step episode of ``decision_period`` [s] decisions, counting the followers' speeds with
    politeness 1. The prior of ``--policy-prior speed-gain``; like a time-aware learned policy it needs the
    evaluation's episode length."""

    name = "speed-gain"

    def __init__(
        self,
        n_agents: int,
        n_lanes: int,
        horizon: int = 60,
        decision_period: float = 1.0,
        threshold: float | None = None,
        politeness: float = 1.0,
    ) -> None:
        from cavshield.planner.incentive_features import EpisodeClock
        from cavshield.planner.speed_gain import DEFAULT_THRESHOLD

        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"SpeedGainPolicy: horizon must be a positive int, got {horizon!r}")
        self.n_agents, self.n_lanes, self.horizon = n_agents, n_lanes, horizon
        self.decision_period = float(decision_period)
        self.threshold = DEFAULT_THRESHOLD if threshold is None else float(threshold)
        self.politeness = float(politeness)
        self.clock = EpisodeClock()

    def reset(self, batch_size: int) -> None:
        """Episode clocks to 0."""
        self.clock.reset(batch_size)

    def act(self, env, obs, start) -> np.ndarray:
        """``(B, C)`` behaviour codes from the observation and the time left, τ = (T - t) Δt."""
        from cavshield.planner.speed_gain import speed_gain_proposals

        remaining = np.maximum(self.horizon - self.clock.tick(start), 0) * self.decision_period
        return speed_gain_proposals(
            obs.features, remaining[:, None].astype(np.float64), self.threshold, self.politeness
        )


class QuietEnding:
    """A rule policy that keeps its lane in the last ``quiet_steps`` decisions of a ``horizon``-step episode.

    The evaluated objective is a T-step episode: a lane change started near its end pays its comfort cost
    in full but has little time left to gain speed. A time-aware policy (like a learned one trained with
    ``--time-feature``) may exploit that; this wrapper gives any rule policy the same knowledge, so that the
    comparison in ``cavshield.planner.frontier`` is fair. It counts decisions since each episode's ``start``.
    """

    def __init__(self, policy, horizon: int, quiet_steps: int) -> None:
        if not 0 <= quiet_steps <= horizon:
            raise ValueError(f"QuietEnding needs 0 <= quiet_steps <= horizon, got {quiet_steps}, {horizon}")
        from cavshield.planner.incentive_features import EpisodeClock

        self.policy, self.horizon, self.quiet_steps = policy, int(horizon), int(quiet_steps)
        self.name = f"{policy.name}, KL in the last {quiet_steps} of {horizon}"
        self.clock = EpisodeClock()

    def reset(self, batch_size: int) -> None:
        """Reset the wrapped policy and the episode clocks."""
        self.policy.reset(batch_size)
        self.clock.reset(batch_size)

    def act(self, env, obs, start) -> np.ndarray:
        """The wrapped policy's actions, KL where ``t >= horizon - quiet_steps`` (t: decisions since start)."""
        episode_step = self.clock.tick(start)
        actions = np.asarray(self.policy.act(env, obs, start), dtype=np.int64)
        quiet = (episode_step >= self.horizon - self.quiet_steps)[:, None]
        return np.where(quiet, int(Behaviour.KL), actions)


class ForcedMerge:
    """A rule policy made fit for lanes that end: the forced-merge rule of
    :func:`cavshield.env.scenarios.obstacles.forced_merge` on the ground-truth state.

    A CAV whose lane is blocked ahead (an obstacle or the closed stretch of a lane within ``horizon``)
    proposes to leave it, towards the free neighbour lane with the longer gap; a proposal that would enter
    a blocked lane becomes KL; every other proposal is the wrapped policy's. Without obstacles in the
    state the wrapped policy's actions are returned unchanged. What the rule knows: a closure's position
    (a signed work zone, map knowledge) and a stalled vehicle within ``horizon`` (announced); in an
    environment with occlusion (``env.visibility``, ``BatchedEnv(shared_vision=...)``) only the obstacles the
    CAV knows of, from its own sight and, with sharing, the reports it received (``knowledge="sensed"``, the
    default).

    ``knowledge="omniscient"`` is the upper bound of what knowing the obstacles can be worth to this rule:
    every obstacle within ``horizon`` is known, hidden or not (``known=None`` of ``forced_merge``, whatever
    ``env.visibility`` has seen). In both modes the refusal to *enter* a blocked lane reads the ground truth
    (``forced_merge``'s ``refuse``), and the wrapped policy sees what it always sees (MOBIL and gap acceptance
    the ground-truth state, speed-gain the CAV's observation).

    ``reach="leader"`` (the default) applies the rule to the obstacle's immediate follower only: the CAVs
    queued behind it follow their leaders and leave when they become that follower. ``reach="lane"`` makes
    every CAV with an obstacle within ``horizon`` ahead in its lane leave, whatever vehicles lie between
    (``forced_merge(through_traffic=True)``), knowing the obstacles of ``env.visibility.known`` (own sight and
    received reports) when ``sensed``, all of them when ``omniscient``.
    """

    #: Values of ``knowledge``: what the rule knows of the obstacles ahead (class docstring).
    KNOWLEDGE = ("sensed", "omniscient")
    #: Values of ``reach``: which CAVs behind an obstacle the rule moves (class docstring).
    REACH = ("leader", "lane")

    def __init__(
        self,
        policy,
        n_agents: int,
        horizon: float = MERGE_HORIZON,
        knowledge: str = "sensed",
        reach: str = "leader",
    ) -> None:
        if knowledge not in self.KNOWLEDGE:
            raise ValueError(f"ForcedMerge.knowledge must be one of {self.KNOWLEDGE}, got {knowledge!r}")
        if reach not in self.REACH:
            raise ValueError(f"ForcedMerge.reach must be one of {self.REACH}, got {reach!r}")
        if (
            isinstance(horizon, bool)
            or not isinstance(horizon, (int, float))
            or not (math.isfinite(horizon) and horizon > 0)
        ):
            raise ValueError(f"ForcedMerge.horizon must be a finite number > 0 [m], got {horizon!r}")
        self.policy, self.n_agents, self.merge_horizon = policy, int(n_agents), float(horizon)
        self.knowledge, self.reach = knowledge, reach
        self.name = policy.name

    def __getattr__(self, name: str):
        """The wrapped policy's other attributes (``horizon``, ``params``, ...)."""
        if name == "policy":  # not set yet (e.g. during unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.policy, name)

    def reset(self, batch_size: int) -> None:
        """Reset the wrapped policy."""
        self.policy.reset(batch_size)

    def act(self, env, obs, start) -> np.ndarray:
        """The wrapped policy's actions ``(B, C)`` with the forced merge applied."""
        actions = np.asarray(self.policy.act(env, obs, start), dtype=np.int64)
        state = getattr(env, "state", None)  # a stand-in env without a traffic state: nothing to merge around
        if state is None or not state.is_obstacle.any():
            return actions
        neighbours = find_neighbours(state, env.sim.n_lanes)
        visibility = getattr(env, "visibility", None)
        omniscient = self.knowledge == "omniscient" or visibility is None
        known = None if omniscient else visibility.obstacle_ahead(state, neighbours)
        known_slots = None
        if not omniscient and self.reach == "lane":
            slots = getattr(visibility, "known", None)  # None before the first update: nothing known yet
            shape = (state.shape[0], self.n_agents, state.shape[1])
            known_slots = np.zeros(shape, bool) if slots is None else np.asarray(slots)[:, : self.n_agents]
        offset, refuse = forced_merge(
            state,
            neighbours,
            self.n_agents,
            self.merge_horizon,
            known=known,
            through_traffic=self.reach == "lane",
            known_slots=known_slots,
        )
        refused = np.take_along_axis(refuse, np.clip(actions, 0, 2)[:, None, :], 1)[:, 0]
        actions = np.where(refused, int(Behaviour.KL), actions)
        return np.where(offset != 0, offsets_to_actions(offset), actions).astype(np.int64)


#: Baseline names accepted by ``cavshield evaluate --policy``.
BASELINES = {
    "idm-gap": IDMGapAcceptancePolicy,
    "idm-mobil": IDMMobilPolicy,
    "keep-lane": KeepLanePolicy,
    "obs-mobil": ObservedMobilPolicy,
    "speed-gain": SpeedGainPolicy,
}
#: Baselines that need the evaluation's episode length (``horizon``, decisions) and ``decision_period`` [s].
TIME_AWARE_BASELINES = ("speed-gain",)


def bare_baseline(name: str, n_agents: int, n_lanes: int, horizon: int, decision_period: float = 1.0):
    """The baseline ``name`` of :data:`BASELINES` for ``n_agents`` CAV slots on ``n_lanes`` lanes, in episodes of
    ``horizon`` decisions of ``decision_period`` [s] (used by the time-aware ones), without the forced merge."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}: one of {sorted(BASELINES)}")
    if name in TIME_AWARE_BASELINES:
        return BASELINES[name](n_agents, n_lanes, horizon=int(horizon), decision_period=decision_period)
    return BASELINES[name](n_agents, n_lanes)


def build_baseline(name: str, n_agents: int, n_lanes: int, horizon: int, decision_period: float = 1.0):
    """:func:`bare_baseline` wrapped in :class:`ForcedMerge` (a no-op without obstacles): the baselines of
    ``cavshield evaluate``."""
    return ForcedMerge(bare_baseline(name, n_agents, n_lanes, horizon, decision_period), n_agents)
