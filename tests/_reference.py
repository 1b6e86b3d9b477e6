"""Plain reference forms of segmentation helpers, shared by the tests.

The production code keeps one fast path per function; these are the definitions
(or the earlier mask-based forms) that the tests compare it with, bit for bit.
"""
from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from functools import lru_cache
from itertools import chain

import cv2
import numpy as np
from scipy.spatial import cKDTree

import perception.edges as edges_mod
import perception.fep as fep_mod
import perception.growth as growth_mod
import perception.prst as prst_mod
from perception.camera import Intrinsics
from perception.features import Translation
from perception.fep import _SPACING_FIRST, _SPACING_QUERIES, _lattice_spacing, _mean, _median
from perception.fio import (_GRID_MAX_CELLS, _GRID_SUB, _direction_grid, _grid_units,
                            _heading_offsets, _symmetry_all_directions)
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


# -- the focal interest operator (perception.fio) before its kernels (fio_kernels) -------------
# The numpy forms of the match table (stamped discs or a dilation; tiles beyond a raster's
# cap), the k-d tree ball queries and the lockstep walks of all faces' walkers, 55a52e5.


def _fio_match_grid(pts: np.ndarray, rows: np.ndarray, n_grid: int, step_m: float,
                        tol_m: float, max_cells: int = _GRID_MAX_CELLS) -> np.ndarray:
    """Which patch points have a match after a shift: ``(len(rows), n_grid)`` booleans.

    Entry ``(r, k)`` tells whether ``p + step (cos, sin)(2 pi k / n_grid)``, for the
    boundary point ``p = pts[rows[r]]``, lies within ``tol`` of a boundary point -- the
    test of :func:`translational_symmetry` for one patch point -- on a raster: the
    boundary points are binned into square cells of side ``c = tol / 8``
    (:data:`_GRID_SUB`); every cell whose centre lies within ``tol`` of an occupied
    cell's centre is marked (a disc of cells stamped around each occupied one), and the
    entry is the mark of the cell holding the shifted point.  The test is the
    shifted-point test with the two points moved to their cells' centres, each by at
    most ``c / sqrt 2``: a shifted point within ``tol - c sqrt 2`` of a boundary point
    always matches, one beyond ``tol + c sqrt 2`` never (the tolerance is blurred by
    18 %; the exact test agrees on 98-99 % of the entries on a face's boundary; coarser
    cells, ``tol / 6``, shortened a walk on a noise-free pixel lattice, whose distances
    sit on the tolerance).  The cost is the disc stamps and one gather, instead of the
    arcs of every pair of points in the annulus ``(step - tol, step + tol)``, which a
    face seen at grazing incidence (large steps and tolerances) makes ten times as many.

    The cells, and so the table, do not depend on the raster's size: a raster of more
    than ``max_cells`` cells is marked and read tile by tile (tiles of at most
    ``max_cells`` cells, each with the stamps of the occupied cells within the disc's
    radius of it), so every face, however large, gets the same test.
    """
    sub = _GRID_SUB
    c = tol_m / sub
    m = int(np.ceil(step_m / c)) + sub + 2               # the shifted points stay inside
    lo = np.array([pts[:, 0].min(), pts[:, 1].min()]) - m * c
    g = np.floor((pts - lo) * (1.0 / c)).astype(np.int64)
    nx = int(g[:, 0].max()) + m + 1
    ny = int(g[:, 1].max()) + m + 1
    ug = _grid_units(n_grid) * (step_m / c)
    pr = (pts.take(rows, axis=0) - lo) * (1.0 / c)
    ix = np.floor(pr[:, 0:1] + ug[None, :, 0]).astype(np.int64)
    iy = np.floor(pr[:, 1:2] + ug[None, :, 1]).astype(np.int64)
    g[:, 0] *= ny
    key = np.unique(g[:, 0] + g[:, 1])                   # the occupied cells, x ny + y
    if nx * ny > max_cells:
        return _fio_match_tiles(key, ix, iy, nx, ny, max_cells)
    if nx * ny < len(key) * len(_fio_disc_cells(sub)[0]):
        # a raster smaller than the stamps: the same marks as a dilation of the occupied
        # cells by the disc (the union of the discs around them; the margin m keeps every
        # disc inside the raster), one pass over the raster
        occ = np.zeros(nx * ny, dtype=np.uint8)
        occ[key] = 1
        occ = cv2.dilate(occ.reshape(nx, ny), _fio_disc_kernel(sub)).reshape(-1).view(np.bool_)
    else:
        occ = np.zeros(nx * ny, dtype=np.bool_)
        occ[(key[:, None] + _fio_disc_offsets(sub, ny)[None, :]).ravel()] = True
    ix *= ny
    ix += iy
    return occ.take(ix)


