"""Least-squares planes and plane intersections.

A plane is ``normal . x + offset_m = 0`` with the unit normal pointing towards
the camera (``normal . centroid < 0``), so ``offset_m`` is the plane's distance
from the camera centre and :meth:`Plane.distance` is positive on the camera's
side.

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> p = np.c_[rng.uniform(-0.2, 0.2, (500, 2)), np.full(500, 1.0)]
>>> pl = fit_plane(p)
>>> np.round(pl.normal, 6).tolist() == [0, 0, -1], round(pl.offset_m, 6)
(True, 1.0)
"""
from __future__ import annotations

import numpy as np

from .errors import ParameterError
from .features import Plane

__all__ = ["fit_plane", "plane_from_moments", "planes_from_moments", "angle_between_deg",
           "intersect_planes"]


def _plane_from_scatter(mean: np.ndarray, scatter: np.ndarray, n: int) -> Plane:
    w, v = np.linalg.eigh(scatter)
    normal = v[:, 0]
    if normal @ mean > 0:
        normal = -normal
    offset = -float(normal @ mean)
    rms = float(np.sqrt(max(w[0], 0.0) / max(n, 1)))
    return Plane(normal=normal, offset_m=offset, centroid_m=mean, n_points=int(n), rms_m=rms)


def fit_plane(points_m: np.ndarray) -> Plane:
    """Least-squares plane through points (total least squares, SVD of the centred points).

    Parameters
    ----------
    points_m : ndarray (N, 3)
        Points in metres, camera frame; rows with NaN are ignored.

    Returns
    -------
    Plane
        Normal towards the camera, offset, centroid, point count and RMS residual.

    Raises
    ------
    ParameterError
        With fewer than 3 finite points.
    """
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    fin = np.isfinite(p).all(axis=1)
    if not fin.all():                  # (all finite, the usual case: no copy)
        p = p[fin]
    if len(p) < 3:
        raise ParameterError(f"fit_plane needs at least 3 finite points, got {len(p)}")
    mean = p.mean(axis=0)
    q = p - mean
    # The smallest right singular vector of the centred points is the normal.
    _, s, vt = np.linalg.svd(q, full_matrices=False)
    normal = vt[-1]
    if normal @ mean > 0:
        normal = -normal
    rms = float(s[-1] / np.sqrt(len(p)))
    return Plane(normal=normal, offset_m=-float(normal @ mean), centroid_m=mean,
                 n_points=len(p), rms_m=rms)


def plane_from_moments(n: int, sum_m: np.ndarray, sum_outer_m2: np.ndarray) -> Plane:
    """Plane from point count, coordinate sums and sums of outer products.

    The same fit as :func:`fit_plane` (eigenvector of the scatter matrix with the
    smallest eigenvalue), for merging segments without revisiting their points.

    Parameters
    ----------
    n : int
    sum_m : ndarray (3,)
        Sum of the points.
    sum_outer_m2 : ndarray (3, 3)
        Sum of ``p p^T``.
    """
    if n < 3:
        raise ParameterError(f"plane_from_moments needs at least 3 points, got {n}")
    mean = np.asarray(sum_m, np.float64) / n
    scatter = np.asarray(sum_outer_m2, np.float64) - n * np.outer(mean, mean)
    return _plane_from_scatter(mean, scatter, n)


def planes_from_moments(cnt: np.ndarray, sum_m: np.ndarray, sum_outer_m2: np.ndarray) -> list:
    """:func:`plane_from_moments` of many segments at once (one batched eigensolver call).

    Parameters
    ----------
    cnt : ndarray (K,)
        Points per segment.
    sum_m : ndarray (K, 3)
    sum_outer_m2 : ndarray (K, 3, 3)

    Returns
    -------
    list of Plane or None
        The same planes as :func:`plane_from_moments` segment by segment; None for a
        segment with fewer than 3 points.
    """
    cnt = np.asarray(cnt)
    out: list = [None] * len(cnt)
    idx = np.flatnonzero(cnt >= 3)
    if len(idx) == 0:
        return out
    n = cnt[idx].astype(np.float64)
    mean = np.asarray(sum_m, np.float64)[idx] / n[:, None]
    scatter = np.asarray(sum_outer_m2, np.float64)[idx] - \
        n[:, None, None] * (mean[:, :, None] * mean[:, None, :])
    w, v = np.linalg.eigh(scatter)
    for j, i in enumerate(idx):
        normal = v[j][:, 0]
        m = mean[j]
        if normal @ m > 0:
            normal = -normal
        rms = float(np.sqrt(max(w[j, 0], 0.0) / max(int(cnt[i]), 1)))
        out[i] = Plane(normal=normal, offset_m=-float(normal @ m), centroid_m=m,
                       n_points=int(cnt[i]), rms_m=rms)
    return out


def angle_between_deg(n1: np.ndarray, n2: np.ndarray) -> float:
    """Angle between two unit normals, degrees in [0, 180]."""
    c = float(np.clip(np.dot(n1, n2), -1.0, 1.0))
    return float(np.rad2deg(np.arccos(c)))


def intersect_planes(p1: Plane, p2: Plane, near_m: np.ndarray | None = None,
                     min_angle_deg: float = 1.0):
    """Line where two planes meet.

    The direction is ``n1 x n2``; a point is ``a n1 + b n2`` with (a, b) from the
    2x2 system ``[[n1.n1, n1.n2], [n1.n2, n2.n2]] (a, b) = (-d1, -d2)``, then moved
    along the line to the point closest to ``near_m`` (default: the midpoint of
    the two centroids).

    Parameters
    ----------
    p1, p2 : Plane
    near_m : ndarray (3,) or None
    min_angle_deg : float
        Planes closer to parallel than this have no stable line.

    Returns
    -------
    direction : ndarray (3,) or None
        Unit direction, None for (nearly) parallel planes.
    point_m : ndarray (3,) or None
    """
    n1, n2 = np.asarray(p1.normal, float), np.asarray(p2.normal, float)
    u = np.cross(n1, n2)
    s = np.linalg.norm(u)
    if s < np.sin(np.deg2rad(min_angle_deg)):
        return None, None
    u /= s
    g = np.array([[n1 @ n1, n1 @ n2], [n1 @ n2, n2 @ n2]])
    a, b = np.linalg.solve(g, [-p1.offset_m, -p2.offset_m])
    x0 = a * n1 + b * n2
    if near_m is None:
        near_m = 0.5 * (np.asarray(p1.centroid_m) + np.asarray(p2.centroid_m))
    x0 = x0 + ((np.asarray(near_m, float) - x0) @ u) * u
    return u, x0
