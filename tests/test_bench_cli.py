"""``pcle bench`` through CliRunner: JSON shape, registered stages, stage selection, bad stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pcle_cli import bench


def test_bench_json_selected_stages(cli) -> None:
    res = cli("bench", "--json", "--stage", "cr", "--stage", "intensity", "--min-time", "0.05")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert set(out["stages"]) == {"cr", "intensity"}
    cr = out["stages"]["cr"]
    assert 0 < cr["median_ms"] <= cr["p99_ms"]
    assert cr["margin_ms"] == bench.FRAME_BUDGET_MS - cr["median_ms"]
    assert {"cpu", "python", "numpy", "opencv"} <= set(out["machine"])


def test_every_metric_and_core_removal_is_registered() -> None:
    stages = bench.discover()
    assert {"cr", "mbm", "cpbd", "piqe", "brisque", "intensity", "core_removal"} <= set(stages)


def test_registered_stage_is_timed(cli) -> None:
    calls = []
    bench.register_stage("test_noop", lambda: (lambda: calls.append(1)), "no-op")
    try:
        res = cli("bench", "--json", "--stage", "test_noop", "--min-time", "0.05")
        assert res.exit_code == 0
        assert json.loads(res.stdout)["stages"]["test_noop"]["calls_n"] >= 50 and len(calls) >= 50
        table = cli("bench", "--stage", "test_noop", "--min-time", "0.05")
        assert table.exit_code == 0 and "test_noop" in table.stdout
    finally:
        bench._STAGES.pop("test_noop", None)


def test_unknown_stage_exits_2(cli) -> None:
    res = cli("bench", "--stage", "crr")
    assert res.exit_code == 2
    assert "did you mean 'cr'" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_loop_stages_time_what_the_loop_runs() -> None:
    """The closed-loop rows: a control tick sees a new state each call (physics between, untimed),
    the clearance row is a real ray query (finite, changing), physics steps advance the world."""
    stages = bench.discover()
    tick = stages["control_tick"].setup()
    times = []
    for _ in range(3):
        tick()
        times.append(tick.between())
    assert times[0] < times[1] < times[2]  # the loop moved on between the timed ticks
    clearance = stages["clearance"].setup()
    values = [clearance() for _ in range(20)]
    assert all(np.isfinite(values)) and len(set(values)) > 1
    step = stages["physics_step"].setup()
    assert step() < step()
    calls, med, p99 = bench.time_stage(tick, min_calls=5, min_time_s=0.0, warmup=1)
    assert calls == 5 and 0 < med <= p99


def test_startup_stage_runs_a_whole_process(tmp_path) -> None:
    start = bench.discover()["startup"].setup()
    assert start.min_calls == 5
    assert start() == 0


def test_study_job_stage_runs_a_whole_job(monkeypatch) -> None:
    """The job stage builds, runs and writes a trial and takes its diagnostics, as a study's worker does."""
    from pcle_cli.trial import loop_bench

    monkeypatch.setattr(loop_bench, "STUDY_JOB_S", 0.2)
    job = bench.discover()["study_job"].setup()
    try:
        assert job.min_calls == 3
        out = job()
        assert out["diagnostics"] is not None and out["frame_worker"] is False
        assert (Path(out["run_dir"]) / "COMPLETE").exists() and not (Path(out["run_dir"]) / "cr.png").exists()
        again = job()  # the same folder, written again
        assert again["metrics"] == out["metrics"]
    finally:
        job.close()
    assert not Path(out["run_dir"]).exists()
