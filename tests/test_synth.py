"""Tests of the scene synthesizer (perception.synth) and ``wreath synth``."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from perception.camera import KINECT_V1, cloud_from_depth
from perception.errors import ParameterError
from perception.sensor import KINECT_V1_NOISE, SensorNoise, quantisation_step_m
from perception.synth import (SynthObject, demo_scenes, random_objects, random_scene,
                              render_scene)


# ----------------------------------------------------------------------------- helpers
def _face_points(scan, face):
    cloud = cloud_from_depth(scan.depth_m, scan.intrinsics)
    pts = cloud[scan.face_ids == face["id"]]
    return pts[np.isfinite(pts[:, 2])].astype(np.float64)


def _fit_plane(pts):
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    n = vt[2]
    if n @ c > 0:
        n = -n
    return n, -float(n @ c)


def _visible_faces(obj, min_pixels=200):
    return [f for f in obj["faces"] if f["pixels"] >= min_pixels]


def _pixel_size(z):
    return z / KINECT_V1.fx


def _face_extents(pts, face):
    """Extents of the points along the face's two side directions (from the truth corners)."""
    C = np.array(face["corners_m"])
    u, v = C[1] - C[0], C[3] - C[0]
    coef = np.linalg.lstsq(np.stack([u, v], 1), (pts - C[0]).T, rcond=None)[0]
    return (coef[0].max() - coef[0].min()) * np.linalg.norm(u), \
        (coef[1].max() - coef[1].min()) * np.linalg.norm(v), coef


# ----------------------------------------------------------------------------- geometry
def test_box_faces_back_project_onto_true_planes(synth_box_clean):
    scan = synth_box_clean
    obj = scan.truth["objects"][0]
    sup = scan.truth["support"]
    faces = _visible_faces(obj)
    assert len(faces) == 3  # top and two sides from 35 deg elevation
    names = {f["name"] for f in faces}
    assert "top" in names
    for f in faces:
        pts = _face_points(scan, f)
        n_true, off_true = np.array(f["normal"]), f["offset_m"]
        # every point within 1 mm of the true plane
        assert np.max(np.abs(pts @ n_true + off_true)) < 1e-3
        # an independent least-squares plane agrees with the truth
        n_fit, off_fit = _fit_plane(pts)
        assert np.degrees(np.arccos(min(1.0, n_fit @ n_true))) < 0.1
        assert abs(off_fit - off_true) < 1e-3
        # normal points towards the camera
        assert n_true @ np.array(f["centroid_m"]) < 0
        # the points span the face: size right within 1 mm plus the pixel footprint
        e1, e2, coef = _face_extents(pts, f)
        L = f["side_lengths_m"]
        z = float(np.mean(pts[:, 2]))
        cos_t = abs(n_true @ (np.array(f["centroid_m"]) / np.linalg.norm(f["centroid_m"])))
        tol = 1e-3 + 2 * _pixel_size(z) / max(cos_t, 0.2)
        assert L[0] - tol < e1 <= L[0] + 1e-6 and L[1] - tol < e2 <= L[1] + 1e-6, (f["name"], e1, e2, L)
        assert coef.min() > -1e-6 and coef.max() < 1 + 1e-6
    # the top face is parallel to the table and 0.1 m above it; its sides are 0.3 and 0.2
    top = next(f for f in faces if f["name"] == "top")
    assert np.allclose(top["normal"], sup["normal"], atol=1e-9)
    assert abs((sup["offset_m"] - top["offset_m"]) - 0.1) < 1e-9
    assert sorted(np.round(top["side_lengths_m"], 9)) == [0.2, 0.2, 0.3, 0.3]
    assert top["concept"] == "rectangle" and obj["concept"] == "box"
    for f in faces:
        if f["name"] != "top":
            assert abs(np.array(f["normal"]) @ np.array(sup["normal"])) < 1e-9  # sides upright
            assert min(f["side_lengths_m"]) == pytest.approx(0.1)


def test_support_plane_points(synth_box_clean):
    scan = synth_box_clean
    sup = scan.truth["support"]
    cloud = cloud_from_depth(scan.depth_m, scan.intrinsics)
    pts = cloud[scan.object_ids == sup["id"]]
    pts = pts[np.isfinite(pts[:, 2])]
    assert len(pts) > 100_000
    assert np.max(np.abs(pts @ np.array(sup["normal"]) + sup["offset_m"])) < 1e-3
    # the camera sits distance * sin(elevation) above the object centre
    cam = scan.truth["camera"]
    h = cam["distance_m"] * math.sin(math.radians(cam["elevation_deg"])) + 0.05
    assert sup["offset_m"] == pytest.approx(h)


