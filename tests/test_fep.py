"""Face outlines: FEP extrema, corners, side lengths and angles with Kinect-like sampling."""
import numpy as np
import pytest

from perception.camera import KINECT_V1
from perception.errors import ParameterError
from perception.features import Plane
from perception.fep import frieze_expansion, outline_face, plane_frame
from perception.sensor import KINECT_V1_NOISE


def _rot(axis, deg):
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def kinect_face(poly2d, distance_m=1.0, tilt_deg=30.0, yaw_deg=10.0, spin_deg=0.0,
                noise=True, seed=0, K=KINECT_V1):
    """A planar convex polygon as a 640x480 Kinect sees it: points, fitted plane, true polygon.

    Lateral noise jitters each pixel's ray (sigma_L px) before the inside test and
    the depth; axial noise sigma_z(z, theta) is added to z; the point is
    back-projected through the pixel centre, as a depth camera does.
    """
    rng = np.random.default_rng(seed)
    R = _rot("y", yaw_deg) @ _rot("x", tilt_deg)
    n = R @ np.array([0, 0, -1.0])
    u = R @ np.array([1.0, 0, 0])
    v = np.cross(n, u)
    a = np.deg2rad(spin_deg)
    poly = np.asarray(poly2d, float) @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
    o = np.array([0, 0, distance_m])
    # only the pixels around the polygon's image (the rest sees nothing of it)
    c3 = o + poly @ np.stack([u, v])
    pu, pv = K.fx * c3[:, 0] / c3[:, 2] + K.cx, K.fy * c3[:, 1] / c3[:, 2] + K.cy
    u0, u1 = max(int(pu.min()) - 6, 0), min(int(pu.max()) + 7, K.width)
    v0, v1 = max(int(pv.min()) - 6, 0), min(int(pv.max()) + 7, K.height)
    uu, vv = np.meshgrid(np.arange(u0, u1, dtype=float), np.arange(v0, v1, dtype=float))
    theta = np.arccos(abs(n[2]))
    if noise:
        sl = KINECT_V1_NOISE.sigma_lateral_px(theta)
        uj, vj = uu + rng.normal(0, sl, uu.shape), vv + rng.normal(0, sl, vv.shape)
    else:
        uj, vj = uu, vv
    rays = np.stack([(uj - K.cx) / K.fx, (vj - K.cy) / K.fy, np.ones_like(uj)], -1)
    P = rays * ((o @ n) / (rays @ n))[..., None]
    q = np.stack([(P - o) @ u, (P - o) @ v], -1).reshape(-1, 2)
    e = np.roll(poly, -1, 0) - poly
    nn = np.stack([e[:, 1], -e[:, 0]], 1)
    inside = ((q @ nn.T - np.einsum("ij,ij->i", nn, poly)).max(1) <= 0).reshape(uu.shape)
    z = P[..., 2]
    if noise:
        z = z + rng.normal(0, 1, z.shape) * KINECT_V1_NOISE.sigma_z(z, theta)
    pix = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu)], -1)
    pts = (pix * z[..., None])[inside]
    mu = pts.mean(0)
    pn = np.linalg.svd(pts - mu, full_matrices=False)[2][2]
    pn = -pn if pn @ mu > 0 else pn
    d = -(pn @ mu)
    return pts, Plane(pn, d, mu, len(pts), float(np.sqrt(np.mean((pts @ pn + d) ** 2)))), poly


def truth(poly):
    d = np.roll(poly, -1, 0) - poly
    dp = np.roll(d, 1, 0)
    turn = np.arctan2(dp[:, 0] * d[:, 1] - dp[:, 1] * d[:, 0], (dp * d).sum(1))
    return np.linalg.norm(d, axis=1), 180 - np.rad2deg(turn)


def ngon(n, r, phase=0.0):
    a = phase + np.arange(n) * 2 * np.pi / n
    return np.c_[r * np.cos(a), r * np.sin(a)]


RECT = np.array([[-0.08, -0.05], [0.08, -0.05], [0.08, 0.05], [-0.08, 0.05]])
SQUARE = np.array([[-0.06, -0.06], [0.06, -0.06], [0.06, 0.06], [-0.06, 0.06]])
RHOMBUS = np.array([[0, -0.06], [0.09, 0], [0, 0.06], [-0.09, 0]])
RHOMBOID = np.array([[-0.09, -0.05], [0.06, -0.05], [0.09, 0.05], [-0.06, 0.05]])


# ----------------------------------------------------------------------------- FEP
@pytest.mark.parametrize("n,spin", [(4, 0.0), (4, 20.0), (3, 5.0), (5, 0.0), (6, 11.0)])
def test_fep_extrema_counts_of_regular_polygons(n, spin):
    fep = frieze_expansion(ngon(n, 0.07, np.deg2rad(spin)))
    assert len(fep.minima_deg) == n and len(fep.maxima_deg) == n
    # the maxima are the corners
    expect = np.mod(spin + np.arange(n) * 360.0 / n, 360)
    d = np.abs(((fep.maxima_deg[:, None] - expect[None, :]) + 180) % 360 - 180).min(axis=1)
    assert np.all(d <= 1.0)
    assert fep.polygonality > 0.95


def test_fep_of_a_circle_is_flat():
    fep = frieze_expansion(ngon(400, 0.05))
    assert len(fep.minima_deg) == 0 and len(fep.maxima_deg) == 0
    assert fep.radius_rel_std < 1e-3 and fep.polygonality < 0.1
    assert np.allclose(fep.radius_m, 0.05, atol=1e-4)


def test_fep_radius_of_a_square():
    fep = frieze_expansion(SQUARE)
    assert fep.radius_m.min() == pytest.approx(0.06, abs=1e-6)
    assert fep.radius_m.max() == pytest.approx(0.06 * np.sqrt(2), abs=1e-4)


# ----------------------------------------------------------------------------- outlines
def _errors(shapes, distances, noise, n_seeds):
    eL, eA, z = [], [], []
    for shape in shapes:
        for d in distances:
            for seed in range(n_seeds):
                rng = np.random.default_rng(100 + seed)
                pts, plane, poly = kinect_face(shape, d, tilt_deg=rng.uniform(0, 45),
                                               yaw_deg=rng.uniform(-30, 30),
                                               spin_deg=rng.uniform(0, 90), noise=noise, seed=seed)
                o = outline_face(pts, plane, intrinsics=KINECT_V1,
                                 distance_m=float(np.median(pts[:, 2])))
                L, A = truth(poly)
                assert len(o.corners_2d) == len(poly)
                iL, iA = np.argsort(o.side_lengths_m), np.argsort(o.angles_deg)
                eL += list(np.abs(o.side_lengths_m[iL] - np.sort(L)))
                eA += list(np.abs(o.angles_deg[iA] - np.sort(A)))
                z += list(np.abs(o.side_lengths_m[iL] - np.sort(L)) / o.side_sigma_m[iL])
    return np.array(eL), np.array(eA), np.array(z)


def test_noiseless_sides_within_1mm_and_angles_within_half_degree():
    eL, eA, _ = _errors([RECT, SQUARE, RHOMBUS], [0.7, 1.2], False, 4)
    assert np.median(eL) < 0.001 and np.median(eA) < 0.5
    assert np.percentile(eL, 90) < 0.003


