"""Shared pytest fixtures of Wreath (owner: synth engineer).

Synthetic scans (:class:`perception.synth.SynthScan`, fixed seeds, rendered once
per session and cached; about 30-100 ms each, only when a test asks for them):

===================  ==========================================================
fixture              scene (camera at ``distance_m`` from the object centre,
                     elevation 35 deg, azimuth 30 deg unless said otherwise)
===================  ==========================================================
``synth_box``        box 0.3 x 0.2 x 0.1 m (w, d, h), yaw 10 deg, 1.0 m
``synth_cube``       cube 0.2 m, yaw 20 deg, 1.0 m
``synth_prism``      rhombus prism a = b = 0.2 m, alpha = 60 deg, h = 0.12 m, yaw 15 deg, 1.0 m
``synth_rhomboid``   rhomboid prism a = 0.25, b = 0.15, alpha = 50 deg, h = 0.1 m, yaw 25 deg, 1.1 m
``synth_cylinder``   cylinder r = 0.08 m, h = 0.2 m, 1.0 m
``synth_sphere``     sphere r = 0.1 m, 1.0 m
``synth_scene``      box, cylinder, sphere and a rhombus prism on the table at 1.3 m;
                     the box and the prism are partly occluded (``complete`` false)
``synth_plane``      the bare table seen straight down (elevation 90) from 1.0 m
===================  ==========================================================

Each comes with Kinect v1 noise (``noise="kinect"``, seed 0); append ``_clean``
for exact depth (``noise="none"``), e.g. ``synth_box_clean``.
``synth_factory(kind, noise="kinect", seed=0, **render_kwargs)`` makes (and
caches) other variants of these scenes; ``real_dir`` is the folder of real
scans (``../shared/data/real`` beside the repository) and skips the test when
it is absent; ``real_scan(rel)`` loads one real scan below it (skipping
likewise); ``synth_box_png`` is a directory holding ``box.png`` with its
sidecar ``box.json``, ``box.truth.json`` and ``box.labels.png`` written by
``wreath synth box``.
"""
from __future__ import annotations

from pathlib import Path

import pytest

#: Real scans, read-only; CI clones the repository beside ``shared/``.
REAL_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def real_dir() -> Path:
    """Folder of the real scans; skips the test when it is not there."""
    if not REAL_DIR.is_dir():
        pytest.skip(f"real scans not found at {REAL_DIR}")
    return REAL_DIR


@pytest.fixture(scope="session")
def real_scan():
    """Loader of one real scan by its path below the real-scan folder.

    ``real_scan("pcl/milk.pcd")`` returns :func:`perception.io.load_scan` of
    that file and skips the test when the file is not there.
    """
    from perception.io import load_scan

    def load(rel: str):
        path = REAL_DIR / rel
        if not path.exists():
            pytest.skip(f"real data not present: {path}")
        return load_scan(path)
    return load


def _objects(kind: str):
    from perception.synth import SynthObject as O
    if kind == "box":
        return [O("box", (0.3, 0.2, 0.1), yaw_deg=10.0)], {"distance_m": 1.0}
    if kind == "cube":
        return [O("cube", (0.2,), yaw_deg=20.0)], {"distance_m": 1.0}
    if kind == "prism":
        return [O("prism", (0.2, 0.2, 0.12), angle_deg=60.0, yaw_deg=15.0)], {"distance_m": 1.0}
    if kind == "rhomboid":
        return [O("prism", (0.25, 0.15, 0.1), angle_deg=50.0, yaw_deg=25.0)], {"distance_m": 1.1}
    if kind == "cylinder":
        return [O("cylinder", (0.08, 0.2))], {"distance_m": 1.0}
    if kind == "sphere":
        return [O("sphere", (0.1,))], {"distance_m": 1.0}
    if kind == "scene":
        return [O("box", (0.25, 0.15, 0.1), position_m=(0.0, -0.12), yaw_deg=20.0),
                O("cylinder", (0.05, 0.18), position_m=(-0.05, 0.12)),
                O("sphere", (0.07,), position_m=(0.2, 0.1)),
                O("prism", (0.12, 0.12, 0.08), angle_deg=55.0, position_m=(-0.22, -0.05),
                  yaw_deg=10.0)], {"distance_m": 1.3}
    if kind == "plane":
        return [], {"distance_m": 1.0, "elevation_deg": 90.0}
    raise KeyError(f"no synthetic fixture scene {kind!r}")


_CACHE: dict = {}


def _make(kind: str, noise="kinect", seed: int = 0, **kwargs):
    from perception.synth import render_scene
    objects, defaults = _objects(kind)
    opts = {"elevation_deg": 35.0, "azimuth_deg": 30.0, **defaults, **kwargs}
    key = (kind, repr(noise), seed, tuple(sorted(opts.items())))
    if key not in _CACHE:
        _CACHE[key] = render_scene(objects, noise=noise, seed=seed, **opts)
    return _CACHE[key]


@pytest.fixture(scope="session")
def synth_factory():
    """``make(kind, noise="kinect", seed=0, **render_scene_kwargs) -> SynthScan`` (cached).

    ``kind`` is one of box, cube, prism, rhomboid, cylinder, sphere, scene, plane.
    """
    return _make


def _fixture(kind: str, noise: str, name: str):
    def f():
        return _make(kind, noise)
    f.__doc__ = f"SynthScan of the {kind!r} fixture scene with noise={noise!r}, seed 0."
    return pytest.fixture(scope="session", name=name)(f)


for _kind in ("box", "cube", "prism", "rhomboid", "cylinder", "sphere", "scene", "plane"):
    globals()[f"synth_{_kind}"] = _fixture(_kind, "kinect", f"synth_{_kind}")
    globals()[f"synth_{_kind}_clean"] = _fixture(_kind, "none", f"synth_{_kind}_clean")
del _kind


@pytest.fixture(scope="session")
def synth_box_png(tmp_path_factory) -> Path:
    """A folder with ``box.png`` (+ ``box.json``, ``box.truth.json``, ``box.labels.png``)
    written by ``wreath synth box --size 0.3 0.2 0.1 --distance 1.0 --seed 0``."""
    from bayes.cli import main
    d = tmp_path_factory.mktemp("synth_box_png")
    status = main(["synth", "box", "--size", "0.3", "0.2", "0.1", "--distance", "1.0",
                   "--seed", "0", "--out", str(d / "box.png")])
    if status != 0:
        pytest.fail(f"wreath synth box exited with status {status}")
    return d


def pytest_sessionstart(session):
    """No kernel runs with stale shared code (perception.warmup.clear_stale_caches)."""
    from perception.warmup import clear_stale_caches
    clear_stale_caches()
