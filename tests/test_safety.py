"""The safety monitor at library level: states, watchdog timing, validation, limits (no PyBullet)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pcle_cli.control.safety import SafetyLimits, SafetyMonitor, frame_flags
from pcle_cli.frameworks.base import Observation
from pcle_cli.profile import SafetyConfig

DT = 0.005
FRAME_DT = 1 / 60
LIMITS = SafetyLimits(np.array([-0.02, -0.02, -0.04, -0.5, -3.1416]), np.array([0.02, 0.02, 0.02, 0.5, 3.1416]),
                      np.array([0.005, 0.005, 0.005, 0.5, 1.0]), 0.07, 3e-6)
DOWN = np.diag([1.0, -1.0, -1.0])  # optical axis -z


def obs(t: float, **kw) -> Observation:
    base = dict(t_s=t, q=np.zeros(5), qd=np.zeros(5), tip_p=np.zeros(3), tip_R=DOWN, wrench_ee=np.zeros(6),
                wrench_t_s=t, mtm_p=np.zeros(3), mtm_R=np.eye(3), mtm_v=np.zeros(3), mtm_t_s=t, pedal=False,
                frame=np.full((8, 8), 0.4, np.float32) + np.eye(8, dtype=np.float32) * 0.2, frame_t_s=t,
                frame_index=int(t * 60), frame_cr=0.4)
    base.update(kw)
    return Observation(**base)


def monitor(lateral: str = "teleop", **cfg) -> tuple[SafetyMonitor, list]:
    events: list = []
    m = SafetyMonitor(SafetyConfig(**cfg), LIMITS, DT, FRAME_DT, lateral=lateral,
                      on_event=lambda t, kind, **d: events.append((t, kind, d)))
    m.enable(0.0)
    return m, events


def tick(m: SafetyMonitor, o: Observation, xd: np.ndarray, mode: str = "gradient") -> tuple[np.ndarray, np.ndarray]:
    seen = m.pre_step(o)
    v = m.command(o, None if seen is None else xd, mode)
    qd = np.concatenate([v[:3], [0.0, 0.0]])  # a Jacobian-free stand-in for the QP
    return v, m.joint_velocity(o, qd, True)


ADVANCE = np.array([0.0, 0.0, -1e-3, 0, 0, 0])  # 1 mm/s towards the tissue
LATERAL = np.array([1e-3, 0.0, 0.0, 0, 0, 0])


def test_states_are_logged_with_time_and_cause() -> None:
    m, events = monitor()
    assert m.state == "ENABLED" and events[0][1] == "safety_state" and events[0][2]["cause"] == "enabled"
    m.fault(1.25, "test")
    assert m.state == "FAULT" and m.transitions[-1] == {"t_s": 1.25, "from": "ENABLED", "to": "FAULT", "cause": "test"}


def test_stale_frame_stops_axial_after_two_periods_then_retracts_at_200ms() -> None:
    m, _ = monitor()
    t = 0.0
    ok = tick(m, obs(t, frame_t_s=0.0), ADVANCE + LATERAL)[0]
    assert ok[2] < 0  # fresh frame: the advance passes (bounded)
    v, _ = tick(m, obs(0.035, frame_t_s=0.0), ADVANCE + LATERAL)
    assert "stop-axial" in m.responses and v[2] == 0.0 and v[0] == pytest.approx(1e-3)
    tick(m, obs(0.030, frame_t_s=0.0), ADVANCE)
    assert "frame-stale" not in m.causes  # 30 ms < 2 periods
    tick(m, obs(0.205, frame_t_s=0.0), ADVANCE)
    assert m.state == "RETRACT"
    v, _ = tick(m, obs(0.21, frame_t_s=0.0), ADVANCE)
    assert v[2] > 0 and v[0] == 0.0  # straight up the probe axis
    tick(m, obs(0.3, frame_t_s=0.0, tip_p=np.array([0, 0, 300e-6])), ADVANCE)
    assert m.state == "HOLD"
    tick(m, obs(0.4, frame_t_s=0.4), ADVANCE)
    tick(m, obs(0.51, frame_t_s=0.51), ADVANCE)
    assert m.state == "ENABLED"


@pytest.mark.parametrize("lateral, field", [("admittance", "wrench_t_s"), ("teleop", "mtm_t_s")])
def test_silent_stream_stops_lateral_at_30ms(lateral: str, field: str) -> None:
    m, _ = monitor(lateral)
    v, _ = tick(m, obs(0.025, **{field: 0.0}), LATERAL)
    assert v[0] > 0
    v, _ = tick(m, obs(0.030, **{field: 0.0}), LATERAL)
    assert v[0] == 0.0 and "stop-lateral" in m.responses


def test_nan_input_is_rejected_and_framework_not_stepped() -> None:
    m, events = monitor("admittance")
    o = obs(0.1, wrench_ee=np.array([np.nan, 0, 0, 0, 0, 0]))
    assert m.pre_step(o) is None
    assert np.all(m.command(o, None) == 0) and np.all(m.joint_velocity(o, np.ones(5), True) == 0)
    assert any(k == "input_rejected" and d["fields"] == ["wrench_ee"] for _, k, d in events)


def test_nan_command_gives_zero() -> None:
    m, _ = monitor()
    o = obs(0.1)
    m.pre_step(o)
    assert np.all(m.command(o, np.full(6, np.inf)) == 0) and "nonfinite-command" in m._pending


def test_three_failed_qps_in_a_row_fault() -> None:
    m, _ = monitor()
    for k in range(3):
        o = obs(0.1 + k * DT)
        m.pre_step(o)
        m.command(o, LATERAL)
        assert np.all(m.joint_velocity(o, None, False, "x") == 0)
        assert m.state == ("FAULT" if k == 2 else "ENABLED")


def test_blocked_joint_faults() -> None:
    m, _ = monitor()
    tick(m, obs(0.0), LATERAL)
    tick(m, obs(DT, q=np.array([31e-6, 0, 0, 0, 0])), LATERAL)
    assert m.state != "FAULT"  # following the setpoint
    tick(m, obs(2 * DT, q=np.array([5e-6, 0, 0, 0, 0])), LATERAL)  # lags 10 um... fine
    for k in range(3, 12):
        tick(m, obs(k * DT, q=np.zeros(5)), LATERAL)  # jammed at 0 while commanded at 1 mm/s
    assert m.state == "FAULT" and m.state_cause == "joint-block"


def test_framework_exception_faults_with_trace() -> None:
    m, events = monitor()
    try:
        raise RuntimeError("boom")
    except RuntimeError as exc:
        m.framework_failed(0.5, exc)
    assert m.state == "FAULT"
    assert any(k == "safety_fault" and "Traceback" in d["trace"] and "boom" in d["error"] for _, k, d in events)


def test_blank_and_saturated_frames_block_advance_but_not_retraction() -> None:
    cfg = SafetyConfig()
    assert frame_flags(np.zeros((8, 8)), cfg) == (True, False)
    assert frame_flags(np.ones((8, 8)), cfg) == (False, True)
    for frame in (np.zeros((8, 8), np.float32), np.ones((8, 8), np.float32)):
        m, _ = monitor()
        v, _ = tick(m, obs(0.1, frame=frame), ADVANCE + LATERAL)
        assert v[2] == 0.0 and "no-advance" in m.responses
        v, _ = tick(m, obs(0.105, frame=frame), -ADVANCE)
        assert v[2] > 0


def test_exploration_never_advances() -> None:
    m, _ = monitor()
    v, _ = tick(m, obs(0.1), ADVANCE, mode="explore")
    assert v[2] == 0.0 and "explore-guard" in m.causes


def test_axial_advance_bounded_per_tick() -> None:
    m, _ = monitor(max_axial_step_um=8.0)
    v, _ = tick(m, obs(0.1), np.array([0, 0, -5e-3, 0, 0, 0]))
    assert -v[2] * DT == pytest.approx(8e-6)


def test_joint_velocity_clipped_to_speed_and_position_limits() -> None:
    m, _ = monitor()
    o = obs(0.1, q=np.array([0.02 - 1e-6, 0, 0, 0, 0]))
    m.pre_step(o)
    m.command(o, LATERAL)
    qd = m.joint_velocity(o, np.array([1.0, -1.0, 0, 10.0, 0]), True)
    assert qd[0] * DT <= 1e-6 + 1e-15 and qd[1] == -0.005 and qd[3] == 0.5
    assert np.all(m.joint_target() <= LIMITS.q_upper)


def test_teleop_hold_presents_the_clutch() -> None:
    m, _ = monitor("teleop")
    tick(m, obs(0.0), LATERAL)
    seen = m.pre_step(obs(DT, mtm_p=np.array([0.0, 0.0, -0.02])))  # 20 mm in 5 ms: a jump
    assert m.state == "HOLD" and seen is not None and seen.pedal is True
    assert dataclasses.fields(seen) == dataclasses.fields(Observation)


# --------------------------------------------------------------------------- fast paths


def test_finite_fast_path_agrees_with_the_exact_check() -> None:
    from pcle_cli.control.safety import _finite, _finite_exact

    rng = np.random.default_rng(3)
    values = [np.nan, np.inf, -np.inf, 1e300, -1e300, 1e308, 0.5, -0.0]
    for _ in range(2000):
        arrays = []
        for shape in ((5,), (3,), (3, 3), (6,)):
            a = rng.uniform(-1, 1, shape)
            if rng.random() < 0.2:
                a.flat[rng.integers(a.size)] = rng.choice(values)
            arrays.append(a)
        scalars = [float(rng.choice(values)) if rng.random() < 0.1 else 0.25, None]
        assert _finite(*arrays, *scalars) == _finite_exact(*arrays, *scalars)
    assert _finite(np.array([1e308, 1e308])) is False  # an overflowing sum, as before
    assert _finite(np.array([1, 2], dtype=np.int64), 3) is True


def test_std_below_agrees_with_numpy_std() -> None:
    from pcle_cli.control.safety import _std_below

    rng = np.random.default_rng(4)
    for i in range(1500):
        shape = (int(rng.integers(1, 120)), int(rng.integers(1, 120)))
        img = (rng.uniform(0, 1) + 10 ** rng.uniform(-5, -0.5) * rng.standard_normal(shape)).astype(np.float32)
        if i % 3 == 0:
            img = np.clip(img, 0, None)
        threshold = float(10 ** rng.uniform(-4, -1))
        want = bool(float(img.std()) < threshold)
        assert _std_below(img, threshold) == want
        assert _std_below(img, threshold, float(np.sum(img))) == want


def _joint_velocity_reference(m: SafetyMonitor, out: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The array formulas of joint_velocity (clip to speed, then position limits; integrate the setpoint)."""
    lim = m.limits
    out = np.clip(out, -lim.qd_max, lim.qd_max)
    out = np.clip(out, np.minimum((lim.q_lower - q) / m.dt_s, 0.0), np.maximum((lim.q_upper - q) / m.dt_s, 0.0))
    q_cmd = q.clip(lim.q_lower, lim.q_upper) if m._q_cmd is None else m._q_cmd
    return out, np.clip(q_cmd + out * m.dt_s, lim.q_lower, lim.q_upper)