def test_kinect_noise_sides_within_5mm_and_angles_within_3_degrees():
    eL, eA, z = _errors([RECT, SQUARE, RHOMBOID], [0.7, 1.1, 1.5], True, 4)
    assert np.median(eL) < 0.005 and np.median(eA) < 3.0
    assert np.median(eL) < 0.0025          # what we measure: about 1-2 mm
    # the stated uncertainty is the right size: errors mostly within 3 sigma
    assert np.median(z) < 2.0 and np.mean(z < 3.0) > 0.8


def test_outline_fields_are_consistent():
    pts, plane, poly = kinect_face(RECT, 1.0, noise=True, seed=4)
    o = outline_face(pts, plane, intrinsics=KINECT_V1)
    k = len(o.corners_2d)
    assert k == 4
    for arr in (o.side_lengths_m, o.angles_deg, o.side_residuals_m, o.side_counts,
                o.side_sigma_m, o.angle_sigma_deg):
        assert arr.shape == (k,)
    assert o.angles_deg.sum() == pytest.approx(360.0, abs=1e-6)
    assert np.all(o.side_counts > 50) and np.all(o.side_sigma_m > 0)
    # straight sides: residual near the noise floor
    assert np.all(o.side_residuals_m < 2.5 * o.residual_floor_m)
    # corners lie on the plane, the frame is orthonormal with u x v = normal
    assert np.allclose(plane.distance(o.corners_m), 0, atol=1e-9)
    assert np.allclose(o.axes @ o.axes.T, np.eye(2))
    assert np.allclose(np.cross(o.axes[0], o.axes[1]), plane.normal)
    # counter-clockwise corners
    c = o.corners_2d
    area = 0.5 * np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])
    assert area > 0
    assert _close(o.reflection_axes_deg, 2)
    assert set(o.prst_scores) >= {"diagonals", "side_bisectors", "half_turn"}
    assert min(o.prst_scores["side_bisectors"]) > o.prst_scores["threshold"]
    assert max(o.prst_scores["diagonals"]) < o.prst_scores["threshold"]


def _close(axes, n):
    return len(axes) == n


def test_prst_of_measured_faces():
    pts, plane, _ = kinect_face(SQUARE, 0.9, noise=True, seed=1, spin_deg=20)
    o = outline_face(pts, plane, intrinsics=KINECT_V1)
    assert len(o.reflection_axes_deg) == 4
    assert min(o.prst_scores["diagonals"]) > o.prst_scores["threshold"]
    pts, plane, _ = kinect_face(RHOMBUS, 0.9, noise=True, seed=1, spin_deg=20)
    o = outline_face(pts, plane, intrinsics=KINECT_V1)
    assert len(o.reflection_axes_deg) == 2
    assert min(o.prst_scores["diagonals"]) > o.prst_scores["threshold"]
    assert max(o.prst_scores["side_bisectors"]) < o.prst_scores["threshold"]
    pts, plane, _ = kinect_face(RHOMBOID, 0.9, noise=True, seed=1, spin_deg=20)
    o = outline_face(pts, plane, intrinsics=KINECT_V1)
    assert len(o.reflection_axes_deg) == 0
    assert o.prst_scores["half_turn"] > o.prst_scores["threshold"]


@pytest.mark.parametrize("noise", [False, True])
@pytest.mark.parametrize("distance", [0.8, 1.4])
def test_circle_gives_no_corners(noise, distance):
    pts, plane, _ = kinect_face(ngon(64, 0.06), distance, noise=noise, seed=2, spin_deg=7)
    o = outline_face(pts, plane, intrinsics=KINECT_V1)
    assert len(o.corners_2d) == 0 and o.corners_2d.shape == (0, 2)
    assert len(o.side_lengths_m) == 0
    assert o.fep.radius_rel_std < 0.02
    assert o.prst_scores["continuous"] is True


@pytest.mark.parametrize("n", [3, 5])
def test_triangles_and_pentagons_get_their_corner_count(n):
    pts, plane, poly = kinect_face(ngon(n, 0.075), 1.0, noise=True, seed=3, spin_deg=7)
    o = outline_face(pts, plane, intrinsics=KINECT_V1)
    assert len(o.corners_2d) == n
    L, A = truth(poly)
    assert np.max(np.abs(np.sort(o.angles_deg) - np.sort(A))) < 4.0
    assert np.max(np.abs(np.sort(o.side_lengths_m) - np.sort(L))) < 0.006


def test_n_sides_forces_the_corner_count():
    pts, plane, _ = kinect_face(ngon(6, 0.075), 1.0, noise=False, seed=3)
    assert len(outline_face(pts, plane, n_sides=6).corners_2d) == 6
    assert len(outline_face(pts, plane, n_sides=3).corners_2d) == 3


def test_without_intrinsics_uses_the_point_spacing():
    pts, plane, poly = kinect_face(RECT, 1.0, noise=False, seed=3, spin_deg=12)
    a = outline_face(pts, plane)
    b = outline_face(pts, plane, intrinsics=KINECT_V1)
    assert np.allclose(np.sort(a.side_lengths_m), np.sort(b.side_lengths_m), atol=0.002)


def test_plane_frame_is_right_handed():
    for n in ([0, 0, -1.0], [1.0, 0, 0], [0.3, -0.5, -0.8]):
        n = np.asarray(n) / np.linalg.norm(n)
        ax = plane_frame(n)
        assert np.allclose(ax @ ax.T, np.eye(2)) and np.allclose(np.cross(ax[0], ax[1]), n)
    with pytest.raises(ParameterError):
        plane_frame([0, 0, 0])


def test_bad_inputs_raise_parameter_errors():
    pts, plane, _ = kinect_face(RECT, 1.0, noise=False)
    with pytest.raises(ParameterError):
        outline_face(pts[:2], plane)
    with pytest.raises(ParameterError):
        outline_face(pts[:, :2], plane)
    with pytest.raises(ParameterError):
        outline_face(np.full((10, 3), np.nan), plane)
    with pytest.raises(ParameterError):
        outline_face(np.c_[np.linspace(0, 1, 10), np.zeros(10), np.ones(10)], plane)
    with pytest.raises(ParameterError):
        outline_face(pts, "plane")
    with pytest.raises(ParameterError):
        outline_face(pts, plane, n_sides=2)
    with pytest.raises(ParameterError):
        frieze_expansion(RECT, n_angles=5)


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=15, deadline=None, derandomize=True)
@given(w=st.floats(0.06, 0.2), h=st.floats(0.06, 0.2), spin=st.floats(0, 180),
       shear=st.floats(-0.5, 0.5), dx=st.floats(-0.2, 0.2))
