"""Plain reference forms of segmentation helpers, shared by the tests.

The production code keeps one fast path per function; these are the definitions
(or the earlier mask-based forms) that the tests compare it with, bit for bit.
"""
from __future__ import annotations

import numpy as np

from perception import segment as sm


def _label_sums(labels_flat: np.ndarray, weights: np.ndarray, k: int):
    """Count and float64 sum of ``weights`` per label 0..k-1 (labels < 0 ignored).

    Sums per run of equal labels (``np.add.reduceat``), then per label: the
    components' depth sums as segment_depth took them before ``_kept_components``.
    """
    lab = np.asarray(labels_flat)
    if len(lab) == 0 or k == 0:
        return np.zeros(k, np.int64), np.zeros(k)
    starts, run_lab, run_len = sm._label_runs(lab)
    run_sum = np.add.reduceat(np.asarray(weights, np.float64), starts)
    mine = run_lab >= 0
    rl = run_lab[mine]
    cnt = np.bincount(rl, run_len[mine], minlength=k)[:k].astype(np.int64)
    return cnt, np.bincount(rl, run_sum[mine], minlength=k)[:k]
