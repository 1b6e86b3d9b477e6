"""Step 4a of the segmentation: segments from the normal clusters, and their growth.

Connected components of each normal cluster minus the edges (kept when large
enough for their depth), a least-squares plane per segment from its moments,
growth of each segment into the unlabelled edge band by the point-to-plane
distance (noise model at the pixel's depth), and the leftovers: planar blobs of
still unlabelled pixels found by a vectorised 3-point RANSAC.  The leftovers' pixels
near a crease with a seed segment then go to the side of the crease line (where the
two planes meet along the pixel's ray) they lie on (:func:`_settle_bands`).
"""
from __future__ import annotations

import cv2
import numpy as np

from .edges import _cc_labels
from .normals import depth_jump_threshold_m, effective_sigma_m
from .planes import fit_plane, plane_from_moments, planes_from_moments
from .merge import _step_beyond_turn
from .regions import _UnionFind, _is_curved, _moments


def _kept_components(runs, z_flat: np.ndarray, ncc: int, face_px: float,
                     seed_depths_finite: bool):
    """Which components 1..ncc-1 hold at least ``max(0.5 (face_px / zmean)^2, 12)`` pixels.

    ``zmean`` is a component's mean depth (metres, clipped below at 0.1).  The count
    alone decides outside [12, 0.5 (face_px / 0.1)^2): the bound is at most that (the
    same operations on the clip), so only the components in between need their depths;
    their sums are taken run by run (``np.add.reduceat``'s sums over the same runs, in
    the same order), of their runs' pixels alone.  A NaN mean fails the test, so when
    some component pixel may lack a depth (``seed_depths_finite`` False) every mean is
    taken.

    Parameters
    ----------
    runs : tuple of ndarray
        :func:`_label_runs` of the flat component labels (0 = background): first
        index, label (int64) and length of each run.
    z_flat : ndarray (H * W,) float32
        Depth of every pixel, metres (NaN where missing).
    ncc : int
        Number of component labels, background included (``connectedComponents``').
    face_px : float
        Side of the smallest face, pixels at 1 m depth (``min_face_m * focal``).
    seed_depths_finite : bool
        True when no component pixel has a NaN depth (the counts may then decide alone).

    Returns
    -------
    ndarray (ncc - 1,) bool
        Kept, per component 1..ncc-1.
    """
    starts, run_lab, run_len = runs
    cnt = np.bincount(run_lab, run_len, minlength=ncc)[:ncc].astype(np.int64)[1:]
    top = max((face_px / 0.1) ** 2 * 0.5, 12.0)
    if seed_depths_finite:
        keep = cnt >= top
        need = (cnt >= 12.0) & ~keep
    else:
        keep = np.zeros(len(cnt), bool)
        need = np.ones(len(cnt), bool)
    if not need.any():
        return keep
    # the runs of the components in between, their pixels packed run after run
    mine = run_lab >= 1
    mine[mine] = need[run_lab[mine] - 1]
    rl = run_lab[mine]
    run_sum = _run_sums(z_flat, starts[mine], run_len[mine])
    zsum = np.bincount(rl, run_sum, minlength=ncc)[:ncc][1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        zmean = zsum[need] / np.maximum(cnt[need], 1)
    min_px = np.maximum((face_px / np.maximum(zmean, 0.1)) ** 2 * 0.5, 12.0)
    keep[need] = cnt[need] >= min_px
    return keep


def _run_sums(values: np.ndarray, starts: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """float64 sums of ``values[starts[i]:starts[i] + lens[i]]`` (lens >= 1, runs ascending
    and disjoint), as ``np.add.reduceat`` over the whole array gives them: the runs'
    values are packed one after the other and reduced there (the same values in the same
    order: the same bits, without converting the values outside the runs)."""
    if len(starts) == 0:
        return np.zeros(0)
    out0 = np.cumsum(lens) - lens
    px = np.repeat(starts - out0, lens)
    px += np.arange(int(lens.sum()), dtype=np.int64)
    return np.add.reduceat(values[px].astype(np.float64), out0)


def _label_runs(lab: np.ndarray):
    """Runs of equal values of the non-empty flat ``lab``: first index, label (int64), length."""
    starts = np.flatnonzero(lab[1:] != lab[:-1])
    starts += 1
    starts = np.concatenate(([0], starts))
    run_lab = lab[starts].astype(np.int64)
    run_len = np.diff(np.append(starts, len(lab)))
    return starts, run_lab, run_len


def _mask_label_runs(mask: np.ndarray, lab: np.ndarray):
    """:func:`_label_runs` of the flat ``lab`` (H, W) of the components of ``mask`` (H, W):
    the same three arrays, from the one-byte mask.

    ``lab`` is 0 off the mask and the same on any two foreground pixels side by side in a
    row (4- or 8-connected components).  Two flat neighbours ``i - 1, i`` then differ in
    label exactly where they differ in the mask, or where both are foreground across a row
    end (``i`` a multiple of W: the last pixel of one row and the first of the next, not
    neighbours in the image); those few pixels alone have their labels compared.  A
    comparison of bytes instead of int32 labels, the same run starts.
    """
    h, w = mask.shape
    m = mask.reshape(-1).view(np.uint8)
    flat = lab.reshape(-1)
    change = m[1:] != m[:-1]
    row0 = np.arange(w, h * w, w)
    row0 = row0[(m[row0 - 1] != 0) & (m[row0] != 0)]
    change[row0[flat[row0 - 1] != flat[row0]] - 1] = True
    starts = np.flatnonzero(change)
    starts += 1
    starts = np.concatenate(([0], starts))
    run_lab = flat[starts].astype(np.int64)
    run_len = np.diff(np.append(starts, len(flat)))
    return starts, run_lab, run_len


def _planes_from(cnt, s, so, idx) -> list:
    """The least-squares planes of the labels ``idx`` from the moments ``(cnt, s, so)``."""
    idx = np.asarray(list(idx), np.int64)
    return planes_from_moments(np.asarray(cnt)[idx], np.asarray(s)[idx], np.asarray(so)[idx]) \
        if len(idx) else []


def _grow(seg, planes, cloud, focal, noise, grow_sigma, grow_px, normals, free_idx,
          inplace: bool = False):
    """Give unlabelled valid pixels near a segment to it when they lie on its plane.

    ``free_idx`` are the flat indices (ascending) of the unlabelled valid pixels (see
    :func:`_nearest_segment`); ``normals`` (H, W, 3) or None (no normal test);
    ``inplace`` writes the grown pixels into ``seg`` (C-contiguous) instead of a copy.
    """
    h, w = seg.shape
    ci, near = _nearest_segment(seg, grow_px, free_idx)
    if len(ci) == 0:
        return seg
    nrm = np.array([pl.normal if pl is not None else (np.nan,) * 3 for pl in planes])
    off = np.array([pl.offset_m if pl is not None else np.nan for pl in planes])
    # (N, 3) row gathers by take (3x faster than fancy indexing, the same rows)
    nrm_near = nrm.take(near, axis=0)
    pts = cloud.reshape(-1, 3).take(ci, axis=0).astype(np.float64)
    d = np.abs(np.einsum("ij,ij->i", pts, nrm_near) + off[near])
    zz = pts[:, 2]
    thr = grow_sigma * effective_sigma_m(zz, focal, noise) + 0.5 * zz / focal
    ok = d <= thr
    if normals is not None:
        # a pixel whose own normal turns away from the plane by more than 45 deg belongs
        # to another face (a narrow one wholly inside the edge band), not to this plane
        nn = normals.reshape(-1, 3).take(ci, axis=0).astype(np.float64)
        cosn = np.einsum("ij,ij->i", nn, nrm_near)
        ok &= ~(cosn < np.cos(np.deg2rad(45.0)))   # NaN normals do not veto
    out = seg.reshape(-1) if inplace else seg.copy().reshape(-1)
    out[ci[ok]] = near[ok]
    return out.reshape(h, w)


def _settle_bands(seg, band_idx, planes, cloud, focal, noise, grow_sigma, grow_px,
                  first_new: int, normals=None, inplace: bool = False,
                  min_face_m: float | None = None):
    """Give the leftovers' pixels on a seed segment's side of their crease back to it.

    The leftovers (:func:`_leftovers`) made segments of blobs of edge-band pixels that
    growth left (narrow faces wholly inside the band), with planes fitted to the blobs
    to within the noise: near a crease a blob also takes its neighbours' band pixels,
    which lie on both planes within the noise there.  Which face such a pixel belongs to
    is decided by the crease rule instead (:func:`_crease_winner`): the pixel goes to
    a neighbouring seed segment (an index below ``first_new``: planes fitted to
    edge-free interiors) when that plane holds it and it lies on that segment's side of
    the line where the two planes meet.  A leftover segment that this leaves with fewer
    pixels than a smallest face at its mean depth (``min_face_m``, the bound the
    leftovers' blobs met when they became segments) is no face: its pixels are
    unlabelled again and growth (:func:`_grow`, the same plane and normal tests as for
    every other band pixel) gives them to the segment beside them whose plane holds
    them; the rest stay unlabelled.

    Parameters
    ----------
    seg : ndarray (H, W) int
        Segment per pixel (-1 unlabelled); segments ``first_new`` and up are the
        leftovers'.
    band_idx : ndarray (M,) int64
        Flat indices (ascending) of the pixels that were no seed (the edge bands before
        the first growth); the leftovers' pixels are among them.
    planes : list of Plane or None
        Plane of every segment.
    cloud : ndarray (H, W, 3) float32
        Organized points, metres.
    focal : float
        Focal length, pixels.
    noise : SensorNoise
        Depth-noise model (scaled to the scan).
    grow_sigma : float
        A plane holds a point within this many noise sigmas at its depth (plus half a
        point spacing), as in growth.
    grow_px : int
        Width of the edge band, pixels (growth's reach).
    first_new : int
        First segment index made by the leftovers.
    normals : ndarray (H, W, 3) or None
        Per-pixel normals (None: no normal test).
    inplace : bool
        Write into ``seg`` (C-contiguous) instead of a copy.
    min_face_m : float or None
        Side of the smallest face, metres (None: no bound after settling).

    Returns
    -------
    seg : ndarray (H, W) int
    n_segments : int
        The number of segments (``len(planes)`` less the leftovers dropped; the ones
        after a dropped one are numbered down).
    """
    k = len(planes)
    if first_new >= k or first_new <= 0 or len(band_idx) == 0:
        return seg, k
    h, w = seg.shape
    flat = seg.reshape(-1)
    lab = flat[band_idx]
    mine = lab >= first_new
    ci, near = band_idx[mine], lab[mine]
    if len(ci) == 0:
        return seg, k
    tab = _plane_table(planes)
    pts = cloud.reshape(-1, 3).take(ci, axis=0).astype(np.float64)
    sig = effective_sigma_m(pts[:, 2], focal, noise)
    thr = grow_sigma * sig + 0.5 * pts[:, 2] / focal
    nn = None if normals is None else normals.reshape(-1, 3).take(ci, axis=0).astype(np.float64)
    best = _crease_winner(seg, ci, near, pts, thr, sig, tab, first_new, focal, int(grow_px), nn)
    moved = best != near
    if not moved.any():
        return seg, k
    out = flat if inplace else flat.copy()
    out[ci[moved]] = best[moved]
    if min_face_m is not None:
        drop, freed = _drop_small(out, ci, near, moved, pts[:, 2], first_new, k, focal,
                                  min_face_m)
        if len(drop):
            if len(freed):
                out = _grow(out.reshape(h, w), planes, cloud, focal, noise, grow_sigma,
                            grow_px, normals, freed, inplace=True).reshape(-1)
            # the segments after a dropped one move down (their order kept): segments
            # are numbered 0..K-1 without gaps
            new = np.arange(k, dtype=np.int64)
            gone = np.zeros(k, bool)
            gone[drop] = True
            new[~gone] = np.arange(k - len(drop))
            sel = band_idx[out[band_idx] >= first_new]
            out[sel] = new[out[sel]]
            k -= len(drop)
    return out.reshape(h, w), k


def _drop_small(out, ci, near, moved, z, first_new: int, k: int, focal: float,
                min_face_m: float):
    """Unlabel (in ``out``, flat) the leftover segments that settling shrank below the
    smallest face at their mean depth (:func:`_blob_segments`' bound: ``(min_face_m *
    focal / z)**2`` px, at least 20); ``ci``/``near`` their pixels and segments before
    settling, ``moved`` those it moved, ``z`` their depths, metres.  Returns the segments
    dropped and the flat indices (ascending) of the pixels unlabelled."""
    lost = np.unique(near[moved])
    if len(lost) == 0:
        return lost, ci[:0]
    lab = out[ci]
    stay = lab >= first_new
    area = np.bincount(lab[stay], minlength=k)[lost]
    zs = np.bincount(lab[stay], z[stay], minlength=k)[lost]
    zmean = zs / np.maximum(area, 1)
    min_px = _blob_bound_px(zmean, min_face_m, focal)
    small = lost[area < min_px]                    # (a segment that settling emptied too)
    if len(small) == 0:
        return small, ci[:0]
    drop = np.zeros(k, bool)
    drop[small] = True
    sel = stay.copy()
    sel[stay] = drop[lab[stay]]
    out[ci[sel]] = -1
    return small, ci[sel]


def _plane_table(planes):
    """Normals (K, 3), offsets (K,) and centroids (K, 3) of ``planes`` (NaN for None)."""
    nan3 = (np.nan,) * 3
    nrm = np.array([pl.normal if pl is not None else nan3 for pl in planes], np.float64)
    off = np.array([pl.offset_m if pl is not None else np.nan for pl in planes], np.float64)
    cen = np.array([pl.centroid_m if pl is not None else nan3 for pl in planes], np.float64)
    return nrm.reshape(-1, 3), off, cen.reshape(-1, 3)


def _crease_winner(seg, ci, near, pts, thr, sig, tab, first_new: int, focal: float,
                   band_px: int, nn=None):
    """The crease rule: the segment each pixel goes to, its own (``near``) or a seed neighbour.

    The candidate ``b`` is the lowest seed segment (index below ``first_new``) within
    ``band_px // 2`` px of the pixel (:func:`_seed_candidate`; where two seed segments
    share the window the other is not tried, so the result depends on their numbering:
    a known gap, trying both changes the three-object scenes); it wins the pixel from
    the pixel's own segment ``a`` (a leftover's) when

    * ``b``'s plane holds it: within ``thr`` metres (``grow_sigma`` noise sigmas at its
      depth plus half a point spacing), and no more than one noise sigma (``sig``)
      farther from it than ``a``'s plane; and its own normal (``nn``, None: no test)
      not turned away from ``b``'s plane by more than :data:`_SETTLE_MAX_TURN_DEG`;
    * the crease line of the two planes (their 3-D intersection) passes within
      ``band_px / 2`` point spacings of it, the reach of the candidate's window
      (parallel or far-apart planes have no crease in the band);
    * it lies on ``b``'s side of that line.  The side is the sign of ``z_a - z_b``, the
      depths of the two planes along the pixel's ray (its point's direction, not its
      measured depth: the test is free of the depth noise), compared with the sign at
      the centroid of the smaller of the two segments, by their pixels in ``seg`` (on
      every second row and column; a face lies on its side of each of its edges; the
      larger one may be the support, which wraps around objects).

    Returns
    -------
    ndarray (N,)
        The winning segment per pixel.
    """
    best = near.copy()
    alt = _seed_candidate(seg, ci, max(1, band_px // 2), first_new)
    nrm, off, cen = tab
    o = np.flatnonzero(alt >= 0)
    if len(o) == 0:
        return best
    # the tests in turn, each on the pixels that passed the ones before (cheapest first)
    b, p = alt[o], pts[o]
    nb = nrm.take(b, axis=0)
    db_ = np.einsum("ij,ij->i", p, nb)              # p . n_b
    sb = db_ + off[b]
    dist_b = np.abs(sb)
    k = np.flatnonzero(dist_b <= thr[o])
    o, b, p, nb, db_, sb, dist_b = o[k], b[k], p[k], nb[k], db_[k], sb[k], dist_b[k]
    a = near[o]
    na = nrm.take(a, axis=0)
    da = np.einsum("ij,ij->i", p, na)
    sa = da + off[a]
    ok = dist_b <= np.abs(sa) + sig[o]
    if nn is not None:
        # nor a pixel whose own normal turns away from b's plane (NaN normals do not veto)
        ok &= ~(np.einsum("ij,ij->i", nn[o], nb) < np.cos(np.deg2rad(_SETTLE_MAX_TURN_DEG)))
    c = np.einsum("ij,ij->i", na, nb)
    with np.errstate(divide="ignore", invalid="ignore"):
        # squared distance to the planes' intersection line (the component of the
        # offset in the span of the two normals)
        dl2 = (sa * sa - 2.0 * c * sa * sb + sb * sb) / (1.0 - c * c)
    ok &= dl2 <= (0.5 * band_px * p[:, 2] / focal) ** 2
    k = np.flatnonzero(ok)
    if len(k) == 0:
        return best
    o, a, b, da, db_ = o[k], a[k], b[k], da[k], db_[k]
    # the segments' sizes by their pixels, all on one grid (the planes' n_points are on
    # different scales: the seeds' moments every third pixel, the leftovers' all of
    # them); every second row and column (a quarter of the pass's time)
    npx = np.bincount(seg[::2, ::2].reshape(-1) + 1, minlength=len(off) + 1)[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        # z_a - z_b along the pixel's ray, over its z: off_b / (ray . n_b) - off_a / (ray . n_a)
        sp = off[b] / db_ - off[a] / da
        rb = npx[b] <= npx[a]                       # b the smaller: its centroid the reference
        r = np.where(rb, b, a)
        # the same at the reference centroid
        cr = cen.take(r, axis=0)
        sr = off[b] / np.einsum("ij,ij->i", cr, nrm.take(b, axis=0)) - \
            off[a] / np.einsum("ij,ij->i", cr, nrm.take(a, axis=0))
    across = np.where(rb, sp * sr > 0, sp * sr < 0)
    best[o[across]] = b[across]
    return best


#: Largest angle, degrees, between a band pixel's own normal and a seed segment's plane
#: for the crease rule of :func:`_crease_winner` to give the pixel to that segment.  The
#: normals are averaged over a window that straddles the crease, so a band pixel's normal
#: lies between its two faces' (up to 60 deg off its own face's where a narrow face
#: shares the window); one nearly perpendicular to the plane is on a surface that turns
#: away from it (a can's side at its cap's rim), not in that face's band.
_SETTLE_MAX_TURN_DEG = 75.0


def _seed_candidate(seg, ci, r: int, first_new: int) -> np.ndarray:
    """The lowest seed segment (index below ``first_new``) within ``r`` px of each pixel.

    The minimum of the seed segments' labels over the (2 r + 1) square window around
    each pixel ``ci`` (flat indices, ascending), by one erosion (uint16, on the box of
    ``ci`` plus ``r``); -1 where the window holds no seed segment.
    """
    h, w = seg.shape
    if len(ci) == 0 or first_new >= 65535:
        return np.full(len(ci), -1, np.int64)
    ys, xs = ci // w, ci % w
    y0, y1 = max(int(ys[0]) - r, 0), min(int(ys[-1]) + 1 + r, h)
    x0, x1 = max(int(xs.min()) - r, 0), min(int(xs.max()) + 1 + r, w)
    crop = seg[y0:y1, x0:x1]
    lo = np.where((crop >= 0) & (crop < first_new), crop, 65535).astype(np.uint16)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * r + 1, 2 * r + 1))
    mn = cv2.erode(lo, k).reshape(-1)[(ys - y0) * (x1 - x0) + (xs - x0)].astype(np.int64)
    mn[mn == 65535] = -1
    return mn


def _nearest_segment(seg: np.ndarray, max_px: float, free_idx: np.ndarray):
    """Unlabelled valid pixels within ``max_px`` of a segment, and that segment.

    The nearest labelled pixel is OpenCV's (``distanceTransformWithLabels``, L2 3x3
    chamfer, ``DIST_LABEL_PIXEL``), taken on the box of the unlabelled valid pixels
    plus a margin: every chamfer step costs at least 0.955 and moves one pixel (two
    for the 5x5 entries, at 2.197), so a path of length <= ``max_px`` from such a
    pixel stays within ``ceil(max_px / 0.955)`` pixels of it, and the passes give
    every pixel within that length of a labelled pixel the same distance and label as
    on the whole image (the box's edge is as far as the image's).

    ``free_idx`` are the flat indices (ascending) of the unlabelled valid pixels (the
    caller's list, kept from the previous step): their mask, box and coordinates come
    without a pass over the image; the unlabelled pixels are taken per crop.

    Returns
    -------
    ci : ndarray (N,) int64
        Flat indices of the pixels, ascending.
    near : ndarray (N,)
        The segment of each one's nearest labelled pixel.
    """
    h, w = seg.shape
    if len(free_idx) == 0:
        return np.zeros(0, np.int64), np.zeros(0, seg.dtype)
    free = np.zeros(h * w, bool)
    free[free_idx] = True
    free = free.reshape(h, w)
    yx = (free_idx // w, free_idx % w)
    box = (int(yx[0][0]), int(yx[0][-1]) + 1, int(yx[1].min()), int(yx[1].max()) + 1)
    reach = int(np.ceil(max_px / 0.955)) + 3
    y0, y1 = max(box[0] - reach, 0), min(box[1] + reach, h)
    x0, x1 = max(box[2] - reach, 0), min(box[3] + reach, w)
    # sparse free pixels: one transform per tile of them; dense: one over their box
    tiles = _free_tiles((h, w), yx, reach, (y1 - y0) * (x1 - x0)) or [box]
    return _nearest_in_tiles(seg, free, tiles, reach, max_px)


#: Tile side of :func:`_free_tiles`, pixels.
_GROW_TILE = 64

#: Largest share of free pixels in their box for which :func:`_free_tiles` tries tiles.
_SPARSE_FREE = 0.02


def _free_tiles(shape, yx, reach: int, box_area: int, share: float = 0.5):
    """Boxes of the free pixels per tile, when their crops cost well under the whole box.

    The image is cut into ``_GROW_TILE`` square tiles; each tile holding free pixels
    gives the bounding box of those pixels.  When that box plus ``reach`` on every side,
    summed over the tiles, covers less than ``share`` of ``box_area`` (the free pixels'
    box with the same margin), the boxes are returned (in raster order of the tiles),
    else None (dense free pixels: one distance transform over the box is cheaper).

    Parameters
    ----------
    shape : (H, W)
        The image's.
    yx : tuple of ndarray (N,) int64
        The free pixels' rows and columns, in raster order.
    reach : int
        Margin of every crop, pixels.
    box_area : int
        Pixels of the single crop, for the comparison.
    share : float

    Returns
    -------
    list of (y0, y1, x0, x1) or None
    """
    h, w = shape
    t = _GROW_TILE
    nh, nw = -(-h // t), -(-w // t)
    y, x = yx
    # free pixels over 2 % of the box (edge bands all over the first growth pass): dense,
    # one transform
    if min(h, w) < 2 or len(y) == 0 or len(y) > _SPARSE_FREE * box_area:
        return None
    tid = (y // t) * nw + x // t
    order = np.argsort(tid, kind="stable")
    tid = tid[order]
    first = np.empty(len(tid), bool)
    first[0] = True
    np.not_equal(tid[1:], tid[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    if len(starts) > share * nh * nw:
        return None
    y, x = y[order], x[order]
    y0, y1 = np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts) + 1
    x0, x1 = np.minimum.reduceat(x, starts), np.maximum.reduceat(x, starts) + 1
    area = (np.minimum(y1 + reach, h) - np.maximum(y0 - reach, 0)) * \
        (np.minimum(x1 + reach, w) - np.maximum(x0 - reach, 0))
    if int(area.sum()) >= share * box_area:
        return None
    return _join_tiles(tid[starts], y0, y1, x0, x1, area, (h, w), reach)


#: Pixels of distance transform that cost as much as one more crop in
#: :func:`_nearest_in_tiles` (its fixed per-crop work: the slices, the transform's set-up
#: and the gathers): :func:`_join_tiles` weighs a crop as its pixels plus this, so that a
#: group of small tiles is joined when one box is cheaper than their separate calls.
_CROP_COST_PX = 6000


def _join_tiles(tid, y0, y1, x0, x1, area, shape, reach: int) -> list:
    """The tile boxes of :func:`_free_tiles`, each group of touching tiles as one box when cheaper.

    Tiles that touch (8-connected on the tile grid) form a group; the group's box
    (the union of its tiles' boxes) replaces them when its crop (plus ``reach``) costs
    less than theirs, counting :data:`_CROP_COST_PX` pixels per crop, and when the box
    overlaps no tile of another group (every free pixel stays in one box only).

    Parameters
    ----------
    tid : ndarray (T,) int64
        Tile index ``row * nw + column`` of each box, ascending.
    y0, y1, x0, x1 : ndarray (T,) int64
        The boxes of the tiles' free pixels (end exclusive).
    area : ndarray (T,)
        Their crops' pixels (box plus ``reach``, within the image).
    shape : (H, W)
        The image's.
    reach : int

    Returns
    -------
    list of (y0, y1, x0, x1)
        Boxes holding every free pixel in exactly one box, ordered by their first tile
        (two joined groups' boxes may overlap, but only over tiles without free pixels).
    """
    boxes = list(zip(y0.tolist(), y1.tolist(), x0.tolist(), x1.tolist()))
    if len(boxes) < 2:
        return boxes
    h, w = shape
    t = _GROW_TILE
    nh, nw = -(-h // t), -(-w // t)
    grid = np.zeros(nh * nw, np.uint8)
    grid[tid] = 1
    _, glab = cv2.connectedComponents(grid.reshape(nh, nw), connectivity=8)
    glab = glab.reshape(-1)
    gid = glab[tid]
    if len(np.unique(gid)) == len(gid):
        return boxes                              # no two tiles touch
    out = []
    done = set()
    for i in range(len(boxes)):
        g = int(gid[i])
        if g in done:
            continue
        done.add(g)
        mem = np.flatnonzero(gid == g)
        if len(mem) == 1:
            out.append(boxes[i])
            continue
        gy0, gy1 = int(y0[mem].min()), int(y1[mem].max())
        gx0, gx1 = int(x0[mem].min()), int(x1[mem].max())
        ga = (min(gy1 + reach, h) - max(gy0 - reach, 0)) * \
            (min(gx1 + reach, w) - max(gx0 - reach, 0))
        tiles_cost = int(area[mem].sum()) + _CROP_COST_PX * (len(mem) - 1)
        sub = glab.reshape(nh, nw)[gy0 // t:(gy1 - 1) // t + 1, gx0 // t:(gx1 - 1) // t + 1]
        if ga < tiles_cost and not np.any((sub != 0) & (sub != g)):
            out.append((gy0, gy1, gx0, gx1))
        else:
            out.extend(boxes[j] for j in mem.tolist())
    return out


def _nearest_in_tiles(seg, free, tiles, reach: int, max_px: float):
    """:func:`_nearest_segment` by one distance transform per tile box of :func:`_free_tiles`
    (or, for dense free pixels, per the one box of them all).

    Each box of a tile's free pixels is transformed on its crop with ``reach`` pixels
    of margin, the same margin :func:`_nearest_segment` gives the box of all free
    pixels: a pixel within ``max_px`` of a labelled pixel has the same distance and
    label on any crop that holds its ``reach`` neighbourhood (see there).  Each box
    reads its own free pixels only (``free``, the mask of the unlabelled valid pixels);
    every free pixel is in exactly one box, so the pixels are sorted back into raster
    order (each once).  The unlabelled pixels are taken per crop.
    """
    h, w = seg.shape
    ci_l, near_l = [], []
    for ty0, ty1, tx0, tx1 in tiles:
        y0, y1 = max(ty0 - reach, 0), min(ty1 + reach, h)
        x0, x1 = max(tx0 - reach, 0), min(tx1 + reach, w)
        u = seg[y0:y1, x0:x1] < 0                 # the unlabelled pixels of the crop
        seg_of_zero = seg[y0:y1, x0:x1][~u]
        if len(seg_of_zero) == 0:
            continue              # no labelled pixel within reach of the tile's pixels
        dist, lab = cv2.distanceTransformWithLabels(u.view(np.uint8), cv2.DIST_L2, 3,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
        at = (slice(ty0 - y0, ty1 - y0), slice(tx0 - x0, tx1 - x0))
        cand = free[ty0:ty1, tx0:tx1] & (dist[at] <= max_px)
        f = np.flatnonzero(cand)             # raster order (2-D np.nonzero: 3x slower)
        if len(f) == 0:
            continue
        tw = tx1 - tx0
        yy, xx = f // tw, f % tw
        near_l.append(seg_of_zero[lab[at][yy, xx] - 1])
        ci_l.append((yy + ty0) * w + (xx + tx0))
    if not ci_l:
        return np.zeros(0, np.int64), np.zeros(0, seg.dtype)
    if len(ci_l) == 1:  # one tile: already in raster order
        return ci_l[0], near_l[0]
    ci = np.concatenate(ci_l)
    near = np.concatenate(near_l)
    order = np.argsort(ci, kind="stable")
    return ci[order], near[order]


def _lone_pixels(ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """Which of the pixels (rows ``ys`` ascending, columns ``xs``: raster order) have none
    of the others among their 8 neighbours."""
    y0, x0 = int(ys[0]), int(xs.min())
    pw = int(xs.max()) - x0 + 3
    at = (ys - (y0 - 1)) * pw + (xs - (x0 - 1))     # on the box plus a 1 px margin
    occ = np.zeros((int(ys[-1]) - y0 + 3) * pw, bool)
    occ[at] = True
    lone = np.ones(len(at), bool)
    for off in (-pw - 1, -pw, -pw + 1, -1, 1, pw - 1, pw, pw + 1):
        lone &= ~occ[at + off]
    return lone


def _leftovers(seg, nseg, allowed, chans, focal, noise, p, free_idx, inplace: bool = False,
               steps=None):
    """Add planar connected blobs of unlabelled pixels as new segments (and their planes).

    The blobs (8-connected) are of the unlabelled valid pixels ``free_idx`` (flat
    indices, ascending) that ``allowed`` admits (a mask that excludes some of them, the
    depth jumps; None: none excluded), read only there.  ``inplace`` writes the new
    segments into ``seg`` (C-contiguous) instead of a copy.  ``steps`` (H, W) bool or
    None: the depth steps (every depth-edge pixel, specks included); a blob that falls
    apart into two or more big parts without them is those parts (see
    :func:`_step_parts`).  See :func:`_blob_segments`.
    """
    w = seg.shape[1]
    idx = free_idx if allowed is None else free_idx[allowed.reshape(-1)[free_idx]]
    if len(idx) == 0:
        return seg, nseg, []
    ys, xs = idx // w, idx % w
    # single free pixels (no free one of their 8 neighbours) are blobs of one pixel,
    # never big enough: left out, they do not stretch the box over the image (the
    # other blobs keep their order: Grana's numbering follows their first 2 x 2
    # block, and a pixel alone shares no block with another blob)
    lone = _lone_pixels(ys, xs)
    if lone.any():
        keep = ~lone
        idx, ys, xs = idx[keep], ys[keep], xs[keep]
        if len(idx) == 0:
            return seg, nseg, []
    # The blobs on the box of the free pixels, its corner at even coordinates: Grana's
    # labelling scans 2 x 2 blocks, and on the same block grid the blocks outside the box
    # hold no pixel, so the blobs are numbered as on the whole image.
    y0, x0 = int(ys[0]), int(xs.min())
    y0, y1, x0, x1 = y0 - y0 % 2, int(ys[-1]) + 1, x0 - x0 % 2, int(xs.max()) + 1
    bw = x1 - x0
    loc = (ys - y0) * bw + (xs - x0)         # ascending: the box's raster order
    sub = np.zeros((y1 - y0) * bw, bool)
    sub[loc] = True
    n, lab = _cc_labels(sub.reshape(y1 - y0, bw).view(np.uint8))
    if n <= 1:
        return seg, nseg, []
    labf = lab.reshape(-1)[loc] - 1          # blob index 0..n-2 of each pixel
    if steps is not None:
        idx, labf, n = _step_parts(idx, labf, n, loc, (y1 - y0, bw), steps, chans, focal,
                                   noise, p)
    return _blob_segments(seg, nseg, idx, labf, n - 1, chans, focal, noise, p, inplace)


def _step_parts(idx, labf, n: int, loc, box_shape, steps, chans, focal, noise, p):
    """The blobs of :func:`_leftovers`, each cut into its parts off the depth steps when
    two or more of them are big.

    A blob of edge-band pixels can join the narrow faces of two objects through the
    band around a depth step between them (the step's specks, which the blobs admit,
    or pixels beside them).  Without the ``steps`` pixels the blob's 8-connected parts
    are taken; when two or more of them hold a smallest face's pixels at their mean
    depth (the bound of :func:`_blob_segments`) and the steps between two of them are
    jumps, the blob is replaced by its parts (its step pixels and small parts are left
    to growth; two parts that touch through step pixels without a jump between them
    stay one, two that do not touch are neither joined nor cut by that pair, so a
    chain of three parts with two jumps gives three).  A jump: at the step pixels within
    2 px of both parts, the two parts' mean depths over the 5 x 5 window differ by more
    than a continuous surface makes over 4 px (the median excess over
    :func:`perception.normals.depth_jump_threshold_m`, ``p.jump_sigma``): a face at
    grazing incidence, or two faces' crease, leaves specks of depth edges that cut its
    blob as well, a few cm deep; an occlusion between two objects is deeper.  Every
    other blob stays whole.

    Parameters
    ----------
    idx : ndarray (N,) int64
        The blobs' pixels (flat indices, ascending).
    labf : ndarray (N,) int64
        Their blob, 0..n-2.
    n : int
        Blob count plus one.
    loc : ndarray (N,) int64
        Their flat index in the box of shape ``box_shape`` (its raster order).
    box_shape : tuple of int
        (rows, columns) of the blobs' bounding box, pixels.
    steps : ndarray (H, W) bool
        The depth steps (every depth-edge pixel).
    chans, focal, noise, p
        As for :func:`_blob_segments` (``noise``: the sensor model, scaled to the data).

    Returns
    -------
    idx, labf, n
        Unchanged (the same objects) when no blob is cut, else the kept pixels, their
        blob (the uncut blobs first in their order, then the parts) and the count plus one.
    """
    on_step = steps.reshape(-1)[idx]
    if not on_step.any():
        return idx, labf, n
    nb = n - 1
    touched = np.zeros(nb, bool)
    touched[labf[on_step]] = True
    pick = touched[labf] & ~on_step
    if not pick.any():
        return idx, labf, n
    sub = np.zeros(box_shape[0] * box_shape[1], bool)
    sub[loc[pick]] = True
    n2, lab2 = _cc_labels(sub.reshape(box_shape).view(np.uint8), "spaghetti")
    if n2 <= 2:
        return idx, labf, n
    part = lab2.reshape(-1)[loc[pick]] - 1           # 0..n2-2
    area = np.bincount(part, minlength=n2 - 1)
    zmean = np.bincount(part, chans[2][idx[pick]], minlength=n2 - 1) / np.maximum(area, 1)
    min_px = _blob_bound_px(zmean, p.min_face_m, focal)
    big = area >= min_px
    parent = np.zeros(n2 - 1, np.int64)
    parent[part] = labf[pick]
    n_big = np.bincount(parent[big], minlength=nb)
    cut = n_big >= 2
    if not cut.any():
        return idx, labf, n
    # the big parts of a blob in groups: two parts stay one unless the depth steps between
    # them are jumps no continuous surface makes across the 5 px window (a face at grazing
    # incidence, or two faces' crease, leaves specks of depth edges that cut a blob too)
    group = np.arange(n2 - 1, dtype=np.int64)
    bw = box_shape[1]
    for b in np.flatnonzero(cut):                   # few: the blobs with two big parts
        mine = np.flatnonzero(big & (parent == b))
        inb = labf == b
        ly, lx = np.divmod(loc[inb], bw)
        oy, ox = int(ly.min()) - 2, int(lx.min()) - 2
        hb, wb = int(ly.max()) - oy + 3, int(lx.max()) - ox + 3
        zb = np.zeros((hb, wb), np.float32)
        zb[ly - oy, lx - ox] = chans[2][idx[inb]]
        stp = np.zeros((hb, wb), bool)
        sy, sx = np.divmod(loc[inb & on_step], bw)
        stp[sy - oy, sx - ox] = True
        py, px_ = np.divmod(loc[pick], bw)
        mean_z, near = [], []
        for q in mine:
            m = np.zeros((hb, wb), np.float32)
            sel = part == q
            m[py[sel] - oy, px_[sel] - ox] = 1.0
            cnt5 = cv2.boxFilter(m, -1, (5, 5), normalize=False,
                                 borderType=cv2.BORDER_CONSTANT)
            sum5 = cv2.boxFilter(m * zb, -1, (5, 5), normalize=False,
                                 borderType=cv2.BORDER_CONSTANT)
            mean_z.append(sum5 / np.maximum(cnt5, 1.0))
            near.append(cnt5 > 0)
        # parts that touch through step pixels are one unless a jump lies between them;
        # parts that do not touch are neither (a chain A-B-C of two jumps keeps A and C
        # apart); the blob is cut when a jump lies between two of the groups
        uf = _UnionFind(len(mine))
        jumps = []
        for i in range(len(mine)):
            for j in range(i + 1, len(mine)):
                con = stp & near[i] & near[j]
                if not con.any():
                    continue
                jump = np.abs(mean_z[i][con] - mean_z[j][con])
                thr = depth_jump_threshold_m(zb[con], 4.0, focal, noise, p.jump_sigma)
                if np.median(jump - thr) > 0:
                    jumps.append((i, j))
                else:
                    uf.union(i, j)
        roots = np.array([uf.find(i) for i in range(len(mine))])
        group[mine] = mine[roots]
        cut[b] = any(roots[i] != roots[j] for i, j in jumps)
    if not cut.any():
        return idx, labf, n
    code = labf.copy()
    in_cut = cut[labf]
    code[in_cut] = -1
    pk = np.flatnonzero(pick)
    keep_part = big & cut[parent]
    sel = keep_part[part]
    code[pk[sel]] = nb + group[part[sel]]
    ok = code >= 0
    idx, code = idx[ok], code[ok]
    _, labf = np.unique(code, return_inverse=True)
    return idx, labf.astype(np.int64), int(labf.max()) + 2


def _blob_bound_px(zmean_m, min_face_m: float, focal: float):
    """A smallest face's pixels at the mean depth ``zmean_m`` (metres, per blob):
    ``(min_face_m * focal / z)**2``, at least 20 (depths below 0.1 m count as 0.1 m).
    The bound a blob of leftover pixels meets to become a segment."""
    return np.maximum((min_face_m * focal / np.maximum(zmean_m, 0.1)) ** 2, 20.0)


def _blob_segments(seg, nseg, idx, labf, n_blobs: int, chans, focal, noise, p,
                   inplace: bool = False):
    """The segments and planes of :func:`_leftovers` from its blobs.

    ``idx`` are the blobs' pixels (flat indices, ascending), ``labf`` their blob
    (0..n_blobs-1, in the order in which Grana's labelling of the whole image numbers
    them, the parts of blobs that :func:`_step_parts` cut after the uncut blobs: the
    order of the new segments and of the RANSAC draws).  A blob of a smallest
    face's pixels at its mean depth that one plane explains (not curved) becomes a
    segment; each other big blob gives up to three planes by RANSAC (seeded by
    ``p.seed``).
    """
    h, w = seg.shape
    # the areas by one count over the blobs' pixels (OpenCV's statistics pass over the
    # box costs 4x the labelling)
    area = np.bincount(labf, minlength=n_blobs)
    zs = np.bincount(labf, chans[2][idx], minlength=n_blobs)
    zmean = zs / np.maximum(area, 1)
    min_px = _blob_bound_px(zmean, p.min_face_m, focal)
    big = np.flatnonzero(area >= min_px)
    if len(big) == 0:
        return seg, nseg, []
    sub = np.full(n_blobs, -1, np.int64)
    sub[big] = np.arange(len(big))
    l2 = sub[labf]
    keep = l2 >= 0
    idx, l2 = idx[keep], l2[keep]
    cnt, s1, s2 = _moments(l2, tuple(c[idx] for c in chans), len(big))
    out = seg.reshape(-1) if inplace else seg.reshape(-1).copy()
    new_planes = []
    relabel = np.full(len(big), -1, np.int64)
    for j in range(len(big)):
        if cnt[j] < 3:
            continue
        pl = plane_from_moments(int(cnt[j]), s1[j], s2[j])
        if _is_curved(pl, focal, noise, p):
            continue
        relabel[j] = nseg
        new_planes.append(pl)
        nseg += 1
    lab_new = relabel[l2]
    ok = lab_new >= 0
    out[idx[ok]] = lab_new[ok]
    # Blobs that one plane does not explain (narrow faces of a small box joined through
    # their crease bands): take planes out of them by RANSAC (seeded), largest first.
    order = np.argsort(l2, kind="stable")
    starts = np.searchsorted(l2[order], np.arange(len(big) + 1))
    rng = np.random.default_rng(p.seed)
    for j in np.flatnonzero(relabel < 0):
        sel = idx[order[starts[j]:starts[j + 1]]]
        pts = np.stack([c[sel] for c in chans], 1).astype(np.float64)
        rest = np.ones(len(pts), bool)
        need = int(min_px[big[j]])
        for _ in range(3):
            cand = np.flatnonzero(rest)
            if len(cand) < max(need, 3):
                break
            tol = 2.5 * effective_sigma_m(float(np.median(pts[cand, 2])), focal, noise)
            best, best_n = _ransac_best(pts, rest, cand, tol, rng, 40)
            if best is None or best_n < max(need, 3):
                break
            pl = fit_plane(pts[best])
            inl = rest & (np.abs(pts @ pl.normal + pl.offset_m) <= tol)
            if inl.sum() < max(need, 3):
                break
            pl = fit_plane(pts[inl])
            rest &= ~inl
            if _is_curved(pl, focal, noise, p):
                continue
            out[sel[inl]] = nseg
            new_planes.append(pl)
            nseg += 1
    return out.reshape(h, w), nseg, new_planes


def _ransac_best(pts, rest, cand, tol, rng, trials):
    """The largest inlier set of ``trials`` random 3-point planes (all trials at once).

    Trial ``t`` draws ``rng.choice(cand, 3, replace=False)`` (the same draws, in
    the same order, as one trial at a time); its inliers are the ``rest`` points
    within ``tol`` metres of the plane through the three; degenerate triples
    (normal shorter than 1e-12) count no inliers.  Ties go to the earliest trial.

    Returns
    -------
    best : ndarray (N,) bool or None
        Inliers of the best trial (None when no trial has any).
    best_n : int
    """
    tri = pts[np.asarray(cand)[_choice3(rng, len(cand), trials)]]
    a = tri[:, 0]
    u, v = tri[:, 1] - a, tri[:, 2] - a
    nrm = np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
                    u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                    u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], 1)
    nn = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
    good = nn >= 1e-12
    nrm[good] /= nn[good, None]
    counts = np.full(trials, -1, np.int64)
    # Only the rest points can count: the distances are taken of them alone, in (trials x
    # points) blocks of at most _RANSAC_BLOCK entries, rows contiguous, in buffers allocated
    # once: blocks that stay in the L2 cache (40 x 3500 float64 temporaries, 1.1 MB each,
    # took 3x longer).  A block is one matrix product n . p minus n . a per trial (twice as
    # fast as (p - a) . n written out in nine passes; the same distances up to rounding,
    # which can move a count only for a point within ~1e-16 m of the tolerance; the
    # winner's inliers below are taken the one-trial way)
    live = np.flatnonzero(rest)
    q = np.ascontiguousarray(pts[live].T)          # (3, n)
    off = np.einsum("ij,ij->i", nrm, a)
    # points in column chunks of at most _RANSAC_COLS (a longer product starts OpenBLAS's
    # worker threads)
    cols = max(1, min(len(live), _RANSAC_COLS))
    step = max(1, min(trials, _RANSAC_BLOCK // cols))
    d_buf = np.empty((step, cols))
    in_buf = np.empty((step, cols), bool)
    cnt = np.zeros(trials, np.int64)
    for c0 in range(0, len(live), cols):
        qc = q[:, c0:c0 + cols]
        nc = qc.shape[1]
        for t0 in range(0, trials, step):
            sl = slice(t0, min(trials, t0 + step))
            m = sl.stop - t0
            d, inl = d_buf[:m, :nc], in_buf[:m, :nc]
            np.matmul(nrm[sl], qc, out=d)
            d -= off[sl, None]
            np.abs(d, out=d)
            np.less_equal(d, tol, out=inl)
            # one count per row (count_nonzero along an axis sums a cast copy, 3x slower)
            cnt[sl] += [np.count_nonzero(r) for r in inl]
    counts[:] = np.where(good, cnt, -1)
    t = int(np.argmax(counts))
    if counts[t] <= 0:
        return None, 0
    # the winner's inliers exactly as a one-trial-at-a-time loop computes them (np.cross's
    # products and differences written out: the same bits, without its argument checks
    # and broadcasting set-up, which outweigh three products on one vector)
    ut, vt = u[t], v[t]
    nt = np.array([ut[1] * vt[2] - ut[2] * vt[1], ut[2] * vt[0] - ut[0] * vt[2],
                   ut[0] * vt[1] - ut[1] * vt[0]])
    nt /= np.linalg.norm(nt)
    best = rest & (np.abs((pts - a[t]) @ nt) <= tol)
    return best, int(best.sum())


#: Entries per (trials x points) distance block of :func:`_ransac_best` (float64 blocks
#: of 512 kB: two of them and the bool block stay in the L2 cache).
_RANSAC_BLOCK = 1 << 16

#: Most points per matrix product of :func:`_ransac_best` (a (1 x 3) (3 x 200k) product
#: ran on OpenBLAS's worker threads; 70k did not).
_RANSAC_COLS = 1 << 15


def _choice3(rng: np.random.Generator, n: int, trials: int) -> np.ndarray:
    """``trials`` rows of ``rng.choice(n, 3, replace=False)``, the same draws in one call.

    NumPy's ``Generator.choice`` without replacement takes three from ``n >= 3`` by
    Floyd's algorithm (bounded draws in ``[0, n - 3]``, ``[0, n - 2]``, ``[0, n - 1]``;
    a value already taken is replaced by the draw's upper bound) and then shuffles the
    three (draws in ``[0, 2]`` and ``[0, 1]``, each swapped with position 2 and 1).  The
    five bounded draws of every trial come from one ``rng.integers`` call over the
    upper bounds in that order (the same bounded-integer routine, one draw each), so
    the rows and the generator's state afterwards are those of ``trials`` calls
    (tested over sizes and seeds); 40 calls cost ~8x more in their Python overhead.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Population size, >= 3.
    trials : int

    Returns
    -------
    ndarray (trials, 3) int64
        Indices into the population, each row three distinct ones.
    """
    highs = np.array([n - 3, n - 2, n - 1, 2, 1], np.int64)
    dr = rng.integers(0, np.tile(highs, trials), endpoint=True).reshape(trials, 5)
    v0, v1, v2, s2, s1 = dr.T
    v1 = np.where(v1 == v0, n - 2, v1)
    v2 = np.where((v2 == v0) | (v2 == v1), n - 1, v2)
    d = np.stack([v0, v1, v2], 1)
    rows = np.arange(trials)
    for i, s in ((2, s2), (1, s1)):                # swap position i with position s
        a = d[rows, s]
        b = d[:, i].copy()
        d[rows, s] = b
        d[:, i] = a
    return d


def _split_necks(seeds: np.ndarray, cc: np.ndarray, ncc: int, runs, radius_px: int,
                 z_flat: np.ndarray, face_px: float, seed_depths_finite: bool,
                 xyz=None):
    """Seed components cut at necks narrower than a disc of ``radius_px``.

    Two faces of different objects whose normals fall into one cluster can share a
    seed component through a neck of a few pixels (where the two objects touch in the
    image, off their edge bands).  The seed mask's erosion by a disc of radius
    ``radius_px`` (a ``2 r + 1`` ellipse) takes the necks out; a component that holds
    two or more cores of the erosion (8-connected) that :func:`_kept_components` keeps
    (a smallest face's pixels at their depth: the core's own pixels, fewer than the
    face's) is cut: each of its pixels within ``r + 1`` pixels (L2 chamfer) of one of
    its big cores goes to the nearest one, the others (thin rims) become unlabelled,
    for growth.  With ``xyz`` (the flat x, y, z channels), only a depth step the noise
    resolves cuts: two big cores whose planes a turn explains
    (:func:`perception.merge._step_beyond_turn` False: pieces of one face with a neck
    in its outline, or of one surface that bends, as real scans' ragged seeds of a
    wall or a cloth have) stay one part, and a component whose big cores all join so
    is not cut; the others' pixels go to the nearest core's part (the tops of two
    boxes a few mm apart in height, touching in the image: a step, no turn).  Every
    other component is left as it is.

    Parameters
    ----------
    seeds : ndarray (H, W) bool
        The seed pixels.
    cc : ndarray (H, W) int32
        Their 4-connected components (0 = background), ``ncc`` labels.
    ncc : int
    runs : tuple of ndarray
        :func:`_label_runs` of ``cc`` (flat).
    radius_px : int
        Radius of the disc, pixels (< 1: no cut).
    z_flat, face_px, seed_depths_finite
        As for :func:`_kept_components`.
    xyz : tuple of ndarray or None
        The flat x, y, z channels (metres) for the step test; None: every component
        with two big cores is cut.

    Returns
    -------
    ncc, cc, runs
        Unchanged (the same objects) when no component is cut, else consecutive labels
        (0 = background; the uncut components in their old order, then the cut ones'
        parts) and their runs.
    """
    if radius_px < 1 or ncc <= 1:
        return ncc, cc, runs
    d = 2 * int(radius_px) + 1
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))
    core = cv2.erode(seeds.view(np.uint8), disc)
    # the cores 8-connected (cores touching at a corner are one: no cut there), by
    # Spaghetti's labelling (half the cost of a 4-connected one; its numbering, which is
    # deterministic, orders the cut parts)
    n2, cc2 = _cc_labels(core, "spaghetti")
    if n2 <= 2:
        return ncc, cc, runs
    runs2 = _mask_label_runs(core, cc2)
    # each core lies within one component (a 4-connected part of the seed mask): its
    # parent is the component under any one of its pixels
    starts2, lab2, len2 = runs2
    at = np.zeros(n2, np.int64)
    fg = lab2 >= 1
    at[lab2[fg]] = starts2[fg]
    parent = np.zeros(n2, np.int64)
    parent[1:] = cc.reshape(-1)[at[1:]]
    # a big core has at least 12 pixels (both of _kept_components' bounds): without a
    # component holding two cores that large, none is cut, and no core needs its depths
    many = np.bincount(lab2, len2, minlength=n2)[:n2] >= 12
    many[0] = False
    if not (np.bincount(parent[many], minlength=ncc) >= 2).any():
        return ncc, cc, runs
    big = _kept_components(runs2, z_flat, n2, face_px, seed_depths_finite)
    if int(big.sum()) < 2:
        return ncc, cc, runs
    bigc = np.zeros(n2, bool)
    bigc[1:] = big
    n_big = np.bincount(parent[bigc], minlength=ncc)
    cut = n_big >= 2
    cut[0] = False
    if not cut.any():
        return ncc, cc, runs
    flat = cc.reshape(-1)
    c2 = cc2.reshape(-1)
    # the big cores of a cut component in groups: two cores whose planes a turn
    # explains (one face, or one surface that bends, :func:`perception.merge.
    # _step_beyond_turn`) stay together; only a step between them cuts
    group = np.arange(n2, dtype=np.int64)
    if xyz is not None:
        # the big cores' points of every cut component, gathered in one pass over the
        # image (a real frame's wall holds cores of 10^5 points: no image mask per core),
        # their moments by runs (regions._moments) and planes in one batched call
        sel = np.flatnonzero(bigc[c2] & cut[parent[c2]])
        cores = np.flatnonzero(bigc & cut[parent])
        slot = np.zeros(n2, np.int64)
        slot[cores] = np.arange(len(cores))
        cnt, s1, s2 = _moments(slot[c2[sel]], tuple(c[sel] for c in xyz), len(cores))
        planes = planes_from_moments(cnt, s1, s2)
        for par in np.flatnonzero(cut):            # few: the components with two big cores
            mine = np.flatnonzero(bigc & (parent == par))
            at = slot[mine]
            mom = [(int(cnt[i]), s1[i], s2[i]) for i in at]
            pl = [planes[i] for i in at]
            uf = _UnionFind(len(mine))
            for i in range(len(mine)):
                for j in range(i + 1, len(mine)):
                    if not _step_beyond_turn(pl[i], pl[j], mom[i], mom[j]):
                        uf.union(i, j)
            roots = np.array([uf.find(i) for i in range(len(mine))])
            group[mine] = mine[roots]
            cut[par] = len(np.unique(roots)) >= 2
        if not cut.any():
            return ncc, cc, runs
    # the pixels of the cut components go to their nearest big core (within r + 1)
    src = bigc & cut[parent]
    is_src = src[c2]
    dist, lab = cv2.distanceTransformWithLabels((~is_src).view(np.uint8).reshape(cc.shape),
                                                cv2.DIST_L2, 3,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    core_of_zero = c2[is_src]                      # raster order: DIST_LABEL_PIXEL's
    pix = np.flatnonzero(cut[flat])
    near = core_of_zero[lab.reshape(-1)[pix] - 1]
    ok = (dist.reshape(-1)[pix] <= radius_px + 1) & (parent[near] == flat[pix])
    new = flat.astype(np.int64)
    new[pix] = 0
    new[pix[ok]] = ncc + group[near[ok]]
    _, inv = np.unique(new, return_inverse=True)
    cc = inv.reshape(cc.shape).astype(np.int32)
    return int(inv.max()) + 1, cc, _label_runs(cc.reshape(-1))
