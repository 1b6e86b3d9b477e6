"""Focal interest operator: straight edges give a line (ℝ), arcs do not."""
import numpy as np
import pytest

from perception.errors import ParameterError
from perception.features import Plane
from perception.fep import outline_face
from perception.fio import face_translations, focal_interest, translational_symmetry


def _edge(n=300, length=0.2, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    x = np.linspace(0, length, n)
    pts = np.c_[x, np.zeros(n)]
    return pts + rng.normal(0, noise, pts.shape) if noise else pts


def test_straight_edge_is_a_line():
    tr = focal_interest(_edge(noise=0.0005), [0.1, 0.0], step_m=0.005, tol_m=0.0015)
    assert tr.is_line
    assert tr.residual_m < 0.001
    assert abs(tr.direction[0]) == pytest.approx(1.0, abs=1e-3)
    assert tr.length_m > 0.15
    assert tr.path_m.shape[1] == 3 and len(tr.path_m) > 20


def test_arc_is_not_a_line():
    th = np.linspace(0, np.pi / 2, 400)
    arc = np.c_[0.05 * np.cos(th), 0.05 * np.sin(th)]
    tr = focal_interest(arc, arc[200], step_m=0.003, tol_m=0.001)
    assert not tr.is_line
    assert tr.residual_m > 0.003
    # it followed the arc to both ends
    assert np.linalg.norm(tr.path_m[0, :2] - arc[-1]) < 0.01 or \
        np.linalg.norm(tr.path_m[0, :2] - arc[0]) < 0.01


def test_walk_stops_at_a_corner():
    a = _edge(200, 0.1)
    b = np.c_[np.full(200, 0.1), np.linspace(0, 0.1, 200)]
    pts = np.vstack([a, b])
    tr = focal_interest(pts, [0.05, 0.0], step_m=0.004, tol_m=0.001)
    assert tr.is_line
    assert abs(tr.direction[0]) > 0.999
    assert tr.path_m[:, 0].max() < 0.1 + 0.004


def test_measure_prefers_the_edge_direction():
    from scipy.spatial import cKDTree
    pts = _edge()
    tree = cKDTree(pts)
    dirs = np.array([[1.0, 0], [0, 1.0], [np.sqrt(0.5), np.sqrt(0.5)]])
    t = translational_symmetry(tree, pts, [0.1, 0], dirs, 0.005, 0.015, 0.001)
    assert t[0] == pytest.approx(1.0) and t[1] == 0.0 and t[2] < 0.2


def test_frame_maps_to_camera():
    origin = np.array([0.1, 0.2, 1.0])
    axes = np.array([[0, 1.0, 0], [0, 0, -1.0]])
    tr = focal_interest(_edge(), [0.1, 0], step_m=0.005, tol_m=0.001, frame=(origin, axes))
    assert np.allclose(np.abs(tr.direction), [0, 1, 0], atol=1e-6)
    assert np.allclose(tr.path_m[:, 2], 1.0) and np.allclose(tr.path_m[:, 0], 0.1)


def _grid_face(corners, spacing=0.002, z=1.0, noise=0.0, seed=0):
    """Points of a frontal planar polygon face sampled on a grid (a camera's pixels)."""
    rng = np.random.default_rng(seed)
    lo, hi = corners.min(0), corners.max(0)
    g = np.mgrid[lo[0]:hi[0]:spacing, lo[1]:hi[1]:spacing].reshape(2, -1).T
    e = np.roll(corners, -1, 0) - corners
    n = np.stack([e[:, 1], -e[:, 0]], 1)
    g = g[(g @ n.T - np.einsum("ij,ij->i", n, corners)).max(1) <= 0]
    g = g + rng.normal(0, noise, g.shape)
    pts = np.c_[g[:, 0], -g[:, 1], np.full(len(g), z)]
    return pts, Plane(np.array([0, 0, -1.0]), z, pts.mean(0), len(pts), 0.0)


@pytest.mark.parametrize("noise", [0.0, 0.001])
def test_each_side_of_a_square_gives_one_line(noise):
    sq = np.array([[0, 0], [0.12, 0], [0.12, 0.12], [0, 0.12]], float)
    pts, plane = _grid_face(sq, noise=noise, seed=1)
    o = outline_face(pts, plane)
    trs = face_translations(pts, plane, o)
    assert len(trs) == 4 and all(t.is_line for t in trs)
    dirs = np.array([t.direction for t in trs])
    # two pairs of parallel directions, the pairs perpendicular (camera x and y here)
    assert np.allclose(np.abs(dirs[:, 2]), 0, atol=0.02)
    assert abs(dirs[0] @ dirs[2]) > 0.99 and abs(dirs[1] @ dirs[3]) > 0.99
    assert abs(dirs[0] @ dirs[1]) < 0.05
    assert all(t.length_m > 0.05 for t in trs)


def test_disc_gives_no_line():
    ang = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    disc = np.c_[0.06 * np.cos(ang), 0.06 * np.sin(ang)]
    pts, plane = _grid_face(disc, noise=0.0005)
    o = outline_face(pts, plane)
    assert len(o.corners_2d) == 0
    trs = face_translations(pts, plane, o)
    assert len(trs) >= 1 and not any(t.is_line for t in trs)


def test_bad_parameters():
    pts = _edge()
    with pytest.raises(ParameterError):
        focal_interest(pts, [0.1, 0], step_m=-1)
    with pytest.raises(ParameterError):
        focal_interest(pts, [0.1], step_m=0.01)
    with pytest.raises(ParameterError):
        focal_interest(pts[:, :1], [0.1, 0], step_m=0.01)
    with pytest.raises(ParameterError):
        focal_interest(pts, [0.1, 0], step_m=0.01, threshold=0)


@pytest.mark.parametrize("seed", [0, 1])
def test_rhombus_sides_are_lines_despite_obtuse_corners(seed):
    rh = np.array([[0, -0.07], [0.11, 0], [0, 0.07], [-0.11, 0]], float)
    pts, plane = _grid_face(rh, noise=0.0008, seed=seed)
    o = outline_face(pts, plane)
    assert len(o.corners_2d) == 4
    trs = face_translations(pts, plane, o)
    assert len(trs) == 4 and all(t.is_line for t in trs)
    # each line runs along its side
    c = o.corners_m
    for i, t in enumerate(trs):
        side = c[(i + 1) % 4] - c[i]
        assert abs(t.direction @ side) / np.linalg.norm(side) > 0.99


def test_all_direction_scan_equals_shifted_point_test():
    """The seed's arc-covering scan of all directions gives the same measure as shifting
    every patch point and querying the k-d tree (random noisy boundaries: edges, corners, arcs,
    dense and sparse relative to the step)."""
    from scipy.spatial import cKDTree
    from perception.fio import _symmetry_all_directions, _unit
    rng = np.random.default_rng(3)
    for trial in range(12):
        n = int(rng.integers(40, 600))
        t = rng.uniform(0, 1, n)
        sq = np.where(t[:, None] < 0.5, np.c_[t * 0.4, np.zeros(n)], np.c_[np.full(n, 0.2), (t - 0.5) * 0.4])
        arc = 0.1 * np.c_[np.cos(6 * t), np.sin(6 * t)]
        pts = (sq if trial % 2 else arc) + rng.normal(0, 0.001 * (trial % 3), (n, 2))
        step = float(rng.uniform(0.003, 0.03))
        tol = step * float(rng.uniform(0.2, 0.6))
        tree = cKDTree(pts)
        nd = int(rng.choice([8, 36, 72]))
        dirs = _unit(np.arange(nd) * (2 * np.pi / nd))
        for p in pts[:: max(1, n // 15)]:
            a = translational_symmetry(tree, pts, p, dirs, step, 1.5 * step, tol)
            b = _symmetry_all_directions(tree, pts, p, nd, step, 1.5 * step, tol)
            np.testing.assert_allclose(b, a, atol=1e-12)


def test_direction_grid_holds_every_heading():
    from perception.fio import _direction_grid
    assert _direction_grid(72, 10.0) == 72
    assert _direction_grid(72, 7.0) % 72 == 0 and (_direction_grid(72, 7.0) * 3.5 / 360) % 1 == 0
    assert _direction_grid(8, 0.0) == 8
    assert _direction_grid(9, 10.0) % 2 == 0


def test_match_grid_is_the_shifted_point_test_up_to_its_cells():
    """The raster match table (_match_grid) decides every entry whose shifted point lies
    more than the cells' blur (c sqrt 2, c = tol / _GRID_SUB) inside or outside the
    tolerance as the exact test does, and agrees on nearly all entries, also on a raster
    beyond _GRID_MAX_CELLS."""
    from scipy.spatial import cKDTree
    from perception import fio
    from perception.fio import _match_grid, _unit
    rng = np.random.default_rng(21)
    for trial in range(8):
        n = int(rng.integers(60, 600))
        t = rng.uniform(0, 1, n)
        sq = np.where(t[:, None] < 0.5, np.c_[t * 0.4, np.zeros(n)],
                      np.c_[np.full(n, 0.2), (t - 0.5) * 0.4])
        arc = 0.1 * np.c_[np.cos(6 * t), np.sin(6 * t)]
        pts = (sq if trial % 2 else arc) + rng.normal(0, 0.001 * (trial % 3), (n, 2))
        step = float(rng.uniform(0.004, 0.03))
        tol = step * float(rng.uniform(0.2, 0.6))
        rows = np.sort(rng.choice(n, size=n // 2, replace=False))
        n_grid = int(rng.choice([36, 72, 144]))
        table = _match_grid(pts, rows, n_grid, step, tol)
        dirs = _unit(np.arange(n_grid) * (2 * np.pi / n_grid))
        shifted = pts[rows][:, None, :] + step * dirs[None, :, :]
        dist = cKDTree(pts).query(shifted.reshape(-1, 2))[0].reshape(len(rows), n_grid)
        blur = np.sqrt(2.0) * tol / fio._GRID_SUB
        assert table.shape == (len(rows), n_grid)
        assert table[dist <= tol - blur].all()
        assert not table[dist > tol + blur].any()
        assert (table != (dist <= tol)).mean() < 0.03
    # a raster far beyond _GRID_MAX_CELLS (6.4e9 cells) is read tile by tile: the same test
    huge = np.array([[0.0, 0.0], [10.0, 10.0], [10.0, 10.01], [0.0095, 0.0]])
    table = _match_grid(huge, np.arange(4), 72, 0.01, 0.001)
    dirs = _unit(np.arange(72) * (2 * np.pi / 72))
    dist = cKDTree(huge).query((huge[:, None, :] + 0.01 * dirs[None]).reshape(-1, 2))[0]
    dist = dist.reshape(4, 72)
    blur = np.sqrt(2.0) * 0.001 / fio._GRID_SUB
    assert table[dist <= 0.001 - blur].all() and table[dist <= 0.001 - blur].sum() >= 4
    assert not table[dist > 0.001 + blur].any()


def test_match_grid_tiles_equal_the_dense_raster():
    """A raster beyond max_cells is marked and read tile by tile (_match_tiles): on faces
    small enough for the dense raster the tiles give the same table, bit for bit, for
    tiles of every size -- smaller than a stamped disc, strips, a few large ones."""
    from perception.fio import _match_grid
    rng = np.random.default_rng(33)
    for trial in range(6):
        n = int(rng.integers(80, 700))
        t = rng.uniform(0, 1, n)
        sq = np.where(t[:, None] < 0.5, np.c_[t * 0.5, np.zeros(n)],
                      np.c_[np.full(n, 0.25), (t - 0.5) * 0.3])
        arc = 0.12 * np.c_[np.cos(6 * t), np.sin(6 * t)]
        pts = (sq if trial % 2 else arc) + rng.normal(0, 0.0008 * (trial % 3), (n, 2))
        step = float(rng.uniform(0.005, 0.03))
        tol = step * float(rng.uniform(0.2, 0.5))
        rows = np.sort(rng.choice(n, size=n // 2, replace=False))
        n_grid = int(rng.choice([36, 72, 144]))
        dense = _match_grid(pts, rows, n_grid, step, tol)
        assert dense.any() and not dense.all()
        for cap in (37, 300, 5000, 60000, dense.size // 3):
            np.testing.assert_array_equal(_match_grid(pts, rows, n_grid, step, tol, cap), dense)


def test_faces_translations_equal_the_faces_one_by_one():
    """faces_translations runs the walks of several faces in lockstep: each face's
    translations are face_translations' of it alone, bit for bit; errors="empty" gives
    a face whose boundary cannot be found no translations, errors="raise" raises."""
    from perception.errors import WreathError
    from perception.fio import faces_translations
    sq = np.array([[0, 0], [0.12, 0], [0.12, 0.12], [0, 0.12]], float)
    rh = np.array([[0, 0], [0.1, 0], [0.16, 0.08], [0.06, 0.08]], float)
    tri = np.array([[0, 0], [0.2, 0], [0.05, 0.1]], float)
    items = []
    for k, (poly, noise) in enumerate([(sq, 0.0), (rh, 0.001), (tri, 0.0005)]):
        pts, plane = _grid_face(poly, spacing=0.002 + 0.0005 * k, noise=noise, seed=k)
        items.append((pts, plane, outline_face(pts, plane), None))
    alone = [face_translations(p, pl, o) for p, pl, o, _ in items]
    together = faces_translations(items)
    assert [len(t) for t in together] == [4, 4, 3]
    for a, b in zip(alone, together):
        assert len(a) == len(b)
        for ta, tb in zip(a, b):
            np.testing.assert_array_equal(ta.path_m, tb.path_m)
            np.testing.assert_array_equal(ta.direction, tb.direction)
            assert (ta.length_m, ta.residual_m, ta.is_line) == \
                (tb.length_m, tb.residual_m, tb.is_line)
    # a face without boundary points has none; a WreathError of one face is raised or
    # gives that face none
    empty = (np.full((5, 3), np.nan), items[0][1], items[0][2], None)
    assert faces_translations([empty])[0] == ()
    from perception import fio
    real = fio.boundary_points

    def failing(points_m, *a, **k):
        if len(points_m) == 7:
            raise ParameterError("a face the FIO cannot take")
        return real(points_m, *a, **k)

    bad = (items[0][0][:7], items[0][1], items[0][2], None)
    import unittest.mock as um
    with um.patch.object(fio, "boundary_points", failing):
        with pytest.raises(WreathError):
            faces_translations([items[0], bad])
        out = faces_translations([items[0], bad, items[1]], errors="empty")
    assert out[1] == () and len(out[0]) == 4 and len(out[2]) == 4
    np.testing.assert_array_equal(out[2][0].path_m, together[1][0].path_m)
    with pytest.raises(ParameterError):
        faces_translations(items, errors="ignore")
    # an outline left out is outline_face's, as for face_translations
    no_outline = faces_translations([(p, pl, None, d) for p, pl, _o, d in items])
    for a, b in zip(together, no_outline):
        assert [t.path_m.tolist() for t in a] == [t.path_m.tolist() for t in b]


def test_walks_round_a_closed_boundary_meet_half_way():
    """The two walks from a seed on a circle go round it the two ways and stop where
    they meet: together they cover it once (about circumference / step positions),
    not twice, and the path is no line."""
    th = np.linspace(0, 2 * np.pi, 1200, endpoint=False)
    circle = 0.08 * np.c_[np.cos(th), np.sin(th)]
    step = 0.01
    tr = focal_interest(circle, circle[0], step_m=step, tol_m=0.004, radius_m=1.5 * step,
                        threshold=0.7)
    n_round = 2 * np.pi * 0.08 / step
    assert not tr.is_line
    assert 0.8 * n_round <= len(tr.path_m) <= 1.2 * n_round
    # every position is visited once: no two closer than half a step
    from scipy.spatial import cKDTree
    d, _ = cKDTree(tr.path_m[:, :2]).query(tr.path_m[:, :2], k=2)
    assert d[:, 1].min() > 0.3 * step


def test_match_grid_dilation_equals_the_stamped_discs(monkeypatch):
    """_match_grid marks a raster smaller than its stamps by a dilation of the occupied
    cells (cv2.dilate with the disc): the same table, bit for bit, as stamping the disc
    around every occupied cell; dense boundaries (dilation) and sparse ones (stamps)."""
    import cv2
    from perception import fio
    from perception.fio import _disc_offsets, _grid_units, _match_grid
    rng = np.random.default_rng(34)
    used = []
    real = cv2.dilate
    monkeypatch.setattr(fio.cv2, "dilate", lambda *a, **k: used.append(1) or real(*a, **k))

    def stamped(pts, rows, n_grid, step_m, tol_m):
        sub = fio._GRID_SUB
        c = tol_m / sub
        m = int(np.ceil(step_m / c)) + sub + 2
        lo = np.array([pts[:, 0].min(), pts[:, 1].min()]) - m * c
        g = np.floor((pts - lo) * (1.0 / c)).astype(np.int64)
        ny = int(g[:, 1].max()) + m + 1
        nx = int(g[:, 0].max()) + m + 1
        ug = _grid_units(n_grid) * (step_m / c)
        pr = (pts[rows] - lo) * (1.0 / c)
        ix = np.floor(pr[:, 0:1] + ug[None, :, 0]).astype(np.int64)
        iy = np.floor(pr[:, 1:2] + ug[None, :, 1]).astype(np.int64)
        key = np.unique(g[:, 0] * ny + g[:, 1])
        occ = np.zeros(nx * ny, dtype=bool)
        occ[(key[:, None] + _disc_offsets(sub, ny)[None, :]).ravel()] = True
        return occ[ix * ny + iy]

    branches = []
    for trial in range(12):
        n = int(rng.integers(20, 1500))
        t = rng.uniform(0, 1, n)
        size = 0.02 if trial % 2 else 0.4            # dense (small raster) or spread out
        pts = size * np.c_[np.cos(6 * t), np.sin(6 * t)] + rng.normal(0, 0.0005, (n, 2))
        step = float(rng.uniform(0.004, 0.02))
        tol = step * float(rng.uniform(0.2, 0.5))
        rows = np.sort(rng.choice(n, size=max(1, n // 2), replace=False))
        n_grid = int(rng.choice([36, 72]))
        used.clear()
        got = _match_grid(pts, rows, n_grid, step, tol)
        branches.append(bool(used))
        np.testing.assert_array_equal(got, stamped(pts, rows, n_grid, step, tol))
    assert any(branches) and not all(branches)
