"""Region statistics shared by the depth-image segmentation stages.

The per-label moments (count, sums, outer products) and planes of a label image,
each label's pixels in raster order, the sensor noise expected at a plane's
depth, and the tests the later stages ask of one or two regions: coplanar,
curved, in-plane width, distance from a fitted sphere or cylinder, on the
support. Also the union-find the merge and object stages group regions with.
All distances are metres in the camera frame.

Used by :mod:`perception.growth`, :mod:`perception.adjacency`,
:mod:`perception.merge`, :mod:`perception.objects`; the stages run in
:func:`perception.segment.segment_depth`.
"""
from __future__ import annotations

import importlib
from dataclasses import replace

import numpy as np

from .cluster import _median_finite as _median_1d
from .features import Plane, radial_m
from .normals import effective_sigma_m
from .planes import fit_plane
from .sensor import SensorNoise, _effective_sigmas_scalar, _sigma_lateral_px_scalar


class _UnionFind:
    """Disjoint sets of ``n`` regions with path halving; the smaller index is a set's root."""
    def __init__(self, n: int):
        self.p = np.arange(n)

    def find(self, a: int) -> int:
        p = self.p
        while p[a] != a:
            p[a] = p[p[a]]
            a = p[a]
        return int(a)

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.p[max(ra, rb)] = min(ra, rb)

    def roots(self) -> np.ndarray:
        return np.array([self.find(i) for i in range(len(self.p))], dtype=np.int64)


def _moments(labels_flat: np.ndarray, chans: tuple, k: int, step: int = 1):
    """Count, sums and sums of outer products of the points of each label (>= 0).

    ``chans`` are the contiguous flat x, y, z channels of the cloud; ``step`` > 1
    uses every step-th pixel only (for the provisional planes that steer growth).

    Labels come in runs along the image rows: the float64 sums are taken per run
    (``np.add.reduceat``) and then gathered per label.  Ten ``np.bincount`` passes
    over the pixels cost 3x more (accumulating a long run into one bin is a serial
    dependency chain); the pixels go through a cache-sized buffer in chunks, and each
    of the nine sums (three coordinates, six products) is reduced as soon as it is
    made, from one row buffer (the same per-run sums as one reduceat over a
    nine-row block, with a working set a third of its size: 15 % faster).
    """
    lab = np.asarray(labels_flat)[::step]
    n_px = len(lab)
    cnt = np.zeros(k, np.int64)
    s = np.zeros((k, 3))
    so = np.zeros((k, 3, 3))
    if n_px == 0 or k == 0:
        return cnt, s, so
    chunk = _MOMENT_CHUNK
    # run starts, plus the chunk boundaries (a run never crosses a chunk): one mask and
    # one flatnonzero (sorted and unique by construction; np.union1d sorts them again)
    first = np.empty(n_px, bool)
    np.not_equal(lab[1:], lab[:-1], out=first[1:])
    first[::chunk] = True
    starts = np.flatnonzero(first)
    run_lab = lab[starts].astype(np.int64)
    run_len = np.diff(np.append(starts, n_px))
    sums = np.empty((9, len(starts)))
    buf = np.empty((3, min(chunk, n_px)))
    prod = np.empty(min(chunk, n_px))
    cuts = np.searchsorted(starts, np.arange(0, n_px, chunk))
    cuts = np.append(cuts, len(starts))
    for ci, c0 in enumerate(range(0, n_px, chunk)):
        a, b = cuts[ci], cuts[ci + 1]
        if run_lab[b - 1] < 0 and a + 1 >= b:
            sums[:, a:b] = 0.0                   # one unlabelled run: nothing to sum
            continue
        c1 = min(c0 + chunk, n_px)
        m = c1 - c0
        f = buf[:, :m]
        st = starts[a:b] - c0
        for i in range(3):
            f[i] = chans[i][c0 * step:c1 * step:step] if step > 1 else chans[i][c0:c1]
            np.add.reduceat(f[i], st, out=sums[i, a:b])
        pr = prod[:m]
        row = 3
        for i in range(3):
            for j in range(i, 3):
                np.multiply(f[i], f[j], out=pr)
                np.add.reduceat(pr, st, out=sums[row, a:b])
                row += 1
    mine = run_lab >= 0
    rl = run_lab[mine]
    sums = sums[:, mine]
    cnt[:] = np.bincount(rl, run_len[mine], minlength=k)[:k].astype(np.int64)
    per = np.stack([np.bincount(rl, sums[i], minlength=k)[:k] for i in range(9)])
    s[:] = per[:3].T
    row = 3
    for i in range(3):
        for j in range(i, 3):
            so[:, i, j] = per[row]
            so[:, j, i] = per[row]
            row += 1
    return cnt, s, so


