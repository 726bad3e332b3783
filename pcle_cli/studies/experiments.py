"""The paper's experiments 1-3 (§IV) on the simulation, with their figures and the paper's values.

- Experiment 1: manual scanning against hybrid teleoperation; the frames sub-sampled at
  1.5 Hz (the run directory's ``frames.npz``) as a two-row montage with CR under each frame.
- Experiment 2: hybrid teleoperation with the image optimizer only, the prior model only
  and both combined (``--axial``), the prior from one registration scan; mean CR and
  in-focus %, bar charts beside the paper's values.
- Experiment 3: cooperative against hybrid cooperative and teleop against hybrid teleop
  with the orientation locked (``control.lock_orientation``); 3-D paths (two panels), MS and
  durations beside the paper's values.
- Experiment ``latency`` (not in the paper): hybrid teleoperation and hybrid cooperation at
  0, 1, 2 and 4 frames of acquisition latency (``imaging.latency_s``), each with the
  latency-aware step judgement and with the printed one (``focus.step_judgement``); in-focus
  % and mean CR as a table and a figure. Each condition registers its own prior under its
  own latency and rule (``--axial optimizer`` skips the registrations).

The paper ran these with one expert user; here one simulated operator (the profile's
literature parameters, no population draw) and one seed serve every trial of an
experiment, so the trials share the phantom, patient motion and hand-noise streams and
differ only in the framework or axial variant. The hybrid trials use the combined axial
controller with a prior from a registration scan in that framework (experiment 2 varies
it). Every trial writes its run directory and record; :func:`reanalyse_experiment`
rebuilds the tables and figures from them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pcle_cli.atomic import write_text_atomic
from pcle_cli.errors import JobsFailed, PcleInputError
from pcle_cli.plots import pyplot, save_figure
from pcle_cli.profile import Profile, profile_to_dict
from pcle_cli.studies.study import SHORT, Job, dispatch, read_manifest

MANIFEST = "experiment.json"
#: The experiments ``pcle experiment`` runs.
EXPERIMENTS: tuple[str, ...] = ("1", "2", "3", "latency")
#: Latencies of experiment ``latency``, in frame periods.
LATENCY_FRAMES: tuple[int, ...] = (0, 1, 2, 4)
#: Its frameworks and step judgements (focus.step_judgement).
LATENCY_FRAMEWORKS: tuple[str, ...] = ("hybrid-teleop", "hybrid-cooperative")
LATENCY_RULES: tuple[str, ...] = ("after-step", "printed")
#: Frames per montage row (the paper's figure shows seven per row).
MONTAGE_FRAMES_N = 7
EXP_STREAM = 0x45585045  # "EXPE"


@dataclass(frozen=True)
class ExperimentOptions:
    """What an experiment needs besides the profile."""

    seed: int = 0
    out: Path = Path("runs/experiments")
    jobs: int = 1
    #: Experiment 1: start of the montage window [s]; default: when both runs have reached focus.
    window_start_s: float | None = None
    #: Experiment ``latency``: the axial controller (``combined`` registers a prior per condition).
    axial: str = "combined"
    #: Experiment ``latency``: the latencies, in frame periods.
    latency_frames: tuple[int, ...] = LATENCY_FRAMES
    #: Where the jobs run (a :class:`pcle_cli.studies.runner.Runner` or spec); None: ``jobs`` local processes.
    runner: Any = None


def experiment_key(number: int | str) -> str:
    """``number`` as one of :data:`EXPERIMENTS` (refused with one line otherwise)."""
    key = str(number).strip().lower()
    if key not in EXPERIMENTS:
        raise PcleInputError(f"experiment {number!r}: choose 1, 2, 3 or latency")
    return key


def _folder(number: int | str) -> str:
    key = experiment_key(number)
    return "latency" if key == "latency" else f"exp{key}"


def experiment_seed(seed: int, number: int | str) -> int:
    """Simulation seed of every trial of experiment ``number``."""
    key = experiment_key(number)
    tag = 4 if key == "latency" else int(key)
    return int(np.random.SeedSequence([int(seed), EXP_STREAM, tag]).generate_state(1)[0])


def plan_latency(profile: Profile, opts: ExperimentOptions) -> list[Job]:
    """Experiment ``latency``: one session per (framework, rule), the four latencies in order."""
    from pcle_cli.profile import deep_merge

    if opts.axial not in ("optimizer", "combined"):
        raise PcleInputError(f"--axial {opts.axial!r}: the latency experiment runs 'combined' (with a registration "
                             "per condition) or 'optimizer'")
    lat = tuple(opts.latency_frames)
    if not lat or any(int(k) != k or not 0 <= k <= 30 for k in lat) or len(set(lat)) != len(lat):
        raise PcleInputError(f"--latencies {','.join(map(str, lat))}: give distinct whole frame counts "
                             "between 0 and 30, e.g. 0,1,2,4")
    folder = Path(opts.out) / _folder("latency")
    base = profile_to_dict(profile)
    seed = experiment_seed(opts.seed, "latency")
    frame_dt_s = 1.0 / profile.loop.imaging_hz
    jobs = []
    for s_i, (framework, rule) in enumerate((f, r) for f in LATENCY_FRAMEWORKS for r in LATENCY_RULES):
        for k, frames in enumerate(lat):
            name = f"{framework}-{rule}-{frames}f"
            prof = deep_merge(base, {"imaging": {"latency_s": frames * frame_dt_s}, "focus": {"step_judgement": rule}})
            register = opts.axial == "combined"
            jobs.append(Job(key=(s_i, k), label=f"latency {name}", profile=prof, framework=framework, seed=seed,
                            run_dir=str(folder / name), record_path=str(folder / f"{name}.trial.json"),
                            register_to=str(folder / f"{name}-prior.yaml") if register else None,
                            axial_variant=opts.axial,
                            info={"name": name, "framework": framework, "rule": rule, "latency_frames": frames}))
    return jobs


def plan(number: int | str, profile: Profile, opts: ExperimentOptions) -> list[Job]:
    """The jobs of experiment ``number``; a hybrid trial's scan is a job of its own that feeds it."""
    key = experiment_key(number)
    if key == "latency":
        return plan_latency(profile, opts)
    number = int(key)
    folder = Path(opts.out) / f"exp{number}"
    prof = profile_to_dict(profile)
    seed = experiment_seed(opts.seed, number)

    def job(k: int, name: str, framework: str, *, register: bool = False, prior_from: str | None = None,
            axial: str = "combined") -> Job:
        return Job(key=(0, k), label=f"exp{number} {name}", profile=prof, framework=framework, seed=seed,
                   run_dir=str(folder / name), record_path=str(folder / f"{name}.trial.json"),
                   register_to=str(folder / f"{framework}-prior.yaml") if register else None,
                   prior_from=prior_from, axial_variant=axial, info={"name": name})

    if number == 1:
        return [job(0, "manual", "manual"), job(1, "hybrid-teleop", "hybrid-teleop", register=True)]
    if number == 2:
        prior = str(folder / "hybrid-teleop-prior.yaml")
        return [job(0, "combined", "hybrid-teleop", register=True, axial="combined"),
                job(1, "prior", "hybrid-teleop", prior_from=prior, axial="prior"),
                job(2, "optimizer", "hybrid-teleop", prior_from=prior, axial="optimizer")]
    if number == 3:
        return [job(0, "cooperative", "cooperative"), job(1, "hybrid-cooperative", "hybrid-cooperative", register=True),
                job(2, "teleop", "teleop"), job(3, "hybrid-teleop", "hybrid-teleop", register=True)]
    raise PcleInputError(f"experiment {number!r}: choose 1, 2 or 3")


