"""The simulated operator: one model and one parameter set for every framework (DESIGN §2).

Every control tick the operator turns what it perceives (a delayed, noisy :class:`Percept`)
into a :class:`HandIntent`: the tool-tip velocity it wants, split into a lateral part (path
pursuit) and an axial part (keeping focus by hand), plus its hand tremor. It never asks which
framework it is driving: a hybrid framework's lateral projection simply discards the axial
part, and the input device (``hand.py``) turns the intent into a force, an MTM motion or a
freehand probe pose.

Lateral: pure pursuit of a look-ahead point ``lookahead_mm`` ahead of the tip's progress on
the path, at ``speed_mm_s`` scaled down by a smooth function of perceived sharpness (waiting
for focus when the image is poor, but moving on at ``patience_fraction`` after
``patience_s`` spent slower than that), slowing to the final point. Axial, along the tissue normal the operator
assumes (+z, looking down the microscope): a dark image means too far (advance, -z), a
bright one too close (retract, +z), both judged against the brightness of the sharp images
it has seen; otherwise it climbs perceived sharpness (a model of human blur perception on the
displayed frame, :mod:`.vision`;
its "good" and "poor" levels are learned in :meth:`Operator.familiarise` from its own noisy
looks at practice frames, ``good_jnd_n`` and ``poor_jnd_n`` Weber fractions below the
sharpest it saw): keep the
direction while sharpness rises, reverse when it falls, judging each move only once its
effect can be seen (after the reaction delay), which over-corrects by about
speed x (delay + the time sharpness takes to fall by the margin).

:meth:`Operator.step` is one compiled call per tick (:func:`_step`: microscope noise, delay
line, the tick's arithmetic :func:`_act` and the axial state machine :func:`_axial_kernel`)
after the look at the screen; the axial state lives in one array (``Operator._ax``), which the
Python reference (:meth:`Operator._axial`, ``use_kernels = False``) reads and writes too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pcle_cli.frozen import frozen_instance
from pcle_cli.jit import argument_kinds, entry_point, kernel
from pcle_cli.operator.path import PathTracker, TaskPath, _track
from pcle_cli.operator.perception import (SEE_DRAWS_LOW, SEE_NO_DRAWS, SEE_RING_FULL, SEE_TIME_BACKWARDS, Percept,
                                          Perception, _delayed, _see, _tip_xy)
from pcle_cli.operator.tremor import Tremor
from pcle_cli.profile import OperatorConfig

#: The tissue normal as the operator assumes it from the microscope view (DESIGN §3: ~ +z).
ASSUMED_NORMAL = np.array([0.0, 0.0, 1.0])
_NX, _NY, _NZ = ASSUMED_NORMAL.tolist()  # its components as floats (per-tick axial velocity)
#: Time constant of the operator's running impression of sharpness [s] (~3 frames at 60 Hz).
SHARPNESS_TAU_S = 0.05
#: Fall of perceived sharpness (beyond two standard errors of the window's looks) that makes
#: the operator reverse while hill-climbing, in log visible contrast (assumption: 2 %).
CLIMB_MARGIN = 0.02
#: Time constant of the operator's memory of the in-focus brightness [s].
FOCUS_BRIGHTNESS_TAU_S = 1.0
#: Interval over which the operator averages sharpness before judging a climbing step [s].
COMPARE_S = 0.3
#: Standard normal draws :class:`MotorNoise` takes from its generator at a time.
_MOTOR_NORMAL_BLOCK = 1026


def smoothstep(x: float) -> float:
    """0 below 0, 1 above 1, C1-smooth in between."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class HandIntent:
    """What the operator's hand is trying to do at one tick (base frame).

    Attributes
    ----------
    t_s : float
        Time of the intent.
    v_lateral_m_s, v_axial_m_s : (3,) arrays
        Desired tool-tip velocity: lateral (path pursuit, in the x-y plane) and axial
        (focus keeping, along ``ASSUMED_NORMAL``) [m/s].
    tremor_m, tremor_v_m_s : (3,) arrays
        Tremor-plus-drift displacement of the hand and its velocity [m, m/s].
    pedal : bool
        Activation pedal held (True while the operator works; released when done).
    done : bool
        The operator judges the path complete.
    phase : str
        ``"wait"`` (nothing perceived yet), ``"approach"`` (to the start), ``"track"`` or ``"done"``.
    axial_mode : str
        ``"advance"`` (dark), ``"retract"`` (bright), ``"search"`` (lost focus: in-and-out sweeps),
        ``"climb"`` or ``"idle"``.
    progress_m : float
        The operator's own estimate of its progress along the path [m].
    """

    t_s: float
    v_lateral_m_s: np.ndarray
    v_axial_m_s: np.ndarray
    tremor_m: np.ndarray
    tremor_v_m_s: np.ndarray
    pedal: bool
    done: bool
    phase: str = "track"
    axial_mode: str = "idle"
    progress_m: float = 0.0
    #: The learned intent-to-hand gain at this time (1: the exact inverse of the device).
    hand_gain: float = 1.0
    #: Unit motor noise (3,), dimensionless: the hand scales it by ``motor_noise_fraction`` x
    #: the magnitude of its command (velocity or force), Harris & Wolpert 1998.
    motor_noise: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def velocity_m_s(self) -> np.ndarray:
        """Total intended tool-tip velocity (lateral + axial) [m/s]."""
        return self.v_lateral_m_s + self.v_axial_m_s


def _intent(t_s: float, v_lateral_m_s: np.ndarray, v_axial_m_s: np.ndarray, tremor_m: np.ndarray,
            tremor_v_m_s: np.ndarray, pedal: bool, done: bool, phase: str, axial_mode: str, progress_m: float,
            hand_gain: float, motor_noise: np.ndarray) -> HandIntent:
    """``HandIntent(...)`` with every field given, without the frozen dataclass's per-field setattr.

    The instance is the same (its ``__dict__`` holds the fields, in order); only the loop's
    per-tick construction uses this.
    """
    return frozen_instance(HandIntent, {
        "t_s": t_s, "v_lateral_m_s": v_lateral_m_s, "v_axial_m_s": v_axial_m_s, "tremor_m": tremor_m,
        "tremor_v_m_s": tremor_v_m_s, "pedal": pedal, "done": done, "phase": phase, "axial_mode": axial_mode,
        "progress_m": progress_m, "hand_gain": hand_gain, "motor_noise": motor_noise})


