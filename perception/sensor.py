"""Depth-sensor noise model (Kinect v1 class structured-light cameras).

Axial noise after Nguyen, Izadi & Lovell (2012):

    sigma_z(z, theta) = a + b (z - 0.4)^2 + (c / sqrt(z)) theta^2 / (pi/2 - theta)^2   [m]

with a = 0.0012 m, b = 0.0019 m^-1, c = 0.0001 m^1.5, theta the angle between the
surface normal and the viewing ray; lateral noise sigma_L = 0.8 + 0.035 theta/(pi/2 - theta) px.
Depth is quantised in 1/8 px of disparity with baseline b = 0.075 m, a depth
step of z^2 / (8 f b) (about 3 mm at 1 m with f = 580 px).

The same model drives the synthesizer (:mod:`perception.synth`), the
uncertainties of measured features, and the widths of the likelihoods in
:mod:`bayes.likelihood`.  ``wreath calibrate`` replaces a and b by values fitted
to real scans.

Examples
--------
>>> from perception.sensor import KINECT_V1_NOISE
>>> round(KINECT_V1_NOISE.sigma_z(1.0) * 1000, 3)   # mm at 1 m, frontal
1.884
"""
from __future__ import annotations

from dataclasses import dataclass, asdict

import numpy as np

__all__ = ["SensorNoise", "KINECT_V1_NOISE", "quantisation_step_m", "effective_sigma_m"]

#: Projector-camera baseline of the Kinect v1, metres.
KINECT_BASELINE_M = 0.075
#: Disparity resolution of the Kinect v1, pixels.
KINECT_DISPARITY_STEP_PX = 1.0 / 8.0
#: Largest incidence angle of the noise model, radians (85 deg: grazing views stay finite).
NOISE_MAX_INCIDENCE_RAD = float(np.deg2rad(85.0))


@dataclass(frozen=True)
class SensorNoise:
    """Parameters of the axial and lateral noise of a depth camera.

    Parameters
    ----------
    a_m : float
        Constant axial term, metres.
    b_per_m : float
        Quadratic axial term, metres per metre squared, around ``z0_m``.
    c_m : float
        Angular term coefficient (Nguyen et al. 0.0001).
    z0_m : float
        Depth of least noise, metres (0.4 for the Kinect v1).
    lateral_px : float
        Lateral noise at normal incidence, pixels.
    lateral_angle_px : float
        Growth of lateral noise with incidence angle, pixels.
    baseline_m : float
        Projector-camera baseline used for disparity quantisation, metres.
    disparity_step_px : float
        Disparity resolution, pixels (0 disables quantisation).
    """

    a_m: float = 0.0012
    b_per_m: float = 0.0019
    c_m: float = 0.0001
    z0_m: float = 0.4
    lateral_px: float = 0.8
    lateral_angle_px: float = 0.035
    baseline_m: float = KINECT_BASELINE_M
    disparity_step_px: float = KINECT_DISPARITY_STEP_PX

    def sigma_z(self, z_m, theta_rad=0.0):
        """Axial standard deviation in metres at depth ``z_m`` and incidence ``theta_rad``.

        ``theta_rad`` is clipped below pi/2 so that grazing views stay finite.
        """
        z = np.maximum(np.asarray(z_m, dtype=np.float64), 1e-3)
        th = np.clip(np.asarray(theta_rad, dtype=np.float64), 0.0, NOISE_MAX_INCIDENCE_RAD)
        s = self.a_m + self.b_per_m * (z - self.z0_m) ** 2 \
            + (self.c_m / np.sqrt(z)) * th ** 2 / (np.pi / 2 - th) ** 2
        return s if s.ndim else float(s)

    def sigma_lateral_px(self, theta_rad=0.0):
        """Lateral standard deviation in pixels at incidence ``theta_rad``."""
        th = np.clip(np.asarray(theta_rad, dtype=np.float64), 0.0, NOISE_MAX_INCIDENCE_RAD)
        s = self.lateral_px + self.lateral_angle_px * th / (np.pi / 2 - th)
        return s if s.ndim else float(s)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SensorNoise":
        fields = cls.__dataclass_fields__
        return cls(**{k: float(v) for k, v in d.items() if k in fields})


#: Nguyen, Izadi & Lovell (2012) Kinect v1 model.
KINECT_V1_NOISE = SensorNoise()


def quantisation_step_m(z_m, focal_px: float = 580.0, noise: SensorNoise = KINECT_V1_NOISE):
    """Depth step of 1/8-px disparity quantisation, ``z^2 step / (f b)``, metres.

    Examples
    --------
    >>> round(quantisation_step_m(1.0) * 1000, 2)
    2.87
    """
    z = np.asarray(z_m, dtype=np.float64)
    s = z ** 2 * noise.disparity_step_px / (focal_px * noise.baseline_m)
    return s if s.ndim else float(s)


