"""Builders: perception results -> wreath-product trees that keep their fit errors.

:func:`face_tree` turns a :class:`~perception.features.Face` (its
:class:`~perception.features.Outline`) into the tree of the symmetry actually
found — ``{e} ≀ ℝ ≀ Z4`` when the measured sides are equal and the angles right
within their uncertainties, a rectangle, rhombus, rhomboid, a general polygon,
or a circle ``{e} ≀ SO(2)`` — in the camera frame, with the focal interest
operator's paths as the ``{e}`` fibers of the sides.  :func:`object_tree`
puts an object's face trees under the rotation group the faces show (the
cube's, the box's, the prism's) or builds ``{e} ≀ SO(2) ≀ ℝ`` / ``{e} ≀ SO(3)``
from a cylinder or sphere fit.

Every tree stores the measured fit errors of :data:`concepts.library.PROPERTIES`
as :class:`~concepts.wreath.Measurement` (value, sigma, n, unit).  Face
properties sit on the face tree's root, except ``sides_straight`` which sits on
the (first) ℝ node it is about; object properties on the object tree's root.
The face trees are the object tree's direct fibers (a cylinder's cap circle is
the fiber that ℝ sweeps).

Uncertainties (``sigma`` = the standard uncertainty of the fit error under the
hypothesis that the property holds, matched to a half-normal: the RMS of the
statistic under that hypothesis):

* per side and per corner from the outline (``side_sigma_m``, ``angle_sigma_deg``,
  which follow the sensor model), propagated through max − min, max |·| ...
  by a fixed-seed Monte Carlo of independent normal errors (1000 draws, ~2% precision);
* ``sides_straight``: the outline's ``residual_floor_m`` (what a straight side gives);
* ``diagonal_axes`` / ``side_axes``: a third of the PRST acceptance tolerance
  ``1 - threshold`` (the threshold allows three boundary sigmas);
* ``radius_constant``: the boundary noise floor over the mean radius;
* ``four_corners``: :data:`FOUR_CORNERS_SIGMA`;
* ``dihedral_right``, ``adjacent_right``: plane-normal uncertainty
  ``sqrt(12) rms / (sqrt(n) L)`` of each face, combined in quadrature with the boundary
  pixels' tilt ``NORMAL_FOOTPRINT_K z / (f L)`` and :data:`NORMAL_SYSTEMATIC_DEG`;
* ``cylinder_fit`` / ``sphere_fit``: value = the fit's RMS residual; sigma = the RMS over
  the points of the sensor noise along the surface normal at each point's depth and
  incidence ``theta``: ``sqrt((sigma_z cos theta)^2 + (sigma_L z / f sin theta)^2)``
  (Kinect v1 focal length ``f`` = 525 px);
* ``planar``, ``curved`` (its complement): :data:`PLANAR_SIGMA`.

Examples
--------
>>> import numpy as np
>>> from perception.features import Plane, Face
>>> from perception.fep import outline_face
>>> g = np.mgrid[-0.05:0.0501:0.002, -0.05:0.0501:0.002].reshape(2, -1).T
>>> pts = np.c_[g, np.full(len(g), 1.0)]
>>> plane = Plane(np.array([0, 0, -1.0]), 1.0, pts.mean(0), len(pts), 0.0)
>>> face = Face(0, plane, pts, None, outline_face(pts, plane), True)
>>> face_tree(face).notation()
'{e} ≀ ℝ ≀ Z4'
"""
from __future__ import annotations

import math

import numpy as np

from perception.camera import KINECT_V1
from perception.errors import ParameterError
from perception.features import Face, ObjectSegment, Outline, radial_m
from perception.sensor import KINECT_V1_NOISE, SensorNoise
from concepts.element import Element
from concepts.groups import (BoxRotations, CubeRotations, DirectProduct, HalfTurn, Identity,
                             Reflection, Translation)
from concepts import library as lib
from concepts.axioms import data_group
from concepts.wreath import Measurement, WreathProduct

__all__ = ["face_tree", "object_tree", "face_measurements", "side_family_measurements", "flat_measurement", "FLAT_NOISE_REL",
           "plane_noise_sigma_m", "surface_noise_sigma_m", "annotate_segment_dict",
           "FOUR_CORNERS_SIGMA", "PLANAR_SIGMA", "NORMAL_SYSTEMATIC_DEG", "NORMAL_FOOTPRINT_K", "HOLDS_Z",
           "DECISION_FLOORS", "CURVED_FRACTION", "BENT_RAMP_Z", "DIHEDRAL_ANY_OUTLINE_SHARE"]

#: Tolerance of the ``four_corners`` fit error (|corners - 4| + 1 - polygonality): a
#: polygon's FEP loses up to ~0.1 of its turning to rounded, noisy corners.
FOUR_CORNERS_SIGMA = 0.1
#: Tolerance of ``planar`` (1 - fraction of points on planes): points on edges and
#: in small unsegmented patches.
PLANAR_SIGMA = 0.05
#: A face whose plane residual exceeds the sensor noise by HOLDS_Z sigma counts towards
#: the object's curved share in proportion to the excess, fully from HOLDS_Z + this many
#: sigma (a patch of a cylinder's side seen as a face: 4.3-4.7 sigma in the benchmark; a
#: real box face warped by a few millimetres: 3.1 sigma)
BENT_RAMP_Z = 1.5
#: Fraction of an object's points a fitted cylinder / sphere must hold to shape its tree
#: (``{e} ≀ SO(2) ≀ ℝ`` / ``{e} ≀ SO(3)``) when the object also has outlined planar faces.
CURVED_FRACTION = 0.25
#: A face of fewer points than this share of the object's largest face is left out of
#: ``dihedral_right`` (a speck of mixed pixels; a real face seen at a grazing angle keeps
#: a few per cent).
DIHEDRAL_MIN_SHARE = 0.03
#: A face whose normal lies on the arc between the normals of two larger faces, within
#: this many degrees, and at least this far from both, is a strip of mixed pixels along
#: their fold (its plane is between theirs): it is left out of ``dihedral_right``.
FOLD_STRIP_DEG = 8.0
#: A face outlined with other than four corners (its corners lost or gained by the
#: outline, or a fragment) joins the dihedral statistics (``dihedral_right``,
#: ``adjacent_right``) when it holds at least this share of the points of the object's
#: largest face: a fragment -- a strip of mixed pixels along an edge, a piece cut off by
#: the segmentation -- is small and its plane meets the real faces at any angle, while a
#: large face's plane is as well determined whatever corners its outline found.
DIHEDRAL_ANY_OUTLINE_SHARE = 0.25


def _fold_strips(faces) -> set:
    """Ids of the faces whose normal lies between those of two larger faces of the
    object (see :data:`FOLD_STRIP_DEG`): strips of mixed pixels along a fold.  A real
    face seen at a grazing angle (a prism's side beyond the one facing the camera) has a
    normal off that arc."""
    out = set()
    n = [np.asarray(f.plane.normal, dtype=np.float64) for f in faces]
    size = [len(f.points_m) for f in faces]

    def ang(a, b):
        return math.degrees(math.acos(float(np.clip(a @ b, -1.0, 1.0))))
    for k, f in enumerate(faces):
        big = [i for i in range(len(faces)) if size[i] > size[k]]
        for ii, i in enumerate(big):
            for j in big[ii + 1:]:
                a, b, ab = ang(n[i], n[k]), ang(n[k], n[j]), ang(n[i], n[j])
                if min(a, b) >= FOLD_STRIP_DEG and a + b - ab < FOLD_STRIP_DEG:
                    out.add(f.id)
    return out
#: Systematic plane-normal error of a depth camera (calibration, depth distortion), deg.
NORMAL_SYSTEMATIC_DEG = 0.1
#: Tilt of a fitted plane's normal by the pixels along its boundary that mix the face with
#: what lies beside or behind it, in units of the pixel footprint over the face's extent
#: (``z / (f L)`` rad): it does not average out with the number of points, and grows with
#: the distance where the random part shrinks with the point count.  Fitted on the holds
#: residuals of dihedrals of synthesized Kinect scenes at 0.6-2 m (seeds 31000.., 61000..):
#: a constant 0.5 deg floor instead made the near dihedrals 2-3x too wide and the far ones
#: too narrow (median z / k 0.14 at 0.6-1 m, 0.83 at 1.5-2 m; q90 0.5 and 6.9).
NORMAL_FOOTPRINT_K = 1.5
#: A fit error counts as "holds" when choosing the structure (notation) of a built tree
#: when it is within ``HOLDS_Z`` of its sigma widened by :data:`DECISION_FLOORS` in
#: quadrature.  Probabilities are the Bayesian layer's job; this only names the structure.
HOLDS_Z = 3.0
#: Systematic errors of outlines that the per-point noise model does not carry (edge
#: dropout, disparity quantisation along a side, corner rounding), used only to name a
#: built tree's structure, never in the reported :class:`Measurement` sigmas.
DECISION_FLOORS = {"sides_equal": 0.002, "opposite_sides_equal": 0.002, "angles_right": 1.5,
                   "opposite_sides_parallel": 1.5, "faces_congruent": 0.003,
                   "dihedral_right": 1.0}

