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
    b = CellOctree(pts, 6, _bounds=(pts.min(axis=0), pts.max(axis=0)))
    assert np.array_equal(a.order, b.order) and np.array_equal(a._codes, b._codes)
    assert np.array_equal(a.start, b.start) and np.array_equal(a.count, b.count)


def test_octree_bounds_are_private_and_checked():
    import pytest
    pts = np.random.default_rng(5).uniform(-1, 2, (500, 3))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    with pytest.raises(TypeError):
        CellOctree(pts, 4, (lo, hi))                       # keyword only
    with pytest.raises(TypeError):
        CellOctree(pts, 4, bounds=(lo, hi))                # no public bounds parameter
    for bad, msg in (((lo[:2], hi), "shapes"), ((lo, hi[None]), "shapes"), ((lo,), "two"),
                     ((np.where([True, False, False], np.nan, lo), hi), "finite"),
                     ((lo, np.where([False, True, False], np.inf, hi)), "finite"),
                     ((hi, lo), "lo <= hi")):
        with pytest.raises(ValueError, match=msg):
            CellOctree(pts, 4, _bounds=bad)
    flat = np.zeros((10, 3))                               # lo == hi is allowed (one cell)
    a, b = CellOctree(flat, 3), CellOctree(flat, 3, _bounds=(np.zeros(3), np.zeros(3)))
    assert np.array_equal(a.order, b.order) and np.array_equal(a._codes, b._codes)


def test_floor_cells_column_by_column_are_the_broadcast_floor():
    # the cells of a column at a time are np.floor((p - origin) / cell).astype(int64) of the
    # rows of three, value and type, for float16/32/64 and int points, any origin or layout
    from perception.octree import _floor_cells
    rng = np.random.default_rng(47)
    origins = [lambda: rng.normal(size=3), lambda: list(rng.normal(size=3)),
               lambda: rng.normal(size=3).astype(np.float32), lambda: np.float64(-0.25),
               lambda: rng.integers(-3, 3, size=3), lambda: rng.normal(size=3).astype(np.float16)]
    cells = [0.01, np.float64(0.3), np.float32(0.05), 2, np.float16(0.1)]
    for t in range(240):
        n = int(rng.choice([0, 1, 7, 3000]))
        dt = [np.float64, np.float32, np.float16, np.int64][t % 4]
        p = (rng.normal(size=(n, 3)) * 5.0).astype(dt)
        if t % 3 == 0:
            p = np.asfortranarray(p)
        # the types of points, origin and cell drawn independently
        origin = origins[(t // 4) % len(origins)]()
        cell = cells[(t // 24) % len(cells)]
        ref = np.floor((p - origin) / cell).astype(np.int64)
        got = _floor_cells(p, origin, cell)
        assert got.dtype == np.int64 and np.array_equal(got, ref)
