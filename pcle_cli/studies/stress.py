"""Randomised stress trials: frameworks x seeds x patient motion x tremor x injected faults.

Each trial is short (``duration_s`` of simulated time, 5 s by default) on a small triangle,
starting near the focus distance so that the auto-focus is engaged when the faults strike.
Per trial, drawn from ``default_rng([seed, framework_index, trial])`` (so results do not depend on
``--jobs`` or on the order in which workers finish):

- the operator seed (tremor, drift, perception), and the world seed from a pool of
  :data:`WORLD_SEED_POOL` tissues (a tissue texture takes seconds to draw; the per-process
  texture cache keeps four);
- patient motion: sinusoid, 0-150 um at 0.1-0.5 Hz, or none (a quarter of the trials);
- tremor 20-150 um RMS, start clearance 550-900 um, triangle side 0.4-1.0 mm;
- one or two faults of the kinds that apply to the framework's input streams, in
  [1, duration - 1.5] s; patient-jump magnitudes 100-400 um.

A trial counts a contact when the true clearance reached zero (``TaskMetrics.contacts``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pcle_cli.errors import ConfigError
from pcle_cli.profile.faults import FAULT_KINDS, Fault

#: Frameworks stressed by default: the ones that command the robot.
DEFAULT_FRAMEWORKS: tuple[str, ...] = ("cooperative", "hybrid-cooperative", "teleop", "hybrid-teleop")
#: Distinct world seeds (tissues) the trials draw from.
WORLD_SEED_POOL = 4
#: Duration ranges (s) of the faults drawn per kind.
_DURATIONS: dict[str, tuple[float, float]] = {
    "image-stall": (0.05, 0.8), "image-blank": (0.1, 0.6), "image-saturated": (0.1, 0.6),
    "force-nan": (0.01, 0.2), "force-stall": (0.05, 0.4), "mtm-stall": (0.05, 0.4), "mtm-jump": (0.05, 0.4),
    "qp-fail": (0.005, 0.05), "joint-block": (0.8, 1.5), "patient-jump": (0.3, 1.5),
}


@dataclass(frozen=True)
class TrialSpec:
    """Everything one stress trial needs (picklable)."""

    index: int
    framework: str
    seed: int
    world_seed: int
    overrides: dict[str, Any]
    faults: tuple[Fault, ...]
    duration_s: float
    start_clearance_um: float


def applicable_kinds(framework_lateral: str) -> list[str]:
    """Fault kinds that touch a stream the framework uses."""
    return [k for k, info in FAULT_KINDS.items() if framework_lateral in info.lateral]


def _lateral_of(framework: str) -> str:
    from pcle_cli.frameworks.registry import get_spec

    return get_spec(framework).make().lateral


def draw_trials(frameworks: tuple[str, ...], trials: int, seed: int, duration_s: float = 5.0) -> list[TrialSpec]:
    """The trial specs: ``trials`` per framework, drawn deterministically from ``seed``.

    A framework named twice is stressed once (its rows would otherwise merge in the summary).
    """
    frameworks = tuple(dict.fromkeys(frameworks))
    if trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {trials}")
    if duration_s < 3.0:
        raise ConfigError(f"stress trials need at least 3 s of simulated time, got {duration_s}")
    specs: list[TrialSpec] = []
    kinds_of = {fw: applicable_kinds(_lateral_of(fw)) for fw in frameworks}
    for i in range(trials):  # interleaved, so that partial progress covers every framework
        for fi, fw in enumerate(frameworks):
            kinds = kinds_of[fw]
            rng = np.random.default_rng([seed, fi, i])
            moving = rng.random() >= 0.25
            over: dict[str, Any] = {
                "patient.kind": "sinusoid" if moving else "none",
                "patient.amplitude_um": float(rng.uniform(0.0, 150.0)),
                "patient.frequency_hz": float(rng.uniform(0.1, 0.5)),
                "operator.tremor_um": float(rng.uniform(20.0, 150.0)),
                "task.side_mm": float(rng.uniform(0.4, 1.0)),
            }
            faults = []
            for _ in range(int(rng.integers(1, 3))):
                kind = str(rng.choice(kinds))
                lo, hi = _DURATIONS[kind]
                t0 = float(rng.uniform(1.0, duration_s - 1.5))
                dur = float(rng.uniform(lo, hi))
                mag = FAULT_KINDS[kind].default_magnitude
                if kind == "patient-jump":
                    mag = float(rng.uniform(100e-6, 400e-6))
                faults.append(Fault(kind, round(t0, 3), round(dur, 3), mag))
            specs.append(TrialSpec(len(specs), fw, int(rng.integers(0, 2**31 - 1)),
                                   int(rng.integers(0, WORLD_SEED_POOL)), over,
                                   tuple(sorted(faults, key=lambda f: f.t_s)), duration_s,
                                   float(rng.uniform(550.0, 900.0))))
    return specs


def run_trial(spec: TrialSpec) -> dict[str, Any]:
    """Run one stress trial; returns its contacts, worst clearance and fault reports."""
    from pcle_cli.trial.frame_pipeline import frame_worker_default
    from pcle_cli.trial.loop import Trial, TrialOptions
    from pcle_cli.profile import load_profile

    prof = load_profile("default", spec.overrides)
    trial = Trial(prof, TrialOptions(framework=spec.framework, seed=spec.seed, duration_s=spec.duration_s,
                                     start_clearance_um=spec.start_clearance_um, world_seed=spec.world_seed,
                                     faults=spec.faults, frame_worker=frame_worker_default(spec.duration_s)))
    try:
        result = trial.run()
        faults = trial.fault_tracker.report()
    finally:
        trial.close()
    m = result.metrics
    return {"index": spec.index, "framework": spec.framework, "contacts": int(m.contacts),
            "min_clearance_um": float(m.min_clearance_um), "faults": faults, "final_state": trial.monitor.state}


def summarise(results: list[dict[str, Any]], frameworks: tuple[str, ...], trials: int) -> dict[str, Any]:
    """The JSON summary: per framework contacts, worst clearance, faults injected and handled."""
    by: dict[str, Any] = {}
    for fw in frameworks:
        rs = [r for r in results if r["framework"] == fw]
        faults = [f for r in rs for f in r["faults"]]
        unhandled = [f["fault"] for f in faults if not f["handled"]]
        clear = [r["min_clearance_um"] for r in rs if math.isfinite(r["min_clearance_um"])]
        by[fw] = {
            "contacts": int(sum(r["contacts"] for r in rs)),
            "trials_with_contact": int(sum(1 for r in rs if r["contacts"] > 0)),
            "min_clearance_um": round(min(clear), 3) if clear else None,
            "faults_injected": len(faults),
            "faults_handled": len(faults) - len(unhandled),
            # handled vacuously: overridden the whole time by a stronger fault on the same stream
            "faults_masked": sum(1 for f in faults if f.get("masked_by")),
            # handled without detection: a jammed joint never commanded beyond the tracking-error limit
            "faults_undetectable": sum(1 for f in faults if f.get("response") == "undetectable"),
            "by_kind": {k: sum(1 for f in faults if f["kind"] == k) for k in FAULT_KINDS if any(f["kind"] == k for f in faults)},
            "unhandled": unhandled[:20],
        }
    return {"trials": trials, "by_framework": by}


def stress_tasks(specs: list[TrialSpec]) -> list[Any]:
    """One runner task per trial (name ``<framework> #<index>``, cost its simulated seconds)."""
    from pcle_cli.studies.runner import Task

    return [Task(f"{sp.framework} #{sp.index}", run_trial, sp, seed=sp.seed, cost=sp.duration_s) for sp in specs]


def run_stress(frameworks: tuple[str, ...], trials: int, seed: int, jobs: Any = 1, duration_s: float = 5.0,
               on_result: Callable[[dict[str, Any]], None] | None = None,
               on_status: Callable[[Any], None] | None = None) -> dict[str, Any]:
    """Run the stress trials on ``jobs`` (a process count, a RunnerSpec or an open Runner) and summarise them.

    A trial that fails for good is left out of the counts and listed under ``missing`` with its seed.
    """
    from pcle_cli.studies.runner import run_tasks

    if isinstance(jobs, int) and jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {jobs}")
    frameworks = tuple(dict.fromkeys(frameworks))
    specs = draw_trials(frameworks, trials, seed, duration_s)
    results: list[dict[str, Any]] = []

    def _collect(_task: Any, res: dict[str, Any]) -> None:
        results.append(res)
        if on_result is not None:
            on_result(res)

    report = run_tasks(stress_tasks(specs), jobs, on_result=_collect, on_status=on_status)
    results.sort(key=lambda r: r["index"])
    out = summarise(results, frameworks, trials)
    out["missing"] = [f.as_dict() for f in sorted(report.failures, key=lambda f: f.name)]
    out["timing"] = report.timing()
    return out
