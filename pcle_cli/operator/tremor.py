"""Physiological hand tremor: an 8-12 Hz band plus low-frequency drift, per axis.

Both parts are sums of seeded sinusoids, so they can be evaluated at any time ``t_s``
(the hand's motion does not depend on the control rate) with analytic velocities.

- Tremor: ``n_tremor`` components with frequencies drawn uniformly in ``tremor_band_hz``,
  random phases, and amplitudes modulated slowly (0.1-0.5 Hz) so the envelope waxes and
  wanes as recorded tremor does (Riviere et al. 1997); modulation widens each line by its
  modulation frequency only, so the power stays in the band.
- Drift: ``n_drift`` components log-spaced in ``drift_band_hz`` with amplitudes ~ f^-1/2
  (a 1/f-like power spectrum) and random phases.

Each part is scaled so that its RMS per axis equals the profile value (``tremor_um``,
``drift_um``); several hundred um peak-to-peak result at the default values (paper §I,
Singh & Riviere 2002).
"""

from __future__ import annotations

import numpy as np

from pcle_cli.profile import OperatorConfig

#: Depth of the slow amplitude modulation of each tremor component.
MODULATION_DEPTH = 0.5
#: Range of the modulation frequencies [Hz].
MODULATION_HZ = (0.1, 0.5)
#: Number of samples :meth:`Tremor.sample` evaluates at once when it sees a regular clock.
PREFETCH_SAMPLES = 64


