"""The grid's ground-truth oracle: exact piecewise-constant-acceleration motion."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from cavshield.shield.ops import EXACT
from cavshield.shield.params import ShieldParams
from cavshield.verify.kinematics import advance, advance_bang_bang, invariant_margin


def test_anchor_constant_speed():
    """20 m/s for 2 s covers 40 m (highway-env's anchor)."""
    distance, speed = advance(20.0, 0.0, 2.0)
    assert float(distance) == 40.0 and float(speed) == 20.0


def test_anchor_stop_inside_interval():
    """Braking at 6 m/s^2 from 27.78 m/s for 10 s stops after 27.78^2 / 12 = 64.31 m."""
    distance, speed = advance(27.78, -6.0, 10.0)
    assert float(distance) == pytest.approx(27.78**2 / 12)
    assert float(speed) == 0.0


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_batch_shapes(shape):
    """advance broadcasts over any batch shape and matches v t + a t^2 / 2 while moving."""
    rng = np.random.default_rng(0)
    v = rng.uniform(5, 30, shape)
    a = rng.uniform(-3, 3, shape)
    distance, speed = advance(v, a, 0.5)
    np.testing.assert_allclose(distance, v * 0.5 + a * 0.125)
    np.testing.assert_allclose(speed, v + 0.5 * a)


def test_bang_bang_is_two_constant_phases():
    """A bang-bang profile equals advancing twice: 10 m/s, -6 for 0.5 s (4.25 m, 7 m/s), +3 for 0.5 s."""
    distance, speed = advance_bang_bang(10.0, -6.0, 3.0, 0.5, 1.0)
    assert float(distance) == pytest.approx(4.25 + 7 * 0.5 + 3 * 0.125)
    assert float(speed) == pytest.approx(8.5)


def test_bang_bang_before_switch_is_first_phase():
    """Before the switch instant only the first acceleration acts."""
    d1, v1 = advance_bang_bang(10.0, -6.0, 3.0, 0.5, 0.3)
    d2, v2 = advance(10.0, -6.0, 0.3)
    assert float(d1) == float(d2) and float(v1) == float(v2)


def test_exact_and_float_agree():
    """Fraction and float64 evaluations agree to round-off on random cases."""
    rng = np.random.default_rng(1)
    for _ in range(50):
        v, a1, a2, sw, t = rng.uniform(0, 40), rng.uniform(-6, 3), rng.uniform(-6, 3), rng.uniform(0, 0.1), 0.1
        df, vf = advance_bang_bang(v, a1, a2, sw, t)
        de, ve = advance_bang_bang(*(Fraction(x) for x in (v, a1, a2, sw, t)), ops=EXACT)
        assert float(df) == pytest.approx(float(de), abs=1e-12)
        assert float(vf) == pytest.approx(float(ve), abs=1e-12)


def test_invariant_margin_closed_form():
    """Slack = gap - D_s - max(0, v_e^2/(2 b_ego) - v_l^2/(2 b_other)): 40 - 18.5 - (400 - 100)/12 = -3.5."""
    assert float(invariant_margin(40.0, 20.0, 10.0, ShieldParams())) == pytest.approx(-3.5)
    # A faster leader: the max(0, .) clamps, slack = gap - D_s.
    assert float(invariant_margin(40.0, 10.0, 20.0, ShieldParams())) == pytest.approx(21.5)
