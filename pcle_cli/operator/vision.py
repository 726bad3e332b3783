"""Models of human blur perception applied to the displayed image.

The simulated surgeon judges sharpness from the image on the screen, not from the
controller's score (DESIGN §2, "in kind"). This module shares no code with
``pcle_cli/focus/`` (the image pipeline's CR lives in ``focus/cr.py``).

Both models start from the same early vision:

1. the displayed frame is turned into Weber contrast ``c(x) = (L(x) - L̄) / L̄``, the
   luminance normalised by its mean, as in Peli's (1990, JOSA A 7:2032) local band-limited
   contrast, which is how the visual system codes luminance differences;
2. its spectrum is weighted by the human contrast sensitivity function at the display's
   viewing scale (spatial frequency in cycles per degree of visual angle), the Mannos &
   Sakrison (1974, IEEE Trans. Inf. Theory 20:525) CSF
   ``A(f) = 2.6 (0.0192 + 0.114 f) exp(-(0.114 f)^1.1)``, peak near 8 c/deg.

They differ in what is read from the weighted spectrum:

- :class:`NormalisedBlur` (the default, ``operator.sharpness_model: normalised-blur``):
  perceived blur is a judgement of *scale*, not of contrast. Perceived edge blur is nearly
  independent of contrast (Georgeson, May, Freeman & Hesse 2007, J. Vis. 7(13):7), and the
  perceived sharpness of natural images follows the relative energy at fine scales, the slope
  of the amplitude spectrum (Field & Brady 1997, Vision Res. 37:3367; Tadmor & Tolhurst 1994,
  Vision Res. 34:541). The percept is the visible contrast energy above ``split_cpd``
  divided by the energy of the two octaves below it plus a semi-saturation constant, the
  divisive normalisation of contrast gain control (Heeger 1992, Visual Neurosci. 9:181;
  Foley 1994, JOSA A 11:1710): ``R = E_fine / (sigma^2 + E_coarse)``. A tissue of half the
  contrast scales both energies by the same factor and leaves ``R`` as it was, while blur
  removes the fine band first; ``sigma`` (of the order of the contrast detection threshold)
  makes an image with no visible structure, a dark screen of sensor noise, look blurred
  rather than fine-grained.
- :class:`VisibleContrast` (``visible-contrast``, the model of the first round of issue #16):
  the CSF-weighted RMS contrast, the "visible contrast energy" of Watson & Ahumada (2005,
  J. Vis. 5:717). It peaks at focus too, but it scales with the tissue's own contrast, so a
  "sharp enough" level learned on one patch of tissue is not reached on a paler one.

The operator discriminates the natural logarithm of either quantity with a Weber fraction.
The spectrum is computed on the frame binned to at most ``MAX_PX`` pixels a side (the display
and the eye's optics pass little above the CSF's high-frequency cut-off anyway), cropped to a
side whose only prime factors are 2, 3 and 5 (a fast FFT), with a Hann window against edge
leakage.
"""

from __future__ import annotations

import math

import numpy as np

from pcle_cli.jit import kernel

#: Largest side of the image the percept is computed on (2x2 binning until it fits).
MAX_PX = 256
#: Floor of the mean luminance in the contrast normalisation (a black screen has no contrast).
LUMINANCE_FLOOR = 1e-6
#: Visible contrast below this floors the log percept of :class:`VisibleContrast` (a blank screen).
CONTRAST_FLOOR = 1e-4
#: Normalised fine-to-coarse energy below this floors the log percept of :class:`NormalisedBlur`.
RATIO_FLOOR = 1e-4
#: Log percept of :class:`VisibleContrast` the operator expects of a sharp frame before
#: familiarisation (replaced by the learned levels): a visible contrast of ~0.1.
VISIBLE_CONTRAST_PRIOR_BEST = math.log(0.1)
#: Log percept of :class:`NormalisedBlur` expected of a sharp frame before familiarisation: the
#: fine band holding about half the coarse band's visible energy.
NORMALISED_BLUR_PRIOR_BEST = 0.5 * math.log(0.5)
#: numpy's FFT writes into a given array from numpy 2.0 on (the declared minimum is 1.26).
_RFFT_OUT = np.lib.NumpyVersion(np.__version__) >= "2.0.0"
#: Sharpness models by profile name (``operator.sharpness_model``).
MODELS: tuple[str, ...] = ("normalised-blur", "visible-contrast")


def mannos_sakrison_csf(f_cpd: np.ndarray) -> np.ndarray:
    """Contrast sensitivity at spatial frequency ``f_cpd`` [cycles/degree] (Mannos & Sakrison 1974)."""
    f = np.asarray(f_cpd, dtype=float)
    return 2.6 * (0.0192 + 0.114 * f) * np.exp(-((0.114 * f) ** 1.1))


