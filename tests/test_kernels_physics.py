"""The physics kernels (robot_kernels, tissue_kernels) against the Python code they replace.

- The SHER's command path and exact motor step: the previous per-joint Python-float code, kept
  verbatim here, gives the same bits (the kernel does the same IEEE operations in the same order).
- The kinematics kernel: PyBullet's link states and ``calculateJacobian`` (the URDF, the model of
  record) and central finite differences of the forward kinematics (robotics-toolbox style:
  positions by differences, angular velocity by ``vee(dR R^T)``), over the joint range.
- The clearance: the compiled one-bracket query (from the robot's kinematics buffer and from
  base-frame arrays) against the Python sampled path, to the root's tolerance.
- A frame's inputs (``lens_frame_inputs``, through ``World._anchored_inputs``): at every frame of a
  trial with patient motion, the same bits as the NumPy code (``World._imaging_inputs_numpy``).
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from pcle_cli.profile import RobotConfig, load_profile
from pcle_cli.sim import tissue_kernels as tk
from pcle_cli.sim.robot import SherRobot
from pcle_cli.sim.tissue import RetinaSurface
from pcle_cli.sim.world import World


@pytest.fixture
def client():
    c = pb.connect(pb.DIRECT)
    pb.setGravity(0, 0, -9.81, physicsClientId=c)
    pb.setTimeStep(1.0 / 600.0, physicsClientId=c)
    yield c
    pb.disconnect(physicsClientId=c)


# ---------------------------------------------------------------- the previous code (reference)
class RefCommandPath:
    """The previous SherRobot command path and exact recurrence on Python floats (verbatim)."""

    def __init__(self, robot: SherRobot, q0: np.ndarray) -> None:
        self.cfg, self.dt_s, self.exact = robot.cfg, robot.dt_s, True
        lo, hi = robot.joint_limits()
        vmax = robot.velocity_limits()
        self._joint_consts = tuple(zip((vmax * self.dt_s).tolist(), robot.resolution().tolist(),
                                       (0.5 * robot.backlash).tolist(), lo.tolist(), hi.tolist(), vmax.tolist()))
        self._vmax_l = vmax.tolist()
        self._lower_l, self._upper_l = lo.tolist(), hi.tolist()
        self._target_l, self._ref_l, self._out_l = q0.tolist(), q0.tolist(), q0.tolist()
        self._xq, self._xqd, self._vel_l = q0.tolist(), [0.0] * 5, [0.0] * 5
        self._blocked: tuple[int, float] | None = None

    def set_joint_targets(self, q_des: np.ndarray) -> None:
        out = []
        for v, lo, hi in zip(q_des.tolist(), self._lower_l, self._upper_l):
            v = v if v > lo else lo
            out.append(v if v < hi else hi)
        self._target_l = out

    def apply_control(self) -> None:
        target, ref_l, out_l = self._target_l, self._ref_l, self._out_l
        vel_l = [0.0] * 5
        blocked = self._blocked
        dt = self.dt_s
        feedforward = self.cfg.velocity_feedforward
        for k, (ms, step, half, lo, hi, vm) in enumerate(self._joint_consts):
            r = ref_l[k] + min(max(target[k] - ref_l[k], -ms), ms)
            n = round(r / step)
            inp = (float(n) if n else math.copysign(0.0, r / step)) * step
            o = min(max(out_l[k], inp - half), inp + half)
            o = min(max(o, lo), hi)
            if blocked is not None and blocked[0] == k:
                o = blocked[1]
            if feedforward:
                vel_l[k] = min(max((o - out_l[k]) / dt, -vm), vm)
            ref_l[k], out_l[k] = r, o
        self._vel_l = vel_l

    def step_exact(self) -> None:
        c = self.cfg
        kp, kd, dt = c.pid_position_gain, c.pid_velocity_gain, self.dt_s
        q_l, qd_l = self._xq, self._xqd
        for k, (o, vt, vm) in enumerate(zip(self._out_l, self._vel_l, self._vmax_l)):
            q, v = q_l[k], qd_l[k]
            rhs = kp * ((o - q) / dt) + v + kd * (vt - v)
            rhs = vm if rhs > vm else (-vm if rhs < -vm else rhs)
            qd_l[k] = rhs
            q_l[k] = q + dt * rhs


def _bits(a: object) -> bytes:
    return np.asarray(a, dtype=float).tobytes()


@pytest.mark.parametrize("feedforward", [False, True])
def test_command_path_and_exact_step_equal_the_python_float_code(client: int, feedforward: bool) -> None:
    """advance_exact (one kernel) and apply_control + step_exact give the previous code's bits at
    every tick: rate limits, limits, quantiser ties and signed zeros, backlash, a jammed joint."""
    cfg = RobotConfig(stepping="exact", velocity_feedforward=feedforward, pid_position_gain=0.9,
                      pid_velocity_gain=0.7)
    fused = SherRobot(client, cfg, np.random.default_rng(4), physics_hz=600)
    split = SherRobot(client, cfg, np.random.default_rng(4), physics_hz=600)
    lo, hi = fused.joint_limits()
    step = fused.resolution()
    q0 = np.array([0.0, -0.0, 1e-3, 0.0, 0.1])
    for robot in (fused, split):
        robot.reset(q0)
    ref = RefCommandPath(fused, np.clip(q0, lo, hi))
    rng = np.random.default_rng(11)
    moved = 0.0
    for tick in range(1500):
        if tick % 3 == 0:
            kind = tick % 7
            if kind == 0:  # far beyond the limits
                target = rng.normal(0.0, 1.0, 5)
            elif kind == 1:  # exact half steps of the quantiser (ties to even) and signed zeros
                target = np.round(ref._xq / step) * step + 0.5 * step * rng.choice([-1.0, 1.0], 5)
                target[rng.integers(5)] = -0.0
            else:
                target = np.asarray(ref._xq) + rng.normal(0.0, 2e-5, 5) * np.array([1, 1, 1, 20, 20])
            for robot in (fused, split):
                robot.set_joint_targets(target)
            ref.set_joint_targets(target)
        if tick == 600:  # a jammed joint (fault injection), freed later
            for robot in (fused, split):
                robot.block_joint(1)
            ref._blocked = (1, float(ref._xq[1]))
        if tick == 900:
            for robot in (fused, split):
                robot.block_joint(None)
            ref._blocked = None
        fused.advance_exact()
        split.apply_control()
        split.step_exact()
        split.mark_stepped()
        ref.apply_control()
        ref.step_exact()
        for robot in (fused, split):
            assert _bits(robot.q_target()) == _bits(ref._target_l)
            assert _bits(robot.q_motor()) == _bits(ref._out_l), tick
            assert _bits(robot.q()) == _bits(ref._xq), tick
            assert _bits(robot.qd()) == _bits(ref._xqd), tick
        moved = max(moved, float(np.abs(fused.q() - q0).max()))
    assert moved > 1e-3


def test_non_finite_and_odd_targets(client: int) -> None:
    robot = SherRobot(client, RobotConfig(stepping="exact"), np.random.default_rng(0), physics_hz=600)
    before = robot.q_target()
    for bad in ([math.nan, 0, 0, 0, 0], np.array([0, 0, math.inf, 0, 0])):
        with pytest.raises(ValueError):
            robot.set_joint_targets(bad)
        assert _bits(robot.q_target()) == _bits(before)  # nothing written
    robot.set_joint_targets([1, 2, 3, 4, 5])  # a list of ints
    lo, hi = robot.joint_limits()
    assert _bits(robot.q_target()) == _bits(np.clip([1.0, 2, 3, 4, 5], lo, hi))
    strided = np.zeros(10)[::2]  # a non-contiguous array
    robot.set_joint_targets(strided)
    assert _bits(robot.q_target()) == _bits(np.clip(np.zeros(5), lo, hi))


# ---------------------------------------------------------------- kinematics
def _vee_log(R: np.ndarray) -> np.ndarray:
    angle = math.acos(min(1.0, max(-1.0, (np.trace(R) - 1.0) / 2.0)))
    if angle < 1e-12:
        return np.zeros(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * angle / (2.0 * math.sin(angle))


def test_kinematics_kernel_against_pybullet_and_finite_differences(client: int) -> None:
    robot = SherRobot(client, RobotConfig(stepping="pybullet"), np.random.default_rng(0), physics_hz=600)
    lo, hi = robot.joint_limits()
    rng = np.random.default_rng(5)
    eps = 1e-7
    for q in [0.5 * (lo + hi), lo, hi, *rng.uniform(lo, hi, size=(40, 5))]:
        robot.reset(q)
        p, R = robot.tip_pose()  # kernel, at the joint state read from PyBullet
        lp = pb.getLinkState(robot.body, robot.tip_link, computeForwardKinematics=True, physicsClientId=client)
        Rp = np.asarray(pb.getMatrixFromQuaternion(lp[5]), dtype=float).reshape(3, 3)
        assert np.linalg.norm(p - np.asarray(lp[4])) < 1e-7 and np.abs(R - Rp).max() < 1e-6
        hp, hR = robot.handle_pose()
        hpp, hRp = robot.pybullet_handle_pose()
        assert np.linalg.norm(hp - hpp) < 1e-7 and np.abs(hR - hRp).max() < 1e-6
        np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0.0, atol=1e-15)
        J = robot.jacobian()
        np.testing.assert_allclose(J, robot.pybullet_jacobian(q), rtol=0.0, atol=1e-9)
        np.testing.assert_array_equal(J, robot.jacobian(q))  # at the state and at a given q alike
        Jn = np.zeros((6, 5))
        for k in range(5):
            dq = np.zeros(5)
            dq[k] = eps
            p1, R1 = robot.fk(q + dq)
            p2, R2 = robot.fk(q - dq)
            Jn[:3, k] = (p1 - p2) / (2 * eps)
            Jn[3:, k] = (_vee_log(R1 @ R.T) - _vee_log(R2 @ R.T)) / (2 * eps)
        np.testing.assert_allclose(J, Jn, rtol=0.0, atol=1e-7)


def test_tip_velocity_is_J_qd_and_reads_are_copies(client: int) -> None:
    robot = SherRobot(client, RobotConfig(stepping="exact"), np.random.default_rng(0), physics_hz=600)
    robot.reset(np.array([0.001, -0.002, 0.0, 0.1, 0.4]))
    robot.set_joint_targets(np.array([0.003, 0.0, -0.001, 0.3, -0.2]))
    for _ in range(7):
        robot.advance_exact()
    q, qd = robot.q(), robot.qd()
    assert np.abs(qd).max() > 1e-3
    v, w = robot.tip_velocity()
    twist = robot.jacobian() @ qd
    np.testing.assert_allclose(np.r_[v, w], twist, rtol=0.0, atol=1e-18)
    # finite difference of the pose along the velocity
    h = 1e-7
    (p1, _), (p0, _) = robot.fk(q + h * qd), robot.fk(q - h * qd)
    np.testing.assert_allclose(v, (p1 - p0) / (2 * h), rtol=0.0, atol=1e-9)
    # every read is a copy: scribbling on one leaves the next read intact
    p, R = robot.tip_pose()
    hp, _ = robot.handle_pose()
    J = robot.jacobian()
    for a in (p, R, hp, J, v, w, robot.q(), robot.qd(), robot.q_target(), robot.q_motor()):
        a[...] = 7.0
    assert not np.any(robot.tip_pose()[0] == 7.0) and not np.any(robot.tip_pose()[1] == 7.0)
    assert not np.any(robot.jacobian() == 7.0) and not np.any(robot.tip_velocity()[0] == 7.0)
    assert _bits(robot.q()) == _bits(q) and _bits(robot.qd()) == _bits(qd)
    # the kinematics follow the state: one more tick, a new pose
    before = robot.tip_pose()[0]
    robot.advance_exact()
    assert not np.array_equal(robot.tip_pose()[0], before)


# ---------------------------------------------------------------- clearance
@pytest.mark.parametrize("shape", ["sphere", "plane"])
def test_clearance_kernel_matches_the_sampled_path(shape: str) -> None:
    """The compiled query (vertical and near-vertical axes; origins above and below the tissue) =
    the Python path to 1e-12 m; slanted rays come back as nan (the caller samples them)."""
    s = RetinaSurface(0.011, 40e-6, 0.8e-3, np.random.default_rng(3), shape=shape)
    rng = np.random.default_rng(8)
    seen = {"above": 0, "below": 0, "slanted": 0}
    for i in range(600):
        x, y = rng.normal(0.0, 2e-3, 2)
        o = np.array([x, y, float(s.height(x, y)) + rng.uniform(-3e-4, 3e-3)])
        d = np.array([0.0, 0.0, -1.0]) if i % 2 else np.array([*rng.normal(0.0, 2e-3, 2), -1.0])
        if i % 5 == 0:
            d = np.array([*rng.normal(0.0, 0.5, 2), -1.0])
        got = tk.signed_ray(s._modes, s._params, *o.tolist(), *d.tolist())
        want = s._signed_ray_sampled(o, d)
        if got != got:
            seen["slanted"] += 1
            assert math.hypot(d[0], d[1]) > 1e-3
            continue
        seen["above" if want > 0 else "below"] += 1
        assert abs(got - want) <= 1e-12, (i, got, want)
        assert got == s.signed_ray_distance(o, d)
    assert min(seen.values()) > 20, seen
    # misses and a zero direction
    assert tk.signed_ray(s._modes, s._params, 0.0, 0.0, -0.005, 0.0, 0.0, 1.0) == math.inf
    assert tk.signed_ray(s._modes, s._params, 0.0, 0.0, -0.005, 0.0, 0.0, 0.0) != tk.signed_ray(
        s._modes, s._params, 0.0, 0.0, -0.005, 0.0, 0.0, 0.0)  # nan: the caller raises
    with pytest.raises(ValueError):
        s.signed_ray_distance([0.0, 0.0, -0.005], [0.0, 0.0, 0.0])


def test_world_clearance_from_the_kinematics_buffer() -> None:
    """World.clearance_m (the kernel on the robot's kinematics buffer and the eye centre) = the eye's
    query from the tip pose = the sampled path, also with the eye moved and a tilted probe."""
    prof = load_profile("default", {"imaging": {"frame_px": 64}})
    with World(prof, seed=3) as w:
        rng = np.random.default_rng(2)
        lo, hi = w.robot.joint_limits()
        for i in range(60):
            if i == 20:
                w.eye.set_offset([3e-4, -2e-4, 1e-4])
            q = w.place_probe(rng.normal(0.0, 1.5e-3, 2), float(rng.uniform(-2e-4, 2e-3)))
            if i >= 40:  # tilt and roll the probe (slanted rays for the larger tilts)
                q[3:] = rng.uniform(-0.4, 0.4), rng.uniform(-3.0, 3.0)
                w.robot.reset(q)
            c = w.clearance_m()
            p, R = w.robot.tip_pose()
            want = w.surface._signed_ray_sampled(w.eye.to_eye(p), R[:, 2])
            assert c == w.eye.clearance_m(p, R[:, 2])
            if math.isinf(want):
                assert c == want
            else:
                assert abs(c - want) <= 1e-12, (i, c, want)


# ---------------------------------------------------------------- patient motion
def _ref_offset_m(pm, t_s: float) -> np.ndarray:
    """The previous PatientMotion.offset_m (numpy, verbatim)."""
    off = np.zeros(3)
    if pm._sinusoid:
        a_m = pm.cfg.amplitude_um * 1e-6
        off += a_m * math.sin(2.0 * math.pi * pm.cfg.frequency_hz * t_s + pm.phase_rad) * pm.direction
    if pm._steps and pm._step_t.size:
        k = int(np.searchsorted(pm._step_t, t_s, side="right"))
        if k:
            off[2] += pm._step_cum_m[k - 1]
    for t0, t1, dz in pm._injected:
        if t0 <= t_s < t1:
            off[2] += dz
    return off


@pytest.mark.parametrize("kind", ["none", "sinusoid", "steps", "both"])
def test_patient_offset_floats_equal_the_numpy_formula(kind: str) -> None:
    from pcle_cli.profile import PatientConfig
    from pcle_cli.profile.sim import PatientStep
    from pcle_cli.sim.patient import PatientMotion

    cfg = PatientConfig(kind=kind, amplitude_um=40.0, frequency_hz=0.3, lateral_fraction=0.2,
                        steps=(PatientStep(t_s=0.5, dz_um=20.0), PatientStep(t_s=0.2, dz_um=-7.0)))
    pm = PatientMotion(cfg, np.random.default_rng(1))
    if kind == "none":
        pm.inject_jump(0.3, 0.6, 1e-5)
        assert pm.moving
    ts = [i / 600.0 for i in range(700)] + [0.2, 0.5, 0.3, 0.6]  # the step and jump times themselves
    for t in ts:
        assert _bits(pm.offset_m(t)) == _bits(_ref_offset_m(pm, t)), t
        assert _bits(pm.offset_xyz(t)) == _bits(_ref_offset_m(pm, t)), t


def test_frame_inputs_kernel_gives_the_numpy_floats() -> None:
    from pcle_cli.trial.loop import Trial, TrialOptions

    base = load_profile("default")
    prof = base.model_copy(update={"patient": base.patient.model_copy(update={"kind": "both"})})
    trial = Trial(prof, TrialOptions(framework="hybrid-cooperative", seed=3, duration_s=4.0))
    world = trial.world
    checked = 0
    original = World.frame_inputs

    def frame_inputs(self: World, lateral_velocity_m_s: object = None) -> object:
        nonlocal checked
        fast = self._anchored_inputs()
        if fast is not None:
            distance, xy, roll, v_lat = self._imaging_inputs_numpy()
            assert fast[0] == distance and fast[2] == roll
            assert _bits(fast[1]) == _bits(xy) and _bits(fast[3]) == _bits(v_lat)
            assert _bits(fast[4]) == _bits(self.robot.tip_pose()[0] - self.eye.offset_m)
            checked += 1
        return original(self, lateral_velocity_m_s)

    World.frame_inputs = frame_inputs  # type: ignore[method-assign]
    try:
        trial.run()
    finally:
        World.frame_inputs = original  # type: ignore[method-assign]
        trial.close()
    assert checked >= 200, checked  # every frame but the first has its exposure start
    assert float(np.abs(world.eye.offset_m).max()) > 0.0  # the eye moved (the offset enters)


def test_frame_inputs_kernel_with_a_tilted_probe_and_a_moved_eye() -> None:
    """The kernel's dot product and sums at slanted optical axes (a trial's axis is often exactly
    vertical, where any order gives the same bits): the same floats as NumPy at random poses."""
    prof = load_profile("default", {"imaging": {"frame_px": 64}})
    with World(prof, seed=3) as w:
        rng = np.random.default_rng(5)
        checked = 0
        for i in range(300):
            if i == 100:
                w.eye.set_offset([3e-4, -2e-4, 1e-4])
            q = w.place_probe(rng.normal(0.0, 1.5e-3, 2), float(rng.uniform(2e-4, 1.5e-3)))
            q[3:] = rng.uniform(-0.3, 0.3), rng.uniform(-3.0, 3.0)
            w.robot.reset(q)
            w._exposure_anchor = (w.tick - int(rng.integers(1, 2 * w._exposure_ticks + 1)), rng.normal(0.0, 2e-3, 3))
            fast = w._anchored_inputs()
            if fast is None:  # a slanted ray that misses the retina
                continue
            distance, xy, roll, v_lat = w._imaging_inputs_numpy()
            assert fast[0] == distance and fast[2] == roll
            assert _bits(fast[1]) == _bits(xy) and _bits(fast[3]) == _bits(v_lat), i
            assert _bits(fast[4]) == _bits(w.robot.tip_pose()[0] - w.eye.offset_m)
            checked += 1
        assert checked >= 200, checked
