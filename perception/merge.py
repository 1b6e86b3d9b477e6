"""Step 4c of the segmentation: segments merged into faces and curved surfaces.

Coplanar neighbours are one face (one plane explains both within the noise
model; parallel planes a resolved step apart stay apart); neighbours that join
without a crease make one smooth surface, which is curved when its plane
residual is far above the noise. Adjacent object regions are joined where one
cylinder or sphere explains their union, regions separated by occluders are
split, and single flat-looking regions are marked curved where a primitive
clearly fits them.
"""
from __future__ import annotations

import cv2
import numpy as np

from .adjacency import _PairBatches
from .edges import _lookup, _valid_box
from .errors import WreathError
from .features import CurvedSegment, Plane, radial_m
from .normals import effective_sigma_m
from .planes import fit_plane, plane_from_moments, planes_from_moments
from .regions import (_UnionFind, _band_refit, _coplanar, _is_curved, _label_index, _moments,
                      _noise_of, _optional, _shift_pairs, _support_tol_m, _surface_distance,
                      _width, _zstd)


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


def _noise_holds(planes, counts, focal, noise, n_big: int = 3, curved=None) -> bool:
    """Does the noise model hold for the scan's largest planar pieces?

    The median ratio of plane RMS to the model's sigma over the ``n_big`` largest
    planar pieces (of at least 50 points; ``curved`` tells which pieces are curved
    surfaces, whose plane RMS is their curvature, not their noise) is at least 0.7.
    The model is scaled to the data (``_scaled_noise``) but not below 0.35 of the
    sensor's: a noise-free scan's flat faces fit far below it, and the model is then
    no lower bound of the noise.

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
    n_big : int
        How many of the largest planar pieces the median takes.
    curved : callable or None
        ``curved(i)`` is True when piece ``i`` is a curved surface (left out); None:
        every piece counts.

    Returns
    -------
    bool
        True when the median ratio (dimensionless) is at least 0.7.
    """
    idx = []
    for i in np.argsort(-np.asarray(counts)):
        if len(idx) == n_big or counts[i] < 50:
            break
        if planes[i] is not None and not (curved is not None and curved(int(i))):
            idx.append(i)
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
    # (_is_curved reads the plane RMS against the noise too, above curved_factor
    # sigmas with the depth spread included: leaving those pieces out can only turn
    # "holds" from True to False, when the largest pieces are bent)
    holds = _noise_holds(planes, cnt, focal, noise, curved=lambda i: _is_curved(
        planes[i], focal, noise, p, _zstd(cnt[i], s1[i], s2[i])))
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
        a region demoted to a face with a rim (:func:`_face_and_rim`) has lost its rim
        pixels (label -1) from its pixels and moments; and ``label_index``, the
        :func:`_label_index` of the returned labels when neither a join nor a rim
        changed them (None otherwise), for :func:`_objects` to reuse.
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
    # (the rim leaves the region: its pixels, its moments and its plane are the face's)
    rim_cut = False
    for r in np.flatnonzero(cand & reg_curved):
        q_r = pts_all.take(pix[r], axis=0).astype(np.float64)
        split = _face_and_rim(q_r, reg_planes[r], focal, noise)
        if split is None:
            continue
        face, rim = split
        reg_curved[r] = False
        reg_planes[r] = face
        if rim.any():
            if not rim_cut:
                labels = labels.copy()
                rim_cut = True
            labels.reshape(-1)[pix[r][rim]] = -1
            pix[r] = pix[r][~rim]
            qk = q_r[~rim]
            rc[r], r1[r], r2[r] = len(qk), qk.sum(axis=0), qk.T @ qk
    contact = _depth_contact(labels, cand, cloud[..., 2], focal, noise, gap_px)
    holds = _noise_holds(reg_planes, rc, focal, noise, curved=lambda i: bool(reg_curved[i]))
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
            q = pts_all.take(sel, axis=0).astype(np.float64)
            nn = nrm_all.take(sel, axis=0).astype(np.float64)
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
        return labels, region_of, reg_planes, reg_curved, (rc, r1, r2), \
            (None if rim_cut else (order, starts))
    final = np.array([root(r) for r in range(nreg)])
    region_of = final[region_of]
    labels = np.where(labels >= 0, final[np.maximum(labels, 0)], -1).astype(np.int32)
    return labels, region_of, reg_planes, reg_curved, (rc, r1, r2), None


#: A point of a face with a rim is rim when it lies farther than this many noise
#: sigmas from the face's plane: the face's own Gaussian noise leaves a point there
#: with probability 6e-7 (two-sided), so the tail beyond the 2.5-sigma fitting band
#: stays in the face, while the rim (a table or a neighbour's surface) lies
#: centimetres off the plane.
_RIM_SIGMAS = 5.0


def _face_and_rim(q: np.ndarray, plane: Plane, focal, noise, share: float = 0.9,
                  iters: int = 3):
    """Do nearly all of a region's points lie on one plane, within the noise, and which
    of them are the rest (the rim)?

    A region curved by its plane RMS alone may be a face with a rim of other
    surfaces (a strip of its neighbour across the crease, the support seen past its
    edge): a few points centimetres off tilt its plane and raise the RMS.  Its
    points within 2.5 noise sigmas of the plane, refitted ``iters`` times
    (:func:`perception.regions._band_refit`, as for ``_majority_plane``; each band
    must hold half the points), then hold at
    least ``share`` of them and fit within 1.2 sigmas.  A curved surface spreads
    its misfit: an arc whose chord plane leaves 2.5 sigmas RMS (the curved bound)
    has a sagitta of about 8 sigmas, and a band of 5 sigmas holds at most about 80 %
    of it.

    Parameters
    ----------
    q : ndarray (N, 3)
        The region's points, metres (rows with a non-finite coordinate are neither
        face nor rim).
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
    (Plane, ndarray (N,) bool) or None
        The face's plane (fitted to exactly the points that are not rim, non-finite
        rows aside) and the rim: the finite points farther than :data:`_RIM_SIGMAS`
        noise sigmas (metres, the noise of ``plane``) from the plane refitted on the
        2.5-sigma band.  The band decides whether the region is a face with a rim;
        the face's own noise tail between the band and the rim bound stays in the
        face (no pinholes).  None when the region is not one plane with a rim.
    """
    sig = _noise_of(plane, focal, noise)
    q = np.asarray(q, np.float64)
    fin = np.isfinite(q).all(axis=1)
    qf = q[fin]
    if len(qf) < 20:
        return None
    # (the first band may hold half the points: the rim tilts the plane it starts from)
    pl = _band_refit(qf, plane, sig, iters, 0.5 * len(qf))
    if pl is None:
        return None
    d = np.abs(pl.distance(qf))
    keep = d <= 2.5 * sig
    if keep.sum() >= share * len(qf) and \
            np.sqrt(np.mean(pl.distance(qf[keep]) ** 2)) <= 1.2 * sig:
        off = d > _RIM_SIGMAS * sig
        rim = np.zeros(len(q), bool)
        rim[np.flatnonzero(fin)[off]] = True
        return fit_plane(qf[~off]), rim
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
        q = pts_all.take(sel, axis=0).astype(np.float64)
        nn = nrm_all.take(sel, axis=0).astype(np.float64)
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
