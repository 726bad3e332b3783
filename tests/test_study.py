"""The simulated user study: plan, seeds, agreement logic, and a tiny study end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pcle_cli.studies.paper_values import STUDY_TUKEY_PAIRS
from pcle_cli.profile import Profile
from pcle_cli.studies.stats import analyse
from pcle_cli.studies.study import (FRAMEWORKS, METRICS, StudyOptions, agreement_rows, framework_order, metric_table,
                            participant_seed, plan_study)

#: Cheap settings for end-to-end runs (the same for every framework).
TINY = ["--side-mm", "0.2", "--duration", "1.2", "--start-clearance-um", "800",
        "--set", "imaging.texture_px_um=2", "--set", "imaging.frame_px=256"]


def test_seeds_and_orders_are_per_participant() -> None:
    assert participant_seed(3, 0) == participant_seed(3, 0)
    assert len({participant_seed(3, u) for u in range(10)}) == 10
    assert participant_seed(3, 0) != participant_seed(4, 0)
    orders = [framework_order(3, u) for u in range(12)]
    assert all(sorted(o) == sorted(FRAMEWORKS) for o in orders)
    assert len({tuple(o) for o in orders}) > 1  # randomised
    assert framework_order(3, 5) == framework_order(3, 5)


def test_plan_differs_between_frameworks_only_in_the_framework(tmp_path: Path) -> None:
    jobs = plan_study(Profile(), StudyOptions(users=3, seed=1, out=tmp_path))
    assert len(jobs) == 12
    for u in range(3):
        mine = [j for j in jobs if j.key[0] == u]
        assert [j.framework for j in mine] == framework_order(1, u)
        assert len({json.dumps(j.profile, sort_keys=True) for j in mine}) == 1  # one parameter set
        assert len({j.seed for j in mine}) == 1
        assert {j.axial_variant for j in mine} == {"combined"}
        for j in mine:
            assert (j.register_to is not None) == j.framework.startswith("hybrid-")
    ops = {json.dumps(j.profile["operator"], sort_keys=True) for j in jobs}
    assert len(ops) == 3  # participants differ


def test_plan_refuses_a_single_user(tmp_path: Path) -> None:
    from pcle_cli.errors import PcleInputError

    with pytest.raises(PcleInputError):
        plan_study(Profile(), StudyOptions(users=1, out=tmp_path))


def _fake(fw: str, user: int, **m: float) -> dict:
    base = {"in_focus_pct": 50.0, "task_time_s": 60.0, "mean_cr": 0.4, "mean_cpbd": 0.1, "mean_mbm": 20.0,
            "motion_smoothness": 1.0}
    base.update(m)
    reg = {"ok": True, "time_s": 40.0} if fw.startswith("hybrid-") else None
    return {"framework": fw, "key": [user, FRAMEWORKS.index(fw)], "registration": reg, "info": {"user": user},
            "summary": {"metrics": base, "done": True}}


def _fake_study(users: int = 8) -> list[dict]:
    """Four frameworks of ``users`` participants: a participant effect, and fixed framework effects."""
    recs = []
    for u in range(users):
        eps = 0.01 * u
        recs += [_fake("cooperative", u, in_focus_pct=30 + u, mean_mbm=30.0 + eps, mean_cpbd=0.05 + eps,
                       motion_smoothness=1.0 + 0.1 * u),
                 _fake("hybrid-cooperative", u, in_focus_pct=55 + u, mean_mbm=25.0 + eps, mean_cpbd=0.08 + eps,
                       motion_smoothness=1.0 + 0.1 * u + 0.01 * (u % 3 - 1)),
                 _fake("teleop", u, in_focus_pct=70 + u, mean_mbm=20.0 + eps, mean_cpbd=0.12 + eps,
                       motion_smoothness=2.0 + 0.1 * u + 0.001 * u),
                 _fake("hybrid-teleop", u, in_focus_pct=80 + u, mean_mbm=21.0 + eps, mean_cpbd=0.11 + eps,
                       motion_smoothness=1.0 + 0.1 * u - 0.02 * (u % 2))]
    return recs


def test_agreement_reads_each_metric_in_its_own_orientation() -> None:
    from pcle_cli.studies.stats import paired
    from pcle_cli.studies.study import agreement_counts, paired_table

    recs = _fake_study()
    table = metric_table(recs, FRAMEWORKS)
    assert table["task_time_s"]["hybrid-teleop"] == [100.0] * 8  # 60 s + 40 s registration
    assert table["task_time_no_reg_s"]["hybrid-teleop"] == [60.0] * 8
    rows = agreement_rows(analyse(table), paired(paired_table(recs, FRAMEWORKS)))
    assert len(rows) == len(STUDY_TUKEY_PAIRS)
    by = {(r["metric"], r["pair"]): r for r in rows}
    assert all(r["verdict"] == "agrees" and r["direction_agrees"] for r in rows if r["metric"] == "in_focus_pct")
    # MBM: lower edge width is sharper (Marziliano); teleop (20) beats coop (30): agrees, raw order reversed
    r = by[("mean_mbm", "teleop > cooperative")]
    assert r["verdict"] == "agrees" and not r["same_raw_order"]
    # CPBD: higher is sharper (Narvekar); teleop 0.12 vs hybrid-coop 0.08: agrees with the claim
    assert by[("mean_cpbd", "teleop > hybrid-cooperative")]["verdict"] == "agrees"
    # MS: teleop is rougher than coop for every participant: significant the other way
    r = by[("motion_smoothness", "teleop > cooperative")]
    assert r["verdict"] == "reversed" and r["paired"]["p_holm"] < 0.05 and r["paired"]["diff"] > 0
    # equal CR everywhere: no order, not significant
    assert all(r["verdict"] == r["verdict_tukey"] == "not significant" for r in rows if r["metric"] == "mean_cr")
    # the registration makes the hybrid longer, as in the paper, but the time is set by a calibrated speed
    r = by[("task_time_s", "cooperative > hybrid-cooperative")]
    assert r["verdict"] == "agrees" and not r["counted"] and "operator.speed_mm_s" in r["not_counted_because"]
    assert all(r["counted"] for r in rows if r["metric"] != "task_time_s")
    counts = agreement_counts(rows)
    assert counts["pairs"] == 22 and counts["counted"] == 19 and len(counts["not_counted"]) == 3
    assert sum(counts["paired"].values()) == sum(counts["tukey"].values()) == 19
    assert counts["paired"]["reversed"] >= 1
    # the participant effect hides the hybrid-cooperative vs cooperative MS pair from Tukey, not from the pairs
    r = by[("in_focus_pct", "hybrid-cooperative > cooperative")]
    assert r["verdict_tukey"] == "agrees" and r["paired"]["d_z"] is None  # constant differences: d_z undefined


def test_paired_table_aligns_participants() -> None:
    from pcle_cli.studies.study import paired_table

    recs = [r for r in _fake_study(3) if not (r["framework"] == "teleop" and r["info"]["user"] == 1)]
    t = paired_table(recs[::-1], FRAMEWORKS)
    assert t["in_focus_pct"]["cooperative"] == [30.0, 31.0, 32.0]
    assert t["in_focus_pct"]["teleop"][0] == 70.0 and math.isnan(t["in_focus_pct"]["teleop"][1])


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    from typer.testing import CliRunner

    from pcle_cli.cli import app

    out = tmp_path_factory.mktemp("study") / "s"
    res = CliRunner().invoke(app, ["study", "--users", "2", "--seed", "5", "--jobs", "2", "--out", str(out), "--json", *TINY])
    assert res.exit_code == 0, res.output
    return out, json.loads(res.stdout)


def test_tiny_study_end_to_end(tiny_study: tuple[Path, dict]) -> None:
    out, data = tiny_study
    assert data["users"] == 2 and data["trials"] == 8
    assert set(data["frameworks"]) == set(FRAMEWORKS)
    assert set(data["frameworks"]["teleop"]) == set(METRICS)
    assert set(data["anova_p"]) == set(METRICS)
    assert all(len(v) == 6 for v in data["tukey"].values())
    assert {k for k in data["tukey"]["mean_cr"][0]} == {"a", "b", "diff", "p"}
    assert len(data["paper_agreement"]) == len(STUDY_TUKEY_PAIRS)
    assert {"metric", "pair", "ours", "paper", "verdict", "verdict_tukey", "direction_agrees", "same_raw_order",
            "paired", "counted"} <= set(data["paper_agreement"][0])
    assert all(r["verdict"] in ("agrees", "not significant", "reversed") for r in data["paper_agreement"])
    assert {"wilcoxon_p", "p_holm", "d_z", "d_z_ci95", "diff_ci95"} <= set(data["paper_agreement"][0]["paired"])
    assert set(data["friedman"]) == set(METRICS) and all(len(v) == 6 for v in data["paired"].values())
    c = data["agreement_counts"]
    assert c["counted"] == 19 and sum(c["paired"].values()) == 19
    assert (out / "study_boxplots.png").stat().st_size > 10_000
    diag = data["diagnostics"]
    assert set(diag) == set(FRAMEWORKS)
    assert all(set(d) == {"ms_lateral", "ms_axial", "clearance_p10_um", "clearance_p50_um", "clearance_p90_um"}
               for d in diag.values())
    assert all(d["clearance_p10_um"] <= d["clearance_p90_um"] for d in diag.values())
    assert (out / "u00" / "teleop" / "COMPLETE").is_file()
    # hybrid time with registration = without + the scan (when the scan produced a model)
    for fw in ("hybrid-cooperative", "hybrid-teleop"):
        m = data["frameworks"][fw]
        assert m["task_time_s"]["mean"] >= m["task_time_no_reg_s"]["mean"]
    p = data["anova_p"]["in_focus_pct"]
    assert p is None or 0.0 <= p <= 1.0


def test_a_refused_registration_runs_on_algorithm_1_and_keeps_its_time(tiny_study: tuple[Path, dict]) -> None:
    """Hybrid trials whose scan did not finish (1.2 s cap) run without a prior; the scan time counts."""
    out, _ = tiny_study
    records = [json.loads(p.read_text()) for p in sorted(out.glob("u*/hybrid-*.trial.json"))]
    assert len(records) == 4
    for rec in records:
        reg = rec["registration"]
        if reg["ok"]:
            assert rec["axial"] == "combined" and not rec["prior_missing"]
        else:
            assert rec["axial"] == "optimizer" and rec["prior_missing"] and reg["prior"] is None
            if "did not finish its lap" in reg["error"]:
                assert reg["time_s"] == pytest.approx(1.2)
    assert any(not r["registration"]["ok"] and "did not finish its lap" in r["registration"]["error"] for r in records)


def _strip(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in ("out", "figures", "timing")}


def test_same_result_whatever_jobs_and_reanalysis(tiny_study: tuple[Path, dict], cli, tmp_path: Path) -> None:
    out, data = tiny_study
    res = cli("study", "--users", "2", "--seed", "5", "--jobs", "1", "--out", str(tmp_path / "s1"), "--json", *TINY)
    assert res.exit_code == 0, res.output
    assert json.dumps(_strip(json.loads(res.stdout)), sort_keys=True) == json.dumps(_strip(data), sort_keys=True)
    again = cli("study", "--reanalyse", str(out), "--json")
    assert again.exit_code == 0, again.output
    assert json.dumps(_strip(json.loads(again.stdout)), sort_keys=True) == json.dumps(_strip(data), sort_keys=True)
    human = cli("study", "--reanalyse", str(out))
    assert human.exit_code == 0 and "agreement over 19 of 22 pairs" in human.stdout and "not counted" in human.stdout


def test_bad_input_is_one_line(cli, tmp_path: Path) -> None:
    res = cli("study", "--reanalyse", str(tmp_path / "nope"))
    assert res.exit_code == 2 and "no study.json" in res.output
    assert cli("study", "--users", "1").exit_code == 2
    assert cli("study", "--users", "2", "--side-mm", "50", "--out", str(tmp_path / "x")).exit_code == 2


def test_the_study_takes_the_diagnostics_its_jobs_read_back(tiny_study: tuple[Path, dict], tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A study job returns its run's diagnostics (as the client would read them); the analysis then reads no folder."""
    import pcle_cli.trial.runs as runs
    from pcle_cli.studies.study import diagnostics, read_record, trial_task

    out, data = tiny_study
    records = [read_record(p) for p in sorted(out.glob("u*/*.trial.json"))]
    known = {r["run_dir"]: runs.read_diagnostics(r["run_dir"]) for r in records}
    assert all(v is not None for v in known.values())

    def no_reading(run_dir: object) -> None:
        raise AssertionError(f"the analysis read {run_dir} again")

    monkeypatch.setattr(runs, "read_diagnostics", no_reading)
    assert diagnostics(records, known) == data["diagnostics"]
    monkeypatch.undo()

    # the job side: on (pcle study) it returns what the client reads from the committed folder; off, nothing
    from dataclasses import replace

    from pcle_cli.studies.study import commit_trial

    job = next(j for j in plan_study(Profile(), StudyOptions(users=2, seed=5, out=tmp_path)) if j.framework == "teleop")
    prof = json.loads(json.dumps(job.profile))
    prof["task"].update(side_mm=0.2, duration_s=0.3)
    prof["imaging"].update(texture_px_um=2.0, frame_px=256)
    job = replace(job, profile=prof, diagnostics=True)
    result = trial_task(job)
    commit_trial(job, result)
    assert result["diagnostics"] is not None
    assert result["diagnostics"] == runs.read_diagnostics(job.run_dir)
    assert "diagnostics" not in trial_task(replace(job, diagnostics=False))


