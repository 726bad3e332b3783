"""The virtual MTM: a 7-joint dVRK-like master arm in the world's PyBullet client.

Built from :mod:`pcle_cli.sim.mtm_urdf` (the dVRK MTM's standard DH table, simplified
masses), loaded with a fixed base far from the eye and the SHER, without collision shapes.
Every pose, velocity, Jacobian and force of this class is in the **MTM base frame** (z up,
origin at the outer-yaw/shoulder axis), rows of twists ordered ``[v; w]``.

Driving it: the default velocity motors are disabled, so the arm moves only under torques.
:meth:`apply_torque` (for example ``J^T W + gravity_torque()``) and, for the simulated hand,
:meth:`apply_hand_force` send their command at once and hold it. PyBullet clears joint
torques after every ``stepSimulation``, so the world calls :meth:`pre_step` right before
each step of this arm's client: it re-sends the held commands unless they were already sent
since the previous step (a zero-order hold between control ticks, never a doubled force). The
client steps at ``teleop.mtm_step_hz``, by default once per control period (one step of the
period's length), so the commands are held over the period either way.

The hand's push on the handle enters as the joint torques it exerts, ``J_v(q)^T f`` (the
handle's linear Jacobian at the joint state when the force is given), added to the motor
torques: one ``setJointMotorControlArray`` per physics step. Until issue 15's fourth round it
was a PyBullet external force at the link frame of each step (``getLinkState`` +
``applyExternalForce`` at 600 Hz); the two agree except that the lever arm is now held over
the control period, as the force itself is (about 1e-3 relative at the hand's speeds).
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike, NDArray

from pcle_cli.profile import TeleopConfig
from pcle_cli.sim.mtm_kernels import dh_array, mtm_state, state_size
from pcle_cli.sim.mtm_urdf import MTM_DH, gravity_table, mtm_urdf_cached

Array = NDArray[np.float64]

#: The dVRK's MTM home configuration (all joints at zero).
MTM_HOME_Q = np.zeros(len(MTM_DH))
#: Below this magnitude a handful of values and their sum are surely finite.
_HUGE = 1e300
_TORQUE_CONTROL = p.TORQUE_CONTROL


class VirtualMTM:
    """A torque-driven serial MTM in an existing PyBullet client.

    Parameters
    ----------
    client_id : the PyBullet physics client (the world's DIRECT client).
    cfg : the teleop profile section (base position in the world, joint damping).
    q0 : initial joint configuration (defaults to the home pose).
    """

    def __init__(self, client_id: int, cfg: TeleopConfig | None = None, q0: ArrayLike | None = None) -> None:
        # the arm's state vector (pose, twist, Jacobian, gravity torque: pcle_cli.sim.mtm_kernels),
        # a pure function of one joint-state read, kept with the read it belongs to (the loop asks
        # several times per control tick); the public getters copy
        self._kin_read: object = None
        #: Keep the joint-state read until :meth:`mark_stepped` (set by an owner that calls it
        #: after every step of this arm's client, as the world does); off: every read asks PyBullet.
        self.cache_reads = False
        self._state_read: Array | None = None
        cfg = cfg or TeleopConfig()
        self.client = int(client_id)
        self.base_position_m = np.asarray(cfg.mtm_base_xyz_m, dtype=float)
        text = mtm_urdf_cached(joint_damping_nms_per_rad=cfg.mtm_joint_damping_nms_per_rad)
        with tempfile.TemporaryDirectory(prefix="pcle_mtm_") as tmp:
            path = os.path.join(tmp, "mtm.urdf")
            with open(path, "w", encoding="utf-8") as fh:
                fh.write(text)
            self.body = p.loadURDF(
                path,
                basePosition=self.base_position_m.tolist(),
                baseOrientation=[0.0, 0.0, 0.0, 1.0],
                useFixedBase=True,
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=self.client,
            )
        self.n = p.getNumJoints(self.body, physicsClientId=self.client)
        if self.n != len(MTM_DH):
            raise ValueError(f"the MTM URDF has {self.n} joints, the DH table {len(MTM_DH)}")
        self._dh = dh_array(MTM_DH).copy()  # writable arrays: the fastest kernel dispatch
        self._inertial = gravity_table(MTM_DH).copy()
        self._kin_size = state_size(self.n)
        self._kin = np.zeros(self._kin_size)
        self._jv = slice(18, 18 + 6 * self.n)  # the Jacobian in the state vector
        self._tg = slice(18 + 6 * self.n, 18 + 7 * self.n)  # the gravity torque
        #: Gravity of the arm's client (m/s^2), read from PyBullet here; call :meth:`refresh_gravity`
        #: after changing it.
        self.gravity_m_s2 = np.zeros(3)
        self.refresh_gravity()
        self.joints = list(range(self.n))
        self.tip_link = self.n - 1
        self.q_lower = np.array([lk.q_min_rad for lk in MTM_DH])
        self.q_upper = np.array([lk.q_max_rad for lk in MTM_DH])
        for j in self.joints:
            p.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0,
                             jointDamping=cfg.mtm_joint_damping_nms_per_rad, physicsClientId=self.client)
            # a dynamic body without collision shapes: also keep it out of every collision pair
            p.setCollisionFilterGroupMask(self.body, j, 0, 0, physicsClientId=self.client)
        p.setCollisionFilterGroupMask(self.body, -1, 0, 0, physicsClientId=self.client)
        # disable the default velocity motors so that torques alone drive the arm
        p.setJointMotorControlArray(self.body, self.joints, p.VELOCITY_CONTROL,
                                    forces=[0.0] * self.n, physicsClientId=self.client)
        self._zeros = [0.0] * self.n
        self._effort = np.array([lk.effort_nm for lk in MTM_DH])
        self._effort_list = self._effort.tolist()
        self._tau_list = [0.0] * self.n  # the held torque command, N m
        self._f_list = [0.0, 0.0, 0.0]  # the held hand force, N, MTM base frame
        self._f_nonzero = False
        self._hand_tau = [0.0] * self.n  # the held hand force as joint torques J_v^T f, N m
        self._sum_list = [0.0] * self.n  # motor + hand torques: what one physics step is given
        self._tau_sent = False
        self._f_sent = False
        self.reset(MTM_HOME_Q if q0 is None else q0)

    # ------------------------------------------------------------------ state
    def reset(self, q: ArrayLike) -> None:
        """Teleport to the joint configuration ``q`` (n,) at rest."""
        qv = np.asarray(q, dtype=float).reshape(self.n)
        self._state_read = None
        for j in self.joints:
            p.resetJointState(self.body, j, float(qv[j]), 0.0, physicsClientId=self.client)

    def mark_stepped(self) -> None:
        """Forget the joint state read since the last step (call after each step of the client)."""
        self._state_read = None

    def q(self) -> Array:
        """Joint positions (n,), rad."""
        states = p.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def qd(self) -> Array:
        """Joint velocities (n,), rad/s."""
        states = p.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return np.array([s[1] for s in states])

    def refresh_gravity(self) -> None:
        """Read the gravity of the arm's PyBullet client again (for the gravity torque)."""
        prm = p.getPhysicsEngineParameters(physicsClientId=self.client)
        self.gravity_m_s2[:] = (prm["gravityAccelerationX"], prm["gravityAccelerationY"], prm["gravityAccelerationZ"])
        self._kin_read = None

    def _read(self) -> Array:
        """One joint-state read ``[q; qd]`` (2n,) (do not modify it).

        Kept until :meth:`mark_stepped` when ``cache_reads``; the array object itself identifies
        the read (the state vector is kept with it).
        """
        st = self._state_read
        if st is None:
            q, qd, _, _ = zip(*p.getJointStates(self.body, self.joints, physicsClientId=self.client))
            st = np.array(q + qd)
            if self.cache_reads:
                self._state_read = st
        return st

    def _kinematics(self, st: Array) -> Array:
        """The state vector (:mod:`pcle_cli.sim.mtm_kernels`) of the read ``st``.

        One buffer, rewritten at each new read: do not modify it or keep it (the getters copy).
        """
        if st is not self._kin_read:
            mtm_state(st, self._dh, self._inertial, self.gravity_m_s2, self._kin)  # one buffer, rewritten
            self._kin_read = st
        return self._kin

    def haptic_vector(self) -> Array:
        """The state vector of the current state (pose, twist, Jacobian, gravity torque), one read.

        The input of the haptic kernel (layout in :mod:`pcle_cli.sim.mtm_kernels`); the kept
        array itself: do not modify it, do not keep it past the tick.
        """
        st = self._state_read  # _kinematics(_read()), inlined: the haptic tick's path
        if st is None:
            st = self._read()
        if st is not self._kin_read:
            mtm_state(st, self._dh, self._inertial, self.gravity_m_s2, self._kin)
            self._kin_read = st
        return self._kin

    def tip_pose(self) -> tuple[Array, Array]:
        """Handle pose ``(p (3,) m, R (3, 3))`` in the MTM base frame.

        Computed in double precision from the DH table at the PyBullet joint state (the
        same kinematics as the loaded URDF; PyBullet's ``getLinkState`` rounds link frames
        to single precision, about 0.1 um here).
        """
        c = self._kinematics(self._read())[0:12].copy()
        return c[0:3], c[3:12].reshape(3, 3)

    def link_state_pose(self) -> tuple[Array, Array]:
        """The handle pose as PyBullet reports it (single precision), MTM base frame."""
        st = p.getLinkState(self.body, self.tip_link, computeForwardKinematics=1, physicsClientId=self.client)
        R = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return np.asarray(st[4]) - self.base_position_m, R

    def tip_velocity(self) -> Array:
        """Handle twist ``[v (m/s); w (rad/s)]`` (6,) in the MTM base frame (``J qd``)."""
        return self._kinematics(self._read())[12:18].copy()

    def tip_state(self) -> tuple[Array, Array, Array]:
        """``(p (3,), R (3, 3), twist (6,))``: :meth:`tip_pose` and :meth:`tip_velocity` from one PyBullet read."""
        c = self._kinematics(self._read())[0:18].copy()
        return c[0:3], c[3:12].reshape(3, 3), c[12:18]

    def haptic_state(self) -> tuple[Array, Array, Array, Array, Array]:
        """``(p (3,), R (3, 3), twist (6,), J (6, n), tau_gc (n,))`` at the current state, one PyBullet read.

        The values of :meth:`tip_pose`, :meth:`tip_velocity`, :meth:`jacobian` and
        :meth:`gravity_torque`, for the haptic controller's tick (read-only arrays).
        """
        c = self._kinematics(self._read()).copy()
        c.flags.writeable = False
        return c[0:3], c[3:12].reshape(3, 3), c[12:18], c[self._jv].reshape(6, self.n), c[self._tg]

    def jacobian(self, q: ArrayLike | None = None) -> Array:
        """Geometric Jacobian (6, n) of the handle in the MTM base (rows ``[v; w]``).

        At ``q`` if given (the arm's state is not changed), else at the current state. The
        DH table's Jacobian (:mod:`pcle_cli.sim.mtm_kernels`), which agrees with PyBullet's
        ``calculateJacobian`` of the loaded URDF to ~1e-15 (``tests/test_kernels_mtm.py``).
        """
        if q is None:
            return self._kinematics(self._read())[self._jv].reshape(6, self.n).copy()
        return self.state_at(q)[self._jv].reshape(6, self.n).copy()

    def state_at(self, q: ArrayLike, qd: ArrayLike | None = None) -> Array:
        """The state vector (pose, twist, Jacobian, gravity torque) at ``(q, qd)`` (a new array).

        The arm's state is not changed; ``qd`` defaults to zero.
        """
        qqd = np.zeros(2 * self.n)
        qqd[: self.n] = np.asarray(q, dtype=float).reshape(self.n)
        if qd is not None:
            qqd[self.n:] = np.asarray(qd, dtype=float).reshape(self.n)
        out = np.empty(self._kin_size)
        mtm_state(qqd, self._dh, self._inertial, self.gravity_m_s2, out)
        return out

    def pybullet_jacobian(self, q: ArrayLike) -> Array:
        """PyBullet's ``calculateJacobian`` of the handle at ``q`` (6, n) (the model of record, for checks)."""
        ql = np.asarray(q, dtype=float).reshape(self.n).tolist()
        lin, ang = p.calculateJacobian(self.body, self.tip_link, [0.0, 0.0, 0.0], ql, self._zeros,
                                       self._zeros, physicsClientId=self.client)
        return np.array([*lin, *ang], dtype=float).reshape(6, self.n)

    def gravity_torque(self) -> Array:
        """Gravity-compensation torques (n,), N m: inverse dynamics at zero velocity and acceleration.

        From the URDF's link masses and centres of mass (:mod:`pcle_cli.sim.mtm_kernels`); it
        agrees with PyBullet's ``calculateInverseDynamics`` to ~1e-15 N m
        (:meth:`pybullet_gravity_torque`, ``tests/test_kernels_mtm.py``).
        """
        return self._kinematics(self._read())[self._tg].copy()

    def pybullet_gravity_torque(self, q: ArrayLike) -> Array:
        """PyBullet's ``calculateInverseDynamics`` at ``q`` with zero velocity and acceleration (for checks)."""
        ql = np.asarray(q, dtype=float).reshape(self.n).tolist()
        return np.array(p.calculateInverseDynamics(self.body, ql, self._zeros, self._zeros,
                                                   physicsClientId=self.client), dtype=float)

    # ------------------------------------------------------------------ actuation
    def apply_torque(self, tau: ArrayLike) -> None:
        """Command and hold joint torques (n,), N m (clipped to the efforts; non-finite -> 0).

        Call it at most once per physics step: PyBullet adds up torques given before one step.
        """
        t = np.asarray(tau, dtype=float).reshape(self.n).tolist()
        if math.isfinite(sum(t)) and -_HUGE < min(t) and max(t) < _HUGE:  # finite and so is any sum: clip here
            self._tau_list = [-e if x < -e else (e if x > e else x) for x, e in zip(t, self._effort_list)]
        else:
            tv = np.asarray(t, dtype=float)
            if not np.isfinite(tv.sum()):
                tv = np.zeros(self.n)
            self._tau_list = np.clip(tv, -self._effort, self._effort).tolist()
        self._sum_list = [a + b for a, b in zip(self._tau_list, self._hand_tau)]
        self._send(self._tau_list)  # and re-sent before every step of this client until the next command
        self._tau_sent = True

    def apply_hand_force(self, f_base: ArrayLike) -> None:
        """Push on the handle with the force ``f_base`` (3,), N, MTM base frame, and hold it.

        Applied as the joint torques ``J_v^T f`` at the present joint state (module doc). Call
        it at most once per physics step: like PyBullet's torques, two calls before one step add up.
        """
        f = np.asarray(f_base, dtype=float).reshape(3).tolist()
        if not (math.isfinite(sum(f)) and -_HUGE < min(f) and max(f) < _HUGE) and not np.isfinite(np.sum(f)):
            f = [0.0, 0.0, 0.0]
        self._hold_force(f)
        if self._f_nonzero:
            self._send(self._hand_tau)
        self._f_sent = True

    def apply_commands(self, f_base: list[float], tau: list[float], hand_tau: list[float] | None = None,
                       total: list[float] | None = None) -> None:
        """:meth:`apply_hand_force` and :meth:`apply_torque` for commands already checked, in one send.

        For the haptic kernel (``pcle_cli.trial.devices_kernels``), which gives a finite hand
        force (3,) and a finite torque (n,) clipped to the efforts, as floats; both are held
        as given (the lists are kept: do not modify them). ``hand_tau`` and ``total``, when
        given, are the hand force's joint torque ``J_v^T f`` at the present state and the sum
        of both, as :meth:`_hold_force` forms them (the kernel computes them with the same
        operations); else they are formed here.
        """
        self._tau_list = tau
        if hand_tau is None or total is None:
            self._hold_force(f_base)  # and the sum of both
        else:
            self._f_list = f_base
            self._f_nonzero = f_base != [0.0, 0.0, 0.0]
            self._hand_tau = hand_tau  # (zeros for a zero force, as the kernel forms it)
            self._sum_list = total
        self._send(self._sum_list)
        self._tau_sent = self._f_sent = True

    def _hold_force(self, f: list[float]) -> None:
        """Keep the hand force ``f`` (3 floats) and its joint torques ``J_v^T f`` at the present state."""
        self._f_list = f
        self._f_nonzero = f != [0.0, 0.0, 0.0]
        if self._f_nonzero:
            n = self.n
            jv = self._kinematics(self._read())[self._jv][: 3 * n].tolist()  # rows v_x, v_y, v_z of J
            fx, fy, fz = f
            self._hand_tau = [jv[j] * fx + jv[n + j] * fy + jv[2 * n + j] * fz for j in range(n)]
        else:
            self._hand_tau = self._zeros
        self._sum_list = [a + b for a, b in zip(self._tau_list, self._hand_tau)]

    def pre_step(self) -> None:
        """Re-send the held commands before a physics step (see the module doc).

        PyBullet adds up joint torques given before one step, so each part (motor torques,
        hand torques) is re-sent only when :meth:`apply_torque` (:meth:`apply_hand_force`) was
        not called since the last ``pre_step``; both in one call when neither was.
        """
        if not (self._tau_sent or self._f_sent):
            p.setJointMotorControlArray(self.body, self.joints, _TORQUE_CONTROL, forces=self._sum_list,
                                        physicsClientId=self.client)
        elif not self._tau_sent:
            self._send(self._tau_list)
        elif not self._f_sent and self._f_nonzero:
            self._send(self._hand_tau)
        self._tau_sent = self._f_sent = False

    def _send(self, tau: list[float]) -> None:
        p.setJointMotorControlArray(self.body, self.joints, _TORQUE_CONTROL, forces=tau, physicsClientId=self.client)
