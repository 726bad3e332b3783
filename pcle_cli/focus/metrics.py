"""No-reference image-quality metrics of the paper's §II: CR, MBM, CPBD, PIQE, BRISQUE, intensity.

Every metric takes a 2-D grey image (or colour, converted with BT.601 luma) of any numeric
dtype. Integer images are divided by their full scale, float images are taken as being in
[0, 1] (see :mod:`pcle_cli.focus.imageio`). Metrics whose published definitions use 8-bit
grey levels (CPBD block contrast, PIQE, BRISQUE) work on that [0, 1] image times 255.

Orientation as the authors defined them (DESIGN §5.8; the paper reports MBM and CPBD the
other way round): CR higher is sharper, MBM (mean edge width, px) lower is sharper, CPBD
higher is sharper, PIQE and BRISQUE (0-100) lower is better.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import cv2
import numpy as np

from pcle_cli.errors import ImageError
from pcle_cli.focus.cr import cr
from pcle_cli.focus.imageio import as_gray_float
from pcle_cli.jit import kernel

# OpenCV's parallel Canny traces edges within stripes of rows, so its edge map (and so MBM and
# CPBD) depends on how many threads OpenCV runs: pcle runs it on one thread, and the scores of
# a frame are the same on every machine. (It costs nothing here: on 2 cores a trial runs as fast
# with one OpenCV thread and uses about 30 % less CPU.)
cv2.setNumThreads(1)

# --- shared edge machinery (Marziliano widths on vertical edges) -----------------------

#: Canny as MATLAB's edge(I, 'canny') sets it up by default: Gaussian sigma sqrt(2), the high
#: threshold at the 70th percentile of the gradient magnitude, the low one at 0.4 of it.
CANNY_SIGMA_PX = math.sqrt(2.0)
CANNY_NOT_EDGE_FRACTION = 0.7
CANNY_LOW_RATIO = 0.4


def _gray(image: np.ndarray) -> np.ndarray:
    g = as_gray_float(image)
    if g.shape[0] < 3 or g.shape[1] < 3:
        raise ImageError(f"image too small for edge metrics: {g.shape}, need at least 3x3")
    return g


def percentile_linear(values: np.ndarray, q: float) -> float:
    """``float(np.percentile(values, q))`` (method "linear") of a float array, by one partition.

    NumPy's own call costs about 40 us on the 2,116 values of a frame's gradient sample, most
    of it in Python; this takes the two order statistics around the virtual index
    ``(n - 1) q / 100`` with one ``np.partition`` (and the largest value, as NumPy does, which
    is NaN when any value is) and interpolates as NumPy's ``_lerp`` does: in the array's
    dtype, from ``b`` when the weight is at least 0.5. The same value, bit for bit, for float32
    and float64 samples of any size (``tests/test_metrics_percentile.py``); other dtypes, and
    ``q`` outside [0, 100], go to NumPy.
    """
    arr = np.asarray(values)
    n = arr.size
    if arr.dtype not in (np.float32, np.float64) or n == 0 or not 0.0 <= q <= 100.0:
        return float(np.percentile(arr, q))
    vi = (n - 1) * (float(q) / 100.0)  # NumPy: (n - 1) * true_divide(q, 100)
    prev = math.floor(vi)
    if vi >= n - 1:
        prev = nxt = n - 1
    else:
        nxt = prev + 1
    part = np.partition(arr.reshape(-1), sorted({0, prev, nxt, n - 1}))
    if math.isnan(part[n - 1]):
        return math.nan
    a, b = part[prev], part[nxt]  # scalars of the array's dtype
    t = vi - prev
    diff = b - a
    return float(b - diff * (1 - t) if t >= 0.5 else a + diff * t)


def canny_vertical_edges(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (edge mask, horizontal gradient g_x) for the vertical Canny edges of ``img``.

    The thresholds are relative to the image's own gradient distribution, so the edge map is
    invariant to a positive intensity gain and to an offset. "Vertical" means the gradient is
    within 45 degrees of the x axis (|g_x| >= |g_y|), as Marziliano et al. measure widths
    along rows.
    """
    smooth = cv2.GaussianBlur(img, (0, 0), CANNY_SIGMA_PX, borderType=cv2.BORDER_REPLICATE)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    lo_x, hi_x, _, _ = cv2.minMaxLoc(gx)
    lo_y, hi_y, _, _ = cv2.minMaxLoc(gy)
    peak = max(-lo_x, hi_x, -lo_y, hi_y)
    lo_i, hi_i, _, _ = cv2.minMaxLoc(img)
    empty = np.zeros(img.shape, dtype=bool)
    if not math.isfinite(peak) or peak <= 1e-6 * max(abs(lo_i), abs(hi_i), 1e-30):
        return empty, gx
    scale = 32000.0 / peak
    dx = cv2.multiply(gx, scale).astype(np.int16)
    dy = cv2.multiply(gy, scale).astype(np.int16)
    mag = cv2.magnitude(gx, gy)
    high = percentile_linear(mag[::4, ::4], 100.0 * CANNY_NOT_EDGE_FRACTION) * scale  # 1/16 sample
    if high <= 0.0:
        return empty, gx
    edges = cv2.Canny(dx, dy, CANNY_LOW_RATIO * high, high, L2gradient=True)
    vertical = cv2.compare(np.abs(gx), np.abs(gy), cv2.CMP_GE)
    return cv2.bitwise_and(edges, vertical) > 0, gx


