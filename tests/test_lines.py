"""Plane fits and plane-intersection lines."""
from __future__ import annotations

import numpy as np
import pytest

from perception.errors import ParameterError
from perception.features import Face
from perception.lines import face_lines, intersection_line
from perception.planes import fit_plane, intersect_planes, plane_from_moments


def square_patch(rng, origin, u, v, n=600, size=0.2, noise=0.0):
    a, b = rng.uniform(0, size, (2, n))
    p = np.asarray(origin) + a[:, None] * u + b[:, None] * v
    return p + noise * rng.normal(size=p.shape)


def test_fit_plane_and_moments_agree_and_face_camera():
    rng = np.random.default_rng(0)
    p = square_patch(rng, (0, 0, 1.0), np.array([1, 0, 0.3]), np.array([0, 1, 0.1]),
                     noise=0.001)
    pl = fit_plane(p)
    assert pl.normal @ pl.centroid_m < 0 and pl.offset_m > 0
    assert pl.rms_m == pytest.approx(0.001, rel=0.15)
    pm = plane_from_moments(len(p), p.sum(0), p.T @ p)
    assert np.allclose(pl.normal, pm.normal, atol=1e-9) and pm.offset_m == pytest.approx(pl.offset_m)
    with pytest.raises(ParameterError):
        fit_plane(p[:2])


def test_intersection_line_of_a_box_edge():
    rng = np.random.default_rng(1)
    # faces x = 0.1 (side) and z = 1.0 (front) of a box meet on the line x=0.1, z=1.0
    front = square_patch(rng, (-0.1, -0.1, 1.0), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    side = square_patch(rng, (0.1, -0.1, 1.0), np.array([0, 0, 1.0]), np.array([0, 1.0, 0]))
    f1 = Face(0, fit_plane(front), front, None, None, True)
    f2 = Face(1, fit_plane(side), side, None, None, True)
    u, x0 = intersect_planes(f1.plane, f2.plane)
    assert abs(abs(u[1]) - 1) < 1e-9
    assert abs(f1.plane.distance(x0[None])[0]) < 1e-9 and abs(f2.plane.distance(x0[None])[0]) < 1e-9
    edge = np.c_[np.full(50, 0.1) + rng.normal(0, 0.005, 50), np.linspace(-0.1, 0.1, 50),
                 np.full(50, 1.0)]
    far = np.array([[0.0, 0.0, 1.0], [0.1, 0.5, 1.0]])  # 100 mm off; beyond the faces' extent
    ln = intersection_line(f1, f2, np.vstack([edge, far]), radius_m=0.02)
    assert ln.angle_deg == pytest.approx(90.0, abs=0.5)
    assert len(ln.edge_points_m) == 50
    assert ln.faces == (0, 1)


def test_parallel_faces_give_no_line():
    rng = np.random.default_rng(2)
    a = square_patch(rng, (0, 0, 1.0), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    b = a + [0.3, 0, 0.01]
    fa = Face(0, fit_plane(a), a, None, None, True)
    fb = Face(1, fit_plane(b), b, None, None, True)
    assert intersection_line(fa, fb, a) is None
    assert face_lines([fa, fb], [(0, 1)], a) == []


def test_box_lines_from_segmentation(synth_box_clean):
    from perception.segment import segment_depth
    scan = synth_box_clean
    seg = segment_depth(scan.cloud(), scan.intrinsics, params={"outlines": False})
    (obj,) = seg.objects
    assert len(obj.lines) == 3                          # three visible faces, three edges
    for ln in obj.lines:
        assert ln.angle_deg == pytest.approx(90.0, abs=1.0)
        assert len(ln.edge_points_m) > 30
        # edge points lie on the line within the 20 mm cylinder
        d = ln.edge_points_m - ln.point_m
        perp = np.linalg.norm(d - (d @ ln.direction)[:, None] * ln.direction, axis=1)
        assert perp.max() <= 0.02 + 1e-9


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.9, 0.9), st.floats(-0.9, 0.9), st.floats(0.5, 3.0), st.integers(0, 10_000))
def test_fit_plane_recovers_random_planes_facing_camera(nx, ny, offset, seed):
    rng = np.random.default_rng(seed)
    n = np.array([nx, ny, -1.0])
    n /= np.linalg.norm(n)
    # points on n.x + offset = 0 around the foot of the camera's perpendicular
    u = np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    a, b = rng.uniform(-0.2, 0.2, (2, 300))
    p = -offset * n + a[:, None] * u + b[:, None] * v
    pl = fit_plane(p)
    assert pl.normal @ n > 0.999999
    assert pl.offset_m == pytest.approx(offset, abs=1e-9)
    assert pl.rms_m < 1e-9


