"""``pcle run``: one trial of a framework with the simulated operator, and its run directory."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pcle_cli.atomic import check_output_dir
from pcle_cli.commands._common import (ForceOpt, JsonOpt, ProfileOpt, SetOpt, console, finite, long_work, print_json,
                                       resolve_profile, styled)
from pcle_cli.commands.report import metrics_table
from pcle_cli.errors import PcleInputError
from pcle_cli.interactive import keys_help
from pcle_cli.profile import Profile

_KEYS_HELP = keys_help()


def run(
    framework: Annotated[str, typer.Option("--framework", "-f", help="manual, cooperative, hybrid-cooperative, teleop, hybrid-teleop, or pkg.mod:factory.")] = "hybrid-teleop",
    profile: ProfileOpt = "default",
    input_kind: Annotated[str, typer.Option("--input", help="Operator input: 'scripted' (the simulated operator) or 'keyboard' (you, in real time, with a live dashboard; needs a terminal). Keys: " + _KEYS_HELP + " (bindings: the profile's interactive section).")] = "scripted",
    gui: Annotated[bool, typer.Option("--gui", help="Open PyBullet's GUI (needs a display): keys are read in its window, the pCLE frame is shown beside it; real time.")] = False,
    path: Annotated[Path | None, typer.Option("--path", help="Waypoints file (CSV/YAML of x_mm, y_mm relative to the pole) instead of the 3 mm triangle.")] = None,
    prior: Annotated[Path | None, typer.Option("--prior", help="Prior model from 'pcle register'; hybrid frameworks then use Algorithm 2.")] = None,
    axial: Annotated[str | None, typer.Option("--axial", help="Axial variant of the hybrid frameworks: optimizer, prior, combined.")] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Random seed (tissue, operator, noise); default from the profile.")] = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Stop after this many simulated seconds (>= 0.01).", parser=finite(0.01))] = None,
    start_clearance_um: Annotated[float | None, typer.Option("--start-clearance-um", help="Start stand-off of the probe from the tissue [um] (>= 0).", parser=finite(0.0))] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Run directory to write: new, or an empty folder (default: runs/<framework>-s<seed>).")] = None,
    force: ForceOpt = False,
    realtime: Annotated[bool, typer.Option("--realtime", help="Pace the loop against the wall clock.")] = False,
    inject: Annotated[list[str] | None, typer.Option("--inject", help="Inject a fault KIND@T[:DURATION] (repeatable), e.g. image-stall@2:0.5; added to the profile's safety.faults.")] = None,
    backend: Annotated[str, typer.Option("--backend", help="'sim': pcle's simulation in-process; 'ros': the robots' ROS topics (real robots or 'pcle sim-node'), real time.")] = "sim",
    bag: Annotated[Path | None, typer.Option("--bag", help="Record the run's topics as a ROS 1 bag (rosbags; ROS itself not needed).")] = None,
    sets: SetOpt = None,
    figures: Annotated[bool, typer.Option("--figures/--no-figures", help="Draw the run directory's figures (path, CR, clearance; about 1 s with matplotlib's import).")] = True,
    frame_worker: Annotated[bool | None, typer.Option("--frame-worker/--no-frame-worker", help="Make each frame's pixels and scores in a worker process on a second CPU during its acquisition latency (the same run, sooner); default: when this process may use two CPUs and the run lasts 5 simulated s or more.")] = None,
    json_out: JsonOpt = False,
) -> None:
    """Run one trial of FRAMEWORK on the simulated SHER, eye phantom and operator.

    The probe starts out of range (as when it enters the eye); the operator brings it in,
    then follows the task path. Writes the run directory (trajectory, frames, events,
    summary, plots) and prints the task metrics.
    """
    from pcle_cli.frameworks.registry import get_spec
    from pcle_cli.trial.runs import default_run_dir, load_prior_file, run_one

    if input_kind not in ("scripted", "keyboard"):
        raise PcleInputError(f"--input {input_kind!r}: choose scripted or keyboard")
    if axial is not None and axial not in ("optimizer", "prior", "combined"):
        raise PcleInputError(f"--axial {axial!r}: choose optimizer, prior or combined")
    from pcle_cli.profile.faults import parse_faults

    parse_faults(inject or [])  # malformed values and unknown kinds: one line, exit 2
    if path is not None and not path.is_file():
        what = "not a regular file" if path.exists() else "no such file"
        raise PcleInputError(f"--path {str(path)!r}: {what}; give a CSV or YAML file of x_mm, y_mm waypoints")
    spec = get_spec(framework)  # unknown names and broken plugins: one line, before anything is built
    hybrid = spec.axial == "autofocus"
    for opt, value in (("--prior", prior), ("--axial", axial)):
        if value is not None and not hybrid:
            raise PcleInputError(f"{opt}: {spec.name} has no auto-focus ({spec.axial} axial control), so {opt} would "
                                 "mean nothing; use it with hybrid-cooperative or hybrid-teleop")
    prof = resolve_profile(profile, sets, seed=seed)
    if inject:
        prof = resolve_profile(profile, sets, seed=seed, **{"safety.faults": [*prof.safety.faults, *inject]})
    check_faults(prof, spec.name, spec.lateral, duration if duration is not None else prof.task.duration_s)
    model = load_prior_file(prior) if prior is not None else None
    if axial in ("prior", "combined") and model is None:
        raise PcleInputError(f"--axial {axial}: needs a prior model; run 'pcle register --out prior.yaml' and pass --prior prior.yaml")
    run_dir = out if out is not None else default_run_dir(framework, prof.seed)
    target = check_output_dir(run_dir, force=force)
    if backend != "sim" or bag is not None:
        from pcle_cli.commands._ros import run_backend

        with target:
            outcome = run_backend(backend, prof, framework, run_dir, bag, model, axial or prof.focus.axial, duration,
                                  start_clearance_um, path, realtime, input_kind, gui, json_out)
        _print_outcome(outcome, json_out)
        return
    if input_kind == "keyboard" or gui:
        from pcle_cli.interactive import run_interactive

        with target:
            outcome = run_interactive(prof, framework, prof.seed, run_dir, input_kind=input_kind, gui=gui, prior=model,
                                      axial_variant=axial or prof.focus.axial, duration_s=duration,
                                      start_clearance_um=start_clearance_um, path_file=str(path) if path else None)
        _print_outcome(outcome, json_out)
        return
    with long_work(f"run {spec.name}", json_out=json_out, output=target) as progress:
        outcome = run_one(prof, framework, prof.seed, run_dir, prior=model, axial_variant=axial or prof.focus.axial,
                          duration_s=duration, start_clearance_um=start_clearance_um,
                          path_file=str(path) if path else None, realtime=realtime, on_progress=progress.path,
                          figures=figures, frame_worker=frame_worker)
    _print_outcome(outcome, json_out)


def check_faults(prof: Profile, framework: str, lateral: str, duration_s: float) -> None:
    """Refuse a fault that cannot happen in this run: one that starts after the end, or on a stream the framework lacks.

    Raises :class:`PcleInputError` naming the fault and why (a fault that is never applied would
    otherwise be reported as "not handled", which reads like a safety failure).
    """
    from pcle_cli.profile.faults import FAULT_KINDS, parse_faults

    for fault in parse_faults(prof.safety.faults):
        info = FAULT_KINDS[fault.kind]
        if lateral not in info.lateral:
            needs = " or ".join(info.lateral)
            raise PcleInputError(f"fault {fault.spec()}: cannot happen in {framework} ({lateral} lateral control); "
                                 f"{fault.kind} applies to {needs} frameworks only")
        if fault.t_s >= duration_s:
            raise PcleInputError(f"fault {fault.spec()}: starts at {fault.t_s:g} s, after the end of the run "
                                 f"({duration_s:g} s); inject it earlier or run longer (--duration)")


def _print_outcome(outcome: dict, json_out: bool) -> None:
    summary = json.loads((Path(outcome["run_dir"]) / "summary.json").read_text(encoding="utf-8"))
    outcome["faults"] = summary.get("faults", [])
    outcome["safety"] = summary.get("safety")
    sim_time_s = summary.get("sim_time_s")
    for f in outcome["faults"]:
        f["applied"] = not (sim_time_s is not None and f.get("t_s") is not None and f["t_s"] >= sim_time_s)
    outcome["contact"] = summary.get("contact")
    outcome["path_coverage"] = summary.get("path_coverage")
    if json_out:
        print_json(outcome)
        return
    from pcle_cli.trial.task_metrics import contact_sentence

    console.print(metrics_table(outcome["metrics"], title=f"{outcome['framework']} (seed {outcome['seed']})"))
    if outcome["faults"]:
        console.print(_faults_table(outcome["faults"], sim_time_s))
    console.print(contact_sentence(outcome["contact"]), style="bold red" if (outcome["contact"] or {}).get("events") else None)
    covered = "" if outcome["path_coverage"] is None else f" ({100.0 * outcome['path_coverage']:.0f} % of the path covered)"
    console.print(f"run directory: {outcome['run_dir']}   real-time factor: {outcome['rtf']:.1f}x   done: {outcome['done']}"
                  f"{covered}   deadline misses: {outcome.get('deadline_misses', 0)}")
    if outcome.get("note"):
        console.print(outcome["note"])


def _faults_table(faults: list[dict], sim_time_s: float | None = None) -> Table:
    """Each injected fault with the response, the time to respond and the worst clearance.

    A fault that starts after the run ended (the operator finished the path first) was never
    applied: it says so instead of "NO".
    """
    table = Table(title="injected faults")
    for col in ("fault", "response", "detected (s)", "time to respond (s)", "worst clearance (µm)", "handled"):
        table.add_column(col)
    for f in faults:
        def _num(v: float | None) -> str:
            return "-" if v is None else f"{v:.3f}"
        if sim_time_s is not None and f.get("t_s") is not None and f["t_s"] >= sim_time_s:
            handled = styled(f"not applied (the run ended at {sim_time_s:g} s)", "dim")
        else:
            handled = "yes" if f["handled"] else styled("NO", "bold red")
        table.add_row(f["fault"], f["response"], _num(f["detected_s"]), _num(f["time_to_respond_s"]),
                      "-" if f["worst_clearance_um"] is None else f"{f['worst_clearance_um']:.1f}", handled)
    return table
