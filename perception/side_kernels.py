"""Compiled kernels of the face outlines' noise model and side fits (:mod:`perception.fep`).

* :func:`spacing_bound`, :func:`nn_grid` and :func:`spacing_median`: the point
  spacing's bound, bounded nearest-neighbour search and median
  (:func:`perception.fep.point_spacing`; order statistics by radix selection,
  :func:`_select`);
* :func:`fit_sides`: the iterated boundary-band refits of a polygon's sides
  (:func:`perception.fep._fit_sides`);
* :func:`side_top` and :func:`side_rms`: a side's outermost point per bin and their
  RMS about their own line (:func:`perception.fep._side_residual`).

They give the numpy forms' values bit for bit (``tests/_reference.py`` holds those
forms): every float operation is the one numpy did, in the same order.  Where numpy
handed a sum to BLAS (OpenBLAS, numpy's wheel) the kernels sum as that routine does:
``dgemv_t``'s lanes for the side moments (:func:`_moments`), its fused products for a
2-column matrix times a vector (:func:`_dot2`), ``ddot``'s two strided accumulators
(:func:`_ddot`); numpy's pairwise sum where it reduced a 1-D array
(:func:`perception.numeric_kernels.add_reduce`).
Coordinates are plane-frame metres.
"""
from __future__ import annotations

import math

import numpy as np

from .jit import fma, njit
from .numeric_kernels import add_reduce, top_per_bin

#: OpenBLAS dgemv_t's row block (NBMAX of kernel/x86_64/dgemv_t_4.c).
_GEMV_BLOCK = 2048


# ----------------------------------------------------------------------------- BLAS orders
@njit
def _dot2(q0, q1, d0, d1):
    """Row ``(q0, q1)`` of an (N, 2) matrix times the vector ``(d0, d1)`` as numpy's
    ``q @ d`` gives it for N >= 2: OpenBLAS dgemv_t's 2-row tail, the first product fused
    into the second, added to the zeroed output."""
    return 0.0 + fma(q0, d0, q1 * d1)


@njit
def _ddot(x, y):
    """``x @ y`` of two strided float64 vectors (columns of an (N, 2) array) as OpenBLAS
    ddot sums them: two accumulators over groups of four (products 1 + 3 and 2 + 4),
    the remainder fused into the first."""
    n = x.shape[0]
    n1 = n & -4
    t1 = 0.0
    t2 = 0.0
    i = 0
    while i < n1:
        m1 = y[i] * x[i]
        m2 = y[i + 1] * x[i + 1]
        m3 = y[i + 2] * x[i + 2]
        m4 = y[i + 3] * x[i + 3]
        t1 += m1 + m3
        t2 += m2 + m4
        i += 4
    while i < n:
        t1 = fma(y[i], x[i], t1)
        i += 1
    return t1 + t2


@njit
def _moments_block(a, s, f, lo, hi, out):
    """Add one dgemv_t block's sums (elements ``lo:hi``, a multiple of 4 long) of the
    moment rows ``f``, ``a f``, ``s f``, ``a^2 f`` (4 lanes each, lane i % 4, lanes added
    as (0 + 2) + (1 + 3)) and ``s^2 f``, ``a s f`` (2 lanes, lane i % 2) to ``out[0:6]``."""
    c0 = c1 = c2 = c3 = 0.0
    a0 = a1 = a2 = a3 = 0.0
    s0 = s1 = s2 = s3 = 0.0
    p0 = p1 = p2 = p3 = 0.0
    q0 = q1 = 0.0
    r0 = r1 = 0.0
    for i in range(lo, hi, 4):
        f0, f1, f2, f3 = f[i], f[i + 1], f[i + 2], f[i + 3]
        if f0 + f1 + f2 + f3 == 0.0:
            continue                     # four zeros: no lane changes (most of the strip)
        x0, x1, x2, x3 = a[i], a[i + 1], a[i + 2], a[i + 3]
        y0, y1, y2, y3 = s[i], s[i + 1], s[i + 2], s[i + 3]
        c0 += f0
        c1 += f1
        c2 += f2
        c3 += f3
        a0 += x0 * f0
        a1 += x1 * f1
        a2 += x2 * f2
        a3 += x3 * f3
        s0 += y0 * f0
        s1 += y1 * f1
        s2 += y2 * f2
        s3 += y3 * f3
        p0 += (x0 * x0) * f0
        p1 += (x1 * x1) * f1
        p2 += (x2 * x2) * f2
        p3 += (x3 * x3) * f3
        q0 += (y0 * y0) * f0
        q1 += (y1 * y1) * f1
        q0 += (y2 * y2) * f2
        q1 += (y3 * y3) * f3
        r0 += (x0 * y0) * f0
        r1 += (x1 * y1) * f1
        r0 += (x2 * y2) * f2
        r1 += (x3 * y3) * f3
    out[0] += (c0 + c2) + (c1 + c3)
    out[1] += (a0 + a2) + (a1 + a3)
    out[2] += (s0 + s2) + (s1 + s3)
    out[3] += (p0 + p2) + (p1 + p3)
    out[4] += q0 + q1
    out[5] += r0 + r1


