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

import math

import numpy as np

from pcle_cli.jit import kernel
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
        # Samples evaluated ahead of time for a regular clock (see sample): their times, and
        # displacements and velocities (rows; the last row holds a single evaluation off the
        # clock); _next is the row the next tick would read.
        self._ahead_t = np.full(PREFETCH_SAMPLES, np.nan)
        self._ahead_d = np.zeros((PREFETCH_SAMPLES + 1, 3))
        self._ahead_v = np.zeros((PREFETCH_SAMPLES + 1, 3))
        self._ahead_times: list[float] = []
        self._rate = 1
        #: The row the next tick would read and the time of the last sample (NaN: none), an
        #: array so that the operator's tick kernel can serve a sample (see model._act).
        self._tstate = np.array([0.0, np.nan])

    @property
    def _next(self) -> int:
        return int(self._tstate[0])

    @_next.setter
    def _next(self, value: int) -> None:
        self._tstate[0] = value

    @property
    def _last_t(self) -> float | None:
        t = float(self._tstate[1])
        return None if t != t else t

    @_last_t.setter
    def _last_t(self, value: float | None) -> None:
        self._tstate[1] = np.nan if value is None else value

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
        evaluated in one kernel call (:func:`_tremor_clock`) and served from there, in order;
        a time is served only if it is exactly one of those still ahead. Other times are
        single evaluations (:meth:`_parts`, bit for bit). Fresh arrays every call.
        """
        i = self._row(float(t_s))
        return self._ahead_d[i].copy(), self._ahead_v[i].copy()

    def _row(self, t: float) -> int:
        """The row of ``_ahead_d``/``_ahead_v`` that holds the sample at ``t`` (evaluating it if needed)."""
        i = self._next
        times = self._ahead_times
        if i < len(times) and (times[i] == t or (times[i] < t <= times[-1] and t in times[i:])):
            if times[i] != t:  # skipped ahead along the same clock
                i = times.index(t, i)
            self._next = i + 1
            self._last_t = t
            return i
        clock = self._clock_ticks_from(t)
        self._last_t = t
        if clock is None:
            one = PREFETCH_SAMPLES
            self._evaluate(np.array([t]), self._ahead_d[one:], self._ahead_v[one:])
            return one
        self._ahead_t[:] = clock
        n = PREFETCH_SAMPLES
        _tremor_clock(self._ahead_t, 1.0 / self._rate, self._w, self._ph, self._wm, self._phm, self._a, self._dm,
                      self._f, self._wd, self._phd, self._ad, self._adw, self._ahead_d[:n], self._ahead_v[:n])
        self._ahead_times = clock.tolist()
        self._next = 1
        return 0

    def _evaluate(self, times: np.ndarray, out_d: np.ndarray, out_v: np.ndarray) -> None:
        """Displacements and velocities at ``times`` into ``out_d``, ``out_v`` (T, 3) (the kernel)."""
        _tremor_samples(times, self._w, self._ph, self._wm, self._phm, self._a, self._dm, self._f,
                        self._wd, self._phd, self._ad, self._adw, out_d, out_v)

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
        self._rate = rate
        return times if times[0] == t else None  # (not so for huge k: no look-ahead then)

    def grid(self, duration_s: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """Times and displacements (T, 3) on a fixed grid ``k / rate_hz`` over ``duration_s``."""
        n = int(round(duration_s * rate_hz))
        t = np.arange(n) / rate_hz
        return t, self.displacement_m(t)


# ---------------------------------------------------------------------- kernel


@kernel
def _pairwise_row(x: np.ndarray) -> float:
    """``x.sum()`` of a short contiguous row in numpy's order (pairwise: 8 partial sums, n <= 128)."""
    n = x.shape[0]
    if n < 8:
        res = 0.0
        for i in range(n):
            res += x[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    m = n - n % 8
    i = 8
    while i < m:
        r0 += x[i]
        r1 += x[i + 1]
        r2 += x[i + 2]
        r3 += x[i + 3]
        r4 += x[i + 4]
        r5 += x[i + 5]
        r6 += x[i + 6]
        r7 += x[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += x[i]
        i += 1
    return res


@kernel
def _tremor_samples(times: np.ndarray, w: np.ndarray, ph: np.ndarray, wm: np.ndarray, phm: np.ndarray,
                    a: np.ndarray, dm: np.ndarray, f: np.ndarray, wd: np.ndarray, phd: np.ndarray,
                    ad: np.ndarray, adw: np.ndarray, out_d: np.ndarray, out_v: np.ndarray) -> None:
    """:meth:`Tremor._parts` at each of ``times``, summed (tremor + drift) into ``out_d``, ``out_v`` (T, 3).

    Each term is formed in the order ``_parts`` writes it and each axis's sum over the
    components is numpy's pairwise sum (``_pairwise_row``), so the values are bit-identical.
    Components are at most 128 per axis.
    """
    n_tr = w.shape[1]
    n_dr = wd.shape[1]
    tr = np.empty(n_tr)
    tr_v = np.empty(n_tr)
    dr = np.empty(n_dr)
    dr_v = np.empty(n_dr)
    pi = np.pi
    for k in range(times.shape[0]):
        t = times[k]
        for ax in range(3):
            for c in range(n_tr):
                arg = w[ax, c] * t + ph[ax, c]
                marg = wm[ax, c] * t + phm[ax, c]
                env = a[ax, c] * (1 + MODULATION_DEPTH * math.sin(marg))
                denv = dm[ax, c] * math.cos(marg)
                sin_arg = math.sin(arg)
                tr[c] = env * sin_arg
                tr_v[c] = denv * sin_arg + env * 2 * pi * f[ax, c] * math.cos(arg)
            for c in range(n_dr):
                argd = wd[ax, c] * t + phd[ax, c]
                dr[c] = ad[ax, c] * math.sin(argd)
                dr_v[c] = adw[ax, c] * math.cos(argd)
            out_d[k, ax] = _pairwise_row(tr) + _pairwise_row(dr)
            out_v[k, ax] = _pairwise_row(tr_v) + _pairwise_row(dr_v)


@kernel
def _tremor_clock(times: np.ndarray, dt_s: float, w: np.ndarray, ph: np.ndarray, wm: np.ndarray, phm: np.ndarray,
                  a: np.ndarray, dm: np.ndarray, f: np.ndarray, wd: np.ndarray, phd: np.ndarray,
                  ad: np.ndarray, adw: np.ndarray, out_d: np.ndarray, out_v: np.ndarray) -> None:
    """:func:`_tremor_samples` on a regular clock ``times[k] = times[0] + k dt_s`` (k / rate).

    The sines and cosines of the first time are evaluated, those of the next ones by rotating
    each line's phasor by its angle per step (``w dt``), so a block of T samples costs two
    evaluations of the trigonometric functions instead of T. The rotation's rounding grows by
    about one ulp per step: over a block (``PREFETCH_SAMPLES``) the values agree with the
    direct evaluation to ~1e-14 of the amplitude, below the direct formula's own rounding of
    its phase ``w t + phase`` (|w t| x 1e-16 rad).
    """
    n_tr = w.shape[1]
    n_dr = wd.shape[1]
    sa = np.empty((3, n_tr))
    ca = np.empty((3, n_tr))
    sm = np.empty((3, n_tr))
    cm = np.empty((3, n_tr))
    ra_s = np.empty((3, n_tr))
    ra_c = np.empty((3, n_tr))
    rm_s = np.empty((3, n_tr))
    rm_c = np.empty((3, n_tr))
    sd = np.empty((3, n_dr))
    cd = np.empty((3, n_dr))
    rd_s = np.empty((3, n_dr))
    rd_c = np.empty((3, n_dr))
    tr = np.empty(n_tr)
    tr_v = np.empty(n_tr)
    dr = np.empty(n_dr)
    dr_v = np.empty(n_dr)
    pi = np.pi
    t0 = times[0]
    for ax in range(3):
        for c in range(n_tr):
            arg = w[ax, c] * t0 + ph[ax, c]
            marg = wm[ax, c] * t0 + phm[ax, c]
            sa[ax, c], ca[ax, c] = math.sin(arg), math.cos(arg)
            sm[ax, c], cm[ax, c] = math.sin(marg), math.cos(marg)
            ra_s[ax, c], ra_c[ax, c] = math.sin(w[ax, c] * dt_s), math.cos(w[ax, c] * dt_s)
            rm_s[ax, c], rm_c[ax, c] = math.sin(wm[ax, c] * dt_s), math.cos(wm[ax, c] * dt_s)
        for c in range(n_dr):
            argd = wd[ax, c] * t0 + phd[ax, c]
            sd[ax, c], cd[ax, c] = math.sin(argd), math.cos(argd)
            rd_s[ax, c], rd_c[ax, c] = math.sin(wd[ax, c] * dt_s), math.cos(wd[ax, c] * dt_s)
    for k in range(times.shape[0]):
        if k > 0:
            for ax in range(3):
                for c in range(n_tr):
                    s_, c_ = sa[ax, c], ca[ax, c]
                    sa[ax, c] = s_ * ra_c[ax, c] + c_ * ra_s[ax, c]
                    ca[ax, c] = c_ * ra_c[ax, c] - s_ * ra_s[ax, c]
                    s_, c_ = sm[ax, c], cm[ax, c]
                    sm[ax, c] = s_ * rm_c[ax, c] + c_ * rm_s[ax, c]
                    cm[ax, c] = c_ * rm_c[ax, c] - s_ * rm_s[ax, c]
                for c in range(n_dr):
                    s_, c_ = sd[ax, c], cd[ax, c]
                    sd[ax, c] = s_ * rd_c[ax, c] + c_ * rd_s[ax, c]
                    cd[ax, c] = c_ * rd_c[ax, c] - s_ * rd_s[ax, c]
        for ax in range(3):
            for c in range(n_tr):
                env = a[ax, c] * (1 + MODULATION_DEPTH * sm[ax, c])
                denv = dm[ax, c] * cm[ax, c]
                tr[c] = env * sa[ax, c]
                tr_v[c] = denv * sa[ax, c] + env * 2 * pi * f[ax, c] * ca[ax, c]
            for c in range(n_dr):
                dr[c] = ad[ax, c] * sd[ax, c]
                dr_v[c] = adw[ax, c] * cd[ax, c]
            out_d[k, ax] = _pairwise_row(tr) + _pairwise_row(dr)
            out_v[k, ax] = _pairwise_row(tr_v) + _pairwise_row(dr_v)
