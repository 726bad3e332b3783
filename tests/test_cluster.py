"""Jobs on Dask (the ``cluster`` extra): byte-identical to --jobs 1, killed workers, failed jobs, --resume.

One LocalCluster of two single-threaded worker processes serves the module (``--scheduler``);
``--cluster local:2`` starts its own, as a user's command does. Every study here is the
test-sized one of tests/test_study.py (2 participants, 0.2 mm side, 1.2 s cap, 256 px frames),
run with the same relative ``--out`` in its own folder, so that even the paths in the JSON agree.
The whole file simulates about three such studies (a reference, the same on ``local:2``, and one
that is interrupted, loses a job and is resumed on the scheduler with a worker killed).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

pytest.importorskip("distributed", reason="the cluster extra is not installed (pip install 'pcle[cluster]')")

from pcle_cli.cli import app  # noqa: E402
from pcle_cli.studies.runner import RunnerSpec, Task, run_tasks  # noqa: E402
from pcle_cli.trial.recorder import UNREPRODUCIBLE_FILES  # noqa: E402

from job_support import always_fail, kill_once, square  # noqa: E402

TINY = ["--side-mm", "0.2", "--duration", "1.2", "--start-clearance-um", "800",
        "--set", "imaging.texture_px_um=2", "--set", "imaging.frame_px=256"]
STUDY = ["study", "--users", "2", "--seed", "5", "--out", "s", "--json", *TINY]
#: The trial that fails (an injected exception) in the fault test.
BROKEN = "u01 teleop"


def _invoke(folder: Path, *args: str) -> Any:
    folder.mkdir(parents=True, exist_ok=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(folder)
        return CliRunner().invoke(app, list(args))


def _study(folder: Path, *args: str) -> dict[str, Any]:
    """``pcle study`` run in ``folder`` (relative --out s); its JSON object."""
    res = _invoke(folder, *STUDY, *args)
    assert res.exit_code == 0, (res.stdout, res.stderr, res.exception)
    return json.loads(res.stdout)


def _tree(folder: Path) -> dict[str, bytes]:
    """Every deterministic file of a study folder (timing.json and environment.json say when and where)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name not in UNREPRODUCIBLE_FILES}


def _untimed(result: dict[str, Any]) -> str:
    return json.dumps({k: v for k, v in result.items() if k != "timing"}, sort_keys=True)


@pytest.fixture(scope="module")
def scheduler() -> Iterator[Any]:
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    folder = tmp_path_factory.mktemp("jobs1")
    return folder / "s", _study(folder, "--jobs", "1")


# --------------------------------------------------------------------------- pure tasks on the scheduler


def test_dask_retries_a_killed_worker_and_reports_a_job_failing_twice(scheduler: Any, tmp_path: Path) -> None:
    seen: list[tuple[str, Any]] = []
    tasks = [Task("killer", kill_once, (str(tmp_path / "k"), 4), seed=7), Task("broken", always_fail, 3, seed=42),
             Task("after-broken", square, 1, needs=("broken",)), Task("fine", square, 5, seed=1)]
    spec = RunnerSpec(scheduler=scheduler.scheduler.address)
    report = run_tasks(tasks, spec, on_result=lambda t, v: seen.append((t.name, v)))
    assert sorted(seen) == [("fine", 25), ("killer", 40)]  # each result exactly once, the killed job's too
    assert (tmp_path / "k").read_text() != str(os.getpid())  # it was a worker that died, not this process
    fails = {f.name: f for f in report.failures}
    assert set(fails) == {"broken", "after-broken"}
    assert fails["broken"].seed == 42 and fails["broken"].attempts == 2 and "bad 3" in fails["broken"].error
    assert fails["after-broken"].attempts == 0 and "broken failed" in fails["after-broken"].error
    t = report.timing()
    assert t["engine"] == "dask-scheduler" and t["workers"] == 2 and set(t["jobs"]) == {"fine", "killer"}


# --------------------------------------------------------------------------- studies


