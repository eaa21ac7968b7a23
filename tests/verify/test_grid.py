"""The exhaustive grid check: coverage, soundness on the default shield, planted bugs found, --workers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cavshield.shield.params import ShieldParams
from cavshield.verify.config import GridSpec, UncertaintyBounds, VerifyConfig
from cavshield.verify.grid import (
    BOUNDARY_NAMES,
    boundary_gaps,
    chunk_bounds,
    grid_size,
    neighbour_profiles,
    point_states,
    run_grid,
)
from cavshield.verify.replay import replay_grid
from tests.verify.planted import PLANTED

#: A small grid for tests: 15 x 15 speeds x (25 + 4 x 8) gaps = 12,825 longitudinal points, and
#: 3^4 x 4^3 = 5,184 lane-change points.
SMALL = GridSpec(n_speed=15, n_gap=25, substeps=5, chunk_points=4000, lc_n_speed=3, lc_n_gap=3)


def test_default_grid_has_at_least_ten_million_points():
    """The default grid: 213^2 speed pairs x (200 uniform + 4 boundaries x 8 offsets) gaps >= 10^7."""
    assert grid_size(GridSpec()) == 213 * 213 * (200 + 4 * 8)
    assert grid_size(GridSpec()) >= 10**7


def test_chunks_cover_the_grid_once():
    """The fixed work units partition [0, grid_size) without gaps or overlaps."""
    bounds = chunk_bounds(SMALL)
    assert bounds[0][0] == 0 and bounds[-1][1] == grid_size(SMALL)
    assert all(a[1] == b[0] for a, b in zip(bounds, bounds[1:]))


def test_neighbour_profiles_are_the_bang_bang_corners():
    """2 constant corners + 2 switched orders at each of 3 switch fractions = 8 behaviours, all at the bounds."""
    params = ShieldParams()
    profiles = neighbour_profiles(params, GridSpec())
    assert len(profiles) == 8
    for p in profiles:
        assert {p.accel_first, p.accel_second} <= {-params.brake_other, params.accel_other_max}
        assert 0 < p.switch_time <= params.control_period


def test_boundary_points_sit_on_the_boundaries():
    """Boundary points are the oracle's boundary gap plus the configured offset (invariant: D_s + (v_e^2 - v_l^2)/12)."""
    params = ShieldParams()
    shape = (SMALL.n_speed, SMALL.n_speed, SMALL.n_gap + len(BOUNDARY_NAMES) * len(SMALL.boundary_offsets))
    i_e, i_l = 14, 3  # v_e = 40 m/s, v_l = 3 * 40 / 14 m/s
    first_boundary = np.ravel_multi_index((i_e, i_l, SMALL.n_gap), shape)
    gap, v_e, v_l = point_states(first_boundary, first_boundary + len(SMALL.boundary_offsets), SMALL, params)
    expected = params.min_headway + (40.0**2 - (3 * 40 / 14) ** 2) / 12
    np.testing.assert_allclose(gap, expected + np.array(SMALL.boundary_offsets), rtol=0, atol=1e-12)
    assert np.all(v_e == 40.0)
    np.testing.assert_allclose(boundary_gaps(v_e[:1], v_l[:1], params)[0, 0], expected)


def test_sound_default_finds_no_violation():
    """The default shield passes every case of the small grid, with a positive smallest margin."""
    result = run_grid(VerifyConfig(grid=SMALL), progress=False)
    assert result.violations == 0, result.counterexample
    assert result.cases > 0 and result.margin > 0
    assert result.details["cases_by_check"]["emergency_available"] > 0


def test_sound_default_with_uncertainty_finds_no_violation():
    """With perception bounds and a V2V age the shield (widening its boxes) still passes every corner."""
    config = VerifyConfig(bounds=UncertaintyBounds(0.5, 0.3, 0.2), grid=SMALL)
    result = run_grid(config, progress=False)
    assert result.violations == 0, result.counterexample
    assert result.details["cases_by_check"]["accepted"] > 0


