"""The trial loop: integer physics ticks, control and imaging on divisors of the physics rate.

In the spirit of dm_control's ``rl/control.py``: time is ``tick / physics_hz`` (never a
float sum), the control and imaging periods are whole numbers of physics ticks (checked
when the profile is validated), and :meth:`Trial.step` advances exactly one physics tick.

Per physics tick::

    if tick % imaging_every == 0:  take a pCLE frame: the pose now; its pixels and scores (render,
                                   CR, image statistics) by the frame pipeline, in a worker process
                                   with ``TrialOptions.frame_worker``; queued for its arrival tick
                                   (tick + latency ticks)
    deliver the frames whose arrival tick has come (collected from the pipeline and recorded;
                                   the latest becomes the frame on screen)
    if tick % control_every == 0:  operator acts -> device -> sensors -> Observation
                                   -> framework.step -> velocity QP -> joint targets
    apply device torques/forces (MTM haptics, hand on MTM); world.step()

Frames arrive ``imaging.latency_s`` after their acquisition (readout and processing): the
controller, the operator and the dashboard see a frame only from its arrival tick on, with
its acquisition time as ``frame_t_s``. ``frames.csv`` records every frame with the clearance and
tip position when it was taken (written when the frame is collected; the frames still in flight
at the end are collected by :meth:`Trial.flush_frames`).

The :class:`~pcle_cli.frameworks.base.Observation` holds only measurable quantities;
the ground truth (clearance, contact, eye pose) goes to the recorder alone (DESIGN §2).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pcle_cli.control.observation import observation
from pcle_cli.control.qp import VelocityQP
from pcle_cli.control.safety import SafetyLimits, SafetyMonitor
from pcle_cli.profile.faults import parse_faults
from pcle_cli.trial.faults import FaultInjector, FaultTracker
from pcle_cli.frameworks.base import Command, FrameworkContext, Observation
from pcle_cli.frameworks.registry import get_spec
from pcle_cli.trial.devices import make_device
from pcle_cli.trial.frame_pipeline import QUALITY_EVERY_FRAMES, FrameJob, FramePipeline, QualityBatch, TakenFrame
from pcle_cli.operator.model import Operator, practice_frames
from pcle_cli.operator.path import TaskPath
from pcle_cli.profile import Profile
from pcle_cli.trial.recorder import AXIAL_MODES, FRAME_COLUMNS, Recorder
from pcle_cli.sim.world import World
from pcle_cli.trial.task_metrics import TaskMetrics, contact_summary, metrics_of_columns
from pcle_cli.trial.velocity_chain import velocity_chain

@dataclass(frozen=True)
class LoopRates:
    """The loop's rates and the tick periods derived from them."""

    physics_hz: int
    control_hz: int
    imaging_hz: int

    @property
    def control_every(self) -> int:
        """Physics ticks per control tick."""
        return self.physics_hz // self.control_hz

    @property
    def imaging_every(self) -> int:
        """Physics ticks per pCLE frame."""
        return self.physics_hz // self.imaging_hz

    def __post_init__(self) -> None:
        for name, hz in (("control_hz", self.control_hz), ("imaging_hz", self.imaging_hz)):
            if self.physics_hz % hz:
                raise ValueError(f"loop.{name} ({hz}) must divide loop.physics_hz ({self.physics_hz})")


