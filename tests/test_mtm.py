"""The virtual MTM: DH kinematics in PyBullet, Jacobian, gravity compensation, hand force."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from pcle_cli.control.haptics import compliance_wrench, haptic_torque
from pcle_cli.control.spatial import rodrigues
from pcle_cli.profile import TeleopConfig
from pcle_cli.sim.mtm import VirtualMTM
from pcle_cli.sim.mtm_urdf import MTM_DH, dh_forward_kinematics

DT = 1.0 / 600.0
Q_TEST = np.array([0.2, 0.3, -0.2, 0.5, 0.4, 0.3, 0.7])


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    p.setTimeStep(DT, physicsClientId=cid)
    yield cid
    p.disconnect(cid)


@pytest.fixture
def mtm(client: int) -> VirtualMTM:
    return VirtualMTM(client, TeleopConfig())


def test_matches_dvrk_dh_and_workspace(mtm: VirtualMTM) -> None:
    assert mtm.n == 7 == len(MTM_DH)
    rng = np.random.default_rng(0)
    for q in [np.zeros(7), Q_TEST, *rng.uniform(mtm.q_lower, mtm.q_upper, size=(3, 7))]:
        mtm.reset(q)
        pos, R = mtm.tip_pose()
        M = dh_forward_kinematics(q)
        assert np.allclose(pos, M[:3, 3], atol=1e-6)
        assert np.allclose(R, M[:3, :3], atol=1e-6)
        pb_pos, pb_R = mtm.link_state_pose()  # the URDF body agrees with the DH table
        assert np.allclose(pb_pos, pos, atol=1e-6) and np.allclose(pb_R, R, atol=1e-6)
    mtm.reset(np.zeros(7))
    assert np.allclose(mtm.tip_pose()[0], [0.0, -0.3645, -0.2794 + 0.1506], atol=1e-6)


def test_jacobian_vs_finite_differences(mtm: VirtualMTM) -> None:
    mtm.reset(np.zeros(7))
    J = mtm.jacobian(Q_TEST)  # at a configuration other than the current state
    h = 1e-6
    mtm.reset(Q_TEST)
    p0, R0 = mtm.tip_pose()
    J_fd = np.zeros((6, 7))
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        mtm.reset(Q_TEST + dq)
        p1, R1 = mtm.tip_pose()
        J_fd[:3, j] = (p1 - p0) / h
        J_fd[3:, j] = rodrigues(R1 @ R0.T) / h
    assert np.allclose(J, J_fd, atol=2e-4)
    mtm.reset(Q_TEST)
    assert np.allclose(mtm.jacobian(), J)


def test_gravity_compensation_holds_still(client: int, mtm: VirtualMTM) -> None:
    mtm.reset(Q_TEST)
    p0, _ = mtm.tip_pose()
    assert abs(mtm.gravity_torque()[1]) > 1.0  # the shoulder carries the arm's weight
    for _ in range(600):  # 1 s at 600 Hz
        mtm.apply_torque(mtm.gravity_torque())
        p.stepSimulation(physicsClientId=client)
    assert np.linalg.norm(mtm.tip_pose()[0] - p0) < 1e-3
    # without compensation the arm falls
    mtm.reset(Q_TEST)
    for _ in range(120):
        p.stepSimulation(physicsClientId=client)
    assert np.linalg.norm(mtm.tip_pose()[0] - p0) > 5e-3


def test_hand_force_moves_the_handle(client: int, mtm: VirtualMTM) -> None:
    for direction in (np.array([1.0, 0, 0]), np.array([0, 0, -1.0])):
        mtm.reset(Q_TEST)
        p0, _ = mtm.tip_pose()
        for _ in range(120):
            mtm.apply_torque(mtm.gravity_torque())
            mtm.apply_hand_force(0.5 * direction)
            p.stepSimulation(physicsClientId=client)
        d = mtm.tip_pose()[0] - p0
        assert d @ direction > 2e-3
        assert d @ direction > 0.7 * np.linalg.norm(d)
        v = mtm.tip_velocity()
        assert v[:3] @ direction > 0
        pos_a = mtm.tip_pose()[0]
        mtm.apply_torque(mtm.gravity_torque())
        mtm.apply_hand_force(0.5 * direction)
        p.stepSimulation(physicsClientId=client)
        v_fd = (mtm.tip_pose()[0] - pos_a) / DT
        assert np.linalg.norm(v_fd - v[:3]) < 0.05 * np.linalg.norm(v[:3])


def test_haptic_spring_pulls_the_handle_back(client: int, mtm: VirtualMTM) -> None:
    mtm.reset(Q_TEST)
    anchor, _ = mtm.tip_pose()
    # hold the hand 5 mm ahead along +y, then let go: the spring + damper bring it back
    mtm.reset(Q_TEST)
    target = anchor + [0.0, 0.005, 0.0]
    for _ in range(600):
        pos, _ = mtm.tip_pose()
        W = compliance_wrench((pos - anchor), np.zeros(3), mtm.tip_velocity()[:3], 50.0 * 20, 5.0, 0.0)
        mtm.apply_torque(haptic_torque(mtm.jacobian(), W, mtm.gravity_torque()))
        mtm.apply_hand_force(50.0 * 20 * (target - anchor))  # the hand balances the spring
        p.stepSimulation(physicsClientId=client)
    held = mtm.tip_pose()[0]
    assert np.linalg.norm(held - target) < 1.5e-3
    for _ in range(600):
        pos, _ = mtm.tip_pose()
        W = compliance_wrench((pos - anchor), np.zeros(3), mtm.tip_velocity()[:3], 50.0 * 20, 5.0, 0.0)
        mtm.apply_torque(haptic_torque(mtm.jacobian(), W, mtm.gravity_torque()))
        p.stepSimulation(physicsClientId=client)
    assert np.linalg.norm(mtm.tip_pose()[0] - anchor) < 0.3 * np.linalg.norm(held - anchor)


def test_never_collides(mtm: VirtualMTM, client: int) -> None:
    box = p.createCollisionShape(p.GEOM_BOX, halfExtents=[2, 2, 2], physicsClientId=client)
    other = p.createMultiBody(0, box, basePosition=[0, 0, 0], physicsClientId=client)
    p.performCollisionDetection(physicsClientId=client)
    assert p.getContactPoints(bodyA=mtm.body, bodyB=other, physicsClientId=client) == ()


def test_pre_step_holds_commands_between_control_ticks(client: int, mtm: VirtualMTM) -> None:
    # control at 200 Hz, physics at 600 Hz: commands sent every 3rd tick, held by pre_step
    mtm.reset(Q_TEST)
    p0, _ = mtm.tip_pose()
    for tick in range(600):
        if tick % 3 == 0:
            mtm.apply_torque(mtm.gravity_torque())
        mtm.pre_step()
        p.stepSimulation(physicsClientId=client)
    assert np.linalg.norm(mtm.tip_pose()[0] - p0) < 1e-3
    # a held hand force acts as a single force (not doubled by pre_step)
    moved = []
    for every in (1, 3):
        mtm.reset(Q_TEST)
        for tick in range(60):
            if tick % every == 0:
                mtm.apply_torque(mtm.gravity_torque())
                mtm.apply_hand_force([0.5, 0.0, 0.0])
            mtm.pre_step()
            p.stepSimulation(physicsClientId=client)
        moved.append(mtm.tip_pose()[0][0] - p0[0])
    assert moved[0] > 1e-3
    assert abs(moved[1] - moved[0]) < 0.1 * moved[0]


def test_one_read_getters_agree(client: int, mtm: VirtualMTM) -> None:
    mtm.reset(Q_TEST)
    for _ in range(5):
        mtm.apply_torque(mtm.gravity_torque() + 0.3)
        p.stepSimulation(physicsClientId=client)
    pos, R, v, J, tau = mtm.haptic_state()
    for a, b in ((pos, mtm.tip_pose()[0]), (R, mtm.tip_pose()[1]), (v, mtm.tip_velocity()), (J, mtm.jacobian()),
                 (J, mtm.jacobian(mtm.q())), (tau, mtm.gravity_torque())):
        assert a.tobytes() == b.tobytes()
    assert all(a.tobytes() == b.tobytes() for a, b in zip(mtm.tip_state(), (pos, R, v)))
    # the DH kernel's twist and pose: the same formulas as J qd and the 4x4 chain, to rounding
    np.testing.assert_allclose(v, J @ mtm.qd(), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pos, dh_forward_kinematics(mtm.q())[:3, 3], rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError):
        pos[0] = 1.0  # the shared cached arrays are read-only; the getters return copies
    copy = mtm.tip_pose()[0]
    copy[0] = 1.0
    assert mtm.tip_pose()[0][0] == pos[0]


def test_torque_and_force_commands(mtm: VirtualMTM) -> None:
    effort = np.array([lk.effort_nm for lk in MTM_DH])
    rng = np.random.default_rng(3)
    for tau in [rng.normal(size=7) * 20, np.full(7, -0.0), np.array([1e301, 0, 0, 0, 0, 0, 0.0]),
                np.array([1e308, 1e308, 0, 0, 0, 0, 0.0]), np.array([np.nan, 0, 0, 0, 0, 0, 0.0]),
                np.array([0, 0, 0, 0, 0, 0, -np.inf])]:
        with np.errstate(over="ignore"):  # 2e308 overflows: that counts as non-finite, as before
            mtm.apply_torque(tau)
            t = tau if np.isfinite(tau.sum()) else np.zeros(7)
        assert np.array(mtm._tau_list).tobytes() == np.clip(t, -effort, effort).tobytes()
    mtm.apply_hand_force([0.0, np.inf, 0.0])
    assert mtm._f_list == [0.0, 0.0, 0.0] and not mtm._f_nonzero
    mtm.apply_hand_force(np.array([[0.0, -0.5, 0.0]]))
    assert mtm._f_list == [0.0, -0.5, 0.0] and mtm._f_nonzero


def test_cached_reads_follow_the_steps(client: int, mtm: VirtualMTM) -> None:
    """With ``cache_reads`` (the world's MTM) a read is kept until ``mark_stepped`` or ``reset``, never longer."""
    mtm.reset(Q_TEST)
    mtm.cache_reads = True
    mtm.apply_torque(np.full(7, 0.5))
    st0 = mtm._read()
    assert mtm._read() is st0  # kept within the tick
    p.stepSimulation(physicsClientId=client)
    mtm.mark_stepped()
    st1 = mtm._read()
    assert st1 is not st0 and st1[:7].tolist() != st0[:7].tolist()
    assert st1[:7].tolist() == mtm.q().tolist() and st1[7:].tolist() == mtm.qd().tolist()  # a fresh read after the step
    pos, R, twist = mtm.tip_state()
    assert np.array_equal(twist, mtm.tip_velocity()) and np.array_equal(pos, mtm.tip_pose()[0])
    mtm.reset(np.zeros(7))
    assert mtm._read().tolist() == [0.0] * 14  # a reset forgets the read
    mtm.cache_reads = False
    mtm.reset(Q_TEST)
    first = mtm._read()
    assert mtm._read() is not first  # without the cache every read asks PyBullet