def test_local_cluster_is_byte_identical_to_jobs_1(reference: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    ref_dir, ref = reference
    got = _study(tmp_path, "--cluster", "local:2")
    assert _untimed(got) == _untimed(ref)
    assert _tree(tmp_path / "s") == _tree(ref_dir)  # run directories, records, priors, figures, study.json
    t = got["timing"]
    assert t["engine"] == "dask-local" and t["workers"] == 2 and t["failed"] == 0
    assert t["wall_s"] > 0 and t["cpu_s"] > 0 and len(t["jobs"]) == 14  # 8 trials + 4 registration scans + 2 textures
    assert all(j["wall_s"] >= 0 and j["worker"] for j in t["jobs"].values())
    # each framework's trials and each hybrid's scans, their CPU over their simulated seconds
    kinds = t["by_kind"]
    assert set(kinds) == {"cooperative", "teleop", "hybrid-cooperative", "hybrid-teleop",
                          "hybrid-cooperative scan", "hybrid-teleop scan"}
    assert abs(sum(k["simulated_s"] for k in kinds.values()) - t["simulated_s"]) < 0.1
    assert all(k["cpu_ms_per_simulated_s"] > 0 for k in kinds.values())
    assert json.loads((tmp_path / "s" / "timing.json").read_text())["jobs"] == t["jobs"]
    assert "timing" not in json.loads((tmp_path / "s" / "study.json").read_text())


class _Killer(threading.Thread):
    """SIGKILL the worker process of the first trial job seen executing for 0.3 s (once)."""

    def __init__(self, client: Any) -> None:
        super().__init__(daemon=True)
        self.client, self.killed, self.stop = client, None, threading.Event()

    def run(self) -> None:
        seen: dict[str, float] = {}
        while not self.stop.is_set() and self.killed is None:
            try:
                running = self.client.run(lambda dask_worker: [ts.key for ts in dask_worker.state.executing])
                pids = self.client.run(os.getpid)
            except Exception:  # a worker is (re)starting
                time.sleep(0.1)
                continue
            now = time.monotonic()
            for addr, keys in running.items():
                for key in keys:
                    if key.endswith(("scan", "texture")) or addr not in pids:
                        continue
                    if now - seen.setdefault(key, now) > 0.3:
                        os.kill(pids[addr], signal.SIGKILL)
                        self.killed = key
                        return
            time.sleep(0.05)


def test_interrupted_study_loses_a_job_then_resumes_on_a_cluster_with_a_worker_killed(
        reference: tuple[Path, dict[str, Any]], scheduler: Any, tmp_path: Path) -> None:
    """The client dies after 3 trials; --resume skips them and finishes without the broken trial (named,
    with its seed); a second --resume on the scheduler runs only that one, survives its worker being
    killed, and the folder is byte-identical to the uninterrupted study."""
    import pcle_cli.studies.study as study_mod
    from pcle_cli.commands._common import resolve_profile
    from pcle_cli.commands.study import task_overrides
    from pcle_cli.studies.study import StudyOptions, participant_seed, run_study

    ref_dir, ref = reference
    sets = [TINY[i + 1] for i in range(len(TINY)) if TINY[i] == "--set"]
    prof = resolve_profile("default", sets, **task_overrides(0.2, 1.2, 800.0))
    real_trial = study_mod.trial_task

    def broken_trial(job: Any, scan: Any = None) -> Any:  # inline (--jobs 1), so the patch is seen
        if job.label == BROKEN:
            raise RuntimeError("injected: the trial's simulation broke")
        return real_trial(job, scan)

    finished: list[str] = []

    def client_dies(rec: dict[str, Any]) -> None:
        finished.append(rec["run_dir"])
        if len(finished) == 3:
            raise KeyboardInterrupt  # the client's process dies: the files written so far stay

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(study_mod, "trial_task", broken_trial)
        mp.chdir(tmp_path)
        with pytest.raises(KeyboardInterrupt):
            run_study(prof, StudyOptions(users=2, seed=5, jobs=1, out=Path("s")), on_done=client_dies)
        assert not (tmp_path / "s" / "study.json").exists()
        kept = {d: (tmp_path / d / "summary.json").stat() for d in finished}

        # 1st --resume, inline, the broken trial fails twice: named with its seed, the rest finishes
        res = CliRunner().invoke(app, ["study", "--resume", "s", "--jobs", "1", "--json"])
    assert res.exit_code == 0, (res.stdout, res.stderr, res.exception)
    got = json.loads(res.stdout)
    seed = participant_seed(5, 1)
    assert [(m["name"], m["seed"], m["attempts"]) for m in got["missing"]] == [(BROKEN, seed, 2)]
    assert "injected" in got["missing"][0]["error"]
    lines = res.stderr.strip().splitlines()
    assert lines == [f"missing: {BROKEN} (seed {seed}): RuntimeError: injected: the trial's simulation broke",
                     "1 job(s) missing; the study's results are without them"]
    assert got["timing"]["resumed_trials"] == 3 and got["timing"]["failed"] == 1
    manifest = json.loads((tmp_path / "s" / "study.json").read_text())
    assert len(manifest["records"]) == 7 and manifest["missing"][0]["name"] == BROKEN
    for d, st in kept.items():  # finished trials were not run again
        now = (tmp_path / d / "summary.json").stat()
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns), d
    kept = {p: p.stat() for p in (tmp_path / "s").glob("u*/*/summary.json")}
    assert len(kept) == 7

    # 2nd --resume, on the running scheduler, nothing broken: only the missing trial runs; its worker is killed
    killer = _Killer(scheduler)
    killer.start()
    try:
        res = _invoke(tmp_path, "study", "--resume", "s", "--scheduler", scheduler.scheduler.address, "--json")
    finally:
        killer.stop.set()
        killer.join(5)
    assert res.exit_code == 0, (res.stdout, res.stderr, res.exception)
    got = json.loads(res.stdout)
    assert killer.killed is not None and killer.killed.endswith(BROKEN.replace(" ", "_")), killer.killed
    assert got["timing"]["engine"] == "dask-scheduler" and got["timing"]["resumed_trials"] == 7
    # finished trials and scans are not run again (the missing trial's participant's texture task is: a cache lookup)
    assert list(got["timing"]["jobs"]) == [BROKEN, "u01 texture"]
    for p, st in kept.items():
        now = p.stat()
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns), p
    assert got["missing"] == [] and res.stderr.strip() == ""
    assert _untimed(got) == _untimed(ref)
    assert _tree(tmp_path / "s") == _tree(ref_dir)


def test_resume_needs_a_plan(tmp_path: Path, cli: Any) -> None:
    res = cli("study", "--resume", str(tmp_path), "--json")
    assert res.exit_code == 2 and "no plan.json" in res.stderr
