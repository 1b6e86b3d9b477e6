"""Focal interest operator: straight edges give a line (ℝ), arcs do not."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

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
    # a raster far beyond _GRID_MAX_CELLS (6.4e9 cells) is not built, each entry searches
    # the occupied cells: the same test
    huge = np.array([[0.0, 0.0], [10.0, 10.0], [10.0, 10.01], [0.0095, 0.0]])
    table = _match_grid(huge, np.arange(4), 72, 0.01, 0.001)
    dirs = _unit(np.arange(72) * (2 * np.pi / 72))
    dist = cKDTree(huge).query((huge[:, None, :] + 0.01 * dirs[None]).reshape(-1, 2))[0]
    dist = dist.reshape(4, 72)
    blur = np.sqrt(2.0) * 0.001 / fio._GRID_SUB
    assert table[dist <= 0.001 - blur].all() and table[dist <= 0.001 - blur].sum() >= 4
    assert not table[dist > 0.001 + blur].any()


def test_match_grid_beyond_its_cap_equals_the_dense_raster():
    """A raster beyond max_cells is not built, each entry searches the occupied cells
    within the disc around its cell: on faces small enough for the dense raster the
    search gives the same table, bit for bit, for every cap."""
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


def _boundary(rng, kind, n, noise):
    """Boundary points of a random kind: an L (two sides), an arc, a rectangle's pixel
    lattice, a circle; with Gaussian noise (metres)."""
    t = rng.uniform(0, 1, n)
    if kind == 0:
        pts = np.where(t[:, None] < 0.5, np.c_[t * 0.4, np.zeros(n)],
                       np.c_[np.full(n, 0.2), (t - 0.5) * 0.4])
    elif kind == 1:
        pts = 0.1 * np.c_[np.cos(6 * t), np.sin(6 * t)]
    elif kind == 2:
        g = np.mgrid[0:0.2:0.002, 0:0.1:0.002].reshape(2, -1).T
        pts = g[(g[:, 0] < 0.004) | (g[:, 1] < 0.004) | (g[:, 0] > 0.195) | (g[:, 1] > 0.095)]
    else:
        pts = 0.08 * np.c_[np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)]
    return pts + rng.normal(0, noise, pts.shape) if noise else pts


def test_match_grid_equals_the_numpy_raster():
    """The kernel's match table (stamped disc rows, or beyond max_cells a search of the
    occupied cells) is the numpy raster's (stamps, a dilation, tiles beyond its cap),
    bit for bit: dense and sparse boundaries, a few points, duplicates, one point."""
    from _reference import _fio_match_grid
    from perception.fio import _match_grid
    rng = np.random.default_rng(34)
    cases = []
    for trial in range(16):
        n = int(rng.integers(20, 1500))
        t = rng.uniform(0, 1, n)
        size = 0.02 if trial % 2 else 0.4            # dense (small raster) or spread out
        pts = size * np.c_[np.cos(6 * t), np.sin(6 * t)] + rng.normal(0, 0.0005, (n, 2))
        cases.append(pts)
    cases += [np.array([[0.0, 0.0], [0.01, 0.0], [0.02, 0.001]]),
              np.repeat(np.array([[0.1, 0.2], [0.1, 0.21]]), 5, axis=0),
              np.array([[0.3, -0.2]]), np.c_[np.linspace(0, 0.1, 30), np.zeros(30)]]
    for pts in cases:
        n = len(pts)
        step = float(rng.uniform(0.004, 0.02))
        tol = step * float(rng.uniform(0.2, 0.5))
        rows = np.sort(rng.choice(n, size=max(1, n // 2), replace=False))
        n_grid = int(rng.choice([36, 72]))
        want = _fio_match_grid(pts, rows, n_grid, step, tol)
        np.testing.assert_array_equal(_match_grid(pts, rows, n_grid, step, tol), want)
        np.testing.assert_array_equal(_match_grid(pts, rows, n_grid, step, tol, 50), want)


def test_walks_equal_the_numpy_walks():
    """The kernel's walks (grid lookups for the k-d tree queries, the snapped mean in
    numpy's order of summation) give the numpy implementation's paths bit for bit:
    random boundaries (sides and corners, arcs, pixel lattices, circles; with and
    without noise and stop points), steps and tolerances."""
    from _reference import _fio_run_seeds_many
    from perception.fio import _run_seeds_many
    rng = np.random.default_rng(5)
    kw = dict(threshold=0.7, n_directions=72, max_turn_deg=10.0, max_steps=400)
    walked = 0
    for trial in range(48):
        pts = _boundary(rng, trial % 4, int(rng.integers(3, 800)), 0.0007 * (trial % 3))
        step = float(rng.uniform(0.004, 0.02))
        tol = step * float(rng.uniform(0.2, 0.5))
        seeds = pts[rng.choice(len(pts), size=int(rng.integers(1, 5)))] \
            + rng.normal(0, 0.002, (1, 2))
        stops = pts[rng.choice(len(pts), size=2)] if trial % 2 else None
        f = dict(pts=pts, seeds=seeds, step_m=step, radius_m=1.5 * step, tol_m=tol,
                 stop_points=stops, stop_radius_m=1.5 * step)
        want = _fio_run_seeds_many([f], **kw)[0]
        got = _run_seeds_many([f], **kw)[0]
        assert len(got) == len(want)
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)
        walked += sum(len(p) > 1 for p in want)
    assert walked > 40


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 12), st.sampled_from([0.0, 1e-4, 1e-3]),
       st.booleans(), st.sampled_from([(72, 10.0), (36, 10.0), (72, 7.0), (7, 7.3)]))
def test_walks_equal_the_numpy_walks_on_degenerate_boundaries(seed, n, noise, lattice, grid):
    """Bit for bit as the numpy walks on few points, duplicates, collinear points, all
    points identical, points on a lattice (ties of distances), also where the seeds'
    directions are off the walks' grid (7 directions, turns of 7.3 deg: the exact scan)."""
    from _reference import _fio_run_seeds_many
    from perception.fio import _run_seeds_many
    rng = np.random.default_rng(seed)
    if lattice:
        pts = 0.002 * rng.integers(0, 6, (n, 2)).astype(float)
    else:
        pts = np.c_[np.linspace(0, 0.01 * n, n), np.zeros(n)]
        if rng.uniform() < 0.3:
            pts[:] = pts[0]
    pts = np.vstack([pts, pts[: n // 3]]) + rng.normal(0, noise, (n + n // 3, 2))
    step = float(rng.uniform(0.003, 0.02))
    f = dict(pts=pts, seeds=pts[rng.choice(len(pts), size=2)], step_m=step, radius_m=1.5 * step,
             tol_m=step / 3, stop_points=None, stop_radius_m=1.5 * step)
    kw = dict(threshold=float(rng.choice([0.3, 0.7])), n_directions=grid[0],
              max_turn_deg=grid[1], max_steps=int(rng.choice([3, 400])))
    want = _fio_run_seeds_many([f], **kw)[0]
    got = _run_seeds_many([f], **kw)[0]
    assert len(got) == len(want)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 400), st.floats(1e-4, 0.05),
       st.booleans())
def test_grid_queries_are_the_k_d_tree_queries(seed, n, r, lattice):
    """The kernels' neighbourhood queries answer as cKDTree's: the points within r (as a
    set; query_ball_point), the nearest within r (query with distance_upper_bound; the
    lowest index among equals), the nearest (query); lattices give ties."""
    from scipy.spatial import cKDTree
    from perception import fio_kernels as K
    rng = np.random.default_rng(seed)
    if lattice:
        pts = 0.01 * rng.integers(0, 8, (n, 2)).astype(float)
        q = 0.005 * rng.integers(-2, 18, (20, 2)).astype(float)
    else:
        pts = rng.uniform(0, 0.1, (n, 2)) * rng.uniform(0.01, 1, 2)
        q = rng.uniform(-0.02, 0.12, (20, 2))
    tree = cKDTree(pts)
    grid = K._grid(pts, 0.75 * r)
    buf = np.empty(n, dtype=np.int64)
    for q0, q1 in q:
        c = K._ball(pts, grid, q0, q1, r, buf)
        assert sorted(buf[:c].tolist()) == sorted(tree.query_ball_point([q0, q1], r))
        d, i = tree.query([q0, q1], distance_upper_bound=r)
        j = K._nearest_within(pts, grid, q0, q1, r)
        if np.isfinite(d):
            dd = ((pts - [q0, q1]) ** 2).sum(axis=1)
            assert j == np.flatnonzero(dd == dd[i])[0]
        else:
            assert j == -1
    d, i = tree.query(q)
    j = K.nearest(pts, q)
    np.testing.assert_array_equal(((pts[j] - q) ** 2).sum(axis=1), ((pts[i] - q) ** 2).sum(axis=1))


def test_numpy_sum_and_stable_order():
    """add_reduceat (the walks' snap means) adds as np.add.reduceat does (the first value,
    then the others pairwise: blocks of 8, halves beyond 128), bit for bit; stable_argsort
    sorts int64 keys with equal keys in index order (np.argsort's mergesort)."""
    from perception.numeric_kernels import add_reduceat, stable_argsort
    rng = np.random.default_rng(9)
    for n in list(range(1, 140)) + [255, 256, 257, 1000, 4099]:
        v = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-3, 3, (n, 1))
        want = np.add.reduceat(v, np.array([0]), axis=0)[0]
        assert add_reduceat(np.ascontiguousarray(v[:, 0]), 0, n) == want[0]
        assert add_reduceat(np.ascontiguousarray(v[:, 1]), 0, n) == want[1]
    for n in (0, 1, 2, 7, 100, 1001):
        key = rng.integers(0, 5, n).astype(np.int64)
        np.testing.assert_array_equal(stable_argsort(key), np.argsort(key, kind="stable"))


