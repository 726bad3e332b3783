"""``pcle study``: the paper's user study (§V) with simulated participants, or its re-analysis."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table
from rich.text import Text

from pcle_cli.atomic import check_output_dir
from pcle_cli.commands._common import (ClusterOpt, ForceOpt, JobsOpt, JsonOpt, ProfileOpt, SchedulerOpt, SetOpt, console,
                                       finite, long_work, print_json, print_missing, resolve_profile,
                                       runner_from_options)
from pcle_cli.errors import Interrupted, PcleInputError

SideOpt = Annotated[float | None, typer.Option("--side-mm", help="Triangle side [mm] (default: the profile's 3 mm; >= 0.01).", parser=finite(0.01))]
DurationOpt = Annotated[float | None, typer.Option("--duration", help="Cap of every trial and scan [simulated s] (default: the profile's; >= 0.1).", parser=finite(0.1))]
StartOpt = Annotated[float | None, typer.Option("--start-clearance-um", help="Start stand-off of every trial [um] (>= 0).", parser=finite(0.0))]


def task_overrides(side_mm: float | None, duration_s: float | None, start_clearance_um: float | None) -> dict[str, Any]:
    """Profile overrides of the task-size options (the same for every framework)."""
    return {"task.side_mm": side_mm, "task.duration_s": duration_s, "task.start_clearance_um": start_clearance_um}


def study(
    users: Annotated[int, typer.Option("--users", help="Number of simulated participants.", min=2)] = 14,
    seed: Annotated[int, typer.Option("--seed", help="Study seed (participants, orders, phantoms, noise).", min=0)] = 0,
    jobs: JobsOpt = 2,
    cluster: ClusterOpt = None,
    scheduler: SchedulerOpt = None,
    out: Annotated[Path, typer.Option("--out", help="Folder for the run directories, figures and study.json: new, or empty.")] = Path("runs/study"),
    force: ForceOpt = False,
    reanalyse: Annotated[Path | None, typer.Option("--reanalyse", "--from", help="Recompute statistics and figures from an existing study folder; no simulation.")] = None,
    resume: Annotated[Path | None, typer.Option("--resume", help="Continue an interrupted study in this folder with its own plan (users, seed, profile); trials already COMPLETE are skipped.")] = None,
    side_mm: SideOpt = None,
    duration: DurationOpt = None,
    start_clearance_um: StartOpt = None,
    profile: ProfileOpt = "default",
    sets: SetOpt = None,
    figures: Annotated[bool, typer.Option("--figures", help="Also draw each run directory's figures (path, CR, clearance); off by default for speed.")] = False,
    json_out: JsonOpt = False,
) -> None:
    """Simulated user study: USERS participants x 4 frameworks, ANOVA, Tukey HSD, agreement with the paper.

    Each participant is a seeded draw of the operator parameters; the hybrid frameworks
    include their registration scan. Writes every run directory under --out, the boxplot
    figure and study.json; --reanalyse DIR recomputes everything from those files.
    """
    from pcle_cli.studies.study import StudyOptions, reanalyse as do_reanalyse, resume_study, run_study

    if reanalyse is not None and resume is not None:
        raise PcleInputError("--reanalyse and --resume exclude each other: re-analyse a finished study or continue one")
    if reanalyse is not None:
        result = do_reanalyse(reanalyse)
    else:
        from pcle_cli.studies.study import MANIFEST, PLAN

        if resume is None and not force and (out / PLAN).is_file() and not (out / MANIFEST).is_file():
            raise PcleInputError(f"{out} holds an unfinished study; continue it with --resume {out}, "
                                 "or add --force to replace it")
        if resume is None and (Path(out) / MANIFEST).is_file() and not force:
            raise PcleInputError(f"--out {str(out)!r} already holds a study; choose another --out, recompute its "
                                 f"statistics with --reanalyse {out}, or add --force to replace it")
        target = None if resume is not None else check_output_dir(out, force=force)
        prof = None if resume is not None else resolve_profile(profile, sets, **task_overrides(side_mm, duration,
                                                                                                start_clearance_um))
        folder = resume if resume is not None else out
        try:
            with runner_from_options(jobs, cluster, scheduler) as runner, \
                    long_work("study", json_out=json_out, output=target) as progress:
                if prof is None:
                    result = resume_study(resume, runner, on_status=progress.jobs)
                else:
                    opts = StudyOptions(users=users, seed=seed, jobs=jobs, out=out, runner=runner, figures=figures)
                    result = run_study(prof, opts, on_status=progress.jobs)
        except Interrupted as exc:
            if (folder / PLAN).is_file() and not (folder / MANIFEST).is_file():
                raise Interrupted(f"{exc}; continue with --resume {folder}", exc.exit_code) from None
            raise
        print_missing(result.get("missing", []))
    if json_out:
        print_json(result)
        return
    print_study(result)


def _fmt(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:.4g}"


def print_study(result: dict[str, Any]) -> None:
    """Rich tables: means by framework beside the paper, ANOVA p-values, agreement rows."""
    from pcle_cli.studies.study import FRAMEWORKS, METRICS, SHORT

    paper = result["paper"]["means"]
    t = Table(title=f"simulated user study: {result['users']} participants (ours / paper)")
    t.add_column("metric")
    for fw in FRAMEWORKS:
        t.add_column(SHORT[fw], justify="right")
    t.add_column("ANOVA p (ours / paper)", justify="right")
    for m, (label, unit, _) in METRICS.items():
        row = [f"{label}" + (f" [{unit}]" if unit else "")]
        for fw in FRAMEWORKS:
            s = result["frameworks"][fw][m]
            row.append(f"{_fmt(s['mean'])} ± {_fmt(s['sd'])} / {_fmt(paper[fw].get(m))}")
        row.append(f"{_fmt(result['anova_p'].get(m))} / {_fmt(result['paper']['anova_p'].get(m))}")
        t.add_row(*row)
    console.print(t)
    console.print(agreement_table(result))
    diag = result.get("diagnostics") or {}
    if diag:
        d = Table(title="diagnostics (truth, analysis only): MS split, clearance band after the first in-focus frame")
        d.add_column("framework")
        for col in ("MS x-y [m/s^3]", "MS z [m/s^3]", "clearance p10 / p50 / p90 [um]"):
            d.add_column(col, justify="right")
        for fw, row in diag.items():
            if row:
                d.add_row(SHORT.get(fw, fw), _fmt(row["ms_lateral"]), _fmt(row["ms_axial"]),
                          " / ".join(_fmt(row[k]) for k in ("clearance_p10_um", "clearance_p50_um", "clearance_p90_um")))
        console.print(d)
    console.print(agreement_summary(result))
    console.print(f"trials done {result['trials_done']}/{result['trials']}; registration failures "
                  f"{result['registration_failures']}/{result['registrations']}")
    console.print(f"figure: {result['figures']['boxplots']}   folder: {result['out']}")
    if "timing" in result:
        tm = result["timing"]
        console.print(f"wall time {tm['wall_s']:.0f} s on {tm['workers']} worker(s) ({tm['engine']}), "
                      f"{tm['cpu_s']:.0f} CPU s for {tm['simulated_s']:.0f} simulated s")


_VERDICT_STYLE = {"agrees": "green", "not significant": "yellow", "reversed": "red"}


def _verdict(v: str) -> Text:
    return Text(v, style=_VERDICT_STYLE[v])


def agreement_table(result: dict[str, Any]) -> Table:
    """One row per pair the paper reports as Tukey-significant: our verdict (paired, and Tukey as the paper did)."""
    from pcle_cli.studies.sensitivity import paper_way, raw_order
    from pcle_cli.studies.study import METRICS, SHORT

    a = Table(title="the paper's Tukey-significant pairs: verdict at alpha 0.05 (paired Wilcoxon + Holm; the "
                    "paper's Tukey HSD beside it)")
    for col in ("metric", "paper's claim", "ours / paper", "verdict paired (p Holm)", "d_z, > 0 paper's way [95 % CI]",
                "Tukey (p)", "raw order", "counted"):
        a.add_column(Text(col))
    for r in result["paper_agreement"]:
        better, worse = r["pair"].split(" > ")
        pd = r["paired"]
        dz, ci = paper_way(r["metric"], pd["d_z"], pd["d_z_ci95"])
        a.add_row(METRICS[r["metric"]][0], f"{SHORT[better]} better than {SHORT[worse]}",
                  f"{_fmt(r['ours'][better])} vs {_fmt(r['ours'][worse])} / "
                  f"{_fmt(r['paper'][better])} vs {_fmt(r['paper'][worse])}",
                  _verdict(r["verdict"]) + f" ({_fmt(pd['p_holm'])})",
                  f"{_fmt(dz)} [{_fmt(ci[0])}, {_fmt(ci[1])}]",
                  _verdict(r["verdict_tukey"]) + f" ({_fmt(r['tukey_p'])})",
                  raw_order(r),
                  "yes" if r["counted"] else f"no: {r['not_counted_because']}")
    return a


def agreement_summary(result: dict[str, Any]) -> str:
    """The counts line: agrees / not significant / reversed of the counted pairs, and the pairs left out."""
    c = result["agreement_counts"]
    p, t = c["paired"], c["tukey"]
    line = (f"agreement over {c['counted']} of {c['pairs']} pairs (paired): {p['agrees']} agree, "
            f"{p['not significant']} not significant, {p['reversed']} reversed; Tukey as in the paper: "
            f"{t['agrees']} / {t['not significant']} / {t['reversed']}")
    left = {}
    for r in c["not_counted"]:
        left.setdefault(r["metric"], r["because"])
    for m, why in left.items():
        n = sum(1 for r in c["not_counted"] if r["metric"] == m)
        line += f"\nnot counted: {n} {m} pair(s), {why}"
    return line
