"""Atomic run directories under SIGKILL (issue 6): a killed run is never claimed as complete.

``pcle run`` keeps the trial in memory and builds the run directory under a hidden
``.tmp-<name>-*`` sibling (:func:`pcle_cli.atomic.atomic_dir`), which becomes ``--out`` only
after the ``COMPLETE`` marker is written. Two kills, each by SIGKILL (no handler, no cleanup):

- midway through a 30 s trial (while it simulates): nothing at all is left;
- while the run directory is being written: the hidden temporary directory is left, without
  a ``COMPLETE`` marker, and ``pcle report`` refuses it with exit code 2 and one line.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from cli_support import one_error_line

from pcle_cli.atomic import COMPLETE_MARKER

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").is_file() or os.name != "posix",
                                reason="needs POSIX signals and /proc")

#: CPU seconds after which the child is past its imports and world set-up (about 1.6 s of CPU
#: on this machine with numba's cache warm, more while it compiles) and inside the trial loop.
SIMULATING_CPU_S = 3.0


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a live process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _temp_dirs(parent: Path, name: str) -> list[Path]:
    return sorted(p for p in parent.glob(f".tmp-{name}-*") if p.is_dir())


def _start_run(out: Path, duration_s: float) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "pcle_cli", "run", "--framework", "hybrid-teleop", "--duration", str(duration_s),
         "--set", "task.side_mm=0.5", "--out", str(out), "--json"],
        cwd=out.parent, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def _kill(proc: subprocess.Popen[bytes]) -> int:
    os.kill(proc.pid, signal.SIGKILL)
    return proc.wait(timeout=30)


def _no_complete_dir(parent: Path) -> None:
    claimed = [p.name for p in parent.iterdir() if p.is_dir() and (p / COMPLETE_MARKER).exists()]
    assert claimed == [], f"directories claimed complete after the kill: {claimed}"


def _assert_one_error_line(res: Any, needle: str) -> None:
    line = one_error_line(res)  # exit 2, one error line, nothing else on stderr
    assert needle in line, line


def test_run_killed_while_simulating_leaves_nothing(tmp_path: Path, cli: Any) -> None:
    parent = tmp_path / "runs"
    parent.mkdir()
    out = parent / "run"
    proc = _start_run(out, 60.0)
    try:
        deadline = time.monotonic() + 90.0
        # Wait until the temporary directory appears (it would only at the end of the trial)
        # or until the child is simulating, then kill it.
        while time.monotonic() < deadline and proc.poll() is None and not _temp_dirs(parent, out.name):
            if _cpu_s(proc.pid) >= SIMULATING_CPU_S:
                break
            time.sleep(0.02)
        assert proc.poll() is None, f"pcle run ended by itself (rc={proc.returncode}) before the kill"
        rc = _kill(proc)
    finally:
        if proc.poll() is None:
            _kill(proc)
    assert rc == -signal.SIGKILL
    assert not out.exists()
    _no_complete_dir(parent)
    for tmp in _temp_dirs(parent, out.name):  # none expected; if any, it must be refused
        _assert_one_error_line(cli("report", str(tmp)), "not a complete run directory")
    _assert_one_error_line(cli("report", str(out)), "not found")


def test_run_killed_while_writing_leaves_an_unclaimed_temp_dir(tmp_path: Path, cli: Any) -> None:
    parent = tmp_path / "runs"
    parent.mkdir()
    out = parent / "run"
    proc = _start_run(out, 0.3)
    tmp: list[Path] = []
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and proc.poll() is None:
            tmp = _temp_dirs(parent, out.name)
            if tmp and any(tmp[0].iterdir()):  # writing has begun: at least one file is in
                break
            time.sleep(0.001)
        assert proc.poll() is None, f"pcle run finished (rc={proc.returncode}) before it could be killed mid-write"
        rc = _kill(proc)
    finally:
        if proc.poll() is None:
            _kill(proc)
    assert rc == -signal.SIGKILL
    assert not out.exists(), "the run directory appeared although the run was killed while writing it"
    left = _temp_dirs(parent, out.name)
    assert len(left) == 1 and left[0] == tmp[0]
    assert not (left[0] / COMPLETE_MARKER).exists()
    _no_complete_dir(parent)
    _assert_one_error_line(cli("report", str(left[0])), "not a complete run directory")
    _assert_one_error_line(cli("report", str(out)), "not found")
