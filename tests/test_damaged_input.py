"""Damaged or unusual input (issue 13): one line naming the file (and the line), exit 2, no warnings first.

Run directories cut mid-line, cut at a line boundary or emptied; an image file given to
``pcle report``; compressed TIFFs (LZW, Deflate, PackBits, written here with tifffile) that
``pcle score`` must read; truncated TIFF and PNG files.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import tifffile
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from pcle_cli.cli import app

from cli_support import one_error_line


def _invoke(*args: str) -> Any:
    return CliRunner().invoke(app, list(args))


@pytest.fixture(scope="module")
def good_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("good") / "run"
    res = _invoke("run", "-f", "teleop", "--duration", "0.4", "--set", "task.side_mm=0.5", "--seed", "0",
                  "--out", str(out), "--json")
    assert res.exit_code == 0, (res.stdout, res.stderr)
    return out


def _copy(good_run: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "damaged"
    shutil.copytree(good_run, dst)
    return dst


def test_good_run_reports(good_run: Path) -> None:
    res = _invoke("report", str(good_run), "--json")
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["matches_summary"] is True


@pytest.mark.parametrize("name", ("trajectory.csv", "frames.csv"))
def test_cut_mid_line(good_run: Path, tmp_path: Path, name: str) -> None:
    run = _copy(good_run, tmp_path)
    text = (run / name).read_text()
    lines = text.splitlines()
    cut = len("\n".join(lines[:-3])) + 1 + len(lines[-3]) // 2  # half of the third line from the end
    (run / name).write_text(text[:cut])
    line = one_error_line(_invoke("report", str(run)))
    assert name in line and f"line {len(lines) - 2}" in line, line


@pytest.mark.parametrize("name", ("trajectory.csv", "frames.csv"))
def test_cut_at_a_line_boundary(good_run: Path, tmp_path: Path, name: str) -> None:
    run = _copy(good_run, tmp_path)
    lines = (run / name).read_text().splitlines(keepends=True)
    (run / name).write_text("".join(lines[:-5]))
    line = one_error_line(_invoke("report", str(run)))
    assert name in line and "cut after line" in line, line


@pytest.mark.parametrize("name", ("trajectory.csv", "frames.csv"))
def test_empty_file(good_run: Path, tmp_path: Path, name: str) -> None:
    run = _copy(good_run, tmp_path)
    (run / name).write_text("")
    line = one_error_line(_invoke("report", str(run)))
    assert name in line and "empty" in line and "line 1" in line, line


def test_a_value_that_is_not_a_number(good_run: Path, tmp_path: Path) -> None:
    run = _copy(good_run, tmp_path)
    lines = (run / "trajectory.csv").read_text().splitlines(keepends=True)
    lines[3] = "x" + lines[3][1:]
    (run / "trajectory.csv").write_text("".join(lines))
    line = one_error_line(_invoke("report", str(run)))
    assert "trajectory.csv" in line and "line 4" in line and "not a number" in line, line


def test_report_on_an_image_file(tmp_path: Path) -> None:
    png = tmp_path / "good.png"
    cv2.imwrite(str(png), np.zeros((8, 8), np.uint8))
    line = one_error_line(_invoke("report", str(png)))
    assert "good.png" in line and "not a run directory" in line and "not found" not in line, line


# ---------------------------------------------------------------------- images


def _texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (64, 64)), (0, 0), 1.5)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("compression", ("lzw", "zlib", "packbits"))
def test_compressed_tiff_reads_as_the_raw_one(tmp_path: Path, compression: str) -> None:
    img = _texture()
    raw, packed = tmp_path / "raw.tif", tmp_path / f"{compression}.tif"
    tifffile.imwrite(raw, img)
    tifffile.imwrite(packed, img, compression=compression)
    assert tifffile.TiffFile(packed).pages[0].compression != tifffile.TiffFile(raw).pages[0].compression
    a, b = (_invoke("score", str(p), "-m", "cr,mbm", "--json") for p in (raw, packed))
    assert a.exit_code == 0 and b.exit_code == 0, (a.stderr, b.stderr)
    assert json.loads(a.stdout)["files"][0]["metrics"] == json.loads(b.stdout)["files"][0]["metrics"]


def test_compressed_tiff_stack(tmp_path: Path) -> None:
    stack = np.stack([_texture(s) for s in range(3)])
    path = tmp_path / "stack.tif"
    tifffile.imwrite(path, stack, compression="lzw", photometric="minisblack")
    res = _invoke("score", str(path), "--json")
    assert res.exit_code == 0, res.stderr
    assert len(json.loads(res.stdout)["files"][0]["frames"]) == 3


def _truncate(path: Path, keep: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


@pytest.mark.parametrize("keep", (0.05, 0.5))
@pytest.mark.parametrize("kind", ("tif", "tif-lzw", "png"))
def test_truncated_image_is_one_pcle_line(capfd: pytest.CaptureFixture[str], tmp_path: Path, kind: str,
                                          keep: float) -> None:
    path = tmp_path / f"cut.{kind.split('-')[0]}"
    img = _texture()
    if kind == "png":
        cv2.imwrite(str(path), img)
    else:
        tifffile.imwrite(path, img, compression="lzw" if kind.endswith("lzw") else None)
    _truncate(path, keep)
    capfd.readouterr()
    line = one_error_line(_invoke("score", str(path)))
    assert str(path) in line, line
    why = line.split(str(path), 1)[1]  # tmp_path holds the test's name
    assert "truncated or damaged" in why and "shape (0,)" not in why, line
    native = capfd.readouterr()  # what libpng / tifffile print past Python's sys.stderr
    assert native.err.strip() == "" and native.out.strip() == "", native


@pytest.mark.parametrize("shape", [(3, 5), (64, 64), (512, 512)])
def test_score_mbm_without_edges_is_the_same_at_every_size(tmp_path: Path, shape: tuple[int, int]) -> None:
    path = tmp_path / "flat.png"
    cv2.imwrite(str(path), np.zeros(shape, np.uint8))
    res = _invoke("score", str(path), "-m", "mbm", "--json")
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["files"][0]["metrics"]["mbm"] == "n/a (no edges)"


def _columns_both_ways(path: Path, columns: tuple[str, ...]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``_read_csv`` with its one-pass reader, and with the line-by-line reader alone."""
    from pcle_cli.trial import recorder

    fast = recorder._read_csv(path, columns)
    original = recorder._parsed_rows
    recorder._parsed_rows = lambda lines, n: None  # type: ignore[assignment]
    try:
        slow = recorder._read_csv(path, columns)
    finally:
        recorder._parsed_rows = original
    return fast, slow


