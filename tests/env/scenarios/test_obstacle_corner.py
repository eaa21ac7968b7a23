"""obstacle-corner's placement of the stalled car: fixed by default, drawn per episode with the draws on."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.agents.batched import BatchedEnv
from cavshield.env.neighbours import find_neighbours, gather
from cavshield.env.safety.collision import detect_collisions
from cavshield.env.scenarios import registry
from cavshield.env.scenarios.obstacle_corner import (
    HIDDEN_OFFSET_RANGE,
    ObstacleCornerConfig,
    RandomObstacleCornerConfig,
    sample_obstacle_corner,
)
from cavshield.env.scenarios.traffic import sample_traffic
from cavshield.shield.safe_distance import invariant_holds


def placement(config: ObstacleCornerConfig, state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lane, bend 1|2, offset past that bend's end [m])`` of the one obstacle slot of each episode, read back
    from the state: rear = centre - length / 2; bend 1 ends at L/2, bend 2 at L ≡ 0."""
    ring = config.road_length
    slot = state.is_obstacle
    assert np.all(slot.sum(axis=1) == 1)
    rear = np.mod(state.s[slot] - state.length[slot] / 2, ring)
    past_bend_1 = np.mod(rear - ring / 2, ring)
    bend = np.where(past_bend_1 < ring / 2, 1, 2)
    offset = np.where(bend == 1, past_bend_1, rear)
    return state.lane[slot], bend, offset


def test_fixed_placement_is_the_traffic_sampler():
    """With every draw off the sampler is sample_traffic itself: bit-identical states for the same seed, the car in
    obstacle_lane with its rear obstacle_offset past bend 1 in every episode."""
    config = ObstacleCornerConfig(obstacle_lane=2, obstacle_offset=35.0)
    assert not config.randomised
    a = registry.initial_state(config, 5, np.random.default_rng(4))
    b = sample_traffic(config, 5, np.random.default_rng(4))
    for field in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name), err_msg=field.name)
    lane, bend, offset = placement(config, a)
    assert np.all(lane == 2) and np.all(bend == 1)
    np.testing.assert_allclose(offset, 35.0, atol=1e-9)


def test_random_placement_covers_every_lane_both_bends_and_the_offset_range():
    """Brute-force count over 200 seeds × 4 episodes: every lane, both bends, offsets filling [lo, hi] and no
    farther; each lane's share within 5 binomial SE of 1/3 (800 draws: SE 0.0167), each bend's of 1/2."""
    config = registry.make_config("obstacle-corner-random")
    lo, hi = HIDDEN_OFFSET_RANGE
    lanes, bends, offsets = [], [], []
    for seed in range(200):
        lane, bend, offset = placement(config, registry.initial_state(config, 4, np.random.default_rng(seed)))
        lanes.append(lane)
        bends.append(bend)
        offsets.append(offset)
    lanes, bends, offsets = np.concatenate(lanes), np.concatenate(bends), np.concatenate(offsets)
    share = np.bincount(lanes, minlength=config.n_lanes) / lanes.size
    assert share.size == config.n_lanes and np.all(np.abs(share - 1 / 3) < 5 * np.sqrt(2 / 9 / lanes.size))
    assert abs(np.mean(bends == 1) - 0.5) < 5 * np.sqrt(0.25 / bends.size)
    assert np.all((offsets >= lo - 1e-9) & (offsets <= hi + 1e-9))
    assert offsets.min() < lo + 1.0 and offsets.max() > hi - 1.0  # U[0, 40]: P(no draw in a 1 m end) = (39/40)^800
    # one batch holds different placements: episodes draw their own
    lane, _, _ = placement(config, registry.initial_state(config, 16, np.random.default_rng(0)))
    assert np.unique(lane).size > 1


def test_each_draw_alone_moves_only_its_coordinate():
    """random_lane alone keeps bend 1 and obstacle_offset; random_bend alone keeps the lane and the offset;
    offset_range alone keeps lane and bend."""
    rng = np.random.default_rng(9)
    base = ObstacleCornerConfig(obstacle_lane=1)
    lane, bend, offset = placement(base, sample_obstacle_corner(dataclasses.replace(base, random_lane=True), 64, rng))
    assert np.unique(lane).size == 3 and np.all(bend == 1) and np.allclose(offset, 20.0)
    lane, bend, offset = placement(base, sample_obstacle_corner(dataclasses.replace(base, random_bend=True), 64, rng))
    assert np.all(lane == 1) and set(bend.tolist()) == {1, 2} and np.allclose(offset, 20.0)
    config = dataclasses.replace(base, offset_range=(5.0, 15.0))
    lane, bend, offset = placement(base, sample_obstacle_corner(config, 64, rng))
    assert np.all(lane == 1) and np.all(bend == 1) and np.all((offset >= 5.0) & (offset <= 15.0))
    assert np.unique(np.round(offset, 6)).size == 64