@dataclass
class TrialOptions:
    """What a trial needs besides the profile."""

    framework: str
    seed: int
    prior: Any | None = None
    axial_variant: str = "combined"
    duration_s: float | None = None
    start_clearance_um: float | None = None
    path_file: str | None = None
    realtime: bool = False
    extra_meta: dict[str, Any] = field(default_factory=dict)
    #: Builds the operator from (profile, path, rng); default: the simulated operator. A keyboard
    #: operator (interactive runs) plugs in here. It needs ``step(t_s, frame, frame_t_s, frame_cr,
    #: tip_p_m) -> HandIntent`` and ``familiarise(practice_frames)``.
    operator_factory: Callable[[Profile, TaskPath, np.random.Generator], Any] | None = None
    #: Seed of the world (tissue, texture, noise) instead of the one derived from ``seed``; lets
    #: ``pcle stress`` reuse a few tissues (their textures take seconds to draw) across many trials.
    world_seed: int | None = None
    #: Faults to inject besides the profile's ``safety.faults`` (e.g. with drawn magnitudes).
    faults: tuple[Any, ...] = ()
    #: Open PyBullet's GUI instead of a DIRECT client (``pcle run --gui``; needs a display).
    gui: bool = False
    #: Make each frame's pixels and scores in a worker process during its acquisition latency
    #: (:mod:`pcle_cli.trial.frame_pipeline`): the same run, sooner on a machine with a free CPU.
    frame_worker: bool = False
    #: A registration scan (:mod:`pcle_cli.trial.registration_scan`): keep what its fit reads (each
    #: frame's CR and tip position) and skip what only a trial's records read, the frames' CPBD and MBM
    #: and the truth clearance (NaN in the rows). Nothing the controllers, the operator or the safety
    #: monitor see changes, so the scan and its prior are the same.
    scan_only: bool = False


@dataclass(frozen=True)
class AcquiredFrame:
    """A frame in the acquisition pipeline: the image, when it was taken, and its pipeline score."""

    image: np.ndarray
    t_s: float
    index: int
    cr: float


@dataclass
class PendingFrame:
    """A frame taken and not yet delivered: the truth at its acquisition and the job making its pixels."""

    t_s: float
    index: int
    clearance_m: float
    tip_p: list[float]
    job: FrameJob
    #: The frame once its job's result is recorded (:meth:`Trial._settle`).
    settled: AcquiredFrame | None = None


def trial_seed_sequences(seed: int) -> tuple[np.random.SeedSequence, ...]:
    """The seed sequences of a trial of ``seed``: its world's, its operator's and its device's."""
    return tuple(np.random.SeedSequence(seed).spawn(3))


def world_seed_of(world_ss: np.random.SeedSequence) -> int:
    """The world's seed (tissue, texture, noise) drawn from its seed sequence."""
    return int(world_ss.generate_state(1)[0])


def trial_world_seed(seed: int) -> int:
    """The world's seed of a trial of ``seed`` (as :class:`Trial` derives it, without a trial)."""
    return world_seed_of(trial_seed_sequences(seed)[0])


def latency_ticks(latency_s: float, physics_hz: int) -> int:
    """The acquisition latency in whole physics ticks (rounded to the nearest)."""
    return max(0, int(round(float(latency_s) * physics_hz)))


