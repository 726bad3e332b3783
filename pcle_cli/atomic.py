"""Atomic writes and the output-path rule: a file or a run directory is either complete or absent.

Files are written to a temporary sibling and moved into place with ``os.replace``.
Directories are built under a hidden temporary name and renamed when complete; a
``COMPLETE`` marker inside tells readers that the directory was finished.

**The output-path rule** (one rule for every command that writes, checked before any work
starts, so that a long simulation is never lost to a bad ``--out``):

- an output *folder* (``run``, ``study``, ``experiment``, ``sweep``) that does not exist is made
  (with its parents); an existing **empty** folder is used; a **non-empty** one is refused with a
  hint, unless ``--force``; ``--force`` replaces only a folder that pcle wrote, and deletes the
  old contents only once the new result is complete (until then they are kept under a hidden
  name, and put back if the new work fails or is interrupted);
- an output *file* (``register --out/--plot``, ``score --plot``) needs an existing folder and is
  replaced atomically when it exists;
- a path that is a file where a folder is wanted (or a folder where a file is wanted), a path
  under a file (``file.png/sub``) and a place that cannot be written are refused.

:func:`check_output_dir` and :func:`check_output_file` apply it.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType

from pcle_cli.errors import OutputPathError

COMPLETE_MARKER = "COMPLETE"

#: Names that mark a folder as written by pcle (``--force`` replaces only such folders).
PCLE_OUTPUT_NAMES: frozenset[str] = frozenset({COMPLETE_MARKER, "study.json", "experiment.json", "sweep.csv",
                                                "sensitivity.json"})
#: How deep :func:`looks_like_pcle_output` looks for those names (a study: study/u00/teleop/COMPLETE).
_PCLE_OUTPUT_DEPTH = 3


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (temp file in the same folder, then rename)."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes 0600; the result is an ordinary readable file
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def replace_file_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary sibling that ends in ``path``'s suffix, then move it onto ``path``.

    For writers that pick the format from the file name (matplotlib's ``savefig``).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def unique_dir(parent: str | Path, stem: str) -> Path:
    """``parent/stem``, or ``parent/stem-2``, ``-3``... if taken."""
    parent = Path(parent)
    cand = parent / stem
    k = 2
    while cand.exists():
        cand = parent / f"{stem}-{k}"
        k += 1
    return cand


def _is_empty_dir(path: Path) -> bool:
    try:
        return path.is_dir() and not any(path.iterdir())
    except OSError:
        return False


@contextmanager
def atomic_dir(final: str | Path) -> Iterator[Path]:
    """Yield a temporary directory that becomes ``final`` only if the block completes.

    ``final`` may be absent or an empty folder. On any exception (or a kill) the partial
    directory is removed or left under a hidden ``.tmp-`` name without a ``COMPLETE`` marker,
    so it is never taken for a finished run. If something else filled ``final`` meanwhile, the
    finished directory is kept beside it (``final-2``...) and :class:`OutputPathError` says where.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{final.name}-", dir=final.parent))
    try:
        yield tmp
        (tmp / COMPLETE_MARKER).write_text("ok\n", encoding="utf-8")
        if final.exists() and not _is_empty_dir(final):
            kept = unique_dir(final.parent, final.name)
            os.replace(tmp, kept)
            raise OutputPathError(f"{final} was filled by something else while pcle worked; the result was "
                                  f"written to {kept} instead")
        os.replace(tmp, final)  # onto an empty folder, too (POSIX rename)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def is_complete(run_dir: str | Path) -> bool:
    """True when ``run_dir`` was finished by :func:`atomic_dir` (and renamed into place).

    A hidden ``.tmp-`` directory is never complete, even with its marker: the process may have
    been killed between writing the marker and the final rename.
    """
    path = Path(run_dir)
    return not path.resolve().name.startswith(".tmp-") and (path / COMPLETE_MARKER).is_file()


# --------------------------------------------------------------------------- the output-path rule


def looks_like_pcle_output(folder: Path) -> bool:
    """True when ``folder`` holds something pcle writes (a run directory, a study, an experiment, a sweep)."""
    def _walk(d: Path, depth: int) -> bool:
        try:
            entries = list(d.iterdir())
        except OSError:
            return False
        for e in entries:
            if e.name in PCLE_OUTPUT_NAMES or e.name.endswith(".trial.json") or e.name.startswith(".tmp-"):
                return True
        return depth > 0 and any(_walk(e, depth - 1) for e in entries if e.is_dir() and not e.is_symlink())

    return _walk(folder, _PCLE_OUTPUT_DEPTH)


def _nearest_existing(path: Path) -> Path:
    for cand in (path, *path.parents):
        if cand.exists() or cand.is_symlink():
            return cand
    return Path(".")


