"""Tests of the Efficient RANSAC detector (perception.ransac, .shapes, .octree) on generated clouds."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from perception.errors import ParameterError, WreathError
from perception.features import CurvedSegment
from perception.octree import CellOctree, cell_keys
from perception.cloud_normals import _smallest_eigvec
from perception.ransac import (RansacParams, default_params, detect_shapes, estimate_normals,
                               fit_curved, voxel_downsample)
from perception import shapes as S
from tests._reference import circle_algebraic

SIGMA = 0.0015  # Kinect-like axial noise at ~0.9 m


def _basis(n):
    n = np.asarray(n, float) / np.linalg.norm(n)
    return S.orthonormal_basis(n)


def plane_patch(rng, centre, normal, half, m, sigma=SIGMA):
    u, v = _basis(normal)
    s = rng.uniform(-half[0], half[0], m)
    t = rng.uniform(-half[1], half[1], m)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    return np.asarray(centre) + s[:, None] * u + t[:, None] * v + rng.normal(0, sigma, m)[:, None] * n


def cylinder_patch(rng, centre, axis, r, h, m, arc=math.pi, sigma=SIGMA):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    u, v = _basis(a)
    # the visible half faces the origin
    towards = -np.asarray(centre, float)
    phi0 = math.atan2(towards @ v, towards @ u)
    th = rng.uniform(-arc / 2, arc / 2, m) + phi0
    t = rng.uniform(-h / 2, h / 2, m)
    radial = np.cos(th)[:, None] * u + np.sin(th)[:, None] * v
    return np.asarray(centre) + (r + rng.normal(0, sigma, m))[:, None] * radial + t[:, None] * a


def sphere_cap(rng, centre, r, m, sigma=SIGMA):
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    towards = -np.asarray(centre, float)
    d[d @ towards < 0] *= -1
    return np.asarray(centre) + (r + rng.normal(0, sigma, m))[:, None] * d


def angle_deg(a, b):
    a = np.asarray(a) / np.linalg.norm(a)
    b = np.asarray(b) / np.linalg.norm(b)
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


@pytest.fixture(scope="module")
def scene():
    """A plane, a cylinder and a sphere at about 1 m, 1.5 mm noise."""
    rng = np.random.default_rng(7)
    n_plane = np.array([0.0, -0.6, -0.8])
    cyl_axis = np.array([0.0, 1.0, 0.3])
    pts = np.concatenate([
        plane_patch(rng, [0, 0.25, 1.3], n_plane, (0.4, 0.3), 20000),
        cylinder_patch(rng, [0.25, 0.0, 1.0], cyl_axis, 0.05, 0.2, 5000),
        sphere_cap(rng, [-0.25, 0.0, 1.0], 0.08, 5000),
    ])
    det = detect_shapes(pts, seed=0)
    return pts, det, {"plane": n_plane, "cyl_axis": cyl_axis, "cyl_r": 0.05, "sph_r": 0.08,
                      "sph_c": np.array([-0.25, 0.0, 1.0])}


def test_plane_cylinder_sphere_found_with_accuracy(scene):
    pts, det, truth = scene
    kinds = sorted(s.kind for s in det.shapes)
    assert kinds == ["cylinder", "plane", "sphere"]
    by = {s.kind: s for s in det.shapes}
    assert angle_deg(by["plane"].params[:3], truth["plane"]) <= 1.0
    cyl = by["cylinder"]
    assert abs(cyl.params[6] - truth["cyl_r"]) / truth["cyl_r"] <= 0.03
    assert angle_deg(cyl.params[:3], truth["cyl_axis"]) <= 2.0
    sph = by["sphere"]
    assert abs(sph.params[3] - truth["sph_r"]) / truth["sph_r"] <= 0.02
    assert np.linalg.norm(sph.params[:3] - truth["sph_c"]) < 0.005
    assert np.isfinite(cyl.radius_sigma_m) and 0 < cyl.radius_sigma_m < 0.002
    # inliers are the generated points of each shape
    assert by["plane"].n_points > 0.95 * 20000
    assert cyl.n_points > 0.9 * 5000 and sph.n_points > 0.9 * 5000
    assert det.labels.shape == (len(pts),)


def test_same_seed_same_result_and_other_seed_similar(scene):
    pts, det, _ = scene
    again = detect_shapes(pts, seed=0)
    assert len(again.shapes) == len(det.shapes)
    for a, b in zip(det.shapes, again.shapes):
        assert a.kind == b.kind
        np.testing.assert_array_equal(a.indices, b.indices)
        np.testing.assert_array_equal(a.params, b.params)
    other = detect_shapes(pts, seed=5)
    assert sorted(s.kind for s in other.shapes) == sorted(s.kind for s in det.shapes)


def test_defaults_come_from_noise_model_and_spacing(scene):
    pts, det, _ = scene
    prm = det.params
    from perception.sensor import KINECT_V1_NOISE
    sig = KINECT_V1_NOISE.sigma_z(float(np.median(np.linalg.norm(pts, axis=1))))
    assert prm.epsilon_m >= 3 * sig - 1e-12
    assert prm.epsilon_m < 10 * SIGMA
    assert 10.0 <= prm.alpha_deg <= 45.0
    assert prm.beta_m > 0
    # more noise -> wider epsilon
    noisy = default_params(pts, KINECT_V1_NOISE.__class__(a_m=0.01))
    assert noisy.epsilon_m > prm.epsilon_m


def test_coplanar_but_separate_patches_stay_apart():
    rng = np.random.default_rng(3)
    n = [0.0, 0.0, -1.0]
    pts = np.concatenate([plane_patch(rng, [-0.25, 0, 1.0], n, (0.1, 0.1), 3000),
                          plane_patch(rng, [0.25, 0, 1.0], n, (0.1, 0.1), 3000)])
    det = detect_shapes(pts, seed=0)
    assert [s.kind for s in det.shapes] == ["plane", "plane"]
    xs = sorted(float(np.mean(pts[s.indices, 0])) for s in det.shapes)
    assert xs[0] < -0.2 and xs[1] > 0.2
    for s in det.shapes:
        assert np.ptp(pts[s.indices, 0]) < 0.25  # each patch alone


def test_cylinder_radius_has_no_noise_bias():
    """A thin, noisy cylinder: the squared-radius (algebraic) circle fit is biased upwards
    by sqrt(r^2 + sigma^2); the geometric fit is not."""
    rng = np.random.default_rng(11)
    r, sigma = 0.02, 0.006
    pts = cylinder_patch(rng, [0, 0, 1.0], [0, 1, 0], r, 0.3, 20000, arc=2 * math.pi, sigma=sigma)
    fit = S.fit_cylinder(pts, np.array([0, 1, 0, 0, 0, 1.0, r * 1.1]))
    assert abs(fit.radius_m - r) / r < 0.01
    q = pts[:, [0, 2]] - [0, 1.0]
    _, r_alg = circle_algebraic(q)
    assert r_alg > r * 1.03  # the bias the geometric fit avoids
    assert angle_deg(fit.axis, [0, 1, 0]) < 0.5


def test_sphere_fit_geometric_and_uncertainty():
    rng = np.random.default_rng(2)
    pts = sphere_cap(rng, [0.1, -0.1, 1.2], 0.12, 3000)
    fit = S.fit_sphere(pts)
    assert abs(fit.radius_m - 0.12) < 0.12 * 0.01
    assert fit.rms_m == pytest.approx(SIGMA, rel=0.15)
    assert 0 < fit.radius_sigma_m < 0.001


def test_fit_curved_picks_cylinder_or_sphere():
    rng = np.random.default_rng(4)
    cyl = cylinder_patch(rng, [0.1, 0.0, 1.0], [0.2, 1.0, 0.1], 0.04, 0.2, 3000)
    out = fit_curved(CurvedSegment(0, cyl, None, None))
    assert out.cylinder is not None and out.sphere is None
    assert abs(out.cylinder.radius_m - 0.04) / 0.04 < 0.03
    assert angle_deg(out.cylinder.axis, [0.2, 1.0, 0.1]) < 2.0
    assert np.isfinite(out.cylinder.radius_sigma_m) and out.cylinder.height_m == pytest.approx(0.2, abs=0.02)
    sph = sphere_cap(rng, [0.0, 0.0, 1.0], 0.06, 3000)
    out = fit_curved(CurvedSegment(1, sph, None, None))
    assert out.sphere is not None and out.cylinder is None
    assert abs(out.sphere.radius_m - 0.06) / 0.06 < 0.02
    assert np.isfinite(out.sphere.radius_sigma_m)
    # with outliers (a depth-path segment that caught some table points)
    noisy = np.concatenate([sph, plane_patch(rng, [0, 0.07, 1.0], [0, -1, 0], (0.05, 0.05), 150)])
    out = fit_curved(CurvedSegment(2, noisy, None, None))
    assert out.sphere is not None and abs(out.sphere.radius_m - 0.06) / 0.06 < 0.03


def test_fit_curved_leaves_flat_or_tiny_segments_alone():
    rng = np.random.default_rng(5)
    flat = plane_patch(rng, [0, 0, 1], [0, 0, -1], (0.1, 0.1), 2000)
    seg = CurvedSegment(0, flat, None, None)
    out = fit_curved(seg)
    assert out.cylinder is None and out.sphere is None
    tiny = CurvedSegment(1, flat[:5], None, None)
    assert fit_curved(tiny) is tiny
    nan = CurvedSegment(2, np.full((50, 3), np.nan), None, None)
    assert fit_curved(nan) is nan


@pytest.mark.parametrize("make", [
    lambda: np.zeros((0, 3)),
    lambda: np.full((1000, 3), np.nan),
    lambda: np.array([[0, 0, 1.0], [0.1, 0, 1.0]]),
    lambda: np.tile([[0.1, 0.2, 1.0]], (5000, 1)),
    lambda: np.column_stack([np.linspace(0, 1, 5000), np.zeros(5000), np.ones(5000)]),
    lambda: np.random.default_rng(0).normal(0, 1, (300, 3)),  # fewer than min_points + noise
], ids=["empty", "all-nan", "two-points", "duplicates", "collinear", "tiny-noise"])
def test_degenerate_clouds_give_no_shapes(make):
    det = detect_shapes(make(), seed=0)
    assert det.shapes == ()
    assert np.all(det.labels == -1)


@pytest.mark.parametrize("bad", [np.zeros((10, 2)), "not a cloud", np.zeros((3, 3, 3, 3))])
def test_malformed_input_is_a_wreath_error(bad):
    with pytest.raises(WreathError):
        detect_shapes(bad)


def test_bad_parameters_are_named():
    with pytest.raises(ParameterError, match="epsilon_m"):
        RansacParams(epsilon_m=-1.0)
    with pytest.raises(ParameterError, match="kinds"):
        RansacParams(kinds=("cone",))
    with pytest.raises(ParameterError, match="probability"):
        RansacParams(probability=1.0)
    with pytest.raises(ParameterError, match="normals"):
        detect_shapes(np.ones((10, 3)), normals=np.ones((9, 3)))


def test_large_cloud_is_voxel_downsampled_and_fully_labelled():
    rng = np.random.default_rng(9)
    pts = np.concatenate([plane_patch(rng, [0, 0.2, 1.2], [0, -0.6, -0.8], (0.5, 0.4), 400_000),
                          sphere_cap(rng, [0.0, 0.0, 1.0], 0.1, 60_000)])
    det = detect_shapes(pts, params=RansacParams(max_points=40_000), seed=0)
    kinds = sorted(s.kind for s in det.shapes)
    assert kinds == ["plane", "sphere"]
    by = {s.kind: s for s in det.shapes}
    assert by["plane"].n_points > 0.95 * 400_000  # labels carried back to every input point
    assert abs(by["sphere"].params[3] - 0.1) < 0.002
    assert angle_deg(by["plane"].params[:3], [0, -0.6, -0.8]) < 0.5
    assert np.all(np.isfinite(det.normals))


def test_given_normals_are_used_and_oriented():
    rng = np.random.default_rng(1)
    pts = plane_patch(rng, [0, 0, 1.0], [0, 0, -1], (0.2, 0.2), 3000)
    normals = np.tile([0, 0, 1.0], (3000, 1))  # pointing away: flipped towards the sensor
    det = detect_shapes(pts, normals=normals, seed=0)
    assert len(det.shapes) == 1 and det.shapes[0].params[2] < -0.99
    assert np.allclose(det.normals[:, 2], -1)


def test_estimate_normals_towards_origin_and_spacing():
    rng = np.random.default_rng(0)
    pts = plane_patch(rng, [0, 0, 1.0], [0, 0.3, -1], (0.2, 0.2), 5000, sigma=0.0)
    nrm, spacing, resid, noise_deg = estimate_normals(pts, 12, return_spacing=True)
    assert np.all(np.einsum("ij,ij->i", nrm, -pts) > 0)
    ref = np.array([0, 0.3, -1]) / np.linalg.norm([0, 0.3, -1])
    assert np.degrees(np.arccos(np.clip(nrm @ ref, -1, 1))).max() < 1e-3
    assert np.all(spacing > 0) and np.all(resid < 1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), scale=st.floats(1e-4, 1e2))
def test_closed_form_smallest_eigenvector_matches_eigh(seed, scale):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(50, 3, 4)) * scale
    c = np.einsum("nik,njk->nij", a, a)
    lam, v = _smallest_eigvec(c[:, 0, 0], c[:, 0, 1], c[:, 0, 2], c[:, 1, 1], c[:, 1, 2], c[:, 2, 2])
    w, vec = np.linalg.eigh(c)
    np.testing.assert_allclose(lam, w[:, 0], atol=1e-7 * scale ** 2 * 10 + 1e-12, rtol=1e-6)
    resid = np.linalg.norm(np.einsum("nij,nj->ni", c, v) - lam[:, None] * v, axis=1)
    assert np.all(resid <= 1e-6 * np.abs(w).max(axis=1) + 1e-12)


def test_closed_form_smallest_eigenvector_into_out_is_the_same_and_leaves_its_input():
    # out= (a slice of a larger array, as the voxel normals pass it) receives exactly the
    # eigenvectors of the plain call, degenerate rows (the eigh fall-back) included; the
    # six entries are not modified
    rng = np.random.default_rng(41)
    a = rng.normal(size=(3000, 3, 4)) * 1e-3
    c = np.einsum("nik,njk->nij", a, a)
    c[:40] = np.eye(3) * 1e-6      # isotropic: no longest cross product
    c[40:60] = 0.0
    ent = [np.ascontiguousarray(c[:, i, j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]
    keep = [e.copy() for e in ent]
    lam, v = _smallest_eigvec(*ent)
    big = np.full((3100, 3), np.nan)
    lam2, v2 = _smallest_eigvec(*ent, out=big[50:3050])
    assert v2.base is big or v2 is big[50:3050] or np.shares_memory(v2, big)
    assert np.array_equal(big[50:3050], v) and np.array_equal(lam2, lam)
    assert np.isnan(big[:50]).all() and np.isnan(big[3050:]).all()
    assert all(np.array_equal(x, y) for x, y in zip(ent, keep))
    np.testing.assert_allclose(np.abs(np.linalg.norm(v, axis=1)), 1.0, atol=1e-12)


def test_plane_candidates_are_their_definition_to_the_bit():
    # the edge lengths and the normal's length by _row_norms (the squares summed as
    # np.linalg.norm sums them): the same planes and flags as the formula with
    # np.linalg.norm, degenerate and non-finite triples and float32 points included
    from perception import shapes as S
    rng = np.random.default_rng(59)
    for t in range(60):
        b = int(rng.integers(1, 700))
        p = rng.normal(size=(b, 3, 3)) * rng.uniform(1e-4, 3.0) + [0.0, 0.0, 1.5]
        p[: b // 4, 1] = p[: b // 4, 0]                              # two equal points
        if t % 4 == 0:
            p[0, 2, 1] = np.nan
        nrm = rng.normal(size=(b, 3, 3))
        nrm /= np.linalg.norm(nrm, axis=2, keepdims=True)
        for pp in (p, p.astype(np.float32)):
            v = S._cross(pp[:, 1] - pp[:, 0], pp[:, 2] - pp[:, 0])   # (np.cross's bits, float64)
            ln = np.linalg.norm(v, axis=-1, keepdims=True)
            n = v / np.maximum(ln, 1e-12)
            d = -np.einsum("bi,bi->b", n, pp[:, 0])
            n[d < 0] *= -1
            d[d < 0] *= -1
            spread = np.linalg.norm(pp[:, 1:] - pp[:, :1], axis=2).max(axis=1)
            ok = ln[:, 0] > 1e-3 * np.maximum(spread, 1e-12) ** 2
            ok &= np.all(np.abs(np.einsum("bi,bki->bk", n, nrm)) >= 0.8, axis=1)
            got, got_ok = S.plane_candidates(pp, nrm, 0.8)
            assert np.array_equal(got, np.concatenate([n, d[:, None]], axis=1), equal_nan=True)
            assert np.array_equal(got_ok, ok)


def test_octree_samples_come_from_the_first_points_cell():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (5000, 3))
    tree = CellOctree(pts, levels=4)
    first = rng.integers(0, 5000, 300)
    level = rng.integers(1, 5, 300)
    sets = tree.sample_in_cells(first, level, 2, rng)
    assert np.array_equal(sets[:, 0], first)
    for lv in range(1, 5):
        m = level == lv
        keys = cell_keys(pts, tree.origin_m, tree.cell_size_m(lv))
        assert np.all(keys[sets[m]] == keys[sets[m][:, :1]])


def test_voxel_downsample_inverse_maps_back():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (10000, 3))
    red, inv = voxel_downsample(pts, 0.1)
    assert len(red) <= 1000 and inv.shape == (10000,)
    assert np.all(np.abs(red[inv] - pts) <= 0.1 + 1e-12)


def test_largest_component_joins_across_the_cylinder_seam():
    # a full ring (angle wraps): one component; a ring with a gap at the seam and one elsewhere: two
    ang = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    uv = np.column_stack([ang * 0.05, np.zeros_like(ang)])
    assert S.largest_component(uv, 0.002, period_m=2 * np.pi * 0.05).all()
    keep = (ang > 0.3) & (ang < 5.9) & ~((ang > 3.0) & (ang < 3.3))
    mask = S.largest_component(uv[keep], 0.002, period_m=2 * np.pi * 0.05)
    assert 0.3 < mask.mean() < 0.7


def test_given_normals_survive_downsampling():
    rng = np.random.default_rng(3)
    pts = np.concatenate([plane_patch(rng, [0, 0.1, 1.2], [0, -0.6, -0.8], (0.4, 0.3), 60_000),
                          sphere_cap(rng, [0.0, 0.0, 1.0], 0.08, 12_000)])
    n_plane = np.tile(np.array([0, -0.6, -0.8]), (60_000, 1))
    d = pts[60_000:] - [0.0, 0.0, 1.0]
    normals = np.concatenate([n_plane, d / np.linalg.norm(d, axis=1, keepdims=True)])
    det = detect_shapes(pts, normals=normals, params=RansacParams(max_points=20_000), seed=0)
    assert sorted(s.kind for s in det.shapes) == ["plane", "sphere"]
    flip = np.einsum("ij,ij->i", normals, pts) > 0
    expect = np.where(flip[:, None], -normals, normals)
    np.testing.assert_allclose(det.normals, expect, atol=1e-12)  # the given ones, oriented


def test_grid_normals_match_knn_normals_and_spacing():
    """The voxel-block normals (opt-in) agree with the kd-tree ones on a noisy plane and a
    sphere, point towards the origin, and report the same spacing and residual."""
    from perception.ransac import grid_normals
    rng = np.random.default_rng(3)
    ref = np.array([0, 0.3, -1]) / np.linalg.norm([0, 0.3, -1])
    pts = plane_patch(rng, [0, 0, 1.0], ref, (0.2, 0.2), 8000)
    g, sp_g, rs_g, _ = grid_normals(pts, 16)
    k, sp_k, rs_k, _ = estimate_normals(pts, 16, return_spacing=True)
    assert np.all(np.einsum("ij,ij->i", g, -pts) > 0)
    err_g = np.degrees(np.arccos(np.clip(g @ ref, -1, 1)))
    err_k = np.degrees(np.arccos(np.clip(k @ ref, -1, 1)))
    assert np.median(err_g) < 1.3 * np.median(err_k) + 0.2
    assert abs(np.median(sp_g) / np.median(sp_k) - 1) < 0.1
    assert abs(np.median(rs_g) / np.median(rs_k) - 1) < 0.15
    c = np.array([0.1, 0.0, 0.9])
    sph = sphere_cap(rng, c, 0.1, 6000, sigma=0.0005)
    g = grid_normals(sph, 16)[0]
    true = (sph - c) / np.linalg.norm(sph - c, axis=1, keepdims=True)
    assert np.median(np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", g, true)), 0, 1)))) < 5
    det = detect_shapes(sph, params=RansacParams(normal_method="grid", seed=0))
    assert [s.kind for s in det.shapes] == ["sphere"]
    with pytest.raises(ParameterError, match="normal_method"):
        RansacParams(normal_method="octree")


def test_octree_levels_share_one_morton_order():
    from perception.octree import morton_codes
    assert morton_codes(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 3, 3]])).tolist() == [1, 2, 4, 63]
    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 1, (3000, 3))
    tree = CellOctree(pts, levels=5)
    for lv in range(1, 6):
        keys = cell_keys(pts, tree.origin_m, tree.cell_size_m(lv))
        _, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
        assert np.array_equal(tree.cell_count(lv, np.arange(3000)), cnt[inv.ravel()])
        runs = tree.order[lv - 1][tree.start[lv - 1][:, None] + np.arange(1)[None, :]][:, 0]
        assert np.all(keys[runs] == keys)


def test_octree_order_and_cell_order_are_the_stable_argsorts():
    # CellOctree and estimate_normals sort code|index values instead of a stable argsort:
    # the same permutation, ties (points of one cell) in index order.
    from perception.octree import cell_order, morton_codes
    rng = np.random.default_rng(4)
    for n, scale, rnd in ((3000, 1.0, None), (5000, 0.3, 2), (1, 1.0, None), (40, 1e-3, 5)):
        pts = rng.normal(0, scale, (n, 3))
        if rnd is not None:
            pts = np.round(pts, rnd)  # many points per cell
        tree = CellOctree(pts, levels=6)
        idx = np.clip(np.floor((pts - tree.origin_m) / tree.cell_size_m(6)).astype(np.int64), 0, 63)
        assert np.array_equal(tree.order[0], np.argsort(morton_codes(idx), kind="stable"))
        lo, cell = pts.min(axis=0), max(float(np.ptp(pts, axis=0).max()) / 64, 1e-9)
        assert np.array_equal(cell_order(pts, lo, cell), np.argsort(cell_keys(pts, lo, cell), kind="stable"))


def test_voxel_block_normals_match_the_surfaces():
    """voxel_downsample_normals: voxel means within their voxel, normals of the input
    points' 3 x 3 x 3 blocks within a few degrees of the true ones (towards the sensor),
    and the blocks' residual about the noise."""
    from perception.ransac import voxel_downsample_normals
    rng = np.random.default_rng(3)
    n_plane = np.array([0.0, -0.6, -0.8])
    pts = np.concatenate([plane_patch(rng, [0, 0.25, 1.3], n_plane, (0.4, 0.3), 60000),
                          sphere_cap(rng, [-0.25, 0.0, 1.0], 0.08, 20000)])
    red, inv, nrm, res = voxel_downsample_normals(pts, 0.01, return_residual=True)
    assert inv.shape == (len(pts),) and len(red) == inv.max() + 1 < len(pts) / 3
    assert np.all(np.abs(red[inv] - pts) <= 0.01 + 1e-9)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    assert np.all(np.einsum("ij,ij->i", nrm, red) < 0)  # towards the origin
    on_plane = np.abs((red - [0, 0.25, 1.3]) @ (n_plane / np.linalg.norm(n_plane))) < 0.005
    err_p = np.degrees(np.arccos(np.clip(np.abs(nrm[on_plane] @ (n_plane / np.linalg.norm(n_plane))), 0, 1)))
    radial = red - [-0.25, 0.0, 1.0]
    on_sph = np.abs(np.linalg.norm(radial, axis=1) - 0.08) < 0.005
    radial = radial[on_sph] / np.linalg.norm(radial[on_sph], axis=1, keepdims=True)
    err_s = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", nrm[on_sph], radial)), 0, 1)))
    assert np.median(err_p) < 2.0 and np.percentile(err_p, 90) < 5.0
    assert np.median(err_s) < 4.0
    assert 0.5 * SIGMA < np.median(res[on_plane]) < 1.5 * SIGMA


