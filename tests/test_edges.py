"""Ückermann normal edges, depth-jump edges, speck removal and label edges."""
from __future__ import annotations

import numpy as np
import pytest

from perception.edges import (depth_edges, edge_score, label_edges, normal_edges,
                              remove_specks)
from perception.errors import ParameterError


def crease(angle_deg, h=30, w=40, col=20):
    """Normals of two half-images meeting at ``col`` with the given angle between them."""
    a = np.deg2rad(angle_deg)
    n = np.zeros((h, w, 3), np.float32)
    n[..., 2] = -1.0
    n[:, col:] = (np.sin(a), 0.0, -np.cos(a))
    return n


def test_crease_marked_within_three_pixels_only():
    e = normal_edges(crease(90))
    cols = np.flatnonzero(e.any(axis=0))
    assert cols.min() >= 17 and cols.max() <= 22       # 3 neighbours each side
    assert e[:, 19].all() and e[:, 20].all()
    assert not e[:, :15].any() and not e[:, 25:].any()


def test_tau_is_the_threshold_on_mean_dot_products():
    n = crease(25)                                     # cos 25 = 0.906
    assert not normal_edges(n, tau=0.85).any()
    assert normal_edges(n, tau=0.95).any()
    s = edge_score(n)
    # adjacent to the crease: mean of (cos25, cos25, cos25) = 0.906
    assert s[10, 19] == pytest.approx(np.cos(np.deg2rad(25)), abs=0.02)
    with pytest.raises(ParameterError):
        normal_edges(n, tau=1.5)


def test_missing_neighbours_are_neutral():
    n = np.zeros((30, 30, 3), np.float32)
    n[..., 2] = -1.0
    rng = np.random.default_rng(0)
    n[rng.random((30, 30)) < 0.2] = np.nan
    e = normal_edges(n)
    assert not e.any()
    assert np.isnan(edge_score(n)[np.isnan(n[..., 0])]).all()


def test_depth_jumps_found_and_slopes_kept():
    z = np.full((40, 40), 1.0, np.float32)
    z[:, 20:] = 1.15                                   # a 15 cm step
    e = depth_edges(z)
    assert e[:, 19].all() and e[:, 20].all() and not e[:, :15].any()
    # a plane at 60 deg incidence changes depth by about 3.3 mm per pixel: no jumps
    ramp = (1.0 + np.arange(40) * 0.0033).astype(np.float32)[None, :].repeat(40, 0)
    assert not depth_edges(ramp).any()
    ramp[5, 5] = np.nan
    assert not depth_edges(ramp)[5, 5]


def test_specks_removed_lines_kept():
    e = np.zeros((50, 50), bool)
    e[10, 10] = e[30, 31] = True
    e[40, 5:45] = True
    out = remove_specks(e, 10)
    assert out[40, 5:45].all() and not out[10, 10] and not out[30, 31]


def test_label_edges_only_between_distinct_orientations():
    lab = np.zeros((20, 20), int)
    lab[:, 10:] = 1
    lab[:, 15:] = 2
    centers = np.array([[0, 0, -1.0], [np.sin(0.2), 0, -np.cos(0.2)], [1.0, 0, 0]])
    e = label_edges(lab, centers)
    assert not e[:, :8].any()              # 0 | 1 differ by 11 deg: no edge
    assert e[:, 14].all() and e[:, 15].all()


def test_box_edges_lie_on_box_borders(synth_box_clean):
    from perception.normals import estimate_normals
    scan = synth_box_clean
    n = estimate_normals(scan.cloud(), scan.intrinsics)
    e = normal_edges(n) | depth_edges(scan.depth_m)
    fid = scan.face_ids
    # every edge pixel is within a few pixels of a change of the true face id
    import cv2
    change = np.zeros(fid.shape, np.uint8)
    change[:, 1:] |= (fid[:, 1:] != fid[:, :-1])
    change[1:, :] |= (fid[1:, :] != fid[:-1, :])
    near = cv2.dilate(change, np.ones((13, 13), np.uint8)) > 0
    assert e.sum() > 300
    assert (e & ~near).sum() <= 0.01 * e.sum()


