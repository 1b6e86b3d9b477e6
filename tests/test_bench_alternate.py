"""bench/alternate.py: an earlier revision's perception package beside this tree's."""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def alternate(monkeypatch):
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs git and the repository's history")
    monkeypatch.syspath_prepend(str(REPO / "bench"))
    import alternate as mod
    yield mod
    for name in [n for n in sys.modules if n == "perception_rev" or n.startswith("perception_rev.")]:
        del sys.modules[name]


def test_a_revision_imports_as_its_own_package(alternate, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "path", list(sys.path))       # import_revision appends to it
    rev = alternate.import_revision("HEAD", tmp_path)
    assert rev.__name__ == "perception_rev"
    assert Path(rev.__file__).parent == tmp_path / "perception_rev"
    import perception.segment as ours
    import perception_rev.segment as theirs
    assert theirs.segment_depth is not ours.segment_depth
    # every module of the copy imports the copy, never this tree's package
    for f in (tmp_path / "perception_rev").rglob("*.py"):
        text = f.read_text()
        assert "from perception." not in text and "import perception\n" not in text, f.name
    from perception.synth import SynthObject, render_scene
    scan = render_scene([SynthObject("box", (0.2, 0.15, 0.1))], distance_m=1.0, noise="none",
                        seed=0)
    seg = theirs.segment_depth(scan.cloud(), scan.intrinsics, params={"outlines": False})
    assert type(seg).__module__.startswith("perception_rev.")
    assert len(seg.objects) == 1 and np.isfinite(seg.objects[0].faces[0].plane.normal).all()


def test_alternate_reverses_the_order_every_other_round(alternate):
    calls = []
    out = alternate.alternate({"a": lambda r: calls.append(("a", r)) or {"ms": r},
                               "b": lambda r: calls.append(("b", r)) or {"ms": 10 + r}}, 3)
    assert calls == [("a", 0), ("b", 0), ("b", 1), ("a", 1), ("a", 2), ("b", 2)]
    assert out == {"a": {"ms": [0, 1, 2]}, "b": {"ms": [10, 11, 12]}}


def test_an_unknown_revision_is_a_one_line_exit(alternate, tmp_path):
    with pytest.raises(SystemExit, match="git archive 'no-such-rev' failed"):
        alternate.import_revision("no-such-rev", tmp_path)


def test_the_real_speed_scans_are_organized_640x480_with_intrinsics(monkeypatch):
    monkeypatch.syspath_prepend(str(REPO / "bench"))
    import common
    if not common.REAL_DIR.exists():
        pytest.skip("../shared/data/real is absent")
    scans = common.real_scans()
    assert set(scans) == {"milk", "grabber", "TUM"}
    for sc in scans.values():
        assert sc.points_m.shape == (480, 640, 3) and sc.intrinsics is not None
