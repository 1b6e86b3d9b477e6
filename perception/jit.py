"""The decorator of Wreath's compiled kernels.

Kernels are small loops over the points of one face (FEP side fits, spacing
searches, FIO walks) that numpy would spread over hundreds of calls on short
arrays.  They are compiled by numba (``nopython``, one thread, no fast-math, so
the float arithmetic is IEEE and in the order written) and cached on disk beside
their module, so only a fresh install pays the compile (about a second per
kernel, once).  Only the ``*_kernels`` modules import this one, and the
modules that use them import those inside the functions that call them, so
``import perception.fep`` does not import numba.  :func:`fma` gives kernels the fused
multiply-add with which BLAS routines they reproduce were compiled.

No kernel may call itself: numba's on-disk cache cannot reload a recursive
function (the process that loads it crashes; seen with numba 0.65), so a recursion
is written as a loop over an explicit stack (``tests/test_layers.py`` checks).

numba keys each kernel's cache entry on the stamp (modification time and size) of
the file that defines the kernel only, not on the code it calls from other modules:
a change to :func:`fma` here does not invalidate the cached kernels of the
``*_kernels`` modules that use it, which would go on loading their old machine code
(likewise for :mod:`perception.numeric_kernels`).  ``wreath compile`` and each test
session therefore first delete the cache files older than these two modules
(:func:`perception.warmup.clear_stale_caches`).

Examples
--------
>>> import numpy as np
>>> from perception.jit import njit
>>> @njit(cache=False)           # (a doctest has no file to cache beside)
... def total(x):
...     s = 0.0
...     for v in x:
...         s += v
...     return s
>>> total(np.arange(4.0))
6.0
"""
from __future__ import annotations

import numba
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["njit", "fma"]


def njit(func=None, **options):
    """``numba.njit`` with Wreath's options: on-disk cache, no fast-math, no parallel.

    Use bare (``@njit``), with numba options (``@njit(inline="always")``), or with an
    explicit signature (``@njit("float64(float64[::1])")``: compiled for those types
    only, so calls from other kernels with constant arguments reuse it instead of
    compiling a specialisation for their literal types).
    """
    opts = {"cache": True, "fastmath": False, "parallel": False, **options}
    if func is None:
        return lambda f: numba.njit(**opts)(f)
    if isinstance(func, str):
        return lambda f: numba.njit(func, **opts)(f)
    return numba.njit(**opts)(func)


@intrinsic
def fma(typingctx, a, b, c):
    """``a * b + c`` of three float64 with one rounding, in compiled code only.

    LLVM's ``llvm.fma.f64``: the CPU's fused multiply-add where it has one, the C
    library's ``fma`` otherwise -- exact either way.  (Kernels that reproduce a BLAS
    routine's bits need it where the routine was compiled with fused products.)
    """
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        dbl = ir.DoubleType()
        f = builder.module.declare_intrinsic("llvm.fma", [dbl], ir.FunctionType(dbl, [dbl] * 3))
        return builder.call(f, args)

    return sig, codegen
