"""Planar reflective symmetry transform (PRST) of a face outline.

After Podolak, Shilane, Golovinskiy, Rusinkiewicz & Funkhouser (2006), "A
planar-reflective symmetry transform for 3D shapes", adapted to planar faces:
the symmetry of a 2-D shape ``S`` under the reflection ``M`` across a line
through its centroid is the overlap of the shape with its mirror image,

    PRST(axis) = |S ∩ M(S)| / |S ∪ M(S)|   (intersection over union, 1 = symmetric).

Faces are convex (their outline is the convex hull of their points), so a face
is star-shaped about its centroid and is described exactly by its radial
profile ``r(theta)`` (the Frieze Expansion Pattern of :mod:`perception.fep`).
The mirror across the axis at angle ``a`` has profile ``r(2a - theta)``, and in
polar coordinates

    IoU = ∫ min(r(θ), r(2a-θ))² dθ / ∫ max(r(θ), r(2a-θ))² dθ,

which scores every axis from one sampled profile (compiled loops in
:mod:`perception.fep_kernels`, numpy's order of additions).  The same
formula with ``r(θ + φ)`` scores a rotation by ``φ`` (the half-turn of a
parallelogram, the quarter-turn of a square).

Examples
--------
>>> import numpy as np
>>> from perception.prst import reflection_score, symmetry_axes
>>> square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
>>> round(reflection_score(square, 45.0), 6)
1.0
>>> symmetry_axes(square).round(1)
array([  0.,  45.,  90., 135.])
>>> rectangle = np.array([[0, 0], [2, 0], [2, 1], [0, 1]], float)
>>> symmetry_axes(rectangle).round(1)
array([ 0., 90.])
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from .errors import ParameterError

__all__ = ["check_points_2d", "convex_polygon", "polygon_centroid", "radial_profile", "reflection_score",
           "reflection_scores", "rotation_score", "symmetry_axes", "default_threshold"]

#: Angular samples of the radial profile used for scoring (0.25 deg).
_N_PROFILE = 1440


def _next(x: np.ndarray) -> np.ndarray:
    """``np.roll(x, -1, axis=0)``: element i + 1 (cyclically) at position i."""
    return np.concatenate((x[1:], x[:1]))


def _prev(x: np.ndarray) -> np.ndarray:
    """``np.roll(x, 1, axis=0)``: element i - 1 (cyclically) at position i."""
    return np.concatenate((x[-1:], x[:-1]))


def _row_norms(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=1)`` of an (N, 2) array (the same values, fewer calls)."""
    x, y = v[:, 0], v[:, 1]
    return np.sqrt(x * x + y * y)


def _vec_norm(v: np.ndarray) -> float:
    """``np.linalg.norm(v)`` of a 1-D array (the same value, fewer calls)."""
    return math.sqrt(float(v.dot(v)))


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross(a, b)`` of two 3-vectors: the same products and differences per component,
    without np.cross's broadcasting set-up."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


_TWO_PI = 2 * np.pi