@pytest.mark.parametrize("name", sorted(PLANTED))
def test_planted_bug_is_found_and_replays(name):
    """Each planted bug gives violations, and the saved counterexample reproduces under --replay."""
    config = VerifyConfig(shield=PLANTED[name], grid=SMALL)
    result = run_grid(config, progress=False)
    assert result.violations > 0 and result.margin < 0
    case = result.counterexample["case"]
    assert replay_grid(config, case) is True


def test_planted_ignored_uncertainty_is_found():
    """A shield told no bounds while the measurements err by 2 m / 1 m/s accepts unsafe cases (errors matter)."""
    measured = VerifyConfig(bounds=UncertaintyBounds(2.0, 1.0, 0.0), grid=SMALL)
    # The shield receives the bounds from the config: shrink its knowledge by passing zero bounds to the
    # decision while the grid uses the true ones (a planted "ignores perception error" bug).
    from cavshield.verify import adapter

    original = adapter.measured_shield_input

    def ignores_bounds(gap, speed, v_e, desired, params, bounds, age=0.0, ego_travel=0.0):
        return original(gap, speed, v_e, desired, params, UncertaintyBounds(), age, ego_travel)

    try:
        adapter.measured_shield_input = ignores_bounds
        result = run_grid(measured, progress=False)
    finally:
        adapter.measured_shield_input = original
    assert result.violations > 0


def test_results_identical_for_any_worker_count():
    """--workers 2 gives exactly the result of --workers 1 (fixed units, ordered merge)."""
    config = VerifyConfig(shield=PLANTED["no_epsilon"], grid=dataclasses.replace(SMALL, chunk_points=3000))
    one = run_grid(config, workers=1, progress=False)
    two = run_grid(config, workers=2, progress=False)
    assert (one.cases, one.violations, one.margin) == (two.cases, two.violations, two.margin)
    assert one.counterexample == two.counterexample
    assert one.details["smallest_margin_case"] == two.details["smallest_margin_case"]
    assert math.isfinite(one.margin)


def test_default_chunk_arrays_fit_the_memory_budget():
    """The largest per-chunk array, (chunk_points, 8 corners, substeps) float64, is ~42 MB: far below 2 GiB.

    32768 x 8 x 20 x 8 B = 41.9 MB; a chunk holds a handful of such temporaries per process (measured peak
    RSS of one process: about 130 MiB).
    """
    spec = GridSpec()
    largest = spec.chunk_points * len(neighbour_profiles(ShieldParams(), spec)) * spec.substeps * 8
    assert largest == 32768 * 8 * 20 * 8
    assert 10 * largest * 2 < 2 * 1024**3  # ten temporaries in each of two workers


def test_own_state_error_corners_pass_and_are_needed():
    """Own-speed and own-position bounds add the own-error measurement corners (x 4); the shield told them passes
    every case of the grid (delay grid included); one that ignores them while its own speed and position are
    measured off by them accepts unsafe cases."""
    from cavshield.verify import adapter

    bounds = UncertaintyBounds(own_speed_error=0.5, own_position_error=0.5)
    corners = adapter.measurement_corners(bounds)
    assert len(corners) == 4 and {(c.own_speed_sign, c.own_position_sign) for c in corners} == {
        (-1, -1), (-1, 1), (1, -1), (1, 1)
    }  # fmt: skip
    config = VerifyConfig(bounds=bounds, grid=SMALL)
    result = run_grid(config, progress=False, lane_changes=False)
    assert result.violations == 0, result.counterexample
    original = adapter.measured_shield_input

    def ignores_own_error(gap, speed, v_e, desired, params, told, age=0.0, ego_travel=0.0):
        told = dataclasses.replace(told, own_speed_error=0.0, own_position_error=0.0)
        return original(gap, speed, v_e, desired, params, told, age, ego_travel)

    try:
        adapter.measured_shield_input = ignores_own_error
        planted = run_grid(config, progress=False, lane_changes=False)
    finally:
        adapter.measured_shield_input = original
    assert planted.violations > 0
