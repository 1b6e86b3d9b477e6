"""Compiled kernels of the face outlines (:mod:`perception.fep`) and their PRST scores
(:mod:`perception.prst`).

Each kernel is the loop form of numpy code that spread over many short-array calls;
it does the same float operations in the same order, so its results are the numpy
forms' bit for bit.  Where numpy reduces with a pairwise sum (``sum``, ``mean``) the
kernels use :func:`perception.numeric_kernels.add_reduce`, numpy's order of additions.  Transcendental
functions whose numpy (SIMD) forms differ in the last bit from the C library's
(``arctan2``, ``exp``) stay outside the kernels; ``sqrt``, ``cos``, ``sin`` and
``hypot`` give numpy's values (tested).  Matrix products (BLAS) also stay numpy's.
Two kernels differ from their numpy forms by design, in decisions only: the disc
test's circle fit (normal equations instead of lstsq) and the hull test's distances
(a sum of products instead of a BLAS product).  numba's own ``np.sort``,
``np.argsort``, ``np.median`` and ``np.linalg`` take seconds each to compile, so the
selection, the insertion sort and the 3 x 3 solve are written out here (the stable merge
sort is :func:`perception.numeric_kernels.stable_argsort`).
"""
from __future__ import annotations

import math

import numpy as np

from .jit import njit
from .numeric_kernels import add_reduce, stable_argsort, top_per_bin

_TWO_PI = 2.0 * math.pi


# ----------------------------------------------------------------------------- sorting
# (written out: numba's np.sort, np.argsort, np.median and np.linalg take seconds to compile)
@njit
def _insertion_argsort(key):
    """Stable argsort of a short float64 or int64 array (insertion sort)."""
    n = key.shape[0]
    order = np.arange(n)
    for i in range(1, n):
        o = order[i]
        v = key[o]
        j = i - 1
        while j >= 0 and key[order[j]] > v:
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = o
    return order


@njit
def _select(arr, k):
    """The k-th smallest value of ``arr`` (NaN-free, 0 <= k < len), rearranging ``arr`` in
    place so that ``arr[:k] <= arr[k] <= arr[k + 1:]`` (the median-of-three partitioning
    selection of Numerical Recipes' ``select``)."""
    lo, hi = 0, arr.shape[0] - 1
    while True:
        if hi <= lo + 1:
            if hi == lo + 1 and arr[hi] < arr[lo]:
                arr[lo], arr[hi] = arr[hi], arr[lo]
            return arr[k]
        mid = (lo + hi) >> 1
        arr[mid], arr[lo + 1] = arr[lo + 1], arr[mid]
        if arr[lo] > arr[hi]:
            arr[lo], arr[hi] = arr[hi], arr[lo]
        if arr[lo + 1] > arr[hi]:
            arr[lo + 1], arr[hi] = arr[hi], arr[lo + 1]
        if arr[lo] > arr[lo + 1]:
            arr[lo], arr[lo + 1] = arr[lo + 1], arr[lo]
        i, j = lo + 1, hi
        piv = arr[lo + 1]
        while True:
            i += 1
            while arr[i] < piv:
                i += 1
            j -= 1
            while arr[j] > piv:
                j -= 1
            if j < i:
                break
            arr[i], arr[j] = arr[j], arr[i]
        arr[lo + 1] = arr[j]
        arr[j] = piv
        if j >= k:
            hi = j - 1
        if j <= k:
            lo = i


@njit
def _median_of(x):
    """``np.median`` of a NaN-free 1-D float64 array (at least one element): the middle
    value, or ``(a + b) / 2`` of the middle two; ``x`` is not changed."""
    a = x.copy()
    n = a.shape[0]
    h = n // 2
    v = _select(a, h)
    if n % 2:
        return v
    lower = a[0]                           # the largest of a[:h] (all <= a[h])
    for i in range(1, h):
        if a[i] > lower:
            lower = a[i]
    return (lower + v) / 2.0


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
    _mod_2pi_row(x, inside)


