"""Cooperative (admittance) control of the lateral motion (paper §II-A).

``X_dot_ee = alpha F_ee`` in the end-effector (sensor) frame, then
``X_dot_c = Ad_{r,ee} X_dot_ee`` with the full 6x6 adjoint of :mod:`pcle_cli.control.spatial`.
The wrench ``F_ee = [f; m]`` (N, N m) is mapped to a ``[v; w]`` twist with two gains: the
translational admittance ``alpha`` (m/s per N, the paper's alpha) on the force, and a
separate rotational admittance (rad/s per N m) on the torque, because a force gain has
the wrong units for a torque. The paper prints a single alpha; a zero rotational gain
ignores the sensed torque (orientation held).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcle_cli.control.spatial import adjoint
from pcle_cli.jit import kernel

Array = NDArray[np.float64]
_F64 = np.dtype(np.float64)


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


def admittance_velocity(
    alpha_m_s_per_n: float,
    F_ee: ArrayLike,
    R_ee: ArrayLike,
    p_ee: ArrayLike,
    alpha_rot_rad_s_per_nm: float = 0.0,
) -> Array:
    """The cooperative twist ``X_dot_c`` (6,) in the base frame from the handle wrench.

    Parameters
    ----------
    alpha_m_s_per_n : translational admittance gain, m/s per N.
    F_ee : (6,) wrench ``[f (N); m (N m)]`` in the end-effector frame (sensor reading).
    R_ee, p_ee : pose of the end-effector frame in the base frame (``R`` 3x3, ``p`` m).
    alpha_rot_rad_s_per_nm : rotational admittance gain, rad/s per N m (0 ignores torques).

    Returns
    -------
    (6,) twist ``[v; w]`` = ``Ad(R_ee, p_ee) @ [alpha f; alpha_rot m]``.
    """
    if (type(F_ee) is np.ndarray and F_ee.dtype is _F64 and F_ee.shape == (6,) and type(R_ee) is np.ndarray
            and R_ee.dtype is _F64 and R_ee.shape == (3, 3) and type(p_ee) is np.ndarray and p_ee.dtype is _F64
            and p_ee.shape == (3,)):
        out = np.empty(6)  # one kernel: the adjoint's products without the 6x6 matrix
        _admittance(float(alpha_m_s_per_n), float(alpha_rot_rad_s_per_nm), F_ee, R_ee, p_ee, out)
        return out
    F = np.asarray(F_ee, dtype=float).reshape(6)
    xd_ee = np.concatenate([float(alpha_m_s_per_n) * F[:3], float(alpha_rot_rad_s_per_nm) * F[3:]])
    return adjoint(R_ee, p_ee) @ xd_ee
