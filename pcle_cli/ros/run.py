"""``pcle run --backend ros``: a framework against whatever publishes the robots' topics.

The same framework registry, safety monitor, recorder and run directory as the simulated
loop (:mod:`pcle_cli.trial.loop`); the devices are ROS topics (:mod:`pcle_cli.profile.ros`).
Per control tick::

    latest valid samples (SHER tip pose, pCLE frame, MTM pose/velocity/clutch, F/T sensor)
      -> Observation (stamps as frame_t_s, mtm_t_s, wrench_t_s: the watchdogs see real message age)
      -> clutch/alignment state machine (teleop) -> SafetyMonitor.pre_step -> framework.step
      -> SafetyMonitor.command -> tip velocity to the SHER (mm/s, rad/s); haptic wrench to the MTM

The loop is clocked by the SHER's tip-pose stream: a tick runs when a new pose arrives (at
most ``loop.control_hz``), so every tick sees a fresh pose; if the robot falls silent the
loop ticks on the wall clock, commands zero velocity and logs ``sher-stale``. A pose that
arrives while a tick is still being computed is a deadline miss. Loop time is ROS time
minus the time of the first pose, so message stamps become loop times by one subtraction.

The SHER does its own joint-level control, so pcle's velocity QP is not on this path: the
monitor's twist goes to the robot as is (joint positions are not measured over ROS; the
trajectory's joint columns are ``nan``).
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from pcle_cli.control.safety import SafetyLimits, SafetyMonitor
from pcle_cli.focus.cr import cr as cr_score
from pcle_cli.focus.metrics import cpbd as cpbd_score
from pcle_cli.focus.metrics import mbm as mbm_score
from pcle_cli.frameworks.base import Command, FrameworkContext, Observation
from pcle_cli.frameworks.registry import get_spec
from pcle_cli.profile import Profile, profile_yaml
from pcle_cli.ros.bag import META_TOPIC, PROFILE_TOPIC, BagWriter
from pcle_cli.ros.convert import image_of, joy_pressed, pose_of, twist_linear, wrench_of
from pcle_cli.ros.haptics import MTMHaptics
from pcle_cli.ros.node import RosNode, RosStartError, msg_class
from pcle_cli.ros.teleop_state import TeleopStateMachine
from pcle_cli.trial.frame_pipeline import QUALITY_EVERY_FRAMES
from pcle_cli.trial.recorder import AXIAL_MODES, Recorder
from pcle_cli.trial.task_metrics import TaskMetrics, metrics_of_columns

_NAN5 = [float("nan")] * 5


def limits_from_profile(profile: Profile) -> SafetyLimits:
    """The monitor's limits from the profile's robot section (no simulated robot on this path)."""
    rc = profile.robot
    return SafetyLimits(np.asarray(rc.joint_lower, float), np.asarray(rc.joint_upper, float),
                        np.asarray(rc.joint_velocity_limit, float), float(rc.tilt_offset_m + rc.probe_length_m),
                        float(rc.repeatability_um) * 1e-6)


@dataclass
class RosRunOptions:
    """What a ROS run needs besides the profile."""

    framework: str
    duration_s: float
    prior: Any | None = None
    axial_variant: str = "combined"
    bag: Path | None = None
    extra_meta: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RosRunResult:
    """What a finished ROS run reports."""

    metrics: TaskMetrics
    done: bool
    run_time_s: float
    wall_time_s: float
    ticks: int
    deadline_misses: int
    stop_reason: str

    @property
    def rtf(self) -> float:
        """Loop seconds per wall second (1 for a run that kept up)."""
        return self.run_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


class RosRun:
    """One run of a framework over ROS (see the module docstring)."""

    def __init__(self, profile: Profile, options: RosRunOptions) -> None:
        self.profile = profile
        self.options = options
        self.ros_cfg = profile.ros
        self.spec = get_spec(options.framework)
        self.framework = self.spec.make()
        self.lateral = self.framework.lateral
        if self.lateral == "hand":
            raise RosStartError("--backend ros: the manual framework sends no robot command; choose a robot-assisted one")
        lp = profile.loop
        self.control_dt_s = 1.0 / lp.control_hz
        self.frame_dt_s = 1.0 / lp.imaging_hz
        self.recorder = Recorder(profile, {
            "framework": self.spec.name, "seed": None, "backend": "ros",
            "axial_variant": options.axial_variant if self.framework.axial == "autofocus" else None,
            "prior": None if options.prior is None else str(getattr(options.prior, "source", "given")),
            "ros_preset": self.ros_cfg.preset, **options.extra_meta})
        self.monitor = SafetyMonitor(profile.safety, limits_from_profile(profile), self.control_dt_s, self.frame_dt_s,
                                     lateral=self.lateral, on_event=self.recorder.event)
        rpy = profile.teleop.mtm_sher_rpy_deg
        self.teleop = TeleopStateMachine(math.radians(self.ros_cfg.orientation_tolerance_deg),
                                         Rotation.from_euler("xyz", rpy, degrees=True).as_matrix(),
                                         rotation_locked=bool(profile.control.lock_orientation))
        self.haptics = MTMHaptics(profile)
        self.R_tool = Rotation.from_euler("xyz", self.ros_cfg.sher_tool_rpy_deg, degrees=True).as_matrix()
        self.bag: BagWriter | None = BagWriter(options.bag) if options.bag is not None else None
        self.node: RosNode | None = None
        self.t0_ns = 0
        self.frame: np.ndarray | None = None
        self.frame_seq = 0
        self.frame_index = -1
        self.frame_t_s = -1.0
        self.frame_cr = 0.0
        self._quality: list[tuple[int, Future[tuple[float, float]]]] = []
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pcle-quality")
        self.last_mode = ""
        self.sher_stale = False
        self.done = False
        self._stop = threading.Event()
        self._stop_reason = "duration"

    # ------------------------------------------------------------------ connecting

    def _topic(self, key: str) -> str:
        return self.ros_cfg.topic(key)

    def inputs(self) -> list[tuple[str, str, str, Callable[[Any], Any]]]:
        """``(key, topic, type, converter)`` of every required input of this framework."""
        cfg = self.ros_cfg
        t = self._topic
        image_wh = (cfg.image_width_px, cfg.image_height_px) if cfg.image_width_px and cfg.image_height_px else None
        self._image_wh = image_wh

        def _image(msg: Any) -> np.ndarray:
            img = image_of(msg, self._image_wh)
            if self._image_wh is None:
                self._image_wh = (int(msg.width), int(msg.height))  # the first valid size is held
            return img

        tool = self.R_tool
        required = [("sher_pose", t("sher_pose"), cfg.sher_pose_type,
                     lambda m: (lambda p, r: (p, r @ tool))(*pose_of(m, cfg.sher_pose_type, scale=1e-3))),
                    ("image", t("image"), "sensor_msgs/Image", _image)]
        if self.lateral == "teleop":
            required += [("mtm_cp", t("mtm_measured_cp"), cfg.mtm_measured_cp_type,
                          lambda m: pose_of(m, cfg.mtm_measured_cp_type)),
                         ("mtm_cv", t("mtm_measured_cv"), "geometry_msgs/TwistStamped", twist_linear),
                         ("operating_state", t("mtm_operating_state"), "crtk_msgs/OperatingState",
                          lambda m: (str(m.state), bool(m.is_homed), bool(m.is_busy))),
                         ("clutch", t("clutch"), "sensor_msgs/Joy", joy_pressed)]
        if self.lateral == "admittance":
            required.append(("force", t("force"), "geometry_msgs/WrenchStamped", wrench_of))
        return required

    def connect(self) -> None:
        """Register with the master, subscribe and advertise; refuse if the graph is not ready."""
        cfg = self.ros_cfg
        t = self._topic
        required = self.inputs()
        self.node = node = RosNode(cfg.node_name)  # the bag records from the run's start (see run())
        self._check_types(required)
        for key, topic, msgtype, conv in required:
            node.subscribe(key, topic, msgtype, conv)
        if t("truth"):
            node.subscribe("truth", t("truth"), "sensor_msgs/Range", lambda m: float(m.range))
        if t("task_done"):
            node.subscribe("task_done", t("task_done"), "std_msgs/Bool", lambda m: bool(m.data))
        self._wait_required(required)
        if self.lateral == "teleop":
            state, homed, _ = node.streams["operating_state"].get().value  # type: ignore[union-attr]
            if state != "ENABLED" or not homed:
                raise RosStartError(f"the MTM is {state}{'' if homed else ', not homed'} on {t('mtm_operating_state')}; "
                                    "enable and home it first (dVRK console, or dvrk_python: arm.enable(); arm.home())")
        # commands are advertised only once the graph is ready: a refused start sends nothing
        node.publisher(t("sher_velocity"), "geometry_msgs/Vector3")
        node.publisher(t("sher_angular_velocity"), "geometry_msgs/Vector3")
        if self.lateral == "teleop" and cfg.mtm_haptics:
            node.publisher(t("mtm_body_servo_cf"), "geometry_msgs/WrenchStamped")
            node.publisher(t("mtm_body_cf_absolute"), "std_msgs/Bool", latch=True)
            node.publisher(t("mtm_gravity_compensation"), "std_msgs/Bool", latch=True)
            node.publisher(t("mtm_lock_orientation"), "geometry_msgs/Quaternion", latch=True)
            node.publisher(t("mtm_unlock_orientation"), "std_msgs/Empty")

    def _check_types(self, required: list[tuple[str, str, str, Any]]) -> None:
        assert self.node is not None
        published = self.node.published_types()
        for _, topic, msgtype, _ in required:
            have = published.get(topic)
            if have is not None and have != msgtype:
                hint = " (dVRK 2.1 publishes TransformStamped: --set ros.preset=dvrk-2.1)" if "measured_cp" in topic else ""
                raise RosStartError(f"{topic} is published as {have}, the profile expects {msgtype}; "
                                    f"set the type in the profile's ros section{hint}")

    def _wait_required(self, required: list[tuple[str, str, str, Any]]) -> None:
        assert self.node is not None
        deadline = time.monotonic() + self.ros_cfg.topic_wait_s
        for key, topic, msgtype, _ in required:
            if self.node.wait_new(key, 0, max(0.0, deadline - time.monotonic())) is None:
                stream = self.node.streams[key]
                why = f"{stream.rejected} messages rejected" if stream.rejected else "no message"
                raise RosStartError(f"required topic {topic} ({msgtype}) is silent: {why} in "
                                    f"{self.ros_cfg.topic_wait_s:g} s; is the robot (or 'pcle sim-node') publishing it?")

    # ------------------------------------------------------------------ messages out

    def _send_twist(self, xd: np.ndarray) -> None:
        assert self.node is not None
        v3 = msg_class("geometry_msgs/Vector3")
        v = xd[:3] * 1e3  # m/s -> mm/s
        self.node.publish(self._topic("sher_velocity"), v3(float(v[0]), float(v[1]), float(v[2])))
        self.node.publish(self._topic("sher_angular_velocity"), v3(float(xd[3]), float(xd[4]), float(xd[5])))

    def _send_wrench(self, w: np.ndarray) -> None:
        assert self.node is not None
        ws = msg_class("geometry_msgs/WrenchStamped")()
        ws.header.stamp = self.node.rospy.get_rostime()
        ws.wrench.force.x, ws.wrench.force.y, ws.wrench.force.z = (float(x) for x in w[:3])
        ws.wrench.torque.x, ws.wrench.torque.y, ws.wrench.torque.z = (float(x) for x in w[3:])
        self.node.publish(self._topic("mtm_body_servo_cf"), ws)

    def _mtm_actions(self, actions: tuple[str, ...], lock_R: np.ndarray | None) -> None:
        if not self.ros_cfg.mtm_haptics:
            return
        assert self.node is not None
        t = self._topic
        for a in actions:
            if a == "gravity-on":
                self.node.publish(t("mtm_gravity_compensation"), msg_class("std_msgs/Bool")(True))
            elif a == "zero-wrench":
                self._send_wrench(np.zeros(6))
            elif a == "lock-orientation" and lock_R is not None:
                x, y, z, w = Rotation.from_matrix(lock_R).as_quat()
                self.node.publish(t("mtm_lock_orientation"),
                                  msg_class("geometry_msgs/Quaternion")(float(x), float(y), float(z), float(w)))
            elif a == "unlock-orientation":
                self.node.publish(t("mtm_unlock_orientation"), msg_class("std_msgs/Empty")())

    # ------------------------------------------------------------------ the loop

    def _flush_events(self) -> None:
        assert self.node is not None
        for recv_ns, kind, details in self.node.drain_events():
            self.recorder.event((recv_ns - self.t0_ns) * 1e-9, kind, **details)

    def _sample(self, key: str) -> Any:
        assert self.node is not None
        stream = self.node.streams.get(key)
        return None if stream is None else stream.get()

    def _take_frame(self, tip_p: np.ndarray) -> None:
        s = self._sample("image")
        if s is None or s.seq == self.frame_seq:
            return
        self.frame_seq = s.seq
        self.frame_index += 1
        self.frame = s.value
        self.frame_t_s = s.age_base_s(self.t0_ns)
        self.frame_cr = cr_score(self.frame)
        truth = self._sample("truth")
        clearance = truth.value if truth is not None else float("nan")
        self.recorder.frames.append([self.frame_index, self.frame_t_s, self.frame_cr, float(self.frame.mean()),
                                     float("nan"), float("nan"), clearance, *tip_p.tolist()])
        if self.frame_index % QUALITY_EVERY_FRAMES == 0:  # CPBD, MBM: ~10 ms each, off the control thread
            img = self.frame
            self._quality.append((len(self.recorder.frames) - 1,
                                  self._pool.submit(lambda: (cpbd_score(img), mbm_score(img)))))
        every = max(1, round(self.profile.loop.imaging_hz / self.profile.record.frames_keep_hz))
        if self.frame_index % every == 0:  # frames.npz: profile.record.frames_keep_hz, as the simulated loop
            self.recorder.sample_frame(self.frame_index, self.frame_t_s, self.frame)

    def observe(self, t_s: float) -> tuple[Observation, Any]:
        """The Observation of this tick from the latest valid samples, and the SHER pose sample."""
        pose = self._sample("sher_pose")
        tip_p, tip_R = pose.value
        self._take_frame(tip_p)
        mtm_p = mtm_R = mtm_v = None
        mtm_t = -1.0
        wrench, wrench_t = np.zeros(6), -1.0
        if self.lateral == "teleop":
            cp, cv = self._sample("mtm_cp"), self._sample("mtm_cv")
            mtm_p, mtm_R = cp.value
            mtm_t = cp.age_base_s(self.t0_ns)
            mtm_v = cv.value
        elif self.lateral == "admittance":
            f = self._sample("force")
            wrench, wrench_t = f.value, f.age_base_s(self.t0_ns)
        obs = Observation(t_s=t_s, q=np.zeros(5), qd=np.zeros(5), tip_p=tip_p, tip_R=tip_R,
                          wrench_ee=wrench, wrench_t_s=wrench_t, mtm_p=mtm_p, mtm_R=mtm_R, mtm_v=mtm_v,
                          mtm_t_s=mtm_t, pedal=False, frame=self.frame, frame_t_s=self.frame_t_s,
                          frame_index=self.frame_index, frame_cr=self.frame_cr)
        return obs, pose

    def _control_tick(self, tick: int, t_s: float) -> None:
        import dataclasses

        obs, pose = self.observe(t_s)
        pedal = False
        if self.lateral == "teleop":
            state, homed, _ = self._sample("operating_state").value
            clutch = self._sample("clutch").value
            n_before = len(self.teleop.transitions)
            tt = self.teleop.step(t_s, state == "ENABLED" and homed, clutch, obs.mtm_R, obs.tip_R)
            if len(self.teleop.transitions) > n_before:
                _, frm, to, cause = self.teleop.transitions[-1]
                self.recorder.event(t_s, "teleop_state", **{"from": frm, "to": to, "cause": cause,
                                                            "orientation_error_deg": round(tt.error_deg, 3)})
            self._mtm_actions(tt.actions, tt.lock_R)
            pedal = not tt.follow
            obs = dataclasses.replace(obs, pedal=pedal)
        if tick == 0:
            self.framework.reset(FrameworkContext(self.profile, self.control_dt_s, self.frame_dt_s,
                                                  prior=self.options.prior, axial_variant=self.options.axial_variant), obs)
            self.monitor.enable(t_s)
        seen = self.monitor.pre_step(obs, q_commanded=obs.q)  # no joint readings: the robot watches its joints
        cmd: Command | None = None
        if seen is not None:
            try:
                cmd = self.framework.step(seen)
            except Exception as exc:  # a framework bug must not move the robot
                self.monitor.framework_failed(t_s, exc)
        mode = cmd.axial_mode if cmd is not None else "none"
        if mode != self.last_mode:
            self.recorder.event(t_s, "axial_mode", mode=mode, cr=round(self.frame_cr, 4))
            self.last_mode = mode
        xd = self.monitor.command(obs, None if cmd is None else cmd.xd_des, mode)
        pose_age_s = t_s - pose.age_base_s(self.t0_ns)
        stale = pose_age_s >= self.profile.safety.stream_timeout_s - 1e-9
        if stale != self.sher_stale:
            self.recorder.event(t_s, "sher_stale" if stale else "sher_fresh", pose_age_s=round(pose_age_s, 4))
            self.sher_stale = stale
        if stale:
            xd = np.zeros(6)
        self.monitor.end_tick(obs)
        self._send_twist(xd)
        if self.lateral == "teleop" and self.ros_cfg.mtm_haptics and not pedal:
            clutch_seen = True if seen is None else bool(seen.pedal)
            w = self.haptics.wrench(clutch_seen, obs.mtm_p, obs.mtm_R, obs.mtm_v, obs.tip_p, obs.tip_R)
            self._send_wrench(w)
        elif self.lateral == "teleop":
            self.haptics.mapping.clutch(True, obs.mtm_p, obs.tip_p)
        truth = self._sample("truth")
        clearance = truth.value if truth is not None else float("nan")
        mode_code = AXIAL_MODES.index(mode) if mode in AXIAL_MODES else len(AXIAL_MODES) - 1
        self.recorder.traj.append([t_s, *_NAN5, *obs.tip_p.tolist(), *obs.tip_R[:, 2].tolist(), *xd[:3].tolist(),
                                   *_NAN5, clearance, mode_code, self.monitor.state_code])
        done = self._sample("task_done")
        if done is not None and done.value and not self.done:
            self.done = True
            self.recorder.event(t_s, "task_done")

    def stop(self, reason: str) -> None:
        """Ask the loop to end after the current tick (e.g. on SIGINT)."""
        self._stop_reason = reason
        self._stop.set()

    def run(self, on_progress: Callable[[float, float], None] | None = None) -> RosRunResult:
        """Run until ``duration_s`` of loop time, the simulator's task-done, or :meth:`stop`."""
        if self.node is None:
            self.connect()
        node = self.node
        assert node is not None
        first = node.streams["sher_pose"].get()
        assert first is not None
        self.t0_ns = first.stamp_ns
        if self.bag is not None:
            self.bag.write_text(PROFILE_TOPIC, node.now_ns(), profile_yaml(self.profile))
            self._bag_meta(node.now_ns())
            node.attach_bag(self.bag)
        if self.lateral == "teleop" and self.ros_cfg.mtm_haptics:
            node.publish(self._topic("mtm_body_cf_absolute"), msg_class("std_msgs/Bool")(True))
        dt = self.control_dt_s
        wall0 = time.perf_counter()
        tick, misses, last_seq = 0, 0, first.seq - 1
        last_t = last_pose_t = -math.inf
        overdue_s = float(self.profile.safety.stream_timeout_s)
        t_s = 0.0
        report_every = max(1, int(round(0.25 / dt)))
        try:
            while not self._stop.is_set():
                sample = node.wait_new("sher_pose", last_seq, 2.0 * dt)
                if sample is None:
                    # the robot is silent: tick on the ROS clock once its pose is overdue (stale),
                    # so that the zero command goes out; never ahead of a pose still in transit
                    t_s = (node.now_ns() - self.t0_ns) * 1e-9
                    if t_s < last_t + 2.0 * dt or t_s < last_pose_t + overdue_s - 1e-9:
                        continue
                else:
                    if sample.seq > last_seq + 1 and tick > 0:
                        misses += sample.seq - last_seq - 1  # poses that arrived during a tick
                    last_seq = sample.seq
                    t_s = sample.age_base_s(self.t0_ns)
                    if t_s < last_pose_t + 0.5 * dt:  # a faster robot: at most control_hz ticks
                        continue
                    last_pose_t = t_s
                    if t_s <= last_t:  # older than a tick already made on the clock: the next pose ticks
                        continue
                if t_s >= self.options.duration_s - 1e-9:
                    break
                self._control_tick(tick, t_s)
                self._flush_events()
                last_t = t_s
                tick += 1
                if self.done:
                    self._stop_reason = "task-done"
                    break
                if on_progress is not None and tick % report_every == 0:
                    on_progress(t_s, min(1.0, t_s / self.options.duration_s))
        finally:
            self._safe_stop()
            node.bag = None
        if self.bag is not None:
            self._bag_meta(node.now_ns(), run_time_s=t_s)
        wall = time.perf_counter() - wall0
        self._fill_quality()
        metrics = self.metrics(t_s)
        return RosRunResult(metrics, self.done, t_s, wall, tick, misses,
                            "task-done" if self.done else self._stop_reason)

    def _bag_meta(self, t_ns: int, run_time_s: float | None = None) -> None:
        """The run's metadata in the bag (the last one, written at the end, carries the run time)."""
        assert self.bag is not None
        self.bag.write_text(META_TOPIC, t_ns, json.dumps({"framework": self.spec.name, "seed": None, "backend": "ros",
                                                          "t0_ns": self.t0_ns, "sim_time_s": run_time_s}))

    def _safe_stop(self) -> None:
        """Zero twist to the SHER and zero wrench to the MTM (sent a few times), events flushed."""
        if self.node is None:
            return
        for _ in range(3):
            self._send_twist(np.zeros(6))
            if self.lateral == "teleop" and self.ros_cfg.mtm_haptics:
                self._send_wrench(np.zeros(6))
            time.sleep(0.005)
        self._flush_events()

    def _fill_quality(self) -> None:
        for row, fut in self._quality:
            cp, mb = fut.result()
            self.recorder.frames[row][4], self.recorder.frames[row][5] = cp, mb
        self._quality.clear()
        self._pool.shutdown(wait=True)

    def metrics(self, run_time_s: float) -> TaskMetrics:
        """Task metrics of what has been recorded."""
        traj, frames = self.recorder.columns()
        return metrics_of_columns(traj, frames, self.profile.focus.thresholds.t2, self.control_dt_s, run_time_s)

    def close(self) -> None:
        """Leave the graph; finish (or drop) the bag."""
        if self.node is not None:
            self.node.shutdown()
            self.node = None
        self._pool.shutdown(wait=False)

    def finish_bag(self, keep: bool) -> Path | None:
        """Close the bag: kept after a run, dropped when the run never started."""
        if self.bag is None:
            return None
        if keep:
            return self.bag.close()
        self.bag.abort()
        return None


