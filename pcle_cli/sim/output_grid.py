"""The pCLE imaging model rendered at the output grid (``imaging.bundle_model: gaussian``).

The full model (:mod:`pcle_cli.sim.imaging`) integrates the optical image over 30,000 cores,
re-emits each core as a spot, adds detector noise per detector pixel, removes the core pattern
with a Gaussian, divides by the flat field, crops the square inscribed in the bundle and bins
it. Every step before the noise is linear, and after the core removal the honeycomb is gone:
what reaches the processed frame is the optical image blurred by the bundle, times the field
profile, plus noise whose variance follows the signal. This module renders that directly on
the processed frame's grid (181 x 181 px of 2.34 um for the default profile), with the same
optics and the same texture pyramid:

1. **Optics and bundle as one Gaussian.** The defocus blur of the full model
   (:meth:`PcleImager.blur_sigma_um`) is added in quadrature to the bundle's own blur: the
   core-removal Gaussian (``SIGMA_PER_SPACING`` x the core spacing), the core's integration
   disc (sigma = radius / 2), the re-emitted spot, and the output pixel's box (the 2 x 2 bin).
   The tissue is sampled from the coarsest pyramid level that still resolves that blur on a
   grid of 2^j output pixels, blurred by the remainder, smeared by the motion line, and brought
   to the output grid by bilinear up-sampling.
2. **Field maps, precomputed.** After flat-fielding, the cores' transmissions cancel and what
   is left of the bundle's light path is the field profile (vignetting) and the centre-peaked
   non-confocal glow (carrying the mean of the optical image): two fixed maps on the output grid.
3. **Noise from a pre-filtered bank.** Shot and read noise are one Gaussian of variance
   ``signal + read_noise_e^2`` per detector pixel; after the core-removal filter and the bin its
   spatial correlation is that of filtered white noise. A bank of standard normals at the
   detector's pixel pitch is filtered by the same Gaussian and binned once; each frame takes a
   window of it at seeded offsets and scales it per pixel by ``sqrt(a s + (a r)^2)``, with ``s``
   the processed signal, ``r`` the read noise and ``a = 1 / (full_scale_e x flat)`` (``flat``
   the mean response of the bundle to a uniform target, from its spot size and lattice).

Steps 1 (sampling, blur, motion, up-sampling) run in OpenCV on buffers kept per grid (its
separable float32 filters are faster here than a compiled loop); the per-pixel tail of steps 2
and 3 (maps, noise scaling, black level, clip) is one compiled kernel, :func:`_frame_tail`.

What it does not draw: the residual honeycomb ripple and the transmission pattern of
individual cores, aliasing of tissue detail finer than the core lattice, the raw frame. Raw
output (``imaging.raw_output``) and ``imaging.core_removal: none`` always use the full model.
The calibration of both models against the paper's CR targets, and why this one is the
default, is in docs/performance.md.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from pcle_cli.jit import kernel
from pcle_cli.sim.filters import filter_sparse, line_kernel

#: The owning :class:`~pcle_cli.sim.imaging.PcleImager` (not imported: it imports this module).
Imager = Any

#: Stream ids for ``default_rng([seed, STREAM, ...])``: the pre-filtered bank and the per-frame offsets.
GRID_BANK_STREAM = 0x0154
GRID_FRAME_STREAM = 0xF4A4
#: Intrinsic blur (sigma, in level pixels) of a box-averaged level sampled bilinearly (as the full model).
LEVEL_SIGMA_PX = 0.55
#: Residual blur kept on the sampling grid (grid pixels), as the full model's pyramid choice.
MIN_RESIDUAL_PX = 2.0
#: Frames per block of pre-drawn noise-window offsets.
OFFSET_BLOCK_N = 1024


def spot_sum_px(sigma_px: float, cutoff: float = 0.02, sub_n: int = 16) -> float:
    """Mean total of a core's re-emitted spot over the detector pixels (the full model's spot).

    The full model writes ``exp(-d^2 / (2 sigma^2))`` into every pixel whose value exceeds
    ``cutoff``; the mean over core positions within a pixel is taken on a ``sub_n`` x
    ``sub_n`` grid of sub-pixel offsets (deterministic).
    """
    reach = int(math.ceil(sigma_px * math.sqrt(2.0 * math.log(1.0 / cutoff)))) + 1
    off = (np.arange(sub_n) + 0.5) / sub_n - 0.5
    px = np.arange(-reach, reach + 1, dtype=float)
    dx = px[None, :, None, None] - off[:, None, None, None]
    dy = px[None, None, :, None] - off[None, None, None, :]
    spot = np.exp(-(dx**2 + dy**2) / (2.0 * sigma_px**2))
    spot = np.where(spot > cutoff, spot, 0.0)
    return float(spot.sum(axis=(1, 2)).mean())


def bundle_maps(imager: Imager) -> np.ndarray:
    """``(2, n, n)`` float32: the full model's processed frame of uniform light, and of the glow.

    Built once from the full bundle of the imager's seed (its sparse operators, about a second)
    and kept in the disk cache (:mod:`pcle_cli.sim.disk_cache`), keyed by the seed, the imaging
    profile section and the code that builds them (the full model's module, the filters and this
    function: a change to the rest of the renderer keeps the cache). Noise-free and per unit
    photon count: ``field`` is the core-integrated, re-emitted, core-removed, flat-fielded, cropped and binned
    image of a uniform target of 1 (no glow); ``glow`` the same of the glow alone per unit mean.
    """
    import hashlib
    import inspect
    from pathlib import Path

    from pcle_cli.sim import filters
    from pcle_cli.sim.disk_cache import cache_key, cached_array

    imager_cls = type(imager)  # the full model's class, without importing its module here (no cycle)

    n = imager.out_px
    cfg = imager.cfg
    # The maps depend on the full model's code and this function, not on the rest of the renderer.
    code = hashlib.sha256(Path(inspect.getfile(imager_cls)).read_bytes() + inspect.getsource(bundle_maps).encode()
                          + Path(filters.__file__).read_bytes()).hexdigest()[:16]
    key = cache_key(kind="bundle_maps", code=code, seed=imager.seed,
                    imaging=cfg.model_dump(mode="json", exclude={"bundle_model"}))

    def build() -> np.ndarray:
        full = imager_cls(cfg.model_copy(update={"bundle_model": "full"}), imager.seed)
        return np.stack([full.uniform_response(glow=False), full.uniform_response(glow=True)])

    return cached_array("bundle_maps", key, 2 * n * n, build).reshape(2, n, n)


class OutputGridRenderer:
    """Renders the imager's processed frames on the output grid (see the module docstring).

    Parameters
    ----------
    imager : the owning :class:`~pcle_cli.sim.imaging.PcleImager` (its profile section,
        texture, optics and seed; its ``texture`` attribute is read at every frame).
    """

    def __init__(self, imager: Imager) -> None:
        from pcle_cli.focus.bundle import SIGMA_PER_SPACING  # the project's core-removal width

        self.imager = imager
        cfg = imager.cfg
        self.n = n = imager.out_px
        b = cfg.output_bin_n
        #: Output pixel (um) and its size in detector pixels.
        self.px_um = imager.px_um * b
        s = imager.spacing_px
        removal_px = SIGMA_PER_SPACING * s
        r_core = 0.5 * cfg.core_diameter_frac * s
        spot_px = max(0.35, 0.5 * r_core)  # the full model's re-emitted spot
        bundle_var_px2 = removal_px**2 + (0.5 * r_core) ** 2 + spot_px**2 + (b * b - 1) / 12.0
        #: sigma of the bundle's blur (um, tissue plane): removal, core disc, spot and bin in quadrature.
        self.bundle_sigma_um = math.sqrt(bundle_var_px2) * imager.px_um
        # Field maps on the output grid: the full model's processed response to uniform light
        # through its own bundle (field profile, flat-field residual of the cores), and to the glow.
        maps = bundle_maps(imager)
        self.field = np.ascontiguousarray(maps[0])
        self.glow = np.ascontiguousarray(maps[1]) if cfg.glow_frac > 0.0 else None
        # Flat field: mean detector response to a uniform target (spot total per lattice cell).
        cell_px2 = s * s * math.sqrt(3.0) / 2.0
        flat = spot_sum_px(spot_px) / cell_px2
        self.a = 1.0 / (cfg.full_scale_e * flat)
        self._ar2_f32 = np.float32((self.a * cfg.read_noise_e) ** 2)
        self._black_f32 = np.float32(cfg.black_level_e / cfg.full_scale_e)
        self._glow_or_empty = self.glow if self.glow is not None else np.empty((0, 0), np.float32)
        # Pre-filtered bank: white noise at the detector pitch, the removal Gaussian, the bin.
        rng = np.random.default_rng([imager.seed, GRID_BANK_STREAM])
        big = 2 * n * b
        z = rng.standard_normal((big, big), dtype=np.float32)
        z = cv2.GaussianBlur(z, (0, 0), removal_px, borderType=cv2.BORDER_REFLECT)
        if b > 1:
            z = cv2.resize(z, (2 * n, 2 * n), interpolation=cv2.INTER_AREA)
        self._bank = np.ascontiguousarray(z, dtype=np.float32)
        self._offset_block: tuple[int, list[list[int]]] = (-1, [])
        self._grids: dict[tuple[int, int], dict[str, object]] = {}

    # ------------------------------------------------------------------ sampling

    def total_sigma_um(self, distance_m: float) -> float:
        """Optics and bundle blur in quadrature (um, tissue plane)."""
        return math.hypot(self.imager.blur_sigma_um(distance_m), self.bundle_sigma_um)

    def _choose(self, sigma_um: float) -> tuple[int, int]:
        """(grid factor exponent j, texture level k) for a total blur."""
        j = 0
        while sigma_um / (self.px_um * (2 << j)) >= MIN_RESIDUAL_PX and (self.n >> (j + 1)) >= 8:
            j += 1
        tex = self.imager.texture
        grid_um = self.px_um * (1 << j)
        k = 0
        while k + 1 < len(tex.levels) and tex.level_px_m(k + 1) * 1e6 <= grid_um * (1.0 + 1e-9):
            k += 1
        return j, k

    def _grid(self, j: int, k: int) -> dict[str, object]:
        key = (j, k)
        g = self._grids.get(key)
        if g is None:
            f = 1 << j
            n = self.n
            m = n if f == 1 else int(math.ceil(n / f)) + 2
            big = m * f
            o = (big - n) // 2
            c_out = (n - 1) / 2.0
            g_c = c_out if f == 1 else (c_out + o + 0.5) / f - 0.5  # grid coordinate of the output centre
            g = {"f": f, "m": m, "o": o, "g_c": g_c, "warp": np.empty((m, m), np.float32),
                 "blur": np.empty((m, m), np.float32), "motion": np.empty((m, m), np.float32),
                 "up": np.empty((big, big), np.float32) if f > 1 else None, "scratch": {}, "warp_key": None,
                 "optical_key": None, "optical_out": None}
            self._grids[key] = g
        return g

    def optical(self, distance_m: float, xy_m: np.ndarray, roll_rad: float, speed_m_s: np.ndarray) -> np.ndarray:
        """The blurred tissue (optics, bundle, motion) on the output grid; a view into reused buffers."""
        img, o = self._optical(distance_m, xy_m, roll_rad, speed_m_s)
        n = self.n
        return img[o:o + n, o:o + n]

    def _optical(self, distance_m: float, xy_m: np.ndarray, roll_rad: float,
                 speed_m_s: np.ndarray) -> tuple[np.ndarray, int]:
        """:meth:`optical` as a reused C-contiguous buffer and the offset of the frame's window in it."""
        tex = self.imager.texture
        sigma_um = self.total_sigma_um(distance_m)
        j, k = self._choose(sigma_um)
        g = self._grid(j, k)
        f, m = int(g["f"]), int(g["m"])  # type: ignore[call-overload]
        grid_um = self.px_um * f
        level_um = tex.level_px_m(k) * 1e6
        warp_key = (tex, float(xy_m[0]), float(xy_m[1]), float(roll_rad))
        # A lens at rest (same pose, distance and speed as this grid's last frame): the same image,
        # still in this grid's buffers (about a sixth of a trial's frames).
        optical_key = (warp_key, sigma_um, float(speed_m_s[0]), float(speed_m_s[1]))
        if g["optical_key"] == optical_key:
            return g["optical_out"]  # type: ignore[return-value]
        g["optical_key"] = None  # the buffers are about to change
        img = g["warp"]
        if g["warp_key"] != warp_key:
            cx, cy = tex.to_level_px(xy_m, k)
            scale = grid_um / level_um
            ca, sa = math.cos(roll_rad), math.sin(roll_rad)
            g_c = float(g["g_c"])  # type: ignore[arg-type]
            a = np.array([[scale * ca, -scale * sa, 0.0], [scale * sa, scale * ca, 0.0]])
            a[0, 2] = cx - (a[0, 0] + a[0, 1]) * g_c
            a[1, 2] = cy - (a[1, 0] + a[1, 1]) * g_c
            cv2.warpAffine(tex.levels[k], a, (m, m), dst=img, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REFLECT101)
            g["warp_key"] = warp_key
        intrinsic_um = (LEVEL_SIGMA_PX if k > 0 else 0.35) * level_um
        resid_px = math.sqrt(max(0.0, sigma_um**2 - intrinsic_um**2)) / grid_um
        if resid_px > 0.2:
            img = cv2.GaussianBlur(img, (0, 0), resid_px, dst=g["blur"], borderType=cv2.BORDER_REFLECT)
        speed = math.hypot(float(speed_m_s[0]), float(speed_m_s[1]))
        length_px = speed * self.imager.cfg.exposure_s * 1e6 / grid_um
        if length_px > 0.5:
            ang = math.atan2(float(speed_m_s[1]), float(speed_m_s[0])) - roll_rad
            img = filter_sparse(img, line_kernel(length_px, ang), g["motion"], g["scratch"])  # type: ignore[arg-type]
        out = (img, 0)
        if f > 1:
            img = cv2.resize(img, (m * f, m * f), dst=g["up"], interpolation=cv2.INTER_LINEAR)
            out = (img, int(g["o"]))  # type: ignore[call-overload]
        g["optical_key"], g["optical_out"] = optical_key, out
        return out

    def _offsets(self, frame_index: int) -> tuple[int, int]:
        block, row = divmod(frame_index, OFFSET_BLOCK_N)
        if self._offset_block[0] != block:
            frng = np.random.default_rng([self.imager.seed, GRID_FRAME_STREAM, block])
            self._offset_block = (block, frng.integers(0, self.n, (OFFSET_BLOCK_N, 2)).tolist())
        o1, o2 = self._offset_block[1][row]
        return o1, o2

    # ------------------------------------------------------------------ render

    def render(self, distance_m: float, xy_m: np.ndarray, roll_rad: float, speed_m_s: np.ndarray,
               frame_index: int) -> np.ndarray:
        """One processed frame (a new float32 array in [0, 1])."""
        im = self.imager
        cfg = im.cfg
        img, io = self._optical(distance_m, xy_m, roll_rad, speed_m_s)
        gain = cfg.photons_peak_e * im.collection(distance_m) / cfg.full_scale_e
        o1, o2 = self._offsets(frame_index)
        n = self.n
        out = np.empty((n, n), np.float32)
        # glow scale: the mean of the optical image (OpenCV's float64 sum, as before the kernel) x gain
        glow_gain = cv2.mean(img[io:io + n, io:io + n])[0] * gain if self.glow is not None else 0.0
        _frame_tail(img, io, self.field, self._glow_or_empty, glow_gain, self._bank, o1, o2, gain, self.a,
                    self._ar2_f32, self._black_f32, out)
        return out


