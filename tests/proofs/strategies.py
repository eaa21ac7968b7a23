"""Hypothesis strategies of the proofs' twin tests (additions to ``tests/strategies.py``, kept here)."""

from __future__ import annotations

from hypothesis import strategies as st

from tests.strategies import finite_floats, speeds

#: Largest speed drawn in the twin tests (≈ 144 km/h). [m/s]
TWIN_MAX_SPEED = 40.0


@st.composite
def ego_holds(draw, brake_ego: float, accel_max: float) -> tuple[float, float, float, float]:
    """``(v, a, t, tau)``: speed, an acceleration in ``[-b_ego, a_max + 2]``, and ``0 <= t <= tau <= 3`` s."""
    v = draw(speeds(TWIN_MAX_SPEED))
    a = draw(finite_floats(-brake_ego, accel_max + 2.0))
    tau = draw(finite_floats(0.0, 3.0))
    t = draw(finite_floats(0.0, 1.0)) * tau
    return v, a, t, tau


@st.composite
def safe_states(draw, params, margin: float = 1e-3) -> tuple[float, float, float, float]:
    """``(gap, v_e, v_l, a)`` with a in ``[-b_ego, a_max]`` safe to hold for ρ with a slack >= ``margin`` m."""
    from cavshield.shield.safe_distance import safe_distance

    v_e = draw(speeds(TWIN_MAX_SPEED))
    v_l = draw(speeds(TWIN_MAX_SPEED))
    a = draw(finite_floats(-params.brake_ego, params.accel_max))
    slack = draw(st.one_of(finite_floats(margin, 1.0), finite_floats(margin, 50.0)))
    gap = float(safe_distance(v_e, v_l, a, params.response_time, params)) + slack
    return gap, v_e, v_l, a
