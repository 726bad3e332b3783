"""Input devices between the simulated hand and the world: freehand, handle, MTM.

The framework's lateral kind decides the device; the hand parameters are the same
for every framework (DESIGN §2). Each device, once per control tick, turns the
operator's :class:`~pcle_cli.operator.model.HandIntent` into physics (a probe pose, a
force on the SHER handle, a force on the MTM) and exposes what the system measures:
the force/torque sensor reading and the clutch pedal.

The MTM-side haptic controller (paper §III-B) lives in :class:`MTMDevice`: it runs its
own copy of the teleoperation mapping from measured quantities only (MTM pose and
velocity, SHER forward kinematics, the pedal), computes the compliance wrench and
applies ``tau = J^T W + tau_gc`` to the MTM.
"""

from __future__ import annotations

import numpy as np

from pcle_cli.control.haptics import compliance_wrench, haptic_torque
from pcle_cli.control.teleop import TeleopMapping
from pcle_cli.operator.hand import HandleImpedance, ManualHand, MTMHand
from pcle_cli.operator.model import HandIntent
from pcle_cli.profile import Profile
from pcle_cli.sim.force_sensor import ForceSensor
from pcle_cli.sim.mtm_kernels import state_size
from pcle_cli.sim.world import World
from pcle_cli.trial.devices_kernels import (ANCHORED, HANDLE_PAR_SIZE, HELD, PAR_SIZE, PEDAL, STATE_SIZE,
                                           handle_device_tick, mtm_device_tick)

ZERO6 = np.zeros(6)
_ZERO3 = (0.0, 0.0, 0.0)


class ManualDevice:
    """Freehand probe: the probe is where the hand is, tremor included; the robot does nothing.

    In simulation the SHER model is the probe's carrier: its joints are set kinematically
    to the hand pose every control tick (no PID, no velocity limit, no help). Frames are blurred
    by the lens displacement over the exposure, as in every other mode (``v_m_s``, the hand's
    velocity over one control tick, is kept for diagnostics only).
    """

    pedal = False

    def __init__(self, profile: Profile, world: World) -> None:
        p0, r0 = world.robot.tip_pose()
        self.hand = ManualHand(profile.operator, p0, r0)
        self.p_target = p0.copy()
        self.v_m_s = np.zeros(3)
        self._offset = world.robot.fk(np.zeros(5))[0]

    def reset(self, world: World) -> None:
        """Grip the probe where it is."""
        p0, _ = world.robot.tip_pose()
        self.hand.reset(p0)
        self.p_target = p0.copy()
        self.v_m_s = np.zeros(3)

    def update(self, intent: HandIntent, world: World, dt_s: float) -> None:
        """Move the hand (and with it the probe)."""
        p_new, _ = self.hand.step(intent, dt_s)
        self.v_m_s = (p_new - self.p_target) / dt_s
        self.p_target = p_new
        q = world.robot.q()
        q[:3] = self.p_target - self._offset
        q[3:] = 0.0
        world.robot.reset(q)

    def sensor_wrench(self) -> np.ndarray:
        """No force sensor in the loop when freehand."""
        return ZERO6