def test_dense_small_cloud_detected_on_voxels_as_accurately():
    """shape_voxels: an 8k-point sphere cap is detected on its voxels, every input point of
    the sphere labelled, and the radius as accurate as at full resolution; shape_voxels=0
    (full resolution) gives the same shape."""
    rng = np.random.default_rng(5)
    pts = sphere_cap(rng, [0.0, 0.0, 1.0], 0.1, 8000)
    fast = detect_shapes(pts, params=RansacParams(seed=0, shape_voxels=60))
    full = detect_shapes(pts, params=RansacParams(seed=0, shape_voxels=0))  # full resolution
    for det in (fast, full):
        sph = [s for s in det.shapes if s.kind == "sphere"]
        assert len(sph) == 1 and abs(sph[0].params[3] - 0.1) < 0.002
        assert sph[0].n_points > 0.95 * len(pts)
        assert np.linalg.norm(sph[0].params[:3] - [0, 0, 1.0]) < 0.003
    assert fast.params.beta_m > 1.5 * full.params.beta_m  # clustered at the voxels' spacing
    assert fast.params.alpha_deg == pytest.approx(full.params.alpha_deg, rel=0.3)
    with pytest.raises(ParameterError, match="shape_voxels"):
        RansacParams(shape_voxels=-1)


