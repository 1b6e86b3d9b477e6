"""perception.segment's session-8 fast paths give what their plain definitions give."""
from __future__ import annotations

import numpy as np
import pytest

import perception.segment as sm
from tests._reference import _blob_labels
import perception.regions as regions_mod


@pytest.mark.parametrize("chunk", [1, 7, 64, 1 << 15])
@pytest.mark.parametrize("k,missing", [(5, 0.2), (1, 0.0), (30, 0.6)])
def test_label_index_in_pieces_matches_stable_argsort(monkeypatch, chunk, k, missing):
    rng = np.random.default_rng(chunk + k)
    lab = _blob_labels(rng, (47, 71), k, missing=missing)
    lab[5:9] = 0                                 # runs longer than a piece (4 whole rows)
    flat = lab.reshape(-1)
    want = np.argsort(flat, kind="stable")
    want_starts = np.searchsorted(flat[want], np.arange(k + 1))
    monkeypatch.setattr(regions_mod, "_INDEX_CHUNK", chunk)
    order, starts = regions_mod._label_index(lab, k)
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


def _noise_of_definition(plane, focal, noise, z_std_m=0.0):
    """_noise_of as first written: one-element arrays through effective_sigma_m."""
    from perception.normals import effective_sigma_m
    c = np.asarray(plane.centroid_m)
    zc = max(float(c[2]), 0.1)
    ray = c / max(np.linalg.norm(c), 1e-9)
    theta = float(np.arccos(np.clip(abs(ray @ plane.normal), 0.0, 1.0)))
    if z_std_m > 0.0:
        half = np.sqrt(3.0) * z_std_m
        zs = np.maximum(zc + half * np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)]), 0.1)
        wts = np.array([5.0, 8.0, 5.0]) / 18.0
    else:
        zs, wts = np.array([zc]), np.array([1.0])
    ax = effective_sigma_m(zs, focal, noise, theta) * np.cos(theta)
    lat = float(noise.sigma_lateral_px(theta)) * zs / focal * np.sin(theta)
    return float(np.sqrt(np.sum(wts * (ax ** 2 + lat ** 2))))


def test_noise_of_on_floats_equals_the_array_definition():
    """Every field of SensorNoise, the focal, the incidence and the depth spread at random."""
    from perception.features import Plane
    from tests.test_sensor_scalar import random_noises
    rng = np.random.default_rng(8)
    noises = random_noises(rng, 60)
    for i in range(20000):
        c = rng.normal(0.0, 0.5, 3)
        c[2] = abs(c[2]) * rng.uniform(0.1, 5.0) if i % 40 else rng.uniform(0.0, 0.15)
        nv = rng.normal(size=3)
        nv /= np.linalg.norm(nv)
        if i % 97 == 0:
            nv = c / np.linalg.norm(c)             # head-on: incidence 0
        elif i % 89 == 0:                          # grazing: beyond the 85-degree clip
            nv = np.cross(c, rng.normal(size=3)) + 0.03 * rng.normal() * c / np.linalg.norm(c)
            nv /= np.linalg.norm(nv)
        pl = Plane(normal=nv, offset_m=float(-nv @ c), centroid_m=c, rms_m=1e-3, n_points=100)
        noise = noises[i % len(noises)]
        focal = (525.0, 580, 300.5)[i % 3] if i % 5 == 0 else float(rng.uniform(150.0, 1500.0))
        zstd = 0.0 if i % 3 == 0 else float(np.exp(rng.uniform(np.log(1e-6), np.log(3.0))))
        got = regions_mod._noise_of_uncached(pl, focal, noise, zstd)
        assert got == _noise_of_definition(pl, focal, noise, zstd), (i, c, nv, noise, focal, zstd)
