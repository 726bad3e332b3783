"""Profile section of the run directory's recorded data (``pcle_cli/trial/recorder.py``)."""

from __future__ import annotations

from pydantic import Field

from pcle_cli.profile.base import Section


class RecordConfig(Section):
    """What a run directory keeps besides the per-frame table.

    ``frames_keep_hz`` is the rate at which processed frames are kept in ``frames.npz``
    (uint8, stored, :func:`pcle_cli.trial.recorder.write_npz`): every ``round(loop.imaging_hz / frames_keep_hz)``-th
    frame, at least every frame. The default keeps the 1.5 Hz of the paper's frame-sequence
    figure, so runs stay small and identical to earlier versions; ``pcle mosaic`` wants more
    overlap between kept frames, e.g. ``--set record.frames_keep_hz=15`` (about 13 um of probe
    travel between kept frames at the operator's 0.2 mm/s, against a 424 um wide frame).
    """

    #: Rate of the frames kept in frames.npz [Hz]; source: the paper's figure (1.5 Hz), 15 for
    #: mosaicking (assumption: 97 % overlap between neighbours, so registration never needs a wide
    #: search); capped by the imaging rate (at most every frame is kept).
    frames_keep_hz: float = Field(1.5, gt=0.0, le=600.0)
