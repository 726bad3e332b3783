"""The simulated Nano17-like force/torque sensor."""

from __future__ import annotations

import numpy as np
import pytest

from pcle_cli.profile import CooperativeConfig
from pcle_cli.sim.force_sensor import ForceSensor


def test_quantised_to_resolution_and_unbiased_mean() -> None:
    cfg = CooperativeConfig()
    s = ForceSensor(cfg, np.random.default_rng(1))
    true = np.array([0.5, -0.2, 1.0, 1e-3, -2e-3, 0.0])
    r = np.array([s.measure(true) for _ in range(4000)])
    steps_f = r[:, :3] / cfg.force_resolution_n
    steps_t = r[:, 3:] / cfg.torque_resolution_nm
    assert np.allclose(steps_f, np.round(steps_f), atol=1e-6)
    assert np.allclose(steps_t, np.round(steps_t), atol=1e-6)
    # zero bias by default: mean within a few standard errors, noise std as configured
    assert np.allclose(r.mean(axis=0)[:3], true[:3], atol=4 * 0.003 / np.sqrt(4000) + 2e-4)
    assert 0.7 * cfg.force_noise_n < r[:, 0].std() < 1.6 * np.hypot(cfg.force_noise_n, cfg.force_resolution_n)


def test_seeded_and_biased() -> None:
    cfg = CooperativeConfig(force_bias_n=0.05, force_noise_n=0.0, force_resolution_n=0.0)
    a = ForceSensor(cfg, np.random.default_rng(7))
    b = ForceSensor(cfg, np.random.default_rng(7))
    w = np.zeros(6)
    assert np.array_equal(a.measure(w), b.measure(w))
    assert np.array_equal(a.measure(w)[:3], a.bias[:3])
    assert np.linalg.norm(a.bias[:3]) > 0
    c = ForceSensor(cfg, np.random.default_rng(8))
    assert not np.array_equal(a.bias, c.bias)


def test_noise_free_sensor_is_exact() -> None:
    cfg = CooperativeConfig(force_noise_n=0.0, force_resolution_n=0.0, torque_noise_nm=0.0, torque_resolution_nm=0.0)
    s = ForceSensor(cfg, np.random.default_rng(0))
    w = np.array([0.1234567, 0, 0, 0, 0, 1e-7])
    assert np.array_equal(s.measure(w), w)
    with pytest.raises(ValueError):
        s.measure([np.nan, 0, 0, 0, 0, 0])


def test_readings_draw_the_noise_of_one_normal_draw_each_from_a_block() -> None:
    from pcle_cli.sim.force_sensor import NOISE_BLOCK_N

    cfg = CooperativeConfig()
    sensor, ref = ForceSensor(cfg, np.random.default_rng(11)), np.random.default_rng(11)
    ref.normal(0.0, 1.0, size=6)  # the bias, drawn at construction
    for _ in range(NOISE_BLOCK_N + 3):  # across a block's end
        got = sensor.next_normals().copy()
        want = ref.normal(0.0, 1.0, size=6)
        assert np.array_equal(got.view(np.int64), want.view(np.int64))
    # measure() takes the next draws from the same block
    sensor2, ref2 = ForceSensor(cfg, np.random.default_rng(12)), np.random.default_rng(12)
    bias = ref2.normal(0.0, 1.0, size=6) * np.array([cfg.force_bias_n] * 3 + [cfg.torque_bias_nm] * 3)
    w = np.array([0.1, -0.2, 0.3, 0.0, 0.001, -0.002])
    reading = sensor2.measure(w)
    noise = ref2.normal(0.0, 1.0, size=6)
    std = np.array([cfg.force_noise_n] * 3 + [cfg.torque_noise_nm] * 3)
    res = np.array([cfg.force_resolution_n] * 3 + [cfg.torque_resolution_nm] * 3)
    x = w + bias + noise * std
    want = np.where(res > 0, np.rint(x / np.where(res > 0, res, 1.0)) * res, x)
    assert np.array_equal(reading, want)
