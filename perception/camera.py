"""Pinhole camera intrinsics, back-projection and projection.

Frames: the *camera* frame has x to the right, y down and z forward (the
optical frame of OpenNI/PCL); depth is the z coordinate in metres.

Examples
--------
>>> import numpy as np
>>> from perception.camera import KINECT_V1, cloud_from_depth, project
>>> depth = np.full((480, 640), 1.0, dtype=np.float32)
>>> cloud = cloud_from_depth(depth, KINECT_V1)
>>> cloud.shape
(480, 640, 3)
>>> u, v = project(cloud[240, 320][None], KINECT_V1)
>>> round(float(u[0]), 6), round(float(v[0]), 6)
(320.0, 240.0)
"""
from __future__ import annotations

from dataclasses import dataclass, asdict, replace

import numpy as np

from .errors import IntrinsicsError

__all__ = ["Intrinsics", "KINECT_V1", "cloud_from_depth", "project", "parse_intrinsics",
           "viewing_rays"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth camera.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float
        Principal point in pixels (0-based, pixel centres at integers).
    width, height : int
        Image size in pixels.
    """

    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5
    width: int = 640
    height: int = 480

    def __post_init__(self):
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in vals):
            raise IntrinsicsError(f"intrinsics must be finite numbers, got fx,fy,cx,cy = {vals}")
        if self.fx <= 0 or self.fy <= 0:
            raise IntrinsicsError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.width <= 0 or self.height <= 0:
            raise IntrinsicsError(f"image size must be positive, got {self.width}x{self.height}")

    def with_size(self, width: int, height: int) -> "Intrinsics":
        """Return a copy for an image of ``width`` x ``height`` pixels."""
        return replace(self, width=int(width), height=int(height))

    def check_image(self, shape: tuple[int, ...], name: str = "image") -> None:
        """Raise :class:`IntrinsicsError` if the principal point lies outside ``shape``.

        Parameters
        ----------
        shape : tuple
            ``(height, width)`` of the depth image.
        name : str
            Names the image in the message (usually its path).
        """
        h, w = int(shape[0]), int(shape[1])
        if not (0 <= self.cx < w and 0 <= self.cy < h):
            raise IntrinsicsError(
                f"{name}: intrinsics do not fit the {w}x{h} image "
                f"(principal point cx={self.cx}, cy={self.cy} lies outside it)")
        if (self.width, self.height) != (w, h):
            raise IntrinsicsError(
                f"{name}: intrinsics are for a {self.width}x{self.height} image "
                f"but the image is {w}x{h}")

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """Plain dict with the keys of the sidecar JSON."""
        return asdict(self)


#: Kinect v1 / PrimeSense defaults (fx = fy = 525, cx = 319.5, cy = 239.5, 640x480).
KINECT_V1 = Intrinsics()


def parse_intrinsics(text: str, width: int = 640, height: int = 480) -> Intrinsics:
    """Parse ``"fx,fy,cx,cy"`` as given on the command line.

    Raises
    ------
    IntrinsicsError
        If the text is not four comma-separated numbers.

    Examples
    --------
    >>> parse_intrinsics("535.4,539.2,320.1,247.6").fy
    539.2
    """
    parts = [p for p in str(text).replace(" ", "").split(",") if p]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) != 4:
        raise IntrinsicsError(f"--intrinsics wants four numbers fx,fy,cx,cy, got {text!r}")
    return Intrinsics(*vals, width=width, height=height)


def viewing_rays(intrinsics: Intrinsics) -> np.ndarray:
    """Rays ``((u - cx)/fx, (v - cy)/fy, 1)`` of every pixel, shape (H, W, 3), float32."""
    h, w = intrinsics.height, intrinsics.width
    u = (np.arange(w, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(h, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    rays = np.empty((h, w, 3), dtype=np.float32)
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    return rays


def cloud_from_depth(depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Back-project a depth image to an organized cloud in the camera frame.

    Parameters
    ----------
    depth_m : ndarray, shape (H, W)
        Depth (z) in metres; 0, negative or NaN means missing.
    intrinsics : Intrinsics
        Must match the image size.

    Returns
    -------
    cloud : ndarray, shape (H, W, 3), float32
        Points in metres, camera frame; NaN where the depth is missing.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim != 2:
        raise IntrinsicsError(f"depth image must be 2-D, got shape {depth.shape}")
    intrinsics.check_image(depth.shape, "depth image")
    z = np.where(depth > 0, depth, np.float32(np.nan))
    return viewing_rays(intrinsics) * z[..., None]


def project(points_m: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points to pixel coordinates.

    Parameters
    ----------
    points_m : ndarray, shape (N, 3)
        Points in metres, camera frame, z > 0.

    Returns
    -------
    u, v : ndarray, shape (N,)
        Pixel coordinates (column, row), float64.
    """
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * p[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * p[:, 1] / z + intrinsics.cy
    return u, v
