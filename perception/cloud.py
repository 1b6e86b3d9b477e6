"""Concepts from unorganized point clouds: shapes -> support, objects, faces, curved segments.

:func:`segment_cloud` runs :func:`perception.ransac.detect_shapes` and turns
its primitives into the same :class:`~perception.features.Segmentation` that the
depth-image path produces, so the concept and Bayes layers need no special
case for clouds:

* **support**: the plane on which other shapes *rest* -- they lie on its sensor
  side (at least 90 % of their points beyond ``-2 epsilon``) and come within a
  contact distance of it -- the one with the most resting shapes (ties: the
  larger).  A visible face of a convex object never qualifies (the rest of the
  object lies behind it), so cut-out objects give ``support = None``.
* shapes that lie mostly behind the support or reach through it (a wall) are
  background and dropped.
* **objects**: connected groups of the remaining shapes, adjacency by inlier
  proximity (k nearest neighbours within twice the cluster distance beta).
* adjacent planes of one object bent against each other by 8-70 deg that one cylinder
  explains better (Schnabel's score) become that cylinder (:func:`facets_to_cylinder`);
  then narrow planar strips along an object's cylinder, too narrow for distances to
  tell them from it, join it (:func:`strips_to_cylinder`).
* planar shapes become :class:`~perception.features.Face` records with outlines
  from :func:`perception.fep.outline_face` and FIO translations
  (:func:`perception.fio.face_translations`, run on the outline's boundary band, as
  for depth faces); cylinders and spheres become
  :class:`~perception.features.CurvedSegment` with their fits; adjacent faces
  get an :class:`~perception.features.IntersectionLine`.
* ``complete`` is False for a face cut by the boundary of the cloud (its
  footprint, seen from the sensor, runs along the cloud's angular frame -- the
  image-border test of the depth path; only for clouds that fill their frame
  like a sensor's full view, not for cut-out objects whose silhouette is the
  boundary) or occluded (non-support points nearer to the sensor right beside
  its footprint).

``Segmentation.maps`` holds ``point_labels`` (shape index per input point, -1
none), ``point_objects`` (object id per point, -1 none; the support is -2) and
``shape_kinds``.

Examples
--------
>>> import numpy as np
>>> from perception.cloud import segment_cloud
>>> seg = segment_cloud(np.zeros((0, 3)))
>>> seg.support is None, seg.objects
(True, ())
"""
from __future__ import annotations

import math
import time
from dataclasses import fields, replace

import numpy as np

from .errors import WreathError
from .features import (CurvedSegment, CylinderFit, Face, IntersectionLine, ObjectSegment, Plane,
                       Segmentation, SphereFit)
from .points import _cptp
from .ransac import Detection, RansacParams, Shape, canonical_order, detect_shapes
from .voxels import _block_sums, _voxel_grid
from .sensor import KINECT_V1_NOISE, SensorNoise

__all__ = ["segment_cloud", "choose_support", "shape_adjacency", "footprint_complete", "merge_planes",
           "facets_to_cylinder", "strips_to_cylinder", "EDGE_RADIUS_M", "FACET_ANGLES_DEG"]

#: Radius of the cylinder around a plane-intersection line holding its edge points (paper: 20 mm).
EDGE_RADIUS_M = 0.02


def _ransac_params(params) -> RansacParams | None:
    """Accept RansacParams, a dict of its fields (or ``{"ransac": ...}``), or anything else (ignored)."""
    if params is None or isinstance(params, RansacParams):
        return params
    if isinstance(params, dict):
        if isinstance(params.get("ransac"), (RansacParams, dict)):
            return _ransac_params(params["ransac"])
        names = {f.name for f in fields(RansacParams)}
        picked = {k: v for k, v in params.items() if k in names}
        return RansacParams(**picked) if picked else None
    inner = getattr(params, "ransac", None)
    return inner if isinstance(inner, RansacParams) else None


def _plane_of(sh: Shape, pts: np.ndarray) -> Plane:
    n = np.asarray(sh.params[:3], dtype=np.float64)
    return Plane(normal=n, offset_m=float(sh.params[3]), centroid_m=pts.mean(axis=0),
                 n_points=len(pts), rms_m=float(sh.rms_m))


def choose_support(shapes, points: np.ndarray, eps_m: float) -> int | None:
    """Index of the support plane among ``shapes`` (see the module notes), or None."""
    if not shapes:
        return None
    largest = max(s.n_points for s in shapes)
    # the support is one of the large planes (a small patch that things touch is not a table)
    planes = [i for i, s in enumerate(shapes) if s.kind == "plane" and s.n_points >= 0.5 * largest]
    if not planes:
        return None
    best, best_key = None, None
    for i in planes:
        sh = shapes[i]
        n, d = sh.params[:3], sh.params[3]
        resting, biggest = 0, 0
        for j, other in enumerate(shapes):
            if j == i:
                continue
            q = points[other.indices]
            dist = q @ n + d
            # contact distance: a few noise widths, or part of the shape's own size (the
            # lowest point of a sphere or a lying cylinder is hidden from the sensor)
            contact = max(6 * eps_m, 0.03)
            if other.kind != "plane":
                contact = max(contact, 0.3 * float(np.max(np.ptp(q, axis=0))))
            if np.mean(dist > -2 * eps_m) >= 0.9 and np.percentile(dist, 2) < contact \
                    and np.percentile(dist, 50) > 2 * eps_m:
                resting += 1
                biggest = max(biggest, other.n_points)
        key = (resting, sh.n_points)
        # a support carries its objects: it is not much smaller than what rests on it
        if resting > 0 and sh.n_points >= 0.5 * biggest and (best_key is None or key > best_key):
            best, best_key = i, key
    if best is None and len(shapes) == 1 and shapes[0].kind == "plane":
        # a cloud of one plane only: a table or floor if it is large (> 0.5 m across)
        ext = np.ptp(points[shapes[0].indices], axis=0)
        if float(np.sort(ext)[1]) > 0.5:
            return 0
    return best


