"""The large-cloud path of perception.ransac: voxel grid, block sums, detections on voxels."""
import math
from dataclasses import replace

import numpy as np
import pytest

import perception.ransac as R
from perception.camera import cloud_from_depth
from perception.ransac import RansacParams, detect_shapes
from perception.synth import SynthObject, render_scene
import perception.points as points_mod
import perception.voxels as voxels_mod


def _angle_deg(a, b):
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


def _box_cloud():
    scan = render_scene([SynthObject("box", (0.3, 0.2, 0.1))], distance_m=1.0, azimuth_deg=30.0,
                        noise="kinect", seed=0)
    pts = cloud_from_depth(scan.depth_m, scan.intrinsics).reshape(-1, 3)
    fid = scan.face_ids.reshape(-1)
    ok = np.all(np.isfinite(pts), axis=1)
    truth = {scan.truth["support"]["face_id"]: np.array(scan.truth["support"]["normal"])}
    for o in scan.truth["objects"]:
        for f in o["faces"]:
            if f.get("normal") is not None:
                truth[f["id"]] = np.array(f["normal"])
    return pts[ok], fid[ok], truth


@pytest.fixture(scope="module")
def box_cloud():
    return _box_cloud()


@pytest.fixture
def voxel_counts(monkeypatch):
    """The number of voxels of every ``_voxel_grid_table`` call (``_voxel_grid``'s too), in call order."""
    sizes = []
    grid = voxels_mod._voxel_grid_table

    def recording(p, h, *a, **kw):
        g = grid(p, h, *a, **kw)
        sizes.append(len(g.grid.uniq))
        return g
    for caller in (R, voxels_mod):        # detect_shapes' and _voxel_grid's name for it
        monkeypatch.setattr(caller, "_voxel_grid_table", recording)
    return sizes


