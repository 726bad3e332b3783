"""The compiled kernels of the MTM side of teleoperation, against the models they replace.

- ``pcle_cli.sim.mtm_kernels.mtm_state``: pose against the 4x4 DH chain, Jacobian against
  PyBullet's ``calculateJacobian``, gravity torque against ``calculateInverseDynamics`` of the
  loaded URDF, at random poses and under a tilted gravity.
- ``pcle_cli.trial.devices_kernels.mtm_device_tick`` (the fused MTMDevice tick): tick by tick
  against the Python objects (MTMHand, TeleopMapping, compliance_wrench, haptic_torque,
  apply_torque's clip) on the same arm states, through workspace clutches and re-anchoring,
  with a rotated MTM-SHER mapping; its hand torque ``J_v^T f`` and the sum with the motor torque
  against ``VirtualMTM._hold_force``'s formula, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from pcle_cli.control.teleop import _rotvec as teleop_rotvec
from pcle_cli.operator.model import HandIntent
from pcle_cli.profile import TeleopConfig, load_profile
from pcle_cli.sim.mtm import VirtualMTM
from pcle_cli.sim.mtm_kernels import dh_array, mtm_state, state_size
from pcle_cli.sim.mtm_urdf import MTM_DH, dh_forward_kinematics, gravity_table
from pcle_cli.trial.devices import MTMDevice
from pcle_cli.trial.devices_kernels import _rotvec as kernel_rotvec

DT = 1.0 / 600.0


def _client(gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)) -> int:
    cid = p.connect(p.DIRECT)
    p.setGravity(*gravity, physicsClientId=cid)
    p.setTimeStep(DT, physicsClientId=cid)
    return cid


@pytest.fixture
def client():
    cid = _client()
    yield cid
    p.disconnect(cid)


@pytest.mark.parametrize("gravity", [(0.0, 0.0, -9.81), (1.2, -0.7, -9.6)])
def test_state_kernel_matches_pybullet_and_the_dh_chain(gravity: tuple[float, float, float]) -> None:
    cid = _client(gravity)
    try:
        mtm = VirtualMTM(cid, TeleopConfig())
        assert mtm.gravity_m_s2.tolist() == list(gravity)
        rng = np.random.default_rng(7)
        dh, inertial = dh_array(MTM_DH), gravity_table(MTM_DH)
        out = np.empty(state_size(7))
        for _ in range(50):
            q = rng.uniform(mtm.q_lower, mtm.q_upper)
            qd = rng.normal(size=7) * 2.0
            mtm_state(np.concatenate([q, qd]), dh, inertial, np.array(gravity), out)
            M = dh_forward_kinematics(q)
            np.testing.assert_allclose(out[0:3], M[:3, 3], rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(out[3:12], M[:3, :3].ravel(), rtol=1e-12, atol=1e-15)
            J_pb = mtm.pybullet_jacobian(q)
            np.testing.assert_allclose(out[18:60].reshape(6, 7), J_pb, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(out[12:18], J_pb @ qd, rtol=1e-12, atol=1e-13)
            tau_pb = mtm.pybullet_gravity_torque(q)
            assert np.abs(tau_pb).max() > 0.1  # a real check: the arm's weight matters
            np.testing.assert_allclose(out[60:67], tau_pb, rtol=1e-12, atol=1e-13)
            # the public getters give the same values (the state vector at q, and at the arm's state)
            np.testing.assert_array_equal(mtm.state_at(q, qd), out)
        mtm.reset(q)
        np.testing.assert_allclose(mtm.gravity_torque(), mtm.pybullet_gravity_torque(q), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(mtm.jacobian(), mtm.pybullet_jacobian(q), rtol=1e-12, atol=1e-14)
    finally:
        p.disconnect(cid)


def test_gravity_torque_holds_the_arm(client: int) -> None:
    """The kernel's gravity torque, applied, keeps the arm still (a fault in it would not)."""
    mtm = VirtualMTM(client, TeleopConfig(), q0=np.array([0.2, 0.3, -0.2, 0.5, 0.4, 0.3, 0.7]))
    p0 = mtm.tip_pose()[0]
    for _ in range(600):
        mtm.apply_torque(mtm.gravity_torque())
        p.stepSimulation(physicsClientId=client)
    assert np.linalg.norm(mtm.tip_pose()[0] - p0) < 1e-4
    wrong = mtm.gravity_torque() * 0.5
    for _ in range(600):
        mtm.apply_torque(wrong)
        p.stepSimulation(physicsClientId=client)
    assert np.linalg.norm(mtm.tip_pose()[0] - p0) > 1e-3