_MC_DRAWS = 1000
_MC_Z: np.ndarray | None = None


def _mc_normals(k: int) -> np.ndarray:
    """Fixed standard-normal draws (1000, k) for propagating uncertainties."""
    global _MC_Z
    if _MC_Z is None or _MC_Z.shape[1] < k:
        _MC_Z = np.random.default_rng(20121).standard_normal((_MC_DRAWS, max(k, 16)))
    return _MC_Z[:, :k]


def _rms_under_holds(stat, sigmas: np.ndarray) -> float:
    """RMS of ``stat(errors)`` with independent errors ``N(0, sigmas^2)`` (rows of draws)."""
    s = np.asarray(sigmas, dtype=np.float64)
    s = np.where(np.isfinite(s) & (s > 0), s, 0.0)
    e = _mc_normals(len(s)) * s[None, :]
    v = stat(e)
    return float(np.sqrt(np.mean(v ** 2)))


def _finite(x, default: float) -> float:
    x = float(x)
    return x if math.isfinite(x) else float(default)


# ----------------------------------------------------------------------------- face measurements
def face_measurements(outline: Outline) -> dict:
    """The face-level fit errors of an outline as :class:`Measurement` records.

    Keys (see :data:`concepts.library.PROPERTIES`): ``sides_straight``,
    ``sides_equal``, ``opposite_sides_equal``, ``angles_right``,
    ``opposite_sides_parallel``, ``diagonal_axes``, ``side_axes``, ``four_corners``,
    ``radius_constant``; those that cannot be measured (e.g. sides of a disc,
    opposite sides of a triangle) are left out.
    """
    o = outline
    L = np.asarray(o.side_lengths_m, dtype=np.float64)
    A = np.asarray(o.angles_deg, dtype=np.float64)
    k = len(L)
    fep = o.fep
    r_mean = float(np.mean(fep.radius_m)) if len(fep.radius_m) else float("nan")
    floor = _finite(getattr(o, "residual_floor_m", float("nan")), 1e-3)
    out: dict = {}
    ps = o.prst_scores or {}

    # four_corners and radius_constant: always measurable from the FEP
    poly = _finite(getattr(fep, "polygonality", float("nan")), ps.get("polygonality", 1.0 if k else 0.0))
    poly = float(np.clip(poly, 0.0, 1.0))
    out["four_corners"] = Measurement(abs(k - 4) + (1.0 - poly), FOUR_CORNERS_SIGMA, max(k, 1), "1")
    rel = _finite(getattr(fep, "radius_rel_std", float("nan")),
                  float(np.std(fep.radius_m) / r_mean) if len(fep.radius_m) and r_mean > 0 else 0.0)
    rsig = max(floor / r_mean, 1e-3) if r_mean > 0 else 1e-3
    out["radius_constant"] = Measurement(rel, rsig, len(fep.radius_m), "1")
    if k < 3:
        return out

    sL = np.asarray(o.side_sigma_m, dtype=np.float64)
    sA = np.asarray(o.angle_sigma_deg, dtype=np.float64)
    sL = np.where(np.isfinite(sL) & (sL > 0), sL, floor)
    sA = np.where(np.isfinite(sA) & (sA > 0), sA, 0.1)
    res = np.asarray(o.side_residuals_m, dtype=np.float64)
    counts = np.asarray(o.side_counts, dtype=np.int64)
    res_ok = np.isfinite(res)
    if res_ok.any():
        straight = float(np.sqrt(np.mean(res[res_ok] ** 2)))
        out["sides_straight"] = Measurement(straight, floor, int(counts[res_ok].sum()), "m")
    out["sides_equal"] = Measurement(
        float(L.max() - L.min()),
        _rms_under_holds(lambda e: e.max(axis=1) - e.min(axis=1), sL), k, "m")
    if k % 2 == 0:
        h = k // 2
        idx = np.arange(h)
        out["opposite_sides_equal"] = Measurement(
            float(np.max(np.abs(L[idx] - L[idx + h]))),
            _rms_under_holds(lambda e: np.max(np.abs(e[:, idx] - e[:, idx + h]), axis=1), sL), k, "m")
    out["angles_right"] = Measurement(
        float(np.max(np.abs(A - 90.0))),
        _rms_under_holds(lambda e: np.max(np.abs(e), axis=1), sA), k, "deg")
    # adjacent interior angles of a parallelogram sum to 180
    nxt = np.roll(np.arange(k), -1)
    target = 180.0 if k == 4 else 2.0 * 180.0 * (k - 2) / k   # a regular k-gon's pair sum
    out["opposite_sides_parallel"] = Measurement(
        float(np.max(np.abs(A + A[nxt] - target))),
        _rms_under_holds(lambda e: np.max(np.abs(e + e[:, nxt]), axis=1), sA), k, "deg")
    thr = _finite(ps.get("threshold", float("nan")), 0.9)
    psig = math.hypot(max((1.0 - thr) / 3.0, 1e-3), _prst_corner_sigma(o, sL))
    diag = [float(x) for x in ps.get("diagonals", []) if np.isfinite(x)]
    bis = [float(x) for x in ps.get("side_bisectors", []) if np.isfinite(x)]
    if diag:
        out["diagonal_axes"] = Measurement(max(0.0, 1.0 - min(diag)), psig, len(diag), "1")
    if bis:
        out["side_axes"] = Measurement(max(0.0, 1.0 - min(bis)), psig, len(bis), "1")
    return out


#: ``1 - PRST score`` of a symmetric polygon whose corners move by ``sigma_c``: the
#: symmetric difference of the shape and its mirror image is about the perimeter times
#: the corner error, so its RMS is ``PRST_KAPPA sigma_c perimeter / area``; a Monte
#: Carlo of noisy squares, 2:1 to 4:1 rectangles and 40-55 deg rhombi gives 0.6-1.7
#: (``tests/test_build.py``).
PRST_KAPPA = 1.0


def _prst_corner_sigma(o: Outline, side_sigma_m: np.ndarray) -> float:
    """RMS of ``1 - PRST score`` of an axis of symmetry that the corner noise alone
    gives (see :data:`PRST_KAPPA`); a corner moves by ``side_sigma / sqrt(2)`` (a
    side's length error is the difference of its two corners' errors)."""
    c = np.asarray(o.corners_2d, dtype=np.float64).reshape(-1, 2)
    if len(c) < 3:
        return 0.0
    area = _polygon_area(c)
    per = float(np.sum(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)))
    sig_c = float(np.median(side_sigma_m)) / math.sqrt(2.0)
    if not (area > 0 and math.isfinite(sig_c)):
        return 0.0
    return PRST_KAPPA * sig_c * per / area


#: Largest share of a quadrilateral's area that the corners cut off an outline may
#: miss: the FEP rounds an acute corner (a 40-60 deg rhombus corner) or a corner lost
#: in edge noise into a short extra side, which cuts a thin triangle off the
#: quadrilateral (a cut side of a quarter of a 50 deg corner's sides misses ~1 %; the
#: side of a regular pentagon would have to miss 45 %).
CUT_AREA_FRACTION = 0.12


