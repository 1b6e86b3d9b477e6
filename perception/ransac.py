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

from . import shapes as S
from .cloud_normals import estimate_normals
from .errors import ParameterError
from .features import CurvedSegment, CylinderFit, SphereFit
from .octree import CellOctree
from .points import _clean_scan, _cmax, _cmin, _cptp, _row_norms, _rows, canonical_order, clean_points
from .sensor import KINECT_V1_NOISE, SensorNoise
from .voxels import (_row_sums_by_group, _voxel_grid_table, _voxel_normals, _voxel_spacing, grid_normals,
                     voxel_downsample, voxel_downsample_normals)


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
    rng_m = float(np.median(_row_norms(p))) if len(p) else 1.0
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
class _Refined(NamedTuple):
    """What :func:`_refine` found."""
    params: np.ndarray
    """The shape's parameters after the last accepted least-squares fit."""
    component: np.ndarray
    """Indices into the points of the largest connected component of its inliers."""
    lsq: Optional[object]
    """The last least-squares result, or None (no fit)."""
    fitted: Optional[np.ndarray]
    """The indices into the points ``lsq`` was fitted on, or None; often ``component``
    itself, once the refinement has converged."""


def _refine(kind: str, params: np.ndarray, pts: np.ndarray, nrm: np.ndarray, prm: RansacParams,
            cos_alpha: float, rounds: int = 2, first=None) -> _Refined:
    """Inliers on all points -> largest component -> least squares, ``rounds`` times.

    ``first``, when given, is the component of ``params`` itself on these points, as a
    ``rounds=0`` call returned it (its first pass is then not repeated).
    """
    eps = prm.epsilon_m
    lsq = fitted = None
    comp = np.zeros(0, dtype=np.int64)

    def result(p, c):
        return _Refined(p, c, lsq, fitted)
    for it in range(rounds + 1):
        if it == 0 and first is not None:
            comp = first
            if len(comp) < MINIMAL_SET + 2:  # the inliers themselves (see below)
                return result(params, comp)
        else:
            dist, cosang = S.residuals(kind, params, pts, nrm)
            inl = np.flatnonzero((np.abs(dist) < eps) & (cosang >= cos_alpha))
            if len(inl) < MINIMAL_SET + 2:
                return result(params, inl)
            uv, period = S.domain_coords(kind, params, _rows(pts, inl))
            comp = inl[S.largest_component(uv, prm.beta_m, period)]
            if kind == "plane" and fitted is not None and np.array_equal(comp, fitted):
                # converged: a plane's fit has no start value, so each further round would
                # fit these same points again, to the same bits, and find this component
                break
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
        new, fitted = lsq.params, comp
        if not np.all(np.isfinite(new)):
            break
        if kind != "plane" and new[-1] > prm.max_radius_m:
            break
        params = new
    return result(params, comp)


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
            # (without the counts when the voxel normals sum the points per voxel anyway)
            grid, table = _voxel_grid_table(pts_all, voxel, p_min, p_max_m=p_max,
                                            counts=nrm_all is not None)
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
    # the points themselves serve as all remaining points' rows while none is removed
    # (_rows' copy would be the same C-contiguous float64 rows)
    whole = all(a.dtype == np.float64 and a.flags.c_contiguous and a.ndim == 2 for a in (pts, nrm))
    # the exact components of the candidates scored on the remaining points (kind and
    # parameters -> indices into them), until those change
    exact_comp: dict = {}

    def gather(key, idx):
        # keyed by name and checked by identity: a new index array (a new subset, the
        # remaining points after a removal) is gathered again, never served stale rows
        hit = gathered.get(key)
        if hit is None or hit[0] is not idx:
            if len(idx) == n and key == "alive" and whole:  # every point alive: arange(n)
                hit = gathered[key] = (idx, pts, nrm)  # (the rows a copy would have)
            else:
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
                comp = _refine(kind, prms, *gather("alive", alive_idx), prm, cos_a, rounds=0).component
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
        new_p, comp, lsq, fitted = _refine(kind, prms, p_alive, n_alive_nrm, prm, cos_a, rounds=2,
                                           first=exact_comp.get((int(pool_kind[best]), prms.tobytes())))
        if kind != "plane" and len(comp) >= prm.min_points:
            pc = _rows(p_alive, comp)
            if _nearly_flat(pc, lsq, eps):
                # a huge-radius cylinder or sphere through a flat patch: it is a plane
                kind = "plane"
                new_p, comp, lsq, fitted = _refine("plane", S.fit_plane(pc).params, p_alive,
                                                   n_alive_nrm, prm, cos_a, rounds=2)
        comp_idx = alive_idx[comp]
        if kind != "plane" and len(comp_idx) >= prm.min_points:
            flat = _has_planar_part(kind, new_p, _rows(pts, comp_idx), _rows(nrm, comp_idx), prm, rng)
            if flat is not None:  # a curved candidate bridging flat faces: take the face
                kind = "plane"
                new_p, comp, lsq, fitted = _refine("plane", flat, p_alive, n_alive_nrm, prm, cos_a,
                                                   rounds=2)
                comp_idx = alive_idx[comp]
        if len(comp_idx) < prm.min_points:
            keepm = np.ones(len(pool_score), dtype=bool)
            keepm[best] = False
            pool_keep(keepm)
            continue
        # _make_shape refits a shape unless given its least squares: a plane's is the
        # refinement's last fit only when that was on its final component (the same rows
        # in the same order, so the same bits), else it is refitted there
        if kind == "plane" and not (fitted is not None and np.array_equal(fitted, comp)):
            lsq = None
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


