"""perception.shape_kernels against the numpy forms it replaced (tests/_reference.py), bit for bit.

The kernels reproduce numpy's float operations in numpy's order, down to OpenBLAS's
``dsyrk`` sums behind ``jac.T @ jac`` (fused multiply-adds in blocks of 384 points on
this machine's kernel), and call BLAS/LAPACK (``np.dot``, ``np.linalg.solve``, ``lstsq``,
``eigh``, ``svd`` in numba) through SciPy's bindings -- SciPy's own OpenBLAS build, not
numpy's.  :func:`_bits_as_numpys` probes both on fixed inputs; where either differs
(another CPU's BLAS kernel, another OpenBLAS build) the comparisons fall back to a
relative 1e-12 for single sums and solves, and to a relative 1e-7 (of the largest
value, without the evaluation count) for Levenberg-Marquardt results and uncertainties,
whose last-bit differences can take the loop one iteration more or less.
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


def _syrk_is_blocked_fma() -> bool:
    """Does numpy's ``jac.T @ jac`` sum as :func:`perception.shape_kernels.gram5` does here?"""
    rng = np.random.default_rng(123)
    ok = True
    for m in (7, 385, 1000, 1601):
        jt = rng.normal(size=(5, m))
        ok &= np.array_equal(K.gram5(jt), jt.T.T @ jt.T)
    return bool(ok)


def _lapack_is_numpys() -> bool:
    """Do the kernels' BLAS/LAPACK calls (numba's, through SciPy's OpenBLAS) give the
    bits of numpy's on fixed inputs: a sphere's Levenberg-Marquardt loop (``dgemv``,
    ``ddot``, ``dgesv``), its radius uncertainty (``dgesdd``), the algebraic sphere and
    cylinder starts (``dgelsd``, ``dsyevd``) and a covariance's eigenvalues?"""
    rng = np.random.default_rng(321)
    m = 1500
    d = rng.normal(size=(m, 3))
    p = [0.05, -0.02, 1.2] + 0.08 * d / np.linalg.norm(d, axis=1, keepdims=True) \
        + rng.normal(0, 0.002, (m, 3))
    x0 = np.array([0.06, -0.01, 1.21, 0.09])
    got = K.levenberg_marquardt(K.SPHERE, p, x0, 1.0, False, 0.0, 100, 1e-8, 1e-10, 0.01)
    ref = REF.levenberg_marquardt(REF.sphere_fun_jac(p), x0, stop=lambda x: abs(x[3]) > 1.0)
    ok = all(np.array_equal(a, b) for a, b in zip(got[:3], ref[:3])) and got[3] == ref[3]
    jac = rng.normal(size=(m, 4)) * 10.0 ** rng.uniform(-3, 1, size=4)
    res = rng.normal(size=m) * 1e-3
    ok &= K.param_sigma(jac.T @ jac, res, 3 * m, 3) == REF.param_sigma(jac, res, 3 * m, 3)
    c, r = K.sphere_algebraic(p)
    c_ref, r_ref = REF.sphere_algebraic(p)
    ok &= np.array_equal(c, c_ref) and r == r_ref
    nrm = rng.normal(size=(m, 3))
    nrm[:, 2] *= 0.1
    ok &= np.array_equal(K.cylinder_init(p, nrm), REF.cylinder_init_from_normals(p, nrm))
    ok &= np.array_equal(K.segment_stats(p)[0], np.linalg.eigvalsh(np.cov(p.T)))
    return bool(ok)


@functools.lru_cache(maxsize=1)
def _bits_as_numpys() -> bool:
    """Both probes: the kernels' own sums and their BLAS/LAPACK calls give numpy's bits here."""
    return _syrk_is_blocked_fma() and _lapack_is_numpys()


def _same(a, b, rtol=1e-12):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if _bits_as_numpys():
        np.testing.assert_array_equal(a, b)
    else:
        np.testing.assert_allclose(a, b, rtol=rtol, atol=0)


