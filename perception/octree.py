"""An array-based octree for localised sampling of minimal sets (Schnabel et al. 2007, §4.3).

At level ``l`` the bounding cube of the cloud is divided into ``2**l`` cells per
axis.  The points are sorted once by the Morton (Z-order) code of their cell at
the deepest level; in that order every cell of every level is a contiguous run,
so the octree is one permutation plus, per level, each point's run start and
length.  Drawing further points of a minimal set "from the cell of the first
point" is two array look-ups, vectorised over a whole batch of candidates.

Examples
--------
>>> import numpy as np
>>> from perception.octree import CellOctree
>>> pts = np.random.default_rng(0).uniform(0, 1, (1000, 3))
>>> tree = CellOctree(pts, levels=4)
>>> tree.levels
4
>>> int(tree.cell_count(3, np.array([0]))[0]) > 0
True
"""
from __future__ import annotations

import numpy as np

__all__ = ["CellOctree", "cell_keys", "cell_order", "morton_codes"]

_BITS = 21  # 3 x 21 bits fit an int64 key


def _floor_cells(points_m: np.ndarray, origin_m, cell_m: float) -> np.ndarray:
    """``np.floor((points_m - origin_m) / cell_m).astype(np.int64)`` of (N, 3) points.

    Float64 points and origin go a column at a time (contiguous temporaries: about
    2.5 times faster than the rows of three broadcast against ``origin_m``; the same
    operations on the same float64 values); any other types take the broadcast
    formula itself, whose type promotion an in-place division would not follow.
    """
    p = np.asarray(points_m)
    o = np.asarray(origin_m)
    if p.ndim != 2 or p.shape[1] != 3 or o.shape != (3,) or p.dtype != np.float64 \
            or o.dtype != np.float64:
        return np.floor((p - origin_m) / cell_m).astype(np.int64)
    idx = np.empty(p.shape, dtype=np.int64)
    for j in range(3):
        t = np.subtract(p[:, j], o[j])
        t /= cell_m
        idx[:, j] = np.floor(t, out=t)
    return idx


def cell_keys(points_m: np.ndarray, origin_m: np.ndarray, cell_m: float) -> np.ndarray:
    """Integer keys of the cubic cells of size ``cell_m`` that the points fall in.

    Parameters
    ----------
    points_m : ndarray (N, 3)
    origin_m : ndarray (3,)
        Lower corner of the grid, metres.
    cell_m : float
        Cell edge length, metres (> 0).

    Returns
    -------
    keys : ndarray (N,) of int64
        ``ix | iy << 21 | iz << 42``, unique per cell.
    """
    idx = _floor_cells(points_m, origin_m, cell_m)
    np.clip(idx, 0, (1 << _BITS) - 1, out=idx)
    return idx[:, 0] | (idx[:, 1] << _BITS) | (idx[:, 2] << (2 * _BITS))


def cell_order(points_m: np.ndarray, origin_m: np.ndarray, cell_m: float) -> np.ndarray:
    """The stable order of :func:`cell_keys` (``np.argsort(cell_keys(...), kind="stable")``)
    by one sort of compact keys: the cells in the same (z, y, x) order, ties in index order.

    Returns
    -------
    order : ndarray (N,) int64
    """
    idx = _floor_cells(points_m, origin_m, cell_m)
    np.clip(idx, 0, (1 << _BITS) - 1, out=idx)
    if len(idx) == 0:
        return np.zeros(0, dtype=np.int64)
    dx, dy, dz = (int(idx[:, j].max()) + 1 for j in range(3))
    key = (idx[:, 2] * dy + idx[:, 1]) * dx + idx[:, 0]
    return _sort_keys(key, dx * dy * dz)[1]