def write_ros_run(run: RosRun, result: RosRunResult, run_dir: Path) -> Path:
    """The run directory of a ROS run (the simulated loop's files; ``summary.json`` says ``backend: ros``)."""
    from pcle_cli import plots

    prof = run.profile
    transitions = run.teleop.transitions
    summary = {
        "framework": run.spec.name, "seed": None, "backend": "ros", "done": result.done,
        "sim_time_s": round(result.run_time_s, 6), "metrics": result.metrics.as_dict(),
        "registration_time_s": run.options.extra_meta.get("registration_time_s"), "faults": [],
        "safety": {"final_state": run.monitor.state, "transitions": len(run.monitor.transitions)},
        "teleop": {"final_state": run.teleop.state, "transitions": len(transitions)} if run.lateral == "teleop" else None,
        "stop_reason": result.stop_reason,
        "rejected_messages": {s.topic: s.rejected for s in (run.node.streams.values() if run.node else ()) if s.rejected},
    }
    timing = {"wall_time_s": round(result.wall_time_s, 3), "rtf": round(result.rtf, 2),
              "deadline_misses": result.deadline_misses, "ticks": result.ticks}

    def _plots(tmp: Path, traj: dict[str, np.ndarray], frames: dict[str, np.ndarray]) -> None:
        name = run.spec.name
        tip = np.stack([traj["tip_x_m"], traj["tip_y_m"], traj["tip_z_m"]], axis=1)
        plots.path3d(tmp / "path3d.png", tip, f"{name} (ROS): probe tip path")
        plots.cr_over_time(tmp / "cr.png", frames["t_s"], frames["cr"], prof.focus.thresholds.t1,
                           prof.focus.thresholds.t2, f"{name} (ROS): CR per frame")
        plots.clearance_over_time(tmp / "clearance.png", traj["t_s"], traj["clearance_m"],
                                  prof.imaging.focus_distance_um, f"{name} (ROS): clearance (simulator truth)")

    return run.recorder.write(run_dir, summary, timing, plots=_plots)


