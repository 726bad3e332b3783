"""Labelled progress and clean interruption of long work (issue 13).

Without a terminal on stderr (a log, CI), ``pcle run`` prints labelled progress lines there
("run teleop: path 18 % · 3.0 s simulated · RTF 3.4"); Ctrl-C and SIGTERM end it with one line
saying where it stood and what was kept, exit 130 / 143, and no run directory.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from pcle_cli.commands import _common

LINE = re.compile(r"^run teleop: path \d{1,3} % · \d+\.\d s simulated( · RTF \d+\.\d)?$")


def test_progress_lines_on_a_non_terminal_stderr(cli: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_common, "PROGRESS_LINE_INTERVAL_S", 0.0)
    res = cli("run", "-f", "teleop", "--duration", "1", "--set", "task.side_mm=0.5", "--out", str(tmp_path / "r"),
              "--json")
    assert res.exit_code == 0, res.stderr
    lines = res.stderr.splitlines()
    assert len(lines) >= 3, res.stderr
    assert all(LINE.match(ln) for ln in lines), lines
    assert lines[-1].split("·")[1].strip() == "1.0 s simulated" or float(lines[-1].split("·")[1].split()[0]) <= 1.0
    assert any("RTF" in ln for ln in lines)


def test_reporter_status_text() -> None:
    rep = _common.Reporter("run x", json_out=False)
    assert rep.status() == "starting"
    rep.path(0.0, 0.0)
    rep.path(30.0, 0.18)
    assert re.fullmatch(r"path 18 % · 30\.0 s simulated · RTF \d+\.\d", rep.status()), rep.status()
    assert rep.where() == "at 30.0 s simulated"


def test_ctrl_c_says_where_and_what_was_kept(cli: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pcle_cli.trial.loop import Trial

    step = Trial.step

    def _step(self: Trial) -> Any:
        if self.time_s >= 0.25:
            raise KeyboardInterrupt
        return step(self)

    monkeypatch.setattr(Trial, "step", _step)
    res = cli("run", "-f", "teleop", "--duration", "2", "--set", "task.side_mm=0.5", "--out", str(tmp_path / "r"))
    assert res.exit_code == 130, (res.exit_code, res.stdout, res.stderr)
    assert res.stderr.splitlines() == ["interrupted at 0.2 s simulated; nothing written"], res.stderr
    assert list(tmp_path.iterdir()) == []


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc")
@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated (SIGTERM)"),
                                             (signal.SIGINT, 130, "interrupted")])
def test_signal_while_simulating(tmp_path: Path, sig: int, code: int, word: str) -> None:
    out = tmp_path / "run"
    env = {**os.environ, "COLUMNS": "200"}
    # a 9 mm triangle: the path is not finished in the 120 s (the compiled loop runs a 3 mm one in
    # about 3 s of CPU, when the signal would come too late)
    proc = subprocess.Popen([sys.executable, "-m", "pcle_cli", "run", "-f", "teleop", "--duration", "120",
                             "--set", "task.side_mm=9", "--out", str(out)], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            # a test run started in the background inherits SIGINT ignored (POSIX shells
                            # ignore it for asynchronous commands), and Python then installs no handler
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and proc.poll() is None and _cpu_s(proc.pid) < 3.0:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        os.kill(proc.pid, sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, (proc.returncode, stdout, stderr)
    lines = [ln for ln in stderr.splitlines() if not ln.startswith("run teleop: path")]  # progress lines
    assert len(lines) == 1, stderr
    assert re.fullmatch(rf"{re.escape(word)} (at \d+\.\d s simulated|before the simulation started); "
                        "nothing written", lines[0]), lines[0]
    assert stdout == ""
    assert list(tmp_path.iterdir()) == []
