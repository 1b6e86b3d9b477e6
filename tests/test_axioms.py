"""Group axioms on transformations (concepts.axioms)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from perception.errors import GroupAxiomError, ParameterError
from concepts.axioms import (AXIOMS, check_group, data_group, generate_group, group_symbol,
                             require_group, symmetries_2d)
from concepts.groups import (BoxRotations, CubeRotations, Cyclic, Dihedral, SO2, Translation,
                             reflection_matrix, rotation_matrix, translation_matrix)


def rz(a):
    return rotation_matrix((0, 0, 1), a)


@pytest.mark.parametrize("elements", [Cyclic(4).elements(), Dihedral(4).elements(),
                                      CubeRotations().elements(), BoxRotations().elements()],
                         ids=["Z4", "D4", "cube24", "box4"])
def test_finite_groups_satisfy_the_axioms(elements):
    rep = check_group(elements)
    assert rep.is_group and rep.failed == ()
    assert all(rep.errors[a] < 1e-9 for a in AXIOMS)
    assert rep.n == len(elements)
    require_group(elements)   # does not raise


def test_cube_rotation_group_has_24_elements_and_holds():
    els = CubeRotations(center_m=(0.2, 0.0, 1.0)).elements()
    assert len(els) == 24 and check_group(els).is_group


def test_samples_of_continuous_groups_satisfy_the_axioms():
    r = Translation((1.0, 2.0, 0.5))
    assert check_group(r.sample(8, rng=1), group=r).is_group
    so2 = SO2((0, 1, 0), (0.5, 0, 1))
    assert check_group(so2.sample(9, rng=2), group=so2).is_group
    # but the same samples are not a finite group by themselves
    assert "closure" in check_group(so2.sample(9, rng=2)).failed


def test_closure_fails_for_0_90_180():
    rep = check_group([rz(0), rz(90), rz(180)])
    assert not rep.is_group and "closure" in rep.failed
    assert rep.errors["closure"] == pytest.approx(1.0, abs=1e-9)   # 90 + 180 = 270 is 1 from the nearest
    assert "identity" not in rep.failed and "associativity" not in rep.failed
    with pytest.raises(GroupAxiomError, match="closure"):
        require_group([rz(0), rz(90), rz(180)])


def test_identity_fails_without_the_identity():
    rep = check_group([rz(90), rz(180), rz(270)])
    assert "identity" in rep.failed and rep.errors["identity"] > 0.5
    with pytest.raises(GroupAxiomError, match="identity"):
        require_group([rz(90), rz(180), rz(270)])


def test_inverses_fail_for_a_non_invertible_matrix():
    p = np.eye(4)
    p[2, 2] = 0.0     # projection onto z = 0: idempotent, so closure and identity hold
    rep = check_group([np.eye(4), p])
    assert rep.failed == ("inverses",) and rep.errors["inverses"] == np.inf
    assert "inverses" in rep.message()
    with pytest.raises(GroupAxiomError, match="inverses"):
        require_group([np.eye(4), p], name="projections")


def test_associativity_fails_for_a_non_associative_operator():
    op = lambda a, b: a @ b.T     # noqa: E731  closed on rotations but not associative
    rep = check_group(Cyclic(4).elements(), operator=op)
    assert "associativity" in rep.failed and rep.errors["associativity"] > 0.5


def test_tolerance_decides():
    rng = np.random.default_rng(0)
    noisy = []
    for m in Cyclic(4).elements():
        m = m.copy()
        m[:3] += 1e-4 * rng.normal(size=(3, 4))     # measured rotations, 1e-4 off
        noisy.append(m)
    assert not check_group(noisy, tol=1e-6).is_group
    assert check_group(noisy, tol=1e-2).is_group


def test_bad_input():
    with pytest.raises(ParameterError):
        check_group([])
    with pytest.raises(ParameterError):
        check_group([np.eye(3)])
    with pytest.raises(ParameterError):
        check_group([np.full((4, 4), np.nan)])
    with pytest.raises(ParameterError):
        check_group([np.eye(4)], tol=0)


def test_generate_group_smallest_groups():
    assert len(generate_group([rz(90)])) == 4
    assert len(generate_group([rz(120)])) == 3
    d4 = generate_group([rz(90), reflection_matrix((1, 0, 0))])
    assert len(d4) == 8 and check_group(d4).is_group
    cube = generate_group([rotation_matrix((0, 0, 1), 90), rotation_matrix((1, 0, 0), 90)])
    assert len(cube) == 24 and check_group(cube).is_group
    assert all(CubeRotations().contains(m) for m in cube)
    # the data's {0, 90, 180} closes to Z4
    assert len(generate_group([rz(0), rz(90), rz(180)])) == 4
    assert np.allclose(generate_group([rz(90)])[0], np.eye(4))


def test_generate_group_caps_infinite_groups():
    with pytest.raises(GroupAxiomError, match="max_order"):
        generate_group([rz(360.0 / np.pi)], max_order=200)
    with pytest.raises(GroupAxiomError, match="max_order"):
        generate_group([translation_matrix((0.1, 0, 0))], max_order=50)
    p = np.eye(4)
    p[0, 0] = 0.0
    with pytest.raises(GroupAxiomError, match="invertible"):
        generate_group([p])


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 10), st.floats(-1, 1), st.floats(-1, 1), st.floats(0.2, 1),
       st.booleans())
def test_generated_cyclic_and_dihedral_groups_hold(n, ax, ay, az, mirror):
    axis = np.array([ax, ay, az])
    gens = [rotation_matrix(axis, 360.0 / n)]
    if mirror:
        t = np.cross(axis, [1.0, 0.0, 0.0])
        gens.append(reflection_matrix(t if np.linalg.norm(t) > 1e-6 else [0, 1, 0]))
    els = generate_group(gens)
    assert len(els) == (2 * n if mirror else n)
    assert check_group(els).is_group
    # dropping one non-identity element breaks the group
    if len(els) > 2:
        assert not check_group(els[:-1]).is_group


@pytest.mark.parametrize("corners,symbol,order", [
    ([[0, 0], [1, 0], [1, 1], [0, 1]], "D4", 8),                    # square
    ([[0, 0], [2, 0], [2, 1], [0, 1]], "D2", 4),                    # rectangle
    ([[0, 0], [1, 0.6], [0, 1.2], [-1, 0.6]], "D2", 4),             # rhombus
    ([[0, 0], [2, 0], [2.5, 1], [0.5, 1]], "Z2", 2),                # rhomboid: the half-turn
    ([[0, 0], [2, 0], [1.5, 1], [0.5, 1]], "Z2", 2),                # isosceles trapezoid: a mirror
    ([[0, 0], [2, 0.1], [1.7, 1], [0.2, 0.8]], "{e}", 1),           # no symmetry
    ([[np.cos(a), np.sin(a)] for a in np.arange(6) * np.pi / 3], "D6", 12),
])
def test_the_group_of_a_shape_from_its_data(corners, symbol, order):
    els, sym, rep = data_group(corners, tol=1e-6)
    assert sym == symbol and len(els) == order and rep.is_group


def test_data_group_tolerates_measurement_noise():
    rng = np.random.default_rng(3)
    sq = np.array([[0, 0], [0.2, 0], [0.2, 0.2], [0, 0.2]]) + rng.normal(0, 5e-4, (4, 2))
    assert data_group(sq, tol=3e-3)[1] == "D4"
    assert data_group(sq, tol=1e-5)[1] in ("{e}", "Z2")
    assert group_symbol(symmetries_2d(sq, tol=3e-3)) == "D4"
    with pytest.raises(ParameterError):
        symmetries_2d([[0, 0]], tol=1e-3)
    with pytest.raises(ParameterError):
        symmetries_2d(sq, tol=0.0)
