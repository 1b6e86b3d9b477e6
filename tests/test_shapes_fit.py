"""Least-squares primitive fits of perception.shapes: exactness of the analytic cylinder Jacobian."""
import numpy as np
import pytest

from perception import shapes as S

from tests._reference import param_sigma


def _cylinder_points(seed, r=0.06, arc=2.5, n=2000, noise=0.001):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    u, v = S.orthonormal_basis(a)
    th = rng.uniform(0, arc, n)
    h = rng.uniform(-0.1, 0.1, n)
    c = np.array([0.1, -0.05, 1.2])
    p = c + r * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * v) + h[:, None] * a
    return p + rng.normal(0, noise, p.shape), a, np.cos(th)[:, None] * u + np.sin(th)[:, None] * v


def _scipy_cylinder(p, init, tol, max_nfev=None):
    """scipy's least_squares (LM, finite-difference Jacobian) from ``init`` in the
    parameterisation of :func:`perception.shapes.fit_cylinder`: its solution (radius
    ``abs(sol.x[4])``) and the residual function."""
    from scipy.optimize import least_squares
    a0 = init[:3] / np.linalg.norm(init[:3])
    u, v = S.orthonormal_basis(a0)
    pt0 = init[3:6] + ((p.mean(0) - init[3:6]) @ a0) * a0

    def fun(x):
        a = a0 + x[0] * u + x[1] * v
        a = a / np.linalg.norm(a)
        w = p - (pt0 + x[2] * u + x[3] * v)
        return np.linalg.norm(w - (w @ a)[:, None] * a, axis=1) - x[4]

    sol = least_squares(fun, np.array([0, 0, 0, 0, init[6]], float), method="lm",
                        xtol=tol, ftol=tol, x_scale="jac", max_nfev=max_nfev)
    return sol, fun


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cylinder_fit_with_analytic_jacobian_matches_finite_differences(seed):
    p, a_true, nrm = _cylinder_points(seed)
    init = S.cylinder_init_from_normals(p, nrm)
    fit = S.fit_cylinder(p, init)
    # the same parameterisation solved with scipy's finite-difference Jacobian
    sol, _ = _scipy_cylinder(p, init, 1e-10)
    assert abs(fit.radius_m - abs(sol.x[4])) < 1e-7
    assert abs(fit.radius_m - 0.06) < 0.002
    assert np.degrees(np.arccos(min(1.0, abs(fit.axis @ a_true)))) < 0.5
    # the radius sigma comes from the Jacobian at the solution: same as the numeric one
    num = param_sigma(sol.jac, sol.fun, len(p), 4)
    assert fit.radius_sigma_m == pytest.approx(num, rel=1e-3)


