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
(:class:`DelayLine`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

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
    the generator is used only through this object.
    """

    def __init__(self, rng: np.random.Generator, block: int = NORMAL_BLOCK) -> None:
        self._rng = rng
        self._block = int(block)
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        """The next draw."""
        i = self._i
        if i == len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            i = 0
        self._i = i + 1
        return self._buf[i]

    def pair(self) -> tuple[float, float]:
        """The next two draws (as two :meth:`next` calls)."""
        i = self._i
        buf = self._buf
        if i + 2 <= len(buf):
            self._i = i + 2
            return buf[i], buf[i + 1]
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


_new_object = object.__new__
_set_attribute = object.__setattr__


def _percept(t_s: float, sharpness: float, brightness: float, tip_xy_m: np.ndarray, has_image: bool) -> Percept:
    """``Percept(...)`` with every field given, without the frozen dataclass's per-field setattr."""
    percept = _new_object(Percept)
    _set_attribute(percept, "__dict__", {"t_s": t_s, "sharpness": sharpness, "brightness": brightness,
                                         "tip_xy_m": tip_xy_m, "has_image": has_image})
    return percept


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
        self._line: DelayLine[Percept] = DelayLine(cfg.reaction_delay_s)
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
        normal = self._normal.next
        #: Current microscope position error (x, y) [m].
        self._pos_err: tuple[float, float] = (sd * normal(), sd * normal())
        self._last_t: float | None = None
        #: Ornstein-Uhlenbeck step factors by time step: dt -> (decay a, innovation scale
        #: sd sqrt(1 - a^2)). At a fixed control rate the steps k/rate - (k-1)/rate take only
        #: a few distinct values (rounding), so the exponential is computed once per value.
        self._ou_steps: dict[float, tuple[float, float]] = {}

    @property
    def delay_s(self) -> float:
        return self._line.delay_s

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
        normal = self._normal.next
        sharp = self.vision.log_percept(frame) + self.cfg.weber_fraction * normal()
        bright = self._brightness(frame) + self.cfg.brightness_noise * normal()
        return float(sharp), float(min(max(bright, 0.0), 1.0))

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
        cfg = self.cfg
        t_s = float(t_s)
        if frame is None:
            self._impression = (self.no_image_sharpness, 0.0, False)
            self._frame_key = None
        elif frame_t_s != self._frame_key and t_s - self._look_t_s >= cfg.visual_integration_s - 1e-9:
            self._frame_key = frame_t_s
            self._look_t_s = t_s
            sharp, bright = self.look(frame)
            self._impression = (sharp, bright, True)
        if type(tip_p_m) is np.ndarray and tip_p_m.ndim == 1 and tip_p_m.dtype == np.float64:
            tx, ty = tip_p_m.tolist()[:2]  # the common case, without the conversions
        else:
            tx, ty = np.asarray(tip_p_m, dtype=float).reshape(-1)[:2].tolist()
        last_t = self._last_t
        if last_t is not None and t_s > last_t:
            # Exact Ornstein-Uhlenbeck update: stationary SD position_noise_um.
            dt = t_s - last_t
            step = self._ou_steps.get(dt)
            if step is None:
                a = float(np.exp(-dt / POSITION_NOISE_TAU_S))
                sd = cfg.position_noise_um * 1e-6
                step = (a, float(sd * np.sqrt(1 - a * a)))
                if len(self._ou_steps) >= OU_STEPS_KEPT:
                    self._ou_steps.clear()  # an irregular clock: keep the memory bounded
                self._ou_steps[dt] = step
            a, k = step
            n0, n1 = self._normal.pair()
            e0, e1 = self._pos_err
            self._pos_err = (a * e0 + k * n0, a * e1 + k * n1)
        self._last_t = t_s
        e0, e1 = self._pos_err
        tip_seen = np.array([tx + e0, ty + e1])
        sharp, bright, has = self._impression
        self._line.push(t_s, _percept(t_s, sharp, bright, tip_seen, has))

    def percept(self, t_s: float) -> Percept | None:
        """What the operator perceives at ``t_s``: the scene as of ``t_s - reaction_delay_s``."""
        return self._line.at(t_s)
