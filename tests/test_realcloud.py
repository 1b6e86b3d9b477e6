"""Planar strips of a curved side (perception.cloud.strips_to_cylinder): the RealSense tubs
caixa6/7 read as one cylinder side whatever the RANSAC seed, flat faces beside a cylinder stay."""
import math

import numpy as np
import pytest

from perception.cloud import segment_cloud, shape_adjacency, strips_to_cylinder
from perception.ransac import Shape, estimate_normals
from perception.shapes import cylinder_init_from_normals, fit_cylinder, fit_plane, residuals


def _angle_deg(a, b):
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


def _side(rng, th_lo, th_hi, n, r=0.07, sigma=0.0012):
    """Points of a standing cylinder's side (axis y, 1 m away) between two azimuths (rad)."""
    th = rng.uniform(th_lo, th_hi, n)
    rr = r + rng.normal(0, sigma, n)
    return np.column_stack([rr * np.sin(th), rng.uniform(-0.1, 0.1, n), 1.0 - rr * np.cos(th)])


def _shapes(pts, parts, kinds):
    """Shapes fitted to consecutive index ranges of ``pts`` (cylinders from their normals)."""
    out, start = [], 0
    for n, kind in zip(parts, kinds):
        idx = np.arange(start, start + n)
        start += n
        q = pts[idx]
        if kind == "plane":
            f = fit_plane(q)
            out.append(Shape("plane", f.params, idx, f.rms_m))
        else:
            f = fit_cylinder(q, cylinder_init_from_normals(q, estimate_normals(q, 16)))
            out.append(Shape("cylinder", f.params, idx, f.rms_m, f.radius_sigma_m, f.height_m))
    return out


EPS, ALPHA = 0.004, 25.0


def test_strip_along_the_side_joins_the_cylinder():
    # the side from -1.2 to 0.85 rad extracted as a cylinder, its last 0.35 rad (25 mm)
    # as a plane: the strip is the same surface and goes back to the cylinder
    rng = np.random.default_rng(0)
    pts = np.concatenate([_side(rng, -1.2, 0.85, 6000), _side(rng, 0.85, 1.2, 1000)])
    shapes = _shapes(pts, (6000, 1000), ("cylinder", "plane"))
    adj = shape_adjacency(shapes, [0, 1], pts, 0.01)
    assert adj[0, 1]
    out = strips_to_cylinder(shapes, [0, 1], pts, estimate_normals(pts, 16), adj, EPS, ALPHA, 0.5)
    assert out is not None
    old, strips, cyl = out
    assert old == 0 and strips == [1] and cyl.kind == "cylinder"
    assert abs(cyl.params[6] - 0.07) < 0.002 and _angle_deg(cyl.params[:3], [0, 1, 0]) < 2
    assert cyl.n_points > 0.95 * len(pts)
    assert np.all(np.abs(residuals("cylinder", cyl.params, pts[cyl.indices], None)[0]) < EPS)
    # the same side and strip in an object whose largest shape is a plane (a wide spurious
    # cylinder across a box's faces is like that): the cylinder takes nothing
    xy = rng.uniform(-0.15, 0.15, (7000, 2))
    big = np.column_stack([xy[:, 0] + 0.2, xy[:, 1], np.full(7000, 0.93)])
    allp = np.concatenate([pts, big])
    shapes3 = shapes + _shapes(allp[len(pts):], (7000,), ("plane",))
    shapes3[2] = Shape("plane", shapes3[2].params, shapes3[2].indices + len(pts), shapes3[2].rms_m)
    adj3 = shape_adjacency(shapes3, [0, 1, 2], allp, 0.01)
    nrm3 = estimate_normals(allp, 16)
    assert strips_to_cylinder(shapes3, [0, 1, 2], allp, nrm3, adj3, EPS, ALPHA, 0.5) is None
    assert strips_to_cylinder(shapes3, [0, 1], allp, nrm3, adj3[:2, :2], EPS, ALPHA, 0.5) is not None


def test_flat_faces_beside_a_cylinder_stay_planes():
    rng = np.random.default_rng(1)
    r = 0.07
    # (a) flat faces 60 mm wide after the arc from -1.2 to 0.4 rad: along the tangent
    # there (a larger cylinder would hold arc and face within eps) and bent 30 deg off it
    arc = _side(rng, -1.2, 0.4, 6000, r)
    foot = np.array([r * math.sin(0.4), 0.0, 1.0 - r * math.cos(0.4)])
    flats = []
    for bend in (0.0, math.radians(30)):
        t = np.array([math.cos(0.4 + bend), 0.0, math.sin(0.4 + bend)])
        s = rng.uniform(0, 0.06, 1500)
        f = foot + s[:, None] * t + np.column_stack([np.zeros(1500), rng.uniform(-0.1, 0.1, 1500),
                                                     np.zeros(1500)])
        flats.append(f + rng.normal(0, 0.0012, f.shape))
    # (b) a box face (normal along -z) touching the can's front, as wide as the can
    xy = rng.uniform(-0.07, 0.07, (3000, 2))
    face = np.column_stack([xy[:, 0], 0.1 * xy[:, 1] / 0.07, np.full(3000, 1.0 - r)])
    face += rng.normal(0, 0.0012, face.shape)
    # (c) the can's lid: its normal along the axis
    lid_xz = rng.uniform(-1, 1, (4000, 2)) * r
    lid_xz = lid_xz[np.hypot(*lid_xz.T) < r][:1500]
    lid = np.column_stack([lid_xz[:, 0], np.full(len(lid_xz), -0.1), 1.0 + lid_xz[:, 1]])
    lid += rng.normal(0, 0.0012, lid.shape)
    for other in flats + [face, lid]:
        pts = np.concatenate([arc, other])
        shapes = _shapes(pts, (len(arc), len(other)), ("cylinder", "plane"))
        adj = shape_adjacency(shapes, [0, 1], pts, 0.012)
        assert adj[0, 1]
        assert strips_to_cylinder(shapes, [0, 1], pts, estimate_normals(pts, 16), adj, EPS, ALPHA, 0.5) is None


