"""Depth-image segmentation: support plane, objects, planar faces and curved segments.

The stages (the paper's §IV, Figs. 3-7), each vectorised over the image:

1. normals of the organized cloud (:mod:`perception.normals`);
2. raw edges: Ückermann normal edges and depth jumps (:mod:`perception.edges`);
3. normal clusters, k from the data (:mod:`perception.cluster`), and the clean
   edge map recomputed on the cluster-mean normals;
4. segments: connected components of each cluster minus the edges, a
   least-squares plane per segment, grown into the edge bands by the
   point-to-plane distance (noise model), merged where coplanar and joined
   where two segments meet without a normal edge (a smooth, curved surface);
   groups whose plane residual is far above the noise are curved segments;
5. the support: the large plane that has the other segments on its camera
   side and faces most upwards (image -y) of those;
6. objects: connected groups of the remaining segments above the support;
   faces with completeness flags (image border, holes in the face, nearer
   occluders along the boundary), outlines (:func:`perception.fep.outline_face`),
   translations (:mod:`perception.fio`, when present), intersection lines
   (:mod:`perception.lines`) and fits of the curved segments
   (:func:`perception.ransac.fit_curved`, when present).

The stages live in their own modules: :mod:`perception.growth` (step 4's segments
and their growth), :mod:`perception.adjacency` (which segments touch),
:mod:`perception.merge` (faces and curved surfaces), :mod:`perception.objects`
(steps 5 and 6) and :mod:`perception.completeness` (the faces' flags), over the
region statistics of :mod:`perception.regions`; this module runs them.

Every threshold comes from the sensor noise model at the depth of the pixels
involved and from the point spacing ``z / f``; :class:`SegmentParams` holds the
few dimensionless factors and the paper's constants (tau = 0.85, 20 mm lines).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, fields

import cv2
import numpy as np

from .adjacency import _adjacency
from .camera import KINECT_V1, Intrinsics
from .cluster import _cluster_normals, mode_filter_bytes
from .edges import _lookup, depth_edges, label_edges, normal_edges, remove_specks
from .errors import ParameterError
from .features import Segmentation
from .growth import (_grow, _kept_components, _leftovers, _mask_label_runs, _planes_from,
                     _settle_bands, _split_necks)
from .merge import _curved_join, _merge
from .normals import _normals_channels
from .objects import _find_support, _objects
from .planes import plane_from_moments
from .regions import _NOISE_CACHE, _coplanar, _depth_median, _maybe_parallel, _moments, _scaled_noise
from .sensor import KINECT_V1_NOISE, SensorNoise


__all__ = ["SegmentParams", "segment_depth"]


@dataclass(frozen=True)
class SegmentParams:
    """Parameters of :func:`segment_depth` (dimensionless factors and the paper's constants).

    Attributes
    ----------
    tau : float
        Ückermann edge threshold on the mean normal dot product (paper 0.85).
    edge_steps : int
        Neighbours per direction in the edge score (paper 3).
    prefilter : int
        Median kernel on the depth before the normals (0 = off, 3, 5).
    normal_target_deg : float
        Per-pixel normal noise aimed for when the normal scale is chosen.
    jump_sigma : float
        Depth jumps must exceed this many noise sigmas (plus the slope allowance).
    max_clusters : int
        Upper bound of k in the normal clustering.
    min_face_m : float
        Side of the smallest square patch kept as a segment, metres (converted to
        pixels with the segment's depth).
    grow_sigma : float
        Pixels within this many noise sigmas of a neighbouring segment's plane join it.
    curved_factor : float
        A segment whose plane RMS exceeds this times the noise is curved.
    smooth_fraction : float
        Two segments whose shared boundary has fewer raw normal edges than this
        fraction are one smooth surface.
    coplanar_deg : float or None
        Adjacent segments whose normals differ less are merged if the merged plane
        fits; None: the clustering's split bound.
    line_radius_m : float
        Radius of the cylinder around an intersection line that collects edge
        points (paper 20 mm).
    support_min_fraction : float
        The support holds at least this fraction of the valid pixels.
    outlines : bool
        Compute face outlines (FEP) and translations.
    seed : int
        Seeds the k-means.
    """

    tau: float = 0.85
    edge_steps: int = 3
    prefilter: int = 5
    normal_target_deg: float = 6.0
    jump_sigma: float = 3.0
    max_clusters: int = 24
    min_face_m: float = 0.02
    grow_sigma: float = 3.0
    curved_factor: float = 2.5
    smooth_fraction: float = 0.75
    coplanar_deg: float | None = None
    line_radius_m: float = 0.02
    support_min_fraction: float = 0.05
    outlines: bool = True
    seed: int = 0

    def __post_init__(self):
        checks = [
            ("tau", -1.0 < self.tau < 1.0, "in (-1, 1)"),
            ("edge_steps", 1 <= self.edge_steps <= 3, "in [1, 3]"),
            ("prefilter", self.prefilter in (0, 1, 3, 5), "one of 0, 1, 3, 5"),
            ("normal_target_deg", 0.5 <= self.normal_target_deg <= 30, "in [0.5, 30]"),
            ("jump_sigma", self.jump_sigma > 0, "> 0"),
            ("max_clusters", 1 <= self.max_clusters <= 64, "in [1, 64]"),
            ("min_face_m", 0.0 < self.min_face_m < 1.0, "in (0, 1) m"),
            ("grow_sigma", self.grow_sigma >= 0, ">= 0"),
            ("curved_factor", self.curved_factor > 0, "> 0"),
            ("smooth_fraction", 0.0 <= self.smooth_fraction <= 1.0, "in [0, 1]"),
            ("coplanar_deg", self.coplanar_deg is None or 0 < self.coplanar_deg < 45, "in (0, 45)"),
            ("line_radius_m", self.line_radius_m > 0, "> 0 m"),
            ("support_min_fraction", 0.0 < self.support_min_fraction < 1.0, "in (0, 1)"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ParameterError(f"segmentation parameter {name} must be {allowed}, "
                                     f"got {getattr(self, name)!r}")

    @classmethod
    def from_any(cls, params) -> "SegmentParams":
        """Accept None (defaults), a :class:`SegmentParams` or a dict of its fields."""
        if params is None:
            return cls()
        if isinstance(params, cls):
            return params
        if isinstance(params, dict):
            known = {f.name for f in fields(cls)}
            bad = sorted(set(params) - known)
            if bad:
                raise ParameterError(f"unknown segmentation parameter(s) {bad}; "
                                     f"known: {sorted(known)}")
            return cls(**params)
        raise ParameterError(f"params must be None, a dict or SegmentParams, "
                             f"got {type(params).__name__}")


#: Clock of the per-stage ``timings_ms`` of :func:`segment_depth` (wall time; the
#: benchmark swaps in ``time.process_time`` for CPU milliseconds per stage).
_STAGE_CLOCK = time.perf_counter


def _edge_stride(ninfo) -> int:
    """Pixels between the edge score's neighbours for normals of :class:`NormalInfo` ``ninfo``.

    Normals are box-averaged over (2 r + w - 1) px across a crease: neighbours 1/3 of
    that apart reach past the transition, as the paper's raw neighbours do.
    """
    return max(1, int(round((2 * ninfo.radius_px + ninfo.window_px - 1) / 3.0)))


def _empty(shape, maps, timings) -> Segmentation:
    """The segmentation of a scan with nothing to segment: no support, no objects."""
    return Segmentation(support=None, objects=(), shape=shape, maps=maps, timings_ms=timings)


def segment_depth(cloud_hw3: np.ndarray, intrinsics: Intrinsics | None = None,
                  noise: SensorNoise = KINECT_V1_NOISE, params=None) -> Segmentation:
    """Segment an organized cloud into the support plane and objects with faces.

    Parameters
    ----------
    cloud_hw3 : ndarray (H, W, 3)
        Organized points in metres, camera frame, NaN where missing (a depth
        image back-projected by :func:`perception.camera.cloud_from_depth`, or an
        organized PCD).
    intrinsics : Intrinsics or None
        Camera intrinsics (the focal length sets the point spacing); None uses
        Kinect v1 defaults for the image size.
    noise : SensorNoise
        Sensor model behind every threshold.
    params : SegmentParams, dict or None

    Returns
    -------
    Segmentation
        ``support`` (Plane or None), ``objects`` (ObjectSegment with Face and
        CurvedSegment records; face and curved ids are unique over the scan),
        ``maps`` with the per-pixel images ``depth``, ``normals``, ``edges``
        (raw), ``edges_normal``, ``edges_depth``, ``clusters``,
        ``edges_clustered``, ``segments`` (before merging), ``labels`` (final
        region per pixel), ``face_ids`` (face/curved id per pixel), ``objects``
        (object id per pixel), ``support`` (bool), and ``lines`` ... and
        ``timings_ms`` per stage.

    Raises
    ------
    ParameterError
        For a cloud that is not (H, W, 3) or bad parameters.
    """
    p = SegmentParams.from_any(params)
    _NOISE_CACHE.clear()
    cloud = np.asarray(cloud_hw3, dtype=np.float32)
    if cloud.ndim != 3 or cloud.shape[2] != 3:
        raise ParameterError(f"segment_depth needs an organized (H, W, 3) cloud, got shape "
                             f"{cloud.shape}")
    h, w = cloud.shape[:2]
    if intrinsics is None:
        intrinsics = KINECT_V1.with_size(w, h) if (w, h) != (640, 480) else KINECT_V1
    focal = float(intrinsics.fx)
    timings: dict = {}
    clock = _STAGE_CLOCK
    t_all = clock()
    t0 = t_all

    def lap(name):
        nonlocal t0
        t = clock()
        timings[name] = round((t - t0) * 1000.0, 3)
        t0 = t

    # One de-interleaving copy gives the contiguous channels for the validity test (a
    # per-channel isfinite, much cheaper than np.isfinite(cloud).all(axis=2) on the
    # interleaved cloud, with the same result) and for the normals and moments below
    # (cv2.mixChannels: the same bits as a transpose copy, in a third of its time).
    xyz, zvalid, valid, z = _channels_and_validity(cloud)
    maps: dict = {"depth": z}
    n_valid = int(np.count_nonzero(valid))
    min_px_global = 30
    if n_valid < min_px_global:
        maps.update(_blank_maps(h, w))
        timings["total"] = round((clock() - t_all) * 1000.0, 3)
        return _empty((h, w), maps, timings)
    chans = tuple(np.ascontiguousarray(a).reshape(-1) for a in xyz)

    # 1. normals ---------------------------------------------------------------------------
    # the depth channel and its validity are shared with the normals, and their
    # contiguous x, y, z channels come back with them (clustering and adjacency use them)
    normals, ninfo, nchans = _normals_channels(cloud, intrinsics, noise, p.prefilter, None,
                                               None, p.normal_target_deg, z=xyz[2],
                                               valid=zvalid)
    if nchans is None:
        nchans = tuple(np.ascontiguousarray(a) for a in cv2.split(normals))
    nvalid = np.isfinite(nchans[0])
    maps["normals"] = normals
    # The scan's depth median (the edge stage and the holes of the object stage take it):
    # the normals took the median of the same depths (every 4th row and column, where
    # the depth is valid); when no pixel with a depth lacks x or y there, it is
    # _depth_median's value (the same partition of the same values).
    sv = valid[::4, ::4]
    if np.array_equal(sv, zvalid[::4, ::4]) and np.count_nonzero(sv) >= 100:
        zmed = ninfo.depth_m
    else:
        zmed = _depth_median(z)
    lap("normals")

    # 2. raw edges -------------------------------------------------------------------------
    stride = _edge_stride(ninfo)
    e_norm = normal_edges(normals, p.tau, p.edge_steps, stride=stride, channels=nchans)
    # A crease of the smallest face draws a band min_face long and 2 steps wide.
    speck_px = 0.5 * (p.min_face_m * focal / max(zmed, 0.1)) * 2 * p.edge_steps * stride
    e_norm = remove_specks(e_norm, speck_px)
    # z is NaN exactly where it is not valid (set above): every missing pixel is NaN
    e_depth = depth_edges(z, focal, noise, p.jump_sigma, valid=valid, nan_only=True)
    e_raw = e_norm | e_depth
    maps["edges"] = e_raw
    maps["edges_normal"] = e_norm
    maps["edges_depth"] = e_depth
    lap("edges")

    # 3. clusters and clean edges ----------------------------------------------------------
    no_edge = ~e_raw
    learn = nvalid & no_edge          # the clusters' samples; the components' seeds below
    # the labels also as bytes (-1 is 255) when the cluster table and the mode filter made
    # them: the filter, the clean edges and the cuts below read them (the same decisions)
    clusters, lab8 = _cluster_normals(normals, learn, noise_deg=None,
                                      max_k=p.max_clusters, seed=p.seed, channels=nchans,
                                      have=nvalid)
    clab, clab8 = mode_filter_bytes(clusters.labels, len(clusters.centers), 5, mask=no_edge,
                                    labels_u8=lab8)
    maps["clusters"] = clab
    e_clean = label_edges(clab, clusters.centers, p.tau, p.edge_steps, labels_u8=clab8) | e_depth
    maps["edges_clustered"] = e_clean
    lap("clusters")

    # 4a. connected components within each cluster minus the edges --------------------------
    # seeds: learnt pixels off the clean edges whose cluster is that of their left and
    # upper neighbours (a change of cluster cuts the components)
    cl = clab if clab8 is None else clab8          # bytes: one-to-one with the labels
    seeds = np.empty(cl.shape, bool)
    seeds[:, 0] = True
    np.equal(cl[:, 1:], cl[:, :-1], out=seeds[:, 1:])
    seeds[1:] &= cl[1:] == cl[:-1]
    seeds &= learn > e_clean                       # learn and not e_clean
    ncc, cc = cv2.connectedComponents(seeds.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    runs = _mask_label_runs(seeds, cc)
    # components of a smallest face's pixels at their mean depth (seed pixels all valid:
    # no NaN depth; else every mean is taken), cut at necks narrower than the normals' disc
    finite = np.count_nonzero(seeds > valid) == 0
    ncc, cc, runs = _split_necks(seeds, cc, ncc, runs, ninfo.radius_px, z.reshape(-1),
                                 p.min_face_m * focal, finite, xyz=chans)
    keep = _kept_components(runs, z.reshape(-1), ncc, p.min_face_m * focal, finite)
    remap = np.full(max(ncc, 1), -1, np.int32)
    remap[1:][keep] = np.arange(int(keep.sum()))
    # the segments run by run (one repeat: cheaper than a lookup of every pixel)
    seg = np.repeat(remap[runs[1]], runs[2]).reshape(h, w)
    nseg = int(keep.sum())
    lap("components")
    if nseg == 0:
        maps.update(_blank_maps(h, w, keep_keys=maps))
        timings["total"] = round((clock() - t_all) * 1000.0, 3)
        return _empty((h, w), maps, timings)
    maps["segments"] = seg      # never written in place below (growth makes new arrays)

    # 4b. planes, growth into the edge bands -------------------------------------------------
    cnt, s1, s2 = _moments(seg.reshape(-1), chans, nseg, step=3)
    planes = _planes_from(cnt, s1, s2, range(nseg))
    # The noise the data really has: the largest seed segments (edge-free interiors of
    # the support and big faces) are planar, so their RMS against the model's
    # prediction scales the model for growth and the flat-or-curved decisions
    # (noise-free synthetic scans: 0.35, the floor; noisier real sensors: > 1).
    noise = _scaled_noise(noise, planes, cnt, focal)
    grow_px = int(stride * p.edge_steps + ninfo.radius_px + ninfo.window_px // 2 + 2)
    # the unlabelled valid pixels, as one list that every step below shortens (each
    # labels some of them): no step finds them again by a pass over the image
    free_idx = np.flatnonzero(valid & (seg < 0))
    seeds_seg, band_idx = seg, free_idx
    seg = _grow(seg, planes, cloud, focal, noise, p.grow_sigma, grow_px, normals, free_idx)
    free_idx = free_idx[seg.reshape(-1)[free_idx] < 0]
    # Leftovers: connected unlabelled pixels (narrow faces at grazing incidence, whose
    # normals are all edge band) that a plane explains become segments of their own.
    # (Once growth has made a new image, the steps below write into it.)
    e_jump = remove_specks(e_depth, speck_px)
    seg, nseg, new_planes = _leftovers(seg, nseg, ~e_jump, chans, focal, noise, p, free_idx,
                                       inplace=seg is not seeds_seg, steps=e_depth)
    free_idx = free_idx[seg.reshape(-1)[free_idx] < 0]
    planes = list(planes) + new_planes
    seg = _grow(seg, planes, cloud, focal, noise, p.grow_sigma, grow_px, normals, free_idx,
                inplace=seg is not seeds_seg)
    seg, nseg = _settle_bands(seg, band_idx, planes, cloud, focal, noise, p.grow_sigma,
                              grow_px, nseg - len(new_planes), normals,
                              inplace=seg is not seeds_seg, min_face_m=p.min_face_m)
    cnt, s1, s2 = _moments(seg.reshape(-1), chans, nseg)
    planes = _planes_from(cnt, s1, s2, range(nseg))
    lap("grow")

    # 4c. adjacency, merging of coplanar and smoothly joined segments ------------------------
    pairs = _adjacency(seg, chans, nchans, e_norm, focal, noise, grow_px, counts=cnt)
    coplanar_deg = p.coplanar_deg if p.coplanar_deg is not None else clusters.bound_deg
    regions, region_of, reg_planes, reg_curved, reg_moments = _merge(
        seg, nseg, cnt, s1, s2, planes, pairs, coplanar_deg, p, focal, noise)
    # one table lookup; index -1 (unlabelled) reads the appended -1
    labels = _lookup(np.append(region_of, -1).astype(np.int32), seg)
    maps["labels"] = labels
    lap("merge")

    # 5. support ---------------------------------------------------------------------------
    nreg = len(regions)
    rcnt = reg_moments[0]
    support_idx = _find_support(reg_planes, reg_curved, rcnt, n_valid, p, focal, noise,
                                coplanar_deg)
    support_plane = None
    is_support = np.zeros(nreg, bool)
    if support_idx is not None:
        sp = reg_planes[support_idx]
        near = _maybe_parallel(np.array([pl.normal if pl is not None else (np.nan,) * 3
                                         for pl in reg_planes]), sp.normal, coplanar_deg)
        for r in range(nreg):
            pl = reg_planes[r]
            if reg_curved[r] or pl is None:
                continue
            if r == support_idx or (near[r] and
                                    _coplanar(sp, pl, coplanar_deg, focal, noise, p)):
                is_support[r] = True
        tot = (rcnt[is_support].sum(), reg_moments[1][is_support].sum(0),
               reg_moments[2][is_support].sum(0))
        support_plane = plane_from_moments(int(tot[0]), tot[1], tot[2])
    # 5b. curved surfaces split into flat shards join where one cylinder or sphere fits
    labels, region_of, reg_planes, reg_curved, reg_moments, label_index = _curved_join(
        labels, region_of, reg_planes, reg_curved, reg_moments, is_support, pairs, cloud,
        normals, focal, noise, p, grow_px, seg=seg, support=support_plane)
    is_support = np.concatenate([is_support, np.zeros(len(reg_planes) - nreg, bool)])
    rcnt = reg_moments[0]
    maps["labels"] = labels
    support_mask = _lookup(np.append(is_support, False), labels)  # -1 reads False
    maps["support"] = support_mask
    lap("support")

    # 6. objects ---------------------------------------------------------------------------
    objects, face_ids, object_ids, lines_map = _objects(
        labels, regions, reg_planes, reg_curved, rcnt, is_support, support_plane, pairs,
        region_of, cloud, z, valid, normals, e_raw, focal, intrinsics, noise, p, timings,
        depth_median_m=zmed, label_index=label_index, clock=clock)
    maps["face_ids"] = face_ids
    maps["objects"] = object_ids
    maps["lines"] = lines_map
    lap("objects")
    timings["total"] = round((clock() - t_all) * 1000.0, 3)
    return Segmentation(support=support_plane, objects=tuple(objects), shape=(h, w), maps=maps,
                        timings_ms=timings)


def _channels_and_validity(cloud: np.ndarray):
    """The contiguous channels of an organized cloud and its validity, in row strips.

    The same arrays as ``xyz = _channels_of(cloud)``, ``zvalid = isfinite(z) & (z > 0)``
    (the normals' validity, depth only), ``valid = zvalid & isfinite(x) & isfinite(y)``
    and the depth with NaN where not ``valid``, every one a per-pixel function of
    the pixel's point: each strip of about :data:`_PROLOGUE_STRIP_PX` pixels is split
    and tested while its channels are in the L2 cache.

    Parameters
    ----------
    cloud : ndarray (H, W, 3) float32
        Organized cloud, camera coordinates in metres (NaN, infinite or a depth
        ``<= 0`` where the sensor gave none).

    Returns
    -------
    xyz : tuple of 3 ndarray (H, W) float32
        The x, y and z channels, metres: views of one (3, H, W) block.
    zvalid : ndarray (H, W) bool
        A finite, positive depth.
    valid : ndarray (H, W) bool
        ``zvalid`` and finite x and y.
    z : ndarray (H, W) float32
        The depth channel, metres, NaN where not ``valid`` (a new array).
    """
    h, w = cloud.shape[:2]
    out = np.empty((3, h, w), np.float32)
    zvalid = np.empty((h, w), bool)
    valid = np.empty((h, w), bool)
    zn = np.empty((h, w), np.float32)
    if h and w:
        src = np.ascontiguousarray(cloud)
        rows = max(1, _PROLOGUE_STRIP_PX // w)
        tmp = np.empty((min(rows, h), w), bool)
        for a in range(0, h, rows):
            b = min(a + rows, h)
            x, y, zz = out[0, a:b], out[1, a:b], out[2, a:b]
            cv2.mixChannels([src[a:b]], [x, y, zz], [0, 0, 1, 1, 2, 2])
            zv, v, t = zvalid[a:b], valid[a:b], tmp[:b - a]
            np.isfinite(zz, out=zv)
            np.greater(zz, 0, out=t)
            zv &= t
            np.isfinite(x, out=t)
            np.logical_and(zv, t, out=v)
            np.isfinite(y, out=t)
            v &= t
            zs = zn[a:b]
            zs.fill(np.nan)
            cv2.copyTo(zz, v.view(np.uint8), zs)
    return (out[0], out[1], out[2]), zvalid, valid, zn


#: Pixels per row strip of :func:`_channels_and_validity`.
_PROLOGUE_STRIP_PX = 32768


def _channels_of(cloud: np.ndarray) -> np.ndarray:
    """The x, y, z channels of an organized cloud as one contiguous array.

    Parameters
    ----------
    cloud : ndarray (H, W, 3) float32
        Points, metres.

    Returns
    -------
    ndarray (3, H, W) float32
        ``out[c]`` is channel c, bit for bit (NaN payloads included).
    """
    h, w = cloud.shape[:2]
    out = np.empty((3, h, w), np.float32)
    if h and w:
        cv2.mixChannels([np.ascontiguousarray(cloud)], [out[0], out[1], out[2]],
                        [0, 0, 1, 1, 2, 2])
    return out


def _blank_maps(h, w, keep_keys=None) -> dict:
    """Empty (H, W) maps of every kind a Segmentation carries (NaN normals, False
    masks, -1 labels), except the keys in ``keep_keys``."""
    out = {}
    for k in ("normals",):
        if keep_keys is None or k not in keep_keys:
            out[k] = np.full((h, w, 3), np.nan, np.float32)
    for k in ("edges", "edges_normal", "edges_depth", "edges_clustered", "support", "lines"):
        if keep_keys is None or k not in keep_keys:
            out[k] = np.zeros((h, w), bool)
    for k in ("clusters", "segments", "labels", "face_ids", "objects"):
        if keep_keys is None or k not in keep_keys:
            out[k] = np.full((h, w), -1, np.int32)
    return out