def run_experiment(number: int | str, profile: Profile, opts: ExperimentOptions,
                   on_done: Callable[[dict[str, Any]], None] | None = None, *,
                   on_status: Callable[[Any], None] | None = None) -> dict[str, Any]:
    """Simulate experiment ``number``, write its folder, return its JSON object.

    Every trial is needed by the analysis: a job that fails for good stops the experiment
    with one line naming it (the finished trials stay in the folder).
    """
    key = experiment_key(number)
    jobs = plan(key, profile, opts)
    folder = Path(opts.out) / _folder(key)
    if (folder / MANIFEST).exists():
        raise PcleInputError(f"{folder} already holds experiment {key}; choose another --out or use --from {opts.out}")
    run = dispatch(jobs, opts.runner if opts.runner is not None else opts.jobs, on_done=on_done, on_status=on_status)
    if run.failures:
        m = run.missing()
        raise JobsFailed(f"experiment {key}: {len(m)} job(s) failed: "
                         + "; ".join(f"{f['name']} (seed {f['seed']}): {f['error']}" for f in m))
    records = run.records
    write_text_atomic(folder / MANIFEST, json.dumps({
        "kind": "pcle-experiment", "number": key if key == "latency" else int(key), "seed": opts.seed,
        "window_start_s": opts.window_start_s, "records": [Path(j.record_path).name for j in jobs]}, indent=2) + "\n")
    return _analyse(key, records, folder, opts.window_start_s)


