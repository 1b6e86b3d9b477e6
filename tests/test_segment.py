"""Depth-image segmentation: support, objects, faces, curved segments, completeness, JSON, CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from perception.camera import KINECT_V1, cloud_from_depth
from perception.errors import ParameterError
from perception.pipeline import segment_scan
from perception.report import segmentation_to_dict
from perception.segment import SegmentParams, segment_depth

NO_OUTLINES = {"outlines": False}


def angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))))


def seg_of(scan, **params):
    return segment_depth(scan.cloud(), scan.intrinsics, params={**NO_OUTLINES, **params})


def matched_faces(scan, seg, min_px=400):
    """(truth face, detected face) for the truth faces with at least ``min_px`` measured pixels."""
    fid = seg.maps["face_ids"]
    faces = {f.id: f for o in seg.objects for f in o.faces}
    out = []
    measured = np.isfinite(scan.depth_m)
    for o in scan.truth["objects"]:
        for tf in o["faces"]:
            if tf.get("normal") is None:
                continue
            m = (scan.face_ids == tf["id"]) & measured
            if m.sum() < min_px:
                continue
            ids, cnt = np.unique(fid[m][fid[m] >= 0], return_counts=True)
            out.append((tf, faces.get(int(ids[np.argmax(cnt)])) if len(ids) else None))
    return out


@pytest.mark.parametrize("noise,tol_deg", [("kinect", 2.0), ("none", 0.5)])
def test_box_support_faces_and_normals(synth_factory, noise, tol_deg):
    scan = synth_factory("box", noise=noise)
    seg = seg_of(scan)
    assert seg.support is not None
    assert angle_deg(seg.support.normal, scan.truth["support"]["normal"]) < tol_deg
    assert seg.support.offset_m == pytest.approx(scan.truth["support"]["offset_m"], abs=0.005)
    assert len(seg.objects) == 1
    obj = seg.objects[0]
    assert len(obj.faces) == 3 and not obj.curved
    pairs = matched_faces(scan, seg)
    assert len(pairs) == 3
    for tf, f in pairs:
        assert f is not None
        assert angle_deg(f.normal, tf["normal"]) < tol_deg
        assert f.normal @ f.plane.centroid_m < 0                   # towards the camera
    # centroid of the visible surface: within half the box diagonal of the true centre
    assert np.linalg.norm(obj.centroid_m - scan.truth["objects"][0]["centroid_m"]) < 0.19


@pytest.mark.parametrize("kind,n_faces", [("cube", 2), ("rhomboid", 2)])
def test_prisms_and_cubes(synth_factory, kind, n_faces):
    scan = synth_factory(kind)
    seg = seg_of(scan)
    assert len(seg.objects) == 1
    assert len(seg.objects[0].faces) >= n_faces
    for tf, f in matched_faces(scan, seg, min_px=1500):
        assert f is not None and angle_deg(f.normal, tf["normal"]) < 2.0


def test_cylinder_side_is_curved_not_planes(synth_cylinder):
    seg = seg_of(synth_cylinder)
    (obj,) = seg.objects
    assert len(obj.curved) == 1
    cap = [f for f in obj.faces if f.plane.n_points > 1000]
    assert len(cap) == 1
    assert angle_deg(cap[0].normal, synth_cylinder.truth["support"]["normal"]) < 2.0
    cs = obj.curved[0]
    assert len(cs.points_m) > 3000 and cs.normals.shape == cs.points_m.shape
    if cs.cylinder is not None:        # fitted by perception.ransac.fit_curved when present
        assert cs.cylinder.radius_m == pytest.approx(0.08, rel=0.1)


def test_sphere_is_one_curved_segment(synth_sphere):
    seg = seg_of(synth_sphere)
    (obj,) = seg.objects
    assert len(obj.curved) == 1
    assert sum(f.plane.n_points for f in obj.faces) < 0.1 * len(obj.curved[0].points_m)
    if obj.curved[0].sphere is not None:
        assert obj.curved[0].sphere.radius_m == pytest.approx(0.1, rel=0.1)


def test_scene_objects_apart(synth_scene):
    seg = seg_of(synth_scene)
    assert seg.support is not None
    assert 3 <= len(seg.objects) <= 4
    # the box, the sphere and the cylinder each land in their own object
    oid = seg.maps["objects"]
    measured = np.isfinite(synth_scene.depth_m)
    owners = []
    for o in synth_scene.truth["objects"][:3]:
        m = (synth_scene.object_ids == o["id"]) & measured
        ids, cnt = np.unique(oid[m][oid[m] >= 0], return_counts=True)
        assert len(ids), o["kind"]
        owners.append(int(ids[np.argmax(cnt)]))
    assert len(set(owners)) == 3


def test_only_the_table(synth_plane):
    seg = seg_of(synth_plane)
    assert seg.support is not None and seg.objects == ()
    assert angle_deg(seg.support.normal, synth_plane.truth["support"]["normal"]) < 1.0


def test_no_valid_pixels_is_a_clear_empty_result():
    cloud = np.full((480, 640, 3), np.nan, np.float32)
    seg = segment_depth(cloud, KINECT_V1)
    assert seg.support is None and seg.objects == ()
    assert seg.maps["labels"].shape == (480, 640) and (seg.maps["labels"] == -1).all()
    doc = segmentation_to_dict(seg, None)
    assert doc["support"] is None and doc["objects"] == []
    json.dumps(doc, allow_nan=False)


def test_no_support_plane_gives_no_crash():
    # a sphere cap filling the view: nothing planar to stand on
    K = KINECT_V1
    u, v = np.meshgrid(np.arange(640) - K.cx, np.arange(480) - K.cy)
    r2 = (u / K.fx) ** 2 + (v / K.fy) ** 2
    z = (1.0 + 0.3 * r2).astype(np.float32)
    seg = segment_depth(cloud_from_depth(z, K), K, params=NO_OUTLINES)
    assert isinstance(seg.objects, tuple)
    json.dumps(segmentation_to_dict(seg, "cap"), allow_nan=False)


def test_object_cut_by_the_border_is_incomplete(synth_box):
    from perception.camera import Intrinsics
    # shift the image 250 px to the left (and the principal point with it): the box's
    # left part leaves the image, the geometry of what stays is unchanged
    dx = 250
    K = synth_box.intrinsics
    z = np.full_like(synth_box.depth_m, np.nan)
    z[:, :K.width - dx] = synth_box.depth_m[:, dx:]
    K2 = Intrinsics(K.fx, K.fy, K.cx - dx, K.cy, K.width, K.height)
    seg = segment_depth(cloud_from_depth(z, K2), K2, params=NO_OUTLINES)
    touching = [f for o in seg.objects for f in o.faces
                if f.pixels is not None and _touches_border(f.pixels, z.shape)]
    assert touching, "expected a face cut by the image border"
    assert all(not f.complete for f in touching)
    assert all(not o.complete for o in seg.objects if any(f in touching for f in o.faces))


def _touches_border(pix, shape, margin=2):
    h, w = shape
    y, x = np.divmod(pix, w)
    return bool((y < margin).any() or (x < margin).any() or (y >= h - margin).any()
                or (x >= w - margin).any())


def test_occluded_face_flagged(synth_scene):
    seg = seg_of(synth_scene)
    fid = seg.maps["face_ids"]
    faces = {f.id: f for o in seg.objects for f in o.faces}
    measured = np.isfinite(synth_scene.depth_m)
    prism = synth_scene.truth["objects"][3]
    flagged = []
    for tf in prism["faces"]:
        m = (synth_scene.face_ids == tf["id"]) & measured
        if m.sum() < 400 or tf["complete"]:
            continue
        ids, cnt = np.unique(fid[m][fid[m] >= 0], return_counts=True)
        if len(ids) and int(ids[np.argmax(cnt)]) in faces:
            flagged.append(faces[int(ids[np.argmax(cnt)])].complete)
    assert flagged and not any(flagged)


def test_maps_and_timings(synth_box):
    seg = seg_of(synth_box)
    for k in ("depth", "normals", "edges", "clusters", "edges_clustered", "labels", "objects",
              "face_ids", "support"):
        assert k in seg.maps and seg.maps[k].shape[:2] == (480, 640), k
    assert seg.maps["normals"].shape == (480, 640, 3)
    for k in ("normals", "edges", "clusters", "total"):
        assert seg.timings_ms[k] >= 0
    # object and face maps agree with the records
    for o in seg.objects:
        for f in o.faces:
            assert (seg.maps["objects"].reshape(-1)[f.pixels] == o.id).all()
            assert (seg.maps["face_ids"].reshape(-1)[f.pixels] == f.id).all()


def test_deterministic(synth_box):
    a, b = seg_of(synth_box), seg_of(synth_box)
    assert np.array_equal(a.maps["labels"], b.maps["labels"])


def test_params_validated():
    with pytest.raises(ParameterError):
        SegmentParams(tau=1.2)
    with pytest.raises(ParameterError):
        SegmentParams.from_any({"no_such": 1})
    with pytest.raises(ParameterError):
        segment_depth(np.zeros((10, 3)))
    assert SegmentParams.from_any({"tau": 0.89}).tau == 0.89


def test_report_json_contract(synth_box):
    seg = segment_scan(synth_box.scan())       # with outlines (perception.fep)
    doc = segmentation_to_dict(seg, "box.png")
    text = json.dumps(doc, allow_nan=False)
    assert json.loads(text)["scan"] == "box.png"
    assert set(doc["support"]) >= {"normal", "offset_m"}
    (obj,) = doc["objects"]
    assert set(obj) >= {"id", "centroid_m", "dimensions_m", "faces", "curved"}
    dims = sorted(obj["dimensions_m"], reverse=True)
    assert dims == pytest.approx([0.3, 0.2, 0.1], abs=0.02)
    for f in obj["faces"]:
        assert set(f) >= {"id", "normal", "offset_m", "n_points", "rms_m", "side_lengths_m",
                          "angles_deg", "complete", "reflection_axes_deg", "translations"}
        assert abs(np.linalg.norm(f["normal"]) - 1) < 1e-3
    big = [f for f in obj["faces"] if f["n_points"] > 3000]
    for f in big:                                # the top 0.3 x 0.2 and the front 0.2 x 0.1
        assert len(f["side_lengths_m"]) == 4
        assert max(abs(a - 90) for a in f["angles_deg"]) < 3.0


def test_cli_segment_json_and_table(synth_box_png, capsys):
    from bayes.cli import main
    path = str(synth_box_png / "box.png")
    assert main(["segment", path, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["scans"]) == 1 and len(doc["scans"][0]["objects"]) == 1
    assert main(["segment", path]) == 0
    out = capsys.readouterr().out
    assert "support: normal" in out and "object 0" in out and "face" in out


def test_cli_bad_input_exit_2(tmp_path, capsys):
    from bayes.cli import main
    bad = tmp_path / "x.png"
    bad.write_bytes(b"not a png")
    assert main(["segment", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_real_grabber_box_on_carpet(real_dir):
    from perception.io import load_scan
    path = real_dir / "pcl" / "grabber_sequences" / "derived_png" / \
        "frame_20121214T142255.814212_depth.png"
    if not path.exists():
        pytest.skip(f"{path} missing")
    seg = segment_scan(load_scan(path), params=NO_OUTLINES)
    assert seg.support is not None
    floor = seg.support.normal
    assert floor[1] < -0.5                                  # the floor faces up
    # the box: an object with 2-3 big faces, one parallel to the floor, others upright
    boxes = [o for o in seg.objects
             if sum(f.plane.n_points > 1000 for f in o.faces) >= 2]
    assert boxes
    big = [f for f in boxes[0].faces if f.plane.n_points > 1000]
    assert 2 <= len(big) <= 3
    assert any(angle_deg(f.normal, floor) < 5 for f in big)
    assert any(abs(angle_deg(f.normal, floor) - 90) < 5 for f in big)


def test_small_sphere_far_away_is_one_curved_segment():
    # a 6 cm ball at 1.34 m draws normal edges all over and used to come out as five
    # flat shards; the shards join where one sphere fits them better than their planes
    from perception.synth import random_scene
    scan = random_scene(1001, noise="kinect")
    assert scan.truth["objects"][0]["kind"] == "sphere"
    seg = seg_of(scan)
    (obj,) = seg.objects
    assert len(obj.curved) == 1 and not obj.faces
    if obj.curved[0].sphere is not None:
        r = scan.truth["objects"][0]["dimensions_m"][0]
        assert obj.curved[0].sphere.radius_m == pytest.approx(r, rel=0.25)


def test_curved_join_leaves_box_faces_planar():
    # two faces of a box meeting at a crease are not one curved surface
    from perception.synth import random_scene
    for seed in (1000, 1003):
        scan = random_scene(seed, kinds=["box", "cube"], noise="kinect")
        seg = seg_of(scan)
        assert len(seg.objects) == 1
        assert not seg.objects[0].curved, seed


def test_object_hidden_at_its_foot_and_touching_boxes_apart():
    # seed 1008: a ball behind a cube (its contact with the table hidden);
    # seed 1002: a cylinder touching a cube in the image
    from perception.synth import random_scene
    for seed in (1008, 1002):
        scan = random_scene(seed, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
        seg = seg_of(scan)
        assert len(seg.objects) == 3, seed
        oid = seg.maps["objects"]
        measured = np.isfinite(scan.depth_m)
        owners = set()
        for o in scan.truth["objects"]:
            m = (scan.object_ids == o["id"]) & measured
            ids, cnt = np.unique(oid[m][oid[m] >= 0], return_counts=True)
            assert len(ids), (seed, o["kind"])
            owners.add(int(ids[np.argmax(cnt)]))
        assert len(owners) == 3, seed


def test_contacts_in_a_crop_narrower_than_the_gap():
    # the candidate crop of a tiny object can be narrower than the largest step:
    # steps that do not fit are skipped, not a broadcasting error
    from perception.merge import _depth_contact
    from perception.regions import _shift_pairs
    from perception.sensor import KINECT_V1_NOISE
    lab = np.array([[0, 0, 1, 1]] * 3, np.int32)
    assert list(_shift_pairs(lab, 5)) == []
    z = np.full(lab.shape, 1.0, np.float32)
    got = _depth_contact(lab, np.array([True, True]), z, 525.0, KINECT_V1_NOISE, 12)
    assert got == {(0, 1): 17}
    z[:, 2:] = 1.5                                   # a depth jump: no contact
    assert _depth_contact(lab, np.array([True, True]), z, 525.0, KINECT_V1_NOISE, 12) == {}


def test_point_with_a_non_finite_x_or_y_is_missing(synth_box):
    """A pixel is valid only when all three coordinates are finite, not just z."""
    cloud = synth_box.cloud().copy()
    ys, xs = np.nonzero(np.isfinite(cloud[..., 2]))
    (y0, x0), (y1, x1) = (ys[100], xs[100]), (ys[-100], xs[-100])
    cloud[y0, x0, 0] = np.nan
    cloud[y1, x1, 1] = np.inf
    seg = segment_depth(cloud, synth_box.intrinsics, params=NO_OUTLINES)
    depth = seg.maps["depth"]
    assert np.isnan(depth[y0, x0]) and np.isnan(depth[y1, x1])
    assert seg.maps["labels"][y0, x0] == -1 and seg.maps["labels"][y1, x1] == -1
    assert int(np.isfinite(depth).sum()) == int(np.isfinite(synth_box.depth_m).sum()) - 2
    # repeated runs give the same result (the per-scan noise cache is reset per call)
    again = segment_depth(cloud, synth_box.intrinsics, params=NO_OUTLINES)
    assert np.array_equal(again.maps["labels"], seg.maps["labels"])


def test_majority_plane_refits_a_region_mixed_across_an_edge():
    # a face at 1 m with a strip of a perpendicular neighbour (10 % of the points):
    # the least-squares plane is tilted, the majority plane is the face's
    from perception.planes import fit_plane
    from perception.objects import _majority_plane
    from perception.regions import _noise_of
    from perception.sensor import KINECT_V1_NOISE
    rng = np.random.default_rng(3)
    u, v = rng.uniform(-0.05, 0.05, (2, 900))
    face = np.c_[u, v, 1.0 + 0.002 * rng.standard_normal(900)]
    strip = np.c_[rng.uniform(0.05, 0.06, 100), rng.uniform(-0.05, 0.05, 100),
                  1.0 - rng.uniform(0.0, 0.03, 100)]
    mixed = fit_plane(np.vstack([face, strip]))
    focal = KINECT_V1.fx
    assert mixed.rms_m > 1.2 * _noise_of(mixed, focal, KINECT_V1_NOISE)
    maj = _majority_plane(np.vstack([face, strip]), mixed, focal, KINECT_V1_NOISE)
    assert angle_deg(maj.normal, [0.0, 0.0, -1.0]) < 1.0 < angle_deg(mixed.normal, [0, 0, -1])
    # a clean face is returned as it is
    clean = fit_plane(face)
    assert _majority_plane(face, clean, focal, KINECT_V1_NOISE) is clean


def test_rim_pixels_move_only_cap_pixels_next_to_the_cap():
    # a 40 x 40 image: cap (plane z = 1 m, normal towards the camera) on the left,
    # the curved segment on the right; its first columns lie on the cap's plane with
    # cap-like normals (the rim band), the rest is off the plane or turned away
    from perception.planes import fit_plane
    from perception.objects import _rim_pixels
    from perception.sensor import KINECT_V1_NOISE
    h = w = 40
    yy, xx = np.mgrid[0:h, 0:w]
    pts = np.stack([(xx - 20) * 0.002, (yy - 20) * 0.002, np.ones((h, w))], -1)
    nrm = np.zeros((h, w, 3))
    nrm[..., 2] = -1.0
    side = xx >= 20
    off = xx >= 24
    pts[..., 2] = np.where(off, 1.0 + 0.01 * (xx - 23), 1.0)
    turned = (xx >= 22) & (xx < 24)
    nrm[turned] = [np.sin(np.deg2rad(60)), 0.0, -np.cos(np.deg2rad(60))]
    cap = ~side
    fpix = np.flatnonzero(cap)
    cpix = np.flatnonzero(side)
    plane = fit_plane(pts.reshape(-1, 3)[fpix])
    move = _rim_pixels(cpix, fpix, plane, pts.reshape(-1, 3), nrm.reshape(-1, 3), (h, w),
                       KINECT_V1.fx, KINECT_V1_NOISE)
    moved = np.zeros(h * w, bool)
    moved[cpix[move]] = True
    moved = moved.reshape(h, w)
    assert moved[:, 20:22].all()                       # the rim band goes to the cap
    assert not moved[:, 22:].any()                     # turned normals, off the plane
    # nothing moves when the face is far away in the image
    far = np.flatnonzero(cap & (xx < 5))
    assert not _rim_pixels(cpix, far, plane, pts.reshape(-1, 3), nrm.reshape(-1, 3), (h, w),
                           KINECT_V1.fx, KINECT_V1_NOISE).any()


def test_band_refit_finds_the_plane_most_points_lie_on():
    """A face with a rim of its neighbour: the band refits converge on the face's plane;
    a bound above what a band keeps gives None."""
    from perception.planes import fit_plane
    from perception.regions import _band_refit
    rng = np.random.default_rng(3)
    face = np.c_[rng.uniform(-0.1, 0.1, (900, 2)), 1.0 + rng.normal(0, 0.001, 900)]
    rim = np.c_[rng.uniform(0.1, 0.12, 100), rng.uniform(-0.1, 0.1, 100),
                1.0 - rng.uniform(0.01, 0.03, 100)]
    q = np.vstack([face, rim])
    tilted = fit_plane(q)
    assert abs(tilted.normal[2]) < 0.999                       # the rim tilts it by ~2.7 deg
    got = _band_refit(q, tilted, 0.002, 3, 0.5 * len(q))
    assert got is not None and got.n_points == len(face)       # the face's points, no rim
    assert np.allclose(np.abs(got.normal), np.abs(fit_plane(face).normal), atol=1e-9)
    assert _band_refit(q, tilted, 0.002, 3, len(face) + 1) is None
