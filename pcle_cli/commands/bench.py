"""``pcle bench``: time pcle's hot stages against the 60 Hz frame budget."""

from __future__ import annotations

import difflib
from typing import Annotated, Any

import typer
from rich.table import Table

from pcle_cli.bench import FRAME_BUDGET_MS, discover, machine_info, time_stage
from pcle_cli.commands._common import JsonOpt, console, finite, print_json, styled
from pcle_cli.errors import ConfigError, PcleInputError


def run_bench(names: list[str] | None, min_time_s: float, threads_n: int) -> dict[str, Any]:
    """Time the selected stages (all when ``names`` is empty) and return the JSON payload."""
    import cv2

    stages = discover()
    if names:
        for n in names:
            if n not in stages:
                close = difflib.get_close_matches(n, list(stages), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise ConfigError(f"unknown stage {n!r} for --stage{hint} (known: {', '.join(stages)})")
        stages = {n: stages[n] for n in dict.fromkeys(names)}
    previous = cv2.getNumThreads()
    cv2.setNumThreads(threads_n)
    out: dict[str, Any] = {}
    try:
        for name, spec in stages.items():
            fn = None
            try:
                fn = spec.setup()
                calls, med, p99 = time_stage(fn, min_time_s=min_time_s)
            except PcleInputError as exc:  # e.g. the optional BRISQUE extra is absent
                out[name] = {"skipped": str(exc), "description": spec.description}
                continue
            finally:
                close = getattr(fn, "close", None)  # a stage's resources (a trial's frame worker)
                if close is not None:
                    close()
            out[name] = {"median_ms": med, "p99_ms": p99, "calls_n": calls,
                         "margin_ms": FRAME_BUDGET_MS - med, "description": spec.description}
        machine = machine_info()
    finally:
        cv2.setNumThreads(previous)
    machine["opencv_threads_n"] = threads_n
    return {"stages": out, "frame_budget_ms": FRAME_BUDGET_MS, "machine": machine}


def bench(
    stage: Annotated[list[str] | None, typer.Option("--stage", help="Time only this stage (repeatable).")] = None,
    min_time: Annotated[float, typer.Option("--min-time", parser=finite(0.05, 60.0), help="Seconds of timing per stage, 0.05 to 60 (at least 50 calls).")] = 0.5,
    threads: Annotated[int, typer.Option("--threads", min=1, max=64, help="OpenCV threads while timing (1 = one core).")] = 1,
    json_out: JsonOpt = False,
) -> None:
    """Time every registered hot stage: median and p99 per call, margin against the 16.7 ms frame budget."""
    payload = run_bench(stage or [], min_time, threads)
    if json_out:
        print_json(payload)
        return
    m = payload["machine"]
    table = Table(title=f"pcle bench: {m['cpu']}, OpenCV {m['opencv']} ({threads} thread(s)), "
                        f"frame budget {FRAME_BUDGET_MS:.1f} ms", title_justify="left")
    for col in ("stage", "median ms", "p99 ms", "margin ms", "calls", "what"):
        table.add_column(col, justify="left" if col in ("stage", "what") else "right")
    for name, r in payload["stages"].items():
        if "skipped" in r:
            table.add_row(name, "-", "-", "-", "-", f"skipped: {r['skipped']}")
            continue
        style = "green" if r["margin_ms"] > 0 else "red"
        table.add_row(name, f"{r['median_ms']:.3f}", f"{r['p99_ms']:.3f}",
                      styled(f"{r['margin_ms']:+.2f}", style), str(r["calls_n"]), r["description"])
    console.print(table)
