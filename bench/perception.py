"""Benchmark of the depth-image perception: speed per stage and accuracy on random scenes.

Run from the repository root::

    .venv/bin/python bench/perception.py            # full: 20 timing runs, 100 + 50 + 100 + 100 scenes
    .venv/bin/python bench/perception.py --quick    # 5 runs, 20 + 10 + 10 + 10 scenes
    .venv/bin/python bench/perception.py --skip-speed --multi 200   # 200 two- and 200 three-object scenes
    .venv/bin/python bench/perception.py --only-scans --e2e   # stages on box, cylinder, 3 objects

Prints

1. per-stage median milliseconds (wall and this process's CPU time) of
   :func:`perception.segment.segment_depth` on a 640x480 Kinect-noise box scan, on
   one core (``cv2.setNumThreads(1)``), and in
   the same run Open3D's ``estimate_normals`` on the same points (time ratio and
   normal accuracy against the ray-cast truth) when ``open3d`` is importable;
2. on random single-object scenes (:func:`perception.synth.random_scene`, 0.7-1.5 m,
   Kinect noise and noise-free) and on two- and three-object scenes (Kinect noise,
   ``--multi N`` of each, seeds ``--seed0``+, default 1000): the
   fraction with the support, the number of objects and the number of faces
   right, and the face-normal errors; ``all*``: the same with the faces matched
   by pixels (:func:`faces_matched`) instead of counted on each side.

A truth face is *countable* when its measured pixels hold a disc of 5 px radius
(a strip at least 10 px wide) and at least 400 px: narrower faces lie entirely
inside the edge bands of their neighbours (3 edge steps plus the normal window on
each side) and no image-based segmentation can keep them apart.  Faces that are
not countable are neither required nor held against a result.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from common import speed_box, speed_scans, time_runs  # first: one core, the repository on sys.path

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from perception.edges import depth_edges, normal_edges  # noqa: E402
from perception.normals import estimate_normals  # noqa: E402
from perception.segment import segment_depth  # noqa: E402
from perception.synth import random_scene  # noqa: E402

COMMAND = "python bench/perception.py"


def countable(mask: np.ndarray, min_radius_px: float = 5.0, min_px: int = 400) -> bool:
    """A face (measured-pixel mask) wide and large enough to be segmented."""
    if mask.sum() < min_px:
        return False
    d = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
    return float(d.max()) >= min_radius_px


def _majority(labels: np.ndarray):
    """The most frequent non-negative label, or None when there is none."""
    ids, cnt = np.unique(labels[labels >= 0], return_counts=True)
    return int(ids[np.argmax(cnt)]) if len(ids) else None


def _countable_faces(o, scan, measured):
    """(truth face, its measured pixels, curved?) for each countable face of truth object o."""
    for tf in o["faces"]:
        m = (scan.face_ids == tf["id"]) & measured
        if countable(m):
            yield tf, m, tf["concept"] in ("cylinder_side", "sphere")


def evaluate(scan, seg) -> dict:
    """Compare a segmentation with the scan's ground truth."""
    truth = scan.truth
    measured = np.isfinite(scan.depth_m)
    fid = seg.maps.get("face_ids")
    oid = seg.maps.get("objects")
    faces = {f.id: f for o in seg.objects for f in o.faces}
    ns = np.asarray(truth["support"]["normal"])
    support_ok = seg.support is not None and \
        np.degrees(np.arccos(np.clip(seg.support.normal @ ns, -1, 1))) < 2.0
    n_obj_ok = len(seg.objects) == len(truth["objects"])
    faces_ok = True
    errors = []
    causes = [] if support_ok else ["support"]
    owner: dict = {}
    for o in truth["objects"]:
        o_id = _majority(oid[(scan.object_ids == o["id"]) & measured])
        det = seg.objects[o_id] if o_id is not None else None
        if det is not None:
            owner.setdefault(det.id, []).append(o["kind"])
        want_planar = want_curved = 0
        for tf, m, curved in _countable_faces(o, scan, measured):
            if curved:
                want_curved += 1
                continue
            want_planar += 1
            f = faces.get(_majority(fid[m]))
            if f is not None:
                ang = np.degrees(np.arccos(np.clip(f.normal @ np.asarray(tf["normal"]), -1, 1)))
                errors.append(float(ang))
        if det is None:
            faces_ok = False
            causes.append(f"missed {o['kind']}")
            continue
        got_planar = sum(1 for f in det.faces if countable(_face_mask(f, scan.depth_m.shape)))
        if got_planar != want_planar or (want_curved > 0) != (len(det.curved) > 0):
            faces_ok = False
            causes.append(f"{o['kind']} faces {got_planar}+{len(det.curved)}c, want "
                          f"{want_planar}+{want_curved}c")
    causes += [f"joined {'+'.join(k)}" for k in owner.values() if len(k) > 1]
    causes += ["extra object"] * (len(seg.objects) - len(owner))
    matched = faces_matched(scan, seg)
    return {"support": support_ok, "objects": n_obj_ok, "faces": faces_ok,
            "all": support_ok and n_obj_ok and faces_ok, "errors": errors, "causes": causes,
            "faces_matched": matched, "all_matched": support_ok and n_obj_ok and matched}