def test_trial_diagnostics_from_memory_are_the_files_values(tmp_path: Path) -> None:
    """The diagnostics a study job takes from the trial's memory equal those read back from its files,
    signed zeros included (the CSV writes ``-0.0`` as ``0``): fails if the canonicalisation is dropped."""
    import pcle_cli.trial.runs as runs
    from pcle_cli.trial.loop import Trial, TrialOptions, write_run
    from pcle_cli.trial.recorder import TRAJ_COLUMNS

    base = Profile()
    prof = base.model_copy(update={"task": base.task.model_copy(update={"side_mm": 0.2})})
    trial = Trial(prof, TrialOptions(framework="cooperative", seed=3, duration_s=0.5, frame_worker=False))
    try:
        result = trial.run()
        # the case the canonicalisation is for: a zero whose sign the text loses, where the diagnostics read
        rows = trial.recorder.traj
        for i in range(0, len(rows), 7):
            for c in ("tip_x_m", "clearance_m", "t_s"):
                if rows[i][TRAJ_COLUMNS.index(c)] == 0.0:
                    rows[i][TRAJ_COLUMNS.index(c)] = -0.0
        rows[5][TRAJ_COLUMNS.index("tip_y_m")] = -0.0
        out = write_run(trial, result, tmp_path / "run", figures=False)
    finally:
        trial.close()
    from pcle_cli.trial.recorder import read_run

    written = read_run(out).traj
    in_memory = runs.trajectory_as_written(trial)
    assert set(in_memory) == set(written)
    for c in written:  # the same bits (NaN compared as NaN), the signs of zero included
        a, b = in_memory[c], written[c]
        assert np.array_equal(np.signbit(a), np.signbit(b)) and np.array_equal(a, b, equal_nan=True), c
    ttf = result.metrics.as_dict().get("time_to_focus_s")
    assert runs.trial_diagnostics(trial, ttf) == runs.read_diagnostics(out)


