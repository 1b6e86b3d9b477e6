"""Normals of unorganized point clouds: PCA over the k nearest neighbours.

The smallest eigenvector of each point's neighbourhood covariance (closed form
for many 3x3 matrices at once), neighbours from :class:`scipy.spatial.cKDTree`
with ties at the k-th distance broken canonically (the same normals whatever
the point order), oriented towards the camera at the origin.
"""
from __future__ import annotations

import numpy as np

from .points import _cmin, _cptp


#: Voxel blocks whose covariance and normal are computed at a time (the temporaries stay in cache).
_EIG_CHUNK = 4096


def _smallest_eigvec(cxx, cxy, cxz, cyy, cyz, czz, out=None):
    """Smallest eigenvalue and its unit eigenvector of many symmetric 3x3 matrices (closed form).

    The six entries are (V,) float64 arrays (not modified); ``out``, when given, is a
    (V, 3) float64 array the eigenvectors are written into (and returned)."""
    # The operations of the expressions in the comments, in their order (the same values
    # to the last bit), most of them in place: a few buffers instead of ~60 temporaries.
    m = cxx + cyy  # m = (cxx + cyy + czz) / 3
    m += czz
    m /= 3.0
    a, b, c = cxx - m, cyy - m, czz - m
    sxy, sxz, syz = cxy * cxy, cxz * cxz, cyz * cyz  # (x ** 2 is x * x)
    pxy_yz, pxz_xy, pxz_yz = cxy * cyz, cxz * cxy, cxz * cyz
    # q = (a b c + 2 cxy cyz cxz - a cyz^2 - b cxz^2 - c cxy^2) / 2
    q = a * b
    q *= c
    t = 2 * cxy
    t *= cyz
    t *= cxz
    q += t
    q -= np.multiply(a, syz, out=t)
    q -= np.multiply(b, sxz, out=t)
    q -= np.multiply(c, sxy, out=t)
    q /= 2.0
    # p = (a a + b b + c c + 2 (cxy^2 + cxz^2 + cyz^2)) / 6
    p = a * a
    p += np.multiply(b, b, out=t)
    p += np.multiply(c, c, out=t)
    np.add(sxy, sxz, out=t)
    t += syz
    t *= 2
    p += t
    p /= 6.0
    sp = np.sqrt(np.maximum(p, 0.0, out=p), out=p)
    # r = clip(where(sp > 0, q / max(sp, 1e-300)^3, 0), -1, 1)
    np.power(np.maximum(sp, 1e-300, out=t), 3, out=t)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.divide(q, t, out=q)
    r[~(sp > 0)] = 0.0
    np.clip(r, -1.0, 1.0, out=r)
    # lam = m + 2 sp cos(arccos(r) / 3 + 2 pi / 3), the smallest of the three
    lam = np.arccos(r, out=r)
    lam /= 3.0
    lam += 2 * np.pi / 3
    np.cos(lam, out=lam)
    lam *= np.multiply(2, sp, out=t)
    lam += m
    # rows of (C - lam I); the eigenvector is the longest of their pairwise cross products
    # (component by component: no (V, 3, 3) stacks)
    a0, b1, c2 = np.subtract(cxx, lam, out=a), np.subtract(cyy, lam, out=b), np.subtract(czz, lam, out=c)
    # r0 = (a0, cxy, cxz), r1 = (cxy, b1, cyz), r2 = (cxz, cyz, c2)
    x01 = pxy_yz - cxz * b1           # cxy cyz - cxz b1
    y01 = pxz_xy - a0 * cyz           # cxz cxy - a0 cyz
    z01 = a0 * b1
    z01 -= sxy                        # a0 b1 - cxy cxy
    x02 = cxy * c2
    x02 -= pxz_yz                     # cxy c2 - cxz cyz
    y02 = sxz - a0 * c2               # cxz cxz - a0 c2
    z02 = a0 * cyz
    z02 -= pxz_xy                     # a0 cyz - cxy cxz
    x12 = b1 * c2
    x12 -= syz                        # b1 c2 - cyz cyz
    y12 = pxz_yz - cxy * c2           # cyz cxz - cxy c2
    z12 = pxy_yz - b1 * cxz           # cxy cyz - b1 cxz

    def sq3(x, y, z, out):  # x x + y y + z z
        np.multiply(x, x, out=out)
        out += np.multiply(y, y, out=t)
        out += np.multiply(z, z, out=t)
        return out
    n01 = sq3(x01, y01, z01, sxy)
    n02 = sq3(x02, y02, z02, sxz)
    n12 = sq3(x12, y12, z12, syz)
    use02 = n02 > n01  # argmax over (01, 02, 12), the first on ties
    for best, other in ((x01, x02), (y01, y02), (z01, z02), (n01, n02)):
        np.copyto(best, other, where=use02)  # best = where(use02, other, best)
    use12 = n12 > n01
    np.copyto(n01, n12, where=use12)
    ln = np.sqrt(n01, out=n01)
    bad = ln < 1e-300
    den = np.where(bad, 1.0, ln)
    # v = where(use12, (x12, y12, z12), (x01, y01, z01)) / den, a contiguous component at
    # a time (its strided column of v written once)
    v = np.empty((len(lam), 3)) if out is None else out
    for j, (best, other) in enumerate(((x01, x12), (y01, y12), (z01, z12))):
        np.copyto(best, other, where=use12)
        np.divide(best, den, out=v[:, j])
    if bad.any():  # isotropic or degenerate neighbourhoods: fall back to eigh
        # (the matrices of those rows only: (C - lam I) + lam I, entry by entry as before)
        i = np.flatnonzero(bad)
        li = lam[i][:, None]
        r0 = np.stack([a0[i], cxy[i], cxz[i]], axis=1)
        r1 = np.stack([cxy[i], b1[i], cyz[i]], axis=1)
        r2 = np.stack([cxz[i], cyz[i], c2[i]], axis=1)
        cov = np.stack([r0 + li * [1, 0, 0], r1 + li * [0, 1, 0], r2 + li * [0, 0, 1]], axis=1)
        v[i] = np.linalg.eigh(cov)[1][:, :, 0]
    return np.maximum(lam, 0.0, out=lam), v


