"""The registration scan (paper §II, "Prior Model"): scan the region's perimeter once, fit M.

The perimeter of the area of interest is scanned once in a hybrid framework with the
image optimizer (Algorithm 1) keeping the focus, while the CR score and the probe
position of every frame are recorded. The in-focus positions (CR >= T2) are sampled
(20 of them, spread over the perimeter) and the quadric prior model is fitted.
pcle's default region is the task's triangle, so the scan is one lap of the task path
by the same simulated operator; its duration is the registration time, which the
paper counts in the hybrid frameworks' task time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pcle_cli.errors import PcleInputError, RegistrationIncomplete
from pcle_cli.focus.prior_model import QuadricModel
from pcle_cli.focus.region import Region
from pcle_cli.focus.registration import RegistrationResult, fit_registration
from pcle_cli.trial.loop import Trial, TrialOptions
from pcle_cli.profile import Profile


@dataclass(frozen=True)
class TruthComparison:
    """The prior model against the simulated retina over the region (sim only, never given to a controller).

    ``rms_error_um`` is the shape error: RMS of ``M(x, y) - (tissue(x, y) + standoff)`` with
    ``standoff`` the model's own mean height above the tissue, i.e. how well the model follows
    the retina's curvature (what a curvature prior is for). ``standoff_um`` is that mean height;
    ``rms_error_vs_focus_um`` compares with ``tissue + focus distance`` instead, so it adds the
    registration's focus bias (Algorithm 1 holds as soon as CR >= T2, at the far edge of the
    in-focus band, so the in-focus positions sit above the optimum).
    """

    rms_error_um: float
    standoff_um: float
    rms_error_vs_focus_um: float


@dataclass(frozen=True)
class RegistrationOutcome:
    """A fitted, saved prior model and the figures that describe it."""

    model: QuadricModel
    result: RegistrationResult
    model_path: Path
    registration_time_s: float
    truth: TruthComparison
    scan_xyz_m: np.ndarray
    scan_cr: np.ndarray

    @property
    def truth_rms_error_um(self) -> float:
        """The shape error of the model against the simulated retina (see :class:`TruthComparison`)."""
        return self.truth.rms_error_um


def compare_with_truth(model: QuadricModel, trial: Trial, n_grid: int = 41) -> TruthComparison:
    """Compare the model with the true retina under the region on an ``n_grid`` x ``n_grid`` grid."""
    region = model.region
    assert region is not None
    v = np.asarray(region.vertices_m)
    xs = np.linspace(v[:, 0].min(), v[:, 0].max(), n_grid)
    ys = np.linspace(v[:, 1].min(), v[:, 1].max(), n_grid)
    gx, gy = np.meshgrid(xs, ys)
    inside = np.asarray(region.contains(gx, gy))
    gx, gy = gx[inside], gy[inside]
    height = np.asarray(model(gx, gy)) - np.asarray(trial.world.tissue_height_base_m(gx, gy))
    focus_m = trial.profile.imaging.focus_distance_um * 1e-6
    standoff = float(np.mean(height))
    return TruthComparison(
        rms_error_um=float(np.sqrt(np.mean((height - standoff) ** 2)) * 1e6),
        standoff_um=standoff * 1e6,
        rms_error_vs_focus_um=float(np.sqrt(np.mean((height - focus_m) ** 2)) * 1e6),
    )


#: Margin on the estimated scan time in the advice of an unfinished scan (assumption: the scan
#: slows down where the image looks less than sharp to the operator. With the normalised-blur
#: percept, the 0.5 mm registration of tests/test_register_cli.py took 16.7 s, and 22.8 s after the
#: MTM's hand force became joint torques (issue 15, fourth round: the same physics to 1.5 um, the
#: operator's searches then differ), where the time spent plus the rest of the lap at the nominal
#: speed gives 12.0 s: 1.4 and 1.9 times; 2.0 covers both).
LAP_ADVICE_MARGIN = 2.0


def lap_time_advice_s(elapsed_s: float, covered: float, length_m: float, speed_m_s: float) -> float:
    """Scan duration to advise after a lap that covered the fraction ``covered`` of the path in ``elapsed_s``.

    The time spent (the approach included) plus the uncovered ``(1 - covered) * length_m`` at the
    operator's scanning speed ``speed_m_s`` (the profile's ``operator.speed_mm_s``), times
    :data:`LAP_ADVICE_MARGIN`, rounded up to two significant digits. The rate seen so far is not
    extrapolated: it is dominated by the approach before the lap starts, which does not scale.
    """
    need_s = LAP_ADVICE_MARGIN * (elapsed_s + max(0.0, 1.0 - covered) * length_m / speed_m_s)
    digits = 10.0 ** (np.floor(np.log10(need_s)) - 1)
    return float(np.ceil(need_s / digits - 1e-9) * digits)


def run_registration(profile: Profile, seed: int, out: Path, *, framework: str = "hybrid-teleop",
                     region_file: str | None = None, n_samples: int | None = None,
                     on_progress: Callable[[float, float], None] | None = None) -> RegistrationOutcome:
    """Scan the region's perimeter once with Algorithm 1 and fit, save and return the prior."""
    from pcle_cli.trial.frame_pipeline import frame_worker_default

    opts = TrialOptions(framework=framework, seed=seed, prior=None, axial_variant="optimizer", path_file=region_file,
                        frame_worker=frame_worker_default(profile.task.duration_s), scan_only=True)
    trial = Trial(profile, opts)
    if trial.framework.axial != "autofocus":
        trial.close()
        raise PcleInputError(f"--framework {framework!r}: registration needs a hybrid framework (hybrid-teleop or hybrid-cooperative)")
    try:
        region = Region(trial.path.vertices)  # refuse a degenerate region before scanning it
    except BaseException:
        trial.close()
        raise
    try:
        result_run = trial.run(on_progress=on_progress)
        if not result_run.done:
            covered = trial.progress_fraction()
            advice_s = lap_time_advice_s(result_run.sim_time_s, covered, trial.path.length_m,
                                         profile.operator.speed_mm_s * 1e-3)
            raise RegistrationIncomplete(
                f"registration: the scan covered {100.0 * covered:.0f} % of the region's perimeter in "
                f"{result_run.sim_time_s:.3g} s and did not finish its lap; a prior fitted to part of the region "
                "would extrapolate over the rest, so none is saved. Run it again with more time "
                f"(--set task.duration_s={advice_s:g}) or a smaller --region", result_run.sim_time_s)
        _, frames = trial.recorder.columns()
        t, cr = frames["t_s"], frames["cr"]
        xyz = np.stack([frames["tip_x_m"], frames["tip_y_m"], frames["tip_z_m"]], axis=1)
        n = n_samples or profile.focus.registration_samples_n
        reg = fit_registration(t, xyz, cr, profile.focus.thresholds.t2, n_samples=n, region=region,
                               sampling=profile.focus.registration_sampling)
        model = reg.model
        truth = compare_with_truth(model, trial)
    finally:
        trial.close()
    path = model.save(out, extra={"registration_time_s": round(result_run.sim_time_s, 4), "seed": seed,
                                  "framework": framework})
    return RegistrationOutcome(model, reg, Path(path), float(result_run.sim_time_s), truth, xyz, cr)


