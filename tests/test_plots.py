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


def _pid(path: Path) -> Path:
    import os

    path.write_text(str(os.getpid()))
    return path


def test_a_figure_is_drawn_in_another_process_when_this_one_has_no_other_thread(tmp_path: Path) -> None:
    import os

    if threading.active_count() > 1:
        pytest.skip("another thread runs in this test process: draw_aside draws here, as the test above checks")
    got = draw_aside(_pid, tmp_path / "pid.txt")()
    assert int(got.read_text()) != os.getpid()
