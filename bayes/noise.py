"""Depth-noise calibration with PyMC: fit the Kinect axial-noise model to plane-fit residuals.

The model (Nguyen, Izadi & Lovell 2012; :mod:`perception.sensor`) is

    sigma_z(z, theta) = a + b (z - z0)^2 + (c / sqrt(z)) theta^2 / (pi/2 - theta)^2    [m]

with z the depth (m), z0 = 0.4 m and theta the incidence angle between the
surface normal and the viewing ray.  Each residual (a point's axial distance
from the least-squares plane of its face) is modelled as

    r_i ~ Normal(0, sigma_z(z_i, theta_i)),
    a ~ HalfNormal(5 mm),  b ~ HalfNormal(10 mm/m^2),  c ~ HalfNormal(1 mm),

sampled with NUTS (2 chains, one core, a fixed seed) on a seeded random
subsample of the points.  The angle term enters only when the data hold enough
oblique points to inform it (see :func:`fit_noise`); otherwise c keeps its
published value.  Sampling works in millimetres (well-conditioned); results are
reported in metres.

This is the only module that imports PyMC and ArviZ, and only inside its
functions, so ``wreath classify`` never pays for them.  PyMC compiles the model
with PyTensor (about 14 s cold, about 1.3 s with a warm cache): keep
``PYTENSOR_FLAGS=base_compiledir=...`` stable (the Makefile does).

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> z = rng.uniform(0.5, 3.0, 4000)
>>> r = rng.normal(0.0, 0.0012 + 0.0019 * (z - 0.4) ** 2)
>>> fit = fit_noise(z, r, draws=200, seed=0)            # doctest: +SKIP
>>> round(fit.a_m * 1000, 1), round(fit.b_per_m * 1000, 1)  # doctest: +SKIP
(1.2, 1.9)
"""
from __future__ import annotations

import contextlib
import logging
import math
import warnings
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Sequence

import numpy as np

from perception.errors import ParameterError, PriorStoreError, WreathError
from perception.sensor import KINECT_V1_NOISE, SensorNoise

__all__ = ["NoiseFit", "PlaneResiduals", "plane_residuals", "fit_noise", "noise_to_dict",
           "save_noise_model", "load_noise_model", "summary_text", "plot_noise",
           "angle_term_supported", "MIN_POINTS", "MIN_CALIBRATION_POINTS", "FORMAT", "VERSION"]

#: Value of ``"format"`` in a noise-model file.
FORMAT = "wreath-noise"
#: Version of the noise-model file this module writes and reads.
VERSION = 1
#: Fewest residuals :func:`fit_noise` accepts.
MIN_POINTS = 200
#: Fewest planar points ``wreath calibrate`` accepts from its scans.
MIN_CALIBRATION_POINTS = 1000
#: Incidence angles are clipped here, as in :class:`~perception.sensor.SensorNoise`.
_MAX_THETA = np.deg2rad(85.0)
#: Half-normal prior scales, millimetres (a, c) and millimetres per metre squared (b).
PRIOR_SCALES_MM = {"a": 5.0, "b": 10.0, "c": 1.0}
#: Largest parameter means :func:`load_noise_model` accepts (a, c in m; b in m per m^2):
#: 100x the priors' scales, far beyond any depth sensor (Kinect v1: a 1.2 mm, b 1.9 mm/m^2),
#: so that a corrupt file cannot silently make every plane look like noise.
_MAX_PARAMETER = {"a_m": 0.5, "b_per_m": 1.0, "c_m": 0.1}
#: Names of the sampled variables (millimetres) and of the reported parameters (metres).
_VARS = {"a": ("a_mm", "a_m"), "b": ("b_mm", "b_per_m"), "c": ("c_mm", "c_m")}


