"""In-process A/B of this tree against an earlier git revision, alternated run by run.

Run from the repository root::

    .venv/bin/python bench/alternate.py 724fb8b                 # segment_depth stages, no outlines
    .venv/bin/python bench/alternate.py 724fb8b --outlines      # with outlines (FEP + FIO)
    .venv/bin/python bench/alternate.py 724fb8b --ransac        # detect_shapes on the box and cube clouds
    .venv/bin/python bench/alternate.py 82e10e0 --real --runs 7 # the real depth scans, with outlines
    .venv/bin/python bench/alternate.py HEAD~3 --runs 30 box cylinder

The revision's ``perception`` package is copied out of git (``git archive``) into a
temporary directory as the package ``perception_rev`` (its absolute imports
rewritten), so that both versions live in one process and run on the same inputs
in alternating order (new, old, old, new, ...): a 2-core virtual machine whose host
steals time gives 10-30 % different CPU times from minute to minute, and only
runs interleaved in the same seconds compare two versions fairly.  Prints CPU
medians (``time.process_time``, one core) per stage for the depth scans, or per
cloud for ``--ransac`` together with pyransac3d's ``Plane`` loop (as
``bench/ransac_vs_peers.py`` runs it) when pyransac3d is installed.
"""
from __future__ import annotations

import argparse
import io
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from common import REPO  # first: one core, the repository on sys.path

import cv2  # noqa: E402
import numpy as np  # noqa: E402

STAGES = ["normals", "edges", "clusters", "components", "grow", "merge", "support", "outlines",
          "objects", "total"]


def import_revision(rev: str, into: Path):
    """``rev``'s perception package imported as ``perception_rev`` (copied into ``into``)."""
    try:
        tar = subprocess.run(["git", "-C", str(REPO), "archive", rev, "perception"],
                             check=True, capture_output=True).stdout
    except subprocess.CalledProcessError as e:
        sys.exit(f"alternate.py: git archive {rev!r} failed: {e.stderr.decode().strip()}")
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(into, filter="data")
    pkg = into / "perception_rev"
    (into / "perception").rename(pkg)
    pattern = re.compile(r"\bperception(?=\.|\s+import\b)")
    for f in pkg.rglob("*.py"):
        f.write_text(pattern.sub("perception_rev", f.read_text()))
    sys.path.append(str(into))
    import perception_rev
    return perception_rev


def alternate(fns: dict, runs: int) -> dict:
    """Each of ``fns`` (label -> callable(r) returning a dict of ms) ``runs`` times,
    the order reversed on every other round; returns label -> key -> list of ms."""
    out = {lab: {} for lab in fns}
    labels = list(fns)
    for r in range(runs):
        for lab in (labels if r % 2 == 0 else labels[::-1]):
            for k, v in fns[lab](r).items():
                out[lab].setdefault(k, []).append(v)
    return out


def segment_rows(new, old, scans: dict, runs: int, outlines: bool):
    params = None if outlines else {"outlines": False}
    for m in (new, old):
        m.segment._STAGE_CLOCK = time.process_time
    for name, sc in scans.items():
        cloud = sc.cloud() if hasattr(sc, "cloud") else sc.points_m    # synthetic or real
        K = sc.intrinsics

        def run(m):
            def f(_r):
                c = time.process_time()
                seg = m.segment.segment_depth(cloud, K, params=params)
                ms = dict(seg.timings_ms)
                ms["total"] = 1e3 * (time.process_time() - c)
                return ms
            return f
        for m in (new, old):
            run(m)(0)                                   # warm-up
        st = alternate({"new": run(new), "old": run(old)}, runs)
        for lab in ("old", "new"):
            cells = " ".join(f"{k[:6]} {np.median(st[lab][k]):6.1f}" for k in STAGES
                             if k in st[lab] and (outlines or k != "outlines"))
            print(f"{name:10s} {lab}  {cells}")
        o, n = np.median(st["old"]["total"]), np.median(st["new"]["total"])
        print(f"{name:10s} total old {o:.1f} -> new {n:.1f} ms ({100 * (n / o - 1):+.1f} %)")


def ransac_rows(new, old, runs: int):
    sys.path.insert(0, str(REPO / "bench"))
    from ransac_vs_peers import pyrsc_planes, synth_cloud
    from perception.synth import SynthObject
    import importlib.util
    have_py = importlib.util.find_spec("pyransac3d") is not None
    clouds = {"box": synth_cloud([SynthObject("box", (0.3, 0.2, 0.1))], 1.0)[0],
              "cube": synth_cloud([SynthObject("cube", (0.2,))], 1.4)[0]}
    for name, pts in clouds.items():
        eps = {}

        def ours(m):
            def f(r):
                c = time.process_time()
                d = m.ransac.detect_shapes(pts, params=m.ransac.RansacParams(
                    kinds=("plane",), seed=r % 3, min_points=250))
                eps["m"] = d.params.epsilon_m
                return {"ms": 1e3 * (time.process_time() - c)}
            return f
        for m in (new, old):
            ours(m)(0)
        fns = {"new": ours(new), "old": ours(old)}
        if have_py:
            def py(r):
                c = time.process_time()
                pyrsc_planes(pts, r, eps["m"], 250)
                return {"ms": 1e3 * (time.process_time() - c)}
            fns["pyransac3d"] = py
        st = alternate(fns, runs)
        med = {k: float(np.median(v["ms"])) for k, v in st.items()}
        line = f"{name}: CPU median ms  old {med['old']:.1f}  new {med['new']:.1f} " \
               f"({100 * (med['new'] / med['old'] - 1):+.1f} %)"
        if have_py:
            p = med["pyransac3d"]
            line += f"  pyransac3d {p:.0f}  ratio old {p / med['old']:.2f}x new {p / med['new']:.2f}x"
        print(line)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rev", help="the git revision to compare with (e.g. a commit or HEAD~1)")
    ap.add_argument("scans", nargs="*", default=["box", "3 objects", "cylinder"],
                    help="depth scans: box, '3 objects', cylinder (default all three)")
    ap.add_argument("--runs", type=int, default=20, help="rounds (default 20)")
    ap.add_argument("--outlines", action="store_true", help="segment_depth with the outlines")
    ap.add_argument("--ransac", action="store_true", help="detect_shapes on the box and cube clouds")
    ap.add_argument("--real", action="store_true",
                    help="the real depth scans (milk, grabber, TUM) instead of the synthetic ones")
    a = ap.parse_intermixed_args(argv)
    cv2.setNumThreads(1)
    import perception.ransac
    import perception.segment
    import perception as new
    with tempfile.TemporaryDirectory() as tmp:
        old = import_revision(a.rev, Path(tmp))
        import importlib
        for mod in ("segment", "ransac"):
            importlib.import_module(f"perception_rev.{mod}")
        print(f"# bench/alternate.py {a.rev}: load {os.getloadavg()[0]:.1f}, "
              f"CPU ms medians of {a.runs} alternated rounds, one core")
        if a.ransac:
            ransac_rows(new, old, a.runs)
        elif a.real:
            from common import real_scans
            scans = real_scans()
            if not scans:
                ap.error("--real: ../shared/data/real is absent")
            segment_rows(new, old, scans, a.runs, True)
        else:
            from common import speed_box, speed_scans
            known = dict(speed_scans(), box=speed_box())     # the box of the stage table
            bad = [s for s in a.scans if s not in known]
            if bad:
                ap.error(f"unknown scan(s) {bad}; choose from {sorted(known)}")
            segment_rows(new, old, {s: known[s] for s in a.scans}, a.runs, a.outlines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
