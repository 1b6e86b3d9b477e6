"""Point arrays of clouds: validation, cleaning, canonical order, column extrema.

Clouds are (N, 3) arrays of metres in the camera frame. :func:`clean_points`
drops non-finite rows; :func:`canonical_order` sorts the points so that a
seeded detection gives the same shapes whatever the file's point order. The
column helpers are the fast forms of ``a.min(axis=0)`` and its kin on C-ordered
rows of three.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .errors import ParameterError


#: Rows of an (N, C) array that :func:`_wide_extrema` reduces as one wide row.
_WIDE_ROWS = 256


def _wide_reduce(a: np.ndarray, fn) -> np.ndarray | None:
    """``fn.reduce(a, axis=0)`` (``fn`` np.minimum or np.maximum) of a C-contiguous (N, C)
    float array with N >= 512 and C >= 1, as (N / 256, 256 C) wide rows -- one
    vectorised pass, ~2.4 times faster than column by column on rows of three -- then
    over the 256 groups and the leftover rows; None for other arrays.  The values are
    the column reductions' except for the sign of a zero and the bits of a NaN (the
    order of a reduction decides those): see :func:`_wide_extrema`."""
    n = len(a)
    if a.ndim != 2 or a.dtype.kind != "f" or not a.flags.c_contiguous or n < 2 * _WIDE_ROWS \
            or a.shape[1] == 0:
        return None
    c = a.shape[1]
    m = n // _WIDE_ROWS * _WIDE_ROWS
    r = fn.reduce(fn.reduce(a[:m].reshape(-1, _WIDE_ROWS * c), axis=0).reshape(_WIDE_ROWS, c), axis=0)
    if m < n:
        fn(r, fn.reduce(a[m:], axis=0), out=r)
    return r


def _wide_extrema(a: np.ndarray, fn) -> np.ndarray | None:
    """:func:`_wide_reduce` when every result is finite and non-zero (then the bits are
    the column reductions'), else None (the caller then reduces column by column and
    gets its bits)."""
    r = _wide_reduce(a, fn)
    return r if r is not None and np.all(np.isfinite(r) & (r != 0)) else None


def _cmin(a: np.ndarray) -> np.ndarray:
    """Column minima of an (N, C) array (as wide rows, :func:`_wide_extrema`, else column by
    column: both several times faster than ``a.min(axis=0)`` on C-ordered rows of three)."""
    r = _wide_extrema(a, np.minimum)
    return r if r is not None else np.array([a[:, j].min() for j in range(a.shape[1])])


def _cmax(a: np.ndarray) -> np.ndarray:
    """Column maxima of an (N, C) array (see :func:`_cmin`)."""
    r = _wide_extrema(a, np.maximum)
    return r if r is not None else np.array([a[:, j].max() for j in range(a.shape[1])])


def _cptp(a: np.ndarray) -> np.ndarray:
    """Column ranges of an (N, C) array (see :func:`_cmin`)."""
    return _cmax(a) - _cmin(a)


def _row_norms(a: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(a, axis=1)``: for (N, 3) float64 rows the square root of the three
    squares summed left to right (what its reduction of rows of three adds, the same bits)
    on the columns, about 5 times faster; other arrays go to np.linalg.norm."""
    a = np.asarray(a)
    if a.ndim != 2 or a.shape[1] != 3 or a.dtype != np.float64:
        return np.linalg.norm(a, axis=1)
    x, y, z = a[:, 0], a[:, 1], a[:, 2]
    s = x * x
    s += y * y
    s += z * z
    return np.sqrt(s, out=s)


def _rows(a: np.ndarray, idx) -> np.ndarray:
    """``a[idx]`` for row indices: ``np.take(..., axis=0)`` copies whole rows (about 3 times
    faster than fancy indexing of (N, 3) rows); boolean masks go the ordinary way."""
    idx = np.asarray(idx)
    return a[idx] if idx.dtype == bool else np.take(a, idx, axis=0)