@njit
def _grid_range(theta):
    """The smallest and largest of ``theta``: the ends of the mirror or turned angles
    ``a - theta[i]`` or ``theta[i] + a`` of any axis ``a`` (rounding is monotone, so the
    extreme of those values is the value at the extreme of ``theta``, bit for bit)."""
    lo, hi = np.inf, -np.inf
    for v in theta:
        lo = min(lo, v)
        hi = max(hi, v)
    return lo, hi


@njit
def _mod_2pi_row(x, inside):
    """``prst._mod_2pi`` of one row ``x`` in place, with its range decision ``inside`` (all
    values of all rows in ``(-2 pi, 4 pi)``) made beforehand, once for every row."""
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
def _slopes(theta, r, two_pi):
    """The slopes ``(fp[j+1] - fp[j]) / (xp[j+1] - xp[j])`` of ``[*r, r[0]]`` over
    ``[*theta, 2 pi]`` (numpy's interp computes the same once per call)."""
    m = theta.shape[0]
    out = np.empty(m)
    for j in range(m):
        xj1 = theta[j + 1] if j + 1 < m else two_pi
        fj1 = r[j + 1] if j + 1 < m else r[0]
        out[j] = (fj1 - r[j]) / (xj1 - theta[j])
    return out


@njit
def _interp_row(x, x0, theta, r, slopes, two_pi, out):
    """``np.interp(x[x0:x0 + M], [*theta, 2 pi], [*r, r[0]])`` into ``out`` (M,), theta the
    increasing grid of ``r``: each point's interval ``xp[j] <= x < xp[j + 1]`` (the one
    numpy's search finds) by a walk from a guess ``j ~ x / step``, then numpy's formula
    ``slope (x - xp[j]) + fp[j]`` (an exact grid point: ``fp[j]``), the slopes from
    :func:`_slopes`."""
    m = theta.shape[0]
    inv = m / two_pi
    for i in range(out.shape[0]):
        xi = x[x0 + i]
        if xi < theta[0] or xi >= two_pi:    # left of the grid: fp[0]; at or right of
            out[i] = r[0]                    # its end: fp[-1] = r[0]
            continue
        j = min(max(np.int64(xi * inv), 0), m - 1)
        while theta[j] > xi:
            j -= 1
        while j + 1 < m and theta[j + 1] <= xi:
            j += 1
        xj = theta[j]
        if xj == xi:
            out[i] = r[j]
            continue
        xj1 = theta[j + 1] if j + 1 < m else two_pi
        fj = r[j]
        fj1 = r[j + 1] if j + 1 < m else r[0]
        slope = slopes[j]
        v = slope * (xi - xj) + fj
        if np.isnan(v):
            v = slope * (xi - xj1) + fj1
            if np.isnan(v) and fj == fj1:
                v = fj
        out[i] = v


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
    den = add_reduce(hi_buf, 0, m)
    v = add_reduce(lo_buf, 0, m) / (den if den > 1e-300 else 1e-300)
    out[row] = min(max(v, 0.0), 1.0)


@njit
def reflection_scores(theta, r, axes_deg):
    """``prst._reflection_scores_profile``: PRST scores of axes (degrees) for the profile
    ``r`` sampled at ``theta = k 2 pi / M``; on-grid axes by index, others by interpolation."""
    m = r.shape[0]
    na = axes_deg.shape[0]
    r2 = r * r
    total = add_reduce(r2, 0, m)
    rr = np.empty(2 * m)                  # the reversed profile twice: rr[s + i] = r2[(m-1-s-i) mod m]
    for i in range(m):
        rr[i] = rr[m + i] = r2[m - 1 - i]
    out = np.empty(na)
    buf = np.empty(m)
    buf2 = np.empty(m)
    rm = np.empty(m)
    shift = np.empty(na)
    n_off = 0
    # the off-grid axes' mirror angles are wrapped as if together (one array in numpy,
    # one range decision) but made and scored one axis at a time: the scratch is one row
    # of M values whatever the number of axes
    t_lo, t_hi = _grid_range(theta)
    inside = True
    for k in range(na):
        shift[k] = 2.0 * (axes_deg[k] % 180.0) * m / 360.0
        if not abs(shift[k] - np.round(shift[k])) < 1e-9:
            n_off += 1
            a2 = (2.0 * axes_deg[k]) * (math.pi / 180.0)
            if m and not (a2 - t_hi > -_TWO_PI and a2 - t_lo < 2.0 * _TWO_PI):
                inside = False
    refl = np.empty(m)
    slopes = _slopes(theta, r, _TWO_PI) if n_off else np.zeros(0)
    for k in range(na):
        if abs(shift[k] - np.round(shift[k])) < 1e-9:
            # r2[(s - i) mod m]: the window of the reversed, doubled profile
            start = (m - 1 - np.int64(np.round(shift[k]))) % m
            for i in range(m):
                v, w = rr[start + i], r2[i]
                buf[i] = v if v < w else w
            lo = add_reduce(buf, 0, m)
            den = 2 * total - lo
            v = lo / (den if den > 1e-300 else 1e-300)
            out[k] = min(max(v, 0.0), 1.0)
        else:
            a2 = (2.0 * axes_deg[k]) * (math.pi / 180.0)
            for i in range(m):
                refl[i] = a2 - theta[i]
            _mod_2pi_row(refl, inside)
            _interp_row(refl, 0, theta, r, slopes, _TWO_PI, rm)
            _iou_rows(r, rm, out, k, buf, buf2)
    return out