def test_default_detects_on_voxels_only_where_the_noise_is_the_models():
    """shape_voxels=None: a sphere cap with the noise model's noise (1.5 mm at 1 m, the
    Kinect model's 1.7 mm) is detected on voxels; the same cap with 0.3 mm (far below the
    model, like a smoothed depth map) at full resolution, exactly as with shape_voxels=0;
    both order-free."""
    rng = np.random.default_rng(5)
    noisy = sphere_cap(rng, [0.0, 0.0, 1.0], 0.1, 8000)
    smooth = sphere_cap(np.random.default_rng(5), [0.0, 0.0, 1.0], 0.1, 8000, sigma=0.0003)
    perm = np.random.default_rng(1).permutation(8000)
    for pts, used in ((noisy, 60), (smooth, 0)):
        auto = detect_shapes(pts, params=RansacParams(seed=0))
        assert auto.params.shape_voxels == used
        sph = [s for s in auto.shapes if s.kind == "sphere"]
        assert len(sph) == 1 and abs(sph[0].params[3] - 0.1) < 0.002
        assert sph[0].n_points > 0.95 * len(pts)
        fixed = detect_shapes(pts, params=RansacParams(seed=0, shape_voxels=used))
        assert [s.n_points for s in fixed.shapes] == [s.n_points for s in auto.shapes]
        shuffled = detect_shapes(pts[perm], params=RansacParams(seed=0))
        assert np.array_equal(auto.labels[perm], shuffled.labels)
        for det, q in ((auto, pts), (shuffled, pts[perm])):  # indices of the input rows
            for i, sh in enumerate(det.shapes):
                assert np.array_equal(sh.indices, np.flatnonzero(det.labels == i))
                c = sh.params[:3]
                assert np.max(np.abs(np.linalg.norm(q[sh.indices] - c, axis=1) - sh.params[3])) \
                    < det.params.epsilon_m + 1e-9 if sh.kind == "sphere" else True
        assert np.array_equal(np.sort(perm[shuffled.shapes[0].indices]), auto.shapes[0].indices)
        assert np.allclose(auto.shapes[0].params, shuffled.shapes[0].params, rtol=1e-9, atol=1e-12)
        if used == 0:  # exactly the full-resolution detection
            assert np.array_equal(fixed.labels, auto.labels)
            assert np.array_equal(fixed.shapes[0].params, auto.shapes[0].params)
    few = sphere_cap(np.random.default_rng(6), [0.0, 0.0, 1.0], 0.1, 3000)  # < 4167 points
    assert detect_shapes(few, params=RansacParams(seed=0)).params.shape_voxels == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_plane_from_moments_matches_svd_far_from_origin(seed):
    # raw moments: the normal and centroid as precise as the SVD's, the RMS within 1 um
    # (cancellation floor) for a plane 5 m away with 1 mm noise, and exactly 3 points
    rng = np.random.default_rng(seed)
    n_true = rng.normal(size=3)
    n_true /= np.linalg.norm(n_true)
    u, v = S.orthonormal_basis(n_true)
    for m in (3, 50, 20000):
        ab = rng.uniform(-0.3, 0.3, (m, 2))
        p = 5.0 * n_true + ab[:, :1] * u + ab[:, 1:] * v + rng.normal(0, 0.001, (m, 1)) * n_true
        fit = S.fit_plane(p)
        c = p.mean(axis=0)
        q = p - c
        ref = np.linalg.svd(q, full_matrices=False)[2][2]
        assert abs(abs(float(fit.normal @ ref)) - 1.0) < 1e-9
        assert np.allclose(fit.centroid_m, c, atol=1e-12)
        assert fit.rms_m == pytest.approx(float(np.sqrt(np.mean((q @ ref) ** 2))), rel=1e-6, abs=1e-6)
        assert fit.offset_m >= 0 and abs(float(fit.normal @ c) + fit.offset_m) < 1e-12


