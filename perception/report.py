"""The per-scan JSON document of ``wreath segment`` (DESIGN §2), from a Segmentation.

Every number is a plain float rounded to a sensible precision (metres to
0.1 mm, unit vectors to 1e-4, degrees to 0.01); NaN and infinities become
``null``, so the document passes ``json.dumps(..., allow_nan=False)``.

Examples
--------
>>> import json
>>> from perception.synth import SynthObject, render_scene
>>> from perception.pipeline import segment_scan
>>> scan = render_scene([SynthObject("cube", (0.2,))], noise="none").scan()
>>> doc = segmentation_to_dict(segment_scan(scan), "cube.png")
>>> sorted(doc)
['objects', 'scan', 'support', 'timings_ms']
>>> _ = json.dumps(doc, allow_nan=False)
"""
from __future__ import annotations

import math

import numpy as np

from .features import CurvedSegment, Face, ObjectSegment, Plane, Segmentation

__all__ = ["segmentation_to_dict", "face_to_dict", "curved_to_dict", "object_dimensions_m"]


def _num(x, nd: int):
    """A JSON-safe rounded float (None for NaN/inf/None)."""
    if x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(v):
        return None
    return round(v, nd)


def _vec(v, nd: int):
    if v is None:
        return None
    return [_num(x, nd) for x in np.asarray(v, dtype=np.float64).ravel()]


def _plane_dict(pl: Plane | None):
    if pl is None:
        return None
    return {"normal": _vec(pl.normal, 4), "offset_m": _num(pl.offset_m, 4),
            "n_points": int(pl.n_points), "rms_m": _num(pl.rms_m, 5)}


def face_to_dict(face: Face) -> dict:
    """One face as in DESIGN §2 (plus offset, inlier count, RMS, axes, translations)."""
    o = face.outline
    trans = []
    for t in face.translations or ():
        trans.append({"direction": _vec(t.direction, 4), "point_m": _vec(t.point_m, 4),
                      "length_m": _num(t.length_m, 4), "residual_m": _num(t.residual_m, 5),
                      "is_line": bool(t.is_line)})
    return {
        "id": int(face.id),
        "normal": _vec(face.plane.normal, 4),
        "offset_m": _num(face.plane.offset_m, 4),
        "n_points": int(face.plane.n_points),
        "rms_m": _num(face.plane.rms_m, 5),
        "distance_m": _num(face.distance_m, 4),
        "side_lengths_m": [] if o is None else _vec(o.side_lengths_m, 4),
        "angles_deg": [] if o is None else _vec(o.angles_deg, 2),
        "complete": bool(face.complete),
        "reflection_axes_deg": [] if o is None else _vec(o.reflection_axes_deg, 2),
        "translations": trans,
    }


def curved_to_dict(seg: CurvedSegment) -> dict:
    """A curved segment with its cylinder or sphere fit (null when none fitted)."""
    d = {"id": int(seg.id), "n_points": int(len(seg.points_m)), "complete": bool(seg.complete),
         "centroid_m": _vec(np.nanmean(np.asarray(seg.points_m, float), axis=0), 4)
         if len(seg.points_m) else None,
         "cylinder": None, "sphere": None}
    c = seg.cylinder
    if c is not None:
        d["cylinder"] = {"point_m": _vec(c.point_m, 4), "axis": _vec(c.axis, 4),
                         "radius_m": _num(c.radius_m, 4), "height_m": _num(c.height_m, 4),
                         "n_points": int(c.n_points), "rms_m": _num(c.rms_m, 5),
                         "radius_sigma_m": _num(c.radius_sigma_m, 5)}
    s = seg.sphere
    if s is not None:
        d["sphere"] = {"center_m": _vec(s.center_m, 4), "radius_m": _num(s.radius_m, 4),
                       "n_points": int(s.n_points), "rms_m": _num(s.rms_m, 5),
                       "radius_sigma_m": _num(s.radius_sigma_m, 5)}
    return d


def object_dimensions_m(obj: ObjectSegment) -> np.ndarray:
    """Extent of an object's points along its principal axes, metres (largest first).

    The axes are the face normals when the object has two or more non-parallel
    faces (a box's edges), else the principal axes of its points; the extent is
    the 1st-99th percentile range along each.
    """
    parts = [np.asarray(f.points_m, float) for f in obj.faces] + \
            [np.asarray(c.points_m, float) for c in obj.curved]
    pts = np.vstack(parts) if parts else np.zeros((0, 3))
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 3:
        return np.zeros(3)
    axes = None
    if len(obj.faces) >= 2:
        faces = sorted(obj.faces, key=lambda f: -f.plane.n_points)
        a = np.asarray(faces[0].plane.normal, float)
        for f in faces[1:]:
            b = np.asarray(f.plane.normal, float)
            b = b - (b @ a) * a
            if np.linalg.norm(b) > 0.5:
                b /= np.linalg.norm(b)
                axes = np.stack([a, b, np.cross(a, b)])
                break
    if axes is None:
        q = pts - pts.mean(axis=0)
        _, _, vt = np.linalg.svd(q, full_matrices=False)
        axes = vt
    t = (pts - pts.mean(axis=0)) @ axes.T
    ext = np.percentile(t, 99, axis=0) - np.percentile(t, 1, axis=0)
    return np.sort(ext)[::-1]


def segmentation_to_dict(seg: Segmentation, scan_path) -> dict:
    """The per-scan document of DESIGN §2 before any concept is scored.

    Parameters
    ----------
    seg : Segmentation
    scan_path : str or Path or None
        Written as ``"scan"``.

    Returns
    -------
    dict
        ``{"scan", "support": {"normal", "offset_m", ...} | None, "objects": [{"id",
        "centroid_m", "dimensions_m", "complete", "faces": [...], "curved": [...],
        "lines": [...]}], "timings_ms": {"perception": ms, "stages": {...}}}``.
    """
    objs = []
    for o in seg.objects:
        lines = [{"faces": [int(a) for a in ln.faces], "direction": _vec(ln.direction, 4),
                  "point_m": _vec(ln.point_m, 4), "angle_deg": _num(ln.angle_deg, 2),
                  "n_edge_points": int(len(ln.edge_points_m)), "radius_m": _num(ln.radius_m, 4)}
                 for ln in o.lines]
        objs.append({"id": int(o.id), "centroid_m": _vec(o.centroid_m, 4),
                     "dimensions_m": _vec(object_dimensions_m(o), 4),
                     "complete": bool(o.complete),
                     "faces": [face_to_dict(f) for f in o.faces],
                     "curved": [curved_to_dict(c) for c in o.curved],
                     "lines": lines})
    t = dict(seg.timings_ms or {})
    total = t.get("total")
    if total is None:
        total = sum(v for v in t.values() if isinstance(v, (int, float)))
    return {"scan": None if scan_path is None else str(scan_path),
            "support": _plane_dict(seg.support),
            "objects": objs,
            "timings_ms": {"perception": _num(total, 2),
                           "stages": {k: _num(v, 2) for k, v in t.items() if k != "total"}}}
