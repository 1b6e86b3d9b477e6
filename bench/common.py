"""What the benchmarks share: one core, the timing loop, the speed scans.

Import this module before numpy, OpenCV or Open3D: it pins OpenMP and BLAS to one
thread (the targets are for one core, and BLAS worker threads started by small
products keep spinning and charge their CPU time to the process) and puts the
repository root first on ``sys.path`` (``bench/perception.py`` would shadow the
``perception`` package otherwise).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def time_runs(fn, runs: int) -> tuple[list, list, list]:
    """Wall and CPU milliseconds of ``runs`` calls ``fn(r)`` (r = 0, 1, ...), and their results."""
    wall, cpu, outs = [], [], []
    for r in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        outs.append(fn(r))
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return wall, cpu, outs


def speed_box():
    """The 640x480 Kinect-noise box scan of the per-stage speed figures (a 0.3 x 0.2 x 0.1 m
    box turned 10 deg, 1 m away, seed 0)."""
    from perception.synth import SynthObject, render_scene
    return render_scene([SynthObject("box", (0.3, 0.2, 0.1), yaw_deg=10.0)], distance_m=1.0,
                        noise="kinect", seed=0)


def speed_scans() -> dict:
    """The speed benchmarks' 640x480 Kinect scans: a box (3 faces), a cylinder, three objects."""
    from perception.synth import SynthObject, random_scene, render_scene
    return {"box": render_scene([SynthObject("box", (0.3, 0.2, 0.1), yaw_deg=20)],
                                distance_m=1.0, seed=1),
            "cylinder": render_scene([SynthObject("cylinder", (0.08, 0.2))], distance_m=1.0,
                                     seed=2),
            "3 objects": random_scene(3, n_objects=3)}


#: The real depth scans of the speed figures (../shared/data/real; see SOURCES.md there).
REAL_DIR = REPO.parent / "shared" / "data" / "real"


def real_scans() -> dict:
    """The real 640x480 depth scans of the speed figures, by short name: the PCL milk-carton
    scene, the first PCL grabber frame (a box on carpet), and the TUM desk (depth scale
    5000).  Empty when ../shared/data/real is absent."""
    from perception.io import load_scan
    files = {"milk": ("pcl/milk_cartoon_all_small_clorox.pcd", {}),
             "grabber": ("pcl/grabber_sequences/frame_20121214T142255.814212.pcd", {}),
             "TUM": ("open3d_tum/TUM_depth.png", {"depth_scale": 5000})}
    return {name: load_scan(REAL_DIR / rel, **kw) for name, (rel, kw) in files.items()
            if (REAL_DIR / rel).exists()}
