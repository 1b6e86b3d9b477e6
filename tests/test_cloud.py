"""Tests of perception.cloud.segment_cloud on synthesized scans (back-projected) and real clouds."""
import math

import numpy as np
import pytest

from perception.camera import cloud_from_depth
from perception.cloud import segment_cloud
from perception.features import Segmentation
from perception.ransac import RansacParams, detect_shapes
from perception.synth import SynthObject, render_scene



def angle_deg(a, b):
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


def cloud_of(scan, mask=None):
    pts = cloud_from_depth(scan.depth_m, scan.intrinsics)
    if mask is not None:
        pts = np.where(mask[..., None], pts, np.nan)
    pts = pts.reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)]


SCENES = [
    ("box", (0.3, 0.2, 0.1), 0.7, 30.0),
    ("cube", (0.2,), 1.0, 60.0),
    ("cylinder", (0.08, 0.2), 1.2, 10.0),
    ("sphere", (0.1,), 1.5, 0.0),
]


@pytest.fixture(scope="module", params=SCENES, ids=[s[0] for s in SCENES])
def synth_case(request):
    kind, size, dist, az = request.param
    scan = render_scene([SynthObject(kind, size)], distance_m=dist, azimuth_deg=az, noise="kinect", seed=3)
    seg = segment_cloud(cloud_of(scan))
    return kind, size, scan, seg


def test_support_plane_found(synth_case):
    kind, size, scan, seg = synth_case
    assert isinstance(seg, Segmentation) and seg.shape is None
    assert seg.support is not None
    assert angle_deg(seg.support.normal, scan.truth["support"]["normal"]) <= 1.0
    assert seg.support.normal @ seg.support.centroid_m < 0  # towards the sensor
    assert len(seg.objects) == 1


def test_every_shape_of_500_points_found_and_accurate(synth_case):
    kind, size, scan, seg = synth_case
    obj = seg.objects[0]
    truth = scan.truth["objects"][0]
    valid = np.isfinite(scan.depth_m)
    for tf in truth["faces"]:
        if np.count_nonzero(valid & (scan.face_ids == tf["id"])) < 500:  # measured points
            continue
        if tf["concept"] == "cylinder_side":
            cyl = [c.cylinder for c in obj.curved if c.cylinder is not None]
            assert cyl, "cylinder side not found"
            c = max(cyl, key=lambda c: c.n_points)
            assert abs(c.radius_m - tf["radius_m"]) / tf["radius_m"] <= 0.03
            assert angle_deg(c.axis, tf["axis"]) <= 2.0
            assert np.isfinite(c.radius_sigma_m) and c.radius_sigma_m < 0.01 * tf["radius_m"]
        elif tf.get("normal") is not None:
            errs = [angle_deg(f.normal, tf["normal"]) for f in obj.faces]
            assert errs and min(errs) <= 1.0, f"face {tf['name']} ({tf['pixels']} px) not found"
    if kind == "sphere":
        sph = [c.sphere for c in obj.curved if c.sphere is not None]
        assert sph and abs(sph[0].radius_m - size[0]) / size[0] <= 0.02
    if kind in ("box", "cube"):
        assert len(obj.faces) == 3 and not obj.curved
        assert len(obj.lines) == 3
        for ln in obj.lines:
            assert abs(ln.angle_deg - 90) < 2 and len(ln.edge_points_m) > 10
        for f in obj.faces:
            assert f.outline is not None and f.complete


def test_maps_label_every_point(synth_case):
    kind, size, scan, seg = synth_case
    labels = seg.maps["point_labels"]
    objs = seg.maps["point_objects"]
    assert labels.shape == objs.shape == (len(cloud_of(scan)),)
    assert len(seg.maps["shape_kinds"]) == labels.max() + 1
    assert np.all(objs[labels < 0] == -1)
    assert (objs == -2).sum() == seg.support.n_points


def test_cut_out_object_has_no_support():
    scan = render_scene([SynthObject("box", (0.3, 0.2, 0.15))], distance_m=0.9, noise="kinect", seed=1)
    pts = cloud_of(scan, scan.object_ids == 0)
    seg = segment_cloud(pts)
    assert seg.support is None
    assert len(seg.objects) == 1 and len(seg.objects[0].faces) == 3
    faces = seg.objects[0].faces
    for i in range(3):
        for j in range(i + 1, 3):
            assert abs(angle_deg(faces[i].normal, faces[j].normal) - 90) < 1.5