def test_outer3_is_the_matrix_product():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(500, 3)), rng.normal(size=(37, 3))
    assert np.allclose(S._outer3(a, b), a @ b.T, rtol=0, atol=1e-12)
    assert S._outer3(a, b[:1]).shape == (500, 1)


def test_voxel_grid_and_block_sums_match_brute_force():
    from perception.voxels import _block_sums, _voxel_grid
    rng = np.random.default_rng(4)
    p = rng.uniform(0, 0.1, (3000, 3))
    lo, dims, uniq, inverse, counts = _voxel_grid(p, 0.01)
    ijk = ((p - lo) / 0.01).astype(np.int64)
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    u2, i2, c2 = np.unique(key, return_inverse=True, return_counts=True)
    assert np.array_equal(uniq, u2) and np.array_equal(inverse, i2.ravel()) and np.array_equal(counts, c2)
    mom = rng.normal(size=(len(uniq), 4))
    cell = np.stack(np.unravel_index(uniq, dims), axis=1)
    near = np.abs(cell[:, None, :] - cell[None, :, :]).max(axis=2) <= 1
    ref = near.astype(float) @ mom
    for max_cells in (1 << 25, 10):  # dense look-up table, and sorted search
        assert np.allclose(_block_sums(uniq, dims, mom, max_cells=max_cells), ref, atol=1e-12)


