"""Compare two run directories: the same run byte for byte, or where they part (docs/determinism.md).

The same seed and profile on the same software give the same files, except the two that say
when and where a run was made (:data:`~pcle_cli.trial.recorder.UNREPRODUCIBLE_FILES`). When two
runs differ, three questions follow, and :func:`compare_runs` answers each:

- which files differ;
- where the recorded tables part: the first trajectory row and frame that differ, their
  time, and the largest difference of each column up to the end of the shorter table; and the
  first event (mode change, safety transition, fault) that the two logs do not share;
- which task metrics moved, and what differs between the two ``environment.json`` files, which
  is where a difference between machines usually comes from.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pcle_cli.trial.recorder import UNREPRODUCIBLE_FILES, RunData, read_run

#: At most this many differing leaves of a JSON file are listed (the count is always given).
MAX_LISTED = 25


@dataclass(frozen=True)
class TableDifference:
    """Where one recorded table (``trajectory.csv`` or ``frames.csv``) of run B parts from run A's."""

    file: str
    rows_a: int
    rows_b: int
    #: Index of the first row that differs (or the shorter length, when one table is a prefix
    #: of the other), and its time in run A (``None`` when that row is past A's end).
    first_row: int
    first_t_s: float | None
    #: Rows of the common length that differ in at least one column.
    rows_differing_n: int
    #: Largest ``|b - a|`` of each column that differs over the common rows (``inf`` where one
    #: side is NaN and the other not), largest first.
    max_abs_diff: dict[str, float]


