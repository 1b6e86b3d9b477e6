"""Efficient RANSAC for planes, spheres and cylinders (Schnabel, Wahl & Klein 2007).

The method, as implemented here:

1. **Normals** by PCA over the ``k`` nearest neighbours (``scipy.spatial.cKDTree``,
   batched covariances with ``einsum``) when the cloud has none, oriented towards
   the sensor at the origin (or, with ``normal_method="grid"``, over the 3 x 3 x 3
   voxel block around each point's voxel, :func:`grid_normals`).  Large clouds (over
   ``max_points``) and, with ``shape_voxels``, dense ones (over 1.5 x ``N shape_voxels / min_points``;
   by default those of 4167 points or more whose measured noise is the noise model's) are
   detected on their voxel means instead, each voxel's normal from every input point
   in its 3 x 3 x 3 voxel block (:func:`voxel_downsample_normals`; kNN over the voxels
   at edges); the shapes are then labelled and refitted on all input points
   (:func:`_label_points`).
2. **Localised sampling** (§4.3): a minimal set of three oriented points is a random
   point plus two points drawn from its cell at a random level of an octree
   (:class:`perception.octree.CellOctree`); levels that produced good
   candidates are drawn more often.  Each set yields a plane, a sphere and a
   cylinder candidate (:mod:`perception.shapes`), kept when all three points
   agree within ``epsilon_m`` and ``alpha_deg``.
3. **Subset scoring** (§4.5): candidates are scored on a random subset of the
   remaining points (compatible points: distance < epsilon and normal deviation
   < alpha), the score extrapolated to all points -- first on its first eighth, then
   on all of it for the candidates whose confidence interval (two binomial sigmas)
   overlaps the best candidate's; the best few are then scored
   on all remaining points as the largest connected component of their inliers
   on a bitmap of the shape's domain with cell size ``beta_m`` (§4.4), so that
   coplanar but separate patches stay apart -- in order of their estimates, until
   the best exact score reaches the next estimate less two binomial sigmas.
4. **Probabilistic stopping** (§4.2): the best candidate of size ``n`` is accepted
   once the probability of having missed a better one,
   ``(1 - n / (N d 2^(k-1)))^s`` for ``s`` minimal sets drawn so far, ``N``
   remaining points, octree depth ``d`` and set size ``k = 3``, is below
   ``1 - probability``; detection ends when even a shape of ``min_points`` would
   have been found with that probability.
5. **Refinement**: least squares on the component (plane SVD; sphere algebraic then
   geometric; cylinder geometric on axis, point and radius), inliers and
   component recomputed, the points removed, and candidates whose minimal set
   touched them discarded.

``epsilon_m``, ``alpha_deg`` and ``beta_m`` default from the sensor noise model
at the cloud's median range and from its point spacing; ``seed`` makes runs
repeatable.

Examples
--------
>>> import numpy as np
>>> from perception.ransac import detect_shapes
>>> rng = np.random.default_rng(1)
>>> xy = rng.uniform(-0.3, 0.3, (4000, 2))
>>> pts = np.column_stack([xy, np.full(4000, 1.0)]) + rng.normal(0, 0.001, (4000, 3))
>>> shapes = detect_shapes(pts, seed=0).shapes
>>> [s.kind for s in shapes]
['plane']
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple, Optional

import numpy as np

from .errors import ParameterError, WreathError
from .features import CurvedSegment, CylinderFit, SphereFit
from .octree import CellOctree, _sort_keys
from .sensor import KINECT_V1_NOISE, SensorNoise
from . import shapes as S

__all__ = ["RansacParams", "Shape", "Detection", "estimate_normals", "grid_normals", "default_params",
           "detect_shapes", "fit_cylinder", "fit_sphere", "fit_plane", "fit_curved",
           "voxel_downsample", "voxel_downsample_normals", "segment_cloud", "clean_points",
           "canonical_order"]

fit_plane = S.fit_plane
fit_sphere = S.fit_sphere
fit_cylinder = S.fit_cylinder

#: Size of the minimal sets (three oriented points for every primitive).
MINIMAL_SET = 3

#: Binomial sigmas on either side of the small-subset estimates: a candidate is scored on
#: the larger subset only when its estimate plus this many sigmas reaches the best one's
#: less this many (``inf``: every ranked candidate is).
_REFINE_SIGMAS = 2.0


#: ``RansacParams.shape_voxels=None``: the voxel target of a cloud whose measured noise is the
#: noise model's, and the least ratio of the voxel blocks' noise to the model's sigma_z.
_AUTO_SHAPE_VOXELS = 60
_AUTO_VOXEL_NOISE_RATIO = 0.75

#: Voxel blocks whose covariance and normal are computed at a time (the temporaries stay in cache).
_EIG_CHUNK = 4096


@dataclass(frozen=True)
class RansacParams:
    """Parameters of :func:`detect_shapes`; None means "default from the data and the noise model".

    Parameters
    ----------
    epsilon_m : float or None
        Inlier distance; default ``3 sigma_z`` at the median range (the larger of the
        noise model and the cloud's own local-plane residual).
    alpha_deg : float or None
        Largest normal deviation of an inlier; default three times the expected
        angular noise of the PCA normals, clipped to [10, 45] deg.
    beta_m : float or None
        Cluster distance (cell of the domain bitmaps); default 3 x the median
        nearest-neighbour spacing.
    min_points : int
        Smallest shape reported (points after any downsampling).
    probability : float
        Probability of not missing a shape of ``min_points`` (the paper's p_t).
    kinds : tuple of str
        Primitives to look for, from ``("plane", "sphere", "cylinder")``.
    k_normals : int
        Neighbours of the PCA normals.
    normal_method : str
        ``"knn"`` (default): PCA over the ``k_normals`` nearest neighbours from a
        kd-tree (:func:`estimate_normals`); ``"grid"``: PCA over 3 x 3 x 3 voxel
        blocks of about ``k_normals`` points (:func:`grid_normals`, about half the
        time on 60k points, but in the accuracy sweep of ``bench/ransac_vs_peers.py``
        it missed one small cylinder and fitted another with 9 % radius error, so it
        is not the default).
    subset_size : int
        Points in the random scoring subset.
    batch : int
        Minimal sets drawn per round.
    max_draws : int
        Hard cap on minimal sets drawn in total (bounds the run time on clutter).
    max_points : int
        Clouds with more points are voxel-downsampled to between 0.6 and 1 times this
        many (or the ``shape_voxels`` target) for the detection (memory and time stay
        bounded); every input point is then labelled by its voxel's shape (when within
        epsilon of it) and the shapes are refitted on all their points.
    shape_voxels : int or None
        Dense clouds without given normals are detected on voxels too (with the voxel
        block normals): when a cloud has more than 1.5 times
        ``N shape_voxels / min_points`` points (but at least 1000 voxels), it is
        voxel-downsampled to about that many, so that a shape of ``min_points`` input
        points keeps about ``shape_voxels`` voxels (0: only above ``max_points``).
        None (the default) decides from the data: a cloud of 4167 (``1000 min_points / 60``)
        to ``max_points`` points is detected on the voxels of ``shape_voxels=60`` when its
        voxel blocks' measured local-plane noise (median block residual x
        sqrt(k / (k - 3))) is at least 0.75 times the noise model's ``sigma_z`` at the
        median range, and at full resolution (0) otherwise.  Reason: the voxel path
        averages the points of a voxel and takes epsilon from the noise model, which
        describes independent per-point noise; a cloud whose measured noise is far below
        the model's has deviations from its surfaces that are not such noise (a
        filtered, smoothed depth map: the RealSense caixa scans measure 0.38-0.53 of the
        Kinect model, the PCL milk carton 0.53, Kinect-noise clouds of boxes, cylinders
        and spheres at 0.7-1.5 m 0.97-1.08), and on its voxels faces split into more
        planes (the tub caixa6/7 then reads as prism/box, caixa8 as prism).  Below 4167
        points the 1000-voxel floor leaves fewer than ``min_points / 60`` points per voxel
        (a 12 cm cube at 1.5 m, 2.9k points: all three faces in 5 of 9 noise and RANSAC
        seeds on voxels, 8 of 9 at full resolution); larger clouds keep the
        ``max_points`` voxels.  60: about 2.6x less CPU on the 8k-point cut-out sphere
        (49 -> 19 ms) and 3.7x on the 46k-point caixa.ply scan (when forced).
    max_radius_m : float or None
        Largest sphere/cylinder radius; default half the cloud's extent.
    seed : int
        Seed of the random generator.
    """

    epsilon_m: Optional[float] = None
    alpha_deg: Optional[float] = None
    beta_m: Optional[float] = None
    min_points: int = 250
    probability: float = 0.99
    kinds: tuple = ("plane", "sphere", "cylinder")
    k_normals: int = 16
    normal_method: str = "knn"
    subset_size: int = 3000
    batch: int = 512
    max_draws: int = 150_000
    max_points: int = 60_000
    shape_voxels: Optional[int] = None
    max_radius_m: Optional[float] = None
    seed: int = 0

    def __post_init__(self):
        def pos(name, v):
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ParameterError(f"RansacParams.{name} must be a positive number, got {v!r}")
        for name in ("epsilon_m", "alpha_deg", "beta_m", "max_radius_m"):
            pos(name, getattr(self, name))
        if self.alpha_deg is not None and not self.alpha_deg < 90:
            raise ParameterError(f"RansacParams.alpha_deg must be below 90, got {self.alpha_deg}")
        if not 0 < self.probability < 1:
            raise ParameterError(f"RansacParams.probability must be in (0, 1), got {self.probability}")
        for name, lo in (("min_points", MINIMAL_SET), ("k_normals", 3), ("subset_size", 50),
                         ("batch", 1), ("max_draws", 1), ("max_points", 1000), ("shape_voxels", 0)):
            v = getattr(self, name)
            if v is None and name == "shape_voxels":
                continue
            if int(v) != v or v < lo:
                raise ParameterError(f"RansacParams.{name} must be an integer >= {lo}, got {v!r}")
        if self.normal_method not in ("grid", "knn"):
            raise ParameterError(f"RansacParams.normal_method must be 'grid' or 'knn', "
                                 f"got {self.normal_method!r}")
        bad = [k for k in self.kinds if k not in S.KINDS]
        if bad or not self.kinds:
            raise ParameterError(f"RansacParams.kinds must be a non-empty subset of {S.KINDS}, "
                                 f"got {self.kinds!r}")


@dataclass(frozen=True, eq=False)
class Shape:
    """A detected primitive.

    Attributes
    ----------
    kind : str
        ``"plane"``, ``"sphere"`` or ``"cylinder"``.
    params : ndarray
        Plane ``[n, d]`` (``n . x + d = 0``, n towards the sensor), sphere ``[c, r]``,
        cylinder ``[a, p, r]``.
    indices : ndarray of int
        Inlier indices into the points given to :func:`detect_shapes`.
    rms_m : float
        RMS geometric residual of the inliers.
    radius_sigma_m : float
        Standard uncertainty of the radius (NaN for planes).
    height_m : float
        Extent along the axis (cylinders), else NaN.
    """

    kind: str
    params: np.ndarray
    indices: np.ndarray
    rms_m: float
    radius_sigma_m: float = float("nan")
    height_m: float = float("nan")

    @property
    def n_points(self) -> int:
        return int(len(self.indices))


@dataclass(frozen=True, eq=False)
class Detection:
    """Result of :func:`detect_shapes`.

    Attributes
    ----------
    shapes : tuple of Shape
        In order of extraction (largest first, roughly).
    labels : ndarray (N,) int
        Shape index of every input point, -1 for none (NaN input points included).
    normals : ndarray (N, 3)
        The normals used (given or estimated), NaN where the point was not finite.
    params : RansacParams
        The parameters with every default resolved.
    draws : int
        Minimal sets drawn.
    timings_ms : dict
    """

    shapes: tuple
    labels: np.ndarray
    normals: np.ndarray
    params: RansacParams
    draws: int = 0
    timings_ms: dict = field(default_factory=dict)


def _cmin(a: np.ndarray) -> np.ndarray:
    """Column minima of an (N, C) array (column by column: several times faster than
    ``a.min(axis=0)`` on C-ordered rows of three)."""
    return np.array([a[:, j].min() for j in range(a.shape[1])])


def _cmax(a: np.ndarray) -> np.ndarray:
    """Column maxima of an (N, C) array (see :func:`_cmin`)."""
    return np.array([a[:, j].max() for j in range(a.shape[1])])


def _cptp(a: np.ndarray) -> np.ndarray:
    """Column ranges of an (N, C) array (see :func:`_cmin`)."""
    return _cmax(a) - _cmin(a)


def _rows(a: np.ndarray, idx) -> np.ndarray:
    """``a[idx]`` for row indices: ``np.take(..., axis=0)`` copies whole rows (about 3 times
    faster than fancy indexing of (N, 3) rows); boolean masks go the ordinary way."""
    idx = np.asarray(idx)
    return a[idx] if idx.dtype == bool else np.take(a, idx, axis=0)


# ----------------------------------------------------------------------------- input
def clean_points(points_m, name: str = "points") -> tuple[np.ndarray, np.ndarray]:
    """Validate a cloud: returns ``(finite points (M, 3) float64, indices of them)``.

    When every point is finite the points are the input itself (as float64; not copied):
    treat them as read-only.

    Raises
    ------
    WreathError
        If ``points_m`` is not an (N, 3) array of numbers (or an (H, W, 3) organized cloud).
    """
    try:
        p = np.asarray(points_m, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: expected an (N, 3) array of numbers")
    if p.ndim == 3 and p.shape[-1] == 3:
        p = p.reshape(-1, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError(f"{name}: expected an (N, 3) array, got shape {p.shape}")
    if np.isfinite(p).all():  # nothing to drop: no copy (the result may share memory with the input)
        return p, np.arange(len(p))
    ok = np.isfinite(p).all(axis=1)  # (not of x + y + z: a finite row's sum can overflow)
    idx = np.flatnonzero(ok)
    return p[idx], idx


class _CleanCloud(NamedTuple):
    """A validated cloud (:func:`_clean_scan`)."""
    points: np.ndarray
    """(M, 3) finite points, metres: float64, or the input itself when it is finite float64
    or float32 (see :func:`_clean_scan`)."""
    keep: np.ndarray
    """(M,) int indices of those points in the input."""
    p_min: np.ndarray | None
    """(3,) column minima of ``points``, metres, or None (not computed)."""
    p_max: np.ndarray | None
    """(3,) column maxima of ``points``, metres, or None."""
    sample: np.ndarray | None
    """Every ``max(1, M // 10_000)``-th row of ``points`` (a copy), or None."""


def _clean_scan(points_m, chunk: int = 1 << 14) -> _CleanCloud:
    """:func:`clean_points` with the column minima and maxima of the points and a strided
    sample of their rows, in one pass over the input.

    A finite float cloud of shape (N, 3) or (H, W, 3) is read ``chunk`` rows at a time,
    and each chunk's column minima and maxima and its rows of the sample (float64) are
    taken while it is in cache.  It is finite when those extrema are (``min`` and ``max``
    propagate NaN, and an infinity is an extremum); the minima, maxima and rows are those
    of the whole cloud (as float64) to the last bit.  A float64 or float32 cloud is
    returned as it is (float32 converts to float64 exactly: the voxel path of
    :func:`detect_shapes` converts its rows chunk by chunk where it reads them, and the
    rest converts it whole); other float types are converted to float64 chunk by chunk.
    Any other input (not float, or not finite) goes through :func:`clean_points`, with
    ``p_min``, ``p_max`` and ``sample`` None.
    """
    a = np.asarray(points_m)
    if a.ndim == 3 and a.shape[-1] == 3:
        a = a.reshape(-1, 3)
    if a.ndim != 2 or a.shape[1] != 3 or a.dtype.kind != "f" or len(a) == 0:
        p, keep = clean_points(points_m)
        return _CleanCloud(p, keep, None, None, None)
    n = len(a)
    p = a if a.dtype in (np.float64, np.float32) else np.empty((n, 3))
    step = max(1, n // 10_000)
    sample = np.empty((len(range(0, n, step)), 3))
    mins, maxs = np.empty((3, -(-n // chunk))), np.empty((3, -(-n // chunk)))
    for i, c0 in enumerate(range(0, n, chunk)):
        pc = p[c0:c0 + chunk]
        if p is not a:
            pc[...] = a[c0:c0 + chunk]
        for j in range(3):
            col = pc[:, j]
            mins[j, i], maxs[j, i] = col.min(), col.max()
        s0 = -(-c0 // step) * step  # the first sampled row of the chunk
        sample[s0 // step:(s0 // step) + len(range(s0, c0 + len(pc), step))] = pc[s0 - c0::step]
    if not (np.isfinite(mins).all() and np.isfinite(maxs).all()):
        p, keep = clean_points(points_m)
        return _CleanCloud(p, keep, None, None, None)
    return _CleanCloud(p, np.arange(n), np.array([mins[j].min() for j in range(3)]),
                       np.array([maxs[j].max() for j in range(3)]), sample)


def canonical_order(points_m: np.ndarray) -> np.ndarray | None:
    """The permutation that sorts points lexicographically by x, then y, then z.

    Parameters
    ----------
    points_m : ndarray (N, 3)
        Points, metres (NaN rows go last, in their input order).

    Returns
    -------
    ndarray (N,) int or None
        The row order, or None when the rows are in that order already (one O(N) check).
    """
    p = np.asarray(points_m)
    if len(p) < 2:
        return None
    a, b = p[:-1], p[1:]
    with np.errstate(invalid="ignore"):
        eq_x, eq_y = a[:, 0] == b[:, 0], a[:, 1] == b[:, 1]
        ok = (a[:, 0] < b[:, 0]) | (eq_x & ((a[:, 1] < b[:, 1]) | (eq_y & (a[:, 2] <= b[:, 2]))))
    if ok.all():
        return None
    return np.lexsort((p[:, 2], p[:, 1], p[:, 0]))


def voxel_downsample(points_m: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean point per voxel of edge ``voxel_m``.

    Returns
    -------
    reduced : ndarray (V, 3)
    inverse : ndarray (N,) int
        Voxel index of every input point (to carry labels back).
    """
    p = np.asarray(points_m, dtype=np.float64)
    lo = _cmin(p)
    idx = np.floor((p - lo) / voxel_m).astype(np.int64)
    dims = _cmax(idx) + 1
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    for j in range(3):
        sums[:, j] = np.bincount(inverse, weights=p[:, j], minlength=len(counts))
    return sums / counts[:, None], inverse


class _VoxelGrid(NamedTuple):
    """The occupied voxels of a cloud (:func:`_voxel_grid`)."""
    lo: np.ndarray
    """(3,) lower corner of the grid, metres (one free layer below the points)."""
    dims: np.ndarray
    """(3,) int64 cells along x, y, z (one free layer above the points too)."""
    uniq: np.ndarray
    """(V,) int64 linear key ``(i * dims[1] + j) * dims[2] + k`` of every occupied voxel, ascending."""
    inverse: np.ndarray
    """(N,) int32 (int64 for 2^31 - 1 voxels or more, or through the sort) occupied voxel
    (index into ``uniq``) of every point."""
    counts: np.ndarray
    """(V,) int64 points per occupied voxel."""


class _TabledGrid(NamedTuple):
    """A :class:`_VoxelGrid` and its dense voxel table (:func:`_voxel_grid_table`)."""
    grid: _VoxelGrid
    table: np.ndarray | None
    """(prod(dims),) int32 (int64 for 2^31 - 1 voxels or more) voxel index + 1 of every
    cell, 0 empty (what :func:`_block_sums`
    and :func:`_block_matrix` take); None when the grid went through the sort."""


def _voxel_grid(p: np.ndarray, voxel_m: float, p_min_m: np.ndarray | None = None,
                max_cells: int = 1 << 25, chunk: int = 1 << 14,
                p_max_m: np.ndarray | None = None) -> _VoxelGrid:
    """Occupied voxels of edge ``voxel_m``: :func:`_voxel_grid_table` without the table (and
    the inverse int64)."""
    g = _voxel_grid_table(p, voxel_m, p_min_m, max_cells, chunk, p_max_m).grid
    return g._replace(inverse=g.inverse.astype(np.int64, copy=False))


def _voxel_grid_table(p: np.ndarray, voxel_m: float, p_min_m: np.ndarray | None = None,
                      max_cells: int = 1 << 25, chunk: int = 1 << 14,
                      p_max_m: np.ndarray | None = None) -> _TabledGrid:
    """Occupied voxels of edge ``voxel_m``, with a free last layer of cells in every column.

    (The grid starts a voxel below the column minima, but ``(min - (min - voxel)) / voxel``
    may round below 1: the lowest layer, cells 0, is not always empty; the neighbour
    look-ups of :func:`_block_sums` and :func:`_block_matrix` wrap below it into the
    empty last layers.)

    Grids of up to ``max_cells`` cells are indexed through a dense occupancy table (one
    scatter, one scan, one gather: no sort); larger ones by one sort of the keys.  Both
    give the same grid (that of ``np.unique(key, return_inverse=True, return_counts=True)``).

    Parameters
    ----------
    p : ndarray (N, 3), float64 or float32, finite
        Points, metres.
    voxel_m : float
        Voxel edge, metres.
    p_min_m, p_max_m : ndarray (3,) or None
        The column minima and maxima of ``p`` when known, metres (computed when None).
    max_cells : int
        Largest grid (cells) indexed through the dense table.
    chunk : int
        Rows whose keys are computed at a time (their temporaries stay in cache).

    Returns
    -------
    _TabledGrid
        ``grid``: the :class:`_VoxelGrid` (lower corner ``lo`` and ``dims``, metres and
        cells; the sorted keys ``uniq`` of the occupied voxels; the voxel ``inverse`` of
        every point; the points per voxel ``counts``).  ``table``: the dense voxel table
        (int64 voxel index + 1 of every cell, 0 empty), None when the grid went through
        the sort.
    """
    lo = np.asarray(_cmin(p) if p_min_m is None else p_min_m, dtype=np.float64) - voxel_m
    inv = 1.0 / voxel_m
    # the cell of a coordinate is (x - lo) * inv truncated (>= 1: truncation is floor);
    # that is monotonic in x, so the largest cell is the column maximum's
    hi = np.asarray(_cmax(p) if p_max_m is None else p_max_m, dtype=np.float64)
    dims = ((hi - lo) * inv).astype(np.int64) + 2
    total = int(np.prod(dims))
    key = np.empty(len(p), dtype=np.int64)
    # (i * dims[1] + j) * dims[2] + k, a chunk of rows at a time (its three columns and
    # the temporaries stay in cache)
    for c0 in range(0, len(p), chunk):
        pc = np.asarray(p[c0:c0 + chunk], dtype=np.float64)  # (a float32 cloud's chunk as float64)
        kc = key[c0:c0 + chunk]
        for c in range(3):
            t = pc[:, c] - lo[c]
            t *= inv
            if c == 0:
                kc[:] = t
            else:
                kc *= dims[c]
                kc += t.astype(np.int64)
    if total <= max_cells:
        # np.unique(return_inverse, return_counts) through the table: the occupied cells
        # in key order are the set entries of a boolean table (zeroed on allocation: only
        # the pages of occupied cells are touched); a table of their ranks, read at every
        # point's key, is the inverse (its other entries are never read)
        occ = np.zeros(total, dtype=bool)
        occ[key] = True
        uniq = np.flatnonzero(occ)
        del occ
        # the ranks + 1 in a zeroed int32 table, which also serves the block look-ups of
        # _block_sums / _block_matrix (its unoccupied entries are read there: 0 = empty)
        # as their column ids, and whose entries less one are the inverse (int32: the
        # moments' and block sums' sparse kernels take int32 indices, and half the
        # int64 table's zeroing; 14 MB on the box scene of bench/ransac_vs_peers.py,
        # ~0 page faults a call -- a uint16 table made every call take ~3.6k page faults,
        # glibc trimming and regrowing its heap around the call's temporaries, ~15 % CPU)
        itype = np.int32 if len(uniq) < 2 ** 31 - 1 else np.int64
        table = np.zeros(total, dtype=itype)
        table[uniq] = np.arange(1, len(uniq) + 1, dtype=itype)
        inverse = np.take(table, key)
        inverse -= 1
        counts = np.bincount(inverse, minlength=len(uniq))
        return _TabledGrid(_VoxelGrid(lo, dims, uniq, inverse, counts), table)
    # np.unique(return_inverse, return_counts) by hand: one sort of the keys, as values
    # (the key shifted up with the point's index below it: about 2.5 times faster than
    # an argsort) when both fit into 63 bits
    sk, order = _sort_keys(key, total)
    new = np.empty(len(sk), dtype=bool)
    new[:1] = True
    np.not_equal(sk[1:], sk[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    uniq = sk[starts]
    inverse = np.empty(len(sk), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    counts = np.diff(np.append(starts, len(sk)))
    return _TabledGrid(_VoxelGrid(lo, dims, uniq, inverse, counts), None)


def voxel_downsample_normals(points_m: np.ndarray, voxel_m: float, k_edges: int = 16,
                             return_residual: bool = False):
    """Mean point per voxel of edge ``voxel_m`` with a normal from all the points around it.

    The normal of a voxel is the smallest principal axis of every input point in its
    3 x 3 x 3 voxel block (first and second moments summed per voxel, then over the
    block), oriented towards the sensor at the origin.  On a surface a block holds
    about nine voxels' points, so the normals of a downsampled cloud cost a few array
    passes over the input instead of a kd-tree over the voxels, and they average more
    points than ``k`` nearest voxels would.

    Parameters
    ----------
    points_m : ndarray (N, 3), finite
        Points, metres.
    voxel_m : float
        Voxel edge, metres.
    k_edges : int
        Voxels whose block residual exceeds 1.4 times the median (edges) or is below half
        of it (quantized depth steps) get the PCA normal of their ``k_edges`` nearest
        voxels instead (0: never).
    return_residual : bool
        Also return the local-plane residual ``sqrt(lambda_min)`` of every voxel's block
        (of the input points, metres).

    Returns
    -------
    reduced : ndarray (V, 3)
        Mean point of every occupied voxel, metres.
    inverse : ndarray (N,) int
        Voxel index of every input point.
    normals : ndarray (V, 3)
        Unit normal of every voxel.
    residual_m : ndarray (V,)
        Only when ``return_residual``.
    """
    v = _voxel_normals(np.asarray(points_m, dtype=np.float64), voxel_m, k_edges=k_edges)
    inverse = v.inverse.astype(np.int64, copy=False)
    if return_residual:
        return v.reduced, inverse, v.normals, v.residual
    return v.reduced, inverse, v.normals


class _VoxelNormals(NamedTuple):
    """The voxels of :func:`_voxel_normals`."""
    reduced: np.ndarray
    """(V, 3) mean point of every occupied voxel, metres."""
    inverse: np.ndarray
    """(N,) int voxel index of every input point."""
    normals: np.ndarray
    """(V, 3) unit normal of every voxel, towards the sensor at the origin."""
    residual: np.ndarray
    """(V,) local-plane residual ``sqrt(lambda_min)`` of every voxel's block, metres."""
    tree: object
    """The scipy cKDTree of ``reduced`` built for the edge normals, or None when none was needed."""
    moments: tuple
    """``(mom, origin_m)``: per voxel (rows) its point count and the sums of ``p - origin_m``
    and of the products ``xx, xy, xz, yy, yz, zz`` of those (10 columns; metres, m^2),
    ``origin_m`` (3,) the grid's centre."""


def _voxel_normals(p: np.ndarray, voxel_m: float, grid: _VoxelGrid | None = None, k_edges: int = 16,
                   table: np.ndarray | None = None, accept=None) -> _VoxelNormals | None:
    """:func:`voxel_downsample_normals` with its by-products, for :func:`detect_shapes`.

    Parameters
    ----------
    p : ndarray (N, 3), float64 or float32, finite
        Points, metres.
    voxel_m : float
        Voxel edge, metres.
    grid : _VoxelGrid or None
        ``_voxel_grid(p, voxel_m)`` when already computed.
    k_edges : int
        As in :func:`voxel_downsample_normals`.
    table : ndarray or None
        The dense voxel table of ``grid`` (:func:`_voxel_grid_table`), when built.
    accept : callable or None
        Called with the median block residual (metres) before the edge normals; when
        it returns False the function returns None at once (the caller does not use
        these voxels: no edge normals are computed for nothing).

    Returns
    -------
    _VoxelNormals or None
        None when ``accept`` rejected the residual.
    """
    lo, dims, uniq, inverse, counts = grid if grid is not None else _voxel_grid(p, voxel_m)
    v = len(uniq)
    centre = lo + 0.5 * voxel_m * dims
    padded = np.zeros((v + 1, 10))  # a zero row, then the moments (for _block_sums)
    mom = _voxel_moments(p, inverse, counts, centre, out=padded[1:])
    reduced = mom[:, 1:4] / counts[:, None] + centre
    block = _block_sums(uniq, dims, table=table, padded=padded)
    lam, normals = np.empty(v), np.empty((v, 3))
    for c0 in range(0, v, _EIG_CHUNK):  # a chunk of blocks at a time: the temporaries stay in cache
        b = block[c0:c0 + _EIG_CHUNK]
        cnt = np.maximum(b[:, 0], 1.0)
        e = b[:, 1:] / cnt[:, None]  # the nine means (one division of every entry by its count)
        mx, my, mz = e[:, 0], e[:, 1], e[:, 2]
        lam[c0:c0 + _EIG_CHUNK], normals[c0:c0 + _EIG_CHUNK] = _smallest_eigvec(
            e[:, 3] - mx * mx, e[:, 4] - mx * my, e[:, 5] - mx * mz,
            e[:, 6] - my * my, e[:, 7] - my * mz, e[:, 8] - mz * mz)
    if accept is not None and not accept(float(np.median(np.sqrt(lam)))):
        return None
    tree = None
    if k_edges and v > k_edges:
        # Blocks across an edge (local-plane residual above 1.4 times the median) blend the
        # faces over a block's width, and blocks whose points are all but coplanar
        # (residual below half the median: one step of a quantized depth far away, whose
        # "plane" faces the sensor) mislead too: those voxels take the PCA normal of their
        # k_edges nearest voxels (voxel means smooth the steps) instead.
        med = np.median(lam)
        edge = np.flatnonzero((lam > 2.0 * med) | (lam < 0.25 * med))
        if len(edge):
            from scipy.spatial import cKDTree
            tree = cKDTree(reduced, balanced_tree=False, compact_nodes=False)
            _, nb = tree.query(reduced[edge], k=k_edges)
            normals[edge] = _neighbourhood_pca(reduced, nb, reduced[edge])[1]
    flip = np.einsum("ij,ij->i", normals, reduced) > 0  # towards the sensor at the origin
    np.multiply(normals, -1, out=normals, where=flip[:, None])  # (normals[flip] *= -1 in place)
    return _VoxelNormals(reduced, inverse, normals, np.sqrt(lam), tree, (mom, centre))


_SPARSE_KERNELS: dict = {}


def _sparse_kernel(name: str):
    """scipy's compiled sparse product ``csc_matvecs`` or ``csr_matvecs`` (private API of
    scipy.sparse, which uses them for every product), or None when this scipy lacks it or
    it does not compute ``y += A X`` as expected.  Resolved once, at the first use (a
    module import of scipy.sparse would cost ~0.17 s at ``import perception.ransac``),
    with a 1 x 1 smoke call for both index types; any failure means the public path."""
    if name not in _SPARSE_KERNELS:
        fn = None
        try:
            from scipy.sparse import _sparsetools
            cand = getattr(_sparsetools, name)
            for itype in (np.int32, np.int64):
                y = np.array([1.0])
                cand(1, 1, 1, np.array([0, 1], dtype=itype), np.array([0], dtype=itype),
                     np.array([2.0]), np.array([3.0]), y)
                if y[0] != 7.0:
                    raise ValueError(f"{name}: unexpected result {y[0]}")
            fn = cand
        except Exception:  # any failure: the public path
            fn = None
        _SPARSE_KERNELS[name] = fn
    return _SPARSE_KERNELS[name]


def _voxel_moments(p: np.ndarray, inverse: np.ndarray, counts: np.ndarray, origin_m: np.ndarray,
                   chunk: int = 1 << 12, accumulate: bool = True,
                   out: np.ndarray | None = None) -> np.ndarray:
    """Per voxel: the point count and the sums of ``r = p - origin_m`` and of ``xx, xy, xz,
    yy, yz, zz`` of ``r`` (V x 10; metres, m^2).

    The sums run over the points in their order, each from 0 -- as ``np.bincount(inverse,
    weights=...)`` adds them, with the same result to the last bit -- but a chunk of
    points at a time: the ten values of a chunk's points are formed in cache and added
    to their voxels' rows by scipy's sparse kernel ``csc_matvecs`` (the chunk's
    point-to-voxel matrix, one 1 per column, times the values), which accumulates into
    the moments (one pass over the points instead of ten).  ``accumulate=False``, or a
    scipy without that kernel: one ``np.bincount`` per column.  ``out``: a zeroed
    C-contiguous float64 (V, 10) array the moments are written into (and returned).
    """
    v = len(counts)
    if out is not None and (out.shape != (v, 10) or out.dtype != np.float64 or not out.flags.c_contiguous):
        raise ValueError("_voxel_moments: out must be a C-contiguous float64 (V, 10) array")
    if not accumulate or _sparse_kernel("csc_matvecs") is None:
        # centred coordinates (no precision lost in the moments), one contiguous column each
        r = [np.subtract(p[:, j], origin_m[j], dtype=np.float64) for j in range(3)]
        mom = np.empty((v, 10)) if out is None else out
        mom[:, 0] = counts
        buf = np.empty(len(p))  # one buffer for the products
        for c, ax in enumerate(((0,), (1,), (2,), (0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), start=1):
            w = r[ax[0]] if len(ax) == 1 else np.multiply(r[ax[0]], r[ax[1]], out=buf)
            mom[:, c] = np.bincount(inverse, weights=w, minlength=v)
        return mom
    mom = np.zeros((v, 10)) if out is None else out
    vals = np.empty((chunk, 10))
    vals[:, 0] = 1.0
    inverse = np.ascontiguousarray(inverse, dtype=np.int32 if inverse.dtype == np.int32 else np.int64)
    # _row_sums_by_group's kernel call, its column pointers and ones made once
    csc_matvecs = _sparse_kernel("csc_matvecs")
    ptr, ones, flat = np.arange(chunk + 1, dtype=inverse.dtype), np.ones(chunk), mom.ravel()
    for c0 in range(0, len(p), chunk):
        pc = np.asarray(p[c0:c0 + chunk], dtype=np.float64)  # (a float32 cloud's chunk as float64)
        m = len(pc)
        w = vals[:m]
        # every value written straight into its column (no temporaries, the same operations)
        x, y, z = w[:, 1], w[:, 2], w[:, 3]
        np.subtract(pc[:, 0], origin_m[0], out=x)
        np.subtract(pc[:, 1], origin_m[1], out=y)
        np.subtract(pc[:, 2], origin_m[2], out=z)
        np.multiply(x, x, out=w[:, 4])
        np.multiply(x, y, out=w[:, 5])
        np.multiply(x, z, out=w[:, 6])
        np.multiply(y, y, out=w[:, 7])
        np.multiply(y, z, out=w[:, 8])
        np.multiply(z, z, out=w[:, 9])
        csc_matvecs(v, m, 10, ptr[:m + 1], inverse[c0:c0 + m], ones[:m], w.ravel(), flat)
    return mom


def _row_sums_by_group(values: np.ndarray, group: np.ndarray, n_groups: int,
                       out: np.ndarray | None = None) -> np.ndarray:
    """Sums of the rows of ``values`` (M, C) per group ``group`` (M,) in ``[0, n_groups)``:
    ``(n_groups, C)``, every group's rows added in their order from 0 -- what one
    ``np.bincount(group, weights=values[:, j])`` per column gives, to the last bit, in one
    pass (scipy's ``csc_matvecs`` kernel; bincount of strided columns when it is missing).
    ``out``: a C-contiguous float64 (n_groups, C) array the sums are added to (and
    returned), each group's rows after its value there."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    group = np.ascontiguousarray(group, dtype=np.int64)
    m, c = values.shape
    if out is None:
        out = np.zeros((n_groups, c))
    elif out.dtype != np.float64 or not out.flags.c_contiguous or out.shape != (n_groups, c):
        raise ValueError("_row_sums_by_group: out must be a C-contiguous float64 (n_groups, C) array")
    csc_matvecs = _sparse_kernel("csc_matvecs")
    if csc_matvecs is None:
        for j in range(c):
            out[:, j] += np.bincount(group, weights=values[:, j], minlength=n_groups)
        return out
    csc_matvecs(n_groups, m, c, np.arange(m + 1, dtype=np.int64), group, np.ones(m), values.ravel(),
                out.ravel())
    return out


def _block_sums(uniq: np.ndarray, dims: np.ndarray, mom: np.ndarray | None = None,
                max_cells: int = 1 << 25, chunk: int = 1024, table: np.ndarray | None = None,
                padded: np.ndarray | None = None) -> np.ndarray:
    """Sums of the per-voxel rows ``mom`` over the 3 x 3 x 3 block of every voxel
    (:func:`_block_matrix` times ``mom``, to the last bit).

    The matrix is never built whole: ``chunk`` of its rows at a time (their index and
    value arrays stay in cache) go through scipy's sparse kernel ``csr_matvecs``, which
    writes their sums straight into the result (the whole matrix of 27 entries a voxel
    would be 12 bytes x 27 x V of freshly mapped memory).  Without that kernel: the
    matrix product.  ``table``: :func:`_voxel_grid`'s dense table, when it built one.

    ``uniq`` must be the sorted keys of a grid of :func:`_voxel_grid_table` (or any grid
    whose last layer of cells in every column is empty): its highest cells are
    ``dims - 2``, so a voxel's neighbour keys lie in ``[-prod(dims), prod(dims))`` and
    a neighbour outside the grid (column index -1 or ``dims``) wraps around, as a
    negative index does, into a cell of a last layer, which is empty.  The lowest layer
    (cells 0) need not be empty: ``(min - (min - voxel)) / voxel`` may round below 1.
    With a dense table, every row's 27 entries are 1s at the table's entries (voxel
    index + 1, 0 empty) into the moments below a zero row, gathered by
    ``np.take(mode="wrap")`` (the same entries as the matrix's fancy indexing, negative
    keys included, and unbuffered): an empty neighbour adds that row's zeros, as the
    matrix's explicit zero entries add zero products (each sum is the same to the last
    bit), and the entries need no mask or shift.  The key range is checked (ValueError).

    Give either ``mom`` (V, C) or ``padded``, the ``(V + 1, C)`` float64 C-contiguous
    array whose row 0 is zero and whose other rows are the moments (built by the
    caller to save the copy; ValueError unless it is that).
    """
    v = len(uniq)
    if padded is not None:
        if mom is not None:
            raise ValueError("_block_sums takes mom or padded, not both")
        if (padded.ndim != 2 or len(padded) != v + 1 or padded.dtype != np.float64
                or not padded.flags.c_contiguous or np.any(padded[0] != 0.0)):
            raise ValueError("_block_sums: padded must be a (V + 1, C) C-contiguous float64 "
                             "array with a zero row 0")
        mom = padded[1:]
    elif mom is None:
        raise ValueError("_block_sums takes mom or padded")
    mom = np.ascontiguousarray(mom, dtype=np.float64)
    csr_matvecs = _sparse_kernel("csr_matvecs")
    if csr_matvecs is None:
        return _block_matrix(uniq, dims, max_cells, chunk, table) @ mom
    table, offs, itype = _block_lookup(uniq, dims, max_cells, table)
    c = mom.shape[1]
    out = np.zeros((v, c))
    if table is None:  # sorted keys (a grid too large for the table): masked entries
        ptr = np.arange(0, 27 * chunk + 1, 27, dtype=itype)
        for c0 in range(0, v, chunk):
            ids, data = _block_rows(uniq, table, offs, itype, c0, chunk)
            m = len(ids)
            csr_matvecs(m, v, c, ptr[:m + 1], ids.ravel(), data.ravel(), mom.ravel(),
                        out[c0:c0 + m].ravel())
        return out
    if v and (uniq[0] + offs[0] < -len(table) or uniq[-1] + offs[-1] >= len(table)):
        raise ValueError("_block_sums: voxel keys outside the grid's table (no empty last layer)")
    if padded is None:
        padded = np.empty((v + 1, c))
        padded[0] = 0.0
        padded[1:] = mom
    itype = table.dtype  # the table's entries are the column ids (< 2^31 for an int32 table)
    ptr = np.arange(0, 27 * chunk + 1, 27, dtype=itype)
    ones = np.ones(27 * chunk)
    nk = np.empty((min(chunk, v), 27), dtype=np.int64)
    ids = np.empty((min(chunk, v), 27), dtype=itype)
    for c0 in range(0, v, chunk):
        m = min(chunk, v - c0)
        np.add(uniq[c0:c0 + m, None], offs[None, :], out=nk[:m])  # (m, 27), row order
        np.take(table, nk[:m], out=ids[:m], mode="wrap")  # (negative keys as fancy indexing)
        csr_matvecs(m, v + 1, c, ptr[:m + 1], ids[:m].ravel(), ones[:27 * m], padded.ravel(),
                    out[c0:c0 + m].ravel())
    return out


def _voxel_spacing(reduced: np.ndarray, seed: int, grid: _VoxelGrid | None, table: np.ndarray | None,
                   voxel_m: float | None, tree) -> np.ndarray:
    """Nearest-neighbour distances of 2000 random voxel means (all when fewer), metres: the
    spacing behind the defaults of a voxel detection.  Through the dense voxel ``table``
    when given (:func:`_voxel_nn_dist`), else (and for the rows it cannot settle) the
    kd-tree ``tree`` of ``reduced`` (built when None)."""
    pick = np.random.default_rng(seed).choice(len(reduced), min(len(reduced), 2000), replace=False)

    def tree_fn():
        if tree is not None:
            return tree
        from scipy.spatial import cKDTree
        return cKDTree(reduced, balanced_tree=False, compact_nodes=False)
    if table is None:
        return tree_fn().query(_rows(reduced, pick), k=2)[0][:, 1]
    return _voxel_nn_dist(reduced, pick, grid, table, voxel_m, tree_fn)


def _voxel_nn_dist(reduced: np.ndarray, idx: np.ndarray, grid: _VoxelGrid, table: np.ndarray,
                   voxel_m: float, tree_fn) -> np.ndarray:
    """Distance from each voxel mean ``reduced[idx]`` to the nearest other voxel mean, metres:
    ``tree.query(reduced[idx], k=2)[0][:, 1]`` of a kd-tree of ``reduced``, to the last bit.

    A voxel's mean lies in its cell, so a mean nearer than ``voxel_m`` lies in its
    3 x 3 x 3 block: the 26 neighbour cells' means are looked up in the dense voxel
    ``table`` (voxel index + 1, 0 empty) and their distances computed as the kd-tree
    computes them (``sqrt((dx^2 + dy^2) + dz^2)``; a distance is the same whichever of
    equidistant neighbours a tree returns).  Rows whose nearest block neighbour is not
    clearly nearer than ``voxel_m`` ask the kd-tree ``tree_fn()`` instead.
    """
    dims = grid.dims
    offs = np.array([(a * dims[1] + b) * dims[2] + c for a in (-1, 0, 1) for b in (-1, 0, 1)
                     for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)], dtype=np.int64)
    ids = np.take(table, grid.uniq[idx][:, None] + offs[None, :])  # (M, 26)
    q = _rows(reduced, idx)
    cand = np.take(reduced, np.maximum(ids - 1, 0), axis=0)  # (M, 26, 3)
    d2 = np.empty(ids.shape)
    t = np.empty(ids.shape)
    for j in range(3):  # ((dx^2 + dy^2) + dz^2), d = q - neighbour (as the kd-tree)
        np.subtract(q[:, j:j + 1], cand[:, :, j], out=t)
        if j == 0:
            np.multiply(t, t, out=d2)
        else:
            d2 += np.multiply(t, t, out=t)
    d2[ids == 0] = np.inf
    dist = np.sqrt(d2.min(axis=1))
    far = np.flatnonzero(~(dist < voxel_m * (1.0 - 1e-9)))
    if len(far):
        dist[far] = tree_fn().query(q[far], k=2)[0][:, 1]
    return dist


def _block_lookup(uniq: np.ndarray, dims: np.ndarray, max_cells: int, table: np.ndarray | None):
    """The look-up of the block rows: ``(dense table or None, the 27 key offsets, index dtype)``."""
    v = len(uniq)
    offs = np.array([(a * dims[1] + b) * dims[2] + c
                     for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], dtype=np.int64)
    total = int(np.prod(dims))
    itype = np.int32 if 27 * v < 2 ** 31 else np.int64
    if table is None and total <= max_cells:
        table = np.zeros(total, dtype=np.int32)
        table[uniq] = np.arange(1, v + 1, dtype=np.int32)
    return table, offs, itype


def _block_rows(uniq: np.ndarray, table, offs: np.ndarray, itype, c0: int, chunk: int):
    """Rows ``c0 .. c0 + chunk`` of the block matrix: ``(column ids, 0/1 values)``, (c, 27)
    each, all 27 entries of every row (empty neighbours as explicit zeros at column 0:
    no compaction, whose boolean indexing cost more than the zeros' products)."""
    v = len(uniq)
    nk = uniq[c0:c0 + chunk, None] + offs[None, :]                   # (c, 27), row order
    if table is not None:
        t = table[nk].astype(itype, copy=False)
        data = np.empty(t.shape)
        np.not_equal(t, 0, out=data)
        t -= 1
    else:
        t = np.minimum(np.searchsorted(uniq, nk), v - 1).astype(itype)
        ok = uniq[t] == nk
        data = ok.astype(np.float64)
        t[~ok] = 0
    np.maximum(t, 0, out=t)
    return t, data


def _block_matrix(uniq: np.ndarray, dims: np.ndarray, max_cells: int = 1 << 25, chunk: int = 1024,
                  table: np.ndarray | None = None):
    """The (V x V) 0/1 matrix of the 3 x 3 x 3 voxel blocks (scipy CSR, 27 entries a row).

    ``uniq`` are the sorted linear keys of the occupied voxels of a grid of ``dims``
    (with a free last layer in every column: see :func:`_block_sums`); a sparse
    (V x V) neighbour matrix times the moments (27 stored entries a row, zeros for
    empty neighbours).  The dense look-up
    table is allocated zeroed (calloc: only the pages next to occupied voxels are ever
    touched); id + 1, 0 = empty.  The matrix's index and value arrays are filled
    ``chunk`` voxels at a time (the temporaries stay in cache).  ``table``: that table
    when :func:`_voxel_grid_table` built it, not built again.
    """
    v = len(uniq)
    table, offs, itype = _block_lookup(uniq, dims, max_cells, table)
    ids = np.empty((v, 27), dtype=itype)
    data = np.empty((v, 27))
    for c0 in range(0, v, chunk):
        ids[c0:c0 + chunk], data[c0:c0 + chunk] = _block_rows(uniq, table, offs, itype, c0, chunk)
    from scipy.sparse import csr_matrix
    indptr = np.arange(0, 27 * v + 1, 27, dtype=itype)
    return csr_matrix((data.ravel(), ids.ravel(), indptr), shape=(v, v))


def _smallest_eigvec(cxx, cxy, cxz, cyy, cyz, czz):
    """Smallest eigenvalue and its unit eigenvector of many symmetric 3x3 matrices (closed form)."""
    # The operations of the expressions in the comments, in their order (the same values
    # to the last bit), most of them in place: a few buffers instead of ~60 temporaries.
    m = cxx + cyy  # m = (cxx + cyy + czz) / 3
    m += czz
    m /= 3.0
    a, b, c = cxx - m, cyy - m, czz - m
    sxy, sxz, syz = cxy * cxy, cxz * cxz, cyz * cyz  # (x ** 2 is x * x)
    pxy_yz, pxz_xy, pxz_yz = cxy * cyz, cxz * cxy, cxz * cyz
    # q = (a b c + 2 cxy cyz cxz - a cyz^2 - b cxz^2 - c cxy^2) / 2
    q = a * b
    q *= c
    t = 2 * cxy
    t *= cyz
    t *= cxz
    q += t
    q -= np.multiply(a, syz, out=t)
    q -= np.multiply(b, sxz, out=t)
    q -= np.multiply(c, sxy, out=t)
    q /= 2.0
    # p = (a a + b b + c c + 2 (cxy^2 + cxz^2 + cyz^2)) / 6
    p = a * a
    p += np.multiply(b, b, out=t)
    p += np.multiply(c, c, out=t)
    np.add(sxy, sxz, out=t)
    t += syz
    t *= 2
    p += t
    p /= 6.0
    sp = np.sqrt(np.maximum(p, 0.0, out=p), out=p)
    # r = clip(where(sp > 0, q / max(sp, 1e-300)^3, 0), -1, 1)
    np.power(np.maximum(sp, 1e-300, out=t), 3, out=t)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.divide(q, t, out=q)
    r[~(sp > 0)] = 0.0
    np.clip(r, -1.0, 1.0, out=r)
    # lam = m + 2 sp cos(arccos(r) / 3 + 2 pi / 3), the smallest of the three
    lam = np.arccos(r, out=r)
    lam /= 3.0
    lam += 2 * np.pi / 3
    np.cos(lam, out=lam)
    lam *= np.multiply(2, sp, out=t)
    lam += m
    # rows of (C - lam I); the eigenvector is the longest of their pairwise cross products
    # (component by component: no (V, 3, 3) stacks)
    a0, b1, c2 = np.subtract(cxx, lam, out=a), np.subtract(cyy, lam, out=b), np.subtract(czz, lam, out=c)
    # r0 = (a0, cxy, cxz), r1 = (cxy, b1, cyz), r2 = (cxz, cyz, c2)
    x01 = pxy_yz - cxz * b1           # cxy cyz - cxz b1
    y01 = pxz_xy - a0 * cyz           # cxz cxy - a0 cyz
    z01 = a0 * b1
    z01 -= sxy                        # a0 b1 - cxy cxy
    x02 = cxy * c2
    x02 -= pxz_yz                     # cxy c2 - cxz cyz
    y02 = sxz - a0 * c2               # cxz cxz - a0 c2
    z02 = a0 * cyz
    z02 -= pxz_xy                     # a0 cyz - cxy cxz
    x12 = b1 * c2
    x12 -= syz                        # b1 c2 - cyz cyz
    y12 = pxz_yz - cxy * c2           # cyz cxz - cxy c2
    z12 = pxy_yz - b1 * cxz           # cxy cyz - b1 cxz

    def sq3(x, y, z, out):  # x x + y y + z z
        np.multiply(x, x, out=out)
        out += np.multiply(y, y, out=t)
        out += np.multiply(z, z, out=t)
        return out
    n01 = sq3(x01, y01, z01, sxy)
    n02 = sq3(x02, y02, z02, sxz)
    n12 = sq3(x12, y12, z12, syz)
    use02 = n02 > n01  # argmax over (01, 02, 12), the first on ties
    for best, other in ((x01, x02), (y01, y02), (z01, z02), (n01, n02)):
        np.copyto(best, other, where=use02)  # best = where(use02, other, best)
    use12 = n12 > n01
    v = np.empty((len(lam), 3))
    v[:, 0] = np.where(use12, x12, x01)
    v[:, 1] = np.where(use12, y12, y01)
    v[:, 2] = np.where(use12, z12, z01)
    np.copyto(n01, n12, where=use12)
    ln = np.sqrt(n01, out=n01)
    bad = ln < 1e-300
    v /= np.where(bad, 1.0, ln)[:, None]
    if bad.any():  # isotropic or degenerate neighbourhoods: fall back to eigh
        # (the matrices of those rows only: (C - lam I) + lam I, entry by entry as before)
        i = np.flatnonzero(bad)
        li = lam[i][:, None]
        r0 = np.stack([a0[i], cxy[i], cxz[i]], axis=1)
        r1 = np.stack([cxy[i], b1[i], cyz[i]], axis=1)
        r2 = np.stack([cxz[i], cyz[i], c2[i]], axis=1)
        cov = np.stack([r0 + li * [1, 0, 0], r1 + li * [0, 1, 0], r2 + li * [0, 0, 1]], axis=1)
        v[i] = np.linalg.eigh(cov)[1][:, :, 0]
    return np.maximum(lam, 0.0, out=lam), v


def _neighbourhood_pca(p: np.ndarray, nb: np.ndarray, centre: np.ndarray, w: np.ndarray | None = None):
    """Smallest eigenvalue and eigenvector of the covariance of each neighbourhood ``p[nb]``
    (coordinates taken relative to ``centre``, one point per row, so that no precision is
    lost; the covariance does not depend on the reference point).  With weights ``w``
    (0 or 1, shaped like ``nb``) only the neighbours of weight 1 count."""
    # one contiguous (n, k) gather per coordinate (faster than strided views of p[nb])
    k = nb.shape[1]
    x, y, z = (np.take(np.ascontiguousarray(p[:, j]), nb) - centre[:, j:j + 1] for j in range(3))
    if w is None:
        mx, my, mz = x.mean(1), y.mean(1), z.mean(1)

        def m2(a, b):
            return np.einsum("nk,nk->n", a, b) / k
    else:
        x, y, z = x * w, y * w, z * w
        cnt = w.sum(1)
        mx, my, mz = x.sum(1) / cnt, y.sum(1) / cnt, z.sum(1) / cnt

        def m2(a, b):
            return np.einsum("nk,nk->n", a, b) / cnt  # a, b are zero outside the set
    return _smallest_eigvec(m2(x, x) - mx * mx, m2(x, y) - mx * my, m2(x, z) - mx * mz,
                            m2(y, y) - my * my, m2(y, z) - my * mz, m2(z, z) - mz * mz)


def _canonical_ties(dist: np.ndarray, nb: np.ndarray) -> None:
    """Order every row's neighbours by distance and, among equal distances, by index (in place).

    A kd-tree returns its neighbours sorted by distance, but equidistant ones in an order
    that depends on its build (leaf size, compaction, point order) and on the query (a
    distance bound); only rows that hold equal distances are re-sorted, so that sums
    over a row (the PCA) are the same to the last bit whatever tree produced it.
    """
    k = dist.shape[1]
    if k < 2:
        return
    eq = dist[:, 1:] == dist[:, :-1]  # (n, k - 1): runs of equal distances are contiguous
    # only rows with an equal pair out of index order change
    rows = np.flatnonzero((eq & (nb[:, 1:] < nb[:, :-1])).any(axis=1))
    if len(rows) == 0:
        return
    # sort each such row by (run of equal distances, index): the runs ascend with the
    # distances, so one integer sort of run * n + index per row orders every run by index
    n = int(nb[rows].max()) + 1
    key = np.zeros((len(rows), k), dtype=np.int64)
    np.cumsum(~eq[rows], axis=1, out=key[:, 1:])
    key *= n
    key += nb[rows]
    key.sort(axis=1)
    nb[rows] = key % n


def _tied_knn_pca(tree, p: np.ndarray, q: np.ndarray, k: int, workers: int = 1,
                  bound_m: float | None = None):
    """PCA of the ``k`` nearest neighbours of every query point with every point tied
    with the ``k``-th included.

    On quantised clouds (depth steps, grids) the ``k``-th and the next neighbours are
    often equidistant, and which of them a kd-tree returns depends on its build (point
    order, leaf size, the library).  Each neighbourhood here is the set of the points
    within the ``k``-th distance ``d_k`` (times ``1 + 1e-9``), which is the same set
    whatever the tie order: the ``k + 1``-th neighbour tells which rows are tied, and
    those rows are queried again with more neighbours until the last one lies beyond
    ``d_k``.  Equidistant neighbours are summed in the order of their indices
    (:func:`_canonical_ties`), so ``lam``, ``v`` and ``dist`` do not depend on the tree
    or on ``bound_m`` even in the last bit; in a row tied at the ``k``-th distance,
    which of the tied points is ``nb[:, -1]`` still does.

    Parameters
    ----------
    tree : scipy.spatial.cKDTree
        Tree of ``p``.
    p : ndarray (N, 3)
        The points, metres.
    q : ndarray (M, 3)
        Query points, metres.
    k : int
        Neighbourhood size (including the point itself), ``k < N``.
    workers : int
        Threads of the kd-tree query.
    bound_m : float or None
        Distance bound of the first query, metres (a kd-tree query that may stop at
        it is faster); rows whose ``k + 1``-th neighbour lies beyond it are queried
        again without it.  It changes nothing but the time.

    Returns
    -------
    lam : ndarray (M,)
        Smallest eigenvalue of each neighbourhood's covariance, m^2.
    v : ndarray (M, 3)
        Its unit eigenvector (not oriented).
    dist : ndarray (M, k)
        Distances of the ``k`` nearest neighbours, metres (ascending).
    nb : ndarray (M, k)
        Their indices (equidistant ones in ascending index order).
    """
    if bound_m is None:
        dist1, nb1 = tree.query(q, k=k + 1, workers=workers)
    else:
        dist1, nb1 = tree.query(q, k=k + 1, workers=workers, distance_upper_bound=bound_m)
        far = np.flatnonzero(~np.isfinite(dist1[:, k]))
        if len(far):
            dist1[far], nb1[far] = tree.query(q[far], k=k + 1, workers=workers)
    dist, nb = dist1[:, :k], np.ascontiguousarray(nb1[:, :k])
    _canonical_ties(dist, nb)
    r = dist[:, -1] * (1.0 + 1e-9) + 1e-15
    tied = np.flatnonzero(dist1[:, k] <= r)
    lam = np.empty(len(q))
    v = np.empty((len(q), 3))
    step = 100_000
    for i in range(0, len(q), step):  # every row (the few tied ones are redone below)
        lam[i:i + step], v[i:i + step] = _neighbourhood_pca(p, nb[i:i + step], q[i:i + step])
    kk = k
    while len(tied):
        # the tied rows again with more neighbours (k + 8, then twice as many), those
        # within r weighted 1
        kk = min(k + 8 if kk == k else 2 * kk, len(p))
        dt, nt = tree.query(q[tied], k=kk, workers=workers)
        done = (dt[:, -1] > r[tied]) | (kk == len(p))
        rows, dt, nt = tied[done], dt[done], nt[done]
        _canonical_ties(dt, nt)
        w = (dt <= r[rows, None]).astype(np.float64)
        lam[rows], v[rows] = _neighbourhood_pca(p, nt, q[rows], w)
        tied = tied[~done]
    return lam, v, dist, nb


def _knn_bound(tree, p: np.ndarray, k: int, workers: int = 1, sample: int = 256,
               quantile: float = 0.95) -> float:
    """A distance bound for the ``k + 1``-nearest-neighbour query of every point of ``p``:
    the ``quantile`` of the ``k + 1``-th neighbour distances of about ``sample`` points
    (every ``N // sample``-th), metres.  The points beyond it are queried again without
    a bound, so it changes the time only."""
    d, _ = tree.query(p[::max(1, len(p) // sample)], k=k + 1, workers=workers)
    return float(np.quantile(d[:, -1], quantile)) * (1.0 + 1e-9)


def estimate_normals(points_m: np.ndarray, k: int = 16, workers: int = 1,
                     return_spacing: bool = False):
    """Unit normals by PCA over the ``k`` nearest neighbours, oriented towards the origin.

    The points are queried in octree-cell order (memory locality makes the kd-tree
    query several times faster); the covariances are batched and their smallest
    eigenvectors found in closed form.

    Parameters
    ----------
    points_m : ndarray (N, 3), finite
    k : int
        Neighbourhood size (including the point itself).
    workers : int
        Threads of the kd-tree query.
    return_spacing : bool
        Also return the nearest-neighbour distance of every point and the
        local-plane residual ``sqrt(lambda_min)``.

    Returns
    -------
    normals : ndarray (N, 3)
    spacing_m, residual_m : ndarray (N,)
        Only when ``return_spacing``.
    normal_noise_deg : float
        Only when ``return_spacing``: the normals' own angular noise, from the
        median angle between neighbouring normals.
    """
    from scipy.spatial import cKDTree
    from .octree import cell_order
    p_in = np.asarray(points_m, dtype=np.float64)
    n = len(p_in)
    k = int(max(1, min(k, n)))
    lo = _cmin(p_in)
    cell = max(float(np.max(_cptp(p_in))) / 64.0, 1e-9)
    order = cell_order(p_in, lo, cell)  # = np.argsort(cell_keys(...), kind="stable")
    p = p_in[order]
    # compacted nodes query faster (the neighbourhoods do not depend on the tree's build,
    # see _tied_knn_pca)
    tree = cKDTree(p, balanced_tree=False)
    if k < n:  # every point tied with the k-th neighbour in the PCA (tie order free)
        lam, normals, dist, nb = _tied_knn_pca(tree, p, p, k, workers, _knn_bound(tree, p, k, workers))
    else:
        dist, nb = tree.query(p, k=k, workers=workers)
        if k == 1:
            nb, dist = nb[:, None], dist[:, None]
        lam, normals = _neighbourhood_pca(p, nb, p)
    resid = np.sqrt(lam)
    flip = np.einsum("ij,ij->i", normals, p) > 0  # towards the sensor at the origin
    np.multiply(normals, -1, out=normals, where=flip[:, None])  # (normals[flip] *= -1 in place)
    out_n = np.empty_like(normals)
    out_n[order] = normals
    if return_spacing:
        # The cloud's own normal noise: the angle between a point's normal and its k-th
        # neighbour's.  Each normal's tilt is Rayleigh with scale sigma; the two
        # neighbourhoods share about 40 % of their points, so the angle between them has
        # median ~ 1.18 sqrt(2 x 0.6) sigma = 1.29 sigma on smooth surfaces (edges and
        # curvature barely move a median).
        cosn = np.abs(np.einsum("ij,ij->i", normals, normals[nb[:, -1]]))
        noise_deg = float(np.degrees(np.median(np.arccos(np.clip(cosn, 0.0, 1.0))))) / 1.29
        sp = np.empty(n)
        sp[order] = dist[:, 1] if k > 1 else 0.0
        rs = np.empty(n)
        rs[order] = resid
        return out_n, sp, rs, noise_deg
    return out_n


def grid_normals(points_m: np.ndarray, k: int = 16, seed: int = 0, sample: int = 1500,
                 max_cells: int = 1 << 25):
    """Unit normals by PCA over voxel blocks, oriented towards the origin, with the cloud's spacing.

    The same estimator as :func:`estimate_normals` (the smallest principal axis of a
    neighbourhood of about ``k`` points) with the neighbourhoods taken from a voxel
    grid instead of a kd-tree: the points fall into cubic voxels of edge ``h``; the
    first and second moments of each voxel are summed over its 3 x 3 x 3 block, and
    the block's covariance gives the normal of every point in the voxel.  ``h`` is
    chosen so that a block holds about ``k`` points of a surface: ``h = 0.54 r_k``,
    with ``r_k`` the median distance to the ``k``-th neighbour of a random sample
    of ``sample`` points (a surface of density ``k / (pi r_k^2)`` puts ``~10.8 h^2``
    of its area, ``k`` points, into a block).  Points whose block holds fewer than
    ``k / 2`` points (sparse or isolated parts) get their normal from their ``k``
    nearest neighbours instead.  Memory and time are linear in the number of points
    (a few array passes and 27 look-ups per voxel): about half the CPU time of
    :func:`estimate_normals` on 60k points.  All points of a voxel share one normal,
    which makes two-point cylinder and sphere candidates rarer (their axis or centre
    comes from two normals): the accuracy sweep of ``bench/ransac_vs_peers.py`` lost a
    small cylinder with it, so :func:`detect_shapes` uses it only on request.

    Parameters
    ----------
    points_m : ndarray (N, 3), finite
    k : int
        Target neighbourhood size (points).
    seed : int
        Seed of the spacing sample.
    sample : int
        Points whose ``k`` nearest neighbours give the spacing, residual and density.
    max_cells : int
        Largest dense voxel look-up table; bigger grids use sorted-key search.

    Returns
    -------
    normals : ndarray (N, 3)
    spacing_m, residual_m : ndarray (S,)
        Nearest-neighbour distance and local-plane residual ``sqrt(lambda_min)`` of the
        ``k`` nearest neighbours of the sampled points.
    normal_noise_deg : float
        The normals' angular noise (median angle between a sampled point's normal and
        its ``k``-th neighbour's, / 1.29; see :func:`estimate_normals`).
    """
    from scipy.spatial import cKDTree
    p = np.asarray(points_m, dtype=np.float64)
    n = len(p)
    k = int(max(3, min(k, n)))
    tree = cKDTree(p, balanced_tree=False, compact_nodes=False)
    rng = np.random.default_rng(seed)
    pick = rng.choice(n, min(sample, n), replace=False) if n > sample else np.arange(n)
    dist, nb = tree.query(p[pick], k=k)
    lam_s, _ = _neighbourhood_pca(p, nb, p[pick])
    spacing = dist[:, 1]
    resid = np.sqrt(lam_s)
    r_k = float(np.median(dist[:, -1]))
    h = max(0.54 * r_k, 1e-9)
    # --- voxels and their moments (coordinates relative to the grid corner)
    lo = _cmin(p) - h
    ijk = np.floor((p - lo) / h).astype(np.int64)
    dims = _cmax(ijk) + 2
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    uniq, inv = np.unique(key, return_inverse=True)
    inv = inv.ravel()
    v = len(uniq)
    r = p - lo
    mom = np.empty((v, 10))
    mom[:, 0] = np.bincount(inv, minlength=v)
    cols = ((0,), (1,), (2,), (0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    for c, ax in enumerate(cols, start=1):
        w = r[:, ax[0]] if len(ax) == 1 else r[:, ax[0]] * r[:, ax[1]]
        mom[:, c] = np.bincount(inv, weights=w, minlength=v)
    block = _block_sums(uniq, dims, mom, max_cells)
    cnt = block[:, 0]
    safe = np.maximum(cnt, 1.0)
    mx, my, mz = block[:, 1] / safe, block[:, 2] / safe, block[:, 3] / safe
    _, vn = _smallest_eigvec(block[:, 4] / safe - mx * mx, block[:, 5] / safe - mx * my,
                             block[:, 6] / safe - mx * mz, block[:, 7] / safe - my * my,
                             block[:, 8] / safe - my * mz, block[:, 9] / safe - mz * mz)
    normals = vn[inv]
    sparse = np.flatnonzero(cnt[inv] < max(k // 2, 3))
    if len(sparse):  # thin parts: the k nearest neighbours
        _, nb2 = tree.query(p[sparse], k=k)
        _, normals[sparse] = _neighbourhood_pca(p, nb2, p[sparse])
    flip = np.einsum("ij,ij->i", normals, p) > 0  # towards the sensor at the origin
    np.multiply(normals, -1, out=normals, where=flip[:, None])  # (normals[flip] *= -1 in place)
    cosn = np.abs(np.einsum("ij,ij->i", normals[pick], normals[nb[:, -1]]))
    noise_deg = float(np.degrees(np.median(np.arccos(np.clip(cosn, 0.0, 1.0))))) / 1.29
    return normals, spacing, resid, noise_deg


def default_params(points_m: np.ndarray, noise: SensorNoise = KINECT_V1_NOISE,
                   params: RansacParams | None = None, spacing_m: np.ndarray | None = None,
                   plane_residual_m: np.ndarray | None = None,
                   normal_noise_deg: float | None = None,
                   cluster_spacing_m: np.ndarray | None = None) -> RansacParams:
    # ``normal_noise_deg`` (the normals' own noise, measured) is accepted for reference;
    # alpha stays with the noise model, which keeps noisy cylinders' candidates alive.
    """Resolve the data-dependent defaults of ``params`` (see :class:`RansacParams`).

    ``spacing_m`` and ``plane_residual_m`` (metres, per point) set epsilon and alpha;
    ``cluster_spacing_m``, when given (the spacing of the voxels that the detection runs
    on), sets beta instead of ``spacing_m``.
    """
    prm = params or RansacParams()
    p = np.asarray(points_m)
    rng_m = float(np.median(np.linalg.norm(p, axis=1))) if len(p) else 1.0
    sigma = float(noise.sigma_z(rng_m))
    if plane_residual_m is not None and len(plane_residual_m):
        # The cloud's own noise: the median local-plane residual of the PCA
        # neighbourhoods, corrected for the k - 3 degrees of freedom.
        k = prm.k_normals
        sigma = max(sigma, float(np.median(plane_residual_m)) * math.sqrt(k / max(k - 3, 1)))
    spacing = float(np.median(spacing_m)) if spacing_m is not None and len(spacing_m) else sigma
    spacing = max(spacing, 1e-6)
    eps = prm.epsilon_m if prm.epsilon_m is not None else 3.0 * sigma
    # Angular noise of a PCA normal fitted to k points spread over a disc of radius
    # R ~ spacing sqrt(k / pi): sigma_theta ~ 2 sigma / (R sqrt(k)).
    radius = spacing * math.sqrt(prm.k_normals / math.pi)
    sig_theta = math.degrees(math.atan(2 * sigma / (radius * math.sqrt(prm.k_normals))))
    alpha = prm.alpha_deg if prm.alpha_deg is not None else float(np.clip(3 * sig_theta, 10.0, 45.0))
    if cluster_spacing_m is not None and len(cluster_spacing_m):
        spacing = max(float(np.median(cluster_spacing_m)), 1e-6)
    beta = prm.beta_m if prm.beta_m is not None else 3.0 * spacing
    extent = float(np.max(_cptp(p))) if len(p) else 1.0
    rmax = prm.max_radius_m if prm.max_radius_m is not None else max(0.5 * extent, 4 * eps)
    return replace(prm, epsilon_m=float(eps), alpha_deg=float(alpha), beta_m=float(beta),
                   max_radius_m=float(rmax))


# ----------------------------------------------------------------------------- detection
def _refine(kind: str, params: np.ndarray, pts: np.ndarray, nrm: np.ndarray, prm: RansacParams,
            cos_alpha: float, rounds: int = 2, first=None):
    """Inliers on all points -> largest component -> least squares, ``rounds`` times.

    ``first``, when given, is the component of ``params`` itself on these points, as a
    ``rounds=0`` call returned it (its first pass is then not repeated).

    Returns ``(params, component indices into pts, lsq result or None)``.
    """
    eps = prm.epsilon_m
    lsq = None
    comp = np.zeros(0, dtype=np.int64)
    for it in range(rounds + 1):
        if it == 0 and first is not None:
            comp = first
            if len(comp) < MINIMAL_SET + 2:  # the inliers themselves (see below)
                return params, comp, lsq
        else:
            dist, cosang = S.residuals(kind, params, pts, nrm)
            inl = np.flatnonzero((np.abs(dist) < eps) & (cosang >= cos_alpha))
            if len(inl) < MINIMAL_SET + 2:
                return params, inl, lsq
            uv, period = S.domain_coords(kind, params, _rows(pts, inl))
            comp = inl[S.largest_component(uv, prm.beta_m, period)]
        if it == rounds or len(comp) < 8:
            break
        try:
            if kind == "plane":
                lsq = S.fit_plane(_rows(pts, comp))
            elif kind == "sphere":
                lsq = S.fit_sphere(_rows(pts, comp), init=params)
            else:
                lsq = S.fit_cylinder(_rows(pts, comp), init=params)
        except (np.linalg.LinAlgError, ValueError):
            break
        new = lsq.params
        if not np.all(np.isfinite(new)):
            break
        if kind != "plane" and new[-1] > prm.max_radius_m:
            break
        params = new
    return params, comp, lsq


def detect_shapes(points_m, normals=None, noise: SensorNoise = KINECT_V1_NOISE,
                  params: RansacParams | None = None, seed: int | None = None) -> Detection:
    """Detect planes, spheres and cylinders in a point cloud by Efficient RANSAC.

    Parameters
    ----------
    points_m : array (N, 3) or (H, W, 3)
        Points, metres, sensor at the origin; non-finite rows are ignored.
    normals : array like ``points_m`` or None
        Unit normals; estimated by PCA when None.
    noise : SensorNoise
        Sets the default inlier distance.
    params : RansacParams or None
    seed : int or None
        Overrides ``params.seed``.

    Returns
    -------
    Detection
        Shapes (empty when nothing of ``min_points`` is there) and a label per input point.

    Raises
    ------
    WreathError
        If ``points_m`` or ``normals`` is not an (N, 3) array.
    """
    t0 = time.perf_counter()
    prm = params or RansacParams()
    if seed is not None:
        prm = replace(prm, seed=int(seed))
    cc = _clean_scan(points_m)
    pts_all, keep, bounds, chk = cc.points, cc.keep, (cc.p_min, cc.p_max), cc.sample
    n_in = int(np.asarray(points_m).reshape(-1, 3).shape[0]) if np.asarray(points_m).size else 0

    def unlabelled():  # labels -1 and NaN normals of every input point (built when needed)
        return np.full(n_in, -1, dtype=np.int64), np.full((n_in, 3), np.nan)
    nrm_all = None
    if normals is not None:
        pts_all = np.asarray(pts_all, dtype=np.float64)  # (a float32 cloud: float64 here)
        nn = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        if nn.shape[0] != n_in:
            raise ParameterError(f"normals: expected {n_in} normals, got {nn.shape[0]}")
        nrm_all = nn[keep]
        good = np.all(np.isfinite(nrm_all), axis=1) & (np.linalg.norm(nrm_all, axis=1) > 0.5)
        if not good.all():  # fewer points: their bounds and sample again
            pts_all, keep, nrm_all = pts_all[good], keep[good], nrm_all[good]
            bounds, chk = (None, None), None
        nrm_all = nrm_all / np.linalg.norm(nrm_all, axis=1, keepdims=True)
        flip = np.einsum("ij,ij->i", nrm_all, pts_all) > 0
        nrm_all[flip] *= -1
    timings = {}
    if len(pts_all) < max(MINIMAL_SET, prm.min_points):
        return Detection((), *unlabelled(), prm, 0, timings)
    # All points duplicated or on one line: no surface can be fitted (checked on every
    # point of a stride that keeps at most about 10k).
    if chk is None:
        chk = pts_all[::max(1, len(pts_all) // 10_000)]
    cov = np.cov((chk - chk.mean(axis=0)).T)
    ev = np.linalg.eigvalsh(cov)
    if not np.all(np.isfinite(ev)) or ev[1] <= (1e-6 * max(ev[2], 1e-30)) or ev[2] < 1e-14:
        return Detection((), *unlabelled(), prm, 0, timings)
    # Bounded memory: voxel-downsample very large clouds.
    inverse = None
    given_normals = None
    vox_nrm = None
    cluster_spacing = None
    vox_tree = None  # the voxel means' kd-tree, when the voxel normals built one
    vox_mom = None  # the voxels' moments, for the planes' refit on all points
    vox_spacing = None  # the voxels' nearest-neighbour distances (_voxel_spacing), when taken
    pts = pts_all
    # shape_voxels=None: voxels of 60 when the cloud's measured noise is the noise model's
    # (checked on the voxel blocks below), else full resolution (see RansacParams).
    auto_vox = (prm.shape_voxels is None and nrm_all is None and len(pts_all) <= prm.max_points
                and len(pts_all) * _AUTO_SHAPE_VOXELS >= 1000 * prm.min_points)
    shape_voxels = _AUTO_SHAPE_VOXELS if auto_vox else int(prm.shape_voxels or 0)
    reordered = False
    if auto_vox:  # canonical order first: the voxel sums then do not depend on the row order
        order = canonical_order(pts_all)
        if order is not None:
            pts_all, keep, reordered = np.take(pts_all, order, axis=0), keep[order], True
            pts = pts_all
    target = prm.max_points
    if shape_voxels and nrm_all is None:  # dense: detect on voxels, min_points -> shape_voxels
        target = min(target, max(1000, int(len(pts_all) * shape_voxels / prm.min_points)))
    if len(pts_all) > 1.5 * target or len(pts_all) > prm.max_points:
        p_min, p_max = bounds if bounds[0] is not None else (_cmin(pts_all), _cmax(pts_all))
        ext = np.maximum(p_max - p_min, 1e-6)
        e = np.sort(ext)
        voxel = max(math.sqrt(e[1] * e[2] * 2.0 / target), 1e-6)  # a surface's share
        for it in range(10):
            grid, table = _voxel_grid_table(pts_all, voxel, p_min, p_max_m=p_max)
            if 0.6 * target <= len(grid.uniq) <= target:
                break
            voxel *= math.sqrt(len(grid.uniq) / (0.85 * target))
        accept = None
        if auto_vox:  # the measured noise decides before the edge normals are computed
            k = prm.k_normals
            rng_m = float(np.median(np.linalg.norm(np.asarray(pts_all[::max(1, len(pts_all) // 2000)],
                                                              dtype=np.float64), axis=1)))
            floor_m = _AUTO_VOXEL_NOISE_RATIO * float(noise.sigma_z(rng_m))

            def accept(med_res_m):
                return med_res_m * math.sqrt(k / max(k - 3, 1)) >= floor_m
        if nrm_all is None:
            vox = _voxel_normals(pts_all, voxel, grid, prm.k_normals, table=table, accept=accept)
            if vox is None:  # not the model's noise: full resolution (see RansacParams)
                shape_voxels = 0
            else:
                pts, inverse, vox_nrm, vox_res = vox.reduced, vox.inverse, vox.normals, vox.residual
                vox_tree, vox_mom = vox.tree, vox.moments
                if table is not None:  # the voxels' spacing (below) from the voxel table
                    vox_spacing = _voxel_spacing(pts, prm.seed, grid, table, voxel, vox_tree)
        else:  # given normals: the voxel means only
            inverse, counts = grid.inverse, grid.counts
            pts = np.stack([np.bincount(inverse, weights=pts_all[:, j], minlength=len(counts))
                            for j in range(3)], axis=1) / counts[:, None]
        del table  # the dense voxel table (28 MB on the box): not needed past the block sums
        given_normals = nrm_all
        if nrm_all is not None:  # given normals: their mean per voxel
            vn = np.stack([np.bincount(inverse, weights=nrm_all[:, j], minlength=len(pts))
                           for j in range(3)], axis=1)
            ln = np.linalg.norm(vn, axis=1, keepdims=True)
            nrm_all = vn / ln if np.all(ln > 1e-9) else None
    if prm.shape_voxels is None:  # the decision, in the returned params
        prm = replace(prm, shape_voxels=shape_voxels if auto_vox and inverse is not None else 0)
    if inverse is None:
        # full resolution: float64 points (a float32 cloud was read as it is until here)
        pts_all = np.asarray(pts_all, dtype=np.float64)
        pts = pts_all
        # Canonical point order (lexicographic in x, y, z): the kd-tree, the octree and
        # the RANSAC draws then see the same cloud whatever the order of the input rows,
        # so a permuted cloud gets the same shapes.  (Voxel means are in voxel-key order.)
        order = canonical_order(pts_all)
        if order is not None:
            pts_all, keep = np.take(pts_all, order, axis=0), keep[order]
            if nrm_all is not None:
                nrm_all = np.take(nrm_all, order, axis=0)
            pts = pts_all
    t1 = time.perf_counter()
    timings["voxels"] = (t1 - t0) * 1e3
    if nrm_all is None and vox_nrm is not None:
        # downsampled: the voxels' block normals.  The noise (hence epsilon) is that of
        # the input points, the blocks' local-plane residual; beta follows the voxels'
        # spacing.  Alpha: clouds of up to max_points (downsampled for shape_voxels only)
        # keep the alpha of a full-resolution detection, from the input's spacing (the
        # voxels' over the square root of the points per voxel; with the voxels' spacing
        # the noisy real caixa scans split into more planes and cylinder pieces); larger
        # clouds keep the voxels' (the input's spacing lost 6 of 87 shapes in the
        # accuracy sweep of bench/ransac_vs_peers.py).
        nrm = vox_nrm
        spacing = vox_spacing if vox_spacing is not None else _voxel_spacing(pts, prm.seed, None, None,
                                                                             None, vox_tree)
        if len(pts_all) <= prm.max_points:
            cluster_spacing = spacing
            spacing = spacing / math.sqrt(len(pts_all) / len(pts))
        resid = vox_res
        nnoise = None
    elif nrm_all is None:
        if prm.normal_method == "grid":
            nrm, spacing, resid, nnoise = grid_normals(pts, prm.k_normals, seed=prm.seed)
        else:
            nrm, spacing, resid, nnoise = estimate_normals(pts, prm.k_normals, return_spacing=True)
    else:
        nrm = nrm_all
        from scipy.spatial import cKDTree
        sub = pts[np.random.default_rng(prm.seed).choice(len(pts), min(len(pts), 20000), replace=False)]
        d, _ = cKDTree(pts).query(sub, k=2)
        spacing, resid, nnoise = d[:, 1], None, None
    timings["normals"] = (time.perf_counter() - t1) * 1e3
    prm = default_params(pts, noise, prm, spacing, resid, nnoise, cluster_spacing)
    prm_detect = prm
    if inverse is not None:  # a shape of min_points input points has fewer voxels
        prm_detect = replace(prm, min_points=max(30, int(prm.min_points * len(pts) / len(pts_all))))
    shapes_local, draws = _detect(pts, nrm, prm_detect)
    timings["ransac"] = (time.perf_counter() - t1) * 1e3 - timings["normals"]
    t2 = time.perf_counter()
    lab_local = np.full(len(pts), -1, dtype=np.int64)
    for i, sh in enumerate(shapes_local):
        lab_local[sh.indices] = i
    if shapes_local:
        lab_local = _fill_edges(pts, lab_local, shapes_local, prm.epsilon_m, prm.beta_m,
                                tree=vox_tree)
        shapes_local = [replace(sh, indices=np.flatnonzero(lab_local == i))
                        for i, sh in enumerate(shapes_local)]
    timings["fill"] = (time.perf_counter() - t2) * 1e3
    if inverse is not None:
        # Every input point takes its voxel's shape if it lies within epsilon of it; each
        # shape is then refitted on all of its points.
        nrm_clean = _rows(nrm, inverse)
        identity = len(keep) == n_in and not reordered  # keep is then arange(n_in)
        lab_clean, kept = _label_points(pts_all, inverse, lab_local, shapes_local, prm.epsilon_m,
                                        prm.min_points, moments=vox_mom)
        out_shapes = tuple(replace(k.fitted(shapes_local[k.shape]),
                                   indices=k.indices if identity else np.sort(keep[k.indices])) for k in kept)
        timings["full"] = (time.perf_counter() - t2) * 1e3 - timings["fill"]
    else:
        lab_clean, nrm_clean = lab_local, nrm
        out_shapes = tuple(replace(sh, indices=np.sort(keep[sh.indices])) for sh in shapes_local)
    nrm_clean = nrm_clean if given_normals is None else given_normals
    if len(keep) == n_in and inverse is not None and not reordered:  # every input point finite, input order
        labels_in, normals_in = lab_clean, np.ascontiguousarray(nrm_clean, dtype=np.float64)
    else:
        labels_in, normals_in = unlabelled()
        labels_in[keep] = lab_clean
        normals_in[keep] = nrm_clean
    timings["total"] = (time.perf_counter() - t0) * 1e3
    return Detection(out_shapes, labels_in, normals_in, prm, draws, timings)



# _label_points refits a plane from voxel moments about the grid centre only while its
# centroid's squared distance from that centre is at most this many times its points' mean
# squared distance from the centroid: the moments' cancellation error (~1e-16 x that
# distance^2 in the scatter) then stays within ~1e4 times fit_plane's own (which shifts to
# its first point, within the shape's extent).  Measured on the bench's box and cube and the
# real scans (2 seeds, also shape_voxels=60): at most 113, 3.5e3 on the PCL mug scene's
# table (the same shapes as without the fall-back).
_MOMENTS_FAR = 1e4


class _KeptShape(NamedTuple):
    """A shape of a voxel detection kept by :func:`_label_points`, and its input points."""
    shape: int
    """Its index in the voxel detection's shapes."""
    indices: np.ndarray
    """(M,) int indices of its input points, ascending."""
    points: np.ndarray | None
    """(M, 3) those points, metres; None when ``plane`` holds its refit."""
    plane: S.PlaneLSQ | None
    """A plane's least-squares refit from its voxels' moments, or None (refit on ``points``)."""

    def fitted(self, sh: Shape) -> Shape:
        """``sh`` (the voxel detection's shape) least-squares refitted on these points;
        its indices are None, for the caller to set."""
        if self.plane is not None:
            return Shape("plane", self.plane.params, None, self.plane.rms_m)
        return _make_shape(sh.kind, sh.params, None, self.points, None)


def _label_points(pts: np.ndarray, inverse: np.ndarray, lab_vox: np.ndarray, shapes, eps_m: float,
                  min_points: int, chunk: int = 1 << 14, moments=None) -> tuple[np.ndarray, list]:
    """Labels of the input points of a detection on voxels, and the shapes' points.

    Every point takes its voxel's shape when it lies within ``eps_m`` of it; shapes left
    with fewer than ``min_points`` points are dropped.  (Giving the points of edge voxels
    to the nearest of the planes in their 3 x 3 x 3 block was tried: it sharpened most
    faces but tilted a 626-point face of a held-out scene by 1 deg, because a small
    face's voxel plane is off near its edges.)

    Parameters
    ----------
    pts : ndarray (N, 3), float64 or float32
        Input points, metres.
    inverse : ndarray (N,) int
        Voxel of every point.
    lab_vox : ndarray (V,) int
        Shape of every voxel (-1 none).
    shapes : sequence of Shape
        The voxel detection's shapes.
    eps_m : float
        Inlier distance, metres: a point keeps its voxel's shape when its distance from
        the shape's surface is below it.
    min_points : int
        Fewest input points a kept shape has.
    chunk : int
        Points tested at a time (their rows and distances stay in cache).
    moments : tuple or None
        ``(mom, origin_m)``: per voxel its point count and the sums of ``p - origin_m``
        and of its products (the columns of :class:`_VoxelNormals`'
        ``moments``).  Planes are then refitted from the moments of their voxels
        less those of the points that fail the distance test (no copy of their points),
        unless the squared distance of a plane's centroid from ``origin_m`` exceeds
        ``_MOMENTS_FAR`` times the mean squared distance of its points from their
        centroid: :func:`fit_plane` on its points then.

    Returns
    -------
    labels : ndarray (N,) int
        Index into ``kept`` of every point, -1 none.
    kept : list of _KeptShape
        Per kept shape, in the order of ``shapes``: its index there, its point indices
        (ascending), and those points -- or, for a plane refitted from ``moments``, its
        least-squares plane (:meth:`_KeptShape.fitted` gives the refitted shape).
    """
    n_sh = len(shapes)
    small_t = np.int8 if n_sh < 127 else np.int16 if n_sh < 32000 else np.int64
    # the points of every voxel label, ascending (one stable radix sort of small labels)
    lab = np.take(lab_vox.astype(small_t), inverse)  # (np.take: faster than fancy indexing)
    if n_sh > 8:  # many shapes: one stable radix sort groups them all
        by_lab = np.argsort(lab, kind="stable")
        bounds = np.zeros(n_sh + 2, dtype=np.int64)
        np.cumsum(np.bincount(lab + 1, minlength=n_sh + 1), out=bounds[1:])
    labels = np.full(len(pts), -1, dtype=np.int64)
    kept = []
    vox_sums = None
    if moments is not None:  # per shape, the moments of all points of its voxels
        mom, origin = moments
        vox_sums = _row_sums_by_group(mom, lab_vox + 1, n_sh + 1)[1:]
    for i, sh in enumerate(shapes):
        # (a few shapes: one scan each, the same ascending indices)
        cand = by_lab[bounds[i + 1]:bounds[i + 2]] if n_sh > 8 else np.flatnonzero(lab == i)
        by_moments = vox_sums is not None and sh.kind == "plane"
        # chunk by chunk (the gathered rows and their distances stay in cache), the kept
        # points and indices written straight into their arrays
        pin = None if by_moments else np.empty((len(cand), 3))
        idx = np.empty(len(cand), dtype=cand.dtype)
        m = 0
        out_s1, out_s2 = np.zeros(3), np.zeros((3, 3))  # sums of the points that fail
        for c0 in range(0, len(cand), chunk):
            cc = cand[c0:c0 + chunk]
            pc = np.asarray(_rows(pts, cc), dtype=np.float64)  # (a float32 cloud's rows as float64)
            d = pc @ sh.params[:3] + sh.params[3] if sh.kind == "plane" else \
                S.residuals(sh.kind, sh.params, pc, None)[0]
            ok = np.abs(d) < eps_m
            sel = np.flatnonzero(ok)
            np.take(cc, sel, out=idx[m:m + len(sel)], mode="clip")  # (in range; unbuffered)
            if by_moments:
                if len(sel) < len(cc):
                    r = pc[~ok] - origin
                    out_s1 += r.sum(axis=0)
                    out_s2 += r.T @ r
            else:
                np.take(pc, sel, axis=0, out=pin[m:m + len(sel)], mode="clip")
            m += len(sel)
        if m < min_points:
            continue
        idx = idx[:m]
        labels[idx] = len(kept)
        if by_moments:
            t = vox_sums[i]
            s1 = t[1:4] - out_s1
            s2 = np.array([[t[4], t[5], t[6]], [t[5], t[7], t[8]], [t[6], t[8], t[9]]]) - out_s2
            c_rel = s1 / m
            spread = (np.trace(s2) - m * float(c_rel @ c_rel)) / m  # mean squared distance to the centroid, m^2
            if float(c_rel @ c_rel) > _MOMENTS_FAR * max(spread, 0.0):
                # far from the moments' origin (the grid centre, which one stray point can
                # move): the cancellation in the scatter would cost more than fit_plane's own
                kept.append(_KeptShape(i, idx, np.asarray(_rows(pts, idx), dtype=np.float64), None))
            else:
                kept.append(_KeptShape(i, idx, None, S.plane_lsq_from_sums(m, s1, s2, origin)))
        else:
            kept.append(_KeptShape(i, idx, pin[:m], None))
    return labels, kept


def _detect(pts: np.ndarray, nrm: np.ndarray, prm: RansacParams) -> tuple[list, int]:
    """The RANSAC loop on finite points with normals; returns (shapes, draws)."""
    rng = np.random.default_rng(prm.seed)
    n = len(pts)
    eps, cos_a = prm.epsilon_m, math.cos(math.radians(prm.alpha_deg))
    spacing = prm.beta_m / 3.0
    lo, hi = _cmin(pts), _cmax(pts)
    extent = float(np.max(hi - lo))
    depth = int(np.clip(math.floor(math.log2(max(extent / (4 * spacing), 2.0))), 1, 12))
    alive = np.ones(n, dtype=bool)
    alive_idx = np.arange(n)
    tree = CellOctree(pts, depth, _bounds=(lo, hi))
    tree_index = np.arange(n)
    level_score = np.ones(depth)
    level_draws = np.ones(depth)
    sets_drawn = np.zeros((0, MINIMAL_SET), dtype=np.int64)
    # candidate pool (parallel arrays)
    pool_kind = np.zeros(0, dtype=np.int64)
    pool_params = np.zeros((0, 7))
    pool_sets = np.zeros((0, MINIMAL_SET), dtype=np.int64)
    pool_level = np.zeros(0, dtype=np.int64)
    pool_score = np.zeros(0)
    pool_exact = np.zeros(0)  # exact component size, -1 unknown
    pool_n = np.zeros(0)  # points of the subset behind each pool score (small or subset)

    def pool_keep(sel):
        # the candidates ``sel`` (indices or a mask) of every parallel array of the pool
        nonlocal pool_kind, pool_params, pool_sets, pool_level, pool_score, pool_exact, pool_n
        pool_kind, pool_params, pool_sets = pool_kind[sel], pool_params[sel], pool_sets[sel]
        pool_level, pool_score, pool_exact = pool_level[sel], pool_score[sel], pool_exact[sel]
        pool_n = pool_n[sel]

    kinds = [k for k in S.KINDS if k in prm.kinds]
    kind_id = {k: i for i, k in enumerate(S.KINDS)}
    shapes: list[Shape] = []
    total_draws = 0
    subset = None

    def new_subset():
        m = min(prm.subset_size, len(alive_idx))
        return rng.choice(alive_idx, m, replace=False)

    # the points and normals of the scoring subsets and of the remaining points, gathered
    # once each time those change (not once per scoring call)
    gathered: dict = {}
    # the exact components of the candidates scored on the remaining points (kind and
    # parameters -> indices into them), until those change
    exact_comp: dict = {}

    def gather(key, idx):
        # keyed by name and checked by identity: a new index array (a new subset, the
        # remaining points after a removal) is gathered again, never served stale rows
        hit = gathered.get(key)
        if hit is None or hit[0] is not idx:
            hit = gathered[key] = (idx, _rows(pts, idx), _rows(nrm, idx))
        return hit[1], hit[2]

    def score_on(key, idx_pts, kid, prms):
        p_sub, n_sub = gather(key, idx_pts)
        return S.count_compatible(S.KINDS[kid], prms[:, :S.N_PARAMS[S.KINDS[kid]]],
                                  p_sub, n_sub, eps, cos_a)

    def sigmas(score, n_sub):
        # _REFINE_SIGMAS binomial sigmas of subset estimates ``score`` from ``n_sub`` points
        return _REFINE_SIGMAS * np.sqrt(np.maximum(score, 1.0) * n_alive / n_sub)

    def second_stage(kid, cand, raw1, sc1, sig1, best_lo):
        # the larger subset for the candidates (of one kind) whose small-subset estimate
        # ``sc1`` (counts ``raw1``) plus ``sig1`` reaches ``best_lo``: their count there is
        # small's (its first points) plus the rest's.  Returns (estimates, subset sizes).
        sc = sc1.copy()
        n_sc = np.full(len(sc), float(len(small)))
        if len(rest):
            near = np.flatnonzero(sc1 + sig1 >= best_lo)
            if len(near):
                raw = raw1[near] + score_on("rest", rest, kid, cand[near])
                sc[near] = raw * (n_alive / len(subset))
                n_sc[near] = len(subset)
        return sc, n_sc

    def prob_found(size, draws, n_alive):
        p1 = size / (n_alive * depth * 2 ** (MINIMAL_SET - 1))
        p1 = min(max(p1, 0.0), 1.0)
        return 1.0 - (1.0 - p1) ** draws

    subset = new_subset()
    small = subset[:max(200, len(subset) // 8)]  # the first-stage scoring subset
    rest = subset[len(small):]  # the subset beyond it (small's counts are reused)
    while len(alive_idx) >= prm.min_points and total_draws < prm.max_draws:
        n_alive = len(alive_idx)
        # --- draw a batch of minimal sets, localised in octree cells
        if len(tree_index) > 1.6 * n_alive:  # many dead points in the cells: rebuild
            tree = CellOctree(_rows(pts, alive_idx), depth)
            tree_index = alive_idx
        b = prm.batch
        w = level_score / level_draws
        w = 0.9 * w / w.sum() + 0.1 / depth
        lev = rng.choice(depth, b, p=w / w.sum()) + 1
        first_local = rng.integers(0, len(tree_index), b)
        sets = tree_index[tree.sample_in_cells(first_local, lev, MINIMAL_SET - 1, rng)]
        total_draws += b
        ok = alive[sets].all(axis=1)
        ok &= (sets[:, 0] != sets[:, 1]) & (sets[:, 0] != sets[:, 2]) & (sets[:, 1] != sets[:, 2])
        sets_drawn = np.concatenate([sets_drawn, sets[ok]])
        sets, lev = sets[ok], lev[ok]
        np.add.at(level_draws, lev - 1, 1.0)
        if len(sets):
            p3, n3 = _rows(pts, sets), _rows(nrm, sets)
            # subset scoring in two stages: a small subset ranks every candidate, the best
            # few are scored again on the larger subset -- only those whose small-subset
            # estimate plus two binomial sigmas reaches the best lower bound known (of this
            # batch's estimates less two sigmas, and of the pool's), as Schnabel et al.
            # refine only candidates whose confidence interval overlaps the best one's; the
            # others enter the pool with the small subset's estimate (rescored on a new
            # subset after every extraction)
            staged = []
            best_lo = 0.0
            if len(pool_score):
                lo_pool = np.where(pool_exact >= 0, pool_exact, pool_score - sigmas(pool_score, pool_n))
                best_lo = float(lo_pool.max())
            for kind in kinds:
                if kind == "plane":
                    cand, good = S.plane_candidates(p3, n3, cos_a)
                elif kind == "sphere":
                    cand, good = S.sphere_candidates(p3, n3, eps, cos_a, prm.max_radius_m)
                else:
                    cand, good = S.cylinder_candidates(p3, n3, eps, cos_a, prm.max_radius_m)
                if not good.any():
                    continue
                cand = cand[good]
                kid = kind_id[kind]
                gsets, glev = sets[good], lev[good]
                raw1 = score_on("small", small, kid, cand)
                sc1 = raw1 * (n_alive / len(small))
                np.add.at(level_score, glev - 1, sc1 / n_alive)
                top_c = np.argsort(-sc1, kind="stable")[:48]
                top_c = top_c[sc1[top_c] > 0]
                if len(top_c) == 0:
                    continue
                sig1 = sigmas(sc1[top_c], len(small))
                best_lo = max(best_lo, float(np.max(sc1[top_c] - sig1)))
                staged.append((kid, cand[top_c], gsets[top_c], glev[top_c], raw1[top_c], sc1[top_c], sig1))
            for kid, cand, gsets, glev, raw1, sc1, sig1 in staged:
                sc, n_sc = second_stage(kid, cand, raw1, sc1, sig1, best_lo)
                keep_c = sc > 0
                cpad = np.zeros((int(keep_c.sum()), 7))
                cpad[:, :cand.shape[1]] = cand[keep_c]
                pool_kind = np.concatenate([pool_kind, np.full(len(cpad), kid)])
                pool_params = np.concatenate([pool_params, cpad])
                pool_sets = np.concatenate([pool_sets, gsets[keep_c]])
                pool_level = np.concatenate([pool_level, glev[keep_c]])
                pool_score = np.concatenate([pool_score, sc[keep_c]])
                pool_exact = np.concatenate([pool_exact, np.full(len(cpad), -1.0)])
                pool_n = np.concatenate([pool_n, n_sc[keep_c]])
            # keep the pool bounded: the best few hundred candidates
            if len(pool_score) > 400:
                pool_keep(np.argsort(-pool_score, kind="stable")[:300])
        s_valid = len(sets_drawn)
        if len(pool_score) == 0:
            if prob_found(prm.min_points, s_valid, n_alive) > prm.probability:
                break
            continue
        # --- the best candidates: exact scores on all remaining points
        order = np.argsort(-np.where(pool_exact >= 0, pool_exact, pool_score), kind="stable")
        best_est = pool_exact[order[0]] if pool_exact[order[0]] >= 0 else pool_score[order[0]]
        if prob_found(best_est, s_valid, n_alive) < prm.probability:
            if prob_found(prm.min_points, s_valid, n_alive) > prm.probability and \
                    best_est < prm.min_points:
                break
            continue
        # exact scores (largest component on all remaining points) of the best few, in
        # order of their estimates, until the best exact score reaches the next
        # candidate's estimate less two binomial sigmas of the subset estimate (the
        # rest cannot be clearly better; the least squares refinement that follows
        # makes near-equal candidates the same shape)
        cands = order[:4]
        top = []
        for pos, ci in enumerate(cands):
            if pool_exact[ci] < 0:
                kind = S.KINDS[pool_kind[ci]]
                prms = pool_params[ci, :S.N_PARAMS[kind]]
                _, comp, _ = _refine(kind, prms, *gather("alive", alive_idx), prm, cos_a, rounds=0)
                pool_exact[ci] = len(comp)
                exact_comp[(int(pool_kind[ci]), prms.tobytes())] = comp
            top.append(ci)
            if pos + 1 < len(cands):
                nxt = cands[pos + 1]
                if pool_exact[nxt] >= 0:
                    bound = pool_exact[nxt]
                else:
                    bound = pool_score[nxt] - _REFINE_SIGMAS * math.sqrt(max(pool_score[nxt], 1.0)
                                                                         * n_alive / pool_n[nxt])
                if max(pool_exact[top]) >= bound:
                    break
        top = np.asarray(top)
        best = top[int(np.argmax(pool_exact[top]))]
        if pool_exact[best] < prm.min_points:
            if pool_exact[best] < best_est:
                # the estimate was too optimistic; drop the candidates that failed
                drop = top[pool_exact[top] < prm.min_points]
                keepm = np.ones(len(pool_score), dtype=bool)
                keepm[drop] = False
                pool_keep(keepm)
            if prob_found(prm.min_points, s_valid, n_alive) > prm.probability:
                break
            continue
        # --- accept: refine with least squares on the component, remove its points
        kind = S.KINDS[pool_kind[best]]
        prms = pool_params[best, :S.N_PARAMS[kind]]
        p_alive, n_alive_nrm = gather("alive", alive_idx)
        new_p, comp, lsq = _refine(kind, prms, p_alive, n_alive_nrm, prm, cos_a, rounds=2,
                                   first=exact_comp.get((int(pool_kind[best]), prms.tobytes())))
        if kind != "plane" and len(comp) >= prm.min_points:
            pc = _rows(p_alive, comp)
            if _nearly_flat(pc, lsq, eps):
                # a huge-radius cylinder or sphere through a flat patch: it is a plane
                kind = "plane"
                new_p, comp, lsq = _refine("plane", S.fit_plane(pc).params,
                                           p_alive, n_alive_nrm, prm, cos_a, rounds=2)
        comp_idx = alive_idx[comp]
        if kind != "plane" and len(comp_idx) >= prm.min_points:
            flat = _has_planar_part(kind, new_p, _rows(pts, comp_idx), _rows(nrm, comp_idx), prm, rng)
            if flat is not None:  # a curved candidate bridging flat faces: take the face
                kind = "plane"
                new_p, comp, lsq = _refine("plane", flat, p_alive, n_alive_nrm, prm, cos_a,
                                           rounds=2)
                comp_idx = alive_idx[comp]
        if len(comp_idx) < prm.min_points:
            keepm = np.ones(len(pool_score), dtype=bool)
            keepm[best] = False
            pool_keep(keepm)
            continue
        shapes.append(_make_shape(kind, new_p, comp_idx, pts, lsq))
        alive[comp_idx] = False
        alive_idx = np.flatnonzero(alive)
        # discard minimal sets and candidates that touched the removed points
        sets_drawn = sets_drawn[alive[sets_drawn].all(axis=1)]
        pool_keep(alive[pool_sets].all(axis=1))
        if len(alive_idx) < prm.min_points:
            break
        subset = new_subset()
        small = subset[:max(200, len(subset) // 8)]
        rest = subset[len(small):]
        gathered.clear()
        exact_comp.clear()
        pool_exact = np.full(len(pool_score), -1.0)
        # the pool on the new subset, in the same two stages as a batch: every candidate on
        # its first eighth, the larger subset for those whose interval overlaps the best's
        # (second_stage with the best lower bound of the whole pool)
        n_alive = len(alive_idx)
        raw1 = np.zeros(len(pool_score))
        by_kind = [(kid, np.flatnonzero(pool_kind == kid)) for kid in np.unique(pool_kind)]
        for kid, m in by_kind:
            raw1[m] = score_on("small", small, kid, pool_params[m])
        pool_score = raw1 * (n_alive / len(small))
        pool_n = np.full(len(pool_score), float(len(small)))
        if len(pool_score):
            sig1 = sigmas(pool_score, len(small))
            best_lo = float(np.max(pool_score - sig1))
            for kid, m in by_kind:
                pool_score[m], pool_n[m] = second_stage(kid, pool_params[m], raw1[m], pool_score[m],
                                                        sig1[m], best_lo)
    return shapes, total_draws


def _fill_edges(pts: np.ndarray, labels: np.ndarray, shapes, eps_m: float, radius_m: float,
                rounds: int = 3, tree=None, k_tree: int = 8) -> np.ndarray:
    """Give unassigned points next to a shape to that shape when they lie within ``eps_m`` of it.

    Near an edge the PCA normals blend the two faces, so the normal test leaves a
    band of points to nobody; those still on a shape's surface are its points.
    Grown ``rounds`` times from the shapes' inliers, neighbours within ``radius_m``.
    ``tree``: a kd-tree of all of ``pts`` when one exists; the first round then finds
    a free point's nearest taken point among its ``k_tree`` nearest points
    (:func:`_nearest_taken_by_tree`) instead of building a tree of the taken points.
    """
    lab = labels.copy()
    free = np.flatnonzero(lab < 0)
    taken = np.flatnonzero(lab >= 0)
    if len(free) == 0 or len(taken) == 0:
        return lab
    # The nearest taken point of every free point, kept over the rounds: each round only
    # the points taken in the previous one are new, so only they get a (small) kd-tree.
    best_d = np.full(len(free), np.inf)
    best_own = np.full(len(free), -1, dtype=np.int64)
    for rnd in range(rounds):
        if len(free) == 0 or len(taken) == 0:
            break
        if rnd == 0 and tree is not None and len(pts) > k_tree:
            dist, owner = _nearest_taken_by_tree(pts, lab, free, taken, tree, radius_m, k_tree)
        else:
            dist, owner = _nearest_taken(pts, lab, free, taken, radius_m)
        closer = dist < best_d
        best_d[closer] = dist[closer]
        best_own[closer] = owner[closer]
        near = np.flatnonzero(np.isfinite(best_d))
        if len(near) == 0:
            break
        cand, owner = free[near], best_own[near]
        ok = np.zeros(len(cand), dtype=bool)
        for i in np.unique(owner):
            m = owner == i
            d, _ = S.residuals(shapes[i].kind, shapes[i].params, pts[cand[m]], None)
            ok[m] = np.abs(d) < eps_m
        if not ok.any():
            break
        lab[cand[ok]] = owner[ok]
        taken = cand[ok]
        still = np.ones(len(free), dtype=bool)
        still[near[ok]] = False
        free, best_d, best_own = free[still], best_d[still], best_own[still]
    return lab


def _nearest_taken_by_tree(pts: np.ndarray, lab: np.ndarray, free: np.ndarray, taken: np.ndarray,
                           tree, radius_m: float, k_tree: int) -> tuple[np.ndarray, np.ndarray]:
    """The nearest taken point of every free point within ``radius_m``, through a kd-tree of all of ``pts``.

    A free point's nearest taken point is the first taken one among its ``k_tree``
    nearest points; rows whose ``k_tree`` neighbours within ``radius_m`` are all free
    ask a kd-tree of the taken points instead (the nearest taken one is farther).

    Parameters
    ----------
    pts : ndarray (N, 3)
        Points, metres.
    lab : ndarray (N,) int
        Shape of every point, -1 free.
    free, taken : ndarray of int
        Indices of the free points and of the taken points.
    tree : scipy.spatial.cKDTree
        kd-tree of all of ``pts``.
    radius_m : float
        Largest distance, metres.
    k_tree : int
        Neighbours asked of ``tree``.

    Returns
    -------
    dist_m : ndarray (len(free),)
        Distance to the nearest taken point, metres (inf: none within ``radius_m``).
    owner : ndarray (len(free),) int
        Its shape (-1: none).
    """
    dk, nk = tree.query(_rows(pts, free), k=k_tree, distance_upper_bound=radius_m)
    dk, nk = dk.reshape(len(free), -1), nk.reshape(len(free), -1)  # (k_tree = 1: 1-D)
    own = lab[np.minimum(nk, len(pts) - 1)]
    hit = (own >= 0) & np.isfinite(dk)
    first = np.argmax(hit, axis=1)
    rows = np.arange(len(free))
    dist = np.where(hit[rows, first], dk[rows, first], np.inf)
    owner = np.where(hit[rows, first], own[rows, first], -1)
    # all k_tree neighbours within the radius free: the nearest taken one is farther
    again = np.flatnonzero(~hit.any(axis=1) & np.isfinite(dk[:, -1]))
    if len(again):
        dist[again], owner[again] = _nearest_taken(pts, lab, free[again], taken, radius_m)
    return dist, owner


def _nearest_taken(pts: np.ndarray, lab: np.ndarray, free: np.ndarray, taken: np.ndarray,
                   radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The nearest taken point of every free point within ``radius_m``, through a kd-tree
    of the taken points: ``(dist_m, owner)`` as :func:`_nearest_taken_by_tree` returns them
    (inf and -1 where none is within ``radius_m``)."""
    from scipy.spatial import cKDTree
    dist, nb = cKDTree(_rows(pts, taken), balanced_tree=False, compact_nodes=False).query(
        _rows(pts, free), k=1, distance_upper_bound=radius_m)
    owner = np.full(len(free), -1, dtype=np.int64)
    fin = np.isfinite(dist)
    owner[fin] = lab[taken[nb[fin]]]
    return dist, owner


def _has_planar_part(kind: str, params: np.ndarray, p: np.ndarray, n: np.ndarray,
                     prm: RansacParams, rng, n_dirs: int = 64, max_pts: int = 1500):
    """The plane ``[n, d]`` of a flat part hiding in a curved shape's inliers, or None.

    A flat part holds 40 % of the inliers, their normals agree within alpha/2, and a
    plane explains them clearly better (RMS below 0.8 times) than the curved shape does
    -- on a true cylinder's strip a plane can only do worse.  A cylinder or sphere
    through two faces of a prism is like that; the caller extracts the plane instead.
    """
    if len(p) > max_pts:
        pick = rng.choice(len(p), max_pts, replace=False)
        p, n = p[pick], n[pick]
    dirs = n[rng.choice(len(n), min(n_dirs, len(n)), replace=False)]
    cos_half = math.cos(math.radians(prm.alpha_deg / 2))
    agree = np.abs(S._outer3(n, dirs)) >= cos_half
    frac = agree.mean(axis=0)
    best = int(np.argmax(frac))
    if frac[best] < 0.4 or agree[:, best].sum() < 8:
        return None
    part = p[agree[:, best]]
    curved_rms = float(np.sqrt(np.mean(S.residuals(kind, params, part, None)[0] ** 2)))
    plane = S.fit_plane(part)
    if plane.rms_m < prm.epsilon_m / 2 and plane.rms_m < 0.8 * curved_rms:
        return plane.params
    return None


def _nearly_flat(p: np.ndarray, lsq, eps_m: float) -> bool:
    """True when a plane explains a curved shape's points about as well as the shape does
    (its sagitta is within the noise)."""
    rms_shape = lsq.rms_m if lsq is not None else eps_m / 3.0
    rms_plane = S.fit_plane(p).rms_m
    return bool(rms_plane < 2.0 * max(rms_shape, 1e-9) or rms_plane < eps_m / 3.0)


def _make_shape(kind: str, params: np.ndarray, idx: np.ndarray | None, pts: np.ndarray, lsq) -> Shape:
    """The shape of the points ``pts[idx]`` (``idx`` None: all of ``pts``; the shape's
    indices are then None for the caller to set), least-squares refitted unless ``lsq``."""
    p = pts if idx is None else _rows(pts, idx)
    if kind == "plane":
        lsq = S.fit_plane(p)
        return Shape("plane", lsq.params, idx, lsq.rms_m)
    if kind == "sphere":
        if lsq is None:
            lsq = S.fit_sphere(p, init=params)
        return Shape("sphere", lsq.params, idx, lsq.rms_m, lsq.radius_sigma_m)
    if lsq is None:
        lsq = S.fit_cylinder(p, init=params)
    return Shape("cylinder", lsq.params, idx, lsq.rms_m, lsq.radius_sigma_m, lsq.height_m)


# ----------------------------------------------------------------------------- curved segments
def _bic(rss: float, n: int, k: int) -> float:
    return n * math.log(max(rss, 1e-30) / n) + k * math.log(n)


def fit_curved(segment: CurvedSegment, noise: SensorNoise = KINECT_V1_NOISE,
               min_points: int = 30, first_fit_points: int = 1500, max_fit_points: int = 4000,
               reject_rss_ratio: float = 2.0) -> CurvedSegment:
    """Fit a cylinder or a sphere to a curved segment, whichever explains it better.

    Both primitives are fitted by geometric least squares (a cylinder from the
    normals' least-present direction as axis, a sphere from the algebraic fit),
    each refitted once without the points beyond ``3 max(sigma_z, rms)``; the one
    with the lower Bayesian information criterion ``n ln(RSS/n) + p ln n``
    (cylinder p = 5, sphere p = 4; RSS over all points, each residual capped at
    ``3 max(sigma_z, rms)``) is kept.  Fits whose radius exceeds five times the
    segment's extent (a nearly flat patch) are rejected; a sphere's refinement
    stops as soon as its radius runs past ten times the extent.

    Speed: the first fits use a random subsample of at most ``first_fit_points``
    points, the refit (always done, from the first fit: a few iterations) one of
    ``max_fit_points`` (fixed seeds; RMS, RSS and inliers are over all points); a
    primitive whose first fit leaves a capped RSS above ``reject_rss_ratio`` times
    the other's is dropped before its refit -- on the synthesized scenes the refit
    never reversed a first-fit verdict that clear.

    Parameters
    ----------
    segment : CurvedSegment
        Its ``points_m`` (and ``normals`` when given; else PCA normals are estimated).
    noise : SensorNoise
        Sets the outlier distance at the segment's median range.
    min_points : int
        Segments with fewer finite points are returned unchanged.
    first_fit_points, max_fit_points : int
        Points behind the first and the final least-squares refinement (a
        subsample when more).
    reject_rss_ratio : float
        Capped-RSS ratio of the two first fits beyond which the worse primitive is
        not refitted (``inf``: always refit both).

    Returns
    -------
    CurvedSegment
        A copy with ``cylinder`` or ``sphere`` filled (the other None), or the
        segment unchanged when neither primitive fits.
    """
    pts, keep = clean_points(segment.points_m, "segment.points_m")
    if len(pts) < max(int(min_points), 8):
        return segment
    ev = np.linalg.eigvalsh(np.cov(pts.T))
    if ev[1] <= 1e-6 * max(ev[2], 1e-30):
        return segment
    nrm, npts = None, pts
    if segment.normals is not None:
        nn = np.asarray(segment.normals, dtype=np.float64).reshape(-1, 3)
        if len(nn) == len(np.asarray(segment.points_m).reshape(-1, 3)):
            nn = nn[keep]
            ok = np.isfinite(nn).all(axis=1)
            # the depth path leaves no normal at edge pixels: the axis comes from the others
            if ok.sum() >= max(8, len(nn) // 2):
                nrm, npts = (nn, pts) if ok.all() else (nn[ok], pts[ok])
    if nrm is None:
        nrm = estimate_normals(pts, k=min(16, len(pts)))
    n_fit = max(int(first_fit_points), MINIMAL_SET + 5)
    if len(npts) > n_fit:                 # the cylinder's start: a subsample suffices
        pick = np.random.default_rng(0).choice(len(npts), n_fit, replace=False)
        npts, nrm = npts[pick], nrm[pick]
    extent = max(float(np.max(_cptp(pts))), 1e-6)
    sigma = float(noise.sigma_z(float(np.median(np.linalg.norm(pts, axis=1)))))

    def first_fit(kind):
        if kind == "sphere":
            c0, r0 = S._sphere_algebraic(S._subsample(pts, n_fit))
            if not r0 < 20.0 * extent:    # a nearly flat patch: no sphere to refine
                return None
            return S.fit_sphere(pts, init=np.append(c0, r0), max_points=n_fit,
                                max_radius_m=10.0 * extent)
        return S.fit_cylinder(pts, S.cylinder_init_from_normals(npts, nrm), max_points=n_fit,
                              max_radius_m=10.0 * extent)

    def scored(kind, f):
        res = S.residuals(kind, f.params, pts, None)[0]
        cap = 3.0 * max(sigma, f.rms_m)
        rss = float(np.sum(np.minimum(res ** 2, cap * cap)))
        return res, rss, _bic(rss, len(pts), 4 if kind == "sphere" else 5)

    def usable(f):
        return np.isfinite(f.radius_m) and 0 < f.radius_m < 5 * extent

    first = {}
    for kind in ("sphere", "cylinder"):
        try:
            f = first_fit(kind)
        except (np.linalg.LinAlgError, ValueError):
            continue
        if f is None or not usable(f):
            continue                      # rejected below anyway; its inlier refit would run to its limit
        first[kind] = (f, *scored(kind, f))
    if len(first) == 2 and np.isfinite(reject_rss_ratio):
        (ka, (_, _, rss_a, _)), (kb, (_, _, rss_b, _)) = first.items()
        if rss_a > reject_rss_ratio * rss_b:
            del first[ka]
        elif rss_b > reject_rss_ratio * rss_a:
            del first[kb]
    fits = {}
    for kind, (f, res, _rss, bic) in first.items():
        inl = np.abs(res) < 3 * max(sigma, f.rms_m)
        if inl.sum() >= MINIMAL_SET + 5:
            sel = pts[inl] if inl.sum() < len(pts) else pts
            try:
                f = S.fit_sphere(sel, init=f.params, max_points=max_fit_points) if kind == "sphere" \
                    else S.fit_cylinder(sel, f.params, max_points=max_fit_points)
            except (np.linalg.LinAlgError, ValueError):
                continue
            if not usable(f):
                continue
            bic = scored(kind, f)[2]
        fits[kind] = (f, bic)
    if not fits:
        return segment
    kind = min(fits, key=lambda k: fits[k][1])
    f = fits[kind][0]
    if kind == "sphere":
        return replace(segment, sphere=SphereFit(f.center_m, f.radius_m, f.n_points, f.rms_m,
                                                 f.radius_sigma_m), cylinder=None)
    return replace(segment, cylinder=CylinderFit(f.point_m, f.axis, f.radius_m, f.height_m, f.n_points,
                                                 f.rms_m, f.radius_sigma_m), sphere=None)


def segment_cloud(points, normals=None, noise: SensorNoise = KINECT_V1_NOISE, params=None):
    """Segment an unorganized cloud into support, objects, faces and curved segments.

    See :func:`perception.cloud.segment_cloud` (re-exported here).
    """
    from .cloud import segment_cloud as _segment_cloud
    return _segment_cloud(points, normals=normals, noise=noise, params=params)
