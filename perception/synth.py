"""Kinect-like scene synthesizer with ground truth.

Analytic objects (boxes, cubes, parallelogram-base prisms, cylinders, spheres)
rest on a finite table and are ray-cast, vectorised over all pixels, from a
pinhole camera placed at ``distance_m`` from the scene centre, ``elevation_deg``
above the table and ``azimuth_deg`` around the table normal.  The depth image
then goes through the Kinect v1 noise model of DESIGN §3
(:class:`perception.sensor.SensorNoise`): lateral jitter (the ray-cast is
sampled at jittered pixel positions), axial noise sigma_z(z, theta) with theta
from the true surface normal, 1/8-px disparity quantisation with the
projector-camera baseline (disparity f b / z with the IR camera's f = 580 px, which
gives the 2.9 mm steps at 1 m of the real PCL scans), no depth in projector shadows (the projector sits
``baseline_m`` along +x of the camera), dropout at depth discontinuities and at
grazing incidence, random small holes, and the 0.5-4 m range limits.

Frames
------
*table* (world) frame: z up (the table normal), the table is the plane z = 0
and objects' ``position_m`` are (x, y) in it; the table rectangle is centred
under the scene centre.  *object* frame: origin at the centre of the
object's footprint on the table, z up, x rotated by ``yaw_deg`` about z.
*camera* frame: x right, y down, z forward; depth is the camera z.

Ground truth (``SynthScan.truth``) is a JSON-safe dict::

    {"camera": {"intrinsics", "distance_m", "elevation_deg", "azimuth_deg", "target_m",
                "position_m", "rotation_table_from_camera", "projector_offset_m"},
     "noise": {"model": "kinect" | "none" | "custom", "seed", "range_m", "params",
               "quantisation_focal_px"},
     "support": {"id", "face_id", "normal", "offset_m", "size_m", "center_m", "pixels",
                 "valid_pixels"},
     "objects": [{"id", "kind", "concept", "dimensions_m", "extent_m", "angle_deg",
                  "pose": {"position_m", "yaw_deg", "rotation", "translation_m", "camera_pose"},
                  "centroid_m", "pixels", "valid_pixels", "complete",
                  "faces": [{"id", "index", "name", "concept", "normal", "offset_m",
                             "outward_normal", "facing_camera", "centroid_m", "corners_m",
                             "side_lengths_m", "angles_deg", "pixels", "pixels_unoccluded",
                             "cut_by_border", "occluded", "complete", ...}]}]}

``dimensions_m`` are the size parameters (box w d h, cube s s s, prism a b h,
cylinder r h, sphere r), ``extent_m`` the object-frame bounding box.  Planar
faces have the plane ``normal . x + offset_m = 0`` with the normal towards the
camera (``outward_normal`` is the solid's outward normal; they differ for faces
turned away), corners in cyclic order, side ``i`` from corner ``i`` to ``i+1``
and interior angle ``i`` at corner ``i``; face concepts are square, rectangle,
rhombus, rhomboid, ``circle`` (cylinder caps, with ``radius_m``),
``cylinder_side`` (``axis``, ``base_center_m``, ``radius_m``, ``height_m``;
``normal`` null) and ``sphere`` (``center_m``, ``radius_m``; ``normal`` null).
``complete`` is false for a face that is not visible, cut by the image border
(it reaches a 2-px guard band rendered around the image) or occluded by another
object (it has fewer pixels than when that object is rendered alone).

Face ids are unique over the whole scan (the support has the last one); the
``object_ids`` and ``face_ids`` images hold them per pixel (-1 = nothing) and
come from the exact, noise-free ray-cast at the pixel centres, whatever the
noise model (mask them with ``np.isfinite(depth_m)`` for the measured pixels).

Examples
--------
>>> from perception.synth import SynthObject, render_scene
>>> scan = render_scene([SynthObject("box", (0.3, 0.2, 0.1))], distance_m=1.0, noise="none")
>>> scan.depth_m.shape, scan.truth["objects"][0]["concept"]
((480, 640), 'box')
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .camera import KINECT_V1, Intrinsics, cloud_from_depth
from .errors import ParameterError
from .sensor import KINECT_V1_NOISE, SensorNoise

__all__ = ["SynthObject", "SynthScan", "render_scene", "random_objects", "random_scene",
           "demo_scenes", "KINDS", "OBJECT_KINDS", "DEFAULT_SIZES_M", "DEFAULT_PRISM_ANGLE_DEG",
           "face_concept", "object_concept", "quantisation_focal_px", "KINECT_IR_FOCAL_PX"]

#: Object kinds that :class:`SynthObject` accepts.
OBJECT_KINDS = ("box", "cube", "prism", "cylinder", "sphere")
#: Kinds of ``wreath synth`` (the object kinds plus ``scene``).
KINDS = OBJECT_KINDS + ("scene",)
#: Default sizes per kind, metres: box (w, d, h), cube (s,), prism (a, b, h), cylinder (r, h), sphere (r,).
DEFAULT_SIZES_M = {"box": (0.3, 0.2, 0.1), "cube": (0.2,), "prism": (0.2, 0.2, 0.12),
                   "cylinder": (0.08, 0.2), "sphere": (0.1,)}
#: Number of size values per kind.
SIZE_COUNTS = {"box": 3, "cube": 1, "prism": 3, "cylinder": 2, "sphere": 1}
SIZE_NAMES = {"box": "W D H", "cube": "S", "prism": "A B H", "cylinder": "R H", "sphere": "R"}
#: Default base angle alpha of a prism, degrees.
DEFAULT_PRISM_ANGLE_DEG = 60.0
SIZE_RANGE_M = (0.01, 2.0)
ANGLE_RANGE_DEG = (15.0, 165.0)
_NOISE_NAMES = ("kinect", "none")
_MARGIN_PX = 2          # guard band rendered around the image to see faces cut by the border
_JITTER_CLIP_PX = 4.0   # lateral jitter is clipped to +-4 px
_REL_TOL = 1e-6
#: Focal length (px, at 640 x 480) of the Kinect v1 IR camera, in which the disparity is
#: measured and quantised.  The real PCL scans show levels of d(1/z) = 0.0029 /m, i.e.
#: 8 f b = 345 with b = 0.075 m, f = 575 px (DESIGN §3: f = 580), whatever fx the depth
#: image is registered with (525 there).
KINECT_IR_FOCAL_PX = 580.0


def quantisation_focal_px(intrinsics: Intrinsics) -> float:
    """Focal length used for disparity quantisation: 580 px scaled to the image width."""
    return KINECT_IR_FOCAL_PX * intrinsics.width / 640.0


# ============================================================================ public types
@dataclass(frozen=True)
class SynthObject:
    """One analytic object resting on the table.

    Parameters
    ----------
    kind : {"box", "cube", "prism", "cylinder", "sphere"}
    size_m : tuple of float, optional
        box ``(w, d, h)`` (w along the object x, d along y, h up); cube ``(s,)``;
        prism ``(a, b, h)``: the base parallelogram has side a along x and side b
        at ``angle_deg`` from it; cylinder ``(r, h)``; sphere ``(r,)``.
        Default :data:`DEFAULT_SIZES_M`.
    angle_deg : float, optional
        Prism base angle alpha in degrees (default 60); must be None for other kinds.
    position_m : (float, float)
        Centre of the footprint on the table, table frame, metres.
    yaw_deg : float
        Rotation about the table normal, degrees.
    """

    kind: str
    size_m: tuple | None = None
    angle_deg: float | None = None
    position_m: tuple = (0.0, 0.0)
    yaw_deg: float = 0.0

    def __post_init__(self):
        if self.kind not in OBJECT_KINDS:
            raise ParameterError(f"object kind must be one of {', '.join(OBJECT_KINDS)}, "
                                 f"got {self.kind!r}")
        size = DEFAULT_SIZES_M[self.kind] if self.size_m is None else self.size_m
        try:
            size = tuple(float(s) for s in np.atleast_1d(np.asarray(size, dtype=float)))
        except (TypeError, ValueError):
            raise ParameterError(f"{self.kind} size_m must be numbers, got {self.size_m!r}")
        want = SIZE_COUNTS[self.kind]
        if len(size) != want:
            raise ParameterError(f"{self.kind} size wants {want} value(s) "
                                 f"({SIZE_NAMES[self.kind]}, metres), got {len(size)}")
        lo, hi = SIZE_RANGE_M
        for name, s in zip(SIZE_NAMES[self.kind].split(), size):
            if not (math.isfinite(s) and lo <= s <= hi):
                raise ParameterError(f"{self.kind} size {name} must lie in [{lo}, {hi}] m, got {s}")
        object.__setattr__(self, "size_m", size)
        if self.kind == "prism":
            a = DEFAULT_PRISM_ANGLE_DEG if self.angle_deg is None else self.angle_deg
            try:
                a = float(a)
            except (TypeError, ValueError):
                raise ParameterError(f"prism angle_deg must be a number, got {self.angle_deg!r}")
            if not (math.isfinite(a) and ANGLE_RANGE_DEG[0] <= a <= ANGLE_RANGE_DEG[1]):
                raise ParameterError(f"prism angle_deg must lie in [{ANGLE_RANGE_DEG[0]}, "
                                     f"{ANGLE_RANGE_DEG[1]}] deg, got {a}")
            object.__setattr__(self, "angle_deg", a)
        elif self.angle_deg is not None:
            raise ParameterError(f"angle_deg applies to prisms only, got {self.angle_deg} "
                                 f"for a {self.kind}")
        try:
            pos = tuple(float(p) for p in self.position_m)
        except (TypeError, ValueError):
            pos = ()
        if len(pos) != 2 or not all(math.isfinite(p) for p in pos):
            raise ParameterError(f"position_m must be two finite numbers (x, y) on the table, "
                                 f"got {self.position_m!r}")
        object.__setattr__(self, "position_m", pos)
        if not math.isfinite(float(self.yaw_deg)):
            raise ParameterError(f"yaw_deg must be finite, got {self.yaw_deg}")
        object.__setattr__(self, "yaw_deg", float(self.yaw_deg))

    # ------------------------------------------------------------------ geometry helpers
    @property
    def height_m(self) -> float:
        """Height above the table, metres."""
        s = self.size_m
        return {"box": s[-1], "cube": s[0], "prism": s[-1], "cylinder": s[-1],
                "sphere": 2 * s[0]}[self.kind]

    def footprint(self, n_circle: int = 24) -> np.ndarray:
        """Convex footprint polygon on the table, table frame, (M, 2) metres, counter-clockwise."""
        if self.kind in ("cylinder", "sphere"):
            r = self.size_m[0] / math.cos(math.pi / n_circle)  # circumscribed polygon
            a = np.linspace(0, 2 * np.pi, n_circle, endpoint=False)
            poly = np.stack([r * np.cos(a), r * np.sin(a)], 1)
        else:
            e1, e2, _ = _edges(self)
            poly = np.array([-e1 - e2, e1 - e2, e1 + e2, -e1 + e2])[:, :2] / 2
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        return poly @ np.array([[c, s], [-s, c]]) + np.asarray(self.position_m)


@dataclass(frozen=True, eq=False)
class SynthScan:
    """A synthesized depth scan with per-pixel labels and ground truth.

    Attributes
    ----------
    depth_m : ndarray (H, W) float32
        Depth (camera z) in metres, NaN where missing.
    object_ids : ndarray (H, W) int32
        Object id per pixel (exact ray-cast): 0..n-1 objects, n the support
        (``truth["support"]["id"]``), -1 nothing.
    face_ids : ndarray (H, W) int32
        Face id per pixel, unique over the scan (see ``truth``), -1 nothing.
    intrinsics : Intrinsics
    truth : dict
        JSON-safe ground truth (see the module docstring).
    objects : tuple of SynthObject
        The rendered objects.
    """

    depth_m: np.ndarray
    object_ids: np.ndarray
    face_ids: np.ndarray
    intrinsics: Intrinsics
    truth: dict
    objects: tuple = field(default=())

    def cloud(self) -> np.ndarray:
        """The organized (H, W, 3) cloud of the depth image, camera frame, NaN where missing."""
        return cloud_from_depth(self.depth_m, self.intrinsics)

    def scan(self, name: str = "synth"):
        """This depth image as a :class:`perception.io.Scan` (what the pipeline consumes)."""
        from .io import scan_from_array
        return scan_from_array(self.depth_m, self.intrinsics, name=name)

    @property
    def support_id(self) -> int:
        """Object id of the support (table) in :attr:`object_ids`."""
        return int(self.truth["support"]["id"])


# ============================================================================ concepts
def face_concept(side_lengths_m: Sequence[float], angles_deg: Sequence[float],
                 tol: float = _REL_TOL) -> str:
    """Concept of a parallelogram face: square, rectangle, rhombus or rhomboid.

    Examples
    --------
    >>> face_concept([0.2, 0.2, 0.2, 0.2], [60, 120, 60, 120])
    'rhombus'
    """
    L = np.asarray(side_lengths_m, float)
    equal = (L.max() - L.min()) <= tol * L.max()
    right = np.max(np.abs(np.asarray(angles_deg, float) - 90.0)) <= 1e-4
    return ("square" if right else "rhombus") if equal else ("rectangle" if right else "rhomboid")


def object_concept(obj: SynthObject) -> str:
    """Object concept of DESIGN §2 (cube, box, prism, cylinder, sphere) of a synthetic object."""
    if obj.kind in ("cylinder", "sphere"):
        return obj.kind
    if obj.kind == "cube":
        return "cube"
    if obj.kind == "prism" and abs(obj.angle_deg - 90.0) > 1e-4:
        return "prism"
    d = np.array(obj.size_m, float)
    return "cube" if d.max() - d.min() <= _REL_TOL * d.max() else "box"


# ============================================================================ shapes
def _edges(obj: SynthObject):
    """Edge vectors e1, e2, e3 (object frame) of a box/cube/prism parallelepiped."""
    s = obj.size_m
    if obj.kind == "cube":
        a, b, h, alpha = s[0], s[0], s[0], 90.0
    elif obj.kind == "box":
        a, b, h, alpha = s[0], s[1], s[2], 90.0
    else:
        a, b, h, alpha = s[0], s[1], s[2], obj.angle_deg
    al = math.radians(alpha)
    e1 = np.array([a, 0.0, 0.0])
    e2 = np.array([b * math.cos(al), b * math.sin(al), 0.0])
    if abs(alpha - 90.0) < 1e-12:
        e2 = np.array([0.0, b, 0.0])
    return e1, e2, np.array([0.0, 0.0, h])


# Rays and points are kept as (3, N) arrays (rows x, y, z: contiguous components), origins
# as (3,) float64 or (3, N).  The 3x3 products are written out: OpenBLAS threads spin badly
# on a busy machine for these skinny products (0.5 ms to 200 ms for 300k rays).
def _apply(M: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``M @ a`` for a 3x3 matrix and a (3,) or (3, N) array, without BLAS."""
    if a.ndim == 1:
        return np.asarray(M, np.float64) @ a
    M = np.asarray(M, a.dtype)
    return np.stack([M[i, 0] * a[0] + M[i, 1] * a[1] + M[i, 2] * a[2] for i in range(3)])