# ----------------------------------------------------------------------------- input
def clean_points(points_m, name: str = "points") -> tuple[np.ndarray, np.ndarray]:
    """Validate a cloud: returns ``(finite points (M, 3) float64, indices of them)``.

    When every point is finite the points are the input itself (as float64; not copied):
    treat them as read-only.

    Raises
    ------
    WreathError
        If ``points_m`` is not an (N, 3) array of numbers (or an (H, W, 3) organized cloud).
    """
    try:
        p = np.asarray(points_m, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: expected an (N, 3) array of numbers")
    if p.ndim == 3 and p.shape[-1] == 3:
        p = p.reshape(-1, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError(f"{name}: expected an (N, 3) array, got shape {p.shape}")
    if np.isfinite(p).all():  # nothing to drop: no copy (the result may share memory with the input)
        return p, np.arange(len(p))
    ok = np.isfinite(p).all(axis=1)  # (not of x + y + z: a finite row's sum can overflow)
    idx = np.flatnonzero(ok)
    return p[idx], idx


class _CleanCloud(NamedTuple):
    """A validated cloud (:func:`_clean_scan`)."""
    points: np.ndarray
    """(M, 3) finite points, metres: float64, or the input itself when it is finite float64
    or float32 (see :func:`_clean_scan`)."""
    keep: np.ndarray
    """(M,) int indices of those points in the input."""
    p_min: np.ndarray | None
    """(3,) column minima of ``points``, metres, or None (not computed)."""
    p_max: np.ndarray | None
    """(3,) column maxima of ``points``, metres, or None."""
    sample: np.ndarray | None
    """Every ``max(1, M // 10_000)``-th row of ``points`` (a copy), or None."""


def _clean_scan(points_m, chunk: int = 1 << 14) -> _CleanCloud:
    """:func:`clean_points` with the column minima and maxima of the points and a strided
    sample of their rows, in one pass over the input.

    A C-contiguous float64 or float32 cloud gets its extrema from :func:`_wide_reduce`
    (finite and non-zero: the same values; not finite: the cloud goes to
    :func:`clean_points` at once; a zero, whose sign the order decides: as follows).
    A finite float cloud of shape (N, 3) or (H, W, 3) is read ``chunk`` rows at a time,
    and each chunk's column minima and maxima and its rows of the sample (float64) are
    taken while it is in cache.  It is finite when those extrema are (``min`` and ``max``
    propagate NaN, and an infinity is an extremum); the minima, maxima and rows are those
    of the whole cloud (as float64) to the last bit.  A float64 or float32 cloud is
    returned as it is (float32 converts to float64 exactly: the voxel path of
    :func:`detect_shapes` converts its rows chunk by chunk where it reads them, and the
    rest converts it whole); other float types are converted to float64 chunk by chunk.
    Any other input (not float, or not finite) goes through :func:`clean_points`, with
    ``p_min``, ``p_max`` and ``sample`` None.
    """
    a = np.asarray(points_m)
    if a.ndim == 3 and a.shape[-1] == 3:
        a = a.reshape(-1, 3)
    if a.ndim != 2 or a.shape[1] != 3 or a.dtype.kind != "f" or len(a) == 0:
        p, keep = clean_points(points_m)
        return _CleanCloud(p, keep, None, None, None)
    n = len(a)
    p = a if a.dtype in (np.float64, np.float32) else np.empty((n, 3))
    step = max(1, n // 10_000)
    if p is a:  # nothing to convert: the extrema as wide rows, the sample by one strided copy
        lo, hi = _wide_reduce(a, np.minimum), _wide_reduce(a, np.maximum)
        if lo is not None and hi is not None:
            if not (np.isfinite(lo).all() and np.isfinite(hi).all()):   # NaN or inf rows
                p, keep = clean_points(points_m)
                return _CleanCloud(p, keep, None, None, None)
            if (lo != 0).all() and (hi != 0).all():   # (a zero's sign: the loop below)
                return _CleanCloud(p, np.arange(n), lo.astype(np.float64),
                                   hi.astype(np.float64), np.array(a[::step], dtype=np.float64))
    sample = np.empty((len(range(0, n, step)), 3))
    mins, maxs = np.empty((3, -(-n // chunk))), np.empty((3, -(-n // chunk)))
    for i, c0 in enumerate(range(0, n, chunk)):
        pc = p[c0:c0 + chunk]
        if p is not a:
            pc[...] = a[c0:c0 + chunk]
        for j in range(3):
            col = pc[:, j]
            mins[j, i], maxs[j, i] = col.min(), col.max()
        s0 = -(-c0 // step) * step  # the first sampled row of the chunk
        sample[s0 // step:(s0 // step) + len(range(s0, c0 + len(pc), step))] = pc[s0 - c0::step]
    if not (np.isfinite(mins).all() and np.isfinite(maxs).all()):
        p, keep = clean_points(points_m)
        return _CleanCloud(p, keep, None, None, None)
    return _CleanCloud(p, np.arange(n), np.array([mins[j].min() for j in range(3)]),
                       np.array([maxs[j].max() for j in range(3)]), sample)


def canonical_order(points_m: np.ndarray) -> np.ndarray | None:
    """The permutation that sorts points lexicographically by x, then y, then z.

    Parameters
    ----------
    points_m : ndarray (N, 3)
        Points, metres (NaN rows go last, in their input order).

    Returns
    -------
    ndarray (N,) int or None
        The row order, or None when the rows are in that order already (one O(N) check).
    """
    p = np.asarray(points_m)
    if len(p) < 2:
        return None
    a, b = p[:-1], p[1:]
    with np.errstate(invalid="ignore"):
        eq_x, eq_y = a[:, 0] == b[:, 0], a[:, 1] == b[:, 1]
        ok = (a[:, 0] < b[:, 0]) | (eq_x & ((a[:, 1] < b[:, 1]) | (eq_y & (a[:, 2] <= b[:, 2]))))
    if ok.all():
        return None
    return np.lexsort((p[:, 2], p[:, 1], p[:, 0]))