def test_rotvec_kernel_matches_teleop_and_scipy() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    out = np.empty(3)
    vecs = [rng.normal(size=3) * s for s in (1e-14, 1e-6, 0.3, 1.5, 2.9)]
    vecs += [a / np.linalg.norm(a) * np.pi * f for a, f in ((rng.normal(size=3), f) for f in (0.97, 0.995, 0.9999, 1.0))]
    for w in vecs:
        R = Rotation.from_rotvec(w).as_matrix()
        kernel_rotvec(R, out)
        ref = teleop_rotvec(R)
        if np.linalg.norm(w) < np.pi * 0.999:
            np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-15)
        else:  # at pi the sign of the axis is arbitrary: compare the rotations
            np.testing.assert_allclose(Rotation.from_rotvec(out).as_matrix(), R, atol=1e-9)
        np.testing.assert_allclose(Rotation.from_rotvec(out).as_matrix(), R, atol=1e-9)


class _Robot:
    """A stand-in for the SHER: a scripted tip pose (the device reads only ``tip_pose``)."""

    def __init__(self) -> None:
        self.p = np.array([0.001, 0.002, -0.01])
        self.R = np.eye(3)

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.p.copy(), self.R.copy()


class _World:
    def __init__(self, mtm: object) -> None:
        self.mtm = mtm
        self.robot = _Robot()


class _Shadow:
    """The arm as the fused device sees it, with its commands recorded instead of sent."""

    def __init__(self, mtm: VirtualMTM) -> None:
        self._mtm = mtm
        self.n = mtm.n
        self._effort = mtm._effort
        self.commands: tuple[list[float], list[float]] | None = None
        self.hand_torques: tuple[list[float], list[float]] | None = None

    def haptic_vector(self) -> np.ndarray:
        return self._mtm.haptic_vector()

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self._mtm.tip_pose()

    def apply_commands(self, f: list[float], tau: list[float], hand_tau: list[float] | None = None,
                       total: list[float] | None = None) -> None:
        self.commands = (f, tau)
        assert hand_tau is not None and total is not None, "the fused device gives the hand's torque"
        self.hand_torques = (hand_tau, total)


def _hold_force_reference(mtm: VirtualMTM, f: list[float], tau: list[float]) -> tuple[list[float], list[float]]:
    """The hand torque J_v^T f and the sum with ``tau`` as VirtualMTM._hold_force forms them."""
    n = mtm.n
    if f != [0.0, 0.0, 0.0]:
        jv = mtm._kinematics(mtm._read())[mtm._jv][: 3 * n].tolist()
        hand = [jv[j] * f[0] + jv[n + j] * f[1] + jv[2 * n + j] * f[2] for j in range(n)]
    else:
        hand = [0.0] * n
    return hand, [a + b for a, b in zip(tau, hand)]


