"""The simulated world: one PyBullet client with the SHER, the eye phantom and patient motion.

Time is the integer ``tick`` of the physics rate (``time_s = tick / physics_hz``), never a
float sum. :meth:`World.step` advances one tick: pre-step hooks (e.g. the MTM's torques),
the robot's low-level command path, the patient motion for the new tick, then
``stepSimulation``. Ground truth (:class:`Truth`: clearance, contact, eye offset) is for the
recorder and metrics only; controllers never see it (DESIGN §2).

Tissue contact (:mod:`pcle_cli.sim.contact`) is sampled at the control rate from the analytic
clearance (``world.contact``: indentation, the tissue's reaction force, the contact episodes);
the force is applied to the probe tip in PyBullet before each physics step, where the stiff,
position-controlled SHER carries it. The optional tip force sensor
(``world.tip_force_sensor``, :mod:`pcle_cli.sim.tip_force`) is the only way a controller
learns of it (:meth:`World.tip_force_reading`).

Other parts attach to a world: the imager (``world.imager``, see :meth:`World.attach_imager`)
and the MTM (``world.mtm``, built in a PyBullet client of its own, ``world.mtm_client``: it
shares nothing with the SHER but the clock, and stepping it alone costs a fraction of a step
of both). Random streams come from :meth:`World.rng` (``default_rng([seed, stream_id])``).

Stepping (``robot.stepping``): ``pybullet`` steps the SHER's client with ``stepSimulation``;
``exact`` advances the SHER's command path and motor recurrence in one compiled call per tick
(:meth:`SherRobot.advance_exact`, the same values to 1e-9 m) and steps only the MTM's client.
The clearance is the compiled ray query (:mod:`pcle_cli.sim.tissue_kernels`) on the lens pose
in the robot's kinematics buffer, once per joint state.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from pcle_cli.errors import ConfigError, PcleError
from pcle_cli.profile import Profile, RobotConfig
from pcle_cli.sim.contact import ContactSample, TissueContact
from pcle_cli.sim.eye import EYE_CENTER_M, EyePhantom
from pcle_cli.sim.patient import PatientMotion
from pcle_cli.sim.robot import SherRobot
from pcle_cli.sim.robot_kernels import KIN_P, KIN_R, lens_frame_inputs
from pcle_cli.sim.tissue import RetinaSurface
from pcle_cli.sim.tissue_kernels import signed_ray_kin

Vec = NDArray[np.float64]
#: What the imager needs for one frame (:meth:`World.frame_inputs`):
#: ``(distance_m, tissue_xy_m, roll_rad, lateral_velocity_m_s, t_s)``, the arguments of ``Imager.render``.
FrameInputs = tuple[float, Vec, float, Vec, float]

#: Stream ids of the world's random generators (``default_rng([seed, id])``).
STREAMS: dict[str, int] = {
    "robot": 1, "tissue": 2, "patient": 3, "imaging": 4, "texture": 5,
    "mtm": 6, "force": 7, "operator": 8, "tip_force": 9,
}

#: Distance handed to the imager when the optical axis misses the retina (far out of range).
FAR_DISTANCE_M = 0.1


@dataclass(frozen=True)
class Truth:
    """Ground truth at one tick (metrics and recorder only, never controllers).

    ``clearance_m`` is signed (negative: the lens is inside the tissue), ``inf`` when the
    optical axis misses the retina; ``surface_point`` and ``surface_normal`` are where the
    axis meets the retina (base frame; ``nan`` on a miss). ``indentation_m`` and
    ``contact_force_n`` are the contact model's latest (control-rate) sample.
    """

    t_s: float
    tick: int
    clearance_m: float
    contact: bool
    eye_offset_m: Vec
    tip_p: Vec
    tip_R: Vec
    surface_point: Vec
    surface_normal: Vec
    indentation_m: float = 0.0
    contact_force_n: float = 0.0


def home_q(robot_cfg: RobotConfig, surface: RetinaSurface, start_clearance_m: float) -> Vec:
    """Joint positions with the probe vertical, the lens ``start_clearance_m`` above the pole.

    The pole is ``EYE_CENTER_M + (0, 0, height(0, 0))`` (no patient motion); the shaft runs
    down the axis of the opening. Raises :class:`ConfigError` when the pose is out of reach.
    """
    tip_z = float(EYE_CENTER_M[2]) + float(surface.height(0.0, 0.0)) + start_clearance_m
    lever = robot_cfg.tilt_offset_m + robot_cfg.probe_length_m
    q = np.array([EYE_CENTER_M[0], EYE_CENTER_M[1], tip_z - robot_cfg.base_height_m + lever, 0.0, 0.0])
    lo, hi = np.asarray(robot_cfg.joint_lower), np.asarray(robot_cfg.joint_upper)
    if np.any(q < lo) or np.any(q > hi):
        raise ConfigError(
            f"robot: the home pose q = {np.round(q, 6).tolist()} (lens {start_clearance_m * 1e3:.3g} mm above the pole) "
            "is outside robot.joint_lower/joint_upper; widen the limits or change robot.base_height_m"
        )
    return q


class World:
    """The simulation: PyBullet client, SHER, eye phantom, retina and patient motion.

    Parameters
    ----------
    profile
        The resolved profile.
    seed
        Run seed (the profile's ``seed`` when ``None``).
    gui
        Open PyBullet's GUI instead of a DIRECT client.
    with_mtm
        Also build the virtual MTM (``pcle_cli.sim.mtm.VirtualMTM``) in this client.
    """

    def __init__(self, profile: Profile, seed: int | None = None, gui: bool = False, with_mtm: bool = False) -> None:
        self.profile = profile
        self.seed = int(profile.seed if seed is None else seed)
        self.physics_hz = profile.loop.physics_hz
        self.gui = bool(gui)
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise PcleError("PyBullet could not open a physics client" + (" (no display for --gui?)" if gui else ""))
        self.mtm_client: int | None = None
        self._finalizer = weakref.finalize(self, _disconnect, self.client)
        try:
            self._configure(self.client)
            self.surface = RetinaSurface.from_config(profile.eye, profile.tissue, self.rng("tissue"))
            self.eye = EyePhantom(self.client, profile.eye, self.surface)
            self.robot = SherRobot(self.client, profile.robot, self.rng("robot"), self.physics_hz)
            self._exact = self.robot.exact
            self.patient = PatientMotion(profile.patient, self.rng("patient"))
            self.home_q = home_q(profile.robot, self.surface, profile.task.start_clearance_um * 1e-6)
        except BaseException:
            self.close()
            raise
        self.robot.reset(self.home_q)
        self.tick = 0
        self.eye.set_offset(self.patient.offset_m(0.0))
        self.imager: Any = None
        self.mtm: Any = None
        #: Pre-step hooks added by other parts (the contact model's pre-step is not one: step runs it).
        self._pre_step: list[Callable[[World], None]] = []
        self._clearance_state: tuple[Vec, Vec] | None = None
        self._clearance = math.inf
        #: (tick, lens position relative to the eye) at the last rendered frame: the start of the
        #: next frame's exposure (see :meth:`imaging_inputs`).
        self._exposure_anchor: tuple[int, Vec] | None = None
        #: Ticks of one exposure; a previous frame at most two exposures old anchors the blur.
        self._exposure_ticks = max(1, round(profile.imaging.exposure_s * self.physics_hz))
        # Tissue contact, sampled once per control period (at the ticks the loop controls on).
        self.contact = TissueContact(profile.tissue, profile.robot.probe_diameter_m)
        self._contact_every = max(1, self.physics_hz // profile.loop.control_hz)
        #: Physics ticks per step of the MTM's client (teleop.mtm_step_hz, by default the control
        #: rate; the profile checks that it is a whole number of ticks and divides the control period).
        self._mtm_every = max(1, self.physics_hz // (profile.teleop.mtm_step_hz or profile.loop.control_hz))
        self._contact_tick = -1
        self.tip_force_sensor: Any = None
        if profile.tip_force.fitted:
            from pcle_cli.sim.tip_force import TipForceSensor

            self.tip_force_sensor = TipForceSensor(profile.tip_force, self.rng("tip_force"))
        if with_mtm:
            from pcle_cli.sim.mtm import VirtualMTM  # the MTM is another module's job

            try:
                self.mtm_client = pb.connect(pb.DIRECT)
                if self.mtm_client < 0:
                    raise PcleError("PyBullet could not open a physics client for the MTM")
                self._mtm_finalizer = weakref.finalize(self, _disconnect, self.mtm_client)
                # the arm's client advances once every _mtm_every ticks (profile teleop.mtm_step_hz)
                self._configure(self.mtm_client, self._mtm_every / self.physics_hz)
                self.mtm = VirtualMTM(self.mtm_client, profile.teleop)
                self.mtm.cache_reads = True  # step() marks every step of its client
            except BaseException:
                self.close()
                raise

    def _configure(self, client: int, dt_s: float | None = None) -> None:
        """Gravity, time step (``dt_s``, by default one physics tick) and solver iterations of one PyBullet client."""
        pb.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
        pb.setTimeStep(1.0 / self.physics_hz if dt_s is None else dt_s, physicsClientId=client)
        pb.setPhysicsEngineParameter(numSolverIterations=self.profile.robot.solver_iterations, physicsClientId=client)

    # ------------------------------------------------------------------ plumbing

    def rng(self, stream: str) -> np.random.Generator:
        """A fresh generator of the named stream for this world's seed (see :data:`STREAMS`)."""
        return stream_rng(self.seed, stream)

    def add_pre_step_hook(self, fn: Callable[[World], None]) -> None:
        """Call ``fn(world)`` at every tick before the physics step (e.g. to apply MTM torques)."""
        self._pre_step.append(fn)

    def attach_imager(self, imager: Any = None) -> Any:
        """Attach an imager (a ``PcleImager`` built from the profile and the ``imaging`` stream when ``None``)."""
        if imager is None:
            from pcle_cli.sim.imaging import PcleImager  # the imaging model is another module's job

            imager = PcleImager(self.profile.imaging, self.rng("imaging"))
        self.imager = imager
        return imager

    @property
    def time_s(self) -> float:
        """Simulated time of the current tick."""
        return self.tick / self.physics_hz

    def close(self) -> None:
        """Disconnect the PyBullet clients (idempotent)."""
        fin = getattr(self, "_mtm_finalizer", None)
        if fin is not None:
            fin()
        self._finalizer()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ stepping

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics ticks.

        Each tick: the contact model's pre-step (sample the contact each control period,
        :meth:`contact_now`; push the tissue's force on the tip, :meth:`_push_tissue_force`), the
        pre-step hooks (:meth:`add_pre_step_hook`, when there are any), the SHER's command path,
        the patient motion for the new tick, then the stepping: with ``exact`` stepping the
        command path and the motor recurrence are one kernel call (:meth:`SherRobot.advance_exact`),
        and only the MTM's client is stepped in PyBullet. The MTM's client steps on the first tick of
        each of its periods (``teleop.mtm_step_hz``; by default once per control period, right after
        the control tick that set its torques), its held commands re-sent first (:meth:`VirtualMTM.pre_step`).
        """
        for _ in range(n):
            tick = self.tick
            if tick % self._contact_every == 0:
                self.contact_now()
            if self.contact.current.force_n > 0.0:
                self._push_tissue_force()
            if self._pre_step:
                for fn in self._pre_step:
                    fn(self)
            if self._exact:
                self.robot.advance_exact()
            else:
                self.robot.apply_control()
            if self.patient.moving:  # a still eye stays where it is (its offset is zero)
                self.eye.set_offset_xyz(*self.patient.offset_xyz((tick + 1) / self.physics_hz))
            if not self._exact:
                pb.stepSimulation(physicsClientId=self.client)
                self.robot.mark_stepped()
            if self.mtm_client is not None and tick % self._mtm_every == 0:
                self.mtm.pre_step()  # re-send the held torques (PyBullet clears them at each step)
                pb.stepSimulation(physicsClientId=self.mtm_client)
                self.mtm.mark_stepped()
            self.tick = tick + 1

    # ------------------------------------------------------------------ placement

    def pole_xy_m(self) -> Vec:
        """Base-frame (x, y) of the posterior pole now (moves with the eye)."""
        return self.eye.center_m()[:2].copy()

    def tissue_height_base_m(self, x_m: Any, y_m: Any) -> Any:
        """Retina height (base-frame z) under base-frame (x, y), with the eye where it is now (vectorised).

        Ground truth: for metrics and registration checks only.
        """
        c = self.eye.center_m()
        return self.surface.height(np.asarray(x_m, dtype=float) - c[0], np.asarray(y_m, dtype=float) - c[1]) + c[2]

    def place_probe(self, xy_m: Any, clearance_m: float) -> Vec:
        """Reset the SHER to a vertical probe over base (x, y) with the lens ``clearance_m`` above the retina.

        Returns the joint positions; raises :class:`ConfigError` when they are out of reach.
        """
        x, y = (float(v) for v in np.asarray(xy_m, dtype=float).reshape(2))
        cfg = self.profile.robot
        tip_z = float(self.tissue_height_base_m(x, y)) + float(clearance_m)
        q = np.array([x, y, tip_z - cfg.base_height_m + cfg.tilt_offset_m + cfg.probe_length_m, 0.0, 0.0])
        lo, hi = self.robot.joint_limits()
        if np.any(q < lo) or np.any(q > hi):
            raise ConfigError(
                f"robot: placing the probe at ({x * 1e3:.3g}, {y * 1e3:.3g}) mm, {clearance_m * 1e3:.3g} mm above the retina "
                "needs joints outside robot.joint_lower/joint_upper"
            )
        self.robot.reset(q)
        self._exposure_anchor = None  # a jump, not a motion: the next frame has no exposure start
        return q

    def tip_velocity_m_s(self) -> Vec:
        """Linear velocity of the lens in the base frame."""
        return self.robot.tip_velocity()[0]

    # ------------------------------------------------------------------ truth

    def clearance_m(self) -> float:
        """Signed clearance from the lens along the optical axis to the retina (``inf`` on a miss).

        Cached on the robot's joint-state object (the loop asks for it several times per tick),
        which is new after every physics step and every reset; the eye moves only in a step.
        """
        robot = self.robot
        state = robot._state
        if state is None:
            state = robot.joint_state()
        if state is not self._clearance_state:
            robot._kinematics_now()  # the lens pose of this joint state, in the robot's buffer
            surface, eye = self.surface, self.eye
            c = signed_ray_kin(surface._modes, surface._params, robot._kin, KIN_P, KIN_R, eye._center)
            if c != c:  # a slanted ray (nan): the sampled path
                p, R = robot.tip_pose()
                c = eye.clearance_m(p, R[:, 2])
            self._clearance_state, self._clearance = state, c
        return self._clearance

    def contact_now(self) -> ContactSample:
        """The contact at this tick (sampled once per tick; ``world.contact`` keeps the episodes)."""
        if self._contact_tick != self.tick:
            self._contact_tick = self.tick
            c = self.clearance_m()
            period_s = self._contact_every / self.physics_hz
            if c <= 0.0:
                p, R = self.robot.tip_pose()
                axis = R[:, 2]
                self.contact.sample(self.time_s, c, axis, self.eye.normal_at(p + c * axis), period_s)
            else:
                self.contact.sample(self.time_s, c, period_s=period_s)
        return self.contact.current

    def _push_tissue_force(self) -> None:
        """Apply the contact model's force on the lens in PyBullet for the next physics step."""
        p, _ = self.robot.tip_pose()
        pb.applyExternalForce(self.robot.body, self.robot.tip_link, self.contact.current.force_vector_n().tolist(),
                              p.tolist(), pb.WORLD_FRAME, physicsClientId=self.client)

    def tip_force_reading(self) -> Vec | None:
        """The tip force sensor's reading now, tip frame [N]; ``None`` when no sensor is fitted."""
        if self.tip_force_sensor is None:
            return None
        _, R = self.robot.tip_pose()
        return self.tip_force_sensor.read(self.contact_now().force_vector_n(), R)

    def truth(self) -> Truth:
        """Ground truth now (see :class:`Truth`)."""
        p, R = self.robot.tip_pose()
        axis = R[:, 2]
        c = self.eye.clearance_m(p, axis)
        if math.isfinite(c):
            hit = p + c * axis
            n = self.eye.normal_at(hit)
        else:
            hit = np.full(3, np.nan)
            n = np.full(3, np.nan)
        return Truth(
            t_s=self.time_s, tick=self.tick, clearance_m=c, contact=bool(c <= 0.0),
            eye_offset_m=self.eye.offset_m.copy(), tip_p=p, tip_R=R, surface_point=hit, surface_normal=n,
            indentation_m=self.contact.current.indentation_m, contact_force_n=self.contact.current.force_n,
        )

    def imaging_inputs(self) -> tuple[float, Vec, float, Vec]:
        """``(distance_m, tissue_xy_m, roll_rad, lateral_velocity_m_s (2,))`` for the imager now.

        Distance is the clearance clipped to ``[0, FAR_DISTANCE_M]``; ``tissue_xy_m`` is the
        eye-frame (x, y) where the optical axis meets the retina. The lateral velocity is the
        (x, y) part of the lens motion relative to the eye, with its axial part removed, averaged
        over the frame's exposure: the lens displacement since the previous rendered frame
        divided by the time between them, when that frame is at most two exposures old (the
        loop's 60 Hz stream). Motion blur is the path swept during the exposure, and the SHER
        moves in steps of its 1 um command resolution, so the instantaneous velocity of one
        physics tick is mostly zero with spikes of several mm/s: it is used only when there is
        no such previous frame (the first frame, a single render, a frame after a placement).
        """
        fast = self._anchored_inputs()
        if fast is not None:
            return fast[:4]
        return self._imaging_inputs_numpy()

    def _anchored_inputs(self) -> tuple[float, Vec, float, Vec, Vec] | None:
        """:meth:`imaging_inputs` and the lens position relative to the eye (the next exposure start),
        in one kernel call (:func:`~pcle_cli.sim.robot_kernels.lens_frame_inputs`), for the loop's
        usual frame: the previous one at most two exposures old and a finite clearance; else ``None``.
        The same floats as :meth:`_imaging_inputs_numpy`."""
        anchor = self._exposure_anchor
        if anchor is None or not 0 < self.tick - anchor[0] <= 2 * self._exposure_ticks:
            return None
        c = self.clearance_m()
        if not math.isfinite(c):
            return None
        robot, eye = self.robot, self.eye
        robot._kinematics_now()  # (clearance_m has computed it for this joint state)
        out = np.empty(7)
        lens_frame_inputs(robot._kin, c, eye._center, eye.offset_m, anchor[1], self.physics_hz / (self.tick - anchor[0]),
                          out)
        distance = min(max(c, 0.0), FAR_DISTANCE_M)
        return distance, out[0:2], float(robot.joint_state()[0][4]), out[2:4], out[4:7]

    def _imaging_inputs_numpy(self) -> tuple[float, Vec, float, Vec]:
        """:meth:`imaging_inputs` in NumPy (every case; the reference of :meth:`_anchored_inputs`)."""
        p, R = self.robot.tip_pose()
        axis = R[:, 2]
        c = self.clearance_m()  # the same ray query, cached for this tick and joint state
        hit = p + c * axis if math.isfinite(c) else p
        xy = self.eye.to_eye(hit)[:2]
        anchor = self._exposure_anchor
        if anchor is not None and 0 < self.tick - anchor[0] <= 2 * self._exposure_ticks:
            v_rel = (p - self.eye.offset_m - anchor[1]) * (self.physics_hz / (self.tick - anchor[0]))
        else:
            v, _ = self.robot.tip_velocity()
            if self.patient.moving:
                dt = 1.0 / self.physics_hz
                v_rel = v - (self.patient.offset_m(self.time_s) - self.patient.offset_m(max(self.time_s - dt, 0.0))) / dt
            else:
                v_rel = v
        v_lat = v_rel - float(v_rel @ axis) * axis
        distance = min(max(c, 0.0), FAR_DISTANCE_M) if math.isfinite(c) else FAR_DISTANCE_M
        return distance, xy, float(self.robot.joint_state()[0][4]), v_lat[:2].copy()

    def frame_inputs(self, lateral_velocity_m_s: Any = None) -> FrameInputs:
        """What the imager needs for the frame taken now: ``(distance_m, xy_m, roll_rad, v_lat_m_s, t_s)``.

        The pose part of :meth:`render_frame` (the imager is attached on first use): the
        lens and eye are read here, at the frame's tick, so that the pixels can be made later
        or on another thread (:class:`~pcle_cli.trial.frame_pipeline.FramePipeline`) by
        ``imager.render(*inputs)``. ``lateral_velocity_m_s`` overrides the lens velocity over the
        tissue used for motion blur.
        """
        if self.imager is None:
            self.attach_imager()
        fast = self._anchored_inputs()
        if fast is not None:
            distance, xy, roll, v_lat, rel_p = fast
        else:
            (distance, xy, roll, v_lat), rel_p = self._imaging_inputs_numpy(), None
        if lateral_velocity_m_s is not None:
            v_lat = np.asarray(lateral_velocity_m_s, dtype=float).reshape(2)
        if self.gui:
            self.robot.sync_body()  # exact stepping: show the SHER where the recurrence has it
            rel_p = None
        # This frame's end is the next one's exposure start (lens relative to the eye).
        if rel_p is None:
            rel_p = self.robot.tip_pose()[0] - self.eye.offset_m
        self._exposure_anchor = (self.tick, rel_p)
        return distance, xy, roll, v_lat, self.time_s

    def render_frame(self, lateral_velocity_m_s: Any = None) -> NDArray[np.float32]:
        """The pCLE frame at the current pose: :meth:`frame_inputs` rendered at once."""
        inputs = self.frame_inputs(lateral_velocity_m_s)
        assert self.imager is not None
        return self.imager.render(*inputs)


def stream_rng(world_seed: int, stream: str) -> np.random.Generator:
    """A fresh generator of the named stream (:data:`STREAMS`) of a world of ``world_seed``."""
    if stream not in STREAMS:
        raise KeyError(f"unknown random stream {stream!r}; known: {', '.join(STREAMS)}")
    return np.random.default_rng([world_seed, STREAMS[stream]])


def _disconnect(client: int) -> None:
    try:
        pb.disconnect(physicsClientId=client)
    except pb.error:
        pass
