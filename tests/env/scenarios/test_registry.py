"""The scenario registry: freeway unchanged, every scenario's initial states sound, names and fields checked."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours, gather
from cavshield.env.safety.collision import detect_collisions
from cavshield.env.scenarios import freeway, registry
from cavshield.env.scenarios.lane_drop import LaneDropConfig
from cavshield.env.scenarios.obstacle_corner import ObstacleCornerConfig
from cavshield.env.scenarios.traffic import lane_counts
from cavshield.env.scenarios.trucks import TrucksConfig
from cavshield.shield.safe_distance import invariant_holds

NAMES = ["freeway", "lane-drop", "trucks", "obstacle-corner", "obstacle-corner-random"]


def test_names_in_order():
    """The five scenarios are registered, freeway first."""
    assert registry.scenario_names() == NAMES


@pytest.mark.parametrize("seed", [0, 7])
def test_freeway_is_bit_identical(seed):
    """The registry's freeway gives exactly freeway.initial_state's states for the same seed."""
    config = registry.make_config("freeway", n_vehicles=24, cav_ratio=0.25, density=0.4)
    assert config == freeway.FreewayConfig(n_vehicles=24, cav_ratio=0.25, density=0.4)
    a = registry.initial_state(config, 5, np.random.default_rng(seed))
    b = freeway.initial_state(config, 5, np.random.default_rng(seed))
    for field in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name), err_msg=field.name)
    assert not a.is_obstacle.any() and registry.n_slots(config) == 24


def test_bad_names_and_fields():
    """An unknown name lists the valid ones; an unknown field or value raises ValueError naming it."""
    with pytest.raises(ValueError, match="freeway, lane-drop, trucks, obstacle-corner"):
        registry.get_scenario("city")
    with pytest.raises(ValueError, match="truck_share"):
        registry.make_config("lane-drop", truck_share=0.5)
    with pytest.raises(ValueError, match="closure_length"):
        LaneDropConfig(closure_length=-1.0)
    with pytest.raises(ValueError, match="closed_lane"):
        LaneDropConfig(closed_lane=3)
    with pytest.raises(ValueError, match="truck_share"):
        TrucksConfig(truck_share=1.5)
    with pytest.raises(ValueError, match="obstacle_lane"):
        ObstacleCornerConfig(obstacle_lane=5)
    with pytest.raises(ValueError, match="density"):
        LaneDropConfig(density=4.0, closure_length=10.0, clearance=0.0)  # 11 cars in a 75 m lane
    with pytest.raises(ValueError, match="not a registered"):
        registry.initial_state(object(), 1, np.random.default_rng(0))


def test_convert_keeps_the_common_fields():
    """convert() rebuilds a config as another scenario's with N, CAV ratio, ρ, lanes, lane width and shield."""
    base = freeway.FreewayConfig(n_vehicles=20, cav_ratio=0.4, density=0.2, n_lanes=2)
    other = registry.convert(base, "trucks")
    assert isinstance(other, TrucksConfig)
    for name in registry.COMMON_FIELDS:
        assert getattr(other, name) == getattr(base, name)


def test_describe_lists_every_scenario():
    """--list-scenarios' text names every scenario with its description and geometry line."""
    text = registry.describe()
    for name in NAMES:
        assert f"{name}\n" in text
    assert text.count("geometry:") == 5 and "closed over" in text and "stalled" in text and "trucks" in text


def test_lane_counts_follow_free_length():
    """Vehicles are dealt to lanes in proportion to the free length, all of them."""
    counts = lane_counts(np.array([1000.0, 1000.0, 500.0]), 25)  # quotas 10, 10, 5
    assert counts.tolist() == [10, 10, 5]
    assert lane_counts(np.array([300.0, 700.0]), 7).sum() == 7


@pytest.mark.parametrize("name", NAMES[1:])
@pytest.mark.parametrize("seed", [0, 3])
def test_initial_states_are_sound(name, seed):
    """Valid states: CAVs first, obstacles last and still, no overlap, clearance before obstacles, CAVs in the
    invariant, the ring length from the moving vehicles' density."""
    config = registry.make_config(name)
    state = registry.initial_state(config, 6, np.random.default_rng(seed))
    state.validate()
    n, m = config.n_vehicles, len(config.obstacles)
    assert state.shape == (6, n + m) == (6, registry.n_slots(config))
    assert state.is_cav[:, : config.n_cav].all() and not state.is_cav[:, config.n_cav :].any()
    assert state.is_obstacle[:, n:].all() and not state.is_obstacle[:, :n].any()
    assert np.all(state.speed[:, n:] == 0) and np.all(state.speed[:, :n] > 0)
    np.testing.assert_allclose(state.road_length, 10 * n / config.density)
    nb = find_neighbours(state, config.n_lanes)
    assert not detect_collisions(state, nb, config.lane_width).collided.any()
    lane = state.lane[..., None]
    leader = np.take_along_axis(nb.leader_index, lane, -1)[..., 0]
    gap = np.take_along_axis(nb.leader_gap, lane, -1)[..., 0]
    behind_obstacle = gather(state.is_obstacle, leader, False) & ~state.is_obstacle
    assert np.all(gap[behind_obstacle] >= config.clearance)
    cav = state.is_cav & (leader >= 0)
    ok = invariant_holds(gap, state.speed, gather(state.speed, leader, 0.0), config.shield)
    assert np.all(ok[cav])


def test_trucks_are_long_and_slow():
    """Trucks take the first HDV slots with their lengths, widths and desired speeds in range; cars are 5 m."""
    config = TrucksConfig()
    state = registry.initial_state(config, 4, np.random.default_rng(1))
    trucks = slice(config.n_cav, config.n_cav + config.n_trucks)
    assert config.n_trucks == round(0.3 * 15) == 4
    assert np.all((state.length[:, trucks] >= 12) & (state.length[:, trucks] <= 16))
    assert np.all((state.desired_speed[:, trucks] >= 22) & (state.desired_speed[:, trucks] <= 25))
    assert np.all(state.width[:, trucks] == 2.5)
    others = np.ones(config.n_vehicles, bool)
    others[trucks] = False
    assert np.all(state.length[:, others] == 5.0) and np.all(state.desired_speed[:, others] >= 26)


def test_geometry_of_the_obstacle_scenarios():
    """The closure spans its stretch in the closed lane; the stalled car sits just past bend 1 of the stadium."""
    drop = LaneDropConfig(closure_start=100.0, closure_length=250.0)
    (closure,) = drop.obstacles
    assert (closure.lane, closure.start, closure.end, closure.width, closure.kind) == (2, 100.0, 350.0, 4.0, "closure")
    corner = ObstacleCornerConfig()
    (stalled,) = corner.obstacles
    road = corner.road
    assert road.curvature(np.array([corner.bend_end - 1.0]))[0] > 0  # inside bend 1
    assert road.curvature(np.array([stalled.start]))[0] == 0  # on the straight after it
    assert stalled.start == corner.road_length / 2 + 20.0 and stalled.lane == 0
