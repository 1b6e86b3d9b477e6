"""Face outlines: plane frame, convex hull, Frieze Expansion Pattern, sides and corners.

A planar face's points are projected onto their plane (plane frame: origin at
the outline's area centroid, orthonormal in-plane axes ``u``, ``v`` with
``u x v`` the plane normal, towards the camera, so counter-clockwise is
counter-clockwise as the camera sees it).  Their 2-D convex hull is unrolled
around the centroid into the **Frieze Expansion Pattern** (FEP, after Lee &
Liu): the distance ``r(theta)`` from the centroid to the hull boundary against
the angle.  Its local minima are the side midpoints (the Z2 reflection axes of
a regular polygon pass through them), its maxima the corners.

Corners are found where the FEP's boundary turns: the boundary point
``b(theta) = r(theta) (cos theta, sin theta)`` changes direction by the corner's
exterior angle (90 deg for a rectangle) within a few samples, while along a
side or around a circle it turns slowly.  This "turning" of the FEP is
scale-free, so a long thin rectangle keeps its four corners although its
``r(theta)`` barely dips at the short sides; a nearly constant FEP (a circle)
has no corner at all.

Each side is then refitted to the face's **boundary band**: the points within
a band of width ``w`` (a few pixel spacings plus three noise widths) inside the
side.  For points that fill the face uniformly up to its edge, the band's mean
lies ``w/2`` inside the edge whatever the noise, so the edge is the
total-least-squares line of the band moved out by ``w/2`` (iterated until the
band is stable).  Consecutive side lines intersect in the corners, which give
side lengths and interior angles.  Each side's straightness residual is the RMS
distance of its outermost point per bin (bins of two pixel spacings) from
their own line.

Uncertainties follow the sensor model (:mod:`perception.sensor`): an in-plane
point sigma ``sigma_p = sqrt((sigma_L z/f)^2 + (sigma_z sin(theta))^2)``
(lateral noise in pixels times the pixel footprint, plus the axial noise's
in-plane part at incidence ``theta``); the band mean of ``n`` points has a
standard error ``sqrt((w^2/12 + sigma_p^2) / n)``, to which the pixel
quantisation of the boundary, ``spacing/sqrt(12)``, is added; the line's
direction error is ``sqrt(12 (w^2/12 + sigma_p^2) / n) / length``.

Examples
--------
>>> import numpy as np
>>> from perception.features import Plane
>>> from perception.fep import outline_face
>>> g = np.mgrid[-0.05:0.05:0.002, -0.03:0.03:0.002].reshape(2, -1).T
>>> pts = np.c_[g, np.full(len(g), 1.0)]
>>> plane = Plane(np.array([0, 0, -1.0]), 1.0, pts.mean(0), len(pts), 0.0)
>>> o = outline_face(pts, plane)
>>> len(o.corners_2d), np.round(np.sort(o.side_lengths_m), 2).tolist()
(4, [0.06, 0.06, 0.1, 0.1])
>>> np.round(o.angles_deg, 1).tolist()
[90.0, 90.0, 90.0, 90.0]
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from .camera import Intrinsics
from .errors import ParameterError
from .features import FEP, Outline, Plane
from .prst import (_axes_scan, _cos_sin, _cross3, _next, _prev, _profile, _reflection_scores_profile,
                   _register_grid, _rotation_scores_profile, _row_norms, _threshold_polygon,
                   _vec_norm, convex_polygon, polygon_centroid, radial_profile)
from .sensor import KINECT_V1_NOISE, SensorNoise, _sigma_lateral_px_scalar, _sigma_z_scalar

__all__ = ["outline_face", "frieze_expansion", "plane_frame", "to_plane", "boundary_band",
           "MIN_CORNER_DEG"]

#: Minimum exterior angle (turning) of an FEP corner, degrees.
MIN_CORNER_DEG = 30.0


# ----------------------------------------------------------------------------- plane frame
def plane_frame(normal) -> np.ndarray:
    """Orthonormal in-plane axes ``u, v`` (rows of a (2, 3) array) with ``u x v = normal``.

    ``u`` is the camera x axis projected into the plane (the camera y axis when
    the plane is nearly perpendicular to x).
    """
    n = np.asarray(normal, dtype=np.float64)
    nn = _vec_norm(n)
    if not np.isfinite(nn) or nn < 1e-12:
        raise ParameterError(f"plane normal must be a finite non-zero 3-vector, got {normal!r}")
    n = n / nn
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = ref - (ref @ n) * n
    u /= _vec_norm(u)
    v = _cross3(n, u)
    return np.stack([u, v])


def to_plane(points_m, origin_m, axes) -> np.ndarray:
    """Plane-frame coordinates (N, 2) of camera-frame points (orthogonal projection)."""
    ax = np.asarray(axes, dtype=np.float64)
    return np.asarray(points_m, dtype=np.float64) @ np.ascontiguousarray(ax.T) \
        - np.asarray(origin_m, dtype=np.float64) @ ax.T


def _median(x: np.ndarray) -> float:
    """``np.median`` of a NaN-free 1-D array (by partition; the same value)."""
    n = len(x)
    h = n // 2
    if n % 2:
        return float(np.partition(x, h)[h])
    part = np.partition(x, [h - 1, h])
    return float((part[h - 1] + part[h]) / 2.0)


def _mean(x: np.ndarray) -> float:
    """``float(x.mean())`` of a 1-D float64 array: the same (pairwise) sum over the
    count, without ``np.mean``'s Python-level set-up.

    Not a general ``np.mean``: an empty array raises ZeroDivisionError (np.mean
    warns and gives NaN), and a float32 array's float32 sum is divided here in
    float64, by np.mean in float32.  Every caller passes float64 with at least 3
    elements: the FEP profile (>= 36 samples), a face's plane distances (>= 3
    points), a side's outermost points (>= 3), the disc test's (>= 12).
    """
    return float(np.add.reduce(x)) / len(x)


def _mean_rows(p: np.ndarray) -> np.ndarray:
    """Mean of the rows of an (N, 3) array (one matrix-vector product)."""
    return np.ones(len(p)) @ p / len(p)


# ----------------------------------------------------------------------------- FEP
def _gaussian_wrap(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing of a periodic signal, in samples: the same kernel as
    ``scipy.ndimage.gaussian_filter1d(x, sigma, mode="wrap")`` (truncated at 4 sigma),
    without importing scipy.ndimage (about 0.25 s)."""
    radius, w = _gaussian_kernel(float(sigma))
    m = len(x)
    xp = np.concatenate([x[-radius:] if radius else x[:0], x, x[:radius]]) if radius <= m else \
        np.take(x, np.arange(-radius, m + radius), mode="wrap")
    return np.convolve(xp, w[::-1], mode="valid")


