"""perception.shape_kernels against the numpy forms it replaced (tests/_reference.py), bit for bit.

The kernels reproduce numpy's float operations in numpy's order, down to OpenBLAS's
``dsyrk`` sums behind ``jac.T @ jac`` (fused multiply-adds in blocks of 384 points on
this machine's kernel); :func:`_syrk_is_blocked_fma` probes that, and where numpy's BLAS
sums otherwise the comparisons fall back to a relative 1e-12.
"""
import functools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from perception import shape_kernels as K
from perception.numeric_kernels import add_reduce
from perception import shapes as S
from tests import _reference as REF

TAN2 = float(np.tan(np.radians(30.0)) ** 2)


@functools.lru_cache(maxsize=1)
def _syrk_is_blocked_fma() -> bool:
    """Does numpy's ``jac.T @ jac`` sum as :func:`perception.shape_kernels.gram5` does here?"""
    rng = np.random.default_rng(123)
    ok = True
    for m in (7, 385, 1000, 1601):
        jt = rng.normal(size=(5, m))
        ok &= np.array_equal(K.gram5(jt), jt.T.T @ jt.T)
    return bool(ok)


def _same(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if _syrk_is_blocked_fma():
        np.testing.assert_array_equal(a, b)
    else:
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)


def _same_fit(fa, fb):
    for name in fa.__dataclass_fields__:
        _same(getattr(fa, name), getattr(fb, name))


# ----------------------------------------------------------------------------- sums
@pytest.mark.parametrize("m", [1, 2, 3, 7, 383, 384, 385, 767, 768, 769, 1152, 1153, 1500, 4000])
@pytest.mark.parametrize("layout", ["C", "F"])
def test_gram_is_numpys_jac_t_jac(m, layout):
    rng = np.random.default_rng(m)
    jac = rng.normal(size=(m, 5)) * 10.0 ** rng.uniform(-4, 2, size=5)
    jac = np.asfortranarray(jac) if layout == "F" else jac
    _same(K.gram5(np.ascontiguousarray(jac.T)), jac.T @ jac)
    j4 = np.ascontiguousarray(jac[:, :4])
    _same(K.gram4(j4), j4.T @ j4)


def test_gram_of_degenerate_columns():
    jac = np.zeros((600, 4))
    jac[:, 3] = -1.0
    _same(K.gram4(jac), jac.T @ jac)
    _same(K.gram5(np.ascontiguousarray(np.ones((5, 900)))), np.ones((900, 5)).T @ np.ones((900, 5)))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(n=st.integers(0, 3000), scale=st.floats(1e-6, 1e6), seed=st.integers(0, 2**31))
def test_pairwise_sum_is_numpys_sum(n, scale, seed):
    x = np.random.default_rng(seed).normal(size=n) * scale + scale
    assert add_reduce(x, 0, n) == np.sum(x)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 201, 202, 1000])
def test_percentile_matches_numpys_linear_percentile(n):
    rng = np.random.default_rng(n)
    for x in (rng.normal(size=n), np.round(rng.normal(size=n), 1), np.full(n, 0.25)):
        q_lo, q_hi = S._HEIGHT_Q
        lo, hi = np.percentile(x, [0.5, 99.5])
        assert K._percentile(x, q_lo) == lo
        assert K._percentile(x, q_hi) == hi
        for q in (0.0, 0.25, 0.5, 0.75, 1.0):
            assert K._percentile(x, q) == np.percentile(x, 100 * q)


# ----------------------------------------------------------------------------- the solver
def _sphere_cloud(rng, m, noise=0.002):
    c = rng.normal(size=3) * 0.1 + [0, 0, 1.2]
    r = rng.uniform(0.02, 0.2)
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return c + r * d + rng.normal(0, noise, (m, 3)), c, r


def _cylinder_frame(rng, m, arc=2.0):
    """A cylinder's points in a solve's frame: rows px, py, pz, pp."""
    ang = rng.uniform(0, arc, m)
    r = rng.uniform(0.02, 0.2)
    loc = np.empty((3, m))
    loc[0] = r * np.cos(ang) + 0.01 + rng.normal(0, 0.002, m)
    loc[1] = r * np.sin(ang) + rng.normal(0, 0.002, m)
    loc[2] = rng.uniform(-0.1, 0.1, m) + 0.05 * loc[0]
    return loc, np.einsum("ij,ij->j", loc, loc), r