def test_joint_velocity_floats_bitwise_equal_to_array_formulas() -> None:
    rng = np.random.default_rng(5)
    m, _ = monitor()
    checked = 0
    for k in range(400):
        q = rng.uniform(LIMITS.q_lower * 1.05, LIMITS.q_upper * 1.05)
        if k % 7 == 0:
            q[rng.integers(5)] = LIMITS.q_upper[0]  # exactly at a limit: signed zeros
        qd = rng.normal(scale=0.5, size=5) * np.array([0.01, 0.01, 0.01, 1.0, 2.0])
        o = obs(k * DT, q=q)
        m.pre_step(o)
        m.command(o, LATERAL)
        want, want_cmd = _joint_velocity_reference(m, qd, q)
        if m.state in ("FAULT", "HOLD"):
            break
        got = m.joint_velocity(o, qd, True)
        assert got.tobytes() == want.tobytes()
        assert m.joint_target().tobytes() == want_cmd.tobytes()
        m._q_cmd = None  # start each tick from the measured q (no tracking-error fault)
        checked += 1
    assert checked == 400


def test_measured_tip_force_above_the_limit_retracts_then_holds() -> None:
    m, events = monitor(lateral="admittance", tip_force_limit_mn=7.5)
    push = np.array([0.0, 0.0, -6e-3])  # tip frame: the tissue pushes against the optical axis
    tick(m, obs(0.0, tip_force_n=push), ADVANCE)
    assert m.state == "ENABLED"  # 6 mN: below the limit
    tick(m, obs(0.005, tip_force_n=np.array([1e-3, 0.0, -8e-3])), ADVANCE)
    assert m.state == "RETRACT" and m.transitions[-1]["cause"] == "tip-force"
    assert any(k == "tip_force_limit" and d["force_mn"] == pytest.approx(8.062, abs=1e-3) for _, k, d in events)
    v, _ = tick(m, obs(0.01, tip_force_n=np.array([0.0, 0.0, -2e-3])), ADVANCE)
    assert v[2] > 0  # away from the tissue along the probe axis, whatever the framework asks
    tick(m, obs(0.2, tip_p=np.array([0, 0, 300e-6]), tip_force_n=np.zeros(3)), ADVANCE)
    assert m.state == "HOLD"
    tick(m, obs(0.25, tip_force_n=np.array([0.0, 0.0, -9e-3])), ADVANCE)
    tick(m, obs(0.36, tip_force_n=np.array([0.0, 0.0, -9e-3])), ADVANCE)
    assert m.state == "HOLD"  # still pressing: no release
    tick(m, obs(0.40, tip_force_n=np.zeros(3)), ADVANCE)
    tick(m, obs(0.51, tip_force_n=np.zeros(3)), ADVANCE)
    assert m.state == "ENABLED"
    tick(m, obs(0.52, tip_force_n=np.array([np.nan, 0.0, 0.0])), ADVANCE)
    assert "nonfinite-input" in m.causes  # a broken reading is rejected like any input


