"""Every real scan in shared/data/real loads, with counts and ranges as SOURCES.md states."""
from __future__ import annotations

import functools
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from perception.io import FRAME_CAMERA, FRAME_FLIPPED, load_scan

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
pytestmark = pytest.mark.skipif(not REAL.is_dir(), reason=f"real scans not found at {REAL}")

GRAB = REAL / "pcl" / "grabber_sequences"
FRAMES = ["20121214T142255.814212", "20121214T142256.068683", "20121214T142256.332395"]


@functools.lru_cache(maxsize=None)
def _scan(path: Path, **kw):
    """Each big file is read once per session (a Scan is read-only, so sharing is safe)."""
    return load_scan(path, **kw)


def _header(path: Path) -> dict:
    head = path.read_bytes()[:2000].split(b"\nDATA")[0].decode("ascii")
    return {ln.split()[0]: ln.split()[1:] for ln in head.splitlines()
            if ln and not ln.startswith("#")}


# -------------------------------------------------------------------------- PCL PCDs
@pytest.mark.parametrize("name, finite, fx, cx, cy", [
    ("pcl/milk_cartoon_all_small_clorox.pcd", 241_407, 525.0, 319.5, 239.5),
    ("pcl/table_scene_mug_stereo_textured.pcd", 209_280, 964.4, 319.8, 223.4),
    (f"pcl/grabber_sequences/frame_{FRAMES[0]}.pcd", 271_575, 525.0, 320.0, 240.0),
])
def test_organized_pcl_clouds(name, finite, fx, cx, cy):
    path = REAL / name
    hdr = _header(path)
    assert b"\nDATA binary_compressed\n" in path.read_bytes()[:2000]
    assert int(hdr["POINTS"][0]) == 307_200
    scan = _scan(path)
    assert scan.organized and scan.points_m.shape == (int(hdr["HEIGHT"][0]),
                                                      int(hdr["WIDTH"][0]), 3) == (480, 640, 3)
    assert scan.n_valid == finite
    assert scan.frame == FRAME_CAMERA
    assert scan.content_hash == hashlib.sha256(path.read_bytes()).hexdigest()
    # PCL stores rgba for every pixel, also the invalid ones
    assert scan.colors is not None and scan.colors.shape == (480, 640, 3)
    intr = scan.intrinsics
    assert intr.fx == pytest.approx(fx, abs=0.1) and intr.fy == pytest.approx(fx, abs=0.1)
    assert intr.cx == pytest.approx(cx, abs=0.1) and intr.cy == pytest.approx(cy, abs=0.1)
    # the fit is exact to well below a pixel: the grid is a pinhole projection
    u = intr.fx * scan.points_m[..., 0] / scan.depth_m + intr.cx
    cols = np.broadcast_to(np.arange(640), (480, 640))
    ok = np.isfinite(u)
    assert np.abs(u[ok] - cols[ok]).max() < 0.05


def test_clorox_scene_depth_range():
    scan = _scan(REAL / "pcl" / "milk_cartoon_all_small_clorox.pcd")
    z = scan.depth_m
    assert np.nanmin(z) == pytest.approx(0.50, abs=0.01)
    assert np.nanmax(z) == pytest.approx(2.06, abs=0.01)


@pytest.mark.parametrize("name, has_colour", [("milk.pcd", False), ("milk_color.pcd", True)])
def test_milk_carton(name, has_colour):
    scan = load_scan(REAL / "pcl" / name)
    assert not scan.organized and scan.intrinsics is None
    assert scan.points_m.shape == (13_704, 3) and int(_header(REAL / "pcl" / name)["POINTS"][0]) == 13_704
    assert (scan.colors is not None) == has_colour
    p = scan.points_m - scan.points_m.mean(axis=0)
    axes = np.linalg.svd(p, full_matrices=False)[2]
    proj = p @ axes.T
    np.testing.assert_allclose(np.ptp(proj, axis=0), [0.258, 0.152, 0.111], atol=0.002)


def test_milk_colour_is_the_same_carton_with_rgba():
    plain = load_scan(REAL / "pcl" / "milk.pcd")
    colour = load_scan(REAL / "pcl" / "milk_color.pcd")
    np.testing.assert_array_equal(plain.points_m, colour.points_m)
    assert colour.colors.dtype == np.uint8
    assert 40 < colour.colors.mean() < 200 and colour.colors.std() > 5  # a real picture