class MotorNoise:
    """Unit 3-axis Ornstein-Uhlenbeck noise (stationary SD 1, correlation time ``tau_s``).

    The generator's standard normals are taken ``_MOTOR_NORMAL_BLOCK`` at a time (the same
    sequence as three draws per update: :class:`~pcle_cli.operator.perception.NormalDraws`);
    the state (x, y, z, time of the last sample, next draw) is one array that the operator's
    tick kernel updates too (:func:`_motor_step`).
    """

    def __init__(self, tau_s: float, rng: np.random.Generator) -> None:
        self.tau_s = float(tau_s)
        self._rng = rng
        x0, x1, x2 = rng.standard_normal(3).tolist()
        self._state = np.array([x0, x1, x2, math.nan, 0.0])
        self._normals = np.zeros(0)
        self._ensure_draws()

    def _ensure_draws(self) -> None:
        """At least the three draws of the next update in ``_normals`` (unused ones first)."""
        i = int(self._state[4])
        if i + 3 > self._normals.shape[0]:
            self._normals = np.concatenate([self._normals[i:], self._rng.standard_normal(_MOTOR_NORMAL_BLOCK)])
            self._state[4] = 0.0

    def sample(self, t_s: float) -> np.ndarray:
        """The noise at ``t_s`` (non-decreasing times; the exact OU update between them)."""
        self._ensure_draws()
        out = np.empty(3)
        _motor_step(float(t_s), self._state, self._normals, self.tau_s, out)
        return out