def test_cube_visible_faces_are_equal_squares(synth_cube_clean):
    scan = synth_cube_clean
    obj = scan.truth["objects"][0]
    assert obj["concept"] == "cube" and obj["dimensions_m"] == [0.2, 0.2, 0.2]
    faces = _visible_faces(obj)
    assert len(faces) == 3
    extents = []
    normals = []
    for f in faces:
        assert f["concept"] == "square"
        pts = _face_points(scan, f)
        n_fit, off_fit = _fit_plane(pts)
        assert abs(off_fit - f["offset_m"]) < 1e-3
        e1, e2, _ = _face_extents(pts, f)
        extents += [e1, e2]
        normals.append(n_fit)
    # measured from the points: all six extents equal to 0.2 m within a few pixels
    assert max(extents) - min(extents) < 6e-3
    assert np.allclose(extents, 0.2, atol=6e-3)
    # measured normals mutually perpendicular
    N = np.array(normals)
    G = N @ N.T
    assert np.allclose(G, np.eye(3), atol=2e-3)


def test_sphere_points_lie_at_radius(synth_sphere_clean):
    scan = synth_sphere_clean
    obj = scan.truth["objects"][0]
    f = obj["faces"][0]
    assert f["concept"] == "sphere" and obj["concept"] == "sphere"
    pts = _face_points(scan, f)
    c = np.array(f["center_m"])
    r = np.linalg.norm(pts - c, axis=1)
    assert np.max(np.abs(r - 0.1)) < 1e-3
    # an independent algebraic sphere fit gives the same centre and radius
    A = np.c_[2 * pts, np.ones(len(pts))]
    sol = np.linalg.lstsq(A, (pts ** 2).sum(1), rcond=None)[0]
    c_fit = sol[:3]
    r_fit = math.sqrt(sol[3] + c_fit @ c_fit)
    assert np.linalg.norm(c_fit - c) < 1e-3 and abs(r_fit - 0.1) < 1e-3
    # the centre sits r above the table
    sup = scan.truth["support"]
    assert np.array(sup["normal"]) @ c + sup["offset_m"] == pytest.approx(0.1, abs=1e-9)


def test_cylinder_side_and_cap(synth_cylinder_clean):
    scan = synth_cylinder_clean
    obj = scan.truth["objects"][0]
    by_name = {f["name"]: f for f in obj["faces"]}
    side, top = by_name["side"], by_name["top"]
    assert side["concept"] == "cylinder_side" and top["concept"] == "circle"
    assert by_name["bottom"]["pixels"] == 0
    pts = _face_points(scan, side)
    ax, b = np.array(side["axis"]), np.array(side["base_center_m"])
    v = pts - b
    along = v @ ax
    radial = np.linalg.norm(v - np.outer(along, ax), axis=1)
    assert np.max(np.abs(radial - 0.08)) < 1e-3
    assert along.min() > -1e-6 and along.max() < 0.2 + 1e-6
    cap = _face_points(scan, top)
    assert np.max(np.abs(cap @ np.array(top["normal"]) + top["offset_m"])) < 1e-3
    rc = np.linalg.norm(cap - np.array(top["centroid_m"]), axis=1)
    assert rc.max() <= 0.08 + 1e-6 and rc.max() > 0.075


