"""The simulated Steady-Hand Eye Robot (SHER): 5 joints in PyBullet with a low-level PID.

Joints ``x, y, z`` (prismatic, m), ``tilt`` (revolute about base x, rad) and ``roll``
(revolute about the probe shaft, rad); geometry in :mod:`pcle_cli.sim.sher_urdf`.

Command path, once per physics tick (:meth:`SherRobot.apply_control`)::

    q_des ─clip to limits─► rate limit (v_max * dt) ─► quantise (resolution)
          ─► backlash (play of seeded width) ─clip─► PyBullet POSITION_CONTROL motors

- Resolution: prismatic targets are rounded to ``resolution_um``; angles to the angle that
  moves the lens by the same amount at the tilt lever (``tilt_offset + probe_length``).
- Bidirectional repeatability: each joint has a play (backlash) operator whose width is drawn
  once from the robot's seeded generator in ``[0.5, 1] * repeatability`` (angles: divided by
  the lever). Approaching a target from the two sides leaves the joint that width apart;
  moving on in one direction shows no error beyond the resolution.
- Velocity limits: enforced by the rate limiter above and by the motors' ``maxVelocity``.
- The motors are PyBullet's constraint-based PD (``positionGain``, ``velocityGain``,
  ``force``), run at the physics rate with gravity on.

Stepping (``robot.stepping``). PyBullet's joint motor is a velocity constraint: each step it
drives the joint velocity to ``rhs = kp (q_t - q) / dt + qd + kd (qd_t - qd)``, clipped to
``maxVelocity``, within ``force``; then ``q += dt qd``. With the default gains (1, 1) this is
deadbeat, ``qd+ = clip((q_t - q) / dt + qd_t, +-v_max)``. ``pybullet`` lets PyBullet's
``stepSimulation`` do it (the model of record); ``exact`` runs that recurrence in a compiled
kernel, fused with the command path (:func:`~pcle_cli.sim.robot_kernels.command_path`, one
call per physics tick), without stepping the SHER's PyBullet client (about 40x cheaper). The
two agree to 1e-9 m over a whole trial (tests/test_robot.py) as long as the motor force stays
below ``max_force_n`` (50 N; gravity on the 10 g links and tissue contact forces are far below
it). In ``exact`` mode the
PyBullet body follows the recurrence only when :meth:`SherRobot.sync_body` is called (the GUI
view does); the URDF, kinematics and Jacobians are PyBullet's in both modes.

State and reads. The command path's state, the exact recurrence's joints and the per-joint
constants live in float64 arrays fixed at setup (layouts in :mod:`pcle_cli.sim.robot_kernels`).
The lens pose, handle position, Jacobian and lens twist of one joint state are computed
together by one kernel on the first read after a step and kept until the next step; every
read hands out copies.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pybullet as pb
from numpy.typing import ArrayLike, NDArray

from pcle_cli.errors import ConfigError
from pcle_cli.jit import entry_point
from pcle_cli.profile import RobotConfig
from pcle_cli.sim import robot_kernels as rk
from pcle_cli.sim.sher_urdf import JOINT_NAMES, PROBE_LINK, TIP_LINK, write_sher_urdf

Vec = NDArray[np.float64]

_FLIP_X = np.diag([1.0, -1.0, -1.0])  # rotation by pi about x: tip frame relative to the probe link


class _KinViews:
    """Views of one kinematics buffer (robot_kernels.KIN_*): lens position, rotation, handle
    position, Jacobian and twist (never handed out: the reads copy them)."""

    __slots__ = ("p", "R", "handle", "J", "twist")

    def __init__(self, kin: Vec) -> None:
        self.p = kin[rk.KIN_P:rk.KIN_P + 3]
        self.R = kin[rk.KIN_R:rk.KIN_R + 9].reshape(3, 3)
        self.handle = kin[rk.KIN_HANDLE:rk.KIN_HANDLE + 3]
        self.J = kin[rk.KIN_J:rk.KIN_J + 30].reshape(6, 5)
        self.twist = kin[rk.KIN_TWIST:rk.KIN_TWIST + 6]


class SherRobot:
    """The SHER in a PyBullet client.

    Parameters
    ----------
    client
        PyBullet physics client id (every call passes it).
    cfg
        Robot geometry, limits and PID gains.
    rng
        Seeded generator for the backlash widths.
    physics_hz
        Physics rate; the rate limiter advances by ``v_max / physics_hz`` per tick.
    """

    def __init__(self, client: int, cfg: RobotConfig, rng: np.random.Generator, physics_hz: int = 600,
                 stepping: str | None = None) -> None:
        self.client = client
        self.cfg = cfg
        self.dt_s = 1.0 / physics_hz
        #: ``"pybullet"`` or ``"exact"`` (see the module docstring).
        self.stepping = cfg.stepping if stepping is None else stepping
        if self.stepping not in ("pybullet", "exact"):
            raise ValueError(f"stepping must be 'pybullet' or 'exact', got {self.stepping!r}")
        self.exact = self.stepping == "exact"
        #: The per-tick state (robot_kernels.X_*: exact joints, target, reference, motor command).
        self._x = np.zeros(rk.X_SIZE)
        #: The compiled entry of the exact step for ``_x`` and ``_k`` (set at the first step; they are never replaced).
        self._advance_entry: Any = None
        path = write_sher_urdf(cfg)
        try:
            self.body = pb.loadURDF(
                str(path), basePosition=[0, 0, 0], useFixedBase=True,
                flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client,
            )
        except pb.error as exc:  # pragma: no cover - a malformed URDF is a bug, not user input
            raise ConfigError(f"robot: PyBullet could not load the SHER URDF ({exc})") from None
        finally:
            path.unlink(missing_ok=True)
            path.parent.rmdir()
        names = {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=client)):
            info = pb.getJointInfo(self.body, j, physicsClientId=client)
            names[info[1].decode()] = j
            names["link:" + info[12].decode()] = j
        self.joint_indices: tuple[int, ...] = tuple(names[n] for n in JOINT_NAMES)
        self.tip_link = names["link:" + TIP_LINK]
        self.probe_link = names["link:" + PROBE_LINK]
        self._lower = np.asarray(cfg.joint_lower, dtype=float)
        self._upper = np.asarray(cfg.joint_upper, dtype=float)
        self._vmax = np.asarray(cfg.joint_velocity_limit, dtype=float)
        self.lever_m = cfg.tilt_offset_m + cfg.probe_length_m
        res_m = cfg.resolution_um * 1e-6
        self._step = np.array([res_m, res_m, res_m, res_m / self.lever_m, res_m / self.lever_m])
        rep = cfg.repeatability_um * 1e-6 * rng.uniform(0.5, 1.0, size=5)
        self.backlash = rep / np.array([1.0, 1.0, 1.0, self.lever_m, self.lever_m])
        for j in range(pb.getNumJoints(self.body, physicsClientId=client)):
            pb.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0, physicsClientId=client)
        #: Per-joint constants (robot_kernels.K_*): rate step, resolution, half backlash, limits, v_max.
        self._k = np.concatenate([self._vmax * self.dt_s, self._step, 0.5 * self.backlash, self._lower, self._upper,
                                  self._vmax, [self.dt_s, cfg.pid_position_gain, cfg.pid_velocity_gain,
                                               1.0 if cfg.velocity_feedforward else 0.0]])
        self._k.flags.writeable = False
        #: Geometry of the kinematics kernel (robot_kernels.GEOM_*), fixed at setup.
        self._geom = np.array([cfg.base_height_m, self.lever_m, cfg.tilt_offset_m])
        self._vmax_l = self._vmax.tolist()
        self._x[rk.X_BLOCKED] = -1.0  # no jammed joint
        # Joint state read once per physics tick (see :meth:`mark_stepped`), and the motor
        # commands last sent per joint (PyBullet keeps a motor's target until it is replaced).
        self._state: tuple[Vec, Vec] | None = None
        self._sent: list[tuple[float, float] | None] = [None] * 5
        # Kinematics of one joint state (robot_kernels.KIN_*), the state it is of, and views of it;
        # a scratch buffer for the kinematics at a given q (fk, handle_fk, jacobian(q)).
        self._kin = np.zeros(rk.KIN_SIZE)
        self._kin_state: tuple[Vec, Vec] | None = None
        self._kin_scratch = np.zeros(rk.KIN_SIZE)
        self._kv = _KinViews(self._kin)
        self._kv_scratch = _KinViews(self._kin_scratch)
        x = self._x
        self._xv_q, self._xv_qd = x[rk.X_Q:rk.X_Q + 5], x[rk.X_QD:rk.X_QD + 5]
        self._xv_target, self._xv_out = x[rk.X_TARGET:rk.X_TARGET + 5], x[rk.X_OUT:rk.X_OUT + 5]
        self._zero5 = np.zeros(5)  # the velocity of fk / handle_fk / jacobian(q) (the kernel only reads it)
        self.reset(np.clip(np.zeros(5), self._lower, self._upper))

    # ------------------------------------------------------------------ limits

    def joint_limits(self) -> tuple[Vec, Vec]:
        """``(lower, upper)`` joint position limits (m, m, m, rad, rad)."""
        return self._lower.copy(), self._upper.copy()

    def velocity_limits(self) -> Vec:
        """Joint speed limits (m/s, rad/s), symmetric."""
        return self._vmax.copy()

    def resolution(self) -> Vec:
        """The quantisation step of each joint's command."""
        return self._step.copy()

    # ------------------------------------------------------------------ state

    def reset(self, q: ArrayLike) -> None:
        """Place the joints at ``q`` (clipped to the limits) at rest and hold them there."""
        q = np.clip(np.asarray(q, dtype=float).reshape(5), self._lower, self._upper)
        for j, v in zip(self.joint_indices, q):
            pb.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.client)
        x = self._x
        for at in (rk.X_Q, rk.X_TARGET, rk.X_REF, rk.X_OUT):
            x[at:at + 5] = q
        x[rk.X_QD:rk.X_QD + 5] = 0.0
        x[rk.X_VEL:rk.X_VEL + 5] = 0.0
        self._state = None
        self._sent = [None] * 5
        self._send_lists(q.tolist(), [0.0] * 5)

    def mark_stepped(self) -> None:
        """Forget the joint state read since the last physics step (call after each ``stepSimulation``)."""
        self._state = None

    def joint_state(self) -> tuple[Vec, Vec]:
        """``(q, qd)`` of this physics tick, read from PyBullet once; the same object until the next step.

        Read-only: :meth:`q` and :meth:`qd` give copies to keep.
        """
        if self._state is None:
            if self.exact:
                self._state = (self._xv_q.copy(), self._xv_qd.copy())
            else:
                states = pb.getJointStates(self.body, self.joint_indices, physicsClientId=self.client)
                self._state = (np.array([s[0] for s in states]), np.array([s[1] for s in states]))
        return self._state

    def step_exact(self) -> None:
        """Advance the joints one physics tick by the motor recurrence (``exact`` stepping).

        PyBullet's motor constraint, in its order of operations: ``rhs = kp ((q_t - q) / dt) + qd
        + kd (qd_t - qd)`` clipped to ``+-v_max``, then ``q += dt rhs``
        (:func:`~pcle_cli.sim.robot_kernels.motor_step`).
        """
        rk.motor_step(self._x, self._k)

    def advance_exact(self) -> None:
        """One physics tick of ``exact`` stepping: :meth:`apply_control` then :meth:`step_exact` in
        one kernel call, and the joint state of the new tick (no :meth:`mark_stepped` needed).

        The loop's most frequent kernel call (every physics tick): after the first, it goes to the
        compiled entry point of the robot's own two buffers (:func:`pcle_cli.jit.entry_point`),
        without numba's typing of the arguments.
        """
        entry = self._advance_entry
        if entry is None:
            rk.command_path(self._x, self._k, True)
            self._advance_entry = entry_point(rk.command_path, (self._x, self._k, True))
        else:
            entry(self._x, self._k, True)
        self._state = None

    def sync_body(self) -> None:
        """Put the PyBullet body at the exact recurrence's joint state (``exact`` stepping; for views)."""
        if self.exact:
            x = self._x.tolist()
            for k, j in enumerate(self.joint_indices):
                pb.resetJointState(self.body, j, x[rk.X_Q + k], x[rk.X_QD + k], physicsClientId=self.client)

    def q(self) -> Vec:
        """Joint positions (m, m, m, rad, rad)."""
        state = self._state
        return (self.joint_state() if state is None else state)[0].copy()

    def qd(self) -> Vec:
        """Joint velocities (m/s, m/s, m/s, rad/s, rad/s)."""
        state = self._state
        return (self.joint_state() if state is None else state)[1].copy()

    def q_target(self) -> Vec:
        """The last target given to :meth:`set_joint_targets` (after clipping)."""
        return self._xv_target.copy()

    def q_motor(self) -> Vec:
        """The position the motors are driven to this tick (after rate limit, quantisation, backlash)."""
        return self._xv_out.copy()

    # ------------------------------------------------------------------ commands

    def set_joint_targets(self, q_des: ArrayLike) -> None:
        """Set the joint position target; it is clipped to the limits and reached at most at v_max."""
        if not (type(q_des) is np.ndarray and q_des.dtype == np.float64 and q_des.shape == (5,)
                and q_des.flags.c_contiguous):
            q_des = np.ascontiguousarray(np.asarray(q_des, dtype=float).reshape(5))
        if not rk.set_target(self._x, self._k, q_des):
            raise ValueError("q_des must be finite")

    def apply_control(self) -> None:
        """Advance the command path by one physics tick and command the motors (call before stepping).

        :func:`~pcle_cli.sim.robot_kernels.command_path` on the state array, with numpy's
        semantics: ``clip`` is ``min(max(x, lo), hi)`` and the quantiser rounds half to even
        keeping the sign of zero, as ``np.round`` does. ``exact`` stepping then calls
        :meth:`step_exact` (or both at once: :meth:`advance_exact`).
        """
        x = self._x
        rk.command_path(x, self._k, False)
        if not self.exact:
            self._send_lists(x[rk.X_OUT:rk.X_OUT + 5].tolist(), x[rk.X_VEL:rk.X_VEL + 5].tolist())

    @property
    def blocked(self) -> int | None:
        """Index of the jammed joint (fault injection), or ``None``."""
        k = int(self._x[rk.X_BLOCKED])
        return None if k < 0 else k

    def block_joint(self, index: int | None) -> None:
        """Jam joint ``index`` at its present position (fault injection); ``None`` frees it."""
        x = self._x
        if index is None:
            x[rk.X_BLOCKED], x[rk.X_BLOCKED_AT] = -1.0, 0.0
        elif int(x[rk.X_BLOCKED]) != index:
            x[rk.X_BLOCKED], x[rk.X_BLOCKED_AT] = float(int(index)), float(self.q()[int(index)])

    def _send_lists(self, q_l: list[float], qd_l: list[float]) -> None:
        """Command the motors; a joint whose target and velocity are unchanged keeps its command."""
        c = self.cfg
        for k, j in enumerate(self.joint_indices):
            cmd = (q_l[k], qd_l[k])
            if self._sent[k] == cmd:
                continue
            self._sent[k] = cmd
            pb.setJointMotorControl2(
                self.body, j, pb.POSITION_CONTROL, targetPosition=q_l[k], targetVelocity=qd_l[k],
                positionGain=c.pid_position_gain, velocityGain=c.pid_velocity_gain, force=c.max_force_n,
                maxVelocity=self._vmax_l[k], physicsClientId=self.client,
            )

    # ------------------------------------------------------------------ kinematics

    def _kinematics_at(self, q: ArrayLike) -> _KinViews:
        """:func:`~pcle_cli.sim.robot_kernels.kinematics` at ``q`` (zero velocity) in the scratch buffer."""
        q = np.ascontiguousarray(np.asarray(q, dtype=float).reshape(5))
        rk.kinematics(q, self._zero5, self._geom, self._kin_scratch)
        return self._kv_scratch

    def _kinematics_now(self) -> _KinViews:
        """The kinematics of this tick's joint state (computed on the first read after a step)."""
        state = self._state
        if state is None:
            state = self.joint_state()
        if state is not self._kin_state:  # the loop asks several times per tick at one joint state
            rk.kinematics(state[0], state[1], self._geom, self._kin)
            self._kin_state = state
        return self._kv

    def fk(self, q: ArrayLike) -> tuple[Vec, Vec]:
        """Analytic forward kinematics of the lens: ``(p (3,), R (3, 3))`` in the base frame.

        ``R[:, 2]`` is the optical axis (from handle to tip).
        """
        kv = self._kinematics_at(q)
        return kv.p.copy(), kv.R.copy()

    def handle_fk(self, q: ArrayLike) -> tuple[Vec, Vec]:
        """Pose of the handle (force-sensor) frame: at the roll joint, oriented like the tip frame."""
        kv = self._kinematics_at(q)
        return kv.handle.copy(), kv.R.copy()

    def jacobian(self, q: ArrayLike | None = None) -> Vec:
        """Geometric Jacobian of the lens, shape (6, 5): rows linear then angular velocity (base frame)."""
        return (self._kinematics_now() if q is None else self._kinematics_at(q)).J.copy()

    def pybullet_jacobian(self, q: ArrayLike | None = None) -> Vec:
        """The same Jacobian from PyBullet's ``calculateJacobian`` (for cross-checks)."""
        q = self.q() if q is None else np.asarray(q, dtype=float).reshape(5)
        zeros = [0.0] * 5
        lin, ang = pb.calculateJacobian(
            self.body, self.tip_link, [0.0, 0.0, 0.0], [float(v) for v in q], zeros, zeros, physicsClientId=self.client
        )
        return np.vstack([np.asarray(lin), np.asarray(ang)])

    def _link_pose(self, link: int) -> tuple[Vec, Vec]:
        st = pb.getLinkState(self.body, link, computeForwardKinematics=True, physicsClientId=self.client)
        p = np.asarray(st[4], dtype=float)
        R = np.asarray(pb.getMatrixFromQuaternion(st[5], physicsClientId=self.client), dtype=float).reshape(3, 3)
        return p, R

    def tip_pose(self) -> tuple[Vec, Vec]:
        """The lens pose ``(p, R)`` in the base frame; ``R[:, 2]`` = optical axis.

        Analytic forward kinematics at the measured joints, in double precision (PyBullet's
        link state is single precision, ~4 nm at these distances, which the third
        difference of motion smoothness would amplify by 1/dt^3); it agrees with the link
        state to < 1 nm (tests/test_robot.py).
        """
        kv = self._kinematics_now()
        return kv.p.copy(), kv.R.copy()

    def handle_pose(self) -> tuple[Vec, Vec]:
        """The handle (force-sensor) frame pose at the measured joints; orientation as the tip frame.

        Analytic (:meth:`handle_fk`, double precision) in both stepping modes; it agrees with
        PyBullet's link state of the probe link (:meth:`pybullet_handle_pose`) to < 1 nm.
        """
        kv = self._kinematics_now()
        return kv.handle.copy(), kv.R.copy()

    def pybullet_handle_pose(self) -> tuple[Vec, Vec]:
        """The handle frame pose from PyBullet's link state (single precision; for cross-checks)."""
        p, R = self._link_pose(self.probe_link)
        return p, R @ _FLIP_X

    def tip_velocity(self) -> tuple[Vec, Vec]:
        """Linear and angular velocity of the lens in the base frame: ``J(q) qd`` at the measured joints."""
        twist = self._kinematics_now().twist.copy()
        return twist[:3], twist[3:]

    def pybullet_tip_velocity(self) -> tuple[Vec, Vec]:
        """The lens velocity from PyBullet's link state (for cross-checks)."""
        st = pb.getLinkState(self.body, self.tip_link, computeLinkVelocity=True, computeForwardKinematics=True, physicsClientId=self.client)
        return np.asarray(st[6], dtype=float), np.asarray(st[7], dtype=float)
