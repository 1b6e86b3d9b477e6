"""bayes.engine.noise_scale when no plane qualifies: the largest curved segments' fitted
cylinders and spheres measure the scan's noise against the sensor model (a cloud with no
support whose object is mostly a curved side, e.g. the RealSense tubs)."""
from dataclasses import replace as dc_replace

import numpy as np
import pytest

from bayes.engine import Engine, _curved_noise_ratio, noise_scale, scaled_noise
from concepts.build import plane_noise_sigma_m
from perception.features import CylinderFit
from perception.sensor import KINECT_V1_NOISE


@pytest.fixture(scope="module")
def engine():
    return Engine()


def _segmentation(engine, kind, size, k, distance_m):
    from perception.pipeline import segment_scan
    from perception.synth import SynthObject, render_scene
    sc = render_scene([SynthObject(kind, size)], distance_m=distance_m,
                      noise=scaled_noise(KINECT_V1_NOISE, k), seed=0)
    return segment_scan(engine._scan(sc), engine.noise_, engine.perception_params_)


def _curved_only(seg):
    """The same segmentation without its support and planar faces."""
    return dc_replace(seg, support=None, objects=tuple(dc_replace(o, faces=()) for o in seg.objects))


@pytest.mark.parametrize("kind,size", [("cylinder", (0.05, 0.15)), ("sphere", (0.07,))])
@pytest.mark.parametrize("k", [1.0, 2.0, 3.0])
@pytest.mark.parametrize("distance_m", [0.8, 1.2])
def test_curved_segments_give_the_scans_noise_over_the_model(engine, kind, size, k, distance_m):
    seg = _segmentation(engine, kind, size, k, distance_m)
    bare = _curved_only(seg)
    assert any(getattr(c, kind) is not None and len(c.points_m) >= 500
               for o in bare.objects for c in o.curved)
    est = noise_scale(bare, engine.noise_)
    # measured 0.84 k - 1.05 k (k = 2, 3) and 0.93-1.05 at k = 1 (clipped to 1)
    assert max(1.0, 0.8 * k) <= est <= 1.15 * k
    if k > 1:
        assert est > 1.5                     # it was 1 (the model's level) before


def test_planes_keep_precedence_over_curved_segments(engine):
    seg = _segmentation(engine, "cylinder", (0.05, 0.15), 2.0, 0.8)
    assert seg.support is not None and seg.support.n_points >= 500
    est = noise_scale(seg, engine.noise_)
    # a curved fit 10x too rough changes nothing while a plane qualifies ...
    rough = dc_replace(seg, objects=tuple(dc_replace(o, curved=tuple(
        dc_replace(c, cylinder=dc_replace(c.cylinder, rms_m=10 * c.cylinder.rms_m))
        if c.cylinder is not None else c for c in o.curved)) for o in seg.objects))
    assert noise_scale(rough, engine.noise_) == pytest.approx(est, abs=1e-12)
    # ... and alone reads the top of the bounds; segments under 500 points do not count
    assert noise_scale(_curved_only(rough), engine.noise_) == pytest.approx(4.0)
    bare = _curved_only(seg)
    small = dc_replace(bare, objects=tuple(dc_replace(o, curved=tuple(
        dc_replace(c, points_m=c.points_m[:400]) for c in o.curved)) for o in bare.objects))
    assert noise_scale(small, engine.noise_) == 1.0


def test_the_smallest_curved_ratio_sets_the_scale(engine):
    seg = _curved_only(_segmentation(engine, "cylinder", (0.05, 0.15), 2.0, 0.8))
    obj = seg.objects[0]
    c = max(obj.curved, key=lambda c: len(c.points_m))
    # a second, wrong primitive (residual 3x) beside the right one: the right one counts
    bad = dc_replace(c, id=c.id + 100, cylinder=dc_replace(c.cylinder, rms_m=3 * c.cylinder.rms_m))
    two = dc_replace(seg, objects=(dc_replace(obj, curved=obj.curved + (bad,)),))
    assert noise_scale(two, engine.noise_) == pytest.approx(noise_scale(seg, engine.noise_), abs=1e-12)


def test_curved_prediction_is_the_plane_prediction_on_a_flat_patch():
    # a strip of a cylinder of 100 m radius is a plane: the prediction along the
    # cylinder's normals is plane_noise_sigma_m's along the plane's normal
    rng = np.random.default_rng(3)
    n = np.array([0.3, -0.2, -1.0])
    n /= np.linalg.norm(n)
    u = np.cross(n, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    c0 = np.array([0.05, -0.02, 1.3])
    pts = c0 + rng.uniform(-0.05, 0.05, (2000, 1)) * u + rng.uniform(-0.05, 0.05, (2000, 1)) * v
    R = 100.0
    fit = CylinderFit(point_m=c0 - R * n, axis=v, radius_m=R, height_m=0.1, n_points=2000,
                      rms_m=0.002)
    sig = plane_noise_sigma_m(pts, n, KINECT_V1_NOISE)
    assert _curved_noise_ratio(pts, fit, KINECT_V1_NOISE) == pytest.approx(0.002 / sig, rel=1e-3)
    assert np.isnan(_curved_noise_ratio(pts, dc_replace(fit, rms_m=float("nan")), KINECT_V1_NOISE))
