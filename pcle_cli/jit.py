"""Compiled kernels of the loop's hot path: numba's ``njit`` with the project's settings.

Every kernel of the control tick, the physics step and the frame path is declared with
:func:`kernel`, so that all of them share one set of choices:

- ``cache=True``: the machine code is kept next to the module (``__pycache__``; numba falls
  back to its user cache when that folder is read-only), so only the first run on a machine
  compiles. A warm start costs about 0.3 s to import numba and 0.3 s to set up its code
  generator, then about 2 ms per kernel (measured on this project's 2-core machine).
- ``fastmath=False``: IEEE arithmetic in the order written, no reassociation and no fused
  multiply-adds, so a kernel gives the same bits on every machine with the same libm; runs
  stay byte-for-byte reproducible (DESIGN §8).
- ``error_model="numpy"``: a division by zero gives ``inf``/``nan`` as in NumPy instead of
  raising, so the safety monitor's finiteness checks see it.
- ``nogil=True``: a kernel releases the GIL (a GUI or ROS thread keeps running).

Rules the kernels follow:

- A kernel calls only kernels of its own module: numba's cache is keyed by the module's own
  source, so a change in another module's kernel would not invalidate a cached caller.
- Few, large kernels over state arrays fixed at setup, with few arguments: inside the loop a
  kernel call costs about 8 us instead of about 1 us in a warm benchmark, because the render
  and the physics evict the caches between ticks (measured in issue 15's fourth round).
- Each kernel keeps the Python code it replaced, or an equivalent reference, and a test that
  the two agree to rounding (``tests/test_kernels_*.py``).

``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (for a debugger; slow).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])

#: The options every kernel is compiled with (see the module docstring).
KERNEL_OPTIONS: dict[str, Any] = {"cache": True, "fastmath": False, "error_model": "numpy", "nogil": True}


def kernel(fn: F) -> F:
    """Compile ``fn`` as a hot-path kernel (``numba.njit`` with :data:`KERNEL_OPTIONS`)."""
    return numba.njit(**KERNEL_OPTIONS)(fn)  # type: ignore[no-any-return]
