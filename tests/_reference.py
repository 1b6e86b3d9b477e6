"""Plain reference forms of segmentation helpers, shared by the tests.

The production code keeps one fast path per function; these are the definitions
(or the earlier mask-based forms) that the tests compare it with, bit for bit.
"""
from __future__ import annotations

import math
from bisect import bisect_left, bisect_right

import cv2
import numpy as np

import perception.edges as edges_mod
import perception.fep as fep_mod
import perception.growth as growth_mod
import perception.prst as prst_mod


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


# ----------------------------------------------------------------------------- PRST scores
# the numpy forms of prst's profile scores before their kernels (perception/fep_kernels.py)

def iou_polar_ref(r: np.ndarray, r_other: np.ndarray) -> np.ndarray:
    lo = np.minimum(r, r_other) ** 2
    hi = np.maximum(r, r_other) ** 2
    return lo.sum(axis=-1) / np.maximum(hi.sum(axis=-1), 1e-300)


def reflection_scores_ref(theta: np.ndarray, r: np.ndarray, axes_deg: np.ndarray) -> np.ndarray:
    """Scores of axes for a sampled profile r(theta) (theta = k 2 pi / M)."""
    m = len(r)
    r2 = r * r
    total = r2.sum()
    # mirror index: theta_j = 2a - theta_i  ->  j = 2a M / 360 - i
    shift = 2.0 * np.mod(axes_deg, 180.0) * m / 360.0
    on_grid = np.abs(shift - np.round(shift)) < 1e-9
    out = np.empty(len(axes_deg))
    windows = None
    if on_grid.any():
        rev = r2[::-1]
        rr = np.concatenate([rev, rev])
        # row s is rr[s:s + m] (a read-only strided view, as sliding_window_view gives)
        windows = np.lib.stride_tricks.as_strided(rr, shape=(m + 1, m), strides=(rr.strides[0],) * 2,
                                                  writeable=False)
    # chunks of at most 2^17 scores x samples (the mirrored copies of a chunk); each axis's
    # score is computed on its own, so the chunking does not change a value
    chunks = [np.arange(len(axes_deg))] if len(axes_deg) <= 128 or len(axes_deg) * m <= 1 << 17 \
        else np.array_split(np.arange(len(axes_deg)), len(axes_deg) // 64)
    for chunk in chunks:
        if not len(chunk):
            continue
        grid = chunk[on_grid[chunk]]
        if len(grid):
            # r2[(k - i) mod m] over i is a contiguous window of the reversed, doubled profile
            start = (m - 1 - np.round(shift[grid]).astype(np.int64)) % m
            mirrored = windows[start]                     # a copy: minimum in place
            lo = np.minimum(mirrored, r2[None, :], out=mirrored).sum(axis=1)
            out[grid] = lo / np.maximum(2 * total - lo, 1e-300)
        off = chunk[~on_grid[chunk]]
        if len(off):
            two_pi = 2 * np.pi
            refl = prst_mod._mod_2pi(np.deg2rad(2 * axes_deg[off])[:, None] - theta[None, :])
            r_m = np.interp(refl.ravel(), np.concatenate([theta, [two_pi]]),
                            np.concatenate([r, r[:1]])).reshape(refl.shape)
            out[off] = iou_polar_ref(r[None, :], r_m)
    return np.clip(out, 0.0, 1.0)



def rotation_scores_ref(theta: np.ndarray, r: np.ndarray, angles_deg) -> np.ndarray:
    """:func:`rotation_score` of a sampled profile r(theta) for several angles (one
    interpolation): array (A,) in [0, 1]."""
    two_pi = 2 * np.pi
    rot = prst_mod._mod_2pi(theta[None, :] + np.deg2rad(np.asarray(angles_deg, dtype=np.float64))[:, None])
    r_r = np.interp(rot.ravel(), np.concatenate([theta, [two_pi]]),
                    np.concatenate([r, r[:1]])).reshape(rot.shape)
    return np.clip(iou_polar_ref(r[None, :], r_r), 0.0, 1.0)



def axes_scan_ref(theta: np.ndarray, r: np.ndarray, thr: float, step_deg: float = 0.5):
    """Accepted axes and their scores, and the lowest and highest score on the 1-degree grid.

    The local maxima of the score over ``step_deg`` steps at or above ``thr``,
    refined by a parabola through their neighbours.  For the default 0.5-degree
    step and a profile of a multiple of 4 samples the scan runs coarse to fine:
    every 1-degree axis is scored on every 4th profile sample, and only the
    axes within 1.5 degrees of the coarse local maxima (down to ``thr`` less
    :data:`prst_mod._COARSE_MARGIN`) and of the maximum, and the 1-degree axes next to
    the coarse minimum, are scored on the full profile -- a quarter of the work of the full scan, with
    the same result wherever the coarse and full scores differ by less than
    the margin.

    Returns
    -------
    axes_deg, scores : ndarray
    min_1deg, max_1deg : float
    """
    m = len(r)
    if step_deg != 0.5 or m % 4 or m < 360:
        axes = np.arange(0.0, 180.0, step_deg)
        sfull = reflection_scores_ref(theta, r, axes)
        grid1 = np.abs(np.mod(axes, 1.0)) < 1e-9
        out_a, out_s = peaks_ref(axes, sfull, np.ones(len(axes), bool), thr, step_deg)
        return out_a, out_s, float(sfull[grid1].min()), float(sfull[grid1].max())
    sc = reflection_scores_ref(theta[::4], r[::4], np.arange(0.0, 180.0, 1.0))
    pc, nc = prst_mod._prev(sc), prst_mod._next(sc)
    cand = np.nonzero((sc >= pc) & (sc >= nc) & (sc >= thr - prst_mod._COARSE_MARGIN))[0]
    cand = np.concatenate([cand, [int(np.argmax(sc))]])
    # the peaks' neighbourhoods on the 0.5-degree grid; the minimum's on the 1-degree grid
    idx = np.unique(np.concatenate([(2 * cand[:, None] + np.arange(-3, 4)[None, :]).ravel(),
                                    2 * int(np.argmin(sc)) + np.array([-2, 0, 2])]) % 360)
    s = np.full(360, np.nan)
    s[idx] = reflection_scores_ref(theta, r, idx * 0.5)
    known = np.isfinite(s)
    s1 = s[::2][known[::2]]
    out_a, out_s = peaks_ref(np.arange(360) * 0.5, s, known, thr, 0.5)
    return out_a, out_s, float(s1.min()), float(s1.max())



def peaks_ref(axes: np.ndarray, s: np.ndarray, known: np.ndarray, thr: float, step_deg: float):
    """Circular local maxima of scores ``s`` (where they and both neighbours are ``known``)
    at or above ``thr``, refined by a parabola: axes (sorted) and scores."""
    prev, nxt = prst_mod._prev(s), prst_mod._next(s)
    ok = known & prst_mod._prev(known) & prst_mod._next(known)
    with np.errstate(invalid="ignore"):
        peak = ok & (s >= prev) & (s > nxt) & (s >= thr)
    idx = np.nonzero(peak)[0]
    denom = prev[idx] - 2 * s[idx] + nxt[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(denom < 0, 0.5 * (prev[idx] - nxt[idx]) / denom, 0.0)
    # (NaN -> 0, as np.nan_to_num; an infinite shift is clipped as its huge stand-in)
    shift = np.clip(np.where(np.isnan(shift), 0.0, shift), -0.5, 0.5)
    out_a = np.mod(axes[idx] + shift * step_deg, 180.0)
    out_s = s[idx]
    out_a = np.where(out_a >= 180.0 - 1e-9, 0.0, out_a)
    order = np.argsort(out_a)
    out_a, out_s = out_a[order], out_s[order]
    out_a = np.where(np.abs(out_a) < 1e-9, 0.0, out_a)
    return out_a, out_s


# ----------------------------------------------------------------------------- outline bands
# the numpy forms of fep's band and disc-test helpers before their kernels

def edge_excess_ref(points_2d: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Largest outward signed distance of each point over the edge lines of a convex CCW
    polygon, metres (minus the distance to the boundary inside it)."""
    poly = np.asarray(polygon, dtype=np.float64)
    a = poly
    e = fep_mod._next(a) - a
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    ln = fep_mod._row_norms(n)
    keep = ln > 1e-15
    n, a = n[keep] / ln[keep, None], a[keep]
    off = np.einsum("ij,ij->i", n, a)
    # largest outward signed distance over the edge lines, one vector pass per edge
    x = np.ascontiguousarray(points_2d[:, 0])
    y = np.ascontiguousarray(points_2d[:, 1])
    s = np.full(len(x), -np.inf)
    t, u = np.empty_like(s), np.empty_like(s)
    for nxk, nyk, ok in zip(n[:, 0].tolist(), n[:, 1].tolist(), off.tolist()):
        np.multiply(x, nxk, out=t)
        np.multiply(y, nyk, out=u)
        t += u
        t -= ok
        np.maximum(s, t, out=s)
    return s



def outer_points_ref(p2: np.ndarray, hull: np.ndarray, nz, inner=None,
                  inner_excess=None) -> np.ndarray:
    """The outermost face point per angular bin around the centroid (the boundary).

    Only the points within a band width ``w`` of the hull count (``boundary_band``).
    The points that certainly lie deeper are dropped first, so the band test
    against all hull edges runs on the points near the boundary only: with
    ``inner``, a convex polygon inside the hull (e.g. of points on the hull's
    boundary, such as the FEP corners), the points deeper than ``w`` inside it
    (less 1 nm for rounding) -- a point farther than ``w`` from the boundary of
    a polygon inside the hull is farther than ``w`` from the hull's boundary;
    otherwise those inside the polygon of the hull's extreme vertices in 8
    directions scaled about the centroid by ``1 - w / h`` (``h`` the centroid's
    smallest distance to a hull edge line), which lies a band width inside every
    hull edge. ``inner_excess``: the points' :func:`_edge_excess` over ``inner``,
    if the caller has it.
    """
    q = p2
    w = nz.band_m
    if inner is not None and len(inner) >= 3 and len(q) > 256:
        # the hull reaches at most g beyond each edge line of the inner polygon, so a
        # point at depth d inside that polygon (or outside it: d <= 0) lies at most
        # d + g inside the hull: with d + g <= w it is in the band for sure; only the
        # points between (depth w - g .. w) are tested against every hull edge
        s_in = edge_excess_ref(q, inner) if inner_excess is None else inner_excess
        g = float(max(edge_excess_ref(hull, inner).max(), 0.0))
        keep = s_in >= -(w + 1e-9)
        sure = s_in >= g - w + 1e-9
        test = np.flatnonzero(keep & ~sure)
        band = sure
        band[test] = edge_excess_ref(q.take(test, axis=0), hull) >= -w
    else:
        h_min = fep_mod._edge_distances(hull).min() if len(hull) >= 3 else 0.0
        lam = 1.0 - w / h_min if h_min > 0 else 0.0
        if lam > 0.2 and len(q) > 256:
            oct8 = fep_mod._hull_candidates_polygon(hull)
            if oct8 is not None:
                q = np.compress(edge_excess_ref(q, lam * oct8) >= 0.0, q, axis=0)
        band = edge_excess_ref(q, hull) >= -w
    q = np.compress(band, q, axis=0)
    ang = np.arctan2(q[:, 1], q[:, 0])
    rad = np.hypot(q[:, 0], q[:, 1])
    r_med = fep_mod._median(rad) if len(rad) else 1.0
    nb = int(np.clip(2 * np.pi * r_med / (2.0 * nz.spacing_max_m), 12, 2000))
    b = np.floor((ang + np.pi) / (2 * np.pi) * nb).astype(np.int64) % nb
    return q.take(fep_mod._top_per_bin(b, rad), axis=0)



def disc_fits_better_ref(p2, hull, corners, nz, inner=None, inner_excess=None) -> bool:
    """Model choice: does a circle explain the face boundary better than the polygon?
    (``inner``: a convex polygon inside the hull, and ``inner_excess`` the points'
    :func:`_edge_excess` over it if known, for :func:`_outer_points`.)"""
    q = outer_points_ref(p2, hull, nz, inner, inner_excess)
    if len(q) < 12:
        return False
    # polygon: signed distance to the convex polygon (max over its edge lines)
    e = fep_mod._next(corners) - corners
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    n /= np.maximum(fep_mod._row_norms(n), 1e-15)[:, None]
    d_poly = (q @ n.T - np.einsum("ij,ij->i", n, corners)[None, :]).max(axis=1)
    # circle: algebraic (Kasa) fit
    a = np.empty((len(q), 3))                # np.c_[2 q, 1]
    np.multiply(q, 2, out=a[:, :2])
    a[:, 2] = 1.0
    rhs = (q ** 2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a, rhs, rcond=None)
    cen, c0 = sol[:2], sol[2]
    rad = np.sqrt(max(c0 + cen @ cen, 0.0))
    d_circ = np.hypot(*(q - cen).T) - rad
    rp = math.sqrt(fep_mod._mean((d_poly - fep_mod._mean(d_poly)) ** 2))
    rc = math.sqrt(fep_mod._mean(d_circ ** 2))
    return rc <= 1.25 * rp


# the numpy form of fep._corner_peaks before its kernel
def corner_peaks_ref(theta: np.ndarray, r: np.ndarray, window_m: float):
    """Candidate corners of the FEP boundary.

    The turning of the boundary ``b(theta)`` is summed over arc-length windows
    of half-width ``window_m``; the window sums' local maxima, thinned so that
    no two lie within one window of each other, are the candidates.

    Returns
    -------
    idx : ndarray of int
        Sample index of each candidate (turning-weighted centre of its window).
    strength : ndarray
        Turning within the window, radians (the corner's exterior angle).
    turning : ndarray (M,)
        Turning at each sample, radians.
    """
    m = len(theta)
    cos, sin = fep_mod._cos_sin(theta)           # looked up for outline_face's grid
    b = np.stack([r * cos, r * sin], axis=1)
    d = fep_mod._next(b) - b                     # the boundary's segments: turning and arc length
    t = fep_mod._turning(theta, r, d)
    seg = fep_mod._row_norms(d)
    perim = float(seg.sum())
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])            # arc position of sample i
    s3 = np.concatenate([s - perim, s, s + perim])
    t3 = np.concatenate([t, t, t])
    cs = np.concatenate([[0.0], np.cumsum(t3)])
    cm = np.concatenate([[0.0], np.cumsum(t3 * s3)])
    h = min(float(window_m), 0.25 * perim)
    lo = np.searchsorted(s3, s - h, side="left")
    hi = np.searchsorted(s3, s + h, side="right")
    wsum = cs[hi] - cs[lo]
    order = np.argsort(-wsum, kind="stable")
    # greedy thinning, strongest first: scalar work per kept candidate (s is sorted)
    taken = bytearray(m)
    wl, sl = wsum.tolist(), s.tolist()
    # the turning-weighted centre of every window (only the kept ones are read)
    with np.errstate(divide="ignore", invalid="ignore"):
        centres = ((cm[hi] - cm[lo]) / wsum).tolist()
    kept_idx, kept_str = [], []
    for i in order[wsum[order] > 1e-6].tolist():
        if taken[i]:
            continue
        # turning-weighted centre of the window, and the sample nearest to it (circularly)
        centre = centres[i]
        c = centre % perim
        k = bisect_left(sl, c)
        best, bd = 0, np.inf
        for jj in (k - 1, k):
            jm = jj % m
            dj = abs(((sl[jm] - centre) + perim / 2) % perim - perim / 2)
            if dj < bd or (dj == bd and jm < best):
                best, bd = jm, dj
        kept_idx.append(best)
        kept_str.append(wl[i])
        # suppress every sample whose window overlaps this one (arc distance <= 2h)
        for off in (-perim, 0.0, perim):
            lo_i = bisect_left(sl, sl[i] - 2 * h + off)
            hi_i = bisect_right(sl, sl[i] + 2 * h + off)
            if hi_i > lo_i:
                taken[lo_i:hi_i] = b"\x01" * (hi_i - lo_i)
    idx = np.array(kept_idx, dtype=int)
    strength = np.array(kept_str, dtype=np.float64)
    o = np.argsort(idx)
    return idx[o], strength[o], t


# the numpy forms of prst.radial_profile and prst._strictly_convex_ccw before their kernels
def radial_profile_ref(poly: np.ndarray, theta_rad: np.ndarray, centre=None) -> np.ndarray:
    """Distance from ``centre`` to the boundary of a convex polygon along each angle.

    Parameters
    ----------
    poly : ndarray (H, 2)
        Counter-clockwise convex polygon, metres.
    theta_rad : ndarray (M,)
        Ray angles, radians.
    centre : array (2,), optional
        Ray origin (inside the polygon); default the area centroid.

    Returns
    -------
    r : ndarray (M,)
        Metres.
    """
    poly = np.asarray(poly, dtype=np.float64)
    c = prst_mod.polygon_centroid(poly) if centre is None else np.asarray(centre, dtype=np.float64)
    a = poly - c
    b = prst_mod._next(a)
    e = b - a
    # outward normal of a CCW edge is (ey, -ex); half-plane n.x <= n.a
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    ln = prst_mod._row_norms(n)
    keep = ln > 1e-15
    n, a = n[keep] / ln[keep, None], a[keep]
    off = np.einsum("ij,ij->i", n, a)                      # > 0 when c is inside
    theta_rad = np.asarray(theta_rad, dtype=np.float64)
    if len(a) >= 3 and np.all(off > 1e-12 * np.abs(a).max()):
        # centre strictly inside: each ray leaves through the one edge whose vertex
        # angles bracket it (the vertex angles of a convex CCW polygon increase)
        va = np.arctan2(a[:, 1], a[:, 0])
        i0 = int(np.argmin(va))
        order = np.concatenate((np.arange(i0, len(a)), np.arange(i0)))   # np.roll(arange, -i0)
        vs = va[order]
        if np.all(np.diff(vs) > 0):
            j = np.searchsorted(vs, prst_mod._mod_2pi(theta_rad - vs[0]) + vs[0], side="right") - 1
            ed = order[np.where(j < 0, j + len(a), j)]          # np.mod(j, len(a)), j >= -1
            cos, sin = prst_mod._cos_sin(theta_rad)
            nd = cos * n[ed, 0] + sin * n[ed, 1]
            return off[ed] / nd
    d = np.stack(prst_mod._cos_sin(theta_rad), axis=1)
    nd = d @ n.T                                            # (M, H)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(nd > 1e-12, off[None, :] / nd, np.inf)
    return t.min(axis=1)


def strictly_convex_ccw_ref(p: np.ndarray) -> bool:
    """The points, in order, turn left at every vertex and wind around once."""
    e = prst_mod._next(p) - p
    en = prst_mod._next(e)
    cross = e[:, 0] * en[:, 1] - e[:, 1] * en[:, 0]
    scale = float(np.abs(e).max()) ** 2
    if not (scale > 0 and np.all(cross > 1e-12 * scale)):
        return False
    turn = np.arctan2(cross, np.einsum("ij,ij->i", e, en)).sum()
    return bool(abs(turn - 2 * np.pi) < 1e-6)


# the numpy forms of fep._octagon_indices and fep._hull_candidates before their kernels
def octagon_indices_ref(p2: np.ndarray) -> np.ndarray:
    """Indices of the extreme points along u, v and the two diagonals, in CCW order,
    consecutive repeats removed."""
    x, y = p2[:, 0], p2[:, 1]
    s, d = x + y, x - y
    ext = np.array([x.argmax(), s.argmax(), y.argmax(), d.argmin(),
                    x.argmin(), s.argmin(), y.argmin(), d.argmax()])
    ext = ext[np.concatenate(([True], ext[1:] != ext[:-1]))]
    if len(ext) > 1 and ext[0] == ext[-1]:
        ext = ext[:-1]
    return ext


def hull_candidates_ref(p2: np.ndarray) -> np.ndarray:
    """Points that may be convex-hull vertices (the hull of them is the hull of all).

    The extreme points in 8 directions (along u, v and the diagonals) span a
    convex polygon inside the hull; points strictly inside it cannot be hull
    vertices (Akl-Toussaint), which leaves qhull a few hundred points.
    """
    if len(p2) <= 64:
        return p2
    ext = octagon_indices_ref(p2)
    if len(ext) < 3:
        return p2
    inner = p2[ext]
    x, y = np.ascontiguousarray(p2[:, 0]), np.ascontiguousarray(p2[:, 1])
    e = fep_mod._next(inner) - inner
    nrm = np.stack([e[:, 1], -e[:, 0]], axis=1)
    off = np.einsum("ij,ij->i", nrm, inner)
    tol = 1e-9 * float(np.abs(inner).max()) * fep_mod._row_norms(nrm)
    outside = np.zeros(len(p2), bool)
    t, u, hit = np.empty(len(p2)), np.empty(len(p2)), np.empty(len(p2), bool)
    for nxk, nyk, ok, tk in zip(nrm[:, 0].tolist(), nrm[:, 1].tolist(), off.tolist(),
                                (-tol).tolist()):     # <= 8 edges, one buffered pass each
        np.multiply(x, nxk, out=t)
        np.multiply(y, nyk, out=u)
        t += u
        t -= ok
        np.greater(t, tk, out=hit)
        outside |= hit
    outside[ext] = True
    return np.compress(outside, p2, axis=0)


# the numpy forms of fep's FEP extrema, corner and hull geometry and uncertainties before their kernels
def extrema_ref(r: np.ndarray, rs: np.ndarray, corner_idx: np.ndarray, prominence: float):
    """FEP extrema: with 3 or more corners, the maxima are the corners (the largest r
    within a few samples of each) and the minima the smallest r between consecutive
    corners (one per side); otherwise the prominent extrema of the smoothed r."""
    m = len(r)
    ci = np.sort(np.asarray(corner_idx, dtype=int))
    if len(ci) < 3:
        imax, _ = fep_mod._circular_peaks(rs, prominence)
        imin, _ = fep_mod._circular_peaks(-rs, prominence)
        return np.sort(imin), np.sort(imax)
    hw = max(1, m // 180)
    off = np.arange(-hw, hw + 1)
    win = (ci[:, None] + off[None, :]) % m
    imax = win[np.arange(len(ci)), np.argmax(r[win], axis=1)]
    imin = []
    for a, b in zip(ci, fep_mod._next(ci)):
        span = (np.arange(a, a + ((b - a) % m or m) + 1)) % m
        imin.append(span[int(np.argmin(rs[span]))])
    return np.sort(np.array(imin, dtype=int)), np.sort(imax)


def corners_of_ref(fits) -> np.ndarray:
    """Corner i: the intersection of side lines i-1 and i (their midpoint if parallel)."""
    p = np.array([f["point"] for f in fits], dtype=np.float64)
    d = np.array([f["dir"] for f in fits], dtype=np.float64)
    p1, d1 = fep_mod._prev(p), fep_mod._prev(d)
    det = -d1[:, 0] * d[:, 1] + d[:, 0] * d1[:, 1]
    r = p - p1
    s = (-r[:, 0] * d[:, 1] + d[:, 0] * r[:, 1]) / np.where(np.abs(det) < 1e-12, 1.0, det)
    return np.where((np.abs(det) < 1e-12)[:, None], 0.5 * (p1 + p), p1 + s[:, None] * d1)


def near_hull_ref(corners: np.ndarray, hull: np.ndarray, tol_m: float) -> bool:
    """Every corner lies within ``tol_m`` outside the hull (a refit gone astray does not)."""
    e = fep_mod._next(hull) - hull
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    ln = fep_mod._row_norms(n)
    ok = ln > 1e-15
    n, a = n[ok] / ln[ok, None], hull[ok]
    d = (corners @ n.T - np.einsum("ij,ij->i", n, a)[None, :]).max(axis=1)
    return bool(np.all(d <= tol_m))


def side_sigmas_ref(angles, lengths, counts, perp_var, fit_len, quant_m):
    """outline_face's uncertainty block (sig_off, side_sig, ang_sig) in numpy."""
    n_eff = np.maximum(counts, 1)
    sig_off = np.sqrt(perp_var / n_eff + quant_m ** 2)
    sig_dir = np.sqrt(12.0 * perp_var / n_eff) / fit_len          # rad
    ang_sig = np.rad2deg(np.hypot(sig_dir, fep_mod._prev(sig_dir)))
    sin_a = np.maximum(np.sin(np.deg2rad(angles)), 0.2)
    prev_err = np.hypot(fep_mod._prev(sig_off), fep_mod._prev(sig_dir * lengths / 2)) / sin_a
    next_err = fep_mod._next(prev_err)
    side_sig = np.hypot(prev_err, next_err)
    return sig_off, side_sig, ang_sig


# fep._prst's axis directions, one vector at a time, before the one-call form
def axis_deg_ref(vec) -> float:
    return float(np.mod(np.rad2deg(np.arctan2(vec[1], vec[0])), 180.0))


def prst_axes_ref(corners: np.ndarray):
    """The diagonal and side-bisector axes of fep._prst (degrees), per vector."""
    k = len(corners)
    c = prst_mod.polygon_centroid(corners)
    side_dirs = [axis_deg_ref(corners[(i + 1) % k] - corners[i]) for i in range(k)]
    if k % 2 == 0:
        h = k // 2
        diag = [axis_deg_ref(corners[i + h] - corners[i]) for i in range(h)]
        bis = [np.mod(fep_mod._mean_axis(side_dirs[i], side_dirs[i + h]) + 90.0, 180.0)
               for i in range(h)]
    else:
        diag = [axis_deg_ref(corners[i] - c) for i in range(k)]
        bis = [np.mod(d + 90.0, 180.0) for d in side_dirs]
    return [float(x) for x in diag], [float(x) for x in bis]



# fep's small geometry before its kernels (interior angles, FEP corner points, perimeter)
def interior_angles_ref(fits) -> np.ndarray:
    dirs = np.array([f["dir"] for f in fits])
    prev = fep_mod._prev(dirs)
    turn = np.arctan2(prev[:, 0] * dirs[:, 1] - prev[:, 1] * dirs[:, 0],
                      np.einsum("ij,ij->i", prev, dirs))
    return 180.0 - np.rad2deg(turn)


def profile_points_ref(r, theta, ci):
    return np.stack([r[ci] * np.cos(theta[ci]), r[ci] * np.sin(theta[ci])], axis=1)


def perimeter_ref(poly) -> float:
    return float(fep_mod._row_norms(fep_mod._next(poly) - poly).sum())
