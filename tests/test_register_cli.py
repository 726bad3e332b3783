"""End-to-end tests of ``pcle register``: the registration scan, the prior model file, refusals."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pcle_cli.errors import PcleInputError
from cli_support import one_error_line
from typer.testing import CliRunner

from pcle_cli.cli import app
from pcle_cli.focus.prior_model import QuadricModel

SHORT = ("--set", "task.side_mm=0.5", "--set", "task.duration_s=40")  # the lap takes 17-23 s (seed 0)
SUMMARY_KEYS = {"model_path", "samples", "rms_residual_um", "truth_rms_error_um", "registration_time_s"}


def _invoke(*args: str) -> Any:
    return CliRunner().invoke(app, list(args))



@pytest.fixture(scope="module")
def registration(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path, Path]:
    """One registration scan of a 0.5 mm triangle (about 23 s of simulated time)."""
    root = tmp_path_factory.mktemp("reg")
    model_path, plot_path = root / "prior.yaml", root / "p.png"
    res = _invoke("register", *SHORT, "--json", "--out", str(model_path), "--plot", str(plot_path))
    assert res.exit_code == 0, (res.stdout, res.stderr, res.exception)
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1
    return json.loads(lines[0]), model_path, plot_path


@pytest.mark.slow
def test_register_writes_a_loadable_model(registration: tuple[dict[str, Any], Path, Path]) -> None:
    out, model_path, plot_path = registration
    assert SUMMARY_KEYS <= set(out)
    assert Path(out["model_path"]) == model_path and model_path.is_file()
    assert plot_path.is_file() and plot_path.stat().st_size > 1000
    assert out["samples"] == 20  # the paper's 20 in-focus samples
    assert 0 < out["registration_time_s"] <= 40.0  # within the SHORT duration
    assert out["rms_residual_um"] >= 0
    model = QuadricModel.load(model_path)
    assert model.region is not None and len(model.samples_m) == out["samples"]
    assert model.registration_time_s == pytest.approx(out["registration_time_s"], abs=1e-3)
    assert model.rms_residual_m * 1e6 == pytest.approx(out["rms_residual_um"], abs=1e-3)
    # The model passes through its own samples to within the residual.
    s = model.samples_m
    err_um = (np.asarray(model(s[:, 0], s[:, 1])) - s[:, 2]) * 1e6
    assert float(np.sqrt(np.mean(err_um**2))) == pytest.approx(out["rms_residual_um"], abs=1e-2)


@pytest.mark.slow
def test_registered_model_follows_the_true_retina(registration: tuple[dict[str, Any], Path, Path]) -> None:
    out, _, _ = registration
    # the model's in-focus surface lies inside the focus range above the retina ...
    assert 500.0 < out["truth_standoff_um"] < 900.0
    assert out["truth_rms_error_vs_focus_um"] < 200.0  # the focus range is about 200 um
    # ... and follows its curvature (shape error, stand-off removed)
    assert out["truth_rms_error_um"] < 40.0
    assert out["truth_rms_error_um"] <= out["truth_rms_error_vs_focus_um"] + 1e-9


def test_too_few_samples_refused_by_the_cli(tmp_path: Path) -> None:
    line = one_error_line(_invoke("register", "--samples", "3", "--out", str(tmp_path / "p.yaml"), "--json"))
    assert "--samples" in line
    assert not (tmp_path / "p.yaml").exists()


@pytest.mark.parametrize("case", ("bad-suffix", "no-folder", "no-region-file", "not-hybrid"))
def test_bad_register_input(tmp_path: Path, case: str) -> None:
    args = {
        "bad-suffix": ("--out", str(tmp_path / "p.txt")),
        "no-folder": ("--out", str(tmp_path / "nope" / "p.yaml")),
        "no-region-file": ("--region", str(tmp_path / "none.csv"), "--out", str(tmp_path / "p.yaml")),
        "not-hybrid": ("--framework", "teleop", "--out", str(tmp_path / "p.yaml")),
    }[case]
    line = one_error_line(_invoke("register", *args, "--json"))
    assert ("--out" if case in ("bad-suffix", "no-folder") else "--region" if case == "no-region-file"
            else "hybrid") in line, line


@pytest.fixture
def collinear_region(tmp_path: Path) -> Path:
    path = tmp_path / "line.csv"
    path.write_text("x_mm,y_mm\n0,0\n0.2,0\n0.4,0\n")
    return path


def test_collinear_region_refused(collinear_region: Path, tmp_path: Path) -> None:
    line = one_error_line(_invoke("register", "--region", str(collinear_region), "--set", "task.duration_s=1",
                                          "--out", str(tmp_path / "p.yaml"), "--json"))
    assert "zero area" in line or "line" in line, line
    assert not (tmp_path / "p.yaml").exists()


def test_collinear_region_refused_before_the_scan(collinear_region: Path, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from pcle_cli.trial.loop import Trial

    calls: list[int] = []
    original = Trial.run

    def counting_run(self: Trial, *a: Any, **k: Any) -> Any:
        calls.append(1)
        return original(self, *a, **k)

    monkeypatch.setattr(Trial, "run", counting_run)
    one_error_line(_invoke("register", "--region", str(collinear_region), "--set", "task.duration_s=0.2",
                                   "--out", str(tmp_path / "p.yaml"), "--json"))
    assert calls == []


def test_unfinished_scan_is_refused_and_saves_no_prior(tmp_path: Path) -> None:
    """A scan that runs out of time mid-lap would fit part of the region: refused, nothing written."""
    line = one_error_line(_invoke("register", "--set", "task.duration_s=3", "--out", str(tmp_path / "p.yaml"),
                                          "--json"))
    assert "did not finish its lap" in line and "task.duration_s=" in line, line
    assert not (tmp_path / "p.yaml").exists()


def test_the_scan_runs_for_duration_or_task_duration_or_the_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--duration`` bounds the scan; without it ``--set task.duration_s``; without both, 600 s (not the trials' cap)."""
    from pcle_cli.commands import register as register_cmd
    from pcle_cli.trial import registration_scan

    seen: list[float] = []

    def fake(profile, *a, **k):  # type: ignore[no-untyped-def]
        seen.append(profile.task.duration_s)
        raise PcleInputError("stop here")

    monkeypatch.setattr(registration_scan, "run_registration", fake)
    for args in (("--duration", "3"), ("--set", "task.duration_s=7"), ("--duration", "5", "--set", "task.duration_s=7"), ()):
        one_error_line(_invoke("register", *args, "--out", str(tmp_path / "p.yaml"), "--json"))
    assert seen == [3.0, 7.0, 5.0, register_cmd.REGISTER_DURATION_S]
    line = one_error_line(_invoke("register", "--duration", "0", "--out", str(tmp_path / "p.yaml"), "--json"))
    assert "--duration" in line