def _neighbourhood_pca(p: np.ndarray, nb: np.ndarray, centre: np.ndarray, w: np.ndarray | None = None):
    """Smallest eigenvalue and eigenvector of the covariance of each neighbourhood ``p[nb]``
    (coordinates taken relative to ``centre``, one point per row, so that no precision is
    lost; the covariance does not depend on the reference point).  With weights ``w``
    (0 or 1, shaped like ``nb``) only the neighbours of weight 1 count."""
    # one contiguous (n, k) gather per coordinate (faster than strided views of p[nb])
    k = nb.shape[1]
    x, y, z = (np.take(np.ascontiguousarray(p[:, j]), nb) - centre[:, j:j + 1] for j in range(3))
    if w is None:
        mx, my, mz = x.mean(1), y.mean(1), z.mean(1)

        def m2(a, b):
            return np.einsum("nk,nk->n", a, b) / k
    else:
        x, y, z = x * w, y * w, z * w
        cnt = w.sum(1)
        mx, my, mz = x.sum(1) / cnt, y.sum(1) / cnt, z.sum(1) / cnt

        def m2(a, b):
            return np.einsum("nk,nk->n", a, b) / cnt  # a, b are zero outside the set
    return _smallest_eigvec(m2(x, x) - mx * mx, m2(x, y) - mx * my, m2(x, z) - mx * mz,
                            m2(y, y) - my * my, m2(y, z) - my * mz, m2(z, z) - mz * mz)