def test_voxel_grid_dense_table_and_sorted_keys_give_the_same_grid():
    rng = np.random.default_rng(21)
    for t in range(12):
        n = int(rng.integers(1, 5000))
        p = rng.uniform(-0.5, rng.uniform(0.01, 1.0), (n, 3)) + [0.0, 0.0, 1.0]
        if t % 3 == 0:                                  # duplicated points
            p = np.concatenate([p, p[: n // 2]])
        h = float(rng.uniform(0.002, 0.05))
        dense = voxels_mod._voxel_grid(p, h)
        srt = voxels_mod._voxel_grid(p, h, max_cells=0)          # every grid through the sort
        for a, b in zip(dense, srt):
            assert np.array_equal(a, b)
        lo, dims, uniq, inverse, counts = dense
        key = np.ravel_multi_index(tuple(((p - lo) / h).astype(np.int64).T), tuple(dims))
        u2, i2, c2 = np.unique(key, return_inverse=True, return_counts=True)
        assert np.array_equal(uniq, u2) and np.array_equal(inverse, i2.ravel()) and np.array_equal(counts, c2)
        assert inverse.dtype == np.int64


def test_block_matrix_is_the_27_neighbourhood_whatever_the_chunk_and_lookup():
    rng = np.random.default_rng(5)
    p = rng.uniform(0, 0.08, (2500, 3))
    lo, dims, uniq, inverse, counts = voxels_mod._voxel_grid(p, 0.01)
    mom = rng.normal(size=(len(uniq), 5))
    ref = voxels_mod._block_sums(uniq, dims, mom)
    for kw in ({"chunk": 7}, {"chunk": 1}, {"max_cells": 10}, {"max_cells": 10, "chunk": 13}):
        assert np.array_equal(voxels_mod._block_sums(uniq, dims, mom, **kw), ref)   # same sums, same order
    adj = voxels_mod._block_matrix(uniq, dims)
    dense = adj.toarray()
    cell = np.stack(np.unravel_index(uniq, dims), axis=1)
    near = np.abs(cell[:, None, :] - cell[None, :, :]).max(axis=2) <= 1
    assert np.array_equal(dense, near.astype(float))
    assert np.all(np.diff(adj.indptr) == 27)


def test_plane_only_large_cloud_finds_the_box_faces(box_cloud, voxel_counts):
    pts, fid, truth = box_cloud
    sizes = voxel_counts
    det = detect_shapes(pts, params=RansacParams(kinds=("plane",), seed=0, min_points=250))
    # plane-only detections keep max_points voxels, as any kinds do
    assert 0.6 * RansacParams().max_points <= sizes[-1] <= RansacParams().max_points
    assert len(det.shapes) == 4
    mains = set()
    for i, s in enumerate(det.shapes):
        assert np.all(np.diff(s.indices) > 0)
        assert np.array_equal(np.flatnonzero(det.labels == i), s.indices)
        ids, cnt = np.unique(fid[s.indices], return_counts=True)
        main = int(ids[np.argmax(cnt)])
        mains.add(main)
        assert cnt.max() >= 0.9 * s.n_points                      # one face each
        assert cnt.max() >= 0.85 * np.sum(fid == main)            # most of it (0.88 on one face)
        assert _angle_deg(s.params[:3], truth[main]) < 0.5         # 0.30-0.32 deg on the 4288-point face
    assert len(mains) == 4


def test_all_kinds_keep_max_points_voxels(box_cloud, voxel_counts):
    pts, _, _ = box_cloud
    sizes = voxel_counts
    prm = RansacParams(seed=0, max_draws=2000)
    detect_shapes(pts, params=prm)
    assert 0.6 * prm.max_points <= sizes[-1] <= prm.max_points


# ----------------------------------------------------------------------------- session 7
def test_voxel_moments_are_the_bincount_sums_to_the_last_bit():
    # the chunked csc_matvecs accumulation adds every voxel's points in their order, as
    # np.bincount does: the same sums bit for bit, whatever the chunk
    rng = np.random.default_rng(7)
    for t in range(8):
        n = int(rng.integers(1, 30000))
        p = rng.normal(size=(n, 3)) * rng.uniform(0.01, 1.0) + [0.0, 0.0, 1.5]
        lo, dims, uniq, inverse, counts = voxels_mod._voxel_grid(p, float(rng.uniform(0.002, 0.2)))
        origin = lo + 0.5 * dims * 0.01
        ref = voxels_mod._voxel_moments(p, inverse, len(counts), origin, accumulate=False)
        for chunk in (1, 37, 4096):
            assert np.array_equal(voxels_mod._voxel_moments(p, inverse, len(counts), origin, chunk=chunk), ref)
        assert np.array_equal(ref[:, 0], counts)
        r = p - origin
        assert np.allclose(ref[:, 1:4], np.stack([np.bincount(inverse, r[:, j]) for j in range(3)], 1))


def test_voxel_moments_of_float32_strided_or_fortran_rows_into_out_are_the_bincount_sums():
    # the chunk's values are formed in contiguous rows and copied to the kernel's
    # point-by-point rows: the same products, so bincount's sums to the last bit for any
    # layout or float type of the points, written into the given array
    rng = np.random.default_rng(17)
    p64 = rng.normal(size=(9001, 3)) * 0.2 + [0.0, 0.0, 1.2]
    for p in (p64.astype(np.float32), p64[::2], np.asfortranarray(p64), p64):
        lo, dims, uniq, inverse, counts = voxels_mod._voxel_grid(p, 0.02)
        origin = lo + 0.5 * dims * 0.02
        ref = voxels_mod._voxel_moments(p, inverse, len(counts), origin, accumulate=False)
        for chunk in (1000, 4096, 1 << 14):
            out = np.zeros((len(counts), 10))
            got = voxels_mod._voxel_moments(p, inverse, len(counts), origin, chunk=chunk, out=out)
            assert got is out and np.array_equal(got, ref)
        assert np.array_equal(ref[:, 0], counts) and ref[:, 4].min() >= 0.0
        # the number of voxels instead of the counts: the first column counts the points
        assert np.array_equal(voxels_mod._voxel_moments(p, inverse, len(counts), origin), ref)
        assert np.array_equal(voxels_mod._voxel_moments(p, inverse, len(counts), origin, accumulate=False), ref)


def test_voxel_grid_and_moments_of_float32_rows_are_those_of_their_float64_copy():
    # a float32 cloud is read as it is (its columns convert exactly in the subtractions):
    # the grid, table and moments of its float64 copy, bit for bit, chunk edges included
    rng = np.random.default_rng(53)
    for n in (1, 16383, 16385, 40001):
        p32 = (rng.normal(size=(n, 3)) * 0.3 + [0.1, -0.2, 1.4]).astype(np.float32)
        p64 = p32.astype(np.float64)
        for src in (p32, p32[::3]):
            ref_p = np.asarray(src, dtype=np.float64)
            a = voxels_mod._voxel_grid_table(src, 0.01)
            b = voxels_mod._voxel_grid_table(ref_p, 0.01)
            for x, y in zip(a.grid, b.grid):
                assert np.array_equal(x, y)
            assert np.array_equal(a.table, b.table)
            g = a.grid
            origin = g.lo + 0.5 * 0.01 * g.dims
            assert np.array_equal(voxels_mod._voxel_moments(src, g.inverse, len(g.counts), origin),
                                  voxels_mod._voxel_moments(ref_p, g.inverse, len(g.counts), origin))
        assert np.array_equal(voxels_mod._voxel_grid_table(p32, 0.01, chunk=1000).grid.inverse,
                              voxels_mod._voxel_grid_table(p64, 0.01).grid.inverse)


def test_voxel_normals_of_a_grid_without_counts_are_those_with_them():
    # _voxel_grid_table(counts=False) leaves the counts out (None) and nothing else;
    # _voxel_normals then divides the sums by the moments' count column: the same bits
    rng = np.random.default_rng(29)
    a = rng.uniform(0, 0.3, (30000, 2))
    p = np.vstack([np.c_[a, 1.0 + 0.002 * rng.standard_normal(len(a))],
                   np.c_[a[:9000, 0], 0.3 + 0.002 * rng.standard_normal(9000), 1.0 + 0.5 * a[:9000, 1]]])
    full = voxels_mod._voxel_grid_table(p, 0.01)
    bare = voxels_mod._voxel_grid_table(p, 0.01, counts=False)
    assert bare.grid.counts is None and full.grid.counts is not None
    for x, y in zip(full.grid[:4], bare.grid[:4]):
        assert np.array_equal(x, y)
    assert np.array_equal(full.table, bare.table)
    sorted_path = voxels_mod._voxel_grid_table(p, 0.01, max_cells=10, counts=False)
    assert np.array_equal(sorted_path.grid.counts, full.grid.counts)   # (free through the sort)
    got = voxels_mod._voxel_normals(p, 0.01, bare.grid, table=bare.table)
    ref = voxels_mod._voxel_normals(p, 0.01, full.grid, table=full.table)
    for x, y in ((got.reduced, ref.reduced), (got.normals, ref.normals), (got.residual, ref.residual),
                 (got.moments[0], ref.moments[0])):
        assert np.array_equal(x, y)
    assert np.array_equal(got.moments[0][:, 0], full.grid.counts)


def test_block_sums_by_row_chunks_are_the_block_matrix_product():
    rng = np.random.default_rng(8)
    p = rng.uniform(0, 0.3, (20000, 3)) * [1.0, 1.0, 0.05] + [0.0, 0.0, 1.0]   # a thin slab
    (lo, dims, uniq, inverse, counts), table = voxels_mod._voxel_grid_table(p, 0.01)
    assert table is not None and table.dtype == np.int32   # int32 entries: the sparse kernels take them as column ids
    assert np.array_equal(table[uniq], np.arange(1, len(uniq) + 1))
    mom = voxels_mod._voxel_moments(p, inverse, len(counts), lo)
    ref = voxels_mod._block_matrix(uniq, dims) @ mom
    for kw in ({}, {"table": table}, {"chunk": 5}, {"max_cells": 10, "chunk": 333}):
        assert np.array_equal(voxels_mod._block_sums(uniq, dims, mom, **kw), ref)


def test_block_sums_with_the_lowest_corner_cell_occupied_are_the_block_matrix_product():
    # (min - (min - voxel)) / voxel may round below 1: the grid's lowest layer of cells is
    # then occupied, and a point that is every column's minimum occupies cell (0, 0, 0),
    # the table's entry 0.  The neighbour keys below the grid are negative: they must wrap
    # into the empty last layers (as fancy indexing does), not be clipped to entry 0.
    rng = np.random.default_rng(21)
    v = 0.01
    xs = rng.uniform(-1, 1, 4000)
    xs = xs[(xs - (xs - v)) * (1.0 / v) < 1][:9]          # coordinates whose cell rounds to 0
    assert len(xs) == 9
    for t in range(3):
        corner = xs[3 * t:3 * t + 3]
        p = np.vstack([corner, corner + rng.uniform(0, 0.05, (400, 3))])
        (lo, dims, uniq, inverse, counts), table = voxels_mod._voxel_grid_table(p, v)
        assert table[0] == 1 and uniq[0] == 0              # the corner cell is voxel 0
        mom = voxels_mod._voxel_moments(p, inverse, len(counts), lo + 0.5 * v * dims)
        ref = voxels_mod._block_matrix(uniq, dims) @ mom
        assert np.array_equal(voxels_mod._block_sums(uniq, dims, mom, table=table), ref)
        padded = np.zeros((len(uniq) + 1, 10))
        padded[1:] = mom
        assert np.array_equal(voxels_mod._block_sums(uniq, dims, table=table, padded=padded), ref)
        # small chunks: the first ones hold negative keys (wrapped), the later ones not
        # (read with mode="clip"): the same sums
        for chunk in (1, 5, 37):
            assert uniq[min(chunk, len(uniq) - 1)] + (-(dims[1] + 1) * dims[2] - 1) >= 0
            assert np.array_equal(voxels_mod._block_sums(uniq, dims, table=table, padded=padded,
                                                         chunk=chunk), ref)


def test_block_sums_check_padded_and_the_key_range():
    rng = np.random.default_rng(22)
    p = rng.uniform(0, 0.1, (3000, 3))
    (lo, dims, uniq, inverse, counts), table = voxels_mod._voxel_grid_table(p, 0.01)
    mom = voxels_mod._voxel_moments(p, inverse, len(counts), lo)
    padded = np.zeros((len(uniq) + 1, 10))
    padded[1:] = mom
    ref = voxels_mod._block_sums(uniq, dims, mom, table=table)
    assert np.array_equal(voxels_mod._block_sums(uniq, dims, padded=padded), ref)   # mom is padded[1:]
    with pytest.raises(ValueError, match="mom or padded"):
        voxels_mod._block_sums(uniq, dims, mom, table=table, padded=padded)       # not both
    with pytest.raises(ValueError, match="mom or padded"):
        voxels_mod._block_sums(uniq, dims, table=table)                            # nor neither
    bad = padded.copy()
    bad[0, 3] = 1e-300                                                    # row 0 must be zero
    with pytest.raises(ValueError, match="zero row 0"):
        voxels_mod._block_sums(uniq, dims, table=table, padded=bad)
    for wrong in (padded[:-1], padded.astype(np.float32), np.asfortranarray(padded)):
        with pytest.raises(ValueError, match="zero row 0"):
            voxels_mod._block_sums(uniq, dims, table=table, padded=wrong)
    # keys of a grid without its empty last layer: the look-ups would leave the table
    short = dims.copy()
    short[0] = uniq[-1] // (dims[1] * dims[2]) + 1                        # the highest layer is the last
    st = np.zeros(int(np.prod(short)), dtype=np.int32)
    st[uniq] = np.arange(1, len(uniq) + 1, dtype=np.int32)
    with pytest.raises(ValueError, match="empty last layer"):
        voxels_mod._block_sums(uniq, short, mom, table=st)


def test_plane_lsq_from_sums_is_fit_plane():
    from perception.shapes import fit_plane, plane_lsq_from_sums
    rng = np.random.default_rng(9)
    for t in range(10):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        m = int(rng.integers(3, 5000))
        c = rng.normal(size=3) + [0, 0, 2.0]
        p = c + rng.uniform(-0.3, 0.3, (m, 1)) * u + rng.uniform(-0.2, 0.2, (m, 1)) * v \
            + rng.normal(0, 0.002, (m, 1)) * n
        o = c + rng.normal(0, 0.2, 3)
        r = p - o
        a, b = fit_plane(p), plane_lsq_from_sums(m, r.sum(0), r.T @ r, o)
        assert np.allclose(a.params, b.params, atol=1e-10)
        assert abs(a.rms_m - b.rms_m) < 1e-10 and b.n_points == m
        assert np.allclose(a.centroid_m, b.centroid_m, atol=1e-12)
        # the far origin: at _label_points' bound (centroid distance^2 = _MOMENTS_FAR x the
        # points' mean squared distance from it) the cancellation grows with that distance^2;
        # measured over 200 such draws: params within 1.7e-10, rms within 3.5e-7 relative
        q = p - p.mean(axis=0)
        d = rng.normal(size=3)
        o = p.mean(axis=0) + d / np.linalg.norm(d) * np.sqrt(R._MOMENTS_FAR * (q * q).sum() / m)
        r = p - o
        b = plane_lsq_from_sums(m, r.sum(0), r.T @ r, o)
        assert np.allclose(a.params, b.params, atol=1e-9) and abs(b.rms_m / a.rms_m - 1) < 3e-6
    assert plane_lsq_from_sums(0, np.zeros(3), np.zeros((3, 3)), np.zeros(3)).n_points == 0


def test_voxel_refit_falls_back_to_fit_plane_far_from_the_grid_centre():
    # one stray point 2 km out moves the grid centre (the moments' origin) ~1 km from a
    # table: its plane is then fitted on its points (the moments lost 1.6e-4 of its rms)
    from perception.shapes import fit_plane
    rng = np.random.default_rng(3)
    n = 100_000
    table = np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)), 1 + rng.normal(0, 0.001, n)])
    for stray in ([0.0, 0.0, 2000.0], [0.1, 0.0, 1.2]):   # far, and near (the moments' refit)
        pts = np.vstack([table, [stray]])
        det = detect_shapes(pts, params=RansacParams(seed=0, shape_voxels=60))
        assert len(det.shapes) == 1 and len(det.shapes[0].indices) > 0.99 * n
        s = det.shapes[0]
        ref = fit_plane(pts[s.indices])
        # (without the fall-back the far case is off by 1.6e-4 in the rms; the near one's
        # moments refit agrees to 4.3e-9 relative: both sums' rounding over 1e5 points)
        assert np.allclose(s.params, ref.params, rtol=0, atol=1e-9)
        assert abs(s.rms_m / ref.rms_m - 1) < 1e-7


