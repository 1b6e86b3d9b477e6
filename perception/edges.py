"""Normal edges after Ückermann, Haschke & Ritter (2012) and depth-jump edges.

For every pixel x and each of the 8 directions d the mean similarity of its
normal with the normals 1, 2 and 3 steps away,

    s_d(x) = (1/3) sum_{i=1..3} n(x) . n(x + i d),

is computed; the edge score is ``min_d s_d(x)`` and x is a normal edge where
the score is below ``tau`` (0.85 in the paper).  A neighbour that is missing
(no normal) or outside the image counts as fully similar, so holes do not draw
rings of edges; occlusions are caught by the separate depth-jump test, which
compares depths 1 and 2 pixels apart with the noise model
(:func:`perception.normals.depth_jump_threshold_m`).

Everything is computed with shifted arrays (12 dot-product images serve the 8
directions, since ``n(x) . n(x + i d)`` read at ``x - i d`` is the ``-d`` term).

Examples
--------
>>> import numpy as np
>>> n = np.zeros((20, 20, 3), np.float32); n[..., 2] = -1.0
>>> n[:, 10:] = (0.0, -1.0, 0.0)          # a 90 degree crease at column 10
>>> e = normal_edges(n)
>>> bool(e[5, 9]), bool(e[5, 10]), bool(e[5, 3])
(True, True, False)
"""
from __future__ import annotations

import functools

import cv2
import numpy as np

from .errors import ParameterError
from .normals import _jump_coeffs, _where_f32, depth_jump_threshold_m
from .sensor import KINECT_V1_NOISE, SensorNoise

__all__ = ["DIRECTIONS", "edge_score", "normal_edges", "depth_edges", "label_edges",
           "remove_specks"]

#: Four of the eight directions (row step, column step); the others are their negatives.
DIRECTIONS = ((0, 1), (1, 0), (1, 1), (1, -1))


def _slices(dy: int, dx: int, h: int, w: int):
    """Slices (A, B) with B = A shifted by (dy, dx), both inside an h x w image."""
    ay = slice(max(0, -dy), h - max(0, dy))
    by = slice(max(0, dy), h - max(0, -dy))
    ax = slice(max(0, -dx), w - max(0, dx))
    bx = slice(max(0, dx), w - max(0, -dx))
    return (ay, ax), (by, bx)


