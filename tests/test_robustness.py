"""Robustness of ``wreath`` from the outside (issues 2, 3, 5, 6): bad input and degenerate geometry.

Every case goes through :func:`bayes.cli.main` in-process.  A bad input must give
exit status 2 and exactly one stderr line ``wreath: error: ...`` without a traceback
(never status 1); a degenerate but readable scan must give status 0 and a clear
result (no objects, no support, or faces flagged incomplete).  Stores that a refused
command touches (priors, noise model) must be left byte-for-byte as they were.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from bayes.cli import main
from perception.camera import KINECT_V1, cloud_from_depth
from perception.io import save_depth_png, save_ply, sidecar_path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PRIORS = ROOT / "priors" / "default.json"


# ----------------------------------------------------------------------------- helpers
def _run(capsys, argv):
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def _refused(status, err, *words):
    """Exit 2, one line on stderr, no traceback, the words in it."""
    lines = err.strip("\n").split("\n")
    assert status == 2, f"status {status}: {err}"
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("wreath: error: "), lines[0]
    for w in words:
        assert w in lines[0], lines[0]


def _classified(capsys, path, *extra):
    status, out, err = _run(capsys, ["classify", "--json", path, *extra])
    assert status == 0, err
    assert "Traceback" not in err
    return json.loads(out)["scans"][0]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Bad and degenerate scans, written once (small, fast)."""
    d = tmp_path_factory.mktemp("robust")
    f = {}
    good = d / "good.png"
    save_depth_png(good, np.full((480, 640), 1.0, np.float32), KINECT_V1)
    png = good.read_bytes()
    f["good"] = good                                     # a flat wall: one plane only
    (d / "trunc.png").write_bytes(png[: len(png) // 3])
    f["truncated"] = d / "trunc.png"
    (d / "text.png").write_text("depth, honest\n1 2 3\n")
    f["wrong_type"] = d / "text.png"                     # a text file named .png
    shutil.copy(d / "text.png", d / "fake.ply")
    f["wrong_type_ply"] = d / "fake.ply"
    (d / "pcd_as.ply").write_bytes(b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n")
    f["pcd_named_ply"] = d / "pcd_as.ply"
    np.save(d / "empty.npy", np.zeros((0, 3)))
    f["empty_cloud"] = d / "empty.npy"
    np.save(d / "nan.npy", np.full((500, 3), np.nan))
    f["nan_cloud"] = d / "nan.npy"
    np.save(d / "nandepth.npy", np.full((480, 640), np.nan, np.float32))
    f["no_valid_pixels"] = d / "nandepth.npy"
    np.save(d / "small.npy", np.full((120, 160), 1.0, np.float32))
    f["no_intrinsics"] = d / "small.npy"                 # not 640x480, no sidecar
    shutil.copy(good, d / "side.png")
    sidecar_path(d / "side.png").write_text('{"fx": 262.5, "fy": 262.5, "cx": 159.5, '
                                            '"cy": 119.5, "width": 320, "height": 240}')
    f["sidecar_misfit"] = d / "side.png"
    shutil.copy(good, d / "sidebad.png")
    sidecar_path(d / "sidebad.png").write_text('{"fx": 525, "fy":')
    f["sidecar_corrupt"] = d / "sidebad.png"
    f["missing"] = d / "absent.pcd"
    return f


BAD = {  # file key -> words the one line must hold (besides the file name)
    "truncated": ("truncated",),
    "wrong_type": ("PNG",),
    "wrong_type_ply": ("PLY",),
    "pcd_named_ply": ("PLY",),
    "empty_cloud": ("no points",),
    "nan_cloud": ("NaN",),
    "no_valid_pixels": ("missing",),
    "no_intrinsics": ("intrinsics",),
    "sidecar_misfit": ("320x240",),
    "sidecar_corrupt": ("JSON",),
    "missing": ("no such file",),
}


def _commands(tmp: Path):
    return {
        "segment": ["segment"],
        "segment --json": ["segment", "--json"],
        "classify --json": ["classify", "--json"],
        "figures": ["figures", "--out", tmp / "fig"],
        "inspect": ["inspect", "--dot", tmp / "net.dot"],
        "update-priors": ["update-priors", "--priors", tmp / "priors.json"],
        "calibrate": ["calibrate", "--out", tmp / "noise.json"],
    }


# ----------------------------------------------------------------------------- bad scans
@pytest.mark.parametrize("command", list(_commands(Path("."))))
def test_every_command_refuses_every_bad_scan_in_one_line(files, command, tmp_path, capsys):
    argv = _commands(tmp_path)[command]
    for key, words in BAD.items():
        status, out, err = _run(capsys, [*argv, files[key]])
        _refused(status, err, files[key].name, *words)
    # nothing was written by the refused commands
    assert not (tmp_path / "priors.json").exists()
    assert not (tmp_path / "noise.json").exists()
    assert not (tmp_path / "net.dot").exists()


def test_a_bad_scan_among_good_ones_fails_before_any_work(files, tmp_path, capsys):
    status, out, err = _run(capsys, ["classify", "--json", files["good"], files["truncated"]])
    _refused(status, err, "trunc.png")
    assert out == ""          # no half-printed document


@pytest.mark.parametrize("argv, words", [
    (["--depth-scale", "0"], ("depth_scale",)),
    (["--depth-scale", "nan"], ("depth_scale",)),
    (["--depth-scale", "-5000"], ("depth_scale",)),
    (["--depth-scale", "1e-30"], ("depth scale",)),        # 1e33 m depths: used to hang
    (["--intrinsics", "525,525"], ("four numbers",)),
    (["--intrinsics", "525,525,1000,1000"], ("do not fit",)),
    (["--intrinsics", "0,525,319.5,239.5"], ("fx",)),
    (["--intrinsics", "nan,525,319.5,239.5"], ("fx",)),
])
def test_bad_scan_options_are_refused(files, argv, words, capsys):
    for cmd in (["segment"], ["classify"]):
        status, _, err = _run(capsys, [*cmd, files["good"], *argv])
        _refused(status, err, *words)


@pytest.mark.parametrize("argv, words", [
    (["synth", "box", "--seed", "-1"], ("seed",)),                 # used to exit 1
    (["synth", "box", "--size", "0.3", "0.2"], ("--size",)),
    (["synth", "box", "--size", "nan", "0.2", "0.1"], ("size",)),
    (["synth", "box", "--distance", "0"], ("--distance",)),
    (["synth", "sphere", "--size", "2"], ("inside",)),
    (["synth", "scene", "--objects", "0"], ("--objects",)),
    (["concept", "banana"], ("banana",)),
    (["update-priors", "--label", "banana", "x.png"], ("--label",)),
    (["calibrate", "--draws", "10", "x.png"], ("--draws",)),
    (["frobnicate"], ("invalid choice",)),
    (["classify"], ("required",)),
])
def test_bad_options_are_one_line(argv, words, tmp_path, capsys):
    if argv[0] == "synth":
        argv = [*argv, "--out", tmp_path / "s.png"]
    status, _, err = _run(capsys, argv)
    _refused(status, err, *words)
    assert not (tmp_path / "s.png").exists()


def test_bad_output_paths_are_one_line(synth_box_png, tmp_path, capsys):
    scan = synth_box_png / "box.png"
    (tmp_path / "afile").write_text("x")
    for argv, words in (
            (["inspect", scan, "--object", "9"], ("--object 9",)),
            (["inspect", scan, "--dot", tmp_path / "no" / "dir" / "n.dot"], ("--dot",)),
            (["calibrate", scan, "--out", tmp_path / "no" / "n.json"], ("does not exist",)),
            (["segment", scan, "--out", tmp_path / "x.ply"], ("organized",)),
            (["synth", "box", "--out", tmp_path / "x.txt"], (".png",)),
            (["demo", "--keep", tmp_path / "afile"], ("--keep",)),
    ):
        status, _, err = _run(capsys, argv)
        _refused(status, err, *words)


# ----------------------------------------------------------------------------- stores
def _store_variants() -> dict[str, bytes]:
    good = json.loads(DEFAULT_PRIORS.read_text())
    lv = good["levels"]

    def obj(**rec):
        return json.dumps({**good, "levels": {**lv, "object": {**lv["object"], "cube": rec}}})
    return {
        "empty": b"",
        "truncated": DEFAULT_PRIORS.read_bytes()[:150],
        "binary": bytes(range(256)),
        "list": b"[]",
        "foreign": json.dumps({"format": "wreath-noise", "version": 1}).encode(),
        "version": json.dumps({**good, "version": 99}).encode(),
        "negative": obj(alpha=-1, count=0).encode(),
        "string": obj(alpha=1, count="3").encode(),
        "missing_concept": json.dumps({**good, "levels": {**lv, "object": {
            k: v for k, v in lv["object"].items() if k != "sphere"}}}).encode(),
        "foreign_concept": json.dumps({**good, "levels": {**lv, "face": {
            **lv["face"], "banana": {"alpha": 1, "count": 0}}}}).encode(),
        "scans_not_object": json.dumps({**good, "scans": []}).encode(),
    }


@pytest.mark.parametrize("variant", list(_store_variants()))
def test_a_corrupt_priors_store_is_refused_and_left_byte_identical(variant, synth_box_png,
                                                                     tmp_path, capsys):
    store = tmp_path / "priors.json"
    store.write_bytes(_store_variants()[variant])
    before = store.read_bytes()
    scan = synth_box_png / "box.png"
    for argv in (["classify", scan], ["update-priors", scan], ["update-priors", "--label",
                                                                  "box", scan],
                 ["inspect", scan]):
        status, out, err = _run(capsys, [*argv, "--priors", store])
        _refused(status, err, "priors store", "priors.json")
        assert store.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")) == \
        ["priors.json"]                                # no temp file left behind


def test_refused_and_repeated_updates_leave_the_store_byte_identical(files, synth_box_png,
                                                                     tmp_path, capsys):
    store = tmp_path / "priors.json"
    scan = synth_box_png / "box.png"
    status, out, err = _run(capsys, ["update-priors", "--priors", store, "--label", "box", scan])
    assert status == 0, err
    doc = json.loads(store.read_text())
    assert doc["levels"]["object"]["box"]["count"] == 1.0
    before = store.read_bytes()
    # the same scan again: counted once only
    status, out, err = _run(capsys, ["update-priors", "--priors", store, "--label", "box", scan])
    assert status == 0 and "already counted" in out
    assert store.read_bytes() == before
    # a good scan with a bad one: refused before anything is counted
    status, out, err = _run(capsys, ["update-priors", "--priors", store, files["good"],
                                     files["nan_cloud"]])
    _refused(status, err, "nan.npy")
    assert store.read_bytes() == before
    # a scan with nothing in it adds nothing
    status, out, err = _run(capsys, ["update-priors", "--priors", store, files["good"]])
    assert status == 0 and "skipped" in out
    assert json.loads(store.read_text())["levels"] == doc["levels"]


def test_the_default_store_is_not_touched_by_classify(synth_box_png, capsys):
    before = DEFAULT_PRIORS.read_bytes()
    assert _run(capsys, ["classify", synth_box_png / "box.png"])[0] == 0
    assert DEFAULT_PRIORS.read_bytes() == before


def _noise_doc(**params):
    p = {"a_m": {"mean": 0.0012}, "b_per_m": {"mean": 0.0019}}
    p.update(params)
    return {"format": "wreath-noise", "version": 1, "z0_m": 0.4, "parameters": p}


@pytest.mark.parametrize("content, words", [
    (b"", ("noise model",)),
    (b"{", ("JSON",)),
    (b"[1, 2]", ("not a Wreath noise model",)),
    (json.dumps({"format": "wreath-priors"}).encode(), ("not a Wreath noise model",)),
    (json.dumps({**_noise_doc(), "version": 3}).encode(), ("version 3",)),
    (json.dumps(_noise_doc(a_m={"mean": -0.001})).encode(), ("a_m",)),
    (json.dumps(_noise_doc(a_m={"mean": "1"})).encode(), ("a_m",)),
    (json.dumps(_noise_doc(b_per_m={"mean": 1e6})).encode(), ("implausible",)),
    (json.dumps({k: v for k, v in _noise_doc().items() if k != "parameters"}).encode(),
     ("parameters",)),
])
def test_a_corrupt_noise_model_is_refused(content, words, synth_box_png, tmp_path, capsys):
    path = tmp_path / "noise.json"
    path.write_bytes(content)
    status, out, err = _run(capsys, ["classify", "--noise-model", path,
                                     synth_box_png / "box.png"])
    _refused(status, err, "noise.json", *words)
    assert path.read_bytes() == content


def test_a_valid_noise_model_is_used(synth_box_png, tmp_path, capsys):
    path = tmp_path / "noise.json"
    path.write_text(json.dumps(_noise_doc()))
    doc = _classified(capsys, synth_box_png / "box.png", "--noise-model", path)
    assert [o["concept"] for o in doc["objects"]] == ["box"]


# ----------------------------------------------------------------------------- degenerate geometry
def test_one_plane_only_is_a_support_and_no_object(files, capsys):
    doc = _classified(capsys, files["good"])
    assert doc["objects"] == []
    assert doc["support"] is not None and doc["support"]["normal"][2] < -0.99


def test_nothing_but_the_table(synth_plane, tmp_path, capsys):
    path = tmp_path / "table.png"
    save_depth_png(path, synth_plane.depth_m, synth_plane.intrinsics)
    truth = np.asarray(synth_plane.truth["support"]["normal"])
    for cmd in (["segment", "--json"], ["classify", "--json"]):
        status, out, err = _run(capsys, [*cmd, path])
        assert status == 0, err
        doc = json.loads(out)["scans"][0]
        assert doc["objects"] == []
        assert np.degrees(np.arccos(np.clip(np.dot(doc["support"]["normal"], truth), -1, 1))) < 2
    status, _, err = _run(capsys, ["inspect", path])
    _refused(status, err, "no object")


def test_no_support_plane_still_finds_the_object(synth_box, tmp_path, capsys):
    """Only the box's pixels (the table removed): support null, the box still found."""
    oid = synth_box.truth["objects"][0]["id"]
    depth = np.where(synth_box.object_ids == oid, synth_box.depth_m, np.nan).astype(np.float32)
    path = tmp_path / "floating.png"
    save_depth_png(path, depth, synth_box.intrinsics)
    doc = _classified(capsys, path)
    assert doc["support"] is None
    assert len(doc["objects"]) == 1 and len(doc["objects"][0]["faces"]) >= 2
    # the same points as an unorganized cloud (the RANSAC path)
    pts = cloud_from_depth(depth, synth_box.intrinsics).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)][::2]
    save_ply(tmp_path / "floating.ply", pts)
    doc = _classified(capsys, tmp_path / "floating.ply")
    assert doc["support"] is None and len(doc["objects"]) == 1


def test_objects_cut_by_the_border_have_incomplete_faces(tmp_path, capsys):
    from perception.synth import SynthObject, render_scene
    scan = render_scene([SynthObject("box", (0.3, 0.2, 0.1), None, (0.4, 0.0), 0.0),
                         SynthObject("cube", (0.1,), None, (-0.4, 0.0), 0.0)],
                        distance_m=0.8, azimuth_deg=90.0, elevation_deg=35.0, seed=0)
    assert all(not all(f["complete"] for f in o["faces"] if f["pixels"])
               for o in scan.truth["objects"])          # the truth: both are cut
    path = tmp_path / "cut.png"
    save_depth_png(path, scan.depth_m, scan.intrinsics)
    doc = _classified(capsys, path)
    assert doc["support"] is not None and len(doc["objects"]) == 2
    for o in doc["objects"]:
        assert any(not f["complete"] for f in o["faces"]), o


@pytest.mark.parametrize("name, points", [
    ("duplicated", np.tile([[0.1, -0.05, 1.2]], (3000, 1))),
    ("collinear", np.c_[np.linspace(-0.5, 0.5, 3000), np.zeros(3000), np.full(3000, 1.2)]),
    ("two_points", np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])),
    ("three_points", np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.1]])),
    ("at_the_origin", np.zeros((200, 3))),
    ("one_plane", np.c_[np.random.default_rng(0).uniform(-0.4, 0.4, (4000, 2)),
                        np.full(4000, 1.0)]),
    ("tiny_extent", np.random.default_rng(1).uniform(-1, 1, (2000, 3)) * 1e-12 + [0, 0, 1]),
])
def test_degenerate_clouds_give_no_object(name, points, tmp_path, capsys):
    path = tmp_path / f"{name}.npy"
    np.save(path, points)
    for cmd in (["segment", "--json"], ["classify", "--json"]):
        status, out, err = _run(capsys, [*cmd, path])
        assert status == 0 and "Traceback" not in err, err
        assert json.loads(out)["scans"][0]["objects"] == []
    status, _, err = _run(capsys, ["inspect", path])
    _refused(status, err, "no object")
    if name != "one_plane":            # a plane is what calibrate wants (PyMC: slow, not here)
        status, _, err = _run(capsys, ["calibrate", "--out", tmp_path / "n.json", path])
        _refused(status, err, "too few planar points")
        assert not (tmp_path / "n.json").exists()


@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (3, 640), (480, 1), (48, 64)])
def test_tiny_depth_images_give_no_object(shape, tmp_path, capsys):
    path = tmp_path / "tiny.npy"
    np.save(path, np.full(shape, 1.0, np.float32))
    intr = f"50,50,{(shape[1] - 1) / 2},{(shape[0] - 1) / 2}"
    doc = _classified(capsys, path, "--intrinsics", intr)
    assert doc["objects"] == []
    status, _, err = _run(capsys, ["classify", path])      # no intrinsics for that size
    _refused(status, err, "tiny.npy", "intrinsics")


def test_a_few_valid_pixels_give_no_object(tmp_path, capsys):
    depth = np.full((480, 640), np.nan, np.float32)
    depth[200:203, 300:303] = 1.0
    path = tmp_path / "few.png"
    save_depth_png(path, depth, KINECT_V1)
    doc = _classified(capsys, path)
    assert doc["objects"] == [] and doc["support"] is None
    status, out, err = _run(capsys, ["figures", path, "--out", tmp_path / "fig"])
    assert status == 0, err
    assert any((tmp_path / "fig").iterdir())