class HandleDevice:
    """The hand on the SHER's handle, measured by the 6-DOF force/torque sensor.

    The tick's own arithmetic (the hand's force, its turn into the end-effector frame and the
    sensor's reading) is one compiled kernel (:func:`pcle_cli.trial.devices_kernels.handle_device_tick`)
    with the formulas of :class:`~pcle_cli.operator.hand.HandleImpedance` and
    :class:`~pcle_cli.sim.force_sensor.ForceSensor`; the sensor's noise is drawn from its own
    generator as before (the same stream). The hand's lead ``hand.lead_m`` is the kernel's
    state (a view); a hand or sensor of another class runs through the objects.
    """

    pedal = False

    def __init__(self, profile: Profile, world: World, rng: np.random.Generator) -> None:
        self.hand = HandleImpedance(profile.operator, profile.cooperative.alpha_um_s_per_n * 1e-6)
        self.sensor = ForceSensor(profile.cooperative, rng)
        self.reading = ZERO6.copy()
        self._lead = np.zeros(3)
        self._par = np.zeros(HANDLE_PAR_SIZE)
        self._seen: tuple[object, ...] = (None,) * 4
        # load the kernel now (setup) rather than at the first tick
        z3, par = np.zeros(3), np.ones(HANDLE_PAR_SIZE)
        handle_device_tick(z3, z3, z3, z3, z3, 1.0, 0.005, z3, np.eye(3), np.zeros(6), np.zeros(3), par, np.empty(6))

    def reset(self, world: World) -> None:
        """Relax the grip."""
        self.hand.reset()
        self.reading = ZERO6.copy()

    def _load(self) -> None:
        """Copy the hand's lead and the hand's and the sensor's parameters into the kernel's arrays."""
        hand, sensor, par = self.hand, self.sensor, self._par
        cfg = hand.cfg
        self._lead[:] = hand.lead_m
        hand.lead_m = self._lead  # a view: the kernel moves the lead
        par[0:6] = (hand.alpha, hand.k, hand.b, cfg.grip_time_constant_s, cfg.max_hand_force_n, cfg.motor_noise_fraction)
        par[6:12] = sensor.bias
        par[12:18] = sensor.noise_std
        par[18:24] = sensor.resolution
        self._seen = (hand.lead_m, sensor.bias, sensor.noise_std, sensor.resolution)

    def update(self, intent: HandIntent, world: World, dt_s: float) -> None:
        """The hand pushes; the sensor reads the wrench in the end-effector frame."""
        hand, sensor = self.hand, self.sensor
        if type(hand) is not HandleImpedance or type(sensor) is not ForceSensor:
            self._update_objects(intent, world, dt_s)
            return
        seen = self._seen
        if (hand.lead_m is not seen[0] or sensor.bias is not seen[1] or sensor.noise_std is not seen[2]
                or sensor.resolution is not seen[3]):
            self._load()
        robot = world.robot
        # the sensor frame is oriented as the tip frame (robot.handle_pose); the hand force does
        # not depend on where the handle is, only on how fast it moves
        r = robot.tip_pose()[1]
        v = robot.tip_velocity()[0]
        noise = sensor.next_normals()
        reading = np.empty(6)  # a new array each tick: the loop keeps readings
        if handle_device_tick(intent.v_lateral_m_s, intent.v_axial_m_s, intent.tremor_m, intent.tremor_v_m_s,
                              intent.motor_noise, intent.hand_gain, dt_s, v, r, noise, self._lead, self._par,
                              reading):
            raise ValueError("ForceSensor.measure: the true value must be finite")
        self.reading = reading

    def _update_objects(self, intent: HandIntent, world: World, dt_s: float) -> None:
        """:meth:`update` through the Python objects (any hand or sensor class)."""
        p, r = world.robot.handle_pose()
        v = world.robot.tip_velocity()[0]
        f_base = self.hand.force_n(intent, p, v, dt_s)
        fx, fy, fz = r.T.dot(f_base).tolist()  # .dot: the same BLAS product as @, sooner
        self.reading = self.sensor.measure([fx, fy, fz, 0.0, 0.0, 0.0])
        self._seen = (None,) * 4

    def sensor_wrench(self) -> np.ndarray:
        """Latest sensor reading [N, N m], end-effector frame."""
        return self.reading


