"""Multi-object scenes and the support choice: objects apart, curved contacts, the table under a mug."""
from __future__ import annotations

import numpy as np
import pytest

from perception.pipeline import segment_scan
from perception.segment import segment_depth
from perception.synth import random_scene

NO_OUTLINES = {"outlines": False}


def owners(scan, seg) -> list:
    """The detected object holding most of each truth object's measured pixels (None: none)."""
    oid = seg.maps["objects"]
    measured = np.isfinite(scan.depth_m)
    out = []
    for o in scan.truth["objects"]:
        m = (scan.object_ids == o["id"]) & measured
        ids, cnt = np.unique(oid[m][oid[m] >= 0], return_counts=True)
        out.append(int(ids[np.argmax(cnt)]) if len(ids) else None)
    return out


def test_table_under_the_mug_is_the_support_not_the_wall(real_dir):
    # PCL's cylinder-segmentation input: a mug on a table, a wall and shelf behind.
    # The wall lies below the table's extended plane (seen past the table's far edge);
    # it must not disqualify the table, and the mug is one object with a curved side.
    from perception.io import load_scan
    path = real_dir / "pcl" / "table_scene_mug_stereo_textured.pcd"
    if not path.exists():
        pytest.skip(f"{path} missing")
    seg = segment_scan(load_scan(path), params=NO_OUTLINES)
    assert seg.support is not None
    assert seg.support.normal[1] < -0.7                    # the table faces up
    assert seg.support.n_points > 80_000
    mugs = [o for o in seg.objects if o.curved]
    assert len(mugs) == 1
    (mug,) = mugs
    cyl = max(mug.curved, key=lambda c: len(c.points_m)).cylinder
    assert cyl is not None
    assert 0.025 < cyl.radius_m < 0.06                     # a mug, about 8 cm across
    # it stands on the table: its axis is along the table normal
    assert abs(float(np.dot(cyl.axis, seg.support.normal))) > np.cos(np.deg2rad(20))


@pytest.mark.parametrize("seed", [1077])
def test_ball_before_a_can_is_its_own_object(seed):
    # a ball standing in front of a cylinder touches it in the image across a depth gap:
    # two curved regions in image contact are one object only on a continuous surface
    scan = random_scene(seed, n_objects=2, distance_m=(0.7, 1.5), noise="kinect")
    kinds = sorted(o["kind"] for o in scan.truth["objects"])
    assert kinds == ["cylinder", "sphere"]
    seg = segment_depth(scan.cloud(), scan.intrinsics, params=NO_OUTLINES)
    got = owners(scan, seg)
    assert None not in got and len(set(got)) == 2
    assert len(seg.objects) == 2
