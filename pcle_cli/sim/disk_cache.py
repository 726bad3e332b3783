"""Arrays cached on disk under the user's cache directory (drawn textures), shared by processes.

Where: :func:`pcle_cli.cache_dir.cache_root` (``$PCLE_CACHE_DIR`` when set, else the user's cache
directory, ``~/.cache/pcle`` on Linux). ``PCLE_CACHE_DIR=off`` (or ``0``, ``none``) turns the
cache off: every process draws its own.

How: one raw ``.npy`` file per entry, named by a SHA-256 key of what the array depends on (a
version tag, the seed and every parameter). A writer saves into a temporary file in the same
folder and moves it into place with ``os.replace``, so a reader sees a whole file or none; two
processes that miss at the same time both draw the same bytes and the second rename simply
replaces the first (a process that has the old file mapped keeps reading it). Readers map the
file read-only (``numpy.load(mmap_mode="r")``): pages are read when touched, so a trial that
scans a few millimetres of a 6.4 mm texture reads only that part. A file whose size does not
match what the caller expects is treated as absent and rewritten.

Size: after each write the least recently used entries are removed until the folder holds at
most ``$PCLE_CACHE_MAX_MB`` (default 4096 MB, about 18 textures of the default profile).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pcle_cli.cache_dir import cache_root

#: Default bound on the cache folder's size, MB (assumption: a study of 14 participants uses 14 textures).
DEFAULT_MAX_MB = 4096


def cache_key(**parts: Any) -> str:
    """A stable hex key of JSON-serialisable parts (sorted keys, floats by their repr)."""
    text = json.dumps(parts, sort_keys=True, default=repr, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:32]


def _max_bytes() -> int:
    try:
        mb = float(os.environ.get("PCLE_CACHE_MAX_MB", DEFAULT_MAX_MB))
    except ValueError:
        mb = DEFAULT_MAX_MB
    return int(max(mb, 0.0) * 1e6)


def cached_array(kind: str, key: str, size: int, build: Callable[[], np.ndarray]) -> np.ndarray:
    """The 1-D float32 array of ``size`` elements stored under ``kind/key``, built and stored on a miss.

    Returns a read-only memory map of the cached file, or ``build()``'s array itself when the
    cache is off or its folder cannot be written (a read-only home still runs).
    """
    root = cache_root()
    if root is None:
        return _checked(build(), size)
    folder = root / kind
    path = folder / f"{key}.npy"
    hit = _load(path, size)
    if hit is not None:
        try:
            os.utime(path)  # most recently used
        except OSError:
            pass
        return hit
    arr = _checked(build(), size)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{key}.", suffix=".tmp", dir=folder)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.save(fh, arr, allow_pickle=False)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        _evict(root, keep=path)
    except OSError:
        return arr
    hit = _load(path, size)
    return arr if hit is None else hit


def cached_text(kind: str, key: str, build: Callable[[], str]) -> str:
    """The text stored under ``kind/key.txt``, built and stored (atomically) on a miss.

    For small generated files whose generator is slow to import (the MTM's URDF needs scipy,
    about 0.35 s of start-up); ``build()``'s text itself when the cache is off or unwritable.
    """
    root = cache_root()
    if root is None:
        return build()
    folder = root / kind
    path = folder / f"{key}.txt"
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        pass
    text = build()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{key}.", suffix=".tmp", dir=folder)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        pass
    return text


def _checked(arr: np.ndarray, size: int) -> np.ndarray:
    arr = np.ascontiguousarray(arr, dtype=np.float32).reshape(-1)
    if arr.size != size:
        raise ValueError(f"cached array: built {arr.size} values, expected {size}")
    return arr


def _load(path: Path, size: int) -> np.ndarray | None:
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError):
        return None
    if arr.dtype != np.float32 or arr.ndim != 1 or arr.size != size:
        return None
    return arr


def _evict(root: Path, keep: Path) -> None:
    """Remove the least recently used entries until the cache fits :func:`_max_bytes`."""
    limit = _max_bytes()
    entries = []
    for p in root.glob("*/*.npy"):
        try:
            st = p.stat()
        except OSError:
            continue
        entries.append((st.st_mtime, st.st_size, p))
    total = sum(e[1] for e in entries)
    for _, size, p in sorted(entries):
        if total <= limit:
            break
        if p == keep:
            continue
        try:
            p.unlink()
            total -= size
        except OSError:
            pass