@dataclass(frozen=True, eq=False)
class NoiseFit:
    """Posterior of the axial-noise parameters.

    Attributes
    ----------
    a_m, b_per_m : float
        Posterior means of the constant (m) and quadratic (m per m^2) terms.
    c_m : float or None
        Posterior mean of the angular term, None when the data could not inform it.
    z0_m : float
        Depth of least noise used by the model (0.4 m).
    summary : dict
        Per parameter (``a_m``, ``b_per_m``, ``c_m``) the posterior ``mean``, ``sd``,
        ``hdi_3%``, ``hdi_97%`` (metres) and ``r_hat``, ``ess_bulk``, ``ess_tail``.
    n_points, n_used : int
        Residuals given, and residuals sampled on (the seeded subsample).
    depth_range_m : tuple (float, float)
        Smallest and largest depth of the residuals used.
    angle_range_deg : tuple (float, float) or None
    draws, tune, chains, seed : int
        Sampler settings.
    idata : arviz.InferenceData
        The full trace (not serialised).
    """

    a_m: float
    b_per_m: float
    c_m: float | None
    z0_m: float
    summary: dict
    n_points: int
    n_used: int
    depth_range_m: tuple
    angle_range_deg: tuple | None
    draws: int
    tune: int
    chains: int
    seed: int
    idata: object = field(default=None, repr=False)

    @property
    def angle_term(self) -> bool:
        """Whether the angular coefficient c was fitted."""
        return self.c_m is not None

    def noise(self, base: SensorNoise = KINECT_V1_NOISE) -> SensorNoise:
        """``base`` with a, b (and c when fitted) replaced by the posterior means."""
        fields = base.to_dict()
        fields.update(a_m=self.a_m, b_per_m=self.b_per_m, z0_m=self.z0_m)
        if self.c_m is not None:
            fields["c_m"] = self.c_m
        return SensorNoise.from_dict(fields)

    def sigma_z(self, z_m, theta_rad=0.0):
        """Calibrated axial standard deviation, metres (see :meth:`SensorNoise.sigma_z`)."""
        return self.noise().sigma_z(z_m, theta_rad)