def _on_support(sh: Shape, support: Shape, points: np.ndarray, eps_m: float, alpha_deg: float) -> bool:
    if sh.kind != "plane" or abs(float(sh.params[:3] @ support.params[:3])) < math.cos(math.radians(alpha_deg)):
        return False
    dist = points[sh.indices] @ support.params[:3] + support.params[3]
    return bool(abs(np.median(dist)) < 2 * eps_m)


def merge_planes(shapes, points: np.ndarray, eps_m: float, beta_m: float, max_angle_deg: float = 15.0,
                 seed: int = 0) -> tuple:
    """Merge each plane into a larger adjacent one that is nearly parallel and within
    ``3 eps_m`` of it (a bulging or bent face that RANSAC cut into strips).

    Returns the new tuple of shapes (merged planes refitted by least squares).
    """
    from .shapes import fit_plane
    planes = sorted([i for i, s in enumerate(shapes) if s.kind == "plane"],
                    key=lambda i: -shapes[i].n_points)
    if len(planes) < 2:
        return tuple(shapes)
    target = {i: i for i in planes}
    cos_max = math.cos(math.radians(max_angle_deg))
    # the geometric tests first: the adjacency (a kd-tree over every plane's inliers) is
    # computed only when some pair passes them -- on most clouds none does
    offset_ok: dict = {}
    for b_pos in range(1, len(planes)):
        j = planes[b_pos]
        pj = None                    # plane j's inliers, gathered once when first needed
        for a_pos in range(b_pos):
            ni, di = shapes[planes[a_pos]].params[:3], shapes[planes[a_pos]].params[3]
            if abs(float(ni @ shapes[j].params[:3])) >= cos_max:
                if pj is None:
                    pj = points[shapes[j].indices]
                offset_ok[a_pos, b_pos] = abs(float(np.median(pj @ ni + di))) < 3 * eps_m
    if not any(offset_ok.values()):
        return tuple(shapes)
    adj = shape_adjacency(shapes, planes, points, 2.0 * beta_m, seed=seed)
    for b_pos in range(1, len(planes)):
        j = planes[b_pos]
        for a_pos in range(b_pos):
            i = planes[a_pos]
            if target[i] != i or not adj[a_pos, b_pos] or not offset_ok.get((a_pos, b_pos), False):
                continue
            target[j] = i
            break
    out = []
    for k, sh in enumerate(shapes):
        if sh.kind == "plane" and target[k] != k:
            continue
        if sh.kind == "plane" and any(target[j] == k and j != k for j in planes):
            idx = np.sort(np.concatenate([shapes[j].indices for j in planes if target[j] == k]))
            lsq = fit_plane(points[idx])
            sh = replace(sh, params=lsq.params, indices=idx, rms_m=lsq.rms_m)
        out.append(sh)
    return tuple(out)


def _is_background(sh: Shape, support: Shape, points: np.ndarray, eps_m: float) -> bool:
    n, d = support.params[:3], support.params[3]
    dist = points[sh.indices] @ n + d
    return bool(np.mean(dist < -2 * eps_m) > 0.5 or np.percentile(dist, 5) < -max(6 * eps_m, 0.03))


def _mixed_label_points(p: np.ndarray, lab: np.ndarray, cell_m: float) -> np.ndarray:
    """Indices of the points ``p`` whose cell of edge ``cell_m`` has points of more than one
    label ``lab`` in its 3 x 3 x 3 block of cells (every point within ``cell_m`` of a point
    lies in that block), in increasing order.

    The cells are :func:`perception.ransac._voxel_grid`'s; per cell the count, sum and sum
    of squares of the (non-negative integer) labels are summed over the block
    (:func:`perception.ransac._block_sums`), exactly in float64: a block holds two labels
    when ``count * sum(l^2) > sum(l)^2`` (Cauchy-Schwarz, equality only when all agree).
    """
    n = len(p)
    if n == 0 or not cell_m > 0:
        return np.arange(n)
    if float(np.prod(_cptp(p) / cell_m + 3.0)) >= 2.0 ** 62:
        return np.arange(n)
    lo, dims, uniq, inverse, counts = _voxel_grid(p, cell_m)
    lv = (lab - lab.min()).astype(np.float64)
    mom = np.empty((len(uniq), 3))
    mom[:, 0] = counts
    mom[:, 1] = np.bincount(inverse, weights=lv, minlength=len(uniq))
    mom[:, 2] = np.bincount(inverse, weights=lv * lv, minlength=len(uniq))
    block = _block_sums(uniq, dims, mom)
    mixed_cell = block[:, 0] * block[:, 2] > block[:, 1] * block[:, 1]
    return np.flatnonzero(mixed_cell[inverse])


