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

__all__ = ["SensorNoise", "KINECT_V1_NOISE", "quantisation_step_m"]

#: Projector-camera baseline of the Kinect v1, metres.
KINECT_BASELINE_M = 0.075
#: Disparity resolution of the Kinect v1, pixels.
KINECT_DISPARITY_STEP_PX = 1.0 / 8.0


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
        th = np.clip(np.asarray(theta_rad, dtype=np.float64), 0.0, np.deg2rad(85.0))
        s = self.a_m + self.b_per_m * (z - self.z0_m) ** 2 \
            + (self.c_m / np.sqrt(z)) * th ** 2 / (np.pi / 2 - th) ** 2
        return s if s.ndim else float(s)

    def sigma_lateral_px(self, theta_rad=0.0):
        """Lateral standard deviation in pixels at incidence ``theta_rad``."""
        th = np.clip(np.asarray(theta_rad, dtype=np.float64), 0.0, np.deg2rad(85.0))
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
