"""perception.side_kernels (fep's point spacing, side refits and side residuals, compiled)
against the numpy forms they replaced (tests/_reference.py), bit for bit.

The kernels reproduce numpy's sums down to OpenBLAS's ``dgemv_t`` and ``ddot`` lanes behind
``mi @ sel`` and ``q @ d`` -- on this machine's kernels (numpy's OpenBLAS picks them by
CPU); :func:`_blas_sums_as_here` probes that, and where numpy's BLAS sums otherwise the
comparisons fall back to a relative 1e-12 (the kernels' own results do not change).
"""
import functools
import os
import subprocess
import sys
import textwrap

import numpy as np
from hypothesis import given, settings, strategies as st

import perception.fep as fep
from perception import side_kernels as sk
from perception.numeric_kernels import add_reduce
from perception.camera import KINECT_V1
from perception.sensor import KINECT_V1_NOISE, _sigma_z_scalar
from tests import _reference as ref
from tests.test_fep import RECT, RHOMBOID, RHOMBUS, SQUARE, kinect_face, ngon


@functools.lru_cache(maxsize=1)
def _blas_sums_as_here() -> bool:
    """Does numpy's BLAS sum ``mi @ sel``, ``q @ d`` and a column's ``x @ x`` as the kernels do?

    The side kernels' sums are all written out (side_kernels, like fep_kernels, calls no
    ``np.dot``/``np.linalg`` of numba's, which would go through SciPy's OpenBLAS build
    rather than numpy's), so comparing these hand-written sums covers them; the shape
    kernels' probe (``tests/test_shape_kernels.py``) also checks numba's LAPACK calls."""
    rng = np.random.default_rng(7)
    out = np.empty(6)
    ok = True
    for n in (5, 37, 2049, 6147):
        a, s = rng.normal(0, 0.05, n), rng.normal(0, 0.01, n)
        sel = (rng.random(n) < 0.5).astype(np.float64)
        sk._moments(a, s, sel, out)
        ok &= np.array_equal(out, np.stack([np.ones(n), a, s, a * a, s * s, a * s]) @ sel)
        q, d = rng.normal(0, 0.03, (n, 2)), np.array([0.6, 0.8])
        want = q @ d
        ok &= all(sk._dot2(q[i, 0], q[i, 1], d[0], d[1]) == want[i] for i in range(n))
        x = q[:, 0]                                  # a strided column, as the residuals have
        ok &= sk._ddot(np.ascontiguousarray(x), np.ascontiguousarray(x)) == float(x @ x)
    return bool(ok)


def _same(a, b) -> bool:
    """Equal bit for bit (NaN where NaN), as arrays or scalars; within a relative 1e-12
    where numpy's BLAS sums in another order than this machine's (:func:`_blas_sums_as_here`)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        return False
    if _blas_sums_as_here():
        return bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))
    return bool(np.allclose(a, b, rtol=1e-12, atol=1e-15, equal_nan=True))


def _assert_fits_equal(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g.keys() == w.keys()
        assert g["n"] == w["n"] and isinstance(g["n"], int)
        for key in ("point", "dir", "band_pts", "perp_var", "fit_len"):
            assert _same(g[key], w[key]), key


def _assert_residuals_equal(band_pts, point, d, nz):
    got = fep._side_residual(band_pts, point, d, nz)
    want = ref.fep_side_residual(band_pts, point, d, nz)
    assert _same(got[0], want[0]) and got[1] == want[1]


def _captured_calls(monkeypatch, faces):
    """The arguments of every _fit_sides, _side_residual and point_spacing call that
    outline_face makes on ``faces`` ((points, plane) pairs)."""
    calls = {"_fit_sides": [], "_side_residual": [], "point_spacing": []}
    for name in calls:
        real = getattr(fep, name)

        def spy(*a, _real=real, _name=name, **k):
            calls[_name].append((a, k))
            return _real(*a, **k)
        monkeypatch.setattr(fep, name, spy)
    for pts, plane in faces:
        fep.outline_face(pts, plane, intrinsics=KINECT_V1)
        fep.outline_face(pts, plane)                   # the measured spacing (no hint)
    monkeypatch.undo()
    return calls


def test_outline_face_calls_give_the_numpy_forms_values(monkeypatch):
    """On the side fits, residuals and spacings outline_face asks for (Kinect faces: a
    rectangle, square, rhombus, rhomboid, hexagon and triangle, tilted and spun, near and
    far), the kernels give the numpy forms' values bit for bit."""
    faces = []
    for i, (shape, dist) in enumerate([(RECT, 1.2), (SQUARE, 0.8), (RHOMBUS, 1.5),
                                       (RHOMBOID, 1.0), (ngon(6, 0.07), 1.3),
                                       (ngon(3, 0.08, 0.3), 0.9)]):
        pts, plane, _ = kinect_face(shape, dist, tilt_deg=10 + 8 * i, yaw_deg=-15 + 7 * i,
                                    spin_deg=13 * i, seed=i)
        faces.append((pts, plane))
    calls = _captured_calls(monkeypatch, faces)
    assert len(calls["_fit_sides"]) >= 10 and len(calls["_side_residual"]) >= 30
    for a, k in calls["_fit_sides"]:
        _assert_fits_equal(fep._fit_sides(*a, **k), ref.fep_fit_sides(*a, **k))
    for a, k in calls["_side_residual"]:
        _assert_residuals_equal(*a, **k)
    for a, k in calls["point_spacing"]:
        assert fep.point_spacing(*a, **k) == ref.fep_point_spacing(*a, **k)


