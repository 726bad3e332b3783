"""Work a trial would do before its loop, done ahead: compiled kernels, and the disk-cached arrays.

The hot path is numba kernels (:mod:`pcle_cli.jit`) compiled on first use and kept in numba's
cache. On a machine whose cache is empty (a fresh clone or install) the first use of each kernel
compiles it, seconds each: inside a real-time loop (``--backend ros``, ``pcle sim-node``,
``--input keyboard``, ``--realtime``) that stall would starve the watchdogs and the frame stream.
:func:`warm_kernels` runs a throwaway trial of the framework first, off the clock, so that the
kernels of the loop's usual paths are compiled (or loaded from the cache: about 0.3 s) before the
real-time work begins. Nothing is written; the trial's PyBullet client is closed.

A trial's imager maps its tissue texture and the output-grid model's field maps from the disk
cache (:mod:`pcle_cli.sim.disk_cache`), drawing them on a miss (about 1.5 s for the default
profile). :func:`warm_disk_caches` does that for a seed without a trial, so that a study can draw
each participant's arrays once, before the six jobs that share them (two jobs that miss at the
same time both draw).
"""

from __future__ import annotations

import time
from typing import Any

from pcle_cli.profile import Profile
from pcle_cli.trial.loop import Trial, TrialOptions, trial_world_seed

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


def warm_disk_caches(profile: Profile, seed: int) -> bool:
    """Draw (or find) the disk-cached arrays the imager of a trial of ``seed`` maps; False when the cache is off.

    The imager is built as :class:`~pcle_cli.trial.loop.Trial` builds it (the world's seed, its
    ``imaging`` stream) and dropped: what stays is the cache's files.
    """
    from pcle_cli.cache_dir import cache_root
    from pcle_cli.sim.imaging import PcleImager
    from pcle_cli.sim.world import stream_rng

    if cache_root() is None:  # nothing would be kept for the trial
        return False
    PcleImager(profile.imaging, stream_rng(trial_world_seed(seed), "imaging"))
    return True
