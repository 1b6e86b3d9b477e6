"""Round trips and bad-input checks of perception.io and perception.lzf."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from perception import lzf
from perception.camera import KINECT_V1, Intrinsics, cloud_from_depth
from perception.errors import IntrinsicsError, ParameterError, ScanFormatError, WreathError
from perception.io import (FRAME_CAMERA, FRAME_FLIPPED, fit_intrinsics, load_labels_png,
                           load_scan, read_json, save_depth_png, save_labels_png, save_pcd,
                           save_ply, scan_from_array, sidecar_path, write_json)

HYP = settings(max_examples=25, deadline=None, derandomize=True, database=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture,
                                      HealthCheck.too_slow])


def _cloud(rng, n=200, z=(0.5, 2.0)):
    pts = rng.uniform(-0.5, 0.5, size=(n, 3))
    pts[:, 2] = rng.uniform(*z, size=n)
    return pts


def _organized(rng, h=24, w=32, holes=0.3, intr=None):
    intr = intr or Intrinsics(30.0, 31.0, 15.5, 11.5, width=w, height=h)
    depth = rng.uniform(0.6, 1.8, size=(h, w)).astype(np.float32)
    depth[rng.random((h, w)) < holes] = np.nan
    return cloud_from_depth(depth, intr), intr


# ------------------------------------------------------------------------------- LZF
@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(st.binary(max_size=3000))
def test_lzf_round_trip_random_bytes(data):
    packed = lzf.compress(data)
    assert lzf.decompress(packed, len(data)) == data
    assert len(packed) <= len(data) + len(data) // 32 + 1


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(st.lists(st.sampled_from([b"\x00\x00\xc0\x7f", b"ab", b"xyz", b"\x01"]), max_size=800),
       st.integers(3, 6))
def test_lzf_round_trip_repetitive(chunks, min_match):
    data = b"".join(chunks)
    packed = lzf.compress(data, min_match=min_match)
    assert lzf.decompress(packed) == data
    if len(data) > 600:
        assert len(packed) < len(data) / 2  # runs really are back-references


def test_lzf_long_overlapping_run_and_offset_limit():
    rng = np.random.default_rng(0)
    block = rng.integers(0, 256, 9000, dtype=np.uint8).tobytes()
    data = b"\x00" * 5000 + block + block + b"\x07" * 999
    packed = lzf.compress(data)
    assert lzf.decompress(packed, len(data)) == data
    # 9000 bytes back lies beyond the 8192-byte window: the second block is mostly literal
    assert len(packed) > len(block)


def test_lzf_decompress_rejects_corrupt_blocks():
    good = lzf.compress(b"hello hello hello hello")
    with pytest.raises(lzf.LZFError):
        lzf.decompress(good, 5)              # wrong expected size
    with pytest.raises(lzf.LZFError):
        lzf.decompress(b"\x05ab")            # literal run past the end
    with pytest.raises(lzf.LZFError):
        lzf.decompress(b"\x00a\x20\x05")     # reference before the start
    with pytest.raises(lzf.LZFError):
        lzf.decompress(b"\x00a\xe0")         # ends inside a reference


def test_lzf_hand_made_block():
    # literal "abc", then a reference of length 5, offset 3 (overlapping): "abcabcab"
    block = bytes([2]) + b"abc" + bytes([(5 - 2) << 5 | 0, 2])
    assert lzf.decompress(block) == b"abcabcab"


# ------------------------------------------------------------------------------- depth PNG
def test_depth_png_round_trip_and_sidecar(tmp_path):
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 3.0, size=(480, 640)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = np.nan
    depth[0, 0] = 70.0                           # clipped to 65535 units
    depth[0, 1] = 0.0002                         # rounds to 0 = missing
    path = tmp_path / "scan.png"
    save_depth_png(path, depth, KINECT_V1, depth_scale=1000.0)
    side = json.loads(sidecar_path(path).read_text())
    assert side == {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "depth_scale": 1000.0,
                    "width": 640, "height": 480}
    scan = load_scan(path)
    assert scan.organized and scan.points_m.shape == (480, 640, 3)
    assert scan.depth_scale == 1000.0 and scan.intrinsics == KINECT_V1
    z = scan.depth_m
    finite = np.isfinite(depth) & (depth > 0.0005) & (depth < 60)
    assert np.array_equal(np.isfinite(z[1:, :]), finite[1:, :])
    assert np.max(np.abs(z[finite] - depth[finite])) <= 0.0005 + 1e-6
    assert z[0, 0] == pytest.approx(65.535)
    assert np.isnan(z[0, 1])
    # the cloud is the back-projection of the depth
    np.testing.assert_allclose(scan.points_m, cloud_from_depth(z, KINECT_V1), equal_nan=True)
    assert not scan.points_m.flags.writeable


def test_depth_scale_precedence(tmp_path):
    depth = np.full((480, 640), 1.5, dtype=np.float32)
    path = tmp_path / "tum.png"
    save_depth_png(path, depth, KINECT_V1, depth_scale=5000.0)
    assert float(np.nanmedian(load_scan(path).depth_m)) == pytest.approx(1.5)
    # an explicit argument wins over the sidecar
    assert float(np.nanmedian(load_scan(path, depth_scale=1000).depth_m)) == pytest.approx(7.5)
    # without sidecar: default 1000 units per metre
    sidecar_path(path).unlink()
    scan = load_scan(path)
    assert scan.depth_scale == 1000.0 and scan.intrinsics == KINECT_V1
    assert float(np.nanmedian(scan.depth_m)) == pytest.approx(7.5)


def test_intrinsics_precedence_and_size(tmp_path):
    depth = np.full((240, 320), 1.0, dtype=np.float32)
    intr = Intrinsics(300.0, 301.0, 160.0, 120.0, width=320, height=240)
    path = tmp_path / "small.png"
    save_depth_png(path, depth, intr)
    assert load_scan(path).intrinsics == intr
    given = load_scan(path, intrinsics="250,251,159.5,119.5").intrinsics
    assert (given.fx, given.fy, given.cx, given.cy, given.width, given.height) == \
        (250, 251, 159.5, 119.5, 320, 240)
    obj = load_scan(path, intrinsics=Intrinsics(200, 200, 150, 100)).intrinsics
    assert (obj.width, obj.height) == (320, 240)
    with pytest.raises(IntrinsicsError, match="small.png.*320x240.*centre"):
        load_scan(path, intrinsics="525,525,319.5,239.5")   # cy outside a 240-row image
    with pytest.raises(IntrinsicsError, match="four numbers"):
        load_scan(path, intrinsics="525,525")
    with pytest.raises(IntrinsicsError, match="positive"):
        load_scan(path, intrinsics="-5,525,100,100")
    sidecar_path(path).unlink()
    with pytest.raises(IntrinsicsError, match="Kinect v1 defaults"):
        load_scan(path)


def test_sidecar_inconsistent_or_bad(tmp_path):
    depth = np.full((480, 640), 1.0, dtype=np.float32)
    path = tmp_path / "s.png"
    save_depth_png(path, depth, KINECT_V1)
    side = sidecar_path(path)
    side.write_text(json.dumps({"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5,
                                "width": 320, "height": 240}))
    with pytest.raises(IntrinsicsError, match=r"s\.json.*320x240"):
        load_scan(path)
    side.write_text('{"fx": 525, "fy": 525}')
    with pytest.raises(IntrinsicsError, match="not cx, cy"):
        load_scan(path)
    side.write_text('{"fx": "big", "fy": 525, "cx": 1, "cy": 1}')
    with pytest.raises(ScanFormatError, match="'fx' must be a number"):
        load_scan(path)
    side.write_text('{"depth_scale": 0}')
    with pytest.raises(WreathError, match="depth_scale"):
        load_scan(path)
    side.write_text("{not json")
    with pytest.raises(ScanFormatError, match="not valid JSON"):
        load_scan(path)
    side.write_text('{"depth_scale": 5000}')   # depth scale alone is fine
    assert load_scan(path).depth_scale == 5000.0


def test_labels_png_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    obj = rng.integers(-1, 255, size=(48, 64))
    face = rng.integers(-1, 255, size=(48, 64))
    path = tmp_path / "scan.labels.png"
    save_labels_png(path, obj, face)
    o2, f2 = load_labels_png(path)
    assert np.array_equal(o2, obj) and np.array_equal(f2, face)
    with pytest.raises(ParameterError, match="-1..254"):
        save_labels_png(path, obj + 300, face)
    with pytest.raises(ParameterError, match="one shape"):
        save_labels_png(path, obj, face[:10])


# ------------------------------------------------------------------------------- JSON
def test_json_atomic_and_strict(tmp_path):
    path = tmp_path / "doc.json"
    write_json(path, {"a": [1, 2.5, None], "b": "x"})
    assert read_json(path) == {"a": [1, 2.5, None], "b": "x"}
    assert not [p for p in tmp_path.iterdir() if p.name != "doc.json"]  # no temp file left
    with pytest.raises(ParameterError, match="doc.json"):
        write_json(path, {"a": float("nan")})
    assert read_json(path) == {"a": [1, 2.5, None], "b": "x"}  # untouched by the failed write
    path.write_text('{"a": NaN}')
    with pytest.raises(ScanFormatError, match="not valid JSON"):
        read_json(path)
    path.write_text('{"a": 1, "a": 2}')
    with pytest.raises(ScanFormatError, match="duplicate"):
        read_json(path)
    path.write_bytes(b"\xff\xfe")
    with pytest.raises(ScanFormatError, match="UTF-8"):
        read_json(path)
    with pytest.raises(ScanFormatError, match="no such file"):
        read_json(tmp_path / "missing.json")


# ------------------------------------------------------------------------------- PLY / PCD / xyz
ENCODINGS_PLY = ["ascii", "binary_little_endian", "binary_big_endian"]
ENCODINGS_PCD = ["ascii", "binary", "binary_compressed"]


@pytest.mark.parametrize("encoding", ENCODINGS_PLY)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_ply_round_trip(tmp_path, encoding, dtype):
    rng = np.random.default_rng(3)
    pts = _cloud(rng).astype(dtype)
    nrm = rng.normal(size=pts.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[np.einsum("ij,ij->i", nrm, pts) > 0] *= -1          # towards the camera already
    col = rng.integers(0, 256, size=pts.shape, dtype=np.uint8)
    lab = rng.integers(-1, 9, size=len(pts))
    path = tmp_path / f"c_{encoding}.ply"
    save_ply(path, pts, normals=nrm, colors=col, labels=lab, encoding=encoding)
    scan = load_scan(path)
    assert not scan.organized and scan.intrinsics is None and scan.frame == FRAME_CAMERA
    np.testing.assert_allclose(scan.points_m, pts.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_allclose(scan.normals, nrm, atol=2e-7)
    assert np.array_equal(scan.colors, col) and np.array_equal(scan.labels, lab)
    assert len(scan.content_hash) == 64


@pytest.mark.parametrize("encoding", ENCODINGS_PCD)
def test_pcd_round_trip_organized(tmp_path, encoding):
    rng = np.random.default_rng(4)
    cloud, intr = _organized(rng)
    col = rng.integers(0, 256, size=cloud.shape, dtype=np.uint8)
    path = tmp_path / f"o_{encoding}.pcd"
    save_pcd(path, cloud, colors=col, encoding=encoding)
    scan = load_scan(path)
    assert scan.organized and scan.points_m.shape == cloud.shape
    np.testing.assert_array_equal(scan.points_m, cloud)
    assert np.array_equal(scan.colors, col)
    fit = scan.intrinsics
    assert fit is not None and (fit.width, fit.height) == (intr.width, intr.height)
    for a, b in zip((fit.fx, fit.fy, fit.cx, fit.cy), (intr.fx, intr.fy, intr.cx, intr.cy)):
        assert a == pytest.approx(b, abs=1e-3)
    # given intrinsics override the fit
    assert load_scan(path, intrinsics="29,29,15,11").intrinsics.fx == 29


@pytest.mark.parametrize("encoding", ENCODINGS_PCD)
def test_pcd_round_trip_unorganized_with_normals(tmp_path, encoding):
    rng = np.random.default_rng(5)
    pts = _cloud(rng, 300).astype(np.float32)
    pts[::7] = np.nan                                    # dropped on reading
    nrm = np.tile(np.array([0, 0, -1.0], np.float32), (len(pts), 1))
    path = tmp_path / f"u_{encoding}.pcd"
    save_pcd(path, pts, encoding=encoding, normals=nrm)
    scan = load_scan(path)
    keep = np.isfinite(pts).all(axis=1)
    np.testing.assert_array_equal(scan.points_m, pts[keep])
    np.testing.assert_allclose(scan.normals, nrm[keep])
    assert scan.colors is None and scan.intrinsics is None


@HYP
@given(n=st.integers(1, 400), use_f64=st.booleans(), with_normals=st.booleans(),
       with_colors=st.booleans(), enc=st.sampled_from(ENCODINGS_PLY), seed=st.integers(0, 999))
def test_ply_round_trip_property(tmp_path, n, use_f64, with_normals, with_colors, enc, seed):
    rng = np.random.default_rng(seed)
    pts = _cloud(rng, n, z=(0.01, 50.0)).astype(np.float64 if use_f64 else np.float32)
    nrm = None
    if with_normals:
        nrm = rng.normal(size=pts.shape) + 1e-3
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    col = rng.integers(0, 256, size=pts.shape, dtype=np.uint8) if with_colors else None
    path = tmp_path / "p.ply"
    save_ply(path, pts, normals=nrm, colors=col, encoding=enc)
    scan = load_scan(path)
    np.testing.assert_array_equal(scan.points_m, pts.astype(np.float32))
    if with_normals:
        expect = np.where(np.einsum("ij,ij->i", nrm, pts)[:, None] > 0, -nrm, nrm)
        np.testing.assert_allclose(scan.normals, expect, atol=1e-6)
        assert (np.einsum("ij,ij->i", scan.normals, scan.points_m) <= 1e-6).all()
    else:
        assert scan.normals is None
    assert (scan.colors is None) == (not with_colors)
    if with_colors:
        assert np.array_equal(scan.colors, col)


@HYP
@given(h=st.integers(2, 30), w=st.integers(2, 30), holes=st.floats(0, 0.9),
       with_colors=st.booleans(), enc=st.sampled_from(ENCODINGS_PCD), seed=st.integers(0, 999))
def test_pcd_round_trip_property(tmp_path, h, w, holes, with_colors, enc, seed):
    rng = np.random.default_rng(seed)
    intr = Intrinsics(40.0, 40.0, (w - 1) / 2, (h - 1) / 2, width=w, height=h)
    cloud, _ = _organized(rng, h, w, holes, intr)
    cloud[0, 0] = (0.1, 0.1, 1.0)                # at least one finite point
    col = rng.integers(0, 256, size=cloud.shape, dtype=np.uint8) if with_colors else None
    path = tmp_path / "p.pcd"
    save_pcd(path, cloud, colors=col, encoding=enc)
    scan = load_scan(path)
    np.testing.assert_array_equal(scan.points_m, cloud)
    if with_colors:
        assert np.array_equal(scan.colors, col)


def test_minus_z_cloud_is_turned_into_the_camera_frame(tmp_path):
    rng = np.random.default_rng(6)
    pts = _cloud(rng)
    gl = pts * np.array([1, -1, -1])          # an OpenGL-style capture looks down -z
    path = tmp_path / "gl.ply"
    save_ply(path, gl)
    scan = load_scan(path)
    assert scan.frame == FRAME_FLIPPED
    np.testing.assert_allclose(scan.points_m, pts.astype(np.float32), atol=1e-7)
    assert load_scan(tmp_path / "gl.ply").content_hash == scan.content_hash


def test_xyz_text(tmp_path):
    path = tmp_path / "pts.xyz"
    path.write_text("# x y z\n0 0 1\n0.1, 0.2, 1.5\n\n-0.1 0.3 2\n")
    scan = load_scan(path)
    np.testing.assert_allclose(scan.points_m, [[0, 0, 1], [0.1, 0.2, 1.5], [-0.1, 0.3, 2]],
                               rtol=1e-6)
    path.write_text("0 0 1 0 0 -1\n0 1 1 0 0 1\n")
    scan = load_scan(path)
    np.testing.assert_allclose(scan.normals, [[0, 0, -1], [0, 0, -1]])
    path.write_text("0 0 1\n0 1\n")
    with pytest.raises(ScanFormatError, match="line 2 has 2 columns"):
        load_scan(path)
    path.write_text("0 0 1 5\n")
    with pytest.raises(ScanFormatError, match="4 columns"):
        load_scan(path)
    path.write_text("0 zero 1\n")
    with pytest.raises(ScanFormatError, match="not a number"):
        load_scan(path)


# ------------------------------------------------------------------------------- arrays
def test_scan_from_array_kinds():
    rng = np.random.default_rng(7)
    depth = rng.uniform(0.5, 2, size=(480, 640)).astype(np.float32)
    s = scan_from_array(depth)
    assert s.organized and s.intrinsics == KINECT_V1 and s.path is None
    np.testing.assert_allclose(s.depth_m, depth)
    cloud, intr = _organized(rng)
    s = scan_from_array(cloud)
    assert s.organized and s.intrinsics.fx == pytest.approx(intr.fx, abs=1e-3)
    pts = _cloud(rng)
    s = scan_from_array(pts)
    assert not s.organized and s.depth_m is None and s.points_m.shape == (200, 3)
    assert s.content_hash == scan_from_array(pts.copy()).content_hash
    assert s.content_hash != scan_from_array(pts + 1e-3).content_hash
    with pytest.raises(ScanFormatError, match="shape"):
        scan_from_array(np.zeros((4, 4, 4)))
    with pytest.raises(ScanFormatError, match="NaN"):
        scan_from_array(np.full((10, 3), np.nan))
    with pytest.raises(ScanFormatError, match="missing"):
        scan_from_array(np.zeros((480, 640)))
    with pytest.raises(ScanFormatError, match="<U"):
        scan_from_array(np.array([["a", "b", "c"]]))


def test_npy_files(tmp_path):
    rng = np.random.default_rng(8)
    depth = rng.uniform(0.5, 2, size=(480, 640)).astype(np.float32)
    np.save(tmp_path / "d.npy", depth)
    s = load_scan(tmp_path / "d.npy")
    np.testing.assert_allclose(s.depth_m, depth)
    assert s.content_hash == __import__("hashlib").sha256(
        (tmp_path / "d.npy").read_bytes()).hexdigest()
    np.save(tmp_path / "mm.npy", (depth * 1000).astype(np.uint16))
    assert float(np.nanmedian(load_scan(tmp_path / "mm.npy").depth_m)) == \
        pytest.approx(float(np.median(depth)), abs=1e-3)
    cloud, _ = _organized(rng)
    np.save(tmp_path / "o.npy", cloud)
    assert load_scan(tmp_path / "o.npy").points_m.shape == cloud.shape
    np.save(tmp_path / "s.npy", np.array(["a", "b"]))
    with pytest.raises(ScanFormatError, match="s.npy"):
        load_scan(tmp_path / "s.npy")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ScanFormatError, match="obj.npy.*pickled"):
        load_scan(tmp_path / "obj.npy")
    np.save(tmp_path / "w.npy", np.zeros((2, 3, 4)))
    with pytest.raises(ScanFormatError, match=r"w.npy.*shape \(2, 3, 4\)"):
        load_scan(tmp_path / "w.npy")
    (tmp_path / "t.npy").write_bytes((tmp_path / "d.npy").read_bytes()[:1000])
    with pytest.raises(ScanFormatError, match="t.npy"):
        load_scan(tmp_path / "t.npy")


def test_fit_intrinsics_rejects_non_pinhole():
    rng = np.random.default_rng(9)
    cloud = rng.uniform(0.5, 2, size=(20, 30, 3))        # not a pixel grid at all
    intr, rms = fit_intrinsics(cloud)
    assert intr is None or rms > 1.0
    s = scan_from_array(cloud)
    assert s.intrinsics is None and "no intrinsics" in s.notes[-1]


# ------------------------------------------------------------------------------- bad input
def _write_depth(tmp_path, name="ok.png"):
    depth = np.full((480, 640), 1.0, dtype=np.float32)
    path = tmp_path / name
    save_depth_png(path, depth, KINECT_V1)
    return path


def test_bad_files_raise_one_line_wreath_errors(tmp_path):
    import cv2
    good = _write_depth(tmp_path)
    data = good.read_bytes()
    cases = {}
    cases["missing"] = (tmp_path / "nope.png", "no such file")
    (tmp_path / "empty.png").write_bytes(b"")
    cases["empty"] = (tmp_path / "empty.png", "empty")
    (tmp_path / "trunc.png").write_bytes(data[: len(data) // 2])
    cases["trunc"] = (tmp_path / "trunc.png", "truncated")
    bad = bytearray(data)
    bad[60] ^= 0xFF
    (tmp_path / "crc.png").write_bytes(bytes(bad))
    cases["crc"] = (tmp_path / "crc.png", "CRC")
    cv2.imwrite(str(tmp_path / "eight.png"), np.full((480, 640), 9, np.uint8))
    cases["8bit"] = (tmp_path / "eight.png", "8-bit")
    cv2.imwrite(str(tmp_path / "rgb.png"), np.full((480, 640, 3), 9, np.uint16))
    cases["colour"] = (tmp_path / "rgb.png", "colour")
    cv2.imwrite(str(tmp_path / "zero.png"), np.zeros((480, 640), np.uint16))
    cases["allmissing"] = (tmp_path / "zero.png", "missing")
    (tmp_path / "notpng.png").write_bytes(b"hello world, not an image")
    cases["notpng"] = (tmp_path / "notpng.png", "not a PNG")
    (tmp_path / "scan.obj").write_text("v 0 0 0\n")
    cases["ext"] = (tmp_path / "scan.obj", "unknown scan extension")
    cases["dir"] = (tmp_path, "unknown scan extension")
    (tmp_path / "d.ply").mkdir()
    cases["dir2"] = (tmp_path / "d.ply", "directory")
    cv2.imwrite(str(tmp_path / "eight.tiff"), np.full((48, 64), 9, np.uint8))
    cases["tiff8"] = (tmp_path / "eight.tiff", "uint8 TIFF")
    (tmp_path / "trunc.tiff").write_bytes(b"II*\x00" + b"\x00" * 10)
    cases["tifftrunc"] = (tmp_path / "trunc.tiff", "truncated or corrupt")
    (tmp_path / "nan.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
                                       b"property float y\nproperty float z\nend_header\n"
                                       b"nan nan nan\nnan 0 1\n")
    cases["nanply"] = (tmp_path / "nan.ply", "NaN")
    (tmp_path / "count.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                                         b"property float y\nproperty float z\nend_header\n0 0 1\n")
    cases["plycount"] = (tmp_path / "count.ply", "3 vertices")
    (tmp_path / "count.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
                                         b"COUNT 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n"
                                         b"0 0 1\n0 0 2\n")
    cases["pcdcount"] = (tmp_path / "count.pcd", "point count mismatch")
    (tmp_path / "hdr.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\n"
                                       b"WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n0 0 1\n")
    cases["pcdhdr"] = (tmp_path / "hdr.pcd", "inconsistent")
    (tmp_path / "pts.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
                                       b"WIDTH 2\nHEIGHT 1\nPOINTS 3\nDATA ascii\n0 0 1\n")
    cases["pcdpoints"] = (tmp_path / "pts.pcd", "POINTS 3 but WIDTH x HEIGHT")
    for key, (path, words) in cases.items():
        with pytest.raises(WreathError) as info:
            load_scan(path)
        msg = str(info.value)
        assert "\n" not in msg, key
        assert words in msg, (key, msg)
        assert Path(path).name in msg, (key, msg)
    with pytest.raises(ParameterError, match="depth_scale"):
        load_scan(good, depth_scale=-1)
    with pytest.raises(ScanFormatError):
        load_scan(None)


def test_decoder_messages_stay_off_stderr(tmp_path, capfd):
    good = _write_depth(tmp_path)
    data = good.read_bytes()
    (tmp_path / "t.png").write_bytes(data[:-40])
    for _ in range(2):
        with pytest.raises(ScanFormatError):
            load_scan(tmp_path / "t.png")
    (tmp_path / "t.tiff").write_bytes(b"II*\x00\x08\x00\x00\x00" + b"\xff" * 64)
    with pytest.raises(ScanFormatError):
        load_scan(tmp_path / "t.tiff")
    out, err = capfd.readouterr()
    assert err == ""


def test_writers_validate(tmp_path):
    with pytest.raises(ParameterError, match="encoding"):
        save_ply(tmp_path / "a.ply", np.zeros((3, 3)), encoding="utf8")
    with pytest.raises(ParameterError, match="encoding"):
        save_pcd(tmp_path / "a.pcd", np.zeros((3, 3)), encoding="zip")
    with pytest.raises(ParameterError, match="colors"):
        save_ply(tmp_path / "a.ply", np.zeros((3, 3)), colors=np.zeros((2, 3)))
    with pytest.raises(ParameterError, match=r"\(N, 3\)"):
        save_pcd(tmp_path / "a.pcd", np.zeros((3, 2)))
    with pytest.raises(IntrinsicsError):
        save_depth_png(tmp_path / "a.png", np.ones((240, 320)), KINECT_V1)
    with pytest.raises(ParameterError, match=".png"):
        save_depth_png(tmp_path / "a.tiff", np.ones((480, 640)), KINECT_V1)
    with pytest.raises(ScanFormatError, match="cannot write"):
        save_ply(tmp_path / "no" / "dir" / "a.ply", np.ones((3, 3)))


def test_pcd_binary_compressed_layout_is_column_wise(tmp_path):
    """A hand-built PCL-style block: sizes, then LZF of x... y... z... rgb..."""
    x = np.array([0.1, 0.2], np.float32)
    y = np.array([0.3, 0.4], np.float32)
    z = np.array([1.0, 2.0], np.float32)
    rgb = np.array([0x00FF8000, 0x000000FF], np.uint32).view(np.float32)   # packed float rgb
    raw = x.tobytes() + y.tobytes() + z.tobytes() + rgb.tobytes()
    packed = lzf.compress(raw)
    head = (b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\n"
            b"COUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n"
            b"DATA binary_compressed\n")
    path = tmp_path / "h.pcd"
    path.write_bytes(head + struct.pack("<II", len(packed), len(raw)) + packed)
    scan = load_scan(path)
    np.testing.assert_array_equal(scan.points_m, np.stack([x, y, z], 1))
    assert scan.colors.tolist() == [[255, 128, 0], [0, 0, 255]]


def test_pcd_count_fields_and_type_combinations(tmp_path):
    rng = np.random.default_rng(10)
    n = 5
    rec = np.zeros(n, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("fpfh", "<f4", (3,)),
                             ("i", "<i2"), ("rgba", "<u4"), ("u", "<u8")])
    rec["x"], rec["y"], rec["z"] = rng.uniform(0, 1, n), rng.uniform(0, 1, n), 1 + rng.random(n)
    rec["fpfh"] = rng.random((n, 3))
    rec["rgba"] = 0xFF102030
    head = ("VERSION 0.7\nFIELDS x y z fpfh i rgba u\nSIZE 8 8 8 4 2 4 8\nTYPE F F F F I U U\n"
            f"COUNT 1 1 1 3 1 1 1\nWIDTH {n}\nHEIGHT 1\nPOINTS {n}\n").encode()
    (tmp_path / "b.pcd").write_bytes(head + b"DATA binary\n" + rec.tobytes())
    cols = [np.ascontiguousarray(rec[f]).tobytes() for f in rec.dtype.names]
    raw = b"".join(cols)
    packed = lzf.compress(raw)
    (tmp_path / "c.pcd").write_bytes(head + b"DATA binary_compressed\n"
                                     + struct.pack("<II", len(packed), len(raw)) + packed)
    lines = "\n".join(" ".join([repr(float(r["x"])), repr(float(r["y"])), repr(float(r["z"]))]
                               + [repr(float(v)) for v in r["fpfh"]]
                               + [str(int(r["i"])), str(int(r["rgba"])), "0"]) for r in rec)
    (tmp_path / "a.pcd").write_bytes(head + b"DATA ascii\n" + lines.encode() + b"\n")
    expect = np.stack([rec["x"], rec["y"], rec["z"]], 1).astype(np.float32)
    for name in ("a.pcd", "b.pcd", "c.pcd"):
        scan = load_scan(tmp_path / name)
        np.testing.assert_array_equal(scan.points_m, expect)
        assert scan.colors.tolist() == [[0x10, 0x20, 0x30]] * n
    bad = head.replace(b"SIZE 8 8 8 4 2 4 8", b"SIZE 8 8 8 4 3 4 8")
    (tmp_path / "d.pcd").write_bytes(bad + b"DATA binary\n" + rec.tobytes())
    with pytest.raises(ScanFormatError, match="TYPE I with SIZE 3"):
        load_scan(tmp_path / "d.pcd")


def test_ply_skips_unknown_properties_and_faces(tmp_path):
    n = 4
    vert = np.zeros(n, dtype=[("x", ">f4"), ("quality", ">u2"), ("y", ">f4"), ("z", ">f4"),
                              ("red", ">u1"), ("green", ">u1"), ("blue", ">u1"),
                              ("alpha", ">u1"), ("extra", ">f8")])
    vert["x"] = [0, 1, 0, 1]
    vert["y"] = [0, 0, 1, 1]
    vert["z"] = 2.0
    vert["red"] = 200
    faces = b"".join(struct.pack(">Biii", 3, 0, 1, 2) for _ in range(2))
    head = (f"ply\nformat binary_big_endian 1.0\ncomment test\nelement vertex {n}\n"
            "property float x\nproperty ushort quality\nproperty float y\nproperty float z\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
            "property double extra\nelement face 2\nproperty list uchar int vertex_indices\n"
            "end_header\n").encode()
    (tmp_path / "f.ply").write_bytes(head + vert.tobytes() + faces)
    scan = load_scan(tmp_path / "f.ply")
    np.testing.assert_array_equal(scan.points_m[:, 0], [0, 1, 0, 1])
    assert (scan.colors[:, 0] == 200).all()
    # a face element *before* the vertices is walked over
    head2 = (f"ply\nformat binary_big_endian 1.0\nelement face 2\n"
             "property list uchar int vertex_indices\n"
             f"element vertex {n}\nproperty float x\nproperty ushort quality\nproperty float y\n"
             "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
             "property uchar alpha\nproperty double extra\nend_header\n").encode()
    (tmp_path / "g.ply").write_bytes(head2 + faces + vert.tobytes())
    np.testing.assert_array_equal(load_scan(tmp_path / "g.ply").points_m, scan.points_m)
    # ascii with faces after the vertices and a float colour in [0, 1]
    txt = (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n"
           b"property double z\nproperty float red\nproperty float green\nproperty float blue\n"
           b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"
           b"0 0 1 1.0 0.5 0\n1 0 1 0 0 1\n3 0 1 1\n")
    (tmp_path / "a.ply").write_bytes(txt)
    s = load_scan(tmp_path / "a.ply")
    assert s.colors.tolist() == [[255, 128, 0], [0, 0, 255]]


def test_tiff_depth_with_grabber_xml_and_float_tiff(tmp_path):
    import cv2
    rng = np.random.default_rng(11)
    mm = rng.integers(500, 3000, size=(480, 640)).astype(np.uint16)
    mm[:10] = 0
    path = tmp_path / "frame_1_depth.tiff"
    assert cv2.imwrite(str(path), mm, [cv2.IMWRITE_TIFF_COMPRESSION, 32773])  # PackBits
    s = load_scan(path)                              # no sidecar: mm, Kinect defaults
    assert s.intrinsics == KINECT_V1 and s.depth_scale == 1000.0
    np.testing.assert_allclose(s.depth_m[10:], mm[10:] / 1000.0, rtol=1e-6)
    assert np.isnan(s.depth_m[:10]).all()
    (tmp_path / "frame_1.xml").write_text(
        "<?xml version='1.0'?>\n<rgb><focal_length_x>1</focal_length_x></rgb>\n<depth>\n"
        "<focal_length_x>520</focal_length_x><focal_length_y>521</focal_length_y>\n"
        "<principal_point_x>320</principal_point_x><principal_point_y>240</principal_point_y>\n"
        "<z_multiplication_factor>0.0002</z_multiplication_factor>\n</depth>\n")
    s = load_scan(path)
    assert (s.intrinsics.fx, s.intrinsics.fy, s.intrinsics.cx) == (520, 521, 320)
    assert s.depth_scale == pytest.approx(5000.0)
    np.testing.assert_allclose(s.depth_m[10:], mm[10:] / 5000.0, rtol=1e-6)
    # a sidecar JSON wins over the XML
    write_json(tmp_path / "frame_1_depth.json", {"fx": 500, "fy": 500, "cx": 319.5, "cy": 239.5})
    s = load_scan(path)
    assert s.intrinsics.fx == 500 and s.depth_scale == 1000.0
    (tmp_path / "frame_1.xml").write_text("<depth><focal_length_x>x</focal_length_x></depth>")
    (tmp_path / "frame_1_depth.json").unlink()
    with pytest.raises(ScanFormatError, match="frame_1.xml"):
        load_scan(path)
    metres = np.full((48, 64), 1.25, np.float32)
    metres[0, 0] = np.nan
    assert cv2.imwrite(str(tmp_path / "m.tif"), metres)
    s = load_scan(tmp_path / "m.tif", intrinsics="60,60,31.5,23.5")
    assert s.depth_scale is None and float(np.nanmax(s.depth_m)) == pytest.approx(1.25)
    assert np.isnan(s.depth_m[0, 0])
    assert cv2.imwrite(str(tmp_path / "c.tiff"), np.zeros((8, 8, 3), np.uint16))
    with pytest.raises(ScanFormatError, match="3-channel"):
        load_scan(tmp_path / "c.tiff")


def test_pcd_ascii_rgb_packed_float_and_uint_text(tmp_path):
    """PCL writes an F4 ``rgb`` in ascii files as the uint32 of its bits; old files as a float."""
    bits = np.array([0x00FF8000, 0x000000FF], np.uint32)
    as_float = bits.view(np.float32)
    text = (b"VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
            b"WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n"
            + f"0 0 1 {int(bits[0])}\n0 0 2 {float(as_float[1])!r}\n".encode())
    (tmp_path / "a.pcd").write_bytes(text)
    assert load_scan(tmp_path / "a.pcd").colors.tolist() == [[255, 128, 0], [0, 0, 255]]


# ------------------------------------------------------------------------------- interop
@pytest.mark.parametrize("encoding", ENCODINGS_PCD)
def test_open3d_reads_our_pcd_and_we_read_its(tmp_path, encoding):
    """A third-party LZF/PCD reader (Open3D, a bench peer) agrees with our writer and reader."""
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(12)
    cloud, _ = _organized(rng, 48, 64)
    col = rng.integers(0, 256, size=cloud.shape, dtype=np.uint8)
    path = tmp_path / f"w_{encoding}.pcd"
    save_pcd(path, cloud, colors=col, encoding=encoding)
    pc = o3d.io.read_point_cloud(str(path), remove_nan_points=False)
    ok = np.isfinite(cloud.reshape(-1, 3)).all(axis=1)
    got = np.asarray(pc.points)
    assert got.shape == (cloud.shape[0] * cloud.shape[1], 3)
    np.testing.assert_array_equal(got[ok].astype(np.float32), cloud.reshape(-1, 3)[ok])
    np.testing.assert_allclose(np.asarray(pc.colors)[ok] * 255, col.reshape(-1, 3)[ok], atol=0.51)
    theirs = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_cloud(rng, 300)))
    theirs.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (300, 3)))
    o3d.io.write_point_cloud(str(tmp_path / "o.pcd"), theirs, write_ascii=encoding == "ascii",
                             compressed=encoding == "binary_compressed")
    o3d.io.write_point_cloud(str(tmp_path / "o.ply"), theirs, write_ascii=encoding == "ascii")
    for name in ("o.pcd", "o.ply"):
        scan = load_scan(tmp_path / name)
        tol = 2e-5 if encoding == "ascii" else 1e-6     # Open3D's ascii keeps ~6 digits
        np.testing.assert_allclose(scan.points_m, np.asarray(theirs.points), atol=tol)
        np.testing.assert_allclose(scan.colors, np.asarray(theirs.colors) * 255, atol=1.0)


# ------------------------------------------------------------------------------- random schemas
_PLY_T = {"char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4",
          "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1", "float32": "f4",
          "float64": "f8"}


def _ascii_value(v, t):
    return repr(float(v)) if t[0] == "f" else str(int(v))


@HYP
@given(n=st.integers(1, 60), coord=st.sampled_from(["float", "double", "float32", "float64"]),
       extras=st.lists(st.sampled_from(sorted(_PLY_T)), max_size=5),
       order_seed=st.integers(0, 10 ** 6), colour=st.booleans(),
       enc=st.sampled_from(ENCODINGS_PLY), faces=st.integers(0, 3), seed=st.integers(0, 999))
def test_ply_random_schemas(tmp_path, n, coord, extras, order_seed, colour, enc, faces, seed):
    """Any property types in any order around x y z; faces after the vertices are ignored."""
    rng = np.random.default_rng(seed)
    props = [("x", coord), ("y", coord), ("z", coord)] + \
        [(f"extra{i}", t) for i, t in enumerate(extras)]
    if colour:
        props += [("red", "uchar"), ("green", "uchar"), ("blue", "uchar")]
    order = np.random.default_rng(order_seed).permutation(len(props))
    props = [props[i] for i in order]
    endian = {"binary_big_endian": ">"}.get(enc, "<")
    rec = np.zeros(n, dtype=[(p, endian + _PLY_T[t]) for p, t in props])
    for p, t in props:
        info = np.finfo if _PLY_T[t][0] == "f" else np.iinfo
        lim = info(_PLY_T[t])
        rec[p] = rng.uniform(max(lim.min, -1e6), min(lim.max, 1e6), n).astype(_PLY_T[t])
    pts = rng.uniform(-1, 1, (n, 3))
    pts[:, 2] = rng.uniform(0.5, 3, n)
    for i, c in enumerate("xyz"):
        rec[c] = pts[:, i]
    head = ["ply", f"format {enc} 1.0", "comment random schema", f"element vertex {n}"]
    head += [f"property {t} {p}" for p, t in props]
    if faces:
        head += [f"element face {faces}", "property list uchar int vertex_indices"]
    head.append("end_header")
    if enc == "ascii":
        body = "".join(" ".join(_ascii_value(r[p], _PLY_T[t]) for p, t in props) + "\n"
                       for r in rec).encode()
        body += b"3 0 0 0\n" * faces
    else:
        body = rec.tobytes() + (struct.pack(endian + "Biii", 3, 0, 0, 0) * faces)
    path = tmp_path / "r.ply"
    path.write_bytes(("\n".join(head) + "\n").encode() + body)
    scan = load_scan(path)
    np.testing.assert_array_equal(scan.points_m, np.stack([rec["x"], rec["y"], rec["z"]], 1)
                                  .astype(np.float32))
    if colour:
        assert np.array_equal(scan.colors, np.stack([rec["red"], rec["green"], rec["blue"]], 1))


_PCD_T = [("F", 4), ("F", 8), ("I", 1), ("I", 2), ("I", 4), ("I", 8), ("U", 1), ("U", 2),
          ("U", 4), ("U", 8)]


@HYP
@given(w=st.integers(1, 12), h=st.integers(1, 5), xyz_size=st.sampled_from([4, 8]),
       extras=st.lists(st.tuples(st.sampled_from(_PCD_T), st.integers(1, 4)), max_size=4),
       rgb=st.sampled_from([None, "rgb", "rgba"]), order_seed=st.integers(0, 10 ** 6),
       enc=st.sampled_from(ENCODINGS_PCD), seed=st.integers(0, 999))
def test_pcd_random_schemas(tmp_path, w, h, xyz_size, extras, rgb, order_seed, enc, seed):
    """Any TYPE/SIZE/COUNT fields in any order, in all three encodings, organized or not."""
    rng = np.random.default_rng(seed)
    n = w * h
    fields = [("x", ("F", xyz_size), 1), ("y", ("F", xyz_size), 1), ("z", ("F", xyz_size), 1)]
    fields += [(f"f{i}", ts, c) for i, (ts, c) in enumerate(extras)]
    if rgb:
        fields.append((rgb, ("F", 4) if rgb == "rgb" else ("U", 4), 1))
    order = np.random.default_rng(order_seed).permutation(len(fields))
    fields = [fields[i] for i in order]
    dt = lambda ts: {"F": "f", "I": "i", "U": "u"}[ts[0]] + str(ts[1])  # noqa: E731
    rec = np.zeros(n, dtype=[(f, "<" + dt(ts), (c,)) for f, ts, c in fields])
    for f, ts, c in fields:
        if ts[0] == "F":
            rec[f] = rng.uniform(-100, 100, (n, c))
        else:
            info = np.iinfo(dt(ts))
            rec[f] = rng.integers(max(info.min, -2 ** 31), min(info.max, 2 ** 31), (n, c))
    pts = rng.uniform(-1, 1, (n, 3))
    pts[:, 2] = rng.uniform(0.5, 3, n)
    pts[rng.random(n) < 0.2] = np.nan
    pts[0] = (0.0, 0.0, 1.0)
    for i, c in enumerate("xyz"):
        rec[c] = pts[:, i:i + 1]
    colours = rng.integers(0, 256, (n, 3), dtype=np.uint32)
    if rgb:
        packed = (np.uint32(255 if rgb == "rgba" else 0) << 24) | (colours[:, 0] << 16) \
            | (colours[:, 1] << 8) | colours[:, 2]
        rec[rgb] = (packed.view(np.float32) if rgb == "rgb" else packed)[:, None]
    head = ("# random\nVERSION 0.7\nFIELDS " + " ".join(f for f, _, _ in fields)
            + "\nSIZE " + " ".join(str(ts[1]) for _, ts, _ in fields)
            + "\nTYPE " + " ".join(ts[0] for _, ts, _ in fields)
            + "\nCOUNT " + " ".join(str(c) for _, _, c in fields)
            + f"\nWIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {enc}\n")
    if enc == "binary":
        body = rec.tobytes()
    elif enc == "binary_compressed":
        raw = b"".join(np.ascontiguousarray(rec[f]).tobytes() for f, _, _ in fields)
        packed_block = lzf.compress(raw)
        body = struct.pack("<II", len(packed_block), len(raw)) + packed_block
    else:
        def cell(f, ts, v):
            if f == "rgb":                       # PCL writes the bits of a float rgb as uint32
                return str(int(np.float32(v).view(np.uint32)))
            return ("nan" if np.isnan(v) else repr(float(v))) if ts[0] == "F" else str(int(v))
        body = "".join(" ".join(cell(f, ts, v) for f, ts, _ in fields for v in r[f]) + "\n"
                       for r in rec).encode()
    path = tmp_path / "r.pcd"
    path.write_bytes(head.encode() + body)
    scan = load_scan(path)
    want = np.stack([rec["x"][:, 0], rec["y"][:, 0], rec["z"][:, 0]], 1).astype(np.float32)
    if h > 1:
        np.testing.assert_array_equal(scan.points_m.reshape(-1, 3), want)
    else:
        np.testing.assert_array_equal(scan.points_m, want[np.isfinite(want).all(axis=1)])
    if rgb:
        got = scan.colors.reshape(-1, 3)
        expect = colours.astype(np.uint8)
        if h == 1:
            expect = expect[np.isfinite(want).all(axis=1)]
        assert np.array_equal(got, expect)
    else:
        assert scan.colors is None


def test_what_cannot_be_read_is_not_written(tmp_path):
    off_centre = Intrinsics(525, 525, 50.0, 239.5)          # principal point far left
    with pytest.raises(IntrinsicsError, match="centre"):
        save_depth_png(tmp_path / "x.png", np.ones((480, 640)), off_centre)
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "x.json").exists()


def test_absurd_depths_are_refused_not_segmented(tmp_path):
    """Regression: --depth-scale 1e-30 made depths of 1e33 m and the segmentation hung."""
    from perception.errors import ScanFormatError
    from perception.io import MAX_DEPTH_M
    png = tmp_path / "d.png"
    save_depth_png(png, np.full((480, 640), 1.0, np.float32), KINECT_V1)
    with pytest.raises(ScanFormatError, match=r"d\.png: depths reach .* depth_scale 1e-30"):
        load_scan(png, depth_scale=1e-30)
    far = tmp_path / "far.npy"
    np.save(far, np.full((48, 64), 2 * MAX_DEPTH_M, np.float32))
    with pytest.raises(ScanFormatError, match=r"far\.npy: depths reach 2e\+03 m.*metres"):
        load_scan(far, intrinsics="50,50,31.5,23.5")
    assert np.nanmax(load_scan(png, depth_scale=5000.0).depth_m) == pytest.approx(0.2)
