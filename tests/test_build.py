"""Builders: perception Face / ObjectSegment records -> wreath-product trees with fit errors."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from perception.errors import ParameterError
from perception.features import (FEP, CurvedSegment, CylinderFit, Face, ObjectSegment, Outline, Plane,
                                 SphereFit, Segmentation, Translation as FioTranslation)
from perception.fep import outline_face
from concepts import library as lib
from concepts import build
from concepts.build import annotate_segment_dict, face_measurements, face_tree, object_tree
from concepts.groups import Identity, Translation
from concepts.wreath import WreathProduct

SPACING = 0.002


def polygon_points(corners2, spacing=SPACING):
    c = np.asarray(corners2, float)
    lo, hi = c.min(0), c.max(0)
    g = np.mgrid[lo[0]:hi[0] + 1e-12:spacing, lo[1]:hi[1] + 1e-12:spacing].reshape(2, -1).T
    inside = np.ones(len(g), bool)
    k = len(c)
    area = 0.5 * np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])
    sgn = 1.0 if area > 0 else -1.0
    for i in range(k):
        a, b = c[i], c[(i + 1) % k]
        e = b - a
        cr = e[0] * (g[:, 1] - a[1]) - e[1] * (g[:, 0] - a[0])
        inside &= sgn * cr >= -1e-12
    return g[inside]


def disk_points(r, spacing=SPACING):
    g = np.mgrid[-r:r + 1e-12:spacing, -r:r + 1e-12:spacing].reshape(2, -1).T
    return g[np.hypot(g[:, 0], g[:, 1]) <= r]


def make_face(fid, pts2, origin, u, v, complete=True, translations=()):
    u = np.asarray(u, float); u /= np.linalg.norm(u)
    v = np.asarray(v, float); v = v - (v @ u) * u; v /= np.linalg.norm(v)
    n = np.cross(u, v)
    origin = np.asarray(origin, float)
    if n @ origin > 0:     # normals towards the camera
        v, n = -v, -n
        pts2 = pts2 * [1, -1]
    p = origin + pts2[:, :1] * u + pts2[:, 1:2] * v
    plane = Plane(n, float(-n @ origin), p.mean(0), len(p), 0.0)
    return Face(fid, plane, p, None, outline_face(p, plane), complete, tuple(translations),
                float(np.median(p[:, 2])))


def _inside(poly, q):
    """Points q (M, 2) inside the convex polygon poly (K, 2), boundary included."""
    k = len(poly)
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    sgn = 1.0 if area > 0 else -1.0
    ok = np.ones(len(q), bool)
    for i in range(k):
        a, e = poly[i], poly[(i + 1) % k] - poly[i]
        ok &= sgn * (e[0] * (q[:, 1] - a[1]) - e[1] * (q[:, 0] - a[0])) >= -1e-9
    return ok


def _prst(poly, axis_deg):
    """Reflection score (overlap of the shape with its mirror image), by sampling."""
    c = poly.mean(axis=0)
    g = polygon_points(poly, spacing=np.ptp(poly, axis=0).max() / 150.0)
    a = math.radians(axis_deg)
    d = np.array([math.cos(a), math.sin(a)])
    r = g - c
    m = c + 2 * np.outer(r @ d, d) - r
    return float(np.mean(_inside(poly, m)))


def known_face(fid, corners2=None, origin=(0.0, 0.0, 1.0), u=(1.0, 0.0, 0.0), v=(0.0, 1.0, 0.0),
               radius=None, side_sigma=1e-3, angle_sigma=0.5, floor=1e-3, complete=True):
    """A Face whose Outline is known exactly (no perception involved): a convex polygon
    (corners in the plane frame) or a disc of ``radius``; uncertainties as given."""
    u = np.asarray(u, float); u /= np.linalg.norm(u)
    v = np.asarray(v, float); v = v - (v @ u) * u; v /= np.linalg.norm(v)
    n = np.cross(u, v)
    origin = np.asarray(origin, float)
    if n @ origin > 0:                       # normals towards the camera: mirror the frame
        v, n = -v, -n
        if corners2 is not None:
            corners2 = np.asarray(corners2, float) * [1, -1]
    theta = np.arange(720) * 0.5
    tr = np.radians(theta)
    if radius is not None:
        c2 = np.zeros((0, 2))
        hull = radius * np.c_[np.cos(tr), np.sin(tr)]
        pts2 = disk_points(radius)
        r = np.full(720, float(radius))
        L = A = np.zeros(0)
        prst = {"diagonals": [], "side_bisectors": [], "threshold": 0.95}
        poly = 0.0
    else:
        c2 = np.asarray(corners2, float)
        c2 = c2 - c2.mean(axis=0)
        if 0.5 * np.sum(c2[:, 0] * np.roll(c2[:, 1], -1) - np.roll(c2[:, 0], -1) * c2[:, 1]) < 0:
            c2 = c2[::-1]
        hull = c2
        pts2 = polygon_points(c2)
        k = len(c2)
        e = np.roll(c2, -1, axis=0) - c2
        L = np.linalg.norm(e, axis=1)
        ang_e = np.degrees(np.arctan2(e[:, 1], e[:, 0]))
        A = 180.0 - np.mod(ang_e - np.roll(ang_e, 1) + 180.0, 360.0) + 180.0
        A = np.mod(A, 360.0)
        A = np.where(A > 180, 360 - A, A)
        # FEP radius: distance from the centroid to the boundary along each direction
        dirs = np.c_[np.cos(tr), np.sin(tr)]
        r = np.full(720, np.inf)
        for i in range(k):
            p0, d = c2[i], e[i]
            m = np.stack([dirs, -np.tile(d, (720, 1))], axis=2)        # t dir - s d = p0
            det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
            ok = np.abs(det) > 1e-12
            t = np.where(ok, (p0[0] * m[:, 1, 1] - p0[1] * m[:, 0, 1]) / np.where(ok, det, 1), np.inf)
            sp = np.where(ok, (m[:, 0, 0] * p0[1] - m[:, 1, 0] * p0[0]) / np.where(ok, det, 1), -1)
            hit = ok & (t > 0) & (sp >= -1e-9) & (sp <= 1 + 1e-9)
            r = np.where(hit, np.minimum(r, t), r)
        prst = {}
        if k % 2 == 0:
            h = k // 2
            diag = [np.degrees(np.arctan2(*(c2[i + h] - c2[i])[::-1])) for i in range(h)]
            bis = [np.degrees(np.arctan2(*((c2[i] + c2[(i + 1) % k]) / 2)[::-1])) for i in range(h)]
            prst = {"diagonals": [_prst(c2, x) for x in diag],
                    "side_bisectors": [_prst(c2, x) for x in bis]}
        prst["threshold"] = 0.95
        poly = 1.0
    fep = FEP(theta, r, np.zeros(0), np.zeros(0), radius_rel_std=float(r.std() / r.mean()),
              polygonality=poly)
    k = len(c2)
    outline = Outline(origin_m=origin, axes=np.stack([u, v]), hull_2d=hull, corners_2d=c2,
                      side_lengths_m=L, angles_deg=A, side_residuals_m=np.full(k, 1e-4),
                      side_counts=np.full(k, 100), side_sigma_m=np.full(k, side_sigma),
                      angle_sigma_deg=np.full(k, angle_sigma), fep=fep,
                      reflection_axes_deg=np.zeros(0), prst_scores=prst, residual_floor_m=floor)
    pts = origin + pts2[:, :1] * u + pts2[:, 1:2] * v
    plane = Plane(n, float(-n @ origin), pts.mean(0), len(pts), 0.0)
    return Face(fid, plane, pts, None, outline, complete, (), float(origin[2]))


def parallelogram2(a, b, alpha_deg):
    al = math.radians(alpha_deg)
    ea, eb = np.array([a, 0.0]), b * np.array([math.cos(al), math.sin(al)])
    p0 = -(ea + eb) / 2
    return np.array([p0, p0 + ea, p0 + ea + eb, p0 + eb])


def view_rotation():
    """R with R @ (1,1,1)/sqrt3 = (0,0,-1): the +x, +y, +z faces face the camera."""
    a = np.ones(3) / math.sqrt(3)
    b = np.array([0.0, 0.0, -1.0])
    v = np.cross(a, b); s = np.linalg.norm(v); c = a @ b
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k * ((1 - c) / s ** 2)


def box_object(w, d, h, center=(0.0, 0.0, 1.0), oid=0):
    R = view_rotation()
    c = np.asarray(center, float)
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    faces = [known_face(0, parallelogram2(d, h, 90), c + w / 2 * x, y, z),
             known_face(1, parallelogram2(w, h, 90), c + d / 2 * y, x, z),
             known_face(2, parallelogram2(w, d, 90), c + h / 2 * z, x, y)]
    return ObjectSegment(oid, tuple(faces), (), (), c)


def prism_object(a, b, alpha, h, center=(0.0, 0.0, 1.0), oid=0):
    """Right prism, base parallelogram in the local x-y plane; top base + 2 sides visible."""
    R = view_rotation()
    c = np.asarray(center, float)
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    base2 = parallelogram2(a, b, alpha)
    top = known_face(0, base2, c + h / 2 * z, x, y)
    P = c + base2[:, :1] * x + base2[:, 1:2] * y
    faces = [top]
    for i, (p, q) in enumerate([(P[1], P[2]), (P[2], P[3])]):   # sides facing +x / +y
        e = q - p
        L = np.linalg.norm(e)
        faces.append(known_face(i + 1, parallelogram2(L, h, 90), (p + q) / 2, e, z))
    return ObjectSegment(oid, tuple(faces), (), (), c)


def cylinder_object(r, h, center=(0.0, 0.0, 1.0), oid=0, rms=0.0005):
    R = view_rotation()
    axis = R[:, 2]
    c = np.asarray(center, float)
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    t = np.arange(-h / 2, h / 2 + 1e-12, SPACING)
    u = np.cross(axis, [1.0, 0, 0]); u /= np.linalg.norm(u); v = np.cross(axis, u)
    TT, TH = np.meshgrid(t, th)
    pts = c + TT.reshape(-1, 1) * axis + r * (np.cos(TH).reshape(-1, 1) * u + np.sin(TH).reshape(-1, 1) * v)
    nrm = pts - c - ((pts - c) @ axis)[:, None] * axis
    vis = np.einsum("ij,ij->i", nrm, pts) < 0
    pts = pts[vis]
    fit = CylinderFit(c.copy(), axis.copy(), r, h, len(pts), rms, 1e-4)
    seg = CurvedSegment(1, pts, None, None, cylinder=fit)
    cap = known_face(0, None, c + h / 2 * axis, u, v, radius=r)
    return ObjectSegment(oid, (cap,), (seg,), (), c)


def sphere_object(r, center=(0.0, 0.0, 1.0), oid=0, rms=0.0005):
    c = np.asarray(center, float)
    g = np.random.default_rng(0).normal(size=(3000, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    pts = c + r * g
    pts = pts[np.einsum("ij,ij->i", pts - c, pts) < 0]
    fit = SphereFit(c.copy(), r, len(pts), rms, 1e-4)
    return ObjectSegment(oid, (), (CurvedSegment(0, pts, None, None, sphere=fit),), (), c)


# ----------------------------------------------------------------------------- faces
ORIGIN = (0.02, -0.03, 0.9)
U, V = (1.0, 0.2, 0.3), (0.0, 1.0, -0.4)
SQ = "{e} ≀ ℝ ≀ Z4"
RECT = "({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ (Z2 × Z2)"
RHOMBUS = "{e} ≀ ℝ ≀ (Z2 × Z2)"
RHOMBOID = "({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ Z2"
QUAD = "({e} ≀ ℝ_1 ⊕ {e} ≀ ℝ_2 ⊕ {e} ≀ ℝ_3 ⊕ {e} ≀ ℝ_4) ≀ {e}"
CIRCLE = "{e} ≀ SO(2)"

FACES = {
    "square": (lambda: polygon_points(parallelogram2(0.1, 0.1, 90)), SQ),
    "rectangle": (lambda: polygon_points(parallelogram2(0.15, 0.08, 90)), RECT),
    "rhombus": (lambda: polygon_points(parallelogram2(0.1, 0.1, 65)), RHOMBUS),
    "rhomboid": (lambda: polygon_points(parallelogram2(0.14, 0.08, 60)), RHOMBOID),
    "quadrilateral": (lambda: polygon_points([[0, 0], [0.12, 0.01], [0.1, 0.09], [-0.01, 0.06]]), QUAD),
    "circle": (lambda: disk_points(0.05), CIRCLE),
}
_CACHE: dict = {}


def face_of(kind):
    if kind not in _CACHE:
        _CACHE[kind] = make_face(0, FACES[kind][0](), ORIGIN, U, V)
    return _CACHE[kind]


@pytest.mark.parametrize("kind", list(FACES))
def test_face_tree_notation_reflects_the_symmetry_found(kind):
    t = face_tree(face_of(kind))
    assert t.notation() == FACES[kind][1]
    assert t.attrs["structure"] == kind and t.level == "face" and t.attrs["face_id"] == 0
    # the template of the same concept has the same group structure
    assert t.notation() == lib.template(kind).notation


@pytest.mark.parametrize("kind", list(FACES))
def test_face_measurements_are_property_records(kind):
    t = face_tree(face_of(kind))
    ms = t.all_measurements()
    for k, m in ms.items():
        assert lib.PROPERTIES[k].level == "face" and m.unit == lib.PROPERTIES[k].unit
        assert m.value >= 0 and m.sigma > 0 and m.n >= 1
    if kind == "circle":
        assert set(ms) == {"four_corners", "radius_constant", "flat"}
        assert ms["radius_constant"].value < 3 * ms["radius_constant"].sigma
    else:
        # sides_equal_adjacent and adjacent_right are measured against the adjacent
        # faces (object_tree), not here
        # ... and side_families_* only on outlines of five or more corners
        assert set(ms) == set(lib.FACE_PROPERTIES) - {"sides_equal_adjacent", "adjacent_right",
                                                      "side_families_right", "side_families_equal"}
        # sides_straight sits on the ℝ node, the rest on the face root
        side = next(n for n in t.walk() if isinstance(n.control, Translation))
        assert "sides_straight" in side.measurements and "sides_straight" not in t.measurements
        assert ms["radius_constant"].value > 2 * ms["radius_constant"].sigma
        assert ms["four_corners"].value < ms["four_corners"].sigma


def test_measurement_values_follow_the_geometry():
    sq = face_tree(face_of("square")).all_measurements()
    rect = face_tree(face_of("rectangle")).all_measurements()
    rh = face_tree(face_of("rhombus")).all_measurements()
    assert sq["sides_equal"].value < 1e-3 and sq["angles_right"].value < 0.5
    assert rect["sides_equal"].value == pytest.approx(0.07, abs=2e-3)
    assert rect["opposite_sides_equal"].value < 1e-3 and rect["diagonal_axes"].value > 0.2
    assert rh["angles_right"].value == pytest.approx(25.0, abs=0.5)
    assert rh["diagonal_axes"].value < 3 * rh["diagonal_axes"].sigma
    assert rh["side_axes"].value > 0.2
    # sigmas follow the noise model: 2 m away the same square is less certain
    far = make_face(0, FACES["square"][0](), (0.02, -0.03, 2.0), U, V)
    assert face_measurements(far.outline)["sides_equal"].sigma > sq["sides_equal"].sigma


@pytest.mark.parametrize("kind", list(FACES))
def test_built_face_tree_generates_the_face_outline(kind):
    f = face_of(kind)
    t = face_tree(f)
    p = t.generate(n=40)
    # on the face plane, and on the face's hull boundary within 1.5 mm
    assert np.max(np.abs(f.plane.distance(p))) < 1e-9
    hull3 = f.outline.origin_m + f.outline.hull_2d @ f.outline.axes
    res = t.residuals(hull3, n=40)
    assert res["0"].rms_m < 1.5e-3
    own = t.residuals(p, n=40)
    assert max(l.max_m for l in own.values()) < 1e-12


def test_fio_paths_become_e_elements():
    f0 = face_of("square")
    c = f0.outline.corners_m
    path = np.linspace(c[0], c[1], 12)
    d = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
    tr = FioTranslation(path, d, c[0], float(np.linalg.norm(c[1] - c[0])), 1e-4, True)
    f = Face(0, f0.plane, f0.points_m, None, f0.outline, True, (tr,), f0.distance_m)
    t = face_tree(f)
    leaf = next(n for n in t.walk() if isinstance(n.control, Translation)).fibers[0]
    assert isinstance(leaf, Identity) and len(leaf.path) == 12
    assert np.allclose(leaf.path[3].position, path[3]) and leaf.path[0].parents == ("ℝ",)
    t2 = WreathProduct.from_json(t.to_json())
    assert t2 == t and len(t2.walk().__next__().fibers[0].fibers[0].path) == 12


def test_face_without_outline_is_refused():
    f0 = face_of("square")
    with pytest.raises(ParameterError, match="no outline"):
        face_tree(Face(3, f0.plane, f0.points_m, None, None, True))
    with pytest.raises(ParameterError):
        face_tree("square")


# ----------------------------------------------------------------------------- objects
CUBE = "{e} ≀ ℝ ≀ Z4 ≀ O"
BOX = "({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ (Z2 × Z2) ≀ D2"


def test_cube_object_tree():
    ob = box_object(0.1, 0.1, 0.1)
    t = object_tree(ob)
    assert t.notation() == CUBE == lib.template("cube").notation
    assert t.attrs["structure"] == "cube" and t.attrs["face_ids"] == [0, 1, 2]
    assert [f.level for f in t.fibers] == ["face"] * 3 and len(t.faces()) == 3
    m = t.measurements
    assert set(m) == {"faces_congruent", "dihedral_right", "planar", "curved"}
    assert m["faces_congruent"].value < 1e-3 and m["dihedral_right"].value < 0.5
    assert m["planar"].value == 0.0 and m["curved"].value == 1.0
    # the cube's rotation group regenerates all 12 edges of the true cube
    segs = [(a, b) for kind, a, b in (p for p in t.primitives(8) if p[0] == "segment")]
    mids = np.array([(a + b) / 2 for a, b in segs])
    clusters = []
    for m_ in mids:                       # measured copies coincide within millimetres
        if not any(np.linalg.norm(m_ - c) < 3e-3 for c in clusters):
            clusters.append(m_)
    assert len(clusters) == 12
    R = view_rotation()
    true = lib.cube_tree(0.1, (0.0, 0.0, 1.0), R.T)
    res = true.residuals(t.generate(20), n=20)
    assert res["0"].max_m < 2e-3


def test_box_object_tree():
    t = object_tree(box_object(0.2, 0.12, 0.08))
    assert t.notation() == BOX == lib.template("box").notation
    m = t.measurements
    assert m["faces_congruent"].value > 10 * m["faces_congruent"].sigma
    assert m["dihedral_right"].value < 3 * m["dihedral_right"].sigma


@pytest.mark.parametrize("a,b,alpha,base", [(0.14, 0.07, 60.0, RHOMBOID), (0.1, 0.1, 65.0, RHOMBUS)])
def test_prism_object_tree(a, b, alpha, base):
    t = object_tree(prism_object(a, b, alpha, 0.13))
    assert t.attrs["structure"] == "prism" and t.control.symbol == "Z2 × Z2"
    assert t.fibers[0].notation() == base
    assert t.notation().endswith(") ≀ (Z2 × Z2)")
    assert t.measurements["dihedral_right"].value == pytest.approx(abs(alpha - 90.0), abs=1.0)


def test_cylinder_object_tree_sweeps_its_cap():
    ob = cylinder_object(0.05, 0.12)
    t = object_tree(ob)
    assert t.notation() == "{e} ≀ SO(2) ≀ ℝ" == lib.template("cylinder").notation
    assert t.attrs["structure"] == "cylinder" and t.attrs["face_ids"] == [0]
    cap = t.fibers[0]
    assert cap.level == "face" and cap.attrs["structure"] == "circle"
    m = t.measurements
    assert m["cylinder_fit"].value < 3 * m["cylinder_fit"].sigma and m["cylinder_fit"].unit == "m"
    assert m["planar"].value > 0.5
    # the generated cylinder has the fitted radius about the fitted axis
    fit = ob.curved[0].cylinder
    p = t.generate(24)
    d = p - fit.point_m
    radial = np.linalg.norm(d - np.outer(d @ fit.axis, fit.axis), axis=1)
    assert np.allclose(radial, 0.05, atol=2e-3)
    assert np.ptp(d @ fit.axis) == pytest.approx(0.12, abs=3e-3)
    # the observed side points lie on the tree's tube (exact distances)
    res = t.residuals(ob.curved[0].points_m, n=24)
    assert res["0"].rms_m < 1e-3


def test_cylinder_with_other_faces_keeps_every_face_a_direct_fiber():
    cyl = cylinder_object(0.05, 0.12)
    extra = known_face(5, parallelogram2(0.03, 0.02, 90), (0.1, 0.0, 1.0), (1, 0, 0), (0, 1, 0))
    ob = ObjectSegment(0, cyl.faces + (extra,), cyl.curved, (), cyl.centroid_m)
    t = object_tree(ob)
    assert t.attrs["structure"] == "cylinder" and t.control.symbol == "{e}"
    assert [f.attrs.get("face_id") for f in t.fibers if f.level == "face"] == [0, 5]
    assert t.fibers[0].notation() == "{e} ≀ SO(2) ≀ ℝ"
    assert t.attrs["face_ids"] == [0, 5]


def test_cylinder_without_cap_and_sphere():
    ob = cylinder_object(0.04, 0.1)
    bare = ObjectSegment(0, (), ob.curved, (), ob.centroid_m)
    t = object_tree(bare)
    assert t.notation() == "{e} ≀ SO(2) ≀ ℝ" and t.faces() == ()
    s = object_tree(sphere_object(0.08))
    assert s.notation() == "{e} ≀ SO(3)" and s.attrs["radius_m"] == 0.08
    p = s.generate(50)
    assert np.allclose(np.linalg.norm(p - [0, 0, 1.0], axis=1), 0.08)
    assert s.measurements["sphere_fit"].value < s.measurements["sphere_fit"].sigma


def test_a_curved_sliver_does_not_turn_a_box_into_a_cylinder():
    box = box_object(0.2, 0.12, 0.08)
    cyl = cylinder_object(0.01, 0.02, center=(0.05, 0.05, 0.95))
    ob = ObjectSegment(0, box.faces, cyl.curved, (), box.centroid_m)
    t = object_tree(ob)
    assert t.notation() == BOX
    assert "cylinder_fit" in t.measurements and 0 < t.measurements["planar"].value < 0.25


from hypothesis import given, settings, strategies as st


def test_known_outlines_measure_exactly():
    f = known_face(0, parallelogram2(0.15, 0.08, 60.0))
    assert np.allclose(f.outline.side_lengths_m, [0.15, 0.08, 0.15, 0.08])
    assert np.allclose(np.sort(f.outline.angles_deg), [60, 60, 120, 120])
    ms = face_tree(f).all_measurements()
    assert ms["sides_equal"].value == pytest.approx(0.07)
    assert ms["opposite_sides_equal"].value == pytest.approx(0.0, abs=1e-12)
    assert ms["angles_right"].value == pytest.approx(30.0)
    assert ms["opposite_sides_parallel"].value == pytest.approx(0.0, abs=1e-9)
    # sigma of max - min of 4 sides with sigma s each: the RMS of the range, ~2.24 s
    assert ms["sides_equal"].sigma == pytest.approx(2.24e-3, rel=0.08)
    # max |angle - 90| of 4 angles with sigma 0.5 deg: RMS ~ 1.3 * 0.5... (the max of 4 |N|)
    assert 0.5 < ms["angles_right"].sigma < 1.0
    assert face_tree(known_face(0, radius=0.05)).notation() == CIRCLE


def test_polygons_other_than_quadrilaterals():
    tri = known_face(0, [[0, 0], [0.1, 0], [0.05, 0.08]])
    t = face_tree(tri)
    assert t.attrs["structure"] == "polygon" and len(t.fibers) == 3
    assert t.notation() == "({e} ≀ ℝ_1 ⊕ {e} ≀ ℝ_2 ⊕ {e} ≀ ℝ_3) ≀ {e}"
    ms = t.all_measurements()
    assert "opposite_sides_equal" not in ms and ms["four_corners"].value == pytest.approx(1.0)
    hexagon = known_face(0, [[0.05 * math.cos(a), 0.05 * math.sin(a)] for a in np.arange(6) * math.pi / 3])
    t = face_tree(hexagon)
    assert t.attrs["data_group"] == "D6" and t.all_measurements()["four_corners"].value == 2.0
    # a regular hexagon's adjacent angles sum to 240, as a regular polygon's should
    assert t.all_measurements()["opposite_sides_parallel"].value == pytest.approx(0.0, abs=1e-9)
    assert t.residuals(hexagon.outline.corners_m)["0"].max_m < 1e-12


def test_incomplete_faces_are_kept_but_not_used_for_congruence():
    R = view_rotation()
    c = np.array([0.0, 0.0, 1.0])
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    faces = (known_face(0, parallelogram2(0.1, 0.1, 90), c + 0.05 * x, y, z),
             known_face(1, parallelogram2(0.1, 0.1, 90), c + 0.05 * y, x, z),
             known_face(2, parallelogram2(0.1, 0.06, 90), c + 0.05 * z, x, y, complete=False))
    t = object_tree(ObjectSegment(0, faces, (), (), c))
    assert t.measurements["faces_congruent"].n == 2
    assert t.measurements["faces_congruent"].value < 1e-9
    assert [f.attrs["complete"] for f in t.faces()] == [True, True, False]


@settings(max_examples=25, deadline=None)
@given(st.floats(0.05, 0.3), st.sampled_from([1.0, 1.5, 2.5]),
       st.sampled_from([90.0, 45.0, 60.0, 75.0, 105.0, 130.0]), st.floats(-60, 60),
       st.sampled_from([(5e-4, 0.3), (2e-3, 1.0)]))
def test_built_structure_follows_known_parallelograms(a, ratio, alpha, tilt_deg, sig):
    b = a / ratio
    th = math.radians(tilt_deg)
    u = (math.cos(th), 0.0, math.sin(th))
    f = known_face(0, parallelogram2(a, b, alpha), (0.0, 0.0, 1.0), u, (0.0, 1.0, 0.0),
                   side_sigma=sig[0], angle_sigma=sig[1])
    t = face_tree(f)
    eq, right = ratio == 1.0, alpha == 90.0
    expect = ("square" if eq and right else "rectangle" if right else "rhombus" if eq
              else "rhomboid")
    assert t.attrs["structure"] == expect
    assert t.notation() == lib.template(expect).notation
    # the group the corners' own symmetries generate agrees (shapes well above the tolerance)
    if b >= 0.05:
        assert t.attrs["data_group"] == {"square": "D4", "rectangle": "D2", "rhombus": "D2",
                                         "rhomboid": "Z2"}[expect]
    ms = t.all_measurements()
    assert ms["angles_right"].value == pytest.approx(abs(alpha - 90.0), abs=1e-9)
    assert ms["sides_equal"].value == pytest.approx(a - b, abs=1e-12)
    # the built tree draws the known outline
    res = t.residuals(f.outline.corners_m, n=10)
    assert res["0"].max_m < 1e-9


def test_single_face_object_and_errors():
    f = face_of("square")
    t = object_tree(ObjectSegment(5, (f,), (), (), f.plane.centroid_m))
    assert t.notation() == SQ + " ≀ {e}" and t.attrs["structure"] == "faces"
    assert "dihedral_right" not in t.measurements
    with pytest.raises(ParameterError, match="no face"):
        object_tree(ObjectSegment(1, (), (), (), np.zeros(3)))
    with pytest.raises(ParameterError):
        object_tree(f)


def test_object_tree_json_round_trip_and_networkx():
    t = object_tree(box_object(0.2, 0.12, 0.08))
    t2 = WreathProduct.from_json(t.to_json())
    assert t2 == t and t2.notation() == t.notation()
    g = t.to_networkx()
    assert g.nodes["0"]["group"] == "D2" and "dihedral_right" in g.nodes["0"]["measurements"]


def test_trees_compile_in_the_bayes_layer():
    from bayes.compile import evidence_from_tree
    ev = evidence_from_tree(object_tree(box_object(0.1, 0.1, 0.1)))
    assert len(ev.faces) == 3


def test_annotate_segment_dict():
    cube = box_object(0.1, 0.1, 0.1, oid=0)
    cyl = cylinder_object(0.05, 0.12, center=(0.3, 0.0, 1.2), oid=1)
    seg = Segmentation(None, (cube, cyl))
    doc = {"scan": "x", "support": None,
           "objects": [{"id": 0, "faces": [{"id": 0}, {"id": 1}, {"id": 2}]},
                       {"id": 1, "faces": [{"id": 0}]}, {"id": 7, "faces": []}]}
    out = annotate_segment_dict({"scans": [doc]}, seg)
    objs = out["scans"][0]["objects"]
    assert objs[0]["wreath"] == CUBE and [f["wreath"] for f in objs[0]["faces"]] == [SQ] * 3
    assert objs[1]["wreath"] == "{e} ≀ SO(2) ≀ ℝ" and objs[1]["faces"][0]["wreath"] == CIRCLE
    assert "wreath" not in objs[2]
    json.dumps(out, allow_nan=False)


# ----------------------------------------------------------------------------- synthesized scans
SYNTH_CASES = [
    ("cube", ("cube", (0.2,), None), CUBE),
    ("box", ("box", (0.3, 0.2, 0.1), None), BOX),
    ("prism", ("prism", (0.2, 0.12, 0.1), 60.0), "prism"),
    ("prism-rhombus", ("prism", (0.15, 0.15, 0.1), 65.0), "prism"),
    ("cylinder", ("cylinder", (0.06, 0.15), None), "{e} ≀ SO(2) ≀ ℝ"),
    ("sphere", ("sphere", (0.1,), None), "{e} ≀ SO(3)"),
]


def _truth_object(scan):
    """The object of a noiseless synthesized scan as perception records built from the
    synthesizer's own face labels, so that the builders are tested on exact faces
    (perception's segmentation accuracy is measured in its own tests and benches)."""
    from perception.fep import outline_face
    from perception.features import CurvedSegment, Face, ObjectSegment
    from perception.planes import fit_plane
    from perception.ransac import fit_curved
    cloud = scan.cloud().reshape(-1, 3)
    fids = scan.face_ids.reshape(-1)
    valid = np.isfinite(cloud).all(axis=1)
    faces, curved = [], []
    for tf in scan.truth["objects"][0]["faces"]:
        pix = np.flatnonzero((fids == tf["id"]) & valid)
        if len(pix) < 400:
            continue
        pts = cloud[pix]
        if tf.get("normal") is None:     # a cylinder side or a sphere
            seg = CurvedSegment(len(curved), pts, None, pix)
            curved.append(fit_curved(seg))
            continue
        plane = fit_plane(pts)
        if abs(float(plane.normal @ (plane.centroid_m / np.linalg.norm(plane.centroid_m)))) < 0.35:
            continue                     # seen more obliquely than ~70 deg: outline is stretched
        outline = outline_face(pts, plane, intrinsics=scan.intrinsics)
        faces.append(Face(len(faces), plane, pts, pix, outline, True,
                          distance_m=float(np.median(pts[:, 2]))))
    pts = cloud[valid & (scan.object_ids.reshape(-1) == 0)]
    return ObjectSegment(0, tuple(faces), tuple(curved), (), pts.mean(axis=0))


@pytest.mark.parametrize("name,spec,expected", SYNTH_CASES, ids=[c[0] for c in SYNTH_CASES])
def test_noiseless_synthesized_scans_give_the_expected_notation(name, spec, expected):
    from perception import synth
    kind, size, angle = spec
    scan = synth.render_scene([synth.SynthObject(kind, size, angle_deg=angle)], noise="none", seed=0)
    obj = _truth_object(scan)
    assert obj.faces or obj.curved
    t = object_tree(obj)
    if expected == "prism":
        base = RHOMBUS if size[0] == size[1] else RHOMBOID
        assert t.attrs["structure"] == "prism" and t.notation().endswith(") ≀ (Z2 × Z2)")
        assert base in [f.notation() for f in t.faces()]
        # the dihedral error is that of the visible four-cornered faces: |alpha - 90| when both
        # side faces are seen, 0 when only the base and one side are
        quads = [f.normal for f in obj.faces if len(f.outline.corners_2d) == 4]
        dev = max((abs(np.degrees(np.arccos(np.clip(a @ b, -1, 1))) - 90)
                   for i, a in enumerate(quads) for b in quads[i + 1:]), default=0.0)
        assert t.measurements["dihedral_right"].value == pytest.approx(dev, abs=1.0)
    else:
        assert t.notation() == expected == lib.template(name).notation
    # the faces the synthesizer calls squares / rectangles / circles get those structures
    truth = {f["concept"] for f in scan.truth["objects"][0]["faces"]}
    for f in t.faces():
        s = f.attrs["structure"]
        assert s in truth or (s == "square" and "rectangle" in truth and kind == "prism"), (s, truth)
    # residuals of the built tree against its own generated points are zero
    p = t.generate(n=8)   # (fitted parameters come from float32 points: 10 nm is exact)
    assert max(l.max_m for l in t.residuals(p, n=8).values() if l.n_copies) < 1e-8


def test_annotate_a_real_segmentation_document():
    from perception import pipeline, report, synth
    scan = synth.render_scene([synth.SynthObject("box", (0.3, 0.2, 0.1), position_m=(-0.25, 0.0)),
                               synth.SynthObject("cube", (0.15,), position_m=(0.25, 0.0))],
                              noise="none", seed=0)
    seg = pipeline.segment_scan(scan.scan())
    doc = report.segmentation_to_dict(seg, "x.png")
    annotate_segment_dict(doc, seg)
    assert len(doc["objects"]) == len(seg.objects) >= 1
    for od, obj in zip(doc["objects"], seg.objects):
        try:
            want = object_tree(obj).notation()
        except ParameterError:          # nothing to build a tree from
            want = None
        assert od["id"] == obj.id and od["wreath"] == want
        for fd, f in zip(od["faces"], obj.faces):
            assert fd["wreath"] == (face_tree(f).notation() if f.outline is not None else None)
    assert CUBE in [o["wreath"] for o in doc["objects"]]
    json.dumps(doc, allow_nan=False)


def test_a_cut_off_acute_corner_is_repaired_into_the_quadrilateral():
    from dataclasses import replace
    from concepts.build import _repair_cut_corner
    al = math.radians(50.0)
    rh = np.array([[0.0, 0.0], [0.2, 0.0], [0.2 + 0.2 * math.cos(al), 0.2 * math.sin(al)],
                   [0.2 * math.cos(al), 0.2 * math.sin(al)]])
    rh -= rh.mean(axis=0)
    face = make_face(0, polygon_points(rh), (0.0, 0.0, 1.0), (1, 0, 0), (0, 1, 0))
    o = face.outline
    for i in range(4):   # cut each corner in turn: the acute ones are 0 and 2
        c = np.asarray(o.corners_2d, float)
        a, p, b = c[i - 1], c[i], c[(i + 1) % 4]
        cut = [p + 0.01 * (a - p) / np.linalg.norm(a - p), p + 0.01 * (b - p) / np.linalg.norm(b - p)]
        five = np.array([q for j in range(4) for q in ([c[j]] if j != i else cut)])
        L = np.linalg.norm(np.roll(five, -1, axis=0) - five, axis=1)
        five_o = replace(o, corners_2d=five, side_lengths_m=L, angles_deg=np.full(5, 108.0),
                         side_sigma_m=np.full(5, 1e-3), angle_sigma_deg=np.full(5, 0.5),
                         side_residuals_m=np.full(5, 1e-4), side_counts=np.full(5, 50))
        r, frac = _repair_cut_corner(five_o)
        assert 0 < frac < 0.25
        assert len(r.corners_2d) == 4 and np.allclose(np.sort(r.side_lengths_m), np.sort(o.side_lengths_m), atol=1e-9)
        assert np.allclose(np.sort(r.angles_deg), np.sort(o.angles_deg), atol=1e-6)
        assert np.all(np.asarray(r.angle_sigma_deg) == 0.5)
    # a pentagon without a short side is left alone
    reg = np.array([[math.cos(t), math.sin(t)] for t in np.linspace(0, 2 * math.pi, 6)[:-1]]) * 0.1
    L = np.linalg.norm(np.roll(reg, -1, axis=0) - reg, axis=1)
    same, frac = _repair_cut_corner(replace(o, corners_2d=reg, side_lengths_m=L,
                                            angles_deg=np.full(5, 108.0)))
    assert frac == 0.0 and len(same.corners_2d) == 5


# ----------------------------------------------------------------------------- robust evidence
def test_a_corner_cut_by_a_long_side_is_repaired_and_its_symmetry_rescored():
    """A 50 deg rhombus whose acute corner the outline cut with a side of 0.3 of its
    sides (too long for a 'short side' rule): the least-area repair restores the
    rhombus, and its PRST scores are those of the rhombus's own diagonals."""
    from dataclasses import replace
    from concepts.build import _repair_cut_corner
    al = math.radians(50.0)
    rh = np.array([[0.0, 0.0], [0.2, 0.0], [0.2 + 0.2 * math.cos(al), 0.2 * math.sin(al)],
                   [0.2 * math.cos(al), 0.2 * math.sin(al)]])
    rh -= rh.mean(axis=0)
    o = make_face(0, polygon_points(rh), (0.0, 0.0, 1.0), (1, 0, 0), (0, 1, 0)).outline
    c = np.asarray(o.corners_2d, float)
    i = int(np.argmin(o.angles_deg))                   # an acute corner
    a, p, b = c[i - 1], c[i], c[(i + 1) % 4]
    cut = [p + 0.06 * (a - p) / np.linalg.norm(a - p), p + 0.06 * (b - p) / np.linalg.norm(b - p)]
    five = np.array([q for j in range(4) for q in ([c[j]] if j != i else cut)])
    L = np.linalg.norm(np.roll(five, -1, axis=0) - five, axis=1)
    bad_prst = dict(o.prst_scores, diagonals=[0.3] * 5, side_bisectors=[0.3] * 5)
    five_o = replace(o, corners_2d=five, side_lengths_m=L, angles_deg=np.full(5, 108.0),
                     side_sigma_m=np.full(5, 1e-3), angle_sigma_deg=np.full(5, 0.5),
                     side_residuals_m=np.full(5, 1e-4), side_counts=np.full(5, 50),
                     prst_scores=bad_prst)
    r, frac = _repair_cut_corner(five_o)
    assert len(r.corners_2d) == 4 and frac > 0.25
    assert np.allclose(np.sort(r.side_lengths_m), np.sort(o.side_lengths_m), atol=1e-9)
    assert min(r.prst_scores["diagonals"]) > 0.97 and max(r.prst_scores["side_bisectors"]) < 0.9
    m = face_measurements(r)
    assert m["diagonal_axes"].value < m["diagonal_axes"].sigma < m["side_axes"].value


def test_prst_sigma_follows_the_corner_noise():
    """The corner-noise term of the PRST sigma is within a factor 2 of a Monte Carlo of
    1 - PRST score of the symmetry axes of noisy squares, rectangles and rhombi."""
    from concepts.build import _prst_corner_sigma, _with_quadrilateral_prst
    rng = np.random.default_rng(5)
    for a, b, ang, which in [(0.1, 0.1, 90, "side_bisectors"), (0.2, 0.1, 90, "side_bisectors"),
                             (0.15, 0.15, 50, "diagonals")]:
        al = math.radians(ang)
        q = np.array([[0, 0], [a, 0], [a + b * math.cos(al), b * math.sin(al)],
                      [b * math.cos(al), b * math.sin(al)]])
        q -= q.mean(axis=0)
        o = make_face(0, polygon_points(q), (0.0, 0.0, 1.0), (1, 0, 0), (0, 1, 0)).outline
        sig_c = 0.003
        side_sigma = np.full(4, sig_c * math.sqrt(2.0))
        from dataclasses import replace
        errs = []
        for _ in range(60):
            noisy = replace(o, corners_2d=q + rng.normal(0.0, sig_c, q.shape))
            errs.append(1.0 - min(_with_quadrilateral_prst(noisy).prst_scores[which]))
        mc = float(np.sqrt(np.mean(np.square(errs))))
        model = _prst_corner_sigma(replace(o, corners_2d=q), side_sigma)
        assert 0.5 < model / mc < 2.0, (a, b, ang, model, mc)


def _plane_face(fid, pts, complete=True):
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c)
    n = vt[2] if vt[2] @ c < 0 else -vt[2]
    rms = float(np.sqrt(np.mean(((pts - c) @ n) ** 2)))
    plane = Plane(n, float(-n @ c), c, len(pts), rms)
    return Face(fid, plane, pts, None, outline_face(pts, plane), complete, (), float(c[2]))