def _canonical_ties(dist: np.ndarray, nb: np.ndarray) -> None:
    """Order every row's neighbours by distance and, among equal distances, by index (in place).

    A kd-tree returns its neighbours sorted by distance, but equidistant ones in an order
    that depends on its build (leaf size, compaction, point order) and on the query (a
    distance bound); only rows that hold equal distances are re-sorted, so that sums
    over a row (the PCA) are the same to the last bit whatever tree produced it.
    """
    k = dist.shape[1]
    if k < 2:
        return
    eq = dist[:, 1:] == dist[:, :-1]  # (n, k - 1): runs of equal distances are contiguous
    # only rows with an equal pair out of index order change
    rows = np.flatnonzero((eq & (nb[:, 1:] < nb[:, :-1])).any(axis=1))
    if len(rows) == 0:
        return
    # sort each such row by (run of equal distances, index): the runs ascend with the
    # distances, so one integer sort of run * n + index per row orders every run by index
    n = int(nb[rows].max()) + 1
    key = np.zeros((len(rows), k), dtype=np.int64)
    np.cumsum(~eq[rows], axis=1, out=key[:, 1:])
    key *= n
    key += nb[rows]
    key.sort(axis=1)
    nb[rows] = key % n


def _tied_knn_pca(tree, p: np.ndarray, q: np.ndarray, k: int, workers: int = 1,
                  bound_m: float | None = None):
    """PCA of the ``k`` nearest neighbours of every query point with every point tied
    with the ``k``-th included.

    On quantised clouds (depth steps, grids) the ``k``-th and the next neighbours are
    often equidistant, and which of them a kd-tree returns depends on its build (point
    order, leaf size, the library).  Each neighbourhood here is the set of the points
    within the ``k``-th distance ``d_k`` (times ``1 + 1e-9``), which is the same set
    whatever the tie order: the ``k + 1``-th neighbour tells which rows are tied, and
    those rows are queried again with more neighbours until the last one lies beyond
    ``d_k``.  Equidistant neighbours are summed in the order of their indices
    (:func:`_canonical_ties`), so ``lam``, ``v`` and ``dist`` do not depend on the tree
    or on ``bound_m`` even in the last bit; in a row tied at the ``k``-th distance,
    which of the tied points is ``nb[:, -1]`` still does.

    Parameters
    ----------
    tree : scipy.spatial.cKDTree
        Tree of ``p``.
    p : ndarray (N, 3)
        The points, metres.
    q : ndarray (M, 3)
        Query points, metres.
    k : int
        Neighbourhood size (including the point itself), ``k < N``.
    workers : int
        Threads of the kd-tree query.
    bound_m : float or None
        Distance bound of the first query, metres (a kd-tree query that may stop at
        it is faster); rows whose ``k + 1``-th neighbour lies beyond it are queried
        again without it.  It changes nothing but the time.

    Returns
    -------
    lam : ndarray (M,)
        Smallest eigenvalue of each neighbourhood's covariance, m^2.
    v : ndarray (M, 3)
        Its unit eigenvector (not oriented).
    dist : ndarray (M, k)
        Distances of the ``k`` nearest neighbours, metres (ascending).
    nb : ndarray (M, k)
        Their indices (equidistant ones in ascending index order).
    """
    if bound_m is None:
        dist1, nb1 = tree.query(q, k=k + 1, workers=workers)
    else:
        dist1, nb1 = tree.query(q, k=k + 1, workers=workers, distance_upper_bound=bound_m)
        far = np.flatnonzero(~np.isfinite(dist1[:, k]))
        if len(far):
            dist1[far], nb1[far] = tree.query(q[far], k=k + 1, workers=workers)
    dist, nb = dist1[:, :k], np.ascontiguousarray(nb1[:, :k])
    _canonical_ties(dist, nb)
    r = dist[:, -1] * (1.0 + 1e-9) + 1e-15
    tied = np.flatnonzero(dist1[:, k] <= r)
    lam = np.empty(len(q))
    v = np.empty((len(q), 3))
    step = 100_000
    for i in range(0, len(q), step):  # every row (the few tied ones are redone below)
        lam[i:i + step], v[i:i + step] = _neighbourhood_pca(p, nb[i:i + step], q[i:i + step])
    kk = k
    while len(tied):
        # the tied rows again with more neighbours (k + 8, then twice as many), those
        # within r weighted 1
        kk = min(k + 8 if kk == k else 2 * kk, len(p))
        dt, nt = tree.query(q[tied], k=kk, workers=workers)
        done = (dt[:, -1] > r[tied]) | (kk == len(p))
        rows, dt, nt = tied[done], dt[done], nt[done]
        _canonical_ties(dt, nt)
        w = (dt <= r[rows, None]).astype(np.float64)
        lam[rows], v[rows] = _neighbourhood_pca(p, nt, q[rows], w)
        tied = tied[~done]
    return lam, v, dist, nb


