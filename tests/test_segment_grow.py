"""Segment growth stages of :func:`perception.segment.segment_depth` (components to support).

The faster forms of the growth helpers must give the same bits as their plain
definitions: the moments' per-run sums, the nearest segment of every free pixel
(one distance transform over the whole image), the leftover blobs from the list of
free pixels, and joined tiles that never read a pixel twice.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception import segment as sm
from perception.edges import _cc_stats
from perception.segment import SegmentParams
from tests._reference import (_blob_labels, _free_yx, _label_sums, _leftovers_whole_image,
                             _nearest_whole_image)
import perception.edges as edges_mod
import perception.growth as growth_mod
import perception.regions as regions_mod


def _moments_nine_rows(labels_flat, chans, k, step=1, chunk=regions_mod._MOMENT_CHUNK):
    """_moments as one reduceat over a nine-row block per chunk (the form before the
    per-row buffer), the reference for the bits."""
    lab = np.asarray(labels_flat)[::step]
    n_px = len(lab)
    first = np.empty(n_px, bool)
    first[0] = True
    np.not_equal(lab[1:], lab[:-1], out=first[1:])
    first[::chunk] = True
    starts = np.flatnonzero(first)
    run_lab = lab[starts].astype(np.int64)
    run_len = np.diff(np.append(starts, n_px))
    sums = np.zeros((9, len(starts)))
    for c0 in range(0, n_px, chunk):
        c1 = min(c0 + chunk, n_px)
        a, b = np.searchsorted(starts, [c0, c1])
        f = np.empty((9, c1 - c0))
        for i in range(3):
            f[i] = chans[i][c0 * step:c1 * step:step]
        row = 3
        for i in range(3):
            for j in range(i, 3):
                f[row] = f[i] * f[j]
                row += 1
        sums[:, a:b] = np.add.reduceat(f, starts[a:b] - c0, axis=1)
    mine = run_lab >= 0
    rl = run_lab[mine]
    cnt = np.bincount(rl, run_len[mine], minlength=k)[:k].astype(np.int64)
    per = np.stack([np.bincount(rl, sums[i, mine], minlength=k)[:k] for i in range(9)])
    so = np.zeros((k, 3, 3))
    row = 3
    for i in range(3):
        for j in range(i, 3):
            so[:, i, j] = so[:, j, i] = per[row]
            row += 1
    return cnt, per[:3].T.copy(), so


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("step", [1, 3])
def test_moments_per_row_equal_the_nine_row_block(seed, step):
    """The per-row sums are the block's to the bit, over chunk boundaries and -1 runs."""
    rng = np.random.default_rng(seed)
    h, w = 300 + 17 * seed, 410
    k = 3 + 4 * seed
    lab = _blob_labels(rng, (h, w), k, missing=0.2 + 0.1 * seed)
    if seed == 3:
        lab[: h // 2] = -1                  # whole chunks of unlabelled pixels
    chans = tuple((rng.normal(size=h * w) * s + o).astype(np.float32)
                  for s, o in ((0.2, 0.0), (0.1, 0.05), (0.3, 1.2)))
    got = regions_mod._moments(lab.reshape(-1), chans, k, step=step)
    want = _moments_nine_rows(lab.reshape(-1), chans, k, step=step)
    for g, x in zip(got, want):
        assert np.array_equal(g, x)
    # and they are the moments (to rounding) of the labelled pixels
    sel = np.flatnonzero(lab.reshape(-1)[::step] >= 0)
    lf = lab.reshape(-1)[::step][sel]
    pts = np.stack([c[::step][sel] for c in chans], 1).astype(np.float64)
    assert np.array_equal(got[0], np.bincount(lf, minlength=k))
    assert np.allclose(got[1][:, 2], np.bincount(lf, pts[:, 2], minlength=k), rtol=1e-12)
    assert np.allclose(got[2][:, 0, 2], np.bincount(lf, pts[:, 0] * pts[:, 2], minlength=k),
                       rtol=1e-9, atol=1e-9)


def _touching_bands(rng, h, w, n_bands):
    """Segments with thin free bands that cross tile borders (tiles that touch)."""
    seg = _blob_labels(rng, (h, w), 4, missing=0.0, sigma=6.0)
    valid = rng.random((h, w)) > 0.03
    for _ in range(n_bands):
        y, x = int(rng.integers(0, h - 80)), int(rng.integers(0, w - 80))
        if rng.random() < 0.5:
            seg[y:y + 2, x:x + int(rng.integers(40, 80))] = -1
        else:
            seg[y:y + int(rng.integers(40, 80)), x:x + 2] = -1
    return seg, valid


@pytest.mark.parametrize("seed", range(6))
def test_joined_tiles_give_the_whole_image_answer(seed):
    """Touching tiles joined into one crop: disjoint boxes over all free pixels, and the
    nearest segments of the whole image's transform."""
    rng = np.random.default_rng(seed)
    h, w = 400 + 9 * seed, 560 + 13 * seed
    seg, valid = _touching_bands(rng, h, w, 3 + seed)
    free = valid & (seg < 0)
    reach = int(np.ceil(15 / 0.955)) + 3
    tiles = growth_mod._free_tiles(free.shape, _free_yx(free), reach, h * w)
    assert tiles is not None
    cover = np.zeros((h, w), np.int32)
    for y0, y1, x0, x1 in tiles:
        cover[y0:y1, x0:x1] += 1
    assert cover[free].max() == 1                         # no free pixel read twice
    assert np.all(cover[free] == 1)                       # every free pixel in one box
    n_tiles = len(np.unique((np.nonzero(free)[0] // growth_mod._GROW_TILE) * 100
                            + np.nonzero(free)[1] // growth_mod._GROW_TILE))
    joined = len(tiles) < n_tiles
    want = _nearest_whole_image(seg, valid, 15)
    got = growth_mod._nearest_segment(seg, 15, np.flatnonzero(free))
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    got = growth_mod._nearest_in_tiles(seg, free, tiles, reach, 15)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    if seed == 0:
        assert joined                                     # the joining path is the one tested


def test_join_tiles_keeps_boxes_that_would_cover_another_group():
    """An L-shaped group whose box holds a tile of another group stays as tiles."""
    t = growth_mod._GROW_TILE
    h, w = 6 * t, 6 * t
    free = np.zeros((h, w), bool)
    free[t:2 * t - 4, t:4 * t] = True           # a band across tiles (1, 1..3)
    free[t:4 * t, t:2 * t - 4] = True           # a band down tiles (1..3, 1): one L group
    free[3 * t + 40, 3 * t + 40] = True         # a lone pixel in tile (3, 3), inside its box
    reach = 19
    # its five full tiles cost more than the L's box: joined, were it not for the pixel
    boxes = [(t, 2 * t - 4, x, x + t) for x in (t, 2 * t, 3 * t)]
    def crop(b):
        return (min(b[1] + reach, h) - max(b[0] - reach, 0)) * \
            (min(b[3] + reach, w) - max(b[2] - reach, 0))
    assert crop((t, 4 * t, t, 4 * t)) < 5 * crop(boxes[1]) + 4 * growth_mod._CROP_COST_PX
    tiles = growth_mod._free_tiles(free.shape, _free_yx(free), reach, 10 ** 8)   # admits tiles
    assert tiles is not None
    cover = np.zeros((h, w), np.int32)
    for y0, y1, x0, x1 in tiles:
        cover[y0:y1, x0:x1] += 1
    assert cover[free].max() == 1 and np.all(cover[free] == 1)
    assert (3 * t + 40, 3 * t + 41, 3 * t + 40, 3 * t + 41) in tiles


def test_joined_boxes_overlap_only_where_no_pixel_is_free():
    """Two joined groups' boxes may overlap over a tile without free pixels: every free
    pixel is still in exactly one box, and the crops give the whole image's answer."""
    t = growth_mod._GROW_TILE
    h = w = 6 * t
    free = np.zeros((h, w), bool)
    def frame(ty, tx):                  # a tile's border of free pixels (its box: the tile)
        y0, x0 = ty * t, tx * t
        free[y0, x0:x0 + t] = free[y0 + t - 1, x0:x0 + t] = True
        free[y0:y0 + t, x0] = free[y0:y0 + t, x0 + t - 1] = True
    for tile in [(0, 0), (0, 1), (0, 2), (1, 0), (2, 0)] + [(2, 3), (3, 3), (3, 2)]:
        frame(*tile)                    # an L of five tiles and an L of three: tile (2, 2) empty
    reach = 19
    tiles = growth_mod._free_tiles(free.shape, _free_yx(free), reach, 10 ** 8)
    assert tiles == [(0, 3 * t, 0, 3 * t), (2 * t, 4 * t, 2 * t, 4 * t)]
    cover = np.zeros((h, w), np.int32)
    for y0, y1, x0, x1 in tiles:
        cover[y0:y1, x0:x1] += 1
    assert cover.max() == 2                               # the boxes overlap (tile (2, 2))
    assert cover[free].max() == 1 and np.all(cover[free] == 1)
    seg = np.zeros((h, w), np.int32)
    seg[free] = -1
    seg[::7, ::5] = np.where(free[::7, ::5], -1, 1)       # two segments off the frames
    valid = np.ones((h, w), bool)
    want = _nearest_whole_image(seg, valid, 15)
    got = growth_mod._nearest_in_tiles(seg, free, tiles, reach, 15)
    assert len(want[0]) > 0 and len(np.unique(got[0])) == len(got[0])
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


@pytest.mark.parametrize("seed", range(4))
def test_nearest_segment_from_the_free_list(seed):
    """The list of free pixels gives what the masks give (dense and sparse cases)."""
    rng = np.random.default_rng(seed)
    h, w = 240 + seed, 320
    seg = _blob_labels(rng, (h, w), 5, missing=0.3 if seed % 2 else 0.01, sigma=3.0)
    valid = rng.random((h, w)) > 0.1
    free_idx = np.flatnonzero(valid & (seg < 0))
    for max_px in (3.0, 15.0):
        want = _nearest_whole_image(seg, valid, max_px)
        got = growth_mod._nearest_segment(seg, max_px, free_idx)
        assert len(want[0]) > 0
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    empty = growth_mod._nearest_segment(seg, 15.0, np.zeros(0, np.int64))
    assert len(empty[0]) == 0


def _leftover_case(seed):
    rng = np.random.default_rng(seed)
    h, w = 200, 260
    seg = np.zeros((h, w), np.int32)
    seg[:, w // 2:] = 1
    valid = np.ones((h, w), bool)
    valid[rng.random((h, w)) < 0.02] = False
    # unlabelled blobs: a tilted planar patch, a curved one, specks
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    z = 1.0 + 0.0005 * xx
    z[40 + seed:90, 30:100] = 0.9 + 0.001 * yy[40 + seed:90, 30:100]
    seg[40 + seed:90, 30:100] = -1
    bump = ((yy - 150) ** 2 + (xx - 190) ** 2) < 30 ** 2
    z[bump] = 0.8 + 0.00004 * ((yy[bump] - 150) ** 2 + (xx[bump] - 190) ** 2)
    seg[bump] = -1
    seg[rng.random((h, w)) < 0.01] = -1
    x = (xx - w / 2) * z / 525.0
    y = (yy - h / 2) * z / 525.0
    jump = np.zeros((h, w), bool)
    jump[60:62, 30:100] = True
    chans = tuple(np.ascontiguousarray(c, np.float32).reshape(-1) for c in (x, y, z))
    normals = np.zeros((h, w, 3), np.float32)
    normals[..., 2] = -1.0
    return seg, valid, jump, chans, normals


@pytest.mark.parametrize("seed", range(3))
def test_leftovers_from_the_free_list(seed):
    """_leftovers on the list of free pixels (jumps excluded there, one-pixel blobs left
    out, blobs labelled on their box): the segments of the whole image's blobs."""
    seg, valid, jump, chans, _normals = _leftover_case(seed)
    p = SegmentParams()
    noise = sm.KINECT_V1_NOISE
    want = _leftovers_whole_image(seg, 2, valid & ~jump, chans, 525.0, noise, p)
    free_idx = np.flatnonzero(valid & (seg < 0))
    got = growth_mod._leftovers(seg, 2, ~jump, chans, 525.0, noise, p, free_idx)
    assert want[1] > 2                                   # some blob became a segment
    assert np.array_equal(got[0], want[0]) and got[1] == want[1]
    assert all(np.array_equal(a.normal, b.normal) and a.offset_m == b.offset_m
               for a, b in zip(got[2], want[2]))
    got = growth_mod._leftovers(seg, 2, None, chans, 525.0, noise, p,
                        free_idx[~jump.reshape(-1)[free_idx]])
    assert np.array_equal(got[0], want[0])


@pytest.mark.parametrize("seed", range(3))
def test_cc_labels_number_blobs_as_cc_stats(seed):
    """The labelling without statistics numbers the blobs as _cc_stats; bincount is its area."""
    rng = np.random.default_rng(seed)
    m = (cv2.GaussianBlur(rng.random((150, 190)).astype(np.float32), (0, 0), 1.5) > 0.55)
    n, lab, st, _ = _cc_stats(m.view(np.uint8), 8)
    n2, lab2 = edges_mod._cc_labels(m.view(np.uint8))
    assert n2 == n > 5 and np.array_equal(lab2, lab)
    assert np.array_equal(np.bincount(lab2[m] - 1, minlength=n - 1), st[1:, cv2.CC_STAT_AREA])


def _kept_before(cc, z, ncc, face_px):
    """The components' keep test as it was: every component's mean depth by _label_sums."""
    cnt, zsum = _label_sums(cc.reshape(-1), z.reshape(-1), ncc)
    cnt, zsum = cnt[1:], zsum[1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        zmean = zsum / np.maximum(cnt, 1)
    return cnt >= np.maximum((face_px / np.maximum(zmean, 0.1)) ** 2 * 0.5, 12.0)


@pytest.mark.parametrize("seed", range(5))
def test_kept_components_equal_every_mean_taken(seed):
    """Counts alone decide outside the band where the mean depth matters; inside it the
    depth sums of the packed runs are _label_sums' to the bit (so the same components)."""
    rng = np.random.default_rng(seed)
    h, w = 240, 320
    m = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.0 + 0.7 * seed)
    seeds = m > np.quantile(m, 0.45)
    ncc, cc = cv2.connectedComponents(seeds.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    z = (0.6 + 1.5 * cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 9.0))
    z = z.astype(np.float32)
    runs = growth_mod._label_runs(cc.reshape(-1))
    counts = np.bincount(cc.reshape(-1))[1:]
    for face_px in (2.0, 8.0 + seed, 14.0):
        want = _kept_before(cc, z, ncc, face_px)
        got = growth_mod._kept_components(runs, z.reshape(-1), ncc, face_px, True)
        assert np.array_equal(got, want)
        top = max((face_px / 0.1) ** 2 * 0.5, 12.0)
        if face_px == 14.0:                  # some components decided by their depth
            assert np.any((counts >= 12) & (counts < top) & want)
            assert np.any((counts >= 12) & (counts < top) & ~want)
    # a component pixel without a depth: its mean is NaN and it is dropped, as before
    zn = z.copy()
    zn[cc == int(np.argmax(counts)) + 1] = np.nan
    want = _kept_before(cc, zn, ncc, 2.0)
    got = growth_mod._kept_components(runs, zn.reshape(-1), ncc, 2.0, False)
    assert np.array_equal(got, want) and not want[int(np.argmax(counts))]


@pytest.mark.parametrize("seed", range(4))
def test_run_sums_of_packed_runs_equal_reduceat_over_the_image(seed):
    """The packed runs' sums are those of one reduceat over the whole array, to the bit."""
    rng = np.random.default_rng(seed)
    n = 150_000 + 7 * seed
    v = (rng.random(n) * 3.0 + 0.2).astype(np.float32)
    cuts = np.unique(np.r_[0, rng.integers(0, n, 40 + 10 * seed), 5, 6])
    lens = np.diff(np.r_[cuts, n])
    want = np.add.reduceat(v.astype(np.float64), cuts)
    pick = rng.random(len(cuts)) < 0.5
    pick[np.argmax(lens)] = True                      # a run past the pairwise block
    got = growth_mod._run_sums(v, cuts[pick], lens[pick])
    assert np.array_equal(got, want[pick]) and lens[pick].max() > 1000
    assert len(growth_mod._run_sums(v, cuts[:0], lens[:0])) == 0


def test_maybe_parallel_leaves_out_only_pairs_that_fail_coplanar():
    """The matrix-product prefilter of the support's coplanar tests drops only pairs whose
    angle test fails (also at the angle bound itself); NaN rows (no plane) are dropped."""
    from perception.features import Plane
    rng = np.random.default_rng(5)
    base = np.array([0.1, -0.8, -0.59])
    base /= np.linalg.norm(base)
    deg = 12.0
    # normals at random angles, some within 1e-12 of the bound
    axis = np.cross(base, [1.0, 0.0, 0.0])
    axis /= np.linalg.norm(axis)
    ang = np.r_[rng.uniform(0, 40, 300), deg + rng.normal(0, 1e-12, 50)]
    rows = np.array([np.cos(np.deg2rad(a)) * base + np.sin(np.deg2rad(a)) * axis for a in ang])
    rows = np.vstack([rows, np.full(3, np.nan)])
    near = regions_mod._maybe_parallel(rows, base, deg)
    assert not near[-1] and near[:-1].sum() > 50 and (~near[:-1]).sum() > 50
    pl = Plane(normal=base, offset_m=1.0, centroid_m=-base, n_points=100, rms_m=0.001)
    p = SegmentParams()
    cosb = np.cos(np.deg2rad(deg))
    for r in np.flatnonzero(~near[:-1]):
        other = Plane(normal=rows[r], offset_m=1.0, centroid_m=-rows[r], n_points=100,
                      rms_m=0.001)
        assert float(np.clip(pl.normal @ other.normal, -1, 1)) < cosb
        assert not regions_mod._coplanar(pl, other, deg, 525.0, sm.KINECT_V1_NOISE, p)


def test_lone_pixels_are_the_one_pixel_blobs():
    """_lone_pixels marks exactly the 8-connected blobs of one pixel."""
    rng = np.random.default_rng(3)
    m = rng.random((90, 130)) < 0.06
    m[40:44, 50:60] = True
    ys, xs = np.nonzero(m)
    lone = growth_mod._lone_pixels(ys.astype(np.int64), xs.astype(np.int64))
    n, lab, st, _ = _cc_stats(m.view(np.uint8), 8)
    want = st[lab[ys, xs], cv2.CC_STAT_AREA] == 1
    assert np.array_equal(lone, want) and want.sum() > 100 and (~want).sum() > 100


@pytest.mark.parametrize("seed", range(2))
def test_inplace_growth_and_leftovers_equal_the_copies(seed):
    """inplace=True writes the copies' results into the input; inplace=False leaves it."""
    seg, valid, jump, chans, normals = _leftover_case(seed)
    p = SegmentParams()
    noise = sm.KINECT_V1_NOISE
    free_idx = np.flatnonzero(valid & (seg < 0))
    before = seg.copy()
    want = growth_mod._leftovers(seg, 2, ~jump, chans, 525.0, noise, p, free_idx)
    assert np.array_equal(seg, before)
    work = seg.copy()
    got = growth_mod._leftovers(work, 2, ~jump, chans, 525.0, noise, p, free_idx,
                        inplace=True)
    assert np.array_equal(got[0], want[0]) and np.array_equal(work, want[0])
    cloud = np.stack([c.reshape(seg.shape) for c in chans], -1)
    planes = growth_mod._planes_from(*regions_mod._moments(want[0].reshape(-1), chans, want[1]),
                             range(want[1]))
    seg2 = want[0].copy()
    free2 = np.flatnonzero(valid & (seg2 < 0))
    grown = growth_mod._grow(seg2, planes, cloud, 525.0, noise, p.grow_sigma, 15, normals, free2)
    assert np.array_equal(seg2, want[0]) and np.count_nonzero(grown != seg2) > 0
    got = growth_mod._grow(seg2, planes, cloud, 525.0, noise, p.grow_sigma, 15, normals, free2,
                   inplace=True)
    assert np.array_equal(got, grown) and np.array_equal(seg2, grown)


def _two_squares(bridge_w: int, gap: int = 3):
    """Two 30 x 30 squares side by side, ``gap`` px apart, joined by a horizontal bridge
    ``bridge_w`` rows high in the middle (0: no bridge)."""
    m = np.zeros((60, 90), bool)
    m[10:40, 10:40] = True
    m[10:40, 40 + gap:70 + gap] = True
    if bridge_w:
        m[25:25 + bridge_w, 40:40 + gap] = True
    return m


def _components(mask):
    ncc, cc = cv2.connectedComponents(mask.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    return ncc, cc, growth_mod._label_runs(cc.reshape(-1))


def test_seed_component_is_cut_at_a_neck_narrower_than_the_disc():
    z = np.ones(60 * 90, np.float32)
    seeds = _two_squares(2)
    ncc, cc, runs = _components(seeds)
    assert ncc == 2                              # one component through the neck
    n2, cc2, runs2 = growth_mod._split_necks(seeds, cc, ncc, runs, 2, z, 20.0, True)
    assert n2 == 3
    a, b = cc2[25, 20], cc2[25, 60]
    assert a > 0 and b > 0 and a != b
    # the squares' interiors keep their pixels, the neck's are given back (unlabelled
    # or to the nearer square), nothing outside the seeds is labelled
    assert (cc2[seeds == 0] == 0).all()
    assert (cc2[12:38, 12:38] == a).all() and (cc2[12:38, 45:71] == b).all()
    assert growth_mod._label_runs(cc2.reshape(-1))[1].tolist() == runs2[1].tolist()


def test_seed_component_without_two_big_cores_stays_whole():
    z = np.ones(60 * 90, np.float32)
    # a neck wider than the disc: no cut, the same objects back
    seeds = _two_squares(8)
    ncc, cc, runs = _components(seeds)
    out = growth_mod._split_necks(seeds, cc, ncc, runs, 2, z, 20.0, True)
    assert out[1] is cc and out[0] == ncc
    # a square with a small blob on a neck: the blob's core is too small to be a face
    seeds = _two_squares(2)
    seeds[10:40, 43:73] = False
    seeds[20:30, 43:53] = True
    ncc, cc, runs = _components(seeds)
    out = growth_mod._split_necks(seeds, cc, ncc, runs, 2, z, 20.0, True)
    assert out[1] is cc
    # no disc: no cut
    seeds = _two_squares(2)
    ncc, cc, runs = _components(seeds)
    assert growth_mod._split_necks(seeds, cc, ncc, runs, 0, z, 20.0, True)[1] is cc


def _square_xyz(z_left: float, z_right: float, tilt: float = 0.0, shape=(60, 90), f=525.0,
                seed: int = 0):
    """Flat x, y, z channels of a fronto-parallel scene (pinhole, focal ``f`` px): the
    columns left of x = 41 at depth ``z_left``, the others at ``z_right`` plus ``tilt``
    metres per column beyond 41 (a bend), 1 mm of depth noise."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    z = np.where(xx < 41, z_left, z_right + tilt * (xx - 41))
    z = z + np.random.default_rng(seed).normal(0.0, 0.001, z.shape)
    x = (xx - w / 2) * z / f
    y = (yy - h / 2) * z / f
    return tuple(c.reshape(-1).astype(np.float32) for c in (x, y, z))


def test_seed_neck_is_cut_only_at_a_depth_step():
    seeds = _two_squares(2)
    ncc, cc, runs = _components(seeds)
    # two parallel faces 20 mm apart in depth (the tops of two boxes touching in the
    # image): a step no turn explains, the component is cut
    xyz = _square_xyz(1.00, 1.02)
    n2, cc2, _ = growth_mod._split_necks(seeds, cc, ncc, runs, 2, xyz[2], 20.0, True, xyz=xyz)
    assert n2 == 3 and cc2[25, 20] != cc2[25, 60]
    # one plane with a neck in its outline: not cut
    xyz = _square_xyz(1.00, 1.00)
    out = growth_mod._split_necks(seeds, cc, ncc, runs, 2, xyz[2], 20.0, True, xyz=xyz)
    assert out[1] is cc and out[0] == ncc
    # one surface that bends at the neck (the right square turns away by about 6 deg,
    # its near edge on the left one's plane): the turn explains the offsets, not cut
    xyz = _square_xyz(1.00, 1.00, tilt=0.0002)
    out = growth_mod._split_necks(seeds, cc, ncc, runs, 2, xyz[2], 20.0, True, xyz=xyz)
    assert out[1] is cc


def _stepped_blob(jump_m: float, shape=(40, 80), f=525.0):
    """One leftover blob: two 30 x 30 squares at 1 m and ``1 + jump_m`` m joined by a
    4-row bridge of three columns of depth-step pixels (the depth edges' specks), as
    :func:`perception.growth._step_parts` gets it (the box is the whole image)."""
    h, w = shape
    m = np.zeros(shape, bool)
    m[5:35, 5:35] = True
    m[5:35, 38:68] = True
    m[18:22, 35:38] = True
    steps = np.zeros(shape, bool)
    steps[18:22, 35:38] = True
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    z = np.where(xx >= 38, 1.0 + jump_m, 1.0)
    chans = tuple(c.reshape(-1).astype(np.float32)
                  for c in ((xx - w / 2) * z / f, (yy - h / 2) * z / f, z))
    idx = np.flatnonzero(m.reshape(-1))
    return idx, np.zeros(len(idx), np.int64), 2, idx.copy(), shape, steps, chans


def test_leftover_blob_is_cut_only_at_a_depth_jump():
    p = SegmentParams()
    # 20 cm between the parts (a ball's edge band in front of a can's): two parts, the
    # step pixels left out
    idx, labf, n, loc, box, steps, chans = _stepped_blob(0.20)
    i2, l2, n2 = growth_mod._step_parts(idx, labf, n, loc, box, steps, chans, 525.0,
                                        sm.KINECT_V1_NOISE, p)
    assert n2 == 3 and len(i2) == len(idx) - 12
    w = box[1]
    left, right = l2[i2 == 20 * w + 20], l2[i2 == 20 * w + 50]
    assert left.size == 1 and right.size == 1 and left[0] != right[0]
    # 1 cm: a depth change a continuous surface makes across the 5 px window (specks
    # of a face at grazing incidence): the blob stays whole
    idx, labf, n, loc, box, steps, chans = _stepped_blob(0.01)
    out = growth_mod._step_parts(idx, labf, n, loc, box, steps, chans, 525.0,
                                 sm.KINECT_V1_NOISE, p)
    assert out[0] is idx and out[2] == n
    # no step pixels in the blob: nothing to cut
    out = growth_mod._step_parts(idx, labf, n, loc, box, np.zeros(box, bool), chans, 525.0,
                                 sm.KINECT_V1_NOISE, p)
    assert out[0] is idx


def _chain_blob(depths, shape=(40, 120), f=525.0):
    """Squares 30 x 30 side by side at ``depths`` (m), each joined to the next by a
    4-row bridge of three columns of depth-step pixels, as one leftover blob."""
    h, w = shape
    m = np.zeros(shape, bool)
    steps = np.zeros(shape, bool)
    z = np.ones(shape)
    x0 = 5
    for i, zz in enumerate(depths):
        m[5:35, x0:x0 + 30] = True
        z[:, x0:x0 + 30] = zz
        if i + 1 < len(depths):
            m[18:22, x0 + 30:x0 + 33] = True
            steps[18:22, x0 + 30:x0 + 33] = True
            z[:, x0 + 30:x0 + 33] = zz
        x0 += 33
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    chans = tuple(c.reshape(-1).astype(np.float32)
                  for c in ((xx - w / 2) * z / f, (yy - h / 2) * z / f, z))
    idx = np.flatnonzero(m.reshape(-1))
    return idx, np.zeros(len(idx), np.int64), 2, idx.copy(), shape, steps, chans


@pytest.mark.parametrize("depths", [(1.0, 1.2, 1.4), (1.0, 1.2, 1.0)])
def test_leftover_chain_of_two_jumps_gives_three_parts(depths):
    # A and C touch only through B, a jump from each: A and C are not one part (they
    # were, 40 cm apart, when every pair without shared step pixels was joined)
    idx, labf, n, loc, box, steps, chans = _chain_blob(depths)
    i2, l2, n2 = growth_mod._step_parts(idx, labf, n, loc, box, steps, chans, 525.0,
                                        sm.KINECT_V1_NOISE, SegmentParams())
    w = box[1]
    labs = [int(l2[i2 == 20 * w + x][0]) for x in (20, 53, 86)]
    assert n2 == 4 and len(set(labs)) == 3
