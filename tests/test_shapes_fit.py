"""Least-squares primitive fits of perception.shapes: exactness of the analytic cylinder Jacobian."""
import numpy as np
import pytest

from perception import shapes as S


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


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cylinder_fit_with_analytic_jacobian_matches_finite_differences(seed):
    from scipy.optimize import least_squares
    p, a_true, nrm = _cylinder_points(seed)
    init = S.cylinder_init_from_normals(p, nrm)
    fit = S.fit_cylinder(p, init)
    # the same parameterisation solved with scipy's finite-difference Jacobian
    a0 = init[:3] / np.linalg.norm(init[:3])
    u, v = S.orthonormal_basis(a0)
    pt0 = init[3:6] + ((p.mean(0) - init[3:6]) @ a0) * a0

    def fun(x):
        a = a0 + x[0] * u + x[1] * v
        a = a / np.linalg.norm(a)
        w = p - (pt0 + x[2] * u + x[3] * v)
        return np.linalg.norm(w - (w @ a)[:, None] * a, axis=1) - x[4]

    sol = least_squares(fun, np.array([0, 0, 0, 0, init[6]], float), method="lm",
                        xtol=1e-10, ftol=1e-10, x_scale="jac")
    assert abs(fit.radius_m - abs(sol.x[4])) < 1e-7
    assert abs(fit.radius_m - 0.06) < 0.002
    assert np.degrees(np.arccos(min(1.0, abs(fit.axis @ a_true)))) < 0.5
    # the radius sigma comes from the Jacobian at the solution: same as the numeric one
    num = S._param_sigma(sol.jac, sol.fun, len(p), 4)
    assert fit.radius_sigma_m == pytest.approx(num, rel=1e-3)
