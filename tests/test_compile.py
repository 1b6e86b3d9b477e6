"""Tests of bayes.compile and bayes.score: structure, CPDs, exact vs pgmpy, noiseless faces."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bayes.compile import (HypothesisSpace, Leaf, ObjectEvidence, compile_evidence,
                           compile_object, describe, evidence_from_tree,
                           face_evidence_from_measurements, hypothesis_space, pgmpy_marginals,
                           to_dot)
from bayes.score import UNKNOWN, score_network
from concepts import library
from concepts.groups import Identity
from concepts.wreath import Measurement, WreathProduct
from perception.errors import ParameterError
from perception.sensor import KINECT_V1_NOISE, SensorNoise

FACE = list(library.FACE_CONCEPTS)
OBJ = list(library.OBJECT_CONCEPTS)


def M(v, s, unit="1", n=100):
    return Measurement(v, s, n, unit)


def square_meas(noise=1.0, **changes):
    d = {"sides_straight": M(0.0004, 0.0005 * noise, "m"), "sides_equal": M(0.0, 0.001 * noise, "m"),
         "opposite_sides_equal": M(0.0, 0.001 * noise, "m"), "angles_right": M(0.0, 0.5 * noise, "deg"),
         "opposite_sides_parallel": M(0.0, 0.5 * noise, "deg"),
         "diagonal_axes": M(0.005, 0.01 * noise), "side_axes": M(0.005, 0.01 * noise),
         "four_corners": M(0.0, 0.05 * noise), "radius_constant": M(0.11, 0.005 * noise),
         "flat": M(0.0002, 0.0005 * noise, "m")}
    d.update(changes)
    return d


def face_tree_with(meas, label="face"):
    return WreathProduct(library.square_tree(0.2), Identity(), label=label, measurements=meas,
                         attrs={"level": "face"})


def object_tree_with(face_meas, obj_meas):
    faces = [face_tree_with(m, f"face {i}") for i, m in enumerate(face_meas)] or [Identity()]
    return WreathProduct(faces, Identity(), label="object", measurements=obj_meas,
                         attrs={"level": "object"})


def cube_tree(noise=1.0):
    return object_tree_with([square_meas(noise), square_meas(noise)],
                            {"faces_congruent": M(0.001, 0.002 * noise, "m"),
                             "dihedral_right": M(0.5, 1.0 * noise, "deg"),
                             "planar": M(0.01, 0.02 * noise)})


def test_space_cpds_are_distributions():
    sp = hypothesis_space()
    assert sp.face_concepts == tuple(FACE) and sp.object_concepts == tuple(OBJ)
    assert np.allclose(sp.face_given_object.sum(axis=0), 1)
    assert np.allclose(sp.face_prior_given_objects().sum(axis=0), 1)
    assert np.all((sp.face_holds > 0) & (sp.face_holds < 1))
    sq, rh = FACE.index("square"), FACE.index("rhombus")
    ar = sp.face_props.index("angles_right")
    assert sp.face_holds[ar, sq] > 0.9 and sp.face_holds[ar, rh] < 0.1
    assert sp.face_holds[ar, FACE.index("circle")] == pytest.approx(0.5)   # no claim


def test_space_rejects_bad_parameters():
    with pytest.raises(ParameterError, match="eps"):
        HypothesisSpace.from_templates(library.templates("face"), library.templates("object"),
                                       params={"eps": 0.7})


def test_structure_mirrors_the_tree():
    net = compile_object(cube_tree())
    nodes = set(net.nodes)
    assert {"O", "F0", "F1", "O_dihedral_right", "F0_angles_right", "F1_sides_equal"} <= nodes
    assert ("O", "F0") in net.edges and ("F0", "F0_angles_right") in net.edges
    assert ("F0_angles_right", "F0_angles_right_e0") in net.edges
    # every leaf has exactly one parent, a property node
    parents = {}
    for a, b in net.edges:
        parents.setdefault(b, []).append(a)
    for leaf in net.leaf_loglik:
        assert len(parents[leaf]) == 1 and "_" in parents[leaf][0]
    assert len(net.leaf_loglik) == 2 * len(square_meas()) + 3


def test_exact_posterior_matches_pgmpy_both_ways():
    tree = object_tree_with([square_meas(), square_meas(sides_equal=M(0.05, 0.001, "m"),
                                                        diagonal_axes=M(0.3, 0.01))],
                            {"faces_congruent": M(0.04, 0.002, "m"),
                             "dihedral_right": M(1.0, 1.0, "deg"), "planar": M(0.01, 0.02)})
    sp = hypothesis_space({"square": 2, "rectangle": 5, "rhombus": 1, "rhomboid": 1,
                           "quadrilateral": 1, "circle": 1},
                          {"cube": 1, "box": 3, "prism": 1, "cylinder": 1, "sphere": 1})
    net = compile_object(tree, sp, face_scales_m=[0.2, 0.2], object_scale_m=0.25)
    post = net.posterior()
    model = net.to_pgmpy()
    assert model.check_model()
    for virtual in (False, True):
        pm = pgmpy_marginals(net, virtual=virtual)
        assert np.allclose(pm["O"], post.object, atol=1e-9)
        assert np.allclose(pm["F0"], post.faces[0], atol=1e-9)
        assert np.allclose(pm["F1"], post.faces[1], atol=1e-9)
    pm = pgmpy_marginals(net, ["F1_sides_equal"])
    assert pm["F1_sides_equal"][0] == pytest.approx(post.properties["F1_sides_equal"], abs=1e-9)
    assert OBJ[int(np.argmax(post.object))] == "box"
    assert FACE[int(np.argmax(post.faces[1]))] == "rectangle"


def test_text_outputs_name_every_node():
    net = compile_object(cube_tree())
    dot = to_dot(net, net.posterior())
    text = describe(net)
    assert dot.startswith("digraph") and dot.rstrip().endswith("}")
    for n in net.nodes:
        assert f'"{n}"' in dot
        assert n in text
    assert dot.count("->") == len(net.edges)


def test_cube_scores_and_unknown():
    sc = score_network(compile_object(cube_tree()))
    assert sc.concept == "cube" and sc.probabilities["cube"] > 0.9
    assert sum(sc.probabilities.values()) == pytest.approx(1.0)
    assert sc.log_bayes_factor > 0
    assert all(f.concept == "square" for f in sc.faces)
    # curved points that neither a cylinder nor a sphere explains, no planes: unknown
    blob = object_tree_with([], {"planar": M(0.95, 0.02), "cylinder_fit": M(0.02, 0.002, "m"),
                                 "sphere_fit": M(0.025, 0.002, "m")})
    sb = score_network(compile_object(blob, object_scale_m=0.2))
    assert sb.concept == UNKNOWN and sb.map_concept in OBJ
    # the same object with a good cylinder fit is a cylinder
    cyl = object_tree_with([], {"planar": M(0.8, 0.02), "cylinder_fit": M(0.002, 0.002, "m"),
                                "sphere_fit": M(0.02, 0.002, "m")})
    assert score_network(compile_object(cyl, object_scale_m=0.2)).concept == "cylinder"
    # an object with no measurement at all is unknown
    assert score_network(compile_object(object_tree_with([], {}))).concept == UNKNOWN


def test_doubling_the_noise_widens_the_posteriors():
    def entropy(p):
        p = np.clip(p, 1e-300, 1)
        return float(-(p * np.log(p)).sum())
    # faces measured clearly (errors within their noise or far outside it): twice the
    # noise means weaker evidence and a flatter posterior
    for case in (square_meas(), square_meas(sides_equal=M(0.06, 0.001, "m"),
                                            diagonal_axes=M(0.25, 0.01)),
                 square_meas(angles_right=M(20.0, 0.5, "deg"), side_axes=M(0.2, 0.01))):
        narrow = compile_object(object_tree_with([case], {})).posterior()
        wide_case = {k: Measurement(m.value, 2 * m.sigma, m.n, m.unit) for k, m in case.items()}
        wide = compile_object(object_tree_with([wide_case], {})).posterior()
        assert entropy(wide.faces[0]) > entropy(narrow.faces[0])
        assert wide.faces[0].max() < narrow.faces[0].max()


ASSERTING = {p: [c for c in FACE if library.template(c).asserts.get(p) is True]
             for p in library.FACE_PROPERTIES}


@settings(max_examples=40, deadline=None)
@given(prop=st.sampled_from([p for p in library.FACE_PROPERTIES if ASSERTING[p]]),
       z=st.lists(st.floats(0.0, 40.0), min_size=2, max_size=5, unique=True),
       base=st.sampled_from(["square", "rectangle", "rhombus"]))
def test_posteriors_move_the_right_way_as_a_fit_error_grows(prop, z, base):
    """P(concepts asserting the property) falls, P(concepts asserting its negation) rises."""
    # the face's sides as the adjacent faces measure them agree with its own outline
    # (and so do its sides' direction families, as an outline of 5+ corners shows them)
    fam = {"side_families_right": M(0.0, 0.5, "deg"), "side_families_equal": M(0.0, 0.001, "m")}
    start = square_meas(sides_equal_adjacent=M(0.0, 0.001, "m"), **fam)
    if base == "rectangle":
        start = square_meas(sides_equal=M(0.08, 0.001, "m"), diagonal_axes=M(0.3, 0.01),
                            sides_equal_adjacent=M(0.08, 0.001, "m"),
                            **{**fam, "side_families_equal": M(0.08, 0.001, "m")})
    elif base == "rhombus":
        start = square_meas(angles_right=M(25.0, 0.5, "deg"), side_axes=M(0.3, 0.01),
                            sides_equal_adjacent=M(0.0, 0.001, "m"),
                            **{**fam, "side_families_right": M(25.0, 0.5, "deg")})
    sigma = start[prop].sigma
    yes = [FACE.index(c) for c in ASSERTING[prop]]
    no = [FACE.index(c) for c in FACE if library.template(c).asserts.get(prop) is False]
    p_yes, p_no = [], []
    for zi in sorted(z):
        meas = dict(start)
        meas[prop] = M(zi * sigma, sigma, start[prop].unit)
        post = compile_evidence(ObjectEvidence(0, (), (face_evidence_from_measurements(
            meas, 0, 0.2),)), hypothesis_space()).posterior().faces[0]
        p_yes.append(post[yes].sum())
        p_no.append(post[no].sum() if no else 0.0)
    assert np.all(np.diff(p_yes) <= 1e-9)
    assert np.all(np.diff(p_no) >= -1e-9)


def test_face_evidence_from_mixed_inputs_and_nan():
    fe = face_evidence_from_measurements({"angles_right": (0.5, 1.0),
                                          "sides_straight": [M(1e-4, 5e-4, "m"),
                                                             M(2e-4, 5e-4, "m")],
                                          "side_axes": {"value": float("nan"), "sigma": 0.01}})
    props = [l.prop for l in fe.leaves]
    assert props.count("sides_straight") == 2 and "side_axes" not in props
    assert len({l.name for l in fe.leaves}) == len(fe.leaves)


def test_evidence_from_tree_routes_levels():
    ev = evidence_from_tree(cube_tree(), object_id=7, face_ids=[3, 5])
    assert ev.id == 7 and [f.id for f in ev.faces] == [3, 5]
    assert {l.prop for l in ev.leaves} == {"faces_congruent", "dihedral_right", "planar"}
    assert all(l.name.startswith("F3_") for l in ev.faces[0].leaves)


# ----------------------------------------------------------------- noiseless faces through the builder
#: A (nearly) noiseless depth sensor for the noiseless faces: 0.1 mm axial, 0.05 px lateral.
QUIET = SensorNoise(a_m=1e-4, b_per_m=0.0, c_m=0.0, lateral_px=0.05, lateral_angle_px=0.0,
                    disparity_step_px=0.0)


def _face_from_corners(corners_2d, z=1.0, spacing=0.0019, fid=0, noise=None):
    from matplotlib.path import Path as MPath
    from concepts.build import face_tree
    from perception.features import Face, Plane
    from perception.fep import outline_face
    c = np.asarray(corners_2d, float)
    c = c - c.mean(axis=0)
    lo, hi = c.min(0), c.max(0)
    xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1e-12, spacing),
                         np.arange(lo[1], hi[1] + 1e-12, spacing))
    p = np.stack([xs.ravel(), ys.ravel()], 1)
    p = p[MPath(c).contains_points(p, radius=1e-9)]
    pts = np.column_stack([p, np.full(len(p), z)])
    plane = Plane(np.array([0.0, 0.0, -1.0]), z, pts.mean(0), len(pts), 0.0)
    noise = QUIET if noise is None else noise
    face = Face(fid, plane, pts, None, outline_face(pts, plane, noise=noise), True, distance_m=z)
    return face_tree(face, noise)


def _parallelogram(a, b, angle_deg):
    t = np.radians(angle_deg)
    return [[0, 0], [a, 0], [a + b * np.cos(t), b * np.sin(t)], [b * np.cos(t), b * np.sin(t)]]


@pytest.mark.parametrize("corners, concept", [
    (_parallelogram(0.2, 0.2, 90.0), "square"),
    (_parallelogram(0.24, 0.12, 90.0), "rectangle"),
    (_parallelogram(0.2, 0.2, 65.0), "rhombus"),
])
def test_noiseless_faces_are_recognised(corners, concept):
    from bayes.engine import Engine
    tree = _face_from_corners(corners)
    # judged by the sigmas the measurements state (no pipeline calibration: its noise
    # scales widen the Kinect pipeline's residuals, which exact points do not have)
    exact = Engine(params={"calibration": None})
    p = exact.predict_proba([tree])[0]
    assert p[FACE.index(concept)] > 0.99, dict(zip(FACE, p.round(4)))
    # the same exact points judged with the Kinect's noise at 1 m: still the MAP
    pk = exact.predict_proba([_face_from_corners(corners, noise=KINECT_V1_NOISE)])[0]
    assert FACE[int(np.argmax(pk))] == concept and pk.max() > 0.9
    assert pk.max() <= p.max() + 1e-12
    # and the calibrated engine of the pipeline agrees on the MAP
    pc = Engine().predict_proba([tree])[0]
    assert FACE[int(np.argmax(pc))] == concept


def test_measured_face_count_overrides_the_generic_vectors():
    base = hypothesis_space()
    fc = {"cylinder": [0.2, 0.7, 0.05, 0.03, 0.02]}
    sp = hypothesis_space(params={"face_count": fc})
    j = sp.object_concepts.index("cylinder")
    assert np.allclose(sp.face_count[:, j], np.array(fc["cylinder"]) / sum(fc["cylinder"]))
    k = sp.object_concepts.index("box")
    assert np.allclose(sp.face_count[:, k], base.face_count[:, k])
    with pytest.raises(ParameterError):
        hypothesis_space(params={"face_count": {"cylinder": [0.5, -0.1, 0.2, 0.2, 0.2]}})


def test_curved_share_separates_a_sphere_from_a_flat_object_with_a_curved_strip():
    # three square faces at right dihedrals plus a curved strip a sphere fits to 3 sigma,
    # a third of the points: "curved" (0.65 of the points on planes) rules out the sphere
    def obj(curved_share, **extra):
        faces = [square_meas() for _ in range(3)]
        meas = {"faces_congruent": M(0.001, 0.005, "m"), "dihedral_right": M(1.0, 1.0, "deg"),
                "planar": M(curved_share, 0.05), "sphere_fit": M(0.005, 0.0017, "m"),
                "cylinder_fit": M(0.007, 0.0017, "m"), **extra}
        return object_tree_with(faces, meas)
    p_with = score_network(compile_object(obj(0.35, curved=M(0.65, 0.05)), object_scale_m=0.2))
    p_without = score_network(compile_object(obj(0.35), object_scale_m=0.2))
    assert p_with.concept == "cube"
    assert p_with.probabilities["sphere"] < p_without.probabilities["sphere"]
    # a sphere's points are all curved: "curved" holds and favours the sphere (here with
    # a small planar speck beside the curved points)
    speck = [{"four_corners": M(1.2, 0.1), "flat": M(0.0002, 0.0005, "m")}]
    fits = {"sphere_fit": M(0.002, 0.002, "m"), "cylinder_fit": M(0.004, 0.002, "m")}
    sph = object_tree_with(speck, {"planar": M(0.97, 0.05), "curved": M(0.03, 0.05), **fits})
    no = object_tree_with(speck, {"planar": M(0.97, 0.05), **fits})
    ps = score_network(compile_object(sph, object_scale_m=0.2)).probabilities["sphere"]
    pn = score_network(compile_object(no, object_scale_m=0.2)).probabilities["sphere"]
    assert ps > pn


def test_no_planar_face_is_counted_once():
    # regression (the PCL clorox scene's largest bottle, seen without its cap, was a
    # sphere 0.78): with no planar face, "curved" is 0 for any object and the face-count
    # node already weighs that; its leaf is dropped, so the fits decide
    fits = {"planar": M(1.0, 0.05), "sphere_fit": M(0.0051, 0.00059, "m"),
            "cylinder_fit": M(0.0022, 0.00059, "m")}
    with_curved = ObjectEvidence(0, _leaves_of({**fits, "curved": M(0.0, 0.05)}), ())
    without = ObjectEvidence(0, _leaves_of(fits), ())
    space = hypothesis_space()
    net = compile_evidence(with_curved, space)
    assert not any(l.prop == "curved" for l in net.leaves())
    assert "O_curved" not in net.nodes
    p = net.posterior().object
    assert np.allclose(p, compile_evidence(without, space).posterior().object)
    # with a face in view the share is evidence again
    face = (face_evidence_from_measurements({"four_corners": M(1.2, 0.1)}, 0, 0.05),)
    net_f = compile_evidence(ObjectEvidence(0, with_curved.leaves, face), space)
    assert any(l.prop == "curved" for l in net_f.leaves())
    # pgmpy agrees on the network without the leaf
    assert np.allclose(pgmpy_marginals(net, ["O"])["O"], p, atol=1e-9)
    # with no face, a sphere that its fit explains is still a sphere
    sph = ObjectEvidence(0, _leaves_of({"planar": M(1.0, 0.05), "curved": M(0.0, 0.05),
                                        "sphere_fit": M(0.002, 0.002, "m"),
                                        "cylinder_fit": M(0.004, 0.002, "m")}), ())
    assert score_network(compile_evidence(sph, space)).probabilities["sphere"] > 0.5


def _leaves_of(meas: dict) -> tuple:
    return tuple(Leaf(f"O_{k}_e0", k, m.value, m.sigma, m.n, m.unit, 0.2) for k, m in meas.items())


# ----------------------------------------------------------------------------- face roles
def _prism_evidence(base_meas, side_meas=None, base_right=0.3, side_right=30.0, n_pairs=3):
    """A prism seen from above: a weak base face (only the properties of any outline)
    and two clear rectangular sides meeting at an oblique dihedral."""
    side = side_meas or square_meas(sides_equal=M(0.08, 0.001, "m"), diagonal_axes=M(0.3, 0.01),
                                    sides_equal_adjacent=M(0.08, 0.001, "m"))
    faces = [face_evidence_from_measurements({**base_meas, "adjacent_right": M(base_right, 0.7, "deg")},
                                             0, 0.2),
             face_evidence_from_measurements({**side, "adjacent_right": M(side_right, 0.7, "deg")}, 1, 0.2),
             face_evidence_from_measurements({**side, "adjacent_right": M(side_right, 0.7, "deg")}, 2, 0.2)]
    obj = (Leaf("O_dihedral_right_e0", "dihedral_right", side_right, 0.7, n_pairs, "deg", 0.3),
           Leaf("O_planar_e0", "planar", 0.0, 0.05, 5000, "1", 0.3))
    return ObjectEvidence(0, obj, tuple(faces))


def test_a_prism_base_is_a_parallelogram_because_its_sides_are_rectangles():
    # the base's own outline says nothing (a fragment): its role does
    weak = {"four_corners": M(1.2, 0.1), "flat": M(0.0002, 0.0005, "m")}
    net = compile_evidence(_prism_evidence(weak), hypothesis_space())
    post = net.posterior()
    assert net.has_roles and "O_base" in net.nodes
    assert OBJ[int(np.argmax(post.object))] == "prism"
    base = post.faces[0]
    # a prism's faces are 40 % parallelograms (face_concepts); as its base, ~90 %
    assert base[FACE.index("rhombus")] + base[FACE.index("rhomboid")] > 0.6
    assert all(FACE[int(np.argmax(post.faces[i]))] == "rectangle" for i in (1, 2))
    # the base role goes to the face perpendicular to both others
    assert post.base[1] > 0.7 and post.base[1] > 100 * post.base[2:].max()
    assert post.base.sum() == pytest.approx(1.0)
    # seen from the neighbours, its sides are equal: a rhombus
    eq = compile_evidence(_prism_evidence({**weak, "sides_equal_adjacent": M(0.0, 0.002, "m")}),
                          hypothesis_space()).posterior()
    assert FACE[int(np.argmax(eq.faces[0]))] == "rhombus"
    uneq = compile_evidence(_prism_evidence({**weak, "sides_equal_adjacent": M(0.06, 0.002, "m")}),
                            hypothesis_space()).posterior()
    assert FACE[int(np.argmax(uneq.faces[0]))] == "rhomboid"


def test_the_role_network_matches_pgmpy():
    weak = {"four_corners": M(1.2, 0.1), "flat": M(0.0002, 0.0005, "m"),
            "sides_equal_adjacent": M(0.01, 0.002, "m")}
    net = compile_evidence(_prism_evidence(weak), hypothesis_space())
    post = net.posterior()
    model = net.to_pgmpy()
    assert model.check_model()
    table, parents = net.cpd("O_base")
    assert parents == ["O"] and np.allclose(table.sum(axis=0), 1.0)
    pm = pgmpy_marginals(net, ["O", "F0", "F1", "F2", "O_base"])
    assert np.allclose(pm["O"], post.object, atol=1e-9)
    for i in range(3):
        assert np.allclose(pm[f"F{i}"], post.faces[i], atol=1e-9)
    assert np.allclose(pm["O_base"], post.base, atol=1e-9)
    assert "O_base" in describe(net) and '"O_base"' in to_dot(net, post)


def test_dihedral_rates_by_the_number_of_faces_compared():
    # a prism's dihedrals are right when a view shows its base and one side, not when
    # it shows three faces: the holds rate of the leaf follows how many pairs it compares
    space = hypothesis_space(params={"holds_rates": {"prism": {
        "dihedral_right": 0.4, "dihedral_right:many": 0.05, "dihedral_right:one": 0.9}}})
    j = OBJ.index("prism")
    one = [Leaf("a", "dihedral_right", 0.5, 1.0, 1, "deg", 0.3)]
    many = [Leaf("a", "dihedral_right", 0.5, 1.0, 3, "deg", 0.3)]
    assert space.object_holds_for("dihedral_right", one)[j] == pytest.approx(0.9)
    assert space.object_holds_for("dihedral_right", many)[j] == pytest.approx(0.05)
    assert space.object_holds_for("dihedral_right", [])[j] == pytest.approx(0.4)
    # three faces at right dihedrals: a box, not a prism; two faces: undecided by them
    ev3 = ObjectEvidence(0, tuple(many), ())
    ev1 = ObjectEvidence(0, tuple(one), ())
    p3 = compile_evidence(ev3, space).posterior().object
    p1 = compile_evidence(ev1, space).posterior().object
    assert p3[OBJ.index("box")] / p3[j] > 10 > p1[OBJ.index("box")] / p1[j]


def test_a_dihedral_between_two_sides_says_prism_when_the_base_is_a_fragment():
    # a prism seen from above whose base outline is a fragment (3 corners: not among the
    # faces the dihedrals compare): its two sides meet at 45 deg.  With the pairs known,
    # the prism explains that (two sides meet at the base's corner angle); before, one
    # pair read as "a base and a side", right 83 % of the time, and box ~ prism
    weak = {"four_corners": M(1.2, 0.1), "flat": M(0.0002, 0.0005, "m"),
            "sides_equal_adjacent": M(0.06, 0.002, "m")}
    ev = _prism_evidence(weak, side_right=45.0, n_pairs=1)
    space = hypothesis_space(params={"holds_rates": {"prism": {
        "dihedral_right": 0.35, "dihedral_right:many": 0.05, "dihedral_right:one": 0.83}}})
    from dataclasses import replace
    known = replace(ev, face_pairs={"dihedral_right": ((1, 2),)})
    net = compile_evidence(known, space)
    assert net.role_props == ("dihedral_right",)
    assert ("O_base", "O_dihedral_right") in net.edges
    p_known = net.posterior()
    p_unknown = compile_evidence(ev, space).posterior()
    j, b = OBJ.index("prism"), OBJ.index("box")
    assert p_known.object[j] / p_known.object[b] > 3 * p_unknown.object[j] / p_unknown.object[b]
    assert p_known.object[j] > 0.8
    assert FACE[int(np.argmax(p_known.faces[0]))] == "rhomboid"
    # the CPD: a pair that includes the base is right, two sides are not
    h = net.role_holds("dihedral_right")
    assert h[2, j] > 0.9 and h[0, j] < 0.2 and h[1, j] < 0.2     # base F1 / none / F0
    assert np.allclose(h[:, b], h[0, b])                          # a box: every row alike
    table, parents = net.cpd("O_dihedral_right")
    assert parents == ["O", "O_base"] and table.shape == (2, len(OBJ) * 4)
    pm = pgmpy_marginals(net, ["O", "F0", "O_base"])
    assert np.allclose(pm["O"], p_known.object, atol=1e-9)
    assert np.allclose(pm["F0"], p_known.faces[0], atol=1e-9)
    assert np.allclose(pm["O_base"], p_known.base, atol=1e-9)
    # base + one side, both outlined (the pair includes the base): no case against a box
    two = ObjectEvidence(0, (Leaf("O_dihedral_right_e0", "dihedral_right", 0.4, 0.7, 1, "deg", 0.3),),
                         ev.faces[:2], face_pairs={"dihedral_right": ((0, 1),)})
    p2 = compile_evidence(two, space).posterior().object
    assert p2[b] > 0.2 * p2[j]


def test_role_properties_are_the_librarys():
    """The compiler's role leaves are exactly the library's role properties, and each is
    a face property the compiler reads."""
    from bayes.compile import ROLE_PROPS, _FACE_KEYS
    assert ROLE_PROPS == frozenset(library.ROLE_PROPERTIES)
    assert ROLE_PROPS and ROLE_PROPS <= _FACE_KEYS
    assert all(library.PROPERTIES[p].level == "face" for p in ROLE_PROPS)


def test_the_pieces_of_a_split_base_share_the_base_role():
    # the segmentation split a prism's base into a face and a fragment parallel to it:
    # both are base-like, and with the parallel pair known the base role is theirs
    # together -- the larger piece reads as a parallelogram whichever of them the role
    # node names -- instead of being shared out between them as competitors
    from dataclasses import replace
    weak = {"four_corners": M(4.1, 0.1), "flat": M(0.0002, 0.0005, "m"),
            "sides_equal_adjacent": M(0.06, 0.002, "m")}
    ev = _prism_evidence(weak, side_right=25.0, n_pairs=1)
    frag = face_evidence_from_measurements({**weak, "adjacent_right": M(0.5, 3.0, "deg")}, 3, 0.05)
    ev = replace(ev, faces=ev.faces + (frag,), face_pairs={"dihedral_right": ((1, 2),)})
    split = replace(ev, face_pairs={**ev.face_pairs, "parallel": ((0, 3),)})
    alone = compile_evidence(ev, hypothesis_space()).posterior()
    net = compile_evidence(split, hypothesis_space())
    together = net.posterior()
    para = lambda p: p[FACE.index("rhombus")] + p[FACE.index("rhomboid")]
    assert net.base_members[1].tolist() == [True, False, False, True]
    assert net.base_members[0].tolist() == [False] * 4
    assert para(together.faces[0]) > para(alone.faces[0]) + 0.1
    assert para(together.faces[0]) > 0.6
    assert para(together.faces[3]) > 0.6
    # the same network in pgmpy
    pm = pgmpy_marginals(net, ["O", "F0", "F3", "O_base"])
    assert np.allclose(pm["O"], together.object, atol=1e-9)
    assert np.allclose(pm["F0"], together.faces[0], atol=1e-9)
    assert np.allclose(pm["F3"], together.faces[3], atol=1e-9)
    assert np.allclose(pm["O_base"], together.base, atol=1e-9)


def test_a_split_base_counts_once_in_the_role_prior():
    # four alike faces, two of them the pieces of one split base: the role node has a
    # state for each piece, but together they are as likely a base as one unsplit face
    # (each piece's state weighs 1/2); chains of parallel pairs form one group
    from dataclasses import replace
    meas = {"four_corners": M(4.0, 0.1), "flat": M(0.0002, 0.0005, "m"),
            "adjacent_right": M(0.5, 0.7, "deg")}
    faces = tuple(face_evidence_from_measurements(meas, i, 0.2) for i in range(4))
    ev = _prism_evidence({"four_corners": M(4.0, 0.1)})
    ev = replace(ev, faces=faces, face_pairs={"parallel": ((0, 3),)})
    net = compile_evidence(ev, hypothesis_space())
    w = net.role_weights()[:, OBJ.index("prism")]
    assert np.isclose(w[1], w[4]) and np.isclose(w[2], w[3])
    assert np.isclose(w[1] + w[4], w[2]) and np.isclose(w.sum(), 1.0)
    chain = compile_evidence(replace(ev, face_pairs={"parallel": ((0, 1), (1, 2))}), hypothesis_space())
    m = chain.base_members
    assert m[1].tolist() == m[2].tolist() == m[3].tolist() == [True, True, True, False]
    assert m[4].tolist() == [False, False, False, True] and not m[0].any()
    wc = chain.role_weights()[:, OBJ.index("prism")]
    assert np.isclose(wc[1] + wc[2] + wc[3], wc[4])


def test_goodness_of_fit_tests_what_templates_assert_not_measured_rates():
    # a cylinder with its cap and a planar patch of its side that meet far from 90 deg;
    # a measured rate of right dihedrals above 0.5 for cylinders (no template claim) must
    # not turn the dihedral into a goodness-of-fit test: the cylinder fit explains it
    meas = {"planar": M(0.8, 0.02), "cylinder_fit": M(0.002, 0.002, "m"),
            "sphere_fit": M(0.02, 0.002, "m"), "dihedral_right": M(60.0, 3.0, "deg")}
    tree = object_tree_with([], meas)
    for rate in (0.3, 0.7, 0.95):
        space = hypothesis_space(params={"holds_rates": {"cylinder": {"dihedral_right": rate}}})
        sc = score_network(compile_object(tree, space, object_scale_m=0.2))
        assert sc.map_concept == "cylinder" and sc.concept == "cylinder", rate
    # an asserted property still is one: a box's dihedral 60 deg off fails the box
    box = object_tree_with([square_meas(), square_meas()],
                           {"planar": M(0.0, 0.05), "dihedral_right": M(60.0, 0.5, "deg")})
    fit = score_network(compile_object(box, object_scale_m=0.2)).fit_p
    assert fit["box"] < 1e-6 and fit["cube"] < 1e-6
