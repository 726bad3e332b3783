"""``pcle stress`` (issue 6): deterministic trial draws, --jobs independence, JSON shape, bad input.

The simulated part is one tiny stress run (2 trials per hybrid framework, 3 s each) done
twice: serially through the library and with ``--jobs 2`` through the CLI; every per-trial
result and the JSON summary must agree exactly.
"""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from cli_support import one_error_line

import pcle_cli.studies.stress as stress_mod
from pcle_cli.errors import ConfigError
from pcle_cli.profile.faults import FAULT_KINDS
from pcle_cli.studies.stress import DEFAULT_FRAMEWORKS, applicable_kinds, draw_trials, run_stress, summarise

HYBRIDS = ("hybrid-cooperative", "hybrid-teleop")
TINY = {"trials": 2, "seed": 5, "duration_s": 3.0}
ROW_KEYS = {"contacts", "min_clearance_um", "faults_injected", "faults_handled"}


# --------------------------------------------------------------------------- trial draws


def test_draw_is_deterministic_for_a_seed() -> None:
    a = draw_trials(DEFAULT_FRAMEWORKS, 6, seed=11)
    b = draw_trials(DEFAULT_FRAMEWORKS, 6, seed=11)
    assert a == b
    c = draw_trials(DEFAULT_FRAMEWORKS, 6, seed=12)
    assert [s.seed for s in a] != [s.seed for s in c]
    assert [s.faults for s in a] != [s.faults for s in c]


def test_draw_of_more_trials_extends_the_fewer() -> None:
    """Trial i of a framework does not depend on how many trials are asked for."""
    few = draw_trials(HYBRIDS, 3, seed=2)
    many = draw_trials(HYBRIDS, 7, seed=2)
    assert many[: len(few)] == few


def test_draw_layout_and_ranges() -> None:
    duration_s = 5.0
    specs = draw_trials(DEFAULT_FRAMEWORKS, 10, seed=0, duration_s=duration_s)
    assert len(specs) == 10 * len(DEFAULT_FRAMEWORKS)
    assert [s.index for s in specs] == list(range(len(specs)))
    # Interleaved: every prefix of len(frameworks) covers every framework once.
    assert [s.framework for s in specs[: len(DEFAULT_FRAMEWORKS)]] == list(DEFAULT_FRAMEWORKS)
    lateral = {"cooperative": "admittance", "hybrid-cooperative": "admittance", "teleop": "teleop",
               "hybrid-teleop": "teleop"}
    for s in specs:
        assert s.duration_s == duration_s
        assert 550.0 <= s.start_clearance_um <= 900.0
        assert 0 <= s.world_seed < stress_mod.WORLD_SEED_POOL
        assert 1 <= len(s.faults) <= 2
        assert [f.t_s for f in s.faults] == sorted(f.t_s for f in s.faults)
        kinds = applicable_kinds(lateral[s.framework])
        for f in s.faults:
            assert f.kind in kinds, (s.framework, f.kind)
            assert 1.0 <= f.t_s <= duration_s - 1.5
            assert f.duration_s > 0
            if f.kind == "patient-jump":
                assert 100e-6 <= f.magnitude <= 400e-6
            else:
                assert f.magnitude == FAULT_KINDS[f.kind].default_magnitude
        assert s.overrides["patient.kind"] in ("sinusoid", "none")
        assert 20.0 <= s.overrides["operator.tremor_um"] <= 150.0
        assert 0.4 <= s.overrides["task.side_mm"] <= 1.0
    # No MTM faults on the cooperative side, no F/T faults on the teleoperated side.
    coop_kinds = {f.kind for s in specs if lateral[s.framework] == "admittance" for f in s.faults}
    tele_kinds = {f.kind for s in specs if lateral[s.framework] == "teleop" for f in s.faults}
    assert not coop_kinds & {"mtm-stall", "mtm-jump"}
    assert not tele_kinds & {"force-stall"}


def test_framework_named_twice_is_stressed_once() -> None:
    """Regression: ``-f X -f X`` drew 2N trials for X while the summary said N."""
    assert draw_trials(("hybrid-teleop", "hybrid-teleop"), 3, seed=1) == draw_trials(("hybrid-teleop",), 3, seed=1)


def test_draw_refuses_bad_numbers() -> None:
    with pytest.raises(ConfigError, match="--trials"):
        draw_trials(HYBRIDS, 0, seed=0)
    with pytest.raises(ConfigError, match="3 s"):
        draw_trials(HYBRIDS, 1, seed=0, duration_s=2.0)
    with pytest.raises(ConfigError, match="--jobs"):
        run_stress(HYBRIDS, 1, seed=0, jobs=0)


# --------------------------------------------------------------------------- summary


