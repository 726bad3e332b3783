"""The run directory (DESIGN §7): record a trial, write it atomically, read it back.

Layout of a run directory::

    profile.yaml      resolved profile of the run
    meta.json         framework, seed, axial variant, prior, registration time, done flag
    trajectory.csv    control-rate rows: time, joints, tip pose, commands, clearance truth, focus state
    frames.csv        imaging-rate rows: frame index, time, CR, intensity, CPBD, MBM, clearance truth
    frames.npz        sampled processed frames (uint8) with their indices and times
    events.jsonl      one JSON object per event (mode changes, faults, watchdogs)
    summary.json      task metrics (deterministic: same seed and profile, same bytes)
    timing.json       wall-clock figures (real-time factor, deadline misses): not deterministic
    environment.json  where the run was made (Python, packages, CPU, SIMD and BLAS targets, zlib):
                      what the other files' bytes depend on, not part of them (docs/determinism.md)
    path3d.png, cr.png, clearance.png
    COMPLETE          written last; a directory without it is not a finished run
"""

from __future__ import annotations

import json
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pcle_cli.atomic import atomic_dir, is_complete
from pcle_cli.environment import environment
from pcle_cli.errors import PcleInputError, RunDirectoryError
from pcle_cli.profile import Profile, build_profile, load_yaml, profile_yaml

#: The files of a run directory that say when and where it was made, not what it is: the only ones
#: that two runs of the same seed and profile on the same software may hold different bytes in.
UNREPRODUCIBLE_FILES: tuple[str, ...] = ("timing.json", "environment.json")

#: Codes of the axial modes in trajectory.csv's ``axial_mode`` column.
AXIAL_MODES: tuple[str, ...] = ("operator", "gradient", "explore", "repeat", "hold", "model", "guard", "none")

TRAJ_COLUMNS: tuple[str, ...] = (
    "t_s", "q0", "q1", "q2", "q3", "q4", "tip_x_m", "tip_y_m", "tip_z_m",
    "axis_x", "axis_y", "axis_z", "xd_vx_m_s", "xd_vy_m_s", "xd_vz_m_s",
    "qd0", "qd1", "qd2", "qd3", "qd4", "clearance_m", "axial_mode", "safety_state",
)
FRAME_COLUMNS: tuple[str, ...] = ("frame_index", "t_s", "cr", "intensity", "cpbd", "mbm", "clearance_m",
                                   "tip_x_m", "tip_y_m", "tip_z_m")


def _json_dumps(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n"


def csv_text_reference(columns: tuple[str, ...], rows: np.ndarray) -> str:
    """CSV text of float rows, each value as :func:`_fmt` writes it, built in whole-array steps.

    The reference of the compiled writer the recorder uses
    (:func:`pcle_cli.trial.csv_kernels.csv_text`, the same text about ten times faster: issue 15,
    seventeenth round; ``tests/test_csv_text.py`` holds the two equal).

    One ``repr`` of a whole list gives every float's shortest round-trip text in C (what
    ``repr(float)`` gives one by one); integer values below 1e15 are written as integers. A value
    with the same bits as the one above it in its column (a joint at rest, a held mode: about half
    of a trajectory's values) takes that value's text instead of being written again: CPython's
    float ``repr`` (about 0.4 us a value) is what the text costs (issue 15, thirteenth round).
    """
    rows = np.asarray(rows, dtype=float).reshape(-1, len(columns))
    head = ",".join(columns) + "\n"
    if rows.size == 0:
        return head
    n, k = rows.shape
    with np.errstate(invalid="ignore"):
        is_int = (np.isfinite(rows) & (rows == np.floor(rows)) & (np.abs(rows) < 1e15)).ravel()
    bits = np.ascontiguousarray(rows).view(np.int64)  # bits, not values: -0.0 and 0.0, NaNs
    new = np.ones((n, k), dtype=bool)
    np.not_equal(bits[1:], bits[:-1], out=new[1:])
    flat, fresh = rows.ravel(), new.ravel()
    text = np.empty(n * k, dtype=object)
    floats, ints = fresh & ~is_int, fresh & is_int
    if floats.any():
        text[floats] = repr(flat[floats].tolist())[1:-1].split(", ")
    if ints.any():
        text[ints] = repr(flat[ints].astype(np.int64).tolist())[1:-1].split(", ")
    # a repeated value: the text of the last fresh one in its column (row 0 is always fresh)
    src = np.where(new, np.arange(n)[:, None], 0)
    np.maximum.accumulate(src, axis=0, out=src)
    out = text[(src * k + np.arange(k)).ravel()].tolist()
    return head + "\n".join([",".join(out[i:i + k]) for i in range(0, len(out), k)]) + "\n"


def _fmt(v: float) -> str:
    if v != v:  # NaN
        return "nan"
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))
    return repr(float(v))  # shortest exact round trip: report recomputes the same metrics


