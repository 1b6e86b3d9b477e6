"""The large-cloud path of perception.ransac: voxel grid, block sums, detections on voxels."""
import math

import numpy as np
import pytest

import perception.ransac as R
from perception.camera import cloud_from_depth
from perception.ransac import RansacParams, detect_shapes
from perception.synth import SynthObject, render_scene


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
    """The number of voxels of every ``_voxel_grid`` call, in call order."""
    sizes = []
    grid = R._voxel_grid

    def recording(p, h, *a, **kw):
        g = grid(p, h, *a, **kw)
        sizes.append(len(g[2]))
        return g
    monkeypatch.setattr(R, "_voxel_grid", recording)
    return sizes


def test_voxel_grid_dense_table_and_sorted_keys_give_the_same_grid():
    rng = np.random.default_rng(21)
    for t in range(12):
        n = int(rng.integers(1, 5000))
        p = rng.uniform(-0.5, rng.uniform(0.01, 1.0), (n, 3)) + [0.0, 0.0, 1.0]
        if t % 3 == 0:                                  # duplicated points
            p = np.concatenate([p, p[: n // 2]])
        h = float(rng.uniform(0.002, 0.05))
        dense = R._voxel_grid(p, h)
        srt = R._voxel_grid(p, h, max_cells=0)          # every grid through the sort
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
    lo, dims, uniq, inverse, counts = R._voxel_grid(p, 0.01)
    mom = rng.normal(size=(len(uniq), 5))
    ref = R._block_sums(uniq, dims, mom)
    for kw in ({"chunk": 7}, {"chunk": 1}, {"max_cells": 10}, {"max_cells": 10, "chunk": 13}):
        assert np.array_equal(R._block_sums(uniq, dims, mom, **kw), ref)   # same sums, same order
    adj = R._block_matrix(uniq, dims)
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
