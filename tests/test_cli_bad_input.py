"""Every bad scan through the CLI: exit status 2, one line on stderr, no traceback.

``wreath segment`` loads each scan with ``bayes.cli._load`` before doing anything
else, so these cases exercise the loader's error path end to end (in-process
through ``bayes.cli.main`` and, for a few, as a real subprocess).
"""
from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bayes.cli import main
from perception.camera import KINECT_V1
from perception.io import save_depth_png, save_pcd, save_ply, sidecar_path

ROOT = Path(__file__).resolve().parents[1]


def _cases(d: Path) -> dict[str, tuple[list[str], str]]:
    """name -> (argv after 'segment', words the message must hold)."""
    import cv2
    good = d / "good.png"
    save_depth_png(good, np.full((480, 640), 1.0), KINECT_V1)
    png = good.read_bytes()
    c: dict[str, tuple[list[str], str]] = {}

    def put(name, data, words, extra=()):
        p = d / name
        p.write_bytes(data)
        c[name] = ([str(p), *extra], words)

    c["missing.png"] = ([str(d / "missing.png")], "no such file")
    put("empty.png", b"", "empty")
    put("truncated.png", png[: len(png) // 2], "truncated")
    bad = bytearray(png)
    bad[70] ^= 0x55
    put("corrupt.png", bytes(bad), "CRC")
    cv2.imwrite(str(d / "eight.png"), np.full((480, 640), 7, np.uint8))
    c["eight.png"] = ([str(d / "eight.png")], "8-bit")
    cv2.imwrite(str(d / "colour.png"), np.full((480, 640, 3), 7, np.uint8))
    c["colour.png"] = ([str(d / "colour.png")], "colour")
    cv2.imwrite(str(d / "allzero.png"), np.zeros((480, 640), np.uint16))
    c["allzero.png"] = ([str(d / "allzero.png")], "missing")
    cv2.imwrite(str(d / "small.png"), np.full((240, 320), 900, np.uint16))
    c["small.png"] = ([str(d / "small.png"), "--intrinsics", "525,525,319.5,239.5"],
                      "do not fit the 320x240 image")
    c["nointr.png"] = ([str(d / "small.png")], "Kinect v1 defaults")
    c["badintr.png"] = ([str(good), "--intrinsics", "525,abc"], "four numbers")
    c["negscale.png"] = ([str(good), "--depth-scale", "-5"], "depth_scale")
    shutil.copy(good, d / "side.png")
    sidecar_path(d / "side.png").write_text('{"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, '
                                            '"width": 320, "height": 240}')
    c["side.png"] = ([str(d / "side.png")], "320x240")
    shutil.copy(good, d / "sidejson.png")
    sidecar_path(d / "sidejson.png").write_text("{fx: 525")
    c["sidejson.png"] = ([str(d / "sidejson.png")], "not valid JSON")
    put("scan.obj", b"v 0 0 1\n", "unknown scan extension")
    put("notiff.tiff", b"this is not a tiff", "not a TIFF")
    cv2.imwrite(str(d / "eight.tiff"), np.full((48, 64), 7, np.uint8))
    c["eight.tiff"] = ([str(d / "eight.tiff")], "uint8 TIFF")
    # point clouds
    pts = np.array([[0, 0, 1.0], [0.1, 0, 1.0], [0, 0.1, 1.2]])
    save_ply(d / "ok.ply", pts, encoding="binary_little_endian")
    ply = (d / "ok.ply").read_bytes()
    put("trunc.ply", ply[:-5], "truncated")
    put("hdr.ply", ply.replace(b"property double y", b"property dubble y"), "unknown property type")
    put("noend.ply", ply.split(b"end_header")[0], "end_header")
    put("count.ply", ply.replace(b"element vertex 3", b"element vertex 30"), "truncated")
    put("nan.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                   b"property float z\nend_header\nnan nan nan\n", "NaN")
    put("face.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\n"
                    b"property float y\nproperty float z\nend_header\n1 0 0 1\n", "list properties")
    save_pcd(d / "ok.pcd", pts.astype(np.float32), encoding="binary_compressed")
    pcd = (d / "ok.pcd").read_bytes()
    put("trunc.pcd", pcd[:-4], "truncated")
    put("count.pcd", pcd.replace(b"POINTS 3", b"POINTS 4"), "POINTS 4")
    put("hdr.pcd", pcd.replace(b"SIZE 4 4 4", b"SIZE 4 4"), "inconsistent")
    put("type.pcd", pcd.replace(b"TYPE F F F", b"TYPE F F Q"), "TYPE Q")
    head, block = pcd.split(b"DATA binary_compressed\n")
    csize, usize = struct.unpack("<II", block[:8])
    put("size.pcd", head + b"DATA binary_compressed\n" + struct.pack("<II", csize, usize + 4)
        + block[8:], "point count mismatch")
    put("lzf.pcd", head + b"DATA binary_compressed\n" + block[:8] + b"\xff" * csize, "corrupt")
    put("ascii.pcd", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                     b"WIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n0 0 1\n0 0 2\n",
        "point count mismatch")
    put("nan.pcd", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                   b"WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\nnan nan nan\nnan nan nan\n", "NaN")
    put("garbage.pcd", bytes(range(256)) * 4, "malformed PCD header")
    put("text.xyz", b"1 2\n", "columns")
    np.save(d / "str.npy", np.array(["a", "b", "c"]))
    c["str.npy"] = ([str(d / "str.npy")], "<U1")
    np.save(d / "obj.npy", np.array([None, 1], dtype=object), allow_pickle=True)
    c["obj.npy"] = ([str(d / "obj.npy")], "pickled")
    np.save(d / "shape.npy", np.zeros((2, 2, 2, 2)))
    c["shape.npy"] = ([str(d / "shape.npy")], "shape (2, 2, 2, 2)")
    put("trunc.npy", (d / "shape.npy").read_bytes()[:40], "not a valid .npy")
    return c


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    return _cases(tmp_path_factory.mktemp("bad"))


def _check(status, err: str, words: str, target: str):
    lines = err.strip("\n").split("\n")
    assert status == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("wreath: error: ")
    assert words in lines[0], lines[0]
    assert Path(target).name in lines[0], lines[0]


def test_every_bad_input_in_process(cases, capsys):
    assert len(cases) >= 35
    for name, (argv, words) in sorted(cases.items()):
        status = main(["segment", *argv])
        out, err = capsys.readouterr()
        _check(status, err, words, argv[0])
        assert out == "", name


def _wreath() -> list[str]:
    exe = ROOT / ".venv" / "bin" / "wreath"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "bayes.cli"]


@pytest.mark.parametrize("name", ["truncated.png", "eight.png", "count.pcd", "trunc.ply",
                                  "missing.png"])
def test_bad_input_as_subprocess(cases, name):
    argv, words = cases[name]
    env = {k: v for k, v in os.environ.items() if k != "WREATH_DEBUG"}
    proc = subprocess.run([*_wreath(), "segment", *argv], capture_output=True, text=True,
                          timeout=120, cwd=ROOT, env=env)
    _check(proc.returncode, proc.stderr, words, argv[0])
    assert proc.stdout == ""


def test_load_helper_passes_the_scan_options(tmp_path):
    """``_load`` is the one door: --intrinsics and --depth-scale reach load_scan."""
    from bayes.cli import _load, build_parser
    path = tmp_path / "s.png"
    save_depth_png(path, np.full((480, 640), 1.0), KINECT_V1, depth_scale=5000)
    args = build_parser().parse_args(["segment", str(path), "--intrinsics", "500,501,320,240",
                                      "--depth-scale", "1000"])
    scan = _load(str(path), args)
    assert (scan.intrinsics.fx, scan.intrinsics.fy) == (500, 501)
    assert scan.depth_scale == 1000 and float(np.nanmedian(scan.depth_m)) == pytest.approx(5.0)