@dataclass
class Recorder:
    """Accumulates a trial in memory; :meth:`write` makes the run directory atomically."""

    profile: Profile
    meta: dict[str, Any]
    traj: list[list[float]] = field(default_factory=list)
    frames: list[list[float]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    sampled_frames: list[np.ndarray] = field(default_factory=list)
    sampled_index: list[int] = field(default_factory=list)
    sampled_t_s: list[float] = field(default_factory=list)
    #: Quality scores still to fill into ``frames`` rows (a :class:`~pcle_cli.trial.frame_pipeline.QualityBatch`;
    #: its ``score()`` runs before the frame table is read or written).
    quality: Any = None
    _tables: tuple[tuple[int, int], np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False)

    def settle_quality(self) -> None:
        """Fill the CPBD and MBM of the frame rows still waiting for them (see :attr:`quality`)."""
        if self.quality is not None:
            self.quality.score()

    def event(self, t_s: float, kind: str, **details: Any) -> None:
        """Log an event (mode change, fault, watchdog) with its time."""
        self.events.append({"t_s": round(float(t_s), 6), "kind": kind, **details})

    def sample_frame(self, index: int, t_s: float, frame: np.ndarray) -> None:
        """Keep a processed frame (stored as uint8)."""
        self.sampled_frames.append(np.clip(frame * 255.0 + 0.5, 0, 255).astype(np.uint8))
        self.sampled_index.append(int(index))
        self.sampled_t_s.append(float(t_s))

    def tables(self) -> tuple[np.ndarray, np.ndarray]:
        """The trajectory and frame rows as float arrays, ``(rows, columns)``, quality scores filled.

        The rows are final once recorded (the quality scores, the one thing filled in later, are
        settled first), so the arrays are made once per row count: a finished trial's metrics,
        files and diagnostics read the same arrays instead of converting the lists three times
        (about 45 ms each for a 180 s trajectory, issue 15, seventeenth round).
        """
        self.settle_quality()
        key = (len(self.traj), len(self.frames))
        if self._tables is None or self._tables[0] != key:
            traj = np.asarray(self.traj, dtype=float).reshape(-1, len(TRAJ_COLUMNS))
            frames = np.asarray(self.frames, dtype=float).reshape(-1, len(FRAME_COLUMNS))
            traj.flags.writeable = frames.flags.writeable = False  # shared by every reader
            self._tables = (key, traj, frames)
        return self._tables[1], self._tables[2]

    def columns(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """The recorded trajectory and frame table as column arrays (as :func:`read_run` gives them)."""
        traj, frames = self.tables()
        return _columns(traj, TRAJ_COLUMNS), _columns(frames, FRAME_COLUMNS)

    def write(self, run_dir: Path, summary: dict[str, Any], timing: dict[str, Any],
              plots: Any | None = None) -> Path:
        """Write every file of the run directory; nothing is left half-written."""
        self.settle_quality()
        with atomic_dir(run_dir) as tmp:
            (tmp / "profile.yaml").write_text(profile_yaml(self.profile), encoding="utf-8")
            (tmp / "meta.json").write_text(_json_dumps(self.meta), encoding="utf-8")
            from pcle_cli.trial.csv_kernels import csv_text  # numba: imported when a run is written

            traj, frames = self.tables()
            (tmp / "trajectory.csv").write_text(csv_text(TRAJ_COLUMNS, traj), encoding="utf-8")
            (tmp / "frames.csv").write_text(csv_text(FRAME_COLUMNS, frames), encoding="utf-8")
            stack = np.stack(self.sampled_frames) if self.sampled_frames else np.zeros((0, 1, 1), np.uint8)
            write_npz(tmp / "frames.npz", {"frames": stack, "index": np.asarray(self.sampled_index, dtype=np.int64),
                                           "t_s": np.asarray(self.sampled_t_s, dtype=float)})
            (tmp / "events.jsonl").write_text("".join(json.dumps(e, sort_keys=True) + "\n" for e in self.events), encoding="utf-8")
            (tmp / "summary.json").write_text(_json_dumps(summary), encoding="utf-8")
            (tmp / "timing.json").write_text(_json_dumps(timing), encoding="utf-8")
            (tmp / "environment.json").write_text(_json_dumps(environment()), encoding="utf-8")
            if plots is not None:
                plots(tmp, *self.columns())
        return Path(run_dir)


@dataclass(frozen=True)
class RunData:
    """A run directory read back."""

    path: Path
    profile: Profile
    meta: dict[str, Any]
    traj: dict[str, np.ndarray]
    frames: dict[str, np.ndarray]
    events: list[dict[str, Any]]
    summary: dict[str, Any]


#: Arrays up to this many bytes go into a classic zip entry; larger ones need ZIP64 headers
#: (zipfile refuses sizes past 2**31 - 1 without them; the margin covers the .npy header).
NPZ_CLASSIC_MAX_BYTES = 2**31 - 1 - 2**16


#: zlib level of frames.npz's entries, or ``None`` to store them (assumption, issue 15, seventeenth
#: round). The sampled frames are fibre-bundle noise: deflate at level 1 shrank a 207-frame stack
#: (6.78 MB) to 3.84 MB in 168 ms on the 2-core machine (level 6: 3.48 MB in 406 ms), some 8.6 CPU s
#: over a 14-user study's 56 files. Stored, a study's files hold 345 MB instead of 196 MB, cost a
#: CRC (4 ms for that stack), and their bytes no longer depend on the zlib build (zlib and zlib-ng
#: deflate the same data to different bytes; docs/determinism.md). Level 1 from the thirteenth
#: round, numpy's 6 before it.
NPZ_DEFLATE_LEVEL: int | None = None


def write_npz(path: Path, arrays: dict[str, np.ndarray], deflate_level: int | None = NPZ_DEFLATE_LEVEL) -> None:
    """Write ``arrays`` as an ``.npz`` (what ``numpy.load`` reads) whose bytes depend on the data only.

    ``numpy.savez_compressed`` forces ZIP64 headers on every entry, and CPython's ``zipfile``
    wrote those differently between patch releases: a run's ``frames.npz`` from Python 3.11.2
    and 3.11.7 held the same arrays with different headers (issue 15, ninth round). Here each
    entry is a classic zip entry (ZIP64 only past :data:`NPZ_CLASSIC_MAX_BYTES`), dated
    1980-01-01 like numpy's, made on "Unix" whatever the OS, and stored (``deflate_level``
    ``None``, the default: :data:`NPZ_DEFLATE_LEVEL`) or deflated at ``deflate_level``.
    """
    method = zipfile.ZIP_STORED if deflate_level is None else zipfile.ZIP_DEFLATED
    with zipfile.ZipFile(path, "w", compression=method) as zf:
        for name, value in arrays.items():
            arr = np.asanyarray(value)
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = method
            if deflate_level is not None:
                # a ZipInfo given to open() keeps its own level (public as compress_level from CPython 3.13)
                if hasattr(zipfile.ZipInfo, "compress_level"):
                    info.compress_level = deflate_level  # type: ignore[attr-defined]
                else:
                    info._compresslevel = deflate_level  # type: ignore[attr-defined]
            info.create_system = 3  # "Unix" on every OS (zipfile's default is 0 on Windows)
            info.external_attr = 0o100644 << 16  # a regular file, rw-r--r--
            with zf.open(info, "w", force_zip64=arr.nbytes > NPZ_CLASSIC_MAX_BYTES) as f:
                np.lib.format.write_array(f, arr, allow_pickle=False)


def _columns(rows: Any, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    arr = np.asarray(rows, dtype=float).reshape(-1, len(columns))
    return {c: arr[:, i] for i, c in enumerate(columns)}


def _damaged(path: Path, what: str) -> RunDirectoryError:
    return RunDirectoryError(f"{path}: {what}; the run directory is damaged (re-run 'pcle run')")


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise _damaged(path, "missing")
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise _damaged(path, f"cannot read it ({getattr(exc, 'strerror', None) or exc})") from None


def _read_csv(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Read a CSV written by :class:`Recorder`; a damaged file is refused naming the file and the line."""
    text = _read_text(path)
    if not text:
        raise _damaged(path, "empty file (line 1: no header)")
    lines = text.split("\n")
    if lines[-1]:  # every row the recorder writes ends with a newline
        raise _damaged(path, f"line {len(lines)} is cut (the file ends mid-line)")
    lines.pop()
    if tuple(lines[0].split(",")) != columns:
        raise PcleInputError(f"{path}: line 1: unexpected columns; was it written by this pcle version?")
    n = len(columns)
    fast = _parsed_rows(lines, n)
    if fast is not None:
        return _columns(fast, columns)
    rows = []
    for i, line in enumerate(lines[1:], start=2):
        fields = line.split(",")
        if len(fields) != n:
            raise _damaged(path, f"line {i} has {len(fields)} values, expected {n}")
        try:
            rows.append([float(v) for v in fields])
        except ValueError:
            bad = next(v for v in fields if not _is_number(v))
            raise _damaged(path, f"line {i}: {bad!r} is not a number") from None
    return _columns(rows, columns)


def _parsed_rows(lines: list[str], n: int) -> np.ndarray | None:
    """The body of a well-formed CSV as a ``(rows, n)`` float array in one C pass, else ``None``.

    NumPy's reader rounds every decimal exactly as ``float()`` does, so the values are the same
    bits as the line-by-line path's (tests/test_damaged_input.py). Anything it might read where
    ``float()`` would not (a blank line it skips, a short row) or cannot read returns ``None``,
    and the caller's line-by-line path names the damaged line.
    """
    body = lines[1:]
    if not body:
        return np.zeros((0, n))
    try:
        with warnings.catch_warnings():  # "input contained no data" (blank lines only): refused below
            warnings.simplefilter("ignore", UserWarning)
            arr = np.loadtxt(body, delimiter=",", comments=None, dtype=float, ndmin=2)
    except ValueError:
        return None
    if arr.shape != (len(body), n):
        return None
    return arr


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_json(path: Path) -> Any:
    try:
        return json.loads(_read_text(path))
    except ValueError as exc:
        line = getattr(exc, "lineno", None)
        raise _damaged(path, f"not valid JSON{f' (line {line})' if line else ''}") from None


def _read_events(path: Path) -> list[dict[str, Any]]:
    events = []
    for i, line in enumerate(_read_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        try:
            events.append(json.loads(line))
        except ValueError:
            raise _damaged(path, f"line {i} is not a JSON object (cut?)") from None
    return events


def _check_complete(path: Path, profile: Profile, summary: dict[str, Any], traj: dict[str, np.ndarray],
                    frames: dict[str, np.ndarray]) -> None:
    """Refuse a CSV cut at a line boundary: its rows must reach the end of the run that summary.json records.

    The trajectory has one row per control tick; the frames table one per frame that arrived,
    numbered without gaps (an injected image stall, listed in summary.json, delivers none).
    """
    lp = profile.loop
    sim_time_s = summary.get("sim_time_s")
    if not isinstance(sim_time_s, (int, float)):
        raise _damaged(path / "summary.json", "no sim_time_s")
    end_tick = int(round(float(sim_time_s) * lp.physics_hz))
    every = lp.physics_hz // lp.control_hz
    want = -(-end_tick // every)
    got = traj["t_s"].size
    if got != want:
        last = f"the last at t = {traj['t_s'][-1]:.6g} s" if got else "none"
        raise _damaged(path / "trajectory.csv", f"{got} rows after the header ({last}), but the run lasted "
                       f"{float(sim_time_s):g} s, i.e. {want} control ticks: the file is cut after line {got + 1}")
    idx = frames["frame_index"]
    if idx.size:
        gaps = np.flatnonzero(idx != np.arange(idx.size))
        if gaps.size:
            k = int(gaps[0])
            raise _damaged(path / "frames.csv", f"line {k + 2}: frame {idx[k]:.0f} where frame {k} was due")
    every_img = lp.physics_hz // lp.imaging_hz
    stalls = [(float(f["t_s"]), float(f["t_s"]) + float(f["duration_s"])) for f in summary.get("faults") or []
              if f.get("kind") == "image-stall"]
    last_due = None
    for tick in range(-(-end_tick // every_img) - 1, -1, -1):
        t = tick * every_img / lp.physics_hz
        if not any(a - 1e-6 <= t < b + 1e-6 for a, b in stalls):  # ambiguous ticks count as stalled
            last_due = t
            break
    last = float(frames["t_s"][-1]) if idx.size else None
    if last_due is not None and (last is None or last < last_due - 1e-9):
        shown = "no frames" if last is None else f"its last frame at t = {last:.6g} s"
        raise _damaged(path / "frames.csv", f"{shown}, but a frame was due at t = {last_due:.6g} s: the file is "
                       f"cut after line {idx.size + 1}")


def read_run(run_dir: str | Path) -> RunData:
    """Read a finished run directory; refuse unfinished, foreign or damaged folders with one line.

    A damaged file (cut mid-line or at a line boundary, empty, not JSON) raises
    :class:`~pcle_cli.errors.RunDirectoryError` naming the file and the line.
    """
    path = Path(run_dir)
    if path.is_file():
        raise RunDirectoryError(f"{str(path)!r} is a file, not a run directory; give the folder that 'pcle run' wrote")
    if not path.is_dir():
        raise RunDirectoryError(f"run directory {str(path)!r} not found; give a folder written by 'pcle run'")
    if not is_complete(path):
        raise RunDirectoryError(f"{path} is not a complete run directory (no COMPLETE marker); re-run 'pcle run'")
    try:
        raw_profile = load_yaml(_read_text(path / "profile.yaml"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise _damaged(path / "profile.yaml", f"not valid YAML{f' (line {mark.line + 1})' if mark else ''}") from None
    if not isinstance(raw_profile, dict):
        raise _damaged(path / "profile.yaml", "not a profile mapping")
    profile = build_profile(raw_profile)
    meta = _read_json(path / "meta.json")
    summary = _read_json(path / "summary.json")
    if not isinstance(summary, dict):
        raise _damaged(path / "summary.json", "not a JSON object")
    events = _read_events(path / "events.jsonl")
    traj = _read_csv(path / "trajectory.csv", TRAJ_COLUMNS)
    frames = _read_csv(path / "frames.csv", FRAME_COLUMNS)
    _check_complete(path, profile, summary, traj, frames)
    return RunData(path, profile, meta, traj, frames, events, summary)
