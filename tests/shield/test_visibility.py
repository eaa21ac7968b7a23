"""The phantom stationary obstacle at the visibility limit (:mod:`cavshield.shield.visibility`, Φ's
``ShieldInput.visible_distance``), with a closed-loop negative control."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from cavshield.shield.actions import Behaviour
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import make_input
from cavshield.shield.safe_distance import invariant_holds, is_safe_distance
from cavshield.shield.visibility import phantom_leader

P = ShieldParams()


def _decide(speed, visible, leader_gap=np.inf, leader_speed=0.0, desired=3.0):
    inputs = make_input(speed, 0, leader_gap=leader_gap, leader_speed=leader_speed, desired_accel=desired)
    shape = np.shape(inputs.speed)
    if visible is not None:
        inputs = dataclasses.replace(inputs, visible_distance=np.broadcast_to(visible, shape + (3,)).astype(float))
    return map_actions(inputs, P)


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_infinite_visibility_is_the_old_shield(shape):
    """visible_distance = +inf gives exactly the decision without the field (None), for any batch shape."""
    rng = np.random.default_rng(0)
    speed = rng.uniform(0, 35, shape)
    gap = rng.uniform(10, 200, shape)
    a = _decide(speed, None, gap, 20.0)
    b = _decide(speed, np.inf, gap, 20.0)
    for field in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name))


def test_phantom_leader_anchor():
    """F = 60 m ahead of a leader at 80 m: the phantom (60 m, 0 m/s) leads; a leader at 40 m stays."""
    assert [float(x) for x in phantom_leader(np.array([80.0, 40.0]), np.array([25.0, 25.0]), 60.0)[0]] == [60.0, 40.0]


@settings(max_examples=300, deadline=None)
@given(
    speed=st.floats(0.0, 40.0),
    visible=st.floats(0.0, 300.0),
    leader_gap=st.floats(0.0, 400.0) | st.just(np.inf),
    desired=st.floats(-6.0, 3.0),
)
@example(speed=30.0, visible=60.0, leader_gap=np.inf, desired=3.0)
def test_applied_acceleration_keeps_a_stop_before_the_visibility_limit(speed, visible, leader_gap, desired):
    """Twin of L13: whenever the ego starts able to stop before the visibility limit and the real leader is
    beyond it, Φ's applied acceleration is safe w.r.t. a stationary obstacle at the limit."""
    if not (visible < leader_gap and invariant_holds(visible, speed, 0.0, P)):
        return
    d = _decide(speed, visible, leader_gap, 20.0, desired)
    assert bool(is_safe_distance(visible, speed, 0.0, float(d.accel), P.response_time, P))


def _closed_loop(use_phantom: bool, speed0=30.0, known_free=100.0, sight=40.0, steps=300) -> float:
    """An ego at ``speed0`` before a blind corner: the road is known free for ``known_free`` [m] (its end is a
    fixed point: the corner hides what lies beyond), a stationary obstacle stands 1 m beyond that end, and the
    ego detects it only within ``sight`` [m] (the sight line around the corner). The initial state is inside
    the invariant w.r.t. the phantom (96.5 m needed at 30 m/s). Returns the smallest headway over the run. [m]"""
    gap, v, end = known_free + 1.0, speed0, known_free
    smallest = gap
    dt = P.control_period
    for _ in range(steps):
        seen = gap <= sight
        inputs = make_input(v, int(Behaviour.KL), leader_gap=gap if seen else np.inf, desired_accel=3.0)
        if use_phantom:
            inputs = dataclasses.replace(inputs, visible_distance=np.full((3,), max(end, 0.0)))
        a = float(map_actions(inputs, P).accel)
        stop = v + a * dt < 0
        moved = v * v / (-2 * a) if stop else v * dt + a * dt * dt / 2
        v = 0.0 if stop else v + a * dt
        gap -= moved
        end -= moved
        smallest = min(smallest, gap)
    return smallest


def test_closed_loop_negative_control():
    """Treating unknown road as free (no phantom) runs the ego into a stationary obstacle hidden just beyond
    its known-free road (collision: headway < 0); with the phantom it stops with headway > D_s."""
    assert _closed_loop(use_phantom=False) < 0.0
    assert _closed_loop(use_phantom=True) > P.min_headway


def test_invalid_visible_distance():
    """A visible distance of the wrong shape, NaN or negative is refused naming the field."""
    base = make_input(20.0, 0)
    for bad in (np.zeros(2), np.array([np.nan, 1.0, 1.0]), np.array([-1.0, 1.0, 1.0])):
        with pytest.raises(ValueError, match="visible_distance"):
            map_actions(dataclasses.replace(base, visible_distance=bad), P)
