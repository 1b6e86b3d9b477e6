"""Step 4b of the segmentation: which segments touch on a continuous surface.

Pixel pairs of neighbouring segments, gathered over the 4-neighbour shifts up
to the edge-band gap and tested in batches (no depth jump beyond the noise
model, no normal edge between them), counted per segment pair with the smooth
(no raw normal edge) pairs apart. The merge stage reads these counts.
"""
from __future__ import annotations

import cv2
import numpy as np

from .normals import effective_sigma_m
from .regions import _shift_pairs


def _adjacency(seg, chans, nchans, e_norm, focal, noise, gap_px, counts=None):
    """Adjacent segment pairs that touch on a continuous surface.

    Pixel pairs (x, x') 1, 2, ``gap/2`` and ``gap`` pixels apart with different
    segments count when the step ``P(x') - P(x)`` lies in the tangent planes of
    both pixels (``|n . dP|`` within 3 sqrt2 sigma plus one pixel footprint per
    step): a crease or a smooth join, not an occlusion.  ``counts`` (pixels per
    segment), when given, saves counting them again.

    Returns
    -------
    dict
        ``{(a, b): (count, smooth_count)}`` with a < b; ``smooth_count`` counts the
        pairs with no raw normal edge at either end or the midpoint.
    """
    h, w = seg.shape
    X, Y, Z = chans                      # flat, contiguous
    NX, NY, NZ = (np.ascontiguousarray(c).reshape(-1) for c in nchans)
    ef = e_norm.reshape(-1)
    sf = seg.reshape(-1)
    k3 = np.float32(3.0 * np.sqrt(2.0))
    # Every pair involves a segment other than the largest (the support, mostly): the
    # pairs lie within gap_px of the bounding box of the other segments' pixels.
    nseg = int(seg.max()) + 1 if counts is None else len(counts)
    if nseg < 2:
        return {}
    if counts is None:
        counts = np.bincount(sf[sf >= 0], minlength=nseg)
    big = int(np.argmax(counts))
    other = (seg >= 0) & (seg != big)
    rows = np.flatnonzero(other.any(axis=1))
    cols = np.flatnonzero(other.any(axis=0))
    if len(rows) == 0:
        return {}
    oy = max(int(rows[0]) - gap_px, 0)
    ox = max(int(cols[0]) - gap_px, 0)
    crop = seg[oy:min(int(rows[-1]) + gap_px + 1, h), ox:min(int(cols[-1]) + gap_px + 1, w)]
    # the pair masks with OpenCV on uint8 / int16 images (half the bytes of int32, and
    # no bool temporaries): different segments, both labelled
    labelled = (crop >= 0).view(np.uint8)
    crop_c = crop.astype(np.int16) if nseg < 32767 else crop
    # The pixel pairs of several shifts are gathered (flat indices of both ends, the
    # step's length and the midpoint offset) and tested together in batches of about
    # _PAIR_BATCH pairs: the same element-wise arithmetic in fewer, longer passes that
    # still stay in the cache (one batch of the million pairs of a cluttered real scan
    # would not).
    keys_l, smooth_l = [], []

    def flush(batch):
        k_, s_ = _adjacent_pairs(batch, X, Y, Z, NX, NY, NZ, ef, sf, k3, focal, noise)
        keys_l.append(k_)
        smooth_l.append(s_)

    batches = _PairBatches(flush)

    for step in sorted({1, 2, max(2, gap_px // 2), gap_px}):
        for a, b, dist in _shift_pairs(crop, step):
            m = cv2.compare(crop_c[a], crop_c[b], cv2.CMP_NE)
            cv2.bitwise_and(m, labelled[a], dst=m)
            cv2.bitwise_and(m, labelled[b], dst=m)
            nz = cv2.findNonZero(m)     # (x, y), raster order like np.nonzero
            if nz is None:
                continue
            nz = nz.reshape(-1, 2).astype(np.int64)
            ia = nz[:, 1] + (oy + a[0].start)
            ia *= w
            ia += nz[:, 0] + (ox + a[1].start)
            off = (b[0].start - a[0].start) * w + (b[1].start - a[1].start)
            # the midpoint of a longer step (adjacent pixels have none)
            mid = None
            if step > 1:
                ddy = int(np.sign(b[0].start - a[0].start)) * (step // 2)
                ddx = int(np.sign(b[1].start - a[1].start)) * (step // 2)
                mid = ddy * w + ddx
            batches.add(ia, off, np.float32(dist / focal), mid)
    batches.close()
    keys = np.concatenate(keys_l) if keys_l else np.zeros(0, np.int64)
    if len(keys) == 0:
        return {}
    sm = np.concatenate(smooth_l)
    uk, tot, sm = _pair_counts(keys, sm)
    return {(int(k >> 31), int(k & ((1 << 31) - 1))): (int(t), int(s))
            for k, t, s in zip(uk, tot, sm)}


#: Pixel pairs tested together by :func:`_adjacency` (int64 / float32 arrays of this
#: length stay in the L2 cache).
_PAIR_BATCH = 1 << 15


class _PairBatches:
    """Pixel pairs gathered shift by shift, handed on in batches of about _PAIR_BATCH.

    ``add(ia, *extra)`` appends ``(chunk, *extra)`` for chunks of at most _PAIR_BATCH
    of the first ends' flat indices ``ia``; once the gathered pairs reach _PAIR_BATCH
    they go to ``flush(batch)`` (a list of those tuples); ``close()`` flushes the rest.
    """

    def __init__(self, flush):
        self._flush, self._batch, self._n = flush, [], 0

    def add(self, ia: np.ndarray, *extra) -> None:
        for s0 in range(0, len(ia), _PAIR_BATCH):
            part = ia[s0:s0 + _PAIR_BATCH]
            self._batch.append((part, *extra))
            self._n += len(part)
            if self._n >= _PAIR_BATCH:
                self.close()

    def close(self) -> None:
        if self._batch:
            self._flush(self._batch)
        self._batch, self._n = [], 0


def _adjacent_pairs(batch, X, Y, Z, NX, NY, NZ, ef, sf, k3, focal, noise):
    """Pair keys and smooth flags of the continuous pairs in ``batch`` (see :func:`_adjacency`).

    ``batch`` holds ``(ia, off, dist / focal, mid)`` per shift: the flat indices of the
    first ends, the flat offset to the second ends, the step length over the focal
    length (float32) and the flat offset of the midpoint (None for adjacent pixels).
    """
    lens = [len(v[0]) for v in batch]
    ia = np.concatenate([v[0] for v in batch])
    ib = ia + np.repeat(np.array([v[1] for v in batch], np.int64), lens)
    dx = X[ib] - X[ia]
    dy = Y[ib] - Y[ia]
    za = Z[ia]
    dz = Z[ib] - za
    tol = k3 * effective_sigma_m(za, focal, noise).astype(np.float32) \
        + np.repeat(np.array([v[2] for v in batch], np.float32), lens) * za
    ca = np.abs(NX[ia] * dx + NY[ia] * dy + NZ[ia] * dz)
    cb = np.abs(NX[ib] * dx + NY[ib] * dy + NZ[ib] * dz)
    cont = np.maximum(ca, cb) <= tol  # a missing normal at either end: False
    has_mid = np.repeat(np.array([v[3] is not None for v in batch]), lens)
    mid_off = np.repeat(np.array([0 if v[3] is None else v[3] for v in batch], np.int64), lens)
    ia, ib, has_mid, mid_off = ia[cont], ib[cont], has_mid[cont], mid_off[cont]
    x, y = sf[ia].astype(np.int64), sf[ib].astype(np.int64)
    keys = np.minimum(x, y) * (1 << 31) + np.maximum(x, y)
    # smooth: neither end nor the midpoint is a raw normal edge
    sm = ~(ef[ia] | ef[ib])
    im = (ia + mid_off)[has_mid]
    sm[has_mid] &= ~ef[im] & (NX[im] == NX[im])  # a real normal there
    return keys, sm


def _pair_counts(keys: np.ndarray, smooth: np.ndarray):
    """Unique pair keys, pairs per key and smooth pairs per key.

    The same as ``np.unique(keys, return_inverse=True)`` and two bincounts over the
    inverse, but with the smooth flag as the lowest bit of one plain sort (no
    inverse index): 3.5x faster on the million pixel pairs of a cluttered real scan.

    Parameters
    ----------
    keys : ndarray (N,) int64
        Non-negative pair keys below 2**62.
    smooth : ndarray (N,) bool

    Returns
    -------
    uk : ndarray (U,) int64
    tot, sm : ndarray (U,) int64
    """
    s = np.sort(keys * 2 + smooth)
    if len(s) == 0:
        return keys[:0], np.zeros(0, np.int64), np.zeros(0, np.int64)
    first = np.empty(len(s), bool)
    first[0] = True
    np.not_equal(s[1:], s[:-1], out=first[1:])
    u2 = s[first]
    c2 = np.diff(np.append(np.flatnonzero(first), len(s)))
    k = u2 >> 1
    fk = np.empty(len(k), bool)
    fk[0] = True
    np.not_equal(k[1:], k[:-1], out=fk[1:])
    grp = np.cumsum(fk) - 1
    tot = np.bincount(grp, c2).astype(np.int64)
    sm = np.bincount(grp, c2 * (u2 & 1)).astype(np.int64)
    return k[fk], tot, sm
