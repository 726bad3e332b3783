"""The pCLE imaging model at 60 Hz: probe pose over the tissue -> fibre-bundle image.

Physical story (DESIGN §6, paper §II), in the order light takes:

1. **Tissue.** The stained tissue-paper texture (:mod:`pcle_cli.sim.texture`) is sampled
   under the probe: lateral position in tissue coordinates, the sampling grid rotated by
   the probe roll.
2. **Defocus.** The distal micro-lens images the plane at ``focus_distance_um`` onto the
   bundle face. A tissue point at distance ``d`` is seen through the collection cone of
   half-angle ``theta`` (``defocus_slope = tan(theta)``), which cuts the tissue plane in a
   disc of radius ``tan(theta) |d - d_opt|`` (geometric optics). The blur is modelled as a
   Gaussian with sigma = half that radius, added in quadrature to the diffraction/core
   floor ``psf_floor_um``. Blur is applied on a box-averaged pyramid level of the
   texture so that the cost does not grow with the blur.
3. **Motion.** Lateral speed within the exposure of one frame smears the tissue along the
   motion direction: a line kernel of length ``|v| * exposure_s``.
4. **Light collection.** Collected fluorescence falls with distance as
   ``1 / (1 + (d / collection_d0_um)^2)`` (solid angle of the lens seen from the tissue),
   rising towards contact and saturating there (front-focus: bright and blurred).
   Across the field, the GRIN micro-lens vignettes and the cores' numerical aperture
   rolls off: the light reaching a core at radius ``r`` of the bundle (radius ``R``) is
   ``1 - vignetting_edge_frac (r / R)^2`` of the axial value. On top of the confocal
   image, out-of-focus fluorescence reaches the cores non-confocally (inter-core
   coupling, the well-known background of fibre-bundle confocal systems): a smooth,
   centre-peaked glow (Gaussian of ``glow_sigma_frac R``) carrying ``glow_frac`` of the
   mean collected light. Neither profile is in the bundle's flat-field frame (recorded
   through the bundle alone), so the pipeline does not flatten them. Their smooth
   large-scale gradients have a 9-tap blur of 1 (a linear ramp is unchanged by the moving
   average) and drive CR towards 0 once defocus has removed the tissue's fine structure,
   while in focus the fibres' edges dominate.
5. **Bundle.** 30,000 cores on a jittered hexagonal lattice over the field of view
   (a disc); each core integrates the light over its own area (an exact sparse
   integration operator built once) and re-emits it as a small spot on the detector;
   cores differ in transmission; the cladding is dark.
6. **Detector.** Shot noise (Gaussian with variance = signal, in photo-electrons) and
   read noise (Gaussian, ``read_noise_e``), independent, so drawn as one Gaussian of
   variance signal + read_noise_e^2: a window of a pre-drawn bank of standard normals at
   offsets from a stream of the seed and the frame index; the result is
   scaled by ``full_scale_e`` and clipped to [0, 1]. ``photons_peak_e`` is the count at
   a core-spot centre for texture value 1 at contact: the default (5e6) gives a mean of
   about 4e5 photo-electrons per detector pixel in focus over the 1/60 s frame (a confocal
   line-scan camera; half of it the glow), about 8e4 per pixel at 2.34 mm.
7. **Processing** (unless ``raw_output``): the bundle's core pattern is removed with the
   same Gaussian filter as ``pcle score`` (:func:`pcle_cli.focus.bundle.remove_cores`
   with the known core spacing), normalised by the filtered transmission map of the
   bundle (the flat-field frame every pCLE system records), the frame is **cropped to
   the square inscribed in the bundle disc** (side ``frame_px / sqrt(2)``, 362 px for 512)
   and **binned** ``output_bin_n`` x ``output_bin_n`` (INTER_AREA; default 2, so the
   processed frame is **181 x 181 px** at 2.34 um/px): the cores sample the tissue at one
   core spacing (2.8 px), so the resolution is about two spacings and binning loses no
   tissue detail, while it lowers the per-pixel noise. CR and the other metrics are
   computed on this whole frame, which is tissue only. The raw output stays 512 x 512.

Cost (the World renders every 60 Hz frame): for the processed output only the work
window is computed, the inscribed square plus the core-removal filter's margin (378 px
of 512); the cores and their operators are restricted to it. Every step before the
noise is linear and is kept in the cheapest space: the glow (a multiple of the mean
light), the photon count and the axial collection act on the core vector; the bilinear
up-sampling of a coarse pyramid level and the crop to the window are folded into a
per-level sparse integration operator, built once; flat-field division and scaling are
one multiply by a precomputed field of the crop; buffers are preallocated. The detector
noise and the core removal run on the read window only (the crop plus the reach of
OpenCV's kernel, 374 px). Each level keeps its last texture warp (reused while only the
distance or the velocity changes) and the imager its last core light (reused for repeated
inputs, a probe at rest); both give the values a fresh computation gives.

Calibration (``pcle sweep``, default profile, seeds 0-3): the blur sigma
``hypot(psf_floor_um, defocus_slope |d - d_opt| / 2)`` with the 1.2 um floor and a
collection half-angle of tan 0.048 sets the peak CR (about 0.59-0.63) and the in-focus
band (190-230 um); the fibres' 10-20 um structure keeps back-focus at 1.16 mm above T1;
beyond 2 mm the defocused texture, the field profile and the glow are smooth and CR
stays below 0.08. No CR value is looked up anywhere.

Distances <= 0 mean contact: the lens touches the tissue (d = 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:  # the annotations' names only: scipy.sparse is imported where the full core model is built
    import scipy.sparse as sp

from pcle_cli.profile import ImagingConfig
from pcle_cli.sim.filters import filter_sparse as _filter_sparse
from pcle_cli.sim.filters import line_kernel as _line_kernel
from pcle_cli.sim.texture import TextureSpec, TissueTexture, cached_texture

#: Stream ids for ``default_rng([seed, STREAM, ...])``.
BUNDLE_STREAM = 0xB0D1
NOISE_BANK_STREAM = 0x0153
FRAME_STREAM = 0xF4A3

#: Intrinsic blur (sigma, in level pixels) of a box-averaged level sampled bilinearly
#: and brought back to the frame by bilinear up-sampling.
_LEVEL_SIGMA_PX = 0.55
#: Residual blur kept at the chosen pyramid level (level pixels).
_MIN_RESIDUAL_PX = 2.0
#: Frames per block of pre-drawn noise-window offsets (one Generator per block).
_OFFSET_BLOCK_N = 1024


def hex_core_spacing_px(frame_px: int, cores_n: int) -> float:
    """Centre spacing of ``cores_n`` cores on a hexagonal lattice filling a disc of ``frame_px``."""
    return frame_px * math.sqrt(math.pi / (2.0 * math.sqrt(3.0) * cores_n))


def crop_side_px(frame_px: int) -> int:
    """Side of the processed frame: the square inscribed in the bundle disc."""
    return int(math.floor(frame_px / math.sqrt(2.0)))


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Convert a float image in [0, 1] to uint8 (rounded, clipped)."""
    return np.clip(np.rint(np.asarray(image, np.float32) * 255.0), 0, 255).astype(np.uint8)