def shape_adjacency(shapes, idx_list, points: np.ndarray, radius_m: float, k: int = 8,
                    min_pairs: int = 3, max_points: int = 150_000, seed: int = 0) -> np.ndarray:
    """Adjacency matrix of shapes whose inliers come within ``radius_m`` of each other.

    Parameters
    ----------
    shapes : sequence of Shape
    idx_list : sequence of int
        Which shapes to consider (rows/columns of the result, in this order).
    points : ndarray (N, 3)
    radius_m : float
    k : int
        Neighbours per point.
    min_pairs : int
        Point pairs needed to call two shapes adjacent (robust to stray points).

    Returns
    -------
    adj : ndarray (M, M) bool
    """
    from scipy.spatial import cKDTree
    m = len(idx_list)
    adj = np.zeros((m, m), dtype=bool)
    if m < 2:
        return adj
    lab = np.concatenate([np.full(shapes[i].n_points, j) for j, i in enumerate(idx_list)])
    ind = np.concatenate([shapes[i].indices for i in idx_list])
    if len(ind) > max_points:
        pick = np.random.default_rng(seed).choice(len(ind), max_points, replace=False)
        lab, ind = lab[pick], ind[pick]
    p = points[ind]
    tree = cKDTree(p)
    # Only points with another shape's point within radius_m can pair with it: those
    # whose cell (edge radius_m) has two labels in its 3 x 3 x 3 block.  The others'
    # neighbours are all of their own shape, so leaving them out changes no count.
    q = _mixed_label_points(p, lab, radius_m * (1.0 + 1e-9))
    dist, nb = tree.query(p[q], k=min(k, len(p)), distance_upper_bound=radius_m)
    ok = np.isfinite(dist) & (nb < len(p))
    a = np.broadcast_to(lab[q][:, None], nb.shape)[ok]
    b = lab[np.where(ok, nb, 0)][ok]
    diff = a != b
    if diff.any():
        pairs = np.minimum(a[diff], b[diff]) * m + np.maximum(a[diff], b[diff])
        cnt = np.bincount(pairs, minlength=m * m).reshape(m, m)
        adj = (cnt + cnt.T) >= min_pairs
    np.fill_diagonal(adj, False)
    return adj


class _View:
    """Rasterised view of the whole cloud from the sensor (for the completeness tests)."""

    def __init__(self, points: np.ndarray, spacing_m: float, eps_m: float, max_px: int = 1500,
                 occluders: np.ndarray | None = None):
        import cv2
        self.eps = eps_m
        dirs = points / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-12)
        d = np.median(dirs, axis=0)
        d = d / max(np.linalg.norm(d), 1e-12)
        from .shapes import orthonormal_basis
        self.e1, self.e2 = orthonormal_basis(d)
        self.d = d
        depth = points @ d
        ok = depth > 1e-6
        self.valid = bool(ok.sum() >= 3)
        if not self.valid:
            return
        a, b = self._ab(points[ok])
        rng = float(np.median(depth[ok]))
        res = max(spacing_m / max(rng, 1e-6), 1e-9)
        self.lo = np.array([a.min(), b.min()])
        span = np.array([a.max(), b.max()]) - self.lo
        res = max(res, float(span.max()) / max_px)
        self.res = res
        self.shape = (int(span[1] / res) + 1, int(span[0] / res) + 1)
        r, c = self._rc(a, b)
        zbuf = np.full(self.shape, np.inf, dtype=np.float64)
        np.minimum.at(zbuf, (r, c), depth[ok])
        mask = np.isfinite(zbuf).astype(np.uint8)
        self.mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        if occluders is not None:  # only these points can occlude (not the support)
            zb = np.full(self.shape, np.inf, dtype=np.float64)
            sel = occluders[ok]
            np.minimum.at(zb, (r[sel], c[sel]), depth[ok][sel])
            zbuf = zb
        self.zbuf = zbuf
        rows, cols = np.nonzero(self.mask)
        self.frame = (rows.min(), rows.max(), cols.min(), cols.max())
        # A frame (like an image border) only exists when the cloud fills its bounding
        # rectangle as a sensor's full view does; a cut-out object's silhouette is no frame.
        self.has_frame = bool(self.mask.sum() >= 0.85 * (np.ptp(rows) + 1) * (np.ptp(cols) + 1))

    def _ab(self, p):
        z = p @ self.d
        z = np.where(np.abs(z) < 1e-9, 1e-9, z)
        return (p @ self.e1) / z, (p @ self.e2) / z

    def _rc(self, a, b):
        c = np.clip(((a - self.lo[0]) / self.res).astype(np.int64), 0, self.shape[1] - 1)
        r = np.clip(((b - self.lo[1]) / self.res).astype(np.int64), 0, self.shape[0] - 1)
        return r, c


