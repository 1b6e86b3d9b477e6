"""Plain reference forms of segmentation helpers, shared by the tests.

The production code keeps one fast path per function; these are the definitions
(or the earlier mask-based forms) that the tests compare it with, bit for bit.
"""
from __future__ import annotations

import cv2
import numpy as np

import perception.edges as edges_mod
import perception.growth as growth_mod


def _label_sums(labels_flat: np.ndarray, weights: np.ndarray, k: int):
    """Count and float64 sum of ``weights`` per label 0..k-1 (labels < 0 ignored).

    Sums per run of equal labels (``np.add.reduceat``), then per label: the
    components' depth sums as segment_depth took them before ``_kept_components``.
    """
    lab = np.asarray(labels_flat)
    if len(lab) == 0 or k == 0:
        return np.zeros(k, np.int64), np.zeros(k)
    starts, run_lab, run_len = growth_mod._label_runs(lab)
    run_sum = np.add.reduceat(np.asarray(weights, np.float64), starts)
    mine = run_lab >= 0
    rl = run_lab[mine]
    cnt = np.bincount(rl, run_len[mine], minlength=k)[:k].astype(np.int64)
    return cnt, np.bincount(rl, run_sum[mine], minlength=k)[:k]


def _blob_labels(rng, shape, k, missing=0.15, sigma=2.0):
    """Label image with runs and blobs (smoothed noise, argmax), -1 on a fraction."""
    f = np.stack([cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), sigma)
                  for _ in range(k)])
    lab = np.argmax(f, axis=0).astype(np.int32)
    hole = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), sigma)
    lab[hole < np.quantile(hole, missing)] = -1
    return lab


def _nearest_whole_image(seg, valid, max_px):
    """_nearest_segment's definition: one distance transform over the whole image."""
    unl = seg < 0
    dist, lab = cv2.distanceTransformWithLabels(unl.view(np.uint8), cv2.DIST_L2, 3,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    ci = np.flatnonzero(valid & unl & (dist <= max_px))
    seg_of_zero = seg[~unl]
    if len(ci) == 0 or len(seg_of_zero) == 0:
        return np.zeros(0, np.int64), np.zeros(0, seg.dtype)
    return ci, seg_of_zero[lab.reshape(-1)[ci] - 1]


def _even_box(mask: np.ndarray):
    """The bounding box (y0, y1, x0, x1) of ``mask`` with its first row and column rounded
    down to even (the box on which Grana's 2 x 2 blocks fall as on the whole image), or
    None for an empty mask."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return None
    y0, x0 = int(ys.min()), int(xs.min())
    return y0 - y0 % 2, int(ys.max()) + 1, x0 - x0 % 2, int(xs.max()) + 1


def _free_yx(free: np.ndarray):
    """Rows and columns (int64, raster order) of the True pixels of ``free``."""
    idx = np.flatnonzero(free)
    return idx // free.shape[1], idx % free.shape[1]


def _leftovers_whole_image(seg, nseg, allowed, chans, focal, noise, p):
    """_leftovers' definition from masks: the blobs of the ``allowed`` unlabelled pixels
    labelled on the whole image (Grana's numbering, one-pixel blobs included)."""
    free = np.ascontiguousarray(allowed & (seg < 0))
    n, lab = edges_mod._cc_labels(free.view(np.uint8))
    if n <= 1:
        return seg, nseg, []
    idx = np.flatnonzero(free)
    return growth_mod._blob_segments(seg, nseg, idx, lab.reshape(-1)[idx] - 1, n - 1, chans, focal,
                             noise, p)


def _complete_masks(pix, labels, r, plane, z, valid, holes, rays, focal, noise, p) -> bool:
    """segment._complete as boolean masks of windows (e8bedf5): the ring, the hole labels,
    depths and rays under it, each big hole's ring as a mask of its widened box (computed
    here on every call, no shared rings)."""
    from perception.normals import effective_sigma_m
    h, w = labels.shape
    ys, xs = np.divmod(pix, w)
    margin = 2
    if ys.min() < margin or xs.min() < margin or ys.max() >= h - margin or xs.max() >= w - margin:
        return False
    ring_px = 3
    y0, y1 = max(ys.min() - ring_px - 1, 0), min(ys.max() + ring_px + 2, h)
    x0, x1 = max(xs.min() - ring_px - 1, 0), min(xs.max() + ring_px + 2, w)
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    m[ys - y0, xs - x0] = 1
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px + 1, 2 * ring_px + 1))
    ring = (cv2.dilate(m, k) > 0) & (m == 0)
    nring = int(ring.sum())
    if nring == 0:
        return True
    hlab, hstats, keep, _ = holes
    hl = keep[hlab[y0:y1, x0:x1][ring]]
    for hid in np.unique(hl[hl > 0]).tolist():
        bx, by, bw, bh = (int(v) for v in hstats[hid, :4])
        hy0, hy1 = max(by - ring_px, 0), min(by + bh + ring_px, h)
        hx0, hx1 = max(bx - ring_px, 0), min(bx + bw + ring_px, w)
        hm = (hlab[hy0:hy1, hx0:hx1] == hid).astype(np.uint8)
        hring = (cv2.dilate(hm, k) > 0) & (hm == 0) & valid[hy0:hy1, hx0:hx1]
        n_hring = int(hring.sum())
        if n_hring > 0 and float((hring & (labels[hy0:hy1, hx0:hx1] == r)).sum()) >= \
                0.8 * float(n_hring):
            return False
    zr = z[y0:y1, x0:x1][ring]
    ok = np.isfinite(zr)
    if rays is None or not ok.any():
        return True
    ray = rays[y0:y1, x0:x1][ring][ok].astype(np.float64)
    denom = ray @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        zp = -plane.offset_m / denom
    zr = zr[ok].astype(np.float64)
    thr = p.jump_sigma * np.sqrt(2.0) * effective_sigma_m(zr, focal, noise) + ring_px * zr / focal
    occl = np.isfinite(zp) & (zp > 0) & (zr < zp - thr)
    return not (int(occl.sum()) >= max(3, int(0.03 * nring)))