def test_two_objects_stay_apart_and_occlusion_marks_incomplete():
    objs = [SynthObject("box", (0.2, 0.15, 0.1), position_m=(-0.12, -0.05)),
            SynthObject("cylinder", (0.05, 0.15), position_m=(0.15, 0.08))]
    scan = render_scene(objs, distance_m=1.0, noise="kinect", seed=2)
    seg = segment_cloud(cloud_of(scan))
    assert seg.support is not None and len(seg.objects) == 2
    kinds = sorted("cylinder" if o.curved else "box" for o in seg.objects)
    assert kinds == ["box", "cylinder"]


def test_occluded_face_is_incomplete():
    # a sphere in front of a box's face; the box's top stays in full view
    objs = [SynthObject("box", (0.3, 0.3, 0.25), position_m=(-0.1, 0.0)),
            SynthObject("sphere", (0.07,), position_m=(0.15, 0.0))]
    scan = render_scene(objs, distance_m=1.0, azimuth_deg=0.0, noise="kinect", seed=4)
    truth_box = scan.truth["objects"][0]
    seg = segment_cloud(cloud_of(scan))
    box = max(seg.objects, key=lambda o: len(o.faces))
    checked = set()
    for tf in truth_box["faces"]:
        if tf["pixels"] < 500 or tf.get("normal") is None:
            continue
        f = min(box.faces, key=lambda f: angle_deg(f.normal, tf["normal"]))
        assert f.complete == (not tf["occluded"])
        checked.add(tf["occluded"])
    assert checked == {True, False}
    sphere = [o for o in seg.objects if o.curved]
    assert sphere and sphere[0].complete


@pytest.mark.parametrize("pts", [np.zeros((0, 3)), np.full((100, 3), np.nan),
                                 np.tile([[0.0, 0.0, 1.0]], (1000, 1)),
                                 np.column_stack([np.linspace(0, 1, 999), np.zeros(999), np.ones(999)])],
                         ids=["empty", "all-nan", "duplicates", "collinear"])
def test_degenerate_clouds_give_empty_segmentations(pts):
    seg = segment_cloud(pts)
    assert seg.support is None and seg.objects == ()


def test_params_accept_dict_and_organized_input():
    scan = render_scene([SynthObject("cube", (0.15,))], distance_m=0.8, noise="kinect", seed=5)
    organized = cloud_from_depth(scan.depth_m, scan.intrinsics)[100:380, 160:480]
    seg = segment_cloud(organized, params={"seed": 3, "min_points": 2000})
    assert seg.maps["point_labels"].shape == (organized.shape[0] * organized.shape[1],)
    counts = np.bincount(seg.maps["point_labels"][seg.maps["point_labels"] >= 0])
    assert counts.min() >= 2000 * 0.9  # shapes below min_points are not reported
    assert seg.support is not None and len(seg.objects) == 1
    with pytest.raises(Exception, match="min_points"):
        segment_cloud(organized, params=RansacParams(min_points=1))


# ----------------------------------------------------------------------------- real clouds
def _dihedrals(faces):
    return [angle_deg(faces[i].normal, faces[j].normal)
            for i in range(len(faces)) for j in range(i + 1, len(faces))]


def test_real_printer_box_three_perpendicular_faces(real_scan):
    scan = real_scan("pyransac3d/caixa.ply")
    seg = segment_cloud(scan.points_m, scan.normals)
    assert seg.support is None  # cut out: no table
    obj = max(seg.objects, key=lambda o: sum(f.plane.n_points for f in o.faces))
    big = sorted(obj.faces, key=lambda f: -f.plane.n_points)[:3]
    assert all(f.plane.n_points > 8000 for f in big)
    assert all(abs(d - 90) < 10 for d in _dihedrals(big))


def test_real_milk_carton_two_perpendicular_sides(real_scan):
    scan = real_scan("pcl/milk.pcd")
    seg = segment_cloud(scan.points_m)
    obj = max(seg.objects, key=lambda o: sum(f.plane.n_points for f in o.faces))
    big = sorted(obj.faces, key=lambda f: -f.plane.n_points)[:2]
    assert all(f.plane.n_points > 3000 for f in big)
    assert abs(_dihedrals(big)[0] - 90) < 5
    # the sides are about 0.19-0.2 m tall (the carton is 0.26 m with its gable)
    for f in big:
        assert f.outline is not None and 0.17 < max(f.outline.side_lengths_m) < 0.23