def footprint_complete(view: _View, pts: np.ndarray, plane: Plane | None = None,
                       frame_fraction: float = 0.25, occluded_fraction: float = 0.1) -> bool:
    """False when a point set's footprint, seen from the sensor, runs along the cloud's frame
    or is occluded by nearer points right beside it.

    Parameters
    ----------
    view : _View
        The rasterised cloud.
    pts : ndarray (M, 3)
        The segment's points.
    plane : Plane or None
        For a planar face the depth beside it is extrapolated on its plane; else
        the segment's own nearest depth is used.
    frame_fraction : float
        Footprint pixels on the frame, relative to the footprint's side ``sqrt(area)``,
        that make it cut.
    occluded_fraction : float
        Fraction of the ring around the footprint with nearer points that makes it occluded.
    """
    import cv2
    if not view.valid or len(pts) == 0:
        return True
    depth = pts @ view.d
    ok = depth > 1e-6
    if ok.sum() < 3:
        return True
    a, b = view._ab(pts[ok])
    r, c = view._rc(a, b)
    fp = np.zeros(view.shape, dtype=np.uint8)
    fp[r, c] = 1
    k3 = np.ones((3, 3), np.uint8)
    fp = cv2.morphologyEx(fp, cv2.MORPH_CLOSE, k3)
    area = int(fp.sum())
    side = math.sqrt(max(area, 1))
    # 1. the cloud's frame (its angular bounding box), like the image border
    r0, r1, c0, c1 = view.frame
    fr, fc = np.nonzero(fp)
    on_frame = (fr <= r0 + 1) | (fr >= r1 - 1) | (fc <= c0 + 1) | (fc >= c1 - 1)
    if view.has_frame and on_frame.sum() >= max(3, frame_fraction * side):
        return False
    # 2. occlusion: nearer points in a ring of 2 px around the footprint
    ring = (cv2.dilate(fp, k3, iterations=2) > 0) & (fp == 0) & np.isfinite(view.zbuf)
    rr, rc = np.nonzero(ring)
    if len(rr) == 0:
        return True
    if plane is not None:
        a_r = view.lo[0] + (rc + 0.5) * view.res
        b_r = view.lo[1] + (rr + 0.5) * view.res
        ray = a_r[:, None] * view.e1 + b_r[:, None] * view.e2 + view.d
        den = ray @ plane.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            expected = np.where(np.abs(den) > 1e-6, -plane.offset_m / den, np.inf)
        expected = np.where(expected > 0, expected, np.inf)
    else:
        own = np.full(view.shape, np.inf)
        np.minimum.at(own, (r, c), depth[ok])
        own32 = np.where(np.isfinite(own), own, 1e9).astype(np.float32)
        expected = cv2.erode(own32, np.ones((7, 7), np.uint8))[rr, rc].astype(np.float64)
    nearer = view.zbuf[rr, rc] < expected - 3 * view.eps - 0.01
    return not (nearer.mean() > occluded_fraction)


def _line_between(f1: Face, f2: Face, radius_m: float = EDGE_RADIUS_M) -> IntersectionLine | None:
    n1, n2 = f1.plane.normal, f2.plane.normal
    direction = np.cross(n1, n2)
    ln = np.linalg.norm(direction)
    if ln < math.sin(math.radians(10)):
        return None
    direction = direction / ln
    nmat = np.stack([n1, n2])
    dvec = np.array([f1.plane.offset_m, f2.plane.offset_m])
    mid = 0.5 * (f1.plane.centroid_m + f2.plane.centroid_m)
    point = mid - nmat.T @ np.linalg.solve(nmat @ nmat.T, nmat @ mid + dvec)
    near = []
    for f in (f1, f2):  # the faces are adjacent when both come close to the line
        w = f.points_m - point
        dist = np.linalg.norm(w - (w @ direction)[:, None] * direction, axis=1)
        near.append(f.points_m[dist < radius_m])
    if min(len(near[0]), len(near[1])) < 5:
        return None
    angle = math.degrees(math.acos(float(np.clip(abs(n1 @ n2), -1, 1))))
    return IntersectionLine(faces=(f1.id, f2.id), direction=direction, point_m=point,
                            edge_points_m=np.concatenate(near), radius_m=radius_m, angle_deg=angle)


#: Facets bent against each other by this range of angles (deg) may be one curved surface.
FACET_ANGLES_DEG = (8.0, 70.0)


