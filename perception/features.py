"""Result types of the perception layer: what a scan is segmented into.

These frozen dataclasses are the contract between :mod:`perception` and the
layers above it (:mod:`concepts` builds wreath-product trees from them,
:mod:`bayes` scores those).  All coordinates are metres in the camera frame
(x right, y down, z forward); normals are unit vectors pointing towards the
camera; a plane is ``normal . x + offset_m = 0`` so ``offset_m`` is the
distance of the plane from the camera centre.

Arrays inside these records are never modified after construction.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

__all__ = ["Plane", "FEP", "Outline", "Translation", "Face", "IntersectionLine",
           "CurvedSegment", "CylinderFit", "SphereFit", "ObjectSegment", "Segmentation", "radial_m"]


@dataclass(frozen=True, eq=False)
class Plane:
    """An infinite plane ``normal . x + offset_m = 0`` fitted to points.

    Attributes
    ----------
    normal : ndarray (3,)
        Unit normal, camera frame, pointing towards the camera.
    offset_m : float
        Distance of the plane from the camera centre, metres.
    centroid_m : ndarray (3,)
        Centroid of the inliers, metres.
    n_points : int
        Number of inliers behind the fit.
    rms_m : float
        Root-mean-square point-to-plane residual, metres.
    """

    normal: np.ndarray
    offset_m: float
    centroid_m: np.ndarray
    n_points: int
    rms_m: float

    def distance(self, points_m: np.ndarray) -> np.ndarray:
        """Signed distance of points (N, 3) from the plane, metres (positive towards the camera)."""
        return np.asarray(points_m) @ self.normal + self.offset_m


@dataclass(frozen=True, eq=False)
class FEP:
    """Frieze Expansion Pattern of a face outline: hull distance r(theta) around the centroid.

    Attributes
    ----------
    theta_deg : ndarray (M,)
        Angles in the face's plane frame, degrees in [0, 360).
    radius_m : ndarray (M,)
        Distance from the centroid to the hull boundary at each angle, metres.
    minima_deg, maxima_deg : ndarray
        Angles of the local minima (side midpoints) and maxima (corners).
    radius_rel_std : float
        Standard deviation of r(theta) over its mean (0 for a circle about its centre).
    polygonality : float
        Fraction of the outline's total turning (360 deg) that happens at its corners
        (1 for a polygon, about 0 for a circle).
    """

    theta_deg: np.ndarray
    radius_m: np.ndarray
    minima_deg: np.ndarray
    maxima_deg: np.ndarray
    radius_rel_std: float = float("nan")
    polygonality: float = float("nan")


@dataclass(frozen=True, eq=False)
class Outline:
    """A planar face's outline with its measured sides, corners and fit errors.

    Sides are numbered so that side ``i`` runs from corner ``i`` to corner
    ``i + 1``; angle ``i`` is the interior angle at corner ``i``.

    Attributes
    ----------
    origin_m : ndarray (3,)
        Origin of the plane frame (the face centroid), camera frame.
    axes : ndarray (2, 3)
        Unit vectors u, v of the plane frame, camera frame.
    hull_2d : ndarray (H, 2)
        Convex hull of the face points in the plane frame, metres.
    corners_2d : ndarray (K, 2)
        Corners in the plane frame, metres, counter-clockwise.
    side_lengths_m : ndarray (K,)
    angles_deg : ndarray (K,)
        Interior corner angles, degrees.
    side_residuals_m : ndarray (K,)
        RMS distance of the boundary points of each side from its fitted line.
    side_counts : ndarray (K,)
        Number of boundary points behind each side.
    side_sigma_m : ndarray (K,)
        Standard uncertainty of each side length (noise model, point count).
    angle_sigma_deg : ndarray (K,)
        Standard uncertainty of each corner angle.
    fep : FEP
    reflection_axes_deg : ndarray
        Directions (plane frame, degrees in [0, 180)) of the reflection axes through
        the centroid that the PRST accepts as symmetries.
    prst_scores : dict
        Named PRST scores, e.g. ``{"sides": [...], "diagonals": [...]}`` (1 = perfect symmetry).
    residual_floor_m : float
        Side residual expected of a perfectly straight side under the noise model and the
        sampling (what ``side_residuals_m`` is compared against), metres.
    point_spacing_m : float
        Median nearest-neighbour distance of the face points in the plane, metres
        (reused by :func:`perception.fio.face_translations`); NaN when unknown.
    """

    origin_m: np.ndarray
    axes: np.ndarray
    hull_2d: np.ndarray
    corners_2d: np.ndarray
    side_lengths_m: np.ndarray
    angles_deg: np.ndarray
    side_residuals_m: np.ndarray
    side_counts: np.ndarray
    side_sigma_m: np.ndarray
    angle_sigma_deg: np.ndarray
    fep: FEP
    reflection_axes_deg: np.ndarray
    prst_scores: dict = field(default_factory=dict)
    residual_floor_m: float = float("nan")
    point_spacing_m: float = float("nan")

    @property
    def corners_m(self) -> np.ndarray:
        """Corners in the camera frame, metres, shape (K, 3)."""
        return self.origin_m + self.corners_2d @ self.axes


@dataclass(frozen=True, eq=False)
class Translation:
    """A translational symmetry found by the focal interest operator (a side as ℝ).

    Attributes
    ----------
    path_m : ndarray (P, 3)
        The focal point's path ({e} elements), camera frame.
    direction : ndarray (3,)
        Unit direction of the fitted line.
    point_m : ndarray (3,)
        A point on the line.
    length_m : float
    residual_m : float
        RMS distance of the path from the line.
    is_line : bool
        True when the residual is below the operator's threshold (the path is an ℝ).
    """

    path_m: np.ndarray
    direction: np.ndarray
    point_m: np.ndarray
    length_m: float
    residual_m: float
    is_line: bool


@dataclass(frozen=True, eq=False)
class Face:
    """A planar segment of an object (or the support).

    Attributes
    ----------
    id : int
    plane : Plane
    points_m : ndarray (N, 3)
        The face's points, camera frame.
    pixels : ndarray (N,) of int or None
        Flat pixel indices into the depth image (organized input), else None.
    outline : Outline or None
        None when the face is too small for an outline.
    complete : bool
        False when the face touches the image border, a hole or an occluder.
    translations : tuple of Translation
    distance_m : float
        Median depth of the face's points.
    """

    id: int
    plane: Plane
    points_m: np.ndarray
    pixels: Optional[np.ndarray]
    outline: Optional[Outline]
    complete: bool
    translations: tuple = ()
    distance_m: float = float("nan")

    @property
    def normal(self) -> np.ndarray:
        return self.plane.normal


@dataclass(frozen=True, eq=False)
class IntersectionLine:
    """The line where the planes of two adjacent faces meet.

    Attributes
    ----------
    faces : tuple (int, int)
        Ids of the two faces.
    direction : ndarray (3,)
        Unit direction ``n1 x n2``.
    point_m : ndarray (3,)
        The point of the line closest to the two face centroids' midpoint.
    edge_points_m : ndarray (E, 3)
        Edge points within ``radius_m`` of the line.
    radius_m : float
    angle_deg : float
        Dihedral angle between the two face normals.
    """

    faces: tuple
    direction: np.ndarray
    point_m: np.ndarray
    edge_points_m: np.ndarray
    radius_m: float
    angle_deg: float


@dataclass(frozen=True, eq=False)
class CylinderFit:
    """A cylinder: axis ``point_m + t axis``, radius, and its extent along the axis."""

    point_m: np.ndarray
    axis: np.ndarray
    radius_m: float
    height_m: float
    n_points: int
    rms_m: float
    radius_sigma_m: float = float("nan")


@dataclass(frozen=True, eq=False)
class SphereFit:
    """A sphere fitted to points."""

    center_m: np.ndarray
    radius_m: float
    n_points: int
    rms_m: float
    radius_sigma_m: float = float("nan")


def radial_m(fit, points_m: np.ndarray) -> np.ndarray:
    """Vectors from a fitted primitive's axis or centre to the points ``(N, 3)``, metres.

    ``fit`` is a sphere (anything with ``center_m``: :class:`SphereFit`,
    ``shapes.SphereLSQ``) or a cylinder (``point_m`` and ``axis``, normalised here:
    :class:`CylinderFit`, ``shapes.CylinderLSQ``).  The vectors' lengths are the
    points' distances from the centre or the axis, their directions the surface
    normals at the points.

    Examples
    --------
    >>> import numpy as np
    >>> c = CylinderFit(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.1, 0.2, 0, 0.0)
    >>> radial_m(c, np.array([[0.1, 0.0, 0.5]])).tolist()
    [[0.1, 0.0, 0.0]]
    """
    q = np.asarray(points_m, dtype=np.float64)
    if getattr(fit, "center_m", None) is not None:
        return q - fit.center_m
    a = np.asarray(fit.axis, dtype=np.float64)
    a = a / max(float(np.linalg.norm(a)), 1e-12)
    v = q - fit.point_m
    return v - np.outer(v @ a, a)


@dataclass(frozen=True, eq=False)
class CurvedSegment:
    """A non-planar segment (cylinder side, sphere, or unexplained curved surface).

    Attributes
    ----------
    id : int
    points_m : ndarray (N, 3)
    normals : ndarray (N, 3) or None
    pixels : ndarray (N,) of int or None
    cylinder, sphere : CylinderFit or SphereFit or None
        Filled by the RANSAC stage when a primitive explains the points.
    complete : bool
    """

    id: int
    points_m: np.ndarray
    normals: Optional[np.ndarray]
    pixels: Optional[np.ndarray]
    cylinder: Optional[CylinderFit] = None
    sphere: Optional[SphereFit] = None
    complete: bool = True


@dataclass(frozen=True, eq=False)
class ObjectSegment:
    """One object above the support: its planar faces and curved segments."""

    id: int
    faces: tuple
    curved: tuple
    lines: tuple
    centroid_m: np.ndarray
    complete: bool = True


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Everything perception found in one scan.

    Attributes
    ----------
    support : Plane or None
        The table or floor the objects rest on.
    objects : tuple of ObjectSegment
    shape : tuple (H, W) or None
        Image size for organized input, None for unorganized clouds.
    maps : dict
        Per-pixel images for figures and debugging (``normals``, ``edges``,
        ``clusters``, ``labels`` ...); empty for unorganized clouds.
    timings_ms : dict
        Milliseconds per stage.
    """

    support: Optional[Plane]
    objects: tuple
    shape: Optional[tuple] = None
    maps: dict = field(default_factory=dict)
    timings_ms: dict = field(default_factory=dict)