def test_parallelograms_on_a_pixel_lattice(w, h, spin, shear, dx):
    """Any parallelogram sampled on a 2 mm lattice: 4 corners, sides within two lattice
    spacings (the worst case of an edge along the lattice: where between two rows it
    lies is unknown), angles within 3 deg (a 30-px side nearly along the lattice),
    opposite sides parallel."""
    a = np.deg2rad(spin)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    base = np.array([[0, 0], [w, 0], [w + shear * h, h], [shear * h, h]])
    poly = (base - base.mean(0)) @ rot.T
    lo, hi = poly.min(0) - 0.004, poly.max(0) + 0.004
    g = np.mgrid[lo[0]:hi[0]:0.002, lo[1]:hi[1]:0.002].reshape(2, -1).T + 0.0007
    e = np.roll(poly, -1, 0) - poly
    nn = np.stack([e[:, 1], -e[:, 0]], 1)
    g = g[(g @ nn.T - np.einsum("ij,ij->i", nn, poly)).max(1) <= 0]
    pts = np.c_[g[:, 0] + dx, -g[:, 1], np.full(len(g), 1.0)]
    plane = Plane(np.array([0, 0, -1.0]), 1.0, pts.mean(0), len(pts), 0.0)
    o = outline_face(pts, plane, noise=KINECT_V1_NOISE)
    L, A = truth(poly)
    assert len(o.corners_2d) == 4
    assert np.max(np.abs(np.sort(o.side_lengths_m) - np.sort(L))) < 0.004
    assert np.max(np.abs(np.sort(o.angles_deg) - np.sort(A))) < 3.0
    assert np.all(np.abs(o.angles_deg + np.roll(o.angles_deg, -1) - 180) < 3.0)


def _truth_face_outlines(sc, min_px=40, max_incidence_deg=65.0):
    """outline_face on each complete true face's own pixels of a SynthScan
    (faces at least ``min_px`` across, seen less obliquely than ``max_incidence_deg``)."""
    cloud = sc.cloud().reshape(-1, 3)
    fid = sc.face_ids.reshape(-1)
    out = []
    for obj in sc.truth["objects"]:
        for t in obj["faces"]:
            if not t["complete"] or t["concept"] == "cylinder_side":
                continue
            pix = np.nonzero(fid == int(t["id"]))[0]
            ys, xs = np.divmod(pix, sc.depth_m.shape[1])
            if len(pix) < 100 or min(np.ptp(xs), np.ptp(ys)) < min_px:
                continue
            pts = cloud[pix].astype(np.float64)
            pts = pts[np.isfinite(pts).all(axis=1)]
            mu = pts.mean(0)
            cos_i = abs(np.asarray(t["normal"]) @ (mu / np.linalg.norm(mu)))
            if np.rad2deg(np.arccos(cos_i)) > max_incidence_deg:
                continue
            n = np.linalg.svd(pts - mu, full_matrices=False)[2][2]
            n = -n if n @ mu > 0 else n
            plane = Plane(n, -float(n @ mu), mu, len(pts), 0.0)
            out.append((t, outline_face(pts, plane, intrinsics=sc.intrinsics,
                                        distance_m=float(np.median(pts[:, 2])))))
    return out


@pytest.mark.parametrize("fixture", ["synth_box", "synth_prism", "synth_rhomboid", "synth_cube"])
def test_outlines_of_synthesized_scans(fixture, request):
    """Faces of perception.synth scans (Kinect noise): sides within 5 mm, angles within 3 deg."""
    sc = request.getfixturevalue(fixture)
    eL, eA = [], []
    for t, o in _truth_face_outlines(sc):
        assert len(o.corners_2d) == len(t["side_lengths_m"])
        eL += list(np.abs(np.sort(o.side_lengths_m) - np.sort(t["side_lengths_m"])))
        eA += list(np.abs(np.sort(o.angles_deg) - np.sort(t["angles_deg"])))
    assert len(eL) >= 4
    assert np.median(eL) < 0.005 and np.median(eA) < 3.0


def test_cylinder_top_of_a_synthesized_scan_is_a_disc(synth_cylinder):
    faces = [(t, o) for t, o in _truth_face_outlines(synth_cylinder) if t["concept"] == "circle"]
    assert faces
    for t, o in faces:
        assert len(o.corners_2d) == 0 and o.prst_scores["continuous"]