def test_without_a_tip_sensor_nothing_changes() -> None:
    a, ev_a = monitor(lateral="admittance")
    b, ev_b = monitor(lateral="admittance")
    for k in range(40):
        t = k * DT
        va = tick(a, obs(t), ADVANCE + LATERAL)
        vb = tick(b, obs(t, tip_force_n=None), ADVANCE + LATERAL)
        assert all(np.array_equal(x, y) for x, y in zip(va, vb))
    assert ev_a == ev_b and a.state == b.state and a.transitions == b.transitions


def test_plain_frameworks_have_no_image_guards_unless_switched_on() -> None:
    from pcle_cli.trial.loop import Trial, TrialOptions
    from pcle_cli.profile import load_profile

    for framework, switch, expect in (("cooperative", False, False), ("cooperative", True, True),
                                      ("hybrid-cooperative", False, True)):
        prof = load_profile("default", {"task.side_mm": 0.5, "safety.image_guards_plain": switch})
        trial = Trial(prof, TrialOptions(framework=framework, seed=0, duration_s=0.05))
        try:
            assert trial.monitor.image_guards is expect, (framework, switch)
        finally:
            trial.close()


def test_statistics_taken_at_acquisition_equal_those_of_the_frame_seen() -> None:
    """``frame_acquired`` (the loop's early statistics) gives the guards the same flags as computing them on arrival.

    A frame object other than the one acquired under that index is judged on its own pixels, so a stale entry
    cannot hide a blank or saturated frame.
    """
    structured = np.full((8, 8), 0.4, np.float32) + np.eye(8, dtype=np.float32) * 0.2
    for frame in (np.zeros((8, 8), np.float32), np.ones((8, 8), np.float32), structured):
        plain, early = monitor()[0], monitor()[0]
        early.frame_acquired(frame, 6)
        for m in (plain, early):
            tick(m, obs(0.1, frame=frame, frame_index=6), ADVANCE + LATERAL)
        assert early._frame_flags == plain._frame_flags == frame_flags(frame, SafetyConfig())
        assert early.responses == plain.responses
        assert early._acquired == {}  # used, then dropped
    m, _ = monitor()
    m.frame_acquired(structured, 6)  # statistics of a structured frame under index 6 ...
    v, _ = tick(m, obs(0.1, frame=np.zeros((8, 8), np.float32), frame_index=6), ADVANCE + LATERAL)
    assert m._frame_flags == (True, False) and v[2] == 0.0  # ... do not stand for another frame object


