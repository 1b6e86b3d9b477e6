"""Pictures of segmented point clouds (the paper's Fig. 12, bottom): points coloured by shape.

matplotlib is imported only inside :func:`cloud_figure` (with the Agg backend),
so importing this module costs nothing.

Examples
--------
>>> import numpy as np, tempfile, os
>>> from perception.cloud_figures import cloud_figure
>>> pts = np.random.default_rng(0).uniform(-0.2, 0.2, (500, 3)) + [0, 0, 1]
>>> path = os.path.join(tempfile.mkdtemp(), "cloud.png")
>>> cloud_figure(pts, np.arange(500) % 3 - 1, path)
>>> os.path.getsize(path) > 0
True
"""
from __future__ import annotations

import numpy as np

__all__ = ["cloud_figure"]


def cloud_figure(points, labels, path, kinds=None, title: str | None = None,
                 max_points: int = 200_000, seed: int = 0) -> None:
    """Write a PNG of a cloud seen from the sensor, each shape in its own colour.

    Parameters
    ----------
    points : array (N, 3)
        Points, metres, sensor at the origin (NaN rows are skipped).
    labels : array (N,) of int
        Shape index per point, -1 (or any negative) for none (drawn light grey).
    path : str or Path
        Output PNG.
    kinds : sequence of str, optional
        Kind of each shape index ("plane", "cylinder", ...) for the legend.
    title : str, optional
    max_points : int
        At most this many points are drawn (a random subset, fixed ``seed``).
    """
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lab = np.asarray(labels).reshape(-1)
    ok = np.all(np.isfinite(p), axis=1)
    p, lab = p[ok], lab[ok]
    if len(p) > max_points:
        pick = np.random.default_rng(seed).choice(len(p), max_points, replace=False)
        p, lab = p[pick], lab[pick]
    # view from the sensor along the cloud's median direction, image-like (y down)
    fig, ax = plt.subplots(figsize=(8, 6), dpi=110)
    if len(p):
        d = np.median(p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12), axis=0)
        d /= max(np.linalg.norm(d), 1e-12)
        helper = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(helper, d)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        z = p @ d
        z = np.where(np.abs(z) < 1e-9, 1e-9, z)
        u, v = (p @ e1) / z, (p @ e2) / z
        # orient like a camera image: x right, y down in the camera frame
        if e1 @ [1.0, 0.0, 0.0] < 0:
            u = -u
        if e2 @ [0.0, 1.0, 0.0] < 0:
            v = -v
        none = lab < 0
        size = float(np.clip(30_000 / max(len(p), 1), 0.3, 4.0))  # dense clouds, small dots
        ax.scatter(u[none], v[none], s=size * 0.6, c="0.82", linewidths=0, rasterized=True)
        cmap = plt.get_cmap("tab10" if len(np.unique(lab[~none])) <= 10 else "tab20")
        for k in np.unique(lab[~none]):
            m = lab == k
            name = f"{k}"
            if kinds is not None and 0 <= k < len(kinds):
                name = f"{k}: {kinds[k]}"
            ax.scatter(u[m], v[m], s=size, color=cmap(int(k) % cmap.N), linewidths=0, label=name,
                       rasterized=True)
        if (~none).any() and len(np.unique(lab[~none])) <= 20:
            ax.legend(markerscale=max(2.0, 6.0 / size ** 0.5), fontsize=7, loc="upper right", framealpha=0.7)
        ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel("x / z")
    ax.set_ylabel("y / z")
    ax.set_title(title or f"{int((lab >= 0).sum())} of {len(lab)} points on "
                          f"{len(np.unique(lab[lab >= 0]))} shapes")
    fig.tight_layout()
    fig.savefig(str(path))
    plt.close(fig)
