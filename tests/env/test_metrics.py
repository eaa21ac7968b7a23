"""Metrics: paper formulas on hand-made inputs, units, and the episode accumulator."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.metrics import (
    MPH,
    EpisodeAccumulator,
    average_velocity,
    comfort,
    density,
    min_headway,
    reward,
    step_metrics,
    to_mph,
    traffic_flow,
)
from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.hook import Unshielded
from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
from cavshield.env.simulator import SimConfig, step
from tests.env._states import make_state


def test_comfort_cases():
    """c = 3 (KL, |v̇|<Θ), 2 (KL, |v̇|>=Θ, boundary included), 1 (CL/CR), 0 (ES) with Θ = 2."""
    behaviour = np.array([0, 0, 0, 1, 2, 3])
    accel = np.array([1.99, -2.0, 5.0, 0.0, 9.0, 0.0])
    assert comfort(behaviour, accel, 2.0).tolist() == [3, 2, 2, 1, 1, 0]


def test_velocity_flow_density_units():
    """Speeds 10 and 30 m/s: v̄ = 20 m/s = 44.74 mph; 2 cars on 100 m: ρ = 0.2 /10 m, flow = 4."""
    state = make_state(
        [[0.0, 50.0, 70.0]], [[0, 0, 1]], speed=[[10.0, 30.0, 99.0]], valid=[[True, True, False]], road_length=100.0
    )
    assert average_velocity(state)[0] == pytest.approx(20.0)
    assert to_mph(20.0) == pytest.approx(20.0 / 0.44704) and MPH == 0.44704
    assert density(state)[0] == pytest.approx(0.2)
    assert traffic_flow(state)[0] == pytest.approx(4.0)
    assert reward(np.array([20.0]), np.array([3.0]), 0.1)[0] == pytest.approx(5.0)


def test_min_headway_is_cav_forward_one_hop():
    """CAV at 0 behind an HDV at 30 (5 m cars): CAV headway 25 m; all-vehicle minimum includes the HDV's 65 m."""
    state = make_state([[0.0, 30.0]], [[0, 0]], is_cav=[[True, False]], road_length=100.0)
    nb = find_neighbours(state, 1)
    assert min_headway(state, nb)[0] == pytest.approx(25.0)
    assert min_headway(state, nb, cav_only=False)[0] == pytest.approx(25.0)  # HDV -> CAV across seam: 65
    lone = make_state([[0.0]], [[0]], is_cav=[[False]])
    assert min_headway(lone, find_neighbours(lone, 1))[0] == np.inf


def test_accumulator_means_and_reset():
    """Episode means equal the mean of the per-step values; reset(mask) clears only masked entries."""
    config = SimConfig()
    state = initial_state(FreewayConfig(), 2, np.random.default_rng(0))
    acc = EpisodeAccumulator(2, 30)
    speeds = []
    rng = np.random.default_rng(0)
    for _ in range(5):
        state, info = step(state, np.zeros(state.shape, np.int64), config, rng, Unshielded())
        metrics = step_metrics(state, info)
        speeds.append(metrics.mean_speed)
        acc.add(metrics, collided=info.collision)
    summary = acc.summary()
    np.testing.assert_allclose(summary["mean_speed"], np.mean(speeds, axis=0))
    assert summary["steps"].tolist() == [5, 5]
    acc.reset(np.array([True, False]))
    assert acc.summary()["steps"].tolist() == [0, 5]


def test_collision_onsets_count_new_contacts():
    """A contact lasting 3 steps counts once; a new contact later counts again."""
    acc = EpisodeAccumulator(1, 2)
    dummy = type("M", (), {})()  # a StepMetrics stand-in with quiet values
    for name in ("mean_speed", "comfort", "reward", "flow"):
        setattr(dummy, name, np.zeros(1))
    for name in ("lane_changes", "es_count", "interventions", "unsafe"):
        setattr(dummy, name, np.zeros(1, np.int64))
    dummy.min_headway = dummy.min_headway_all = np.full(1, 10.0)
    dummy.collision = dummy.cav_at_fault_collision = np.zeros(1, bool)
    dummy.time_lost, dummy.jam, dummy.n_moving = np.zeros(1), np.zeros(1), np.full(1, 2)
    for contact in (True, True, True, False, True):
        acc.add(dummy, collided=np.array([[contact, contact]]))
    assert acc.summary()["collision_onsets"][0] == 2


def test_outside_invariant_counted_apart_from_unsafe():
    """An Audit passed to step_metrics counts CAVs outside the invariant separately from unsafe actions, and the
    accumulator reports how many were outside at the first step (the start state)."""
    import types

    from cavshield.env.safety.hook import Unshielded
    from cavshield.env.simulator import SimConfig, step
    from tests.env._states import make_state

    state = make_state([[0.0, 10.0, 500.0]], [[0, 0, 0]], is_cav=[[True, False, True]])
    new, info = step(state, np.zeros((1, 3), np.int64), SimConfig(n_lanes=1), np.random.default_rng(0), Unshielded())
    audit = types.SimpleNamespace(
        unsafe=np.array([[False, False, True]]), outside_invariant=np.array([[True, True, False]])
    )
    m = step_metrics(new, info, unsafe=audit)
    assert m.unsafe[0] == 1 and m.outside_invariant[0] == 1  # the HDV's flag is not a CAV's
    acc = EpisodeAccumulator(1, 3)
    acc.add(m)
    later = step_metrics(new, info, unsafe=types.SimpleNamespace(unsafe=audit.unsafe, outside_invariant=~audit.unsafe))
    acc.add(later)
    summary = acc.summary()
    assert summary["outside_invariant"][0] == 2 and summary["outside_invariant_start"][0] == 1
    assert summary["unsafe"][0] == 2
