"""perception.segment's session-8 fast paths give what their plain definitions give."""
from __future__ import annotations

import numpy as np
import pytest

import perception.segment as sm
from tests._reference import _blob_labels


@pytest.mark.parametrize("chunk", [1, 7, 64, 1 << 15])
@pytest.mark.parametrize("k,missing", [(5, 0.2), (1, 0.0), (30, 0.6)])
def test_label_index_in_pieces_matches_stable_argsort(monkeypatch, chunk, k, missing):
    rng = np.random.default_rng(chunk + k)
    lab = _blob_labels(rng, (47, 71), k, missing=missing)
    lab[5:9] = 0                                 # runs longer than a piece (4 whole rows)
    flat = lab.reshape(-1)
    want = np.argsort(flat, kind="stable")
    want_starts = np.searchsorted(flat[want], np.arange(k + 1))
    monkeypatch.setattr(sm, "_INDEX_CHUNK", chunk)
    order, starts = sm._label_index(lab, k)
    n_neg = np.count_nonzero(flat < 0)
    assert np.array_equal(starts, want_starts - n_neg)
    assert np.array_equal(order, want[n_neg:])


@pytest.mark.parametrize("strip_px", [1, 100, 1 << 15])
def test_channels_and_validity_equal_the_whole_image_tests(monkeypatch, strip_px):
    from perception.normals import _where_f32
    rng = np.random.default_rng(strip_px)
    cloud = rng.normal(1.0, 0.5, (37, 29, 3)).astype(np.float32)
    for val, frac in ((np.nan, 0.05), (np.inf, 0.01), (-np.inf, 0.01), (0.0, 0.02)):
        cloud[rng.random(cloud.shape) < frac] = val
    monkeypatch.setattr(sm, "_PROLOGUE_STRIP_PX", strip_px)
    xyz, zvalid, valid, z = sm._channels_and_validity(cloud)
    ref = sm._channels_of(cloud)
    assert all(np.array_equal(a.view(np.uint32), r.view(np.uint32)) for a, r in zip(xyz, ref))
    zz = cloud[..., 2]
    want_zvalid = np.isfinite(zz) & (zz > 0)
    want_valid = want_zvalid & np.isfinite(cloud[..., 0]) & np.isfinite(cloud[..., 1])
    assert np.array_equal(zvalid, want_zvalid) and np.array_equal(valid, want_valid)
    want_z = _where_f32(want_valid, np.ascontiguousarray(zz), np.nan)
    assert np.array_equal(z.view(np.uint32), want_z.view(np.uint32))