def _tub(seg):
    obj = max(seg.objects, key=lambda o: sum(len(f.points_m) for f in o.faces) +
              sum(len(c.points_m) for c in o.curved))
    n_obj = sum(len(f.points_m) for f in obj.faces) + sum(len(c.points_m) for c in obj.curved)
    return obj, n_obj


TUBS = ["pyransac3d/caixa6.ply", "pyransac3d/caixa7.ply"]


@pytest.mark.parametrize("rel", TUBS)
def test_real_tubs_side_is_one_cylinder_without_strips(rel, real_scan):
    """caixa6/7 (a round container, about 0.22 m tall, 0.13 m wide): over RANSAC seeds the
    side is one cylinder, and no planar face of the tub is a strip of it (along the axis,
    narrower than its sagitta allows, 70 % of its points within 2 eps of the side) --
    those made the tub a box of strips in half the seeds."""
    from perception.ransac import RansacParams, detect_shapes
    scan = real_scan(rel)
    prm = detect_shapes(scan.points_m, scan.normals, params=RansacParams(seed=0)).params
    eps, sin_a = prm.epsilon_m, math.sin(math.radians(prm.alpha_deg))   # the same every seed
    for seed in range(5):
        seg = segment_cloud(scan.points_m, scan.normals, params={"seed": seed})
        obj, n_obj = _tub(seg)
        cyl = [c.cylinder for c in obj.curved if c.cylinder is not None]
        assert cyl, seed
        side = max(cyl, key=lambda c: c.n_points)
        assert side.n_points > 0.5 * n_obj, seed
        assert 0.05 < side.radius_m < 0.1 and _angle_deg(side.axis, [0, 1, 0]) < 20, seed
        cp = np.r_[side.axis, side.point_m, side.radius_m]
        for f in obj.faces:
            n = np.asarray(f.plane.normal)
            along = abs(float(n @ side.axis)) < sin_a
            u = np.cross(side.axis, n)
            width = float(np.ptp(f.points_m @ (u / np.linalg.norm(u))))
            near = np.mean(np.abs(residuals("cylinder", cp, f.points_m, None)[0]) < 2 * eps)
            assert not (along and width ** 2 / (8 * side.radius_m) < eps and near >= 0.7), \
                (seed, len(f.points_m))


def test_real_tubs_read_as_cylinders_over_seeds(real_scan):
    """End to end (wreath classify, the largest object): the tubs read cylinder in at least
    8 of the 10 answers of seeds 0-4 (9 now; 5 before the strips were taken in)."""
    from bayes.engine import Engine, result_to_dict
    scans = [real_scan(rel) for rel in TUBS]
    right = 0
    for seed in range(5):
        eng = Engine(params={"perception": {"ransac": {"seed": seed}}})
        for scan in scans:
            objs = result_to_dict(eng.classify(scan))["objects"]
            o = max(objs, key=lambda o: float(np.prod(o["dimensions_m"])))
            right += o["concept"] == "cylinder"
    assert right >= 8


@pytest.mark.parametrize("theta_deg,box", [(90.0, (0.025, 0.025, 0.12)), (90.0, (0.06, 0.02, 0.12)),
                                           (120.0, (0.025, 0.015, 0.12))])
def test_narrow_box_touching_a_can_stays_a_face(theta_deg, box):
    """A box (one face 15-25 mm deep) touching a can (r 50 mm) with its face beside the can's
    side, synthesized (perception.synth) and segmented as a cloud: the box's narrow face is
    a plane of its own and the can keeps its radius -- the strip rule took the face into
    the can (its refit dragged to r 56-66 mm, 40-70 % of the box's points) before the
    refit had to keep the RMS on the can's own points (STRIP_OWN_RMS_GROWTH)."""
    from scipy.spatial import cKDTree
    from perception.synth import SynthObject, render_scene
    r = 0.05
    th = math.radians(theta_deg)
    m = np.array([math.cos(th), math.sin(th)])
    centre = (r * 1.0087 + 0.0005 + box[1] / 2) * m     # its face on the can's 24-gon
    sc = render_scene([SynthObject("cylinder", (r, 0.15)),
                       SynthObject("box", box, position_m=tuple(centre), yaw_deg=theta_deg - 90.0)],
                      distance_m=0.9, azimuth_deg=0.0, seed=0)
    pts, ids = sc.cloud().reshape(-1, 3), sc.object_ids.reshape(-1)
    ok = np.all(np.isfinite(pts), axis=1)
    pts, ids = pts[ok], ids[ok]
    tree = cKDTree(pts)
    n_box = int(np.sum(ids == 1))
    seg = segment_cloud(pts, None, params={"seed": 0})
    cyls = [c for o in seg.objects for c in o.curved if c.cylinder is not None]
    can = max(cyls, key=lambda c: len(c.points_m))
    assert abs(can.cylinder.radius_m - r) < 0.005
    assert np.sum(ids[tree.query(can.points_m)[1]] == 1) < 0.15 * n_box
    box_faces = [f for o in seg.objects for f in o.faces
                 if np.mean(ids[tree.query(f.points_m)[1]] == 1) > 0.9]
    assert box_faces and max(len(f.points_m) for f in box_faces) > 0.3 * n_box
