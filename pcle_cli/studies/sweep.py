"""The calibration sweep of paper §II: probe from far to touching, six metrics per distance.

:func:`run_sweep` drives a *probe positioner* (a callable that puts the probe at a
commanded clearance and returns the frame seen there together with the clearance it
actually reached) through a list of distances, scores every frame with the six metrics
of :data:`pcle_cli.focus.metrics.METRICS` (plus CR from :mod:`pcle_cli.focus.cr`) and
summarises the CR curve against the paper's thresholds. :func:`imager_positioner`
places the probe directly over the tissue (exact clearance); a positioner that moves the
simulated SHER in the World has the same signature.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pcle_cli.errors import ConfigError, ImageError
from pcle_cli.focus.cr import cr
from pcle_cli.plots import pyplot, save_figure
from pcle_cli.profile import Profile
from pcle_cli.sim.imaging import PcleImager

#: A probe positioner: commanded clearance (m) -> (frame, reached clearance (m)).
Positioner = Callable[[float], tuple[np.ndarray, float]]

#: Distances (mm) reported in the JSON summary (paper §II figures).
REPORT_MM: tuple[str, ...] = ("0.51", "0.62", "0.69", "1.16", "2.34")
METRIC_NAMES: tuple[str, ...] = ("cr", "mbm", "cpbd", "piqe", "brisque", "intensity")
#: Extra z travel commanded at a commanded clearance of 0, so the lens really touches.
CONTACT_OVERTRAVEL_M = 5e-6
POSITIONERS: tuple[str, ...] = ("world", "direct")


def parse_metrics(spec: str) -> tuple[str, ...]:
    """``"all"`` or a comma-separated subset of :data:`METRIC_NAMES` (CR is always included)."""
    if spec.strip().lower() == "all":
        return METRIC_NAMES
    names = [n.strip().lower() for n in spec.split(",") if n.strip()]
    bad = [n for n in names if n not in METRIC_NAMES]
    if bad or not names:
        raise ConfigError(f"--metrics: unknown metric(s) {', '.join(bad) or '(none)'}; choose from all, "
                          + ", ".join(METRIC_NAMES))
    return tuple(n for n in METRIC_NAMES if n in names or n == "cr")


@dataclass
class SweepResult:
    """Per-distance metric values and the CR curve summary."""

    distance_mm: np.ndarray
    metrics: dict[str, np.ndarray]
    t1: float
    t2: float
    focus_mm: float
    unavailable: dict[str, str] = field(default_factory=dict)

    @property
    def cr(self) -> np.ndarray:
        return self.metrics["cr"]

    def peak(self) -> tuple[float, float]:
        """(distance_mm, CR) of the highest CR."""
        i = int(np.nanargmax(self.cr))
        return float(self.distance_mm[i]), float(self.cr[i])

    def in_focus_band_um(self) -> float:
        """Width of the contiguous run of CR >= T2 around the peak (sampled, um)."""
        i = int(np.nanargmax(self.cr))
        if self.cr[i] < self.t2:
            return 0.0
        order = np.argsort(self.distance_mm)
        d, c = self.distance_mm[order], self.cr[order]
        j = int(np.nonzero(order == i)[0][0])
        lo = hi = j
        while lo > 0 and c[lo - 1] >= self.t2:
            lo -= 1
        while hi < d.size - 1 and c[hi + 1] >= self.t2:
            hi += 1
        # Half a step beyond each end (the crossing lies between samples).
        left = d[lo] - (0.5 * (d[lo] - d[lo - 1]) if lo > 0 else 0.0)
        right = d[hi] + (0.5 * (d[hi + 1] - d[hi]) if hi < d.size - 1 else 0.0)
        return float((right - left) * 1e3)

    def cr_at_mm(self, mm: float) -> float | None:
        """CR at the sampled distance nearest ``mm`` (None when nothing within 30 um)."""
        k = int(np.argmin(np.abs(self.distance_mm - mm)))
        if abs(self.distance_mm[k] - mm) > 0.03:
            return None
        return float(self.cr[k])

    def summary(self) -> dict[str, object]:
        d, c = self.peak()
        return {
            "peak_distance_mm": round(d, 4),
            "peak_cr": round(c, 4),
            "in_focus_band_um": round(self.in_focus_band_um(), 1),
            "cr_at_mm": {k: (None if (v := self.cr_at_mm(float(k))) is None else round(v, 4)) for k in REPORT_MM},
        }


def distances_mm(from_mm: float, to_mm: float, step_um: float) -> np.ndarray:
    """Sweep distances from ``from_mm`` down (or up) to ``to_mm`` in steps of ``step_um``."""
    for name, v in (("--from-mm", from_mm), ("--to-mm", to_mm), ("--step-um", step_um)):
        if not math.isfinite(v):
            raise ConfigError(f"{name} must be a finite number, got {v}")
    if step_um <= 0:
        raise ConfigError(f"--step-um must be > 0, got {step_um}")
    if from_mm < 0 or to_mm < 0 or from_mm > 10 or to_mm > 10:
        raise ConfigError("--from-mm and --to-mm must be within [0, 10] mm")
    span_um = abs(from_mm - to_mm) * 1e3
    n = int(math.floor(span_um / step_um + 1e-9)) + 1
    if n > 20001:
        raise ConfigError(f"{n} steps is too many; use a larger --step-um")
    sign = -1.0 if to_mm < from_mm else 1.0
    return np.round(from_mm + sign * np.arange(n) * step_um * 1e-3, 6)


def imager_positioner(imager: PcleImager, tissue_xy_m: tuple[float, float] = (0.0, 0.0),
                      frame_hz: float = 60.0) -> Positioner:
    """A positioner that puts the probe exactly at the commanded clearance over one point."""
    state = {"k": 0}

    def place(clearance_m: float) -> tuple[np.ndarray, float]:
        frame = imager.render(clearance_m, tissue_xy_m, 0.0, (0.0, 0.0), state["k"] / frame_hz)
        state["k"] += 1
        return frame, clearance_m

    return place


def world_positioner(profile: Profile, seed: int | None = None, settle_ticks_n: int | None = None) -> Positioner:
    """A positioner that moves the simulated SHER in a :class:`~pcle_cli.sim.world.World`.

    The first call resets the robot to a vertical probe over the posterior pole at the
    commanded clearance (``World.place_probe``); every later call commands the z joint by the
    change in clearance (``robot.set_joint_targets``), runs the physics until the joint has
    settled (at most ``settle_ticks_n``, default one tenth of a second) and renders the frame
    there (``World.render_frame``). The clearance returned is the true one
    (``World.clearance_m``), so quantisation, backlash and tracking error show up in the sweep.
    """
    from pcle_cli.sim.world import World  # PyBullet only when the world is used

    world = World(profile, seed)
    max_ticks = int(settle_ticks_n if settle_ticks_n is not None else max(1, profile.loop.physics_hz // 10))
    state: dict[str, object] = {"q": None, "last_m": 0.0}

    def place(clearance_m: float) -> tuple[np.ndarray, float]:
        q = state["q"]
        if q is None:
            q = world.place_probe(world.pole_xy_m(), clearance_m)
            world.step(1)
        else:
            q = np.asarray(q, dtype=float).copy()
            q[2] += clearance_m - float(state["last_m"])  # the z joint raises the probe along -axis
            if clearance_m <= 0.0:  # "touching": overtravel by the repeatability so contact is reached
                q[2] -= CONTACT_OVERTRAVEL_M
            world.robot.set_joint_targets(q)
            prev = world.robot.q()[2]
            for _ in range(max_ticks):
                world.step(1)
                now = world.robot.q()[2]
                if abs(now - prev) < 1e-8 and abs(now - q[2]) < 2e-6:
                    break
                prev = now
        if clearance_m <= 0.0:
            q[2] += CONTACT_OVERTRAVEL_M
        state["q"], state["last_m"] = q, clearance_m
        frame = world.render_frame(np.zeros(2))
        return frame, float(world.clearance_m())

    place.world = world  # type: ignore[attr-defined]
    return place


def _metric_fns() -> tuple[dict[str, Callable[[np.ndarray], float]], dict[str, str]]:
    fns: dict[str, Callable[[np.ndarray], float]] = {"cr": cr}
    missing: dict[str, str] = {}
    try:
        from pcle_cli.focus.metrics import METRICS
    except ImportError:
        METRICS = {}
    for name in METRIC_NAMES[1:]:
        if name in METRICS:
            fns[name] = METRICS[name]
        elif name == "intensity":
            fns[name] = lambda img: float(np.mean(img))
        else:
            missing[name] = "metric not available in this install"
    return fns, missing


def run_sweep(positioner: Positioner, dist_mm: np.ndarray, profile: Profile,
              metrics: tuple[str, ...] = METRIC_NAMES) -> SweepResult:
    """Move through ``dist_mm`` with ``positioner`` and score each frame."""
    fns, missing = _metric_fns()
    fns = {k: v for k, v in fns.items() if k in metrics}
    values: dict[str, list[float]] = {k: [] for k in metrics}
    reached: list[float] = []
    for dmm in dist_mm:
        frame, clearance_m = positioner(float(dmm) * 1e-3)
        reached.append(clearance_m * 1e3)
        for name in metrics:
            fn = fns.get(name)
            if fn is None:
                values[name].append(math.nan)
                continue
            try:
                values[name].append(float(fn(frame)))
            except ImageError as exc:
                missing.setdefault(name, str(exc))
                values[name].append(math.nan)
    th = profile.focus.thresholds
    return SweepResult(np.asarray(reached), {k: np.asarray(v) for k, v in values.items()},
                       th.t1, th.t2, profile.imaging.focus_distance_um * 1e-3,
                       {k: v for k, v in missing.items() if k in metrics})


def write_csv(result: SweepResult, path: Path) -> None:
    """One row per distance: distance_mm and every metric (empty when n/a)."""
    names = list(result.metrics)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["distance_mm", *names])
        for i, d in enumerate(result.distance_mm):
            row = [f"{d:.4f}"]
            for n in names:
                v = result.metrics[n][i]
                row.append("" if not math.isfinite(v) else f"{v:.6g}")
            w.writerow(row)


def write_plots(result: SweepResult, folder: Path) -> list[Path]:
    """The six metrics against distance, and CR with T1/T2, the optimum and the regions."""
    plt = pyplot()
    d = result.distance_mm
    names = list(result.metrics)
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharex=True)
    for ax, name in zip(axes.ravel(), names):
        v = result.metrics[name]
        if np.all(~np.isfinite(v)):
            ax.text(0.5, 0.5, f"{name}: n/a", ha="center", va="center", transform=ax.transAxes)
        else:
            ax.plot(d, v, lw=1.2)
        ax.axvline(result.focus_mm, ls="--", color="k", lw=0.8)
        ax.set_title(name)
        ax.set_xlabel("probe-to-tissue distance (mm)")
    p1 = save_figure(fig, folder / "metrics_vs_distance.png")

    fig, ax = plt.subplots(figsize=(8, 4.5))
    c = result.cr
    ax.plot(d, c, color="C0", lw=1.5, label="CR")
    ax.axhline(result.t1, color="C3", ls=":", label=f"T1 = {result.t1:.2f}")
    ax.axhline(result.t2, color="C2", ls=":", label=f"T2 = {result.t2:.2f}")
    ax.axvline(result.focus_mm, color="k", ls="--", lw=0.8, label=f"optimum {result.focus_mm * 1e3:.0f} um")
    for (lo, hi), name, col in zip(_regions(result), ("front-focus", "in-focus", "back-focus", "out-of-range"),
                                   ("#f4cccc", "#d9ead3", "#fff2cc", "#e0e0e0")):
        if hi > lo:
            ax.axvspan(lo, hi, color=col, alpha=0.6, lw=0)
            ax.text(0.5 * (lo + hi), 0.97, name, ha="center", va="top", fontsize=8,
                    transform=ax.get_xaxis_transform())
    ax.set_xlabel("probe-to-tissue distance (mm)")
    ax.set_ylabel("CR")
    ax.set_ylim(0, 1)
    ax.legend(loc="center right", fontsize=8)
    p2 = save_figure(fig, folder / "cr_vs_distance.png")
    return [p1, p2]


def _regions(result: SweepResult) -> list[tuple[float, float]]:
    """Distance ranges of front-focus, in-focus, back-focus and out-of-range (by CR)."""
    order = np.argsort(result.distance_mm)
    d, c = result.distance_mm[order], result.cr[order]
    i = int(np.nanargmax(c))
    lo = hi = i
    while lo > 0 and c[lo - 1] >= result.t2:
        lo -= 1
    while hi < d.size - 1 and c[hi + 1] >= result.t2:
        hi += 1
    far = hi
    while far < d.size - 1 and c[far + 1] >= result.t1:
        far += 1
    dmin, dmax = float(d[0]), float(d[-1])
    return [(dmin, float(d[lo])), (float(d[lo]), float(d[hi])), (float(d[hi]), float(d[far])), (float(d[far]), dmax)]


def write_outputs(result: SweepResult, out_dir: Path | None, seed: int) -> tuple[Path, list[Path]]:
    """Write the CSV and plots atomically into ``out_dir`` (default ``runs/sweep-<seed>``)."""
    target = Path(out_dir) if out_dir is not None else Path("runs") / f"sweep-{seed}"
    if target.exists() and not target.is_dir():
        raise ConfigError(f"--out {target} exists and is not a folder")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        write_csv(result, tmp / "sweep.csv")
        write_plots(result, tmp)
        if target.exists():
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            target.rename(old)
            tmp.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target / "sweep.csv", [target / "metrics_vs_distance.png", target / "cr_vs_distance.png"]


# --------------------------------------------------------------------------- a sweep over seeds


@dataclass(frozen=True)
class SweepJob:
    """One seed's calibration sweep (picklable: the profile as a plain mapping)."""

    profile: dict[str, object]
    seed: int
    distances_mm: tuple[float, ...]
    metrics: tuple[str, ...]
    positioner: str = "world"


