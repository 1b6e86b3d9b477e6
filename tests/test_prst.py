"""PRST: reflection scores and symmetry axes of planar outlines."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from perception.errors import ParameterError, WreathError
from perception.prst import (reflection_score, reflection_scores, rotation_score, symmetry_axes,
                             convex_polygon, polygon_centroid, default_threshold)


def _rot(poly, deg, shift=(0.0, 0.0)):
    a = np.deg2rad(deg)
    r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return poly @ r.T + np.asarray(shift)


SQUARE = np.array([[0, 0], [0.1, 0], [0.1, 0.1], [0, 0.1]], float)
RECT = np.array([[0, 0], [0.16, 0], [0.16, 0.1], [0, 0.1]], float)
RHOMBUS = np.array([[0, -0.05], [0.08, 0], [0, 0.05], [-0.08, 0]], float)
RHOMBOID = np.array([[0, 0], [0.15, 0], [0.19, 0.08], [0.04, 0.08]], float)


def _close_axes(found, expected, tol=1.0):
    """Each expected axis (a line, period 180 deg) matched by exactly one found axis."""
    found, expected = np.mod(found, 180), np.mod(expected, 180)
    if len(found) != len(expected):
        return False
    d = np.abs(((found[:, None] - expected[None, :]) + 90) % 180 - 90)
    return bool(np.all(d.min(axis=0) <= tol) and np.all(d.min(axis=1) <= tol))


@pytest.mark.parametrize("spin", [0.0, 17.0, 62.0])
def test_square_has_diagonals_and_side_bisectors(spin):
    sq = _rot(SQUARE, spin, (0.3, -0.2))
    axes = symmetry_axes(sq)
    assert _close_axes(axes, np.array([0, 45, 90, 135]) + spin)
    assert reflection_score(sq, 45 + spin) == pytest.approx(1.0, abs=1e-6)
    assert rotation_score(sq, 90) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("spin", [0.0, 33.0])
def test_rectangle_keeps_side_bisectors_not_diagonals(spin):
    rc = _rot(RECT, spin)
    axes = symmetry_axes(rc)
    assert _close_axes(axes, np.array([0, 90]) + spin)
    diag = np.rad2deg(np.arctan2(0.1, 0.16)) + spin
    assert reflection_score(rc, diag) < 0.85
    assert rotation_score(rc, 180) == pytest.approx(1.0, abs=1e-6)
    assert rotation_score(rc, 90) < 0.8


def test_rhombus_keeps_diagonals_not_side_bisectors():
    rh = _rot(RHOMBUS, 25.0)
    axes = symmetry_axes(rh)
    assert _close_axes(axes, np.array([0, 90]) + 25.0)      # its diagonals
    side = np.rad2deg(np.arctan2(0.05, 0.08)) + 25.0
    assert reflection_score(rh, side + 90) < 0.9             # bisector of a side


def test_rhomboid_has_only_the_half_turn():
    rb = _rot(RHOMBOID, 10.0)
    assert len(symmetry_axes(rb)) == 0
    assert reflection_scores(rb, np.arange(0, 180, 1.0)).max() < 0.9
    assert rotation_score(rb, 180) == pytest.approx(1.0, abs=1e-6)


def test_noisy_point_sets_keep_the_right_axes():
    rng = np.random.default_rng(3)
    g = np.mgrid[0:0.16:0.002, 0:0.1:0.002].reshape(2, -1).T + rng.normal(0, 0.0008, (80 * 50, 2))
    axes = symmetry_axes(g, boundary_sigma_m=0.001)
    assert _close_axes(axes, [0, 90], tol=1.5)
    g = np.mgrid[0:0.1:0.002, 0:0.1:0.002].reshape(2, -1).T + rng.normal(0, 0.0008, (2500, 2))
    assert _close_axes(symmetry_axes(g, boundary_sigma_m=0.001), [0, 45, 90, 135], tol=1.5)


def test_candidate_axes_and_scores():
    axes, scores = symmetry_axes(RECT, candidate_axes=[0, 30, 90, 212], return_scores=True)
    assert _close_axes(axes, [0, 90]) and np.all(scores > 0.99)
    s = reflection_scores(RECT, [0, 180, 360])
    assert np.allclose(s, s[0])


def test_threshold_grows_with_boundary_noise():
    assert default_threshold(SQUARE, 0.0) == pytest.approx(0.98)
    assert default_threshold(SQUARE, 0.001) < default_threshold(SQUARE, 0.0)
    assert default_threshold(SQUARE, 1.0) == pytest.approx(0.85)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(spin=st.floats(0, 360), axis=st.floats(0, 180), dx=st.floats(-1, 1), dy=st.floats(-1, 1),
       scale=st.floats(0.01, 10))
def test_score_is_invariant_to_placement(spin, axis, dx, dy, scale):
    base = reflection_score(RHOMBOID, axis)
    moved = _rot(RHOMBOID * scale, spin, (dx, dy))
    assert 0.0 <= base <= 1.0
    assert reflection_score(moved, axis + spin) == pytest.approx(base, abs=2e-3)


def test_polygon_helpers():
    poly = convex_polygon(np.vstack([SQUARE, [[0.05, 0.05]]]))
    assert len(poly) == 4
    assert np.allclose(polygon_centroid(poly), [0.05, 0.05])


@pytest.mark.parametrize("bad", [np.zeros((2, 2)), np.zeros((5, 3)), [[0, 0], [1, 1], [2, 2]],
                                 [[np.nan, 0], [1, 0], [np.inf, 1]]])
def test_bad_points_raise_parameter_error(bad):
    with pytest.raises(ParameterError):
        reflection_score(bad, 0.0)


def test_bad_parameters():
    with pytest.raises(WreathError):
        reflection_score(SQUARE, float("nan"))
    with pytest.raises(ParameterError):
        symmetry_axes(SQUARE, threshold=1.5)
    with pytest.raises(ParameterError):
        symmetry_axes(SQUARE, step_deg=0)


def test_radial_profile_matches_the_nearest_edge_hit():
    """The O(M log H) profile (the edge between the bracketing vertex angles) equals the
    smallest positive ray parameter over all edges, for random convex polygons."""
    from perception.prst import radial_profile
    rng = np.random.default_rng(7)
    for trial in range(60):
        pts = rng.normal(size=(int(rng.integers(3, 150)), 2)) * rng.uniform(0.01, 1.0, 2)
        poly = convex_polygon(pts)
        c = polygon_centroid(poly)
        th = rng.uniform(-7.0, 7.0, 400)
        th[: len(poly)] = np.arctan2(poly[:, 1] - c[1], poly[:, 0] - c[0])   # rays through vertices
        a = poly - c
        e = np.roll(a, -1, 0) - a
        n = np.stack([e[:, 1], -e[:, 0]], 1)
        n /= np.linalg.norm(n, axis=1)[:, None]
        off = (n * a).sum(1)
        nd = np.stack([np.cos(th), np.sin(th)], 1) @ n.T
        ref = np.where(nd > 1e-12, off / np.where(nd > 1e-12, nd, 1.0), np.inf).min(1)
        np.testing.assert_allclose(radial_profile(poly, th), ref, rtol=1e-9)


def test_convex_polygon_keeps_a_convex_ccw_input_and_hulls_the_rest():
    sq = _rot(SQUARE, 12.0)
    assert np.array_equal(convex_polygon(sq), sq)                 # already convex, CCW
    cw = convex_polygon(sq[::-1])                                 # clockwise: reordered CCW
    assert len(cw) == 4 and polygon_centroid(cw) == pytest.approx(polygon_centroid(sq))
    dent = np.vstack([sq, polygon_centroid(sq)])                  # an interior point: dropped
    assert len(convex_polygon(dent)) == 4
    collinear = np.array([[0, 0], [0.05, 0], [0.1, 0], [0.1, 0.1], [0, 0.1]], float)
    assert len(convex_polygon(collinear)) == 4                    # a straight-angle vertex: qhull


def test_coarse_to_fine_axis_scan_equals_the_full_scan():
    """symmetry_axes' coarse-to-fine scan finds the same axes (and nearly the same lowest
    and highest score) as scoring every 0.5-degree axis on the full profile."""
    from perception.prst import _axes_scan, _peaks, _profile, _reflection_scores_profile
    rng = np.random.default_rng(11)
    shapes = [SQUARE, RECT, RHOMBUS, RHOMBOID]
    for trial in range(24):
        base = shapes[trial % 4]
        poly = _rot(base + rng.normal(0, 0.0015 * (trial // 4 % 3), base.shape), rng.uniform(0, 180))
        theta, r, pp = _profile(poly)
        thr = default_threshold(pp, 0.0005 * (trial % 3))
        axes = np.arange(0.0, 180.0, 0.5)
        full = _reflection_scores_profile(theta, r, axes)
        ref_a, ref_s = _peaks(axes, full, np.ones(len(axes), bool), thr, 0.5)
        a, s, lo, hi = _axes_scan(theta, r, thr)
        np.testing.assert_allclose(a, ref_a, atol=1e-9)
        np.testing.assert_allclose(s, ref_s, atol=1e-12)
        assert lo == pytest.approx(full[::2].min(), abs=2e-3)
        assert hi == pytest.approx(full[::2].max(), abs=1e-12)


def test_row_and_vector_norms_equal_numpys_bit_for_bit():
    """The outline code's cheap norms give np.linalg.norm's values exactly (the outlines
    must not change by a rounding)."""
    from perception.prst import _row_norms, _vec_norm
    rng = np.random.default_rng(3)
    for scale in (1e-4, 1.0, 1e4):
        v = rng.normal(size=(5000, 2)) * scale
        assert np.array_equal(_row_norms(v), np.linalg.norm(v, axis=1))
        for w in rng.normal(size=(50, 3)) * scale:
            assert _vec_norm(w) == np.linalg.norm(w)
    assert _row_norms(np.zeros((0, 2))).shape == (0,)


def test_cross3_is_np_cross_to_the_bit():
    """``prst._cross3`` gives ``np.cross``'s bits on float64 3-vectors (its callers'
    type; float32 input comes back as float64)."""
    from perception.prst import _cross3
    rng = np.random.default_rng(8)
    for _ in range(500):
        a, b = rng.normal(size=3) * 10.0 ** rng.integers(-6, 6), rng.normal(size=3)
        got = _cross3(a, b)
        assert got.dtype == np.float64 and np.array_equal(got, np.cross(a, b))
    assert np.array_equal(_cross3(np.array([1.0, 0, 0]), np.array([0, 1.0, 0])), [0, 0, 1.0])


def test_mod_2pi_is_np_mod_bit_for_bit():
    """prst._mod_2pi equals np.mod(x, 2 pi) bit for bit (signed zeros included) on its range
    (-2 pi, 4 pi) -- tiny negatives that round to 2 pi, exact multiples, values next to
    the ends -- and beyond it (where it falls back to np.mod), also for NaN and infinities."""
    from perception.prst import _mod_2pi
    rng = np.random.default_rng(3)
    tp = 2 * np.pi
    edge = np.array([0.0, -0.0, tp, -tp + 1e-15, np.nextafter(-tp, 0), np.nextafter(2 * tp, 0),
                     np.nextafter(tp, 0), np.nextafter(tp, 10), -1e-300, -1e-17, 1e-300, np.pi,
                     -np.pi, 3 * np.pi])
    grid = np.arange(1440) * (tp / 1440)
    cases = [edge, rng.uniform(-tp, 2 * tp, 5000), np.deg2rad(2 * 37.3) - grid,
             grid + np.pi, grid[None, :] + np.deg2rad(np.array([180.0, 90.0]))[:, None],
             rng.uniform(-30, 30, 100), np.array([np.nan, 1.0]), np.array([np.inf, 1.0]),
             np.array([-np.inf]), np.zeros(0)]
    for x in cases:
        with np.errstate(invalid="ignore"):          # (inf: np.mod's own warning)
            got, ref = _mod_2pi(x), np.mod(x, tp)
        assert got.shape == ref.shape
        assert np.array_equal(got.view(np.int64), ref.view(np.int64)) or \
            (np.isnan(ref).any() and np.array_equal(np.isnan(got), np.isnan(ref))
             and np.array_equal(got[~np.isnan(ref)].view(np.int64), ref[~np.isnan(ref)].view(np.int64)))


def test_registered_grids_cos_sin_are_computed_ones():
    """radial_profile finds the cosines and sines of the package's read-only angle grids
    itself (prst._ray_grid, fep._fep_grid): the same values as for an equal copy of the
    grid, whose trigonometry it computes; a grid made writeable again or any other array
    is computed too, so a changed grid cannot use stale values."""
    from perception.fep import _fep_grid
    from perception.prst import _cos_sin, _ray_grid, radial_profile
    for theta in (_ray_grid(1440)[0], _fep_grid(720)[1], _fep_grid(361)[1]):
        cos, sin = _cos_sin(theta)
        assert not theta.flags.writeable and not cos.flags.writeable
        assert _cos_sin(theta)[0] is cos                              # looked up, not recomputed
        copy = theta.copy()
        assert np.array_equal(cos, np.cos(copy)) and np.array_equal(sin, np.sin(copy))
        assert _cos_sin(copy)[0] is not cos
        for poly, centre in ((RECT, None), (RHOMBOID, np.array([0.09, 0.04])),
                             (RECT, np.array([0.0, 0.0]))):           # centre on a corner: general path
            assert np.array_equal(radial_profile(poly, theta, centre), radial_profile(poly, copy, centre))
    theta = _fep_grid(997)[1]
    theta.flags.writeable = True
    try:
        theta[0] = 0.5
        assert _cos_sin(theta)[0][0] == np.cos(0.5)
    finally:
        theta[0] = 0.0
        theta.flags.writeable = False


def _same_bits(a, b) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def test_profile_score_kernels_equal_the_numpy_forms_bit_for_bit():
    """The compiled reflection, rotation and axis-scan scores (fep_kernels) give the
    numpy forms' values bit for bit (tests/_reference.py): on-grid and interpolated axes,
    angles beyond [0, 360), thin and many-sided polygons, thresholds from none to all."""
    from _reference import axes_scan_ref, reflection_scores_ref, rotation_scores_ref
    from perception.prst import _axes_scan, _profile, _reflection_scores_profile, \
        _rotation_scores_profile
    rng = np.random.default_rng(21)
    shapes = [SQUARE, RECT, RHOMBUS, RHOMBOID, np.array([[0, 0], [1, 0], [0.5, 1e-3]], float)]
    for trial in range(60):
        if trial < len(shapes):
            poly = shapes[trial]
        else:
            k = int(rng.integers(3, 16))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            poly = np.c_[np.cos(ang), np.sin(ang) * rng.uniform(0.05, 1)] * rng.uniform(0.01, 2)
        theta, r, _ = _profile(poly)
        axes = np.r_[rng.uniform(-400, 400, 5), np.arange(0, 180, 0.5)[rng.integers(0, 360, 4)],
                     0.0, 45.0, 90.0, 180.0, -90.0, 0.125]
        assert _same_bits(_reflection_scores_profile(theta, r, axes),
                          reflection_scores_ref(theta, r, axes))
        angles = np.r_[180.0, 90.0, 0.0, 360.0, rng.uniform(-800, 800, 3)]
        assert _same_bits(_rotation_scores_profile(theta, r, angles),
                          rotation_scores_ref(theta, r, angles))
        for thr in (0.0, rng.uniform(0.8, 1.0), 1.0):
            a, s, lo, hi = _axes_scan(theta, r, thr)
            ra, rs, rlo, rhi = axes_scan_ref(theta, r, thr)
            assert _same_bits(a, ra) and _same_bits(s, rs) and lo == rlo and hi == rhi


def test_pairwise_sum_kernel_is_numpys_sum_bit_for_bit():
    """numeric_kernels.add_reduce (the fep kernels' sums) adds in numpy's pairwise order:
    the same bits as np.add.reduce for every length (blocks of 8 and 128, their halves, the
    stack beyond four halvings) and sign mix."""
    from perception.numeric_kernels import add_reduce

    def pairwise_sum(a):
        return add_reduce(a, 0, len(a))
    rng = np.random.default_rng(4)
    for n in list(range(0, 300)) + [1023, 1024, 1025, 1440, 2047, 2048, 4097, 9596, 40000]:
        a = rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 6, n)
        assert pairwise_sum(a) == np.add.reduce(a)
    assert str(pairwise_sum(np.array([-0.0]))) == str(np.add.reduce(np.array([-0.0])))


def test_radial_profile_and_convexity_kernels_equal_the_numpy_forms():
    """radial_profile (compiled edge search) gives the numpy form's distances bit for bit,
    and _strictly_convex_ccw the same verdicts: random hulls, hulls with repeated vertices
    (zero-length edges), centres at the centroid, the vertex mean, on a corner (the
    general path) and outside; the FEP and PRST grids and an unsorted one."""
    from _reference import radial_profile_ref, strictly_convex_ccw_ref
    from perception.fep import _fep_grid
    from perception.prst import _ray_grid, _strictly_convex_ccw, radial_profile
    rng = np.random.default_rng(9)
    grids = [_fep_grid(720)[1], _ray_grid(1440)[0], rng.uniform(-1, 7, 100), np.zeros(0)]
    for trial in range(300):
        pts = rng.standard_normal((int(rng.integers(3, 40)), 2)) * rng.uniform(0.01, 1, 2)
        poly = convex_polygon(pts)
        if trial % 5 == 0:
            poly = np.repeat(poly, 2, axis=0)
        for theta in grids:
            for c in (None, poly.mean(0), poly[0], poly[0] * 1.5):
                assert np.array_equal(radial_profile(poly, theta, c),
                                      radial_profile_ref(poly, theta, c))
        for q in (pts[:int(rng.integers(3, len(pts) + 1))], poly, poly[::-1]):
            q = np.ascontiguousarray(q)
            assert _strictly_convex_ccw(q) == strictly_convex_ccw_ref(q)


_SCRATCH_SCRIPT = """
import resource, sys
import numpy as np
from perception.prst import _profile, _reflection_scores_profile, _rotation_scores_profile
which = sys.argv[1]
theta, r, _ = _profile(np.array([[0, 0], [0.16, 0], [0.16, 0.1], [0, 0.1]], float))
f = _reflection_scores_profile if which == "reflection" else _rotation_scores_profile
n = int(400e6 / 8 / len(theta))          # axes whose rows of mirror angles would take 400 MB
axes = 0.001 + 90.0 * np.arange(n) / n   # all off the sample grid (interpolated)
f(theta, r, axes[:8])                    # compiled or loaded before the high-water mark
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
s = f(theta, r, axes)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
assert np.all((s >= 0) & (s <= 1))
print((after - before) / 1024.0)
"""


@pytest.mark.parametrize("which", ["reflection", "rotation"])
def test_profile_score_kernels_scratch_does_not_grow_with_the_number_of_axes(which):
    """Many interpolated axes (a fine ``step_deg``): the kernels score them one row of
    mirror angles at a time, so the peak memory stays far below the 400 MB that all rows
    at once would take (it was 876 MB for ``symmetry_axes(RECT, step_deg=0.003)``)."""
    import os
    import subprocess
    import sys
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [os.path.dirname(os.path.dirname(os.path.abspath(__file__))), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", _SCRATCH_SCRIPT, which], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    grown_mb = float(out.stdout.split()[-1])
    assert grown_mb < 50.0, grown_mb
