"""Compiled kernels of the face outlines (:mod:`perception.fep`) and their PRST scores
(:mod:`perception.prst`).

Each kernel is the loop form of numpy code that spread over many short-array calls;
it does the same float operations in the same order, so its results are the numpy
forms' bit for bit.  Where numpy reduces with a pairwise sum (``sum``, ``mean``) the
kernels use :func:`_pairwise_sum`, numpy's order of additions.  Transcendental
functions whose numpy (SIMD) forms differ in the last bit from the C library's
(``arctan2``, ``exp``) stay outside the kernels; ``sqrt``, ``cos``, ``sin`` are
correctly rounded or the same library calls in both.
"""
from __future__ import annotations

import math

import numpy as np

from .jit import njit

_TWO_PI = 2.0 * math.pi


@njit
def _block_sum(a, lo, n):
    """numpy's pairwise sum of at most 128 elements ``a[lo:lo + n]``: eight accumulators
    over the blocks of 8, then the rest one by one (fewer than 8: one by one from 0)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    lim = n - (n % 8)
    while i < lim:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit
def _pairwise_sum(a, lo, n):
    """``np.add.reduce(a[lo:lo + n])`` of a float64 array: numpy's pairwise summation
    (blocks of at most 128 by :func:`_block_sum`; above, the sum of the two halves, the
    first a multiple of 8), the same bits.  The halving runs on an explicit stack (numba's
    on-disk cache does not take recursive functions)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    f_lo = np.empty(64, np.int64)          # frames: start, length, left half's sum
    f_n = np.empty(64, np.int64)
    f_left = np.empty(64)
    f_stage = np.zeros(64, np.int64)       # 0: left half pending, 1: right half pending
    top = 0
    f_lo[0], f_n[0] = lo, n
    ret = 0.0
    returning = False
    while True:
        if returning:
            if top < 0:
                return ret
            if f_stage[top] == 0:          # the left half is done: the right one next
                f_left[top] = ret
                f_stage[top] = 1
                h = f_n[top] // 2
                h -= h % 8
                top += 1
                f_lo[top], f_n[top], f_stage[top] = f_lo[top - 1] + h, f_n[top - 1] - h, 0
                returning = False
            else:                          # both halves done
                ret = f_left[top] + ret
                top -= 1
            continue
        m = f_n[top]
        if m <= 128:
            ret = _block_sum(a, f_lo[top], m)
            top -= 1
            returning = True
            continue
        h = m // 2
        h -= h % 8
        f_stage[top] = 0
        top += 1
        f_lo[top], f_n[top], f_stage[top] = f_lo[top - 1], h, 0


@njit
def pairwise_sum(a):
    """``float(np.add.reduce(a))`` of a contiguous 1-D float64 array."""
    return _pairwise_sum(a, 0, a.shape[0])


# ----------------------------------------------------------------------------- PRST scores
@njit
def _mod_2pi_all(x):
    """``prst._mod_2pi`` of a flat array, in place: the shortcut on ``(-2 pi, 4 pi)``,
    Python's (numpy's) float remainder when any value lies outside."""
    inside = True
    for v in x:
        if not (v > -_TWO_PI and v < 2.0 * _TWO_PI):
            inside = False
            break
    for i in range(x.shape[0]):
        v = x[i]
        if inside:
            if v < 0.0:
                v = v + _TWO_PI
            elif v >= _TWO_PI:
                v = v - _TWO_PI
            x[i] = v + 0.0
        else:
            x[i] = v % _TWO_PI


@njit
def _interp_closed(x, theta, r, two_pi, j):
    """``np.interp(x, [*theta, 2 pi], [*r, r[0]])`` at one point (theta increasing), and
    the interval found: ``j`` is a guess (the previous point's interval; the walk from
    it finds the one interval with ``xp[j] <= x < xp[j + 1]``, as numpy's search does)."""
    m = theta.shape[0]
    # xp = theta and then two_pi (index m); fp = r and then r[0]
    if x < theta[0] or x >= two_pi:          # left of the grid: fp[0]; at or right of
        return r[0], j                      # its end: fp[-1] = r[0]
    if j < 0 or j >= m:
        j = 0
    while theta[j] > x:
        j -= 1
    while j + 1 < m and theta[j + 1] <= x:
        j += 1
    xj = theta[j]
    if xj == x:
        return r[j], j
    xj1 = theta[j + 1] if j + 1 < m else two_pi
    fj = r[j]
    fj1 = r[j + 1] if j + 1 < m else r[0]
    slope = (fj1 - fj) / (xj1 - xj)
    v = slope * (x - xj) + fj
    if np.isnan(v):
        v = slope * (x - xj1) + fj1
        if np.isnan(v) and fj == fj1:
            v = fj
    return v, j


@njit
def _iou_rows(r, rm, out, row, lo_buf, hi_buf):
    """Intersection over union of the polar shapes ``r`` and ``rm`` (samples on one grid):
    ``sum min(r, rm)^2 / sum max(r, rm)^2`` (pairwise sums), clipped to [0, 1], into ``out[row]``."""
    m = r.shape[0]
    for i in range(m):
        a, b = r[i], rm[i]
        lo = a if a < b else b
        hi = a if a > b else b
        lo_buf[i] = lo * lo
        hi_buf[i] = hi * hi
    den = _pairwise_sum(hi_buf, 0, m)
    v = _pairwise_sum(lo_buf, 0, m) / (den if den > 1e-300 else 1e-300)
    out[row] = min(max(v, 0.0), 1.0)