def test_unfinished_scan_error_carries_the_scan_time(tmp_path: Path) -> None:
    """The refusal carries the scan time spent, which the study adds to the hybrid task time."""
    from pcle_cli.errors import RegistrationIncomplete
    from pcle_cli.profile import load_profile
    from pcle_cli.trial.registration_scan import run_registration

    with pytest.raises(RegistrationIncomplete) as info:
        run_registration(load_profile(overrides={"task.duration_s": 2.0}), 0, tmp_path / "p.yaml")
    assert info.value.time_s == pytest.approx(2.0)


def test_unfinished_scan_advice_is_enough_time(registration: tuple[dict[str, Any], Path, Path],
                                               tmp_path: Path) -> None:
    """Issue 13: the advised duration comes from the covered fraction, so it is enough for the lap.

    The scan is cut at 40 % of the time the full lap takes (the fixture's registration); twice
    the time spent (the old advice) would be too short, since the approach does not scale.
    """
    import re

    needed_s = registration[0]["registration_time_s"]
    cut_s = round(0.4 * needed_s, 2)
    res = _invoke("register", "--set", "task.side_mm=0.5", "--set", f"task.duration_s={cut_s}",
                  "--out", str(tmp_path / "p.yaml"), "--json")
    line = one_error_line(res)
    assert res.stderr == line + "\n", repr(res.stderr)  # no blank line before it
    advice_s = float(re.search(r"task\.duration_s=([0-9.e+]+)", line).group(1))
    assert needed_s <= advice_s <= 2.0 * needed_s, (needed_s, advice_s, line)


def test_lap_advice_from_the_covered_fraction() -> None:
    from pcle_cli.trial.registration_scan import LAP_ADVICE_MARGIN, lap_time_advice_s

    # the case: 1 % of a 9 mm lap in 5 s at 0.2 mm/s needs about 60 s, not 10 s
    advice = lap_time_advice_s(5.0, 0.01, 9e-3, 2e-4)
    assert 5.0 + 0.99 * 45.0 <= advice <= LAP_ADVICE_MARGIN * (5.0 + 45.0) + 1.0
    need_s = LAP_ADVICE_MARGIN * 52.5  # rounded up to two significant digits
    assert need_s <= lap_time_advice_s(30.0, 0.5, 9e-3, 2e-4) < 1.1 * need_s