class MTMDevice:
    """The hand on the MTM, and the MTM-side haptic controller (gravity compensation + compliance).

    The tick runs as one compiled kernel (:func:`pcle_cli.trial.devices_kernels.mtm_device_tick`)
    on arrays fixed at setup, with the formulas of :class:`~pcle_cli.operator.hand.MTMHand`,
    :class:`~pcle_cli.control.teleop.TeleopMapping` and :mod:`pcle_cli.control.haptics`; the
    hand's and the mapping's state live in the kernel's state vector and are shared with those
    objects (``hand.x_hand_m`` and ``hand.centre_m`` are views of it, the mapping's anchors are
    written back when they change). A hand of another class (a subclass such as the keyboard's
    clutch hand) runs through the Python objects instead (:meth:`_update_objects`).
    """

    def __init__(self, profile: Profile, world: World) -> None:
        if world.mtm is None:
            raise ValueError("MTMDevice needs a world built with the MTM")
        tele = profile.teleop
        self.mtm = world.mtm
        self.mapping = TeleopMapping.from_config(tele)
        self.hand = MTMHand(profile.operator, tele.beta, self.mapping.R_mtm_sher)
        self.k_p, self.b, self.k_r = tele.k_p_n_per_m, tele.b_n_s_per_m, tele.k_r_nm_per_rad
        self.pedal = False
        n = self.mtm.n
        self._state = np.zeros(STATE_SIZE)
        self._par = np.zeros(PAR_SIZE + n)
        self._out = np.zeros(3 + 3 * n)
        self._seen: tuple[object, ...] = (None,) * 6  # the hand's and the mapping's state the kernel holds
        self._code = -1  # the kernel's last answer (-1: none since the last load)
        # load the kernel now (setup) rather than at the first tick
        z3, par = np.zeros(3), np.ones(PAR_SIZE + n)
        mtm_device_tick(np.zeros(state_size(n)), z3, z3, z3, z3, z3, 1.0, 0.005, z3, np.eye(3),
                        np.zeros(STATE_SIZE), par, np.empty(3 + 3 * n))

    # ------------------------------------------------------------------ kernel state
    def _load(self) -> None:
        """Copy the hand's and the mapping's state and parameters into the kernel's arrays.

        Parameters (the hand's configuration, the gains, ``R_mtm_sher``) are read here: at the
        first tick and after any change of the hand's or the mapping's state from outside
        (``reset``); change them only before a reset.
        """
        hand, m, st, par = self.hand, self.mapping, self._state, self._par
        cfg = hand.cfg
        st[0:3] = hand.x_hand_m
        st[3:6] = hand.centre_m
        hand.x_hand_m, hand.centre_m = st[0:3], st[3:6]  # views: the kernel moves the hand
        st[6] = 1.0 if hand.clutch else 0.0
        anchored = m.anchored
        p0, s0 = m.anchors if anchored else (np.zeros(3), np.zeros(3))
        st[7:10], st[10:13] = p0, s0
        hold = m._p_hold
        st[13:16] = 0.0 if hold is None else hold
        st[16] = 0.0 if hold is None else 1.0
        st[17] = 1.0 if m.clutched else 0.0
        st[18] = 1.0 if anchored else 0.0
        par[0] = hand.beta
        par[1:10] = np.asarray(hand.R, dtype=float).reshape(9)
        par[10], par[11] = hand.k, hand.b
        par[12] = cfg.mtm_workspace_radius_mm * 1e-3
        par[13] = cfg.max_hand_force_n
        par[14] = cfg.mtm_reposition_speed_mm_s * 1e-3
        par[15] = cfg.motor_noise_fraction
        par[16] = m.beta
        par[17:26] = m.R_mtm_sher.reshape(9)
        par[26], par[27], par[28] = self.k_p, self.b, self.k_r
        par[PAR_SIZE:] = self.mtm._effort
        self._seen = (hand.x_hand_m, hand.centre_m, hand.clutch, m._p_mtm0, m._p_sher0, m._p_hold)
        self._code = -1

    def _store(self, code: int) -> None:
        """Write the kernel's clutch decisions back into the hand and the mapping."""
        st, m = self._state, self.mapping
        pedal = bool(code & PEDAL)
        self.hand.clutch = pedal
        if code & ANCHORED:
            m._p_mtm0, m._p_sher0, m._p_hold = st[7:10].copy(), st[10:13].copy(), None
        if code & HELD:
            m._p_hold = st[13:16].copy()
        m._clutched = pedal
        self.pedal = pedal
        self._seen = (self.hand.x_hand_m, self.hand.centre_m, pedal, m._p_mtm0, m._p_sher0, m._p_hold)
        self._code = code

    # ------------------------------------------------------------------ the tick
    def reset(self, world: World) -> None:
        """Grip the MTM where it is and anchor the haptic mapping."""
        p_mtm, _ = self.mtm.tip_pose()
        self.hand.reset(p_mtm)
        self.mapping.anchor(p_mtm, world.robot.tip_pose()[0])
        self.pedal = False

    def update(self, intent: HandIntent, world: World, dt_s: float) -> None:
        """Hand force on the MTM, clutch, and the haptic torque for the next physics ticks."""
        if type(self.hand) is not MTMHand:
            self._update_objects(intent, world, dt_s)
            return
        hand, m = self.hand, self.mapping
        seen = self._seen
        # someone else moved the hand or the mapping (a reset, a new anchor): reload the kernel's state
        if (hand.x_hand_m is not seen[0] or hand.centre_m is not seen[1] or hand.clutch is not seen[2]
                or m._p_mtm0 is not seen[3] or m._p_sher0 is not seen[4] or m._p_hold is not seen[5]):
            self._load()
        mtm = self.mtm
        kin = mtm.haptic_vector()  # one joint-state read (the arm does not move within the tick)
        p_sher, r_sher = world.robot.tip_pose()
        out = self._out
        code = mtm_device_tick(kin, intent.v_lateral_m_s, intent.v_axial_m_s, intent.tremor_m,
                               intent.tremor_v_m_s, intent.motor_noise, intent.hand_gain, dt_s,
                               p_sher, r_sher, self._state, self._par, out)
        if code != self._code:  # a clutch press or release: tell the hand and the mapping
            self._store(code)
        vals = out.tolist()
        n = mtm.n
        mtm.apply_commands(vals[:3], vals[3:3 + n], vals[3 + n:3 + 2 * n], vals[3 + 2 * n:])

    def _update_objects(self, intent: HandIntent, world: World, dt_s: float) -> None:
        """:meth:`update` through the Python objects (any hand class)."""
        mtm = self.mtm
        # one joint-state read for the pose, the twist, the Jacobian and the gravity torque
        # (the arm does not move within the tick); read-only arrays
        p_mtm, r_mtm, twist, jac, tau_gc = mtm.haptic_state()
        v_mtm = twist[:3]
        action = self.hand.step(intent, p_mtm, v_mtm, dt_s)
        self.pedal = bool(action.clutch)
        mtm.apply_hand_force(action.force_n)
        p_sher, r_sher = world.robot.tip_pose()
        self.mapping.clutch(self.pedal, p_mtm, p_sher)
        if self.pedal:
            wrench = compliance_wrench(_ZERO3, _ZERO3, v_mtm, 0.0, self.b, 0.0)
        else:
            eps, theta = self.mapping.tracking_error(p_mtm, r_mtm, p_sher, r_sher)
            eps_m, theta_m = self.mapping.error_in_mtm(eps, theta)
            wrench = compliance_wrench(eps_m, theta_m, v_mtm, self.k_p, self.b, self.k_r)
        mtm.apply_torque(haptic_torque(jac, wrench, tau_gc))
        self._seen = (None,) * 6

    def sensor_wrench(self) -> np.ndarray:
        """The SHER's handle is not touched in teleoperation."""
        return ZERO6


def make_device(lateral: str, profile: Profile, world: World, rng: np.random.Generator) -> ManualDevice | HandleDevice | MTMDevice:
    """The device of a framework's lateral kind."""
    if lateral == "hand":
        return ManualDevice(profile, world)
    if lateral == "admittance":
        return HandleDevice(profile, world, rng)
    if lateral == "teleop":
        return MTMDevice(profile, world)
    raise ValueError(f"unknown lateral kind {lateral!r}")
