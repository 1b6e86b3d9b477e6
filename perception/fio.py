"""Focal interest operator (FIO): translational symmetries of a face's boundary.

The paper's Algorithm 1: a focal point starts at a seed on an edge and moves,
step by step, in the direction that maximises a translational-symmetry
measure of its neighbourhood, until the measure drops below a threshold or
the data ends.  The visited positions are the {e} elements; when a straight
line fits them within a tolerance the path is a translation ℝ.

Translational symmetry of the neighbourhood (here): the patch ``N(p)`` of
boundary points within ``radius_m`` of the focal point ``p``, shifted by
``step_m`` along a unit direction ``d``, is compared with the data: the
measure is the fraction of shifted points that land within ``tol_m`` of a
boundary point (a k-d tree query),

    T(p, d) = |{q in N(p) : dist(q + step d, data) <= tol}| / |N(p)|.

The walks read the test from one table per face (:func:`_match_grid`), on a
raster of cells of ``tol_m / 8``: the tolerance is blurred by at most
``tol_m sqrt 2 / 8``, in the same way for every face, large or small.  A face's
operator -- its table, seeds and walks -- runs in one compiled kernel
(:func:`perception.fio_kernels.face_walks`; grid lookups answer the
neighbourhood queries as a k-d tree would).

Along a straight edge T = 1 in the edge direction and about 0 across it; at a
corner the patch wraps round onto the next side, its shifted copy falls off
the boundary and T drops, so the walk stops there.  On an arc T stays high
while the direction turns, so the path curves and its line fit fails.  The
two walks from a seed (one each way) also end where they meet: round a
closed boundary (a disc) the path covers it once.

Examples
--------
>>> import numpy as np
>>> from perception.fio import focal_interest
>>> x = np.linspace(0, 0.2, 201)
>>> edge = np.c_[x, np.zeros_like(x)]
>>> tr = focal_interest(edge, [0.1, 0.0], step_m=0.004, tol_m=0.001)
>>> tr.is_line, round(abs(float(tr.direction[0])), 3), tr.length_m > 0.15
(True, 1.0, True)
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from .camera import Intrinsics
from .errors import ParameterError, WreathError
from .features import Outline, Plane, Translation
from .prst import _cross3, _next, _vec_norm, check_points_2d
from .sensor import KINECT_V1_NOISE, SensorNoise

__all__ = ["focal_interest", "translational_symmetry", "face_translations", "faces_translations",
           "boundary_points"]


def translational_symmetry(tree: cKDTree, points_2d: np.ndarray, focal, directions,
                           step_m: float, radius_m: float, tol_m: float) -> np.ndarray:
    """The measure T(p, d) for each direction (rows of ``directions``), in [0, 1].

    Returns zeros when the neighbourhood holds fewer than 3 points (the data ends).
    """
    idx = tree.query_ball_point(np.asarray(focal, dtype=np.float64), radius_m)
    d = np.atleast_2d(np.asarray(directions, dtype=np.float64))
    if len(idx) < 3:
        return np.zeros(len(d))
    patch = points_2d[idx]
    shifted = patch[None, :, :] + step_m * d[:, None, :]
    dist, _ = tree.query(shifted.reshape(-1, 2), k=1, distance_upper_bound=tol_m)
    hit = np.isfinite(dist).reshape(len(d), len(idx))
    return hit.mean(axis=1)


def _symmetry_all_directions(tree: cKDTree, points_2d: np.ndarray, focal, n_dir: int,
                             step_m: float, radius_m: float, tol_m: float) -> np.ndarray:
    """:func:`translational_symmetry` for the ``n_dir`` directions ``k 2 pi / n_dir``, at once.

    A patch point ``q`` shifted by ``step d`` lands within ``tol`` of a boundary
    point ``x`` exactly when ``v = x - q`` lies in the annulus
    ``| |v| - step | < tol`` and the angle between ``d`` and ``v`` is below
    ``alpha = arccos((step^2 + |v|^2 - tol^2) / (2 step |v|))``: each such pair
    covers an arc of directions, and the measure of a direction is the share of
    patch points with a pair whose arc covers it.  One k-d tree query for the
    neighbourhood instead of one per shifted point; equal to the shifted-point
    test up to rounding at the arcs' ends.
    """
    f = np.asarray(focal, dtype=np.float64)
    idx = tree.query_ball_point(f, radius_m)
    if len(idx) < 3:
        return np.zeros(n_dir)
    patch = points_2d[idx]
    near = points_2d[tree.query_ball_point(f, radius_m + step_m + tol_m)]
    vx = near[None, :, 0] - patch[:, 0:1]
    vy = near[None, :, 1] - patch[:, 1:2]
    rho2 = vx * vx + vy * vy
    lo = max(step_m - tol_m, 0.0)
    ii, jj = np.nonzero((rho2 > lo * lo) & (rho2 < (step_m + tol_m) ** 2))
    n_p = len(idx)
    if not len(ii):
        return np.zeros(n_dir)
    vx, vy = vx[ii, jj], vy[ii, jj]
    rho = np.sqrt(rho2[ii, jj])
    c = (step_m * step_m + rho * rho - tol_m * tol_m) / (2.0 * step_m * rho)
    alpha = np.arccos(np.clip(c, -1.0, 1.0))
    th = np.arctan2(vy, vx)
    dk = 2.0 * np.pi / n_dir
    k_lo = np.ceil((th - alpha) / dk).astype(np.int64)
    k_hi = np.floor((th + alpha) / dk).astype(np.int64)
    ok = k_hi >= k_lo
    ii, k_lo, k_hi = ii[ok], k_lo[ok], k_hi[ok]
    full = (k_hi - k_lo + 1) >= n_dir
    k_lo = np.where(full, 0, k_lo)
    k_hi = np.where(full, n_dir - 1, k_hi)
    w = 3 * n_dir
    cnt = np.zeros(n_p * w + 1, dtype=np.int64)
    np.add.at(cnt, ii * w + k_lo + n_dir, 1)
    np.add.at(cnt, ii * w + k_hi + 1 + n_dir, -1)
    cover = np.cumsum(cnt[:-1].reshape(n_p, w), axis=1)
    cover = cover[:, :n_dir] + cover[:, n_dir:2 * n_dir] + cover[:, 2 * n_dir:]
    return (cover > 0).mean(axis=0)


def _unit(a):
    return np.stack([np.cos(a), np.sin(a)], axis=-1)


@lru_cache(maxsize=64)
def _direction_grid(n_dir: int, max_turn_deg: float) -> int:
    """Number of grid directions over 360 deg holding the seed's ``n_dir`` directions, their
    opposites and every turn of the walk (multiples of ``max_turn_deg / 2``): even, at most 7200."""
    from fractions import Fraction
    from math import gcd
    a = Fraction(360, int(n_dir))
    b = Fraction(float(max_turn_deg)).limit_denominator(1000) / 2
    g = Fraction(gcd(a.numerator * b.denominator, b.numerator * a.denominator),
                 a.denominator * b.denominator) if b else a
    n = Fraction(360) / g
    if n.denominator != 1 or n > 7200:
        return 7200
    n = int(n)
    return n if n % 2 == 0 else 2 * n


@lru_cache(maxsize=64)
def _grid_units(n_grid: int) -> np.ndarray:
    """Unit vectors (n_grid, 2) of the grid directions ``k 2 pi / n_grid`` (read-only)."""
    ug = _unit(np.arange(n_grid) * (2 * np.pi / n_grid))
    ug.flags.writeable = False
    return ug


@lru_cache(maxsize=64)
def _heading_offsets(n_grid: int, max_turn_deg: float) -> np.ndarray:
    """Grid offsets of the 5 headings a step tries, ``-max_turn_deg .. max_turn_deg`` (read-only)."""
    off = np.round(np.linspace(-max_turn_deg, max_turn_deg, 5) * n_grid / 360.0).astype(np.int64)
    off.flags.writeable = False
    return off


#: Cells per match tolerance of :func:`_match_grid` (cell side ``tol / 8``).
_GRID_SUB = 8

#: Largest raster of :func:`_match_grid` built, cells (beyond it each entry searches the
#: occupied cells instead).
_GRID_MAX_CELLS = 1 << 22


def _match_grid(pts: np.ndarray, rows: np.ndarray, n_grid: int, step_m: float,
                tol_m: float, max_cells: int = _GRID_MAX_CELLS) -> np.ndarray:
    """Which patch points have a match after a shift: ``(len(rows), n_grid)`` booleans.

    Entry ``(r, k)`` tells whether ``p + step (cos, sin)(2 pi k / n_grid)``, for the
    boundary point ``p = pts[rows[r]]``, lies within ``tol`` of a boundary point -- the
    test of :func:`translational_symmetry` for one patch point -- on a raster: the
    boundary points are binned into square cells of side ``c = tol / 8``
    (:data:`_GRID_SUB`); every cell whose centre lies within ``tol`` of an occupied
    cell's centre is marked (a disc of cells stamped around each occupied one), and the
    entry is the mark of the cell holding the shifted point.  The test is the
    shifted-point test with the two points moved to their cells' centres, each by at
    most ``c / sqrt 2``: a shifted point within ``tol - c sqrt 2`` of a boundary point
    always matches, one beyond ``tol + c sqrt 2`` never (the tolerance is blurred by
    18 %; the exact test agrees on 98-99 % of the entries on a face's boundary; coarser
    cells, ``tol / 6``, shortened a walk on a noise-free pixel lattice, whose distances
    sit on the tolerance).  The cost is the disc stamps and one read per entry, instead
    of the arcs of every pair of points in the annulus ``(step - tol, step + tol)``,
    which a face seen at grazing incidence (large steps and tolerances) makes ten times
    as many.

    The cells, and so the table, do not depend on the raster's size: a raster of more
    than ``max_cells`` cells is not built, each entry looks for an occupied cell within
    the disc around its cell instead (:func:`perception.fio_kernels.match_table`), so
    every face, however large, gets the same test.
    """
    from .fio_kernels import match_table
    return match_table(np.ascontiguousarray(pts, dtype=np.float64),
                       np.ascontiguousarray(rows, dtype=np.int64), _grid_units(n_grid),
                       float(step_m), float(tol_m), _GRID_SUB, int(max_cells))


def _run_seeds(pts, seeds, *, step_m, radius_m, tol_m, threshold, n_directions, max_turn_deg,
               max_steps, stop_points, stop_radius_m):
    """The focal interest operator from each seed: each seed's path (P, 2), back to front."""
    return _run_seeds_many([dict(pts=pts, seeds=seeds, step_m=step_m, radius_m=radius_m,
                                 tol_m=tol_m, stop_points=stop_points,
                                 stop_radius_m=stop_radius_m)],
                           threshold=threshold, n_directions=n_directions,
                           max_turn_deg=max_turn_deg, max_steps=max_steps)[0]