def _noise(spacing=0.002, sigma=0.0005):
    nz = fep._Noise.__new__(fep._Noise)
    nz.spacing_m = spacing
    nz.spacing_max_m = spacing * 1.2
    nz.sigma_m = sigma
    nz.quant_m = nz.spacing_max_m / np.sqrt(12.0)
    nz.band_m = 3.0 * nz.spacing_max_m + 3.0 * sigma
    return nz


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(3, 8), n=st.integers(0, 4000),
       spacing=st.sampled_from([0.001, 0.002, 0.004]), rounded=st.booleans(),
       margins=st.booleans())
def test_side_refits_equal_the_numpy_form(seed, k, n, spacing, rounded, margins):
    """_fit_sides on random faces (jittered points filling a random convex k-gon, rounded
    to a grid for ties and duplicates, or not), rough corners and margins, equals the
    numpy form: lines, band points, counts and lengths, bit for bit."""
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    ang[0] = 0.0
    poly = np.c_[np.cos(ang), np.sin(ang)] * rng.uniform(0.03, 0.12)
    pts = rng.uniform(-0.12, 0.12, (4 * n, 2))
    e = np.roll(poly, -1, 0) - poly
    inside = ((pts[:, None, :] - poly[None]) @ np.array([[0, -1], [1, 0.0]]) * e[None]).sum(2)
    pts = pts[(inside >= 0).all(1)][:n]
    if rounded:
        pts = np.round(pts / spacing) * spacing
    c = poly + rng.normal(0, spacing, poly.shape)
    nz = _noise(spacing, spacing / 4)
    mg = (rng.uniform(0, 0.01, k), rng.uniform(0, 0.01, k)) if margins else None
    _assert_fits_equal(fep._fit_sides(pts, c, np.roll(c, -1, 0), nz, mg),
                       ref.fep_fit_sides(pts, c, np.roll(c, -1, 0), nz, mg))


def test_side_refits_of_degenerate_inputs_equal_the_numpy_form():
    """No points, 1 to 3 points, all points identical, collinear points, a zero-length
    side (coincident corners) and 0-d margins: the numpy form's fits."""
    nz = _noise()
    c = RECT.copy()
    line = np.c_[np.linspace(-0.08, 0.08, 200), np.full(200, -0.0499)]
    cases = [np.zeros((0, 2)), RECT[:1] * 0.99, RECT[:3] * 0.99, np.tile([[0.0, -0.0495]], (50, 1)),
             line, np.concatenate([line, line])]
    for pts in cases:
        for corners in (c, np.array([c[0], c[0], c[2], c[3]])):
            for mg in (None, (np.float64(0.002), np.float64(0.003))):
                _assert_fits_equal(fep._fit_sides(pts, corners, np.roll(corners, -1, 0), nz, mg),
                                   ref.fep_fit_sides(pts, corners, np.roll(corners, -1, 0), nz, mg))


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(0, 3000),
       kind=st.sampled_from(["noise", "rounded", "collinear", "identical", "few"]))