def _dot(v: np.ndarray, a: np.ndarray):
    """``v . a`` for a 3-vector and a (3,) or (3, N) array."""
    if a.ndim == 1:
        return float(np.asarray(v, np.float64) @ a)
    v = np.asarray(v, a.dtype)
    return v[0] * a[0] + v[1] * a[1] + v[2] * a[2]


def _col(v) -> np.ndarray:
    return np.asarray(v, np.float64).reshape(3, 1)


class _Shape:
    """An analytic solid placed in the camera frame by ``R`` (camera from local) and ``T``."""

    n_faces = 1
    face_names: tuple = ("surface",)

    def __init__(self, R: np.ndarray, T: np.ndarray):
        self.R = np.asarray(R, np.float64)
        self.T = np.asarray(T, np.float64)

    def to_local(self, origins, dirs):
        o = np.asarray(origins)
        if o.ndim == 1:  # float32 scalars: a float64 scalar would promote every ray array
            o_l = (self.R.T @ (o.astype(np.float64) - self.T)).astype(dirs.dtype)
        else:
            o_l = _apply(self.R.T, o - _col(self.T).astype(o.dtype))
        return o_l, _apply(self.R.T, dirs)

    def cast(self, origins, dirs):
        """Entry distance t (inf on a miss) and local face of rays ``o + t d`` (camera frame, (3, N))."""
        o, d = self.to_local(origins, dirs)
        return self.cast_local(o, d)

    def normals(self, points_c, faces):
        """Outward unit normals (3, N), camera frame, at camera-frame points (3, N) on local faces."""
        p = _apply(self.R.T, points_c - _col(self.T).astype(points_c.dtype))
        return _apply(self.R, self.normals_local(p, faces))

    def bbox_local(self) -> np.ndarray:  # (8, 3) corners of a local bounding box
        raise NotImplementedError

    def bbox_camera(self) -> np.ndarray:
        return self.bbox_local() @ self.R.T + self.T