@lru_cache(maxsize=16)
def _gaussian_kernel(sigma: float) -> tuple:
    """The radius (samples) and the normalised weights (read-only) of :func:`_gaussian_wrap`'s
    kernel, computed once per ``sigma`` (the same values as per call)."""
    radius = int(4.0 * sigma + 0.5)
    k = np.arange(-radius, radius + 1, dtype=np.float64)
    w = np.exp(-0.5 / (sigma * sigma) * k * k)
    w /= w.sum()
    w.flags.writeable = False
    return radius, w


def _find_peaks_prom(x: np.ndarray, prominence: float, window=None):
    """Peaks of ``x`` at least ``prominence`` prominent: indices and prominences.

    The same as ``scipy.signal.find_peaks(x, prominence=prominence)`` (plateaus
    give their middle sample; a peak's prominence is its height above the higher
    of the lowest points on each side before a higher sample or the end), without
    importing scipy.signal (about 0.7 s, most of fep's import time).  ``window``
    ``(lo, hi)``: only the peaks at indices ``lo <= i < hi`` (each peak's prominence
    does not depend on the others).  NaN and infinite samples as in scipy: a NaN is
    never a peak nor next to one and is a wall for the bases (a side's search
    stops at it as at a higher sample); +inf plateaus are peaks of infinite
    prominence.  outline_face's profiles are finite.
    """
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if n < 3:
        return np.zeros(0, np.int64), np.zeros(0)
    a, b = x[:-1], x[1:]
    # plateau-aware local maxima as in scipy's _local_maxima_1d (comparisons, not
    # differences: inf - inf is NaN where inf == inf)
    up = np.nonzero(a < b)[0]            # x[i] < x[i+1]
    nz = np.nonzero(a != b)[0]           # positions where value changes
    # for each rise at i (x[i] < x[i+1]), the plateau starting at i+1 ends at the next change
    j = np.searchsorted(nz, up + 1)      # next change index >= i+1
    ok = j < len(nz)
    up, j = up[ok], j[ok]
    nxt = nz[j]                          # x[nxt] != x[nxt+1], plateau i+1..nxt
    fall = b[nxt] < a[nxt]
    left, right = up[fall] + 1, nxt[fall]
    peaks = (left + right) // 2
    if window is not None:
        peaks = peaks[(peaks >= window[0]) & (peaks < window[1])]
    if not len(peaks):
        return peaks.astype(np.int64), np.zeros(0)
    prom = np.empty(len(peaks))
    for k, p in enumerate(peaks):
        v = x[p]
        hl = np.nonzero(~(x[:p] <= v))[0]      # higher or NaN: the side's wall
        lo = hl[-1] + 1 if len(hl) else 0
        hr = np.nonzero(~(x[p + 1:] <= v))[0]
        hi = p + 1 + hr[0] if len(hr) else n
        prom[k] = v - max(x[lo:p + 1].min(), x[p:hi].min())
    keep = prom >= prominence
    return peaks[keep].astype(np.int64), prom[keep]


def _circular_peaks(x: np.ndarray, prominence: float):
    """Peaks of a periodic signal: indices in [0, len) and their prominences."""
    m = len(x)
    xp = np.concatenate([x, x, x])
    idx, prom = _find_peaks_prom(xp, prominence, (m, 2 * m))
    return idx - m, prom


def _turning(theta: np.ndarray, r: np.ndarray, seg: np.ndarray | None = None) -> np.ndarray:
    """Turning of the boundary b(theta) at each sample, radians (sums to 2 pi);
    ``seg`` the boundary's segments ``b(theta_{i+1}) - b(theta_i)`` when known."""
    if seg is None:
        b = np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)
        seg = _next(b) - b
    phi = np.arctan2(seg[:, 1], seg[:, 0])
    t = np.angle(np.exp(1j * (phi - _prev(phi))))
    return t


def frieze_expansion(hull_2d, n_angles: int = 720, *, smooth_deg: float = 1.0,
                     prominence_m: float | None = None, centre=None) -> FEP:
    """Frieze Expansion Pattern of a convex outline: r(theta) around its centroid.

    Parameters
    ----------
    hull_2d : array (H, 2)
        Outline (or any points: their convex hull is used), plane frame, metres.
    n_angles : int
        Number of angular samples over 360 deg.
    smooth_deg : float
        Gaussian smoothing of r(theta) before the extrema are picked, degrees.
    prominence_m : float, optional
        Minimum prominence of an extremum of an outline without corners, metres;
        default 1 % of the mean radius.
    centre : array (2,), optional
        Centre of the expansion; default the hull's area centroid.

    Returns
    -------
    FEP
        ``radius_m`` is the unsmoothed distance to the hull.  With three or more
        corners (exterior angle of at least :data:`MIN_CORNER_DEG` within 2 % of
        the perimeter) ``maxima_deg`` are the corners and ``minima_deg`` the
        smallest r between consecutive corners (one per side: the foot of the
        perpendicular from the centroid, the midpoint of a regular polygon's
        side); otherwise they are the extrema of the smoothed r(theta) more
        prominent than ``prominence_m``.  ``polygonality`` is the share of the
        boundary's turning that happens at corners, ``radius_rel_std``
        std(r)/mean(r).

    Examples
    --------
    >>> fep = frieze_expansion(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float))
    >>> fep.maxima_deg.tolist(), fep.minima_deg.tolist()
    ([45.0, 135.0, 225.0, 315.0], [0.0, 90.0, 180.0, 270.0])
    """
    if not (isinstance(n_angles, (int, np.integer)) and 36 <= n_angles <= 100000):
        raise ParameterError(f"n_angles must be an integer in [36, 100000], got {n_angles!r}")
    if not (np.isfinite(smooth_deg) and smooth_deg >= 0):
        raise ParameterError(f"smooth_deg must be >= 0, got {smooth_deg!r}")
    poly = convex_polygon(hull_2d)
    c = polygon_centroid(poly) if centre is None else np.asarray(centre, dtype=np.float64)
    step = 360.0 / n_angles
    theta_deg = np.arange(n_angles) * step
    theta = np.deg2rad(theta_deg)
    r = radial_profile(poly, theta, c)
    r_mean = _mean(r)
    rs = _gaussian_wrap(r, smooth_deg / step) if smooth_deg > 0 else r
    prom = 0.01 * r_mean if prominence_m is None else float(prominence_m)
    perim = float(_row_norms(_next(poly) - poly).sum())
    corners, strength, turning = _corner_peaks(theta, r, window_m=0.02 * perim)
    strong = strength >= np.deg2rad(MIN_CORNER_DEG)
    imin, imax = _extrema(r, rs, corners[strong], prom)
    total = float(turning.sum())
    polygonality = float(strength[strong].sum() / total) if total > 0 else 0.0
    return FEP(theta_deg=theta_deg, radius_m=r, minima_deg=theta_deg[np.sort(imin)],
               maxima_deg=theta_deg[np.sort(imax)], radius_rel_std=float(r.std() / r_mean),
               polygonality=min(polygonality, 1.0))