#: Pixels per chunk of :func:`_moments` (its 3 coordinate rows and a product row, float64,
#: 512 kB, stay in L2).  It also splits the runs whose sums are taken: a change moves the
#: sums by rounding.
_MOMENT_CHUNK = 1 << 14


def _label_index(labels: np.ndarray, k: int):
    """The pixels of each label 0..k-1 in raster order: ``order[starts[r]:starts[r + 1]]``.

    The same slices as ``order = np.argsort(labels.reshape(-1), kind="stable")`` with
    ``starts = np.searchsorted(labels.reshape(-1)[order], np.arange(k + 1))``, but the
    runs of equal labels along the rows are sorted instead of the pixels (a few
    thousand runs, not 300k pixels) and then expanded; the pixels of negative
    labels are left out (``starts[0]`` is 0).

    Parameters
    ----------
    labels : ndarray (H, W) or (N,) int
        Labels in [-1, k); -1 (or any negative) for none.
    k : int

    Returns
    -------
    order : ndarray (M,) int64
        Flat pixel indices, grouped by label, ascending within each label.
    starts : ndarray (k + 1,) int64
    """
    lab = np.asarray(labels).reshape(-1)
    n = len(lab)
    if n == 0 or k <= 0:
        return np.zeros(0, np.int64), np.zeros(max(k, 0) + 1, np.int64)
    first = np.empty(n, bool)
    first[0] = True
    np.not_equal(lab[1:], lab[:-1], out=first[1:])
    run0 = np.flatnonzero(first)
    run_lab = lab[run0].astype(np.int64)
    run_len = np.diff(np.append(run0, n))
    mine = (run_lab >= 0) & (run_lab < k)
    run0, run_lab, run_len = run0[mine], run_lab[mine], run_len[mine]
    starts = np.zeros(k + 1, np.int64)
    np.cumsum(np.bincount(run_lab, run_len, minlength=k)[:k].astype(np.int64), out=starts[1:])
    by = np.argsort(run_lab, kind="stable")
    run0, run_len = run0[by], run_len[by]
    total = int(starts[-1])
    # order[j] = run0[run] + (j - first j of the run): a repeat of the offsets plus a ramp,
    # written in pieces of whole runs of about _INDEX_CHUNK pixels (the piece stays in the
    # L2 cache between the repeat and the addition; the same integers)
    out_start = np.cumsum(run_len) - run_len
    offs = run0 - out_start
    order = np.empty(total, np.int64)
    ramp = np.arange(min(total, _INDEX_CHUNK) + int(run_len.max(initial=0)), dtype=np.int64)
    cut = np.searchsorted(out_start, np.arange(0, total, _INDEX_CHUNK))
    cut = np.append(cut, len(run0))
    for i in range(len(cut) - 1):
        ra, rb = int(cut[i]), int(cut[i + 1])
        if ra >= rb:
            continue
        a = int(out_start[ra])
        b = int(out_start[rb]) if rb < len(run0) else total
        # order[j] = (offs[run] + a) + (j - a)
        np.add(np.repeat(offs[ra:rb] + a, run_len[ra:rb]), ramp[:b - a], out=order[a:b])
    return order, starts


#: Pixels per piece of :func:`_label_index`'s expansion (int64: 256 kB).
_INDEX_CHUNK = 1 << 15


def _shift_pairs(img: np.ndarray, step: int):
    """Yield (A, B) views of ``img`` and its shift by ``step`` in 4 directions."""
    h, w = img.shape[:2]
    for dy, dx in ((0, step), (step, 0), (step, step), (step, -step)):
        if dy >= h or abs(dx) >= w:      # an image (crop) narrower than the step
            continue
        ay = slice(0, h - dy)
        by = slice(dy, h)
        ax = slice(max(0, -dx), w - max(0, dx))
        bx = slice(max(0, dx), w - max(0, -dx))
        yield (ay, ax), (by, bx), float(np.hypot(dy, dx))


def _optional(module: str, name: str):
    """``module.name`` if that module exists and defines it, else None."""
    try:
        mod = importlib.import_module(module)
    except ImportError:
        return None
    return getattr(mod, name, None)


def _scaled_noise(noise: SensorNoise, planes, cnt, focal, n_big: int = 3,
                  min_points: int = 50) -> SensorNoise:
    """The noise model scaled by the smallest RMS/prediction ratio of the largest segments."""
    idx = [i for i in np.argsort(-np.asarray(cnt)) if planes[i] is not None][:n_big]
    if not idx:
        return noise
    # an RMS from n points is known to 1/sqrt(2n): segments of fewer than min_points
    # (10 %) do not scale the model (a 45-point patch once cut it to 0.4 of the truth)
    idx = [i for i in idx if cnt[i] >= min_points] or idx[:1]
    ratios = [planes[i].rms_m / max(_noise_of(planes[i], focal, noise), 1e-9) for i in idx]
    k = float(np.clip(min(ratios), 0.35, 4.0))
    return replace(noise, a_m=noise.a_m * k, b_per_m=noise.b_per_m * k, c_m=noise.c_m * k,
                   lateral_px=noise.lateral_px * k, lateral_angle_px=noise.lateral_angle_px * k,
                   disparity_step_px=noise.disparity_step_px * k)


