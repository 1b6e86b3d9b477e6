"""Noise-aware likelihoods of measured fit errors: ``p(e | property holds)`` and ``p(e | not)``.

Every leaf of a compiled network (:mod:`bayes.compile`) carries one measured fit
error ``e >= 0`` (a :class:`concepts.wreath.Measurement`: ``value``, ``sigma``,
``n``, ``unit``) of one property (``sides_equal``, ``angles_right``, ...).  This
module turns it into a likelihood vector over the two states of the property
node, ``[p(e | holds), p(e | not holds)]``.  No thresholds are involved:

* **holds** -- the ideal value is 0, so ``e`` is the magnitude of the measurement
  noise: a half-normal with scale ``k * sigma`` (``sigma`` follows the sensor noise
  at the measured distance, the face size and the point count; ``k`` absorbs that
  most errors are maxima over several sides or corners), mixed with a small
  small probability of a gross error (distributed like a deviation) so that one
  bad corner does not give an unbounded log-odds.
* **not holds** -- the property is violated by a deviation ``delta`` drawn from the
  range that real objects of the competing classes show (a rectangle's
  ``|a - b|`` over realistic aspect ratios, a rhombus's ``|angle - 90|`` over
  realistic corner angles, ...), and then measured with the same noise:
  ``e = |delta + eps|``, ``eps ~ N(0, (k sigma)^2)``.  ``delta`` is piecewise uniform
  (:class:`DeviationPrior`), so the folded convolution has a closed form in the
  normal CDF.  Metric deviations that scale with the object (side-length
  differences, straightness) are given relative to a size ``scale_m`` (the face's
  longest side or the object's largest dimension).

Examples
--------
>>> from bayes.likelihood import log_likelihood
>>> lh, ln = log_likelihood("angles_right", 0.5, 1.0)     # 0.5 deg off, sigma 1 deg
>>> bool(lh > ln)
True
>>> lh, ln = log_likelihood("angles_right", 25.0, 1.0)    # a 65 deg rhombus corner
>>> bool(lh < ln - 3)       # capped by the 5 % gross-error rate of corner angles
True
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Mapping

import numpy as np
from scipy.special import ndtr

from perception.errors import ParameterError

__all__ = ["DeviationPrior", "PropertyModel", "PROPERTY_MODELS", "log_likelihood",
           "likelihood_vector", "holds_tail_probability", "property_model", "with_overrides",
           "CALIBRATION", "load_calibration", "calibration_document", "load_face_count",
           "load_holds_rates", "CORNER_SYSTEMATIC_DEG",
           "PARALLEL_SYSTEMATIC_DEG", "AXES_SYSTEMATIC", "DIHEDRAL_SYSTEMATIC_DEG"]

_LOG_FLOOR = -700.0
_SQRT_2_OVER_PI = float(np.sqrt(2.0 / np.pi))
#: Probability mass of the not-holds deviations beyond the modelled range.
_TAIL_MASS = 1e-3


@dataclass(frozen=True)
class DeviationPrior:
    """Piecewise-uniform distribution of the deviation ``delta`` when a property does not hold.

    Parameters
    ----------
    edges : tuple of float
        Bin edges, increasing, in the measurement's unit (or as a fraction of the
        size ``scale_m`` when ``relative``).
    weights : tuple of float
        Probability mass of each bin (normalised on use), ``len(edges) - 1`` values.
    relative : bool
        True when ``delta`` scales with the size of the face or object.
    """

    edges: tuple
    weights: tuple
    relative: bool = False

    def __post_init__(self):
        e = np.asarray(self.edges, float)
        w = np.asarray(self.weights, float)
        if e.ndim != 1 or e.size < 2 or np.any(np.diff(e) <= 0) or e[0] < 0:
            raise ParameterError(f"DeviationPrior edges must increase from >= 0, got {self.edges}")
        if w.shape != (e.size - 1,) or np.any(w < 0) or w.sum() <= 0:
            raise ParameterError(f"DeviationPrior needs {e.size - 1} non-negative weights, "
                                 f"got {self.weights}")


@dataclass(frozen=True)
class PropertyModel:
    """Likelihood model of one property's fit error.

    Parameters
    ----------
    name : str
        Property (measurement key), e.g. ``"angles_right"``.
    unit : str
        Unit of the fit error (``"m"``, ``"deg"``, ``"1"``).
    not_holds : DeviationPrior
        Deviations shown by objects for which the property does not hold.
    sigma_scale : float
        ``k``: the holds distribution is a half-normal with scale ``k * sigma``.
    outlier_weight : float
        Probability that a measurement of a property that holds is a gross error
        (it is then distributed like a deviation).
    sigma_floor : float
        Smallest ``sigma`` used (noiseless data), in the measurement's unit.
    weight : float
        Exponent on the likelihood (1 = independent evidence; < 1 tempers
        measurements that are correlated with others of the same face).
    systematic : float
        Systematic error of a real camera, in the measurement's unit, combined in
        quadrature with the scaled random error: the width is
        ``hypot(k * sigma, systematic)``.  Synthesized scenes have exact intrinsics
        and no depth distortion, so the calibration fits ``k`` without it
        (``bench/accuracy.py``) and it is set from real scans.
    """

    name: str
    unit: str
    not_holds: DeviationPrior
    sigma_scale: float = 1.0
    outlier_weight: float = 0.005
    sigma_floor: float = 1e-6
    weight: float = 1.0
    systematic: float = 0.0

    # ------------------------------------------------------------------ densities
    def _sigma(self, sigma) -> np.ndarray:
        s = np.asarray(sigma, float)
        s = np.where(np.isfinite(s), s, self.sigma_floor)
        s = self.sigma_scale * np.maximum(s, self.sigma_floor)
        return np.hypot(s, self.systematic) if self.systematic > 0 else s

    @cached_property
    def _table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bin edges (with the tail bins), lower edges, upper edges, and normalised weights."""
        edges = np.asarray(self.not_holds.edges, float)
        w = np.asarray(self.not_holds.weights, float)
        w = (1.0 - _TAIL_MASS) * w / w.sum()
        # a thin tail beyond the range (gross errors), as more uniform bins so that the
        # likelihood ratio stays monotone: mass 1e-3 spread over [top, 16 top]
        top = edges[-1]
        edges = np.concatenate([edges, top * np.array([2.0, 4.0, 8.0, 16.0])])
        w = np.concatenate([w, _TAIL_MASS * np.array([0.4, 0.3, 0.2, 0.1])])
        return edges, w

    def _log_core(self, e, s) -> np.ndarray:
        return np.log(_SQRT_2_OVER_PI / s) - 0.5 * (e / s) ** 2

    def _log_deviation(self, e, s, scale_m) -> np.ndarray:
        edges, w = self._table
        e_, s_ = np.broadcast_arrays(e, s)
        e_, s_ = e_[..., None], s_[..., None]
        if self.not_holds.relative:
            if scale_m is None:
                raise ParameterError(f"property {self.name!r} needs a size scale_m for its "
                                     "relative deviation prior")
            edges = edges * np.maximum(np.asarray(scale_m, float), 1e-6)[..., None]
        a, b = edges[..., :-1], edges[..., 1:]
        z = np.stack(np.broadcast_arrays((e_ - a) / s_, (e_ - b) / s_,
                                         (-e_ - a) / s_, (-e_ - b) / s_))
        c = ndtr(z)
        mass = c[0] - c[1] + c[2] - c[3]
        dens = np.sum(w * np.maximum(mass, 0.0) / (b - a), axis=-1)
        with np.errstate(divide="ignore"):
            return np.maximum(np.log(dens), _LOG_FLOOR)

    def log_not_holds(self, value, sigma, scale_m=None) -> np.ndarray:
        """``log p(e | not holds)``: ``e = |delta + eps|``, ``delta`` from :attr:`not_holds`,
        ``eps ~ N(0, (k sigma)^2)``."""
        e = np.abs(np.asarray(value, float))
        s = self._sigma(sigma)
        return self._log_deviation(e, s, scale_m) * self.weight

    def log_holds(self, value, sigma, scale_m=None) -> np.ndarray:
        """``log p(e | holds)``: half-normal ``k sigma``; with probability ``outlier_weight``
        a gross error that looks like a deviation."""
        e = np.abs(np.asarray(value, float))
        s = self._sigma(sigma)
        eta = self.outlier_weight
        core = np.log1p(-eta) + self._log_core(e, s)
        if eta <= 0:
            return core * self.weight
        wide = np.log(eta) + self._log_deviation(e, s, scale_m)
        return np.logaddexp(core, wide) * self.weight

    def log_likelihood(self, value, sigma, scale_m=None) -> np.ndarray:
        """``[log p(e | holds), log p(e | not)]`` stacked on the last axis.

        The ratio ``p(e|holds) / p(e|not)`` falls monotonically as ``e`` grows
        (both share the noise ``k sigma``; the deviations are >= 0).
        """
        e = np.abs(np.asarray(value, float))
        s = self._sigma(sigma)
        dev = self._log_deviation(e, s, scale_m)
        eta = self.outlier_weight
        core = np.log1p(-eta) + self._log_core(e, s)
        lh = np.logaddexp(core, np.log(eta) + dev) if eta > 0 else core
        return np.stack([lh * self.weight, dev * self.weight], axis=-1)

    def tail_probability(self, value, sigma) -> np.ndarray:
        """``P(E >= e | holds)`` under the core half-normal (goodness of fit)."""
        e = np.abs(np.asarray(value, float))
        return 2.0 * ndtr(-e / self._sigma(sigma))