def plot_registration(outcome: RegistrationOutcome, path: Path) -> Path:
    """The paper's model figure: fitted surface, scan path (red), in-focus samples (blue)."""
    from pcle_cli.plots import label_3d_axes, pyplot, save_figure

    plt = pyplot()
    model = outcome.model
    v = np.asarray(model.region.vertices_m)
    xs = np.linspace(v[:, 0].min(), v[:, 0].max(), 30)
    ys = np.linspace(v[:, 1].min(), v[:, 1].max(), 30)
    gx, gy = np.meshgrid(xs, ys)
    gz = np.asarray(model(gx, gy))
    scan = outcome.scan_xyz_m
    smp = outcome.result.samples_m
    fig = plt.figure(figsize=(13, 4.4))
    grid = fig.add_gridspec(1, 3, width_ratios=(1.25, 1.0, 1.0), wspace=0.45)
    ax = fig.add_subplot(grid[0, 0], projection="3d")
    ax.plot_surface(gx * 1e3, gy * 1e3, gz * 1e3, color="tab:green", alpha=0.4, linewidth=0)
    ax.plot(scan[:, 0] * 1e3, scan[:, 1] * 1e3, scan[:, 2] * 1e3, ".", color="tab:red", ms=1.0, label="scan path")
    ax.plot(smp[:, 0] * 1e3, smp[:, 1] * 1e3, smp[:, 2] * 1e3, "o", color="tab:blue", ms=4, label="in-focus samples")
    label_3d_axes(ax)
    ax.legend(fontsize=7)
    for k, (axis, name) in enumerate(((0, "x"), (1, "y"))):
        a = fig.add_subplot(grid[0, 1 + k])
        order = np.argsort(gx[0] if axis == 0 else gy[:, 0])
        mid = gz[gz.shape[0] // 2, :] if axis == 0 else gz[:, gz.shape[1] // 2]
        a.plot((xs if axis == 0 else ys)[order] * 1e3, mid[order] * 1e3, color="tab:green", label="model (mid-section)")
        a.plot(scan[:, axis] * 1e3, scan[:, 2] * 1e3, ".", color="tab:red", ms=1.0, label="scan path")
        a.plot(smp[:, axis] * 1e3, smp[:, 2] * 1e3, "o", color="tab:blue", ms=4, label="samples")
        a.set_xlabel(f"{name} [mm]")
        a.set_ylabel("z [mm]")
        a.set_title(f"projection on the {name.upper()}Z plane")
        a.legend(fontsize=7)
    fig.suptitle(f"prior model: rms residual {model.rms_residual_m * 1e6:.1f} um, "
                 f"shape error vs truth {outcome.truth.rms_error_um:.1f} um, stand-off {outcome.truth.standoff_um:.0f} um (sim only)")
    fig.subplots_adjust(left=0.01, right=0.98, bottom=0.13, top=0.85)  # tight_layout ignores 3-D labels
    return save_figure(fig, path, tight=False)


def registration_summary(outcome: RegistrationOutcome, plot: Path | None) -> dict[str, Any]:
    """The JSON object of ``pcle register``."""
    return {
        "model_path": str(outcome.model_path),
        "samples": int(len(outcome.result.samples_m)),
        "rms_residual_um": round(outcome.model.rms_residual_m * 1e6, 3),
        "truth_rms_error_um": round(outcome.truth.rms_error_um, 3),
        "truth_standoff_um": round(outcome.truth.standoff_um, 3),
        "truth_rms_error_vs_focus_um": round(outcome.truth.rms_error_vs_focus_um, 3),
        "registration_time_s": round(outcome.registration_time_s, 3),
        "in_focus_frames": int(outcome.result.n_in_focus),
        "scan_frames": int(outcome.result.n_scan),
        "condition_number": round(float(outcome.model.condition_number), 3),
        "plot": str(plot) if plot else None,
    }