def _refuse_under_file(path: Path, option: str) -> Path:
    """The nearest existing ancestor of ``path`` (itself excluded); refused when it is not a folder."""
    anc = _nearest_existing(path.parent) if str(path.parent) else Path(".")
    if not anc.is_dir():
        raise OutputPathError(f"{option} {str(path)!r}: {str(anc)!r} is a file, not a folder; give a path in a folder")
    return anc


def _probe_writable(folder: Path, path: Path, option: str) -> None:
    """Refuse ``path`` unless a file can be made in ``folder`` (permissions, read-only mounts: root included)."""
    try:
        probe = tempfile.mkdtemp(prefix=".pcle-probe-", dir=folder)
    except OSError as exc:
        raise OutputPathError(f"{option} {str(path)!r}: cannot write in {str(folder)!r} ({exc.strerror}); "
                              "choose a writable place") from None
    os.rmdir(probe)


class OutputDir:
    """An output folder that passed :func:`check_output_dir`; a context manager around the work that fills it.

    Entering moves the old contents of a ``--force``-replaced folder aside (hidden sibling); a clean
    exit deletes them; an exception (an interruption included) removes the partial new output and
    puts them back. :meth:`kept` describes what is on disk after a failure, for the one-line message.
    """

    def __init__(self, path: Path, replaces: bool) -> None:
        self.path = path
        self.replaces = replaces
        self.existed = path.is_dir()
        self._backup: Path | None = None
        self._restored = False

    def __enter__(self) -> Path:
        if self.replaces:
            backup = Path(tempfile.mkdtemp(prefix=f".old-{self.path.name}-", dir=self.path.parent))
            os.replace(self.path, backup / "contents")
            self._backup = backup
        return self.path

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> bool:
        backup, self._backup = self._backup, None
        if exc_type is None:
            if backup is not None:
                shutil.rmtree(backup, ignore_errors=True)
            return False
        if backup is not None:  # the new work failed: the old contents go back where they were
            if self.path.exists():
                shutil.rmtree(self.path, ignore_errors=True)
            os.replace(backup / "contents", self.path)
            os.rmdir(backup)
            self._restored = True
        elif not self.existed and _is_empty_dir(self.path):
            os.rmdir(self.path)  # made for this work and still empty
        return False

    def kept(self) -> str:
        """What a failed or interrupted work left at :attr:`path` (after :meth:`__exit__`)."""
        if self._restored:
            return f"{self.path} was left as it was"
        runs = sorted(p.parent for p in self.path.rglob(COMPLETE_MARKER)) if self.path.is_dir() else []
        runs = [r for r in runs if is_complete(r)]
        if not runs:
            return "nothing written"
        if runs == [self.path]:
            return f"{self.path} is complete"
        return f"{len(runs)} complete run director{'y' if len(runs) == 1 else 'ies'} kept in {self.path}"


def check_output_dir(path: str | Path, *, force: bool = False, option: str = "--out") -> OutputDir:
    """Apply the output-folder rule (module docstring) to ``path`` before any work; raise :class:`OutputPathError`.

    Returns the :class:`OutputDir` to wrap the work in (``with check_output_dir(out) as folder: ...``).
    """
    p = Path(path)
    anc = _refuse_under_file(p, option)
    replaces = False
    if p.exists() or p.is_symlink():
        if not p.is_dir():
            raise OutputPathError(f"{option} {str(p)!r} is a file; give a folder (new or empty)")
        if any(p.iterdir()):
            if not force:
                raise OutputPathError(f"{option} {str(p)!r} is a folder that is not empty; choose a new or empty "
                                      "folder, or add --force to replace it")
            here = Path.cwd().resolve()
            target = p.resolve()
            if target == here or target in here.parents:
                raise OutputPathError(f"{option} {str(p)!r}: --force would replace the current folder or one "
                                      "above it; choose another --out")
            if not looks_like_pcle_output(p):
                raise OutputPathError(f"{option} {str(p)!r} holds files pcle did not write; --force replaces only "
                                      "pcle's own outputs: choose another --out, or empty it yourself")
            replaces = True
        _probe_writable(p, p, option)
        anc = p.parent if str(p.parent) else Path(".")
    _probe_writable(anc, p, option)
    return OutputDir(p, replaces)


def check_output_file(path: str | Path, *, option: str, suffixes: tuple[str, ...] | None = None,
                      what: str = "file") -> Path:
    """Apply the output-file rule (module docstring) to ``path`` before any work; raise :class:`OutputPathError`.

    ``suffixes`` (lower case, with the dot) are the accepted file types, when they matter.
    """
    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        got = f"{p.suffix!r}" if p.suffix else "no suffix"
        raise OutputPathError(f"{option} {str(p)!r}: {got}; give a {what} name ending in {', '.join(suffixes)}")
    _refuse_under_file(p, option)
    if p.is_dir():
        raise OutputPathError(f"{option} {str(p)!r} is a folder; give a {what} name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise OutputPathError(f"{option} {str(p)!r}: folder {str(parent)!r} does not exist; create it first")
    _probe_writable(parent, p, option)
    return p
