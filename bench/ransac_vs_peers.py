"""Efficient RANSAC against its peers, on the same clouds, in one run, on one core.

Peers: Open3D ``PointCloud.segment_plane`` (looped with inlier removal for several
planes; Open3D has no cylinders or spheres) and pyransac3d 0.7 (``Plane``,
``Cylinder``, ``Sphere``; pure-Python iterations over numpy).  Each case runs
``--runs`` times (seeds 0, 1, ...); the table shows the median wall and CPU
(process) time, the ratios of the peer's times to ours (judge by CPU: the machine
may be shared), and the median parameter error against the synthesizer's ground
truth (real clouds: what was found).

Configuration: ours at its defaults (``RansacParams()``: epsilon from the noise model and
the cloud's own residual, clouds over 60k points, and those of 4167-60k points whose voxel
blocks' measured noise is at least 0.75 x the noise model's, detected on voxel means with
voxel-block normals (``shape_voxels=60``), then labelled and refitted on every point),
normals estimated inside the timed call; Open3D ``segment_plane`` with our
epsilon as ``distance_threshold``, ``ransac_n=3``, ``num_iterations=1000`` (its default
probability 0.99999999), looped with inlier removal until a plane has < 250 inliers;
pyransac3d with our epsilon as ``thresh`` and ``maxIteration=1000`` (its default).

Usage::

    .venv/bin/python bench/ransac_vs_peers.py [--runs 3] [--quick] [--cut-out-only]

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

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)  # our connected components and morphology on one thread too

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
def ours_planes(pts, seed, min_points, max_points=60_000, merge=False, normal_method="knn"):
    det = detect_shapes(pts, params=RansacParams(kinds=("plane",), seed=seed, min_points=min_points,
                                                 max_points=max_points, normal_method=normal_method))
    shapes = det.shapes
    if merge:  # segment_cloud's merge of nearly parallel adjacent strips (bent faces)
        from perception.cloud import merge_planes
        shapes = merge_planes(shapes, np.asarray(pts, float), det.params.epsilon_m, det.params.beta_m)
    return [(s.params[:3], s.params[3]) for s in shapes], det.params.epsilon_m


def open3d_planes(pts, seed, eps_m, min_points, max_planes=20):
    import open3d as o3d
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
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
CPU_MS: dict = {}


def median_time(fn, runs, key=None):
    """Median wall time (ms) of ``runs`` calls ``fn(seed)``; the CPU time goes to ``CPU_MS[key]``."""
    ts, cs, outs = [], [], []
    for r in range(runs):
        t, c = time.perf_counter(), time.process_time()
        outs.append(fn(r))
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    if key is not None:
        CPU_MS[key] = float(np.median(cs)) * 1e3
    return float(np.median(ts)) * 1e3, outs


def sweep(n_scenes: int, seed0: int = 100):
    """Random synthesized scenes (1-2 objects, 0.7-1.5 m, Kinect noise): every true shape with
    >= 500 measured points (valid depth pixels) found? and its parameter errors."""
    from perception.cloud import segment_cloud
    from perception.synth import random_scene
    stats = {"plane": [], "cyl_r": [], "cyl_axis": [], "sph_r": [], "missed": [], "n": 0, "ms": []}
    for k in range(n_scenes):
        scan = random_scene(seed0 + k, n_objects=1 + k % 2, distance_m=(0.7, 1.5))
        pts = cloud_from_depth(scan.depth_m, scan.intrinsics).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        t = time.perf_counter()
        seg = segment_cloud(pts, params={"seed": k})
        stats["ms"].append((time.perf_counter() - t) * 1e3)
        faces = [f for o in seg.objects for f in o.faces] + ([] if seg.support is None else [seg.support])
        normals = [f.normal if hasattr(f, "plane") else f.normal for f in faces]
        cyls = [c.cylinder for o in seg.objects for c in o.curved if c.cylinder is not None]
        sphs = [c.sphere for o in seg.objects for c in o.curved if c.sphere is not None]
        valid = np.isfinite(scan.depth_m)
        ids, cnt = np.unique(scan.face_ids[valid], return_counts=True)
        measured = dict(zip(ids.tolist(), cnt.tolist()))  # measured points per true face
        sup = scan.truth["support"]
        truths = [("plane", np.array(sup["normal"]), measured.get(sup["face_id"], 0), None)]
        for o in scan.truth["objects"]:
            for f in o["faces"]:
                px = measured.get(f["id"], 0)
                if f.get("concept") == "cylinder_side":
                    truths.append(("cylinder", f, px, o))
                elif o["kind"] == "sphere":
                    truths.append(("sphere", f, px, o))
                elif f.get("normal") is not None:
                    truths.append(("plane", np.array(f["normal"]), px, o))
        for kind, t_, px, o in truths:
            if px < 500:
                continue
            stats["n"] += 1
            if kind == "plane":
                errs = [angle_deg(n, t_) for n in normals]
                if not errs or min(errs) > 5:
                    stats["missed"].append(f"scene {seed0 + k}: plane {px} px")
                else:
                    stats["plane"].append(min(errs))
            elif kind == "cylinder":
                r = t_["radius_m"]
                c = [c for c in cyls if angle_deg(c.axis, t_["axis"]) < 10 and abs(c.radius_m - r) < 0.3 * r]
                if not c:
                    stats["missed"].append(f"scene {seed0 + k}: cylinder r={r:.3f} {px} px")
                else:
                    c = min(c, key=lambda c: abs(c.radius_m - r))
                    stats["cyl_r"].append(abs(c.radius_m - r) / r * 100)
                    stats["cyl_axis"].append(angle_deg(c.axis, t_["axis"]))
            else:
                r = o["dimensions_m"][0]
                c = [c for c in sphs if abs(c.radius_m - r) < 0.3 * r]
                if not c:
                    stats["missed"].append(f"scene {seed0 + k}: sphere r={r:.3f} {px} px")
                else:
                    stats["sph_r"].append(min(abs(c.radius_m - r) / r * 100 for c in c))
    return stats


#: Unorganized real scans and what they show (../shared/data/real/SOURCES.md; a box
#: counts as right when read as box or cube).
REAL_CLOUDS = (("pyransac3d/caixa.ply", "box"), ("pyransac3d/caixa3.ply", "box"),
               ("pyransac3d/caixa5.ply", "box"), ("pyransac3d/caixa6.ply", "cylinder"),
               ("pyransac3d/caixa7.ply", "cylinder"), ("pyransac3d/caixa8.ply", "box"),
               ("pcl/milk.pcd", "box"), ("pcl/milk_color.pcd", "box"))


#: The RansacParams settings of the real-scan seed table: the default first.
REAL_SETTINGS = (("default", {}), ("shape_voxels=60", {"shape_voxels": 60}))


def real_seed_table(n_seeds: int, settings=REAL_SETTINGS,
                    permute: int | None = None):
    """``wreath classify`` on every unorganized real scan with RANSAC seeds 0..n_seeds-1, per
    setting: how often the largest object gets the concept the scan shows.  One seed's
    answer is one draw: on the noisy RealSense scans it changes with the seed.  With
    ``permute``, every scan's rows are shuffled first (that seed): the same scans, so
    the same answers unless the path depends on the point order."""
    import dataclasses
    from bayes.engine import Engine, result_to_dict
    from perception.io import load_scan
    scans = [(rel, truth, load_scan(REAL / rel)) for rel, truth in REAL_CLOUDS if (REAL / rel).exists()]
    if not scans:
        return
    if permute is not None:
        def shuffled(scan):
            perm = np.random.default_rng(permute).permutation(len(scan.points_m))
            return dataclasses.replace(scan, **{f: getattr(scan, f)[perm] for f in ("points_m", "normals", "colors")
                                                if getattr(scan, f) is not None})
        scans = [(rel, truth, shuffled(scan)) for rel, truth, scan in scans]
    print(f"\nReal scans over RANSAC seeds 0..{n_seeds - 1} (wreath classify; * = the concept the scan shows)"
          + ("" if permute is None else f"; rows shuffled with seed {permute}"))
    totals = {}
    for label, extra in settings:
        engines = [Engine(params={"perception": {"ransac": dict(extra, seed=s)}}) for s in range(n_seeds)]
        right_all = 0
        for rel, truth, scan in scans:
            answers, right = [], 0
            for eng in engines:
                objs = result_to_dict(eng.classify(scan))["objects"]
                if not objs:
                    answers.append("none")
                    continue
                o = max(objs, key=lambda o: float(np.prod(o["dimensions_m"])))  # the largest object
                ok = o["concept"] in (("box", "cube") if truth == "box" else (truth,))
                right += ok
                # "unknown" (no hypothesis fits) is a wrong answer; its MAP's probability shown
                prob = o["probabilities"].get(o["concept"], o["probabilities"].get(o.get("map_concept"), 0.0))
                answers.append(f"{o['concept']} {prob:.2f}" + ("*" if ok else ""))
            right_all += right
            print(f"  {label:16s} {Path(rel).name:16s} ({truth:8s}) {right}/{n_seeds}: " + ", ".join(answers))
        totals[label] = right_all
    print("  right answers: " + "; ".join(f"{k} {v}/{len(scans) * n_seeds}" for k, v in totals.items()))


def fmt_row(cols, widths):
    return " | ".join(str(c).ljust(w) for c, w in zip(cols, widths))


def print_sweep(n):
    st = sweep(n)
    print(f"\nAccuracy sweep: {n} random synthesized scenes (1-2 objects, 0.7-1.5 m, Kinect noise), "
          f"{st['n']} true shapes with >= 500 measured points; median segment_cloud {np.median(st['ms']):.0f} ms")
    for key, label, unit in (("plane", "plane normal", "deg"), ("cyl_r", "cylinder radius", "%"),
                             ("cyl_axis", "cylinder axis", "deg"), ("sph_r", "sphere radius", "%")):
        v = np.asarray(st[key])
        if len(v):
            print(f"  {label:16s} n={len(v):3d}  median {np.median(v):.3f} {unit}  "
                  f"95th pct {np.percentile(v, 95):.3f} {unit}  max {v.max():.3f} {unit}")
    print(f"  found {st['n'] - len(st['missed'])}/{st['n']}" +
          ("" if not st["missed"] else "; missed: " + "; ".join(st["missed"])))


def print_table(rows, head, runs):
    widths = [max(len(str(r[i])) for r in rows + [head]) for i in range(len(head))]
    print(fmt_row(head, widths))
    print("-+-".join("-" * w for w in widths))
    for r in rows:
        print(fmt_row(r, widths))
    print(f"\n(one core: OMP/BLAS/OpenCV threads = 1; median of {runs} runs, seeds 0..{runs - 1}; "
          f"pyransac3d planes and in-scene fits 1 run; 'cpu ms' = process time, less sensitive to a "
          f"loaded machine; 'peer/ours cpu' is the ratio to judge speed by)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="fewer cases (smoke test)")
    ap.add_argument("--sweep", type=int, default=20, help="random synthesized scenes for the accuracy sweep")
    ap.add_argument("--sweep-only", action="store_true", help="only the accuracy sweep")
    ap.add_argument("--real-seeds", type=int, default=0,
                    help="also classify the unorganized real scans with this many RANSAC seeds, "
                         "default against shape_voxels=60")
    ap.add_argument("--real-only", action="store_true", help="only the real-scan seed table")
    ap.add_argument("--real-permute", type=int, default=None,
                    help="shuffle the real scans' rows with this seed first (point-order robustness)")
    ap.add_argument("--real-default-only", action="store_true",
                    help="the real-scan seed table for the default setting only")
    ap.add_argument("--cut-out-only", action="store_true",
                    help="only the cut-out cylinder and sphere rows against pyransac3d (no sweep)")
    args = ap.parse_args(argv)
    if args.real_only:
        settings = REAL_SETTINGS[:1] if args.real_default_only else REAL_SETTINGS
        return real_seed_table(args.real_seeds or 5, settings, args.real_permute)
    if args.sweep_only:
        return print_sweep(args.sweep)
    # warm-up: imports and first-call costs stay out of the timings
    warm, _ = synth_cloud([SynthObject("cube", (0.2,))], 1.0)
    detect_shapes(warm[:20000])
    import open3d  # noqa: F401
    import pyransac3d  # noqa: F401
    runs = args.runs
    rows = []
    head = ["case", "method", "median ms", "cpu ms", "peer/ours wall", "peer/ours cpu", "result", "error"]
    first_key = {}  # the first row of a case is ours: the CPU ratio's reference

    def add(case, method, ms, key, ratio, result, error):
        ref = first_key.setdefault(case, key)
        cpu = CPU_MS.get(key, float("nan"))
        cpu_ratio = "-" if ratio == "-" else f"{cpu / CPU_MS.get(ref, float('nan')):.2f}"
        rows.append([case, method, f"{ms:.0f}", f"{cpu:.0f}", ratio, cpu_ratio, result, error])

    # ---- multi-plane extraction
    plane_cases = [("synth box on table, 1.0 m", [SynthObject("box", (0.3, 0.2, 0.1))], 1.0),
                   ("synth cube on table, 1.4 m", [SynthObject("cube", (0.2,))], 1.4)]
    if args.quick:
        plane_cases = plane_cases[:1]
    if args.cut_out_only:
        plane_cases = []
    for name, objs, dist in plane_cases:
        pts, truth = synth_cloud(objs, dist)
        tp = truth_planes(truth)
        min_pts = 250
        t_ours, res = median_time(lambda r: ours_planes(pts, r, min_pts), runs, name + "ours")
        t_25, res_25 = median_time(lambda r: ours_planes(pts, r, min_pts, 25_000), runs, name + "ours25")
        t_gr, res_gr = median_time(lambda r: ours_planes(pts, r, min_pts, normal_method="grid"), runs,
                                   name + "oursgrid")
        eps = res[0][1]
        t_o3d, res_o3d = median_time(lambda r: open3d_planes(pts, r, eps, min_pts), runs, name + "o3d")
        t_py, res_py = median_time(lambda r: pyrsc_planes(pts, r, eps, min_pts), 1, name + "py")
        for meth, key, t, outs in (("ours (planes)", "ours", t_ours, [o[0] for o in res]),
                                   ("ours (planes, max_points=25k)", "ours25", t_25, [o[0] for o in res_25]),
                                   ("ours (planes, grid normals)", "oursgrid", t_gr, [o[0] for o in res_gr]),
                                   ("open3d segment_plane loop", "o3d", t_o3d, res_o3d),
                                   ("pyransac3d Plane loop (1 run)", "py", t_py, res_py)):
            m = [match_planes(o, tp) for o in outs]
            err = np.median([np.median(e) if e else np.nan for e, _, _ in m])
            spur = int(np.median([s for _, s, _ in m]))
            miss = int(np.median([x for _, _, x in m]))
            add(f"{name} ({len(pts)} pts, {len(tp)} true planes)", meth, t, name + key,
                "1.0" if key == "ours" else f"{t / t_ours:.2f}",
                f"{int(np.median([len(o) for o in outs]))} planes, {spur} spurious, {miss} missed",
                f"normal {err:.2f} deg")

    # ---- real multi-plane: the printer box (3 faces visible)
    path = REAL / "pyransac3d" / "caixa.ply"
    if path.exists() and not args.cut_out_only:
        from perception.io import load_scan
        pts = load_scan(path).points_m.reshape(-1, 3)
        t_ours, res = median_time(lambda r: ours_planes(pts, r, 250, merge=True), runs, "caixa-ours")
        eps = res[0][1]
        t_o3d, res_o3d = median_time(lambda r: open3d_planes(pts, r, eps, 250), runs, "caixa-o3d")

        def describe(planes):
            big = planes[:3]
            dih = [angle_deg(big[i][0], big[j][0]) for i in range(len(big)) for j in range(i + 1, len(big))]
            return f"{len(planes)} planes; first 3 dihedrals " + ", ".join(f"{d:.0f}" for d in dih)
        case = f"real caixa.ply ({len(pts)} pts, 3 faces)"
        add(case, "ours (planes + strip merge)", t_ours, "caixa-ours", "1.0", describe(res[0][0]), "-")
        add(case, "open3d segment_plane loop", t_o3d, "caixa-o3d", f"{t_o3d / t_ours:.1f}",
            describe(res_o3d[0]), "-")

    # ---- real curved: the pyransac3d tub (caixa6) and the PCL mug scene
    tub = REAL / "pyransac3d" / "caixa6.ply"
    if tub.exists() and not (args.quick or args.cut_out_only):
        import pyransac3d as pyrsc
        from perception.cloud import segment_cloud
        from perception.io import load_scan
        pts = load_scan(tub).points_m.reshape(-1, 3)

        def ours_tub(r):
            seg = segment_cloud(pts, params={"seed": r})
            c = [c.cylinder for o in seg.objects for c in o.curved if c.cylinder is not None]
            return max(c, key=lambda c: c.n_points) if c else None
        t_ours, res = median_time(ours_tub, runs, "tub-ours")
        eps = detect_shapes(pts[:2000]).params.epsilon_m

        def py_tub(r):
            random.seed(r)
            np.random.seed(r)
            c, a, rad, inl = pyrsc.Cylinder().fit(pts, thresh=eps, maxIteration=1000)
            return float(rad), len(inl)
        t_py, res_py = median_time(py_tub, runs, "tub-py")
        found = [c for c in res if c is not None]
        case = f"real caixa6.ply tub ({len(pts)} pts, ~0.13 m wide)"
        add(case, "ours (segment_cloud)", t_ours, "tub-ours", "1.0",
            f"{len(found)}/{runs} cylinder", "r " + ", ".join(f"{c.radius_m * 1e3:.0f}" for c in found)
            + " mm; pts " + ", ".join(str(c.n_points) for c in found))
        add(case, "pyransac3d Cylinder (1000 it)", t_py, "tub-py", f"{t_py / t_ours:.1f}", "1 shape",
            "r " + ", ".join(f"{x * 1e3:.0f}" for x, _ in res_py) + " mm; pts "
            + ", ".join(str(n) for _, n in res_py))
    mug = REAL / "pcl" / "table_scene_mug_stereo_textured.pcd"
    if mug.exists() and not (args.quick or args.cut_out_only):
        from perception.io import load_scan
        org = load_scan(mug).points_m

        def ours_mug(r):
            det = detect_shapes(org, params=RansacParams(seed=r))
            c = [s for s in det.shapes if s.kind == "cylinder"]
            return max(c, key=lambda s: s.n_points) if c else None
        t_ours, res = median_time(ours_mug, runs, "mug-ours")
        found = [c for c in res if c is not None]
        add(f"real PCL mug scene, organized ({int(np.isfinite(org[..., 2]).sum())} finite pts)",
            "ours (detect_shapes, all kinds)", t_ours, "mug-ours", "-", f"{len(found)}/{runs} cylinder",
            "r " + ", ".join(f"{c.params[6] * 1e3:.1f}" for c in found) + " mm, h "
            + ", ".join(f"{c.height_m * 1e3:.0f}" for c in found) + " mm")

    # ---- cylinder and sphere (cut-out objects) against pyransac3d
    import pyransac3d as pyrsc
    curved = [("synth cylinder r=60 mm, 1.0 m (cut out)", [SynthObject("cylinder", (0.06, 0.2))], 1.0, "cylinder", True),
              ("synth sphere r=100 mm, 1.0 m (cut out)", [SynthObject("sphere", (0.1,))], 1.0, "sphere", True),
              ("synth cylinder r=60 mm on table, 1.0 m", [SynthObject("cylinder", (0.06, 0.2))], 1.0, "cylinder", False),
              ("synth sphere r=100 mm on table, 1.0 m", [SynthObject("sphere", (0.1,))], 1.0, "sphere", False)]
    if args.quick or args.cut_out_only:
        curved = curved[:2]
    for name, objs, dist, kind, cut in curved:
        pts, truth = synth_cloud(objs, dist, cut_out=cut)
        obj = truth["objects"][0]
        r_true = obj["dimensions_m"][0]
        side = [f for f in obj["faces"] if f["concept"] in ("cylinder_side",)]
        axis_true = np.array(side[0]["axis"]) if side else None
        t_ours, res = median_time(lambda r: ours_best(pts, r, kind), runs, name + "ours")
        eps = res[0][1]

        def py_fit(r):
            random.seed(r)
            np.random.seed(r)
            if kind == "cylinder":
                c, a, rad, inl = pyrsc.Cylinder().fit(pts, thresh=eps, maxIteration=1000)
                return np.asarray(a, float), float(rad)
            c, rad, inl = pyrsc.Sphere().fit(pts, thresh=eps, maxIteration=1000)
            return None, float(rad)
        t_py, res_py = median_time(py_fit, runs if cut else 1, name + "py")  # in-scene: minutes a run
        ours_r = [s.params[6] if kind == "cylinder" else s.params[3] for s, _ in res if s is not None]
        ours_err = np.median([abs(x - r_true) / r_true * 100 for x in ours_r]) if ours_r else float("nan")
        py_err = np.median([abs(x - r_true) / r_true * 100 for _, x in res_py])
        e_ours, e_py = f"radius {ours_err:.2f} %", f"radius {py_err:.1f} %"
        if kind == "cylinder":
            ax_o = np.median([angle_deg(s.params[:3], axis_true) for s, _ in res if s is not None])
            ax_p = np.median([angle_deg(a, axis_true) for a, _ in res_py])
            e_ours += f", axis {ax_o:.2f} deg"
            e_py += f", axis {ax_p:.1f} deg"
        add(f"{name} ({len(pts)} pts)", "ours (all kinds)", t_ours, name + "ours", "1.0",
            f"{len(ours_r)}/{runs} found", e_ours)
        add(f"{name} ({len(pts)} pts)", f"pyransac3d {kind.capitalize()} (1000 it{'' if cut else ', 1 run'})",
            t_py, name + "py",
            f"{t_py / t_ours:.1f}", "1 shape", e_py)

    # ---- 300k points on one core
    if args.cut_out_only:
        return print_table(rows, head, runs)
    from tests.test_ransac import cylinder_patch, plane_patch, sphere_cap  # generated clouds
    rng = np.random.default_rng(0)
    big = np.concatenate([plane_patch(rng, [0, 0.25, 1.3], [0, -0.6, -0.8], (0.5, 0.4), 240_000),
                          cylinder_patch(rng, [0.25, 0.0, 1.0], [0, 1, 0.3], 0.05, 0.2, 30_000),
                          sphere_cap(rng, [-0.25, 0.0, 1.0], 0.08, 30_000)])
    t_all, res = median_time(lambda r: detect_shapes(big, params=RansacParams(seed=r)), runs, "big")
    kinds = sorted(s.kind for s in res[0].shapes)
    nrm = res[0].normals
    t_given, _ = median_time(lambda r: detect_shapes(big, normals=nrm, params=RansacParams(seed=r)), runs,
                             "big-n")
    tm = res[0].timings_ms
    case = f"generated plane+cylinder+sphere ({len(big)} pts)"
    add(case, "ours, PCA normals included", t_all, "big", "-", ",".join(kinds),
        f"normals {tm.get('normals', 0):.0f} ms, ransac {tm.get('ransac', 0):.0f} ms")
    add(case, "ours, normals given", t_given, "big-n", "-", ",".join(kinds), "target <= 1500 ms")

    print_table(rows, head, runs)

    if args.sweep:
        print_sweep(args.sweep)
    if args.real_seeds:
        real_seed_table(args.real_seeds)
    print(f"\nreproduce: .venv/bin/python bench/ransac_vs_peers.py --runs {runs} --sweep {args.sweep}"
          + (f" --real-seeds {args.real_seeds}" if args.real_seeds else ""))


if __name__ == "__main__":
    main()