def _spread3(v: np.ndarray) -> np.ndarray:
    """Spread the low 21 bits of ``v`` to every third bit (for Morton codes)."""
    v = v & 0x1FFFFF
    v = (v | (v << 32)) & 0x1F00000000FFFF
    v = (v | (v << 16)) & 0x1F0000FF0000FF
    v = (v | (v << 8)) & 0x100F00F00F00F00F
    v = (v | (v << 4)) & 0x10C30C30C30C30C3
    v = (v | (v << 2)) & 0x1249249249249249
    return v


_SPREAD_LUT_BITS = 12
_SPREAD_LUT: list = []


def _spread_lut() -> np.ndarray:
    """:func:`_spread3` of ``0 .. 2**12 - 1`` (made once, 32 kB)."""
    if not _SPREAD_LUT:
        _SPREAD_LUT.append(_spread3(np.arange(1 << _SPREAD_LUT_BITS, dtype=np.int64)))
    return _SPREAD_LUT[0]


def morton_codes(ijk: np.ndarray) -> np.ndarray:
    """Morton (Z-order) codes of integer cell coordinates ``(N, 3)`` in ``[0, 2**21)``.

    Sorting by the code sorts the cells of every coarser octree level into
    contiguous runs: the level-``l`` cell of a code is ``code >> 3 (d - l)``.
    Coordinates below ``2**12`` (octrees of up to 12 levels) take their spread bits from
    a table (one gather a column instead of eleven array operations; the same codes).
    """
    c = np.asarray(ijk, dtype=np.int64)
    if len(c) and 0 <= int(c.min()) and int(c.max()) < (1 << _SPREAD_LUT_BITS):
        lut = _spread_lut()
        code = np.take(lut, c[:, 2])
        code <<= 1
        code |= np.take(lut, c[:, 1])
        code <<= 1
        code |= np.take(lut, c[:, 0])
        return code
    return _spread3(c[:, 0]) | (_spread3(c[:, 1]) << 1) | (_spread3(c[:, 2]) << 2)


def _sort_keys(key: np.ndarray, n_keys: int) -> tuple[np.ndarray, np.ndarray]:
    """``(sorted keys, order)`` of non-negative int64 keys below ``n_keys``; points of equal
    keys in ascending index order."""
    n = len(key)
    bits = max(1, int(n - 1).bit_length())
    if int(max(n_keys - 1, 1)).bit_length() + bits <= 63:
        packed = key << bits
        packed |= np.arange(n, dtype=np.int64)
        packed.sort()
        order = packed & ((1 << bits) - 1)
        packed >>= bits
        return packed, order
    order = np.argsort(key, kind="stable")
    return key[order], order