def _same_lm(a, b):
    """Levenberg-Marquardt results (or what follows from them): the same bits here, else
    within 1e-7 of the largest magnitude of ``b`` (a last-bit difference in a BLAS call
    can move the loop's stop by an iteration)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if _bits_as_numpys():
        np.testing.assert_array_equal(a, b)
    else:
        finite = np.isfinite(b)
        scale = float(np.max(np.abs(b[finite]))) if finite.any() else 0.0
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-7 * scale)


def _same_n_eval(a, b):
    """The evaluation counts of two Levenberg-Marquardt loops: equal where the bits are."""
    assert a == b or not _bits_as_numpys()


def _same_fit(fa, fb):
    for name in fa.__dataclass_fields__:
        _same_lm(getattr(fa, name), getattr(fb, name))


def test_the_probe_sees_a_last_bit_difference_in_every_lapack_call(monkeypatch):
    """:func:`_bits_as_numpys` turns False when any of the kernels' BLAS/LAPACK-backed
    results it checks moves by one unit in the last place (the gram probe alone did not
    look at them)."""
    if not _bits_as_numpys():
        pytest.skip("the kernels' BLAS/LAPACK results differ from numpy's here: fallback mode")

    def nudged(f, pick):
        return lambda *a: pick(f(*a))

    def up(v):
        return np.nextafter(v, np.inf)

    cases = {
        "levenberg_marquardt": lambda o: (up(o[0]),) + tuple(o[1:]),
        "param_sigma": up,
        "sphere_algebraic": lambda o: (o[0], up(o[1])),
        "cylinder_init": up,
        "segment_stats": lambda o: (up(o[0]),) + tuple(o[1:]),
    }
    try:
        for name, pick in cases.items():
            with monkeypatch.context() as mp:
                mp.setattr(K, name, nudged(getattr(K, name), pick))
                _bits_as_numpys.cache_clear()
                assert not _bits_as_numpys(), name
    finally:
        _bits_as_numpys.cache_clear()


def test_fallback_comparisons_allow_what_another_blas_changes(monkeypatch):
    """In fallback mode a Levenberg-Marquardt result may differ by 1e-7 of its largest
    value and its evaluation count may differ; 1e-5 still fails."""
    monkeypatch.setattr(K, "gram5", lambda jt: np.nextafter(jt @ jt.T, np.inf))
    _bits_as_numpys.cache_clear()
    try:
        assert not _bits_as_numpys()
        b = np.array([0.1, -2e-4, 1.2, 0.08])
        _same_lm(b * (1 + 5e-8) + [0, 5e-8, 0, 0], b)
        _same_n_eval(7, 8)
        with pytest.raises(AssertionError):
            _same_lm(b * (1 + 1e-5), b)
    finally:
        _bits_as_numpys.cache_clear()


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
        _same_lm(a, b)
    _same_n_eval(got[3], ref[3])
    loc, pp, r = _cylinder_frame(rng, m)
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.9 * r])
    got = K.levenberg_marquardt(K.CYLINDER, np.vstack([loc, pp]), x0, 1.0, True, TAN2, 100, 1e-8,
                                1e-10, 0.01)
    ref = REF.levenberg_marquardt(REF.cylinder_fun_jac(loc[0], loc[1], loc[2], pp), x0,
                                  stop=lambda x: abs(x[4]) > 1.0 or x[0] ** 2 + x[1] ** 2 > TAN2)
    _same_lm(got[0], ref[0])
    _same_lm(got[1], ref[1])
    _same_lm(got[2].T, ref[2])
    _same_n_eval(got[3], ref[3])


def test_levenberg_marquardt_on_identical_points_and_a_non_finite_start():
    p = np.tile([0.1, 0.2, 1.0], (50, 1))
    x0 = np.array([0.1, 0.2, 1.1, 0.1])
    got = K.levenberg_marquardt(K.SPHERE, p, x0, 1.0, False, 0.0, 100, 1e-8, 1e-10, 0.01)
    ref = REF.levenberg_marquardt(REF.sphere_fun_jac(p), x0, stop=lambda x: abs(x[3]) > 1.0)
    _same_lm(got[0], ref[0])
    _same_n_eval(got[3], ref[3])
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
            assert np.isnan(got) == np.isnan(ref)
            _same_lm(got, ref)
    jac = np.ones((40, k))                              # rank one: the cut-off drops the rest
    _same_lm(K.param_sigma(jac.T @ jac, np.full(40, 1e-3), 40, 0),
             REF.param_sigma(jac, np.full(40, 1e-3), 40, 0))


@pytest.mark.parametrize("m", [2, 3, 8, 9, 384, 385, 1500, 1501, 4000])
def test_segment_stats_are_numpys(m):
    from perception.points import _cptp
    rng = np.random.default_rng(m)
    for p in (rng.normal(size=(m, 3)) * [0.1, 0.02, 0.3] + [0.1, -0.2, 1.5],
              np.round(rng.normal(size=(m, 3)), 1) + [0, 0, 2.0]):      # ties
        ev, extent, med = K.segment_stats(np.ascontiguousarray(p))
        _same(ev, np.linalg.eigvalsh(np.cov(p.T)))
        assert extent == float(np.max(_cptp(p)))
        assert med == float(np.median(np.linalg.norm(p, axis=1)))
