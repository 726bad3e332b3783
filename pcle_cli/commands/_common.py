"""Helpers shared by the command modules: JSON output, rich consoles, option types, progress, interruption.

Human output goes through :data:`console` (stdout) and :data:`err_console` (stderr), both with
rich markup **off**: file names, framework names, notes and install hints such as
``pip install 'pcle[brisque]'`` are printed as they are. Styling is done with
:class:`rich.text.Text` where it is meant (:func:`styled`).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.text import Text

from pcle_cli.atomic import OutputDir
from pcle_cli.errors import Interrupted, Terminated
from pcle_cli.profile import Profile, load_profile, parse_set_option

#: Human output goes to stdout through rich; with --json only the JSON object is printed. Markup is
#: off, so that square brackets in names, paths and hints are printed as they are.
console = Console(highlight=False, markup=False)
err_console = Console(stderr=True, highlight=False, markup=False)

ProfileOpt = Annotated[str, typer.Option("--profile", "-p", help="Built-in profile name or path to a YAML profile.")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="Override a profile key, e.g. --set focus.gain_um=10 or --set operator.tremor_um=1e2 (repeatable).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print exactly one JSON object on stdout instead of tables.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Replace a non-empty --out folder that pcle wrote; the old contents are deleted only once the new result is complete.")]


def styled(text: str, style: str) -> Text:
    """``text`` in a rich ``style``, never parsed as markup."""
    return Text(text, style=style)


def finite(min_value: float | None = None, max_value: float | None = None, *,
           above: bool = False) -> Callable[[str], float]:
    """A typer ``parser`` for a float option: every number ``float()`` reads (``1e6`` too), finite, in range.

    ``above`` makes ``min_value`` exclusive. ``nan`` and ``inf`` are refused as "must be a finite
    number", not as out of range.
    """

    def _parse(raw: str | float) -> float:
        if isinstance(raw, float):
            value = raw
        else:
            try:
                value = float(str(raw).strip())
            except ValueError:
                raise typer.BadParameter(f"must be a number, got {raw!r}") from None
        if not math.isfinite(value):
            raise typer.BadParameter(f"must be a finite number, got {raw!r}")
        if min_value is not None and (value <= min_value if above else value < min_value):
            raise typer.BadParameter(f"must be {'>' if above else '>='} {min_value:g}, got {raw!r}")
        if max_value is not None and value > max_value:
            raise typer.BadParameter(f"must be <= {max_value:g}, got {raw!r}")
        return value

    return _parse


def resolve_profile(profile: str, sets: list[str] | None, **flags: Any) -> Profile:
    """Resolve defaults < profile < ``--set`` < explicit CLI flags (``None`` flags are ignored)."""
    overrides = parse_set_option(sets or [])
    overrides.update({k: v for k, v in flags.items() if v is not None})
    return load_profile(profile, overrides)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, np.ndarray):
        return [_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def format_value(v: Any, digits: int = 4) -> str:
    """A table cell: ``-`` for ``None``, a float to ``digits`` significant digits, anything else as ``str``."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def print_json(payload: dict[str, Any]) -> None:
    """Print one JSON object on stdout (non-finite floats become null)."""
    typer.echo(json.dumps(_jsonable(payload), sort_keys=False))


# --------------------------------------------------------------------------- the job runner's options

JobsOpt = Annotated[int, typer.Option("--jobs", "-j", help="Local worker processes (results do not depend on it).", min=1)]
ClusterOpt = Annotated[str | None, typer.Option(
    "--cluster", help="Run the jobs on a Dask LocalCluster: 'local' or 'local:N' workers (needs pcle[cluster]; "
    "results do not depend on it).")]
SchedulerOpt = Annotated[str | None, typer.Option(
    "--scheduler", help="Run the jobs on a running Dask cluster: tcp://HOST:PORT of its scheduler "
    "(needs pcle[cluster]; see docs/cluster.md).")]


def runner_from_options(jobs: int, cluster: str | None, scheduler: str | None) -> Any:
    """The :class:`~pcle_cli.studies.runner.Runner` of ``--jobs/--cluster/--scheduler``, checked up front.

    Use it as a context manager: entering it starts the LocalCluster or connects to the scheduler
    (before the command writes anything), leaving it closes them.
    """
    from pcle_cli.studies.runner import Runner, runner_spec

    return Runner(runner_spec(jobs=jobs, cluster=cluster, scheduler=scheduler))


def _eta(status: Any) -> str:
    if status is None or status.eta_s is None:
        return ""
    m, s = divmod(int(round(status.eta_s)), 60)
    return f"~{m} min {s:02d} s left" if m else f"~{s} s left"


def print_missing(missing: list[dict[str, Any]]) -> None:
    """One line per job that failed every attempt (name, seed, reason), and the count."""
    if not missing:
        return
    for m in missing:
        err_console.print(f"missing: {m['name']} (seed {m['seed']}): {m['error']}", markup=False, highlight=False,
                          soft_wrap=True)
    err_console.print(f"{len(missing)} job(s) missing; the study's results are without them", markup=False,
                      soft_wrap=True)


# --------------------------------------------------------------------------- progress and interruption

