"""Where a run was made: the software and CPU facts that its bytes depend on.

pcle's runs are deterministic: the same seed and profile give the same files, byte for byte,
on the same software (docs/determinism.md). What "the same software" means is what this module
reports: the Python and package versions, numpy's SIMD dispatch targets (its float64 ``sin``,
``cos``, ``exp`` have per-target implementations), the BLAS build and the kernel set it chose for
this CPU (its products' order of operations), the CPU numba compiles the kernels for, and zlib (which deflates ``frames.npz``). Every run directory keeps it in
``environment.json``, beside ``timing.json``; neither is part of the deterministic set.
``pcle bench --json`` reports it in its ``machine`` block, and a study in ``study.json``'s
``timing``.

Reading it costs about 15 ms once per process (package metadata), and nothing after.
"""

from __future__ import annotations

import copy
import functools
import importlib.metadata
import os
import platform
import sys
import zlib
from typing import Any

import numpy as np

#: Distributions whose versions a run's numbers can depend on (those not installed are left out).
PACKAGES: tuple[str, ...] = ("pcle", "numpy", "scipy", "numba", "llvmlite", "opencv-python-headless",
                             "opencv-python", "pybullet", "daqp", "qpsolvers", "statsmodels", "pydantic", "pyyaml")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else what :mod:`platform` knows).

    ``platform.processor()`` is asked only when ``/proc/cpuinfo`` names no model: on Linux it runs
    ``uname -p`` (about 9 ms). No host name, user or path is recorded.
    """
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def _numpy_simd() -> list[str]:
    """The numpy dispatch targets this CPU runs (the highest one is used where a loop has several)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy < 2
        try:
            from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__  # type: ignore[no-redef]
        except ImportError:
            return []
    return [t for t in __cpu_dispatch__ if __cpu_features__.get(t, False)]


def _blas() -> str | None:
    """numpy's BLAS as its build recorded it (name, version and configuration when known)."""
    try:
        blas = np.__config__.CONFIG["Build Dependencies"]["blas"]  # type: ignore[attr-defined]
    except (AttributeError, KeyError, TypeError):
        return None
    text = blas.get("openblas configuration") or f"{blas.get('name')} {blas.get('version')}"
    return str(text).strip()


def _blas_core() -> str | None:
    """The kernel set OpenBLAS picked for this CPU at load time (DYNAMIC_ARCH builds), or ``None``.

    Asked of the OpenBLAS library that numpy loaded (found in ``/proc/self/maps``, so Linux
    only) through its ``openblas_get_corename`` entry point, under the names that the
    ``scipy-openblas`` wheels and plain OpenBLAS export.
    """
    import ctypes

    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            libs = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and ".so" in line})
    except OSError:
        return None
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename64_",
                     "openblas_get_corename"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                core = fn()
                return core.decode("ascii", "replace") if core else None
    return None


def _numba_cpu() -> str | None:
    """The CPU that numba's kernels are compiled for (LLVM's name of the host)."""
    try:
        import llvmlite.binding as llvm
    except ImportError:
        return None
    return str(llvm.get_host_cpu_name())


@functools.cache
def _environment() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "python_build": " ".join(platform.python_build()),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "cores_n": os.cpu_count(),
        "byteorder": sys.byteorder,
        "numpy_simd": _numpy_simd(),
        "blas": _blas(),
        "blas_core": _blas_core(),
        "numba_cpu": _numba_cpu(),
        "zlib": zlib.ZLIB_RUNTIME_VERSION,
        "packages": {name: v for name in PACKAGES if (v := _version(name)) is not None},
    }


def environment() -> dict[str, Any]:
    """The facts a run's bytes depend on, as one JSON-ready dict (a new copy each call)."""
    return copy.deepcopy(_environment())