def _angle_regressor(depths_m: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    th = np.clip(angles_rad, 0.0, _MAX_THETA)
    return th ** 2 / (np.pi / 2 - th) ** 2 / np.sqrt(depths_m)


def angle_term_supported(depths_m, angles_rad) -> bool:
    """Whether the data can inform the angular term c.

    The term ``c theta^2 / (pi/2 - theta)^2 / sqrt(z)`` reaches the size of the
    constant term only at oblique incidence (with c = 0.1 mm it is 0.1 mm at
    theta = 52 deg, 1 mm at 72 deg).  It is fitted when at least 100 points, and
    at least 2 % of them, have ``theta^2 / (pi/2 - theta)^2 / sqrt(z) >= 1``.
    """
    if angles_rad is None:
        return False
    g = _angle_regressor(np.asarray(depths_m, float), np.asarray(angles_rad, float))
    n = int(np.count_nonzero(g >= 1.0))
    return n >= 100 and n >= 0.02 * g.size


def _check_inputs(depths_m, residuals_m, angles_rad):
    z = np.asarray(depths_m, dtype=np.float64).ravel()
    r = np.asarray(residuals_m, dtype=np.float64).ravel()
    if z.shape != r.shape:
        raise ParameterError(f"depths_m and residuals_m must have the same length, got "
                             f"{z.size} and {r.size}")
    th = None
    if angles_rad is not None:
        th = np.asarray(angles_rad, dtype=np.float64).ravel()
        if th.shape != z.shape:
            raise ParameterError(f"angles_rad must have the length of depths_m ({z.size}), "
                                 f"got {th.size}")
    ok = np.isfinite(z) & np.isfinite(r) & (z > 0)
    if th is not None:
        ok &= np.isfinite(th)
        if np.any((th[ok] < 0) | (th[ok] > np.pi / 2)):
            raise ParameterError("angles_rad must lie in [0, pi/2] (incidence angle, radians)")
    z, r = z[ok], r[ok]
    th = th[ok] if th is not None else None
    if z.size < MIN_POINTS:
        raise ParameterError(f"too few residuals to fit the noise model: {z.size} finite "
                             f"points with depth > 0, need at least {MIN_POINTS}")
    return z, r, th


@contextlib.contextmanager
def _quiet_pymc():
    """Silence PyMC's sampler chatter (it logs to stderr) for the duration of a fit."""
    loggers = [logging.getLogger(n) for n in ("pymc", "pymc.sampling.mcmc", "pytensor")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", UserWarning)
            warnings.simplefilter("ignore", RuntimeWarning)   # overflow probes while tuning
            yield
    finally:
        for lg, lv in zip(loggers, levels):
            lg.setLevel(lv)


@dataclass(frozen=True, eq=False)
class PlaneResiduals:
    """Per-point axial residuals of planar faces, for :func:`fit_noise`.

    Attributes
    ----------
    depth_m : ndarray (N,)
        Depth z of each point, metres.
    residual_m : ndarray (N,)
        Axial (along-z) deviation of the point from its face's least-squares plane, metres.
    angle_rad : ndarray (N,)
        Incidence angle between the plane normal and the viewing ray, radians.
    n_faces : int
        Planar faces used (the support counts as one).
    n_support : int
        Points of the support plane among them.
    """

    depth_m: np.ndarray
    residual_m: np.ndarray
    angle_rad: np.ndarray
    n_faces: int
    n_support: int

    @staticmethod
    def concatenate(parts: Sequence["PlaneResiduals"]) -> "PlaneResiduals":
        """Join the residuals of several scans."""
        parts = list(parts)
        cat = lambda name: (np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
                            if parts else np.zeros(0))
        return PlaneResiduals(cat("depth_m"), cat("residual_m"), cat("angle_rad"),
                              sum(p.n_faces for p in parts), sum(p.n_support for p in parts))


def _plane_axial_residuals(pts: np.ndarray, noise: SensorNoise, max_angle_rad: float,
                           patch_m: float | None = 0.1, min_patch_points: int = 30,
                           trim: float = 5.0, iterations: int = 2):
    """Axial residuals of points from least-squares planes fitted to patches of a planar face.

    The face is cut into square patches of ``patch_m`` in its own plane and a
    plane is fitted to each patch (``patch_m=None``: one plane for the face), so
    that low-frequency unflatness (real tables and floors, the Kinect's own depth
    distortion at range) does not pass for noise.  A point's depth error dz moves
    it along its ray and its distance from the plane by ``d = dz |n . p| / z``, so
    ``dz = d z / |n . p|``; residuals are scaled by ``sqrt(m / (m - 3))`` for a
    patch of m points to undo the variance the fit absorbs.  Points whose residual,
    relative to the noise model, lies beyond ``trim`` robust standard deviations
    (mixed pixels at edges, other surfaces) are dropped and the planes refitted.

    Returns
    -------
    (z_m, dz_m, theta_rad) of the points kept, or None when no patch is large enough.
    """
    c0 = pts.mean(axis=0)
    q = pts - c0
    if patch_m:
        _, _, vt = np.linalg.svd(q[:: max(1, len(q) // 5000)], full_matrices=False)
        uv = np.floor(q @ vt[:2].T / patch_m).astype(np.int64)
        _, cell = np.unique(uv, axis=0, return_inverse=True)
        cell = cell.ravel()
    else:
        cell = np.zeros(len(pts), np.int64)
    keep = np.ones(len(pts), bool)
    for it in range(iterations + 1):
        w = keep.astype(np.float64)
        k = int(cell.max()) + 1
        cnt = np.bincount(cell, weights=w, minlength=k)
        good = cnt >= min_patch_points
        if not good.any():
            return None
        safe = np.maximum(cnt, 1.0)
        mean = np.stack([np.bincount(cell, weights=w * q[:, i], minlength=k)
                         for i in range(3)], axis=1) / safe[:, None]
        cov = np.empty((k, 3, 3))
        for i in range(3):
            for j in range(i, 3):
                cij = np.bincount(cell, weights=w * q[:, i] * q[:, j], minlength=k) / safe \
                    - mean[:, i] * mean[:, j]
                cov[:, i, j] = cov[:, j, i] = cij
        cov[~good] = np.eye(3)
        _, vecs = np.linalg.eigh(cov)
        normal = vecs[:, :, 0]                       # smallest eigenvalue
        flip = np.einsum("ij,ij->i", normal, mean + c0) > 0
        normal[flip] *= -1.0                         # towards the camera
        n_pt = normal[cell]
        npd = np.abs(np.einsum("ij,ij->i", pts, n_pt))
        theta = np.arccos(np.clip(npd / np.maximum(np.linalg.norm(pts, axis=1), 1e-9), 0, 1))
        z = pts[:, 2]
        m = cnt[cell]
        dof = np.sqrt(np.maximum(m, 4.0) / np.maximum(m - 3.0, 1.0))
        d = np.einsum("ij,ij->i", q - mean[cell], n_pt)
        dz = d * z / np.maximum(npd, 1e-9) * dof
        usable = good[cell] & (theta <= max_angle_rad)
        if it == iterations:
            break
        u = dz / noise.sigma_z(z, theta)
        ref = keep & usable
        if not ref.any():
            return None
        mad = 1.4826 * np.median(np.abs(u[ref] - np.median(u[ref])))
        new = (np.abs(u) <= trim * max(mad, 1e-6)) & (theta <= max_angle_rad)
        if np.array_equal(new, keep):
            break
        keep = new
    sel = keep & usable
    return z[sel], dz[sel], theta[sel]


def plane_residuals(segmentation, scan_points_m=None, *, noise: SensorNoise = KINECT_V1_NOISE,
                    min_face_points: int = 50, support_band_sigma: float = 8.0,
                    support_band_min_m: float = 0.015, max_angle_deg: float = 80.0,
                    max_support_points: int = 50000, patch_m: float | None = 0.1,
                    seed: int = 0) -> PlaneResiduals:
    """Axial residuals of every planar face (and the support) of a segmentation.

    Parameters
    ----------
    segmentation : perception.features.Segmentation
    scan_points_m : ndarray (H, W, 3) or (N, 3), optional
        The scan's points, for the support plane: points within
        ``max(support_band_sigma * sigma_z, support_band_min_m)`` of the support
        that belong to no object face or curved segment.  Omit to use the
        objects' faces only.
    noise : SensorNoise
        Model used to select the support band and to scale the outlier trimming
        (the fit itself does not depend on it beyond that).
    min_face_points : int
        Faces with fewer points are skipped.
    max_angle_deg : float
        Points seen more obliquely are dropped.
    max_support_points : int
        The support contributes at most this many points (a seeded subsample).
    patch_m : float or None
        Side of the square patches, in the face's plane, each fitted with its own
        plane (None: one plane per face); see :func:`_plane_axial_residuals`.
    seed : int
        Seeds that subsample.

    Returns
    -------
    PlaneResiduals
    """
    max_th = np.deg2rad(max_angle_deg)
    zs, rs, ts = [], [], []
    n_faces = n_support = 0
    used_pix, used_pts = [], []
    for obj in getattr(segmentation, "objects", ()):
        for face in obj.faces:
            pts = np.asarray(face.points_m, dtype=np.float64).reshape(-1, 3)
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            if face.pixels is not None:
                used_pix.append(np.asarray(face.pixels).ravel())
            used_pts.append(pts)
            if len(pts) < min_face_points:
                continue
            out = _plane_axial_residuals(pts, noise, max_th, patch_m)
            if out is None or len(out[0]) < min_face_points:
                continue
            zs.append(out[0]); rs.append(out[1]); ts.append(out[2])
            n_faces += 1
        for seg in getattr(obj, "curved", ()):
            if seg.pixels is not None:
                used_pix.append(np.asarray(seg.pixels).ravel())
            used_pts.append(np.asarray(seg.points_m, dtype=np.float64).reshape(-1, 3))
    support = getattr(segmentation, "support", None)
    if support is not None and scan_points_m is not None:
        cloud = np.asarray(scan_points_m, dtype=np.float64)
        flat = cloud.reshape(-1, 3)
        ok = np.all(np.isfinite(flat), axis=1)
        if cloud.ndim == 3 and used_pix:
            ok[np.concatenate(used_pix).astype(np.int64)] = False
        idx = np.flatnonzero(ok)
        pts = flat[idx]
        n = np.asarray(support.normal, dtype=np.float64)
        d = pts @ n + float(support.offset_m)
        rng_ = np.linalg.norm(pts, axis=1)
        theta = np.arccos(np.clip(np.abs(pts @ n) / np.maximum(rng_, 1e-9), 0, 1))
        band = np.maximum(support_band_sigma * noise.sigma_z(pts[:, 2], theta) * np.cos(theta),
                          support_band_min_m)
        sel = np.abs(d) <= band
        pts = pts[sel]
        if cloud.ndim != 3 and used_pts and len(pts):
            from scipy.spatial import cKDTree   # unorganized: drop points of the objects
            objs = np.concatenate(used_pts)
            objs = objs[np.all(np.isfinite(objs), axis=1)]
            if len(objs):
                dist, _ = cKDTree(objs).query(pts, k=1, distance_upper_bound=0.003)
                pts = pts[~np.isfinite(dist)]
        if len(pts) > max_support_points:
            rng = np.random.default_rng(seed)
            pts = pts[np.sort(rng.choice(len(pts), max_support_points, replace=False))]
        if len(pts) >= min_face_points:
            out = _plane_axial_residuals(pts, noise, max_th, patch_m)
            if out is not None and len(out[0]) >= min_face_points:
                zs.append(out[0]); rs.append(out[1]); ts.append(out[2])
                n_faces += 1
                n_support = len(out[0])
    cat = lambda a: np.concatenate(a) if a else np.zeros(0)  # noqa: E731
    return PlaneResiduals(cat(zs), cat(rs), cat(ts), n_faces, n_support)


def fit_noise(depths_m, residuals_m, angles_rad=None, draws: int = 500, seed: int = 0, *,
              tune: int | None = None, chains: int = 2, max_points: int = 10000,
              z0_m: float = 0.4, angle_term: bool | None = None) -> NoiseFit:
    """Fit sigma_z(z, theta) = a + b (z - z0)^2 [+ c theta^2/(pi/2-theta)^2/sqrt(z)] with PyMC.

    Parameters
    ----------
    depths_m : array_like (N,)
        Depth z of each point, metres.
    residuals_m : array_like (N,)
        Axial residual of each point from the plane fitted to its face, metres.
    angles_rad : array_like (N,), optional
        Incidence angle theta of each point (between the plane normal and the
        viewing ray), radians in [0, pi/2].
    draws : int
        Posterior draws per chain (>= 50).
    seed : int
        Seeds the subsample and the sampler; same seed, same result.
    tune : int, optional
        Tuning steps per chain (default ``draws``, at least 200).
    chains : int
        Markov chains, run one after another on one core (>= 1; 2 gives an r_hat).
    max_points : int
        At most this many residuals (a seeded random subsample) enter the likelihood.
    z0_m : float
        Depth of least noise (0.4 m for the Kinect v1).
    angle_term : bool, optional
        Fit the angular coefficient c; default: when :func:`angle_term_supported`.

    Returns
    -------
    NoiseFit

    Raises
    ------
    ParameterError
        Mismatched or invalid arrays, fewer than :data:`MIN_POINTS` residuals,
        a requested angle term without angles, bad sampler settings.
    """
    if not isinstance(draws, (int, np.integer)) or draws < 50:
        raise ParameterError(f"draws must be an integer >= 50, got {draws!r}")
    if tune is None:
        tune = max(int(draws), 200)
    if not isinstance(tune, (int, np.integer)) or tune < 50:
        raise ParameterError(f"tune must be an integer >= 50, got {tune!r}")
    if not isinstance(chains, (int, np.integer)) or chains < 1:
        raise ParameterError(f"chains must be an integer >= 1, got {chains!r}")
    if max_points < MIN_POINTS:
        raise ParameterError(f"max_points must be >= {MIN_POINTS}, got {max_points!r}")
    z, r, th = _check_inputs(depths_m, residuals_m, angles_rad)
    n_points = int(z.size)
    if angle_term is None:
        angle_term = angle_term_supported(z, th)
    elif angle_term and th is None:
        raise ParameterError("angle_term=True needs angles_rad")

    rng = np.random.default_rng(seed)
    if z.size > max_points:
        idx = np.sort(rng.choice(z.size, size=max_points, replace=False))
        z, r = z[idx], r[idx]
        th = th[idx] if th is not None else None

    pm, az = _pymc()   # lazy: only calibrate pays for PyMC / PyTensor

    r_mm = r * 1000.0
    dz2 = (z - z0_m) ** 2
    with _quiet_pymc():
        with pm.Model():
            a = pm.HalfNormal("a_mm", sigma=PRIOR_SCALES_MM["a"])
            b = pm.HalfNormal("b_mm", sigma=PRIOR_SCALES_MM["b"])
            sigma = a + b * dz2
            if angle_term:
                c = pm.HalfNormal("c_mm", sigma=PRIOR_SCALES_MM["c"])
                sigma = sigma + c * _angle_regressor(z, th)
            pm.Normal("residual_mm", mu=0.0, sigma=sigma, observed=r_mm)
            idata = pm.sample(draws=int(draws), tune=int(tune), chains=int(chains), cores=1,
                              random_seed=int(seed), progressbar=False,
                              compute_convergence_checks=False)
        names = ["a_mm", "b_mm"] + (["c_mm"] if angle_term else [])
        table = az.summary(idata, var_names=names, hdi_prob=0.94, round_to="none")
    summary = {}
    for key, (var, out) in _VARS.items():
        if var not in names:
            continue
        row = table.loc[var]
        summary[out] = {
            "mean": float(row["mean"]) / 1000.0, "sd": float(row["sd"]) / 1000.0,
            "hdi_3%": float(row["hdi_3%"]) / 1000.0, "hdi_97%": float(row["hdi_97%"]) / 1000.0,
            "r_hat": _finite_or_none(row.get("r_hat")),
            "ess_bulk": _finite_or_none(row.get("ess_bulk")),
            "ess_tail": _finite_or_none(row.get("ess_tail"))}
    ang = None if th is None else (float(np.rad2deg(th.min())), float(np.rad2deg(th.max())))
    return NoiseFit(a_m=summary["a_m"]["mean"], b_per_m=summary["b_per_m"]["mean"],
                    c_m=summary["c_m"]["mean"] if angle_term else None, z0_m=float(z0_m),
                    summary=summary, n_points=n_points, n_used=int(z.size),
                    depth_range_m=(float(z.min()), float(z.max())), angle_range_deg=ang,
                    draws=int(draws), tune=int(tune), chains=int(chains), seed=int(seed),
                    idata=idata)


def _pymc():
    """Import PyMC and ArviZ without ArviZ's import-time FutureWarning."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import pymc as pm
        import arviz as az
    return pm, az


def _finite_or_none(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


# ----------------------------------------------------------------------------- persistence
def noise_to_dict(fit: NoiseFit, scans: Sequence[str] = ()) -> dict:
    """The JSON document of a fit (``priors/noise.json``): model, posterior summary, data, sampler."""
    return {
        "format": FORMAT, "version": VERSION,
        "model": "sigma_z(z, theta) = a + b (z - z0)^2 + (c / sqrt(z)) theta^2 / (pi/2 - theta)^2 [m]",
        "created": datetime.now(timezone.utc).replace(microsecond=0).isoformat()
                   .replace("+00:00", "Z"),
        "z0_m": fit.z0_m,
        "angle_term": fit.angle_term,
        "parameters": {k: dict(v) for k, v in fit.summary.items()},
        "noise": fit.noise().to_dict(),
        "data": {"n_points": fit.n_points, "n_used": fit.n_used,
                 "depth_range_m": list(fit.depth_range_m),
                 "angle_range_deg": list(fit.angle_range_deg) if fit.angle_range_deg else None,
                 "scans": [str(s) for s in scans]},
        "sampler": {"name": "pymc.NUTS", "draws": fit.draws, "tune": fit.tune,
                    "chains": fit.chains, "seed": fit.seed},
        "priors_mm": dict(PRIOR_SCALES_MM),
    }


def save_noise_model(path, fit: NoiseFit, scans: Sequence[str] = ()) -> dict:
    """Write :func:`noise_to_dict` atomically with :func:`perception.io.write_json`; returns the doc."""
    from perception.io import write_json
    doc = noise_to_dict(fit, scans)
    write_json(path, doc)
    return doc


def load_noise_model(path) -> SensorNoise:
    """Read a calibrated noise model written by :func:`save_noise_model`.

    Returns
    -------
    SensorNoise
        The Kinect v1 model with a, b (and c when calibrated) replaced by the
        posterior means.

    Raises
    ------
    PriorStoreError
        The file is missing, not JSON, not a Wreath noise model, of another
        version, or holds invalid parameters.
    """
    from perception.io import read_json
    where = f"noise model {path}"
    if Path(path).is_dir():
        raise PriorStoreError(f"{where}: is a directory, expected a JSON file")
    if not Path(path).is_file():
        raise PriorStoreError(f"{where}: no such file")
    try:
        doc = read_json(path)
    except WreathError as err:
        raise PriorStoreError(f"{where}: not a readable JSON file ({err})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise PriorStoreError(f"{where}: not a Wreath noise model (expected \"format\": "
                              f"\"{FORMAT}\", got {got!r})")
    if doc.get("version") != VERSION:
        raise PriorStoreError(f"{where}: unsupported version {doc.get('version')!r} (this "
                              f"Wreath reads version {VERSION})")
    params = doc.get("parameters")
    if not isinstance(params, dict):
        raise PriorStoreError(f"{where}: \"parameters\" must be an object")
    values = {}
    for name, required in (("a_m", True), ("b_per_m", True), ("c_m", False)):
        rec = params.get(name)
        if rec is None and not required:
            continue
        mean = rec.get("mean") if isinstance(rec, dict) else None
        if not isinstance(mean, (int, float)) or isinstance(mean, bool) \
                or not math.isfinite(mean) or mean < 0:
            raise PriorStoreError(f"{where}: parameters.{name}.mean must be a finite number "
                                  f">= 0, got {mean!r}")
        if mean > _MAX_PARAMETER[name]:
            raise PriorStoreError(f"{where}: parameters.{name}.mean = {mean!r} is implausible "
                                  f"for a depth sensor (must be <= {_MAX_PARAMETER[name]:g})")
        values[name] = float(mean)
    if values["a_m"] <= 0:
        raise PriorStoreError(f"{where}: parameters.a_m.mean must be > 0, got {values['a_m']}")
    z0 = doc.get("z0_m", KINECT_V1_NOISE.z0_m)
    if not isinstance(z0, (int, float)) or isinstance(z0, bool) or not math.isfinite(z0) \
            or z0 < 0:
        raise PriorStoreError(f"{where}: z0_m must be a finite number >= 0, got {z0!r}")
    fields = KINECT_V1_NOISE.to_dict()
    fields.update(values, z0_m=float(z0))
    return SensorNoise.from_dict(fields)


# ----------------------------------------------------------------------------- reports
def summary_text(fit: NoiseFit) -> str:
    """ArviZ's summary table of the fit (millimetres), as text."""
    _, az = _pymc()
    names = ["a_mm", "b_mm"] + (["c_mm"] if fit.angle_term else [])
    with _quiet_pymc():
        table = az.summary(fit.idata, var_names=names, hdi_prob=0.94, round_to=4)
    return table.to_string()


def plot_noise(fit: NoiseFit, out_dir, depths_m=None, residuals_m=None,
               angles_rad=None) -> list[Path]:
    """Write ArviZ trace and posterior plots (and sigma(z) against binned residuals) as PNGs.

    Parameters
    ----------
    fit : NoiseFit
    out_dir : path-like
        Created if missing.
    depths_m, residuals_m : array_like, optional
        The data, for ``noise_sigma_z.png`` (binned RMS residual vs. the fitted curve).
    angles_rad : array_like, optional
        Incidence angles of the data: the plot then also shows the RMS that the fit
        predicts for each bin's points (the angle term included).

    Returns
    -------
    list of Path
        ``noise_trace.png``, ``noise_posterior.png`` (and ``noise_sigma_z.png``).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    _, az = _pymc()

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ParameterError(f"--plots {out}: cannot create directory ({err.strerror or err})") \
            from None
    names = ["a_mm", "b_mm"] + (["c_mm"] if fit.angle_term else [])
    written = []
    with _quiet_pymc():
        axes = az.plot_trace(fit.idata, var_names=names, compact=True)
        fig = np.asarray(axes).ravel()[0].figure
        fig.suptitle("noise model trace (mm; b in mm per m^2)")
        fig.tight_layout()
        written.append(_save(fig, out / "noise_trace.png"))
        plt.close(fig)
        axes = az.plot_posterior(fit.idata, var_names=names, hdi_prob=0.94)
        fig = np.asarray(axes).ravel()[0].figure
        written.append(_save(fig, out / "noise_posterior.png"))
        plt.close(fig)
    if depths_m is not None and residuals_m is not None:
        z = np.asarray(depths_m, float).ravel()
        r = np.asarray(residuals_m, float).ravel()
        th = (np.zeros_like(z) if angles_rad is None
              else np.asarray(angles_rad, float).ravel())
        ok = np.isfinite(z) & np.isfinite(r) & np.isfinite(th)
        z, r, th = z[ok], r[ok], th[ok]
        edges = np.linspace(z.min(), z.max(), 13)
        which = np.clip(np.digitize(z, edges) - 1, 0, len(edges) - 2)
        cnt = np.bincount(which, minlength=len(edges) - 1)
        ms = np.bincount(which, weights=r ** 2, minlength=len(edges) - 1)
        keep = cnt >= 20
        mid = 0.5 * (edges[:-1] + edges[1:])
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(mid[keep], 1000 * np.sqrt(ms[keep] / cnt[keep]), "o", label="RMS residual (binned)")
        if angles_rad is not None and fit.angle_term:
            pred = np.bincount(which, weights=fit.sigma_z(z, th) ** 2, minlength=len(edges) - 1)
            ax.plot(mid[keep], 1000 * np.sqrt(pred[keep] / cnt[keep]), "x",
                    label="fit's RMS for the bin's points (with angle term)")
        zz = np.linspace(z.min(), z.max(), 200)
        ax.plot(zz, 1000 * (fit.a_m + fit.b_per_m * (zz - fit.z0_m) ** 2), "-",
                label=f"fit, frontal: a={fit.a_m * 1e3:.2f} mm, b={fit.b_per_m * 1e3:.2f} mm/m²")
        ax.plot(zz, 1000 * KINECT_V1_NOISE.sigma_z(zz), "--", label="Nguyen et al. 2012, frontal")
        ax.set_xlabel("depth z (m)")
        ax.set_ylabel("axial sigma (mm)")
        ax.legend()
        fig.tight_layout()
        written.append(_save(fig, out / "noise_sigma_z.png"))
        plt.close(fig)
    return written


def _save(fig, path: Path) -> Path:
    try:
        fig.savefig(path, dpi=100)
    except OSError as err:
        raise ParameterError(f"--plots: cannot write {path} ({err.strerror or err})") from None
    return path
