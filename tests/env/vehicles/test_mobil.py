"""MOBIL: decisions equal highway-env's IDMVehicle.mobil on random neighbourhoods; parameter validation."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.vehicles.idm import IDMParams
from cavshield.env.vehicles.mobil import DEFAULT_BACKEND, MOBILParams, mobil_accepts, mobil_decision
from tests.env._highway import add_vehicle, highway_road
from tests.env._states import make_state, without_neighbours

BACKENDS = ["numpy"] + (["numba"] if DEFAULT_BACKEND == "numba" else [])

#: Ring length of the comparison states: long enough that a wrap-around "leader" 1e7 m away changes IDM
#: by (d*/1e7)^2 * 3 < 1e-10 m/s^2, i.e. it acts as highway-env's "no vehicle". [m]
FAR_RING = 1e7


def straight_road_view(nb):
    """Drop the ring's wrap-around neighbours (> FAR_RING / 2 away): highway-env's straight road has none."""
    return without_neighbours(nb, nb.leader_gap > FAR_RING / 2, nb.follower_gap > FAR_RING / 2)


def random_neighbourhood(rng, n_lanes=3):
    """Ego in the middle lane at x=1000 and 0-7 others within ±60 m in any lane (positions distinct)."""
    n_others = rng.integers(0, 8)
    xs = 1000.0 + rng.uniform(-60, 60, size=n_others)
    lanes = rng.integers(0, n_lanes, size=n_others)
    speeds = rng.uniform(0, 35, size=n_others + 1)
    speeds[0] = rng.uniform(0.5, 35)  # sometimes below MOBIL's 1 m/s
    targets = rng.uniform(15, 35, size=n_others + 1)
    return (np.concatenate([[1000.0], xs]), np.concatenate([[1], lanes]), speeds, targets)


@pytest.mark.parametrize("politeness", [0.0, 0.5])
def test_matches_highway_env_mobil(politeness):
    """On 250 random neighbourhoods, mobil_accepts(lane ± 1) equals highway-env's mobil() for each side."""
    rng = np.random.default_rng(3 + int(politeness * 10))
    road = highway_road()
    mobil = MOBILParams(politeness=politeness)
    agree = changes = 0
    for _ in range(250):
        xs, lanes, speeds, targets = random_neighbourhood(rng)
        road.vehicles.clear()
        vehicles = [add_vehicle(road, x, int(k), v, t) for x, k, v, t in zip(xs, lanes, speeds, targets)]
        ego = vehicles[0]
        ego.POLITENESS = politeness  # highway-env keeps it as a class constant
        state = make_state([xs], [lanes], speed=[speeds], desired_speed=[targets], road_length=FAR_RING)
        nb = straight_road_view(find_neighbours(state, 3))
        for side in (0, 2):
            expected = ego.mobil(("0", "1", side))
            ours = mobil_accepts(state, nb, np.array([0]), np.array([[side]]), state.desired_speed, IDMParams(), mobil)[
                0, 0
            ]
            assert bool(ours) == bool(expected), (xs, lanes, speeds, targets, side)
            agree += 1
            changes += bool(expected)
    assert 0 < changes < agree  # both outcomes were exercised


@pytest.mark.parametrize("backend", BACKENDS)
def test_decision_matches_highway_env_policy(backend):
    """mobil_decision equals highway-env's change_lane_policy loop (side lanes, speed >= 1, right wins)."""
    rng = np.random.default_rng(11)
    road = highway_road()
    changes = 0
    for _ in range(200):
        xs, lanes, speeds, targets = random_neighbourhood(rng)
        road.vehicles.clear()
        vehicles = [add_vehicle(road, x, int(k), v, t) for x, k, v, t in zip(xs, lanes, speeds, targets)]
        ego = vehicles[0]
        chosen = ego.lane_index
        for lane_index in road.network.side_lanes(ego.lane_index):  # highway-env's loop body
            if np.abs(ego.speed) < 1:
                continue
            if ego.mobil(lane_index):
                chosen = lane_index
        state = make_state([xs], [lanes], speed=[speeds], desired_speed=[targets], road_length=FAR_RING)
        ours = mobil_decision(
            state,
            straight_road_view(find_neighbours(state, 3)),
            np.array([0]),
            3,
            state.desired_speed,
            IDMParams(),
            MOBILParams(),
            backend=backend,
        )
        assert int(ours[0, 0]) == chosen[2] - 1
        changes += chosen != ego.lane_index
    assert changes > 0  # some neighbourhoods did make highway-env change lane


def test_no_change_while_changing_or_at_road_edge():
    """A vehicle mid-change never decides again; lane 0 cannot go left."""
    state = make_state(
        [[0.0, 500.0]],
        [[0, 1]],
        target_lane=[[0, 2]],
        speed=[[30.0, 30.0]],
        desired_speed=[[40.0, 40.0]],
        road_length=1000.0,
    )
    out = mobil_decision(
        state, find_neighbours(state, 3), np.array([0, 1]), 3, state.desired_speed, IDMParams(), MOBILParams()
    )
    assert out[0, 1] == 0 and out[0, 0] in (0, 1)


@pytest.mark.parametrize(
    "field,value",
    [("politeness", 1.5), ("decision_interval", 0.0), ("max_braking_imposed", -1.0), ("min_accel_gain", float("inf"))],
)
def test_params_validation(field, value):
    """Out-of-range MOBIL parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        MOBILParams(**{field: value})


@pytest.mark.skipif(DEFAULT_BACKEND != "numba", reason="numba not installed: only the numpy path exists")
@pytest.mark.parametrize("politeness,delta,clamp", [(0.0, 4.0, False), (0.5, 3.5, True)])
def test_backends_agree_on_random_ring_states(politeness, delta, clamp):
    """The compiled MOBIL kernel and the numpy path take the same decisions on random dense/sparse rings."""
    rng = np.random.default_rng(7)
    idm, mobil = IDMParams(delta=delta, clamp_desired_gap=clamp), MOBILParams(politeness=politeness)
    changes = 0
    for _ in range(20):
        n = int(rng.integers(2, 25))
        road = float(rng.uniform(60, 600))
        lanes = rng.integers(0, 3, size=(4, n))
        state = make_state(
            rng.uniform(0, road, (4, n)),
            lanes,
            road_length=road,
            speed=rng.uniform(0, 35, (4, n)),
            desired_speed=rng.uniform(15, 35, (4, n)),
            target_lane=np.where(rng.random((4, n)) < 0.2, np.clip(lanes + 1, 0, 2), lanes),
            valid=rng.random((4, n)) < 0.9,
        )
        nb = find_neighbours(state, 3)
        slots = np.tile(np.arange(n), (4, 1))
        a = mobil_decision(state, nb, slots, 3, state.desired_speed, idm, mobil, backend="numba")
        b = mobil_decision(state, nb, slots, 3, state.desired_speed, idm, mobil, backend="numpy")
        np.testing.assert_array_equal(a, b)
        changes += int((a != 0).sum())
    assert changes > 0