def test_a_curved_patch_segmented_as_a_face_is_not_flat():
    from perception.sensor import KINECT_V1_NOISE
    from concepts.build import flat_measurement, plane_noise_sigma_m
    rng = np.random.default_rng(3)
    g = np.mgrid[-0.08:0.08:0.004, -0.08:0.08:0.004].reshape(2, -1).T
    flat = np.c_[g, np.full(len(g), 1.5)]
    sig = plane_noise_sigma_m(flat, (0, 0, -1.0), KINECT_V1_NOISE)
    assert 0.002 < sig < 0.006                      # Kinect at 1.5 m, facing the camera
    flat = flat + np.c_[np.zeros((len(g), 2)), rng.normal(0, sig, len(g))]
    m = flat_measurement(_plane_face(0, flat))
    assert m.unit == "m" and m.value < 3 * m.sigma
    # a patch of a cylinder of radius 6 cm around the y axis (its side seen as a plane)
    r = 0.06
    x = np.clip(g[:, 0], -0.05, 0.05)
    bent = np.c_[x, g[:, 1], 1.5 - np.sqrt(r ** 2 - x ** 2) + r]
    bent = bent + np.c_[np.zeros((len(g), 2)), rng.normal(0, sig, len(g))]
    mb = flat_measurement(_plane_face(1, bent))
    assert mb.value > 3 * mb.sigma
    # the object's "planar" counts the bent face's points as curved
    obj = ObjectSegment(0, (_plane_face(0, flat), _plane_face(1, bent + [0.3, 0, 0])), (), (),
                        np.array([0.15, 0.0, 1.5]))
    planar = object_tree(obj).measurements["planar"]
    assert planar.value == pytest.approx(len(bent) / (len(flat) + len(bent)))


