"""The concept library: templates, what they assert, and the shapes they generate."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from perception.errors import ParameterError
from concepts import library as lib
from concepts.library import (FACE_CONCEPTS, OBJECT_CONCEPTS, PROPERTIES, template, templates)
from bayes.cli import main


def test_names_levels_and_order():
    assert FACE_CONCEPTS == ("square", "rectangle", "rhombus", "rhomboid", "quadrilateral", "circle")
    assert OBJECT_CONCEPTS == ("cube", "box", "prism", "cylinder", "sphere")
    assert [t.name for t in templates("face")] == list(FACE_CONCEPTS)
    assert [t.name for t in templates("object")] == list(OBJECT_CONCEPTS)
    assert len(templates()) == 11
    assert all(t.level == "face" for t in templates("face"))
    with pytest.raises(ParameterError, match="unknown concept"):
        template("triangle")
    with pytest.raises(ParameterError):
        templates("scene")


def test_properties_are_well_formed():
    face = {"sides_straight", "sides_equal", "opposite_sides_equal", "angles_right",
            "opposite_sides_parallel", "diagonal_axes", "side_axes", "four_corners", "radius_constant",
            "flat", "sides_equal_adjacent", "adjacent_right", "side_families_right",
            "side_families_equal"}
    obj = {"faces_congruent", "dihedral_right", "planar", "curved", "cylinder_fit", "sphere_fit"}
    assert {k for k, p in PROPERTIES.items() if p.level == "face"} == face
    assert {k for k, p in PROPERTIES.items() if p.level == "object"} == obj
    assert all(p.unit in ("m", "deg", "1") and p.description for p in PROPERTIES.values())
    assert PROPERTIES["angles_right"].unit == "deg" and PROPERTIES["sides_equal"].unit == "m"


@pytest.mark.parametrize("t", templates(), ids=lambda t: t.name)
def test_templates_are_generic(t):
    # every assertion is a known property of the template's level, a plain bool
    for prop, v in t.asserts.items():
        assert PROPERTIES[prop].level == t.level and isinstance(v, bool)
    assert t.notation == t.tree.notation()
    if t.level == "object":
        assert all(k in FACE_CONCEPTS and w > 0 for k, w in t.face_concepts.items())
        if t.face_concepts:
            assert sum(t.face_concepts.values()) == pytest.approx(1.0)
    else:
        assert t.face_concepts == {}
    json.dumps(t.to_dict(), allow_nan=False)


# the assertion table of the brief
EXPECTED = {
    "square": dict(sides_equal=True, angles_right=True, diagonal_axes=True, side_axes=True,
                   sides_straight=True, opposite_sides_equal=True, opposite_sides_parallel=True,
                   four_corners=True, radius_constant=False),
    "rectangle": dict(sides_equal=False, angles_right=True, diagonal_axes=False, side_axes=True,
                      opposite_sides_equal=True, opposite_sides_parallel=True),
    "rhombus": dict(sides_equal=True, angles_right=False, diagonal_axes=True, side_axes=False),
    "rhomboid": dict(opposite_sides_equal=True, opposite_sides_parallel=True, sides_equal=False,
                     angles_right=False, diagonal_axes=False, side_axes=False),
    "quadrilateral": dict(four_corners=True, opposite_sides_parallel=False),
    "circle": dict(radius_constant=True, four_corners=False),
    "cube": dict(faces_congruent=True, dihedral_right=True, planar=True),
    "box": dict(dihedral_right=True, planar=True),
    "prism": dict(planar=True, cylinder_fit=False),
    "cylinder": dict(cylinder_fit=True),
    "sphere": dict(sphere_fit=True),
}


@pytest.mark.parametrize("name", list(EXPECTED))
def test_assertions_match_the_brief(name):
    t = template(name)
    for k, v in EXPECTED[name].items():
        assert t.asserts[k] is v, (name, k)


def test_view_dependent_properties_make_no_claim():
    # a prism's base meets its sides at 90 deg (half its views show right dihedrals
    # only); a box's visible faces may be congruent (a w x w x h box's two sides)
    assert "dihedral_right" not in template("prism").asserts
    assert "faces_congruent" not in template("prism").asserts
    assert "faces_congruent" not in template("box").asserts


def test_every_pair_of_face_concepts_differs_in_some_assertion():
    ts = templates("face")
    for i, a in enumerate(ts):
        for b in ts[i + 1:]:
            common = set(a.asserts) & set(b.asserts)
            assert any(a.asserts[k] != b.asserts[k] for k in common), (a.name, b.name)


def test_face_concepts_of_objects():
    assert template("cube").face_concepts == {"square": 1.0}
    box = template("box").face_concepts
    assert box["rectangle"] > box["square"] > 0
    prism = template("prism").face_concepts
    assert {"rhombus", "rhomboid", "rectangle"} <= set(prism)
    assert template("cylinder").face_concepts == {"circle": 1.0}


# ----------------------------------------------------------------------------- generate()
def _segments(tree):
    return [(a, b) for kind, *rest in tree.primitives(8) if kind == "segment" for a, b in [rest]]


def test_square_generates_four_equal_sides_at_right_angles():
    s = 0.23
    segs = _segments(lib.square_tree(s, (0.1, 0.2, 1.0), (1, 1, 0), (0, 0, 1)))
    assert len(segs) == 4
    d = [b - a for a, b in segs]
    assert np.allclose([np.linalg.norm(x) for x in d], s, atol=1e-12)
    for i in range(4):
        assert abs(d[i] @ d[(i + 1) % 4]) < 1e-12
        assert np.allclose(segs[i][1], segs[(i + 1) % 4][0], atol=1e-12)   # a closed loop


@pytest.mark.parametrize("a,b", [(0.3, 0.1), (1.0, 0.5)])
def test_rectangle_generates_a_by_b(a, b):
    segs = _segments(lib.rectangle_tree(a, b))
    L = sorted(np.linalg.norm(q - p) for p, q in segs)
    assert np.allclose(L, [b, b, a, a], atol=1e-12)
    p = lib.rectangle_tree(a, b).generate(10)
    assert np.allclose(np.max(np.abs(p[:, :2]) / [a / 2, b / 2], axis=1), 1.0)


@pytest.mark.parametrize("alpha", [65.0, 110.0])
def test_rhombus_and_rhomboid_angles(alpha):
    segs = _segments(lib.rhombus_tree(0.2, alpha))
    assert np.allclose([np.linalg.norm(q - p) for p, q in segs], 0.2, atol=1e-12)
    segs = _segments(lib.rhomboid_tree(0.3, 0.2, alpha))
    L = sorted(np.linalg.norm(q - p) for p, q in segs)
    assert np.allclose(L, [0.2, 0.2, 0.3, 0.3], atol=1e-12)
    # interior angles alpha and 180 - alpha
    corners = lib.parallelogram_corners(0.3, 0.2, alpha, (0, 0, 0), (1, 0, 0), (0, 1, 0))
    e1, e2 = corners[1] - corners[0], corners[3] - corners[0]
    ang = math.degrees(math.acos(e1 @ e2 / np.linalg.norm(e1) / np.linalg.norm(e2)))
    assert ang == pytest.approx(alpha)
    seg_set = {tuple(np.round(np.r_[p, q], 9)) for p, q in segs} | \
              {tuple(np.round(np.r_[q, p], 9)) for p, q in segs}
    for i in range(4):
        assert tuple(np.round(np.r_[corners[i], corners[(i + 1) % 4]], 9)) in seg_set


def test_circle_cylinder_and_sphere_radii():
    c = np.array([0.1, -0.2, 1.3])
    axis = np.array([0.0, -0.6, -0.8])
    p = lib.circle_tree(0.07, c, axis).generate(40)
    assert np.allclose(np.linalg.norm(p - c, axis=1), 0.07) and np.allclose((p - c) @ axis, 0.0)
    r, h = 0.05, 0.12
    p = lib.cylinder_tree(r, h, c, axis).generate(30)
    t = (p - c) @ axis
    radial = np.linalg.norm((p - c) - np.outer(t, axis), axis=1)
    assert np.allclose(radial, r, atol=1e-12)
    assert t.min() == pytest.approx(0.0, abs=1e-12) and t.max() == pytest.approx(h)
    p = lib.sphere_tree(0.09, c).generate(200)
    assert len(p) == 200 and np.allclose(np.linalg.norm(p - c, axis=1), 0.09, atol=1e-12)
    # spread over the whole sphere
    assert np.all(np.abs(np.mean(p - c, axis=0)) < 0.01)


def test_cube_generates_its_twelve_edges():
    s = 0.2
    t = lib.cube_tree(s)
    segs = _segments(t)
    assert len(segs) == 12
    assert np.allclose([np.linalg.norm(q - p) for p, q in segs], s)
    p = t.generate(10)
    assert np.allclose(np.sort(np.abs(p), axis=1)[:, 1:], s / 2)   # on edges: two coords at ±s/2


def test_box_and_prism_generate_their_edges():
    w, d, h = 0.3, 0.2, 0.1
    segs = _segments(lib.box_tree(w, d, h))
    assert len(segs) == 12
    L = sorted(np.round([np.linalg.norm(q - p) for p, q in segs], 12))
    assert L == [h] * 4 + [d] * 4 + [w] * 4
    segs = _segments(lib.prism_tree(0.3, 0.2, 60.0, 0.1))
    assert len(segs) == 12
    L = sorted(np.round([np.linalg.norm(q - p) for p, q in segs], 12))
    assert L == [0.1] * 4 + [0.2] * 4 + [0.3] * 4
    assert lib.prism_tree(0.2, 0.2, 60.0, 0.1).fibers[0].notation() == "{e} ≀ ℝ ≀ (Z2 × Z2)"


def test_constructors_reject_bad_sizes():
    with pytest.raises(ParameterError):
        lib.square_tree(0.0)
    with pytest.raises(ParameterError):
        lib.rectangle_tree(-1.0, 1.0)
    with pytest.raises(ParameterError):
        lib.rhombus_tree(1.0, 180.0)
    with pytest.raises(ParameterError):
        lib.square_tree(1.0, u=(1, 0, 0), v=(2, 0, 0))
    with pytest.raises(ParameterError):
        lib.sphere_tree(float("nan"))


# ----------------------------------------------------------------------------- CLI
def test_cli_concept_list_show_and_json(capsys):
    assert main(["concept"]) == 0
    out = capsys.readouterr().out
    assert all(n in out for n in FACE_CONCEPTS + OBJECT_CONCEPTS) and "{e} ≀ ℝ ≀ Z4" in out
    assert main(["concept", "square"]) == 0
    out = capsys.readouterr().out
    assert "notation: {e} ≀ ℝ ≀ Z4" in out and "└─ Z4" in out and "sides_equal" in out
    assert main(["concept", "box", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["name"] == "box" and doc["asserts"]["dihedral_right"] is True
    assert doc["face_concepts"]["rectangle"] == pytest.approx(0.85)
    assert doc["notation"] == template("box").notation
    assert main(["concept", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["concepts"]) == 11


def test_cli_unknown_concept_is_one_line_exit_2(capsys):
    assert main(["concept", "hexagon"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "hexagon" in err and "Traceback" not in err


def test_a_prism_side_may_look_square_as_a_box_face_may():
    """A prism's a x h side is a rectangle of any aspect: near-square sides must not
    make a cube of a prism (the square weight is the box's share of its rectangles)."""
    box, prism = template("box").face_concepts, template("prism").face_concepts
    assert prism["square"] > 0
    ratio_box = box["square"] / (box["square"] + box["rectangle"])
    ratio_prism = prism["square"] / (prism["square"] + prism["rectangle"])
    assert ratio_prism == pytest.approx(ratio_box, rel=0.2)
    assert prism["rhomboid"] + prism["rhombus"] > prism["square"]
