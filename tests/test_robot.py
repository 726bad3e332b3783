"""The simulated SHER: kinematics against PyBullet and finite differences, tracking, limits, backlash."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from pcle_cli.profile import RobotConfig
from pcle_cli.sim.robot import SherRobot

CONFIGS = [
    np.zeros(5),
    np.array([0.003, -0.004, 0.001, 0.2, 0.7]),
    np.array([-0.01, 0.012, -0.02, -0.4, -2.5]),
    np.array([0.0, 0.0, 0.0, 0.45, 3.0]),
]


@pytest.fixture
def client():
    c = pb.connect(pb.DIRECT)
    pb.setGravity(0, 0, -9.81, physicsClientId=c)
    pb.setTimeStep(1.0 / 600.0, physicsClientId=c)
    pb.setPhysicsEngineParameter(numSolverIterations=50, physicsClientId=c)
    yield c
    pb.disconnect(physicsClientId=c)


def _robot(client: int, seed: int = 0, **cfg) -> SherRobot:
    cfg.setdefault("stepping", "pybullet")
    return SherRobot(client, RobotConfig(**cfg), np.random.default_rng(seed), physics_hz=600)


def _run(robot: SherRobot, ticks: int) -> None:
    for _ in range(ticks):
        robot.apply_control()
        if robot.exact:
            robot.step_exact()
        else:
            pb.stepSimulation(physicsClientId=robot.client)
        robot.mark_stepped()


def _rot_log(R: np.ndarray) -> np.ndarray:
    angle = np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-12:
        return np.zeros(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * angle / (2.0 * np.sin(angle))


def test_fk_matches_pybullet_link_state(client) -> None:
    robot = _robot(client)
    for q in CONFIGS:
        robot.reset(q)
        p, R = robot.tip_pose()
        pf, Rf = robot.fk(q)
        assert np.linalg.norm(p - pf) < 1e-7
        assert np.abs(R - Rf).max() < 1e-6
        hp, hR = robot.pybullet_handle_pose()
        hpf, hRf = robot.handle_fk(q)
        assert np.linalg.norm(hp - hpf) < 1e-7 and np.abs(hR - hRf).max() < 1e-6
        assert np.array_equal(robot.handle_pose()[0], hpf)


def test_tip_velocity_matches_pybullet_link_velocity(client) -> None:
    """The analytic lens velocity ``J(q) qd`` is PyBullet's link velocity (single precision)."""
    robot = _robot(client)
    robot.reset(CONFIGS[1])
    robot.set_joint_targets(CONFIGS[1] + np.array([1e-3, -1e-3, 5e-4, 0.05, 0.2]))
    _run(robot, 5)
    v, w = robot.tip_velocity()
    vp, wp = robot.pybullet_tip_velocity()
    assert np.linalg.norm(v) > 1e-3
    assert np.allclose(v, vp, atol=1e-7) and np.allclose(w, wp, atol=1e-6)


def test_exact_recurrence_replays_pybullet_motor() -> None:
    """The exact recurrence reaches PyBullet's joints for the same command path (far targets,
    rate and position limits), each robot alone in its own client."""
    q_end = {}
    for stepping in ("pybullet", "exact"):
        c = pb.connect(pb.DIRECT)
        try:
            pb.setGravity(0, 0, -9.81, physicsClientId=c)
            pb.setTimeStep(1.0 / 600.0, physicsClientId=c)
            pb.setPhysicsEngineParameter(numSolverIterations=50, physicsClientId=c)
            robot = _robot(c, stepping=stepping, seed=3)
            robot.reset(CONFIGS[1])
            robot.set_joint_targets(CONFIGS[2])
            _run(robot, 300)
            q_end[stepping] = robot.q()
        finally:
            pb.disconnect(physicsClientId=c)
    lever = RobotConfig().tilt_offset_m + RobotConfig().probe_length_m
    scale = np.array([1.0, 1.0, 1.0, lever, lever])  # angles as metres at the tip
    assert float((np.abs(q_end["exact"] - q_end["pybullet"]) * scale).max()) < 1e-9
    assert np.abs(q_end["exact"] - CONFIGS[1]).max() > 1e-3  # it moved


def test_home_pose_points_down(client) -> None:
    robot = _robot(client)
    p, R = robot.fk(np.zeros(5))
    cfg = robot.cfg
    assert np.allclose(R[:, 2], [0, 0, -1])
    assert p[2] == pytest.approx(cfg.base_height_m - cfg.tilt_offset_m - cfg.probe_length_m)


