"""Steps 5 and 6 of the segmentation: the support plane and the objects on it.

The support is the large plane with the other segments on its camera side that
faces most upwards. The remaining regions above it are grouped into objects by
their contacts (two planes meeting on their intersection line, a curved region
and its continuous neighbour, convex edges), kept when they rest on the support,
and assembled into :class:`~perception.features.ObjectSegment` records: faces
with outlines, completeness flags and translations, curved segments with their
primitive fits, and the intersection lines of adjacent faces.
"""
from __future__ import annotations

import time
from dataclasses import replace

import cv2
import numpy as np

from .completeness import _complete, _holes, _rays_of
from .edges import _lookup
from .errors import WreathError
from .features import CurvedSegment, Face, ObjectSegment, Plane, radial_m
from .normals import effective_sigma_m
from .regions import (_UnionFind, _band_refit, _coplanar, _depth_median, _label_index,
                      _maybe_parallel, _noise_of, _optional, _support_tol_m, _surface_distance)


def _find_support(planes, curved, cnt, n_valid, p, focal, noise, coplanar_deg):
    """Index of the support region, or None.

    Candidates are planar regions with at least ``support_min_fraction`` of the
    valid pixels (counting coplanar regions together) that have at least 90 % of
    the other regions' points on their camera side; among them the one that faces
    most upwards in the image (normal y most negative: the camera looks down onto
    a table or floor), weighted by size.  For a plane facing up in the image,
    steep surfaces (normals more than 45 deg from the plane's) farther from the
    camera than its centroid do not count against it: the wall or shelf behind a
    table, seen past the table's far edge, lies below the table's extended plane
    (the sides of a box under its top face are nearer than the top's centroid and
    do count; a box's side face, facing down in the image, gets no such excuse).
    """
    nreg = len(planes)
    idx = [r for r in range(nreg) if planes[r] is not None and not curved[r]]
    if not idx:
        return None
    cents = np.array([planes[r].centroid_m if planes[r] is not None else (np.nan,) * 3
                      for r in range(nreg)])
    nrms = np.array([planes[r].normal if planes[r] is not None else (np.nan,) * 3
                     for r in range(nreg)])
    best, best_score = None, -np.inf
    total = float(cnt.sum())
    planar = set(idx)
    for r in sorted(idx, key=lambda i: -cnt[i])[:8]:
        pl = planes[r]
        near = _maybe_parallel(nrms, pl.normal, coplanar_deg)
        cop = np.array([r2 == r or (r2 in planar and near[r2] and
                                    _coplanar(pl, planes[r2], coplanar_deg, focal, noise, p))
                        for r2 in range(nreg)])
        size = float(cnt[cop].sum())
        if size < p.support_min_fraction * n_valid:
            continue
        others = ~cop & np.isfinite(cents[:, 0])
        if others.any():
            tol = 3.0 * _noise_of(pl, focal, noise) + 0.005
            dist = cents[others] @ pl.normal + pl.offset_m
            # a steep surface beyond the centroid (farther from the camera) of a plane
            # that faces up in the image is the wall behind a table; one nearer is the
            # side of a box under its top face
            counts = (np.abs(nrms[others] @ pl.normal) >= np.cos(np.deg2rad(45.0))) | \
                (cents[others][:, 2] <= pl.centroid_m[2]) | (pl.normal[1] >= 0.0)
            below = float(cnt[others][(dist < -tol) & counts].sum())
            if below > 0.1 * float(cnt[others].sum()) and below > 0.02 * total:
                continue
        score = size * (0.5 + max(0.0, -float(pl.normal[1])))
        if score > best_score:
            best, best_score = r, score
    return best


