"""The fast paths of the segmentation give what their direct definitions give.

Each speed-up of perception.normals / edges / cluster / segment (integer thresholds,
run sums instead of bincounts, candidate boxes, shared channels, Grana's labelling)
is compared here with a plain implementation of the same definition, on seeded
random inputs with holes and borders, and on rendered scans.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.camera import KINECT_V1
from perception.cluster import cluster_normals, nearest_center
from perception.edges import (DIRECTIONS, _cc_stats, depth_edges, edge_score, label_edges,
                              normal_edges, remove_specks)
from perception.normals import (_normals_channels, depth_jump_threshold_m, effective_sigma_m,
                                estimate_normals)
from perception.regions import _label_index, _moments
from perception.segment import segment_depth
from perception.sensor import KINECT_V1_NOISE, quantisation_step_m
from perception.synth import SynthObject, random_scene, render_scene
from tests._reference import _blob_labels, _free_yx, _label_sums, _nearest_whole_image
import perception.completeness as completeness_mod
import perception.merge as merge_mod
import perception.growth as growth_mod
import perception.objects as objects_mod
import perception.regions as regions_mod


def _unit_normals(rng, shape, missing=0.1):
    n = rng.normal(size=shape + (3,)).astype(np.float32)
    n[..., 2] = -np.abs(n[..., 2]) - 0.5
    n = np.stack([cv2.GaussianBlur(n[..., i], (0, 0), 1.5) for i in range(3)], -1)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n[rng.random(shape) < missing] = np.nan
    return n


@pytest.fixture(scope="module")
def box_scan():
    return render_scene([SynthObject("box", (0.3, 0.2, 0.1), yaw_deg=10.0)], distance_m=1.0,
                        noise="kinect", seed=0)


# --------------------------------------------------------------------------- segment sums
@pytest.mark.parametrize("step", [1, 3])
def test_moments_match_bincount_definition(step):
    rng = np.random.default_rng(3)
    lab = _blob_labels(rng, (97, 131), 7).reshape(-1)
    chans = tuple(rng.normal(1.0, 0.3, lab.size).astype(np.float32) for _ in range(3))
    k = 9                                  # two labels without pixels
    cnt, s, so = _moments(lab, chans, k, step)
    ls = lab[::step]
    c = [ch[::step].astype(np.float64) for ch in chans]
    m = ls >= 0
    want_cnt = np.bincount(ls[m], minlength=k)
    want_s = np.stack([np.bincount(ls[m], c[i][m], minlength=k) for i in range(3)], 1)
    want_so = np.array([[np.bincount(ls[m], (c[i] * c[j])[m], minlength=k) for j in range(3)]
                        for i in range(3)]).transpose(2, 0, 1)
    assert np.array_equal(cnt, want_cnt)
    assert np.allclose(s, want_s, rtol=1e-12, atol=1e-9)
    assert np.allclose(so, want_so, rtol=1e-12, atol=1e-9)


def test_moments_and_label_sums_of_empty_and_all_missing():
    chans = tuple(np.ones(10, np.float32) for _ in range(3))
    cnt, s, so = _moments(np.full(10, -1, np.int32), chans, 2)
    assert cnt.tolist() == [0, 0] and not s.any() and not so.any()
    assert _moments(np.zeros(0, np.int32), tuple(np.zeros(0, np.float32) for _ in range(3)),
                    3)[0].tolist() == [0, 0, 0]
    cnt, tot = _label_sums(np.array([2, 2, -1, 0, 2], np.int32), np.arange(5.0), 4)
    assert cnt.tolist() == [1, 0, 3, 0] and tot.tolist() == [3.0, 0.0, 5.0, 0.0]


@pytest.mark.parametrize("k,missing", [(7, 0.15), (1, 0.0), (40, 0.5)])
def test_label_index_matches_stable_argsort(k, missing):
    rng = np.random.default_rng(11 + k)
    lab = _blob_labels(rng, (61, 83), k, missing=missing)
    if k > 2:
        lab[lab == k - 1] = -1                 # a label without pixels
    flat = lab.reshape(-1)
    want = np.argsort(flat, kind="stable")
    want_starts = np.searchsorted(flat[want], np.arange(k + 1))
    order, starts = _label_index(lab, k)
    assert starts[0] == 0 and starts[-1] == np.count_nonzero(flat >= 0)
    for r in range(k):
        assert np.array_equal(order[starts[r]:starts[r + 1]],
                              want[want_starts[r]:want_starts[r + 1]]), r


def test_label_index_of_empty_and_all_missing():
    order, starts = _label_index(np.full((3, 4), -1, np.int32), 2)
    assert len(order) == 0 and starts.tolist() == [0, 0, 0]
    order, starts = _label_index(np.zeros(0, np.int32), 3)
    assert len(order) == 0 and starts.tolist() == [0, 0, 0, 0]
    order, starts = _label_index(np.array([1, 1, 0, -1, 1, 0], np.int32), 3)
    assert starts.tolist() == [0, 2, 5, 5]
    assert order[:2].tolist() == [2, 5] and order[2:5].tolist() == [0, 1, 4]


# --------------------------------------------------------------------------- edges
@pytest.mark.parametrize("steps,stride", [(1, 1), (2, 2), (3, 1), (3, 3), (4, 2)])
@pytest.mark.parametrize("tau", [0.85, 0.5, 0.97, -0.2])
def test_normal_edges_integer_threshold_equals_float_score(steps, stride, tau):
    rng = np.random.default_rng(steps * 10 + stride)
    n = _unit_normals(rng, (41, 57))
    n[:, :5] = np.nan                                # a missing band at the border
    score = edge_score(n, steps, stride)
    e = normal_edges(n, tau, steps, stride=stride)
    assert np.array_equal(e, score < np.float32(tau))
    e2, s2 = normal_edges(n, tau, steps, return_score=True, stride=stride)
    assert np.array_equal(e2, e) and np.array_equal(s2, score, equal_nan=True)


def _depth_edges_direct(z, focal, k_sigma=3.0, max_step=2):
    """Depth-jump edges straight from the definition (every pair, threshold at the nearer)."""
    z = np.asarray(z, np.float32)
    h, w = z.shape
    valid = np.isfinite(z) & (z > 0)
    out = np.zeros((h, w), bool)
    for step in range(1, max_step + 1):
        for dy, dx in DIRECTIONS:
            oy, ox = step * dy, step * dx
            dist = step * (2 ** 0.5 if dy and dx else 1.0)
            ay = slice(max(0, -oy), h - max(0, oy))
            by = slice(max(0, oy), h - max(0, -oy))
            ax = slice(max(0, -ox), w - max(0, ox))
            bx = slice(max(0, ox), w - max(0, -ox))
            za, zb = z[ay, ax], z[by, bx]
            ok = valid[ay, ax] & valid[by, bx]
            near = np.where(ok, np.minimum(za, zb), np.float32(1.0))
            thr = depth_jump_threshold_m(near, dist, focal, KINECT_V1_NOISE, k_sigma)
            jump = ok & (np.abs(za - zb) > thr)
            out[ay, ax] |= jump
            out[by, bx] |= jump
    return out


@pytest.mark.parametrize("seed", [1000, 1001, 1003])
def test_depth_edges_candidate_box_equals_definition(seed):
    scan = random_scene(seed, n_objects=1 + 2 * (seed % 2), distance_m=(0.7, 1.5),
                        noise="kinect")
    z = scan.depth_m.copy()
    z[:40, :90] = np.nan                              # a hole next to the border
    for max_step in (1, 2):
        got = depth_edges(z, KINECT_V1.fx, max_step_px=max_step)
        want = _depth_edges_direct(z, KINECT_V1.fx, max_step=max_step)
        assert np.array_equal(got, want)


def test_depth_edges_far_jump_outside_the_object_box():
    # a step far from the nearest depth (where the smallest threshold is lowest) is found
    z = np.full((60, 80), 0.8, np.float32)
    z[:, 60:] = 2.5
    z[5:15, 5:15] = 0.6
    got = depth_edges(z, 525.0)
    assert np.array_equal(got, _depth_edges_direct(z, 525.0))
    assert got[:, 59].all() and got[:, 60].all()


def _label_edges_direct(lab, centers, tau, steps):
    h, w = lab.shape
    k = len(centers)
    nimg = np.where((lab >= 0)[..., None], centers[np.maximum(lab, 0)], np.nan)
    best = np.full((h, w), np.inf)
    for dy, dx in DIRECTIONS:
        for sgn in (1, -1):
            acc = np.zeros((h, w))
            for i in range(1, steps + 1):
                oy, ox = sgn * i * dy, sgn * i * dx
                nb = np.full((h, w, 3), np.nan)
                ys, yd = slice(max(0, oy), h + min(0, oy)), slice(max(0, -oy), h + min(0, -oy))
                xs, xd = slice(max(0, ox), w + min(0, ox)), slice(max(0, -ox), w + min(0, -ox))
                nb[yd, xd] = nimg[ys, xs]
                d = np.einsum("ijk,ijk->ij", nimg, nb)
                acc += np.where(np.isnan(d), 1.0, d)
            best = np.minimum(best, acc / steps)
    return (best < tau) & (lab >= 0) & (k >= 2)


@pytest.mark.parametrize("k", [2, 5, 300])
@pytest.mark.parametrize("steps", [1, 3])
def test_label_edges_equal_definition(k, steps):
    rng = np.random.default_rng(k + steps)
    lab = _blob_labels(rng, (48, 64), k, sigma=3.0)
    c = rng.normal(size=(k, 3))
    c /= np.linalg.norm(c, axis=1)[:, None]
    assert np.array_equal(label_edges(lab, c, 0.85, steps), _label_edges_direct(lab, c, 0.85,
                                                                                 steps))


def test_grana_components_number_like_opencv_default():
    rng = np.random.default_rng(7)
    for _ in range(20):
        img = (cv2.GaussianBlur(rng.random((90, 120)).astype(np.float32), (0, 0),
                                rng.uniform(0.7, 3.0)) > 0.5).astype(np.uint8)
        n0, l0, s0, _ = cv2.connectedComponentsWithStats(img, 8, cv2.CV_32S)
        n1, l1, s1, _ = _cc_stats(img, 8)
        assert n0 == n1 and np.array_equal(l0, l1) and np.array_equal(s0, s1)


def test_remove_specks_equals_full_image_components():
    rng = np.random.default_rng(11)
    e = np.zeros((80, 100), bool)
    e[20:60, 30:70] = rng.random((40, 40)) < 0.3
    e[40, 35:65] = True
    n, lab, st, _ = cv2.connectedComponentsWithStats(e.view(np.uint8), 8, cv2.CV_32S)
    for area in (2, 5, 20):
        keep = st[:, cv2.CC_STAT_AREA] >= area
        keep[0] = False
        assert np.array_equal(remove_specks(e, area), keep[lab])


# --------------------------------------------------------------------------- normals, noise
def test_effective_sigma_head_on_fast_path_is_the_model():
    z = np.random.default_rng(0).uniform(0.0, 6.0, 500).astype(np.float32)
    for focal in (525.0, 580.0):
        want = np.sqrt(np.asarray(KINECT_V1_NOISE.sigma_z(z), np.float64) ** 2
                       + np.asarray(quantisation_step_m(z, focal), np.float64) ** 2 / 12.0)
        assert np.array_equal(effective_sigma_m(z, focal), want)
        scalar = np.sqrt(KINECT_V1_NOISE.sigma_z(1.2) ** 2
                         + quantisation_step_m(1.2, focal) ** 2 / 12.0)
        assert effective_sigma_m(1.2, focal) == float(scalar)


def test_normal_channels_match_estimate_normals(box_scan):
    cloud = box_scan.cloud()
    z = np.ascontiguousarray(cloud[..., 2])
    valid = np.isfinite(z) & (z > 0)
    n, info, ch = _normals_channels(cloud, box_scan.intrinsics, KINECT_V1_NOISE, 5, None, None,
                                    6.0, z=z, valid=valid)
    ref, ref_info = estimate_normals(cloud, box_scan.intrinsics, return_info=True)
    assert info == ref_info
    assert np.allclose(n, ref, atol=1e-5, equal_nan=True)
    assert all(np.array_equal(c, s, equal_nan=True) for c, s in zip(ch, cv2.split(n)))


def test_clustering_with_channels_equals_without(box_scan):
    n = estimate_normals(box_scan.cloud(), box_scan.intrinsics)
    mask = np.isfinite(n[..., 0]) & ~normal_edges(n, stride=3)
    ch = tuple(np.ascontiguousarray(c) for c in cv2.split(n))
    a = cluster_normals(n, mask, seed=0)
    b = cluster_normals(n, mask, seed=0, channels=ch)
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.counts, b.counts)
    assert np.array_equal(a.centers, b.centers) and a.noise_deg == b.noise_deg
    assert np.array_equal(a.counts, np.bincount(a.labels[a.labels >= 0], minlength=len(a.counts)))
    direct = np.argmax(np.nan_to_num(n.reshape(-1, 3)) @ a.centers.T, axis=1)
    got = nearest_center(n, a.centers, ch).reshape(-1)
    have = np.isfinite(n[..., 0]).reshape(-1)
    # the lookup table is within its 0.008 resolution of the direct argmax
    assert np.mean(got[have] == direct[have]) > 0.999 and (got[~have] == -1).all()
    assert all(np.array_equal(c, s, equal_nan=True) for c, s in zip(ch, cv2.split(n)))


def test_segmentation_unchanged_by_stage_clock(box_scan):
    import time
    import perception.segment as seg_mod
    a = segment_depth(box_scan.cloud(), box_scan.intrinsics, params={"outlines": False})
    seg_mod._STAGE_CLOCK = time.process_time
    try:
        b = segment_depth(box_scan.cloud(), box_scan.intrinsics, params={"outlines": False})
    finally:
        seg_mod._STAGE_CLOCK = time.perf_counter
    assert np.array_equal(a.maps["labels"], b.maps["labels"])
    assert all(v >= 0 for v in b.timings_ms.values())


def test_batched_planes_equal_one_by_one():
    from perception.planes import plane_from_moments, planes_from_moments
    rng = np.random.default_rng(5)
    lab = _blob_labels(rng, (60, 80), 6).reshape(-1)
    xyz = rng.normal(0.0, 0.2, (lab.size, 3)) + (0.0, 0.0, 1.2)
    xyz[:, 2] += 0.3 * xyz[:, 0]
    chans = tuple(np.ascontiguousarray(xyz[:, i], np.float32) for i in range(3))
    cnt, s, so = _moments(lab, chans, 8)
    cnt[1] = 2                                          # too few points: None
    got = planes_from_moments(cnt, s, so)
    for i in range(8):
        want = plane_from_moments(int(cnt[i]), s[i], so[i]) if cnt[i] >= 3 else None
        if want is None:
            assert got[i] is None
            continue
        assert np.array_equal(got[i].normal, want.normal)
        assert got[i].offset_m == want.offset_m and got[i].rms_m == want.rms_m
        assert np.array_equal(got[i].centroid_m, want.centroid_m)
        assert got[i].n_points == want.n_points


@pytest.mark.parametrize("stride", [1, 3])
def test_normal_edges_with_channels_equal_without(stride):
    rng = np.random.default_rng(stride)
    n = _unit_normals(rng, (50, 70))
    n[:3] = np.nan
    ch = tuple(np.ascontiguousarray(c) for c in cv2.split(n))
    assert np.array_equal(normal_edges(n, stride=stride, channels=ch),
                          normal_edges(n, stride=stride))
    assert all(np.array_equal(c, s, equal_nan=True) for c, s in zip(ch, cv2.split(n)))


@pytest.mark.parametrize("k", [1, 2, 7, 16])
def test_argmax_dot_equals_blas_argmax(k):
    from perception.cluster import _argmax_dot
    rng = np.random.default_rng(k)
    x = rng.normal(size=(5000, 3))
    c = rng.normal(size=(k, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    got = _argmax_dot(tuple(np.ascontiguousarray(x[:, i]) for i in range(3)), c)
    assert got.dtype == np.int32
    assert np.array_equal(got, np.argmax(x @ c.T, axis=1))
    # ties go to the first centre, as with argmax
    twin = np.vstack([c, c])
    assert np.array_equal(_argmax_dot(tuple(x.T), twin), got)


def test_cylinder_clustering_spawns_no_blas_threads():
    """Clustering a curved scan (K = 7) costs no CPU in other threads (BLAS workers)."""
    import os
    if not os.path.isdir("/proc/self/task"):
        pytest.skip("needs Linux /proc")
    # other threads (idle ones that earlier tests left, e.g. tqdm's monitor) are allowed:
    # only the CPU they burn while clustering counts
    sc = render_scene([SynthObject("cylinder", (0.08, 0.2))], distance_m=1.0, seed=2)
    n = estimate_normals(sc.cloud(), sc.intrinsics)
    mask = np.isfinite(n[..., 0]) & ~normal_edges(n, stride=3)

    def other_ticks():
        me, tot = str(os.getpid()), 0
        for t in os.listdir("/proc/self/task"):
            if t != me:
                with open(f"/proc/self/task/{t}/stat") as f:
                    fl = f.read().rsplit(")", 1)[1].split()
                tot += int(fl[11]) + int(fl[12])
        return tot
    cluster_normals(n, mask, seed=0)
    before = other_ticks()
    for _ in range(5):
        cl = cluster_normals(n, mask, seed=0)
    assert len(cl.centers) >= 3
    # clock ticks (10 ms): BLAS workers would burn about 30 ms per call, 15 ticks over the
    # five calls; other idle threads of the test process (left by earlier tests) woke for
    # 2 ticks once in CI, so a few ticks are allowed
    assert other_ticks() - before <= 4


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ransac_best_equals_one_trial_at_a_time(seed):
    from perception.growth import _ransac_best
    rng = np.random.default_rng(seed)
    n = 1500
    pts = rng.normal(scale=0.05, size=(n, 3))
    pts[: n // 2, 2] = 1.0 + 0.001 * rng.normal(size=n // 2)     # half on a plane z = 1
    pts[n // 2: n // 2 + 5] = pts[0]                             # duplicates: degenerate triples
    rest = rng.random(n) > 0.2
    cand = np.flatnonzero(rest)
    tol = 0.003

    def loop(r):
        best, best_n = None, 0
        for _t in range(40):
            a, b, c3 = pts[r.choice(cand, 3, replace=False)]
            nrm = np.cross(b - a, c3 - a)
            nn = np.linalg.norm(nrm)
            if nn < 1e-12:
                continue
            nrm /= nn
            inl = rest & (np.abs((pts - a) @ nrm) <= tol)
            k = int(inl.sum())
            if k > best_n:
                best, best_n = inl, k
        return best, best_n
    r1, r2 = np.random.default_rng(seed + 10), np.random.default_rng(seed + 10)
    want, want_n = loop(r1)
    got, got_n = _ransac_best(pts, rest, cand, tol, r2, 40)
    assert got_n == want_n > 0 and np.array_equal(got, want)
    assert r1.integers(1 << 30) == r2.integers(1 << 30)        # the same draws were used


@pytest.mark.parametrize("seed, block, cols", [(3, 1 << 16, 1 << 15), (4, 7000, 1 << 15),
                                              (5, 2000, 1 << 15), (6, 7000, 700),
                                              (7, 500, 700)])
def test_ransac_best_counts_every_trial_like_the_written_out_distances(seed, block, cols,
                                                                        monkeypatch):
    # the trials' counts (blocks of the matrix product: several trials per block, one
    # trial per block, the points in several column chunks) are those of
    # |(p - a) . n| <= tol trial by trial: the winner and its count are the loop's
    monkeypatch.setattr(growth_mod, "_RANSAC_BLOCK", block)
    monkeypatch.setattr(growth_mod, "_RANSAC_COLS", cols)
    rng = np.random.default_rng(seed)
    n = 2500
    pts = rng.normal(scale=0.05, size=(n, 3)) + np.array([0.1, -0.2, 1.2])
    pts[: n // 3, 2] = 1.2 + 0.002 * rng.normal(size=n // 3)      # a third on a plane
    pts[n // 3: 2 * n // 3, 0] = 0.1 + 0.002 * rng.normal(size=n // 3)   # and another
    rest = rng.random(n) > 0.3
    cand = np.flatnonzero(rng.random(n) > 0.1)
    tol = 0.004
    tri = pts[cand[growth_mod._choice3(np.random.default_rng(seed), len(cand), 40)]]
    want = []
    for a, b, c in tri:
        nrm = np.cross(b - a, c - a)
        nrm /= np.linalg.norm(nrm)
        want.append(int((rest & (np.abs((pts - a) @ nrm) <= tol)).sum()))
    best, best_n = growth_mod._ransac_best(pts, rest, cand, tol, np.random.default_rng(seed), 40)
    t = int(np.argmax(want))
    assert best_n == want[t] > n // 10
    a, b, c = tri[t]
    nrm = np.cross(b - a, c - a)
    nrm /= np.linalg.norm(nrm)
    assert np.array_equal(best, rest & (np.abs((pts - a) @ nrm) <= tol))


@pytest.mark.parametrize("seed", [0, 1])
def test_pair_counts_equal_unique_and_bincount(seed):
    from perception.adjacency import _pair_counts
    rng = np.random.default_rng(seed)
    lo = rng.integers(0, 300, 20000)
    keys = lo * (1 << 31) + lo + rng.integers(1, 9, 20000)
    smooth = rng.random(20000) < 0.3
    uk, inv = np.unique(keys, return_inverse=True)
    got = _pair_counts(keys, smooth)
    assert np.array_equal(got[0], uk)
    assert np.array_equal(got[1], np.bincount(inv))
    assert np.array_equal(got[2], np.bincount(inv, smooth.astype(float)).astype(np.int64))
    empty = _pair_counts(keys[:0], smooth[:0])
    assert all(len(e) == 0 for e in empty)


def test_holes_keep_table_gives_the_big_holes():
    from perception.completeness import _holes
    from perception.regions import _depth_median
    from perception.segment import SegmentParams
    rng = np.random.default_rng(5)
    valid = rng.random((120, 160)) > 0.02                  # single-pixel dropouts
    valid[30:50, 40:70] = False                            # a big hole
    valid[90:93, 10:12] = False                            # a small one (6 px)
    z = np.where(valid, 1.0, np.nan).astype(np.float32)
    lab, stats, keep, rings = _holes(valid, 525.0, _depth_median(z), SegmentParams())
    img = keep[lab]
    assert rings == {}                                     # filled by _complete, per scan
    big = img[40, 50]
    assert big > 0 and np.array_equal(img == big, ~valid & (lab == lab[40, 50]))
    assert img[91, 11] == 0 and np.count_nonzero(img) == np.count_nonzero(lab == lab[40, 50]) >= 600
    # the hole image as a full-image lookup gave it: big holes keep their label
    n, lab2, st2, _ = cv2.connectedComponentsWithStats((~valid).astype(np.uint8), 8, cv2.CV_32S)
    dropout = max((0.5 * 0.02 * 525.0 / 1.0) ** 2, 9.0)
    want = np.where(st2[lab2, cv2.CC_STAT_AREA] > dropout, lab2, 0)
    want[lab2 == 0] = 0
    assert np.array_equal(img > 0, want > 0)


@pytest.mark.parametrize("fill", [0.0, -0.0, 1.0, 1e4, np.nan])
def test_where_f32_gives_np_where_bits(fill):
    from perception.normals import _where_f32
    rng = np.random.default_rng(9)
    a = rng.normal(1.0, 0.5, (70, 90)).astype(np.float32)
    a[rng.random(a.shape) < 0.1] = np.nan
    a[rng.random(a.shape) < 0.05] = -0.0
    mask = rng.random(a.shape) < 0.7
    for arr, m in ((a, mask), (a[3:-4, 5:-2], mask[3:-4, 5:-2])):    # contiguous and views
        got = _where_f32(m, arr, fill)
        want = np.where(m, arr, np.float32(fill))
        assert got.dtype == np.float32 and got.shape == want.shape
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32))


@pytest.mark.parametrize("n", [1, 20, 255, 256, 400])
@pytest.mark.parametrize("dt", [bool, np.int32, np.int64, np.float32])
def test_lookup_matches_numpy_indexing(n, dt):
    from perception.edges import _lookup
    rng = np.random.default_rng(n)
    lab = rng.integers(-1, n, (47, 53)).astype(np.int32)      # -1 reads the last entry
    table = rng.normal(0, 100, n + 1).astype(dt)
    got = _lookup(table, lab)
    want = table[lab]
    assert got.dtype == want.dtype and got.shape == lab.shape
    assert np.array_equal(got, want)


def test_normal_length_does_not_depend_on_array_addresses():
    # cv2.magnitude rounds its SIMD body and its unaligned head differently, so the
    # same normals came out a few ulp apart when malloc placed the temporaries
    # elsewhere; _norm3 rounds every element alike wherever the arrays lie
    from perception.normals import _norm3
    rng = np.random.default_rng(4)
    n = 4099
    base = [rng.normal(0, 1, n + 8).astype(np.float32) for _ in range(3)]
    want = None
    for off in range(8):                     # 0..28 bytes past the allocation
        x, y, z = (np.ascontiguousarray(b[:n]) for b in base)
        shifted = []
        for c in (x, y, z):
            buf = np.empty(n + 8, np.float32)
            v = buf[off:off + n]
            v[...] = c
            shifted.append(v)
        got = _norm3(*shifted)
        ref = np.sqrt(x * x + y * y + z * z)
        assert np.array_equal(got.view(np.uint32), ref.view(np.uint32))
        if want is None:
            want = got.copy()
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32)), off


@pytest.mark.parametrize("k", [2, 5, 24, 130])
def test_nearest_center_remap_equals_table_gather(k):
    # An image is looked up by one remap of the (nx, ny) table, a flat list longer than
    # remap's 2^15 limit (and k >= 128) by the gather: the labels must be identical,
    # missing normals -1 and back-facing ones compared directly.
    rng = np.random.default_rng(k)
    v = rng.normal(size=(200, 300, 3)).astype(np.float32)
    v[:100, :, 2] = -np.abs(v[:100, :, 2])        # the rest faces either way
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    v[rng.random(v.shape[:2]) < 0.1] = np.nan
    v[0, :4] = [[-1, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0]]
    c = rng.normal(size=(k, 3))
    c[:, 2] = -np.abs(c[:, 2])
    c /= np.linalg.norm(c, axis=1)[:, None]
    img = nearest_center(v, c)
    flat = nearest_center(v.reshape(-1, 3), c)
    assert img.shape == v.shape[:2] and img.dtype == np.int32
    assert np.array_equal(img.reshape(-1), flat)
    have = np.isfinite(v[..., 0])
    assert (img[~have] == -1).all() and (img[have] >= 0).all() and (img < k).all()
    direct = np.argmax(np.nan_to_num(v.reshape(-1, 3)) @ c.T, axis=1).reshape(v.shape[:2])
    back = v[..., 2] > 0
    assert back.sum() > 1000 and np.array_equal(img[back], direct[back])
    # elsewhere the table (0.008 cells; coarser in nz near the rim) mostly agrees
    assert np.mean(img[have] == direct[have]) > 0.95


def test_noise_median_equals_numpy_median():
    from perception.cluster import _median_finite
    rng = np.random.default_rng(3)
    for n in list(range(1, 40)) + [1000, 1001, 61234, 61235]:
        d = (1.0 - np.abs(rng.normal(0.0, 0.01, n))).astype(np.float32)
        if n % 3 == 0:
            d = np.round(d, 3).astype(np.float32)        # ties
        a, b = np.median(d), _median_finite(d)
        assert a == b and type(a) is type(b)
        a64 = np.median(d.astype(np.float64))
        assert a64 == _median_finite(d.astype(np.float64))


def _adjacency_per_step(seg, chans, nchans, e_norm, focal, noise, gap_px):
    """:func:`perception.segment._adjacency`'s definition, one shift at a time on the image."""
    from perception.regions import _shift_pairs
    h, w = seg.shape
    X, Y, Z = chans
    NX, NY, NZ = (np.ascontiguousarray(c).reshape(-1) for c in nchans)
    ef, sf = e_norm.reshape(-1), seg.reshape(-1)
    flat = np.arange(h * w).reshape(h, w)
    k3 = np.float32(3.0 * np.sqrt(2.0))
    out: dict = {}
    for step in sorted({1, 2, max(2, gap_px // 2), gap_px}):
        for a, b, dist in _shift_pairs(seg, step):
            m = (seg[a] != seg[b]) & (seg[a] >= 0) & (seg[b] >= 0)
            ia, ib = flat[a][m], flat[b][m]
            dx, dy, dz = X[ib] - X[ia], Y[ib] - Y[ia], Z[ib] - Z[ia]
            za = Z[ia]
            tol = k3 * effective_sigma_m(za, focal, noise).astype(np.float32) \
                + np.float32(dist / focal) * za
            ca = np.abs(NX[ia] * dx + NY[ia] * dy + NZ[ia] * dz)
            cb = np.abs(NX[ib] * dx + NY[ib] * dy + NZ[ib] * dz)
            cont = np.maximum(ca, cb) <= tol
            ia, ib = ia[cont], ib[cont]
            sm = ~(ef[ia] | ef[ib])
            if step > 1:
                im = ia + int(np.sign(b[0].start - a[0].start)) * (step // 2) * w \
                    + int(np.sign(b[1].start - a[1].start)) * (step // 2)
                sm &= ~ef[im] & np.isfinite(NX[im])
            for x, y, s in zip(sf[ia], sf[ib], sm):
                key = (int(min(x, y)), int(max(x, y)))
                t, c = out.get(key, (0, 0))
                out[key] = (t + 1, c + int(s))
    return out


@pytest.mark.parametrize("scene", [0, 1])
def test_adjacency_batched_equals_per_step(scene, box_scan):
    """All shifts' pixel pairs tested in one pass give the per-shift loop's counts."""
    import perception.segment as seg_mod
    scan = box_scan if scene == 0 else random_scene(3, n_objects=3)
    got, args = [], []
    orig = seg_mod._adjacency

    def spy(*a, **k):
        args.append(a)
        got.append(orig(*a, **k))
        return got[-1]

    seg_mod._adjacency = spy             # segment_depth's name for it
    try:
        segment_depth(scan.cloud(), scan.intrinsics, params={"outlines": False})
    finally:
        seg_mod._adjacency = orig
    seg, chans, nchans, e_norm, focal, noise, gap = args[0][:7]
    want = _adjacency_per_step(seg, chans, nchans, e_norm, focal, noise, gap)
    assert len(want) >= 3 and got[0] == want


@pytest.mark.parametrize("seed", [0, 1])
def test_depth_edges_with_the_callers_valid_mask_equal_without(seed):
    rng = np.random.default_rng(seed)
    z = (1.0 + 0.2 * rng.random((90, 120))).astype(np.float32)
    z[30:50, 40:80] -= 0.3                                   # a step: jumps
    z[rng.random(z.shape) < 0.05] = np.nan
    z[:7] = np.nan                                           # a missing band: the box path
    z[60, 5] = 0.0                                           # missing as 0 (not NaN)
    valid = np.isfinite(z) & (z > 0)
    want = depth_edges(z, 525.0)
    assert want.any() and np.array_equal(depth_edges(z, 525.0, valid=valid), want)
    assert np.array_equal(depth_edges(z, 525.0, valid=valid, nan_only=False), want)
    assert np.array_equal(want, _depth_edges_direct(z, 525.0))
    # segment_depth's call: every missing pixel NaN, told so (nan_only=True)
    zn = np.where(valid, z, np.float32(np.nan))
    want_n = depth_edges(zn, 525.0)
    assert np.array_equal(want_n, _depth_edges_direct(zn, 525.0))
    for told in (True, False, None):
        assert np.array_equal(depth_edges(zn, 525.0, valid=valid, nan_only=told), want_n)


def test_depth_median_is_the_subsampled_median_and_keeps_nothing():
    import sys

    from perception.regions import _depth_median, _median_finite
    a = np.full((40, 40), 2.0, np.float32)
    a[::4, ::4][3:, 5:] = 7.0
    a[::4, ::4][:2] = np.nan
    assert _depth_median(a) == float(np.nanmedian(a[::4, ::4]))
    a[:] = 5.0                               # the same image changed: its new value
    assert _depth_median(a) == 5.0
    assert _depth_median(np.full((8, 8), np.nan, np.float32)) == _median_finite(np.zeros(0)) == 1.0
    assert not any(isinstance(v, dict) and k.isupper() and "MEDIAN" in k
                   for k, v in vars(sys.modules[_depth_median.__module__]).items())
    # (no module-level per-scan cache in the module that defines it)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nearest_segment_on_the_free_box_equals_whole_image(seed):
    """The distance transform on the box of the free pixels gives the whole image's answer."""
    from perception.growth import _nearest_segment
    rng = np.random.default_rng(seed)
    h, w = 120, 160
    seg = _blob_labels(rng, (h, w), 5, missing=0.3, sigma=4.0)
    valid = rng.random((h, w)) > 0.1
    if seed == 1:                      # free pixels only in a corner: a small box
        seg[seg < 0] = 0
        seg[90:100, 120:135] = -1
    if seed == 2:                      # free pixels along the image border
        seg[seg < 0] = 1
        seg[:, :3] = -1
        seg[-2:] = -1
    for max_px in (3.0, 7.5, 15.0):
        unl = seg < 0
        dist, lab = cv2.distanceTransformWithLabels(unl.view(np.uint8), cv2.DIST_L2, 3,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
        ci = np.flatnonzero((valid & unl & (dist <= max_px)).reshape(-1))
        near = seg.reshape(-1)[~unl.reshape(-1)][lab.reshape(-1)[ci] - 1]
        got_ci, got_near = _nearest_segment(seg, max_px, np.flatnonzero(valid & (seg < 0)))
        assert len(ci) > 0
        assert np.array_equal(got_ci, ci) and np.array_equal(got_near, near)
    assert len(_nearest_segment(np.zeros((8, 8), np.int32), 5.0, np.zeros(0, np.int64))[0]) == 0


def test_objects_reuse_the_label_index_of_curved_join(box_scan, monkeypatch):
    """When no curved join changed the labels, _objects takes _curved_join's label index
    (one computation per scan) and it is the index of the labels _objects gets."""
    import perception.segment as sm
    real = regions_mod._label_index
    calls = []

    def counting(labels, k):
        calls.append((labels, k))
        return real(labels, k)

    for caller in (merge_mod, objects_mod):       # _curved_join's and _objects' name for it
        monkeypatch.setattr(caller, "_label_index", counting)
    seen = []
    real_objects = sm._objects

    def spy(labels, regions, reg_planes, *args, label_index=None, **kw):
        seen.append((labels, len(reg_planes), label_index))
        return real_objects(labels, regions, reg_planes, *args, label_index=label_index, **kw)

    monkeypatch.setattr(sm, "_objects", spy)
    seg = sm.segment_depth(box_scan.cloud(), box_scan.intrinsics, params={"outlines": False})
    assert len(seg.objects) >= 1 and len(seen) == 1
    labels, nreg, index = seen[0]
    assert index is not None and len(calls) == 1          # computed once, in _curved_join
    want_o, want_s = real(labels, nreg)
    assert np.array_equal(index[0], want_o) and np.array_equal(index[1], want_s)


@pytest.mark.parametrize("x_holes", [False, True])
def test_depth_median_from_the_normals_equals_its_definition(box_scan, monkeypatch, x_holes):
    """segment_depth reuses the normals' depth median only where it is _depth_median's
    value, and hands that value to the holes of the object stage."""
    import perception.segment as sm
    cloud = box_scan.cloud().copy()
    if x_holes:                 # depths whose x is missing: the two medians see other pixels
        cloud[100:300:3, 50:600:2, 0] = np.nan
    seen = []
    real_holes, real_median = completeness_mod._holes, regions_mod._depth_median
    monkeypatch.setattr(objects_mod, "_holes", lambda valid, focal, zmed_m, p:
                        seen.append(zmed_m) or real_holes(valid, focal, zmed_m, p))
    calls = []
    for caller in (sm, objects_mod):             # segment_depth's and _objects' name for it
        monkeypatch.setattr(caller, "_depth_median", lambda z: calls.append(1) or real_median(z))
    seg = sm.segment_depth(cloud, box_scan.intrinsics, params={"outlines": False})
    z = seg.maps["depth"]
    assert len(seen) == 1 and seen[0] == regions_mod._median_finite(z[::4, ::4])
    assert len(calls) == (1 if x_holes else 0)       # computed again only when it differs


@pytest.mark.parametrize("shape", [(37, 53), (1, 5), (0, 4)])
def test_cloud_channels_equal_a_transpose_copy(shape):
    # segment_depth de-interleaves the cloud with cv2.mixChannels: the same bits as the
    # transpose copy, NaN payloads included
    from perception.segment import _channels_of
    rng = np.random.default_rng(2)
    cloud = rng.normal(size=shape + (3,)).astype(np.float32)
    cloud[rng.random(shape) < 0.2] = np.nan
    cloud.reshape(-1)[::7] = -np.float32(np.nan)
    got = _channels_of(cloud)
    ref = np.ascontiguousarray(cloud.reshape(-1, 3).T).reshape((3,) + shape)
    assert got.shape == ref.shape and got.dtype == np.float32
    assert np.array_equal(got.view(np.uint32), ref.view(np.uint32))
    half = cloud[:, ::2]                              # a strided view
    ref = np.ascontiguousarray(half.reshape(-1, 3).T).reshape((3,) + half.shape[:2])
    assert np.array_equal(_channels_of(half).view(np.uint32), ref.view(np.uint32))


@pytest.mark.parametrize("seed", [1002, 1005])
def test_depth_edges_sparse_candidates_equal_image_pass(monkeypatch, seed):
    # few candidates: their pairs are tested by gathers; many: by shifted images.  Both
    # give the same bytes (255 = jump) and the definition, at holes, the border, steps 1-3
    import perception.edges as edges_mod
    scan = random_scene(seed, n_objects=2, distance_m=(0.7, 1.5), noise="kinect")
    z = scan.depth_m.copy()
    z[:30, :70] = np.nan
    z[-2:, 100:200] = 3.0                             # a jump along the bottom border
    z[200:203, -1] = 0.5                              # and at the right border
    for max_step in (1, 2, 3):
        monkeypatch.setattr(edges_mod, "_SPARSE_CANDIDATES", 1.0)
        sparse = depth_edges(z, KINECT_V1.fx, max_step_px=max_step)
        monkeypatch.setattr(edges_mod, "_SPARSE_CANDIDATES", 0.0)
        dense = depth_edges(z, KINECT_V1.fx, max_step_px=max_step)
        assert sparse.any()
        assert np.array_equal(sparse.view(np.uint8), dense.view(np.uint8))
        assert np.array_equal(sparse, _depth_edges_direct(z, KINECT_V1.fx, max_step=max_step))


@pytest.mark.parametrize("n", [3, 4, 5, 7, 100, 2386, 10000, 10001, 300000])
def test_choice3_equals_generator_choice(n):
    from perception.growth import _choice3
    for seed in range(6):
        r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
        r1.random(seed)
        r2.random(seed)
        want = np.array([r1.choice(n, 3, replace=False) for _ in range(40)])
        got = _choice3(r2, n, 40)
        assert np.array_equal(got, want)
        assert r1.bit_generator.state == r2.bit_generator.state   # the same draws were used


@pytest.mark.parametrize("seed", range(6))
def test_nearest_segment_tiles_equal_the_whole_image(seed):
    """Sparse free pixels go through the per-tile crops: the same pixels and segments."""
    rng = np.random.default_rng(seed)
    h, w = 420 + 11 * seed, 600 + 7 * seed
    seg = _blob_labels(rng, (h, w), 5, missing=0.0).astype(np.int32)
    valid = rng.random((h, w)) > 0.05
    # sparse unlabelled specks and short bands, a large hole (invalid and unlabelled)
    free = np.zeros((h, w), bool)
    for _ in range(6 + seed):
        y, x = rng.integers(0, h), rng.integers(0, w)
        free[y:y + rng.integers(1, 30), x:x + rng.integers(1, 6)] = True
    seg[free] = -1
    y, x = rng.integers(0, h - 40), rng.integers(0, w - 40)
    seg[y:y + 40, x:x + 40] = -1
    valid[y + 5:y + 35, x + 5:x + 35] = False
    if seed >= 4:
        # free pixels amid a large missing region: no labelled pixel within reach
        seg[:100, :100] = -1
        valid[:100, :100] = False
        valid[48:52, 48:52] = True
    free = valid & (seg < 0)
    reach = int(np.ceil(15 / 0.955)) + 3
    tiles = growth_mod._free_tiles(free.shape, _free_yx(free), reach, h * w)
    assert tiles is not None                          # the tiled path is the one tested
    want = _nearest_whole_image(seg, valid, 15)
    got = growth_mod._nearest_in_tiles(seg, free, tiles, reach, 15)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    got = growth_mod._nearest_segment(seg, 15, np.flatnonzero(free))
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def _label_edges_before(labels, centers, tau, steps):
    """label_edges as it was before the byte path (masks by numpy), the reference."""
    from perception.edges import DIRECTIONS as dirs
    lab = labels.astype(np.int32)
    h, w = lab.shape
    c = np.asarray(centers, np.float64)
    k = len(c)
    ker = np.ones((2 * steps + 1, 2 * steps + 1), np.uint8)
    hi = (lab + 1).astype(np.uint8)
    lo = hi.copy()
    lo[lab < 0] = 255
    near = cv2.compare(cv2.dilate(hi, ker), hi, cv2.CMP_NE)
    cv2.bitwise_or(near, cv2.compare(cv2.erode(lo, ker), hi, cv2.CMP_NE), dst=near)
    near = near.view(bool) & (lab >= 0)
    g = np.ones((k + 1, k + 1))
    g[1:, 1:] = c @ c.T
    labp = cv2.copyMakeBorder(hi, steps, steps, steps, steps, cv2.BORDER_CONSTANT, value=0)
    wp = w + 2 * steps
    idx0 = np.flatnonzero(near)
    out = np.zeros((h, w), bool)
    idx = idx0 + (idx0 // w) * (2 * steps) + (steps * wp + steps)
    flat, gf = labp.reshape(-1), g.reshape(-1)
    row = flat[idx].astype(np.int64) * (k + 1)
    best = np.full(len(idx), np.inf)
    for dy, dx in dirs:
        for sgn in (1, -1):
            acc = np.zeros(len(idx))
            off = sgn * (dy * wp + dx)
            for i in range(1, steps + 1):
                acc += gf[row + flat[idx + i * off]]
            acc /= steps
            np.minimum(best, acc, out=best)
    out.reshape(-1)[idx0] = best < tau
    return out


@pytest.mark.parametrize("seed", range(4))
def test_mode_filter_bytes_and_label_edges_from_bytes(seed):
    """The byte labels give the int32 path's filtered labels and clean edges."""
    from perception.cluster import mode_filter, mode_filter_bytes
    rng = np.random.default_rng(seed)
    k = 3 + seed
    lab = _blob_labels(rng, (90 + seed, 130), k, missing=0.2)
    mask = rng.random(lab.shape) > 0.1
    want = mode_filter(lab, k, 5, mask=mask)
    got, b = mode_filter_bytes(lab, k, 5, mask=mask)
    assert got.dtype == np.int32 and np.array_equal(got, want)
    assert b is not None and np.array_equal(b, want.astype(np.uint8))
    c = rng.normal(size=(k, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    e = label_edges(want, c, 0.85, 3)
    assert np.array_equal(label_edges(want, c, 0.85, 3, labels_u8=b), e)
    assert np.array_equal(e, _label_edges_before(want, c, 0.85, 3))
    # the general path (k >= 128 labels) gives no bytes and the same filter
    big, nb = mode_filter_bytes(lab, 200, 5, mask=mask)
    assert nb is None and np.array_equal(big, mode_filter(lab, 200, 5, mask=mask))


@pytest.mark.parametrize("seed", range(6))
def test_grana_labels_on_the_even_box_equal_the_whole_image(seed):
    """_leftovers labels the free pixels' box (corner at even coordinates): the same blobs."""
    from tests._reference import _even_box
    rng = np.random.default_rng(seed)
    h, w = 121 + seed, 160 + 3 * seed
    m = np.zeros((h, w), bool)
    y0, x0 = 7 + seed, 5 + 2 * seed                       # odd and even corners
    blob = cv2.GaussianBlur(rng.random((60, 90)).astype(np.float32), (0, 0), 1.2)
    m[y0:y0 + 60, x0:x0 + 90] = blob > np.quantile(blob, 0.7)
    n, lab, st, _ = _cc_stats(m.view(np.uint8), 8)
    b = _even_box(m)
    assert b[0] % 2 == 0 and b[2] % 2 == 0
    n2, lab2, st2, _ = _cc_stats(np.ascontiguousarray(m[b[0]:b[1], b[2]:b[3]]).view(np.uint8), 8)
    assert n2 == n > 3
    assert np.array_equal(lab2, lab[b[0]:b[1], b[2]:b[3]])
    assert np.array_equal(st2[1:, cv2.CC_STAT_AREA], st[1:, cv2.CC_STAT_AREA])


@pytest.mark.parametrize("k", [2, 5, 24])
def test_cluster_label_bytes_equal_the_labels(k):
    """The table path's byte labels (several row strips, back-facing normals patched) are
    the int32 labels as bytes, and the mode filter reads them as it reads the labels."""
    from perception.cluster import _cluster_normals, _nearest_center_bytes, mode_filter_bytes
    rng = np.random.default_rng(k)
    v = rng.normal(size=(230, 310, 3)).astype(np.float32)
    v[:120, :, 2] = -np.abs(v[:120, :, 2])
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    v[rng.random(v.shape[:2]) < 0.1] = np.nan
    c = rng.normal(size=(k, 3))
    c[:, 2] = -np.abs(c[:, 2])
    c /= np.linalg.norm(c, axis=1)[:, None]
    lab, b8 = _nearest_center_bytes(v, c)
    assert np.array_equal(lab, nearest_center(v, c))
    assert b8 is not None and np.array_equal(b8, lab.astype(np.uint8))
    assert (v[..., 2] > 0).sum() > 1000                 # back-facing ones were patched
    mask = rng.random(lab.shape) > 0.2
    assert all(np.array_equal(x, y) for x, y in zip(
        mode_filter_bytes(lab, k, 5, mask, labels_u8=b8), mode_filter_bytes(lab, k, 5, mask)))
    n = np.zeros((160, 220, 3), np.float32)
    n[:, :110] = (0.0, 0.0, -1.0)
    n[:, 110:] = (0.0, -0.7071, -0.7071)
    n[80:, :] = (0.7071, 0.0, -0.7071)
    n += 0.03 * rng.normal(size=n.shape).astype(np.float32)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[rng.random(n.shape[:2]) < 0.05] = np.nan
    cl, nb = _cluster_normals(n, seed=0)
    assert len(cl.centers) >= 3
    assert np.array_equal(cl.labels, cluster_normals(n, seed=0).labels)
    assert nb is not None and np.array_equal(nb, cl.labels.astype(np.uint8))


def _patch_labels(rng, shape, k, patches):
    """One label almost everywhere, a few small patches of others, scattered holes."""
    h, w = shape
    lab = np.full(shape, int(rng.integers(0, k)), np.int32)
    for _ in range(patches):
        y, x = int(rng.integers(0, h)), int(rng.integers(0, w))
        lab[y:y + int(rng.integers(1, 12)), x:x + int(rng.integers(1, 12))] = rng.integers(-1, k)
    lab[rng.random(shape) < 0.05] = -1
    return lab


@pytest.mark.parametrize("k", [2, 7, 127, 200])
@pytest.mark.parametrize("steps", [1, 3])
def test_label_edges_on_the_box_of_the_minor_labels_equal_definition(k, steps):
    # label_edges works on the box (grown by 2 steps) of the pixels whose label is not
    # the most common one: small patches in one big label, at the borders too, and an
    # image with one label only (no edge at all)
    rng = np.random.default_rng(31 * k + steps)
    for trial in range(12):
        lab = _patch_labels(rng, (40, 56), k, trial % 4)
        c = rng.normal(size=(k, 3))
        c /= np.linalg.norm(c, axis=1)[:, None]
        ref = _label_edges_direct(lab, c, 0.85, steps)
        assert np.array_equal(label_edges(lab, c, 0.85, steps), ref)
        if k <= 128:
            got = label_edges(lab, c, 0.85, steps, labels_u8=lab.astype(np.uint8))
            assert np.array_equal(got, ref)


@pytest.mark.parametrize("k,ksize", [(2, 5), (7, 3), (40, 5), (5, 15)])
def test_mode_filter_on_each_labels_box_equals_general_path(k, ksize):
    # the byte path counts each label's votes on the box of its pixels (grown by
    # ksize // 2): small patches, patches at the borders, masked votes
    from perception.cluster import mode_filter
    rng = np.random.default_rng(7 * k + ksize)
    for trial in range(10):
        lab = _patch_labels(rng, (37, 45), k, 1 + trial % 5)
        mask = rng.random(lab.shape) < 0.8 if trial % 2 else None
        fast = mode_filter(lab, k, ksize, mask=mask)
        assert np.array_equal(fast, mode_filter(lab.astype(np.int64), k, ksize, mask=mask))


def _mode_filter_direct(lab, k, ksize, mask=None):
    """The mode filter from its definition: per pixel, the label with the most votes
    (labelled pixels, in ``mask`` if given) in its ksize x ksize window, the smallest
    label on a tie, -1 without votes or where the pixel's own label is -1."""
    h, w = lab.shape
    r = ksize // 2
    vote = lab >= 0 if mask is None else (lab >= 0) & mask
    vl = np.pad(np.where(vote, lab, -1), r, constant_values=-1)
    counts = np.zeros((k, h, w), np.int32)
    for dy in range(ksize):
        for dx in range(ksize):
            win = vl[dy:dy + h, dx:dx + w]
            counts += win[None] == np.arange(k)[:, None, None]
    out = np.where(counts.max(0) > 0, np.argmax(counts, axis=0), -1)
    return np.where(lab >= 0, out, -1).astype(np.int32)


@pytest.mark.parametrize("k,ksize", [(2, 5), (7, 3), (40, 5), (5, 15)])
def test_mode_filter_int32_and_int64_paths_equal_definition(k, ksize, monkeypatch):
    # int32 labels take the byte path (per-label boxes), int64 ones the general vote
    # loop: each is checked to have run, and both give the definition's labels
    import perception.cluster as cm
    ran = []
    for name in ("_mode_filter_bytes", "_mode_filter_votes"):
        fn = getattr(cm, name)
        monkeypatch.setattr(cm, name, lambda *a, _f=fn, _n=name, **kw: ran.append(_n) or _f(*a, **kw))
    rng = np.random.default_rng(11 * k + ksize)
    for trial in range(8):
        lab = (_patch_labels(rng, (37, 45), k, 1 + trial % 5) if trial % 3 else
               _blob_labels(rng, (37, 45), k, missing=0.15))
        mask = rng.random(lab.shape) < 0.8 if trial % 2 else None
        want = _mode_filter_direct(lab, k, ksize, mask)
        del ran[:]
        got32 = cm.mode_filter(lab, k, ksize, mask=mask)
        assert ran == ["_mode_filter_bytes"] and got32.dtype == np.int32
        del ran[:]
        got64 = cm.mode_filter(lab.astype(np.int64), k, ksize, mask=mask)
        assert ran == ["_mode_filter_votes"] and got64.dtype == np.int32
        assert np.array_equal(got32, want), trial
        assert np.array_equal(got64, want), trial


@pytest.mark.parametrize("spaghetti", [True, False])
def test_remove_specks_equals_components_with_stats(spaghetti, monkeypatch):
    # remove_specks labels without OpenCV's statistics pass and counts the areas itself:
    # the same kept pixels as the areas of connectedComponentsWithStats, for random
    # masks of any density, sizes down to 1 x 1, and thresholds at exact areas; also on
    # OpenCV builds without CCL_SPAGHETTI (labelled by connectedComponents)
    import perception.edges as em
    from perception.edges import _cc_areas
    if not spaghetti:
        monkeypatch.delattr(em.cv2, "CCL_SPAGHETTI", raising=False)
        assert not hasattr(em.cv2, "CCL_SPAGHETTI")
    rng = np.random.default_rng(23 if spaghetti else 29)
    for trial in range(60 if spaghetti else 20):
        h, w = (int(v) for v in rng.integers(1, 70, size=2))
        e = rng.random((h, w)) < rng.uniform(0.02, 0.8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(e.view(np.uint8), 8, cv2.CV_32S)
        area = stats[:, cv2.CC_STAT_AREA]
        for a in (1.5, 2.0, 7.0, float(np.median(area[1:])) if n > 1 else 3.0, 40.0):
            keep = area >= a
            keep[0] = False
            assert np.array_equal(remove_specks(e, a), keep[lab]), (trial, a)
        n2, lab2, area2 = _cc_areas(e.view(np.uint8))
        assert n2 == n and sorted(area2[1:]) == sorted(area[1:])
        assert area2[0] == h * w - e.sum()


def test_one_cluster_labels_and_bytes():
    # one centre: label 0 wherever there is a normal, -1 elsewhere, also as bytes (255);
    # the counts, the mode filter and the clean edges read them as before
    from perception.cluster import _cluster_normals, _nearest_center_bytes, mode_filter_bytes
    rng = np.random.default_rng(3)
    v = np.zeros((50, 70, 3), np.float32)
    v[..., 2] = -1.0
    v += 0.01 * rng.normal(size=v.shape).astype(np.float32)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    v[rng.random(v.shape[:2]) < 0.2] = np.nan
    have = np.isfinite(v[..., 0])
    lab, b8 = _nearest_center_bytes(v, np.array([[0.0, 0.0, -1.0]]))
    assert lab.dtype == np.int32 and np.array_equal(lab, np.where(have, 0, -1))
    assert np.array_equal(b8, lab.astype(np.uint8))
    cl, nb = _cluster_normals(v, seed=0)
    assert len(cl.centers) == 1 and np.array_equal(cl.labels, np.where(have, 0, -1))
    assert np.array_equal(nb, cl.labels.astype(np.uint8)) and cl.counts[0] == have.sum()
    got, got8 = mode_filter_bytes(cl.labels, 1, 5, None, labels_u8=nb)
    assert np.array_equal(got, cl.labels) and got8 is None
    assert not label_edges(got, cl.centers, 0.85, 3).any()


@pytest.mark.parametrize("shape", [(480, 640), (37, 53), (1, 5), (0, 4), (3, 70000)])
def test_channels_and_validity_equal_their_definitions(shape):
    # the cloud is de-interleaved strip by strip into the preallocated channels: the same
    # bits as a transpose copy (NaN payloads, signed zeros), and the validity masks
    from perception.segment import _channels_and_validity
    rng = np.random.default_rng(4)
    cloud = rng.normal(size=shape + (3,)).astype(np.float32)
    cloud[rng.random(shape) < 0.2] = np.nan
    flat = cloud.reshape(-1)
    flat[::7] = -np.float32(np.nan)
    flat.view(np.uint32)[3::11] = 0x7FC01234                 # a NaN with a payload
    flat[5::13] = -0.0
    flat[2::17] = np.inf
    (x, y, z), zvalid, valid, zn = _channels_and_validity(cloud)
    ref = np.ascontiguousarray(cloud.reshape(-1, 3).T).reshape((3,) + shape)
    for got, want in zip((x, y, z), ref):
        assert got.shape == shape and got.dtype == np.float32
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
    zv = np.isfinite(ref[2]) & (ref[2] > 0)
    v = zv & np.isfinite(ref[0]) & np.isfinite(ref[1])
    assert np.array_equal(zvalid, zv) and np.array_equal(valid, v)
    want = np.where(v, ref[2], np.float32(np.nan)).astype(np.float32)
    assert np.array_equal(zn.view(np.uint32), want.view(np.uint32))


@pytest.mark.parametrize("seed", range(9))
def test_shifted_union_equals_the_ored_slices(seed):
    # _rests_on_support's "behind" mask: one dilation with the shifts as kernel, the same
    # booleans as ORing the mask's slices shifted one by one (shifts past the box drop out;
    # also on masks of 1 and 4 pixels)
    rng = np.random.default_rng(seed)
    hh, ww = int(rng.integers(1, 90)), int(rng.integers(1, 90))
    if seed >= 6:
        hh, ww = [(1, 1), (4, 1), (1, 4)][seed - 6]
    mm = cv2.dilate((rng.random((hh, ww)) < 0.02).view(np.uint8), np.ones((5, 5), np.uint8))
    mm = mm.astype(bool)
    ang = rng.uniform(0, 2 * np.pi)
    step = np.array([np.cos(ang), np.sin(ang)])
    reach = int(rng.integers(2, 100))
    shifts = [(int(round(k * step[1])), int(round(k * step[0]))) for k in range(2, reach + 1, 2)]
    if seed == 5:
        shifts = [(int(a), int(b)) for a, b in rng.integers(-120, 121, size=(9, 2))]
    if seed >= 6:
        mm = rng.random((hh, ww)) < 0.5
        shifts = [(int(a), int(b)) for a, b in rng.integers(-3, 4, size=(5, 2))]
    ref = np.zeros_like(mm)
    for dy, dx in shifts:
        sy0, sy1 = max(0, -dy), min(hh, hh - dy)
        sx0, sx1 = max(0, -dx), min(ww, ww - dx)
        if sy1 <= sy0 or sx1 <= sx0:
            continue
        ref[sy0 + dy:sy1 + dy, sx0 + dx:sx1 + dx] |= mm[sy0:sy1, sx0:sx1]
    got = objects_mod._shifted_union(mm, shifts)
    assert got.dtype == bool and got.shape == mm.shape
    assert np.array_equal(got, ref)
    assert not objects_mod._shifted_union(mm, []).any()


@pytest.mark.parametrize("seed, shape", [(0, (61, 83)), (1, (61, 83)), (2, (61, 83)),
                                         (3, (61, 83)), (4, (1, 1)), (5, (4, 1)), (6, (1, 4)),
                                         (7, (2, 2)), (8, (3, 1))])
def test_filtered_depth_equals_the_numpy_definition(seed, shape):
    # the prefilter's masked mean of the two medians (OpenCV bytes, copy and one weighted
    # sum) gives the bits of np.where / (lo + hi) * 0.5 / np.copyto, holes, zeros and
    # depths beyond the far fill (1e4 m) included; also on images so small that OpenCV's
    # bindings would take them for scalars
    from perception.normals import _filtered_z0
    rng = np.random.default_rng(seed)
    scale = [1e-3, 1.0, 30.0, 2e4][seed % 4]
    d = (rng.random(shape) * scale + 0.1 * scale).astype(np.float32)
    d[rng.random(d.shape) < rng.uniform(0.05, 0.6)] = np.nan
    d[rng.random(d.shape) < 0.03] = 0.0
    valid = np.isfinite(d) & (d > 0)
    big = np.float32(1e4)
    for k in (3, 5):
        z0 = np.where(valid, d, np.float32(0.0)).astype(np.float32)
        lo = cv2.medianBlur(z0, k)
        hi = cv2.medianBlur(np.where(valid, d, big).astype(np.float32), k)
        ok = valid & (lo > 0) & (hi < big)
        want = z0.copy()
        np.copyto(want, (lo + hi) * np.float32(0.5), where=ok)
        got = _filtered_z0(d, valid, k)
        assert got.dtype == np.float32
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32)), k


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mask_label_runs_equal_the_label_runs(connectivity, seed):
    # growth._mask_label_runs (run starts from the byte mask, labels compared only across
    # row ends) against _label_runs of the int32 labels: masks touching both image sides
    # (runs that wrap from one row into the next, one component or two), blank and full rows
    rng = np.random.default_rng(seed)
    h, w = 37, 23
    mask = cv2.GaussianBlur(rng.random((h, w)), (5, 5), 0) > 0.5
    mask[:, 0] = mask[:, -1] = True                  # wraps: left and right columns set
    mask[5, :] = False
    mask[9, :] = True
    mask[20:23, w // 2] = False                      # a gap: two components side by side
    mask[-1, -1] = bool(seed % 2)
    for m in (mask, np.zeros((h, w), bool), np.ones((h, w), bool), ~mask):
        _, lab = cv2.connectedComponents(m.view(np.uint8), connectivity=connectivity,
                                         ltype=cv2.CV_32S)
        want = growth_mod._label_runs(lab.reshape(-1))
        got = growth_mod._mask_label_runs(m, lab)
        for g, x in zip(got, want):
            assert g.dtype == x.dtype and np.array_equal(g, x)
        core = cv2.erode(m.view(np.uint8), np.ones((3, 3), np.uint8))
        _, lab2 = cv2.connectedComponents(core, connectivity=8, ltype=cv2.CV_32S)
        for g, x in zip(growth_mod._mask_label_runs(core, lab2), growth_mod._label_runs(lab2.reshape(-1))):
            assert g.dtype == x.dtype and np.array_equal(g, x)


def test_solvers_finish_only_fits_below_the_bound():
    # shapes.fit_sphere / fit_cylinder with finish_below_m: a fit at or beyond it keeps the
    # solve's centre / axis and radius (rms, sigma, height NaN); one below it is the full fit
    import dataclasses
    from perception import shapes as S
    rng = np.random.default_rng(3)
    flat = np.column_stack([rng.uniform(-0.15, 0.15, 900), rng.uniform(-0.05, 0.05, 900),
                            1.2 + rng.normal(0, 0.002, 900)])
    ang = rng.uniform(-1.0, 1.0, 900)
    can = np.column_stack([0.04 * np.sin(ang), rng.uniform(-0.1, 0.1, 900),
                           1.0 - 0.04 * np.cos(ang) + rng.normal(0, 0.001, 900)])
    for pts in (flat, can):
        s_init = np.append(pts.mean(0) + [0, 0, 0.1], 0.1)
        c_init = S.cylinder_init_from_normals(pts, np.tile([0.0, 0.0, -1.0], (len(pts), 1))
                                              + rng.normal(0, 0.05, (len(pts), 3)))
        for fit, init in ((S.fit_sphere, s_init), (S.fit_cylinder, c_init)):
            full = fit(pts, init, max_points=600, max_radius_m=3.0)
            for bound in (0.5 * full.radius_m, full.radius_m, 2.0 * full.radius_m):
                got = fit(pts, init, max_points=600, max_radius_m=3.0, finish_below_m=bound)
                assert got.radius_m == full.radius_m and got.n_points == full.n_points
                if full.radius_m < bound:
                    for f in dataclasses.fields(full):
                        assert np.array_equal(getattr(got, f.name), getattr(full, f.name))
                else:
                    assert np.isnan(got.rms_m) and np.isnan(got.radius_sigma_m)