@dataclass(frozen=True)
class TrialResult:
    """What a finished trial reports."""

    metrics: TaskMetrics
    done: bool
    sim_time_s: float
    wall_time_s: float
    deadline_misses: int

    @property
    def rtf(self) -> float:
        """Real-time factor: simulated seconds per wall-clock second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


class Trial:
    """One trial of one framework with the simulated operator."""

    def __init__(self, profile: Profile, options: TrialOptions) -> None:
        self.profile = profile
        self.options = options
        lp = profile.loop
        self.rates = LoopRates(lp.physics_hz, lp.control_hz, lp.imaging_hz)
        self.control_dt_s = 1.0 / self.rates.control_hz
        self.frame_dt_s = 1.0 / self.rates.imaging_hz
        self.keep_every = max(1, round(self.rates.imaging_hz / profile.record.frames_keep_hz))
        #: Physics ticks from a frame's acquisition to its arrival (``imaging.latency_s``).
        self.latency_ticks = latency_ticks(profile.imaging.latency_s, self.rates.physics_hz)
        self.spec = get_spec(options.framework)
        self.framework = self.spec.make()
        world_ss, op_ss, dev_ss = trial_seed_sequences(options.seed)
        world_seed = world_seed_of(world_ss) if options.world_seed is None else int(options.world_seed)
        self.world = World(profile, seed=world_seed, gui=options.gui,
                           with_mtm=(self.framework.lateral == "teleop"))
        self.world.attach_imager()
        pole_xy = self.world.pole_xy_m()
        self.path = TaskPath.from_config(profile.task, pole_xy, path_file=options.path_file)
        #: Progress shown to people: monotone arc-length coverage of the path by the lens (FK).
        self.coverage = self.path.coverage(profile.task.done_tolerance_mm * 1e-3)
        op_rng = np.random.default_rng(op_ss)
        if options.operator_factory is not None:
            self.operator = options.operator_factory(profile, self.path, op_rng)
        else:
            self.operator = Operator(profile.operator, self.path, op_rng,
                                     tolerance_m=profile.task.done_tolerance_mm * 1e-3)
        self.device = make_device(self.framework.lateral, profile, self.world, np.random.default_rng(dev_ss))
        rl = self.world.robot.joint_limits()
        vl = self.world.robot.velocity_limits()
        self.qp = VelocityQP(rl[0], rl[1], -vl, vl, self.control_dt_s, damping=profile.control.qp_damping)
        self.recorder = Recorder(profile, {
            "framework": self.spec.name, "seed": options.seed, "axial_variant": options.axial_variant
            if self.framework.axial == "autofocus" else None,
            "prior": None if options.prior is None else str(getattr(options.prior, "source", "given")),
            **options.extra_meta},
            # frames made in this process leave their quality scores to a batch, filled before the table is read
            quality=QualityBatch(FRAME_COLUMNS.index("cpbd"), FRAME_COLUMNS.index("mbm")))
        self.world.contact.on_event = self.recorder.event  # contact episodes (truth) in events.jsonl
        # Safety monitor between framework and QP; faults perturb the input streams only.
        self.injected = tuple(sorted(parse_faults(profile.safety.faults) + tuple(options.faults), key=lambda f: f.t_s))
        self.injector = FaultInjector(self.injected)
        for t0_s, t1_s, dz_m in self.injector.patient_jumps():
            self.world.patient.inject_jump(t0_s, t1_s, dz_m)
        self.monitor = SafetyMonitor(profile.safety, SafetyLimits.from_robot(self.world.robot), self.control_dt_s,
                                     self.frame_dt_s, lateral=self.framework.lateral, on_event=self.recorder.event,
                                     latency_s=self.latency_ticks / self.rates.physics_hz,
                                     image_guards=(self.framework.axial == "autofocus"
                                                   or profile.safety.image_guards_plain))
        self.fault_tracker = FaultTracker(self.injected, self.control_dt_s, profile.safety.frame_timeout_s,
                                          block_detect_m=profile.safety.tracking_error_factor
                                          * self.monitor.limits.repeatability_m)
        #: Makes the frames' pixels and scores, in a worker process when there is a latency to hide it in.
        self.frames = FramePipeline(self.world.imager, self.injector, self.monitor,
                                    worker=options.frame_worker and self.latency_ticks > 0,
                                    max_in_flight=self.latency_ticks // self.rates.imaging_every + 2,
                                    max_frame_px=int(profile.imaging.frame_px), defer_quality=True)
        self.wrench = np.zeros(6)
        self.wrench_t_s = -1.0
        self.mtm_p: np.ndarray | None = None
        self.mtm_t_s = -1.0
        self.tick = 0
        #: The frame on screen (the latest delivered): what the controller, operator and dashboard see.
        self.frame: np.ndarray | None = None
        self.frame_t_s = -1.0
        self.frame_index = -1
        self.frame_cr = 0.0
        #: Frames acquired and not yet delivered, as (arrival tick, frame), in arrival order.
        self._in_flight: deque[tuple[int, PendingFrame]] = deque()
        self._acquired_n = 0
        self.last_cmd: Command | None = None
        self.last_qd = np.zeros(5)
        self.last_mode = ""
        self.done = False
        self._place_start()

    # ------------------------------------------------------------------ setup
    def _place_start(self) -> None:
        clearance_um = (self.options.start_clearance_um if self.options.start_clearance_um is not None
                        else self.profile.task.start_clearance_um)
        self.world.place_probe(self.path.start_xy_m, clearance_um * 1e-6)
        self.device.reset(self.world)
        # Familiarisation (paper §V: ~10 min before each trial): the operator has looked at the
        # image over the working range (operator.practice_clearances_um, evenly spread, not
        # chosen by the focus distance) and learns from its own percepts what sharp looks like.
        self.operator.familiarise(practice_frames(self.world, self.profile.operator))

    @property
    def time_s(self) -> float:
        """Loop time from the integer tick."""
        return self.tick / self.rates.physics_hz

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """Advance exactly one physics tick."""
        if self.tick % self.rates.imaging_every == 0:
            self._acquire_frame()
        in_flight = self._in_flight
        if in_flight and in_flight[0][0] <= self.tick:
            self._deliver_frames()
        if self.tick % self.rates.control_every == 0:
            self._control_tick()
        self.world.step()
        self.tick += 1

    def _acquire_frame(self) -> None:
        """Take a frame now: read the pose, start its pixels and scores, queue it for its arrival tick."""
        t_s = self.time_s
        inputs = self.world.frame_inputs()
        stalled = self.injector.frame_stalled(t_s)
        index = self._acquired_n
        # A stalled frame's pixels are made all the same (the imager's frame count moves on) and dropped.
        quality = not stalled and index % QUALITY_EVERY_FRAMES == 0 and not self.options.scan_only
        job = self.frames.submit(inputs, t_s, quality, keep=not stalled)
        if stalled:  # injected stall: no frame arrives, the last one ages
            return
        self._acquired_n += 1
        clearance_m = self._recorded_clearance_m()
        tip_p = self.world.robot.tip_pose()[0].tolist()
        self._in_flight.append((self.tick + self.latency_ticks, PendingFrame(t_s, index, clearance_m, tip_p, job)))

    def _recorded_clearance_m(self) -> float:
        """The truth clearance for the recorder alone (NaN in a scan, whose records nobody reads but the fit)."""
        return math.nan if self.options.scan_only else self.world.clearance_m()

    def _settle(self, pending: PendingFrame) -> AcquiredFrame:
        """Wait for a pending frame's job and record it (once): frames.csv, frames.npz, the monitor's statistics."""
        if pending.settled is not None:
            return pending.settled
        taken: TakenFrame = pending.job.result()
        img, index, t_s = taken.image, pending.index, pending.t_s
        # the image guards' statistics, kept for the frame's arrival; the mean intensity from the same pass
        self.monitor.frame_taken(img, index, taken.frame_sum, taken.flags)
        intensity = taken.frame_sum / img.size
        row = [index, t_s, taken.cr, intensity, taken.cpbd, taken.mbm, pending.clearance_m, *pending.tip_p]
        self.recorder.frames.append(row)
        if taken.quality_pending:  # its CPBD and MBM: scored with the next ones (QualityBatch)
            self.recorder.quality.add(row, img)
        if index % self.keep_every == 0:  # frames.npz: profile.record.frames_keep_hz
            self.recorder.sample_frame(index, t_s, img)
        pending.settled = AcquiredFrame(img, t_s, index, taken.cr)
        return pending.settled

    def _deliver_frames(self) -> None:
        """Put the frames whose arrival tick has come on the screen (the latest one shows)."""
        in_flight = self._in_flight
        while in_flight and in_flight[0][0] <= self.tick:
            frame = self._settle(in_flight.popleft()[1])
            self.frame, self.frame_t_s, self.frame_index, self.frame_cr = frame.image, frame.t_s, frame.index, frame.cr

    def flush_frames(self) -> None:
        """Record the frames still in flight (taken, not yet arrived), as a run's end needs them."""
        for _, pending in self._in_flight:
            self._settle(pending)
        self.recorder.settle_quality()

    def observe(self) -> Observation:
        """The measurements of this tick (what the real system could read)."""
        robot = self.world.robot
        p, r = robot.tip_pose()
        mtm = self.world.mtm
        mtm_p = mtm_r = mtm_v = None
        if mtm is not None:
            mtm_p, mtm_r, twist = mtm.tip_state()  # one joint-state read for pose and twist
            mtm_v = twist[:3]
        # Stream times move only when a sample really arrives (an injected stall shows as an old time).
        wrench, arrived = self.injector.wrench(self.time_s, self.device.sensor_wrench())
        if arrived:
            self.wrench, self.wrench_t_s = np.asarray(wrench, dtype=float).copy(), self.time_s
        mtm_p, arrived = self.injector.mtm(self.time_s, mtm_p)
        if arrived:
            self.mtm_p, self.mtm_t_s = mtm_p, self.time_s
        return observation(self.time_s, robot.q(), robot.qd(), p, r, self.wrench, self.wrench_t_s, self.mtm_p, mtm_r,
                           mtm_v, self.mtm_t_s, self.device.pedal, self.frame, self.frame_t_s, self.frame_index,
                           self.frame_cr, self.world.tip_force_reading())

    def _control_tick(self) -> None:
        t = self.time_s
        robot = self.world.robot
        tip_p, _ = robot.tip_pose()
        self.coverage.add_xy(float(tip_p[0]), float(tip_p[1]))  # batched: counted when the coverage is read
        intent = self.operator.step(t, self.frame, self.frame_t_s, self.frame_cr, tip_p)
        self.device.update(intent, self.world, self.control_dt_s)
        if intent.done and not self.done:
            self.done = True
            self.recorder.event(t, "task_done")
        obs = self.observe()
        if self.tick == 0:
            self.framework.reset(FrameworkContext(self.profile, self.control_dt_s, self.frame_dt_s,
                                                  prior=self.options.prior, axial_variant=self.options.axial_variant,
                                                  exposure_s=self.profile.imaging.exposure_s,
                                                  clock_hz=self.rates.physics_hz), obs)
            self.monitor.enable(t)
        if self.injector.blocks or self.world.robot.blocked is not None:  # (else it could only answer "none")
            self._inject_joint_block(t)
        seen = self.monitor.pre_step(obs)  # None: inputs rejected, the framework is not stepped
        cmd: Command | None = None
        if seen is not None:
            try:
                cmd = self.framework.step(seen)
            except Exception as exc:  # a framework bug must not move the robot: FAULT, trace in the events
                self.monitor.framework_failed(t, exc)
        mode = cmd.axial_mode if cmd is not None else "none"
        if mode != self.last_mode:
            self.recorder.event(t, "axial_mode", mode=mode, cr=round(self.frame_cr, 4))
            self.last_mode = mode
        hand = self.framework.lateral == "hand"
        qp_fails = not hand and self.injector.qp_failures and self.injector.qp_fails(t)
        # a quiet tick's guards, QP, limits and target in one call (None: the methods below)
        chained = None if cmd is None or hand or qp_fails else velocity_chain(self.monitor, self.qp, robot, obs,
                                                                              cmd.xd_des, mode)
        if chained is not None:
            xd, qd = chained
        else:
            xd = self.monitor.command(obs, None if cmd is None else cmd.xd_des, mode)
            if hand:
                qd = np.zeros(5)  # freehand: the device already put the probe at the hand
            else:
                if qp_fails:
                    found, qd_qp, status = False, None, "injected qp-fail"
                else:
                    sol = self.qp.solve(robot.jacobian(), xd, obs.q)
                    found, qd_qp, status = sol.found, sol.qd, sol.status
                qd = self.monitor.joint_velocity(obs, qd_qp, found, status)
                target = self.monitor.joint_target()
                if target is not None:
                    robot.set_joint_targets(target)
        self.last_cmd, self.last_qd = cmd, qd
        clearance_m = self._recorded_clearance_m()
        if self.injected:  # the tracker has a record per injected fault, and nothing to do without one
            self.fault_tracker.update(t, self.monitor.causes, self.monitor.responses, self.monitor.state, clearance_m,
                                      self._block_departure_m())
        mode_code = AXIAL_MODES.index(mode) if mode in AXIAL_MODES else len(AXIAL_MODES) - 1
        # one row of Python floats (``tolist``: the same values, without a NumPy scalar per element)
        self.recorder.traj.append([t, *obs.q.tolist(), *obs.tip_p.tolist(), *obs.tip_R[:, 2].tolist(),
                                   *xd[:3].tolist(), *qd.tolist(), clearance_m, mode_code, self.monitor.state_code])

    def _block_departure_m(self) -> float:
        """Truth for the fault tracker: how far the jammed joint is commanded from where it is [m]."""
        robot = self.world.robot
        j = robot.blocked
        if j is None:
            return 0.0
        return abs(float(robot.q_target()[j]) - float(robot.q()[j]))

    def _inject_joint_block(self, t_s: float) -> None:
        """Jam (or free) a joint while a joint-block fault lasts: the fastest-commanded prismatic joint."""
        if self.framework.lateral == "hand":
            return
        robot = self.world.robot
        blocked = self.injector.blocked(t_s)
        if blocked and robot.blocked is None:
            j = int(np.argmax(np.abs(self.last_qd[:3]) / robot.velocity_limits()[:3]))
            robot.block_joint(j)
            self.recorder.event(t_s, "joint_blocked", joint=j)
        elif not blocked and robot.blocked is not None:
            robot.block_joint(None)

    # ------------------------------------------------------------------ running
    def run(self, on_progress: Callable[[float, float], None] | None = None) -> TrialResult:
        """Run until the operator has finished the path or the duration is up."""
        duration = self.options.duration_s or self.profile.task.duration_s
        end_tick = int(round(duration * self.rates.physics_hz))
        wall0 = time.perf_counter()
        misses = 0
        report_every = self.rates.physics_hz // 4
        while self.tick < end_tick and not self.done and not getattr(self.operator, "quit", False):
            self.step()
            if self.options.realtime:
                deadline = wall0 + self.tick / self.rates.physics_hz
                lag = deadline - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
                elif lag < -1.0 / self.rates.control_hz:
                    misses += 1
            if on_progress is not None and self.tick % report_every == 0:
                on_progress(self.time_s, self.progress_fraction())
        self.flush_frames()
        wall = time.perf_counter() - wall0
        metrics = self.metrics()
        return TrialResult(metrics, self.done, self.time_s, wall, misses)

    def progress_fraction(self) -> float:
        """How much of the task path the lens has covered, in [0, 1] (:class:`~pcle_cli.operator.path.PathCoverage`)."""
        return self.coverage.fraction

    def metrics(self) -> TaskMetrics:
        """Task metrics of what has been recorded so far."""
        self.flush_frames()
        traj, frames = self.recorder.columns()
        return metrics_of_columns(traj, frames, self.profile.focus.thresholds.t2, self.control_dt_s, self.time_s,
                                  fov_um=self.profile.imaging.fov_um)

    def close(self) -> None:
        """Stop the frame worker and release the physics client."""
        self.frames.close()
        self.world.close()


