"""The operator's models of blur perception (operator/vision.py): contrast invariance, blur, units."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from pcle_cli.operator.perception import Perception
from pcle_cli.operator.vision import (MODELS, NormalisedBlur, VisibleContrast, _smooth_side, mannos_sakrison_csf,
                                      sharpness_model)
from pcle_cli.profile import OperatorConfig

FIELD_DEG = 14.0


def tissue(contrast: float = 0.15, blur_px: float = 0.3, mean: float = 0.3, n: int = 181) -> np.ndarray:
    """A cell texture on the imager's 181 px output grid at a given RMS contrast, blur and brightness."""
    tex = gaussian_filter(np.random.default_rng(7).random((n, n)), 1.0, mode="wrap")
    tex = (tex - tex.mean()) / tex.std()
    img = gaussian_filter(mean * (1.0 + contrast * tex), blur_px, mode="wrap")
    return img.astype(np.float32)


def test_mannos_sakrison_csf_peaks_near_8_cycles_per_degree() -> None:
    f = np.linspace(0.5, 40.0, 800)
    a = mannos_sakrison_csf(f)
    assert 7.0 < f[np.argmax(a)] < 9.0 and a.max() == pytest.approx(1.0, abs=0.03)  # published: peak ~1 at 8 c/deg


def test_normalised_blur_ignores_the_tissue_contrast_that_visible_contrast_follows() -> None:
    """Halving the tissue's contrast leaves the default percept within a tenth of a Weber fraction."""
    nb, vc = NormalisedBlur(FIELD_DEG, 2.5, 0.01), VisibleContrast(FIELD_DEG)
    strong, pale = tissue(contrast=0.3), tissue(contrast=0.15)
    assert abs(nb.log_percept(strong) - nb.log_percept(pale)) < 0.015
    # visible contrast drops by ln 2 (it scales with the contrast): the defect the default removes
    assert vc.log_percept(strong) - vc.log_percept(pale) == pytest.approx(math.log(2.0), abs=0.02)
    # and the brightness of the tissue does not matter to either (Weber contrast)
    assert nb.log_percept(tissue(mean=0.6)) == pytest.approx(nb.log_percept(tissue(mean=0.3)), abs=1e-6)


def test_blur_lowers_the_percept_monotonically_and_a_blank_screen_is_the_floor() -> None:
    nb = NormalisedBlur(FIELD_DEG, 2.5, 0.01)
    seen = [nb.log_percept(tissue(blur_px=b)) for b in (0.3, 0.8, 1.5, 3.0)]
    assert all(a > b + 0.2 for a, b in zip(seen, seen[1:])), seen
    assert nb.log_percept(np.full((181, 181), 0.3, np.float32)) == pytest.approx(nb.no_image)
    # far below the detection threshold the normalisation makes faint structure look blurred, not fine
    faint = tissue(contrast=1e-4)
    assert nb.log_percept(faint) < nb.log_percept(tissue()) - 3.0


def test_frames_are_cropped_to_a_fast_fft_side_and_large_frames_binned() -> None:
    assert _smooth_side(181) == 180 and _smooth_side(256) == 256 and _smooth_side(97) == 96
    nb = NormalisedBlur(FIELD_DEG, 2.5, 0.01)
    big = np.kron(tissue(), np.ones((2, 2), np.float32))  # 362 px of the same view: binned back to 181
    assert nb.log_percept(big) == pytest.approx(nb.log_percept(tissue()), abs=0.05)
    with pytest.raises(ValueError, match="2-D image"):
        nb.log_percept(np.zeros((3, 3)))


def test_models_are_chosen_by_the_profile_and_unknown_ones_refused() -> None:
    assert set(MODELS) == {"normalised-blur", "visible-contrast"}
    assert isinstance(Perception(OperatorConfig(), np.random.default_rng(0)).vision, NormalisedBlur)
    old = Perception(OperatorConfig(sharpness_model="visible-contrast"), np.random.default_rng(0))
    assert isinstance(old.vision, VisibleContrast) and old.no_image_sharpness == pytest.approx(math.log(1e-4))
    with pytest.raises(ValueError, match="unknown sharpness model"):
        sharpness_model("edge-width", FIELD_DEG, 2.5, 0.01)
    with pytest.raises(ValueError):
        OperatorConfig(sharpness_model="edge-width")
    with pytest.raises(ValueError):
        OperatorConfig(search_start_mm=0.5, search_max_mm=0.2)
