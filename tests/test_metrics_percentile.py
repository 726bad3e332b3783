"""The Canny threshold's percentile is NumPy's, bit for bit (focus/metrics.percentile_linear)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcle_cli.focus.metrics import percentile_linear


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_same_value_as_numpy_for_many_samples(dtype: type) -> None:
    rng = np.random.default_rng(7)
    checked = 0
    for n in [1, 2, 3, 5, 10, 64, 1024, 2116, 3001]:
        for trial in range(40):
            kind = trial % 4
            if kind == 0:
                x = rng.random(n)
            elif kind == 1:
                x = rng.integers(0, 5, n).astype(float)  # many ties
            elif kind == 2:
                x = rng.lognormal(0.0, 3.0, n)  # a wide range of magnitudes
            else:
                x = rng.standard_normal(n) * 1e-3
            x = x.astype(dtype)
            for q in [0.0, 12.5, 50.0, 70.0, 99.0, 100.0, float(rng.uniform(0, 100))]:
                want = float(np.percentile(x, q))
                got = percentile_linear(x, q)
                assert got == want or (math.isnan(got) and math.isnan(want)), (n, trial, q, got, want)
                checked += 1
    assert checked > 2000


def test_a_strided_view_and_nan_as_numpy() -> None:
    rng = np.random.default_rng(3)
    img = rng.random((181, 181), dtype=np.float32)
    view = img[::4, ::4]
    assert percentile_linear(view, 70.0) == float(np.percentile(view, 70.0))
    assert view.base is img  # the caller's array is not reordered
    img[5, 9] = np.nan
    assert math.isnan(percentile_linear(img, 70.0)) and math.isnan(float(np.percentile(img, 70.0)))


def test_other_dtypes_and_out_of_range_q_go_to_numpy() -> None:
    x = np.arange(10, dtype=np.int64)
    assert percentile_linear(x, 70.0) == float(np.percentile(x, 70.0))
    with pytest.raises(ValueError):
        percentile_linear(np.ones(3, np.float32), 101.0)