class Operator:
    """The simulated surgeon.

    Parameters
    ----------
    cfg : OperatorConfig
        The (per-user) operator parameters.
    path : TaskPath
        The task path in the base frame.
    rng : numpy.random.Generator
        Split into the tremor and perception streams.
    tolerance_m : float
        Distance at which a vertex counts as reached (``task.done_tolerance_mm``).
    """

    def __init__(self, cfg: OperatorConfig, path: TaskPath, rng: np.random.Generator, tolerance_m: float = 1e-4) -> None:
        self.cfg = cfg
        self.path = path
        rng_tremor, rng_perception = rng.spawn(2)
        self.tremor = Tremor(cfg, rng_tremor)
        self.perception = Perception(cfg, rng_perception)
        (rng_motor,) = rng.spawn(1)
        self.motor = MotorNoise(cfg.motor_noise_tau_s, rng_motor)
        self.tracker: PathTracker = path.tracker(tolerance_m)
        self.tolerance_m = float(tolerance_m)
        #: The tick kernel's state: running sharpness, start of the current crawl (patience) and
        #: phase (NaN: none yet), updated in place (see _ST_*).
        self._st = np.array([math.nan, math.nan, float(_WAIT)])
        tracker = self.tracker
        #: The tick kernel's parameters, fixed at setup (see _P_*).
        self._prm = np.array([cfg.speed_mm_s, cfg.patience_fraction, cfg.patience_s, cfg.lookahead_mm, self.tolerance_m,
                              cfg.hand_gain_error, cfg.gain_adaptation_tau_s, *path.start_xy_m.tolist(),
                              tracker.window_m, tracker.tolerance_m, path._end_x, path._end_y, path._length,
                              self.motor.tau_s])
        #: :func:`_step`'s compiled entry for this operator's argument types (None: go through
        #: numba's dispatcher on the next tick, which then finds it; see pcle_cli.jit.entry_point).
        self._step_entry: Any = None
        #: The kinds of the arguments it was looked up for (:func:`pcle_cli.jit.argument_kinds`) and that entry.
        self._step_key: tuple[Any, ...] = ()
        self._step_key_entry: Any = None
        # Axial state: one array (see _AX_*; NaN stands for "none"), read and written by the axial
        # kernel (_axial_kernel, inside _step) and by the Python reference (_axial, through the
        # properties below, when use_kernels is False).
        self._t_last: float | None = None
        self._ax = np.array([0.0, -1.0, math.nan, 0.0, 0.0, math.nan, math.nan, 0.0, 0.0, math.nan, math.nan, 0.0,
                             float(cfg.brightness_focus)])
        #: The axial decision's parameters (see _AXP_*).
        self._axp = np.array([cfg.dark_ratio, cfg.bright_ratio, cfg.axial_speed_mm_s, cfg.climb_speed_mm_s,
                              cfg.climb_min_fraction, cfg.search_start_mm, cfg.search_max_mm, cfg.reaction_delay_s,
                              cfg.visual_integration_s, cfg.weber_fraction], dtype=float)
        #: The axial decision in the tick kernel (False: the Python reference, :meth:`_axial`).
        self.use_kernels = True
        #: Its "sharp enough" and "poor" levels of perceived sharpness (learned: familiarise()).
        self.sharp_good, self.sharp_poor = self._levels(self.perception.vision.prior_best)

    # ------------------------------------------------------------------ loop helpers

    def see(self, t_s: float, frame: np.ndarray | None, frame_t_s: float, frame_cr: float, tip_p_m: np.ndarray) -> None:
        """Look at the screen and the microscope (see :meth:`Perception.see`)."""
        self.perception.see(t_s, frame, frame_t_s, frame_cr, tip_p_m)

    def step(self, t_s: float, frame: np.ndarray | None, frame_t_s: float, frame_cr: float, tip_p_m: np.ndarray) -> HandIntent:
        """:meth:`see` then :meth:`act` on the delayed percept.

        One kernel call (:func:`_step`: the perception kernels, then :func:`_act`) after the
        look at the screen; the same result as the two calls, without the percept object.
        """
        del frame_cr  # the operator judges the image, not the controller's score (DESIGN §2)
        per = self.perception
        t_s = float(t_s)
        per._see_and_look(t_s, frame, frame_t_s)
        if type(tip_p_m) is np.ndarray and tip_p_m.ndim == 1 and tip_p_m.dtype == np.float64:
            tx, ty = tip_p_m.tolist()[:2]  # the common case, without the conversions
        else:
            tx, ty = _tip_xy(tip_p_m)
        i_sharp, i_bright, i_has = per._impression
        tremor, motor, tracker, path = self.tremor, self.motor, self.tracker, self.path
        kernels = self.use_kernels
        t_last = self._t_last
        out = np.empty((5, 3))  # lateral velocity, axial velocity (kernels), tremor, its velocity, motor noise
        normal = per._normal
        args = (t_s, math.nan if t_last is None else t_last, tx, ty, i_sharp, i_bright, i_has, per._pos, per._sd_m,
                normal._buf, normal._state, per._ring_t, per._ring_v, per._ring, per._delay_s, self.sharp_good,
                self.sharp_poor, self._st, self._prm, tracker._state, path._segment_table, path._s, tremor._ahead_t,
                tremor._ahead_d, tremor._ahead_v, tremor._tstate, motor._state, motor._normals, out,
                kernels, self._ax, self._axp)
        entry = self._step_entry
        if entry is None:
            has_percept, p_sharp, p_bright, p_has, sharp, gain, phase, flags, mode, progress_m = _step(*args)
            key = argument_kinds(args)
            if key != self._step_key:
                self._step_entry, self._step_key = entry_point(_step, args), key
            else:
                self._step_entry = self._step_key_entry
        else:
            has_percept, p_sharp, p_bright, p_has, sharp, gain, phase, flags, mode, progress_m = entry(*args)
        if flags:
            # Python may replace a buffer below: the next tick checks the arguments' kinds again.
            if self._step_entry is not None:
                self._step_key_entry = self._step_entry
            self._step_entry = None
            if flags & _SEE_FLAGS:
                per._after_see(flags & _SEE_FLAGS, t_s)
            if flags >> _ACT_FLAGS_SHIFT:
                self._after_act(flags >> _ACT_FLAGS_SHIFT, t_s, out)
        if not kernels and t_last is not None and t_s > t_last:
            self._z_m += self._v_ax_cmd * (t_s - t_last)  # the axial command it held since then
        if not has_percept:  # (rows 0 and 1 of out are zeros then)
            self._t_last = t_s
            return _intent(t_s, out[0], out[1], out[2], out[3], True, False, "wait", "idle", 0.0, gain, out[4])
        done = phase == _DONE
        if kernels:
            self._t_last = t_s
            return _intent(t_s, out[0], out[1], out[2], out[3], not done, done, _PHASES[phase],
                           "idle" if done else _AXIAL_MODES[mode], progress_m, gain, out[4])
        v_ax = 0.0 if done else self._axial(t_s, p_bright, p_has, p_sharp, sharp)  # (reads the last tick's time)
        self._t_last = t_s
        self._v_ax_cmd = v_ax
        v_axial = np.array([v_ax * _NX, v_ax * _NY, v_ax * _NZ])
        return _intent(t_s, out[0], v_axial, out[2], out[3], not done, done, _PHASES[phase],
                       "idle" if done else self._mode, progress_m, gain, out[4])

    def _levels(self, best: float) -> tuple[float, float]:
        cfg = self.cfg
        return best - cfg.good_jnd_n * cfg.weber_fraction, best - cfg.poor_jnd_n * cfg.weber_fraction

    def familiarise(self, practice_frames: Sequence[np.ndarray]) -> None:
        """Learn what "sharp" looks like (the paper's ~10 min familiarisation, §V).

        The operator takes ``practice_looks_n`` noisy looks at each practice frame and averages
        them (the loop shows frames taken over the working range, ``practice_clearances_um``).
        The sharpest-looking one sets
        its levels, ``sharp_good = best - good_jnd_n w`` and ``sharp_poor = best - poor_jnd_n w``
        (``w`` its Weber fraction), and its perceived brightness the in-focus brightness
        reference. Nothing but its own percepts enters: no score, no threshold, no render
        chosen by the focus distance. Without familiarisation the priors are used.
        """
        n = self.cfg.practice_looks_n
        looks = []
        for frame in practice_frames:
            seen = self.perception.looks(frame, n)  # the values of n calls of look(frame)
            looks.append((sum(s for s, _ in seen) / n, sum(b for _, b in seen) / n))
        if not looks:
            return
        best_sharp, best_bright = max(looks, key=lambda sb: sb[0])
        self.sharp_good, self.sharp_poor = self._levels(best_sharp)
        self.focus_brightness = max(best_bright, 1e-3)

    @property
    def done(self) -> bool:
        return self._st[_ST_PHASE] == _DONE

    @property
    def phase(self) -> str:
        """``"wait"`` (nothing perceived yet), ``"approach"`` (to the start), ``"track"`` or ``"done"``."""
        return _PHASES[int(self._st[_ST_PHASE])]

    @phase.setter
    def phase(self, value: str) -> None:
        self._st[_ST_PHASE] = _PHASES.index(value)

    # The axial state as the Python reference (_axial and its helpers) reads and writes it: views
    # of the slots of self._ax (more below the class), the mode by name, the window's count as an int.

    @property
    def _mode(self) -> str:
        return _AXIAL_MODES[int(self._ax[_AX_MODE])]

    @_mode.setter
    def _mode(self, value: str) -> None:
        self._ax[_AX_MODE] = _AXIAL_MODES.index(value)

    @property
    def _acc_n(self) -> int:
        return int(self._ax[_AX_ACC_N])

    @_acc_n.setter
    def _acc_n(self, value: int) -> None:
        self._ax[_AX_ACC_N] = value

    @property
    def focus_brightness(self) -> float:
        """The operator's impression of how bright an in-focus image is (starts at the prior)."""
        return float(self._ax[_AX_FOCUS_BRIGHTNESS])

    @focus_brightness.setter
    def focus_brightness(self, value: float) -> None:
        self._ax[_AX_FOCUS_BRIGHTNESS] = value

    # ------------------------------------------------------------------ the decision

    def act(self, t_s: float, percept: Percept | None) -> HandIntent:
        """The hand's intent at ``t_s`` given the (already delayed) percept.

        The per-tick arithmetic (tremor sample, gain, motor noise, running sharpness, speed with
        patience, approach and path pursuit) is one kernel call, :func:`_act`; the axial
        decision (a state machine) another, :func:`_axial_kernel` (:meth:`_axial` in Python
        with ``use_kernels = False``, the reference it is tested against).
        """
        tremor, motor, tracker = self.tremor, self.motor, self.tracker
        t_last = self._t_last
        if t_last is not None and t_s > t_last:
            self._z_m += self._v_ax_cmd * (t_s - t_last)  # the axial command it held since then
        out = np.empty((5, 3))  # lateral velocity, (unused), tremor, its velocity, motor noise
        path = self.path
        if percept is None:
            _, gain, _, flags = _act(t_s, math.nan if t_last is None else t_last, False, 0.0, 0.0, 0.0, self.sharp_good,
                                     self.sharp_poor, self._st, self._prm, tracker._state, path._segment_table,
                                     path._s, tremor._ahead_t, tremor._ahead_d, tremor._ahead_v, tremor._tstate,
                                     motor._state, motor._normals, out)
            if flags:
                self._after_act(flags, t_s, out)
            self._t_last = t_s
            return _intent(t_s, np.zeros(3), np.zeros(3), out[2], out[3], True, False, "wait", "idle", 0.0, gain,
                           out[4])
        px, py = percept.tip_xy_m.tolist()
        sharp, gain, phase, flags = _act(t_s, math.nan if t_last is None else t_last, True, percept.sharpness, px, py,
                                         self.sharp_good, self.sharp_poor, self._st, self._prm, tracker._state,
                                         path._segment_table, path._s, tremor._ahead_t, tremor._ahead_d,
                                         tremor._ahead_v, tremor._tstate, motor._state, motor._normals, out)
        if flags:
            self._after_act(flags, t_s, out)
        done = phase == _DONE
        if done:
            v_ax = 0.0
        elif self.use_kernels:
            v_ax = _axial_kernel(t_s, math.nan if t_last is None else t_last, percept.brightness, percept.has_image,
                                 percept.sharpness, sharp, self.sharp_good, self.sharp_poor, self._ax, self._axp)
        else:
            v_ax = self._axial(t_s, percept.brightness, percept.has_image, percept.sharpness, sharp)
        self._v_ax_cmd = v_ax
        self._t_last = t_s
        # v_ax * ASSUMED_NORMAL, component by component.
        v_axial = np.array([v_ax * _NX, v_ax * _NY, v_ax * _NZ])
        return _intent(t_s, out[0], v_axial, out[2], out[3], not done, done, _PHASES[phase],
                       "idle" if done else self._mode, tracker.s_m, gain, out[4])

    def _after_act(self, flags: int, t_s: float, out: np.ndarray) -> None:
        """What the tick kernel left to Python: a tremor sample off its look-ahead, new motor draws."""
        if flags & _TREMOR_MISSED:
            row = self.tremor._row(float(t_s))
            out[2] = self.tremor._ahead_d[row]
            out[3] = self.tremor._ahead_v[row]
        if flags & _MOTOR_DRAWS_LOW:
            self.motor._ensure_draws()

    def speed_factor(self, t_s: float, sharpness: float) -> float:
        """Fraction of ``speed_mm_s`` used at this perceived sharpness (with patience)."""
        return _speed_factor(float(t_s), float(sharpness), self.sharp_poor, self.sharp_good, self._st, self._prm)

    def _axial(self, t_s: float, brightness: float, has_image: bool, sharpness: float, sharp: float) -> float:
        """Signed axial speed along ``ASSUMED_NORMAL`` [m/s] (positive: retract).

        ``brightness``, ``has_image`` and ``sharpness`` are the percept's, ``sharp`` the running
        impression of sharpness.
        """
        cfg = self.cfg
        bright = brightness if has_image else 0.0
        if sharp >= self.sharp_good and has_image:
            self._z_sharp_m = self._z_m  # where its hand was when the image looked sharp
            # Remember how bright a sharp image looks (a running impression, ~1 s).
            a = 1.0 - math.exp(-max(t_s - (self._t_last or t_s), 0.0) / FOCUS_BRIGHTNESS_TAU_S)
            self.focus_brightness += a * (bright - self.focus_brightness)
        if sharp < self.sharp_good:
            dark = bright < cfg.dark_ratio * self.focus_brightness
            glare = bright > cfg.bright_ratio * self.focus_brightness
            if (dark or glare) and self._search_ref_m is not None and sharp < self.sharp_poor:
                # A search under way: a dark image ends an outward sweep, a bright one an inward one.
                self._mode, self._dir = ("advance", -1.0) if dark else ("retract", 1.0)
                return self._dir * cfg.axial_speed_mm_s * 1e-3
            if dark:
                return self._move("advance", -1.0, cfg.axial_speed_mm_s)
            if glare:
                return self._move("retract", 1.0, cfg.axial_speed_mm_s)
            if sharp < self.sharp_poor:
                return self._search(t_s, bright)
        self._search_reset()
        self._climb(t_s, sharpness)
        fine = smoothstep((sharp - self.sharp_poor) / (self.sharp_good - self.sharp_poor))
        speed = cfg.climb_speed_mm_s * 1e-3 * (1.0 - (1.0 - cfg.climb_min_fraction) * fine)
        return self._dir * speed

    def _move(self, mode: str, direction: float, speed_mm_s: float) -> float:
        self._mode, self._dir = mode, direction
        self._reset_climb()
        self._search_reset()  # a clear cue of where the tissue is: a search starts afresh after it
        return direction * speed_mm_s * 1e-3

    def _search(self, t_s: float, bright: float) -> float:
        """Sweep in and out for a lost focus, at the axial speed, around where it was last sharp.

        The operator knows how far it has moved its hand along the normal (its own commanded
        motion, ``_z_m``; not where the tissue is) and remembers where the image last looked
        sharp. It sweeps between ``search_max_mm`` above that height (backing off is safe) and
        ``search_start_mm`` below it, and each time it reaches the lower end without finding
        the focus it goes ``search_start_mm`` deeper next time, down to ``search_max_mm`` below
        (cautious deepening: advancing blind risks touching the retina). On the first approach,
        before any image has looked sharp, the reference is where the search began and the
        deepening has no floor. The first sweep goes the way the brightness suggests (dimmer
        than an in-focus image: back-focus, advance; brighter: retract); a dark image ends an
        outward sweep and a bright one an inward sweep (:meth:`_axial`). The image's brightness
        varies with the tissue, so it is only a cue; the search ends when the image looks at
        least "poor" (then :meth:`_climb` takes over).
        """
        cfg = self.cfg
        if self._search_ref_m is None:  # a new search
            self._mode = "search"
            self._reset_climb()
            self._dir = -1.0 if bright < self.focus_brightness else 1.0
            self._search_ref_m = self._z_sharp_m if self._z_sharp_m is not None else self._z_m
            self._search_depth_m = cfg.search_start_mm * 1e-3
        elif self._mode != "search":  # back from a dark or bright image's end of a sweep
            self._mode = "search"
        # Deepest excursion: search_max_mm below where it was last sharp; on the first approach
        # (never sharp yet) it deepens until the image appears or looks bright.
        deepest_m = cfg.search_max_mm * 1e-3 if self._z_sharp_m is not None else math.inf
        ref = self._search_ref_m
        if self._z_m <= ref - self._search_depth_m and self._dir < 0:
            self._dir = 1.0
            self._search_depth_m = min(self._search_depth_m + cfg.search_start_mm * 1e-3, deepest_m)
        elif self._z_m >= ref + cfg.search_max_mm * 1e-3 and self._dir > 0:
            self._dir = -1.0
        return self._dir * cfg.axial_speed_mm_s * 1e-3

    def _search_reset(self) -> None:
        """The image looks at least "poor" again: the search is over."""
        self._search_ref_m = None

    def _reset_climb(self) -> None:
        self._best = None
        self._acc_sum, self._acc_n = 0.0, 0
        self._t_window = None
        self._t_turn = None

    def _climb(self, t_s: float, sharpness: float) -> None:
        """Hill-climbing on perceived sharpness, judged over ``COMPARE_S`` windows.

        The mean sharpness of each window is compared with the best window mean since the
        last reversal; a clear fall reverses the direction. Windows that still show the
        motion before a reversal (within the reaction delay) are not judged.
        """
        cfg = self.cfg
        if self._mode != "climb":
            self._mode = "climb"
            self._reset_climb()
        if self._t_window is None:
            self._t_window = t_s
        self._acc_sum += sharpness
        self._acc_n += 1
        if t_s - self._t_window < COMPARE_S:
            return
        mean = self._acc_sum / self._acc_n
        self._acc_sum, self._acc_n, self._t_window = 0.0, 0, t_s
        if self._t_turn is not None:
            if t_s - self._t_turn < cfg.reaction_delay_s + COMPARE_S:
                return
            self._t_turn = None
        if self._best is None:
            self._best = mean
            return
        looks_n = max(1.0, COMPARE_S / cfg.visual_integration_s)  # independent looks per window
        margin = CLIMB_MARGIN + 2.0 * cfg.weber_fraction / math.sqrt(looks_n)
        if mean < self._best - margin:
            self._dir = -self._dir
            self._t_turn = t_s
            self._best = None
        else:
            self._best = max(self._best, mean)