def test_label_points_from_voxel_moments_is_the_refit_on_the_points(box_cloud):
    # planes refitted from their voxels' moments (less the points that fail the distance
    # test): the same points and, to rounding, the same planes as fit_plane on them
    from perception.shapes import fit_plane
    pts = np.asarray(box_cloud[0], dtype=np.float64)   # as detect_shapes gives them
    voxel = 0.0095
    grid, table = voxels_mod._voxel_grid_table(pts, voxel)
    vox = voxels_mod._voxel_normals(pts, voxel, grid, 16, table=table)
    red, inverse, nrm = vox.reduced, vox.inverse, vox.normals
    prm = R.default_params(red, params=RansacParams(kinds=("plane",), seed=0, min_points=38))
    shapes, _ = R._detect(red, nrm, prm)
    lab_vox = np.full(len(red), -1, dtype=np.int64)
    for i, sh in enumerate(shapes):
        lab_vox[sh.indices] = i
    lab_a, kept_a = R._label_points(pts, inverse, lab_vox, shapes, prm.epsilon_m, 250)
    lab_b, kept_b = R._label_points(pts, inverse, lab_vox, shapes, prm.epsilon_m, 250, chunk=1000,
                                    moments=vox.moments)
    assert np.array_equal(lab_a, lab_b) and len(kept_a) == len(kept_b) >= 4
    for (i, idx, pin, lsq), (j, idx_b, pin_b, lsq_b) in zip(kept_a, kept_b):
        assert i == j and np.array_equal(idx, idx_b) and pin_b is None and lsq is None
        assert np.array_equal(pin, pts[idx])
        ref = fit_plane(pin)
        assert np.allclose(lsq_b.params, ref.params, atol=1e-9) and abs(lsq_b.rms_m - ref.rms_m) < 1e-9
    for ka, kb in zip(kept_a, kept_b):   # the refitted shapes: fit_plane's, the moments' plane
        sa, sb = ka.fitted(shapes[ka.shape]), kb.fitted(shapes[kb.shape])
        assert sa.kind == sb.kind == "plane" and sa.indices is None and sb.indices is None
        assert np.array_equal(sa.params, fit_plane(ka.points).params) and np.array_equal(sb.params, kb.plane.params)