def test_random_placement_is_reproducible_per_seed():
    """The same seed gives the same states (every field); another seed other placements."""
    config = RandomObstacleCornerConfig()
    a = registry.initial_state(config, 8, np.random.default_rng(21))
    b = registry.initial_state(config, 8, np.random.default_rng(21))
    for field in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name), err_msg=field.name)
    c = registry.initial_state(config, 8, np.random.default_rng(22))
    assert not np.array_equal(placement(config, a)[2], placement(config, c)[2])


@pytest.mark.parametrize("seed", [0, 5])
def test_random_states_are_sound(seed):
    """Randomly placed: no overlap, every vehicle behind the car at least ``clearance`` back, CAVs inside the
    shield's invariant, moving vehicles per lane in proportion to the lanes' free length as for a fixed car in
    that lane."""
    config = RandomObstacleCornerConfig(cav_ratio=0.5)
    state = registry.initial_state(config, 24, np.random.default_rng(seed))
    state.validate()
    n = config.n_vehicles
    assert state.is_obstacle[:, n:].all() and not state.is_obstacle[:, :n].any()
    np.testing.assert_array_equal(state.d[:, n:], state.lane[:, n:] * config.lane_width)
    assert np.all(state.speed[:, n:] == 0) and np.all(state.speed[:, :n] > 0)
    assert np.all((state.s >= 0) & (state.s < config.road_length))
    nb = find_neighbours(state, config.n_lanes)
    assert not detect_collisions(state, nb, config.lane_width).collided.any()
    lane = state.lane[..., None]
    leader = np.take_along_axis(nb.leader_index, lane, -1)[..., 0]
    gap = np.take_along_axis(nb.leader_gap, lane, -1)[..., 0]
    behind = gather(state.is_obstacle, leader, False) & ~state.is_obstacle
    assert behind.sum(axis=1).min() >= 1 and np.all(gap[behind] >= config.clearance)
    cav = state.is_cav & (leader >= 0)
    assert np.all(invariant_holds(gap, state.speed, gather(state.speed, leader, 0.0), config.shield)[cav])
    for k in range(config.n_lanes):  # counts as sample_traffic's with the car fixed in lane k
        fixed = sample_traffic(config.placed(k, config.bend_end), 1, np.random.default_rng(0))
        expected = np.bincount(fixed.lane[0, :n], minlength=config.n_lanes)
        episodes = np.flatnonzero(state.lane[:, n] == k)
        for b in episodes:
            np.testing.assert_array_equal(np.bincount(state.lane[b, :n], minlength=config.n_lanes), expected)


def test_the_car_stays_where_it_was_placed_and_each_reset_draws_anew():
    """In the batched environment (shielded, shared vision on) the car's slot keeps its place for a whole
    episode; every reset of an episode draws its own placement."""
    env = BatchedEnv(RandomObstacleCornerConfig(), batch_size=4, seed=2, shared_vision="on", episode_steps=3)
    env.reset(seed=2)
    slot = env.state.is_obstacle
    places = [(env.state.s[slot].copy(), env.state.lane[slot].copy())]
    for step in range(1, 10):
        _, _, terminated, truncated, info = env.step(np.zeros((4, env.n_agents), dtype=np.int64))
        assert not info["unsafe"].any()
        s, lane = env.state.s[slot], env.state.lane[slot]
        assert np.array_equal(env.state.is_obstacle, slot) and np.all(env.state.speed[slot] == 0)
        if step % 3:  # inside an episode: unchanged
            np.testing.assert_array_equal(s, places[-1][0])
            np.testing.assert_array_equal(lane, places[-1][1])
        else:  # every episode ended (truncated) and was redrawn
            assert np.all(truncated | terminated) and np.all(s != places[-1][0])
            places.append((s.copy(), lane.copy()))
    assert np.unique(np.concatenate([lane for _, lane in places])).size > 1


@pytest.mark.parametrize(
    ("fields", "name"),
    [
        ({"random_lane": 1}, "random_lane"),
        ({"random_bend": "yes"}, "random_bend"),
        ({"offset_range": (30.0, 10.0)}, "offset_range"),
        ({"offset_range": (-1.0, 10.0)}, "offset_range"),
        ({"offset_range": (0.0, 496.0)}, "offset_range"),  # hi + 5 m >= L/2 = 500 m
        ({"offset_range": (0.0, float("nan"))}, "offset_range"),
        ({"offset_range": (0.0, 10.0, 20.0)}, "offset_range"),
        ({"offset_range": [0.0, 10.0]}, "offset_range"),
        ({"offset_range": (True, 10.0)}, "offset_range"),
    ],
)
def test_bad_placement_fields_raise_naming_the_field(fields, name):
    """Each bad draw setting raises ValueError naming ObstacleCornerConfig's field."""
    with pytest.raises(ValueError, match=f"ObstacleCornerConfig.{name}"):
        ObstacleCornerConfig(**fields)