def _dp(edges, weights, relative=False) -> DeviationPrior:
    return DeviationPrior(tuple(float(x) for x in edges), tuple(float(x) for x in weights),
                          relative)


#: Systematic error of a real camera's corner-angle statistic ``angles_right``,
#: degrees (see :attr:`PropertyModel.systematic`) ...
CORNER_SYSTEMATIC_DEG = 1.0
#: ... and of ``opposite_sides_parallel`` (a shear keeps sides parallel), degrees.
PARALLEL_SYSTEMATIC_DEG = 0.5
#: ... and of the dihedral statistics ``dihedral_right``, ``adjacent_right``, degrees: the
#: same nominal intrinsics and depth distortion tilt the fitted planes of a real box's
#: faces -- the faces of real boxes in the PCL Kinect scans meet 1.5-2.5 deg off 90
#: (the grabber frames' shoebox 1.5 / 2.0 / 1.6 deg, the milk carton's sides 2.4 deg,
#: the clorox scene's carton 2.5 deg at a random width of 0.9 deg), and the random
#: width of a dihedral between large near faces falls to 0.3-0.5 deg; like the
#: corners, 1 deg on the statistic.
DIHEDRAL_SYSTEMATIC_DEG = 1.0
#: Systematic error of the mirror-axis statistics (``diagonal_axes``, ``side_axes``:
#: ``1 - PRST score``) that the same camera shear gives, dimensionless.
AXES_SYSTEMATIC = 0.03