def test_side_residuals_equal_the_numpy_form(seed, n, kind):
    """_side_residual on random bands (a noisy strip, rounded to a grid (ties of the
    outermost point), collinear, all one point, fewer than 3) equals the numpy form."""
    rng = np.random.default_rng(seed)
    nz = _noise(float(rng.uniform(0.0005, 0.004)))
    a = rng.uniform(-0.1, 0.1, n)
    s = rng.normal(0, 0.002, n)
    if kind == "rounded":
        s = np.round(s, 3)
        a = np.round(a, 3)
    elif kind == "collinear":
        s = np.zeros(n)
    elif kind == "identical":
        a, s = np.full(n, 0.01), np.full(n, -0.002)
    elif kind == "few":
        a, s = a[:3], s[:3]
    th = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(th), np.sin(th)])
    point = rng.normal(0, 0.05, 2)
    band = point + a[:, None] * d + s[:, None] * np.array([d[1], -d[0]])
    _assert_residuals_equal(band, point, d, nz)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(0, 600), nb=st.integers(1, 3000),
       levels=st.integers(1, 6))
def test_side_top_bin_tops_by_table_and_by_sort_agree(seed, n, nb, levels):
    """The outermost point per bin by a table of the bins and by a sort of the points
    (numeric_kernels.top_per_bin's two paths, which side_top takes) are the same indices,
    and lexsort's first per bin (ties of the outermost value on few levels)."""
    from perception.numeric_kernels import top_per_bin
    rng = np.random.default_rng(seed)
    b = rng.integers(0, nb, n).astype(np.int64)
    s = rng.integers(0, levels, n).astype(np.float64) * 0.001
    want = ref._top_per_bin(b, s)
    assert np.array_equal(top_per_bin(b, s, int(b.max()) + 1 if n else 0), want)   # table
    assert np.array_equal(top_per_bin(b, s, 4 * n + 65 + nb), want)                 # sort


def test_side_top_of_a_long_side_with_a_tiny_bin_width_needs_no_table_of_bins():
    """A 1000 m band with 1e-9 m bins (10^12 bins, a face of duplicated points' spacing
    floor) takes the sort: the same tops as the numpy form, no table of the bins."""
    rng = np.random.default_rng(3)
    a = np.repeat(rng.uniform(0, 1000.0, 300), 2)
    s = np.repeat(rng.normal(0, 0.002, 300), 2)
    band = np.ascontiguousarray(np.stack([a, s], axis=1))
    point, d = np.zeros(2), np.array([1.0, 0.0])
    pts, mu, *_ = sk.side_top(band, point, d, 1e-9)
    q = band - point
    b = np.floor((q @ d - (q @ d).min()) / 1e-9).astype(np.int64)
    top = ref._top_per_bin(b, q @ np.array([d[1], -d[0]]))
    assert np.array_equal(pts, np.stack([(q @ d)[top], (q @ np.array([d[1], -d[0]]))[top]], 1))
    _assert_residuals_equal(band, point, d, _noise(5e-10))


def test_outline_of_a_face_of_duplicated_points_is_fast_and_small():
    """A 1 m square face with every point twice (the measured spacing floors to 1e-9 m)
    outlines within a second of CPU under a 3 GB address-space limit (a table of
    2 x 10^8 bins per side needed 4 GB)."""
    code = textwrap.dedent("""
        import resource, time
        import numpy as np
        from perception.features import Plane
        from perception.fep import outline_face
        g = np.linspace(-0.5, 0.5, 60); X, Y = np.meshgrid(g, g)
        sq = np.c_[X.ravel(), Y.ravel(), np.ones(X.size)]
        pl = Plane(np.array([0, 0, -1.0]), 1.0, np.array([0, 0, 1.0]), 100, 0.0)
        outline_face(sq, pl)                                  # the kernels loaded
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
        t = time.process_time()
        o = outline_face(np.repeat(sq, 2, axis=0), pl)
        print(len(o.corners_2d), time.process_time() - t)
    """)
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    assert run.returncode == 0, run.stderr[-2000:]
    corners, cpu_s = run.stdout.split()
    assert int(corners) == 4 and float(cpu_s) < 1.0


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(2, 12000),
       order=st.sampled_from(["raster", "shuffled", "doubled", "rounded", "sparse"]),
       hint=st.sampled_from([None, 0.3, 1.0, 1.3, 10.0, float("nan")]))