def facets_to_cylinder(shapes, members, points: np.ndarray, normals: np.ndarray, adj: np.ndarray,
                       eps_m: float, alpha_deg: float, max_radius_m: float):
    """A cylinder that replaces adjacent planar facets of one curved surface, or None.

    RANSAC may cut a wide, slightly irregular curved side (a tub, a can seen close) into
    planar strips bent against each other by :data:`FACET_ANGLES_DEG`: two-point
    cylinder candidates get their axis from two noisy normals, and on a wide side of
    low curvature few minimal sets give a good one, so a facet plane wins first.  The
    largest adjacent group of such planes is refitted as one cylinder (axis from the
    normals, geometric least squares).  The cylinder replaces the facets when, by
    Schnabel's score (points within ``eps_m`` whose normals agree within
    ``alpha_deg``), it scores higher than the best facet -- the candidate RANSAC would
    have extracted first -- and holds at least 75 % of the facets' points; every facet
    must keep 70 % of its points within ``2 eps_m``, and the radius must lie below
    ``max_radius_m`` and the group's extent (no huge-radius fit through flat faces).
    The cylinder takes the facets' points within ``eps_m`` and is refitted on them.
    Faces of a box (right dihedrals) or of a prism (a flat face holds far more points
    than any cylinder through it and its neighbour) are never merged.

    Parameters
    ----------
    shapes : sequence of Shape
    members : list of int
        The object's shapes (indices into ``shapes``); ``adj`` is their adjacency, in order.
    points, normals : ndarray (N, 3)
    adj : ndarray (M, M) bool
    eps_m, alpha_deg, max_radius_m : float
        The detection's inlier distance, normal deviation and largest radius.

    Returns
    -------
    (group, Shape) or None
        The replaced plane indices and the new cylinder shape.
    """
    from scipy.sparse.csgraph import connected_components
    from . import shapes as S
    from .ransac import Shape as _Shape
    pl = [k for k, i in enumerate(members) if shapes[i].kind == "plane"]
    if len(pl) < 2:
        return None
    lo, hi = (math.cos(math.radians(a)) for a in FACET_ANGLES_DEG)
    bent = np.zeros((len(pl), len(pl)), dtype=bool)
    for x in range(len(pl)):
        for y in range(x + 1, len(pl)):
            if adj[pl[x], pl[y]]:
                c = abs(float(shapes[members[pl[x]]].params[:3] @ shapes[members[pl[y]]].params[:3]))
                bent[x, y] = bent[y, x] = hi < c < lo
    if not bent.any():
        return None
    _, lab = connected_components(bent, directed=False)
    sizes = {g: sum(shapes[members[pl[k]]].n_points for k in np.flatnonzero(lab == g))
             for g in np.unique(lab) if np.sum(lab == g) >= 2}
    if not sizes:
        return None
    g = max(sizes, key=sizes.get)
    group = [members[pl[k]] for k in np.flatnonzero(lab == g)]
    idx = np.concatenate([shapes[i].indices for i in group])
    q, nq = points[idx], normals[idx]
    ok = np.all(np.isfinite(nq), axis=1)
    if ok.sum() < 20:
        return None
    try:
        lsq = S.fit_cylinder(q, S.cylinder_init_from_normals(q[ok], nq[ok]))
    except (np.linalg.LinAlgError, ValueError):
        return None
    extent = float(np.max(np.ptp(q, axis=0)))
    if not (np.isfinite(lsq.radius_m) and 2 * eps_m < lsq.radius_m < min(max_radius_m, extent)):
        return None
    res = np.abs(S.residuals("cylinder", lsq.params, q, None)[0])
    start = 0
    for i in group:
        part = res[start:start + shapes[i].n_points]
        start += shapes[i].n_points
        if np.mean(part < 2 * eps_m) < 0.7:
            return None
    # Schnabel's score (points within eps whose normals agree within alpha): the cylinder
    # replaces the facets when it scores higher than the best of them -- the candidate
    # RANSAC would have extracted first, had a minimal set produced it (noisy normals
    # make the axis of two-point cylinder candidates poor on a wide, low-curvature side)
    cos_a = math.cos(math.radians(alpha_deg))
    d, cosang = S.residuals("cylinder", lsq.params, q[ok], nq[ok])
    held = int(np.sum((np.abs(d) < eps_m) & (cosang >= cos_a)))
    best = 0
    for i in group:
        qi, ni = points[shapes[i].indices], normals[shapes[i].indices]
        di, ci = S.residuals("plane", shapes[i].params, qi, ni)
        best = max(best, int(np.sum((np.abs(di) < eps_m) & (ci >= cos_a))))
    if held <= best or held < 0.75 * ok.sum():
        return None
    # The points' normals must follow the cylinder better than their facets' planes: on
    # facets of a curved side they turn across each facet, on the flat sides of a prism
    # (which a wide cylinder can also hold within eps) they do not.
    dev_cyl = np.degrees(np.arccos(np.clip(cosang, 0.0, 1.0)))
    dev_pl = np.concatenate([np.degrees(np.arccos(np.clip(S.residuals(
        "plane", shapes[i].params, points[shapes[i].indices], normals[shapes[i].indices])[1], 0.0, 1.0)))
        for i in group])[ok]
    if not np.median(dev_cyl) < np.median(dev_pl):
        return None
    on = np.abs(S.residuals("cylinder", lsq.params, q, None)[0]) < eps_m
    keep = np.sort(idx[on])
    lsq = S.fit_cylinder(points[keep], lsq.params)
    return group, _Shape("cylinder", lsq.params, keep, lsq.rms_m, lsq.radius_sigma_m, lsq.height_m)


#: A strip joins a cylinder only while the refit's RMS residual on the cylinder's own
#: points stays below this many times the cylinder's own (:func:`strips_to_cylinder`).
STRIP_OWN_RMS_GROWTH = 1.2


