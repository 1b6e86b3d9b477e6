"""numpy's summation and sorting orders, for the other kernels.

The ``*_kernels`` modules reproduce numpy's results bit for bit, so where numpy
reduced an array they add in numpy's order, and where it sorted stably they sort
stably:

* :func:`pairwise_sum`: numpy's ``pairwise_sum``, the inner loop of a float64
  ``add`` reduction -- blocks of at most 128 values in eight running sums (fewer
  than 8 values one by one from ``-0.0``), a longer run split in two at half its
  length rounded down to a multiple of 8 and the halves' sums added;
* :func:`add_reduce`: ``np.add.reduce`` (``np.sum``, a ``mean``'s numerator) of a
  1-D run, which starts from the identity ``0.0``;
* :func:`add_reduceat`: ``np.add.reduceat`` of one run, which starts from its
  first value;
* :func:`stable_argsort`: ``np.argsort(kind="stable")`` of NaN-free float64 or int64
  keys (a bottom-up merge sort; numba's own sorts take seconds to compile);
* :func:`top_per_bin`: the first index of each bin in a sort by bin, then by value
  descending (the outermost point per bin of the face outlines and their sides).

No function here calls itself (numba's on-disk cache does not take recursive
functions): the halvings are written out four deep, which covers runs up to 1928
values, and a longer run is halved on an explicit stack.
"""
from __future__ import annotations

import numpy as np

from .jit import njit

__all__ = ["pairwise_sum", "add_reduce", "add_reduceat", "stable_argsort", "top_per_bin"]

#: The longest run whose halvings, four deep, end in blocks of at most 128 values.
_UNROLLED = 1928


@njit
def _block_sum(a, lo, n):
    """numpy's pairwise sum of ``a[lo:lo + n]`` for ``n <= 128``: one by one from
    ``-0.0`` below 8 values, else eight accumulators over the blocks of 8, their sum as
    a tree, then the rest one by one."""
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    lim = n - (n % 8)
    while i < lim:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit
def _stack_sum(a, lo, n):
    """:func:`pairwise_sum` with the halving on an explicit stack (frames: start,
    length, stage and the left half's sum)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    ws = np.empty((4, 64))                 # 64 halvings: far beyond any array
    top = 0
    ws[0, 0], ws[1, 0], ws[2, 0] = lo, n, 0.0
    ret = 0.0
    returning = False
    while True:
        if returning:
            if top < 0:
                return ret
            if ws[2, top] == 0.0:          # the left half is done: the right one next
                ws[3, top] = ret
                ws[2, top] = 1.0
                fn = np.int64(ws[1, top])
                h = fn // 2
                h -= h % 8
                top += 1
                ws[0, top], ws[1, top], ws[2, top] = ws[0, top - 1] + h, fn - h, 0.0
                returning = False
            else:                          # both halves done
                ret = ws[3, top] + ret
                top -= 1
            continue
        m = np.int64(ws[1, top])
        if m <= 128:
            ret = _block_sum(a, np.int64(ws[0, top]), m)
            top -= 1
            returning = True
            continue
        h = m // 2
        h -= h % 8
        ws[2, top] = 0.0
        top += 1
        ws[0, top], ws[1, top], ws[2, top] = ws[0, top - 1], h, 0.0


@njit
def pairwise_sum(a, lo, n):
    """numpy's pairwise sum of ``a[lo:lo + n]`` (contiguous float64, ``n >= 0``): the
    same additions in the same order, so the same bits.  (``-0.0`` for ``n = 0``.)"""
    if n <= 128:
        return _block_sum(a, lo, n)
    if n > _UNROLLED:
        return _stack_sum(a, lo, n)
    h = n // 2
    h -= h % 8
    return _pw_half(a, lo, h) + _pw_half(a, lo + h, n - h)


@njit
def _pw_half(a, lo, n):
    if n <= 128:
        return _block_sum(a, lo, n)
    h = n // 2
    h -= h % 8
    return _pw_quarter(a, lo, h) + _pw_quarter(a, lo + h, n - h)


@njit
def _pw_quarter(a, lo, n):
    if n <= 128:
        return _block_sum(a, lo, n)
    h = n // 2
    h -= h % 8
    return _pw_eighth(a, lo, h) + _pw_eighth(a, lo + h, n - h)


@njit
def _pw_eighth(a, lo, n):
    if n <= 128:
        return _block_sum(a, lo, n)
    h = n // 2
    h -= h % 8
    return _stack_sum(a, lo, h) + _stack_sum(a, lo + h, n - h)   # (<= 128 each below _UNROLLED)


@njit
def add_reduce(a, lo, n):
    """``np.add.reduce(a[lo:lo + n])`` (``np.sum``) of contiguous float64: the identity
    ``0.0`` plus the pairwise sum, bit for bit (``0.0`` for ``n = 0``)."""
    return 0.0 + pairwise_sum(a, np.int64(lo), n)      # (lo not a literal: one specialisation)


@njit
def add_reduceat(a, lo, n):
    """``np.add.reduceat`` of the one run ``a[lo:lo + n]`` (``n >= 1``): its first value
    plus the pairwise sum of the others, bit for bit."""
    if n == 1:
        return a[lo]
    return a[lo] + pairwise_sum(a, np.int64(lo) + 1, n - 1)


@njit
def stable_argsort(key):
    """``np.argsort(key, kind="stable")`` of a NaN-free 1-D float64 or int64 array: a
    bottom-up merge sort, equal keys in index order."""
    n = key.shape[0]
    a = np.arange(n)
    b = np.empty(n, np.int64)
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid = min(lo + width, n)
            hi = min(lo + 2 * width, n)
            i, j, q = lo, mid, lo
            while i < mid and j < hi:
                if key[a[j]] < key[a[i]]:
                    b[q] = a[j]
                    j += 1
                else:
                    b[q] = a[i]
                    i += 1
                q += 1
            while i < mid:
                b[q] = a[i]
                i += 1
                q += 1
            while j < hi:
                b[q] = a[j]
                j += 1
                q += 1
        a, b = b, a
        width *= 2
    return a


@njit
def top_per_bin(b, v, nb):
    """The index of the largest ``v`` in each bin ``0 <= b < nb`` (the first on a tie),
    bins ascending: the first of each bin in ``np.lexsort((-v, b))`` order
    (``tests/_reference.py``'s ``_top_per_bin``).

    By a table of the ``nb`` bins, or, where the bins outnumber the points
    (``nb > 4 m + 64``: a face of duplicated points has bins of 1e-9 m), by a stable
    sort of the points by bin -- memory and time of the points, the same indices.
    """
    m = b.shape[0]
    if nb > 4 * m + 64:
        order = stable_argsort(b)
        top = np.empty(m, np.int64)
        nt = 0
        for r in range(m):                       # each run of a bin, in index order
            j = order[r]
            if r == 0 or b[j] != b[order[r - 1]]:
                top[nt] = j
                nt += 1
            elif v[j] > v[top[nt - 1]]:
                top[nt - 1] = j
        return top[:nt].copy()
    best = np.full(nb, -1, np.int64)
    for i in range(m):
        k = b[i]
        if best[k] < 0 or v[i] > v[best[k]]:
            best[k] = i
    cnt = 0
    for k in range(nb):
        if best[k] >= 0:
            best[cnt] = best[k]
            cnt += 1
    return best[:cnt].copy()