def test_rhombus_prism_top_is_a_rhombus(synth_prism_clean):
    import cv2
    scan = synth_prism_clean
    obj = scan.truth["objects"][0]
    assert obj["concept"] == "prism" and obj["angle_deg"] == 60.0
    top = next(f for f in obj["faces"] if f["name"] == "top")
    assert top["concept"] == "rhombus"
    assert np.allclose(top["side_lengths_m"], 0.2)
    assert sorted(np.round(top["angles_deg"], 6)) == [60, 60, 120, 120]
    # measure the outline from the points alone: 4 corners, equal sides, 60/120 deg
    pts = _face_points(scan, top)
    n, _ = _fit_plane(pts)
    u = np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    xy = np.stack([(pts - pts.mean(0)) @ u, (pts - pts.mean(0)) @ w], 1)
    hull = cv2.convexHull((xy * 1e4).astype(np.float32))
    poly = cv2.approxPolyDP(hull, 0.01 * cv2.arcLength(hull, True), True)[:, 0] / 1e4
    assert len(poly) == 4
    sides = np.linalg.norm(np.roll(poly, -1, 0) - poly, axis=1)
    assert np.max(np.abs(sides - 0.2)) < 6e-3
    a, b = poly[1] - poly[0], poly[3] - poly[0]
    ang = math.degrees(math.acos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
    assert min(abs(ang - 60), abs(ang - 120)) < 2.0
    # the side faces are rectangles 0.2 x 0.12
    for f in obj["faces"]:
        if f["name"] not in ("top", "bottom"):
            assert f["concept"] == "rectangle"
            assert sorted(np.round(f["side_lengths_m"], 9)) == [0.12, 0.12, 0.2, 0.2]


def test_rhomboid_prism(synth_rhomboid_clean):
    obj = synth_rhomboid_clean.truth["objects"][0]
    top = next(f for f in obj["faces"] if f["name"] == "top")
    assert top["concept"] == "rhomboid" and obj["concept"] == "prism"
    assert sorted(np.round(top["side_lengths_m"], 9)) == [0.15, 0.15, 0.25, 0.25]
    pts = _face_points(synth_rhomboid_clean, top)
    assert np.max(np.abs(pts @ np.array(top["normal"]) + top["offset_m"])) < 1e-3


def test_single_object_accepted():
    a = render_scene(SynthObject("sphere"), noise="none")
    b = render_scene([SynthObject("sphere")], noise="none")
    assert np.array_equal(a.depth_m, b.depth_m, equal_nan=True)


def test_right_angled_prism_is_a_box():
    scan = render_scene([SynthObject("prism", (0.2, 0.2, 0.2), angle_deg=90.0)], noise="none")
    obj = scan.truth["objects"][0]
    assert obj["concept"] == "cube"
    assert all(f["concept"] == "square" for f in obj["faces"])


# ----------------------------------------------------------------------------- labels / truth
@pytest.mark.parametrize("name", ["box", "cube", "prism", "cylinder", "sphere", "scene"])
def test_labels_consistent_with_truth(synth_factory, name):
    scan = synth_factory(name, noise="kinect")
    truth = scan.truth
    fid, oid = scan.face_ids, scan.object_ids
    assert fid.shape == oid.shape == scan.depth_m.shape == (480, 640)
    assert ((fid < 0) == (oid < 0)).all()
    counts = np.bincount(fid[fid >= 0].ravel())
    for o in truth["objects"]:
        assert o["pixels"] == int((oid == o["id"]).sum())
        assert o["valid_pixels"] == int(((oid == o["id"]) & np.isfinite(scan.depth_m)).sum())
        for f in o["faces"]:
            got = int(counts[f["id"]]) if f["id"] < len(counts) else 0
            assert got == f["pixels"]
            if got:
                assert np.all(oid[fid == f["id"]] == o["id"])
        assert sum(f["pixels"] for f in o["faces"]) == o["pixels"]
    sup = truth["support"]
    assert sup["pixels"] == int((oid == sup["id"]).sum()) == int((fid == sup["face_id"]).sum())
    json.dumps(truth, allow_nan=False)  # JSON-safe


def test_scene_occlusion_and_complete_flags(synth_scene_clean):
    objs = synth_scene_clean.truth["objects"]
    assert [o["kind"] for o in objs] == ["box", "cylinder", "sphere", "prism"]
    by_kind = {o["kind"]: o for o in objs}
    # with the camera at azimuth 30 deg the cylinder hides part of the box and the prism
    assert not by_kind["box"]["complete"] and not by_kind["prism"]["complete"]
    assert by_kind["cylinder"]["complete"] and by_kind["sphere"]["complete"]
    for o in objs:
        for f in o["faces"]:
            assert f["occluded"] == (f["pixels"] < f["pixels_unoccluded"])
            assert f["complete"] == (f["pixels"] > 0 and not f["occluded"] and not f["cut_by_border"])
    occluded = [f for o in objs for f in o["faces"] if f["occluded"]]
    assert occluded and all(f["pixels"] < f["pixels_unoccluded"] for f in occluded)


def test_face_cut_by_border():
    # a big box close to the camera: its top runs out of the image
    scan = render_scene([SynthObject("box", (0.9, 0.7, 0.1))], distance_m=0.7, noise="none")
    top = next(f for f in scan.truth["objects"][0]["faces"] if f["name"] == "top")
    assert top["pixels"] > 0 and top["cut_by_border"] and not top["complete"]
    # the same box far away is complete
    scan = render_scene([SynthObject("box", (0.9, 0.7, 0.1))], distance_m=2.5, noise="none")
    top = next(f for f in scan.truth["objects"][0]["faces"] if f["name"] == "top")
    assert not top["cut_by_border"] and top["complete"]


def test_pose_maps_object_to_camera(synth_box_clean):
    obj = synth_box_clean.truth["objects"][0]
    R = np.array(obj["pose"]["rotation"])
    T = np.array(obj["pose"]["translation_m"])
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1)
    assert np.allclose(R @ [0, 0, 0.05] + T, obj["centroid_m"])
    top = next(f for f in obj["faces"] if f["name"] == "top")
    assert np.allclose(R @ [0, 0, 1], top["outward_normal"])


