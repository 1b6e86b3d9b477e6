"""Voxel grids of point clouds: downsampling, per-voxel moments and normals.

The voxel of every point (a dense table where the grid is small enough, sorted
keys elsewhere), per-voxel counts, sums and outer products, their 3 x 3 x 3
block sums (sparse kernels), the normals of the blocks' planes, and the voxel
spacing that sets the detection's defaults. Efficient RANSAC
(:func:`perception.ransac.detect_shapes`) runs on these voxels for large clouds.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .cloud_normals import _EIG_CHUNK, _neighbourhood_pca, _smallest_eigvec
from .octree import _sort_keys
from .points import _cmax, _cmin, _rows


def voxel_downsample(points_m: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean point per voxel of edge ``voxel_m``.

    Returns
    -------
    reduced : ndarray (V, 3)
    inverse : ndarray (N,) int
        Voxel index of every input point (to carry labels back).
    """
    p = np.asarray(points_m, dtype=np.float64)
    lo = _cmin(p)
    idx = np.floor((p - lo) / voxel_m).astype(np.int64)
    dims = _cmax(idx) + 1
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    for j in range(3):
        sums[:, j] = np.bincount(inverse, weights=p[:, j], minlength=len(counts))
    return sums / counts[:, None], inverse


class _VoxelGrid(NamedTuple):
    """The occupied voxels of a cloud (:func:`_voxel_grid`)."""
    lo: np.ndarray
    """(3,) lower corner of the grid, metres (one free layer below the points)."""
    dims: np.ndarray
    """(3,) int64 cells along x, y, z (one free layer above the points too)."""
    uniq: np.ndarray
    """(V,) int64 linear key ``(i * dims[1] + j) * dims[2] + k`` of every occupied voxel, ascending."""
    inverse: np.ndarray
    """(N,) int32 (int64 for 2^31 - 1 voxels or more, or through the sort) occupied voxel
    (index into ``uniq``) of every point."""
    counts: np.ndarray | None
    """(V,) int64 points per occupied voxel; None from ``_voxel_grid_table(..., counts=False)``
    through the table (:func:`_voxel_normals` counts them in the moments' first column)."""


class _TabledGrid(NamedTuple):
    """A :class:`_VoxelGrid` and its dense voxel table (:func:`_voxel_grid_table`)."""
    grid: _VoxelGrid
    table: np.ndarray | None
    """(prod(dims),) int32 (int64 for 2^31 - 1 voxels or more) voxel index + 1 of every
    cell, 0 empty (what :func:`_block_sums`
    and :func:`_block_matrix` take); None when the grid went through the sort."""


def _voxel_grid(p: np.ndarray, voxel_m: float, p_min_m: np.ndarray | None = None,
                max_cells: int = 1 << 25, chunk: int = 1 << 14,
                p_max_m: np.ndarray | None = None) -> _VoxelGrid:
    """Occupied voxels of edge ``voxel_m``: :func:`_voxel_grid_table` without the table (and
    the inverse int64)."""
    g = _voxel_grid_table(p, voxel_m, p_min_m, max_cells, chunk, p_max_m).grid
    return g._replace(inverse=g.inverse.astype(np.int64, copy=False))


