"""Concurrent updaters of one priors store: every count lands, none twice, the file is always valid."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from bayes.priors import PriorStore, update_priors

N_PROCS, N_UPDATES = 8, 5
SHARED = "f" * 64   # every process also offers this scan: it must be counted once

_WORKER = """
import sys
from bayes.priors import update_priors, ScanEntry
path, proc, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
for k in range(n):
    h = f"{proc:032x}{k:032x}"
    update_priors(path, [ScanEntry(h, f"p{proc}-{k}.png", objects=({"cube": 1.0},),
                                   faces=({"square": 0.5, "rectangle": 0.5},))], label="cube")
    if k == n // 2:
        update_priors(path, [ScanEntry("%s", "shared.png", objects=({"box": 1.0},))], label="box")
""" % SHARED


def test_concurrent_updaters_lose_no_count(tmp_path):
    path = tmp_path / "priors.json"
    update_priors(path, [])          # create from the defaults
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    procs = [subprocess.Popen([sys.executable, "-c", _WORKER, str(path), str(i), str(N_UPDATES)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for i in range(N_PROCS)]
    # meanwhile the store must always read as a valid store (atomic replace)
    reads = 0
    while any(p.poll() is None for p in procs):
        PriorStore.load(path)
        reads += 1
        time.sleep(0.002)
    for p in procs:
        out, err = p.communicate()
        assert p.returncode == 0, err.decode()
    store = PriorStore.load(path)
    n = N_PROCS * N_UPDATES
    assert store.counts("object")["cube"] == n
    assert store.counts("object")["box"] == 1.0
    assert store.counts("face")["square"] == n * 0.5
    assert len(store.history) == n + 1 and len(store.scans) == n + 1
    assert reads > 0
    # no temp file left behind, only the store and its lock
    assert sorted(p.name for p in tmp_path.iterdir()) == ["priors.json", "priors.json.lock"]
    json.loads(path.read_text())
