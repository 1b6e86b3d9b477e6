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
