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
_TWO_PI = 2 * np.pi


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
        self._init_sample_buffers(n_tremor, n_drift)

    def _init_sample_buffers(self, n_tremor: int, n_drift: int) -> None:
        """Flat rates/phases and preallocated buffers for :meth:`sample` (one time per call).

        All angles (carriers, modulations, drift) sit in one flat array, so one multiply-add,
        one ``sin`` and one ``cos`` serve them all; numpy's ``sin``/``cos`` are elementwise,
        so each value is the one ``_parts`` computes. The per-row products of each part are
        written into one (2, 3, n) buffer and summed along the last axis in one reduction,
        the same per-row summation as ``_parts``' separate sums.
        """
        nt, nd = 3 * n_tremor, 3 * n_drift
        self._w_all = np.concatenate([self._w.ravel(), self._wm.ravel(), self._wd.ravel()])
        self._ph_all = np.concatenate([self._ph.ravel(), self._phm.ravel(), self._phd.ravel()])
        self._arg_buf = np.empty_like(self._w_all)
        self._sin_buf = np.empty_like(self._w_all)
        self._cos_buf = np.empty_like(self._w_all)
        shape_t, shape_d = (3, n_tremor), (3, n_drift)
        self._sin_arg = self._sin_buf[:nt].reshape(shape_t)
        self._cos_arg = self._cos_buf[:nt].reshape(shape_t)
        self._sin_marg = self._sin_buf[nt:2 * nt].reshape(shape_t)
        self._cos_marg = self._cos_buf[nt:2 * nt].reshape(shape_t)
        self._sin_argd = self._sin_buf[2 * nt:].reshape(shape_d)
        self._cos_argd = self._cos_buf[2 * nt:].reshape(shape_d)
        self._env_buf = np.empty(shape_t)
        self._tmp_buf = np.empty(shape_t)
        self._prod_t = np.empty((2,) + shape_t)  # env sin(arg) | its time derivative
        self._prod_d = np.empty((2,) + shape_d)  # ad sin(argd) | its time derivative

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

        Bit-identical to ``tr + dr, tr_v + dr_v`` of :meth:`_parts` (each step below is the
        same elementwise operation in the same order), with far fewer numpy calls.
        """
        t = float(t_s)
        mul, add = np.multiply, np.add
        arg = mul(self._w_all, t, out=self._arg_buf)
        add(arg, self._ph_all, out=arg)  # all of w t + phase
        np.sin(arg, out=self._sin_buf)
        np.cos(arg, out=self._cos_buf)
        sin_arg = self._sin_arg
        # env = a (1 + m sin(marg))
        env = mul(self._sin_marg, MODULATION_DEPTH, out=self._env_buf)
        add(env, 1.0, out=env)
        mul(env, self._a, out=env)
        prod_t = self._prod_t
        mul(env, sin_arg, out=prod_t[0])
        # denv sin(arg) + env 2 pi f cos(arg); env * 2 * pi == env * (2 pi) exactly (power of 2).
        tmp = mul(env, _TWO_PI, out=self._tmp_buf)
        mul(tmp, self._f, out=tmp)
        mul(tmp, self._cos_arg, out=tmp)
        vel = mul(self._dm, self._cos_marg, out=prod_t[1])
        mul(vel, sin_arg, out=vel)
        add(vel, tmp, out=vel)
        prod_d = self._prod_d
        mul(self._ad, self._sin_argd, out=prod_d[0])
        mul(self._adw, self._cos_argd, out=prod_d[1])
        total = prod_t.sum(axis=-1)
        total += prod_d.sum(axis=-1)
        return total[0], total[1]

    def grid(self, duration_s: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """Times and displacements (T, 3) on a fixed grid ``k / rate_hz`` over ``duration_s``."""
        n = int(round(duration_s * rate_hz))
        t = np.arange(n) / rate_hz
        return t, self.displacement_m(t)