# ----------------------------------------------------------------------------- noise
def _plane_residual_std(scan, half=50):
    cloud = cloud_from_depth(scan.depth_m, scan.intrinsics)
    h, w = scan.depth_m.shape
    win = cloud[h // 2 - half:h // 2 + half, w // 2 - half:w // 2 + half].reshape(-1, 3)
    win = win[np.isfinite(win[:, 2])].astype(np.float64)
    n, off = _fit_plane(win)
    return float(np.std(win @ n + off)), float(np.mean(win[:, 2]))


@pytest.mark.parametrize("distance", [1.0, 2.0])
def test_noise_frontal_plane_with_quantisation(synth_factory, distance):
    """Full Kinect path: axial noise then 1/8-px disparity quantisation.

    The model value is sqrt(sigma_z^2 + step^2 / 12) (quantisation error ~ uniform in a step
    of z^2 / (8 f b), f = 580 px (the Kinect IR camera), b = 0.075 m).
    """
    res = []
    for seed in (0, 1):
        s, z = _plane_residual_std(synth_factory("plane", seed=seed, distance_m=distance))
        res.append(s)
    step = quantisation_step_m(distance, focal_px=580.0)
    assert synth_factory("plane", distance_m=distance).truth["noise"]["quantisation_focal_px"] == 580.0
    model = math.sqrt(KINECT_V1_NOISE.sigma_z(distance) ** 2 + step ** 2 / 12)
    assert abs(np.mean(res) / model - 1) < 0.15, (np.mean(res), model)
    # without the quantisation term the measured spread would not fit at 2 m
    if distance == 2.0:
        assert np.mean(res) > 1.1 * KINECT_V1_NOISE.sigma_z(distance)


@pytest.mark.parametrize("distance", [1.0, 2.0])
def test_noise_frontal_plane_before_quantisation(synth_factory, distance):
    """Axial noise alone (disparity_step_px = 0): the residual std is sigma_z(z)."""
    noise = SensorNoise(disparity_step_px=0.0)
    s, z = _plane_residual_std(synth_factory("plane", noise=noise, distance_m=distance))
    model = KINECT_V1_NOISE.sigma_z(distance)
    assert abs(s / model - 1) < 0.15, (s, model)


def test_disparity_is_quantised(synth_plane):
    z = synth_plane.depth_m[np.isfinite(synth_plane.depth_m)].astype(np.float64)
    f = synth_plane.truth["noise"]["quantisation_focal_px"]
    disp8 = 8 * f * KINECT_V1_NOISE.baseline_m / z  # disparity in 1/8 px
    assert np.max(np.abs(disp8 - np.round(disp8))) < 0.02  # float32 rounding only
    assert len(np.unique(np.round(disp8))) < 12


def test_lateral_jitter_matches_sigma_L(synth_factory):
    """Axial noise and quantisation off: depth errors on the tilted table come only from
    the lateral jitter, (z_noisy - z_exact) ~ dz/dv * N(0, sigma_L)."""
    noise = SensorNoise(a_m=0.0, b_per_m=0.0, c_m=0.0, disparity_step_px=0.0)
    noisy = synth_factory("plane", noise=noise, elevation_deg=40.0, seed=3)
    exact = synth_factory("plane", noise="none", elevation_deg=40.0)
    z0 = exact.depth_m.astype(np.float64)
    dzdv = np.gradient(z0, axis=0)
    dzdu = np.gradient(z0, axis=1)
    sl = (slice(140, 340), slice(220, 420))
    err = (noisy.depth_m.astype(np.float64) - z0)[sl]
    ok = np.isfinite(err)
    # error variance = (dz/du^2 + dz/dv^2) sigma_L^2
    g2 = (dzdu[sl] ** 2 + dzdv[sl] ** 2)[ok]
    sigma_est = math.sqrt(np.sum(err[ok] ** 2) / np.sum(g2))
    # incidence angle at the image centre: 90 - 40 = 50 deg
    th = math.radians(50.0)
    assert sigma_est == pytest.approx(KINECT_V1_NOISE.sigma_lateral_px(th), rel=0.1)


def test_projector_shadow_falls_left_of_objects():
    """The projector sits 0.075 m along +x: the table just left of a tall object gets no depth."""
    objs = [SynthObject("cylinder", (0.05, 0.4))]
    scan = render_scene(objs, distance_m=1.0, elevation_deg=25, noise="kinect", seed=0)
    oid, d = scan.object_ids, scan.depth_m
    rows = np.flatnonzero((oid == 0).any(1))
    rows = rows[len(rows) // 4: 3 * len(rows) // 4]
    left = right = 0
    for r in rows:  # loop over ~100 rows only
        cols = np.flatnonzero(oid[r] == 0)
        lo, hi = cols.min(), cols.max()
        left += np.isnan(d[r, lo - 12:lo - 2]).sum()
        right += np.isnan(d[r, hi + 3:hi + 13]).sum()
    assert left > 5 * max(right, 1)


def test_range_limits():
    near = render_scene([], distance_m=0.45, elevation_deg=90, noise="none")
    assert np.isnan(near.depth_m).all()
    far = render_scene([], distance_m=3.8, elevation_deg=25, noise="none", table_size_m=(8, 8))
    z = far.depth_m[np.isfinite(far.depth_m)]
    assert z.size > 10_000 and z.max() <= 4.0 and z.min() >= 0.5
    assert (far.object_ids >= 0).sum() > z.size  # table beyond 4 m is labelled but missing


def test_kinect_noise_has_dropout_and_noise(synth_box, synth_box_clean):
    d, d0 = synth_box.depth_m, synth_box_clean.depth_m
    both = np.isfinite(d) & np.isfinite(d0)
    assert 0.9 < both.sum() / np.isfinite(d0).sum() < 0.999
    diff = (d - d0)[both]
    assert 1e-3 < np.std(diff) < 2e-2


def test_determinism(synth_factory):
    a = render_scene([SynthObject("box")], noise="kinect", seed=7)
    b = render_scene([SynthObject("box")], noise="kinect", seed=7)
    c = render_scene([SynthObject("box")], noise="kinect", seed=8)
    assert np.array_equal(a.depth_m, b.depth_m, equal_nan=True)
    assert np.array_equal(a.face_ids, b.face_ids) and a.truth == b.truth
    assert not np.array_equal(a.depth_m, c.depth_m, equal_nan=True)
    r1, r2 = random_scene(5, n_objects=2), random_scene(5, n_objects=2)
    assert np.array_equal(r1.depth_m, r2.depth_m, equal_nan=True) and r1.truth == r2.truth


# ----------------------------------------------------------------------------- random / demo
def test_random_scene_and_demo():
    for seed in range(3):
        s = random_scene(seed, kinds=["box", "prism"], noise="none")
        o = s.truth["objects"][0]
        assert o["kind"] in ("box", "prism") and o["pixels"] >= 200
        assert not any(f["cut_by_border"] for f in o["faces"])
        cam = s.truth["camera"]
        assert 0.7 <= cam["distance_m"] <= 1.5 and 20 <= cam["elevation_deg"] <= 60
    demo = demo_scenes(0, noise="none")
    assert [k for k, _ in demo] == ["box", "cube", "prism", "cylinder", "sphere", "scene"]
    concepts = [s.truth["objects"][0]["concept"] for _, s in demo[:5]]
    assert concepts == ["box", "cube", "prism", "cylinder", "sphere"]
    prism_top = next(f for f in demo[2][1].truth["objects"][0]["faces"] if f["name"] == "top")
    assert prism_top["concept"] == "rhombus"
    assert len(demo[5][1].truth["objects"]) == 3


def test_random_objects_do_not_overlap():
    from perception.synth import _polygons_overlap
    objs = random_objects(11, n_objects=6, spread_m=0.5)
    for i in range(len(objs)):
        for j in range(i):
            assert not _polygons_overlap(objs[i].footprint(), objs[j].footprint())


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("make", [
    lambda: SynthObject("pyramid"),
    lambda: SynthObject("box", (0.3, 0.2)),
    lambda: SynthObject("box", (0.3, -0.2, 0.1)),
    lambda: SynthObject("cube", (float("nan"),)),
    lambda: SynthObject("sphere", (0.1,), angle_deg=30),
    lambda: SynthObject("prism", (0.2, 0.2, 0.1), angle_deg=5),
    lambda: SynthObject("box", position_m=(0.1,)),
    lambda: render_scene([SynthObject("box")], elevation_deg=0),
    lambda: render_scene([SynthObject("box")], distance_m=-1),
    lambda: render_scene([SynthObject("box")], noise="gaussian"),
    lambda: render_scene([SynthObject("box"), SynthObject("cube", position_m=(0.1, 0))]),
    lambda: render_scene([SynthObject("box", (1.0, 1.0, 1.0))], distance_m=0.3),
    lambda: render_scene([SynthObject("box"), SynthObject("cube", position_m=(9.0, 0))]),
    lambda: random_scene(0, kinds=["scene"]),
    lambda: random_objects(0, n_objects=0),
    lambda: random_scene(0, distance_m=(1.0, 2.0, 3.0)),
    lambda: random_scene(0, distance_m=(2.0, 1.0)),
    lambda: random_scene(0, elevation_deg="high"),
    lambda: render_scene(3),
    lambda: render_scene([SynthObject("box")], range_m=(0.5,)),
    lambda: render_scene([SynthObject("box")], range_m=("a", "b")),
    lambda: render_scene([SynthObject("box")], table_size_m=(2.0, -1.0)),
    lambda: render_scene(["box"]),
    lambda: render_scene([SynthObject("box")], seed="x"),
    lambda: render_scene([SynthObject("box")], seed=-1),     # was a ValueError (exit 1)
    lambda: random_scene(-3),
    lambda: demo_scenes(-1),
])
def test_bad_parameters_raise_parameter_error(make):
    with pytest.raises(ParameterError) as err:
        make()
    assert "\n" not in str(err.value)


# ----------------------------------------------------------------------------- properties
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["box", "prism", "cylinder"]),
       a=st.floats(0.05, 0.3), b=st.floats(0.05, 0.3), h=st.floats(0.05, 0.3),
       yaw=st.floats(0, 360), az=st.floats(0, 360), el=st.floats(20, 80),
       dist=st.floats(0.9, 2.0))
