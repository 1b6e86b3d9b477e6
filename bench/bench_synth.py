"""Speed of the scene synthesizer, with Open3D's RaycastingScene as the peer for the exact cast.

Run:  .venv/bin/python bench/bench_synth.py [--repeat 15]

Prints a table: stage, median wall ms, median CPU ms, and for the exact box cast the ratio
against Open3D (Embree BVH over triangle meshes of the same box and table, same 640x480
rays, run in the same process), plus the largest depth disagreement between the two; then
the residual std of a frontal plane at 1 m and 2 m against the model
sqrt(sigma_z^2 + step^2/12) (and sigma_z alone with quantisation off).
On a shared machine wall time suffers from other processes; CPU time is the steadier figure.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from perception.camera import KINECT_V1, viewing_rays  # noqa: E402
from perception.synth import SynthObject, random_scene, render_scene  # noqa: E402


def _time(fn, repeat):
    wall, cpu = [], []
    out = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall) * 1e3, statistics.median(cpu) * 1e3, out


def _open3d_peer(scan):
    """Open3D RaycastingScene with the box and the table as triangle meshes; returns a caster."""
    import open3d as o3d
    truth = scan.truth
    o = truth["objects"][0]
    w, d, h = o["dimensions_m"]
    box = o3d.geometry.TriangleMesh.create_box(w, d, h)
    box.translate((-w / 2, -d / 2, 0.0))
    T = np.eye(4)
    T[:3, :3] = np.array(o["pose"]["rotation"])
    T[:3, 3] = o["pose"]["translation_m"]
    box.transform(T)
    sup = truth["support"]
    R_wc = np.array(truth["camera"]["rotation_table_from_camera"])
    ex, ey = R_wc[0], R_wc[1]      # table x, y axes in the camera frame
    c = np.array(sup["center_m"])
    L, W = sup["size_m"]
    corners = np.array([c + sx * L / 2 * ex + sy * W / 2 * ey
                        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    table = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(corners),
                                      o3d.utility.Vector3iVector([[0, 1, 2], [0, 2, 3]]))
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
    rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(table))
    dirs = viewing_rays(KINECT_V1).reshape(-1, 3)
    rays = o3d.core.Tensor(np.hstack([np.zeros_like(dirs), dirs]).astype(np.float32))

    def cast():
        return rs.cast_rays(rays)["t_hit"].numpy().reshape(KINECT_V1.height, KINECT_V1.width)
    return cast


def _noise_table():
    from perception.sensor import KINECT_V1_NOISE, SensorNoise
    from perception.camera import cloud_from_depth
    rows = []
    for d in (1.0, 2.0):
        for label, model in (("kinect (quantised)", KINECT_V1_NOISE),
                             ("axial only (step 0)", SensorNoise(disparity_step_px=0.0))):
            res = []
            for seed in range(3):
                s = render_scene([], distance_m=d, elevation_deg=90, noise=model, seed=seed)
                win = cloud_from_depth(s.depth_m, s.intrinsics)[190:290, 270:370].reshape(-1, 3)
                win = win[np.isfinite(win[:, 2])].astype(np.float64)
                c = win.mean(0)
                n = np.linalg.svd(win - c, full_matrices=False)[2][2]
                res.append(np.std((win - c) @ n))
            step = d ** 2 * model.disparity_step_px / (s.truth["noise"]["quantisation_focal_px"]
                                                       * model.baseline_m)
            want = np.sqrt(model.sigma_z(d) ** 2 + step ** 2 / 12)
            rows.append((d, label, float(np.mean(res)) * 1e3, float(want) * 1e3))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args(argv)
    box = [SynthObject("box", (0.3, 0.2, 0.1), yaw_deg=10.0)]
    scene = [SynthObject("box", (0.25, 0.15, 0.1), position_m=(0.0, -0.12), yaw_deg=20.0),
             SynthObject("cylinder", (0.05, 0.18), position_m=(-0.05, 0.12)),
             SynthObject("sphere", (0.07,), position_m=(0.2, 0.1)),
             SynthObject("prism", (0.12, 0.12, 0.08), angle_deg=55.0, position_m=(-0.22, -0.05))]
    rows = []
    render_scene(box)  # warm up
    wall_exact, cpu_exact, exact = _time(lambda: render_scene(box, noise="none"), args.repeat)
    rows.append(["box, exact (noise none)", wall_exact, cpu_exact])
    for name, objs, dist in (("box", box, 1.0), ("4-object scene", scene, 1.3)):
        for noise in ("none", "kinect") if name != "box" else ("kinect",):
            wall, cpu, _ = _time(lambda: render_scene(objs, distance_m=dist, noise=noise), args.repeat)
            rows.append([f"{name}, noise {noise}", wall, cpu])
    for kind in ("cylinder", "sphere", "prism"):
        wall, cpu, _ = _time(lambda: render_scene([SynthObject(kind)], noise="kinect"), args.repeat)
        rows.append([f"{kind}, noise kinect", wall, cpu])
    wall, cpu, _ = _time(lambda: random_scene(1, n_objects=3), max(3, args.repeat // 3))
    rows.append(["random_scene, 3 objects, kinect", wall, cpu])

    peer_note = ""
    try:
        cast = _open3d_peer(exact)
        cast()
        wall_o3d, cpu_o3d, t_o3d = _time(cast, args.repeat)
        ours = exact.depth_m
        both = np.isfinite(ours) & np.isfinite(t_o3d)
        mism = int((np.isfinite(ours) != np.isfinite(t_o3d)).sum())
        diff = float(np.max(np.abs(ours[both] - t_o3d[both]))) if both.any() else float("nan")
        rows.append(["Open3D RaycastingScene, box + table (peer)", wall_o3d, cpu_o3d])
        peer_note = (f"exact box cast vs Open3D: {wall_exact / wall_o3d:.2f}x its wall time "
                     f"(ours includes ground truth, guard band and labels); depth max |diff| "
                     f"{diff * 1e3:.4f} mm over {both.sum()} px, {mism} px hit by only one")
    except ImportError:
        peer_note = "Open3D not installed (pip install -e .[bench]): peer skipped"

    noise_rows = _noise_table()
    print(f"{'stage':46s} {'median wall ms':>15s} {'median CPU ms':>14s}")
    for name, wall, cpu in rows:
        print(f"{name:46s} {wall:15.1f} {cpu:14.1f}")
    print(peer_note)
    print()
    print("residual std of a frontal plane (table seen straight down), central 100x100 px, "
          "seeds 0-2, mm")
    print(f"{'distance m':>10s} {'path':>22s} {'measured':>9s} {'model':>7s} {'ratio':>6s}")
    for row in noise_rows:
        print(f"{row[0]:10.1f} {row[1]:>22s} {row[2]:9.3f} {row[3]:7.3f} {row[2] / row[3]:6.3f}")
    print(f"command: .venv/bin/python bench/bench_synth.py --repeat {args.repeat}")


if __name__ == "__main__":
    main()
