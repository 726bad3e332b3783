"""Frame acquisition: one frame period of latency, the same frames inline and from the worker."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcle_cli import acquisition
from pcle_cli.acquisition import Exposure, InlineFrameSource, WorkerFrameSource, make_frame_source
from pcle_cli.loop import Trial, TrialOptions
from pcle_cli.profile import ImagingConfig, load_profile
from pcle_cli.sim.imaging import PcleImager

needs_worker = pytest.mark.skipif(not acquisition.worker_available(), reason="needs fork, affinity and 2 CPUs")


def _exposures(n: int) -> list[Exposure]:
    return [Exposure(i, i / 60.0, (0.45 + 0.05 * (i % 8)) * 1e-3, (1e-5 * i, -2e-5 * i), 0.02 * i, (3e-4, 1e-4))
            for i in range(n)]


def _frames(source, exposures):
    got = [source.exchange(e) for e in exposures]
    source.close()
    return got


def test_inline_source_delivers_the_previous_exposure() -> None:
    got = _frames(InlineFrameSource(PcleImager(ImagingConfig(), 5)), _exposures(4))
    assert got[0] is None
    assert [f.index for f in got[1:]] == [0, 1, 2]
    assert [f.t_s for f in got[1:]] == [0.0, 1 / 60.0, 2 / 60.0]
    f = got[1]
    assert f.image.dtype == np.float32 and 0.0 <= f.cr <= 1.0
    assert f.intensity == pytest.approx(float(f.image.mean()))
    assert not math.isnan(f.cpbd) and not math.isnan(f.mbm)  # frame 0 is a quality frame
    assert math.isnan(got[2].cpbd) and math.isnan(got[2].mbm)


@needs_worker
def test_worker_frames_equal_inline_frames_bit_for_bit() -> None:
    exposures = _exposures(6)
    inline = _frames(InlineFrameSource(PcleImager(ImagingConfig(), 5)), exposures)
    worker = _frames(WorkerFrameSource(PcleImager(ImagingConfig(), 5), ImagingConfig().frame_px), exposures)
    assert worker[0] is None
    for a, b in zip(inline[1:], worker[1:]):
        assert a.index == b.index and a.t_s == b.t_s
        assert np.array_equal(a.image, b.image)
        assert (a.cr, a.intensity) == (b.cr, b.intensity)
        assert np.array_equal([a.cpbd, a.mbm], [b.cpbd, b.mbm], equal_nan=True)


class _Broken:
    cfg = ImagingConfig()

    def render(self, *args: object) -> np.ndarray:
        raise ValueError("no light")


@needs_worker
def test_worker_error_surfaces_at_the_exchange_and_close_reaps_it() -> None:
    src = WorkerFrameSource(_Broken(), 64)
    proc = src._proc
    e = _exposures(2)
    assert src.exchange(e[0]) is None
    with pytest.raises(ValueError, match="no light"):
        src.exchange(e[1])
    src.close()
    src.close()  # idempotent
    assert not proc.is_alive()


def test_disabled_workers_render_inline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(acquisition, "_workers_allowed", True)
    acquisition.disable_frame_workers()
    assert not acquisition.worker_available()
    src = make_frame_source(PcleImager(ImagingConfig(), 0))
    assert isinstance(src, InlineFrameSource)
    src.close()


@needs_worker
def test_trial_is_the_same_with_and_without_the_worker() -> None:
    prof = load_profile("default", {"task.side_mm": 0.5})
    summaries = []
    for worker in (False, True):
        trial = Trial(prof, TrialOptions(framework="hybrid-teleop", seed=2, duration_s=1.0, frame_worker=worker))
        try:
            assert isinstance(trial.frames, WorkerFrameSource) == worker
            trial.run()
            traj, frames = trial.recorder.columns()
            summaries.append((trial.metrics().as_dict(), {k: v.tobytes() for k, v in traj.items()},
                              {k: v.tobytes() for k, v in frames.items()}))
        finally:
            trial.close()
    assert summaries[0] == summaries[1]
