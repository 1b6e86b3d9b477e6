"""The segmenter's outline step around the outlines: completeness (segment._complete)."""
import numpy as np

from perception.features import Plane
from perception.segment import SegmentParams, _complete, _holes


def _scene(hole_inside: bool):
    """Face 1 (a 60 px square) and face 2 beside it; a 20 px hole inside face 1, or on
    the seam of the two faces (then it is a crease, not a hole in face 1)."""
    labels = np.zeros((100, 120), np.int32)
    labels[20:80, 20:80] = 1
    labels[20:80, 80:110] = 2
    valid = np.ones(labels.shape, bool)
    if hole_inside:
        valid[40:60, 40:60] = False
    else:
        valid[40:60, 70:90] = False
    labels[~valid] = -1
    z = np.where(valid, 1.0, np.nan).astype(np.float32)
    pix = np.flatnonzero(labels.reshape(-1) == 1)
    return pix, labels, z, valid


def test_complete_shares_hole_rings_within_a_scan_only():
    """_complete computes each big hole's ring once per scan (its hole labels): a hole
    inside the face makes it incomplete, the same hole label on another scan's seam does
    not (no ring carried over from the previous scan), and a repeat call on a scan gives
    the first call's answer."""
    p = SegmentParams()
    plane = Plane(np.array([0.0, 0.0, -1.0]), 1.0, np.array([0.0, 0.0, 1.0]), 100, 0.0)
    results = []
    for inside in (True, False, True, False):
        pix, labels, z, valid = _scene(inside)
        holes = _holes(valid, 100.0, 1.0, p)
        assert holes[0].max() == 1                     # one hole, label 1, in both scans
        first = _complete(pix, labels, 1, plane, z, valid, holes, None, 100.0, None, p)
        again = _complete(pix, labels, 1, plane, z, valid, holes, None, 100.0, None, p)
        assert first == again
        holes[3].clear()                               # the same without the shared rings
        fresh = _complete(pix, labels, 1, plane, z, valid, holes, None, 100.0, None, p)
        assert first == fresh
        results.append(first)
    assert results == [False, True, False, True]
