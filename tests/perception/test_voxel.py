"""Pillar voxelisation invariants."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.perception.voxel import PillarConfig, default_backend, voxelize, voxelize_reference


def _cloud(n, seed=0):
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-2, 12, n), rng.uniform(-4, 4, n), rng.uniform(-1, 3, n), rng.uniform(0, 1, n)])
    # a dense cluster to exceed the per-pillar cap
    dense = np.column_stack([np.full(300, 5.05), np.full(300, 0.05), rng.uniform(0, 1, 300), rng.uniform(0, 1, 300)])
    return np.concatenate([pts, dense]).astype(np.float32)


CFG = PillarConfig(
    x_range=(0.0, 10.24), y_range=(-2.56, 2.56), z_range=(-0.5, 2.5), pillar_size=0.16, max_pillars=150, max_points=20
)


def test_points_lie_in_their_pillar_and_caps_hold():
    """Every kept point lies inside its pillar's cell and range; caps on points and pillars hold."""
    pts = _cloud(4000)
    p = voxelize(pts, CFG)
    ny, nx = CFG.grid_shape
    assert len(p.coords) <= CFG.max_pillars and p.num_points.max() <= CFG.max_points
    assert np.array_equal(np.bincount(p.point_pillar, minlength=len(p.coords)), p.num_points)
    x, y = p.features[:, 0], p.features[:, 1]
    row, col = p.coords[p.point_pillar, 0], p.coords[p.point_pillar, 1]
    assert np.all(np.floor((x - CFG.x_range[0]) / CFG.pillar_size) == col)
    assert np.all(np.floor((y - CFG.y_range[0]) / CFG.pillar_size) == row)
    assert len(np.unique(row * nx + col)) == len(p.coords)


def test_feature_offsets_sum_to_zero_per_pillar():
    """The offsets from the pillar mean sum to 0 in every pillar; centre offsets lie within ±size/2."""
    p = voxelize(_cloud(3000, 1), CFG)
    sums = np.zeros((len(p.coords), 3))
    np.add.at(sums, p.point_pillar, p.features[:, 4:7].astype(np.float64))
    assert np.allclose(sums, 0.0, atol=1e-3)
    assert np.all(np.abs(p.features[:, 7:9]) <= CFG.pillar_size / 2 + 1e-5)


def test_densest_pillars_are_kept_when_over_the_cap():
    """With more non-empty pillars than the cap, the kept ones have at least as many points as any dropped one."""
    pts = _cloud(4000, 2)
    full = voxelize(pts, PillarConfig(**{**CFG.__dict__, "max_pillars": 100000}))
    kept = voxelize(pts, CFG)
    assert len(full.coords) > CFG.max_pillars
    assert kept.num_points.min() >= np.sort(full.num_points)[::-1][CFG.max_pillars]


def test_bad_config_raises():
    """A range that is not a whole number of pillars is rejected."""
    with pytest.raises(ValueError, match="whole number"):
        PillarConfig(x_range=(0.0, 10.0), pillar_size=0.16)


def _assert_same_pillars(a, b):
    for field in ("features", "point_pillar", "coords", "num_points"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), field


BACKENDS = ["numpy"] + (["numba"] if default_backend() == "numba" else [])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("max_pillars", [40, 150, 100000])
def test_fast_voxelisation_equals_the_reference(seed, max_pillars, backend):
    """voxelize (numpy and compiled) gives bit-identical pillars to voxelize_reference, with and without the pillar
    and point caps."""
    rng = np.random.default_rng(seed)
    pts = _cloud(int(rng.integers(1, 5000)), seed)
    pts = pts[rng.permutation(len(pts))]  # the dense cluster interleaved with the rest
    cfg = PillarConfig(**{**CFG.__dict__, "max_pillars": max_pillars})
    _assert_same_pillars(voxelize(pts, cfg, backend=backend), voxelize_reference(pts, cfg))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 400), st.integers(1, 8), st.sampled_from(BACKENDS))
def test_fast_voxelisation_equals_the_reference_on_random_clouds(seed, n, max_points, backend):
    """Property: for any cloud (possibly empty, many points per pillar) both voxelisers agree bit for bit."""
    rng = np.random.default_rng(seed)
    pts = np.column_stack(
        [rng.uniform(-1, 3, n), rng.uniform(-1, 1, n), rng.uniform(-1, 3, n), rng.uniform(0, 1, n)]
    ).astype(np.float32)
    cfg = PillarConfig(
        x_range=(0.0, 1.28), y_range=(-0.64, 0.64), pillar_size=0.32, max_pillars=5, max_points=max_points
    )
    _assert_same_pillars(voxelize(pts, cfg, backend=backend), voxelize_reference(pts, cfg))


@pytest.mark.parametrize("backend", BACKENDS)
def test_fast_voxelisation_equals_the_reference_on_a_lidar_frame(backend):
    """On a full simulated LIDAR scan with the detector's default grid every voxeliser agrees bit for bit."""
    from cavshield.perception.data import generate_frames

    cloud = generate_frames(1, 3, camera=None)[0].cloud
    cfg = PillarConfig()
    _assert_same_pillars(voxelize(cloud, cfg, backend=backend), voxelize_reference(cloud, cfg))


def test_bad_backend_names_the_function():
    with pytest.raises(ValueError, match="voxelize: backend"):
        voxelize(_cloud(10, 0), CFG, backend="cuda")