# ---------------------------------------------------------------------- the axial decision's kernel

#: Axial modes (the kernel's codes are their indices).
_AXIAL_MODES = ("idle", "advance", "retract", "search", "climb")
_IDLE, _ADVANCE, _RETRACT, _SEARCH, _CLIMB = range(5)
#: Slots of Operator._ax: mode, direction (-1 advance, towards the tissue; +1 retract), the best
#: window mean since the last reversal, the current window's sum, count and start, the last
#: reversal's time, its own commanded axial hand motion since the start [m] (+: retract) and the
#: command it holds [m/s], the height where the image last looked sharp, the lost-focus search's
#: reference and depth [m], the in-focus brightness impression. NaN: none.
(_AX_MODE, _AX_DIR, _AX_BEST, _AX_ACC_SUM, _AX_ACC_N, _AX_T_WINDOW, _AX_T_TURN, _AX_Z_M, _AX_V_AX_CMD, _AX_Z_SHARP_M,
 _AX_SEARCH_REF_M, _AX_SEARCH_DEPTH_M, _AX_FOCUS_BRIGHTNESS) = range(13)
#: Slots of Operator._axp (OperatorConfig fields of the same names).
(_AXP_DARK_RATIO, _AXP_BRIGHT_RATIO, _AXP_AXIAL_SPEED_MM_S, _AXP_CLIMB_SPEED_MM_S, _AXP_CLIMB_MIN_FRACTION,
 _AXP_SEARCH_START_MM, _AXP_SEARCH_MAX_MM, _AXP_REACTION_DELAY_S, _AXP_VISUAL_INTEGRATION_S,
 _AXP_WEBER_FRACTION) = range(10)


