"""Geometric primitives for Efficient RANSAC: minimal-set candidates, residuals, fits, domains.

Three primitives, each with a parameter vector:

* plane    ``[nx, ny, nz, d]``  (``n . x + d = 0``, ``n`` towards the sensor origin)
* sphere   ``[cx, cy, cz, r]``
* cylinder ``[ax, ay, az, px, py, pz, r]``  (axis direction ``a``, a point ``p`` on the axis)

Candidates come from minimal sets of three oriented points (Schnabel, Wahl &
Klein 2007, §4.1): a plane from three points, a sphere and a cylinder from two
points with normals, the third point verifying.  The least-squares refits are
*geometric* (distances, not squared radii), so a noisy cylinder's radius has no
``sqrt(r^2 + sigma^2)`` bias.  Each primitive also has a 2-D parameterisation
of its surface (its *domain*), rasterised to find the largest connected
component of its inliers (§4.4).

Examples
--------
>>> import numpy as np
>>> from perception.shapes import fit_sphere
>>> rng = np.random.default_rng(0)
>>> d = rng.normal(size=(500, 3)); d /= np.linalg.norm(d, axis=1, keepdims=True)
>>> fit = fit_sphere(0.1 * d + [0, 0, 1])
>>> round(fit.radius_m, 6)
0.1
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .points import _row_norms

__all__ = ["KINDS", "N_PARAMS", "plane_candidates", "sphere_candidates", "cylinder_candidates",
           "residuals", "count_compatible", "fit_plane", "fit_sphere", "fit_cylinder",
           "PlaneLSQ", "SphereLSQ", "CylinderLSQ", "domain_coords", "largest_component",
           "orthonormal_basis", "plane_lsq_from_sums"]

KINDS = ("plane", "sphere", "cylinder")
N_PARAMS = {"plane": 4, "sphere": 4, "cylinder": 7}
_TINY = 1e-12


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nrm = _row_norms(v)[:, None] if v.ndim == 2 else np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(nrm, _TINY), nrm[..., 0]


def orthonormal_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``u, v`` with ``(u, v, n)`` right-handed and orthonormal."""
    n = np.asarray(n, dtype=np.float64)
    n0, n1, n2 = float(n[0]), float(n[1]), float(n[2])
    # np.cross's products and differences written out for one vector (its broadcasting
    # costs tens of microseconds a call; the same float operations, the same bits)
    if abs(n0) < 0.9:  # n x (1, 0, 0)
        u = np.array([n1 * 0.0 - n2 * 0.0, n2 * 1.0 - n0 * 0.0, n0 * 0.0 - n1 * 1.0])
    else:  # n x (0, 1, 0)
        u = np.array([n1 * 0.0 - n2 * 1.0, n2 * 0.0 - n0 * 0.0, n0 * 1.0 - n1 * 0.0])
    u /= np.sqrt(u.dot(u))  # np.linalg.norm of a vector
    u0, u1, u2 = float(u[0]), float(u[1]), float(u[2])
    return u, np.array([n1 * u2 - n2 * u1, n2 * u0 - n0 * u2, n0 * u1 - n1 * u0])


# ----------------------------------------------------------------------------- candidates
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of (B, 3) float64 rows: its products and differences written out (the
    same float operations, the same bits, without its broadcasting set-up)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    cp = np.empty((len(a), 3))
    np.multiply(a1, b2, out=cp[:, 0])
    cp[:, 0] -= a2 * b1
    np.multiply(a2, b0, out=cp[:, 1])
    cp[:, 1] -= a0 * b2
    np.multiply(a0, b1, out=cp[:, 2])
    cp[:, 2] -= a1 * b0
    return cp


