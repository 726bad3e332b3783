"""Compare two study folders (``pcle compare`` on what ``pcle study --out`` wrote).

A study is the same with any ``--jobs``, on local processes or a Dask cluster of any size
(docs/determinism.md): every file of its folder but the when-and-where ones
(:data:`~pcle_cli.trial.recorder.UNREPRODUCIBLE_FILES`, at every depth) is the same bytes.
Its records name their run directories and priors under the ``--out`` path as it was given, so
two folders written under different paths are compared with that prefix taken out of them.
:func:`compare_studies` checks that, and for the first run directory that differs says where
it parts (:func:`~pcle_cli.trial.run_compare.compare_runs`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pcle_cli.errors import RunDirectoryError
from pcle_cli.studies.study import MANIFEST
from pcle_cli.trial.recorder import UNREPRODUCIBLE_FILES
from pcle_cli.trial.run_compare import RunComparison, compare_runs, file_states, json_differences


@dataclass(frozen=True)
class StudyComparison:
    """Two study folders (``pcle study --out``) held against each other, file by file."""

    a: Path
    b: Path
    #: Relative path of each file that is not the same in both (``different``, ``only in a``,
    #: ``only in b``); the when-and-where files are left out at every depth.
    files: dict[str, str]
    files_n: int
    #: The first run directory (in path order) that differs, compared in full; ``None`` when
    #: every run directory is the same.
    first_run: RunComparison | None
    #: Dotted keys of ``study.json`` whose values differ (its ``timing``, if any, left out).
    study: dict[str, tuple[Any, Any]]
    study_differing_n: int

    @property
    def same(self) -> bool:
        """Every file but the when-and-where ones is the same bytes in both folders."""
        return not self.files

    def to_json(self) -> dict[str, Any]:
        """The JSON object of ``pcle compare --json`` for two study folders."""
        return {"kind": "study", "a": str(self.a), "b": str(self.b), "same": self.same,
                "compared_without": list(UNREPRODUCIBLE_FILES), "files_n": self.files_n, "files": self.files,
                "first_run": None if self.first_run is None else self.first_run.to_json(),
                "study": {k: list(v) for k, v in self.study.items()}, "study_differing_n": self.study_differing_n}


def is_study_folder(path: Path) -> bool:
    """A folder that ``pcle study`` wrote (it holds the study's manifest)."""
    return (Path(path) / MANIFEST).is_file()


def _out_prefix(root: Path) -> str:
    """The ``--out`` path a study was written under, as its records spell it (``""`` if none says).

    A record ``u00/teleop.trial.json`` names its run directory ``<out>/u00/teleop``, with ``<out>``
    as it was given (relative or absolute); the prefix is that ``<out>/``.
    """
    for rec in sorted(root.glob("*/*.trial.json")):
        try:
            run_dir = json.loads(rec.read_text(encoding="utf-8")).get("run_dir")
        except (OSError, ValueError, AttributeError):
            continue
        rel = rec.relative_to(root).as_posix()[: -len(".trial.json")]
        if isinstance(run_dir, str) and run_dir.replace("\\", "/").endswith(rel):
            return run_dir[: len(run_dir) - len(rel)]
    return ""


def _same_but_location(x: bytes, y: bytes, prefix_x: str, prefix_y: str) -> bool:
    """Two records that differ only in the ``--out`` prefix of the paths they hold."""
    if not (prefix_x or prefix_y):
        return False
    enc_x, enc_y = json.dumps(prefix_x)[1:-1].encode(), json.dumps(prefix_y)[1:-1].encode()
    return x.replace(enc_x, b"<out>/") == y.replace(enc_y, b"<out>/")


def compare_studies(a: str | Path, b: str | Path) -> StudyComparison:
    """Compare two study folders: every file (but timing.json and environment.json) and their manifests."""
    a, b = Path(a), Path(b)
    manifests = []  # read first: a damaged manifest is refused before the files are read
    for root in (a, b):
        try:
            doc = json.loads((root / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise RunDirectoryError(f"{root / MANIFEST}: cannot read it ({exc}); the study folder is damaged") from None
        manifests.append({k: v for k, v in doc.items() if k != "timing"} if isinstance(doc, dict) else doc)

    def tree(root: Path) -> dict[str, Path]:
        return {p.relative_to(root).as_posix(): p for p in sorted(root.rglob("*"))
                if p.is_file() and p.name not in UNREPRODUCIBLE_FILES}

    ta, tb = tree(a), tree(b)
    prefix_a, prefix_b = _out_prefix(a), _out_prefix(b)
    states = file_states(ta, tb, lambda name, x, y: name.endswith(".json")
                         and _same_but_location(x, y, prefix_a, prefix_b))
    files = {name: state for name, state in states.items() if state != "same"}
    first_run = None
    for name in files:
        run_a, run_b = (a / name).parent, (b / name).parent
        if (run_a / "COMPLETE").is_file() and (run_b / "COMPLETE").is_file():
            first_run = compare_runs(run_a, run_b)
            break
    study, study_n = json_differences(*manifests)
    return StudyComparison(a, b, files, len(states), first_run, study, study_n)
