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
