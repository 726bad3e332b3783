"""Haptic feedback at the MTM (paper §III-B): compliance wrench and joint torque.

Sign convention. The paper writes ``F_p = k_p eps + b V``, ``F_R = k_R theta`` as gains on
magnitudes. pcle returns the wrench *applied to the MTM handle*, i.e. felt by the hand, with
restoring signs: the elastic part pulls the hand back towards the pose that matches the
SHER (against the error) and the damping part resists the hand's velocity::

    W = -[k_p eps + b V; k_R theta]

Frames. ``W`` is in the MTM base frame. The tracking error lives in the SHER base and is
scaled by ``beta``; map it back first with
:meth:`pcle_cli.control.teleop.TeleopMapping.error_in_mtm` (``eps_mtm = R_MTM-SHER eps /
beta``, ``theta_mtm = R_MTM-SHER theta``): the spring then acts on the hand's own lead over
the SHER, so an MTM-side error of 1 mm gives ``k_p * 1 mm = 0.05 N`` with the paper's gains.

Torque. ``tau = J^T W + tau_gc`` (DESIGN §5.3: the paper's ``J^-1`` is a typo; a wrench
maps to joint torques through the transpose).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcle_cli.control.floats import floats3 as _floats3

Array = NDArray[np.float64]


def compliance_wrench(
    eps: ArrayLike,
    theta: ArrayLike,
    v_mtm: ArrayLike,
    k_p: float,
    b: float,
    k_r: float,
) -> Array:
    """The haptic wrench ``[f (N); m (N m)]`` (6,) felt at the MTM handle, MTM base frame.

    Parameters
    ----------
    eps : (3,) translational error in the MTM base frame, m (hand ahead of the SHER > 0).
    theta : (3,) rotational error (rotation vector) in the MTM base frame, rad.
    v_mtm : (3,) linear velocity of the MTM handle in its base frame, m/s.
    k_p : elasticity, N/m (paper: 50). b : damping, N s/m (paper: 5). k_r : N m/rad.
    """
    kp, bv, kr = float(k_p), float(b), float(k_r)
    e, v = _floats3(eps), _floats3(v_mtm)
    # element by element on Python floats as -[k_p e + b v; k_r theta] (bit-identical to it)
    return np.array([-(kp * e[0] + bv * v[0]), -(kp * e[1] + bv * v[1]), -(kp * e[2] + bv * v[2]),
                     *[-(kr * t) for t in _floats3(theta)]])


def haptic_torque(J_mtm: ArrayLike, W: ArrayLike, tau_gc: ArrayLike) -> Array:
    """Joint torques ``J^T W + tau_gc`` (n,) for the MTM.

    ``J_mtm`` is the (6, n) geometric Jacobian of the handle in the MTM base (rows
    ``[v; w]``), ``W`` the (6,) wrench at the handle, ``tau_gc`` the (n,) gravity torque.
    """
    J = np.asarray(J_mtm, dtype=float)
    if J.ndim != 2 or J.shape[0] != 6:
        raise ValueError(f"J_mtm must be (6, n), got {J.shape}")
    tau = np.asarray(tau_gc, dtype=float).reshape(J.shape[1])
    return J.T.dot(np.asarray(W, dtype=float).reshape(6)) + tau  # .dot: the same BLAS product as @, sooner