@pytest.mark.parametrize("m", [1, 2, 3, 5, 30, 384, 385, 769, 1500, 4000])
@pytest.mark.parametrize("seed", [0, 1])
def test_levenberg_marquardt_is_the_numpy_loop(m, seed):
    rng = np.random.default_rng(1000 * seed + m)
    p, c, r = _sphere_cloud(rng, m)
    x0 = np.append(c + rng.normal(0, 0.01, 3), 1.1 * r)
    got = K.levenberg_marquardt(K.SPHERE, p, x0, 1.0, False, 0.0, 100, 1e-8, 1e-10, 0.01)
    ref = REF.levenberg_marquardt(REF.sphere_fun_jac(p), x0, stop=lambda x: abs(x[3]) > 1.0)
    for a, b in zip(got[:3], ref[:3]):
        _same(a, b)
    assert got[3] == ref[3]
    loc, pp, r = _cylinder_frame(rng, m)
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.9 * r])
    got = K.levenberg_marquardt(K.CYLINDER, np.vstack([loc, pp]), x0, 1.0, True, TAN2, 100, 1e-8,
                                1e-10, 0.01)
    ref = REF.levenberg_marquardt(REF.cylinder_fun_jac(loc[0], loc[1], loc[2], pp), x0,
                                  stop=lambda x: abs(x[4]) > 1.0 or x[0] ** 2 + x[1] ** 2 > TAN2)
    _same(got[0], ref[0])
    _same(got[1], ref[1])
    _same(got[2].T, ref[2])
    assert got[3] == ref[3]


def test_levenberg_marquardt_on_identical_points_and_a_non_finite_start():
    p = np.tile([0.1, 0.2, 1.0], (50, 1))
    x0 = np.array([0.1, 0.2, 1.1, 0.1])
    got = K.levenberg_marquardt(K.SPHERE, p, x0, 1.0, False, 0.0, 100, 1e-8, 1e-10, 0.01)
    ref = REF.levenberg_marquardt(REF.sphere_fun_jac(p), x0, stop=lambda x: abs(x[3]) > 1.0)
    _same(got[0], ref[0])
    assert got[3] == ref[3]
    bad = K.levenberg_marquardt(K.SPHERE, p, np.array([0.0, 0.0, np.nan, 0.1]), 1.0, False, 0.0,
                                100, 1e-8, 1e-10, 0.01)
    assert bad[3] == 0                                 # (fit_sphere raises ValueError)
    with pytest.raises(ValueError):
        S.fit_sphere(p, init=np.array([0.0, 0.0, np.nan, 0.1]))


# ----------------------------------------------------------------------------- whole fits
def _cylinder_points(rng, m, r=0.06, arc=2.5, noise=0.001):
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    u, v = S.orthonormal_basis(a)
    th = rng.uniform(0, arc, m)
    h = rng.uniform(-0.1, 0.1, m)
    nrm = np.cos(th)[:, None] * u + np.sin(th)[:, None] * v
    p = np.array([0.1, -0.05, 1.2]) + r * nrm + h[:, None] * a
    return p + rng.normal(0, noise, p.shape), nrm, a


@pytest.mark.parametrize("m", [6, 40, 700, 1500, 5000])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_cylinder_is_the_numpy_fit(m, seed):
    rng = np.random.default_rng(7 * seed + m)
    p, nrm, a = _cylinder_points(rng, m, arc=rng.uniform(0.8, 3.0))
    init = S.cylinder_init_from_normals(p, nrm)
    for kw in ({}, {"max_points": 1500}, {"max_radius_m": 0.3, "finish_below_m": 0.5},
               {"finish_below_m": 0.01}):
        _same_fit(S.fit_cylinder(p, init, **kw), REF.fit_cylinder(p, init, **kw))
    # a start axis 88 deg off: the solve restarts in turned frames
    u, _ = S.orthonormal_basis(a)
    far = np.concatenate([np.cos(np.radians(88)) * a + np.sin(np.radians(88)) * u, p.mean(0), [0.08]])
    _same_fit(S.fit_cylinder(p, far), REF.fit_cylinder(p, far))


@pytest.mark.parametrize("m", [5, 40, 700, 1500, 5000])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_sphere_is_the_numpy_fit(m, seed):
    rng = np.random.default_rng(11 * seed + m)
    p, c, r = _sphere_cloud(rng, m)
    for kw in ({}, {"max_points": 1500}, {"init": np.append(c + 0.01, 1.3 * r)},
               {"max_radius_m": 0.5 * r, "finish_below_m": 10.0}, {"finish_below_m": 0.01}):
        _same_fit(S.fit_sphere(p, **kw), REF.fit_sphere(p, **kw))
    # a flat patch: the radius runs away to the bound
    g = rng.uniform(-0.1, 0.1, (m, 2))
    flat = np.c_[g, 1.0 + rng.normal(0, 0.001, len(g))]
    init = np.array([0.0, 0.0, 1.2, 0.2])
    _same_fit(S.fit_sphere(flat, init=init, max_radius_m=1.0),
              REF.fit_sphere(flat, init=init, max_radius_m=1.0))


