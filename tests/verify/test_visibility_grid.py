"""The ``visibility`` part of ``cavshield verify``: Φ's phantom obstacle on a grid, with its negative control."""

from __future__ import annotations

import numpy as np

from cavshield.shield.params import ShieldParams
from cavshield.verify.config import load_config
from cavshield.verify.visibility_grid import check_visibility, run_visibility, visibility_points


def test_the_sound_shield_passes_and_the_negative_control_fails():
    """The default shield keeps every obstacle at the visibility limit stoppable (0 violations) while the shield
    that treats unknown road as free is refuted on the same grid (the check can fail)."""
    result = run_visibility(load_config(None), quick=True)
    assert result.violations == 0 and result.error is None and result.cases > 0
    assert result.details["negative_control_violations"] > 0
    assert result.margin > 0


def test_the_grid_samples_the_stopping_sight_distance_from_both_sides():
    """At every speed the F axis holds points just inside and just outside the invariant w.r.t. the obstacle."""
    params = ShieldParams()
    speed, visible = visibility_points(params, 11, 40.0)
    slack = visible - params.min_headway - speed**2 / (2 * params.brake_ego)
    for v in np.unique(speed):
        at = speed == v
        assert np.any((slack[at] > 0) & (slack[at] < 0.01)) and np.any((slack[at] < 0) & (slack[at] > -0.01))


def test_a_planted_optimistic_visibility_is_caught():
    """A shield told 1 m more known-free road than there is (a planted bug in the free-space bookkeeping) violates
    the stoppable check: the grid's boundary points catch a 1 m error."""
    params = ShieldParams()
    speed, visible = visibility_points(params, 41, 40.0)
    honest = check_visibility(params, speed, visible, params.accel_max, substeps=10)
    optimistic = check_visibility(params, speed, visible, params.accel_max, substeps=10, told=visible + 1.0)
    assert honest["violations"] == 0 and optimistic["stoppable_violations"] > 0
