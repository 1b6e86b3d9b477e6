"""Completeness of faces and curved segments.

A face is incomplete when it touches the image border, holds a missing-data
hole bigger than the sensor's dropouts, or has a nearer occluder along its
boundary (compared along the viewing rays).
"""
from __future__ import annotations

import cv2
import numpy as np

from .camera import viewing_rays
from .edges import _cc_stats
from .normals import effective_sigma_m


def _holes(valid, focal, zmed_m: float, p):
    """Missing-data holes bigger than noise dropouts, for :func:`_complete`.

    Parameters
    ----------
    valid : ndarray (H, W) bool
        Pixels with a point.
    focal : float
        Focal length, pixels.
    zmed_m : float
        The scan's depth median (:func:`_depth_median`), metres: it sets the dropout size.
    p : SegmentParams

    Returns
    -------
    tuple
        ``(lab, stats, keep, rings)``: the 8-connected components of the missing
        pixels (int32 labels, 0 = valid), their ``cv2.connectedComponentsWithStats``
        statistics, the table ``keep`` (int32) that maps a big hole's label to
        itself and a dropout's to 0 (the hole image is ``keep[lab]``, looked up only
        in the windows :func:`_complete` reads: a full-image gather cost more than
        all of them), and an empty dict in which :func:`_hole_ring` keeps this
        scan's hole rings.
    """
    inval = (~valid).view(np.uint8) if valid.dtype == bool else (~valid).astype(np.uint8)
    n, lab, stats, _ = _cc_stats(np.ascontiguousarray(inval), 8)
    dropout_px = max((0.5 * p.min_face_m * focal / max(zmed_m, 0.1)) ** 2, 9.0)
    keep = np.arange(n, dtype=np.int32)
    keep[1:][stats[1:, cv2.CC_STAT_AREA] <= dropout_px] = 0
    return lab, stats, keep, {}


def _complete(pix, labels, r, plane, z, valid, holes, rays, focal, noise, p) -> bool:
    """False if the region touches the border, a hole inside it, or a nearer occluder.

    The ring around the region (its dilation by :func:`_ellipse`, less the region) is
    read as flat pixel indices (``np.nonzero`` order, the order of a boolean mask), and
    the hole labels, depths and rays at them by ``take``; a big hole's ring
    (:func:`_hole_ring`) likewise.
    """
    h, w = labels.shape
    ys, xs = np.divmod(pix, w)
    margin = 2
    ymin, ymax, xmin, xmax = int(ys.min()), int(ys.max()), int(xs.min()), int(xs.max())
    if ymin < margin or xmin < margin or ymax >= h - margin or xmax >= w - margin:
        return False
    ring_px = 3
    y0, y1 = max(ymin - ring_px - 1, 0), min(ymax + ring_px + 2, h)
    x0, x1 = max(xmin - ring_px - 1, 0), min(xmax + ring_px + 2, w)
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    m[ys - y0, xs - x0] = 1
    k = _ellipse(ring_px)
    dil = cv2.dilate(m, k)
    ry, rx = np.nonzero(dil > m)               # dilated (1) and not the region (0)
    nring = len(ry)
    if nring == 0:
        return True
    ring = ry
    ring += y0
    ring *= w
    ring += rx
    ring += x0                                 # flat indices of the ring pixels
    # Holes: a big hole whose boundary is (nearly) all this face lies inside the face;
    # holes shared with other faces or the background are creases and silhouettes.
    hlab, hstats, keep, _ = holes
    hl = keep.take(np.ravel(hlab).take(ring))
    if hl.any():
        lab_flat = np.ravel(labels)
        for hid in np.unique(hl[hl > 0]).tolist():
            hring, n_hring = _hole_ring(holes, hid, valid, k, ring_px)
            if n_hring > 0 and float(np.count_nonzero(lab_flat.take(hring) == r)) >= \
                    0.8 * float(n_hring):
                return False
    # Occluders: valid ring pixels nearer than the face's plane along their rays.
    zr = np.ravel(z).take(ring)
    ok = np.isfinite(zr)
    if rays is None or not ok.any():
        return True
    if not ok.all():
        ring, zr = ring[ok], zr[ok]
    ray = rays.reshape(-1, 3).take(ring, axis=0).astype(np.float64)
    denom = ray @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        zp = -plane.offset_m / denom
    zr = zr.astype(np.float64)
    # the plane's own extension predicts the depth: noise plus a pixel footprint per ring px
    thr = p.jump_sigma * np.sqrt(2.0) * effective_sigma_m(zr, focal, noise) + ring_px * zr / focal
    occl = np.isfinite(zp) & (zp > 0) & (zr < zp - thr)
    return not (int(occl.sum()) >= max(3, int(0.03 * nring)))


_ELLIPSES: dict = {}


def _ellipse(r: int) -> np.ndarray:
    """``cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 r + 1, 2 r + 1))``, kept (read only)."""
    k = _ELLIPSES.get(r)
    if k is None:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        k.setflags(write=False)
        _ELLIPSES[r] = k
    return k


def _hole_ring(holes, hid: int, valid, kernel, ring_px: int):
    """The valid pixels next to big hole ``hid`` (within the dilation by ``kernel``, not
    in the hole), searched in the hole's box widened by ``ring_px``: their flat pixel
    indices (ascending) and their count.

    They do not depend on the face, so each hole's ring is computed once per scan and
    kept in the ``rings`` dict of ``holes`` (:func:`_holes`, made with ``valid``) for the
    other faces around it.
    """
    hlab, hstats, _keep, rings = holes
    key = (hid, ring_px)
    got = rings.get(key)
    if got is None:
        h, w = hlab.shape
        bx, by, bw, bh = (int(v) for v in hstats[hid, :4])
        hy0, hy1 = max(by - ring_px, 0), min(by + bh + ring_px, h)
        hx0, hx1 = max(bx - ring_px, 0), min(bx + bw + ring_px, w)
        # keep[hid] == hid > 0 and keep maps no other label to hid: keep[lab] == hid
        # exactly where lab == hid
        hm = (hlab[hy0:hy1, hx0:hx1] == hid).astype(np.uint8)
        hring = (cv2.dilate(hm, kernel) > 0) & (hm == 0) & valid[hy0:hy1, hx0:hx1]
        ry, rx = np.nonzero(hring)
        idx = (ry + hy0) * w + (rx + hx0)
        got = (idx, len(idx))
        rings[key] = got
    return got


_RAYS: dict = {}


def _rays_of(intrinsics):
    """viewing_rays(intrinsics), kept for the last intrinsics (read only)."""
    r = _RAYS.get(intrinsics)
    if r is None:
        r = viewing_rays(intrinsics)
        r.setflags(write=False)
        _RAYS.clear()
        _RAYS[intrinsics] = r
    return r