def _fault(kind: str, handled: bool) -> dict[str, Any]:
    return {"fault": f"{kind}@1:0.1", "kind": kind, "handled": handled}


def test_summarise_counts_contacts_clearance_and_faults() -> None:
    results = [
        {"index": 0, "framework": "a", "contacts": 0, "min_clearance_um": 120.5, "faults": [_fault("qp-fail", True)]},
        {"index": 1, "framework": "b", "contacts": 2, "min_clearance_um": 0.0,
         "faults": [_fault("mtm-jump", False), _fault("image-stall", True)]},
        {"index": 2, "framework": "a", "contacts": 1, "min_clearance_um": 33.25,
         "faults": [_fault("qp-fail", True), _fault("image-blank", False)]},
        {"index": 3, "framework": "b", "contacts": 0, "min_clearance_um": math.inf, "faults": []},
    ]
    out = summarise(results, ("a", "b"), 2)
    assert out["trials"] == 2
    a, b = out["by_framework"]["a"], out["by_framework"]["b"]
    assert (a["contacts"], a["trials_with_contact"], a["min_clearance_um"]) == (1, 1, 33.25)
    assert (a["faults_injected"], a["faults_handled"], a["unhandled"]) == (3, 2, ["image-blank@1:0.1"])
    assert a["by_kind"] == {"image-blank": 1, "qp-fail": 2}
    assert (b["contacts"], b["trials_with_contact"], b["min_clearance_um"]) == (2, 1, 0.0)
    assert (b["faults_injected"], b["faults_handled"]) == (2, 1)
    assert (a["faults_masked"], b["faults_masked"]) == (0, 0)


def test_summarise_counts_masked_faults_apart() -> None:
    masked = {**_fault("image-saturated", True), "response": "masked", "masked_by": ["image-blank@1:0.5"]}
    out = summarise([{"index": 0, "framework": "a", "contacts": 0, "min_clearance_um": 50.0,
                      "faults": [masked, {**_fault("image-blank", True), "masked_by": []}]}], ("a",), 1)
    a = out["by_framework"]["a"]
    assert (a["faults_injected"], a["faults_handled"], a["faults_masked"], a["unhandled"]) == (2, 2, 1, [])


def _stall_report(latched_fault: bool, retract: bool) -> dict[str, Any]:
    """Feed a FaultTracker an image stall past the frame timeout, 5 ms control ticks."""
    from pcle_cli.profile.faults import Fault
    from pcle_cli.trial.faults import FaultTracker

    faults = (Fault("qp-fail", 0.1, 0.02), Fault("image-stall", 0.5, 0.432))
    tracker = FaultTracker(faults, control_dt_s=0.005, frame_timeout_s=0.2)
    for k in range(240):
        t_s = k * 0.005
        causes: set[str] = set()
        if 0.1 <= t_s < 0.12:
            causes.add("qp-failed")
        if 0.5 + 2 / 60 <= t_s < 0.932:
            causes.add("frame-stale" if t_s < 0.7 else "frame-timeout")
        if latched_fault and t_s >= 0.11:
            state, responses = "FAULT", frozenset({"zero"})
        elif retract and 0.7 <= t_s < 0.932:
            state, responses = "RETRACT", frozenset({"stop-axial"})
        else:
            state = "ENABLED"
            responses = frozenset({"stop-axial"} if "frame-stale" in causes or "frame-timeout" in causes else set())
        tracker.update(t_s, frozenset(causes), responses, state, 500e-6)
    return {r["kind"]: r for r in tracker.report()}["image-stall"]


def test_image_stall_while_fault_latched_is_handled() -> None:
    """Regression (found by ``pcle stress --trials 40``, hybrid-cooperative, spec index 36): an image
    stall past the frame timeout that struck while FAULT was latched (after a qp-fail) was
    reported unhandled because RETRACT never came, although zero velocity held throughout."""
    assert _stall_report(latched_fault=True, retract=False)["handled"] is True
    assert _stall_report(latched_fault=False, retract=True)["handled"] is True
    # Control: ENABLED with stop-axial only, never RETRACT past the timeout, is not handled.
    assert _stall_report(latched_fault=False, retract=False)["handled"] is False


# --------------------------------------------------------------------------- tiny run, --jobs 1 vs 2


