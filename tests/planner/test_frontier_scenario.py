"""cavshield.planner.frontier on other scenarios (--scenario) and the forced-merge upper bounds of ForcedMerge."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from cavshield.planner.baselines import ForcedMerge, KeepLanePolicy
from cavshield.shield.actions import Behaviour
from tests.env._states import make_state
from tests.env.scenarios.test_obstacles import with_obstacles

pytest.importorskip("cavshield.env.agents.batched")

KL, CL, CR = int(Behaviour.KL), int(Behaviour.CL), int(Behaviour.CR)
SCENARIO = "obstacle-corner-random"


class Sight:
    """A stand-in ``env.visibility``: a CAV knows of the obstacle that leads it in its own lane iff it is less
    than ``reach`` [m] ahead (``reach`` 0: the obstacle is hidden from every CAV); ``known`` (B, C, N) is set by
    the test that needs it."""

    def __init__(self, reach: float, known=None) -> None:
        self.reach, self.known = reach, known

    def obstacle_ahead(self, state, neighbours):
        c = state.lane.shape[1] - 1  # every slot but the last (the obstacle) is a CAV
        lane = state.lane[:, :c, None]
        lead = np.take_along_axis(neighbours.leader_index[:, :c], lane, -1)[..., 0]
        gap = np.take_along_axis(neighbours.leader_gap[:, :c], lane, -1)[..., 0]
        return (lead >= 0) & state.is_obstacle[0, lead] & (gap < self.reach)


def stalled_ahead(gap: float):
    """A 2000 m ring, 3 lanes: slot 0 a CAV in lane 0 at s = 100 m, slot 1 a stalled car in lane 0 whose rear is
    ``gap`` [m] ahead of the CAV's front bumper (both 5 m long)."""
    ego = 100.0
    car = ego + 2.5 + gap + 2.5
    state = make_state([[ego, car]], [[0, 0]], road_length=2000.0, is_cav=[[True, False]], readonly=False)
    return with_obstacles(state, [[False, True]])


def merge_action(knowledge: str, gap: float, reach: float, horizon: float = 300.0) -> int:
    """The action that a keep-lane CAV with the forced merge proposes ``gap`` [m] behind the stalled car."""
    state = stalled_ahead(gap)
    env = SimpleNamespace(state=state, sim=SimpleNamespace(n_lanes=3), visibility=Sight(reach))
    policy = ForcedMerge(KeepLanePolicy(1, 3), 1, horizon, knowledge)
    return int(policy.act(env, SimpleNamespace(mask=np.ones((1, 1), bool)), np.ones(1, bool))[0, 0])


def test_omniscient_merge_leaves_a_hidden_obstacle_that_the_sensed_one_cannot():
    """Hidden obstacle 150 m ahead: the omniscient rule changes right (lane 0 is leftmost), the sensed one keeps
    its lane; once seen, both change; beyond the horizon neither does."""
    assert merge_action("omniscient", 150.0, reach=0.0) == CR
    assert merge_action("sensed", 150.0, reach=0.0) == KL
    assert merge_action("sensed", 150.0, reach=200.0) == CR
    assert merge_action("omniscient", 350.0, reach=0.0) == KL  # beyond the 300 m horizon
    assert merge_action("omniscient", 350.0, reach=0.0, horizon=600.0) == CR


def test_omniscient_merge_starts_earlier_on_the_approach():
    """Approaching the car in 10 m steps with a 60 m sight: the sensed rule first leaves at the first gap < 60 m,
    the omniscient one at the first gap < 300 m (the horizon), i.e. 240 m earlier."""
    gaps = np.arange(500.0, 0.0, -10.0)  # 500, 490, ..., 10 m

    def first_merge(knowledge: str) -> float:
        return next(g for g in gaps if merge_action(knowledge, g, reach=60.0) != KL)

    assert first_merge("omniscient") == 290.0  # the first gap below 300 m
    assert first_merge("sensed") == 50.0  # the first gap below 60 m


def test_whole_lane_reach_moves_the_queue_behind_the_follower():
    """A CAV queued 40 m behind another CAV that is 100 m behind the stalled car: the leader-reach rule keeps it
    (its leader is no obstacle), the whole-lane rule moves it right when it knows of the car (omniscient, or
    sensed with the car in ``known``), not when the sensed rule has no report of it."""
    state = make_state(
        [[60.0, 105.0, 210.0]], [[0, 0, 0]], road_length=2000.0, is_cav=[[True, True, False]], readonly=False
    )
    state = with_obstacles(state, [[False, False, True]])  # gaps: 105 − 60 − 5 = 40 m, 210 − 105 − 5 = 100 m
    obs, start = SimpleNamespace(mask=np.ones((1, 2), bool)), np.ones(1, bool)

    def actions(knowledge, reach, knows):
        known = np.zeros((1, 2, 3), bool)
        known[0, :, 2] = knows
        env = SimpleNamespace(state=state, sim=SimpleNamespace(n_lanes=3), visibility=Sight(500.0, known))
        return ForcedMerge(KeepLanePolicy(2, 3), 2, 300.0, knowledge, reach).act(env, obs, start)[0].tolist()

    assert actions("omniscient", "leader", True) == [KL, CR]
    assert actions("omniscient", "lane", False) == [CR, CR]
    assert actions("sensed", "lane", True) == [CR, CR]
    assert actions("sensed", "lane", False) == [KL, CR]  # the follower still sees the car (Sight's 500 m)