def reanalyse_experiment(number: int | str, out: Path) -> dict[str, Any]:
    """Rebuild experiment ``number``'s tables and figures from its folder, without simulating."""
    key = experiment_key(number)
    folder = Path(out) / _folder(key)
    manifest, records = read_manifest(folder, MANIFEST, f"give the --out folder of 'pcle experiment {key}'",
                                      lambda rec: folder / rec["info"]["name"])
    return _analyse(key, records, folder, manifest.get("window_start_s"))


# --------------------------------------------------------------------------- analysis


def _r(v: Any, digits: int = 6) -> float | None:
    if v is None or not math.isfinite(float(v)):
        return None
    return float(f"{float(v):.{digits}g}")


def _trial_row(rec: dict[str, Any]) -> dict[str, Any]:
    m = rec["summary"]["metrics"]
    reg = rec.get("registration") or {}
    return {"framework": rec["framework"], "axial": rec.get("axial"), "done": rec["summary"]["done"],
            "mean_cr": _r(m["mean_cr"]), "in_focus_pct": _r(m["in_focus_pct"]),
            "motion_smoothness": _r(m["motion_smoothness"]), "task_time_s": _r(m["task_time_s"]),
            "registration_time_s": _r(reg.get("time_s")), "registration_ok": reg.get("ok"),
            "prior_used": rec.get("axial") in ("prior", "combined"), "run_dir": rec["run_dir"]}


def order_rows(ours: dict[str, dict[str, Any]], paper: dict[str, dict[str, float]],
               metrics: Sequence[str]) -> list[dict[str, Any]]:
    """For every metric and pair of conditions: is our order the paper's order?

    ``paper_rel_diff`` is the paper's relative difference, so near-ties (experiment 3's
    teleop MS, 4.201e-2 vs 4.202e-2) can be told from real differences.
    """
    names = [n for n in paper if n in ours]
    rows = []
    for m in metrics:
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                a, b = names[i], names[j]
                pa, pb = paper[a][m], paper[b][m]
                oa, ob = ours[a].get(m), ours[b].get(m)
                agrees = None if oa is None or ob is None else bool(np.sign(oa - ob) == np.sign(pa - pb))
                rows.append({"metric": m, "pair": f"{a} vs {b}", "ours": {a: oa, b: ob}, "paper": {a: pa, b: pb},
                             "agrees": agrees, "paper_rel_diff": _r(abs(pa - pb) / max(abs(pa), abs(pb)), 3)})
    return rows


def _analyse(key: str, records: list[dict[str, Any]], folder: Path, window_start_s: float | None) -> dict[str, Any]:
    from pcle_cli.studies import paper_values as pv

    if key == "latency":
        return _analyse_latency(records, folder)
    number = int(key)
    rows = {rec["info"]["name"]: _trial_row(rec) for rec in records}
    result: dict[str, Any] = {"experiment": number, "out": str(folder), "trials": rows}
    notes = [f"{n}: registration failed ({rec['registration']['error']}); ran on Algorithm 1 alone"
             for n, rec in ((r["info"]["name"], r) for r in records)
             if rec.get("registration") and not rec["registration"]["ok"]]
    notes += [f"{r['info']['name']}: no prior model (the registration failed); ran on Algorithm 1 alone"
              for r in records if r.get("prior_missing")]
    if number == 1:
        result["figures"] = {"montage": str(montage(records, folder / "exp1_montage.png", window_start_s))}
    elif number == 2:
        result["paper"] = pv.EXP2
        result["paper_source"] = pv.EXP2_SOURCE
        result["paper_order"] = order_rows(rows, pv.EXP2, ("mean_cr", "in_focus_pct"))
        result["figures"] = {"bars": str(exp2_bars(rows, folder / "exp2_bars.png"))}
    else:
        ours = {k: {"motion_smoothness": v["motion_smoothness"], "task_time_s": v["task_time_s"]} for k, v in rows.items()}
        result["paper"] = pv.EXP3
        result["paper_source"] = pv.EXP3_SOURCE
        result["paper_order"] = [r for r in order_rows(ours, pv.EXP3, ("motion_smoothness", "task_time_s"))
                                 if _same_lateral(r["pair"])]
        result["figures"] = {"paths": str(exp3_paths(records, folder / "exp3_paths.png"))}
        locked = {bool(r["summary"].get("orientation_locked", _locked(r["run_dir"]))) for r in records}
        result["orientation_locked"] = locked == {True}
    result["notes"] = notes
    return result


