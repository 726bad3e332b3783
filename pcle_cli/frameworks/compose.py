"""Frameworks composed from a lateral source and an axial source (DESIGN §1).

The five modes are compositions, not subclasses:

============================  ==================  ======================
framework                     lateral source       axial source
============================  ==================  ======================
``manual``                    hand (freehand)      operator
``cooperative``               admittance           operator
``hybrid-cooperative``        admittance           auto-focus
``teleop``                    teleoperation        operator
``hybrid-teleop``             teleoperation        auto-focus
============================  ==================  ======================

A lateral source turns the operator's device (force sensor, MTM) into a desired tip
twist in the SHER base frame; an axial source decides the motion along the tissue
normal. The hybrid law (paper eq. 1) combines them: ``K_c xd_c + K_a xd_a``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pcle_cli.control.admittance import admittance_velocity
from pcle_cli.control.hybrid import hybrid_twist
from pcle_cli.control.observation import command
from pcle_cli.control.teleop import TeleopMapping, desired_velocity
from pcle_cli.focus.prior_focus import make_axial_controller
from pcle_cli.focus.step_judge import _STATUS as _GATE_STATUS
from pcle_cli.focus.step_judge import StepGate
from pcle_cli.frameworks.base import AxialKind, Command, FrameworkContext, LateralKind, Observation
from pcle_cli.frameworks.compose_kernels import (_admittance_autofocus_tick, _autofocus_tick,
                                                  _teleop_autofocus_tick)

_F64 = np.dtype(np.float64)


def _lock(xd: np.ndarray, lock_orientation: bool) -> np.ndarray:
    """``xd`` with its rotational part zeroed when ``lock_orientation`` (a copy then; else ``xd`` itself).

    For sources without ``velocity_locked`` / ``combine_locked`` (a plugin's); the built-in
    sources lock inside their own methods. It was dropped with the kernels' move to
    ``compose_kernels.py`` while two callers stayed, so such a source raised ``NameError``.
    """
    if lock_orientation:
        xd = xd.copy()
        xd[3:] = 0.0
    return xd


# ----------------------------------------------------------------------------- lateral


class HandLateral:
    """Freehand: the probe is where the hand is; the robot gives no help (manual mode)."""

    kind: LateralKind = "hand"

    def reset(self, context: FrameworkContext, obs: Observation) -> None:
        """Nothing to prepare."""

    def velocity(self, obs: Observation) -> np.ndarray:
        """No robot command in manual mode."""
        return np.zeros(6)

    def velocity_locked(self, obs: Observation, lock_orientation: bool) -> np.ndarray:
        """:meth:`velocity` (a fresh array), its rotational part zeroed when ``lock_orientation``."""
        return np.zeros(6)


class AdmittanceLateral:
    """Cooperative control (paper §II-A): ``xd_ee = alpha F_ee``, mapped by ``Ad_{r,ee}``."""

    kind: LateralKind = "admittance"

    def __init__(self) -> None:
        self.alpha_m_s_per_n = 0.0
        self.alpha_rad_s_per_nm = 0.0

    def reset(self, context: FrameworkContext, obs: Observation) -> None:
        """Read the admittance gains from the profile."""
        coop = context.profile.cooperative
        self.alpha_m_s_per_n = coop.alpha_um_s_per_n * 1e-6
        self.alpha_rad_s_per_nm = float(getattr(coop, "alpha_rot_rad_s_per_nm", 0.0))

    def velocity(self, obs: Observation) -> np.ndarray:
        """Desired tip twist in the base frame from the measured handle wrench."""
        return admittance_velocity(self.alpha_m_s_per_n, obs.wrench_ee, obs.tip_R, obs.tip_p,
                                   alpha_rot_rad_s_per_nm=self.alpha_rad_s_per_nm)

    def velocity_locked(self, obs: Observation, lock_orientation: bool) -> np.ndarray:
        """:meth:`velocity` (a fresh array), its rotational part zeroed when ``lock_orientation``."""
        xd = admittance_velocity(self.alpha_m_s_per_n, obs.wrench_ee, obs.tip_R, obs.tip_p,
                                 alpha_rot_rad_s_per_nm=self.alpha_rad_s_per_nm)
        if lock_orientation:
            xd[3:] = 0.0
        return xd


class TeleopLateral:
    """Teleoperation from the MTM (paper §III): relative position, absolute orientation."""

    kind: LateralKind = "teleop"

    def __init__(self) -> None:
        self.mapping: TeleopMapping | None = None
        self.dt_s = 0.005
        self.max_speed_m_s = 2e-3

    def reset(self, context: FrameworkContext, obs: Observation) -> None:
        """Anchor ``p_MTM,0`` and ``p_SHER,0`` at the start of the trial."""
        self.mapping = TeleopMapping.from_config(context.profile.teleop)
        self.dt_s = context.control_dt_s
        self.max_speed_m_s = context.profile.control.max_lateral_speed_mm_s * 1e-3
        if obs.mtm_p is not None:
            self.mapping.anchor(obs.mtm_p, obs.tip_p)

    def velocity(self, obs: Observation) -> np.ndarray:
        """``[eps/dt; theta/dt]`` from the tracking error; zero while clutched."""
        assert self.mapping is not None, "reset() first"
        if obs.mtm_p is None or obs.mtm_R is None:
            return np.zeros(6)
        self.mapping.clutch(obs.pedal, obs.mtm_p, obs.tip_p)
        if obs.pedal:
            return np.zeros(6)
        eps, theta = self.mapping.tracking_error(obs.mtm_p, obs.mtm_R, obs.tip_p, obs.tip_R)
        return desired_velocity(eps, theta, self.dt_s, max_linear_m_s=self.max_speed_m_s)

    def velocity_locked(self, obs: Observation, lock_orientation: bool) -> np.ndarray:
        """:meth:`velocity` (a fresh array), its rotational part zeroed when ``lock_orientation``.

        The tracking error and the twist in one kernel (:meth:`TeleopMapping.twist`).
        """
        mapping = self.mapping
        assert mapping is not None, "reset() first"
        mtm_p, mtm_R = obs.mtm_p, obs.mtm_R
        if mtm_p is None or mtm_R is None:
            return np.zeros(6)
        pedal = obs.pedal
        mapping.clutch(pedal, mtm_p, obs.tip_p)
        if pedal:
            return np.zeros(6)
        return mapping.twist(mtm_p, mtm_R, obs.tip_p, obs.tip_R, self.dt_s, self.max_speed_m_s, lock_orientation)


# ----------------------------------------------------------------------------- axial


class OperatorAxial:
    """The operator keeps the focus: the lateral command passes through unprojected."""

    kind: AxialKind = "operator"

    def reset(self, context: FrameworkContext, obs: Observation) -> None:
        """Nothing to prepare."""

    def combine(self, obs: Observation, xd_lateral: np.ndarray) -> tuple[np.ndarray, str, dict[str, Any]]:
        """Full manual control of every direction."""
        return xd_lateral, "operator", {}

    def combine_locked(self, obs: Observation, xd_lateral: np.ndarray,
                       lock_orientation: bool) -> tuple[np.ndarray, str, dict[str, Any]]:
        """:meth:`combine` of a lateral twist already locked as asked (it is passed through)."""
        return xd_lateral, "operator", {}


@dataclass
class AutoFocusAxial:
    """The robot keeps the focus along the tissue normal (Algorithms 1 and 2).

    The axial controller is called once per new pCLE frame. Under the default
    ``focus.step_judgement: after-step`` (:mod:`pcle_cli.focus.step_judge`) only a frame whose
    exposure began after the last step was carried out is judged, with the probe position at
    its acquisition, and the probe holds axially in between; each step is carried out in as
    few control periods as the guarded axial rate allows. Under ``printed`` every new frame is judged with the current
    position and its step ``delta`` is spread over one frame period, ``xd_a = delta /
    frame_dt``, and held until the next frame (the paper's ``Delta X / Delta t``).
    The normal is minus the probe shaft direction (orientation locked, no prior), or the
    prior model's normal inside the registration region (DESIGN §3).
    """

    kind: AxialKind = "autofocus"
    controller: Any = None
    prior: Any = None
    gate: StepGate | None = None
    frame_dt_s: float = 1.0 / 60.0
    last_frame_index: int = -1
    axial_speed_m_s: float = 0.0
    mode: str = "operator"
    info: dict[str, Any] = field(default_factory=dict)
    _shaft_normal: bool = False

    def reset(self, context: FrameworkContext, obs: Observation) -> None:
        """Build the axial controller for the chosen variant (optimizer, prior, combined)."""
        self.prior = context.prior
        focus = context.profile.focus
        variant = context.axial_variant if context.prior is not None else "optimizer"
        self.controller = make_axial_controller(variant, focus, model=context.prior, dt_s=context.frame_dt_s)
        self.frame_dt_s = context.frame_dt_s
        self.gate = None
        if focus.step_judgement == "after-step":
            exposure = context.exposure_s if context.exposure_s is not None else context.frame_dt_s
            self.gate = StepGate(exposure, context.frame_dt_s, context.control_dt_s, focus.resolution_um * 1e-6,
                                 context.profile.safety.max_axial_step_um * 1e-6, clock_hz=context.clock_hz)
        self.last_frame_index = -1
        self.axial_speed_m_s = 0.0
        self.mode = "operator"
        self._shaft_normal = getattr(self.controller, "model", None) is None

    def normal(self, obs: Observation) -> np.ndarray:
        """Tissue normal estimate from what the controller can know (DESIGN §3)."""
        tip_R = obs.tip_R
        if type(tip_R) is np.ndarray and tip_R.dtype == np.float64 and tip_R.shape == (3, 3):
            if getattr(self.controller, "model", None) is not None:
                n = self.controller.model_normal_at(obs.tip_p)  # inside the registration region
                if n is not None:
                    return n
            # Minus the shaft direction, normalised (normal_at's fallback on floats)
            (_, _, x), (_, _, y), (_, _, z) = tip_R.tolist()
            norm = math.sqrt(x * x + y * y + z * z)
            if math.isfinite(norm) and norm >= 1e-12:
                return np.array([-x / norm, -y / norm, -z / norm])
        return self.controller.normal_at(obs.tip_p, fallback=-tip_R[:, 2])

    def _decide(self, obs: Observation, tip_p: np.ndarray, n: np.ndarray, xd_lateral: np.ndarray) -> Any:
        operator_axial = float(n @ xd_lateral[:3])
        decision = self.controller.step(obs.frame_cr, tip_p, operator_axial, normal=-obs.tip_R[:, 2])
        self.mode = decision.mode
        self.info = {"branch": decision.branch, "delta_um": decision.delta_m * 1e6}
        return decision

    def combine(self, obs: Observation, xd_lateral: np.ndarray) -> tuple[np.ndarray, str, dict[str, Any]]:
        """Hybrid law ``K_c xd_c + K_a xd_a``; below T1 the operator has every direction."""
        return self.combine_locked(obs, xd_lateral, False)

    def combine_locked(self, obs: Observation, xd_lateral: np.ndarray,
                       lock_orientation: bool) -> tuple[np.ndarray, str, dict[str, Any]]:
        """:meth:`combine`, the hybrid twist's rotational part zeroed when ``lock_orientation``.

        ``xd_lateral`` is the lateral twist, already locked as asked (it is passed through
        when the operator has the axial direction).
        """
        gate = self.gate
        tip_p, tip_R = obs.tip_p, obs.tip_R
        new_frame = obs.frame_index != self.last_frame_index and obs.frame is not None
        fast = (gate is not None and self._shaft_normal and type(tip_R) is np.ndarray and type(tip_p) is np.ndarray
                and tip_R.dtype is _F64 and tip_p.dtype is _F64 and tip_R.shape == (3, 3) and tip_p.shape == (3,))
        if fast and not new_frame and self.mode != "operator" and type(xd_lateral) is np.ndarray \
                and xd_lateral.dtype is _F64 and xd_lateral.shape == (6,):
            # a tick between decisions while the robot has the axial direction: the normal, the
            # gate's record and the hybrid twist in one kernel (the gate's speed read before its tick)
            assert gate is not None
            tick = int(round(float(obs.t_s) * gate.clock_hz))
            speed = gate.speed_m_s if gate.ticks_left > 0 else 0.0
            n = np.empty(3)
            out = np.empty(6)
            axial = _autofocus_tick(tick, tip_p, tip_R, xd_lateral, speed, lock_orientation, gate._ring, gate._rt,
                                    gate._rp, n, out)
            if axial == axial or gate._ring[_GATE_STATUS] == 0:  # recorded (else: the slow path below)
                gate._settle(tick, axial)
                self.axial_speed_m_s = gate.velocity()
                return out, self.mode, self.info
        if fast:
            # no prior model: the normal (minus the shaft) and the gate's record in one kernel
            assert gate is not None
            n = np.empty(3)
            if not gate.track_shaft(obs.t_s, tip_p, tip_R, n):
                n = self.normal(obs)
                gate.track(obs.t_s, tip_p, n)
        else:
            n = self.normal(obs)
            if gate is not None:
                gate.track(obs.t_s, tip_p, n)
        return self._after_track(obs, n, xd_lateral, lock_orientation, new_frame)

    def _after_track(self, obs: Observation, n: np.ndarray, xd_lateral: np.ndarray, lock_orientation: bool,
                     new_frame: bool) -> tuple[np.ndarray, str, dict[str, Any]]:
        """:meth:`combine_locked` after the gate has recorded the tick: the decision on a new frame, the hybrid law."""
        gate = self.gate
        if new_frame:
            self.last_frame_index = obs.frame_index
            if gate is None:
                decision = self._decide(obs, obs.tip_p, n, xd_lateral)
                self.axial_speed_m_s = decision.delta_m / self.frame_dt_s
            elif gate.admits(obs.frame_t_s):
                decision = self._decide(obs, gate.pose_at(obs.frame_t_s), n, xd_lateral)
                if decision.mode == "operator":
                    gate.cancel()
                else:
                    gate.start_step(obs.t_s, decision.delta_m)
        if self.mode == "operator":
            return xd_lateral, "operator", self.info
        if gate is not None:
            self.axial_speed_m_s = gate.velocity()
        xd_c = xd_lateral
        if not (type(xd_c) is np.ndarray and xd_c.dtype == np.float64 and xd_c.shape == (6,)):
            xd_c = np.asarray(xd_c, dtype=float).reshape(6)
        return hybrid_twist(n, xd_c, self.axial_speed_m_s, lock_orientation), self.mode, self.info


# ----------------------------------------------------------------------------- framework


class ComposedFramework:
    """A framework made of one lateral source and one axial source."""

    def __init__(self, name: str, lateral: Any, axial: Any) -> None:
        self.name = name
        self.lateral_source = lateral
        self.axial_source = axial
        self.lateral: LateralKind = lateral.kind
        self.axial: AxialKind = axial.kind
        self.lock_orientation = True
        generic_velocity = lambda obs, lock: _lock(lateral.velocity(obs), lock)  # noqa: E731
        self._lateral_velocity = getattr(lateral, "velocity_locked", generic_velocity)
        self._combine = getattr(axial, "combine_locked", self._combine_generic)
        fused = type(axial) is AutoFocusAxial and type(lateral) in (TeleopLateral, AdmittanceLateral)
        self._fused_step = (self._teleop_autofocus_step if type(lateral) is TeleopLateral
                            else self._admittance_autofocus_step) if fused else None
        self._scratch = np.zeros(16)  # _teleop_autofocus_tick's scalars and work space

    def _combine_generic(self, obs: Observation, xd_lat: np.ndarray,
                         lock: bool) -> tuple[np.ndarray, str, dict[str, Any]]:
        """An axial source without ``combine_locked``: its twist as an array, locked."""
        xd, mode, info = self.axial_source.combine(obs, xd_lat)
        xd = np.asarray(xd, dtype=float)
        if not (xd is xd_lat and lock):  # a passed-through twist is our locked copy already
            xd = _lock(xd, lock)
        return xd, mode, info

    def reset(self, context: FrameworkContext, obs: Observation) -> None:
        """Reset both sources for a new trial."""
        self.lock_orientation = bool(context.profile.control.lock_orientation)
        self.lateral_source.reset(context, obs)
        self.axial_source.reset(context, obs)

    def step(self, obs: Observation) -> Command:
        """One control tick: lateral twist, then the axial decision and the hybrid law."""
        if not isinstance(obs, Observation):
            raise TypeError(f"{self.name}: step() takes an Observation (measurements only), got {type(obs).__name__}")
        lock = self.lock_orientation
        if self._fused_step is not None:
            done = self._fused_step(obs, lock)
            if done is not None:
                return done
        xd, mode, info = self._combine(obs, self._lateral_velocity(obs, lock), lock)
        return command(xd, mode, info)

    def _teleop_autofocus_step(self, obs: Observation, lock: bool) -> Command | None:
        """A hybrid-teleop tick: one kernel between decisions (the decision on a new frame in Python).

        The value of ``AutoFocusAxial.combine_locked(obs, TeleopLateral.velocity_locked(obs))``
        (the same bits: ``tests/test_kernels_framework.py``) when the pedal is up and the arrays
        are float64; ``None`` (nothing done but the clutch, which is idempotent) otherwise. With a
        prior model the normal is :meth:`AutoFocusAxial.normal`'s, handed to the kernel.
        """
        lat, ax = self.lateral_source, self.axial_source
        gate, mtm_p, mtm_R = ax.gate, obs.mtm_p, obs.mtm_R
        if gate is None or obs.pedal or mtm_p is None or mtm_R is None:
            return None
        tip_p, tip_R = obs.tip_p, obs.tip_R
        if not (type(mtm_p) is np.ndarray and type(mtm_R) is np.ndarray and type(tip_p) is np.ndarray
                and type(tip_R) is np.ndarray and mtm_p.dtype is _F64 and mtm_R.dtype is _F64
                and tip_p.dtype is _F64 and tip_R.dtype is _F64 and mtm_p.shape == (3,) and tip_p.shape == (3,)
                and mtm_R.shape == (3, 3) and tip_R.shape == (3, 3)):
            return None
        mapping = lat.mapping
        assert mapping is not None, "reset() first"
        if mapping._clutched or mapping._p_mtm0 is None:
            mapping.clutch(False, mtm_p, tip_p)  # a release (or the first anchor); else clutch() changes nothing
        sc = self._scratch
        sc[0] = lat.dt_s
        sc[1] = lat.max_speed_m_s
        tick, new_frame, hybrid = self._gate_scratch(obs, lock)
        out = np.empty(6)
        if _teleop_autofocus_tick(mtm_p, mtm_R, tip_p, tip_R, mapping.kernel_params(), sc, gate._ring, gate._rt,
                                  gate._rp, out):
            return None
        return self._fused_done(obs, tick, hybrid, new_frame, out, lock)

    def _gate_scratch(self, obs: Observation, lock: bool) -> tuple[int, bool, bool]:
        """The fused kernels' shared scratch entries (the gate's speed, the lock, the tick, hybrid or not).

        Returns ``(tick, new_frame, hybrid)``; the lateral law's two entries are the caller's.
        """
        ax = self.axial_source
        gate = ax.gate
        tick = int(round(float(obs.t_s) * gate.clock_hz))
        sc = self._scratch
        sc[2] = gate.speed_m_s if gate.ticks_left > 0 else 0.0  # the gate's speed, read before its tick
        sc[3] = 1.0 if lock else 0.0
        sc[4] = tick
        new_frame = obs.frame_index != ax.last_frame_index and obs.frame is not None
        hybrid = ax.mode != "operator" and not new_frame
        sc[14] = 1.0 if hybrid else 0.0
        if ax._shaft_normal:
            sc[15] = 0.0  # the kernel writes minus the shaft direction into sc[5:8]
        else:  # a prior model: its normal inside the region, else the shaft's (PriorFocus.normal_at)
            sc[5:8] = ax.normal(obs)
            sc[15] = 1.0
        return tick, new_frame, hybrid

    def _fused_done(self, obs: Observation, tick: int, hybrid: bool, new_frame: bool, out: np.ndarray,
                    lock: bool) -> Command:
        """After a fused kernel: the gate's settle test and its tick, the decision on a new frame, the command.

        ``out`` is the hybrid twist (``hybrid``) or else the lateral twist.
        """
        ax = self.axial_source
        gate = ax.gate
        gate._settle(tick, self._scratch.item(4))
        if new_frame:
            xd, mode, info = ax._after_track(obs, self._scratch[5:8].copy(), out, lock, True)
            return command(xd, mode, info)
        if not hybrid:
            return command(out, "operator", ax.info)
        ax.axial_speed_m_s = gate.velocity()
        return command(out, ax.mode, ax.info)

    def _admittance_autofocus_step(self, obs: Observation, lock: bool) -> Command | None:
        """A hybrid-cooperative tick: one kernel between decisions (the decision on a new frame in Python).

        The value of ``AutoFocusAxial.combine_locked(obs, AdmittanceLateral.velocity_locked(obs))``
        (the same bits: ``tests/test_kernels_framework.py``) when the arrays are float64; ``None``
        (nothing done) otherwise. With a prior model the normal is :meth:`AutoFocusAxial.normal`'s,
        handed to the kernel.
        """
        lat, ax = self.lateral_source, self.axial_source
        gate = ax.gate
        if gate is None:
            return None
        F, tip_p, tip_R = obs.wrench_ee, obs.tip_p, obs.tip_R
        if not (type(F) is np.ndarray and type(tip_p) is np.ndarray and type(tip_R) is np.ndarray
                and F.dtype is _F64 and tip_p.dtype is _F64 and tip_R.dtype is _F64 and F.shape == (6,)
                and tip_p.shape == (3,) and tip_R.shape == (3, 3)):
            return None
        sc = self._scratch
        sc[0] = lat.alpha_m_s_per_n
        sc[1] = lat.alpha_rad_s_per_nm
        tick, new_frame, hybrid = self._gate_scratch(obs, lock)
        out = np.empty(6)
        if _admittance_autofocus_tick(F, tip_p, tip_R, sc, gate._ring, gate._rt, gate._rp, out):
            return None
        return self._fused_done(obs, tick, hybrid, new_frame, out, lock)


def manual() -> ComposedFramework:
    """The probe held freehand: probe pose = hand pose, tremor included."""
    return ComposedFramework("manual", HandLateral(), OperatorAxial())


def cooperative() -> ComposedFramework:
    """Traditional cooperative (admittance) control; the operator keeps the focus."""
    return ComposedFramework("cooperative", AdmittanceLateral(), OperatorAxial())


def hybrid_cooperative() -> ComposedFramework:
    """Cooperative lateral control with robot auto-focus along the tissue normal."""
    return ComposedFramework("hybrid-cooperative", AdmittanceLateral(), AutoFocusAxial())


def teleop() -> ComposedFramework:
    """Traditional teleoperation from the MTM with motion scaling; the operator keeps the focus."""
    return ComposedFramework("teleop", TeleopLateral(), OperatorAxial())


def hybrid_teleop() -> ComposedFramework:
    """Teleoperated lateral control with robot auto-focus along the tissue normal."""
    return ComposedFramework("hybrid-teleop", TeleopLateral(), AutoFocusAxial())