def _slab(o, d, n, lo, hi):
    no = _dot(n, o)
    nd = _dot(n, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / nd
        t1 = (lo - no) * inv
        t2 = (hi - no) * inv
    return np.minimum(t1, t2), np.maximum(t1, t2), nd


class _Parallelepiped(_Shape):
    """Box, cube or prism: the intersection of three slabs (6 planes)."""

    n_faces = 6
    face_names = ("-x", "+x", "-y", "+y", "bottom", "top")

    def __init__(self, R, T, e1, e2, e3):
        super().__init__(R, T)
        self.e = (e1, e2, e3)
        h = e3[2]
        n0 = np.cross(e2, e3)
        n0 /= np.linalg.norm(n0)          # perpendicular to e2 in the base: the e2 x e3 faces
        n1 = np.cross(e3, e1)
        n1 /= np.linalg.norm(n1)          # perpendicular to e1: the e1 x e3 faces
        self.slabs = [(n0, -abs(e1 @ n0) / 2, abs(e1 @ n0) / 2),
                      (n1, -abs(e2 @ n1) / 2, abs(e2 @ n1) / 2),
                      (np.array([0.0, 0.0, 1.0]), 0.0, h)]
        self.face_normals = np.array([s * n for n, _, _ in self.slabs for s in (-1.0, 1.0)])
        self.verts = np.array([s1 * e1 / 2 + s2 * e2 / 2 + s3 * e3
                               for s3 in (0, 1) for s2 in (-1, 1) for s1 in (-1, 1)])

    def cast_local(self, o, d):
        n = d.shape[1]
        t_in = np.full(n, -np.inf, d.dtype)
        t_out = np.full(n, np.inf, d.dtype)
        face = np.zeros(n, np.int8)
        for k, (nk, lo, hi) in enumerate(self.slabs):
            near, far, nd = _slab(o, d, nk, lo, hi)
            upd = near > t_in
            t_in = np.where(upd, near, t_in)
            face = np.where(upd, (2 * k + (nd < 0)).astype(np.int8), face)
            np.minimum(t_out, far, out=t_out)
        hit = (t_in <= t_out) & (t_in > 0)
        return np.where(hit, t_in, np.inf).astype(d.dtype, copy=False), face

    def normals_local(self, p, faces):
        return self.face_normals[faces].T.astype(p.dtype)

    def bbox_local(self):
        return self.verts

    def face_geometry(self, k: int):
        """Corners (4, 3, object frame, cyclic) of local face k."""
        e1, e2, e3 = self.e
        slab, side = divmod(k, 2)
        s = 0.5 if side else -0.5
        if slab == 0:    # faces at e1 = +-1/2, spanned by e2, e3
            c0 = s * e1 - e2 / 2
            u, v = e2, e3
        elif slab == 1:  # faces at e2 = +-1/2, spanned by e1, e3
            c0 = s * e2 - e1 / 2
            u, v = e1, e3
        else:            # bottom / top
            c0 = -e1 / 2 - e2 / 2 + (e3 if side else 0 * e3)
            u, v = e1, e2
        return np.array([c0, c0 + u, c0 + u + v, c0 + v])


class _Cylinder(_Shape):
    """Upright cylinder: an infinite cylinder intersected with the slab 0 <= z <= h."""

    n_faces = 3
    face_names = ("top", "bottom", "side")

    def __init__(self, R, T, r, h):
        super().__init__(R, T)
        self.r, self.h = float(r), float(h)

    def cast_local(self, o, d):
        ox, oy, oz = o[0], o[1], o[2]
        dx, dy, dz = d[0], d[1], d[2]
        a = dx * dx + dy * dy
        b = 2 * (ox * dx + oy * dy)
        c = ox * ox + oy * oy - self.r ** 2
        disc = b * b - 4 * a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            sq = np.sqrt(np.maximum(disc, 0))
            ts1 = (-b - sq) / (2 * a)
            ts2 = (-b + sq) / (2 * a)
            par = a <= 1e-12
            ts1 = np.where(par, np.where(c <= 0, -np.inf, np.inf), np.where(disc >= 0, ts1, np.inf))
            ts2 = np.where(par, np.where(c <= 0, np.inf, -np.inf), np.where(disc >= 0, ts2, -np.inf))
            tz1 = (0 - oz) / dz
            tz2 = (self.h - oz) / dz
        near, far = np.minimum(tz1, tz2), np.maximum(tz1, tz2)
        t_in = np.maximum(ts1, near)
        t_out = np.minimum(ts2, far)
        face = np.where(ts1 >= near, 2, np.where(dz < 0, 0, 1)).astype(np.int8)
        hit = (t_in <= t_out) & (t_in > 0)
        return np.where(hit, t_in, np.inf).astype(d.dtype, copy=False), face

    def normals_local(self, p, faces):
        n = np.zeros_like(p)
        side = faces == 2
        n[0, side] = p[0, side] / self.r
        n[1, side] = p[1, side] / self.r
        n[2, faces == 0] = 1.0
        n[2, faces == 1] = -1.0
        return n / np.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)

    def bbox_local(self):
        r, h = self.r, self.h
        return np.array([[x, y, z] for z in (0, h) for y in (-r, r) for x in (-r, r)])


class _Sphere(_Shape):
    """Sphere of radius r resting on the table: centre (0, 0, r) in the object frame."""

    n_faces = 1
    face_names = ("surface",)

    def __init__(self, R, T, r):
        super().__init__(R, T)
        self.r = float(r)

    def cast_local(self, o, d):
        ocx, ocy, ocz = o[0], o[1], o[2] - self.r
        dx, dy, dz = d[0], d[1], d[2]
        a = dx * dx + dy * dy + dz * dz
        b = 2 * (dx * ocx + dy * ocy + dz * ocz)
        c = ocx * ocx + ocy * ocy + ocz * ocz - self.r ** 2
        disc = b * b - 4 * a * c
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        hit = (disc >= 0) & (t > 0)
        return np.where(hit, t, np.inf).astype(d.dtype, copy=False), np.zeros(d.shape[1], np.int8)

    def normals_local(self, p, faces):
        n = p - np.array([[0.0], [0.0], [self.r]], p.dtype)
        return n / np.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)

    def bbox_local(self):
        r = self.r
        return np.array([[x, y, z] for z in (0, 2 * r) for y in (-r, r) for x in (-r, r)])


