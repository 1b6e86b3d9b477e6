"""Compiled kernels of :mod:`perception.shapes`: the Levenberg-Marquardt loop of a cylinder
or a sphere fit, with its residuals and Jacobian, in one call.

The loop is :func:`perception.shapes`'s former numpy form (kept in
``tests/_reference.py``) written out, with the same float operations in the same
order, so that its results are the same bits:

* residuals and Jacobian point by point, each expression as numpy evaluated it
  (numpy's ``einsum("ij,ij->i")`` of a point's three coordinates sums
  ``(x^2 + z^2) + y^2``; ``np.maximum`` keeps a NaN);
* ``J^T J`` as OpenBLAS's ``dsyrk`` (which numpy's ``jac.T @ jac`` calls) sums it on
  this machine's SkylakeX kernel: fused multiply-adds in order along the points,
  in blocks of :data:`GRAM_BLOCK` points (a remainder of up to twice that split in
  two halves, the first rounded up), the blocks' sums added in order;
* ``J^T r``, the dot products and the damped solve through numba's ``np.dot`` and
  ``np.linalg.solve``, which call the same BLAS/LAPACK routines (``dgemv`` with the
  same transposition, ``ddot``, ``dgesv``) as numpy.

On another BLAS kernel numpy's own sums differ in the last bits; the kernel's then
differ from numpy's by as much (``tests/test_shape_kernels.py`` compares them).
"""
from __future__ import annotations

import math

import numpy as np

from .jit import fma, njit

__all__ = ["CYLINDER", "SPHERE", "GRAM_BLOCK", "gram", "levenberg_marquardt"]

#: The two residual models of :func:`levenberg_marquardt`.
CYLINDER = 0
SPHERE = 1

#: Points per block of OpenBLAS's ``J^T J`` sums (its GEMM_Q on SkylakeX).
GRAM_BLOCK = 384

_TINY = 1e-12


@njit
def _npmax(a, b):
    # np.maximum of two floats: a NaN ``a`` stays NaN
    return a if (a >= b or a != a) else b


@njit
def gram(jac):
    """``jac.T @ jac`` of an (M, K) Jacobian, summed as OpenBLAS's ``dsyrk`` sums it.

    Each element is a chain of fused multiply-adds along the points within a
    block, and the blocks' sums are added in order: blocks of :data:`GRAM_BLOCK`
    points while at least twice that many remain, then the rest in one block (up to
    ``GRAM_BLOCK``) or two halves (the first ``(rest + 1) // 2``).

    Parameters
    ----------
    jac : ndarray (M, K) float64, C or Fortran order

    Returns
    -------
    ndarray (K, K)
        Symmetric.
    """
    m, k = jac.shape
    out = np.zeros((k, k))
    acc = np.empty((k, k))
    lo = 0
    while lo < m:
        rest = m - lo
        if rest >= 2 * GRAM_BLOCK:
            n = GRAM_BLOCK
        elif rest > GRAM_BLOCK:
            n = (rest + 1) // 2
        else:
            n = rest
        acc[:, :] = 0.0
        for i in range(lo, lo + n):
            for a in range(k):
                ja = jac[i, a]
                for b in range(a, k):
                    acc[a, b] = fma(ja, jac[i, b], acc[a, b])
        for a in range(k):
            for b in range(a, k):
                out[a, b] += acc[a, b]
        lo += n
    for a in range(k):
        for b in range(a):
            out[a, b] = out[b, a]
    return out


@njit
def _cylinder_residuals(data, x, r, jt):
    # data rows: the points' coordinates px, py, pz in the solve's frame and their
    # squared norms pp; x = (tilt u, tilt v, shift u, shift v, radius).  jt is J^T (5, M).
    px, py, pz, pp = data[0], data[1], data[2], data[3]
    x0, x1, x2, x3, x4 = x[0], x[1], x[2], x[3], x[4]
    nb = math.sqrt(x0 * x0 + x1 * x1 + 1.0)
    a_u, a_v, a_w = x0 / nb, x1 / nb, 1.0 / nb
    shift2 = x2 * x2 + x3 * x3
    minv = -1.0 / nb
    for i in range(px.shape[0]):
        wx = px[i] - x2
        wy = py[i] - x3
        s = wx * a_u + wy * a_v + pz[i] * a_w
        d2 = pp[i] - 2.0 * (x2 * px[i] + x3 * py[i]) + shift2 - s * s
        d = math.sqrt(_npmax(d2, 0.0))
        inv = 1.0 / _npmax(d, _TINY)
        gx = (wx - s * a_u) * inv
        gy = (wy - s * a_v) * inv
        jt[0, i] = (s * gx) * minv
        jt[1, i] = (s * gy) * minv
        jt[2, i] = -gx
        jt[3, i] = -gy
        jt[4, i] = -1.0
        r[i] = d - x4


@njit
def _sphere_residuals(p, x, r, jac):
    # p (M, 3) the points; x = (cx, cy, cz, radius); jac (M, 4)
    c0, c1, c2, rad0 = x[0], x[1], x[2], x[3]
    for i in range(p.shape[0]):
        v0 = p[i, 0] - c0
        v1 = p[i, 1] - c1
        v2 = p[i, 2] - c2
        rad = math.sqrt((v0 * v0 + v2 * v2) + v1 * v1)
        m = -_npmax(rad, _TINY)
        jac[i, 0] = v0 / m
        jac[i, 1] = v1 / m
        jac[i, 2] = v2 / m
        jac[i, 3] = -1.0
        r[i] = rad - rad0


