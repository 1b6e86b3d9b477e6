"""Surface normals of organized point clouds (depth images), metric and NaN-aware.

The normal of pixel x is the cross product of two metric tangent vectors,
``T_u = P(x + r e_u) - P(x - r e_u)`` and ``T_v = P(x + r e_v) - P(x - r e_v)``
(the paper's Fig. 5a, n = (b - a) x (c - a), with central differences), each
summed over a ``w x w`` box window (an integral-image average, so the cost does
not grow with the window).  Differences that straddle a missing pixel or a depth
jump are left out of the sums, so normals stay defined next to holes and do
not smear across occlusion boundaries.  The normal is flipped to face the camera
(``n . P < 0``).

The difference radius ``r`` and the window ``w`` are chosen from the sensor
noise at the scan's depth (:func:`normal_scale`): far, noisy, coarsely
quantised surfaces get a wider baseline.  An optional 5x5 median on the depth
(``prefilter``) removes Kinect speckle while keeping steps, as in Ückermann's
implementation.

Examples
--------
>>> import numpy as np
>>> from perception.camera import KINECT_V1, cloud_from_depth
>>> cloud = cloud_from_depth(np.full((480, 640), 1.0, np.float32), KINECT_V1)
>>> n = estimate_normals(cloud, KINECT_V1)
>>> np.round(n[240, 320], 3).tolist()
[0.0, 0.0, -1.0]
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Intrinsics
from .cluster import _median_finite as _median_1d
from .errors import ParameterError
from .sensor import KINECT_V1_NOISE, SensorNoise, effective_sigma_m

__all__ = ["NormalInfo", "normal_scale", "effective_sigma_m", "depth_jump_threshold_m",
           "prefilter_depth", "estimate_normals", "normals_from_depth", "orient_towards_camera"]

#: Largest incidence angle treated as a continuous surface by the depth-jump test.
MAX_INCIDENCE_DEG = 75.0


@dataclass(frozen=True)
class NormalInfo:
    """How normals were computed for one scan.

    Attributes
    ----------
    radius_px : int
        Half-baseline of the central differences, pixels.
    window_px : int
        Side of the box window the tangents are summed over, pixels.
    depth_m : float
        Median depth the scale was chosen for, metres.
    sigma_deg : float
        Predicted standard deviation of one normal component, degrees.
    """

    radius_px: int
    window_px: int
    depth_m: float
    sigma_deg: float


def normal_scale(z_m: float, focal_px: float = 525.0, noise: SensorNoise = KINECT_V1_NOISE,
                 target_deg: float = 6.0, max_radius_px: int = 4) -> NormalInfo:
    """Choose the difference radius and window so normals reach ``target_deg`` noise.

    With a baseline of ``2 r`` pixels (``2 r z / f`` metres) and ``w x w`` summed
    differences, one slope component has standard deviation about
    ``sqrt(2) sigma / (2 r z / f) / w``.  The smallest ``r`` (then ``w``) that
    meets the target is used, so edges stay sharp where the noise allows.

    Parameters
    ----------
    z_m : float
        Representative depth (the scan's median), metres.
    focal_px : float
    noise : SensorNoise
    target_deg : float
        Wanted per-pixel normal noise, degrees.
    max_radius_px : int
        Upper bound of ``r``.

    Returns
    -------
    NormalInfo
    """
    if not np.isfinite(z_m) or z_m <= 0:
        z_m = 1.0
    sigma = effective_sigma_m(z_m, focal_px, noise)
    spacing = z_m / focal_px
    target = np.deg2rad(target_deg)
    best = None
    for r in range(1, max_radius_px + 1):
        for w in (3, 5, 7):
            s = np.sqrt(2.0) * sigma / (2 * r * spacing) / w
            best = (r, w, s)
            if s <= target:
                return NormalInfo(r, w, float(z_m), float(np.rad2deg(np.arctan(s))))
    r, w, s = best
    return NormalInfo(r, w, float(z_m), float(np.rad2deg(np.arctan(s))))


def depth_jump_threshold_m(z_m, step_px: float, focal_px: float = 525.0,
                           noise: SensorNoise = KINECT_V1_NOISE, k_sigma: float = 3.0,
                           max_incidence_deg: float = MAX_INCIDENCE_DEG):
    """Largest depth difference over ``step_px`` pixels that a continuous surface makes.

    A surface seen at incidence up to ``max_incidence_deg`` changes depth by
    ``tan(theta) z / f`` per pixel; noise adds ``k_sigma sqrt(2)`` times the axial
    sigma plus the lateral jitter times that slope, and the quantisation one
    step.  Larger differences are depth jumps (occlusions).

    Parameters
    ----------
    z_m : float or ndarray
        Depth, metres.
    step_px : float
        Distance between the two compared pixels, pixels.
    """
    z = np.asarray(z_m, dtype=np.float32)
    c0, c1, c2 = _jump_coeffs(step_px, focal_px, noise, k_sigma, max_incidence_deg)
    return (c2 * z + c1) * z + c0


def _jump_coeffs(step_px: float, focal_px: float, noise: SensorNoise, k_sigma: float = 3.0,
                 max_incidence_deg: float = MAX_INCIDENCE_DEG):
    """float32 ``(c0, c1, c2)`` of :func:`depth_jump_threshold_m` = ``(c2 z + c1) z + c0``."""
    # slope z + k sqrt2 (a + b (z - z0)^2 + sigma_L tan(theta) z / f) + z^2 step / (f b),
    # as c0 + c1 z + c2 z^2; the lateral jitter at the steepest slope moves depth too.
    tan_t = np.tan(np.deg2rad(max_incidence_deg))
    lateral = float(noise.sigma_lateral_px(np.deg2rad(max_incidence_deg)))
    slope = tan_t * step_px / focal_px
    k = k_sigma * np.sqrt(2.0)
    slope += k * lateral * tan_t / focal_px
    c0 = k * (noise.a_m + noise.b_per_m * noise.z0_m ** 2)
    c1 = slope - 2.0 * k * noise.b_per_m * noise.z0_m
    c2 = k * noise.b_per_m + noise.disparity_step_px / (focal_px * noise.baseline_m)
    return np.float32(c0), np.float32(c1), np.float32(c2)


def prefilter_depth(depth_m: np.ndarray, ksize: int = 5) -> np.ndarray:
    """Edge-preserving NaN-aware median filter of a depth image.

    Missing pixels (NaN or <= 0) stay missing; a valid pixel whose window holds
    so many holes that the median would fall on one keeps its raw value.  The
    median is taken with the holes filled by 0 and by a far value; the mean of
    the two is unbiased on a sloped surface.

    Parameters
    ----------
    depth_m : ndarray (H, W)
        Depth in metres, NaN for missing.
    ksize : int
        3 or 5 (OpenCV's float median), or 0/1 for no filtering.

    Returns
    -------
    ndarray (H, W) float32
    """
    if ksize in (0, 1):
        return np.asarray(depth_m, dtype=np.float32)
    if ksize not in (3, 5):
        raise ParameterError(f"prefilter ksize must be 0, 1, 3 or 5, got {ksize}")
    d = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    out = _filtered_z0(d, valid, ksize)
    out[~valid] = np.nan
    return out


def _where_f32(mask: np.ndarray, a: np.ndarray, fill: float) -> np.ndarray:
    """``np.where(mask, a, np.float32(fill))`` for a 2-D float32 ``a`` and bool ``mask``.

    The same bits, by OpenCV's masked copy (a fresh masked ``bitwise_and`` is 0.0
    outside the mask; other fills go into a filled image): 40 % faster than
    ``np.where`` with a bool condition on a 640x480 image.
    """
    m = mask.view(np.uint8)
    if fill == 0.0 and np.copysign(1.0, fill) > 0:
        return cv2.bitwise_and(a, a, mask=m)
    out = np.full(a.shape, fill, np.float32)
    cv2.copyTo(a, m, out)
    return out


def _filtered_z0(d: np.ndarray, valid: np.ndarray, ksize: int) -> np.ndarray:
    """:func:`prefilter_depth` with 0 (not NaN) at the missing pixels."""
    # Holes filled once with 0 and once with a far value shift the median k/2 ranks
    # down and up; their mean is unbiased on a locally linear surface.
    big = np.float32(1e4)
    z0 = _where_f32(valid, d, 0.0)
    if ksize in (0, 1):
        return z0
    lo = cv2.medianBlur(z0, ksize)
    hi = cv2.medianBlur(_where_f32(valid, d, big), ksize)
    if min(lo.shape) < 2:
        # (OpenCV's bindings read an (n, 1) array of 1 or 4 elements as a scalar)
        ok = valid & (lo > 0) & (hi < big)
        lo += hi
        lo *= np.float32(0.5)
        np.copyto(z0, lo, where=ok)
        return z0
    # ok = valid & (lo > 0) & (hi < big), as bytes for OpenCV's masked copy
    ok = cv2.compare(lo, 0.0, cv2.CMP_GT)
    cv2.bitwise_and(ok, cv2.compare(hi, float(big), cv2.CMP_LT), dst=ok)
    cv2.bitwise_and(ok, valid.view(np.uint8), dst=ok)
    # (lo + hi) / 2 in one pass: the halves are exact and the sum is rounded once
    # (with or without a fused multiply-add), as the float32 sum halved is (except for
    # subnormal depths, below 1.2e-38 m, whose halves round: no sensor reports those)
    mean = cv2.addWeighted(lo, 0.5, hi, 0.5, 0.0)
    cv2.copyTo(mean, ok, z0)
    return z0


def orient_towards_camera(normals: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """Flip normals so that ``n . p <= 0`` (they face the camera at the origin)."""
    n = np.asarray(normals, dtype=np.float32)
    s = np.einsum("...i,...i->...", n, np.asarray(points_m, dtype=np.float32))
    return np.where((s > 0)[..., None], -n, n)


def _shift_diff(a: np.ndarray, r: int, axis: int) -> np.ndarray:
    """``a[x + r] - a[x - r]`` along ``axis`` with NaN at the borders."""
    out = np.full_like(a, np.nan)
    if axis == 1:
        out[:, r:-r] = a[:, 2 * r:] - a[:, :-2 * r]
    else:
        out[r:-r] = a[2 * r:] - a[:-2 * r]
    return out


def estimate_normals(cloud_hw3: np.ndarray, intrinsics: Intrinsics | None = None,
                     noise: SensorNoise = KINECT_V1_NOISE, *, prefilter: int = 5,
                     radius_px: int | None = None, window_px: int | None = None,
                     target_deg: float = 6.0, return_info: bool = False):
    """Per-pixel unit normals of an organized cloud, facing the camera.

    Parameters
    ----------
    cloud_hw3 : ndarray (H, W, 3)
        Points in metres, camera frame, NaN where missing.
    intrinsics : Intrinsics or None
        Only the focal length is used (for the noise scale); None assumes 525 px.
    noise : SensorNoise
        Sensor model that sets the difference radius, window and jump threshold.
    prefilter : int
        Median kernel on depth before differencing (0 = off, 3 or 5).
    radius_px, window_px : int or None
        Override the noise-derived scale.
    target_deg : float
        Per-pixel noise aimed for when choosing the scale.
    return_info : bool
        Also return the :class:`NormalInfo`.

    Returns
    -------
    normals : ndarray (H, W, 3) float32
        Unit normals, NaN where undefined (missing point or no valid tangent; every
        pixel of an image at most 2 * radius_px + 1 px high or wide).
    info : NormalInfo
        Only with ``return_info``.
    """
    out, info, _ = _normals_channels(cloud_hw3, intrinsics, noise, prefilter, radius_px,
                                     window_px, target_deg)
    return (out, info) if return_info else out


def _normals_channels(cloud_hw3, intrinsics, noise, prefilter, radius_px, window_px,
                      target_deg, z=None, valid=None):
    """:func:`estimate_normals` plus its three contiguous channels (or None).

    ``z`` (contiguous depth channel of the cloud) and ``valid`` (``isfinite(z) & (z >
    0)``) may be passed when the caller has them already.  The channels are returned
    whenever they come for free (the pinhole path); ``None`` otherwise.
    """
    cloud = np.asarray(cloud_hw3, dtype=np.float32)
    if cloud.ndim != 3 or cloud.shape[2] != 3:
        raise ParameterError(f"cloud_hw3 must have shape (H, W, 3), got {cloud.shape}")
    h, w = cloud.shape[:2]
    focal = float(intrinsics.fx) if intrinsics is not None else 525.0
    if z is None:
        # a contiguous depth channel: every later pass over a strided view costs twice as much
        z = np.ascontiguousarray(cloud[..., 2])
        valid = np.isfinite(z) & (z > 0)
    zmed = _median_depth(z, valid)
    info = normal_scale(zmed, focal, noise, target_deg)
    r = int(radius_px) if radius_px is not None else info.radius_px
    win = int(window_px) if window_px is not None else info.window_px
    if r < 1 or win < 1:
        raise ParameterError(f"normal radius_px and window_px must be >= 1, got {r}, {win}")
    info = NormalInfo(r, win, info.depth_m, info.sigma_deg)
    # an interior (the pixels r from every border) at least 2 x 2: OpenCV's bindings read
    # a (1, 1) or (n, 1) difference image of up to 4 elements as a scalar
    if h <= 2 * r + 1 or w <= 2 * r + 1 or not valid.any():
        out = np.full(cloud.shape, np.nan, dtype=np.float32)
        return out, info, None

    if intrinsics is not None and _is_pinhole(cloud, valid, intrinsics):
        out, chans = _normals_from_z(z, valid, intrinsics, noise, prefilter, r, win,
                                     channels=True)
        return out, info, chans
    fill = np.float32(0.0)
    if prefilter:
        zf = prefilter_depth(z, prefilter)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(valid, zf / z, fill)
        X, Y, Z = (np.where(valid, cloud[..., c] * scale, fill) for c in range(3))
    else:
        zf = z
        X, Y, Z = (np.where(valid, cloud[..., c], fill) for c in range(3))
    thr = depth_jump_threshold_m(np.where(valid, zf, np.float32(1.0)), 2 * r, focal, noise)
    thr = thr[r:-r, r:-r]
    ksz = (win, win)
    box = dict(ddepth=-1, ksize=ksz, normalize=False, borderType=cv2.BORDER_CONSTANT)
    sums = []
    for axis in (1, 0):
        if axis == 1:
            d = [cv2.subtract(a[r:-r, 2 * r:], a[r:-r, :-2 * r]) for a in (X, Y, Z)]
            both = valid[r:-r, 2 * r:] & valid[r:-r, :-2 * r]
        else:
            d = [cv2.subtract(a[2 * r:, r:-r], a[:-2 * r, r:-r]) for a in (X, Y, Z)]
            both = valid[2 * r:, r:-r] & valid[:-2 * r, r:-r]
        okf = (both & (cv2.absdiff(d[2], 0.0) <= thr)).astype(np.float32)
        sums.append([cv2.boxFilter(cv2.multiply(c, okf), **box) for c in d]
                    + [cv2.boxFilter(okf, **box)])
    ux, uy, uz, cu = sums[0]
    vx, vy, vz, cv_ = sums[1]
    nx = cv2.subtract(cv2.multiply(uy, vz), cv2.multiply(uz, vy))
    ny = cv2.subtract(cv2.multiply(uz, vx), cv2.multiply(ux, vz))
    nz = cv2.subtract(cv2.multiply(ux, vy), cv2.multiply(uy, vx))
    norm = _norm3(nx, ny, nz)
    # Orient towards the camera: n . P < 0.
    s = nx * X[r:-r, r:-r] + ny * Y[r:-r, r:-r] + nz * Z[r:-r, r:-r]
    good = valid[r:-r, r:-r] & (cu > 0.5) & (cv_ > 0.5) & (norm > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(good, np.where(s > 0, np.float32(-1.0), np.float32(1.0)) / norm,
                       np.float32(np.nan))
    out = np.full(cloud.shape, np.nan, dtype=np.float32)
    out[r:-r, r:-r] = cv2.merge([nx * inv, ny * inv, nz * inv])
    return out, info, None


def _norm3(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``sqrt(x^2 + y^2 + z^2)`` per pixel, float32, the same bits on every run.

    ``cv2.magnitude`` is not used: its SIMD body and its scalar head and tail round
    differently, and where that split falls depends on the address of the arrays
    (malloc's), so the same scan gave normals a few ulp apart from run to run (and,
    rarely, other labels).  numpy's multiply, add and sqrt round each element alike.
    """
    out = np.multiply(x, x)
    sq = np.multiply(y, y)
    out += sq
    np.multiply(z, z, out=sq)
    out += sq
    return np.sqrt(out, out=out)


def _median_depth(z: np.ndarray, valid: np.ndarray) -> float:
    """Median of the valid depths (on a 4x4 subsample when there are many), metres."""
    sub = z[::4, ::4][valid[::4, ::4]]
    if len(sub) < 100:
        sub = z[valid]
    return float(_median_1d(sub)) if len(sub) else 1.0


def _is_pinhole(cloud: np.ndarray, valid: np.ndarray, intrinsics: Intrinsics) -> bool:
    """True when the organized cloud is the back-projection of its depth with ``intrinsics``."""
    h, w = valid.shape
    if (intrinsics.width, intrinsics.height) != (w, h):
        return False
    vv, uu = np.nonzero(valid[::37, ::41])
    if len(vv) == 0:
        return False
    vv, uu = vv * 37, uu * 41
    p = cloud[vv, uu].astype(np.float64)
    u = intrinsics.fx * p[:, 0] / p[:, 2] + intrinsics.cx
    v = intrinsics.fy * p[:, 1] / p[:, 2] + intrinsics.cy
    return bool(np.median(np.abs(u - uu)) < 0.5 and np.median(np.abs(v - vv)) < 0.5)


def normals_from_depth(depth_m: np.ndarray, intrinsics: Intrinsics,
                       noise: SensorNoise = KINECT_V1_NOISE, *, prefilter: int = 5,
                       radius_px: int | None = None, window_px: int | None = None,
                       target_deg: float = 6.0) -> np.ndarray:
    """Normals of a depth image from its metric derivatives (DESIGN §3).

    For ``P = z ((u - cx)/fx, (v - cy)/fy, 1)`` the cross product of the
    tangents ``dP/du x dP/dv`` is parallel to
    ``(fx z_u, fy z_v, -(z + (u - cx) z_u + (v - cy) z_v))``, which always faces
    the camera (``n . P = -z^2 fx fy / ... < 0``).  ``z_u, z_v`` are box-window
    sums of central differences that skip holes and depth jumps.

    Parameters
    ----------
    depth_m : ndarray (H, W)
        Depth in metres, NaN or <= 0 for missing.
    intrinsics : Intrinsics
    noise, prefilter, radius_px, window_px, target_deg
        As in :func:`estimate_normals`.

    Returns
    -------
    ndarray (H, W, 3) float32, NaN where undefined.
    """
    z = np.asarray(depth_m, dtype=np.float32)
    if z.ndim != 2:
        raise ParameterError(f"depth_m must be 2-D, got shape {z.shape}")
    valid = np.isfinite(z) & (z > 0)
    zmed = _median_depth(z, valid)
    info = normal_scale(zmed, float(intrinsics.fx), noise, target_deg)
    r = int(radius_px) if radius_px is not None else info.radius_px
    win = int(window_px) if window_px is not None else info.window_px
    if z.shape[0] <= 2 * r or z.shape[1] <= 2 * r or not valid.any():
        return np.full(z.shape + (3,), np.nan, dtype=np.float32)
    return _normals_from_z(z, valid, intrinsics, noise, prefilter, r, win)


def _normals_from_z(z: np.ndarray, valid: np.ndarray, intrinsics: Intrinsics,
                    noise: SensorNoise, prefilter: int, r: int, win: int,
                    channels: bool = False):
    """Normals from the depth; with ``channels`` also their contiguous x, y, z images."""
    # Only the bounding box of the valid pixels plus a margin (differences, window and
    # median reach) is computed: outside it every pixel is missing, so nothing changes.
    # The rows are always cut to the box (whole rows are a contiguous view, no copy);
    # the columns only when that saves a tenth of the width (a column crop is a copy).
    h, w = z.shape
    margin = 2 * r + win + 4
    rows = np.flatnonzero(valid.any(axis=1))
    y0, y1 = max(int(rows[0]) - margin, 0), min(int(rows[-1]) + 1 + margin, h)
    cols = np.flatnonzero(valid[y0:y1].any(axis=0))
    x0, x1 = max(int(cols[0]) - margin, 0), min(int(cols[-1]) + 1 + margin, w)
    if (x1 - x0) > 0.9 * w:
        x0, x1 = 0, w
    if min(y1 - y0, x1 - x0) <= 2 * r:
        y0, y1, x0, x1 = 0, h, 0, w
    # The channels are written straight into full-size images; only the pixels the
    # normals do not reach (r px inside the computed box, and outside it) are set to NaN.
    chans = [np.empty((h, w), dtype=np.float32) for _ in range(3)]
    for c in chans:
        _fill_outside(c, y0 + r, y1 - r, x0 + r, x1 - r, np.nan)
    # rows outside the computed box are NaN in every channel; the box's rows are merged
    # strip by strip (while they are in the cache)
    ya, yb = min(y0 + r, h), max(min(y1 - r, h), min(y0 + r, h))
    out = np.empty((h, w, 3), dtype=np.float32)
    out[:ya] = np.nan
    out[yb:] = np.nan
    if (y0, y1, x0, x1) == (0, h, 0, w):
        _normals_box(z, valid, intrinsics, noise, prefilter, r, win, 0, 0, chans, out)
    else:
        _normals_box(np.ascontiguousarray(z[y0:y1, x0:x1]),
                     np.ascontiguousarray(valid[y0:y1, x0:x1]), intrinsics, noise,
                     prefilter, r, win, y0, x0, chans, out)
    return (out, chans) if channels else out


def _fill_outside(img: np.ndarray, y0: int, y1: int, x0: int, x1: int, value) -> None:
    """Set ``img`` to ``value`` outside the box ``[y0, y1) x [x0, x1)`` (in place)."""
    h, w = img.shape[:2]
    y0, y1 = min(max(y0, 0), h), min(max(y1, 0), h)
    x0, x1 = min(max(x0, 0), w), min(max(x1, 0), w)
    if y1 <= y0 or x1 <= x0:
        img[...] = value
        return
    img[:y0] = value
    img[y1:] = value
    img[y0:y1, :x0] = value
    img[y0:y1, x1:] = value


#: Output pixels per row strip of :func:`_normals_box` (a strip's float32 images, about a
#: dozen of them, stay in the core's L2 cache between the passes).
_NORMAL_STRIP_PX = 65536


def _normals_box(z: np.ndarray, valid: np.ndarray, intrinsics: Intrinsics,
                 noise: SensorNoise, prefilter: int, r: int, win: int, v0: int,
                 u0: int, out: list, merged: np.ndarray) -> None:
    # float32 throughout, cropped to the rows/columns that have both neighbours, and
    # in-place arithmetic.  (v0, u0): image position of z[0, 0]; ``out``: the x, y, z
    # channel images (full size, NaN outside the box's inner part) that receive the
    # normals of the pixels with both neighbours, ``out[c][v0 + r:v0 + h - r, u0 + r:u0 +
    # w - r]``; ``merged``: the (H, W, 3) image that receives the full rows
    # ``v0 + r:v0 + h - r`` of the three channels.
    # The box is done in row strips of the output, each from the rows it reaches (the
    # median's, the differences' and the window's halo): every pass of a strip stays in
    # the cache.  Each pixel gets the same operations on the same values as in one pass
    # over the box: the median is an order statistic, the differences, tests and the
    # normal arithmetic are per pixel, and the window sums are exact (OpenCV sums float32
    # in float64, and these sums of at most ``win`` x ``win`` depth differences need far
    # fewer than 53 bits), so a strip's rows come out bit for bit as before.
    h, w = z.shape
    hi, wi = h - 2 * r, w - 2 * r               # the output (inner) box
    hw = win // 2
    kh = prefilter // 2 if prefilter else 0
    rows = max(8, _NORMAL_STRIP_PX // max(wi, 1))
    c0, c1, c2 = _jump_coeffs(2 * r, float(intrinsics.fx), noise)
    f32 = np.float32
    fx, fy, two_r = f32(intrinsics.fx), f32(intrinsics.fy), f32(2 * r)
    uc = (np.arange(u0 + r, u0 + w - r, dtype=f32) - f32(intrinsics.cx))[None, :]
    vc_all = np.arange(v0 + r, v0 + h - r, dtype=f32) - f32(intrinsics.cy)
    box = dict(ksize=(win, win), normalize=False, borderType=cv2.BORDER_CONSTANT)
    for a in range(0, hi, rows):
        b = min(a + rows, hi)
        # inner rows [da, db) of differences the window sums of rows [a, b) read; box rows
        # [da, db + 2 r) of filtered depth they take; depth rows [ma, mb) of the median
        da, db = max(a - hw, 0), min(b + hw, hi)
        ma, mb = max(da - kh, 0), min(db + 2 * r + kh, h)
        zs, vs = z[ma:mb], valid[ma:mb]
        z0 = _filtered_z0(zs, vs, prefilter) if prefilter else _where_f32(vs, zs, 0.0)
        z0 = z0[da - ma:db + 2 * r - ma]        # box rows [da, db + 2 r)
        vs = vs[da - ma:db + 2 * r - ma]
        _normals_strip(z0, vs, r, (c0, c1, c2), box, a - da, b - da, fx, fy, two_r, uc,
                       vc_all[a:b, None],
                       [o[v0 + r + a:v0 + r + b, u0 + r:u0 + w - r] for o in out])
        cv2.merge([o[v0 + r + a:v0 + r + b] for o in out], merged[v0 + r + a:v0 + r + b])


def _normals_strip(z0: np.ndarray, valid: np.ndarray, r: int, coeffs: tuple, box: dict,
                   a: int, b: int, fx, fy, two_r, uc: np.ndarray, vc: np.ndarray,
                   dst: list) -> None:
    """Normals of the inner rows ``[a, b)`` of one strip of :func:`_normals_box`, into ``dst``.

    Parameters
    ----------
    z0 : ndarray (n + 2 r, W) float32
        Filtered depth of the strip's box rows, metres, 0 where missing; its inner row
        0 (``z0[r]``) is the first row whose differences the window sums read.
    valid : ndarray (n + 2 r, W) bool
        The rows' validity.
    r : int
        Difference radius, pixels.
    coeffs : tuple
        float32 ``(c0, c1, c2)`` of the depth-jump threshold over ``2 r`` pixels.
    box : dict
        ``cv2.boxFilter`` keywords of the window (size, unnormalised, constant border).
    a, b : int
        The inner rows kept (the window sums run over all ``n`` difference rows).
    fx, fy, two_r : float32
        Focal lengths (pixels) and the baseline ``2 r``.
    uc : ndarray (1, W - 2 r) float32
        Column offsets ``u - cx`` of the inner columns, pixels.
    vc : ndarray (b - a, 1) float32
        Row offsets ``v - cy`` of rows ``[a, b)``, pixels.
    dst : list of 3 ndarray (b - a, W - 2 r) float32
        Receive the x, y, z components (NaN where undefined).
    """
    f32 = np.float32
    c0, c1, c2 = coeffs
    inner = (slice(r, -r), slice(r, -r))
    zt = _where_f32(valid[inner], z0[inner], 1.0)
    thr = zt * c2  # depth_jump_threshold_m in place: (c2 z + c1) z + c0
    thr += c1
    thr *= zt
    thr += c0
    der = []
    vu8 = valid.view(np.uint8)
    for axis in (1, 0):
        # 1 where both ends are valid (uint8 AND of the 0/1 masks) and |d| <= thr (255/0)
        if axis == 1:
            d = cv2.subtract(z0[r:-r, 2 * r:], z0[r:-r, :-2 * r])
            ok = cv2.bitwise_and(vu8[r:-r, 2 * r:], vu8[r:-r, :-2 * r])
        else:
            d = cv2.subtract(z0[2 * r:, r:-r], z0[:-2 * r, r:-r])
            ok = cv2.bitwise_and(vu8[2 * r:, r:-r], vu8[:-2 * r, r:-r])
        cv2.bitwise_and(ok, cv2.compare(cv2.absdiff(d, 0.0), thr, cv2.CMP_LE), dst=ok)
        # d times the 0/1 bytes as floats (converted inside OpenCV: the same products;
        # OpenCV's bindings would read an (n, 1) array of 1 or 4 elements as a scalar)
        if min(d.shape) > 1:
            cv2.multiply(d, ok, dst=d, dtype=cv2.CV_32F)
        else:
            d *= ok.astype(f32)
        # the counts from the 0/1 bytes: integer window sums, the same floats
        der.append((cv2.boxFilter(d, -1, **box)[a:b], cv2.boxFilter(ok, cv2.CV_32F, **box)[a:b]))
    (su, cu), (sv, cv_) = der
    # A normal is undefined where a count is 0, the centre is missing or the vector is 0:
    # IEEE arithmetic makes those NaN by itself (0 / 0 in the slopes, a NaN centre depth,
    # 1 / 0 = inf times 0), with the same values everywhere else as explicit masks.
    cu *= two_r
    cv_ *= two_r
    with np.errstate(invalid="ignore", divide="ignore"):
        zu = np.divide(su, cu, out=su)
        zv = np.divide(sv, cv_, out=sv)
    ctr = (slice(r + a, r + b), slice(r, -r))
    nz = uc * zu
    nz += _where_f32(valid[ctr], z0[ctr], np.nan)
    nz += vc * zv
    np.negative(nz, out=nz)
    nx = zu
    nx *= fx
    ny = zv
    ny *= fy
    mag = _norm3(nx, ny, nz)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.divide(f32(1.0), mag, out=mag)
    with np.errstate(invalid="ignore"):
        for c, o in zip((nx, ny, nz), dst):
            np.multiply(c, inv, out=o)