def test_one_pass_csv_reader_gives_the_same_bits(good_run: Path, tmp_path: Path) -> None:
    from pcle_cli.trial.recorder import FRAME_COLUMNS, TRAJ_COLUMNS

    for name, cols in (("trajectory.csv", TRAJ_COLUMNS), ("frames.csv", FRAME_COLUMNS)):
        fast, slow = _columns_both_ways(good_run / name, cols)
        for c in cols:
            assert fast[c].tobytes() == slow[c].tobytes(), (name, c)
    # forms float() reads and the recorder does not write: nan, inf, an exponent, underscores, spaces
    odd = tmp_path / "odd.csv"
    odd.write_text("a,b\n1e-310,nan\n-inf, 2.5\n0.1,1_000.5\n")
    fast, slow = _columns_both_ways(odd, ("a", "b"))
    for c in "ab":
        assert fast[c].tobytes() == slow[c].tobytes(), c
    assert slow["b"][2] == 1000.5 and np.isnan(fast["b"][0])


def test_a_blank_line_in_a_csv_is_named(good_run: Path, tmp_path: Path) -> None:
    run = _copy(good_run, tmp_path)
    lines = (run / "frames.csv").read_text().splitlines(keepends=True)
    lines.insert(4, "\n")  # the one-pass reader would skip it; the file is refused at that line
    (run / "frames.csv").write_text("".join(lines))
    line = one_error_line(_invoke("report", str(run)))
    assert "frames.csv" in line and "line 5" in line, line


_TOKENS = ("0", "1", "-2.5", "1e-310", "5e-324", "1.7976931348623157e308", "nan", "inf", "-inf", "Infinity", " 3 ",
           "1_0", "0x10", "", "x", "1 2", "1.5\r", "+.5", "\u0661", "1e", "--1")


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(st.sampled_from(_TOKENS), min_size=1, max_size=4), min_size=0, max_size=6))
def test_one_pass_reader_agrees_with_float_or_defers(rows: list[list[str]]) -> None:
    """The one-pass reader gives float()'s bits or hands the file to the line-by-line reader, never other values."""
    from pcle_cli.trial.recorder import _parsed_rows

    n = 3
    lines = ["a,b,c", *(",".join(r) for r in rows)]
    fast = _parsed_rows(lines, n)
    try:
        want = []
        for line in lines[1:]:
            fields = line.split(",")
            if len(fields) != n:
                raise ValueError("columns")
            want.append([float(v) for v in fields])
    except ValueError:
        assert fast is None
        return
    if fast is not None:
        assert fast.tobytes() == np.asarray(want, dtype=float).reshape(-1, n).tobytes()
