"""Tests of bayes.likelihood: densities, monotone evidence, noise widening."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.integrate import quad

from bayes.likelihood import (PROPERTY_MODELS, DeviationPrior, holds_tail_probability,
                              likelihood_vector, log_likelihood, with_overrides)
from perception.errors import ParameterError

SIGMA = {"m": 0.002, "deg": 1.0, "1": 0.02}


@pytest.mark.parametrize("name", sorted(PROPERTY_MODELS))
def test_densities_integrate_to_one(name):
    m = PROPERTY_MODELS[name]
    s = SIGMA[m.unit]
    scale = 0.2
    hi = 50 * s + 17 * (m.not_holds.edges[-1] * (scale if m.not_holds.relative else 1))
    # the holds weight is 1 for every shipped model, so these are proper densities
    edges = np.asarray(m.not_holds.edges) * (scale if m.not_holds.relative else 1)
    h = quad(lambda e: np.exp(m.log_holds(e, s, scale)), 0, hi, limit=400,
             points=[s, 10 * s] + list(edges))[0]
    n = quad(lambda e: np.exp(m.log_not_holds(e, s, scale)), 0, hi, limit=400,
             points=list(edges))[0]
    assert h == pytest.approx(1.0, abs=2e-3)
    assert n == pytest.approx(1.0, abs=2e-3)


@pytest.mark.parametrize("name", sorted(PROPERTY_MODELS))
def test_small_error_favours_holds_large_error_favours_not(name):
    m = PROPERTY_MODELS[name]
    s = SIGMA[m.unit]
    big = 0.5 * (m.not_holds.edges[-2] + m.not_holds.edges[-1]) * (0.2 if m.not_holds.relative else 1)
    lh0, ln0 = log_likelihood(name, 0.0, s, 0.2)
    lh1, ln1 = log_likelihood(name, big, s, 0.2)
    assert lh0 > ln0
    # far outside the noise only the gross-error rate keeps "holds" alive
    assert lh1 - ln1 < np.log(m.outlier_weight) + 0.5 < 0


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(PROPERTY_MODELS)),
       z=st.lists(st.floats(0.0, 30.0), min_size=2, max_size=6),
       sigma_rel=st.floats(0.3, 3.0))
def test_log_likelihood_ratio_decreases_as_the_error_grows(name, z, sigma_rel):
    m = PROPERTY_MODELS[name]
    s = SIGMA[m.unit] * sigma_rel
    e = np.sort(np.asarray(z)) * s
    ll = log_likelihood(name, e, s, 0.2)
    lr = ll[:, 0] - ll[:, 1]
    assert np.all(np.diff(lr) <= 1e-9)


def test_likelihood_vector_is_virtual_evidence():
    v = likelihood_vector("angles_right", np.array([0.1, 3.0, 30.0]), 1.0)
    assert v.shape == (3, 2)
    assert np.all((v >= 0) & (v <= 1))
    assert np.allclose(v.max(axis=1), 1.0)


def test_more_noise_means_weaker_evidence():
    # the same 4 deg corner error is evidence against right angles at sigma 0.3, weak
    # at sigma 1.5 (beyond the camera's systematic 1 deg, see the next test)
    lo = log_likelihood("angles_right", 4.0, 0.3)
    hi = log_likelihood("angles_right", 4.0, 1.5)
    assert (lo[0] - lo[1]) < 0 < (hi[0] - hi[1])
    # without the systematic term, so is a 2 deg error
    models = with_overrides({"angles_right": {"systematic": 0.0}})
    lo = log_likelihood("angles_right", 2.0, 0.3, models=models)
    hi = log_likelihood("angles_right", 2.0, 1.5, models=models)
    assert (lo[0] - lo[1]) < -2 and 0 < (hi[0] - hi[1])
    # an exact zero error is weaker evidence for "holds" the noisier the sensor
    lr0 = [np.subtract(*log_likelihood("angles_right", 0.0, s)) for s in (0.2, 0.5, 1.0, 2.0)]
    assert np.all(np.diff(lr0) < 0)


def test_tail_probability():
    p = holds_tail_probability("angles_right", np.array([0.0, 1.0, 10.0]), 1.0)
    assert p[0] == pytest.approx(1.0)
    assert p[0] > p[1] > p[2]
    assert p[2] < 1e-6


def test_overrides_and_bad_parameters():
    t = with_overrides({"angles_right": {"sigma_scale": 3.0}})
    assert t["angles_right"].sigma_scale == 3.0
    assert PROPERTY_MODELS["angles_right"].sigma_scale != 3.0
    with pytest.raises(ParameterError, match="angles_right"):
        with_overrides({"angles_right": {"nonsense": 1}})
    with pytest.raises(ParameterError):
        DeviationPrior((0.0, 1.0), (1.0, 2.0))
    with pytest.raises(ParameterError):
        DeviationPrior((1.0, 0.5), (1.0,))


def test_unknown_property_gets_a_generic_model():
    ll = log_likelihood("some_new_property", 0.0, 0.01)
    assert np.all(np.isfinite(ll))


def test_calibration_file_round_trip_and_bad_files(tmp_path):
    from bayes.likelihood import CALIBRATION, calibration_document, load_calibration
    from perception.io import write_json
    doc = calibration_document({"angles_right": {"sigma_scale": 2.5, "outlier_weight": 0.03}},
                               "test")
    p = tmp_path / "cal.json"
    write_json(p, doc)
    assert load_calibration(p) == {"angles_right": {"sigma_scale": 2.5, "outlier_weight": 0.03}}
    bad = tmp_path / "bad.json"
    write_json(bad, {"format": "other"})
    with pytest.raises(ParameterError, match="bad.json"):
        load_calibration(bad)
    write_json(bad, calibration_document({"angles_right": {"sigma_scale": 1.0}}) |
               {"properties": {"angles_right": {"sigma_scale": -1}}})
    with pytest.raises(ParameterError, match="out of range"):
        load_calibration(bad)
    with pytest.raises(ParameterError, match="not calibrated"):
        calibration_document({"angles_right": {"weight": 2}})
    # the shipped calibration loads and only widens (never narrows) the stated noise
    for fields in load_calibration(CALIBRATION).values():
        assert fields["sigma_scale"] >= 1.0


def test_face_count_round_trips_through_a_calibration_file(tmp_path):
    import json
    from bayes.likelihood import calibration_document, load_face_count
    doc = calibration_document({"angles_right": {"sigma_scale": 2.0}}, "test",
                               {"sphere": [0.5, 0.2, 0.1, 0.1, 0.1]})
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(doc))
    assert load_face_count(p) == {"sphere": [0.5, 0.2, 0.1, 0.1, 0.1]}
    doc["face_count"] = {"sphere": [0.5, "x"]}
    p.write_text(json.dumps(doc))
    with pytest.raises(ParameterError):
        load_face_count(p)


def test_holds_rates_round_trip_and_replace_the_base_rate(tmp_path):
    import json
    from bayes.compile import hypothesis_space
    from bayes.likelihood import calibration_document, load_holds_rates
    doc = calibration_document({"angles_right": {"sigma_scale": 2.0}}, "test", None,
                               {"prism": {"dihedral_right": 0.35}})
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(doc))
    rates = load_holds_rates(p)
    assert rates == {"prism": {"dihedral_right": 0.35}}
    sp = hypothesis_space(params={"holds_rates": rates})
    base = hypothesis_space()
    i, j = sp.object_props.index("dihedral_right"), sp.object_concepts.index("prism")
    assert sp.object_holds[i, j] == pytest.approx(0.35) and base.object_holds[i, j] == 0.5
    # a template's own claims are not overridden
    box = sp.object_concepts.index("box")
    assert sp.object_holds[i, box] == base.object_holds[i, box] > 0.99
    doc["holds_rates"] = {"prism": {"dihedral_right": 1.5}}
    p.write_text(json.dumps(doc))
    with pytest.raises(ParameterError):
        load_holds_rates(p)
    with pytest.raises(ParameterError):
        hypothesis_space(params={"holds_rates": {"prism": {"dihedral_right": -0.1}}})


def test_corner_systematic_error_widens_small_random_errors_only():
    """A real camera's corners read 2-3 deg off even where the edge lines' random error
    is 0.15 deg (the PCL grabber frames' laptop lid): the systematic term keeps such a
    corner from denying a rectangle, adds nothing where the random error dominates, and
    a rhombus corner (25 deg off) stays decisive."""
    from bayes.likelihood import (AXES_SYSTEMATIC, CORNER_SYSTEMATIC_DEG, PROPERTY_MODELS,
                                  PARALLEL_SYSTEMATIC_DEG)
    m = PROPERTY_MODELS["angles_right"]
    assert m.systematic == CORNER_SYSTEMATIC_DEG > PARALLEL_SYSTEMATIC_DEG > 0
    assert PROPERTY_MODELS["opposite_sides_parallel"].systematic == PARALLEL_SYSTEMATIC_DEG
    assert PROPERTY_MODELS["side_axes"].systematic == AXES_SYSTEMATIC > 0
    bare = with_overrides({"angles_right": {"systematic": 0.0}})
    lr = lambda e, s, models=None: float(np.subtract(*log_likelihood("angles_right", e, s,
                                                                      models=models)))
    assert lr(2.8, 0.15, bare) < -3 < 0 < lr(2.8, 0.15)
    # widths combine in quadrature: k sigma = 10 deg is barely changed
    big = m.sigma_scale * 10.0
    assert float(m._sigma(10.0)) == pytest.approx(np.hypot(big, CORNER_SYSTEMATIC_DEG))
    assert float(m._sigma(10.0)) < 1.01 * big
    assert lr(25.0, 0.15) < -3


def test_dihedral_systematic_error_keeps_a_real_boxs_faces_perpendicular():
    """The faces of real boxes in the PCL Kinect scans meet 1.5-2.5 deg off 90 (the
    milk carton's sides 2.4 deg) where the random width of the dihedral is 0.5-1.6 deg:
    the camera's systematic term keeps such a dihedral from denying a right angle (on
    both dihedral statistics), adds little where the random width dominates, and a
    prism's 30 deg stays decisive."""
    from bayes.likelihood import DIHEDRAL_SYSTEMATIC_DEG, PROPERTY_MODELS
    for prop in ("dihedral_right", "adjacent_right"):
        m = PROPERTY_MODELS[prop]
        assert m.systematic == DIHEDRAL_SYSTEMATIC_DEG > 0
        bare = with_overrides({prop: {"systematic": 0.0}})
        lr = lambda e, s, models=None: float(np.subtract(*log_likelihood(prop, e, s, models=models)))
        assert lr(2.4, 0.5, bare) < -2 < 0 < lr(2.4, 0.5)
        big = m.sigma_scale * 8.0
        assert float(m._sigma(8.0)) == pytest.approx(np.hypot(big, DIHEDRAL_SYSTEMATIC_DEG))
        assert float(m._sigma(8.0)) < 1.01 * big
        assert lr(30.0, 0.5) < -2

