"""Tests of cavshield.shield.reachability: interval operations, reachable boxes, measurement widening, occupancy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield.reachability import (
    Box,
    box_add,
    box_clip_below,
    box_contains,
    box_hull,
    box_intersect,
    box_sub,
    box_widen,
    braking_travel,
    lane_change_occupancy,
    measurement_box,
    neighbour_box_now,
    reachable_box,
)
from tests.strategies import finite_floats, speeds

BRAKE, ACCEL = 6.0, 3.0  # [m/s^2] b_other, a_other_max of the default ShieldParams
DT = 0.1  # [s]


def simulate(s0: float, v0: float, accels: np.ndarray, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """Exact double integrator with the speed clamped at 0 (the simulator's model)."""
    s, v = [s0], [v0]
    for a in accels:
        v_end = v[-1] + a * dt
        if v_end >= 0:
            s.append(s[-1] + dt * (v[-1] + v_end) / 2)
            v.append(v_end)
        else:
            s.append(s[-1] + v[-1] ** 2 / (2 * -a))
            v.append(0.0)
    return np.array(s), np.array(v)


def test_interval_rules():
    """Each interval operation follows the rule in its docstring."""
    a, b = Box(np.array(1.0), np.array(3.0)), Box(np.array(-1.0), np.array(0.5))
    assert (box_add(a, b).lo, box_add(a, b).hi) == (0.0, 3.5)  # [1 + -1, 3 + 0.5]
    assert (box_sub(a, b).lo, box_sub(a, b).hi) == (0.5, 4.0)  # [1 - 0.5, 3 - -1]
    assert (box_widen(a, 0.5).lo, box_widen(a, 0.5).hi) == (0.5, 3.5)
    assert (box_clip_below(b, 0.0).lo, box_clip_below(b, 0.0).hi) == (0.0, 0.5)
    assert (box_hull(a, b).lo, box_hull(a, b).hi) == (-1.0, 3.0)
    assert (box_intersect(a, b).lo, box_intersect(a, b).hi) == (1.0, 0.5)  # disjoint: improper
    assert bool(box_contains(a, 2.0)) and not bool(box_contains(a, 3.5))


@given(
    finite_floats(-50, 50),
    finite_floats(0, 10),
    finite_floats(-50, 50),
    finite_floats(0, 10),
    finite_floats(-100, 100),
    finite_floats(-100, 100),
)
def test_sub_contains_all_differences(a_lo, a_w, b_lo, b_w, fa, fb):
    """x ∈ a and y ∈ b imply x - y ∈ box_sub(a, b) and x + y ∈ box_add(a, b)."""
    a, b = Box(a_lo, a_lo + a_w), Box(b_lo, b_lo + b_w)
    x = a_lo + a_w * (fa % 1.0 if a_w else 0.0)
    y = b_lo + b_w * (fb % 1.0 if b_w else 0.0)
    assert box_contains(box_sub(a, b), x - y, 1e-9)
    assert box_contains(box_add(a, b), x + y, 1e-9)


def test_braking_travel_anchor():
    """20 m/s braking at 6 m/s^2 stops after 20/6 s and 400/12 = 33.33 m (highway-env style anchor)."""
    assert braking_travel(20.0, 6.0, 10.0) == pytest.approx(400 / 12)
    assert braking_travel(20.0, 6.0, 1.0) == pytest.approx(20 - 3)  # v t - b t^2 / 2


@settings(max_examples=60, deadline=None)
@given(
    finite_floats(0, 200),
    finite_floats(0, 3),
    speeds(40.0),
    finite_floats(0, 2),
    st.integers(0, 2**32 - 1),
    st.sampled_from(["random", "hard_brake", "full_accel", "brake_release"]),
)
def test_sampled_trajectories_stay_in_reachable_boxes(s0, s_width, v0, v_width, seed, kind):
    """Every trajectory from inside the initial box under accel ∈ [-b, a] stays in the box at every step."""
    rng = np.random.default_rng(seed)
    n = 80
    start_s = s0 + rng.uniform(0, s_width)
    start_v = v0 + rng.uniform(0, v_width)
    if kind == "random":
        accels = rng.uniform(-BRAKE, ACCEL, n)
    elif kind == "hard_brake":
        accels = np.full(n, -BRAKE)
    elif kind == "full_accel":
        accels = np.full(n, ACCEL)
    else:
        accels = np.where((np.arange(n) // 7) % 2 == 0, -BRAKE, ACCEL)
    s, v = simulate(start_s, start_v, accels)
    t = np.arange(n + 1) * DT
    pos, vel = reachable_box(Box(s0, s0 + s_width), Box(v0, v0 + v_width), t, BRAKE, ACCEL)
    assert np.all(box_contains(pos, s, 1e-9)), "position left its reachable box"
    assert np.all(box_contains(vel, v, 1e-9)), "speed left its reachable box"


def test_reachable_bounds_are_attained():
    """The box bounds are tight: they are the braking-to-stop and full-acceleration trajectories."""
    n = 50
    s_lo, v_lo = simulate(10.0, 12.0, np.full(n, -BRAKE))
    s_hi, v_hi = simulate(12.0, 14.0, np.full(n, ACCEL))
    t = np.arange(n + 1) * DT
    pos, vel = reachable_box(Box(10.0, 12.0), Box(12.0, 14.0), t, BRAKE, ACCEL)
    np.testing.assert_allclose(pos.lo, s_lo, atol=1e-9)
    np.testing.assert_allclose(pos.hi, s_hi, atol=1e-9)
    np.testing.assert_allclose(vel.lo, v_lo, atol=1e-9)
    np.testing.assert_allclose(vel.hi, v_hi, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    finite_floats(5, 150),
    speeds(35.0),
    finite_floats(0, 2),
    finite_floats(0, 1),
    finite_floats(0, 0.5),
    st.integers(0, 2**32 - 1),
)
def test_aged_noisy_measurement_contains_truth(gap_then, v_then, pos_err, speed_err, age, seed):
    """A measurement with bounded error, ``age`` seconds old, gives a box containing the true gap now."""
    rng = np.random.default_rng(seed)
    measured_gap = gap_then + rng.uniform(-pos_err, pos_err)
    measured_speed = max(v_then + rng.uniform(-speed_err, speed_err), 0.0)
    steps = int(round(age / 0.01))
    accels = rng.uniform(-BRAKE, ACCEL, steps)
    s, _ = simulate(0.0, v_then, accels, dt=0.01)
    ego_travel = rng.uniform(0, 20) * age
    true_gap_now = gap_then + s[-1] - ego_travel
    gap_box, speed_box = neighbour_box_now(
        measured_gap, measured_speed, pos_err, speed_err, steps * 0.01, BRAKE, ACCEL, ego_travel
    )
    assert box_contains(gap_box, true_gap_now, 1e-9)
    assert float(speed_box.lo) >= 0.0


def test_absent_neighbour_stays_absent():
    """The +inf "no vehicle" sentinel survives widening and propagation."""
    gap, speed = neighbour_box_now(np.inf, 0.0, 1.0, 1.0, 0.3, BRAKE, ACCEL, 5.0)
    assert np.isposinf(gap.lo) and np.isposinf(gap.hi)
    assert np.isposinf(measurement_box(np.inf, 2.0).lo)


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_reachable_box_batch_shapes(shape):
    """Boxes broadcast over any batch shape and a trailing horizon axis."""
    s = np.zeros(shape)
    v = np.full(shape, 10.0)
    t = np.arange(5) * DT
    pos, vel = reachable_box(Box(s[..., None], s[..., None]), Box(v[..., None], v[..., None]), t, BRAKE, ACCEL)
    assert pos.lo.shape == shape + (5,) and vel.hi.shape == shape + (5,)


def test_lane_change_occupancy():
    """A lane change occupies both lanes until it completes, then the target lane only; none: source only."""
    t = np.arange(25) * DT
    in_source, in_target = lane_change_occupancy(0.0, 2.0, t)
    assert in_source[:20].all() and not in_source[20:].any()  # both lanes for 20 steps of 0.1 s
    assert in_target.all()
    in_source, in_target = lane_change_occupancy(1.5, 2.0, t)  # 0.5 s left
    assert in_source[:5].all() and not in_source[5:].any()
    in_source, in_target = lane_change_occupancy(-1.0, 2.0, t)
    assert in_source.all() and not in_target.any()