def test_fill_edges_with_the_voxel_tree_gives_the_same_labels():
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(10)
    # two planes meeting at an edge, the points near it unlabelled
    a = rng.uniform(-0.2, 0.2, (3000, 2))
    p1 = np.column_stack([a[:, 0], a[:, 1], 1.0 + 0.0 * a[:, 0]]) + rng.normal(0, 0.001, (3000, 3))
    b = rng.uniform(0.0, 0.2, (1500, 2))
    p2 = np.column_stack([0.2 + 0.0 * b[:, 0], b[:, 1] - 0.1, 1.0 - b[:, 0]]) + rng.normal(0, 0.001, (1500, 3))
    pts = np.concatenate([p1, p2])
    lab = np.concatenate([np.zeros(3000, int), np.ones(1500, int)])
    lab[(np.abs(pts[:, 0] - 0.2) < 0.03) & (np.abs(pts[:, 2] - 1.0) < 0.03)] = -1
    lab[rng.random(len(pts)) < 0.05] = -1
    shapes = [R.Shape("plane", np.array([0.0, 0.0, -1.0, 1.0]), None, 0.001),
              R.Shape("plane", np.array([-1.0, 0.0, 0.0, 0.2]), None, 0.001)]
    ref = R._fill_edges(pts, lab, shapes, 0.004, 0.01)
    for k in (1, 2, 8, 30):
        got = R._fill_edges(pts, lab, shapes, 0.004, 0.01, tree=cKDTree(pts), k_tree=k)
        assert np.array_equal(got, ref)
    assert (ref >= 0).sum() > (lab >= 0).sum()