def _fio_match_tiles(key: np.ndarray, ix: np.ndarray, iy: np.ndarray, nx: int, ny: int,
                     max_cells: int) -> np.ndarray:
    """:func:`_fio_match_grid`'s marks at the cells ``(ix, iy)`` of an ``nx`` by ``ny`` raster,
    tile by tile (tiles of at most ``max_cells`` cells; ``key`` the occupied cells,
    ``x ny + y``): each tile's raster gets the discs of the occupied cells within
    :data:`_GRID_SUB` cells of it, clipped to the tile, and gives the marks of the
    cells in it -- the marks of the whole raster."""
    sub = _GRID_SUB
    ty = max(1, min(ny, int(np.sqrt(max_cells))))
    tx = max(1, min(nx, max_cells // ty))
    nty = -(-ny // ty)
    ux, uy = np.divmod(key, ny)
    di, dj = _fio_disc_cells(sub)
    qx, qy = ix.ravel(), iy.ravel()
    tile = (qx // tx) * nty + qy // ty
    order = np.argsort(tile, kind="stable")
    ts = tile.take(order)
    cut = np.flatnonzero(np.diff(ts)) + 1
    out = np.empty(len(qx), dtype=np.bool_)
    for s, e in zip(np.r_[0, cut].tolist(), np.r_[cut, len(ts)].tolist()):
        x0, y0 = (int(v) for v in divmod(int(ts[s]), nty))
        x0 *= tx
        y0 *= ty
        near = np.flatnonzero((ux >= x0 - sub) & (ux < x0 + tx + sub)
                              & (uy >= y0 - sub) & (uy < y0 + ty + sub))
        sx = (ux.take(near) - x0)[:, None] + di[None, :]
        sy = (uy.take(near) - y0)[:, None] + dj[None, :]
        inside = (sx >= 0) & (sx < tx) & (sy >= 0) & (sy < ty)
        occ = np.zeros(tx * ty, dtype=np.bool_)
        occ[(sx * ty + sy)[inside]] = True
        q = order[s:e]
        out[q] = occ.take((qx.take(q) - x0) * ty + (qy.take(q) - y0))
    return out.reshape(ix.shape)


@lru_cache(maxsize=8)
def _fio_disc_cells(sub: int):
    """Cell offsets ``(di, dj)`` of the cells within ``sub`` cells of a cell (read-only)."""
    r = np.arange(-sub, sub + 1)
    di, dj = np.meshgrid(r, r, indexing="ij")
    ok = di * di + dj * dj <= sub * sub
    di, dj = di[ok], dj[ok]
    di.flags.writeable = False
    dj.flags.writeable = False
    return di, dj


@lru_cache(maxsize=8)
def _fio_disc_kernel(sub: int) -> np.ndarray:
    """:func:`_fio_disc_cells` as a ``(2 sub + 1)``-square uint8 structuring element (read-only)."""
    di, dj = _fio_disc_cells(sub)
    k = np.zeros((2 * sub + 1, 2 * sub + 1), dtype=np.uint8)
    k[di + sub, dj + sub] = 1
    k.flags.writeable = False
    return k


def _fio_disc_offsets(sub: int, ny: int) -> np.ndarray:
    """Flat offsets (row length ``ny``) of the cells within ``sub`` cells of a cell."""
    di, dj = _fio_disc_cells(sub)
    return di * ny + dj


def _fio_group_sums(values: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """Sums of consecutive groups of rows of ``values`` with the given lengths (empty: 0)."""
    starts = np.zeros(len(lens), dtype=np.int64)
    np.cumsum(lens[:-1], out=starts[1:])
    if len(lens) and lens.all():
        return np.add.reduceat(values, starts, axis=0)
    out = np.zeros((len(lens),) + values.shape[1:])
    nz = lens > 0
    if nz.any():
        out[nz] = np.add.reduceat(values, starts[nz], axis=0)
    return out


def _fio_ball(tree: cKDTree, q: np.ndarray, r: float, ordered: bool = True):
    """Indices (concatenated) and counts of the points within ``r`` of each row of ``q``;
    each row's indices ascending, or in the tree's order without ``ordered`` (enough
    for counts)."""
    lists = tree.query_ball_point(q, r, return_sorted=ordered)
    lens = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
    idx = np.fromiter(chain.from_iterable(lists), dtype=np.int64, count=int(lens.sum()))
    return idx, lens


def _fio_patch_measure(ptree: cKDTree, cover: np.ndarray, q: np.ndarray, radius: float,
                       cols: np.ndarray) -> np.ndarray:
    """The translational-symmetry measure of the patch around each row of ``q`` for some
    headings: the share of the patch's points (those of ``ptree`` within ``radius``) whose
    row of the match table ``cover`` is true in that heading's column; 0 for a patch of
    fewer than 3 points (the data ends).

    ``cols`` is (C,) -- the same headings for every row -- or (len(q), C).  The shares
    are counts over counts, so the order of the patch's points does not matter.
    """
    idx, lens = _fio_ball(ptree, q, radius, ordered=False)
    return _fio_measure_of(cover, idx, lens, cols)


def _fio_measure_of(cover: np.ndarray, idx: np.ndarray, lens: np.ndarray,
                    cols: np.ndarray) -> np.ndarray:
    """:func:`_fio_patch_measure` from the patches' rows of ``cover`` (``idx``, concatenated,
    ``lens`` per patch)."""
    if cols.ndim == 1:
        hits = cover.take(idx, axis=0)[:, cols]
    else:
        wid = np.repeat(np.arange(len(lens)), lens)
        hits = cover.take(idx[:, None] * cover.shape[1] + cols.take(wid, axis=0))
    t = _fio_group_sums(hits.astype(np.float64), lens)
    t /= np.maximum(lens, 1)[:, None]
    if (lens < 3).any():
        t[lens < 3] = 0.0
    return t


def _fio_balls(trees, q: np.ndarray, bounds, radii, offsets, ordered: bool = True):
    """:func:`_fio_ball` over groups of rows: rows ``bounds[g]:bounds[g + 1]`` of ``q`` query
    ``trees[g]`` with radius ``radii[g]``; the indices shifted by ``offsets[g]`` (into the
    groups' concatenated data)."""
    if len(trees) == 1:
        idx, lens = _fio_ball(trees[0], q, radii[0], ordered)
        if offsets[0]:
            idx += offsets[0]
        return idx, lens
    ids, ls = [], []
    for g, tr in enumerate(trees):
        s, e = bounds[g], bounds[g + 1]
        if e > s:
            i, n = _fio_ball(tr, q[s:e], radii[g], ordered)
            if offsets[g]:
                i += offsets[g]
            ids.append(i)
            ls.append(n)
    return np.concatenate(ids), np.concatenate(ls)


def _fio_walk_all(groups, pts, cover, starts, k0, wface, n_grid, off_idx, steps, radii, threshold,
                  max_steps, partner, stops=None, stop_face=None, stop_radii=None,
                  patience: int = 1):
    """Walks of the focal point, all at once (one per row of ``starts``), over the
    boundaries of one face or several (the groups).

    Walker ``w`` walks over the points of group (face) ``g = wface[w]`` (``wface``
    non-decreasing): ``groups[g] = (tree, ptree, point offset, row offset)``, the k-d
    trees of the group's boundary points and patch points and where its rows start in
    the concatenated ``pts`` and match table ``cover``; ``steps[g]``, ``radii[g]`` and
    ``stop_radii[g]`` are the group's step, patch radius and stop radius.  The walker
    starts at ``starts[w]`` heading along grid direction ``k0[w]`` (of ``n_grid``); each
    step tries the headings ``k + off_idx`` and moves one step along the one whose
    neighbourhood (points within the radius) is most translation-symmetric.  A measure
    below ``threshold`` ends the walk unless it recovers within ``patience`` further
    steps straight ahead (a noisy patch, not a corner).  The new position is the mean
    of the boundary points within 0.75 steps (without one, the nearest within the
    radius; without that, the data ends).  A walk also ends where the snapped step is
    short or turns by more than 30 deg (a corner), where it comes back within half a
    step of its earlier path (a closed loop) or of its ``partner``'s path after the start
    (the walker from the same seed the other way: round a closed boundary the two meet
    half way, and each would otherwise go round it all), and within the stop radius of
    one of its group's ``stops`` (rows of group ``stop_face``).  Each walker's arithmetic is its
    own (the groups only share the array operations), so a face's walks are the same
    alone or with other faces.

    Returns
    -------
    list of ndarray (S_w, 2)
        Each walker's positions after its start, up to its last strong step.
    """
    n_w = len(starts)
    n_g = len(groups)
    ug = _grid_units(n_grid)
    trees = [g[0] for g in groups]
    ptrees = [g[1] for g in groups]
    pt_off = [g[2] for g in groups]
    row_off = [g[3] for g in groups]
    steps = np.asarray(steps, dtype=np.float64)
    radii = [float(r) for r in radii]
    snap_r = [0.75 * float(s) for s in steps]
    if stops is None or not len(stops):
        stops = None
    else:                            # each group's stops, rows sb[g]:sb[g + 1]
        stop_face = np.asarray(stop_face, dtype=np.int64)
        order = np.argsort(stop_face, kind="stable")
        stops = np.asarray(stops, dtype=np.float64)[order]
        sb = np.searchsorted(stop_face[order], np.arange(n_g + 1))
        s_cnt = np.diff(sb)
        s_cols = np.arange(int(s_cnt.max()))
        stop_r2 = np.asarray(stop_radii, dtype=np.float64) ** 2
    wface = np.asarray(wface, dtype=np.int64)
    pos = np.asarray(starts, dtype=np.float64).copy()
    kd = np.asarray(k0, dtype=np.int64).copy()
    vis = np.full((n_w, max_steps + 1, 2), np.inf)
    vis[:, 0] = pos
    nv = np.ones(n_w, dtype=np.int64)
    last_strong = np.zeros(n_w, dtype=np.int64)
    npend = np.zeros(n_w, dtype=np.int64)
    active = np.ones(n_w, dtype=bool)
    centre = len(off_idx) // 2
    cos30 = np.cos(np.deg2rad(30.0))
    gid = np.arange(n_g + 1)
    for _ in range(max_steps):
        a = np.nonzero(active)[0]
        if not len(a):
            break
        na = len(a)
        rows = np.arange(na)
        fa = wface.take(a)
        bounds = [0, na] if n_g == 1 else np.searchsorted(fa, gid).tolist()
        step = steps.take(fa)
        pa = pos.take(a, axis=0)     # rows by take: several times cheaper than pos[a]
        # the measure of each candidate heading: the share of the patch's points with a match
        kc = (kd.take(a)[:, None] + off_idx[None, :]) % n_grid
        idx, lens = _fio_balls(ptrees, pa, bounds, radii, row_off, ordered=False)
        t = _fio_measure_of(cover, idx, lens, kc)
        j = np.argmax(t, axis=1)
        weak = t[rows, j] < threshold
        any_weak = bool(weak.any())
        if any_weak:
            stop = weak & (npend[a] >= patience)
            j[weak] = centre
        else:
            stop = np.zeros(na, dtype=bool)
        kn = kc[rows, j]
        ugk = ug.take(kn, axis=0)
        q = pa + step[:, None] * ugk
        # snap onto the boundary points
        idx, lens = _fio_balls(trees, q, bounds, snap_r, pt_off)
        qs = _fio_group_sums(pts.take(idx, axis=0), lens) / np.maximum(lens, 1)[:, None]
        empty = np.nonzero(lens == 0)[0] if not lens.all() else ()
        if len(empty):
            for g in range(n_g):
                eg = empty[(empty >= bounds[g]) & (empty < bounds[g + 1])]
                if not len(eg):
                    continue
                dist, k = trees[g].query(q[eg], distance_upper_bound=radii[g])
                fin = np.isfinite(dist)
                stop[eg] |= weak[eg] | ~fin
                qs[eg[fin]] = pts[k[fin] + pt_off[g]]
                qs[eg[~fin]] = q[eg[~fin]]
        mv = qs - pa
        sl = np.hypot(mv[:, 0], mv[:, 1])
        stop |= (sl < 0.25 * step) | (np.einsum("ij,ij->i", mv, ugk) < cos30 * sl)
        # a closed loop: back within half a step of the path before the last two positions
        width = int(nv[a].max())
        if width > 2:
            dv = vis[:, :width].take(a, axis=0) - qs[:, None, :]
            dd = np.einsum("ijk,ijk->ij", dv, dv)
            dd[np.arange(width)[None, :] >= (nv[a] - 2)[:, None]] = np.inf
            stop |= dd.min(axis=1) < (0.5 * step) ** 2
        pa_ = partner.take(a)
        pw = int(nv.take(pa_).max())
        if pw > 1:
            dv = vis[:, 1:pw].take(pa_, axis=0) - qs[:, None, :]
            stop |= np.einsum("ijk,ijk->ij", dv, dv).min(axis=1) < (0.5 * step) ** 2
        if stops is not None:        # each walker against its own group's stops only
            own = s_cols[None, :] < s_cnt.take(fa)[:, None]
            si = np.minimum(sb.take(fa)[:, None] + s_cols[None, :], len(stops) - 1)
            ds = qs[:, None, :] - stops.take(si, axis=0)
            d2 = np.einsum("ijk,ijk->ij", ds, ds)
            d2[~own] = np.inf
            stop |= d2.min(axis=1) < stop_r2.take(fa)
        if stop.any():
            go = ~stop
            g, qg, kg, wg = a[go], qs[go], kn[go], weak[go]
            active[a[stop]] = False
        else:                       # every walker moves on (the common step)
            g, qg, kg, wg = a, qs, kn, weak
        pos[g] = qg
        kd[g] = kg
        vis[g, nv[g]] = qg
        nv[g] += 1
        if any_weak and wg.any():
            strong = g[~wg]
            npend[g[wg]] += 1
        else:
            strong = g
        last_strong[strong] = nv[strong] - 1
        npend[strong] = 0
        active &= nv <= max_steps
    return [vis[w, 1:last_strong[w] + 1].copy() for w in range(n_w)]


def _fio_run_seeds_many(faces, *, threshold, n_directions, max_turn_deg, max_steps):
    """:func:`_run_seeds` of several faces (dicts of ``pts``, ``seeds``, ``step_m``,
    ``radius_m``, ``tol_m``, ``stop_points``, ``stop_radius_m``): each face's tables on
    its own, the walks of all faces in lockstep (:func:`_fio_walk_all`; the same paths as
    face by face).  Returns each face's list of paths."""
    n_grid = _direction_grid(n_directions, max_turn_deg)
    off_idx = _heading_offsets(n_grid, max_turn_deg)
    ratio = n_grid // n_directions if n_grid % n_directions == 0 else None
    out, groups, tabs, parts = [], [], [], []
    starts, heads, wface, stops, stop_face, partner = [], [], [], [], [], []
    steps, radii, stop_radii = [], [], []
    n_pts = n_rows = 0
    for f in faces:
        pts = f["pts"]
        step_m, radius_m, tol_m = f["step_m"], f["radius_m"], f["tol_m"]
        tree = cKDTree(pts)
        # the patches' points: the boundary points thinned to one per square of half the
        # match tolerance (the measure is a share of them; a denser patch only repeats
        # its matches)
        cell = 0.5 * tol_m
        lo = np.array([pts[:, 0].min(), pts[:, 1].min()])   # = pts.min(axis=0), cheaper
        key = np.floor((pts - lo) / cell).astype(np.int64)
        _, first = np.unique(key[:, 0] * (int(key[:, 1].max()) + 1) + key[:, 1],
                             return_index=True)
        rep = np.sort(first)
        ptree = cKDTree(pts.take(rep, axis=0))
        cover = _fio_match_grid(pts, rep, n_grid, step_m, tol_m)
        seeds = np.atleast_2d(np.asarray(f["seeds"], dtype=np.float64))
        _, i0 = tree.query(seeds)
        p0 = pts[i0]
        # the seed's measure over all n_directions headings
        if ratio is not None:
            t0 = _fio_patch_measure(ptree, cover, p0, radius_m, np.arange(0, n_grid, ratio))
        else:
            t0 = np.array([_symmetry_all_directions(tree, pts, p, n_directions, step_m,
                                                    radius_m, tol_m) for p in p0])
        go = np.nonzero(t0.max(axis=1) >= threshold)[0]
        paths = [p0[i:i + 1] for i in range(len(seeds))]
        out.append(paths)
        if not len(go):
            continue
        g = len(groups)
        kbest = np.argmax(t0[go], axis=1)
        k0 = np.round(kbest * (n_grid / n_directions)).astype(np.int64) % n_grid
        w0 = sum(len(s) for s in starts)                # this face's first walker
        parts.append((paths, go, p0, w0))
        partner.append(w0 + np.concatenate([np.arange(len(go), 2 * len(go)), np.arange(len(go))]))
        starts += [p0[go], p0[go]]
        heads += [k0, (k0 + n_grid // 2) % n_grid]
        wface.append(np.full(2 * len(go), g, dtype=np.int64))
        sp = f["stop_points"]
        if sp is not None and len(sp):
            sp = np.asarray(sp, dtype=np.float64)
            stops.append(sp)
            stop_face.append(np.full(len(sp), g, dtype=np.int64))
        groups.append((tree, ptree, n_pts, n_rows))
        tabs.append((pts, cover))
        n_pts += len(pts)
        n_rows += len(cover)
        steps.append(step_m)
        radii.append(radius_m)
        stop_radii.append(f["stop_radius_m"])
    if not groups:
        return out
    if len(groups) == 1:
        pts_all, cover_all = tabs[0]
    else:
        pts_all = np.concatenate([t[0] for t in tabs])
        cover_all = np.concatenate([t[1] for t in tabs])
    walks = _fio_walk_all(groups, pts_all, cover_all, np.concatenate(starts), np.concatenate(heads),
                      np.concatenate(wface), n_grid, off_idx, steps, radii, threshold, max_steps,
                      np.concatenate(partner), stops=np.concatenate(stops) if stops else None,
                      stop_face=np.concatenate(stop_face) if stops else None,
                      stop_radii=stop_radii)
    for paths, go, p0, w0 in parts:
        for n, i in enumerate(go):
            fwd, back = walks[w0 + n], walks[w0 + n + len(go)]
            paths[i] = np.concatenate([back[::-1], p0[i:i + 1], fwd])
    return out


def _fio_translation(path2: np.ndarray, line_tol: float, frame) -> Translation:
    """fio._translation with np.mean, .max, .min and np.sqrt (55a52e5)."""
    mu = path2.mean(axis=0)
    if len(path2) >= 2:
        q = path2 - mu
        sxx, syy, sxy = float(q[:, 0] @ q[:, 0]), float(q[:, 1] @ q[:, 1]), float(q[:, 0] @ q[:, 1])
        phi = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)       # major axis of the scatter matrix
        d2 = np.array([np.cos(phi), np.sin(phi)])
        along = q @ d2
        perp = q @ np.array([-d2[1], d2[0]])
        length = float(along.max() - along.min())
        resid = float(np.sqrt(np.mean(perp ** 2)))
    else:
        d2, length, resid = np.array([1.0, 0.0]), 0.0, 0.0
    is_line = bool(len(path2) >= 3 and resid <= line_tol)
    if frame is None:
        origin, axes = np.zeros(3), np.array([[1.0, 0, 0], [0, 1.0, 0]])
    else:
        origin, axes = np.asarray(frame[0], float), np.asarray(frame[1], float)
    d3 = d2 @ axes
    d3 = d3 / _vec_norm(d3)
    return Translation(path_m=origin + path2 @ axes, direction=d3, point_m=origin + mu @ axes,
                       length_m=length, residual_m=resid, is_line=is_line)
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
            return med if med > 0.0 else _fep_distinct_spacing(p2, hint_m)
    tree = cKDTree(p2, balanced_tree=False, compact_nodes=False, leafsize=32)  # faster build, same queries
    d, _ = tree.query(q, k=2)
    med = float(np.median(d[:, 1]))
    return med if med > 0.0 else _fep_distinct_spacing(p2, hint_m)


def _fep_distinct_spacing(p2: np.ndarray, hint_m: float | None) -> float:
    """fep._distinct_spacing: the spacing of the distinct points where the median is 0."""
    u = np.unique(p2, axis=0)
    return fep_point_spacing(u, hint_m) if len(u) < len(p2) else 0.0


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


def _top_per_bin(b: np.ndarray, v: np.ndarray) -> np.ndarray:
    """fep._top_per_bin before the kernels (numpy): the index of the largest ``v`` in
    each bin ``b`` (the first such index on a tie), bins ascending: the first index per
    bin of ``np.lexsort((-v, b))``; for many points by a stable sort of the bins alone
    (a radix sort for bins below 2^16) and the bins' maxima."""
    n = len(b)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if n < 1024 or int(b.min()) < 0 or int(b.max()) >= 1 << 16:
        # few points (the lexsort is cheaper than the extra passes) or wide bins
        order = np.lexsort((-v, b))
        first = np.ones(n, bool)
        first[1:] = b[order][1:] != b[order][:-1]
        return np.compress(first, order)
    ob = np.argsort(b.astype(np.uint16), kind="stable")
    bs = b.take(ob)
    vs = v.take(ob)
    start = np.ones(n, bool)
    np.not_equal(bs[1:], bs[:-1], out=start[1:])
    starts = np.flatnonzero(start)
    counts = np.diff(np.append(starts, n))
    top = vs == np.repeat(np.maximum.reduceat(vs, starts), counts)
    hit = np.flatnonzero(top)
    gid = np.cumsum(start) - 1                   # the bin group of each sorted position
    g = gid.take(hit)
    first = np.ones(len(hit), bool)
    np.not_equal(g[1:], g[:-1], out=first[1:])
    return ob.take(np.compress(first, hit))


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
    return q.take(_top_per_bin(b, rad), axis=0)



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
