"""Seeded fluorescent tissue-paper texture for the pCLE imaging model (DESIGN §6).

The phantom's retina is tissue paper stained with acriflavine (paper §IV): a felt of
thin cellulose fibres that fluoresce bright on a dark background, with the cloudy
"formation" (flocs of higher fibre density, about a millimetre across) that paper has.
:class:`TissueTexture` draws one large texture per seed at about 1 um/px over the whole
reachable retina (tissue coordinates in metres, origin at the posterior pole), so that no
tiling is visible along any path inside it, and keeps an image pyramid (box-averaged
levels 2^k um/px) for the imaging model's defocus blur.

Drawing the default texture takes seconds, so :func:`cached_texture` keeps it on disk under
the user's cache directory (:mod:`pcle_cli.sim.disk_cache`), keyed by the seed, every
parameter, this module's source and the numpy and OpenCV versions: a later process maps the
same bytes instead of drawing them again, and touches only the pages it samples.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

#: Stream id of the texture in ``default_rng([seed, STREAM])``.
TEXTURE_STREAM = 0x7E57


@dataclass(frozen=True)
class TextureSpec:
    """Parameters of the fibre felt.

    Attributes
    ----------
    extent_m : side of the square patch centred on the pole.
    px_m : texture pixel size.
    fibre_density_per_mm2 : fibre length (mm) per mm^2 of the main fibres.
    fibril_ratio : length of thin fibrils per length of main fibres.
    floc_scale_m : correlation length of the paper formation (density flocs).
    floc_contrast : relative density modulation of the flocs (0 = uniform paper).
    background : fluorescence of the stained matrix between fibres (fibres ~ 0.4-1).
    """

    extent_m: float = 6.4e-3
    px_m: float = 1.0e-6
    fibre_density_per_mm2: float = 22.0
    fibril_ratio: float = 0.8
    floc_scale_m: float = 0.4e-3
    floc_contrast: float = 0.5
    background: float = 0.04
    grain_contrast: float = 0.5
    grain_um: float = 0.7


class TissueTexture:
    """A seeded fibrous fluorescent texture with a box-averaged pyramid.

    Parameters
    ----------
    seed : the run seed; the same seed always gives the same texture.
    spec : the felt parameters.

    Attributes
    ----------
    levels : ``levels[k]`` is the texture averaged over 2^k x 2^k pixels (float32,
        values in [0, 1]); level 0 is the full-resolution texture.
    """

    def __init__(self, seed: int, spec: TextureSpec = TextureSpec(), levels: list[np.ndarray] | None = None) -> None:
        self.seed = int(seed)
        self.spec = spec
        self.size_px = int(round(spec.extent_m / spec.px_m))
        if levels is not None:  # the drawn pyramid, e.g. mapped from the disk cache
            if [lv.shape for lv in levels] != level_shapes(self.size_px):
                raise ValueError("TissueTexture: levels do not match the spec's pyramid")
            self.levels = list(levels)
            return
        base = _draw_felt(self.seed, spec, self.size_px)
        self.levels = [base]
        while min(self.levels[-1].shape) > 64:
            prev = self.levels[-1]
            h, w = prev.shape[0] // 2, prev.shape[1] // 2
            self.levels.append(cv2.resize(prev[: 2 * h, : 2 * w], (w, h), interpolation=cv2.INTER_AREA))

    def level_px_m(self, k: int) -> float:
        """Pixel size of pyramid level ``k`` in metres."""
        return self.spec.px_m * (1 << k)

    def to_level_px(self, xy_m: tuple[float, float] | np.ndarray, k: int) -> tuple[float, float]:
        """Tissue coordinates (m, origin at the patch centre) -> (col, row) pixel of level ``k``.

        Pixel centres sit at integer coordinates; level ``k`` pixel ``i`` covers base
        pixels ``2^k i .. 2^k (i+1) - 1``.
        """
        px = self.level_px_m(k)
        half = self.spec.extent_m / 2.0
        col = (float(xy_m[0]) + half) / px - 0.5
        row = (float(xy_m[1]) + half) / px - 0.5
        return col, row


def _draw_felt(seed: int, spec: TextureSpec, size_px: int) -> np.ndarray:
    """Draw the fibre felt: gently curved fibres in additive layers, modulated by flocs."""
    rng = np.random.default_rng([seed, TEXTURE_STREAM])
    px_um = spec.px_m * 1e6
    area_mm2 = (size_px * spec.px_m * 1e3) ** 2
    floc = _floc_field(rng, spec, size_px)

    n_layers = 4
    layers = [np.zeros((size_px, size_px), np.float32) for _ in range(n_layers)]
    kinds = (
        # (mean length mm, width um (lognormal median, sigma), brightness range, share of length)
        (1.2, (14.0, 0.45), (0.45, 1.0), 1.0),
        (0.35, (3.0, 0.35), (0.25, 0.6), spec.fibril_ratio),
    )
    shift = 4  # cv2 sub-pixel bits
    scale = float(1 << shift)
    for mean_len_mm, (w_med_um, w_sig), (b_lo, b_hi), share in kinds:
        total_len_mm = spec.fibre_density_per_mm2 * area_mm2 * share
        n = int(total_len_mm / mean_len_mm)
        # Accept fibre centres with a probability that follows the floc density.
        cx = rng.uniform(0, size_px, 3 * n)
        cy = rng.uniform(0, size_px, 3 * n)
        dens = floc[np.clip(cy.astype(int), 0, size_px - 1), np.clip(cx.astype(int), 0, size_px - 1)]
        keep = rng.uniform(0, dens.max(), 3 * n) < dens
        cx, cy = cx[keep][:n], cy[keep][:n]
        n = cx.size
        length_px = rng.gamma(3.0, mean_len_mm / 3.0, n) * 1e3 / px_um
        theta = rng.uniform(0, np.pi, n)
        curl = rng.normal(0.0, 0.6, n)  # total bend over the fibre length, rad
        width_px = np.maximum(1.0, rng.lognormal(np.log(w_med_um), w_sig, n) / px_um)
        bright = rng.uniform(b_lo, b_hi, n)
        layer_of = rng.integers(0, n_layers, n)
        n_seg = 6
        s = np.linspace(-0.5, 0.5, n_seg + 1)
        for i in range(n):
            ang = theta[i] + curl[i] * s
            step = length_px[i] / n_seg
            dx = np.cos(ang) * step
            dy = np.sin(ang) * step
            x = cx[i] + np.concatenate(([0.0], np.cumsum(dx[:-1]))) - 0.5 * np.sum(dx[:-1])
            y = cy[i] + np.concatenate(([0.0], np.cumsum(dy[:-1]))) - 0.5 * np.sum(dy[:-1])
            pts = np.round(np.stack([x, y], axis=1) * scale).astype(np.int32)
            cv2.polylines(layers[layer_of[i]], [pts], False, float(bright[i]),
                          thickness=max(1, int(round(width_px[i]))), lineType=cv2.LINE_AA, shift=shift)
    del floc
    # From here on every step writes into the layers' buffers: a fresh array of this size costs
    # more in page faults than its arithmetic (on this project's machine about 1.5 s of system
    # time per GB; the same values as the out-of-place expressions, tests/test_imaging.py).
    felt = layers[0]
    for lay in layers[1:]:
        felt += lay
    # Round the fibre cross-sections (cylinders) and soften to the staining's diffusion.
    cv2.GaussianBlur(felt, (0, 0), 1.2 / px_um, dst=felt)
    # Stacked fibres add up but the stain saturates: a soft knee, felt / (1 + felt).
    np.multiply(felt, 1.2, out=felt)
    knee = np.add(felt, 1.0, out=layers[1])
    np.divide(felt, knee, out=felt)
    # Granular stain uptake along the cellulose micro-fibrils: fine, tissue-fixed grain.
    if spec.grain_contrast > 0:
        grain = rng.standard_normal((size_px, size_px), dtype=np.float32, out=layers[2])
        cv2.GaussianBlur(grain, (0, 0), spec.grain_um / px_um, dst=grain)
        grain *= np.float32(spec.grain_contrast / max(float(grain[:512, :512].std()), 1e-6))
        grain += 1.0
        np.maximum(grain, 0.0, out=grain)
        felt *= grain
        np.minimum(felt, 1.0, out=felt)
    felt *= 1.0 - spec.background
    felt += spec.background
    return felt.astype(np.float32, copy=False)


def _floc_field(rng: np.random.Generator, spec: TextureSpec, size_px: int) -> np.ndarray:
    """Fibre-density modulation of the paper formation: smooth, positive, mean about 1."""
    coarse = max(8, int(size_px * spec.px_m / (spec.floc_scale_m / 4)))
    noise = rng.standard_normal((coarse, coarse)).astype(np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), 2.0, borderType=cv2.BORDER_REFLECT)
    noise /= max(float(noise.std()), 1e-6)
    field = cv2.resize(noise, (size_px, size_px), interpolation=cv2.INTER_CUBIC)
    # clip(1 + c field, 0.05) in place (float32 throughout, as the expression)
    np.multiply(field, np.float32(spec.floc_contrast), out=field)
    np.add(field, np.float32(1.0), out=field)
    return np.maximum(field, np.float32(0.05), out=field)


def level_shapes(size_px: int) -> list[tuple[int, int]]:
    """Shapes of the pyramid levels of a ``size_px`` square texture (halved while above 64 px)."""
    shapes = [(size_px, size_px)]
    while min(shapes[-1]) > 64:
        h, w = shapes[-1]
        shapes.append((h // 2, w // 2))
    return shapes


@functools.lru_cache(maxsize=1)
def _code_tag() -> str:
    """What the drawn bytes depend on besides seed and spec: this module's code and the libraries."""
    src = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]
    return f"{src}-numpy{np.__version__}-opencv{cv2.__version__}"


@functools.lru_cache(maxsize=4)
def cached_texture(seed: int, spec: TextureSpec = TextureSpec()) -> TissueTexture:
    """The texture of ``seed``: once per process, and from the disk cache across processes.

    The cached pyramid is the drawn one byte for byte (a read-only memory map of it).
    """
    from pcle_cli.sim.disk_cache import cache_key, cached_array

    size_px = int(round(spec.extent_m / spec.px_m))
    shapes = level_shapes(size_px)
    total = sum(h * w for h, w in shapes)
    key = cache_key(kind="texture", code=_code_tag(), seed=int(seed), spec=asdict(spec))
    flat = cached_array("textures", key, total,
                        lambda: np.concatenate([lv.reshape(-1) for lv in TissueTexture(seed, spec).levels]))
    levels, start = [], 0
    for h, w in shapes:
        levels.append(flat[start:start + h * w].reshape(h, w))
        start += h * w
    return TissueTexture(seed, spec, levels=levels)
