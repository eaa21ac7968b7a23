"""The scenarios through every entry point: metrics, the batched and PettingZoo envs, simulate's CLI, the rule
policies' forced merge, train / evaluate and the verification run's falsification episodes."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.metrics import FirstKnowledge, average_velocity, jam_time, own_sensor_knowledge, time_lost
from cavshield.env.neighbours import find_neighbours
from cavshield.env.scenarios import registry
from cavshield.env.scenarios.freeway import FreewayConfig
from cavshield.env.scenarios.lane_drop import LaneDropConfig
from cavshield.shield.actions import Behaviour
from tests.env._states import make_state
from tests.env.scenarios.test_obstacles import closure_scene, with_obstacles

KL, CL, CR = int(Behaviour.KL), int(Behaviour.CL), int(Behaviour.CR)


# ----- metrics --------------------------------------------------------------------------------------------------
def test_obstacles_are_not_vehicles_of_the_metrics():
    """Average velocity, time lost and jam count the moving vehicles only (an obstacle's speed 0 is no jam)."""
    state = make_state([[0.0, 100.0, 300.0]], [[0, 0, 1]], speed=[[20.0, 4.0, 0.0]], desired_speed=[[20.0, 40.0, 1.0]])
    state = with_obstacles(state, [[False, False, True]])
    assert average_velocity(state)[0] == pytest.approx(12.0)  # (20 + 4) / 2
    assert time_lost(state, 0.1)[0] == pytest.approx(0.1 * (1 - 4.0 / 40.0))  # 0 for the first, 0.09 for the second
    assert jam_time(state, 0.1)[0] == pytest.approx(0.1)  # the 4 m/s vehicle only


def test_first_knowledge_records_the_distance_when_first_seen():
    """A CAV driving at 20 m/s towards a stalled car 200 m ahead first sees it when its near end is within the 100 m
    range; the recorded distance stays the first one; a second source is kept apart."""
    state = make_state([[0.0, 207.5]], [[0, 0]], speed=[[20.0, 0.0]], is_cav=[[True, False]], readonly=False)
    state = with_obstacles(state, [[False, True]])
    knowledge = FirstKnowledge(1, 1, 2, sources=("own", "shared"))
    seen_at = None
    for t in range(100):
        moved = dataclasses.replace(state, s=state.s + np.array([[20.0 * 0.1 * t, 0.0]]))
        known = own_sensor_knowledge(moved, find_neighbours(moved, 3), 1)
        if seen_at is None and known[0, 0, 1]:
            seen_at = t
        knowledge.update(moved, known, "own")
    summary = knowledge.summary()
    # gap at step t: 207.5 - 2.5 - 2.5 - 2 t = 202.5 - 2t; near end within 100 m of the CAV centre: 202.5 - 2t + 2.5 <= 100
    assert seen_at == 53 and summary["first_known_own_m"][0] == pytest.approx(202.5 - 2 * 53)
    assert summary["known_own"][0] == 1.0 and np.isnan(summary["first_known_shared_m"][0])
    with pytest.raises(ValueError, match="source"):
        knowledge.update(state, known, "radio")


def test_first_knowledge_counts_the_first_approach_only():
    """On a 1000 m ring a CAV that always 'knows' the obstacle records, on its first approach, the distance at the
    start (a lower bound) and nothing on later laps; a CAV starting just past the obstacle first approaches it a lap
    later and records the distance when it starts knowing then; the fraction counts first approaches."""
    state = make_state([[0.0, 600.0, 507.5]], [[0, 1, 0]], speed=[[0.0, 0.0, 0.0]], is_cav=[[True, True, False]])
    state = with_obstacles(state, [[False, False, True]])
    knowledge = FirstKnowledge(1, 2, 3)
    for t in range(150):  # 20 m per step: 3 km, three laps
        moved = dataclasses.replace(state, s=np.mod(state.s + np.array([[20.0 * t, 20.0 * t, 0.0]]), 1000.0))
        known = np.zeros((1, 2, 3), dtype=bool)
        known[0, 0, 2] = True  # CAV 0 knows from the start
        known[0, 1, 2] = t >= 30  # CAV 1 learns it at step 30 (at s = 1200 = 200 m: 302.5 m upstream)
        knowledge.update(moved, known)
    summary = knowledge.summary()
    # CAV 0: front 2.5, obstacle rear 505: 502.5 m ahead wraps to -497.5 in [-L/2, L/2) (behind), so its first
    # approach starts one step later, 482.5 m upstream; CAV 1 learns it 302.5 m upstream, on its first approach
    first_cav0 = 505.0 - 2.5 - 20.0
    first_cav1 = 505.0 - (200.0 + 2.5)
    assert summary["first_known_own_m"][0] == pytest.approx((first_cav0 + first_cav1) / 2)
    assert summary["known_own"][0] == pytest.approx(1.0)


# ----- the batched and PettingZoo envs --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["lane-drop", "trucks", "obstacle-corner"])
def test_batched_env_runs_every_scenario(name):
    """BatchedEnv(scenario=name) builds the scenario from the freeway fields, steps with the obstacle slots and
    reports time lost and jam; the audit stays clean."""
    env = BatchedEnv(FreewayConfig(n_vehicles=30, cav_ratio=0.4), batch_size=2, seed=0, scenario=name)
    assert registry.scenario_of(env.freeway).name == name and env.freeway.cav_ratio == 0.4
    assert env.n_agents == 12 and env.n_vehicles == registry.n_slots(env.freeway)
    obs = env.reset()
    assert obs.features.shape == (2, 12, env.obs_size)
    for _ in range(3):
        obs, reward, _, _, info = env.step(np.random.default_rng(0).integers(0, 3, (2, 12)))
    assert info["time_lost"].shape == (2,) and np.all(info["time_lost"] > 0) and info["jam"].shape == (2,)
    assert not info["unsafe"].any() and not info["cav_at_fault_collision"].any()
    assert env.state.shape[1] == env.n_vehicles


def test_batched_env_freeway_is_unchanged_and_bad_names_fail():
    """scenario="freeway" is the default env exactly; an unknown name raises ValueError listing the valid ones."""
    a = BatchedEnv(batch_size=2, seed=3)
    b = BatchedEnv(batch_size=2, seed=3, scenario="freeway")
    np.testing.assert_array_equal(a.reset().features, b.reset().features)
    with pytest.raises(ValueError, match="lane-drop"):
        BatchedEnv(batch_size=1, scenario="city")
    env = BatchedEnv(LaneDropConfig(closure_length=100.0), batch_size=1)  # a config object works too
    assert env.freeway.closure_length == 100.0


def test_pettingzoo_env_takes_a_scenario():
    """parallel_env(scenario=...) passes PettingZoo's parallel API test on the lane drop."""
    from pettingzoo.test import parallel_api_test

    from cavshield.env.agents.pettingzoo_env import parallel_env

    env = parallel_env(scenario="lane-drop", episode_steps=4)
    parallel_api_test(env, num_cycles=5)
    assert len(env.possible_agents) == 15


# ----- cavshield simulate ---------------------------------------------------------------------------------------
def run_simulate(*args):
    return subprocess.run(
        [sys.executable, "-m", "cavshield.cli", "simulate", *args], capture_output=True, text=True, timeout=180
    )


def test_simulate_lists_and_runs_the_scenarios():
    """--list-scenarios prints every name with its geometry; --scenario lane-drop runs and reports the new metrics;
    a bad name fails listing the valid ones."""
    listed = run_simulate("--list-scenarios")
    assert listed.returncode == 0 and all(n in listed.stdout for n in registry.scenario_names())
    assert "geometry:" in listed.stdout
    done = run_simulate("--scenario", "lane-drop", "--steps", "20", "--batch", "2", "--no-progress")
    assert done.returncode == 0, done.stderr
    for row in ("time lost vs free flow", "jam, speed < 5 m/s", "obstacle first seen, own sensors", "closed over"):
        assert row in done.stdout, row
    bad = run_simulate("--scenario", "city", "--no-progress")
    assert bad.returncode == 2 and "lane-drop" in bad.stderr


# ----- the rule policies ---------------------------------------------------------------------------------------
def test_forced_merge_wrapper():
    """ForcedMerge: KL-proposing CAVs leave the closing lane, a CR into it becomes KL, freeway actions pass."""
    from types import SimpleNamespace

    from cavshield.planner.baselines import ForcedMerge, KeepLanePolicy

    class AlwaysRight:
        name = "right"

        def reset(self, batch_size):
            pass

        def act(self, env, obs, start):
            return np.full((1, 2), CR, dtype=np.int64)

    state = closure_scene(ego_s=400.0, ego_lane=2, is_cav=True, others=[(420.0, 1)])
    state = dataclasses.replace(state, is_cav=np.array([[True, True, False]]))
    env = SimpleNamespace(state=state, sim=SimpleNamespace(n_lanes=3))
    obs = SimpleNamespace(mask=np.ones((1, 2), bool))
    assert ForcedMerge(KeepLanePolicy(2, 3), 2).act(env, obs, np.ones(1, bool)).tolist() == [[CL, KL]]
    assert ForcedMerge(AlwaysRight(), 2).act(env, obs, np.ones(1, bool)).tolist() == [[CL, KL]]
    free = SimpleNamespace(state=make_state([[0.0, 50.0, 90.0]], [[0, 1, 2]]), sim=env.sim)
    assert ForcedMerge(AlwaysRight(), 2).act(free, obs, np.ones(1, bool)).tolist() == [[CR, CR]]


# ----- train / evaluate / verify ---------------------------------------------------------------------------------
def test_train_and_evaluate_take_a_scenario():
    """Args.scenario reaches the environment; evaluate(EvalConfig(scenario=...)) runs a baseline on it."""
    from cavshield.planner.evaluate import EvalConfig, evaluate
    from cavshield.planner.train_maddpg import Args, make_env

    env = make_env(Args(num_envs=1, scenario="trucks", progress=False, out="/dev/null"))
    assert registry.scenario_of(env.freeway).name == "trucks"
    metrics = evaluate(EvalConfig(policy="keep-lane", scenario="lane-drop", episodes=1, steps=3, num_envs=1))
    assert metrics["scenario"] == "lane-drop" and metrics["unsafe_actions"] == 0
    assert metrics["time_lost_per_vehicle_s"] > 0 and "jam_vehicle_seconds" in metrics


def test_falsify_episodes_run_on_a_scenario():
    """The verification run's episodes take EpisodeSpec.scenario (an obstacle is never scripted as braker or
    cutter) and find no violation on the obstacle-corner scenario."""
    from cavshield.verify.config import VerifyConfig
    from cavshield.verify.falsify import EpisodeSpec, run_unit

    spec = EpisodeSpec(steps=60, scenario="obstacle-corner", density=0.3, n_vehicles=18)
    out = run_unit(VerifyConfig(), spec, np.full((2, 8), 0.5), seed=0)
    assert not any(out["violation"]) and all(b < 18 for b in out["braker"]) and all(c < 18 for c in out["cutter"])
