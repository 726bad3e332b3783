"""Library functions behind ``pcle run`` and ``pcle report`` (the commands stay thin)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from pcle_cli.atomic import unique_dir
from pcle_cli.errors import PcleInputError
from pcle_cli.trial.loop import Trial, TrialOptions, write_run
from pcle_cli.profile import Profile
from pcle_cli.trial.recorder import RunData, read_run
from pcle_cli.trial.task_metrics import contact_summary_from_events, diagnostics_of_columns, metrics_of_columns


def default_run_dir(framework: str, seed: int, parent: str | Path = "runs") -> Path:
    """``runs/<framework>-s<seed>`` (with a numeric suffix when taken)."""
    safe = framework.replace(":", "_").replace("/", "_")
    return unique_dir(parent, f"{safe}-s{seed}")


def load_prior_file(path: str | Path) -> Any:
    """Read a prior model written by ``pcle register``."""
    from pcle_cli.focus.prior_model import QuadricModel

    return QuadricModel.load(path)


def run_one(profile: Profile, framework: str, seed: int, run_dir: Path, *, prior: Any | None = None,
            axial_variant: str = "combined", duration_s: float | None = None,
            start_clearance_um: float | None = None, path_file: str | None = None, realtime: bool = False,
            on_progress: Callable[[float, float], None] | None = None, figures: bool = True,
            frame_worker: bool | None = None, diagnostics: bool = False) -> dict[str, Any]:
    """Run one trial, write its run directory (with its figures when ``figures``) and return the run summary for the CLI.

    ``diagnostics``: add the run's truth diagnostics (``"diagnostics"``: :func:`trial_diagnostics`,
    the values :func:`read_diagnostics` reads back from the files, without parsing them).

    ``frame_worker``: make the frames in a worker process (:mod:`pcle_cli.trial.frame_pipeline`;
    the same run either way); ``None`` chooses it when the process may use two CPUs, the run
    lasts a few simulated seconds (:func:`~pcle_cli.trial.frame_pipeline.frame_worker_default`)
    and it is not paced to the wall clock (``realtime``).
    """
    from pcle_cli.trial.frame_pipeline import frame_worker_default

    opts = TrialOptions(framework=framework, seed=seed, prior=prior, axial_variant=axial_variant,
                        duration_s=duration_s, start_clearance_um=start_clearance_um, path_file=path_file,
                        realtime=realtime, extra_meta=prior_meta(prior),
                        # paced to the wall clock, a loop has time to spare: no worker polling beside it
                        frame_worker=(not realtime and frame_worker_default(duration_s if duration_s is not None
                                                                            else profile.task.duration_s)
                                      if frame_worker is None else frame_worker))
    if realtime:  # no first-use compile inside the real-time loop
        from pcle_cli.trial.warmup import warm_kernels

        warm_kernels(profile, framework, prior=prior, axial_variant=axial_variant)
    trial = Trial(profile, opts)
    try:
        result = trial.run(on_progress=on_progress)
        out_dir = write_run(trial, result, Path(run_dir), figures=figures)
    finally:
        trial.close()
    note = None
    if trial.framework.axial == "autofocus" and prior is None:
        note = "no --prior given: the hybrid framework used Algorithm 1 (image optimizer) alone"
    outcome = run_outcome(trial, result, out_dir, note=note)
    if diagnostics:
        outcome["diagnostics"] = trial_diagnostics(trial, outcome["metrics"].get("time_to_focus_s"))
    return outcome


def prior_meta(prior: Any | None) -> dict[str, Any]:
    """Run metadata from the prior model: its registration time (counted in the hybrid task time)."""
    return {} if prior is None else {"registration_time_s": getattr(prior, "registration_time_s", None)}


def run_outcome(trial: Trial, result: Any, out_dir: Path, note: str | None = None) -> dict[str, Any]:
    """The run summary the CLI prints (``--json``) for a finished, written trial."""
    opts = trial.options
    autofocus = trial.framework.axial == "autofocus"
    return {
        "framework": trial.spec.name,
        "seed": opts.seed,
        "run_dir": str(out_dir),
        "done": result.done,
        "rtf": round(result.rtf, 2),
        "frame_worker": trial.frames.worker,
        "deadline_misses": result.deadline_misses,
        "axial": (opts.axial_variant if opts.prior is not None else "optimizer") if autofocus else None,
        "metrics": result.metrics.as_dict(),
        "note": note,
    }


def report_run(run_dir: str | Path) -> dict[str, Any]:
    """Recompute a run's metrics from its files and compare with its ``summary.json``."""
    run = read_run(run_dir)
    prof = run.profile
    tr, fr = run.traj, run.frames
    metrics = metrics_of_columns(tr, fr, prof.focus.thresholds.t2, 1.0 / prof.loop.control_hz,
                                 float(run.summary["sim_time_s"]), fov_um=prof.imaging.fov_um).as_dict()
    recorded = run.summary["metrics"]  # a run older than a metric lacks its key: compare what it has
    return {
        "framework": run.summary["framework"],
        "seed": run.summary["seed"],
        "run_dir": str(run.path),
        "metrics": metrics,
        "matches_summary": {k: metrics.get(k) for k in recorded} == recorded,
        "diagnostics": run_diagnostics(run, metrics.get("time_to_focus_s")),
        "contact": contact_summary_from_events(run.events),
    }


def read_diagnostics(run_dir: str | Path) -> dict[str, Any] | None:
    """:func:`run_diagnostics` of the run directory ``run_dir``, or ``None`` when it cannot be read.

    The time to focus is the summary's (``pcle report`` checks it against the files): no
    metric is recomputed.
    """
    try:
        run = read_run(run_dir)
    except PcleInputError:
        return None
    return run_diagnostics(run, run.summary["metrics"].get("time_to_focus_s"))


def trial_diagnostics(trial: Trial, time_to_focus_s: float | None) -> dict[str, Any]:
    """:func:`run_diagnostics` of a finished trial from its recorder's memory, as its files hold the values.

    ``trajectory.csv`` writes each value's shortest round-trip text, and integral values as
    integers: reading it back gives the same floats, except that ``-0.0`` comes back as ``0.0``
    (written ``0``). Adding ``0.0`` does the same to the columns in memory, so the diagnostics
    are those of :func:`read_diagnostics` without writing, reading and parsing the tables
    (about 0.2 s for a 140 s trial; ``tests/test_study.py`` holds the two equal).
    """
    ttf = None if time_to_focus_s is None else float(time_to_focus_s)
    return diagnostics_of_columns(trajectory_as_written(trial), 1.0 / trial.profile.loop.control_hz, ttf).as_dict()


def trajectory_as_written(trial: Trial) -> dict[str, Any]:
    """The trial's trajectory columns with the values ``trajectory.csv`` gives back (bit for bit)."""
    traj, _ = trial.recorder.columns()
    return {k: v + 0.0 for k, v in traj.items()}  # -0.0 -> 0.0, as the CSV text gives it back


def run_diagnostics(run: RunData, time_to_focus_s: float | None) -> dict[str, Any]:
    """The truth-side :class:`~pcle_cli.trial.task_metrics.MotionDiagnostics` of a run read back."""
    ttf = None if time_to_focus_s is None else float(time_to_focus_s)
    return diagnostics_of_columns(run.traj, 1.0 / run.profile.loop.control_hz, ttf).as_dict()