def _remove_cores(img: np.ndarray, spacing_px: float) -> np.ndarray:
    """The project's core removal (Gaussian with sigma from the spacing), fast float32."""
    try:
        from pcle_cli.focus.bundle import remove_cores
    except ImportError:  # bundle.py not in this tree yet: the same Gaussian, privately
        return cv2.GaussianBlur(img, (0, 0), _fallback_sigma(spacing_px), borderType=cv2.BORDER_REFLECT)
    return np.asarray(remove_cores(img, core_spacing_px=spacing_px), dtype=np.float32)


def _fallback_sigma(spacing_px: float) -> float:
    return 0.5 * spacing_px


def _gaussian_radius_px(sigma_px: float) -> int:
    """Radius of the kernel ``cv2.GaussianBlur(float32 image, (0, 0), sigma_px)`` uses.

    OpenCV sizes it as ``cvRound(8 sigma + 1) | 1`` taps for floating-point images
    (round half to even, as Python's ``round``).
    """
    return (int(round(8.0 * sigma_px + 1.0)) | 1) // 2


def _removal_sigma(spacing_px: float) -> float:
    """Sigma (px) of the project's Gaussian core removal for a core spacing."""
    try:
        from pcle_cli.focus.bundle import SIGMA_PER_SPACING
    except ImportError:
        return _fallback_sigma(spacing_px)
    return float(SIGMA_PER_SPACING) * spacing_px