class _Table(_Shape):
    """The support: a finite rectangle |x| <= L/2, |y| <= W/2 in the plane z = 0 of its frame."""

    n_faces = 1
    face_names = ("top",)

    def __init__(self, R, T, size):
        super().__init__(R, T)
        self.size = (float(size[0]), float(size[1]))

    def cast_local(self, o, d):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-o[2] / d[2]).astype(d.dtype, copy=False)
        x = o[0] + t * d[0]
        y = o[1] + t * d[1]
        hit = (t > 0) & (np.abs(x) <= self.size[0] / 2) & (np.abs(y) <= self.size[1] / 2)
        return np.where(hit, t, np.inf).astype(d.dtype, copy=False), np.zeros(d.shape[1], np.int8)

    def normals_local(self, p, faces):
        n = np.zeros_like(p)
        n[2] = 1.0
        return n

    def bbox_local(self):
        L, W = self.size
        return np.array([[x, y, 0.0] for y in (-W / 2, W / 2) for x in (-L / 2, L / 2)] * 2)


# ============================================================================ camera
def _rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _camera_pose(target_w, distance_m, elevation_deg, azimuth_deg):
    """Camera centre (table frame) and rotation table-from-camera (columns x right, y down, z forward)."""
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    back = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    C = np.asarray(target_w, float) + distance_m * back
    fwd = -back
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    down = np.cross(fwd, right)
    return C, np.stack([right, down, fwd], axis=1)


def _object_centroid_w(obj: SynthObject) -> np.ndarray:
    return np.array([obj.position_m[0], obj.position_m[1], obj.height_m / 2])


def _make_shape(obj: SynthObject, R_cw: np.ndarray, C_w: np.ndarray) -> _Shape:
    R_wl = _rot_z(obj.yaw_deg)
    T_wl = np.array([obj.position_m[0], obj.position_m[1], 0.0])
    R = R_cw @ R_wl
    T = R_cw @ (T_wl - C_w)
    if obj.kind in ("box", "cube", "prism"):
        return _Parallelepiped(R, T, *_edges(obj))
    if obj.kind == "cylinder":
        return _Cylinder(R, T, obj.size_m[0], obj.size_m[1])
    return _Sphere(R, T, obj.size_m[0])


# ============================================================================ ray casting
def _grid_rays(K: Intrinsics, margin: int, du=None, dv=None):
    """Ray directions (3, N) with z = 1 of a (H + 2m) x (W + 2m) pixel grid, float32.

    ``du``, ``dv`` (N,) jitter the pixel positions, pixels.
    """
    h, w = K.height + 2 * margin, K.width + 2 * margin
    x = (np.arange(w, dtype=np.float32) - np.float32(margin + K.cx)) / np.float32(K.fx)
    y = (np.arange(h, dtype=np.float32) - np.float32(margin + K.cy)) / np.float32(K.fy)
    d = np.empty((3, h, w), np.float32)
    d[0] = x[None, :]
    d[1] = y[:, None]
    d[2] = 1.0
    d = d.reshape(3, -1)
    if du is not None:
        d[0] += du / np.float32(K.fx)
        d[1] += dv / np.float32(K.fy)
    return d, (h, w)


def _pixel_rect(shape: _Shape, K: Intrinsics, origin, pad: float):
    """Pixel rectangle (u0, u1, v0, v1) covering the shape seen from ``origin``; None = everywhere."""
    c = shape.bbox_camera() - np.asarray(origin, float)
    if np.any(c[:, 2] <= 1e-3):
        return None
    u = K.fx * c[:, 0] / c[:, 2] + K.cx
    v = K.fy * c[:, 1] / c[:, 2] + K.cy
    return u.min() - pad, u.max() + pad, v.min() - pad, v.max() + pad


def _cast_grid(shapes, face_base, K, margin, du=None, dv=None, keep=False):
    """Cast the rays of the pixel grid (optionally jittered by du, dv px) at every shape.

    Returns the rays (3, N), t (N,) and global face id (N,, -1 none) of the nearest hit,
    the per-shape (index, t, local face) hits before z-buffering when ``keep``, and the
    grid size.
    """
    dirs, (h, w) = _grid_rays(K, margin, du, dv)
    n = dirs.shape[1]
    t_best = None
    gface = None
    per_shape: list = [None] * len(shapes)
    pad = 1.5 + (_JITTER_CLIP_PX if du is not None else 0.0)
    origin = np.zeros(3)
    # the table (it covers most of the image) first: its hits fill the empty buffers
    order = sorted(range(len(shapes)), key=lambda i: not isinstance(shapes[i], _Table))
    for i in order:
        shape = shapes[i]
        rect = None if isinstance(shape, _Table) else _pixel_rect(shape, K, origin, pad)
        idx = None
        if rect is not None:
            u0 = max(int(math.floor(rect[0])) + margin, 0)
            u1 = min(int(math.ceil(rect[1])) + margin + 1, w)
            v0 = max(int(math.floor(rect[2])) + margin, 0)
            v1 = min(int(math.ceil(rect[3])) + margin + 1, h)
            if u0 >= u1 or v0 >= v1:
                per_shape[i] = (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.int8))
                continue
            idx = (np.arange(v0, v1)[:, None] * w + np.arange(u0, u1)[None, :]).ravel()
        if t_best is None:
            t_best = np.full(n, np.inf, np.float32)
            gface = np.full(n, -1, np.int32)
        d = dirs if idx is None else dirs[:, idx]
        t, f = shape.cast(origin, d)
        if idx is None:
            better = t < t_best
            np.copyto(t_best, t, where=better)
            np.copyto(gface, f.astype(np.int32) + np.int32(face_base[i]), where=better)
            per_shape[i] = (None, t, f)
            continue
        per_shape[i] = (idx, t, f)
        better = t < t_best[idx]
        sel = idx[better]
        t_best[sel] = t[better]
        gface[sel] = f[better].astype(np.int32) + np.int32(face_base[i])
    if t_best is None:
        t_best = np.full(n, np.inf, np.float32)
        gface = np.full(n, -1, np.int32)
    if not keep:
        per_shape = []
    return dirs, t_best, gface, per_shape, (h, w)


def _face_normal_table(shapes) -> np.ndarray:
    """Outward camera-frame normals (3, F + 1) of every planar face by global face id
    (NaN for curved faces; the extra last column answers id -1)."""
    rows = []
    for shape in shapes:
        if isinstance(shape, _Parallelepiped):
            rows.append(shape.face_normals @ shape.R.T)
        elif isinstance(shape, _Table):
            rows.append(shape.R[:, 2][None])
        elif isinstance(shape, _Cylinder):
            rows.append(np.array([shape.R[:, 2], -shape.R[:, 2], [np.nan] * 3]))
        else:
            rows.append(np.full((1, 3), np.nan))
    rows.append(np.array([[0.0, 0.0, -1.0]]))
    return np.ascontiguousarray(np.concatenate(rows).T.astype(np.float32))


def _cos_incidence(shapes, face_base, ftab, dirs, t, gface) -> np.ndarray:
    """cos of the angle between the true surface normal and the viewing ray (1 where no hit)."""
    dn = np.sqrt(dirs[0] * dirs[0] + dirs[1] * dirs[1] + dirs[2] * dirs[2])
    c = np.abs(ftab[0][gface] * dirs[0] + ftab[1][gface] * dirs[1] + ftab[2][gface] * dirs[2])
    for i, shape in enumerate(shapes):
        if isinstance(shape, (_Cylinder, _Sphere)):
            m = np.flatnonzero((gface >= face_base[i]) & (gface < face_base[i + 1]))
            if m.size:
                dm = dirs[:, m]
                nrm = shape.normals(dm * t[m], (gface[m] - face_base[i]).astype(np.int64))
                c[m] = np.abs(nrm[0] * dm[0] + nrm[1] * dm[1] + nrm[2] * dm[2])
    c /= dn
    c[gface < 0] = 1.0
    return np.clip(c, 0.0, 1.0)


