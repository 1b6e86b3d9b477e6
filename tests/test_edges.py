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
