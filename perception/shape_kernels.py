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
  ``np.linalg.solve`` (and ``lstsq``, ``eigh``, ``svd`` elsewhere), which call the
  same BLAS/LAPACK routines as numpy (``dgemv`` with the same transposition,
  ``ddot``, ``dgesv``, ``dgelsd``, ``dsyevd``, ``dgesdd``) but through SciPy's
  bindings (``scipy.linalg.cython_blas``/``cython_lapack``): SciPy's own OpenBLAS
  build, not numpy's (here 0.3.30 and 0.3.31, which give the same bits on this
  machine's kernel).

The kernels use numba's numpy error model (a float division by zero gives an
infinity or NaN, as in numpy, and no test in the loop keeps it from vectorising).
On another BLAS kernel, or where SciPy's and numpy's OpenBLAS builds sum differently,
the kernels' results differ from numpy's in the last bits, and a Levenberg-Marquardt
loop may stop an iteration earlier or later (``tests/test_shape_kernels.py`` probes
both and then compares within tolerances).
"""
from __future__ import annotations

import math

import numpy as np

from .jit import fma, njit
from .numeric_kernels import add_reduce

__all__ = ["CYLINDER", "SPHERE", "GRAM_BLOCK", "gram3", "gram4", "gram5", "levenberg_marquardt",
           "orthonormal_basis", "param_sigma", "sphere_algebraic", "cylinder_init",
           "fit_cylinder", "fit_sphere", "segment_stats", "capped_residuals"]

#: The two residual models of :func:`levenberg_marquardt`.
CYLINDER = 0
SPHERE = 1

#: Points per block of OpenBLAS's ``J^T J`` sums (its GEMM_Q on SkylakeX).
GRAM_BLOCK = 384

_TINY = 1e-12
_EPS = np.finfo(np.float64).eps


@njit(error_model="numpy", inline="always")
def _npmax(a, b):
    # np.maximum of two floats: a NaN ``a`` stays NaN
    return a if (a >= b or a != a) else b


@njit(error_model="numpy", inline="always")
def _pymax(a, b):
    # Python's max of two floats: the first unless the second is greater (a NaN first stays)
    return b if b > a else a


@njit(error_model="numpy", inline="always")
def _block(lo, m):
    # the number of points in the J^T J block starting at lo (of m)
    rest = m - lo
    if rest >= 2 * GRAM_BLOCK:
        return GRAM_BLOCK
    if rest > GRAM_BLOCK:
        return (rest + 1) // 2
    return rest


@njit(error_model="numpy")
def gram5(jt):
    """``J.T @ J`` of a (M, 5) Jacobian given as its transpose ``jt`` (5, M), summed as
    OpenBLAS's ``dsyrk`` sums it.

    Each element is a chain of fused multiply-adds along the points within a
    block, and the blocks' sums are added in order: blocks of :data:`GRAM_BLOCK`
    points while at least twice that many remain, then the rest in one block (up to
    ``GRAM_BLOCK``) or two halves (the first ``(rest + 1) // 2``).

    Returns
    -------
    ndarray (5, 5)
        Symmetric.
    """
    m = jt.shape[1]
    j0, j1, j2, j3, j4 = jt[0], jt[1], jt[2], jt[3], jt[4]
    out = np.zeros((5, 5))
    lo = 0
    while lo < m:
        n = _block(lo, m)
        s00 = s01 = s02 = s03 = s04 = s11 = s12 = s13 = s14 = 0.0
        s22 = s23 = s24 = s33 = s34 = s44 = 0.0
        for i in range(lo, lo + n):
            a0, a1, a2, a3, a4 = j0[i], j1[i], j2[i], j3[i], j4[i]
            s00 = fma(a0, a0, s00)
            s01 = fma(a0, a1, s01)
            s02 = fma(a0, a2, s02)
            s03 = fma(a0, a3, s03)
            s04 = fma(a0, a4, s04)
            s11 = fma(a1, a1, s11)
            s12 = fma(a1, a2, s12)
            s13 = fma(a1, a3, s13)
            s14 = fma(a1, a4, s14)
            s22 = fma(a2, a2, s22)
            s23 = fma(a2, a3, s23)
            s24 = fma(a2, a4, s24)
            s33 = fma(a3, a3, s33)
            s34 = fma(a3, a4, s34)
            s44 = fma(a4, a4, s44)
        out[0, 0] += s00
        out[0, 1] += s01
        out[0, 2] += s02
        out[0, 3] += s03
        out[0, 4] += s04
        out[1, 1] += s11
        out[1, 2] += s12
        out[1, 3] += s13
        out[1, 4] += s14
        out[2, 2] += s22
        out[2, 3] += s23
        out[2, 4] += s24
        out[3, 3] += s33
        out[3, 4] += s34
        out[4, 4] += s44
        lo += n
    for a in range(5):
        for b in range(a):
            out[a, b] = out[b, a]
    return out


@njit(error_model="numpy")
def gram4(jac):
    """``jac.T @ jac`` of a (M, 4) Jacobian, summed as :func:`gram5` sums it."""
    m = jac.shape[0]
    out = np.zeros((4, 4))
    lo = 0
    while lo < m:
        n = _block(lo, m)
        s00 = s01 = s02 = s03 = s11 = s12 = s13 = s22 = s23 = s33 = 0.0
        for i in range(lo, lo + n):
            a0, a1, a2, a3 = jac[i, 0], jac[i, 1], jac[i, 2], jac[i, 3]
            s00 = fma(a0, a0, s00)
            s01 = fma(a0, a1, s01)
            s02 = fma(a0, a2, s02)
            s03 = fma(a0, a3, s03)
            s11 = fma(a1, a1, s11)
            s12 = fma(a1, a2, s12)
            s13 = fma(a1, a3, s13)
            s22 = fma(a2, a2, s22)
            s23 = fma(a2, a3, s23)
            s33 = fma(a3, a3, s33)
        out[0, 0] += s00
        out[0, 1] += s01
        out[0, 2] += s02
        out[0, 3] += s03
        out[1, 1] += s11
        out[1, 2] += s12
        out[1, 3] += s13
        out[2, 2] += s22
        out[2, 3] += s23
        out[3, 3] += s33
        lo += n
    for a in range(4):
        for b in range(a):
            out[a, b] = out[b, a]
    return out


@njit(error_model="numpy")
def gram3(a):
    """``a.T @ a`` of (M, 3) rows, summed as :func:`gram5` sums it."""
    m = a.shape[0]
    out = np.zeros((3, 3))
    lo = 0
    while lo < m:
        n = _block(lo, m)
        s00 = s01 = s02 = s11 = s12 = s22 = 0.0
        for i in range(lo, lo + n):
            a0, a1, a2 = a[i, 0], a[i, 1], a[i, 2]
            s00 = fma(a0, a0, s00)
            s01 = fma(a0, a1, s01)
            s02 = fma(a0, a2, s02)
            s11 = fma(a1, a1, s11)
            s12 = fma(a1, a2, s12)
            s22 = fma(a2, a2, s22)
        out[0, 0] += s00
        out[0, 1] += s01
        out[0, 2] += s02
        out[1, 1] += s11
        out[1, 2] += s12
        out[2, 2] += s22
        lo += n
    for i in range(3):
        for j in range(i):
            out[i, j] = out[j, i]
    return out


@njit(error_model="numpy")
def _cylinder_residuals(data, x, r, jt):
    # data rows: the points' coordinates px, py, pz in the solve's frame and their
    # squared norms pp; x = (tilt u, tilt v, shift u, shift v, radius).  jt is J^T (5, M).
    px, py, pz, pp = data[0], data[1], data[2], data[3]
    j0, j1, j2, j3, j4 = jt[0], jt[1], jt[2], jt[3], jt[4]      # (row views: the loop vectorises)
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
        j0[i] = (s * gx) * minv
        j1[i] = (s * gy) * minv
        j2[i] = -gx
        j3[i] = -gy
        j4[i] = -1.0
        r[i] = d - x4


@njit(error_model="numpy")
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


@njit(error_model="numpy", inline="always")
def _evaluate(kind, data, x, r, jbuf):
    if kind == CYLINDER:
        _cylinder_residuals(data, x, r, jbuf)
    else:
        _sphere_residuals(data, x, r, jbuf)


@njit(error_model="numpy", inline="always")
def _gram_and_gradient(kind, jbuf, r):
    # the Jacobian's layout as numpy had it: a cylinder's J^T rows (J Fortran order),
    # a sphere's J rows (C order); dgemv transposes accordingly
    if kind == CYLINDER:
        return gram5(jbuf), np.dot(jbuf, r)
    return gram4(jbuf), np.dot(jbuf.T, r)


@njit(error_model="numpy", inline="always")
def _stop(kind, x, max_radius_m, may_tilt, tan2):
    if kind == CYLINDER:
        return abs(x[4]) > max_radius_m or (may_tilt and x[0] * x[0] + x[1] * x[1] > tan2)
    return abs(x[3]) > max_radius_m


@njit(error_model="numpy", inline="always")
def _sq(v):
    out = np.empty_like(v)
    for i in range(v.shape[0]):
        out[i] = v[i] * v[i]
    return out


# one explicit signature: the fits' calls with constant arguments would otherwise each
# compile a specialisation of their own (numba types constants as literals)
@njit("Tuple((float64[::1], float64[::1], float64[:, ::1], int64))(int64, float64[:, ::1], "
      "float64[::1], float64, boolean, float64, int64, float64, float64, float64)",
      error_model="numpy")
def levenberg_marquardt(kind, data, x0, max_radius_m, may_tilt, tan2, max_iter, xtol, ftol,
                        sigma_tol):
    """Minimise ``|r(x)|^2`` of a cylinder or a sphere by Levenberg-Marquardt on the normal
    equations.

    A few parameters (4-5) and a thousand residuals: the ``k x k`` normal equations
    ``(J^T J + lambda D) dx = -J^T r`` (``D`` the diagonal of ``J^T J``, Marquardt's
    scale invariance, as scipy's ``x_scale="jac"``) cost less than MINPACK's QR of
    ``J``.  Stops when the step is below ``xtol`` relative to ``x`` (scaled by ``D``),
    when the cost falls by less than ``ftol`` relative, when the step is below
    ``sigma_tol`` standard errors (its Mahalanobis length ``sqrt(dx^T J^T J dx / s^2)``,
    ``s^2 = |r|^2 / (m - k)``: parameters that are still creeping along an
    ill-conditioned valley have long been within a fraction of their uncertainty),
    after ``max_iter`` accepted steps, or after a step past ``max_radius_m`` (a
    sphere's radius running away on a flat patch) or, with ``may_tilt``, past the tilt.
    Where successive steps point the same way and shrink by a steady ratio ``rho``
    (Gauss-Newton creeping along such a valley), Aitken's extrapolation tries
    ``rho / (1 - rho)`` more of the step and keeps it when it lowers the cost.

    The cylinder's parameters are the axis tilt ``(x0, x1)`` along the frame's
    ``u, v`` (the axis is ``(a0 + x0 u + x1 v) / |.|``), the axis point's shift
    ``(x2, x3)`` and the radius; with ``w = p - q``, ``s = w.a`` and
    ``rho = w - s a``, the distance ``d = |rho|`` has ``dd/dq = -rho / d`` and
    ``dd/da = -s rho / d``, and as ``rho`` is normal to ``a`` the tilt contributes
    only ``rho_u / |b|``: an analytic Jacobian.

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
                # Aitken's extrapolation of a creeping Gauss-Newton (tests/_reference.py)
                t = 0.0
                if have_prev and not (small_step or small_gain):
                    sp = math.sqrt(np.dot(dg, _sq(prev)))
                    cosang = np.dot(dg, step * prev) / _pymax(sn * sp, _TINY)
                    rho = sn / _pymax(sp, _TINY)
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
                lam = _pymax(lam * 0.2, 1e-12)
                done = small_step or small_gain or _stop(kind, x, max_radius_m, may_tilt, tan2)
                break
            lam *= 10.0
            if lam > 1e12:
                return x, rb[cur].copy(), jb[cur].copy(), n_eval
        if done:
            break
    return x, rb[cur].copy(), jb[cur].copy(), n_eval


# ----------------------------------------------------------------------------- whole fits
@njit(error_model="numpy", inline="always")
def _norm3(v):
    return math.sqrt(np.dot(v, v))                    # np.linalg.norm of a vector: BLAS ddot


@njit(error_model="numpy")
def orthonormal_basis(n):
    """``perception.shapes.orthonormal_basis`` (the same operations)."""
    n0, n1, n2 = n[0], n[1], n[2]
    if abs(n0) < 0.9:
        u = np.array([n1 * 0.0 - n2 * 0.0, n2 * 1.0 - n0 * 0.0, n0 * 0.0 - n1 * 1.0])
    else:
        u = np.array([n1 * 0.0 - n2 * 1.0, n2 * 0.0 - n0 * 0.0, n0 * 1.0 - n1 * 0.0])
    u /= math.sqrt(np.dot(u, u))
    u0, u1, u2 = u[0], u[1], u[2]
    return u, np.array([n1 * u2 - n2 * u1, n2 * u0 - n0 * u2, n0 * u1 - n1 * u0])


@njit(error_model="numpy", inline="always")
def _mean_rows(p):
    # p.mean(axis=0) of (M, 3) rows: numpy adds the rows in order
    s0 = s1 = s2 = 0.0
    for i in range(p.shape[0]):
        s0 += p[i, 0]
        s1 += p[i, 1]
        s2 += p[i, 2]
    m = p.shape[0]
    return np.array([s0 / m, s1 / m, s2 / m])


@njit(error_model="numpy", inline="always")
def _percentile(t, q):
    # np.percentile(t, 100 q, method="linear") of finite values: numpy's index arithmetic
    # and its lerp, on the two order statistics it needs (a partition, not a sort)
    n = t.shape[0]
    virtual = (n - 1) * q
    if virtual >= n - 1:
        prev = nxt = n - 1
        gamma = virtual - (-1.0)
    elif virtual < 0:
        prev = nxt = 0
        gamma = virtual - 0.0
    else:
        f = math.floor(virtual)
        prev = int(f)
        nxt = prev + 1
        gamma = virtual - f
    s = np.partition(t, prev)
    a = s[prev]
    b = a if nxt == prev else np.min(s[prev + 1:])
    diff = b - a
    if gamma >= 0.5:
        return b - diff * (1.0 - gamma)
    return a + diff * gamma


@njit(error_model="numpy")
def sphere_algebraic(p):
    """``perception.shapes._sphere_algebraic``: the linear least squares of
    ``|p|^2 = 2 p.c + (r^2 - |c|^2)`` (LAPACK's ``gelsd`` with numpy's cut-off
    ``eps * max(M, 4)``).  Returns the centre (3,) and the radius, metres."""
    m = p.shape[0]
    a = np.empty((m, 4))
    b = np.empty(m)
    for i in range(m):
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        a[i, 0], a[i, 1], a[i, 2], a[i, 3] = 2 * x, 2 * y, 2 * z, 1.0
        b[i] = (x * x + z * z) + y * y                    # numpy's einsum order
    sol = np.linalg.lstsq(a, b, _EPS * max(m, 4))[0]
    c = sol[:3].copy()
    return c, math.sqrt(_pymax(sol[3] + np.dot(c, c), 0.0))


@njit(error_model="numpy")
def cylinder_init(p, nn):
    """``perception.shapes.cylinder_init_from_normals``: the axis the eigenvector of the
    normals' smallest second moment, the axis point and radius from the circle fit of
    the points across it (``gelsd``, numpy's cut-off).  Returns ``[a, point, r]`` (7,)."""
    _, vec = np.linalg.eigh(gram3(nn))
    a = vec[:, 0].copy()
    u, v = orthonormal_basis(a)
    c = _mean_rows(p)
    w = p - c
    qu = np.dot(w, u)
    qv = np.dot(w, v)
    m = p.shape[0]
    lhs = np.empty((m, 3))
    b = np.empty(m)
    for i in range(m):
        lhs[i, 0], lhs[i, 1], lhs[i, 2] = 2 * qu[i], 2 * qv[i], 1.0
        b[i] = qu[i] * qu[i] + qv[i] * qv[i]
    sol = np.linalg.lstsq(lhs, b, _EPS * max(m, 3))[0]
    c2 = sol[:2].copy()
    r = math.sqrt(_pymax(sol[2] + np.dot(c2, c2), 0.0))
    out = np.empty(7)
    out[:3] = a
    out[3:6] = c + c2[0] * u + c2[1] * v
    out[6] = r
    return out


@njit(error_model="numpy")
def param_sigma(g, res, n_total, index):
    """Standard uncertainty of parameter ``index`` from ``g = J^T J`` at the solution and
    the residuals ``res`` there (of a subsample of ``n_total`` points: the covariance is
    scaled to all), as numpy's ``pinv(J^T J) * s2 * (m / max(n_total, m))`` gives it (its
    SVD, cut-off ``1e-15`` of the largest singular value, and product); NaN when there
    are not more residuals than parameters or the SVD fails."""
    m, k = res.shape[0], g.shape[0]
    if m <= k:
        return np.nan
    s2 = np.dot(res, res) / (m - k)
    try:
        u, sv, vt = np.linalg.svd(g, full_matrices=False)
    except Exception:
        return np.nan
    cutoff = 1e-15 * np.max(sv)
    for j in range(k):
        sv[j] = 1.0 / sv[j] if sv[j] > cutoff else 0.0
    su = np.empty((k, k))
    for j in range(k):
        for i in range(k):
            su[j, i] = sv[j] * u[i, j]
    cov = np.dot(vt.T, su)
    c = (cov[index, index] * s2) * (m / max(n_total, m))
    return math.sqrt(_pymax(c, 0.0))


@njit(error_model="numpy")
def fit_cylinder(p, p_all, init, max_radius_m, finish_below_m, tan2, q_lo, q_hi):
    """``perception.shapes.fit_cylinder`` after its subsample, in one call.

    Parameters
    ----------
    p : ndarray (M, 3)
        The points of the refinement (a subsample of ``p_all``), metres.
    p_all : ndarray (N, 3)
        All points, metres.
    init : ndarray (7,)
    max_radius_m, finish_below_m : float
    tan2 : float
        Squared tangent of the tilt that restarts the solve in the turned axis's frame.
    q_lo, q_hi : float
        The height's percentiles as fractions (numpy's ``q / 100``).

    Returns
    -------
    axis, point : ndarray (3,)
    radius, rms, radius_sigma, height : float
        Metres (``rms``, ``radius_sigma`` and ``height`` NaN when the fit is not finished).
    status : int
        0: the solve's start was not finite; 1: not finished (radius not below
        ``finish_below_m``); 2: finished.
    """
    a0 = init[:3] / _norm3(init[:3])
    cen = _mean_rows(p)
    pt0 = init[3:6].copy()
    r = init[6]
    m = p.shape[0]
    data = np.empty((4, m))
    basis = np.empty((3, 3))
    a = a0
    q = pt0
    res = np.empty(0)
    jt = np.empty((5, 0))
    for frame in range(4):
        may_tilt = frame < 3
        start = pt0 + np.dot(cen - pt0, a0) * a0
        u, v = orthonormal_basis(a0)
        basis[0], basis[1], basis[2] = u, v, a0
        loc = np.dot(basis, (p - start).T)
        for i in range(m):
            data[0, i], data[1, i], data[2, i] = loc[0, i], loc[1, i], loc[2, i]
            data[3, i] = (loc[0, i] * loc[0, i] + loc[1, i] * loc[1, i]) + loc[2, i] * loc[2, i]
        x0 = np.array([0.0, 0.0, 0.0, 0.0, r])
        x, res, jt, n_eval = levenberg_marquardt(CYLINDER, data, x0, max_radius_m, may_tilt,
                                                 tan2, 100, 1e-8, 1e-10, 0.01)
        if n_eval == 0:
            return a0, start, r, np.nan, np.nan, np.nan, 0
        a = a0 + x[0] * u + x[1] * v
        a = a / _norm3(a)
        q = start + x[2] * u + x[3] * v
        r = x[4]
        tilted = may_tilt and x[0] * x[0] + x[1] * x[1] > tan2 and abs(x[4]) <= max_radius_m
        if not tilted:
            break
        a0, pt0 = a, q
    if r < 0:
        r = -r
    if a[1] > 0 or (a[1] == 0 and a[2] > 0):      # axis "up" in the camera frame (y down)
        a = -a
    if not r < finish_below_m:
        return a, q, r, np.nan, np.nan, np.nan, 1
    n = p_all.shape[0]
    w = p_all - q
    t = np.dot(w, a)
    mt = add_reduce(t, 0, t.shape[0]) / n
    q = q + mt * a
    sq = np.empty(n)
    for i in range(n):
        r0 = w[i, 0] - t[i] * a[0]
        r1 = w[i, 1] - t[i] * a[1]
        r2 = w[i, 2] - t[i] * a[2]
        d = math.sqrt((r0 * r0 + r1 * r1) + r2 * r2) - r
        sq[i] = d * d
        t[i] = t[i] - mt
    rms = math.sqrt(add_reduce(sq, 0, sq.shape[0]) / n)
    sig = param_sigma(gram5(jt), res, n, 4)
    height = 0.0
    if n:
        if np.isnan(t).any():                        # numpy's percentile of a NaN is NaN
            height = np.nan
        else:
            height = _percentile(t, q_hi) - _percentile(t, q_lo)
    return a, q, r, rms, sig, height, 2


@njit(error_model="numpy")
def fit_sphere(p, p_all, x0, max_radius_m, finish_below_m):
    """``perception.shapes.fit_sphere`` after its subsample and start, in one call.

    Returns ``x`` (centre and radius, the radius made positive), ``rms`` and
    ``radius_sigma`` (metres; NaN when not finished), and ``status`` as
    :func:`fit_cylinder`'s.
    """
    x, res, jac, n_eval = levenberg_marquardt(SPHERE, p, x0.copy(), max_radius_m, False, 0.0,
                                              100, 1e-8, 1e-10, 0.01)
    if n_eval == 0:
        return x, np.nan, np.nan, 0
    if x[3] < 0:
        x[3] = -x[3]
    if not x[3] < finish_below_m:
        return x, np.nan, np.nan, 1
    n = p_all.shape[0]
    sq = np.empty(n)
    for i in range(n):
        v0 = p_all[i, 0] - x[0]
        v1 = p_all[i, 1] - x[1]
        v2 = p_all[i, 2] - x[2]
        d = math.sqrt((v0 * v0 + v2 * v2) + v1 * v1) - x[3]   # numpy's einsum order
        sq[i] = d * d
    return x, math.sqrt(add_reduce(sq, 0, sq.shape[0]) / n), param_sigma(gram4(jac), res, n, 3), 2


@njit(error_model="numpy")
def segment_stats(p):
    """What :func:`perception.ransac.fit_curved` first asks of a segment's points ``p``
    (M, 3), M >= 2, metres: the eigenvalues of their covariance (``np.cov(p.T)``: the
    rows' mean, the centred points' moments summed as ``dsyrk`` sums them, divided by
    ``M - 1``; LAPACK's ``dsyevd`` as ``np.linalg.eigvalsh``), ascending, m^2; their
    largest coordinate range, metres; and the median of their distances from the
    origin (``np.median`` of the row norms), metres."""
    m = p.shape[0]
    c = _mean_rows(p)
    x = np.empty((m, 3))
    nrm = np.empty(m)
    lo = p[0].copy()
    hi = p[0].copy()
    for i in range(m):
        for j in range(3):
            v = p[i, j]
            x[i, j] = v - c[j]
            lo[j] = min(lo[j], v)
            hi[j] = max(hi[j], v)
        nrm[i] = math.sqrt((p[i, 0] * p[i, 0] + p[i, 1] * p[i, 1]) + p[i, 2] * p[i, 2])
    cov = gram3(x) * (1.0 / (m - 1))
    extent = max(hi[0] - lo[0], max(hi[1] - lo[1], hi[2] - lo[2]))
    h = m // 2
    s = np.partition(nrm, h)                         # the middle order statistics
    med = s[h] if m % 2 else (np.max(s[:h]) + s[h]) / 2.0
    return np.linalg.eigvalsh(cov), extent, med


@njit(error_model="numpy")
def capped_residuals(kind, params, p, cap):
    """Distances of points from a cylinder or a sphere and their squares' sum, each
    square capped at ``cap^2`` (as ``perception.shapes.residuals`` computes the
    distances, and ``np.sum(np.minimum(res ** 2, cap * cap))``).

    Returns ``res (M,)``, metres, and the capped sum, m^2.
    """
    m = p.shape[0]
    res = np.empty(m)
    sq = np.empty(m)
    cap2 = cap * cap
    for i in range(m):
        if kind == CYLINDER:
            v0 = p[i, 0] - params[3]
            v1 = p[i, 1] - params[4]
            v2 = p[i, 2] - params[5]
            t = (v0 * params[0] + v2 * params[2]) + v1 * params[1]   # numpy's einsum order
            r0 = v0 - t * params[0]
            r1 = v1 - t * params[1]
            r2 = v2 - t * params[2]
            d = math.sqrt((r0 * r0 + r1 * r1) + r2 * r2) - params[6]
        else:
            v0 = p[i, 0] - params[0]
            v1 = p[i, 1] - params[1]
            v2 = p[i, 2] - params[2]
            d = math.sqrt((v0 * v0 + v1 * v1) + v2 * v2) - params[3]
        res[i] = d
        d2 = d * d
        sq[i] = d2 if (d2 <= cap2 or d2 != d2) else cap2          # np.minimum keeps a NaN
    return res, add_reduce(sq, 0, sq.shape[0])