def test_degenerate_point_sets_raise_only_wreath_errors():
    """Tiny, collinear, duplicated or off-plane point sets: an outline or a ParameterError."""
    from perception.errors import WreathError
    from perception.fio import face_translations
    rng = np.random.default_rng(0)
    for i in range(80):
        n = int(rng.integers(3, 40))
        kind = i % 4
        if kind == 0:
            p = rng.normal(0, 0.05, (n, 3)) + [0, 0, 1]
        elif kind == 1:
            p = np.c_[rng.uniform(-.1, .1, (n, 2)), np.ones(n)]
        elif kind == 2:
            p = np.c_[rng.uniform(-.1, .1, n), np.zeros(n), np.ones(n)] + rng.normal(0, 1e-9, (n, 3))
        else:
            p = np.c_[rng.uniform(-.1, .1, (n, 2)), np.ones(n)]
            p[: n // 2] = p[0]
        nn = np.array([0, 0, -1.0]) if kind == 1 else rng.normal(size=3)
        nn /= np.linalg.norm(nn)
        plane = Plane(nn, -float(nn @ p.mean(0)), p.mean(0), n, 0.0)
        try:
            o = outline_face(p, plane)
        except WreathError:
            continue
        assert len(o.side_lengths_m) == len(o.corners_2d)
        face_translations(p, plane, o)


# ----------------------------------------------------------------------------- fast paths
def test_hull_candidates_keep_every_hull_vertex():
    from perception.fep import _hull_candidates
    from perception.prst import convex_polygon
    rng = np.random.default_rng(5)
    for trial in range(40):
        n = int(rng.integers(70, 3000))
        p = rng.normal(size=(n, 2)) * rng.uniform(0.01, 0.3, 2)
        if trial % 3 == 0:                               # a pixel grid with jitter
            g = np.mgrid[0:40, 0:25].reshape(2, -1).T * 0.002
            p = g + rng.normal(0, 0.0003 * (trial % 2), g.shape)
        full = convex_polygon(p)
        fast = convex_polygon(_hull_candidates(p))
        key = lambda q: sorted(map(tuple, np.round(q, 12)))
        assert key(fast) == key(full)


def _reference_fit_side(p2, c0, c1, nz, margins=None):
    """The per-side band refit on all points, as first written (the reference)."""
    w = nz.band_m
    up = 3.0 * nz.sigma_m + nz.spacing_max_m
    t = c1 - c0
    length = float(np.linalg.norm(t))
    t = t / max(length, 1e-15)
    nrm = np.array([t[1], -t[0]])
    if margins is None:
        margins = (1.5 * w, 1.5 * w)
    m0 = min(float(margins[0]), 0.3 * length)
    m1 = min(float(margins[1]), 0.3 * length)
    point, band = c0.copy(), None
    for _ in range(6):
        q = p2 - point
        s, a = q @ nrm, q @ t
        a0 = (c0 - point) @ t
        sel = (a >= a0 + m0) & (a <= a0 + length - m1) & (s >= -w) & (s <= up)
        if sel.sum() < 5 or (band is not None and np.array_equal(sel, band)):
            break
        band = sel
        mu = p2[sel].mean(axis=0)
        _, vec = np.linalg.eigh((p2[sel] - mu).T @ (p2[sel] - mu))
        d = vec[:, 1] if vec[:, 1] @ t >= 0 else -vec[:, 1]
        t, nrm = d, np.array([d[1], -d[0]])
        point = mu + 0.5 * w * nrm
    return point, t, (0 if band is None else int(band.sum()))


@pytest.mark.parametrize("shape,seed", [(RECT, 0), (SQUARE, 1), (RHOMBUS, 2), (RHOMBOID, 3)])
def test_side_refits_equal_the_per_side_reference(shape, seed):
    """_fit_sides (all sides, chord-frame slices of the boundary strip) gives the lines and
    band counts of the plain per-side refit on all points."""
    from perception.fep import _Noise, _fit_sides, plane_frame
    pts, plane, poly = kinect_face(shape, 1.2, tilt_deg=25, yaw_deg=-15, spin_deg=10 * seed,
                                   seed=seed)
    axes = plane_frame(plane.normal)
    p2 = (pts - pts.mean(0)) @ axes.T
    nz = _Noise(p2, plane.normal, pts.mean(0), KINECT_V1_NOISE, KINECT_V1, 1.2)
    rng = np.random.default_rng(seed)
    from perception.prst import convex_polygon
    hull = convex_polygon(p2)
    # rough corners: the hull vertices nearest the true corners' directions
    c = np.array([hull[np.argmax(hull @ (v / np.linalg.norm(v)))] for v in
                  poly @ np.array([[np.cos(np.deg2rad(10 * seed)), 0], [0, 1.0]])])
    c = c[np.argsort(np.arctan2(c[:, 1], c[:, 0]))] + rng.normal(0, 0.001, (4, 2))
    for margins in (None, (np.full(4, 0.004), np.full(4, 0.006))):
        fits = _fit_sides(p2, c, np.roll(c, -1, 0), nz, margins)
        for i, f in enumerate(fits):
            mg = None if margins is None else (margins[0][i], margins[1][i])
            point, d, n = _reference_fit_side(p2, c[i], c[(i + 1) % 4], nz, mg)
            assert f["n"] == n
            np.testing.assert_allclose(f["dir"], d, atol=1e-9)
            np.testing.assert_allclose(f["point"] + ((point - f["point"]) @ d) * d, point,
                                       atol=1e-9)


def test_point_spacing_is_the_median_nearest_neighbour_distance():
    from scipy.spatial import cKDTree
    from perception.fep import point_spacing
    rng = np.random.default_rng(2)
    g = np.mgrid[0:30, 0:20].reshape(2, -1).T * np.array([0.002, 0.003])
    assert point_spacing(g) == pytest.approx(0.002)
    p = g + rng.normal(0, 0.0002, g.shape)                # fewer points than the sample: exact
    d, _ = cKDTree(p).query(p, k=2)
    assert point_spacing(p) == pytest.approx(float(np.median(d[:, 1])))
    big = np.mgrid[0:120, 0:90].reshape(2, -1).T * 0.002 + rng.normal(0, 0.0002, (10800, 2))
    d, _ = cKDTree(big).query(big, k=2)
    assert point_spacing(big) == pytest.approx(float(np.median(d[:, 1])), rel=0.03)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("row", [0, 5, 899])
def test_point_spacing_of_non_finite_points_raises(bad, row):
    """A NaN or infinite coordinate (first, inside, last row; either column) is a
    ParameterError, as the k-d tree's ValueError was before the compiled search."""
    from perception.fep import point_spacing
    g = np.mgrid[0:30, 0:30].reshape(2, -1).T / 29.0
    for col in (0, 1):
        p = g.copy()
        p[row, col] = bad
        with pytest.raises(ParameterError, match="finite"):
            point_spacing(p)
        with pytest.raises(ParameterError, match="finite"):
            point_spacing(p, 0.03)


def test_point_spacing_of_mostly_duplicated_points_is_the_distinct_points():
    """Where more than half of the samples duplicate another point (median 0), the
    spacing is that of the distinct points (was 0, floored to 1e-9 m by the outline):
    a grid with every point twice or thrice, in raster order or shuffled, and with 70 %
    of its points repeated; all points identical: 1e-9 m, as for one point.  Faces with
    fewer duplicates keep their (exact) median."""
    from perception.fep import point_spacing
    rng = np.random.default_rng(9)
    for shape in ((30, 20), (80, 60)):
        g = np.mgrid[0:shape[0], 0:shape[1]].reshape(2, -1).T * np.array([0.002, 0.003])
        want = point_spacing(g)
        assert want == pytest.approx(0.002)
        for rep in (2, 3):
            assert point_spacing(np.repeat(g, rep, axis=0)) == want
            assert point_spacing(rng.permutation(np.repeat(g, rep, axis=0))) == want
        some = np.concatenate([g, g[rng.random(len(g)) < 0.7]])
        assert point_spacing(some) == point_spacing(np.unique(some, axis=0))
    assert point_spacing(np.zeros((40, 2))) == 1e-9
    few = np.concatenate([g, g[:100]])                     # 100 of 4900 doubled: the median
    assert point_spacing(few) == pytest.approx(0.002)


def test_grid_search_of_non_finite_points_fails():
    """side_kernels.nn_grid on points with a NaN or infinite coordinate returns its
    failure value (no cell key from floor(NaN): an out-of-range write)."""
    from perception.side_kernels import nn_grid
    g = np.mgrid[0:30, 0:30].reshape(2, -1).T / 29.0
    d, ok = nn_grid(np.ascontiguousarray(g), 1, len(g), 0.05)
    assert ok and len(d) == len(g)
    for bad in (np.nan, np.inf):
        for row, col in ((0, 0), (5, 1), (899, 0)):
            p = g.copy()
            p[row, col] = bad
            d, ok = nn_grid(p, 1, len(p), 0.05)
            assert not ok and len(d) == 0


def test_point_spacing_bounded_search_equals_the_unbounded_median():
    """point_spacing bounds its k-d tree search by the sample's distances to its array
    neighbours: the median is exactly that of the unbounded search, for points in raster
    order, shuffled (loose bounds), with duplicates (zero distances; a median of 0: the
    distinct points') and small sets."""
    from scipy.spatial import cKDTree
    from perception.fep import _SPACING_QUERIES, point_spacing
    rng = np.random.default_rng(11)

    def reference(p):
        stride = max(1, len(p) // _SPACING_QUERIES)
        d, _ = cKDTree(p).query(p[::stride], k=2)
        med = float(np.median(d[:, 1]))
        return med if med > 0 else reference(np.unique(p, axis=0))

    grid = np.mgrid[0:150, 0:70].reshape(2, -1).T * 0.0015
    cases = [grid + rng.normal(0, 0.0003, grid.shape),              # raster order, 10500 points
             rng.permutation(grid + rng.normal(0, 0.0003, grid.shape)),   # any order
             np.repeat(grid[:3000], 2, axis=0),                      # every point twice
             grid[:4001] + rng.normal(0, 0.0001, (4001, 2)),        # odd sample count
             rng.uniform(0, 0.1, size=(7, 2)), grid[:2]]
    for p in cases:
        assert point_spacing(p) == reference(p)


def test_point_spacing_first_search_to_a_share_of_the_bound_keeps_the_median(monkeypatch):
    """point_spacing searches to 0.6 of its bound first: where the array neighbours lie
    two or three spacings away (rows of a tilted face along the array, noise) that search
    decides the median, elsewhere the full search follows; both give the unbounded
    search's median exactly."""
    from scipy.spatial import cKDTree
    import perception.fep as fep
    rng = np.random.default_rng(12)
    calls = []
    real = fep._nn_grid

    def counting(p2, stride, nq, bound):
        calls.append(bound)
        return real(p2, stride, nq, bound)

    monkeypatch.setattr(fep, "_nn_grid", counting)

    def reference(p):
        stride = max(1, len(p) // fep._SPACING_QUERIES)
        d, _ = cKDTree(p).query(p[::stride], k=2)
        return float(np.median(d[:, 1]))

    firsts = []
    for sx in (1.0, 2.0, 3.0, 4.0):                   # the array step sx spacings long
        for sigma in (0.0, 0.2, 0.5):
            g = np.mgrid[0:60, 0:90].reshape(2, -1).T * np.array([0.001, 0.001 * sx])
            p = g + rng.normal(0, 0.001 * sigma, g.shape)
            calls.clear()
            assert fep.point_spacing(p) == reference(p)
            firsts.append(len(calls) == 1)
    assert any(firsts) and not all(firsts)            # both paths taken


def test_outer_points_with_an_inner_polygon_are_the_octagon_path_ones():
    """_outer_points prunes the band test by a polygon inside the hull (points on the hull's
    boundary, as the FEP corners are): the same boundary points as the octagon path, for
    noisy rectangles, a hexagon and a disc, narrow and wide bands."""
    from types import SimpleNamespace
    from perception.fep import _outer_points
    from perception.prst import convex_polygon, radial_profile
    rng = np.random.default_rng(3)
    shapes = [np.mgrid[-0.1:0.1:0.0015, -0.04:0.04:0.0015].reshape(2, -1).T,
              np.mgrid[-0.06:0.06:0.002, -0.06:0.06:0.002].reshape(2, -1).T]
    ang = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    g = np.mgrid[-0.1:0.1:0.002, -0.1:0.1:0.002].reshape(2, -1).T
    hexagon = np.c_[np.cos(ang), np.sin(ang)] * 0.09
    e = np.roll(hexagon, -1, axis=0) - hexagon
    inside = ((g - hexagon[:, None, :])[..., 0] * e[:, None, 1]
              - (g - hexagon[:, None, :])[..., 1] * e[:, None, 0] <= 0).all(axis=0)
    shapes += [g[inside], g[np.hypot(g[:, 0], g[:, 1]) < 0.08]]
    for pts in shapes:
        p = pts + rng.normal(0, 0.0006, pts.shape)
        p = p - p.mean(axis=0)
        hull = convex_polygon(p)
        for n_inner in (3, 4, 7):
            th = np.sort(rng.uniform(0, 2 * np.pi, n_inner))
            inner = np.c_[np.cos(th), np.sin(th)] * radial_profile(hull, th, np.zeros(2))[:, None]
            for band in (0.004, 0.012, 0.03):
                nz = SimpleNamespace(band_m=band, spacing_max_m=0.002)
                ref = _outer_points(p, hull, nz)
                got = _outer_points(p, hull, nz, inner)
                assert len(ref) > 12 and np.array_equal(got, ref)


def test_boundary_band_equals_the_all_edges_reference():
    """boundary_band (one buffered pass per edge) keeps exactly the points whose largest
    signed distance over the edge lines, computed for all edges at once, is >= -width;
    points inside, on and outside hulls of 3 to 40 edges."""
    from perception.fep import boundary_band
    from perception.prst import convex_polygon
    rng = np.random.default_rng(5)
    for n_edges in (3, 4, 8, 40):
        ang = np.sort(rng.uniform(0, 2 * np.pi, n_edges))
        poly = convex_polygon(np.c_[np.cos(ang), np.sin(ang)] * 0.1)
        pts = rng.uniform(-0.12, 0.12, size=(3000, 2))
        for width in (0.0, 0.005, 0.03):
            e = np.roll(poly, -1, axis=0) - poly
            n = np.stack([e[:, 1], -e[:, 0]], axis=1)
            n = n / np.linalg.norm(n, axis=1)[:, None]
            off = np.einsum("ij,ij->i", n, poly)
            ref = (pts[:, :1] * n[:, 0] + pts[:, 1:] * n[:, 1] - off).max(axis=1) >= -width
            got = boundary_band(pts, poly, width)
            assert got.dtype == bool and np.array_equal(got, ref)
            assert got.any()
        assert not boundary_band(pts, poly, 0.0).all()      # the inside is left out


def test_point_spacing_grid_distances_are_the_k_d_trees():
    """_nn_grid (point_spacing's bounded search) gives each sample's nearest-neighbour
    distance bit for bit as the k-d tree does wherever it is within the bound, and only
    values above the bound elsewhere; raster-ordered, shuffled, rounded (ties and
    duplicates) and two-cluster point sets; None (the k-d tree fallback) for a bound far
    above the spacing."""
    from scipy.spatial import cKDTree
    from perception.fep import _nn_grid
    rng = np.random.default_rng(23)
    grid = np.mgrid[0:90, 0:60].reshape(2, -1).T * 0.0017
    sets = [grid + rng.normal(0, 0.0003, grid.shape), rng.permutation(grid),
            np.round(grid * [1.0, 0.7] + 0.3, 4), np.repeat(grid[:1500], 2, axis=0),
            np.concatenate([grid[:2000], grid[:2000] + [0.2, 0.0]])]
    checked = 0
    for p in sets:
        stride = max(1, len(p) // 2000)
        q = p[::stride]
        ref = cKDTree(p).query(q, k=2)[0][:, 1]
        for bound in (0.0012, 0.0017, 0.0025):
            d = _nn_grid(p, stride, len(q), bound)
            assert d is not None and d.shape == ref.shape
            inb = ref <= bound
            assert np.array_equal(d[inb], ref[inb])
            assert np.all(d[~inb] > bound)
            checked += int(inb.sum())
    assert checked > 20000
    assert _nn_grid(grid, 1, len(grid), 0.5) is None           # crowded: the tree's job
    far = np.concatenate([grid, grid + 3.0])
    assert _nn_grid(far, 2, len(far[::2]), 0.0017) is None     # too many cells: the tree's


def test_top_per_bin_is_the_first_of_each_bin_of_the_lexsort():
    """The reference forms' _top_per_bin (the outermost point per bin of _outer_points and
    _side_residual before their kernels, which are compared with it) picks,
    bins ascending, the index the lexsort by (bin, -value) puts first in each bin: the
    largest value, the first index on ties (rounded values, +0 and -0), for few and many
    points and bins beyond 2^16."""
    from tests._reference import _top_per_bin
    rng = np.random.default_rng(4)
    for t in range(300):
        n = int(rng.integers(0, 4000))
        b = rng.integers(0, 70000 if t % 10 == 0 else int(rng.integers(1, 500)), n)
        v = rng.normal(size=n)
        if t % 3 == 0:
            v = np.round(v, 1)
        if t % 4 == 0:
            v[rng.random(n) < 0.3] = 0.0
            v[rng.random(n) < 0.2] = -0.0
        order = np.lexsort((-v, b))
        first = np.ones(n, bool)
        first[1:] = b[order][1:] != b[order][:-1]
        assert np.array_equal(_top_per_bin(b, v), order[first])


def _peaks_prom_reference(x, prominence):
    """The per-peak loop of _find_peaks_prom before its vectorisation (scipy.signal's
    definition of prominence): the bases by np.nonzero per peak."""
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    dx = np.diff(x)
    up = np.nonzero(dx > 0)[0]
    nz = np.nonzero(dx)[0]
    j = np.searchsorted(nz, up + 1)
    ok = j < len(nz)
    up, j = up[ok], j[ok]
    nxt = nz[j]
    fall = dx[nxt] < 0
    peaks = (up[fall] + 1 + nxt[fall]) // 2
    prom = np.empty(len(peaks))
    for k, p in enumerate(peaks):
        v = x[p]
        hl = np.nonzero(x[:p] > v)[0]
        lo = hl[-1] + 1 if len(hl) else 0
        hr = np.nonzero(x[p + 1:] > v)[0]
        hi = p + 1 + hr[0] if len(hr) else n
        prom[k] = v - max(x[lo:p + 1].min(), x[p:hi].min())
    keep = prom >= prominence
    return peaks[keep], prom[keep]


def test_peak_prominences_equal_the_per_peak_loop():
    """_find_peaks_prom (comparisons for the plateaus, only the window's peaks scored)
    gives the first per-peak loop's peaks and prominences bit for bit on finite input:
    noise, rounded noise (plateaus, equal peaks), random walks, lengths 3..3000 and
    powers of two, with and without a window."""
    rng = np.random.default_rng(11)
    for t in range(600):
        n = int(rng.integers(3, 3000)) if t % 7 else int(2 ** rng.integers(2, 12))
        kind = t % 3
        x = rng.normal(size=n) if kind == 0 else np.round(rng.normal(size=n) * 2) if kind == 1 \
            else np.cumsum(rng.normal(size=n))
        pr = float(rng.uniform(0, 2)) if t % 5 else 0.0
        _assert_peaks_are(x, pr, *_peaks_prom_reference(x, pr))


def _assert_peaks_are(x, pr, ref_i, ref_p):
    """_find_peaks_prom(x, pr) gives the peaks ``ref_i`` and prominences ``ref_p`` bit for
    bit, and with the window (n // 3, 2 n // 3) exactly those inside it."""
    from perception.fep import _find_peaks_prom
    got_i, got_p = _find_peaks_prom(x, pr)
    assert np.array_equal(got_i, ref_i) and np.array_equal(got_p, ref_p)
    w = (len(x) // 3, 2 * len(x) // 3)
    wi, wp = _find_peaks_prom(x, pr, w)
    sel = (ref_i >= w[0]) & (ref_i < w[1])
    assert np.array_equal(wi, ref_i[sel]) and np.array_equal(wp, ref_p[sel])


def test_peak_prominences_equal_scipy_with_nan_and_inf():
    """On input with NaN and +-inf samples (which outline_face's profiles never hold)
    _find_peaks_prom gives scipy.signal.find_peaks' peaks and prominences: a NaN is a
    wall for the bases, +inf plateaus are peaks; with and without a window."""
    from scipy.signal import find_peaks
    from perception.fep import _find_peaks_prom
    rng = np.random.default_rng(29)
    nonfinite = 0
    for t in range(750):
        n = int(rng.integers(3, 400))
        kind = t % 3
        x = rng.normal(size=n) if kind == 0 else np.round(rng.normal(size=n) * 2) if kind == 1 \
            else np.cumsum(rng.normal(size=n))
        x[rng.random(n) < rng.uniform(0.0, 0.2)] = np.nan
        if t % 4 < 2:
            x[rng.random(n) < 0.05] = np.inf if t % 4 == 0 else -np.inf
        nonfinite += int(not np.isfinite(x).all())
        pr = float(rng.uniform(0, 2)) if t % 5 else 0.0
        with np.errstate(invalid="ignore"):
            ref_i, props = find_peaks(x, prominence=pr)
        _assert_peaks_are(x, pr, ref_i, props["prominences"])
    assert nonfinite > 600
    x = np.array([0, np.inf, np.inf, 1.0, np.nan, 1.0, 3.0, 2.0, np.nan, 0.0, 5.0, 4.0])
    i, p = _find_peaks_prom(x, 0.0)              # the NaNs end the bases of 3 and 5
    assert i.tolist() == [1, 6, 10] and p.tolist() == [np.inf, 1.0, 1.0]


def test_point_spacing_hint_keeps_the_median(monkeypatch):
    """A spacing hint (the first search's reach) below, at, above the median and beyond the
    array neighbours' bound, or NaN, leaves point_spacing's median the unbounded search's;
    a hint at or above the bound searches once."""
    from scipy.spatial import cKDTree
    import perception.fep as fep
    rng = np.random.default_rng(13)
    calls = []
    real = fep._nn_grid
    monkeypatch.setattr(fep, "_nn_grid", lambda *a: calls.append(a[3]) or real(*a))
    for sx, sigma in ((1.0, 0.0), (2.0, 0.3), (3.0, 0.5)):
        g = np.mgrid[0:60, 0:90].reshape(2, -1).T * np.array([0.001, 0.001 * sx])
        p = g + rng.normal(0, 0.001 * sigma, g.shape)
        stride = max(1, len(p) // fep._SPACING_QUERIES)
        ref = float(np.median(cKDTree(p).query(p[::stride], k=2)[0][:, 1]))
        for hint in (0.3 * ref, ref, 1.2 * ref, 10.0 * ref, float("nan"), None):
            calls.clear()
            assert fep.point_spacing(p, hint) == ref
            if hint is not None and hint >= 10.0 * ref:
                assert len(calls) == 1


def test_lattice_spacing_is_the_nearest_neighbour_spacing_of_a_noise_free_face():
    """The camera model's spacing (shortest step between neighbouring pixels' plane points)
    agrees with the measured median nearest-neighbour distance of noise-free rendered
    faces seen up to 60 degrees off the ray (within 5 %)."""
    from perception.fep import _lattice_spacing, point_spacing, to_plane
    from perception.segment import segment_depth
    from perception.synth import SynthObject, render_scene
    checked = 0
    for yaw, dist in ((10.0, 1.0), (35.0, 1.3)):
        sc = render_scene([SynthObject("box", (0.3, 0.2, 0.1), yaw_deg=yaw)], distance_m=dist,
                          noise="none", seed=0)
        seg = segment_depth(sc.cloud(), sc.intrinsics)
        for f in (f for o in seg.objects for f in o.faces if f.outline is not None):
            n = f.plane.normal / np.linalg.norm(f.plane.normal)
            c = f.outline.origin_m
            if abs(n @ c) / np.linalg.norm(c) < 0.5:
                continue
            nn = point_spacing(to_plane(f.points_m, c, f.outline.axes))
            assert _lattice_spacing(n, c, sc.intrinsics) == pytest.approx(nn, rel=0.05)
            checked += 1
    assert checked >= 3


def _noisy_faces(rng):
    """Plane point sets: noisy rectangle, square, hexagon and disc lattices, centred."""
    g = np.mgrid[-0.1:0.1:0.002, -0.1:0.1:0.002].reshape(2, -1).T
    ang = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    hexagon = np.c_[np.cos(ang), np.sin(ang)] * 0.09
    e = np.roll(hexagon, -1, axis=0) - hexagon
    inside = ((g - hexagon[:, None, :])[..., 0] * e[:, None, 1]
              - (g - hexagon[:, None, :])[..., 1] * e[:, None, 0] <= 0).all(axis=0)
    shapes = [np.mgrid[-0.1:0.1:0.0015, -0.04:0.04:0.0015].reshape(2, -1).T,
              np.mgrid[-0.06:0.06:0.002, -0.06:0.06:0.002].reshape(2, -1).T,
              g[inside], g[np.hypot(g[:, 0], g[:, 1]) < 0.08]]
    out = []
    for pts in shapes:
        p = pts + rng.normal(0, 0.0006, pts.shape)
        out.append(p - p.mean(axis=0))
    return out


def test_edge_excess_kernel_equals_the_numpy_form_bit_for_bit():
    """_edge_excess (compiled) gives the numpy form's distances bit for bit: polygons of
    3 to 40 edges, with repeated vertices (zero-length edges left out), a polygon of
    coincident vertices (no edges: -inf), no points, one point."""
    from _reference import edge_excess_ref
    from perception.fep import _edge_excess
    from perception.prst import convex_polygon
    rng = np.random.default_rng(12)
    for trial in range(200):
        pts = rng.normal(size=(int(rng.integers(0, 300)), 2)) * 10.0 ** rng.uniform(-3, 1)
        poly = convex_polygon(rng.normal(size=(int(rng.integers(3, 40)), 2)))
        if trial % 3 == 0:
            poly = np.repeat(poly, 2, axis=0)                 # zero-length edges
        got, ref = _edge_excess(pts, poly), edge_excess_ref(pts, poly)
        assert got.shape == ref.shape and np.array_equal(got, ref)
    same = np.zeros((4, 2))
    assert np.array_equal(_edge_excess(np.ones((2, 2)), same), np.full(2, -np.inf))
    assert _edge_excess(np.ones((1, 2)), np.eye(2)[[0, 1, 1]]).shape == (1,)


def test_outer_points_and_disc_test_equal_the_numpy_forms():
    """The compiled band, bins and disc residuals: _outer_points picks the numpy form's
    points bit for bit (with and without an inner polygon), and _disc_fits_better (its
    circle fit by normal equations, the numpy form's by lstsq) makes the same choice,
    for rectangles, a hexagon and a disc with their FEP corners."""
    from types import SimpleNamespace
    from _reference import disc_fits_better_ref, outer_points_ref
    from perception.fep import _disc_fits_better, _edge_excess, _outer_points
    from perception.prst import convex_polygon, radial_profile
    rng = np.random.default_rng(31)
    n_disc = 0
    for p in _noisy_faces(rng):
        hull = convex_polygon(p)
        for n_inner in (3, 4, 6, 9):
            th = np.sort(rng.uniform(0, 2 * np.pi, n_inner))
            inner = np.c_[np.cos(th), np.sin(th)] * radial_profile(hull, th, np.zeros(2))[:, None]
            ex = _edge_excess(p, inner)
            for band in (0.004, 0.012, 0.03):
                nz = SimpleNamespace(band_m=band, spacing_max_m=0.002)
                for args in ((), (inner,), (inner, ex)):
                    assert np.array_equal(_outer_points(p, hull, nz, *args),
                                          outer_points_ref(p, hull, nz, *args))
                got = _disc_fits_better(p, hull, inner, nz, inner, ex)
                assert got == disc_fits_better_ref(p, hull, inner, nz, inner, ex)
                n_disc += got
    assert n_disc > 0                                   # the disc's polygons lose


def test_disc_residuals_kernel_is_the_lstsq_fit():
    """disc_residuals' polygon and circle RMS (normal equations) agree with the numpy form
    (lstsq) to 1e-9 relative, on noisy arcs and polygons' boundary points."""
    import math
    from perception.fep_kernels import disc_residuals
    rng = np.random.default_rng(2)
    for trial in range(100):
        n = int(rng.integers(12, 400))
        t = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(0.02, 0.5)
        q = np.c_[np.cos(t), np.sin(t)] * rad * (1 + rng.normal(0, 0.01 * (trial % 4), n))[:, None]
        q += rng.normal(0, 0.01, 2)
        k = int(rng.integers(3, 9))
        a = np.sort(rng.uniform(0, 2 * np.pi, k))
        corners = np.c_[np.cos(a), np.sin(a)] * rad
        e = np.roll(corners, -1, axis=0) - corners
        nn = np.stack([e[:, 1], -e[:, 0]], axis=1)
        nn /= np.maximum(np.linalg.norm(nn, axis=1), 1e-15)[:, None]
        d_poly = (q @ nn.T - np.einsum("ij,ij->i", nn, corners)[None, :]).max(axis=1)
        sol = np.linalg.lstsq(np.c_[2 * q, np.ones(n)], (q ** 2).sum(axis=1), rcond=None)[0]
        d_circ = np.hypot(*(q - sol[:2]).T) - math.sqrt(max(sol[2] + sol[:2] @ sol[:2], 0.0))
        rp, rc = disc_residuals(q, corners)
        assert rp == pytest.approx(np.sqrt(np.mean((d_poly - d_poly.mean()) ** 2)), rel=1e-9)
        assert rc == pytest.approx(np.sqrt(np.mean(d_circ ** 2)), rel=1e-9, abs=1e-15)


def test_corner_peaks_kernel_equals_the_numpy_form_bit_for_bit():
    """_corner_peaks' compiled windows and thinning give the numpy form's candidates and
    strengths bit for bit: hulls of 3 to 30 vertices, thin ones, noisy lattice faces, a
    circle, windows from a thousandth to half the mean radius (the quarter-perimeter cap)."""
    from _reference import corner_peaks_ref
    from perception.fep import _corner_peaks, _fep_grid
    from perception.prst import convex_polygon, polygon_centroid, radial_profile
    rng = np.random.default_rng(3)
    polys = [convex_polygon(p) for p in _noisy_faces(rng)]
    ang = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    polys.append(np.c_[np.cos(ang), np.sin(ang)] * 0.05)
    for _ in range(150):
        a = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 30))))
        polys.append(convex_polygon(np.c_[np.cos(a), np.sin(a) * rng.uniform(0.05, 1)]
                                    * rng.uniform(0.01, 1)))
    for n_angles in (720, 361):
        theta = _fep_grid(n_angles)[1]
        for poly in polys:
            r = radial_profile(poly - polygon_centroid(poly), theta, np.zeros(2))
            for w in rng.uniform(0.001, 0.5, 2) * r.mean():
                got, ref = _corner_peaks(theta, r, w), corner_peaks_ref(theta, r, w)
                assert all(g.dtype == f.dtype and np.array_equal(g, f) for g, f in zip(got, ref))


def test_hull_candidate_kernels_equal_the_numpy_forms():
    """_octagon_indices and _hull_candidates (compiled) pick the numpy forms' points bit
    for bit: noisy faces, random clouds, rounded ones (ties among the extremes), a
    collinear set and a single repeated point."""
    from _reference import hull_candidates_ref, octagon_indices_ref
    from perception.fep import _hull_candidates, _octagon_indices
    rng = np.random.default_rng(17)
    sets = _noisy_faces(rng)
    for _ in range(100):
        p = rng.normal(size=(int(rng.integers(1, 3000)), 2)) * rng.uniform(0.01, 1, 2)
        sets += [p, np.round(p, 1)]
    sets += [np.c_[np.linspace(0, 1, 100), np.linspace(0, 2, 100)], np.ones((100, 2))]
    for p in sets:
        assert np.array_equal(_octagon_indices(p), octagon_indices_ref(p))
        assert np.array_equal(_hull_candidates(p), hull_candidates_ref(p))


def test_extrema_geometry_and_sigma_kernels_equal_the_numpy_forms():
    """The compiled FEP extrema (3+ corners), corner intersections, hull test, relative
    radius spread and side uncertainties give the numpy forms' values bit for bit (the
    hull test, a decision, the same verdicts): random profiles and corner sets (corners
    next to each other, at the ends of the grid), random side lines (parallel ones too)."""
    from _reference import corners_of_ref, extrema_ref, near_hull_ref, side_sigmas_ref
    from perception.fep import _corners_of, _extrema, _near_hull
    from perception.fep_kernels import rel_std, side_sigmas
    from perception.prst import convex_polygon
    rng = np.random.default_rng(23)
    for trial in range(300):
        m = int(rng.choice([36, 361, 720]))
        r = rng.uniform(0.05, 0.1, m)
        rs = np.round(r, 2 + trial % 3)                  # ties among the smoothed values
        ci = rng.choice(m, size=int(rng.integers(3, 9)), replace=False)
        if trial % 7 == 0:
            ci[:2] = [0, m - 1]
        got, ref = _extrema(r, rs, ci, 0.001), extrema_ref(r, rs, ci, 0.001)
        assert all(g.dtype == f.dtype and np.array_equal(g, f) for g, f in zip(got, ref))
        assert rel_std(r, r.mean()) == float(r.std() / r.mean())
        k = int(rng.integers(3, 9))
        dirs = rng.normal(size=(k, 2))
        dirs /= np.linalg.norm(dirs, axis=1)[:, None]
        if trial % 5 == 0:
            dirs[1] = dirs[0]                            # parallel neighbours
        fits = [dict(point=rng.normal(size=2), dir=dd) for dd in dirs]
        assert np.array_equal(_corners_of(fits), corners_of_ref(fits))
        hull = convex_polygon(rng.normal(size=(20, 2)))
        corners = rng.normal(size=(k, 2)) * 0.5
        for tol in (0.0, 0.1, 1.0):
            assert _near_hull(corners, hull, tol) == near_hull_ref(corners, hull, tol)
        args = (rng.uniform(20, 160, k), rng.uniform(0.01, 1, k), rng.integers(0, 300, k),
                rng.uniform(1e-7, 1e-5, k), rng.uniform(0.01, 1, k), float(rng.uniform(1e-4, 1e-3)))
        for g, f in zip(side_sigmas(*args), side_sigmas_ref(*args)):
            assert np.array_equal(g, f)


def test_prst_axes_in_one_call_equal_the_per_vector_directions():
    """_prst's diagonal and side-bisector axes (one arctan2 call over all vectors) are the
    per-vector directions bit for bit, for convex polygons of 3 to 12 corners."""
    from _reference import prst_axes_ref
    from perception.fep import _prst
    from perception.prst import convex_polygon
    rng = np.random.default_rng(41)
    for trial in range(200):
        a = np.sort(rng.uniform(0, 2 * np.pi, 3 + trial % 10))
        corners = convex_polygon(np.c_[np.cos(a), np.sin(a) * rng.uniform(0.1, 1)] * 0.1)
        scores, _ = _prst(corners, 0.001)
        diag, bis = prst_axes_ref(corners)
        assert scores["diagonal_axes_deg"] == diag and scores["side_bisector_axes_deg"] == bis


def test_small_geometry_kernels_equal_the_numpy_forms():
    """Interior angles, the FEP corner points and a polygon's perimeter (compiled) are the
    numpy forms' values bit for bit: random directions and profiles, 3 to 300 vertices."""
    from _reference import interior_angles_ref, perimeter_ref, profile_points_ref
    from perception.fep import _fep_grid, _interior_angles
    from perception.fep_kernels import perimeter, profile_points
    rng = np.random.default_rng(43)
    theta = _fep_grid(720)[1]
    for trial in range(300):
        k = int(rng.integers(3, 12))
        dirs = rng.normal(size=(k, 2))
        dirs /= np.linalg.norm(dirs, axis=1)[:, None]
        fits = [dict(dir=dd) for dd in dirs]
        assert np.array_equal(_interior_angles(fits), interior_angles_ref(fits))
        r = rng.uniform(0.01, 1.0, 720)
        ci = np.sort(rng.choice(720, size=k, replace=False))
        assert np.array_equal(profile_points(r, theta, ci), profile_points_ref(r, theta, ci))
        poly = rng.normal(size=(int(rng.integers(3, 300)), 2))
        assert perimeter(poly) == perimeter_ref(poly)


def test_selection_and_sorting_kernels_equal_numpy():
    """The written-out selection median (plane_spread, outer bins) and the stable merge and
    insertion argsorts of fep_kernels give np.median's values and np.argsort(kind="stable")'s
    orders: all lengths to 300 and larger, ties, constant arrays; the input is not changed."""
    from perception.fep_kernels import _insertion_argsort, median, plane_spread
    from perception.numeric_kernels import stable_argsort
    rng = np.random.default_rng(0)
    for n in list(range(1, 300)) + [1000, 1001, 9596]:
        for t in range(4):
            x = rng.standard_normal(n) * 10.0 ** rng.uniform(-5, 5)
            if t == 1:
                x = np.round(x, 0)
            elif t == 2:
                x = np.full(n, 1.5)
            x0 = x.copy()
            assert median(x) == np.median(x) and np.array_equal(x, x0)
            z, dev, md = plane_spread(x, x[::-1].copy(), True)
            assert z == np.median(x) and md == np.median(np.abs(x[::-1] - np.median(x)))
            key = rng.integers(0, 5, n).astype(np.float64) if t == 3 else x
            assert np.array_equal(stable_argsort(key), np.argsort(key, kind="stable"))
            if n < 40:
                assert np.array_equal(_insertion_argsort(key), np.argsort(key, kind="stable"))
