"""Reading and writing scans: depth images, point clouds, sidecars, labels, JSON.

This is the only module of :mod:`perception` that touches files.  Everything
a user can get wrong (a missing, empty, truncated or corrupt file, an 8-bit
PNG where 16-bit depth is expected, an inconsistent header, intrinsics that
do not fit the image) raises a :class:`~perception.errors.WreathError`
subclass whose one-line message names the file and what is wrong; no other
exception type leaves :func:`load_scan`.

Formats read by :func:`load_scan` (dispatch on the extension, case-insensitive):

========================  ==============================================================
``.png``                  16-bit grayscale depth, 0 = missing, ``depth_scale`` units/metre
``.tif`` / ``.tiff``      16-bit grayscale depth (any compression OpenCV reads, e.g.
                          PackBits); a single-channel float TIFF is taken as metres
``.npy``                  (H, W) float depth in metres (integers: units of ``depth_scale``),
                          (H, W, 3) organized cloud, (N, 3) cloud, (N, 6) cloud + normals
``.ply``                  ascii, binary_little_endian, binary_big_endian; any numeric
                          type for x y z; optional nx ny nz, red green blue (alpha),
                          label; other properties and elements are skipped
``.pcd``                  v0.7 ascii, binary, binary_compressed (LZF, column-wise);
                          organized clouds keep NaN; ``rgb`` (float or uint32) and
                          ``rgba`` (uint32, 0xAARRGGBB) colours; COUNT > 1 fields
``.xyz``                  text, ``x y z`` or ``x y z nx ny nz`` per line (spaces or commas)
========================  ==============================================================

Depth images are back-projected with :func:`perception.camera.cloud_from_depth`
to an organized (H, W, 3) cloud with NaN for missing pixels.  Their
intrinsics come from the ``intrinsics`` argument (an :class:`Intrinsics` or
``"fx,fy,cx,cy"``), else the sidecar JSON of the same stem (``scan.png`` ->
``scan.json``), else a PCL grabber XML beside a TIFF (``frame_<ts>_depth.tiff``
-> ``frame_<ts>.xml``), else the Kinect v1 defaults (640x480 images only); the
image size is always taken from the image, and intrinsics whose principal
point lies outside the image or more than a quarter of its size from the
centre (intrinsics for another resolution) are rejected.  ``depth_scale`` (units per metre) comes from the
argument, else the sidecar (``depth_scale``; the XML's
``z_multiplication_factor`` is metres per unit), else 1000 (millimetres).

Point clouds are returned in the camera frame (x right, y down, z forward).
A cloud whose median z is negative was written looking down -z (OpenGL
style, e.g. Open3D's captures); it is turned by 180 deg about x,
``(x, y, z) -> (x, -y, -z)``, and :attr:`Scan.frame` says so.  Unorganized
clouds lose their non-finite points; organized clouds (PCD HEIGHT > 1,
(H, W, 3) arrays) keep them as NaN and get intrinsics fitted by least
squares from ``u = fx x/z + cx``, ``v = fy y/z + cy``.  Normals read from a
file are made unit length and turned towards the camera (``n . p < 0``).

The label image (:func:`save_labels_png`) packs two ids into one 16-bit
pixel: ``value = (object_id + 1) << 8 | (face_id + 1)``, so the high byte is
the object id + 1 and the low byte the face id + 1, 0 meaning none; ids run
from -1 (none) to 254.

Examples
--------
>>> import numpy as np, tempfile, os
>>> from perception.io import save_depth_png, load_scan
>>> from perception.camera import KINECT_V1
>>> d = tempfile.mkdtemp()
>>> depth = np.full((480, 640), 1.25, dtype=np.float32)
>>> save_depth_png(os.path.join(d, "flat.png"), depth, KINECT_V1)
>>> scan = load_scan(os.path.join(d, "flat.png"))
>>> scan.points_m.shape, float(scan.depth_m[0, 0]), scan.depth_scale
((480, 640, 3), 1.25, 1000.0)
"""
from __future__ import annotations

import contextlib
import hashlib
import io as _stdio
import json
import math
import os
import re
import struct
import sys
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .camera import KINECT_V1, Intrinsics, cloud_from_depth, parse_intrinsics
from .errors import IntrinsicsError, ParameterError, ScanFormatError, WreathError
from . import lzf as _lzf

__all__ = ["Scan", "atomic_write", "load_scan", "scan_from_array", "fit_intrinsics", "save_depth_png",
           "save_labels_png", "load_labels_png", "save_ply", "save_pcd", "write_json",
           "read_json", "sidecar_path", "SCAN_EXTENSIONS", "FRAME_CAMERA", "FRAME_FLIPPED"]

#: Extensions :func:`load_scan` understands.
SCAN_EXTENSIONS = (".png", ".tif", ".tiff", ".npy", ".ply", ".pcd", ".xyz")
#: :attr:`Scan.frame` of data that was already in the camera frame.
FRAME_CAMERA = "camera"
#: :attr:`Scan.frame` of a cloud that looked down -z and was turned 180 deg about x.
FRAME_FLIPPED = "camera (turned 180 deg about x from a -z-forward frame)"

_MAX_FIT_RMS_PX = 1.0  # an organized cloud whose pixel grid fits worse is not a pinhole image
_MAX_CENTRE_OFFSET = 0.25  # principal point within a quarter image size of the centre


# ============================================================================ the Scan
@dataclass(frozen=True, eq=False)
class Scan:
    """One scan in the camera frame, as read from a file or an array.

    Attributes
    ----------
    path : str or None
        The file it came from (``None`` for arrays).
    points_m : ndarray, float32
        (H, W, 3) organized cloud with NaN for missing pixels, or (N, 3) finite points;
        metres, camera frame (x right, y down, z forward).
    intrinsics : Intrinsics or None
        Given, sidecar or default intrinsics for depth images; fitted from the
        points for organized clouds (None when they do not fit a pinhole grid);
        None for unorganized clouds.
    normals : ndarray or None
        Unit normals (same shape as ``points_m``), towards the camera, when the file has them.
    colors : ndarray or None
        uint8 RGB, shape ``points_m.shape[:-1] + (3,)``, when the file has them.
    depth_scale : float or None
        Depth units per metre of a 16-bit depth image (None for clouds and float depth).
    content_hash : str
        sha256 (hex) of the file bytes, or of the array bytes for arrays.
    frame : str
        :data:`FRAME_CAMERA`, or :data:`FRAME_FLIPPED` when the cloud was turned.
    labels : ndarray or None
        Integer label per point (PLY ``label`` property), when present.
    notes : tuple of str
        Remarks made while reading (fitted intrinsics and their residual, ...).

    Arrays are read-only: a scan is never modified after it is made.
    """

    path: str | None
    points_m: np.ndarray
    intrinsics: Intrinsics | None
    normals: np.ndarray | None
    colors: np.ndarray | None
    depth_scale: float | None
    content_hash: str
    frame: str = FRAME_CAMERA
    labels: np.ndarray | None = None
    notes: tuple = ()

    def __post_init__(self):
        for name in ("points_m", "normals", "colors", "labels"):
            arr = getattr(self, name)
            if isinstance(arr, np.ndarray):
                arr.flags.writeable = False

    @property
    def organized(self) -> bool:
        """True for an (H, W, 3) grid (depth images, organized clouds)."""
        return self.points_m.ndim == 3

    @property
    def depth_m(self) -> np.ndarray | None:
        """(H, W) float32 depth z in metres with NaN for missing, or None if unorganized."""
        if not self.organized:
            return None
        return self.points_m[..., 2]

    @property
    def n_valid(self) -> int:
        """Number of finite points."""
        return int(np.count_nonzero(np.isfinite(self.points_m).all(axis=-1)))

    @property
    def name(self) -> str:
        """The path, or ``"array"``, for messages."""
        return self.path if self.path is not None else "array"


# ============================================================================ helpers
def _fail(name, what: str, cls=ScanFormatError):
    raise cls(f"{name}: {what}")


