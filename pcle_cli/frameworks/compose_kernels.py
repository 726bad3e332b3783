"""The kernels of :mod:`pcle_cli.frameworks.compose`: a hybrid framework's control tick in one call.

The fused ticks are made of the kernels next to the classes that use them on their own:
:meth:`~pcle_cli.control.teleop.TeleopMapping.twist`, the admittance law, the hybrid twist and
the step gate's pose record (calls across modules are safe with :mod:`pcle_cli.jit`'s cache
folder). ``tests/test_kernels_framework.py`` checks the fused ticks against the frameworks'
Python paths.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pcle_cli.control.admittance import _admittance
from pcle_cli.control.hybrid import _hybrid_twist
from pcle_cli.control.teleop import _teleop_twist_kernel
from pcle_cli.focus.step_judge import _record_pose
from pcle_cli.jit import kernel

Array = NDArray[np.float64]


@kernel
def _autofocus_tick(tick, tip_p, tip_R, xd_c, speed_m_s, lock, ring, rt, rp, n, out):  # pragma: no cover - compiled
    """:class:`AutoFocusAxial` between decisions: the shaft normal into ``n``, the gate's record,
    the hybrid twist into ``out``; returns ``n . p`` (NaN with nothing done when the gate's
    record failed: a full ring or a degenerate shaft)."""
    axial = _record_pose(tick, tip_p, n, tip_R, True, ring, rt, rp)
    if ring[2] == 0:
        _hybrid_twist(n, xd_c, speed_m_s, lock, out)
    return axial


@kernel
def _autofocus_tail(tip_p, tip_R, sc, ring, rt, rp, out):  # pragma: no cover - compiled
    """The axial half of a fused tick (``sc`` as in :func:`_teleop_autofocus_tick`, ``sc[8:14]`` the
    lateral twist): the normal (minus the shaft direction, or with ``sc[15]`` set the one already in
    ``sc[5:8]``), the gate's record, then the hybrid law or the pass-through."""
    n = sc[5:8]
    axial = _record_pose(np.int64(sc[4]), tip_p, n, tip_R, sc[15] == 0.0, ring, rt, rp)
    if ring[2] != 0:
        return 2
    if sc[14] != 0.0:
        _hybrid_twist(n, sc[8:14], sc[2], sc[3] != 0.0, out)
    else:
        for i in range(6):
            out[i] = sc[8 + i]
    sc[4] = axial
    return 0


@kernel
def _teleop_autofocus_tick(p_mtm, R_mtm, tip_p, tip_R, kp, sc, ring, rt, rp, out):  # pragma: no cover - compiled
    """A hybrid-teleop tick between decisions: the teleop twist, then :func:`_autofocus_tail`.

    ``sc`` = ``[dt_s, max_linear_m_s, axial speed, lock, tick, n (3), xd_lateral (6), hybrid, n given]``
    (``hybrid`` 0: the operator has the axial direction, ``out`` is the lateral twist); the
    axial position ``n . p`` is written back into ``sc[4]``. Returns 0, or 1 (the rotation needs
    the Python path) or 2 (the gate's record failed), with nothing recorded, ``out`` unwritten.
    """
    if _teleop_twist_kernel(p_mtm, R_mtm, tip_p, tip_R, kp, sc[0], sc[1], sc[3] != 0.0, sc[8:14]):
        return 1
    return _autofocus_tail(tip_p, tip_R, sc, ring, rt, rp, out)


@kernel
def _admittance_autofocus_tick(F, tip_p, tip_R, sc, ring, rt, rp, out):  # pragma: no cover - compiled
    """A hybrid-cooperative tick between decisions: the admittance twist, then :func:`_autofocus_tail`.

    ``sc`` as in :func:`_teleop_autofocus_tick` with ``[alpha_m_s_per_n, alpha_rot_rad_s_per_nm]``
    in its first two places; returns 0, or 2 (the gate's record failed, nothing recorded).
    """
    xd = sc[8:14]
    _admittance(sc[0], sc[1], F, tip_R, tip_p, xd)
    if sc[3] != 0.0:
        xd[3] = 0.0
        xd[4] = 0.0
        xd[5] = 0.0
    return _autofocus_tail(tip_p, tip_R, sc, ring, rt, rp, out)
