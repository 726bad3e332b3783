"""The recorder converts its rows once per row count, and the arrays hold every row recorded."""

from __future__ import annotations

import numpy as np
import pytest

from pcle_cli.profile import load_profile
from pcle_cli.trial.frame_pipeline import QualityBatch
from pcle_cli.trial.recorder import FRAME_COLUMNS, TRAJ_COLUMNS, Recorder


def _traj_row(k: int) -> list[float]:
    return [k * 0.005] + [float(k) + c / 100.0 for c in range(1, len(TRAJ_COLUMNS))]


def test_tables_are_made_once_per_row_count_and_follow_new_rows() -> None:
    rec = Recorder(load_profile(), {}, quality=QualityBatch(FRAME_COLUMNS.index("cpbd"), FRAME_COLUMNS.index("mbm")))
    rec.traj.extend(_traj_row(k) for k in range(5))
    first, frames = rec.tables()
    assert rec.tables()[0] is first  # no new rows: the same array
    assert first.shape == (5, len(TRAJ_COLUMNS)) and frames.shape == (0, len(FRAME_COLUMNS))
    with pytest.raises(ValueError):
        first[0, 0] = 1.0  # shared by every reader: read-only
    rec.traj.append(_traj_row(5))
    traj, _ = rec.tables()
    assert traj is not first and traj.shape[0] == 6
    np.testing.assert_array_equal(traj, np.asarray([_traj_row(k) for k in range(6)]))
    cols, _ = rec.columns()
    np.testing.assert_array_equal(cols["t_s"], traj[:, 0])


def test_quality_scores_are_settled_before_the_frame_table_is_made() -> None:
    rec = Recorder(load_profile(), {}, quality=QualityBatch(FRAME_COLUMNS.index("cpbd"), FRAME_COLUMNS.index("mbm")))
    row = [0.0, 0.0, 0.5, 0.4, float("nan"), float("nan"), 1e-4, 0.0, 0.0, 0.0]
    rec.frames.append(row)
    img = np.random.default_rng(1).random((64, 64)).astype(np.float32)
    rec.quality.add(row, img)
    _, frames = rec.tables()
    assert np.isfinite(frames[0, FRAME_COLUMNS.index("cpbd")]) and np.isfinite(frames[0, FRAME_COLUMNS.index("mbm")])