def test_fill_edges_gives_free_points_to_the_nearest_taken_shape():
    # reference: every round, a kd-tree over all taken points (the incremental version
    # keeps each free point's nearest taken point and queries only the newly taken ones)
    from scipy.spatial import cKDTree
    from perception.ransac import Shape, _fill_edges
    rng = np.random.default_rng(5)
    x = rng.uniform(-0.2, 0.2, 4000)
    y = rng.uniform(-0.1, 0.1, 4000)
    pts = np.column_stack([x, y, 1.0 + np.where(x < 0, 0.0, 0.5 * x) + rng.normal(0, 0.001, 4000)])
    shapes = [Shape("plane", np.array([0.0, 0.0, -1.0, 1.0]), np.zeros(0, int), 0.001),
              Shape("plane", np.array([0.5, 0.0, -1.0, 1.0]) / math.hypot(0.5, 1.0), np.zeros(0, int), 0.001)]
    lab = np.full(4000, -1)
    lab[x < -0.05] = 0
    lab[x > 0.05] = 1
    lab[rng.random(4000) < 0.1] = -1

    def reference(lab, eps, radius, rounds=3):
        lab = lab.copy()
        for _ in range(rounds):
            free, taken = np.flatnonzero(lab < 0), np.flatnonzero(lab >= 0)
            dist, nb = cKDTree(pts[taken]).query(pts[free], k=1, distance_upper_bound=radius)
            near = np.isfinite(dist)
            cand, owner = free[near], lab[taken[nb[near]]]
            ok = np.zeros(len(cand), bool)
            for i in np.unique(owner):
                m = owner == i
                ok[m] = np.abs(S.residuals("plane", shapes[i].params, pts[cand[m]], None)[0]) < eps
            if not ok.any():
                break
            lab[cand[ok]] = owner[ok]
        return lab
    got = _fill_edges(pts, lab, shapes, 0.004, 0.006)
    assert np.array_equal(got, reference(lab, 0.004, 0.006))
    assert (got >= 0).sum() > (lab >= 0).sum()


