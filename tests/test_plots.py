"""Figure helpers: a figure drawn aside (in a forked process) is the file drawn here."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from pcle_cli.plots import cr_over_time, draw_aside


def _draw(path: Path) -> Path:
    t = np.linspace(0.0, 2.0, 121)
    return cr_over_time(path, t, 0.3 + 0.1 * np.sin(t), 0.35, 0.25, "CR")


def _boom(path: Path) -> Path:
    raise ValueError(f"cannot draw {path.name}")


def test_a_figure_drawn_aside_is_the_same_file(tmp_path: Path) -> None:
    here = _draw(tmp_path / "here.png")
    wait = draw_aside(_draw, tmp_path / "aside.png")
    got = wait()
    assert got == tmp_path / "aside.png"
    assert got.read_bytes() == here.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["aside.png", "here.png"]  # no temporary left


def test_the_figure_functions_error_comes_back_from_the_wait(tmp_path: Path) -> None:
    wait = draw_aside(_boom, tmp_path / "x.png")
    with pytest.raises(ValueError, match="cannot draw x.png"):
        wait()


def test_with_other_threads_running_the_figure_is_drawn_at_the_wait(tmp_path: Path) -> None:
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        wait = draw_aside(_draw, tmp_path / "late.png")
        assert not (tmp_path / "late.png").exists()  # nothing forked: drawn when waited for
        assert wait().read_bytes() == _draw(tmp_path / "ref.png").read_bytes()
    finally:
        stop.set()
        other.join()


def test_a_figure_is_drawn_in_another_process_when_the_caller_has_no_other_thread(tmp_path: Path) -> None:
    """In a fresh interpreter (a test process may have threads left by other tests): the child's pid."""
    import os
    import subprocess
    import sys

    script = (
        "import os, sys\n"
        "from pathlib import Path\n"
        "from pcle_cli.plots import draw_aside\n"
        "def pid(path):\n"
        "    path.write_text(str(os.getpid()))\n"
        "    return path\n"
        "got = draw_aside(pid, Path(sys.argv[1]))()\n"
        "print(os.getpid(), got.read_text())\n"
    )
    out = subprocess.run([sys.executable, "-c", script, str(tmp_path / "pid.txt")], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert out.returncode == 0, out.stderr
    parent, child = out.stdout.split()
    assert parent != child
