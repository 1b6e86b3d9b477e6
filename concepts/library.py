"""The concept library: hypotheses as wreath-product templates.

Every concept states (a) its group structure, as a parametrised
:class:`~concepts.wreath.WreathProduct` tree with its notation, and (b) what it
asserts about the measurable properties of :data:`PROPERTIES`:
``asserts[property] = True`` (the fit error of that property is small, i.e.
within its noise), ``False`` (asserted not to hold: the error is large), a
property absent from ``asserts`` means no claim.  Object templates also give
``face_concepts``: the distribution of the face concepts their planar faces
take.  This is all the Bayesian layer needs to compile every concept with one
generic compiler.

==============  ==============================================================
concept         group structure (notation)
==============  ==============================================================
square          ``{e} ≀ ℝ ≀ Z4``
rectangle       ``({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ (Z2 × Z2)``  (reflections about the side bisectors, Fig. 11)
rhombus         ``{e} ≀ ℝ ≀ (Z2 × Z2)``  (reflections about the diagonals)
rhomboid        ``({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ Z2``  (the half-turn only)
quadrilateral   ``({e} ≀ ℝ_1 ⊕ … ⊕ {e} ≀ ℝ_4) ≀ {e}``  (no symmetry)
circle          ``{e} ≀ SO(2)``
cube            ``{e} ≀ ℝ ≀ Z4 ≀ O``  (square faces under the cube's 24 rotations)
box             ``({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ (Z2 × Z2) ≀ D2``  (rectangles under the box's 4 rotations)
prism           ``(base ⊕ sides) ≀ (Z2 × Z2)``  (half-turn about the axis × mirror at mid-height)
cylinder        ``{e} ≀ SO(2) ≀ ℝ``
sphere          ``{e} ≀ SO(3)``
==============  ==============================================================

The constructors (:func:`square_tree`, :func:`rectangle_tree`, ...) place a
shape by its centre and in-plane axes, so :mod:`concepts.build` makes the same
trees from measured parameters in the camera frame.

Examples
--------
>>> template("square").notation
'{e} ≀ ℝ ≀ Z4'
>>> template("rectangle").asserts["angles_right"], template("rectangle").asserts["sides_equal"]
(True, False)
>>> [t.name for t in templates("object")]
['cube', 'box', 'prism', 'cylinder', 'sphere']
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from perception.errors import ParameterError
from concepts.element import Element
from concepts.groups import (BoxRotations, CubeRotations, Cyclic, DirectProduct, HalfTurn,
                             Identity, Reflection, SO2, SO3, Translation)
from concepts.wreath import WreathProduct

__all__ = ["FACE_CONCEPTS", "OBJECT_CONCEPTS", "CONCEPTS", "PROPERTIES", "FACE_PROPERTIES",
           "OBJECT_PROPERTIES", "ROLE_PROPERTIES", "Property", "Template", "template", "templates",
           "square_tree", "rectangle_tree", "rhombus_tree", "rhomboid_tree", "parallelogram_tree",
           "quadrilateral_tree", "circle_tree", "cube_tree", "box_tree", "prism_tree",
           "cylinder_tree", "sphere_tree", "side_tree"]

FACE_CONCEPTS = ("square", "rectangle", "rhombus", "rhomboid", "quadrilateral", "circle")
OBJECT_CONCEPTS = ("cube", "box", "prism", "cylinder", "sphere")
CONCEPTS = FACE_CONCEPTS + OBJECT_CONCEPTS


@dataclass(frozen=True)
class Property:
    """A measurable property: its fit error's name, level, unit and meaning.

    Attributes
    ----------
    name : str
    level : str
        ``"face"`` or ``"object"``.
    unit : str
        Unit of the fit error: ``"m"``, ``"deg"`` or ``"1"`` (dimensionless).
    description : str
    """

    name: str
    level: str
    unit: str
    description: str


_P = [
    Property("sides_straight", "face", "m",
             "RMS distance of the boundary points from their side's fitted line (ℝ: a side is straight)"),
    Property("sides_equal", "face", "m",
             "max - min of the side lengths (all sides equal)"),
    Property("sides_equal_adjacent", "face", "m",
             "|a - b| of the face's two side lengths as measured on two adjacent faces "
             "(their sides along the shared edges): all sides equal, seen from the neighbours"),
    Property("side_families_right", "face", "deg",
             "|angle - 90| between the two direction families of an outline of 5+ corners "
             "(the sides run along two perpendicular directions, whichever corner was cut)"),
    Property("side_families_equal", "face", "m",
             "|a - b| of the longest sides of the two direction families of an outline of "
             "5+ corners (all sides equal, whichever corner was cut)"),
    Property("opposite_sides_equal", "face", "m",
             "max(|L0 - L2|, |L1 - L3|) (opposite sides equal)"),
    Property("angles_right", "face", "deg",
             "max |corner angle - 90| (all corners right angles)"),
    Property("opposite_sides_parallel", "face", "deg",
             "max |a_i + a_{i+1} - 180| over adjacent corners (opposite sides parallel)"),
    Property("diagonal_axes", "face", "1",
             "1 - PRST score of the reflections about the diagonals (diagonals are symmetry axes)"),
    Property("side_axes", "face", "1",
             "1 - PRST score of the reflections about the side bisectors (bisectors are axes)"),
    Property("four_corners", "face", "1",
             "|corners - 4| plus the FEP's lack of polygonality (the outline has 4 corners)"),
    Property("radius_constant", "face", "1",
             "relative std of the FEP radius (constant distance to the edge: a circle)"),
    Property("adjacent_right", "face", "deg",
             "max |dihedral angle - 90| between the face and its adjacent four-cornered faces "
             "(the face's role: a prism's base is perpendicular to all its sides, a side "
             "meets the next side at the base's corner angle)"),
    Property("flat", "face", "m",
             "RMS plane-fit residual in excess of the sensor noise (the face is a plane, "
             "not a patch of a curved surface)"),
    Property("faces_congruent", "object", "m",
             "max - min over the faces of their (shorter, longer) mean opposite-side "
             "lengths (all faces congruent)"),
    Property("dihedral_right", "object", "deg",
             "max |dihedral angle - 90| between adjacent faces (right dihedrals)"),
    Property("planar", "object", "1",
             "1 - fraction of the object's points on planar faces (the object is planar)"),
    Property("curved", "object", "1",
             "fraction of the object's points on planar faces (the object is curved all over, "
             "as a sphere: no planar part)"),
    Property("cylinder_fit", "object", "m",
             "RMS residual of a cylinder fit to the curved points; sigma the noise (a cylinder explains them)"),
    Property("sphere_fit", "object", "m",
             "RMS residual of a sphere fit to the curved points; sigma the noise (a sphere explains them)"),
]
#: All properties by name.
PROPERTIES: dict = {p.name: p for p in _P}
FACE_PROPERTIES = tuple(p.name for p in _P if p.level == "face")
OBJECT_PROPERTIES = tuple(p.name for p in _P if p.level == "object")


@dataclass(frozen=True)
class Template:
    """A concept hypothesis.

    Attributes
    ----------
    name : str
    level : str
        ``"face"`` or ``"object"``.
    notation : str
        The notation of :attr:`tree`.
    asserts : dict[str, bool]
        Property -> True (asserted to hold), False (asserted not to hold); absent = no claim.
    face_concepts : dict[str, float]
        Object templates: weights (summing to 1) of the face concepts of the object's
        planar faces; empty for face templates and for the sphere (no planar faces).
    tree : WreathProduct
        The group structure with default parameters (unit size).
    description : str
    face_roles : dict[str, dict[str, float]]
        Object templates whose faces play different roles: ``{"base": weights, "side":
        weights}`` of the face concepts by role (a prism: one parallelogram base in
        view, rectangular sides); empty when every face is alike (``face_concepts``).
    role_asserts : dict[str, dict[str, bool]]
        Object properties measured between pairs of faces whose truth depends on the
        faces' roles: ``{property: {"base": holds when every pair compared includes the
        base, "sides": holds when a pair joins two faces that are not the base}}`` (a
        prism: its base meets every side at 90 deg, two sides meet at the base's corner
        angle); empty when the roles do not matter.
    """

    name: str
    level: str
    notation: str
    asserts: dict
    face_concepts: dict
    tree: WreathProduct = field(compare=False)
    description: str = ""
    face_roles: dict = field(default_factory=dict)
    role_asserts: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name, "level": self.level, "notation": self.notation,
                "asserts": dict(self.asserts), "face_concepts": dict(self.face_concepts),
                "face_roles": {k: dict(v) for k, v in self.face_roles.items()},
                "role_asserts": {k: dict(v) for k, v in self.role_asserts.items()},
                "description": self.description, "tree": self.tree.to_dict()}


# ----------------------------------------------------------------------------- constructors
def _frame(center_m, u, v):
    c = np.asarray(center_m, dtype=np.float64).reshape(3)
    u = np.asarray(u, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    v = np.asarray(v, dtype=np.float64).reshape(3)
    v = v - (v @ u) * u
    nv = np.linalg.norm(v)
    if nv < 1e-9:
        raise ParameterError("frame: axes u and v are parallel")
    v = v / nv
    return c, u, v, np.cross(u, v)


def _positive(name: str, **vals):
    for k, x in vals.items():
        if not (isinstance(x, (int, float, np.floating, np.integer)) and math.isfinite(x) and x > 0):
            raise ParameterError(f"{name}: {k} must be a finite number > 0, got {x!r}")


def side_tree(start_m, end_m, label: str = "side", name: str = "", path=(), measurements=None,
              normal=None) -> WreathProduct:
    """``{e} ≀ ℝ``: a point at ``start_m`` translated to ``end_m`` (one side)."""
    s = np.asarray(start_m, dtype=np.float64)
    e = np.asarray(end_m, dtype=np.float64)
    tr = Translation(start_m=s, end_m=e, name=name)
    elem = Element(position=s, normal=normal, parents=(tr.symbol,))
    return WreathProduct(Identity(elem, path=path), tr, label=label, measurements=measurements)


def _face_attrs(concept: str) -> dict:
    return {"level": "face", "concept": concept}


def square_tree(side_m: float = 1.0, center_m=(0.0, 0.0, 0.0), u=(1.0, 0.0, 0.0),
                v=(0.0, 1.0, 0.0)) -> WreathProduct:
    """``{e} ≀ ℝ ≀ Z4``: a side of length ``side_m`` rotated by Z4 about the face normal."""
    _positive("square_tree", side_m=side_m)
    c, u, v, n = _frame(center_m, u, v)
    h = side_m / 2.0
    side = side_tree(c - h * u - h * v, c + h * u - h * v, normal=n)
    return WreathProduct(side, Cyclic(4, axis=n, center_m=c), label="square",
                         attrs=_face_attrs("square"))


def rectangle_tree(a_m: float = 1.0, b_m: float = 0.5, center_m=(0.0, 0.0, 0.0),
                   u=(1.0, 0.0, 0.0), v=(0.0, 1.0, 0.0)) -> WreathProduct:
    """``({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ (Z2 × Z2)``: sides of lengths ``a_m`` (along u) and
    ``b_m`` (along v) under the reflections about the two side bisectors (paper Fig. 11)."""
    _positive("rectangle_tree", a_m=a_m, b_m=b_m)
    c, u, v, n = _frame(center_m, u, v)
    ha, hb = a_m / 2.0, b_m / 2.0
    sa = side_tree(c - ha * u - hb * v, c + ha * u - hb * v, label="side a", name="a", normal=n)
    sb = side_tree(c + ha * u - hb * v, c + ha * u + hb * v, label="side b", name="b", normal=n)
    ctrl = DirectProduct(Reflection(v, c), Reflection(u, c))
    return WreathProduct([sa, sb], ctrl, label="rectangle", attrs=_face_attrs("rectangle"))


def rhombus_tree(side_m: float = 1.0, angle_deg: float = 60.0, center_m=(0.0, 0.0, 0.0),
                 u=(1.0, 0.0, 0.0), v=(0.0, 1.0, 0.0)) -> WreathProduct:
    """``{e} ≀ ℝ ≀ (Z2 × Z2)``: one side under the reflections about the two diagonals
    (along u and v); ``angle_deg`` is the interior angle at the corners on the u diagonal."""
    _positive("rhombus_tree", side_m=side_m, angle_deg=angle_deg)
    if not angle_deg < 180:
        raise ParameterError(f"rhombus_tree: angle_deg must be in (0, 180), got {angle_deg}")
    c, u, v, n = _frame(center_m, u, v)
    p = side_m * math.cos(math.radians(angle_deg) / 2.0)   # half diagonal along u
    q = side_m * math.sin(math.radians(angle_deg) / 2.0)   # half diagonal along v
    side = side_tree(c + p * u, c + q * v, normal=n)
    ctrl = DirectProduct(Reflection(v, c), Reflection(u, c))
    return WreathProduct(side, ctrl, label="rhombus", attrs=_face_attrs("rhombus"))


def parallelogram_corners(a_m: float, b_m: float, angle_deg: float, center_m, u, v) -> np.ndarray:
    """Corners (4, 3) of a parallelogram: side a along u, side b at ``angle_deg`` from u."""
    c, u, v, _ = _frame(center_m, u, v)
    al = math.radians(angle_deg)
    ea = a_m * u
    eb = b_m * (math.cos(al) * u + math.sin(al) * v)
    p0 = c - (ea + eb) / 2.0
    return np.stack([p0, p0 + ea, p0 + ea + eb, p0 + eb])


def rhomboid_tree(a_m: float = 1.0, b_m: float = 0.6, angle_deg: float = 60.0,
                  center_m=(0.0, 0.0, 0.0), u=(1.0, 0.0, 0.0), v=(0.0, 1.0, 0.0)) -> WreathProduct:
    """``({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ Z2``: two adjacent sides under the half-turn about
    the face normal (a parallelogram; ``angle_deg`` the interior angle at corner 0)."""
    return parallelogram_tree(a_m, b_m, angle_deg, center_m, u, v, concept="rhomboid")


def parallelogram_tree(a_m: float, b_m: float, angle_deg: float, center_m=(0.0, 0.0, 0.0),
                       u=(1.0, 0.0, 0.0), v=(0.0, 1.0, 0.0), concept: str = "rhomboid") -> WreathProduct:
    """A parallelogram as two sides under the half-turn (see :func:`rhomboid_tree`)."""
    _positive("parallelogram_tree", a_m=a_m, b_m=b_m, angle_deg=angle_deg)
    if not angle_deg < 180:
        raise ParameterError(f"parallelogram_tree: angle_deg must be in (0, 180), got {angle_deg}")
    c, u, v, n = _frame(center_m, u, v)
    p = parallelogram_corners(a_m, b_m, angle_deg, c, u, v)
    sa = side_tree(p[0], p[1], label="side a", name="a", normal=n)
    sb = side_tree(p[1], p[2], label="side b", name="b", normal=n)
    return WreathProduct([sa, sb], HalfTurn(axis=n, center_m=c), label=concept,
                         attrs=_face_attrs(concept))


def quadrilateral_tree(corners_m) -> WreathProduct:
    """``({e} ≀ ℝ_1 ⊕ {e} ≀ ℝ_2 ⊕ {e} ≀ ℝ_3 ⊕ {e} ≀ ℝ_4) ≀ {e}``: four independent sides."""
    p = np.asarray(corners_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ParameterError(f"quadrilateral_tree: corners_m must be (K >= 3, 3), got {p.shape}")
    n = np.cross(p[1] - p[0], p[2] - p[0])
    n = n / np.linalg.norm(n) if np.linalg.norm(n) > 1e-12 else None
    sides = [side_tree(p[i], p[(i + 1) % len(p)], label=f"side {i + 1}", name=str(i + 1), normal=n)
             for i in range(len(p))]
    concept = "quadrilateral"
    return WreathProduct(sides, Identity(), label=concept, attrs=_face_attrs(concept))


def circle_tree(radius_m: float = 0.5, center_m=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)) -> WreathProduct:
    """``{e} ≀ SO(2)``: a point at distance ``radius_m`` rotated about the axis."""
    _positive("circle_tree", radius_m=radius_m)
    c = np.asarray(center_m, dtype=np.float64)
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    t = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    r = np.cross(a, t)
    r /= np.linalg.norm(r)
    ctrl = SO2(axis=a, center_m=c)
    elem = Element(position=c + radius_m * r, normal=a, parents=(ctrl.symbol,))
    return WreathProduct(Identity(elem), ctrl, label="circle", attrs=_face_attrs("circle"))


def cube_tree(side_m: float = 1.0, center_m=(0.0, 0.0, 0.0), axes=np.eye(3)) -> WreathProduct:
    """``{e} ≀ ℝ ≀ Z4 ≀ O``: the square face at +axes[2] under the cube's 24 rotations."""
    _positive("cube_tree", side_m=side_m)
    ctrl = CubeRotations(axes, center_m)
    f = ctrl.frame
    c = ctrl.center_m
    face = square_tree(side_m, c + side_m / 2.0 * f[:, 2], f[:, 0], f[:, 1])
    return WreathProduct(face, ctrl, label="cube", attrs={"level": "object", "concept": "cube"})


def box_tree(w_m: float = 1.0, d_m: float = 0.6, h_m: float = 0.4, center_m=(0.0, 0.0, 0.0),
             axes=np.eye(3)) -> WreathProduct:
    """Three rectangles (w×d at +z, w×h at −y, d×h at +x) under the box's rotations D2."""
    _positive("box_tree", w_m=w_m, d_m=d_m, h_m=h_m)
    ctrl = BoxRotations(axes, center_m)
    f, c = ctrl.frame, ctrl.center_m
    x, y, z = f[:, 0], f[:, 1], f[:, 2]
    faces = [rectangle_tree(w_m, d_m, c + h_m / 2 * z, x, y),
             rectangle_tree(w_m, h_m, c - d_m / 2 * y, x, z),
             rectangle_tree(d_m, h_m, c + w_m / 2 * x, y, z)]
    return WreathProduct(faces, ctrl, label="box", attrs={"level": "object", "concept": "box"})


def prism_tree(a_m: float = 1.0, b_m: float = 0.6, angle_deg: float = 60.0, h_m: float = 0.5,
               center_m=(0.0, 0.0, 0.0), axes=np.eye(3)) -> WreathProduct:
    """A right prism on a parallelogram base (sides a, b, angle α in the x-y plane,
    height h along z): the top base and two adjacent side rectangles under
    ``Z2 × Z2`` = the half-turn about the prism's axis × the mirror at mid-height.
    The base is a rhombus tree when ``a_m == b_m``, a rhomboid tree otherwise."""
    _positive("prism_tree", a_m=a_m, b_m=b_m, angle_deg=angle_deg, h_m=h_m)
    fr = BoxRotations(axes, center_m)          # only for its orthonormal frame
    f, c = fr.frame, fr.center_m
    x, y, z = f[:, 0], f[:, 1], f[:, 2]
    top = c + h_m / 2 * z
    if abs(a_m - b_m) < 1e-12:
        al = math.radians(angle_deg)
        # rhombus diagonals: along the bisector of the angle at corner 0 and perpendicular
        d1 = math.cos(al / 2) * x + math.sin(al / 2) * y
        d2 = np.cross(z, d1)
        base = rhombus_tree(a_m, angle_deg, top, d1, d2)
    else:
        base = rhomboid_tree(a_m, b_m, angle_deg, top, x, y)
    p = parallelogram_corners(a_m, b_m, angle_deg, c, x, y)
    ea, eb = p[1] - p[0], p[2] - p[1]
    side_a = rectangle_tree(a_m, h_m, (p[0] + p[1]) / 2, ea, z)
    side_b = rectangle_tree(b_m, h_m, (p[1] + p[2]) / 2, eb, z)
    ctrl = DirectProduct(HalfTurn(z, c), Reflection(z, c))
    return WreathProduct([base, side_a, side_b], ctrl, label="prism",
                         attrs={"level": "object", "concept": "prism"})


def cylinder_tree(radius_m: float = 0.5, height_m: float = 1.0, base_m=(0.0, 0.0, 0.0),
                  axis=(0.0, 0.0, 1.0)) -> WreathProduct:
    """``{e} ≀ SO(2) ≀ ℝ``: a circle of ``radius_m`` at ``base_m`` swept ``height_m`` along the axis."""
    _positive("cylinder_tree", radius_m=radius_m, height_m=height_m)
    circ = circle_tree(radius_m, base_m, axis)
    circ.label = "rim"
    a = np.asarray(axis, dtype=np.float64)
    return WreathProduct(circ, Translation(a, start_m=base_m, length_m=height_m), label="cylinder",
                         attrs={"level": "object", "concept": "cylinder"})


def sphere_tree(radius_m: float = 0.5, center_m=(0.0, 0.0, 0.0)) -> WreathProduct:
    """``{e} ≀ SO(3)``: a point at distance ``radius_m`` from the centre under all rotations."""
    _positive("sphere_tree", radius_m=radius_m)
    c = np.asarray(center_m, dtype=np.float64)
    ctrl = SO3(c)
    elem = Element(position=c + np.array([0.0, 0.0, radius_m]), parents=(ctrl.symbol,))
    return WreathProduct(Identity(elem), ctrl, label="sphere",
                         attrs={"level": "object", "concept": "sphere"})


# ----------------------------------------------------------------------------- templates
_T = True
_F = False
_ASSERTS = {
    "square": {"sides_straight": _T, "side_families_right": _T, "side_families_equal": _T, "sides_equal": _T, "sides_equal_adjacent": _T, "opposite_sides_equal": _T,
               "angles_right": _T, "opposite_sides_parallel": _T, "diagonal_axes": _T,
               "side_axes": _T, "four_corners": _T, "radius_constant": _F, "flat": _T},
    "rectangle": {"sides_straight": _T, "side_families_right": _T, "side_families_equal": _F, "sides_equal": _F, "sides_equal_adjacent": _F, "opposite_sides_equal": _T,
                  "angles_right": _T, "opposite_sides_parallel": _T, "diagonal_axes": _F,
                  "side_axes": _T, "four_corners": _T, "radius_constant": _F, "flat": _T},
    "rhombus": {"sides_straight": _T, "side_families_right": _F, "side_families_equal": _T, "sides_equal": _T, "sides_equal_adjacent": _T, "opposite_sides_equal": _T,
                "angles_right": _F, "opposite_sides_parallel": _T, "diagonal_axes": _T,
                "side_axes": _F, "four_corners": _T, "radius_constant": _F, "flat": _T},
    "rhomboid": {"sides_straight": _T, "side_families_right": _F, "side_families_equal": _F, "sides_equal": _F, "sides_equal_adjacent": _F, "opposite_sides_equal": _T,
                 "angles_right": _F, "opposite_sides_parallel": _T, "diagonal_axes": _F,
                 "side_axes": _F, "four_corners": _T, "radius_constant": _F, "flat": _T},
    "quadrilateral": {"sides_straight": _T, "four_corners": _T, "opposite_sides_parallel": _F,
                      "radius_constant": _F, "flat": _T},
    "circle": {"radius_constant": _T, "four_corners": _F, "flat": _T},
    "cube": {"faces_congruent": _T, "dihedral_right": _T, "planar": _T,
             "cylinder_fit": _F, "sphere_fit": _F},
    # a box's visible faces can be congruent (two w x h sides of a w x w x h box) and
    # half the views of a prism show a base meeting its sides at 90 deg: neither
    # ``faces_congruent`` of a box or prism nor ``dihedral_right`` of a prism is
    # the same in all views, so they make no claim (the base rate)
    "box": {"dihedral_right": _T, "planar": _T, "cylinder_fit": _F, "sphere_fit": _F},
    "prism": {"planar": _T, "cylinder_fit": _F, "sphere_fit": _F},
    "cylinder": {"cylinder_fit": _T, "sphere_fit": _F, "planar": _F},
    # a sphere is curved all over; a cylinder shows its cap in most views and a flat
    # object's false curved segments (fold strips) are a small part of it: neither
    # template makes a claim about ``curved`` (the measured rate)
    "sphere": {"sphere_fit": _T, "cylinder_fit": _F, "planar": _F, "curved": _T},
}
_FACE_CONCEPTS_OF = {
    "cube": {"square": 1.0},
    "box": {"rectangle": 0.85, "square": 0.15},
    # 2 parallelogram bases and 4 rectangular sides; a view shows about one base and two
    # sides; a side a x h looks square as often as a box's faces do
    "prism": {"rectangle": 0.5, "square": 0.1, "rhomboid": 0.25, "rhombus": 0.15},
    "cylinder": {"circle": 1.0},
    "sphere": {},
}
#: Face concepts by the role a face plays in its object: a prism has two congruent
#: parallel parallelogram bases (a view shows at most one) joined by rectangular sides
#: (a side a x h looks square as often as a box's faces do); the weights within a role
#: are those of ``face_concepts``.
_FACE_ROLES = {
    "prism": {"base": {"rhomboid": 0.625, "rhombus": 0.375},
              "side": {"rectangle": 0.833, "square": 0.167}},
}
#: Object properties whose truth depends on which face is the base (see
#: :attr:`Template.role_asserts`): a prism's dihedrals between its base and a side are
#: right, between two sides they are the base's corner angle (40-80 deg or its supplement)
_ROLE_ASSERTS = {
    "prism": {"dihedral_right": {"base": True, "sides": False}},
}
#: Properties that tell a face's role in its object, not its concept: no face template
#: makes a claim about them (the compiler weighs the roles with them).
ROLE_PROPERTIES = ("adjacent_right",)
_DESCRIPTIONS = {
    "square": "a point translated along ℝ draws a side; Z4 rotates it into the four sides",
    "rectangle": "two sides of lengths a and b under the reflections about the side bisectors (Fig. 11)",
    "rhombus": "one side under the reflections about the diagonals: equal sides, no right angles",
    "rhomboid": "a parallelogram: two sides under the half-turn only",
    "quadrilateral": "four straight sides, no symmetry",
    "circle": "a point rotated by SO(2): constant distance to the centre",
    "cube": "a square face under the 24 rotations of the cube",
    "box": "three rectangles under the box's rotations (identity and three half-turns)",
    "prism": "a parallelogram base and rectangular sides under the half-turn and the mid-height mirror",
    "cylinder": "a circle swept along ℝ",
    "sphere": "a point under all rotations SO(3)",
}
_TREES = {
    "square": lambda: square_tree(1.0),
    "rectangle": lambda: rectangle_tree(1.0, 0.5),
    "rhombus": lambda: rhombus_tree(1.0, 60.0),
    "rhomboid": lambda: rhomboid_tree(1.0, 0.6, 60.0),
    "quadrilateral": lambda: quadrilateral_tree([[0.0, 0.0, 0.0], [1.0, 0.1, 0.0],
                                                 [0.8, 0.9, 0.0], [0.1, 0.6, 0.0]]),
    "circle": lambda: circle_tree(0.5),
    "cube": lambda: cube_tree(1.0),
    "box": lambda: box_tree(1.0, 0.6, 0.4),
    "prism": lambda: prism_tree(1.0, 0.6, 60.0, 0.5),
    "cylinder": lambda: cylinder_tree(0.5, 1.0),
    "sphere": lambda: sphere_tree(0.5),
}


def _make(name: str) -> Template:
    level = "face" if name in FACE_CONCEPTS else "object"
    tree = _TREES[name]()
    return Template(name=name, level=level, notation=tree.notation(), asserts=dict(_ASSERTS[name]),
                    face_concepts=dict(_FACE_CONCEPTS_OF.get(name, {})), tree=tree,
                    description=_DESCRIPTIONS[name],
                    face_roles={k: dict(v) for k, v in _FACE_ROLES.get(name, {}).items()},
                    role_asserts={k: dict(v) for k, v in _ROLE_ASSERTS.get(name, {}).items()})


_TEMPLATES: dict = {}


def template(name: str) -> Template:
    """The template of concept ``name``.

    Raises
    ------
    ParameterError
        For an unknown concept name (the message lists the known ones).
    """
    if name not in CONCEPTS:
        raise ParameterError(f"concept: unknown concept {name!r} (known: {', '.join(CONCEPTS)})")
    if name not in _TEMPLATES:
        _TEMPLATES[name] = _make(name)
    return _TEMPLATES[name]


def templates(level: str | None = None) -> tuple:
    """All templates of a level (``"face"``, ``"object"``, or None for both), in the
    order of :data:`FACE_CONCEPTS` / :data:`OBJECT_CONCEPTS`."""
    if level not in (None, "face", "object"):
        raise ParameterError(f"templates: level must be 'face', 'object' or None, got {level!r}")
    names = FACE_CONCEPTS if level == "face" else OBJECT_CONCEPTS if level == "object" else CONCEPTS
    return tuple(template(n) for n in names)