@pytest.fixture(scope="module")
def tiny_runs() -> dict[str, Any]:
    """The same tiny stress run serially (library) and with --jobs 2 (CLI, --json)."""
    from typer.testing import CliRunner

    from pcle_cli.cli import app

    serial: list[dict[str, Any]] = []
    serial_out = run_stress(HYBRIDS, TINY["trials"], TINY["seed"], jobs=1, duration_s=TINY["duration_s"],
                            on_result=serial.append)
    parallel: list[dict[str, Any]] = []
    original = stress_mod.run_stress

    def _recording(*args: Any, on_result: Any = None, **kwargs: Any) -> dict[str, Any]:
        def _both(res: dict[str, Any]) -> None:
            parallel.append(res)
            if on_result is not None:
                on_result(res)
        return original(*args, on_result=_both, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(stress_mod, "run_stress", _recording)
    try:
        res = CliRunner().invoke(app, ["stress", "--framework", HYBRIDS[0], "-f", HYBRIDS[1],
                                       "--trials", str(TINY["trials"]), "--jobs", "2", "--seed", str(TINY["seed"]),
                                       "--duration", str(TINY["duration_s"]), "--json"])
    finally:
        mp.undo()
    assert res.exit_code == 0, (res.stdout, res.stderr, res.exception)
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stdout
    return {"serial": serial, "serial_out": serial_out, "parallel": parallel, "cli_out": json.loads(lines[0])}


def test_results_do_not_depend_on_jobs(tiny_runs: dict[str, Any]) -> None:
    serial = sorted(tiny_runs["serial"], key=lambda r: r["index"])
    parallel = sorted(tiny_runs["parallel"], key=lambda r: r["index"])
    assert [r["index"] for r in serial] == list(range(TINY["trials"] * len(HYBRIDS)))
    assert parallel == serial  # every trial bit for bit: contacts, clearance, every fault report
    untimed = {k: v for k, v in tiny_runs["cli_out"].items() if k != "timing"}  # wall and CPU seconds differ
    assert untimed == {k: v for k, v in tiny_runs["serial_out"].items() if k != "timing"}
    assert tiny_runs["cli_out"]["timing"]["engine"] == "processes" and tiny_runs["cli_out"]["missing"] == []


def test_tiny_run_matches_its_draw(tiny_runs: dict[str, Any]) -> None:
    specs = draw_trials(HYBRIDS, TINY["trials"], TINY["seed"], TINY["duration_s"])
    for spec, res in zip(specs, sorted(tiny_runs["serial"], key=lambda r: r["index"]), strict=True):
        assert res["framework"] == spec.framework
        assert [f["fault"] for f in res["faults"]] == [f.spec() for f in spec.faults]
        assert res["contacts"] >= 0 and res["min_clearance_um"] > 0


def test_json_shape(tiny_runs: dict[str, Any]) -> None:
    out = tiny_runs["cli_out"]
    assert {"trials", "by_framework"} <= set(out)
    assert out["trials"] == TINY["trials"]
    assert list(out["by_framework"]) == list(HYBRIDS)
    specs = draw_trials(HYBRIDS, TINY["trials"], TINY["seed"], TINY["duration_s"])
    for name, row in out["by_framework"].items():
        assert ROW_KEYS <= set(row), set(row)
        assert isinstance(row["contacts"], int) and row["contacts"] >= 0
        assert isinstance(row["min_clearance_um"], float) and row["min_clearance_um"] > 0
        injected = sum(len(s.faults) for s in specs if s.framework == name)
        assert row["faults_injected"] == injected
        assert isinstance(row["faults_handled"], int) and 0 <= row["faults_handled"] <= injected
        rs = [r for r in tiny_runs["serial"] if r["framework"] == name]
        assert row["min_clearance_um"] == round(min(r["min_clearance_um"] for r in rs), 3)
        assert row["faults_handled"] == sum(f["handled"] for r in rs for f in r["faults"])


# --------------------------------------------------------------------------- CLI bad input


def _assert_one_error_line(res: Any, needle: str) -> None:
    line = one_error_line(res)  # exit 2, one error line, nothing else on stderr
    assert res.stdout.strip() == ""
    assert needle in line, line


@pytest.mark.parametrize("args, needle", [
    pytest.param(("--trials", "0"), "--trials", id="trials-0"),
    pytest.param(("--trials", "many"), "--trials", id="trials-nan"),
    pytest.param(("--jobs", "0"), "--jobs", id="jobs-0"),
    pytest.param(("--seed", "-1"), "--seed", id="seed-negative"),
    pytest.param(("--duration", "2"), "--duration", id="duration-short"),
    pytest.param(("--framework", "hybrid-telop"), "did you mean hybrid-teleop", id="framework-typo"),
    pytest.param(("--framework", "nonsense"), "unknown framework 'nonsense'", id="framework-unknown"),
    pytest.param(("--framework", "manual"), "commands no robot", id="framework-freehand"),
])
def test_stress_bad_input_exits_2_with_one_line(cli: Any, args: tuple[str, ...], needle: str) -> None:
    _assert_one_error_line(cli("stress", *args, "--json"), needle)