def test_patch_points_are_the_first_point_of_each_square():
    """The kernel's patch points (_thinned: a table of the squares, or sorted squares when
    the table would be large) are the first point of each square of side tol / 2, as
    np.unique's first indices, ascending: dense and spread-out boundaries, duplicates,
    a single point."""
    from perception import fio_kernels as K
    rng = np.random.default_rng(12)
    cases = [_boundary(rng, k % 4, int(rng.integers(3, 900)), 0.0005 * (k % 3)) for k in range(12)]
    cases += [np.array([[0.0, 0.0], [50.0, 30.0], [0.001, 0.0]]),     # far apart: sorted
              np.repeat(np.array([[0.1, 0.2], [0.1, 0.2005]]), 4, axis=0), np.zeros((1, 2))]
    branches = set()
    for pts in cases:
        cell = 0.5 * float(rng.uniform(0.0005, 0.004))
        lo = pts.min(axis=0)
        key = np.floor((pts - lo) / cell).astype(np.int64)
        _, first = np.unique(key[:, 0] * (int(key[:, 1].max()) + 1) + key[:, 1], return_index=True)
        np.testing.assert_array_equal(K._thinned(np.ascontiguousarray(pts), cell), np.sort(first))
        cells = (int(key[:, 0].max()) + 1) * (int(key[:, 1].max()) + 1)
        branches.add(cells <= 64 * len(pts) + 4096)
    assert branches == {True, False}