#: Without a terminal on stderr (a log, CI), a progress line is printed at most this often [s of wall time].
PROGRESS_LINE_INTERVAL_S = 10.0


class Reporter:
    """Labelled progress of long work on stderr.

    On a terminal a transient rich bar ("path 18 % · 30.0 s simulated · RTF 3.4"); otherwise plain
    lines with the same text every :data:`PROGRESS_LINE_INTERVAL_S` of wall time, so that a long
    run in a log is not silent. With ``--json`` on a terminal the bar is off (stdout holds the JSON).
    """

    def __init__(self, label: str, *, json_out: bool, total: int | None = None) -> None:
        self.label = label
        self.total = total
        self.count = 0
        self.t_s: float | None = None
        self.frac = 0.0
        self._rtf_origin: tuple[float, float] | None = None  # (simulated s, wall s) of the first report
        self._rtf: float | None = None
        self._tty = err_console.is_terminal
        self._enabled = not (json_out and self._tty)
        self._bar: Any = None
        self._task: Any = None
        self._next_line_s = time.monotonic() + PROGRESS_LINE_INTERVAL_S
        self._jobs = False

    def __enter__(self) -> Reporter:
        if self._enabled and self._tty:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(TextColumn("{task.description}", markup=False), BarColumn(),
                                 TextColumn("{task.fields[status]}", markup=False), TimeElapsedColumn(),
                                 console=err_console, transient=True)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.label, total=float(self.total or 1), status="")
        return self

    def __exit__(self, *exc: Any) -> bool:
        if self._bar is not None:
            self._bar.__exit__(*exc)
            self._bar = None
        return False

    # ---- what is reported
    def path(self, t_s: float, frac: float) -> None:
        """A trial's progress: simulated time and path fraction (``Trial.progress_fraction``)."""
        now = time.monotonic()
        self.t_s, self.frac = float(t_s), min(max(float(frac), 0.0), 1.0)
        if self._rtf_origin is None:
            self._rtf_origin = (self.t_s, now)
        elif now > self._rtf_origin[1]:
            self._rtf = (self.t_s - self._rtf_origin[0]) / (now - self._rtf_origin[1])
        self._show(self.frac * (self.total or 1), self.status())

    def done(self, description: str) -> None:
        """One more of ``total`` units (trials) finished."""
        self.count += 1
        self._show(float(self.count), f"{self.count}/{self.total} · {description}")

    def jobs(self, status: Any) -> None:
        """A job run's progress (a runner ``RunStatus``): jobs done of total, running, failed, time left."""
        self._jobs = True
        self.total, self.count = int(status.total), int(status.done + status.failed)
        eta = _eta(status)
        text = f"{status.done}/{status.total} jobs · running {status.running} · failed {status.failed}"
        if self._bar is not None:
            self._bar.update(self._task, total=float(max(self.total, 1)))
        self._show(float(self.count), text + (f" · {eta}" if eta else ""))

    def status(self) -> str:
        """The progress text, e.g. ``path 18 % · 30.0 s simulated · RTF 3.4``."""
        if self.t_s is None:
            return "starting"
        text = f"path {100.0 * self.frac:.0f} % · {self.t_s:.1f} s simulated"
        return text + (f" · RTF {self._rtf:.1f}" if self._rtf is not None else "")

    def where(self) -> str:
        """Where the work stood, for the interruption line."""
        if self._jobs:
            return f"after {self.count} of {self.total} jobs"
        if self.total is not None and self.t_s is None:
            return f"after {self.count} of {self.total} {'trial' if self.total == 1 else 'trials'}"
        if self.t_s is None:
            return "before the simulation started"
        return f"at {self.t_s:.1f} s simulated"

    def _show(self, completed: float, status: str) -> None:
        if not self._enabled:
            return
        if self._bar is not None:
            self._bar.update(self._task, completed=completed, status=status)
            return
        now = time.monotonic()
        if now >= self._next_line_s:
            self._next_line_s = now + PROGRESS_LINE_INTERVAL_S
            print(f"{self.label}: {status}", file=sys.stderr, flush=True)


@contextmanager
def long_work(label: str, *, json_out: bool, total: int | None = None,
              output: OutputDir | None = None) -> Iterator[Reporter]:
    """Run long work with labelled progress; Ctrl-C / SIGTERM become one line saying what was kept.

    ``output`` (from :func:`pcle_cli.atomic.check_output_dir`) is entered around the work: a
    ``--force``-replaced folder is restored if the work fails. An interruption raises
    :class:`~pcle_cli.errors.Interrupted` (exit 130, or 143 for SIGTERM), e.g.
    ``interrupted at 12.3 s simulated; nothing written``.
    """
    reporter = Reporter(label, json_out=json_out, total=total)
    try:
        with output if output is not None else nullcontext(), reporter:
            yield reporter
    except KeyboardInterrupt as exc:
        term = isinstance(exc, Terminated)
        kept = output.kept() if output is not None else "nothing written"
        raise Interrupted(f"{'terminated (SIGTERM)' if term else 'interrupted'} {reporter.where()}; {kept}",
                          143 if term else 130) from None
