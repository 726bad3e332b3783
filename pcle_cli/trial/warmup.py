"""Compile or load the loop's kernels before real-time work starts.

The hot path is numba kernels (:mod:`pcle_cli.jit`) compiled on first use and kept in numba's
cache. On a machine whose cache is empty (a fresh clone or install) the first use of each kernel
compiles it, seconds each: inside a real-time loop (``--backend ros``, ``pcle sim-node``,
``--input keyboard``, ``--realtime``) that stall would starve the watchdogs and the frame stream.
:func:`warm_kernels` runs a throwaway trial of the framework first, off the clock, so that the
kernels of the loop's usual paths are compiled (or loaded from the cache: about 0.3 s) before the
real-time work begins. Nothing is written; the trial's PyBullet client is closed.
"""

from __future__ import annotations

import time
from typing import Any

from pcle_cli.profile import Profile
from pcle_cli.trial.loop import Trial, TrialOptions

#: Simulated seconds of the throwaway trial: a few frames, control ticks and decisions (assumption).
WARM_UP_S = 0.3


def warm_kernels(profile: Profile, framework: str, sim_s: float = WARM_UP_S, *, prior: Any | None = None,
                 axial_variant: str = "combined") -> float:
    """Run ``framework`` for ``sim_s`` simulated seconds in a throwaway trial; returns the wall seconds it took.

    ``prior`` and ``axial_variant`` as the real-time run will use them (Algorithm 2's path).
    """
    t0 = time.perf_counter()
    trial = Trial(profile, TrialOptions(framework=framework, seed=0, duration_s=sim_s, prior=prior,
                                        axial_variant=axial_variant))
    try:
        trial.run()
    finally:
        trial.close()
    return time.perf_counter() - t0