def _run_seeds_many(faces, *, threshold, n_directions, max_turn_deg, max_steps):
    """:func:`_run_seeds` of several faces (dicts of ``pts``, ``seeds``, ``step_m``,
    ``radius_m``, ``tol_m``, ``stop_points``, ``stop_radius_m``), face by face: each face's
    list of paths (back to front, through the seed's nearest boundary point).

    Per face (:func:`perception.fio_kernels.face_walks`): the patch points are the
    boundary points thinned to one per square of half the match tolerance (the measure
    is a share of them; a denser patch only repeats its matches), the match table is
    :func:`_match_grid`'s (its raster; the entries are read where the walks need them).
    A seed whose best direction's measure (of the ``n_directions``; when they are not
    grid directions, :func:`_symmetry_all_directions`' exact scan) reaches
    ``threshold`` walks both ways, all of the face's walkers in lockstep.  A walker starts heading along a grid direction (of ``n_grid``, from
    :func:`_direction_grid`); each step tries the headings ``k + off_idx``
    (:func:`_heading_offsets`) and moves one step along the one whose neighbourhood (the
    patch points within the radius) is most translation-symmetric.  A measure below
    ``threshold`` ends the walk unless it recovers within one further step straight
    ahead (a noisy patch, not a corner).  The new position is the mean of the boundary
    points within 0.75 steps (without one, the nearest within the radius; without that,
    the data ends).  A walk also ends where the snapped step is short or turns by more
    than 30 deg (a corner), where it comes back within half a step of its earlier path
    (a closed loop) or of its partner's path after the start (the walker from the same
    seed the other way: round a closed boundary the two meet half way, and each would
    otherwise go round it all), and within the stop radius of one of the face's stop
    points.  A path holds the positions up to each walk's last strong step.
    """
    from .fio_kernels import face_walks, nearest
    n_grid = _direction_grid(n_directions, max_turn_deg)
    off_idx = _heading_offsets(n_grid, max_turn_deg)
    ratio = n_grid // n_directions if n_grid % n_directions == 0 else 0
    ug = _grid_units(n_grid)
    cos_turn = float(np.cos(np.deg2rad(30.0)))
    out = []
    for f in faces:
        pts = np.ascontiguousarray(f["pts"], dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or not len(pts):
            raise ParameterError(f"boundary points must be a non-empty (N, 2) array, "
                                 f"got shape {pts.shape}")
        step_m, radius_m, tol_m = float(f["step_m"]), float(f["radius_m"]), float(f["tol_m"])
        seeds = np.ascontiguousarray(np.atleast_2d(np.asarray(f["seeds"], dtype=np.float64)))
        if ratio:
            t0 = _NO_MEASURE
        else:                   # the seeds' directions are off the grid: the exact scan
            tree = cKDTree(pts)
            t0 = np.array([_symmetry_all_directions(tree, pts, pts[i], n_directions, step_m,
                                                    radius_m, tol_m)
                           for i in nearest(pts, seeds)]).reshape(len(seeds), n_directions)
        sp = f["stop_points"]
        sp = _NO_POINTS if sp is None or not len(sp) else \
            np.ascontiguousarray(sp, dtype=np.float64).reshape(-1, 2)
        flat, off = face_walks(pts, seeds, t0, step_m, radius_m, tol_m, sp,
                               float(f["stop_radius_m"]), ug, off_idx, ratio, float(threshold),
                               int(max_steps), cos_turn, 1, _GRID_SUB, _GRID_MAX_CELLS)
        o = off.tolist()
        out.append([flat[o[i]:o[i + 1]].copy() for i in range(len(seeds))])
    return out


#: An empty seed measure (the kernel computes it) and an empty set of stop points.
_NO_MEASURE = np.zeros((0, 0))
_NO_POINTS = np.zeros((0, 2))


def _translation(path2: np.ndarray, line_tol: float, frame) -> Translation:
    """The Translation of a plane-frame path: its TLS line, length, residual, camera frame."""
    n = len(path2)
    # the means as np.mean takes them (the ufunc reductions, over the count), without
    # its wrapper's calls
    mu = np.add.reduce(path2, axis=0) / n
    if n >= 2:
        q = path2 - mu
        sxx, syy, sxy = float(q[:, 0] @ q[:, 0]), float(q[:, 1] @ q[:, 1]), float(q[:, 0] @ q[:, 1])
        phi = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)       # major axis of the scatter matrix
        d2 = np.array([np.cos(phi), np.sin(phi)])
        along = q @ d2
        perp = q @ np.array([-d2[1], d2[0]])
        length = float(np.maximum.reduce(along) - np.minimum.reduce(along))
        resid = math.sqrt(float(np.add.reduce(perp * perp)) / n)
    else:
        d2, length, resid = np.array([1.0, 0.0]), 0.0, 0.0
    is_line = bool(len(path2) >= 3 and resid <= line_tol)
    if frame is None:
        origin, axes = np.zeros(3), np.array([[1.0, 0, 0], [0, 1.0, 0]])
    else:
        origin, axes = np.asarray(frame[0], float), np.asarray(frame[1], float)
    d3 = d2 @ axes
    d3 = d3 / _vec_norm(d3)
    return Translation(path_m=origin + path2 @ axes, direction=d3, point_m=origin + mu @ axes,
                       length_m=length, residual_m=resid, is_line=is_line)


