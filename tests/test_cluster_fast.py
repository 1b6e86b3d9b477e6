"""perception.cluster's fast paths give what their plain definitions give (session 8)."""
from __future__ import annotations

import numpy as np
import pytest

from perception.cluster import _argmax_dot, _cluster_normals, estimate_normal_noise_deg


def _normals(rng, h, w, missing=0.1):
    n = rng.normal(size=(h, w, 3)).astype(np.float32)
    n[..., 2] = -np.abs(n[..., 2]) - 0.3
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n[rng.random((h, w)) < missing] = np.nan
    return n


def _noise_definition(n, mask, step):
    """The estimate as first written: pairs (2 i, 2 j), (2 i, 2 j + step) by strided views."""
    a, b = n[:, :-step:2][::2], n[:, step::2][::2]
    d = np.einsum("...i,...i->...", a, b)
    ok = np.isfinite(d)
    if mask is not None:
        ok &= mask[:, :-step:2][::2] & mask[:, step::2][::2]
    d = d[ok]
    if len(d) < 50:
        return 1.0
    return float(np.rad2deg(np.arccos(np.clip(np.median(d), -1.0, 1.0))) / (1.665 * np.sqrt(2.0)))


@pytest.mark.parametrize("shape", [(480, 640), (121, 97), (40, 13), (9, 7)])
@pytest.mark.parametrize("step", [6, 5, 4, 2])
def test_noise_estimate_on_the_subsample_equals_strided_pairs(shape, step):
    rng = np.random.default_rng(shape[0] * 10 + step)
    n = _normals(rng, *shape)
    ch = tuple(np.ascontiguousarray(n[..., i]) for i in range(3))
    mask = rng.random(shape) < 0.8
    for m in (None, mask):
        want = _noise_definition(n, m, step)
        assert estimate_normal_noise_deg(n, m, step, channels=ch) == want
        assert estimate_normal_noise_deg(n, m, step) == want


def test_argmax_dot_ties_and_first_centre():
    # exact ties between centres go to the first, as np.argmax does
    x = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])
    c = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    got = _argmax_dot(tuple(np.ascontiguousarray(x[:, i]) for i in range(3)), c)
    assert got.tolist() == np.argmax(x @ c.T, axis=1).tolist() == [1, 0, 0, 3]


def test_cluster_normals_with_the_callers_validity_equal_without():
    rng = np.random.default_rng(4)
    n = _normals(rng, 60, 80, missing=0.2)
    ch = tuple(np.ascontiguousarray(n[..., i]) for i in range(3))
    learn = np.isfinite(n[..., 0]) & (rng.random((60, 80)) < 0.9)
    a, a8 = _cluster_normals(n, learn, seed=3, channels=ch)
    b, b8 = _cluster_normals(n, learn, seed=3, channels=ch, have=np.isfinite(ch[0]))
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.centers, b.centers)
    assert np.array_equal(a.counts, b.counts) and a.noise_deg == b.noise_deg
    assert (a8 is None and b8 is None) or np.array_equal(a8, b8)


@pytest.mark.parametrize("n", [7, 16384, 16385, 2 * 16384 + 7])
@pytest.mark.parametrize("k", [1, 3, 9])
def test_argmax_dot_in_chunks_equals_blas_argmax(n, k):
    rng = np.random.default_rng(n + k)
    x = rng.normal(size=(n, 3))
    c = rng.normal(size=(k, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    cols = tuple(np.ascontiguousarray(x[:, i]) for i in range(3))
    assert np.array_equal(_argmax_dot(cols, c), np.argmax(x @ c.T, axis=1))
    # float32 vectors are compared in float64, as one pass over them did
    c32 = tuple(a.astype(np.float32) for a in cols)
    want = np.argmax(np.stack(c32, 1).astype(np.float64) @ c.T, axis=1)
    assert np.array_equal(_argmax_dot(c32, c), want)
