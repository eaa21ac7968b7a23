"""Pillar voxelisation (Lang et al., PointPillars, CVPR 2019).

The x–y plane of the detection range is cut into square pillars of ``pillar_size`` (paper: 0.16 m);
each point falls into one pillar. At most ``max_pillars`` non-empty pillars are kept (paper: 12,000;
when there are more, the ones with the most points are kept) and at most ``max_points`` points per
pillar (paper: 100; the first ones in scan order). Each point gets PointPillars' 9 features::

    x, y, z, r,  x - x̄, y - ȳ, z - z̄  (offset from the mean of its pillar's kept points),
    x - x_p, y - y_p                   (offset from the pillar's x–y centre)

The pillar feature net (in :mod:`cavshield.perception.detector`) reduces them per pillar with a max, so the
points are kept as a flat list with their pillar index instead of a padded (P, N, 9) tensor; the
two are equivalent (padding rows are zeros that a ReLU + max ignores).

Three implementations give identical pillars (bit for bit): :func:`voxelize` (one stable sort of the flat
cell index, run boundaries from a shifted comparison, per-pillar sums by ``np.bincount``, features written
into one preallocated float32 array), its compiled twin (``backend="numba"``: a counting sort by cell, O(points +
cells), the sums accumulated in the same order) and the readable :func:`voxelize_reference` (``np.unique`` and
``np.add.at``), kept as the reference that the tests compare against. The compiled path needs numba (optional,
loaded lazily; ``CAVSHIELD_NO_NUMBA=1`` selects numpy) and serves frames with at most ``max_pillars`` pillars;
the rare frame with more goes to the numpy path.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Number of per-point features (module docstring).
NUM_POINT_FEATURES = 9


@dataclasses.dataclass(frozen=True)
class PillarConfig:
    """Detection range and pillar grid."""

    x_range: tuple[float, float] = (0.0, 40.96)
    """Forward extent of the detection range. [m]"""
    y_range: tuple[float, float] = (-10.24, 10.24)
    """Lateral extent (covers three 4 m lanes either side of any ego lane of a 3-lane road). [m]"""
    z_range: tuple[float, float] = (-0.5, 3.0)
    """Vertical extent, ego frame (ground at z = 0). [m]"""
    pillar_size: float = 0.16
    """Pillar edge (paper 0.16). [m]"""
    max_pillars: int = 12000
    """Most non-empty pillars kept (paper 12,000)."""
    max_points: int = 100
    """Most points kept per pillar (paper 100)."""

    def __post_init__(self) -> None:
        if self.pillar_size <= 0:
            raise ValueError(f"PillarConfig.pillar_size must be > 0, got {self.pillar_size}")
        for name in ("x_range", "y_range", "z_range"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"PillarConfig.{name} must be increasing, got {(lo, hi)}")
        if self.max_pillars < 1 or self.max_points < 1:
            raise ValueError("PillarConfig.max_pillars and max_points must be >= 1")
        for name in ("x_range", "y_range"):
            lo, hi = getattr(self, name)
            cells = (hi - lo) / self.pillar_size
            if abs(cells - round(cells)) > 1e-6:
                raise ValueError(f"PillarConfig.{name} must be a whole number of pillars, got {cells:.3f}")

    @property
    def grid_shape(self) -> tuple[int, int]:
        """``(ny, nx)`` pillars of the pseudo-image (rows along y, columns along x)."""
        ny = int(round((self.y_range[1] - self.y_range[0]) / self.pillar_size))
        nx = int(round((self.x_range[1] - self.x_range[0]) / self.pillar_size))
        return ny, nx


@dataclasses.dataclass(frozen=True)
class Pillars:
    """Voxelised point cloud of one frame.

    Fields:
        features: float32 (Q, 9) features of the kept points (module docstring).
        point_pillar: int64 (Q,) pillar index of each kept point, in ``[0, P)``.
        coords: int64 (P, 2) ``(row, col)`` = ``(iy, ix)`` grid cell of each pillar.
        num_points: int64 (P,) number of kept points per pillar.
    """

    features: np.ndarray
    point_pillar: np.ndarray
    coords: np.ndarray
    num_points: np.ndarray


def _check_points(points: np.ndarray) -> None:
    if points.ndim != 2 or points.shape[1] < 4:
        raise ValueError(f"points must have shape (P, 4), got {points.shape}")


def _point_cells(points: np.ndarray, config: PillarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Indices (Q,) of the points inside the range and their flat cells ``row·nx + col`` (Q,)."""
    ny, nx = config.grid_shape
    (x0, _), (y0, _), (z0, z1) = config.x_range, config.y_range, config.z_range
    ix = np.floor((points[:, 0] - x0) / config.pillar_size).astype(np.int64)
    iy = np.floor((points[:, 1] - y0) / config.pillar_size).astype(np.int64)
    ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) & (points[:, 2] >= z0) & (points[:, 2] < z1)
    idx = np.flatnonzero(ok)
    return idx, iy[idx] * nx + ix[idx]