def test_real_mug_on_table_as_unorganized_cloud(real_scan):
    scan = real_scan("pcl/table_scene_mug_stereo_textured.pcd")
    pts = scan.points_m.reshape(-1, 3)
    seg = segment_cloud(pts[np.all(np.isfinite(pts), axis=1)])
    assert seg.support is not None and seg.support.n_points > 80_000
    cyl = [c.cylinder for o in seg.objects for c in o.curved if c.cylinder is not None]
    assert cyl
    mug = max(cyl, key=lambda c: c.n_points)
    assert 0.03 < mug.radius_m < 0.05 and 0.06 < mug.height_m < 0.14
    assert angle_deg(mug.axis, seg.support.normal) < 10  # standing on the table


# ----------------------------------------------------------------------------- CLI
def test_cli_segment_out_writes_labelled_ply_and_picture(tmp_path, capsys):
    from bayes.cli import main
    from perception.io import save_ply
    rng = np.random.default_rng(0)
    from tests.test_ransac import plane_patch, sphere_cap
    pts = np.concatenate([plane_patch(rng, [0, 0.1, 1.1], [0, -0.7, -0.7], (0.3, 0.3), 6000),
                          sphere_cap(rng, [0.0, 0.0, 0.95], 0.06, 3000)])
    src = tmp_path / "cloud.ply"
    save_ply(src, pts)
    out = tmp_path / "labelled.ply"
    assert main(["segment", str(src), "--out", str(out)]) == 0
    assert out.exists() and out.with_suffix(".png").stat().st_size > 1000
    data = out.read_bytes()
    head = data[:data.index(b"end_header")].decode()
    assert "property int label" in head and f"element vertex {len(pts)}" in head
    types = {"float": "<f4", "double": "<f8", "int": "<i4", "uchar": "u1"}
    props = [ln.split() for ln in head.splitlines() if ln.startswith("property")]
    body = np.frombuffer(data[data.index(b"end_header\n") + 11:],
                         dtype=[(name, types[t]) for _, t, name in props])
    labels = body["label"]
    assert set(np.unique(labels)) <= {-1, 0, 1} and (labels >= 0).mean() > 0.9
    # the sphere's points carry one label, the plane's the other
    assert len(np.unique(labels[6000:][labels[6000:] >= 0])) == 1
    capsys.readouterr()
    assert main(["segment", str(src), "--out", str(tmp_path / "x.pcd")]) == 2
    assert "--out must name a .ply file" in capsys.readouterr().err
    assert main(["segment", str(src), "--out", str(tmp_path / "no" / "x.ply")]) == 2


# ----------------------------------------------------------------------------- issue 6 follow-ups
def test_cloud_faces_report_fio_translations_along_their_sides():
    """Cloud faces get FIO translations like depth faces: straight walks along the outline's
    sides, in the face's plane."""
    scan = render_scene([SynthObject("box", (0.3, 0.2, 0.1))], distance_m=0.7, azimuth_deg=30.0,
                        noise="kinect", seed=3)
    seg = segment_cloud(cloud_of(scan))
    faces = [f for o in seg.objects for f in o.faces if f.outline is not None]
    assert len(faces) >= 3
    for f in faces:
        lines = [t for t in f.translations if t.is_line and t.length_m > 0.02]
        assert len(lines) >= 2, f"face {f.id}: {len(lines)} translations"
        c = f.outline.corners_2d
        sides = (np.roll(c, -1, axis=0) - c) @ f.outline.axes
        for t in lines:
            assert abs(float(t.direction @ f.plane.normal)) < 0.1          # in the plane
            assert min(angle_deg(t.direction, s) for s in sides) < 8        # along a side


def _facet_cloud(rng, r=0.07, n=6000, sigma=0.0015):
    """A wide cylindrical side (axis vertical, 1 m away) with a ripple the size of the noise:
    RANSAC cuts such sides into facets now and then."""
    th = rng.uniform(-1.2, 1.2, n)
    y = rng.uniform(-0.1, 0.1, n)
    rr = r + 0.002 * np.sin(7 * th) + rng.normal(0, sigma, n)
    return np.column_stack([rr * np.sin(th), y, 1.0 - rr * np.cos(th)])


