"""End-to-end tests of ``pcle run`` and ``pcle report`` through the CLI (issues 4 and 5).

Every run builds a PyBullet world, so the runs are short (1.5 s of simulated time on a
0.5 mm triangle) and shared between tests through module-scoped fixtures.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_support import one_error_line
from typer.testing import CliRunner

from pcle_cli.cli import app
from pcle_cli.focus.prior_model import QuadricModel
from pcle_cli.focus.region import Region
from pcle_cli.profile import load_profile
from pcle_cli.sim.world import World

FRAMEWORKS = ("manual", "cooperative", "hybrid-cooperative", "teleop", "hybrid-teleop")
SHORT = ("--duration", "1.5", "--set", "task.side_mm=0.5")
METRIC_KEYS = {"mean_cr", "in_focus_pct", "motion_smoothness", "task_time_s", "mean_cpbd", "mean_mbm",
               "min_clearance_um", "contacts"}
RUN_FILES = ("COMPLETE", "profile.yaml", "trajectory.csv", "frames.csv", "frames.npz", "events.jsonl",
             "summary.json", "timing.json", "environment.json", "path3d.png", "cr.png", "clearance.png")


def _invoke(*args: str) -> Any:
    return CliRunner().invoke(app, list(args))


def _run_json(*args: str) -> dict[str, Any]:
    """``pcle run ... --json``: exit 0 and exactly one JSON object on stdout."""
    res = _invoke("run", *args, "--json")
    assert res.exit_code == 0, (res.stdout, res.stderr, res.exception)
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stdout
    out = json.loads(lines[0])
    assert isinstance(out, dict)
    return out


def _assert_one_error_line(res: Any) -> str:
    line = one_error_line(res)  # exit 2, one error line, nothing else on stderr
    assert res.stdout.strip() == ""
    return line


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """One short run of every built-in framework (seed 0)."""
    root = tmp_path_factory.mktemp("runs")
    return {fw: _run_json("--framework", fw, *SHORT, "--seed", "0", "--out", str(root / fw)) for fw in FRAMEWORKS}


@pytest.mark.slow
@pytest.mark.parametrize("framework", FRAMEWORKS)
def test_every_framework_end_to_end(runs: dict[str, dict[str, Any]], framework: str) -> None:
    out = runs[framework]
    assert out["framework"] == framework
    assert out["seed"] == 0
    assert isinstance(out["rtf"], (int, float)) and out["rtf"] > 0
    metrics = out["metrics"]
    assert METRIC_KEYS <= set(metrics), set(metrics) ^ METRIC_KEYS
    assert metrics["task_time_s"] == pytest.approx(1.5)
    assert 0.0 <= metrics["mean_cr"] <= 1.0
    assert 0.0 <= metrics["in_focus_pct"] <= 100.0
    assert metrics["min_clearance_um"] > 0 and metrics["contacts"] == 0  # starts 2.5 mm out, no time to touch
    run_dir = Path(out["run_dir"])
    for name in RUN_FILES:
        assert (run_dir / name).is_file(), f"{name} missing in {run_dir}"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["framework"] == framework and summary["metrics"] == metrics
    # 1.5 s at 200 Hz control and 60 Hz imaging (integer ticks).
    traj_rows = (run_dir / "trajectory.csv").read_text().splitlines()
    frame_rows = (run_dir / "frames.csv").read_text().splitlines()
    assert len(traj_rows) == 1 + 300 and len(frame_rows) == 1 + 90
    with np.load(run_dir / "frames.npz") as npz:
        assert npz["frames"].ndim == 3 and npz["frames"].dtype == np.uint8 and len(npz["frames"]) >= 2
    events = [json.loads(ln) for ln in (run_dir / "events.jsonl").read_text().splitlines() if ln.strip()]
    assert any(e["kind"] == "axial_mode" for e in events)
    # The hybrid frameworks without --prior say that they used Algorithm 1 alone.
    assert (out["axial"] == "optimizer") == framework.startswith("hybrid")


@pytest.mark.slow
def test_same_seed_same_summary_bytes_other_seed_other_trajectory(runs: dict[str, dict[str, Any]],
                                                                  tmp_path: Path) -> None:
    first = Path(runs["cooperative"]["run_dir"])
    again = Path(_run_json("--framework", "cooperative", *SHORT, "--seed", "0", "--out", str(tmp_path / "a"))["run_dir"])
    assert (again / "summary.json").read_bytes() == (first / "summary.json").read_bytes()
    assert (again / "trajectory.csv").read_bytes() == (first / "trajectory.csv").read_bytes()
    other = Path(_run_json("--framework", "cooperative", *SHORT, "--seed", "1", "--out", str(tmp_path / "b"))["run_dir"])
    assert (other / "trajectory.csv").read_bytes() != (first / "trajectory.csv").read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("framework", ("manual", "hybrid-teleop"))
def test_report_recomputes_the_metrics(runs: dict[str, dict[str, Any]], framework: str) -> None:
    run_dir = runs[framework]["run_dir"]
    res = _invoke("report", run_dir, "--json")
    assert res.exit_code == 0, (res.stdout, res.stderr)
    out = json.loads(res.stdout)
    assert out["framework"] == framework and out["seed"] == 0 and Path(out["run_dir"]) == Path(run_dir)
    summary = runs[framework]["metrics"]
    assert set(out["metrics"]) == set(summary)
    for key, value in summary.items():
        if value is None:
            assert out["metrics"][key] is None, key
        else:
            # Within the 6 significant digits the summary keeps (see the strict test below).
            assert out["metrics"][key] == pytest.approx(value, rel=1e-4, abs=1e-9), key


@pytest.mark.slow
def test_report_matches_summary_exactly(runs: dict[str, dict[str, Any]]) -> None:
    res = _invoke("report", runs["hybrid-teleop"]["run_dir"], "--json")
    assert res.exit_code == 0
    assert json.loads(res.stdout)["matches_summary"] is True


# ---------------------------------------------------------------------- bad input


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bad")
    wrong_kind = root / "wrong_kind.yaml"
    wrong_kind.write_text("x: 1\n")
    broken = root / "broken.yaml"
    broken.write_text("::: [\n")
    half = root / "half_run"
    half.mkdir()
    (half / "summary.json").write_text("{}\n")
    (half / "trajectory.csv").write_text("t_s\n")
    return {"wrong_kind": wrong_kind, "broken": broken, "half": half, "missing": root / "nope.yaml",
            "missing_dir": root / "no_run_here"}


BAD_CASES: dict[str, tuple[tuple[str, ...], str]] = {
    "unknown-framework": (("run", "--framework", "hybrid-telop"), "did you mean"),
    "axial-bogus": (("run", "--axial", "bogus"), "--axial"),
    "axial-prior-without-prior": (("run", "--axial", "prior"), "--prior"),
    "axial-combined-without-prior": (("run", "--axial", "combined"), "--prior"),
    "prior-missing": (("run", "--prior", "{missing}"), "not found"),
    "prior-wrong-kind": (("run", "--prior", "{wrong_kind}"), "prior model"),
    "prior-malformed": (("run", "--prior", "{broken}"), "prior model"),
    "negative-duration": (("run", "--duration", "-1"), "--duration"),
    "input-keyboard": (("run", "--input", "keyboard"), "--input"),
    "bad-set-key": (("run", "--set", "task.no_such_key=1"), "no_such_key"),
    "report-missing-dir": (("report", "{missing_dir}"), "not found"),
    "report-half-written": (("report", "{half}"), "COMPLETE"),
    "path-missing": (("run", "--path", "{missing}"), "no such file"),
    "path-a-folder": (("run", "--path", "{half}"), "not a regular file"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_is_one_error_line(bad_files: dict[str, Path], tmp_path: Path, case: str) -> None:
    args, needle = BAD_CASES[case]
    argv = [a.format(**{k: str(v) for k, v in bad_files.items()}) for a in args]
    if argv[0] == "run":
        argv += ["--out", str(tmp_path / "run")]
    line = _assert_one_error_line(_invoke(*argv, "--json"))
    assert needle in line, line
    assert not (tmp_path / "run").exists()  # refused before anything was written


# ---------------------------------------------------------------------- focus behaviour


@pytest.mark.slow
def test_hybrid_teleop_reaches_focus_from_back_focus(tmp_path: Path) -> None:
    out = _run_json("--framework", "hybrid-teleop", "--start-clearance-um", "1160", "--duration", "8",
                    "--set", "task.side_mm=0.5", "--out", str(tmp_path / "r"))
    ttf = out["metrics"]["time_to_focus_s"]
    assert ttf is not None and ttf <= 8.0
    assert out["metrics"]["in_focus_pct"] > 0
    assert out["metrics"]["contacts"] == 0


@pytest.fixture(scope="module")
def plane_prior(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A prior model: the in-focus plane (tissue height at the pole + focus distance), triangle region."""
    prof = load_profile("default", {"task.side_mm": 0.5})
    world_seed = int(np.random.SeedSequence(0).spawn(3)[0].generate_state(1)[0])  # as the Trial derives it
    world = World(prof, seed=world_seed)
    try:
        pole = np.asarray(world.pole_xy_m(), dtype=float)
        z_m = float(world.tissue_height_base_m(pole[0], pole[1])) + prof.imaging.focus_distance_um * 1e-6
    finally:
        world.close()
    g = np.linspace(-0.6e-3, 0.6e-3, 5)
    gx, gy = np.meshgrid(pole[0] + g, pole[1] + g)
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z_m)])
    region = Region.equilateral_triangle(0.5e-3, (float(pole[0]), float(pole[1])))
    model = QuadricModel.fit(pts, region=region)
    path = tmp_path_factory.mktemp("prior") / "prior.yaml"
    model.save(path, extra={"registration_time_s": 12.5, "seed": 0, "framework": "test-plane"})
    return path