def _counting_voxelize_py(cell, idx, points, n_cells, max_points, x0, y0, size, nx):  # pragma: no cover - numba
    """Compiled voxelisation of in-range points (``cell`` flat cells, ``idx`` their rows in ``points``, scan
    order): a stable counting sort by cell, then per pillar the first ``max_points`` points, their mean and the
    pillar centre offsets. Returns ``(features (Q, 9) float32, point_pillar (Q,), uniq cells (P,), counts (P,))``."""
    n = cell.shape[0]
    per_cell = np.zeros(n_cells + 1, np.int64)
    for q in range(n):
        per_cell[cell[q] + 1] += 1
    n_pillars = 0
    for c in range(n_cells):
        if per_cell[c + 1] > 0:
            n_pillars += 1
        per_cell[c + 1] += per_cell[c]
    order = np.empty(n, np.int64)
    fill = per_cell[:n_cells].copy()
    for q in range(n):
        order[fill[cell[q]]] = idx[q]
        fill[cell[q]] += 1
    uniq = np.empty(n_pillars, np.int64)
    counts = np.empty(n_pillars, np.int64)
    kept = 0
    p = 0
    for c in range(n_cells):
        m = per_cell[c + 1] - per_cell[c]
        if m > 0:
            uniq[p] = c
            counts[p] = min(m, max_points)
            kept += counts[p]
            p += 1
    features = np.empty((kept, 9), np.float32)
    pillar = np.empty(kept, np.int64)
    out = 0
    for p in range(n_pillars):
        start = per_cell[uniq[p]]
        k = counts[p]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for j in range(k):
            row = order[start + j]
            sx += np.float64(points[row, 0])
            sy += np.float64(points[row, 1])
            sz += np.float64(points[row, 2])
        mx, my, mz = sx / k, sy / k, sz / k
        cx = x0 + (uniq[p] % nx + 0.5) * size
        cy = y0 + (uniq[p] // nx + 0.5) * size
        for j in range(k):
            row = order[start + j]
            x, y, z = np.float64(points[row, 0]), np.float64(points[row, 1]), np.float64(points[row, 2])
            features[out, 0] = x
            features[out, 1] = y
            features[out, 2] = z
            features[out, 3] = np.float64(points[row, 3])
            features[out, 4] = x - mx
            features[out, 5] = y - my
            features[out, 6] = z - mz
            features[out, 7] = x - cx
            features[out, 8] = y - cy
            pillar[out] = p
            out += 1
    return features, pillar, uniq, counts


_counting_voxelize = None
_counting_loaded = False


def _compiled_voxelizer():
    """The numba-compiled :func:`_counting_voxelize_py` (compiled on first use), or None without numba."""
    global _counting_voxelize, _counting_loaded
    if not _counting_loaded:
        from cavshield.env.compiled import compile_kernel

        _counting_voxelize, _counting_loaded = compile_kernel(_counting_voxelize_py), True
    return _counting_voxelize


def default_backend() -> str:
    """The backend of :func:`voxelize` when None: ``"numba"`` when installed (and not disabled), else ``"numpy"``."""
    from cavshield.env.compiled import backend_of

    return backend_of(_compiled_voxelizer())


def voxelize(points: np.ndarray, config: PillarConfig, backend: str | None = None) -> Pillars:
    """Group a point cloud (P, 4) ``x, y, z, r`` into pillars (module docstring); equal to
    :func:`voxelize_reference`. ``backend``: ``"numba"`` (the compiled counting sort), ``"numpy"``, or None (numba
    when installed)."""
    from cavshield.env.compiled import resolve_backend

    _check_points(points)
    backend = resolve_backend("voxelize", backend, _compiled_voxelizer())
    ny, nx = config.grid_shape
    idx, cell = _point_cells(points, config)
    if backend == "numba":
        kernel = _compiled_voxelizer()
        features, pillar, uniq, counts = kernel(
            cell, idx, points, ny * nx, config.max_points, config.x_range[0], config.y_range[0], config.pillar_size, nx
        )
        if len(uniq) <= config.max_pillars:
            return Pillars(
                features=features,
                point_pillar=pillar,
                coords=np.stack([uniq // nx, uniq % nx], axis=1).astype(np.int64),
                num_points=counts,
            )
    # Stable sort keeps the scan order within a pillar; 16-bit keys sort by radix when the grid allows.
    key = cell.astype(np.uint16) if config.grid_shape[0] * nx <= 2**16 else cell
    order = np.argsort(key, kind="stable")
    idx, cell = idx[order], cell[order]
    n = len(cell)
    new_run = np.empty(n, bool)
    new_run[:1] = True
    np.not_equal(cell[1:], cell[:-1], out=new_run[1:])
    first = np.flatnonzero(new_run)
    pillar_of_point = np.cumsum(new_run) - 1
    rank = np.arange(n) - first[pillar_of_point]
    counts = np.minimum(np.diff(np.append(first, n)), config.max_points)
    keep = rank < config.max_points
    if len(first) > config.max_pillars:
        chosen = np.sort(np.argsort(-counts, kind="stable")[: config.max_pillars])
        new_index = np.full(len(first), -1, np.int64)
        new_index[chosen] = np.arange(len(chosen))
        keep &= new_index[pillar_of_point] >= 0
        pp = new_index[pillar_of_point[keep]]
        first, counts = first[chosen], counts[chosen]
    else:
        pp = pillar_of_point[keep]
    uniq = cell[first]
    pts = points[idx[keep], :4].astype(np.float64)
    P = len(uniq)
    row, col = uniq // nx, uniq % nx
    feats = np.empty((len(pts), NUM_POINT_FEATURES), np.float32)
    feats[:, :4] = pts
    for k in range(3):  # the three coordinates: offset from the pillar mean
        mean = np.bincount(pp, weights=pts[:, k], minlength=P) / counts
        feats[:, 4 + k] = pts[:, k] - mean[pp]
    lo = (config.x_range[0], config.y_range[0])
    for k, grid in ((0, col), (1, row)):  # offset from the pillar centre
        centre = lo[k] + (grid + 0.5) * config.pillar_size
        feats[:, 7 + k] = pts[:, k] - centre[pp]
    return Pillars(
        features=feats,
        point_pillar=pp.astype(np.int64),
        coords=np.stack([row, col], axis=1).astype(np.int64),
        num_points=counts.astype(np.int64),
    )


def voxelize_reference(points: np.ndarray, config: PillarConfig) -> Pillars:
    """Reference implementation of :func:`voxelize` (``np.unique`` + ``np.add.at``)."""
    _check_points(points)
    ny, nx = config.grid_shape
    (x0, _), (y0, _), (z0, z1) = config.x_range, config.y_range, config.z_range
    ix = np.floor((points[:, 0] - x0) / config.pillar_size).astype(np.int64)
    iy = np.floor((points[:, 1] - y0) / config.pillar_size).astype(np.int64)
    ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) & (points[:, 2] >= z0) & (points[:, 2] < z1)
    pts = points[ok].astype(np.float64)
    cell = iy[ok] * nx + ix[ok]
    # Stable sort keeps scan order within a pillar; rank within pillar → point cap.
    order = np.argsort(cell, kind="stable")
    pts, cell = pts[order], cell[order]
    uniq, first, counts = np.unique(cell, return_index=True, return_counts=True)
    rank = np.arange(len(cell)) - np.repeat(first, counts)
    keep_pt = rank < config.max_points
    counts = np.minimum(counts, config.max_points)
    if len(uniq) > config.max_pillars:
        chosen = np.sort(np.argsort(-counts, kind="stable")[: config.max_pillars])
    else:
        chosen = np.arange(len(uniq))
    pillar_of_point = np.repeat(np.arange(len(uniq)), np.diff(np.append(first, len(cell))))
    new_index = np.full(len(uniq), -1, np.int64)
    new_index[chosen] = np.arange(len(chosen))
    keep_pt &= new_index[pillar_of_point] >= 0
    pts = pts[keep_pt]
    pp = new_index[pillar_of_point[keep_pt]]
    uniq, counts = uniq[chosen], counts[chosen]
    sums = np.zeros((len(uniq), 3))
    np.add.at(sums, pp, pts[:, :3])
    mean = sums / counts[:, None]
    row, col = uniq // nx, uniq % nx
    centre_x = x0 + (col + 0.5) * config.pillar_size
    centre_y = y0 + (row + 0.5) * config.pillar_size
    feats = np.concatenate(
        [pts[:, :4], pts[:, :3] - mean[pp], (pts[:, 0] - centre_x[pp])[:, None], (pts[:, 1] - centre_y[pp])[:, None]],
        axis=1,
    )
    return Pillars(
        features=feats.astype(np.float32),
        point_pillar=pp.astype(np.int64),
        coords=np.stack([row, col], axis=1).astype(np.int64),
        num_points=counts.astype(np.int64),
    )
