"""Multi-object scenes and the support choice: objects apart, curved contacts, the table under a mug."""
from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest

from perception.pipeline import segment_scan
from perception.segment import segment_depth
from perception.synth import random_scene
import perception.merge as merge_mod
import perception.normals as normals_mod

NO_OUTLINES = {"outlines": False}


def owners(scan, seg) -> list:
    """The detected object holding most of each truth object's measured pixels (None: none)."""
    oid = seg.maps["objects"]
    measured = np.isfinite(scan.depth_m)
    out = []
    for o in scan.truth["objects"]:
        m = (scan.object_ids == o["id"]) & measured
        ids, cnt = np.unique(oid[m][oid[m] >= 0], return_counts=True)
        out.append(int(ids[np.argmax(cnt)]) if len(ids) else None)
    return out


def test_table_under_the_mug_is_the_support_not_the_wall(real_dir):
    # PCL's cylinder-segmentation input: a mug on a table, a wall and shelf behind.
    # The wall lies below the table's extended plane (seen past the table's far edge);
    # it must not disqualify the table, and the mug is one object with a curved side.
    from perception.io import load_scan
    path = real_dir / "pcl" / "table_scene_mug_stereo_textured.pcd"
    if not path.exists():
        pytest.skip(f"{path} missing")
    seg = segment_scan(load_scan(path), params=NO_OUTLINES)
    assert seg.support is not None
    assert seg.support.normal[1] < -0.7                    # the table faces up
    assert seg.support.n_points > 80_000
    mugs = [o for o in seg.objects if o.curved]
    assert len(mugs) == 1
    (mug,) = mugs
    cyl = max(mug.curved, key=lambda c: len(c.points_m)).cylinder
    assert cyl is not None
    assert 0.025 < cyl.radius_m < 0.06                     # a mug, about 8 cm across
    # it stands on the table: its axis is along the table normal
    assert abs(float(np.dot(cyl.axis, seg.support.normal))) > np.cos(np.deg2rad(20))


def _curved_objects_apart(seed, n_objects, kinds):
    """Segment random scene ``seed`` (Kinect noise, 0.7-1.5 m) of curved ``kinds`` and
    check that each comes out as an object of its own with one curved segment."""
    scan = random_scene(seed, n_objects=n_objects, distance_m=(0.7, 1.5), noise="kinect")
    assert sorted(o["kind"] for o in scan.truth["objects"]) == kinds
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    assert None not in got and len(set(got)) == n_objects
    assert len(seg.objects) == n_objects
    for o in seg.objects:
        assert len(o.curved) == 1
    return seg


@pytest.mark.parametrize("seed, kinds", [
    (1077, ["cylinder", "sphere"]),   # a ball in front of a can, touching it in the image
    (1041, ["sphere", "sphere"]),     # two balls, one partly behind the other: one region
    (1025, ["cylinder", "sphere"]),   # a ball behind a can's cap, 1 cm from the can
])
def test_curved_objects_touching_in_the_image_stay_apart(seed, kinds):
    # Curved regions in image contact are one object only on one surface: the
    # contact continuous in depth, a cap or a second wall within the primitive's
    # radius; a curved region of two depth-separated groups is split first.
    seg = _curved_objects_apart(seed, 2, kinds)
    for o in seg.objects:
        prim = o.curved[0].sphere or o.curved[0].cylinder
        assert prim is not None