def _slot(index: int, none_as_nan: bool = False) -> property:
    """A property over slot ``index`` of Operator._ax (a float; with ``none_as_nan`` NaN reads and writes as None)."""
    def get(self: Operator) -> float | None:
        v = float(self._ax[index])
        return None if none_as_nan and v != v else v

    def put(self: Operator, value: float | None) -> None:
        self._ax[index] = math.nan if value is None else value

    return property(get, put)


Operator._dir = _slot(_AX_DIR)  # type: ignore[attr-defined]
Operator._best = _slot(_AX_BEST, True)  # type: ignore[attr-defined]
Operator._acc_sum = _slot(_AX_ACC_SUM)  # type: ignore[attr-defined]
Operator._t_window = _slot(_AX_T_WINDOW, True)  # type: ignore[attr-defined]
Operator._t_turn = _slot(_AX_T_TURN, True)  # type: ignore[attr-defined]
Operator._z_m = _slot(_AX_Z_M)  # type: ignore[attr-defined]
Operator._v_ax_cmd = _slot(_AX_V_AX_CMD)  # type: ignore[attr-defined]
Operator._z_sharp_m = _slot(_AX_Z_SHARP_M, True)  # type: ignore[attr-defined]
Operator._search_ref_m = _slot(_AX_SEARCH_REF_M, True)  # type: ignore[attr-defined]
Operator._search_depth_m = _slot(_AX_SEARCH_DEPTH_M)  # type: ignore[attr-defined]


@kernel
def _reset_climb_k(ax: np.ndarray) -> None:
    """:meth:`Operator._reset_climb` on the state array."""
    ax[_AX_BEST] = math.nan
    ax[_AX_ACC_SUM] = 0.0
    ax[_AX_ACC_N] = 0.0
    ax[_AX_T_WINDOW] = math.nan
    ax[_AX_T_TURN] = math.nan


