"""IDM: closed forms, parameter validation, and equality with highway-env's IDMVehicle.acceleration."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.vehicles.idm import IDMParams, desired_gap, free_road_acceleration, idm_acceleration, not_zero
from cavshield.env.vehicles.occupied_lanes import occupied_lane_idm
from tests.env._highway import add_vehicle, highway_road
from tests.env._states import make_state


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_free_road_closed_form(shape):
    """Free road: a = a_max (1 - (v/v0)^4); at v = v0/2 that is 3 (1 - 1/16) = 2.8125 m/s^2."""
    speed = np.full(shape, 10.0)
    out = idm_acceleration(speed, np.full(shape, 20.0), np.full(shape, np.inf), np.zeros(shape), IDMParams())
    assert np.shape(out) == shape
    np.testing.assert_allclose(out, 2.8125)


def test_free_road_sweep_matches_formula():
    """Sweep v in [0, 40], v0 in [5, 40]: free_road_acceleration equals 3 (1 - (v/v0)^4) (and for δ=3.5)."""
    v, v0 = np.meshgrid(np.linspace(0, 40, 41), np.linspace(5, 40, 36))
    np.testing.assert_allclose(free_road_acceleration(v, v0, IDMParams()), 3.0 * (1 - (v / v0) ** 4))
    np.testing.assert_allclose(free_road_acceleration(v, v0, IDMParams(delta=3.5)), 3.0 * (1 - (v / v0) ** 3.5))


def test_equilibrium_anchor():
    """At equal speeds 20 m/s and centre distance d* = 10 + 20*1.5 = 40 m, a = a(1-(v/v0)^4) - a."""
    p = IDMParams()
    assert desired_gap(20.0, 20.0, p) == pytest.approx(40.0)
    assert idm_acceleration(20.0, 30.0, 40.0, 20.0, p) == pytest.approx(3 * (1 - (2 / 3) ** 4) - 3)


def test_clamped_desired_gap():
    """Textbook clamp: a much faster leader cannot make d* < d0 (highway-env's unclamped form can)."""
    clamped = IDMParams(clamp_desired_gap=True)
    assert desired_gap(10.0, 40.0, clamped) == pytest.approx(10.0)  # 10 + max(0, 15 - 300/(2*sqrt(15)))
    assert desired_gap(10.0, 40.0, IDMParams()) < 10.0


def test_not_zero_matches_highway_env():
    """not_zero is highway-env's utils.not_zero element-wise."""
    from highway_env import utils

    xs = np.array([-1.0, -0.01, -0.005, 0.0, 0.004, 0.01, 0.02, 3.0])
    np.testing.assert_array_equal(not_zero(xs), [utils.not_zero(float(x)) for x in xs])


@pytest.mark.parametrize(
    "field,value",
    [
        ("accel_comfort", 0.0),
        ("decel_comfort", -1.0),
        ("delta", 0.0),
        ("time_wanted", -0.1),
        ("distance_wanted", float("nan")),
        ("accel_limit", True),
    ],
)
def test_params_validation(field, value):
    """Non-positive / non-finite / bool parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        IDMParams(**{field: value})


def test_matches_highway_env_on_random_situations():
    """On 300 random (v, v0, leader distance, leader speed) situations our IDM equals highway-env's to 1e-6."""
    rng = np.random.default_rng(1)
    road = highway_road()
    params = IDMParams()
    for case in range(300):
        v = rng.uniform(0, 40)
        v0 = rng.uniform(0.0, 40) if case % 10 else rng.uniform(0, 0.02)  # also near-zero targets
        has_leader = case % 7 != 0
        dist = rng.uniform(0.001, 5) if case % 5 == 0 else rng.uniform(5, 150)
        vl = rng.uniform(0, 40)
        road.vehicles.clear()
        ego = add_vehicle(road, 1000.0, 1, v, v0)
        leader = add_vehicle(road, 1000.0 + dist, 1, vl, 25.0) if has_leader else None
        expected = ego.acceleration(ego, leader)
        # the distance highway-env sees: (1000 + dist) - 1000 in floats
        distance = ego.lane_distance_to(leader) if has_leader else np.inf
        ours = idm_acceleration(v, v0, distance, vl, params)
        # abs 1e-6, or 1e-12 relative for the huge values of near-zero targets (v/0.01)^4
        assert float(ours) == pytest.approx(expected, rel=1e-12, abs=1e-6), (v, v0, dist, vl)


def test_simulator_idm_uses_centre_distance_like_highway_env():
    """Through neighbours + occupied_lane_idm (bumper gaps -> centre distances) we get highway-env's value."""
    rng = np.random.default_rng(2)
    road = highway_road()
    for _ in range(50):
        xs = np.sort(rng.uniform(0, 200, size=4)) + np.arange(4) * 6.0  # no overlaps needed, any order in s
        speeds, targets = rng.uniform(0, 35, 4), rng.uniform(15, 35, 4)
        road.vehicles.clear()
        vehicles = [add_vehicle(road, x, 0, v, t) for x, v, t in zip(xs, speeds, targets)]
        expected = [vehicles[i].acceleration(vehicles[i], vehicles[i + 1] if i < 3 else None) for i in range(4)]
        state = make_state([xs], [[0] * 4], speed=[speeds], desired_speed=[targets], road_length=1e7)
        ours = occupied_lane_idm(state, find_neighbours(state, 1), state.desired_speed, IDMParams())
        # the last car's "leader" is the first one, 1e7 m ahead across the seam: (d*/1e7)^2 ~ 1e-11
        np.testing.assert_allclose(ours[0], expected, atol=1e-6)