@njit
def _moments(a, s, f, out):
    """``mi @ f`` of the moment rows ``mi = (1, a, s, a^2, s^2, a s)`` (N long) and a 0/1
    float mask ``f``, as OpenBLAS dgemv_t sums it (numpy's ``@`` of the (6, N) rows): rows
    0-3 in 4 lanes, rows 4-5 in 2 lanes, per block of 2048 elements (the last one
    shorter, a multiple of 4), the last N % 4 elements one sum per row after the blocks.
    The products with 0 and 1 are exact (and an added zero changes no sum), so the
    lanes' sums are those of the selected elements."""
    n = a.shape[0]
    for j in range(6):
        out[j] = 0.0
    m3 = n & 3
    m1 = n & -4
    m2 = (n & (_GEMV_BLOCK - 1)) - m3
    nb = _GEMV_BLOCK
    start = 0
    while nb == _GEMV_BLOCK:
        m1 -= nb
        if m1 < 0:
            if m2 == 0:
                break
            nb = m2
        _moments_block(a, s, f, start, start + nb, out)
        start += nb
    if m3:
        t = np.zeros(6)
        for i in range(start, start + m3):
            x, y, fi = a[i], s[i], f[i]
            t[0] += fi
            t[1] += x * fi
            t[2] += y * fi
            t[3] += (x * x) * fi
            t[4] += (y * y) * fi
            t[5] += (x * y) * fi
        for j in range(6):
            out[j] += t[j]


# ----------------------------------------------------------------------------- point spacing
@njit
def _select(x, k):
    """The ``k``-th smallest (0-based) of non-negative float64 values (+inf allowed, no
    NaN), by radix selection on their bit patterns (which, read as int64, order the
    non-negative floats as their values): per 11-bit digit from the top, a histogram, the
    digit of rank ``k`` and the values with it.  No comparisons of values, so no
    mispredicted branches, and many equal values (the lattice distances of a depth
    image) cost nothing extra."""
    n = x.shape[0]
    bits = x.view(np.int64)
    idx = np.arange(n)
    hist = np.empty(2048, np.int64)
    m = n
    shift = 53
    while m > 1 and shift >= 0:
        hist[:] = 0
        for i in range(m):
            hist[(bits[idx[i]] >> shift) & 2047] += 1
        b = 0
        while k >= hist[b]:
            k -= hist[b]
            b += 1
        j = 0
        for i in range(m):
            v = idx[i]
            idx[j] = v
            j += ((bits[v] >> shift) & 2047) == b
        m = j
        shift = shift - 11 if shift >= 11 else (0 if shift > 0 else -1)   # 53, 42, .., 9, 0
    return x[idx[0]]