def _extrema(r: np.ndarray, rs: np.ndarray, corner_idx: np.ndarray, prominence: float):
    """FEP extrema: with 3 or more corners, the maxima are the corners (the largest r
    within a few samples of each) and the minima the smallest r between consecutive
    corners (one per side); otherwise the prominent extrema of the smoothed r."""
    ci = np.sort(np.asarray(corner_idx, dtype=np.int64))
    if len(ci) < 3:
        imax, _ = _circular_peaks(rs, prominence)
        imin, _ = _circular_peaks(-rs, prominence)
        return np.sort(imin), np.sort(imax)
    from .fep_kernels import corner_extrema
    return corner_extrema(np.ascontiguousarray(r, dtype=np.float64),
                          np.ascontiguousarray(rs, dtype=np.float64), ci)


def _corner_peaks(theta: np.ndarray, r: np.ndarray, window_m: float):
    """Candidate corners of the FEP boundary.

    The turning of the boundary ``b(theta)`` is summed over arc-length windows
    of half-width ``window_m``; the window sums' local maxima, thinned so that
    no two lie within one window of each other, are the candidates.  The windows and
    the thinning are one compiled loop (:func:`perception.fep_kernels.corner_windows`);
    the turning (numpy's ``arctan2``) is computed before it.

    Returns
    -------
    idx : ndarray of int
        Sample index of each candidate (turning-weighted centre of its window).
    strength : ndarray
        Turning within the window, radians (the corner's exterior angle).
    turning : ndarray (M,)
        Turning at each sample, radians.
    """
    from .fep_kernels import corner_windows
    cos, sin = _cos_sin(theta)           # looked up for outline_face's grid
    b = np.stack([r * cos, r * sin], axis=1)
    d = _next(b) - b                     # the boundary's segments: turning and arc length
    t = _turning(theta, r, d)
    idx, strength = corner_windows(_row_norms(d), t, float(window_m))
    return idx, strength, t


@lru_cache(maxsize=16)
def _fep_grid(n_angles: int):
    """:func:`outline_face`'s FEP angles: degrees, radians, their cosines and sines
    (read-only, computed once per ``n_angles``: the same values as per call)."""
    theta_deg = np.arange(n_angles) * (360.0 / n_angles)
    theta = np.deg2rad(theta_deg)
    theta_deg.flags.writeable = False
    cos, sin = _register_grid(theta)     # radial_profile and _corner_peaks look them up
    return theta_deg, theta, cos, sin


# ----------------------------------------------------------------------------- side fits
def _corners_of(fits) -> np.ndarray:
    """Corner i: the intersection of side lines i-1 and i (their midpoint if parallel)."""
    from .fep_kernels import corners_of
    return corners_of(np.array([f["point"] for f in fits], dtype=np.float64),
                      np.array([f["dir"] for f in fits], dtype=np.float64))


def _interior_angles(fits) -> np.ndarray:
    """Interior angles (degrees) of the polygon of the side lines: 180 less the turn from
    each side's direction to the next's (numpy's arctan2 of their cross and dot products)."""
    from .fep_kernels import turn_parts
    cross, dot = turn_parts(np.array([f["dir"] for f in fits], dtype=np.float64))
    return 180.0 - np.rad2deg(np.arctan2(cross, dot))


def _near_hull(corners: np.ndarray, hull: np.ndarray, tol_m: float) -> bool:
    """Every corner lies within ``tol_m`` outside the hull (a refit gone astray does not)."""
    from .fep_kernels import near_hull
    return bool(near_hull(np.ascontiguousarray(corners, dtype=np.float64),
                          np.ascontiguousarray(hull, dtype=np.float64), float(tol_m)))


def _valid_polygon(angles: np.ndarray) -> bool:
    k = len(angles)
    return bool(np.all((angles > 5.0) & (angles < 175.0))
                and abs(angles.sum() - 180.0 * (k - 2)) < 1.0)


def _edge_distances(poly: np.ndarray) -> np.ndarray:
    """Distances from the origin to the edge lines of a convex CCW polygon around it."""
    e = _next(poly) - poly
    nrm = np.stack([e[:, 1], -e[:, 0]], axis=1)
    ln = _row_norms(nrm)
    ok = ln > 1e-15
    return np.einsum("ij,ij->i", nrm[ok] / ln[ok, None], poly[ok])


def _hull_candidates_polygon(hull: np.ndarray):
    """The convex polygon of a hull's extreme vertices along u, v and the diagonals (CCW),
    inside the hull; None when it degenerates."""
    ext = _octagon_indices(hull)
    return hull[ext] if len(ext) >= 3 else None


def _octagon_indices(p2: np.ndarray) -> np.ndarray:
    """Indices of the extreme points along u, v and the two diagonals, in CCW order,
    consecutive repeats removed (a compiled pass, :func:`perception.fep_kernels.octagon_indices`)."""
    from .fep_kernels import octagon_indices
    return octagon_indices(np.ascontiguousarray(p2, dtype=np.float64))