def test_jacobian_matches_finite_differences_and_pybullet(client) -> None:
    robot = _robot(client)
    eps = 1e-7
    for q in CONFIGS:
        J = robot.jacobian(q)
        assert J.shape == (6, 5)
        p0, R0 = robot.fk(q)
        Jn = np.zeros((6, 5))
        for k in range(5):
            dq = np.zeros(5)
            dq[k] = eps
            p1, R1 = robot.fk(q + dq)
            p2, R2 = robot.fk(q - dq)
            Jn[:3, k] = (p1 - p2) / (2 * eps)
            Jn[3:, k] = (_rot_log(R1 @ R0.T) - _rot_log(R2 @ R0.T)) / (2 * eps)
        assert np.allclose(J, Jn, atol=1e-6), np.abs(J - Jn).max()
        assert np.allclose(J, robot.pybullet_jacobian(q), atol=1e-9)


def test_tracks_a_target_to_a_micrometre(client) -> None:
    robot = _robot(client)
    target = np.array([0.001, -0.002, 0.0005, 0.1, 0.3])
    robot.set_joint_targets(target)
    _run(robot, 600)
    p, _ = robot.tip_pose()
    assert np.linalg.norm(p - robot.fk(robot.q_motor())[0]) < 1e-7  # PID steady state (asked: 1 um)
    # quantisation (<= 0.5 um) plus at most half the backlash (<= 1.5 um) per joint
    p_des, _ = robot.fk(target)
    assert np.linalg.norm(p - p_des) < 3.5e-6


def test_resolution_quantises_commands(client) -> None:
    robot = _robot(client, repeatability_um=0.0)
    target = np.array([12.34e-6, -7.71e-6, 3.5e-7, 0.0, 0.0])
    robot.set_joint_targets(target)
    _run(robot, 120)
    assert np.allclose(robot.q_motor()[:3], [12e-6, -8e-6, 0.0], atol=1e-12)
    assert np.allclose(robot.q()[:3], [12e-6, -8e-6, 0.0], atol=2e-7)


def test_position_limits_hold_under_far_commands(client) -> None:
    robot = _robot(client)
    lo, hi = robot.joint_limits()
    robot.set_joint_targets(np.full(5, 10.0))
    _run(robot, 4000)
    assert np.all(robot.q() <= hi + 1e-6)
    # it reaches the limit to within one resolution step plus the backlash
    assert np.all(robot.q() >= hi - robot.resolution() - robot.backlash)
    robot.set_joint_targets(np.full(5, -10.0))
    _run(robot, 8000)
    assert np.all(robot.q() >= lo - 1e-6)


def test_velocity_limits_hold_under_a_step_command(client) -> None:
    robot = _robot(client)
    vmax = robot.velocity_limits()
    robot.set_joint_targets(np.array([0.02, -0.02, -0.04, 0.5, 3.0]))
    prev = robot.q()
    worst = 0.0
    for _ in range(300):
        _run(robot, 1)
        q = robot.q()
        worst = max(worst, float(np.max(np.abs(robot.qd()) / vmax)))
        assert np.all(np.abs(q - prev) <= vmax / 600.0 * 1.02 + 1e-9)
        prev = q
    assert 0.9 < worst <= 1.02  # it does move at the limit, never above it


def test_backlash_shows_on_reversal_and_is_seeded(client) -> None:
    robot = _robot(client, seed=1)
    b = robot.backlash
    assert np.all(b[:3] <= 3e-6) and np.all(b[:3] >= 1.5e-6)
    x0 = 100e-6
    robot.set_joint_targets(np.array([x0 - 50e-6, 0, 0, 0, 0]))
    _run(robot, 120)
    robot.set_joint_targets(np.array([x0, 0, 0, 0, 0]))
    _run(robot, 120)
    from_below = robot.q()[0]
    robot.set_joint_targets(np.array([x0 + 50e-6, 0, 0, 0, 0]))
    _run(robot, 120)
    robot.set_joint_targets(np.array([x0, 0, 0, 0, 0]))
    _run(robot, 120)
    from_above = robot.q()[0]
    assert from_above - from_below == pytest.approx(b[0], abs=2e-7)
    again = _robot(client, seed=1)
    other = _robot(client, seed=2)
    assert np.array_equal(again.backlash, robot.backlash)
    assert not np.array_equal(other.backlash, robot.backlash)


def test_non_finite_target_refused(client) -> None:
    robot = _robot(client)
    with pytest.raises(ValueError):
        robot.set_joint_targets([np.nan, 0, 0, 0, 0])


def test_command_path_matches_the_array_formulas(client: int) -> None:
    """apply_control on floats gives the motor positions of the numpy formulas, bit for bit."""
    robot = _robot(client, seed=4)
    lo, hi = robot.joint_limits()
    vmax, step, half = robot.velocity_limits(), robot.resolution(), 0.5 * robot.backlash
    dt = robot.dt_s
    q0 = 0.5 * (lo + hi)
    robot.reset(q0)
    ref, out = q0.copy(), q0.copy()
    rng = np.random.default_rng(9)
    target = q0.copy()
    for tick in range(600):
        if tick % 3 == 0:  # a new target at the control rate, sometimes beyond a limit
            target = np.clip(q0 + rng.normal(0.0, 3e-4, 5) * (1.0 + 40.0 * (tick % 150 == 0)), lo, hi)
            robot.set_joint_targets(target)
        robot.apply_control()
        ref = ref + np.clip(target - ref, -vmax * dt, vmax * dt)
        inp = np.round(ref / step) * step
        out = np.clip(np.clip(out, inp - half, inp + half), lo, hi)
        assert robot.q_motor().tobytes() == out.tobytes()
        pb.stepSimulation(physicsClientId=robot.client)
        robot.mark_stepped()


