"""perception.sensor's scalar form of the noise model equals its array form, bit for bit."""
from __future__ import annotations

from dataclasses import fields, replace

import numpy as np

from perception.sensor import (KINECT_V1_NOISE, NOISE_MAX_INCIDENCE_RAD, SensorNoise,
                               _effective_sigmas_scalar, _sigma_lateral_px_scalar,
                               effective_sigma_m)


def random_noises(rng: np.random.Generator, n: int) -> list:
    """The Kinect v1 model and ``n`` models with EVERY field of SensorNoise drawn at random.

    Each field is its default times a log-uniform factor in [0.2, 5] (z0_m 0.08-2 m,
    so depths fall on both sides of it); a fifth of the models set some of the terms
    that may vanish (the angular, the lateral and the quantisation terms) to 0.  The
    fields are read from the dataclass, so a field added later is varied too.
    """
    base = KINECT_V1_NOISE
    may_vanish = {"c_m", "lateral_px", "lateral_angle_px", "disparity_step_px", "a_m", "b_per_m"}
    out = [base]
    for i in range(n):
        kw = {}
        for f in fields(SensorNoise):
            v = float(getattr(base, f.name)) * float(np.exp(rng.uniform(np.log(0.2), np.log(5.0))))
            if i % 5 == 4 and f.name in may_vanish and rng.random() < 0.4:
                v = 0.0
            kw[f.name] = v
        out.append(replace(base, **kw))
    for f in fields(SensorNoise):                # every field really varies
        assert len({getattr(m, f.name) for m in out}) > n // 2, f.name
    return out


def _thetas(rng: np.random.Generator, n: int) -> np.ndarray:
    """Incidence angles: uniform in [0, pi/2], with exact 0, the 85-degree clip and beyond."""
    th = rng.uniform(0.0, np.pi / 2, n)
    th[::13] = 0.0
    th[1::17] = NOISE_MAX_INCIDENCE_RAD
    th[2::19] = rng.uniform(NOISE_MAX_INCIDENCE_RAD, 3.0, th[2::19].size)
    th[3::23] = -rng.uniform(0.0, 0.1, th[3::23].size)
    th[4::29] = np.nextafter(NOISE_MAX_INCIDENCE_RAD, 0.0)
    return th


def test_effective_sigmas_scalar_equal_the_array_form():
    rng = np.random.default_rng(81)
    noises = random_noises(rng, 40)
    thetas = _thetas(rng, 6000)
    for i, th in enumerate(thetas):
        noise = noises[i % len(noises)]
        focal = float(rng.uniform(150.0, 1500.0)) if i % 4 else (525.0, 580.0)[i % 8 // 4]
        zs = list(rng.uniform(0.0, 6.0, 1 + 2 * (i % 2)))
        if i % 11 == 0:
            zs[0] = float(rng.uniform(0.0, 2e-3))     # sigma_z's 1 mm floor
        got = _effective_sigmas_scalar(zs, focal, noise, float(th))
        want = effective_sigma_m(np.asarray(zs), focal, noise, float(th))
        assert all(type(g) is float for g in got)
        assert np.array_equal(np.asarray(got), want), (i, noise, focal, th, zs)


def test_effective_sigmas_scalar_keep_nan():
    noise = KINECT_V1_NOISE
    got = _effective_sigmas_scalar([float("nan"), 1.0], 525.0, noise, float("nan"))
    want = effective_sigma_m(np.array([np.nan, 1.0]), 525.0, noise, float("nan"))
    assert np.array_equal(np.asarray(got), want, equal_nan=True) and np.isnan(want).all()
    got = _effective_sigmas_scalar([float("nan"), 1.0], 525.0, noise, 0.3)
    want = effective_sigma_m(np.array([np.nan, 1.0]), 525.0, noise, 0.3)
    assert np.array_equal(np.asarray(got), want, equal_nan=True) and np.isnan(got[0])


def test_sigma_lateral_px_scalar_equals_the_method():
    rng = np.random.default_rng(82)
    noises = random_noises(rng, 40)
    for i, th in enumerate(_thetas(rng, 4000)):
        noise = noises[i % len(noises)]
        got = _sigma_lateral_px_scalar(noise, float(th))
        assert got == noise.sigma_lateral_px(float(th)), (i, noise, th)
    assert np.isnan(_sigma_lateral_px_scalar(KINECT_V1_NOISE, float("nan")))
    assert np.isnan(KINECT_V1_NOISE.sigma_lateral_px(float("nan")))