def test_patch_points_of_a_huge_extent_are_the_first_point_of_each_square():
    """_thinned where the squares' count overflows int64 (points 2^33 squares apart, and
    random ones up to 2^40 squares apart in both directions): no table, the first point
    of each square as np.unique's first indices on the square pairs (no flat key)."""
    from perception import fio_kernels as K
    cell = 0.5e-3
    far = (2 ** 33 - 0.5) * cell
    pts = np.array([[0.0, 0.0], [far, far], [0.0, 0.0], [far, far + 0.1 * cell]])
    np.testing.assert_array_equal(K._thinned(pts, cell), [0, 1])
    rng = np.random.default_rng(5)
    for n in (2, 3, 50, 700):
        spread = 2.0 ** rng.integers(30, 41, 2) * cell
        pts = rng.integers(0, 4, (n, 2)) * rng.uniform(0, 1, (n, 2)).round(1) * spread
        pts = np.ascontiguousarray(pts[rng.integers(0, n, n)])      # duplicates
        key = np.floor((pts - pts.min(axis=0)) / cell).astype(np.int64)
        _, first = np.unique(key, axis=0, return_index=True)
        np.testing.assert_array_equal(K._thinned(pts, cell), np.sort(first))


def test_match_grid_of_a_huge_extent_is_the_shifted_point_test():
    """The match table on two points 2^35 cells apart (nx * ny and nx * wpr overflow
    int64): no raster is built (it wrapped to an empty one and stamped out of range);
    every shift (one cell, within the tolerance of 8 cells) matches its own point -- the
    exact test's answer (the numpy raster's flat keys wrap too: not feasible there)."""
    from perception.fio import _match_grid
    tol, step = 8.0, 1.0
    m = int(np.ceil(step / (tol / 8))) + 8 + 2
    x = float(2 ** 35 - 2 * m - 1) + 0.5
    pts = np.array([[0.0, 0.0], [x, x]])
    assert _match_grid(pts, np.array([0, 1]), 8, step, tol).all()
    assert not _match_grid(pts, np.array([0, 1]), 8, 20.0, tol).any()   # beyond it