@njit
def rotation_scores(theta, r, angles_deg):
    """``prst._rotation_scores_profile``: overlap of the profile with itself turned by each
    angle (degrees), in [0, 1]."""
    m = r.shape[0]
    na = angles_deg.shape[0]
    # the turned angles wrapped as if together (one range decision, as numpy's one array)
    # but made one angle at a time: the scratch is one row of M values
    t_lo, t_hi = _grid_range(theta)
    inside = True
    for k in range(na):
        a = angles_deg[k] * (math.pi / 180.0)
        if m and not (t_lo + a > -_TWO_PI and t_hi + a < 2.0 * _TWO_PI):
            inside = False
    rot = np.empty(m)
    slopes = _slopes(theta, r, _TWO_PI)
    out = np.empty(na)
    rm = np.empty(m)
    buf, buf2 = np.empty(m), np.empty(m)
    for k in range(na):
        a = angles_deg[k] * (math.pi / 180.0)
        for i in range(m):
            rot[i] = theta[i] + a
        _mod_2pi_row(rot, inside)
        _interp_row(rot, 0, theta, r, slopes, _TWO_PI, rm)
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
    order = _insertion_argsort(out_a)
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


# ----------------------------------------------------------------------------- boundary bands
@njit
def edge_lines(poly):
    """Unit outward normals (K, 2) and offsets (K,) of the edge lines of a convex CCW
    polygon (H, 2), degenerate edges (normal below 1e-15) left out: a point ``x`` has the
    signed distance ``n . x - offset`` from edge line k (``fep._edge_excess``' set-up);
    and the indices (K,) of the edges' first vertices."""
    h = poly.shape[0]
    nrm = np.empty((h, 2))
    off = np.empty(h)
    kept = np.empty(h, np.int64)
    k = 0
    for i in range(h):
        j = i + 1 if i + 1 < h else 0
        ex = poly[j, 0] - poly[i, 0]
        ey = poly[j, 1] - poly[i, 1]
        nx, ny = ey, -ex
        ln = math.sqrt(nx * nx + ny * ny)
        if ln > 1e-15:
            nx, ny = nx / ln, ny / ln
            nrm[k, 0], nrm[k, 1] = nx, ny
            off[k] = nx * poly[i, 0] + ny * poly[i, 1]
            kept[k] = i
            k += 1
    return nrm[:k].copy(), off[:k].copy(), kept[:k].copy()


@njit
def edge_excess(p, nrm, off):
    """Largest signed distance of each point (N, 2) over the edge lines ``nrm . x = off``
    (from :func:`edge_lines`), metres; ``-inf`` without lines."""
    n = p.shape[0]
    x, y = p[:, 0].copy(), p[:, 1].copy()
    s = np.full(n, -np.inf)
    for k in range(nrm.shape[0]):        # one pass per edge (a vectorised loop)
        nx, ny, ok = nrm[k, 0], nrm[k, 1], off[k]
        for i in range(n):
            t = x[i] * nx + y[i] * ny
            t -= ok
            s[i] = t if t > s[i] else s[i]
    return s


