"""environment.json: where a run was made, kept beside it and outside its deterministic bytes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pcle_cli.environment import PACKAGES, environment
from pcle_cli.trial.recorder import UNREPRODUCIBLE_FILES

KEYS = {"python", "python_implementation", "python_build", "platform", "cpu", "cores_n", "byteorder", "numpy_simd",
        "blas", "blas_core", "numba_cpu", "zlib", "packages"}


def test_environment_names_what_the_bytes_depend_on() -> None:
    env = environment()
    assert set(env) == KEYS
    assert env["packages"]["numpy"] == np.__version__ and "pcle" in env["packages"] and "numba" in env["packages"]
    assert set(env["packages"]) <= set(PACKAGES)
    assert isinstance(env["numpy_simd"], list) and all(isinstance(t, str) for t in env["numpy_simd"])
    assert env["byteorder"] in ("little", "big") and env["cores_n"] >= 1
    json.dumps(env)  # JSON-ready


def test_environment_is_a_new_copy_each_call() -> None:
    a = environment()
    a["packages"]["numpy"] = "0"
    a["numpy_simd"].append("X")
    b = environment()
    assert b["packages"]["numpy"] == np.__version__ and "X" not in b["numpy_simd"]


def test_a_run_directory_keeps_its_environment(cli, tmp_path: Path) -> None:
    res = cli("run", "-f", "cooperative", "--seed", "2", "--duration", "0.2", "--no-figures", "--json",
              "--out", str(tmp_path / "r"))
    assert res.exit_code == 0, res.output
    run_dir = Path(json.loads(res.stdout)["run_dir"])
    assert json.loads((run_dir / "environment.json").read_text()) == environment()
    assert UNREPRODUCIBLE_FILES == ("timing.json", "environment.json")


def test_bench_json_reports_the_environment(cli) -> None:
    res = cli("bench", "--stage", "cr", "--min-time", "0.05", "--json")
    assert res.exit_code == 0, res.output
    machine = json.loads(res.stdout)["machine"]
    env = environment()
    assert {k: machine[k] for k in env} == env