def test_dihedrals_leave_out_strips_along_the_folds():
    R = view_rotation()
    c = np.array([0.0, 0.0, 1.0])
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    faces = [known_face(0, parallelogram2(0.2, 0.2, 90), c + 0.1 * x, y, z),
             known_face(1, parallelogram2(0.2, 0.2, 90), c + 0.1 * y, x, z),
             known_face(2, parallelogram2(0.2, 0.2, 90), c + 0.1 * z, x, y)]
    d = (x + y) / np.linalg.norm(x + y)                # a strip between faces 0 and 1
    strip = known_face(3, parallelogram2(0.05, 0.02, 90), c + 0.14 * d, z, np.cross(d, z))
    good = object_tree(ObjectSegment(0, tuple(faces), (), (), c))
    with_strip = object_tree(ObjectSegment(0, tuple(faces) + (strip,), (), (), c))
    assert len(strip.points_m) < build.DIHEDRAL_MIN_SHARE * len(faces[0].points_m)
    dr = good.measurements["dihedral_right"]
    assert with_strip.measurements["dihedral_right"].value == pytest.approx(dr.value)
    assert dr.value < 3 * dr.sigma


def test_a_grazing_prism_side_is_not_a_fold_strip():
    """A small prism side at 60 deg to the big one keeps its (non-right) dihedral: its
    normal is off the arc between the base's and the big side's normals."""
    from concepts.build import _fold_strips
    R = view_rotation()
    c = np.array([0.0, 0.0, 1.0])
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    a = math.radians(60.0)
    s2 = math.cos(a) * x + math.sin(a) * y          # the second side's normal
    faces = [known_face(0, parallelogram2(0.2, 0.2, 60), c + 0.06 * z, x, y),
             known_face(1, parallelogram2(0.2, 0.12, 90), c + 0.1 * x, y, z),
             known_face(2, parallelogram2(0.06, 0.04, 90), c + 0.1 * s2, z, np.cross(s2, z))]
    assert _fold_strips(faces) == set()
    t = object_tree(ObjectSegment(0, tuple(faces), (), (), c))
    assert t.measurements["dihedral_right"].value > 20.0