def parse_seeds(spec: str) -> tuple[int, ...]:
    """``"0-9"`` (inclusive), ``"0,3,7"`` or a mix (``"0-3,8"``): distinct seeds in the order given."""
    seeds: list[int] = []
    for part in (p.strip() for p in spec.split(",")):
        lo, sep, hi = part.partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise ConfigError(f"--seeds {spec!r}: give seeds as 0-9, 0,3,7 or 0-3,8 (non-negative integers)")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a or b - a > 10_000:
            raise ConfigError(f"--seeds {spec!r}: the range {part} is empty or too long")
        seeds.extend(range(a, b + 1))
    return tuple(dict.fromkeys(seeds))


def make_positioner(profile: Profile, kind: str) -> Positioner:
    """The positioner named ``kind`` (one of :data:`POSITIONERS`) for ``profile``'s seed."""
    if kind == "world":
        return world_positioner(profile, profile.seed)
    if kind == "direct":
        return imager_positioner(PcleImager(profile.imaging, profile.seed), frame_hz=float(profile.loop.imaging_hz))
    raise ConfigError(f"--positioner must be one of {', '.join(POSITIONERS)}, got {kind!r}")


def sweep_task(job: SweepJob) -> SweepResult:
    """Worker side: one seed's sweep (the world closed afterwards)."""
    from pcle_cli.profile import build_profile

    prof = build_profile({**job.profile, "seed": job.seed})
    place = make_positioner(prof, job.positioner)
    try:
        return run_sweep(place, np.asarray(job.distances_mm, dtype=float), prof, metrics=job.metrics)
    finally:
        world = getattr(place, "world", None)
        if world is not None:
            world.close()