@njit
def band_of_inner(p, s_in, nrm, off, w, g):
    """``fep._outer_points``' band mask with an inner polygon: the points whose excess
    ``s_in`` over it puts them surely in the band (``s_in >= g - w + 1e-9``), and those
    between (``s_in >= -(w + 1e-9)``) whose excess over the hull lines ``nrm, off``
    is at least ``-w``."""
    n = p.shape[0]
    band = np.zeros(n, np.bool_)
    lo, sure = -(w + 1e-9), g - w + 1e-9
    for i in range(n):
        si = s_in[i]
        if si >= sure:
            band[i] = True
        elif si >= lo:
            x, y = p[i, 0], p[i, 1]
            v = -np.inf
            for k in range(nrm.shape[0]):
                t = x * nrm[k, 0] + y * nrm[k, 1]
                t -= off[k]
                if t > v:
                    v = t
            band[i] = v >= -w
    return band


@njit
def median(x):
    """``np.median`` of a NaN-free 1-D float64 array with at least one element (by
    selection: the middle value, or the mean ``(a + b) / 2`` of the middle two)."""
    return _median_of(x)


@njit
def outer_bins(ang, rad, spacing_max_m):
    """``fep._outer_points``' angular bins: the index of the outermost point (largest
    ``rad``) per bin of about two point spacings around the centroid (12 to 2000 bins)."""
    n = rad.shape[0]
    r_med = median(rad) if n else 1.0
    nb_f = 2 * np.pi * r_med / (2.0 * spacing_max_m)
    nb = int(min(max(nb_f, 12.0), 2000.0))
    b = np.empty(n, np.int64)
    for i in range(n):
        k = np.int64(math.floor((ang[i] + np.pi) / (2 * np.pi) * nb))
        b[i] = k % nb
    return top_per_bin(b, rad, nb)


@njit
def _solve3(a, b):
    """Solution of the 3 x 3 system ``a x = b`` (Gaussian elimination, partial pivoting;
    ``a`` and ``b`` are overwritten)."""
    for c in range(3):
        p = c
        for i in range(c + 1, 3):
            if abs(a[i, c]) > abs(a[p, c]):
                p = i
        if p != c:
            for j in range(3):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            b[c], b[p] = b[p], b[c]
        for i in range(c + 1, 3):
            f = a[i, c] / a[c, c]
            for j in range(c, 3):
                a[i, j] -= f * a[c, j]
            b[i] -= f * b[c]
    x2 = b[2] / a[2, 2]
    x1 = (b[1] - a[1, 2] * x2) / a[1, 1]
    x0 = (b[0] - a[0, 1] * x1 - a[0, 2] * x2) / a[0, 0]
    return x0, x1, x2


@njit
def disc_residuals(q, corners):
    """``fep._disc_fits_better``' residuals of the outermost points ``q`` (N, 2): the RMS of
    their signed distances to the polygon ``corners`` about their mean, and the RMS of
    their distances to the algebraic (Kasa) circle fit (normal equations)."""
    n = q.shape[0]
    k = corners.shape[0]
    nrm = np.empty((k, 2))
    off = np.empty(k)
    for i in range(k):
        j = i + 1 if i + 1 < k else 0
        nx, ny = corners[j, 1] - corners[i, 1], -(corners[j, 0] - corners[i, 0])
        ln = max(math.sqrt(nx * nx + ny * ny), 1e-15)
        nrm[i, 0], nrm[i, 1] = nx / ln, ny / ln
        off[i] = nrm[i, 0] * corners[i, 0] + nrm[i, 1] * corners[i, 1]
    d_poly = np.empty(n)
    ata = np.zeros((3, 3))
    atb = np.zeros(3)
    for i in range(n):
        x, y = q[i, 0], q[i, 1]
        v = -np.inf
        for e in range(k):
            t = x * nrm[e, 0] + y * nrm[e, 1] - off[e]
            if t > v:
                v = t
        d_poly[i] = v
        row = (2.0 * x, 2.0 * y, 1.0)
        rhs = x * x + y * y
        for a in range(3):
            atb[a] += row[a] * rhs
            for c in range(3):
                ata[a, c] += row[a] * row[c]
    cx, cy, c0 = _solve3(ata, atb)
    rad = math.sqrt(max(c0 + (cx * cx + cy * cy), 0.0))
    mu = add_reduce(d_poly, 0, n) / n
    dev = np.empty(n)
    dc = np.empty(n)
    for i in range(n):
        dev[i] = (d_poly[i] - mu) ** 2
        r = math.hypot(q[i, 0] - cx, q[i, 1] - cy) - rad
        dc[i] = r * r
    rp = math.sqrt(add_reduce(dev, 0, n) / n)
    rc = math.sqrt(add_reduce(dc, 0, n) / n)
    return rp, rc


