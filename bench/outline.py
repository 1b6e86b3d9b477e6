"""Accuracy and speed of face outlines (perception.fep) on synthesized scans.

For random single-object scenes (perception.synth.random_scene: boxes, cubes,
prisms at 0.7-1.5 m) the scan is segmented (perception.pipeline.segment_scan),
each measured face is matched to its true face by pixel overlap, and the side
lengths and corner angles are compared with the truth (both sorted; faces at
least 40 px across, complete, with as many corners as the truth).  Prints the
median and 90th percentile of the errors with Kinect noise and without.

    .venv/bin/python bench/outline.py            # 40 scenes per noise setting
    .venv/bin/python bench/outline.py --scenes 100
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from perception.camera import project          # noqa: E402
from perception.pipeline import segment_scan   # noqa: E402
from perception.synth import random_scene      # noqa: E402


def _faces(truth):
    for obj in truth["objects"]:
        for f in obj.get("faces", []):
            yield f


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    print(f"{'noise':8s} {'faces':>5s} {'K wrong':>7s} {'side med mm':>11s} {'side p90 mm':>11s} "
          f"{'angle med':>9s} {'angle p90':>9s} {'outlines ms/scan':>16s}")
    for noise in ("kinect", "none"):
        t = time.perf_counter()
        eL, eA, ms, k = evaluate(a.scenes, noise, a.seed)
        if not len(eL):
            print(f"{noise:8s} no faces matched")
            continue
        print(f"{noise:8s} {k['matched']:5d} {k['k_wrong']:7d} {np.median(eL) * 1e3:11.2f} "
              f"{np.percentile(eL, 90) * 1e3:11.2f} {np.median(eA):9.2f} {np.percentile(eA, 90):9.2f} "
              f"{np.nanmedian(ms):16.1f}   ({time.perf_counter() - t:.0f} s)")
    print(f"command: .venv/bin/python bench/outline.py --scenes {a.scenes} --seed {a.seed}")


if __name__ == "__main__":
    main()
