"""Accuracy and speed of face outlines (perception.fep) on synthesized scans.

For random single-object scenes (perception.synth.random_scene: boxes, cubes,
prisms at 0.7-1.5 m) two measurements:

- ``truth pixels``: outline_face on each true face's own pixels (a plane fitted
  to them by SVD) -- the accuracy of the outline stage alone;
- ``pipeline``: the scan is segmented (perception.pipeline.segment_scan), each
  measured face is matched to its true face by pixel overlap -- end to end,
  including the segmentation's pixel assignment near the edges.

Side lengths and corner angles are compared with the truth (both sorted;
complete faces at least 40 px across, with as many corners as the truth).
Prints the median and 90th percentile of the errors with Kinect noise and without.

    .venv/bin/python bench/outline.py            # 40 scenes per noise setting
    .venv/bin/python bench/outline.py --scenes 100 --mode truth
    .venv/bin/python bench/outline.py --speed     # CPU ms per face: box scan, the three speed
                                                  # scans' outline stage, random scenes

(``ms/face`` for the pipeline rows is the segmenter's "outlines" stage --
outline_face plus face_translations -- per matched face.)
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import speed_box, speed_scans  # noqa: E402  first: one core, the repository on sys.path

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from perception.camera import project          # noqa: E402
from perception.pipeline import segment_scan   # noqa: E402
from perception.synth import random_scene      # noqa: E402


def _faces(truth):
    for obj in truth["objects"]:
        for f in obj.get("faces", []):
            yield f


def _plane(pts):
    from perception.features import Plane
    mu = pts.mean(axis=0)
    n = np.linalg.svd(pts - mu, full_matrices=False)[2][2]
    n = -n if n @ mu > 0 else n
    d = -float(n @ mu)
    return Plane(n, d, mu, len(pts), float(np.sqrt(np.mean((pts @ n + d) ** 2))))


def evaluate_truth_pixels(n_scenes: int, noise: str, seed0: int = 0):
    from perception.fep import outline_face
    eL, eA, ms, kinds = [], [], [], {"matched": 0, "k_wrong": 0, "small": 0}
    for i in range(n_scenes):
        sc = random_scene(seed0 + i, kinds=("box", "cube", "prism"), noise=noise)
        cloud = sc.cloud().reshape(-1, 3)
        fid = sc.face_ids.reshape(-1)
        sup = sc.truth["support"].get("id")
        for obj in sc.truth["objects"]:
            if obj.get("id") == sup:
                continue
            for t in obj.get("faces", []):
                if not t.get("complete", True) or not t.get("side_lengths_m"):
                    continue
                pix = np.nonzero(fid == int(t["id"]))[0]
                pts = cloud[pix]
                pts = pts[np.isfinite(pts).all(axis=1)].astype(np.float64)
                if len(pts) < 50:
                    continue
                ys, xs = np.divmod(pix, sc.depth_m.shape[1])
                if min(np.ptp(xs), np.ptp(ys)) < 40:
                    kinds["small"] += 1
                    continue
                t0 = time.perf_counter()
                o = outline_face(pts, _plane(pts), intrinsics=sc.intrinsics,
                                 distance_m=float(np.median(pts[:, 2])))
                ms.append((time.perf_counter() - t0) * 1000)
                L, A = np.sort(t["side_lengths_m"]), np.sort(t["angles_deg"])
                if len(o.side_lengths_m) != len(L):
                    kinds["k_wrong"] += 1
                    continue
                kinds["matched"] += 1
                eL += list(np.abs(np.sort(o.side_lengths_m) - L))
                eA += list(np.abs(np.sort(o.angles_deg) - A))
    return np.array(eL), np.array(eA), np.array(ms), kinds


def evaluate(n_scenes: int, noise: str, seed0: int = 0):
    eL, eA, ms, kinds = [], [], [], {"matched": 0, "k_wrong": 0, "small": 0}
    for i in range(n_scenes):
        sc = random_scene(seed0 + i, kinds=("box", "cube", "prism"), noise=noise)
        scan = sc.scan()
        seg = segment_scan(scan)
        ms.append(seg.timings_ms.get("outlines", float("nan")))
        tf = {int(f["id"]): f for f in _faces(sc.truth)}
        fid_flat = sc.face_ids.reshape(-1)
        for obj in seg.objects:
            for face in obj.faces:
                o = face.outline
                if o is None or face.pixels is None or not face.complete:
                    continue
                ids, cnt = np.unique(fid_flat[face.pixels], return_counts=True)
                ok = ids >= 0
                if not ok.any():
                    continue
                t = tf.get(int(ids[ok][np.argmax(cnt[ok])]))
                if t is None or not t.get("complete", True) or not t.get("side_lengths_m"):
                    continue
                u, v = project(o.corners_m, sc.intrinsics) if len(o.corners_2d) else ([0], [0])
                across = min(np.ptp(u), np.ptp(v)) if len(o.corners_2d) else 0
                if across < 40:
                    kinds["small"] += 1
                    continue
                L, A = np.sort(t["side_lengths_m"]), np.sort(t["angles_deg"])
                if len(o.side_lengths_m) != len(L):
                    kinds["k_wrong"] += 1
                    continue
                kinds["matched"] += 1
                eL += list(np.abs(np.sort(o.side_lengths_m) - L))
                eA += list(np.abs(np.sort(o.angles_deg) - A))
    return np.array(eL), np.array(eA), np.array(ms), kinds


def bench_speed(runs: int) -> None:
    """CPU ms per face of outline_face and face_translations on the 640x480 Kinect box scan
    of bench/perception.py (faces from segment_scan), median of ``runs``; plus the import time."""
    t0 = time.process_time()
    from perception.fep import outline_face
    from perception.fio import face_translations
    t_imp = (time.process_time() - t0) * 1e3
    sc = speed_box()
    seg = segment_scan(sc.scan())
    faces = [f for o in seg.objects for f in o.faces if f.outline is not None]
    to, tt = [], []
    for _ in range(runs):
        a = b = 0.0
        for f in faces:
            c = time.process_time()
            o = outline_face(f.points_m, f.plane, intrinsics=sc.intrinsics, distance_m=f.distance_m)
            a += time.process_time() - c
            c = time.process_time()
            face_translations(f.points_m, f.plane, o, intrinsics=sc.intrinsics,
                              distance_m=f.distance_m)
            b += time.process_time() - c
        to.append(a * 1e3 / len(faces))
        tt.append(b * 1e3 / len(faces))
    print(f"outline speed, 640x480 Kinect box scan, {len(faces)} faces, CPU ms per face, "
          f"median of {runs} runs: outline_face {np.median(to):.1f}, face_translations "
          f"{np.median(tt):.1f}, sum {np.median(to) + np.median(tt):.1f}; "
          f"import perception.fep+fio {t_imp:.0f} ms CPU")
    print(f"command: .venv/bin/python bench/outline.py --speed --runs {runs}")


def bench_speed_stage(runs: int) -> None:
    """CPU ms of the outline stage (outline_face + face_translations of every planar face)
    on the three speed scans of bench/perception.py (:func:`common.speed_scans`): per scan
    the minimum and median over ``runs`` of the sum over its faces, and per face the
    minimum over runs (median and largest over the faces of the three scans)."""
    import cv2
    from perception.fep import outline_face
    from perception.fio import face_translations
    from perception.segment import segment_depth
    cv2.setNumThreads(1)
    rows, per_face = [], []
    for label, sc in speed_scans().items():
        seg = segment_depth(sc.cloud(), sc.intrinsics)
        faces = [f for o in seg.objects for f in o.faces if f.outline is not None]
        t = np.zeros((runs, len(faces)))
        for r in range(runs):
            for i, f in enumerate(faces):
                c = time.process_time()
                o = outline_face(f.points_m, f.plane, intrinsics=sc.intrinsics, distance_m=f.distance_m)
                face_translations(f.points_m, f.plane, o, intrinsics=sc.intrinsics,
                                  distance_m=f.distance_m)
                t[r, i] = (time.process_time() - c) * 1e3
        tot = t.sum(axis=1)
        rows.append(f"{label} ({len(faces)} faces) min {tot.min():.1f} median {np.median(tot):.1f}")
        per_face += list(t.min(axis=0))
    pf = np.array(per_face)
    print(f"outline stage, CPU ms per scan over {runs} runs: " + "; ".join(rows)
          + f"; per face (min over runs) median {np.median(pf):.1f}, max {pf.max():.1f}")
    print(f"command: .venv/bin/python bench/outline.py --speed --runs {runs}")


def bench_speed_scenes(n_scenes: int, seed0: int = 0, reps: int = 3) -> None:
    """CPU ms per face of outline_face + face_translations over the faces of random
    single-object Kinect scenes (faces from segment_scan; each face the median of ``reps``):
    the median and 90th percentile over faces."""
    from perception.fep import outline_face
    from perception.fio import face_translations
    per_face, sizes = [], []
    for i in range(n_scenes):
        sc = random_scene(seed0 + i, kinds=("box", "cube", "prism", "cylinder"), noise="kinect")
        seg = segment_scan(sc.scan())
        for f in (f for o in seg.objects for f in o.faces if f.outline is not None):
            ts = []
            for _ in range(reps):
                c = time.process_time()
                o = outline_face(f.points_m, f.plane, intrinsics=sc.intrinsics, distance_m=f.distance_m)
                face_translations(f.points_m, f.plane, o, intrinsics=sc.intrinsics,
                                  distance_m=f.distance_m)
                ts.append(time.process_time() - c)
            per_face.append(np.median(ts) * 1e3)
            sizes.append(len(f.points_m))
    pf = np.array(per_face)
    print(f"outline speed, faces of {n_scenes} random Kinect scenes (seeds {seed0}..), {len(pf)} faces "
          f"({int(np.median(sizes))} points median): outline_face + face_translations CPU ms per face "
          f"median {np.median(pf):.1f}, p90 {np.percentile(pf, 90):.1f}")
    print(f"command: .venv/bin/python bench/outline.py --speed --scenes {n_scenes} --seed {seed0}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mode", choices=["both", "truth", "pipeline"], default="both")
    ap.add_argument("--speed", action="store_true",
                    help="only the CPU time of outline_face + face_translations per face")
    ap.add_argument("--runs", type=int, default=20)
    a = ap.parse_args(argv)
    if a.speed:
        bench_speed(a.runs)
        bench_speed_stage(a.runs)
        bench_speed_scenes(min(a.scenes, 20), a.seed)
        return
    print(f"{'faces from':14s} {'noise':7s} {'faces':>5s} {'K wrong':>7s} {'side med mm':>11s} "
          f"{'side p90 mm':>11s} {'angle med':>9s} {'angle p90':>9s} {'ms/face':>8s}")
    for mode, fn in (("truth pixels", evaluate_truth_pixels), ("pipeline", evaluate)):
        if a.mode not in ("both", mode.split()[0]):
            continue
        for noise in ("kinect", "none"):
            t = time.perf_counter()
            eL, eA, ms, k = fn(a.scenes, noise, a.seed)
            if not len(eL):
                print(f"{mode:14s} {noise:7s} no faces matched")
                continue
            per_face = np.nanmedian(ms) if mode != "pipeline" else \
                np.nanmedian(ms) / max(1.0, k["matched"] / max(a.scenes, 1))
            print(f"{mode:14s} {noise:7s} {k['matched']:5d} {k['k_wrong']:7d} "
                  f"{np.median(eL) * 1e3:11.2f} {np.percentile(eL, 90) * 1e3:11.2f} "
                  f"{np.median(eA):9.2f} {np.percentile(eA, 90):9.2f} {per_face:8.1f}"
                  f"   ({time.perf_counter() - t:.0f} s)")
    print(f"command: .venv/bin/python bench/outline.py --scenes {a.scenes} --seed {a.seed} "
          f"--mode {a.mode}")


if __name__ == "__main__":
    main()
