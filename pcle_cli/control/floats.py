"""NumPy's small-vector operations on Python floats, bit for bit: helpers for the 200 Hz hot path.

At three to six elements numpy's per-call cost dominates the arithmetic, so the hand models,
the teleop mapping, the haptics, the velocity QP and the safety monitor work on lists of
Python floats. These helpers give exactly numpy's values (IEEE operations in the same order,
numpy's tie rules); tests/test_fast_paths.py and the modules' tests check them against numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

_F64 = np.dtype(np.float64)


def floats3(v: ArrayLike) -> list[float]:
    """A 3-vector as a list of Python floats (``np.asarray(v, dtype=float).reshape(3).tolist()``)."""
    if type(v) is np.ndarray and v.dtype is _F64 and v.shape == (3,):
        return v.tolist()
    if type(v) is list and len(v) == 3:
        return [float(a) for a in v]
    return np.asarray(v, dtype=float).reshape(3).tolist()


def rotate3(R: NDArray[np.float64], identity: bool, v: ArrayLike) -> list[float]:
    """``R @ v`` as floats; for the identity ``v + 0.0``, which is what BLAS returns for finite ``v``."""
    if identity:
        x, y, z = floats3(v)
        if math.isfinite(x + y + z):
            return [x + 0.0, y + 0.0, z + 0.0]
    return (R @ np.asarray(v, dtype=float)).tolist()


def clip(v: float, lo: float, hi: float) -> float:
    """``np.clip`` of one float with array bounds: ``min(max(v, lo), hi)``, ties (signed zeros) to the bound."""
    r = v if v > lo else lo
    return r if r < hi else hi