# ----------------------------------------------------------------------------- FEP corners
@njit
def _search(a, v, right):
    """``np.searchsorted(a, v, side="right" if right else "left")`` of a sorted array."""
    lo, hi = 0, a.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if (a[mid] <= v) if right else (a[mid] < v):
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit
def corner_windows(seg, t, window_m):
    """``fep._corner_peaks`` after the boundary's segment lengths ``seg`` and turning ``t``
    (M,): the turning summed over arc windows of half-width ``min(window_m, perimeter/4)``,
    the window sums' candidates thinned greedily (strongest first, no two within two
    half-widths), each at the sample nearest its window's turning-weighted centre.
    Returns the candidates' sample indices (ascending) and window sums, radians."""
    m = seg.shape[0]
    perim = add_reduce(seg, 0, m)
    s = np.empty(m)                       # arc position of sample i
    acc = 0.0
    for i in range(m):
        s[i] = acc
        acc += seg[i]
    s3 = np.empty(3 * m)
    t3 = np.empty(3 * m)
    for i in range(m):
        s3[i], s3[m + i], s3[2 * m + i] = s[i] - perim, s[i], s[i] + perim
        t3[i], t3[m + i], t3[2 * m + i] = t[i], t[i], t[i]
    cs = np.empty(3 * m + 1)              # cumulative turning and turning x arc position
    cm = np.empty(3 * m + 1)
    cs[0], cm[0] = 0.0, 0.0
    a1, a2 = 0.0, 0.0
    for i in range(3 * m):
        a1 += t3[i]
        a2 += t3[i] * s3[i]
        cs[i + 1], cm[i + 1] = a1, a2
    h = min(window_m, 0.25 * perim)
    lo = np.empty(m, np.int64)
    hi = np.empty(m, np.int64)
    wsum = np.empty(m)
    for i in range(m):
        lo[i] = _search(s3, s[i] - h, False)
        hi[i] = _search(s3, s[i] + h, True)
        wsum[i] = cs[hi[i]] - cs[lo[i]]
    order = stable_argsort(-wsum)
    taken = np.zeros(m, np.bool_)
    kept_idx = np.empty(m, np.int64)
    kept_str = np.empty(m)
    nk = 0
    for q in range(m):
        i = order[q]
        if not wsum[i] > 1e-6:
            break                          # (sorted: the rest are weaker)
        if taken[i]:
            continue
        centre = (cm[hi[i]] - cm[lo[i]]) / wsum[i]
        c = centre % perim
        k = _search(s, c, False)
        best, bd = 0, np.inf
        for jj in (k - 1, k):
            jm = jj % m
            dj = abs(((s[jm] - centre) + perim / 2) % perim - perim / 2)
            if dj < bd or (dj == bd and jm < best):
                best, bd = jm, dj
        kept_idx[nk] = best
        kept_str[nk] = wsum[i]
        nk += 1
        for off in (-perim, 0.0, perim):
            lo_i = _search(s, s[i] - 2 * h + off, False)
            hi_i = _search(s, s[i] + 2 * h + off, True)
            for j in range(lo_i, hi_i):
                taken[j] = True
    o = _insertion_argsort(kept_idx[:nk])
    return kept_idx[:nk][o], kept_str[:nk][o]


