"""The safety monitor between the frameworks and the robot (issue 6).

In the spirit of the CRTK operating states (dVRK), MoveIt Servo (command timeouts, refusing
NaN) and ros2_control (joint limiters): the monitor sees what the controller sees (the
:class:`~pcle_cli.control.observation.Observation`, never truth), watches every input stream
on the loop's clock, validates inputs and commands, and turns the framework's twist into a
joint velocity that is finite and inside the joint position and velocity limits before
anything reaches PyBullet.

States (:data:`SAFETY_STATES`)::

    DISABLED --enable--> ENABLED --frame older than frame_timeout_s--> RETRACT --retract_um done--> HOLD
    ENABLED  --measured tip force above tip_force_limit_mn (sensor fitted)--> RETRACT
    ENABLED  --MTM jump-----------> HOLD --streams plausible for hold_release_s / frames fresh--> ENABLED
    any      --3 failed QPs in a row, a blocked joint, an exception in a framework step--> FAULT (latched)

Guards inside ENABLED (the per-tick ``responses``; none changes the state):

==================  ===========================================  ================
cause               condition                                     response
==================  ===========================================  ================
frame-stale         frame older than ``frame_stale_periods``      stop-axial
                    beyond the pipeline latency
force-stale         F/T stream silent >= ``stream_timeout_s``     stop-lateral
mtm-stale           MTM stream silent >= ``stream_timeout_s``     stop-lateral
blank-frame         frame std below ``blank_std``                 no-advance
saturated-frame     share of saturated pixels >= threshold        no-advance
explore-guard       an ``explore`` step that would advance         no-advance
nonfinite-input     NaN/Inf in any observed quantity              zero (framework not called)
nonfinite-command   NaN/Inf in the framework's twist or the QP's  zero
qp-failed           the QP found no solution                      zero
==================  ===========================================  ================

With the optional tip force sensor fitted (``Observation.tip_force_n`` not ``None``), a
measured tip force above ``tip_force_limit_mn`` (cause ``tip-force``) retracts the probe by
``retract_um`` along its axis and holds until the force has been below the limit for
``hold_release_s``. Without the sensor nothing of this runs.

The axial direction is the optical axis ``a = tip_R[:, 2]`` (from handle to tip, towards
the tissue): an *advance* is a positive component of the tip velocity along ``a``. Every
advance is bounded by ``max_axial_step_um`` per control tick. The image-based guards
(blank-frame, saturated-frame and that advance bound) run only with ``image_guards`` (the
auto-focus frameworks; the plain ones with ``safety.image_guards_plain``, default off as in
the paper's traditional frameworks). While a teleoperation
framework is held (HOLD, or its MTM stream stopped) the monitor presents the clutch as
pressed, so that the framework re-anchors both sides on release (as the dVRK re-aligns
before teleoperation resumes) instead of chasing the MTM's motion during the outage.

The per-tick arithmetic (finiteness of every observed quantity, the watchdogs, the tracking
error, the MTM jump detector, the command guards and the joint limits) runs in compiled
kernels (:mod:`pcle_cli.control.safety_kernels`) over the observation's arrays for inputs of
the usual types (float64 arrays of the expected shapes); the event and state-machine logic
stays here and does its bookkeeping only when a check trips. Inputs of other types take the
same checks in Python (``use_kernels = False`` forces that path; tests compare the two).
"""

from __future__ import annotations

import dataclasses
import math
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pcle_cli.control import safety_kernels as _sk
from pcle_cli.control.floats import clip as _clip
from pcle_cli.control.observation import Observation
from pcle_cli.profile import SafetyConfig

Vec = NDArray[np.float64]

SAFETY_STATES: tuple[str, ...] = ("DISABLED", "ENABLED", "HOLD", "RETRACT", "FAULT")
#: Per-tick responses, weakest first.
RESPONSES: tuple[str, ...] = ("no-advance", "stop-axial", "stop-lateral", "zero", "retract", "hold", "fault")

EventSink = Callable[..., None]

_HOLD_BLOCKERS = frozenset({"frame-stale", "mtm-stale", "force-stale", "mtm-jump", "tip-force"})
_STREAM_STALE = frozenset({"force-stale", "mtm-stale"})
_NO_ADVANCE = frozenset({"blank-frame", "saturated-frame", "explore-guard"})

_ND = np.ndarray
_NONE: frozenset[str] = frozenset()
_F64 = np.dtype(np.float64)
_EMPTY = np.zeros(0)  # an absent array (no MTM, no tip force sensor, no setpoint yet) for the kernels


@dataclass(frozen=True)
class SafetyLimits:
    """The robot's limits as the monitor enforces them (from the robot model, not PyBullet)."""

    q_lower: Vec
    q_upper: Vec
    qd_max: Vec
    lever_m: float
    repeatability_m: float

    @classmethod
    def from_robot(cls, robot: Any) -> SafetyLimits:
        """Limits of a :class:`~pcle_cli.sim.robot.SherRobot`."""
        lo, hi = robot.joint_limits()
        return cls(np.asarray(lo, float), np.asarray(hi, float), np.asarray(robot.velocity_limits(), float),
                   float(robot.lever_m), float(robot.cfg.repeatability_um) * 1e-6)