def _sphere_points(seed, r=0.07, n=1500, noise=0.0015, cap_deg=60.0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(4 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < -np.cos(np.radians(cap_deg))][:n]       # the cap facing the camera
    c = np.array([0.05, 0.02, 1.1])
    return c + r * d + rng.normal(0, noise, (len(d), 3)), c


@pytest.mark.parametrize("seed", [0, 1])
def test_sphere_fit_matches_scipy_least_squares(seed):
    from scipy.optimize import least_squares
    p, c = _sphere_points(seed)
    fit = S.fit_sphere(p)
    c0, r0 = S._sphere_algebraic(p)
    sol = least_squares(lambda x: np.linalg.norm(p - x[:3], axis=1) - x[3], np.append(c0, r0),
                        method="lm", xtol=1e-12, ftol=1e-12)
    assert abs(fit.radius_m - sol.x[3]) < 1e-7
    assert np.linalg.norm(fit.center_m - sol.x[:3]) < 1e-7
    assert abs(fit.radius_m - 0.07) < 0.002
    num = param_sigma(sol.jac, sol.fun, len(p), 3)
    assert fit.radius_sigma_m == pytest.approx(num, rel=1e-3)


def test_short_arc_cylinder_reaches_the_minimum_within_a_fraction_of_its_uncertainty():
    """A short noisy arc: radius and centre depth trade off along a narrow valley where
    Gauss-Newton creeps; the solver must still end at the least-squares minimum."""
    p, a_true, nrm = _cylinder_points(3, r=0.05, arc=0.9, n=1500, noise=0.002)
    init = S.cylinder_init_from_normals(p, nrm)
    fit = S.fit_cylinder(p, init)
    sol, fun = _scipy_cylinder(p, init, 1e-14, max_nfev=5000)
    assert abs(fit.radius_m - abs(sol.x[4])) < 0.05 * fit.radius_sigma_m
    assert float(np.sum(fun(sol.x) ** 2)) <= fit.rms_m ** 2 * len(p) * (1 + 1e-9)


def test_cylinder_fit_recovers_from_a_start_axis_far_off():
    """A start axis 88 deg off the true one (a poor normal-based start): the solve
    restarts in the frame of the turned axis instead of running its tilt towards
    infinity (in the start's frame it stalls 2 deg off)."""
    p, a_true, _ = _cylinder_points(4, r=0.06, arc=3.0, n=2000, noise=0.001)
    u, _ = S.orthonormal_basis(a_true)
    a_bad = np.cos(np.radians(88)) * a_true + np.sin(np.radians(88)) * u
    c = p.mean(axis=0)
    fit = S.fit_cylinder(p, np.concatenate([a_bad, c, [0.08]]))
    assert np.degrees(np.arccos(min(1.0, abs(fit.axis @ a_true)))) < 0.5
    assert abs(fit.radius_m - 0.06) < 0.002


def test_runaway_sphere_on_a_flat_patch_stops_at_max_radius():
    rng = np.random.default_rng(5)
    g = rng.uniform(-0.1, 0.1, (1500, 2))
    p = np.c_[g, 1.0 + rng.normal(0, 0.001, len(g))]
    fit = S.fit_sphere(p, init=np.array([0.0, 0.0, 1.2, 0.2]), max_radius_m=1.0)
    assert fit.radius_m > 1.0          # stopped once past the bound (the caller rejects it)
    assert fit.radius_m < 1e3          # ... not after running off to a plane


@pytest.mark.parametrize("kind", ["cylinder", "sphere"])
def test_fit_curved_early_rejection_and_subsample_keep_the_verdict(kind):
    """Dropping the clearly worse primitive before its refit, and the first fits on a
    subsample, give the same primitive and (nearly) the same parameters as refitting both
    on all points."""
    from perception.features import CurvedSegment
    from perception.ransac import fit_curved
    if kind == "cylinder":
        p, _, nrm = _cylinder_points(6, r=0.045, arc=2.2, n=5000, noise=0.0015)
    else:
        p, _ = _sphere_points(6, r=0.08, n=5000)
        nrm = None
    seg = CurvedSegment(0, p, nrm, None)
    fast = fit_curved(seg)
    full = fit_curved(seg, first_fit_points=10 ** 6, reject_rss_ratio=float("inf"))
    f_fast, f_full = getattr(fast, kind), getattr(full, kind)
    assert f_fast is not None and f_full is not None
    assert (fast.sphere is None) == (full.sphere is None)
    assert abs(f_fast.radius_m - f_full.radius_m) < 2 * f_full.radius_sigma_m + 1e-6
    assert f_fast.rms_m == pytest.approx(f_full.rms_m, rel=0.02)


@pytest.mark.parametrize("kind", ["plane", "sphere", "cylinder"])
def test_compatible_counts_add_over_a_split_of_the_points(kind):
    # _detect scores the best candidates on its subset as the first-stage counts (the
    # subset's first points) plus the counts on the rest: that is exact only if each
    # point's test does not depend on the other points or on how the candidates are
    # grouped (count_compatible's chunks depend on the number of points).
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.2, 0.2, (3000, 3)) + [0, 0, 1.0]
    n = rng.normal(size=(3000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    if kind == "plane":
        prm = np.column_stack([np.tile([0.0, 0.0, -1.0], (60, 1)), rng.uniform(0.9, 1.1, 60)])
    elif kind == "sphere":
        prm = np.column_stack([rng.uniform(-0.1, 0.1, (60, 2)), rng.uniform(1.0, 1.3, 60),
                               rng.uniform(0.05, 0.3, 60)])
    else:
        a = rng.normal(size=(60, 3))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        prm = np.column_stack([a, rng.uniform(-0.1, 0.1, (60, 2)), rng.uniform(1.0, 1.2, 60),
                               rng.uniform(0.05, 0.3, 60)])
    eps, cos_a = 0.02, np.cos(np.radians(40.0))
    whole = S.count_compatible(kind, prm, p, n, eps, cos_a)
    assert whole.min() >= 0 and whole.max() > 0
    for cut in (200, 375, 2999):
        parts = (S.count_compatible(kind, prm, p[:cut], n[:cut], eps, cos_a)
                 + S.count_compatible(kind, prm, p[cut:], n[cut:], eps, cos_a))
        assert np.array_equal(parts, whole)
    assert np.array_equal(S.count_compatible(kind, prm, p, n, eps, cos_a, chunk=1), whole)


def test_cross_is_np_cross_to_the_bit():
    from perception.shapes import _cross
    rng = np.random.default_rng(12)
    for n in (1, 7, 512):
        a = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-6, 3, (n, 1))
        b = rng.normal(size=(n, 3))
        assert np.array_equal(_cross(a, b), np.cross(a, b))
        assert np.array_equal(_cross(a[:, ::-1], b), np.cross(a[:, ::-1], b))   # strided rows


def _unit_sphere_points(n=200, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


def _bad_fit_calls():
    """Wrongly shaped inputs to the public fits, which the kernels would index out of range."""
    rng = np.random.default_rng(0)
    d = _unit_sphere_points()
    t = rng.random(200) * 6.28
    cyl = np.c_[np.cos(t), rng.random(200), np.sin(t)]
    cyl_init = np.array([0, 1.0, 0, 0, 0, 0, 1.0])
    nan4 = np.vstack([d[:3], np.full((50, 3), np.nan)])
    return {
        "sphere_2col": lambda: S.fit_sphere(rng.random((200, 2))),
        "sphere_1d": lambda: S.fit_sphere(d.ravel()),
        "sphere_4col": lambda: S.fit_sphere(np.c_[d, d[:, :1]]),
        "sphere_init3": lambda: S.fit_sphere(d, init=np.array([0.0, 0.0, 0.0])),
        "sphere_init5": lambda: S.fit_sphere(d, init=np.zeros(5)),
        "sphere_3rows": lambda: S.fit_sphere(d[:3]),
        "sphere_3finite": lambda: S.fit_sphere(nan4, init=np.array([0, 0, 0, 1.0])),
        "cyl_init5": lambda: S.fit_cylinder(cyl, np.array([0, 1.0, 0, 0, 0])),
        "cyl_init8": lambda: S.fit_cylinder(cyl, np.append(cyl_init, 0.0)),
        "cyl_2col": lambda: S.fit_cylinder(rng.random((200, 2)), cyl_init),
        "cyl_4rows": lambda: S.fit_cylinder(cyl[:4], cyl_init),
        "init_2col": lambda: S.cylinder_init_from_normals(rng.random((200, 2)), cyl),
        "init_normals_2col": lambda: S.cylinder_init_from_normals(cyl, rng.random((200, 2))),
        "init_rows_differ": lambda: S.cylinder_init_from_normals(cyl, cyl[:100]),
        "init_2rows": lambda: S.cylinder_init_from_normals(cyl[:2], cyl[:2]),
    }


@pytest.mark.parametrize("case", sorted(_bad_fit_calls()))
def test_fits_reject_wrongly_shaped_points_and_starts_with_a_parameter_error(case):
    from perception.errors import ParameterError
    with pytest.raises(ParameterError) as err:
        _bad_fit_calls()[case]()
    assert "\n" not in str(err.value) and len(str(err.value)) < 200


def test_fits_accept_integer_and_strided_points():
    """The checks convert rather than refuse: int points, a non-contiguous view, a list start."""
    d = _unit_sphere_points()
    ref = S.fit_sphere(d)
    wide = np.zeros((len(d), 6))
    wide[:, ::2] = d
    got = S.fit_sphere(wide[:, ::2])
    assert got.radius_m == ref.radius_m and np.array_equal(got.center_m, ref.center_m)
    got = S.fit_sphere(d, init=[0, 0, 0, 1])
    assert abs(got.radius_m - 1.0) < 1e-9
    assert S.fit_sphere((10 * d).astype(np.int64)).n_points == len(d)
