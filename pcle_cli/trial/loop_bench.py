"""``pcle bench`` rows for the closed loop, each timed as the loop runs it (issue 15, honest benches).

- ``control_tick``: the whole control tick of :meth:`Trial._control_tick` (operator, device and
  haptics, observation, safety monitor, framework, velocity QP, truth for the recorder) on a
  running hybrid-teleop trial; the physics ticks and frames between two control ticks run
  outside the timing, so every timed tick sees a new state.
- ``trial_second``: one simulated second of the whole loop (600 physics ticks, 200 control
  ticks, 60 frames) as ``pcle run`` runs it: 1000 ms / its median is the real-time factor.
  With two CPUs the frames are made in the frame worker process during their latency
  (:mod:`pcle_cli.trial.frame_pipeline`); ``trial_second_inline`` is the same second on one
  CPU, without the worker (about what each trial of a study costs, whose processes keep every
  CPU busy).
- ``physics_step``: one control period of :meth:`World.step` (its physics ticks: the SHER's command
  path at each, the MTM's client at ``teleop.mtm_step_hz``) at the joint targets a hybrid-teleop
  trial commanded, in their order (one tick each until issue 15's fifteenth round, when the MTM
  began to step once a period and a single tick's median would leave it out).
- ``clearance``: one clearance ray query (the cache miss, what a new joint state costs) at the
  lens poses of that trial.
- ``startup``: a whole ``pcle run`` process of 0.01 s (the shortest it takes, 6 physics ticks): interpreter and imports,
  profile, world and first tick, then the run directory written (figures included).
- ``study_job``: one trial of :data:`STUDY_JOB_S` simulated seconds as a study's worker runs it
  (participant 0's operator, hybrid teleop, one CPU): the trial built, run, its run directory
  written without figures and its truth diagnostics taken. The loop stages leave out what a job
  costs around its loop, which was 19-31 % of a study trial's CPU before the thirteenth round of
  issue 15 (writing and reading back the tables); this row shows it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from itertools import cycle

import numpy as np

from pcle_cli.profile import load_profile
from pcle_cli.trial.frame_pipeline import frame_worker_default
from pcle_cli.trial.loop import Trial, TrialOptions


def _warm_trial(framework: str = "hybrid-teleop", warm_s: float = 1.0, frame_worker: bool = False) -> Trial:
    trial = Trial(load_profile(), TrialOptions(framework=framework, seed=0, duration_s=3600.0,
                                               frame_worker=frame_worker))
    while trial.time_s < warm_s:
        trial.step()
    return trial


def _setup_control_tick() -> Callable[[], object]:
    trial = _warm_trial()
    every, frame_every = trial.rates.control_every, trial.rates.imaging_every

    def tick() -> object:
        trial._control_tick()
        return trial.last_qd

    def between() -> float:
        # the rest of this physics tick and the ticks up to the next control tick, as Trial.step runs them
        trial.world.step()
        trial.tick += 1
        while trial.tick % every:
            trial.step()
        if trial.tick % frame_every == 0:
            trial._acquire_frame()  # a frame due on this tick comes before its control tick
        return trial.time_s

    while trial.tick % every:
        trial.step()
    between.__doc__ = "untimed: physics and frames between two control ticks"
    tick.between = between  # type: ignore[attr-defined]
    return tick


def _setup_trial_second(frame_worker: bool | None = None) -> Callable[[], object]:
    trial = _warm_trial(frame_worker=frame_worker_default() if frame_worker is None else frame_worker)
    n = trial.rates.physics_hz

    def second() -> object:
        for _ in range(n):
            trial.step()
        return trial.tick

    second.close = trial.close  # type: ignore[attr-defined]
    return second


def _setup_trial_second_inline() -> Callable[[], object]:
    return _setup_trial_second(frame_worker=False)


def _trial_record(seconds: float = 2.0) -> tuple[Trial, list[np.ndarray], list[tuple[np.ndarray, np.ndarray]]]:
    """A warm hybrid-teleop trial run ``seconds`` further: its joint targets and lens poses per control tick."""
    trial = _warm_trial()
    robot = trial.world.robot
    targets, poses = [], []
    end = trial.tick + int(seconds * trial.rates.physics_hz)
    while trial.tick < end:
        trial.step()
        if trial.tick % trial.rates.control_every == 0:
            targets.append(np.asarray(robot.q_target(), dtype=float).copy())
            p, R = robot.tip_pose()
            poses.append((p.copy(), R[:, 2].copy()))
    return trial, targets, poses


def _setup_physics_step() -> Callable[[], object]:
    trial, targets, _ = _trial_record()
    world, robot = trial.world, trial.world.robot
    every = trial.rates.control_every
    seq = cycle(targets)

    def step() -> object:
        # One control period: its new joint target, then its physics ticks as the loop runs them
        # (the SHER's command path at each, the MTM's client once at its default rate), so that the
        # median is not the cheap ticks alone.
        robot.set_joint_targets(next(seq))
        world.step(every)
        return world.tick

    return step


def _setup_clearance() -> Callable[[], object]:
    trial, _, poses = _trial_record()
    eye = trial.world.eye
    seq = cycle(poses)

    def query() -> float:
        p, axis = next(seq)
        return eye.clearance_m(p, axis)  # the ray query itself (World.clearance_m caches it per joint state)

    return query


def _setup_startup() -> Callable[[], object]:
    tmp = tempfile.mkdtemp(prefix="pcle_bench_startup_")
    run_dir = os.path.join(tmp, "run")
    cmd = [sys.executable, "-m", "pcle_cli", "run", "-f", "hybrid-teleop", "--seed", "0",
           "--duration", "0.01", "--out", run_dir, "--json"]

    def start() -> object:
        shutil.rmtree(run_dir, ignore_errors=True)
        res = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=False)
        if res.returncode != 0:
            raise RuntimeError(f"startup bench: pcle run failed: {res.stderr.strip().splitlines()[-1:]}")
        return res.returncode

    start.min_calls = 5  # type: ignore[attr-defined]
    return start


#: Simulated seconds of the ``study_job`` stage's trial (assumption: long enough that its tables
#: weigh against its loop as in a study's trials, which run 58-180 s (at 10 s the change they
#: measure was inside the host's noise), short enough to time three after three warm-ups in about
#: 10 s; its fixed cost, about 0.12-0.15 s to build the trial, weighs a little more than in a study).
STUDY_JOB_S = 30.0


def _setup_study_job() -> Callable[[], object]:
    from pathlib import Path

    from pcle_cli.operator.population import draw_user
    from pcle_cli.trial.runs import run_one

    base = load_profile()
    prof = base.model_copy(update={"operator": draw_user(base.operator, 0, 0)})
    tmp = tempfile.mkdtemp(prefix="pcle_bench_job_")
    run_dir = Path(tmp) / "run"

    def job() -> object:
        shutil.rmtree(run_dir, ignore_errors=True)
        return run_one(prof, "hybrid-teleop", 0, run_dir, duration_s=STUDY_JOB_S, figures=False, frame_worker=False,
                       diagnostics=True)

    job.min_calls = 3  # type: ignore[attr-defined]
    job.close = lambda: shutil.rmtree(tmp, ignore_errors=True)  # type: ignore[attr-defined]
    return job


#: Timed stages for ``pcle bench`` (name -> (setup, description)); ``pcle_cli.bench`` collects them.
BENCH_STAGES = {
    "control_tick": (_setup_control_tick, "the whole control tick as the loop runs it (hybrid-teleop): operator, devices, observation, safety, framework, QP, truth"),
    "trial_second": (_setup_trial_second, "one simulated second of the whole loop (hybrid-teleop) as `pcle run` runs it (frame worker when 2 CPUs): 1000 ms / this = real-time factor"),
    "trial_second_inline": (_setup_trial_second_inline, "the same second on one CPU, frames made in the loop's process (as in a study's worker)"),
    "physics_step": (_setup_physics_step, "one control period of World.step (3 physics ticks: SHER command path, PyBullet, the MTM's client) at a hybrid-teleop trial's joint targets"),
    "clearance": (_setup_clearance, "one clearance ray query (cache miss) at a hybrid-teleop trial's lens poses"),
    "startup": (_setup_startup, "a whole `pcle run` process of 0.01 s (6 ticks): start, imports, world, first tick, run directory written"),
    "study_job": (_setup_study_job, f"one {STUDY_JOB_S:g} s trial as a study's worker runs it: built, run, run directory written, diagnostics taken (divide by {STUDY_JOB_S:g} for a simulated second)"),
}
