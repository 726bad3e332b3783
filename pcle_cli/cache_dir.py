"""Where pcle keeps what it computes once per machine: drawn textures, the MTM's URDF, compiled kernels.

``$PCLE_CACHE_DIR`` when set, else ``platformdirs.user_cache_dir("pcle")`` (on Linux
``$XDG_CACHE_HOME/pcle``, by default ``~/.cache/pcle``). ``PCLE_CACHE_DIR=off`` (or ``0``,
``none``) turns the cache off. Users: :mod:`pcle_cli.sim.disk_cache` (arrays and texts) and
:mod:`pcle_cli.jit` (numba's machine code).
"""

from __future__ import annotations

import os
from pathlib import Path

_OFF = {"off", "0", "none", "false", "no"}


def cache_root() -> Path | None:
    """The cache folder, or ``None`` when caching is turned off (``PCLE_CACHE_DIR=off``)."""
    env = os.environ.get("PCLE_CACHE_DIR")
    if env is not None:
        if env.strip().lower() in _OFF:
            return None
        return Path(env).expanduser()
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("pcle", appauthor=False))
