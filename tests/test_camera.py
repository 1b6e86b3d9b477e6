"""Tests of perception.camera and perception.sensor (round trips, validation, the noise model)."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from perception.camera import Intrinsics, KINECT_V1, cloud_from_depth, parse_intrinsics, project
from perception.errors import IntrinsicsError, WreathError
from perception.sensor import KINECT_V1_NOISE, SensorNoise, quantisation_step_m


@settings(max_examples=40, deadline=None)
@given(fx=st.floats(200, 1200), fy=st.floats(200, 1200),
       cx=st.floats(100, 500), cy=st.floats(100, 380), seed=st.integers(0, 2**31 - 1))
def test_back_projection_then_projection_returns_the_pixels(fx, fy, cx, cy, seed):
    intr = Intrinsics(fx, fy, cx, cy, 640, 480)
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 4.0, (480, 640)).astype(np.float32)
    cloud = cloud_from_depth(depth, intr)
    vs, us = rng.integers(0, 480, 50), rng.integers(0, 640, 50)
    u, v = project(cloud[vs, us], intr)
    np.testing.assert_allclose(u, us, atol=1e-3)
    np.testing.assert_allclose(v, vs, atol=1e-3)
    np.testing.assert_allclose(cloud[vs, us, 2], depth[vs, us])


def test_missing_depth_becomes_nan():
    depth = np.ones((480, 640), np.float32)
    depth[10, 20] = 0
    depth[11, 21] = np.nan
    cloud = cloud_from_depth(depth, KINECT_V1)
    assert np.isnan(cloud[10, 20]).all() and np.isnan(cloud[11, 21]).all()
    assert np.isfinite(cloud[12, 22]).all()


def test_intrinsics_that_do_not_fit_the_image_are_refused():
    with pytest.raises(IntrinsicsError, match="do not fit"):
        cloud_from_depth(np.ones((100, 120), np.float32), Intrinsics(525, 525, 319.5, 239.5, 120, 100))
    with pytest.raises(IntrinsicsError, match="640x480"):
        cloud_from_depth(np.ones((240, 320), np.float32), Intrinsics(525, 525, 159.5, 119.5))


@pytest.mark.parametrize("text", ["525,525,319.5", "a,b,c,d", "", "1,2,3,4,5"])
def test_parse_intrinsics_rejects_malformed_text(text):
    with pytest.raises(IntrinsicsError):
        parse_intrinsics(text)


def test_parse_intrinsics_rejects_non_positive_focal_length():
    with pytest.raises(WreathError, match="positive"):
        parse_intrinsics("0,525,319.5,239.5")


def test_noise_model_matches_nguyen_formula():
    z, th = 1.7, np.deg2rad(40)
    expected = 0.0012 + 0.0019 * (z - 0.4) ** 2 + (0.0001 / np.sqrt(z)) * th**2 / (np.pi / 2 - th) ** 2
    assert KINECT_V1_NOISE.sigma_z(z, th) == pytest.approx(expected)
    # grows with depth and with incidence angle
    assert KINECT_V1_NOISE.sigma_z(2.0) > KINECT_V1_NOISE.sigma_z(1.0) > KINECT_V1_NOISE.sigma_z(0.5)
    assert KINECT_V1_NOISE.sigma_z(1.0, 1.2) > KINECT_V1_NOISE.sigma_z(1.0, 0.2)
    assert np.isfinite(KINECT_V1_NOISE.sigma_z(1.0, np.pi / 2))


def test_quantisation_step_is_about_3mm_at_1m():
    assert 2.5e-3 < quantisation_step_m(1.0) < 3.2e-3
    assert quantisation_step_m(2.0) == pytest.approx(4 * quantisation_step_m(1.0))


def test_sensor_noise_dict_round_trip():
    n = SensorNoise(a_m=0.002, b_per_m=0.003)
    assert SensorNoise.from_dict(n.to_dict()) == n