def _objects(labels, regions, reg_planes, reg_curved, rcnt, is_support, support, pairs,
             region_of, cloud, z, valid, normals, e_raw, focal, intrinsics, noise, p, timings,
             depth_median_m=None, label_index=None, clock=time.perf_counter):
    """Group the regions above the support into objects and build their records (step 6).

    Candidate regions are those off the support plane, big enough for their depth and
    not mostly on the support; they are joined through continuous adjacency (``pairs``)
    where the contact is convex, a crease on both planes' intersection, or a curved
    region's primitive holding its neighbour, and a group is kept when it rests on the
    support.  Each object gets its faces (outline, translations, ``complete`` flag),
    its curved segments (with :func:`perception.ransac.fit_curved`'s fit, when present)
    and the intersection lines of its adjacent faces.

    Parameters
    ----------
    labels : ndarray (H, W) int32
        Region of every pixel (-1 none).
    reg_planes, reg_curved, rcnt : sequences of length R
        Each region's least-squares plane (camera frame, metres), curved flag and pixel count.
    is_support : ndarray (R,) bool
        The support's regions; ``support`` its plane (or None).
    cloud, normals : ndarray (H, W, 3)
        Points (metres) and unit normals of the scan.
    noise : SensorNoise
        The scan's (scaled) noise model; ``focal`` the focal length, pixels.
    timings : dict
        Receives ``outlines``: the milliseconds the outlines and translations took,
        by ``clock`` (a seconds counter).

    Returns
    -------
    objects : list of ObjectSegment
    face_ids, object_ids : ndarray (H, W) int32
        Face (or curved segment) and object of every pixel, -1 none.
    lines_map : ndarray (H, W) bool
        The edge pixels within 20 mm of an intersection line.
    """
    h, w = labels.shape
    nreg = len(reg_planes)
    face_ids = np.full((h, w), -1, np.int32)
    object_ids = np.full((h, w), -1, np.int32)
    lines_map = np.zeros((h, w), bool)
    # each region's pixels, raster order (``label_index``: _curved_join's, when it left the
    # labels as they were)
    if label_index is not None and len(label_index[1]) == nreg + 1:
        order, starts = label_index
    else:
        order, starts = _label_index(labels, nreg)
    pts_all = cloud.reshape(-1, 3)
    # Which regions are object parts: not support, on the camera side of the support.
    cand = np.zeros(nreg, bool)
    strip = np.zeros(nreg, bool)
    zmean = np.zeros(nreg)
    for r in range(nreg):
        pl = reg_planes[r]
        if pl is None or is_support[r]:
            continue
        zmean[r] = pl.centroid_m[2]
        # a curved surface worth reporting spans at least twice the smallest face
        side = p.min_face_m * (2.0 if reg_curved[r] else 1.0)
        min_px = max((side * focal / max(zmean[r], 0.1)) ** 2, 20.0)
        if rcnt[r] < min_px:
            continue
        if support is not None:
            tol = 3.0 * _noise_of(support, focal, noise) + 0.005
            if support.distance(pl.centroid_m[None])[0] <= tol:
                continue
            # a region mostly on the support plane is a piece of it mixed with an
            # object's rim (edge bands, shadows), not an object part of its own
            if _mostly_support(pts_all.take(order[starts[r]:starts[r + 1]], axis=0), support,
                               focal, noise):
                continue
        # and is at least a smallest face across: a strip narrower than that (a box
        # face at grazing incidence, all edge band and mixed normals) shows no curve;
        # it still links its object to the support but is reported as no segment
        if reg_curved[r] and _half_width_px(order[starts[r]:starts[r + 1]], (h, w)) < \
                0.5 * p.min_face_m * focal / max(zmean[r], 0.1):
            strip[r] = True
        cand[r] = True
    # the planes the grouping tests use: a planar region mixed across an edge (a
    # ball's shard with a rim of the support, a face with a strip of its neighbour)
    # is tested on the plane of its majority surface, not on the tilted compromise
    grp = list(reg_planes)
    for r in np.flatnonzero(cand & ~np.asarray(reg_curved, bool)):
        if reg_planes[r].rms_m > 1.2 * _noise_of(reg_planes[r], focal, noise):
            grp[r] = _majority_plane(pts_all.take(order[starts[r]:starts[r + 1]], axis=0),
                                     reg_planes[r], focal, noise)
    if support is None:
        # Without a support there is no "above": the largest region is background.
        big = [r for r in range(nreg) if cand[r]]
        if len(big) == 1 and rcnt[big[0]] > 0.5 * rcnt.sum():
            cand[big[0]] = False
    # Group candidate regions into objects through continuous adjacency.
    # Only convex contacts join (each segment's centroid lies behind the other's plane):
    # the faces of a box, a cylinder's side and cap; not a box standing in front of a slab.
    uf = _UnionFind(nreg)
    members = {r: [r] for r in range(nreg)}

    def convex_union(ra, rb):
        # The objects are convex: every member of one group lies behind (or on) the
        # plane of every planar member of the other.  A single accidental contact
        # (a sliver face between a box and the one behind it) cannot chain two
        # objects into one.
        ga, gb = members[uf.find(ra)], members[uf.find(rb)]
        for g1, g2 in ((ga, gb), (gb, ga)):
            for r1_ in g1:
                pl = grp[r1_]
                if reg_curved[r1_] or pl is None:
                    continue
                # a plane is known to its residual: a region mixed across an edge
                # (a ball's shard with some support, a face with a strip of its
                # neighbour) has a tilted plane that bounds nothing tighter
                tol = 3.0 * max(_noise_of(pl, focal, noise), pl.rms_m) + 0.005
                c2 = np.array([grp[r2_].centroid_m for r2_ in g2])
                if (pl.distance(c2) > tol).any():
                    return False
        return True

    fit_curved = _optional("perception.ransac", "fit_curved")
    nrm_all = normals.reshape(-1, 3)
    fits: dict = {}

    def primitive(r):
        # the curved region's cylinder or sphere (kept for its CurvedSegment below)
        if r not in fits:
            pix = order[starts[r]:starts[r + 1]]
            cs = CurvedSegment(id=-1, points_m=pts_all.take(pix, axis=0).astype(np.float64),
                               normals=nrm_all.take(pix, axis=0), pixels=pix)
            if fit_curved is not None:
                try:
                    cs = fit_curved(cs, noise)
                except WreathError:
                    pass
            fits[r] = cs
        cs = fits[r]
        return cs.sphere if cs.sphere is not None else cs.cylinder

    inside: dict = {}   # (curved region, other region): within the primitive's radius

    def points_of(r):
        return pts_all.take(order[starts[r]:starts[r + 1]], axis=0).astype(np.float64)

    def curved_fits(ra, rb):
        # A planar face of the curved surface's object lies within the primitive's
        # radius (a cylinder's cap, the flat cut of a dome), and so does a second
        # curved region of it (a mug's inside seen over the rim); a can or a ball
        # standing next to another object does not.  Without a primitive the contact
        # must be continuous in depth.
        if reg_curved[ra] and reg_curved[rb] and \
                (primitive(ra) is None or primitive(rb) is None):
            return _surface_contact(labels, ra, rb, reg_curved, cloud, focal, noise)
        if not (reg_curved[ra] and reg_curved[rb]) and \
                not _surface_contact(labels, ra, rb, reg_curved, cloud, focal, noise):
            return False
        for rc_, ro in ((ra, rb), (rb, ra)):
            if not reg_curved[rc_]:
                continue
            prim = primitive(rc_)
            if prim is None:
                return True
            if _held_by(prim, rc_, ro, points_of, reg_planes, focal, noise, inside):
                return True
        return False

    for (a, b), (tot, _sm) in sorted(pairs.items(), key=lambda kv: -kv[1][0]):
        ra, rb = int(region_of[a]), int(region_of[b])
        if uf.find(ra) == uf.find(rb):
            continue
        # a curved region's plane is only its chord: it joins through _curved_contact
        # and curved_fits only, never through a crease test on that chord
        if ra != rb and cand[ra] and cand[rb] and tot >= 3 and convex_union(ra, rb) and \
                ((_curved_contact(grp[ra], reg_curved[ra], grp[rb],
                                  reg_curved[rb], focal, noise) and curved_fits(ra, rb)) or
                 (not (reg_curved[ra] or reg_curved[rb]) and
                  (_convex_contact(grp[ra], grp[rb], focal, noise) or
                   (grp[ra] is not reg_planes[ra] or grp[rb] is not reg_planes[rb]) and
                   _coplanar(grp[ra], grp[rb], p.coplanar_deg or 10.0, focal, noise, p)) and
                  _crease_contact(labels, ra, rb, grp, cloud, focal, noise,
                                  pix=(order[starts[ra]:starts[ra + 1]],
                                       order[starts[rb]:starts[rb + 1]])))) and \
                _primitives_hold(members[uf.find(ra)], members[uf.find(rb)], reg_curved,
                                 strip, primitive, points_of, reg_planes, focal, noise,
                                 inside):
            ga, gb = members.pop(uf.find(ra)), members.pop(uf.find(rb))
            uf.union(ra, rb)
            members[uf.find(ra)] = ga + gb
    groups: dict = {}
    for r in range(nreg):
        if cand[r]:
            groups.setdefault(uf.find(r), []).append(r)
    # An object spans at least twice the smallest face (a 4 cm patch by default).
    def big_enough(g):
        zg = float(np.median([reg_planes[r].centroid_m[2] for r in g]))
        return sum(rcnt[r] for r in g) >= (2 * p.min_face_m * focal / max(zg, 0.1)) ** 2
    groups = {k: g for k, g in groups.items() if big_enough(g)}
    if support is not None:
        def spheres_of(g):
            # the group's fitted spheres (cached: the objects' curved segments reuse them)
            return lambda: [pr for pr in (primitive(r) for r in g if reg_curved[r] and
                                          not strip[r])
                            if pr is not None and getattr(pr, "center_m", None) is not None]
        groups = {k: g for k, g in groups.items()
                  if _rests_on_support(g, labels, reg_planes, is_support, support, cloud,
                                       focal, noise, spheres=spheres_of(g))}
    # Order objects left to right for stable ids.
    glist = sorted(groups.values(), key=lambda g: min(reg_planes[r].centroid_m[0] /
                                                       max(reg_planes[r].centroid_m[2], 1e-3)
                                                       for r in g))
    outline_face = _optional("perception.fep", "outline_face") if p.outlines else None
    faces_translations = _optional("perception.fio", "faces_translations") if p.outlines else None
    from .lines import face_lines
    holes = _holes(valid, focal, _depth_median(z) if depth_median_m is None else depth_median_m,
                   p)
    rays = _rays_of(intrinsics) if (intrinsics.width, intrinsics.height) == (w, h) else None
    t_outline = 0.0
    pending = []                     # (object, face, points, plane, outline, depth) for the FIO
    region_face: dict = {}
    objects = []
    next_face = 0
    region_pix = {}

    def pix_of(r):  # region r's pixels as moved so far
        return region_pix.get(r, order[starts[r]:starts[r + 1]])

    def give(moves):  # the pixels px of every (o, px) join region o
        for o, px in moves:
            if len(px):
                region_pix[o] = np.sort(np.concatenate([pix_of(o), px]))

    for g in glist:
        for rc_ in g:
            if not reg_curved[rc_] or strip[rc_]:
                continue
            prim = primitive(rc_)
            if prim is None or not hasattr(prim, "axis"):
                continue                # a can's cap: the face across the axis
            for rf in g:
                if reg_curved[rf] or strip[rf] or reg_planes[rf] is None or \
                        abs(float(reg_planes[rf].normal @ prim.axis)) < np.cos(np.deg2rad(20.0)):
                    continue
                cpix = pix_of(rc_)
                move = _rim_pixels(cpix, order[starts[rf]:starts[rf + 1]], reg_planes[rf],
                                   pts_all, nrm_all, (h, w), focal, noise)
                if move.any():
                    region_pix[rc_] = cpix[~move]
                    give([(rf, cpix[move])])
    # a small planar region whose points lie on its neighbouring faces' planes is the
    # band where they meet (mixed across the edge), not a face: its pixels go to them
    adj: dict = {}
    for (a, b), (tot, _sm) in pairs.items():
        ra, rb = int(region_of[a]), int(region_of[b])
        if ra != rb and tot >= 3:
            adj.setdefault(ra, set()).add(rb)
            adj.setdefault(rb, set()).add(ra)
    def flat_of(g):
        return [r for r in g if not reg_curved[r] and not strip[r] and reg_planes[r] is not None]

    def surface(o):
        if not reg_curved[o]:
            return reg_planes[o]
        prim = primitive(o)
        return None if prim is None else (prim, reg_planes[o])

    def band_of(r, cands):
        # where region r's pixels go when it is a band of its larger neighbours in cands
        # (and of the support: those pixels are no face's)
        nbrs = [o for o in cands if o in adj.get(r, ()) and rcnt[o] > rcnt[r] and
                not strip[o] and surface(o) is not None]
        if not nbrs:
            return None
        pix = pix_of(r)
        surf = [surface(o) for o in nbrs] + ([support] if support is not None else [])
        to = _crease_band(pts_all.take(pix, axis=0), surf, focal, noise, p, own=reg_planes[r])
        return None if to is None else [(o, pix[to == k]) for k, o in enumerate(nbrs)]

    def bands_of(g, cands):  # band_of of every region of g, None unless all are bands
        moves = []
        for r in g:
            m = band_of(r, cands)
            if m is None:
                return None
            moves.append(m)
        return moves

    for g in glist:
        # (a curved region too: one whose points lie on its neighbours' planes is the
        # band along their crease, its RMS the two planes', not a curved surface)
        for r in sorted([r for r in g if not strip[r] and reg_planes[r] is not None],
                        key=lambda r: rcnt[r]):
            moves = band_of(r, [o for o in g if o != r])
            if moves is not None:
                give(moves)
                g.remove(r)
    # ... and a group made of nothing but such bands of another object's faces (the
    # grouping kept them apart: their compromise planes bound nothing) is that object's
    gid = {r: i for i, g in enumerate(glist) for r in g}
    for i in sorted(range(len(glist)), key=lambda i: sum(rcnt[r] for r in glist[i])):
        g = glist[i]
        if not g or len(flat_of(g)) != len(g):
            continue
        others = sorted({gid[o] for r in g for o in adj.get(r, ()) if gid.get(o, i) != i and
                         glist[gid[o]]}, key=lambda j: -sum(rcnt[r] for r in glist[j]))
        for j in others:
            moves = bands_of(g, glist[j])
            if moves is not None:
                for m in moves:
                    give(m)
                g.clear()
                break
    glist = [g for g in glist if g]
    for oid, g in enumerate(glist):
        faces, curved = [], []
        for r in sorted(g, key=lambda r: -rcnt[r]):
            pix = pix_of(r)
            pts = pts_all.take(pix, axis=0).astype(np.float64)
            if strip[r]:
                object_ids.reshape(-1)[pix] = oid
                continue
            complete = _complete(pix, labels, r, reg_planes[r], z, valid, holes, rays,
                                 focal, noise, p)
            fid = next_face
            next_face += 1
            region_face[r] = fid
            face_ids.reshape(-1)[pix] = fid
            object_ids.reshape(-1)[pix] = oid
            if reg_curved[r]:
                primitive(r)
                cs = fits[r]
                if r in region_pix:
                    cs = replace(cs, points_m=pts.copy(), normals=nrm_all.take(pix, axis=0),
                                 pixels=pix)
                curved.append(replace(cs, id=fid, complete=complete))
                continue
            plane = reg_planes[r]
            dist = float(np.median(pts[:, 2]))
            outline = None
            t1 = clock()
            if outline_face is not None:
                try:
                    outline = outline_face(pts, plane, noise=noise, intrinsics=intrinsics,
                                           distance_m=dist)
                except WreathError:
                    outline = None
            if faces_translations is not None and outline is not None:
                pending.append((len(objects), len(faces), pts, plane, outline, dist))
            t_outline += clock() - t1
            faces.append(Face(id=fid, plane=plane, points_m=pts, pixels=pix, outline=outline,
                              complete=complete, translations=(), distance_m=dist))
        if not faces and not curved:
            object_ids[object_ids == oid] = -1       # only strips: no object
            continue
        # Intersection lines of adjacent faces, with the raw edge points near them.
        face_of_region = {r: fid for r, fid in region_face.items() if fid in
                          {f.id for f in faces}}
        adjacent = set()
        for (a, b), (tot, _sm) in pairs.items():
            ra, rb = int(region_of[a]), int(region_of[b])
            if ra != rb and ra in face_of_region and rb in face_of_region and tot >= 3:
                adjacent.add((face_of_region[ra], face_of_region[rb]))
        lines = []
        if adjacent:
            obj_pix = np.concatenate([f.pixels for f in faces])
            ys, xs = np.divmod(obj_pix, w)
            pad = 4
            y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, h)
            x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, w)
            em = e_raw[y0:y1, x0:x1] & valid[y0:y1, x0:x1]
            epts = cloud[y0:y1, x0:x1][em].astype(np.float64)
            lines = face_lines(faces, adjacent, epts, p.line_radius_m)
            for ln in lines:
                if len(ln.edge_points_m):
                    from .camera import project
                    u, v = project(ln.edge_points_m, intrinsics)
                    ui = np.clip(np.rint(u).astype(int), 0, w - 1)
                    vi = np.clip(np.rint(v).astype(int), 0, h - 1)
                    lines_map[vi, ui] = True
        allp = np.vstack([f.points_m for f in faces] + [c.points_m for c in curved])
        objects.append(ObjectSegment(id=len(objects), faces=tuple(faces), curved=tuple(curved),
                                     lines=tuple(lines), centroid_m=allp.mean(axis=0),
                                     complete=all(f.complete for f in faces) and
                                     all(c.complete for c in curved)))
        if len(objects) - 1 != oid:
            object_ids[object_ids == oid] = len(objects) - 1
    if pending:                      # every face's translations in one lockstep run
        t1 = clock()
        objects = _call_translations(faces_translations, objects, pending, noise, intrinsics)
        t_outline += clock() - t1
    timings["outlines"] = round(t_outline * 1000.0, 3)
    return objects, face_ids, object_ids, lines_map