def test_planar_faces_lie_on_their_planes(kind, a, b, h, yaw, az, el, dist):
    size = {"box": (a, b, h), "prism": (a, b, h), "cylinder": (a / 2, h)}[kind]
    obj = SynthObject(kind, size, 55.0 if kind == "prism" else None, yaw_deg=yaw)
    scan = render_scene([obj], distance_m=dist, elevation_deg=el, azimuth_deg=az, noise="none")
    t = scan.truth["objects"][0]
    assert t["pixels"] > 0
    cloud = cloud_from_depth(scan.depth_m, scan.intrinsics)
    for f in t["faces"]:
        if f["pixels"] == 0 or f["normal"] is None:
            continue
        assert f["facing_camera"]
        p = cloud[scan.face_ids == f["id"]]
        p = p[np.isfinite(p[:, 2])].astype(np.float64)
        assert np.max(np.abs(p @ np.array(f["normal"]) + f["offset_m"])) < 1e-3
        if f["corners_m"]:
            _, _, coef = _face_extents(p, f)
            assert coef.min() > -1e-4 and coef.max() < 1 + 1e-4


# ----------------------------------------------------------------------------- CLI
def test_cli_synth_box(tmp_path, capsys):
    import cv2
    from bayes.cli import main
    out = tmp_path / "tmp" / "b.png"
    status = main(["synth", "box", "--size", "0.3", "0.2", "0.1", "--distance", "1.0",
                   "--out", str(out)])
    assert status == 0
    line = capsys.readouterr().out.strip()
    assert "\n" not in line and "b.png" in line and "b.truth.json" in line
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.shape == (480, 640)
    side = json.loads((tmp_path / "tmp" / "b.json").read_text())
    assert {"fx", "fy", "cx", "cy", "depth_scale", "width", "height"} <= set(side)
    assert side["depth_scale"] == 1000.0 and (side["width"], side["height"]) == (640, 480)
    truth = json.loads((tmp_path / "tmp" / "b.truth.json").read_text())
    assert {"camera", "support", "objects"} <= set(truth)
    o = truth["objects"][0]
    assert o["kind"] == "box" and o["concept"] == "box" and o["dimensions_m"] == [0.3, 0.2, 0.1]
    assert {"id", "concept", "normal", "pixels", "side_lengths_m", "angles_deg", "complete"} \
        <= set(o["faces"][0])
    # depth in mm agrees with the truth geometry: the box top lies 0.1 m above the table
    from perception import io
    obj_ids, face_ids = io.load_labels_png(str(tmp_path / "tmp" / "b.labels.png"))
    assert obj_ids.shape == (480, 640)
    top = next(f for f in o["faces"] if f["name"] == "top")
    assert int((face_ids == top["id"]).sum()) == top["pixels"]
    scan = io.load_scan(str(out))
    p = scan.points_m[(face_ids == top["id"]) & (img > 0)].astype(np.float64)
    resid = np.abs(p @ np.array(top["normal"]) + top["offset_m"])
    assert len(p) > 0.9 * top["pixels"] and np.percentile(resid, 90) < 8e-3