def run_ros(profile: Profile, options: RosRunOptions, run_dir: Path,
            on_progress: Callable[[float, float], None] | None = None) -> dict[str, Any]:
    """Connect, run, write the run directory (and the bag); the summary the CLI prints."""
    from pcle_cli.trial.warmup import warm_kernels

    # the kernels compiled before the real-time loop
    warm_kernels(profile, options.framework, prior=options.prior, axial_variant=options.axial_variant)
    run = RosRun(profile, options)
    started = False
    old = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, lambda *_: run.stop("interrupted"))
    try:
        run.connect()
        started = True
        result = run.run(on_progress=on_progress)
        out_dir = write_ros_run(run, result, Path(run_dir))
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, old)
        run.close()
        bag = run.finish_bag(keep=started)
    return {
        "framework": run.spec.name, "seed": None, "backend": "ros", "run_dir": str(out_dir),
        "bag": None if bag is None else str(bag), "done": result.done, "rtf": round(result.rtf, 2),
        "deadline_misses": result.deadline_misses, "ticks": result.ticks, "stop_reason": result.stop_reason,
        "axial": (options.axial_variant if options.prior is not None else "optimizer")
        if run.framework.axial == "autofocus" else None,
        "metrics": result.metrics.as_dict(), "note": None,
    }