def _in_shadow(shapes, K, points, baseline_m):
    """True where the segment projector -> point (points (3, N)) is blocked by an object."""
    B = np.array([baseline_m, 0.0, 0.0])
    shadow = np.zeros(points.shape[1], bool)
    rel = points - _col(B).astype(points.dtype)
    with np.errstate(divide="ignore", invalid="ignore"):
        up = K.fx * rel[0] / rel[2] + K.cx
        vp = K.fy * rel[1] / rel[2] + K.cy
    for shape in shapes:
        if isinstance(shape, _Table):
            continue
        rect = _pixel_rect(shape, K, B, 1.0)
        if rect is None:
            idx = np.arange(points.shape[1])
        else:
            idx = np.flatnonzero((up >= rect[0]) & (up <= rect[1]) & (vp >= rect[2]) & (vp <= rect[3]))
        if idx.size == 0:
            continue
        t, _ = shape.cast(B, rel[:, idx])
        shadow[idx[t < 1.0 - 1e-3]] = True
    return shadow


# ============================================================================ validation
def _check_number(name, value, lo=None, hi=None, lo_open=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    bad = not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo)) \
        or (hi is not None and v > hi)
    if bad:
        rng = f"{'(' if lo_open else '['}{lo}, {hi}]"
        raise ParameterError(f"{name} must lie in {rng}, got {value}")
    return v


def _pair(name, value) -> tuple:
    try:
        vals = tuple(value)
    except TypeError:
        vals = ()
    if len(vals) != 2:
        raise ParameterError(f"{name} must be two numbers, got {value!r}")
    return vals


def _range(name, value) -> tuple:
    """A number or a (lo, hi) pair as a pair."""
    if np.ndim(value) == 0:
        return value, value
    return _pair(name, value)


def _resolve_noise(noise):
    if isinstance(noise, SensorNoise):
        return noise, "custom"
    if noise == "kinect":
        return KINECT_V1_NOISE, "kinect"
    if noise == "none" or noise is None:
        return None, "none"
    raise ParameterError(f"noise must be 'kinect', 'none' or a SensorNoise, got {noise!r}")


def _polygons_overlap(p, q) -> bool:
    """Separating-axis test of two convex polygons (M, 2)."""
    for poly in (p, q):
        e = np.roll(poly, -1, axis=0) - poly
        axes = np.stack([-e[:, 1], e[:, 0]], 1)
        pa, qa = p @ axes.T, q @ axes.T
        if np.any((pa.max(0) < qa.min(0) - 1e-9) | (qa.max(0) < pa.min(0) - 1e-9)):
            return False
    return True


# ============================================================================ render
def render_scene(objects: Sequence[SynthObject], distance_m: float = 1.0, elevation_deg: float = 35.0,
                 azimuth_deg: float = 30.0, intrinsics: Intrinsics = KINECT_V1,
                 noise: str | SensorNoise = "kinect", seed: int = 0, *,
                 table_size_m: tuple = (2.0, 2.0), range_m: tuple = (0.5, 4.0)) -> SynthScan:
    """Ray-cast objects on a table into a Kinect-like depth image with ground truth.

    Parameters
    ----------
    objects : sequence of SynthObject
        Objects on the table; their footprints must not overlap. May be empty (table only).
    distance_m : float
        Distance from the camera centre to the scene centre (the mean of the objects'
        centroids; the table centre when there are none), metres.
    elevation_deg : float
        Angle of the camera above the table plane, (0, 90] degrees (90 = looking straight down).
    azimuth_deg : float
        Camera direction around the table normal, degrees (0 = camera on the table's +x side).
    intrinsics : Intrinsics
        Pinhole intrinsics and image size (default Kinect v1, 640 x 480).
    noise : {"kinect", "none"} or SensorNoise
        ``"kinect"`` applies the Kinect v1 model of DESIGN §3; ``"none"`` renders exact depth
        (still limited to ``range_m``); a SensorNoise applies the model with its parameters
        (``disparity_step_px = 0`` disables quantisation).
    seed : int
        Seed of the noise; same seed, same scan.
    table_size_m : (float, float)
        Size of the table rectangle (table x, y), centred under the scene centre, metres.
    range_m : (float, float)
        Depths outside this range are missing, metres.

    Returns
    -------
    SynthScan

    Raises
    ------
    ParameterError
        On a bad parameter, overlapping objects, a camera inside an object, or an object
        that would not be in view at all.
    """
    if isinstance(objects, SynthObject):
        objects = (objects,)
    try:
        objects = tuple(objects)
    except TypeError:
        raise ParameterError(f"objects must be a sequence of SynthObject, got "
                             f"{type(objects).__name__}") from None
    for i, o in enumerate(objects):
        if not isinstance(o, SynthObject):
            raise ParameterError(f"objects[{i}] must be a SynthObject, got {type(o).__name__}")
    distance_m = _check_number("distance_m", distance_m, 0.05, 20.0, lo_open=True)
    elevation_deg = _check_number("elevation_deg", elevation_deg, 0.0, 90.0, lo_open=True)
    azimuth_deg = _check_number("azimuth_deg", azimuth_deg)
    if not isinstance(intrinsics, Intrinsics):
        raise ParameterError(f"intrinsics must be an Intrinsics, got {type(intrinsics).__name__}")
    model, noise_name = _resolve_noise(noise)
    try:
        seed = int(seed)
    except (TypeError, ValueError):
        raise ParameterError(f"seed must be an integer, got {seed!r}")
    if seed < 0:
        raise ParameterError(f"seed must be a non-negative integer, got {seed}")
    tsize = tuple(_check_number("table_size_m", s, 0.0, 100.0, lo_open=True)
                  for s in _pair("table_size_m", table_size_m))
    r_lo, r_hi = (_check_number("range_m", r, 0.0) for r in _pair("range_m", range_m))
    if not (0 <= r_lo < r_hi):
        raise ParameterError(f"range_m must be (near, far) with 0 <= near < far, got {range_m}")
    for i in range(len(objects)):
        for j in range(i):
            if _polygons_overlap(objects[i].footprint(), objects[j].footprint()):
                raise ParameterError(f"objects {j} ({objects[j].kind}) and {i} ({objects[i].kind}) "
                                     f"overlap on the table; move them apart")
    rng = np.random.default_rng(seed)
    K = intrinsics

    # ---------------------------------------------------------------- geometry
    target = (np.mean([_object_centroid_w(o) for o in objects], axis=0) if objects
              else np.zeros(3))
    C_w, R_wc = _camera_pose(target, distance_m, elevation_deg, azimuth_deg)
    R_cw = R_wc.T
    shapes: list[_Shape] = [_make_shape(o, R_cw, C_w) for o in objects]
    for i, (o, s) in enumerate(zip(objects, shapes)):
        lo, hi = s.bbox_local().min(0), s.bbox_local().max(0)
        cam_local = (-s.T) @ s.R
        if np.all(cam_local >= lo - 1e-3) and np.all(cam_local <= hi + 1e-3):
            raise ParameterError(f"distance_m={distance_m} puts the camera inside object {i} "
                                 f"({o.kind}); increase the distance")
    table_T_w = np.array([target[0], target[1], 0.0])
    table = _Table(R_cw, R_cw @ (table_T_w - C_w), tsize)
    shapes.append(table)
    n_obj = len(objects)

    # ---------------------------------------------------------------- exact cast (with guard band)
    face_base = np.cumsum([0] + [s.n_faces for s in shapes])
    n_faces_total = int(face_base[-1])
    face_obj = np.concatenate([np.full(s.n_faces, i, np.int32) for i, s in enumerate(shapes)]
                              + [np.array([-1], np.int32)])   # global face id -> object id
    m = _MARGIN_PX
    dirs, t, gface, per_shape, (hp, wp) = _cast_grid(shapes, face_base, K, m, keep=True)
    core = np.zeros((hp, wp), bool)
    core[m:m + K.height, m:m + K.width] = True
    core = core.ravel()
    vis_counts = np.bincount(gface[core & (gface >= 0)], minlength=n_faces_total)
    alone_core = np.zeros(n_faces_total, np.int64)
    alone_band = np.zeros(n_faces_total, np.int64)
    for i, (idx, ti, fi) in enumerate(per_shape[:n_obj]):
        hit = np.isfinite(ti)
        g = face_base[i] + fi[hit].astype(np.int64)
        inside = core[hit] if idx is None else core[idx[hit]]
        alone_core += np.bincount(g[inside], minlength=n_faces_total)
        alone_band += np.bincount(g[~inside], minlength=n_faces_total)
    for i, o in enumerate(objects):
        sl = slice(face_base[i], face_base[i + 1])
        if alone_core[sl].sum() == 0:
            raise ParameterError(f"object {i} ({o.kind}) is not in view at distance_m={distance_m}, "
                                 f"elevation_deg={elevation_deg}, azimuth_deg={azimuth_deg}; "
                                 f"move it closer to the other objects or the camera further away")

    H, W = K.height, K.width
    t_core = t.reshape(hp, wp)[m:m + H, m:m + W]
    gface_img = np.ascontiguousarray(gface.reshape(hp, wp)[m:m + H, m:m + W])
    obj_img = face_obj[gface_img]
    z_exact = np.where(np.isfinite(t_core), t_core, np.float32(np.nan)).astype(np.float32)

    # ---------------------------------------------------------------- noise
    if model is None:
        depth = z_exact.copy()
    else:
        dirs_core = dirs.reshape(3, hp, wp)[:, m:m + H, m:m + W].reshape(3, -1)
        depth = _apply_noise(shapes, face_base, K, model, rng, dirs_core, t_core.ravel(),
                             gface_img.ravel(), z_exact)
    depth[(depth < r_lo) | (depth > r_hi)] = np.nan

    # ---------------------------------------------------------------- truth
    truth = _truth(objects, shapes, K, C_w, R_wc, target, distance_m, elevation_deg, azimuth_deg,
                   face_base, vis_counts, alone_core, alone_band, obj_img, depth, tsize,
                   noise_name, model, seed, (r_lo, r_hi))
    return SynthScan(depth_m=depth, object_ids=obj_img, face_ids=gface_img,
                     intrinsics=K, truth=truth, objects=objects)


