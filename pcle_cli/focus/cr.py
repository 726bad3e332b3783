"""The Crete-Roffet no-reference blur metric (CR), as in the paper's §II.

For an M x N image I and each axis, with B the image low-passed by a 9-tap moving
average along that axis:

- d_I = sum |I(i) - I(i-1)| over the M-1 (N-1) backward neighbour pairs,
- d_IB = sum max(0, |I(i) - I(i-1)| - |B(i) - B(i-1)|),
- blur = (d_I - d_IB) / d_I, and q = 1 - max(blur_x, blur_y).

Because d_I - d_IB = sum min(|dI|, |dB|), and the backward difference of a 9-tap moving
average is (I(i+4) - I(i-5)) / 9, the implementation needs no filtering at all: per axis,
two absolute differences, a scaling, a minimum and two sums. Float images (the simulator's
frames) take one compiled kernel (:func:`_cr_sums`: about 28 us on a 181 x 181 float32 frame
against 85 us for the OpenCV passes); uint8/uint16 images keep the OpenCV passes, whose
8/16-bit SIMD is faster there (one border copy, two absdiffs, a scaling, a minimum, two sums).

Border handling: the 9-tap average replicates the edge pixels (OpenCV BORDER_REPLICATE,
scipy ``mode="nearest"``); differences are taken only between pixels inside the image.

Precision: uint8 and uint16 images are differenced in their own dtype, exactly (saturating
integer arithmetic, sums exact in float64); float32 and float64 images are differenced, scaled by 9 and compared
in their own precision (float32 differences round at a relative 6e-8) and summed in float64;
other dtypes are converted to float64. The result agrees with the straightforward float64
version (tests/test_cr.py) within 1e-6. A float image whose differences sum to less than
:data:`TINY_SUM` (values near float64's subnormal range, 1e-308 and below) is first scaled by a
power of two, which is exact and leaves CR unchanged: otherwise the 1/9 of the moving average
underflows to zero (a 2 x 2 image holding one 5e-324 pixel scored 1.0 instead of 8/9; found by
the property test).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from pcle_cli.errors import ImageError
from pcle_cli.jit import kernel

#: Length of the averaging low-pass filter (paper §II, Crete et al. 2007).
LOWPASS_TAPS_N = 9
#: Below this sum of neighbour differences a float image is rescaled by a power of two first
#: (assumption: far above float64's subnormal range, 2.2e-308, and far below any real image's sums).
TINY_SUM = 2.0**-900


def _prepare(image: np.ndarray) -> np.ndarray:
    """Return a contiguous array the kernel differences exactly: uint8/uint16 as they are,
    float32/float64 as they are, any other numeric dtype as float64."""
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise ImageError(f"CR needs a 2-D grey image, got shape {arr.shape}")
    if arr.size == 0:
        raise ImageError("CR of an empty image is undefined")
    if arr.dtype in (np.uint8, np.uint16, np.float32, np.float64):
        return arr if arr.flags.c_contiguous else np.ascontiguousarray(arr)
    if arr.dtype == np.bool_:
        return arr.astype(np.uint8)
    if np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating):
        return arr.astype(np.float64)
    raise ImageError(f"CR needs a numeric image, got dtype {arr.dtype}")


@kernel
def _cr_sums(f: np.ndarray, one: Any, nine: Any, acc: np.ndarray) -> None:  # pragma: no cover - compiled
    """Fill ``acc[:4]`` with (sum |dI| down the rows, sum min(9 |dI|, |dD|) down the rows,
    the same two along the rows).

    ``dD`` is the difference of two samples nine apart, I(i+4) - I(i-5) with indices clamped
    to the image: nine times the backward difference of the 9-tap moving average (replicated
    border). ``f`` is float32/float64 and ``one``/``nine`` scalars of its dtype: each pixel is
    read as ``x * one`` (exact), differenced, scaled by nine and compared in the image's
    precision, as OpenCV's absdiff/multiply/min did; the sums are float64 (``acc``). An integer
    image with int64 ``one``/``nine`` and ``acc`` would be exact too, but slower than OpenCV.
    Per-column partial sums keep the inner loops vectorisable; they are added at the end.
    """
    h, w = f.shape
    col_f = np.zeros(w, acc.dtype)
    col_m = np.zeros(w, acc.dtype)
    row_f = np.zeros(w, acc.dtype)
    row_m = np.zeros(w, acc.dtype)
    for i in range(1, h):  # down the columns
        r = f[i]
        prev = f[i - 1]
        a_hi = f[min(i + 4, h - 1)]
        a_lo = f[max(i - 5, 0)]
        for j in range(w):
            d = abs(r[j] * one - prev[j] * one)
            d9 = d * nine
            dd = abs(a_hi[j] * one - a_lo[j] * one)
            col_f[j] += d
            col_m[j] += d9 if d9 < dd else dd
    for i in range(h):  # along the rows
        r = f[i]
        for j in range(5, w - 4):  # along the row, inside it
            d = abs(r[j] * one - r[j - 1] * one)
            d9 = d * nine
            dd = abs(r[j + 4] * one - r[j - 5] * one)
            row_f[j] += d
            row_m[j] += d9 if d9 < dd else dd
        for j in range(1, min(5, w)):  # near the start, indices clamped (replicated border)
            d = abs(r[j] * one - r[j - 1] * one)
            d9 = d * nine
            dd = abs(r[min(j + 4, w - 1)] * one - r[0] * one)
            row_f[j] += d
            row_m[j] += d9 if d9 < dd else dd
        for j in range(max(5, w - 4), w):  # near the end
            d = abs(r[j] * one - r[j - 1] * one)
            d9 = d * nine
            dd = abs(r[w - 1] * one - r[j - 5] * one)
            row_f[j] += d
            row_m[j] += d9 if d9 < dd else dd
    acc[0] = col_f.sum()
    acc[1] = col_m.sum()
    acc[2] = row_f.sum()
    acc[3] = row_m.sum()


def _sums(f: np.ndarray) -> tuple[float, float, float, float]:
    """(s_f, s_min) down the rows, then along them (s_min already divided by 9)."""
    if f.dtype.kind == "u":  # OpenCV's saturating 8/16-bit SIMD is faster than 64-bit integer sums
        return (*_axis_sums_opencv(f, 0), *_axis_sums_opencv(f, 1))
    acc = np.zeros(4, np.float64)
    _cr_sums(f, f.dtype.type(1), f.dtype.type(LOWPASS_TAPS_N), acc)
    return (float(acc[0]), float(acc[1]) / LOWPASS_TAPS_N, float(acc[2]), float(acc[3]) / LOWPASS_TAPS_N)


def _axis_sums_opencv(f: np.ndarray, axis: int) -> tuple[float, float]:
    """(sum |dI|, sum min(|dI|, |dB|)) along ``axis`` for a uint8/uint16 image, in OpenCV.

    min(|dI|, |dB|) = min(9 |dI|, |I(i+4) - I(i-5)|) / 9 (indices clamped: a replicated
    border), exact in saturating integer arithmetic (the saturated 9 |dI| is only ever
    compared against a value that fits the dtype); the sums are exact in float64.
    """
    half = LOWPASS_TAPS_N // 2
    n = f.shape[axis]
    if axis == 0:
        p = cv2.copyMakeBorder(f, half + 1, half, 0, 0, cv2.BORDER_REPLICATE)
        d_f = cv2.absdiff(f[1:, :], f[:-1, :])
        d_d = cv2.absdiff(p[LOWPASS_TAPS_N + 1:n + LOWPASS_TAPS_N, :], p[1:n, :])
    else:
        p = cv2.copyMakeBorder(f, 0, 0, half + 1, half, cv2.BORDER_REPLICATE)
        d_f = cv2.absdiff(f[:, 1:], f[:, :-1])
        d_d = cv2.absdiff(p[:, LOWPASS_TAPS_N + 1:n + LOWPASS_TAPS_N], p[:, 1:n])
    s_f = cv2.sumElems(d_f)[0]
    s_min = cv2.sumElems(cv2.min(cv2.multiply(d_f, float(LOWPASS_TAPS_N)), d_d))[0] / LOWPASS_TAPS_N
    return s_f, s_min


def _rescaled(f: np.ndarray) -> np.ndarray:
    """``f`` times the power of two that brings its largest magnitude near 1 (exact: CR is scale-free)."""
    peak = float(np.max(np.abs(f)))
    _, exp = math.frexp(peak)
    return np.ldexp(f.astype(np.float64), -exp)


def cr(image: np.ndarray) -> float:
    """Return the CR quality q = 1 - max(blur_x, blur_y) of a 2-D image, in [0, 1].

    Any numeric dtype is accepted and computed in floating point; CR does not depend on
    the intensity scale, so uint8 data and the same data as float give the same value.

    A constant image has no neighbour differences, so blur = 0/0 is undefined; pcle
    defines it (and any image with no variation along one axis, or a single row or
    column) as carrying no measurable high-frequency content along that axis: blur = 1
    there and q = 0.0, the "out of range" end of the scale.

    Raises
    ------
    ImageError
        Not 2-D, empty, non-numeric, or holding NaN/inf values.
    """
    f = _prepare(image)
    if f.shape[0] < 2 or f.shape[1] < 2:
        return 0.0
    sf0, sm0, sf1, sm1 = _sums(f)
    if f.dtype.kind == "f" and (0.0 < sf0 < TINY_SUM or 0.0 < sf1 < TINY_SUM):
        f = _rescaled(f)
        sf0, sm0, sf1, sm1 = _sums(f)
    blurs = []
    for s_f, s_min in ((sf0, sm0), (sf1, sm1)):
        if not (math.isfinite(s_f) and math.isfinite(s_min)):
            raise ImageError("CR of an image with NaN or infinite values is undefined")
        if s_f <= 0.0:
            return 0.0
        blurs.append(s_min / s_f)
    return float(min(1.0, max(0.0, 1.0 - max(blurs))))
