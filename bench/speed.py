"""Speed of Wreath's Bayesian layer and of the whole engine, against pgmpy in the same run.

Prints a table: stage, median milliseconds, ratio against the peer (pgmpy's
``DiscreteBayesianNetwork`` + ``VariableElimination`` on the very same network),
and the command that reproduces it.  Targets (issue 5): compile + score one
object <= 5 ms median; a whole 640x480 scan end to end <= 150 ms in-process
(models loaded once); ``wreath --help`` < 1 s.

Usage::

    .venv/bin/python bench/speed.py            # 30 repetitions
    .venv/bin/python bench/speed.py --reps 10
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
import warnings

from common import REPO, speed_scans, time_runs  # first: one core, the repository on sys.path


_CPU: dict = {}


def _median_ms(fn, reps: int) -> float:
    """Median wall-clock milliseconds of ``fn()``; the median CPU time goes to ``_CPU[fn]``
    (on a shared machine the CPU time is what one free core would take)."""
    ts, cs, _ = time_runs(lambda _r: fn(), reps)
    _CPU["last"] = statistics.median(cs)
    return statistics.median(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=30)
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    from bayes.compile import compile_evidence, evidence_from_tree, pgmpy_marginals
    from bayes.engine import Engine
    from bayes.score import score_network
    from concepts.build import object_tree
    from perception.pipeline import segment_scan

    engine = Engine()
    rows = []
    scenes = speed_scans()
    for name, sc in scenes.items():
        scan = engine._scan(sc)
        seg = segment_scan(scan, engine.noise_)
        if not seg.objects:
            continue
        obj = max(seg.objects, key=lambda o: len(o.faces))
        tree = object_tree(obj, engine.noise_)

        def ours():
            _, ev = engine.evidence(obj)
            net = compile_evidence(ev, engine.space_, engine.models_)
            score_network(net, alpha=engine.alpha_, models=engine.models_)

        def ours_from_tree():
            ev = evidence_from_tree(tree, object_id=obj.id)
            net = compile_evidence(ev, engine.space_, engine.models_)
            score_network(net, alpha=engine.alpha_, models=engine.models_)

        net = compile_evidence(evidence_from_tree(tree, object_id=obj.id), engine.space_,
                               engine.models_)
        peer_q = ["O"] + [f"F{f.id}" for f in net.evidence.faces]

        def peer():
            pgmpy_marginals(net, peer_q)

        peer()    # import pgmpy outside the timing
        t_tree = _median_ms(lambda: object_tree(obj, engine.noise_), args.reps)
        c_tree = _CPU["last"]
        t_ours = _median_ms(ours_from_tree, args.reps)
        c_ours = _CPU["last"]
        t_all = _median_ms(ours, args.reps)
        c_all = _CPU["last"]
        t_peer = _median_ms(peer, max(5, args.reps // 3))
        c_peer = _CPU["last"]
        n_nodes = len(net.nodes)
        rows.append((f"compile+score one object ({name}, {n_nodes} nodes)", t_ours, t_peer,
                     c_ours, c_peer))
        rows.append((f"  tree + competing fit + compile + score ({name})", t_all, None, c_all))
        rows.append((f"  concepts.build.object_tree ({name})", t_tree, None, c_tree))
        t_e2e = _median_ms(lambda: engine.classify(sc), args.reps)
        c_e2e = _CPU["last"]
        res = engine.classify(sc)
        rows.append((f"whole scan end to end, 640x480 ({name}, {len(res.objects)} objects)",
                     t_e2e, None, c_e2e))
        rows.append(("  of which perception / concepts / bayes (wall)",
                     None, None, res.timings_ms))

    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "bayes.cli", "--help"], cwd=REPO,
                       capture_output=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    t_help = (time.perf_counter() - t0) * 1e3
    rows.append(("wreath --help (subprocess)", t_help, None, None))

    print(f"bench/speed.py: median of {args.reps} runs, one process, models loaded once; "
          f"peer = pgmpy {__import__('pgmpy').__version__} VariableElimination on the same "
          f"network (model built per query)")
    print(f"machine load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'stage':<66}{'wall ms':>9}{'cpu ms':>8}{'peer wall':>10}{'peer cpu':>9}{'ratio':>8}")
    for row in rows:
        name, t, peer = row[:3]
        if t is None:
            tm = row[3]
            print(f"{name:<66}   perception {tm.get('perception', 0):.1f}, concepts "
                  f"{tm.get('concepts', 0):.1f}, bayes {tm.get('bayes', 0):.1f} ms")
            continue
        cpu = row[3] if len(row) > 3 else None
        pcpu = row[4] if len(row) > 4 else None
        ratio = f"{pcpu / cpu:7.1f}x" if pcpu and cpu else ""
        print(f"{name:<66}{t:9.2f}{(f'{cpu:8.2f}' if cpu is not None else ''):>8}"
              f"{(f'{peer:10.2f}' if peer else ''):>10}{(f'{pcpu:9.2f}' if pcpu else ''):>9}"
              f"{ratio:>8}")
    print("ratio = peer CPU time / ours.  reproduce: .venv/bin/python bench/speed.py "
          f"--reps {args.reps}")
    return 0 if r.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