def _apply_noise(shapes, face_base, K, model: SensorNoise, rng, dirs, t, gface, z_exact):
    """Kinect v1 noise: lateral jitter, axial noise, quantisation, shadows, dropout, holes.

    ``dirs`` (3, H W), ``t`` and ``gface`` (H W,) come from the exact cast; returns the
    noisy depth (H, W) float32.
    """
    H, W = K.height, K.width
    n = H * W
    ftab = _face_normal_table(shapes)
    # lateral: sample the ray-cast at pixel positions jittered by sigma_L(theta)
    theta = np.minimum(np.arccos(_cos_incidence(shapes, face_base, ftab, dirs, t, gface)),
                       np.float32(np.deg2rad(85.0)))    # sensor.SensorNoise.sigma_lateral_px
    sig_l = np.float32(model.lateral_px) + np.float32(model.lateral_angle_px) * theta \
        / (np.float32(np.pi / 2) - theta)
    jit = rng.standard_normal((2, n), dtype=np.float32)
    jit *= sig_l
    np.clip(jit, -_JITTER_CLIP_PX, _JITTER_CLIP_PX, out=jit)
    du, dv = jit
    jdirs, tj, gj, _, _ = _cast_grid(shapes, face_base, K, 0, du, dv)
    sel = np.flatnonzero(gj >= 0)
    jd, tjs = jdirs[:, sel], tj[sel]
    theta_j = np.arccos(_cos_incidence(shapes, face_base, ftab, jd, tjs, gj[sel]))
    # axial noise sigma_z(z, theta), then disparity f b / z quantised in steps of 1/8 px
    z = rng.standard_normal(sel.size, dtype=np.float32)
    z *= model.sigma_z(tjs, theta_j).astype(np.float32)
    z += tjs
    if model.disparity_step_px > 0:   # float32 resolves ~1e-5 px of a ~40 px disparity
        fb = np.float32(quantisation_focal_px(K) * model.baseline_m)
        step = np.float32(model.disparity_step_px)
        with np.errstate(divide="ignore", invalid="ignore"):
            disp = np.round(fb / z / step) * step
            z = np.where(disp > 0, fb / disp, np.float32(np.nan))
    keep = np.ones(sel.size, bool)
    # projector shadows: the projector sits baseline_m along +x of the camera
    if model.baseline_m > 0:
        keep &= ~_in_shadow(shapes, K, jd * tjs, model.baseline_m)
    # grazing incidence: the projected pattern is lost beyond ~75-85 deg
    keep &= rng.random(sel.size, dtype=np.float32) >= np.clip((np.degrees(theta_j) - 75.0) / 10.0, 0, 1)
    out = np.full(n, np.nan, np.float32)
    out[sel[keep]] = z[keep]
    out = out.reshape(H, W)
    # depth discontinuities of the exact depth: background side dropped w.p. 0.6, foreground 0.3
    zc = np.where(np.isfinite(z_exact), z_exact, np.float32(1e3))
    bg = np.zeros((H, W), bool)
    fg = np.zeros((H, W), bool)
    for axis in (0, 1):
        a = zc[:, 1:] if axis else zc[1:]
        b = zc[:, :-1] if axis else zc[:-1]
        d = a - b
        jump = np.abs(d) > np.float32(0.025) * np.minimum(a, b)
        lo_s = (slice(None), slice(None, -1)) if axis else (slice(None, -1), slice(None))
        hi_s = (slice(None), slice(1, None)) if axis else (slice(1, None), slice(None))
        bg[lo_s] |= jump & (d < 0)
        fg[lo_s] |= jump & (d > 0)
        bg[hi_s] |= jump & (d > 0)
        fg[hi_s] |= jump & (d < 0)
    u = rng.random((H, W), dtype=np.float32)
    drop = (bg & (u < 0.6)) | (fg & ~bg & (u < 0.3))
    # random small holes (discs of radius 1-3 px) and isolated dropouts (0.1 %)
    n_holes = int(rng.poisson(8))
    cy, cx = rng.integers(0, H, n_holes), rng.integers(0, W, n_holes)
    rad = rng.uniform(1.0, 3.0, n_holes)
    yy, xx = np.mgrid[-3:4, -3:4]
    for y0, x0, r in zip(cy, cx, rad):
        m = (yy ** 2 + xx ** 2) <= r * r
        ys, xs = yy[m] + y0, xx[m] + x0
        ok = (ys >= 0) & (ys < H) & (xs >= 0) & (xs < W)
        drop[ys[ok], xs[ok]] = True
    drop |= rng.random((H, W), dtype=np.float32) < 0.001
    out[drop] = np.nan
    return out


