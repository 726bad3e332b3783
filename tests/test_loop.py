"""The trial loop: integer ticks, rates, and the honesty boundary (Observation only, no truth)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pcle_cli.cli import app
from pcle_cli.frameworks.base import OBSERVATION_FIELDS, Observation
from pcle_cli.frameworks.compose import ComposedFramework
from pcle_cli.trial.loop import LoopRates, Trial, TrialOptions, write_run
from pcle_cli.profile import load_profile

TRUTH_WORDS = ("clearance", "contact", "eye", "tissue", "truth", "surface")


def test_loop_rates_divide_the_physics_rate() -> None:
    rates = LoopRates(600, 200, 60)
    assert (rates.control_every, rates.imaging_every) == (3, 10)
    with pytest.raises(ValueError, match="must divide"):
        LoopRates(600, 250, 60)


def test_observation_has_no_truth_fields() -> None:
    assert not [f for f in OBSERVATION_FIELDS if any(w in f for w in TRUTH_WORDS)]


def test_framework_sees_only_observations_through_the_cli(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    seen: list[Observation] = []
    original = ComposedFramework.step

    def spy(self: ComposedFramework, obs: object):  # type: ignore[no-untyped-def]
        assert type(obs) is Observation, type(obs)
        seen.append(obs)
        return original(self, obs)

    monkeypatch.setattr(ComposedFramework, "step", spy)
    res = CliRunner().invoke(app, ["run", "--framework", "hybrid-cooperative", "--duration", "0.5",
                                   "--set", "task.side_mm=0.5", "--out", str(tmp_path / "r"), "--json"])
    assert res.exit_code == 0, (res.stdout, res.stderr, res.exception)
    assert len(seen) == 100  # 0.5 s at 200 Hz
    t = np.array([o.t_s for o in seen])
    np.testing.assert_array_equal(t, np.arange(100) * 3 / 600)  # integer ticks, not a float sum
    assert all(set(f.name for f in dataclasses.fields(o)) == set(OBSERVATION_FIELDS) for o in seen[:3])
    # The frame in the observation arrives imaging.latency_s after its acquisition and updates at 60 Hz:
    # 30 frames are acquired in 0.5 s, the last two (default latency: two frames) are still in flight.
    latency_s = load_profile("default").imaging.latency_s
    assert latency_s >= 1 / 60
    assert all(o.frame_t_s <= o.t_s - latency_s + 1e-9 for o in seen if o.frame_index >= 0)
    assert {o.frame_index for o in seen} == set(range(-1, 30 - round(latency_s * 60)))
    assert json.loads(res.stdout)["framework"] == "hybrid-cooperative"


def test_trial_ticks_rows_and_run_dir(tmp_path: Path) -> None:
    prof = load_profile("default", {"task.side_mm": 0.5})
    trial = Trial(prof, TrialOptions(framework="cooperative", seed=3, duration_s=0.5))
    try:
        result = trial.run()
        assert trial.tick == 300 and result.sim_time_s == pytest.approx(0.5)
        assert len(trial.recorder.traj) == 100 and len(trial.recorder.frames) == 30
        traj = np.asarray(trial.recorder.traj)
        # Clearance truth is recorded (for metrics) and is what the world says at the end.
        assert traj[-1, 20] == pytest.approx(trial.world.truth().clearance_m, abs=50e-6)
        out = write_run(trial, result, tmp_path / "run")
    finally:
        trial.close()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 3 and summary["framework"] == "cooperative"
    assert summary["metrics"] == result.metrics.as_dict()
    assert (out / "COMPLETE").is_file()


def test_unknown_framework_refused_before_the_world_is_built() -> None:
    from pcle_cli.errors import PcleInputError

    with pytest.raises(PcleInputError, match="did you mean"):
        Trial(load_profile("default"), TrialOptions(framework="coperative", seed=0))


@pytest.mark.parametrize("framework", ["cooperative", "teleop"])
def test_plain_frameworks_ignore_the_controller_thresholds(framework: str) -> None:
    """The operator never knows T1/T2: a plain trial is byte-identical when they change."""
    runs = []
    for t1, t2 in ((0.10, 0.47), (0.2, 0.6)):
        prof = load_profile("default", {"task.side_mm": 0.5, "focus.thresholds.t1": t1, "focus.thresholds.t2": t2})
        trial = Trial(prof, TrialOptions(framework=framework, seed=4, duration_s=0.4, start_clearance_um=800.0))
        try:
            trial.run()
            runs.append((np.asarray(trial.recorder.traj).tobytes(), np.asarray(trial.recorder.frames).tobytes()))
        finally:
            trial.close()
    assert runs[0] == runs[1]


def test_a_scan_only_trial_sees_and_does_what_a_recorded_one_does() -> None:
    """A registration scan skips CPBD, MBM and the truth clearance; the scan itself is the same.

    It fails if skipping them changed anything a controller, the operator or the monitor sees
    (the frames' CR, the tip and joint paths), or if the skipped columns were still filled.
    """
    prof = load_profile()
    runs = []
    for scan_only in (False, True):
        trial = Trial(prof, TrialOptions(framework="hybrid-teleop", seed=4, axial_variant="optimizer",
                                         duration_s=2.0, scan_only=scan_only))
        try:
            trial.run()
            runs.append(trial.recorder.columns())
        finally:
            trial.close()
    (traj, frames), (traj_scan, frames_scan) = runs
    assert np.isfinite(frames["cpbd"]).sum() > 0 and np.isfinite(frames["clearance_m"]).all()
    assert np.isnan(frames_scan["cpbd"]).all() and np.isnan(frames_scan["mbm"]).all()
    assert np.isnan(frames_scan["clearance_m"]).all() and np.isnan(traj_scan["clearance_m"]).all()
    for name in ("t_s", "cr", "tip_x_m", "tip_y_m", "tip_z_m", "intensity"):
        np.testing.assert_array_equal(frames_scan[name], frames[name], err_msg=name)
    for name, column in traj.items():
        if name != "clearance_m":
            np.testing.assert_array_equal(traj_scan[name], column, err_msg=name)