def test_a_slightly_bent_face_counts_in_proportion_to_its_excess_residual():
    # a face 3-4.5 sigma off its plane (a cylinder patch of radius 8 cm, or a real box
    # face warped by a few millimetres) counts towards "planar" in proportion to the
    # evidence, not all or nothing
    from perception.sensor import KINECT_V1_NOISE
    from concepts.build import BENT_RAMP_Z, HOLDS_Z, plane_noise_sigma_m
    rng = np.random.default_rng(3)
    g = np.mgrid[-0.08:0.08:0.004, -0.08:0.08:0.004].reshape(2, -1).T
    flat = np.c_[g, np.full(len(g), 1.5)]
    sig = plane_noise_sigma_m(flat, (0, 0, -1.0), KINECT_V1_NOISE)
    flat = flat + np.c_[np.zeros((len(g), 2)), rng.normal(0, sig, len(g))]
    r = 0.08
    x = np.clip(g[:, 0], -0.05, 0.05)
    bent = np.c_[x, g[:, 1], 1.5 - np.sqrt(r ** 2 - x ** 2) + r]
    bent = bent + np.c_[np.zeros((len(g), 2)), rng.normal(0, sig, len(g))]
    face = _plane_face(1, bent + [0.3, 0, 0])
    obj = ObjectSegment(0, (_plane_face(0, flat), face), (), (), np.array([0.15, 0.0, 1.5]))
    t = object_tree(obj)
    mb = next(f for f in t.faces() if f.attrs.get("face_id") == 1).measurements["flat"]
    z = mb.value / mb.sigma
    assert HOLDS_Z < z < HOLDS_Z + BENT_RAMP_Z
    m = t.measurements
    share = len(bent) / (len(flat) + len(bent))
    w = (z - HOLDS_Z) / BENT_RAMP_Z
    assert m["planar"].value == pytest.approx(w * share, rel=1e-6)
    assert 0 < m["planar"].value < share
    assert m["curved"].value == pytest.approx(1.0 - m["planar"].value)


