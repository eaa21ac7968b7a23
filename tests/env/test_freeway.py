"""Scenario freeway: validation, CAV slots first, no overlaps, CAVs inside the shield invariant, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.collision import detect_collisions
from cavshield.env.scenarios.freeway import DesiredSpeed, FreewayConfig, idm_equilibrium_speed, initial_state
from cavshield.env.vehicles.idm import IDMParams, idm_acceleration
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import invariant_holds


@pytest.mark.parametrize("density", [0.1, 0.3, 0.6, 0.9])
def test_initial_state_is_physical(density):
    """Valid state, no collisions, lanes balanced, speeds in [0, v0], CAVs (slots first) inside the invariant."""
    config = FreewayConfig(density=density)
    state = initial_state(config, 8, np.random.default_rng(0))
    state.validate()
    assert state.road_length[0] == pytest.approx(10 * 30 / density)
    assert config.road.length == pytest.approx(state.road_length[0]) and config.road.n_lanes == 3
    assert state.is_cav[:, :15].all() and not state.is_cav[:, 15:].any()
    nb = find_neighbours(state, 3)
    assert not detect_collisions(state, nb).collided.any()
    counts = np.stack([(state.lane == k).sum(1) for k in range(3)], 1)
    assert counts.min() == 10 and counts.max() == 10
    assert np.all(state.speed <= state.desired_speed + 1e-12) and np.all(state.speed >= 0)
    own = state.lane[..., None]
    gap = np.take_along_axis(nb.leader_gap, own, -1)[..., 0]
    leader = np.take_along_axis(nb.leader_index, own, -1)[..., 0]
    leader_speed = np.take_along_axis(state.speed, leader, 1)
    ok = invariant_holds(gap, state.speed, leader_speed, ShieldParams())
    assert ok[state.is_cav].all()


def test_same_seed_same_state_and_different_seed_differs():
    """initial_state is a function of the generator's seed."""
    config = FreewayConfig()
    a = initial_state(config, 3, np.random.default_rng(5))
    b = initial_state(config, 3, np.random.default_rng(5))
    c = initial_state(config, 3, np.random.default_rng(6))
    np.testing.assert_array_equal(a.s, b.s)
    np.testing.assert_array_equal(a.speed, b.speed)
    assert not np.array_equal(a.s, c.s)


def test_equilibrium_speed_is_idm_fixed_point():
    """IDM acceleration at the equilibrium speed and equal speeds is ~0 (bisection to 1e-9 m/s)."""
    gap = np.array([10.0, 30.0, 60.0])
    v = idm_equilibrium_speed(gap, np.full(3, 30.0), 5.0, IDMParams())
    a = idm_acceleration(v, 30.0, gap + 5.0, v, IDMParams())
    np.testing.assert_allclose(a, 0.0, atol=1e-6)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(cav_ratio=1.5), "cav_ratio"),
        (dict(density=0.0), "density"),
        (dict(n_vehicles=0), "n_vehicles"),
        (dict(n_lanes=0), "n_lanes"),
        (dict(density=6.0), "too high"),
        (dict(jitter=0.6), "jitter"),
        (dict(vehicle_width=5.0), "vehicle_width"),
        (dict(n_vehicles=2.5), "n_vehicles"),
    ],
)
def test_config_validation(kwargs, match):
    """Bad scenario values raise ValueError naming the field."""
    with pytest.raises(ValueError, match=match):
        FreewayConfig(**kwargs)


def test_desired_speed_distributions():
    """Uniform draws stay in [low, high]; normal draws are clipped to it; bad kinds are rejected."""
    rng = np.random.default_rng(0)
    u = DesiredSpeed(low=20, high=30).sample(rng, (1000,))
    n = DesiredSpeed(kind="normal", mean=25, std=10, low=20, high=30).sample(rng, (1000,))
    assert u.min() >= 20 and u.max() <= 30 and n.min() >= 20 and n.max() <= 30
    with pytest.raises(ValueError, match="kind"):
        DesiredSpeed(kind="gamma")
