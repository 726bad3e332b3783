"""Mosaicking (issue 19): sub-pixel registration, resets, the kinematic prior, blending, bad input.

The image tests use crops of the real fibre-bundle frame of ``examples/data`` (core-removed,
cut to the square inside the bundle) shifted by known sub-pixel amounts with a Lanczos warp.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from pcle_cli.focus import bundle
from pcle_cli.focus.cr import cr as cr_score
from pcle_cli.focus.imageio import read_image
from pcle_cli.focus.mosaic import (Canvas, FixedPattern, MosaicFrame, Mosaicker, MosaicSettings, build_mosaic,
                                   feather_weights)
from pcle_cli.focus.shift import estimate_shift, prepare
from cli_support import one_error_line
from tests.conftest import DATA_DIR

N_PX = 128  # crop side (the simulated frames are 181 px; smaller keeps the tests fast)
NOISE = 0.02  # Gaussian noise, fraction of full scale


@pytest.fixture(scope="module")
def tissue() -> np.ndarray:
    """The core-removed real frame, cut to the square inscribed in the bundle (631 x 631 px)."""
    if not (DATA_DIR / "tissue_paper.tif").is_file():
        pytest.skip(f"real frames not found in {DATA_DIR}")
    img = read_image(DATA_DIR / "tissue_paper.tif").image
    disc = bundle.find_disc(img)
    mask = bundle.disc_mask(img.shape, disc)
    clean = bundle.remove_cores(img, bundle.estimate_core_spacing_px(img, mask), mask)
    return np.ascontiguousarray(clean[disc.inscribed_square(img.shape)])


def crop(big: np.ndarray, x_px: float, y_px: float, n: int = N_PX) -> np.ndarray:
    """``big`` seen from top-left (x, y): output pixel (u, v) is big(u + x, v + y) (Lanczos, sub-pixel)."""
    m = np.array([[1.0, 0.0, -x_px], [0.0, 1.0, -y_px]])
    return cv2.warpAffine(big, m, (n, n), flags=cv2.INTER_LANCZOS4)


def path_positions(n: int, rng: np.random.Generator, step_px: float = 3.3) -> np.ndarray:
    """Top-left positions of a scan: a bent line with sub-pixel steps and jitter."""
    t = np.arange(n)
    x = 40.0 + step_px * t + rng.uniform(-0.4, 0.4, n)
    y = 60.0 + 0.8 * step_px * t + 6.0 * np.sin(t / 5.0) + rng.uniform(-0.4, 0.4, n)
    return np.stack([x, y], axis=1)


def frames_of(big: np.ndarray, pos: np.ndarray, rng: np.random.Generator, noise: float = NOISE) -> list[np.ndarray]:
    return [crop(big, x, y) + rng.normal(0.0, noise, (N_PX, N_PX)).astype(np.float32) for x, y in pos]


# --------------------------------------------------------------------------- registration


def test_pairwise_shift_is_sub_pixel_with_and_without_guess(tissue: np.ndarray) -> None:
    rng = np.random.default_rng(1)
    errs = {"guess": [], "none": []}
    for _ in range(16):
        x0, y0 = rng.uniform(60, 400, 2)
        d = rng.uniform(-25, 25, 2)
        a, b = (prepare(f) for f in frames_of(tissue, np.array([[x0, y0], [x0 + d[0], y0 + d[1]]]), rng))
        for kind, guess in (("guess", d + rng.uniform(-3, 3, 2)), ("none", None)):
            s = estimate_shift(a, b, guess)
            assert s.ok, s
            errs[kind].append(s.d_px - d)
    for kind, e in errs.items():
        rms = float(np.sqrt(np.mean(np.sum(np.square(e), axis=1))))
        assert rms < 0.3, (kind, rms)


def test_sequence_of_known_sub_pixel_shifts_is_registered_within_0_3_px(tissue: np.ndarray) -> None:
    rng = np.random.default_rng(0)
    pos = path_positions(30, rng)
    frames = frames_of(tissue, pos, rng)
    res = build_mosaic(lambda: (MosaicFrame(f, cr=0.5) for f in frames), flatten=False)
    assert res.frames_used == 30 and res.resets == 0 and res.segments == 1
    got = np.array([p.pos_px for p in res.placements])
    err = (got - got[0]) - (pos - pos[0])  # the mosaic's origin is the first frame
    rms = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    assert rms < 0.3, rms
    assert res.summary(None)["registration_basis"] == "closure"


def test_weak_peak_is_refused_and_featureless_frames_fail(tissue: np.ndarray) -> None:
    rng = np.random.default_rng(2)
    a = prepare(crop(tissue, 100, 100))
    noise = prepare(rng.normal(0.3, 0.02, (N_PX, N_PX)).astype(np.float32))
    assert not estimate_shift(a, noise, (3.0, 2.0)).ok
    flat = np.full((N_PX, N_PX), 0.3, np.float32)
    s = estimate_shift(a, flat, (3.0, 2.0))
    assert not s.ok and s.reason == "featureless"


def test_kinematic_guess_keeps_a_periodic_texture_from_a_false_peak() -> None:
    """Stripes every 16 px moved by 21 px: without a guess several peaks look alike; the guess picks the true one."""
    u = np.arange(240, dtype=np.float32)
    rng = np.random.default_rng(3)
    stripes = (0.5 + 0.4 * np.sin(2 * np.pi * u / 16.0))[None, :] * (0.8 + 0.2 * np.cos(u / 50.0))[:, None]
    big = np.ascontiguousarray(stripes + rng.normal(0, 0.01, stripes.shape).astype(np.float32))
    a, b = prepare(crop(big, 40.0, 40.0)), prepare(crop(big, 61.3, 42.0))
    s = estimate_shift(a, b, (21.0 + 2.0, 2.0 - 1.0))  # kinematics a couple of pixels off
    assert s.ok and np.allclose(s.d_px, (21.3, 2.0), atol=0.3), s


# --------------------------------------------------------------------------- sequences


def test_blurred_frames_in_the_middle_reset_instead_of_smearing(tissue: np.ndarray) -> None:
    rng = np.random.default_rng(4)
    pos = path_positions(24, rng, step_px=4.0)
    frames = frames_of(tissue, pos, rng, noise=0.0)
    blurred = range(10, 15)
    for i in blurred:  # probe lost contact: defocused frames
        frames[i] = cv2.GaussianBlur(frames[i], (0, 0), 8.0)
    # The real frame's CR is lower than the simulated frames' (about 0.1 sharp): a T1 for its scale.
    settings = MosaicSettings(t1=0.05, t2=0.2)
    crs = [cr_score(f) for f in frames]
    assert max(crs[i] for i in blurred) < settings.t1 <= min(c for i, c in enumerate(crs) if i not in blurred)
    res = build_mosaic(lambda: (MosaicFrame(f) for f in frames), settings, flatten=False)
    assert res.resets == 1 and res.segments == 2
    assert res.rejected()["out_of_focus"] == 5 and res.frames_used == 19
    assert {p.segment for p in res.placements[:10]} == {0} and {p.segment for p in res.placements[15:]} == {1}
    # Not smeared: the mosaic (the larger, first segment) is the tissue itself, where it should be.
    x, y = (int(round(v)) for v in np.asarray(res.placements[5].pos_px) - res.origin_px)
    window = res.image[y:y + N_PX, x:x + N_PX]
    assert (res.count[y:y + N_PX, x:x + N_PX] > 0).all()
    r = cv2.matchTemplate(tissue, window, cv2.TM_CCOEFF_NORMED)
    _, ncc, _, at = cv2.minMaxLoc(r)
    assert ncc > 0.97, ncc
    assert np.allclose(at, pos[5], atol=1.0), (at, pos[5])


def test_kinematics_place_frames_that_registration_cannot(tissue: np.ndarray) -> None:
    rng = np.random.default_rng(5)
    pos = path_positions(12, rng)
    frames = frames_of(tissue, pos, rng)
    for i in (5, 6):  # featureless tissue: CR above T1, nothing to register on
        frames[i] = np.full((N_PX, N_PX), 0.25, np.float32) + rng.normal(0, 0.01, (N_PX, N_PX)).astype(np.float32)
    with_kin = build_mosaic(lambda: (MosaicFrame(f, cr=0.5, kin_px=p) for f, p in zip(frames, pos)), flatten=False)
    without = build_mosaic(lambda: (MosaicFrame(f, cr=0.5) for f in frames), flatten=False)
    assert [p.placed_by for p in with_kin.placements[5:7]] == ["kinematics", "kinematics"]
    assert with_kin.frames_used == 12 and with_kin.resets == 0
    assert without.rejected()["registration_failed"] == 2 and without.frames_used == 10
    s = with_kin.summary(2.0)
    assert s["registration_basis"] == "kinematics" and s["registration_rms_px"] < 0.3
    assert s["drift_vs_kinematics_um"]["max"] < 2.0 * 0.6  # 0.6 px at 2 um/px


def test_canvas_grows_blends_and_respects_its_cap() -> None:
    f1, f2 = np.full((20, 20), 1.0, np.float32), np.full((20, 20), 0.0, np.float32)
    dead = Canvas((20, 20), "dead-leaf", cap_px=64)
    assert dead.insert(f1, np.array([0.0, 0.0]), True) and dead.insert(f2, np.array([10.0, -5.0]), False)
    img, count, focus, origin = dead.crop()
    assert img.shape == (25, 30) and tuple(origin) == (0, -5)
    assert img[15, 15] == 0.0 and img[20, 5] == 1.0 and count[15, 15] == 2
    assert focus[20, 5] == 1 and focus[5, 25] == 0
    assert not dead.insert(f1, np.array([50.0, 0.0]), False)  # 70 px wide > cap
    feather = Canvas((20, 20), "feather", feather_px=5.0, cap_px=64)
    feather.insert(f1, np.array([0.0, 0.0]), False)
    feather.insert(f2, np.array([10.0, 0.0]), False)
    img = feather.crop()[0]
    assert img[10, 10] == pytest.approx(1.0 - feather_weights((20, 20), 5.0)[10, 0])  # edge of f2: mostly f1
    assert img[10, 19] == 0.0  # well inside f2: f2 alone
    assert img[10, 25] == 0.0 and img[10, 2] == 1.0


def test_fixed_pattern_is_taken_off() -> None:
    rng = np.random.default_rng(6)
    yy, xx = np.mgrid[0:64, 0:64]
    glow = (0.4 * np.exp(-((xx - 32) ** 2 + (yy - 32) ** 2) / (2 * 15.0**2))).astype(np.float32)
    pat = FixedPattern()
    frames = [glow + rng.uniform(0, 0.2, (64, 64)).astype(np.float32) for _ in range(40)]
    for f in frames:
        pat.update(f)
    flat = pat.correct(frames[0])
    centre, edge = flat[24:40, 24:40].mean(), flat[:8, :8].mean()
    assert abs(centre - edge) < 0.03 < abs(frames[0][24:40, 24:40].mean() - frames[0][:8, :8].mean())
    assert flat.mean() == pytest.approx(frames[0].mean(), abs=1e-4)


def test_live_mosaicker_at_a_quarter_scale(tissue: np.ndarray) -> None:
    rng = np.random.default_rng(7)
    pos = path_positions(20, rng, step_px=6.0)
    m = Mosaicker((N_PX, N_PX), MosaicSettings(scale=0.25, cap_px=512))
    for f, p in zip(frames_of(tissue, pos, rng), pos):
        m.add(f, 0.5, p)
    image, count, last = m.live_view()
    assert image.shape[0] < N_PX and count.max() >= 2 and last is not None
    assert m.result().frames_used == 20


# --------------------------------------------------------------------------- the command


def test_bad_inputs_exit_2_with_one_line(cli, tmp_path: Path, data_dir: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no images" in one_error_line(cli("mosaic", str(empty), "--out", str(tmp_path / "m.png")))
    one = tmp_path / "one.tif"
    tifffile.imwrite(one, np.zeros((1, 32, 32), np.uint8), photometric="minisblack")
    assert "one frame" in one_error_line(cli("mosaic", str(one), "--out", str(tmp_path / "m.png")))
    assert "one frame" in one_error_line(cli("mosaic", str(data_dir / "tissue_paper.tif"), "--out", str(tmp_path / "m.png")))
    video = tmp_path / "broken.avi"
    video.write_bytes(b"RIFF\x00\x00\x00\x00AVI not really a video" * 20)
    assert "cannot decode video" in one_error_line(cli("mosaic", str(video), "--out", str(tmp_path / "m.png")))
    stack = tmp_path / "stack.tif"
    tifffile.imwrite(stack, np.zeros((3, 32, 32), np.uint8), photometric="minisblack")
    assert ".png" in one_error_line(cli("mosaic", str(stack), "--out", str(tmp_path / "m.jpg")))
    assert "folder" in one_error_line(cli("mosaic", str(stack), "--out", str(empty)))
    unfinished = tmp_path / "run"
    unfinished.mkdir()
    (unfinished / "frames.npz").write_bytes(b"")
    assert "COMPLETE" in one_error_line(cli("mosaic", str(unfinished), "--out", str(tmp_path / "m.png")))
    assert not list(tmp_path.glob("m*.png"))


def test_stack_to_16_bit_tiff_with_json(cli, tmp_path: Path, tissue: np.ndarray) -> None:
    rng = np.random.default_rng(8)
    pos = path_positions(12, rng)
    stack = np.stack([np.clip(f, 0, 1) for f in frames_of(tissue, pos, rng, noise=0.005)])
    src = tmp_path / "scan.tif"
    tifffile.imwrite(src, np.rint(stack * 65535).astype(np.uint16))
    out = tmp_path / "out" / "mosaic.tif"
    res = cli("mosaic", str(src), "--out", str(out), "--px-um", "1.0", "--json", "--plot", str(tmp_path / "fig.png"))
    assert res.exit_code == 0, (res.stdout, res.stderr)
    rep = json.loads(res.stdout)
    assert rep["kind"] == "stack" and rep["frames_used"] + rep["frames_rejected"] == 12
    assert rep["area_mm2"] == pytest.approx(rep["area_px"] * 1e-6)
    assert rep["drift_vs_kinematics_um"] is None
    img = tifffile.imread(out)
    assert img.dtype == np.uint16 and img.shape == tuple(rep["mosaic_px"][::-1])
    for key in ("coverage", "placements", "plot"):
        assert Path(rep["files"][key]).is_file()


# --------------------------------------------------------------------------- run directories

#: Short hybrid-teleop and teleop runs from behind the focus (test_run_cli's back-focus start), with
#: the frames kept at 15 Hz for mosaicking: 8 s, 120 kept frames each.
RUN_ARGS = ("--seed", "0", "--start-clearance-um", "1160", "--duration", "8", "--set", "task.side_mm=0.5",
            "--set", "record.frames_keep_hz=15")
#: Stated agreement of the image placement with the kinematic tip positions [um]: the SHER's 3 um
#: repeatability (assumption in profile.robot) is inside it; measured 2.5 um max on seed 0.
KIN_AGREE_UM = 6.0


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from typer.testing import CliRunner

    from pcle_cli.cli import app

    root = tmp_path_factory.mktemp("mosaic_runs")
    out = {}
    for fw in ("hybrid-teleop", "teleop"):
        res = CliRunner().invoke(app, ["run", "-f", fw, *RUN_ARGS, "--out", str(root / fw), "--json"])
        assert res.exit_code == 0, (res.stdout, res.stderr)
        out[fw] = root / fw
    return out


def test_run_mosaic_agrees_with_kinematics_and_reports_its_in_focus_area(cli, two_runs: dict[str, Path],
                                                                                 tmp_path: Path) -> None:
    reps = {}
    for fw, run in two_runs.items():
        res = cli("mosaic", str(run), "--out", str(tmp_path / f"{fw}.png"), "--json")
        assert res.exit_code == 0, (res.stdout, res.stderr)
        reps[fw] = json.loads(res.stdout)
    for fw, rep in reps.items():
        assert rep["kind"] == "run" and rep["frames_in"] == 120, fw
        assert rep["frames_used"] >= 60 and rep["frames_used"] + rep["frames_rejected"] == 120, fw
        drift = rep["drift_vs_kinematics_um"]
        assert drift["frames"] == rep["frames_used"] and drift["max"] < KIN_AGREE_UM, (fw, drift)
        assert rep["registration_rms_px"] < 1.0, fw
        # Both placements side by side: the kinematic mosaic covers about the same tissue.
        assert rep["kinematic_placement"]["area_mm2"] == pytest.approx(rep["area_mm2"], rel=0.05), fw
        placements = (tmp_path / f"{fw}_placements.csv").read_text().splitlines()
        assert placements[0].startswith("index,") and len(placements) == 121
        assert (tmp_path / f"{fw}_kinematic.png").is_file() and (tmp_path / f"{fw}_coverage.png").is_file()
    # Which framework images more tissue in focus is a result (docs/results.md), not a contract:
    # the test asks for a positive in-focus area inside the mosaic's, in the mosaic and the run.
    summaries = {fw: json.loads((run / "summary.json").read_text())["metrics"] for fw, run in two_runs.items()}
    for fw, rep in reps.items():
        assert 0.0 < rep["in_focus_area_mm2"] <= rep["area_mm2"] * 1.001, fw
        assert summaries[fw]["in_focus_area_mm2"] > 0.0, fw


def test_mosaic_is_the_tissue_under_the_kinematic_positions(two_runs: dict[str, Path]) -> None:
    """Every 5th inserted frame (fixed pattern taken off) is found in the mosaic where the kinematics put it:
    NCC > 0.85, within 3 px (7 um) of its kinematic position (the frames at the edge of the focus
    band, still above T1, correlate less: 0.898 was the lowest seen, and 2.2 px the largest offset)."""
    from pcle_cli.trial.run_frames import mosaic_run, read_run_frames

    rf = read_run_frames(two_runs["hybrid-teleop"])
    res = mosaic_run(rf).image
    pattern = FixedPattern()
    for i in range(len(rf.index)):
        if rf.cr[i] >= 0.1:
            pattern.update(rf.frame(i))
    pad, cut = 3, 20
    h, w = rf.frames.shape[1:]
    checked = 0
    for p in res.placements[::5]:
        if p.status != "inserted":
            continue
        x, y = (int(round(v)) for v in np.asarray(p.kin_px) - res.origin_px)
        window = res.image[max(0, y - pad):y + h + pad, max(0, x - pad):x + w + pad]
        template = np.ascontiguousarray(pattern.correct(rf.frame(p.index))[cut:-cut, cut:-cut])
        r = cv2.matchTemplate(np.ascontiguousarray(window, np.float32), template, cv2.TM_CCOEFF_NORMED)
        _, ncc, _, at = cv2.minMaxLoc(r)
        expect = (min(pad, x) + cut, min(pad, y) + cut)
        assert ncc > 0.85 and np.hypot(at[0] - expect[0], at[1] - expect[1]) <= 3.0, (p.index, ncc, at, expect)
        checked += 1
    assert checked >= 12


# --------------------------------------------------------------------------- live panel


def _live_fed(tissue: np.ndarray, n: int = 40):
    from pcle_cli.interactive.live_mosaic import LiveMosaic

    rng = np.random.default_rng(9)
    pos = path_positions(n, rng, step_px=4.0)
    px_um = 2.0
    live = LiveMosaic(px_um, 0.1, 0.47, cap_px=256)
    half = (N_PX - 1) / 2.0
    for i, (f, p) in enumerate(zip(frames_of(tissue, pos, rng), pos)):
        tip_xy_m = (p + half) * px_um * 1e-6  # the tip over the frame's centre
        live.add(i / 15.0, f, 0.5, np.array([*tip_xy_m, 0.0]))
    return live, pos


def test_live_mosaic_grows_along_the_scan(tissue: np.ndarray) -> None:
    live, pos = _live_fed(tissue)
    assert live.summary() == {"frames": 40, "inserted": 40, "resets": 0}
    view = live.view
    span = (pos.max(axis=0) - pos.min(axis=0) + N_PX) * LIVE_SCALE_TEST
    assert view is not None and abs(view.shape[1] - span[0]) <= 2 and abs(view.shape[0] - span[1]) <= 2
    assert np.isnan(view).any() and np.nanmax(view) == 1.0  # the scan's corners were never imaged
    assert not live.add(39 / 15.0 + 0.01, np.zeros((N_PX, N_PX), np.float32), 0.5, np.zeros(3))  # rate limit


LIVE_SCALE_TEST = 0.25


@pytest.mark.parametrize(("width", "height"), [(80, 24), (200, 60)])
def test_dashboard_shows_the_live_mosaic_beside_the_frame(tissue: np.ndarray, width: int, height: int) -> None:
    import io

    from rich.console import Console

    from pcle_cli.interactive.dashboard import Dashboard
    from pcle_cli.interactive.keyboard import legend
    from pcle_cli.operator.path import TaskPath
    from pcle_cli.profile import InteractiveConfig

    live, _ = _live_fed(tissue)
    cfg = InteractiveConfig()
    d = Dashboard("hybrid-teleop", "teleop", "autofocus", 0.10, 0.47, TaskPath.triangle(np.zeros(2), 3e-3),
                  np.zeros(2), (legend(cfg, "teleop", "autofocus"), legend(cfg, "teleop", "autofocus", compact=True)),
                  mosaic=live)
    d.observe(0.0, crop(tissue, 50, 50), 0.0, 0.5, np.zeros(3))
    con = Console(width=width, height=height, record=True, color_system="truecolor", force_terminal=True,
                  file=io.StringIO())
    con.print(d)
    text = con.export_text(clear=False)
    lines = text.rstrip("\n").split("\n")
    assert len(lines) == height and max(len(line) for line in lines) <= width
    if width == 200:
        assert "mosaic 40/40" in text and "pCLE" in text
        assert "48;2;10;14;40" in con.export_text(styles=True)  # the unimaged corners
    assert "CR" in text


def test_video_and_folder_of_frames(cli, tmp_path: Path, tissue: np.ndarray) -> None:
    """The same scan as an MJPG video and as a folder of PNGs: every frame inserted, one segment, positions
    as the known shifts (MJPG loses a little: 0.5 px)."""
    rng = np.random.default_rng(10)
    pos = path_positions(10, rng)
    frames = [np.clip(f, 0, 1) for f in frames_of(tissue, pos, rng, noise=0.005)]
    u8 = [np.rint(f * 255).astype(np.uint8) for f in frames]
    video = tmp_path / "scan.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (N_PX, N_PX), isColor=False)
    assert writer.isOpened()
    for f in u8:
        writer.write(f)
    writer.release()
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(u8):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), f)
    for src, kind, tol in ((video, "video", 0.5), (folder, "folder", 0.3)):
        out = tmp_path / f"{kind}.png"
        res = cli("mosaic", str(src), "--out", str(out), "--t1", "0.0", "--t2", "0.01", "--json")
        assert res.exit_code == 0, (res.stdout, res.stderr)
        rep = json.loads(res.stdout)
        assert rep["kind"] == kind and rep["frames_used"] == 10 and rep["segments"] == 1, rep
        rows = (tmp_path / f"{kind}_placements.csv").read_text().splitlines()[1:]
        got = np.array([[float(r.split(",")[7]), float(r.split(",")[8])] for r in rows])
        err = (got - got[0]) - (pos - pos[0])
        assert float(np.sqrt(np.mean(np.sum(err**2, axis=1)))) < tol, (kind, err)
        assert cv2.imread(str(out)).shape[:2] == tuple(rep["mosaic_px"][::-1])


def test_keep_rate_changes_only_the_kept_frames(two_runs: dict[str, Path], tmp_path: Path) -> None:
    """record.frames_keep_hz=15 keeps every 4th frame at 60 Hz; the default (1.5 Hz) run is the same run."""
    from typer.testing import CliRunner

    from pcle_cli.cli import app

    args = list(RUN_ARGS[:-2])  # without the last "--set record.frames_keep_hz=15"
    assert RUN_ARGS[-2:] == ("--set", "record.frames_keep_hz=15")
    res = CliRunner().invoke(app, ["run", "-f", "hybrid-teleop", *args, "--out", str(tmp_path / "r"), "--json"])
    assert res.exit_code == 0, (res.stdout, res.stderr)
    dense, sparse = two_runs["hybrid-teleop"], tmp_path / "r"
    for name in ("trajectory.csv", "frames.csv", "events.jsonl"):
        assert (dense / name).read_bytes() == (sparse / name).read_bytes(), name
    with np.load(dense / "frames.npz") as d, np.load(sparse / "frames.npz") as s:
        assert list(d["index"]) == list(range(0, 480, 4)) and list(s["index"]) == list(range(0, 480, 40))
        assert np.array_equal(d["frames"][::10], s["frames"])


def test_gui_view_feeds_the_live_mosaic(tissue: np.ndarray) -> None:
    """GuiView.show adds the trial's frames (at the live rate) with the FK tip; a DIRECT client, no window needed."""
    import types

    import pybullet as pb

    from pcle_cli.interactive.gui import GuiView
    from pcle_cli.interactive.live_mosaic import LiveMosaic
    from pcle_cli.profile import InteractiveConfig

    client = pb.connect(pb.DIRECT)
    try:
        live = LiveMosaic(2.0, 0.1, 0.47)
        view = GuiView(client, InteractiveConfig(), "hybrid-teleop", "teleop", "autofocus", 0.1, 0.47, mosaic=live)
        view.close()
        rng = np.random.default_rng(11)
        pos = path_positions(12, rng, step_px=4.0)
        for i, (f, p) in enumerate(zip(frames_of(tissue, pos, rng), pos)):
            tip = np.array([*((p + (N_PX - 1) / 2.0) * 2e-6), 0.01])
            for k in range(4):  # the loop shows several times per frame: one frame is added once
                trial = types.SimpleNamespace(frame=f, frame_cr=0.5, frame_t_s=i / 15.0, time_s=i / 15.0 + k / 60.0,
                                              world=types.SimpleNamespace(robot=types.SimpleNamespace(
                                                  tip_pose=lambda tip=tip: (tip, np.eye(3)))))
                view.show(trial)
        assert live.summary() == {"frames": 12, "inserted": 12, "resets": 0} and live.view is not None
    finally:
        pb.disconnect(client)