def test_voxel_normals_stop_before_the_edge_normals_when_the_noise_is_rejected():
    rng = np.random.default_rng(11)
    p = np.column_stack([rng.uniform(-0.3, 0.3, (20000, 2)), np.full(20000, 1.0)]) \
        + rng.normal(0, 0.001, (20000, 3))
    p[:, 2] += np.maximum(p[:, 0] - 0.2, 0.0)   # a crease at x = 0.2 m: its voxels need the edge normals
    seen = []
    assert voxels_mod._voxel_normals(p, 0.01, accept=lambda r: seen.append(r) or False) is None
    vox = voxels_mod._voxel_normals(p, 0.01, accept=lambda r: True)
    red, inv, nrm = vox.reduced, vox.inverse, vox.normals
    assert len(seen) == 1 and 0.0 < seen[0] < 0.002 and vox.tree is not None
    # the public function: the same voxels and normals
    assert all(np.array_equal(a, b) for a, b in zip(R.voxel_downsample_normals(p, 0.01, return_residual=True),
                                                     (red, inv, nrm, vox.residual)))
    assert np.median(np.abs(nrm[:, 2])) > 0.999   # a plane facing the sensor


def test_sparse_kernels_resolved_once_with_a_public_fallback(monkeypatch):
    # the private scipy kernels are smoke-tested once; a missing or failing one means the
    # public path (bincount / the block matrix product), with the same sums
    from scipy.sparse import _sparsetools
    assert callable(voxels_mod._sparse_kernel("csc_matvecs")) and callable(voxels_mod._sparse_kernel("csr_matvecs"))
    rng = np.random.default_rng(12)
    p = rng.uniform(0, 0.3, (5000, 3)) * [1.0, 1.0, 0.1] + [0.0, 0.0, 1.0]
    lo, dims, uniq, inverse, counts = voxels_mod._voxel_grid(p, 0.01)
    mom = voxels_mod._voxel_moments(p, inverse, len(counts), lo)
    blk = voxels_mod._block_sums(uniq, dims, mom)
    grp = rng.integers(0, 7, len(mom))
    rs = voxels_mod._row_sums_by_group(mom, grp, 7)

    def broken(*args):
        raise TypeError("changed signature")
    monkeypatch.setattr(_sparsetools, "csc_matvecs", broken)
    monkeypatch.setattr(_sparsetools, "csr_matvecs", lambda *a: None)   # runs, adds nothing
    monkeypatch.setattr(voxels_mod, "_SPARSE_KERNELS", {})
    assert voxels_mod._sparse_kernel("csc_matvecs") is None and voxels_mod._sparse_kernel("csr_matvecs") is None
    monkeypatch.undo()   # (scipy's public products use them too)
    monkeypatch.setattr(voxels_mod, "_SPARSE_KERNELS", {"csc_matvecs": None, "csr_matvecs": None})
    assert np.array_equal(voxels_mod._voxel_moments(p, inverse, len(counts), lo), mom)
    assert np.allclose(voxels_mod._block_sums(uniq, dims, mom), blk, rtol=1e-13, atol=1e-13)
    assert np.allclose(voxels_mod._row_sums_by_group(mom, grp, 7), rs, rtol=1e-13, atol=1e-13)