def strips_to_cylinder(shapes, members, points: np.ndarray, normals: np.ndarray, adj: np.ndarray,
                       eps_m: float, alpha_deg: float, max_radius_m: float):
    """The largest cylinder of an object with the planar strips of its own side taken in, or None.

    On a real, slightly irregular curved side (the RealSense tubs caixa6/7: rounder at
    the silhouette, flatter in front) RANSAC extracts the cylinder first and leaves
    planar strips along it that it cannot take: part of their points lie 1-2 ``eps_m``
    off the cylinder, and the narrow bands near the silhouette face the sensor more than
    the side does (their points' normals 40-70 deg off the cylinder's), so the normal
    test fails.  Reported as faces they make
    the tub a box of strips.  A plane is such a strip when

    * it is adjacent to the cylinder and the same surface direction: its normal is
      a normal of the cylinder within ``alpha_deg`` (``|n . axis| < sin alpha``, for
      the cylinder and for its refit on both; caps and faces across the axis are not
      strips),
    * the cylinder is the object's largest shape (the object is the curved side with its
      pieces; a wide spurious cylinder across two faces of a box, which RANSAC sometimes
      fits within eps, is smaller than the box's largest face and takes nothing),
    * it is too narrow across the axis for distances to tell it from the cylinder: over
      its width ``w`` the cylinder (refitted on both) departs from a plane by its
      sagitta ``w^2 / (8 r)``, which must stay below ``eps_m`` -- so the plane won only
      on the points' normals, and those are unreliable on such a strip;
    * the refit (geometric least squares from the cylinder) is still the cylinder: 70 %
      of the cylinder's points stay its inliers by Schnabel's test (within ``eps_m``,
      normals within ``alpha_deg``), and it holds 70 % of the strip's points within
      ``2 eps_m`` -- the tolerance of :func:`facets_to_cylinder`'s facets -- with its
      radius below ``max_radius_m``; and its RMS residual on the cylinder's own points is
      at most :data:`STRIP_OWN_RMS_GROWTH` times the cylinder's.  A strip of the side
      leaves the side's fit as it was (the tubs' strips: at most 1.15 times, the refit
      absorbs the strip within the noise); a narrow box face touching a can, whose
      points pass the distance tests near the contact, drags the refit off the can's
      own points (1.23-2.35 times on synthetic clouds, its radius 12-37 % larger).

    A face beside a can, a lid, a prism side or a flat face of a cut profile fails one
    of these (a flat face wider than ``sqrt(8 r eps_m)`` stays a face even where it
    continues along the tangent, where a larger cylinder would hold it within the noise).

    Strips are tried largest first, each against the cylinder as refitted so far; the
    cylinder then holds its and the strips' points within ``eps_m`` of the final
    refit (the others become unlabelled) and is refitted on them.

    Parameters
    ----------
    shapes : sequence of Shape
    members : list of int
        The object's shapes (indices into ``shapes``); ``adj`` is their adjacency, in order.
    points, normals : ndarray (N, 3)
    adj : ndarray (M, M) bool
    eps_m, alpha_deg, max_radius_m : float
        The detection's inlier distance, normal deviation and largest radius.

    Returns
    -------
    (cylinder index, strip indices, Shape) or None
        Indices into ``shapes``; the new cylinder replaces the old one and the strips.
    """
    from . import shapes as S
    from .ransac import Shape as _Shape
    cyl = [k for k, i in enumerate(members) if shapes[i].kind == "cylinder"]
    if not cyl:
        return None
    kc = max(cyl, key=lambda k: (shapes[members[k]].n_points, -k))
    c = shapes[members[kc]]
    if any(shapes[i].n_points >= c.n_points for k, i in enumerate(members) if k != kc):
        return None                  # not the object's own side: a box's faces outweigh it
    sin_a, cos_a = math.sin(math.radians(alpha_deg)), math.cos(math.radians(alpha_deg))
    pc, nc = points[c.indices], normals[c.indices]
    rms_c = float(np.sqrt(np.mean(S.residuals("cylinder", c.params, pc, None)[0] ** 2)))
    cand = [k for k, i in enumerate(members) if shapes[i].kind == "plane" and adj[kc, k]
            and abs(float(shapes[i].params[:3] @ c.params[:3])) < sin_a]
    if not cand:
        return None
    cand.sort(key=lambda k: (-shapes[members[k]].n_points, k))
    params, taken = np.asarray(c.params, dtype=np.float64), []
    for k in cand:
        strips = [shapes[members[j]].indices for j in taken + [k]]
        idx = np.concatenate([c.indices] + strips)
        lsq = _refit_cylinder(points[np.sort(idx)], params, eps_m, max_radius_m)
        if lsq is None:
            continue
        if any(abs(float(shapes[members[j]].params[:3] @ lsq.params[:3])) >= sin_a for j in taken + [k]):
            continue                 # the refit turned away from the strips: not their side
        # the strip's width across the axis: its sagitta on the refit must stay below eps
        q = points[shapes[members[k]].indices]
        u = np.cross(lsq.params[:3], shapes[members[k]].params[:3])
        width = float(np.ptp(q @ (u / max(np.linalg.norm(u), 1e-12))))
        if width * width / (8.0 * lsq.radius_m) >= eps_m:
            continue
        d, cosang = S.residuals("cylinder", lsq.params, pc, nc)
        if np.mean((np.abs(d) < eps_m) & (cosang >= cos_a)) < 0.7:
            continue
        if np.sqrt(np.mean(d ** 2)) > STRIP_OWN_RMS_GROWTH * rms_c:
            continue                 # dragged off its own points: a face beside the side
        if all(np.mean(np.abs(S.residuals("cylinder", lsq.params, points[part], None)[0]) < 2 * eps_m)
               >= 0.7 for part in strips):
            params, taken = lsq.params, taken + [k]
    if not taken:
        return None
    idx = np.sort(np.concatenate([c.indices] + [shapes[members[j]].indices for j in taken]))
    keep = idx[np.abs(S.residuals("cylinder", params, points[idx], None)[0]) < eps_m]
    lsq = _refit_cylinder(points[keep], params, eps_m, max_radius_m)
    if lsq is None:
        return None
    return (members[kc], [members[j] for j in taken],
            _Shape("cylinder", lsq.params, keep, lsq.rms_m, lsq.radius_sigma_m, lsq.height_m))


