"""One entry point from a :class:`perception.io.Scan` to a :class:`Segmentation`.

Organized scans (depth images, organized PCDs) go through the image pipeline
:func:`perception.segment.segment_depth`; unorganized clouds through the
Efficient-RANSAC pipeline :func:`perception.ransac.segment_cloud`.

Examples
--------
>>> from perception.synth import SynthObject, render_scene
>>> scan = render_scene([SynthObject("cube", (0.2,))], noise="none").scan()
>>> seg = segment_scan(scan)
>>> len(seg.objects), seg.support is not None
(1, True)
"""
from __future__ import annotations

import numpy as np

from .errors import ParameterError, WreathError
from .features import Segmentation
from .sensor import KINECT_V1_NOISE, SensorNoise

__all__ = ["segment_scan"]


def segment_scan(scan, noise: SensorNoise = KINECT_V1_NOISE, params=None) -> Segmentation:
    """Segment a scan into support, objects, faces and curved segments.

    Parameters
    ----------
    scan : perception.io.Scan
        Organized ((H, W, 3) points) or unorganized ((N, 3) points).
    noise : SensorNoise
        Sensor model behind every threshold (a calibrated model from
        ``wreath calibrate`` when available).
    params : dict, SegmentParams or None
        Passed to the segmenter (:class:`perception.segment.SegmentParams` for
        organized scans).

    Returns
    -------
    Segmentation

    Raises
    ------
    ParameterError
        If ``scan`` has no ``points_m`` array.
    WreathError
        If the scan is an unorganized cloud and the point-cloud segmenter is not
        available.
    """
    points = getattr(scan, "points_m", None)
    if not isinstance(points, np.ndarray):
        raise ParameterError(f"segment_scan needs a perception.io.Scan, got {type(scan).__name__}")
    if points.ndim == 3:
        from .segment import segment_depth
        return segment_depth(points, getattr(scan, "intrinsics", None), noise, params)
    try:
        from .ransac import segment_cloud
    except ImportError as err:  # pragma: no cover - the point-cloud engineer's module
        raise WreathError(f"{getattr(scan, 'name', 'scan')}: unorganized point clouds need "
                          f"perception.ransac.segment_cloud, which is not available ({err})")
    return segment_cloud(points, getattr(scan, "normals", None), noise, params)