def faces_matched(scan, seg) -> bool:
    """Faces right by matching pixels rather than by counting each side's countable faces.

    :func:`evaluate` counts the detected faces that are countable by their own pixels
    against the countable truth faces; a face near the 400 px / 5 px-radius bound can
    fall on the other side of it after segmentation (edge bands go to the neighbours,
    or growth widens a strip), which that count holds against a right result.  Here
    every countable truth planar face must hold, as its majority detected face, a
    planar face of its object's detected object, no two of them the same face (no
    merge); a countable detected planar face whose majority truth face is another
    countable face's match (a split), the support, another object or nothing is an
    extra; one whose majority truth face is a face that is not countable is neither
    required nor held against the result.  Curved segments: as in :func:`evaluate`.
    """
    measured = np.isfinite(scan.depth_m)
    fid, oid = seg.maps.get("face_ids"), seg.maps.get("objects")
    tfid = np.where(measured, scan.face_ids, -1)
    for o in scan.truth["objects"]:
        o_id = _majority(oid[(scan.object_ids == o["id"]) & measured])
        if o_id is None:
            return False
        det = seg.objects[o_id]
        mine = {f.id for f in det.faces}
        countable_truth, want_curved = set(), 0
        matched = {}
        for tf, m, curved in _countable_faces(o, scan, measured):
            if curved:
                want_curved += 1
                continue
            countable_truth.add(tf["id"])
            f = _majority(fid[m])
            if f is None or f not in mine or f in matched.values():
                return False
            matched[tf["id"]] = f
        if (want_curved > 0) != (len(det.curved) > 0):
            return False
        face_ids_of_obj = {tf["id"] for tf in o["faces"]}
        for f in det.faces:
            if f.id in matched.values() or not countable(_face_mask(f, scan.depth_m.shape)):
                continue
            tmaj = _majority(tfid.reshape(-1)[f.pixels])
            if tmaj is None or tmaj not in face_ids_of_obj or tmaj in countable_truth:
                return False
    return True


def failure_kind(cause: str) -> str:
    """The class of a failure cause of :func:`evaluate` (for the summary line)."""
    if cause.startswith("joined"):
        return "objects joined"
    if cause.startswith(("cylinder faces", "sphere faces")):
        return "curved object's segments"
    if " faces " in cause:
        return "planar object's faces"
    return cause.split(" ")[0]


def _face_mask(face, shape) -> np.ndarray:
    m = np.zeros(int(np.prod(shape)), bool)
    if face.pixels is not None:
        m[face.pixels] = True
    return m.reshape(shape)


