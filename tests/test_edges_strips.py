"""perception.edges' strip-mined passes give the whole-image results (session 8)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

import perception.edges as E
from perception.normals import _where_f32


def _whole_image_candidates(z, valid, m, c0, c1, c2):
    ker = np.ones((2 * m + 1, 2 * m + 1), np.uint8)
    near = cv2.erode(_where_f32(valid, z, 1e4), ker)
    spread = cv2.dilate(_where_f32(valid, z, 0.0), ker)
    spread = cv2.addWeighted(spread, 1.0, near, -1.0, -c0)
    t_low = near * np.float32(c2)
    t_low += np.float32(c1)
    t_low *= near
    return cv2.compare(spread, t_low, cv2.CMP_GT)


@pytest.mark.parametrize("strip_px", [1, 50, 400, 1 << 16])
@pytest.mark.parametrize("m", [0, 1, 2, 3])
def test_jump_candidates_in_strips_equal_whole_image(monkeypatch, strip_px, m):
    rng = np.random.default_rng(strip_px + m)
    h, w = 61, 47
    z = (1.0 + 0.3 * rng.random((h, w))).astype(np.float32)
    z[rng.random((h, w)) < 0.05] += 0.2          # jumps
    valid = rng.random((h, w)) > 0.1
    z[~valid] = np.nan
    c0, c1, c2 = 0.004, 0.001, 0.002
    monkeypatch.setattr(E, "_JUMP_STRIP_PX", strip_px)
    got = E._jump_candidates(z, valid, m, c0, c1, c2)
    assert np.array_equal(got, _whole_image_candidates(z, valid, m, c0, c1, c2))


def test_jump_candidates_of_rows_wider_than_a_strip_without_halo():
    """m = 0 and a row of more than _JUMP_STRIP_PX pixels: strips of one row (not of 0)."""
    rng = np.random.default_rng(0)
    h, w = 3, E._JUMP_STRIP_PX + 5
    z = (1.0 + 0.3 * rng.random((h, w))).astype(np.float32)
    valid = rng.random((h, w)) > 0.1
    z[~valid] = np.nan
    c0, c1, c2 = -0.3, 0.1, 0.05                  # some pixels pass, some do not
    got = E._jump_candidates(z, valid, 0, c0, c1, c2)
    want = _whole_image_candidates(z, valid, 0, c0, c1, c2)
    assert np.array_equal(got, want)
    assert 0 < np.count_nonzero(want) < want.size


@pytest.mark.parametrize("strip_px", [100, 1 << 16])
def test_depth_edges_with_strips_equal_single_strip(monkeypatch, strip_px):
    rng = np.random.default_rng(7)
    z = np.full((120, 90), 1.2, np.float32)
    z[30:70, 20:60] = 0.9
    z += (0.002 * rng.normal(size=z.shape)).astype(np.float32)
    z[rng.random(z.shape) < 0.03] = np.nan
    monkeypatch.setattr(E, "_JUMP_STRIP_PX", 10 ** 9)
    want = E.depth_edges(z, 525.0)
    monkeypatch.setattr(E, "_JUMP_STRIP_PX", strip_px)
    assert np.array_equal(E.depth_edges(z, 525.0), want)
    assert want.any()
