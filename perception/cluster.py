"""Clustering of surface normals with the number of clusters chosen from the data.

Bisecting k-means (``cv2.kmeans`` with k = 2 on the worst cluster) on a
subsample of unit normals: start with one cluster, split the cluster whose
angular spread (RMS angle to its mean) is the largest while that spread
exceeds a bound derived from the measured normal noise, refine all centres
with a few global k-means iterations, and merge clusters whose mean normals
are closer than ``merge_deg``.  A box seen from a corner gives 3 face
orientations plus the table; a cylinder side gives a fan of clusters (its arcs),
which the segmentation merges again because no normal edge separates them.

All normals are expected to face the camera already (see
:mod:`perception.normals`), so n and -n never meet in one cluster; pass
``points`` to orient arbitrary normals first.

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> a = np.array([0, 0, -1.0]); b = np.array([0, -0.7071, -0.7071])
>>> n = np.vstack([a + 0.02 * rng.normal(size=(500, 3)), b + 0.02 * rng.normal(size=(500, 3))])
>>> n /= np.linalg.norm(n, axis=1, keepdims=True)
>>> cl = cluster_normals(n.reshape(1, -1, 3), seed=0)
>>> len(cl.centers)
2
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import ParameterError

__all__ = ["NormalClusters", "estimate_normal_noise_deg", "cluster_normals", "nearest_center",
           "mode_filter", "mode_filter_bytes"]


@dataclass(frozen=True, eq=False)
class NormalClusters:
    """Result of :func:`cluster_normals`.

    Attributes
    ----------
    centers : ndarray (K, 3)
        Unit mean normal of each cluster.
    labels : ndarray (H, W) int32
        Cluster of every pixel (nearest centre), -1 where the normal is missing.
    spread_deg : ndarray (K,)
        RMS angle of the sampled members to their centre, degrees.
    counts : ndarray (K,)
        Pixels per cluster.
    noise_deg : float
        Measured per-pixel normal noise the split bound was derived from, degrees.
    bound_deg : float
        Spread above which a cluster was split.
    """

    centers: np.ndarray
    labels: np.ndarray
    spread_deg: np.ndarray
    counts: np.ndarray
    noise_deg: float
    bound_deg: float

    def mean_normals(self) -> np.ndarray:
        """The image of cluster-mean normals, (H, W, 3), NaN where unlabelled."""
        table = np.vstack([self.centers.astype(np.float32), np.full((1, 3), np.nan, np.float32)])
        return table[np.where(self.labels >= 0, self.labels, len(self.centers))]


def estimate_normal_noise_deg(normals: np.ndarray, mask: np.ndarray | None = None,
                              step_px: int = 6, channels: tuple | None = None) -> float:
    """Per-component normal noise from the data, degrees.

    The angle between normals ``step_px`` apart (far enough to be nearly
    independent) is Rayleigh distributed with scale ``sqrt(2) sigma`` on flat
    surfaces; its median is ``1.665 sqrt(2) sigma``.  Edges and curved parts
    only fill the upper tail, so the median is robust to them.

    Parameters
    ----------
    normals : ndarray (H, W, 3)
    mask : ndarray (H, W) bool or None
        Pixels to use (e.g. non-edge pixels).
    step_px : int
    channels : tuple of 3 ndarrays or None
        The (H, W) x, y, z channels of ``normals``, when the caller has them.

    Returns
    -------
    float
        sigma in degrees (1.0 when there are too few pixels).
    """
    # pixels (2 i, 2 j) and (2 i, 2 j + step_px): for an even step both are columns of the
    # every-other-pixel subsample, step_px / 2 apart (one strided copy per image, then
    # contiguous rows; the same pairs)
    even = step_px % 2 == 0 and step_px > 0
    hs = step_px // 2
    if channels is not None:
        # the same dot products on the contiguous channels (x*x' + y*y' + z*z')
        if even:
            sub = [np.ascontiguousarray(np.asarray(c)[::2, ::2]) for c in channels]
            ca, cb = [c[:, :-hs] for c in sub], [c[:, hs:] for c in sub]
        else:
            ca = [np.asarray(c)[:, :-step_px:2][::2] for c in channels]
            cb = [np.asarray(c)[:, step_px::2][::2] for c in channels]
        d = ca[0] * cb[0]
        d += ca[1] * cb[1]
        d += ca[2] * cb[2]
    else:
        n = np.asarray(normals, dtype=np.float32)
        a, b = n[:, :-step_px:2][::2], n[:, step_px::2][::2]
        d = np.einsum("...i,...i->...", a, b)
    ok = np.isfinite(d)
    if mask is not None:
        m = np.asarray(mask, bool)
        if even:
            ms = np.ascontiguousarray(m[::2, ::2])
            ok &= ms[:, :-hs] & ms[:, hs:]
        else:
            ok &= m[:, :-step_px:2][::2] & m[:, step_px::2][::2]
    d = d[ok]
    if len(d) < 50:
        return 1.0
    ang = np.rad2deg(np.arccos(np.clip(_median_finite(d), -1.0, 1.0)))
    return float(ang / (1.665 * np.sqrt(2.0)))


def _median_finite(d: np.ndarray):
    """``np.median`` of a 1-D array without NaN, the same value and type, with less work.

    One ``np.partition`` at the middle: ``np.median`` partitions at the last rank as
    well (its NaN check) and, for an even length, at two middle ranks.  Here the lower
    middle is the maximum of the lower part and the two are averaged by ``np.mean`` as
    ``np.median`` does.
    """
    h = len(d) // 2
    p = np.partition(d, h)
    if len(d) % 2:
        return p[h]
    return np.mean(np.array([p[:h].max(), p[h]], dtype=p.dtype))


#: Resolution of the (nx, ny) lookup grid of :func:`nearest_center`.
_LUT_STEPS = 256


def nearest_center(normals: np.ndarray, centers: np.ndarray,
                   channels: tuple | None = None) -> np.ndarray:
    """Index of the nearest centre (largest dot product) for every normal, -1 if missing.

    Normals facing the camera (``nz <= 0``) are looked up in a table over
    (nx, ny) built once per call (0.008 resolution, far below the normal noise);
    any others are compared with the centres directly.

    Parameters
    ----------
    normals : ndarray (..., 3)
    centers : ndarray (K, 3)
    channels : tuple of 3 ndarrays or None
        The x, y, z channels of ``normals`` as contiguous float32 arrays of shape
        ``normals.shape[:-1]``, when the caller has them (saves splitting; they are
        not modified).

    Returns
    -------
    ndarray (...) int32
    """
    return _nearest_center_bytes(normals, centers, channels)[0]


#: Pixels per row strip of the cell computation and remap of :func:`_nearest_center_bytes`
#: (the strip's two float32 cell images stay in the L2 cache).
_CELL_STRIP_PX = 32768


def _nearest_center_bytes(normals: np.ndarray, centers: np.ndarray,
                          channels: tuple | None = None):
    """:func:`nearest_center` and, on its table path and for one centre, the labels as bytes (-1 is 255).

    The table path computes the cells and reads the table in row strips of about
    ``_CELL_STRIP_PX`` pixels (each pixel's arithmetic and lookup are its own, so the
    strips give the same labels as one pass).

    Returns
    -------
    labels : ndarray (...) int32
    labels_u8 : ndarray (...) uint8 or None
        ``labels.astype(np.uint8)`` (K < 128), or None off the table path (K > 1).
    """
    n = np.asarray(normals, dtype=np.float32)
    shape = n.shape[:-1]
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    if channels is None:
        # contiguous channels: strided access to (N, 3) arrays is an order of magnitude slower
        # (cv2.mixChannels into one block: the same values in half the time of cv2.split)
        nx, ny, nz = np.empty((3, int(np.prod(shape))), np.float32)
        if len(nx):
            cv2.mixChannels([np.ascontiguousarray(n.reshape(-1, 1, 3))],
                            [nx.reshape(-1, 1), ny.reshape(-1, 1), nz.reshape(-1, 1)],
                            [0, 0, 1, 1, 2, 2])
    else:
        nx, ny, nz = (np.ascontiguousarray(a, dtype=np.float32).reshape(-1) for a in channels)
    if len(c) == 0:
        return np.full(shape, -1, np.int32), None
    if len(c) == 1:
        # label 0 wherever there is a normal: the bytes 0 / 255 (-1), widened once
        b8 = (nx != nx).view(np.uint8)
        b8 *= np.uint8(255)
        return b8.view(np.int8).astype(np.int32).reshape(shape), b8.reshape(shape)
    m = _LUT_STEPS
    # uint8 table (K <= 255): a quarter of the memory an int32 gather reads
    lut = _argmax_dot(_lut_grid_cols(), c).astype(np.uint8 if len(c) < 256 else np.int32)
    # Back-facing normals (nz > 0; NaN compares False) are compared directly below.
    back = np.flatnonzero(nz > 0)
    pb = np.stack([nx[back], ny[back], nz[back]], 1).astype(np.float64) if len(back) else None
    # ((n + 1) m / 2) truncated into [0, m - 1]; a missing nx goes to the cell -1, off the table
    half = np.float32(m / 2.0)

    def cell(a, nan_cell, t):
        np.add(a, np.float32(1.0), out=t)
        t *= half
        cv2.patchNaNs(t, nan_cell)
        np.minimum(t, np.float32(m - 1), out=t)   # >= 0 for unit normals
        np.trunc(t, out=t)                # rounds (-1, 0) to 0 as the clip did
        return t

    # remap wants a 2-D map below 2^15 on each side
    grid = shape if len(shape) == 2 else (1, len(nx))
    b8 = None
    if len(c) < 128 and max(grid) < 32767:
        # The (nx, ny) table as an m x m image read by one nearest-neighbour remap at the
        # integer cells (exact: no rounding happens): it reads the float32 cells as they
        # are and writes one byte per pixel, where a gather needs an 8-byte intp index
        # per pixel written and read first; off the table (missing normals) it reads
        # the border value 255, which is -1 as int8.
        table = lut.reshape(m, m).astype(np.uint8)
        gh, gw = grid
        nx2, ny2 = nx.reshape(grid), ny.reshape(grid)
        b8 = np.empty(grid, np.uint8)
        rows = max(1, _CELL_STRIP_PX // max(gw, 1))
        tx, ty = np.empty((2, min(rows, gh), gw), np.float32)
        for r0 in range(0, gh, rows):
            r1 = min(r0 + rows, gh)
            cx = cell(nx2[r0:r1], -1.0, tx[:r1 - r0])
            cy = cell(ny2[r0:r1], 0.0, ty[:r1 - r0])
            b8[r0:r1] = cv2.remap(table, cy, cx, cv2.INTER_NEAREST,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=255)
        b8 = b8.reshape(-1)
        out = b8.view(np.int8).astype(np.int32)
    else:
        ix = cell(nx, -1.0, np.empty_like(nx))
        iy = cell(ny, 0.0, np.empty_like(ny))
        np.maximum(ix, np.float32(0.0), out=ix)
        ix *= np.float32(m)
        ix += iy
        out = lut[ix.astype(np.intp)].astype(np.int32)
        out[nx != nx] = -1
    if pb is not None:
        out[back] = _argmax_dot(tuple(pb.T), c)
        if b8 is not None:
            b8[back] = out[back].astype(np.uint8)
    return out.reshape(shape), (None if b8 is None else b8.reshape(shape))


def _label_counts(labels: np.ndarray, k: int, labels_u8: np.ndarray | None = None) -> np.ndarray:
    """Pixels per label 0..k-1 of an int label image (-1 ignored; ``labels_u8``: its bytes)."""
    if 0 < k <= 32:
        # one comparison and count per label on uint8 labels (-1 -> 255): a bincount
        # over long runs of one label is a serial chain of increments, 5x slower
        u8 = labels.reshape(-1).astype(np.uint8) if labels_u8 is None else \
            labels_u8.reshape(-1)
        return np.array([cv2.countNonZero(cv2.compare(u8, j, cv2.CMP_EQ)) for j in range(k)],
                        np.int64)
    lab = labels.reshape(-1)
    return np.bincount(lab[lab >= 0], minlength=k)


def _argmax_dot(cols: tuple, centers: np.ndarray) -> np.ndarray:
    """Index of the largest dot product with ``centers`` for every vector, int32.

    The same result as ``np.argmax(x @ centers.T, axis=1)`` (the first centre wins
    a tie) without a BLAS product: OpenBLAS spreads an (N, 3) x (3, K) product of
    this size over its worker threads, whose spinning costs several times the
    product's own CPU time (cylinder scan, K = 7: 30 ms instead of 1.5 ms), and an
    argmax along a short last axis is slow as well.

    Parameters
    ----------
    cols : tuple of 3 ndarrays (N,)
        The x, y, z components of the vectors (contiguous float64 is fastest).
    centers : ndarray (K, 3)

    Returns
    -------
    ndarray (N,) int32
    """
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    x, y, z = cols
    n = len(x)
    lab = np.zeros(n, np.int32)
    if len(c) == 0:
        return lab
    # in chunks of _ARGMAX_CHUNK vectors: the chunk's running best, products and mask stay
    # in the L2 cache over the K centres (each vector's arithmetic is its own)
    step = min(n, _ARGMAX_CHUNK)
    best_b, d_b, tmp_b = np.empty((3, step), np.result_type(x, c))
    better_b = np.empty(step, bool)
    for a in range(0, n, step):
        e = min(a + step, n)
        xa, ya, za, la = x[a:e], y[a:e], z[a:e], lab[a:e]
        best, d, tmp, better = best_b[:e - a], d_b[:e - a], tmp_b[:e - a], better_b[:e - a]
        np.multiply(xa, c[0, 0], out=best)
        np.multiply(ya, c[0, 1], out=tmp)
        best += tmp
        np.multiply(za, c[0, 2], out=tmp)
        best += tmp
        for j in range(1, len(c)):
            np.multiply(xa, c[j, 0], out=d)
            np.multiply(ya, c[j, 1], out=tmp)
            d += tmp
            np.multiply(za, c[j, 2], out=tmp)
            d += tmp
            np.greater(d, best, out=better)
            np.putmask(la, better, j)          # la[better] = j, without the index pass
            np.maximum(best, d, out=best)
    return lab


#: Vectors per chunk of :func:`_argmax_dot` (its float64 buffers, 384 kB, stay in L2).
_ARGMAX_CHUNK = 1 << 14


_GRID: list = []
_GRID_COLS: list = []


def _lut_grid_cols() -> tuple:
    """The x, y, z columns of :func:`_lut_grid` as contiguous arrays (cached)."""
    if not _GRID_COLS:
        g = _lut_grid()
        _GRID_COLS.append(tuple(np.ascontiguousarray(g[:, i]) for i in range(3)))
    return _GRID_COLS[0]


def _lut_grid() -> np.ndarray:
    """Unit normals facing the camera at the centres of the (nx, ny) lookup cells (cached)."""
    if not _GRID:
        m = _LUT_STEPS
        g = (np.arange(m) + 0.5) / m * 2.0 - 1.0
        gx, gy = np.meshgrid(g, g, indexing="ij")
        gz = -np.sqrt(np.clip(1.0 - gx ** 2 - gy ** 2, 0.0, None))
        _GRID.append(np.stack([gx, gy, gz], -1).reshape(-1, 3))
    return _GRID[0]


def _centers(x: np.ndarray, labels: np.ndarray, k: int, cols: tuple | None = None) -> np.ndarray:
    """Unit mean of each cluster (as in :func:`_spread`, without the spread).

    ``cols``: the columns of ``x`` as contiguous arrays, when the caller has them (the
    same weights without bincount's copy of each strided column).
    """
    cols = cols if cols is not None else tuple(x[:, i] for i in range(3))
    sums = np.stack([np.bincount(labels, c, minlength=k) for c in cols], 1)
    return sums / np.maximum(np.linalg.norm(sums, axis=1), 1e-12)[:, None]


def _spread(x: np.ndarray, labels: np.ndarray, k: int, cols: tuple | None = None):
    """Unit mean, RMS angle (deg) and size of each cluster (vectorised with bincount).

    ``cols`` as in :func:`_centers`.
    """
    counts = np.bincount(labels, minlength=k)
    cols = cols if cols is not None else tuple(x[:, i] for i in range(3))
    sums = np.stack([np.bincount(labels, c, minlength=k) for c in cols], 1)
    norm = np.linalg.norm(sums, axis=1)
    centers = sums / np.maximum(norm, 1e-12)[:, None]
    cosang = np.clip(np.einsum("ij,ij->i", x, centers.take(labels, axis=0)), -1.0, 1.0)
    sq = np.bincount(labels, np.arccos(cosang) ** 2, minlength=k)
    spread = np.rad2deg(np.sqrt(sq / np.maximum(counts, 1)))
    return centers, spread, counts


def cluster_normals(normals: np.ndarray, mask: np.ndarray | None = None, *,
                    points: np.ndarray | None = None, noise_deg: float | None = None,
                    spread_factor: float = 2.5, min_bound_deg: float = 3.0,
                    merge_deg: float | None = None, max_k: int = 16,
                    min_fraction: float = 0.0015, max_samples: int = 8000,
                    seed: int = 0, channels: tuple | None = None) -> NormalClusters:
    """Cluster unit normals by k-means with k chosen from the data.

    Parameters
    ----------
    normals : ndarray (H, W, 3) or (N, 3)
        Unit normals, NaN where missing.
    mask : ndarray bool or None
        Pixels to learn the clusters from (e.g. not on an edge); every pixel
        with a normal is labelled in the end.
    points : ndarray like ``normals`` or None
        If given, normals are first flipped to face the camera.
    noise_deg : float or None
        Per-component normal noise; measured by :func:`estimate_normal_noise_deg`
        when None.
    spread_factor : float
        A cluster is split while its RMS spread exceeds
        ``max(min_bound_deg, spread_factor * sqrt(2) * noise_deg)``.
    min_bound_deg : float
    merge_deg : float or None
        Clusters closer than this are merged (default: the split bound).
    max_k : int
    min_fraction : float
        Clusters smaller than this fraction of the samples are not split further.
    max_samples : int
    seed : int
        Seeds OpenCV's k-means and the subsample.
    channels : tuple of 3 ndarrays or None
        The x, y, z channels of ``normals`` (contiguous float32, shape
        ``normals.shape[:-1]``) when the caller has them; ignored with ``points``.

    Returns
    -------
    NormalClusters
    """
    return _cluster_normals(normals, mask, points=points, noise_deg=noise_deg,
                            spread_factor=spread_factor, min_bound_deg=min_bound_deg,
                            merge_deg=merge_deg, max_k=max_k, min_fraction=min_fraction,
                            max_samples=max_samples, seed=seed, channels=channels)[0]


def _cluster_normals(normals, mask=None, *, points=None, noise_deg=None, spread_factor=2.5,
                     min_bound_deg=3.0, merge_deg=None, max_k=16, min_fraction=0.0015,
                     max_samples=8000, seed=0, channels=None, have=None):
    """:func:`cluster_normals` and its labels as bytes (-1 is 255) when the table made them.

    ``have``: ``np.isfinite(channels[0])`` (H, W) when the caller has it (with ``channels``).

    Returns
    -------
    clusters : NormalClusters
    labels_u8 : ndarray (H, W) uint8 or None
        ``clusters.labels.astype(np.uint8)`` from :func:`_nearest_center_bytes`, or None.
    """
    if max_k < 1:
        raise ParameterError(f"max_k must be >= 1, got {max_k}")
    n = np.asarray(normals, dtype=np.float32)
    if n.shape[-1] != 3:
        raise ParameterError(f"normals must end in 3 components, got shape {n.shape}")
    shape = n.shape[:-1]
    if points is not None:
        from .normals import orient_towards_camera
        n = orient_towards_camera(n, points)
        channels = None                  # the flipped normals are not those channels
    flat = n.reshape(-1, 3)
    if channels is not None:
        have = (np.isfinite(np.asarray(channels[0])) if have is None else
                np.asarray(have, bool)).reshape(-1)
    else:
        have = np.isfinite(np.ascontiguousarray(cv2.extractChannel(flat.reshape(-1, 1, 3), 0)))
        have = have.reshape(-1)
    learn = have if mask is None else have & np.asarray(mask, bool).reshape(-1)
    if noise_deg is None:
        noise_deg = estimate_normal_noise_deg(n, mask, channels=channels) if n.ndim == 3 \
            else 1.0
    bound = max(float(min_bound_deg), spread_factor * np.sqrt(2.0) * float(noise_deg))
    merge = bound if merge_deg is None else float(merge_deg)
    idx = np.flatnonzero(learn)
    if len(idx) < 10:
        idx = np.flatnonzero(have)
    if len(idx) == 0:
        return NormalClusters(np.zeros((0, 3)), np.full(shape, -1, np.int32), np.zeros(0),
                              np.zeros(0, int), float(noise_deg), bound), None
    rng = np.random.default_rng(seed)
    if len(idx) > max_samples:
        idx = np.sort(rng.choice(idx, max_samples, replace=False))
    if channels is not None:
        x = np.stack([np.asarray(c).reshape(-1)[idx] for c in channels], 1).astype(np.float32)
    else:
        x = flat[idx].astype(np.float32)
    cv2.setRNGSeed(int(seed))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 1e-4)
    lab = np.zeros(len(x), np.int32)
    k = 1
    xd = x.astype(np.float64)
    xcols = tuple(np.ascontiguousarray(xd[:, i]) for i in range(3))
    centers, spread, counts = _spread(xd, lab, k, xcols)
    min_count = max(10, int(min_fraction * len(x)))
    while k < max_k:
        cand = np.where((spread > bound) & (counts >= 2 * min_count))[0]
        if len(cand) == 0:
            break
        j = cand[np.argmax(spread[cand])]
        sel = np.flatnonzero(lab == j)
        _, sub, _ = cv2.kmeans(x[sel], 2, None, crit, 2, cv2.KMEANS_PP_CENTERS)
        sub = sub.ravel()
        if sub.min() == sub.max():
            break
        lab[sel[sub == 1]] = k
        k += 1
        # A few global Lloyd steps on the unit sphere keep the partition consistent.
        for _ in range(2):
            lab = _argmax_dot(xcols, _centers(xd, lab, k, xcols))
        centers, spread, counts = _spread(xd, lab, k, xcols)
        keep = counts > 0
        if not keep.all():
            remap = np.cumsum(keep) - 1
            lab = remap[lab].astype(np.int32)
            k = int(keep.sum())
            centers, spread, counts = _spread(xd, lab, k, xcols)
    # Merge clusters whose centres are closer than ``merge`` degrees (largest first).
    order = np.argsort(-counts)
    groups: list[list[int]] = []
    cos_merge = np.cos(np.deg2rad(merge))
    for j in order:
        if counts[j] == 0:
            continue
        for g in groups:
            if centers[g[0]] @ centers[j] >= cos_merge:
                g.append(j)
                break
        else:
            groups.append([j])
    remap = np.zeros(max(k, 1), np.int32)
    for gi, g in enumerate(groups):
        remap[g] = gi
    lab = remap[lab]
    k = len(groups)
    centers, spread, _ = _spread(xd, lab, k, xcols)
    # Label every pixel with a normal by its nearest centre.
    # on the image (not the flat list): the table lookup is one remap of the image's shape
    labels_full, b8 = _nearest_center_bytes(n, centers, channels)
    labels_full = labels_full.reshape(-1)
    counts = _label_counts(labels_full, k, b8)
    return NormalClusters(centers, labels_full.reshape(shape), spread, counts,
                          float(noise_deg), bound), b8


def mode_filter(labels: np.ndarray, k: int, ksize: int = 5,
                mask: np.ndarray | None = None) -> np.ndarray:
    """Most frequent label in a ``ksize`` x ``ksize`` window (speckle removal).

    Parameters
    ----------
    labels : ndarray (H, W) int
        Labels in [0, k), -1 for none.
    k : int
    ksize : int
    mask : ndarray (H, W) bool or None
        Only labels at these pixels vote; pixels with label -1 stay -1.

    Returns
    -------
    ndarray (H, W) int32
    """
    return mode_filter_bytes(labels, k, ksize, mask)[0]


def _mode_filter_votes(lab: np.ndarray, k: int, ksize: int, mask) -> np.ndarray:
    """:func:`mode_filter` by one box filter of every label's votes (any labels, any window)."""
    vote = (lab >= 0) if mask is None else (lab >= 0) & np.asarray(mask, bool)
    # Votes are counted in uint8 (unnormalised box sums up to ksize^2), exact and faster
    # than float32; ksize above 15 would overflow and uses float32.
    dt = np.uint8 if ksize * ksize <= 255 else np.float32
    lab32 = lab.astype(np.int32, copy=False)
    best = np.zeros(lab.shape, dt)
    out = np.full(lab.shape, -1, np.int32)
    for j in range(k):
        m = (lab32 == j)
        m &= vote
        c = cv2.boxFilter(m.view(np.uint8) if dt is np.uint8 else m.astype(dt), -1,
                          (ksize, ksize), normalize=False, borderType=cv2.BORDER_CONSTANT)
        better = c > best
        np.copyto(out, np.int32(j), where=better)
        np.maximum(best, c, out=best)
    out[lab < 0] = -1
    return out


def mode_filter_bytes(labels: np.ndarray, k: int, ksize: int = 5,
                      mask: np.ndarray | None = None, labels_u8: np.ndarray | None = None):
    """:func:`mode_filter` and, when it ran on bytes, its result as bytes (-1 is 255).

    ``labels_u8``: ``labels.astype(np.uint8)`` when the caller has it and every label
    lies in [-1, k) (as :func:`_cluster_normals` gives them; saves the range check and
    the conversion).

    Returns
    -------
    labels : ndarray (H, W) int32
        ``mode_filter(labels, k, ksize, mask)``.
    labels_u8 : ndarray (H, W) uint8 or None
        ``labels.astype(np.uint8)`` (every label in [-1, 127)), or None when the
        general path ran.
    """
    lab = np.asarray(labels)
    if k <= 1 or ksize <= 1:
        return lab.astype(np.int32), None
    # (OpenCV's bindings read an array of 1 or 4 elements in an (n, 1) shape as a scalar,
    # so tiny images take the general path)
    if k < 128 and ksize * ksize <= 255 and lab.ndim == 2 and min(lab.shape) > 1 and \
            lab.dtype == np.int32:
        if labels_u8 is None:
            lo, hi = cv2.minMaxLoc(lab)[:2]
            ok = lo >= -1 and hi < k
        else:
            ok = True
        if ok:
            b = _mode_filter_bytes(lab, k, ksize, mask, labels_u8)
            return b.view(np.int8).astype(np.int32), b
    return _mode_filter_votes(lab, k, ksize, mask), None


def _mode_filter_bytes(lab: np.ndarray, k: int, ksize: int, mask,
                       l8: np.ndarray | None = None) -> np.ndarray:
    """:func:`mode_filter` of int32 labels in [-1, k), k < 128, windows of at most 255 px.

    The same votes and decisions on uint8 images with OpenCV: the labels as bytes
    (-1 -> 255), each label's 0/1 votes by a byte compare and AND, the winning label
    kept as a byte (255 = none, -1 as int8) and widened to int32 once.

    Parameters
    ----------
    lab : ndarray (H, W) int32
        Labels in [-1, k).
    k : int
    ksize : int
        Window side, pixels (``ksize ** 2 <= 255``).
    mask : ndarray (H, W) bool or None
        Pixels that vote (None: all labelled ones).

    Returns
    -------
    ndarray (H, W) uint8
        The winning label per pixel, 255 for none (-1 as int8).
    """
    if l8 is None:
        l8 = lab.astype(np.uint8)                 # labels in [-1, k): -1 -> 255
    vote = cv2.compare(l8, 255, cv2.CMP_NE)       # 255 where labelled
    if mask is not None:
        cv2.bitwise_and(vote, np.asarray(mask, bool).view(np.uint8), dst=vote)   # 0/1
    else:
        vote //= 255
    h, w = lab.shape
    r = ksize // 2
    best = np.zeros((h, w), np.uint8)
    out = np.full((h, w), 255, np.uint8)
    m = np.empty((h, w), np.uint8)
    better = np.empty((h, w), np.uint8)
    fill = np.empty((h, w), np.uint8)
    for j in range(k):
        cv2.compare(l8, j, cv2.CMP_EQ, dst=m)
        # Label j has votes only inside the box of its pixels, so its window counts are
        # 0 (never better) farther than ksize // 2 from that box: the counts and updates
        # run on the box grown by that much (the constant-0 border stands for the zero
        # votes around it; the same counts). Most labels cover a small part of the image.
        x, y, bw, bh = cv2.boundingRect(m)
        if bw == 0:
            continue
        ys = slice(max(y - r, 0), min(y + bh + r, h))
        xs = slice(max(x - r, 0), min(x + bw + r, w))
        mj, bj, oj, gj = m[ys, xs], best[ys, xs], out[ys, xs], better[ys, xs]
        cv2.bitwise_and(mj, vote[ys, xs], dst=mj)   # 0/1 votes of label j
        c = cv2.boxFilter(mj, -1, (ksize, ksize), normalize=False,
                          borderType=cv2.BORDER_CONSTANT)
        cv2.compare(c, bj, cv2.CMP_GT, dst=gj)
        fj = fill[ys, xs]
        fj[...] = j
        cv2.copyTo(fj, gj, oj)                    # out = j where label j has more votes
        cv2.max(bj, c, dst=bj)
    cv2.bitwise_or(out, cv2.compare(l8, 255, cv2.CMP_EQ), dst=out)   # unlabelled: 255
    return out
