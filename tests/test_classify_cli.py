"""Tests of `wreath classify`, `wreath inspect` and `wreath demo` on synthesized scans."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path


from bayes.cli import main
from test_engine import check_contract

REPO = Path(__file__).resolve().parents[1]


def test_classify_json_follows_the_contract(synth_box_png, capsys):
    scan = synth_box_png / "box.png"
    assert main(["classify", str(scan), str(scan), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert check_contract(doc) == []
    assert len(doc["scans"]) == 2 and doc["scans"][0]["scan"] == str(scan)
    objs = doc["scans"][0]["objects"]
    assert len(objs) == 1 and objs[0]["concept"] == "box"
    assert doc["scans"][0]["objects"] == doc["scans"][1]["objects"]   # deterministic


def test_classify_table(synth_box_png, capsys):
    assert main(["classify", str(synth_box_png / "box.png")]) == 0
    out = capsys.readouterr().out
    assert "box" in out and "face" in out and "wreath" in out


def test_classify_bad_input_is_one_line(tmp_path, capsys):
    assert main(["classify", str(tmp_path / "missing.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.png" in err[0]


def test_classify_bad_priors_is_one_line(synth_box_png, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["classify", str(synth_box_png / "box.png"), "--priors", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.json" in err[0]


def test_inspect_prints_and_exports(synth_box_png, tmp_path, capsys):
    dot, png = tmp_path / "net.dot", tmp_path / "net.png"
    assert main(["inspect", str(synth_box_png / "box.png"), "--dot", str(dot),
                 "--out", str(png)]) == 0
    out = capsys.readouterr().out
    for word in ("nodes:", "edges:", "CPDs", "evidence", "posterior marginals", "agrees"):
        assert word in out
    text = dot.read_text()
    assert text.startswith("digraph") and '"O" -> "F' in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["inspect", str(synth_box_png / "box.png"), "--object", "7"]) == 2
    assert "--object 7" in capsys.readouterr().err


def test_demo_runs_quickly_and_keeps_scans(tmp_path, capsys):
    t0 = time.perf_counter()
    assert main(["demo", "--keep", str(tmp_path)]) == 0
    elapsed = time.perf_counter() - t0
    out = capsys.readouterr().out
    assert "truth" in out and "predicted" in out and "objects right" in out
    assert len(list(tmp_path.glob("*.truth.json"))) == 6
    assert elapsed < 30


def test_help_is_fast():
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "bayes.cli", "--help"], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "classify" in r.stdout
    assert time.perf_counter() - t0 < 2.0


def test_classify_bad_noise_model_is_one_line(synth_box_png, tmp_path, capsys):
    bad = tmp_path / "noise.json"
    bad.write_text('{"format": "something-else"}')
    assert main(["classify", str(synth_box_png / "box.png"), "--noise-model", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "noise.json" in err[0]


def test_classify_table_names_a_noise_level_above_the_model(tmp_path, capsys):
    from bayes.engine import scaled_noise
    from perception.io import save_depth_png
    from perception.sensor import KINECT_V1_NOISE
    from perception.synth import SynthObject, render_scene
    for k in (1.0, 3.0):
        sc = render_scene([SynthObject("box", (0.3, 0.2, 0.12), yaw_deg=25.0)], distance_m=1.2,
                          noise=scaled_noise(KINECT_V1_NOISE, k), seed=0)
        path = tmp_path / f"box{k:.0f}.png"
        save_depth_png(path, sc.depth_m, sc.intrinsics)
        assert main(["classify", str(path)]) == 0
        head = capsys.readouterr().out.splitlines()[0]
        assert ("x the sensor model" in head) == (k > 1.0), head