def write_run(trial: Trial, result: TrialResult, run_dir: Path, figures: bool = True) -> Path:
    """Write the run directory of a finished trial (atomically; its three figures unless ``figures`` is false).

    matplotlib (about 0.5 s to import) is imported only when the figures are drawn.
    """

    prof = trial.profile
    contact = trial.world.contact
    contact.finish(result.sim_time_s)  # a contact that lasts to the end ends with the run
    summary = {
        "framework": trial.spec.name,
        "seed": trial.options.seed,
        "done": result.done,
        "sim_time_s": round(result.sim_time_s, 6),
        "metrics": result.metrics.as_dict(),
        "registration_time_s": trial.options.extra_meta.get("registration_time_s"),
        "faults": trial.fault_tracker.report(),
        "safety": {"final_state": trial.monitor.state, "transitions": len(trial.monitor.transitions)},
        "contact": contact_summary(contact.episode_dicts(), contact.stiffness_n_per_m),
        "path_coverage": round(trial.progress_fraction(), 6),
    }
    timing = {"wall_time_s": round(result.wall_time_s, 3), "rtf": round(result.rtf, 2),
              "deadline_misses": result.deadline_misses, "frame_worker": trial.frames.worker}

    def _plots(tmp: Path, traj: dict[str, np.ndarray], frames: dict[str, np.ndarray]) -> None:
        from pcle_cli import plots

        name = trial.spec.name
        tip = np.stack([traj["tip_x_m"], traj["tip_y_m"], traj["tip_z_m"]], axis=1)
        plots.path3d(tmp / "path3d.png", tip, f"{name}: probe tip path", trial.path.vertices)
        plots.cr_over_time(tmp / "cr.png", frames["t_s"], frames["cr"], prof.focus.thresholds.t1,
                           prof.focus.thresholds.t2, f"{name}: CR per frame")
        plots.clearance_over_time(tmp / "clearance.png", traj["t_s"], traj["clearance_m"],
                                  prof.imaging.focus_distance_um, f"{name}: clearance")

    return trial.recorder.write(run_dir, summary, timing, plots=_plots if figures else None)