def test_clean_points_keeps_finite_rows_whose_sum_overflows():
    big = np.finfo(np.float64).max
    p = np.array([[big, big, 0.0], [0.0, 0.0, 1.0], [np.nan, 0.0, 1.0], [0.0, -np.inf, 1.0], [1.0, 2.0, 3.0]])
    pts, idx = R.clean_points(p)
    assert np.array_equal(idx, [0, 1, 4]) and np.array_equal(pts, p[[0, 1, 4]])
    pts, idx = R.clean_points(p[[0, 1, 4]])        # all finite: the input itself
    assert np.array_equal(idx, [0, 1, 2])


def test_row_sums_by_group_are_the_per_column_bincounts():
    rng = np.random.default_rng(13)
    for m, g in ((0, 4), (1, 1), (50, 9), (20000, 300)):
        vals = rng.normal(size=(m, 10)) * rng.uniform(0.001, 100.0)
        grp = rng.integers(0, max(g // 2, 1), m)            # the upper half of the groups empty
        ref = np.stack([np.bincount(grp, weights=vals[:, j], minlength=g) for j in range(10)], axis=1)
        assert np.array_equal(voxels_mod._row_sums_by_group(vals, grp, g), ref)
        acc = np.ones((g, 10))
        assert voxels_mod._row_sums_by_group(vals, grp, g, out=acc) is acc
        assert np.array_equal(acc, 1.0 + ref) if m < 2 else np.allclose(acc, 1.0 + ref)
    with pytest.raises(ValueError):
        voxels_mod._row_sums_by_group(np.ones((3, 2)), np.zeros(3, dtype=int), 1, out=np.zeros((1, 4))[:, ::2])


def test_voxel_grid_chunks_and_the_sort_path_are_np_unique():
    rng = np.random.default_rng(14)
    p = rng.uniform(-0.4, 0.4, (3001, 3)) + [0.0, 0.0, 1.5]
    ref = None
    for kw in ({}, {"chunk": 7}, {"chunk": 1}, {"max_cells": 10}, {"max_cells": 10, "chunk": 7}):
        (lo, dims, uniq, inverse, counts), table = voxels_mod._voxel_grid_table(p, 0.05, **kw)
        assert (table is None) == ("max_cells" in kw)   # the sort path builds no table
        assert all(np.array_equal(a, b) for a, b in zip(voxels_mod._voxel_grid(p, 0.05, **kw),
                                                         (lo, dims, uniq, inverse, counts)))
        if ref is None:
            c = ((p - lo) / 0.05).astype(np.int64)
            keys = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
            u, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
            assert np.array_equal(uniq, u) and np.array_equal(inverse, inv.ravel())
            assert np.array_equal(counts, cnt)
            ref = (lo, dims, uniq, inverse, counts)
        for a, b in zip((lo, dims, uniq, inverse, counts), ref):
            assert np.array_equal(a, b)


def _same_detection(a, b):
    assert len(a.shapes) == len(b.shapes)
    for s, t in zip(a.shapes, b.shapes):
        assert s.kind == t.kind and np.array_equal(s.params, t.params) and np.array_equal(s.indices, t.indices)
        assert s.rms_m == t.rms_m
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.normals, b.normals, equal_nan=True)
    assert a.params == b.params and a.draws == b.draws


@pytest.mark.parametrize("case", ["voxels", "auto", "full", "nan"])
def test_float32_cloud_is_detected_as_its_float64_copy(box_cloud, case):
    # a float32 cloud is read as it is on the voxel path (its rows converted chunk by chunk
    # where they are read): the detection is that of the same cloud as float64, to the bit
    pts = box_cloud[0].astype(np.float32)
    prm = RansacParams(kinds=("plane",), seed=1, min_points=250)
    if case == "auto":      # shape_voxels=None on a cloud below max_points: the measured-noise decision
        pts = pts[::5]
    elif case == "full":    # full resolution (no voxels): converted whole
        pts, prm = pts[::5], replace(prm, shape_voxels=0)
    elif case == "nan":     # not finite: clean_points' path
        pts = pts.copy()
        pts[::7] = np.nan
    assert pts.dtype == np.float32
    det = detect_shapes(pts, params=prm)
    _same_detection(det, detect_shapes(pts.astype(np.float64), params=prm))
    assert len(det.shapes) >= 3
    assert det.params.shape_voxels == {"voxels": 0, "auto": 60, "full": 0, "nan": 0}[case]
    assert (len(pts) > prm.max_points) == (case in ("voxels", "nan"))


def test_clean_scan_is_clean_points_with_bounds_and_sample():
    rng = np.random.default_rng(31)
    for n in (3, 100, 16384, 16385, 50001):
        for dt in (np.float16, np.float32, np.float64):
            a = (rng.normal(size=(n, 3)) * 2.0).astype(dt)
            c = points_mod._clean_scan(a)
            p, keep = R.clean_points(a)
            assert np.array_equal(np.asarray(c.points, dtype=np.float64), p) and np.array_equal(c.keep, keep)
            assert c.points.dtype == (np.float64 if dt == np.float16 else dt)
            assert np.array_equal(c.p_min, p.min(axis=0)) and np.array_equal(c.p_max, p.max(axis=0))
            assert c.sample.dtype == np.float64 and np.array_equal(c.sample, p[::max(1, n // 10_000)])
            for bad in (np.nan, np.inf, -np.inf):           # not finite: clean_points' rows, no bounds
                b = a.copy()
                b[n // 2, n % 3] = bad
                c = points_mod._clean_scan(b)
                assert c.p_min is None and c.sample is None and len(c.points) == n - 1
                assert np.array_equal(c.points, R.clean_points(b)[0])
    c = points_mod._clean_scan(rng.normal(size=(40, 50, 3)))         # organized
    assert c.points.shape == (2000, 3) and c.p_min is not None
    assert points_mod._cmin(np.empty((600, 0))).shape == (0,)        # no columns


def test_column_extrema_as_wide_rows_are_the_column_reductions_to_the_bit():
    # _cmin/_cmax reduce C-ordered float rows as wide rows: the column by column values,
    # to the bit (signed zeros and NaN go the column way), for any size, type and layout;
    # _clean_scan's bounds from them are its chunked loop's
    rng = np.random.default_rng(43)

    def bits(x):
        x = np.asarray(x)
        return x.dtype, x.shape, x.tobytes()
    for t in range(120):
        n = int(rng.choice([1, 2, 511, 512, 513, 777, 4096, 16385, 70001]))
        dt = [np.float64, np.float32, np.float16, np.int64][t % 4]
        a = (rng.normal(size=(n, 3)) * 3.0).astype(dt)
        if t % 5 == 1:
            a[:, 1] = np.abs(a[:, 1])
            a[rng.integers(0, n, 4), 1] = 0                     # a zero minimum
        if t % 5 == 2 and dt != np.int64:
            a[:, 0] = 0.0
            a[::3, 0] = -0.0                                    # zeros of both signs
        if t % 5 == 3 and dt != np.int64:
            a[rng.integers(0, n), rng.integers(0, 3)] = [np.nan, np.inf, -np.inf][t % 3]
        if t % 7 == 4:
            a = np.asfortranarray(a)
        for fn, red in ((points_mod._cmin, "min"), (points_mod._cmax, "max")):
            ref = np.array([getattr(a[:, j], red)() for j in range(3)])
            assert bits(fn(a)) == bits(ref)
        if dt != np.int64 and n >= 3:
            c = points_mod._clean_scan(a)
            if c.p_min is not None:
                p = np.asarray(a, dtype=np.float64)
                assert bits(c.p_min) == bits(np.array([p[:, j].min() for j in range(3)]))
                assert bits(c.p_max) == bits(np.array([p[:, j].max() for j in range(3)]))
                assert np.array_equal(c.sample, p[::max(1, n // 10_000)])


def test_voxel_spacing_from_the_table_is_the_kd_tree_distance(box_cloud):
    # the nearest-neighbour distance of voxel means from their 3 x 3 x 3 table blocks is
    # the kd-tree's to the bit (rows beyond a voxel go to the kd-tree), also on coarse grids
    from scipy.spatial import cKDTree
    pts = box_cloud[0].astype(np.float64)
    for h in (0.006, 0.0095, 0.02):
        g, table = voxels_mod._voxel_grid_table(pts, h)
        red = voxels_mod._voxel_normals(pts, h, g, table=table, k_edges=0).reduced
        tree = cKDTree(red, balanced_tree=False, compact_nodes=False)
        calls = []
        idx = np.arange(len(red))
        d = voxels_mod._voxel_nn_dist(red, idx, g, table, h, lambda: calls.append(1) or tree)
        assert np.array_equal(d, tree.query(red, k=2)[0][:, 1])
        assert calls                                         # some rows did need the tree
        assert np.array_equal(voxels_mod._voxel_spacing(red, 3, g, table, h, tree),
                              voxels_mod._voxel_spacing(red, 3, None, None, None, None))