@pytest.mark.parametrize("b", [0.16, 0.24])
def test_a_prism_base_measured_on_its_sides(b):
    """The base of a noiseless prism is perpendicular to its sides (``adjacent_right``)
    and its two side lengths, read on the sides' outlines, are equal for a rhombus base
    (a = b) and differ by |a - b| for a rhomboid (``sides_equal_adjacent``)."""
    from perception.pipeline import segment_scan
    from perception.synth import SynthObject, render_scene
    a = 0.16
    sc = render_scene([SynthObject("prism", (a, b, 0.12), angle_deg=55.0, yaw_deg=20.0)],
                      distance_m=0.9, elevation_deg=45.0, azimuth_deg=100.0, noise="none", seed=1)
    seg = segment_scan(sc.scan())
    tree = object_tree(seg.objects[0])
    faces = {t.attrs["face_id"]: t for t in tree.walk() if t.level == "face"}
    top = next(f for f in sc.truth["objects"][0]["faces"] if f["name"] == "top")
    base_id = max(faces, key=lambda i: abs(float(np.dot(
        next(f.plane.normal for f in seg.objects[0].faces if f.id == i), top["normal"]))))
    base = faces[base_id].measurements
    assert base["adjacent_right"].value < 3 * base["adjacent_right"].sigma + 1.0
    assert base["sides_equal_adjacent"].value == pytest.approx(abs(a - b), abs=0.012)
    # a side meets the other side at the base's corner angle (55 or 125 deg)
    sides = [t.measurements["adjacent_right"].value for i, t in faces.items()
             if i != base_id and "adjacent_right" in t.measurements]
    assert sides and max(sides) == pytest.approx(35.0, abs=4.0)


