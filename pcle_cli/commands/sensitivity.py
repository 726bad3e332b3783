"""``pcle sensitivity``: the user study rerun over parameters and seeds; how each pair's verdict moves."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from pcle_cli.commands._common import (ClusterOpt, ForceOpt, JobsOpt, JsonOpt, ProfileOpt, SchedulerOpt, SetOpt, console,
                                       err_console, print_json, resolve_profile, runner_from_options)
from pcle_cli.commands.study import DurationOpt, SideOpt, StartOpt, task_overrides

VaryOpt = Annotated[list[str] | None, typer.Option(
    "--vary", help="KEY=V1,V2,... a profile value to vary, e.g. --vary operator.weber_fraction=0.08,0.15,0.3 (repeatable).")]


def sensitivity(
    vary: VaryOpt = None,
    assumptions: Annotated[list[str] | None, typer.Option(
        "--assumptions", help="Vary every numeric 'assumption' of these provenance sections over its span "
                              "(e.g. --assumptions operator; 'all' for every section).")] = None,
    full_grid: Annotated[bool, typer.Option("--full-grid", help="Run every combination of the --vary values (default: one at a time).")] = False,
    sample: Annotated[int | None, typer.Option("--sample", help="N Latin-hypercube points over the --vary ranges, or the population's ranges without --vary.", min=1)] = None,
    sample_seed: Annotated[int, typer.Option("--sample-seed", help="Seed of the --sample points.", min=0)] = 0,
    seeds: Annotated[str, typer.Option("--seeds", help="Study seeds, e.g. 0,1,2: the spread of every verdict over them.")] = "0",
    vary_seeds: Annotated[str, typer.Option("--vary-seeds", help="'all': every point at every seed; 'first': the "
                                            "baseline at every seed, the other points at the first seed only.")] = "all",
    users: Annotated[int, typer.Option("--users", help="Participants per study.", min=2)] = 14,
    jobs: JobsOpt = 2,
    cluster: ClusterOpt = None,
    scheduler: SchedulerOpt = None,
    out: Annotated[Path, typer.Option("--out", help="Folder for the studies, table, tornado plots and result JSON; "
                                                    "the same command into the same folder resumes it.")] = Path("runs/sensitivity"),
    force: ForceOpt = False,
    reanalyse: Annotated[Path | None, typer.Option("--reanalyse", "--from", help="Recompute table and plots from an existing sensitivity folder; no simulation.")] = None,
    results_md: Annotated[Path | None, typer.Option("--results-md", help="Also replace the generated results block "
                                                    "of this Markdown page (e.g. docs/results.md).")] = None,
    side_mm: SideOpt = None,
    duration: DurationOpt = None,
    start_clearance_um: StartOpt = None,
    profile: ProfileOpt = "default",
    sets: SetOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Rerun the user study over a grid or sample of parameters and several seeds; robust verdicts per pair.

    Every point of the design is a whole study (USERS participants x 4 frameworks) at every
    seed. A pair's verdict is robust when it is the same in every study; seed-stable when the
    baseline gives it at every seed. Writes every study folder, sensitivity_table.md, one
    tornado plot per metric and sensitivity_result.json under --out. The same command into the
    same --out resumes it; --force starts it afresh there instead.
    """
    from pcle_cli.studies.sensitivity import (SensitivityOptions, make_design, parse_seeds, parse_vary,
                                              reanalyse as do_reanalyse, run_sensitivity)

    if reanalyse is not None:
        result = do_reanalyse(reanalyse, results_md)
    else:
        seed_list = parse_seeds(seeds)
        prof = resolve_profile(profile, sets, **task_overrides(side_mm, duration, start_clearance_um))
        sections = None if assumptions is None else [s for s in assumptions if s != "all"]
        design = make_design(prof, parse_vary(vary or []), full_grid=full_grid, sample_n=sample,
                             sample_seed=sample_seed, assumptions=sections)
        studies = len(design.points) * len(seed_list) if vary_seeds == "all" else len(design.points) + len(seed_list) - 1
        command = command_line(vary=vary or [], assumptions=assumptions or [], full_grid=full_grid, sample=sample,
                               sample_seed=sample_seed, seeds=seeds, vary_seeds=vary_seeds, users=users, out=out,
                               side_mm=side_mm, duration=duration, start_clearance_um=start_clearance_um,
                               profile=profile, sets=sets or [])
        from contextlib import nullcontext

        from pcle_cli.atomic import check_output_dir

        target = check_output_dir(out, force=True) if force else nullcontext(out)
        with target, runner_from_options(jobs, cluster, scheduler) as runner, \
                Progress(TextColumn("[bold]sensitivity"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.description}"),
                         TimeElapsedColumn(), console=err_console, disable=json_out, transient=True) as progress:
            opts = SensitivityOptions(users=users, seeds=seed_list, jobs=jobs, out=out, vary_seeds=vary_seeds, runner=runner)
            task = progress.add_task("", total=studies * users * 4)

            def _plan(todo: int, kept: int) -> None:
                progress.update(task, total=todo, description=f"{studies} studies; {kept} trials kept from an earlier run")

            def _done(rec: dict[str, Any]) -> None:
                progress.update(task, advance=1, description=f"p{rec['info']['point']:02d} s{rec['info']['seed']} {rec['label']}")

            result = run_sensitivity(prof, design, opts, on_done=_done, on_plan=_plan, command=command,
                                     results_md=results_md)
    if json_out:
        print_json(result)
        return
    print_sensitivity(result)