# ----------------------------------------------------------------------------- radial profile
@njit
def radial_inside(a, off, kept):
    """Whether ``prst.radial_profile``'s centre lies strictly inside the polygon ``a``
    (vertices about the centre) with line offsets ``off`` of the edges from vertices
    ``kept``: 3 or more lines, each offset above ``1e-12`` times the largest coordinate
    of those vertices."""
    if off.shape[0] < 3:
        return False
    amax = 0.0
    for i in kept:
        amax = max(amax, abs(a[i, 0]), abs(a[i, 1]))
    for k in range(off.shape[0]):
        if not off[k] > 1e-12 * amax:
            return False
    return True


@njit
def radial_by_edges(va, nrm, off, theta, cos, sin):
    """``prst.radial_profile`` from a centre strictly inside: each ray leaves through the
    one edge whose vertex angles ``va`` (numpy's arctan2 of the edges' first vertices)
    bracket it; distance ``off / (n . (cos, sin))``.  Empty when the vertex angles do not
    increase around the polygon once (the caller then intersects every edge)."""
    k = va.shape[0]
    i0 = 0
    for i in range(1, k):
        if va[i] < va[i0]:
            i0 = i
    order = np.empty(k, np.int64)
    vs = np.empty(k)
    for q in range(k):
        order[q] = (i0 + q) % k
        vs[q] = va[order[q]]
    for q in range(1, k):
        if not vs[q] - vs[q - 1] > 0:
            return np.zeros(0)
    m = theta.shape[0]
    x = np.empty(m)
    for i in range(m):
        x[i] = theta[i] - vs[0]
    _mod_2pi_all(x)
    r = np.empty(m)
    for i in range(m):
        j = _search(vs, x[i] + vs[0], True) - 1
        e = order[j + k if j < 0 else j]
        nd = cos[i] * nrm[e, 0] + sin[i] * nrm[e, 1]
        r[i] = off[e] / nd
    return r


@njit
def strictly_convex_ccw(p):
    """``prst._strictly_convex_ccw``: the points, in order, turn left at every vertex (cross
    products above ``1e-12`` times the largest squared edge coordinate) and their turns
    (``atan2``; the sum compared with 2 pi to 1e-6) wind around once."""
    n = p.shape[0]
    e = np.empty((n, 2))
    scale = 0.0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        e[i, 0], e[i, 1] = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]
        scale = max(scale, abs(e[i, 0]), abs(e[i, 1]))
    scale = scale * scale
    if not scale > 0:
        return False
    turn = np.empty(n)
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        cross = e[i, 0] * e[j, 1] - e[i, 1] * e[j, 0]
        if not cross > 1e-12 * scale:
            return False
        turn[i] = math.atan2(cross, e[i, 0] * e[j, 0] + e[i, 1] * e[j, 1])
    return abs(add_reduce(turn, 0, n) - 2 * np.pi) < 1e-6


# ----------------------------------------------------------------------------- hull candidates
@njit
def octagon_indices(p):
    """``fep._octagon_indices``: the first extreme points (N, 2) along +u, +(u+v), +v,
    -(u-v), -u, -(u+v), -v, +(u-v), consecutive repeats (and a last equal to the first)
    removed."""
    n = p.shape[0]
    # maxima of x, x + y, y and minima of x - y, x, x + y, y and maximum of x - y
    # (argmax/argmin: the first on a tie)
    i0 = i1 = i2 = i3 = i4 = i5 = i6 = i7 = 0
    x, y = p[0, 0], p[0, 1]
    v0, v1, v2, v3 = x, x + y, y, x - y
    v4, v5, v6, v7 = x, x + y, y, x - y
    for i in range(1, n):
        x, y = p[i, 0], p[i, 1]
        s_, d_ = x + y, x - y
        if x > v0:
            v0, i0 = x, i
        if s_ > v1:
            v1, i1 = s_, i
        if y > v2:
            v2, i2 = y, i
        if d_ < v3:
            v3, i3 = d_, i
        if x < v4:
            v4, i4 = x, i
        if s_ < v5:
            v5, i5 = s_, i
        if y < v6:
            v6, i6 = y, i
        if d_ > v7:
            v7, i7 = d_, i
    best = np.array([i0, i1, i2, i3, i4, i5, i6, i7], dtype=np.int64)
    out = np.empty(8, np.int64)
    cnt = 0
    for k in range(8):
        if cnt == 0 or best[k] != out[cnt - 1]:
            out[cnt] = best[k]
            cnt += 1
    if cnt > 1 and out[0] == out[cnt - 1]:
        cnt -= 1
    return out[:cnt].copy()