# _noise_of results of the current scan, keyed by the identities of plane and noise
# (both kept in the entry, so an id cannot be reused while its entry lives); cleared at
# the start of every segment_depth call.  A hit returns the value the same code gave.
_NOISE_CACHE: dict = {}


def _noise_of(plane: Plane, focal, noise, z_std_m: float = 0.0) -> float:
    """Expected point-to-plane noise of a plane's points (axial + quantisation), metres.

    ``z_std_m`` is the spread of the points' depths: the noise grows with depth, so
    the expected RMS of a plane that spans metres (a table seen at a slant) is
    ``sqrt(E[sigma(z)^2])``, taken by 3-point Gauss quadrature over a uniform depth
    range of that standard deviation.
    """
    key = (id(plane), id(noise), float(focal), float(z_std_m))
    hit = _NOISE_CACHE.get(key)
    if hit is not None and hit[0] is plane and hit[1] is noise:
        return hit[2]
    value = _noise_of_uncached(plane, focal, noise, z_std_m)
    if len(_NOISE_CACHE) > 4096:
        _NOISE_CACHE.clear()
    _NOISE_CACHE[key] = (plane, noise, value)
    return value


def _noise_of_uncached(plane: Plane, focal, noise, z_std_m: float = 0.0) -> float:
    """Point-to-plane noise of a plane's points (metres), without the cache.

    The axial sigma at the centroid's depth (or at three depths spanning ``z_std_m``,
    Gauss weights) projected on the normal, plus the lateral sigma ``z / f`` in pixels
    projected on it, for the viewing angle between the centroid's ray and the normal.
    """
    if type(noise) is SensorNoise:
        return _noise_of_point(plane, float(focal), noise, float(z_std_m))
    c = np.asarray(plane.centroid_m)
    zc = max(float(c[2]), 0.1)
    ray = c / max(np.linalg.norm(c), 1e-9)
    theta = float(np.arccos(np.clip(abs(ray @ plane.normal), 0.0, 1.0)))
    if z_std_m > 0.0:
        half = np.sqrt(3.0) * z_std_m
        zs = np.maximum(zc + half * np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)]), 0.1)
        wts = np.array([5.0, 8.0, 5.0]) / 18.0
    else:
        zs, wts = np.array([zc]), np.array([1.0])
    # along the normal: an axial error counts cos(theta), a lateral one sin(theta) z / f
    ax = effective_sigma_m(zs, focal, noise, theta) * np.cos(theta)
    lat = float(noise.sigma_lateral_px(theta)) * zs / focal * np.sin(theta)
    return float(np.sqrt(np.sum(wts * (ax ** 2 + lat ** 2))))


def _noise_of_point(plane: Plane, focal: float, noise: SensorNoise,
                    z_std_m: float = 0.0) -> float:
    """:func:`_noise_of_uncached` for a :class:`SensorNoise` itself, on Python floats.

    The same value, bit for bit: the sensor model's scalar form
    (:func:`perception.sensor._effective_sigmas_scalar` and
    :func:`~perception.sensor._sigma_lateral_px_scalar`, equal to the array forms)
    at the same depths, numpy's own ``arccos``, ``cos`` and ``sin`` on the same
    scalars, the same IEEE operations in the same order for the projection on the
    normal (the three quadrature terms summed left to right, as ``np.sum`` adds
    three), without the small arrays' and the wrappers' overhead (~45-80 us a call,
    20-40 calls a scan).
    """
    c = np.asarray(plane.centroid_m)
    zc = max(float(c[2]), 0.1)
    nrm = c.dot(c)                               # np.linalg.norm's sum for a 1-D array
    ray = c / max(np.sqrt(nrm), 1e-9)
    cosr = abs(ray @ plane.normal)
    # np.clip(x, 0, 1) of a non-negative x (NaN stays NaN)
    cosr = 1.0 if cosr > 1.0 else cosr
    theta = float(np.arccos(cosr))
    if z_std_m > 0.0:
        half = np.sqrt(3.0) * z_std_m
        k = float(np.sqrt(0.6))
        zs = [max(zc + half * -k, 0.1), max(zc + half * 0.0, 0.1), max(zc + half * k, 0.1)]
        wts = [5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0]
    else:
        zs, wts = [zc], [1.0]
    sig = _effective_sigmas_scalar(zs, focal, noise, theta)
    lat_px = _sigma_lateral_px_scalar(noise, theta)
    cos_t, sin_t = float(np.cos(theta)), float(np.sin(theta))
    total = None
    for zi, wi, si in zip(zs, wts, sig):
        # along the normal: an axial error counts cos(theta), a lateral one sin(theta) z / f
        ax = si * cos_t
        lat = lat_px * zi / focal * sin_t
        term = wi * (ax * ax + lat * lat)
        total = term if total is None else total + term
    return float(np.sqrt(total))