#: The likelihood model of every property the concept library names.  The
#: not-holds deviation ranges describe the objects Wreath meets (boxes from
#: 1:1.15 to 1:5 aspect, parallelogram corners of 35-80 deg, ...).  The
#: ``sigma_scale`` values (the measured errors' spread relative to their stated
#: sigma, median / 0.674) and the object-level gross-error rates come from the
#: holds-residuals of 300 synthesized Kinect scenes (``bench/accuracy.py
#: --calibrate``); face-level gross errors are mostly whole mis-segmented faces,
#: which the compiler's ``face_corrupt`` node models, so they keep 2 % here.
PROPERTY_MODELS: dict[str, PropertyModel] = {m.name: m for m in (
    # --- face level
    PropertyModel("sides_straight", "m", _dp([0.005, 0.03, 0.15], [0.5, 0.5], True),
                  sigma_scale=1.2, outlier_weight=0.02, sigma_floor=2e-5),
    # a rectangle's |a - b| / max(a, b) over the aspect ratios of real boxes (sides of
    # 8-35 cm drawn independently): flat to 0.45, then falling
    PropertyModel("sides_equal", "m", _dp([0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.85],
                                          [0.02, 0.05, 0.07, 0.15, 0.15, 0.21, 0.2, 0.15], True),
                  sigma_scale=2.1, outlier_weight=0.02, sigma_floor=2e-5),
    # the same deviations, measured on the adjacent faces' shared edges
    PropertyModel("sides_equal_adjacent", "m",
                  _dp([0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.85],
                      [0.02, 0.05, 0.07, 0.15, 0.15, 0.21, 0.2, 0.15], True),
                  sigma_scale=2.0, outlier_weight=0.05, sigma_floor=2e-5),
    # the corner angle and the side lengths of an outline of 5+ corners, from its two
    # direction families: the deviations of angles_right and sides_equal
    PropertyModel("side_families_right", "deg", _dp([0.0, 3.0, 10.0, 20.0, 50.0, 70.0],
                                                    [0.02, 0.05, 0.15, 0.68, 0.1]),
                  sigma_scale=1.7, outlier_weight=0.02, sigma_floor=0.05,
                  systematic=CORNER_SYSTEMATIC_DEG),
    PropertyModel("side_families_equal", "m",
                  _dp([0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.85],
                      [0.02, 0.05, 0.07, 0.15, 0.15, 0.21, 0.2, 0.15], True),
                  sigma_scale=2.0, outlier_weight=0.02, sigma_floor=2e-5),
    PropertyModel("opposite_sides_equal", "m", _dp([0.0, 0.1, 0.6], [0.4, 0.6], True),
                  sigma_scale=1.6, outlier_weight=0.02, sigma_floor=2e-5),
    # corner angles: besides the random error of the fitted edge lines, a real camera's
    # nominal intrinsics and depth distortion shear an obliquely seen face -- the right
    # corners of real boxes in the PCL Kinect scans read 2.5-3 deg off (the grabber
    # frames' shoebox lid and laptop lid 2.8 deg, the milk carton's side 2.5 deg) where
    # the outline's random error is 0.15-0.9 deg: a systematic 1 deg on the statistic;
    # a shear keeps opposite sides parallel (only perspective and distortion do not)
    PropertyModel("angles_right", "deg", _dp([0.0, 3.0, 10.0, 20.0, 50.0, 70.0],
                                          [0.02, 0.05, 0.15, 0.68, 0.1]),
                  sigma_scale=1.7, outlier_weight=0.02, sigma_floor=0.05,
                  systematic=CORNER_SYSTEMATIC_DEG),
    PropertyModel("opposite_sides_parallel", "deg", _dp([0.0, 5.0, 20.0, 60.0],
                                                        [0.2, 0.4, 0.4]),
                  sigma_scale=1.2, outlier_weight=0.02, sigma_floor=0.05,
                  systematic=PARALLEL_SYSTEMATIC_DEG),
    # the same shear breaks a face's mirror symmetry: ``1 - PRST score`` of about
    # (short / long side) tan(shear), 0.03-0.07 on the grabber frames' laptop lid
    PropertyModel("diagonal_axes", "1", _dp([0.0, 0.03, 0.1, 0.3, 0.6, 0.85],
                                          [0.02, 0.08, 0.17, 0.53, 0.2]),
                  sigma_scale=2.3, outlier_weight=0.02, sigma_floor=1e-3,
                  systematic=AXES_SYSTEMATIC),
    PropertyModel("side_axes", "1", _dp([0.0, 0.1, 0.3, 0.6, 0.9],
                                          [0.03, 0.1, 0.67, 0.2]),
                  sigma_scale=1.6, outlier_weight=0.02, sigma_floor=1e-3,
                  systematic=AXES_SYSTEMATIC),
    PropertyModel("four_corners", "1", _dp([0.0, 1.0, 3.0, 5.0, 8.0],
                                          [0.03, 0.1, 0.82, 0.05]),
                  sigma_scale=1.0, outlier_weight=0.02, sigma_floor=0.02),
    PropertyModel("radius_constant", "1", _dp([0.0, 0.07, 0.12, 0.3, 0.6],
                                          [0.03, 0.47, 0.4, 0.1]),
                  sigma_scale=1.0, outlier_weight=0.02, sigma_floor=1e-3),
    # the excess plane residual of a patch of a cylinder or sphere segmented as a face:
    # a few millimetres over a 5-30 cm face
    PropertyModel("flat", "m", _dp([0.0, 0.01, 0.03, 0.1, 0.3], [0.2, 0.45, 0.3, 0.05], True),
                  sigma_scale=1.0, outlier_weight=0.02, sigma_floor=2e-5),
    # --- object level
    PropertyModel("faces_congruent", "m", _dp([0.0, 0.02, 0.05, 0.1, 0.3, 0.8],
                                          [0.02, 0.05, 0.07, 0.3, 0.56], True),
                  sigma_scale=2.8, outlier_weight=0.02, sigma_floor=2e-5),
    PropertyModel("dihedral_right", "deg", _dp([0.0, 5.0, 15.0, 55.0, 70.0],
                                               [0.04, 0.16, 0.72, 0.08]),
                  sigma_scale=1.0, outlier_weight=0.08, sigma_floor=0.05,
                  systematic=DIHEDRAL_SYSTEMATIC_DEG),
    # the same dihedral deviations, between one face and its adjacent faces (a face's
    # role in its object: a prism's base is perpendicular to every side)
    PropertyModel("adjacent_right", "deg", _dp([0.0, 5.0, 15.0, 55.0, 70.0],
                                               [0.04, 0.16, 0.72, 0.08]),
                  sigma_scale=1.0, outlier_weight=0.08, sigma_floor=0.05,
                  systematic=DIHEDRAL_SYSTEMATIC_DEG),
    # share of an object's points off its planar faces when it is not planar: a
    # cylinder's side against its cap (0.5-0.9), a sphere (0.9-1)
    PropertyModel("planar", "1", _dp([0.15, 0.5, 0.9, 1.0], [0.2, 0.45, 0.35]),
                  sigma_scale=1.0, outlier_weight=0.12, sigma_floor=1e-3),
    # share of an object's points on planar faces when it is not curved all over: a
    # cylinder's cap (0.1-0.7), a polyhedron with a false curved strip (0.6-1)
    PropertyModel("curved", "1", _dp([0.0, 0.1, 0.5, 0.9, 1.0], [0.1, 0.3, 0.3, 0.3]),
                  sigma_scale=1.0, outlier_weight=0.05, sigma_floor=1e-3),
    # RMS residual of a primitive fitted to points it does not explain: a few per cent
    # to a third of the object's size (a box's corner seen as a cylinder, ...)
    PropertyModel("cylinder_fit", "m", _dp([0.0, 0.005, 0.02, 0.08, 0.3],
                                          [0.03, 0.2, 0.6, 0.17], True),
                  sigma_scale=1.2, outlier_weight=0.02, sigma_floor=2e-5),
    PropertyModel("sphere_fit", "m", _dp([0.0, 0.005, 0.02, 0.08, 0.3],
                                          [0.03, 0.2, 0.6, 0.17], True),
                  sigma_scale=1.2, outlier_weight=0.02, sigma_floor=2e-5),
)}