def bench_speed(runs: int) -> list:
    """Rows (name, wall ms, cpu ms, target) and the Open3D comparison line."""
    import perception.segment as segment_mod
    cv2.setNumThreads(1)
    scan = speed_box()
    cloud, K = scan.cloud(), scan.intrinsics
    # the edge stride segment_depth uses for these normals
    stride = segment_mod._edge_stride(estimate_normals(cloud, K, return_info=True)[1])
    rows = []
    t_ne, c_ne = [], []
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        n = estimate_normals(cloud, K)
        normal_edges(n, stride=stride)
        depth_edges(scan.depth_m, K.fx)
        t_ne.append((time.perf_counter() - t0) * 1000)
        c_ne.append((time.process_time() - c0) * 1000)
    stages: dict = {}
    cpu: dict = {False: [], True: []}
    for _ in range(runs):            # alternated: both variants see the same machine load
        for outlines in (False, True):
            c0 = time.process_time()
            seg = segment_depth(cloud, K, params={"outlines": outlines})
            cpu[outlines].append((time.process_time() - c0) * 1000)
            for k, v in seg.timings_ms.items():
                stages.setdefault((outlines, k), []).append(v)
    # the same stages timed with the process's CPU clock (a shared machine inflates wall)
    stage_cpu: dict = {}
    segment_mod._STAGE_CLOCK = time.process_time
    try:
        for _ in range(runs):
            seg = segment_depth(cloud, K, params={"outlines": False})
            for k, v in seg.timings_ms.items():
                stage_cpu.setdefault(k, []).append(v)
    finally:
        segment_mod._STAGE_CLOCK = time.perf_counter
    med = lambda v: float(np.median(v))  # noqa: E731
    rows.append((f"normals + edges (direct calls, stride {stride})", med(t_ne), med(c_ne),
                 "<= 15"))
    for name, (tw, tc) in _direct_stages(cloud, K, scan.depth_m, n, runs, stride).items():
        rows.append((f"  {name}", med(tw), med(tc), ""))
    for k in ("normals", "edges", "clusters", "components", "grow", "merge", "support",
              "objects"):
        rows.append((f"  stage {k}", med(stages[(False, k)]), med(stage_cpu[k]), ""))
    rows.append(("segmentation without outlines", med(stages[(False, "total")]), med(cpu[False]),
                 ""))
    rows.append(("  FEP outlines + FIO (perception.fep/fio)", med(stages[(True, "outlines")]),
                 None, ""))
    rows.append(("segmentation with outlines (the whole)", med(stages[(True, "total")]),
                 med(cpu[True]), "<= 60"))
    peer = bench_open3d(cloud, K, scan, runs, n)
    return rows, peer


#: The scans of the per-scan speed table: the box of :func:`bench_speed` as the
#: end-to-end figures use it (yaw 20 deg, seed 1), a cylinder (curved: more normal
#: clusters, fit_curved) and a three-object scene (curved joins, several supports).
def bench_scans(runs: int, e2e: bool = False) -> tuple:
    """CPU milliseconds per stage of segment_depth (with outlines) on each scan of :func:`common.speed_scans`.

    Returns
    -------
    names : list of str
        Stage names (rows).
    table : dict
        ``{scan: {stage: median cpu ms}}``; with ``e2e`` also the row
        ``Engine().classify`` (median CPU ms of the whole scan, models loaded once).
    """
    import perception.segment as segment_mod
    cv2.setNumThreads(1)
    engine = None
    if e2e:
        from bayes.engine import Engine          # bench only: the layers stay one-way
        from perception.io import scan_from_array
        engine = Engine()
    names = ["normals", "edges", "clusters", "components", "grow", "merge", "support",
             "outlines", "objects", "total"]
    table: dict = {}
    segment_mod._STAGE_CLOCK = time.process_time
    try:
        for label, scan in speed_scans().items():
            cloud, K = scan.cloud(), scan.intrinsics
            segment_depth(cloud, K)                          # warm-up (imports, caches)
            st: dict = {}
            for _ in range(runs):
                seg = segment_depth(cloud, K)
                for k, v in seg.timings_ms.items():
                    st.setdefault(k, []).append(v)
            table[label] = {k: float(np.median(st[k])) for k in names if k in st}
            if engine is not None:
                arr = scan_from_array(scan.depth_m, intrinsics=K)
                engine.classify(arr)
                ts = []
                for _ in range(runs):
                    c0 = time.process_time()
                    engine.classify(arr)
                    ts.append((time.process_time() - c0) * 1000)
                table[label]["Engine().classify"] = float(np.median(ts))
    finally:
        segment_mod._STAGE_CLOCK = time.perf_counter
    if engine is not None:
        names = names + ["Engine().classify"]
    return names, table


def _direct_stages(cloud, K, depth_m, normals, runs, stride: int = 3) -> dict:
    """Wall and CPU milliseconds of each normals/edges/cluster function, called directly."""
    from perception.cluster import cluster_normals, mode_filter
    from perception.edges import label_edges
    e_raw = normal_edges(normals, stride=stride) | depth_edges(depth_m, K.fx)
    learn = np.isfinite(normals[..., 0]) & ~e_raw
    cl = cluster_normals(normals, learn, seed=0)
    clab = mode_filter(cl.labels, len(cl.centers), 5, mask=~e_raw)
    calls = {
        "estimate_normals": lambda: estimate_normals(cloud, K),
        f"normal_edges (stride {stride})": lambda: normal_edges(normals, stride=stride),
        "depth_edges": lambda: depth_edges(depth_m, K.fx),
        "cluster_normals": lambda: cluster_normals(normals, learn, seed=0),
        "mode_filter": lambda: mode_filter(cl.labels, len(cl.centers), 5, mask=~e_raw),
        "label_edges": lambda: label_edges(clab, cl.centers),
    }
    return {name: time_runs(lambda _r, fn=fn: fn(), runs)[:2] for name, fn in calls.items()}


