"""Normals of organized clouds (perception.normals) and the normal clustering."""
from __future__ import annotations

import numpy as np
import pytest

from perception.camera import KINECT_V1, cloud_from_depth, viewing_rays
from perception.cluster import cluster_normals, mode_filter, nearest_center
from perception.errors import ParameterError
from perception.normals import (depth_jump_threshold_m, estimate_normals, normal_scale,
                                normals_from_depth, prefilter_depth)
from perception.sensor import KINECT_V1_NOISE


def plane_depth(normal, offset_m, K=KINECT_V1):
    """Exact depth image of the plane n.x + d = 0 (n towards the camera)."""
    n = np.asarray(normal, float)
    n /= np.linalg.norm(n)
    rays = viewing_rays(K).astype(np.float64)
    t = -offset_m / (rays @ n)
    z = np.where(t > 0, t, np.nan)
    return z.astype(np.float32), n


def angles_deg(a, b):
    c = np.clip(np.sum(a * b, axis=-1), -1, 1)
    return np.degrees(np.arccos(c))


@pytest.mark.parametrize("normal", [(0, 0, -1), (0.3, -0.5, -0.8), (-0.6, 0.2, -0.77)])
def test_plane_normals_exact_and_facing_camera(normal):
    z, n = plane_depth(normal, 1.0)
    cloud = cloud_from_depth(z, KINECT_V1)
    est = estimate_normals(cloud, KINECT_V1, prefilter=0)
    ok = np.isfinite(est[..., 0])
    assert ok.mean() > 0.97
    err = angles_deg(est[ok], n)
    assert np.percentile(err, 99) < 0.5
    assert np.all(np.einsum("ij,ij->i", est[ok], cloud[ok]) < 0)  # towards the camera


def test_cross_product_path_matches_depth_path():
    z, n = plane_depth((0.2, -0.6, -0.77), 1.2)
    rng = np.random.default_rng(3)
    z = z + rng.normal(0, 0.002, z.shape).astype(np.float32)
    cloud = cloud_from_depth(z, KINECT_V1)
    a = estimate_normals(cloud, KINECT_V1)            # pinhole: derivative formula
    b = estimate_normals(cloud, None)                 # generic: cross products of tangents
    ok = np.isfinite(a[..., 0]) & np.isfinite(b[..., 0])
    assert np.median(angles_deg(a[ok], b[ok])) < 0.5


def test_holes_do_not_spread():
    z, n = plane_depth((0.0, -0.7, -0.7), 1.0)
    rng = np.random.default_rng(0)
    holes = rng.random(z.shape) < 0.05
    z[holes] = np.nan
    have = np.isfinite(z)
    for pre, tol in ((0, 0.2), (5, 3.0)):   # the median moves depths next to holes a little
        est = normals_from_depth(z, KINECT_V1, prefilter=pre)
        got = np.isfinite(est[..., 0])
        assert not got[~have].any()                   # never a normal without a point
        assert got[have].mean() > 0.95                # normals next to holes survive
        assert np.percentile(angles_deg(est[got], n), 99) < tol


def test_kinect_plane_normals_accurate(synth_plane):
    scan = synth_plane
    n_true = np.array(scan.truth["support"]["normal"])
    est = estimate_normals(scan.cloud(), scan.intrinsics)
    ok = np.isfinite(est[..., 0])
    assert np.median(angles_deg(est[ok], n_true)) < 3.0


def test_prefilter_keeps_holes_and_removes_spikes():
    z = np.full((40, 40), 1.0, np.float32)
    z[10, 10] = 1.2
    z[20:23, 20:23] = np.nan
    f = prefilter_depth(z, 5)
    assert np.isnan(f[21, 21]) and np.isfinite(f[19, 19])
    assert abs(f[10, 10] - 1.0) < 1e-6
    with pytest.raises(ParameterError):
        prefilter_depth(z, 7)


def test_scale_and_jump_threshold_grow_with_depth():
    near, far = normal_scale(0.7), normal_scale(2.5)
    assert (far.radius_px, far.window_px) >= (near.radius_px, near.window_px)
    t = depth_jump_threshold_m(np.array([0.7, 1.5, 3.0]), 1.0)
    assert np.all(np.diff(t) > 0) and t[0] > KINECT_V1_NOISE.sigma_z(0.7)


