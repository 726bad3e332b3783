"""Job functions for the runner tests (``test_runner.py``, ``test_cluster.py``).

They live in a module of their own so that local processes and Dask workers import them by
name, as they would a pcle job function.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path


def square(x: int) -> int:
    return x * x


def plus(x: int, dep: int) -> int:
    return x + dep


def fail_once(arg: tuple[str, int]) -> int:
    """Raise on the first attempt (no marker yet), succeed on the second."""
    marker, x = arg
    if not os.path.exists(marker):
        Path(marker).write_text("tried\n")
        raise RuntimeError("first attempt fails")
    return x


def always_fail(x: int) -> int:
    raise ValueError(f"bad {x}")


def kill_once(arg: tuple[str, int]) -> int:
    """SIGKILL the worker process that runs it, the first time (a worker dying mid-job)."""
    marker, x = arg
    if not os.path.exists(marker):
        Path(marker).write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return 10 * x


def nap(x: int) -> int:
    """Take a moment (long enough that two workers overlap), then return ``x``."""
    import time

    time.sleep(0.05)
    return x


def leave_file(arg: tuple[str, float]) -> str:
    """Sleep, then write a file (work left behind for a task that comes ``after`` this one)."""
    import time

    path, delay_s = arg
    time.sleep(delay_s)
    Path(path).write_text("drawn\n")
    return "result nobody takes"


def find_file(path: str) -> bool:
    """Whether the file is there (takes its payload alone: an ``after`` result passed to it is a TypeError)."""
    return os.path.exists(path)


def find_file_plus(arg: tuple[str, int], dep: int) -> tuple[bool, int]:
    """The file's presence and ``x + dep`` (one real need, one ``after``)."""
    path, x = arg
    return os.path.exists(path), x + dep