def plane_candidates(p: np.ndarray, nrm: np.ndarray, cos_alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Planes through point triples, verified by the normals of the three points.

    Parameters
    ----------
    p, nrm : ndarray (B, 3, 3)
        Points and unit normals of ``B`` minimal sets.
    cos_alpha : float
        Cosine of the largest normal deviation accepted.

    Returns
    -------
    params : ndarray (B, 4)
    ok : ndarray (B,) bool
    """
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    n, ln = _unit(_cross(e1, e2))
    d = -np.einsum("bi,bi->b", n, p[:, 0])
    flip = d < 0  # normal towards the origin (the sensor)
    n[flip] *= -1
    d[flip] *= -1
    # the longer edge from the first point: np.linalg.norm(p[:, 1:] - p[:, :1], axis=2).max(axis=1)
    # of the same differences, the norms as _row_norms sums them (the same bits)
    spread = np.maximum(_row_norms(e1), _row_norms(e2))
    ok = ln > 1e-3 * np.maximum(spread, _TINY) ** 2
    ok &= np.all(np.abs(np.einsum("bi,bki->bk", n, nrm)) >= cos_alpha, axis=1)
    return np.concatenate([n, d[:, None]], axis=1), ok


def sphere_candidates(p: np.ndarray, nrm: np.ndarray, eps_m: float, cos_alpha: float,
                      r_max_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres from two oriented points (centre: midpoint of the closest points of the normal
    lines), verified by the third point and all three normals.

    Returns ``params (B, 4)`` and ``ok (B,)``.
    """
    p0, p1, n0, n1 = p[:, 0], p[:, 1], nrm[:, 0], nrm[:, 1]
    w = p0 - p1
    b = np.einsum("bi,bi->b", n0, n1)
    dd = np.einsum("bi,bi->b", n0, w)
    e = np.einsum("bi,bi->b", n1, w)
    den = 1.0 - b * b
    good = den > 1e-4
    den = np.where(good, den, 1.0)
    t = (b * e - dd) / den
    s = (e - b * dd) / den
    c = 0.5 * ((p0 + t[:, None] * n0) + (p1 + s[:, None] * n1))
    r0 = np.linalg.norm(p0 - c, axis=1)
    r1 = np.linalg.norm(p1 - c, axis=1)
    r = 0.5 * (r0 + r1)
    ok = good & (np.abs(r0 - r1) < eps_m) & (r < r_max_m) & (r > 2 * eps_m)
    dist, cosang = residuals("sphere", np.concatenate([c, r[:, None]], axis=1), p, nrm, batch=True)
    ok &= np.all(np.abs(dist) < eps_m, axis=1) & np.all(cosang >= cos_alpha, axis=1)
    return np.concatenate([c, r[:, None]], axis=1), ok


def cylinder_candidates(p: np.ndarray, nrm: np.ndarray, eps_m: float, cos_alpha: float,
                        r_max_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Cylinders from two oriented points (axis ``n0 x n1``; axis point where the normal lines
    meet in the plane across the axis), verified by the third point and all three normals.

    Returns ``params (B, 7)`` and ``ok (B,)``.
    """
    p0, p1, n0, n1 = p[:, 0], p[:, 1], nrm[:, 0], nrm[:, 1]
    a, la = _unit(_cross(n0, n1))
    good = la > 0.05
    # Project onto the plane across the axis and intersect the two normal lines there.
    def perp(v):
        return v - np.einsum("bi,bi->b", v, a)[:, None] * a
    q0, q1, m0, m1 = perp(p0), perp(p1), perp(n0), perp(n1)
    w = q0 - q1
    aa = np.einsum("bi,bi->b", m0, m0)
    bb = np.einsum("bi,bi->b", m0, m1)
    cc = np.einsum("bi,bi->b", m1, m1)
    dd = np.einsum("bi,bi->b", m0, w)
    ee = np.einsum("bi,bi->b", m1, w)
    den = aa * cc - bb * bb
    good &= den > 1e-6
    den = np.where(good, den, 1.0)
    t = (bb * ee - cc * dd) / den
    s = (aa * ee - bb * dd) / den
    c = 0.5 * ((q0 + t[:, None] * m0) + (q1 + s[:, None] * m1))
    r0 = np.linalg.norm(q0 - c, axis=1)
    r1 = np.linalg.norm(q1 - c, axis=1)
    r = 0.5 * (r0 + r1)
    params = np.concatenate([a, c, r[:, None]], axis=1)
    ok = good & (np.abs(r0 - r1) < eps_m) & (r < r_max_m) & (r > 2 * eps_m)
    dist, cosang = residuals("cylinder", params, p, nrm, batch=True)
    ok &= np.all(np.abs(dist) < eps_m, axis=1) & np.all(cosang >= cos_alpha, axis=1)
    return params, ok


# ----------------------------------------------------------------------------- residuals
def residuals(kind: str, params: np.ndarray, points: np.ndarray, normals: np.ndarray | None,
              batch: bool = False):
    """Signed distances and normal agreement ``|cos|`` of points to shapes.

    Parameters
    ----------
    kind : {"plane", "sphere", "cylinder"}
    params : ndarray (P,) or (C, P) when ``batch``
    points : ndarray (M, 3), or (C, M, 3) when ``batch`` (each shape its own points)
    normals : ndarray like ``points`` or None

    Returns
    -------
    dist : ndarray (M,) or (C, M)
        Signed distance to the surface, metres.
    cosang : ndarray like ``dist`` or None
        ``|n_point . n_surface|`` (1 = parallel).
    """
    prm = np.asarray(params, dtype=np.float64)
    if not batch:
        d, c = residuals(kind, prm[None], np.asarray(points)[None],
                         None if normals is None else np.asarray(normals)[None], batch=True)
        return d[0], (None if c is None else c[0])
    if kind == "plane":
        if prm.shape[0] == 1:  # one shape: BLAS matrix-vector products
            n1 = prm[0, :3]
            dist = (points[0] @ n1 + prm[0, 3])[None]
            cosang = None if normals is None else np.abs(normals[0] @ n1)[None]
            return dist, cosang
        n = prm[:, None, :3]
        dist = np.einsum("cmi,cmi->cm", points, np.broadcast_to(n, points.shape)) + prm[:, 3:4]
        cosang = None if normals is None else np.abs(np.einsum(
            "cmi,cmi->cm", normals, np.broadcast_to(n, normals.shape)))
        return dist, cosang
    if kind == "sphere":
        v = points - prm[:, None, :3]
        rad = np.linalg.norm(v, axis=2)
        dist = rad - prm[:, 3:4]
        cosang = None if normals is None else np.abs(
            np.einsum("cmi,cmi->cm", v, normals)) / np.maximum(rad, _TINY)
        return dist, cosang
    if kind == "cylinder":
        a = prm[:, None, :3]
        v = points - prm[:, None, 3:6]
        radial = v - np.einsum("cmi,cmi->cm", v, np.broadcast_to(a, v.shape))[..., None] * a
        rad = np.linalg.norm(radial, axis=2)
        dist = rad - prm[:, 6:7]
        cosang = None if normals is None else np.abs(
            np.einsum("cmi,cmi->cm", radial, normals)) / np.maximum(rad, _TINY)
        return dist, cosang
    raise ValueError(f"unknown shape kind {kind!r}")


def _outer3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b.T`` for (M, 3) and (C, 3) without BLAS (whose threads cost more than they
    give for an inner dimension of 3): einsum's own loop over a contiguous ``b.T``,
    several times faster than three broadcast products (no (M, C) temporaries)."""
    return np.einsum("ij,jk->ik", a, np.ascontiguousarray(np.asarray(b).T))


def count_compatible(kind: str, params: np.ndarray, points: np.ndarray, normals: np.ndarray,
                     eps_m: float, cos_alpha: float, chunk: int = 32_768) -> np.ndarray:
    """Number of points within ``eps_m`` of each shape whose normal deviates less than alpha.

    Parameters
    ----------
    params : ndarray (C, P)
    points, normals : ndarray (M, 3)
    chunk : int
        Candidates are scored in groups of about ``chunk / M`` (at least one), so that the
        (M, group) temporaries stay in the core's cache: 32k elements (256 kB a float64
        array) score 48 candidates on 3000 points about 1.3 times faster than one group
        of all (the counts do not depend on it).

    Returns
    -------
    counts : ndarray (C,) int
    """
    prm = np.asarray(params, dtype=np.float64)
    m = len(points)
    out = np.zeros(len(prm), dtype=np.int64)
    if m == 0 or len(prm) == 0:
        return out
    if kind == "plane":  # one matrix product for all candidates
        step = max(1, chunk // m)
        # (C, M) products (candidates by rows) against the points' contiguous columns:
        # each candidate's count runs along a contiguous row, 1.1-1.9 times faster than
        # the (M, C) layout.  Every element is the same three products summed in order
        # (einsum's loop for two or more candidates and points, bit for bit the (M, C)
        # one's); a group of one candidate, or a single point, keeps the (M, C) layout
        # (einsum sums those in another order).
        p_t = n_t = None
        for i in range(0, len(prm), step):
            q = prm[i:i + step]
            if len(q) < 2 or m < 2:
                dist = _outer3(points, q[:, :3])  # in place: no (M, C) temporaries
                dist += q[:, 3]
                axis = 0
            else:
                if p_t is None:
                    p_t = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)
                    n_t = np.ascontiguousarray(np.asarray(normals, dtype=np.float64).T)
                dist = np.einsum("kj,ji->ki", q[:, :3], p_t)
                dist += q[:, 3:4]
                axis = 1
            np.abs(dist, out=dist)
            ok = dist < eps_m
            cosang = _outer3(normals, q[:, :3]) if axis == 0 else np.einsum("kj,ji->ki", q[:, :3], n_t)
            np.abs(cosang, out=cosang)
            ok &= cosang >= cos_alpha
            out[i:i + step] = np.count_nonzero(ok, axis=axis)
        return out
    # Spheres and cylinders also by matrix products (|p - c|^2 = |p|^2 - 2 p.c + |c|^2 ...),
    # so that scoring C candidates on M points costs a few (M, C) products.
    pp = np.einsum("ij,ij->i", points, points)[:, None]
    npnt = np.einsum("ij,ij->i", normals, points)[:, None]
    # -2 p (spheres) or 2 p (cylinders): (+-2 p).c is +-2 (p.c) to the last bit (a power
    # of two scales every product and sum exactly), one pass over (M, C) less
    p2 = points * (-2.0 if kind == "sphere" else 2.0)
    step = max(1, chunk // m)
    for i in range(0, len(prm), step):
        q = prm[i:i + step]
        if kind == "sphere":
            c, r = q[:, :3], q[:, 3]
            rad = _outer3(p2, c)  # in place: |p - c| = sqrt(|p|^2 - 2 p.c + |c|^2)
            rad += pp
            rad += np.einsum("ij,ij->i", c, c)
            np.maximum(rad, 0.0, out=rad)
            np.sqrt(rad, out=rad)
            ndv = _outer3(normals, c)  # |n.(p - c)|
            np.subtract(npnt, ndv, out=ndv)
            np.abs(ndv, out=ndv)
            dr = np.subtract(rad, r)  # |rad - r| < eps
            np.abs(dr, out=dr)
            ok = dr < eps_m
            rad *= cos_alpha
            ok &= ndv >= rad
        else:  # in place, in the order of the expressions in the comments (same values)
            a, c, r = q[:, :3], q[:, 3:6], q[:, 6]
            t = _outer3(points, a)  # t = p.a - c.a
            t -= np.einsum("ij,ij->i", c, a)
            v2 = _outer3(p2, c)  # v2 = |p|^2 - 2 p.c + |c|^2
            np.subtract(pp, v2, out=v2)
            v2 += np.einsum("ij,ij->i", c, c)
            rad = t * t  # rad = sqrt(max(v2 - t^2, 0))
            np.subtract(v2, rad, out=rad)
            np.maximum(rad, 0.0, out=rad)
            np.sqrt(rad, out=rad)
            ndr = _outer3(normals, c)  # ndr = |n.p - n.c - t n.a|
            np.subtract(npnt, ndr, out=ndr)
            na = _outer3(normals, a)
            na *= t
            ndr -= na
            np.abs(ndr, out=ndr)
            ok = np.subtract(rad, r, out=v2)  # |rad - r| < eps (v2 no longer needed)
            np.abs(ok, out=ok)
            ok = ok < eps_m
            rad *= cos_alpha
            ok &= ndr >= rad
        out[i:i + step] = np.count_nonzero(ok, axis=0)
    return out


# ----------------------------------------------------------------------------- least squares
@dataclass(frozen=True)
class PlaneLSQ:
    """Least-squares plane: ``normal . x + offset_m = 0``, normal towards the origin."""
    normal: np.ndarray
    offset_m: float
    centroid_m: np.ndarray
    rms_m: float
    n_points: int

    @property
    def params(self) -> np.ndarray:
        return np.append(self.normal, self.offset_m)


@dataclass(frozen=True)
class SphereLSQ:
    """Geometric least-squares sphere with the standard uncertainty of its radius."""
    center_m: np.ndarray
    radius_m: float
    rms_m: float
    radius_sigma_m: float
    n_points: int

    @property
    def params(self) -> np.ndarray:
        return np.append(self.center_m, self.radius_m)


@dataclass(frozen=True)
class CylinderLSQ:
    """Geometric least-squares cylinder; ``point_m`` is the axis point nearest the centroid."""
    axis: np.ndarray
    point_m: np.ndarray
    radius_m: float
    rms_m: float
    radius_sigma_m: float
    n_points: int
    height_m: float

    @property
    def params(self) -> np.ndarray:
        return np.concatenate([self.axis, self.point_m, [self.radius_m]])


def fit_plane(points_m: np.ndarray) -> PlaneLSQ:
    """Total least-squares plane (eigenvectors of the scatter matrix), normal towards the origin.

    The scatter matrix comes from the raw second moments ``p.T @ p`` (one BLAS product,
    no centred copy of the points), shifted to the first point and then to the mean;
    the RMS distance is the square root of its smallest eigenvalue over the count (the
    RMS of the centred points' distances).  The cancellation leaves an RMS floor of
    about ``sqrt(1e-15) |p|`` (0.2 um at 5 m), far below any sensor's noise.
    """
    p = np.asarray(points_m, dtype=np.float64)
    m = len(p)
    if m == 0:
        return PlaneLSQ(np.array([0.0, 0.0, 1.0]), float("nan"), np.full(3, np.nan), float("nan"), 0)
    o = p[0].copy()
    s1 = np.ones(m) @ p - m * o                      # sum of (p - o), BLAS
    s2 = p.T @ p - np.outer(o, s1) - np.outer(s1, o) - m * np.outer(o, o)  # sum of (p - o)(p - o)^T
    return _plane_from_sums(m, s1, s2, o)


def _plane_from_sums(m: int, s1: np.ndarray, s2: np.ndarray, o: np.ndarray) -> PlaneLSQ:
    """The total least-squares plane of ``m`` points from their sums relative to ``o``:
    ``s1`` = sum of ``(p - o)``, ``s2`` = sum of ``(p - o)(p - o)^T`` (metres, m^2)."""
    c_rel = s1 / m
    scatter = s2 - m * np.outer(c_rel, c_rel)
    scatter = 0.5 * (scatter + scatter.T)
    w, v = np.linalg.eigh(scatter)
    n = v[:, 0]
    c = o + c_rel
    d = -float(n @ c)
    if d < 0:
        n, d = -n, -d
    rms = float(np.sqrt(max(w[0], 0.0) / m))
    return PlaneLSQ(n, d, c, rms, m)


def plane_lsq_from_sums(count: int, s1: np.ndarray, s2: np.ndarray, origin_m: np.ndarray) -> PlaneLSQ:
    """:func:`fit_plane` of points known only by their moments.

    Parameters
    ----------
    count : int
        Number of points.
    s1 : ndarray (3,)
        Sum of ``p - origin_m`` (metres).
    s2 : ndarray (3, 3)
        Sum of ``(p - origin_m)(p - origin_m)^T`` (m^2).
    origin_m : ndarray (3,)
        A point near the points (metres; the cancellation in the scatter matrix grows
        with the square of their distance from it).

    Returns
    -------
    PlaneLSQ
        The plane :func:`fit_plane` gives for those points, up to rounding that grows
        with that distance: with the voxel grid's centre as origin, the planes of the
        real scans differ from fit_plane's by up to 2.2e-11 in the parameters (milk.pcd;
        1.4e-11 on caixa.ply); with the centroid ``d`` from the origin and the points'
        mean squared distance ``s`` from the centroid, ``d^2 = 1e4 s`` cost up to
        1.7e-10 in the parameters and 3.5e-7 of the RMS (0.6 x 0.4 m planes, 2 mm
        noise, 3-5000 points; :mod:`perception.ransac` fits on the points beyond that).
    """
    if count <= 0:
        return PlaneLSQ(np.array([0.0, 0.0, 1.0]), float("nan"), np.full(3, np.nan), float("nan"), 0)
    return _plane_from_sums(int(count), np.asarray(s1, dtype=np.float64),
                            np.asarray(s2, dtype=np.float64), np.asarray(origin_m, dtype=np.float64))


def _subsample(p: np.ndarray, n_max: int, rng_seed: int = 0) -> np.ndarray:
    """At most ``n_max`` rows of ``p``, a random choice with a fixed seed (``p`` itself when short)."""
    if len(p) <= n_max:
        return p
    idx = np.random.default_rng(rng_seed).choice(len(p), n_max, replace=False)
    return p[idx]


def _fit_points(points_m, min_rows: int, what: str) -> np.ndarray:
    """``points_m`` as a C-contiguous float64 (N, 3) array with at least ``min_rows``
    finite rows, or a :class:`perception.errors.ParameterError` that says what is wrong
    (the kernels index ``p[i, 2]`` without bounds checks)."""
    from .errors import ParameterError
    p = np.ascontiguousarray(points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError(f"{what}: points must be an (N, 3) array, got shape {p.shape}")
    n_finite = int(np.count_nonzero(np.isfinite(p).all(axis=1)))
    if n_finite < min_rows:
        raise ParameterError(f"{what}: needs at least {min_rows} points with finite "
                             f"coordinates, got {n_finite}")
    return p


def _fit_start(init, size: int, what: str) -> np.ndarray:
    """``init`` as a contiguous float64 vector of ``size`` values, or a ParameterError."""
    from .errors import ParameterError
    x = np.array(init, dtype=np.float64)
    if x.shape != (size,):
        raise ParameterError(f"{what}: init must be a vector of {size} values, got shape {x.shape}")
    return x


def _sphere_algebraic(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (3,) and radius of the linear least-squares sphere ``|p|^2 = 2 p.c + k``
    (``k = r^2 - |c|^2``) of points ``p`` (N, 3), metres: the start of the geometric fit."""
    from . import shape_kernels as K
    c, r = K.sphere_algebraic(np.ascontiguousarray(p, dtype=np.float64))
    return c, float(r)


def fit_sphere(points_m: np.ndarray, init: np.ndarray | None = None, max_points: int = 4000,
               max_radius_m: float = float("inf"),
               finish_below_m: float = float("inf")) -> SphereLSQ:
    """Sphere by algebraic least squares, refined by geometric Gauss-Newton (Levenberg-Marquardt).

    Parameters
    ----------
    points_m : ndarray (N, 3), N >= 4
    init : ndarray (4,) or None
        ``[cx, cy, cz, r]`` start; the algebraic fit when None.
    max_points : int
        The refinement uses a random subsample of at most this many points
        (fixed seed); the radius uncertainty is scaled to all ``N``.
    max_radius_m : float
        The refinement ends once the radius exceeds this (a flat patch's sphere
        grows without bound); the caller rejects such a fit.
    finish_below_m : float
        A fit whose radius is not below this (or not finite) is one the caller rejects:
        it is returned with its centre and radius alone (``rms_m`` and
        ``radius_sigma_m`` NaN), without the residuals of all points and the covariance.

    Raises
    ------
    perception.errors.ParameterError
        ``points_m`` not (N, 3) or with fewer than 4 finite rows; ``init`` not 4 values.
    ValueError
        The residuals are not finite at the start.

    Notes
    -----
    After the subsample, the fit is one compiled call
    (:func:`perception.shape_kernels.fit_sphere`: the Levenberg-Marquardt loop of
    :func:`perception.shape_kernels.levenberg_marquardt`, the RMS over all points, the
    radius uncertainty from the pseudo-inverse of ``J^T J``), the float operations of
    the numpy form in ``tests/_reference.py`` in the same order (the same bits).
    """
    p_all = _fit_points(points_m, 4, "fit_sphere")
    p = _subsample(p_all, max_points)
    if init is None:
        c0, r0 = _sphere_algebraic(p)
        x0 = np.append(c0, r0)
    else:
        x0 = _fit_start(init, 4, "fit_sphere")

    from . import shape_kernels as K
    x, rms, sig, status = K.fit_sphere(np.ascontiguousarray(p), np.ascontiguousarray(p_all),
                                       np.array(x0, dtype=np.float64), float(max_radius_m),
                                       float(finish_below_m))
    if status == 0:
        raise ValueError("least squares: residuals are not finite at the start")
    if status == 1:
        return SphereLSQ(x[:3].copy(), float(x[3]), float("nan"), float("nan"), len(p_all))
    return SphereLSQ(x[:3].copy(), float(x[3]), float(rms), float(sig), len(p_all))


def cylinder_init_from_normals(points_m: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Start values ``[a, p, r]`` of a cylinder: the axis is the direction least present among
    the normals, the axis point and radius from a circle fit across the axis.

    One compiled call (:func:`perception.shape_kernels.cylinder_init`): the normals'
    second moments, their eigenvectors, the algebraic circle fit of the points projected
    across the axis.  ``points_m`` (N, 3) metres with at least 3 finite rows and
    ``normals`` of the same shape, else :class:`perception.errors.ParameterError`.
    """
    from .errors import ParameterError
    p = _fit_points(points_m, 3, "cylinder_init_from_normals")
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    if nrm.shape != p.shape:
        raise ParameterError(f"cylinder_init_from_normals: normals must be of the points' "
                             f"shape {p.shape}, got {nrm.shape}")
    from . import shape_kernels as K
    return K.cylinder_init(p, nrm)


def fit_cylinder(points_m: np.ndarray, init: np.ndarray, max_points: int = 4000,
                 max_radius_m: float = float("inf"),
                 finish_below_m: float = float("inf")) -> CylinderLSQ:
    """Cylinder by geometric least squares on (axis, axis point, radius).

    The residual of a point is its distance from the axis minus the radius (not
    the squared-radius difference), so noise across the surface does not bias the
    radius upwards.

    Parameters
    ----------
    points_m : ndarray (N, 3), N >= 5
    init : ndarray (7,)
        ``[ax, ay, az, px, py, pz, r]`` start (from a RANSAC candidate or
        :func:`cylinder_init_from_normals`).
    max_points : int
        Refinement on a random subsample of at most this many points (fixed seed).
    max_radius_m : float
        The refinement ends once the radius exceeds this; the caller rejects such a fit.
    finish_below_m : float
        A fit whose radius is not below this (or not finite) is one the caller rejects:
        it is returned with its axis, axis point (not moved to the points' middle) and
        radius alone (``rms_m``, ``radius_sigma_m`` and ``height_m`` NaN), without the
        residuals of all points, the covariance and the height percentiles.

    Raises
    ------
    perception.errors.ParameterError
        ``points_m`` not (N, 3) or with fewer than 5 finite rows; ``init`` not 7 values.
    ValueError
        The residuals are not finite at the start.

    Notes
    -----
    The axis is parameterised as a tilt of the start's axis: when the fit turns it more
    than 30 deg from it (a poor start), that frame degenerates and the solve restarts in
    the frame of the current axis (at most three times).  After the subsample, the fit is
    one compiled call (:func:`perception.shape_kernels.fit_cylinder`), the float
    operations of the numpy form in ``tests/_reference.py`` in the same order (the same
    bits); the height is the range between the 0.5th and 99.5th percentiles of the
    points along the axis.
    """
    p_all = _fit_points(points_m, 5, "fit_cylinder")
    p = _subsample(p_all, max_points)
    x0 = _fit_start(init, 7, "fit_cylinder")
    from . import shape_kernels as K
    a, q, r, rms, sig, height, status = K.fit_cylinder(
        np.ascontiguousarray(p), p_all, x0,
        float(max_radius_m), float(finish_below_m), _TILT_TAN2, _HEIGHT_Q[0], _HEIGHT_Q[1])
    if status == 0:
        raise ValueError("least squares: residuals are not finite at the start")
    if status == 1:
        nan = float("nan")
        return CylinderLSQ(a, q, float(r), nan, nan, len(p_all), nan)
    return CylinderLSQ(a, q, float(r), float(rms), float(sig), len(p_all), float(height))


#: The squared tangent of the axis tilt (30 deg) past which :func:`fit_cylinder`'s solve
#: restarts in the frame of the turned axis.
_TILT_TAN2 = float(np.tan(np.radians(30.0)) ** 2)

#: The percentiles of the points along the axis between which a cylinder's height is
#: measured, as fractions (``np.percentile``'s ``q / 100``).
_HEIGHT_Q = tuple(float(f) for f in np.true_divide(np.array([0.5, 99.5]), 100))


# ----------------------------------------------------------------------------- domains
def domain_coords(kind: str, params: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, float | None]:
    """2-D coordinates of points in the shape's surface domain, metres.

    Plane: coordinates in the plane; cylinder: ``(angle * r, height)`` (periodic in the
    first coordinate with period ``2 pi r``); sphere: azimuthal equidistant map about
    the direction from the centre to the points' mean (the visible cap).

    Returns
    -------
    uv : ndarray (M, 2)
    period_m : float or None
        Period of the first coordinate (cylinders), else None.
    """
    prm = np.asarray(params, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if kind == "plane":
        u, v = orthonormal_basis(prm[:3])
        return p @ np.stack([u, v], axis=1), None
    if kind == "cylinder":
        a, q, r = prm[:3], prm[3:6], max(prm[6], _TINY)
        u, v = orthonormal_basis(a)
        w = p - q
        ang = np.arctan2(w @ v, w @ u)
        return np.stack([(ang + np.pi) * r, w @ a], axis=1), 2 * np.pi * r
    if kind == "sphere":
        c, r = prm[:3], max(prm[3], _TINY)
        w = p - c
        pole = w.mean(axis=0)
        pole = pole / max(np.linalg.norm(pole), _TINY)
        u, v = orthonormal_basis(pole)
        wn = w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), _TINY)
        polar = np.arccos(np.clip(wn @ pole, -1, 1))
        az = np.arctan2(wn @ v, wn @ u)
        return np.stack([polar * r * np.cos(az), polar * r * np.sin(az)], axis=1), None
    raise ValueError(f"unknown shape kind {kind!r}")


def largest_component(uv: np.ndarray, cell_m: float, period_m: float | None = None,
                      max_cells: int = 8_000_000) -> np.ndarray:
    """Mask of the points in the largest 8-connected component of the rasterised domain.

    Parameters
    ----------
    uv : ndarray (M, 2)
        Domain coordinates, metres.
    cell_m : float
        Bitmap cell size (the cluster distance beta), metres.
    period_m : float or None
        Period of the first coordinate; components meeting across the seam are joined.
    max_cells : int
        The cell size grows when the bitmap would exceed this many cells.

    Returns
    -------
    mask : ndarray (M,) bool
    """
    import cv2
    m = len(uv)
    if m == 0:
        return np.zeros(0, dtype=bool)
    # the two coordinates as contiguous rows (one transposed copy): the minima, maxima
    # and cell indices below then run on contiguous arrays, several times faster than on
    # the strided columns of (M, 2) rows (the same values)
    u0, u1 = np.ascontiguousarray(np.asarray(uv).T)
    lo = np.array([u0.min(), u1.min()])
    span = np.array([u0.max(), u1.max()]) - lo
    cell = float(cell_m)
    if period_m is not None:
        span = np.array([period_m, span[1]])
        lo = np.array([0.0, lo[1]])
    while (span[0] / cell + 2) * (span[1] / cell + 2) > max_cells:
        cell *= 1.5
    if period_m is not None:
        ncol = max(1, int(np.floor(period_m / cell)))
        col = np.floor(np.mod(u0, period_m) / period_m * ncol).astype(np.int64) % ncol
    else:
        ncol = int(np.floor(span[0] / cell)) + 1
        col = ((u0 - lo[0]) / cell).astype(np.int64)  # >= 0: truncation is floor
    nrow = int(np.floor(span[1] / cell)) + 1
    row = ((u1 - lo[1]) / cell).astype(np.int64)
    # (both >= 0 already: the offsets from the minima, or a modulo; only the top is clipped)
    np.minimum(col, ncol - 1, out=col)
    np.minimum(row, nrow - 1, out=row)
    flat = row * ncol + col
    img = np.zeros((nrow, ncol), dtype=np.uint8)
    img.ravel()[flat] = 1
    nlab, lab = cv2.connectedComponents(img, connectivity=8)
    plab = lab.ravel()[flat]
    if period_m is not None and ncol > 2 and nlab > 2:
        # join labels across the seam (column 0 touches the last column, 8-connected)
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components
        first, last = lab[:, 0], lab[:, -1]
        pairs = []
        for shift in (-1, 0, 1):
            l2 = np.roll(last, shift)
            if shift == -1:
                l2[-1] = 0
            elif shift == 1:
                l2[0] = 0
            ok = (first > 0) & (l2 > 0)
            pairs.append(np.stack([first[ok], l2[ok]], axis=1))
        pr = np.concatenate(pairs) if pairs else np.zeros((0, 2), int)
        if len(pr):
            g = coo_matrix((np.ones(len(pr)), (pr[:, 0], pr[:, 1])), shape=(nlab, nlab))
            _, merged = connected_components(g, directed=False)
            plab = merged[plab] + 1
            plab[lab[row, col] == 0] = 0
    counts = np.bincount(plab, minlength=1)
    counts[0] = 0
    return plab == int(np.argmax(counts))