class Tremor:
    """Seeded 3-axis hand tremor and drift.

    Parameters
    ----------
    cfg : OperatorConfig
        ``tremor_um``, ``tremor_band_hz``, ``drift_um``, ``drift_band_hz``.
    rng : numpy.random.Generator
        The only random source; the realisation is fixed at construction.
    n_tremor, n_drift : int
        Number of sinusoids per axis in each part.
    """

    def __init__(self, cfg: OperatorConfig, rng: np.random.Generator, n_tremor: int = 24, n_drift: int = 12) -> None:
        lo, hi = cfg.tremor_band_hz
        m_lo, m_hi = MODULATION_HZ
        # Keep the modulated lines inside the band: carriers at least one modulation frequency in.
        margin = min(m_hi, 0.25 * (hi - lo))
        self._f = rng.uniform(lo + margin, hi - margin, size=(3, n_tremor))
        self._ph = rng.uniform(0.0, 2 * np.pi, size=(3, n_tremor))
        self._fm = rng.uniform(m_lo, min(m_hi, margin) if margin > m_lo else m_lo, size=(3, n_tremor))
        self._phm = rng.uniform(0.0, 2 * np.pi, size=(3, n_tremor))
        w = rng.uniform(0.5, 1.0, size=(3, n_tremor))
        # RMS of a_k (1 + m sin) sin(...) = a_k sqrt((1 + m^2/2) / 2) for incommensurate lines.
        rms = np.sqrt(np.sum(w**2, axis=1, keepdims=True) * (1 + MODULATION_DEPTH**2 / 2) / 2)
        self._a = w / rms * cfg.tremor_um * 1e-6

        d_lo, d_hi = cfg.drift_band_hz
        self._fd = np.exp(rng.uniform(np.log(d_lo), np.log(d_hi), size=(3, n_drift)))
        self._phd = rng.uniform(0.0, 2 * np.pi, size=(3, n_drift))
        ad = self._fd**-0.5
        self._ad = ad / np.sqrt(np.sum(ad**2, axis=1, keepdims=True) / 2) * cfg.drift_um * 1e-6
        # Time-independent factors of _parts, each evaluated in the same order as written there.
        self._w = 2 * np.pi * self._f
        self._wm = 2 * np.pi * self._fm
        self._dm = self._a * MODULATION_DEPTH * 2 * np.pi * self._fm
        self._wd = 2 * np.pi * self._fd
        self._adw = self._ad * 2 * np.pi * self._fd
        # Samples evaluated ahead of time for a regular clock (see sample): time -> (disp, vel).
        self._ahead: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._last_t: float | None = None

    def _parts(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        t = t[..., None, None]
        arg = self._w * t + self._ph  # 2 pi f t + phase
        marg = self._wm * t + self._phm
        env = self._a * (1 + MODULATION_DEPTH * np.sin(marg))
        denv = self._dm * np.cos(marg)  # a m 2 pi f_m cos(...)
        sin_arg = np.sin(arg)
        tr = (env * sin_arg).sum(axis=-1)
        tr_v = (denv * sin_arg + env * 2 * np.pi * self._f * np.cos(arg)).sum(axis=-1)
        argd = self._wd * t + self._phd
        dr = (self._ad * np.sin(argd)).sum(axis=-1)
        dr_v = (self._adw * np.cos(argd)).sum(axis=-1)
        return tr, tr_v, dr, dr_v

    def tremor_m(self, t_s: float | np.ndarray) -> np.ndarray:
        """Band-limited tremor displacement [m]: (3,) for a scalar time, (T, 3) for an array."""
        return self._parts(np.asarray(t_s, dtype=float))[0]

    def drift_m(self, t_s: float | np.ndarray) -> np.ndarray:
        """Low-frequency drift displacement [m]: (3,) or (T, 3)."""
        return self._parts(np.asarray(t_s, dtype=float))[2]

    def displacement_m(self, t_s: float | np.ndarray) -> np.ndarray:
        """Tremor plus drift [m]: (3,) or (T, 3)."""
        tr, _, dr, _ = self._parts(np.asarray(t_s, dtype=float))
        return tr + dr

    def velocity_m_s(self, t_s: float | np.ndarray) -> np.ndarray:
        """Time derivative of :meth:`displacement_m` [m/s]."""
        _, tr_v, _, dr_v = self._parts(np.asarray(t_s, dtype=float))
        return tr_v + dr_v

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Displacement and velocity at one time, in one evaluation.

        The realisation is a fixed function of time, so when the calls follow a regular clock
        ``t = k / rate`` (the control loop's), the next ``PREFETCH_SAMPLES`` ticks are
        evaluated in one vectorised call and served from there; a time is served only if it
        is exactly one of those (each value is bit-identical to a single evaluation).
        """
        t = float(t_s)
        ahead = self._ahead.pop(t, None)
        if ahead is None:
            ahead = self._evaluate_from(t)
        self._last_t = t
        return ahead

    def _evaluate_from(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The sample at ``t``; on a regular clock, the next ticks' samples too (kept ahead)."""
        times = self._clock_ticks_from(t)
        if times is None:
            tr, tr_v, dr, dr_v = self._parts(np.asarray(t))
            return tr + dr, tr_v + dr_v
        tr, tr_v, dr, dr_v = self._parts(times)
        # One fresh (3,) array per sample, as a single evaluation returns; each is served once.
        samples = list(zip(map(np.array, tr + dr), map(np.array, tr_v + dr_v)))
        self._ahead = dict(zip(times.tolist()[1:], samples[1:]))
        return samples[0]

    def _clock_ticks_from(self, t: float) -> np.ndarray | None:
        """``PREFETCH_SAMPLES`` ticks ``k / rate``, ``(k + 1) / rate``, ... if ``t`` and the previous
        call are ticks ``k`` and ``k - 1`` of a clock with an integer rate, else ``None``."""
        last = self._last_t
        if last is None or not t - last > 1e-9:
            return None
        rate = round(1.0 / (t - last))
        k = round(t * rate)
        if rate < 1 or k / rate != t or (k - 1) / rate != last:
            return None
        times = np.arange(k, k + PREFETCH_SAMPLES) / rate  # each as k / rate, correctly rounded
        return times if times[0] == t else None  # (not so for huge k: no look-ahead then)

    def grid(self, duration_s: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """Times and displacements (T, 3) on a fixed grid ``k / rate_hz`` over ``duration_s``."""
        n = int(round(duration_s * rate_hz))
        t = np.arange(n) / rate_hz
        return t, self.displacement_m(t)