def _truth(objects, shapes, K, C_w, R_wc, target, distance_m, elevation_deg, azimuth_deg,
           face_base, vis_counts, alone_core, alone_band, obj_img, depth, tsize, noise_name,
           model, seed, range_m) -> dict:
    n_obj = len(objects)
    valid = np.isfinite(depth)
    obj_pix = np.bincount(obj_img[obj_img >= 0], minlength=n_obj + 1)
    obj_valid = np.bincount(obj_img[(obj_img >= 0) & valid], minlength=n_obj + 1)

    def vec(x):  # JSON-safe list, rounded to 1e-12 (pm / 1e-12 deg): 0.3, not 0.30000000000000004
        return [round(float(v), 12) + 0.0 for v in np.asarray(x, float).ravel()]

    up_c = R_wc.T @ np.array([0.0, 0.0, 1.0])
    support = {"id": n_obj, "face_id": int(face_base[n_obj]), "normal": vec(up_c),
               "offset_m": float(C_w[2]), "size_m": vec(tsize),
               "pixels": int(obj_pix[n_obj]), "valid_pixels": int(obj_valid[n_obj]),
               "center_m": vec(R_wc.T @ (np.array([target[0], target[1], 0.0]) - C_w))}
    out_objects = []
    for i, (o, s) in enumerate(zip(objects, shapes)):
        faces = []
        for k in range(s.n_faces):
            g = int(face_base[i] + k)
            f = {"id": g, "index": k, "name": s.face_names[k], "pixels": int(vis_counts[g]),
                 "pixels_unoccluded": int(alone_core[g]),
                 "cut_by_border": bool(alone_band[g] > 0),
                 "occluded": bool(vis_counts[g] < alone_core[g])}
            f["complete"] = bool(vis_counts[g] > 0 and not f["cut_by_border"] and not f["occluded"])
            if isinstance(s, _Parallelepiped):
                f.update(_planar_face(s.face_geometry(k), s.face_normals[k], s, vec))
                L = f["side_lengths_m"]
                f["concept"] = face_concept(L, f["angles_deg"])
            elif isinstance(s, _Cylinder):
                if k < 2:
                    zc = s.h if k == 0 else 0.0
                    a = np.linspace(0, 2 * np.pi, 4, endpoint=False)
                    ring = np.stack([s.r * np.cos(a), s.r * np.sin(a), np.full(4, zc)], 1)
                    f.update(_planar_face(ring, np.array([0.0, 0.0, 1.0 if k == 0 else -1.0]), s, vec))
                    f.update({"concept": "circle", "side_lengths_m": [], "angles_deg": [],
                              "corners_m": [], "radius_m": s.r})
                else:
                    f.update({"concept": "cylinder_side", "normal": None, "offset_m": None,
                              "outward_normal": None, "facing_camera": None,
                              "side_lengths_m": [], "angles_deg": [], "corners_m": [],
                              "radius_m": s.r, "height_m": s.h, "axis": vec(s.R[:, 2]),
                              "base_center_m": vec(s.T),
                              "centroid_m": vec(s.T + s.R[:, 2] * s.h / 2)})
            else:
                c = s.T + s.R[:, 2] * s.r
                f.update({"concept": "sphere", "normal": None, "offset_m": None,
                          "outward_normal": None, "facing_camera": None, "side_lengths_m": [],
                          "angles_deg": [], "corners_m": [], "radius_m": s.r,
                          "center_m": vec(c), "centroid_m": vec(c)})
            faces.append(f)
        if isinstance(s, _Parallelepiped):
            e1, e2, e3 = s.e
            ext = np.abs(s.verts).max(0) * 2
            ext[2] = e3[2]
            centroid_l = e3 / 2
        elif isinstance(s, _Cylinder):
            ext = np.array([2 * s.r, 2 * s.r, s.h])
            centroid_l = np.array([0.0, 0.0, s.h / 2])
        else:
            ext = np.array([2 * s.r] * 3)
            centroid_l = np.array([0.0, 0.0, s.r])
        dims = list(o.size_m) * (3 if o.kind == "cube" else 1)
        out_objects.append({
            "id": i, "kind": o.kind, "concept": object_concept(o), "dimensions_m": vec(dims),
            "extent_m": vec(ext), "angle_deg": o.angle_deg if o.kind == "prism" else None,
            "pose": {"position_m": vec(o.position_m), "yaw_deg": o.yaw_deg,
                     "rotation": [vec(r) for r in s.R], "translation_m": vec(s.T),
                     "camera_pose": {"position_m": vec(C_w),
                                     "rotation_table_from_camera": [vec(r) for r in R_wc]},
                     "frame": "rotation/translation_m map object-frame points to the camera frame "
                              "(object origin = footprint centre on the table, z up); camera_pose "
                              "is the camera centre and axes in the table frame"},
            "centroid_m": vec(s.R @ centroid_l + s.T),
            "pixels": int(obj_pix[i]), "valid_pixels": int(obj_valid[i]),
            "complete": bool(all(not f["cut_by_border"] and not f["occluded"] for f in faces)),
            "faces": faces})
    noise_doc = {"model": noise_name, "seed": seed, "range_m": vec(range_m)}
    if model is not None:
        noise_doc["params"] = model.to_dict()
        noise_doc["quantisation_focal_px"] = quantisation_focal_px(K)
    return {
        "camera": {"intrinsics": K.to_dict(), "distance_m": distance_m,
                   "elevation_deg": elevation_deg, "azimuth_deg": azimuth_deg,
                   "target_m": vec(target), "position_m": vec(C_w),
                   "rotation_table_from_camera": [vec(r) for r in R_wc],
                   "projector_offset_m": vec([(model or KINECT_V1_NOISE).baseline_m, 0, 0]),
                   "frame": "table frame: the table is the plane z = 0, z up, object position_m "
                            "in it, the table rectangle centred under target_m; camera x right, "
                            "y down, z forward"},
        "noise": noise_doc, "support": support, "objects": out_objects}


def _planar_face(corners_l, n_out_l, s: _Shape, vec) -> dict:
    """Plane, corners, side lengths and angles of a planar face from its local corners."""
    P = corners_l @ s.R.T + s.T
    c = P.mean(0)
    n_out = s.R @ n_out_l
    off = -float(n_out @ c)
    facing = off > 0
    n_cam = n_out if facing else -n_out
    sides = np.roll(P, -1, 0) - P
    L = np.linalg.norm(sides, axis=1)
    a, b = -np.roll(sides, 1, 0), sides
    cosang = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    return {"normal": vec(n_cam), "offset_m": abs(off), "outward_normal": vec(n_out),
            "facing_camera": bool(facing), "centroid_m": vec(c), "corners_m": [vec(p) for p in P],
            "side_lengths_m": vec(L), "angles_deg": vec(ang)}


# ============================================================================ random scenes
_KIND_RANGES = {"box": (0.08, 0.35), "cube": (0.08, 0.3), "prism_side": (0.08, 0.3),
                "prism_h": (0.05, 0.25), "cyl_r": (0.03, 0.12), "cyl_h": (0.06, 0.3),
                "sphere_r": (0.04, 0.15)}


def _random_object(rng, kind, position=(0.0, 0.0), rhombus=None) -> SynthObject:
    yaw = float(rng.uniform(0, 360))
    if kind == "box":
        while True:  # keep a box clearly not a cube: some pair differs by >= 25 %
            s = rng.uniform(*_KIND_RANGES["box"], 3)
            if s.max() / s.min() >= 1.25:
                break
        size = tuple(float(v) for v in s)
        return SynthObject("box", size, None, position, yaw)
    if kind == "cube":
        return SynthObject("cube", (float(rng.uniform(*_KIND_RANGES["cube"])),), None, position, yaw)
    if kind == "prism":
        a = float(rng.uniform(*_KIND_RANGES["prism_side"]))
        rh = bool(rng.random() < 0.5) if rhombus is None else rhombus
        if rh:
            b = a
        else:
            while True:
                b = float(rng.uniform(*_KIND_RANGES["prism_side"]))
                if max(a, b) / min(a, b) >= 1.25:
                    break
        return SynthObject("prism", (a, b, float(rng.uniform(*_KIND_RANGES["prism_h"]))),
                           float(rng.uniform(40.0, 70.0)), position, yaw)
    if kind == "cylinder":
        return SynthObject("cylinder", (float(rng.uniform(*_KIND_RANGES["cyl_r"])),
                                        float(rng.uniform(*_KIND_RANGES["cyl_h"]))), None, position, yaw)
    return SynthObject("sphere", (float(rng.uniform(*_KIND_RANGES["sphere_r"])),), None, position, yaw)