def test_exact_stepping_agrees_with_pybullet_over_a_whole_trial() -> None:
    """``robot.stepping: exact`` (the motor recurrence) and ``pybullet`` (stepSimulation) give the
    same joints, to 1e-9 m at the tip, at every physics tick of a whole hybrid-teleop trial's
    joint commands (a 0.4 mm triangle, done in about 10 s).

    The commands are recorded once in closed loop and replayed open loop into both modes: in
    closed loop a 1e-12 m difference may move a command across one 1 um quantisation step of
    the motor path, and the two trials then differ by that step, which says nothing about the
    stepping itself."""
    from pcle_cli.profile import load_profile
    from pcle_cli.sim.world import World
    from pcle_cli.trial.loop import Trial, TrialOptions

    over = {"task": {"side_mm": 0.4}, "imaging": {"frame_px": 256}}
    prof = load_profile("default", {**over, "robot": {"stepping": "pybullet"}})
    commands: dict[int, np.ndarray] = {}
    trial = Trial(prof, TrialOptions(framework="hybrid-teleop", seed=0, duration_s=30.0))
    try:
        robot = trial.world.robot
        control_tick = trial._control_tick

        def record() -> None:
            # every control tick sends a target (set_joint_targets, or the velocity chain's kernel):
            # the clipped target it left is the command (clipping it again changes nothing)
            control_tick()
            commands[trial.world.tick] = robot.q_target()

        trial._control_tick = record  # type: ignore[method-assign]
        assert trial.run().done
        n_ticks = trial.world.tick
    finally:
        trial.close()
    assert len(commands) > 1000
    q: dict[str, np.ndarray] = {}
    for mode in ("pybullet", "exact"):
        world = World(load_profile("default", {**over, "robot": {"stepping": mode}}), seed=7, with_mtm=False)
        try:
            out = np.empty((n_ticks, 5))
            for tick in range(n_ticks):
                if tick in commands:
                    world.robot.set_joint_targets(commands[tick])
                world.step()
                out[tick] = world.robot.q()
            q[mode] = out
        finally:
            world.close()
    lever = RobotConfig().tilt_offset_m + RobotConfig().probe_length_m
    err = np.abs(q["pybullet"] - q["exact"]) * np.array([1.0, 1.0, 1.0, lever, lever])
    assert float(err.max()) < 1e-9
    assert float(np.ptp(q["exact"][:, :3], axis=0).max()) > 1e-4  # the joints did move over the trial


def test_kinematics_kernel_equals_the_written_products(client) -> None:
    """fk / handle_fk / jacobian (the kinematics kernel) against the products written out in numpy,
    to rounding (1e-15 m, 1e-15); each call hands out a copy."""
    robot = _robot(client)
    cfg = robot.cfg

    def rx(a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])

    def rz(a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    flip = np.diag([1.0, -1.0, -1.0])
    rng = np.random.default_rng(3)
    qs = [np.zeros(5), -np.zeros(5)] + [np.r_[rng.normal(0, 1e-3, 3), (0.0, 0.0) if i % 2 else rng.normal(0, 0.3, 2)]
                                        for i in range(40)]
    for q in qs:
        carriage = np.array([q[0], q[1], cfg.base_height_m + q[2]])
        r_tilt = rx(float(q[3]))
        R = r_tilt @ rz(float(-q[4])) @ flip
        for got, arm in ((robot.fk(q), robot.lever_m), (robot.handle_fk(q), cfg.tilt_offset_m)):
            p_want = carriage + r_tilt @ np.array([0.0, 0.0, -arm])
            np.testing.assert_allclose(got[0], p_want, rtol=0.0, atol=1e-15)
            np.testing.assert_allclose(got[1], R, rtol=0.0, atol=1e-15)
            got[1][0, 0] = 7.0  # a caller's copy: the kernel's buffers stay intact
        c, s, lever = math.cos(q[3]), math.sin(q[3]), robot.lever_m
        J_want = np.array([[1, 0, 0, 0, 0], [0, 1, 0, lever * c, 0], [0, 0, 1, lever * s, 0],
                           [0, 0, 0, 1, 0], [0, 0, 0, 0, s], [0, 0, 0, 0, -c]], dtype=float)
        J = robot.jacobian(q)
        np.testing.assert_allclose(J, J_want, rtol=0.0, atol=1e-15)
        J[1, 3] = 7.0  # a caller's copy
        np.testing.assert_allclose(robot.jacobian(q), J_want, rtol=0.0, atol=1e-15)