def _analyse_latency(records: list[dict[str, Any]], folder: Path) -> dict[str, Any]:
    rows = []
    for rec in records:
        row = _trial_row(rec)
        info = rec["info"]
        rows.append({"framework": info["framework"], "rule": info["rule"], "latency_frames": info["latency_frames"],
                     "in_focus_pct": row["in_focus_pct"], "mean_cr": row["mean_cr"], "task_time_s": row["task_time_s"],
                     "done": row["done"], "axial": row["axial"], "registration_ok": row["registration_ok"],
                     "prior_used": bool(rec.get("registration") and rec["registration"]["ok"]),
                     "run_dir": row["run_dir"]})
    notes = [f"{r['info']['name']}: registration failed ({r['registration']['error']}); ran on Algorithm 1 alone"
             for r in records if r.get("registration") and not r["registration"]["ok"]]
    return {"experiment": "latency", "out": str(folder), "rows": rows, "notes": notes,
            "figures": {"latency": str(latency_plot(rows, folder / "latency.png"))}}


def _locked(run_dir: str) -> bool:
    from pcle_cli.trial.recorder import read_run

    return bool(read_run(run_dir).profile.control.lock_orientation)


def _same_lateral(pair: str) -> bool:
    a, b = pair.split(" vs ")
    return a.removeprefix("hybrid-") == b.removeprefix("hybrid-")


# --------------------------------------------------------------------------- figures