# -------------------------------------------------------------------------- grabber TIFF/PNG
@pytest.mark.parametrize("ts", FRAMES)
def test_grabber_tiff_and_derived_png(ts):
    import cv2
    tiff = GRAB / f"frame_{ts}_depth.tiff"
    png = GRAB / "derived_png" / f"frame_{ts}_depth.png"
    st = load_scan(tiff)
    assert st.organized and st.points_m.shape == (480, 640, 3)
    # intrinsics and scale from the grabber XML beside the TIFF
    intr = st.intrinsics
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (525.0, 525.0, 320.0, 240.0)
    assert st.depth_scale == pytest.approx(1000.0)
    raw = cv2.imread(str(tiff), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (480, 640)
    assert 1700 <= raw.max() <= 1731
    assert 0.10 < np.mean(raw == 0) < 0.13
    z = st.depth_m
    np.testing.assert_allclose(z[raw > 0], raw[raw > 0] / 1000.0, rtol=1e-6)
    assert np.isnan(z[raw == 0]).all()
    sp = load_scan(png)                        # no sidecar: mm and Kinect defaults
    assert sp.depth_scale == 1000.0
    np.testing.assert_array_equal(sp.depth_m, st.depth_m)   # pixel-identical
    np.testing.assert_array_equal(cv2.imread(str(png), cv2.IMREAD_UNCHANGED), raw)


def test_grabber_pcd_z_equals_tiff():
    pcd = _scan(GRAB / f"frame_{FRAMES[0]}.pcd")
    tif = load_scan(GRAB / f"frame_{FRAMES[0]}_depth.tiff")
    a, b = pcd.depth_m, tif.depth_m
    assert np.array_equal(np.isfinite(a), np.isfinite(b))
    assert np.nanmax(np.abs(a - b)) < 1e-6
    # with the XML's intrinsics the TIFF back-projects onto the PCD's x and y too
    ok = np.isfinite(a)
    assert np.abs(pcd.points_m[ok] - tif.points_m[ok]).max() < 1e-5


# -------------------------------------------------------------------------- TUM PNG
def test_tum_depth_png_scale_5000():
    import cv2
    path = REAL / "open3d_tum" / "TUM_depth.png"
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    # SOURCES.md gives 7580..46655; the file's smallest non-zero value is in fact 7320
    # (7580 is its 1st percentile), i.e. 1.46..9.33 m at 5000 units per metre
    assert raw.dtype == np.uint16 and raw[raw > 0].min() == 7320 and raw.max() == 46655
    scan = load_scan(path, depth_scale=5000)
    assert scan.depth_scale == 5000.0 and scan.points_m.shape == (480, 640, 3)
    z = scan.depth_m
    assert np.nanmin(z) == pytest.approx(7320 / 5000, abs=1e-6)
    assert np.nanmax(z) == pytest.approx(46655 / 5000, abs=1e-5)
    assert scan.n_valid == int(np.count_nonzero(raw))
    tum = load_scan(path, depth_scale=5000, intrinsics="535.4,539.2,320.1,247.6").intrinsics
    assert (tum.fx, tum.cy) == (535.4, 247.6)


# -------------------------------------------------------------------------- pyRANSAC-3D PLYs
CAIXA = {"caixa.ply": (46_370, (0.92, 0.71, 0.68)), "caixa3.ply": (14_302, (0.54, 0.47, 0.48)),
         "caixa5.ply": (33_183, (0.80, 0.72, 0.63)), "caixa6.ply": (9_685, None),
         "caixa7.ply": (8_558, None), "caixa8.ply": (13_823, (0.41, 0.51, 0.16))}


@pytest.mark.parametrize("name", sorted(CAIXA))
def test_caixa_ply(name):
    path = REAL / "pyransac3d" / name
    data = path.read_bytes()
    head = data[:data.index(b"end_header\n") + 11]
    count, extents = CAIXA[name]
    assert f"element vertex {count}\n".encode() in head and b"property double x" in head
    scan = load_scan(path)
    assert scan.points_m.shape == (count, 3) and not scan.organized
    assert scan.frame == FRAME_FLIPPED                 # the file looks down -z
    raw = np.frombuffer(data, offset=len(head), count=count,
                        dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("c", "u1", (3,))])
    assert raw["z"].max() < 0 and -2.7 < raw["z"].min()
    np.testing.assert_array_equal(scan.points_m, np.stack(
        [raw["x"], -raw["y"], -raw["z"]], axis=1).astype(np.float32))
    assert np.array_equal(scan.colors, raw["c"])
    z = scan.points_m[:, 2]
    assert 0.85 < z.min() and z.max() < 2.7
    if extents is not None:
        np.testing.assert_allclose(np.ptp(scan.points_m, axis=0), extents, atol=0.01)


def test_every_real_scan_file_loads():
    """Nothing in the folder (except colour images) is left unread."""
    seen = 0
    for path in sorted(REAL.rglob("*")):
        if path.suffix.lower() not in (".png", ".tiff", ".tif", ".pcd", ".ply"):
            continue
        if re.search(r"(_rgb|_color)\.", path.name):
            continue
        if path.suffix == ".pcd" and "milk." not in path.name and "milk_color" not in path.name:
            scan = _scan(path)           # the 640x480 PCDs: read (once) by the tests above
        else:
            scan = load_scan(path, depth_scale=5000 if "TUM" in path.name else None)
        assert scan.n_valid > 1000, path
        seen += 1
    assert seen == 17