def test_octree_runs_by_binary_search_at_every_depth():
    """The cell runs found by binary search in the sorted Morton codes: samples stay in the
    first point's cell at every level up to the deepest (21: codes of 63 bits), and the
    start/count tables agree with np.unique per level."""
    rng = np.random.default_rng(4)
    pts = rng.uniform(0, 1, (4000, 3)) ** 3  # uneven density: full and sparse cells
    for levels in (1, 6, 21):
        tree = CellOctree(pts, levels=levels)
        first = rng.integers(0, len(pts), 400)
        level = rng.integers(1, levels + 1, 400)
        sets = tree.sample_in_cells(first, level, 2, rng)
        for lv in np.unique(level):
            m = level == lv
            keys = cell_keys(pts, tree.origin_m, tree.cell_size_m(int(lv)))
            if lv <= 20:  # cell_keys holds 21 bits per axis
                assert np.all(keys[sets[m]] == keys[sets[m][:, :1]])
        for lv in range(1, min(levels, 8) + 1):
            keys = cell_keys(pts, tree.origin_m, tree.cell_size_m(lv))
            _, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
            assert np.array_equal(tree.count[lv - 1], cnt[inv.ravel()])
            assert np.array_equal(tree.cell_count(lv, np.arange(len(pts))), cnt[inv.ravel()])
            assert np.all(keys[tree.order[lv - 1][tree.start[lv - 1]]] == keys)


def test_sort_keys_packed_and_fallback_match_a_stable_argsort():
    from perception.octree import _sort_keys
    rng = np.random.default_rng(11)
    for n, hi in ((1, 5), (2, 2), (1000, 50), (5000, 1 << 20), (3000, 1 << 60)):
        key = rng.integers(0, hi, n, dtype=np.int64)
        sk, order = _sort_keys(key, hi)       # 1 << 60 keys: no room for the index, argsort
        ref = np.argsort(key, kind="stable")
        assert np.array_equal(order, ref) and np.array_equal(sk, key[ref])