def _smooth_side(n: int) -> int:
    """The largest ``m <= n`` whose only prime factors are 2, 3 and 5."""
    for m in range(n, 0, -1):
        k = m
        for p in (2, 3, 5):
            while k % p == 0:
                k //= p
        if k == 1:
            return m
    return 1


class _WeightedSpectrum:
    """CSF-weighted power spectrum of the Weber contrast of a displayed image (shared early vision).

    Parameters
    ----------
    display_field_deg
        Visual angle the displayed image subtends at the operator's eye [deg].
    """

    def __init__(self, display_field_deg: float) -> None:
        if not (math.isfinite(display_field_deg) and display_field_deg > 0):
            raise ValueError(f"display_field_deg must be > 0, got {display_field_deg}")
        self.display_field_deg = float(display_field_deg)
        self._in_shape: tuple[int, ...] | None = None
        self._shape: tuple[int, int] = (0, 0)
        self._weight = np.zeros((0, 0))
        self._freq = np.zeros((0, 0))
        self._window = np.zeros((0, 0))
        #: The window's two 1-D Hann factors (the kernels form ``win_y[i] * win_x[j]``, the
        #: window's own product, instead of reading the 2-D table).
        self._win_y, self._win_x = np.zeros(0), np.zeros(0)
        self._norm = 1.0
        #: Per-shape buffers of the look's kernels: the windowed contrast, its half-plane
        #: spectrum, the weight x normalisation of each coefficient and its band (see _prepare).
        self._contrast = np.zeros((0, 0))
        self._spec = np.zeros((0, 0), dtype=np.complex128)
        self._weight_norm = np.zeros((0, 0))
        self._band = np.zeros((0, 0), dtype=np.int8)
        #: A frame of the prepared shape binned exactly once (2x2) before its crop at
        #: (_top, _left) of the binned image: the look's first kernel bins it on the way.
        self._one_bin = False
        self._top, self._left = 0, 0

    def _prepare(self, in_shape: tuple[int, ...], shape: tuple[int, int], field_deg: float) -> None:
        h, w = shape
        fy = np.fft.fftfreq(h)[:, None] * (h / field_deg)  # cycles/deg
        fx = np.fft.rfftfreq(w)[None, :] * (w / field_deg)
        freq = np.hypot(fx, fy)
        csf = mannos_sakrison_csf(freq)
        csf[0, 0] = 0.0  # the mean carries no contrast
        # rfft2 keeps half the spectrum: every column but the first (and the Nyquist one of an
        # even width) stands for two conjugate coefficients.
        mult = np.full(csf.shape, 2.0)
        mult[:, 0] = 1.0
        if w % 2 == 0:
            mult[:, -1] = 1.0
        self._win_y, self._win_x = np.hanning(h), np.hanning(w)
        win = self._win_y[:, None] * self._win_x[None, :]
        # Parseval: sum |F|^2 / (h w) = sum x^2; divided by the window's mean power and the pixel count.
        self._norm = 1.0 / (float(np.mean(win**2)) * (h * w) ** 2)
        self._weight = mult * csf**2
        self._freq = freq
        self._window = win
        self._shape = shape
        self._in_shape = in_shape
        # The same product as weighted_power forms per look (weight x norm), once per shape.
        self._weight_norm = self._weight * self._norm
        self._contrast = np.zeros(shape)
        self._spec = np.zeros(csf.shape, dtype=np.complex128)
        self._band = np.zeros(csf.shape, dtype=np.int8)
        self._on_prepare()

    def _on_prepare(self) -> None:
        """Hook for the models' per-shape tables (called after the spectrum's are built)."""

    def _binned(self, image: np.ndarray) -> np.ndarray:
        """The image binned 2x2 until its sides fit :data:`MAX_PX` (prepares the tables of its shape).

        A frame that needs no binning is returned as it is (float32 or float64: the kernels
        read it in float64, as the conversion would give).
        """
        img = np.asarray(image)
        if img.ndim != 2 or min(img.shape) < 4:
            raise ValueError(f"a sharpness percept needs a 2-D image of at least 4x4 px, got shape {img.shape}")
        if img.dtype != np.float64 and img.dtype != np.float32:
            img = img.astype(np.float64)
        field_deg = self.display_field_deg  # (a cropped odd row or column of a binned frame is ignored)
        if max(img.shape) > MAX_PX:
            img = img.astype(np.float64, copy=False)
        levels = 0
        while max(img.shape) > MAX_PX:
            h, w = (img.shape[0] // 2) * 2, (img.shape[1] // 2) * 2
            img = img[:h, :w]
            img = 0.25 * (img[0::2, 0::2] + img[1::2, 0::2] + img[0::2, 1::2] + img[1::2, 1::2])
            levels += 1
        if self._in_shape != np.shape(image):
            h, w = img.shape
            hs, ws = _smooth_side(h), _smooth_side(w)
            self._prepare(np.shape(image), (hs, ws), field_deg * ws / w)
            self._one_bin = levels == 1
            self._top, self._left = (h - hs) // 2, (w - ws) // 2
        return img

    def _spectrum(self, image: np.ndarray) -> np.ndarray:
        """The half-plane spectrum of the windowed Weber contrast (a buffer, overwritten by the next look)."""
        img = image
        if (self._one_bin and type(img) is np.ndarray and img.shape == self._in_shape
                and (img.dtype == np.float32 or img.dtype == np.float64)):
            # The common case (a 512 x 512 frame): binned, cropped and windowed in one pass.
            _binned_windowed_contrast(img, self._top, self._left, self._win_y, self._win_x, self._contrast)
        else:
            img = self._binned(image)
            h, w = self._shape
            top, left = (img.shape[0] - h) // 2, (img.shape[1] - w) // 2
            _windowed_contrast(img, top, left, self._win_y, self._win_x, self._contrast)
        if _RFFT_OUT:
            return np.fft.rfft2(self._contrast, out=self._spec)
        return np.fft.rfft2(self._contrast)

    def weighted_power(self, image: np.ndarray) -> np.ndarray:
        """CSF-weighted power of each (half-plane) spatial frequency, normalised so they sum to the contrast energy."""
        spec = self._spectrum(image)
        return (spec.real**2 + spec.imag**2) * self._weight_norm


class VisibleContrast(_WeightedSpectrum):
    """CSF-weighted RMS contrast of a displayed image (Watson & Ahumada 2005).

    Parameters
    ----------
    display_field_deg
        Visual angle the displayed image subtends at the operator's eye [deg].
    """

    #: Log percept of an empty screen.
    no_image = math.log(CONTRAST_FLOOR)
    #: Log percept expected of a sharp frame before familiarisation.
    prior_best = VISIBLE_CONTRAST_PRIOR_BEST

    def __call__(self, image: np.ndarray) -> float:
        """Visible (CSF-weighted RMS) contrast of ``image``, a 2-D luminance array (>= 0)."""
        energy = _total_energy(self._spectrum(image), self._weight_norm)
        return math.sqrt(max(energy, 0.0))

    def log_percept(self, image: np.ndarray) -> float:
        """``ln`` of the visible contrast (floored at :data:`CONTRAST_FLOOR`): the discriminated quantity."""
        return math.log(max(self(image), CONTRAST_FLOOR))


class NormalisedBlur(_WeightedSpectrum):
    """Contrast-normalised fine-to-coarse visible contrast energy (the default percept).

    Parameters
    ----------
    display_field_deg
        Visual angle the displayed image subtends at the operator's eye [deg].
    split_cpd
        Spatial frequency separating the fine band (above) from the coarse band (the two
        octaves below) [cycles/deg].
    normalisation_contrast
        Semi-saturation contrast ``sigma`` of the divisive normalisation (RMS contrast, 1).
    """

    #: Log percept of an empty screen.
    no_image = 0.5 * math.log(RATIO_FLOOR)
    #: Log percept expected of a sharp frame before familiarisation.
    prior_best = NORMALISED_BLUR_PRIOR_BEST

    def __init__(self, display_field_deg: float, split_cpd: float, normalisation_contrast: float) -> None:
        super().__init__(display_field_deg)
        if not (math.isfinite(split_cpd) and split_cpd > 0):
            raise ValueError(f"split_cpd must be > 0, got {split_cpd}")
        if not (math.isfinite(normalisation_contrast) and normalisation_contrast >= 0):
            raise ValueError(f"normalisation_contrast must be >= 0, got {normalisation_contrast}")
        self.split_cpd = float(split_cpd)
        self.sigma2 = float(normalisation_contrast) ** 2
        self._fine = np.zeros((0, 0), dtype=bool)
        self._coarse = np.zeros((0, 0), dtype=bool)

    def _on_prepare(self) -> None:
        f = self._freq
        self._fine = f >= self.split_cpd
        self._coarse = (f >= self.split_cpd / 4.0) & (f < self.split_cpd)
        self._band[...] = 0
        self._band[self._fine] = 1
        self._band[self._coarse] = 2

    def energies(self, image: np.ndarray) -> tuple[float, float]:
        """Visible contrast energy of the fine and of the coarse band of ``image``."""
        return _band_energies(self._spectrum(image), self._weight_norm, self._band)

    def __call__(self, image: np.ndarray) -> float:
        """``E_fine / (sigma^2 + E_coarse)`` of ``image``, a 2-D luminance array (>= 0)."""
        fine, coarse = self.energies(image)
        return fine / (self.sigma2 + coarse) if self.sigma2 + coarse > 0 else 0.0

    def log_percept(self, image: np.ndarray) -> float:
        """``ln`` of the normalised fine-to-coarse visible contrast (floored): the discriminated quantity."""
        return 0.5 * math.log(max(self(image), RATIO_FLOOR))


# ---------------------------------------------------------------------- kernels of one look


@kernel
def _windowed_contrast(img: np.ndarray, top: int, left: int, win_y: np.ndarray, win_x: np.ndarray,
                       out: np.ndarray) -> None:
    """``out = (crop - mean) / max(mean, LUMINANCE_FLOOR) * window``, the crop ``out.shape`` at (top, left).

    The window is the outer product ``win_y[i] * win_x[j]`` (formed here, the same product).

    The crop's mean is a float64 sum in four interleaved partial sums (numpy sums pairwise:
    the two differ by rounding).
    """
    h, w = out.shape
    s0, s1, s2, s3 = 0.0, 0.0, 0.0, 0.0
    w4 = w - w % 4
    for i in range(h):
        row = img[top + i, left:left + w]
        for j in range(0, w4, 4):
            s0 += row[j]
            s1 += row[j + 1]
            s2 += row[j + 2]
            s3 += row[j + 3]
        for j in range(w4, w):
            s0 += row[j]
    mean = ((s0 + s1) + (s2 + s3)) / (h * w)
    scale = max(mean, LUMINANCE_FLOOR)
    for i in range(h):
        row = img[top + i, left:left + w]
        wy = win_y[i]
        o = out[i]
        for j in range(w):
            o[j] = (row[j] - mean) / scale * (wy * win_x[j])


@kernel
def _binned_windowed_contrast(img: np.ndarray, top: int, left: int, win_y: np.ndarray, win_x: np.ndarray,
                              out: np.ndarray) -> None:
    """:func:`_windowed_contrast` of ``img`` binned 2x2 once, without the binned image.

    Pixel (i, j) of the binned image is ``0.25 * (((a + b) + c) + d)`` of the four float64
    values ``img[2i, 2j]``, ``img[2i+1, 2j]``, ``img[2i, 2j+1]``, ``img[2i+1, 2j+1]``, the sum
    of the numpy binning in its order, written into ``out``; then :func:`_windowed_contrast` of
    ``out`` in place (the same partial sums and window): the same bits.
    """
    h, w = out.shape
    for i in range(h):
        r0 = img[2 * (top + i)]
        r1 = img[2 * (top + i) + 1]
        o = out[i]
        for j in range(w):
            k = 2 * (left + j)
            o[j] = 0.25 * (((np.float64(r0[k]) + np.float64(r1[k])) + np.float64(r0[k + 1])) + np.float64(r1[k + 1]))
    _windowed_contrast(out, 0, 0, win_y, win_x, out)  # in place: each pixel is read before it is written


@kernel
def _band_energies(spec: np.ndarray, weight_norm: np.ndarray, band: np.ndarray) -> tuple[float, float]:
    """Weighted power ``|F|^2 weight_norm`` summed over band 1 (fine) and band 2 (coarse).

    Two interleaved partial sums per band (even and odd columns), added at the end.
    """
    h, w = spec.shape
    f0, f1, c0, c1 = 0.0, 0.0, 0.0, 0.0
    for i in range(h):
        for j in range(w):
            z = spec[i, j]
            p = (z.real * z.real + z.imag * z.imag) * weight_norm[i, j]
            b = band[i, j]
            if j & 1:
                if b == 1:
                    f1 += p
                elif b == 2:
                    c1 += p
            elif b == 1:
                f0 += p
            elif b == 2:
                c0 += p
    return f0 + f1, c0 + c1


@kernel
def _total_energy(spec: np.ndarray, weight_norm: np.ndarray) -> float:
    """Weighted power ``|F|^2 weight_norm`` summed over every coefficient (two interleaved sums)."""
    h, w = spec.shape
    s0, s1 = 0.0, 0.0
    for i in range(h):
        for j in range(w):
            z = spec[i, j]
            p = (z.real * z.real + z.imag * z.imag) * weight_norm[i, j]
            if j & 1:
                s1 += p
            else:
                s0 += p
    return s0 + s1


def sharpness_model(name: str, display_field_deg: float, split_cpd: float,
                    normalisation_contrast: float) -> VisibleContrast | NormalisedBlur:
    """The percept named ``name`` (one of :data:`MODELS`) at the given viewing scale."""
    if name == "normalised-blur":
        return NormalisedBlur(display_field_deg, split_cpd, normalisation_contrast)
    if name == "visible-contrast":
        return VisibleContrast(display_field_deg)
    raise ValueError(f"unknown sharpness model {name!r}; choose one of {', '.join(MODELS)}")