@kernel
def _frame_tail(img: np.ndarray, io: int, field: np.ndarray, glow: np.ndarray, glow_gain: float, bank: np.ndarray,
                o1: int, o2: int, gain: float, a: float, ar2: np.float32, black: np.float32,
                out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The per-pixel tail of a frame in one pass: field and glow maps, noise, black level, clip.

    ``img`` is the optical image: a C-contiguous buffer (so that the loops vectorise) whose
    ``n`` x ``n`` window at ``(io, io)`` is the frame's. With ``sig = gain img field`` (plus
    ``glow_gain glow``, ``glow_gain`` the window's mean times ``gain``), ``out = clip(sig +
    sqrt(max(a sig + ar2, 0)) bank[o1 + i, o2 + j] - black, 0, 1)``, in float32 as the OpenCV
    calls it replaces (the scale factors rounded to float32, the products in the same order). A
    ``glow`` of size 0 means no glow. Against the OpenCV passes (whose scaleAdd is a fused multiply-add)
    a pixel differs by at most two float32 units in the last place (tests/test_kernels_frames.py).
    """
    n = out.shape[0]
    gain32 = np.float32(gain)
    a32 = np.float32(a)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    alpha = np.float32(glow_gain)
    for i in range(n):
        r_img = img[io + i, io:io + n]
        r_field = field[i]
        r_bank = bank[o1 + i, o2:o2 + n]
        r_out = out[i]
        if glow.size > 0:
            r_glow = glow[i]
            for j in range(n):
                r_out[j] = r_glow[j] * alpha + gain32 * r_img[j] * r_field[j]
        else:
            for j in range(n):
                r_out[j] = gain32 * r_img[j] * r_field[j]
        for j in range(n):
            s = r_out[j]
            v = s * a32 + ar2
            v = v if v > zero else zero
            x = np.sqrt(v) * r_bank[j] + s - black
            x = x if x > zero else zero
            r_out[j] = x if x < one else one