@pytest.mark.parametrize("argv", [
    ["synth", "box", "--size", "0.3", "0.2"],
    ["synth", "box", "--distance", "-1"],
    ["synth", "box", "--elevation", "95"],
    ["synth", "cube", "--size", "5"],
    ["synth", "box", "--angle", "40"],
    ["synth", "prism", "--angle", "200"],
    ["synth", "scene", "--objects", "0"],
    ["synth", "scene", "--size", "0.1"],
    ["synth", "box", "--objects", "2"],
    ["synth", "box", "--noise", "gauss"],
    ["synth", "pyramid"],
    ["synth", "box", "--intrinsics", "1,2"],
    ["synth", "box", "--seed", "-1"],
    ["synth", "scene", "--seed", "-1"],
])
def test_cli_synth_bad_options_exit_2(tmp_path, capsys, argv):
    from bayes.cli import main
    out = ["--out", str(tmp_path / "x.png")]
    assert main(argv + out) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and err.startswith("wreath")
    assert not (tmp_path / "x.png").exists()


def test_cli_synth_bad_out(tmp_path, capsys):
    from bayes.cli import main
    assert main(["synth", "box", "--out", str(tmp_path / "x.txt")]) == 2
    assert "--out" in capsys.readouterr().err


def test_cli_synth_scene(tmp_path, capsys):
    from bayes.cli import main
    out = tmp_path / "s.png"
    assert main(["synth", "scene", "--objects", "2", "--distance", "1.4", "--seed", "3",
                 "--noise", "none", "--out", str(out)]) == 0
    truth = json.loads((tmp_path / "s.truth.json").read_text())
    assert len(truth["objects"]) == 2 and truth["noise"]["model"] == "none"


