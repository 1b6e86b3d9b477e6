"""Plane-intersection lines of adjacent faces and the edge points along them (Figs. 6, 7a).

For two adjacent faces with planes (n1, d1), (n2, d2) the line has direction
``n1 x n2`` and a point from the 2x2 system of both plane equations
(:func:`perception.planes.intersect_planes`).  The edge points that support it
are the edge pixels' 3-D points within a cylinder of radius ``radius_m``
(paper: 20 mm) around the line, limited along the line to the extent of the
two faces.

Examples
--------
>>> import numpy as np
>>> from perception.planes import fit_plane
>>> from perception.features import Face
>>> rng = np.random.default_rng(0)
>>> a = np.c_[rng.uniform(0, .2, 400), rng.uniform(0, .2, 400), np.full(400, 1.0)]
>>> b = np.c_[np.full(400, 0.2), rng.uniform(0, .2, 400), 1.0 + rng.uniform(0, .2, 400)]
>>> fa = Face(0, fit_plane(a), a, None, None, True)
>>> fb = Face(1, fit_plane(b), b, None, None, True)
>>> ln = intersection_line(fa, fb, np.array([[0.2, 0.1, 1.0], [0.0, 0.1, 1.0]]))
>>> np.round(np.abs(ln.direction), 3).tolist(), len(ln.edge_points_m), round(ln.angle_deg, 1)
([0.0, 1.0, 0.0], 1, 90.0)
"""
from __future__ import annotations

import numpy as np

from .errors import ParameterError
from .features import Face, IntersectionLine
from .fep import _median
from .planes import angle_between_deg, intersect_planes

__all__ = ["intersection_line", "face_lines", "PAPER_RADIUS_M"]

#: Radius of the cylinder around an intersection line that collects edge points (paper).
PAPER_RADIUS_M = 0.02


def intersection_line(f1: Face, f2: Face, edge_points_m: np.ndarray,
                      radius_m: float = PAPER_RADIUS_M,
                      min_angle_deg: float = 10.0) -> IntersectionLine | None:
    """The intersection line of two faces' planes with its supporting edge points.

    Parameters
    ----------
    f1, f2 : Face
    edge_points_m : ndarray (E, 3)
        Candidate edge points, camera frame, metres.
    radius_m : float
        Cylinder radius around the line, metres.
    min_angle_deg : float
        Faces closer to parallel than this give no line (None).

    Returns
    -------
    IntersectionLine or None
    """
    if radius_m <= 0:
        raise ParameterError(f"radius_m must be > 0, got {radius_m}")
    e = _finite_rows(np.asarray(edge_points_m, dtype=np.float64).reshape(-1, 3))
    return _intersection_line(f1, f2, e, radius_m, min_angle_deg)


def _finite_rows(e: np.ndarray) -> np.ndarray:
    """The rows of an (E, 3) float64 array without a NaN or inf (``e`` itself when all are).

    ``e - e`` is 0 where ``e`` is finite and NaN elsewhere, so its row sums (one
    matrix-vector product, no overflow) are finite exactly on the finite rows: the
    rows ``np.isfinite(e).all(axis=1)`` selects, in a fifth of its time.
    """
    with np.errstate(invalid="ignore"):      # inf - inf
        z = e - e
    fin = np.isfinite(z @ np.ones(3))
    return e if fin.all() else np.compress(fin, e, axis=0)


def _intersection_line(f1: Face, f2: Face, e: np.ndarray, radius_m: float,
                       min_angle_deg: float, e_cols=None) -> IntersectionLine | None:
    """:func:`intersection_line` on finite float64 edge points ``e`` (E, 3); ``e_cols``
    their coordinates as a contiguous (3, E) array (``e.T``), if the caller has it."""
    angle = angle_between_deg(f1.plane.normal, f2.plane.normal)
    if angle < min_angle_deg or angle > 180.0 - min_angle_deg:
        return None
    u, x0 = intersect_planes(f1.plane, f2.plane)
    if u is None:
        return None
    # Extent of the two faces along the line (projections p . u, offset by x0 . u once).
    tx = float(x0 @ u)
    ext = [(float(t.min()), float(t.max())) for t in
           (np.asarray(f.points_m, dtype=np.float64).reshape(-1, 3) @ u for f in (f1, f2))
           if len(t)]
    if ext:
        lo = min(a for a, _ in ext) - tx - radius_m
        hi = max(b for _, b in ext) - tx + radius_m
    else:
        lo = hi = 0.0
    if len(e):
        # only the edge points in the axis-aligned box of the cylinder (the segment's
        # ends widened by the radius and 1 um for rounding) can lie in it: the exact
        # test runs on those (each point's own arithmetic, the same values)
        ends = x0 + np.outer([lo, hi], u)
        box_lo = ends.min(axis=0) - (radius_m + 1e-6)
        box_hi = ends.max(axis=0) + (radius_m + 1e-6)
        ex, ey, ez = np.ascontiguousarray(e.T) if e_cols is None else e_cols
        inb = (ex >= box_lo[0]) & (ex <= box_hi[0]) & (ey >= box_lo[1]) \
            & (ey <= box_hi[1]) & (ez >= box_lo[2]) & (ez <= box_hi[2])
        ec = e.take(np.flatnonzero(inb), axis=0)
        d = ec - x0
        t = d @ u
        # squared distance to the line, |d|^2 - t^2 (no (E, 3) temporary for d - t u)
        perp2 = np.einsum("ij,ij->i", d, d)
        perp2 -= t * t
        sel = (perp2 <= radius_m * radius_m) & (t >= lo) & (t <= hi)
        pts = np.compress(sel, ec, axis=0)
    else:
        pts = np.zeros((0, 3))
    # Report the point of the line at the middle of the supporting points.
    if len(pts):
        x0 = x0 + _median((pts - x0) @ u) * u
    return IntersectionLine(faces=(int(f1.id), int(f2.id)), direction=u, point_m=x0,
                            edge_points_m=pts, radius_m=float(radius_m), angle_deg=float(angle))


def face_lines(faces, adjacent, edge_points_m: np.ndarray,
               radius_m: float = PAPER_RADIUS_M) -> list:
    """Intersection lines of the adjacent face pairs of one object.

    Parameters
    ----------
    faces : sequence of Face
    adjacent : iterable of (int, int)
        Pairs of face ids that touch.
    edge_points_m : ndarray (E, 3)
    radius_m : float

    Returns
    -------
    list of IntersectionLine
        Pairs whose planes are nearly parallel are left out.
    """
    if radius_m <= 0:
        raise ParameterError(f"radius_m must be > 0, got {radius_m}")
    by_id = {f.id: f for f in faces}
    e = _finite_rows(np.asarray(edge_points_m, dtype=np.float64).reshape(-1, 3))  # once for all pairs
    out = []
    cols = None
    for a, b in sorted({(min(a, b), max(a, b)) for a, b in adjacent}):
        if a == b or a not in by_id or b not in by_id:
            continue
        if cols is None:
            cols = np.ascontiguousarray(e.T)    # the box test's columns, once for all pairs
        ln = _intersection_line(by_id[a], by_id[b], e, radius_m, 10.0, cols)
        if ln is not None:
            out.append(ln)
    return out