# ----------------------------------------------------------------------------- shapes' least squares
# perception.shapes' Levenberg-Marquardt loop and its residual callbacks in their numpy
# form (before perception.shape_kernels compiled them), for the kernel's bit-for-bit tests.
_TINY = 1e-12


def levenberg_marquardt(fun_jac, x0: np.ndarray, max_iter: int = 100, xtol: float = 1e-8,
                        ftol: float = 1e-10, sigma_tol: float = 0.01,
                        stop=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Minimise ``|r(x)|^2`` by Levenberg-Marquardt on the normal equations.

    A few parameters (4-5) and a thousand residuals: the ``k x k`` normal equations
    ``(J^T J + lambda D) dx = -J^T r`` (``D`` the diagonal of ``J^T J``, Marquardt's
    scale invariance, as scipy's ``x_scale="jac"``) cost less than MINPACK's QR of
    ``J`` and its per-call overhead.  Stops when the step is below ``xtol`` relative
    to ``x`` (scaled by ``D``), when the cost falls by less than ``ftol`` relative,
    when the step is below ``sigma_tol`` standard errors (its Mahalanobis length
    ``sqrt(dx^T J^T J dx / s^2)``, ``s^2 = |r|^2 / (m - k)``: parameters that are
    still creeping along an ill-conditioned valley have long been within a
    fraction of their uncertainty), after ``max_iter`` accepted steps, or when
    ``stop(x)`` is true after a step.  Where successive steps point the same way
    and shrink by a steady ratio ``rho`` (Gauss-Newton creeping along such a
    valley), Aitken's extrapolation tries ``rho / (1 - rho)`` more of the step and
    keeps it when it lowers the cost.

    Parameters
    ----------
    fun_jac : callable
        ``x -> (r (m,), J (m, k))``.
    x0 : ndarray (k,)
    max_iter : int
        Largest number of accepted steps.
    xtol, ftol, sigma_tol : float
        Stopping tolerances (relative step, relative cost decrease, step in
        standard errors).
    stop : callable or None
        ``x -> bool``: end early (a sphere's radius running away on a flat patch).

    Returns
    -------
    x : ndarray (k,)
    r, jac : ndarray
        Residuals and Jacobian at ``x``.
    n_eval : int
        Evaluations of ``fun_jac``.

    Raises
    ------
    ValueError
        Non-finite start or residuals there (as scipy's ``least_squares``).
    """
    x = np.asarray(x0, dtype=np.float64).copy()
    r, jac = fun_jac(x)
    cost = float(r @ r)
    if not (np.isfinite(cost) and np.all(np.isfinite(x))):
        raise ValueError("least squares: residuals are not finite at the start")
    n_eval = 1
    lam = 1e-3
    prev = None
    for _ in range(max_iter):
        a = jac.T @ jac
        g = jac.T @ r
        dg = np.maximum(a.diagonal(), _TINY)
        k = len(dg)
        done = False
        while True:
            damped = a.copy()
            damped.flat[::k + 1] += lam * dg
            try:
                step = np.linalg.solve(damped, -g)
            except np.linalg.LinAlgError:
                step = None
            if step is None or not np.all(np.isfinite(step)):
                lam *= 10.0
                if lam > 1e12:
                    return x, r, jac, n_eval
                continue
            xn = x + step
            rn, jn = fun_jac(xn)
            n_eval += 1
            cn = float(rn @ rn)
            if np.isfinite(cn) and cn <= cost:
                sn = float(np.sqrt(dg @ step ** 2))      # the step's scaled length
                small_step = sn <= xtol * (float(np.sqrt(dg @ x ** 2)) + xtol)
                small_gain = cost - cn <= ftol * cost
                s2 = cost / max(len(r) - len(x), 1)
                small_step |= float(step @ a @ step) <= sigma_tol * sigma_tol * s2
                # Along a narrow valley (a short arc's radius against its centre's depth)
                # Gauss-Newton creeps: successive steps point the same way and shrink by
                # a steady ratio rho.  Aitken's extrapolation jumps the geometric tail,
                # rho / (1 - rho) more steps, kept only when it lowers the cost.
                t = 0.0
                if prev is not None and not (small_step or small_gain):
                    sp = float(np.sqrt(dg @ prev ** 2))
                    cosang = float(dg @ (step * prev)) / max(sn * sp, _TINY)
                    rho = sn / max(sp, _TINY)
                    if cosang > 0.9 and 0.3 < rho < 0.99:
                        t = min(rho / (1.0 - rho), 30.0)
                prev = step
                if t > 0.0:
                    xt = xn + t * step
                    rt, jt = fun_jac(xt)
                    n_eval += 1
                    ct = float(rt @ rt)
                    if np.isfinite(ct) and ct < cn:
                        xn, rn, jn, cn = xt, rt, jt, ct
                        prev = None
                x, r, jac, cost = xn, rn, jn, cn
                lam = max(lam * 0.2, 1e-12)
                done = small_step or small_gain or (stop is not None and bool(stop(x)))
                break
            lam *= 10.0
            if lam > 1e12:
                return x, r, jac, n_eval
        if done:
            break
    return x, r, jac, n_eval


def sphere_fun_jac(p: np.ndarray):
    """The sphere fit's residuals and Jacobian ``x -> (r (M,), J (M, 4))`` on points ``p``."""
    def fun_jac(x):
        v = p - x[:3]
        rad = np.sqrt(np.einsum("ij,ij->i", v, v))
        jac = np.empty((len(p), 4))
        m = -np.maximum(rad, _TINY)
        for j in range(3):  # column by column: the same quotients, without a broadcast loop of three
            np.divide(v[:, j], m, out=jac[:, j])
        jac[:, 3] = -1.0
        return rad - x[3], jac
    return fun_jac


def cylinder_fun_jac(px: np.ndarray, py: np.ndarray, pz: np.ndarray, pp: np.ndarray):
    """The cylinder solve's residuals and Jacobian ``x -> (r (M,), J (M, 5))`` on the points'
    coordinates in the solve's frame and their squared norms."""
    def fun_jac(x):
        # The axis is b = (x0, x1, 1), a = b / |b|, and the axis point (x2, x3, 0).
        # With w = p - q, s = w.a and rho = w - s a, the distance d = |rho| has
        # d d / d q = -rho / d and d d / d a = -s rho / d; as rho _|_ a,
        # d a / d x0 = (e_u - a a_u) / |b| contributes only rho_u / |b|: analytic and cheap.
        nb = float(np.sqrt(x[0] * x[0] + x[1] * x[1] + 1.0))
        a_u, a_v, a_w = x[0] / nb, x[1] / nb, 1.0 / nb
        wx = px - x[2]
        wy = py - x[3]
        s = wx * a_u + wy * a_v + pz * a_w
        d2 = pp - 2.0 * (x[2] * px + x[3] * py) + (x[2] * x[2] + x[3] * x[3]) - s * s
        d = np.sqrt(np.maximum(d2, 0.0))
        inv = 1.0 / np.maximum(d, _TINY)
        gx = (wx - s * a_u) * inv
        gy = (wy - s * a_v) * inv
        out = np.empty((5, len(px)))
        np.multiply(s, gx, out=out[0])
        out[0] *= -1.0 / nb
        np.multiply(s, gy, out=out[1])
        out[1] *= -1.0 / nb
        np.negative(gx, out=out[2])
        np.negative(gy, out=out[3])
        out[4] = -1.0
        return d - x[4], out.T
    return fun_jac


def fit_sphere(points_m, init=None, max_points=4000, max_radius_m=float("inf"),
               finish_below_m=float("inf")):
    """perception.shapes.fit_sphere in its numpy form (the loop above)."""
    from perception import shapes as S
    p_all = np.asarray(points_m, dtype=np.float64)
    p = S._subsample(p_all, max_points)
    if init is None:
        c0, r0 = sphere_algebraic(p)
        x0 = np.append(c0, r0)
    else:
        x0 = np.asarray(init, dtype=np.float64)
    x, res, jac, _ = levenberg_marquardt(sphere_fun_jac(p), x0, stop=lambda x: abs(x[3]) > max_radius_m)
    if x[3] < 0:
        x[3] = -x[3]
    if not x[3] < finish_below_m:
        return S.SphereLSQ(x[:3].copy(), float(x[3]), float("nan"), float("nan"), len(p_all))
    v = p_all - x[:3]
    res_all = np.sqrt(np.einsum("ij,ij->i", v, v)) - x[3]
    sig = param_sigma(jac, res, len(p_all), 3)
    return S.SphereLSQ(x[:3].copy(), float(x[3]), float(np.sqrt(np.mean(res_all ** 2))), sig, len(p_all))


def _cylinder_solve(p, a0, pt0, r0, max_radius_m, may_tilt=True):
    from perception import shapes as S
    u, v = S.orthonormal_basis(a0)
    loc = np.ascontiguousarray((np.stack([u, v, a0]) @ (p - pt0).T))
    px, py, pz = loc[0], loc[1], loc[2]
    pp = np.einsum("ij,ij->j", loc, loc)
    tan2 = np.tan(np.radians(30.0)) ** 2

    def stop(x):
        return abs(x[4]) > max_radius_m or (may_tilt and x[0] * x[0] + x[1] * x[1] > tan2)

    x, res, jac, _ = levenberg_marquardt(cylinder_fun_jac(px, py, pz, pp),
                                         np.array([0.0, 0.0, 0.0, 0.0, float(r0)]), stop=stop)
    a = a0 + x[0] * u + x[1] * v
    a = a / np.linalg.norm(a)
    q = pt0 + x[2] * u + x[3] * v
    tilted = may_tilt and x[0] * x[0] + x[1] * x[1] > tan2 and abs(x[4]) <= max_radius_m
    return a, q, float(x[4]), res, jac, bool(tilted)


def fit_cylinder(points_m, init, max_points=4000, max_radius_m=float("inf"),
                 finish_below_m=float("inf")):
    """perception.shapes.fit_cylinder in its numpy form (the loop above)."""
    from perception import shapes as S
    p_all = np.asarray(points_m, dtype=np.float64)
    p = S._subsample(p_all, max_points)
    a0 = np.asarray(init[:3], dtype=np.float64)
    a0 = a0 / np.linalg.norm(a0)
    cen = p.mean(axis=0)
    pt0 = np.asarray(init[3:6], dtype=np.float64)
    r = float(init[6])
    for frame in range(4):
        a, q, r, res, jac, tilted = _cylinder_solve(p, a0, pt0 + ((cen - pt0) @ a0) * a0, r,
                                                    max_radius_m, may_tilt=frame < 3)
        if not tilted:
            break
        a0, pt0 = a, q
    if r < 0:
        r = -r
    if a[1] > 0 or (a[1] == 0 and a[2] > 0):
        a = -a
    if not r < finish_below_m:
        nan = float("nan")
        return S.CylinderLSQ(a, q, float(r), nan, nan, len(p_all), nan)
    w_all = p_all - q
    t_all = w_all @ a
    q = q + np.mean(t_all) * a
    t_all = t_all - np.mean(t_all)
    radial = w_all - (w_all @ a)[:, None] * a
    res_all = np.linalg.norm(radial, axis=1) - r
    sig = param_sigma(jac, res, len(p_all), 4)
    if len(t_all):
        lo, hi = np.percentile(t_all, [0.5, 99.5])
        height = float(hi - lo)
    else:
        height = 0.0
    return S.CylinderLSQ(a, q, float(r), float(np.sqrt(np.mean(res_all ** 2))), sig, len(p_all), height)


def param_sigma(jac: np.ndarray, res: np.ndarray, n_total: int, index: int) -> float:
    """Standard uncertainty of parameter ``index`` from the Jacobian at the solution.

    The Jacobian may be of a subsample of ``len(res)`` of ``n_total`` points; the
    covariance is scaled to all points.
    """
    m, k = jac.shape
    if m <= k:
        return float("nan")
    s2 = float(res @ res) / (m - k)
    try:
        cov = np.linalg.pinv(jac.T @ jac) * s2 * (m / max(n_total, m))
    except np.linalg.LinAlgError:
        return float("nan")
    return float(np.sqrt(max(cov[index, index], 0.0)))


# the algebraic starts of the sphere and cylinder fits in their numpy form
def sphere_algebraic(p: np.ndarray) -> tuple[np.ndarray, float]:
    a = np.concatenate([2 * p, np.ones((len(p), 1))], axis=1)
    b = np.einsum("ij,ij->i", p, p)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:3]
    r = float(np.sqrt(max(sol[3] + c @ c, 0.0)))
    return c, r


def circle_algebraic(q: np.ndarray) -> tuple[np.ndarray, float]:
    a = np.concatenate([2 * q, np.ones((len(q), 1))], axis=1)
    b = np.einsum("ij,ij->i", q, q)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:2]
    return c, float(np.sqrt(max(sol[2] + c @ c, 0.0)))


def cylinder_init_from_normals(points_m: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Start values ``[a, p, r]`` of a cylinder: the axis is the direction least present among
    the normals, the axis point and radius from a circle fit across the axis."""
    from perception.shapes import orthonormal_basis
    p = np.asarray(points_m, dtype=np.float64)
    nn = np.asarray(normals, dtype=np.float64)
    _, vec = np.linalg.eigh(nn.T @ nn)
    a = vec[:, 0]
    u, v = orthonormal_basis(a)
    c = p.mean(axis=0)
    q = np.stack([(p - c) @ u, (p - c) @ v], axis=1)
    c2, r = circle_algebraic(q)
    return np.concatenate([a, c + c2[0] * u + c2[1] * v, [r]])