def test_facets_of_one_curved_side_become_one_cylinder():
    from perception.cloud import facets_to_cylinder, shape_adjacency
    from perception.ransac import Shape, estimate_normals
    from perception.shapes import fit_plane
    rng = np.random.default_rng(0)
    pts = _facet_cloud(rng)
    nrm = estimate_normals(pts, 16)
    th = np.arctan2(pts[:, 0], 1.0 - pts[:, 2])
    shapes = []
    for lo, hi in ((-1.2, -0.4), (-0.4, 0.4), (0.4, 1.2)):  # three facets of 46 deg each
        idx = np.flatnonzero((th >= lo) & (th < hi))
        f = fit_plane(pts[idx])
        shapes.append(Shape("plane", f.params, idx, f.rms_m))
    adj = shape_adjacency(shapes, [0, 1, 2], pts, 0.01)
    out = facets_to_cylinder(shapes, [0, 1, 2], pts, nrm, adj, eps_m=0.0045, alpha_deg=25.0,
                             max_radius_m=0.5)
    assert out is not None
    group, cyl = out
    assert sorted(group) == [0, 1, 2] and cyl.kind == "cylinder"
    assert abs(cyl.params[6] - 0.07) < 0.004 and angle_deg(cyl.params[:3], [0, 1, 0]) < 3
    assert cyl.n_points > 0.9 * len(pts)


def test_box_faces_are_never_merged_into_a_cylinder():
    from perception.cloud import facets_to_cylinder, shape_adjacency
    from perception.ransac import Shape, estimate_normals
    from perception.shapes import fit_plane
    rng = np.random.default_rng(1)
    # two faces of a box corner at 90 deg, and a flat face with a 30-deg bevel strip
    u = rng.uniform(0, 0.2, (2, 4000))
    a = np.column_stack([u[0], u[1] - 0.1, np.full(4000, 1.0)])
    b = np.column_stack([np.zeros(4000), u[1] - 0.1, 1.0 + u[0]])
    c30 = np.array([math.cos(math.radians(30)), 0, math.sin(math.radians(30))])
    s = rng.uniform(0, 0.03, 600)
    bevel = np.column_stack([0.2 + s * c30[0], rng.uniform(-0.1, 0.1, 600), 1.0 + s * c30[2]])
    for parts in ((a, b), (a, bevel)):
        pts = np.concatenate(parts) + rng.normal(0, 0.001, (sum(len(x) for x in parts), 3))
        shapes, start = [], 0
        for x in parts:
            idx = np.arange(start, start + len(x))
            start += len(x)
            f = fit_plane(pts[idx])
            shapes.append(Shape("plane", f.params, idx, f.rms_m))
        adj = shape_adjacency(shapes, [0, 1], pts, 0.01)
        assert facets_to_cylinder(shapes, [0, 1], pts, estimate_normals(pts, 16), adj, 0.004, 25.0,
                                  0.5) is None


def test_real_tub_side_is_one_cylinder(real_scan):
    """caixa6.ply: a round container (about 0.24 m tall, 0.13 m wide, open at the top):
    its side is one cylinder, not a fan of planes."""
    scan = real_scan("pyransac3d/caixa6.ply")
    seg = segment_cloud(scan.points_m, scan.normals)
    obj = max(seg.objects, key=lambda o: sum(len(f.points_m) for f in o.faces) +
              sum(len(c.points_m) for c in o.curved))
    cyl = [c.cylinder for c in obj.curved if c.cylinder is not None]
    assert cyl
    side = max(cyl, key=lambda c: c.n_points)
    n_obj = sum(len(f.points_m) for f in obj.faces) + sum(len(c.points_m) for c in obj.curved)
    assert side.n_points > 0.5 * n_obj
    assert 0.05 < side.radius_m < 0.1 and 0.17 < side.height_m < 0.26
    assert angle_deg(side.axis, [0, 1, 0]) < 20  # standing (y is the image's vertical)