def focal_interest(points_2d, seed, *, step_m: float, radius_m: float | None = None,
                   tol_m: float | None = None, threshold: float = 0.75, n_directions: int = 72,
                   max_turn_deg: float = 10.0, max_steps: int = 400,
                   line_tol_m: float | None = None, stop_points=None,
                   stop_radius_m: float | None = None, frame=None) -> Translation:
    """Run the focal interest operator from ``seed`` over boundary points.

    Parameters
    ----------
    points_2d : array (N, 2)
        Boundary (edge) points in a plane frame, metres.
    seed : array (2,)
        Start of the focal point (snapped to the nearest boundary point).
    step_m : float
        Step of the focal point and shift of the symmetry test, metres.
    radius_m : float, optional
        Neighbourhood radius; default ``3 step_m``.
    tol_m : float, optional
        Match tolerance of a shifted point; default ``step_m / 3``.
    threshold : float
        The walk stops when the best direction's measure falls below it.
    n_directions : int
        Directions tried at the seed (over 360 deg).
    max_turn_deg : float
        Largest change of direction per step after the first.
    max_steps : int
        Largest number of steps in each direction.
    line_tol_m : float, optional
        Largest RMS line residual of a path accepted as a line (ℝ); default ``tol_m``.
    stop_points : array (S, 2), optional
        Points where the walk ends (e.g. the outline's corners, the FEP maxima).
    stop_radius_m : float, optional
        Distance from a stop point that ends the walk; default ``radius_m``.
    frame : (origin_m (3,), axes (2, 3)), optional
        Plane frame to map the result into the camera frame; default: the
        plane coordinates with z = 0.

    Returns
    -------
    Translation
        Path through the seed in both directions, its TLS line, length and residual.

    Notes
    -----
    The headings tried are multiples of ``360 / n_directions`` and
    ``max_turn_deg / 2`` degrees, so the measure of every patch point for every
    heading comes from one table (:func:`_match_grid`: the shifted-point test on a
    raster of cells of ``tol_m / 8``, the same cells for every size of face); the
    patch is the boundary points within ``radius_m``, thinned to one per square of
    side ``tol_m / 2`` (the measure is the share of them with a match; a denser
    patch repeats the same matches).  Both walks -- and, in
    :func:`face_translations`, the walks of every side of the face -- run in
    lockstep (:func:`perception.fio_kernels.face_walks`).  A walk ends within half a
    step of the other walk's path, so on a closed boundary the path goes round it
    once (the two meet half way).

    Raises
    ------
    ParameterError
        Bad points, seed or parameters.
    """
    pts = check_points_2d(points_2d, min_points=2)
    s = np.asarray(seed, dtype=np.float64).reshape(-1)
    if s.shape != (2,) or not np.isfinite(s).all():
        raise ParameterError(f"seed must be a finite 2-vector, got {seed!r}")
    for name, val in (("step_m", step_m), ("radius_m", radius_m), ("tol_m", tol_m),
                      ("line_tol_m", line_tol_m)):
        if val is not None and not (np.isfinite(val) and val > 0):
            raise ParameterError(f"{name} must be a positive number, got {val!r}")
    if not (0.0 < threshold <= 1.0):
        raise ParameterError(f"threshold must be in (0, 1], got {threshold!r}")
    if not (isinstance(n_directions, (int, np.integer)) and n_directions >= 8):
        raise ParameterError(f"n_directions must be an integer >= 8, got {n_directions!r}")
    radius = 3.0 * step_m if radius_m is None else float(radius_m)
    tol = step_m / 3.0 if tol_m is None else float(tol_m)
    line_tol = tol if line_tol_m is None else float(line_tol_m)
    if not (np.isfinite(max_turn_deg) and 0 <= max_turn_deg <= 90):
        raise ParameterError(f"max_turn_deg must be in [0, 90], got {max_turn_deg!r}")
    if not (isinstance(max_steps, (int, np.integer)) and max_steps >= 1):
        raise ParameterError(f"max_steps must be an integer >= 1, got {max_steps!r}")
    sr = radius if stop_radius_m is None else float(stop_radius_m)
    path2 = _run_seeds(pts, s[None, :], step_m=float(step_m), radius_m=radius, tol_m=tol,
                       threshold=threshold, n_directions=int(n_directions),
                       max_turn_deg=float(max_turn_deg), max_steps=int(max_steps),
                       stop_points=stop_points, stop_radius_m=sr)[0]
    return _translation(path2, line_tol, frame)