def _majority_plane(q: np.ndarray, plane: Plane, focal, noise, iters: int = 3,
                    share: float = 0.6) -> Plane:
    """The plane of the surface most of a planar region's points lie on.

    A region whose residual exceeds 1.2 noise sigmas may straddle an edge (a
    strip of a neighbouring face or of the support came with it): its points
    within 2.5 sigmas of the fit are refitted ``iters`` times.  The refit is
    kept when it holds at least ``share`` of the points, else ``plane``.

    Parameters
    ----------
    q : ndarray (N, 3)
        The region's points, metres.
    plane : Plane
        The region's least-squares plane.
    focal : float
        Focal length, pixels.
    noise : SensorNoise
        Depth-noise model.
    """
    sig = _noise_of(plane, focal, noise)
    if plane.rms_m <= 1.2 * sig or len(q) < 20:
        return plane
    q = q.astype(np.float64)
    q = q[np.isfinite(q).all(axis=1)]
    pl = _band_refit(q, plane, sig, iters, max(share * len(q), 3))
    return plane if pl is None else pl


def _rim_pixels(cpix, fpix, plane: Plane, pts_all, nrm_all, shape, focal, noise,
                near_px: int = 6, deg: float = 45.0) -> np.ndarray:
    """Which pixels of a curved segment belong to a flat face of its object.

    The normal window blurs the rim where a can's side meets its cap, and the
    side's region takes the cap's rim band: a pixel of the curved segment within
    ``near_px`` of the face, on the face's plane (2.5 noise sigmas) and with its
    normal within ``deg`` of the face's (closer to the cap than to the side, which
    is perpendicular to it) is the face's.

    Parameters
    ----------
    cpix, fpix : ndarray of int
        Flat pixel indices of the curved segment and of the face.
    plane : Plane
        The face's plane.
    pts_all, nrm_all : ndarray (H*W, 3)
        Points (metres) and unit normals of the scan.
    shape : tuple
        Image (height, width).
    focal : float
        Focal length, pixels.
    noise : SensorNoise
        Depth-noise model.

    Returns
    -------
    ndarray of bool
        Per pixel of ``cpix``: moves to the face.
    """
    h, w = shape
    out = np.zeros(len(cpix), bool)
    if len(cpix) == 0 or len(fpix) == 0:
        return out
    q = pts_all.take(cpix, axis=0).astype(np.float64)
    cand = (np.abs(plane.distance(q)) <= 2.5 * _noise_of(plane, focal, noise)) & \
        (nrm_all.take(cpix, axis=0) @ plane.normal >= np.cos(np.deg2rad(deg)))
    if not cand.any():
        return out
    ys, xs = np.divmod(np.concatenate([cpix[cand], fpix]), w)
    y0, x0 = max(ys.min() - near_px, 0), max(xs.min() - near_px, 0)
    y1, x1 = min(ys.max() + near_px + 1, h), min(xs.max() + near_px + 1, w)
    fm = np.zeros((y1 - y0, x1 - x0), np.uint8)
    fy, fx = np.divmod(fpix, w)
    fm[fy - y0, fx - x0] = 1
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * near_px + 1, 2 * near_px + 1))
    near = cv2.dilate(fm, k) > 0
    cy, cx = np.divmod(cpix[cand], w)
    out[np.flatnonzero(cand)] = near[cy - y0, cx - x0]
    return out


