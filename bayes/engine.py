"""The Wreath engine: scan -> perception -> wreath-product trees -> networks -> posteriors.

Examples
--------
>>> import numpy as np
>>> from bayes.engine import Engine
>>> engine = Engine()
>>> engine.classes_.tolist()
['square', 'rectangle', 'rhombus', 'rhomboid', 'quadrilateral', 'circle']
>>> p = engine.predict_proba([{"sides_equal": (0.0005, 0.001), "angles_right": (0.3, 0.5),
...                            "diagonal_axes": (0.005, 0.01), "side_axes": (0.005, 0.01)}])
>>> str(engine.classes_[int(np.argmax(p[0]))]), round(float(p.sum()), 9)
('square', 1.0)

An engine loads its priors, noise model and hypotheses once; classifying many
scans with one engine pays that start-up once.  ``classify`` never imports
PyMC, ArviZ or pgmpy (the networks are scored by exact enumeration;
:meth:`CompiledNetwork.to_pgmpy` gives the pgmpy network on demand).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from perception.errors import GroupAxiomError, ParameterError, WreathError
from perception.sensor import KINECT_V1_NOISE, SensorNoise
from .compile import (CompiledNetwork, FaceEvidence, HypothesisSpace, Leaf, ObjectEvidence,
                      compile_evidence, evidence_from_tree, face_evidence_from_measurements,
                      hypothesis_space)
from .likelihood import load_calibration, load_face_count, load_holds_rates, with_overrides
from .score import DEFAULT_ALPHA, ObjectScore, score_network

__all__ = ["Engine", "ScanResult", "ObjectResult", "FaceResult", "result_to_dict",
           "DEFAULT_NOISE_MODEL", "noise_scale", "scaled_noise"]

#: The calibrated noise model that ``classify`` uses when present (``wreath calibrate``).
DEFAULT_NOISE_MODEL = Path(__file__).resolve().parents[1] / "priors" / "noise.json"


# ============================================================================ results
@dataclass(frozen=True)
class FaceResult:
    """A classified planar face.

    Attributes
    ----------
    id : int
    concept : str
        MAP face concept.
    probabilities : dict
        Posterior over all face concepts (sums to 1).
    log_bayes_factor : float
        MAP against runner-up, nats.
    normal : tuple of float
        Unit normal, camera frame, towards the camera.
    side_lengths_m, angles_deg : tuple of float
    complete : bool
    notation : str
        The face's wreath-product notation.
    """

    id: int
    concept: str
    probabilities: dict
    log_bayes_factor: float
    normal: tuple
    side_lengths_m: tuple
    angles_deg: tuple
    complete: bool
    notation: str = ""


@dataclass(frozen=True)
class ObjectResult:
    """A classified object.

    Attributes
    ----------
    id : int
    concept : str
        MAP object concept, or ``"unknown"`` when no hypothesis fits.
    probabilities : dict
        Posterior over all object concepts (sums to 1).
    map_concept : str
        MAP concept even when ``concept`` is ``"unknown"``.
    log_bayes_factor : float
        MAP against runner-up, nats.
    runner_up : str
    fit_p : dict
        Goodness-of-fit tail probability of the evidence under each concept.
    wreath : str
        Wreath-product notation of the object's tree.
    dimensions_m : tuple of float
    centroid_m : tuple of float
    faces : tuple of FaceResult
    complete : bool
    """

    id: int
    concept: str
    probabilities: dict
    map_concept: str
    log_bayes_factor: float
    runner_up: str
    fit_p: dict
    wreath: str
    dimensions_m: tuple
    centroid_m: tuple
    faces: tuple
    complete: bool = True


@dataclass(frozen=True, eq=False)
class ScanResult:
    """Everything the engine found in one scan.

    Attributes
    ----------
    path : str or None
    support : perception.features.Plane or None
    objects : tuple of ObjectResult
    timings_ms : dict
        ``perception``, ``concepts``, ``bayes`` (and ``load``) milliseconds.
    segmentation : perception.features.Segmentation
    networks : tuple of CompiledNetwork
        One per object, for inspection.
    content_hash : str or None
    noise_scale : float
        The factor by which the scan's noise exceeds the sensor model
        (:func:`noise_scale`); the trees and fits were judged against the model's
        noise times this factor.
    """

    path: str | None
    support: Any
    objects: tuple
    timings_ms: dict
    segmentation: Any = None
    networks: tuple = ()
    content_hash: str | None = None
    noise_scale: float = 1.0


# ============================================================================ helpers
def _tuple(a, nd=6) -> tuple:
    if a is None:
        return ()
    return tuple(round(float(x), nd) for x in np.asarray(a, float).ravel())


def _face_scale_m(face) -> float | None:
    out = getattr(face, "outline", None)
    if out is not None and len(getattr(out, "side_lengths_m", ())):
        s = float(np.max(out.side_lengths_m))
        if np.isfinite(s) and s > 0:
            return s
    pts = np.asarray(getattr(face, "points_m", np.zeros((0, 3))), float)
    pts = pts[np.all(np.isfinite(pts), axis=1)] if pts.ndim == 2 else pts
    if pts.ndim == 2 and len(pts) >= 3:
        c = pts - pts.mean(axis=0)
        s = np.linalg.svd(c, compute_uv=False)
        return float(4.0 * s[0] / np.sqrt(len(pts)))   # ~ full extent of a uniform spread
    return None


def _dimensions_m(obj) -> tuple:
    """Extents of an object (metres): fitted primitives, else along its face normals."""
    for seg in getattr(obj, "curved", ()):
        cyl = getattr(seg, "cylinder", None)
        if cyl is not None:
            d = 2 * float(cyl.radius_m)
            return _tuple([d, d, float(cyl.height_m)], 4)
        sph = getattr(seg, "sphere", None)
        if sph is not None:
            d = 2 * float(sph.radius_m)
            return _tuple([d, d, d], 4)
    faces = [f for f in getattr(obj, "faces", ()) if len(getattr(f, "points_m", ())) >= 3]
    pts = [np.asarray(f.points_m, float) for f in faces]
    pts += [np.asarray(s.points_m, float) for s in getattr(obj, "curved", ())
            if len(getattr(s, "points_m", ())) >= 3]
    if not pts:
        return ()
    P = np.concatenate(pts)
    if not np.isfinite(P).all():        # (a copy of the finite rows only when one is not)
        P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) < 3:
        return ()
    # an orthonormal frame from the face normals (largest faces first)
    axes = []
    for f in sorted(faces, key=lambda f: -len(f.points_m)):
        n = np.asarray(f.normal, float)
        for a in axes:
            n = n - (n @ a) * a
        if np.linalg.norm(n) > 0.5:
            axes.append(n / np.linalg.norm(n))
        if len(axes) == 3:
            break
    C = P - P.mean(axis=0)
    if len(axes) < 3:
        # complete the frame with the principal directions of the points
        proj = C.copy()
        for a in axes:
            proj = proj - np.outer(proj @ a, a)
        _, _, vt = np.linalg.svd(proj, full_matrices=False)
        for v in vt:
            for a in axes:
                v = v - (v @ a) * a
            if np.linalg.norm(v) > 0.5 and len(axes) < 3:
                axes.append(v / np.linalg.norm(v))
    # one partition pass per axis for both percentiles
    lo, hi = np.percentile(C @ np.array(axes).T, [0.5, 99.5], axis=0)
    return _tuple(sorted((hi - lo).tolist(), reverse=True), 4)


#: Relative uncertainty of the sensor model's noise level (depth calibration, the
#: noise model's fit): the RMS residual of the right primitive is ``sigma (1 +- this)``.
NOISE_LEVEL_REL = 0.1


def excess_residual(rms_m: float, sigma_m: float) -> tuple[float, float]:
    """The fit residual in excess of the sensor noise and its uncertainty, metres.

    A primitive that explains its points leaves the sensor noise: an RMS residual
    ``rms ~ sigma`` (to ``1 / sqrt(2 n)`` and the noise model's own accuracy
    :data:`NOISE_LEVEL_REL`), whatever the shape.  What a wrong primitive adds is
    ``delta = sqrt(rms^2 - sigma^2)``; under "the primitive holds" ``delta`` is at most
    ``sigma sqrt(2 tau + tau^2)`` (``tau`` = NOISE_LEVEL_REL), its standard uncertainty.
    """
    tau = NOISE_LEVEL_REL
    return (float(np.sqrt(max(rms_m ** 2 - sigma_m ** 2, 0.0))),
            float(sigma_m * np.sqrt(2 * tau + tau ** 2)))


def _rms_residual(pts: np.ndarray, fit) -> float:
    """RMS distance (m) of ``pts`` from a fitted sphere or cylinder surface."""
    from perception.features import radial_m
    try:
        r = np.linalg.norm(radial_m(fit, pts), axis=1) - float(fit.radius_m)
    except (AttributeError, TypeError, ValueError):
        return float("nan")
    return float(np.sqrt(np.mean(r ** 2)))


class _Fit:
    """A fit's parameters with its RMS residual on other points."""

    def __init__(self, fit, rms_m: float):
        self._fit = fit
        self.rms_m = rms_m
        self.n_points = 0

    def __getattr__(self, name):
        return getattr(self._fit, name)