#: Fallback for a property that the library knows but this table does not:
#: a deviation of 2 to 50 sigma-free units, relative to nothing.
_GENERIC = PropertyModel("generic", "1", _dp([0.0, 0.1, 1.0, 10.0], [0.2, 0.4, 0.4]),
                         sigma_scale=1.3, sigma_floor=1e-3)


def property_model(name: str, models: Mapping[str, PropertyModel] | None = None) -> PropertyModel:
    """The :class:`PropertyModel` of property ``name`` (a generic one for unknown names)."""
    table = PROPERTY_MODELS if models is None else models
    m = table.get(name)
    return m if m is not None else replace(_GENERIC, name=name)


def with_overrides(overrides: Mapping[str, Mapping] | None) -> dict[str, PropertyModel]:
    """A copy of :data:`PROPERTY_MODELS` with fields replaced per property.

    Parameters
    ----------
    overrides : mapping
        ``{property: {field: value}}``, e.g. ``{"angles_right": {"sigma_scale": 2.0}}``.

    Raises
    ------
    ParameterError
        For an unknown field.
    """
    table = dict(PROPERTY_MODELS)
    for name, fields in (overrides or {}).items():
        base = property_model(name, table)
        bad = set(fields) - set(PropertyModel.__dataclass_fields__) - {"name"}
        if bad:
            raise ParameterError(f"unknown likelihood parameter(s) {sorted(bad)} for {name!r}")
        table[name] = replace(base, **dict(fields))
    return table