def test_fused_device_tick_matches_the_python_objects(client: int) -> None:
    base = load_profile("default")
    profile = base.model_copy(update={"teleop": base.teleop.model_copy(update={"mtm_sher_rpy_deg": (4.0, -3.0, 20.0)})})
    mtm = VirtualMTM(client, profile.teleop, q0=np.array([0.1, 0.2, -0.1, 0.3, 0.2, 0.1, 0.4]))
    mtm.cache_reads = True
    world = _World(mtm)
    shadow = _Shadow(mtm)
    fused = MTMDevice(profile, _World(shadow))  # type: ignore[arg-type]
    ref = MTMDevice(profile, world)  # type: ignore[arg-type]
    fused.reset(world)  # type: ignore[arg-type]
    ref.reset(world)  # type: ignore[arg-type]
    rng = np.random.default_rng(11)
    clutches = anchors = 0
    was = False
    for tick in range(400):
        t = tick * 3 * DT
        # fast strokes that run the hand out of its workspace (clutch, reposition, re-anchor)
        v = np.array([np.cos(t * 2.0), np.sin(t * 3.0), 0.3 * np.sin(t)]) * 6e-3
        intent = HandIntent(t_s=t, v_lateral_m_s=v * np.array([1.0, 1.0, 0.0]), v_axial_m_s=v * np.array([0.0, 0.0, 1.0]),
                            tremor_m=rng.normal(size=3) * 2e-5, tremor_v_m_s=rng.normal(size=3) * 1e-3, pedal=True,
                            done=False, hand_gain=1.0 + 0.05 * np.sin(t), motor_noise=rng.normal(size=3))
        world.robot.p = world.robot.p + rng.normal(size=3) * 1e-6
        world.robot.R = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rng.normal(size=3) * 0.05))).reshape(3, 3)
        fused.update(intent, world, 3 * DT)  # type: ignore[arg-type]
        ref._update_objects(intent, world, 3 * DT)  # type: ignore[arg-type]
        assert fused.pedal == ref.pedal
        clutches += fused.pedal and not was
        anchors += was and not fused.pedal
        was = fused.pedal
        assert shadow.commands is not None
        f, tau = shadow.commands
        assert shadow.hand_torques == _hold_force_reference(mtm, f, tau)  # the same floats as VirtualMTM forms
        np.testing.assert_allclose(f, mtm._f_list, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(tau, mtm._tau_list, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fused.hand.x_hand_m, ref.hand.x_hand_m, rtol=1e-12, atol=1e-15)
        assert fused.mapping.clutched == ref.mapping.clutched
        for a, b in zip(fused.mapping.anchors, ref.mapping.anchors):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
        for _ in range(3):
            mtm.pre_step()  # as World.step does before each step of the arm's client
            p.stepSimulation(physicsClientId=client)
            mtm.mark_stepped()
    assert clutches >= 2 and anchors >= 2, (clutches, anchors)  # the clutch paths were exercised
    assert np.abs(np.array(mtm._tau_list)).max() > 0.1


def test_fused_device_reloads_after_a_reset(client: int) -> None:
    """A reset (new anchors, a new grip) between ticks reaches the kernel's state."""
    profile = load_profile("default")
    mtm = VirtualMTM(client, profile.teleop)
    mtm.cache_reads = True
    world = _World(mtm)
    dev = MTMDevice(profile, world)  # type: ignore[arg-type]
    dev.reset(world)  # type: ignore[arg-type]
    intent = HandIntent(t_s=0.0, v_lateral_m_s=np.array([1e-3, 0.0, 0.0]), v_axial_m_s=np.zeros(3), tremor_m=np.zeros(3),
                        tremor_v_m_s=np.zeros(3), pedal=True, done=False)
    for _ in range(20):
        dev.update(intent, world, 0.005)  # type: ignore[arg-type]
    moved = dev.hand.x_hand_m.copy()
    assert np.linalg.norm(moved - dev.hand.centre_m) > 1e-3
    world.robot.p = np.array([0.003, -0.002, -0.01])
    dev.reset(world)  # type: ignore[arg-type]
    assert np.array_equal(dev.mapping.anchors[1], world.robot.p)
    dev.update(intent, world, 0.005)  # type: ignore[arg-type]
    np.testing.assert_allclose(dev.hand.centre_m, mtm.tip_pose()[0], atol=1e-12)
    assert np.linalg.norm(dev.hand.x_hand_m - dev.hand.centre_m) < 1e-3
    np.testing.assert_array_equal(dev._state[10:13], world.robot.p)


class _HandleRobot:
    """A stand-in SHER for the cooperative device: scripted pose and velocity."""

    def __init__(self) -> None:
        self.p = np.array([0.001, 0.002, -0.01])
        self.R = np.eye(3)
        self.v = np.zeros(3)

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.p.copy(), self.R.copy()

    def handle_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.p + np.array([0.0, 0.0, 0.05]), self.R.copy()  # oriented as the tip

    def tip_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        return self.v.copy(), np.zeros(3)


def test_fused_handle_device_matches_the_python_objects() -> None:
    from pcle_cli.trial.devices import HandleDevice

    profile = load_profile("default")
    world = _World(None)
    world.robot = _HandleRobot()  # type: ignore[assignment]
    fused = HandleDevice(profile, world, np.random.default_rng(5))  # type: ignore[arg-type]
    ref = HandleDevice(profile, world, np.random.default_rng(5))  # type: ignore[arg-type]
    assert np.array_equal(fused.sensor.bias, ref.sensor.bias)
    res = np.array(ref.sensor.resolution)
    rng = np.random.default_rng(8)
    exact = 0
    for tick in range(400):
        t = tick * 0.005
        v = np.array([np.cos(t * 4.0), np.sin(t * 5.0), 0.2 * np.sin(t)]) * 5e-4 * (3.0 if tick > 200 else 1.0)
        intent = HandIntent(t_s=t, v_lateral_m_s=v * np.array([1.0, 1.0, 0.0]), v_axial_m_s=v * np.array([0.0, 0.0, 1.0]),
                            tremor_m=rng.normal(size=3) * 2e-5, tremor_v_m_s=rng.normal(size=3) * 1e-3, pedal=True,
                            done=False, hand_gain=1.0 + 0.05 * np.sin(t), motor_noise=rng.normal(size=3))
        world.robot.R = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rng.normal(size=3) * 0.1))).reshape(3, 3)
        world.robot.v = v * 0.9
        fused.update(intent, world, 0.005)  # type: ignore[arg-type]
        ref._update_objects(intent, world, 0.005)  # type: ignore[arg-type]
        a, b = fused.sensor_wrench(), ref.sensor_wrench()
        assert a is not b and a is not fused._lead
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 + res.max())  # at most one step where rounding tips it
        exact += bool(np.array_equal(a, b))
        np.testing.assert_allclose(fused.hand.lead_m, ref.hand.lead_m, rtol=1e-12, atol=1e-18)
    assert exact >= 395
    assert np.abs(fused.sensor_wrench()[:3]).max() > 0.05  # the hand really pushes
    # a reset relaxes the grip in the kernel's state too
    fused.reset(world)  # type: ignore[arg-type]
    ref.reset(world)  # type: ignore[arg-type]
    fused.update(intent, world, 0.005)  # type: ignore[arg-type]
    ref._update_objects(intent, world, 0.005)  # type: ignore[arg-type]
    np.testing.assert_allclose(fused.hand.lead_m, ref.hand.lead_m, rtol=1e-12, atol=1e-18)
    with pytest.raises(ValueError):
        bad = HandIntent(t_s=0.0, v_lateral_m_s=np.array([np.nan, 0.0, 0.0]), v_axial_m_s=np.zeros(3),
                         tremor_m=np.zeros(3), tremor_v_m_s=np.zeros(3), pedal=True, done=False)
        fused.update(bad, world, 0.005)  # type: ignore[arg-type]


