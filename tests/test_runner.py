"""The job runner (pcle_cli.studies.runner) on small pure tasks: order, needs, failures, killed workers.

The tasks are module-level functions (every backend pickles them by reference). A task that
must fail or kill its worker only on its first attempt keeps a marker file in ``tmp_path``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

from pcle_cli.errors import PcleInputError
from pcle_cli.studies.runner import RunnerSpec, Task, probe, ranks, run_tasks, runner_spec

from job_support import always_fail, fail_once, find_file, find_file_plus, kill_once, leave_file, plus, square


def test_rank_is_the_longest_chain_to_the_end() -> None:
    tasks = [Task("scan", square, 1, cost=3.0), Task("trial", plus, 1, cost=5.0, needs=("scan",)),
             Task("other", square, 2, cost=6.0)]
    assert ranks(tasks) == {"scan": 8.0, "trial": 5.0, "other": 6.0}
    with pytest.raises(ValueError, match="cycle"):
        ranks([Task("a", plus, 1, needs=("b",)), Task("b", plus, 1, needs=("a",))])


def test_inline_runs_longest_chain_first_and_passes_needs() -> None:
    order: list[str] = []
    got: dict[str, Any] = {}

    def on_result(task: Task, value: Any) -> None:
        order.append(task.name)
        got[task.name] = value

    tasks = [Task("short", square, 2, cost=1.0), Task("scan", square, 3, cost=2.0),
             Task("trial", plus, 1, cost=2.0, needs=("scan",)), Task("long", square, 4, cost=3.5),
             Task("with-given", plus, 5, needs=("prior",))]
    report = run_tasks(tasks, 1, on_result=on_result, given={"prior": 100})
    assert order == ["scan", "long", "trial", "short", "with-given"]  # ranks 4, 3.5, 2, 1, 1 (ties by position)
    assert got == {"short": 4, "scan": 9, "trial": 10, "long": 16, "with-given": 105}
    assert report.failures == [] and sorted(report.done) == sorted(got)
    t = report.timing()
    assert t["engine"] == "inline" and t["workers"] == 1 and set(t["jobs"]) == set(got)


@pytest.mark.parametrize("jobs", [1, 2])
def test_after_waits_for_the_work_left_behind_without_taking_its_result(tmp_path: Path, jobs: int) -> None:
    """A task ``after`` another starts once it has finished and gets only its own needs' results;
    the client sees its own task. With two workers and no wait, the finders would start beside the
    drawer and miss its file."""
    drawn = str(tmp_path / "texture")
    got: dict[str, Any] = {}
    fns: dict[str, Any] = {}

    def on_result(task: Task, value: Any) -> None:
        got[task.name], fns[task.name] = value, task.fn

    tasks = [Task("draw", leave_file, (drawn, 0.5), cost=0.1), Task("two", square, 2, cost=0.1),
             Task("find", find_file, drawn, cost=5.0, after=("draw",)),
             Task("find-plus", find_file_plus, (drawn, 1), cost=4.0, needs=("two",), after=("draw",))]
    report = run_tasks(tasks, jobs, on_result=on_result)
    assert report.failures == []
    assert got == {"draw": "result nobody takes", "two": 4, "find": True, "find-plus": (True, 5)}
    assert fns == {"draw": leave_file, "two": square, "find": find_file, "find-plus": find_file_plus}
    # a failed ``after`` stops its dependants as a failed need does
    report = run_tasks([Task("broken", always_fail, 1), Task("find", find_file, drawn, after=("broken",))], jobs)
    assert {f.name: f.attempts for f in report.failures} == {"broken": 2, "find": 0}


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failure_is_retried_then_reported_and_the_rest_finishes(tmp_path: Path, jobs: int) -> None:
    got: dict[str, Any] = {}
    tasks = [Task("flaky", fail_once, (str(tmp_path / "flaky"), 7), seed=11),
             Task("broken", always_fail, 3, seed=42),
             Task("after-broken", plus, 1, seed=43, needs=("broken",)),
             Task("fine", square, 5, seed=1)]
    report = run_tasks(tasks, jobs, on_result=lambda t, v: got.__setitem__(t.name, v))
    assert got == {"flaky": 7, "fine": 25}
    fails = {f.name: f for f in report.failures}
    assert set(fails) == {"broken", "after-broken"}
    assert fails["broken"].seed == 42 and fails["broken"].attempts == 2 and "bad 3" in fails["broken"].error
    assert fails["after-broken"].attempts == 0 and "broken failed" in fails["after-broken"].error
    assert report.timings["flaky"]["attempts"] == 2 and report.retried == 2  # flaky once, broken once


def test_a_killed_local_worker_has_its_job_retried(tmp_path: Path) -> None:
    """SIGKILL of a worker process mid-job breaks the pool; the job runs again, nothing is lost or doubled."""
    seen: list[tuple[str, Any]] = []
    tasks = [Task(f"k{i}", kill_once, (str(tmp_path / f"k{i}"), i), seed=i) for i in range(3)] + \
            [Task("dep", plus, 1, needs=("k2",))]
    report = run_tasks(tasks, 2, on_result=lambda t, v: seen.append((t.name, v)))
    assert sorted(seen) == [("dep", 21), ("k0", 0), ("k1", 10), ("k2", 20)]  # each result exactly once
    assert report.failures == [] and report.retried >= 3
    assert all((tmp_path / f"k{i}").read_text() != str(os.getpid()) for i in range(3))  # killed elsewhere


def test_runner_options_are_checked_in_one_line() -> None:
    assert runner_spec(jobs=3) == RunnerSpec(jobs=3)
    for kwargs, needle in (({"jobs": 0}, "--jobs"), ({"cluster": "remote"}, "--cluster 'remote'"),
                           ({"cluster": "local:0"}, "local:N"), ({"scheduler": "tcp://host"}, "tcp://HOST:PORT"),
                           ({"cluster": "local", "scheduler": "tcp://h:1"}, "exclude each other")):
        with pytest.raises(PcleInputError, match=needle):
            runner_spec(**kwargs)


def test_a_dead_scheduler_is_refused_quickly(cli: Any) -> None:
    import socket

    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(PcleInputError, match="nothing answers"):
        probe(f"tcp://127.0.0.1:{port}")
    res = cli("study", "--users", "2", "--scheduler", f"tcp://127.0.0.1:{port}", "--json")
    assert res.exit_code == 2 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --scheduler") and "dask scheduler" in lines[0]


def test_cluster_without_dask_says_how_to_install(cli: Any, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # as if the extra were not installed
    for args in (("study", "--users", "2", "--cluster", "local:2"), ("stress", "--cluster", "local"),
                 ("experiment", "1", "--cluster", "local"), ("sweep", "--seeds", "0-1", "--cluster", "local")):
        res = cli(*args, "--out", str(tmp_path / "x"), "--json") if args[0] != "stress" else cli(*args, "--json")
        lines = res.stderr.strip().splitlines()
        assert res.exit_code == 2 and len(lines) == 1, (args, res.stderr)
        assert "pip install 'pcle[cluster]'" in lines[0]
    assert not (tmp_path / "x").exists()


def test_an_unfinished_study_folder_points_to_resume(cli: Any, tmp_path: Path) -> None:
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "plan.json").write_text('{"kind": "pcle-study-plan"}\n')
    res = cli("study", "--users", "2", "--out", str(tmp_path / "s"), "--json")
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1 and f"--resume {tmp_path / 's'}" in lines[0], res.stderr


def test_status_counts_the_running_tasks_after_the_pool_is_refilled() -> None:
    """With work waiting, every status shows the pool full: a finished task's place is filled first."""
    from job_support import nap

    seen: list[Any] = []
    tasks = [Task(f"t{i}", nap, i, seed=i, cost=1.0) for i in range(6)]
    report = run_tasks(tasks, RunnerSpec(jobs=2), on_status=seen.append)
    assert len(report.done) == 6 and seen
    waiting = [s for s in seen if s.done + s.failed + s.running < s.total]
    assert waiting and all(s.running == 2 for s in waiting), [(s.done, s.running) for s in seen]
    assert seen[-1].done == 6 and seen[-1].running == 0