def _as_rng(seed):
    if isinstance(seed, np.random.Generator):
        return seed
    try:
        seed = int(seed)
    except (TypeError, ValueError):
        raise ParameterError(f"seed must be an integer or a numpy Generator, got {seed!r}")
    if seed < 0:
        raise ParameterError(f"seed must be a non-negative integer or a numpy Generator, "
                             f"got {seed}")
    return np.random.default_rng(seed)


def _check_kinds(kinds):
    if kinds is None:
        return OBJECT_KINDS
    kinds = (kinds,) if isinstance(kinds, str) else tuple(kinds)
    bad = [k for k in kinds if k not in OBJECT_KINDS]
    if bad or not kinds:
        raise ParameterError(f"kinds must be among {', '.join(OBJECT_KINDS)}, got {list(kinds)}")
    return kinds


def random_objects(rng, kinds=None, n_objects: int = 1, spread_m: float = 0.3,
                   rhombus: bool | None = None) -> list[SynthObject]:
    """Random objects with non-overlapping footprints on the table.

    Parameters
    ----------
    rng : int or numpy.random.Generator
    kinds : sequence of str, optional
        Kinds to draw from (uniformly); default all of :data:`OBJECT_KINDS`.
    n_objects : int
        Number of objects, 1-8.  A single object sits at the table centre.
    spread_m : float
        Radius of the disc on the table in which centres are placed, metres.
    rhombus : bool, optional
        For prisms: force a rhombus (True) or a rhomboid (False) base; default random.
    """
    rng = _as_rng(rng)
    kinds = _check_kinds(kinds)
    n = int(_check_number("n_objects", n_objects, 1, 8))
    out: list[SynthObject] = []
    for _ in range(n):
        kind = kinds[int(rng.integers(len(kinds)))]
        for _attempt in range(200):
            if n == 1:
                pos = (0.0, 0.0)
            else:
                r, a = spread_m * math.sqrt(rng.random()), rng.uniform(0, 2 * math.pi)
                pos = (r * math.cos(a), r * math.sin(a))
            cand = _random_object(rng, kind, pos, rhombus)
            if all(not _polygons_overlap(cand.footprint(), o.footprint()) for o in out):
                out.append(cand)
                break
        else:
            raise ParameterError(f"could not place {n} objects without overlap within "
                                 f"spread_m={spread_m}; use fewer objects")
    return out


def random_scene(seed=0, kinds=None, n_objects: int = 1, distance_m=(0.7, 1.5),
                 noise: str | SensorNoise = "kinect", *, elevation_deg=(20.0, 60.0),
                 azimuth_deg: float | None = None, intrinsics: Intrinsics = KINECT_V1,
                 rhombus: bool | None = None, max_tries: int = 50) -> SynthScan:
    """A random scene: random objects, sizes, yaws, camera distance, elevation and azimuth.

    Every object is in view, not cut by the image border, and shows at least 200 pixels
    (objects of a multi-object scene may partly occlude each other).  When
    ``distance_m`` is a range and there are several objects, the distance is at
    least 0.9 + 0.1 n_objects m so that the scene fits in the image.

    Parameters
    ----------
    seed : int or numpy.random.Generator
        Seeds both the scene and its noise.
    kinds : sequence of str, optional
        Object kinds to draw from; default all.
    n_objects : int
        Number of objects (1-8).
    distance_m : float or (float, float)
        Camera distance, or the range it is drawn from uniformly, metres.
    noise : {"kinect", "none"} or SensorNoise
    elevation_deg : float or (float, float)
        Camera elevation or its range, degrees (default 20-60).
    azimuth_deg : float, optional
        Camera azimuth, degrees; default uniform in [0, 360).
    intrinsics : Intrinsics
    rhombus : bool, optional
        For prisms, force a rhombus/rhomboid base.

    Examples
    --------
    >>> scan = random_scene(3, kinds=["cube"], noise="none")
    >>> scan.truth["objects"][0]["concept"]
    'cube'
    """
    rng = _as_rng(seed)
    dlo, dhi = _range("distance_m", distance_m)
    elo, ehi = _range("elevation_deg", elevation_deg)
    dlo = _check_number("distance_m", dlo, 0.3, 10.0)
    dhi = _check_number("distance_m", dhi, dlo, 10.0)
    elo = _check_number("elevation_deg", elo, 0.0, 90.0, lo_open=True)
    ehi = _check_number("elevation_deg", ehi, elo, 90.0)
    if azimuth_deg is not None:
        azimuth_deg = _check_number("azimuth_deg", azimuth_deg)
    try:
        max_tries = max(1, int(max_tries))
    except (TypeError, ValueError):
        raise ParameterError(f"max_tries must be an integer, got {max_tries!r}") from None
    for _ in range(max_tries):
        objs = random_objects(rng, kinds, n_objects, spread_m=0.1 + 0.08 * n_objects, rhombus=rhombus)
        d = float(rng.uniform(dlo, dhi))
        el = float(rng.uniform(elo, ehi))
        az = float(rng.uniform(0, 360)) if azimuth_deg is None else float(azimuth_deg)
        if n_objects > 1 and dlo != dhi:
            d = max(d, 0.9 + 0.1 * n_objects)
        try:
            scan = render_scene(objs, d, el, az, intrinsics, noise, int(rng.integers(2 ** 31)))
        except ParameterError:
            continue
        if all(not any(f["cut_by_border"] for f in o["faces"]) and o["pixels"] >= 200
               for o in scan.truth["objects"]):
            return scan
    raise ParameterError(f"could not make a random scene with every object in view in {max_tries} "
                         f"tries (n_objects={n_objects}, distance_m={distance_m})")


def _showcase(scan: SynthScan) -> bool:
    """A demo scene shows each object well: planar solids 2+ faces of 800+ px with the top,
    a cylinder its cap and side, a sphere 2000+ px, and every object 1500+ px."""
    for o in scan.truth["objects"]:
        if o["pixels"] < 1500:
            return False
        px = {f["name"]: f["pixels"] for f in o["faces"]}
        if o["kind"] in ("box", "cube", "prism"):
            if px["top"] < 800 or sum(v >= 800 for v in px.values()) < 2:
                return False
        elif o["kind"] == "cylinder" and (px["top"] < 500 or px["side"] < 1500):
            return False
        elif o["kind"] == "sphere" and o["pixels"] < 2000:
            return False
    return True


def demo_scenes(seed: int = 0, noise: str | SensorNoise = "kinect") -> list[tuple[str, SynthScan]]:
    """One random scene per kind for ``wreath demo``: box, cube, prism (a rhombus base),
    cylinder, sphere, and a scene of 3 objects.

    Cameras at 0.8-1.2 m (1.2-1.5 m for the scene) and 30-50 deg elevation; draws are
    repeated until every object shows its faces well (see ``_showcase``).

    Returns
    -------
    list of (kind, SynthScan)
    """
    rng = _as_rng(seed)
    out = []
    for kind in KINDS:
        for _ in range(30):
            if kind == "scene":
                scan = random_scene(rng, n_objects=3, distance_m=(1.2, 1.5), noise=noise,
                                    elevation_deg=(30.0, 50.0))
            else:
                scan = random_scene(rng, kinds=[kind], distance_m=(0.8, 1.2), noise=noise,
                                    elevation_deg=(30.0, 50.0),
                                    rhombus=True if kind == "prism" else None)
            if _showcase(scan):
                break
        out.append((kind, scan))
    return out