def test_count_compatible_does_not_depend_on_the_candidate_groups():
    rng = np.random.default_rng(12)
    pts = rng.normal(size=(3000, 3)) * 0.05 + [0, 0, 1]
    nrm = rng.normal(size=(3000, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    c = 37
    prms = {"plane": np.column_stack([np.tile([0, 0, 1.0], (c, 1)) + rng.normal(0, 0.1, (c, 3)),
                                      rng.normal(-1.0, 0.02, c)]),
            "sphere": np.column_stack([rng.normal(0, 0.01, (c, 3)) + [0, 0, 1], rng.uniform(0.03, 0.08, c)]),
            "cylinder": np.column_stack([np.tile([0, 1, 0.0], (c, 1)), rng.normal(0, 0.01, (c, 3)) + [0, 0, 1],
                                         rng.uniform(0.03, 0.08, c)])}
    for kind, prm in prms.items():
        ref = S.count_compatible(kind, prm, pts, nrm, 0.005, 0.8, chunk=10 ** 9)  # one group
        assert ref.sum() > 0
        for chunk in (1, 3000, 10_000, 32_768):
            assert np.array_equal(S.count_compatible(kind, prm, pts, nrm, 0.005, 0.8, chunk=chunk), ref)


def test_refine_from_a_known_first_component_is_the_full_refinement(scene):
    from perception.ransac import _refine
    pts, det, _ = scene
    nrm, prm = det.normals, det.params
    cos_a = math.cos(math.radians(prm.alpha_deg))
    for kind, start in (("sphere", np.array([-0.25, 0.0, 1.0, 0.08])),
                        ("cylinder", np.array([0, 1, 0.3, 0.25, 0.0, 1.0, 0.05]))):
        start = start.copy()
        if kind == "cylinder":
            start[:3] /= np.linalg.norm(start[:3])
        first = _refine(kind, start, pts, nrm, prm, cos_a, rounds=0).component
        assert len(first) > 100
        a = _refine(kind, start, pts, nrm, prm, cos_a, rounds=2)
        b = _refine(kind, start, pts, nrm, prm, cos_a, rounds=2, first=first)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        tiny = first[:4]   # a first pass that found almost nothing returns it as is
        assert np.array_equal(_refine(kind, start, pts, nrm, prm, cos_a, first=tiny)[1], tiny)


def test_mixed_label_points_are_those_with_two_labels_in_their_cell_block():
    from perception.cloud import _mixed_label_points
    from perception.voxels import _voxel_grid
    rng = np.random.default_rng(13)
    for t in range(20):
        n = int(rng.integers(5, 1500))
        p = rng.uniform(0, rng.uniform(0.02, 0.5), (n, 3))
        lab = rng.integers(0, int(rng.integers(1, 4)), n) if t % 2 else (p[:, 0] > p[:, 0].mean()).astype(int)
        cell = float(rng.uniform(0.005, 0.05))
        lo, dims, uniq, inverse, _ = _voxel_grid(p, cell)
        ijk = np.stack(np.unravel_index(uniq[inverse], dims), axis=1)
        near = np.abs(ijk[:, None, :] - ijk[None, :, :]).max(axis=2) <= 1       # same block
        two = (near & (lab[:, None] != lab[None, :])).any(axis=0)              # a point of another label
        cell_of_two = np.zeros(len(uniq), bool)
        np.logical_or.at(cell_of_two, inverse, two)
        assert np.array_equal(_mixed_label_points(p, lab, cell), np.flatnonzero(cell_of_two[inverse]))


def test_tied_neighbours_make_normals_independent_of_the_tree_order():
    # A quantized surface (a tilted grid of depth steps): the 16th and the 17th
    # neighbours tie on many rows.  The tie-inclusive PCA takes the points within
    # the 16th distance, the same set whatever order the kd-tree was built in.
    from scipy.spatial import cKDTree
    from perception.cloud_normals import _tied_knn_pca
    g = np.arange(40) * 0.004
    x, y = np.meshgrid(g, g)
    p = np.column_stack([x.ravel(), y.ravel(), np.round((1.0 + 0.3 * x.ravel()) / 0.002) * 0.002])
    k = 16
    lam0, v0, d0, _ = _tied_knn_pca(cKDTree(p), p, p, k)
    d_all = np.linalg.norm(p[:, None] - p[None], axis=2)
    dk = np.sort(d_all, axis=1)[:, k - 1]
    assert np.mean(np.sort(d_all, axis=1)[:, k] <= dk * (1 + 1e-9)) > 0.2  # ties are common here
    for perm_seed in (1, 2):
        perm = np.random.default_rng(perm_seed).permutation(len(p))
        lam1, v1, d1, _ = _tied_knn_pca(cKDTree(p[perm], leafsize=4), p[perm], p, k)
        assert np.allclose(lam1, lam0, rtol=1e-9, atol=1e-18)
        assert np.all(np.abs(np.einsum("ij,ij->i", v0, v1)) > 1 - 1e-9)
        assert np.allclose(d1, d0)
    # brute force: the covariance of every point within the k-th distance
    for i in (0, 41, 500, 1599):
        nb = p[d_all[i] <= dk[i] * (1 + 1e-9)]
        w, e = np.linalg.eigh(np.cov(nb.T, bias=True))
        assert np.isclose(lam0[i], w[0], rtol=1e-6, atol=1e-15)
        assert abs(float(e[:, 0] @ v0[i])) > 1 - 1e-6


def test_tied_neighbourhood_pca_is_the_same_to_the_last_bit_for_any_tree_and_bound():
    # Equidistant neighbours are summed in index order, so another kd-tree build (leaf
    # size, compaction) or a distance bound on the query (rows beyond it are queried
    # again) gives the same normals bit for bit, not only to rounding.
    from scipy.spatial import cKDTree
    from perception.cloud_normals import _canonical_ties, _tied_knn_pca
    g = np.arange(40) * 0.004
    x, y = np.meshgrid(g, g)
    p = np.column_stack([x.ravel(), y.ravel(), np.round((1.0 + 0.3 * x.ravel()) / 0.002) * 0.002])
    k = 16
    lam0, v0, d0, nb0 = _tied_knn_pca(cKDTree(p, balanced_tree=False, compact_nodes=False), p, p, k)
    eq = d0[:, 1:] == d0[:, :-1]
    assert eq.any(axis=1).mean() > 0.5  # equidistant neighbours inside most rows
    assert np.all(~eq | (nb0[:, 1:] > nb0[:, :-1]))  # ... in ascending index order
    d_all = np.sort(np.linalg.norm(p[:, None] - p[None], axis=2), axis=1)
    untied = d_all[:, k] > d_all[:, k - 1] * (1 + 1e-9)
    assert 0.02 < untied.mean() < 0.5  # most rows tie at the k-th here
    bound = float(np.median(d0[:, -1]))
    for tree, b in ((cKDTree(p), None), (cKDTree(p, leafsize=4), bound), (cKDTree(p, leafsize=3), 1e-9),
                    (cKDTree(p, balanced_tree=False), bound * 2)):
        lam1, v1, d1, nb1 = _tied_knn_pca(tree, p, p, k, bound_m=b)
        assert np.array_equal(lam1, lam0) and np.array_equal(v1, v0)
        assert np.array_equal(d1, d0)
        assert np.array_equal(nb1[untied], nb0[untied])  # (which of the k-th's equals: any)
    # the tie sort itself: by distance, then index
    rng = np.random.default_rng(0)
    for _ in range(50):
        kk = int(rng.integers(2, 30))
        dist = np.sort(rng.integers(0, 5, (40, kk)).astype(float), axis=1)
        nb = rng.integers(0, 99, (40, kk))
        ref = np.take_along_axis(nb, np.lexsort((nb, dist), axis=-1), 1)
        _canonical_ties(dist, nb)
        assert np.array_equal(nb, ref)


def test_detection_does_not_depend_on_the_point_order(scene):
    pts = scene[0] if isinstance(scene, tuple) else scene
    pts = np.asarray(pts, float).reshape(-1, 3)
    a = detect_shapes(pts, seed=2)
    perm = np.random.default_rng(5).permutation(len(pts))
    b = detect_shapes(pts[perm], seed=2)
    assert [s.kind for s in a.shapes] == [s.kind for s in b.shapes]
    assert np.array_equal(a.labels[perm], b.labels)
    for sa, sb in zip(a.shapes, b.shapes):
        assert np.array_equal(np.sort(perm[sb.indices]), sa.indices)
        assert np.allclose(sa.params, sb.params, rtol=1e-9, atol=1e-12)


def test_count_compatible_prescaled_products_are_the_scaled_products():
    # count_compatible takes (+-2 p).c for +-2 (p.c): a power of two scales every product
    # and sum exactly, so the counts are those of the scaled product to the last bit
    rng = np.random.default_rng(14)
    for m, c in ((1, 1), (7, 3), (3000, 48), (375, 150)):
        p = rng.normal([0, 0, 1], 0.3, (m, 3))
        q = rng.normal([0, 0, 1], 0.3, (c, 3))
        for f in (-2.0, 2.0):
            assert np.array_equal(S._outer3(p * f, q), f * S._outer3(p, q))


def test_larger_subset_only_for_candidates_near_the_best_finds_the_same_shapes(scene, monkeypatch):
    # Candidates whose small-subset interval misses the best one's skip the larger subset
    # (they enter the pool with the small subset's estimate); scoring every ranked
    # candidate on it (sigmas = inf) finds the same shapes.
    import perception.ransac as R
    pts = scene[0]
    a = detect_shapes(pts, seed=3)
    monkeypatch.setattr(R, "_REFINE_SIGMAS", float("inf"))
    b = detect_shapes(pts, seed=3)
    assert sorted(s.kind for s in a.shapes) == sorted(s.kind for s in b.shapes)
    for sa in a.shapes:
        sb = min((s for s in b.shapes if s.kind == sa.kind),
                 key=lambda s: float(np.abs(s.params - sa.params).sum()))
        assert np.allclose(sa.params, sb.params, atol=2e-3)
        assert abs(sa.n_points - sb.n_points) <= 0.02 * sb.n_points


def test_count_compatible_planes_are_the_points_by_candidates_products():
    # count_compatible scores planes in (candidates, points) layout (a group of one
    # candidate, or one point, in the (points, candidates) layout): each product is the
    # (M, C) einsum's to the bit, so the counts are those of its definition at any size
    rng = np.random.default_rng(21)
    for t in range(300):
        m, c = int(rng.integers(1, 3000 if t % 3 else 12)), int(rng.integers(1, 200 if t % 2 else 5))
        p = rng.normal([0, 0, 1], rng.uniform(0.01, 0.5), (m, 3))
        n = rng.normal(size=(m, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        q = rng.normal(size=(c, 4))
        q[:, :3] /= np.linalg.norm(q[:, :3], axis=1, keepdims=True)
        q[:, 3] = -(q[:, :3] @ p[int(rng.integers(m))])  # through a point: non-zero counts
        eps, cos_a = float(rng.uniform(0.002, 0.05)), float(rng.uniform(0.3, 0.95))
        d = np.abs(S._outer3(p, q[:, :3]) + q[:, 3])
        ref = np.count_nonzero((d < eps) & (np.abs(S._outer3(n, q[:, :3])) >= cos_a), axis=0)
        for chunk in (1, 2 * m, 32_768):
            assert np.array_equal(S.count_compatible("plane", q, p, n, eps, cos_a, chunk=chunk), ref)
        if m >= 2 and c >= 2:  # the (C, M) products themselves
            pt = np.ascontiguousarray(p.T)
            assert np.array_equal(np.einsum("kj,ji->ki", q[:, :3], pt), S._outer3(p, q[:, :3]).T)


def test_refine_of_a_plane_stops_at_convergence_with_the_full_rounds_result(scene):
    # _refine ends a plane's rounds when the component is the one its last fit was on:
    # the remaining rounds (written out here) would give the same bits
    from perception.ransac import _refine
    pts, det, _ = scene
    nrm, prm = det.normals, det.params
    cos_a = math.cos(math.radians(prm.alpha_deg))
    eps = prm.epsilon_m

    def full(params, rounds):  # _refine's rounds without the early stop
        lsq, fitted, comp = None, None, None
        for it in range(rounds + 1):
            dist, cosang = S.residuals("plane", params, pts, nrm)
            inl = np.flatnonzero((np.abs(dist) < eps) & (cosang >= cos_a))
            uv, period = S.domain_coords("plane", params, pts[inl])
            comp = inl[S.largest_component(uv, prm.beta_m, period)]
            if it == rounds:
                break
            lsq, fitted = S.fit_plane(pts[comp]), comp
            params = lsq.params
        return params, comp, lsq, fitted
    stopped = 0
    for sh in det.shapes:
        if sh.kind != "plane":
            continue
        for rounds in (1, 2, 4):
            start = sh.params + np.r_[0.01, -0.01, 0.0, 0.002]
            start[:3] /= np.linalg.norm(start[:3])
            a = full(start, rounds)
            b = _refine("plane", start, pts, nrm, prm, cos_a, rounds=rounds)
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
            assert np.array_equal(a[2].params, b[2].params) and a[2].rms_m == b[2].rms_m
            assert np.array_equal(a[3], b[3])
            stopped += np.array_equal(b[1], b[3])
    assert stopped > 0  # some refinements converged (and stopped early)


def test_detection_planes_are_the_least_squares_of_their_points(scene):
    # _make_shape takes the refinement's last fit for a plane on the same points: the
    # shape is fit_plane of its points all the same
    import perception.ransac as R
    pts, det, _ = scene
    nrm, prm = det.normals, det.params
    shapes, _ = R._detect(pts, nrm, prm)
    assert any(s.kind == "plane" for s in shapes)
    for s in shapes:
        if s.kind == "plane":
            lsq = S.fit_plane(pts[s.indices])
            assert np.array_equal(s.params, lsq.params) and s.rms_m == lsq.rms_m


def test_largest_component_does_not_depend_on_the_coordinates_layout():
    # largest_component reads the two coordinates as contiguous rows of a transposed copy:
    # (M, 2) rows, columns of a wider array, Fortran order and float32 give the same masks
    # as the plain rows of the same values (and the periodic seam joins as before)
    rng = np.random.default_rng(23)
    for t in range(40):
        m = int(rng.integers(1, 3000))
        uv = np.concatenate([rng.uniform(0, 0.1, (m // 2, 2)), rng.uniform(0.3, 0.35, (m - m // 2, 2))])
        wide = np.zeros((m, 5))
        wide[:, 1], wide[:, 3] = uv[:, 0], uv[:, 1]
        for period in (None, 0.4):
            ref = S.largest_component(uv, 0.01, period)
            assert ref.dtype == bool and ref.shape == (m,) and ref.any()
            assert np.array_equal(S.largest_component(wide[:, 1::2], 0.01, period), ref)
            assert np.array_equal(S.largest_component(np.asfortranarray(uv), 0.01, period), ref)
            u32 = uv.astype(np.float32)
            assert np.array_equal(S.largest_component(u32, 0.01, period),
                                  S.largest_component(np.ascontiguousarray(u32), 0.01, period))
    # the larger of two separated patches: 2000 points against 1000
    a = np.concatenate([rng.uniform(0, 0.1, (2000, 2)), rng.uniform(0.5, 0.55, (1000, 2))])
    mask = S.largest_component(a, 0.01)
    assert mask[:2000].all() and not mask[2000:].any()


def test_row_norms_are_numpys_norms_to_the_bit():
    from perception.points import _row_norms
    rng = np.random.default_rng(24)
    for t in range(300):
        m = int(rng.integers(0, 5000))
        a = rng.normal(size=(m, 3)) * rng.uniform(1e-3, 1e3) + rng.normal(size=3)
        assert np.array_equal(_row_norms(a), np.linalg.norm(a, axis=1))
    for a in (rng.normal(size=(50, 3)).astype(np.float32), rng.normal(size=(50, 4)),
              np.asfortranarray(rng.normal(size=(50, 3))), rng.normal(size=(50, 6))[:, ::2]):
        assert np.array_equal(_row_norms(a), np.linalg.norm(a, axis=1))
    odd = np.array([[np.inf, 0, 0], [np.nan, 1, 0], [3, 4, 0]])
    assert np.array_equal(_row_norms(odd), np.linalg.norm(odd, axis=1), equal_nan=True)