def test_compiled_tracking_error_and_desired_velocity() -> None:
    """TeleopMapping.tracking_error and desired_velocity (kernels) against the vector formulas, near pi too."""
    from scipy.spatial.transform import Rotation

    from pcle_cli.control.spatial import rodrigues
    from pcle_cli.control.teleop import TeleopMapping, desired_velocity

    rng = np.random.default_rng(12)
    R = Rotation.from_euler("xyz", [10.0, -5.0, 30.0], degrees=True).as_matrix()
    m = TeleopMapping(0.015, R)
    p_m0, p_s0 = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.01
    m.anchor(p_m0, p_s0)
    far = 0
    for k in range(300):
        p_mtm, p_sher = p_m0 + rng.normal(size=3) * 0.01, p_s0 + rng.normal(size=3) * 1e-4
        R_sher = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
        w = rng.normal(size=3)
        angle = np.pi * 0.999 if k % 3 == 0 else rng.uniform(0.0, 2.5)  # every third one past the closed form
        R_mtm = R @ R_sher @ Rotation.from_rotvec(w / np.linalg.norm(w) * angle).as_matrix()
        R_err = R_sher.T @ R.T @ R_mtm
        far += 0.5 * (np.trace(R_err) - 1.0) <= -0.99
        for frame in ("base", "tool"):
            eps, theta = m.tracking_error(p_mtm, R_mtm, p_sher, R_sher, frame=frame)
            np.testing.assert_allclose(eps, 0.015 * (R.T @ (p_mtm - p_m0)) - (p_sher - p_s0), rtol=1e-12, atol=1e-18)
            th = rodrigues(R_err)
            np.testing.assert_allclose(theta, R_sher @ th if frame == "base" else th, rtol=1e-9, atol=1e-12)
        for lim_v, lim_w in ((None, None), (2e-3, None), (None, 0.5), (1e-4, 1e-2)):
            xd = desired_velocity(eps, theta, 0.005, max_linear_m_s=lim_v, max_angular_rad_s=lim_w)
            v, om = eps / 0.005, theta / 0.005
            if lim_v is not None and np.linalg.norm(v) > lim_v:
                v = v * (lim_v / np.linalg.norm(v))
            if lim_w is not None and np.linalg.norm(om) > lim_w:
                om = om * (lim_w / np.linalg.norm(om))
            np.testing.assert_allclose(xd, np.concatenate([v, om]), rtol=1e-12, atol=1e-18)
    assert far >= 90
    with pytest.raises(ValueError):
        m.tracking_error(p_mtm, R_mtm, p_sher, R_sher, frame="probe")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        desired_velocity(eps, theta, 0.0)