def log_likelihood(name: str, value, sigma, scale_m=None,
                   models: Mapping[str, PropertyModel] | None = None) -> np.ndarray:
    """``[log p(e | holds), log p(e | not holds)]`` of a fit error of property ``name``.

    Parameters
    ----------
    name : str
        Property (measurement key).
    value, sigma : float or array
        Fit error and its standard uncertainty under "holds", in the property's unit.
    scale_m : float or array, optional
        Size of the face or object, metres (needed by relative deviation priors).
    models : mapping, optional
        Property models (default :data:`PROPERTY_MODELS`).

    Returns
    -------
    ndarray (..., 2)
    """
    m = property_model(name, models)
    if m.not_holds.relative and scale_m is None:
        scale_m = 0.2
    return m.log_likelihood(value, sigma, scale_m)


def likelihood_vector(name: str, value, sigma, scale_m=None, models=None) -> np.ndarray:
    """Likelihoods ``[p(e|holds), p(e|not)]`` scaled so that the largest is 1 (pgmpy virtual evidence)."""
    ll = log_likelihood(name, value, sigma, scale_m, models)
    return np.exp(ll - ll.max(axis=-1, keepdims=True))


def holds_tail_probability(name: str, value, sigma, models=None) -> np.ndarray:
    """``P(E >= e | holds)`` of a fit error (small = the noise does not explain it)."""
    return property_model(name, models).tail_probability(value, sigma)


