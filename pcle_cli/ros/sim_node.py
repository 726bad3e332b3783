"""``pcle sim-node``: pcle's simulation in real time as ROS nodes on the robots' own topics.

The world of a simulated trial (PyBullet SHER, eye phantom, retina, MTM, pCLE imaging, the
seeded texture and noise) built from the same seed as ``pcle run --seed``, and the scripted
operator, run against the wall clock. Instead of pcle's framework, whatever client is on the
ROS graph closes the loop (``pcle run --backend ros``, a ``dvrk_python`` script). The node
plays the devices:

- **SHER** (``/eye_robot/FrameEE``, mm; tip-velocity commands in mm/s and rad/s): the robot's
  own joint-level controller, i.e. pcle's velocity QP and joint PID, with a command watchdog
  (no command for :data:`COMMAND_TIMEOUT_S`: zero velocity).
- **dVRK MTM** (CRTK): ``measured_cp``/``measured_js``/``measured_cv``, ``operating_state``
  (``state_command``: enable, disable, home, unhome), gravity compensation, a body wrench
  (``body/servo_cf``, applied as ``J^T W`` like the real arm), ``lock_orientation`` (a wrist
  servo to the given orientation) and ``unlock_orientation``; the clutch pedal as ``Joy``.
- **F/T sensor** at the handle (``WrenchStamped``) and the **pCLE frame grabber**
  (``sensor_msgs/Image``, mono16 or mono8, stamped at exposure).
- **Truth** for recorders only: the clearance as ``sensor_msgs/Range`` and the operator's
  task-done flag.

The scripted operator's hand acts on the MTM (``hand="mtm"``) or on the SHER's handle
(``hand="handle"``), and starts its task when the first velocity command reaches the SHER
(the surgeon starts when the robot is under control). Faults (``--inject``, the grammar of
``pcle run``) act on the published streams at operator times. Messages are stamped with the
simulated instant on the ROS clock (start + tick / physics_hz): if the simulation falls
behind the wall clock its messages age, and the client's watchdogs see it; late ticks are
counted as deadline misses.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from pcle_cli.control.qp import VelocityQP
from pcle_cli.control.spatial import rodrigues
from pcle_cli.operator.hand import MTMHand
from pcle_cli.operator.model import Operator, practice_frames
from pcle_cli.operator.path import TaskPath
from pcle_cli.profile import Profile
from pcle_cli.profile.faults import parse_faults
from pcle_cli.ros.convert import image_bytes
from pcle_cli.ros.node import RosNode, msg_class
from pcle_cli.sim.world import World
from pcle_cli.trial.devices import HandleDevice
from pcle_cli.trial.faults import FaultInjector

#: The SHER's own command watchdog: no velocity command this long -> zero velocity.
COMMAND_TIMEOUT_S = 0.1  # assumption: robot drivers drop stale velocity commands after ~100 ms
#: Wrist servo of the simulated MTM's ``lock_orientation`` [N m/rad, N m s/rad].
LOCK_K_NM_PER_RAD = 0.3  # assumption: a soft wrist servo, same order as teleop.k_r_nm_per_rad
LOCK_B_NMS_PER_RAD = 0.02  # assumption: damped enough not to ring at the wrist's low inertia
#: ``home`` keeps the MTM busy this long before it reports homed.
HOMING_S = 0.2  # assumption: a short, visible busy phase for CRTK clients that wait on is_busy
MTM_JOINTS = ("outer_yaw", "shoulder_pitch", "elbow_pitch", "wrist_platform", "wrist_pitch", "wrist_yaw", "wrist_roll")


@dataclass
class SimNodeOptions:
    """What the simulator node needs besides the profile."""

    seed: int
    hand: str = "mtm"
    start_clearance_um: float | None = None
    faults: tuple[str, ...] = ()
    image_encoding: str = "mono16"
    duration_s: float | None = None
    enabled: bool = True
    #: Publish ``/clock`` and set ``/use_sim_time``: the graph runs on the simulator's clock
    #: (real time while the machine keeps up, slower when it cannot, never out of step).
    clock: bool = True
    #: Lockstep with the client (Gazebo's lockstep, CARLA's synchronous mode): once velocity
    #: commands flow, each control tick waits, up to ``lockstep_timeout_s`` of wall time, for the
    #: client's command to the pose just published. A loaded machine then slows the simulated
    #: clock instead of making the client skip ticks; a client that stops ends the lockstep
    #: until its commands resume. Off: the simulation runs on the wall clock whatever the client does.
    lockstep: bool = False
    lockstep_timeout_s: float = 2.0


class SimNode:
    """The simulated SHER, MTM, F/T sensor and pCLE camera on ROS (see the module docstring)."""

    def __init__(self, profile: Profile, options: SimNodeOptions) -> None:
        if options.hand not in ("mtm", "handle"):
            raise ValueError(f"hand must be mtm or handle, got {options.hand!r}")
        if options.image_encoding not in ("mono8", "mono16"):
            raise ValueError(f"image encoding must be mono8 or mono16, got {options.image_encoding!r}")
        self.profile = profile
        self.options = options
        lp = profile.loop
        self.physics_hz = lp.physics_hz
        self.control_every = lp.physics_hz // lp.control_hz
        self.imaging_every = lp.physics_hz // lp.imaging_hz
        self.control_dt_s = 1.0 / lp.control_hz
        # The seeds of a simulated trial (pcle_cli.trial.loop.Trial): the same tissue, operator, noise.
        ss = np.random.SeedSequence(options.seed)
        world_ss, op_ss, dev_ss = ss.spawn(3)
        self.world = World(profile, seed=int(world_ss.generate_state(1)[0]), with_mtm=True)
        self.world.attach_imager()
        self.path = TaskPath.from_config(profile.task, self.world.pole_xy_m())
        self.operator = Operator(profile.operator, self.path, np.random.default_rng(op_ss),
                                 tolerance_m=profile.task.done_tolerance_mm * 1e-3)
        clearance_um = options.start_clearance_um if options.start_clearance_um is not None \
            else profile.task.start_clearance_um
        self.world.place_probe(self.path.start_xy_m, clearance_um * 1e-6)
        self.operator.familiarise(practice_frames(self.world, profile.operator))  # as the in-process trial
        self.mtm = self.world.mtm
        tele = profile.teleop
        self.R_mtm_sher = Rotation.from_euler("xyz", tele.mtm_sher_rpy_deg, degrees=True).as_matrix()
        self.mtm_hand = MTMHand(profile.operator, tele.beta, self.R_mtm_sher)
        self.mtm_hand.reset(self.mtm.tip_pose()[0])
        self.handle = HandleDevice(profile, self.world, np.random.default_rng(dev_ss))
        self.handle.reset(self.world)
        robot = self.world.robot
        lo, hi = robot.joint_limits()
        vl = robot.velocity_limits()
        self.q_lo, self.q_hi = np.asarray(lo, float), np.asarray(hi, float)
        self.qp = VelocityQP(lo, hi, -vl, vl, self.control_dt_s, damping=profile.control.qp_damping)
        self.q_cmd = robot.q()
        self.injector = FaultInjector(parse_faults(options.faults))
        # device state, written by callbacks (under self.lock) and read by the loop
        self.lock = threading.Lock()
        self.cmd_cond = threading.Condition(self.lock)
        self.cmd_count = 0
        self._lockstep_on = False
        self.lockstep_waits = 0
        self.lockstep_timeouts = 0
        self.cmd_v_mm_s = np.zeros(3)
        self.cmd_w_rad_s = np.zeros(3)
        self.cmd_recv_tick: int | None = None
        self.mtm_state = "ENABLED" if options.enabled else "DISABLED"
        self.mtm_homed = bool(options.enabled)
        self.mtm_busy_until = -math.inf
        self.gravity_compensation = True
        self.body_wrench = np.zeros(6)
        self.lock_R: np.ndarray | None = None
        self._state_dirty = True
        # loop state
        self.tick = 0
        self.op_tick0: int | None = None
        self.clutch = False
        self.frame: np.ndarray | None = None
        self.frame_t_s = -1.0
        self.frame_cr_for_operator = 0.0
        self.done = False
        self.deadline_misses = 0
        self.frames_published = 0
        self.node: RosNode | None = None
        self.t0_ns = 0
        self._stop = threading.Event()
        self._count_at_publish = 0

    # ------------------------------------------------------------------ ROS wiring

    def _t(self, key: str) -> str:
        return self.profile.ros.topic(key)

    def connect(self) -> None:
        """Register the node, advertise the device topics and subscribe to the commands."""
        cfg = self.profile.ros
        self.node = node = RosNode(f"{cfg.node_name}_sim")
        t = self._t
        node.publisher(t("sher_pose"), cfg.sher_pose_type)
        node.publisher(t("image"), "sensor_msgs/Image")
        node.publisher(t("mtm_measured_cp"), cfg.mtm_measured_cp_type)
        node.publisher(t("mtm_measured_js"), "sensor_msgs/JointState")
        node.publisher(t("mtm_measured_cv"), "geometry_msgs/TwistStamped")
        node.publisher(t("mtm_operating_state"), "crtk_msgs/OperatingState", latch=True)
        node.publisher(t("clutch"), "sensor_msgs/Joy", latch=True)
        node.publisher(t("force"), "geometry_msgs/WrenchStamped")
        if t("truth"):
            node.publisher(t("truth"), "sensor_msgs/Range")
        if t("task_done"):
            node.publisher(t("task_done"), "std_msgs/Bool", latch=True)
        # a device acts on every command as it arrives (stamped or not)
        for key, topic, msgtype, handler in (
                ("cmd_v", t("sher_velocity"), "geometry_msgs/Vector3", self._on_velocity),
                ("cmd_w", t("sher_angular_velocity"), "geometry_msgs/Vector3", self._on_angular),
                ("servo_cf", t("mtm_body_servo_cf"), "geometry_msgs/WrenchStamped", self._on_wrench),
                ("gravity", t("mtm_gravity_compensation"), "std_msgs/Bool", self._on_gravity),
                ("lock", t("mtm_lock_orientation"), "geometry_msgs/Quaternion", self._on_lock),
                ("unlock", t("mtm_unlock_orientation"), "std_msgs/Empty", self._on_unlock),
                ("state_command", t("mtm_state_command"), "crtk_msgs/StringStamped", self._on_state_command),
                ("cf_absolute", t("mtm_body_cf_absolute"), "std_msgs/Bool", None)):
            node.subscribe(key, topic, msgtype, None, on_message=handler)
        if self.options.clock:
            node.publisher("/clock", "rosgraph_msgs/Clock")
            node.rospy.set_param("/use_sim_time", True)

    def _finite3(self, v: Any) -> np.ndarray | None:
        a = np.array([float(v.x), float(v.y), float(v.z)])
        return a if np.all(np.isfinite(a)) else None

    def _on_velocity(self, msg: Any) -> None:
        v = self._finite3(msg)
        with self.lock:
            self.cmd_v_mm_s = np.zeros(3) if v is None else v  # a NaN command stops the robot
            self.cmd_recv_tick = self.tick
            self.cmd_count += 1
            self.cmd_cond.notify_all()

    def _on_angular(self, msg: Any) -> None:
        w = self._finite3(msg)
        with self.lock:
            self.cmd_w_rad_s = np.zeros(3) if w is None else w

    def _on_wrench(self, msg: Any) -> None:
        f, tq = self._finite3(msg.wrench.force), self._finite3(msg.wrench.torque)
        with self.lock:
            self.body_wrench = np.zeros(6) if f is None or tq is None else np.concatenate([f, tq])

    def _on_gravity(self, msg: Any) -> None:
        with self.lock:
            self.gravity_compensation = bool(msg.data)

    def _on_lock(self, msg: Any) -> None:
        q = np.array([msg.x, msg.y, msg.z, msg.w], dtype=float)
        n = float(np.linalg.norm(q))
        with self.lock:
            self.lock_R = Rotation.from_quat(q / n).as_matrix() if np.isfinite(n) and n > 0.5 else None

    def _on_unlock(self, msg: Any) -> None:
        with self.lock:
            self.lock_R = None

    def _on_state_command(self, msg: Any) -> None:
        cmd = str(msg.string).strip().lower()
        with self.lock:
            if cmd == "enable":
                self.mtm_state = "ENABLED"
            elif cmd == "disable":
                self.mtm_state, self.mtm_homed = "DISABLED", False
            elif cmd == "home" and self.mtm_state == "ENABLED":
                self.mtm_busy_until = time.monotonic() + HOMING_S
            elif cmd == "unhome":
                self.mtm_homed = False
            self._state_dirty = True

    # ------------------------------------------------------------------ messages

    def _header(self, msg: Any, t_s: float, frame_id: str = "") -> Any:
        msg.header.stamp = self.node.stamp(self.t0_ns + round(t_s * 1e9))  # type: ignore[union-attr]
        msg.header.frame_id = frame_id
        return msg

    def _publish_pose(self, topic: str, msgtype: str, p: np.ndarray, R: np.ndarray, t_s: float, scale: float) -> None:
        assert self.node is not None
        msg = msg_class(msgtype)()
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        name = msgtype.rsplit("/", 1)[-1]
        if name == "PoseStamped":
            self._header(msg, t_s)
            pos, q = msg.pose.position, msg.pose.orientation
        elif name == "TransformStamped":
            self._header(msg, t_s)
            pos, q = msg.transform.translation, msg.transform.rotation
        else:
            pos, q = msg.translation, msg.rotation
        pos.x, pos.y, pos.z = (float(c) * scale for c in p)
        q.x, q.y, q.z, q.w = float(x), float(y), float(z), float(w)
        self.node.publish(topic, msg)

    def _publish_state(self, t_s: float) -> None:
        assert self.node is not None
        with self.lock:
            if self.mtm_busy_until != -math.inf and time.monotonic() >= self.mtm_busy_until:
                self.mtm_busy_until, self.mtm_homed, self._state_dirty = -math.inf, True, True
            busy = self.mtm_busy_until != -math.inf
            state, homed = self.mtm_state, self.mtm_homed
            dirty, self._state_dirty = self._state_dirty, False
        if not dirty and self.tick % self.physics_hz:  # on change, and once a second
            return
        msg = self._header(msg_class("crtk_msgs/OperatingState")(), t_s)
        msg.state, msg.is_homed, msg.is_busy = state, homed, busy
        self.node.publish(self._t("mtm_operating_state"), msg)

    def _publish_clutch(self, pressed: bool, t_s: float) -> None:
        assert self.node is not None
        msg = self._header(msg_class("sensor_msgs/Joy")(), t_s)
        msg.axes, msg.buttons = [], [1 if pressed else 0]
        self.node.publish(self._t("clutch"), msg)

    # ------------------------------------------------------------------ simulation

    @property
    def op_time_s(self) -> float | None:
        """Time since the operator started (``None`` before the first SHER command)."""
        return None if self.op_tick0 is None else (self.tick - self.op_tick0) / self.physics_hz

    def _acquire_frame(self, t_s: float) -> None:
        img = self.world.render_frame(lateral_velocity_m_s=None)
        self.frame, self.frame_t_s = img, t_s
        op_t = self.op_time_s
        if op_t is not None:
            img = self.injector.frame(op_t, img)
            if img is None:
                return  # an injected stall: the grabber publishes nothing
        assert self.node is not None
        data, step = image_bytes(img, self.options.image_encoding)
        msg = self._header(msg_class("sensor_msgs/Image")(), t_s, "pcle_lens")
        msg.height, msg.width = int(img.shape[0]), int(img.shape[1])
        msg.encoding, msg.is_bigendian, msg.step, msg.data = self.options.image_encoding, 0, step, data
        self.node.publish(self._t("image"), msg)
        self.frames_published += 1

    def _operator_tick(self) -> None:
        """The operator's hand on the MTM or the handle (from the first SHER command on)."""
        op_t = self.op_time_s
        if op_t is None:
            return
        from pcle_cli.focus.cr import cr as cr_score

        robot = self.world.robot
        tip_p, _ = robot.tip_pose()
        if self.frame is not None and self.frame_t_s != getattr(self, "_cr_t", None):
            self._cr_t = self.frame_t_s
            self.frame_cr_for_operator = cr_score(self.frame)  # as the simulated loop hands it over
        frame_t_op = self.frame_t_s - self.op_tick0 / self.physics_hz if self.frame is not None else -1.0  # type: ignore[operator]
        intent = self.operator.step(op_t, self.frame, frame_t_op, self.frame_cr_for_operator, tip_p)
        if intent.done and not self.done:
            self.done = True
            if self._t("task_done"):
                assert self.node is not None
                self.node.publish(self._t("task_done"), msg_class("std_msgs/Bool")(True))
        if self.options.hand == "mtm":
            p_mtm, _, twist = self.mtm.tip_state()
            action = self.mtm_hand.step(intent, p_mtm, twist[:3], self.control_dt_s)
            self.mtm.apply_hand_force(action.force_n)
            if bool(action.clutch) != self.clutch:
                self.clutch = bool(action.clutch)
                self._publish_clutch(self.clutch, self.tick / self.physics_hz)
        else:
            self.handle.update(intent, self.world, self.control_dt_s)

    def _sher_tick(self) -> None:
        """The SHER's own controller: tip twist command -> QP -> joint setpoint -> PID."""
        robot = self.world.robot
        with self.lock:
            recv = self.cmd_recv_tick
            fresh = recv is not None and (self.tick - recv) / self.physics_hz <= COMMAND_TIMEOUT_S
            xd = np.concatenate([self.cmd_v_mm_s * 1e-3, self.cmd_w_rad_s]) if fresh else np.zeros(6)
            started = recv is not None
        if started and self.op_tick0 is None:
            self.op_tick0 = self.tick
        q = robot.q()
        qd = np.zeros(5)
        if np.any(xd):
            sol = self.qp.solve(robot.jacobian(), xd, q)
            if sol.found and np.all(np.isfinite(sol.qd)):
                qd = sol.qd
        self.q_cmd = np.clip(self.q_cmd + qd * self.control_dt_s, self.q_lo, self.q_hi)
        robot.set_joint_targets(self.q_cmd)

    def _mtm_tick(self) -> None:
        """The simulated dVRK arm: body wrench, wrist lock and gravity compensation as joint torques."""
        p, R, twist, jac, tau_gc = self.mtm.haptic_state()
        with self.lock:
            w = self.body_wrench.copy()
            lock_R = self.lock_R
            gravity = self.gravity_compensation or self.mtm_state != "ENABLED"  # a passive arm is counterbalanced
            enabled = self.mtm_state == "ENABLED"
        if not enabled:
            w[:] = 0.0
        if lock_R is not None and enabled:
            w[3:] += LOCK_K_NM_PER_RAD * rodrigues(lock_R @ R.T) - LOCK_B_NMS_PER_RAD * np.asarray(twist[3:])
        tau = jac.T.dot(w) + (tau_gc if gravity else 0.0)
        self.mtm.apply_torque(tau)

    def _publish_measurements(self, t_s: float) -> None:
        assert self.node is not None
        cfg = self.profile.ros
        robot = self.world.robot
        p, R = robot.tip_pose()
        self._publish_pose(self._t("sher_pose"), cfg.sher_pose_type, p, R, t_s, 1e3)
        op_t = self.op_time_s
        p_mtm, R_mtm, twist = self.mtm.tip_state()
        arrived = True if op_t is None else self.injector.mtm(op_t, p_mtm)[1]
        if arrived:
            self._publish_pose(self._t("mtm_measured_cp"), cfg.mtm_measured_cp_type, p_mtm, R_mtm, t_s, 1.0)
            js = self._header(msg_class("sensor_msgs/JointState")(), t_s)
            js.name = list(MTM_JOINTS[: self.mtm.n])
            js.position = self.mtm.q().tolist()
            js.velocity = self.mtm.qd().tolist()
            self.node.publish(self._t("mtm_measured_js"), js)
            cv = self._header(msg_class("geometry_msgs/TwistStamped")(), t_s)
            (cv.twist.linear.x, cv.twist.linear.y, cv.twist.linear.z,
             cv.twist.angular.x, cv.twist.angular.y, cv.twist.angular.z) = (float(c) for c in twist)
            self.node.publish(self._t("mtm_measured_cv"), cv)
        if self.options.hand == "handle":
            wr, ok = (self.handle.sensor_wrench(), True) if op_t is None else \
                self.injector.wrench(op_t, self.handle.sensor_wrench())
            if ok:
                ws = self._header(msg_class("geometry_msgs/WrenchStamped")(), t_s, "sher_ee")
                (ws.wrench.force.x, ws.wrench.force.y, ws.wrench.force.z,
                 ws.wrench.torque.x, ws.wrench.torque.y, ws.wrench.torque.z) = (float(c) for c in wr)
                self.node.publish(self._t("force"), ws)
        if self._t("truth"):
            rng = self._header(msg_class("sensor_msgs/Range")(), t_s, "pcle_lens")
            rng.radiation_type, rng.field_of_view = 1, 0.0  # INFRARED: a light path along the optical axis
            rng.min_range, rng.max_range = -1.0, 1.0
            c = self.world.clearance_m()
            rng.range = float(c) if math.isfinite(c) else math.inf
            self.node.publish(self._t("truth"), rng)
        self._publish_state(t_s)

    def _publish_clock(self, t_s: float) -> None:
        if self.options.clock:
            assert self.node is not None
            self.node.publish("/clock", msg_class("rosgraph_msgs/Clock")(self.node.stamp(self.t0_ns + round(t_s * 1e9))))

    def step(self) -> None:
        """Advance one physics tick (and publish what a real device would at this tick)."""
        t_s = self.tick / self.physics_hz
        if self.tick % self.imaging_every == 0 or self.tick % self.control_every == 0:
            self._publish_clock(t_s)
        if self.tick % self.imaging_every == 0:
            self._acquire_frame(t_s)
        if self.tick % self.control_every == 0:
            self._sher_tick()
            self._operator_tick()
            self._mtm_tick()
            with self.lock:
                self._count_at_publish = self.cmd_count
            self._publish_measurements(t_s)
        self.world.step()  # (it re-sends the MTM's held torques before each step of the arm's client)
        self.tick += 1

    def _await_command(self) -> float:
        """Lockstep: wait for the client's command to the pose just published; the wall seconds waited."""
        if not self.options.lockstep or self.op_tick0 is None:
            return 0.0
        t_start = time.perf_counter()
        with self.cmd_cond:
            if not self._lockstep_on:
                # (re)enter the lockstep once commands flow again (the first one, or after a timeout)
                self._lockstep_on = self.cmd_recv_tick is not None and self.tick - self.cmd_recv_tick <= self.control_every
                self._count_at_publish = self.cmd_count
                return 0.0
            count = self._count_at_publish
            got = self.cmd_cond.wait_for(lambda: self.cmd_count > count or self._stop.is_set(),
                                         timeout=self.options.lockstep_timeout_s)
            self.lockstep_waits += 1
            if not got:
                self.lockstep_timeouts += 1
                self._lockstep_on = False
        return time.perf_counter() - t_start

    def stop(self) -> None:
        """End the loop after the current tick."""
        self._stop.set()

    def run(self, on_start: Any = None) -> dict[str, Any]:
        """Run in real time until :meth:`stop` (or ``duration_s`` of wall time); returns counters."""
        if self.node is None:
            self.connect()
        assert self.node is not None
        self.t0_ns = time.time_ns() // 1_000_000 * 1_000_000  # the simulated clock starts at the wall time
        self._publish_clock(0.0)
        self._publish_clutch(False, 0.0)
        if self._t("task_done"):
            self.node.publish(self._t("task_done"), msg_class("std_msgs/Bool")(False))
        if on_start is not None:
            on_start()
        wall0 = time.perf_counter()
        end = math.inf if self.options.duration_s is None else self.options.duration_s
        late_limit = 1.0 / self.profile.loop.control_hz
        while not self._stop.is_set():
            self.step()
            if self.tick % self.control_every == 1 % self.control_every:
                wall0 += self._await_command()  # time spent waiting for the client is not lateness
            if self.tick % self.control_every == 0:
                lag = wall0 + self.tick / self.physics_hz - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
                elif lag < -late_limit:
                    self.deadline_misses += 1
            if self.tick / self.physics_hz >= end:
                break
        wall = time.perf_counter() - wall0
        sim_s = self.tick / self.physics_hz
        return {"sim_time_s": round(sim_s, 3), "wall_time_s": round(wall, 3),
                "rtf": round(sim_s / wall, 3) if wall > 0 else None, "deadline_misses": self.deadline_misses,
                "frames": self.frames_published, "operator_started": self.op_tick0 is not None, "done": self.done,
                "lockstep_waits": self.lockstep_waits, "lockstep_timeouts": self.lockstep_timeouts}

    def close(self) -> None:
        """Leave the graph and release the physics client."""
        if self.node is not None:
            if self.options.clock:
                try:
                    self.node.rospy.delete_param("/use_sim_time")
                except Exception:  # noqa: BLE001 - the master is gone: nothing to clean
                    pass
            self.node.shutdown()
            self.node = None
        self.world.close()


def run_sim_node(profile: Profile, options: SimNodeOptions, on_start: Any = None) -> dict[str, Any]:
    """Build, connect and run the simulator node until SIGINT/SIGTERM or the duration."""
    from pcle_cli.trial.warmup import warm_kernels

    # the kernels compiled before the real-time loop: the teleop path (MTM) or the handle's
    warm_kernels(profile, "hybrid-teleop" if options.hand == "mtm" else "hybrid-cooperative")
    node = SimNode(profile, options)
    try:
        node.connect()
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: node.stop())
        return node.run(on_start=on_start)
    finally:
        node.close()
