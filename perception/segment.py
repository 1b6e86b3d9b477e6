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

Every threshold comes from the sensor noise model at the depth of the pixels
involved and from the point spacing ``z / f``; :class:`SegmentParams` holds the
few dimensionless factors and the paper's constants (tau = 0.85, 20 mm lines).
"""
from __future__ import annotations

import importlib
import time
from dataclasses import dataclass, fields, replace

import cv2
import numpy as np

from .camera import KINECT_V1, Intrinsics, viewing_rays
from .cluster import _median_finite as _median_1d
from .cluster import _cluster_normals, mode_filter_bytes
from .edges import (_cc_labels, _cc_stats, _lookup, _valid_box, depth_edges, label_edges,
                    normal_edges, remove_specks)
from .errors import ParameterError, WreathError
from .features import CurvedSegment, Face, ObjectSegment, Plane, Segmentation, radial_m
from .normals import _normals_channels, effective_sigma_m
from .planes import fit_plane, plane_from_moments, planes_from_moments
from .sensor import (KINECT_V1_NOISE, SensorNoise, _effective_sigmas_scalar,
                     _sigma_lateral_px_scalar)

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


# ============================================================================ helpers
class _UnionFind:
    def __init__(self, n: int):
        self.p = np.arange(n)

    def find(self, a: int) -> int:
        p = self.p
        while p[a] != a:
            p[a] = p[p[a]]
            a = p[a]
        return int(a)

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.p[max(ra, rb)] = min(ra, rb)

    def roots(self) -> np.ndarray:
        return np.array([self.find(i) for i in range(len(self.p))], dtype=np.int64)


def _moments(labels_flat: np.ndarray, chans: tuple, k: int, step: int = 1):
    """Count, sums and sums of outer products of the points of each label (>= 0).

    ``chans`` are the contiguous flat x, y, z channels of the cloud; ``step`` > 1
    uses every step-th pixel only (for the provisional planes that steer growth).

    Labels come in runs along the image rows: the float64 sums are taken per run
    (``np.add.reduceat``) and then gathered per label.  Ten ``np.bincount`` passes
    over the pixels cost 3x more (accumulating a long run into one bin is a serial
    dependency chain); the pixels go through a cache-sized buffer in chunks, and each
    of the nine sums (three coordinates, six products) is reduced as soon as it is
    made, from one row buffer (the same per-run sums as one reduceat over a
    nine-row block, with a working set a third of its size: 15 % faster).
    """
    lab = np.asarray(labels_flat)[::step]
    n_px = len(lab)
    cnt = np.zeros(k, np.int64)
    s = np.zeros((k, 3))
    so = np.zeros((k, 3, 3))
    if n_px == 0 or k == 0:
        return cnt, s, so
    chunk = _MOMENT_CHUNK
    # run starts, plus the chunk boundaries (a run never crosses a chunk): one mask and
    # one flatnonzero (sorted and unique by construction; np.union1d sorts them again)
    first = np.empty(n_px, bool)
    np.not_equal(lab[1:], lab[:-1], out=first[1:])
    first[::chunk] = True
    starts = np.flatnonzero(first)
    run_lab = lab[starts].astype(np.int64)
    run_len = np.diff(np.append(starts, n_px))
    sums = np.empty((9, len(starts)))
    buf = np.empty((3, min(chunk, n_px)))
    prod = np.empty(min(chunk, n_px))
    cuts = np.searchsorted(starts, np.arange(0, n_px, chunk))
    cuts = np.append(cuts, len(starts))
    for ci, c0 in enumerate(range(0, n_px, chunk)):
        a, b = cuts[ci], cuts[ci + 1]
        if run_lab[b - 1] < 0 and a + 1 >= b:
            sums[:, a:b] = 0.0                   # one unlabelled run: nothing to sum
            continue
        c1 = min(c0 + chunk, n_px)
        m = c1 - c0
        f = buf[:, :m]
        st = starts[a:b] - c0
        for i in range(3):
            f[i] = chans[i][c0 * step:c1 * step:step] if step > 1 else chans[i][c0:c1]
            np.add.reduceat(f[i], st, out=sums[i, a:b])
        pr = prod[:m]
        row = 3
        for i in range(3):
            for j in range(i, 3):
                np.multiply(f[i], f[j], out=pr)
                np.add.reduceat(pr, st, out=sums[row, a:b])
                row += 1
    mine = run_lab >= 0
    rl = run_lab[mine]
    sums = sums[:, mine]
    cnt[:] = np.bincount(rl, run_len[mine], minlength=k)[:k].astype(np.int64)
    per = np.stack([np.bincount(rl, sums[i], minlength=k)[:k] for i in range(9)])
    s[:] = per[:3].T
    row = 3
    for i in range(3):
        for j in range(i, 3):
            so[:, i, j] = per[row]
            so[:, j, i] = per[row]
            row += 1
    return cnt, s, so


#: Pixels per chunk of :func:`_moments` (its 3 coordinate rows and a product row, float64,
#: 512 kB, stay in L2).  It also splits the runs whose sums are taken: a change moves the
#: sums by rounding.
_MOMENT_CHUNK = 1 << 14


def _label_index(labels: np.ndarray, k: int):
    """The pixels of each label 0..k-1 in raster order: ``order[starts[r]:starts[r + 1]]``.

    The same slices as ``order = np.argsort(labels.reshape(-1), kind="stable")`` with
    ``starts = np.searchsorted(labels.reshape(-1)[order], np.arange(k + 1))``, but the
    runs of equal labels along the rows are sorted instead of the pixels (a few
    thousand runs, not 300k pixels) and then expanded; the pixels of negative
    labels are left out (``starts[0]`` is 0).

    Parameters
    ----------
    labels : ndarray (H, W) or (N,) int
        Labels in [-1, k); -1 (or any negative) for none.
    k : int

    Returns
    -------
    order : ndarray (M,) int64
        Flat pixel indices, grouped by label, ascending within each label.
    starts : ndarray (k + 1,) int64
    """
    lab = np.asarray(labels).reshape(-1)
    n = len(lab)
    if n == 0 or k <= 0:
        return np.zeros(0, np.int64), np.zeros(max(k, 0) + 1, np.int64)
    first = np.empty(n, bool)
    first[0] = True
    np.not_equal(lab[1:], lab[:-1], out=first[1:])
    run0 = np.flatnonzero(first)
    run_lab = lab[run0].astype(np.int64)
    run_len = np.diff(np.append(run0, n))
    mine = (run_lab >= 0) & (run_lab < k)
    run0, run_lab, run_len = run0[mine], run_lab[mine], run_len[mine]
    starts = np.zeros(k + 1, np.int64)
    np.cumsum(np.bincount(run_lab, run_len, minlength=k)[:k].astype(np.int64), out=starts[1:])
    by = np.argsort(run_lab, kind="stable")
    run0, run_len = run0[by], run_len[by]
    total = int(starts[-1])
    # order[j] = run0[run] + (j - first j of the run): a repeat of the offsets plus a ramp,
    # written in pieces of whole runs of about _INDEX_CHUNK pixels (the piece stays in the
    # L2 cache between the repeat and the addition; the same integers)
    out_start = np.cumsum(run_len) - run_len
    offs = run0 - out_start
    order = np.empty(total, np.int64)
    ramp = np.arange(min(total, _INDEX_CHUNK) + int(run_len.max(initial=0)), dtype=np.int64)
    cut = np.searchsorted(out_start, np.arange(0, total, _INDEX_CHUNK))
    cut = np.append(cut, len(run0))
    for i in range(len(cut) - 1):
        ra, rb = int(cut[i]), int(cut[i + 1])
        if ra >= rb:
            continue
        a = int(out_start[ra])
        b = int(out_start[rb]) if rb < len(run0) else total
        # order[j] = (offs[run] + a) + (j - a)
        np.add(np.repeat(offs[ra:rb] + a, run_len[ra:rb]), ramp[:b - a], out=order[a:b])
    return order, starts


#: Pixels per piece of :func:`_label_index`'s expansion (int64: 256 kB).
_INDEX_CHUNK = 1 << 15


def _kept_components(runs, z_flat: np.ndarray, ncc: int, face_px: float,
                     seed_depths_finite: bool):
    """Which components 1..ncc-1 hold at least ``max(0.5 (face_px / zmean)^2, 12)`` pixels.

    ``zmean`` is a component's mean depth (metres, clipped below at 0.1).  The count
    alone decides outside [12, 0.5 (face_px / 0.1)^2): the bound is at most that (the
    same operations on the clip), so only the components in between need their depths;
    their sums are taken run by run (``np.add.reduceat``'s sums over the same runs, in
    the same order), of their runs' pixels alone.  A NaN mean fails the test, so when
    some component pixel may lack a depth (``seed_depths_finite`` False) every mean is
    taken.

    Parameters
    ----------
    runs : tuple of ndarray
        :func:`_label_runs` of the flat component labels (0 = background): first
        index, label (int64) and length of each run.
    z_flat : ndarray (H * W,) float32
        Depth of every pixel, metres (NaN where missing).
    ncc : int
        Number of component labels, background included (``connectedComponents``').
    face_px : float
        Side of the smallest face, pixels at 1 m depth (``min_face_m * focal``).
    seed_depths_finite : bool
        True when no component pixel has a NaN depth (the counts may then decide alone).

    Returns
    -------
    ndarray (ncc - 1,) bool
        Kept, per component 1..ncc-1.
    """
    starts, run_lab, run_len = runs
    cnt = np.bincount(run_lab, run_len, minlength=ncc)[:ncc].astype(np.int64)[1:]
    top = max((face_px / 0.1) ** 2 * 0.5, 12.0)
    if seed_depths_finite:
        keep = cnt >= top
        need = (cnt >= 12.0) & ~keep
    else:
        keep = np.zeros(len(cnt), bool)
        need = np.ones(len(cnt), bool)
    if not need.any():
        return keep
    # the runs of the components in between, their pixels packed run after run
    mine = run_lab >= 1
    mine[mine] = need[run_lab[mine] - 1]
    rl = run_lab[mine]
    run_sum = _run_sums(z_flat, starts[mine], run_len[mine])
    zsum = np.bincount(rl, run_sum, minlength=ncc)[:ncc][1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        zmean = zsum[need] / np.maximum(cnt[need], 1)
    min_px = np.maximum((face_px / np.maximum(zmean, 0.1)) ** 2 * 0.5, 12.0)
    keep[need] = cnt[need] >= min_px
    return keep


def _run_sums(values: np.ndarray, starts: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """float64 sums of ``values[starts[i]:starts[i] + lens[i]]`` (lens >= 1, runs ascending
    and disjoint), as ``np.add.reduceat`` over the whole array gives them: the runs'
    values are packed one after the other and reduced there (the same values in the same
    order: the same bits, without converting the values outside the runs)."""
    if len(starts) == 0:
        return np.zeros(0)
    out0 = np.cumsum(lens) - lens
    px = np.repeat(starts - out0, lens)
    px += np.arange(int(lens.sum()), dtype=np.int64)
    return np.add.reduceat(values[px].astype(np.float64), out0)


def _label_runs(lab: np.ndarray):
    """Runs of equal values of the non-empty flat ``lab``: first index, label (int64), length."""
    starts = np.flatnonzero(lab[1:] != lab[:-1])
    starts += 1
    starts = np.concatenate(([0], starts))
    run_lab = lab[starts].astype(np.int64)
    run_len = np.diff(np.append(starts, len(lab)))
    return starts, run_lab, run_len


def _planes_from(cnt, s, so, idx) -> list:
    idx = np.asarray(list(idx), np.int64)
    return planes_from_moments(np.asarray(cnt)[idx], np.asarray(s)[idx], np.asarray(so)[idx]) \
        if len(idx) else []


def _shift_pairs(img: np.ndarray, step: int):
    """Yield (A, B) views of ``img`` and its shift by ``step`` in 4 directions."""
    h, w = img.shape[:2]
    for dy, dx in ((0, step), (step, 0), (step, step), (step, -step)):
        if dy >= h or abs(dx) >= w:      # an image (crop) narrower than the step
            continue
        ay = slice(0, h - dy)
        by = slice(dy, h)
        ax = slice(max(0, -dx), w - max(0, dx))
        bx = slice(max(0, dx), w - max(0, -dx))
        yield (ay, ax), (by, bx), float(np.hypot(dy, dx))


#: Clock of the per-stage ``timings_ms`` of :func:`segment_depth` (wall time; the
#: benchmark swaps in ``time.process_time`` for CPU milliseconds per stage).
_STAGE_CLOCK = time.perf_counter


def _edge_stride(ninfo) -> int:
    """Pixels between the edge score's neighbours for normals of :class:`NormalInfo` ``ninfo``.

    Normals are box-averaged over (2 r + w - 1) px across a crease: neighbours 1/3 of
    that apart reach past the transition, as the paper's raw neighbours do.
    """
    return max(1, int(round((2 * ninfo.radius_px + ninfo.window_px - 1) / 3.0)))


def _optional(module: str, name: str):
    """``module.name`` if that module exists and defines it, else None."""
    try:
        mod = importlib.import_module(module)
    except ImportError:
        return None
    return getattr(mod, name, None)


def _empty(shape, maps, timings) -> Segmentation:
    return Segmentation(support=None, objects=(), shape=shape, maps=maps, timings_ms=timings)


# ============================================================================ main entry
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
    runs = _label_runs(cc.reshape(-1))
    # components of a smallest face's pixels at their mean depth (seed pixels all valid:
    # no NaN depth; else every mean is taken)
    keep = _kept_components(runs, z.reshape(-1), ncc, p.min_face_m * focal,
                            np.count_nonzero(seeds > valid) == 0)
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
    seeds_seg = seg
    seg = _grow(seg, planes, cloud, focal, noise, p.grow_sigma, grow_px, normals, free_idx)
    free_idx = free_idx[seg.reshape(-1)[free_idx] < 0]
    # Leftovers: connected unlabelled pixels (narrow faces at grazing incidence, whose
    # normals are all edge band) that a plane explains become segments of their own.
    # (Once growth has made a new image, the steps below write into it.)
    e_jump = remove_specks(e_depth, speck_px)
    seg, nseg, new_planes = _leftovers(seg, nseg, ~e_jump, chans, focal, noise, p, free_idx,
                                       inplace=seg is not seeds_seg)
    free_idx = free_idx[seg.reshape(-1)[free_idx] < 0]
    planes = list(planes) + new_planes
    seg = _grow(seg, planes, cloud, focal, noise, p.grow_sigma, grow_px, normals, free_idx,
                inplace=seg is not seeds_seg)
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
        depth_median_m=zmed, label_index=label_index)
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


# ============================================================================ growth
def _grow(seg, planes, cloud, focal, noise, grow_sigma, grow_px, normals, free_idx,
          inplace: bool = False):
    """Give unlabelled valid pixels near a segment to it when they lie on its plane.

    ``free_idx`` are the flat indices (ascending) of the unlabelled valid pixels (see
    :func:`_nearest_segment`); ``normals`` (H, W, 3) or None (no normal test);
    ``inplace`` writes the grown pixels into ``seg`` (C-contiguous) instead of a copy.
    """
    h, w = seg.shape
    ci, near = _nearest_segment(seg, grow_px, free_idx)
    if len(ci) == 0:
        return seg
    nrm = np.array([pl.normal if pl is not None else (np.nan,) * 3 for pl in planes])
    off = np.array([pl.offset_m if pl is not None else np.nan for pl in planes])
    # (N, 3) row gathers by take (3x faster than fancy indexing, the same rows)
    nrm_near = nrm.take(near, axis=0)
    pts = cloud.reshape(-1, 3).take(ci, axis=0).astype(np.float64)
    d = np.abs(np.einsum("ij,ij->i", pts, nrm_near) + off[near])
    zz = pts[:, 2]
    thr = grow_sigma * effective_sigma_m(zz, focal, noise) + 0.5 * zz / focal
    ok = d <= thr
    if normals is not None:
        # a pixel whose own normal turns away from the plane by more than 45 deg belongs
        # to another face (a narrow one wholly inside the edge band), not to this plane
        nn = normals.reshape(-1, 3).take(ci, axis=0).astype(np.float64)
        cosn = np.einsum("ij,ij->i", nn, nrm_near)
        ok &= ~(cosn < np.cos(np.deg2rad(45.0)))   # NaN normals do not veto
    out = seg.reshape(-1) if inplace else seg.copy().reshape(-1)
    out[ci[ok]] = near[ok]
    return out.reshape(h, w)


def _nearest_segment(seg: np.ndarray, max_px: float, free_idx: np.ndarray):
    """Unlabelled valid pixels within ``max_px`` of a segment, and that segment.

    The nearest labelled pixel is OpenCV's (``distanceTransformWithLabels``, L2 3x3
    chamfer, ``DIST_LABEL_PIXEL``), taken on the box of the unlabelled valid pixels
    plus a margin: every chamfer step costs at least 0.955 and moves one pixel (two
    for the 5x5 entries, at 2.197), so a path of length <= ``max_px`` from such a
    pixel stays within ``ceil(max_px / 0.955)`` pixels of it, and the passes give
    every pixel within that length of a labelled pixel the same distance and label as
    on the whole image (the box's edge is as far as the image's).

    ``free_idx`` are the flat indices (ascending) of the unlabelled valid pixels (the
    caller's list, kept from the previous step): their mask, box and coordinates come
    without a pass over the image; the unlabelled pixels are taken per crop.

    Returns
    -------
    ci : ndarray (N,) int64
        Flat indices of the pixels, ascending.
    near : ndarray (N,)
        The segment of each one's nearest labelled pixel.
    """
    h, w = seg.shape
    if len(free_idx) == 0:
        return np.zeros(0, np.int64), np.zeros(0, seg.dtype)
    free = np.zeros(h * w, bool)
    free[free_idx] = True
    free = free.reshape(h, w)
    yx = (free_idx // w, free_idx % w)
    box = (int(yx[0][0]), int(yx[0][-1]) + 1, int(yx[1].min()), int(yx[1].max()) + 1)
    reach = int(np.ceil(max_px / 0.955)) + 3
    y0, y1 = max(box[0] - reach, 0), min(box[1] + reach, h)
    x0, x1 = max(box[2] - reach, 0), min(box[3] + reach, w)
    # sparse free pixels: one transform per tile of them; dense: one over their box
    tiles = _free_tiles((h, w), yx, reach, (y1 - y0) * (x1 - x0)) or [box]
    return _nearest_in_tiles(seg, free, tiles, reach, max_px)


#: Tile side of :func:`_free_tiles`, pixels.
_GROW_TILE = 64

#: Largest share of free pixels in their box for which :func:`_free_tiles` tries tiles.
_SPARSE_FREE = 0.02


def _free_tiles(shape, yx, reach: int, box_area: int, share: float = 0.5):
    """Boxes of the free pixels per tile, when their crops cost well under the whole box.

    The image is cut into ``_GROW_TILE`` square tiles; each tile holding free pixels
    gives the bounding box of those pixels.  When that box plus ``reach`` on every side,
    summed over the tiles, covers less than ``share`` of ``box_area`` (the free pixels'
    box with the same margin), the boxes are returned (in raster order of the tiles),
    else None (dense free pixels: one distance transform over the box is cheaper).

    Parameters
    ----------
    shape : (H, W)
        The image's.
    yx : tuple of ndarray (N,) int64
        The free pixels' rows and columns, in raster order.
    reach : int
        Margin of every crop, pixels.
    box_area : int
        Pixels of the single crop, for the comparison.
    share : float

    Returns
    -------
    list of (y0, y1, x0, x1) or None
    """
    h, w = shape
    t = _GROW_TILE
    nh, nw = -(-h // t), -(-w // t)
    y, x = yx
    # free pixels over 2 % of the box (edge bands all over the first growth pass): dense,
    # one transform
    if min(h, w) < 2 or len(y) == 0 or len(y) > _SPARSE_FREE * box_area:
        return None
    tid = (y // t) * nw + x // t
    order = np.argsort(tid, kind="stable")
    tid = tid[order]
    first = np.empty(len(tid), bool)
    first[0] = True
    np.not_equal(tid[1:], tid[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    if len(starts) > share * nh * nw:
        return None
    y, x = y[order], x[order]
    y0, y1 = np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts) + 1
    x0, x1 = np.minimum.reduceat(x, starts), np.maximum.reduceat(x, starts) + 1
    area = (np.minimum(y1 + reach, h) - np.maximum(y0 - reach, 0)) * \
        (np.minimum(x1 + reach, w) - np.maximum(x0 - reach, 0))
    if int(area.sum()) >= share * box_area:
        return None
    return _join_tiles(tid[starts], y0, y1, x0, x1, area, (h, w), reach)


#: Pixels of distance transform that cost as much as one more crop in
#: :func:`_nearest_in_tiles` (its fixed per-crop work: the slices, the transform's set-up
#: and the gathers): :func:`_join_tiles` weighs a crop as its pixels plus this, so that a
#: group of small tiles is joined when one box is cheaper than their separate calls.
_CROP_COST_PX = 6000


def _join_tiles(tid, y0, y1, x0, x1, area, shape, reach: int) -> list:
    """The tile boxes of :func:`_free_tiles`, each group of touching tiles as one box when cheaper.

    Tiles that touch (8-connected on the tile grid) form a group; the group's box
    (the union of its tiles' boxes) replaces them when its crop (plus ``reach``) costs
    less than theirs, counting :data:`_CROP_COST_PX` pixels per crop, and when the box
    overlaps no tile of another group (every free pixel stays in one box only).

    Parameters
    ----------
    tid : ndarray (T,) int64
        Tile index ``row * nw + column`` of each box, ascending.
    y0, y1, x0, x1 : ndarray (T,) int64
        The boxes of the tiles' free pixels (end exclusive).
    area : ndarray (T,)
        Their crops' pixels (box plus ``reach``, within the image).
    shape : (H, W)
        The image's.
    reach : int

    Returns
    -------
    list of (y0, y1, x0, x1)
        Boxes holding every free pixel in exactly one box, ordered by their first tile
        (two joined groups' boxes may overlap, but only over tiles without free pixels).
    """
    boxes = list(zip(y0.tolist(), y1.tolist(), x0.tolist(), x1.tolist()))
    if len(boxes) < 2:
        return boxes
    h, w = shape
    t = _GROW_TILE
    nh, nw = -(-h // t), -(-w // t)
    grid = np.zeros(nh * nw, np.uint8)
    grid[tid] = 1
    _, glab = cv2.connectedComponents(grid.reshape(nh, nw), connectivity=8)
    glab = glab.reshape(-1)
    gid = glab[tid]
    if len(np.unique(gid)) == len(gid):
        return boxes                              # no two tiles touch
    out = []
    done = set()
    for i in range(len(boxes)):
        g = int(gid[i])
        if g in done:
            continue
        done.add(g)
        mem = np.flatnonzero(gid == g)
        if len(mem) == 1:
            out.append(boxes[i])
            continue
        gy0, gy1 = int(y0[mem].min()), int(y1[mem].max())
        gx0, gx1 = int(x0[mem].min()), int(x1[mem].max())
        ga = (min(gy1 + reach, h) - max(gy0 - reach, 0)) * \
            (min(gx1 + reach, w) - max(gx0 - reach, 0))
        tiles_cost = int(area[mem].sum()) + _CROP_COST_PX * (len(mem) - 1)
        sub = glab.reshape(nh, nw)[gy0 // t:(gy1 - 1) // t + 1, gx0 // t:(gx1 - 1) // t + 1]
        if ga < tiles_cost and not np.any((sub != 0) & (sub != g)):
            out.append((gy0, gy1, gx0, gx1))
        else:
            out.extend(boxes[j] for j in mem.tolist())
    return out


def _nearest_in_tiles(seg, free, tiles, reach: int, max_px: float):
    """:func:`_nearest_segment` by one distance transform per tile box of :func:`_free_tiles`
    (or, for dense free pixels, per the one box of them all).

    Each box of a tile's free pixels is transformed on its crop with ``reach`` pixels
    of margin, the same margin :func:`_nearest_segment` gives the box of all free
    pixels: a pixel within ``max_px`` of a labelled pixel has the same distance and
    label on any crop that holds its ``reach`` neighbourhood (see there).  Each box
    reads its own free pixels only (``free``, the mask of the unlabelled valid pixels);
    every free pixel is in exactly one box, so the pixels are sorted back into raster
    order (each once).  The unlabelled pixels are taken per crop.
    """
    h, w = seg.shape
    ci_l, near_l = [], []
    for ty0, ty1, tx0, tx1 in tiles:
        y0, y1 = max(ty0 - reach, 0), min(ty1 + reach, h)
        x0, x1 = max(tx0 - reach, 0), min(tx1 + reach, w)
        u = seg[y0:y1, x0:x1] < 0                 # the unlabelled pixels of the crop
        seg_of_zero = seg[y0:y1, x0:x1][~u]
        if len(seg_of_zero) == 0:
            continue              # no labelled pixel within reach of the tile's pixels
        dist, lab = cv2.distanceTransformWithLabels(u.view(np.uint8), cv2.DIST_L2, 3,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
        at = (slice(ty0 - y0, ty1 - y0), slice(tx0 - x0, tx1 - x0))
        cand = free[ty0:ty1, tx0:tx1] & (dist[at] <= max_px)
        f = np.flatnonzero(cand)             # raster order (2-D np.nonzero: 3x slower)
        if len(f) == 0:
            continue
        tw = tx1 - tx0
        yy, xx = f // tw, f % tw
        near_l.append(seg_of_zero[lab[at][yy, xx] - 1])
        ci_l.append((yy + ty0) * w + (xx + tx0))
    if not ci_l:
        return np.zeros(0, np.int64), np.zeros(0, seg.dtype)
    if len(ci_l) == 1:  # one tile: already in raster order
        return ci_l[0], near_l[0]
    ci = np.concatenate(ci_l)
    near = np.concatenate(near_l)
    order = np.argsort(ci, kind="stable")
    return ci[order], near[order]


def _lone_pixels(ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """Which of the pixels (rows ``ys`` ascending, columns ``xs``: raster order) have none
    of the others among their 8 neighbours."""
    y0, x0 = int(ys[0]), int(xs.min())
    pw = int(xs.max()) - x0 + 3
    at = (ys - (y0 - 1)) * pw + (xs - (x0 - 1))     # on the box plus a 1 px margin
    occ = np.zeros((int(ys[-1]) - y0 + 3) * pw, bool)
    occ[at] = True
    lone = np.ones(len(at), bool)
    for off in (-pw - 1, -pw, -pw + 1, -1, 1, pw - 1, pw, pw + 1):
        lone &= ~occ[at + off]
    return lone


def _leftovers(seg, nseg, allowed, chans, focal, noise, p, free_idx, inplace: bool = False):
    """Add planar connected blobs of unlabelled pixels as new segments (and their planes).

    The blobs (8-connected) are of the unlabelled valid pixels ``free_idx`` (flat
    indices, ascending) that ``allowed`` admits (a mask that excludes some of them, the
    depth jumps; None: none excluded), read only there.  ``inplace`` writes the new
    segments into ``seg`` (C-contiguous) instead of a copy.  See :func:`_blob_segments`.
    """
    w = seg.shape[1]
    idx = free_idx if allowed is None else free_idx[allowed.reshape(-1)[free_idx]]
    if len(idx) == 0:
        return seg, nseg, []
    ys, xs = idx // w, idx % w
    # single free pixels (no free one of their 8 neighbours) are blobs of one pixel,
    # never big enough: left out, they do not stretch the box over the image (the
    # other blobs keep their order: Grana's numbering follows their first 2 x 2
    # block, and a pixel alone shares no block with another blob)
    lone = _lone_pixels(ys, xs)
    if lone.any():
        keep = ~lone
        idx, ys, xs = idx[keep], ys[keep], xs[keep]
        if len(idx) == 0:
            return seg, nseg, []
    # The blobs on the box of the free pixels, its corner at even coordinates: Grana's
    # labelling scans 2 x 2 blocks, and on the same block grid the blocks outside the box
    # hold no pixel, so the blobs are numbered as on the whole image.
    y0, x0 = int(ys[0]), int(xs.min())
    y0, y1, x0, x1 = y0 - y0 % 2, int(ys[-1]) + 1, x0 - x0 % 2, int(xs.max()) + 1
    bw = x1 - x0
    loc = (ys - y0) * bw + (xs - x0)         # ascending: the box's raster order
    sub = np.zeros((y1 - y0) * bw, bool)
    sub[loc] = True
    n, lab = _cc_labels(sub.reshape(y1 - y0, bw).view(np.uint8))
    if n <= 1:
        return seg, nseg, []
    labf = lab.reshape(-1)[loc] - 1          # blob index 0..n-2 of each pixel
    return _blob_segments(seg, nseg, idx, labf, n - 1, chans, focal, noise, p, inplace)


def _blob_segments(seg, nseg, idx, labf, n_blobs: int, chans, focal, noise, p,
                   inplace: bool = False):
    """The segments and planes of :func:`_leftovers` from its blobs.

    ``idx`` are the blobs' pixels (flat indices, ascending), ``labf`` their blob
    (0..n_blobs-1, in the order in which Grana's labelling of the whole image numbers
    them: the order of the new segments and of the RANSAC draws).  A blob of a smallest
    face's pixels at its mean depth that one plane explains (not curved) becomes a
    segment; each other big blob gives up to three planes by RANSAC (seeded by
    ``p.seed``).
    """
    h, w = seg.shape
    # the areas by one count over the blobs' pixels (OpenCV's statistics pass over the
    # box costs 4x the labelling)
    area = np.bincount(labf, minlength=n_blobs)
    zs = np.bincount(labf, chans[2][idx], minlength=n_blobs)
    zmean = zs / np.maximum(area, 1)
    min_px = np.maximum((p.min_face_m * focal / np.maximum(zmean, 0.1)) ** 2, 20.0)
    big = np.flatnonzero(area >= min_px)
    if len(big) == 0:
        return seg, nseg, []
    sub = np.full(n_blobs, -1, np.int64)
    sub[big] = np.arange(len(big))
    l2 = sub[labf]
    keep = l2 >= 0
    idx, l2 = idx[keep], l2[keep]
    cnt, s1, s2 = _moments(l2, tuple(c[idx] for c in chans), len(big))
    out = seg.reshape(-1) if inplace else seg.reshape(-1).copy()
    new_planes = []
    relabel = np.full(len(big), -1, np.int64)
    for j in range(len(big)):
        if cnt[j] < 3:
            continue
        pl = plane_from_moments(int(cnt[j]), s1[j], s2[j])
        if _is_curved(pl, focal, noise, p):
            continue
        relabel[j] = nseg
        new_planes.append(pl)
        nseg += 1
    lab_new = relabel[l2]
    ok = lab_new >= 0
    out[idx[ok]] = lab_new[ok]
    # Blobs that one plane does not explain (narrow faces of a small box joined through
    # their crease bands): take planes out of them by RANSAC (seeded), largest first.
    order = np.argsort(l2, kind="stable")
    starts = np.searchsorted(l2[order], np.arange(len(big) + 1))
    rng = np.random.default_rng(p.seed)
    for j in np.flatnonzero(relabel < 0):
        sel = idx[order[starts[j]:starts[j + 1]]]
        pts = np.stack([c[sel] for c in chans], 1).astype(np.float64)
        rest = np.ones(len(pts), bool)
        need = int(min_px[big[j]])
        for _ in range(3):
            cand = np.flatnonzero(rest)
            if len(cand) < max(need, 3):
                break
            tol = 2.5 * effective_sigma_m(float(np.median(pts[cand, 2])), focal, noise)
            best, best_n = _ransac_best(pts, rest, cand, tol, rng, 40)
            if best is None or best_n < max(need, 3):
                break
            pl = fit_plane(pts[best])
            inl = rest & (np.abs(pts @ pl.normal + pl.offset_m) <= tol)
            if inl.sum() < max(need, 3):
                break
            pl = fit_plane(pts[inl])
            rest &= ~inl
            if _is_curved(pl, focal, noise, p):
                continue
            out[sel[inl]] = nseg
            new_planes.append(pl)
            nseg += 1
    return out.reshape(h, w), nseg, new_planes


def _ransac_best(pts, rest, cand, tol, rng, trials):
    """The largest inlier set of ``trials`` random 3-point planes (all trials at once).

    Trial ``t`` draws ``rng.choice(cand, 3, replace=False)`` (the same draws, in
    the same order, as one trial at a time); its inliers are the ``rest`` points
    within ``tol`` metres of the plane through the three; degenerate triples
    (normal shorter than 1e-12) count no inliers.  Ties go to the earliest trial.

    Returns
    -------
    best : ndarray (N,) bool or None
        Inliers of the best trial (None when no trial has any).
    best_n : int
    """
    tri = pts[np.asarray(cand)[_choice3(rng, len(cand), trials)]]
    a = tri[:, 0]
    u, v = tri[:, 1] - a, tri[:, 2] - a
    nrm = np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
                    u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                    u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], 1)
    nn = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
    good = nn >= 1e-12
    nrm[good] /= nn[good, None]
    counts = np.full(trials, -1, np.int64)
    # Only the rest points can count: the distances are taken of them alone, in (trials x
    # points) blocks of at most _RANSAC_BLOCK entries, rows contiguous, in buffers allocated
    # once: blocks that stay in the L2 cache (40 x 3500 float64 temporaries, 1.1 MB each,
    # took 3x longer).  A block is one matrix product n . p minus n . a per trial (twice as
    # fast as (p - a) . n written out in nine passes; the same distances up to rounding,
    # which can move a count only for a point within ~1e-16 m of the tolerance; the
    # winner's inliers below are taken the one-trial way)
    live = np.flatnonzero(rest)
    q = np.ascontiguousarray(pts[live].T)          # (3, n)
    off = np.einsum("ij,ij->i", nrm, a)
    # points in column chunks of at most _RANSAC_COLS (a longer product starts OpenBLAS's
    # worker threads)
    cols = max(1, min(len(live), _RANSAC_COLS))
    step = max(1, min(trials, _RANSAC_BLOCK // cols))
    d_buf = np.empty((step, cols))
    in_buf = np.empty((step, cols), bool)
    cnt = np.zeros(trials, np.int64)
    for c0 in range(0, len(live), cols):
        qc = q[:, c0:c0 + cols]
        nc = qc.shape[1]
        for t0 in range(0, trials, step):
            sl = slice(t0, min(trials, t0 + step))
            m = sl.stop - t0
            d, inl = d_buf[:m, :nc], in_buf[:m, :nc]
            np.matmul(nrm[sl], qc, out=d)
            d -= off[sl, None]
            np.abs(d, out=d)
            np.less_equal(d, tol, out=inl)
            # one count per row (count_nonzero along an axis sums a cast copy, 3x slower)
            cnt[sl] += [np.count_nonzero(r) for r in inl]
    counts[:] = np.where(good, cnt, -1)
    t = int(np.argmax(counts))
    if counts[t] <= 0:
        return None, 0
    # the winner's inliers exactly as a one-trial-at-a-time loop computes them (np.cross's
    # products and differences written out: the same bits, without its argument checks
    # and broadcasting set-up, which outweigh three products on one vector)
    ut, vt = u[t], v[t]
    nt = np.array([ut[1] * vt[2] - ut[2] * vt[1], ut[2] * vt[0] - ut[0] * vt[2],
                   ut[0] * vt[1] - ut[1] * vt[0]])
    nt /= np.linalg.norm(nt)
    best = rest & (np.abs((pts - a[t]) @ nt) <= tol)
    return best, int(best.sum())


#: Entries per (trials x points) distance block of :func:`_ransac_best` (float64 blocks
#: of 512 kB: two of them and the bool block stay in the L2 cache).
_RANSAC_BLOCK = 1 << 16

#: Most points per matrix product of :func:`_ransac_best` (a (1 x 3) (3 x 200k) product
#: ran on OpenBLAS's worker threads; 70k did not).
_RANSAC_COLS = 1 << 15


def _choice3(rng: np.random.Generator, n: int, trials: int) -> np.ndarray:
    """``trials`` rows of ``rng.choice(n, 3, replace=False)``, the same draws in one call.

    NumPy's ``Generator.choice`` without replacement takes three from ``n >= 3`` by
    Floyd's algorithm (bounded draws in ``[0, n - 3]``, ``[0, n - 2]``, ``[0, n - 1]``;
    a value already taken is replaced by the draw's upper bound) and then shuffles the
    three (draws in ``[0, 2]`` and ``[0, 1]``, each swapped with position 2 and 1).  The
    five bounded draws of every trial come from one ``rng.integers`` call over the
    upper bounds in that order (the same bounded-integer routine, one draw each), so
    the rows and the generator's state afterwards are those of ``trials`` calls
    (tested over sizes and seeds); 40 calls cost ~8x more in their Python overhead.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Population size, >= 3.
    trials : int

    Returns
    -------
    ndarray (trials, 3) int64
        Indices into the population, each row three distinct ones.
    """
    highs = np.array([n - 3, n - 2, n - 1, 2, 1], np.int64)
    dr = rng.integers(0, np.tile(highs, trials), endpoint=True).reshape(trials, 5)
    v0, v1, v2, s2, s1 = dr.T
    v1 = np.where(v1 == v0, n - 2, v1)
    v2 = np.where((v2 == v0) | (v2 == v1), n - 1, v2)
    d = np.stack([v0, v1, v2], 1)
    rows = np.arange(trials)
    for i, s in ((2, s2), (1, s1)):                # swap position i with position s
        a = d[rows, s]
        b = d[:, i].copy()
        d[rows, s] = b
        d[:, i] = a
    return d


# ============================================================================ adjacency
def _adjacency(seg, chans, nchans, e_norm, focal, noise, gap_px, counts=None):
    """Adjacent segment pairs that touch on a continuous surface.

    Pixel pairs (x, x') 1, 2, ``gap/2`` and ``gap`` pixels apart with different
    segments count when the step ``P(x') - P(x)`` lies in the tangent planes of
    both pixels (``|n . dP|`` within 3 sqrt2 sigma plus one pixel footprint per
    step): a crease or a smooth join, not an occlusion.  ``counts`` (pixels per
    segment), when given, saves counting them again.

    Returns
    -------
    dict
        ``{(a, b): (count, smooth_count)}`` with a < b; ``smooth_count`` counts the
        pairs with no raw normal edge at either end or the midpoint.
    """
    h, w = seg.shape
    X, Y, Z = chans                      # flat, contiguous
    NX, NY, NZ = (np.ascontiguousarray(c).reshape(-1) for c in nchans)
    ef = e_norm.reshape(-1)
    sf = seg.reshape(-1)
    k3 = np.float32(3.0 * np.sqrt(2.0))
    # Every pair involves a segment other than the largest (the support, mostly): the
    # pairs lie within gap_px of the bounding box of the other segments' pixels.
    nseg = int(seg.max()) + 1 if counts is None else len(counts)
    if nseg < 2:
        return {}
    if counts is None:
        counts = np.bincount(sf[sf >= 0], minlength=nseg)
    big = int(np.argmax(counts))
    other = (seg >= 0) & (seg != big)
    rows = np.flatnonzero(other.any(axis=1))
    cols = np.flatnonzero(other.any(axis=0))
    if len(rows) == 0:
        return {}
    oy = max(int(rows[0]) - gap_px, 0)
    ox = max(int(cols[0]) - gap_px, 0)
    crop = seg[oy:min(int(rows[-1]) + gap_px + 1, h), ox:min(int(cols[-1]) + gap_px + 1, w)]
    # the pair masks with OpenCV on uint8 / int16 images (half the bytes of int32, and
    # no bool temporaries): different segments, both labelled
    labelled = (crop >= 0).view(np.uint8)
    crop_c = crop.astype(np.int16) if nseg < 32767 else crop
    # The pixel pairs of several shifts are gathered (flat indices of both ends, the
    # step's length and the midpoint offset) and tested together in batches of about
    # _PAIR_BATCH pairs: the same element-wise arithmetic in fewer, longer passes that
    # still stay in the cache (one batch of the million pairs of a cluttered real scan
    # would not).
    keys_l, smooth_l = [], []

    def flush(batch):
        k_, s_ = _adjacent_pairs(batch, X, Y, Z, NX, NY, NZ, ef, sf, k3, focal, noise)
        keys_l.append(k_)
        smooth_l.append(s_)

    batches = _PairBatches(flush)

    for step in sorted({1, 2, max(2, gap_px // 2), gap_px}):
        for a, b, dist in _shift_pairs(crop, step):
            m = cv2.compare(crop_c[a], crop_c[b], cv2.CMP_NE)
            cv2.bitwise_and(m, labelled[a], dst=m)
            cv2.bitwise_and(m, labelled[b], dst=m)
            nz = cv2.findNonZero(m)     # (x, y), raster order like np.nonzero
            if nz is None:
                continue
            nz = nz.reshape(-1, 2).astype(np.int64)
            ia = nz[:, 1] + (oy + a[0].start)
            ia *= w
            ia += nz[:, 0] + (ox + a[1].start)
            off = (b[0].start - a[0].start) * w + (b[1].start - a[1].start)
            # the midpoint of a longer step (adjacent pixels have none)
            mid = None
            if step > 1:
                ddy = int(np.sign(b[0].start - a[0].start)) * (step // 2)
                ddx = int(np.sign(b[1].start - a[1].start)) * (step // 2)
                mid = ddy * w + ddx
            batches.add(ia, off, np.float32(dist / focal), mid)
    batches.close()
    keys = np.concatenate(keys_l) if keys_l else np.zeros(0, np.int64)
    if len(keys) == 0:
        return {}
    sm = np.concatenate(smooth_l)
    uk, tot, sm = _pair_counts(keys, sm)
    return {(int(k >> 31), int(k & ((1 << 31) - 1))): (int(t), int(s))
            for k, t, s in zip(uk, tot, sm)}


#: Pixel pairs tested together by :func:`_adjacency` (int64 / float32 arrays of this
#: length stay in the L2 cache).
_PAIR_BATCH = 1 << 15


class _PairBatches:
    """Pixel pairs gathered shift by shift, handed on in batches of about _PAIR_BATCH.

    ``add(ia, *extra)`` appends ``(chunk, *extra)`` for chunks of at most _PAIR_BATCH
    of the first ends' flat indices ``ia``; once the gathered pairs reach _PAIR_BATCH
    they go to ``flush(batch)`` (a list of those tuples); ``close()`` flushes the rest.
    """

    def __init__(self, flush):
        self._flush, self._batch, self._n = flush, [], 0

    def add(self, ia: np.ndarray, *extra) -> None:
        for s0 in range(0, len(ia), _PAIR_BATCH):
            part = ia[s0:s0 + _PAIR_BATCH]
            self._batch.append((part, *extra))
            self._n += len(part)
            if self._n >= _PAIR_BATCH:
                self.close()

    def close(self) -> None:
        if self._batch:
            self._flush(self._batch)
        self._batch, self._n = [], 0


def _adjacent_pairs(batch, X, Y, Z, NX, NY, NZ, ef, sf, k3, focal, noise):
    """Pair keys and smooth flags of the continuous pairs in ``batch`` (see :func:`_adjacency`).

    ``batch`` holds ``(ia, off, dist / focal, mid)`` per shift: the flat indices of the
    first ends, the flat offset to the second ends, the step length over the focal
    length (float32) and the flat offset of the midpoint (None for adjacent pixels).
    """
    lens = [len(v[0]) for v in batch]
    ia = np.concatenate([v[0] for v in batch])
    ib = ia + np.repeat(np.array([v[1] for v in batch], np.int64), lens)
    dx = X[ib] - X[ia]
    dy = Y[ib] - Y[ia]
    za = Z[ia]
    dz = Z[ib] - za
    tol = k3 * effective_sigma_m(za, focal, noise).astype(np.float32) \
        + np.repeat(np.array([v[2] for v in batch], np.float32), lens) * za
    ca = np.abs(NX[ia] * dx + NY[ia] * dy + NZ[ia] * dz)
    cb = np.abs(NX[ib] * dx + NY[ib] * dy + NZ[ib] * dz)
    cont = np.maximum(ca, cb) <= tol  # a missing normal at either end: False
    has_mid = np.repeat(np.array([v[3] is not None for v in batch]), lens)
    mid_off = np.repeat(np.array([0 if v[3] is None else v[3] for v in batch], np.int64), lens)
    ia, ib, has_mid, mid_off = ia[cont], ib[cont], has_mid[cont], mid_off[cont]
    x, y = sf[ia].astype(np.int64), sf[ib].astype(np.int64)
    keys = np.minimum(x, y) * (1 << 31) + np.maximum(x, y)
    # smooth: neither end nor the midpoint is a raw normal edge
    sm = ~(ef[ia] | ef[ib])
    im = (ia + mid_off)[has_mid]
    sm[has_mid] &= ~ef[im] & (NX[im] == NX[im])  # a real normal there
    return keys, sm


def _pair_counts(keys: np.ndarray, smooth: np.ndarray):
    """Unique pair keys, pairs per key and smooth pairs per key.

    The same as ``np.unique(keys, return_inverse=True)`` and two bincounts over the
    inverse, but with the smooth flag as the lowest bit of one plain sort (no
    inverse index): 3.5x faster on the million pixel pairs of a cluttered real scan.

    Parameters
    ----------
    keys : ndarray (N,) int64
        Non-negative pair keys below 2**62.
    smooth : ndarray (N,) bool

    Returns
    -------
    uk : ndarray (U,) int64
    tot, sm : ndarray (U,) int64
    """
    s = np.sort(keys * 2 + smooth)
    if len(s) == 0:
        return keys[:0], np.zeros(0, np.int64), np.zeros(0, np.int64)
    first = np.empty(len(s), bool)
    first[0] = True
    np.not_equal(s[1:], s[:-1], out=first[1:])
    u2 = s[first]
    c2 = np.diff(np.append(np.flatnonzero(first), len(s)))
    k = u2 >> 1
    fk = np.empty(len(k), bool)
    fk[0] = True
    np.not_equal(k[1:], k[:-1], out=fk[1:])
    grp = np.cumsum(fk) - 1
    tot = np.bincount(grp, c2).astype(np.int64)
    sm = np.bincount(grp, c2 * (u2 & 1)).astype(np.int64)
    return k[fk], tot, sm


def _scaled_noise(noise: SensorNoise, planes, cnt, focal, n_big: int = 3,
                  min_points: int = 50) -> SensorNoise:
    """The noise model scaled by the smallest RMS/prediction ratio of the largest segments."""
    idx = [i for i in np.argsort(-np.asarray(cnt)) if planes[i] is not None][:n_big]
    if not idx:
        return noise
    # an RMS from n points is known to 1/sqrt(2n): segments of fewer than min_points
    # (10 %) do not scale the model (a 45-point patch once cut it to 0.4 of the truth)
    idx = [i for i in idx if cnt[i] >= min_points] or idx[:1]
    ratios = [planes[i].rms_m / max(_noise_of(planes[i], focal, noise), 1e-9) for i in idx]
    k = float(np.clip(min(ratios), 0.35, 4.0))
    return replace(noise, a_m=noise.a_m * k, b_per_m=noise.b_per_m * k, c_m=noise.c_m * k,
                   lateral_px=noise.lateral_px * k, lateral_angle_px=noise.lateral_angle_px * k,
                   disparity_step_px=noise.disparity_step_px * k)


# _noise_of results of the current scan, keyed by the identities of plane and noise
# (both kept in the entry, so an id cannot be reused while its entry lives); cleared at
# the start of every segment_depth call.  A hit returns the value the same code gave.
_NOISE_CACHE: dict = {}


def _noise_of(plane: Plane, focal, noise, z_std_m: float = 0.0) -> float:
    """Expected point-to-plane noise of a plane's points (axial + quantisation), metres.

    ``z_std_m`` is the spread of the points' depths: the noise grows with depth, so
    the expected RMS of a plane that spans metres (a table seen at a slant) is
    ``sqrt(E[sigma(z)^2])``, taken by 3-point Gauss quadrature over a uniform depth
    range of that standard deviation.
    """
    key = (id(plane), id(noise), float(focal), float(z_std_m))
    hit = _NOISE_CACHE.get(key)
    if hit is not None and hit[0] is plane and hit[1] is noise:
        return hit[2]
    value = _noise_of_uncached(plane, focal, noise, z_std_m)
    if len(_NOISE_CACHE) > 4096:
        _NOISE_CACHE.clear()
    _NOISE_CACHE[key] = (plane, noise, value)
    return value


def _noise_of_uncached(plane: Plane, focal, noise, z_std_m: float = 0.0) -> float:
    if type(noise) is SensorNoise:
        return _noise_of_point(plane, float(focal), noise, float(z_std_m))
    c = np.asarray(plane.centroid_m)
    zc = max(float(c[2]), 0.1)
    ray = c / max(np.linalg.norm(c), 1e-9)
    theta = float(np.arccos(np.clip(abs(ray @ plane.normal), 0.0, 1.0)))
    if z_std_m > 0.0:
        half = np.sqrt(3.0) * z_std_m
        zs = np.maximum(zc + half * np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)]), 0.1)
        wts = np.array([5.0, 8.0, 5.0]) / 18.0
    else:
        zs, wts = np.array([zc]), np.array([1.0])
    # along the normal: an axial error counts cos(theta), a lateral one sin(theta) z / f
    ax = effective_sigma_m(zs, focal, noise, theta) * np.cos(theta)
    lat = float(noise.sigma_lateral_px(theta)) * zs / focal * np.sin(theta)
    return float(np.sqrt(np.sum(wts * (ax ** 2 + lat ** 2))))


def _noise_of_point(plane: Plane, focal: float, noise: SensorNoise,
                    z_std_m: float = 0.0) -> float:
    """:func:`_noise_of_uncached` for a :class:`SensorNoise` itself, on Python floats.

    The same value, bit for bit: the sensor model's scalar form
    (:func:`perception.sensor._effective_sigmas_scalar` and
    :func:`~perception.sensor._sigma_lateral_px_scalar`, equal to the array forms)
    at the same depths, numpy's own ``arccos``, ``cos`` and ``sin`` on the same
    scalars, the same IEEE operations in the same order for the projection on the
    normal (the three quadrature terms summed left to right, as ``np.sum`` adds
    three), without the small arrays' and the wrappers' overhead (~45-80 us a call,
    20-40 calls a scan).
    """
    c = np.asarray(plane.centroid_m)
    zc = max(float(c[2]), 0.1)
    nrm = c.dot(c)                               # np.linalg.norm's sum for a 1-D array
    ray = c / max(np.sqrt(nrm), 1e-9)
    cosr = abs(ray @ plane.normal)
    # np.clip(x, 0, 1) of a non-negative x (NaN stays NaN)
    cosr = 1.0 if cosr > 1.0 else cosr
    theta = float(np.arccos(cosr))
    if z_std_m > 0.0:
        half = np.sqrt(3.0) * z_std_m
        k = float(np.sqrt(0.6))
        zs = [max(zc + half * -k, 0.1), max(zc + half * 0.0, 0.1), max(zc + half * k, 0.1)]
        wts = [5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0]
    else:
        zs, wts = [zc], [1.0]
    sig = _effective_sigmas_scalar(zs, focal, noise, theta)
    lat_px = _sigma_lateral_px_scalar(noise, theta)
    cos_t, sin_t = float(np.cos(theta)), float(np.sin(theta))
    total = None
    for zi, wi, si in zip(zs, wts, sig):
        # along the normal: an axial error counts cos(theta), a lateral one sin(theta) z / f
        ax = si * cos_t
        lat = lat_px * zi / focal * sin_t
        term = wi * (ax * ax + lat * lat)
        total = term if total is None else total + term
    return float(np.sqrt(total))


def _zstd(n, s1, s2) -> float:
    """Standard deviation of the depths from a segment's moments, metres."""
    if n < 2:
        return 0.0
    zm = s1[2] / n
    return float(np.sqrt(max(s2[2, 2] / n - zm * zm, 0.0)))


def _coplanar(a: Plane, b: Plane, deg, focal, noise, p) -> bool:
    if a is None or b is None:
        return False
    if float(np.clip(a.normal @ b.normal, -1, 1)) < np.cos(np.deg2rad(deg)):
        return False
    tol = p.grow_sigma * max(_noise_of(a, focal, noise), _noise_of(b, focal, noise)) * 2.0
    return abs(a.distance(b.centroid_m[None])[0]) <= tol and \
        abs(b.distance(a.centroid_m[None])[0]) <= tol


def _is_curved(plane: Plane, focal, noise, p, z_std_m: float = 0.0) -> bool:
    return plane.rms_m > p.curved_factor * _noise_of(plane, focal, noise, z_std_m)


def _width(n, s1, s2) -> float:
    """In-plane width of a segment across its long axis, metres (2 sqrt(3) x middle std)."""
    if n < 3:
        return 0.0
    mean = s1 / n
    cov = s2 / n - np.outer(mean, mean)
    ev = np.linalg.eigvalsh(cov)
    return float(2.0 * np.sqrt(3.0 * max(ev[1], 0.0)))


def _bend_rms(plane: Plane, n: int, sig: float) -> float:
    """The most of a flat piece's plane RMS that a bend of the surface may hide, metres.

    An RMS from ``n`` points is known to its 3-sigma scatter ``e = 3 / sqrt(2 n)``
    (``n`` at most :data:`_ONE_PLANE_POINTS`): the piece's RMS is at most ``rms (1 + e)``,
    and the noise explains at least ``min(sig, rms) (1 - e)`` of it (the RMS itself
    when the model overstates the noise); the bend's share of the mean square is at
    most the difference of their squares.

    Parameters
    ----------
    plane : Plane
        The piece's fitted plane (``rms_m`` in metres).
    n : int
        The piece's point count.
    sig : float
        The noise model's sigma for the piece, metres.

    Returns
    -------
    float
        ``sqrt((rms (1 + e))^2 - (min(sig, rms) (1 - e))^2)``, metres.
    """
    e = 3.0 / np.sqrt(2.0 * max(min(float(n), _ONE_PLANE_POINTS), 1.0))
    low = min(sig, plane.rms_m) * (1.0 - e)
    return float(np.sqrt(max((plane.rms_m * (1.0 + e)) ** 2 - low ** 2, 0.0)))


def _noise_holds(planes, counts, focal, noise, n_big: int = 3) -> bool:
    """Does the noise model hold for the scan's largest planar pieces?

    The median ratio of plane RMS to the model's sigma over the ``n_big`` largest
    pieces (of at least 50 points) is at least 0.7.  The model is scaled to the data
    (``_scaled_noise``) but not below 0.35 of the sensor's: a noise-free scan's flat
    faces fit far below it, and the model is then no lower bound of the noise.

    Parameters
    ----------
    planes : list of Plane or None
        The pieces' planes.
    counts : array of int
        Their point counts.
    focal : float
        Focal length, pixels.
    noise : SensorNoise
        Depth-noise model (as scaled to the scan).

    Returns
    -------
    bool
        True when the median ratio (dimensionless) is at least 0.7.
    """
    idx = [i for i in np.argsort(-np.asarray(counts)) if planes[i] is not None and
           counts[i] >= 50][:n_big]
    if not idx:
        return False
    return float(np.median([planes[i].rms_m / max(_noise_of(planes[i], focal, noise), 1e-12)
                            for i in idx])) >= 0.7


def _smooth_join(pa, pb, ra, rb, sm, tot, cos_ab, mc, ms1, ms2, n_total, widths, focal,
                 noise, p, pieces=None, noise_holds: bool = False) -> bool:
    """Whether two pieces that are not near-parallel join as one smooth surface.

    Smooth joins link neighbours in normal space (the arcs of a cylinder, the
    patches of a sphere), never faces that meet at a crease: no raw normal edge
    along the contact, and an angle between the pieces that one smooth surface can
    make.  An arc of chord w on radius R has a sagitta w^2 / (8 R) and a plane RMS
    of 0.3 sagitta, so a piece flat to within s (noise or its own RMS) lies on a
    radius R >= w^2 / (27 s), which turns by at most d / R between centroids d
    apart; ``s`` is, when the noise model holds for the scan (``noise_holds``,
    :func:`_noise_holds`) and fewer than half of the contact's pairs are smooth, the
    most of each flat piece's RMS that the noise does not explain
    (:func:`_bend_rms`), else the larger of the pieces' noise and RMS.  Big
    flat walls whose crease draws no edge (grazing views) fail this; arcs of a
    cylinder pass.  ``widths`` caches :func:`_width` per root.  ``pieces``: the
    planes of the two segments whose contact this is (the roots' planes ``pa``,
    ``pb`` are their unions so far).
    """
    # a piece holding a quarter of the scan is the support or a wall: never curved
    if max(mc[ra], mc[rb]) > 0.25 * n_total:
        return False
    na, nb = _noise_of(pa, focal, noise), _noise_of(pb, focal, noise)
    # Highly curved small surfaces (a 6 cm sphere) draw Ückermann edges everywhere;
    # two pieces that both show their curvature in the plane RMS may join anyway.
    # The contact's own two segments must show it too: two unions of many shards (a
    # whole can side, a whole ball) are curved by their size, and a few pixel pairs
    # where the ball touches the can would join them.
    bent = pa.rms_m >= 1.5 * na and pb.rms_m >= 1.5 * nb
    if bent and pieces is not None:
        bent = all(q is not None and q.rms_m >= 1.5 * _noise_of(q, focal, noise)
                   for q in pieces)
    if not (sm >= (1.0 - p.smooth_fraction) * tot or bent):
        return False
    # every piece that is flat (RMS within 1.2 noise) bounds the curvature by its
    # width; a piece already curved does not (a table, metres wide and flat to
    # millimetres, joins nothing smoothly; the arcs of a cylinder do).  Where the noise
    # model holds and normal edges mark most of the contact (a crease, unless the
    # pieces' flatness allows the turn), a bend can hide in a flat piece's RMS only
    # beyond its noise (_bend_rms): two flat faces of a prism 40 deg apart, edges along
    # 70 % of their contact, do not pass as arcs (a real bottle's rounded corner,
    # smooth along 70-90 % of it, still does)
    s_eff = max(na, nb, pa.rms_m, pb.rms_m)
    max_rad = np.deg2rad(70.0)
    dcent = None
    for r_, pl_, n_ in ((ra, pa, na), (rb, pb, nb)):
        if pl_.rms_m <= 1.2 * n_:
            if r_ not in widths:
                widths[r_] = _width(mc[r_], ms1[r_], ms2[r_])
            if dcent is None:
                dcent = float(np.linalg.norm(pa.centroid_m - pb.centroid_m))
            s_ = _bend_rms(pl_, mc[r_], n_) if noise_holds and 2 * sm < tot else s_eff
            max_rad = min(max_rad, 27.0 * s_ * dcent / max(widths[r_], 1e-3) ** 2)
    return cos_ab >= np.cos(max_rad)


#: :func:`_one_plane` takes the RMS scatter of an estimate from at most this many
#: points (the floor of the test's tolerance, for real surfaces that are not exact planes).
_ONE_PLANE_POINTS = 1500


def _one_plane(merged: Plane, a: Plane, b: Plane, na: int, nb: int) -> bool:
    """Does one plane explain two pieces about as well as their own planes do?

    Two pieces of one plane leave the union's plane an RMS no larger than the
    pieces' pooled RMS (their own fits), up to the scatter of an RMS estimate
    (``1 / sqrt(2 n)``, 3 sigmas, ``n`` at most :data:`_ONE_PLANE_POINTS`).  Two
    parallel planes a step ``d`` apart add ``fa fb d^2`` to the union's mean
    square (``fa``, ``fb``: the pieces' shares of the points; less what a tilt of
    the union's plane takes up): the tops of two boxes 5 mm apart in height, with
    equal shares, raise it by 6 mm^2, more than the square of the 2.2 mm noise at
    1.2 m, while the per-point tolerance of :func:`_coplanar` (6 noise sigmas)
    lets them pass.  Only asked of pieces that are :func:`_parallel`: pieces of a
    real surface that is not quite a plane turn against each other instead.

    Parameters
    ----------
    merged : Plane
        The least-squares plane of the union.
    a, b : Plane
        The pieces' own planes.
    na, nb : int
        The pieces' point counts.

    Returns
    -------
    bool
        True when the union's plane RMS (metres) is at most the pooled RMS times
        ``1 + 3 / sqrt(2 min(na + nb, _ONE_PLANE_POINTS))``: the pieces may be one
        plane.  False: a step (or another misfit) between them raises the union's RMS
        beyond an RMS estimate's scatter.
    """
    n = max(na + nb, 1)
    pooled = np.sqrt((na * a.rms_m ** 2 + nb * b.rms_m ** 2) / n)
    return merged.rms_m <= pooled * (1.0 + 3.0 / np.sqrt(2.0 * min(n, _ONE_PLANE_POINTS)))


def _tilt_sigma(plane: Plane, moments) -> float:
    """Standard error of a fitted plane's normal direction, radians.

    A plane through ``n`` points scattered ``rms`` off it (its own residual: the
    noise model can overstate the scatter, as on a real scan read at the wrong
    depth scale), whose in-plane extent has the smaller variance ``lam``
    (``moments``: count, sums, sums of outer products), tilts by
    ``rms / sqrt(n lam)`` about its long axis.

    Parameters
    ----------
    plane : Plane
        The fitted plane; its ``rms_m`` (metres) is the points' scatter off it.
    moments : tuple
        The points' count, sum (3,) in metres and sum of outer products (3, 3) in
        square metres.

    Returns
    -------
    float
        The standard error of the normal's direction, radians (``inf`` for fewer
        than 3 points).
    """
    n, s1_, s2_ = moments
    n = float(n)
    if n < 3:
        return np.inf
    mean = s1_ / n
    ev = np.linalg.eigvalsh(s2_ / n - np.outer(mean, mean))
    return float(plane.rms_m / np.sqrt(n * max(ev[1], 1e-12)))


def _parallel(a: Plane, b: Plane, ma, mb) -> bool:
    """Are two fitted planes parallel within their normals' standard errors (3 sigmas)?

    Two pieces of one surface that is not quite a plane (a real table, a bent
    cardboard face) turn against each other by more than their fits resolve; two
    parallel planes (the tops of two boxes of about one height) do not.

    Parameters
    ----------
    a, b : Plane
        The pieces' fitted planes.
    ma, mb : tuple
        The pieces' moments (count, sums in metres, sums of outer products in square
        metres), for :func:`_tilt_sigma`.

    Returns
    -------
    bool
        True when the angle between the normals (either sign) is at most 3 times the
        combined standard error of their directions (radians, :func:`_tilt_sigma`
        of each, in quadrature): the fits do not resolve a turn between the pieces.
    """
    ang = float(np.arccos(np.clip(abs(float(a.normal @ b.normal)), -1.0, 1.0)))
    return ang <= 3.0 * float(np.hypot(_tilt_sigma(a, ma), _tilt_sigma(b, mb)))


def _step_resolved(a: Plane, b: Plane, ma, mb) -> bool:
    """Do two parallel pieces' fits resolve a step between their planes (3 sigmas)?

    Each piece's plane predicts the other's centroid to within its offset's standard
    error (``rms / sqrt(n)``) and its tilt's (:func:`_tilt_sigma`) times the lever
    between the centroids; the tops of two objects a few mm apart in height are
    that far off each other's plane both ways, pieces of one plane are not.

    Parameters
    ----------
    a, b : Plane
        The pieces' fitted planes.
    ma, mb : tuple
        The pieces' moments (count, sums in metres, sums of outer products in square
        metres).

    Returns
    -------
    bool
        True when each plane misses the other piece's centroid by more than 3
        standard errors (metres: the offset's ``rms / sqrt(n)`` and the tilt's
        standard error times the centroids' distance, in quadrature): the two are
        parallel planes a step apart.  False when either plane passes within them.
    """
    lever = float(np.linalg.norm(a.centroid_m - b.centroid_m))
    for p_, m_, q in ((a, ma, b), (b, mb, a)):
        sig = np.hypot(p_.rms_m / np.sqrt(max(float(m_[0]), 1.0)), _tilt_sigma(p_, m_) * lever)
        if abs(float(p_.distance(q.centroid_m[None])[0])) <= 3.0 * sig:
            return False
    return True


def _step_beyond_turn(a: Plane, b: Plane, ma, mb) -> bool:
    """Is the step between two near-parallel pieces more than their turn explains (3 sigmas)?

    Two pieces of one surface that turns by ``phi`` between them (a crease or a
    gentle bend, the pieces on either side of it) lie on planes whose distances to
    each other's centroids add up to at most ``lever sin(phi)`` (``lever``: the
    distance between the centroids; each distance is the other piece's distance
    from the fold times ``sin(phi)``, and the two distances from the fold add up to
    about the lever).  Two surfaces a step apart (the tops of two objects 5-10 mm
    apart in height, fitted at slightly different tilts) add the step to both
    distances.  The test asks the excess ``|d_ab| + |d_ba| - lever sin(phi)`` to
    exceed 3 standard errors: each distance's (offset ``rms / sqrt(n)`` and tilt
    times the lever, as in :func:`_step_resolved`) and the turn's (the two tilts'
    standard errors, in quadrature, times the lever), and the step it implies (half
    the excess: the two distances hold it once each) to be at least the pieces'
    per-point scatter (the larger plane RMS): the sensor's errors are correlated
    over a small piece (disparity steps, the normal window), so two narrow pieces
    of one face can sit a millimetre or two off each other's planes, more than
    ``rms / sqrt(n)`` allows.

    Parameters
    ----------
    a, b : Plane
        The pieces' fitted planes.
    ma, mb : tuple
        The pieces' moments (count, sums in metres, sums of outer products in square
        metres), for :func:`_tilt_sigma`.

    Returns
    -------
    bool
        True when the summed centroid-to-plane distances (metres) exceed
        ``lever sin(phi)`` by more than 3 combined standard errors and by more than
        twice the larger plane RMS: a step between two surfaces, not one surface
        that turns.
    """
    lever = float(np.linalg.norm(a.centroid_m - b.centroid_m))
    phi = float(np.arccos(np.clip(abs(float(a.normal @ b.normal)), 0.0, 1.0)))
    ta, tb = _tilt_sigma(a, ma), _tilt_sigma(b, mb)
    if not (np.isfinite(ta) and np.isfinite(tb)):
        return False
    d_ab = abs(float(a.distance(b.centroid_m[None])[0]))
    d_ba = abs(float(b.distance(a.centroid_m[None])[0]))
    var = (a.rms_m ** 2 / max(float(ma[0]), 1.0) + (ta * lever) ** 2 +
           b.rms_m ** 2 / max(float(mb[0]), 1.0) + (tb * lever) ** 2 +
           (ta ** 2 + tb ** 2) * lever ** 2)
    excess = d_ab + d_ba - lever * np.sin(phi)
    return excess > 3.0 * np.sqrt(var) and excess > 2.0 * max(a.rms_m, b.rms_m)


def _merge(seg, nseg, cnt, s1, s2, planes, pairs, coplanar_deg, p, focal, noise):
    """Union coplanar neighbours and smooth neighbours; classify planar vs curved."""
    uf = _UnionFind(nseg)
    # members' moments per root are recomputed after each union to test fits
    mc, ms1, ms2 = cnt.astype(np.int64).copy(), s1.copy(), s2.copy()

    cache: dict = {}
    widths: dict = {}          # _width of a root's moments, dropped with the root's fit

    def fit(i):
        if i not in cache:
            cache[i] = plane_from_moments(int(mc[i]), ms1[i], ms2[i]) if mc[i] >= 3 else None
        return cache[i]

    order = sorted(pairs.items(), key=lambda kv: -kv[1][0])
    n_total = float(cnt.sum())
    holds = _noise_holds(planes, cnt, focal, noise)
    min_contact = 3
    for (a, b), (tot, sm) in order:
        if tot < min_contact:
            continue
        ra, rb = uf.find(a), uf.find(b)
        if ra == rb:
            continue
        pa, pb = fit(ra), fit(rb)
        if pa is None or pb is None:
            continue
        # Near-parallel pieces join only if the merged plane fits, others only smoothly:
        # each test is computed only on its side (the decision is the same).
        cos_ab = float(pa.normal @ pb.normal)
        close = cos_ab >= np.cos(np.deg2rad(coplanar_deg))
        if close:  # parallel is not enough: each centroid must lie on the other's plane
            n_m, s1_m, s2_m = int(mc[ra] + mc[rb]), ms1[ra] + ms1[rb], ms2[ra] + ms2[rb]
            merged = plane_from_moments(n_m, s1_m, s2_m)
            join = (not _is_curved(merged, focal, noise, p, _zstd(n_m, s1_m, s2_m))
                    and _coplanar(pa, pb, coplanar_deg, focal, noise, p))
            # ... and when their fits resolve no turn between them, one plane must explain
            # the two as well as their own planes do: two parallel planes a step apart
            # (the tops of two objects of about one height) pass the per-point tolerance,
            # not the residual test (a test that needs the noise model to hold for the
            # pieces: one fitting its plane below 0.6 noise sigmas, as in _crease_band,
            # is left to _coplanar)
            ma_, mb_ = (mc[ra], ms1[ra], ms2[ra]), (mc[rb], ms1[rb], ms2[rb])
            par = join and _parallel(pa, pb, ma_, mb_)
            if par and min(pa.rms_m / _noise_of(pa, focal, noise),
                           pb.rms_m / _noise_of(pb, focal, noise)) >= 0.6 and \
                    (not _one_plane(merged, pa, pb, int(mc[ra]), int(mc[rb])) or
                     _step_resolved(pa, pb, ma_, mb_)):
                join = False
            # ... and when they do turn, the turn must explain the step between them (both
            # pieces at least a reportable curved surface, twice the smallest face across:
            # a real face bends at its rim, and a piece of a smallest face there lies a few
            # mm off the face's plane, as a real cardboard box's does)
            elif join and not par and min(mc[ra], mc[rb]) >= (2.0 * p.min_face_m * focal / max(
                    float(merged.centroid_m[2]), 0.1)) ** 2 and \
                    _step_beyond_turn(pa, pb, ma_, mb_):
                join = False
        else:
            join = _smooth_join(pa, pb, ra, rb, sm, tot, cos_ab, mc, ms1, ms2, n_total,
                                widths, focal, noise, p, pieces=(planes[a], planes[b]),
                                noise_holds=holds)
        if join:
            uf.union(ra, rb)
            r = uf.find(ra)
            o = rb if r == ra else ra
            mc[r] += mc[o]
            ms1[r] += ms1[o]
            ms2[r] += ms2[o]
            cache.pop(r, None)
            cache.pop(o, None)
            widths.pop(r, None)
            widths.pop(o, None)
    roots = uf.roots()
    uniq, region_of = np.unique(roots, return_inverse=True)
    nreg = len(uniq)
    rc = np.bincount(region_of, cnt, minlength=nreg).astype(np.int64)
    r1 = np.zeros((nreg, 3))
    r2 = np.zeros((nreg, 3, 3))
    np.add.at(r1, region_of, s1)
    np.add.at(r2, region_of, s2)
    reg_planes, reg_curved = planes_from_moments(rc, r1, r2), []
    for r in range(nreg):
        pl = reg_planes[r]
        reg_curved.append(bool(pl is not None and
                               _is_curved(pl, focal, noise, p, _zstd(rc[r], r1[r], r2[r]))))
    regions = [np.flatnonzero(region_of == r) for r in range(nreg)]
    return regions, region_of, reg_planes, np.array(reg_curved, bool), (rc, r1, r2)


# ============================================================================ curved shards
def _depth_contact(labels, cand, z, focal, noise, gap_px) -> dict:
    """Pixel-pair counts of candidate regions that touch in the image without a depth jump.

    Pairs 1, 2, ``gap/2`` and ``gap`` pixels apart (the edge bands between pieces)
    with different candidate labels count when their depths differ by at most
    ``3 sqrt2`` noise sigmas plus three pixel footprints per step (surfaces up to
    about 70 deg from the image plane).

    Returns
    -------
    dict
        ``{(a, b): count}`` with a < b.
    """
    ok = _lookup(np.append(np.asarray(cand, bool), False), labels)  # label -1 reads False
    box = _valid_box(ok)
    if box is None:
        return {}
    # pairs of candidate pixels lie within the candidates' bounding box
    y0, y1, x0, x1 = box
    lab = np.ascontiguousarray(labels[y0:y1, x0:x1], dtype=np.int32)
    zc = np.ascontiguousarray(z[y0:y1, x0:x1], dtype=np.float32)
    ok = ok[y0:y1, x0:x1] & np.isfinite(zc)
    oku8 = ok.view(np.uint8)
    ww = lab.shape[1]
    labf, zf = lab.reshape(-1), zc.reshape(-1)
    # The pairs of several shifts (flat indices of the first ends in the box, offset to
    # the second ends, step length) are found with OpenCV masks and tested together in
    # batches of about _PAIR_BATCH pairs (as in _adjacency).
    keys: list = []

    def flush(batch):
        lens = [len(v[0]) for v in batch]
        ia = np.concatenate([v[0] for v in batch])
        ib = ia + np.repeat(np.array([v[1] for v in batch], np.int64), lens)
        za, zb = zf[ia].astype(np.float64), zf[ib].astype(np.float64)
        # |zb - za| <= 3 sqrt2 sigma(za) + 3 dist za / focal; the noise term (>= 0) only
        # adds, so the pairs within the footprint term pass without it
        tol = 3.0 * np.repeat(np.array([v[2] for v in batch]), lens) * za / focal
        dz = np.abs(zb - za)
        c = dz <= tol
        rest = np.flatnonzero(~c)
        if len(rest):
            c[rest] = dz[rest] <= 3.0 * np.sqrt(2.0) * effective_sigma_m(za[rest], focal, noise) \
                + tol[rest]
        x, y = labf[ia[c]].astype(np.int64), labf[ib[c]].astype(np.int64)
        keys.append(np.minimum(x, y) * (1 << 31) + np.maximum(x, y))

    batches = _PairBatches(flush)
    for step in sorted({1, 2, max(2, gap_px // 2), max(2, gap_px)}):
        for a, b, dist in _shift_pairs(lab, step):
            # different labels, both candidates
            m = cv2.compare(lab[a], lab[b], cv2.CMP_NE)
            cv2.bitwise_and(m, oku8[a], dst=m)
            cv2.bitwise_and(m, oku8[b], dst=m)
            nz = cv2.findNonZero(m)              # (x, y)
            if nz is None:
                continue
            nz = nz.reshape(-1, 2)
            ia = nz[:, 1].astype(np.int64)
            ia += a[0].start
            ia *= ww
            ia += nz[:, 0]
            ia += a[1].start
            off = (b[0].start - a[0].start) * ww + (b[1].start - a[1].start)
            batches.add(ia, off, dist)
    batches.close()
    if not keys:
        return {}
    uk, cnt = np.unique(np.concatenate(keys), return_counts=True)
    return {(int(k >> 31), int(k & ((1 << 31) - 1))): int(c) for k, c in zip(uk, cnt) if c >= 3}


def _split_occlusions(seg, labels, region_of, reg_planes, reg_curved, reg_moments, is_support,
                      cloud, focal, noise, p, min_share: float = 0.5):
    """Split object regions whose segments form separated groups (occlusions, gaps).

    Two balls, or a ball and a can, seen one behind the other can be joined into one
    curved region when a few pixel pairs along their image contact look smooth.  The
    segments of a curved region are linked where the pixel pairs 1 and 2 px apart
    across their contact are mostly (``min_share``) continuous in depth (within 3
    sqrt2 noise sigmas plus three pixel footprints per pixel); a group of linked
    segments with at least a curved surface's area (twice the smallest face) that
    is not linked to the rest becomes a region of its own (the smaller groups stay
    with the largest).

    The tops of two objects of the same height, one behind the other, lie on one
    plane and count as adjacent across the strip of the far object's front face
    between them (``_adjacency`` pairs pixels up to the edge-band width apart), so
    :func:`_merge` joins them.  Two segments of one planar face touch (growth fills
    the edge bands between them), so the segments of a planar object region are
    linked by at least 3 pixel pairs 1 or 2 px apart, and split the same way.

    Returns
    -------
    tuple
        ``labels, region_of, reg_planes, reg_curved, reg_moments``, the new regions
        appended.
    """
    nreg = len(reg_planes)
    cand = np.array([pl is not None and not is_support[r] for r, pl in enumerate(reg_planes)])
    nseg = len(region_of)
    segs_of = {r: np.flatnonzero(region_of == r) for r in np.flatnonzero(cand)}
    segs_of = {r: v for r, v in segs_of.items() if len(v) >= 2}
    if not segs_of:
        return labels, region_of, reg_planes, reg_curved, reg_moments
    in_cand = np.zeros(nseg + 1, bool)
    for v in segs_of.values():
        in_cand[v] = True
    curved_of = np.asarray(reg_curved, bool)[region_of]     # per segment: its region's
    ok = in_cand[seg] & (seg >= 0)               # seg -1 -> in_cand[-1], the spare slot
    rows = np.flatnonzero(ok.any(axis=1))
    cols = np.flatnonzero(ok.any(axis=0))
    win = (slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1))
    sw, okw, zw = seg[win], ok[win], cloud[win][..., 2]
    keys, cont = [], []
    for step in (1, 2):
        for a, b, dist in _shift_pairs(sw, step):
            la, lb = sw[a], sw[b]
            m = okw[a] & okw[b] & (la != lb)
            m[m] = region_of[la[m]] == region_of[lb[m]]
            if not m.any():
                continue
            za, zb = zw[a][m].astype(np.float64), zw[b][m].astype(np.float64)
            tol = 3.0 * np.sqrt(2.0) * effective_sigma_m(za, focal, noise) + 3.0 * dist * za / focal
            x, y = la[m].astype(np.int64), lb[m].astype(np.int64)
            keys.append(np.minimum(x, y) * (1 << 31) + np.maximum(x, y))
            # planar regions: the contact itself links (the depth test is for curved ones)
            cont.append((np.abs(zb - za) <= tol) | ~curved_of[x])
    # no pixel pairs at all: every segment is a group of its own
    uk, inv = np.unique(np.concatenate(keys) if keys else np.zeros(0, np.int64),
                        return_inverse=True)
    tot = np.bincount(inv, minlength=len(uk))
    good = np.bincount(inv, np.concatenate(cont).astype(np.float64) if cont else None,
                       minlength=len(uk))
    scnt = np.bincount(seg[seg >= 0], minlength=nseg)
    zs = np.array([max(float(reg_planes[region_of[x]].centroid_m[2]), 0.1) for x in range(nseg)])
    small = scnt < (p.min_face_m * focal / zs) ** 2
    # Segments of at least a smallest face link first; a smaller one (a sliver where
    # two balls touch) then joins the group it shares the most continuous pairs with,
    # so that it cannot chain two objects into one.
    uf = _UnionFind(nseg)
    links = [(int(k >> 31), int(k & ((1 << 31) - 1)), g) for k, t, g in zip(uk, tot, good)
             if g >= 3 and g >= min_share * t]
    for a, b, _g in links:
        if not (small[a] or small[b]):
            uf.union(a, b)
    best: dict = {}
    for a, b, g in links:
        for x, y in ((a, b), (b, a)):
            if small[x] and not small[y] and g > best.get(x, (0, -1))[0]:
                best[x] = (g, y)
    for x, (_g, y) in best.items():
        uf.union(x, y)
    rc, r1, r2 = (np.array(m, copy=True) for m in reg_moments)
    reg_planes, reg_curved = list(reg_planes), list(np.asarray(reg_curved, bool))
    region_of = region_of.copy()
    new_moments = []
    for r, segs in segs_of.items():
        roots = np.array([uf.find(int(x)) for x in segs])
        groups = {g: segs[roots == g] for g in np.unique(roots)}
        if len(groups) < 2:
            continue
        z_r = max(float(reg_planes[r].centroid_m[2]), 0.1)
        min_px = (2.0 * p.min_face_m * focal / z_r) ** 2
        size = {g: int(scnt[v].sum()) for g, v in groups.items()}
        big = [g for g in sorted(groups, key=lambda g: -size[g]) if size[g] >= min_px]
        if len(big) < 2:
            continue
        for g in big[1:]:
            region_of[groups[g]] = nreg + len(new_moments)
            new_moments.append(groups[g])
    if not new_moments:
        return labels, region_of, reg_planes, reg_curved, reg_moments
    labels = np.where(seg >= 0, region_of[np.maximum(seg, 0)], -1).astype(np.int32)
    chans = tuple(np.ascontiguousarray(cloud[..., i]).reshape(-1) for i in range(3))
    touched = sorted(set(segs_of) | set(range(nreg, nreg + len(new_moments))))
    cnt, s1, s2 = _moments(labels.reshape(-1), chans, nreg + len(new_moments))
    rc = np.concatenate([rc, np.zeros(len(new_moments), rc.dtype)])
    r1 = np.concatenate([r1, np.zeros((len(new_moments), 3))])
    r2 = np.concatenate([r2, np.zeros((len(new_moments), 3, 3))])
    reg_planes += [None] * len(new_moments)
    reg_curved += [False] * len(new_moments)
    for r in touched:
        rc[r], r1[r], r2[r] = cnt[r], s1[r], s2[r]
        pl = plane_from_moments(int(cnt[r]), s1[r], s2[r]) if cnt[r] >= 3 else None
        reg_planes[r] = pl
        reg_curved[r] = bool(pl is not None and
                             _is_curved(pl, focal, noise, p, _zstd(cnt[r], s1[r], s2[r])))
    return labels, region_of, reg_planes, np.array(reg_curved, bool), (rc, r1, r2)


def _curved_join(labels, region_of, reg_planes, reg_curved, reg_moments, is_support, pairs,
                 cloud, normals, focal, noise, p, gap_px: int, max_fit_points: int = 1500,
                 seg=None, support: Plane | None = None):
    """Join adjacent object regions whose union one cylinder or sphere explains.

    A small curved object (a 5 cm sphere at 1.4 m) draws normal edges all over and
    is cut into pieces that are each flat within the noise.  Two adjacent
    non-support regions are joined into one curved region when their union is not
    a plane (plane RMS above ``curved_factor`` noise sigmas, or, for two flat
    pieces, a primitive RMS below 0.75 times the union's plane RMS and a radius
    within the union's width; for any pair a radius within
    :data:`_BENT_RADIUS_WIDTHS` widths) but the better of a
    cylinder and a sphere (:func:`perception.ransac.fit_curved`) fits it within
    ``1.5`` times the larger of the pieces' expected noise and their own plane RMS
    (two faces of a box meeting at a crease leave a residual of a fraction of their
    width).  Pairs are tried by contact length, largest first, until nothing joins.

    First (given the segment labels ``seg``), object regions that are two
    objects, one seen behind the other (two balls; two tops on one plane), are
    split (:func:`_split_occlusions`).  ``support`` is the support plane (fitted to the
    ``is_support`` regions, which neither the splits nor the joins touch), for
    :func:`_curved_alone`.

    Returns
    -------
    tuple
        ``labels, region_of, reg_planes, reg_curved, reg_moments`` updated; a
        joined region keeps the smaller index, the other is left empty (count 0,
        plane None); split-off regions are appended (indices from the input count);
        and ``label_index``, the :func:`_label_index` of the returned labels when no
        join changed them (None otherwise), for :func:`_objects` to reuse.
    """
    if seg is not None:
        labels, region_of, reg_planes, reg_curved, reg_moments = _split_occlusions(
            seg, labels, region_of, reg_planes, reg_curved, reg_moments, is_support, cloud,
            focal, noise, p)
        is_support = np.concatenate([is_support,
                                     np.zeros(len(reg_planes) - len(is_support), bool)])
    fit_curved = _optional("perception.ransac", "fit_curved")
    nreg = len(reg_planes)
    if fit_curved is None or nreg < 2:
        return labels, region_of, reg_planes, reg_curved, reg_moments, None
    rc, r1, r2 = (np.array(m, copy=True) for m in reg_moments)
    reg_planes = list(reg_planes)
    reg_curved = np.array(reg_curved, bool).copy()
    cand = np.array([pl is not None and not is_support[r] for r, pl in enumerate(reg_planes)])
    contact = _depth_contact(labels, cand, cloud[..., 2], focal, noise, gap_px)
    order, starts = _label_index(labels, nreg)
    pix = {r: order[starts[r]:starts[r + 1]] for r in range(nreg) if cand[r]}
    pts_all = cloud.reshape(-1, 3)
    nrm_all = normals.reshape(-1, 3)
    rng = np.random.default_rng(p.seed)
    owner = np.arange(nreg)

    def root(r):
        while owner[r] != r:
            r = owner[r]
        return r

    def scale(r):
        return _noise_of(reg_planes[r], focal, noise)

    def face_px(r):
        return (p.min_face_m * focal / max(float(reg_planes[r].centroid_m[2]), 0.1)) ** 2

    curved_rms: dict = {}

    def own_rms(r):
        # a piece's own model residual: its plane's, or for a curved piece its
        # primitive's (a curved piece's plane RMS is its curvature, not its misfit)
        if not reg_curved[r]:
            return reg_planes[r].rms_m
        if r not in curved_rms:
            curved_rms[r] = scale(r)      # curved from _merge without a fit: the noise
        return curved_rms[r]

    # a region curved by its plane RMS alone whose points nearly all lie on one plane
    # is a face with a rim of its neighbours (a strip of the next face, the support seen
    # past its edge), not a curved surface
    for r in np.flatnonzero(cand & reg_curved):
        face = _flat_with_rim(pts_all[pix[r]], reg_planes[r], focal, noise)
        if face is not None:
            reg_curved[r] = False
            reg_planes[r] = face
    holds = _noise_holds(reg_planes, rc, focal, noise)
    changed = True
    tried: set = set()
    failed: dict = {}        # (a, b) -> (points, SSE) of the last fit that missed its bound
    while changed:
        changed = False
        agg: dict = {}
        for (a, b), v in contact.items():
            ra, rb = root(a), root(b)
            if ra != rb:
                key = (min(ra, rb), max(ra, rb))
                agg[key] = agg.get(key, 0) + v
        for (a, b), _v in sorted(agg.items(), key=lambda kv: -kv[1]):
            if (a, b, rc[a], rc[b]) in tried:     # retried once either piece has grown
                continue
            tried.add((a, b, rc[a], rc[b]))
            # two flat pieces become a curved surface only when each is at least a
            # smallest-face patch; a sliver of a fold band is too small to show a curve
            if not (reg_curved[a] or reg_curved[b]) and (rc[a] < face_px(a) or
                                                          rc[b] < face_px(b)):
                continue
            n_ab = int(rc[a] + rc[b])
            merged = plane_from_moments(n_ab, r1[a] + r1[b], r2[a] + r2[b])
            # two flat shards whose union is flat within the curved bound (a 4 cm can at
            # 1.4 m) still join when the primitive clearly beats their common plane
            bent = _is_curved(merged, focal, noise, p)
            if not bent and (reg_curved[a] or reg_curved[b]):
                continue
            # Pieces flat within the noise bound the radius (sagitta, as in _merge): an arc
            # of chord w flat to s has R >= w^2 / (27 s), so its normals turn by at most
            # 27 s d / w^2 between centroids d apart (box faces at a crease turn more).
            pa, pb = reg_planes[a], reg_planes[b]
            s_eff = max(scale(a), scale(b))
            widths = [_width(rc[r_], r1[r_], r2[r_]) for r_ in (a, b)
                      if not reg_curved[r_] and reg_planes[r_].rms_m <= 1.2 * scale(r_)]
            if widths:
                dcent = float(np.linalg.norm(pa.centroid_m - pb.centroid_m))
                turn = float(np.arccos(np.clip(pa.normal @ pb.normal, -1.0, 1.0)))
                if turn > 27.0 * s_eff * dcent / max(max(widths), 1e-3) ** 2:
                    continue
            sel = np.concatenate([pix[a], pix[b]])
            in_a = np.arange(len(sel)) < len(pix[a])
            if len(sel) > max_fit_points:
                k = rng.choice(len(sel), max_fit_points, replace=False)
                sel, in_a = sel[k], in_a[k]
            q = pts_all[sel].astype(np.float64)
            nn = nrm_all[sel].astype(np.float64)
            okp = np.isfinite(q).all(1) & np.isfinite(nn).all(1)
            if okp.sum() < 30:
                continue
            # the curved model (4-5 parameters) must explain the union at least as well
            # as the two pieces' own models (planes: 6 parameters), up to the scatter of
            # an RMS estimate (1 / sqrt(2 n), 3 sigma)
            pooled = np.sqrt((rc[a] * own_rms(a) ** 2 + rc[b] * own_rms(b) ** 2) / max(n_ab, 1))
            bound = pooled * (1.0 + 3.0 / np.sqrt(2.0 * min(n_ab, max_fit_points)))
            # ... and within the noise: pieces that already hold a crease (two faces of a
            # prism merged, plane RMS 2 sigmas) inflate the pooled bound, and a cylinder
            # through two such pieces leaves 1.4-2 sigmas (a real surface's fit <= 1.36)
            bound = min(bound, _JOIN_NOISE_FACTOR * min(scale(a), scale(b)))
            if _join_hopeless(failed.get((a, b)), n_ab, bound):
                continue
            fit = _primitive_of(q[okp], nn[okp], fit_curved, noise)
            if fit is None:
                continue
            if fit.rms_m > bound:
                # remembered: the pair's union only grows, and so does its best fit's SSE
                failed[(a, b)] = (n_ab, fit.rms_m ** 2 * n_ab)
                continue
            # ... and only when the curve is tight (radius within the union's width, a
            # sagitta of at least an eighth of it): a wide radius bending a box face
            # onto a sliver of its neighbour beats the plane through the crease
            w_ab = _width(n_ab, r1[a] + r1[b], r2[a] + r2[b])
            if not bent and (fit.rms_m > 0.75 * merged.rms_m or fit.radius_m > w_ab):
                continue
            # a bent union is curved by its plane RMS, but its primitive must still bend
            # over it (sagitta at least 1/40 of the width): a can's cap with a sliver off
            # its plane fits a sphere of metres through the cap's own flat points
            if fit.radius_m > _BENT_RADIUS_WIDTHS * w_ab:
                continue
            # ... and, where the noise model holds, a flat piece's own flatness bounds
            # the radius (R >= w^2 / (27 s), s its _bend_rms; w its narrower width, the
            # looser bound): a face joined with a sliver off its plane bends onto a radius
            # its flat points do not allow
            if holds and any(
                    not reg_curved[r_] and reg_planes[r_].rms_m <= 1.2 * scale(r_) and
                    fit.radius_m * 27.0 * _bend_rms(reg_planes[r_], rc[r_], scale(r_)) <
                    _width(rc[r_], r1[r_], r2[r_]) ** 2 for r_ in (a, b)):
                continue
            # ... and each flat piece lies on the primitive about as well as on its own
            # plane: a cylinder's cap is a disc inside the cylinder, which a union fit
            # can pass near only when the side's own (plane) RMS is its curvature
            if not _pieces_fit(fit, q[okp], in_a[okp], (a, b), reg_planes, reg_curved, scale):
                continue
            # join b into a (a failed fit of b with x bounds the fits of a with x)
            for (x, y) in [k_ for k_ in failed if b in k_]:
                n0, sse0 = failed.pop((x, y))
                o = x if y == b else y
                if o == a:
                    continue
                key = (min(o, a), max(o, a))
                if key not in failed or failed[key][1] < sse0:
                    failed[key] = (n0, sse0)
            owner[b] = a
            rc[a] += rc[b]
            r1[a] += r1[b]
            r2[a] += r2[b]
            rc[b] = 0
            r1[b] = 0.0
            r2[b] = 0.0
            reg_planes[a] = merged
            reg_planes[b] = None
            reg_curved[a] = True
            curved_rms[a] = fit.rms_m
            reg_curved[b] = False
            pix[a] = np.concatenate([pix[a], pix[b]])
            del pix[b]
            changed = True
            break
    # the regions still flat after the joins: one primitive may explain a region alone
    _curved_alone(pix, reg_planes, reg_curved, (rc, r1, r2), pts_all, nrm_all, fit_curved,
                  focal, noise, p, max_fit_points, support=support)
    if not (owner != np.arange(nreg)).any():
        return labels, region_of, reg_planes, reg_curved, (rc, r1, r2), (order, starts)
    final = np.array([root(r) for r in range(nreg)])
    region_of = final[region_of]
    labels = np.where(labels >= 0, final[np.maximum(labels, 0)], -1).astype(np.int32)
    return labels, region_of, reg_planes, reg_curved, (rc, r1, r2), None


def _flat_with_rim(q: np.ndarray, plane: Plane, focal, noise, share: float = 0.9,
                   iters: int = 3) -> Plane | None:
    """Do nearly all of a region's points lie on one plane, within the noise?

    A region curved by its plane RMS alone may be a face with a rim of other
    surfaces (a strip of its neighbour across the crease, the support seen past its
    edge): a few points centimetres off tilt its plane and raise the RMS.  Its
    points within 2.5 noise sigmas of the plane, refitted ``iters`` times (as in
    :func:`_majority_plane`; each band must hold half the points), then hold at
    least ``share`` of them and fit within 1.2 sigmas.  A curved surface spreads
    its misfit: an arc whose chord plane leaves 2.5 sigmas RMS (the curved bound)
    has a sagitta of about 8 sigmas, and a band of 5 sigmas holds at most about 80 %
    of it.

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
    share : float
        Fraction of the points the majority plane must hold.
    iters : int
        Refits of the majority plane.

    Returns
    -------
    Plane or None
        The plane fitted to the points within 2.5 sigmas of the refitted plane when
        they are at least ``share`` of the finite points and their RMS off it is at
        most 1.2 sigmas (metres, the noise of ``plane``): the face's own plane.  None:
        the region is not one plane with a rim.
    """
    sig = _noise_of(plane, focal, noise)
    q = q.astype(np.float64)
    q = q[np.isfinite(q).all(axis=1)]
    if len(q) < 20:
        return None
    pl = plane
    for _ in range(iters):
        # (the first band may hold half the points: the rim tilts the plane it starts from)
        keep = np.abs(pl.distance(q)) <= 2.5 * sig
        if keep.sum() < 0.5 * len(q):
            return None
        pl = fit_plane(q[keep])
    keep = np.abs(pl.distance(q)) <= 2.5 * sig
    if keep.sum() >= share * len(q) and \
            np.sqrt(np.mean(pl.distance(q[keep]) ** 2)) <= 1.2 * sig:
        return fit_plane(q[keep])
    return None


def _join_hopeless(prev, n_ab: int, bound_m: float, grown: float = 0.8,
                   margin: float = 1.5) -> bool:
    """Can a curved join that failed before not succeed now?

    ``prev`` is ``(points, SSE)`` of the pair's last fit that missed its RMS bound
    (None: never failed).  The pieces only grow between tries, and the best fit's
    sum of squared residuals over a superset of points is at least that over the
    subset, so the RMS now is at least ``sqrt(SSE / n_ab)``.  The retry is skipped
    when the union grew by less than ``1 / grown`` since then and that lower bound
    exceeds ``margin`` times the RMS bound ``bound_m`` (the margin covers the
    subsampled fits' scatter and their inlier refits).  Real clutter (a wall
    taking slivers one at a time) otherwise refits the same hopeless pair after
    every join.
    """
    if prev is None:
        return False
    n0, sse0 = prev
    return n0 >= grown * n_ab and sse0 / max(n_ab, 1) > (margin * bound_m) ** 2


#: A curved join's primitive may leave at most this many noise sigmas (the smaller
#: of the two pieces' expected noise) RMS: fits of real cylinders and balls split
#: into shards leave <= 1.36 sigmas on tuning scenes (seeds 1000+, 7000+), crease
#: joins of box and prism faces 1.44-1.95 (_curved_alone's bound for one region is 1.15).
_JOIN_NOISE_FACTOR = 1.4

#: A curved join's primitive radius is at most this many times the union's width
#: (:func:`_width`): a sagitta of at least 1/40 of it.
_BENT_RADIUS_WIDTHS = 5.0

#: A flat piece of a curved join may lie this many times its own plane RMS (or the
#: noise, if larger) from the joint primitive.
_PIECE_FIT_FACTOR = 1.5


def _pieces_fit(prim, q: np.ndarray, in_a: np.ndarray, ab, reg_planes, reg_curved, scale) -> bool:
    """Does a primitive fitted to two pieces explain each flat piece about as well as its plane?

    ``q`` are the fitted points, ``in_a`` marks those of piece ``ab[0]`` (the rest
    belong to ``ab[1]``).  A flat piece's RMS distance from the primitive's surface
    must be at most :data:`_PIECE_FIT_FACTOR` times the larger of its plane RMS and
    its expected noise ``scale(piece)``; curved pieces are not tested here (the
    union's RMS bounds them), nor pieces of less than a tenth of the points (a
    sliver of edge band along the boundary cannot pull the fit off the rest).
    """
    d = _surface_distance(prim, q)
    for piece, mine in ((ab[0], in_a), (ab[1], ~in_a)):
        if reg_curved[piece] or mine.sum() < 0.1 * len(q):
            continue
        bound = _PIECE_FIT_FACTOR * max(reg_planes[piece].rms_m, scale(piece))
        if float(np.sqrt(np.mean(d[mine] ** 2))) > bound:
            return False
    return True


def _surface_distance(prim, q: np.ndarray) -> np.ndarray:
    """Distances of the points ``q`` (N, 3) from a sphere's or a cylinder's surface, metres."""
    return np.abs(np.linalg.norm(radial_m(prim, q), axis=1) - prim.radius_m)


def _normal_misfit_deg(prim, q: np.ndarray, nn: np.ndarray, plane: Plane):
    """Median angles of the pixel normals ``nn`` from a primitive's and from a plane's normals.

    The primitive's normal at each point ``q`` (N, 3) is the radial direction from
    the sphere's centre or the cylinder's axis; angles ignore the sign, degrees.
    A curved surface's normals turn with it (they follow the primitive and spread
    about the plane's normal); a flat face's stay about one direction, whichever
    way a cylinder through its noisy points bends.

    Returns
    -------
    (float, float)
        Median angle from the primitive's normals, from the plane's normal.
    """
    v = radial_m(prim, q)
    v = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    c_prim = np.abs(np.einsum("ij,ij->i", v, nn))
    c_plane = np.abs(nn @ plane.normal)
    return (float(np.degrees(np.arccos(min(float(np.median(c_prim)), 1.0)))),
            float(np.degrees(np.arccos(min(float(np.median(c_plane)), 1.0)))))


def _primitive_of(q: np.ndarray, nn: np.ndarray, fit_curved, noise):
    """The better of a sphere and a cylinder through points ``q`` with normals ``nn``.

    :func:`perception.ransac.fit_curved` on finite points (metres) and unit normals;
    its sphere when it has one, else its cylinder; None when it fits neither or
    raises a :class:`~perception.errors.WreathError` (too few or degenerate points).
    """
    try:
        cs = fit_curved(CurvedSegment(id=-1, points_m=q, normals=nn, pixels=None), noise)
    except WreathError:
        return None
    return cs.sphere if cs.sphere is not None else cs.cylinder


def _curved_alone(pix, reg_planes, reg_curved, moments, pts_all, nrm_all, fit_curved, focal,
                  noise, p, max_fit_points: int = 1500, support: Plane | None = None) -> None:
    """Mark single flat-looking regions curved where a cylinder or sphere clearly fits them.

    A small can or ball (4-9 cm at 1.2-1.5 m) can come out of the merging as one
    region whose plane RMS stays below ``curved_factor`` noise sigmas (its sagitta
    is a few noise sigmas).  A region of at least a reportable curved surface (twice
    the smallest face across) whose plane RMS exceeds 1.1 noise sigmas is fitted
    (:func:`perception.ransac.fit_curved`) when the misfit is spread over it (robust
    scatter, 1.4826 times the median absolute plane residual, at least 0.85 times
    the RMS; a sliver of a neighbouring face across a crease concentrates it in a
    few pixels); it becomes curved when the primitive
    explains it within the noise (RMS at most :data:`_ALONE_NOISE_FACTOR` sigmas),
    clearly beats the plane (its RMS below the plane's by more than
    :data:`_ALONE_PLANE_SIGMAS` times the scatter of an RMS estimate from the ``n``
    fitted points, ``1 / sqrt(2 n)``), is
    tight (radius at most 2.5 times the region's width: a sagitta of at least a
    fiftieth of the width) and its normals agree with the pixel normals better
    than the plane's (median angle at most :data:`_ALONE_NORMAL_FACTOR` times the
    plane's, :func:`_normal_misfit_deg`).  Points on the ``support`` plane (within
    :func:`_support_tol_m`, as in :func:`_mostly_support`) are
    the support's rim around the object's foot, not its surface: they are left out
    of the fit and of the plane it is compared with (a few of them pull a small
    can's cylinder off to a radius of metres).  ``reg_curved`` is
    updated in place.  :func:`_curved_join` calls it after its joins, on the
    regions ``pix`` (``{region: flat pixel indices}``) that are still flat.
    """
    if fit_curved is None:
        return
    rng = np.random.default_rng(p.seed)
    rc, r1, r2 = moments
    for r, px in pix.items():
        pl = reg_planes[r]
        if pl is None or reg_curved[r]:
            continue
        zr = max(float(pl.centroid_m[2]), 0.1)
        if rc[r] < (2.0 * p.min_face_m * focal / zr) ** 2:
            continue
        sig = _noise_of(pl, focal, noise)
        if pl.rms_m < 1.1 * sig:
            continue
        sel = px if len(px) <= max_fit_points else rng.choice(px, max_fit_points, replace=False)
        q = pts_all[sel].astype(np.float64)
        nn = nrm_all[sel].astype(np.float64)
        okp = np.isfinite(q).all(1) & np.isfinite(nn).all(1)
        if okp.sum() < 30:
            continue
        # a bend spreads the plane's misfit over the region (robust scatter near the
        # RMS); a sliver of a neighbouring face across a crease puts it in a few pixels
        if 1.4826 * float(np.median(np.abs(q[okp] @ pl.normal + pl.offset_m))) < 0.85 * pl.rms_m:
            continue
        q, nn = q[okp], nn[okp]
        if support is not None:
            zz = np.maximum(q[:, 2], 0.1)
            on = np.abs(support.distance(q)) <= _support_tol_m(zz, focal, noise)
            if on.any() and len(q) - int(on.sum()) >= 30:
                q, nn = q[~on], nn[~on]
                pl = fit_plane(q)
        fit = _primitive_of(q, nn, fit_curved, noise)
        if fit is None:
            continue
        if not (fit.rms_m <= _ALONE_NOISE_FACTOR * sig and
                fit.rms_m <= (1.0 - _ALONE_PLANE_SIGMAS / np.sqrt(2.0 * len(q))) * pl.rms_m and
                fit.radius_m <= 2.5 * _width(rc[r], r1[r], r2[r])):
            continue
        # ... and the pixel normals turn with the primitive: a flat face whose points a
        # cylinder bends through (lateral jitter at its rim) keeps its normals
        d_prim, d_plane = _normal_misfit_deg(fit, q, nn, pl)
        if d_prim <= _ALONE_NORMAL_FACTOR * d_plane:
            reg_curved[r] = True


#: :func:`_curved_alone`: the primitive's RMS at most this many noise sigmas, below the
#: plane's by more than this many scatters of an RMS estimate (``1 / sqrt(2 n)``: 0.87-0.95
#: of the plane's RMS for 300-1500 points; a fixed 0.85 missed small cans' sides whose
#: plane RMS is 1.15-1.2 sigmas: a primitive within the noise leaves 0.86 of it), and its
#: normals' median misfit at most this fraction of the plane's (tuning seeds 1000+, 3000+,
#: 7000+, 8000+: small cans' sides fit within 0.98-1.12 sigmas with normal ratios
#: 0.38-0.66; the flat faces that passed the first two bounds without the normal test,
#: 0.9-2.2).
_ALONE_NOISE_FACTOR = 1.15
_ALONE_PLANE_SIGMAS = 3.0
_ALONE_NORMAL_FACTOR = 0.7


# ============================================================================ support
def _maybe_parallel(normals: np.ndarray, n: np.ndarray, deg: float) -> np.ndarray:
    """Rows of ``normals`` (K, 3; NaN rows for none) that may pass :func:`_coplanar`'s
    angle test against ``n``: the dot products of one matrix product, with a margin of
    1e-9 for their rounding against the test's own (a row left out fails the test)."""
    with np.errstate(invalid="ignore"):
        return normals @ n >= np.cos(np.deg2rad(deg)) - 1e-9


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


# ============================================================================ objects
def _objects(labels, regions, reg_planes, reg_curved, rcnt, is_support, support, pairs,
             region_of, cloud, z, valid, normals, e_raw, focal, intrinsics, noise, p, timings,
             depth_median_m=None, label_index=None):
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
            if _mostly_support(pts_all[order[starts[r]:starts[r + 1]]], support, focal, noise):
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
            grp[r] = _majority_plane(pts_all[order[starts[r]:starts[r + 1]]], reg_planes[r],
                                     focal, noise)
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
            cs = CurvedSegment(id=-1, points_m=pts_all[pix].astype(np.float64),
                               normals=nrm_all[pix], pixels=pix)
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
        return pts_all[order[starts[r]:starts[r + 1]]].astype(np.float64)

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
    face_translations = _optional("perception.fio", "face_translations") if p.outlines else None
    from .lines import face_lines
    holes = _holes(valid, focal, _depth_median(z) if depth_median_m is None else depth_median_m,
                   p)
    rays = _rays_of(intrinsics) if (intrinsics.width, intrinsics.height) == (w, h) else None
    t_outline = 0.0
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
        to = _crease_band(pts_all[pix], surf, focal, noise, p, own=reg_planes[r])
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
            pts = pts_all[pix].astype(np.float64)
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
                    cs = replace(cs, points_m=pts.copy(), normals=nrm_all[pix], pixels=pix)
                curved.append(replace(cs, id=fid, complete=complete))
                continue
            plane = reg_planes[r]
            dist = float(np.median(pts[:, 2]))
            outline = None
            t1 = _STAGE_CLOCK()
            if outline_face is not None:
                try:
                    outline = outline_face(pts, plane, noise=noise, intrinsics=intrinsics,
                                           distance_m=dist)
                except WreathError:
                    outline = None
            trans = ()
            if face_translations is not None and outline is not None:
                trans = _call_translations(face_translations, pts, plane, outline, noise,
                                           intrinsics, dist)
            t_outline += _STAGE_CLOCK() - t1
            faces.append(Face(id=fid, plane=plane, points_m=pts, pixels=pix, outline=outline,
                              complete=complete, translations=trans, distance_m=dist))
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
    pl = plane
    for _ in range(iters):
        keep = np.abs(pl.distance(q)) <= 2.5 * sig
        if keep.sum() < max(share * len(q), 3):
            return plane
        pl = fit_plane(q[keep])
    return pl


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
    q = pts_all[cpix].astype(np.float64)
    cand = (np.abs(plane.distance(q)) <= 2.5 * _noise_of(plane, focal, noise)) & \
        (nrm_all[cpix] @ plane.normal >= np.cos(np.deg2rad(deg)))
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
    behind = np.zeros_like(mm)
    hh, ww = mm.shape
    for k in range(2, reach + 1, 2):
        dy, dx = int(round(k * step[1])), int(round(k * step[0]))
        sy0, sy1 = max(0, -dy), min(hh, hh - dy)
        sx0, sx1 = max(0, -dx), min(ww, ww - dx)
        if sy1 <= sy0 or sx1 <= sx0:
            continue
        # the mask shifted by (dy, dx), ORed in place (no shifted copy)
        behind[sy0 + dy:sy1 + dy, sx0 + dx:sx1 + dx] |= mm[sy0:sy1, sx0:sx1]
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


def _support_tol_m(z_m, focal, noise):
    """How far (metres) a point at depth ``z_m`` (metres, scalar or array) may lie from
    the support plane and be on it: 3 noise sigmas plus half a pixel footprint."""
    return 3.0 * effective_sigma_m(z_m, focal, noise) + 0.5 * z_m / focal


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


def _call_translations(fn, pts, plane, outline, noise, intrinsics, dist):
    """``fn``'s translations of a face (:func:`perception.fio.face_translations`), or
    none where they cannot be found for this face (a :class:`WreathError`)."""
    try:
        return tuple(fn(pts, plane, outline, noise=noise, intrinsics=intrinsics,
                        distance_m=dist))
    except WreathError:
        return ()


# ============================================================================ completeness
def _holes(valid, focal, zmed_m: float, p):
    """Missing-data holes bigger than noise dropouts, for :func:`_complete`.

    Parameters
    ----------
    valid : ndarray (H, W) bool
        Pixels with a point.
    focal : float
        Focal length, pixels.
    zmed_m : float
        The scan's depth median (:func:`_depth_median`), metres: it sets the dropout size.
    p : SegmentParams

    Returns
    -------
    tuple
        ``(lab, stats, keep, rings)``: the 8-connected components of the missing
        pixels (int32 labels, 0 = valid), their ``cv2.connectedComponentsWithStats``
        statistics, the table ``keep`` (int32) that maps a big hole's label to
        itself and a dropout's to 0 (the hole image is ``keep[lab]``, looked up only
        in the windows :func:`_complete` reads: a full-image gather cost more than
        all of them), and an empty dict in which :func:`_hole_ring` keeps this
        scan's hole rings.
    """
    inval = (~valid).view(np.uint8) if valid.dtype == bool else (~valid).astype(np.uint8)
    n, lab, stats, _ = _cc_stats(np.ascontiguousarray(inval), 8)
    dropout_px = max((0.5 * p.min_face_m * focal / max(zmed_m, 0.1)) ** 2, 9.0)
    keep = np.arange(n, dtype=np.int32)
    keep[1:][stats[1:, cv2.CC_STAT_AREA] <= dropout_px] = 0
    return lab, stats, keep, {}


def _depth_median(z: np.ndarray) -> float:
    """Median of the finite depths of every 4th row and column of ``z`` (metres, 1.0 if none).

    :func:`segment_depth` takes it once per scan (or the normals' equal value) and passes
    it on (edge specks, :func:`_holes`).
    """
    return _median_finite(z[::4, ::4])


def _median_finite(a: np.ndarray, default: float = 1.0) -> float:
    """``np.nanmedian`` of the finite values (same value, a third of the time); default if none."""
    f = a[np.isfinite(a)]
    return float(_median_1d(f)) if len(f) else default


def _complete(pix, labels, r, plane, z, valid, holes, rays, focal, noise, p) -> bool:
    """False if the region touches the border, a hole inside it, or a nearer occluder.

    The ring around the region (its dilation by :func:`_ellipse`, less the region) is
    read as flat pixel indices (``np.nonzero`` order, the order of a boolean mask), and
    the hole labels, depths and rays at them by ``take``; a big hole's ring
    (:func:`_hole_ring`) likewise.
    """
    h, w = labels.shape
    ys, xs = np.divmod(pix, w)
    margin = 2
    ymin, ymax, xmin, xmax = int(ys.min()), int(ys.max()), int(xs.min()), int(xs.max())
    if ymin < margin or xmin < margin or ymax >= h - margin or xmax >= w - margin:
        return False
    ring_px = 3
    y0, y1 = max(ymin - ring_px - 1, 0), min(ymax + ring_px + 2, h)
    x0, x1 = max(xmin - ring_px - 1, 0), min(xmax + ring_px + 2, w)
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    m[ys - y0, xs - x0] = 1
    k = _ellipse(ring_px)
    dil = cv2.dilate(m, k)
    ry, rx = np.nonzero(dil > m)               # dilated (1) and not the region (0)
    nring = len(ry)
    if nring == 0:
        return True
    ring = ry
    ring += y0
    ring *= w
    ring += rx
    ring += x0                                 # flat indices of the ring pixels
    # Holes: a big hole whose boundary is (nearly) all this face lies inside the face;
    # holes shared with other faces or the background are creases and silhouettes.
    hlab, hstats, keep, _ = holes
    hl = keep.take(np.ravel(hlab).take(ring))
    if hl.any():
        lab_flat = np.ravel(labels)
        for hid in np.unique(hl[hl > 0]).tolist():
            hring, n_hring = _hole_ring(holes, hid, valid, k, ring_px)
            if n_hring > 0 and float(np.count_nonzero(lab_flat.take(hring) == r)) >= \
                    0.8 * float(n_hring):
                return False
    # Occluders: valid ring pixels nearer than the face's plane along their rays.
    zr = np.ravel(z).take(ring)
    ok = np.isfinite(zr)
    if rays is None or not ok.any():
        return True
    if not ok.all():
        ring, zr = ring[ok], zr[ok]
    ray = rays.reshape(-1, 3).take(ring, axis=0).astype(np.float64)
    denom = ray @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        zp = -plane.offset_m / denom
    zr = zr.astype(np.float64)
    # the plane's own extension predicts the depth: noise plus a pixel footprint per ring px
    thr = p.jump_sigma * np.sqrt(2.0) * effective_sigma_m(zr, focal, noise) + ring_px * zr / focal
    occl = np.isfinite(zp) & (zp > 0) & (zr < zp - thr)
    return not (int(occl.sum()) >= max(3, int(0.03 * nring)))


_ELLIPSES: dict = {}


def _ellipse(r: int) -> np.ndarray:
    """``cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 r + 1, 2 r + 1))``, kept (read only)."""
    k = _ELLIPSES.get(r)
    if k is None:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        k.setflags(write=False)
        _ELLIPSES[r] = k
    return k


def _hole_ring(holes, hid: int, valid, kernel, ring_px: int):
    """The valid pixels next to big hole ``hid`` (within the dilation by ``kernel``, not
    in the hole), searched in the hole's box widened by ``ring_px``: their flat pixel
    indices (ascending) and their count.

    They do not depend on the face, so each hole's ring is computed once per scan and
    kept in the ``rings`` dict of ``holes`` (:func:`_holes`, made with ``valid``) for the
    other faces around it.
    """
    hlab, hstats, _keep, rings = holes
    key = (hid, ring_px)
    got = rings.get(key)
    if got is None:
        h, w = hlab.shape
        bx, by, bw, bh = (int(v) for v in hstats[hid, :4])
        hy0, hy1 = max(by - ring_px, 0), min(by + bh + ring_px, h)
        hx0, hx1 = max(bx - ring_px, 0), min(bx + bw + ring_px, w)
        # keep[hid] == hid > 0 and keep maps no other label to hid: keep[lab] == hid
        # exactly where lab == hid
        hm = (hlab[hy0:hy1, hx0:hx1] == hid).astype(np.uint8)
        hring = (cv2.dilate(hm, kernel) > 0) & (hm == 0) & valid[hy0:hy1, hx0:hx1]
        ry, rx = np.nonzero(hring)
        idx = (ry + hy0) * w + (rx + hx0)
        got = (idx, len(idx))
        rings[key] = got
    return got


_RAYS: dict = {}


def _rays_of(intrinsics):
    """viewing_rays(intrinsics), kept for the last intrinsics (read only)."""
    r = _RAYS.get(intrinsics)
    if r is None:
        r = viewing_rays(intrinsics)
        r.setflags(write=False)
        _RAYS.clear()
        _RAYS[intrinsics] = r
    return r