def _crease_band(q: np.ndarray, planes: list, focal, noise, p, share: float = 0.85,
                 own: Plane | None = None):
    """Which of its neighbouring faces' planes each point of a planar region lies on.

    A region that the normal window left between two faces (the band along their
    edge, its normals turning from one face's to the other's) fits a tilted
    compromise plane; its points lie on the faces' own planes.  When at least
    ``share`` of the points lie within ``grow_sigma`` noise sigmas of one of
    ``planes``, every point goes to the plane it is nearest to (in sigmas).  A real
    face wider than the edge band lies off its neighbours' planes beyond the band.
    The test needs a noise model that holds for the region: one whose own plane
    (``own``) fits it better than 0.6 noise sigmas (a real desk at many metres,
    where the model overstates the noise and the tolerance is centimetres) is
    left a face.

    Parameters
    ----------
    q : ndarray (N, 3)
        The region's points, metres.
    planes : list of Plane or (primitive, Plane)
        The planes of the region's larger neighbours (and the support's); a curved
        neighbour as its cylinder or sphere (surface distance) and its chord plane
        (the noise).
    focal : float
        Focal length, pixels.
    noise : SensorNoise
        Depth-noise model.
    p : SegmentParams
    share : float
        Fraction of the points that must lie on the neighbours' surfaces.
    own : Plane or None
        The region's own least-squares plane.

    Returns
    -------
    ndarray of int (N,) or None
        Index into ``planes`` per point, or None when the region is a face.
    """
    if own is not None and own.rms_m < 0.6 * _noise_of(own, focal, noise):
        return None
    q = q.astype(np.float64)
    ok = np.isfinite(q).all(axis=1)
    if ok.sum() < 3:
        return None
    tol = np.array([p.grow_sigma * _noise_of(pl[1] if isinstance(pl, tuple) else pl, focal,
                                              noise) for pl in planes])
    ratio = np.stack([_surface_distance(pl[0], q) if isinstance(pl, tuple) else
                      np.abs(pl.distance(q)) for pl in planes], axis=1) / tol
    ratio[~ok] = np.inf
    best = np.argmin(ratio, axis=1)
    near = ratio[np.arange(len(q)), best] <= 1.0
    if near[ok].mean() < share:
        return None
    return best


