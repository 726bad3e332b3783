"""The frame path's compiled kernels against the OpenCV passes they replaced (issue #15).

- :func:`pcle_cli.focus.cr._cr_sums` (float images): the per-pixel arithmetic is the old one
  (differences, the x9 scaling and the minimum in the image's dtype), only the float64
  summation order differs, so CR agrees to 1e-12. uint8/uint16 images keep the OpenCV
  passes (exact); they are checked here too.
- :func:`pcle_cli.sim.output_grid._frame_tail`: the field/glow maps, noise scaling, black
  level and clip in float32 (the glow's scale from OpenCV's mean, as before); the old code
  used OpenCV's scaleAdd (a fused multiply-add on this machine), so pixels agree within two
  float32 units in the last place.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pcle_cli.focus.cr import cr


def _cr_opencv(image: np.ndarray) -> float:
    """The OpenCV implementation of CR before the kernel (pcle_cli/focus/cr.py at bfb38d2)."""
    f = np.ascontiguousarray(image)
    blurs = []
    for axis in (0, 1):
        n = f.shape[axis]
        if axis == 0:
            p = cv2.copyMakeBorder(f, 5, 4, 0, 0, cv2.BORDER_REPLICATE)
            d_f = cv2.absdiff(f[1:, :], f[:-1, :])
            d_d = cv2.absdiff(p[10:n + 9, :], p[1:n, :])
        else:
            p = cv2.copyMakeBorder(f, 0, 0, 5, 4, cv2.BORDER_REPLICATE)
            d_f = cv2.absdiff(f[:, 1:], f[:, :-1])
            d_d = cv2.absdiff(p[:, 10:n + 9], p[:, 1:n])
        s_f = cv2.sumElems(d_f)[0]
        s_min = cv2.sumElems(cv2.min(cv2.multiply(d_f, 9.0), d_d))[0] / 9
        if s_f <= 0.0:
            return 0.0
        blurs.append(s_min / s_f)
    return float(min(1.0, max(0.0, 1.0 - max(blurs))))


def _images(rng: np.random.Generator, shape: tuple[int, int]) -> list[np.ndarray]:
    base = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 1.3) + 0.02 * rng.random(shape)
    base = (base - base.min()) / max(float(np.ptp(base)), 1e-9)
    return [base.astype(np.float32), base.astype(np.float64), (base * 255).astype(np.uint8),
            (base * 65535).astype(np.uint16)]


@pytest.mark.parametrize("shape", [(181, 181), (64, 97), (2, 2), (3, 12), (12, 3), (9, 9), (10, 8), (1, 5)])
def test_cr_kernel_matches_the_opencv_passes(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    for img in _images(rng, shape):
        if min(shape) < 2:
            assert cr(img) == 0.0
            continue
        ref = _cr_opencv(img)
        if img.dtype.kind == "u":
            assert cr(img) == pytest.approx(ref, rel=0, abs=1e-15), img.dtype
        else:
            assert cr(img) == pytest.approx(ref, rel=1e-12, abs=1e-15), img.dtype


def test_cr_kernel_on_a_non_contiguous_view_and_a_sharp_edge() -> None:
    rng = np.random.default_rng(7)
    big = rng.random((200, 220)).astype(np.float32)
    view = big[5:186, 11:192]
    assert cr(view) == pytest.approx(_cr_opencv(np.ascontiguousarray(view)), rel=1e-12)
    edge = np.zeros((40, 40), np.uint8)
    edge[:, 20:] = 200
    assert cr(edge) == pytest.approx(_cr_opencv(edge), abs=1e-15)
    assert cr(edge.T) == pytest.approx(_cr_opencv(np.ascontiguousarray(edge.T)), abs=1e-15)


def _tail_opencv(img: np.ndarray, field: np.ndarray, glow: np.ndarray | None, bank_win: np.ndarray, gain: float,
                 a: float, ar2: float, black: float) -> np.ndarray:
    """The OpenCV tail of OutputGridRenderer.render before the kernel (bfb38d2)."""
    n = img.shape[0]
    sig = np.empty((n, n), np.float32)
    var = np.empty((n, n), np.float32)
    cv2.multiply(img, field, dst=sig, scale=gain)
    if glow is not None:
        cv2.scaleAdd(glow, cv2.mean(img)[0] * gain, sig, dst=sig)
    cv2.scaleAdd(sig, a, np.full((n, n), ar2, np.float32), dst=var)
    np.maximum(var, 0.0, out=var)
    cv2.sqrt(var, dst=var)
    out = np.empty((n, n), np.float32)
    cv2.multiply(var, bank_win, dst=out)
    cv2.add(out, sig, dst=out)
    if black > 0.0:
        np.subtract(out, np.float32(black), out=out)
    return np.clip(out, 0.0, 1.0, out=out)


@pytest.mark.parametrize("glow", [True, False])
@pytest.mark.parametrize("black", [0.0, 0.01])
@pytest.mark.parametrize("offset", [0, 3])
def test_frame_tail_matches_the_opencv_passes(glow: bool, black: float, offset: int) -> None:
    from pcle_cli.sim.output_grid import _frame_tail

    rng = np.random.default_rng(3)
    n = 57
    buf = rng.random((n + 2 * offset, n + 2 * offset)).astype(np.float32) * 0.8
    img = buf[offset:offset + n, offset:offset + n]
    field = (0.5 + 0.5 * rng.random((n, n))).astype(np.float32)
    glow_map = (0.1 * rng.random((n, n))).astype(np.float32)
    bank = rng.standard_normal((2 * n, 2 * n)).astype(np.float32)
    gain, a, ar2 = 1.37, 2.5e-4, (2.5e-4 * 10.0) ** 2
    o1, o2 = 11, 40
    ref = _tail_opencv(np.ascontiguousarray(img), field, glow_map if glow else None, bank[o1:o1 + n, o2:o2 + n],
                       gain, a, ar2, black)
    out = np.empty((n, n), np.float32)
    glow_gain = cv2.mean(img)[0] * gain if glow else 0.0
    _frame_tail(buf, offset, field, glow_map if glow else np.empty((0, 0), np.float32), glow_gain, bank, o1, o2,
                gain, a, np.float32(ar2), np.float32(black), out)
    assert ref.min() == 0.0 and ref.max() == 1.0  # both clip ends are exercised
    np.testing.assert_allclose(out, ref, rtol=0, atol=2.5e-7)
    assert np.mean(out != ref) < 0.5  # rounding, not a different formula


def test_a_lens_at_rest_reuses_the_optical_image_with_the_same_frames() -> None:
    """The optical image is kept per grid for a repeated pose, distance and speed: the frames
    are those of a renderer that recomputes everything (the same bytes), on revisits too."""
    from pcle_cli.profile import ImagingConfig
    from pcle_cli.sim.imaging import PcleImager

    poses = [(0.69e-3, (1e-4, 2e-4), 0.1, (0.0, 0.0)), (0.69e-3, (1e-4, 2e-4), 0.1, (0.0, 0.0)),
             (0.69e-3, (1e-4, 2e-4), 0.1, (2e-3, 1e-3)), (0.69e-3, (1e-4, 2e-4), 0.1, (2e-3, 1e-3)),
             (0.80e-3, (1e-4, 2e-4), 0.1, (0.0, 0.0)), (0.69e-3, (1e-4, 2e-4), 0.1, (0.0, 0.0)),
             (2.0e-3, (1e-4, 2e-4), 0.1, (0.0, 0.0)), (2.0e-3, (1e-4, 2e-4), 0.1, (0.0, 0.0)),
             (0.69e-3, (3e-4, 2e-4), 0.1, (0.0, 0.0)), (0.69e-3, (1e-4, 2e-4), 0.1, (0.0, 0.0))]
    cached = PcleImager(ImagingConfig(), 0)
    fresh = PcleImager(ImagingConfig(), 0)
    for i, (d, xy, roll, v) in enumerate(poses):
        a = cached.render(d, xy, roll, v)
        for g in fresh._grid._grids.values():  # forget everything kept between frames
            g["warp_key"] = g["optical_key"] = None
        fresh._frame_index = i
        b = fresh.render(d, xy, roll, v)
        assert np.array_equal(a, b), i
    assert any(g["optical_key"] is not None for g in cached._grid._grids.values())


def _edge_widths_numpy(img: np.ndarray, rows: np.ndarray, cols: np.ndarray, g: np.ndarray) -> np.ndarray:
    """The vectorised run search that the width kernel replaced (focus/metrics.py at bfb38d2)."""
    h, w = img.shape
    d = np.empty((h, w), dtype=img.dtype)
    np.subtract(img[:, 1:], img[:, :-1], out=d[:, :-1])
    d[:, -1] = 0
    d = d.ravel()
    start = rows.astype(np.int64) * w + cols
    up = g > 0
    widths = np.zeros(rows.size, dtype=np.int64)
    for sign, sel in ((1, up), (-1, ~up)):
        if not sel.any():
            continue
        s = start[sel]
        breaks = np.flatnonzero(~(d > 0) if sign > 0 else ~(d < 0))
        k = np.searchsorted(breaks, s, side="left")
        right = breaks[k] - s
        k -= 1
        last = np.where(k >= 0, breaks[np.maximum(k, 0)], -1)
        widths[sel] = right + s - 1 - last
    return widths.astype(np.float64)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_edge_width_kernel_matches_the_run_search(dtype: type) -> None:
    from pcle_cli.focus.metrics import canny_vertical_edges, edge_widths

    rng = np.random.default_rng(11)
    smooth = cv2.GaussianBlur(rng.random((90, 70)), (0, 0), 1.5).astype(dtype)
    steps = rng.integers(0, 4, (90, 70)).astype(dtype)  # many flat steps (ties) stop the walks
    steps[:, :6] = np.arange(6)  # rising runs from the first column,
    steps[:, -6:] = np.arange(6)[::-1]  # falling ones to the last
    for img in (smooth, steps, np.cumsum(steps, axis=1)):
        edges, gx = canny_vertical_edges(img.astype(np.float32))  # Canny takes float32
        edges |= rng.random(img.shape) < 0.3  # and pixels anywhere, with either sign or none
        gx = np.where(rng.random(img.shape) < 0.5, gx, rng.integers(-1, 2, img.shape)).astype(np.float32)
        rows, cols, widths = edge_widths(img, edges, gx)
        keep = gx[np.nonzero(edges)] != 0
        assert rows.size == int(keep.sum()) > 500 and widths.dtype == np.float64
        np.testing.assert_array_equal(widths, _edge_widths_numpy(img, rows, cols, gx[rows, cols]))
        assert widths.max() >= 5


def test_edge_search_kernel_finds_the_nonzero_pixels_in_their_order() -> None:
    """``edge_widths``' one-pass kernel: np.nonzero's pixels (row-major) with g_x != 0, NaN kept, widths as the walks."""
    from pcle_cli.focus.metrics import _walk_widths, canny_vertical_edges, edge_widths

    rng = np.random.default_rng(5)
    img = cv2.GaussianBlur(rng.random((64, 81), dtype=np.float32), (0, 0), 1.2)
    edges, gx = canny_vertical_edges(img)
    edges = edges | (rng.random(img.shape) < 0.1)
    gx = gx.copy()
    gx[::4] = 0.0  # pixels without a gradient are left out
    gx[3, 7], edges[3, 7] = np.nan, True  # a NaN gradient is kept (it is not zero) and walks down
    rows, cols, widths = edge_widths(img, edges, gx)
    r0, c0 = np.nonzero(edges)
    keep = gx[r0, c0] != 0
    np.testing.assert_array_equal(rows, r0[keep])
    np.testing.assert_array_equal(cols, c0[keep])
    assert rows.dtype == r0.dtype and (3 * 81 + 7) in (rows * 81 + cols)
    expect = np.zeros(rows.size)
    _walk_widths(img, rows, cols, gx[rows, cols] > 0, expect)
    np.testing.assert_array_equal(widths, expect)
    # a Fortran-ordered mask and gradient give the same answer
    f_rows, f_cols, f_widths = edge_widths(img, np.asfortranarray(edges), np.asfortranarray(gx))
    assert np.array_equal(f_rows, rows) and np.array_equal(f_cols, cols) and np.array_equal(f_widths, widths)