def _valid_box(valid: np.ndarray):
    """``(y0, y1, x0, x1)`` bounding the True pixels (end exclusive), None if there are none."""
    rows = np.flatnonzero(valid.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(valid[rows[0]:rows[-1] + 1].any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def edge_score(normals: np.ndarray, steps: int = 3, stride: int = 1) -> np.ndarray:
    """Ückermann's edge score ``min_d (1/steps) sum_i n(x) . n(x + i d)``.

    Parameters
    ----------
    normals : ndarray (H, W, 3)
        Unit normals, NaN where missing.
    steps : int
        Number of neighbours per direction (3 in the paper).
    stride : int
        Pixels between the neighbours (1 in the paper).  Normals averaged over a
        window change gradually across a crease; a stride that makes the
        neighbours reach past that transition keeps moderate creases visible.

    Returns
    -------
    score : ndarray (H, W) float32
        In [-1, 1]; 1 on flat surfaces; NaN where the normal is missing.
    """
    normals = _as_normals(normals)
    h, w = normals.shape[:2]
    out = np.full((h, w), np.nan, dtype=np.float32)
    res = _score_int(normals, steps, stride)
    if res is None:
        return out
    score, valid, full, (y0, y1, x0, x1) = res
    sc = score.astype(np.float32)
    sc *= np.float32(1.0 / full)
    np.copyto(out[y0:y1, x0:x1], sc, where=valid)
    return out


def _as_normals(normals) -> np.ndarray:
    """``normals`` as a float32 (H, W, 3) array, or ParameterError."""
    n = np.asarray(normals, dtype=np.float32)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ParameterError(f"normals must have shape (H, W, 3), got {n.shape}")
    return n


def _score_int(normals, steps: int, stride: int, channels=None):
    """The edge score in integers on the box of valid pixels.

    ``channels`` (the contiguous x, y, z images of ``normals``), when the caller has
    them, save the channel split.

    Returns
    -------
    None when no normal is valid, else ``(score, valid, full, box)``: the int16 score
    (``full`` = steps x 10^4 at scale 100 means 1.0) and the valid mask within
    ``box = (y0, y1, x0, x1)``.
    """
    n = _as_normals(normals)
    if steps < 1:
        raise ParameterError(f"edge steps must be >= 1, got {steps}")
    if stride < 1:
        raise ParameterError(f"edge stride must be >= 1, got {stride}")
    # Missing and outside neighbours are both neutral: work on the box of valid pixels.
    if channels is None and n.size:
        # the channel images are cheaper to quantise and pad one by one than the
        # interleaved normals are as a whole (the same integers); cv2.mixChannels splits
        # them in half the time of cv2.split
        channels = np.empty((3,) + n.shape[:2], np.float32)
        cv2.mixChannels([np.ascontiguousarray(n)], list(channels), [0, 0, 1, 1, 2, 2])
    if channels is not None:
        c0 = np.asarray(channels[0], np.float32)
    else:
        c0 = n[..., 0]
    valid = c0 == c0
    box = _valid_box(valid)
    if box is None:
        return None
    y0, y1, x0, x1 = box
    n = n[y0:y1, x0:x1]
    valid = valid[y0:y1, x0:x1]
    h, w = valid.shape
    # Normals quantised to 1/100 in int16: a dot product is at most 10^4 and a sum of
    # ``steps`` of them stays inside int16 for steps <= 3 (half the bytes of float32 per
    # value moved, twice the values per SIMD register).
    # For each direction d the neighbours' normals are summed once,
    # S_d(x) = sum_i n(x + i d), so that the ``+d`` score is n(x) . S_d(x) and the ``-d``
    # score n(x) . S_d(x - (steps + 1) d), one shared sum for both.  The arithmetic is
    # exact in integers (|n(x) . S| <= steps 10^4 by Cauchy-Schwarz, also for the partial
    # sums over two components).  A missing or outside neighbour has normal 0 and adds
    # ``unit`` (a dot of 1, neutral) through the image ``miss``; the images are padded
    # by (steps + 1) stride pixels.
    scale = 100 if steps <= 3 else 50
    unit = scale * scale
    pad = stride * (steps + 1)
    border = dict(top=pad, bottom=pad, left=pad, right=pad, borderType=cv2.BORDER_CONSTANT)
    # rounded to int16 in one pass; NaN saturates to 32767 and is set to 0 (no normal)
    if channels is not None:
        cp = []
        for ch in channels:                    # straight into the padded images
            c = np.zeros((h + 2 * pad, w + 2 * pad), np.int16)
            cv2.multiply(np.asarray(ch, np.float32)[y0:y1, x0:x1], float(scale),
                         dst=c[pad:pad + h, pad:pad + w], dtype=cv2.CV_16S)
            cp.append(c)
    else:
        q = cv2.multiply(n, (float(scale),) * 3 + (0.0,), dtype=cv2.CV_16S)
        cp = list(cv2.split(cv2.copyMakeBorder(q, value=(0, 0, 0, 0), **border)))
    for c in cp:
        cv2.threshold(c, 32766, 0, cv2.THRESH_TOZERO_INV, dst=c)
    miss = (~valid).view(np.uint8).astype(np.int16)
    miss *= np.int16(unit)
    cp.append(cv2.copyMakeBorder(miss, value=unit, **border))
    score = np.empty((h, w), dtype=np.int16)
    # Row strips of the box, each with all four directions: a strip's images stay in the
    # core's cache between the passes (the same integers as one pass over the box).
    rows = max(8, _STRIP_PX // max(w, 1))
    for r0 in range(0, h, rows):
        r1 = min(r0 + rows, h)
        _score_strip([a[r0:r1 + 2 * pad] for a in cp], score[r0:r1], steps, stride,
                     steps * unit)
    return score, valid, steps * unit, box


#: Pixels per row strip of :func:`_score_int` (a strip's int16 images fit the L2 cache).
_STRIP_PX = 65536


def _score_strip(cp: list, score: np.ndarray, steps: int, stride: int, full: int) -> None:
    """The integer edge score of one row strip (see :func:`_score_int`), into ``score``.

    ``cp``: the x, y, z and ``miss`` images of the strip's rows padded by
    ``pad = stride (steps + 1)`` (rows and columns), so ``score`` is (len - 2 pad) x
    (width - 2 pad).
    """
    h, w = score.shape
    pad = stride * (steps + 1)
    ctr = [a[pad:pad + h, pad:pad + w] for a in cp[:3]]
    score[...] = full
    acc = np.empty((h, w), np.int16)
    tmp = np.empty((h, w), np.int16)
    back = (steps + 1) * stride
    bufs = [np.empty((h + back, w + back), np.int16) for _ in cp]
    for dy, dx in DIRECTIONS:
        oy, ox = stride * dy, stride * dx
        back_y, back_x = (steps + 1) * oy, (steps + 1) * ox
        # S is needed at the image pixels (+d) and at them shifted by -(steps + 1) d (-d)
        ry0, ry1 = pad + min(0, -back_y), pad + h + max(0, -back_y)
        rx0, rx1 = pad + min(0, -back_x), pad + w + max(0, -back_x)
        sums = []
        for a, buf in zip(cp, bufs):
            v = [a[ry0 + i * oy:ry1 + i * oy, rx0 + i * ox:rx1 + i * ox]
                 for i in range(1, steps + 1)]
            s = buf[:ry1 - ry0, :rx1 - rx0]
            if steps == 1:
                s[...] = v[0]
            else:
                cv2.add(v[0], v[1], dst=s)
            for vi in v[2:]:
                cv2.add(s, vi, dst=s)
            sums.append(s)
        for sy, sx in ((pad - ry0, pad - rx0), (pad - back_y - ry0, pad - back_x - rx0)):
            at = (slice(sy, sy + h), slice(sx, sx + w))
            cv2.multiply(ctr[0], sums[0][at], dst=acc)
            cv2.add(acc, cv2.multiply(ctr[1], sums[1][at], dst=tmp), dst=acc)
            cv2.add(acc, cv2.multiply(ctr[2], sums[2][at], dst=tmp), dst=acc)
            cv2.add(acc, sums[3][at], dst=acc)
            cv2.min(score, acc, dst=score)


@functools.lru_cache(maxsize=64)
def _int_cutoff(tau: float, full: int) -> int:
    """Smallest integer score s with ``float32(s) / full >= float32(tau)`` as edge_score computes it."""
    s = np.arange(-full - 1, full + 2, dtype=np.int32)
    sc = s.astype(np.float32) * np.float32(1.0 / full)
    above = np.flatnonzero(sc >= np.float32(tau))
    return int(s[above[0]]) if len(above) else full + 2


def normal_edges(normals: np.ndarray, tau: float = 0.85, steps: int = 3,
                 return_score: bool = False, stride: int = 1, channels: tuple | None = None):
    """Normal edges: pixels whose :func:`edge_score` is below ``tau``.

    Parameters
    ----------
    normals : ndarray (H, W, 3)
    tau : float
        Threshold on the mean dot product, in (-1, 1); 0.85 in the paper
        (about 32 degrees).
    steps : int
    return_score : bool
        Also return the score image.
    stride : int
        Pixels between neighbours (see :func:`edge_score`).
    channels : tuple of 3 ndarrays or None
        The contiguous (H, W) x, y, z channels of ``normals``, when the caller has
        them (saves splitting).

    Returns
    -------
    edges : ndarray (H, W) bool
        False where the normal is missing.
    """
    if not -1.0 < float(tau) < 1.0:
        raise ParameterError(f"edge threshold tau must lie in (-1, 1), got {tau}")
    if return_score:
        score = edge_score(normals, steps, stride)
        return score < np.float32(tau), score  # NaN compares False
    normals = _as_normals(normals)
    h, w = normals.shape[:2]
    edges = np.zeros((h, w), bool)
    res = _score_int(normals, steps, stride, channels)
    if res is None:
        return edges
    score, valid, full, (y0, y1, x0, x1) = res
    # the integer threshold that gives the float32 comparison's decisions exactly
    e = score < np.int16(_int_cutoff(float(tau), full))
    e &= valid
    edges[y0:y1, x0:x1] = e
    return edges


def depth_edges(depth_m: np.ndarray, focal_px: float = 525.0,
                noise: SensorNoise = KINECT_V1_NOISE, k_sigma: float = 3.0,
                max_step_px: int = 2, valid: np.ndarray | None = None, *,
                nan_only: bool | None = None) -> np.ndarray:
    """Depth-jump edges: both sides of every depth difference a surface cannot make.

    Pixels x, x + d (|d| up to ``max_step_px`` in the 4 axis and diagonal
    directions) whose depths differ by more than
    :func:`perception.normals.depth_jump_threshold_m` mark the nearer pixel
    (the occluding boundary) and the farther one (the occluded side).

    Parameters
    ----------
    depth_m : ndarray (H, W)
        Depth in metres, NaN or <= 0 for missing.
    focal_px : float
    noise : SensorNoise
    k_sigma : float
        How many noise standard deviations a jump must exceed.
    max_step_px : int
    valid : ndarray (H, W) bool or None
        ``isfinite(depth_m) & (depth_m > 0)`` when the caller has it already (it is
        not checked).
    nan_only : bool or None
        With ``valid``: True when every missing pixel is NaN (``valid ==
        isfinite(depth_m)``, not checked; the smallest valid depth is then the
        NaN-ignoring minimum and no masked copy of the depth is made), False when some
        missing pixel is a finite depth <= 0, None to test it. Ignored (tested) when
        ``valid`` is None or has another shape.

    Returns
    -------
    ndarray (H, W) bool
    """
    z = np.asarray(depth_m, dtype=np.float32)
    if z.ndim != 2:
        raise ParameterError(f"depth_m must be 2-D, got shape {z.shape}")
    if valid is None or valid.shape != z.shape:
        fin = np.isfinite(z)
        valid = fin & (z > 0)
        nan_only = np.array_equal(valid, fin)
    return _depth_edges(z, focal_px, noise, k_sigma, max_step_px, valid, nan_only)


def _depth_edges(z, focal_px, noise, k_sigma, max_step_px, valid, nan_only):
    """:func:`depth_edges` of the float32 depth ``z`` with its ``valid`` mask.

    ``nan_only``: whether every missing pixel is NaN (``valid == isfinite(z)``), None
    when not known yet.
    """
    h, w = z.shape
    box = _valid_box(valid)
    if box is None or box != (0, h, 0, w):
        # a missing pixel never makes a jump: work on the box of valid pixels
        out = np.zeros((h, w), dtype=bool)
        if box is not None:
            y0, y1, x0, x1 = box
            out[y0:y1, x0:x1] = _depth_edges(z[y0:y1, x0:x1], focal_px, noise, k_sigma,
                                             max_step_px, valid[y0:y1, x0:x1], nan_only)
        return out
    # no missing pixel but NaN (the usual case): the smallest valid depth is the NaN-ignoring
    # minimum, without gathering the valid pixels
    if nan_only is None:
        nan_only = np.array_equal(valid, np.isfinite(z))
    zmin = np.float32(np.fmin.reduce(z, axis=None) if nan_only else np.min(z[valid]))
    pairs = [(step, dy, dx) for step in range(1, max_step_px + 1) for dy, dx in DIRECTIONS]
    dists = sorted({step * (2 ** 0.5 if dy and dx else 1.0) for step, dy, dx in pairs})
    coeffs = {d: _jump_coeffs(d, focal_px, noise, k_sigma) for d in dists}
    # The threshold (c2 z + c1) z + c0 rises with z where c2 z + c1 >= 0 (rounding keeps
    # that in float32), so thr(min(za, zb)) = min(thr(za), thr(zb)): one threshold image
    # per distance instead of one per pixel pair.
    if all(c2 * zmin + c1 >= 0 for _, c1, c2 in coeffs.values()):
        zn = z if nan_only else np.where(valid, z, np.float32(np.nan))
        # A pair can only jump where the valid depths within max_step_px span more
        # than the smallest threshold at the nearest of them (the shortest distance's;
        # thresholds rise with distance and depth): a min and a max filter find the
        # box of such pixels, and the pairs are tested there only (both ends of a
        # jump lie in it).
        c0, c1, c2 = (float(c) * 0.999 for c in coeffs[dists[0]])
        cand = _jump_candidates(z, valid, max_step_px, c0, c1, c2)
        out_full = np.zeros((h, w), dtype=bool)
        n_cand = cv2.countNonZero(cand)
        if n_cand == 0:
            return out_full
        m = max_step_px
        if n_cand <= _SPARSE_CANDIDATES * h * w:
            return _sparse_jumps(zn, cand, pairs, coeffs, m, out_full)
        cbox = _valid_box(cand.view(bool))
        y0, y1 = max(cbox[0] - m, 0), min(cbox[1] + m, h)
        x0, x1 = max(cbox[2] - m, 0), min(cbox[3] + m, w)
        zn = zn[y0:y1, x0:x1]
        h, w = zn.shape
        thr = {}
        for d, (c0, c1, c2) in coeffs.items():
            t = zn * c2
            t += c1
            t *= zn
            t += c0
            thr[d] = t
        out = np.zeros((h, w), dtype=np.uint8)
        for step, dy, dx in pairs:
            a, b = _slices(step * dy, step * dx, h, w)
            if a[0].start >= a[0].stop or a[1].start >= a[1].stop:
                continue
            t = thr[step * (2 ** 0.5 if dy and dx else 1.0)]
            # NaN (a missing pixel) compares False
            jump = cv2.compare(cv2.absdiff(zn[a], zn[b]), cv2.min(t[a], t[b]), cv2.CMP_GT)
            oa, ob = out[a], out[b]
            cv2.bitwise_or(oa, jump, dst=oa)
            cv2.bitwise_or(ob, jump, dst=ob)
        out_full[y0:y1, x0:x1] = out.view(bool)
        return out_full
    z0 = np.where(valid, z, np.float32(0.0))
    out = np.zeros((h, w), dtype=bool)
    for step, dy, dx in pairs:
        a, b = _slices(step * dy, step * dx, h, w)
        if a[0].start >= a[0].stop or a[1].start >= a[1].stop:
            continue
        dist = step * (2 ** 0.5 if dy and dx else 1.0)
        za, zb = z0[a], z0[b]
        near = np.minimum(za, zb)
        thr = depth_jump_threshold_m(near, dist, focal_px, noise, k_sigma)
        jump = (cv2.absdiff(za, zb) > thr) & valid[a] & valid[b]
        out[a] |= jump
        out[b] |= jump
    return out


def _jump_candidates(z: np.ndarray, valid: np.ndarray, m: int, c0: float, c1: float,
                     c2: float) -> np.ndarray:
    """Pixels whose (2 m + 1)^2 window of valid depths spans more than the threshold at its nearest.

    ``spread - c0 > (c2 near + c1) near`` in float32 with ``near`` and ``spread`` the
    window's smallest and largest valid depth (min and max filters over the depth
    with 1e4 resp. 0 at the missing pixels; ``c0`` folded into the spread by one
    ``addWeighted``).  Computed in row strips of about :data:`_JUMP_STRIP_PX` pixels,
    each filtered with ``m`` rows of the neighbours above and below (every window a
    strip row reads lies in them; the image's own first and last rows see the same
    ignored border): the strip's images stay in the L2 cache, the same values.

    Parameters
    ----------
    z : ndarray (H, W) float32
        Depth, metres.
    valid : ndarray (H, W) bool
        The pixels with a depth.
    m : int
        Half-side of the window, pixels (>= 0; 0 is the pixel itself).
    c0 : float
        Constant term of the threshold, metres.
    c1 : float
        Linear term of the threshold, dimensionless (metres per metre of depth).
    c2 : float
        Quadratic term of the threshold, per metre (metres per metre squared).

    Returns
    -------
    ndarray (H, W) uint8
        255 at the candidates.
    """
    h, w = z.shape
    ker = np.ones((2 * m + 1, 2 * m + 1), np.uint8)
    cand = np.empty((h, w), np.uint8)
    # at least one row a strip (a row wider than the strip, or m = 0), 4 m to bound the halo
    rows = max(4 * m, 1, _JUMP_STRIP_PX // max(w, 1))
    fc2, fc1 = np.float32(c2), np.float32(c1)
    for a in range(0, h, rows):
        b = min(a + rows, h)
        ha, hb = max(a - m, 0), min(b + m, h)
        zs, vs = z[ha:hb], valid[ha:hb]
        near = cv2.erode(_where_f32(vs, zs, 1e4), ker)
        spread = cv2.dilate(_where_f32(vs, zs, 0.0), ker)
        spread = cv2.addWeighted(spread, 1.0, near, -1.0, -c0)
        t_low = near * fc2
        t_low += fc1
        t_low *= near
        cv2.compare(spread[a - ha:b - ha], t_low[a - ha:b - ha], cv2.CMP_GT, dst=cand[a:b])
    return cand


#: Pixels per row strip of :func:`_jump_candidates`.
_JUMP_STRIP_PX = 65536


#: Largest fraction of candidate pixels for which :func:`_depth_edges` tests the pairs of
#: the candidates only (gathers) instead of whole shifted images.
_SPARSE_CANDIDATES = 0.08


def _sparse_jumps(zn: np.ndarray, cand: np.ndarray, pairs: list, coeffs: dict, m: int,
                  out: np.ndarray) -> np.ndarray:
    """The depth-jump pixels among the candidates, tested by gathers.

    Both ends of a jump are candidates, so every jumping pair is a candidate and its
    partner ``step (dy, dx)`` ahead (one sign of each direction): the same per-pair test
    as the whole-image pass of :func:`_depth_edges` -- ``|za - zb| > min(thr(za),
    thr(zb))`` in float32, NaN (missing, or outside the image: the depth is padded by
    ``m`` pixels of NaN) comparing False -- marking both ends.

    Parameters
    ----------
    zn : ndarray (H, W) float32
        Depth, metres, NaN where missing.
    cand : ndarray (H, W) uint8
        Non-zero at the candidate pixels.
    pairs : list of (int, int, int)
        ``(step, dy, dx)`` of the tested pairs, steps in pixels.
    coeffs : dict
        float32 ``(c0, c1, c2)`` of the threshold ``(c2 z + c1) z + c0`` (metres) per pair
        distance (pixels).
    m : int
        The largest step, pixels.
    out : ndarray (H, W) bool
        Zeros; receives the jump pixels (as bytes 255, those of the image pass).

    Returns
    -------
    ndarray (H, W) bool
        ``out``.
    """
    h, w = zn.shape
    wp = w + 2 * m
    zp = cv2.copyMakeBorder(zn, m, m, m, m, cv2.BORDER_CONSTANT, value=float("nan"))
    zflat = zp.reshape(-1)
    pts = cv2.findNonZero(cand).reshape(-1, 2)          # (x, y)
    p = (pts[:, 1].astype(np.int64) + m) * wp + (pts[:, 0] + m)
    za = zflat[p]

    def thr(zv, c):
        t = zv * c[2]
        t += c[1]
        t *= zv
        t += c[0]
        return t

    ta = {d: thr(za, c) for d, c in coeffs.items()}
    hit = np.zeros(zflat.shape, np.uint8)     # 255 = jump, the bytes of the image path
    for step, dy, dx in pairs:
        d = step * (2 ** 0.5 if dy and dx else 1.0)
        q = p + step * (dy * wp + dx)
        zb = zflat[q]
        jump = np.abs(za - zb) > np.minimum(ta[d], thr(zb, coeffs[d]))
        hit[p[jump]] = 255
        hit[q[jump]] = 255
    out[...] = hit.reshape(h + 2 * m, wp)[m:m + h, m:m + w].view(bool)
    return out


def label_edges(labels: np.ndarray, centers: np.ndarray, tau: float = 0.85,
                steps: int = 3, labels_u8: np.ndarray | None = None) -> np.ndarray:
    """Edges of a cluster-label image, computed on the cluster-mean normals.

    The same score as :func:`normal_edges` of the image ``centers[labels]``, with
    a missing label neutral; since the image is piecewise constant it is only
    evaluated within ``steps`` pixels of a label change, from a k x k table of
    centre dot products.

    Parameters
    ----------
    labels : ndarray (H, W) int
        Cluster index per pixel, -1 where missing.
    centers : ndarray (K, 3)
        Unit mean normal of each cluster.
    tau, steps
        As in :func:`normal_edges`.
    labels_u8 : ndarray (H, W) uint8 or None
        ``labels`` as bytes (``labels.astype(np.uint8)``: -1 is 255), when the caller
        has them and every label lies in [-128, 127] (saves the conversions).

    Returns
    -------
    ndarray (H, W) bool
    """
    lab = np.asarray(labels).astype(np.int32, copy=False)
    h, w = lab.shape
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    k = len(c)
    out = np.zeros((h, w), bool)
    if k < 2:
        return out
    if k < 255 and min(h, w) > 1:
        # Only a pixel within ``steps`` of another valid label can be an edge, and its
        # score reads labels within ``steps`` of it: everything happens within 2 steps
        # of the box of the valid pixels whose label is not the most common one (all
        # other pixels hold that label or none).  The same edges from that box.
        l8 = labels_u8 if labels_u8 is not None else lab.astype(np.uint8)
        sub = l8[::8, ::8].reshape(-1)
        sub = sub[sub != 255]
        top = int(np.argmax(np.bincount(sub, minlength=1))) if len(sub) else 0
        other = cv2.compare(l8, top, cv2.CMP_NE)
        cv2.bitwise_and(other, cv2.compare(l8, 255, cv2.CMP_NE), dst=other)
        x, y, bw, bh = cv2.boundingRect(other)
        if bw == 0:
            return out                    # one label (or none) everywhere: no edge
        y0, y1 = max(y - 2 * steps, 0), min(y + bh + 2 * steps, h)
        x0, x1 = max(x - 2 * steps, 0), min(x + bw + 2 * steps, w)
        if (y1 - y0) * (x1 - x0) < 0.5 * h * w and min(y1 - y0, x1 - x0) > 1:
            # (the bytes stand for the labels in the box only when each is below 128)
            b8 = l8[y0:y1, x0:x1] if labels_u8 is not None or k <= 128 else None
            out[y0:y1, x0:x1] = _label_edges_box(lab[y0:y1, x0:x1], c, tau, steps, b8)
            return out
    return _label_edges_box(lab, c, tau, steps, labels_u8)


def _label_edges_box(lab: np.ndarray, c: np.ndarray, tau: float, steps: int,
                     labels_u8: np.ndarray | None) -> np.ndarray:
    """:func:`label_edges` of the int32 labels ``lab`` with the (K, 3) float64 centres ``c``, K >= 2."""
    h, w = lab.shape
    k = len(c)
    out = np.zeros((h, w), bool)
    ker = np.ones((2 * steps + 1, 2 * steps + 1), np.uint8)
    if k < 255:
        # Only a pixel with another valid label within ``steps`` (a missing neighbour is
        # neutral) can score below 1: the largest and smallest valid label in its
        # window (uint8 max/min filters, labels + 1, missing 0 resp. 255) tell.
        # hi = (labels + 1) as bytes (-1 -> 0), lo = hi with 255 at negative labels; the
        # byte image's wrap-around gives the same bytes (labels + 1 = bytes + 1 mod 256)
        if labels_u8 is not None:
            hi = np.add(labels_u8, np.uint8(1), dtype=np.uint8)
            neg = cv2.compare(labels_u8, 127, cv2.CMP_GT)      # int8 < 0: 255
        else:
            hi = (lab + 1).astype(np.uint8)
            neg = cv2.compare(lab, 0, cv2.CMP_LT)
        lo = cv2.bitwise_or(hi, neg)
        near = cv2.compare(cv2.dilate(hi, ker), hi, cv2.CMP_NE)
        cv2.bitwise_or(near, cv2.compare(cv2.erode(lo, ker), hi, cv2.CMP_NE), dst=near)
        cv2.bitwise_and(near, cv2.bitwise_not(neg), dst=near)    # only valid labels
        near = near.view(bool)
        # the labels + 1 (0 = missing) are the table index: the neutral row/column is 0
        g = np.ones((k + 1, k + 1))
        g[1:, 1:] = c @ c.T
        labp = cv2.copyMakeBorder(hi, steps, steps, steps, steps, cv2.BORDER_CONSTANT, value=0)
    else:
        change = np.zeros((h, w), np.uint8)
        change[:, 1:] |= lab[:, 1:] != lab[:, :-1]
        change[:, :-1] |= lab[:, 1:] != lab[:, :-1]
        change[1:, :] |= lab[1:, :] != lab[:-1, :]
        change[:-1, :] |= lab[1:, :] != lab[:-1, :]
        near = cv2.dilate(change, ker) > 0
        near &= lab >= 0
        # table of dot products with a neutral row/column (1.0) for "missing" (index k)
        g = np.ones((k + 1, k + 1))
        g[:k, :k] = c @ c.T
        labp = cv2.copyMakeBorder(np.where(lab >= 0, lab, k).astype(np.int32), steps, steps,
                                  steps, steps, cv2.BORDER_CONSTANT, value=k)
    # Labels padded by ``steps`` with the neutral index: neighbours are flat offsets,
    # gathered without bounds checks; the pair (li, lj) is one index into the table.
    wp = w + 2 * steps
    idx0 = np.flatnonzero(near)
    if len(idx0) == 0:
        return out
    idx = idx0 + (idx0 // w) * (2 * steps) + (steps * wp + steps)   # padded flat index
    flat = labp.reshape(-1)
    gf = g.reshape(-1)
    row = flat[idx].astype(np.int64) * (k + 1)
    best = np.full(len(idx), np.inf)
    for dy, dx in DIRECTIONS:
        for sgn in (1, -1):
            acc = np.zeros(len(idx))
            off = sgn * (dy * wp + dx)
            for i in range(1, steps + 1):
                acc += gf[row + flat[idx + i * off]]
            acc /= steps
            np.minimum(best, acc, out=best)
    out.reshape(-1)[idx0] = best < tau
    return out


#: Table types that :func:`_lookup` sends through ``cv2.LUT`` (no 64-bit integers there).
_LUT_TYPES = tuple(np.dtype(t) for t in (bool, np.uint8, np.int8, np.uint16, np.int16,
                                         np.int32, np.float32, np.float64))


def _lookup(table: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """``table[labels]`` for int labels in [-1, len(table) - 1) (-1 reads ``table[-1]``).

    With at most 255 labels (the usual segment and region counts) the labels go
    to uint8 (-1 wraps to 255) and through ``cv2.LUT``: one byte read per pixel from a
    256-entry table that stays in cache, where numpy's gather first writes and reads
    an 8-byte intp index per pixel; more labels (or a table type not in
    :data:`_LUT_TYPES`, those ``cv2.LUT`` keeps) use the gather.
    """
    table = np.asarray(table)
    n = len(table) - 1                       # labels 0..n-1, and -1
    if 0 <= n <= 255 and table.dtype in _LUT_TYPES:
        dt = np.uint8 if table.dtype == bool else table.dtype
        t = np.zeros(256, dt)
        t[:n] = table[:n]
        t[255] = table[-1]
        out = cv2.LUT(np.asarray(labels).astype(np.uint8), t)
        return out.view(bool) if table.dtype == bool else out
    # intp: numpy's one-index fast path takes only contiguous intp indices (others go
    # through its buffered, casting index iterator)
    return table[np.asarray(labels).astype(np.intp)]


def remove_specks(edges: np.ndarray, min_area_px: float) -> np.ndarray:
    """Drop connected edge blobs smaller than ``min_area_px`` (noise on grazing surfaces).

    A crease draws a long band of edge pixels; sensor noise on surfaces seen at
    grazing incidence draws scattered specks, which this removes.

    Parameters
    ----------
    edges : ndarray (H, W) bool
    min_area_px : float

    Returns
    -------
    ndarray (H, W) bool
    """
    e = np.ascontiguousarray(edges, dtype=bool)
    if min_area_px <= 1 or not e.any():
        return e.copy()
    # only the bounding box of the edge pixels (edges are sparse)
    y0, y1, x0, x1 = _valid_box(e)
    out = np.zeros_like(e)
    n, lab, area = _cc_areas(np.ascontiguousarray(e[y0:y1, x0:x1]).view(np.uint8))
    keep = area >= min_area_px
    keep[0] = False
    out[y0:y1, x0:x1] = _lookup(np.append(keep, False), lab)   # lab >= 0
    return out


def _cc_labels(mask_u8: np.ndarray, algorithm: str = "grana"):
    """Count and int32 labels of the 8-connected components of a mask, without statistics.

    Parameters
    ----------
    mask_u8 : ndarray (H, W) uint8
        Non-zero pixels are foreground.
    algorithm : {"grana", "spaghetti"}
        OpenCV's labelling algorithm: Grana's numbers the components as
        :func:`_cc_stats` does (raster order of their first pixel); Spaghetti is
        cheaper where the numbering does not matter.  Without it in OpenCV, the
        default labelling.

    Returns
    -------
    n : int
        Number of labels, the background 0 included.
    labels : ndarray (H, W) int32
    """
    ccl = getattr(cv2, "CCL_SPAGHETTI" if algorithm == "spaghetti" else "CCL_GRANA", None)
    if ccl is not None:
        return cv2.connectedComponentsWithAlgorithm(mask_u8, 8, cv2.CV_32S, ccl)
    return cv2.connectedComponents(mask_u8, connectivity=8, ltype=cv2.CV_32S)


def _cc_areas(mask_u8: np.ndarray):
    """8-connected components of a mask and the pixel count of each.

    The labelling alone (:func:`_cc_labels`, Spaghetti) and the counts by one
    ``np.bincount`` of the foreground's labels: the same components and areas as
    :func:`_cc_stats` (their numbering may differ).  OpenCV's statistics pass would
    update a bounding box, an area and two float64 centroid sums for every labelled
    pixel, of which only the area is read here.

    Parameters
    ----------
    mask_u8 : ndarray (H, W) uint8
        Non-zero pixels are foreground.

    Returns
    -------
    n : int
        Number of labels, the background 0 included.
    labels : ndarray (H, W) int32
    area : ndarray (n,) int64
        Pixels per label (``area[0]``: the background).
    """
    n, lab = _cc_labels(mask_u8, "spaghetti")
    area = np.bincount(lab[mask_u8 != 0], minlength=n)     # the foreground's labels only
    area[0] = lab.size - int(area[1:].sum())
    return n, lab, area


def _cc_stats(mask_u8: np.ndarray, connectivity: int = 8):
    """``cv2.connectedComponentsWithStats`` (int32 labels), 8-connected with Grana's algorithm.

    For 8-connectivity Grana's block-based labelling numbers the components as
    OpenCV's default does and is 3x faster than the default's statistics pass.

    Parameters
    ----------
    mask_u8 : ndarray (H, W) uint8
        Non-zero pixels are foreground.
    connectivity : int
        4 or 8.

    Returns
    -------
    n, labels, stats, centroids
        As ``cv2.connectedComponentsWithStats``.
    """
    if connectivity == 8 and hasattr(cv2, "CCL_GRANA"):
        return cv2.connectedComponentsWithStatsWithAlgorithm(mask_u8, 8, cv2.CV_32S,
                                                             cv2.CCL_GRANA)
    return cv2.connectedComponentsWithStats(mask_u8, connectivity, cv2.CV_32S)
