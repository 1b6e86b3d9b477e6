"""numeric_kernels: numpy's summation and sorting orders, bit for bit (signed zeros too)."""
from __future__ import annotations

import numpy as np

from perception import numeric_kernels as K


def _bits(x) -> int:
    return int(np.float64(x).view(np.int64))


def test_sums_around_the_unrolled_halvings_are_numpys():
    """Lengths on both sides of the four written-out halvings (1928) and of the stack's
    first levels; runs inside a longer array (lo > 0)."""
    rng = np.random.default_rng(11)
    for n in (129, 1800, 1927, 1928, 1929, 1930, 1936, 3857, 3858, 7715, 100003):
        a = rng.standard_normal(n + 5) * 10.0 ** rng.uniform(-6, 6, n + 5)
        assert _bits(K.add_reduce(a, 0, n)) == _bits(np.add.reduce(a[:n])), n
        assert _bits(K.add_reduce(a, 5, n)) == _bits(np.add.reduce(a[5:])), n
        assert _bits(K.add_reduceat(a, 3, n)) == _bits(np.add.reduceat(a[3:3 + n], [0])[0]), n


def test_signed_zeros_are_numpys():
    """np.add.reduce starts from +0.0 (a sum of -0.0s is +0.0, as is an empty sum);
    np.add.reduceat from the first value (a run of -0.0s sums to -0.0): the pairwise
    sum below them starts from -0.0."""
    for n in range(0, 300):
        z = np.full(n, -0.0)
        assert _bits(K.add_reduce(z, 0, n)) == _bits(np.add.reduce(z)), n
        if n:
            assert _bits(K.add_reduceat(z, 0, n)) == _bits(np.add.reduceat(z, [0])[0]), n
            mixed = z.copy()
            mixed[n // 2] = 0.0
            assert _bits(K.add_reduce(mixed, 0, n)) == _bits(np.add.reduce(mixed)), n
            assert _bits(K.add_reduceat(mixed, 0, n)) == _bits(np.add.reduceat(mixed, [0])[0]), n


def test_stable_argsort_of_ties_and_signed_zeros():
    """Equal keys (-0.0 == 0.0 among them) keep their index order, as np.argsort's
    stable sort does, for float64 and int64 keys."""
    rng = np.random.default_rng(12)
    for n in (0, 1, 2, 3, 8, 9, 64, 65, 1000):
        f = rng.choice(np.array([-1.5, -0.0, 0.0, 2.0]), n)
        assert np.array_equal(K.stable_argsort(f), np.argsort(f, kind="stable")), n
        i = rng.integers(-3, 3, n).astype(np.int64)
        assert np.array_equal(K.stable_argsort(i), np.argsort(i, kind="stable")), n


def test_top_per_bin_is_the_first_of_each_bin_of_the_lexsort():
    """Ties in value (the lowest index wins), empty bins (skipped), one point, none."""
    rng = np.random.default_rng(13)
    for n in (0, 1, 2, 5, 40, 500):
        nb = int(rng.integers(1, 30))
        b = rng.integers(0, nb, n).astype(np.int64)
        v = np.round(rng.normal(size=n), 1)
        order = np.lexsort((-v, b))
        first = np.r_[True, b[order][1:] != b[order][:-1]] if n else np.zeros(0, bool)
        assert np.array_equal(K.top_per_bin(b, v, nb), order[first]), n