@kernel
def _axial_kernel(t_s: float, t_last: float, brightness: float, has_image: bool, sharpness: float, sharp: float,
                  sharp_good: float, sharp_poor: float, ax: np.ndarray, axp: np.ndarray) -> float:
    """:meth:`Operator._axial` (with ``_move``, ``_search``, ``_climb``) on the state array ``ax``.

    The same decisions and arithmetic in the same order; ``t_last`` NaN for none (and, as the
    reference's ``t_last or t_s``, a last time of 0.0 counts as none). Python's ``min``/``max``
    are written out with its tie rule (the first argument unless the second is beyond it).
    """
    bright = brightness if has_image else 0.0
    if sharp >= sharp_good and has_image:
        ax[_AX_Z_SHARP_M] = ax[_AX_Z_M]  # where its hand was when the image looked sharp
        tl = t_last if (t_last == t_last and t_last != 0.0) else t_s
        dt = t_s - tl
        if 0.0 > dt:
            dt = 0.0
        a = 1.0 - math.exp(-dt / FOCUS_BRIGHTNESS_TAU_S)
        ax[_AX_FOCUS_BRIGHTNESS] += a * (bright - ax[_AX_FOCUS_BRIGHTNESS])
    if sharp < sharp_good:
        focus = ax[_AX_FOCUS_BRIGHTNESS]
        dark = bright < axp[_AXP_DARK_RATIO] * focus
        glare = bright > axp[_AXP_BRIGHT_RATIO] * focus
        searching = ax[_AX_SEARCH_REF_M] == ax[_AX_SEARCH_REF_M]
        if (dark or glare) and searching and sharp < sharp_poor:
            if dark:
                ax[_AX_MODE], ax[_AX_DIR] = _ADVANCE, -1.0
            else:
                ax[_AX_MODE], ax[_AX_DIR] = _RETRACT, 1.0
            return ax[_AX_DIR] * axp[_AXP_AXIAL_SPEED_MM_S] * 1e-3
        if dark or glare:  # _move
            direction = -1.0 if dark else 1.0
            ax[_AX_MODE] = _ADVANCE if dark else _RETRACT
            ax[_AX_DIR] = direction
            _reset_climb_k(ax)
            ax[_AX_SEARCH_REF_M] = math.nan
            return direction * axp[_AXP_AXIAL_SPEED_MM_S] * 1e-3
        if sharp < sharp_poor:  # _search
            if not searching:
                ax[_AX_MODE] = _SEARCH
                _reset_climb_k(ax)
                ax[_AX_DIR] = -1.0 if bright < ax[_AX_FOCUS_BRIGHTNESS] else 1.0
                z_sharp = ax[_AX_Z_SHARP_M]
                ax[_AX_SEARCH_REF_M] = z_sharp if z_sharp == z_sharp else ax[_AX_Z_M]
                ax[_AX_SEARCH_DEPTH_M] = axp[_AXP_SEARCH_START_MM] * 1e-3
            elif ax[_AX_MODE] != _SEARCH:
                ax[_AX_MODE] = _SEARCH
            deepest_m = axp[_AXP_SEARCH_MAX_MM] * 1e-3 if ax[_AX_Z_SHARP_M] == ax[_AX_Z_SHARP_M] else math.inf
            ref = ax[_AX_SEARCH_REF_M]
            z = ax[_AX_Z_M]
            if z <= ref - ax[_AX_SEARCH_DEPTH_M] and ax[_AX_DIR] < 0:
                ax[_AX_DIR] = 1.0
                depth = ax[_AX_SEARCH_DEPTH_M] + axp[_AXP_SEARCH_START_MM] * 1e-3
                ax[_AX_SEARCH_DEPTH_M] = deepest_m if deepest_m < depth else depth
            elif z >= ref + axp[_AXP_SEARCH_MAX_MM] * 1e-3 and ax[_AX_DIR] > 0:
                ax[_AX_DIR] = -1.0
            return ax[_AX_DIR] * axp[_AXP_AXIAL_SPEED_MM_S] * 1e-3
    ax[_AX_SEARCH_REF_M] = math.nan  # _search_reset
    # _climb
    judged = True
    mean = 0.0
    if ax[_AX_MODE] != _CLIMB:
        ax[_AX_MODE] = _CLIMB
        _reset_climb_k(ax)
    if ax[_AX_T_WINDOW] != ax[_AX_T_WINDOW]:
        ax[_AX_T_WINDOW] = t_s
    ax[_AX_ACC_SUM] += sharpness
    ax[_AX_ACC_N] += 1.0
    if t_s - ax[_AX_T_WINDOW] < COMPARE_S:
        judged = False
    if judged:
        mean = ax[_AX_ACC_SUM] / ax[_AX_ACC_N]
        ax[_AX_ACC_SUM], ax[_AX_ACC_N], ax[_AX_T_WINDOW] = 0.0, 0.0, t_s
        if ax[_AX_T_TURN] == ax[_AX_T_TURN]:
            if t_s - ax[_AX_T_TURN] < axp[_AXP_REACTION_DELAY_S] + COMPARE_S:
                judged = False
            else:
                ax[_AX_T_TURN] = math.nan
    if judged:
        if ax[_AX_BEST] != ax[_AX_BEST]:
            ax[_AX_BEST] = mean
        else:
            looks_n = COMPARE_S / axp[_AXP_VISUAL_INTEGRATION_S]  # independent looks per window
            if not looks_n > 1.0:
                looks_n = 1.0
            margin = CLIMB_MARGIN + 2.0 * axp[_AXP_WEBER_FRACTION] / math.sqrt(looks_n)
            if mean < ax[_AX_BEST] - margin:
                ax[_AX_DIR] = -ax[_AX_DIR]
                ax[_AX_T_TURN] = t_s
                ax[_AX_BEST] = math.nan
            elif mean > ax[_AX_BEST]:
                ax[_AX_BEST] = mean
    x = (sharp - sharp_poor) / (sharp_good - sharp_poor)
    if 0.0 > x:
        x = 0.0
    if x > 1.0:
        x = 1.0
    fine = x * x * (3.0 - 2.0 * x)
    speed = axp[_AXP_CLIMB_SPEED_MM_S] * 1e-3 * (1.0 - (1.0 - axp[_AXP_CLIMB_MIN_FRACTION]) * fine)
    return ax[_AX_DIR] * speed