def _outer_points(p2: np.ndarray, hull: np.ndarray, nz: "_Noise", inner=None,
                  inner_excess=None) -> np.ndarray:
    """The outermost face point per angular bin around the centroid (the boundary).

    Only the points within a band width ``w`` of the hull count (``boundary_band``).
    The points that certainly lie deeper are dropped first, so the band test
    against all hull edges runs on the points near the boundary only: with
    ``inner``, a convex polygon inside the hull (e.g. of points on the hull's
    boundary, such as the FEP corners), the points deeper than ``w`` inside it
    (less 1 nm for rounding) -- a point farther than ``w`` from the boundary of
    a polygon inside the hull is farther than ``w`` from the hull's boundary;
    otherwise those inside the polygon of the hull's extreme vertices in 8
    directions scaled about the centroid by ``1 - w / h`` (``h`` the centroid's
    smallest distance to a hull edge line), which lies a band width inside every
    hull edge. ``inner_excess``: the points' :func:`_edge_excess` over ``inner``,
    if the caller has it.
    """
    from .fep_kernels import band_of_inner, edge_lines, outer_bins
    q = np.ascontiguousarray(p2, dtype=np.float64)
    w = nz.band_m
    if inner is not None and len(inner) >= 3 and len(q) > 256:
        # the hull reaches at most g beyond each edge line of the inner polygon, so a
        # point at depth d inside that polygon (or outside it: d <= 0) lies at most
        # d + g inside the hull: with d + g <= w it is in the band for sure; only the
        # points between (depth w - g .. w) are tested against every hull edge
        s_in = _edge_excess(q, inner) if inner_excess is None else inner_excess
        g = float(max(_edge_excess(hull, inner).max(), 0.0))
        nrm, off, _ = edge_lines(np.ascontiguousarray(hull, dtype=np.float64))
        band = band_of_inner(q, np.ascontiguousarray(s_in, dtype=np.float64), nrm, off, w, g)
    else:
        h_min = _edge_distances(hull).min() if len(hull) >= 3 else 0.0
        lam = 1.0 - w / h_min if h_min > 0 else 0.0
        if lam > 0.2 and len(q) > 256:
            oct8 = _hull_candidates_polygon(hull)
            if oct8 is not None:
                q = np.compress(boundary_band(q, lam * oct8, 0.0), q, axis=0)
        band = boundary_band(q, hull, w)
    q = np.compress(band, q, axis=0)
    ang = np.arctan2(q[:, 1], q[:, 0])       # (numpy's arctan2, outside the kernel)
    rad = np.hypot(q[:, 0], q[:, 1])
    return q.take(outer_bins(ang, rad, float(nz.spacing_max_m)), axis=0)


def _disc_fits_better(p2, hull, corners, nz, inner=None, inner_excess=None) -> bool:
    """Model choice: does a circle explain the face boundary better than the polygon?

    The outermost points' signed distances to the polygon (RMS about their mean)
    against their distances to the algebraic (Kasa) circle fit, solved by its 3 x 3
    normal equations (:func:`perception.fep_kernels.disc_residuals`).
    (``inner``: a convex polygon inside the hull, and ``inner_excess`` the points'
    :func:`_edge_excess` over it if known, for :func:`_outer_points`.)"""
    from .fep_kernels import disc_residuals
    q = _outer_points(p2, hull, nz, inner, inner_excess)
    if len(q) < 12:
        return False
    rp, rc = disc_residuals(q, np.ascontiguousarray(corners, dtype=np.float64))
    return rc <= 1.25 * rp


def boundary_band(points_2d: np.ndarray, polygon: np.ndarray, width_m: float) -> np.ndarray:
    """Mask of the points within ``width_m`` inside the boundary of a convex polygon."""
    return _edge_excess(points_2d, polygon) >= -float(width_m)