def boundary_points(points_m, outline: Outline, noise: SensorNoise = KINECT_V1_NOISE,
                    intrinsics: Intrinsics | None = None, distance_m: float | None = None):
    """The face's boundary points, plane frame: those within one pixel spacing plus two
    noise sigmas inside the outline polygon (or outside it).

    Returns
    -------
    boundary_2d : ndarray (B, 2)
    width_m : float
        Width of the boundary band, metres.
    noise : object with ``spacing_m``, ``spacing_max_m``, ``sigma_m``
    """
    from .fep import _Noise, boundary_band, to_plane
    p = np.asarray(points_m, dtype=np.float64)
    fin = np.isfinite(p @ np.ones(p.shape[1])) if p.ndim == 2 else np.zeros(0, bool)
    if not fin.all():
        p = p[fin]
    normal = _cross3(np.asarray(outline.axes[0], dtype=np.float64),
                     np.asarray(outline.axes[1], dtype=np.float64))
    p2 = to_plane(p, outline.origin_m, outline.axes)
    nz = _Noise(p2, normal, outline.origin_m, noise, intrinsics, distance_m,
                spacing_m=getattr(outline, "point_spacing_m", None))
    poly = outline.corners_2d if len(outline.corners_2d) >= 3 else outline.hull_2d
    width = nz.spacing_max_m + 2.0 * nz.sigma_m
    return np.compress(boundary_band(p2, poly, width), p2, axis=0), width, nz


