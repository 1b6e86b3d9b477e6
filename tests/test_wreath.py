"""WreathProduct trees: notation, printing, JSON, networkx, generate() and residuals()."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from perception.errors import ParameterError
from concepts import library as lib
from concepts.element import Element
from concepts.groups import Cyclic, Identity, Translation
from concepts.wreath import Measurement, WreathProduct


def square(s=1.0):
    side = WreathProduct(Identity(Element(position=(-s / 2, -s / 2, 0.0))),
                         Translation((1.0, 0.0, 0.0), length_m=s), label="side",
                         measurements={"sides_straight": Measurement(1e-4, 2e-4, 100, "m")})
    return WreathProduct(side, Cyclic(4), label="square",
                         measurements={"sides_equal": Measurement(0.001, 0.002, 4, "m")})


def test_square_notation_walk_and_pretty():
    t = square()
    assert t.notation() == "{e} ≀ ℝ ≀ Z4"
    nodes = list(t.walk())
    assert [n.label for n in nodes] == ["square", "side"]
    assert [p for p, _ in t.walk_paths()] == ["0", "0.0"]
    txt = t.pretty()
    assert txt.splitlines()[0] == "{e} ≀ ℝ ≀ Z4"
    assert "sides_equal = 0.001" in txt and "{e} at (-0.5, -0.5, 0)" in txt
    assert t.all_measurements().keys() == {"sides_equal", "sides_straight"}
    assert t.depth() == 2


def test_notation_conventions():
    assert lib.rectangle_tree().notation() == "({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ (Z2 × Z2)"
    # identical fibers are written once; different ones joined by ⊕
    b = lib.box_tree()
    assert b.notation() == "({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ (Z2 × Z2) ≀ D2"
    mixed = WreathProduct([lib.square_tree(), lib.rectangle_tree()], Identity())
    assert mixed.notation() == "({e} ≀ ℝ ≀ Z4 ⊕ ({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ (Z2 × Z2)) ≀ {e}"
    assert lib.cylinder_tree().notation() == "{e} ≀ SO(2) ≀ ℝ"


def test_square_generate_lies_on_its_four_sides():
    s = 0.37
    t = square(s)
    p = t.generate(n=50)
    assert np.allclose(p[:, 2], 0.0)
    assert np.allclose(np.max(np.abs(p[:, :2]), axis=1), s / 2, atol=1e-12)   # on the boundary
    prims = [pr for pr in t.primitives(50) if pr[0] == "segment"]
    assert len(prims) == 4
    lengths = [np.linalg.norm(b - a) for _, a, b in prims]
    assert np.allclose(lengths, s, atol=1e-12)
    dirs = [(b - a) / np.linalg.norm(b - a) for _, a, b in prims]
    for i in range(4):
        assert abs(dirs[i] @ dirs[(i + 1) % 4]) < 1e-12       # right angles
    assert len(p) == 4 * 49                                   # shared corners merged


def test_residuals_zero_on_own_points_and_grow_with_offsets():
    t = square(0.2)
    p = t.generate(n=20)
    res = t.residuals(p, n=20)
    assert list(res) == ["0", "0.0"]
    assert res["0"].rms_m < 1e-15 and res["0.0"].max_m < 1e-15
    assert res["0.0"].n_copies == 4 and sum(res["0.0"].copy_counts) == len(p)
    assert max(res["0.0"].straightness_rms_m) < 1e-15
    assert max(res["0.0"].direction_deviation_deg) < 1e-6
    assert max(abs(x) for x in res["0.0"].length_deviation_m) < 1e-12
    # move every point 2 mm outwards: the distance is 2 mm at every level
    q = p.copy()
    q[:, :2] *= (0.1 + 0.002) / 0.1
    res = t.residuals(q, n=20)
    assert res["0"].max_m == pytest.approx(0.002 * math.sqrt(2), rel=1e-6)
    assert res["0.0"].rms_m > 0.0015
    # a longer side shows in the length deviation
    long = lib.square_tree(0.24).generate(n=20)
    assert min(t.residuals(long, n=20)["0.0"].length_deviation_m) > 0.03


def test_networkx_export():
    t = lib.rectangle_tree(0.3, 0.2)
    g = t.to_networkx()
    assert set(g.nodes) == {"0", "0.0", "0.1", "0.0.0", "0.1.0"}
    assert g.nodes["0"]["group"] == "Z2 × Z2" and g.nodes["0.0"]["group"] == "ℝ_a"
    assert g.nodes["0.0.0"]["kind"] == "element" and g.nodes["0.0.0"]["group"] == "{e}"
    assert set(g.successors("0")) == {"0.0", "0.1"}
    assert g.graph["notation"] == t.notation()
    assert all("measurements" in d and "label" in d for _, d in g.nodes(data=True))


def test_measurement_encoding_and_errors():
    m = Measurement(float("nan"), float("inf"), 3, "deg")
    m2 = Measurement.from_dict(json.loads(json.dumps(m.to_dict())))
    assert math.isnan(m2.value) and m2.sigma == math.inf and m2.unit == "deg"
    assert Measurement(2.0, 1.0, 1, "m").z == 2.0
    with pytest.raises(ParameterError):
        Measurement.from_dict({"value": 1.0})
    with pytest.raises(ParameterError):
        WreathProduct.from_json("{not json")
    with pytest.raises(ParameterError):
        WreathProduct.from_json('{"a": 1}')
    with pytest.raises(ParameterError):
        WreathProduct([], Cyclic(4))
    with pytest.raises(ParameterError):
        WreathProduct(Identity(), "Z4")
    with pytest.raises(ParameterError):
        WreathProduct(Identity(), Cyclic(4), measurements={"x": 1.0})
    with pytest.raises(ParameterError):
        square().generate(n=1)
    with pytest.raises(ParameterError):
        square().residuals(np.zeros((0, 3)))


# ----------------------------------------------------------------------------- hypothesis
pos = st.floats(0.01, 3.0, allow_nan=False)
coord = st.floats(-2.0, 2.0, allow_nan=False)
angle = st.floats(5.0, 175.0, allow_nan=False)
unit_vec = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
    lambda v: np.linalg.norm(v) > 0.1)


@st.composite
def frames(draw):
    u = np.array(draw(unit_vec))
    w = np.array(draw(unit_vec))
    if np.linalg.norm(np.cross(u, w)) < 0.1 * np.linalg.norm(u) * np.linalg.norm(w):
        w = np.cross(u, [0.3, 0.5, 0.7]) + 0.0
        if np.linalg.norm(w) < 1e-3:
            w = np.cross(u, [1.0, 0.0, 0.0])
    c = np.array([draw(coord), draw(coord), draw(coord)])
    return c, u, w


@st.composite
def measurements(draw):
    keys = draw(st.lists(st.sampled_from(sorted(lib.PROPERTIES)), max_size=4, unique=True))
    vals = st.one_of(st.floats(0, 10, allow_nan=False), st.just(float("nan")), st.just(float("inf")))
    return {k: Measurement(draw(vals), draw(st.floats(0, 1)), draw(st.integers(0, 10000)),
                           lib.PROPERTIES[k].unit) for k in keys}


@st.composite
def trees(draw):
    c, u, w = draw(frames())
    kind = draw(st.sampled_from(["square", "rectangle", "rhombus", "rhomboid", "quad", "circle",
                                 "cube", "box", "prism", "cylinder", "sphere"]))
    if kind == "square":
        t = lib.square_tree(draw(pos), c, u, w)
    elif kind == "rectangle":
        t = lib.rectangle_tree(draw(pos), draw(pos), c, u, w)
    elif kind == "rhombus":
        t = lib.rhombus_tree(draw(pos), draw(angle), c, u, w)
    elif kind == "rhomboid":
        t = lib.rhomboid_tree(draw(pos), draw(pos), draw(angle), c, u, w)
    elif kind == "quad":
        t = lib.quadrilateral_tree(c + np.array([[0, 0, 0], [draw(pos), 0, 0],
                                                 [draw(pos), draw(pos), 0], [0, draw(pos), 0]]))
    elif kind == "circle":
        t = lib.circle_tree(draw(pos), c, u)
    elif kind == "cube":
        t = lib.cube_tree(draw(pos), c, np.array([u, w, np.cross(u, w)]))
    elif kind == "box":
        t = lib.box_tree(draw(pos), draw(pos), draw(pos), c, np.array([u, w, np.cross(u, w)]))
    elif kind == "prism":
        t = lib.prism_tree(draw(pos), draw(pos), draw(angle), draw(pos), c,
                           np.array([u, w, np.cross(u, w)]))
    elif kind == "cylinder":
        t = lib.cylinder_tree(draw(pos), draw(pos), c, u)
    else:
        t = lib.sphere_tree(draw(pos), c)
    for node in t.walk():
        node.measurements = draw(measurements())
        node.attrs["note"] = draw(st.text(max_size=5))
    # {e} elements with the paper's properties on a leaf (e.g. an FIO path)
    leaf_node = next(n for n in t.walk() if isinstance(n.fibers[0], Identity))
    leaf = leaf_node.fibers[0]
    path = tuple(Element(position=(draw(coord), draw(coord), draw(coord)),
                         normal=draw(st.one_of(st.none(), unit_vec)),
                         colour=draw(st.one_of(st.none(), st.tuples(*[st.integers(0, 255)] * 3))),
                         grey=draw(st.one_of(st.none(), st.floats(0, 255))),
                         binary=draw(st.one_of(st.none(), st.booleans())),
                         textures=draw(st.lists(st.lists(st.lists(st.floats(0, 1), min_size=2, max_size=2),
                                                         min_size=2, max_size=2), max_size=1)),
                         parents=(leaf_node.control.symbol,),
                         properties={"k": draw(st.integers(-5, 5))})
                 for _ in range(draw(st.integers(0, 3))))
    leaf_node.fibers = (Identity(leaf.element, path=path),) + leaf_node.fibers[1:]
    if draw(st.booleans()):
        t = WreathProduct([t, lib.square_tree(draw(pos))], Identity(), label=draw(st.text(max_size=8)))
    return t


@settings(max_examples=60, deadline=None)
@given(trees())
def test_json_round_trip_is_exact(t):
    text = t.to_json()
    t2 = WreathProduct.from_json(text)
    assert t2 == t
    assert t2.to_json() == text
    assert t2.notation() == t.notation()
    assert np.array_equal(t2.generate(n=4), t.generate(n=4))
    assert json.loads(text)["notation"] == t.notation()


@settings(max_examples=40, deadline=None)
@given(trees())
def test_residuals_of_own_generated_points_are_zero(t):
    p = t.generate(n=6)
    res = t.residuals(p, n=6)
    scale = 1.0 + float(np.max(np.abs(p)))
    for lvl in res.values():
        if not math.isnan(lvl.rms_m):
            assert lvl.max_m <= 1e-12 * scale
        for s in lvl.straightness_rms_m:
            assert math.isnan(s) or s <= 1e-9 * scale
        for d in lvl.length_deviation_m:
            assert math.isnan(d) or abs(d) <= 1e-9 * scale


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.floats(-2, 2), st.text(max_size=4)),
    lambda kids: st.one_of(st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=6), kids, max_size=4)),
    max_leaves=12)


@st.composite
def mutated_documents(draw):
    """A valid tree document with one value somewhere replaced by junk."""
    doc = lib.template(draw(st.sampled_from(lib.CONCEPTS))).tree.to_dict()
    node = doc
    for _ in range(draw(st.integers(0, 4))):
        kids = [v for v in (node.values() if isinstance(node, dict) else node)
                if isinstance(v, (dict, list)) and v]
        if not kids:
            break
        node = draw(st.sampled_from(kids))
    if isinstance(node, dict) and node:
        node[draw(st.sampled_from(sorted(node)))] = draw(json_values)
    elif isinstance(node, list) and node:
        node[draw(st.integers(0, len(node) - 1))] = draw(json_values)
    return doc


@settings(max_examples=150, deadline=None)
@given(mutated_documents())
def test_malformed_tree_documents_raise_parameter_errors(doc):
    try:
        WreathProduct.from_dict(doc)
    except ParameterError:
        pass
