"""Compiled kernels of the loop's hot path: numba's ``njit`` with the project's settings.

Every kernel of the control tick, the physics step and the frame path is declared with
:func:`kernel`, so that all of them share one set of choices:

- ``cache=True``: the machine code is kept in pcle's cache folder
  (:func:`pcle_cli.cache_dir.cache_root`), under ``numba/<tag>`` with ``<tag>`` a hash of the
  sources of every module in :data:`KERNEL_MODULES` (:func:`kernel_sources_tag`), so only the
  first run on a machine compiles. A warm start costs about 0.3 s to import numba and 0.3 s to
  set up its code generator, then about 2 ms per kernel (measured on this project's 2-core
  machine).
- ``fastmath=False``: IEEE arithmetic in the order written, no reassociation and no fused
  multiply-adds, so a kernel gives the same bits on every machine with the same libm; runs
  stay byte-for-byte reproducible (DESIGN §8).
- ``error_model="numpy"``: a division by zero gives ``inf``/``nan`` as in NumPy instead of
  raising, so the safety monitor's finiteness checks see it.
- ``nogil=True``: a kernel releases the GIL (a GUI or ROS thread keeps running).

Rules the kernels follow:

- A kernel may call the kernels of other modules. numba keys a cached function by its own
  module's source alone, so a caller's machine code would outlive a change in a kernel it
  calls in another module; the folder keyed by the sources of all kernel modules makes any
  change to any of them a new folder (every kernel compiles again once). Before, the rule was
  "own module only", and ``frameworks/compose_kernels.py`` held line-for-line copies of four
  kernels. ``NUMBA_CACHE_DIR``, when set, is the parent of that folder instead; with
  ``PCLE_CACHE_DIR=off`` numba keeps its own ``__pycache__`` (and the old caveat applies).
- Few, large kernels over state arrays fixed at setup, with few arguments: inside the loop a
  kernel call costs about 8 us instead of about 1 us in a warm benchmark, because the render
  and the physics evict the caches between ticks (measured in issue 15's fourth round).
- Each kernel keeps the Python code it replaced, or an equivalent reference, and a test that
  the two agree to rounding (``tests/test_kernels_*.py``).
- A loop over an image that adds into per-column arrays allocates them itself, of the length
  the loop runs over (``w`` of ``h, w = img.shape``). Passed in as arguments, LLVM must assume
  that they may overlap the image and leaves the loop scalar; sized from another shape entry
  (equal, but not known to be) it does the same. Measured in issue 15's twelfth round: the image
  statistics 22 against 12 us on a 181 x 181 frame, CR's row loops 78 and 62 against 24 us.

``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (for a debugger; slow).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from pcle_cli.cache_dir import cache_root

#: Every module that declares kernels (``tests/test_kernels_framework.py`` checks the list against
#: the sources); their sources together key the cache folder.
KERNEL_MODULES: tuple[str, ...] = (
    "control.admittance", "control.hybrid", "control.qp_kernels", "control.safety_kernels", "control.teleop",
    "focus.cr", "focus.metrics", "focus.step_judge", "frameworks.compose_kernels",
    "operator.model", "operator.path", "operator.perception", "operator.tremor", "operator.vision",
    "sim.mtm_kernels", "sim.output_grid", "sim.robot_kernels", "sim.tissue_kernels", "trial.csv_kernels",
    "trial.devices_kernels", "trial.velocity_chain",
    "jit",
)


def kernel_sources_tag(root: Path | None = None) -> str:
    """A hash of the sources of :data:`KERNEL_MODULES` under the package folder ``root`` (nothing imported)."""
    root = Path(__file__).resolve().parent if root is None else Path(root)
    digest = hashlib.sha256()
    for name in KERNEL_MODULES:
        path = root.joinpath(*name.split(".")).with_suffix(".py")
        digest.update(name.encode("utf-8") + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def _set_cache_folder() -> None:
    """Point numba's cache at ``<cache root or $NUMBA_CACHE_DIR>/numba/<tag>`` before any kernel is declared.

    Through the environment, because numba re-reads its configuration from it before each
    compilation (and pool processes inherit it).
    """
    parent = os.environ.get("PCLE_NUMBA_PARENT") or os.environ.get("NUMBA_CACHE_DIR")
    if not parent:
        root = cache_root()
        if root is None:
            return
        parent = str(root / "numba")
    os.environ["PCLE_NUMBA_PARENT"] = parent  # a child process keeps the parent, not the tagged folder
    os.environ["NUMBA_CACHE_DIR"] = str(Path(parent) / kernel_sources_tag())


_set_cache_folder()

import numba  # noqa: E402  (after the cache folder is set)
import numba.core.config  # noqa: E402

numba.core.config.reload_config()  # numba imported earlier (by the user): take the folder now

F = TypeVar("F", bound=Callable[..., Any])

#: The options every kernel is compiled with (see the module docstring).
KERNEL_OPTIONS: dict[str, Any] = {"cache": True, "fastmath": False, "error_model": "numpy", "nogil": True}


def kernel(fn: F) -> F:
    """Compile ``fn`` as a hot-path kernel (``numba.njit`` with :data:`KERNEL_OPTIONS`)."""
    return numba.njit(**KERNEL_OPTIONS)(fn)  # type: ignore[no-any-return]


def argument_kinds(args: tuple[Any, ...]) -> tuple[Any, ...]:
    """What numba's type of each argument depends on: an array's dtype, dimensions, layout,
    writeability and alignment; the type of anything else (cheaper than numba's typeof)."""
    return tuple((a.dtype.num, a.ndim, a.flags.c_contiguous, a.flags.f_contiguous, a.flags.writeable, a.flags.aligned)
                 if type(a) is np.ndarray else type(a) for a in args)


def entry_point(dispatcher: Any, args: tuple[Any, ...]) -> Any:
    """The compiled entry of kernel ``dispatcher`` for the types of ``args`` (the dispatcher itself if none).

    numba's dispatcher works out the type of every argument on every call (~0.1 us an array
    argument, most of a 29-argument call's cost in the loop); the compiled entry point only
    unboxes them. It checks an array's dtype but not its dimensions or layout, so it is only
    called with arguments of the types it was looked up for: the same buffers, or ones the
    owners make the same way (C-contiguous float64). A caller whose buffers may be replaced
    checks their kinds (:func:`argument_kinds`) again whenever they may have changed, and looks
    the entry up again if they did. Look it up after a first call through the dispatcher (which
    compiles or loads the overload); before that it returns the dispatcher.
    """
    overloads = getattr(dispatcher, "overloads", None)
    if overloads is None:  # NUMBA_DISABLE_JIT: a plain function
        return dispatcher
    compiled = overloads.get(tuple(dispatcher.typeof_pyval(a) for a in args))
    return dispatcher if compiled is None else compiled.entry_point