@pytest.mark.slow
@pytest.mark.parametrize("axial", ("optimizer", "prior", "combined"))
def test_run_with_prior_each_axial_variant(plane_prior: Path, tmp_path: Path, axial: str) -> None:
    out = _run_json("--framework", "hybrid-teleop", *SHORT, "--prior", str(plane_prior), "--axial", axial,
                    "--out", str(tmp_path / axial))
    assert out["axial"] == axial
    assert out["note"] is None
    run_dir = Path(out["run_dir"])
    assert (run_dir / "COMPLETE").is_file()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["registration_time_s"] == pytest.approx(12.5)
    meta = json.loads((run_dir / "meta.json").read_text())
    assert meta["axial_variant"] == axial and meta["prior"] is not None
    modes = {e.get("mode") for e in map(json.loads, (run_dir / "events.jsonl").read_text().splitlines())}
    # Algorithm 2 drives the axis from the model inside the region; Algorithm 1 alone never does.
    assert ("model" in modes) == (axial != "optimizer"), modes


def test_metrics_table_shows_the_units() -> None:
    """Units in square brackets are text, not rich markup ("[s]" once vanished as a style tag)."""
    from rich.console import Console

    from pcle_cli.commands.report import metrics_table

    console = Console(record=True, width=120)
    console.print(metrics_table({"task_time_s": 59.0, "min_clearance_um": 694.4, "motion_smoothness": 19.0,
                                 "peak_lateral_speed_mm_s": 2.1}, title="run [x]"))
    text = console.export_text()
    for unit in ("task time [s]", "min clearance [um]", "motion smoothness [m/s^3]", "peak lateral speed [mm/s]",
                 "run [x]"):
        assert unit in text, text


def test_no_figures_writes_the_same_run_without_pngs(tmp_path: Path) -> None:
    """``--no-figures`` skips the three PNGs (and matplotlib); every other file is the same bytes."""
    with_fig = _run_json("-f", "teleop", "--seed", "3", "--duration", "0.3", "--out", str(tmp_path / "a"))
    without = _run_json("-f", "teleop", "--seed", "3", "--duration", "0.3", "--out", str(tmp_path / "b"), "--no-figures")
    a, b = Path(with_fig["run_dir"]), Path(without["run_dir"])
    assert not any(b.glob("*.png")) and {"path3d.png", "cr.png", "clearance.png"} <= {p.name for p in a.glob("*.png")}
    for name in ("trajectory.csv", "frames.csv", "events.jsonl", "summary.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