@njit
def _evaluate(kind, data, x, r, jbuf):
    if kind == CYLINDER:
        _cylinder_residuals(data, x, r, jbuf)
    else:
        _sphere_residuals(data, x, r, jbuf)


@njit
def _gram_and_gradient(kind, jbuf, r):
    # the Jacobian's layout as numpy had it: a cylinder's J^T rows (J Fortran order),
    # a sphere's J rows (C order); dgemv transposes accordingly
    if kind == CYLINDER:
        return gram(jbuf.T), np.dot(jbuf, r)
    return gram(jbuf), np.dot(jbuf.T, r)


@njit
def _stop(kind, x, max_radius_m, may_tilt, tan2):
    if kind == CYLINDER:
        return abs(x[4]) > max_radius_m or (may_tilt and x[0] * x[0] + x[1] * x[1] > tan2)
    return abs(x[3]) > max_radius_m


@njit
def _sq(v):
    out = np.empty_like(v)
    for i in range(v.shape[0]):
        out[i] = v[i] * v[i]
    return out


@njit
def levenberg_marquardt(kind, data, x0, max_radius_m, may_tilt, tan2, max_iter, xtol, ftol,
                        sigma_tol):
    """Levenberg-Marquardt of a cylinder or a sphere (see ``shapes._levenberg_marquardt``).

    Parameters
    ----------
    kind : int
        :data:`CYLINDER` or :data:`SPHERE`.
    data : ndarray float64, C order
        A cylinder's (4, M) rows ``px, py, pz, pp`` (points in the solve's frame, metres,
        and their squared norms); a sphere's (M, 3) points, metres.
    x0 : ndarray (5,) or (4,)
        Start parameters.
    max_radius_m : float
        The solve ends after a step past this radius.
    may_tilt : bool
        (Cylinder) the solve also ends after a step tilting the axis's tangent past
        ``sqrt(tan2)``.
    tan2 : float
    max_iter : int
    xtol, ftol, sigma_tol : float

    Returns
    -------
    x : ndarray (K,)
    r : ndarray (M,)
        Residuals at ``x``, metres.
    jbuf : ndarray
        The Jacobian at ``x``: a cylinder's transposed (5, M), a sphere's (M, 4).
    n_eval : int
        Evaluations of the residuals; 0 when they or ``x0`` are not finite at the start.
    """
    k = x0.shape[0]
    m = data.shape[1] if kind == CYLINDER else data.shape[0]
    rb = np.empty((3, m))
    if kind == CYLINDER:
        jb = np.empty((3, k, m))
    else:
        jb = np.empty((3, m, k))
    cur, cand, ait = 0, 1, 2
    x = x0.copy()
    _evaluate(kind, data, x, rb[cur], jb[cur])
    cost = np.dot(rb[cur], rb[cur])
    if not (np.isfinite(cost) and np.all(np.isfinite(x))):
        return x, rb[cur].copy(), jb[cur].copy(), 0
    n_eval = 1
    lam = 1e-3
    prev = np.zeros(k)
    have_prev = False
    for _ in range(max_iter):
        a, g = _gram_and_gradient(kind, jb[cur], rb[cur])
        dg = np.empty(k)
        for i in range(k):
            dg[i] = _npmax(a[i, i], _TINY)
        done = False
        while True:
            damped = a.copy()
            for i in range(k):
                damped[i, i] += lam * dg[i]
            solved = True
            try:
                step = np.linalg.solve(damped, -g)
            except Exception:
                solved = False
                step = g
            if not solved or not np.all(np.isfinite(step)):
                lam *= 10.0
                if lam > 1e12:
                    return x, rb[cur].copy(), jb[cur].copy(), n_eval
                continue
            xn = x + step
            _evaluate(kind, data, xn, rb[cand], jb[cand])
            n_eval += 1
            cn = np.dot(rb[cand], rb[cand])
            if np.isfinite(cn) and cn <= cost:
                sn = math.sqrt(np.dot(dg, _sq(step)))      # the step's scaled length
                small_step = sn <= xtol * (math.sqrt(np.dot(dg, _sq(x))) + xtol)
                small_gain = cost - cn <= ftol * cost
                s2 = cost / max(m - k, 1)
                small_step |= np.dot(np.dot(step, a), step) <= sigma_tol * sigma_tol * s2
                # Aitken's extrapolation of a creeping Gauss-Newton (see the numpy form)
                t = 0.0
                if have_prev and not (small_step or small_gain):
                    sp = math.sqrt(np.dot(dg, _sq(prev)))
                    cosang = np.dot(dg, step * prev) / max(sn * sp, _TINY)
                    rho = sn / max(sp, _TINY)
                    if cosang > 0.9 and 0.3 < rho < 0.99:
                        t = min(rho / (1.0 - rho), 30.0)
                prev = step
                have_prev = True
                if t > 0.0:
                    xt = xn + t * step
                    _evaluate(kind, data, xt, rb[ait], jb[ait])
                    n_eval += 1
                    ct = np.dot(rb[ait], rb[ait])
                    if np.isfinite(ct) and ct < cn:
                        xn, cn = xt, ct
                        cand, ait = ait, cand
                        have_prev = False
                x, cost = xn, cn
                cur, cand = cand, cur
                lam = max(lam * 0.2, 1e-12)
                done = small_step or small_gain or _stop(kind, x, max_radius_m, may_tilt, tan2)
                break
            lam *= 10.0
            if lam > 1e12:
                return x, rb[cur].copy(), jb[cur].copy(), n_eval
        if done:
            break
    return x, rb[cur].copy(), jb[cur].copy(), n_eval
