"""The crease rule of :func:`perception.growth._settle_bands`: a leftover blob that took
its neighbours' band pixels near a crease gives back those on the neighbour's side."""
from __future__ import annotations

import numpy as np

import perception.growth as growth_mod
from perception.planes import fit_plane
from perception.sensor import KINECT_V1_NOISE

F = 525.0


def _chamfer(h=40, w=80, cx=40, c_mid=1.008):
    """Noise-free organized cloud of a chamfered edge, as ray-cast: plane B (z = 1 - X)
    on the left, a narrow face N (z = c_mid, 8 px wide at 1 m) and plane A (z = 1 + X)
    on the right, a convex solid (the farthest of the three planes is seen).  Returns
    the cloud and the true face per pixel (0 A, 1 B, 2 N)."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rx, ry = (u - cx) / F, (v - h / 2.0) / F
    zs = np.stack([1.0 / (1.0 - rx), 1.0 / (1.0 + rx), np.full_like(rx, c_mid)])
    truth = np.argmax(zs, 0)
    z = zs.max(0)
    return np.stack([rx * z, ry * z, z], -1).astype(np.float32), truth


def _scene():
    cloud, truth = _chamfer()
    h, w = cloud.shape[:2]
    seg = np.full((h, w), -1, np.int32)
    seg[:, 48:] = 0                             # seed of plane A (right)
    seg[:, :33] = 1                             # seed of plane B (left)
    seg[:, 33:48] = 2                           # the leftover blob of N and its neighbours' bands
    pts = cloud.reshape(-1, 3).astype(np.float64)
    # the seeds' planes and the blob's (as RANSAC finds it: N's points)
    planes = [fit_plane(pts[seg.reshape(-1) == 0]), fit_plane(pts[seg.reshape(-1) == 1]),
              fit_plane(pts[truth.reshape(-1) == 2])]
    band_idx = np.flatnonzero(seg.reshape(-1) == 2)
    return cloud, truth, seg, planes, band_idx


def test_leftover_blob_gives_back_the_pixels_across_the_crease():
    cloud, truth, seg, planes, band_idx = _scene()
    assert set(np.unique(truth[:, 33:48])) == {0, 1, 2}      # the blob spans both creases
    out, _n = growth_mod._settle_bands(seg, band_idx, planes, cloud, F, KINECT_V1_NOISE, 3.0, 12, 2)
    # every pixel of the blob ends on its true face (noise-free: exactly), the seeds stay
    assert np.array_equal(out, np.where(seg == 2, truth, seg))
    assert (out != seg).sum() == (truth[:, 33:48] != 2).sum()
    # in place: the same result written into the input
    seg2 = seg.copy()
    got, _n = growth_mod._settle_bands(seg2, band_idx, planes, cloud, F, KINECT_V1_NOISE, 3.0, 12, 2,
                                   inplace=True)
    assert np.array_equal(got, out) and np.array_equal(seg2, out)


def test_seed_segments_and_parallel_planes_are_left_alone():
    cloud, _truth, seg, planes, band_idx = _scene()
    # no leftover segment (first_new past the last): nothing moves
    out, _n = growth_mod._settle_bands(seg, band_idx, planes, cloud, F, KINECT_V1_NOISE, 3.0, 12, 3)
    assert out is seg
    # a flat scene (every plane the same, no crease line): nothing moves
    flat = cloud.copy()
    flat[..., 2] = 1.0
    flat[..., 0] = (np.arange(80)[None, :] - 40) / F
    flat[..., 1] = (np.arange(40)[:, None] - 20) / F
    pts = flat.reshape(-1, 3).astype(np.float64)
    pl = [fit_plane(pts[seg.reshape(-1) == k]) for k in range(3)]
    out, _n = growth_mod._settle_bands(seg, band_idx, pl, flat, F, KINECT_V1_NOISE, 3.0, 12, 2)
    assert np.array_equal(out, seg)


def test_seed_candidate_is_the_lowest_seed_segment_in_the_window():
    rng = np.random.default_rng(3)
    seg = rng.integers(-1, 9, (30, 40)).astype(np.int32)
    seg[:4, :6] = 7                                     # a window with no seed segment
    ci = np.flatnonzero(seg.reshape(-1) >= 6)          # segments 6.. are the leftovers'
    got = growth_mod._seed_candidate(seg, ci, 2, 6)
    assert (got == -1).any()
    for k, i in enumerate(ci.tolist()):
        y, x = divmod(i, seg.shape[1])
        win = seg[max(y - 2, 0):y + 3, max(x - 2, 0):x + 3]
        win = win[(win >= 0) & (win < 6)]
        assert got[k] == (win.min() if len(win) else -1)


def test_a_leftover_shrunk_below_the_smallest_face_is_handed_back_to_growth():
    cloud, truth, seg, planes, band_idx = _scene()
    # the narrow face N is 8 px x 40 rows = ~320 px at 1 m: a smallest face of 2 cm
    # (10.5 px side, 110 px) keeps it, one of 4 cm (441 px) does not; then growth
    # gives N's pixels to a seed plane that holds them or leaves them unlabelled
    keep, n_keep = growth_mod._settle_bands(seg, band_idx, planes, cloud, F, KINECT_V1_NOISE, 3.0,
                                            12, 2, min_face_m=0.02)
    assert np.array_equal(keep, np.where(seg == 2, truth, seg))
    out, n_out = growth_mod._settle_bands(seg, band_idx, planes, cloud, F, KINECT_V1_NOISE, 3.0,
                                          12, 2, min_face_m=0.04)
    assert (n_keep, n_out) == (3, 2)
    assert not (out == 2).any()
    n = truth == 2
    assert (out[~n] == keep[~n]).all()                 # the other pixels as before
    ref = growth_mod._grow(np.where(keep == 2, -1, keep).astype(np.int32), planes, cloud, F,
                           KINECT_V1_NOISE, 3.0, 12, None, np.flatnonzero(n.reshape(-1)))
    assert np.array_equal(out, ref)


def test_a_pixel_whose_normal_turns_away_from_the_seed_plane_stays():
    # the same chamfer, but every band pixel's normal perpendicular to both seeds'
    # planes (a surface turning away from them): no pixel moves; NaN normals do not veto
    cloud, truth, seg, planes, band_idx = _scene()
    away = np.cross(planes[0].normal, planes[1].normal)
    away /= np.linalg.norm(away)
    normals = np.broadcast_to(away, cloud.shape).astype(np.float32).copy()
    out, _n = growth_mod._settle_bands(seg, band_idx, planes, cloud, F, KINECT_V1_NOISE, 3.0, 12, 2,
                                   normals)
    assert np.array_equal(out, seg)
    normals[:] = np.nan
    out, _n = growth_mod._settle_bands(seg, band_idx, planes, cloud, F, KINECT_V1_NOISE, 3.0, 12, 2,
                                   normals)
    assert np.array_equal(out, np.where(seg == 2, truth, seg))


def test_the_leftovers_after_a_dropped_one_are_numbered_down():
    cloud, truth, seg, planes, _band = _scene()
    # a second leftover (segment 3) on B's plane, no seed within the window of its
    # pixels: it keeps them (and, not shrunk, its place as a face) and becomes segment 2
    # when the narrow face's segment is dropped
    seg = seg.copy()
    seg[:20, :12] = -1
    seg[:14, :6] = 3
    pts = cloud.reshape(-1, 3).astype(np.float64)
    planes = planes + [fit_plane(pts[seg.reshape(-1) == 3])]
    band_idx = np.flatnonzero(seg.reshape(-1) >= 2)
    out, n = growth_mod._settle_bands(seg, band_idx, planes, cloud, F, KINECT_V1_NOISE, 3.0, 12, 2,
                                      min_face_m=0.04)
    assert n == 3
    assert (out[seg == 3] == 2).all() and (out == 2).sum() == (seg == 3).sum()
    assert not (out == 3).any()