def test_detect_shapes_finds_the_mug_in_the_organized_cloud(real_scan):
    """PCL's cylinder-segmentation input: detect_shapes takes the organized (H, W, 3) cloud
    as it is and finds the table plane and the mug's cylinder (r about 40 mm)."""
    scan = real_scan("pcl/table_scene_mug_stereo_textured.pcd")
    assert scan.points_m.ndim == 3
    det = detect_shapes(scan.points_m, params=RansacParams(seed=0))
    assert det.labels.shape == (scan.points_m.shape[0] * scan.points_m.shape[1],)
    planes = [s for s in det.shapes if s.kind == "plane"]
    table = max(planes, key=lambda s: s.n_points)
    cyl = [s for s in det.shapes if s.kind == "cylinder" and 0.03 < s.params[6] < 0.05]
    assert cyl, [(s.kind, s.n_points, s.params[-1]) for s in det.shapes]
    mug = max(cyl, key=lambda s: s.n_points)
    assert mug.n_points > 2000 and 0.06 < mug.height_m < 0.14
    assert angle_deg(mug.params[:3], table.params[:3]) < 10


@pytest.mark.parametrize("seed", [106, 110])
def test_prism_sides_stay_planes(seed):
    """A parallelogram prism's sides meet at 60 / 120 deg; a wide cylinder can hold both
    within eps at 1.5 m, but their normals do not turn across them: they stay planes
    (random_scene seeds 106 and 110 of the accuracy sweep once became cylinders)."""
    from perception.synth import random_scene
    scan = random_scene(seed, n_objects=1, distance_m=(0.7, 1.5))
    assert scan.truth["objects"][0]["kind"] == "prism"
    seg = segment_cloud(cloud_of(scan), params={"seed": seed - 100})
    obj = max(seg.objects, key=lambda o: sum(f.plane.n_points for f in o.faces))
    assert not [c for c in obj.curved if c.cylinder is not None]
    assert sum(f.plane.n_points > 2500 for f in obj.faces) >= 2


def _adjacency_all_points(shapes, idx_list, points, radius_m, k=8, min_pairs=3):
    """Reference for shape_adjacency: the k nearest neighbours of every inlier queried."""
    from scipy.spatial import cKDTree
    m = len(idx_list)
    lab = np.concatenate([np.full(shapes[i].n_points, j) for j, i in enumerate(idx_list)])
    p = points[np.concatenate([shapes[i].indices for i in idx_list])]
    dist, nb = cKDTree(p).query(p, k=min(k, len(p)), distance_upper_bound=radius_m)
    ok = np.isfinite(dist) & (nb < len(p))
    a = np.broadcast_to(lab[:, None], nb.shape)[ok]
    b = lab[np.where(ok, nb, 0)][ok]
    d = a != b
    cnt = np.bincount(np.minimum(a[d], b[d]) * m + np.maximum(a[d], b[d]), minlength=m * m).reshape(m, m)
    adj = (cnt + cnt.T) >= min_pairs
    np.fill_diagonal(adj, False)
    return adj


def test_shape_adjacency_equals_the_all_points_query():
    """shape_adjacency queries only points whose cell block holds two labels; the matrix is
    the one of querying every inlier (labelled strips, random blobs, a flat sheet, a point
    exactly radius_m from another shape's point)."""
    from perception.cloud import shape_adjacency
    from perception.ransac import Shape
    rng = np.random.default_rng(5)
    for t in range(60):
        n, m = int(rng.integers(20, 3000)), int(rng.integers(2, 7))
        pts = rng.uniform(0, rng.uniform(0.05, 1.0), (n, 3))
        if t % 3 == 0:
            pts[:, 2] = 0.0
        lab = rng.integers(0, m, n) if t % 2 else \
            np.minimum((pts[:, 0] / pts[:, 0].max() * m).astype(int), m - 1)
        shapes = [Shape("plane", np.zeros(4), np.flatnonzero(lab == j), 0.0) for j in range(m)]
        shapes = [s for s in shapes if s.n_points] or shapes[:1]
        r = float(rng.uniform(0.005, 0.1))
        idx = list(range(len(shapes)))
        assert np.array_equal(shape_adjacency(shapes, idx, pts, r),
                              _adjacency_all_points(shapes, idx, pts, r))
    line = np.column_stack([np.arange(8) * 0.01, np.zeros(8), np.zeros(8)])
    shapes = [Shape("plane", np.zeros(4), np.arange(4), 0.0), Shape("plane", np.zeros(4), np.arange(4, 8), 0.0)]
    for r in (0.0099, 0.01, 0.0101, 0.03):
        assert np.array_equal(shape_adjacency(shapes, [0, 1], line, r, min_pairs=1),
                              _adjacency_all_points(shapes, [0, 1], line, r, min_pairs=1))