def _primitive_fits(seg, noise: SensorNoise) -> dict:
    """``{kind: (rms_m, sigma_m, n)}`` of a sphere and a cylinder fitted to the SAME
    points of a curved segment (at most 400 of them, the same subsample for both).

    ``sigma_m`` is the RMS over the points of the sensor noise along the fitted
    surface's normal (:func:`concepts.build._curved_fit_measurement`: axial noise
    times cos(theta), lateral footprint times sin(theta)), what the RMS residual is
    when the primitive is right.  Perception's own fit of a primitive competes with
    the refit: the parameters with the smaller residual on these points count.  A
    primitive whose fit fails is left out.
    """
    from perception import shapes
    from perception.ransac import estimate_normals
    from concepts.build import _curved_fit_measurement
    pts = np.asarray(seg.points_m, float).reshape(-1, 3)
    ok = np.all(np.isfinite(pts), axis=1)
    pts = pts[ok]
    if len(pts) < 30:
        return {}
    step = max(1, len(pts) // 400)      # 400 points pin an RMS residual to ~4 %
    pts = pts[::step]
    out = {}
    for kind in ("sphere", "cylinder"):
        try:
            if kind == "sphere":
                f = shapes.fit_sphere(pts)
            else:
                nn = None
                if getattr(seg, "normals", None) is not None:
                    nn = np.asarray(seg.normals, float).reshape(-1, 3)
                    nn = nn[ok][::step] if len(nn) == len(ok) else None
                if nn is None or not np.all(np.isfinite(nn)):
                    nn = estimate_normals(pts, k=min(16, len(pts)))
                f = shapes.fit_cylinder(pts, shapes.cylinder_init_from_normals(pts, nn))
        except (np.linalg.LinAlgError, ValueError, WreathError):
            f = None
        if f is not None and not np.isfinite(f.rms_m):
            f = None
        given = getattr(seg, kind, None)    # perception's fit of this primitive, if any
        if given is not None:
            r_given = _rms_residual(pts, given)
            if np.isfinite(r_given) and (f is None or r_given < f.rms_m):
                f = _Fit(given, r_given)    # the better parameters on the same points
        if f is None:
            continue
        m = _curved_fit_measurement(pts, f, noise)
        if np.isfinite(m.value) and m.sigma > 0:
            out[kind] = (float(m.value), float(m.sigma), int(len(pts)))
    return out


# ============================================================================ noise scale
#: Planes that measure a scan's noise: at least this many points (a plane's RMS from
#: n points is known to 1/sqrt(2n), and a small patch sees little of a real sensor's
#: low-frequency warp, so it reads less noisy than the large faces it belongs to) ...
NOISE_SCALE_MIN_POINTS = 500
#: ... and at least this share of the largest object face's points (fragments, strips).
NOISE_SCALE_MIN_SHARE = 0.1
#: The largest object faces that may set the scale.
NOISE_SCALE_N_BIG = 3
#: Bounds of the scale.  Below 1 never: the likelihood widths were calibrated with
#: the model at its own level (bayes/data/likelihood.json), their systematic floors do
#: not scale, and a scan less noisy than the model is judged conservatively against it.
#: Above 4 the scan is too noisy for any flat/curved distinction (perception's own
#: ``_scaled_noise`` clips there too).
NOISE_SCALE_BOUNDS = (1.0, 4.0)


def noise_scale(seg, noise: SensorNoise = KINECT_V1_NOISE) -> float:
    """How many times noisier than the sensor model a scan is, from its segmentation.

    Each trustworthy plane gives the ratio of its plane-fit RMS residual to the
    model's prediction for its points (:func:`concepts.build.plane_noise_sigma_m`:
    axial, lateral and quantisation noise at each point's depth and incidence):
    the support plane (over its depth range, :func:`_support_points`) and the
    :data:`NOISE_SCALE_N_BIG` largest planar faces of the objects that have at least
    :data:`NOISE_SCALE_MIN_POINTS` points and :data:`NOISE_SCALE_MIN_SHARE` of the
    largest face's.  The scale is the SMALLEST ratio: a warped or bent face, a patch
    of a curved surface segmented as a plane or a slanted support spanning metres of
    depth reads noisier than the sensor is, never less noisy, so one flat plane
    suffices and no bent one can inflate the scale.  When no plane qualifies (a
    cloud with no support whose object is mostly curved: a tub's side takes all but
    a few hundred points), the largest curved segments with a fitted cylinder or
    sphere take the planes' place under the same size rules and the same smallest-ratio
    rule: the RMS residual of the fitted primitive over the model's prediction along
    the primitive's own normal at each point (:func:`_curved_noise_ratio`); a wrong
    primitive, like a bent plane, only reads noisier.  Clipped to
    :data:`NOISE_SCALE_BOUNDS`; 1 when neither a plane nor a fitted curved segment
    qualifies.

    Parameters
    ----------
    seg : perception.features.Segmentation
    noise : SensorNoise
        The sensor model the scan is judged against.

    Returns
    -------
    float
        Dimensionless factor >= 1.
    """
    from concepts.build import plane_noise_sigma_m
    ratios = []
    sup = getattr(seg, "support", None)
    if sup is not None and int(sup.n_points) >= NOISE_SCALE_MIN_POINTS:
        sig = plane_noise_sigma_m(_support_points(seg), sup.normal, noise)
        if np.isfinite(sig) and sig > 0 and np.isfinite(sup.rms_m):
            ratios.append(float(sup.rms_m) / sig)
    faces = [f for o in getattr(seg, "objects", ()) for f in getattr(o, "faces", ())
             if getattr(f, "plane", None) is not None]
    for f in _largest_segments(faces):
        sig = plane_noise_sigma_m(f.points_m, f.plane.normal, noise)
        if np.isfinite(sig) and sig > 0 and np.isfinite(f.plane.rms_m):
            ratios.append(float(f.plane.rms_m) / sig)
    if not ratios:
        ratios = _curved_noise_ratios(seg, noise)
    if not ratios:
        return 1.0
    return float(np.clip(min(ratios), *NOISE_SCALE_BOUNDS))


def _largest_segments(segments: list) -> list:
    """The :data:`NOISE_SCALE_N_BIG` largest of ``segments`` (faces or curved segments)
    with at least :data:`NOISE_SCALE_MIN_POINTS` points and :data:`NOISE_SCALE_MIN_SHARE`
    of the largest one's, largest first."""
    counts = [len(np.asarray(x.points_m).reshape(-1, 3)) for x in segments]
    most = max(counts, default=0)
    return [x for n, x in sorted(zip(counts, segments), key=lambda t: -t[0])
            if n >= max(NOISE_SCALE_MIN_POINTS, NOISE_SCALE_MIN_SHARE * most)][:NOISE_SCALE_N_BIG]


def _curved_noise_ratios(seg, noise: SensorNoise) -> list:
    """Noise ratios of the :data:`NOISE_SCALE_N_BIG` largest curved segments of the
    objects that carry a fitted cylinder or sphere and have at least
    :data:`NOISE_SCALE_MIN_POINTS` points and :data:`NOISE_SCALE_MIN_SHARE` of the
    largest such segment's (:func:`_curved_noise_ratio`; a segment with both
    primitives gives its smaller ratio).  Dimensionless; empty when none qualifies."""
    segs = [c for o in getattr(seg, "objects", ()) for c in getattr(o, "curved", ())
            if getattr(c, "cylinder", None) is not None or getattr(c, "sphere", None) is not None]
    ratios = []
    for c in _largest_segments(segs):
        r = [_curved_noise_ratio(c.points_m, fit, noise) for fit in (c.cylinder, c.sphere)
             if fit is not None]
        r = [x for x in r if np.isfinite(x)]
        if r:
            ratios.append(min(r))
    return ratios


def _curved_noise_ratio(points_m: np.ndarray, fit, noise: SensorNoise) -> float:
    """A fitted cylinder's or sphere's RMS residual ``fit.rms_m`` over the sensor model's
    RMS noise along the primitive's normal at its points
    (:func:`concepts.build.surface_noise_sigma_m` with the radial direction from the axis
    or the centre).  Dimensionless; NaN when the fit, its residual or the points do not
    give one."""
    from concepts.build import surface_noise_sigma_m
    from perception.features import radial_m
    rms = float(getattr(fit, "rms_m", float("nan")))
    if not (np.isfinite(rms) and rms > 0):
        return float("nan")
    sig = surface_noise_sigma_m(points_m, lambda q: radial_m(fit, q), noise)
    return rms / sig if np.isfinite(sig) and sig > 0 else float("nan")


def _support_points(seg) -> np.ndarray:
    """Stand-ins for the support's points, metres: at the depths of its pixels (maps
    ``depth`` and ``support`` of a depth scan, one pixel in 5 x 10) on the ray through its
    centroid, so that the predicted noise covers the support's depth range (a table seen
    at a slant spans metres, and the noise grows with depth) at the centroid's
    incidence; the centroid alone without those maps."""
    c = np.asarray(seg.support.centroid_m, dtype=np.float64)
    maps = getattr(seg, "maps", None) or {}
    z, m = maps.get("depth"), maps.get("support")
    if z is None or m is None or np.ndim(z) != 2 or np.shape(z) != np.shape(m) or not c[2] > 0:
        return c[None]
    zs = np.asarray(z)[::5, ::10][np.asarray(m, dtype=bool)[::5, ::10]].astype(np.float64)
    zs = zs[np.isfinite(zs) & (zs > 0)]
    return (c / c[2])[None] * zs[:, None] if len(zs) else c[None]


def scaled_noise(noise: SensorNoise, k: float) -> SensorNoise:
    """The sensor model with every noise term (axial, lateral, quantisation) times ``k``;
    the same model for ``k == 1``."""
    if k == 1.0:
        return noise
    return replace(noise, a_m=noise.a_m * k, b_per_m=noise.b_per_m * k, c_m=noise.c_m * k,
                   lateral_px=noise.lateral_px * k, lateral_angle_px=noise.lateral_angle_px * k,
                   disparity_step_px=noise.disparity_step_px * k)


# ============================================================================ engine
class Engine:
    """Classify the objects of scans into concepts with calibrated probabilities.

    Parameters
    ----------
    priors : str, Path, PriorStore, mapping or None
        Hypothesis priors: a priors store path, a loaded
        :class:`bayes.priors.PriorStore`, a mapping ``{"face": {...}, "object": {...}}``
        of probabilities, or None for the default store (``priors/default.json``).
    noise : SensorNoise, str, Path or None
        Depth-noise model: a :class:`~perception.sensor.SensorNoise`, a calibrated
        model file (``wreath calibrate``), or None for ``priors/noise.json`` when
        present, else the Kinect v1 model.
    params : mapping or None
        Expert parameters: ``"compile"`` (see :data:`bayes.compile.DEFAULT_PARAMS`),
        ``"likelihood"`` (``{property: {field: value}}``, see
        :class:`bayes.likelihood.PropertyModel`), ``"calibration"`` (a likelihood
        calibration file; None = none; default ``bayes/data/likelihood.json``, the
        noise scales that ``bench/accuracy.py --write-calibration`` fitted to the
        residuals of the pipeline), ``"alpha"`` (goodness-of-fit level for
        ``unknown``), ``"perception"`` (passed to ``segment_scan``).

    Attributes
    ----------
    classes_ : ndarray of str
        Face concepts, the column order of :meth:`predict_proba` (``level="face"``).
    object_classes_ : ndarray of str
        Object concepts, the column order of ``predict_proba(..., level="object")``.
    noise_ : SensorNoise
        The noise model in use.
    space_ : HypothesisSpace
        Hypotheses with the priors in use.
    """

    def __init__(self, priors=None, noise=None, params: Mapping | None = None):
        self.priors = priors
        self.noise = noise
        self.params = params
        self._ready = False

    # ---------------------------------------------------------------- set-up
    def _setup(self) -> None:
        if self._ready:
            return
        params = dict(self.params or {})
        unknown = set(params) - {"compile", "likelihood", "alpha", "perception", "calibration"}
        if unknown:
            raise ParameterError(f"Engine params: unknown key(s) {sorted(unknown)}; "
                                 "allowed: compile, likelihood, alpha, perception, calibration")
        self.alpha_ = float(params.get("alpha", DEFAULT_ALPHA))
        if not (0.0 <= self.alpha_ < 1.0):
            raise ParameterError(f"Engine params['alpha'] must be in [0, 1), got {self.alpha_}")
        # calibrated noise scales (bayes/data/likelihood.json, written by
        # bench/accuracy.py) under the caller's own overrides
        cal = params.get("calibration", "default")
        lik = {k: dict(v) for k, v in
               (load_calibration() if cal == "default" else
                {} if cal is None else load_calibration(cal)).items()}
        for k, v in (params.get("likelihood") or {}).items():
            lik.setdefault(k, {}).update(v)
        self.models_ = with_overrides(lik)
        self.perception_params_ = params.get("perception")
        face_p, obj_p = self._load_priors()
        from .priors import PriorStore
        ref = PriorStore.default().predictive("face")
        comp = dict(params.get("compile") or {})
        if "face_count" not in comp and cal is not None:
            # how many planar faces the current perception shows of each concept
            comp["face_count"] = (load_face_count() if cal == "default" else
                                  load_face_count(cal)) or None
        if "holds_rates" not in comp and cal is not None:
            # how often the properties a template makes no claim about hold in its views
            comp["holds_rates"] = (load_holds_rates() if cal == "default" else
                                   load_holds_rates(cal)) or None
        self.space_ = hypothesis_space(face_p, obj_p, comp, face_prior_ref=ref)
        self.noise_ = self._load_noise()
        self.classes_ = np.array(self.space_.face_concepts)
        self.object_classes_ = np.array(self.space_.object_concepts)
        self._ready = True

    def _load_priors(self):
        pri = self.priors
        if isinstance(pri, Mapping):
            bad = set(pri) - {"face", "object"}
            if bad:
                raise ParameterError(f"Engine priors: unknown level(s) {sorted(bad)}; "
                                     "give 'face' and/or 'object'")
            from .priors import PriorStore
            d = PriorStore.default()
            return (pri.get("face") or d.predictive("face"),
                    pri.get("object") or d.predictive("object"))
        if hasattr(pri, "predictive"):
            return pri.predictive("face"), pri.predictive("object")
        from .priors import PriorStore
        store = PriorStore.load(None if pri is None else pri)
        return store.predictive("face"), store.predictive("object")

    def _load_noise(self) -> SensorNoise:
        n = self.noise
        if isinstance(n, SensorNoise):
            return n
        if n is None and not DEFAULT_NOISE_MODEL.is_file():
            return KINECT_V1_NOISE
        from .noise import load_noise_model
        return load_noise_model(DEFAULT_NOISE_MODEL if n is None else n)

    def __getattr__(self, name):
        # classes_ & co. are available right after construction (set up lazily)
        if name in ("classes_", "object_classes_", "noise_", "space_", "models_", "alpha_"):
            self._setup()
            return self.__dict__[name]
        raise AttributeError(name)

    # ---------------------------------------------------------------- scans
    def _scan(self, scan, intrinsics=None, depth_scale=None):
        from perception import io
        if isinstance(scan, (str, os.PathLike)):
            return io.load_scan(scan, intrinsics=intrinsics, depth_scale=depth_scale)
        if isinstance(scan, np.ndarray):
            return io.scan_from_array(scan, intrinsics=intrinsics)
        if hasattr(scan, "points_m"):
            return scan
        if hasattr(scan, "depth_m") and hasattr(scan, "intrinsics"):   # a SynthScan
            return io.scan_from_array(np.asarray(scan.depth_m), intrinsics=scan.intrinsics,
                                      name="synth")
        raise ParameterError(f"Engine.classify: expected a path, an array or a Scan, "
                             f"got {type(scan).__name__}")

    def classify(self, scan, intrinsics=None, depth_scale=None) -> ScanResult:
        """Classify every object of one scan.

        Parameters
        ----------
        scan : str, Path, ndarray, perception.io.Scan or SynthScan
            A scan file, an array (``(H, W)`` depth in metres, ``(H, W, 3)``
            organized cloud, ``(N, 3)`` cloud) or a loaded scan.
        intrinsics : Intrinsics or "fx,fy,cx,cy", optional
        depth_scale : float, optional
            Depth units per metre of 16-bit images.

        Returns
        -------
        ScanResult

        Raises
        ------
        WreathError
            For a scan that cannot be read.
        """
        self._setup()
        t0 = time.perf_counter()
        sc = self._scan(scan, intrinsics, depth_scale)
        t1 = time.perf_counter()
        from perception.pipeline import segment_scan
        seg = segment_scan(sc, self.noise_, self.perception_params_)
        t2 = time.perf_counter()
        res = self.classify_segmentation(seg, path=getattr(sc, "path", None),
                                         content_hash=getattr(sc, "content_hash", None))
        res.timings_ms["load"] = round((t1 - t0) * 1e3, 3)
        res.timings_ms["perception"] = round((t2 - t1) * 1e3, 3)
        return res

    def classify_many(self, scans: Sequence, **kwargs) -> list[ScanResult]:
        """Classify several scans with this engine (start-up paid once)."""
        return [self.classify(s, **kwargs) for s in scans]

    def classify_segmentation(self, seg, path: str | None = None,
                              content_hash: str | None = None) -> ScanResult:
        """Classify the objects of a :class:`perception.features.Segmentation`.

        The trees and fits are judged against the engine's noise model scaled by the
        scan's own noise level (:func:`noise_scale`, kept in ``ScanResult.noise_scale``).
        """
        self._setup()
        t_c = t_b = 0.0
        objects, nets = [], []
        t0 = time.perf_counter()
        k = noise_scale(seg, self.noise_)
        noise = scaled_noise(self.noise_, k)
        t_c += time.perf_counter() - t0
        for obj in seg.objects:
            t0 = time.perf_counter()
            dims = _dimensions_m(obj)      # once: the evidence's scale and the result's extents
            _, evidence = self._evidence(obj, noise, dims)
            t1 = time.perf_counter()
            net = compile_evidence(evidence, self.space_, self.models_)
            score = score_network(net, alpha=self.alpha_, models=self.models_)
            t2 = time.perf_counter()
            t_c += t1 - t0
            t_b += t2 - t1
            objects.append(self._object_result(obj, score, dims, evidence.notation))
            nets.append(net)
        timings = {"perception": float(seg.timings_ms.get("total", 0.0))
                   if getattr(seg, "timings_ms", None) else 0.0,
                   "concepts": round(t_c * 1e3, 3), "bayes": round(t_b * 1e3, 3)}
        return ScanResult(path, seg.support, tuple(objects), timings, seg, tuple(nets),
                          content_hash, round(k, 4))

    # ---------------------------------------------------------------- objects
    def evidence(self, obj, noise: SensorNoise | None = None) -> tuple[Any, ObjectEvidence]:
        """The object's wreath-product tree (None when nothing could be built) and the
        evidence collected from it.

        Faces that have no outline (too small) join the network without leaves, so
        their posterior is what the object's posterior implies.  ``noise``: the noise
        model to judge the fits against (default the engine's, :attr:`noise_`;
        :meth:`classify_segmentation` passes it scaled to the scan).
        """
        self._setup()
        return self._evidence(obj, self.noise_ if noise is None else noise, _dimensions_m(obj))

    def _evidence(self, obj, noise: SensorNoise, dims: tuple) -> tuple[Any, ObjectEvidence]:
        """:meth:`evidence` with the object's extents ``dims`` (:func:`_dimensions_m`,
        metres) already measured."""
        from concepts.build import object_tree
        faces = list(getattr(obj, "faces", ()))
        obj_scale = max(dims) if dims else None
        try:
            tree = object_tree(obj, noise)
        except (ParameterError, GroupAxiomError):
            # neither an outlined face nor a fitted primitive, or symmetries that form
            # no group: no tree, no evidence (the object comes out unknown)
            tree = None
        if tree is None:
            ev = ObjectEvidence(int(obj.id), (), ())
        else:
            ev = evidence_from_tree(tree, object_id=obj.id,
                                    face_scales_m={f.id: _face_scale_m(f) for f in faces},
                                    object_scale_m=obj_scale)
        ev = self._with_competing_fit(obj, ev, obj_scale, noise)
        have = {f.id for f in ev.faces}
        missing = tuple(FaceEvidence(int(f.id), ()) for f in faces if f.id not in have)
        if missing:
            ev = replace(ev, faces=ev.faces + missing)
        return tree, ev

    def _with_competing_fit(self, obj, ev: ObjectEvidence, scale_m,
                            noise: SensorNoise | None = None) -> ObjectEvidence:
        """Measure the cylinder and the sphere on the same points.

        Perception fits a curved segment's better primitive and the tree keeps its
        residual; whether a sphere or a cylinder explains the points is told by both
        fits' residuals on the same points with the same noise model.  Both are
        refitted here on the largest curved segment, and the ``cylinder_fit`` /
        ``sphere_fit`` leaves become each fit's residual in excess of the sensor noise
        (:func:`excess_residual`; a primitive that holds leaves ~0).
        """
        segs = [c for c in getattr(obj, "curved", ())
                if getattr(c, "cylinder", None) is not None or getattr(c, "sphere", None) is not None]
        if not segs:
            return ev
        seg = max(segs, key=lambda c: len(c.points_m))
        fits = _primitive_fits(seg, self.noise_ if noise is None else noise)
        if not fits:
            return ev
        leaves = tuple(l for l in ev.leaves if l.prop not in ("cylinder_fit", "sphere_fit"))
        for kind, (rms, sig, n) in fits.items():
            prop = f"{kind}_fit"
            val, vsig = excess_residual(rms, sig)
            leaves += (Leaf(f"O_{prop}_e0", prop, val, vsig, n, "m", scale_m,
                            f"{kind} refit, excess over noise"),)
        return replace(ev, leaves=leaves)

    def compile(self, obj) -> CompiledNetwork:
        """The compiled network of one :class:`~perception.features.ObjectSegment`."""
        _, ev = self.evidence(obj)
        return compile_evidence(ev, self.space_, self.models_)

    def _object_result(self, obj, score: ObjectScore, dims: tuple,
                       notation: str) -> ObjectResult:
        """``dims``: the object's extents (:func:`_dimensions_m`) and ``notation``: the
        tree's notation as the evidence holds it (:func:`bayes.compile.evidence_from_tree`;
        "" without a tree)."""
        by_id = {f.id: f for f in score.faces}
        faces = []
        for f in getattr(obj, "faces", ()):
            fs = by_id.get(f.id)
            out = getattr(f, "outline", None)
            if fs is None:
                continue
            faces.append(FaceResult(
                f.id, fs.concept, fs.probabilities, fs.log_bayes_factor, _tuple(f.normal),
                _tuple(out.side_lengths_m) if out is not None else (),
                _tuple(out.angles_deg, 3) if out is not None else (),
                bool(f.complete), ""))
        return ObjectResult(obj.id, score.concept, score.probabilities, score.map_concept,
                            score.log_bayes_factor, score.runner_up, score.fit_p, notation,
                            dims, _tuple(obj.centroid_m), tuple(faces),
                            bool(getattr(obj, "complete", True)))

    # ---------------------------------------------------------------- arrays
    def predict_proba(self, measurements: Sequence[Mapping], level: str = "face",
                      scale_m: float | Sequence[float] | None = None) -> np.ndarray:
        """Posterior probabilities for rows of measurements (sklearn-style).

        Parameters
        ----------
        measurements : sequence of mapping or of WreathProduct
            One row per face (object): a mapping property -> ``Measurement`` or
            ``(value, sigma)`` (or a list of them), or a wreath-product tree
            (:func:`concepts.build.face_tree` / ``object_tree``).  ``level="face"``:
            a face's properties, scored against the face priors alone;
            ``level="object"``: an object's properties (and, for a tree, its faces).
        level : {"face", "object"}
        scale_m : float or sequence, optional
            Face (object) size in metres per row, for the relative deviation priors.

        Returns
        -------
        ndarray (n_rows, n_classes)
            Columns in the order of :attr:`classes_` (faces) or
            :attr:`object_classes_` (objects); rows sum to one.
        """
        self._setup()
        if level not in ("face", "object"):
            raise ParameterError(f"predict_proba: level must be 'face' or 'object', got {level!r}")
        rows = list(measurements)
        scales = (list(scale_m) if isinstance(scale_m, (list, tuple, np.ndarray))
                  else [scale_m] * len(rows))
        if len(scales) != len(rows):
            raise ParameterError(f"predict_proba: {len(scales)} scale_m values for "
                                 f"{len(rows)} rows")
        out = []
        for row, sc in zip(rows, scales):
            if hasattr(row, "walk") and hasattr(row, "measurements"):   # a wreath-product tree
                ev = evidence_from_tree(row, face_scales_m=None if sc is None else [sc],
                                        object_scale_m=sc)
                if level == "face":
                    if len(ev.faces) != 1:
                        raise ParameterError(f"predict_proba: a face row must be one face "
                                             f"tree, got a tree with {len(ev.faces)} faces")
                    net = compile_evidence(ObjectEvidence(0, (), ev.faces),
                                           self._face_only_space(), self.models_)
                    out.append(net.posterior().faces[0])
                else:
                    net = compile_evidence(ev, self.space_, self.models_)
                    out.append(net.posterior().object)
                continue
            if not isinstance(row, Mapping):
                raise ParameterError("predict_proba: each row must be a mapping property -> "
                                     f"measurement or a tree, got {type(row).__name__}")
            fe = face_evidence_from_measurements(row, 0, sc)
            if level == "face":
                ev = ObjectEvidence(0, (), (fe,))
                net = compile_evidence(ev, self._face_only_space(), self.models_)
                out.append(net.posterior().faces[0])
            else:
                leaves = tuple(l.__class__(f"O_{l.name[3:]}", *[getattr(l, a) for a in
                               ("prop", "value", "sigma", "n", "unit", "scale_m", "source")])
                               for l in fe.leaves)
                net = compile_evidence(ObjectEvidence(0, leaves, (), faces_observed=False),
                                       self.space_, self.models_)
                out.append(net.posterior().object)
        return np.array(out).reshape(len(rows), -1)

    def predict(self, measurements: Sequence[Mapping], level: str = "face", **kw) -> np.ndarray:
        """MAP concepts for rows of measurements (see :meth:`predict_proba`)."""
        p = self.predict_proba(measurements, level, **kw)
        names = self.classes_ if level == "face" else self.object_classes_
        return names[np.argmax(p, axis=1)] if len(p) else np.array([], dtype=names.dtype)

    def _face_only_space(self) -> HypothesisSpace:
        """A space whose single object state lets every face concept keep its prior."""
        sp = self.__dict__.get("_face_space")
        if sp is None:
            s = self.space_
            fgo = (s.face_prior / s.face_prior.sum())[:, None]
            sp = HypothesisSpace(s.face_concepts, ("any",), s.face_props, (), s.face_holds,
                                 np.zeros((0, 1)), fgo, s.face_prior, np.ones(1),
                                 s.face_asserts, {}, face_corrupt=s.face_corrupt,
                                 corrupt_holds=s.corrupt_holds)
            self.__dict__["_face_space"] = sp
        return sp


# ============================================================================ JSON
def _plane_dict(plane) -> dict | None:
    if plane is None:
        return None
    return {"normal": list(_tuple(plane.normal)), "offset_m": round(float(plane.offset_m), 6)}


def _finite(x):
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def result_to_dict(result: ScanResult) -> dict:
    """The per-scan JSON document of DESIGN §2 (``{"scans": [this, ...]}`` is the file).

    Keys: ``scan``, ``support`` (``normal``, ``offset_m`` or null), ``objects``
    (``id``, ``concept``, ``probabilities`` over all object concepts, ``wreath``,
    ``dimensions_m``, ``centroid_m``, ``faces`` with ``id``, ``concept``,
    ``probabilities`` over all face concepts, ``normal``, ``side_lengths_m``,
    ``angles_deg``, ``complete``; plus ``map_concept``, ``log_bayes_factor``,
    ``fit_p``), ``timings_ms`` (``perception``, ``concepts``, ``bayes``), and
    ``noise_scale`` (:attr:`ScanResult.noise_scale`, an extra key DESIGN §2 allows).
    """
    objs = []
    for o in result.objects:
        objs.append({
            "id": int(o.id), "concept": o.concept,
            "probabilities": {k: round(float(v), 6) for k, v in o.probabilities.items()},
            "wreath": o.wreath, "dimensions_m": list(o.dimensions_m),
            "centroid_m": list(o.centroid_m),
            "faces": [{"id": int(f.id), "concept": f.concept,
                       "probabilities": {k: round(float(v), 6)
                                         for k, v in f.probabilities.items()},
                       "normal": list(f.normal), "side_lengths_m": list(f.side_lengths_m),
                       "angles_deg": list(f.angles_deg), "complete": bool(f.complete),
                       "log_bayes_factor": _finite(round(float(f.log_bayes_factor), 4))}
                      for f in o.faces],
            "map_concept": o.map_concept,
            "log_bayes_factor": _finite(round(float(o.log_bayes_factor), 4)),
            "fit_p": {k: float(f"{float(v):.4g}") for k, v in o.fit_p.items()},
            "complete": bool(o.complete)})
    t = result.timings_ms
    return {"scan": result.path, "support": _plane_dict(result.support), "objects": objs,
            "timings_ms": {k: round(float(t.get(k, 0.0)), 3)
                           for k in ("perception", "concepts", "bayes")},
            "noise_scale": round(float(getattr(result, "noise_scale", 1.0)), 4)}
