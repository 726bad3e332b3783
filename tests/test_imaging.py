"""Tests of the pCLE imaging model (pcle_cli.sim.imaging, pcle_cli.sim.texture)."""

from __future__ import annotations

import numpy as np
import pytest

from pcle_cli.focus.cr import cr
from pcle_cli.profile import ImagingConfig
from pcle_cli.sim.imaging import PcleImager, crop_side_px, hex_core_spacing_px, to_uint8


FULL = ImagingConfig(bundle_model="full")


@pytest.fixture(scope="module", params=["gaussian", "full"])
def imager(request: pytest.FixtureRequest) -> PcleImager:
    """Both bundle models: the output-grid one (default) and the full core model."""
    return PcleImager(ImagingConfig(bundle_model=request.param), 0)


@pytest.fixture(scope="module")
def full_imager() -> PcleImager:
    """The full core model (its operators and windows are tested directly)."""
    return PcleImager(FULL, 0)


def test_render_shape_dtype_range(imager: PcleImager) -> None:
    f = imager.render(0.69e-3, (0.0, 0.0))
    assert f.dtype == np.float32 and f.shape == (crop_side_px(512) // 2,) * 2 == (imager.out_px,) * 2
    assert 0.0 <= f.min() and f.max() <= 1.0 and f.std() > 0
    assert to_uint8(f).dtype == np.uint8


def test_raw_output_is_full_frame_disc() -> None:
    im = PcleImager(ImagingConfig(raw_output=True), 0)
    f = im.render(0.69e-3, (0.0, 0.0))
    assert f.shape == (512, 512)
    assert f[:30, :30].mean() < 0.1 * f[200:312, 200:312].mean()


def test_core_spacing_default() -> None:
    assert 2.6 < hex_core_spacing_px(512, 30_000) < 3.0


def test_calibration_near_peak(imager: PcleImager) -> None:
    crs = {d: cr(imager.render(d * 1e-3, (0.0, 0.0))) for d in (0.55, 0.62, 0.69, 0.76, 0.83, 1.16)}
    assert max(crs, key=crs.get) == 0.69
    assert crs[0.69] > 0.47 and crs[1.16] < 0.47
    # near-symmetric within +-70 um of the peak
    assert abs(crs[0.62] - crs[0.76]) < 0.05


def test_brightness_monotone(imager: PcleImager) -> None:
    mean = {d: float(imager.render(d * 1e-3, (0.0, 0.0)).mean()) for d in (0.0, 0.69, 1.16, 2.34)}
    assert mean[0.0] > mean[0.69] > mean[1.16] > mean[2.34]
    assert float(imager.render(-1e-4, (0.0, 0.0)).mean()) == pytest.approx(mean[0.0], rel=0.05)


def test_motion_blur_lowers_cr(imager: PcleImager) -> None:
    still = cr(imager.render(0.69e-3, (1e-4, 0.0)))
    moving = cr(imager.render(0.69e-3, (1e-4, 0.0), 0.0, (3e-3, 0.0)))
    assert moving < still - 0.05


@pytest.mark.parametrize("model", ["gaussian", "full"])
def test_deterministic_and_seeded(model: str) -> None:
    a = PcleImager(ImagingConfig(bundle_model=model), 0)
    b = PcleImager(ImagingConfig(bundle_model=model), 0)
    fa = [a.render(0.7e-3, (0.0, 0.0)) for _ in range(2)]
    fb = [b.render(0.7e-3, (0.0, 0.0)) for _ in range(2)]
    assert np.array_equal(fa[0], fb[0]) and np.array_equal(fa[1], fb[1])
    assert not np.array_equal(fa[0], fa[1])  # per-frame noise


def test_roll_and_position_change_view(imager: PcleImager) -> None:
    f0 = imager.render(0.69e-3, (0.0, 0.0))
    assert np.abs(imager.render(0.69e-3, (0.0, 0.0), 0.5) - f0).mean() > 0.01
    assert np.abs(imager.render(0.69e-3, (1e-3, 0.0)) - f0).mean() > 0.01


def test_unbinned_output_is_inscribed_square() -> None:
    im = PcleImager(ImagingConfig(output_bin_n=1), 0)
    assert im.render(0.69e-3, (0.0, 0.0)).shape == (crop_side_px(512),) * 2


@pytest.mark.parametrize("model", ["gaussian", "full"])
def test_field_profile_not_flattened(model: str) -> None:
    """Vignetting and glow make a uniform target centre-bright in the processed frame."""
    import copy

    crs = []
    for vig, glow in ((0.5, 0.0), (0.0, 1.0)):
        im = PcleImager(ImagingConfig(vignetting_edge_frac=vig, glow_frac=glow, read_noise_e=0.0, bundle_model=model), 0)
        tex = copy.copy(im.texture)
        tex.levels = [np.full_like(level, 0.5) for level in im.texture.levels]
        im.texture = tex
        f = im.render(2.34e-3, (0.0, 0.0))
        n = f.shape[0]
        centre = f[n // 2 - 5:n // 2 + 5, n // 2 - 5:n // 2 + 5].mean()
        corner = f[:10, :10].mean()
        assert corner < 0.85 * centre
        crs.append(cr(f))
    flat = PcleImager(ImagingConfig(vignetting_edge_frac=0.0, glow_frac=0.0, read_noise_e=0.0, bundle_model=model), 0)
    flat.texture = tex
    g = flat.render(2.34e-3, (0.0, 0.0))
    assert g[:10, :10].mean() > 0.95 * g[n // 2 - 5:n // 2 + 5, n // 2 - 5:n // 2 + 5].mean()
    # noise alone scores high; the smooth profiles' gradients pull CR of a featureless frame down
    assert max(crs) < 0.5 * cr(g)


def test_blur_law() -> None:
    im = PcleImager(ImagingConfig(defocus_slope=0.05, psf_floor_um=1.0), 0)
    assert im.blur_sigma_um(0.69e-3) == pytest.approx(1.0)
    # geometric radius 0.05 * 400 um = 20 um, sigma half of it, floor in quadrature
    assert im.blur_sigma_um(1.09e-3) == pytest.approx(np.hypot(1.0, 10.0))
    assert im.blur_sigma_um(0.29e-3) == pytest.approx(im.blur_sigma_um(1.09e-3))


def test_folded_operators_match_explicit_chain(full_imager: PcleImager) -> None:
    """Per-level integration (up-sampling and crop folded in) equals resize + crop + integrate."""
    xy, v = np.array([2e-4, -1e-4]), np.array([1e-3, 5e-4])
    factors = set()
    for d_mm in (0.69, 0.9, 1.16, 2.34):
        img, grid = full_imager._optical_grid(d_mm * 1e-3, xy, 0.4, v)
        folded = grid.integrate @ img.reshape(-1)
        explicit = full_imager._bundle.integrate @ full_imager._optical_image(d_mm * 1e-3, xy, 0.4, v).ravel()
        assert np.allclose(folded, explicit, rtol=1e-4, atol=1e-6 * float(explicit.max()))
        mean = float(full_imager._optical_image(d_mm * 1e-3, xy, 0.4, v).mean())
        assert float(grid.mean_weights @ img.reshape(-1)) == pytest.approx(mean, rel=1e-4)
        factors.add(grid.factor)
    assert len(factors) >= 3  # several pyramid levels exercised


def test_core_removal_is_the_project_filter(full_imager: PcleImager) -> None:
    import cv2

    from pcle_cli.focus.bundle import remove_cores

    x = np.random.default_rng(3).random((full_imager.work_px,) * 2, dtype=np.float32)
    ours = cv2.GaussianBlur(x, (0, 0), full_imager._removal_sigma_px, borderType=cv2.BORDER_REPLICATE)
    assert np.array_equal(ours, remove_cores(x, core_spacing_px=full_imager.spacing_px))


def test_detector_noise_variance_is_shot_plus_read() -> None:
    """Temporal variance of raw pixels = signal + read_noise^2 (photo-electrons), both terms matter."""
    cfg = ImagingConfig(raw_output=True, read_noise_e=100.0, photons_peak_e=1e5, full_scale_e=1e6)
    im = PcleImager(cfg, 0)
    frames = np.array([im.render(0.69e-3, (0.0, 0.0)) for _ in range(40)], dtype=np.float64) * cfg.full_scale_e
    mean, var = frames.mean(axis=0), frames.var(axis=0, ddof=1)
    read2 = cfg.read_noise_e**2
    for lo, hi in ((0.5, 2.0), (2.0, 8.0)):  # signal comparable to the read-noise variance
        band = (mean > lo * read2) & (mean <= hi * read2)
        assert band.sum() > 2000
        assert float(var[band].mean() / (mean[band] + read2).mean()) == pytest.approx(1.0, abs=0.1)


def test_split_motion_filter_equals_filter2d() -> None:
    """Long motion kernels are split to stay off OpenCV's DFT path: same convolution."""
    import cv2

    from pcle_cli.sim.imaging import _filter_sparse, _line_kernel

    img = np.random.default_rng(1).random((120, 130), dtype=np.float32)
    out, scratch = np.empty_like(img), {}
    for length_px, ang in ((3.0, 0.2), (8.5, 0.0), (15.0, 0.785), (40.0, -2.0), (60.0, 1.4)):
        ker = _line_kernel(length_px, ang)
        ref = cv2.filter2D(img, -1, ker, borderType=cv2.BORDER_REFLECT)
        assert np.allclose(_filter_sparse(img, ker, out, scratch), ref, atol=1e-5)
    assert len(scratch) == 2


def test_read_window_covers_the_core_removal_kernel(full_imager: PcleImager) -> None:
    """Noise and core removal run on the crop plus OpenCV's kernel reach: the crop is unchanged."""
    import cv2

    from pcle_cli.sim.imaging import _gaussian_radius_px

    n, c0, side = full_imager.work_px, full_imager._crop0, full_imager.crop_px
    r0, r1 = full_imager._read
    assert 0 < r0 < c0 and r1 == n - r0
    x = np.random.default_rng(4).random((n, n), dtype=np.float32)
    sigma = full_imager._removal_sigma_px
    full = cv2.GaussianBlur(x, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    part = cv2.GaussianBlur(x[r0:r1, r0:r1], (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    assert np.array_equal(full[c0:c0 + side, c0:c0 + side], part[c0 - r0:c0 - r0 + side, c0 - r0:c0 - r0 + side])
    # the radius is OpenCV's: one pixel less changes the crop's edge
    k = _gaussian_radius_px(sigma)
    assert not np.array_equal(full, cv2.GaussianBlur(x, (2 * k - 1, 2 * k - 1), sigma, borderType=cv2.BORDER_REPLICATE))
    assert np.array_equal(full, cv2.GaussianBlur(x, (2 * k + 1, 2 * k + 1), sigma, borderType=cv2.BORDER_REPLICATE))


def test_probe_at_rest_reuses_the_core_light_only() -> None:
    """Same inputs: the core light of the last frame is reused; the frame is what a fresh
    computation gives, with new noise; another texture is never served from the cache."""
    import copy

    a, b = PcleImager(FULL, 0), PcleImager(FULL, 0)
    pose = (0.72e-3, (1e-4, -2e-4), 0.3, (2e-3, 1e-3))
    a.render(*pose)
    b.render(*pose)
    light = a._last_light
    again = a.render(*pose)
    assert a._last_light is light  # reused
    b._last_light = None  # forces the full computation
    fresh = b.render(*pose)
    assert np.array_equal(again, fresh)
    assert not np.array_equal(again, a.render(0.72e-3, (1e-4, -2e-4), 0.3, (2e-3, 0.0)))
    tex = copy.copy(a.texture)
    tex.levels = [np.full_like(level, 0.5) for level in a.texture.levels]
    a.texture = tex
    a.render(*pose)
    assert a._last_light is not light and a._last_light[0][-1] is tex


def test_axial_motion_reuses_the_warp() -> None:
    """Same position and roll at another distance (same level): the kept warp gives the frame
    a fresh warp gives."""
    a, b = PcleImager(FULL, 0), PcleImager(FULL, 0)
    for d_mm in (0.70, 0.74):
        assert a._pyramid_level(a.blur_sigma_um(d_mm * 1e-3)) == 0
        fa = a.render(d_mm * 1e-3, (3e-4, 1e-4), 0.7, (1e-3, 0.0))
        for grid in b._levels.values():
            grid.warp_key[0] = None  # forces the warp
        fb = b.render(d_mm * 1e-3, (3e-4, 1e-4), 0.7, (1e-3, 0.0))
        assert np.array_equal(fa, fb)
    assert a._levels[0].warp_key[0] is not None and a._levels[0].warp_key[0][0] is a.texture


def test_output_grid_model_tracks_the_full_model() -> None:
    """The output-grid model (bundle as one Gaussian, field maps of the full bundle, pre-filtered
    noise) gives the full model's CR and brightness across the calibration distances."""
    full, fast = PcleImager(FULL, 0), PcleImager(ImagingConfig(), 0)
    assert fast._grid is not None and full._grid is None
    for d_mm in (0.0, 0.51, 0.62, 0.69, 0.76, 0.9, 1.16, 2.34):
        a = [full.render(d_mm * 1e-3, (1e-4 * i, 0.0)) for i in range(3)]
        b = [fast.render(d_mm * 1e-3, (1e-4 * i, 0.0)) for i in range(3)]
        assert np.mean([cr(f) for f in b]) == pytest.approx(np.mean([cr(f) for f in a]), abs=0.04)
        assert float(np.mean(b)) == pytest.approx(float(np.mean(a)), rel=0.02)


def test_output_grid_noise_is_shot_plus_read() -> None:
    """Temporal noise of the output-grid model follows variance = a s + (a r)^2 and is the full
    model's level (same pipeline: core removal and bin of detector noise)."""
    cfg = dict(read_noise_e=300.0, photons_peak_e=2e5, full_scale_e=2e5)
    sd = {}
    for model in ("gaussian", "full"):
        im = PcleImager(ImagingConfig(bundle_model=model, **cfg), 0)
        frames = np.array([im.render(0.69e-3, (0.0, 0.0)) for _ in range(24)], dtype=np.float64)
        sd[model] = float(frames.std(axis=0, ddof=1).mean())
    assert sd["gaussian"] == pytest.approx(sd["full"], rel=0.15)
    # the read-noise term matters: without it the noise is lower
    im = PcleImager(ImagingConfig(**{**cfg, "read_noise_e": 0.0}), 0)
    frames = np.array([im.render(0.69e-3, (0.0, 0.0)) for _ in range(24)], dtype=np.float64)
    assert float(frames.std(axis=0, ddof=1).mean()) < 0.8 * sd["gaussian"]


def test_raw_output_uses_the_full_model() -> None:
    assert PcleImager(ImagingConfig(raw_output=True), 0)._grid is None
    assert PcleImager(ImagingConfig(core_removal="none"), 0)._grid is None


def test_the_textures_in_place_steps_give_the_expressions_values() -> None:
    """The texture's floc field, stain knee and grain are computed in the layers' buffers (issue 15,
    fourteenth round: fresh arrays cost more in page faults than in arithmetic); each step gives
    the values of the out-of-place expression it replaced, bit for bit."""
    import cv2

    from pcle_cli.sim.texture import TextureSpec, _floc_field

    rng = np.random.default_rng(3)
    x = (rng.gamma(0.5, 2.0, (257, 263)) * 1.2).astype(np.float32)  # blurred felt: >= 0, a long tail
    ref = x / (1.0 + x)
    knee = np.add(x, 1.0, out=np.empty_like(x))
    assert np.array_equal(np.divide(x, knee, out=x), ref)
    a, b = np.random.default_rng(9), np.random.default_rng(9)
    buf = np.full((64, 80), 7.0, np.float32)
    assert np.array_equal(b.standard_normal((64, 80), dtype=np.float32, out=buf), a.standard_normal((64, 80), dtype=np.float32))
    for contrast in (0.5, 0.0, 3.0):  # 3: clipped at 0.05 in places
        spec = TextureSpec(floc_contrast=contrast)
        size_px = 700
        r = np.random.default_rng(11)
        coarse = max(8, int(size_px * spec.px_m / (spec.floc_scale_m / 4)))
        noise = cv2.GaussianBlur(r.standard_normal((coarse, coarse)).astype(np.float32), (0, 0), 2.0,
                                 borderType=cv2.BORDER_REFLECT)
        noise /= max(float(noise.std()), 1e-6)
        field = cv2.resize(noise, (size_px, size_px), interpolation=cv2.INTER_CUBIC)
        expected = np.clip(1.0 + spec.floc_contrast * field, 0.05, None)
        got = _floc_field(np.random.default_rng(11), spec, size_px)
        assert got.dtype == expected.dtype == np.float32 and np.array_equal(got, expected), contrast
    assert (expected == np.float32(0.05)).any()  # the clip was exercised
