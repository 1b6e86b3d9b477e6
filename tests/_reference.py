"""Plain reference forms of segmentation helpers, shared by the tests.

The production code keeps one fast path per function; these are the definitions
(or the earlier mask-based forms) that the tests compare it with, bit for bit.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.spatial import cKDTree

import perception.edges as edges_mod
import perception.growth as growth_mod
from perception.camera import Intrinsics
from perception.fep import (_SPACING_FIRST, _SPACING_QUERIES, _lattice_spacing, _mean, _median,
                            _top_per_bin)
from perception.prst import _row_norms, _vec_norm
from perception.sensor import SensorNoise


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


# ----------------------------------------------------------------------------- fep's noise model and side fits
def fep_tls(p: np.ndarray):
    """fep._tls before side_kernels: mean and unit major axis of 2-D points (numpy, BLAS dots)."""
    mu = np.add.reduce(p, axis=0) / len(p)        # p.mean(axis=0)
    q = p - mu
    sxx = float(q[:, 0] @ q[:, 0])
    syy = float(q[:, 1] @ q[:, 1])
    sxy = float(q[:, 0] @ q[:, 1])
    phi = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return mu, np.array([np.cos(phi), np.sin(phi)])


def fep_nn_grid(p2: np.ndarray, stride: int, nq: int, bound: float):
    """fep._nn_grid before side_kernels (numpy): the samples' nearest-neighbour distances
    up to ``bound`` by a grid of cells sorted by (column, row); None for a loose bound."""
    n = len(p2)
    cell = bound * 1.001
    lo = np.array([p2[:, 0].min(), p2[:, 1].min()])     # (cheaper than min(axis=0))
    g = np.floor((p2 - lo) * (1.0 / cell)).astype(np.int64)
    g += 1                                       # a free cell on every side
    ny = int(g[:, 1].max()) + 2
    ncell = (int(g[:, 0].max()) + 2) * ny
    if ncell > 16 * n + 4096:                  # (so the keys fit in int32)
        return None
    key = g[:, 0] * ny
    key += g[:, 1]
    # a stable sort of the cell keys (a radix sort when they fit in 16 bits)
    order = np.argsort(key.astype(np.uint16 if ncell <= 1 << 16 else np.int32), kind="stable")
    first = np.zeros(ncell + 1, dtype=np.int64)
    np.cumsum(np.bincount(key, minlength=ncell), out=first[1:])
    qi = np.arange(0, nq * stride, stride)
    kq = key.take(qi)
    # the runs of cells (column - 1 .. column + 1) x (row - 1 .. row + 1)
    a = first.take(kq[:, None] + np.array([-ny - 1, -1, ny - 1]))
    b = first.take(kq[:, None] + np.array([-ny + 2, 2, ny + 2]))
    lens = (b - a).ravel()
    total = int(lens.sum())
    if total > 48 * nq:
        return None
    ends = np.cumsum(lens)
    pos = np.arange(total) - np.repeat(ends - lens - a.ravel(), lens)
    cand = order.take(pos)
    per = lens.reshape(nq, 3).sum(axis=1)        # candidates per sample, its own point among them
    own = np.repeat(qi, per)
    x, y = p2[:, 0], p2[:, 1]
    dx = x.take(cand) - x.take(own)
    dy = y.take(cand) - y.take(own)
    d2 = dx * dx
    d2 += dy * dy
    d2[cand == own] = np.inf                     # the sample itself (a duplicate counts)
    return np.sqrt(np.minimum.reduceat(d2, ends[2::3] - per))


def fep_point_spacing(p2: np.ndarray, hint_m: float | None = None) -> float:
    """fep.point_spacing before side_kernels (numpy bound, numpy grid search, k-d tree)."""
    p2 = np.asarray(p2, dtype=np.float64)
    n = len(p2)
    if n < 2:
        return 1e-9
    stride = max(1, n // _SPACING_QUERIES)
    q = p2[::stride]
    nq = len(q)
    # distance of sample i (point i * stride) to point i * stride + 1 and to point i * stride - 1
    nxt = p2[1::stride]
    dv = nxt - q[:len(nxt)]
    ub = np.full(nq, np.inf)
    ub[:len(nxt)] = _row_norms(dv)
    prv = p2[stride - 1::stride][:nq - 1]
    dv = q[1:len(prv) + 1] - prv
    np.minimum(ub[1:len(prv) + 1], _row_norms(dv), out=ub[1:len(prv) + 1])
    h = nq // 2
    bound = float(np.partition(ub, h)[h])
    if np.isfinite(bound) and bound > 0:
        # first a search limited to 0.6 b (a third of the candidates) or to the hint: its
        # distances up to there are exact and the others larger, so when more than half of
        # the samples lie within it of a neighbour the middle order statistics are exact
        hint = float(hint_m) if hint_m is not None else float("nan")
        small = min(hint, bound) if hint > 0.0 else _SPACING_FIRST * bound
        d = fep_nn_grid(p2, stride, nq, small)
        if small < bound and (d is None or np.count_nonzero(d <= small) <= h):
            d = fep_nn_grid(p2, stride, nq, bound)
        if d is None:
            tree = cKDTree(p2, balanced_tree=False, compact_nodes=False, leafsize=32)
            d = tree.query(q, k=2, distance_upper_bound=bound * (1.0 + 1e-9))[0][:, 1]
        med = _median(d)
        if np.isfinite(med):
            return med
    tree = cKDTree(p2, balanced_tree=False, compact_nodes=False, leafsize=32)  # faster build, same queries
    d, _ = tree.query(q, k=2)
    return float(np.median(d[:, 1]))


def fep_fit_sides(p2, c0s, c1s, nz, margins=None) -> list:
    """fep._fit_sides before side_kernels: the per-side band refits with numpy masks and
    the moments as one BLAS matrix-vector product per iteration."""
    c0s = np.asarray(c0s, dtype=np.float64)
    c1s = np.asarray(c1s, dtype=np.float64)
    k = len(c0s)
    w = nz.band_m
    up = 3.0 * nz.sigma_m + nz.spacing_max_m
    tv = c1s - c0s
    length = _row_norms(tv)
    t = tv / np.maximum(length, 1e-15)[:, None]
    nrm = np.stack([t[:, 1], -t[:, 0]], axis=1)
    if margins is None:
        m0 = m1 = np.full(k, 1.5 * w)
    else:
        m0, m1 = (np.asarray(m, dtype=np.float64) for m in margins)
    m0 = np.minimum(m0, 0.3 * length)
    m1 = np.minimum(m1, 0.3 * length)
    margin = 0.5 * (m0 + m1)
    # the points each side's refits can reach: along the side (a little beyond its ends,
    # for the line's turn) and not deeper inside than one and a half bands (the line
    # moves out from the chord between the corners towards the edge)
    x, y = np.ascontiguousarray(p2[:, 0]), np.ascontiguousarray(p2[:, 1])
    slack = w + 0.02 * length
    s_min = -(1.5 * w + up) - slack
    a_lo, a_hi = m0 - slack, (length - m1) + slack
    cd, sd_, pa, ps = np.ones(k), np.zeros(k), np.zeros(k), np.zeros(k)
    band_idx = [None] * k
    qx, qy, tmp = np.empty(len(x)), np.empty(len(x)), np.empty(len(x))
    for i in range(k):
        # side i alone, in its chord frame: A along t, S along nrm (from c0); the
        # current line has direction cd t + sd nrm and normal -sd t + cd nrm, through
        # (pa, ps).  The reachable points first by S (one pass over all points), then
        # by A on those only (each value is the same product sum as over all points)
        np.subtract(x, c0s[i, 0], out=qx)
        np.subtract(y, c0s[i, 1], out=qy)
        s_full = np.multiply(qx, nrm[i, 0])
        s_full += np.multiply(qy, nrm[i, 1], out=tmp)
        cand = np.flatnonzero(s_full >= s_min[i])
        qxc, qyc = qx.take(cand), qy.take(cand)
        a_c = qxc * t[i, 0]
        a_c += np.multiply(qyc, t[i, 1], out=qyc)
        ok = a_c >= a_lo[i]
        ok &= a_c <= a_hi[i]
        pid = np.compress(ok, cand)
        # the moment rows 1, A, S, A^2, S^2, A S of the side's reachable points
        mi = np.empty((6, len(pid)))
        mi[0] = 1.0
        Ai = np.compress(ok, a_c, out=mi[1])
        Si = s_full.take(pid, out=mi[2])
        np.multiply(Ai, Ai, out=mi[3])
        np.multiply(Si, Si, out=mi[4])
        np.multiply(Ai, Si, out=mi[5])
        amin, amax = float(m0[i]), float(length[i] - m1[i])
        c_, s_, a_, b_ = 1.0, 0.0, 0.0, 0.0
        cur = None
        ad, sdist = Ai, Si               # the chord frame itself (c = 1, s = a = b = 0)
        tmp_i = np.empty(len(Ai))
        for it in range(6):
            if it:
                # ad = A c + S s, sdist = S c - A s - (b c - a s), with one scratch array
                ad = Ai * c_
                ad += np.multiply(Si, s_, out=tmp_i)
                sdist = Si * c_
                sdist -= np.multiply(Ai, s_, out=tmp_i)
                sdist -= b_ * c_ - a_ * s_
            sel = ad >= amin
            sel &= ad <= amax
            sel &= sdist >= -w
            sel &= sdist <= up
            if cur is not None and not (sel ^ cur).any():
                break                    # the band is stable
            mm = (mi @ sel.astype(np.float64)).tolist()
            if mm[0] < 5:
                break
            cur = sel
            n_i = mm[0]
            ma, ms = mm[1] / n_i, mm[2] / n_i
            phi = 0.5 * math.atan2(2.0 * (mm[5] - n_i * ma * ms),
                                   (mm[3] - n_i * ma * ma) - (mm[4] - n_i * ms * ms))
            dc, ds = math.cos(phi), math.sin(phi)
            if dc * c_ + ds * s_ < 0:
                dc, ds = -dc, -ds
            c_, s_ = dc, ds
            a_, b_ = ma - 0.5 * w * s_, ms + 0.5 * w * c_
        if cur is not None:
            band_idx[i] = np.compress(cur, pid)
            cd[i], sd_[i], pa[i], ps[i] = c_, s_, a_, b_
    perp_var = w * w / 12 + nz.sigma_m ** 2
    dirs = cd[:, None] * t + sd_[:, None] * nrm
    points = c0s + pa[:, None] * t + ps[:, None] * nrm
    out = []
    for i in range(k):
        if band_idx[i] is None:
            out.append(dict(point=c0s[i].copy(), dir=tv[i] / max(length[i], 1e-15), n=0,
                            band_pts=np.zeros((0, 2)), perp_var=perp_var, fit_len=length[i]))
            continue
        pts_i = p2.take(band_idx[i], axis=0)
        out.append(dict(point=points[i], dir=dirs[i], n=len(pts_i), band_pts=pts_i,
                        perp_var=perp_var, fit_len=max(length[i] - 2 * margin[i], 1e-9)))
    return out


def fep_side_residual(band_pts, point, d, nz):
    """fep._side_residual before side_kernels (numpy projections, _top_per_bin, _tls)."""
    if len(band_pts) < 3:
        return float("nan"), 0
    q = band_pts - point
    a = q @ d
    s = q @ np.array([d[1], -d[0]])
    binw = 2.0 * nz.spacing_max_m
    b = np.floor((a - a.min()) / binw).astype(np.int64)
    top = _top_per_bin(b, s)
    if len(top) < 3:
        return float("nan"), int(len(top))
    pts = np.stack([a[top], s[top]], axis=1)
    mu, dd = fep_tls(pts)
    nn = np.array([dd[1], -dd[0]])
    res = (pts - mu) @ nn
    return math.sqrt(_mean(res ** 2)), int(len(top))


class FepNoise:
    """fep._Noise before side_kernels (sensor sigmas of 0-d arrays, np.clip); its spacing by
    fep.point_spacing, the attributes' values compared."""

    def __init__(self, p2: np.ndarray, normal: np.ndarray, centroid_m: np.ndarray,
                 noise: SensorNoise, intrinsics: Intrinsics | None, distance_m: float | None,
                 spacing_m: float | None = None):
        if spacing_m is not None and np.isfinite(spacing_m) and spacing_m > 0:
            spacing = float(spacing_m)
        else:
            hint = None if intrinsics is None else _lattice_spacing(normal, centroid_m,
                                                                    intrinsics)
            spacing = fep_point_spacing(p2, hint)
        z = float(distance_m) if distance_m is not None and np.isfinite(distance_m) \
            else float(centroid_m[2])
        z = max(abs(z), 1e-3)
        ray = centroid_m / max(_vec_norm(centroid_m), 1e-12)
        cos_t = float(np.clip(abs(ray @ normal), 0.05, 1.0))
        theta = float(np.arccos(cos_t))
        foot = z / intrinsics.fx if intrinsics is not None else spacing
        if not np.isfinite(foot) or foot <= 0:
            foot = spacing
        self.spacing_m = max(spacing, 1e-9)
        self.spacing_max_m = self.spacing_m / max(cos_t, 0.3)
        sig_lat = float(noise.sigma_lateral_px(theta)) * foot
        sig_ax = float(noise.sigma_z(z, theta)) * np.sin(theta)
        self.sigma_m = float(np.hypot(sig_lat, sig_ax))
        self.quant_m = self.spacing_max_m / np.sqrt(12.0)
        self.band_m = 3.0 * self.spacing_max_m + 3.0 * self.sigma_m
        self.incidence_deg = float(np.rad2deg(theta))