def _spread(values: list[float]) -> dict[str, float | None]:
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {"mean": None, "sd": None, "min": None, "max": None}
    return {"mean": round(float(arr.mean()), 4), "sd": round(float(arr.std(ddof=1)), 4) if arr.size > 1 else None,
            "min": round(float(arr.min()), 4), "max": round(float(arr.max()), 4)}


def run_seed_sweeps(profile: Profile, seeds: tuple[int, ...], dist_mm: np.ndarray, metrics: tuple[str, ...],
                    positioner: str, out_dir: Path, runner: object = 1,
                    on_status: Callable[[object], None] | None = None) -> dict[str, object]:
    """The sweep of every seed in ``seeds`` as one job each; per-seed outputs under ``out_dir/seed-<s>``.

    Returns the JSON object: each seed's summary (as ``pcle sweep`` gives it) and the spread of
    the peak, its CR and the in-focus band over the seeds; missing seeds are listed with the error.
    """
    from pcle_cli.profile import profile_to_dict
    from pcle_cli.studies.runner import Task, run_tasks

    if not seeds:
        raise ConfigError("--seeds: give at least one seed")
    if positioner not in POSITIONERS:
        raise ConfigError(f"--positioner must be one of {', '.join(POSITIONERS)}, got {positioner!r}")
    base = profile_to_dict(profile)
    dist = tuple(float(d) for d in dist_mm)
    tasks = [Task(f"seed {s}", sweep_task, SweepJob(base, s, dist, metrics, positioner), seed=s, cost=float(len(dist)))
             for s in seeds]
    per_seed: dict[int, dict[str, object]] = {}

    def _write(task: Task, result: SweepResult) -> None:
        s = int(task.seed)  # type: ignore[arg-type]
        csv_path, plots = write_outputs(result, Path(out_dir) / f"seed-{s}", s)
        entry: dict[str, object] = {**result.summary(), "csv": str(csv_path), "plots": [str(p) for p in plots]}
        if result.unavailable:
            entry["unavailable"] = result.unavailable
        per_seed[s] = entry

    report = run_tasks(tasks, runner, on_result=_write, on_status=on_status)
    done = [s for s in seeds if s in per_seed]
    return {
        "seeds": list(seeds),
        "per_seed": {str(s): per_seed[s] for s in done},
        "spread": {k: _spread([per_seed[s][k] for s in done])  # type: ignore[misc]
                   for k in ("peak_distance_mm", "peak_cr", "in_focus_band_um")},
        "missing": [f.as_dict() for f in sorted(report.failures, key=lambda f: f.name)],
        "out": str(out_dir),
        "timing": report.timing(),
    }