def effective_sigma_m(z_m, focal_px: float = 525.0, noise: SensorNoise = KINECT_V1_NOISE,
                      theta_rad=0.0):
    """Axial noise plus quantisation, ``sqrt(sigma_z^2 + q^2 / 12)``, metres.

    Parameters
    ----------
    z_m : float or ndarray
        Depth, metres.
    focal_px : float
        Focal length used for the disparity quantisation step, pixels.
    noise : SensorNoise
    theta_rad : float or ndarray
        Incidence angle between surface normal and viewing ray, radians.

    Returns
    -------
    float or ndarray
        Metres, the shape of ``z_m`` (and ``theta_rad``) broadcast.

    See Also
    --------
    _effective_sigmas_scalar : the same model on Python floats (the per-plane noise
        of :mod:`perception.segment`), bit for bit.
    """
    if type(noise) is SensorNoise and np.ndim(theta_rad) == 0 and theta_rad == 0.0:
        # head-on (the common call): SensorNoise.sigma_z and quantisation_step_m without
        # the incidence term (which is exactly 0), the same operations in the same order
        zq = np.asarray(z_m, dtype=np.float64)
        z = np.maximum(zq, 1e-3)
        z -= noise.z0_m
        z **= 2
        z *= noise.b_per_m
        z += noise.a_m
        z **= 2
        q = zq ** 2 * noise.disparity_step_px / (focal_px * noise.baseline_m)
        q **= 2
        q /= 12.0
        z += q
        out = np.sqrt(z)
        return out if out.ndim else float(out)
    s = np.asarray(noise.sigma_z(z_m, theta_rad), dtype=np.float64)
    q = np.asarray(quantisation_step_m(z_m, focal_px, noise), dtype=np.float64)
    out = np.sqrt(s ** 2 + q ** 2 / 12.0)
    return out if out.ndim else float(out)


def _clipped_incidence(theta_rad: float) -> float:
    """``np.clip(theta_rad, 0, NOISE_MAX_INCIDENCE_RAD)`` of a Python float, radians.

    NaN stays NaN, as with ``np.clip``.
    """
    if theta_rad > 0.0:
        return min(theta_rad, NOISE_MAX_INCIDENCE_RAD)
    return theta_rad if theta_rad != theta_rad else 0.0


def _effective_sigmas_scalar(zs, focal_px: float, noise: SensorNoise,
                             theta_rad: float) -> list:
    """:func:`effective_sigma_m` at a few depths and one incidence, on Python floats.

    The scalar form of :meth:`SensorNoise.sigma_z`, :func:`quantisation_step_m` and
    :func:`effective_sigma_m` for a :class:`SensorNoise` itself (not a subclass, which
    may redefine its methods): the same value, bit for bit, as
    ``effective_sigma_m(np.asarray(zs), focal_px, noise, theta_rad)`` -- the same IEEE
    operations in the same order on Python floats (an array's ``x ** 2`` is numpy's
    product ``x * x``; the squares of the clipped incidence, a numpy scalar in
    ``sigma_z``, are numpy scalar powers here too; square roots are correctly rounded
    either way; head-on, the incidence term is an exact ``+ 0.0``), without the small
    arrays' and the wrappers' overhead.

    Parameters
    ----------
    zs : sequence of float
        Depths, metres.
    focal_px : float
        Focal length of the disparity quantisation step, pixels.
    noise : SensorNoise
    theta_rad : float
        Incidence angle between surface normal and viewing ray, radians.

    Returns
    -------
    list of float
        The effective axial noise at each depth, metres.
    """
    th = _clipped_incidence(theta_rad)
    th2, w2 = np.float64(th) ** 2, np.float64(np.pi / 2 - th) ** 2
    out = []
    for zi in zs:
        z = max(zi, 1e-3)                        # sigma_z's np.maximum (NaN stays NaN)
        d = z - noise.z0_m
        sz = noise.a_m + noise.b_per_m * (d * d) + (noise.c_m / np.sqrt(z)) * th2 / w2
        q = zi * zi * noise.disparity_step_px / (focal_px * noise.baseline_m)
        out.append(float(np.sqrt(sz * sz + q * q / 12.0)))
    return out


def _sigma_z_scalar(noise: SensorNoise, z_m: float, theta_rad: float) -> float:
    """:meth:`SensorNoise.sigma_z` of Python floats, bit for bit, metres: the same
    operations on numpy float64 scalars (those of its 0-d arrays), without the arrays."""
    z = np.float64(max(z_m, 1e-3))              # np.maximum (NaN stays NaN)
    th = np.float64(_clipped_incidence(theta_rad))
    return float(noise.a_m + noise.b_per_m * (z - noise.z0_m) ** 2
                 + (noise.c_m / np.sqrt(z)) * th ** 2 / (np.pi / 2 - th) ** 2)


def _sigma_lateral_px_scalar(noise: SensorNoise, theta_rad: float) -> float:
    """:meth:`SensorNoise.sigma_lateral_px` of a Python float, bit for bit, pixels.

    Parameters
    ----------
    noise : SensorNoise
    theta_rad : float
        Incidence angle, radians.
    """
    th = _clipped_incidence(theta_rad)
    return noise.lateral_px + noise.lateral_angle_px * th / (np.pi / 2 - th)