def _voxel_grid_table(p: np.ndarray, voxel_m: float, p_min_m: np.ndarray | None = None,
                      max_cells: int = 1 << 25, chunk: int = 1 << 14,
                      p_max_m: np.ndarray | None = None, counts: bool = True) -> _TabledGrid:
    """Occupied voxels of edge ``voxel_m``, with a free last layer of cells in every column.

    (The grid starts a voxel below the column minima, but ``(min - (min - voxel)) / voxel``
    may round below 1: the lowest layer, cells 0, is not always empty; the neighbour
    look-ups of :func:`_block_sums` and :func:`_block_matrix` wrap below it into the
    empty last layers.)

    Grids of up to ``max_cells`` cells are indexed through a dense occupancy table (one
    scatter, one scan, one gather: no sort); larger ones by one sort of the keys.  Both
    give the same grid (that of ``np.unique(key, return_inverse=True, return_counts=True)``).

    Parameters
    ----------
    p : ndarray (N, 3), float64 or float32, finite
        Points, metres.
    voxel_m : float
        Voxel edge, metres.
    p_min_m, p_max_m : ndarray (3,) or None
        The column minima and maxima of ``p`` when known, metres (computed when None).
    max_cells : int
        Largest grid (cells) indexed through the dense table.
    chunk : int
        Rows whose keys are computed at a time (their temporaries stay in cache).
    counts : bool
        False: a grid indexed through the table comes without its ``counts`` (None; one
        pass over the points less, for a caller that sums the points per voxel anyway).

    Returns
    -------
    _TabledGrid
        ``grid``: the :class:`_VoxelGrid` (lower corner ``lo`` and ``dims``, metres and
        cells; the sorted keys ``uniq`` of the occupied voxels; the voxel ``inverse`` of
        every point; the points per voxel ``counts``).  ``table``: the dense voxel table
        (int64 voxel index + 1 of every cell, 0 empty), None when the grid went through
        the sort.
    """
    lo = np.asarray(_cmin(p) if p_min_m is None else p_min_m, dtype=np.float64) - voxel_m
    inv = 1.0 / voxel_m
    # the cell of a coordinate is (x - lo) * inv truncated (>= 1: truncation is floor);
    # that is monotonic in x, so the largest cell is the column maximum's
    hi = np.asarray(_cmax(p) if p_max_m is None else p_max_m, dtype=np.float64)
    dims = ((hi - lo) * inv).astype(np.int64) + 2
    total = int(np.prod(dims))
    key = np.empty(len(p), dtype=np.int64)
    # (i * dims[1] + j) * dims[2] + k, a chunk of rows at a time (its three columns and
    # the temporaries stay in cache)
    tb = np.empty(min(chunk, len(p)))  # (buffers: no temporaries per chunk)
    ib = np.empty(len(tb), dtype=np.int64)
    for c0 in range(0, len(p), chunk):
        pc = p[c0:c0 + chunk]
        m = len(pc)
        kc, t, ti = key[c0:c0 + m], tb[:m], ib[:m]
        for c in range(3):
            # (x - lo) in float64 (a float32 column converts exactly in the subtraction)
            np.subtract(pc[:, c], lo[c], out=t, dtype=np.float64)
            t *= inv
            if c == 0:
                kc[:] = t
            else:
                kc *= dims[c]
                ti[:] = t  # (t.astype(np.int64): the same cast)
                kc += ti
    if total <= max_cells:
        # np.unique(return_inverse, return_counts) through the table: the occupied cells
        # in key order are the set entries of a boolean table (zeroed on allocation: only
        # the pages of occupied cells are touched); a table of their ranks, read at every
        # point's key, is the inverse (its other entries are never read)
        occ = np.zeros(total, dtype=bool)
        occ[key] = True
        uniq = np.flatnonzero(occ)
        del occ
        # the ranks + 1 in a zeroed int32 table, which also serves the block look-ups of
        # _block_sums / _block_matrix (its unoccupied entries are read there: 0 = empty)
        # as their column ids, and whose entries less one are the inverse (int32: the
        # moments' and block sums' sparse kernels take int32 indices, and half the
        # int64 table's zeroing; 14 MB on the box scene of bench/ransac_vs_peers.py,
        # ~0 page faults a call -- a uint16 table made every call take ~3.6k page faults,
        # glibc trimming and regrowing its heap around the call's temporaries, ~15 % CPU)
        itype = np.int32 if len(uniq) < 2 ** 31 - 1 else np.int64
        table = np.zeros(total, dtype=itype)
        table[uniq] = np.arange(1, len(uniq) + 1, dtype=itype)
        inverse = np.take(table, key)
        inverse -= 1
        cnt = np.bincount(inverse, minlength=len(uniq)) if counts else None
        return _TabledGrid(_VoxelGrid(lo, dims, uniq, inverse, cnt), table)
    # np.unique(return_inverse, return_counts) by hand: one sort of the keys, as values
    # (the key shifted up with the point's index below it: about 2.5 times faster than
    # an argsort) when both fit into 63 bits
    sk, order = _sort_keys(key, total)
    new = np.empty(len(sk), dtype=bool)
    new[:1] = True
    np.not_equal(sk[1:], sk[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    uniq = sk[starts]
    inverse = np.empty(len(sk), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    cnt = np.diff(np.append(starts, len(sk)))
    return _TabledGrid(_VoxelGrid(lo, dims, uniq, inverse, cnt), None)


def voxel_downsample_normals(points_m: np.ndarray, voxel_m: float, k_edges: int = 16,
                             return_residual: bool = False):
    """Mean point per voxel of edge ``voxel_m`` with a normal from all the points around it.

    The normal of a voxel is the smallest principal axis of every input point in its
    3 x 3 x 3 voxel block (first and second moments summed per voxel, then over the
    block), oriented towards the sensor at the origin.  On a surface a block holds
    about nine voxels' points, so the normals of a downsampled cloud cost a few array
    passes over the input instead of a kd-tree over the voxels, and they average more
    points than ``k`` nearest voxels would.

    Parameters
    ----------
    points_m : ndarray (N, 3), finite
        Points, metres.
    voxel_m : float
        Voxel edge, metres.
    k_edges : int
        Voxels whose block residual exceeds 1.4 times the median (edges) or is below half
        of it (quantized depth steps) get the PCA normal of their ``k_edges`` nearest
        voxels instead (0: never).
    return_residual : bool
        Also return the local-plane residual ``sqrt(lambda_min)`` of every voxel's block
        (of the input points, metres).

    Returns
    -------
    reduced : ndarray (V, 3)
        Mean point of every occupied voxel, metres.
    inverse : ndarray (N,) int
        Voxel index of every input point.
    normals : ndarray (V, 3)
        Unit normal of every voxel.
    residual_m : ndarray (V,)
        Only when ``return_residual``.
    """
    v = _voxel_normals(np.asarray(points_m, dtype=np.float64), voxel_m, k_edges=k_edges)
    inverse = v.inverse.astype(np.int64, copy=False)
    if return_residual:
        return v.reduced, inverse, v.normals, v.residual
    return v.reduced, inverse, v.normals


class _VoxelNormals(NamedTuple):
    """The voxels of :func:`_voxel_normals`."""
    reduced: np.ndarray
    """(V, 3) mean point of every occupied voxel, metres."""
    inverse: np.ndarray
    """(N,) int voxel index of every input point."""
    normals: np.ndarray
    """(V, 3) unit normal of every voxel, towards the sensor at the origin."""
    residual: np.ndarray
    """(V,) local-plane residual ``sqrt(lambda_min)`` of every voxel's block, metres."""
    tree: object
    """The scipy cKDTree of ``reduced`` built for the edge normals, or None when none was needed."""
    moments: tuple
    """``(mom, origin_m)``: per voxel (rows) its point count and the sums of ``p - origin_m``
    and of the products ``xx, xy, xz, yy, yz, zz`` of those (10 columns; metres, m^2),
    ``origin_m`` (3,) the grid's centre."""


def _voxel_normals(p: np.ndarray, voxel_m: float, grid: _VoxelGrid | None = None, k_edges: int = 16,
                   table: np.ndarray | None = None, accept=None) -> _VoxelNormals | None:
    """:func:`voxel_downsample_normals` with its by-products, for :func:`detect_shapes`.

    Parameters
    ----------
    p : ndarray (N, 3), float64 or float32, finite
        Points, metres.
    voxel_m : float
        Voxel edge, metres.
    grid : _VoxelGrid or None
        ``_voxel_grid(p, voxel_m)`` when already computed.
    k_edges : int
        As in :func:`voxel_downsample_normals`.
    table : ndarray or None
        The dense voxel table of ``grid`` (:func:`_voxel_grid_table`), when built.
    accept : callable or None
        Called with the median block residual (metres) before the edge normals; when
        it returns False the function returns None at once (the caller does not use
        these voxels: no edge normals are computed for nothing).

    Returns
    -------
    _VoxelNormals or None
        None when ``accept`` rejected the residual.
    """
    lo, dims, uniq, inverse, _ = grid if grid is not None else _voxel_grid(p, voxel_m)
    v = len(uniq)
    centre = lo + 0.5 * voxel_m * dims
    padded = np.zeros((v + 1, 10))  # a zero row, then the moments (for _block_sums)
    mom = _voxel_moments(p, inverse, v, centre, out=padded[1:])
    # the mean point: mom[:, 1:4] / mom[:, :1] + centre (the first column counts the points
    # exactly), a contiguous column of the sums at a time
    reduced = np.empty((v, 3))
    for j in range(3):
        np.divide(mom[:, 1 + j], mom[:, 0], out=reduced[:, j])
        reduced[:, j] += centre[j]
    block = _block_sums(uniq, dims, table=table, padded=padded)
    lam, normals = np.empty(v), np.empty((v, 3))
    # a chunk of blocks at a time (the temporaries stay in cache); the nine means and the
    # six covariances as contiguous rows (one division of every entry by its count, then
    # e.g. cxy = mean(xy) - mx * my: the same operations as on strided columns, faster)
    e_t, cov, t = np.empty((9, _EIG_CHUNK)), np.empty((6, _EIG_CHUNK)), np.empty(_EIG_CHUNK)
    for c0 in range(0, v, _EIG_CHUNK):
        b = block[c0:c0 + _EIG_CHUNK]
        m = len(b)
        cnt = np.maximum(b[:, 0], 1.0)
        e = np.divide(b[:, 1:].T, cnt, out=e_t[:, :m])
        mx, my, mz = e[0], e[1], e[2]
        c6, tm = cov[:, :m], t[:m]
        for j, (i, f, g) in enumerate(((3, mx, mx), (4, mx, my), (5, mx, mz), (6, my, my), (7, my, mz),
                                       (8, mz, mz))):
            np.subtract(e[i], np.multiply(f, g, out=tm), out=c6[j])
        lam[c0:c0 + m] = _smallest_eigvec(*c6, out=normals[c0:c0 + m])[0]
    if accept is not None and not accept(float(np.median(np.sqrt(lam)))):
        return None
    tree = None
    if k_edges and v > k_edges:
        # Blocks across an edge (local-plane residual above 1.4 times the median) blend the
        # faces over a block's width, and blocks whose points are all but coplanar
        # (residual below half the median: one step of a quantized depth far away, whose
        # "plane" faces the sensor) mislead too: those voxels take the PCA normal of their
        # k_edges nearest voxels (voxel means smooth the steps) instead.
        med = np.median(lam)
        edge = np.flatnonzero((lam > 2.0 * med) | (lam < 0.25 * med))
        if len(edge):
            from scipy.spatial import cKDTree
            tree = cKDTree(reduced, balanced_tree=False, compact_nodes=False)
            _, nb = tree.query(reduced[edge], k=k_edges)
            normals[edge] = _neighbourhood_pca(reduced, nb, reduced[edge])[1]
    flip = np.einsum("ij,ij->i", normals, reduced) > 0  # towards the sensor at the origin
    np.multiply(normals, -1, out=normals, where=flip[:, None])  # (normals[flip] *= -1 in place)
    return _VoxelNormals(reduced, inverse, normals, np.sqrt(lam), tree, (mom, centre))


_SPARSE_KERNELS: dict = {}


def _sparse_kernel(name: str):
    """scipy's compiled sparse product ``csc_matvecs`` or ``csr_matvecs`` (private API of
    scipy.sparse, which uses them for every product), or None when this scipy lacks it or
    it does not compute ``y += A X`` as expected.  Resolved once, at the first use (a
    module import of scipy.sparse would cost ~0.17 s at ``import perception.ransac``),
    with a 1 x 1 smoke call for both index types; any failure means the public path."""
    if name not in _SPARSE_KERNELS:
        fn = None
        try:
            from scipy.sparse import _sparsetools
            cand = getattr(_sparsetools, name)
            for itype in (np.int32, np.int64):
                y = np.array([1.0])
                cand(1, 1, 1, np.array([0, 1], dtype=itype), np.array([0], dtype=itype),
                     np.array([2.0]), np.array([3.0]), y)
                if y[0] != 7.0:
                    raise ValueError(f"{name}: unexpected result {y[0]}")
            fn = cand
        except Exception:  # any failure: the public path
            fn = None
        _SPARSE_KERNELS[name] = fn
    return _SPARSE_KERNELS[name]


def _voxel_moments(p: np.ndarray, inverse: np.ndarray, n_voxels: int, origin_m: np.ndarray,
                   chunk: int = 1 << 12, accumulate: bool = True,
                   out: np.ndarray | None = None) -> np.ndarray:
    """Per voxel: the point count and the sums of ``r = p - origin_m`` and of ``xx, xy, xz,
    yy, yz, zz`` of ``r`` (V x 10; metres, m^2).

    The sums run over the points in their order, each from 0 -- as ``np.bincount(inverse,
    weights=...)`` adds them, with the same result to the last bit -- but a chunk of
    points at a time: the ten values of a chunk's points are formed in cache and added
    to their voxels' rows by scipy's sparse kernel ``csc_matvecs`` (the chunk's
    point-to-voxel matrix, one 1 per column, times the values), which accumulates into
    the moments (one pass over the points instead of ten).  ``accumulate=False``, or a
    scipy without that kernel: one ``np.bincount`` per column.  ``out``: a zeroed
    C-contiguous float64 (V, 10) array the moments are written into (and returned).
    ``n_voxels``: V, the number of voxels (the first column counts each one's points:
    the sum of a 1 per point, exact).
    """
    v = int(n_voxels)
    if out is not None and (out.shape != (v, 10) or out.dtype != np.float64 or not out.flags.c_contiguous):
        raise ValueError("_voxel_moments: out must be a C-contiguous float64 (V, 10) array")
    if not accumulate or _sparse_kernel("csc_matvecs") is None:
        # centred coordinates (no precision lost in the moments), one contiguous column each
        r = [np.subtract(p[:, j], origin_m[j], dtype=np.float64) for j in range(3)]
        mom = np.empty((v, 10)) if out is None else out
        mom[:, 0] = np.bincount(inverse, minlength=v)
        buf = np.empty(len(p))  # one buffer for the products
        for c, ax in enumerate(((0,), (1,), (2,), (0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), start=1):
            w = r[ax[0]] if len(ax) == 1 else np.multiply(r[ax[0]], r[ax[1]], out=buf)
            mom[:, c] = np.bincount(inverse, weights=w, minlength=v)
        return mom
    mom = np.zeros((v, 10)) if out is None else out
    # the chunk's ten values are formed in contiguous rows of ``cols`` (10, chunk) -- a
    # strided (chunk, 10) column per ufunc cost ~1.4 times as much -- and copied to the
    # point-by-point rows ``vals`` the kernel takes in one transposing copy
    cols = np.empty((10, chunk))
    cols[0] = 1.0
    vals = np.empty((chunk, 10))
    inverse = np.ascontiguousarray(inverse, dtype=np.int32 if inverse.dtype == np.int32 else np.int64)
    # _row_sums_by_group's kernel call, its column pointers and ones made once
    csc_matvecs = _sparse_kernel("csc_matvecs")
    ptr, ones, flat = np.arange(chunk + 1, dtype=inverse.dtype), np.ones(chunk), mom.ravel()
    for c0 in range(0, len(p), chunk):
        pc = p[c0:c0 + chunk]
        m = len(pc)
        b = cols[:, :m]
        # the same operations as before, each into its contiguous row (in float64: a float32
        # cloud's column converts exactly in the subtraction)
        x, y, z = b[1], b[2], b[3]
        np.subtract(pc[:, 0], origin_m[0], out=x, dtype=np.float64)
        np.subtract(pc[:, 1], origin_m[1], out=y, dtype=np.float64)
        np.subtract(pc[:, 2], origin_m[2], out=z, dtype=np.float64)
        np.multiply(x, x, out=b[4])
        np.multiply(x, y, out=b[5])
        np.multiply(x, z, out=b[6])
        np.multiply(y, y, out=b[7])
        np.multiply(y, z, out=b[8])
        np.multiply(z, z, out=b[9])
        w = vals[:m]
        w[...] = b.T
        csc_matvecs(v, m, 10, ptr[:m + 1], inverse[c0:c0 + m], ones[:m], w.ravel(), flat)
    return mom


def _row_sums_by_group(values: np.ndarray, group: np.ndarray, n_groups: int,
                       out: np.ndarray | None = None) -> np.ndarray:
    """Sums of the rows of ``values`` (M, C) per group ``group`` (M,) in ``[0, n_groups)``:
    ``(n_groups, C)``, every group's rows added in their order from 0 -- what one
    ``np.bincount(group, weights=values[:, j])`` per column gives, to the last bit, in one
    pass (scipy's ``csc_matvecs`` kernel; bincount of strided columns when it is missing).
    ``out``: a C-contiguous float64 (n_groups, C) array the sums are added to (and
    returned), each group's rows after its value there."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    group = np.ascontiguousarray(group, dtype=np.int64)
    m, c = values.shape
    if out is None:
        out = np.zeros((n_groups, c))
    elif out.dtype != np.float64 or not out.flags.c_contiguous or out.shape != (n_groups, c):
        raise ValueError("_row_sums_by_group: out must be a C-contiguous float64 (n_groups, C) array")
    csc_matvecs = _sparse_kernel("csc_matvecs")
    if csc_matvecs is None:
        for j in range(c):
            out[:, j] += np.bincount(group, weights=values[:, j], minlength=n_groups)
        return out
    csc_matvecs(n_groups, m, c, np.arange(m + 1, dtype=np.int64), group, np.ones(m), values.ravel(),
                out.ravel())
    return out


def _block_sums(uniq: np.ndarray, dims: np.ndarray, mom: np.ndarray | None = None,
                max_cells: int = 1 << 25, chunk: int = 1024, table: np.ndarray | None = None,
                padded: np.ndarray | None = None) -> np.ndarray:
    """Sums of the per-voxel rows ``mom`` over the 3 x 3 x 3 block of every voxel
    (:func:`_block_matrix` times ``mom``, to the last bit).

    The matrix is never built whole: ``chunk`` of its rows at a time (their index and
    value arrays stay in cache) go through scipy's sparse kernel ``csr_matvecs``, which
    writes their sums straight into the result (the whole matrix of 27 entries a voxel
    would be 12 bytes x 27 x V of freshly mapped memory).  Without that kernel: the
    matrix product.  ``table``: :func:`_voxel_grid`'s dense table, when it built one.

    ``uniq`` must be the sorted keys of a grid of :func:`_voxel_grid_table` (or any grid
    whose last layer of cells in every column is empty): its highest cells are
    ``dims - 2``, so a voxel's neighbour keys lie in ``[-prod(dims), prod(dims))`` and
    a neighbour outside the grid (column index -1 or ``dims``) wraps around, as a
    negative index does, into a cell of a last layer, which is empty.  The lowest layer
    (cells 0) need not be empty: ``(min - (min - voxel)) / voxel`` may round below 1.
    With a dense table, every row's 27 entries are 1s at the table's entries (voxel
    index + 1, 0 empty) into the moments below a zero row, gathered by
    ``np.take(mode="wrap")`` (the same entries as the matrix's fancy indexing, negative
    keys included, and unbuffered): an empty neighbour adds that row's zeros, as the
    matrix's explicit zero entries add zero products (each sum is the same to the last
    bit), and the entries need no mask or shift.  The key range is checked (ValueError).

    Give either ``mom`` (V, C) or ``padded``, the ``(V + 1, C)`` float64 C-contiguous
    array whose row 0 is zero and whose other rows are the moments (built by the
    caller to save the copy; ValueError unless it is that).
    """
    v = len(uniq)
    if padded is not None:
        if mom is not None:
            raise ValueError("_block_sums takes mom or padded, not both")
        if (padded.ndim != 2 or len(padded) != v + 1 or padded.dtype != np.float64
                or not padded.flags.c_contiguous or np.any(padded[0] != 0.0)):
            raise ValueError("_block_sums: padded must be a (V + 1, C) C-contiguous float64 "
                             "array with a zero row 0")
        mom = padded[1:]
    elif mom is None:
        raise ValueError("_block_sums takes mom or padded")
    mom = np.ascontiguousarray(mom, dtype=np.float64)
    csr_matvecs = _sparse_kernel("csr_matvecs")
    if csr_matvecs is None:
        return _block_matrix(uniq, dims, max_cells, chunk, table) @ mom
    table, offs, itype = _block_lookup(uniq, dims, max_cells, table)
    c = mom.shape[1]
    out = np.zeros((v, c))
    if table is None:  # sorted keys (a grid too large for the table): masked entries
        ptr = np.arange(0, 27 * chunk + 1, 27, dtype=itype)
        for c0 in range(0, v, chunk):
            ids, data = _block_rows(uniq, table, offs, itype, c0, chunk)
            m = len(ids)
            csr_matvecs(m, v, c, ptr[:m + 1], ids.ravel(), data.ravel(), mom.ravel(),
                        out[c0:c0 + m].ravel())
        return out
    if v and (uniq[0] + offs[0] < -len(table) or uniq[-1] + offs[-1] >= len(table)):
        raise ValueError("_block_sums: voxel keys outside the grid's table (no empty last layer)")
    if padded is None:
        padded = np.empty((v + 1, c))
        padded[0] = 0.0
        padded[1:] = mom
    itype = table.dtype  # the table's entries are the column ids (< 2^31 for an int32 table)
    ptr = np.arange(0, 27 * chunk + 1, 27, dtype=itype)
    ones = np.ones(27 * chunk)
    nk = np.empty((min(chunk, v), 27), dtype=np.int64)
    ids = np.empty((min(chunk, v), 27), dtype=itype)
    for c0 in range(0, v, chunk):
        m = min(chunk, v - c0)
        np.add(uniq[c0:c0 + m, None], offs[None, :], out=nk[:m])  # (m, 27), row order
        # (negative keys as fancy indexing: "wrap"; a chunk whose smallest key is >= 0 has
        # every key in [0, len(table)) (checked above), where "clip" reads the same entries
        # and is ~15 % faster -- the keys ascend, so only the first chunks can go below 0)
        np.take(table, nk[:m], out=ids[:m], mode="clip" if uniq[c0] + offs[0] >= 0 else "wrap")
        csr_matvecs(m, v + 1, c, ptr[:m + 1], ids[:m].ravel(), ones[:27 * m], padded.ravel(),
                    out[c0:c0 + m].ravel())
    return out


def _voxel_spacing(reduced: np.ndarray, seed: int, grid: _VoxelGrid | None, table: np.ndarray | None,
                   voxel_m: float | None, tree) -> np.ndarray:
    """Nearest-neighbour distances of 2000 random voxel means (all when fewer), metres: the
    spacing behind the defaults of a voxel detection.  Through the dense voxel ``table``
    when given (:func:`_voxel_nn_dist`), else (and for the rows it cannot settle) the
    kd-tree ``tree`` of ``reduced`` (built when None)."""
    pick = np.random.default_rng(seed).choice(len(reduced), min(len(reduced), 2000), replace=False)

    def tree_fn():
        if tree is not None:
            return tree
        from scipy.spatial import cKDTree
        return cKDTree(reduced, balanced_tree=False, compact_nodes=False)
    if table is None:
        return tree_fn().query(_rows(reduced, pick), k=2)[0][:, 1]
    return _voxel_nn_dist(reduced, pick, grid, table, voxel_m, tree_fn)


def _voxel_nn_dist(reduced: np.ndarray, idx: np.ndarray, grid: _VoxelGrid, table: np.ndarray,
                   voxel_m: float, tree_fn) -> np.ndarray:
    """Distance from each voxel mean ``reduced[idx]`` to the nearest other voxel mean, metres:
    ``tree.query(reduced[idx], k=2)[0][:, 1]`` of a kd-tree of ``reduced``, to the last bit.

    A voxel's mean lies in its cell, so a mean nearer than ``voxel_m`` lies in its
    3 x 3 x 3 block: the 26 neighbour cells' means are looked up in the dense voxel
    ``table`` (voxel index + 1, 0 empty) and their distances computed as the kd-tree
    computes them (``sqrt((dx^2 + dy^2) + dz^2)``; a distance is the same whichever of
    equidistant neighbours a tree returns).  Rows whose nearest block neighbour is not
    clearly nearer than ``voxel_m`` ask the kd-tree ``tree_fn()`` instead.
    """
    dims = grid.dims
    offs = np.array([(a * dims[1] + b) * dims[2] + c for a in (-1, 0, 1) for b in (-1, 0, 1)
                     for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)], dtype=np.int64)
    ids = np.take(table, grid.uniq[idx][:, None] + offs[None, :])  # (M, 26)
    q = _rows(reduced, idx)
    cand = np.take(reduced, np.maximum(ids - 1, 0), axis=0)  # (M, 26, 3)
    d2 = np.empty(ids.shape)
    t = np.empty(ids.shape)
    for j in range(3):  # ((dx^2 + dy^2) + dz^2), d = q - neighbour (as the kd-tree)
        np.subtract(q[:, j:j + 1], cand[:, :, j], out=t)
        if j == 0:
            np.multiply(t, t, out=d2)
        else:
            d2 += np.multiply(t, t, out=t)
    d2[ids == 0] = np.inf
    dist = np.sqrt(d2.min(axis=1))
    far = np.flatnonzero(~(dist < voxel_m * (1.0 - 1e-9)))
    if len(far):
        dist[far] = tree_fn().query(q[far], k=2)[0][:, 1]
    return dist


def _block_lookup(uniq: np.ndarray, dims: np.ndarray, max_cells: int, table: np.ndarray | None):
    """The look-up of the block rows: ``(dense table or None, the 27 key offsets, index dtype)``."""
    v = len(uniq)
    offs = np.array([(a * dims[1] + b) * dims[2] + c
                     for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], dtype=np.int64)
    total = int(np.prod(dims))
    itype = np.int32 if 27 * v < 2 ** 31 else np.int64
    if table is None and total <= max_cells:
        table = np.zeros(total, dtype=np.int32)
        table[uniq] = np.arange(1, v + 1, dtype=np.int32)
    return table, offs, itype


def _block_rows(uniq: np.ndarray, table, offs: np.ndarray, itype, c0: int, chunk: int):
    """Rows ``c0 .. c0 + chunk`` of the block matrix: ``(column ids, 0/1 values)``, (c, 27)
    each, all 27 entries of every row (empty neighbours as explicit zeros at column 0:
    no compaction, whose boolean indexing cost more than the zeros' products)."""
    v = len(uniq)
    nk = uniq[c0:c0 + chunk, None] + offs[None, :]                   # (c, 27), row order
    if table is not None:
        t = table[nk].astype(itype, copy=False)
        data = np.empty(t.shape)
        np.not_equal(t, 0, out=data)
        t -= 1
    else:
        t = np.minimum(np.searchsorted(uniq, nk), v - 1).astype(itype)
        ok = uniq[t] == nk
        data = ok.astype(np.float64)
        t[~ok] = 0
    np.maximum(t, 0, out=t)
    return t, data


def _block_matrix(uniq: np.ndarray, dims: np.ndarray, max_cells: int = 1 << 25, chunk: int = 1024,
                  table: np.ndarray | None = None):
    """The (V x V) 0/1 matrix of the 3 x 3 x 3 voxel blocks (scipy CSR, 27 entries a row).

    ``uniq`` are the sorted linear keys of the occupied voxels of a grid of ``dims``
    (with a free last layer in every column: see :func:`_block_sums`); a sparse
    (V x V) neighbour matrix times the moments (27 stored entries a row, zeros for
    empty neighbours).  The dense look-up
    table is allocated zeroed (calloc: only the pages next to occupied voxels are ever
    touched); id + 1, 0 = empty.  The matrix's index and value arrays are filled
    ``chunk`` voxels at a time (the temporaries stay in cache).  ``table``: that table
    when :func:`_voxel_grid_table` built it, not built again.
    """
    v = len(uniq)
    table, offs, itype = _block_lookup(uniq, dims, max_cells, table)
    ids = np.empty((v, 27), dtype=itype)
    data = np.empty((v, 27))
    for c0 in range(0, v, chunk):
        ids[c0:c0 + chunk], data[c0:c0 + chunk] = _block_rows(uniq, table, offs, itype, c0, chunk)
    from scipy.sparse import csr_matrix
    indptr = np.arange(0, 27 * v + 1, 27, dtype=itype)
    return csr_matrix((data.ravel(), ids.ravel(), indptr), shape=(v, v))


def grid_normals(points_m: np.ndarray, k: int = 16, seed: int = 0, sample: int = 1500,
                 max_cells: int = 1 << 25):
    """Unit normals by PCA over voxel blocks, oriented towards the origin, with the cloud's spacing.

    The same estimator as :func:`estimate_normals` (the smallest principal axis of a
    neighbourhood of about ``k`` points) with the neighbourhoods taken from a voxel
    grid instead of a kd-tree: the points fall into cubic voxels of edge ``h``; the
    first and second moments of each voxel are summed over its 3 x 3 x 3 block, and
    the block's covariance gives the normal of every point in the voxel.  ``h`` is
    chosen so that a block holds about ``k`` points of a surface: ``h = 0.54 r_k``,
    with ``r_k`` the median distance to the ``k``-th neighbour of a random sample
    of ``sample`` points (a surface of density ``k / (pi r_k^2)`` puts ``~10.8 h^2``
    of its area, ``k`` points, into a block).  Points whose block holds fewer than
    ``k / 2`` points (sparse or isolated parts) get their normal from their ``k``
    nearest neighbours instead.  Memory and time are linear in the number of points
    (a few array passes and 27 look-ups per voxel): about half the CPU time of
    :func:`estimate_normals` on 60k points.  All points of a voxel share one normal,
    which makes two-point cylinder and sphere candidates rarer (their axis or centre
    comes from two normals): the accuracy sweep of ``bench/ransac_vs_peers.py`` lost a
    small cylinder with it, so :func:`detect_shapes` uses it only on request.

    Parameters
    ----------
    points_m : ndarray (N, 3), finite
    k : int
        Target neighbourhood size (points).
    seed : int
        Seed of the spacing sample.
    sample : int
        Points whose ``k`` nearest neighbours give the spacing, residual and density.
    max_cells : int
        Largest dense voxel look-up table; bigger grids use sorted-key search.

    Returns
    -------
    normals : ndarray (N, 3)
    spacing_m, residual_m : ndarray (S,)
        Nearest-neighbour distance and local-plane residual ``sqrt(lambda_min)`` of the
        ``k`` nearest neighbours of the sampled points.
    normal_noise_deg : float
        The normals' angular noise (median angle between a sampled point's normal and
        its ``k``-th neighbour's, / 1.29; see :func:`estimate_normals`).
    """
    from scipy.spatial import cKDTree
    p = np.asarray(points_m, dtype=np.float64)
    n = len(p)
    k = int(max(3, min(k, n)))
    tree = cKDTree(p, balanced_tree=False, compact_nodes=False)
    rng = np.random.default_rng(seed)
    pick = rng.choice(n, min(sample, n), replace=False) if n > sample else np.arange(n)
    dist, nb = tree.query(p[pick], k=k)
    lam_s, _ = _neighbourhood_pca(p, nb, p[pick])
    spacing = dist[:, 1]
    resid = np.sqrt(lam_s)
    r_k = float(np.median(dist[:, -1]))
    h = max(0.54 * r_k, 1e-9)
    # --- voxels and their moments (coordinates relative to the grid corner)
    lo = _cmin(p) - h
    ijk = np.floor((p - lo) / h).astype(np.int64)
    dims = _cmax(ijk) + 2
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    uniq, inv = np.unique(key, return_inverse=True)
    inv = inv.ravel()
    v = len(uniq)
    r = p - lo
    mom = np.empty((v, 10))
    mom[:, 0] = np.bincount(inv, minlength=v)
    cols = ((0,), (1,), (2,), (0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    for c, ax in enumerate(cols, start=1):
        w = r[:, ax[0]] if len(ax) == 1 else r[:, ax[0]] * r[:, ax[1]]
        mom[:, c] = np.bincount(inv, weights=w, minlength=v)
    block = _block_sums(uniq, dims, mom, max_cells)
    cnt = block[:, 0]
    safe = np.maximum(cnt, 1.0)
    mx, my, mz = block[:, 1] / safe, block[:, 2] / safe, block[:, 3] / safe
    _, vn = _smallest_eigvec(block[:, 4] / safe - mx * mx, block[:, 5] / safe - mx * my,
                             block[:, 6] / safe - mx * mz, block[:, 7] / safe - my * my,
                             block[:, 8] / safe - my * mz, block[:, 9] / safe - mz * mz)
    normals = vn[inv]
    sparse = np.flatnonzero(cnt[inv] < max(k // 2, 3))
    if len(sparse):  # thin parts: the k nearest neighbours
        _, nb2 = tree.query(p[sparse], k=k)
        _, normals[sparse] = _neighbourhood_pca(p, nb2, p[sparse])
    flip = np.einsum("ij,ij->i", normals, p) > 0  # towards the sensor at the origin
    np.multiply(normals, -1, out=normals, where=flip[:, None])  # (normals[flip] *= -1 in place)
    cosn = np.abs(np.einsum("ij,ij->i", normals[pick], normals[nb[:, -1]]))
    noise_deg = float(np.degrees(np.median(np.arccos(np.clip(cosn, 0.0, 1.0))))) / 1.29
    return normals, spacing, resid, noise_deg