# ---------------------------------------------------------------------- the tick kernel

#: Phases (the kernel's codes are their indices).
_PHASES = ("wait", "approach", "track", "done")
_WAIT, _APPROACH, _TRACK, _DONE = range(4)
#: Slots of Operator._st: running sharpness, start of the current crawl (NaN: none), phase.
_ST_SHARP, _ST_POOR_SINCE, _ST_PHASE = range(3)
#: Slots of Operator._prm.
(_P_SPEED_MM_S, _P_PATIENCE_FRACTION, _P_PATIENCE_S, _P_LOOKAHEAD_MM, _P_TOLERANCE_M, _P_GAIN_ERROR, _P_GAIN_TAU_S,
 _P_START_X, _P_START_Y, _P_WINDOW_M, _P_TRACK_TOLERANCE_M, _P_END_X, _P_END_Y, _P_LENGTH_M, _P_MOTOR_TAU_S) = range(15)


@kernel
def _motor_step(t_s: float, state: np.ndarray, normals: np.ndarray, tau_s: float, out: np.ndarray) -> None:
    """:class:`MotorNoise`'s exact OU update to ``t_s`` on its state array; the noise into ``out`` (3,)."""
    t_prev = state[3]
    if t_prev == t_prev and t_s > t_prev:
        a = math.exp(-(t_s - t_prev) / tau_s)
        k = math.sqrt(1.0 - a * a)
        i = int(state[4])
        for j in range(3):
            state[j] = a * state[j] + k * normals[i + j]
        state[4] = i + 3
    state[3] = t_s
    for j in range(3):
        out[j] = state[j]


@kernel
def _speed_factor(t_s: float, sharpness: float, sharp_poor: float, sharp_good: float, st: np.ndarray,
                  prm: np.ndarray) -> float:
    """:meth:`Operator.speed_factor`: the smoothstep of sharpness between the levels, with patience."""
    x = min(max((sharpness - sharp_poor) / (sharp_good - sharp_poor), 0.0), 1.0)
    q = x * x * (3.0 - 2.0 * x)
    # Patience: crawling slower than patience_fraction (a poor image, or one that stays barely
    # above the poor level, where the smoothstep is ~0) for patience_s, the operator moves on.
    if q < prm[_P_PATIENCE_FRACTION]:
        if st[_ST_POOR_SINCE] != st[_ST_POOR_SINCE]:
            st[_ST_POOR_SINCE] = t_s
        if t_s - st[_ST_POOR_SINCE] >= prm[_P_PATIENCE_S]:
            q = prm[_P_PATIENCE_FRACTION]
    else:
        st[_ST_POOR_SINCE] = math.nan
    return q


#: Flags of :func:`_act`'s result: the tremor sample is not the next look-ahead row (Python
#: evaluates it, Tremor._row); fewer than three motor-noise draws are left for the next tick.
_TREMOR_MISSED, _MOTOR_DRAWS_LOW = 1, 2


@kernel
def _act(t_s: float, t_last: float, has_percept: bool, p_sharp: float, px: float, py: float, sharp_good: float,
         sharp_poor: float, st: np.ndarray, prm: np.ndarray, track_state: np.ndarray, segments: np.ndarray,
         s: np.ndarray, tremor_t: np.ndarray, tremor_d: np.ndarray, tremor_v: np.ndarray, tremor_state: np.ndarray,
         motor_state: np.ndarray, motor_normals: np.ndarray, out: np.ndarray) -> tuple[float, float, int, int]:
    """The per-tick arithmetic of :meth:`Operator.act`: ``(running sharpness, hand gain, phase, flags)``.

    ``out`` rows: 0 the lateral velocity (pure pursuit, or towards the start while
    approaching), 2 and 3 the tremor sample (the next row of the tremor's look-ahead when its
    time is ``t_s``; else flag ``_TREMOR_MISSED``) and its velocity, 4 the motor noise.
    ``st``, ``track_state``, ``tremor_state`` and ``motor_state`` are updated in place.
    Without a percept only the tremor, the gain and the noise are formed.
    """
    flags = 0
    row = int(tremor_state[0])
    if row < tremor_t.shape[0] and tremor_t[row] == t_s:
        tremor_state[0] = row + 1
        tremor_state[1] = t_s
        for j in range(3):
            out[2, j] = tremor_d[row, j]
            out[3, j] = tremor_v[row, j]
    else:
        flags |= _TREMOR_MISSED
    for j in range(3):
        out[0, j] = 0.0
        out[1, j] = 0.0
    gain = 1.0 + prm[_P_GAIN_ERROR] * math.exp(-max(t_s, 0.0) / prm[_P_GAIN_TAU_S])
    _motor_step(t_s, motor_state, motor_normals, prm[_P_MOTOR_TAU_S], out[4])
    if motor_state[4] + 3 > motor_normals.shape[0]:
        flags |= _MOTOR_DRAWS_LOW
    phase = int(st[_ST_PHASE])
    if not has_percept:
        return math.nan, gain, phase, flags
    # The running impression of sharpness (time constant SHARPNESS_TAU_S).
    sharp = st[_ST_SHARP]
    if sharp != sharp or t_last != t_last:
        sharp = p_sharp
    else:
        a = 1.0 - math.exp(-max(t_s - t_last, 0.0) / SHARPNESS_TAU_S)
        sharp += a * (p_sharp - sharp)
    st[_ST_SHARP] = sharp
    # Lateral: to the start, then pure pursuit of the look-ahead point.
    if phase == _WAIT:
        phase = _APPROACH
    if phase != _DONE:
        speed = prm[_P_SPEED_MM_S] * 1e-3 * _speed_factor(t_s, sharp, sharp_poor, sharp_good, st, prm)
        dx, dy, dist = 0.0, 0.0, 0.0
        moving = False
        if phase == _APPROACH:
            dx, dy = prm[_P_START_X] - px, prm[_P_START_Y] - py
            dist = math.sqrt(dx * dx + dy * dy)
            if dist > prm[_P_TOLERANCE_M]:
                moving = True
            else:
                phase = _TRACK
        if not moving:
            lookahead = prm[_P_LOOKAHEAD_MM] * 1e-3
            tx, ty = _track(px, py, track_state, prm[_P_WINDOW_M], prm[_P_TRACK_TOLERANCE_M], segments, s,
                            prm[_P_END_X], prm[_P_END_Y], prm[_P_LENGTH_M], lookahead)
            if track_state[2] != 0.0:
                phase = _DONE
            else:
                dx, dy = tx - px, ty - py
                dist = math.sqrt(dx * dx + dy * dy)
                if prm[_P_LENGTH_M] - track_state[0] < lookahead:
                    # Arriving: slow down in proportion to the distance left, never below a crawl.
                    speed *= max(dist / lookahead, 0.2)
                moving = True
        if moving and dist > 1e-9:
            out[0, 0] = dx / dist * speed
            out[0, 1] = dy / dist * speed
    st[_ST_PHASE] = phase
    return sharp, gain, phase, flags