def _mod_2pi(x: np.ndarray) -> np.ndarray:
    """``np.mod(x, 2 pi)`` bit for bit, for ``x`` in ``(-2 pi, 4 pi)`` without the
    remainder's per-element ``fmod`` (about ten times the time of an add).

    On that range the remainder is ``x + 2 pi`` below 0 (as ``np.mod`` adds the divisor
    to a negative ``fmod``), ``x - 2 pi`` from ``2 pi`` on (exact: ``fmod`` and the
    difference of numbers within a factor two of each other are both exact) and ``x``
    itself between; ``+ 0.0`` turns ``-0.0`` into ``np.mod``'s ``+0.0``.  Any value
    outside the range (or infinite) takes ``np.mod``.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.size and not (float(x.min()) > -_TWO_PI and float(x.max()) < 2 * _TWO_PI):
        return np.mod(x, _TWO_PI)
    out = np.where(x < 0.0, x + _TWO_PI, x)
    hi = x >= _TWO_PI
    if hi.any():
        out = np.where(hi, x - _TWO_PI, out)
    out += 0.0
    return out


def check_points_2d(points_2d, name: str = "points_2d", min_points: int = 3) -> np.ndarray:
    """Validate plane coordinates: an (N, 2) float64 array of its finite rows.

    Raises
    ------
    ParameterError
        If the shape is not (N, 2) or fewer than ``min_points`` rows are finite.

    Examples
    --------
    >>> check_points_2d([[0, 0], [1, 0], [0, 1], [float("nan"), 0]]).shape
    (3, 2)
    """
    p = np.asarray(points_2d, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ParameterError(f"{name} must be an (N, 2) array of plane coordinates, got shape {p.shape}")
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < min_points:
        raise ParameterError(f"{name} needs at least {min_points} finite points, got {len(p)}")
    return p


def convex_polygon(points_2d) -> np.ndarray:
    """Convex hull of 2-D points as a counter-clockwise polygon, shape (H, 2).

    Raises
    ------
    ParameterError
        If there are fewer than 3 points or they are collinear.
    """
    p = np.asarray(points_2d, dtype=np.float64)
    if not (p.ndim == 2 and p.shape[1] == 2 and len(p) >= 3 and np.isfinite(p).all()):
        p = check_points_2d(p)              # (the finite rows, or the error)
    if 3 <= len(p) <= 64 and _strictly_convex_ccw(np.ascontiguousarray(p)):
        return p.copy()             # already a convex CCW polygon (an outline's corners)
    try:
        hull = ConvexHull(p)
    except QhullError as err:
        raise ParameterError(f"points_2d are degenerate (collinear or coincident): "
                             f"{str(err).splitlines()[0] if str(err) else 'qhull failed'}") from None
    poly = p[hull.vertices]          # scipy returns 2-D hull vertices counter-clockwise
    if _signed_area(poly) < 0:
        poly = poly[::-1]
    return poly


def _strictly_convex_ccw(p: np.ndarray) -> bool:
    """The points, in order, turn left at every vertex and wind around once (one
    compiled loop, :func:`perception.fep_kernels.strictly_convex_ccw`)."""
    from .fep_kernels import strictly_convex_ccw
    return bool(strictly_convex_ccw(p))


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, _next(y)) - np.dot(_next(x), y))


def polygon_centroid(poly: np.ndarray) -> np.ndarray:
    """Area centroid of a simple polygon (H, 2)."""
    poly = np.asarray(poly, dtype=np.float64)
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = _next(x), _next(y)
    cross = x * y1 - x1 * y
    a = cross.sum() / 2.0
    if abs(a) < 1e-30:
        return poly.mean(axis=0)
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6.0 * a)


#: Read-only angle grids made by this package, by ``id``: (theta, cos, sin).  An entry
#: holds its theta, so no other array can take its id while it is registered.
_GRID_TRIG: dict = {}


def _register_grid(theta: np.ndarray) -> tuple:
    """Make ``theta`` (radians) read-only and register its cosines and sines for
    :func:`_cos_sin`; returns ``(cos, sin)`` (read-only)."""
    theta.flags.writeable = False
    cos, sin = np.cos(theta), np.sin(theta)
    for a in (cos, sin):
        a.flags.writeable = False
    if len(_GRID_TRIG) >= 64:                            # bounded: forget the oldest
        _GRID_TRIG.pop(next(iter(_GRID_TRIG)))
    _GRID_TRIG[id(theta)] = (theta, cos, sin)
    return cos, sin


def _cos_sin(theta: np.ndarray) -> tuple:
    """``(np.cos(theta), np.sin(theta))``: looked up for a registered read-only grid
    (the very array, so the same values), computed for any other array."""
    hit = _GRID_TRIG.get(id(theta))
    if hit is not None and hit[0] is theta and not theta.flags.writeable:
        return hit[1], hit[2]
    return np.cos(theta), np.sin(theta)


@lru_cache(maxsize=16)
def _ray_grid(n: int):
    """The profile grid ``theta_k = k 2 pi / n`` and its cosines and sines (read-only arrays,
    computed once per ``n``: the same values as computing them per call; registered for
    :func:`_cos_sin`)."""
    theta = np.arange(n) * (2 * np.pi / n)
    cos, sin = _register_grid(theta)
    return theta, cos, sin


def radial_profile(poly: np.ndarray, theta_rad: np.ndarray, centre=None) -> np.ndarray:
    """Distance from ``centre`` to the boundary of a convex polygon along each angle.

    Parameters
    ----------
    poly : ndarray (H, 2)
        Counter-clockwise convex polygon, metres.
    theta_rad : ndarray (M,)
        Ray angles, radians.
    centre : array (2,), optional
        Ray origin (inside the polygon); default the area centroid.

    Returns
    -------
    r : ndarray (M,)
        Metres.
    """
    from .fep_kernels import edge_lines, radial_by_edges, radial_inside
    poly = np.asarray(poly, dtype=np.float64)
    c = polygon_centroid(poly) if centre is None else np.asarray(centre, dtype=np.float64)
    a = np.ascontiguousarray(poly - c)
    # outward normal of a CCW edge is (ey, -ex); half-plane n.x <= n.a (> 0 when c is inside)
    n, off, kept = edge_lines(a)
    theta_rad = np.asarray(theta_rad, dtype=np.float64)
    if radial_inside(a, off, kept):
        # centre strictly inside: each ray leaves through the one edge whose vertex
        # angles bracket it (the vertex angles of a convex CCW polygon increase)
        ak = a.take(kept, axis=0)
        cos, sin = _cos_sin(theta_rad)
        r = radial_by_edges(np.arctan2(ak[:, 1], ak[:, 0]), n, off,
                            np.ascontiguousarray(theta_rad), np.ascontiguousarray(cos),
                            np.ascontiguousarray(sin))
        if len(r) or not len(theta_rad):
            return r
    d = np.stack(_cos_sin(theta_rad), axis=1)
    nd = d @ n.T                                            # (M, H)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(nd > 1e-12, off[None, :] / nd, np.inf)
    return t.min(axis=1)


def _profile(points_2d, n: int = _N_PROFILE, centre=None):
    """The grid, radial profile and convex polygon of points; ``centre``: the points' area
    centroid if the caller has it, used when the points are their own convex polygon (a
    convex CCW outline; otherwise, and by default, the polygon's is computed)."""
    poly = convex_polygon(points_2d)
    theta = _ray_grid(n)[0]
    own = centre is not None and poly.shape == np.shape(points_2d) and \
        bool((poly == points_2d).all())
    return theta, radial_profile(poly, theta, centre if own else None), poly


def reflection_scores(points_2d, axes_deg) -> np.ndarray:
    """PRST scores of several axes through the centroid (vectorised :func:`reflection_score`).

    Parameters
    ----------
    points_2d : array (N, 2)
        Face points or outline polygon in the plane frame; their convex hull is scored.
    axes_deg : array (A,)
        Axis directions, degrees (any range; axes are lines, so a and a + 180 agree).

    Returns
    -------
    scores : ndarray (A,)
        Intersection over union of the face and its mirror image, in [0, 1].
    """
    theta, r, _ = _profile(points_2d)
    axes = np.atleast_1d(np.asarray(axes_deg, dtype=np.float64))
    if not np.isfinite(axes).all():
        raise ParameterError(f"axes_deg must be finite, got {axes_deg!r}")
    return _reflection_scores_profile(theta, r, axes)


def _reflection_scores_profile(theta: np.ndarray, r: np.ndarray, axes_deg: np.ndarray) -> np.ndarray:
    """Scores of axes for a sampled profile r(theta) (theta = k 2 pi / M).

    An axis whose mirror maps the grid onto itself (``2 a M / 360`` an integer) is
    scored by index (sample ``i`` against sample ``(2 a M / 360 - i) mod M``), any
    other by linear interpolation of the mirrored profile; one compiled loop
    (:func:`perception.fep_kernels.reflection_scores`) over the axes.
    """
    from .fep_kernels import reflection_scores
    return reflection_scores(np.ascontiguousarray(theta, dtype=np.float64),
                             np.ascontiguousarray(r, dtype=np.float64),
                             np.ascontiguousarray(axes_deg, dtype=np.float64))


def reflection_score(points_2d, axis_deg: float) -> float:
    """PRST score of the reflection across the line through the centroid at ``axis_deg``.

    Parameters
    ----------
    points_2d : array (N, 2)
        Face points (or outline polygon) in the plane frame, metres.
    axis_deg : float
        Direction of the mirror line, degrees from the plane frame's u axis.

    Returns
    -------
    score : float
        Intersection over union of the shape and its mirror image: 1 for a perfect
        symmetry, lower the more the mirror image misses the shape.

    Raises
    ------
    ParameterError
        For fewer than 3 points, collinear points or a non-finite angle.
    """
    return float(reflection_scores(points_2d, [axis_deg])[0])


def rotation_score(points_2d, angle_deg: float) -> float:
    """Overlap (IoU) of the shape with itself rotated by ``angle_deg`` about its centroid.

    ``rotation_score(p, 180)`` is the half-turn symmetry of a parallelogram,
    ``rotation_score(p, 90)`` the quarter-turn of a square.
    """
    theta, r, _ = _profile(points_2d)
    if not np.isfinite(angle_deg):
        raise ParameterError(f"angle_deg must be finite, got {angle_deg!r}")
    return float(_rotation_scores_profile(theta, r, [angle_deg])[0])


def _rotation_scores_profile(theta: np.ndarray, r: np.ndarray, angles_deg) -> np.ndarray:
    """:func:`rotation_score` of a sampled profile r(theta) for several angles (the turned
    profile interpolated, one compiled loop): array (A,) in [0, 1]."""
    from .fep_kernels import rotation_scores
    return rotation_scores(np.ascontiguousarray(theta, dtype=np.float64),
                           np.ascontiguousarray(r, dtype=np.float64),
                           np.atleast_1d(np.asarray(angles_deg, dtype=np.float64)))


def default_threshold(points_2d, boundary_sigma_m: float = 0.0) -> float:
    """Acceptance threshold of a PRST score given the boundary uncertainty.

    A true symmetry of a shape whose boundary is known to ``boundary_sigma_m``
    loses about ``sigma * perimeter / area`` of its overlap with its mirror
    image; the threshold allows three times that, and never less than 0.02
    (the precision of the 0.25-degree profile for near-degenerate shapes) or
    more than 0.15.

    Returns
    -------
    threshold : float
        Scores above it are accepted as symmetries.
    """
    return _threshold_polygon(convex_polygon(points_2d), boundary_sigma_m)


def _threshold_polygon(poly: np.ndarray, boundary_sigma_m: float) -> float:
    """:func:`default_threshold` of a convex CCW polygon."""
    area = abs(_signed_area(poly))
    perim = float(_row_norms(_next(poly) - poly).sum())
    sigma = max(float(boundary_sigma_m), 0.0)
    tol = 3.0 * sigma * perim / max(area, 1e-300)
    return 1.0 - float(np.clip(tol, 0.02, 0.15))


def symmetry_axes(points_2d, candidate_axes=None, threshold: float | None = None, *,
                  boundary_sigma_m: float = 0.0, step_deg: float = 0.5,
                  return_scores: bool = False):
    """Reflection axes through the centroid that are symmetries of the shape.

    Parameters
    ----------
    points_2d : array (N, 2)
        Face points or outline polygon, plane frame, metres.
    candidate_axes : array, optional
        Axis directions to test (degrees).  Default: scan [0, 180) every
        ``step_deg`` and keep the local maxima of the score (refined by a
        parabola through the neighbours).
    threshold : float, optional
        Minimum score of an accepted axis; default :func:`default_threshold`
        from ``boundary_sigma_m``.
    boundary_sigma_m : float
        Standard uncertainty of the outline's boundary, metres (sets the default threshold).
    step_deg : float
        Scan step, degrees.
    return_scores : bool
        Also return the scores of the accepted axes.

    Returns
    -------
    axes_deg : ndarray
        Accepted axis directions in [0, 180), sorted.  A circle (score about 1
        everywhere) returns the scan's local maxima, which are arbitrary; test
        :func:`reflection_scores` over all axes for that case.
    scores : ndarray
        Only with ``return_scores``.
    """
    if not (np.isfinite(step_deg) and 0 < step_deg <= 10):
        raise ParameterError(f"step_deg must be in (0, 10], got {step_deg!r}")
    thr = default_threshold(points_2d, boundary_sigma_m) if threshold is None else float(threshold)
    if not (0.0 <= thr <= 1.0):
        raise ParameterError(f"threshold must be in [0, 1], got {threshold!r}")
    if candidate_axes is not None:
        axes = np.mod(np.atleast_1d(np.asarray(candidate_axes, dtype=np.float64)), 180.0)
        s = reflection_scores(points_2d, axes)
        keep = s >= thr
        order = np.argsort(axes[keep])
        out_a, out_s = axes[keep][order], s[keep][order]
    else:
        theta, r, _ = _profile(points_2d)
        out_a, out_s = _axes_profile(theta, r, thr, step_deg)
    return (out_a, out_s) if return_scores else out_a


def _axes_profile(theta: np.ndarray, r: np.ndarray, thr: float, step_deg: float = 0.5):
    """Scan of :func:`symmetry_axes` (no candidates) on a sampled profile: axes, scores."""
    return _axes_scan(theta, r, thr, step_deg)[:2]


#: Coarse-scan margin below the threshold: a coarse local maximum this far below it may
#: still be a symmetry at full resolution (the 1-degree profile scores differ by < 0.01).
_COARSE_MARGIN = 0.03


def _axes_scan(theta: np.ndarray, r: np.ndarray, thr: float, step_deg: float = 0.5):
    """Accepted axes and their scores, and the lowest and highest score on the 1-degree grid.

    The local maxima of the score over ``step_deg`` steps at or above ``thr``,
    refined by a parabola through their neighbours.  For the default 0.5-degree
    step and a profile of a multiple of 4 samples the scan runs coarse to fine:
    every 1-degree axis is scored on every 4th profile sample, and only the
    axes within 1.5 degrees of the coarse local maxima (down to ``thr`` less
    :data:`_COARSE_MARGIN`) and of the maximum, and the 1-degree axes next to
    the coarse minimum, are scored on the full profile -- a quarter of the work of the full scan, with
    the same result wherever the coarse and full scores differ by less than
    the margin.  The coarse-to-fine scan is one compiled loop
    (:func:`perception.fep_kernels.axes_scan`).

    Returns
    -------
    axes_deg, scores : ndarray
    min_1deg, max_1deg : float
    """
    m = len(r)
    if step_deg != 0.5 or m % 4 or m < 360:
        axes = np.arange(0.0, 180.0, step_deg)
        sfull = _reflection_scores_profile(theta, r, axes)
        grid1 = np.abs(np.mod(axes, 1.0)) < 1e-9
        out_a, out_s = _peaks(axes, sfull, np.ones(len(axes), bool), thr, step_deg)
        return out_a, out_s, float(sfull[grid1].min()), float(sfull[grid1].max())
    from .fep_kernels import axes_scan
    a, s, lo, hi = axes_scan(np.ascontiguousarray(theta, dtype=np.float64),
                             np.ascontiguousarray(r, dtype=np.float64), float(thr), _COARSE_MARGIN)
    return a, s, float(lo), float(hi)


def _peaks(axes: np.ndarray, s: np.ndarray, known: np.ndarray, thr: float, step_deg: float):
    """Circular local maxima of scores ``s`` (where they and both neighbours are ``known``)
    at or above ``thr``, refined by a parabola: axes (sorted) and scores."""
    prev, nxt = _prev(s), _next(s)
    ok = known & _prev(known) & _next(known)
    with np.errstate(invalid="ignore"):
        peak = ok & (s >= prev) & (s > nxt) & (s >= thr)
    idx = np.nonzero(peak)[0]
    denom = prev[idx] - 2 * s[idx] + nxt[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(denom < 0, 0.5 * (prev[idx] - nxt[idx]) / denom, 0.0)
    # (NaN -> 0, as np.nan_to_num; an infinite shift is clipped as its huge stand-in)
    shift = np.clip(np.where(np.isnan(shift), 0.0, shift), -0.5, 0.5)
    out_a = np.mod(axes[idx] + shift * step_deg, 180.0)
    out_s = s[idx]
    out_a = np.where(out_a >= 180.0 - 1e-9, 0.0, out_a)
    order = np.argsort(out_a)
    out_a, out_s = out_a[order], out_s[order]
    out_a = np.where(np.abs(out_a) < 1e-9, 0.0, out_a)
    return out_a, out_s