@njit
def outside_octagon(p, ext):
    """``fep._hull_candidates``' mask: the points (N, 2) outside the polygon of the extreme
    points ``ext`` (beyond ``-1e-9`` of its largest coordinate times the edge length) and
    the extreme points themselves."""
    k = ext.shape[0]
    nrm = np.empty((k, 2))
    off = np.empty(k)
    tk = np.empty(k)
    amax = 0.0
    for q in range(k):
        amax = max(amax, abs(p[ext[q], 0]), abs(p[ext[q], 1]))
    for q in range(k):
        a, b = ext[q], ext[(q + 1) % k]
        ex, ey = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1]
        nrm[q, 0], nrm[q, 1] = ey, -ex
        off[q] = ey * p[a, 0] + (-ex) * p[a, 1]
        tk[q] = -(1e-9 * amax * math.sqrt(ey * ey + ex * ex))
    n = p.shape[0]
    x, y = p[:, 0].copy(), p[:, 1].copy()
    # t > tk as t - tk > 0 (the same test: a difference of floats is 0 only when they are
    # equal), the largest over the edges: one vectorised pass per edge
    mx = np.full(n, -np.inf)
    for q in range(k):
        nx, ny, oq, tq = nrm[q, 0], nrm[q, 1], off[q], tk[q]
        for i in range(n):
            t = x[i] * nx + y[i] * ny
            t -= oq
            t -= tq
            mx[i] = t if t > mx[i] else mx[i]
    out = mx > 0
    for q in range(k):
        out[ext[q]] = True
    return out


# ----------------------------------------------------------------------------- FEP extrema
@njit
def corner_extrema(r, rs, ci):
    """``fep._extrema`` with 3 or more corners (sample indices ``ci``, ascending): per
    corner the largest ``r`` within ``max(1, M // 180)`` samples (the first on a tie), per
    pair of consecutive corners the smallest ``rs`` between them (inclusive, the first);
    both sorted."""
    m = r.shape[0]
    k = ci.shape[0]
    hw = max(1, m // 180)
    imax = np.empty(k, np.int64)
    imin = np.empty(k, np.int64)
    for q in range(k):
        best = (ci[q] - hw) % m
        for o in range(-hw + 1, hw + 1):
            j = (ci[q] + o) % m
            if r[j] > r[best]:
                best = j
        imax[q] = best
        a, b = ci[q], ci[(q + 1) % k]
        n_span = (b - a) % m
        if n_span == 0:
            n_span = m
        best = a % m
        for o in range(1, n_span + 1):
            j = (a + o) % m
            if rs[j] < rs[best]:
                best = j
        imin[q] = best
    return imin[_insertion_argsort(imin)], imax[_insertion_argsort(imax)]


@njit
def rel_std(r, mean):
    """``r.std() / mean`` (numpy's two-pass variance with pairwise sums)."""
    n = r.shape[0]
    mu = add_reduce(r, 0, n) / n
    d = np.empty(n)
    for i in range(n):
        x = r[i] - mu
        d[i] = x * x
    return math.sqrt(add_reduce(d, 0, n) / n) / mean


# ----------------------------------------------------------------------------- side lines
@njit
def corners_of(p, d):
    """``fep._corners_of``: corner i is the intersection of the lines ``p[i-1] + s d[i-1]``
    and ``p[i] + t d[i]`` (their points' midpoint where the lines are parallel)."""
    k = p.shape[0]
    out = np.empty((k, 2))
    for i in range(k):
        j = i - 1 if i > 0 else k - 1
        det = -d[j, 0] * d[i, 1] + d[i, 0] * d[j, 1]
        rx, ry = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1]
        par = abs(det) < 1e-12
        s = (-rx * d[i, 1] + d[i, 0] * ry) / (1.0 if par else det)
        if par:
            out[i, 0], out[i, 1] = 0.5 * (p[j, 0] + p[i, 0]), 0.5 * (p[j, 1] + p[i, 1])
        else:
            out[i, 0], out[i, 1] = p[j, 0] + s * d[j, 0], p[j, 1] + s * d[j, 1]
    return out


