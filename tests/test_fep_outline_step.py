"""The segmenter's outline step around the outlines: completeness (segment._complete)."""
import numpy as np

from perception.features import Plane
from perception.completeness import _complete, _holes
from perception.segment import SegmentParams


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


def test_complete_equals_the_mask_form_on_random_scenes():
    """_complete (flat ring indices, shared hole rings) gives the mask form's answer on
    random label images with dropouts, big holes inside and between faces, nearer and
    farther occluders and faces at the border."""
    from perception.camera import Intrinsics, viewing_rays
    from perception.sensor import KINECT_V1_NOISE
    from _reference import _complete_masks
    p = SegmentParams()
    rng = np.random.default_rng(23)
    h, w = 90, 120
    K = Intrinsics(fx=100.0, fy=100.0, cx=w / 2 - 0.5, cy=h / 2 - 0.5, width=w, height=h)
    rays = viewing_rays(K)
    answers = []
    for trial in range(40):
        labels = np.full((h, w), -1, np.int32)
        nf = int(rng.integers(1, 5))
        for f in range(nf):
            y, x = int(rng.integers(0, h - 10)), int(rng.integers(0, w - 10))
            labels[y:y + int(rng.integers(8, 50)), x:x + int(rng.integers(8, 60))] = f
        valid = rng.random((h, w)) > 0.03 * (trial % 3)       # dropouts
        for _ in range(int(rng.integers(0, 4))):               # big holes
            y, x = int(rng.integers(0, h - 8)), int(rng.integers(0, w - 8))
            valid[y:y + int(rng.integers(4, 14)), x:x + int(rng.integers(4, 14))] = False
        labels[~valid] = -1
        z = np.where(valid, rng.uniform(0.9, 1.1, (h, w)), np.nan).astype(np.float32)
        y, x = int(rng.integers(0, h - 10)), int(rng.integers(0, w - 10))
        z[y:y + 10, x:x + 10] = 0.5                            # a nearer occluder
        holes = _holes(valid, 100.0, 1.0, p)
        plane = Plane(np.array([0.0, 0.0, -1.0]), 1.0, np.array([0.0, 0.0, 1.0]), 100, 0.0)
        for f in range(nf):
            pix = np.flatnonzero(labels.reshape(-1) == f)
            if not len(pix):
                continue
            for ry in (rays, None):
                got = _complete(pix, labels, f, plane, z, valid, holes, ry, 100.0,
                                KINECT_V1_NOISE, p)
                want = _complete_masks(pix, labels, f, plane, z, valid, holes, ry, 100.0,
                                       KINECT_V1_NOISE, p)
                assert got == want
                answers.append(got)
    assert 0 < sum(answers) < len(answers)                # both answers occur
