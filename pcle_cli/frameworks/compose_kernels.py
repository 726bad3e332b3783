"""The kernels of :mod:`pcle_cli.frameworks.compose`: a hybrid framework's control tick in one call.

A kernel calls only kernels of its own module (numba's cache is keyed by the module's own
source, :mod:`pcle_cli.jit`), so the building blocks the fused ticks are made of are copies,
line for line, of the kernels next to the classes that use them on their own:
:meth:`~pcle_cli.control.teleop.TeleopMapping.twist`, the admittance law, the hybrid twist and
the step gate's pose record. ``tests/test_kernels_framework.py`` checks each copy against its
original and the fused ticks against the frameworks' Python paths.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pcle_cli.jit import kernel

Array = NDArray[np.float64]


# a copy of pcle_cli.control.teleop._teleop_twist_kernel (same-module calls only: pcle_cli/jit.py)
@kernel
def _teleop_twist_kernel(p_mtm: Array, R_mtm: Array, p_sher: Array, R_sher: Array, params: Array, dt_s: float,
                         max_linear: float, lock: bool, out: Array) -> int:  # pragma: no cover - compiled
    """:meth:`TeleopMapping.twist` into ``out`` (6,): the two kernels above in one call.

    ``params`` = ``[p_MTM,0 (3), p_SHER,0 (3), R^-1 (9), beta]``. Returns 1 (``out`` not
    complete) when the rotation needs :func:`~pcle_cli.control.spatial.rodrigues` and the
    orientation is not locked.
    """
    beta = params[15]
    d0, d1, d2 = p_mtm[0] - params[0], p_mtm[1] - params[1], p_mtm[2] - params[2]
    for i in range(3):
        r = 6 + 3 * i
        eps = beta * (params[r] * d0 + params[r + 1] * d1 + params[r + 2] * d2) - (p_sher[i] - params[3 + i])
        out[i] = eps / dt_s
    n = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    if n > max_linear:
        f = max_linear / n
        out[0], out[1], out[2] = out[0] * f, out[1] * f, out[2] * f
    if lock:
        out[3] = 0.0
        out[4] = 0.0
        out[5] = 0.0
        return 0
    A = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            A[i, j] = R_sher[0, i] * params[6 + j] + R_sher[1, i] * params[9 + j] + R_sher[2, i] * params[12 + j]
    E = np.empty(9)
    for i in range(3):
        for j in range(3):
            E[3 * i + j] = A[i, 0] * R_mtm[0, j] + A[i, 1] * R_mtm[1, j] + A[i, 2] * R_mtm[2, j]
    c = 0.5 * (E[0] + E[4] + E[8] - 1.0)
    if not (-0.99 < c <= 1.0 + 1e-12):
        return 1
    w0 = 0.5 * (E[7] - E[5])
    w1 = 0.5 * (E[2] - E[6])
    w2 = 0.5 * (E[3] - E[1])
    s = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if s >= 1e-12:
        f = math.atan2(s, min(c, 1.0)) / s
        w0, w1, w2 = w0 * f, w1 * f, w2 * f
    for i in range(3):
        out[3 + i] = (R_sher[i, 0] * w0 + R_sher[i, 1] * w1 + R_sher[i, 2] * w2) / dt_s
    return 0


# a copy of pcle_cli.control.admittance._admittance (same-module calls only: pcle_cli/jit.py)
@kernel
def _admittance(alpha, alpha_rot, F, R, p, out):  # pragma: no cover - compiled
    # Ad(R, p) @ [alpha f; alpha_rot m] with the adjoint's blocks written out:
    # v = R (alpha f) + (skew(p) R)(alpha_rot m), w = R (alpha_rot m).
    px = p[0]
    py = p[1]
    pz = p[2]
    for i in range(3):
        # row i of skew(p): (0, -z, y), (z, 0, -x), (-y, x, 0)
        if i == 0:
            s0, s1, s2 = 0.0, -pz, py
        elif i == 1:
            s0, s1, s2 = pz, 0.0, -px
        else:
            s0, s1, s2 = -py, px, 0.0
        v = 0.0
        w = 0.0
        for j in range(3):
            a = s0 * R[0, j] + s1 * R[1, j] + s2 * R[2, j]  # (skew(p) R)[i, j]
            m = alpha_rot * F[3 + j]
            v += R[i, j] * (alpha * F[j]) + a * m
            w += R[i, j] * m
        out[i] = v
        out[3 + i] = w


# a copy of pcle_cli.control.hybrid._hybrid_twist (same-module calls only: pcle_cli/jit.py)
@kernel
def _hybrid_twist(n, xd_c, v_axial_m_s, lock, out):  # pragma: no cover - compiled
    # K_c xd_c + K_a [v n; 0] with the matrices' rows written out: (I - n n^T) v_c + n n^T (v n); w_c
    va0 = n[0] * v_axial_m_s
    va1 = n[1] * v_axial_m_s
    va2 = n[2] * v_axial_m_s
    for i in range(3):
        lat = 0.0
        ax = 0.0
        for j in range(3):
            pa = n[i] * n[j]
            pc = (1.0 if i == j else 0.0) - pa
            lat += pc * xd_c[j]
            ax += pa * (va0 if j == 0 else (va1 if j == 1 else va2))
        out[i] = lat + ax
    for i in range(3, 6):
        out[i] = 0.0 if lock else xd_c[i] + 0.0


# a copy of pcle_cli.focus.step_judge._record_pose (same-module calls only: pcle_cli/jit.py)
@kernel
def _record_pose(tick, p, n, R, shaft, ring, rt, rp):  # pragma: no cover - compiled
    """Append ``(tick, p)`` to the pose ring, drop what is older than the history, return ``n . p``.

    ``shaft``: the normal is minus the shaft direction ``R[:, 2]``, normalised, written into
    ``n`` (a degenerate shaft records nothing: status 2). A full ring records nothing (status 1);
    the caller grows it and calls again. NaN is returned whenever nothing was recorded.
    """
    if shaft:
        x = R[0, 2]
        y = R[1, 2]
        z = R[2, 2]
        norm = math.sqrt(x * x + y * y + z * z)
        if not (math.isfinite(norm) and norm >= 1e-12):
            ring[2] = 2
            return math.nan
        n[0] = -x / norm
        n[1] = -y / norm
        n[2] = -z / norm
    head = ring[0]
    count = ring[1]
    cap = rt.shape[0]
    if count == cap:
        ring[2] = 1
        return math.nan
    i = (head + count) % cap
    rt[i] = tick
    rp[i, 0] = p[0]
    rp[i, 1] = p[1]
    rp[i, 2] = p[2]
    count += 1
    oldest = tick - ring[3]
    while count > 2 and rt[(head + 1) % cap] < oldest:
        head = (head + 1) % cap
        count -= 1
    ring[0] = head
    ring[1] = count
    ring[2] = 0
    return n[0] * p[0] + n[1] * p[1] + n[2] * p[2]  # n . p (the order of a 3-term dot)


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
    lateral twist): the shaft normal, the gate's record, then the hybrid law or the pass-through."""
    n = sc[5:8]
    axial = _record_pose(np.int64(sc[4]), tip_p, n, tip_R, True, ring, rt, rp)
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

    ``sc`` = ``[dt_s, max_linear_m_s, axial speed, lock, tick, n (3), xd_lateral (6), hybrid]``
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
