"""Physiological tremor: band, drift, amplitude, determinism, arbitrary-time evaluation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import welch

from pcle_cli.operator.tremor import Tremor
from pcle_cli.profile import OperatorConfig

FS_HZ = 200.0


def _tremor(seed: int = 3, **kw) -> Tremor:
    return Tremor(OperatorConfig(**kw), np.random.default_rng(seed))


def test_tremor_power_in_band() -> None:
    t = np.arange(0, 60, 1 / FS_HZ)
    x = _tremor().tremor_m(t)
    for axis in range(3):
        f, p = welch(x[:, axis], fs=FS_HZ, nperseg=2048)
        band = (f >= 8.0) & (f <= 12.0)
        assert p[band].sum() / p.sum() > 0.95


def test_drift_below_one_hz() -> None:
    t = np.arange(0, 120, 1 / FS_HZ)
    d = _tremor().drift_m(t)
    f, p = welch(d[:, 0], fs=FS_HZ, nperseg=8192)
    assert p[f <= 1.1].sum() / p.sum() > 0.99


def test_amplitudes_match_profile() -> None:
    t = np.arange(0, 120, 1 / FS_HZ)
    tr = _tremor(tremor_um=80.0, drift_um=120.0)
    rms_tremor = tr.tremor_m(t).std(axis=0) * 1e6
    rms_drift = np.sqrt(np.mean(tr.drift_m(t) ** 2, axis=0)) * 1e6
    assert np.allclose(rms_tremor, 80.0, rtol=0.15)
    assert np.allclose(rms_drift, 120.0, rtol=0.35)
    # Several hundred um peak-to-peak at the hand with the defaults (paper §I).
    ptp = np.ptp(_tremor().displacement_m(t), axis=0) * 1e6
    assert np.all((ptp > 200) & (ptp < 1500))


def test_deterministic_and_rate_independent() -> None:
    a, b, c = _tremor(5), _tremor(5), _tremor(6)
    t = np.array([0.0, 0.0123, 1.5, 17.25])
    assert np.array_equal(a.displacement_m(t), b.displacement_m(t))
    assert not np.allclose(a.displacement_m(t), c.displacement_m(t))
    # The same instant on a 200 Hz and a 600 Hz grid gives the same displacement.
    _, g200 = a.grid(1.0, 200.0)
    _, g600 = a.grid(1.0, 600.0)
    assert np.allclose(g200[::1][:200], g600[::3][:200])
    assert np.allclose(a.displacement_m(0.5), g200[100])
    d, v = a.sample(0.5)
    assert np.allclose(d, a.displacement_m(0.5))


def test_velocity_is_derivative() -> None:
    tr = _tremor()
    t = np.arange(0, 5, 1e-4)
    num = np.gradient(tr.displacement_m(t), t, axis=0)
    assert np.allclose(tr.velocity_m_s(t)[5:-5], num[5:-5], atol=1e-3 * np.abs(num).max())


def test_zero_amplitude_is_still() -> None:
    tr = _tremor(tremor_um=0.0, drift_um=0.0)
    assert np.allclose(tr.displacement_m(np.linspace(0, 3, 50)), 0.0)
    assert tr.tremor_m(1.0).shape == (3,)
    with pytest.raises(Exception):
        OperatorConfig(tremor_band_hz=(12.0, 8.0))


def _single(tr: Tremor, t: float) -> tuple[np.ndarray, np.ndarray]:
    """One direct evaluation at ``t`` (no samples served ahead)."""
    a, av, b, bv = tr._parts(np.asarray(float(t)))
    return a + b, av + bv


def test_sample_on_a_clock_is_a_single_evaluation_to_rounding() -> None:
    """Samples served from the look-ahead (phasors rotated along the clock) equal single
    evaluations to ~1e-14 of the amplitude; times off the clock are single evaluations, bit for bit."""
    tr, ref = _tremor(11), _tremor(11)
    times = [k / 600 for k in range(0, 3000, 3)] + [k / 200 for k in range(700, 900)]  # a clock, then a jump
    times += [0.3, 0.3, 12.345, 7.0, 1e5, 1e5 + 1e-12] + [k / 60 for k in range(50)]  # irregular and repeated
    scale = 1e-6 * (OperatorConfig().tremor_um + OperatorConfig().drift_um)  # the displacement's size [m]
    served = 0
    out = []
    for t in times:
        ahead = float(t) in tr._ahead_times[tr._next:]
        served += ahead
        d, v = tr.sample(t)
        d_ref, v_ref = _single(ref, t)
        if ahead:
            assert np.max(np.abs(d - d_ref)) <= 1e-12 * scale, t
            assert np.max(np.abs(v - v_ref)) <= 1e-12 * scale * 2 * np.pi * 12.0, t  # (velocity: x the band's top)
        else:
            assert d.tobytes() == d_ref.tobytes() and v.tobytes() == v_ref.tobytes(), t
        out.append(d)
    assert served > 0.9 * 1200  # the regular stretches are served ahead
    # Every sample is its own array: changing one changes no other.
    out[5][:] = 0.0
    assert not np.shares_memory(out[5], out[6]) and np.any(out[6] != 0.0)
