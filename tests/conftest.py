"""Shared fixtures: the CLI runner and the optional real-data folder.

The suite keeps its own disk cache (textures, bundle maps, compiled kernels), beside the user's:
``platformdirs.user_cache_dir("pcle-tests")`` unless ``PCLE_CACHE_DIR`` is set. The suite draws
about twenty textures; in the user's cache (4 GB, about 18 textures) they evicted the textures of
a study run before, which then drew them again (a 14-user study after the suite: 6 min 25 s with
57 s of system time, against 5 min 8-27 s with its textures cached; docs/performance.md).
It is set here, before ``pcle_cli`` is imported, because the kernels' cache folder is fixed then.
"""

from __future__ import annotations

import os
from pathlib import Path

import platformdirs

os.environ.setdefault("PCLE_CACHE_DIR", platformdirs.user_cache_dir("pcle-tests"))

import pytest  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from pcle_cli.cli import app  # noqa: E402

#: Real fibre-bundle frames shipped with the repository (``examples/data``, MIT, PyFibreBundle).
DATA_DIR = Path(__file__).resolve().parents[1] / "examples" / "data"


@pytest.fixture(autouse=True)
def _no_progress_lines(monkeypatch: pytest.MonkeyPatch) -> None:
    """No timed progress lines on the captured (non-terminal) stderr: tests count its lines.

    ``tests/test_progress_cli.py`` turns them back on.
    """
    from pcle_cli.commands import _common

    monkeypatch.setattr(_common, "PROGRESS_LINE_INTERVAL_S", float("inf"))


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture
def cli(runner: CliRunner):
    """Invoke ``pcle ARGS...`` in-process and return the result."""

    def _invoke(*args: str):
        return runner.invoke(app, list(args))

    return _invoke


@pytest.fixture
def data_dir() -> Path:
    if not (DATA_DIR / "tissue_paper.tif").is_file():
        pytest.skip(f"real frames not found in {DATA_DIR}")
    return DATA_DIR


@pytest.fixture
def keyboard_trial():
    """Build a trial driven by a scripted keyboard on the simulated clock (no terminal, not real time).

    ``keyboard_trial(sets, keys)``: ``keys(t_s)`` gives the keys pressed at simulated time ``t_s``
    (a press every control tick is a held key); 256 px frames and a 0.5 mm triangle by default.
    """
    from pcle_cli.interactive.keyboard import KeyboardOperator
    from pcle_cli.profile import load_profile
    from pcle_cli.trial.loop import Trial, TrialOptions

    def build(sets: dict, keys, duration_s: float = 2.0, framework: str = "cooperative"):
        prof = load_profile("default", {"imaging.frame_px": 256, "task.side_mm": 0.5, **sets})
        clock = {"t": 0.0}

        def factory(p, path, rng):
            return KeyboardOperator(p.interactive, lambda: list(keys(clock["t"])), clock=lambda: clock["t"],
                                    path=path, tolerance_m=p.task.done_tolerance_mm * 1e-3)

        trial = Trial(prof, TrialOptions(framework=framework, seed=0, duration_s=duration_s, operator_factory=factory))
        step = trial.step

        def timed_step() -> None:
            clock["t"] = trial.time_s
            step()

        trial.step = timed_step
        return trial

    return build
