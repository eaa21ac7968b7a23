"""Shared Hypothesis strategies for the shield's property tests (imported by the proofs' twin tests too).

All physical values are drawn in SI units from ranges that cover highway driving with room to spare:
speeds in ``[0, MAX_SPEED]``, gaps in ``[0, MAX_GAP]``. Strategies return plain floats / numpy arrays
so that every back-end (numpy, exact ``Fraction``, z3) can consume them.

States inside the invariant and leader acceleration profiles come from the properties campaign's
strategies (:func:`cavshield.verify.strategies.invariant_states`, :func:`~cavshield.verify.strategies.leader_accel_profiles`),
so that the tests and ``cavshield verify`` draw the same adversaries.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from cavshield.shield.actions import Behaviour
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import NUM_ROLES, ShieldInput
from cavshield.shield.reachability import Box

#: Largest speed drawn (≈ 180 km/h). [m/s]
MAX_SPEED = 50.0
#: Largest gap drawn. [m]
MAX_GAP = 400.0


def finite_floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Finite floats in ``[lo, hi]`` (no NaN, no inf, no subnormals)."""
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=False)


def speeds(max_speed: float = MAX_SPEED) -> st.SearchStrategy[float]:
    """Speeds in ``[0, max_speed]`` [m/s], with 0 (standstill) drawn often."""
    return st.one_of(st.just(0.0), finite_floats(0.0, max_speed))


def gaps(max_gap: float = MAX_GAP) -> st.SearchStrategy[float]:
    """Bumper-to-bumper gaps in ``[0, max_gap]`` [m]."""
    return finite_floats(0.0, max_gap)


@st.composite
def shield_params(draw) -> ShieldParams:
    """Valid :class:`ShieldParams` satisfying the proof's side conditions (b_normal <= b_ego <= b_other, b_f <= b_ego, ρ >= ε)."""
    control_period = draw(st.sampled_from([0.05, 0.1, 0.2]))
    response_time = control_period * draw(st.sampled_from([1.0, 1.5, 2.0]))
    brake_other = draw(finite_floats(2.0, 10.0))
    brake_ego = draw(finite_floats(1.0, brake_other))
    brake_normal = draw(finite_floats(0.5, brake_ego))
    return ShieldParams(
        control_period=control_period,
        response_time=response_time,
        min_headway=draw(finite_floats(0.0, 30.0)),
        brake_ego=brake_ego,
        brake_other=brake_other,
        brake_normal=brake_normal,
        accel_max=draw(finite_floats(0.0, 4.0)),
        accel_other_max=draw(finite_floats(0.0, 4.0)),
        lane_change_duration=draw(st.sampled_from([1.0, 2.0, 3.0])),
        follower_response_time=draw(finite_floats(0.0, 1.5)),
        follower_brake=draw(finite_floats(0.5, brake_ego)),
        follower_min_headway=draw(finite_floats(0.0, 30.0)),
    )


@st.composite
def boxes(draw, lo: float, hi: float, max_width: float = 5.0) -> Box:
    """A scalar proper :class:`Box` inside ``[lo, hi]`` with width <= ``max_width``."""
    a = draw(finite_floats(lo, hi))
    w = draw(finite_floats(0.0, max_width))
    return Box(np.float64(a), np.float64(min(a + w, hi)))


@st.composite
def shield_inputs(draw, shape: tuple[int, ...] = (), absent_probability: float = 0.3) -> ShieldInput:
    """Random finite :class:`ShieldInput` of batch ``shape`` (any state, safe or not)."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    role_shape = shape + (NUM_ROLES,)
    n_lanes = rng.integers(1, 5, shape)
    lane = rng.integers(0, n_lanes)
    gap_lo = rng.uniform(-5.0, 250.0, role_shape)
    gap_lo = np.where(rng.random(role_shape) < absent_probability, np.inf, gap_lo)
    gap_hi = np.where(np.isfinite(gap_lo), gap_lo + rng.uniform(0.0, 3.0, role_shape), np.inf)
    v_lo = rng.uniform(0.0, 40.0, role_shape) * (rng.random(role_shape) > 0.1)
    v_hi = v_lo + rng.uniform(0.0, 2.0, role_shape)
    running = np.where(rng.random(shape) < 0.2, rng.integers(1, 3, shape), Behaviour.KL)
    return ShieldInput(
        speed=rng.uniform(0.0, 40.0, shape) * (rng.random(shape) > 0.1),
        lane=lane.astype(np.int64),
        n_lanes=n_lanes.astype(np.int64),
        running=np.asarray(running, dtype=np.int64),
        gap=Box(gap_lo, gap_hi),
        neighbour_speed=Box(v_lo, v_hi),
        proposed=rng.integers(0, 3, shape).astype(np.int64),
        desired_accel=rng.uniform(-8.0, 5.0, shape),
    )


def exact_params(params: ShieldParams):
    """A read-only view of ``params`` with every numeric field as an exact ``Fraction`` (for ``ops.EXACT``).

    ``Fraction(x)`` of a float is the float's exact binary value, so the exact and the float evaluation
    start from identical numbers; only the arithmetic differs.
    """
    import dataclasses
    import types
    from fractions import Fraction

    values = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
    return types.SimpleNamespace(**{k: (v if isinstance(v, bool) else Fraction(v)) for k, v in values.items()})
