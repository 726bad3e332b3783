"""``pcle compare``: the same run, or where two runs part (docs/determinism.md)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from pcle_cli.trial.recorder import UNREPRODUCIBLE_FILES
from pcle_cli.trial.run_compare import MAX_LISTED, compare_runs

RUN = ("run", "-f", "cooperative", "--duration", "0.3", "--no-figures", "--json")


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    from typer.testing import CliRunner

    from pcle_cli.cli import app

    root = tmp_path_factory.mktemp("compare")
    out: dict[str, Path] = {}
    for name, seed in (("a", "4"), ("again", "4"), ("other", "5")):
        res = CliRunner().invoke(app, [*RUN, "--seed", seed, "--out", str(root / name)])
        assert res.exit_code == 0, res.output
        out[name] = Path(json.loads(res.stdout)["run_dir"])
    return out


def _compare(cli, a: Path, b: Path) -> tuple[int, dict[str, Any]]:
    res = cli("compare", str(a), str(b), "--json")
    return res.exit_code, json.loads(res.stdout)


def test_the_same_seed_is_the_same_run(cli, runs: dict[str, Path]) -> None:
    code, out = _compare(cli, runs["a"], runs["again"])
    assert code == 0 and out["same"] is True
    assert out["compared_without"] == list(UNREPRODUCIBLE_FILES)
    assert {n for n, s in out["files"].items() if s != "same"} <= {"timing.json"}
    assert out["tables"] == [] and out["summary_differing_n"] == 0 and out["environment_differing_n"] == 0
    assert out["first_event"] is None


def test_another_seed_parts_at_its_first_row_and_names_what_moved(cli, runs: dict[str, Path]) -> None:
    code, out = _compare(cli, runs["a"], runs["other"])
    assert code == 1 and out["same"] is False
    assert out["files"]["trajectory.csv"] == "different" and out["files"]["summary.json"] == "different"
    assert {t["file"] for t in out["tables"]} == {"trajectory.csv", "frames.csv"}
    assert out["summary"]["seed"] == [4, 5]


def test_the_first_event_that_differs_is_named(runs: dict[str, Path], tmp_path: Path) -> None:
    b = _copy(runs["a"], tmp_path / "b")
    events = [json.loads(line) for line in (b / "events.jsonl").read_text(encoding="utf-8").splitlines()]
    assert len(events) >= 2
    changed = dict(events[1], t_s=events[1]["t_s"] + 0.5)
    (b / "events.jsonl").write_text("".join(json.dumps(e, sort_keys=True) + "\n" for e in (events[0], changed)),
                                    encoding="utf-8")
    result = compare_runs(runs["a"], b)
    assert not result.same and result.files["events.jsonl"] == "different"
    assert result.first_event == (1, events[1], changed)


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_one_changed_value_is_found_at_its_row_and_column(runs: dict[str, Path], tmp_path: Path) -> None:
    b = _copy(runs["a"], tmp_path / "b")
    lines = (b / "trajectory.csv").read_text(encoding="utf-8").split("\n")
    header = lines[0].split(",")
    col, row = header.index("tip_y_m"), 17
    cells = lines[row + 1].split(",")
    cells[col] = repr(float(cells[col]) + 2.5e-6)
    lines[row + 1] = ",".join(cells)
    (b / "trajectory.csv").write_text("\n".join(lines), encoding="utf-8")
    result = compare_runs(runs["a"], b)
    assert not result.same and result.files["trajectory.csv"] == "different"
    (table,) = result.tables
    assert table.file == "trajectory.csv" and table.first_row == row and table.rows_differing_n == 1
    assert list(table.max_abs_diff) == ["tip_y_m"] and table.max_abs_diff["tip_y_m"] == pytest.approx(2.5e-6, rel=1e-6)
    t = [float(line.split(",")[0]) for line in lines[1:] if line]
    assert table.first_t_s == t[row]


def test_another_environment_is_shown_but_does_not_count(runs: dict[str, Path], tmp_path: Path) -> None:
    b = _copy(runs["a"], tmp_path / "b")
    env = json.loads((b / "environment.json").read_text(encoding="utf-8"))
    env["packages"]["numpy"] = "0.0.1"
    env["numpy_simd"] = ["X86_V2"]
    (b / "environment.json").write_text(json.dumps(env), encoding="utf-8")
    result = compare_runs(runs["a"], b)
    assert result.same and result.files["environment.json"] == "different"
    assert set(result.environment) == {"packages.numpy", "numpy_simd"}
    assert result.environment["numpy_simd"][1] == ["X86_V2"]
    (b / "environment.json").unlink()  # a run made before environment.json existed
    older = compare_runs(runs["a"], b)
    assert older.same and older.files["environment.json"] == "only in a"
    env_a = json.loads((runs["a"] / "environment.json").read_text(encoding="utf-8"))
    leaves_n = sum(len(v) if isinstance(v, dict) else 1 for v in env_a.values())  # packages.<name> each
    assert older.environment_differing_n == leaves_n and len(older.environment) == min(leaves_n, MAX_LISTED)


@pytest.mark.parametrize("bad", ["missing", "not-a-run"])
def test_a_folder_that_is_not_a_run_is_refused_in_one_line(cli, runs: dict[str, Path], tmp_path: Path, bad: str) -> None:
    other = tmp_path / "nothing"
    if bad == "not-a-run":
        other.mkdir()
        (other / "notes.txt").write_text("x", encoding="utf-8")
    res = cli("compare", str(runs["a"]), str(other))
    assert res.exit_code == 2
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and str(other) in lines[0] and "Traceback" not in res.output


def test_the_human_form_names_the_verdict(cli, runs: dict[str, Path]) -> None:
    same = cli("compare", str(runs["a"]), str(runs["again"]))
    assert same.exit_code == 0 and "the same run" in same.stdout
    other = cli("compare", str(runs["a"]), str(runs["other"]))
    assert other.exit_code == 1 and "first difference at row" in other.stdout and "different runs" in other.stdout


def _fake_study(root: Path, run: Path, out_as_given: str) -> Path:
    """A study folder as ``pcle study --out OUT`` lays it out, around one real run directory."""
    shutil.copytree(run, root / "u00" / "cooperative")
    record = {"label": "u00 cooperative", "run_dir": f"{out_as_given}/u00/cooperative", "seed": 4}
    (root / "u00" / "cooperative.trial.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    manifest = {"kind": "pcle-study", "users": 1, "records": ["u00/cooperative.trial.json"], "missing": []}
    (root / "study.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    (root / "timing.json").write_text(json.dumps({"wall_s": len(out_as_given)}) + "\n", encoding="utf-8")
    return root


def test_two_study_folders_under_other_out_paths_are_the_same_study(cli, runs: dict[str, Path], tmp_path: Path) -> None:
    a = _fake_study(tmp_path / "a", runs["a"], "runs/study")
    b = _fake_study(tmp_path / "b", runs["again"], str(tmp_path / "elsewhere" / "study"))
    code, out = _compare(cli, a, b)
    assert code == 0 and out["kind"] == "study" and out["same"] is True and out["files"] == {}
    assert out["first_run"] is None and out["study_differing_n"] == 0


def test_a_study_that_differs_names_its_files_and_its_first_run(cli, runs: dict[str, Path], tmp_path: Path) -> None:
    a = _fake_study(tmp_path / "a", runs["a"], "s")
    b = _fake_study(tmp_path / "b", runs["other"], "s")  # another seed's run inside
    manifest = json.loads((b / "study.json").read_text(encoding="utf-8"))
    manifest["users"] = 2
    (b / "study.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    code, out = _compare(cli, a, b)
    assert code == 1 and out["same"] is False
    assert out["files"]["u00/cooperative/trajectory.csv"] == "different" and out["files"]["study.json"] == "different"
    assert out["first_run"]["b"].endswith("u00/cooperative") and out["first_run"]["same"] is False
    assert out["study"] == {"users": [1, 2]}
    human = cli("compare", str(a), str(b))
    assert human.exit_code == 1 and "the first run directory that differs" in human.stdout


def test_a_run_against_a_study_is_refused_in_one_line(cli, runs: dict[str, Path], tmp_path: Path) -> None:
    study = _fake_study(tmp_path / "s", runs["a"], "s")
    res = cli("compare", str(runs["a"]), str(study))
    assert res.exit_code == 2
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "is a study folder" in lines[0]


def test_a_damaged_study_manifest_is_refused_in_one_line(cli, runs: dict[str, Path], tmp_path: Path) -> None:
    a = _fake_study(tmp_path / "a", runs["a"], "s")
    b = _fake_study(tmp_path / "b", runs["a"], "s")
    (b / "study.json").write_text("{", encoding="utf-8")
    res = cli("compare", str(a), str(b))
    assert res.exit_code == 2
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "study.json" in lines[0] and "damaged" in lines[0]