def test_synth_scan_as_scan(synth_box):
    scan = synth_box.scan()
    assert scan.organized and scan.points_m.shape == (480, 640, 3)
    assert np.array_equal(np.isfinite(scan.depth_m), np.isfinite(synth_box.depth_m))
    assert np.allclose(scan.depth_m, synth_box.depth_m, equal_nan=True)


def test_other_image_size():
    from perception.camera import Intrinsics
    K = Intrinsics(262.5, 262.5, 159.5, 119.5, 320, 240)
    s = render_scene([SynthObject("cube", (0.2,))], intrinsics=K, noise="kinect", seed=1)
    assert s.depth_m.shape == s.face_ids.shape == (240, 320)
    assert s.truth["camera"]["intrinsics"]["width"] == 320
    full = render_scene([SynthObject("cube", (0.2,))], noise="none")
    # half the focal length and half the image: about a quarter of the pixels
    assert s.truth["objects"][0]["pixels"] == pytest.approx(full.truth["objects"][0]["pixels"] / 4,
                                                            rel=0.05)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(2, 4))
def test_random_scenes_truth_invariants(seed, n):
    s = random_scene(seed, n_objects=n, noise="kinect")
    objs = s.truth["objects"]
    assert len(objs) == n
    counts = np.bincount(s.object_ids[s.object_ids >= 0].ravel(), minlength=n + 1)
    for o in objs:
        assert counts[o["id"]] == o["pixels"] >= 200
        assert not any(f["cut_by_border"] for f in o["faces"])
        assert o["complete"] == all(not f["occluded"] for f in o["faces"])
        for f in o["faces"]:
            assert f["pixels"] <= f["pixels_unoccluded"]
    assert counts[n] == s.truth["support"]["pixels"]
    z = s.depth_m[np.isfinite(s.depth_m)]
    assert z.min() >= 0.5 and z.max() <= 4.0


