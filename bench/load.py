"""How long loading each real scan takes: median wall and CPU ms per file.

Reproduce: ``.venv/bin/python bench/load.py [--runs 5] [--real DIR]``
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # the package, not bench/perception.py
from perception.io import load_scan  # noqa: E402

DEFAULT_REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
SKIP = ("_rgb.", "TUM_color")   # colour images, not scans


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--real", type=Path, default=DEFAULT_REAL)
    args = ap.parse_args()
    files = sorted(f for f in args.real.rglob("*")
                   if f.suffix in (".png", ".tiff", ".pcd", ".ply") and not any(s in f.name for s in SKIP))
    if not files:
        raise SystemExit(f"no scans under {args.real}")
    print(f"{'file':58s} {'points':>8s} {'wall ms':>8s} {'cpu ms':>8s}")
    for f in files:
        kw = {"depth_scale": 5000} if "TUM" in f.name else {}
        wall, cpu = [], []
        for _ in range(args.runs):
            t, c = time.perf_counter(), time.process_time()
            scan = load_scan(f, **kw)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        print(f"{str(f.relative_to(args.real)):58s} {scan.n_valid:8d} "
              f"{statistics.median(wall) * 1e3:8.1f} {statistics.median(cpu) * 1e3:8.1f}")
    print(f"\nreproduce: python bench/load.py --runs {args.runs}")


if __name__ == "__main__":
    main()