def _refit_cylinder(points_m: np.ndarray, init, eps_m: float, max_radius_m: float):
    """:func:`perception.shapes.fit_cylinder` from ``init``, or None when it fails or
    its radius is not between ``2 eps_m`` and ``max_radius_m`` (metres)."""
    from . import shapes as S
    try:
        lsq = S.fit_cylinder(points_m, init)
    except (np.linalg.LinAlgError, ValueError):
        return None
    if not (np.all(np.isfinite(lsq.params)) and 2 * eps_m < lsq.radius_m < max_radius_m):
        return None
    return lsq


def _outline(points: np.ndarray, plane: Plane, noise: SensorNoise, max_points: int = 30_000):
    if len(points) > max_points:  # the outline needs the boundary, not every interior point
        points = points[np.random.default_rng(0).choice(len(points), max_points, replace=False)]
    try:
        from .fep import outline_face
    except ImportError:  # the outline module is optional for this layer
        return None
    try:
        return outline_face(points, plane, noise=noise)
    except (WreathError, ValueError, np.linalg.LinAlgError):
        return None


def _translations(points: np.ndarray, plane: Plane, outline, noise: SensorNoise, band_m: float,
                  distance_m: float | None = None) -> tuple:
    """FIO translations of a cloud face (:func:`perception.fio.face_translations`), run on
    the points within ``band_m`` of its outline only (the operator walks the boundary;
    the interior would only cost time)."""
    if outline is None:
        return ()
    try:
        from .fep import boundary_band, to_plane
        from .fio import face_translations
    except ImportError:
        return ()
    poly = outline.corners_2d if len(outline.corners_2d) >= 3 else outline.hull_2d
    if len(poly) < 3:
        return ()
    p2 = to_plane(points, outline.origin_m, outline.axes)
    band = points[boundary_band(p2, poly, band_m)]
    if len(band) < 6:
        return ()
    try:
        return tuple(face_translations(band, plane, outline, noise=noise, distance_m=distance_m))
    except (WreathError, ValueError, np.linalg.LinAlgError):
        return ()


def segment_cloud(points, normals=None, noise: SensorNoise = KINECT_V1_NOISE, params=None
                  ) -> Segmentation:
    """Segment an unorganized cloud into the support plane, objects, faces and curved segments.

    Parameters
    ----------
    points : array (N, 3) or (H, W, 3)
        Points, metres, sensor at the origin (either z forward or -z forward).
    normals : array like ``points`` or None
        Unit normals; PCA normals when None.
    noise : SensorNoise
        Drives the RANSAC defaults and the face outlines' uncertainties.
    params : RansacParams, dict of its fields, or None

    Returns
    -------
    Segmentation
        ``shape`` None; ``maps`` with ``point_labels``, ``point_objects`` and
        ``shape_kinds`` (see the module notes); no objects for an empty,
        all-NaN, degenerate or featureless cloud.

    Raises
    ------
    WreathError
        If ``points`` is not an array of 3-D points.
    """
    arr = np.asarray(points)
    if arr.ndim >= 2 and arr.shape[-1] == 3 and arr.size and np.issubdtype(arr.dtype, np.number):
        # Canonical point order: every step (kd-tree, RANSAC draws, subsamples of the
        # merge, the adjacency and the outlines) sees the same cloud whatever the order
        # of the input rows; the point maps are returned in the input order.
        pts = np.asarray(arr, dtype=np.float64).reshape(-1, 3)
        order = canonical_order(pts)
        if order is not None:
            nn = None if normals is None else np.asarray(normals)
            if nn is not None and nn.size == pts.size:
                nn = nn.reshape(-1, 3)[order]
            seg = _segment_cloud(pts[order], nn, noise, params)
            maps = dict(seg.maps)
            for key in ("point_labels", "point_objects"):
                m = np.empty_like(maps[key])
                m[order] = maps[key]
                maps[key] = m
            return replace(seg, maps=maps)
    return _segment_cloud(points, normals, noise, params)