@dataclass(frozen=True)
class RunComparison:
    """The answer of :func:`compare_runs`; ``same`` is the verdict."""

    a: Path
    b: Path
    #: Each file of either run: ``same``, ``different``, ``only in a`` or ``only in b``.
    files: dict[str, str]
    tables: tuple[TableDifference, ...]
    #: Dotted keys of ``summary.json`` whose values differ: ``(a's, b's)``.
    summary: dict[str, tuple[Any, Any]]
    summary_differing_n: int
    #: Dotted keys of ``environment.json`` that differ (``None``: the key is missing on that side).
    environment: dict[str, tuple[Any, Any]]
    environment_differing_n: int
    #: The first event of ``events.jsonl`` that is not the same in both: ``(index, a's, b's)``
    #: (``None`` for a log that ended), or ``None`` when the logs are equal.
    first_event: tuple[int, dict[str, Any] | None, dict[str, Any] | None] | None = None

    @property
    def same(self) -> bool:
        """Every file that a seed and a profile fix is the same bytes, and no run has a file the other lacks."""
        return all(state == "same" for name, state in self.files.items() if name not in UNREPRODUCIBLE_FILES)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of ``pcle compare --json``."""
        return {
            "a": str(self.a), "b": str(self.b), "same": self.same,
            "compared_without": list(UNREPRODUCIBLE_FILES),
            "files": self.files,
            "tables": [{"file": t.file, "rows_a": t.rows_a, "rows_b": t.rows_b, "first_row": t.first_row,
                        "first_t_s": t.first_t_s, "rows_differing_n": t.rows_differing_n,
                        "max_abs_diff": {k: _json_float(v) for k, v in t.max_abs_diff.items()}} for t in self.tables],
            "summary": {k: list(v) for k, v in self.summary.items()},
            "summary_differing_n": self.summary_differing_n,
            "environment": {k: list(v) for k, v in self.environment.items()},
            "environment_differing_n": self.environment_differing_n,
            "first_event": None if self.first_event is None else {
                "index": self.first_event[0], "a": self.first_event[1], "b": self.first_event[2]},
        }


def _json_float(v: float) -> float | str:
    return v if math.isfinite(v) else str(v)  # JSON has no inf


def file_states(files_a: dict[str, Path], files_b: dict[str, Path],
                equal: Callable[[str, bytes, bytes], bool] | None = None) -> dict[str, str]:
    """Each name of either side: ``same``, ``different``, ``only in a`` or ``only in b``.

    Two files are the same when their bytes are, or when ``equal(name, a's bytes, b's bytes)`` says so.
    """
    out: dict[str, str] = {}
    for name in sorted(set(files_a) | set(files_b)):
        if name not in files_b:
            out[name] = "only in a"
        elif name not in files_a:
            out[name] = "only in b"
        else:
            x, y = files_a[name].read_bytes(), files_b[name].read_bytes()
            out[name] = "same" if x == y or (equal is not None and equal(name, x, y)) else "different"
    return out


def _table_difference(name: str, ta: dict[str, np.ndarray], tb: dict[str, np.ndarray]) -> TableDifference | None:
    cols = list(ta)
    n_a, n_b = len(ta[cols[0]]) if cols else 0, len(tb[cols[0]]) if cols else 0
    n = min(n_a, n_b)
    differ = np.zeros(n, dtype=bool)
    worst: dict[str, float] = {}
    for c in cols:
        x, y = ta[c][:n], tb[c][:n]
        # NaN equals NaN here, as "nan" does in the file; a zero's sign does not count (the CSV
        # writes -0.0 as 0, so a table read back holds none)
        d = (x != y) & ~(np.isnan(x) & np.isnan(y))
        if d.any():
            differ |= d
            gap = np.where(np.isnan(x) != np.isnan(y), np.inf, np.abs(y - x))[d]
            worst[c] = float(np.max(gap))
    if not differ.any() and n_a == n_b:
        return None
    first = int(np.argmax(differ)) if differ.any() else n
    t_a = ta.get("t_s")
    first_t = float(t_a[first]) if t_a is not None and first < n_a else None
    ordered = dict(sorted(worst.items(), key=lambda kv: -kv[1]))
    return TableDifference(name, n_a, n_b, first, first_t, int(differ.sum()), ordered)


def _first_event(ea: list[dict[str, Any]], eb: list[dict[str, Any]]) -> tuple[int, Any, Any] | None:
    for i in range(max(len(ea), len(eb))):
        x = ea[i] if i < len(ea) else None
        y = eb[i] if i < len(eb) else None
        if x != y:
            return i, x, y
    return None


def _leaves(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            out.update(_leaves(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: obj}


def json_differences(a: Any, b: Any) -> tuple[dict[str, tuple[Any, Any]], int]:
    """The dotted keys whose leaves differ between JSON values ``a`` and ``b`` (the first
    :data:`MAX_LISTED`, as ``(a's, b's)``, ``None`` for a missing side) and how many there are."""
    la, lb = _leaves(a), _leaves(b)
    keys = [k for k in sorted(set(la) | set(lb)) if la.get(k, _MISSING) != lb.get(k, _MISSING)]
    listed = {k: (la.get(k), lb.get(k)) for k in keys[:MAX_LISTED]}
    return listed, len(keys)


_MISSING = object()


def _environment(path: Path) -> dict[str, Any]:
    """A run's ``environment.json`` (runs made before it existed have none: an empty object)."""
    f = path / "environment.json"
    if not f.is_file():
        return {}
    try:
        return json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def compare_runs(a: str | Path, b: str | Path) -> RunComparison:
    """Compare run directories ``a`` and ``b`` (each must be a complete run; a damaged one is refused).

    Raises
    ------
    RunDirectoryError
        Either folder is not a complete, readable run directory (from :func:`read_run`).
    """
    run_a: RunData = read_run(a)
    run_b: RunData = read_run(b)
    files = file_states({p.name: p for p in run_a.path.iterdir() if p.is_file()},
                        {p.name: p for p in run_b.path.iterdir() if p.is_file()})
    tables = tuple(t for t in (_table_difference("trajectory.csv", run_a.traj, run_b.traj),
                               _table_difference("frames.csv", run_a.frames, run_b.frames)) if t is not None)
    summary, summary_n = json_differences(run_a.summary, run_b.summary)
    env, env_n = json_differences(_environment(run_a.path), _environment(run_b.path))
    return RunComparison(run_a.path, run_b.path, files, tables, summary, summary_n, env, env_n,
                         _first_event(run_a.events, run_b.events))