def _polygon_area(c: np.ndarray) -> float:
    x, y = c[:, 0], c[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _side_cut(c: np.ndarray, i: int):
    """The corner where the neighbours of side ``i`` (corner i -> i+1) meet when
    extended beyond it, and the area of the triangle it adds; None when they diverge."""
    k = len(c)
    p0, p1 = c[(i - 1) % k], c[i]               # side i-1 extended beyond corner i
    q0, q1 = c[(i + 2) % k], c[(i + 1) % k]     # side i+1 extended back beyond corner i+1
    d1, d2 = p1 - p0, q1 - q0
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12 * max(np.linalg.norm(d1) * np.linalg.norm(d2), 1e-24):
        return None
    t = ((q0[0] - p0[0]) * d2[1] - (q0[1] - p0[1]) * d2[0]) / den
    u = ((q0[0] - p0[0]) * d1[1] - (q0[1] - p0[1]) * d1[0]) / den
    if not (t > 1.0 and u > 1.0):               # the extensions meet behind the side
        return None
    x = p0 + t * d1
    return x, _polygon_area(np.array([p1, x, q1]))


def _without_side(o: Outline, i: int, x: np.ndarray) -> Outline:
    """Outline ``o`` with side ``i`` replaced by the corner ``x`` where its neighbours meet."""
    from dataclasses import replace
    c = np.asarray(o.corners_2d, dtype=np.float64).reshape(-1, 2)
    k = len(c)
    # the new corner takes the place of corners i and i+1 (counter-clockwise order kept)
    if i == k - 1:                              # corners k-1 and 0 merged: new corner first
        corner_old = [None] + list(range(1, k - 1))
    else:
        corner_old = list(range(i)) + [None] + list(range(i + 2, k))
    new_c = np.array([x if j is None else c[j] for j in corner_old])
    nxt, prv = np.roll(new_c, -1, axis=0), np.roll(new_c, 1, axis=0)
    new_L = np.linalg.norm(nxt - new_c, axis=1)
    uu, vv = prv - new_c, nxt - new_c
    cosang = np.einsum("ij,ij->i", uu, vv) / np.maximum(
        np.linalg.norm(uu, axis=1) * np.linalg.norm(vv, axis=1), 1e-12)
    new_A = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    # per side / corner uncertainties: sides keep theirs (the cut one goes; a side is
    # named by its start corner, the new corner starts the old side i+1); the new
    # corner's angle is that of two long sides, measured like any other corner's: its
    # uncertainty is the other corners' (the two it replaces were measured on the short
    # side and are far less certain)
    sL = np.asarray(o.side_sigma_m, dtype=np.float64)
    sA = np.asarray(o.angle_sigma_deg, dtype=np.float64)
    res = np.asarray(o.side_residuals_m, dtype=np.float64)
    cnt = np.asarray(o.side_counts)
    side_map = [(i + 1) % k if j is None else j for j in corner_old]
    kept = [float(sA[j]) for j in corner_old if j is not None]
    corner_sig = [float(np.median(kept)) if j is None else float(sA[j]) for j in corner_old]
    return replace(o, corners_2d=new_c, side_lengths_m=new_L, angles_deg=new_A,
                   side_sigma_m=sL[side_map], angle_sigma_deg=np.array(corner_sig),
                   side_residuals_m=res[side_map], side_counts=cnt[side_map])


def _repair_cut_corner(o: Outline) -> tuple[Outline, float]:
    """An outline of five or six corners as the quadrilateral whose corners it cut.

    Repeatedly, the side whose neighbours, extended to their intersection, add the
    least area is replaced by that intersection, while the added area stays within
    :data:`CUT_AREA_FRACTION` of the quadrilateral's.

    Returns the outline (unchanged when it cannot be repaired so) and the cut sides'
    total length as a fraction of the repaired quadrilateral's median side (0 when
    unchanged), which is added to ``four_corners``.
    """
    c = np.asarray(o.corners_2d, dtype=np.float64).reshape(-1, 2)
    L = np.asarray(o.side_lengths_m, dtype=np.float64)
    k = len(c)
    if k not in (5, 6) or len(L) != k or not np.all(np.isfinite(c)) or not np.all(np.isfinite(L)):
        return o, 0.0
    cur, cut_len, added = o, 0.0, 0.0
    try:
        while len(cur.corners_2d) > 4:
            cc = np.asarray(cur.corners_2d, dtype=np.float64)
            best = None
            # the side to cut runs along neither direction family of the outline (the
            # quadrilateral's sides do): a clipped corner's cut, not a shortened side
            fam = _direction_families(cc)
            cand = range(len(cc))
            if fam is not None and not np.all(fam[0] | fam[1]):
                cand = np.flatnonzero(~(fam[0] | fam[1]))
            for i in cand:
                r = _side_cut(cc, int(i))
                if r is not None and (best is None or r[1] < best[2]):
                    best = (i, r[0], r[1])
            if best is None:
                return o, 0.0
            i, x, a = best
            cut_len += float(np.linalg.norm(cc[(i + 1) % len(cc)] - cc[i]))
            added += a
            cur = _without_side(cur, i, x)
    except (TypeError, ValueError, IndexError):
        return o, 0.0
    quad = _polygon_area(np.asarray(cur.corners_2d, dtype=np.float64))
    if not quad > 0 or added > CUT_AREA_FRACTION * quad:
        return o, 0.0
    cur = _with_quadrilateral_prst(cur)
    return cur, cut_len / max(float(np.median(cur.side_lengths_m)), 1e-12)


#: A side belongs to a direction family when its direction is within this angle of the
#: family's longest side, degrees; the second family's longest side is at least
#: :data:`FAMILY_SPLIT_DEG` from the first's.
FAMILY_DEG = 15.0
FAMILY_SPLIT_DEG = 25.0


def side_family_measurements(outline: Outline) -> dict:
    """``side_families_right`` and ``side_families_equal`` of an outline of five or more
    corners, from the directions of its sides (empty for fewer corners).

    A parallelogram's sides run along two directions.  An outline that gained corners
    (a corner clipped by the image border or an occlusion, or rounded into a short
    side) keeps them: its sides fall into two direction families (each within
    :data:`FAMILY_DEG` of the family's longest side) and a few short cuts.  The angle
    between the two families is the corner angle whichever corner was cut, and each
    family's longest side is a whole side of the quadrilateral when a cut took one
    corner; so ``|angle - 90|`` (degrees) and the difference of the two longest sides
    (metres) tell a rectangle from a parallelogram and equal sides from unequal ones
    without choosing the corner to restore.

    Uncertainties: a side's direction error is its corners' angle error over sqrt(2)
    (median over the outline), a family's direction the length-weighted mean of its
    sides' (error over sqrt(members)); the two longest sides' length errors in quadrature.
    """
    o = outline
    c = np.asarray(o.corners_2d, dtype=np.float64).reshape(-1, 2)
    k = len(c)
    L = np.asarray(o.side_lengths_m, dtype=np.float64)
    if k < 5 or len(L) != k or not np.all(np.isfinite(c)) or not np.all(np.isfinite(L)):
        return {}
    fam = _direction_families(c)
    if fam is None:
        return {}
    fam_a, fam_b, a0, b0, ang = fam

    def mean_dir(m):                    # length-weighted mean direction (mod 180)
        z = np.sum(L[m] * np.exp(2j * np.radians(ang[m])))
        return float(np.mod(np.degrees(np.angle(z)) / 2.0, 180.0))
    theta = float(_line_sep_deg(mean_dir(fam_a), mean_dir(fam_b)))
    sA = np.asarray(o.angle_sigma_deg, dtype=np.float64)
    sA = sA[np.isfinite(sA) & (sA > 0)]
    s_dir = (float(np.median(sA)) if len(sA) else 1.0) / math.sqrt(2.0)
    s_theta = s_dir * math.sqrt(1.0 / fam_a.sum() + 1.0 / fam_b.sum())
    sL = np.asarray(o.side_sigma_m, dtype=np.float64)
    floor = _finite(getattr(o, "residual_floor_m", float("nan")), 1e-3)
    sL = np.where(np.isfinite(sL) & (sL > 0), sL, floor)
    n = int(fam_a.sum() + fam_b.sum())
    return {"side_families_right": Measurement(abs(90.0 - theta), max(s_theta, 1e-3), n, "deg"),
            "side_families_equal": Measurement(abs(float(L[a0] - L[b0])),
                                               float(math.hypot(sL[a0], sL[b0])), n, "m")}


def _line_sep_deg(a, b):
    """Angle between undirected lines of directions ``a`` and ``b`` (degrees mod 180),
    0..90 degrees."""
    x = np.abs(np.mod(a - b, 180.0))
    return np.minimum(x, 180.0 - x)


def _direction_families(c: np.ndarray):
    """The two direction families of a polygon's sides (corners ``c`` (K, 2), side i from
    corner i to i + 1): boolean masks of the sides within :data:`FAMILY_DEG` of the
    longest side and of the longest side at least :data:`FAMILY_SPLIT_DEG` from it,
    those two sides' indices, and every side's direction (degrees mod 180); None when
    every side runs along one direction."""
    d = np.roll(c, -1, axis=0) - c
    L = np.linalg.norm(d, axis=1)
    ang = np.mod(np.degrees(np.arctan2(d[:, 1], d[:, 0])), 180.0)
    order = np.argsort(-L, kind="stable")
    a0 = int(order[0])
    far = [int(i) for i in order if _line_sep_deg(ang[i], ang[a0]) >= FAMILY_SPLIT_DEG]
    if not far:
        return None
    b0 = far[0]
    fam_a = _line_sep_deg(ang, ang[a0]) <= FAMILY_DEG
    fam_b = (_line_sep_deg(ang, ang[b0]) <= FAMILY_DEG) & ~fam_a
    return fam_a, fam_b, a0, b0, ang


def _line_deg(v) -> float:
    return float(np.mod(np.degrees(np.arctan2(v[1], v[0])), 180.0))


def _with_quadrilateral_prst(o: Outline) -> Outline:
    """``o`` with the PRST scores of its (repaired) quadrilateral's diagonals and side
    bisectors: the outline's own scores are of the axes of the polygon it was
    (a pentagon's corner and side axes), not of the quadrilateral's."""
    from dataclasses import replace
    from perception.prst import reflection_scores
    c = np.asarray(o.corners_2d, dtype=np.float64).reshape(-1, 2)
    dirs = [_line_deg(c[(i + 1) % 4] - c[i]) for i in range(4)]
    diag = [_line_deg(c[i + 2] - c[i]) for i in range(2)]
    bis = []
    for i in range(2):      # the mean direction of opposite sides i, i + 2, turned by 90 deg
        z = np.exp(2j * np.radians(dirs[i])) + np.exp(2j * np.radians(dirs[i + 2]))
        bis.append(float(np.mod(np.degrees(np.angle(z)) / 2.0 + 90.0, 180.0)))
    try:
        sc = reflection_scores(c, np.array(diag + bis))
    except (ParameterError, ValueError):
        return o
    ps = dict(o.prst_scores or {})
    ps.update({"diagonals": [float(x) for x in sc[:2]], "side_bisectors": [float(x) for x in sc[2:]],
               "diagonal_axes_deg": diag, "side_bisector_axes_deg": bis})
    return replace(o, prst_scores=ps)


def _holds(meas: dict, key: str) -> bool:
    """Whether a measured property holds for naming a structure (see :data:`HOLDS_Z`)."""
    m = meas.get(key)
    if m is None or not math.isfinite(m.value):
        return False
    s = math.hypot(_finite(m.sigma, 0.0), DECISION_FLOORS.get(key, 0.0))
    return m.value <= HOLDS_Z * max(s, 1e-12)


def _structure(meas: dict, k: int) -> str:
    """The symmetry found: the face structure whose equalities all hold (3 sigma)."""
    if k < 3:            # the FEP found no corners: a disc (its radius is measured, not decided)
        return "circle"
    if k != 4:
        return "polygon"
    return quadrilateral_concept(
        sides_equal=_holds(meas, "sides_equal"), angles_right=_holds(meas, "angles_right"),
        opposite_sides_equal=_holds(meas, "opposite_sides_equal"),
        opposite_sides_parallel=_holds(meas, "opposite_sides_parallel"))


def quadrilateral_concept(sides_equal: bool, angles_right: bool, opposite_sides_equal: bool,
                          opposite_sides_parallel: bool) -> str:
    """The most specific four-sided face concept whose equalities all hold.

    Examples
    --------
    >>> quadrilateral_concept(True, True, True, True)
    'square'
    >>> quadrilateral_concept(False, False, True, True)
    'rhomboid'
    """
    if sides_equal and angles_right:
        return "square"
    if angles_right and opposite_sides_equal:
        return "rectangle"
    if sides_equal and opposite_sides_parallel:
        return "rhombus"
    if opposite_sides_equal and opposite_sides_parallel:
        return "rhomboid"
    return "quadrilateral"


def _circ_mean_deg(a_deg: np.ndarray, period: float) -> float:
    z = np.exp(2j * np.pi * np.asarray(a_deg) / period).mean()
    return float(np.angle(z) * period / (2 * np.pi))


def _lift(o: Outline, p2) -> np.ndarray:
    return np.asarray(o.origin_m, dtype=np.float64) + np.asarray(p2, dtype=np.float64) @ np.asarray(o.axes)


def _dir3(o: Outline, angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    return math.cos(a) * np.asarray(o.axes[0]) + math.sin(a) * np.asarray(o.axes[1])


def _attach_paths(tree: WreathProduct, face: Face, normal) -> None:
    """Put the FIO translation paths as {e} elements on the ℝ fibers (nearest in direction)."""
    trs = [t for t in (face.translations or ()) if getattr(t, "path_m", None) is not None]
    if not trs:
        return
    sides = [n for n in tree.walk() if isinstance(n.control, Translation)
             and len(n.fibers) == 1 and isinstance(n.fibers[0], Identity)]
    if not sides:
        return
    # positions and the normal as tuples of floats: Element's fast path (same values)
    normal = None if normal is None else tuple(np.asarray(normal, dtype=np.float64).reshape(-1).tolist())
    for t in trs:
        d = np.asarray(t.direction, dtype=np.float64)
        best = max(sides, key=lambda s: abs(float(d @ s.control.direction)))
        leaf = best.fibers[0]
        parents = (best.control.symbol,)
        line = bool(t.is_line)
        new = tuple(Element(position=tuple(p), normal=normal, parents=parents,
                            properties={"is_line": line})
                    for p in np.asarray(t.path_m, dtype=np.float64).reshape(-1, 3).tolist())
        best.fibers = (Identity(leaf.element, path=leaf.path + new),)


def face_tree(face: Face, noise: SensorNoise = KINECT_V1_NOISE) -> WreathProduct:
    """The wreath-product tree of a planar face, from its outline.

    Parameters
    ----------
    face : perception.features.Face
        A face with an :class:`~perception.features.Outline`.
    noise : SensorNoise
        Sensor model (the outline's uncertainties already follow it; kept for
        faces whose outline lacks them).

    Returns
    -------
    WreathProduct
        In the camera frame; ``attrs`` hold ``level="face"``, ``face_id``,
        ``structure`` (square / rectangle / rhombus / rhomboid / quadrilateral /
        polygon / circle), ``data_group`` (the group the corners' own symmetries
        generate, :func:`concepts.axioms.data_group`: D4 for a square, D2 for a
        rectangle or rhombus, Z2 for a rhomboid, {e} for none), ``complete``, the
        measured ``side_lengths_m``, ``angles_deg`` and ``reflection_axes_deg``, ``distance_m``.

    Raises
    ------
    ParameterError
        When the face has no outline.
    """
    if not isinstance(face, Face):
        raise ParameterError(f"face_tree: expected a perception.features.Face, got {type(face).__name__}")
    o = face.outline
    if o is None:
        raise ParameterError(f"face_tree: face {face.id} has no outline (too small)")
    families = side_family_measurements(o)     # of the outline as found (5+ corners)
    o, cut = _repair_cut_corner(o)
    meas = face_measurements(o)
    meas.update(families)
    flat = flat_measurement(face, noise)
    if flat is not None:
        meas["flat"] = flat
    if cut > 0 and "four_corners" in meas:
        fc = meas["four_corners"]
        meas["four_corners"] = Measurement(fc.value + cut, fc.sigma, fc.n, fc.unit)
    corners2 = np.asarray(o.corners_2d, dtype=np.float64).reshape(-1, 2)
    k = len(corners2)
    L = np.asarray(o.side_lengths_m, dtype=np.float64)
    A = np.asarray(o.angles_deg, dtype=np.float64)
    normal = np.asarray(face.plane.normal, dtype=np.float64)
    structure = _structure(meas, k)
    center2 = corners2.mean(axis=0) if k else np.zeros(2)
    c3 = _lift(o, center2)
    if k:
        dirs = np.degrees(np.arctan2(*(np.roll(corners2, -1, axis=0) - corners2)[:, ::-1].T))
    if structure == "circle":
        radius = float(np.mean(o.fep.radius_m)) if len(o.fep.radius_m) else 0.0
        if not radius > 0:
            raise ParameterError(f"face_tree: face {face.id} has a degenerate outline")
        tree = lib.circle_tree(radius, _lift(o, np.zeros(2)), normal)
    elif structure == "square":
        rot = _circ_mean_deg(dirs - 90.0 * np.arange(4), 360.0)
        tree = lib.square_tree(float(L.mean()), c3, _dir3(o, rot), _dir3(o, rot + 90.0))
    elif structure == "rectangle":
        rot = _circ_mean_deg(dirs - 90.0 * np.arange(4), 360.0)
        tree = lib.rectangle_tree(float((L[0] + L[2]) / 2), float((L[1] + L[3]) / 2), c3,
                                  _dir3(o, rot), _dir3(o, rot + 90.0))
    elif structure == "rhombus":
        alpha = float((A[0] + A[2]) / 2)
        d02 = corners2[2] - corners2[0]
        ang = math.degrees(math.atan2(d02[1], d02[0]))
        tree = lib.rhombus_tree(float(L.mean()), alpha, c3, _dir3(o, ang), _dir3(o, ang + 90.0))
    elif structure == "rhomboid":
        alpha = float((A[0] + A[2]) / 2)
        rot = _circ_mean_deg(np.array([dirs[0], dirs[2] - 180.0]), 360.0)
        tree = lib.parallelogram_tree(float((L[0] + L[2]) / 2), float((L[1] + L[3]) / 2), alpha, c3,
                                      _dir3(o, rot), _dir3(o, rot + 90.0), concept="rhomboid")
    else:
        tree = lib.quadrilateral_tree(_lift(o, corners2))
        tree.label = "quadrilateral" if k == 4 else f"polygon ({k} corners)"
    # measurements: sides_straight on the (first) ℝ node, the rest on the face root
    straight = meas.pop("sides_straight", None)
    tree.measurements = meas
    if straight is not None:
        side_nodes = [n for n in tree.walk() if isinstance(n.control, Translation)]
        (side_nodes[0] if side_nodes else tree).measurements["sides_straight"] = straight
    if k >= 3:
        sig = float(np.median(np.asarray(o.side_sigma_m, dtype=np.float64)))
        tol = HOLDS_Z * math.hypot(_finite(sig, 0.0), 5e-4)     # corner position tolerance
        data_sym = data_group(corners2, tol, check=False)[1]
    else:
        data_sym = "SO(2)"
    tree.attrs = {"level": "face", "face_id": int(face.id), "structure": structure,
                  "data_group": data_sym,
                  "complete": bool(face.complete), "cut_corner": round(float(cut), 4),
                  "side_lengths_m": [float(x) for x in L], "angles_deg": [float(x) for x in A],
                  "corners_m": [[float(v) for v in c] for c in _lift(o, corners2)] if k else [],
                  "side_sigma_m": [float(x) for x in np.asarray(o.side_sigma_m, dtype=np.float64)],
                  "reflection_axes_deg": [float(x) for x in np.asarray(o.reflection_axes_deg).reshape(-1)],
                  "distance_m": _finite(face.distance_m, float(np.asarray(o.origin_m)[2]))}
    tree.label = f"face {face.id}: {tree.label}"
    _attach_paths(tree, face, normal)
    return tree


#: Relative uncertainty of the sensor model's noise level (depth calibration, the noise
#: model's own fit): a plane that explains its points leaves an RMS residual of
#: ``sigma (1 +- this)``.
FLAT_NOISE_REL = 0.1


def plane_noise_sigma_m(points_m: np.ndarray, normal, noise: SensorNoise = KINECT_V1_NOISE) -> float:
    """RMS over the points of the sensor noise along a plane's normal, metres: axial noise
    times cos(theta), the lateral footprint times sin(theta), and the disparity
    quantisation step (uniform, step / sqrt(12)) times cos(theta), at each point's depth
    and incidence ``theta`` (:func:`surface_noise_sigma_m` with one normal)."""
    return surface_noise_sigma_m(points_m, normal, noise)


def surface_noise_sigma_m(points_m: np.ndarray, normal_at, noise: SensorNoise = KINECT_V1_NOISE) -> float:
    """RMS over the points of the sensor noise along a surface's normal, metres.

    The terms of :func:`plane_noise_sigma_m` at each point's depth and incidence on the
    surface, over every ``len // 1000``-th finite point.

    Parameters
    ----------
    points_m : ndarray (N, 3)
        Points in the camera frame, metres.
    normal_at : array (3,) or callable
        A plane's normal, or a function from points (M, 3) to their surface normals
        (M, 3), e.g. ``lambda q: perception.features.radial_m(fit, q)`` of a fitted cylinder
        or sphere (any length, any sign).
    noise : SensorNoise

    Returns
    -------
    float
        Metres; NaN without finite points.

    Examples
    --------
    >>> import numpy as np
    >>> p = np.c_[np.zeros(5), np.zeros(5), np.linspace(0.8, 1.2, 5)]
    >>> bool(np.isclose(surface_noise_sigma_m(p, [0, 0, 1]),
    ...                 surface_noise_sigma_m(p, lambda q: np.tile([0, 0, -2.0], (len(q), 1)))))
    True
    """
    from perception.sensor import quantisation_step_m
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    p = p[:: max(1, len(p) // 1000)]        # 1000 points pin the RMS to well under 1 %
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        return float("nan")
    ray = p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12)
    if callable(normal_at):
        nrm = np.asarray(normal_at(p), dtype=np.float64).reshape(-1, 3)
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        cos_t = np.clip(np.abs(np.einsum("ij,ij->i", nrm, ray)), 0.0, 1.0)
    else:
        n = np.asarray(normal_at, dtype=np.float64)
        n = n / max(np.linalg.norm(n), 1e-12)
        cos_t = np.clip(np.abs(ray @ n), 0.0, 1.0)
    theta = np.arccos(cos_t)
    ax = np.asarray(noise.sigma_z(p[:, 2], theta)) * cos_t
    lat = np.asarray(noise.sigma_lateral_px(theta)) * p[:, 2] / KINECT_V1.fx * np.sin(theta)
    q = np.asarray(quantisation_step_m(p[:, 2], KINECT_V1.fx, noise)) * cos_t / math.sqrt(12.0)
    return float(np.sqrt(np.mean(ax ** 2 + lat ** 2 + q ** 2)))


def flat_measurement(face: Face, noise: SensorNoise = KINECT_V1_NOISE) -> Measurement | None:
    """A face's plane-fit RMS residual in excess of the sensor noise (metres),
    ``sqrt(rms^2 - sigma^2)`` with ``sigma`` = :func:`plane_noise_sigma_m`; its sigma
    ``sigma sqrt(2 tau + tau^2)`` (``tau`` = :data:`FLAT_NOISE_REL`) is the most that a
    plane which explains the points leaves.  A patch of a cylinder's side or of a sphere
    segmented as a face leaves more (:func:`object_tree` counts its points as curved in
    ``planar``).  None when the face has fewer than 10 points."""
    pts = np.asarray(face.points_m, dtype=np.float64).reshape(-1, 3)
    rms = _finite(getattr(face.plane, "rms_m", float("nan")), float("nan"))
    if len(pts) < 10 or not math.isfinite(rms):
        return None
    sig = plane_noise_sigma_m(pts, face.plane.normal, noise)
    if not (math.isfinite(sig) and sig > 0):
        return None
    tau = FLAT_NOISE_REL
    return Measurement(float(math.sqrt(max(rms ** 2 - sig ** 2, 0.0))),
                       float(sig * math.sqrt(2 * tau + tau ** 2)), int(len(pts)), "m")


# ----------------------------------------------------------------------------- objects
def _normal_sigma_deg(face: Face) -> float:
    """Standard uncertainty of a face's plane normal, degrees: the random error of the
    fit, the boundary pixels' tilt (:data:`NORMAL_FOOTPRINT_K`) and the camera's
    systematic floor, in quadrature."""
    pl = face.plane
    o = face.outline
    ext = float(np.max(o.side_lengths_m)) if o is not None and len(o.side_lengths_m) else \
        (2.0 * float(np.mean(o.fep.radius_m)) if o is not None and len(o.fep.radius_m) else 0.05)
    ext = max(ext, 1e-3)
    n = max(int(pl.n_points), 3)
    rms = _finite(pl.rms_m, 1e-3)
    s = math.degrees(math.sqrt(12.0) * rms / (math.sqrt(n) * ext))
    z = float(face.distance_m)
    if not math.isfinite(z):        # the points' median depth only when none is given
        pts = np.asarray(face.points_m, dtype=np.float64).reshape(-1, 3)
        z = float(np.median(pts[:, 2])) if len(pts) else 1.0
    foot = NORMAL_FOOTPRINT_K * math.degrees(z / (KINECT_V1.fx * ext))
    return float(math.hypot(s, foot, NORMAL_SYSTEMATIC_DEG))


def _face_dims(tree: WreathProduct) -> tuple:
    """(short, long) mean opposite-side lengths of a face tree (circle: the diameter twice)."""
    L = np.asarray(tree.attrs.get("side_lengths_m", []), dtype=np.float64)
    if len(L) == 4:
        a, b = (L[0] + L[2]) / 2, (L[1] + L[3]) / 2
        return (min(a, b), max(a, b))
    if len(L):
        return (float(L.mean()), float(L.mean()))
    return (float("nan"), float("nan"))


def _dims_sigma(face: Face) -> np.ndarray:
    o = face.outline
    s = np.asarray(o.side_sigma_m, dtype=np.float64) if o is not None else np.zeros(0)
    if len(s) == 4:
        return np.array([math.hypot(s[0], s[2]) / 2, math.hypot(s[1], s[3]) / 2])
    if len(s):
        return np.full(2, float(np.sqrt(np.sum(s ** 2))) / len(s))
    return np.full(2, float("nan"))


#: Adjacent faces whose planes meet at less than this angle (or more than 180 minus it),
#: degrees, are taken as parallel (not adjacent: opposite faces, or a fold strip).
ADJACENT_MIN_DEG = 20.0
#: A side of an adjacent face runs along the edge it shares with a face when its
#: direction is within this angle of the line where their planes meet, degrees.
EDGE_ALONG_DEG = 12.0


def _adjacent_dihedral_deg(n_i: np.ndarray, n_j: np.ndarray) -> float | None:
    """The angle between two faces' unit normals, degrees, when their planes can be
    adjacent faces of an object (at least :data:`ADJACENT_MIN_DEG` from parallel); None
    for (nearly) parallel planes: opposite faces, or a strip along a fold."""
    ang = math.degrees(math.acos(float(np.clip(n_i @ n_j, -1.0, 1.0))))
    return ang if ADJACENT_MIN_DEG <= ang <= 180.0 - ADJACENT_MIN_DEG else None


def _parallel_pairs(faces: list) -> list:
    """``(id, id)`` pairs of an object's faces whose planes are parallel (within
    :data:`ADJACENT_MIN_DEG`): pieces of one face that the segmentation split (a
    prism's base and a fragment of it), or opposite faces."""
    ns = np.array([np.asarray(f.plane.normal, dtype=np.float64) for f in faces]).reshape(-1, 3)
    if len(ns) < 2:
        return []
    c = np.abs(ns @ ns.T)
    cut = math.cos(math.radians(ADJACENT_MIN_DEG))
    return [(int(faces[i].id), int(faces[j].id)) for i in range(len(faces))
            for j in range(i + 1, len(faces)) if c[i, j] > cut]


def _edge_along(tree: WreathProduct, direction: np.ndarray) -> tuple[float, float] | None:
    """Mean length (m) and its uncertainty of the sides of a four-cornered face tree that
    run along ``direction`` (within :data:`EDGE_ALONG_DEG`): the edge a face shares with
    an adjacent face and the side opposite it; None when it has no such side."""
    c = np.asarray(tree.attrs.get("corners_m", []), dtype=np.float64).reshape(-1, 3)
    sg = np.asarray(tree.attrs.get("side_sigma_m", []), dtype=np.float64)
    if len(c) != 4 or len(sg) != 4:
        return None
    d = np.roll(c, -1, axis=0) - c
    ln = np.linalg.norm(d, axis=1)
    along = np.abs((d / np.maximum(ln[:, None], 1e-12)) @ direction) > math.cos(math.radians(EDGE_ALONG_DEG))
    if not along.any():
        return None
    s = np.where(np.isfinite(sg) & (sg > 0), sg, np.nan)[along]
    s = float(np.sqrt(np.nanmean(s ** 2)) / math.sqrt(along.sum())) if np.isfinite(s).any() else 1e-3
    return float(ln[along].mean()), s


def _neighbour_sides(faces: list, trees: list, quads: list) -> None:
    """``adjacent_right`` of every face that meets an adjacent face of ``quads`` (the
    four-cornered faces and the large faces of any outline,
    :data:`DIHEDRAL_ANY_OUTLINE_SHARE`; the largest deviation of their dihedrals from
    90 deg), and ``sides_equal_adjacent`` of every face that meets two adjacent
    four-cornered faces
    along two different edge directions: the face's two side lengths as measured on the
    adjacent faces' outlines (each adjacent face's sides along the shared edge), their
    difference as the fit error.  It is independent of the face's own outline, so a
    prism's base whose own corners are lost still shows whether it is a rhombus (its
    sides' widths equal) or a rhomboid; stored on the face tree's measurements."""
    qi = [i for i, f in enumerate(faces) if f.id in quads]
    ns = [np.asarray(f.plane.normal, dtype=np.float64) for f in faces]
    pts = [len(f.points_m) for f in faces]
    # each face's normal uncertainty once (it was evaluated twice per face pair)
    sg = [_normal_sigma_deg(f) for f in faces]
    cos_adj = math.cos(math.radians(ADJACENT_MIN_DEG))
    for i, (f, t) in enumerate(zip(faces, trees)):
        found = []              # (points of the adjacent face, edge direction, length, sigma)
        devs, sigs = [], []     # the face's role: its dihedrals with the adjacent quads
        for j in qi:
            ang = None if j == i else _adjacent_dihedral_deg(ns[i], ns[j])
            if ang is None:
                continue
            devs.append(abs(ang - 90.0))
            sigs.append(math.hypot(sg[i], sg[j]))
            u = np.cross(ns[i], ns[j])
            u /= max(np.linalg.norm(u), 1e-12)
            e = _edge_along(trees[j], u)
            if e is not None:
                found.append((pts[j], bool(faces[j].complete), u, e[0], e[1]))
        if devs:
            t.measurements["adjacent_right"] = Measurement(
                float(max(devs)), _rms_under_holds(lambda e: np.max(np.abs(e), axis=1),
                                                   np.array(sigs)), len(devs), "deg")
        found.sort(key=lambda x: (not x[1], -x[0]))
        pair = None
        for a in range(len(found)):
            for b in range(a + 1, len(found)):
                if abs(float(found[a][2] @ found[b][2])) < cos_adj:
                    pair = (found[a], found[b])
                    break
            if pair:
                break
        if pair is None:
            continue
        (_, _, _, la, sa), (_, _, _, lb, sb) = pair
        t.measurements["sides_equal_adjacent"] = Measurement(abs(la - lb), math.hypot(sa, sb), 2, "m")


def _object_face_measurements(faces: list, trees: list) -> tuple[dict, list]:
    """The object-level measurements of its faces (``faces_congruent``,
    ``dihedral_right``; the faces' ``adjacent_right`` and ``sides_equal_adjacent`` go on
    their trees) and the ``(id, id)`` pairs of faces that ``dihedral_right`` compares."""
    out: dict = {}
    polys = [(f, t) for f, t in zip(faces, trees) if len(t.attrs.get("side_lengths_m", [])) >= 3]
    use = [(f, t) for f, t in polys if f.complete]
    if len(use) < 2:
        use = polys
    if len(use) >= 2:
        dims = np.array([_face_dims(t) for _, t in use])              # (F, 2)
        sig = np.array([_dims_sigma(f) for f, _ in use])              # (F, 2)
        val = float(max(np.ptp(dims[:, 0]), np.ptp(dims[:, 1])))
        F = len(use)

        def stat(e):
            e = e.reshape(len(e), F, 2)
            return np.max(e.max(axis=1) - e.min(axis=1), axis=1)

        out["faces_congruent"] = Measurement(val, _rms_under_holds(stat, sig.reshape(-1)), F, "m")
    # dihedrals between the faces outlined with four corners: every face of a cube, box
    # or parallelogram prism has four; a small triangle or pentagon is a fragment (a
    # strip of mixed pixels along an edge, a piece cut off by the segmentation), whose
    # plane meets the real faces at any angle -- a large face whose outline lost or
    # gained corners is not (DIHEDRAL_ANY_OUTLINE_SHARE); so does a strip of mixed
    # pixels along a fold (:func:`_fold_strips`), and a speck of DIHEDRAL_MIN_SHARE
    strips = _fold_strips(faces)
    most = max((len(f.points_m) for f in faces), default=0)
    strips |= {f.id for f in faces if len(f.points_m) < DIHEDRAL_MIN_SHARE * most}
    quads = [f for f, t in zip(faces, trees) if f.id not in strips and (
             len(t.attrs.get("side_lengths_m", [])) == 4 or
             len(f.points_m) >= DIHEDRAL_ANY_OUTLINE_SHARE * most)]
    _neighbour_sides(faces, trees, {f.id for f in quads})
    pairs = []
    if len(quads) >= 2:
        ns = [np.asarray(f.plane.normal, dtype=np.float64) for f in quads]
        sg = [_normal_sigma_deg(f) for f in quads]
        devs, sigs = [], []
        for i in range(len(quads)):
            for j in range(i + 1, len(quads)):
                ang = _adjacent_dihedral_deg(ns[i], ns[j])
                if ang is None:
                    continue                # (nearly) parallel planes: not adjacent faces
                devs.append(abs(ang - 90.0))
                sigs.append(math.hypot(sg[i], sg[j]))
                pairs.append((int(quads[i].id), int(quads[j].id)))
        if devs:
            out["dihedral_right"] = Measurement(
                float(max(devs)), _rms_under_holds(lambda e: np.max(np.abs(e), axis=1), np.array(sigs)),
                len(devs), "deg")
    return out, pairs


def _curved_fit_measurement(points: np.ndarray, fit, noise: SensorNoise) -> Measurement:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        sig = float(noise.sigma_z(1.0))
    else:
        nrm = radial_m(fit, p)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        ray = p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12)
        cos_t = np.clip(np.abs(np.einsum("ij,ij->i", nrm, ray)), 0.0, 1.0)
        theta = np.arccos(cos_t)
        # noise along the surface normal: the axial part (along the ray) times cos(theta)
        # plus the lateral part (pixel jitter times the footprint) times sin(theta)
        ax = np.asarray(noise.sigma_z(p[:, 2], theta)) * cos_t
        lat = np.asarray(noise.sigma_lateral_px(theta)) * p[:, 2] / KINECT_V1.fx * np.sin(theta)
        sig = float(np.sqrt(np.mean(ax ** 2 + lat ** 2)))
    return Measurement(_finite(fit.rms_m, float("nan")), sig, int(fit.n_points), "m")


def _cylinder_node(obj: ObjectSegment, seg, face_trees: list) -> tuple:
    """``{e} ≀ SO(2) ≀ ℝ`` from a cylinder fit; the cap's circle face tree is the fiber
    when a circle face lies across the axis.  Returns (node, used face tree or None)."""
    cf = seg.cylinder
    a = np.asarray(cf.axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    p0 = np.asarray(cf.point_m, dtype=np.float64)
    pts = np.asarray(seg.points_m, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    cap = None
    for t in face_trees:
        if t.attrs.get("structure") == "circle" and abs(float(np.asarray(t.control.axis) @ a)) > 0.95:
            cap = t
            break
    if cap is not None:
        c = np.asarray(cap.control.center_m, dtype=np.float64)
        tt = (pts - c) @ a if len(pts) else np.array([-_finite(cf.height_m, 0.1)])
        if np.median(tt) < 0:
            a = -a
            tt = -tt
        length = float(max(tt.max(), 1e-6))
        fiber = cap
        start = c
    else:
        tt = (pts - p0) @ a if len(pts) else np.array([0.0, _finite(cf.height_m, 0.1)])
        t0 = float(tt.min())
        length = float(max(tt.max() - t0, 1e-6))
        start = p0 + t0 * a
        fiber = lib.circle_tree(float(cf.radius_m), start, a)
        fiber.label = "rim (from the cylinder fit)"
        fiber.attrs = {"structure": "circle", "source": "cylinder fit"}   # not a seen face
    node = WreathProduct(fiber, Translation(a, start_m=start, length_m=length), label="cylinder")
    return node, cap


def object_tree(obj: ObjectSegment, noise: SensorNoise = KINECT_V1_NOISE) -> WreathProduct:
    """The wreath-product tree of an object: its face trees under the group they show,
    or the tree of its cylinder or sphere fit.

    A cylinder or sphere fit shapes the tree when the object has no outlined face or
    its curved points are at least :data:`CURVED_FRACTION` of the object's points;
    otherwise its fit error is kept as a measurement of the planar tree.

    Control group of planar objects (:data:`HOLDS_Z` sigma decisions on the measured errors):
    all faces square, congruent and at right dihedrals -> the cube's rotations ``O``;
    right dihedrals -> the box's rotations ``D2``; a parallelogram face or a
    non-right dihedral -> the prism's ``Z2 × Z2`` (half-turn about the axis × the
    mid-height mirror); a single face -> ``{e}`` (no object symmetry seen).

    Parameters
    ----------
    obj : perception.features.ObjectSegment
    noise : SensorNoise

    Returns
    -------
    WreathProduct
        ``attrs``: ``level="object"``, ``object_id``, ``structure`` (cube / box / prism /
        cylinder / sphere / faces / empty), ``face_ids`` (in fiber order).

    Raises
    ------
    ParameterError
        When the object has neither a face with an outline nor a fitted curved segment.
    """
    if not isinstance(obj, ObjectSegment):
        raise ParameterError(f"object_tree: expected an ObjectSegment, got {type(obj).__name__}")
    faces = [f for f in obj.faces if getattr(f, "outline", None) is not None]
    trees = [face_tree(f, noise) for f in faces]
    meas, dihedral_pairs = _object_face_measurements(faces, trees)
    n_face_pts = sum(len(f.points_m) for f in obj.faces)
    n_curved = sum(len(c.points_m) for c in obj.curved)
    total = n_face_pts + n_curved
    if total:
        # the points of a "face" that no plane explains (a patch of a cylinder's side or
        # of a sphere segmented as a face: its residual exceeds the noise by HOLDS_Z
        # sigma) are not on a planar face either -- unless its outline has 3 or 5+
        # corners: such a fragment is a strip of mixed pixels along an edge, whose
        # residual the mixed pixels inflate (in the benchmark, 48 of the 75 faces over
        # 3 sigma were such strips of boxes, cubes and prisms, 1 a patch of a sphere)
        n_bent = 0
        measured = {id(f): t.measurements.get("flat") for f, t in zip(faces, trees)}
        fragment = {id(f) for f, t in zip(faces, trees) if t.attrs.get("structure") == "polygon"}
        for f in obj.faces:
            m = measured[id(f)] if id(f) in measured else flat_measurement(f, noise)
            if m is not None and m.sigma > 0 and id(f) not in fragment:
                # in proportion to the evidence: from none at HOLDS_Z sigma to all of
                # the face's points at HOLDS_Z + BENT_RAMP_Z sigma
                w = min(max((m.value / m.sigma - HOLDS_Z) / BENT_RAMP_Z, 0.0), 1.0)
                n_bent += w * len(f.points_m)
        meas["planar"] = Measurement((n_curved + n_bent) / total, PLANAR_SIGMA, total, "1")
        # the complement: a sphere has no planar part, while a flat object's false
        # curved segments and a cylinder's cap leave a good share of it on planes
        meas["curved"] = Measurement(1.0 - (n_curved + n_bent) / total, PLANAR_SIGMA, total, "1")
    cyls = [c for c in obj.curved if getattr(c, "cylinder", None) is not None]
    sphs = [c for c in obj.curved if getattr(c, "sphere", None) is not None]
    for c in cyls[:1]:
        meas["cylinder_fit"] = _curved_fit_measurement(c.points_m, c.cylinder, noise)
    for c in sphs[:1]:
        meas["sphere_fit"] = _curved_fit_measurement(c.points_m, c.sphere, noise)
    attrs = {"level": "object", "object_id": int(obj.id), "complete": bool(obj.complete)}
    if "dihedral_right" in meas:
        # the faces each dihedral compares: which of them is a prism's base tells whether
        # they should meet at 90 deg (a base and a side) or not (two sides)
        attrs["dihedral_pairs"] = [list(p) for p in dihedral_pairs]
    parallel = _parallel_pairs(faces)
    if parallel:
        # faces whose planes are parallel play the same role: the pieces of a prism's
        # base that the segmentation split share the base role
        attrs["parallel_pairs"] = [list(p) for p in parallel]

    curved_main = None
    # a fitted primitive shapes the tree when it explains a good part of the object (a
    # cylinder seen from above still shows most of its side), not a sliver on a box's edge
    if (cyls or sphs) and (not trees or n_curved >= CURVED_FRACTION * max(total, 1)):
        # the primitive that explains more points (relative to its noise) shapes the tree
        cand = [("cylinder", c, len(c.points_m), meas["cylinder_fit"]) for c in cyls[:1]] + \
               [("sphere", c, len(c.points_m), meas["sphere_fit"]) for c in sphs[:1]]
        cand.sort(key=lambda x: (x[3].z, -x[2]))
        curved_main = cand[0]
    if curved_main is not None:
        kind, seg = curved_main[0], curved_main[1]
        if kind == "cylinder":
            node, cap = _cylinder_node(obj, seg, trees)
            rest = [t for t in trees if t is not cap]
            if rest and cap is not None:
                # other faces too: every face tree must be a direct fiber of the object
                # (the Bayesian layer reads them there), so the side sweeps the fitted rim
                node, _ = _cylinder_node(obj, seg, [])
                rest = list(trees)
            attrs["radius_m"] = float(seg.cylinder.radius_m)
            attrs["radius_sigma_m"] = _finite(seg.cylinder.radius_sigma_m, float("nan"))
        else:
            sf = seg.sphere
            node = lib.sphere_tree(float(sf.radius_m), np.asarray(sf.center_m, dtype=np.float64))
            rest = list(trees)
            attrs["radius_m"] = float(sf.radius_m)
            attrs["radius_sigma_m"] = _finite(sf.radius_sigma_m, float("nan"))
        attrs["structure"] = kind
        node.attrs = {}
        if rest:
            root = WreathProduct([node] + rest, Identity(), label=f"object {obj.id}")
            attrs["face_ids"] = [int(t.attrs["face_id"]) for t in root.fibers
                                 if isinstance(t, WreathProduct) and t.level == "face"
                                 and "face_id" in t.attrs]
        else:
            root = node
            root.label = f"object {obj.id}: {kind}"
            attrs["face_ids"] = [int(t.attrs["face_id"]) for t in root.fibers
                                 if isinstance(t, WreathProduct) and t.level == "face"
                                 and "face_id" in t.attrs]
        root.measurements = meas
        root.attrs = attrs
        return root

    if not trees:
        raise ParameterError(f"object_tree: object {obj.id} has no face with an outline and "
                             f"no fitted cylinder or sphere")
    ctrl, structure = _planar_control(faces, trees, meas)
    attrs["structure"] = structure
    attrs["face_ids"] = [int(f.id) for f in faces]
    return WreathProduct(trees, ctrl, label=f"object {obj.id}: {structure}", measurements=meas,
                         attrs=attrs)


def _planar_control(faces: list, trees: list, meas: dict):
    """The rotation group the faces show, with its frame and centre."""
    if len(trees) < 2:
        return Identity(), "faces"
    structures = [t.attrs["structure"] for t in trees]
    normals = np.array([np.asarray(f.plane.normal, dtype=np.float64) for f in faces])
    right = _holds(meas, "dihedral_right")
    congruent = _holds(meas, "faces_congruent")
    parallelogram = any(s in ("rhombus", "rhomboid") for s in structures)
    if right and not parallelogram and all(s in ("square", "rectangle") for s in structures):
        axes = _orthonormal_axes(normals)
        center = _box_center(faces, trees, normals)
        if congruent and all(s == "square" for s in structures):
            return CubeRotations(axes, center), "cube"
        return BoxRotations(axes, center), "box"
    if parallelogram or not right:
        axis, center = _prism_axis(faces, trees, normals, structures)
        return DirectProduct(HalfTurn(axis, center), Reflection(axis, center)), "prism"
    return Identity(), "faces"


def _orthonormal_axes(normals: np.ndarray) -> np.ndarray:
    """Right-handed orthonormal rows nearest the (2 or 3) face normals."""
    n = list(normals[:3])
    if len(n) == 2:
        n.append(np.cross(n[0], n[1]))
    m = np.array(n, dtype=np.float64)
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    if np.linalg.det(r) < 0:
        r[2] = -r[2]
    return r


def _sides_along(faces, direction) -> list:
    """Lengths (m) of the outline sides of ``faces`` that run along ``direction``
    (|cos| > 0.9): an object's extent along a face normal or a prism axis."""
    out = []
    for f in faces:
        o = f.outline
        if o is None:
            continue
        c2 = np.asarray(o.corners_2d, dtype=np.float64)
        if len(c2) < 3:
            continue
        d3 = (np.roll(c2, -1, axis=0) - c2) @ np.asarray(o.axes)
        ln = np.linalg.norm(d3, axis=1)
        par = np.abs((d3 / np.maximum(ln[:, None], 1e-12)) @ direction) > 0.9
        out.extend(ln[par].tolist())
    return out


def _box_center(faces, trees, normals) -> np.ndarray:
    """Centre of a box: each face's centre moved inwards by half the object's depth
    along its normal (the length of the other faces' sides parallel to it)."""
    cs = []
    for i, (f, t) in enumerate(zip(faces, trees)):
        ni = normals[i]
        depth = _sides_along([fj for j, fj in enumerate(faces) if j != i], ni)
        h = float(np.mean(depth)) if depth else float(np.mean(t.attrs["side_lengths_m"] or [0.0]))
        c = np.asarray(f.outline.origin_m, dtype=np.float64)
        cs.append(c - ni * h / 2.0)
    return np.mean(cs, axis=0)


def _prism_axis(faces, trees, normals, structures):
    """Axis (a unit vector) and centre of a parallelogram prism."""
    base = [i for i, s in enumerate(structures) if s in ("rhombus", "rhomboid")]
    if base:
        i = base[0]
        axis = normals[i]
        # half height: the other faces' sides parallel to the axis
        hs = _sides_along([f for j, f in enumerate(faces) if j != i], axis)
        h = float(np.mean(hs)) if hs else 0.0
        center = np.asarray(faces[i].outline.origin_m, dtype=np.float64) - axis * h / 2.0
        return axis, center
    # no base visible: the axis is the line of the most oblique pair of side faces
    best, pair = -1.0, (0, 1)
    for i in range(len(faces)):
        for j in range(i + 1, len(faces)):
            dev = abs(math.degrees(math.acos(float(np.clip(normals[i] @ normals[j], -1, 1)))) - 90.0)
            if dev > best:
                best, pair = dev, (i, j)
    axis = np.cross(normals[pair[0]], normals[pair[1]])
    axis = axis / max(np.linalg.norm(axis), 1e-12)
    center = np.mean([np.asarray(faces[k].outline.origin_m) for k in pair], axis=0)
    return axis, center


# ----------------------------------------------------------------------------- segment JSON
def annotate_segment_dict(doc: dict, segmentation, noise: SensorNoise = KINECT_V1_NOISE) -> dict:
    """Add the ``"wreath"`` notation to each object and face of a ``wreath segment`` dict.

    Parameters
    ----------
    doc : dict
        The per-scan dict of :func:`perception.report.segmentation_to_dict` (keys
        ``objects`` -> ``faces``, each with ``id``), or a document ``{"scans": [...]}``
        holding exactly one such dict.
    segmentation : perception.features.Segmentation
        The segmentation the dict was made from (objects and faces matched by id).

    Returns
    -------
    dict
        ``doc`` itself, annotated in place: ``object["wreath"]`` and ``face["wreath"]``
        (notation strings; None when no tree could be built, e.g. a face without outline).
    """
    scan = doc
    if "scans" in doc and isinstance(doc["scans"], list) and len(doc["scans"]) == 1:
        scan = doc["scans"][0]
    objs = {int(o.id): o for o in segmentation.objects}
    for od in scan.get("objects", []) or []:
        obj = objs.get(int(od.get("id", -1)))
        if obj is None:
            continue
        try:
            tree = object_tree(obj, noise)
            od["wreath"] = tree.notation()
            face_nodes = {t.attrs.get("face_id"): t for t in tree.walk() if t.level == "face"}
        except ParameterError:
            od["wreath"] = None
            face_nodes = {}
        for fd in od.get("faces", []) or []:
            fid = fd.get("id")
            if fid in face_nodes:
                fd["wreath"] = face_nodes[fid].notation()
            else:
                face = next((f for f in obj.faces if f.id == fid), None)
                try:
                    fd["wreath"] = face_tree(face, noise).notation() if face is not None else None
                except ParameterError:
                    fd["wreath"] = None
    return doc