@pytest.mark.parametrize("a, b, alpha", [(0.2, 0.2, 55.0), (0.22, 0.12, 62.0), (0.2, 0.12, 90.0),
                                         (0.16, 0.16, 90.0)])
def test_side_families_of_a_clipped_parallelogram(a, b, alpha):
    # a parallelogram with one corner clipped (5 corners) or two (6): the two direction
    # families give its corner angle whichever corner was cut, and its two side lengths
    # when one corner was
    p = parallelogram2(a, b, alpha)
    for cut in ((2,), (1, 3)):
        corners = []
        for i in range(4):
            if i in cut:    # replace corner i by the two points 20 % along its sides
                corners += [p[i] + 0.2 * (p[i - 1] - p[i]), p[i] + 0.2 * (p[(i + 1) % 4] - p[i])]
            else:
                corners.append(p[i])
        t = face_tree(known_face(0, corners))
        ms = t.all_measurements()
        assert len(t.attrs["side_lengths_m"]) in (4, 4 + len(cut))
        assert ms["side_families_right"].value == pytest.approx(abs(90.0 - alpha), abs=1e-6)
        if len(cut) == 1:   # one corner cut: each family keeps a whole side
            assert ms["side_families_equal"].value == pytest.approx(abs(a - b), abs=1e-9)
            # ... and the repair restores the corner (the cut runs along neither family)
            assert sorted(t.attrs["side_lengths_m"]) == pytest.approx(sorted([a, a, b, b]), abs=1e-9)
            assert sorted(t.attrs["angles_deg"]) == pytest.approx(
                sorted([alpha, alpha, 180 - alpha, 180 - alpha]), abs=1e-6)
        else:               # two opposite corners cut: all four sides shortened by 20 %
            assert ms["side_families_equal"].value == pytest.approx(0.8 * abs(a - b), abs=1e-9)
        assert ms["side_families_right"].sigma > 0 and ms["side_families_equal"].sigma > 0
    # four corners: not measured (the outline's own corners are)
    assert "side_families_right" not in face_tree(known_face(0, p)).all_measurements()