def test_a_participants_jobs_come_after_one_texture_task(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every scan and trial of a participant comes after its participant's texture task, one per participant."""
    import pcle_cli.studies.runner as runner_mod
    from pcle_cli.studies.study import cache_task, dispatch, plan_study

    seen: list = []

    class Captured(Exception):
        pass

    def capture(tasks, *args, **kwargs):  # the tasks dispatch would run
        seen.extend(tasks)
        raise Captured

    monkeypatch.setattr(runner_mod, "run_tasks", capture)
    jobs = plan_study(Profile(), StudyOptions(users=3, out=tmp_path / "s"))
    with pytest.raises(Captured):
        dispatch(jobs, 2)
    textures = [t for t in seen if t.fn is cache_task]
    assert [t.name for t in textures] == ["u00 texture", "u01 texture", "u02 texture"]
    others = [t for t in seen if t.fn is not cache_task]
    assert len(others) == 3 * 6  # four trials and two scans each
    for t in others:
        assert t.after == (f"{t.name[:3]} texture",), t.name
    assert {t.payload.seed for t in textures} == {j.seed for j in jobs}


def test_the_texture_task_leaves_what_a_trial_of_its_seed_maps(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """After the warm-up, a trial of the same seed finds its texture and field maps on disk and draws
    nothing (no new or rewritten cache file; a hit touches its file's time for the eviction, so files are
    compared by inode): fails if the warm-up derives another imager seed."""
    from pcle_cli.profile import load_profile
    from pcle_cli.sim.texture import cached_texture
    from pcle_cli.trial.loop import Trial, TrialOptions
    from pcle_cli.trial.warmup import warm_disk_caches

    cache = tmp_path / "cache"
    monkeypatch.setenv("PCLE_CACHE_DIR", str(cache))
    prof = load_profile("default", {"imaging.texture_px_um": 2, "imaging.frame_px": 256})
    cached_texture.cache_clear()  # this process's copies would hide the disk
    assert warm_disk_caches(prof, 1234)
    files = {p: p.stat().st_ino for p in cache.rglob("*.npy")}
    assert {p.parent.name for p in files} == {"textures", "bundle_maps"}
    cached_texture.cache_clear()
    trial = Trial(prof, TrialOptions(framework="cooperative", seed=1234, duration_s=0.1, frame_worker=False))
    try:
        assert Path(trial.world.imager.texture.levels[0].base.filename) in files  # the warmed file, mapped
    finally:
        trial.close()
    assert {p: p.stat().st_ino for p in cache.rglob("*.npy")} == files
    monkeypatch.setenv("PCLE_CACHE_DIR", "off")
    assert warm_disk_caches(prof, 1234) is False
    cached_texture.cache_clear()


def test_cost_by_kind_divides_each_kinds_cpu_by_its_simulated_seconds() -> None:
    from pcle_cli.studies.study import cost_by_kind

    records = [
        {"framework": "teleop", "label": "u00 teleop", "summary": {"sim_time_s": 10.0}, "registration": None},
        {"framework": "teleop", "label": "u01 teleop", "summary": {"sim_time_s": 30.0}, "registration": None},
        {"framework": "hybrid-teleop", "label": "u00 hybrid-teleop", "summary": {"sim_time_s": 20.0},
         "registration": {"time_s": 5.0}},
        # resumed: no timing of its own, so neither its CPU nor its seconds count
        {"framework": "hybrid-teleop", "label": "u01 hybrid-teleop", "summary": {"sim_time_s": 99.0},
         "registration": {"time_s": 7.0}},
    ]
    jobs = {"u00 teleop": {"cpu_s": 1.0}, "u01 teleop": {"cpu_s": 1.0}, "u00 hybrid-teleop": {"cpu_s": 2.0},
            "u00 hybrid-teleop scan": {"cpu_s": 0.25}, "u01 hybrid-teleop scan": {"cpu_s": 0.35}}
    got = cost_by_kind(records, jobs)
    assert got["teleop"] == {"simulated_s": 40.0, "cpu_s": 2.0, "cpu_ms_per_simulated_s": 50.0}
    assert got["hybrid-teleop"] == {"simulated_s": 20.0, "cpu_s": 2.0, "cpu_ms_per_simulated_s": 100.0}
    assert got["hybrid-teleop scan"] == {"simulated_s": 12.0, "cpu_s": 0.6, "cpu_ms_per_simulated_s": 50.0}


def test_the_analysis_is_imported_once_a_scan_or_trial_has_finished(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """``on_busy`` fires once, at the first status after a result that is not a cache task's."""
    from types import SimpleNamespace

    import pcle_cli.studies.runner as runner_mod
    from pcle_cli.studies.study import cache_task, dispatch, import_the_analysis, plan_study

    got: dict = {}

    class Captured(Exception):
        pass

    def capture(tasks, *args, on_status=None, on_result=None, **kwargs):
        got.update(tasks=tasks, on_status=on_status, on_result=on_result)
        raise Captured

    monkeypatch.setattr(runner_mod, "run_tasks", capture)
    jobs = plan_study(Profile(), StudyOptions(users=3, out=tmp_path / "s"))
    fired: list[int] = []
    passed: list[int] = []
    with pytest.raises(Captured):
        dispatch(jobs, 2, on_status=lambda st: passed.append(st.done), on_busy=lambda: fired.append(len(passed)))
    caches = [t for t in got["tasks"] if t.fn is cache_task]
    status = got["on_status"]
    status(SimpleNamespace(done=0, running=2))
    got["on_result"](caches[0], {"cached": True, "error": None})
    status(SimpleNamespace(done=1, running=2))
    assert fired == []  # a cache task's result does not count
    scan = next(t for t in got["tasks"] if t.name.endswith("scan"))
    monkeypatch.setattr("pcle_cli.studies.study.commit_scan", lambda job, result: None)
    got["on_result"](scan, {})
    status(SimpleNamespace(done=2, running=0))
    assert fired == []  # nothing runs
    status(SimpleNamespace(done=2, running=2))
    status(SimpleNamespace(done=3, running=2))
    assert fired == [3] and passed == [0, 1, 2, 2, 3]  # once, before the fourth status is passed on

    import sys

    import_the_analysis()
    assert "scipy.stats" in sys.modules and "statsmodels.stats.multitest" in sys.modules