@contextlib.contextmanager
def _quiet_stderr():
    """Silence file descriptor 2 (libpng/libtiff print there directly) for a decode call."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no real fd 2: nothing to silence
        yield
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 2)
        finally:
            os.close(devnull)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _cv2():
    import cv2
    try:
        import cv2.utils.logging as cvlog
        cvlog.setLogLevel(cvlog.LOG_LEVEL_SILENT)
    except Exception:  # pragma: no cover - older OpenCV without the logging module
        pass
    return cv2


def _read_bytes(path) -> tuple[str, bytes]:
    name = str(path)
    p = Path(path)
    if not p.exists():
        _fail(name, "no such file")
    if p.is_dir():
        _fail(name, "is a directory, not a scan file")
    try:
        data = p.read_bytes()
    except OSError as err:
        _fail(name, f"cannot be read ({err.strerror or err})")
    if not data:
        _fail(name, "is empty (0 bytes)")
    return name, data


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sidecar_path(path) -> Path:
    """The sidecar JSON of a scan: same folder and stem, ``.json`` (``scan.png`` -> ``scan.json``)."""
    return Path(path).with_suffix(".json")


def _positive_scale(value, what: str) -> float:
    try:
        s = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{what} must be a positive number of depth units per metre, "
                             f"got {value!r}") from None
    if not math.isfinite(s) or s <= 0:
        raise ParameterError(f"{what} must be a positive number of depth units per metre, "
                             f"got {value!r}")
    return s


# ============================================================================ JSON
def _reject_constant(token):
    raise ValueError(f"non-standard JSON constant {token}")


def _no_duplicates(pairs):
    doc = {}
    for k, v in pairs:
        if k in doc:
            raise ValueError(f"duplicate key {k!r}")
        doc[k] = v
    return doc


def read_json(path) -> Any:
    """Read a JSON document strictly.

    NaN/Infinity constants and duplicate keys are rejected.

    Raises
    ------
    ScanFormatError
        If the file is missing, empty, not UTF-8 or not valid JSON.
    """
    name, data = _read_bytes(path)
    try:
        text = data.decode("utf-8")
        return json.loads(text, parse_constant=_reject_constant,
                          object_pairs_hook=_no_duplicates)
    except UnicodeDecodeError:
        _fail(name, "is not UTF-8 text, so it is not JSON")
    except (ValueError, RecursionError) as err:
        _fail(name, f"is not valid JSON ({err})")


def atomic_write(path, data: bytes, error: type = ScanFormatError, what: str = "") -> None:
    """Replace ``path`` by ``data`` atomically and durably.

    Writes a temporary file in the same folder, fsyncs it, gives it the mode of
    the file it replaces (else 0644 less the umask), renames it over ``path``
    and fsyncs the folder, so a reader sees the old or the new file, never a
    part of one.

    Parameters
    ----------
    path : path-like
    data : bytes
    error : WreathError subclass
        Raised, with a one-line message, when the file cannot be written.
    what : str
        Names the file in that message (default: the path).
    """
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    label = what or str(p)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=folder)
    except OSError as err:
        raise error(f"{label}: cannot write in {folder} ({err.strerror or err})") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        if p.exists():
            mode = p.stat().st_mode & 0o777
        else:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        with contextlib.suppress(OSError):
            os.chmod(tmp, mode)
        os.replace(tmp, p)
    except OSError as err:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise error(f"{label}: cannot write ({err.strerror or err})") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):   # make the rename itself durable
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def write_json(path, doc) -> None:
    """Write ``doc`` as JSON atomically (temporary file + ``os.replace``).

    Raises
    ------
    ParameterError
        If ``doc`` holds NaN, infinities or objects JSON cannot represent.
    ScanFormatError
        If the file cannot be written.
    """
    try:
        text = json.dumps(doc, indent=2, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ParameterError(f"{path}: document cannot be written as strict JSON ({err})") from None
    atomic_write(path, (text + "\n").encode("utf-8"))


# ============================================================================ intrinsics
def _resolve_intrinsics(name: str, given, side: dict | None, shape) -> Intrinsics:
    """Intrinsics for an image of ``shape`` (H, W): argument > sidecar > Kinect v1."""
    h, w = int(shape[0]), int(shape[1])
    if given is not None:
        if isinstance(given, Intrinsics):
            intr = given.with_size(w, h)
        elif isinstance(given, str):
            try:
                intr = parse_intrinsics(given, width=w, height=h)
            except IntrinsicsError as err:
                raise IntrinsicsError(f"{name}: {err}") from None
        else:
            raise IntrinsicsError(f"{name}: intrinsics must be an Intrinsics or 'fx,fy,cx,cy', "
                                  f"got {type(given).__name__}")
    elif side is not None and "fx" in side:
        try:
            intr = Intrinsics(side["fx"], side["fy"], side["cx"], side["cy"], width=w, height=h)
        except IntrinsicsError as err:
            raise IntrinsicsError(f"{side['_label']}: {err}") from None
        sw, sh = side.get("width"), side.get("height")
        if (sw is not None and int(sw) != w) or (sh is not None and int(sh) != h):
            raise IntrinsicsError(f"{side['_label']}: intrinsics are for a {sw}x{sh} image "
                                  f"but {name} is {w}x{h}")
    else:
        if (w, h) != (KINECT_V1.width, KINECT_V1.height):
            raise IntrinsicsError(
                f"{name}: no intrinsics given for a {w}x{h} image and the Kinect v1 defaults "
                f"are for 640x480; pass --intrinsics fx,fy,cx,cy or a sidecar {sidecar_path(name).name}")
        intr = KINECT_V1
    _check_fit(intr, h, w, name)
    return intr


def _check_fit(intr: Intrinsics, h: int, w: int, name: str) -> None:
    """Principal point inside the image and within a quarter of its size from the centre."""
    intr.check_image((h, w), name)
    dx, dy = abs(intr.cx - (w - 1) / 2), abs(intr.cy - (h - 1) / 2)
    if dx > _MAX_CENTRE_OFFSET * w or dy > _MAX_CENTRE_OFFSET * h:
        raise IntrinsicsError(
            f"{name}: intrinsics do not fit the {w}x{h} image: principal point "
            f"cx={intr.cx:g}, cy={intr.cy:g} lies {dx:.0f}, {dy:.0f} px from the image centre "
            f"(more than a quarter of the image size; intrinsics for another resolution?)")


_SIDE_KEYS = ("fx", "fy", "cx", "cy")


def _read_sidecar(scan_path: str) -> dict | None:
    """The sidecar JSON of a depth image (validated), or None when there is none."""
    sp = sidecar_path(scan_path)
    if not sp.is_file():
        return None
    label = f"{sp} (sidecar of {Path(scan_path).name})"
    try:
        doc = read_json(sp)
    except ScanFormatError as err:
        raise ScanFormatError(f"{label}: {str(err)[len(str(sp)) + 2:]}") from None
    if not isinstance(doc, dict):
        raise ScanFormatError(f"{label}: sidecar must be a JSON object with fx, fy, cx, cy, "
                              f"depth_scale, got {type(doc).__name__}")
    out: dict = {"_source": str(sp), "_label": label}
    present = [k for k in _SIDE_KEYS if k in doc]
    if present and len(present) != 4:
        missing = [k for k in _SIDE_KEYS if k not in doc]
        raise IntrinsicsError(f"{label}: sidecar gives {', '.join(present)} but not {', '.join(missing)}")
    for k in list(_SIDE_KEYS) + ["depth_scale", "width", "height"]:
        if k not in doc or doc[k] is None and k in ("width", "height"):
            continue
        v = doc[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ScanFormatError(f"{label}: sidecar key {k!r} must be a number, got {v!r}")
        if k in ("width", "height") and (v != int(v) or v <= 0):
            raise ScanFormatError(f"{label}: sidecar key {k!r} must be a positive integer, got {v!r}")
        out[k] = float(v) if k not in ("width", "height") else int(v)
    if "depth_scale" in out:
        out["depth_scale"] = _positive_scale(out["depth_scale"], f"{label}: sidecar depth_scale")
    return out


_XML_TAGS = {"fx": "focal_length_x", "fy": "focal_length_y", "cx": "principal_point_x",
             "cy": "principal_point_y"}


def _grabber_xml_path(scan_path: str) -> Path | None:
    p = Path(scan_path)
    stem = p.stem
    for cand in (stem[:-len("_depth")] if stem.endswith("_depth") else None, stem):
        if cand:
            xp = p.with_name(cand + ".xml")
            if xp.is_file():
                return xp
    return None


def _read_grabber_xml(scan_path: str) -> dict | None:
    """Depth intrinsics from a PCL grabber XML beside a TIFF (``frame_<ts>.xml``), or None."""
    xp = _grabber_xml_path(scan_path)
    if xp is None:
        return None
    label = f"{xp} (grabber XML of {Path(scan_path).name})"
    try:
        text = xp.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as err:
        raise ScanFormatError(f"{label}: cannot read the grabber XML ({err})") from None
    m = re.search(r"<depth>(.*?)</depth>", text, re.S)
    if m is None:
        raise ScanFormatError(f"{label}: grabber XML has no <depth> section")
    body = m.group(1)
    out: dict = {"_source": str(xp), "_label": label}
    for key, tag in _XML_TAGS.items():
        t = re.search(rf"<{tag}>\s*([^<]*?)\s*</{tag}>", body)
        if t is None:
            raise ScanFormatError(f"{label}: grabber XML <depth> lacks <{tag}>")
        try:
            out[key] = float(t.group(1))
        except ValueError:
            raise ScanFormatError(f"{label}: <{tag}> is not a number: {t.group(1)!r}") from None
    z = re.search(r"<z_multiplication_factor>\s*([^<]*?)\s*</z_multiplication_factor>", body)
    if z is not None:
        try:
            factor = float(z.group(1))
        except ValueError:
            raise ScanFormatError(f"{label}: <z_multiplication_factor> is not a number") from None
        if not math.isfinite(factor) or factor <= 0:
            raise ScanFormatError(f"{label}: <z_multiplication_factor> must be positive, got {factor}")
        out["depth_scale"] = 1.0 / factor
    return out


def fit_intrinsics(points_hw3: np.ndarray, min_points: int = 10) -> tuple[Intrinsics | None, float]:
    """Fit pinhole intrinsics to an organized cloud by least squares.

    Solves ``u = fx x/z + cx`` and ``v = fy y/z + cy`` over the finite points
    with z > 0, where (u, v) is the column and row of each point.

    Parameters
    ----------
    points_hw3 : ndarray, shape (H, W, 3)
        Organized cloud, metres, camera frame, NaN for missing.
    min_points : int
        Fewest finite points to attempt a fit.

    Returns
    -------
    intrinsics : Intrinsics or None
        The fit, or None when it is impossible (too few points, degenerate
        rays, non-positive focal lengths, principal point outside the image).
    rms_px : float
        Root-mean-square pixel residual of the fit (NaN when there is none).
    """
    pts = np.asarray(points_hw3, dtype=np.float64)
    h, w = pts.shape[:2]
    ok = np.isfinite(pts).all(axis=-1) & (pts[..., 2] > 0)
    rows, cols = np.nonzero(ok)
    if rows.size < min_points:
        return None, float("nan")
    p = pts[rows, cols]
    a = p[:, 0] / p[:, 2]
    b = p[:, 1] / p[:, 2]

    def line(x, y):
        xm, ym = x.mean(), y.mean()
        var = ((x - xm) ** 2).mean()
        if not var > 1e-18:
            return None, None, None
        slope = ((x - xm) * (y - ym)).mean() / var
        icpt = ym - slope * xm
        return slope, icpt, y - (slope * x + icpt)

    fx, cx, ru = line(a, cols.astype(np.float64))
    fy, cy, rv = line(b, rows.astype(np.float64))
    if fx is None or fy is None or not (fx > 0 and fy > 0):
        return None, float("nan")
    rms = float(np.sqrt((np.mean(ru ** 2) + np.mean(rv ** 2)) / 2))
    if not (0 <= cx < w and 0 <= cy < h) or not all(map(math.isfinite, (fx, fy, cx, cy))):
        return None, rms
    return Intrinsics(float(fx), float(fy), float(cx), float(cy), width=w, height=h), rms


# ============================================================================ cloud assembly
def _unit_normals(n: np.ndarray, p: np.ndarray) -> np.ndarray | None:
    """Unit normals turned towards the camera (``n . p < 0``); NaN where unusable."""
    n = np.asarray(n, dtype=np.float64)
    fin = np.isfinite(n).all(axis=-1, keepdims=True)
    n = np.where(fin, n, 0.0)
    scale = np.abs(n).max(axis=-1, keepdims=True)
    good = fin & (scale > 1e-30)
    m = n / np.where(good, scale, 1.0)           # scaled first: the norm cannot overflow
    norm = np.linalg.norm(m, axis=-1, keepdims=True)
    out = np.where(good, m / np.where(good, norm, 1.0), np.nan).astype(np.float32)
    if not np.isfinite(out).any():
        return None
    with np.errstate(invalid="ignore"):
        flip = np.einsum("...i,...i->...", out, p) > 0  # away from the camera: turn round
    out[flip] *= -1
    return out


def _assemble_cloud(name: str, pts, normals=None, colors=None, labels=None, *,
                    organized_hw: tuple[int, int] | None = None, intrinsics=None,
                    content_hash: str, path: str | None, notes=()) -> Scan:
    """Make a Scan from flat per-point arrays (N, ...) or an organized grid."""
    notes = list(notes)
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        _fail(name, f"points must be (N, 3), got shape {pts.shape}")
    if pts.shape[0] == 0:
        _fail(name, "holds no points")
    with np.errstate(over="ignore", invalid="ignore"):
        p32 = pts.astype(np.float32)      # beyond float32 range -> inf -> missing
    finite = np.isfinite(p32).all(axis=1)
    nfin = int(finite.sum())
    if nfin == 0:
        _fail(name, f"all {pts.shape[0]} points are NaN or infinite (no valid point)")
    p32[~finite] = np.nan
    frame = FRAME_CAMERA
    if np.median(p32[finite, 2]) < 0:
        p32 *= np.array([1.0, -1.0, -1.0], dtype=np.float32)
        if normals is not None:
            normals = np.asarray(normals, dtype=np.float64) * np.array([1.0, -1.0, -1.0])
        frame = FRAME_FLIPPED
    if normals is not None:
        normals = _unit_normals(normals, p32)
    if colors is not None:
        colors = np.ascontiguousarray(colors, dtype=np.uint8)
    if labels is not None:
        labels = np.ascontiguousarray(labels).astype(np.int64)
    if organized_hw is not None:
        h, w = organized_hw
        p32 = p32.reshape(h, w, 3)
        normals = None if normals is None else normals.reshape(h, w, 3)
        colors = None if colors is None else colors.reshape(h, w, 3)
        labels = None if labels is None else labels.reshape(h, w)
        if intrinsics is not None:
            intr = _resolve_intrinsics(name, intrinsics, None, (h, w))
            notes.append("intrinsics given")
        else:
            intr, rms = fit_intrinsics(p32)
            if intr is not None and rms <= _MAX_FIT_RMS_PX:
                notes.append(f"intrinsics fitted to the pixel grid: fx={intr.fx:.2f} "
                             f"fy={intr.fy:.2f} cx={intr.cx:.2f} cy={intr.cy:.2f}, "
                             f"rms {rms:.3g} px")
            else:
                notes.append("the organized cloud does not fit a pinhole grid "
                             f"(rms {rms:.3g} px): no intrinsics")
                intr = None
    else:
        keep = finite
        p32 = p32[keep]
        normals = None if normals is None else normals[keep]
        colors = None if colors is None else colors[keep]
        labels = None if labels is None else labels[keep]
        intr = None
    return Scan(path=path, points_m=np.ascontiguousarray(p32), intrinsics=intr,
                normals=None if normals is None else np.ascontiguousarray(normals),
                colors=colors, depth_scale=None, content_hash=content_hash, frame=frame,
                labels=labels, notes=tuple(notes))


#: Largest depth a depth image may hold, metres (Kinect-class sensors stop near 10 m; a
#: wrong ``depth_scale`` gives absurd depths that only waste the segmentation's time).
MAX_DEPTH_M = 1000.0


def _depth_scan(name: str, depth_m: np.ndarray, intrinsics, side, *, depth_scale,
                content_hash: str, path: str | None, notes=()) -> Scan:
    depth = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        _fail(name, f"all {depth.size} pixels are missing (0 or NaN): no depth at all")
    far = float(depth[valid].max())
    if far > MAX_DEPTH_M:
        how = (f"is the depth scale right? (read with depth_scale {depth_scale:g} units per "
               f"metre; set --depth-scale)" if depth_scale is not None
               else "float depth must be in metres")
        _fail(name, f"depths reach {far:.3g} m, beyond any depth sensor (> {MAX_DEPTH_M:g} m): "
                    f"{how}")
    intr = _resolve_intrinsics(name, intrinsics, side, depth.shape)
    depth = np.where(valid, depth, np.float32(np.nan))
    cloud = cloud_from_depth(depth, intr)
    return Scan(path=path, points_m=cloud, intrinsics=intr, normals=None, colors=None,
                depth_scale=depth_scale, content_hash=content_hash, frame=FRAME_CAMERA,
                notes=tuple(notes))


# ============================================================================ images
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_COLOUR = {0: "grayscale", 2: "RGB colour", 3: "palette colour", 4: "grayscale+alpha",
               6: "RGBA colour"}


def _check_png(name: str, data: bytes) -> tuple[int, int, int, int]:
    """Walk the PNG chunks (CRC-checked); return (width, height, bit_depth, colour_type)."""
    if not data.startswith(_PNG_SIG):
        _fail(name, "is not a PNG file (bad signature)")
    pos, n = 8, len(data)
    ihdr = None
    seen_idat = seen_iend = False
    while pos < n:
        if pos + 8 > n:
            _fail(name, f"is truncated (chunk header cut at byte {pos} of {n})")
        length, ctype = struct.unpack(">I4s", data[pos:pos + 8])
        end = pos + 12 + length
        if end > n:
            _fail(name, f"is truncated ({ctype.decode('latin-1')!r} chunk needs {end} bytes, "
                        f"file has {n})")
        body = data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:end])
        if zlib.crc32(ctype + body) & 0xFFFFFFFF != crc:
            _fail(name, f"is corrupt (CRC mismatch in the {ctype.decode('latin-1')!r} chunk "
                        f"at byte {pos})")
        if ihdr is None:
            if ctype != b"IHDR" or length != 13:
                _fail(name, "is corrupt (first chunk is not a 13-byte IHDR)")
            ihdr = struct.unpack(">IIBBBBB", body)
        elif ctype == b"IDAT":
            seen_idat = True
        elif ctype == b"IEND":
            seen_iend = True
            break
        pos = end
    if ihdr is None:
        _fail(name, "is truncated (no IHDR chunk)")
    if not seen_idat:
        _fail(name, "is truncated or corrupt (no image data chunk)")
    if not seen_iend:
        _fail(name, "is truncated (no IEND chunk)")
    w, h, bit_depth, colour, _, _, _ = ihdr
    if w == 0 or h == 0:
        _fail(name, f"has an empty image size {w}x{h}")
    return w, h, bit_depth, colour


def _decode_image(name: str, data: bytes, what: str) -> np.ndarray:
    cv2 = _cv2()
    buf = np.frombuffer(data, dtype=np.uint8)
    with _quiet_stderr():
        try:
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)  # keeps 16 bits and channels
        except cv2.error as err:
            img = None
            _ = err
    if img is None:
        _fail(name, f"is truncated or corrupt ({what} could not be decoded)")
    return img


def _read_png16(name: str, data: bytes) -> np.ndarray:
    """Decode a 16-bit single-channel PNG (validated) to a (H, W) uint16 array."""
    w, h, bit_depth, colour = _check_png(name, data)
    if colour != 0:
        article = "an" if bit_depth == 8 else "a"
        _fail(name, f"is {article} {bit_depth}-bit {_PNG_COLOUR.get(colour, 'colour')} PNG; "
                    f"a depth image must be 16-bit grayscale")
    if bit_depth != 16:
        _fail(name, f"is an {bit_depth}-bit grayscale PNG; a depth image must be 16-bit "
                    f"(uint16, 0 = missing)")
    img = _decode_image(name, data, "PNG")
    if img.dtype != np.uint16 or img.ndim != 2 or img.shape != (h, w):
        _fail(name, f"decoded to {img.dtype} {img.shape}, expected uint16 ({h}, {w})")
    return img


def _load_png(name, data, intrinsics, depth_scale, digest) -> Scan:
    raw = _read_png16(name, data)
    side = _read_sidecar(name)
    return _depth_from_units(name, raw, intrinsics, depth_scale, side, digest)


def _depth_from_units(name, raw, intrinsics, depth_scale, side, digest, notes=()) -> Scan:
    notes = list(notes)
    if depth_scale is not None:
        scale = _positive_scale(depth_scale, "depth_scale")
    elif side is not None and "depth_scale" in side:
        scale = side["depth_scale"]
        notes.append(f"depth_scale {scale:g} from {Path(side['_source']).name}")
    else:
        scale = 1000.0
    if side is not None and "fx" in side and intrinsics is None:
        notes.append(f"intrinsics from {Path(side['_source']).name}")
    depth = raw.astype(np.float32) / np.float32(scale)
    depth[raw == 0] = np.nan
    return _depth_scan(name, depth, intrinsics, side, depth_scale=scale, content_hash=digest,
                       path=name, notes=notes)


def _load_tiff(name, data, intrinsics, depth_scale, digest) -> Scan:
    if not (data.startswith(b"II*\x00") or data.startswith(b"MM\x00*")
            or data.startswith(b"II+\x00") or data.startswith(b"MM\x00+")):
        _fail(name, "is not a TIFF file (bad byte-order header)")
    img = _decode_image(name, data, "TIFF")
    if img.ndim != 2:
        _fail(name, f"is a {img.shape[2]}-channel TIFF; a depth image must have one channel")
    side = _read_sidecar(name)
    if side is None:
        side = _read_grabber_xml(name)
    if img.dtype == np.uint16:
        return _depth_from_units(name, img, intrinsics, depth_scale, side, digest)
    if img.dtype in (np.float32, np.float64):
        depth = img.astype(np.float32)
        return _depth_scan(name, depth, intrinsics, side, depth_scale=None,
                           content_hash=digest, path=name, notes=("float TIFF taken as metres",))
    _fail(name, f"is a {img.dtype} TIFF; a depth image must be 16-bit unsigned "
                f"(or float metres)")


# ============================================================================ .npy and arrays
def _array_scan(name: str, arr: np.ndarray, intrinsics, depth_scale, side, digest,
                path: str | None) -> Scan:
    if not isinstance(arr, np.ndarray):
        _fail(name, f"is not an array (got {type(arr).__name__})")
    if arr.dtype.names is not None or arr.dtype.kind not in "fiu":
        _fail(name, f"holds {arr.dtype} values; expected float (metres) or integer depth")
    if arr.ndim == 2 and arr.shape[1] in (3, 6):
        pts = arr[:, :3]
        normals = arr[:, 3:6] if arr.shape[1] == 6 else None
        return _assemble_cloud(name, pts, normals, content_hash=digest, path=path)
    if arr.ndim == 3 and arr.shape[2] == 3:
        h, w = arr.shape[:2]
        return _assemble_cloud(name, arr.reshape(-1, 3), organized_hw=(h, w),
                               intrinsics=intrinsics, content_hash=digest, path=path)
    if arr.ndim == 2:
        if min(arr.shape) == 0:
            _fail(name, f"is an empty {arr.shape} array")
        if arr.dtype.kind in "iu":
            return _depth_from_units(name, np.clip(arr, 0, None), intrinsics, depth_scale,
                                     side, digest)
        return _depth_scan(name, arr, intrinsics, side, depth_scale=None, content_hash=digest,
                           path=path)
    _fail(name, f"has shape {arr.shape}; expected (H, W) depth, (H, W, 3) organized cloud, "
                f"(N, 3) or (N, 6) points")


def _load_npy(name, data, intrinsics, depth_scale, digest) -> Scan:
    try:
        arr = np.load(_stdio.BytesIO(data), allow_pickle=False)
    except ValueError as err:
        if "pickle" in str(err):
            _fail(name, "holds Python objects (pickled), not a plain numeric .npy array")
        _fail(name, f"is not a valid .npy file ({' '.join(str(err).split())[:120]})")
    except Exception as err:  # truncated header, bad magic, EOF ...
        _fail(name, f"is not a valid .npy file ({type(err).__name__}: "
                    f"{' '.join(str(err).split())[:120]})")
    if not isinstance(arr, np.ndarray):
        _fail(name, "is an .npz archive, not a single .npy array")
    depth_like = arr.ndim == 2 and arr.shape[1] not in (3, 6)
    side = _read_sidecar(name) if depth_like else None
    return _array_scan(name, arr, intrinsics, depth_scale, side, digest, name)


def scan_from_array(array, intrinsics=None, name: str = "array") -> Scan:
    """Make a :class:`Scan` from an array.

    Parameters
    ----------
    array : array_like
        (H, W) depth in metres (0 or NaN = missing), (H, W, 3) organized cloud
        (NaN = missing), or (N, 3) points, metres.  A two-column-count of 3
        or 6 means points (6: with normals), not a depth image.
    intrinsics : Intrinsics or str, optional
        For depth images (default Kinect v1 for 640x480) and organized
        clouds (default: fitted from the points).
    name : str
        Names the array in error messages.

    Returns
    -------
    Scan
        ``path`` is None and ``content_hash`` the sha256 of the array bytes.
    """
    try:
        arr = np.asarray(array)
    except Exception as err:
        raise ScanFormatError(f"{name}: is not an array ({err})") from None
    arr = np.array(arr, copy=True, order="C")
    digest = _sha256(arr.tobytes())
    return _array_scan(name, arr, intrinsics, None, None, digest, None)


# ============================================================================ PLY
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def _parse_ply_header(name: str, data: bytes):
    if not data.startswith(b"ply"):
        _fail(name, "is not a PLY file (does not start with 'ply')")
    m = re.search(rb"end_header[ \t]*\r?\n", data[:1 << 20])
    if m is None:
        _fail(name, "has a malformed PLY header (no 'end_header' line)")
    try:
        text = data[:m.start()].decode("ascii")
    except UnicodeDecodeError:
        _fail(name, "has a malformed PLY header (not ASCII text)")
    lines = [ln.strip() for ln in text.replace("\r", "").split("\n")]
    if lines[0] != "ply":
        _fail(name, "has a malformed PLY header (first line is not 'ply')")
    fmt = None
    elements: list[dict] = []
    for no, ln in enumerate(lines[1:], start=2):
        if not ln or ln.startswith("comment") or ln.startswith("obj_info"):
            continue
        tok = ln.split()
        key = tok[0]
        if key == "format":
            if len(tok) != 3 or tok[1] not in _PLY_FORMATS:
                _fail(name, f"PLY header line {no}: unknown format {ln!r} (expected ascii, "
                            f"binary_little_endian or binary_big_endian)")
            if fmt is not None:
                _fail(name, f"PLY header line {no}: second 'format' line")
            fmt = tok[1]
        elif key == "element":
            if len(tok) != 3 or not re.fullmatch(r"\d+", tok[2]):
                _fail(name, f"PLY header line {no}: malformed element line {ln!r}")
            elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
        elif key == "property":
            if not elements:
                _fail(name, f"PLY header line {no}: property before any element")
            props = elements[-1]["props"]
            if len(tok) == 5 and tok[1] == "list":
                if tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    _fail(name, f"PLY header line {no}: unknown list types in {ln!r}")
                if _PLY_TYPES[tok[2]][0] == "f":
                    _fail(name, f"PLY header line {no}: list count type must be an integer")
                props.append((tok[4], _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]]))
            elif len(tok) == 3:
                if tok[1] not in _PLY_TYPES:
                    _fail(name, f"PLY header line {no}: unknown property type {tok[1]!r}")
                props.append((tok[2], _PLY_TYPES[tok[1]], None))
            else:
                _fail(name, f"PLY header line {no}: malformed property line {ln!r}")
            names = [p[0] for p in props]
            if len(set(names)) != len(names):
                _fail(name, f"PLY header line {no}: duplicate property {tok[-1]!r}")
        else:
            _fail(name, f"PLY header line {no}: unknown keyword {key!r}")
    if fmt is None:
        _fail(name, "has a malformed PLY header (no 'format' line)")
    return fmt, elements, m.end()


def _skip_binary_element(name, data, pos, el, endian) -> int:
    props = el["props"]
    if all(p[2] is None for p in props):
        size = sum(np.dtype(p[1]).itemsize for p in props) * el["count"]
        if pos + size > len(data):
            _fail(name, f"is truncated inside the PLY {el['name']!r} element")
        return pos + size
    # list properties: walk item by item (only for elements stored before the vertices)
    for _ in range(el["count"]):
        for pname, t, lt in props:
            it = np.dtype(endian + t)
            if pos + it.itemsize > len(data):
                _fail(name, f"is truncated inside the PLY {el['name']!r} element")
            if lt is None:
                pos += it.itemsize
            else:
                cnt = int(np.frombuffer(data, it, 1, pos)[0])
                if cnt < 0:
                    _fail(name, f"has a negative list length in the PLY {el['name']!r} element")
                pos += it.itemsize + cnt * np.dtype(lt).itemsize
    if pos > len(data):
        _fail(name, f"is truncated inside the PLY {el['name']!r} element")
    return pos


def _ply_columns(name: str, data: bytes):
    fmt, elements, start = _parse_ply_header(name, data)
    vidx = [i for i, el in enumerate(elements) if el["name"] == "vertex"]
    if not vidx:
        _fail(name, "PLY header has no 'element vertex'")
    if len(vidx) > 1:
        _fail(name, "PLY header has two 'element vertex' lines")
    vert = elements[vidx[0]]
    if any(p[2] is not None for p in vert["props"]):
        _fail(name, "PLY vertex element has list properties, which are not supported")
    pnames = [p[0] for p in vert["props"]]
    for c in ("x", "y", "z"):
        if c not in pnames:
            _fail(name, f"PLY vertex element has no {c!r} property")
    count = vert["count"]
    if count == 0:
        _fail(name, "PLY file holds 0 vertices")
    if fmt == "ascii":
        body = data[start:]
        lines = [ln for ln in body.split(b"\n") if ln.strip()]
        skip = sum(el["count"] for el in elements[:vidx[0]])  # one line per item, lists too
        vlines = lines[skip:skip + count]
        if len(vlines) < count:
            _fail(name, f"is truncated: header says {count} vertices, the file has "
                        f"{max(len(lines) - skip, 0)} vertex lines")
        ncol = len(pnames)
        tokens = b" ".join(vlines).split()
        if len(tokens) != count * ncol:
            _fail(name, f"PLY vertex lines hold {len(tokens)} numbers, expected {count} x {ncol}")
        try:
            vals = np.array(tokens).astype(np.float64).reshape(count, ncol)
        except ValueError as err:
            _fail(name, f"PLY vertex data is not numeric ({' '.join(str(err).split())[:80]})")
        return {pn: vals[:, i] for i, pn in enumerate(pnames)}, {p[0]: p[1] for p in vert["props"]}
    endian = _PLY_FORMATS[fmt]
    pos = start
    for el in elements[:vidx[0]]:
        pos = _skip_binary_element(name, data, pos, el, endian)
    dt = np.dtype([(p[0], endian + p[1]) for p in vert["props"]])
    need = dt.itemsize * count
    if pos + need > len(data):
        _fail(name, f"is truncated: {count} vertices of {dt.itemsize} bytes need {need} bytes "
                    f"after the header, the file has {len(data) - pos}")
    rec = np.frombuffer(data, dtype=dt, count=count, offset=pos)
    return {pn: rec[pn] for pn in pnames}, {p[0]: p[1] for p in vert["props"]}


def _colour_channel(values: np.ndarray, t: str) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if t[0] == "f":
        finite = v[np.isfinite(v)]
        if finite.size and finite.max() <= 1.0:
            v = v * 255.0
    elif t in ("u2", "i2"):
        v = v / 257.0
    v = np.nan_to_num(v, nan=0.0)
    return np.clip(np.rint(v), 0, 255).astype(np.uint8)


def _load_ply(name, data, intrinsics, depth_scale, digest) -> Scan:
    cols, types = _ply_columns(name, data)
    pts = np.stack([np.asarray(cols[c], dtype=np.float64) for c in ("x", "y", "z")], axis=1)
    normals = None
    if all(c in cols for c in ("nx", "ny", "nz")):
        normals = np.stack([np.asarray(cols[c], dtype=np.float64) for c in ("nx", "ny", "nz")], 1)
    colors = None
    for names in (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"),
                  ("r", "g", "b")):
        if all(c in cols for c in names):
            colors = np.stack([_colour_channel(cols[c], types[c]) for c in names], axis=1)
            break
    labels = None
    if "label" in cols and types["label"][0] in "iu":
        labels = np.nan_to_num(np.asarray(cols["label"], dtype=np.float64)).astype(np.int64)
    return _assemble_cloud(name, pts, normals, colors, labels, content_hash=digest, path=name)


# ============================================================================ PCD
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
             "POINTS", "DATA")
_PCD_DTYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2",
               ("I", 4): "i4", ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2",
               ("U", 4): "u4", ("U", 8): "u8"}


def _parse_pcd_header(name: str, data: bytes):
    head: dict[str, list[str]] = {}
    pos = 0
    n = len(data)
    limit = min(n, 1 << 16)
    while True:
        if pos >= limit:
            _fail(name, "has a malformed PCD header (no DATA line in the first 64 KiB)")
        nl = data.find(b"\n", pos, limit)
        if nl < 0:
            if limit < n:
                _fail(name, "has a malformed PCD header (no DATA line in the first 64 KiB)")
            nl = n
        raw = data[pos:nl]
        pos = nl + 1
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            _fail(name, "has a malformed PCD header (non-ASCII bytes before DATA)")
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        key = tok[0].upper()
        if key == "COLUMNS":
            key = "FIELDS"
        if key not in _PCD_KEYS:
            _fail(name, f"has a malformed PCD header (unknown line {line[:40]!r})")
        if key in head:
            _fail(name, f"has a malformed PCD header (two {key} lines)")
        head[key] = tok[1:]
        if key == "DATA":
            break
    for k in ("FIELDS", "SIZE", "TYPE", "WIDTH"):
        if k not in head:
            _fail(name, f"has a malformed PCD header (no {k} line)")
    fields = head["FIELDS"]
    nf = len(fields)
    if nf == 0:
        _fail(name, "PCD header FIELDS is empty")
    if len(set(fields)) != nf:
        _fail(name, f"PCD header FIELDS repeats a name: {' '.join(fields)}")
    counts = head.get("COUNT", ["1"] * nf)
    for k, vals in (("SIZE", head["SIZE"]), ("TYPE", head["TYPE"]), ("COUNT", counts)):
        if len(vals) != nf:
            _fail(name, f"PCD header is inconsistent: {nf} FIELDS but {len(vals)} {k} values")

    def ints(key, vals, lo):
        out = []
        for v in vals:
            if not re.fullmatch(r"\d+", v) or int(v) < lo:
                _fail(name, f"PCD header {key} must hold integers >= {lo}, got {v!r}")
            out.append(int(v))
        return out

    sizes = ints("SIZE", head["SIZE"], 1)
    counts = ints("COUNT", counts, 1)
    types = [t.upper() for t in head["TYPE"]]
    dtypes = []
    for f, t, s in zip(fields, types, sizes):
        if (t, s) not in _PCD_DTYPES:
            _fail(name, f"PCD field {f!r} has TYPE {t} with SIZE {s}, which is not a valid "
                        f"combination (F 4/8, I or U 1/2/4/8)")
        dtypes.append(_PCD_DTYPES[(t, s)])
    if len(head["WIDTH"]) != 1:
        _fail(name, "PCD header WIDTH must be one integer")
    width = ints("WIDTH", head["WIDTH"], 0)[0]
    height = ints("HEIGHT", head.get("HEIGHT", ["1"]), 0)[0] if len(head.get("HEIGHT", ["1"])) == 1 \
        else _fail(name, "PCD header HEIGHT must be one integer")
    if "POINTS" in head:
        if len(head["POINTS"]) != 1:
            _fail(name, "PCD header POINTS must be one integer")
        points = ints("POINTS", head["POINTS"], 0)[0]
        if points != width * height:
            _fail(name, f"PCD header is inconsistent: POINTS {points} but WIDTH x HEIGHT = "
                        f"{width} x {height} = {width * height}")
    else:
        points = width * height
    if points == 0:
        _fail(name, "PCD file holds 0 points")
    if "DATA" not in head or len(head["DATA"]) != 1:
        _fail(name, "has a malformed PCD header (DATA line must name ascii, binary or "
                    "binary_compressed)")
    enc = head["DATA"][0].lower()
    if enc not in ("ascii", "binary", "binary_compressed"):
        _fail(name, f"PCD DATA {head['DATA'][0]!r} is not ascii, binary or binary_compressed")
    viewpoint = head.get("VIEWPOINT")
    return dict(fields=fields, dtypes=dtypes, counts=counts, width=width, height=height,
                points=points, encoding=enc, start=pos, viewpoint=viewpoint)


def _pcd_columns(name: str, data: bytes) -> tuple[dict, dict]:
    h = _parse_pcd_header(name, data)
    fields, dtypes, counts, npts = h["fields"], h["dtypes"], h["counts"], h["points"]
    body = data[h["start"]:]
    cols: dict[str, np.ndarray] = {}
    if h["encoding"] == "ascii":
        ncol = sum(counts)
        try:
            text = body.decode("ascii")
        except UnicodeDecodeError:
            _fail(name, "PCD ascii data holds non-ASCII bytes")
        lines = [ln for ln in text.split("\n") if ln.strip()]
        if len(lines) != npts:
            _fail(name, f"point count mismatch: header says {npts} points, ascii data has "
                        f"{len(lines)} lines")
        tokens = " ".join(lines).split()
        if len(tokens) != npts * ncol:
            _fail(name, f"PCD ascii data holds {len(tokens)} values, expected {npts} points x "
                        f"{ncol} values")
        try:
            vals = np.array(tokens).astype(np.float64).reshape(npts, ncol)
        except ValueError as err:
            _fail(name, f"PCD ascii data is not numeric ({' '.join(str(err).split())[:80]})")
        c0 = 0
        for f, dt, c in zip(fields, dtypes, counts):
            block = vals[:, c0:c0 + c]
            if f == "rgb" and dt == "f4":
                # PCL writes the packed rgb float as its uint32 bits in ascii files
                is_int = (block >= 1) & (block == np.floor(block)) & (block < 2 ** 32)
                bits = np.where(is_int, block, 0).astype(np.uint32)
                fbits = np.nan_to_num(block).astype(np.float32).view(np.uint32)
                block = np.where(is_int, bits, fbits).astype(np.uint32).view(np.float32)
            elif dt[0] in "iu":
                info = np.iinfo(dt)
                block = np.clip(np.nan_to_num(block), info.min, info.max).astype(dt)
            else:
                block = block.astype(dt)
            cols[f] = block
            c0 += c
        return cols, h
    dt = np.dtype([(f, "<" + d, (c,)) for f, d, c in zip(fields, dtypes, counts)])
    psize = dt.itemsize
    if h["encoding"] == "binary":
        need = npts * psize
        if len(body) < need:
            _fail(name, f"is truncated: {npts} points of {psize} bytes need {need} bytes of "
                        f"binary data, the file has {len(body)}")
        rec = np.frombuffer(body, dtype=dt, count=npts)
        for f in fields:
            cols[f] = rec[f].reshape(npts, -1)
        return cols, h
    # binary_compressed
    if len(body) < 8:
        _fail(name, "is truncated: binary_compressed data lacks its two size words")
    csize, usize = struct.unpack("<II", body[:8])
    if csize > len(body) - 8:
        _fail(name, f"is truncated: compressed block of {csize} bytes, the file has "
                    f"{len(body) - 8} after the size words")
    if usize != npts * psize:
        _fail(name, f"point count mismatch: uncompressed size {usize} bytes but {npts} points "
                    f"of {psize} bytes need {npts * psize}")
    try:
        raw = _lzf.decompress(body[8:8 + csize], usize)
    except _lzf.LZFError as err:
        _fail(name, f"is corrupt: LZF data does not decompress ({err})")
    off = 0
    for f, d, c in zip(fields, dtypes, counts):
        nbytes = npts * c * np.dtype(d).itemsize
        cols[f] = np.frombuffer(raw, dtype="<" + d, count=npts * c, offset=off).reshape(npts, c)
        off += nbytes
    return cols, h


def _unpack_rgb(packed: np.ndarray) -> np.ndarray:
    v = np.asarray(packed).astype(np.uint32, copy=False).reshape(-1)
    return np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=1).astype(np.uint8)


def _load_pcd(name, data, intrinsics, depth_scale, digest) -> Scan:
    cols, h = _pcd_columns(name, data)
    for c in ("x", "y", "z"):
        if c not in cols:
            _fail(name, f"PCD FIELDS has no {c!r}")
        if cols[c].shape[1] != 1:
            _fail(name, f"PCD field {c!r} has COUNT {cols[c].shape[1]}, expected 1")
    pts = np.concatenate([cols[c].astype(np.float64) for c in ("x", "y", "z")], axis=1)
    normals = None
    if all(c in cols and cols[c].shape[1] == 1 for c in ("normal_x", "normal_y", "normal_z")):
        normals = np.concatenate([cols[c].astype(np.float64)
                                  for c in ("normal_x", "normal_y", "normal_z")], axis=1)
    colors = None
    for key in ("rgb", "rgba"):
        if key in cols and cols[key].shape[1] == 1:
            col = cols[key]
            if col.dtype == np.float32:
                col = col.view(np.uint32)
            elif col.dtype.kind == "f":
                col = col.astype(np.float32).view(np.uint32)
            colors = _unpack_rgb(col)
            break
    notes = []
    vp = h["viewpoint"]
    if vp is not None and [float(v) for v in vp if _is_number(v)] not in ([0, 0, 0, 1, 0, 0, 0],):
        notes.append(f"PCD VIEWPOINT {' '.join(vp)} (not applied)")
    organized = (h["height"], h["width"]) if h["height"] > 1 else None
    return _assemble_cloud(name, pts, normals, colors, organized_hw=organized,
                           intrinsics=intrinsics if organized else None, content_hash=digest,
                           path=name, notes=notes)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


# ============================================================================ .xyz
def _load_xyz(name, data, intrinsics, depth_scale, digest) -> Scan:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        _fail(name, "is not a text file (.xyz wants lines of x y z [nx ny nz])")
    lines = [ln.replace(",", " ").split() for ln in text.splitlines()]
    lines = [t for t in lines if t and not t[0].startswith("#")]
    if not lines:
        _fail(name, "holds no points (no data lines)")
    ncol = len(lines[0])
    if ncol not in (3, 6):
        _fail(name, f"line 1 has {ncol} columns; .xyz wants x y z or x y z nx ny nz")
    bad = next((i for i, t in enumerate(lines) if len(t) != ncol), None)
    if bad is not None:
        _fail(name, f"data line {bad + 1} has {len(lines[bad])} columns, the first has {ncol}")
    try:
        vals = np.array(lines).astype(np.float64)
    except ValueError as err:
        _fail(name, f"holds a value that is not a number ({' '.join(str(err).split())[:80]})")
    normals = vals[:, 3:6] if ncol == 6 else None
    return _assemble_cloud(name, vals[:, :3], normals, content_hash=digest, path=name)


# ============================================================================ load_scan
_LOADERS = {".png": _load_png, ".tif": _load_tiff, ".tiff": _load_tiff, ".npy": _load_npy,
            ".ply": _load_ply, ".pcd": _load_pcd, ".xyz": _load_xyz}


def load_scan(path, intrinsics=None, depth_scale=None) -> Scan:
    """Read a depth image or point cloud into a :class:`Scan` (camera frame, metres).

    Parameters
    ----------
    path : str or path-like
        ``.png``/``.tif``/``.tiff`` 16-bit depth, ``.npy``, ``.ply``, ``.pcd`` or ``.xyz``.
    intrinsics : Intrinsics or str, optional
        ``Intrinsics`` or ``"fx,fy,cx,cy"`` (pixels); overrides the sidecar (depth images)
        or the fit (organized clouds).  Ignored for unorganized clouds.
    depth_scale : float, optional
        Depth units per metre of a 16-bit image; overrides the sidecar (default 1000).

    Returns
    -------
    Scan

    Raises
    ------
    ScanFormatError
        Missing, empty, truncated, corrupt or inconsistent file, wrong kind of
        image, no valid point, unknown extension.
    IntrinsicsError
        Intrinsics that are malformed or do not fit the image.
    ParameterError
        A non-positive ``depth_scale``.
    """
    if path is None:
        raise ScanFormatError("no scan path given")
    try:
        name = os.fspath(path)
    except TypeError:
        raise ScanFormatError(f"scan path must be a file name, got {type(path).__name__}") from None
    name = str(name)
    ext = Path(name).suffix.lower()
    if ext not in _LOADERS:
        raise ScanFormatError(f"{name}: unknown scan extension {ext or '(none)'!r}; expected one "
                              f"of {', '.join(SCAN_EXTENSIONS)}")
    if depth_scale is not None:
        _positive_scale(depth_scale, f"{name}: depth_scale")
    name, data = _read_bytes(name)
    digest = _sha256(data)
    try:
        with np.errstate(all="ignore"):  # garbage values must not print warnings
            return _LOADERS[ext](name, data, intrinsics, depth_scale, digest)
    except WreathError:
        raise
    except (ValueError, IndexError, KeyError, TypeError, struct.error, zlib.error,
            OverflowError, MemoryError, EOFError, OSError) as err:
        # a corner no check above foresaw: still a bad file, and still one line
        msg = " ".join(str(err).split())[:160]
        raise ScanFormatError(f"{name}: is corrupt or malformed ({type(err).__name__}: {msg})") from None


# ============================================================================ writers
def _check_intrinsics_for(intrinsics, shape, what) -> Intrinsics:
    h, w = shape
    if isinstance(intrinsics, str):
        intrinsics = parse_intrinsics(intrinsics, width=w, height=h)
    if not isinstance(intrinsics, Intrinsics):
        raise IntrinsicsError(f"{what}: intrinsics must be an Intrinsics or 'fx,fy,cx,cy'")
    _check_fit(intrinsics, h, w, what)   # what load_scan would refuse is not written
    return intrinsics


def save_depth_png(path, depth_m, intrinsics, depth_scale: float = 1000.0) -> None:
    """Write a depth image as a 16-bit PNG plus its sidecar JSON (both atomically).

    Parameters
    ----------
    path : str or path-like
        The ``.png`` to write; the sidecar is :func:`sidecar_path` (same stem, ``.json``).
    depth_m : ndarray, shape (H, W)
        Depth in metres; NaN, 0 or negative is written as 0 (missing).
    intrinsics : Intrinsics or str
        Must fit the image (its size is the image's).
    depth_scale : float
        Units per metre: stored values are ``round(depth_m * depth_scale)``
        clipped to 65535 (1000 = millimetres, 5000 = TUM).

    Notes
    -----
    A depth below half a unit rounds to 0 and so reads back as missing.  The
    sidecar holds ``{"fx", "fy", "cx", "cy", "depth_scale", "width", "height"}``.
    """
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise ParameterError(f"{p}: a depth image must be written as .png")
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2 or min(depth.shape) == 0:
        raise ParameterError(f"{p}: depth must be a non-empty (H, W) array, got shape {depth.shape}")
    scale = _positive_scale(depth_scale, "depth_scale")
    intr = _check_intrinsics_for(intrinsics, depth.shape, str(p))
    valid = np.isfinite(depth) & (depth > 0)
    units = np.zeros(depth.shape, dtype=np.uint16)
    units[valid] = np.clip(np.rint(depth[valid] * scale), 0, 65535).astype(np.uint16)
    cv2 = _cv2()
    ok, buf = cv2.imencode(".png", units)
    if not ok:  # pragma: no cover - OpenCV always encodes uint16 PNG
        raise ScanFormatError(f"{p}: PNG encoding failed")
    side = {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy, "depth_scale": scale,
            "width": int(depth.shape[1]), "height": int(depth.shape[0])}
    atomic_write(p, buf.tobytes())
    write_json(sidecar_path(p), side)


def save_labels_png(path, object_ids, face_ids) -> None:
    """Write per-pixel object and face ids into one 16-bit PNG (atomically).

    ``value = (object_id + 1) << 8 | (face_id + 1)``: the high byte is the
    object id + 1, the low byte the face id + 1, 0 = none.  Ids run from -1
    (none) to 254.

    Raises
    ------
    ParameterError
        Shapes differ, arrays are not 2-D integers, or an id is outside -1..254.
    """
    p = Path(path)
    obj = np.asarray(object_ids)
    face = np.asarray(face_ids)
    if obj.ndim != 2 or obj.shape != face.shape or min(obj.shape) == 0:
        raise ParameterError(f"{p}: object_ids and face_ids must be (H, W) arrays of one shape, "
                             f"got {obj.shape} and {face.shape}")
    for what, a in (("object_ids", obj), ("face_ids", face)):
        if a.dtype.kind not in "iu":
            raise ParameterError(f"{p}: {what} must be integers, got {a.dtype}")
        if a.size and (a.min() < -1 or a.max() > 254):
            raise ParameterError(f"{p}: {what} must lie in -1..254 to fit a byte, got "
                                 f"{int(a.min())}..{int(a.max())}")
    value = ((obj.astype(np.int64) + 1) << 8) | (face.astype(np.int64) + 1)
    cv2 = _cv2()
    ok, buf = cv2.imencode(".png", value.astype(np.uint16))
    if not ok:  # pragma: no cover
        raise ScanFormatError(f"{p}: PNG encoding failed")
    atomic_write(p, buf.tobytes())


def load_labels_png(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a label PNG written by :func:`save_labels_png`.

    Returns
    -------
    object_ids, face_ids : ndarray (H, W) int32
        -1 where none.
    """
    name, data = _read_bytes(path)
    try:
        raw = _read_png16(name, data)
    except WreathError:
        raise
    except Exception as err:  # pragma: no cover - defensive, as in load_scan
        raise ScanFormatError(f"{name}: is corrupt ({type(err).__name__})") from None
    v = raw.astype(np.int32)
    return (v >> 8) - 1, (v & 255) - 1


def _cloud_arrays(p: Path, points, normals, colors, labels, keep_grid: bool):
    pts = np.asarray(points)
    if pts.dtype.kind not in "fiu" or pts.ndim not in (2, 3) or pts.shape[-1] != 3:
        raise ParameterError(f"{p}: points must be a numeric (N, 3) or (H, W, 3) array, "
                             f"got {pts.dtype} {pts.shape}")
    lead = pts.shape[:-1]

    def check(what, a, last, kinds):
        if a is None:
            return None
        a = np.asarray(a)
        want = lead + ((last,) if last else ())
        if a.shape != want or a.dtype.kind not in kinds:
            raise ParameterError(f"{p}: {what} must have shape {want} like the points, "
                                 f"got {a.dtype} {a.shape}")
        return a

    normals = check("normals", normals, 3, "fiu")
    colors = check("colors", colors, 3, "fiu")
    labels = check("labels", labels, 0, "iub")
    if colors is not None:
        if colors.size and (np.nanmin(colors) < 0 or np.nanmax(colors) > 255):
            raise ParameterError(f"{p}: colors must be 0..255")
        colors = colors.astype(np.uint8)
    flat = lambda a, k: None if a is None else a.reshape((-1, k) if k else (-1,))  # noqa: E731
    pts2, n2, c2, l2 = flat(pts, 3), flat(normals, 3), flat(colors, 3), flat(labels, 0)
    if not keep_grid:
        keep = np.isfinite(pts2).all(axis=1)
        pts2 = pts2[keep]
        n2 = None if n2 is None else n2[keep]
        c2 = None if c2 is None else c2[keep]
        l2 = None if l2 is None else l2[keep]
    return pts2, n2, c2, l2, lead


def save_ply(path, points, normals=None, colors=None, labels=None,
             encoding: str = "binary_little_endian") -> None:
    """Write points (with optional normals, colours, labels) as a PLY file, atomically.

    Parameters
    ----------
    path : str or path-like
    points : ndarray (N, 3) or (H, W, 3)
        Metres.  Non-finite points are left out.  float64 input is written as
        ``double``, anything else as ``float``.
    normals : ndarray, optional
        Same shape as ``points``; written as float nx ny nz.
    colors : ndarray, optional
        ``points.shape[:-1] + (3,)`` values 0..255; written as uchar red green blue.
    labels : ndarray, optional
        ``points.shape[:-1]`` integers; written as int ``label``.
    encoding : {"binary_little_endian", "binary_big_endian", "ascii"}
    """
    p = Path(path)
    if encoding not in _PLY_FORMATS:
        raise ParameterError(f"{p}: PLY encoding must be ascii, binary_little_endian or "
                             f"binary_big_endian, got {encoding!r}")
    pts, nrm, col, lab, _ = _cloud_arrays(p, points, normals, colors, labels, keep_grid=False)
    ctype = "f8" if pts.dtype == np.float64 else "f4"
    fields = [("x", ctype), ("y", ctype), ("z", ctype)]
    if nrm is not None:
        fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    if col is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if lab is not None:
        fields += [("label", "i4")]
    endian = _PLY_FORMATS[encoding] or "<"
    rec = np.empty(len(pts), dtype=[(f, endian + t) for f, t in fields])
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if nrm is not None:
        rec["nx"], rec["ny"], rec["nz"] = nrm[:, 0], nrm[:, 1], nrm[:, 2]
    if col is not None:
        rec["red"], rec["green"], rec["blue"] = col[:, 0], col[:, 1], col[:, 2]
    if lab is not None:
        rec["label"] = lab
    ply_names = {"f4": "float", "f8": "double", "u1": "uchar", "i4": "int"}
    header = ["ply", f"format {encoding} 1.0", "comment written by wreath (metres, camera frame)",
              f"element vertex {len(pts)}"]
    header += [f"property {ply_names[t]} {f}" for f, t in fields]
    header.append("end_header")
    head = ("\n".join(header) + "\n").encode("ascii")
    if encoding == "ascii":
        body = _ascii_rows(rec, fields)
    else:
        body = rec.tobytes()
    atomic_write(p, head + body)


def _ascii_rows(rec: np.ndarray, fields) -> bytes:
    fmts = {"f4": "%.9g", "f8": "%.17g", "u1": "%d", "i4": "%d", "u4": "%d"}
    out = _stdio.BytesIO()
    cols = [rec[f].astype(np.float64) if t[0] == "f" else rec[f].astype(np.int64)
            for f, t in fields]
    fmt = " ".join(fmts[t] for _, t in fields)
    if len(rec):
        np.savetxt(out, np.rec.fromarrays(cols), fmt=fmt)
    return out.getvalue()


def save_pcd(path, points, colors=None, encoding: str = "binary_compressed",
             normals=None) -> None:
    """Write a PCD v0.7 file (atomically).

    Parameters
    ----------
    path : str or path-like
    points : ndarray (N, 3) or (H, W, 3)
        Metres, written as float32 x y z.  An (H, W, 3) grid is written organized
        (WIDTH W, HEIGHT H) with its NaN; an (N, 3) cloud loses its non-finite points.
    colors : ndarray, optional
        ``points.shape[:-1] + (3,)`` 0..255, written as ``rgba`` uint32 0xFFRRGGBB.
    encoding : {"binary_compressed", "binary", "ascii"}
        ``binary_compressed`` is PCL's: uint32 compressed and uncompressed sizes,
        then one LZF block of the fields stored column by column.
    normals : ndarray, optional
        Same shape as ``points``; written as float32 normal_x normal_y normal_z.
    """
    p = Path(path)
    if encoding not in ("ascii", "binary", "binary_compressed"):
        raise ParameterError(f"{p}: PCD encoding must be ascii, binary or binary_compressed, "
                             f"got {encoding!r}")
    grid = np.ndim(points) == 3
    pts, nrm, col, _, lead = _cloud_arrays(p, points, normals, colors, None, keep_grid=grid)
    if grid:
        height, width = lead
    else:
        height, width = 1, len(pts)
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if nrm is not None:
        fields += [("normal_x", "f4"), ("normal_y", "f4"), ("normal_z", "f4")]
    if col is not None:
        fields += [("rgba", "u4")]
    rec = np.empty(len(pts), dtype=[(f, "<" + t) for f, t in fields])
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if nrm is not None:
        rec["normal_x"], rec["normal_y"], rec["normal_z"] = nrm[:, 0], nrm[:, 1], nrm[:, 2]
    if col is not None:
        c = col.astype(np.uint32)
        rec["rgba"] = (np.uint32(255) << 24) | (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    header = ["# .PCD v0.7 - Point Cloud Data file format", "VERSION 0.7",
              "FIELDS " + " ".join(f for f, _ in fields),
              "SIZE " + " ".join("4" for _ in fields),
              "TYPE " + " ".join("F" if t[0] == "f" else "U" for _, t in fields),
              "COUNT " + " ".join("1" for _ in fields),
              f"WIDTH {width}", f"HEIGHT {height}", "VIEWPOINT 0 0 0 1 0 0 0",
              f"POINTS {len(pts)}", f"DATA {encoding}"]
    head = ("\n".join(header) + "\n").encode("ascii")
    if encoding == "ascii":
        body = _ascii_rows(rec, fields)
    elif encoding == "binary":
        body = rec.tobytes()
    else:
        raw = b"".join(np.ascontiguousarray(rec[f]).tobytes() for f, _ in fields)
        packed = _lzf.compress(raw)
        body = struct.pack("<II", len(packed), len(raw)) + packed
    atomic_write(p, head + body)