def test_focal_interest_on_a_huge_extent_returns():
    """focal_interest on two points 4.3e6 m apart with a 1 mm tolerance (the squares'
    and the raster's counts overflow int64) returns a path."""
    tol = 1e-3
    far = (2 ** 33 - 0.5) * 0.5 * tol
    pts = np.array([[0.0, 0.0], [far, far]])
    t = focal_interest(pts, pts[0], step_m=1.0, tol_m=tol)
    assert np.isfinite(t.path_m).all() and len(t.path_m) >= 1


def test_walks_without_boundary_points_raise():
    """The kernel is given no empty boundary (it would read past its arrays)."""
    from perception.fio import _run_seeds_many
    f = dict(pts=np.zeros((0, 2)), seeds=np.zeros((1, 2)), step_m=0.01, radius_m=0.015,
             tol_m=0.003, stop_points=None, stop_radius_m=0.015)
    with pytest.raises(ParameterError):
        _run_seeds_many([f], threshold=0.7, n_directions=72, max_turn_deg=10.0, max_steps=400)


def test_translation_equals_its_numpy_form():
    """_translation (ufunc reductions) gives np.mean's, max's, min's and sqrt's values, bit
    for bit: random walks of 1 to 300 positions, straight ones, with and without a frame."""
    from _reference import _fio_translation
    from perception.fio import _translation
    rng = np.random.default_rng(17)
    for trial in range(400):
        n = int(rng.integers(1, 300))
        p = np.cumsum(rng.normal(0, 0.01, (n, 2)), axis=0) * 10 ** rng.uniform(-2, 1)
        if trial % 5 == 0:
            p = np.c_[np.linspace(0, 1, n), np.zeros(n)]
        frame = None if trial % 3 == 0 else \
            (rng.normal(size=3), np.linalg.qr(rng.normal(size=(3, 2)))[0].T)
        a, b = _fio_translation(p, 0.002, frame), _translation(p, 0.002, frame)
        for f in ("path_m", "direction", "point_m", "length_m", "residual_m", "is_line"):
            assert np.asarray(getattr(a, f)).tobytes() == np.asarray(getattr(b, f)).tobytes(), f
