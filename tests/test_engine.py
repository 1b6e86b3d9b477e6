"""Tests of bayes.engine: end to end on synthesized scans, the JSON contract, lazy imports."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bayes.engine import Engine, result_to_dict
from concepts.library import FACE_CONCEPTS, OBJECT_CONCEPTS
from perception.errors import ParameterError, WreathError

REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- the contract
def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _vec(x, n=None) -> bool:
    return isinstance(x, list) and all(_is_num(v) for v in x) and (n is None or len(x) == n)


def check_contract(doc: dict) -> list[str]:
    """Problems of a ``wreath classify --json`` document against DESIGN §2 (empty = valid)."""
    errs = []
    if set(doc) != {"scans"} or not isinstance(doc["scans"], list):
        return ["top level must be {'scans': [...]}"]
    for i, s in enumerate(doc["scans"]):
        where = f"scans[{i}]"
        for k in ("scan", "support", "objects", "timings_ms"):
            if k not in s:
                errs.append(f"{where}: missing {k!r}")
        if errs:
            continue
        if s["support"] is not None:
            sup = s["support"]
            if not (_vec(sup.get("normal"), 3) and _is_num(sup.get("offset_m"))):
                errs.append(f"{where}.support: needs normal[3] and offset_m")
            elif abs(np.linalg.norm(sup["normal"]) - 1) > 1e-3:
                errs.append(f"{where}.support.normal is not a unit vector")
        t = s["timings_ms"]
        if not all(_is_num(t.get(k)) for k in ("perception", "concepts", "bayes")):
            errs.append(f"{where}.timings_ms: needs perception, concepts, bayes numbers")
        for j, o in enumerate(s["objects"]):
            w = f"{where}.objects[{j}]"
            for k in ("id", "concept", "probabilities", "wreath", "dimensions_m", "centroid_m",
                      "faces"):
                if k not in o:
                    errs.append(f"{w}: missing {k!r}")
            if any(k not in o for k in ("concept", "probabilities", "faces")):
                continue
            if o["concept"] not in OBJECT_CONCEPTS + ("unknown",):
                errs.append(f"{w}.concept {o['concept']!r} is not a contract name")
            if sorted(o["probabilities"]) != sorted(OBJECT_CONCEPTS):
                errs.append(f"{w}.probabilities must cover exactly {OBJECT_CONCEPTS}")
            elif abs(sum(o["probabilities"].values()) - 1) > 1e-4 or \
                    not all(_is_num(v) and 0 <= v <= 1 for v in o["probabilities"].values()):
                errs.append(f"{w}.probabilities must be in [0, 1] and sum to 1")
            if not isinstance(o.get("wreath"), str):
                errs.append(f"{w}.wreath must be a string")
            if not _vec(o.get("dimensions_m")) or not _vec(o.get("centroid_m"), 3):
                errs.append(f"{w}: dimensions_m / centroid_m[3] must be number lists")
            for m, f in enumerate(o["faces"]):
                fw = f"{w}.faces[{m}]"
                for k in ("id", "concept", "probabilities", "normal", "side_lengths_m",
                          "angles_deg", "complete"):
                    if k not in f:
                        errs.append(f"{fw}: missing {k!r}")
                if any(k not in f for k in ("concept", "probabilities", "normal", "complete")):
                    continue
                if f["concept"] not in FACE_CONCEPTS:
                    errs.append(f"{fw}.concept {f['concept']!r} is not a contract name")
                if sorted(f["probabilities"]) != sorted(FACE_CONCEPTS) or \
                        abs(sum(f["probabilities"].values()) - 1) > 1e-4:
                    errs.append(f"{fw}.probabilities must cover the face concepts and sum to 1")
                if not _vec(f["normal"], 3) or abs(np.linalg.norm(f["normal"]) - 1) > 1e-3:
                    errs.append(f"{fw}.normal must be a unit 3-vector")
                if not isinstance(f["complete"], bool):
                    errs.append(f"{fw}.complete must be a bool")
                if not (_vec(f.get("side_lengths_m")) and _vec(f.get("angles_deg"))):
                    errs.append(f"{fw}: side_lengths_m / angles_deg must be number lists")
    return errs


def test_contract_checker_catches_violations():
    good = {"scans": [{"scan": "x", "support": None, "timings_ms": {"perception": 1, "concepts": 1,
                                                                    "bayes": 1}, "objects": []}]}
    assert check_contract(good) == []
    bad = json.loads(json.dumps(good))
    bad["scans"][0]["objects"] = [{"id": 0, "concept": "cuboid", "probabilities": {"box": 1.0},
                                   "wreath": "", "dimensions_m": [], "centroid_m": [0, 0, 1],
                                   "faces": []}]
    errs = check_contract(bad)
    assert any("cuboid" in e for e in errs) and any("probabilities" in e for e in errs)
    assert check_contract({"scan": []})


# ----------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def engine():
    return Engine()


@pytest.mark.parametrize("kind, concept", [("box", "box"), ("cube", "cube"), ("prism", "prism"),
                                           ("cylinder", "cylinder"), ("sphere", "sphere")])
def test_classify_synthesized_objects(engine, synth_factory, kind, concept):
    sc = synth_factory(kind)
    res = engine.classify(sc)
    assert len(res.objects) >= 1
    obj = max(res.objects, key=lambda o: o.probabilities[o.map_concept])
    assert obj.concept == concept, (obj.probabilities, [f.concept for f in obj.faces])
    assert set(res.timings_ms) >= {"perception", "concepts", "bayes"}
    doc = {"scans": [result_to_dict(res)]}
    assert check_contract(json.loads(json.dumps(doc, allow_nan=False))) == []


def test_faces_of_a_box_and_a_cube(engine, synth_box_clean, synth_cube_clean):
    box = engine.classify(synth_box_clean).objects[0]
    assert box.faces and all(f.concept in ("rectangle", "square") for f in box.faces)
    assert any(f.concept == "rectangle" and f.probabilities["rectangle"] > 0.9 for f in box.faces)
    cube = engine.classify(synth_cube_clean).objects[0]
    assert all(f.concept == "square" for f in cube.faces)
    assert sorted(cube.dimensions_m)[-1] == pytest.approx(0.2, abs=0.03)


def test_scene_with_several_objects(engine, synth_scene):
    res = engine.classify(synth_scene)
    assert len(res.objects) >= 3
    doc = result_to_dict(res)
    assert check_contract({"scans": [doc]}) == []
    assert len(res.networks) == len(res.objects)


def test_empty_table_has_no_objects(engine, synth_plane):
    res = engine.classify(synth_plane)
    assert res.objects == ()
    assert result_to_dict(res)["objects"] == []


def test_priors_move_the_posterior(synth_factory):
    sc = synth_factory("cylinder")
    base = Engine().classify(sc).objects[0].probabilities
    tilted = Engine(priors={"object": {"cube": 1, "box": 1, "prism": 1, "cylinder": 1,
                                       "sphere": 1000}}).classify(sc).objects[0].probabilities
    assert tilted["sphere"] > base["sphere"]


def test_bad_parameters():
    with pytest.raises(ParameterError, match="params"):
        Engine(params={"nonsense": 1}).classify(np.zeros((4, 4)))
    with pytest.raises(ParameterError, match="level"):
        Engine().predict_proba([{}], level="galaxy")
    with pytest.raises(WreathError):
        Engine().classify(42)


def test_predict_proba_is_sklearn_like():
    e = Engine()
    rows = [{"sides_equal": (0.0005, 0.001), "angles_right": (0.3, 0.5)},
            {"sides_equal": (0.08, 0.001), "angles_right": (0.3, 0.5)},
            {}]
    p = e.predict_proba(rows, scale_m=0.2)
    assert p.shape == (3, len(e.classes_))
    assert np.allclose(p.sum(axis=1), 1)
    assert list(e.predict(rows[:2], scale_m=0.2)) == ["square", "rectangle"]
    # a row without evidence gets the prior
    prior = e.space_.face_prior
    assert np.allclose(p[2], prior / prior.sum())
    # congruent faces at right dihedrals: a cube (a box's faces may be congruent too,
    # so the evidence is a factor ~2, shown here under a uniform object prior)
    eu = Engine(priors={"object": {c: 1.0 for c in e.object_classes_}})
    po = eu.predict_proba([{"planar": (0.01, 0.05), "dihedral_right": (0.5, 1.0),
                            "faces_congruent": (0.001, 0.002)}], level="object", scale_m=0.2)
    assert po.shape == (1, len(e.object_classes_)) and e.object_classes_[po.argmax()] == "cube"


def test_classify_never_imports_pymc_arviz_or_pgmpy():
    code = ("import sys, numpy as np\n"
            "from perception.synth import render_scene, SynthObject\n"
            "from bayes.engine import Engine\n"
            "sc = render_scene([SynthObject('box', (0.3, 0.2, 0.1))], seed=0)\n"
            "Engine().classify(sc)\n"
            "bad = [m for m in ('pymc', 'arviz', 'pytensor', 'pgmpy') if m in sys.modules]\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == ""


def test_excess_residual_is_zero_at_the_noise_and_grows_with_misfit():
    from bayes.engine import excess_residual
    v0, s0 = excess_residual(0.002, 0.002)
    assert v0 == 0.0 and 0 < s0 < 0.002
    v1, _ = excess_residual(0.002 * 1.05, 0.002)
    v3, _ = excess_residual(0.006, 0.002)
    assert v1 < s0 < v3 and v3 == pytest.approx(np.sqrt(0.006 ** 2 - 0.002 ** 2))


# ----------------------------------------------------------------------------- noise scale
def _box_scan(k: float, distance_m: float, seed: int = 0):
    from bayes.engine import scaled_noise
    from perception.sensor import KINECT_V1_NOISE
    from perception.synth import SynthObject, render_scene
    return render_scene([SynthObject("box", (0.3, 0.2, 0.12), yaw_deg=25.0)],
                        distance_m=distance_m, noise=scaled_noise(KINECT_V1_NOISE, k), seed=seed)


def _segment(engine, sc):
    from perception.pipeline import segment_scan
    return segment_scan(engine._scan(sc), engine.noise_, engine.perception_params_)


def test_scaled_noise_scales_every_term():
    from bayes.engine import scaled_noise
    from perception.sensor import KINECT_V1_NOISE as N
    assert scaled_noise(N, 1.0) is N
    s = scaled_noise(N, 2.5)
    for z in (0.8, 1.5, 2.0):
        assert float(s.sigma_z(z)) == pytest.approx(2.5 * float(N.sigma_z(z)), rel=1e-9)
    assert float(s.sigma_lateral_px(0.7)) == pytest.approx(2.5 * float(N.sigma_lateral_px(0.7)))
    assert s.disparity_step_px == pytest.approx(2.5 * N.disparity_step_px)


@pytest.mark.parametrize("k", [1.0, 2.0, 3.0])
def test_noise_scale_is_the_scans_noise_over_the_model(engine, k):
    from bayes.engine import noise_scale
    seg = _segment(engine, _box_scan(k, 1.2))
    est = noise_scale(seg, engine.noise_)
    # the smallest of the largest planes' ratios: ~0.93 k on these boxes, never below 1
    assert max(1.0, 0.85 * k) <= est <= 1.1 * k
    res = engine.classify_segmentation(seg)
    assert res.noise_scale == pytest.approx(est, abs=1e-4)
    assert result_to_dict(res)["noise_scale"] == pytest.approx(est, abs=1e-4)


def test_noise_scale_ignores_bent_faces_and_small_patches(engine):
    from dataclasses import replace as dc_replace
    from bayes.engine import noise_scale
    seg = _segment(engine, _box_scan(1.0, 1.2))
    obj = seg.objects[0]
    big = max(obj.faces, key=lambda f: len(f.points_m))
    # one face 10x too rough (a warped or curved patch): the other planes keep the scale
    bent = dc_replace(big, plane=dc_replace(big.plane, rms_m=10 * big.plane.rms_m))
    faces = tuple(bent if f is big else f for f in obj.faces)
    seg2 = dc_replace(seg, support=None, objects=(dc_replace(obj, faces=faces),))
    assert sum(len(f.points_m) >= 500 for f in faces) >= 2
    assert noise_scale(seg2, engine.noise_) < 1.2
    # ... and the rough face alone would have scaled the model up
    alone = dc_replace(seg, support=None, objects=(dc_replace(obj, faces=(bent,)),))
    assert noise_scale(alone, engine.noise_) > 4 - 1e-9
    # no plane of 500 points: nothing to measure, the model's own level
    tiny = dc_replace(seg, support=None, objects=(dc_replace(
        obj, faces=tuple(dc_replace(f, points_m=f.points_m[:400]) for f in obj.faces)),))
    assert noise_scale(tiny, engine.noise_) == 1.0


def test_a_noisier_than_model_box_is_a_box_only_with_the_scan_noise_scale(engine):
    from bayes.compile import compile_evidence
    from bayes.score import score_network
    seg = _segment(engine, _box_scan(3.0, 1.5, seed=0))
    res = engine.classify_segmentation(seg)
    assert res.noise_scale > 2.5
    assert res.objects[0].concept == "box"
    # the same trees judged against the unscaled Kinect model read the faces as bent:
    # the box is no longer a confident answer (its right dihedrals, whose width follows
    # the pixel footprint and the camera's systematic term, not the noise scale, keep
    # it the MAP at about 0.75-0.8, depending on the calibration fit): the scan's own
    # noise level cuts the odds against the box more than fivefold (measured 8.8x)
    _, ev = engine.evidence(seg.objects[0])
    s0 = score_network(compile_evidence(ev, engine.space_, engine.models_), alpha=engine.alpha_,
                       models=engine.models_)
    p0, p1 = s0.probabilities["box"], res.objects[0].probabilities["box"]
    assert p0 < 0.85
    assert (1.0 - p1) / p1 < 0.2 * (1.0 - p0) / p0