def test_obstacle_in_lane_ahead_matches_a_brute_force_loop():
    """obstacle_in_lane_ahead against a per-(episode, CAV, slot) loop over random rings, lanes and positions."""
    from cavshield.env.scenarios.obstacles import obstacle_in_lane_ahead

    rng = np.random.default_rng(0)
    b, n, c, ring = 6, 7, 4, 800.0
    s = rng.uniform(0.0, ring, (b, n))
    lane = rng.integers(0, 3, (b, n))
    state = make_state(s, lane, road_length=ring, length=rng.uniform(4.0, 12.0, (b, n)), readonly=False)
    state = with_obstacles(state, rng.random((b, n)) < 0.4)
    query = rng.integers(-1, 4, (b, c))
    known = rng.random((b, c, n)) < 0.7
    for k in (None, known):
        got = obstacle_in_lane_ahead(state, query, c, 250.0, k)
        for i in range(b):
            for j in range(c):
                front = state.s[i, j] + state.length[i, j] / 2
                want = any(
                    state.is_obstacle[i, m]
                    and state.lane[i, m] == query[i, j]
                    and (state.s[i, m] - state.length[i, m] / 2 - front) % ring < 250.0
                    and (k is None or k[i, j, m])
                    for m in range(n)
                )
                assert got[i, j] == want


def test_forced_merge_validates_its_parameters():
    """An unknown knowledge or a non-positive horizon raises ValueError naming the field."""
    with pytest.raises(ValueError, match="knowledge"):
        ForcedMerge(KeepLanePolicy(1, 3), 1, knowledge="psychic")
    with pytest.raises(ValueError, match="reach"):
        ForcedMerge(KeepLanePolicy(1, 3), 1, reach="everywhere")
    for bad in (0.0, -5.0, float("inf"), True):
        with pytest.raises(ValueError, match="horizon"):
            ForcedMerge(KeepLanePolicy(1, 3), 1, horizon=bad)


@pytest.mark.parametrize("reach", ["leader", "lane"])
def test_omniscient_merges_a_superset_in_the_occluded_world(reach):
    """In obstacle-corner-random with occlusion and no sharing (V2V off), after 2 keep-lane decisions: every CAV
    the sensed rule moves, the omniscient rule moves the same way; with the whole-lane reach some CAV with a car
    it does not know of ahead in its lane is moved by the omniscient rule only."""
    from cavshield.env.scenarios.obstacles import obstacle_in_lane_ahead
    from cavshield.planner.environments import make_env, task_args

    args = task_args({}, scenario=SCENARIO, v2v="off", cav_ratio=1.0, num_envs=8, steps=10)
    env = make_env(args, batch_size=8, seed=3, shielded=True)
    obs = env.reset(seed=3)
    c = int(env.n_agents)
    keep = KeepLanePolicy(c, args.n_lanes)
    for _ in range(2):
        obs = env.step(keep.act(env, obs, None))[0]
    start = np.zeros(8, bool)
    sensed = ForcedMerge(keep, c, reach=reach).act(env, obs, start)
    omniscient = ForcedMerge(keep, c, knowledge="omniscient", reach=reach).act(env, obs, start)
    moved = sensed != KL
    assert np.array_equal(omniscient[moved], sensed[moved])
    if reach == "lane":
        state = env.state
        known = obstacle_in_lane_ahead(state, state.lane[:, :c], c, 300.0, env.visibility.known[:, :c])
        only = (omniscient != KL) & ~moved
        assert only.any() and not known[only].any()


def test_merge_grid_names_and_wrappers():
    """Every rule at every horizon with both knowledges, except the baseline itself (sensed 300 m), plus
    speed-gain without the merge; unknown rules and bad horizons raise naming the flag."""
    from cavshield.planner.baselines import SpeedGainPolicy
    from cavshield.planner.merge_variants import MERGE_RULES, merge_grid

    grid = dict(merge_grid(60))
    assert len(grid) == len(MERGE_RULES) * (5 + 6) + 1  # leader reach: 2 × 3 horizons − the baseline; lane: 2 × 3
    assert "speed-gain, merge sensed 300 m" not in grid and "idm-mobil, merge sensed 150 m" in grid
    assert "speed-gain, merge sensed 300 m, whole lane" in grid
    built = grid["idm-gap, merge omniscient 600 m"](4, 3)
    assert (built.knowledge, built.merge_horizon, built.name) == (
        "omniscient",
        600.0,
        "idm-gap, merge omniscient 600 m",
    )
    bare = grid["speed-gain, no forced merge"](4, 3)
    assert isinstance(bare, SpeedGainPolicy) and bare.horizon == 60
    with pytest.raises(ValueError, match="--merge-rules"):
        merge_grid(60, rules=("speed-gain", "teleport"))
    with pytest.raises(ValueError, match="--merge-horizons"):
        merge_grid(60, horizons=(300.0, -1.0))
    with pytest.raises(ValueError, match="--merge-reach"):
        merge_grid(60, reaches=("queue",))


