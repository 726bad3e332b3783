"""The frame worker: the same run with and without it, its errors raised in the loop, nothing left running."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pcle_cli.cli import app
from pcle_cli.profile import load_profile
from pcle_cli.trial.frame_pipeline import (QUALITY_BATCH_N, QUALITY_EVERY_FRAMES, FramePipeline, QualityBatch,
                                         frame_worker_default, quality_scores)
from pcle_cli.trial.loop import Trial, TrialOptions

needs_fork = pytest.mark.skipif(not frame_worker_default(), reason="needs fork and two CPUs")


def _run(frame_worker: bool, framework: str = "hybrid-teleop", duration_s: float = 2.5,
         faults: tuple[str, ...] = ()) -> Trial:
    prof = load_profile()
    if faults:
        from pcle_cli.profile import build_profile, profile_to_dict

        d = profile_to_dict(prof)
        d["safety"]["faults"] = list(faults)
        prof = build_profile(d)
    trial = Trial(prof, TrialOptions(framework=framework, seed=3, duration_s=duration_s, frame_worker=frame_worker))
    try:
        trial.run()
    finally:
        trial.close()
    return trial


def _same(a: list[list[float]], b: list[list[float]]) -> bool:
    return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float), equal_nan=True)


@needs_fork
@pytest.mark.parametrize("framework", ["hybrid-teleop", "hybrid-cooperative"])
def test_the_worker_gives_the_same_run(framework: str) -> None:
    # image faults on the way: a stall (frames made and dropped) and blank frames (replaced in the worker)
    faults = ("image-stall@0.6:0.2", "image-blank@1.2:0.1")
    inline, worker = _run(False, framework, faults=faults), _run(True, framework, faults=faults)
    assert worker.frames.worker and not inline.frames.worker
    assert _same(inline.recorder.traj, worker.recorder.traj)
    assert _same(inline.recorder.frames, worker.recorder.frames)
    assert inline.recorder.events == worker.recorder.events
    assert [int(i) for i in worker.recorder.sampled_index] == [int(i) for i in inline.recorder.sampled_index]
    for a, b in zip(inline.recorder.sampled_frames, worker.recorder.sampled_frames):
        assert np.array_equal(a, b)
    # the stall dropped frames; the frames in flight at the end were recorded (flush)
    n = len(worker.recorder.frames)
    assert n < math.ceil(2.5 * 60) and worker._acquired_n == n
    # the quality frames carry CPBD and MBM from the worker
    assert math.isfinite(worker.recorder.frames[0][4]) and math.isfinite(worker.recorder.frames[0][5])


class _Breaks:
    """An imager whose third frame fails."""

    def __init__(self) -> None:
        self.n = 0

    def render(self, *inputs: object) -> np.ndarray:
        self.n += 1
        if self.n == 3:
            raise ValueError("the imager broke on frame 3")
        return np.full((8, 8), 0.25, np.float32)


class _Passes:
    def frame(self, t_s: float, img: np.ndarray) -> np.ndarray:
        return img


class _Stats:
    def frame_statistics(self, img: np.ndarray) -> tuple[float, tuple[bool, bool]]:
        return float(img.sum()), (False, False)


@needs_fork
def test_an_error_in_the_worker_is_raised_for_its_frame_and_close_stops_it() -> None:
    pipe = FramePipeline(_Breaks(), _Passes(), _Stats(), worker=True, max_in_flight=2, max_frame_px=8)
    inputs = (0.001, np.zeros(2), 0.0, np.zeros(2), 0.0)
    jobs = [pipe.submit(inputs, 0.0, quality=False) for _ in range(3)]
    first = jobs[0].result()
    assert first is not None and first.image.shape == (8, 8) and first.frame_sum == pytest.approx(16.0)
    assert jobs[1].result() is not None
    with pytest.raises(ValueError, match="broke on frame 3"):
        jobs[2].result()
    proc = pipe._proc
    pipe.close()
    pipe.close()  # idempotent
    assert proc is not None and not proc.is_alive()


class _Counts:
    """An imager that numbers its frames (pixel value = its render count)."""

    def __init__(self) -> None:
        self.n = 0

    def render(self, *inputs: object) -> np.ndarray:
        self.n += 1
        return np.full((4, 4), float(self.n), np.float32)


def test_without_the_worker_frames_are_made_in_batches_in_order() -> None:
    imager = _Counts()
    pipe = FramePipeline(imager, _Passes(), _Stats(), worker=False, max_in_flight=4)
    inputs = (0.001, np.zeros(2), 0.0, np.zeros(2), 0.0)
    jobs = [pipe.submit(inputs, 0.0, quality=False) for _ in range(3)]
    assert imager.n == 0  # nothing made before a result is asked for
    first = jobs[0].result()
    assert imager.n == 3  # then every frame submitted so far, in order
    assert [float(j.result().image[0, 0]) for j in jobs] == [1.0, 2.0, 3.0]
    assert first is not None and first.frame_sum == pytest.approx(16.0)
    later = pipe.submit(inputs, 0.0, quality=False)
    assert imager.n == 3 and float(later.result().image[0, 0]) == 4.0
    assert pipe._proc is None


def test_without_the_worker_an_error_is_raised_for_its_frame_only() -> None:
    pipe = FramePipeline(_Breaks(), _Passes(), _Stats(), worker=False)
    inputs = (0.001, np.zeros(2), 0.0, np.zeros(2), 0.0)
    jobs = [pipe.submit(inputs, 0.0, quality=False) for _ in range(3)]
    assert jobs[0].result() is not None and jobs[1].result() is not None
    with pytest.raises(ValueError, match="broke on frame 3"):
        jobs[2].result()


def test_without_the_worker_dropped_frames_do_not_pile_up() -> None:
    # an image stall: frames made and dropped, never asked for; a ring's worth waiting are made
    imager = _Counts()
    pipe = FramePipeline(imager, _Passes(), _Stats(), worker=False, max_in_flight=2)
    inputs = (0.001, np.zeros(2), 0.0, np.zeros(2), 0.0)
    for _ in range(4):
        pipe.submit(inputs, 0.0, quality=False, keep=False)
    assert imager.n == 4 and not pipe._pending and not pipe._replies
    assert float(pipe.submit(inputs, 0.0, quality=False).result().image[0, 0]) == 5.0


@needs_fork
def test_pcle_run_reports_the_worker(tmp_path: Path) -> None:
    runner = CliRunner()
    for flag, expected in (("--frame-worker", True), ("--no-frame-worker", False)):
        out = tmp_path / flag.strip("-")
        res = runner.invoke(app, ["run", "-f", "cooperative", "--duration", "0.5", "--no-figures", "--out", str(out),
                                  flag, "--json"])
        assert res.exit_code == 0, res.output
        assert json.loads(res.stdout)["frame_worker"] is expected
        assert json.loads((out / "timing.json").read_text())["frame_worker"] is expected
    a, b = (tmp_path / "frame-worker" / "frames.csv").read_bytes(), (tmp_path / "no-frame-worker" / "frames.csv").read_bytes()
    assert a == b


def test_where_the_worker_cannot_start_the_frames_are_made_in_this_process(monkeypatch: pytest.MonkeyPatch) -> None:
    import multiprocessing.process as mpp

    def refuse(self: object) -> None:
        raise AssertionError("daemonic processes are not allowed to have children")

    monkeypatch.setattr(mpp.BaseProcess, "start", refuse)
    pipe = FramePipeline(_Breaks(), _Passes(), _Stats(), worker=True, max_in_flight=2, max_frame_px=8)
    inputs = (0.001, np.zeros(2), 0.0, np.zeros(2), 0.0)
    got = pipe.submit(inputs, 0.0, quality=False).result()
    assert got is not None and got.frame_sum == pytest.approx(16.0)
    assert pipe.worker is False and pipe._proc is None
    pipe.close()


def test_a_pool_of_trial_processes_makes_its_frames_in_its_own_processes() -> None:
    from concurrent.futures import ProcessPoolExecutor

    from pcle_cli.trial import frame_pipeline

    with ProcessPoolExecutor(max_workers=1, initializer=frame_pipeline.disable_frame_workers) as pool:
        assert pool.submit(frame_pipeline.frame_worker_default).result() is False
    # this process runs its trials one at a time: the worker where the machine allows it
    assert frame_pipeline.frame_worker_default() is (frame_pipeline._worker_possible() and len(frame_pipeline._cpus()) >= 2)


@needs_fork
def test_the_worker_leaves_when_its_parent_dies_without_closing_it(tmp_path: Path) -> None:
    """A loop killed mid-run (no close) leaves no frame worker behind: it sees its parent gone and exits."""
    import os
    import subprocess
    import sys
    import time

    script = tmp_path / "orphan.py"
    pid_file = tmp_path / "worker.pid"
    script.write_text(
        "import os, sys, numpy as np\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from test_frame_pipeline import _Breaks, _Passes, _Stats\n"
        "from pcle_cli.trial.frame_pipeline import FramePipeline\n"
        "pipe = FramePipeline(_Breaks(), _Passes(), _Stats(), worker=True, max_in_flight=2, max_frame_px=8)\n"
        "assert pipe.submit((0.001, np.zeros(2), 0.0, np.zeros(2), 0.0), 0.0, quality=False).result() is not None\n"
        "open(sys.argv[2], 'w').write(str(pipe._proc.pid))\n"
        "os._exit(0)\n", encoding="utf-8")
    # no pipes: the forked worker would hold them open, and run() would wait for it
    subprocess.run([sys.executable, str(script), str(Path(__file__).parent), str(pid_file)],
                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120,
                   check=True)
    pid = int(pid_file.read_text())
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        try:  # gone but not yet reaped by init shows as a zombie
            with open(f"/proc/{pid}/stat", encoding="utf-8") as fh:
                if fh.read().split(")")[-1].split()[0] == "Z":
                    return
        except OSError:
            return
        time.sleep(0.05)
    os.kill(pid, 9)
    pytest.fail(f"frame worker {pid} still running 10 s after its parent died")


def test_no_worker_is_forked_while_opencv_runs_on_several_threads() -> None:
    """OpenCV's thread pool does not survive a fork: with it on, the frames are made here."""
    import cv2

    previous = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        pipe = FramePipeline(_Breaks(), _Passes(), _Stats(), worker=True, max_in_flight=2, max_frame_px=8)
        got = pipe.submit((0.001, np.zeros(2), 0.0, np.zeros(2), 0.0), 0.0, quality=False).result()
        assert got is not None and pipe.worker is False and pipe._proc is None
        pipe.close()
    finally:
        cv2.setNumThreads(previous)


