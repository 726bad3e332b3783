"""Timing of pcle's hot stages for ``pcle bench``.

A module declares its stages in a module-level ``BENCH_STAGES`` mapping, ``name -> (setup,
description)``; :func:`discover` imports the modules of :data:`STAGE_MODULES` and collects them,
so that nothing below this module imports it (the layer rule of ``tests/test_layers.py``). The
setup callable builds whatever the stage needs (outside the timing) and returns the
zero-argument callable that is timed.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Frame budget of the 60 Hz pCLE stream (paper §IV).
FRAME_BUDGET_MS = 1000.0 / 60.0

#: Modules whose ``BENCH_STAGES`` :func:`discover` collects, after this module's own.
STAGE_MODULES: tuple[str, ...] = (
    "pcle_cli.control.qp",
    "pcle_cli.focus.prior_focus",
    "pcle_cli.sim.imaging",
    "pcle_cli.operator.model",
    "pcle_cli.trial.loop_bench",
)


@dataclass(frozen=True)
class StageSpec:
    """A timed stage: its name, one-line description and setup callable."""

    name: str
    description: str
    setup: Callable[[], Callable[[], object]]


_STAGES: dict[str, StageSpec] = {}


def register_stage(name: str, setup: Callable[[], Callable[[], object]], description: str = "") -> None:
    """Register (or replace) a stage under ``name``."""
    _STAGES[name] = StageSpec(name, description, setup)


def discover() -> dict[str, StageSpec]:
    """This module's stages, then those the stage modules declare, by name."""
    stages = dict(_STAGES)
    for mod in STAGE_MODULES:
        declared = getattr(importlib.import_module(mod), "BENCH_STAGES", {})
        for name, (setup, description) in declared.items():
            stages[name] = StageSpec(name, description, setup)
    return stages


@dataclass(frozen=True)
class StageTiming:
    """Median and 99th percentile wall time of one call, in milliseconds."""

    name: str
    calls: int
    median_ms: float
    p99_ms: float


def time_stage(fn: Callable[[], object], min_calls: int = 50, min_time_s: float = 0.5, warmup: int = 5) -> tuple[int, float, float]:
    """Time ``fn`` one call at a time; return (calls, median_ms, p99_ms).

    A timed callable may carry three attributes: ``between``, a zero-argument callable run after
    every call outside the timing (e.g. the physics ticks between two control ticks, so that
    each timed tick sees a new state, as in the loop); ``min_calls``, fewer calls for a slow
    stage (a whole process start); and ``close``, which ``pcle bench`` calls when the stage is
    timed (a trial's frame worker).
    """
    between = getattr(fn, "between", None)
    min_calls = int(getattr(fn, "min_calls", min_calls))
    warmup = min(warmup, min_calls)
    for _ in range(warmup):
        fn()
        if between is not None:
            between()
    samples: list[float] = []
    timed_s = 0.0
    while len(samples) < min_calls or timed_s < min_time_s:
        t0 = time.perf_counter_ns()
        fn()
        dt = (time.perf_counter_ns() - t0) / 1e6
        samples.append(dt)
        timed_s += dt / 1e3
        if between is not None:
            between()
        if len(samples) >= 100_000:
            break
    arr = np.asarray(samples)
    return len(samples), float(np.median(arr)), float(np.percentile(arr, 99))


def machine_info() -> dict[str, object]:
    """CPU, core count and library versions, for the ``machine`` block of ``pcle bench --json``.

    The first keys are the bench's own (threads, the frame worker); the rest is
    :func:`pcle_cli.environment.environment`, what a run directory's ``environment.json`` holds.
    """
    import os

    import cv2

    from pcle_cli.environment import environment
    from pcle_cli.trial.frame_pipeline import frame_worker_default

    env = environment()
    return {
        "cpu": env.pop("cpu"),
        "cores_n": env.pop("cores_n"),
        "opencv_threads_n": cv2.getNumThreads(),
        "blas_threads_env": os.environ.get("OPENBLAS_NUM_THREADS"),
        # trial_second makes its frames in a worker process when this is true (trial/frame_pipeline.py)
        "frame_worker": frame_worker_default(),
        "python": env.pop("python"),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "platform": env.pop("platform"),
        **env,
    }


def bench_frame(seed: int = 0, size_px: int = 512) -> np.ndarray:
    """A seeded 512x512 uint8 test frame with tissue-like texture (fibres of varying width)."""
    import cv2

    rng = np.random.default_rng([seed, 2])
    img = np.zeros((size_px, size_px), np.float32)
    for _ in range(60):
        p0 = rng.uniform(-size_px * 0.2, size_px * 1.2, 2).astype(int)
        p1 = rng.uniform(-size_px * 0.2, size_px * 1.2, 2).astype(int)
        cv2.line(img, tuple(int(v) for v in p0), tuple(int(v) for v in p1), float(rng.uniform(0.3, 1.0)),
                 int(rng.integers(2, 12)))
    img = cv2.GaussianBlur(img, (0, 0), 1.5) + rng.normal(0.0, 0.02, img.shape).astype(np.float32)
    return np.clip(img * 200.0 + 30.0, 0, 255).astype(np.uint8)


def _metric_setup(name: str) -> Callable[[], Callable[[], object]]:
    def setup() -> Callable[[], object]:
        from pcle_cli.focus.metrics import METRICS

        frame = bench_frame()
        fn = METRICS[name]
        return lambda: fn(frame)

    return setup


def _core_removal_setup() -> Callable[[], object]:
    from pcle_cli.focus.bundle import disc_mask, Disc, remove_cores

    frame = bench_frame().astype(np.float32) / 255.0
    mask = disc_mask(frame.shape, Disc(255.5, 255.5, 250.0))
    return lambda: remove_cores(frame, 5.0, mask)


for _name, _desc in (("cr", "CR (Crete-Roffet), 512x512 uint8"), ("mbm", "MBM (Marziliano), 512x512"),
                     ("cpbd", "CPBD (Narvekar-Karam), 512x512"), ("piqe", "PIQE, 512x512"),
                     ("brisque", "BRISQUE (optional extra), 512x512"), ("intensity", "mean intensity, 512x512")):
    register_stage(_name, _metric_setup(_name), _desc)
register_stage("core_removal", _core_removal_setup, "Gaussian core removal in a disc mask, 512x512 float32, spacing 5 px")
