"""The paper's pictures of a segmented scan, as PNG files.

This is the only module of :mod:`perception` that uses matplotlib; it is
imported lazily and draws on Agg canvases (``matplotlib.figure.Figure``
without pyplot), so it never changes the caller's backend.

Organized scans (depth images, organized PCDs) give image-sized pictures
(the scan's width x height in pixels):

- ``depth.png`` raw depth (colour map, missing pixels black)
- ``normals.png`` surface normals as RGB, ``(n + 1) / 2``
- ``clusters.png`` normal clusters
- ``edges.png`` the normal and depth edges; ``edges_clustered.png`` the edges
  recomputed on the cluster-mean normals
- ``segments.png`` support, objects and faces
- ``lines.png`` plane-intersection lines and the edge points near them,
  projected onto the image (zoomed onto the objects)
- ``translations.png`` the focal interest operator's paths and fitted lines
  over the measured face outlines (zoomed onto the objects)

and for every face ``face_o<object>_f<face>.png``: its FEP ``r(theta)`` with the
minima (side midpoints) and maxima (corners) marked, and its outline in the
plane frame with the corners, the reflection axes the PRST accepts and the
FIO translations.  Unorganized clouds give ``cloud.png`` (the points projected
onto the camera's image plane, coloured by segment) and the face pictures.

Examples
--------
>>> from perception.synth import SynthObject, render_scene      # doctest: +SKIP
>>> from perception.pipeline import segment_scan                 # doctest: +SKIP
>>> scan = render_scene([SynthObject("box", (0.2, 0.15, 0.1))]).scan()   # doctest: +SKIP
>>> write_figures(scan, segment_scan(scan), "figs")              # doctest: +SKIP
[PosixPath('figs/depth.png'), ...]
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .camera import project
from .errors import ParameterError, WreathError

__all__ = ["write_figures", "label_colors"]

_DPI = 100


def label_colors(labels: np.ndarray, background=(0, 0, 0)) -> np.ndarray:
    """RGB uint8 image (H, W, 3) of integer labels; -1 (none) gets ``background``."""
    lab = np.asarray(labels)
    palette = _palette()
    out = np.empty(lab.shape + (3,), np.uint8)
    out[...] = np.asarray(background, np.uint8)
    ok = lab >= 0
    out[ok] = palette[lab[ok] % len(palette)]
    return out


def _palette() -> np.ndarray:
    from matplotlib import colormaps
    cols = np.vstack([colormaps["tab10"](np.arange(10))[:, :3],
                      colormaps["Set2"](np.arange(8))[:, :3],
                      colormaps["Dark2"](np.arange(8))[:, :3]])
    return (cols * 255).round().astype(np.uint8)


def _figure(width_px: int, height_px: int):
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    fig = Figure(figsize=(width_px / _DPI, height_px / _DPI), dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _image_axes(fig, w: int, h: int):
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_axis_off()
    return ax


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=_DPI)
    return path


def _imsave(path: Path, rgb: np.ndarray) -> Path:
    from matplotlib.image import imsave
    imsave(path, np.ascontiguousarray(rgb))
    return path


def _depth_rgb(depth: np.ndarray) -> np.ndarray:
    from matplotlib import colormaps
    z = np.asarray(depth, np.float64)
    ok = np.isfinite(z) & (z > 0)
    rgb = np.zeros(z.shape + (3,), np.uint8)
    if ok.any():
        lo, hi = np.percentile(z[ok], [1, 99])
        t = np.clip((z - lo) / max(hi - lo, 1e-9), 0, 1)
        rgb[ok] = (colormaps["turbo"](t[ok])[:, :3] * 255).astype(np.uint8)
    return rgb


def _gray(depth: np.ndarray) -> np.ndarray:
    z = np.asarray(depth, np.float64)
    ok = np.isfinite(z) & (z > 0)
    g = np.zeros(z.shape, np.float64)
    if ok.any():
        lo, hi = np.percentile(z[ok], [1, 99])
        g[ok] = 0.35 + 0.5 * (1 - np.clip((z[ok] - lo) / max(hi - lo, 1e-9), 0, 1))
    return np.repeat(g[..., None], 3, axis=2)


def _check_out_dir(out_dir) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"--out {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ParameterError(f"--out {out}: cannot create the directory ({err.strerror})") from None
    return out


def write_figures(scan, segmentation, out_dir) -> list:
    """Write the paper's pictures of a segmented scan as PNGs into ``out_dir``.

    Parameters
    ----------
    scan : perception.io.Scan
        The scan (organized or not); its intrinsics place 3-D features on the image.
    segmentation : Segmentation
        The result of :func:`perception.pipeline.segment_scan` for this scan.
    out_dir : str or Path
        Directory for the PNGs (created if missing).

    Returns
    -------
    list of Path
        The files written, in the order listed in the module docstring.

    Raises
    ------
    ParameterError
        If ``out_dir`` is a file or cannot be created.
    WreathError
        If a file cannot be written.
    """
    out = _check_out_dir(out_dir)
    written: list = []
    try:
        maps = getattr(segmentation, "maps", {}) or {}
        points = np.asarray(scan.points_m)
        intr = getattr(scan, "intrinsics", None)
        if points.ndim == 3:
            written += _image_figures(out, points, maps, segmentation, intr)
        else:
            written.append(_cloud_figure(out, points, segmentation, intr))
        for obj in segmentation.objects:
            for face in obj.faces:
                if face.outline is not None:
                    written.append(_face_figure(out / f"face_o{obj.id}_f{face.id}.png", face, obj.id))
    except OSError as err:
        raise WreathError(f"--out {out}: cannot write a figure ({err.strerror or err})") from None
    return written


# ----------------------------------------------------------------------------- image figures
def _image_figures(out: Path, points: np.ndarray, maps: dict, seg, intr) -> list:
    h, w = points.shape[:2]
    files = []
    depth = maps.get("depth")
    if depth is None or np.shape(depth) != (h, w):
        depth = points[..., 2]
    files.append(_imsave(out / "depth.png", _depth_rgb(depth)))
    nrm = maps.get("normals")
    if nrm is not None and np.shape(nrm) == (h, w, 3):
        n = np.asarray(nrm, np.float64)
        ok = np.isfinite(n).all(axis=2)
        rgb = np.zeros((h, w, 3), np.uint8)
        rgb[ok] = np.clip((n[ok] + 1.0) * 127.5, 0, 255).astype(np.uint8)
        files.append(_imsave(out / "normals.png", rgb))
    cl = maps.get("clusters")
    if cl is not None and np.shape(cl) == (h, w):
        files.append(_imsave(out / "clusters.png", label_colors(cl)))
    for key, name in (("edges", "edges.png"), ("edges_clustered", "edges_clustered.png")):
        e = maps.get(key)
        if e is not None and np.shape(e) == (h, w):
            rgb = np.full((h, w, 3), 255, np.uint8)
            valid = np.isfinite(depth)
            rgb[~valid] = (200, 200, 200)
            rgb[np.asarray(e, bool)] = (0, 0, 0)
            files.append(_imsave(out / name, rgb))
    files.append(_imsave(out / "segments.png", _segments_rgb(maps, depth, h, w)))
    if intr is not None:
        # faint segments under the overlays
        back = 0.45 * _segments_rgb(maps, depth, h, w) / 255.0 + 0.55 * _gray(depth)
        files.append(_lines_figure(out / "lines.png", back, seg, intr, w, h))
        files.append(_translations_figure(out / "translations.png", back, seg, intr, w, h))
    return files


def _segments_rgb(maps, depth, h, w) -> np.ndarray:
    rgb = (_gray(depth) * 255).astype(np.uint8)
    sup = maps.get("support")
    if sup is not None and np.shape(sup) == (h, w):
        rgb[np.asarray(sup, bool)] = (90, 90, 140)
    faces = maps.get("face_ids")
    if faces is None:
        faces = maps.get("labels")
    if faces is not None and np.shape(faces) == (h, w):
        f = np.asarray(faces)
        col = label_colors(f)
        rgb[f >= 0] = col[f >= 0]
    return rgb


def _zoom(ax, seg, intr, w, h) -> None:
    """Zoom onto the objects (keeping the image's aspect ratio and pixel size)."""
    pts = [np.asarray(f.points_m)[:: max(1, len(f.points_m) // 2000)]
           for o in seg.objects for f in list(o.faces) + list(o.curved)]
    pts = [p for p in pts if len(p)]
    if not pts:
        return
    u, v = project(np.vstack(pts), intr)
    ok = np.isfinite(u) & np.isfinite(v)
    if not ok.any():
        return
    u0, u1, v0, v1 = u[ok].min(), u[ok].max(), v[ok].min(), v[ok].max()
    cu, cv = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
    half_w = max(0.5 * (u1 - u0), 0.5 * (v1 - v0) * w / h) * 1.25 + 10
    half_w = min(half_w, w / 2)
    half_h = half_w * h / w
    cu = float(np.clip(cu, half_w - 0.5, w - 0.5 - half_w))
    cv = float(np.clip(cv, half_h - 0.5, h - 0.5 - half_h))
    ax.set_xlim(cu - half_w, cu + half_w)
    ax.set_ylim(cv + half_h, cv - half_h)


def _lines_figure(path: Path, back, seg, intr, w, h) -> Path:
    fig = _figure(w, h)
    ax = _image_axes(fig, w, h)
    ax.imshow(back, interpolation="nearest")
    _zoom(ax, seg, intr, w, h)
    pal = _palette() / 255.0
    k = 0
    for obj in seg.objects:
        for ln in obj.lines:
            c = pal[k % len(pal)]
            k += 1
            e = np.asarray(ln.edge_points_m, np.float64).reshape(-1, 3)
            if len(e):
                u, v = project(e, intr)
                ax.plot(u, v, ".", ms=2.0, color=c, alpha=0.8)
                t = (e - ln.point_m) @ ln.direction
                ends = ln.point_m + np.outer([t.min(), t.max()], ln.direction)
            else:
                ends = ln.point_m + np.outer([-0.05, 0.05], ln.direction)
            if np.all(ends[:, 2] > 0):
                u, v = project(ends, intr)
                ax.plot(u, v, "-", lw=2.0, color=c)
                ax.text(u.mean(), v.mean(), f"{ln.angle_deg:.0f}°", color="w", fontsize=8,
                        bbox=dict(facecolor=c, alpha=0.7, pad=1, lw=0))
    return _save(fig, path)


def _translations_figure(path: Path, back, seg, intr, w, h) -> Path:
    fig = _figure(w, h)
    ax = _image_axes(fig, w, h)
    ax.imshow(back, interpolation="nearest")
    _zoom(ax, seg, intr, w, h)
    for obj in seg.objects:
        for face in obj.faces:
            if face.outline is not None and len(face.outline.corners_2d) >= 3:
                c = face.outline.corners_m
                c = np.vstack([c, c[:1]])
                if np.all(c[:, 2] > 0):
                    u, v = project(c, intr)
                    ax.plot(u, v, "-", lw=1.0, color="white", alpha=0.7)
            for tr in face.translations:
                _draw_translation(ax, tr, lambda p: project(p, intr))
    return _save(fig, path)


def _draw_translation(ax, tr, proj) -> None:
    p = np.asarray(tr.path_m, np.float64).reshape(-1, 3)
    if not len(p):
        return
    col = "#00c853" if tr.is_line else "#d500f9"
    x, y = proj(p)
    ax.plot(x, y, "o", ms=2.5, color=col)
    if tr.is_line and tr.length_m > 0:
        ends = tr.point_m + np.outer([-tr.length_m / 2, tr.length_m / 2], tr.direction)
        x, y = proj(ends)
        ax.annotate("", xy=(x[1], y[1]), xytext=(x[0], y[0]),
                    arrowprops=dict(arrowstyle="<->", color=col, lw=1.5))


def _cloud_figure(out: Path, points: np.ndarray, seg, intr) -> Path:
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    fig = _figure(800, 600)
    ax = fig.add_axes((0.08, 0.08, 0.9, 0.88))
    use_img = intr is not None or (len(p) and np.all(p[:, 2] > 0))

    def proj(q):
        q = np.asarray(q, np.float64).reshape(-1, 3)
        if intr is not None:
            return project(q, intr)
        if use_img:
            return q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
        return q[:, 0], q[:, 1]

    step = max(1, len(p) // 60000)
    if len(p):
        x, y = proj(p[::step])
        ax.plot(x, y, ",", color="0.75")
    pal = _palette() / 255.0
    for obj in seg.objects:
        for face in obj.faces:
            q = np.asarray(face.points_m)[:: max(1, len(face.points_m) // 20000)]
            x, y = proj(q)
            ax.plot(x, y, ".", ms=1.0, color=pal[face.id % len(pal)])
            for tr in face.translations:
                _draw_translation(ax, tr, proj)
        for cs in obj.curved:
            q = np.asarray(cs.points_m)[:: max(1, len(cs.points_m) // 20000)]
            x, y = proj(q)
            ax.plot(x, y, ".", ms=1.0, color=pal[cs.id % len(pal)])
    ax.set_aspect("equal")
    if use_img:
        ax.invert_yaxis()
    ax.set_title("segments (points projected on the image plane)")
    ax.set_xlabel("u [px]" if intr is not None else "x / z")
    ax.set_ylabel("v [px]" if intr is not None else "y / z")
    return _save(fig, out / "cloud.png")


# ----------------------------------------------------------------------------- face figures
def _face_figure(path: Path, face, object_id: int) -> Path:
    from .fep import to_plane
    o = face.outline
    fig = _figure(1100, 480)
    ax1 = fig.add_axes((0.06, 0.12, 0.44, 0.78))
    ax2 = fig.add_axes((0.56, 0.06, 0.42, 0.88))
    fep = o.fep
    r_mm = np.asarray(fep.radius_m) * 1000.0
    th = np.asarray(fep.theta_deg)
    ax1.plot(th, r_mm, "-", color="0.2", lw=1.2, label="r(θ) to the hull")
    for arr, mk, col, lab in ((fep.minima_deg, "v", "tab:blue", "minima (side midpoints)"),
                              (fep.maxima_deg, "^", "tab:red", "maxima (corners)")):
        if len(arr):
            ax1.plot(arr, np.interp(arr, th, r_mm, period=360.0), mk, color=col, ms=8, label=lab)
    if len(o.corners_2d):
        ca = np.mod(np.rad2deg(np.arctan2(o.corners_2d[:, 1], o.corners_2d[:, 0])), 360)
        for a in ca:
            ax1.axvline(a, color="tab:red", lw=0.6, ls=":")
    ax1.set_xlim(0, 360)
    ax1.set_xticks(np.arange(0, 361, 45))
    ax1.set_xlabel("θ [deg] (plane frame)")
    ax1.set_ylabel("distance to edge r [mm]")
    ax1.set_title(f"FEP of face {face.id} (object {object_id}): "
                  f"{len(o.corners_2d)} corners, std(r)/mean = {fep.radius_rel_std:.3f}",
                  fontsize=10)
    ax1.legend(loc="lower right", fontsize=8)
    ax1.grid(alpha=0.3)

    p2 = to_plane(face.points_m, o.origin_m, o.axes) * 1000.0
    step = max(1, len(p2) // 6000)
    ax2.plot(p2[::step, 0], p2[::step, 1], ".", ms=1.5, color="0.7")
    hull = np.vstack([o.hull_2d, o.hull_2d[:1]]) * 1000.0
    ax2.plot(hull[:, 0], hull[:, 1], "-", color="0.4", lw=0.8, label="convex hull")
    ext = float(np.abs(hull).max()) * 1.15
    if len(o.corners_2d) >= 3:
        c = np.vstack([o.corners_2d, o.corners_2d[:1]]) * 1000.0
        ax2.plot(c[:, 0], c[:, 1], "-", color="tab:red", lw=1.6, label="sides (line fits)")
        ax2.plot(c[:-1, 0], c[:-1, 1], "o", color="tab:red", ms=4)
        for i in range(len(o.corners_2d)):
            mid = 0.5 * (c[i] + c[i + 1])
            ax2.text(mid[0] * 1.08, mid[1] * 1.08, f"{o.side_lengths_m[i] * 1000:.0f}",
                     fontsize=8, ha="center", va="center", color="tab:red")
            ax2.text(c[i, 0] * 1.1, c[i, 1] * 1.1, f"{o.angles_deg[i]:.1f}°", fontsize=8,
                     ha="center", va="center", color="0.1")
    for k, a in enumerate(np.asarray(o.reflection_axes_deg, np.float64)):
        d = np.array([np.cos(np.deg2rad(a)), np.sin(np.deg2rad(a))]) * ext
        ax2.plot([-d[0], d[0]], [-d[1], d[1]], "--", color="tab:blue", lw=1.0,
                 label="reflection axes (PRST)" if k == 0 else None)
    if o.prst_scores.get("continuous"):
        circ = np.linspace(0, 2 * np.pi, 100)
        rr = float(np.mean(o.fep.radius_m)) * 1000.0
        ax2.plot(rr * np.cos(circ), rr * np.sin(circ), "--", color="tab:blue", lw=1.0,
                 label="every axis (continuous symmetry)")
    first = True
    for tr in face.translations:
        q = to_plane(np.asarray(tr.path_m), o.origin_m, o.axes) * 1000.0
        col = "#00c853" if tr.is_line else "#d500f9"
        ax2.plot(q[:, 0], q[:, 1], "o-", ms=3, lw=0.8, color=col,
                 label="FIO paths (green: ℝ)" if first else None)
        first = False
    ax2.plot([0], [0], "+", color="k", ms=10)
    ax2.set_xlim(-ext, ext)
    ax2.set_ylim(-ext, ext)
    ax2.set_aspect("equal")
    ax2.set_xlabel("u [mm]")
    ax2.set_ylabel("v [mm]")
    ax2.legend(loc="upper right", fontsize=7)
    ax2.set_title("outline (sides mm, angles deg), reflection axes, translations", fontsize=10)
    return _save(fig, path)