def test_bad_shapes_raise():
    with pytest.raises(ParameterError):
        estimate_normals(np.zeros((10, 10)))
    empty = np.full((20, 20, 3), np.nan, np.float32)
    assert np.isnan(estimate_normals(empty)).all()


def test_clusters_found_from_data_and_seeded():
    rng = np.random.default_rng(1)
    dirs = np.array([[0, 0, -1.0], [0, -0.7071, -0.7071], [0.7071, 0, -0.7071],
                     [-0.5, 0.5, -0.7071]])
    for k in (2, 3, 4):
        pts = np.vstack([d + 0.03 * rng.normal(size=(800, 3)) for d in dirs[:k]])
        pts /= np.linalg.norm(pts, axis=1, keepdims=True)
        cl = cluster_normals(pts.reshape(1, -1, 3), seed=0)
        assert len(cl.centers) == k
        again = cluster_normals(pts.reshape(1, -1, 3), seed=0)
        assert np.array_equal(cl.labels, again.labels)
    # Near-identical directions (1 deg apart) are merged, not split.
    pts = np.vstack([dirs[0] + 0.01 * rng.normal(size=(500, 3)),
                     [0.0175, 0, -1] + 0.01 * rng.normal(size=(500, 3))])
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    assert len(cluster_normals(pts.reshape(1, -1, 3)).centers) == 1


def test_nearest_center_and_mode_filter():
    c = np.array([[0, 0, -1.0], [0, -1.0, 0.0]])
    n = np.array([[[0, -0.1, -0.99], [0, -0.9, -0.43], [np.nan] * 3]], np.float32)
    assert nearest_center(n, c).tolist() == [[0, 1, -1]]
    lab = np.zeros((9, 9), int)
    lab[4, 4] = 1
    assert mode_filter(lab, 2, 3)[4, 4] == 0


def test_missing_band_does_not_change_the_normals_beside_it():
    # Normals are computed on the box of valid pixels only; next to an all-missing band
    # they must be those of the image cut at the band (shifted principal point).
    from dataclasses import replace
    rng = np.random.default_rng(3)
    z = plane_depth(np.array([0.3, -0.5, -0.81]), 1.0)[0]
    z += rng.normal(0, 0.002, z.shape).astype(np.float32)
    z[rng.random(z.shape) < 0.05] = np.nan
    band = z.copy()
    band[:, :200] = np.nan
    band[400:] = np.nan
    kw = dict(radius_px=2, window_px=5)
    n_band = estimate_normals(cloud_from_depth(band, KINECT_V1), KINECT_V1, **kw)
    K_cut = replace(KINECT_V1, cx=KINECT_V1.cx - 200, width=440, height=400)
    n_cut = estimate_normals(cloud_from_depth(np.ascontiguousarray(z[:400, 200:]), K_cut), K_cut,
                             **kw)
    m = 2 * 2 + 5 // 2 + 2                  # reach of differences, window and median
    a, b = n_band[m:400 - m, 200 + m:-m], n_cut[m:-m, m:-m]
    assert np.isfinite(a[..., 0]).mean() > 0.8
    assert np.array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b)) < 1e-5
    assert np.isnan(n_band[:, :200]).all() and np.isnan(n_band[400:]).all()


@pytest.mark.parametrize("prefilter,radius,window", [(5, None, None), (3, 1, 3), (0, 4, 7),
                                                     (5, 3, 5)])