def test_a_can_keeps_its_cap():
    # the cap lies within the side's cylinder radius: one object, a face and a side
    scan = random_scene(1025, n_objects=2, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    (can,) = [o for o in seg.objects if o.curved and o.curved[0].cylinder is not None]
    assert len(can.faces) == 1
    cap = can.faces[0]
    axis = can.curved[0].cylinder.axis
    assert abs(float(np.dot(cap.normal, axis))) > np.cos(np.deg2rad(10))


@pytest.mark.parametrize("seed", [1046, 1095])
def test_grazing_box_face_is_no_curved_segment(seed):
    # a box face seen at grazing incidence is a strip a few pixels wide, all edge band,
    # whose plane RMS exceeds the noise: it is no curved surface (no extra object, no
    # curved segment on the box)
    scan = random_scene(seed, n_objects=2, distance_m=(0.7, 1.5), noise="kinect")
    assert all(o["kind"] in ("box", "cube", "prism") for o in scan.truth["objects"])
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    assert len(seg.objects) == 2
    assert not any(o.curved for o in seg.objects)
    assert len(set(owners(scan, seg))) == 2


@pytest.mark.parametrize("seed", [1031, 1022])
def test_small_can_side_is_one_curved_segment_not_flat_shards(seed):
    # a 3-4 cm can at 1.2-1.4 m: its side comes as flat shards whose union is still
    # flat within the curved bound; a tight cylinder clearly beats their common plane
    scan = random_scene(seed, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    cans = [k for k, o in enumerate(scan.truth["objects"]) if o["kind"] == "cylinder"]
    i = min(cans, key=lambda k: scan.truth["objects"][k]["dimensions_m"][0])   # the smallest
    can = seg.objects[got[i]]
    assert len(can.curved) == 1
    cyl = can.curved[0].cylinder
    r = scan.truth["objects"][i]["dimensions_m"][0]
    assert cyl is not None and cyl.radius_m == pytest.approx(r, rel=0.3)
    assert len(seg.objects) == 3


def test_box_face_and_a_sliver_of_its_neighbour_stay_planar():
    # the same relaxed join must not bend a box face onto a sliver across the crease
    for seed, k in ((1030, 2), (1070, 2), (1030, 3)):
        scan = random_scene(seed, n_objects=k, distance_m=(0.7, 1.5), noise="kinect")
        seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
        got = owners(scan, seg)
        for o, g in zip(scan.truth["objects"], got):
            if o["kind"] in ("box", "cube", "prism"):
                assert not seg.objects[g].curved, (seed, o["kind"])


@pytest.mark.parametrize("seed", [7000, 7015, 3039])
def test_prism_faces_holding_a_crease_do_not_join_as_a_cylinder(seed):
    # two prism pieces that each already hold a crease (plane RMS ~2 noise sigmas)
    # inflate the pooled bound of a curved join; the cylinder through them leaves
    # 1.4-2 sigmas, more than any real shard join: the prism keeps no curved segment
    scan = random_scene(seed, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    prisms = [g for o, g in zip(scan.truth["objects"], got) if o["kind"] == "prism"]
    assert prisms and all(g is not None and not seg.objects[g].curved for g in prisms)


@pytest.mark.parametrize("seed, kind", [(3000, "cylinder"), (3003, "sphere"), (3010, "sphere")])
def test_small_curved_object_in_one_flat_looking_region_is_curved(seed, kind):
    # a 5-9 cm can or ball at 1.2-1.6 m comes out of the merging as one region whose
    # plane RMS is below the curved bound; one primitive explains it within the noise
    scan = random_scene(seed, n_objects=2, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    (i,) = [k for k, o in enumerate(scan.truth["objects"]) if o["kind"] == kind]
    obj = seg.objects[got[i]]
    assert len(obj.curved) == 1
    prim = obj.curved[0].sphere or obj.curved[0].cylinder
    r = scan.truth["objects"][i]["dimensions_m"][0]
    assert prim is not None and prim.radius_m == pytest.approx(r, rel=0.35)
    # the boxes and prisms next to it stay planar
    for o, g in zip(scan.truth["objects"], got):
        if o["kind"] in ("box", "cube", "prism"):
            assert not seg.objects[g].curved


def test_cap_does_not_join_a_side_whose_plane_rms_is_its_curvature():
    # a thin can (3.3 cm) at 1.3 m: its side's plane RMS is 2.4x the noise, so the
    # pooled RMS of cap and side would let a cylinder through both pass; the cap's own
    # points lie 4x their plane RMS from that cylinder, so it stays a face
    scan = random_scene(3072, n_objects=2, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    (i,) = [k for k, o in enumerate(scan.truth["objects"]) if o["kind"] == "cylinder"]
    can = seg.objects[got[i]]
    assert len(can.curved) == 1 and can.curved[0].cylinder is not None
    assert len(can.faces) == 1
    axis = can.curved[0].cylinder.axis
    assert abs(float(np.dot(can.faces[0].normal, axis))) > np.cos(np.deg2rad(15))


def test_hopeless_join_retry_is_skipped_only_with_a_proof():
    from perception.merge import _join_hopeless
    assert not _join_hopeless(None, 1000, 0.002)
    # SSE 1000 * (5 mm)^2 over 1010 points: RMS >= 4.98 mm > 1.5 * 2 mm
    assert _join_hopeless((1000, 1000 * 0.005 ** 2), 1010, 0.002)
    # close to the bound: retried (fits scatter, inlier refits)
    assert not _join_hopeless((1000, 1000 * 0.0028 ** 2), 1010, 0.002)
    # the union doubled since: retried
    assert not _join_hopeless((1000, 1000 * 0.005 ** 2), 2000, 0.002)


def test_pieces_fit_rejects_a_flat_piece_off_the_primitive():
    from types import SimpleNamespace

    from perception.merge import _pieces_fit
    rng = np.random.default_rng(0)
    # a cylinder of radius 3 cm along y and a disc (its cap) of 3 cm at y = 0.1
    t = rng.uniform(-1.2, 1.2, 600)
    side = np.c_[0.03 * np.sin(t), rng.uniform(-0.1, 0.1, 600), 1.0 - 0.03 * np.cos(t)]
    rr, ang = 0.03 * np.sqrt(rng.uniform(0, 1, 200)), rng.uniform(0, 2 * np.pi, 200)
    cap = np.c_[rr * np.cos(ang), np.full(200, 0.1), 1.0 + rr * np.sin(ang)]
    cyl = SimpleNamespace(point_m=np.array([0.0, 0.0, 1.0]), axis=np.array([0.0, 1.0, 0.0]),
                          radius_m=0.03)
    planes = [SimpleNamespace(rms_m=0.002), SimpleNamespace(rms_m=0.01)]
    q = np.vstack([cap, side])
    in_a = np.arange(len(q)) < len(cap)
    scale = lambda r: 0.002  # noqa: E731
    assert not _pieces_fit(cyl, q, in_a, (0, 1), planes, [False, False], scale)
    # the side alone against its own cylinder passes; a sliver below a tenth is not tested
    assert _pieces_fit(cyl, side, np.arange(600) < 300, (1, 1), planes, [False, False], scale)
    q2 = np.vstack([cap[:40], side])
    assert _pieces_fit(cyl, q2, np.arange(len(q2)) < 40, (0, 1), planes, [False, False], scale)


def test_bench_matched_faces_forgive_the_countable_bound_only():
    # bench/perception.py: a face found but with 303 px after segmentation (truth 413 px,
    # countable) fails the count on each side and passes the pixel matching; two objects
    # joined fail both (seed 7016: two prisms; 9011, a prism and a cube in one seed
    # component through a neck, 3083, two boxes, and 3008, a can and a ball, are no
    # longer joined)
    mod = _bench_perception()
    for seed, strict, matched in ((1055, False, True), (7016, False, False), (1000, True, True)):
        scan = random_scene(seed, n_objects=2, distance_m=(0.7, 1.5), noise="kinect")
        seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
        r = mod.evaluate(scan, seg)
        assert (r["all"], r["all_matched"]) == (strict, matched), (seed, r["causes"])


@pytest.mark.parametrize("seed, kinds", [
    (1064, ["cube", "prism", "sphere"]),   # a cube's top and a prism's top, one plane
    (3065, ["box", "prism", "sphere"]),    # a prism's top and a box's top: were one object
])
def test_tops_of_the_same_height_one_behind_the_other_stay_apart(seed, kinds):
    # Two objects of the same height seen one behind the other: their tops lie on one
    # plane and pair up across the far object's front strip; each top stays a face of
    # its own object (not one face of two objects).
    scan = random_scene(seed, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    assert sorted(o["kind"] for o in scan.truth["objects"]) == kinds
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    assert None not in got and len(set(got)) == 3
    assert len(seg.objects) == 3
    measured = np.isfinite(scan.depth_m)
    fid = seg.maps["face_ids"]
    tops = []
    for o, det in zip(scan.truth["objects"], got):
        if o["kind"] == "sphere":
            continue
        # the truth face seen facing up (normal along the support's; the bottom has the
        # same camera-facing normal and no pixels)
        ns = np.asarray(scan.truth["support"]["normal"])
        up = max(o["faces"], key=lambda f: (round(float(np.dot(f["normal"], ns)), 2), f["pixels"]))
        m = (scan.face_ids == up["id"]) & measured
        ids, cnt = np.unique(fid[m][fid[m] >= 0], return_counts=True)
        top = int(ids[np.argmax(cnt)])
        assert top in {f.id for f in seg.objects[det].faces}
        tops.append(top)
    assert len(set(tops)) == 2


@pytest.mark.parametrize("seed, kinds", [
    (7071, ["cylinder", "sphere", "sphere"]),   # a ball against a can: 5 pixel pairs
    (7058, ["sphere", "sphere", "sphere"]),     # two balls touching in the image
])
def test_curved_unions_do_not_join_at_a_few_folded_pixels(seed, kinds):
    # Two unions of shards (a whole can side, a whole ball) are curved by their size;
    # a smooth join past the raw edges needs the two segments at the contact to be
    # curved themselves, so a can and a ball touching at a few pixels stay apart.
    _curved_objects_apart(seed, 3, kinds)


@pytest.mark.parametrize("seed", [3072, 9021, 9022])
def test_big_ball_seen_over_a_nearer_object_rests_on_the_support(seed):
    # a 13-15 cm ball whose lower half is hidden behind a nearer object shows only
    # points 15 cm and more above the table; its fitted sphere's bottom touches it
    scan = random_scene(seed, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    assert None not in got and len(set(got)) == 3 and len(seg.objects) == 3
    (i,) = [k for k, o in enumerate(scan.truth["objects"]) if o["kind"] == "sphere"]
    ball = seg.objects[got[i]]
    assert len(ball.curved) == 1 and ball.curved[0].sphere is not None
    r = scan.truth["objects"][i]["dimensions_m"][0]
    assert ball.curved[0].sphere.radius_m == pytest.approx(r, rel=0.05)


def test_sphere_on_support_is_the_fitted_bottom_on_the_plane():
    from perception.features import Plane, SphereFit
    from perception.objects import _sphere_on_support
    from perception.sensor import KINECT_V1_NOISE
    n = np.array([0.0, -0.6, -0.8])
    table = Plane(normal=n, offset_m=1.0, centroid_m=-1.0 * n, n_points=10_000, rms_m=0.002)

    def ball(height_m, r=0.12, sigma=0.0005):
        # centre height_m above the table (towards the camera, along n)
        c = table.centroid_m + height_m * n + np.array([0.1, 0.0, 0.0])
        return SphereFit(center_m=c, radius_m=r, n_points=5000, rms_m=0.002,
                         radius_sigma_m=sigma)

    assert _sphere_on_support(ball(0.12), table, 525.0, KINECT_V1_NOISE)
    assert _sphere_on_support(ball(0.125), table, 525.0, KINECT_V1_NOISE)
    assert not _sphere_on_support(ball(0.20), table, 525.0, KINECT_V1_NOISE)   # 8 cm up
    assert not _sphere_on_support(ball(0.04), table, 525.0, KINECT_V1_NOISE)   # sunk in
    # an uncertain radius widens the bound
    assert _sphere_on_support(ball(0.16, sigma=0.015), table, 525.0, KINECT_V1_NOISE)


@pytest.mark.parametrize("seed", [1037, 7029, 8024, 9064])
def test_table_pixels_around_an_objects_foot_are_no_object(seed):
    # edge-band pixels around an object's foot, most of them on the table, fit a
    # plane that leans a centimetre off it: a region mostly on the support plane
    # is no object part of its own (it was reported as an extra object)
    scan = random_scene(seed, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    assert len(seg.objects) == 3
    got = owners(scan, seg)
    assert None not in got and len(set(got)) == 3


def test_mostly_support_counts_the_points_on_the_plane():
    from perception.features import Plane
    from perception.objects import _mostly_support
    from perception.sensor import KINECT_V1_NOISE
    rng = np.random.default_rng(0)
    n = np.array([0.0, -0.6, -0.8])
    table = Plane(normal=n, offset_m=1.0, centroid_m=-1.0 * n, n_points=10_000, rms_m=0.002)
    # points on the table (with 2 mm noise) and points 3-10 cm above it
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    base = table.centroid_m + rng.uniform(-0.1, 0.1, (400, 1)) * u + \
        rng.uniform(-0.1, 0.1, (400, 1)) * np.array([1.0, 0.0, 0.0])
    on = base + rng.normal(0, 0.002, (400, 1)) * n
    above = base + rng.uniform(0.03, 0.10, (400, 1)) * n
    assert _mostly_support(np.vstack([on[:300], above[:100]]), table, 525.0, KINECT_V1_NOISE)
    assert not _mostly_support(np.vstack([on[:100], above[:300]]), table, 525.0,
                               KINECT_V1_NOISE)
    assert not _mostly_support(np.full((5, 3), np.nan), table, 525.0, KINECT_V1_NOISE)


@pytest.mark.parametrize("seed", [3029, 3066, 3077])
def test_small_can_seen_as_a_strip_of_its_side_is_curved(seed):
    # a 7-9 cm can at 1.3-1.5 m whose side is one flat-looking region of ~500 px:
    # its cylinder beats the plane by 14-25 % and its normals turn with the cylinder
    # (3077: a side of 500 px whose plane RMS is 1.15 noise sigmas, fitted within 0.98
    # sigmas: 0.86 of the plane's RMS, beyond the 3 RMS scatters of 500 points)
    scan = random_scene(seed, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    cans = [k for k, o in enumerate(scan.truth["objects"]) if o["kind"] == "cylinder"]
    for i in cans:
        can = seg.objects[got[i]]
        assert len(can.curved) == 1 and can.curved[0].cylinder is not None
        r = scan.truth["objects"][i]["dimensions_m"][0]
        assert can.curved[0].cylinder.radius_m == pytest.approx(r, rel=0.25)


@pytest.mark.parametrize("seed", [7061, 9017])
def test_flat_face_bent_by_its_rim_is_no_curved_segment(seed):
    # a prism face whose rim pixels let a cylinder beat its plane (RMS 0.74-0.8 of
    # it) keeps its normals about one direction: it stays a face
    scan = random_scene(seed, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    for o, g in zip(scan.truth["objects"], got):
        if o["kind"] in ("box", "cube", "prism"):
            assert g is not None and not seg.objects[g].curved, o["kind"]


def test_normal_misfit_follows_the_surface():
    from perception.features import CylinderFit, Plane
    from perception.merge import _normal_misfit_deg
    rng = np.random.default_rng(1)
    # a 5 cm can's visible side, 1.2 m away, axis along image y
    th = rng.uniform(-1.2, 1.2, 600)
    yy = rng.uniform(-0.05, 0.05, 600)
    c = np.array([0.0, 0.0, 1.2])
    q = c + np.stack([0.05 * np.sin(th), yy, -0.05 * np.cos(th)], 1)
    nrm = np.stack([np.sin(th), np.zeros_like(th), -np.cos(th)], 1)
    cyl = CylinderFit(point_m=c, axis=np.array([0.0, 1.0, 0.0]), radius_m=0.05,
                      height_m=0.1, n_points=600, rms_m=0.001)
    plane = Plane(normal=np.array([0.0, 0.0, -1.0]), offset_m=1.16,
                  centroid_m=q.mean(0), n_points=600, rms_m=0.01)
    d_prim, d_plane = _normal_misfit_deg(cyl, q, nrm, plane)
    assert d_prim < 1.0 and d_plane > 25.0
    # a flat patch: its normals are the plane's, not the cylinder's
    flat = c + np.stack([0.05 * np.sin(th), yy, np.full_like(th, -0.05)], 1)
    d_prim, d_plane = _normal_misfit_deg(cyl, flat, np.tile([0.0, 0.0, -1.0], (600, 1)), plane)
    assert d_plane < 1.0 and d_prim > 25.0


def test_cap_with_a_sliver_off_its_plane_is_no_sphere():
    # a 12 cm can's cap and a sliver of edge band off its plane: their union's plane
    # RMS is above the curved bound, and a sphere of 2.5 m radius fits the cap's flat
    # points within the noise; a join's primitive must bend over the union (radius
    # within 5 widths), so the cap stays a face
    scan = random_scene(3073, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    for i, o in enumerate(scan.truth["objects"]):
        if o["kind"] != "cylinder":
            continue
        can = seg.objects[got[i]]
        caps = [f for f in can.faces if len(f.pixels) >= 400]    # the sliver may stay
        assert len(caps) == 1 and len(can.curved) == 1
        assert can.curved[0].cylinder is not None
        assert abs(float(np.dot(caps[0].normal, can.curved[0].cylinder.axis))) > \
            np.cos(np.deg2rad(15))


def test_crease_band_goes_to_the_faces_it_lies_on():
    from perception.features import Plane
    from perception.objects import _crease_band
    from perception.segment import SegmentParams
    from perception.sensor import KINECT_V1_NOISE
    rng = np.random.default_rng(2)
    # two faces of a box 1 m away meeting at a 90 deg edge along image y (x = 0)
    na, nb = np.array([-0.6, 0.0, -0.8]), np.array([0.8, 0.0, -0.6])
    edge = np.array([0.0, 0.0, 1.0])
    da, db = np.cross([0.0, 1.0, 0.0], na), np.cross(nb, [0.0, 1.0, 0.0])   # away from the edge

    def face(n, d, w, m):
        t = rng.uniform(0.0, w, (m, 1))
        y = rng.uniform(-0.05, 0.05, (m, 1)) * np.array([0.0, 1.0, 0.0])
        return edge + t * d + y + rng.normal(0.0, 0.0015, (m, 1)) * n

    def plane(n, pts):
        return Plane(normal=n, offset_m=-float(n @ edge), centroid_m=pts.mean(0),
                     n_points=len(pts), rms_m=0.0015)

    pa, pb = plane(na, face(na, da, 0.1, 50)), plane(nb, face(nb, db, 0.1, 50))
    p = SegmentParams()
    # the band along the edge: 1 cm of each face
    band = np.vstack([face(na, da, 0.01, 200), face(nb, db, 0.01, 200)])
    to = _crease_band(band, [pa, pb], 525.0, KINECT_V1_NOISE, p)
    assert to is not None
    # (points within a noise band of the edge lie on both planes: either is right)
    assert (to[:200] == 0).mean() > 0.75 and (to[200:] == 1).mean() > 0.75
    # a third face 4 cm wide, tilted 40 deg from face a about the same edge: a face
    n3 = np.array([-0.6 * np.cos(0.7) + 0.8 * np.sin(0.7), 0.0,
                   -0.8 * np.cos(0.7) - 0.6 * np.sin(0.7)])
    n3 /= np.linalg.norm(n3)
    third = face(n3, np.cross([0.0, 1.0, 0.0], n3), 0.04, 400)
    assert _crease_band(third, [pa, pb], 525.0, KINECT_V1_NOISE, p) is None
    assert _crease_band(np.full((5, 3), np.nan), [pa, pb], 525.0, KINECT_V1_NOISE, p) is None
    # the band's own plane: at the noise, the test holds; fitted far below the model's
    # noise (a distant real scan whose noise the model overstates), the region stays
    own = Plane(normal=(na + nb) / np.linalg.norm(na + nb), offset_m=0.0,
                centroid_m=band.mean(0), n_points=len(band), rms_m=0.0015)
    assert _crease_band(band, [pa, pb], 525.0, KINECT_V1_NOISE, p, own=own) is not None
    tight = Plane(normal=own.normal, offset_m=0.0, centroid_m=own.centroid_m,
                  n_points=len(band), rms_m=0.0003)
    assert _crease_band(band, [pa, pb], 525.0, KINECT_V1_NOISE, p, own=tight) is None


@functools.lru_cache(maxsize=1)
def _bench_perception():
    """bench/perception.py as a module (its evaluate is the benchmark's definition)."""
    import importlib.util
    import sys
    from pathlib import Path
    bench = Path(__file__).resolve().parents[1] / "bench"
    sys.path.insert(0, str(bench))
    try:
        spec = importlib.util.spec_from_file_location("bench_perception_b", bench / "perception.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(bench))
    return mod



def _three_object_result(seed: int) -> dict:
    """The benchmark's verdict (bench/perception.py's evaluate) on three-object scene ``seed``."""
    scan = random_scene(seed, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    return _bench_perception().evaluate(scan, seg)

@pytest.mark.parametrize("seed", [3064, 3084, 8073, 10080, 10036, 7091, 7065])
def test_band_between_two_faces_is_no_face_of_its_own(seed):
    # a region that the normal window left along a prism's or box's edge (pixels of
    # both faces, a compromise plane between them; 400-620 px, countable by size) was
    # reported as one more face, or (10036, two such bands; 7091, a band of a cube's
    # face with some table; 7065, a flat shard of a ball) as an object of its own
    r = _three_object_result(seed)
    assert r["all"], r["causes"]


def _moments_of(q):
    return len(q), q.sum(0), q.T @ q


def _top_patch(rng, x0, x1, height, m, sig=0.0022):
    """A horizontal patch (z is height here) of ``m`` points over x0..x1 and y 0..0.15 m,
    with depth noise ``sig`` along z (Kinect at about 1.2 m), metres."""
    xy = np.column_stack([rng.uniform(x0, x1, m), rng.uniform(0.0, 0.15, m)])
    return np.column_stack([xy, height + rng.normal(0.0, sig, m)])


def _two_pieces(qa, qb):
    """The pieces' own planes, their moments and their union's plane: the arguments of
    segment's _one_plane, _parallel and _step_resolved."""
    from perception.planes import fit_plane, plane_from_moments
    ma, mb = _moments_of(qa), _moments_of(qb)
    merged = plane_from_moments(ma[0] + mb[0], ma[1] + mb[1], ma[2] + mb[2])
    return fit_plane(qa), fit_plane(qb), ma, mb, merged


def test_parallel_planes_a_step_apart_are_not_one_plane():
    from perception.merge import _one_plane, _parallel
    rng = np.random.default_rng(5)

    def top(x0, x1, height, m):
        return _top_patch(rng, x0, x1, height, m)

    # the tops of two boxes 5 mm apart in height, side by side (8000 and 2000 px)
    pa, pb, ma, mb, merged = _two_pieces(top(0.0, 0.2, 0.163, 8000), top(0.21, 0.3, 0.158, 2000))
    assert _parallel(pa, pb, ma, mb)
    assert not _one_plane(merged, pa, pb, ma[0], mb[0])
    # two pieces of one top (an occluder's edge band between them): one plane
    pa, pb, ma, mb, merged = _two_pieces(top(0.0, 0.2, 0.163, 8000), top(0.21, 0.3, 0.163, 2000))
    assert _parallel(pa, pb, ma, mb)
    assert _one_plane(merged, pa, pb, ma[0], mb[0])
    # two pieces of a surface bent by 2 deg (a real table, a bulging cardboard face):
    # their fits resolve the turn, so they are not parallel and the step test is moot
    qa = top(0.0, 0.2, 0.163, 8000)
    qb = top(0.21, 0.3, 0.0, 2000)
    qb[:, 2] += 0.163 + np.tan(np.deg2rad(2.0)) * (qb[:, 0] - 0.205)
    pa, pb, ma, mb, merged = _two_pieces(qa, qb)
    assert not _parallel(pa, pb, ma, mb)


@pytest.mark.parametrize("seed", [8069, 9084])
def test_faces_of_two_objects_a_step_apart_stay_apart(seed):
    # 9084: a cube's face and a prism's face on parallel planes 8 mm apart were one
    # region (the per-point coplanar tolerance is 6 noise sigmas); 8069: the same for
    # two shards, after which a ball and a can were one object
    r = _three_object_result(seed)
    assert r["all"], r["causes"]


def test_a_step_that_the_fits_resolve_splits_parallel_pieces():
    from perception.planes import fit_plane
    from perception.merge import _one_plane, _parallel, _step_resolved
    rng = np.random.default_rng(0)

    def top(x0, x1, height, m):
        return _top_patch(rng, x0, x1, height, m)

    def pieces(step):
        return _two_pieces(top(0.0, 0.2, 0.163, 2000), top(0.21, 0.3, 0.163 - step, 1000))

    # a can's cap and a cube's top 2 mm apart in height: the union's RMS barely
    # grows (within the RMS test's scatter), but each fit puts the other's centroid
    # 2 mm off its plane, many standard errors
    pa, pb, ma, mb, merged = pieces(0.002)
    assert _parallel(pa, pb, ma, mb) and _one_plane(merged, pa, pb, ma[0], mb[0])
    assert _step_resolved(pa, pb, ma, mb)
    # two pieces of one top: no step
    pa, pb, ma, mb, merged = pieces(0.0)
    assert not _step_resolved(pa, pb, ma, mb)
    # a bigger lever with as few points: the tilts' errors grow with it
    qa, qb = top(0.0, 0.05, 0.163, 300), top(1.0, 1.05, 0.162, 300)
    ma, mb = _moments_of(qa), _moments_of(qb)
    assert not _step_resolved(fit_plane(qa), fit_plane(qb), ma, mb)


@pytest.mark.parametrize("seed", [9005])
def test_coplanar_looking_tops_of_a_can_and_a_cube_stay_apart(seed):
    # a can's cap and a cube's top, 2-3 mm apart in height, were one region
    r = _three_object_result(seed)
    assert r["all"], r["causes"]


@pytest.mark.parametrize("seed", [10072, 9023, 1032])
def test_ball_is_not_chained_to_a_box_through_a_mixed_sliver(seed):
    # 10072: a sliver holding the ball's rim and a strip of the cube's face behind it
    # joined both; the cube's faces are not within the ball's radius (9023: a ball
    # and a can's cap the same way; 1032: a ball by a prism, which the crease test's
    # oblique footprint alone would join)
    r = _three_object_result(seed)
    assert r["all"], r["causes"]


def test_narrow_oblique_face_joins_its_prism():
    # 8018: a prism's face seen at 70 deg, 5 px wide, was an object of its own: the
    # crease test's ring spans 3 px on the image, three times that on such a face
    r = _three_object_result(8018)
    assert r["all"], r["causes"]


def test_curved_alone_leaves_the_support_rim_out_of_its_fit(monkeypatch):
    # 1061: a 7.6 cm can 1.24 m away is one flat-looking region (plane RMS 1.4 noise
    # sigmas) holding its foot and a few pixels of the table around it; those points
    # pull the cylinder through the region to a radius of 0.69 m (18 radii, beyond
    # 2.5 widths), the side alone fits the can (3.8 cm radius)
    from perception.merge import _curved_alone, _primitive_of
    scan = random_scene(1061, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    can = next(o for o in scan.truth["objects"] if o["kind"] == "cylinder")
    calls = []
    real = merge_mod._curved_alone

    def spy(pix, reg_planes, reg_curved, *args, **kw):
        # the regions' state before the call (it marks reg_curved in place)
        calls.append(((dict(pix), list(reg_planes), list(reg_curved)) + args, kw))
        return real(pix, reg_planes, reg_curved, *args, **kw)

    monkeypatch.setattr(merge_mod, "_curved_alone", spy)
    segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    (pix, reg_planes, reg_curved, moments, pts_all, nrm_all, fit_curved, focal, noise, p,
     max_fit), kw = calls[0]
    support = kw["support"]
    assert support is not None and fit_curved is not None
    # the flat regions that one primitive explains only without the support's points
    flipped = []
    for r, px in pix.items():
        if reg_planes[r] is None or reg_curved[r]:
            continue
        got = {}
        for s in (None, support):
            rc = list(reg_curved)
            _curved_alone({r: px}, reg_planes, rc, moments, pts_all, nrm_all, fit_curved,
                          focal, noise, p, max_fit, support=s)
            got[s is None] = rc[r]
        if got[False] and not got[True]:
            flipped.append(r)
    assert len(flipped) == 1
    px = pix[flipped[0]]
    q = pts_all[px].astype(np.float64)
    nn = nrm_all[px].astype(np.float64)
    ok = np.isfinite(q).all(1) & np.isfinite(nn).all(1)
    q, nn = q[ok], nn[ok]
    zz = np.maximum(q[:, 2], 0.1)
    on = np.abs(support.distance(q)) <= \
        3.0 * normals_mod.effective_sigma_m(zz, focal, noise) + 0.5 * zz / focal
    assert 0 < on.sum() < 0.2 * len(q)                     # a few rim points
    radius = can["dimensions_m"][0]
    assert _primitive_of(q, nn, fit_curved, noise).radius_m > 10.0 * radius
    assert _primitive_of(q[~on], nn[~on], fit_curved, noise).radius_m == \
        pytest.approx(radius, rel=0.2)


def _crease_scene(e_px, shift_m=0.0, incidence_deg=70.0, z_m=1.2, size=40, f=525.0):
    """Two faces meeting on a vertical crease at the image's middle column, 1.2 m away.

    The left face is seen at ``incidence_deg``, the right one at 20 deg; the right
    face's region also holds the ``e_px`` columns of the left face next to the crease
    (its edge band); the left face's region is the 5 columns beyond them.  With
    ``shift_m`` that region lies that much farther along the rays (nearer when
    negative): an occlusion, no crease.
    """
    from perception.planes import fit_plane
    v, u = np.mgrid[0:size, 0:size].astype(float)
    c = size / 2.0
    ray = np.stack([(u - c) / f, (v - c) / f, np.ones_like(u)], -1)
    p0 = np.array([0.0, 0.0, z_m])
    ta_, tb_ = np.deg2rad(incidence_deg), np.deg2rad(20.0)
    na = np.array([np.sin(ta_), 0.0, -np.cos(ta_)])
    nb = np.array([-np.sin(tb_), 0.0, -np.cos(tb_)])
    left = u < c
    t = np.where(left, (na @ p0) / (ray @ na), (nb @ p0) / (ray @ nb))
    labels = np.full((size, size), -1, np.int32)
    labels[(u < c - e_px) & (u >= c - e_px - 5)] = 0
    labels[u >= c - e_px] = 1
    t[labels == 0] += shift_m
    cloud = (t[..., None] * ray).astype(np.float32)
    planes = [fit_plane(cloud[labels == k].astype(np.float64)) for k in (0, 1)]
    return labels, cloud, planes, f


def test_crease_contact_stretches_the_ring_on_an_oblique_face():
    # a face seen at 70 deg: the ring's 3 px span three times their footprint across
    # the line of sight on it, and the ring's median pixel lies that far off the
    # neighbour's plane; the unstretched footprint would call the crease a depth gap
    from perception.sensor import KINECT_V1_NOISE
    from perception.objects import _crease_contact
    from perception.regions import _noise_of
    labels, cloud, planes, f = _crease_scene(3)
    ring = (cv2.dilate((labels == 1).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0) & \
        (labels == 0)
    q = cloud[ring].astype(np.float64)
    zc = float(np.median(q[:, 2]))
    d = float(np.median(np.abs(planes[1].distance(q))))
    noise3 = 3.0 * _noise_of(planes[1], f, KINECT_V1_NOISE)
    assert d > 1.2 * (noise3 + 2 * 3 * zc / f)          # beyond the footprint seen head-on
    assert d < 0.8 * (noise3 + 2 * 3 * zc / f / np.cos(np.deg2rad(70.0)))
    assert _crease_contact(labels, 0, 1, planes, cloud, f, KINECT_V1_NOISE)
    # the oblique face 5 cm nearer along the rays (it occludes the other): no crease
    labels, cloud, planes, f = _crease_scene(3, shift_m=-0.05)
    assert not _crease_contact(labels, 0, 1, planes, cloud, f, KINECT_V1_NOISE)


def test_primitives_hold_asks_every_planar_face_of_the_other_group():
    from perception.features import Plane, SphereFit
    from perception.sensor import KINECT_V1_NOISE
    from perception.objects import _primitives_hold
    rng = np.random.default_rng(2)
    ball = SphereFit(center_m=np.array([0.0, 0.0, 1.2]), radius_m=0.05, n_points=500,
                     rms_m=0.002)

    def patch(c, half=0.02):
        # a 4 cm square patch facing the camera at c, metres
        return np.asarray(c) + np.column_stack([rng.uniform(-half, half, (200, 2)),
                                                np.zeros(200)])

    pts = {0: patch([0.0, 0.0, 1.15]),          # the ball's region (its primitive above)
           1: patch([0.0, -0.03, 1.16]),        # a face within the ball's radius (a cut)
           2: patch([0.0, 0.0, 1.30]),          # a box face behind the ball, 10 cm off
           3: patch([0.08, 0.0, 1.30])}         # a strip: never asked
    planes = [Plane(normal=np.array([0.0, 0.0, -1.0]), offset_m=float(q[0, 2]),
                    centroid_m=q.mean(0), n_points=len(q), rms_m=0.002) for q in pts.values()]
    curved = [True, False, False, False]
    strip = [False, False, False, True]
    prims = {0: ball}

    def hold(ga, gb, cache=None):
        return _primitives_hold(ga, gb, curved, strip, lambda r: prims.get(r), pts.get,
                                planes, 525.0, KINECT_V1_NOISE, cache)

    assert hold([0], [1]) and hold([1], [0])
    # the sliver joined the ball to the box: the box's face is not within its radius
    assert not hold([0, 1], [2]) and not hold([2], [0, 1])
    assert hold([0], [3])                        # strips are not asked
    prims[0] = None                              # no primitive: nothing to ask
    assert hold([0], [2])
    prims[0] = ball
    cache: dict = {}
    assert not hold([0], [1, 2], cache) and cache == {(0, 1): True, (0, 2): False}


def test_a_step_beyond_the_turn_splits_near_parallel_pieces():
    from perception.merge import _parallel, _step_beyond_turn
    rng = np.random.default_rng(3)

    def bent(step, deg, x0=0.21):
        # piece a flat over x 0..0.2 m; piece b over x0..x0+0.09 m, turned by deg about
        # the line x = 0.205 m (a crease between them) and lowered by step metres
        qa = _top_patch(rng, 0.0, 0.2, 0.163, 6000)
        qb = _top_patch(rng, x0, x0 + 0.09, 0.163 - step, 800)
        qb[:, 2] += np.tan(np.deg2rad(deg)) * (qb[:, 0] - 0.205)
        pa, pb, ma, mb, _merged = _two_pieces(qa, qb)
        return pa, pb, ma, mb

    # one surface folded by 1.5 deg (a bent cardboard top, a real table): the turn
    # explains every distance between the pieces' planes
    pa, pb, ma, mb = bent(0.0, 1.5)
    assert not _parallel(pa, pb, ma, mb)
    assert not _step_beyond_turn(pa, pb, ma, mb)
    # ... folded by 5 deg with the pieces farther apart: still one surface
    assert not _step_beyond_turn(*bent(0.0, 5.0, x0=0.3))
    # the tops of two boxes 8 mm apart in height, fitted 1 deg apart (the smaller one
    # tilted by a strip of its neighbour): the step is far beyond what 1 deg explains
    pa, pb, ma, mb = bent(0.008, 1.0)
    assert not _parallel(pa, pb, ma, mb)
    assert _step_beyond_turn(pa, pb, ma, mb)


def test_near_parallel_pieces_a_step_apart_are_not_merged():
    # 10099: two pieces of a 3 cm can's side (680 and 640 px) 6.5 deg apart, whose
    # planes miss each other's centroids by 4 and 8 mm on opposite sides (a fold of
    # 6.5 deg explains 4 mm), were merged as one flat face: the can had no curved
    # segment; kept apart, they join as its cylinder
    scan = random_scene(10099, n_objects=2, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    r = _bench_perception().evaluate(scan, seg)
    assert r["all"], r["causes"]


def test_face_and_rim_tells_a_face_with_a_rim_from_a_curved_surface():
    from perception.planes import fit_plane
    from perception.merge import _face_and_rim
    from perception.regions import _noise_of
    from perception.sensor import KINECT_V1_NOISE
    rng = np.random.default_rng(11)
    f = 525.0

    def facing(q):
        # the patches below lie in camera x/y at about 1.2 m depth (z along the view)
        return q[:, [0, 1, 2]] + np.array([0.0, 0.0, 1.2])

    sig = _noise_of(fit_plane(facing(_top_patch(rng, 0.0, 0.1, 0.0, 500))), f,
                    KINECT_V1_NOISE)
    # a face (2500 points, 0.1 x 0.15 m) with 4 % of table points 9 cm behind it
    # (the support seen past its edge): plane RMS several sigmas, one plane holds 96 %
    face = _top_patch(rng, 0.0, 0.1, 0.0, 2500, sig=sig)
    rim = _top_patch(rng, 0.095, 0.1, 0.09, 100, sig=sig)
    q = facing(np.vstack([face, rim]))
    whole = fit_plane(q)
    assert whole.rms_m > 2.5 * _noise_of(whole, f, KINECT_V1_NOISE)
    got = _face_and_rim(q, whole, f, KINECT_V1_NOISE)
    assert got is not None and got[0].n_points >= 2400
    got = got[0]
    assert abs(float(got.normal @ np.array([0.0, 0.0, -1.0]))) > np.cos(np.deg2rad(1.0))
    # an arc of a can (radius 4.5 cm, 120 deg of it seen) with the same noise: its chord
    # plane's RMS is over 2.5 sigmas, and no plane holds 90 % of it within 2.5 sigmas
    t = rng.uniform(-np.pi / 3, np.pi / 3, 2500)
    arc = np.column_stack([0.045 * np.sin(t), rng.uniform(0.0, 0.15, 2500),
                           -0.045 * np.cos(t) + rng.normal(0.0, sig, 2500)])
    q = facing(arc)
    chord = fit_plane(q)
    assert chord.rms_m > 2.5 * _noise_of(chord, f, KINECT_V1_NOISE)
    assert _face_and_rim(q, chord, f, KINECT_V1_NOISE) is None


@pytest.mark.parametrize("seed", [8008, 8016])
def test_a_face_with_a_rim_or_a_crease_band_is_no_curved_segment(seed):
    # 8008: a box's face holding a strip of its neighbour and 82 table pixels 9 cm
    # behind it (plane RMS 3.4 sigmas) was a curved segment; 8016: a 347 px band along
    # a prism's crease (half of each face, plane RMS of the two planes) was one
    r = _three_object_result(seed)
    assert r["all"], r["causes"]


def test_bend_rms_is_what_the_noise_leaves_of_a_pieces_rms():
    from perception.features import Plane
    from perception.merge import _bend_rms

    def piece(rms):
        return Plane(normal=np.array([0.0, 0.0, -1.0]), offset_m=1.2,
                     centroid_m=np.array([0.0, 0.0, 1.2]), n_points=1500, rms_m=rms)

    sig = 0.0025
    e = 3.0 / np.sqrt(3000.0)
    # a piece fitting its plane to the noise: only the RMS estimates' scatter is left
    got = _bend_rms(piece(sig), 1500, sig)
    assert got == pytest.approx(sig * np.sqrt((1 + e) ** 2 - (1 - e) ** 2))
    assert got < 0.5 * sig
    # a piece 30 % above the noise hides a bend of about sqrt(1.3^2 - 1) sigmas
    assert _bend_rms(piece(1.3 * sig), 1500, sig) > 0.83 * sig
    # a model that overstates the noise: the piece's own RMS is the noise
    assert _bend_rms(piece(0.5 * sig), 1500, sig) == pytest.approx(0.5 * got)
    # fewer points, a wider scatter of the estimates
    assert _bend_rms(piece(sig), 300, sig) > got


def test_two_flat_prism_faces_forty_degrees_apart_are_no_arc():
    # 9042: a prism's two faces (2100 and 1900 px, plane RMS 1.03 noise sigmas each)
    # meet at 40 deg with a third of their contact free of normal edges; the sagitta
    # bound with the whole noise as the bend's allowance let them join as one smooth
    # (curved) surface; the can's side pieces beside them still join
    r = _three_object_result(9042)
    assert r["all"], r["causes"]


def test_noise_holds_reads_planar_pieces_only():
    from perception.features import Plane
    from perception.merge import _noise_holds
    from perception.regions import _noise_of
    from perception.sensor import KINECT_V1_NOISE
    f = 525.0

    def piece(ratio):
        pl = Plane(normal=np.array([0.0, 0.0, -1.0]), offset_m=1.2,
                   centroid_m=np.array([0.0, 0.0, 1.2]), n_points=1000, rms_m=1e-3)
        sig = _noise_of(pl, f, KINECT_V1_NOISE)
        return Plane(normal=pl.normal, offset_m=1.2, centroid_m=pl.centroid_m,
                     n_points=1000, rms_m=ratio * sig)

    # the two largest pieces are curved (plane RMS 4 sigmas: their curvature); the
    # planar ones fit at half the model's noise, so the model does not hold
    planes = [piece(4.0), piece(4.0), piece(0.5), piece(0.5), piece(0.5)]
    counts = np.array([5000, 4000, 3000, 2000, 1000])
    curved = [True, True, False, False, False]
    assert _noise_holds(planes, counts, f, KINECT_V1_NOISE)             # every piece
    assert not _noise_holds(planes, counts, f, KINECT_V1_NOISE, curved=lambda i: curved[i])
    # ... and the other way round: flat pieces at the model's noise, a flat-looking
    # curved piece (a can's side) below it among the largest
    planes = [piece(0.3), piece(1.0), piece(0.3), piece(1.0), piece(1.0)]
    curved = [True, False, True, False, False]
    assert not _noise_holds(planes, counts, f, KINECT_V1_NOISE)
    assert _noise_holds(planes, counts, f, KINECT_V1_NOISE, curved=lambda i: curved[i])
    # pieces under 50 points never count, curved or not
    assert not _noise_holds(planes, np.array([49, 40, 30, 20, 10]), f, KINECT_V1_NOISE,
                            curved=lambda i: False)


def test_merge_and_curved_join_tell_noise_holds_which_pieces_are_curved(monkeypatch, real_dir):
    # _merge asks about the segments (curved by their own plane RMS), _curved_join about
    # its regions (reg_curved).  PCL's mug scene: 4 of its 317 segments and 8 of its 34
    # regions are curved (the mug, the shelf's rounded parts); synthetic scenes' segments
    # are flat shards of their curved surfaces
    from perception.io import load_scan
    path = real_dir / "pcl" / "table_scene_mug_stereo_textured.pcd"
    if not path.exists():
        pytest.skip(f"{path} missing")
    from perception.regions import _is_curved, _zstd
    calls = []
    real = merge_mod._noise_holds

    def spy(planes, counts, focal, noise, n_big=3, curved=None):
        assert curved is not None
        calls.append([bool(curved(i)) for i in range(len(planes)) if planes[i] is not None])
        return real(planes, counts, focal, noise, n_big, curved)

    monkeypatch.setattr(merge_mod, "_noise_holds", spy)
    real_merge = merge_mod._merge
    seen = {}

    def merge_spy(seg, nseg, cnt, s1, s2, planes, pairs, coplanar_deg, p, focal, noise):
        seen["flags"] = [bool(_is_curved(pl, focal, noise, p, _zstd(cnt[i], s1[i], s2[i])))
                         for i, pl in enumerate(planes) if pl is not None]
        return real_merge(seg, nseg, cnt, s1, s2, planes, pairs, coplanar_deg, p, focal, noise)

    import perception.segment as segment_mod
    monkeypatch.setattr(segment_mod, "_merge", merge_spy)
    segment_scan(load_scan(path), params=NO_OUTLINES)
    assert len(calls) == 2
    assert calls[0] == seen["flags"] and any(calls[0]) and not all(calls[0])
    assert any(calls[1]) and not all(calls[1])


def test_a_face_with_a_rim_leaves_the_rim_out_of_its_pixels_and_moments(monkeypatch):
    # 8008: a box face with 74 table pixels 9 cm behind it and 16 of its own rim is
    # curved by its plane RMS (3.4 sigmas) until _curved_join finds it one plane with
    # a rim; the region's plane, moments and pixels must then all be the face's
    from perception.planes import plane_from_moments
    import perception.segment as segment_mod
    real_cj = merge_mod._curved_join
    real_fr = merge_mod._face_and_rim
    out, demoted = {}, []

    def fr_spy(q, plane, focal, noise, *a, **k):
        res = real_fr(q, plane, focal, noise, *a, **k)
        if res is not None:
            demoted.append((plane, res))
        return res

    def cj_spy(labels, region_of, reg_planes, *a, **k):
        res = real_cj(labels, region_of, reg_planes, *a, **k)
        out["before"] = list(reg_planes)
        out["res"] = res
        return res

    monkeypatch.setattr(merge_mod, "_face_and_rim", fr_spy)
    monkeypatch.setattr(segment_mod, "_curved_join", cj_spy)
    scan = random_scene(8008, n_objects=3, distance_m=(0.7, 1.5), noise="kinect")
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    assert len(demoted) == 1
    whole, (face, rim) = demoted[0]
    assert 60 <= int(rim.sum()) <= 150
    # the rim is the table, centimetres behind the face; the face's own noise tail
    # beyond its 2.5-sigma band stays in the face (no pinholes)
    from perception.regions import _noise_of
    from perception.sensor import KINECT_V1_NOISE
    sig = _noise_of(face, scan.intrinsics.fx, KINECT_V1_NOISE)
    labels, _region_of, reg_planes, reg_curved, (rc, r1, r2), label_index = out["res"]
    (r,) = [i for i, pl in enumerate(out["before"]) if pl is whole]
    assert not reg_curved[r] and reg_planes[r] is face
    assert label_index is None                 # the labels changed: _objects re-indexes
    pts = scan.cloud().reshape(-1, 3).astype(np.float64)
    mine = np.flatnonzero(labels.reshape(-1) == r)
    assert rc[r] == len(mine) == face.n_points
    d_face = np.abs(face.distance(pts[mine]))
    assert (d_face > 2.5 * sig).sum() >= 5          # the tail is kept ...
    assert d_face.max() <= merge_mod._RIM_SIGMAS * sig
    assert int(rim.sum()) >= 70                     # ... and the table is all rim
    np.testing.assert_allclose(r1[r], pts[mine].sum(0), rtol=1e-9)
    np.testing.assert_allclose(r2[r], pts[mine].T @ pts[mine], rtol=1e-9)
    again = plane_from_moments(int(rc[r]), r1[r], r2[r])
    assert abs(float(again.normal @ face.normal)) > np.cos(np.deg2rad(0.01))
    assert again.rms_m == pytest.approx(face.rms_m, rel=1e-6)
    # every region's count is its labelled pixels
    for i in range(len(reg_planes)):
        assert rc[i] == int((labels == i).sum())
    # the face record holds exactly the region's pixels
    face_px = [f for o in seg.objects for f in o.faces
               if np.isin(f.pixels, mine).all() and len(f.pixels) == len(mine)]
    assert len(face_px) == 1
    r_ = _bench_perception().evaluate(scan, seg)
    assert r_["all"], r_["causes"]


@pytest.mark.parametrize("seed", [1011, 10029])
def test_two_objects_do_not_share_a_seed_through_a_neck(seed):
    # faces of two boxes / cubes in one seed component through a 1-2 px neck (where
    # the objects touch in the image, off their edge bands): one segment of both
    r = _three_object_result(seed)
    assert r["all"], r["causes"]


@pytest.mark.parametrize("seed", [8029, 9055, 10019])
def test_a_leftover_blob_of_two_objects_is_cut_at_their_depth_jump(seed):
    # edge-band pixels of two objects (a can and a cube / a ball and a can / a can and a
    # prism) in one leftover blob through specks of depth edges between them: one
    # segment of both before
    r = _three_object_result(seed)
    assert r["all"], r["causes"]
