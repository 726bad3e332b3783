"""Which delivered frame may judge an axial step: the auto-focus under acquisition latency.

Algorithms 1 and 2 (paper §II) compare the CR of the current frame with the previous one and
the probe's axial motion between them. As printed they run on every frame with the probe's
position at the time of the decision, which is right only when a frame is seen the instant
its exposure ends and each step is completed before the next exposure. A real pCLE frame
reaches the computer after its readout and processing (``imaging.latency_s``), so when the
controller decides on frame ``k`` the probe has already moved on: frame ``k`` shows the probe
before the last step, and the printed rule credits the step with a change it did not cause.

``focus.step_judgement: after-step`` (the default) resolves the printed algorithm for a
latent stream (docs/decisions.md):

* each autonomous step ``ΔX_des,a`` is carried out in as few control periods as the guarded
  axial rate allows (the print's ``Ẋ = ΔX / Δt`` with ``Δt`` the control period, at most
  ``max_step_per_tick_m`` per period, which the safety monitor enforces on advances anyway);
  it has been *carried out* once the commanded motion has ended and the measured axial
  position (forward kinematics) has settled, i.e. moved by less than the robot resolution in
  one control period;
* the step is judged by the first frame whose exposure *began* after it was carried out
  (exposure start = the frame's timestamp minus ``exposure_s``, a camera setting); frames
  exposed earlier are not used to judge it, and the probe holds its axial position while no
  such frame has arrived;
* the algorithm is given the probe position at the frame's acquisition (from its own record of
  the forward kinematics), not the position at the decision; ``q < T1`` still hands the axial
  direction back to the operator on any frame, since that branch judges no step;
* a zero step (``q >= T2``, or a hand-back) leaves nothing to judge: every later frame may be
  used.
* times are whole ticks of the loop's clock (``FrameworkContext.clock_hz``): control times and
  frame timestamps are turned into ticks, the exposure, the control period and the settle
  limit are fixed in ticks when the gate is made, and every comparison is between integers; a
  frame whose exposure began on the very tick the step was carried out counts as after it.

``printed`` keeps the printed behaviour: every new frame is judged with the current position
and the step's velocity is held until the next frame (what pcle did with zero latency).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from pcle_cli.jit import kernel

StepJudgement = Literal["after-step", "printed"]
STEP_JUDGEMENTS: tuple[str, ...] = ("after-step", "printed")

#: Longest the gate waits for the measured axial position to settle after a step's commanded
#: end, in frame periods (a robot that keeps creeping by more than the resolution per control
#: period, e.g. under patient motion, must not block the auto-focus for ever).
SETTLE_LIMIT_FRAMES = 1.0
#: Poses kept for the acquisition-time lookup [s] (beyond any plausible latency).
POSE_HISTORY_S = 1.0
#: ``done_tick`` when no step is pending (every frame may judge): earlier than any tick.
NO_STEP = -(2**62)


_F64 = np.dtype(np.float64)


#: The pose ring's state (an int64 array): first entry, number of entries, status of the last
#: record (0 recorded, 1 ring full, 2 degenerate shaft normal), kept history [ticks].
_HEAD, _COUNT, _STATUS, _HISTORY = 0, 1, 2, 3
_NO_R = np.zeros((3, 3))


def _vec3(v: np.ndarray) -> np.ndarray:
    """A 3-vector as a float64 array (the array itself when it is one)."""
    if type(v) is np.ndarray and v.dtype is _F64 and v.shape == (3,):
        return v
    return np.asarray(v, dtype=float).reshape(3)


@kernel
def _record_pose(tick, p, n, R, shaft, ring, rt, rp):  # pragma: no cover - compiled
    """Append ``(tick, p)`` to the pose ring, drop what is older than the history, return ``n . p``.

    ``shaft``: the normal is minus the shaft direction ``R[:, 2]``, normalised, written into
    ``n`` (a degenerate shaft records nothing: status 2). A full ring records nothing (status 1);
    the caller grows it and calls again. NaN is returned whenever nothing was recorded.
    """
    if shaft:
        x = R[0, 2]
        y = R[1, 2]
        z = R[2, 2]
        norm = math.sqrt(x * x + y * y + z * z)
        if not (math.isfinite(norm) and norm >= 1e-12):
            ring[2] = 2
            return math.nan
        n[0] = -x / norm
        n[1] = -y / norm
        n[2] = -z / norm
    head = ring[0]
    count = ring[1]
    cap = rt.shape[0]
    if count == cap:
        ring[2] = 1
        return math.nan
    i = (head + count) % cap
    rt[i] = tick
    rp[i, 0] = p[0]
    rp[i, 1] = p[1]
    rp[i, 2] = p[2]
    count += 1
    oldest = tick - ring[3]
    while count > 2 and rt[(head + 1) % cap] < oldest:
        head = (head + 1) % cap
        count -= 1
    ring[0] = head
    ring[1] = count
    ring[2] = 0
    return n[0] * p[0] + n[1] * p[1] + n[2] * p[2]  # n . p (the order of a 3-term dot)


@kernel
def _pose_index(tick, ring, rt):  # pragma: no cover - compiled
    """Ring index of the pose at the latest tick at or before ``tick`` in recording order (the oldest if none).

    The entries are scanned in the order recorded up to the first later tick (with ticks in
    order: the last one at or before ``tick``).
    """
    head = ring[0]
    count = ring[1]
    cap = rt.shape[0]
    best = head
    for k in range(count):
        i = (head + k) % cap
        if rt[i] <= tick:
            best = i
        else:
            break
    return best


def clock_hz_of(control_dt_s: float, frame_dt_s: float) -> int:
    """The coarsest clock on which control ticks and frame timestamps both fall [Hz].

    The least common multiple of the control and frame rates (rounded to whole hertz): 600 Hz
    for 200 Hz control and a 60 Hz camera. Used when the loop does not give its own clock.
    """
    control_hz, frame_hz = round(1.0 / control_dt_s), round(1.0 / frame_dt_s)
    if control_hz < 1 or frame_hz < 1:
        raise ValueError(f"step gate: control and frame rates must be >= 1 Hz, got {control_hz} and {frame_hz}")
    return math.lcm(control_hz, frame_hz)


class StepGate:
    """The latency-aware step judgement of :mod:`pcle_cli.focus.step_judge`.

    Every time the gate is handed (a control tick's time, a frame's timestamp) is turned into
    an integer tick of the clock that stamps them (``clock_hz``, the loop's physics rate), and
    the exposure, the control period and the settle limit are whole numbers of those ticks,
    fixed when the gate is made; every comparison is between integers. A frame whose exposure
    began on the very tick the step was carried out is taken as exposed after it, and nothing
    depends on how ``k / 60 + 2 / 60`` rounds in floating point (``tests/test_step_judge.py``).

    Parameters
    ----------
    exposure_s
        Exposure of one frame (the camera setting); a frame's exposure began ``exposure_s``
        before its timestamp (rounded to whole clock ticks).
    frame_dt_s, control_dt_s
        Frame and control periods.
    resolution_m
        The robot resolution: the axial position has settled when it moves less than this in
        one control period.
    max_step_per_tick_m
        The largest axial displacement per control period (``safety.max_axial_step_um``): a
        step of ``|ΔX|`` is carried out over ``ceil(|ΔX| / max_step_per_tick_m)`` periods.
    clock_hz
        Rate of the clock behind the control ticks and frame timestamps; ``None``: the least
        common multiple of the control and frame rates (:func:`clock_hz_of`).
    """

    def __init__(self, exposure_s: float, frame_dt_s: float, control_dt_s: float, resolution_m: float,
                 max_step_per_tick_m: float, clock_hz: int | None = None) -> None:
        for name, v in (("exposure_s", exposure_s), ("frame_dt_s", frame_dt_s), ("control_dt_s", control_dt_s),
                        ("resolution_m", resolution_m), ("max_step_per_tick_m", max_step_per_tick_m)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"step gate: {name} must be > 0, got {v}")
        self.clock_hz = int(clock_hz) if clock_hz is not None else clock_hz_of(control_dt_s, frame_dt_s)
        if self.clock_hz < 1:
            raise ValueError(f"step gate: clock_hz must be >= 1, got {clock_hz}")
        self.exposure_s = float(exposure_s)
        self.frame_dt_s = float(frame_dt_s)
        self.control_dt_s = float(control_dt_s)
        self.resolution_m = float(resolution_m)
        self.max_step_per_tick_m = float(max_step_per_tick_m)
        #: The exposure, the control period and the settle limit in whole clock ticks.
        self.exposure_ticks = self.ticks(exposure_s)
        self.control_ticks = max(1, self.ticks(control_dt_s))
        self.settle_limit_ticks = self.ticks(SETTLE_LIMIT_FRAMES * frame_dt_s)
        self.history_ticks = self.ticks(POSE_HISTORY_S)
        self.reset()

    def ticks(self, t_s: float) -> int:
        """``t_s`` in whole clock ticks (the nearest)."""
        return int(round(float(t_s) * self.clock_hz))

    def reset(self) -> None:
        """No step in progress, no pose history."""
        # the pose history: a ring of ticks and positions, allocated here (grown if it fills)
        cap = max(16, 2 * (self.history_ticks // self.control_ticks) + 16)
        self._rt = np.zeros(cap, dtype=np.int64)
        self._rp = np.zeros((cap, 3))
        self._ring = np.zeros(4, dtype=np.int64)
        self._ring[_HISTORY] = self.history_ticks
        #: Control ticks left of the step being carried out, and its axial velocity [m/s].
        self.ticks_left = 0
        self.speed_m_s = 0.0
        #: Clock tick at which the last step was carried out (None: still settling; NO_STEP:
        #: none is pending, every frame may judge).
        self.done_tick: int | None = NO_STEP
        self._cmd_end_tick = NO_STEP
        self._axial_prev: float | None = None

    @property
    def done_s(self) -> float | None:
        """When the last step was carried out [s] (``None``: still settling; ``-inf``: none pending)."""
        if self.done_tick is None:
            return None
        return -math.inf if self.done_tick == NO_STEP else self.done_tick / self.clock_hz

    # ------------------------------------------------------------------ per control tick

    @property
    def _poses(self) -> list[tuple[int, tuple[float, float, float]]]:
        """The pose history, oldest first: ``(tick, (x, y, z))`` (a copy)."""
        head, count = int(self._ring[_HEAD]), int(self._ring[_COUNT])
        idx = [(head + k) % len(self._rt) for k in range(count)]
        return [(int(self._rt[i]), tuple(self._rp[i].tolist())) for i in idx]

    def _grow(self) -> None:
        """Double the pose ring, oldest entry first."""
        head, count = int(self._ring[_HEAD]), int(self._ring[_COUNT])
        idx = (head + np.arange(count)) % len(self._rt)
        rt, rp = np.zeros(2 * len(self._rt), dtype=np.int64), np.zeros((2 * len(self._rt), 3))
        rt[:count], rp[:count] = self._rt[idx], self._rp[idx]
        self._rt, self._rp = rt, rp
        self._ring[_HEAD] = 0

    def track(self, t_s: float, tip_p_m: np.ndarray, normal: np.ndarray) -> None:
        """Record the measured tip position of this control tick; detect when a step has settled."""
        tick = int(round(float(t_s) * self.clock_hz))  # self.ticks(t_s)
        p, n = _vec3(tip_p_m), _vec3(normal)
        axial = _record_pose(tick, p, n, _NO_R, False, self._ring, self._rt, self._rp)
        while axial != axial and self._ring[_STATUS] == 1:  # the ring is full
            self._grow()
            axial = _record_pose(tick, p, n, _NO_R, False, self._ring, self._rt, self._rp)
        self._settle(tick, axial)

    def track_shaft(self, t_s: float, tip_p_m: np.ndarray, tip_R: np.ndarray, normal_out: np.ndarray) -> bool:
        """:meth:`track` with the normal minus the shaft direction ``tip_R[:, 2]``, normalised, written to ``normal_out``.

        ``tip_p_m`` (3,), ``tip_R`` (3, 3) and ``normal_out`` (3,) float64 arrays. Returns
        False, recording nothing, when the shaft direction is zero or not finite.
        """
        tick = int(round(float(t_s) * self.clock_hz))
        axial = _record_pose(tick, tip_p_m, normal_out, tip_R, True, self._ring, self._rt, self._rp)
        if axial != axial:
            while self._ring[_STATUS] == 1:
                self._grow()
                axial = _record_pose(tick, tip_p_m, normal_out, tip_R, True, self._ring, self._rt, self._rp)
            if self._ring[_STATUS] == 2:
                return False
        self._settle(tick, axial)
        return True

    def _settle(self, tick: int, axial: float) -> None:
        """Whether the step has been carried out, from this tick's axial position ``n . p``."""
        if self.done_tick is None and self.ticks_left == 0 and tick >= self._cmd_end_tick:
            moved = math.inf if self._axial_prev is None else abs(axial - self._axial_prev)
            if moved < self.resolution_m or tick >= self._cmd_end_tick + self.settle_limit_ticks:
                self.done_tick = tick
        self._axial_prev = axial

    def velocity(self) -> float:
        """Axial speed of this control tick [m/s]: the step's while it is carried out, else 0 (hold)."""
        if self.ticks_left > 0:
            self.ticks_left -= 1
            return self.speed_m_s
        return 0.0

    # ------------------------------------------------------------------ per frame

    def admits(self, frame_t_s: float) -> bool:
        """Whether a frame stamped ``frame_t_s`` may judge the last step (exposure began at or after it)."""
        done = self.done_tick
        if done is None:
            return False
        return self.ticks(frame_t_s) - self.exposure_ticks >= done

    def pose_at(self, t_s: float) -> np.ndarray:
        """The measured tip position at the latest control tick at or before ``t_s`` (the oldest kept if none)."""
        if not self._ring[_COUNT]:
            raise ValueError("step gate: no pose recorded yet; call track() first")
        return self._rp[_pose_index(self.ticks(t_s), self._ring, self._rt)].copy()

    def start_step(self, t_s: float, delta_m: float) -> None:
        """Carry out ``delta_m`` along the normal from this control tick on (zero: nothing to judge)."""
        if delta_m == 0.0:
            self.ticks_left, self.speed_m_s = 0, 0.0  # nothing moves: the frames after this one judge as well
            return
        # the 1e-9 keeps a step of exactly k ticks' worth from rounding up to k + 1
        ticks = max(1, math.ceil(abs(float(delta_m)) / self.max_step_per_tick_m - 1e-9))
        self.ticks_left = ticks
        self.speed_m_s = float(delta_m) / (ticks * self.control_dt_s)
        self._cmd_end_tick = self.ticks(t_s) + ticks * self.control_ticks
        self.done_tick = None

    def cancel(self) -> None:
        """Stop the step in progress (the axial direction was handed back)."""
        self.ticks_left, self.speed_m_s = 0, 0.0
        self.done_tick = NO_STEP
