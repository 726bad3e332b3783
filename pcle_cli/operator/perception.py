"""What the simulated operator perceives, with human noise and a visual reaction delay.

The operator sees only what a surgeon sees (DESIGN §2): the pCLE image on the screen and
the probe tip through the microscope. From the displayed image it forms two impressions at
most once per ``visual_integration_s`` (one look): sharpness, a model of human blur
perception on the displayed frame (:mod:`.vision`, ``sharpness_model``; never
the image pipeline's CR, which the operator is handed by the loop's protocol and ignores)
with a per-participant Weber-fraction noise ``weber_fraction``, and brightness (mean
intensity of the central field seen with ``brightness_noise``); from the microscope it sees
the tip's lateral position with ``position_noise_um``. It never sees clearance or the tissue
model. Every impression reaches the operator ``reaction_delay_s`` after it happened
(:class:`DelayLine`'s rule, kept for the operator on a ring of arrays that the tick kernels share:
:func:`_see` pushes, :func:`_delayed` reads).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from pcle_cli.frozen import frozen_instance
from pcle_cli.jit import kernel
from pcle_cli.operator.vision import sharpness_model
from pcle_cli.profile import OperatorConfig

T = TypeVar("T")

#: Radius of the central field used for brightness, as a fraction of the frame's short side.
BRIGHTNESS_FIELD = 0.4
#: Pixel stride of the brightness impression.
BRIGHTNESS_STRIDE = 8
#: Correlation time of the microscope position error [s]: vision integrates position over
#: ~0.1 s, so the error is a slowly wandering offset, not white noise at the control rate.
POSITION_NOISE_TAU_S = 0.1
#: Most distinct time steps whose Ornstein-Uhlenbeck factors are kept.
OU_STEPS_KEPT = 256
#: Standard normal draws taken from the perception generator at a time.
NORMAL_BLOCK = 1024


class DelayLine(Generic[T]):
    """Timestamped values returned as of ``t - delay``.

    Pushes and queries must come in non-decreasing time order (the loop's clock). Values
    older than the one in effect at the latest query are dropped, so memory stays at about
    ``delay / push period`` entries.
    """

    def __init__(self, delay_s: float) -> None:
        if delay_s < 0:
            raise ValueError(f"delay must be >= 0, got {delay_s}")
        self.delay_s = float(delay_s)
        self._buf: deque[tuple[float, T]] = deque()

    def push(self, t_s: float, value: T) -> None:
        """Record ``value`` as happening at ``t_s``."""
        if self._buf and t_s < self._buf[-1][0]:
            raise ValueError(f"time went backwards: {t_s} after {self._buf[-1][0]}")
        self._buf.append((float(t_s), value))

    def at(self, t_s: float) -> T | None:
        """The latest value pushed at a time <= ``t_s - delay`` (``None`` if there is none yet)."""
        t_seen = float(t_s) - self.delay_s + 1e-12
        buf = self._buf
        while len(buf) > 1 and buf[1][0] <= t_seen:
            buf.popleft()
        if buf and buf[0][0] <= t_seen:
            return buf[0][1]
        return None

    def __len__(self) -> int:
        return len(self._buf)


class NormalDraws:
    """The standard normal draws of one generator, taken from it ``block`` at a time.

    ``rng.standard_normal(n)`` gives the same sequence as ``n`` single draws, so
    :meth:`next` returns exactly what ``rng.standard_normal()`` would, call for call, while
    the generator is used only through this object. The draws are an array with the index of
    the next one in ``_state``, so that a kernel can take them too (the perception kernel's
    position noise); :meth:`_refill` keeps the unused ones first.
    """

    def __init__(self, rng: np.random.Generator, block: int = NORMAL_BLOCK) -> None:
        self._rng = rng
        self._block = int(block)
        self._buf = np.zeros(0)
        self._state = np.zeros(1, dtype=np.int64)

    def _refill(self) -> None:
        i = int(self._state[0])
        self._buf = np.concatenate([self._buf[i:], self._rng.standard_normal(self._block)])
        self._state[0] = 0

    def _ensure(self, n: int) -> None:
        """At least ``n`` unused draws in the array."""
        while int(self._state[0]) + n > self._buf.shape[0]:
            self._refill()

    def next(self) -> float:
        """The next draw."""
        i = int(self._state[0])
        if i >= self._buf.shape[0]:
            self._refill()
            i = 0
        self._state[0] = i + 1
        return float(self._buf[i])

    def pair(self) -> tuple[float, float]:
        """The next two draws (as two :meth:`next` calls)."""
        return self.next(), self.next()


@dataclass(frozen=True)
class Percept:
    """One impression of the scene, as the operator perceives it.

    Attributes
    ----------
    t_s : float
        When the scene looked like this (the operator receives it ``reaction_delay_s`` later).
    sharpness : float
        Perceived sharpness of the pCLE image: the log percept of :mod:`.vision` with
        discrimination noise; the model's floor (``Perception.no_image_sharpness``) without an image.
    brightness : float
        Perceived mean brightness of the image's central field in [0, 1] (noisy).
    tip_xy_m : (2,) array
        Lateral tip position seen through the microscope, base frame [m] (noisy).
    has_image : bool
        Whether an image was on the screen.
    """

    t_s: float
    sharpness: float
    brightness: float
    tip_xy_m: np.ndarray
    has_image: bool


def _percept(t_s: float, sharpness: float, brightness: float, tip_xy_m: np.ndarray, has_image: bool) -> Percept:
    """``Percept(...)`` with every field given, without the frozen dataclass's per-field setattr."""
    return frozen_instance(Percept, {"t_s": t_s, "sharpness": sharpness, "brightness": brightness,
                                     "tip_xy_m": tip_xy_m, "has_image": has_image})


class Perception:
    """Turns the screen and the microscope view into delayed, noisy :class:`Percept` s.

    Parameters
    ----------
    cfg : OperatorConfig
        ``reaction_delay_s``, ``display_field_deg``, ``weber_fraction``, ``visual_integration_s``,
        ``brightness_noise``, ``position_noise_um``.
    rng : numpy.random.Generator
        Source of the perception noise.
    """

    def __init__(self, cfg: OperatorConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self._normal = NormalDraws(rng)  # the only use of rng (noise draws, in call order)
        if cfg.reaction_delay_s < 0:
            raise ValueError(f"delay must be >= 0, got {cfg.reaction_delay_s}")
        self._delay_s = float(cfg.reaction_delay_s)
        #: The delay line (a :class:`DelayLine` of percepts, as arrays the kernels share): a ring
        #: of times and of (sharpness, brightness, tip x, tip y, has image) rows, and its
        #: (first slot, count).
        self._ring_t = np.zeros(_RING_SLOTS)
        self._ring_v = np.zeros((_RING_SLOTS, 5))
        self._ring = np.zeros(2, dtype=np.int64)
        self._frame_key: float | None = None
        self._look_t_s = -math.inf
        self.vision = sharpness_model(cfg.sharpness_model, cfg.display_field_deg, cfg.blur_split_cpd,
                                      cfg.normalisation_contrast)
        #: Perceived sharpness of an empty screen (the model's floor).
        self.no_image_sharpness = float(self.vision.no_image)
        self._impression = (self.no_image_sharpness, 0.0, False)
        self._mask: np.ndarray | None = None
        # Flat pixel indices of the central field for frames of _field_shape (see _brightness).
        self._field_shape: tuple[int, ...] | None = None
        self._field_index = np.zeros(0, dtype=np.intp)
        self._field_count = np.intp(0)
        sd = cfg.position_noise_um * 1e-6
        self._sd_m = sd
        normal = self._normal.next
        e0 = sd * normal()
        e1 = sd * normal()
        #: Current microscope position error (x, y) [m] and the time of the last look through
        #: the microscope (NaN: none yet).
        self._pos = np.array([e0, e1, math.nan])

    @property
    def delay_s(self) -> float:
        return self._delay_s

    @property
    def _pos_err(self) -> tuple[float, float]:
        """The current microscope position error (x, y) [m]."""
        return float(self._pos[0]), float(self._pos[1])

    def brightness_of(self, frame: np.ndarray) -> float:
        """Noise-free mean brightness of the frame's central field (the impression before noise)."""
        return self._brightness(frame)

    def _brightness(self, frame: np.ndarray) -> float:
        # A brightness impression needs no full resolution: every 8th pixel of the central field.
        frame = np.asarray(frame)
        if frame.ndim != 2 or frame.dtype.kind != "f" or frame.dtype.itemsize < 4:
            return self._brightness_reference(frame)
        if self._field_shape != frame.shape:
            sub_shape = frame[::BRIGHTNESS_STRIDE, ::BRIGHTNESS_STRIDE].shape
            rows, cols = np.nonzero(self._field_mask(sub_shape))
            self._field_index = (rows * BRIGHTNESS_STRIDE) * frame.shape[1] + cols * BRIGHTNESS_STRIDE
            self._field_count = np.intp(len(rows))
            self._field_shape = frame.shape
        # np.mean(sub[mask]) step by step: the field's pixels in the same (row-major) order,
        # the same pairwise sum, then the mean's division and cast back to the frame's type.
        total = np.add.reduce(np.take(frame, self._field_index))
        return float(total.dtype.type(total / self._field_count))

    def _brightness_reference(self, frame: np.ndarray) -> float:
        """The brightness impression as written: the mean of the strided central field."""
        sub = np.asarray(frame)[::BRIGHTNESS_STRIDE, ::BRIGHTNESS_STRIDE]
        return float(np.mean(sub[self._field_mask(sub.shape)]))

    def _field_mask(self, sub_shape: tuple[int, ...]) -> np.ndarray:
        """Central disc of radius ``BRIGHTNESS_FIELD`` x short side of the strided frame."""
        if self._mask is None or self._mask.shape != sub_shape[:2]:
            h, w = sub_shape[:2]
            yy, xx = np.ogrid[:h, :w]
            r = BRIGHTNESS_FIELD * min(h, w)
            self._mask = (yy - (h - 1) / 2) ** 2 + (xx - (w - 1) / 2) ** 2 <= r * r
        return self._mask

    def look(self, frame: np.ndarray) -> tuple[float, float]:
        """One look at ``frame``: (perceived sharpness, perceived brightness), both with noise."""
        return self.looks(frame, 1)[0]

    def looks(self, frame: np.ndarray, n: int) -> list[tuple[float, float]]:
        """``n`` looks at the same ``frame``: the values of ``[look(frame) for _ in range(n)]``.

        The impression before noise is a function of the frame alone, so it is made once and
        each look adds its own two draws, sharpness first (familiarisation looks at each
        practice frame several times: the spectrum was the cost of every look).
        """
        sharp0 = self.vision.log_percept(frame)
        bright0 = self._brightness(frame)
        w, noise = self.cfg.weber_fraction, self.cfg.brightness_noise
        draws = self._normal
        out = []
        for _ in range(int(n)):
            sharp = sharp0 + w * draws.next()
            bright = bright0 + noise * draws.next()
            # The microscope kernel takes its next two draws from the array without refilling it:
            # keep them there (a look between two ticks could otherwise leave fewer than two).
            draws._ensure(2)
            out.append((float(sharp), float(min(max(bright, 0.0), 1.0))))
        return out

    def see(self, t_s: float, frame: np.ndarray | None, frame_t_s: float, frame_cr: float, tip_p_m: np.ndarray) -> None:
        """Look at the screen and through the microscope at time ``t_s``.

        Parameters
        ----------
        frame, frame_t_s
            The image on the screen and its acquisition time. A new look (a new noise draw) is
            taken when a new image is on the screen and ``visual_integration_s`` has passed
            since the last look.
        frame_cr
            The image pipeline's score, part of the loop's operator protocol (the keyboard
            operator's dashboard shows it); the simulated operator never uses it.
        tip_p_m : (3,) array
            The probe tip position visible through the microscope (base frame) [m].
        """
        del frame_cr  # the operator judges the image, not the controller's score (DESIGN §2)
        t_s = float(t_s)
        self._see_and_look(t_s, frame, frame_t_s)
        tx, ty = _tip_xy(tip_p_m)
        sharp, bright, has = self._impression
        flags = _see(t_s, tx, ty, sharp, bright, has, self._pos, self._sd_m, self._normal._buf, self._normal._state,
                     self._ring_t, self._ring_v, self._ring)
        if flags:
            self._after_see(flags, t_s)

    def _after_see(self, flags: int, t_s: float) -> None:
        """What the perception kernel left to Python: an error, new draws, a longer delay line."""
        if flags & SEE_TIME_BACKWARDS:
            raise ValueError(f"time went backwards: {t_s} after {self._last_pushed_t()}")
        if flags & SEE_NO_DRAWS:
            raise RuntimeError("the microscope's position noise found fewer than two draws left (a look must keep them)")
        if flags & SEE_DRAWS_LOW:
            self._normal._ensure(2)
        if flags & SEE_RING_FULL:
            head, count = self._ring.tolist()
            order = (head + np.arange(count)) % self._ring_t.shape[0]
            ring_t, ring_v = np.zeros(2 * self._ring_t.shape[0]), np.zeros((2 * self._ring_t.shape[0], 5))
            ring_t[:count], ring_v[:count] = self._ring_t[order], self._ring_v[order]
            self._ring_t, self._ring_v = ring_t, ring_v
            self._ring[0] = 0

    def _last_pushed_t(self) -> float:
        head, count = self._ring.tolist()
        return float(self._ring_t[(head + count - 1) % self._ring_t.shape[0]])

    def _slot_percept(self, slot: int) -> Percept:
        """The percept in delay-line slot ``slot``."""
        sharp, bright, tx, ty, has = self._ring_v[slot].tolist()
        return _percept(float(self._ring_t[slot]), sharp, bright, np.array([tx, ty]), has != 0.0)

    def percept(self, t_s: float) -> Percept | None:
        """What the operator perceives at ``t_s``: the scene as of ``t_s - reaction_delay_s``."""
        slot = _delayed(float(t_s), self._delay_s, self._ring_t, self._ring)
        return None if slot < 0 else self._slot_percept(slot)

    def _see_and_look(self, t_s: float, frame: np.ndarray | None, frame_t_s: float) -> None:
        """The screen part of :meth:`see` (a new look when due); ``t_s`` a float."""
        if frame is None:
            self._impression = (self.no_image_sharpness, 0.0, False)
            self._frame_key = None
        elif frame_t_s != self._frame_key and t_s - self._look_t_s >= self.cfg.visual_integration_s - 1e-9:
            self._frame_key = frame_t_s
            self._look_t_s = t_s
            sharp, bright = self.look(frame)
            self._impression = (sharp, bright, True)


def _tip_xy(tip_p_m: np.ndarray) -> tuple[float, float]:
    """The lateral (x, y) of a tip position [m] as floats."""
    if type(tip_p_m) is np.ndarray and tip_p_m.ndim == 1 and tip_p_m.dtype == np.float64:
        tx, ty = tip_p_m.tolist()[:2]  # the common case, without the conversions
    else:
        tx, ty = np.asarray(tip_p_m, dtype=float).reshape(-1)[:2].tolist()
    return tx, ty


# ---------------------------------------------------------------------- kernels

#: Slots of the delay line's ring at the start (it doubles when full).
_RING_SLOTS = 512
#: Flags of :func:`_see`: a push earlier than the last one (refused), fewer than two normal draws
#: left for the next look through the microscope, the ring full; fewer than two draws for this
#: look (refused: nothing updated; Python keeps two in the array, so this is a broken invariant).
SEE_TIME_BACKWARDS, SEE_DRAWS_LOW, SEE_RING_FULL, SEE_NO_DRAWS = 1, 2, 4, 8


@kernel
def _see(t_s: float, tx: float, ty: float, sharp: float, bright: float, has: bool, pos: np.ndarray, sd_m: float,
         normals: np.ndarray, normal_state: np.ndarray, ring_t: np.ndarray, ring_v: np.ndarray,
         ring: np.ndarray) -> int:
    """The microscope part of :meth:`Perception.see`: the position error's exact Ornstein-Uhlenbeck
    update (stationary SD ``sd_m``, correlation time ``POSITION_NOISE_TAU_S``) with the next two
    draws, then the percept pushed on the delay line. Returns flags (``SEE_*``)."""
    n_slots = ring_t.shape[0]
    head, count = ring[0], ring[1]
    if count > 0 and t_s < ring_t[(head + count - 1) % n_slots]:
        return SEE_TIME_BACKWARDS
    flags = 0
    last_t = pos[2]
    if last_t == last_t and t_s > last_t and normal_state[0] + 2 > normals.shape[0]:
        return SEE_NO_DRAWS  # (never read past the draws)
    if last_t == last_t and t_s > last_t:
        a = math.exp(-(t_s - last_t) / POSITION_NOISE_TAU_S)
        k = sd_m * math.sqrt(1 - a * a)
        i = normal_state[0]
        n0, n1 = normals[i], normals[i + 1]
        normal_state[0] = i + 2
        pos[0] = a * pos[0] + k * n0
        pos[1] = a * pos[1] + k * n1
    pos[2] = t_s
    if normal_state[0] + 2 > normals.shape[0]:
        flags |= SEE_DRAWS_LOW
    slot = (head + count) % n_slots
    ring_t[slot] = t_s
    ring_v[slot, 0] = sharp
    ring_v[slot, 1] = bright
    ring_v[slot, 2] = tx + pos[0]
    ring_v[slot, 3] = ty + pos[1]
    ring_v[slot, 4] = 1.0 if has else 0.0
    ring[1] = count + 1
    if count + 1 >= n_slots:
        flags |= SEE_RING_FULL
    return flags


@kernel
def _delayed(t_s: float, delay_s: float, ring_t: np.ndarray, ring: np.ndarray) -> int:
    """:meth:`DelayLine.at` on the ring: the slot of the latest percept at or before ``t_s - delay_s``, or -1.

    Older percepts than the one in effect are dropped.
    """
    n_slots = ring_t.shape[0]
    t_seen = t_s - delay_s + 1e-12
    head, count = ring[0], ring[1]
    while count > 1 and ring_t[(head + 1) % n_slots] <= t_seen:
        head = (head + 1) % n_slots
        count -= 1
    ring[0], ring[1] = head, count
    if count > 0 and ring_t[head] <= t_seen:
        return head
    return -1