def _segment_cloud(points, normals, noise: SensorNoise, params) -> Segmentation:
    """:func:`segment_cloud` on points in their given order."""
    t0 = time.perf_counter()
    det: Detection = detect_shapes(points, normals, noise=noise, params=_ransac_params(params))
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    shapes = det.shapes
    prm = det.params
    timings = {"ransac": det.timings_ms.get("total", 0.0)}
    point_objects = np.full(len(pts), -1, dtype=np.int64)
    maps = {"point_labels": det.labels, "point_objects": point_objects,
            "shape_kinds": tuple(s.kind for s in shapes)}
    if not shapes:
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return Segmentation(None, (), None, maps, timings)
    t1 = time.perf_counter()
    eps = float(prm.epsilon_m)
    shapes = merge_planes(shapes, pts, eps, prm.beta_m, seed=prm.seed)
    labels = np.full(len(pts), -1, dtype=np.int64)
    for i, sh in enumerate(shapes):
        labels[sh.indices] = i
    maps["point_labels"] = labels
    maps["shape_kinds"] = tuple(s.kind for s in shapes)
    isup = choose_support(shapes, pts, eps)
    support = None
    rest = list(range(len(shapes)))
    if isup is not None:
        support = _plane_of(shapes[isup], pts[shapes[isup].indices])
        point_objects[shapes[isup].indices] = -2
        coplanar = [i for i in rest if i != isup and _on_support(shapes[i], shapes[isup], pts, eps,
                                                                   prm.alpha_deg)]
        for i in coplanar:  # further patches of the support plane (split by an object's shadow)
            point_objects[shapes[i].indices] = -2
        rest = [i for i in rest if i != isup and i not in coplanar
                and not _is_background(shapes[i], shapes[isup], pts, eps)]
    adj = shape_adjacency(shapes, rest, pts, 2.0 * prm.beta_m, seed=prm.seed)
    from scipy.sparse.csgraph import connected_components
    ncomp, comp = connected_components(adj, directed=False) if len(rest) else (0, np.zeros(0, int))
    # facets of one curved surface -> one cylinder, then the planar strips of a cylinder's
    # own side -> that cylinder (per object)
    for step in ("facets", "strips"):
        merged, dead = list(shapes), set()
        for g in range(ncomp):
            jj = np.flatnonzero(comp == g)
            sub = [rest[j] for j in jj]
            if step == "facets":
                res = facets_to_cylinder(merged, sub, pts, det.normals, adj[np.ix_(jj, jj)],
                                         eps, float(prm.alpha_deg), float(prm.max_radius_m))
                if res is not None:
                    dead.update(res[0])
                    merged.append(res[1])
            else:
                res = strips_to_cylinder(merged, sub, pts, det.normals, adj[np.ix_(jj, jj)], eps,
                                         float(prm.alpha_deg), float(prm.max_radius_m))
                if res is not None:
                    dead.update([res[0]] + res[1])
                    merged.append(res[2])
        if not dead:
            continue
        keep = [i for i in range(len(merged)) if i not in dead]
        new_of = {old: new for new, old in enumerate(keep)}
        rest = [new_of[i] for i in rest if i not in dead] + \
            [new_of[i] for i in range(len(shapes), len(merged))]
        isup = None if isup is None else new_of[isup]
        shapes = tuple(merged[i] for i in keep)
        labels = np.full(len(pts), -1, dtype=np.int64)
        for i, sh in enumerate(shapes):
            labels[sh.indices] = i
        maps["point_labels"] = labels
        maps["shape_kinds"] = tuple(s.kind for s in shapes)
        adj = shape_adjacency(shapes, rest, pts, 2.0 * prm.beta_m, seed=prm.seed)
        ncomp, comp = connected_components(adj, directed=False) if len(rest) else (0, np.zeros(0, int))
    finite = np.all(np.isfinite(pts), axis=1)
    view = _View(pts[finite], prm.beta_m / 3.0, eps, occluders=point_objects[finite] != -2)
    objects = []
    face_id = 0
    order = sorted(range(ncomp), key=lambda g: -sum(shapes[rest[j]].n_points
                                                  for j in np.flatnonzero(comp == g)))
    for oid, g in enumerate(order):
        members = [rest[j] for j in np.flatnonzero(comp == g)]
        faces, curved = [], []
        for i in sorted(members, key=lambda i: -shapes[i].n_points):
            sh = shapes[i]
            p = pts[sh.indices]
            point_objects[sh.indices] = oid
            nrm = det.normals[sh.indices]
            if sh.kind == "plane":
                plane = _plane_of(sh, p)
                outline = _outline(p, plane, noise)
                faces.append(Face(id=face_id, plane=plane, points_m=p, pixels=None, outline=outline,
                                  complete=footprint_complete(view, p, plane),
                                  translations=_translations(p, plane, outline, noise,
                                                             3.0 * prm.beta_m),
                                  distance_m=float(np.median(np.abs(p @ view.d))) if view.valid
                                  else float(np.median(np.linalg.norm(p, axis=1)))))
            else:
                cyl = sph = None
                if sh.kind == "cylinder":
                    a, q, r = sh.params[:3], sh.params[3:6], float(sh.params[6])
                    cyl = CylinderFit(point_m=q, axis=a, radius_m=r, height_m=float(sh.height_m),
                                      n_points=sh.n_points, rms_m=float(sh.rms_m),
                                      radius_sigma_m=float(sh.radius_sigma_m))
                else:
                    sph = SphereFit(center_m=sh.params[:3], radius_m=float(sh.params[3]),
                                    n_points=sh.n_points, rms_m=float(sh.rms_m),
                                    radius_sigma_m=float(sh.radius_sigma_m))
                curved.append(CurvedSegment(id=face_id, points_m=p, normals=nrm, pixels=None,
                                            cylinder=cyl, sphere=sph,
                                            complete=footprint_complete(view, p, None)))
            face_id += 1
        lines = []
        for x in range(len(faces)):
            for y in range(x + 1, len(faces)):
                ln = _line_between(faces[x], faces[y])
                if ln is not None and ln.edge_points_m.shape[0] >= 10:
                    lines.append(ln)
        allp = np.concatenate([f.points_m for f in faces] + [c.points_m for c in curved])
        objects.append(ObjectSegment(id=oid, faces=tuple(faces), curved=tuple(curved),
                                     lines=tuple(lines), centroid_m=allp.mean(axis=0),
                                     complete=all(f.complete for f in faces)
                                     and all(c.complete for c in curved)))
    timings["objects"] = (time.perf_counter() - t1) * 1e3
    timings["total"] = (time.perf_counter() - t0) * 1e3
    return Segmentation(support, tuple(objects), None, maps, timings)
