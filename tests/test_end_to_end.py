"""End to end: synth -> classify --json -> the schema of DESIGN §2; segment/classify on real scans.

The schema check here is written from ``shared/DESIGN.md`` §2 alone (independent of
the engine's own contract test): keys, concept names, probabilities over all the
concepts of the level summing to 1, unit normals pointing towards the camera,
``support`` null when absent, for depth images and point clouds alike.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bayes.cli import main
from perception.camera import cloud_from_depth
from perception.io import save_ply

ROOT = Path(__file__).resolve().parents[1]
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
OBJECTS = ("cube", "box", "prism", "cylinder", "sphere")
FACES = ("square", "rectangle", "rhombus", "rhomboid", "quadrilateral", "circle")


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _unit(v) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(map(_num, v)) \
        and abs(math.sqrt(sum(x * x for x in v)) - 1) < 1e-3


def _has_keys(errs: list, where: str, d: dict, keys: set, scored: bool) -> bool:
    """Whether ``d`` has ``keys`` (plus concept and probabilities when scored); else an error."""
    missing = (keys | ({"concept", "probabilities"} if scored else set())) - set(d)
    if missing:
        errs.append(f"{where}: missing {sorted(missing)}")
    return not missing


def schema_errors(doc, scored: bool = True, strict_z: bool = False) -> list[str]:
    """Problems of a ``classify --json`` (scored) or ``segment --json`` document.

    Normals must point towards the camera: ``n . p < 0`` for a point ``p`` of the
    surface (the object's centroid for faces, the plane's foot ``-offset n`` for
    the support, i.e. ``offset_m > 0``).  ``strict_z`` also asks ``n_z < 0``, which
    holds for objects near the optical axis but not for faces seen edge-on at the
    side of a wide view.
    """
    errs = []
    if not isinstance(doc, dict) or set(doc) != {"scans"} or not isinstance(doc["scans"], list):
        return ["top level must be exactly {'scans': [...]}"]
    for i, s in enumerate(doc["scans"]):
        w = f"scans[{i}]"
        missing = {"scan", "support", "objects", "timings_ms"} - set(s)
        if missing:
            errs.append(f"{w}: missing {sorted(missing)}")
            continue
        if not isinstance(s["scan"], str):
            errs.append(f"{w}.scan must be the path")
        if not all(_num(s["timings_ms"].get(k)) for k in ("perception", "concepts", "bayes")
                   if scored or k == "perception"):
            errs.append(f"{w}.timings_ms needs perception/concepts/bayes numbers")
        sup = s["support"]
        if sup is not None:
            if not _unit(sup.get("normal")) or not _num(sup.get("offset_m")):
                errs.append(f"{w}.support needs a unit normal and offset_m")
            elif sup["offset_m"] <= 0:
                errs.append(f"{w}.support normal points away from the camera (offset <= 0)")
            elif strict_z and sup["normal"][2] >= 0:
                errs.append(f"{w}.support normal has z >= 0")
        if not isinstance(s["objects"], list):
            errs.append(f"{w}.objects must be a list")
            continue
        for j, o in enumerate(s["objects"]):
            ow = f"{w}.objects[{j}]"
            if not _has_keys(errs, ow, o, {"id", "wreath", "dimensions_m", "centroid_m", "faces"},
                             scored):
                continue
            if not isinstance(o["id"], int) or not isinstance(o["wreath"], str):
                errs.append(f"{ow}: id int, wreath str")
            if not (isinstance(o["centroid_m"], list) and len(o["centroid_m"]) == 3
                    and all(map(_num, o["centroid_m"]))):
                errs.append(f"{ow}.centroid_m must be 3 numbers")
                continue
            if not all(map(_num, o["dimensions_m"])) or not o["dimensions_m"]:
                errs.append(f"{ow}.dimensions_m must be numbers")
            if scored:
                p = o["probabilities"]
                if o["concept"] not in OBJECTS + ("unknown",):
                    errs.append(f"{ow}.concept {o['concept']!r} is not a contract name")
                if set(p) != set(OBJECTS):
                    errs.append(f"{ow}.probabilities keys {sorted(p)} != {sorted(OBJECTS)}")
                elif not all(_num(v) and 0 <= v <= 1 for v in p.values()) \
                        or abs(sum(p.values()) - 1) > 1e-4:
                    errs.append(f"{ow}.probabilities must lie in [0, 1] and sum to 1")
                elif o["concept"] != "unknown" and p[o["concept"]] != max(p.values()):
                    errs.append(f"{ow}.concept is not the most probable one")
            c = np.asarray(o["centroid_m"])
            ids = [f.get("id") for f in o["faces"]]
            if len(set(ids)) != len(ids):
                errs.append(f"{ow}: face ids repeat")
            for m, f in enumerate(o["faces"]):
                fw = f"{ow}.faces[{m}]"
                if not _has_keys(errs, fw, f, {"id", "normal", "side_lengths_m", "angles_deg",
                                               "complete"}, scored):
                    continue
                if scored:
                    if f["concept"] not in FACES:
                        errs.append(f"{fw}.concept {f['concept']!r} is not a contract name")
                    if set(f["probabilities"]) != set(FACES) or \
                            abs(sum(f["probabilities"].values()) - 1) > 1e-4:
                        errs.append(f"{fw}.probabilities must cover {FACES} and sum to 1")
                if not _unit(f["normal"]):
                    errs.append(f"{fw}.normal must be a unit 3-vector")
                else:
                    if float(np.dot(f["normal"], c)) >= 0:
                        errs.append(f"{fw}.normal points away from the camera")
                    if strict_z and f["normal"][2] >= 0:
                        errs.append(f"{fw}.normal has z >= 0")
                if not isinstance(f["complete"], bool):
                    errs.append(f"{fw}.complete must be a bool")
                if not all(map(_num, f["side_lengths_m"])) or \
                        not all(map(_num, f["angles_deg"])):
                    errs.append(f"{fw}: side_lengths_m / angles_deg must be numbers")
    return errs


def _json(capsys, argv):
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert status == 0, err
    return json.loads(out)


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(np.dot(a, b)), -1.0, 1.0))))


# ----------------------------------------------------------------------------- synthesized scans
@pytest.fixture(scope="module")
def synthesized(tmp_path_factory):
    """wreath synth box / cylinder, written by the CLI."""
    d = tmp_path_factory.mktemp("e2e")
    for kind, size in (("box", ["0.3", "0.2", "0.1"]), ("cylinder", ["0.08", "0.2"])):
        assert main(["synth", kind, "--size", *size, "--distance", "1.0", "--seed", "3",
                     "--out", str(d / f"{kind}.png")]) == 0
    return d


def test_synth_classify_json_follows_the_schema(synthesized, capsys):
    box, cyl = synthesized / "box.png", synthesized / "cylinder.png"
    doc = _json(capsys, ["classify", "--json", box, cyl])
    assert schema_errors(doc, strict_z=True) == []
    assert [s["scan"] for s in doc["scans"]] == [str(box), str(cyl)]
    for s, kind in zip(doc["scans"], ("box", "cylinder")):
        truth = json.loads(Path(s["scan"]).with_suffix(".truth.json").read_text())
        assert _angle_deg(s["support"]["normal"], truth["support"]["normal"]) < 2.0
        assert abs(s["support"]["offset_m"] - truth["support"]["offset_m"]) < 0.02
        assert len(s["objects"]) == 1
        o = s["objects"][0]
        assert o["concept"] == kind and o["probabilities"][kind] > 0.5
        # the centroid of the visible surface lies a little in front of the solid's
        assert np.linalg.norm(np.subtract(o["centroid_m"],
                                          truth["objects"][0]["centroid_m"])) < 0.1
    box_obj = doc["scans"][0]["objects"][0]
    assert len(box_obj["faces"]) >= 2
    assert all(f["concept"] in ("rectangle", "square") for f in box_obj["faces"])


def test_segment_json_is_the_same_document_before_scoring(synthesized, capsys):
    box = synthesized / "box.png"
    seg = _json(capsys, ["segment", "--json", box])
    assert schema_errors(seg, scored=False, strict_z=True) == []
    cls = _json(capsys, ["classify", "--json", box])
    s, c = seg["scans"][0], cls["scans"][0]
    assert len(s["objects"]) == len(c["objects"]) == 1
    assert len(s["objects"][0]["faces"]) == len(c["objects"][0]["faces"])
    assert np.allclose(s["support"]["normal"], c["support"]["normal"], atol=1e-3)


def test_point_cloud_classify_json_follows_the_schema(synth_box, tmp_path, capsys):
    """The synthesized box without its table, as an unorganized PLY (RANSAC path)."""
    oid = synth_box.truth["objects"][0]["id"]
    depth = np.where(synth_box.object_ids == oid, synth_box.depth_m, np.nan)
    pts = cloud_from_depth(depth, synth_box.intrinsics).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    save_ply(tmp_path / "box.ply", pts, encoding="binary_big_endian")
    np.savetxt(tmp_path / "box.xyz", pts[::2], fmt="%.6f")
    doc = _json(capsys, ["classify", "--json", tmp_path / "box.ply", tmp_path / "box.xyz"])
    assert schema_errors(doc, strict_z=True) == []
    for s in doc["scans"]:
        assert s["support"] is None                      # no table in the cloud
        assert len(s["objects"]) == 1 and len(s["objects"][0]["faces"]) >= 2
        assert s["objects"][0]["concept"] in ("box", "cube", "prism")


def test_help_is_fast_and_classify_imports_no_pymc(synthesized):
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "bayes.cli", "--help"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "classify" in r.stdout
    assert time.perf_counter() - t0 < 1.5   # < 1 s on an idle machine; slack for a busy CI
    code = ("import sys; from bayes.cli import main; "
            f"s = main(['classify', '--json', {str(synthesized / 'box.png')!r}]); "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('pymc', 'arviz', "
            "'pytensor')); print(bad, file=sys.stderr); sys.exit(s or (3 if bad else 0))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-500:]


# ----------------------------------------------------------------------------- real scans
def _real(rel: str) -> Path:
    p = REAL / rel
    if not p.is_file():
        pytest.skip(f"real scan {p} not found")
    return p


GRABBER = "pcl/grabber_sequences/derived_png/frame_20121214T142255.814212_depth.png"


def test_real_grabber_frame_has_the_floor_and_the_box(capsys):
    """PCL grabber frame: a shoebox-size box and a laptop on a carpet (SOURCES.md)."""
    doc = _json(capsys, ["classify", "--json", _real(GRABBER)])
    assert schema_errors(doc) == []
    s = doc["scans"][0]
    sup = s["support"]
    assert sup is not None
    assert sup["normal"][1] < -0.5              # the floor: its normal points up (-y) ...
    assert 0.4 < sup["offset_m"] < 1.2          # ... and lies about a metre below the camera
    assert len(s["objects"]) >= 1
    # a box-like object: at least two planar faces meeting at about 90 deg, 0.6-1.3 m away
    boxy = []
    for o in s["objects"]:
        n = [np.asarray(f["normal"]) for f in o["faces"]]
        if any(abs(_angle_deg(a, b) - 90) < 15 for i, a in enumerate(n) for b in n[i + 1:]) \
                and 0.6 < o["centroid_m"][2] < 1.3:
            boxy.append(o)
    assert boxy, [(o["concept"], o["centroid_m"]) for o in s["objects"]]
    # every object stands on the floor side of the support plane (n.c + d > 0 above it)
    for o in s["objects"]:
        assert np.dot(sup["normal"], o["centroid_m"]) + sup["offset_m"] > -0.02


def test_real_caixa_is_one_object_with_box_faces(capsys):
    """pyRANSAC-3D caixa.ply: a cardboard printer box seen corner-on (three faces)."""
    doc = _json(capsys, ["classify", "--json", _real("pyransac3d/caixa.ply")])
    assert schema_errors(doc) == []
    s = doc["scans"][0]
    assert len(s["objects"]) == 1
    o = s["objects"][0]
    assert len(o["faces"]) >= 2
    n = [np.asarray(f["normal"]) for f in o["faces"]]
    assert any(abs(_angle_deg(a, b) - 90) < 10 for i, a in enumerate(n) for b in n[i + 1:])
    # in front of the camera (the file looks down -z; the loader turns it to +z), and
    # no bigger than the cloud's 0.92 x 0.71 x 0.68 m bounding box
    assert 0.9 < o["centroid_m"][2] < 2.6
    assert max(o["dimensions_m"]) < 1.2