def _half_width_px(pix: np.ndarray, shape) -> float:
    """Radius of the largest disc inside a region given by its flat pixel indices, pixels."""
    if len(pix) == 0:
        return 0.0
    ys, xs = np.divmod(pix, shape[1])
    y0, x0 = int(ys.min()), int(xs.min())
    m = np.zeros((int(ys.max()) - y0 + 3, int(xs.max()) - x0 + 3), np.uint8)
    m[ys - y0 + 1, xs - x0 + 1] = 1
    return float(cv2.distanceTransform(m, cv2.DIST_L2, 3).max())


def _within_radius(prim, q: np.ndarray, tol_m: float, share: float = 50.0) -> bool:
    """Do most (``share`` percent) of the points ``q`` lie within a primitive's radius?

    Distances to a cylinder's axis or a sphere's centre, against 1.15 times the
    radius plus ``tol_m`` (metres).
    """
    d = np.linalg.norm(radial_m(prim, q), axis=1)
    return bool(np.percentile(d, share) <= 1.15 * prim.radius_m + tol_m)


def _curved_contact(a: Plane, a_curved: bool, b: Plane, b_curved: bool, focal, noise) -> bool:
    """Does a curved region join its continuous neighbour as one object?

    A curved region's plane is only its chord.  Two curved regions in continuous
    contact join; a curved region and a planar one join when the curved region lies
    behind the planar one's plane (a cylinder's side below its cap), not in front of
    it (a ball or a can standing before a box face, touching it in the image).
    """
    if a is None or b is None or not (a_curved or b_curved):
        return False
    if a_curved and b_curved:
        return True
    flat, curved = (b, a) if a_curved else (a, b)
    tol = 3.0 * _noise_of(flat, focal, noise) + 0.005
    return bool(flat.distance(curved.centroid_m[None])[0] <= tol)


