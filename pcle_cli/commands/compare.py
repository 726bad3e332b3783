"""``pcle compare``: are two run directories the same run, and if not, where do they part?"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table
from rich.text import Text

from pcle_cli.commands._common import JsonOpt, console, format_value, print_json, styled
from pcle_cli.errors import PcleInputError


def compare(
    run_a: Annotated[Path, typer.Argument(help="A run directory written by 'pcle run', or a study folder ('pcle study --out').")],
    run_b: Annotated[Path, typer.Argument(help="The run directory (or study folder) to hold against RUN_A.")],
    json_out: JsonOpt = False,
) -> None:
    """Compare two run directories (or two study folders) file by file: exit 0 when the same, 1 when they differ.

    timing.json and environment.json (when and where a run was made) do not count. For differing runs it shows where the trajectory and the frame table part, which task metrics moved, and what differs between the two environments; for studies, the files that differ and the first run directory that does, in full (docs/determinism.md).
    """
    from pcle_cli.studies.study_compare import compare_studies, is_study_folder
    from pcle_cli.trial.run_compare import compare_runs

    studies = is_study_folder(run_a), is_study_folder(run_b)
    if studies[0] != studies[1]:
        study, other = (run_a, run_b) if studies[0] else (run_b, run_a)
        raise PcleInputError(f"{study} is a study folder and {other} is not; compare two run directories "
                             "or two study folders")
    result = compare_studies(run_a, run_b) if studies[0] else compare_runs(run_a, run_b)
    if json_out:
        print_json(result.to_json())
    elif studies[0]:
        _print_study(result)
    else:
        _print(result)
    if not result.same:
        raise typer.Exit(1)


def _print_study(result: Any) -> None:
    console.print(Text(f"pcle compare: study {result.a} against {result.b}: {result.files_n} files "
                       "(timing.json and environment.json left out)"))
    if result.files:
        table = Table(title=Text(f"{len(result.files)} file(s) not the same"), title_justify="left")
        table.add_column("file")
        table.add_column("state")
        for name, state in list(result.files.items())[:40]:
            table.add_row(Text(name), styled(state, "red"))
        console.print(table)
        if len(result.files) > 40:
            console.print(Text(f"... and {len(result.files) - 40} more (--json lists them all)"))
    if result.study_differing_n:
        console.print(Text(f"study.json: {result.study_differing_n} value(s) differ, e.g. "
                           + ", ".join(list(result.study)[:6])))
    if result.first_run is not None:
        console.print(Text(f"the first run directory that differs, in full: {result.first_run.a.name}"))
        _print(result.first_run)
    elif result.same:
        console.print(styled("the same study: every file but timing.json and environment.json is the same bytes", "green"))
    else:
        console.print(styled("different studies", "red"))


def _event(e: dict[str, Any] | None) -> str:
    if e is None:
        return "(no more events)"
    rest = ", ".join(f"{k}={format_value(v, 6)}" for k, v in e.items() if k not in ("t_s", "kind"))
    return f"t = {format_value(e.get('t_s'), 6)} s {e.get('kind')}" + (f" ({rest})" if rest else "")


def _print(result: Any) -> None:
    from pcle_cli.trial.recorder import UNREPRODUCIBLE_FILES

    files = Table(title=Text(f"pcle compare: {result.a} against {result.b}"), title_justify="left")
    files.add_column("file")
    files.add_column("state")
    for name, state in result.files.items():
        note = " (does not count: when and where)" if name in UNREPRODUCIBLE_FILES else ""
        style = "green" if state == "same" else ("dim" if note else "red")
        files.add_row(Text(name), styled(state + note, style))
    console.print(files)
    for t in result.tables:
        at = f" (t = {t.first_t_s:.4f} s in a)" if t.first_t_s is not None else ""
        console.print(Text(f"{t.file}: first difference at row {t.first_row}{at}; {t.rows_differing_n} of "
                           f"{min(t.rows_a, t.rows_b)} common rows differ; rows {t.rows_a} (a) and {t.rows_b} (b)"))
        if t.max_abs_diff:
            worst = ", ".join(f"{c} {v:.3g}" for c, v in list(t.max_abs_diff.items())[:8])
            console.print(Text(f"  largest |b - a|: {worst}"))
    if result.first_event is not None:
        i, ea, eb = result.first_event
        console.print(Text(f"events.jsonl: first difference at event {i}: a {_event(ea)}; b {_event(eb)}"))
    for title, diffs, n in (("summary.json", result.summary, result.summary_differing_n),
                            ("environment.json", result.environment, result.environment_differing_n)):
        if not n:
            continue
        table = Table(title=Text(f"{title}: {n} value(s) differ" + (f", the first {len(diffs)} shown" if n > len(diffs) else "")),
                      title_justify="left")
        for col in ("key", "a", "b"):
            table.add_column(col)
        for key, (va, vb) in diffs.items():
            table.add_row(Text(key), Text(format_value(va, 6)), Text(format_value(vb, 6)))
        console.print(table)
    if result.same:
        console.print(styled("the same run: every file but timing.json and environment.json is the same bytes", "green"))
    else:
        console.print(styled("different runs", "red"))
