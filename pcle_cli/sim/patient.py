"""Patient motion: the eye's translation in the robot base frame as a function of time.

Kinds (``PatientConfig.kind``):

- ``none``: the eye stays at :data:`~pcle_cli.sim.eye.EYE_CENTER_M`.
- ``sinusoid``: breathing-like, ``amplitude_um * sin(2 pi f t + phase)`` along a unit
  direction that is mostly +z: its lateral part is ``lateral_fraction`` of the amplitude in
  a seeded horizontal direction; the phase is seeded too.
- ``steps``: sudden displacements along +z (``dz_um > 0`` moves the eye up, towards the
  probe, so the clearance shrinks by ``dz_um``) from ``t_s`` on; they add up.
- ``both``: the sum of the two.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from numpy.typing import NDArray

from pcle_cli.profile import PatientConfig


class PatientMotion:
    """The eye offset ``offset_m(t_s) -> (3,)`` for a profile's patient section.

    Parameters
    ----------
    cfg
        The motion kind and its parameters.
    rng
        Seeded generator for the sinusoid's phase and lateral direction.
    """

    def __init__(self, cfg: PatientConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.phase_rad = float(rng.uniform(0.0, 2.0 * math.pi))
        az = float(rng.uniform(0.0, 2.0 * math.pi))
        lat = cfg.lateral_fraction
        d = np.array([lat * math.cos(az), lat * math.sin(az), math.sqrt(max(1.0 - lat * lat, 0.0))])
        self.direction = d / np.linalg.norm(d)
        self._sinusoid = cfg.kind in ("sinusoid", "both") and cfg.amplitude_um > 0.0
        self._steps = cfg.kind in ("steps", "both")
        order = sorted(cfg.steps, key=lambda s: s.t_s)
        self._step_t = np.array([s.t_s for s in order], dtype=float)
        self._step_cum_m = np.cumsum([s.dz_um * 1e-6 for s in order]) if order else np.zeros(0)
        self._injected: list[tuple[float, float, float]] = []
        self._moving = self._sinusoid or (self._steps and self._step_t.size > 0)
        # the same values as floats and lists, for offset_xyz
        self._direction_l: list[float] = self.direction.tolist()
        self._step_t_l: list[float] = self._step_t.tolist() if self._steps else []
        self._step_cum_l: list[float] = np.asarray(self._step_cum_m, dtype=float).tolist()

    def inject_jump(self, t0_s: float, t1_s: float, dz_m: float) -> None:
        """Add an injected jump of the eye by ``dz_m`` along +z (towards the probe) for ``t0_s <= t < t1_s``."""
        self._injected.append((float(t0_s), float(t1_s), float(dz_m)))
        self._moving = True

    @property
    def moving(self) -> bool:
        """Whether the eye moves at all (asked at every physics tick: kept, not recomputed)."""
        return self._moving

    def offset_m(self, t_s: float) -> NDArray[np.float64]:
        """Eye translation at time ``t_s`` (metres, base frame)."""
        return np.array(self.offset_xyz(t_s))

    def offset_xyz(self, t_s: float) -> tuple[float, float, float]:
        """:meth:`offset_m` as three floats (the physics tick's path; the same IEEE operations)."""
        x = y = z = 0.0
        if self._sinusoid:
            a_m = self.cfg.amplitude_um * 1e-6
            s = a_m * math.sin(2.0 * math.pi * self.cfg.frequency_hz * t_s + self.phase_rad)
            dx, dy, dz = self._direction_l
            x, y, z = 0.0 + s * dx, 0.0 + s * dy, 0.0 + s * dz
        if self._step_t_l:
            k = bisect.bisect_right(self._step_t_l, t_s)  # np.searchsorted(..., side="right")
            if k:
                z += self._step_cum_l[k - 1]
        for t0, t1, dz_m in self._injected:
            if t0 <= t_s < t1:
                z += dz_m
        return x, y, z