def test_the_tree_names_the_faces_each_dihedral_compares():
    # every pair of adjacent four-cornered faces, by id: base-side pairs meet at 90 deg,
    # the side-side pair at the base's angle (the compiler weighs them by role)
    from bayes.compile import evidence_from_tree, compile_evidence, hypothesis_space
    obj = prism_object(0.2, 0.12, 60.0, 0.13)
    t = object_tree(obj)
    assert sorted(map(tuple, t.attrs["dihedral_pairs"])) == [(0, 1), (0, 2), (1, 2)]
    ev = evidence_from_tree(t, object_id=0)
    assert set(ev.face_pairs["dihedral_right"]) == {(0, 1), (0, 2), (1, 2)}
    net = compile_evidence(ev, hypothesis_space())
    assert net.role_props == ("dihedral_right",)
    # without the base face in the tree, the two sides' pair is all that is compared
    sides = ObjectSegment(0, obj.faces[1:], (), (), obj.centroid_m)
    assert [tuple(p) for p in object_tree(sides).attrs["dihedral_pairs"]] == [(1, 2)]
    # a box's dihedrals are recorded too (its template makes no role claim)
    assert len(object_tree(box_object(0.3, 0.2, 0.1)).attrs["dihedral_pairs"]) == 3


def test_normal_sigma_follows_the_pixel_footprint():
    # an exact plane (no residual): what is left is the boundary pixels' tilt, the pixel
    # footprint z / f over the face's extent, and the camera's floor; it grows linearly
    # with the distance and falls with the size of the face
    from concepts.build import NORMAL_FOOTPRINT_K, NORMAL_SYSTEMATIC_DEG, _normal_sigma_deg
    got = {}
    for z in (0.8, 1.6):
        for side in (0.1, 0.2):
            f = known_face(0, parallelogram2(side, side, 90.0), origin=(0.0, 0.0, z))
            foot = NORMAL_FOOTPRINT_K * math.degrees(z / (525.0 * side))
            got[z, side] = _normal_sigma_deg(f)
            assert got[z, side] == pytest.approx(math.hypot(foot, NORMAL_SYSTEMATIC_DEG), rel=1e-9)
    assert got[1.6, 0.1] > got[0.8, 0.1] > got[0.8, 0.2]
    # the random error of the fit adds in quadrature
    f = known_face(0, parallelogram2(0.1, 0.1, 90.0), origin=(0.0, 0.0, 0.8))
    noisy = replace_plane_rms(f, 0.004)
    assert _normal_sigma_deg(noisy) > got[0.8, 0.1]