def test_normal_row_strips_match_one_pass(monkeypatch, prefilter, radius, window):
    # the normals are computed in row strips of the valid box, each from the rows its
    # median, differences and window reach: strips of 8 rows give the same bits (NaN
    # where undefined) as one pass, next to holes, a missing band and the image border
    import perception.normals as normals_mod
    z, _ = plane_depth((0.25, -0.6, -0.76), 1.1)
    rng = np.random.default_rng(5)
    z = z + rng.normal(0, 0.003, z.shape).astype(np.float32)
    z[rng.random(z.shape) < 0.04] = np.nan
    z[200:211, 100:500] = np.nan
    z[:, :3] = np.nan
    z[400:, 300:] = 2.5                                  # a depth jump across strips
    cloud = cloud_from_depth(z, KINECT_V1)
    kw = dict(prefilter=prefilter, radius_px=radius, window_px=window)
    monkeypatch.setattr(normals_mod, "_NORMAL_STRIP_PX", 10 ** 9)
    one = estimate_normals(cloud, KINECT_V1, **kw)
    one_d = normals_from_depth(z[:300, 50:400], KINECT_V1, **kw)
    monkeypatch.setattr(normals_mod, "_NORMAL_STRIP_PX", 1)
    strips = estimate_normals(cloud, KINECT_V1, **kw)
    assert np.isfinite(one[..., 0]).mean() > 0.8
    assert np.array_equal(one, strips, equal_nan=True)
    assert np.array_equal(one_d, normals_from_depth(z[:300, 50:400], KINECT_V1, **kw),
                          equal_nan=True)


@pytest.mark.parametrize("k,ksize,masked", [(2, 5, True), (7, 3, False), (120, 5, True),
                                            (4, 15, True)])
def test_mode_filter_byte_path_equals_general_path(k, ksize, masked):
    # int32 labels in [-1, k), k < 128, take the uint8 OpenCV path; int64 labels the
    # general one: the same winners, ties to the lower label, -1 kept
    import cv2
    rng = np.random.default_rng(k + ksize)
    f = cv2.GaussianBlur(rng.random((45, 61)).astype(np.float32), (0, 0), 2.0)
    lab = np.minimum((f / f.max() * (k + 1)).astype(np.int32) - 1, k - 1)
    lab[rng.random(lab.shape) < 0.1] = rng.integers(-1, k)
    mask = rng.random(lab.shape) < 0.7 if masked else None
    fast = mode_filter(lab, k, ksize, mask=mask)
    ref = mode_filter(lab.astype(np.int64), k, ksize, mask=mask)
    assert fast.dtype == ref.dtype == np.int32
    assert np.array_equal(fast, ref)
    assert (fast[lab < 0] == -1).all() and len(np.unique(fast)) > 1


def test_mode_filter_of_tiny_images_equals_general_path():
    # OpenCV's bindings read arrays of 1 or 4 elements shaped (n, 1) as scalars: tiny
    # label images must still get the general path's answer ((4, 1) and (1, 1) failed)
    rng = np.random.default_rng(5)
    for h in range(1, 7):
        for w in range(1, 7):
            lab = rng.integers(-1, 3, size=(h, w)).astype(np.int32)
            assert np.array_equal(mode_filter(lab, 3, 5), mode_filter(lab.astype(np.int64), 3, 5)), (h, w)


@pytest.mark.parametrize("pinhole", [False, True])
@pytest.mark.parametrize("r", [1, 2, 3])
def test_images_without_a_2x2_interior_give_nan_normals(r, pinhole):
    # a (2r+1)-px square raised in OpenCV (its 1 x 1 difference image read as a scalar)
    from perception.camera import Intrinsics, cloud_from_depth
    for h, w in [(2 * r + 1, 2 * r + 1), (2 * r + 1, 2 * r + 5), (2 * r + 4, 2 * r + 1)]:
        intr = Intrinsics(525.0, 525.0, (w - 1) / 2, (h - 1) / 2, w, h)
        z = np.full((h, w), 1.0, np.float32)
        cloud = cloud_from_depth(z, intr)
        cloud[0, 0] = np.nan
        n = estimate_normals(cloud, intr if pinhole else None, radius_px=r, window_px=3)
        assert n.shape == (h, w, 3) and np.isnan(n).all()
    h = w = 2 * r + 2                   # the smallest image with normals
    intr = Intrinsics(525.0, 525.0, (w - 1) / 2, (h - 1) / 2, w, h)
    n = estimate_normals(cloud_from_depth(np.full((h, w), 1.0, np.float32), intr),
                         intr if pinhole else None, radius_px=r, window_px=3)
    assert np.isfinite(n[r:-r, r:-r]).all()