@njit
def near_hull(corners, hull, tol_m):
    """``fep._near_hull``: every corner lies within ``tol_m`` outside the hull's edge lines."""
    nrm, off, _ = edge_lines(hull)
    for i in range(corners.shape[0]):
        x, y = corners[i, 0], corners[i, 1]
        v = -np.inf
        for k in range(nrm.shape[0]):
            t = x * nrm[k, 0] + y * nrm[k, 1] - off[k]
            if t > v:
                v = t
        if not v <= tol_m:
            return False
    return True


@njit
def side_sigmas(angles_deg, lengths, counts, perp_var, fit_len, quant_m):
    """``outline_face``'s uncertainties: per side the line offset's and direction's
    standard errors, per corner the angle's (degrees) and per side the length's, metres.
    Returns ``(sig_off, side_sig, ang_sig)``."""
    k = lengths.shape[0]
    sig_off = np.empty(k)
    sig_dir = np.empty(k)
    for i in range(k):
        n_eff = max(counts[i], 1)
        sig_off[i] = math.sqrt(perp_var[i] / n_eff + quant_m ** 2)
        sig_dir[i] = math.sqrt(12.0 * perp_var[i] / n_eff) / fit_len[i]
    ang_sig = np.empty(k)
    prev_err = np.empty(k)
    for i in range(k):
        j = i - 1 if i > 0 else k - 1
        ang_sig[i] = math.hypot(sig_dir[i], sig_dir[j]) * (180.0 / math.pi)
        sin_a = max(math.sin(angles_deg[i] * (math.pi / 180.0)), 0.2)
        prev_err[i] = math.hypot(sig_off[j], sig_dir[j] * lengths[j] / 2) / sin_a
    side_sig = np.empty(k)
    for i in range(k):
        side_sig[i] = math.hypot(prev_err[i], prev_err[(i + 1) % k])
    return sig_off, side_sig, ang_sig


# ----------------------------------------------------------------------------- plane outliers
@njit
def plane_spread(z, dist, want_z):
    """``outline_face``'s robust plane statistics: the median of ``z`` (when ``want_z``,
    else NaN), the absolute deviations of the plane distances ``dist`` from their median,
    and the median of those deviations (``np.median``'s values)."""
    z_med = _median_of(z) if want_z else np.nan
    med = _median_of(dist)
    dev = np.abs(dist - med)
    return z_med, dev, _median_of(dev)


# ----------------------------------------------------------------------------- small geometry
@njit
def turn_parts(d):
    """Cross and dot products of consecutive directions ``d[i-1], d[i]`` (K, 2): the
    arguments of the turn ``arctan2(cross, dot)`` at each corner."""
    k = d.shape[0]
    cross = np.empty(k)
    dot = np.empty(k)
    for i in range(k):
        j = i - 1 if i > 0 else k - 1
        cross[i] = d[j, 0] * d[i, 1] - d[j, 1] * d[i, 0]
        dot[i] = d[j, 0] * d[i, 0] + d[j, 1] * d[i, 1]
    return cross, dot


@njit
def profile_points(r, theta, idx):
    """The points ``r (cos theta, sin theta)`` of samples ``idx`` of a radial profile (K, 2)."""
    k = idx.shape[0]
    out = np.empty((k, 2))
    for q in range(k):
        i = idx[q]
        out[q, 0] = r[i] * math.cos(theta[i])
        out[q, 1] = r[i] * math.sin(theta[i])
    return out


@njit
def perimeter(poly):
    """Perimeter of a closed polygon (H, 2): the pairwise sum of its edge lengths."""
    h = poly.shape[0]
    seg = np.empty(h)
    for i in range(h):
        j = i + 1 if i + 1 < h else 0
        dx, dy = poly[j, 0] - poly[i, 0], poly[j, 1] - poly[i, 1]
        seg[i] = math.sqrt(dx * dx + dy * dy)
    return add_reduce(seg, 0, h)