def _edge_excess(points_2d: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Largest outward signed distance of each point over the edge lines of a convex CCW
    polygon, metres (minus the distance to the boundary inside it); ``-inf`` for a
    polygon without edges of non-zero length.  One compiled loop over the points and
    edges (:func:`perception.fep_kernels.edge_excess`)."""
    from .fep_kernels import edge_excess, edge_lines
    nrm, off, _ = edge_lines(np.ascontiguousarray(polygon, dtype=np.float64))
    return edge_excess(np.ascontiguousarray(points_2d, dtype=np.float64), nrm, off)


#: Number of points whose nearest-neighbour distances give the point spacing.
_SPACING_QUERIES = 2000

#: :func:`point_spacing` first searches this share of its bound (the median of the array
#: neighbours' distances), which holds the median nearest neighbour of most faces.
_SPACING_FIRST = 0.6


def point_spacing(p2: np.ndarray, hint_m: float | None = None) -> float:
    """Median nearest-neighbour distance of plane points, metres.

    The nearest neighbours (among all points) of an evenly strided sample of
    :data:`_SPACING_QUERIES` points (all points when there are fewer).

    Exact duplicates count as neighbours at distance 0, except where more than half of
    the samples have one (a median of 0): then the spacing is that of the distinct
    points (a cloud with every point twice), ``1e-9`` if all points are one.

    Raises
    ------
    ParameterError
        If a coordinate is NaN or infinite.

    Notes
    -----
    Only the median is needed, so the search is bounded: each sample point's
    distance to the points just before and after it in the array is an upper
    bound of its nearest-neighbour distance, and at least half of the samples
    have a bound no larger than the median bound ``b``.  A search limited to
    ``b`` returns every distance up to ``b`` exactly, so the middle order
    statistics, which lie below ``b``, are the same as with an unbounded
    search.  The search first goes to ``0.6 b`` only (:data:`_SPACING_FIRST`; on
    a tilted face or a noisy one the array neighbours are often two or three
    spacings away): if more than half of the samples have a neighbour within it,
    those distances are exact and the rest larger, so the median is the same;
    otherwise the search to ``b`` follows.  The bounded search runs on a grid of cells of side about ``b``
    (:func:`_nn_grid`, the same distance arithmetic as the k-d tree), with a
    k-d tree where the grid would be too large or crowded.  The bound, the
    searches and the order statistics are compiled (:mod:`perception.side_kernels`;
    the medians by radix selection, exact).  (Points from a
    depth image come in raster order, so ``b`` is close to the spacing; in any
    other order the bound is merely loose.)  ``hint_m``, an estimate of the spacing
    (the camera model's :func:`_lattice_spacing`: noise only shortens the nearest
    neighbours, so the measured median rarely exceeds it), replaces ``0.6 b`` as the
    first search's reach, capped at ``b``: the same exact median whenever more than
    half of the samples lie within it, the search to ``b`` otherwise (none when the
    reach is ``b`` itself: at least half of the samples lie within ``b``).
    """
    from .side_kernels import spacing_bound, spacing_median
    p2 = np.ascontiguousarray(p2, dtype=np.float64)
    if not np.isfinite(p2).all():
        raise ParameterError("point_spacing needs finite points (a NaN or infinite coordinate)")
    n = len(p2)
    if n < 2:
        return 1e-9
    stride = max(1, n // _SPACING_QUERIES)
    nq = -(-n // stride)                          # len(p2[::stride])
    h = nq // 2
    # the median over the samples (points i * stride) of their distance to the nearer of
    # points i * stride - 1 and i * stride + 1
    bound = float(spacing_bound(p2, stride, nq))
    if np.isfinite(bound) and bound > 0:
        # first a search limited to 0.6 b (a third of the candidates) or to the hint: its
        # distances up to there are exact and the others larger, so when more than half of
        # the samples lie within it of a neighbour the middle order statistics are exact
        hint = float(hint_m) if hint_m is not None else float("nan")
        small = min(hint, bound) if hint > 0.0 else _SPACING_FIRST * bound
        d = _nn_grid(p2, stride, nq, small)
        within, med = (0, 0.0) if d is None else spacing_median(d, small)
        if small < bound and (d is None or within <= h):
            d = _nn_grid(p2, stride, nq, bound)
            med = None if d is None else spacing_median(d, bound)[1]
        if d is None:
            tree = cKDTree(p2, balanced_tree=False, compact_nodes=False, leafsize=32)
            d = tree.query(p2[::stride], k=2, distance_upper_bound=bound * (1.0 + 1e-9))[0][:, 1]
            med = _median(d)
        if np.isfinite(med):
            return med if med > 0.0 else _distinct_spacing(p2, hint_m)
    tree = cKDTree(p2, balanced_tree=False, compact_nodes=False, leafsize=32)  # faster build, same queries
    d, _ = tree.query(p2[::stride], k=2)
    med = float(np.median(d[:, 1]))
    return med if med > 0.0 else _distinct_spacing(p2, hint_m)


def _distinct_spacing(p2: np.ndarray, hint_m: float | None) -> float:
    """:func:`point_spacing` of the distinct points of ``p2`` (``1e-9`` for one): where
    more than half of the samples duplicate another point the median is 0, which says
    nothing of the spacing."""
    u = np.unique(p2, axis=0)
    return point_spacing(u, hint_m) if len(u) < len(p2) else 0.0


def _nn_grid(p2: np.ndarray, stride: int, nq: int, bound: float):
    """Distance from each sample ``p2[i * stride]`` (``nq`` of them) to its nearest other
    point of ``p2`` where that is at most ``bound`` (larger values may be anything above
    ``bound``), by a grid of cells a little wider than ``bound``: a point within ``bound``
    lies in the 3 x 3 cells around the sample's, i.e. in 3 runs of consecutive cells
    of the cells sorted by (column, row) (a counting sort, compiled:
    :func:`perception.side_kernels.nn_grid`).  Each distance is ``sqrt(dx^2 + dy^2)`` as
    the k-d tree computes it, so the values up to ``bound`` are the tree's.  None when the
    grid would be too large or too crowded (loose bounds): the caller queries a tree.
    """
    from .side_kernels import nn_grid
    d, ok = nn_grid(np.ascontiguousarray(p2, dtype=np.float64), int(stride), int(nq),
                    float(bound))
    return d if ok else None


def _hull_candidates(p2: np.ndarray) -> np.ndarray:
    """Points that may be convex-hull vertices (the hull of them is the hull of all).

    The extreme points in 8 directions (along u, v and the diagonals) span a
    convex polygon inside the hull; points strictly inside it cannot be hull
    vertices (Akl-Toussaint), which leaves qhull a few hundred points.  One compiled
    pass finds the extremes, another the points outside their polygon
    (:mod:`perception.fep_kernels`).
    """
    from .fep_kernels import octagon_indices, outside_octagon
    if len(p2) <= 64:
        return p2
    p2 = np.ascontiguousarray(p2, dtype=np.float64)
    ext = octagon_indices(p2)
    if len(ext) < 3:
        return p2
    return np.compress(outside_octagon(p2, ext), p2, axis=0)


def _band_subset(p2: np.ndarray, polygon: np.ndarray, width_m: float) -> tuple:
    """The points outside a convex polygon or within ``width_m`` inside its boundary, and
    their :func:`_edge_excess` over the polygon."""
    ex = _edge_excess(p2, polygon)
    keep = ex >= -float(width_m)
    # np.compress: the rows of a boolean mask, several times cheaper than p2[mask]
    return np.compress(keep, p2, axis=0), np.compress(keep, ex)


def _lattice_spacing(normal: np.ndarray, point_m: np.ndarray, intrinsics: Intrinsics) -> float:
    """Shortest step between the plane points of neighbouring pixels at ``point_m``, metres.

    The camera model's point spacing of an organized scan's face: the pixel steps
    ``du``, ``dv`` move the ray through ``point_m`` and with it the ray's intersection
    with the plane (normal ``normal`` through ``point_m``) by the lattice vectors
    ``a = t (e_u - r (n . e_u) / (n . r))`` (``r`` the ray with unit z, ``t`` its
    depth, ``e_u = (1/fx, 0, 0)``; likewise ``b``); the nearest neighbour of a lattice
    point is its shortest non-zero vector (Lagrange-Gauss reduction of ``a, b``).
    About ``z / f`` on a face seen head-on or tilted about an image axis; NaN where
    the ray grazes the plane.
    """
    x, y, z = (float(v) for v in point_m)
    if not z > 0:
        return float("nan")
    nx, ny, nz_ = (float(v) for v in normal)
    rx, ry = x / z, y / z
    nr = nx * rx + ny * ry + nz_
    if abs(nr) < 1e-6:
        return float("nan")
    fx, fy = float(intrinsics.fx), float(intrinsics.fy)
    ku, kv = nx / fx / nr, ny / fy / nr
    a = (z * (1.0 / fx - rx * ku), z * (-ry * ku), z * (-ku))
    b = (z * (-rx * kv), z * (1.0 / fy - ry * kv), z * (-kv))
    dot = lambda p, q: p[0] * q[0] + p[1] * q[1] + p[2] * q[2]   # noqa: E731
    aa, bb = dot(a, a), dot(b, b)
    for _ in range(16):              # Lagrange-Gauss: a the shorter, b reduced against it
        if bb < aa:
            a, b, aa, bb = b, a, bb, aa
        m = round(dot(a, b) / aa) if aa > 0 else 0
        if m == 0:
            break
        b = (b[0] - m * a[0], b[1] - m * a[1], b[2] - m * a[2])
        bb = dot(b, b)
    return math.sqrt(min(aa, bb))


class _Noise:
    """In-plane noise and sampling of a face, metres."""

    def __init__(self, p2: np.ndarray, normal: np.ndarray, centroid_m: np.ndarray,
                 noise: SensorNoise, intrinsics: Intrinsics | None, distance_m: float | None,
                 spacing_m: float | None = None):
        if spacing_m is not None and np.isfinite(spacing_m) and spacing_m > 0:
            spacing = float(spacing_m)
        else:
            hint = None if intrinsics is None else _lattice_spacing(normal, centroid_m,
                                                                    intrinsics)
            spacing = point_spacing(p2, hint)
        z = float(distance_m) if distance_m is not None and np.isfinite(distance_m) \
            else float(centroid_m[2])
        z = max(abs(z), 1e-3)
        ray = centroid_m / max(_vec_norm(centroid_m), 1e-12)
        cos_t = min(max(float(abs(ray @ normal)), 0.05), 1.0)     # np.clip (NaN stays NaN)
        theta = float(np.arccos(cos_t))
        foot = z / intrinsics.fx if intrinsics is not None else spacing
        if not np.isfinite(foot) or foot <= 0:
            foot = spacing
        self.spacing_m = max(spacing, 1e-9)
        self.spacing_max_m = self.spacing_m / max(cos_t, 0.3)
        sig_lat = _sigma_lateral_px_scalar(noise, theta) * foot
        sig_ax = _sigma_z_scalar(noise, z, theta) * np.sin(theta)
        self.sigma_m = float(np.hypot(sig_lat, sig_ax))
        self.quant_m = self.spacing_max_m / np.sqrt(12.0)
        self.band_m = 3.0 * self.spacing_max_m + 3.0 * self.sigma_m
        self.incidence_deg = float(np.rad2deg(theta))


def _fit_sides(p2, c0s, c1s, nz: _Noise, margins=None) -> list:
    """Refit each side from corner ``c0s[i]`` to ``c1s[i]`` (CCW) to its boundary band.

    The band of a side is the points along it (less ``margins`` (m0, m1) at the two
    ends, default 1.5 band widths each) from ``w`` inside to ``3 sigma + spacing``
    outside its current line; the line is the band's total-least-squares line
    moved out by ``w/2``, iterated (at most 6 times) until the band is stable or
    holds fewer than 5 points.  The points a side's refits can reach are cut out
    once, in the chord frame of the side (along and across it); each iteration's
    band and moments are one pass over them.  Compiled
    (:func:`perception.side_kernels.fit_sides`), with the moments summed in the order
    of the matrix-vector product that numpy's BLAS formed before (the same lines).

    Returns
    -------
    list of dict
        Per side: the line (``point``, ``dir``), the band's points ``band_pts`` and
        count ``n``, the band's perpendicular variance ``perp_var`` and the fitted
        length ``fit_len``.
    """
    from .side_kernels import fit_sides
    c0s = np.ascontiguousarray(c0s, dtype=np.float64)
    c1s = np.ascontiguousarray(c1s, dtype=np.float64)
    k = len(c0s)
    w = nz.band_m
    up = 3.0 * nz.sigma_m + nz.spacing_max_m
    if margins is None:
        m0 = m1 = np.full(k, 1.5 * w)
    else:
        # (writable copies: a read-only array would be another kernel signature to compile)
        m0, m1 = (np.array(np.broadcast_to(np.asarray(m, dtype=np.float64), (k,))) for m in margins)
    dirs, points, counts, fit_len, band_pts = fit_sides(
        np.ascontiguousarray(p2, dtype=np.float64), c0s, c1s, m0, m1, float(w), float(up))
    perp_var = w * w / 12 + nz.sigma_m ** 2
    out = []
    start = 0
    for i, n_i in enumerate(counts.tolist()):
        out.append(dict(point=points[i], dir=dirs[i], n=n_i, band_pts=band_pts[start:start + n_i],
                        perp_var=perp_var, fit_len=fit_len[i]))
        start += n_i
    return out


def _side_residual(band_pts, point, d, nz: _Noise):
    """RMS of the outermost band point per bin about their own line, and the bin count.

    The bins are two pixel spacings wide along the line (``point``, ``d``) from the band's
    lowest point; each bin's outermost point (the first on ties) counts, and their own
    line is their total-least-squares line (the closed form of the 2x2 scatter matrix's
    leading eigenvector).  The sums are compiled (:mod:`perception.side_kernels`); the
    line's angle is numpy's ``arctan2``, whose vectorised form differs from the C
    library's in the last bit.
    """
    if len(band_pts) < 3:
        return float("nan"), 0
    from .side_kernels import side_rms, side_top
    pts, mu, sxx, syy, sxy = side_top(np.ascontiguousarray(band_pts, dtype=np.float64),
                                      np.ascontiguousarray(point, dtype=np.float64),
                                      np.ascontiguousarray(d, dtype=np.float64),
                                      2.0 * nz.spacing_max_m)
    if len(pts) < 3:
        return float("nan"), int(len(pts))
    phi = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    dd = np.array([np.cos(phi), np.sin(phi)])
    return float(side_rms(pts, mu, dd)), int(len(pts))


# ----------------------------------------------------------------------------- outline
def _check_inputs(points_m, plane):
    p = np.asarray(points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError(f"points_m must be an (N, 3) array, got shape {p.shape}")
    fin = np.isfinite(p @ np.ones(3))      # a NaN or inf in any coordinate
    if not fin.all():
        p = p[fin]
    if len(p) < 3:
        raise ParameterError(f"points_m needs at least 3 finite points for an outline, got {len(p)}")
    if not isinstance(plane, Plane):
        raise ParameterError(f"plane must be a perception.features.Plane, got {type(plane).__name__}")
    return p


def outline_face(points_m, plane: Plane, *, noise: SensorNoise = KINECT_V1_NOISE,
                 intrinsics: Intrinsics | None = None, distance_m: float | None = None,
                 n_sides: int | None = None, n_angles: int = 720) -> Outline:
    """Outline of a planar face: hull, FEP, corners, sides, angles, PRST, with uncertainties.

    Parameters
    ----------
    points_m : array (N, 3)
        The face's points, camera frame, metres (NaN rows are dropped).
    plane : Plane
        The face's fitted plane.
    noise : SensorNoise
        Sensor model for the in-plane point sigma and the uncertainties.
    intrinsics : Intrinsics, optional
        Camera intrinsics (pixel footprint ``z / fx``); default: the measured point spacing.
    distance_m : float, optional
        Depth of the face (median z); default the centroid's z.
    n_sides : int, optional
        Force the number of corners (the strongest FEP corners are taken);
        default: every FEP corner with an exterior angle of at least
        :data:`MIN_CORNER_DEG`.
    n_angles : int
        Angular samples of the FEP.

    Points farther from the plane than four robust sigmas of their distances
    (and three sigmas of the axial noise's normal part, ``sigma_z cos(incidence)``)
    are left out: flying pixels and a neighbour's pixels would otherwise spike the hull.

    Returns
    -------
    Outline
        For a face without corners (a disc) ``corners_2d`` is (0, 2) and the
        side arrays are empty; ``fep.radius_rel_std`` and
        ``prst_scores["radius_rel_std"]`` say how constant the radius is.

    Raises
    ------
    ParameterError
        Fewer than 3 finite points, collinear points, a bad plane or ``n_sides``.
    """
    p = _check_inputs(points_m, plane)
    if n_sides is not None and not (isinstance(n_sides, (int, np.integer)) and 3 <= n_sides <= 64):
        raise ParameterError(f"n_sides must be an integer in [3, 64] or None, got {n_sides!r}")
    normal = np.asarray(plane.normal, dtype=np.float64)
    normal = normal / _vec_norm(normal)
    axes = plane_frame(normal)
    # drop points off the plane (flying pixels, a neighbour's pixels): beyond four
    # robust sigmas of the plane distances and three axial noise sigmas
    from .fep_kernels import perimeter, plane_spread, profile_points
    dist = p @ normal + float(plane.offset_m)
    z_med, dev, dev_med = plane_spread(np.ascontiguousarray(p[:, 2]), dist, distance_m is None)
    if distance_m is not None:
        z_med = float(distance_m)
    mad = 1.4826 * dev_med
    mean0 = _mean_rows(p)
    cos_i = abs(float(normal @ (mean0 / max(_vec_norm(mean0), 1e-12))))
    sig_z = float(noise.sigma_z(abs(z_med), np.arccos(np.clip(cos_i, 0.0, 1.0))))
    # axial noise moves a point along its ray: off the plane by sigma_z cos(incidence)
    sig_n = sig_z * max(cos_i, 0.2)
    keep = dev <= max(4.0 * mad, 3.0 * sig_n)
    n_keep = int(np.count_nonzero(keep))
    if 3 <= n_keep < len(p):
        p, dist = np.compress(keep, p, axis=0), dist[keep]
        mean0 = _mean_rows(p)
    # project onto the plane (the in-plane coordinates do not depend on the distance)
    mu = mean0
    o0 = mu - _mean(dist) * normal
    p2 = p @ np.ascontiguousarray(axes.T) - mu @ axes.T
    hull0 = convex_polygon(_hull_candidates(p2))
    c = polygon_centroid(hull0)
    origin = o0 + c @ axes
    p2 = p2 - c
    hull = hull0 - c
    nz = _Noise(p2, normal, origin, noise, intrinsics, distance_m)
    step = 360.0 / n_angles
    theta_deg, theta, _, _ = _fep_grid(n_angles)
    r = radial_profile(hull, theta, np.zeros(2))
    r_mean = _mean(r)
    prom = max(3.0 * nz.sigma_m + nz.quant_m, 0.005 * r_mean)
    rs = _gaussian_wrap(r, 1.0 / step)
    perim = float(perimeter(hull))
    window_m = float(min(3.0 * (nz.sigma_m + nz.spacing_max_m), 0.03 * perim))
    cidx, strength, turning = _corner_peaks(theta, r, window_m)
    min_turn = np.deg2rad(MIN_CORNER_DEG)
    if n_sides is not None:
        order = np.argsort(-strength)[:n_sides]
        sel = np.sort(order)
    else:
        sel = np.nonzero(strength >= min_turn)[0]
    total = float(turning.sum())
    polygonality = float(min(1.0, strength[strength >= min_turn].sum() / total)) if total > 0 else 0.0
    k = len(sel) if len(sel) >= 3 else 0

    from .fep_kernels import rel_std
    r_rel_std = float(rel_std(r, r_mean))          # float(r.std() / r_mean)

    def make_fep(corner_idx):
        imin, imax = _extrema(r, rs, corner_idx, prom)
        return FEP(theta_deg=theta_deg.copy(), radius_m=r, minima_deg=theta_deg[imin],
                   maxima_deg=theta_deg[imax], radius_rel_std=r_rel_std,
                   polygonality=polygonality)

    floor = float(np.hypot(nz.sigma_m, nz.quant_m))
    if k == 0:
        return _disc_outline(origin, axes, hull, make_fep(()), nz, floor)
    fep = make_fep(cidx[sel])

    ci = cidx[sel]
    init = profile_points(r, theta, ci)          # the FEP corners
    # the side fits only see points near the boundary: those within a few band widths
    # inside the polygon of the FEP corners (its sides are chords of the hull)
    up = 3.0 * nz.sigma_m + nz.spacing_max_m
    p2, ex_init = _band_subset(p2, init, 3.0 * nz.band_m + 2.0 * up)
    fits = _fit_sides(p2, init, _next(init), nz)
    corners = _corners_of(fits)
    # second pass from the refined corners: leave out only the corner zone where the
    # band strip leaves the face (w cot(angle) for acute corners) plus the noise rounding
    ang = _interior_angles(fits)
    if np.all((ang > 10.0) & (ang < 170.0)):
        cot = 1.0 / np.tan(np.deg2rad(ang))
        mz = nz.band_m * np.maximum(cot, 0.0) + 3.0 * nz.sigma_m + 2.0 * nz.spacing_max_m
        fits2 = _fit_sides(p2, corners, _next(corners), nz, (mz, _next(mz)))
        if all(f["n"] >= 5 for f in fits2) and _valid_polygon(_interior_angles(fits2)) \
                and _near_hull(_corners_of(fits2), hull, 2.0 * nz.band_m):
            fits = fits2
            corners = _corners_of(fits)
    angles = _interior_angles(fits)
    if not (_valid_polygon(angles) and _near_hull(corners, hull, 2.0 * nz.band_m)):
        # refinement failed (a side too short for its band): fall back to the FEP corners
        fits = [dict(point=init[i], dir=(init[(i + 1) % k] - init[i]) /
                     max(_vec_norm(init[(i + 1) % k] - init[i]), 1e-15),
                     n=f["n"], band_pts=f["band_pts"], perp_var=f["perp_var"], fit_len=f["fit_len"])
                for i, f in enumerate(fits)]
        corners = init.copy()
        angles = _interior_angles(fits)
    if n_sides is None and _disc_fits_better(p2, hull, corners, nz, init, ex_init):
        return _disc_outline(origin, axes, hull, make_fep(()), nz, floor)
    sides = _next(corners) - corners
    lengths = _row_norms(sides)
    res, counts = [], []
    for f in fits:
        rr, _nb = _side_residual(f["band_pts"], f["point"], f["dir"], nz)
        res.append(rr)
        counts.append(f["n"])
    counts = np.array(counts, dtype=np.int64)
    # uncertainties: a line's offset error sqrt(perp_var / n + quant^2) and direction error
    # sqrt(12 perp_var / n) / length; corner i moves along side i by line i-1's error
    # (offset and lever arm) over sin(angle), a side's length by its two corners'
    from .fep_kernels import side_sigmas
    sig_off, side_sig, ang_sig = side_sigmas(
        np.ascontiguousarray(angles, dtype=np.float64), lengths, counts,
        np.array([f["perp_var"] for f in fits], dtype=np.float64),
        np.array([f["fit_len"] for f in fits], dtype=np.float64), float(nz.quant_m))
    boundary_sigma = _median(sig_off)
    prst, axes_deg = _prst(corners, boundary_sigma)
    prst["radius_rel_std"] = fep.radius_rel_std
    prst["polygonality"] = polygonality
    return Outline(origin_m=origin, axes=axes, hull_2d=hull, corners_2d=corners,
                   side_lengths_m=lengths, angles_deg=angles, side_residuals_m=np.array(res),
                   side_counts=counts, side_sigma_m=side_sig, angle_sigma_deg=ang_sig, fep=fep,
                   reflection_axes_deg=axes_deg, prst_scores=prst, residual_floor_m=floor,
                   point_spacing_m=nz.spacing_m)


def _mean_axis(a_deg: float, b_deg: float) -> float:
    """Mean of two line directions (period 180 deg)."""
    z = np.exp(2j * np.deg2rad(a_deg)) + np.exp(2j * np.deg2rad(b_deg))
    return float(np.mod(np.rad2deg(np.angle(z)) / 2.0, 180.0))


def _prst(corners: np.ndarray, boundary_sigma_m: float):
    """Named PRST scores of a polygon outline, and its accepted reflection axes (degrees)."""
    k = len(corners)
    c = polygon_centroid(corners)
    # the directions (mod 180 deg, in one arctan2 call: numpy's array and scalar loops give
    # the same values) of the sides and of the diagonals (even k: opposite corners; odd k:
    # the corners from the centroid)
    h = k // 2
    vec = np.concatenate([_next(corners) - corners,
                          corners[h:] - corners[:h] if k % 2 == 0 else corners - c])
    ang = np.mod(np.rad2deg(np.arctan2(vec[:, 1], vec[:, 0])), 180.0)
    side_dirs, diag = ang[:k].tolist(), ang[k:].tolist()
    if k % 2 == 0:
        bis = [np.mod(_mean_axis(side_dirs[i], side_dirs[i + h]) + 90.0, 180.0) for i in range(h)]
    else:
        bis = np.mod(ang[:k] + 90.0, 180.0).tolist()
    # one hull and one radial profile of the corners serve every score (about the centroid
    # c when the hull is the corners themselves, as it is for a convex CCW outline)
    theta, r, poly = _profile(corners, centre=c)
    both = _reflection_scores_profile(theta, r, np.asarray(diag + bis, dtype=np.float64))
    diag_s, bis_s = both[:len(diag)], both[len(diag):]
    thr = _threshold_polygon(poly, boundary_sigma_m)
    axes_deg, _, s_min, s_max = _axes_scan(theta, r, thr)
    half, quarter = _rotation_scores_profile(theta, r, [180.0, 90.0]).tolist()
    return {"diagonals": [float(x) for x in diag_s],
            "side_bisectors": [float(x) for x in bis_s],
            "diagonal_axes_deg": [float(x) for x in diag],
            "side_bisector_axes_deg": [float(x) for x in bis],
            "half_turn": half, "quarter_turn": quarter,
            "all_axes_min": s_min, "all_axes_max": s_max, "threshold": thr}, axes_deg


def _disc_outline(origin, axes, hull, fep: FEP, nz: _Noise, floor: float) -> Outline:
    """Outline of a face without corners (a disc): PRST of the hull, no sides."""
    sigma = float(np.hypot(nz.sigma_m, nz.quant_m))
    theta, r, poly = _profile(hull)          # one hull and profile for every score
    thr = _threshold_polygon(poly, sigma)
    axes_deg, _, s_min, s_max = _axes_scan(theta, r, thr)
    continuous = bool(s_min >= thr)
    if continuous:
        axes_deg = np.zeros(0)
    half, quarter = _rotation_scores_profile(theta, r, [180.0, 90.0]).tolist()
    prst = {"diagonals": [], "side_bisectors": [], "diagonal_axes_deg": [],
            "side_bisector_axes_deg": [], "half_turn": half, "quarter_turn": quarter,
            "all_axes_min": s_min,
            "all_axes_max": s_max, "threshold": thr, "continuous": continuous,
            "radius_rel_std": fep.radius_rel_std, "polygonality": fep.polygonality}
    e2, e1 = np.zeros((0, 2)), np.zeros(0)
    return Outline(origin_m=origin, axes=axes, hull_2d=hull, corners_2d=e2, side_lengths_m=e1,
                   angles_deg=e1, side_residuals_m=e1, side_counts=np.zeros(0, np.int64),
                   side_sigma_m=e1, angle_sigma_deg=e1, fep=fep, reflection_axes_deg=axes_deg,
                   prst_scores=prst, residual_floor_m=floor,
                   point_spacing_m=nz.spacing_m)