def frame_flags(frame: np.ndarray | None, cfg: SafetyConfig, frame_sum: float | None = None,
                stats: np.ndarray | None = None) -> tuple[bool, bool]:
    """``(blank, saturated)`` from the frame's own statistics (no truth).

    Blank: not saturated and almost no structure (std below ``blank_std``) -- a dead source or
    detector, or far out of range. Saturated: at least ``saturated_fraction`` of the pixels at
    or above ``saturated_level`` of full scale -- the front-focus / contact signature.
    ``frame_sum`` is ``float(np.sum(frame))`` when the caller has it already; ``stats`` the
    output of :func:`~pcle_cli.control.safety_kernels.frame_statistics` for a float32 frame
    (sum, sum of squares, min, pixels at or above float32(``saturated_level``)).
    """
    if frame is None or frame.size == 0:
        return False, False
    img = np.asarray(frame, dtype=np.float32)
    at_level = np.count_nonzero(img >= cfg.saturated_level) if stats is None else stats[3]
    saturated = bool(at_level >= cfg.saturated_fraction * img.size)
    if stats is not None:
        return not saturated and _std_below(img, cfg.blank_std, stats=(float(stats[0]), float(stats[1]),
                                                                       float(stats[2]))), saturated
    # np.sum of a float32 array is a float32 sum of the same values (what _std_below's bound needs)
    same = type(frame) is np.ndarray and frame.dtype == np.float32
    blank = not saturated and _std_below(img, cfg.blank_std, frame_sum if same else None)
    return blank, saturated


def _std_below(img: np.ndarray, threshold: float, img_sum: float | None = None,
               stats: tuple[float, float, float] | None = None) -> bool:
    """``float(img.std()) < threshold``, without the two-pass std when the frame clearly has structure.

    For a non-negative float32 image the sums ``S1 = sum(x)`` and ``S2 = sum(x^2)`` are within
    ``gamma = (n + 1) u`` (relative, any summation order) of their exact values, which bounds the
    exact variance ``S2/n - (S1/n)^2`` from below. When that bound puts the std above twice
    the threshold, numpy's std (itself far closer than a factor 2) is above it too: not below.
    Otherwise (near the threshold, negative or non-finite pixels) the std is computed.
    """
    n = img.size
    gamma = (n + 1) * 2.0 ** -24
    if img.dtype == np.float32 and img.flags.c_contiguous and threshold > 0.0 and gamma < 0.01:
        flat = img.reshape(-1)
        # ``stats``: (sum, sum of squares, min) from frame_statistics (float64 sums: within the same bound)
        if (float(flat.min()) if stats is None else stats[2]) >= 0.0:
            s1 = (float(flat.sum()) if img_sum is None else float(img_sum)) if stats is None else stats[0]
            s2 = float(np.dot(flat, flat)) if stats is None else stats[1]
            if math.isfinite(s1) and math.isfinite(s2):
                mean_hi = s1 / (1.0 - gamma) / n
                var_lo = s2 / (1.0 + gamma) / n - mean_hi * mean_hi
                if var_lo > 4.0 * threshold * threshold:
                    return False
    return bool(float(img.std()) < threshold)


_ONES32: dict[int, np.ndarray] = {}


def _frame_sum(frame: Any) -> float:
    """The sum of a frame's pixels (``float(np.sum(frame))``; one BLAS dot for a float32 frame).

    Only its finiteness and :func:`_std_below`'s bound use it: a float32 dot with ones is a
    float32 sum in another order, within the same ``gamma`` error bound, non-finite whenever
    a pixel is (or the float32 sum overflows), at a third of ``np.sum``'s cost.
    """
    if type(frame) is np.ndarray and frame.dtype == np.float32 and frame.flags.c_contiguous and frame.size > 0:
        ones = _ONES32.get(frame.size)
        if ones is None:
            ones = _ONES32[frame.size] = np.ones(frame.size, dtype=np.float32)
        return float(np.dot(frame.reshape(-1), ones))
    return float(np.sum(frame))


#: Below this sum of magnitudes every element is finite and no partial sum, in any order, overflows.
_SAFE_MAGNITUDE = 1e300


def _finite(*arrays: Any) -> bool:
    # Fast path on Python floats: the sum of magnitudes of float arrays and floats. When it is
    # below _SAFE_MAGNITUDE, every value is finite and the exact check below cannot overflow
    # either, so it would say True as well; otherwise (NaN, inf, huge values, other types) the
    # exact check decides.
    mag = 0.0
    for a in arrays:
        if a is None:
            continue
        if isinstance(a, float):
            mag += abs(a)
        elif type(a) is np.ndarray and a.dtype.kind == "f":
            mag += sum(map(abs, a.tolist() if a.ndim == 1 else a.ravel().tolist()))
        else:
            break
    else:
        if mag < _SAFE_MAGNITUDE:
            return True
    return _finite_exact(*arrays)


def _finite_exact(*arrays: Any) -> bool:
    # One running sum: any NaN/inf (or an overflowing sum) makes it non-finite. Floats and
    # arrays take the same values as float(np.sum(a)) without np.sum's dispatch.
    total = 0.0
    for a in arrays:
        if a is None:
            continue
        if isinstance(a, float):
            total += float(a)
        elif type(a) is np.ndarray:
            total += float(a.sum())
        else:
            total += float(np.sum(a))
    return math.isfinite(total)