def test_cli_synth_unwritable_out(tmp_path, capsys):
    from bayes.cli import main
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["synth", "box", "--out", str(blocker / "b.png")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and err.count("\n") == 1


@pytest.mark.parametrize("kind", ["plane", "cylinder", "sphere"])
def test_axial_noise_follows_sigma_z_of_depth_and_incidence(synth_factory, kind):
    """Lateral jitter and quantisation off: (z - z_exact) / sigma_z(z, theta) is N(0, 1),
    with theta from the true normal (tilted table, curved sides)."""
    axial = SensorNoise(lateral_px=0.0, lateral_angle_px=0.0, disparity_step_px=0.0)
    kw = {"elevation_deg": 40.0} if kind == "plane" else {}
    noisy = synth_factory(kind, noise=axial, seed=5, **kw)
    exact = synth_factory(kind, noise="none", **kw)
    sel = (exact.object_ids == (0 if kind != "plane" else exact.support_id)) \
        & np.isfinite(noisy.depth_m) & np.isfinite(exact.depth_m)
    cloud = cloud_from_depth(exact.depth_m, exact.intrinsics)
    p = cloud[sel].astype(np.float64)
    if kind == "plane":
        n = np.broadcast_to(np.array(exact.truth["support"]["normal"]), p.shape)
    elif kind == "sphere":
        n = p - np.array(exact.truth["objects"][0]["faces"][0]["center_m"])
    else:  # side and cap of the cylinder
        f = {g["name"]: g for g in exact.truth["objects"][0]["faces"]}
        ax, b = np.array(f["side"]["axis"]), np.array(f["side"]["base_center_m"])
        v = p - b
        n = v - np.outer(v @ ax, ax)
        cap = exact.face_ids[sel] == f["top"]["id"]
        n[cap] = ax
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    cos_t = np.abs(np.sum(n * p, axis=1)) / np.linalg.norm(p, axis=1)
    theta = np.arccos(np.clip(cos_t, 0, 1))
    keep = theta < np.radians(70)  # the grazing rim is dropped by the sensor anyway
    z = p[keep, 2]
    r = (noisy.depth_m[sel][keep] - exact.depth_m[sel][keep]) / KINECT_V1_NOISE.sigma_z(z, theta[keep])
    assert r.size > 3000
    assert np.std(r) == pytest.approx(1.0, abs=0.05) and abs(np.mean(r)) < 0.05


def test_quantisation_levels_match_a_real_kinect_scan(real_dir, synth_factory):
    """Depth levels near 1 m: the real OpenNI frame (PCL grabber sequence, mm TIFF) and the
    synthesizer both step by about 3 mm, i.e. the same disparity lattice d(1/z)."""
    from perception import io
    path = real_dir / "pcl" / "grabber_sequences" / "frame_20121214T142255.814212_depth.tiff"
    if not path.exists():
        pytest.skip(f"{path} not found")

    def spacing(z):
        z = z[np.isfinite(z) & (z > 0.9) & (z < 1.1)].astype(np.float64)
        lv = np.unique(np.round(z, 4))
        return float(np.median(np.diff(1.0 / lv)[np.abs(np.diff(1.0 / lv)) > 1e-4]))

    real = spacing(io.load_scan(str(path)).depth_m)
    synth = spacing(synth_factory("plane", distance_m=1.0, elevation_deg=40.0).depth_m)
    assert abs(real) == pytest.approx(0.0029, rel=0.05)
    assert abs(synth) == pytest.approx(abs(real), rel=0.05)