def sampled_frames(run_dir: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 1.5 Hz frames of a run directory with their times and CR (from frames.csv)."""
    from pcle_cli.trial.recorder import read_run

    run = read_run(run_dir)
    with np.load(Path(run_dir) / "frames.npz") as z:
        frames, index, t_s = z["frames"], z["index"], z["t_s"]
    by_index = dict(zip(run.frames["frame_index"].astype(int).tolist(), run.frames["cr"].tolist(), strict=True))
    cr = np.asarray([by_index.get(int(i), math.nan) for i in index])
    return frames, t_s, cr


def montage_window(t_sets: Sequence[np.ndarray], start_s: float) -> list[np.ndarray]:
    """Indices of up to MONTAGE_FRAMES_N consecutive samples from ``start_s`` in each run."""
    out = []
    for t in t_sets:
        k0 = int(np.searchsorted(t, start_s - 1e-9))
        k0 = max(0, min(k0, len(t) - MONTAGE_FRAMES_N))
        out.append(np.arange(k0, min(len(t), k0 + MONTAGE_FRAMES_N)))
    return out


def montage(records: Sequence[dict[str, Any]], path: Path, window_start_s: float | None = None) -> Path:
    """Experiment 1's figure: two rows (manual, hybrid teleop) of 1.5 Hz frames, CR under each."""
    plt = pyplot()
    runs = [(rec["info"]["name"], rec, *sampled_frames(rec["run_dir"])) for rec in records]
    if window_start_s is None:  # when both runs have reached focus (or the later of those that did)
        ttf = [rec["summary"]["metrics"].get("time_to_focus_s") for rec in records]
        window_start_s = max([t for t in ttf if t is not None], default=0.0)
    sel = montage_window([r[3] for r in runs], window_start_s)
    # as many columns as the longest row has frames (a short run must not leave half the figure empty)
    cols_n = max([len(idx) for idx in sel] + [1])
    fig, axes = plt.subplots(len(runs), cols_n, figsize=(1.7 * cols_n + 0.6, 2.35 * len(runs) + 0.3), squeeze=False)
    for row, ((name, _rec, frames, t_s, cr), idx) in enumerate(zip(runs, sel, strict=True)):
        for col in range(cols_n):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            if col >= len(idx):
                ax.axis("off")
                continue
            k = idx[col]
            ax.imshow(frames[k], cmap="gray", vmin=0, vmax=255)
            ax.set_xlabel(f"CR {cr[k]:.2f}\nt {t_s[k]:.1f} s", fontsize=7)
        if len(idx):
            axes[row, 0].set_ylabel(f"({'ab'[row]}) {name}", fontsize=8)
        else:
            axes[row, 0].text(0.0, 0.5, f"({'ab'[row]}) {name}: no frames", fontsize=8, transform=axes[row, 0].transAxes)
    starts = [float(r[3][idx[0]]) for r, idx in zip(runs, sel, strict=True) if len(idx)]
    first = min(starts, default=window_start_s)
    moved = " (the runs end too soon for a later start)" if first < window_start_s - 1e-6 else ""
    fig.suptitle(f"frames sub-sampled at 1.5 Hz from t = {first:.1f} s{moved}", fontsize=9)
    return save_figure(fig, path)


def exp2_bars(rows: dict[str, dict[str, Any]], path: Path) -> Path:
    """Experiment 2's figure: mean CR and in-focus % per axial variant, ours beside the paper's."""
    from pcle_cli.studies.paper_values import EXP2

    plt = pyplot()
    names = ["optimizer", "prior", "combined"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    x = np.arange(len(names))
    for ax, (m, label) in zip(axes, (("mean_cr", "mean CR"), ("in_focus_pct", "in-focus [%]")), strict=True):
        ours = [rows[n][m] if rows.get(n) and rows[n][m] is not None else np.nan for n in names]
        ax.bar(x - 0.2, ours, 0.4, label="pcle (sim)", color="tab:blue")
        ax.bar(x + 0.2, [EXP2[n][m] for n in names], 0.4, label="paper", color="tab:gray")
        ax.set_xticks(x, ["optimizer only", "prior only", "combined"])
        ax.set_title(label)
        ax.legend(fontsize=8)
    fig.suptitle("experiment 2: axial controllers in hybrid teleoperation")
    return save_figure(fig, path)


def latency_plot(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Experiment ``latency``'s figure: in-focus % and mean CR against latency, per framework and rule."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.6))
    styles = {"after-step": "-", "printed": "--"}
    colors = {"hybrid-teleop": "tab:blue", "hybrid-cooperative": "tab:orange"}
    for ax, (m, label) in zip(axes, (("in_focus_pct", "in-focus [%]"), ("mean_cr", "mean CR")), strict=True):
        for fw in LATENCY_FRAMEWORKS:
            for rule in LATENCY_RULES:
                sel = sorted((r for r in rows if r["framework"] == fw and r["rule"] == rule),
                             key=lambda r: r["latency_frames"])
                if not sel:
                    continue
                ax.plot([r["latency_frames"] for r in sel],
                        [np.nan if r[m] is None else r[m] for r in sel], styles[rule], marker="o",
                        color=colors.get(fw), label=f"{SHORT.get(fw, fw)}, {rule}")
        ax.set_xlabel("acquisition latency [frames of 1/60 s]")
        ax.set_xticks(sorted({r["latency_frames"] for r in rows}))
        ax.set_title(label)
        ax.legend(fontsize=7)
    fig.suptitle("auto-focus under acquisition latency: step judged after it was carried out vs as printed")
    return save_figure(fig, path)


def exp3_paths(records: Sequence[dict[str, Any]], path: Path) -> Path:
    """Experiment 3's figure: 3-D tip paths, (a) cooperative vs hybrid, (b) teleop vs hybrid."""
    from pcle_cli.trial.recorder import read_run

    plt = pyplot()
    by = {rec["info"]["name"]: rec for rec in records}
    fig = plt.figure(figsize=(11, 4.8))
    for k, pair in enumerate((("cooperative", "hybrid-cooperative"), ("teleop", "hybrid-teleop"))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        for name, color in zip(pair, ("tab:red", "tab:blue"), strict=True):
            tr = read_run(by[name]["run_dir"]).traj
            ax.plot(tr["tip_x_m"] * 1e3, tr["tip_y_m"] * 1e3, tr["tip_z_m"] * 1e3, lw=0.8, color=color,
                    label=f"{name} (MS {by[name]['summary']['metrics']['motion_smoothness']:.3g})")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.set_zlabel("z [mm]")
        ax.set_title(f"({'ab'[k]}) {SHORT[pair[0]]} vs {SHORT[pair[1]]}")
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("experiment 3: probe tip paths, orientation locked")
    return save_figure(fig, path)