@dataclass(frozen=True)
class _Bundle:
    """Sparse core operators over a square window of the frame."""

    integrate: sp.csr_matrix  # (cores, pixels): mean of the light over each core's area
    emit: sp.csc_matrix  # (pixels, cores): each core's spot x transmission x field profile
    flat: np.ndarray  # filtered response to a uniform target (for normalisation)
    shape: tuple[int, int]


@dataclass(frozen=True)
class _LevelGrid:
    """Sampling grid of one pyramid level and its fixed operators (see ``PcleImager._level_grid``)."""

    factor: int  # grid pixel = factor frame pixels
    m: int  # grid side
    integrate: sp.csr_matrix  # (cores, m*m): core integration of the up-sampled, cropped grid
    mean_weights: np.ndarray  # (m*m,): mean of the up-sampled, cropped grid over the window
    warped: np.ndarray  # (m, m) the texture warped to the grid, kept for the next frame
    warp_key: list[object]  # [inputs of ``warped``]: texture, position, roll
    buf: np.ndarray  # (m, m) working buffers
    buf2: np.ndarray
    scratch: dict[int, np.ndarray]  # reused buffers of the split motion filter


class PcleImager:
    """Render pCLE frames of the tissue texture for a probe distance, position and roll.

    Parameters
    ----------
    cfg : the imaging section of the profile.
    rng : a seed (int) or a ``numpy.random.Generator`` from which the seed of the
        texture, the bundle and the noise streams is drawn.
    """

    def __init__(self, cfg: ImagingConfig, rng: int | np.random.Generator = 0) -> None:
        self.cfg = cfg
        if isinstance(rng, np.random.Generator):
            self.seed = int(rng.integers(0, 2**31 - 1))
        else:
            self.seed = int(rng)
        self.frame_px = cfg.frame_px
        self.px_um = cfg.fov_um / cfg.frame_px
        self.spacing_px = hex_core_spacing_px(cfg.frame_px, cfg.cores_n)
        self.crop_px = crop_side_px(cfg.frame_px)
        #: Side of the processed output frame (the crop binned by ``output_bin_n``).
        self.out_px = self.crop_px // cfg.output_bin_n
        spec = TextureSpec(
            extent_m=cfg.texture_extent_mm * 1e-3,
            px_m=cfg.texture_px_um * 1e-6,
            fibre_density_per_mm2=cfg.fibre_density_per_mm2,
            floc_contrast=cfg.floc_contrast,
            grain_contrast=cfg.grain_contrast,
        )
        self.texture: TissueTexture = cached_texture(self.seed, spec)
        self._frame_index = 0
        #: The output-grid renderer (``bundle_model: gaussian`` on processed output), else ``None``.
        self._grid = None
        if cfg.bundle_model == "gaussian" and not cfg.raw_output and cfg.core_removal == "gaussian":
            from pcle_cli.sim.output_grid import OutputGridRenderer

            self._grid = OutputGridRenderer(self)
            return
        self._offset_block: tuple[int, list[list[int]]] = (-1, [])
        # Work window: the whole frame for raw output; the crop plus a filter margin otherwise.
        margin = int(math.ceil(4.0 * _fallback_sigma(self.spacing_px))) + 2
        self.work_px = cfg.frame_px if cfg.raw_output else min(cfg.frame_px, self.crop_px + 2 * margin)
        self._crop0 = (self.work_px - self.crop_px) // 2
        self._removal_sigma_px = _removal_sigma(self.spacing_px)
        self._bundle = self._build_bundle()
        glow = self._glow_profile()
        #: Glow seen by each core per unit mean of the optical image (core integral of the glow).
        self._core_glow = None if glow is None else (self._bundle.integrate @ glow.ravel()).astype(np.float32)
        # One bank of standard normals: shot (variance = signal) and read noise (variance
        # read_noise_e^2) are independent Gaussians, so their sum is one Gaussian of variance
        # signal + read_noise_e^2 (the same distribution as two fields, half the work).
        bank_rng = np.random.default_rng([self.seed, NOISE_BANK_STREAM])
        self._bank = bank_rng.standard_normal((2 * self.work_px, 2 * self.work_px), dtype=np.float32)
        self._levels: dict[int, _LevelGrid] = {}
        #: (inputs, photo-electrons per core) of the last frame (see :meth:`_core_light`).
        self._last_light: tuple[tuple[object, ...], np.ndarray] | None = None
        n = self.work_px
        c0, side = self._crop0, self.crop_px
        # Read window: the pixels of the work window the output depends on (the whole window
        # for raw output; else the crop plus the reach of OpenCV's core-removal kernel).
        # Noise and core removal are computed on it only; the values are the same.
        if cfg.raw_output:
            r0 = 0
        else:
            reach = _gaussian_radius_px(self._removal_sigma_px) if cfg.core_removal == "gaussian" else 0
            r0 = max(0, c0 - reach)
        self._read = (r0, n - r0)
        n_read = n - 2 * r0
        self._noisy = np.empty((n_read, n_read), np.float32)
        self._filtered = np.empty((n_read, n_read), np.float32)
        scale = 1.0 / cfg.full_scale_e
        if cfg.core_removal == "gaussian":
            # crop / flat * scale as one multiply by a precomputed field
            self._crop_gain = (scale / self._bundle.flat[c0:c0 + side, c0:c0 + side]).astype(np.float32)
        else:
            self._crop_gain = np.full((side, side), scale / float(self._bundle.flat.mean()), np.float32)
        self._cropped = np.empty((side, side), np.float32)

    # ------------------------------------------------------------------ bundle

    def _build_bundle(self) -> _Bundle:
        """Jittered hex lattice of cores; sparse integration and emission operators."""
        import scipy.sparse as sp  # only the full core model needs it (import cost)
        cfg = self.cfg
        rng = np.random.default_rng([self.seed, BUNDLE_STREAM])
        n = self.work_px
        off = (self.frame_px - n) / 2.0  # window origin in frame pixels
        c = (self.frame_px - 1) / 2.0
        s = self.spacing_px
        rows = int(self.frame_px / (s * math.sqrt(3) / 2)) + 3
        cols = int(self.frame_px / s) + 3
        jj, ii = np.meshgrid(np.arange(-cols // 2, cols // 2 + 1), np.arange(-rows // 2, rows // 2 + 1))
        x = c + (jj + 0.5 * (ii % 2)) * s
        y = c + ii * s * math.sqrt(3) / 2
        x = x.ravel() + rng.normal(0.0, cfg.core_jitter_frac * s, x.size)
        y = y.ravel() + rng.normal(0.0, cfg.core_jitter_frac * s, y.size)
        inside = (x - c) ** 2 + (y - c) ** 2 <= (self.frame_px / 2.0) ** 2
        x, y = x[inside] - off, y[inside] - off
        in_win = (x > -2) & (x < n + 1) & (y > -2) & (y < n + 1)
        x, y = x[in_win], y[in_win]
        trans = np.clip(rng.normal(1.0, cfg.core_transmission_sd, x.size), 0.2, None)
        # Field profile (vignetting + NA roll-off), seen by the tissue light, not by the flat.
        r_rel2 = ((x - (c - off)) ** 2 + (y - (c - off)) ** 2) / (self.frame_px / 2.0) ** 2
        field = 1.0 - cfg.vignetting_edge_frac * np.clip(r_rel2, 0.0, 1.0)
        r_core = 0.5 * cfg.core_diameter_frac * s
        # Integration: coverage of each pixel by each core disc, from 4x4 sub-samples.
        sub = (np.arange(4) + 0.5) / 4.0 - 0.5
        rows_i, cols_i, vals_i = [], [], []
        rows_e, cols_e, vals_e, vals_f = [], [], [], []
        reach = int(math.ceil(r_core + 1.5))
        sigma_spot = max(0.35, 0.5 * r_core)
        for dy in range(-reach, reach + 1):
            for dx in range(-reach, reach + 1):
                px_x = np.rint(x).astype(int) + dx
                px_y = np.rint(y).astype(int) + dy
                ok = (px_x >= 0) & (px_x < n) & (px_y >= 0) & (px_y < n)
                sx = px_x[:, None, None] + sub[None, None, :] - x[:, None, None]
                sy = px_y[:, None, None] + sub[None, :, None] - y[:, None, None]
                cover = ((sx**2 + sy**2) <= r_core**2).mean(axis=(1, 2))
                spot = np.exp(-((px_x - x) ** 2 + (px_y - y) ** 2) / (2 * sigma_spot**2))
                k = np.nonzero(ok & (cover > 0))[0]
                rows_i.append(k)
                cols_i.append(px_y[k] * n + px_x[k])
                vals_i.append(cover[k])
                k = np.nonzero(ok & (spot > 0.02))[0]
                rows_e.append(px_y[k] * n + px_x[k])
                cols_e.append(k)
                vals_e.append(spot[k] * trans[k])
                vals_f.append(spot[k] * trans[k] * field[k])
        m = x.size
        integ = sp.csr_matrix((np.concatenate(vals_i), (np.concatenate(rows_i), np.concatenate(cols_i))),
                              shape=(m, n * n), dtype=np.float32)
        norm = np.asarray(integ.sum(axis=1)).ravel()
        norm[norm == 0] = 1.0
        integ = sp.diags((1.0 / norm).astype(np.float32)) @ integ
        emit = sp.csr_matrix((np.concatenate(vals_e), (np.concatenate(rows_e), np.concatenate(cols_e))),
                             shape=(n * n, m), dtype=np.float32)
        flat_raw = (emit @ np.ones(m, np.float32)).reshape(n, n).astype(np.float32)
        flat = _remove_cores(flat_raw, self.spacing_px)
        flat = np.maximum(flat, 1e-3 * float(flat.max()))
        emit_field = sp.csr_matrix((np.concatenate(vals_f), (np.concatenate(rows_e), np.concatenate(cols_e))),
                                   shape=(n * n, m), dtype=np.float32)
        return _Bundle(integ.tocsr(), emit_field.tocsc(), flat.astype(np.float32), (n, n))

    def _glow_profile(self) -> np.ndarray | None:
        """Centre-peaked non-confocal glow on the work window, mean 1 over the bundle disc."""
        if self.cfg.glow_frac <= 0.0:
            return None
        n = self.work_px
        c = (n - 1) / 2.0
        yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
        r_rel2 = ((xx - c) ** 2 + (yy - c) ** 2) / (self.frame_px / 2.0) ** 2
        g = np.exp(-r_rel2 / (2.0 * self.cfg.glow_sigma_frac**2)).astype(np.float32)
        s2 = self.cfg.glow_sigma_frac**2
        disc_mean = 2.0 * s2 * (1.0 - math.exp(-1.0 / (2.0 * s2)))  # mean of g over the unit disc
        return g * np.float32(self.cfg.glow_frac / disc_mean)

    def uniform_response(self, glow: bool = False) -> np.ndarray:
        """The processed frame (noise-free, per unit of ``photons_peak_e x collection / full_scale_e``)
        of uniform light of 1 over the whole bundle, or of the glow alone (per unit mean light).

        The field maps of the output-grid model (:func:`pcle_cli.sim.output_grid.bundle_maps`).
        """
        b = self._bundle
        if glow:
            cores = self._core_glow if self._core_glow is not None else np.zeros(b.emit.shape[1], np.float32)
        else:
            cores = np.ones(b.emit.shape[1], np.float32)
        raw = (b.emit @ cores.astype(np.float32)).reshape(b.shape)
        if self.cfg.core_removal == "gaussian":
            raw = cv2.GaussianBlur(raw, (0, 0), self._removal_sigma_px, borderType=cv2.BORDER_REPLICATE)
        c0, side = self._crop0, self.crop_px
        out = cv2.multiply(raw[c0:c0 + side, c0:c0 + side], self._crop_gain) * np.float32(self.cfg.full_scale_e)
        b_n, o_px = self.cfg.output_bin_n, self.out_px
        if b_n > 1:
            out = cv2.resize(out[:o_px * b_n, :o_px * b_n], (o_px, o_px), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(out, dtype=np.float32)

    # ------------------------------------------------------------------ optics

    def blur_sigma_um(self, distance_m: float) -> float:
        """Total Gaussian blur sigma (um, in the tissue plane) at a lens-tissue distance."""
        d_um = max(0.0, distance_m * 1e6)
        radius_um = self.cfg.defocus_slope * abs(d_um - self.cfg.focus_distance_um)
        return math.hypot(self.cfg.psf_floor_um, 0.5 * radius_um)

    def collection(self, distance_m: float) -> float:
        """Relative collected fluorescence at a distance (1 at contact)."""
        d_um = max(0.0, distance_m * 1e6)
        return 1.0 / (1.0 + (d_um / self.cfg.collection_d0_um) ** 2)

    def _pyramid_level(self, sigma_um: float) -> int:
        """The coarsest texture level that still leaves ``_MIN_RESIDUAL_PX`` of blur to apply."""
        tex = self.texture
        sigma_tex_px = sigma_um / (tex.spec.px_m * 1e6)
        k = 0
        while (k + 1 < len(tex.levels)
               and sigma_tex_px / (1 << (k + 1)) >= math.hypot(_MIN_RESIDUAL_PX, _LEVEL_SIGMA_PX)):
            k += 1
        return k

    def _level_grid(self, k: int) -> _LevelGrid:
        """Sampling grid of pyramid level ``k`` and its operators to the cores (built once per level).

        The optical image is sampled on a grid of ``2^k`` frame pixels, ``m`` x ``m`` with a
        margin, and brought to the work window by bilinear up-sampling (as ``cv2.resize``
        INTER_LINEAR does for an integer factor) and a centred crop. That map is linear, so
        it is folded into the core integration: ``cores = (integrate @ upsample) @ grid``, and
        the window mean (for the glow) is a fixed weight vector over the grid.
        """
        import scipy.sparse as sp  # only the full core model needs it (import cost)
        hit = self._levels.get(k)
        if hit is not None:
            return hit
        n = self.work_px
        f = 1 << k
        m = int(math.ceil(n / f)) + 2
        o = (m * f - n) // 2
        fine = np.arange(n) + o  # window pixel -> up-sampled pixel
        src = (fine + 0.5) / f - 0.5
        x0 = np.floor(src).astype(np.int64)
        w1 = (src - x0).astype(np.float64)
        rows = np.concatenate([np.arange(n), np.arange(n)])
        cols = np.concatenate([x0, np.minimum(x0 + 1, m - 1)])
        vals = np.concatenate([1.0 - w1, w1])
        up_1d = sp.csr_matrix((vals, (rows, cols)), shape=(n, m))
        up = sp.kron(up_1d, up_1d, format="csr")  # (n*n, m*m), row-major pixels
        integrate = (self._bundle.integrate.astype(np.float64) @ up).astype(np.float32).tocsr()
        integrate.eliminate_zeros()
        mean_w = np.asarray(up.sum(axis=0)).ravel() / float(n * n)
        grid = _LevelGrid(f, m, integrate, mean_w.astype(np.float32), np.empty((m, m), np.float32), [None],
                          np.empty((m, m), np.float32), np.empty((m, m), np.float32), {})
        self._levels[k] = grid
        return grid

    def _optical_grid(self, distance_m: float, xy_m: np.ndarray, roll_rad: float,
                      speed_m_s: np.ndarray) -> tuple[np.ndarray, _LevelGrid]:
        """Defocused, motion-blurred tissue image on the level grid (see :meth:`_level_grid`)."""
        sigma_um = self.blur_sigma_um(distance_m)
        tex = self.texture
        k = self._pyramid_level(sigma_um)
        grid = self._level_grid(k)
        m = grid.m
        grid_um = self.px_um * (1 << k)
        scale = grid_um / (tex.level_px_m(k) * 1e6)
        # The warp depends on the pose only: a probe moving along its axis alone reuses it.
        warp_key = (tex, float(xy_m[0]), float(xy_m[1]), float(roll_rad))
        img = grid.warped
        if grid.warp_key[0] != warp_key:
            cx, cy = tex.to_level_px(xy_m, k)
            ca, sa = math.cos(roll_rad), math.sin(roll_rad)
            # Map grid pixel (u, v) about the grid centre to level pixels, rotated by roll.
            u0 = (m - 1) / 2.0
            a = np.array([[scale * ca, -scale * sa, 0.0], [scale * sa, scale * ca, 0.0]])
            a[0, 2] = cx - (a[0, 0] * u0 + a[0, 1] * u0)
            a[1, 2] = cy - (a[1, 0] * u0 + a[1, 1] * u0)
            cv2.warpAffine(tex.levels[k], a, (m, m), dst=img,
                           flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT101)
            grid.warp_key[0] = warp_key
        intrinsic_px = _LEVEL_SIGMA_PX if k > 0 else 0.35
        resid_px = math.sqrt(max(0.0, (sigma_um / grid_um) ** 2 - intrinsic_px**2))
        if resid_px > 0.2:
            img = cv2.GaussianBlur(img, (0, 0), resid_px, dst=grid.buf, borderType=cv2.BORDER_REFLECT)
        # Motion blur: tissue moves by -v relative to the probe; express in the rotated grid.
        speed = float(np.hypot(speed_m_s[0], speed_m_s[1]))
        length_px = speed * self.cfg.exposure_s * 1e6 / grid_um
        if length_px > 0.5:
            ang = math.atan2(float(speed_m_s[1]), float(speed_m_s[0])) - roll_rad
            img = _filter_sparse(img, _line_kernel(length_px, ang), grid.buf2, grid.scratch)
        return img, grid

    def _optical_image(self, distance_m: float, xy_m: np.ndarray, roll_rad: float,
                       speed_m_s: np.ndarray) -> np.ndarray:
        """The optical image on the work window (frame pixels); for inspection and tests."""
        img, grid = self._optical_grid(distance_m, xy_m, roll_rad, speed_m_s)
        n, m, f = self.work_px, grid.m, grid.factor
        if f > 1:
            big = cv2.resize(img, (m * f, m * f), interpolation=cv2.INTER_LINEAR)
            o = (m * f - n) // 2
            return np.ascontiguousarray(big[o:o + n, o:o + n])
        o = (m - n) // 2
        return np.ascontiguousarray(img[o:o + n, o:o + n])

    def _noise_offsets(self, frame_index: int) -> tuple[int, int]:
        """Offsets of frame ``frame_index``'s noise window in the bank (seeded per block of frames)."""
        block, row = divmod(frame_index, _OFFSET_BLOCK_N)
        if self._offset_block[0] != block:
            frng = np.random.default_rng([self.seed, FRAME_STREAM, block])
            self._offset_block = (block, frng.integers(0, self.work_px, (_OFFSET_BLOCK_N, 2)).tolist())
        o1, o2 = self._offset_block[1][row]
        return o1, o2

    def _core_light(self, distance_m: float, xy_m: np.ndarray, roll_rad: float,
                    speed_m_s: np.ndarray) -> np.ndarray:
        """Photo-electrons per core (before the detector noise) for a pose; read-only result.

        Confocal integral + non-confocal glow (proportional to the mean light), times the
        photon count and the axial collection, in core space. A probe at rest renders the
        same pose frame after frame: the last result is kept and reused for the same inputs
        (and the same texture), only the noise differs.
        """
        key = (float(distance_m), float(xy_m[0]), float(xy_m[1]), float(roll_rad),
               float(speed_m_s[0]), float(speed_m_s[1]), self.texture)
        last = self._last_light
        if last is not None and last[0] == key:
            return last[1]
        img, grid = self._optical_grid(distance_m, xy_m, roll_rad, speed_m_s)
        pixels = img.reshape(-1)
        cores = grid.integrate @ pixels
        if self._core_glow is not None:
            if grid.factor == 1:  # the window mean: a plain mean of the grid's centre
                o, n = (grid.m - self.work_px) // 2, self.work_px
                mean = cv2.sumElems(img[o:o + n, o:o + n])[0] / (n * n)
            else:
                mean = float(grid.mean_weights @ pixels)
            cores += np.float32(mean) * self._core_glow
        cores *= np.float32(self.cfg.photons_peak_e * self.collection(distance_m))
        self._last_light = (key, cores)
        return cores

    # ------------------------------------------------------------------ render

    def render(self, distance_m: float, tissue_xy_m: tuple[float, float] | np.ndarray = (0.0, 0.0),
               roll_rad: float = 0.0, lateral_speed_m_s: float | tuple[float, float] | np.ndarray = (0.0, 0.0),
               t_s: float = 0.0) -> np.ndarray:
        """Render one frame.

        Parameters
        ----------
        distance_m : lens-to-tissue distance along the optical axis; <= 0 is contact.
        tissue_xy_m : the tissue point under the optical axis, tissue coordinates.
        roll_rad : probe roll about the optical axis (rotates the view).
        lateral_speed_m_s : lateral velocity of the probe over the tissue during the frame.
        t_s : frame time (recorded for the caller; the noise stream is keyed by the
            frame index, i.e. the number of frames rendered so far by this imager).

        Returns
        -------
        float32 image in [0, 1] (a new array): ``frame_px`` square with the bundle disc
        (raw output), or the tissue-only square inscribed in the disc (processed output).
        """
        cfg = self.cfg
        if not math.isfinite(distance_m):
            distance_m = 1.0  # nothing in range: effectively infinitely far
        xy = np.asarray(tissue_xy_m, dtype=np.float64).reshape(2)
        v = np.asarray(lateral_speed_m_s, dtype=np.float64).ravel()
        if v.size == 1:  # a speed without direction: along the frame's x axis
            v = np.array([float(v[0]), 0.0])
        v = v[:2]
        if self._grid is not None:
            index, self._frame_index = self._frame_index, self._frame_index + 1
            return self._grid.render(distance_m, xy, roll_rad, v, index)
        cores = self._core_light(distance_m, xy, roll_rad, v)
        b = self._bundle
        raw = (b.emit @ cores).reshape(b.shape)  # >= 0: every operator is non-negative
        # Detector noise: a window of the pre-drawn Gaussian bank at a per-frame offset (pixel
        # (i, j) of the work window always meets bank value (o1 + i, o2 + j)), on the read window.
        o1, o2 = self._noise_offsets(self._frame_index)
        self._frame_index += 1
        r0, r1 = self._read
        noisy = raw[r0:r1, r0:r1]
        sd = np.add(noisy, np.float32(cfg.read_noise_e**2), out=self._noisy)
        cv2.sqrt(sd, dst=sd)
        cv2.accumulateProduct(sd, self._bank[o1 + r0:o1 + r1, o2 + r0:o2 + r1], noisy)  # raw += sd * z
        if cfg.raw_output:
            out = noisy * np.float32(1.0 / cfg.full_scale_e)
            return np.clip(out, 0.0, 1.0, out=out)
        proc = noisy
        if cfg.core_removal == "gaussian":
            proc = cv2.GaussianBlur(noisy, (0, 0), self._removal_sigma_px, dst=self._filtered,
                                    borderType=cv2.BORDER_REPLICATE)
        c0, side = self._crop0 - r0, self.crop_px
        out = cv2.multiply(proc[c0:c0 + side, c0:c0 + side], self._crop_gain, dst=self._cropped)
        if cfg.black_level_e > 0.0:
            np.subtract(out, np.float32(cfg.black_level_e / cfg.full_scale_e), out=out)
        b_n = cfg.output_bin_n
        if b_n > 1:
            o_px = self.out_px
            out = cv2.resize(out[:o_px * b_n, :o_px * b_n], (o_px, o_px), interpolation=cv2.INTER_AREA)
        else:
            out = out.copy()
        return np.clip(out, 0.0, 1.0, out=out)


def _bench_render() -> Callable[[], object]:
    cv2.setNumThreads(1)
    imager = PcleImager(ImagingConfig(), 0)
    state = {"i": 0}

    def step() -> np.ndarray:
        # distances 0.4-1.18 mm, a 0.6 mm/s scan over +-2 mm of the tissue (inside the texture,
        # as in a trial: beyond its edge the warp reflects, a slower path), the roll turning
        i = state["i"] = state["i"] + 1
        x_m = 1e-5 * (i % 400) - 2e-3
        return imager.render((0.4 + (i % 40) * 0.02) * 1e-3, (x_m, 0.0), 0.01 * i, (6e-4, 0.0), i / 60.0)

    return step


#: Timed stages for ``pcle bench`` (name -> (setup, description)); ``pcle_cli.bench`` collects them.
BENCH_STAGES = {"render": (_bench_render, "one processed pCLE frame (181x181 of the 512x512 bundle image)")}