def _knn_bound(tree, p: np.ndarray, k: int, workers: int = 1, sample: int = 256,
               quantile: float = 0.95) -> float:
    """A distance bound for the ``k + 1``-nearest-neighbour query of every point of ``p``:
    the ``quantile`` of the ``k + 1``-th neighbour distances of about ``sample`` points
    (every ``N // sample``-th), metres.  The points beyond it are queried again without
    a bound, so it changes the time only."""
    d, _ = tree.query(p[::max(1, len(p) // sample)], k=k + 1, workers=workers)
    return float(np.quantile(d[:, -1], quantile)) * (1.0 + 1e-9)


def estimate_normals(points_m: np.ndarray, k: int = 16, workers: int = 1,
                     return_spacing: bool = False):
    """Unit normals by PCA over the ``k`` nearest neighbours, oriented towards the origin.

    The points are queried in octree-cell order (memory locality makes the kd-tree
    query several times faster); the covariances are batched and their smallest
    eigenvectors found in closed form.

    Parameters
    ----------
    points_m : ndarray (N, 3), finite
    k : int
        Neighbourhood size (including the point itself).
    workers : int
        Threads of the kd-tree query.
    return_spacing : bool
        Also return the nearest-neighbour distance of every point and the
        local-plane residual ``sqrt(lambda_min)``.

    Returns
    -------
    normals : ndarray (N, 3)
    spacing_m, residual_m : ndarray (N,)
        Only when ``return_spacing``.
    normal_noise_deg : float
        Only when ``return_spacing``: the normals' own angular noise, from the
        median angle between neighbouring normals.
    """
    from scipy.spatial import cKDTree
    from .octree import cell_order
    p_in = np.asarray(points_m, dtype=np.float64)
    n = len(p_in)
    k = int(max(1, min(k, n)))
    lo = _cmin(p_in)
    cell = max(float(np.max(_cptp(p_in))) / 64.0, 1e-9)
    order = cell_order(p_in, lo, cell)  # = np.argsort(cell_keys(...), kind="stable")
    p = p_in[order]
    # compacted nodes query faster (the neighbourhoods do not depend on the tree's build,
    # see _tied_knn_pca)
    tree = cKDTree(p, balanced_tree=False)
    if k < n:  # every point tied with the k-th neighbour in the PCA (tie order free)
        lam, normals, dist, nb = _tied_knn_pca(tree, p, p, k, workers, _knn_bound(tree, p, k, workers))
    else:
        dist, nb = tree.query(p, k=k, workers=workers)
        if k == 1:
            nb, dist = nb[:, None], dist[:, None]
        lam, normals = _neighbourhood_pca(p, nb, p)
    resid = np.sqrt(lam)
    flip = np.einsum("ij,ij->i", normals, p) > 0  # towards the sensor at the origin
    np.multiply(normals, -1, out=normals, where=flip[:, None])  # (normals[flip] *= -1 in place)
    out_n = np.empty_like(normals)
    out_n[order] = normals
    if return_spacing:
        # The cloud's own normal noise: the angle between a point's normal and its k-th
        # neighbour's.  Each normal's tilt is Rayleigh with scale sigma; the two
        # neighbourhoods share about 40 % of their points, so the angle between them has
        # median ~ 1.18 sqrt(2 x 0.6) sigma = 1.29 sigma on smooth surfaces (edges and
        # curvature barely move a median).
        cosn = np.abs(np.einsum("ij,ij->i", normals, normals[nb[:, -1]]))
        noise_deg = float(np.degrees(np.median(np.arccos(np.clip(cosn, 0.0, 1.0))))) / 1.29
        sp = np.empty(n)
        sp[order] = dist[:, 1] if k > 1 else 0.0
        rs = np.empty(n)
        rs[order] = resid
        return out_n, sp, rs, noise_deg
    return out_n