# ----------------------------------------------------------------------------- calibration
#: Noise scales and gross-error rates fitted to the residuals that the current
#: perception and builders show on synthesized Kinect scenes
#: (``bench/accuracy.py --write-calibration``); applied over the defaults above.
CALIBRATION = Path(__file__).resolve().parent / "data" / "likelihood.json"
_CAL_FORMAT = "wreath-likelihood-calibration"
_CAL_FIELDS = ("sigma_scale", "outlier_weight")


def calibration_document(overrides: Mapping[str, Mapping], source: str = "",
                         face_count: Mapping[str, list] | None = None,
                         holds_rates: Mapping[str, Mapping] | None = None) -> dict:
    """The JSON document of a likelihood calibration (``{property: {field: value}}``;
    ``face_count``: ``{object concept: P(planar faces seen = 0, 1, 2, 3, >= 4)}``;
    ``holds_rates``: ``{object concept: {property: P(holds)}}`` for the properties its
    template makes no claim about)."""
    for name, fields in overrides.items():
        bad = set(fields) - set(_CAL_FIELDS)
        if bad:
            raise ParameterError(f"likelihood calibration: fields {sorted(bad)} of {name!r} "
                                 f"are not calibrated (only {', '.join(_CAL_FIELDS)})")
    doc = {"format": _CAL_FORMAT, "version": 1, "source": source,
           "properties": {k: {f: float(v) for f, v in d.items()} for k, d in overrides.items()}}
    if face_count:
        doc["face_count"] = {k: [round(float(x), 4) for x in v] for k, v in face_count.items()}
    if holds_rates:
        doc["holds_rates"] = {c: {k: round(float(x), 4) for k, x in d.items()}
                              for c, d in holds_rates.items()}
    return doc


