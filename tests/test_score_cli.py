"""``pcle score`` through CliRunner: JSON shape, preprocessing record, frames, plot, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile
from cli_support import one_error_line


def texture(seed: int = 0, n: int = 128, sigma: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((n, n)).astype(np.float32), (0, 0), sigma)
    return np.round(255 * (img - img.min()) / (img.max() - img.min())).astype(np.uint8)


@pytest.fixture
def png(tmp_path: Path) -> Path:
    p = tmp_path / "a.png"
    cv2.imwrite(str(p), texture())
    return p


def run_json(cli, *args: str) -> dict:
    res = cli("score", *args, "--json")
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_single_image_json(cli, png: Path) -> None:
    out = run_json(cli, str(png), "--metric", "cr,mbm,intensity")
    f = out["files"][0]
    assert f["path"] == str(png) and "frames" not in f
    assert set(f["metrics"]) == {"cr", "mbm", "intensity"}
    assert 0 < f["metrics"]["cr"] < 1
    assert f["preprocessing"]["colour_converted"] is False and f["preprocessing"]["core_removal"] == "none"


def test_colour_image_says_converted(cli, tmp_path: Path) -> None:
    p = tmp_path / "c.png"
    g = texture(1)
    cv2.imwrite(str(p), np.stack([g, g, g], axis=2))
    f = run_json(cli, str(p))["files"][0]
    assert f["preprocessing"]["colour_converted"] is True
    res = cli("score", str(p))
    assert res.exit_code == 0 and "colour converted" in res.stdout


def test_folder_gives_frames_summary_and_plot(cli, tmp_path: Path) -> None:
    d = tmp_path / "frames"
    d.mkdir()
    for i, s in enumerate((0.6, 1.5, 3.0)):
        cv2.imwrite(str(d / f"f{i}.png"), texture(2, sigma=s))
    plot = tmp_path / "cr.png"
    f = run_json(cli, str(d), "--metric", "all", "--plot", str(plot))["files"][0]
    assert [fr["frame"] for fr in f["frames"]] == ["f0.png", "f1.png", "f2.png"]
    crs = [fr["cr"] for fr in f["frames"]]
    assert crs[0] > crs[1] > crs[2]
    assert f["metrics"]["cr"] == pytest.approx(np.mean(crs))
    assert plot.is_file() and plot.stat().st_size > 1000
    assert isinstance(f["metrics"]["brisque"], (float, str))


def test_video_gives_a_row_per_frame(cli, tmp_path: Path) -> None:
    p = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 10, (128, 128))
    if not w.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    for i in range(4):
        w.write(cv2.cvtColor(texture(i), cv2.COLOR_GRAY2BGR))
    w.release()
    f = run_json(cli, str(p))["files"][0]
    assert f["kind"] == "video" and len(f["frames"]) == 4


def test_brisque_absent_is_reported_not_raised(cli, png: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import pcle_cli.commands.score as score_cmd

    monkeypatch.setattr(score_cmd, "brisque_available", lambda: False)
    f = run_json(cli, str(png), "--metric", "brisque,cr")["files"][0]
    assert f["metrics"]["brisque"] == "n/a (not installed)"


def test_real_frame_with_core_removal(cli, data_dir: Path, tmp_path: Path) -> None:
    f = run_json(cli, str(data_dir / "tissue_paper.tif"), "--core-removal", "gaussian",
                 "--background", str(data_dir / "tissue_paper_back.tif"))["files"][0]
    pre = f["preprocessing"]
    assert pre["mask"] and pre["core_removal"] == "gaussian" and pre["flat_field"]
    assert 4 < pre["core_spacing_px"] < 6.5
    f0 = run_json(cli, str(data_dir / "tissue_paper.tif"), "--core-removal", "gaussian")["files"][0]
    q = f0["metrics"]["cr"]
    assert 0 < q < 1
    blurred = tmp_path / "blur.tif"
    tifffile.imwrite(blurred, cv2.GaussianBlur(tifffile.imread(data_dir / "tissue_paper.tif").astype(np.float32) / 255, (0, 0), 3.0))
    qb = run_json(cli, str(blurred), "--core-removal", "gaussian")["files"][0]["metrics"]["cr"]
    assert qb < q


@pytest.mark.parametrize("args,needle", [
    (("missing.png",), "no such file"),
    (("{bad}",), "cannot read"),
    (("{png}", "--metric", "sharpness"), "unknown metric"),
    (("{png}", "--metric", ","), "--metric"),
    (("{png}", "--core-removal", "median"), "--core-removal"),
    (("{png}", "--core-spacing", "-3"), "--core-spacing"),
    (("{png}", "--background", "nope.tif"), "no such file"),
    (("{empty}",), "holds no images"),
    (("{txt}",), "unknown file type"),
])
def test_bad_input_exit_2_one_line(cli, png: Path, tmp_path: Path, args: tuple[str, ...], needle: str) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png at all")
    empty = tmp_path / "empty"
    empty.mkdir()
    txt = tmp_path / "notes.txt"
    txt.write_text("x")
    args = tuple(a.format(png=png, bad=bad, empty=empty, txt=txt) for a in args)
    line = one_error_line(cli("score", *args))
    assert needle in line


def test_background_shape_mismatch(cli, png: Path, tmp_path: Path) -> None:
    bg = tmp_path / "bg.png"
    cv2.imwrite(str(bg), np.full((64, 64), 200, np.uint8))
    assert "background" in one_error_line(cli("score", str(png), "--background", str(bg)))
