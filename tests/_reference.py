"""Plain reference forms of segmentation helpers, shared by the tests.

The production code keeps one fast path per function; these are the definitions
(or the earlier mask-based forms) that the tests compare it with, bit for bit.
"""
from __future__ import annotations

import cv2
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


def _blob_labels(rng, shape, k, missing=0.15, sigma=2.0):
    """Label image with runs and blobs (smoothed noise, argmax), -1 on a fraction."""
    f = np.stack([cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), sigma)
                  for _ in range(k)])
    lab = np.argmax(f, axis=0).astype(np.int32)
    hole = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), sigma)
    lab[hole < np.quantile(hole, missing)] = -1
    return lab


def _nearest_whole_image(seg, valid, max_px):
    """_nearest_segment's definition: one distance transform over the whole image."""
    unl = seg < 0
    dist, lab = cv2.distanceTransformWithLabels(unl.view(np.uint8), cv2.DIST_L2, 3,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    ci = np.flatnonzero(valid & unl & (dist <= max_px))
    seg_of_zero = seg[~unl]
    if len(ci) == 0 or len(seg_of_zero) == 0:
        return np.zeros(0, np.int64), np.zeros(0, seg.dtype)
    return ci, seg_of_zero[lab.reshape(-1)[ci] - 1]