def replace_plane_rms(face, rms_m):
    from dataclasses import replace
    return replace(face, plane=replace(face.plane, rms_m=rms_m))


def test_the_tree_names_the_faces_whose_planes_are_parallel():
    # a prism whose base the segmentation split: the fragment is parallel to the base
    # (within ADJACENT_MIN_DEG), the sides are not; the compiler gives them one role
    from concepts.build import ADJACENT_MIN_DEG
    from bayes.compile import evidence_from_tree, compile_evidence, hypothesis_space
    obj = prism_object(0.2, 0.12, 60.0, 0.13)
    assert "parallel_pairs" not in object_tree(obj).attrs
    R = view_rotation()
    tilt = math.radians(ADJACENT_MIN_DEG / 2)
    u = R[:, 0]
    v = math.cos(tilt) * R[:, 1] + math.sin(tilt) * R[:, 2]
    frag = known_face(7, parallelogram2(0.04, 0.03, 90), np.array([0.0, 0.0, 1.0]) + 0.09 * R[:, 2], u, v)
    split = ObjectSegment(0, obj.faces + (frag,), (), (), obj.centroid_m)
    t = object_tree(split)
    assert [tuple(p) for p in t.attrs["parallel_pairs"]] == [(0, 7)]
    ev = evidence_from_tree(t, object_id=0)
    assert ev.face_pairs["parallel"] == ((0, 7),)
    net = compile_evidence(ev, hypothesis_space())
    ids = [f.id for f in ev.faces]
    assert net.base_members[1 + ids.index(0)].tolist() == [i in (0, 7) for i in ids]


def test_a_large_face_without_corners_joins_the_dihedrals():
    # a prism side whose outline found no corners (a disc outline) is still a plane of
    # the object: when large it is compared with the other faces (its sides meet at the
    # base's angle: a prism), when small (a fragment) it is not
    from concepts.build import DIHEDRAL_ANY_OUTLINE_SHARE
    obj = prism_object(0.2, 0.12, 60.0, 0.13)
    side = obj.faces[2]
    o = side.outline
    u, v = np.asarray(o.axes[0]), np.asarray(o.axes[1])
    most = max(len(f.points_m) for f in obj.faces)
    for radius, joins in ((0.06, True), (0.015, False)):
        disc = known_face(2, None, np.asarray(side.plane.centroid_m), u, v, radius=radius)
        assert (len(disc.points_m) >= DIHEDRAL_ANY_OUTLINE_SHARE * most) == joins
        t = object_tree(ObjectSegment(0, (obj.faces[0], obj.faces[1], disc), (), (), obj.centroid_m))
        pairs = sorted(map(tuple, t.attrs.get("dihedral_pairs", [])))
        if joins:
            assert pairs == [(0, 1), (0, 2), (1, 2)]
            # the two sides meet at the base's 60 deg corner
            assert t.measurements["dihedral_right"].value == pytest.approx(30.0, abs=0.5)
        else:
            assert pairs == [(0, 1)]