def _zstd(n, s1, s2) -> float:
    """Standard deviation of the depths from a segment's moments, metres."""
    if n < 2:
        return 0.0
    zm = s1[2] / n
    return float(np.sqrt(max(s2[2, 2] / n - zm * zm, 0.0)))


def _band_refit(q: np.ndarray, plane: Plane, sig_m: float, iters: int, min_points: float):
    """Refit a plane ``iters`` times on the points within 2.5 noise sigmas of the last fit.

    The plane a region's points mostly lie on when some of them belong to another
    surface (a rim across a crease, the support past an edge): each round keeps the
    points of ``q`` (N, 3, metres, finite) within ``2.5 sig_m`` (metres) of the
    current plane, starting from ``plane``, and fits them.  None when a round keeps
    fewer than ``min_points`` points.
    """
    pl = plane
    for _ in range(iters):
        keep = np.abs(pl.distance(q)) <= 2.5 * sig_m
        if keep.sum() < min_points:
            return None
        pl = fit_plane(q[keep])
    return pl


def _coplanar(a: Plane, b: Plane, deg, focal, noise, p) -> bool:
    """Are planes ``a`` and ``b`` one surface: normals within ``deg`` degrees and each
    centroid within ``2 grow_sigma`` noise sigmas (the noisier plane's) of the other plane?
    """
    if a is None or b is None:
        return False
    if float(np.clip(a.normal @ b.normal, -1, 1)) < np.cos(np.deg2rad(deg)):
        return False
    tol = p.grow_sigma * max(_noise_of(a, focal, noise), _noise_of(b, focal, noise)) * 2.0
    return abs(a.distance(b.centroid_m[None])[0]) <= tol and \
        abs(b.distance(a.centroid_m[None])[0]) <= tol


def _is_curved(plane: Plane, focal, noise, p, z_std_m: float = 0.0) -> bool:
    """Is a segment's plane residual RMS above ``curved_factor`` times the noise
    expected at its depth (a curved surface, not a plane)?
    """
    return plane.rms_m > p.curved_factor * _noise_of(plane, focal, noise, z_std_m)


def _width(n, s1, s2) -> float:
    """In-plane width of a segment across its long axis, metres (2 sqrt(3) x middle std)."""
    if n < 3:
        return 0.0
    mean = s1 / n
    cov = s2 / n - np.outer(mean, mean)
    ev = np.linalg.eigvalsh(cov)
    return float(2.0 * np.sqrt(3.0 * max(ev[1], 0.0)))


def _surface_distance(prim, q: np.ndarray) -> np.ndarray:
    """Distances of the points ``q`` (N, 3) from a sphere's or a cylinder's surface, metres."""
    return np.abs(np.linalg.norm(radial_m(prim, q), axis=1) - prim.radius_m)


def _maybe_parallel(normals: np.ndarray, n: np.ndarray, deg: float) -> np.ndarray:
    """Rows of ``normals`` (K, 3; NaN rows for none) that may pass :func:`_coplanar`'s
    angle test against ``n``: the dot products of one matrix product, with a margin of
    1e-9 for their rounding against the test's own (a row left out fails the test)."""
    with np.errstate(invalid="ignore"):
        return normals @ n >= np.cos(np.deg2rad(deg)) - 1e-9


def _support_tol_m(z_m, focal, noise):
    """How far (metres) a point at depth ``z_m`` (metres, scalar or array) may lie from
    the support plane and be on it: 3 noise sigmas plus half a pixel footprint."""
    return 3.0 * effective_sigma_m(z_m, focal, noise) + 0.5 * z_m / focal


def _depth_median(z: np.ndarray) -> float:
    """Median of the finite depths of every 4th row and column of ``z`` (metres, 1.0 if none).

    :func:`segment_depth` takes it once per scan (or the normals' equal value) and passes
    it on (edge specks, :func:`_holes`).
    """
    return _median_finite(z[::4, ::4])


def _median_finite(a: np.ndarray, default: float = 1.0) -> float:
    """``np.nanmedian`` of the finite values (same value, a third of the time); default if none."""
    f = a[np.isfinite(a)]
    return float(_median_1d(f)) if len(f) else default
