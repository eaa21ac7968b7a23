"""Planner policies on highway-env through the adapter, on cavshield's observation of the controlled vehicle."""

from __future__ import annotations

import pytest

pytest.importorskip("highway_env")
import gymnasium  # noqa: E402
import highway_env  # noqa: E402, F401

from cavshield.env import highway_env_adapter as hw  # noqa: E402
from cavshield.env import highway_env_episodes as episodes  # noqa: E402
from cavshield.env.sensing.observation_layout import ObservationConfig, OwnFeature
from cavshield.planner.highway_policies import ObservationDecider  # noqa: E402

FAST = {"lanes_count": 3, "vehicles_count": 12, "simulation_frequency": 10, "policy_frequency": 1, "duration": 4}


def test_observation_of_the_controlled_vehicle_is_cavshields():
    """The decider's observation holds the controlled vehicle's speed along the lane and its lane, scaled as in
    cavshield's own observation, and the speed-gain rule's answer is a valid meta-action."""
    env = hw.shield_highway_env(gymnasium.make("highway-v0", config=FAST))
    env.reset(seed=3)
    params = hw.highway_params(10.0)
    decider = ObservationDecider("speed-gain", horizon=4, decision_period=1.0)
    obs = decider.observe(env, params)
    assert obs.features.shape == (1, 1, ObservationConfig().obs_size) and bool(obs.mask[0, 0])
    snap, _ = hw.traffic_state(env.unwrapped.road, env.unwrapped.controlled_vehicles[:1], params)
    scale = ObservationConfig().speed_scale
    assert obs.features[0, 0, OwnFeature.SPEED] == pytest.approx(snap.state.speed[0, 0] / scale, abs=0.02)
    assert decider(env, 0, params) in set(episodes.META_ACTION.values())


def test_speed_gain_episode_through_the_shield_has_no_at_fault_crash():
    """A short shielded highway-v0 episode of the speed-gain rule: no at-fault crash, no unsafe action."""
    decider = ObservationDecider("speed-gain", horizon=8, decision_period=1.0)
    result = episodes.run_highway_episode("speed-gain", 0, shielded=True, config={"duration": 8}, decider=decider)
    assert result["at_fault"] == 0 and result["unsafe"] == 0 and result["decisions"] >= 1
