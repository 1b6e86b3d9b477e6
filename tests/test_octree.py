"""perception.octree: Morton codes and the cell octree."""
import numpy as np

from perception.octree import CellOctree, _spread3, morton_codes


def test_morton_codes_by_table_are_the_bit_spread():
    rng = np.random.default_rng(3)
    for hi in (1, 2, 255, 4095, 4096, 1 << 21):          # the table below 2^12, the spread above
        c = rng.integers(0, hi, (3000, 3))
        ref = _spread3(c[:, 0]) | (_spread3(c[:, 1]) << 1) | (_spread3(c[:, 2]) << 2)
        assert np.array_equal(morton_codes(c), ref)
    assert morton_codes(np.zeros((0, 3), dtype=np.int64)).shape == (0,)
    # the interleaving itself: x in bit 0, y in bit 1, z in bit 2 of each triple
    assert morton_codes(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 0, 0]])).tolist() == [1, 2, 4, 9]


def test_octree_with_given_bounds_is_the_octree():
    pts = np.random.default_rng(4).uniform(-1, 2, (5000, 3))
    a = CellOctree(pts, 6)
    b = CellOctree(pts, 6, bounds=(pts.min(axis=0), pts.max(axis=0)))
    assert np.array_equal(a.order, b.order) and np.array_equal(a._codes, b._codes)
    assert np.array_equal(a.start, b.start) and np.array_equal(a.count, b.count)