def face_translations(points_m, plane: Plane, outline: Outline | None = None, *,
                      noise: SensorNoise = KINECT_V1_NOISE, intrinsics: Intrinsics | None = None,
                      distance_m: float | None = None, threshold: float = 0.7) -> tuple:
    """Translations (ℝ) of a face's sides found by the focal interest operator.

    The operator is seeded at each side's midpoint (the FEP minima; for a face
    without corners, at the FEP minima or at angle 0) and run over the face's
    boundary points; besides the symmetry measure's drop, a walk ends within
    one and a half steps of an outline corner (the FEP maxima), so that an
    obtuse corner, where the measure drops only slowly, does not carry it onto
    the next side.

    Parameters
    ----------
    points_m : array (N, 3)
        The face's points, camera frame.
    plane : Plane
    outline : Outline, optional
        Default :func:`perception.fep.outline_face` of the points.
    noise, intrinsics, distance_m
        As for :func:`perception.fep.outline_face`.
    threshold : float
        Stop threshold of the symmetry measure.

    Returns
    -------
    tuple of Translation
        One per seed, in side order; directions are unit vectors in the camera frame.
    """
    return faces_translations([(points_m, plane, outline, distance_m)], noise=noise,
                              intrinsics=intrinsics, threshold=threshold)[0]