_SEE_FLAGS = SEE_TIME_BACKWARDS | SEE_DRAWS_LOW | SEE_RING_FULL | SEE_NO_DRAWS
_ACT_FLAGS_SHIFT = 4


@kernel
def _step(t_s: float, t_last: float, tx: float, ty: float, i_sharp: float, i_bright: float, i_has: bool,
          pos: np.ndarray, sd_m: float, normals: np.ndarray, normal_state: np.ndarray, ring_t: np.ndarray,
          ring_v: np.ndarray, ring: np.ndarray, delay_s: float, sharp_good: float, sharp_poor: float, st: np.ndarray,
          prm: np.ndarray, track_state: np.ndarray, segments: np.ndarray, s: np.ndarray, tremor_t: np.ndarray,
          tremor_d: np.ndarray, tremor_v: np.ndarray, tremor_state: np.ndarray, motor_state: np.ndarray,
          motor_normals: np.ndarray, out: np.ndarray, axial: bool, ax: np.ndarray,
          axp: np.ndarray) -> tuple[bool, float, float, bool, float, float, int, int, int, float]:
    """One tick of :meth:`Operator.step` after the look: the microscope and the delay line
    (:func:`~pcle_cli.operator.perception._see`, ``_delayed``), then :func:`_act` on the delayed percept.

    With ``axial`` the axial decision too (:func:`_axial_kernel` on ``ax``, after the held
    command's motion since ``t_last``; 0 once done): its velocity ``v_ax * ASSUMED_NORMAL``
    in ``out[1]``; else it is left to Python.

    Returns (a percept, its sharpness, brightness and has-image, the running sharpness, the
    hand gain, the phase, flags: ``_see``'s, and ``_act``'s shifted by ``_ACT_FLAGS_SHIFT``,
    the axial mode's code, the path progress [m]).
    """
    see_flags = _see(t_s, tx, ty, i_sharp, i_bright, i_has, pos, sd_m, normals, normal_state, ring_t, ring_v, ring)
    if see_flags & (SEE_TIME_BACKWARDS | SEE_NO_DRAWS):
        return False, math.nan, math.nan, False, math.nan, math.nan, int(st[_ST_PHASE]), see_flags, 0, 0.0
    slot = _delayed(t_s, delay_s, ring_t, ring)
    has_percept = slot >= 0
    p_sharp, p_bright, px, py, p_has = math.nan, math.nan, 0.0, 0.0, False
    if has_percept:
        p_sharp, p_bright, px, py = ring_v[slot, 0], ring_v[slot, 1], ring_v[slot, 2], ring_v[slot, 3]
        p_has = ring_v[slot, 4] != 0.0
    sharp, gain, phase, act_flags = _act(t_s, t_last, has_percept, p_sharp, px, py, sharp_good, sharp_poor, st, prm,
                                         track_state, segments, s, tremor_t, tremor_d, tremor_v, tremor_state,
                                         motor_state, motor_normals, out)
    if axial:
        if t_last == t_last and t_s > t_last:
            ax[_AX_Z_M] += ax[_AX_V_AX_CMD] * (t_s - t_last)  # the axial command it held since then
        if has_percept:
            v_ax = 0.0
            if phase != _DONE:
                v_ax = _axial_kernel(t_s, t_last, p_bright, p_has, p_sharp, sharp, sharp_good, sharp_poor, ax, axp)
            ax[_AX_V_AX_CMD] = v_ax
            out[1, 0] = v_ax * _NX
            out[1, 1] = v_ax * _NY
            out[1, 2] = v_ax * _NZ
    flags = see_flags | (act_flags << _ACT_FLAGS_SHIFT)
    return has_percept, p_sharp, p_bright, p_has, sharp, gain, phase, flags, int(ax[_AX_MODE]), track_state[0]


def _bench_operator_tick():
    """Setup of the ``operator.tick`` bench stage: perception, decision and tremor for one tick."""
    op = Operator(OperatorConfig(), TaskPath.triangle(np.zeros(2), 3e-3), np.random.default_rng(0))
    frame = np.random.default_rng(1).random((512, 512)).astype(np.float32)
    state = {"k": 0}

    def tick() -> HandIntent:
        k = state["k"]
        state["k"] = k + 1
        t = k / 200.0
        return op.step(t, frame, float(k // 3), 0.5, np.array([0.0, 1.7e-3, 0.01]))

    return tick


#: Timed stages for ``pcle bench`` (name -> (setup, description)); ``pcle_cli.bench`` collects them.
BENCH_STAGES = {"operator.tick": (_bench_operator_tick, "simulated operator: perception + pursuit/focus decision + tremor, one control tick")}


def practice_frames(world: Any, cfg: OperatorConfig) -> list[np.ndarray]:
    """The frames an operator looks at in familiarisation (paper §V: ~10 min before each trial).

    Rendered at the probe's current place in ``world`` (a :class:`pcle_cli.sim.world.World`), at
    ``cfg.practice_frames_n`` clearances spread evenly over ``cfg.practice_clearances_um``: the
    working range, not chosen by the focus distance.
    """
    _, xy, roll, _ = world.imaging_inputs()
    lo_um, hi_um = cfg.practice_clearances_um
    return [world.imager.render(d_um * 1e-6, xy, roll, np.zeros(2), 0.0)
            for d_um in np.linspace(lo_um, hi_um, cfg.practice_frames_n)]