def _reference_score(n, steps, stride):
    """Direct float64 Ückermann score (per-pixel sums over the 8 directions)."""
    h, w = n.shape[:2]
    valid = np.isfinite(n[..., 0])
    out = np.full((h, w), np.nan)
    for y, x in zip(*np.nonzero(valid)):
        best = np.inf
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1), (0, -1), (-1, 0), (-1, -1), (-1, 1)):
            acc = 0.0
            for i in range(1, steps + 1):
                yy, xx = y + i * stride * dy, x + i * stride * dx
                inside = 0 <= yy < h and 0 <= xx < w
                acc += float(n[y, x] @ n[yy, xx]) if inside and valid[yy, xx] else 1.0
            best = min(best, acc / steps)
        out[y, x] = best
    return out


def _camera_facing_normals(rng, h, w, spread, holes):
    """(h, w, 3) float32 random unit normals facing the camera (z = -1 before
    normalising, x and y ~ N(0, spread)), a share ``holes`` of them NaN."""
    n = rng.normal(size=(h, w, 3)) * spread
    n[..., 2] = -1.0
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n = n.astype(np.float32)
    n[rng.random((h, w)) < holes] = np.nan
    return n


@pytest.mark.parametrize("steps,stride", [(3, 1), (3, 3), (2, 2)])
def test_edge_score_matches_direct_sums_with_holes_and_borders(steps, stride):
    # random unit normals facing the camera with holes and an all-missing band (the
    # score is computed on the box of valid pixels; the band must not change it)
    n = _camera_facing_normals(np.random.default_rng(7), 24, 30, 0.3, 0.1)
    n[:5] = np.nan
    n[:, -3:] = np.nan
    got = edge_score(n, steps, stride)
    ref = _reference_score(n, steps, stride)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    assert np.nanmax(np.abs(got - ref)) < 0.03    # int16 quantisation to 1/100


@pytest.mark.parametrize("steps,stride", [(3, 3), (1, 2)])
def test_edge_score_row_strips_match_one_pass(monkeypatch, steps, stride):
    # the integer score is computed in row strips (cache-sized): strips of 8 rows
    # (shorter than the neighbours' reach) give the same scores as one strip and the
    # direct sums
    import perception.edges as edges_mod
    n = _camera_facing_normals(np.random.default_rng(11), 53, 37, 0.5, 0.15)
    n[20:26, 5:30] = np.nan
    monkeypatch.setattr(edges_mod, "_STRIP_PX", 10 ** 9)
    one = edge_score(n, steps, stride)
    one_e = normal_edges(n, 0.9, steps, stride=stride)
    monkeypatch.setattr(edges_mod, "_STRIP_PX", 1)
    strips = edge_score(n, steps, stride)
    assert np.array_equal(one, strips, equal_nan=True)
    assert np.array_equal(one_e, normal_edges(n, 0.9, steps, stride=stride))
    ref = _reference_score(n, steps, stride)
    assert np.nanmax(np.abs(strips - ref)) < 0.03


def test_edge_score_tiny_and_empty_images():
    flat = np.zeros((3, 4, 3), np.float32)
    flat[..., 2] = -1.0
    assert np.array_equal(edge_score(flat, 3, 3), np.ones((3, 4), np.float32))
    assert np.isnan(edge_score(np.full((5, 5, 3), np.nan, np.float32))).all()
    assert not depth_edges(np.full((4, 4), np.nan, np.float32)).any()


def test_depth_edges_ignore_a_missing_band():
    z = np.full((40, 50), 1.0, np.float32)
    z[:, 25:] = 1.3                       # a 30 cm step at column 25
    band = z.copy()
    band[:8] = np.nan
    e_full, e_band = depth_edges(z), depth_edges(band)
    assert e_full[:, 24:26].all() and not e_full[:, :23].any()
    assert np.array_equal(e_band[8:], e_full[8:]) and not e_band[:8].any()