def _make_shape(kind: str, params: np.ndarray, idx: np.ndarray | None, pts: np.ndarray,
                lsq) -> Shape:
    """The shape of the points ``pts[idx]`` (``idx`` None: all of ``pts``; the shape's
    indices are then None for the caller to set), least-squares refitted unless ``lsq``
    (the least squares of exactly these points) is given."""
    if kind == "plane":
        if lsq is None:
            lsq = S.fit_plane(pts if idx is None else _rows(pts, idx))
        return Shape("plane", lsq.params, idx, lsq.rms_m)
    p = pts if idx is None else _rows(pts, idx)
    if kind == "sphere":
        if lsq is None:
            lsq = S.fit_sphere(p, init=params)
        return Shape("sphere", lsq.params, idx, lsq.rms_m, lsq.radius_sigma_m)
    if lsq is None:
        lsq = S.fit_cylinder(p, init=params)
    return Shape("cylinder", lsq.params, idx, lsq.rms_m, lsq.radius_sigma_m, lsq.height_m)


# ----------------------------------------------------------------------------- curved segments
def _bic(rss: float, n: int, k: int) -> float:
    """Bayesian information criterion of a least-squares fit with Gaussian residuals:
    ``n ln(rss / n) + k ln n`` for ``n`` points, residual sum of squares ``rss`` (m^2)
    and ``k`` parameters (lower is better)."""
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
    from . import shape_kernels as K
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    # the covariance's eigenvalues, the extent and the median range in one compiled call
    ev, extent, range_m = K.segment_stats(pts)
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
    extent = max(float(extent), 1e-6)
    sigma = float(noise.sigma_z(float(range_m)))

    # a fit of radius 5 extents or more is not usable: the solvers return its radius alone
    r_usable = 5.0 * extent

    def first_fit(kind):
        if kind == "sphere":
            c0, r0 = S._sphere_algebraic(S._subsample(pts, n_fit))
            if not r0 < 20.0 * extent:    # a nearly flat patch: no sphere to refine
                return None
            return S.fit_sphere(pts, init=np.append(c0, r0), max_points=n_fit,
                                max_radius_m=10.0 * extent, finish_below_m=r_usable)
        return S.fit_cylinder(pts, S.cylinder_init_from_normals(npts, nrm), max_points=n_fit,
                              max_radius_m=10.0 * extent, finish_below_m=r_usable)

    def scored(kind, f):
        # the distances (as S.residuals) and their capped squares' sum in one compiled call
        cap = 3.0 * max(sigma, f.rms_m)
        res, rss = K.capped_residuals(K.SPHERE if kind == "sphere" else K.CYLINDER,
                                      f.params, pts, cap)
        return res, rss, _bic(rss, len(pts), 4 if kind == "sphere" else 5)

    def usable(f):
        return np.isfinite(f.radius_m) and 0 < f.radius_m < r_usable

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
                f = S.fit_sphere(sel, init=f.params, max_points=max_fit_points,
                                 finish_below_m=r_usable) if kind == "sphere" \
                    else S.fit_cylinder(sel, f.params, max_points=max_fit_points,
                                        finish_below_m=r_usable)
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