class SafetyMonitor:
    """The operating-state machine, watchdogs and command validation (see the module docstring).

    Parameters
    ----------
    cfg
        Timeouts and guards (``safety`` section).
    limits
        Joint position and velocity limits, the tilt lever and the repeatability.
    control_dt_s, frame_dt_s
        Control and imaging periods.
    lateral
        The framework's lateral kind (``hand``, ``admittance``, ``teleop``): which input
        streams it depends on. ``hand`` (manual mode) sends no robot commands.
    on_event
        ``on_event(t_s, kind, **details)``, e.g. :meth:`pcle_cli.trial.recorder.Recorder.event`.
    latency_s
        The imaging pipeline's known latency (a frame arrives this long after its timestamp):
        the frame watchdogs measure a frame's age beyond it.
    image_guards
        Whether the image-based guards run (blank and saturated frames: no advance; the
        advance-rate limit ``max_axial_step_um``). The loop turns them on for the auto-focus
        frameworks, and for the plain ones only with ``safety.image_guards_plain``.
    """

    def __init__(self, cfg: SafetyConfig, limits: SafetyLimits, control_dt_s: float, frame_dt_s: float,
                 lateral: str = "teleop", on_event: EventSink | None = None, latency_s: float = 0.0,
                 image_guards: bool = True) -> None:
        self.cfg = cfg
        self.limits = limits
        self.dt_s = float(control_dt_s)
        self.frame_dt_s = float(frame_dt_s)
        self.lateral = lateral
        self.on_event = on_event
        self._joint_scale = np.array([1.0, 1.0, 1.0, limits.lever_m, limits.lever_m])
        # The limits as Python floats for the per-tick arithmetic (same IEEE values as numpy's).
        self._joint_scale_l: list[float] = self._joint_scale.tolist()
        self._q_lower_l: list[float] = np.asarray(limits.q_lower, dtype=float).ravel().tolist()
        self._q_upper_l: list[float] = np.asarray(limits.q_upper, dtype=float).ravel().tolist()
        self._qd_max_l: list[float] = np.asarray(limits.qd_max, dtype=float).ravel().tolist()
        self._n_joints = len(self._q_lower_l)
        self.latency_s = float(latency_s)
        self.image_guards = bool(image_guards)
        self.stale_s = self.latency_s + cfg.frame_stale_periods * self.frame_dt_s
        self.timeout_s = self.latency_s + cfg.frame_timeout_s
        self.max_advance_m_s = cfg.max_axial_step_um * 1e-6 / self.dt_s
        self.state = "DISABLED"
        self.state_cause = ""
        self._enabled_t_s = 0.0
        self.causes: frozenset[str] = frozenset()
        self.responses: frozenset[str] = frozenset()
        self.transitions: list[dict[str, Any]] = []
        self._pending: set[str] = set()
        self._qp_failures = 0
        self._q_cmd: Vec | None = None
        self._ref_frozen = False
        self._retract_from: Vec | None = None
        self._retract_axis: Vec | None = None
        self._hold_ok_since: float | None = None
        self._frame_key: int | None = None
        self._sum_frame: np.ndarray | None = None
        self._sum_frame_index: int | None = None
        self._frame_sum = 0.0
        self._frame_flags = (False, False)
        #: Statistics of frames taken and not yet seen, by frame index: (frame, sum, flags) (:meth:`frame_taken`).
        self._acquired: dict[int, tuple[np.ndarray, float, tuple[bool, bool]]] = {}
        self._pre_flags: tuple[bool, bool] | None = None  # the flags of frame_taken for _sum_frame
        self._saturated_level_f32 = float(np.float32(cfg.saturated_level))
        self._rejected = False
        self._accepted_obs: Observation | None = None
        # The kernels' arrays, fixed at setup (safety_kernels).
        #: Use the compiled checks for inputs of the usual types (False: the Python reference path).
        self.use_kernels = True
        self._lateral_code = _sk.LATERAL_CODES.get(lateral, -1)
        self._shape_n = (self._n_joints,)
        self._params = np.zeros(_sk.N_PARAMS)
        self._params[_sk.P_STALE_S] = self.stale_s
        self._params[_sk.P_TIMEOUT_S] = self.timeout_s
        self._params[_sk.P_STREAM_TIMEOUT_S] = cfg.stream_timeout_s
        self._params[_sk.P_MTM_MAX_SPEED] = cfg.mtm_max_speed_m_s
        self._params[_sk.P_TRACK_LIMIT_M] = cfg.tracking_error_factor * limits.repeatability_m
        self._mtm_state = np.zeros(5)  # the MTM jump detector's last sample: valid, t_s, p
        self._check_out = np.zeros(2)
        self._joint_lim = np.ascontiguousarray(np.stack([np.asarray(limits.q_lower, float).ravel(),
                                                         np.asarray(limits.q_upper, float).ravel(),
                                                         np.asarray(limits.qd_max, float).ravel()])) \
            if len(self._q_upper_l) == len(self._qd_max_l) == self._n_joints else None

    @property
    def _mtm_prev(self) -> tuple[float, Vec] | None:
        """The MTM jump detector's last sample ``(t_s, p)`` or ``None`` (held in ``_mtm_state``)."""
        st = self._mtm_state
        return (float(st[_sk.S_T]), st[_sk.S_P:].copy()) if st[_sk.S_VALID] != 0.0 else None

    @_mtm_prev.setter
    def _mtm_prev(self, value: tuple[float, Vec] | None) -> None:
        st = self._mtm_state
        if value is None:
            st[:] = 0.0
        else:
            st[_sk.S_VALID], st[_sk.S_T] = 1.0, float(value[0])
            st[_sk.S_P:] = np.asarray(value[1], dtype=float).reshape(3)

    # ------------------------------------------------------------------ events

    def _event(self, t_s: float, kind: str, **details: Any) -> None:
        if self.on_event is not None:
            self.on_event(t_s, kind, **details)

    def _set_state(self, t_s: float, new: str, cause: str) -> None:
        if new == self.state:
            return
        rec = {"t_s": round(float(t_s), 6), "from": self.state, "to": new, "cause": cause}
        self.transitions.append(rec)
        self._event(t_s, "safety_state", **{k: v for k, v in rec.items() if k != "t_s"})
        self.state, self.state_cause = new, cause

    def frame_acquired(self, frame: np.ndarray, index: int) -> float:
        """Compute a frame's statistics as the pipeline takes it and keep them for its arrival.

        :meth:`frame_statistics` and :meth:`frame_taken` in one call. Returns the sum of the
        pixels (float64; the recorder's mean intensity is it over the pixel count).
        """
        frame_sum, flags = self.frame_statistics(frame)
        self.frame_taken(frame, index, frame_sum, flags)
        return frame_sum

    def frame_statistics(self, frame: np.ndarray) -> tuple[float, tuple[bool, bool]]:
        """A frame's sum and its ``(blank, saturated)`` flags, as :meth:`pre_step` decides them on arrival.

        Computed while the frame is still in the cache, in one pass
        (:func:`~pcle_cli.control.safety_kernels.frame_statistics`) for a float32 frame. It reads
        only the monitor's configuration, so the frame pipeline's worker thread may call it
        while the loop steps the monitor (issue 15).
        """
        stats = None
        if type(frame) is np.ndarray and frame.dtype == np.float32 and frame.flags.c_contiguous and frame.size > 0:
            stats = np.zeros(4)
            rows = frame.reshape(-1, frame.shape[-1]) if frame.ndim >= 2 else frame.reshape(1, -1)
            # the level as NumPy compares it with float32 pixels (a Python float is cast to float32)
            _sk.frame_statistics(rows, self._saturated_level_f32, stats)
            frame_sum = float(stats[0])
        else:
            frame_sum = _frame_sum(frame)
        flags = frame_flags(frame, self.cfg, frame_sum, stats) if self.image_guards else (False, False)
        return frame_sum, flags

    def frame_taken(self, frame: np.ndarray, index: int, frame_sum: float, flags: tuple[bool, bool]) -> None:
        """Keep a taken frame's :meth:`frame_statistics` for :meth:`pre_step`, which uses them for this
        frame object with this index when it arrives and computes them itself for any other."""
        acquired = self._acquired
        acquired[index] = (frame, frame_sum, flags)
        if len(acquired) > 64:  # frames that never arrive (a stalled pipeline): keep the newest
            for k in sorted(acquired)[:-64]:
                del acquired[k]

    def _acquired_stats(self, frame: np.ndarray, index: int) -> tuple[float, tuple[bool, bool]] | None:
        """``(sum, flags)`` of :meth:`frame_taken` for this frame object, dropping older entries."""
        acquired = self._acquired
        got = acquired.get(index)
        if got is None or got[0] is not frame:
            return None
        for k in [k for k in acquired if k <= index]:
            del acquired[k]
        return got[1], got[2]

    def enable(self, t_s: float) -> None:
        """DISABLED -> ENABLED (the operator's "power on")."""
        if self.state == "DISABLED":
            self._enabled_t_s = float(t_s)
            self._set_state(t_s, "ENABLED", "enabled")

    def fault(self, t_s: float, cause: str, **details: Any) -> None:
        """Latch FAULT (zero velocity from now on)."""
        if self.state != "FAULT":
            self._event(t_s, "safety_fault", cause=cause, **details)
        self._pending.add(cause)
        self._set_state(t_s, "FAULT", cause)

    # ------------------------------------------------------------------ inputs

    def pre_step(self, obs: Observation, q_commanded: Vec | None = None) -> Observation | None:
        """Check one tick's inputs; return what the framework may see, or ``None`` (do not step it).

        ``q_commanded`` is the joint target sent last tick (default: the monitor's own), for
        the blocked-joint check. The checks' arithmetic is one kernel
        (:func:`~pcle_cli.control.safety_kernels.input_checks`) for observations of the usual
        types; others go through the same checks in Python.
        """
        q_cmd = self._q_cmd if q_commanded is None else np.asarray(q_commanded, dtype=float)
        q, qd, tip_p, tip_R, wrench = obs.q, obs.qd, obs.tip_p, obs.tip_R, obs.wrench_ee
        mtm_p, mtm_R, mtm_v, tip_f = obs.mtm_p, obs.mtm_R, obs.mtm_v, obs.tip_force_n
        n_shape = self._shape_n
        if not (self.use_kernels and self._lateral_code >= 0
                and type(q) is _ND and q.dtype is _F64 and q.shape == n_shape
                and type(qd) is _ND and qd.dtype is _F64 and qd.ndim == 1
                and type(tip_p) is _ND and tip_p.dtype is _F64 and tip_p.ndim == 1
                and type(tip_R) is _ND and tip_R.dtype is _F64 and tip_R.ndim == 2
                and type(wrench) is _ND and wrench.dtype is _F64 and wrench.ndim == 1
                and (mtm_p is None or (type(mtm_p) is _ND and mtm_p.dtype is _F64 and mtm_p.shape == (3,)))
                and (mtm_R is None or (type(mtm_R) is _ND and mtm_R.dtype is _F64 and mtm_R.ndim == 2))
                and (mtm_v is None or (type(mtm_v) is _ND and mtm_v.dtype is _F64 and mtm_v.ndim == 1))
                and (tip_f is None or (type(tip_f) is _ND and tip_f.dtype is _F64 and tip_f.ndim == 1))
                and (q_cmd is None or q_cmd.shape == n_shape)):
            return self._pre_step_python(obs, q_commanded)
        t = float(obs.t_s)
        self._pending = pending = set()
        self._rejected = False
        self._accepted_obs = None
        frame = obs.frame
        if frame is None:
            frame_sum = None
        elif frame is self._sum_frame and obs.frame_index == self._sum_frame_index:
            frame_sum = self._frame_sum  # the same frame object as last tick: its sum is known
        else:
            frame_sum = self._new_frame_sum(frame, obs.frame_index)
        track = q_cmd is not None and self.state != "FAULT"
        out = self._check_out
        try:
            flags = _sk.input_checks(
                t, q, qd, tip_p, tip_R, wrench, float(obs.wrench_t_s), _EMPTY if mtm_p is None else mtm_p,
                _EMPTY if mtm_R is None else mtm_R, _EMPTY if mtm_v is None else mtm_v, float(obs.mtm_t_s),
                float(obs.frame_t_s), float(obs.frame_cr), 0.0 if frame_sum is None else frame_sum,
                _EMPTY if tip_f is None else tip_f, q_cmd if track else _EMPTY, self._joint_scale, self._params,
                self._lateral_code, track, int(obs.frame_index), self._enabled_t_s, self._mtm_state, out)
        except (TypeError, ValueError):  # scalars of unusual types (complex, None, ...): the Python path
            return self._pre_step_python(obs, q_commanded)
        if flags & _sk.NONFINITE:
            return self._reject_nonfinite(t, obs)
        self._accepted_obs = obs
        if self._lateral_code == 0:  # hand
            return obs
        if flags & _sk.TRACKING:
            limit_m = self.cfg.tracking_error_factor * self.limits.repeatability_m
            self.fault(t, "joint-block", joint=int(out[_sk.O_ERR_JOINT]),
                       tracking_error_um=round(float(out[_sk.O_ERR_MAX]) * 1e6, 3), limit_um=round(limit_m * 1e6, 3))
        if flags & _sk.FRAME_STALE:
            pending.add("frame-stale")
        timeout = bool(flags & _sk.FRAME_TIMEOUT)
        if timeout:
            pending.add("frame-timeout")
        if flags & _sk.FORCE_STALE:
            pending.add("force-stale")
        if flags & _sk.MTM_STALE:
            pending.add("mtm-stale")
        jump = bool(flags & _sk.MTM_JUMP)
        if jump:
            pending.add("mtm-jump")
        return self._pre_step_rest(t, obs, frame_sum, timeout, jump)

    def _reject_nonfinite(self, t: float, obs: Observation) -> None:
        """Reject this tick's inputs for a non-finite value (the event names the fields, once per episode)."""
        self._pending.add("nonfinite-input")
        self._rejected = True
        bad = [f.name for f in dataclasses.fields(obs) if _has_nonfinite(getattr(obs, f.name))]
        if "nonfinite-input" not in self.causes:
            self._event(t, "input_rejected", fields=bad)
        return None

    def _new_frame_sum(self, frame: np.ndarray, index: int) -> float:
        """The sum of a frame seen for the first time (from :meth:`frame_taken` when it was given)."""
        pre = self._acquired_stats(frame, index)
        self._pre_flags = None if pre is None else pre[1]
        frame_sum = _frame_sum(frame) if pre is None else pre[0]
        self._sum_frame, self._sum_frame_index, self._frame_sum = frame, index, frame_sum
        return frame_sum

    def _pre_step_python(self, obs: Observation, q_commanded: Vec | None = None) -> Observation | None:
        """:meth:`pre_step` in Python for inputs of any type (the reference of the kernel path)."""
        t = float(obs.t_s)
        self._pending = set()
        self._rejected = False
        self._accepted_obs = None
        if obs.frame is None:
            frame_sum = None
        elif obs.frame is self._sum_frame and obs.frame_index == self._sum_frame_index:
            frame_sum = self._frame_sum  # the same frame object as last tick: its sum is known
        else:
            frame_sum = self._new_frame_sum(obs.frame, obs.frame_index)
        if not _finite(obs.t_s, obs.q, obs.qd, obs.tip_p, obs.tip_R, obs.wrench_ee, obs.wrench_t_s, obs.mtm_p,
                       obs.mtm_R, obs.mtm_v, obs.mtm_t_s, obs.frame_t_s, obs.frame_cr, frame_sum, obs.tip_force_n):
            return self._reject_nonfinite(t, obs)
        self._accepted_obs = obs
        if self.lateral == "hand":
            return obs
        q_cmd = self._q_cmd if q_commanded is None else np.asarray(q_commanded, dtype=float)
        if q_cmd is not None and self.state != "FAULT":
            err_m = self._tracking_error_m(obs.q, q_cmd)
            limit_m = self.cfg.tracking_error_factor * self.limits.repeatability_m
            err_max_m = max(err_m)
            if err_max_m > limit_m:
                j = err_m.index(err_max_m)  # the first largest, as np.argmax
                self.fault(t, "joint-block", joint=j, tracking_error_um=round(float(err_m[j]) * 1e6, 3),
                           limit_um=round(limit_m * 1e6, 3))
        # before the first frame has come through the pipeline, its age counts from power-on
        frame_t_s = float(obs.frame_t_s) if obs.frame_index >= 0 else self._enabled_t_s
        age = t - frame_t_s
        if age > self.stale_s + 1e-9:
            self._pending.add("frame-stale")
        timeout = age > self.timeout_s + 1e-9
        if timeout:
            self._pending.add("frame-timeout")
        if self.lateral == "admittance" and t - float(obs.wrench_t_s) >= self.cfg.stream_timeout_s - 1e-9:
            self._pending.add("force-stale")
        jump = False
        if self.lateral == "teleop":
            if t - float(obs.mtm_t_s) >= self.cfg.stream_timeout_s - 1e-9:
                self._pending.add("mtm-stale")
            if obs.mtm_p is not None:
                p = np.asarray(obs.mtm_p, dtype=float)
                prev = self._mtm_prev
                if prev is not None and obs.mtm_t_s > prev[0]:
                    d = p - prev[1]
                    # np.linalg.norm of a 1-D vector is sqrt(d . d) (same BLAS dot, same value)
                    speed = math.sqrt(float(d.dot(d))) / (float(obs.mtm_t_s) - prev[0])
                    jump = speed > self.cfg.mtm_max_speed_m_s
                if prev is None or obs.mtm_t_s > prev[0]:
                    self._mtm_prev = (float(obs.mtm_t_s), p.copy())
            if jump:
                self._pending.add("mtm-jump")
        return self._pre_step_rest(t, obs, frame_sum, timeout, jump)

    def _pre_step_rest(self, t: float, obs: Observation, frame_sum: float | None, timeout: bool,
                       jump: bool) -> Observation:
        """The image guards, the tip force and the state transitions of :meth:`pre_step`."""
        if self.image_guards and obs.frame is not None and obs.frame_index != self._frame_key:
            self._frame_key = obs.frame_index
            pre = self._pre_flags if obs.frame is self._sum_frame and obs.frame_index == self._sum_frame_index else None
            self._frame_flags = frame_flags(obs.frame, self.cfg, frame_sum=frame_sum) if pre is None else pre
        if self._frame_flags[0]:
            self._pending.add("blank-frame")
        if self._frame_flags[1]:
            self._pending.add("saturated-frame")
        tip_force = self._tip_force_over(t, obs)

        # State transitions (FAULT is latched).
        if self.state == "ENABLED":
            if timeout:
                self._begin_retract(t, obs)
            elif tip_force:
                self._begin_retract(t, obs, "tip-force")
            elif jump:
                self._set_state(t, "HOLD", "mtm-jump")
                self._hold_ok_since = None
        elif self.state == "HOLD":
            clear = self._pending.isdisjoint(_HOLD_BLOCKERS)
            if not clear:
                self._hold_ok_since = None
            elif self._hold_ok_since is None:
                self._hold_ok_since = t
            if clear and t - self._hold_ok_since >= self.cfg.hold_release_s - 1e-9:
                self._set_state(t, "ENABLED", "inputs-restored")
        if self.lateral == "teleop" and (self.state in ("HOLD", "RETRACT") or "mtm-stale" in self._pending):
            return dataclasses.replace(obs, pedal=True)
        return obs

    def _tracking_error_m(self, q: Any, q_cmd: Vec) -> list[float]:
        """``|q - q_cmd|`` per joint in metres at the tip (tilt and roll times the lever)."""
        q_l = q.tolist() if type(q) is np.ndarray and q.dtype.kind == "f" else None
        if q_l is None or len(q_l) != self._n_joints or q_cmd.shape != (self._n_joints,):
            return (np.abs(q - q_cmd) * self._joint_scale).ravel().tolist()  # general shapes: numpy's broadcasting
        # Python floats: the same IEEE values as numpy's elementwise abs, subtract and multiply.
        return [abs(a - b) * k for a, b, k in zip(q_l, q_cmd.tolist(), self._joint_scale_l)]

    def _tip_force_over(self, t_s: float, obs: Observation) -> bool:
        """With a tip force sensor fitted: is the measured force above ``tip_force_limit_mn``?"""
        f = obs.tip_force_n
        if f is None:
            return False
        fx, fy, fz = np.asarray(f, dtype=float).reshape(3).tolist()
        force_n = math.sqrt(fx * fx + fy * fy + fz * fz)
        if force_n <= self.cfg.tip_force_limit_mn * 1e-3:
            return False
        if "tip-force" not in self.causes:
            self._event(t_s, "tip_force_limit", force_mn=round(force_n * 1e3, 3), limit_mn=self.cfg.tip_force_limit_mn)
        self._pending.add("tip-force")
        return True

    def _begin_retract(self, t_s: float, obs: Observation, cause: str = "frame-timeout") -> None:
        self._retract_from = np.asarray(obs.tip_p, dtype=float).copy()
        self._retract_axis = np.asarray(obs.tip_R, dtype=float)[:, 2].copy()
        self._set_state(t_s, "RETRACT", cause)

    def framework_failed(self, t_s: float, exc: BaseException) -> None:
        """An exception inside a framework step: FAULT, with the trace in the event log."""
        trace = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        self.fault(t_s, "framework-exception", error=f"{type(exc).__name__}: {exc}", trace=trace)

    # ------------------------------------------------------------------ outputs

    def command(self, obs: Observation, xd_des: np.ndarray | None, axial_mode: str = "") -> Vec:
        """The safe tip twist (6,) for this tick from the framework's ``xd_des`` (``None``: not stepped)."""
        t = float(obs.t_s)
        resp: set[str] = set()
        if self.state == "FAULT":
            resp.add("fault")
            return self._finish(t, np.zeros(6), resp)
        if self._rejected:
            resp.add("zero")
            return self._finish(t, np.zeros(6), resp)
        if self.state == "RETRACT":
            assert self._retract_from is not None and self._retract_axis is not None
            a = self._retract_axis
            done_m = float((self._retract_from - obs.tip_p) @ a)
            # Within the robot's repeatability of the distance counts as done (1 um quantisation).
            if done_m >= self.cfg.retract_um * 1e-6 - max(self.limits.repeatability_m, 1e-6):
                self._set_state(t, "HOLD", "retract-done")
                self._hold_ok_since = None
            else:
                xd = np.zeros(6)
                remaining = self.cfg.retract_um * 1e-6 - done_m
                xd[:3] = -a * min(self.cfg.retract_speed_mm_s * 1e-3, remaining / self.dt_s)
                resp.add("retract")
                return self._finish(t, xd, resp)
        if self.state == "HOLD":
            resp.add("hold")
            return self._finish(t, np.zeros(6), resp)
        if xd_des is None:
            resp.add("zero")
            return self._finish(t, np.zeros(6), resp)
        tip_R = obs.tip_R
        if (self.use_kernels and type(xd_des) is _ND and xd_des.dtype is _F64 and xd_des.shape == (6,)
                and type(tip_R) is _ND and tip_R.dtype is _F64 and tip_R.shape == (3, 3)):
            return self._command_kernel(t, xd_des, tip_R, axial_mode, resp)
        xd = np.asarray(xd_des, dtype=float).reshape(-1)
        if xd.size != 6 or not _finite(xd):
            self._pending.add("nonfinite-command")
            resp.add("zero")
            return self._finish(t, np.zeros(6), resp)
        xd = xd.copy()
        a = np.asarray(obs.tip_R, dtype=float)[:, 2]
        v = xd[:3]
        if not self._pending.isdisjoint(_STREAM_STALE):
            v = a * float(a.dot(v))
            xd[3:] = 0.0
            resp.add("stop-lateral")
        if "frame-stale" in self._pending:
            v = v - a * float(a.dot(v))
            resp.add("stop-axial")
        adv = float(a.dot(v))  # ndarray.dot: the same BLAS dot as a @ v
        if adv > 0.0 and axial_mode == "explore":
            self._pending.add("explore-guard")
        if not self._pending.isdisjoint(_NO_ADVANCE):
            resp.add("no-advance")  # armed: any advance is removed
            if adv > 0.0:
                v = v - a * adv
        adv = float(a.dot(v))
        if self.image_guards and adv > self.max_advance_m_s:
            v = v - a * (adv - self.max_advance_m_s)
        xd[:3] = v
        return self._finish(t, xd, resp)

    def _command_kernel(self, t: float, xd_des: Vec, tip_R: Vec, axial_mode: str, resp: set[str]) -> Vec:
        """The guards of :meth:`command` on a (6,) float twist: one kernel."""
        pending = self._pending
        word = 0
        if pending:
            if not pending.isdisjoint(_STREAM_STALE):
                word |= _sk.G_STREAM_STALE
            if "frame-stale" in pending:
                word |= _sk.G_FRAME_STALE
            if not pending.isdisjoint(_NO_ADVANCE):
                word |= _sk.G_NO_ADVANCE
        if axial_mode == "explore":
            word |= _sk.G_EXPLORE
        if self.image_guards:
            word |= _sk.G_IMAGE_GUARDS
        xd = np.empty(6)
        r = _sk.command_guards(xd_des, tip_R, word, self.max_advance_m_s, xd)
        if r:
            if r & _sk.R_NONFINITE:
                pending.add("nonfinite-command")
                resp.add("zero")
                return self._finish(t, np.zeros(6), resp)
            if r & _sk.R_STOP_LATERAL:
                resp.add("stop-lateral")
            if r & _sk.R_STOP_AXIAL:
                resp.add("stop-axial")
            if r & _sk.R_EXPLORE_GUARD:
                pending.add("explore-guard")
            if r & _sk.R_NO_ADVANCE:
                resp.add("no-advance")
        return self._finish(t, xd, resp)

    def joint_velocity(self, obs: Observation, qd: np.ndarray | None, found: bool, status: str = "") -> Vec:
        """The joint velocity to send: QP failures counted, NaN refused, clipped to the limits."""
        q = obs.q
        q_cmd = self._q_cmd
        n_shape = self._shape_n
        if (found and self.use_kernels and self._joint_lim is not None and obs is self._accepted_obs
                and type(qd) is _ND and qd.dtype is _F64 and qd.shape == (5,) == n_shape
                and type(q) is _ND and q.dtype is _F64 and q.shape == n_shape
                and (q_cmd is None or q_cmd.shape == n_shape)):
            # The usual tick in one kernel: a found (5,) solution, the accepted observation's finite q.
            self._qp_failures = 0
            state = self.state
            reset = q_cmd is None or (state == "FAULT" and not self._ref_frozen)
            if reset:
                self._q_cmd = q_cmd = np.empty(5)
                self._ref_frozen = state == "FAULT"
            out = np.empty(5)
            use = state != "FAULT" and state != "HOLD" and not self._rejected
            bad = _sk.joint_limits(qd, use, q, q_cmd, self._joint_lim, self.dt_s, True, reset, True, out)
            resp = set(self.responses) if self.responses else set()
            if bad:
                self._pending.add("nonfinite-command")
                resp.add("zero")
            self._finish(float(obs.t_s), None, resp, final=True)
            return out
        t = float(obs.t_s)
        resp = set(self.responses) if self.responses else set()
        n = self._n_joints
        out_l: list[float] = [0.0] * n
        out: Vec | None = None  # a candidate of another length (then numpy's broadcasting decides)
        cand_ok: Vec | None = None  # the candidate to clip (None: zero)
        if not found:
            self._qp_failures += 1
            self._pending.add("qp-failed")
            resp.add("zero")
            if self._qp_failures == 1 or self._qp_failures == self.cfg.qp_fail_limit:
                self._event(t, "qp_failed", status=status, in_a_row=self._qp_failures)
            if self._qp_failures >= self.cfg.qp_fail_limit:
                self.fault(t, "qp-failed", in_a_row=self._qp_failures)
                resp.add("fault")
        else:
            self._qp_failures = 0
            cand = np.asarray(qd, dtype=float).reshape(-1)
            if cand.size != 5 or not _finite(cand):
                self._pending.add("nonfinite-command")
                resp.add("zero")
            elif self.state not in ("FAULT", "HOLD") and not self._rejected:
                if cand.size == n:
                    cand_ok = cand
                    out_l = cand.tolist()
                else:
                    out = cand
        # The observation pre_step accepted this tick has a finite q already.
        q_ok = obs is self._accepted_obs or _finite(obs.q)
        q = np.asarray(obs.q, dtype=float) if q_ok else None
        if out is not None or (q is not None and q.shape != (n,)) or (
                self._q_cmd is not None and self._q_cmd.shape != (n,)):
            out = self._joint_velocity_array(np.array(out_l) if out is None else out, q)
        elif self.use_kernels and self._joint_lim is not None:
            out = self._joint_velocity_kernel(cand_ok, q)
        else:
            out = self._joint_velocity_floats(out_l, q)
        self._finish(t, None, resp, final=True)
        return out

    def _joint_velocity_kernel(self, cand: Vec | None, q: Vec | None) -> Vec:
        """:meth:`_joint_velocity_floats` in one kernel (``cand`` None: zero velocity)."""
        n = self._n_joints
        reset = q is not None and (self._q_cmd is None or (self.state == "FAULT" and not self._ref_frozen))
        if reset:
            self._q_cmd = np.empty(n)
            self._ref_frozen = self.state == "FAULT"
        q_cmd = self._q_cmd
        out = np.empty(n)
        _sk.joint_limits(_EMPTY if cand is None else cand, cand is not None, _EMPTY if q is None else q, _EMPTY if q_cmd is None else q_cmd, self._joint_lim, self.dt_s,
                         q is not None, reset, q_cmd is not None, out)
        return out

    def _joint_velocity_floats(self, out_l: list[float], q: Vec | None) -> Vec:
        # _joint_velocity_array on Python floats: subtract, divide, multiply and add are the same
        # IEEE operations; np.clip(v, lo, hi) is min(max(v, lo), hi) and np.minimum/np.maximum
        # pick the second operand on ties (signed zeros), as _clip, min0 and max0 do.
        dt = self.dt_s
        ql, qu = self._q_lower_l, self._q_upper_l
        out_l = [_clip(v, -m, m) for v, m in zip(out_l, self._qd_max_l)]
        if q is not None:
            q_l = q.tolist()
            out_l = [_clip(v, _min0((lo - x) / dt), _max0((hi - x) / dt)) for v, x, lo, hi in zip(out_l, q_l, ql, qu)]
            if self._q_cmd is None or (self.state == "FAULT" and not self._ref_frozen):
                self._q_cmd = np.array([_clip(x, lo, hi) for x, lo, hi in zip(q_l, ql, qu)])  # hold where it is
                self._ref_frozen = self.state == "FAULT"
        if self._q_cmd is not None:
            # The setpoint integrates the commanded velocity (see _joint_velocity_array).
            self._q_cmd = np.array([_clip(c + v * dt, lo, hi)
                                    for c, v, lo, hi in zip(self._q_cmd.tolist(), out_l, ql, qu)])
        return np.array(out_l)

    def _joint_velocity_array(self, out: Vec, q: Vec | None) -> Vec:
        """Clip ``out`` to the velocity and position limits and integrate the setpoint (numpy, any shape)."""
        # ndarray.clip: np.clip's ufunc without its dispatch layers (same values)
        out = out.clip(-self.limits.qd_max, self.limits.qd_max)
        if q is not None:
            lo = np.minimum((self.limits.q_lower - q) / self.dt_s, 0.0)
            hi = np.maximum((self.limits.q_upper - q) / self.dt_s, 0.0)
            out = out.clip(lo, hi)
            if self._q_cmd is None or (self.state == "FAULT" and not self._ref_frozen):
                self._q_cmd = q.clip(self.limits.q_lower, self.limits.q_upper)  # hold where it is
                self._ref_frozen = self.state == "FAULT"
        if self._q_cmd is not None:
            # The setpoint integrates the commanded velocity (as a servo_jp stream does): the
            # quantised robot follows it without accumulating rounding, and a jammed joint shows
            # as a growing tracking error.
            self._q_cmd = (self._q_cmd + out * self.dt_s).clip(self.limits.q_lower, self.limits.q_upper)
        return out

    def end_tick(self, obs: Observation) -> None:
        """Close a tick that sends a tip twist and no joint command (a robot with its own joint control).

        The SHER over ROS takes tip velocities and runs its own joint loop, so there is no QP
        and no :meth:`joint_velocity` call; this logs the tick's guard changes as that would.
        """
        self._finish(float(obs.t_s), None, set(self.responses), final=True)

    def joint_target(self) -> Vec | None:
        """The joint position target ``q + qd dt`` of this tick (inside the limits, finite), or ``None``.

        ``None`` when no finite joint reading has been seen yet: then nothing is sent.
        """
        return None if self._q_cmd is None else self._q_cmd.copy()

    def _finish(self, t_s: float, xd: Vec | None, resp: set[str], final: bool | None = None) -> Vec:
        if self.state == "FAULT":
            resp = {"fault"}
        self.responses = frozenset(resp) if resp else _NONE
        if not self._pending and not self.causes and (final or (final is None and self.lateral == "hand")):
            return np.zeros(6) if xd is None else xd  # a quiet tick: no cause on, none off
        # The tick ends in joint_velocity (or in command for the freehand mode, which has no QP).
        if not (self.lateral == "hand" if final is None else final):
            return np.zeros(6) if xd is None else xd
        causes = frozenset(self._pending)
        if causes != self.causes:
            on, off = sorted(causes - self.causes), sorted(self.causes - causes)
            on = [c for c in on if c != "nonfinite-input"] if "nonfinite-input" in self.causes else on
            if on or off:
                self._event(t_s, "safety_guard", on=on, off=off, state=self.state)
        self.causes = causes
        return np.zeros(6) if xd is None else xd

    @property
    def state_code(self) -> int:
        """Index of the state in :data:`SAFETY_STATES` (the trajectory's ``safety_state`` column)."""
        return SAFETY_STATES.index(self.state)


def _min0(v: float) -> float:
    """``np.minimum(v, 0.0)`` of one finite float (a tie gives the second operand, +0.0)."""
    return v if v < 0.0 else 0.0


def _max0(v: float) -> float:
    """``np.maximum(v, 0.0)`` of one finite float (a tie gives the second operand, +0.0)."""
    return v if v > 0.0 else 0.0


def _has_nonfinite(v: Any) -> bool:
    if v is None or isinstance(v, (bool, str)):
        return False
    try:
        return not bool(np.all(np.isfinite(np.asarray(v, dtype=float))))
    except (TypeError, ValueError):
        return True