def command_line(**o: Any) -> str:
    """The canonical command line of a sensitivity run (for the generated results section; --jobs left out)."""
    import shlex

    parts = ["pcle", "sensitivity", "--users", str(o["users"]), "--seeds", o["seeds"]]
    if o["vary_seeds"] != "all":
        parts += ["--vary-seeds", o["vary_seeds"]]
    for v in o["vary"]:
        parts += ["--vary", v]
    for a in o["assumptions"]:
        parts += ["--assumptions", a]
    if o["full_grid"]:
        parts.append("--full-grid")
    if o["sample"] is not None:
        parts += ["--sample", str(o["sample"]), "--sample-seed", str(o["sample_seed"])]
    for flag, key in (("--side-mm", "side_mm"), ("--duration", "duration"), ("--start-clearance-um", "start_clearance_um")):
        if o[key] is not None:
            parts += [flag, f"{o[key]:g}"]
    if o["profile"] != "default":
        parts += ["--profile", str(o["profile"])]
    for st in o["sets"]:
        parts += ["--set", st]
    parts += ["--out", str(o["out"])]
    return shlex.join(parts)


_STYLE = {"agrees": "green", "not significant": "yellow", "reversed": "red", "mixed": "magenta"}


def print_sensitivity(result: dict[str, Any]) -> None:
    """Rich table: per pair the baseline verdict at each seed, the verdicts over the design, robust, what flips it."""
    d, s = result["design"], result["summary"]
    t = Table(title=f"sensitivity: {result['studies']} studies of {d['users']} participants "
                    f"({d['kind']}, {len(d['points'])} points x seeds {', '.join(map(str, d['seeds']))})")
    for col in ("pair", "counted", "baseline by seed", "over seeds a / ns / r", "over design a / ns / r", "robust",
                "seed-stable", "what changes it"):
        t.add_column(Text(col), overflow="fold")
    for p in result["pairs"]:
        pv = p["paired"]
        c = pv["counts"]
        base = Text(", ").join(Text(v, style=_STYLE[v]) for v in pv["baseline"].values())
        moved = sorted({ch["point"] for ch in pv["changes"]})
        t.add_row(p["id"], "yes" if p["counted"] else "no", base,
                  "{agrees} / {not significant} / {reversed}".format_map(pv["seed_counts"]),
                  f"{c['agrees']} / {c['not significant']} / {c['reversed']}",
                  Text("yes" if pv["robust"] else "no", style="green" if pv["robust"] else "red"),
                  "yes" if pv["seed_stable"] else "no",
                  "; ".join(moved) if moved else ("the seed" if not pv["seed_stable"] else "-"))
    console.print(t)
    rv = s["robust_by_verdict"]
    console.print(f"robust: {s['robust']} of {s['counted']} counted pairs ({rv['agrees']} agree, "
                  f"{rv['not significant']} not significant, {rv['reversed']} reversed); "
                  f"changed by the seed alone: {len(s['seed_dependent'])}")
    cov = result["coverage"]
    console.print(f"assumptions varied: {len(cov['assumptions_varied'])}, not varied: "
                  f"{len(cov['assumptions_not_varied'])} (profile) + {len(cov['constants_not_variable'])} model constants")
    console.print(f"table: {result['table']}   results section: {result['results_md']}"
                  + (f" (also in {result['results_md_page']})" if "results_md_page" in result else ""))
    console.print(f"figures: {', '.join(result['figures'].values())}")
