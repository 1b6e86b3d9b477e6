"""Efficient RANSAC against its peers, on the same clouds, in one run, on one core.

Peers: Open3D ``PointCloud.segment_plane`` (looped with inlier removal for several
planes; Open3D has no cylinders or spheres) and pyransac3d 0.7 (``Plane``,
``Cylinder``, ``Sphere``; pure-Python iterations over numpy).  Each case runs
``--runs`` times (seeds 0, 1, ...); the table shows the median wall time, the
ratio of the peer's time to ours, and the median parameter error against the
synthesizer's ground truth (real clouds: what was found).

Usage::

    .venv/bin/python bench/ransac_vs_peers.py [--runs 3] [--quick]

Needs the ``bench`` extra (``pip install -e '.[bench]'``); Open3D 0.20 imports
only with Debian's ``libusb-1.0-0`` installed (``apt-get install libusb-1.0-0``).
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core for everyone

import argparse  # noqa: E402
import math  # noqa: E402
import random  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
REAL = ROOT.parent / "shared" / "data" / "real"

from perception.camera import cloud_from_depth  # noqa: E402
from perception.ransac import RansacParams, detect_shapes  # noqa: E402
from perception.synth import SynthObject, render_scene  # noqa: E402


def angle_deg(a, b) -> float:
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


def synth_cloud(objects, distance_m, seed=0, cut_out=False, azimuth_deg=30.0):
    scan = render_scene(objects, distance_m=distance_m, azimuth_deg=azimuth_deg, noise="kinect", seed=seed)
    pts = cloud_from_depth(scan.depth_m, scan.intrinsics)
    if cut_out:
        pts = np.where((scan.object_ids >= 0)[..., None] & (scan.object_ids < len(objects))[..., None],
                       pts, np.nan)
    pts = pts.reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)], scan.truth


def truth_planes(truth, min_px=500):
    out = [(np.array(truth["support"]["normal"]), truth["support"]["offset_m"])] if truth.get("support") else []
    for o in truth["objects"]:
        for f in o["faces"]:
            if f.get("normal") is not None and f["pixels"] >= min_px:
                out.append((np.array(f["normal"]), f["offset_m"]))
    return out


def match_planes(found, truth, max_deg=5.0, max_off_m=0.02):
    """(normal errors of matched truth planes, spurious count, missed count)."""
    used, errs = set(), []
    for n_t, d_t in truth:
        best, best_e = None, None
        for k, (n, d) in enumerate(found):
            if k in used:
                continue
            s = 1.0 if n @ n_t >= 0 else -1.0
            e = angle_deg(n, n_t)
            if e <= max_deg and abs(s * d - d_t) <= max_off_m and (best_e is None or e < best_e):
                best, best_e = k, e
        if best is not None:
            used.add(best)
            errs.append(best_e)
    return errs, len(found) - len(used), len(truth) - len(errs)


# ----------------------------------------------------------------------------- methods
def ours_planes(pts, seed, min_points):
    det = detect_shapes(pts, params=RansacParams(kinds=("plane",), seed=seed, min_points=min_points))
    return [(s.params[:3], s.params[3]) for s in det.shapes], det.params.epsilon_m


def open3d_planes(pts, seed, eps_m, min_points, max_planes=20):
    import open3d as o3d
    o3d.utility.random.seed(seed)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    out = []
    while len(pcd.points) >= min_points and len(out) < max_planes:
        model, inl = pcd.segment_plane(distance_threshold=eps_m, ransac_n=3, num_iterations=1000)
        if len(inl) < min_points:
            break
        n = np.asarray(model[:3], float)
        ln = np.linalg.norm(n)
        out.append((n / ln, model[3] / ln))
        pcd = pcd.select_by_index(inl, invert=True)
    return out


def pyrsc_planes(pts, seed, eps_m, min_points, max_planes=20, iters=1000):
    import pyransac3d as pyrsc
    random.seed(seed)
    np.random.seed(seed)
    out, rest = [], pts
    while len(rest) >= min_points and len(out) < max_planes:
        eq, inl = pyrsc.Plane().fit(rest, thresh=eps_m, maxIteration=iters)
        if len(inl) < min_points:
            break
        n = np.asarray(eq[:3], float)
        ln = np.linalg.norm(n)
        out.append((n / ln, eq[3] / ln))
        keep = np.ones(len(rest), bool)
        keep[inl] = False
        rest = rest[keep]
    return out


def ours_best(pts, seed, kind):
    det = detect_shapes(pts, params=RansacParams(seed=seed))
    cands = [s for s in det.shapes if s.kind == kind]
    return (max(cands, key=lambda s: s.n_points) if cands else None), det.params.epsilon_m


# ----------------------------------------------------------------------------- runner
def median_time(fn, runs):
    ts, outs = [], []
    for r in range(runs):
        t = time.perf_counter()
        outs.append(fn(r))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)) * 1e3, outs


def fmt_row(cols, widths):
    return " | ".join(str(c).ljust(w) for c, w in zip(cols, widths))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="fewer cases (smoke test)")
    args = ap.parse_args(argv)
    runs = args.runs
    rows = []
    head = ["case", "method", "median ms", "peer/ours", "result", "error"]

    # ---- multi-plane extraction
    plane_cases = [("synth box on table, 1.0 m", [SynthObject("box", (0.3, 0.2, 0.1))], 1.0),
                   ("synth cube on table, 1.4 m", [SynthObject("cube", (0.2,))], 1.4)]
    if args.quick:
        plane_cases = plane_cases[:1]
    for name, objs, dist in plane_cases:
        pts, truth = synth_cloud(objs, dist)
        tp = truth_planes(truth)
        min_pts = 250
        t_ours, res = median_time(lambda r: ours_planes(pts, r, min_pts), runs)
        eps = res[0][1]
        t_o3d, res_o3d = median_time(lambda r: open3d_planes(pts, r, eps, min_pts), runs)
        t_py, res_py = median_time(lambda r: pyrsc_planes(pts, r, eps, min_pts), 1)
        for meth, t, outs in (("ours (planes)", t_ours, [o[0] for o in res]),
                              ("open3d segment_plane loop", t_o3d, res_o3d),
                              ("pyransac3d Plane loop (1 run)", t_py, res_py)):
            m = [match_planes(o, tp) for o in outs]
            err = np.median([np.median(e) if e else np.nan for e, _, _ in m])
            spur = int(np.median([s for _, s, _ in m]))
            miss = int(np.median([x for _, _, x in m]))
            rows.append([f"{name} ({len(pts)} pts, {len(tp)} true planes)", meth, f"{t:.0f}",
                         "1.0" if meth.startswith("ours") else f"{t / t_ours:.1f}",
                         f"{int(np.median([len(o) for o in outs]))} planes, {spur} spurious, {miss} missed",
                         f"normal {err:.2f} deg"])

    # ---- real multi-plane: the printer box (3 faces visible)
    path = REAL / "pyransac3d" / "caixa.ply"
    if path.exists():
        from perception.io import load_scan
        pts = load_scan(path).points_m.reshape(-1, 3)
        t_ours, res = median_time(lambda r: ours_planes(pts, r, 250), runs)
        eps = res[0][1]
        t_o3d, res_o3d = median_time(lambda r: open3d_planes(pts, r, eps, 250), runs)

        def describe(planes):
            big = planes[:3]
            dih = [angle_deg(big[i][0], big[j][0]) for i in range(len(big)) for j in range(i + 1, len(big))]
            return f"{len(planes)} planes; first 3 dihedrals " + ", ".join(f"{d:.0f}" for d in dih)
        rows.append([f"real caixa.ply ({len(pts)} pts, 3 faces)", "ours (planes)", f"{t_ours:.0f}", "1.0",
                     describe(res[0][0]), "-"])
        rows.append([f"real caixa.ply ({len(pts)} pts, 3 faces)", "open3d segment_plane loop", f"{t_o3d:.0f}",
                     f"{t_o3d / t_ours:.1f}", describe(res_o3d[0]), "-"])

    # ---- cylinder and sphere (cut-out objects) against pyransac3d
    import pyransac3d as pyrsc
    curved = [("synth cylinder r=60 mm, 1.0 m (cut out)", [SynthObject("cylinder", (0.06, 0.2))], 1.0, "cylinder"),
              ("synth sphere r=100 mm, 1.0 m (cut out)", [SynthObject("sphere", (0.1,))], 1.0, "sphere")]
    for name, objs, dist, kind in curved:
        pts, truth = synth_cloud(objs, dist, cut_out=True)
        obj = truth["objects"][0]
        r_true = obj["dimensions_m"][0]
        side = [f for f in obj["faces"] if f["concept"] in ("cylinder_side",)]
        axis_true = np.array(side[0]["axis"]) if side else None
        t_ours, res = median_time(lambda r: ours_best(pts, r, kind), runs)
        eps = res[0][1]

        def py_fit(r):
            random.seed(r)
            np.random.seed(r)
            if kind == "cylinder":
                c, a, rad, inl = pyrsc.Cylinder().fit(pts, thresh=eps, maxIteration=1000)
                return np.asarray(a, float), float(rad)
            c, rad, inl = pyrsc.Sphere().fit(pts, thresh=eps, maxIteration=1000)
            return None, float(rad)
        t_py, res_py = median_time(py_fit, runs)
        ours_r = [s.params[6] if kind == "cylinder" else s.params[3] for s, _ in res if s is not None]
        ours_err = np.median([abs(x - r_true) / r_true * 100 for x in ours_r]) if ours_r else float("nan")
        py_err = np.median([abs(x - r_true) / r_true * 100 for _, x in res_py])
        e_ours, e_py = f"radius {ours_err:.2f} %", f"radius {py_err:.1f} %"
        if kind == "cylinder":
            ax_o = np.median([angle_deg(s.params[:3], axis_true) for s, _ in res if s is not None])
            ax_p = np.median([angle_deg(a, axis_true) for a, _ in res_py])
            e_ours += f", axis {ax_o:.2f} deg"
            e_py += f", axis {ax_p:.1f} deg"
        rows.append([f"{name} ({len(pts)} pts)", "ours (all kinds)", f"{t_ours:.0f}", "1.0",
                     f"{len(ours_r)}/{runs} found", e_ours])
        rows.append([f"{name} ({len(pts)} pts)", f"pyransac3d {kind.capitalize()} (1000 it)", f"{t_py:.0f}",
                     f"{t_py / t_ours:.1f}", "1 shape", e_py])

    # ---- 300k points on one core
    from tests.test_ransac import cylinder_patch, plane_patch, sphere_cap  # generated clouds
    rng = np.random.default_rng(0)
    big = np.concatenate([plane_patch(rng, [0, 0.25, 1.3], [0, -0.6, -0.8], (0.5, 0.4), 240_000),
                          cylinder_patch(rng, [0.25, 0.0, 1.0], [0, 1, 0.3], 0.05, 0.2, 30_000),
                          sphere_cap(rng, [-0.25, 0.0, 1.0], 0.08, 30_000)])
    t_all, res = median_time(lambda r: detect_shapes(big, params=RansacParams(seed=r)), runs)
    kinds = sorted(s.kind for s in res[0].shapes)
    nrm = res[0].normals
    t_given, _ = median_time(lambda r: detect_shapes(big, normals=nrm, params=RansacParams(seed=r)), runs)
    tm = res[0].timings_ms
    rows.append([f"generated plane+cylinder+sphere ({len(big)} pts)", "ours, PCA normals included",
                 f"{t_all:.0f}", "-", ",".join(kinds),
                 f"normals {tm.get('normals', 0):.0f} ms, ransac {tm.get('ransac', 0):.0f} ms"])
    rows.append([f"generated plane+cylinder+sphere ({len(big)} pts)", "ours, normals given",
                 f"{t_given:.0f}", "-", ",".join(kinds), "target <= 1500 ms"])

    widths = [max(len(str(r[i])) for r in rows + [head]) for i in range(len(head))]
    print(fmt_row(head, widths))
    print("-+-".join("-" * w for w in widths))
    for r in rows:
        print(fmt_row(r, widths))
    print(f"\n(one core: OMP/BLAS threads = 1; median of {runs} runs, seeds 0..{runs - 1}; "
          f"pyransac3d planes 1 run; reproduce: .venv/bin/python bench/ransac_vs_peers.py --runs {runs})")


if __name__ == "__main__":
    main()
