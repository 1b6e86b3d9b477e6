"""Compile every numba kernel once, so that the first real scan does not wait for it.

A fresh install (or a fresh clone: numba keys its on-disk cache on the source
files' times) compiles each kernel of the ``*_kernels`` modules on its first
call -- about a minute for all of them, once.  :func:`warm_up` makes those
first calls on small synthetic scenes (depth scans with a box, a cylinder, a
sphere and several objects, with outlines; and their unorganized clouds through
Efficient RANSAC), so that the compiled code is in the cache before it is needed;
``make install`` runs it (``wreath compile``).

Examples
--------
>>> from perception.warmup import kernels                 # doctest: +SKIP
>>> sorted({name.split(".")[0] for name in kernels()})    # doctest: +SKIP
['fep_kernels', 'fio_kernels', 'numeric_kernels', 'shape_kernels', 'side_kernels']
"""
from __future__ import annotations

import importlib
import pkgutil
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["WarmUp", "kernels", "warm_up", "clear_stale_caches"]

#: Modules whose code numba compiles into the other kernel modules' machine code
#: (the ``fma`` intrinsic, the shared sums and sorts). numba keys a cached kernel on
#: its own file's stamp only, so a change to these would leave stale code cached.
SHARED_SOURCES = ("jit.py", "numeric_kernels.py")

#: Kernels off the pipeline, which the warm-up need not reach: the FIO's whole match
#: table (:func:`perception.fio._match_grid`; the walks read its entries one by one),
#: which the tests compare with the shifted-point test.
OFF_PIPELINE = frozenset({"fio_kernels.match_table"})


@dataclass(frozen=True)
class WarmUp:
    """What :func:`warm_up` compiled.

    Attributes
    ----------
    seconds : float
        Wall time of the warm-up (compiling, or loading from the cache).
    compiled : tuple of str
        ``module.kernel`` of every kernel with at least one compiled signature.
    missed : tuple of str
        Kernels of the pipeline that the warm-up's scenes did not reach (compiled on
        first use instead); :data:`OFF_PIPELINE` is not counted.
    """
    seconds: float
    compiled: tuple
    missed: tuple


def kernels() -> dict:
    """The numba kernels of the ``perception.*_kernels`` modules, by ``module.name``."""
    from numba.core.registry import CPUDispatcher
    pkg = importlib.import_module(__package__)
    out = {}
    for info in pkgutil.iter_modules(pkg.__path__):
        if not info.name.endswith("_kernels"):
            continue
        mod = importlib.import_module(f".{info.name}", __package__)
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == mod.__name__:
                out[f"{info.name}.{name}"] = obj
    return out


def clear_stale_caches() -> list:
    """Delete the numba cache files (``__pycache__/*_kernels.*.nbi``/``.nbc``) older than
    a module of :data:`SHARED_SOURCES`; return their names.

    numba would reload them as valid (their own source is unchanged) with the old
    shared code compiled in. ``wreath compile`` and the test session call this first.
    """
    from pathlib import Path
    pkg = Path(importlib.import_module(__package__).__file__).parent
    newest = max((pkg / name).stat().st_mtime for name in SHARED_SOURCES)
    stale = [f for f in (pkg / "__pycache__").glob("*_kernels.*.nb[ic]")
             if f.stat().st_mtime < newest]
    for f in stale:
        f.unlink(missing_ok=True)
    return sorted(f.name for f in stale)


def _scenes():
    from .synth import SynthObject, random_scene, render_scene
    yield render_scene([SynthObject("box", (0.3, 0.2, 0.1), yaw_deg=20.0)], distance_m=1.0, seed=1)
    yield render_scene([SynthObject("cylinder", (0.08, 0.2))], distance_m=1.0, seed=2)
    yield render_scene([SynthObject("sphere", (0.1,))], distance_m=1.0, seed=3)
    yield render_scene([SynthObject("prism", (0.2, 0.15, 0.1), yaw_deg=15.0)], distance_m=1.1, seed=5)
    yield random_scene(3, n_objects=3)
    yield render_scene([SynthObject("box", (0.2, 0.2, 0.2), yaw_deg=30.0)], distance_m=1.2,
                       noise="none", seed=4)


def warm_up() -> WarmUp:
    """Run the depth and cloud pipelines on small synthetic scenes; return what compiled.

    Returns
    -------
    WarmUp
    """
    from .cloud import segment_cloud
    from .segment import segment_depth
    clear_stale_caches()
    t0 = time.perf_counter()
    for scan in _scenes():
        cloud = scan.cloud()
        segment_depth(cloud, scan.intrinsics)
        pts = cloud.reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        segment_cloud(pts[::4])
    seconds = time.perf_counter() - t0
    ks = kernels()
    done = _reached(ks)
    return WarmUp(seconds, tuple(sorted(done)), tuple(sorted(set(ks) - done - OFF_PIPELINE)))


def _reached(ks: dict) -> set:
    """The kernels with a compiled signature and those their code calls, transitively.

    (A kernel called only from compiled code has no signature of its own when its
    caller was loaded from the cache: the call was compiled into the caller.)
    """
    key_of = {id(d): k for k, d in ks.items()}
    done = {k for k, d in ks.items() if d.signatures}
    todo = list(done)
    while todo:
        py = ks[todo.pop()].py_func
        for name in py.__code__.co_names:
            key = key_of.get(id(py.__globals__.get(name)))
            if key is not None and key not in done:
                done.add(key)
                todo.append(key)
    return done