def edge_widths(img: np.ndarray, edges: np.ndarray, gx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marziliano edge widths (px) at the edge pixels with a non-zero g_x: (rows, cols, widths).

    From each edge pixel, walk left and right along the row while the intensity keeps
    strictly rising (falling) in the direction of the gradient's sign; the width is the
    distance between the two local extrema where the walks stop. A step is the difference
    of two neighbours in the image's dtype; a flat or reversed step (or a NaN), or the end
    of the row, stops a walk. The search for the edge pixels and the walks run in one compiled
    kernel (:func:`_edge_widths`; :func:`_walk_widths` for masks of another shape).
    """
    img = np.ascontiguousarray(img)
    mask = np.ascontiguousarray(edges, dtype=bool)
    grad = np.ascontiguousarray(gx)
    if mask.ndim != 2 or mask.shape != img.shape or grad.shape != img.shape:  # not the usual call: NumPy
        rows, cols = np.nonzero(edges)
        g = gx[rows, cols]
        keep = g != 0
        rows, cols, g = rows[keep], cols[keep], g[keep]
        widths = np.zeros(rows.size, dtype=np.float64)
        if rows.size:
            _walk_widths(img, rows, cols, g > 0, widths)
        return rows, cols, widths
    # One pass: the edge pixels in row-major order (np.nonzero's), those with g_x != 0, their widths.
    n = int(np.count_nonzero(mask))
    rows = np.empty(n, dtype=np.intp)
    cols = np.empty(n, dtype=np.intp)
    widths = np.empty(n, dtype=np.float64)
    k = _edge_widths(img, mask, grad, rows, cols, widths)
    return rows[:k], cols[:k], widths[:k]


@kernel
def _edge_widths(img: np.ndarray, mask: np.ndarray, gx: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                 widths: np.ndarray) -> int:  # pragma: no cover - compiled
    """:func:`edge_widths` on 2-D arrays of one shape: fill the first k entries, return k.

    The same pixels in the same (row-major) order as ``np.nonzero(mask)`` filtered by
    ``gx != 0``, and the same walks as :func:`_walk_widths` (measured: about 15 against 90 us for
    NumPy's nonzero, gather and filter on a 181 x 181 frame).
    """
    h, w = mask.shape
    k = 0
    for r in range(h):
        row_m = mask[r]
        row_g = gx[r]
        row = img[r]
        for c in range(w):
            if not row_m[c]:
                continue
            g = row_g[c]
            if g == 0:
                continue
            rows[k] = r
            cols[k] = c
            widths[k] = _width_at(row, c, g > 0)
            k += 1
    return k


@kernel
def _width_at(row: np.ndarray, c: int, up: bool) -> int:  # pragma: no cover - compiled
    """The run of rising (``up``) or falling steps ``row[j + 1] - row[j]`` through column ``c``.

    Right: j = c, c + 1, ... while the steps rise (fall) strictly; left: the same for j = c - 1,
    c - 2, ...; the width is the two runs together.
    """
    w = row.shape[0]
    n = 0
    if up:
        j = c
        while j < w - 1 and row[j + 1] - row[j] > 0:
            n += 1
            j += 1
        j = c - 1
        while j >= 0 and row[j + 1] - row[j] > 0:
            n += 1
            j -= 1
    else:
        j = c
        while j < w - 1 and row[j + 1] - row[j] < 0:
            n += 1
            j += 1
        j = c - 1
        while j >= 0 and row[j + 1] - row[j] < 0:
            n += 1
            j -= 1
    return n


@kernel
def _walk_widths(img: np.ndarray, rows: np.ndarray, cols: np.ndarray, up: np.ndarray,
                 widths: np.ndarray) -> None:  # pragma: no cover - compiled
    """Fill ``widths[q]``: :func:`_width_at` of pixel q (``up[q]``: rising)."""
    for q in range(rows.size):
        widths[q] = _width_at(img[rows[q]], cols[q], up[q])


# --- the metrics ------------------------------------------------------------------------

def mbm(image: np.ndarray) -> float:
    """Marziliano blur metric: mean width (px) of the vertical edges; lower is sharper.

    Edges from Canny (see :func:`canny_vertical_edges`), widths between the local extrema
    on each side along the row (Marziliano et al., ICIP 2002). Invariant to a positive
    intensity gain and offset. An image without vertical edges (constant, or blurred flat)
    has no edge width: NaN at every size (``pcle score`` shows "n/a (no edges)"; the mean MBM
    of a run leaves such frames out). It used to return the image width, so that a flat
    3x5 image scored 5 and a black 512x512 one 512.
    """
    img = _gray(image)
    _, _, widths = edge_widths(img, *canny_vertical_edges(img))
    if widths.size == 0:
        return float("nan")
    return float(widths.mean())


#: CPBD constants (Narvekar & Karam, IEEE TIP 2011 / QoMEX 2009).
CPBD_BLOCK_PX = 64
CPBD_EDGE_BLOCK_FRACTION = 0.002
CPBD_BETA = 3.6
CPBD_P_JNB = 0.63
CPBD_CONTRAST_SPLIT = 50.0


def cpbd(image: np.ndarray) -> float:
    """Cumulative probability of blur detection in [0, 1]; higher is sharper.

    The image (x 255) is cropped to whole 64x64 blocks (partial blocks at the right and
    bottom are left out) and edges are found on the crop; a block with more than 0.2 % Canny vertical-edge
    pixels is an edge block; its just-noticeable-blur width is 5 px when its contrast
    (max - min grey level) is <= 50, else 3 px; each of its edge pixels of width w has
    P_blur = 1 - exp(-|w / w_JNB|^3.6); CPBD is the fraction of those with P_blur <= 0.63.
    Invariant to an intensity offset (not to gain: the JNB widths depend on contrast).
    An image without edge blocks returns 0.0 (no sharp edge detected).
    """
    img = _gray(image) * np.float32(255.0)
    b = CPBD_BLOCK_PX
    hb, wb = img.shape[0] // b, img.shape[1] // b
    if hb == 0 or wb == 0:
        raise ImageError(f"CPBD needs at least a {b}x{b} image, got {img.shape}")
    img = np.ascontiguousarray(img[: hb * b, : wb * b])
    rows, cols, widths = edge_widths(img, *canny_vertical_edges(img))
    block = (rows // b) * wb + cols // b
    n_edges = np.bincount(block, minlength=hb * wb)
    is_edge_block = n_edges > CPBD_EDGE_BLOCK_FRACTION * b * b
    if not is_edge_block.any():
        return 0.0
    tiles = img.reshape(hb, b, wb, b)
    contrast = (tiles.max(axis=(1, 3)) - tiles.min(axis=(1, 3))).ravel()
    w_jnb = np.where(contrast <= CPBD_CONTRAST_SPLIT, 5.0, 3.0)[block]
    counted = is_edge_block[block]
    p_blur = 1.0 - np.exp(-np.abs(widths[counted] / w_jnb[counted]) ** CPBD_BETA)
    return float(np.count_nonzero(p_blur <= CPBD_P_JNB) / p_blur.size)


#: PIQE constants (Venkatanath et al., NCC 2015, and the reference MATLAB ``piqe``): 16x16 blocks,
#: activity threshold 0.1 on the block's MSCN variance, noticeable distortion when a 6-pixel
#: segment of a block border has MSCN standard deviation below 0.1, MSCN and score constant C = 1.
PIQE_BLOCK_PX = 16
PIQE_ACTIVITY_THRESHOLD = 0.1
PIQE_IMPAIRED_THRESHOLD = 0.1
PIQE_SEGMENT_PX = 6
PIQE_C = 1.0


def _mscn(img255: np.ndarray) -> np.ndarray:
    """Mean-subtracted contrast-normalised coefficients (7x7 Gaussian, sigma 7/6, replicated border, C = 1)."""
    f = np.asarray(img255, dtype=np.float64)
    mu = cv2.GaussianBlur(f, (7, 7), 7.0 / 6.0, borderType=cv2.BORDER_REPLICATE)
    mu2 = cv2.GaussianBlur(f * f, (7, 7), 7.0 / 6.0, borderType=cv2.BORDER_REPLICATE)
    sigma = np.sqrt(np.abs(mu2 - mu * mu))
    return (f - mu) / (sigma + PIQE_C)


def piqe(image: np.ndarray) -> float:
    """Perception-based image quality evaluator, 0 (best) to 100 (worst), as MATLAB's ``piqe`` computes it.

    The image (full scale 1) is scaled to 0-255 and rounded to grey levels, padded to a
    multiple of 16 by replicating its last row and column, and turned into MSCN coefficients
    with C = 1. A 16x16 block is spatially active when its MSCN variance ``v`` exceeds 0.1.
    An active block shows noticeable distortion when a 6-pixel segment of one of its borders
    has MSCN standard deviation below 0.1 (its score then gains ``1 - v``), and noise when its
    MSCN standard deviation exceeds twice the centre-surround deviation ratio beta (its score
    gains ``v``). Score = 100 (sum of the block scores + C) / (active blocks + C); a flat image
    has no active blocks and scores 100.

    Two details follow the reference code rather than a loose reading of the paper: a
    distorted block adds ``1 - v``, not 1 (as the reference code pools it; adding 1 made every score
    too high and saturated blurred fibre-bundle frames at 100), and the block "surround" of
    the noise criterion leaves out columns 8 and 10 (1-based), as MATLAB's two successive
    column deletions do. The ``pypiqe`` port additionally divides the image by its maximum
    before scaling to 255; MATLAB (and pcle) use the full scale of the image's type, so a dim
    frame is not stretched.
    """
    img = np.round(as_gray_float(image).astype(np.float64) * 255.0)
    b = PIQE_BLOCK_PX
    pad_r, pad_c = (-img.shape[0]) % b, (-img.shape[1]) % b
    if pad_r or pad_c:
        img = np.pad(img, ((0, pad_r), (0, pad_c)), mode="edge")
    hb, wb = img.shape[0] // b, img.shape[1] // b
    m = _mscn(img)
    blk = m.reshape(hb, b, wb, b).swapaxes(1, 2)  # (hb, wb, b, b)
    var = blk.reshape(hb, wb, b * b).var(axis=2, ddof=1)
    active = var > PIQE_ACTIVITY_THRESHOLD
    n_active = int(active.sum())
    if n_active == 0:
        return 100.0
    a = blk[active]  # (n, b, b)
    v = var[active]
    # noticeable distortion: a low-spread segment on any border
    borders = np.stack([a[:, 0, :], a[:, -1, :], a[:, :, 0], a[:, :, -1]], axis=1)  # (n, 4, b)
    seg = np.lib.stride_tricks.sliding_window_view(borders, PIQE_SEGMENT_PX, axis=2)
    impaired = (seg.std(axis=3, ddof=1) < PIQE_IMPAIRED_THRESHOLD).any(axis=(1, 2))
    # noise: centre (the two middle columns) vs surround deviation
    c1 = b // 2 - 1
    centre = a[:, :, c1:c1 + 2].reshape(len(a), -1)
    surround_cols = [j for j in range(b) if j not in (c1, c1 + 2)]  # MATLAB: delete col 8, then col 9 of the rest
    surround = a[:, :, surround_cols].reshape(len(a), -1)
    s_sur = surround.std(axis=1, ddof=1)
    cen_sur = np.divide(centre.std(axis=1, ddof=1), s_sur, out=np.zeros_like(s_sur), where=s_sur > 0)
    sigma = np.sqrt(v)
    denom = np.maximum(sigma, cen_sur)
    beta = np.divide(np.abs(sigma - cen_sur), denom, out=np.zeros_like(denom), where=denom > 0)
    noisy = sigma > 2.0 * beta
    dist = float(((1.0 - v) * impaired).sum() + (v * noisy).sum())
    return float(100.0 * (dist + PIQE_C) / (n_active + PIQE_C))


BRISQUE_MISSING = "BRISQUE needs the optional extra: pip install 'pcle[brisque]'"


@lru_cache(maxsize=1)
def _brisque_model() -> object:
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from brisque import BRISQUE
    except Exception:  # ImportError, or a broken install of its dependencies
        raise ImageError(BRISQUE_MISSING) from None
    return BRISQUE()


def brisque_available() -> bool:
    """True when the optional ``brisque`` package imports."""
    try:
        _brisque_model()
    except ImageError:
        return False
    return True


def brisque(image: np.ndarray) -> float:
    """BRISQUE (Mittal et al. 2012) with the trained model of the PyPI ``brisque`` package.

    Roughly 0 (best) to 100 (worst). The package's own ``score`` fails on NumPy >= 2
    (it calls ``float`` on 1-element arrays), so pcle runs the package's feature extraction
    and SVR model itself, on the grey image in [0, 1] as the package's ``rgb2gray`` gives it.

    Raises
    ------
    ImageError
        When the optional extra is absent: install ``pcle[brisque]``.
    """
    model = _brisque_model()
    img = np.clip(_gray(image).astype(np.float64), 0.0, 1.0)
    if float(img.max() - img.min()) <= 0.0:
        raise ImageError("BRISQUE of a constant image is undefined (no local statistics)")
    feats = model.calculate_brisque_features(img, kernel_size=7, sigma=7 / 6)  # type: ignore[attr-defined]
    small = cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_CUBIC)
    feats_small = model.calculate_brisque_features(small, kernel_size=7, sigma=7 / 6)  # type: ignore[attr-defined]
    flat = np.array([float(np.asarray(f, dtype=np.float64).reshape(-1)[0]) for f in (*feats, *feats_small)])
    if not np.isfinite(flat).all():
        raise ImageError("BRISQUE features are undefined for this image (too little texture)")
    score = float(model.calculate_image_quality_score(flat))  # type: ignore[attr-defined]
    if not math.isfinite(score):
        raise ImageError("BRISQUE score is undefined for this image")
    return score


def intensity(image: np.ndarray) -> float:
    """Mean intensity as a fraction of full scale (uint8 / 255, uint16 / 65535, float as is)."""
    return float(cv2.mean(as_gray_float(image))[0])


def cr_metric(image: np.ndarray) -> float:
    """CR (:func:`pcle_cli.focus.cr.cr`) of a grey or colour image."""
    arr = np.asarray(image)
    return cr(arr if arr.ndim == 2 else as_gray_float(arr))


#: Metric name -> function, in the order tables show them.
METRICS: dict[str, Callable[[np.ndarray], float]] = {
    "cr": cr_metric,
    "mbm": mbm,
    "cpbd": cpbd,
    "piqe": piqe,
    "brisque": brisque,
    "intensity": intensity,
}

#: Direction of each metric: +1 higher is better, -1 lower is better.
BETTER: dict[str, int] = {"cr": 1, "mbm": -1, "cpbd": 1, "piqe": -1, "brisque": -1, "intensity": 0}
