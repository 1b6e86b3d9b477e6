"""Group objects of concepts.groups and the {e} element."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from perception.errors import ParameterError, WreathError
from concepts.element import Element
from concepts.groups import (BoxRotations, CubeRotations, Cyclic, Dihedral, DirectProduct, HalfTurn,
                             Identity, Reflection, SO2, SO3, Translation, apply_matrix,
                             group_from_dict, reflection_matrix, rotation_matrix)

FINITE = [Identity(), Reflection((1, 0, 0)), HalfTurn(), Cyclic(3), Cyclic(4, (0, 1, 1), (1, 2, 3)),
          Dihedral(4), Dihedral(3, (1, 0, 0), (0, 0, 1)), BoxRotations(), CubeRotations(),
          DirectProduct(Reflection((1, 0, 0)), Reflection((0, 1, 0)))]


@pytest.mark.parametrize("g,order", list(zip(FINITE, [1, 2, 2, 3, 4, 8, 6, 4, 24, 4])))
def test_orders_and_identity_first(g, order):
    els = g.elements()
    assert g.order == order == len(els)
    assert np.allclose(els[0], np.eye(4))
    assert g.finite


@pytest.mark.parametrize("g", FINITE)
def test_finite_groups_closed_under_composition_and_inverse(g):
    for a in g.elements():
        assert g.contains(g.inverse(a))
        for b in g.elements():
            assert g.contains(g.compose(a, b))


def test_symbols():
    assert [g.symbol for g in FINITE] == ["{e}", "Z2", "Z2", "Z3", "Z4", "D4", "D3", "D2", "O", "Z2 × Z2"]
    assert Translation(name="a").symbol == "ℝ_a" and Translation().symbol == "ℝ"
    assert SO2().symbol == "SO(2)" and SO3().symbol == "SO(3)"
    assert math.isinf(SO2().order) and math.isinf(Translation().order)


def test_z4_rotates_quarter_turns():
    z4 = Cyclic(4)
    p = np.array([[1.0, 0.0, 0.0]])
    got = np.vstack([z4.act(p, e) for e in z4.elements()])
    assert np.allclose(got, [[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], atol=1e-15)
    assert z4.act(p).shape == (4, 3)


def test_rotation_about_offset_axis_keeps_the_centre():
    c = np.array([0.3, -0.2, 1.5])
    m = rotation_matrix((0, 0, 1), 90.0, c)
    assert np.allclose(apply_matrix(c, m), c)
    assert np.allclose(apply_matrix(c + [1, 0, 0], m), c + [0, 1, 0])


def test_reflection_and_its_2d_line():
    r = Reflection.about_line_2d(45.0)            # mirror line y = x in the z = 0 plane
    m = r.elements()[1]
    assert np.allclose(apply_matrix([[1.0, 0.0, 0.0]], m), [[0.0, 1.0, 0.0]])
    assert np.allclose(m @ m, np.eye(4))
    assert np.allclose(reflection_matrix((0, 0, 1), (0, 0, 2))[:3, 3], [0, 0, 4])


def test_translation_segment_and_line_parameters():
    t = Translation(start_m=(1.0, 1.0, 0.0), end_m=(4.0, 5.0, 0.0))
    assert t.length_m == pytest.approx(5.0)
    assert np.allclose(t.end_m, [4, 5, 0])
    a, b, c = t.line_2d()
    for p in (t.start_m, t.end_m, (t.start_m + t.end_m) / 2):
        assert a * p[0] + b * p[1] + c == pytest.approx(0.0, abs=1e-12)
    assert math.hypot(a, b) == pytest.approx(1.0)
    pa, pb, pc, pd = t.plane_params((0, 0, 1))
    assert pa * 4 + pb * 5 + pd == pytest.approx(0.0, abs=1e-12) and pc == pytest.approx(0.0)
    assert np.allclose(t.element(2.0)[:3, 3], [1.2, 1.6, 0.0])
    assert t.contains(t.element(-7.0))
    off = np.eye(4)
    off[:3, 3] = [0.0, 0.0, 1.0]
    assert t.distance(off) == pytest.approx(1.0) and not t.contains(off)


def test_continuous_group_membership():
    so2 = SO2((0, 0, 1), (1, 0, 0))
    assert so2.distance(so2.element(33.3)) < 1e-12
    assert so2.distance(rotation_matrix((1, 0, 0), 30.0)) > 0.1
    so3 = SO3()
    for m in so3.sample(10, rng=3):
        assert so3.distance(m) < 1e-12
        assert abs(np.linalg.det(m[:3, :3]) - 1) < 1e-12
    assert so3.distance(reflection_matrix((0, 0, 1))) > 0.5
    # deterministic sample without rng; a different sample with rng
    assert np.array_equal(np.stack(so3.sample(5)), np.stack(so3.sample(5)))


def test_cube_rotations_map_the_cube_onto_itself():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    c = np.array([0.1, 0.2, 1.0])
    g = CubeRotations(q.T, c)
    corners = c + (np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) @ q.T)
    key = lambda p: sorted(map(tuple, np.round(p, 9)))
    for e in g.elements():
        assert key(apply_matrix(corners, e)) == key(corners)
    # the box group is the subgroup of half-turns
    b = BoxRotations(q.T, c)
    assert all(g.contains(e) for e in b.elements())


@pytest.mark.parametrize("g", FINITE + [Translation((1, 2, 3), start_m=(0, 0, 1), length_m=0.3, name="b"),
                                       SO2((0, 1, 0), (1, 1, 1)), SO3((0, 0, 2))])
def test_group_dict_round_trip(g):
    d = g.to_dict()
    g2 = group_from_dict(d)
    assert g2.to_dict() == d and g2 == g


def test_bad_parameters_raise_wreath_errors():
    with pytest.raises(ParameterError):
        Cyclic(0)
    with pytest.raises(ParameterError):
        Translation((0, 0, 0))
    with pytest.raises(ParameterError):
        Translation(start_m=(1, 1, 1), end_m=(1, 1, 1))
    with pytest.raises(ParameterError):
        SO2(axis=(np.nan, 0, 1))
    with pytest.raises(WreathError):
        group_from_dict({"type": "Nope"})
    with pytest.raises(WreathError):
        group_from_dict({"type": "Cyclic", "n": 4})
    with pytest.raises(ParameterError):
        DirectProduct(SO2(), Reflection())
    with pytest.raises(ParameterError, match="commute"):   # mirrors at 60 deg generate D3
        DirectProduct(Reflection((1, 0, 0)), Reflection((0.5, math.sqrt(3) / 2, 0)))
    with pytest.raises(TypeError):
        SO2().elements()


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 12), st.floats(-1, 1), st.floats(-1, 1), st.floats(0.1, 1))
def test_cyclic_and_dihedral_orders(n, ax, ay, az):
    axis = (ax, ay, az)
    assert Cyclic(n, axis).order == n
    d = Dihedral(n, axis)
    assert d.order == 2 * n
    for a in d.elements():
        assert d.contains(d.elements()[-1] @ a)        # composition stays in the group
        assert d.contains(np.linalg.inv(a))
    # reflections are involutions, the rotation generates the cyclic part
    refl = d.elements()[n:]
    assert all(np.allclose(r @ r, np.eye(4)) for r in refl)


def test_element_properties_and_transform():
    e = Element(position=(1, 0, 0), normal=(0, 0, 2), colour=(255, 0, 0), grey=128, binary=True,
                textures=[[[0.0, 1.0], [1.0, 0.0]]], parents=("Z4",), properties={"edge": True})
    assert e.normal == (0.0, 0.0, 1.0) and e.grey == 128.0 and e.binary is True
    m = Cyclic(4).elements()[1]
    moved = e.transformed(m)
    assert np.allclose(moved.position, (0, 1, 0)) and np.allclose(moved.normal, (0, 0, 1))
    assert moved.colour == e.colour and moved.properties == {"edge": True}
    assert e.with_parent("ℝ").parents == ("Z4", "ℝ")
    assert Element.from_dict(e.to_dict()) == e
    with pytest.raises(ParameterError):
        Element(position=(1, 2))
    with pytest.raises(ParameterError):
        Element(normal=(0, 0, 0))
    with pytest.raises(ParameterError):
        Element.from_dict({"normal": [0, 0, 1]})