@njit
def spacing_bound(p2, stride, nq):
    """The median (order statistic ``nq // 2``) over the samples ``p2[i * stride]`` of
    their distance to the nearer of the points just before and after them in the array
    (inf for a sample with neither), metres.  (The order statistic of the squared
    distances, then its square root: the same value, the root being monotonic.)"""
    n = p2.shape[0]
    ub = np.empty(nq)
    for i in range(nq):
        si = i * stride
        b = np.inf
        if si + 1 < n:
            dx = p2[si + 1, 0] - p2[si, 0]
            dy = p2[si + 1, 1] - p2[si, 1]
            b = dx * dx + dy * dy
        if i >= 1:
            dx = p2[si, 0] - p2[si - 1, 0]
            dy = p2[si, 1] - p2[si - 1, 1]
            b = min(b, dx * dx + dy * dy)
        ub[i] = b
    return math.sqrt(_select(ub, nq // 2))


@njit
def spacing_median(d, reach):
    """The number of ``d`` at most ``reach``, and the median of ``d`` (``np.median``'s
    value: the middle one, or the mean of the middle two)."""
    n = d.shape[0]
    within = 0
    for v in d:
        within += v <= reach
    h = n // 2
    if n % 2:
        return within, _select(d, h)
    return within, (_select(d, h - 1) + _select(d, h)) / 2.0


@njit
def nn_grid(p2, stride, nq, bound):
    """Distance from each sample ``p2[i * stride]`` to its nearest other point where that
    is at most ``bound``, by a grid of cells of side ``1.001 bound`` (see
    :func:`perception.fep._nn_grid`); ``(d, True)``, or ``(empty, False)`` when the grid
    would have more than ``16 n + 4096`` cells or the samples more than 48 candidates
    each on average, or a coordinate is not finite."""
    n = p2.shape[0]
    fail = np.empty(0)
    cell = bound * 1.001
    inv = 1.0 / cell
    lox = np.inf
    loy = np.inf
    hix = -np.inf
    hiy = -np.inf
    for i in range(n):
        x = p2[i, 0]
        y = p2[i, 1]
        if not (math.isfinite(x) and math.isfinite(y)):
            return fail, False                  # (no cell for it: floor(NaN) is no index)
        lox = min(lox, x)
        loy = min(loy, y)
        hix = max(hix, x)
        hiy = max(hiy, y)
    fx = (hix - lox) * inv
    fy = (hiy - loy) * inv
    lim = 16.0 * n + 4096.0
    if not (fx < lim and fy < lim):             # (also keeps the cell indices in range)
        return fail, False
    ny = math.floor(fy) + 3                     # a free cell on every side
    ncell = (math.floor(fx) + 3) * ny
    if ncell > 16 * n + 4096:
        return fail, False
    key = np.empty(n, np.int64)
    first = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        k = (math.floor((p2[i, 0] - lox) * inv) + 1) * ny + math.floor((p2[i, 1] - loy) * inv) + 1
        key[i] = k
        first[k + 1] += 1
    for c in range(ncell):
        first[c + 1] += first[c]
    # the points by cell (column, row), in array order within a cell
    fill = first[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        k = key[i]
        order[fill[k]] = i
        fill[k] += 1
    # the runs of cells (column - 1 .. column + 1) x (row - 1 .. row + 1)
    total = 0
    for i in range(nq):
        kq = key[i * stride]
        for off in (-ny - 1, -1, ny - 1):
            total += first[kq + off + 3] - first[kq + off]
    if total > 48 * nq:
        return fail, False
    d = np.empty(nq)
    for i in range(nq):
        si = i * stride
        kq = key[si]
        x0 = p2[si, 0]
        y0 = p2[si, 1]
        best = np.inf
        for off in (-ny - 1, -1, ny - 1):
            for j in range(first[kq + off], first[kq + off + 3]):
                c = order[j]
                if c != si:                      # the sample itself (a duplicate counts)
                    dx = p2[c, 0] - x0
                    dy = p2[c, 1] - y0
                    d2 = dx * dx + dy * dy
                    if d2 < best:
                        best = d2
        d[i] = math.sqrt(best)
    return d, True


# ----------------------------------------------------------------------------- side fits
@njit
def fit_sides(p2, c0s, c1s, m0_in, m1_in, w, up):
    """The band refits of :func:`perception.fep._fit_sides` for sides ``c0s[i] -> c1s[i]``
    with end margins ``m0_in``, ``m1_in`` (metres), band ``w`` inside and ``up`` outside.

    Returns
    -------
    dirs, points : (k, 2)
        Each side's line (its chord's direction and start where it has no band).
    counts : (k,) int64
        Band points per side (0: no band of 5 points).
    fit_len : (k,)
        Fitted lengths (the chord's length where no band).
    band_pts : (sum of counts, 2)
        The bands' points, side after side.
    """
    k = c0s.shape[0]
    n = p2.shape[0]
    t = np.empty((k, 2))
    nrm = np.empty((k, 2))
    length = np.empty(k)
    for i in range(k):
        tx = c1s[i, 0] - c0s[i, 0]
        ty = c1s[i, 1] - c0s[i, 1]
        ln = math.sqrt(tx * tx + ty * ty)
        length[i] = ln
        t[i, 0] = tx / max(ln, 1e-15)
        t[i, 1] = ty / max(ln, 1e-15)
        nrm[i, 0] = t[i, 1]
        nrm[i, 1] = -t[i, 0]
    dirs = np.empty((k, 2))
    points = np.empty((k, 2))
    counts = np.zeros(k, np.int64)
    fit_len = np.empty(k)
    bands = np.empty(n, np.int64)                   # band point indices, side after side
    nband = 0
    qx = np.empty(n)
    qy = np.empty(n)
    pid = np.empty(n, np.int64)
    mm = np.empty(6)
    for i in range(k):
        m0 = min(m0_in[i], 0.3 * length[i])
        m1 = min(m1_in[i], 0.3 * length[i])
        margin = 0.5 * (m0 + m1)
        slack = w + 0.02 * length[i]
        s_min = -(1.5 * w + up) - slack
        a_lo, a_hi = m0 - slack, (length[i] - m1) + slack
        t0, t1, n0, n1 = t[i, 0], t[i, 1], nrm[i, 0], nrm[i, 1]
        # the points the refits can reach, in the chord frame: A along t, S along nrm
        nc = 0
        for j in range(n):
            x = p2[j, 0] - c0s[i, 0]
            y = p2[j, 1] - c0s[i, 1]
            s = x * n0 + y * n1
            if s >= s_min:
                a = x * t0 + y * t1
                if a >= a_lo and a <= a_hi:
                    qx[nc] = a
                    qy[nc] = s
                    pid[nc] = j
                    nc += 1
        if nband + nc > bands.shape[0]:          # (a side's band is among its candidates)
            grown = np.empty(max(2 * bands.shape[0], nband + nc), np.int64)
            grown[:nband] = bands[:nband]
            bands = grown
        av = qx[:nc]
        sv = qy[:nc]
        amin, amax = m0, length[i] - m1
        c_, s_, a_, b_ = 1.0, 0.0, 0.0, 0.0
        sel = np.zeros(nc)                       # the band as 0/1 (the moments' mask)
        cur = np.zeros(nc)
        have = False
        for it in range(6):
            off = b_ * c_ - a_ * s_
            changed = 0
            for j in range(nc):
                a = av[j]
                s = sv[j]
                # (the first pass, c = 1, s = a = b = 0, compares A and S themselves)
                ad = a * c_ + s * s_
                sd = (s * c_ - a * s_) - off
                v = (ad >= amin) & (ad <= amax) & (sd >= -w) & (sd <= up)
                fv = 1.0 if v else 0.0
                changed |= fv != cur[j]
                sel[j] = fv
            if have and not changed:
                break                            # the band is stable
            _moments(av, sv, sel, mm)
            if mm[0] < 5:
                break
            cur[:] = sel
            have = True
            n_i = mm[0]
            ma, ms = mm[1] / n_i, mm[2] / n_i
            phi = 0.5 * math.atan2(2.0 * (mm[5] - n_i * ma * ms),
                                   (mm[3] - n_i * ma * ma) - (mm[4] - n_i * ms * ms))
            dc, ds = math.cos(phi), math.sin(phi)
            if dc * c_ + ds * s_ < 0:
                dc, ds = -dc, -ds
            c_, s_ = dc, ds
            a_, b_ = ma - 0.5 * w * s_, ms + 0.5 * w * c_
        if have:
            cnt = 0
            for j in range(nc):
                if cur[j] != 0.0:
                    bands[nband + cnt] = pid[j]
                    cnt += 1
            nband += cnt
            counts[i] = cnt
            dirs[i, 0] = c_ * t0 + s_ * n0
            dirs[i, 1] = c_ * t1 + s_ * n1
            points[i, 0] = (c0s[i, 0] + a_ * t0) + b_ * n0
            points[i, 1] = (c0s[i, 1] + a_ * t1) + b_ * n1
            fit_len[i] = max(length[i] - 2 * margin, 1e-9)
        else:
            dirs[i, 0] = t0
            dirs[i, 1] = t1
            points[i, 0] = c0s[i, 0]
            points[i, 1] = c0s[i, 1]
            fit_len[i] = length[i]
    band_pts = np.empty((nband, 2))
    for j in range(nband):
        band_pts[j, 0] = p2[bands[j], 0]
        band_pts[j, 1] = p2[bands[j], 1]
    return dirs, points, counts, fit_len, band_pts


@njit
def side_top(band_pts, point, d, binw):
    """A side's outermost band point per bin (bins of ``binw`` along the line ``point``,
    ``d``, from the lowest), as (along, outward) coordinates, bins ascending (the first
    point of a bin on ties); their mean and the scatter sums ``sxx, syy, sxy`` about it.
    (:func:`perception.numeric_kernels.top_per_bin`: by a table of the bins, or by a sort
    of the points where the bins outnumber them -- a face of duplicated points has a
    spacing, and so bins, of 1e-9 m.)"""
    m = band_pts.shape[0]
    a = np.empty(m)
    s = np.empty(m)
    for j in range(m):
        q0 = band_pts[j, 0] - point[0]
        q1 = band_pts[j, 1] - point[1]
        a[j] = _dot2(q0, q1, d[0], d[1])
        s[j] = _dot2(q0, q1, d[1], -d[0])
    amin = a.min() if m else 0.0
    b = np.empty(m, np.int64)
    nb = 0
    for j in range(m):
        b[j] = np.int64(np.floor((a[j] - amin) / binw))
        nb = max(nb, b[j] + 1)
    best = top_per_bin(b, s, nb)
    nt = best.shape[0]
    pts = np.empty((nt, 2))
    for r in range(nt):
        pts[r, 0] = a[best[r]]
        pts[r, 1] = s[best[r]]
    mu = np.zeros(2)
    if nt == 0:
        return pts, mu, 0.0, 0.0, 0.0
    s0 = pts[0, 0]
    s1 = pts[0, 1]
    for r in range(1, nt):
        s0 += pts[r, 0]
        s1 += pts[r, 1]
    mu[0] = s0 / nt
    mu[1] = s1 / nt
    qa = np.empty(nt)
    qs = np.empty(nt)
    for r in range(nt):
        qa[r] = pts[r, 0] - mu[0]
        qs[r] = pts[r, 1] - mu[1]
    return pts, mu, _ddot(qa, qa), _ddot(qs, qs), _ddot(qa, qs)


@njit
def side_rms(pts, mu, dd):
    """RMS distance of ``pts`` from the line through ``mu`` along the unit ``dd``."""
    nt = pts.shape[0]
    r2 = np.empty(nt)
    for r in range(nt):
        v = _dot2(pts[r, 0] - mu[0], pts[r, 1] - mu[1], dd[1], -dd[0])
        r2[r] = v * v
    return math.sqrt(add_reduce(r2, 0, r2.shape[0]) / nt)
