"""The hybrid control law (paper §II-A, eq. 1; DESIGN §3, §5.4).

``X_dot_des = K_c X_dot_c + K_a X_dot_a`` on ``[v; w]`` twists in the SHER base frame.
The paper's blocks ``R^T Sigma_c R`` and ``R^T Sigma_a R`` are the projections
``P_c = I - n n^T`` (lateral) and ``P_a = n n^T`` (axial) on the unit tissue normal ``n``
(pointing out of the tissue, towards the probe). ``K_c`` keeps the full rotational block
(identity: orientation stays with the operator, DESIGN §5.4); ``K_a`` has none.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcle_cli.jit import kernel

Array = NDArray[np.float64]

_I3 = np.eye(3)
#: ``K_c`` without its translational block: the rotational identity (DESIGN §5.4).
_KC_TEMPLATE = np.zeros((6, 6))
_KC_TEMPLATE[3:, 3:] = _I3


def unit_normal(n: ArrayLike) -> Array:
    """``n`` normalised to unit length; raises ``ValueError`` for a zero or non-finite vector."""
    v = np.asarray(n, dtype=float).reshape(3)
    norm = math.sqrt(float(v.dot(v)))  # np.linalg.norm of a 1-D vector (same dot, same value)
    if not math.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"tissue normal must be a finite non-zero 3-vector, got {v.tolist()}")
    return v / norm


def projections(n: ArrayLike) -> tuple[Array, Array]:
    """The motion specification matrices ``(K_c, K_a)`` (6x6 each) for the normal ``n``.

    ``K_c = blockdiag(I - n n^T, I)``, ``K_a = blockdiag(n n^T, 0)``. On the
    translational block ``K_c + K_a = I``.
    """
    u = unit_normal(n)
    P_a = np.multiply.outer(u, u)  # np.outer without its ravel/asarray layers
    K_c = _KC_TEMPLATE.copy()
    K_c[:3, :3] = _I3 - P_a
    K_a = np.zeros((6, 6))
    K_a[:3, :3] = P_a
    return K_c, K_a


def hybrid_velocity(K_c: ArrayLike, xd_c: ArrayLike, K_a: ArrayLike, xd_a: ArrayLike) -> Array:
    """``K_c xd_c + K_a xd_a`` (6,), the desired probe twist in the base frame."""
    out = np.asarray(K_c, dtype=float) @ np.asarray(xd_c, dtype=float).reshape(6)
    out += np.asarray(K_a, dtype=float) @ np.asarray(xd_a, dtype=float).reshape(6)
    return out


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


def hybrid_twist(n: Array, xd_c: Array, v_axial_m_s: float, lock_orientation: bool = False) -> Array:
    """``K_c xd_c + K_a [v n; 0]`` (6,) for a unit normal ``n``: one kernel, no 6x6 matrices.

    The value of ``hybrid_velocity(*projections(n), xd_c, axial_twist(n, v))`` within rounding
    (``n`` is taken as given, already unit). ``n`` (3,) and ``xd_c`` (6,) float arrays.
    ``lock_orientation``: the rotational part set to zero (:func:`lock_orientation` of it).
    """
    out = np.empty(6)
    _hybrid_twist(n, xd_c, float(v_axial_m_s), bool(lock_orientation), out)
    return out


def axial_twist(n: ArrayLike, v_axial_m_s: float) -> Array:
    """The twist (6,) of a pure axial velocity: ``[v_axial n; 0]``.

    Positive ``v_axial_m_s`` moves along ``n``, away from the tissue (a retraction).
    """
    out = np.zeros(6)
    out[:3] = float(v_axial_m_s) * unit_normal(n)
    return out


def lock_orientation(xd: ArrayLike) -> Array:
    """A copy of the twist ``xd`` (6,) with its rotational part set to zero.

    The paper locks the probe orientation in experiment 3 and in the user study (§IV-V).
    """
    out = np.array(xd, dtype=float).reshape(6)
    out[3:] = 0.0
    return out
