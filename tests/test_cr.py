"""CR: agreement with a straightforward oracle, invariances, monotonic fall with blur, edge cases."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.ndimage import uniform_filter1d

from pcle_cli.errors import ImageError
from pcle_cli.focus.cr import cr


def cr_oracle(image: np.ndarray) -> float:
    """The paper's §II written out literally in float64 (replicated borders)."""
    f = np.asarray(image, dtype=np.float64)
    blurs = []
    for axis in (0, 1):
        b = uniform_filter1d(f, size=9, axis=axis, mode="nearest")
        d_f = np.abs(np.diff(f, axis=axis))
        d_b = np.abs(np.diff(b, axis=axis))
        s_f = d_f.sum()
        if s_f <= 0.0:
            return 0.0
        s_v = np.maximum(0.0, d_f - d_b).sum()
        blurs.append((s_f - s_v) / s_f)
    return float(1.0 - max(blurs))


def textured(shape: tuple[int, int] = (128, 160), seed: int = 0, sigma: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random(shape), (0, 0), sigma)
    return (img - img.min()) / (img.max() - img.min())


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32, np.float64, np.int32])
@pytest.mark.parametrize("shape", [(64, 64), (37, 101), (10, 9), (3, 300)])
def test_agrees_with_oracle(dtype: type, shape: tuple[int, int]) -> None:
    img = textured(shape, seed=shape[0])
    if np.issubdtype(dtype, np.integer):
        img = np.round(img * (255 if dtype == np.uint8 else 4000)).astype(dtype)
    else:
        img = img.astype(dtype)
    assert cr(img) == pytest.approx(cr_oracle(img), abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(arrays(np.uint8, st.tuples(st.integers(2, 40), st.integers(2, 40))))
def test_agrees_with_oracle_on_any_uint8(img: np.ndarray) -> None:
    assert cr(img) == pytest.approx(cr_oracle(img), abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 30), st.integers(2, 30)),
              elements=st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False)))
def test_in_unit_interval_and_finite(img: np.ndarray) -> None:
    q = cr(img)
    assert 0.0 <= q <= 1.0
    assert q == pytest.approx(cr_oracle(img), abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 30), st.integers(2, 30)),
              elements=st.floats(-1e3, 1e3, allow_nan=False)),
       st.integers(-1070, -1030))
def test_scale_free_down_to_subnormal_values(img: np.ndarray, exp: int) -> None:
    """CR of an image scaled into float64's subnormal range is CR of the image (a power of two is
    exact until it underflows; the oracle's own 1/9 underflows there, so it is compared at scale)."""
    tiny = np.ldexp(img, exp)
    if not np.any(tiny):
        return
    assert cr(tiny) == pytest.approx(cr_oracle(np.ldexp(tiny, -exp)), abs=1e-6)


def test_one_subnormal_pixel() -> None:
    """The property test's case: the 9-tap average moves by a ninth of the step, so q = 8/9."""
    assert cr(np.array([[5e-324, 0.0], [0.0, 0.0]])) == pytest.approx(8.0 / 9.0, abs=1e-12)


def test_falls_monotonically_with_gaussian_blur() -> None:
    for seed in range(3):
        img = textured((256, 256), seed=seed, sigma=0.8)
        scores = [cr(img)] + [cr(cv2.GaussianBlur(img, (0, 0), s)) for s in (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)]
        assert all(a > b for a, b in zip(scores, scores[1:])), scores


def test_invariant_to_intensity_scaling_and_offset() -> None:
    img = textured((100, 120), seed=4)
    q = cr(img)
    assert cr(img * 37.5) == pytest.approx(q, abs=1e-9)
    assert cr(img + 12.0) == pytest.approx(q, abs=1e-9)


def test_same_for_uint8_and_float_of_same_data() -> None:
    u8 = np.round(textured((90, 110), seed=5) * 255).astype(np.uint8)
    q = cr(u8)
    assert cr(u8.astype(np.float64)) == pytest.approx(q, abs=1e-12)
    assert cr(u8.astype(np.float32) / 255.0) == pytest.approx(q, abs=1e-6)
    assert cr(u8.astype(np.uint16) * 257) == pytest.approx(q, abs=1e-12)


def test_sharp_image_is_high_and_smooth_image_is_low() -> None:
    rng = np.random.default_rng(7)
    assert cr(rng.random((128, 128))) > 0.8
    assert cr(cv2.GaussianBlur(rng.random((128, 128)), (0, 0), 8.0)) < 0.15


@pytest.mark.parametrize("img", [np.full((32, 32), 7.0), np.zeros((5, 5), np.uint8), np.ones((1, 50)), np.ones((50, 1))])
def test_constant_or_degenerate_is_zero(img: np.ndarray) -> None:
    assert cr(img) == 0.0


def test_no_variation_along_one_axis_is_zero() -> None:
    stripes = np.tile(np.arange(40, dtype=np.float64) % 2, (30, 1))  # varies along x only
    assert cr(stripes) == 0.0
    assert cr_oracle(stripes) == 0.0


@pytest.mark.parametrize("bad", [np.zeros((0, 4)), np.zeros((4, 4, 3)), np.array([[1.0, np.nan], [0.0, 1.0]]),
                                 np.array([[1.0, np.inf], [0.0, 1.0]]), np.array([["a", "b"], ["c", "d"]])])
def test_bad_input_raises_image_error(bad: np.ndarray) -> None:
    with pytest.raises(ImageError):
        cr(bad)