def _seeding(points_m, outline: Outline, noise, intrinsics, distance_m):
    """The FIO run of one face (:func:`face_translations`): its boundary points, seeds,
    step, radius, tolerance and stops (a dict for :func:`_run_seeds_many`, with the
    line tolerance and the plane frame); None for fewer than 6 boundary points."""
    bnd, width, nz = boundary_points(points_m, outline, noise, intrinsics, distance_m)
    if len(bnd) < 6:
        return None
    tol = nz.spacing_max_m + nz.sigma_m
    step = width + tol
    line_tol = 1.5 * float(np.hypot(nz.sigma_m, nz.spacing_max_m / np.sqrt(12.0)))
    k = len(outline.corners_2d)
    if k >= 3:
        c = outline.corners_2d
        seeds = 0.5 * (c + _next(c))
    else:
        th = np.deg2rad(outline.fep.minima_deg) if len(outline.fep.minima_deg) else np.zeros(1)
        r = np.interp(np.rad2deg(th), outline.fep.theta_deg, outline.fep.radius_m, period=360.0)
        seeds = np.stack([r * np.cos(th), r * np.sin(th)], axis=1)
    stops = outline.corners_2d if k >= 3 else None
    return dict(pts=bnd, seeds=seeds, step_m=step, radius_m=1.5 * step, tol_m=tol,
                stop_points=stops, stop_radius_m=1.5 * step, line_tol=line_tol,
                frame=(outline.origin_m, outline.axes))


def faces_translations(faces, *, noise: SensorNoise = KINECT_V1_NOISE,
                       intrinsics: Intrinsics | None = None, threshold: float = 0.7,
                       errors: str = "raise") -> list:
    """:func:`face_translations` of several faces at once.

    Each face's boundary, seeds, match table and walks are its own (one kernel
    call per face): the translations are those of :func:`face_translations` face
    by face.

    Parameters
    ----------
    faces : sequence of (points_m, plane, outline, distance_m)
        The faces' points (camera frame, metres), planes, outlines and depths
        (``outline`` may be None: :func:`perception.fep.outline_face` of the points;
        ``distance_m`` may be None).
    noise, intrinsics, threshold
        As for :func:`face_translations`.
    errors : {"raise", "empty"}
        A :class:`~perception.errors.WreathError` of one face is raised, or
        gives that face no translations.

    Returns
    -------
    list of tuple of Translation
        Per face, as :func:`face_translations` returns them.
    """
    if errors not in ("raise", "empty"):
        raise ParameterError(f"errors must be 'raise' or 'empty', got {errors!r}")
    runs = []
    for points_m, plane, outline, distance_m in faces:
        try:
            if outline is None:
                from .fep import outline_face
                outline = outline_face(points_m, plane, noise=noise, intrinsics=intrinsics,
                                       distance_m=distance_m)
            runs.append(_seeding(points_m, outline, noise, intrinsics, distance_m))
        except WreathError:
            if errors == "raise":
                raise
            runs.append(None)
    live = [r for r in runs if r is not None]
    paths = iter(_run_seeds_many(live, threshold=threshold, n_directions=72, max_turn_deg=10.0,
                                 max_steps=400)) if live else iter(())
    return [() if r is None else tuple(_translation(p, r["line_tol"], r["frame"])
                                       for p in next(paths)) for r in runs]