def test_scenario_changes_the_world_and_adds_the_headroom():
    """--scenario reaches every evaluation (keep-lane's figure is evaluate()'s on that scenario, not the freeway's);
    the merge variants and the paired differences to speed-gain come with it; the headroom is the best variant's."""
    from cavshield.planner.evaluate import EvalConfig, evaluate
    from cavshield.planner.frontier import PRIOR_NAME, format_result, run

    kwargs = dict(episodes=2, num_envs=2, steps=4, cav_ratio=1.0, grid=False)
    result = run(
        **kwargs,
        scenario=SCENARIO,
        v2v="on",
        merge_rules=("speed-gain",),
        merge_horizons=(300.0,),
        merge_reaches=("leader",),
    )
    by_name = {p["name"]: p for p in result["points"]}
    variants = {"speed-gain, merge omniscient 300 m", "speed-gain, no forced merge"}
    assert set(by_name) == {"keep-lane", "idm-gap", "idm-mobil", PRIOR_NAME} | variants
    assert (result["scenario"], result["v2v"]) == (SCENARIO, "on")
    config = EvalConfig(policy="keep-lane", cav_ratio=1.0, episodes=2, steps=4, num_envs=2)
    here = evaluate(dataclasses.replace(config, scenario=SCENARIO, v2v="on"))
    freeway = evaluate(config)
    assert by_name["keep-lane"]["velocity"] == here["average_velocity_mps"] != freeway["average_velocity_mps"]
    prior = evaluate(dataclasses.replace(config, policy="speed-gain", scenario=SCENARIO, v2v="on"))
    assert by_name[PRIOR_NAME]["velocity"] == prior["average_velocity_mps"]
    assert by_name[PRIOR_NAME]["dv_prior_mps"] == 0.0
    best = max((p for p in result["points"] if p["name"] in variants), key=lambda p: p["velocity"])["name"]
    assert result["best_merge_variant"] == best
    assert (result["headroom_mps"], result["headroom_se"]) == pytest.approx(
        (by_name[best]["dv_prior_mps"], by_name[best]["dv_prior_se"]), nan_ok=True
    )
    assert f"headroom: best merge variant {best}" in format_result(result)
    alone = run(
        **kwargs,
        scenario=SCENARIO,
        v2v="on",
        merge_rules=("speed-gain",),
        merge_horizons=(300.0,),
        merge_reaches=("leader",),
        references=False,
    )  # the headroom alone: speed-gain is the reference
    assert [p["name"] for p in alone["points"]] == [PRIOR_NAME, *(p["name"] for p in result["points"][4:])]
    assert alone["velocity_reference"] == alone["comfort_reference"] == PRIOR_NAME
    assert [p["velocity"] for p in alone["points"]] == [p["velocity"] for p in result["points"][3:]]
    on_freeway = run(**kwargs)  # no --scenario: no merge variants, no speed-gain column
    assert len(on_freeway["points"]) == 4 and "dv_prior_mps" not in on_freeway["points"][0]


def test_obstacle_setup_is_the_learning_cells():
    """With --scenario obstacle-corner-random and no other flag the frontier evaluates as the learning criteria's
    obstacle cells do (scenario, V2V, CAV ratio, density, steps, envs, scenario seed)."""
    from collections import defaultdict

    from cavshield.planner.frontier import OBSTACLE_SETUP, build_parser
    from cavshield.reproduce.grids import PRESETS, learning_artefact

    artefact = learning_artefact(PRESETS["standard"], defaultdict(lambda: "trained"), lambda policy, rho: policy)
    cells = [
        e.cell for e in artefact.entries if e.coords.get("world") == "obstacle" and e.coords["policy"] == "speed-gain"
    ]
    assert len(cells) == 1
    cell = cells[0]
    defaults = vars(build_parser().parse_args([]))
    assert cell.scenario == SCENARIO and ("on" if cell.sharing else "off") == OBSTACLE_SETUP["v2v"]
    assert (cell.cav_ratio, cell.num_envs) == (OBSTACLE_SETUP["cav_ratio"], OBSTACLE_SETUP["num_envs"])
    assert (cell.density, cell.steps, cell.seed) == (defaults["density"], defaults["steps"], defaults["seed"])


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--scenario", "city"], "--scenario"),
        (["--merge-only"], "--merge-only"),
        (["--scenario", SCENARIO, "--headroom-only"], "--headroom-only"),
        (["--scenario", SCENARIO, "--merge-rules", "teleport"], "--merge-rules"),
        (["--scenario", SCENARIO, "--merge-horizons", "far"], "--merge-horizons"),
    ],
)
def test_cli_rejects_bad_values_naming_the_flag(argv, flag, capsys):
    """Bad --scenario / --merge-* values exit with status 2 before any evaluation, naming the flag."""
    from cavshield.planner.frontier import main

    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2 and flag in capsys.readouterr().err