def test_a_quality_batch_fills_its_rows_when_full_and_when_scored() -> None:
    rng = np.random.default_rng(4)
    imgs = [rng.random((64, 64), dtype=np.float32) for _ in range(3)]
    rows = [[float(i), math.nan, math.nan] for i in range(3)]
    batch = QualityBatch(1, 2, batch_n=2)
    batch.add(rows[0], imgs[0])
    assert len(batch) == 1 and math.isnan(rows[0][1])  # not yet: the batch is not full
    batch.add(rows[1], imgs[1])
    assert len(batch) == 0  # full: scored together
    batch.add(rows[2], imgs[2])
    batch.score()
    batch.score()  # idempotent
    for row, img in zip(rows, imgs):
        assert (row[1], row[2]) == quality_scores(img)
        assert math.isfinite(row[1]) and math.isfinite(row[2])


def test_without_the_worker_quality_scores_are_filled_before_the_frames_are_read() -> None:
    prof = load_profile()
    trial = Trial(prof, TrialOptions(framework="hybrid-cooperative", seed=3, duration_s=5.0, frame_worker=False))
    try:
        for _ in range(int(3.2 * prof.loop.physics_hz)):  # 3.2 s: 6 quality frames, fewer than a batch
            trial.step()
        assert 0 < len(trial.recorder.quality) < QUALITY_BATCH_N
        pending_rows = [row for row in trial.recorder.frames if int(row[0]) % QUALITY_EVERY_FRAMES == 0]
        assert pending_rows and all(math.isnan(row[4]) for row in pending_rows)
        _, frames = trial.recorder.columns()  # a reader of the table: the batch is scored first
        quality = frames["frame_index"].astype(int) % QUALITY_EVERY_FRAMES == 0
        assert np.isfinite(frames["cpbd"][quality]).all() and np.isfinite(frames["mbm"][quality]).all()
        assert np.isnan(frames["cpbd"][~quality]).all()
        assert len(trial.recorder.quality) == 0
    finally:
        trial.close()