def test_merge_planes_joins_coplanar_adjacent_strips_only():
    """Two halves of one plane merge; a parallel plane 5 cm behind and a perpendicular one
    stay (the adjacency is only computed when some pair passes the geometric tests)."""
    from perception.cloud import merge_planes
    from perception.ransac import Shape
    from perception.shapes import fit_plane
    rng = np.random.default_rng(2)
    a = np.column_stack([rng.uniform(-0.2, 0.0, 3000), rng.uniform(-0.1, 0.1, 3000), np.full(3000, 1.0)])
    b = np.column_stack([rng.uniform(0.0, 0.2, 2000), rng.uniform(-0.1, 0.1, 2000), np.full(2000, 1.0)])
    c = np.column_stack([rng.uniform(-0.2, 0.2, 1000), rng.uniform(-0.1, 0.1, 1000), np.full(1000, 1.05)])
    d = np.column_stack([np.full(1500, 0.3), rng.uniform(-0.1, 0.1, 1500), rng.uniform(1.0, 1.2, 1500)])
    pts = np.concatenate([a, b, c, d]) + rng.normal(0, 0.0005, (7500, 3))
    bounds = np.cumsum([0, 3000, 2000, 1000, 1500])
    shapes = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        f = fit_plane(pts[lo:hi])
        shapes.append(Shape("plane", f.params, np.arange(lo, hi), f.rms_m))
    out = merge_planes(shapes, pts, eps_m=0.003, beta_m=0.01)
    assert sorted(s.n_points for s in out) == [1000, 1500, 5000]
    alone = merge_planes([shapes[0], shapes[2], shapes[3]], pts, eps_m=0.003, beta_m=0.01)
    assert [s.n_points for s in alone] == [3000, 1000, 1500]


REAL_UNORGANIZED = ("pyransac3d/caixa.ply", "pyransac3d/caixa3.ply", "pyransac3d/caixa5.ply",
                    "pyransac3d/caixa6.ply", "pyransac3d/caixa7.ply", "pyransac3d/caixa8.ply",
                    "pcl/milk.pcd", "pcl/milk_color.pcd")


@pytest.mark.parametrize("rel", REAL_UNORGANIZED)
def test_real_segmentation_does_not_depend_on_the_point_order(rel, real_scan):
    # The same cloud with its rows shuffled is the same scan: the segmentation (shapes,
    # faces, curved segments and point maps) must be the same, not another RANSAC draw.
    scan = real_scan(rel)
    pts = np.asarray(scan.points_m, float).reshape(-1, 3)
    perm = np.random.default_rng(11).permutation(len(pts))
    a = segment_cloud(pts, params={"seed": 1})
    b = segment_cloud(pts[perm], params={"seed": 1})
    assert a.maps["shape_kinds"] == b.maps["shape_kinds"]
    for key in ("point_labels", "point_objects"):
        assert np.array_equal(a.maps[key][perm], b.maps[key])
    assert (a.support is None) == (b.support is None)
    if a.support is not None:
        assert np.allclose(a.support.normal, b.support.normal, atol=1e-12)
    assert len(a.objects) == len(b.objects)
    for oa, ob in zip(a.objects, b.objects):
        assert len(oa.faces) == len(ob.faces) and len(oa.curved) == len(ob.curved)
        for fa, fb in zip(oa.faces, ob.faces):
            assert np.array_equal(fa.points_m, fb.points_m)
            assert np.allclose(fa.plane.normal, fb.plane.normal, atol=1e-12)
        for ca, cb in zip(oa.curved, ob.curved):
            assert np.array_equal(ca.points_m, cb.points_m)


def test_real_answer_does_not_depend_on_the_point_order(real_scan):
    # end to end (wreath classify) on the tub scan, whose answer flipped with the row order
    import dataclasses
    from bayes.engine import Engine, result_to_dict
    scan = real_scan("pyransac3d/caixa6.ply")
    perm = np.random.default_rng(1).permutation(len(scan.points_m))
    shuffled = dataclasses.replace(scan, points_m=scan.points_m[perm])
    for seed in (0, 1):
        eng = Engine(params={"perception": {"ransac": {"seed": seed}}})
        a, b = (result_to_dict(eng.classify(s))["objects"] for s in (scan, shuffled))
        assert [o["concept"] for o in a] == [o["concept"] for o in b]
        assert [o["probabilities"] for o in a] == [o["probabilities"] for o in b]
