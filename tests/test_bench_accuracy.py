"""Tests of bench/accuracy.py's calibration metrics (the ECE and its sampling floor)."""
from __future__ import annotations

import numpy as np
import pytest

from bench.accuracy import ece, ece_floor


def test_ece_floor_of_certain_predictions_is_zero():
    mean, q90 = ece_floor(np.ones(50))
    assert mean == 0.0 and q90 == 0.0


def test_ece_floor_of_one_prediction_matches_the_bernoulli_mean():
    # one MAP probability c: the ECE is |c - hit|, whose mean is 2 c (1 - c)
    mean, _ = ece_floor(np.array([0.7]), draws=20000)
    assert mean == pytest.approx(2 * 0.7 * 0.3, abs=0.01)


def test_ece_floor_falls_with_the_number_of_predictions_and_bounds_calibrated_draws():
    rng = np.random.default_rng(3)
    small, big = rng.uniform(0.5, 1.0, 60), rng.uniform(0.5, 1.0, 2000)
    f_small, q_small = ece_floor(small)
    f_big, _ = ece_floor(big)
    assert f_big < 0.5 * f_small
    # calibrated predictions of the small set: their ECE exceeds q90 about 10 % of the time
    over = np.mean([ece(small, (rng.random(60) < small).astype(float)) > q_small
                    for _ in range(400)])
    assert 0.04 < over < 0.18
    # an overconfident predictor (right only half the time at p ~ 0.75) is far above it
    assert ece(small, (rng.random(60) < 0.5).astype(float)) > q_small


def test_ece_floor_empty():
    assert all(np.isnan(ece_floor(np.zeros(0))))


def test_calibration_fits_the_random_width_without_the_cameras_systematic_error():
    """Synthesized scenes have exact intrinsics: k is fitted on the random part alone, so
    a half-normal of 2 sigma (0.2 deg, far below the 1 deg systematic term) gives k ~ 2."""
    from bench.accuracy import _fit_holds_mixture
    from bayes.likelihood import PROPERTY_MODELS
    assert PROPERTY_MODELS["angles_right"].systematic > 0
    rng = np.random.default_rng(5)
    sigma = np.full(400, 0.1)
    value = np.abs(rng.normal(0.0, 2.0 * sigma))
    k, eta = _fit_holds_mixture("angles_right", list(zip(value, sigma, np.full(400, 0.2))))
    assert 1.7 <= k <= 2.4 and eta <= 0.03


def test_segmentation_cache_is_compressed_and_gives_back_the_same_segmentation(tmp_path):
    import pickle

    from bayes.engine import Engine
    from bench.accuracy import _segment
    from perception.synth import SynthObject, render_scene

    engine = Engine()
    engine._setup()
    sc = render_scene([SynthObject("box", (0.3, 0.2, 0.1), yaw_deg=20)], distance_m=1.0, seed=1)
    seg = _segment(engine, sc, 7, 1.0, str(tmp_path))
    (entry,) = tmp_path.iterdir()
    assert entry.name == "seg_7_1.000000.pkl.z"
    assert entry.stat().st_size < 0.5 * len(pickle.dumps(seg, protocol=pickle.HIGHEST_PROTOCOL))
    again = _segment(engine, sc, 7, 1.0, str(tmp_path))   # read back, not recomputed
    assert again is not seg
    assert len(again.objects) == len(seg.objects) == 1
    assert [f.plane.normal.tolist() for f in again.objects[0].faces] == \
        [f.plane.normal.tolist() for f in seg.objects[0].faces]
    assert np.array_equal(again.maps["labels"], seg.maps["labels"])
