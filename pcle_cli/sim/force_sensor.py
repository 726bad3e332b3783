"""The 6-DOF force/torque sensor at the SHER handle (ATI Nano17-like, paper §II-A).

A reading is ``quantise(true + bias + noise)``: per-axis Gaussian noise (std from the
profile), a constant bias drawn once per sensor (per-axis std from the profile: the
residual offset after taring), and quantisation to the sensor resolution (the Nano17's
SI-12-0.12 calibration resolves about 1/320 N = 3.1 mN and 1/64 N mm = 15.6 uN m).
All randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcle_cli.profile import CooperativeConfig

Array = NDArray[np.float64]
#: Below this magnitude a handful of values and their sum are surely finite.
_HUGE = 1e300


#: Readings whose noise draws a sensor takes from its generator at once (assumption: 256 readings
#: are 1.3 s at the control rate, 12 kB).
NOISE_BLOCK_N = 256


class NoisyQuantisedSensor:
    """Per-axis ``quantise(true + bias + noise)`` (the model of every force sensor here).

    Parameters
    ----------
    noise_std, resolution, bias_std : per-axis arrays of one length (0: none).
    rng : seeded generator; the bias is drawn from it at construction, the noise per reading.
    """

    def __init__(self, noise_std: ArrayLike, resolution: ArrayLike, bias_std: ArrayLike,
                 rng: np.random.Generator) -> None:
        self._rng = rng
        self.noise_std = np.array(noise_std, dtype=float).reshape(-1)
        self._n = self.noise_std.size
        self.resolution = resolution
        self.bias = rng.normal(0.0, 1.0, size=self._n) * np.array(bias_std, dtype=float).reshape(self._n)
        self._normals = np.zeros((0, self._n))  # the readings' draws, a block ahead (:meth:`next_normals`)
        self._normal_row = 0

    def next_normals(self) -> Array:
        """The next reading's standard normals, one per axis (a row of a block: do not modify it).

        The values of ``rng.normal(0.0, 1.0, size=n)`` at each reading: a block of
        :data:`NOISE_BLOCK_N` readings is drawn at once (the generator fills it in the same order
        as the readings' draws one by one) and put through ``normal``'s own ``0 + 1 z``. Drawn
        singly, a reading's six normals cost about 1.5 us, 0.3 us from the block (measured in issue
        15's twelfth round). The generator is this sensor's alone, so no other draw moves.
        """
        i = self._normal_row
        if i >= self._normals.shape[0]:
            self._normals = 0.0 + 1.0 * self._rng.standard_normal((NOISE_BLOCK_N, self._n))
            i = 0
        self._normal_row = i + 1
        return self._normals[i]

    @property
    def resolution(self) -> Array:
        """Quantisation step per axis; 0 means none."""
        return self._resolution

    @resolution.setter
    def resolution(self, value: ArrayLike) -> None:
        self._resolution = np.array(value, dtype=float).reshape(self._n)
        self._resolution.flags.writeable = False
        self._res_list = self._resolution.tolist()

    def measure(self, true_value: ArrayLike) -> Array:
        """One reading of ``true_value`` (one value per axis).

        Computed on Python floats, element by element as
        ``where(res > 0, rint((w + bias + noise std) / res) res, w + bias + noise std)``
        (bit-identical to it, signed zeros included).
        """
        w = np.asarray(true_value, dtype=float).reshape(self._n).tolist()
        # finite values below 1e300 have a finite sum in any order; others ask NumPy
        if not (math.isfinite(sum(w)) and -_HUGE < min(w) and max(w) < _HUGE) and not np.isfinite(np.sum(w)):
            raise ValueError(f"{type(self).__name__}.measure: the true value must be finite")
        noise = self.next_normals().tolist()
        out = []
        for wi, bi, ni, si, res in zip(w, self.bias.tolist(), noise, self.noise_std.tolist(), self._res_list):
            x = wi + bi + ni * si
            if res > 0:
                y = x / res
                # rint keeps the sign of its argument (-0.0 for small negatives); round() gives an int
                x = (math.copysign(round(y), y) if math.isfinite(y) else float(np.round(y))) * res
            out.append(x)
        return np.array(out)


class ForceSensor(NoisyQuantisedSensor):
    """Simulated wrench sensor: ``measure(true_wrench_ee) -> (6,)`` ``[f (N); m (N m)]``.

    Parameters
    ----------
    cfg : the cooperative profile section (noise, resolution and bias of forces and torques).
    rng : seeded generator; the bias is drawn from it at construction.
    """

    def __init__(self, cfg: CooperativeConfig, rng: np.random.Generator) -> None:
        super().__init__([cfg.force_noise_n] * 3 + [cfg.torque_noise_nm] * 3,
                         [cfg.force_resolution_n] * 3 + [cfg.torque_resolution_nm] * 3,
                         [cfg.force_bias_n] * 3 + [cfg.torque_bias_nm] * 3, rng)
