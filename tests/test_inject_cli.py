"""``pcle run --inject``: the bad-input matrix through the CLI (issue 6).

Every malformed fault spec is refused before any world is built: exit code 2, exactly one
non-empty stderr line starting with ``error:`` that names the spec, no traceback, and no run
directory (neither the ``--out`` folder nor the default ``runs/`` folder, nor a hidden
temporary one) written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest


def _assert_refused(res: Any, needle: str, spec: str) -> str:
    assert res.exit_code == 2, (res.exit_code, res.stdout, res.stderr, res.exception)
    lines = res.stderr.splitlines()  # strict: no blank line may stand on stderr either
    assert len(lines) == 1, res.stderr
    line = lines[0]
    assert line.startswith("error:"), line
    assert "Traceback" not in res.stdout + res.stderr
    assert res.stdout.strip() == ""
    assert needle in line, line
    assert spec.strip() in line, line  # the line names the offending spec
    return line


BAD_SPECS = [
    pytest.param("image-stal@1", "did you mean image-stall", id="unknown-kind-close"),
    pytest.param("forse-nan@1:0.1", "did you mean force-nan", id="unknown-kind-typo"),
    pytest.param("bogus@1", "unknown kind 'bogus'", id="unknown-kind-far"),
    pytest.param("image-stall", "KIND@T", id="missing-at"),
    pytest.param("image-stall 2:0.5", "KIND@T", id="space-instead-of-at"),
    pytest.param("image-stall@-1", ">= 0", id="negative-time"),
    pytest.param("image-stall@-250ms", ">= 0", id="negative-time-ms"),
    pytest.param("image-stall@soon", "not a number", id="non-numeric-time"),
    pytest.param("image-stall@inf", "finite", id="infinite-time"),
    pytest.param("image-stall@nan:0.5", "finite", id="nan-time"),
    pytest.param("image-stall@1:0", "> 0", id="zero-duration"),
    pytest.param("image-stall@1:-0.5", ">= 0", id="negative-duration"),
    pytest.param("image-stall@1:long", "not a number", id="non-numeric-duration"),
    pytest.param("image-stall@1:0.5:2", "not a number", id="two-durations"),
]


@pytest.mark.parametrize("spec, needle", BAD_SPECS)
def test_run_inject_bad_spec_exits_2_with_one_line(cli: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   spec: str, needle: str) -> None:
    monkeypatch.chdir(tmp_path)  # the default run directory would be ./runs/...
    out = tmp_path / "out" / "run"
    res = cli("run", "--framework", "hybrid-teleop", "--duration", "0.5", "--inject", spec, "--out", str(out))
    _assert_refused(res, needle, spec)
    assert list(tmp_path.iterdir()) == [], sorted(p.name for p in tmp_path.rglob("*"))


def test_run_inject_bad_spec_after_a_good_one_is_refused(cli: Any, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    res = cli("run", "--duration", "0.5", "--inject", "qp-fail@0.1", "--inject", "mtm-jmp@0.2", "--json")
    _assert_refused(res, "did you mean mtm-jump", "mtm-jmp@0.2")
    assert list(tmp_path.iterdir()) == []


def test_run_inject_bad_spec_without_default_duration_hint(cli: Any, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A spec with no kind at all lists the kinds, so the user can pick one."""
    monkeypatch.chdir(tmp_path)
    res = cli("run", "--duration", "0.5", "--inject", "@1:0.5")
    line = _assert_refused(res, "kinds:", "@1:0.5")
    assert "image-stall" in line and "patient-jump" in line
    assert list(tmp_path.iterdir()) == []


def test_run_inject_kind_is_case_insensitive_but_not_misparsed() -> None:
    """Control: the parser behind --inject accepts the forms the help text promises."""
    from pcle_cli.profile.faults import parse_faults

    faults = parse_faults(["Image-Stall@2:0.5", "qp-fail@250ms:50ms", " mtm-jump @ 1 "])
    assert [(f.kind, f.t_s, f.duration_s) for f in faults] == [
        ("qp-fail", pytest.approx(0.25), pytest.approx(0.05)), ("mtm-jump", 1.0, 0.2), ("image-stall", 2.0, 0.5)]