@njit
def reflection_scores(theta, r, axes_deg):
    """``prst._reflection_scores_profile``: PRST scores of axes (degrees) for the profile
    ``r`` sampled at ``theta = k 2 pi / M``; on-grid axes by index, others by interpolation."""
    m = r.shape[0]
    na = axes_deg.shape[0]
    r2 = r * r
    total = _pairwise_sum(r2, 0, m)
    out = np.empty(na)
    buf = np.empty(m)
    buf2 = np.empty(m)
    shift = np.empty(na)
    n_off = 0
    for k in range(na):
        shift[k] = 2.0 * (axes_deg[k] % 180.0) * m / 360.0
        if not abs(shift[k] - np.round(shift[k])) < 1e-9:
            n_off += 1
    # the off-grid axes' mirror angles, wrapped together (as one array in numpy)
    refl = np.empty(n_off * m)
    q = 0
    for k in range(na):
        if not abs(shift[k] - np.round(shift[k])) < 1e-9:
            a2 = (2.0 * axes_deg[k]) * (math.pi / 180.0)
            for i in range(m):
                refl[q * m + i] = a2 - theta[i]
            q += 1
    _mod_2pi_all(refl)
    q = 0
    for k in range(na):
        if abs(shift[k] - np.round(shift[k])) < 1e-9:
            # r2[(s - i) mod m]: the window of the reversed, doubled profile
            start = (m - 1 - np.int64(np.round(shift[k]))) % m
            j0 = m - 1 - start             # the mirror of sample i is j0 - i (mod m)
            for i in range(j0 + 1):
                v, w = r2[j0 - i], r2[i]
                buf[i] = v if v < w else w
            for i in range(j0 + 1, m):
                v, w = r2[j0 - i + m], r2[i]
                buf[i] = v if v < w else w
            lo = _pairwise_sum(buf, 0, m)
            den = 2 * total - lo
            v = lo / (den if den > 1e-300 else 1e-300)
            out[k] = min(max(v, 0.0), 1.0)
        else:
            rm = np.empty(m)
            j = 0
            for i in range(m):
                rm[i], j = _interp_closed(refl[q * m + i], theta, r, _TWO_PI, j)
            q += 1
            _iou_rows(r, rm, out, k, buf, buf2)
    return out


@njit
def rotation_scores(theta, r, angles_deg):
    """``prst._rotation_scores_profile``: overlap of the profile with itself turned by each
    angle (degrees), in [0, 1]."""
    m = r.shape[0]
    na = angles_deg.shape[0]
    rot = np.empty(na * m)
    for k in range(na):
        a = angles_deg[k] * (math.pi / 180.0)
        for i in range(m):
            rot[k * m + i] = theta[i] + a
    _mod_2pi_all(rot)
    out = np.empty(na)
    rm = np.empty(m)
    buf, buf2 = np.empty(m), np.empty(m)
    for k in range(na):
        j = 0
        for i in range(m):
            rm[i], j = _interp_closed(rot[k * m + i], theta, r, _TWO_PI, j)
        _iou_rows(r, rm, out, k, buf, buf2)
    return out


@njit
def _scan_peaks(axes, s, known, thr, step_deg):
    """``prst._peaks``: circular local maxima of ``s`` at or above ``thr``, parabola-refined."""
    n = s.shape[0]
    cnt = 0
    idx = np.empty(n, np.int64)
    for i in range(n):
        ip, inx = (i - 1) % n, (i + 1) % n
        if known[i] and known[ip] and known[inx] and s[i] >= s[ip] and s[i] > s[inx] \
                and s[i] >= thr:
            idx[cnt] = i
            cnt += 1
    out_a = np.empty(cnt)
    out_s = np.empty(cnt)
    for q in range(cnt):
        i = idx[q]
        pv, nv = s[(i - 1) % n], s[(i + 1) % n]
        denom = pv - 2 * s[i] + nv
        sh = 0.5 * (pv - nv) / denom if denom < 0 else 0.0
        if np.isnan(sh):
            sh = 0.0
        sh = min(max(sh, -0.5), 0.5)
        a = (axes[i] + sh * step_deg) % 180.0
        if a >= 180.0 - 1e-9:
            a = 0.0
        out_a[q] = a
        out_s[q] = s[i]
    order = np.argsort(out_a, kind="mergesort")
    out_a, out_s = out_a[order], out_s[order]
    for q in range(cnt):
        if abs(out_a[q]) < 1e-9:
            out_a[q] = 0.0
    return out_a, out_s


@njit
def axes_scan(theta, r, thr, margin):
    """``prst._axes_scan`` at the 0.5-degree step on a profile of ``4 k >= 360`` samples:
    accepted axes, their scores, and the lowest and highest 1-degree score."""
    thc = np.ascontiguousarray(theta[::4])
    rc = np.ascontiguousarray(r[::4])
    sc = reflection_scores(thc, rc, np.arange(0.0, 180.0, 1.0))
    n = sc.shape[0]
    want = np.zeros(360, np.bool_)
    imax = int(np.argmax(sc))
    imin = int(np.argmin(sc))
    for i in range(n + 1):
        c = imax if i == n else i
        if i < n and not (sc[i] >= sc[(i - 1) % n] and sc[i] >= sc[(i + 1) % n]
                          and sc[i] >= thr - margin):
            continue
        for o in range(-3, 4):
            want[(2 * c + o) % 360] = True
    for o in (-2, 0, 2):
        want[(2 * imin + o) % 360] = True
    idx = np.flatnonzero(want)
    s = np.full(360, np.nan)
    sv = reflection_scores(theta, r, idx * 0.5)
    for q in range(idx.shape[0]):
        s[idx[q]] = sv[q]
    lo, hi = np.inf, -np.inf
    for i in range(0, 360, 2):
        if want[i]:
            lo = min(lo, s[i])
            hi = max(hi, s[i])
    out_a, out_s = _scan_peaks(np.arange(360) * 0.5, s, want, thr, 0.5)
    return out_a, out_s, lo, hi
