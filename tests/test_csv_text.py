"""The compiled CSV writer gives the Python writer's text: every float as CPython's ``repr``."""

from __future__ import annotations

import numpy as np
import pytest

from pcle_cli.trial.csv_kernels import POW5_INV_SPLIT, POW5_SPLIT, csv_text
from pcle_cli.trial.recorder import csv_text_reference

EDGES = np.array([
    0.0, -0.0, 1.0, -1.0, 0.1, 0.2, 0.3, 1 / 3, 2 / 3, 1e-4, 9.999999999999999e-05, 1e-5, 1.5e-5, 0.001234,
    123.0, 123.5, 1e15, -1e15, 1e15 + 0.5, 999999999999999.9, 1e16, 1.5e16, 9007199254740993.0, 2.0**53, 2.0**63,
    1e21, 1e22, 1e23, 5e-324, 2.2250738585072014e-308, 2.225073858507201e-308, 1.7976931348623157e308,
    -1.7976931348623157e308, np.inf, -np.inf, np.nan, -np.nan, 4.35, 0.005, 0.015, 299792458.0, 1.2345678901234567,
    9.5, 0.5, 5e-5, 5e-4, 6.02214076e23, 1.602176634e-19,
])


def _cells(text: str) -> list[str]:
    return [c for line in text.split("\n")[1:-1] for c in line.split(",")]


def test_the_tables_are_ryus() -> None:
    """Two entries printed in Ryu's d2s_full_table.h (fails on an off-by-one in the generator)."""
    assert (int(POW5_INV_SPLIT[0, 0]), int(POW5_INV_SPLIT[0, 1])) == (1, 2305843009213693952)
    assert (int(POW5_SPLIT[0, 0]), int(POW5_SPLIT[0, 1])) == (0, 1152921504606846976)
    assert (int(POW5_SPLIT[1, 0]), int(POW5_SPLIT[1, 1])) == (0, 1441151880758558720)


def test_edge_values_are_written_as_the_python_writer_writes_them() -> None:
    rows = EDGES.reshape(-1, 1)
    assert csv_text(("x",), rows) == csv_text_reference(("x",), rows)


@pytest.mark.parametrize("seed", [0, 1])
def test_random_bit_patterns_are_written_as_repr_writes_them(seed: int) -> None:
    """200,000 doubles from uniform bit patterns: every exponent, subnormals, NaN payloads."""
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, 2**64, 200_000, dtype=np.uint64).view(np.float64).reshape(-1, 8)
    got, ref = csv_text(tuple("abcdefgh"), rows), csv_text_reference(tuple("abcdefgh"), rows)
    if got != ref:  # name the first value that differs
        bad = next((x, g, r) for x, g, r in zip(rows.ravel(), _cells(got), _cells(ref), strict=True) if g != r)
        pytest.fail(f"{bad[0]!r}: compiled {bad[1]!r}, Python {bad[2]!r}")


def test_trajectory_like_values_and_integers_round_trip() -> None:
    rng = np.random.default_rng(7)
    rows = np.column_stack([
        np.arange(5000) / 200.0,                      # times
        rng.normal(0.0, 1e-3, 5000),                  # metres
        rng.normal(0.0, 1e-6, 5000) * 10.0 ** rng.integers(-3, 3, 5000),
        rng.integers(-5, 8, 5000).astype(float),      # mode codes
        np.round(rng.normal(0, 1e4, 5000), 2),        # few digits
    ])
    text = csv_text(("t", "x", "v", "code", "y"), rows)
    assert text == csv_text_reference(("t", "x", "v", "code", "y"), rows)
    back = np.array([float(c) for c in _cells(text)]).reshape(rows.shape)
    assert np.array_equal(back.view(np.uint64), (rows + 0.0).view(np.uint64))  # -0.0 comes back 0.0


def test_an_empty_table_is_its_header() -> None:
    assert csv_text(("a", "b"), np.zeros((0, 2))) == "a,b\n" == csv_text_reference(("a", "b"), np.zeros((0, 2)))