def _surface_contact(labels, ra, rb, curved, cloud, focal, noise, ring_px: int = 3) -> bool:
    """Do a curved region and its neighbour meet on one surface, not at an occlusion?

    Where a cylinder's side meets its cap, or two pieces of one ball meet, the
    surface is continuous in depth: the curved region's pixels within ``ring_px``
    of the neighbour have the depth of the nearest neighbour pixel (median within
    3 sqrt2 noise sigmas plus three pixel footprints per pixel of separation,
    surfaces up to about 70 deg from the image plane); for two curved regions
    this holds both ways.  A ball or a can seen in front of, or behind, another
    object touches it in the image across a depth gap (a plane through a grazing
    face passes close to whatever lies behind it, so the test is on depth, not on
    the neighbour's plane).
    """
    h, w = labels.shape
    ma, mb = labels == ra, labels == rb
    ys, xs = np.nonzero(ma | mb)
    if len(ys) == 0:
        return False
    y0, y1 = max(ys.min() - ring_px, 0), min(ys.max() + ring_px + 1, h)
    x0, x1 = max(xs.min() - ring_px, 0), min(xs.max() + ring_px + 1, w)
    ma, mb = ma[y0:y1, x0:x1], mb[y0:y1, x0:x1]
    pts = cloud[y0:y1, x0:x1]
    zw = pts[..., 2]
    for m_self, m_other, r_self in ((ma, mb, ra), (mb, ma, rb)):
        if not curved[r_self]:
            continue                 # a planar side is tested through the curved one
        dist, lab = cv2.distanceTransformWithLabels((~m_other).view(np.uint8), cv2.DIST_L2, 3,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
        near = m_self & (dist <= ring_px) & np.isfinite(zw)
        if not near.any():
            return False
        zs = zw[near].astype(np.float64)
        zc = float(np.median(zs))
        sig = 3.0 * np.sqrt(2.0) * float(effective_sigma_m(zc, focal, noise))
        # nearest pixel of the other region (the labels number its pixels in scan order)
        idx = np.flatnonzero(m_other.reshape(-1))[lab[near] - 1]
        dz = np.abs(zs - zw.reshape(-1)[idx].astype(np.float64))
        if np.median(dz - (sig + 3.0 * dist[near] * zc / focal)) > 0:
            return False
    return True


def _convex_contact(a: Plane, b: Plane, focal, noise) -> bool:
    """True when each plane's centroid is not in front of the other plane (a convex edge)."""
    if a is None or b is None:
        return False
    # two faces of one convex object meet at an edge: (nearly) parallel planes that
    # touch in the image are two objects side by side, not one
    if float(a.normal @ b.normal) > np.cos(np.deg2rad(10.0)):
        return False
    tol = 3.0 * max(_noise_of(a, focal, noise), _noise_of(b, focal, noise)) + 0.005
    return bool(a.distance(b.centroid_m[None])[0] <= tol and
                b.distance(a.centroid_m[None])[0] <= tol)


def _primitives_hold(ga, gb, reg_curved, strip, primitive, points_of, reg_planes, focal,
                     noise, inside: dict | None = None) -> bool:
    """Does every primitive of one group hold the other group's planar faces?

    An object with a curved surface is one primitive (a can, a ball, a dome): every
    planar face it holds lies within the primitive's radius (:func:`_within_radius`,
    3 noise sigmas of the face's plane), as :func:`_objects`' pair test asks of the
    two regions that join.  A mixed sliver (a ball's rim with a strip of the box
    face behind it) passes that pair test on either side and would chain the ball
    to the box: the faces of the box are not within the ball's radius.  Strips
    (regions narrower than a smallest face) and curved regions without a primitive
    are not asked, nor asked of.

    Parameters
    ----------
    ga, gb : sequence of int
        The two groups' regions.
    reg_curved, strip : sequence of bool
        Per region: curved; a strip.
    primitive : callable
        ``primitive(r)`` -> the curved region's cylinder or sphere fit, or None.
    points_of : callable
        ``points_of(r)`` -> the region's points ``(N, 3)``, metres.
    reg_planes : sequence of Plane
        The regions' planes (their noise is the radius test's tolerance).
    focal : float
        Focal length, pixels.
    noise : SensorNoise
    inside : dict, optional
        Cache of answers per (curved region, planar region), filled in place.

    Returns
    -------
    bool
        True when, both ways, every planar non-strip region of one group lies within
        the radius of every fitted curved non-strip region of the other; False as
        soon as one does not.
    """
    if inside is None:
        inside = {}
    for g1, g2 in ((ga, gb), (gb, ga)):
        for rc_ in g1:
            if not reg_curved[rc_] or strip[rc_]:
                continue
            prim = primitive(rc_)
            if prim is None:
                continue
            for rf in g2:
                if reg_curved[rf] or strip[rf]:
                    continue
                if not _held_by(prim, rc_, rf, points_of, reg_planes, focal, noise, inside):
                    return False
    return True


def _held_by(prim, rc_: int, r: int, points_of, reg_planes, focal, noise, inside: dict) -> bool:
    """Does region ``r`` lie within the radius of curved region ``rc_``'s primitive ``prim``
    (:func:`_within_radius`, 3 noise sigmas of ``r``'s plane)?  The answer is kept in
    ``inside`` under ``(rc_, r)``: :func:`_objects`' pair test and :func:`_primitives_hold`
    ask the same pairs."""
    key = (rc_, r)
    if key not in inside:
        inside[key] = _within_radius(prim, points_of(r),
                                     3.0 * _noise_of(reg_planes[r], focal, noise))
    return inside[key]


def _crease_contact(labels, ra, rb, planes, cloud, focal, noise, ring_px: int = 3,
                    pix=None) -> bool:
    """Do two planar regions meet on their planes' intersection (a crease)?

    The pixels of each region within ``ring_px`` of the other must lie on the other's
    plane (median distance within 3 noise sigmas plus the ring's footprint).  Where
    one object only occludes another, the pixels on either side of the contact are
    a depth gap apart.
    """
    h, w = labels.shape
    if pix is None:
        ys, xs = np.nonzero((labels == ra) | (labels == rb))
    else:                                   # the two regions' pixels (flat indices)
        ys, xs = np.divmod(np.concatenate(pix), w)
    y0, y1 = max(ys.min() - ring_px, 0), min(ys.max() + ring_px + 1, h)
    x0, x1 = max(xs.min() - ring_px, 0), min(xs.max() + ring_px + 1, w)
    lw = labels[y0:y1, x0:x1]
    ma, mb = lw == ra, lw == rb
    k = np.ones((2 * ring_px + 1, 2 * ring_px + 1), np.uint8)
    pts = cloud[y0:y1, x0:x1]
    for m_self, m_other, own, other in ((mb, ma, planes[rb], planes[ra]),
                                        (ma, mb, planes[ra], planes[rb])):
        near = (cv2.dilate(m_other.astype(np.uint8), k) > 0) & m_self
        if not near.any():
            return False
        q = pts[near].astype(np.float64)
        zc = float(np.median(q[:, 2]))
        # the ring's footprint on its own surface: a pixel spans z/f across the line
        # of sight, stretched by 1/cos(incidence) on a face seen obliquely (at most
        # 3x: 70 deg, beyond which the face is all edge band)
        ray = own.centroid_m / max(float(np.linalg.norm(own.centroid_m)), 1e-9)
        stretch = 1.0 / max(abs(float(own.normal @ ray)), 1.0 / 3.0)
        tol = 3.0 * _noise_of(other, focal, noise) + 2 * ring_px * stretch * zc / focal
        if np.median(np.abs(q @ other.normal + other.offset_m)) > tol:
            return False
    return True


def _rests_on_support(group, labels, reg_planes, is_support, support: Plane, cloud,
                      focal, noise, spheres=None) -> bool:
    """Is a group of regions an object on the support rather than background?

    It must reach down to the support plane (its lowest points within 10 cm plus
    0.3 times its height plus 5 noise sigmas, or the bottom of one of its fitted
    spheres, ``spheres()`` -> list of :class:`SphereFit`, on the support within
    :func:`_sphere_on_support`'s bound: a big ball seen from above, or with its
    lower half behind a nearer object, shows only points far above the support),
    and either the support is visible
    behind it (beyond the object's far image boundary, in the image direction of
    the support normal, some support pixels show through) or it lies wholly
    inside the image.  Walls and cabinets that rise from the floor's far edge and
    run out of the image have no floor behind them; clutter far away does not
    touch the support.
    """
    h, w = labels.shape
    grp = np.asarray(list(group), np.int64)
    tab = np.zeros(max(int(labels.max()), int(grp.max(initial=0))) + 2, bool)
    tab[grp] = True
    tab[-1] = False
    m = _lookup(tab, labels)                         # np.isin(labels, group)
    flat = np.flatnonzero(m)
    if len(flat) == 0:
        return False
    ys, xs = np.divmod(flat, w)
    pts = cloud.reshape(-1, 3).take(flat, axis=0).astype(np.float64)
    d = pts @ support.normal + support.offset_m
    zc = float(np.median(pts[:, 2]))
    lo, hi = np.percentile(d, [2, 98])
    # The lowest visible point of a convex object on the support lies up to about a
    # third of its height above it (a sphere seen from above); plus noise and dropouts.
    contact = 0.10 + 0.3 * max(hi - lo, 0.0) + 5.0 * effective_sigma_m(zc, focal, noise)
    nxy = np.asarray(support.normal[:2], float)
    if lo > contact and not (np.linalg.norm(nxy) >= 0.2 and
                             _occluded_below(m, ys, xs, cloud, labels, is_support, nxy, zc,
                                             focal, noise)) and \
            not (spheres is not None and any(_sphere_on_support(sp, support, focal, noise)
                                             for sp in spheres())):
        return False
    if np.linalg.norm(nxy) < 0.2:  # looking straight down: the support surrounds everything
        return True
    step = nxy / np.linalg.norm(nxy)
    reach = int(np.clip(0.08 * focal / max(zc, 0.1), 6, 60))
    y0, y1 = max(ys.min() - reach, 0), min(ys.max() + reach + 1, h)
    x0, x1 = max(xs.min() - reach, 0), min(xs.max() + reach + 1, w)
    mm = m[y0:y1, x0:x1]
    # np.isin(labels, support regions) as one table lookup: labels beyond is_support
    # and -1 (the table's last entry, past every label) read False
    sup_tab = np.zeros(max(int(labels.max()) + 2, len(is_support) + 1), bool)
    sup_tab[:len(is_support)] = is_support
    sup = _lookup(sup_tab, labels[y0:y1, x0:x1])
    # the mask shifted by every (dy, dx) = round(k step), k = 2, 4, ... reach, and ORed:
    # one dilation whose kernel holds those offsets (pixels shifted past the box drop
    # out, as the zero border of the dilation makes them)
    behind = _shifted_union(mm, [(int(round(k * step[1])), int(round(k * step[0])))
                                 for k in range(2, reach + 1, 2)])
    behind &= ~mm
    nb = int(behind.sum())
    if nb > 0 and float((behind & sup).sum()) >= 0.15 * nb:
        return True
    # No support behind it: background (a wall, a cabinet) when it runs out of the
    # image; an object in front of other furniture when it lies wholly inside.
    # the sensor's frame: the image minus the thin invalid bands at its edges (a Kinect
    # v1 depth image has stripes of 8-32 px without depth); wide empty areas (beyond the
    # table) are scene, not frame
    vr = np.flatnonzero(np.isfinite(cloud[:, ::8, 2]).any(axis=1))
    vc = np.flatnonzero(np.isfinite(cloud[::8, :, 2]).any(axis=0))
    band = 40
    top = vr[0] if vr[0] <= band else 0
    bottom = vr[-1] if vr[-1] >= h - 1 - band else h - 1
    left = vc[0] if vc[0] <= band else 0
    right = vc[-1] if vc[-1] >= w - 1 - band else w - 1
    margin = 3
    return not (ys.min() < top + margin or xs.min() < left + margin
                or ys.max() > bottom - margin or xs.max() > right - margin)


def _shifted_union(mask: np.ndarray, shifts: list) -> np.ndarray:
    """The OR of ``mask`` shifted by each of ``shifts``.

    One ``cv2.dilate`` whose kernel, cropped to the shifts, holds a 1 at each
    ``(-dy, -dx)`` from its anchor: the same booleans as ORing the shifted slices one
    by one, in half the time for a few dozen shifts.

    Parameters
    ----------
    mask : ndarray (H, W) bool
    shifts : list of (int, int)
        ``(dy, dx)`` in pixels (rows, columns).

    Returns
    -------
    ndarray (H, W) bool
        ``out[y, x]`` is True when ``mask[y - dy, x - dx]`` is for some shift with that
        pixel inside the image (nothing wraps around; pixels shifted past the border
        drop out).
    """
    if not shifts:
        return np.zeros_like(mask)
    ys = [-dy for dy, _ in shifts] + [0]
    xs = [-dx for _, dx in shifts] + [0]
    y0, x0 = min(ys), min(xs)
    ker = np.zeros((max(ys) - y0 + 1, max(xs) - x0 + 1), np.uint8)
    for dy, dx in shifts:
        ker[-dy - y0, -dx - x0] = 1
    out = cv2.dilate(np.ascontiguousarray(mask).view(np.uint8), ker, anchor=(-x0, -y0),
                     borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return out.view(bool)


def _mostly_support(q: np.ndarray, support: Plane, focal, noise, share: float = 0.5) -> bool:
    """Do at least ``share`` of the points ``q`` (N, 3) lie on the support plane?

    On the plane: within 3 noise sigmas plus half a pixel footprint at each
    point's depth.  A region of edge-band pixels around an object's foot, most of
    them table, fits a plane that leans off the table (its centroid clears the
    support by a centimetre) and would become an object of its own; an object's
    own faces have only their lowest rim on the support.
    """
    q = np.asarray(q)
    d = np.abs(support.distance(q))                 # NaN where a coordinate is
    fin = np.isfinite(d)
    n = int(np.count_nonzero(fin))
    if n == 0:
        return False
    zz = np.maximum(q[:, 2].astype(np.float64), 0.1)
    # beyond the sensor's z0 the bound grows with the depth: at most its value at the
    # region's largest depth, so a region with too few points even within that is
    # decided without the per-point bound (the same answer)
    z0 = getattr(noise, "z0_m", None)
    zf = zz[fin] if n < len(d) else zz
    zmin, zmax = float(zf.min()), float(zf.max())
    if z0 is not None and zmin >= z0:
        hi = _support_tol_m(zmax, focal, noise)
        if np.count_nonzero(d <= hi) < share * n:
            return False
    near = d <= _support_tol_m(zz, focal, noise)
    return bool(np.count_nonzero(near) >= share * n)


def _sphere_on_support(sphere, support: Plane, focal, noise) -> bool:
    """Does a fitted sphere touch the support plane (its bottom within 1 cm + 3 sigmas of it)?

    The bottom is the centre's distance from the plane minus the radius; the bound
    is 1 cm plus 3 times the fit's radius sigma plus 5 noise sigmas at the centre's
    depth (balls resting on the table fit to within 3 mm of it on tuning scenes; a
    sphere fitted to a few shards of a small ball can be off by centimetres).
    """
    r_sig = float(sphere.radius_sigma_m) if np.isfinite(sphere.radius_sigma_m) else 0.0
    tol = 0.01 + 3.0 * r_sig + 5.0 * effective_sigma_m(max(float(sphere.center_m[2]), 0.1),
                                                        focal, noise)
    bottom = float(support.distance(sphere.center_m[None])[0]) - float(sphere.radius_m)
    return abs(bottom) <= tol


def _occluded_below(m, ys, xs, cloud, labels, is_support, nxy, zc, focal, noise) -> bool:
    """Is the part of a region towards the support hidden by something nearer?

    The pixels just beyond the region's boundary on the support's side (image
    direction ``-nxy``, 2-8 cm at the region's depth) are mostly valid and nearer
    than the region by more than 3 sqrt2 noise sigmas and not the support (which
    also comes nearer below an object): an object standing behind another one,
    whose contact with the support is out of sight.
    """
    h, w = m.shape
    step = -np.asarray(nxy, float) / np.linalg.norm(nxy)
    px_m = focal / max(zc, 0.1)
    k0, k1 = max(2, int(round(0.02 * px_m))), max(3, int(round(0.08 * px_m)))
    y0, y1 = max(ys.min() - k1, 0), min(ys.max() + k1 + 1, h)
    x0, x1 = max(xs.min() - k1, 0), min(xs.max() + k1 + 1, w)
    mm = m[y0:y1, x0:x1]
    hh, ww = mm.shape
    band = np.zeros_like(mm)
    for k in range(k0, k1 + 1, max(1, (k1 - k0) // 6)):
        dy, dx = int(round(k * step[1])), int(round(k * step[0]))
        sy0, sy1 = max(0, -dy), min(hh, hh - dy)
        sx0, sx1 = max(0, -dx), min(ww, ww - dx)
        if sy1 > sy0 and sx1 > sx0:
            band[sy0 + dy:sy1 + dy, sx0 + dx:sx1 + dx] |= mm[sy0:sy1, sx0:sx1]
    band &= ~mm
    lab = labels[y0:y1, x0:x1]
    sup = (lab >= 0) & is_support[np.maximum(lab, 0)]
    zw = cloud[y0:y1, x0:x1, 2]
    ok = band & np.isfinite(zw)
    if ok.sum() < 10:
        return False
    thr = 3.0 * np.sqrt(2.0) * effective_sigma_m(zc, focal, noise)
    near = ok & ~sup & (zw < zc - thr)
    return bool(near.sum() >= 0.5 * ok.sum())


def _call_translations(fn, objects, pending, noise, intrinsics):
    """The objects with their faces' translations: ``fn``
    (:func:`perception.fio.faces_translations`) of the ``pending`` faces (object index,
    face index, points, plane, outline, depth), all at once; none for a face where they
    cannot be found (``errors="empty"``: a face's :class:`WreathError` leaves only that
    face without translations)."""
    trs = fn([q[2:] for q in pending], noise=noise, intrinsics=intrinsics, errors="empty")
    objects = list(objects)
    by_object: dict = {}
    for (oi, fi, *_), t in zip(pending, trs):
        by_object.setdefault(oi, {})[fi] = tuple(t)
    for oi, new in by_object.items():
        faces = tuple(replace(f, translations=new[i]) if i in new else f
                      for i, f in enumerate(objects[oi].faces))
        objects[oi] = replace(objects[oi], faces=faces)
    return objects