def test_point_spacing_equals_the_numpy_form(seed, n, order, hint):
    """point_spacing (the bound, the grid searches and the median in kernels) equals the
    numpy form on lattices in raster order, shuffled, every point twice, rounded (many
    equal distances) and sparse (a loose bound), with hints below, at and above the
    spacing, far above it or NaN."""
    rng = np.random.default_rng(seed)
    cols = int(rng.integers(1, 150))
    g = np.stack(np.divmod(np.arange(n), cols), 1)[:, ::-1] * np.array([0.0015, 0.0015 * rng.uniform(1, 3)])
    p = g + rng.normal(0, 0.0003, g.shape)
    if order == "shuffled":
        p = rng.permutation(p)
    elif order == "doubled":
        p = np.repeat(p[: (n + 1) // 2], 2, axis=0)
    elif order == "rounded":
        p = np.round(g * 1000) / 1000
    elif order == "sparse":
        p = rng.uniform(0, 1.0, (n, 2))
    h = None if hint is None else hint * 0.0015
    assert fep.point_spacing(p, h) == ref.fep_point_spacing(p, h)


def test_point_spacing_of_degenerate_sets_equals_the_numpy_form():
    """Two or three points, all identical (1e-9 m, as one point), collinear, two far
    clusters (too many cells), a crowded bound: the numpy form's spacing."""
    line = np.c_[np.arange(500) * 0.002, np.zeros(500)]
    grid = np.mgrid[0:60, 0:40].reshape(2, -1).T * 0.002
    cases = [np.array([[0.0, 0.0], [0.003, 0.004]]), np.array([[0, 0], [1, 0], [0, 1.0]]),
             np.zeros((40, 2)), line, line[::-1], np.concatenate([grid, grid + 5.0]),
             np.concatenate([np.zeros((30, 2)), grid])]
    for p in cases:
        for hint in (None, 0.002, 0.5):
            assert fep.point_spacing(p, hint) == ref.fep_point_spacing(p, hint)


def test_grid_search_equals_the_numpy_form():
    """_nn_grid: the same None decisions (too many cells, too many candidates) as the
    numpy form, and the same distances wherever they are within the bound."""
    rng = np.random.default_rng(7)
    grid = np.mgrid[0:80, 0:50].reshape(2, -1).T * 0.0017
    sets = [grid + rng.normal(0, 0.0003, grid.shape), rng.permutation(grid),
            np.concatenate([grid, grid + 3.0]), np.repeat(grid[:1000], 2, axis=0)]
    for p in sets:
        stride = max(1, len(p) // 2000)
        nq = len(p[::stride])
        for bound in (0.0005, 0.0012, 0.0017, 0.003, 0.05, 0.5):
            got, want = fep._nn_grid(p, stride, nq, bound), ref.fep_nn_grid(p, stride, nq, bound)
            assert (got is None) == (want is None)
            if got is not None:
                inb = want <= bound
                assert np.array_equal(got[inb], want[inb]) and np.all(got[~inb] > bound)


def test_moment_sums_are_numpys_matrix_vector_product():
    """The side fits' moment sums (6 rows times a 0/1 mask) equal numpy's ``mi @ sel`` --
    the order in which numpy's OpenBLAS sums (dgemv_t's lanes and 2048-row blocks) -- for
    lengths around the lane, block and threading boundaries."""
    rng = np.random.default_rng(3)
    out = np.empty(6)
    for n in list(range(0, 40)) + [2044, 2047, 2048, 2049, 2051, 4095, 4096, 4099, 6147, 12001]:
        a = rng.normal(0, 0.05, n)
        s = rng.normal(0, 0.01, n)
        sel = (rng.random(n) < rng.uniform(0.05, 1.0)).astype(np.float64)
        mi = np.stack([np.ones(n), a, s, a * a, s * s, a * s])
        sk._moments(a, s, sel, out)
        assert _same(out, mi @ sel), n


def test_blas_and_pairwise_sums_are_numpys():
    """The residuals' dot products and sums: (N, 2) @ 2-vector (N >= 2), the strided dot of
    two columns, and np.add.reduce of a 1-D array (pairwise), as numpy computes them."""
    rng = np.random.default_rng(4)
    for n in list(range(2, 40)) + [127, 128, 129, 135, 1000, 4097, 5000]:
        q = rng.normal(0, 0.03, (n, 2))
        d = rng.normal(size=2)
        d /= np.hypot(*d)
        want = q @ d
        assert all(_same(sk._dot2(q[i, 0], q[i, 1], d[0], d[1]), want[i]) for i in range(n))
        for x, y in ((q[:, 0], q[:, 0]), (q[:, 1], q[:, 1]), (q[:, 0], q[:, 1])):
            assert _same(sk._ddot(np.ascontiguousarray(x), np.ascontiguousarray(y)), x @ y)
        v = q[:, 0] ** 2
        assert add_reduce(v, 0, n) == float(np.add.reduce(v))
    assert add_reduce(np.zeros(0), 0, 0) == 0.0


def test_selection_is_the_order_statistic():
    """_select gives the k-th smallest of non-negative values with many ties, zeros,
    +inf and values a few ulps apart, as a sort does."""
    rng = np.random.default_rng(5)
    for t in range(400):
        n = int(rng.integers(1, 3000))
        x = np.abs(np.round(rng.normal(size=n), int(rng.integers(0, 6)))) * 10.0 ** int(rng.integers(-6, 3))
        if t % 2:
            x = 0.001 + rng.integers(-20, 20, n) * 2.0 ** -62
        if t % 3 == 0:
            x[rng.random(n) < 0.1] = np.inf
        k = int(rng.integers(0, n))
        assert sk._select(x, k) == np.sort(x)[k]
        within, med = sk.spacing_median(x, float(np.median(x)))
        assert med == float(np.median(x)) and within == int(np.count_nonzero(x <= np.median(x)))


def test_noise_sigmas_of_floats_are_the_array_forms():
    """_Noise's sensor sigma of Python floats equals SensorNoise.sigma_z bit for bit
    (depths below the floor, incidences beyond the clip, NaN)."""
    rng = np.random.default_rng(6)
    for t in range(3000):
        z = float(rng.uniform(-1, 6)) if t % 10 else float(rng.choice([0.0, 1e-4, 1e-3, np.nan]))
        th = float(rng.uniform(-0.2, 1.7)) if t % 7 else float(rng.choice([0.0, np.pi / 2, np.nan]))
        assert _same(_sigma_z_scalar(KINECT_V1_NOISE, z, th), KINECT_V1_NOISE.sigma_z(z, th))


def test_noise_model_is_unchanged():
    """_Noise (float sigmas, clip by min/max) gives its array form's attributes, with and
    without intrinsics, distance and spacing, head-on to grazing."""
    attrs = ("spacing_m", "spacing_max_m", "sigma_m", "quant_m", "band_m", "incidence_deg")
    for i, tilt in enumerate((0.0, 25.0, 60.0, 84.0)):
        pts, plane, _ = kinect_face(RECT, 1.2, tilt_deg=tilt, yaw_deg=20, seed=i)
        axes = fep.plane_frame(plane.normal)
        p2 = (pts - pts.mean(0)) @ axes.T
        for intr in (KINECT_V1, None):
            for dist in (None, 1.2, float("nan")):
                for spacing in (None, 0.0021):
                    args = (p2, plane.normal, pts.mean(0), KINECT_V1_NOISE, intr, dist, spacing)
                    got, want = fep._Noise(*args), ref.FepNoise(*args)
                    assert all(_same(getattr(got, a), getattr(want, a)) for a in attrs)