def _checked_bounds(bounds) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` of :class:`CellOctree`'s private ``_bounds``, float64 (3,) each; ValueError
    unless they are two finite (3,) vectors with ``lo <= hi``."""
    try:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"CellOctree bounds must be two (3,) vectors: {exc}") from None
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"CellOctree bounds must be two (3,) vectors, got shapes {lo.shape} and {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("CellOctree bounds must be finite")
    if np.any(lo > hi):
        raise ValueError("CellOctree bounds need lo <= hi in every column")
    return lo, hi


class CellOctree:
    """Octree levels ``1 .. levels`` over a point set, as sorted cell runs.

    Parameters
    ----------
    points_m : ndarray (N, 3)
        Finite points, metres.
    levels : int
        Depth ``d`` of the octree (level ``l`` has cells of edge ``size / 2**l``).
    _bounds : tuple of two ndarray (3,) or None, keyword only, private
        The column minima and maxima of ``points_m`` when the caller has them, metres
        (computed when None).  Taken on trust: they must be those exactly (narrower or
        wider bounds give another octree), so only :func:`perception.ransac._detect`
        passes them, which computed them from the same points; shapes other than two
        (3,) vectors, non-finite values or ``lo > hi`` raise ValueError.

    Attributes
    ----------
    order : ndarray (levels, N) int32
        Point indices in Morton order of the cells (the same order serves every
        level, a read-only broadcast view).
    start, count : ndarray (levels, N) int32
        For every point, the start of its cell's run in ``order`` and the
        number of points in that cell (computed on first access; sampling and
        :meth:`cell_count` find the runs of the points they need by binary search
        in the sorted codes instead).
    """

    def __init__(self, points_m: np.ndarray, levels: int, *, _bounds=None):
        pts = np.asarray(points_m, dtype=np.float64)
        n = len(pts)
        self.levels = int(max(1, min(levels, _BITS)))
        if _bounds is not None:  # the caller's column minima and maxima of the points
            lo, hi = _checked_bounds(_bounds)
        if _bounds is None or not n:
            lo = np.array([pts[:, j].min() for j in range(3)]) if n else np.zeros(3)
            hi = np.array([pts[:, j].max() for j in range(3)]) if n else np.ones(3)
        self.size_m = float(max(np.max(hi - lo), 1e-9)) * (1 + 1e-9)
        self.origin_m = lo
        # One sort serves every level: in Morton (bit-interleaved) order of the deepest
        # level's cells, each cell of every coarser level is a contiguous run too.
        deep = self.levels
        idx = _floor_cells(pts, lo, self.size_m / 2 ** deep)
        np.clip(idx, 0, (1 << deep) - 1, out=idx)
        code = morton_codes(idx)
        # stable order of the codes (ties by index) by one sort of code|index values
        sk, order = _sort_keys(code, 1 << (3 * deep))
        self._codes = sk.view(np.uint64)  # sorted; unsigned: no overflow below
        self._rank = np.empty(n, dtype=np.int64)
        self._rank[order] = np.arange(n)
        self.order = np.broadcast_to(order.astype(np.int32), (self.levels, n))
        self._start = self._count = None

    def _runs(self, li: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Start in ``order`` and length of the level-``li + 1`` cell run of each point ``idx``."""
        shift = (3 * (self.levels - 1 - np.asarray(li, dtype=np.int64))).astype(np.uint64)
        key = self._codes[self._rank[idx]] >> shift
        first = np.searchsorted(self._codes, key << shift, side="left")
        end = np.searchsorted(self._codes, (key + np.uint64(1)) << shift, side="left")
        return first.astype(np.int64), (end - first).astype(np.int64)

    def _tables(self):
        if self._start is None:
            n = len(self._rank)
            lv = np.repeat(np.arange(self.levels), n)
            st, ct = self._runs(lv, np.tile(np.arange(n), self.levels))
            self._start = st.astype(np.int32).reshape(self.levels, n)
            self._count = ct.astype(np.int32).reshape(self.levels, n)
        return self._start, self._count

    @property
    def start(self) -> np.ndarray:
        return self._tables()[0]

    @property
    def count(self) -> np.ndarray:
        return self._tables()[1]

    def cell_size_m(self, level: int) -> float:
        """Edge length of the cells at ``level`` (1-based), metres."""
        return self.size_m / 2 ** level

    def cell_count(self, level: int, idx: np.ndarray) -> np.ndarray:
        """Number of points in the level-``level`` cell of each point ``idx``."""
        idx = np.asarray(idx)
        return self._runs(np.full(idx.shape, level - 1), idx)[1].astype(np.int32)

    def sample_in_cells(self, first: np.ndarray, level: np.ndarray, k: int,
                        rng: np.random.Generator) -> np.ndarray:
        """Draw ``k`` further points from the cell of each first point.

        Parameters
        ----------
        first : ndarray (B,) int
            Index of the first point of each minimal set.
        level : ndarray (B,) int
            Octree level (1-based) to draw from, per set.
        k : int
            Number of further points.
        rng : numpy Generator

        Returns
        -------
        idx : ndarray (B, k + 1) int
            ``first`` followed by the drawn points (may repeat when a cell is small;
            callers reject such sets).
        """
        li = np.asarray(level) - 1
        st, ct = self._runs(li, first)
        off = (rng.random((len(first), k)) * ct[:, None]).astype(np.int64)
        drawn = self.order[li[:, None], st[:, None] + off]
        return np.concatenate([np.asarray(first)[:, None], drawn], axis=1)