def bench_open3d(cloud, K, scan, runs, ours):
    try:
        import open3d as o3d
    except Exception as err:  # noqa: BLE001 - any import failure means: no peer
        return f"open3d not importable ({type(err).__name__}: {err}); peer comparison skipped"
    valid = np.isfinite(cloud).all(axis=2)
    pts = cloud[valid].astype(np.float64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    t_o3d, t_ours = [], []
    for _ in range(max(3, runs // 2)):
        t0 = time.perf_counter()
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=30))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        t_o3d.append((time.perf_counter() - t0) * 1000)
        t0 = time.perf_counter()
        estimate_normals(cloud, K)
        t_ours.append((time.perf_counter() - t0) * 1000)
    n_o3d = np.asarray(pc.normals)
    # truth normal per pixel from the ray-cast face ids
    tn = np.full(cloud.shape, np.nan)
    for o in scan.truth["objects"]:
        for f in o["faces"]:
            tn[scan.face_ids == f["id"]] = f["normal"]
    tn[scan.face_ids == scan.truth["support"]["face_id"]] = scan.truth["support"]["normal"]
    t_valid = tn[valid]
    ok = np.isfinite(t_valid[:, 0])
    o = ours[valid]
    okb = ok & np.isfinite(o[:, 0])
    e_o3d = np.degrees(np.arccos(np.clip(np.abs(np.sum(n_o3d[ok] * t_valid[ok], 1)), 0, 1)))
    e_ours = np.degrees(np.arccos(np.clip(np.sum(o[okb] * t_valid[okb], 1), -1, 1)))
    return (f"Open3D {o3d.__version__} estimate_normals(KNN 30) + orient on the same "
            f"{len(pts)} points: {np.median(t_o3d):.1f} ms, ours {np.median(t_ours):.1f} ms "
            f"(ratio Open3D/ours {np.median(t_o3d) / np.median(t_ours):.1f}x); "
            f"median normal error vs truth: Open3D {np.median(e_o3d):.2f} deg, "
            f"ours {np.median(e_ours):.2f} deg; 90th pct: Open3D {np.percentile(e_o3d, 90):.2f}, "
            f"ours {np.percentile(e_ours, 90):.2f} deg")


def bench_accuracy(n: int, noise: str, n_objects: int = 1, seed0: int = 1000) -> dict:
    res = []
    fails = []
    for i in range(n):
        scan = random_scene(seed0 + i, n_objects=n_objects, distance_m=(0.7, 1.5), noise=noise)
        seg = segment_depth(scan.cloud(), scan.intrinsics, params={"outlines": False})
        r = evaluate(scan, seg)
        res.append(r)
        if not r["all"]:
            fails.append((seed0 + i, [o["kind"] for o in scan.truth["objects"]],
                          "; ".join(r["causes"])))
    errs = np.concatenate([r["errors"] for r in res]) if res else np.zeros(0)
    return {"n": n, "noise": noise, "n_objects": n_objects,
            "support": np.mean([r["support"] for r in res]),
            "objects": np.mean([r["objects"] for r in res]),
            "faces": np.mean([r["faces"] for r in res]),
            "all": np.mean([r["all"] for r in res]),
            "all_matched": np.mean([r["all_matched"] for r in res]),
            "err_median": float(np.median(errs)) if len(errs) else float("nan"),
            "err_p95": float(np.percentile(errs, 95)) if len(errs) else float("nan"),
            "n_faces": int(len(errs)), "fails": fails,
            "kinds": _count_kinds(r["causes"] for r in res if not r["all"])}


def _count_kinds(cause_lists) -> dict:
    """Failed scenes per failure class (a scene may count in several)."""
    out: dict = {}
    for causes in cause_lists:
        for kind in sorted({failure_kind(c) for c in causes}):
            out[kind] = out.get(kind, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer runs and scenes")
    ap.add_argument("--runs", type=int, default=None)
    ap.add_argument("--scenes", type=int, default=None)
    ap.add_argument("--multi", type=int, default=None, metavar="N",
                    help="multi-object scenes per object count (2 and 3 objects); default "
                         "100 (--quick: 10)")
    ap.add_argument("--seed0", type=int, default=1000,
                    help="first random_scene seed of the accuracy scenes (default 1000; "
                         "tune on one range, report held-out ranges such as 2000, 5000)")
    ap.add_argument("--only-multi", action="store_true",
                    help="accuracy on the two- and three-object scenes only")
    ap.add_argument("--show-fails", type=int, default=10, metavar="K",
                    help="failed scenes listed per row (default 10)")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-accuracy", action="store_true")
    ap.add_argument("--scans", action="store_true",
                    help="also time every stage on the box, cylinder and 3-object scans")
    ap.add_argument("--e2e", action="store_true",
                    help="with --scans: also Engine().classify end to end (imports bayes)")
    ap.add_argument("--only-scans", action="store_true",
                    help="only the per-scan table (implies --scans)")
    a = ap.parse_args(argv)
    runs = a.runs or (5 if a.quick else 20)
    scenes = a.scenes or (20 if a.quick else 100)
    multi = a.multi or (10 if a.quick else 100)
    print(f"# bench/perception.py  (cv2 threads 1, python {sys.version.split()[0]}, "
          f"opencv {cv2.__version__}, load average {os.getloadavg()[0]:.2f})")
    if a.scans or a.only_scans or a.e2e:
        names, table = bench_scans(runs, e2e=a.e2e)
        print(f"\n## speed per scan: segment_depth stages with outlines (and Engine().classify "
              f"with --e2e), CPU ms of this process, median of {runs} runs, one core")
        print(f"{'stage':22s}" + "".join(f"{k:>12s}" for k in table))
        for name in names:
            print(f"{name:22s}" + "".join(f"{table[k].get(name, float('nan')):12.1f}"
                                          for k in table))
        print("(outlines: FEP outlines + FIO translations, part of objects, timed by _objects "
              "with the stage clock; total: the whole segment_depth)")
        if a.only_scans:
            a.skip_speed = a.skip_accuracy = True
    if not a.skip_speed:
        rows, peer = bench_speed(runs)
        print(f"\n## speed, 640x480 Kinect box scan, median of {runs} runs (with and without "
              "outlines alternated)")
        print("(wall = elapsed time, shared machine; cpu = this process's CPU time, one core)")
        print(f"{'stage':46s} {'wall ms':>9s} {'cpu ms':>8s} {'target':>8s}")
        for name, ms, cms, target in rows:
            c = "" if cms is None else f"{cms:8.1f}"
            print(f"{name:46s} {ms:9.1f} {c:>8s} {target:>8s}")
        print(peer)
    if not a.skip_accuracy:
        print(f"\n## accuracy on random scenes, 0.7-1.5 m (random_scene seeds {a.seed0}+)")
        print(f"{'scenes':>7s} {'noise':>7s} {'objs':>5s} {'support':>8s} {'#objects':>9s} "
              f"{'#faces':>7s} {'all':>6s} {'normal err median / p95 (deg)':>31s} {'faces':>6s} "
              f"{'all*':>6s}")
        sets = (("kinect", scenes, 1), ("none", max(10, scenes // 2), 1),
                ("kinect", multi, 2), ("kinect", multi, 3))
        for noise, n, k in (sets[2:] if a.only_multi else sets):
            r = bench_accuracy(n, noise, k, seed0=a.seed0)
            print(f"{r['n']:7d} {noise:>7s} {k:5d} {r['support']:8.0%} {r['objects']:9.0%} "
                  f"{r['faces']:7.0%} {r['all']:6.0%} {r['err_median']:14.2f} / "
                  f"{r['err_p95']:5.2f}        {r['n_faces']:6d} {r['all_matched']:6.0%}")
            if r["kinds"]:
                print("    failures by cause (scenes): " +
                      ", ".join(f"{k} {v}" for k, v in r["kinds"].items()))
            for f in r["fails"][:a.show_fails]:
                print(f"    failed: seed {f[0]} {f[1]}: {f[2]}")
    args = list(sys.argv[1:] if argv is None else argv)
    print(f"\nreproduce: {COMMAND}" + "".join(f" {x}" for x in args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