def test_one_pass_frame_statistics_give_the_numpy_decisions() -> None:
    """``frame_acquired``'s one-pass kernel: the same blank/saturated flags as :func:`frame_flags`, the sum as NumPy's.

    Pixels exactly at float32(saturated_level) count as NumPy's float32 comparison counts them.
    """
    cfg = SafetyConfig()
    rng = np.random.default_rng(3)
    level = np.float32(cfg.saturated_level)
    frames = [np.zeros((9, 9), np.float32), np.ones((9, 9), np.float32), rng.random((181, 181), dtype=np.float32),
              np.full((20, 20), level, np.float32), np.full((20, 20), np.nextafter(level, np.float32(0)), np.float32),
              np.full((30, 30), 0.3, np.float32) + rng.normal(0, 0.004, (30, 30)).astype(np.float32)]
    nan = rng.random((16, 16), dtype=np.float32)
    nan[3, 4] = np.nan
    frames.append(nan)
    for frame in frames:
        m = monitor()[0]
        total = m.frame_acquired(frame, 1)
        assert m._acquired[1][2] == frame_flags(frame, cfg), frame.flat[:3]
        if np.isfinite(frame).all():
            assert total == pytest.approx(float(np.sum(frame, dtype=np.float64)), rel=1e-12)
        else:
            assert not np.isfinite(total)