def _calibration_entry(path, key: str, what: str) -> tuple[Path, dict]:
    """The calibration file's path and its ``key`` entry, an object concept -> ``what``
    mapping ({} when the file or the entry is absent)."""
    p = CALIBRATION if path is None else Path(path)
    if not p.is_file():
        return p, {}
    entry = _read_calibration(p)[0].get(key) or {}
    if not isinstance(entry, dict):
        raise ParameterError(f"{p}: {key} must be an object concept -> {what}")
    return p, entry


def load_holds_rates(path=None) -> dict:
    """``{object concept: {property: P(holds)}}`` of a calibration file ({} when the file
    or the entry is absent).

    Raises
    ------
    ParameterError
        For an entry that is not a mapping of probabilities.
    """
    p, hr = _calibration_entry(path, "holds_rates", "rates")
    out = {}
    for c, d in hr.items():
        if not isinstance(d, dict) or not all(
                isinstance(x, (int, float)) and np.isfinite(x) and 0 <= x <= 1 for x in d.values()):
            raise ParameterError(f"{p}: holds_rates.{c} = {d!r} must map properties to "
                                 f"probabilities")
        out[str(c)] = {str(k): float(x) for k, x in d.items()}
    return out


def load_face_count(path=None) -> dict:
    """``{object concept: [P(0), ..., P(>= 4) planar faces seen]}`` of a calibration file
    ({} when the file or the entry is absent).

    Raises
    ------
    ParameterError
        For an entry that is not a list of positive numbers.
    """
    p, fc = _calibration_entry(path, "face_count", "probabilities")
    out = {}
    for k, v in fc.items():
        if not isinstance(v, list) or not v or not all(
                isinstance(x, (int, float)) and np.isfinite(x) and x > 0 for x in v):
            raise ParameterError(f"{p}: face_count.{k} = {v!r} must be positive probabilities")
        out[str(k)] = [float(x) for x in v]
    return out


def load_calibration(path=None) -> dict:
    """Overrides ``{property: {field: value}}`` from a calibration file; {} when absent.

    Raises
    ------
    ParameterError
        For a file that is not a Wreath likelihood calibration or has bad values.
    """
    p = CALIBRATION if path is None else Path(path)
    if not p.is_file():
        if path is None:
            return {}
        raise ParameterError(f"{p}: likelihood calibration file not found")
    return _read_calibration(p)[1]


def _read_calibration(p: Path) -> tuple[dict, dict]:
    """The validated document of an existing calibration file and its property overrides."""
    from perception.io import read_json
    doc = read_json(p)
    if not isinstance(doc, dict) or doc.get("format") != _CAL_FORMAT or \
            not isinstance(doc.get("properties"), dict):
        raise ParameterError(f"{p}: not a Wreath likelihood calibration "
                             f"(format {_CAL_FORMAT!r} expected)")
    out = {}
    for name, fields in doc["properties"].items():
        if not isinstance(fields, dict):
            raise ParameterError(f"{p}: entry {name!r} must be an object")
        f = {}
        for k, v in fields.items():
            if k not in _CAL_FIELDS or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ParameterError(f"{p}: {name}.{k} = {v!r} is not a calibrated number")
            if (k == "sigma_scale" and v <= 0) or (k == "outlier_weight" and not 0 <= v < 1):
                raise ParameterError(f"{p}: {name}.{k} = {v} is out of range")
            f[k] = float(v)
        out[str(name)] = f
    return doc, out