def test_fit_cylinder_of_collinear_points_is_the_numpy_fit():
    t = np.linspace(0, 0.2, 100)
    p = np.c_[t, 0.5 * t, 1.0 + t]
    init = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.05])
    try:
        ref = REF.fit_cylinder(p, init)
    except ValueError:
        with pytest.raises(ValueError):
            S.fit_cylinder(p, init)
        return
    _same_fit(S.fit_cylinder(p, init), ref)


@pytest.mark.parametrize("m", [3, 4, 5, 40, 385, 1500, 5000])
def test_algebraic_starts_are_the_numpy_forms(m):
    rng = np.random.default_rng(m)
    p, nrm, _ = _cylinder_points(rng, m)
    _same(S.cylinder_init_from_normals(p, nrm), REF.cylinder_init_from_normals(p, nrm))
    flat = nrm.copy()
    flat[:, 2] = 1e-3 * rng.normal(size=m)             # normals nearly in one plane
    _same(S.cylinder_init_from_normals(p, flat), REF.cylinder_init_from_normals(p, flat))
    q, _, _ = _sphere_cloud(rng, m)
    for a, b in zip(S._sphere_algebraic(q), REF.sphere_algebraic(q)):
        _same(a, b)
    _same(K.gram3(nrm), nrm.T @ nrm)


@pytest.mark.parametrize("kind", ["cylinder", "sphere"])
def test_capped_residuals_are_residuals_and_their_capped_sum(kind):
    rng = np.random.default_rng(5)
    p = rng.normal(size=(2000, 3)) * 0.1 + [0, 0, 1]
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    prm = np.concatenate([a, [0.01, 0.0, 1.0], [0.08]]) if kind == "cylinder" else \
        np.array([0.01, 0.0, 1.0, 0.08])
    res0 = S.residuals(kind, prm, p, None)[0]
    for cap in (0.001, 0.02, 10.0):
        res, rss = K.capped_residuals(K.CYLINDER if kind == "cylinder" else K.SPHERE, prm, p, cap)
        np.testing.assert_array_equal(res, res0)
        assert rss == float(np.sum(np.minimum(res0 ** 2, cap * cap)))


@pytest.mark.parametrize("k", [4, 5])
def test_param_sigma_is_numpys_pinv_form(k):
    rng = np.random.default_rng(k)
    for m in (3, 5, 6, 50, 1500):
        jac = rng.normal(size=(m, k)) * 10.0 ** rng.uniform(-3, 1, size=k)
        res = rng.normal(size=m) * 1e-3
        g = jac.T @ jac
        for n_total in (m, 3 * m):
            got = K.param_sigma(g, res, n_total, k - 1)
            ref = REF.param_sigma(jac, res, n_total, k - 1)
            assert (np.isnan(got) and np.isnan(ref)) or got == ref
    jac = np.ones((40, k))                              # rank one: the cut-off drops the rest
    assert K.param_sigma(jac.T @ jac, np.full(40, 1e-3), 40, 0) == \
        REF.param_sigma(jac, np.full(40, 1e-3), 40, 0)


@pytest.mark.parametrize("m", [2, 3, 8, 9, 384, 385, 1500, 1501, 4000])
def test_segment_stats_are_numpys(m):
    from perception.points import _cptp
    rng = np.random.default_rng(m)
    for p in (rng.normal(size=(m, 3)) * [0.1, 0.02, 0.3] + [0.1, -0.2, 1.5],
              np.round(rng.normal(size=(m, 3)), 1) + [0, 0, 2.0]):      # ties
        ev, extent, med = K.segment_stats(np.ascontiguousarray(p))
        np.testing.assert_array_equal(ev, np.linalg.eigvalsh(np.cov(p.T))) if _syrk_is_blocked_fma() \
            else np.testing.assert_allclose(ev, np.linalg.eigvalsh(np.cov(p.T)), rtol=1e-12)
        assert extent == float(np.max(_cptp(p)))
        assert med == float(np.median(np.linalg.norm(p, axis=1)))