def test_intersection_line_edge_points_are_those_in_the_cylinder():
    """The line's edge points (found after a box prefilter) are exactly the candidates whose
    distance to the line is at most the radius and whose position along it lies within the
    faces' extent plus the radius, in their order, for lines in general directions and
    points scattered across the cylinder's boundary."""
    rng = np.random.default_rng(7)
    for k in range(6):
        a, b = rng.normal(size=3), rng.normal(size=3)
        n1 = a / np.linalg.norm(a)
        n2 = b - (b @ n1) * n1 * 0.5
        n2 /= np.linalg.norm(n2)
        c = np.array([0.0, 0.0, 1.5])
        u1 = np.cross(n1, rng.normal(size=3))
        u1 /= np.linalg.norm(u1)
        u2 = np.cross(n2, rng.normal(size=3))
        u2 /= np.linalg.norm(u2)
        p1 = square_patch(rng, c, u1, np.cross(n1, u1), n=400, size=0.3) - 0.15 * (u1 + np.cross(n1, u1))
        p2 = square_patch(rng, c, u2, np.cross(n2, u2), n=400, size=0.3) - 0.15 * (u2 + np.cross(n2, u2))
        f1 = Face(0, fit_plane(p1), p1, None, None, True)
        f2 = Face(1, fit_plane(p2), p2, None, None, True)
        u, x0 = intersect_planes(f1.plane, f2.plane)
        if u is None:
            continue
        radius = 0.02
        e = x0 + rng.uniform(-0.5, 0.5, (5000, 1)) * u + rng.normal(0, 0.02, (5000, 3))
        ln = intersection_line(f1, f2, e, radius_m=radius)
        if ln is None:
            continue
        tx = float(x0 @ u)
        lo = min(float((p @ u).min()) for p in (p1, p2)) - tx - radius
        hi = max(float((p @ u).max()) for p in (p1, p2)) - tx + radius
        d = e - x0
        t = d @ u
        perp2 = np.einsum("ij,ij->i", d, d) - t * t
        ref = e[(perp2 <= radius * radius) & (t >= lo) & (t <= hi)]
        assert 0 < len(ref) < len(e)
        assert np.array_equal(ln.edge_points_m, ref)


def test_finite_rows_are_the_rows_without_nan_or_inf():
    """_finite_rows keeps exactly the rows isfinite().all(axis=1) keeps, in order (huge
    finite values that would overflow a row sum included), and returns the array itself
    when every row is finite."""
    from perception.lines import _finite_rows
    rng = np.random.default_rng(4)
    for trial in range(30):
        e = rng.normal(0, 1, (int(rng.integers(0, 400)), 3))
        if len(e):
            k = int(rng.integers(0, len(e) + 1))
            e.flat[rng.choice(e.size, size=k, replace=True)] = rng.choice(
                [np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0], size=k)
        got = _finite_rows(e)
        want = e[np.isfinite(e).all(axis=1)]
        np.testing.assert_array_equal(got, want)
        if np.isfinite(e).all():
            assert got is e
    big = np.array([[1e308, 1e308, 1e308], [np.inf, 0.0, 0.0], [0.0, -np.inf, np.nan]])
    np.testing.assert_array_equal(_finite_rows(big), big[:1])
