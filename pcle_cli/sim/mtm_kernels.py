"""Compiled kernel of the virtual MTM (:mod:`pcle_cli.sim.mtm`): its state from one joint read.

One kernel, :func:`mtm_state`, turns one joint-state read ``[q; qd]`` into everything the
haptic tick needs of the arm, in double precision: the handle pose (standard-DH forward
kinematics, the same chain as :func:`pcle_cli.sim.mtm_urdf.dh_forward_kinematics`), the
geometric Jacobian of the handle (the origin of the last DH frame, which is also the tip link's
origin and centre of mass, so it is the point PyBullet's ``calculateJacobian`` refers to), the
twist ``J qd`` and the gravity torque (what PyBullet's ``calculateInverseDynamics`` gives at
zero velocity and acceleration: the static torques of the URDF's link masses at their centres
of mass). PyBullet stays the model of record for the arm's dynamics; this kernel only saves
the calls (``tests/test_kernels_mtm.py`` checks it against ``calculateJacobian`` and
``calculateInverseDynamics`` at random poses).

Layout of the output vector ``out`` (:func:`state_size` floats), all in the MTM base frame::

    out[0:3]                  handle position p, m
    out[3:12]                 handle rotation R, row-major
    out[12:18]                twist J qd, [v (m/s); w (rad/s)]
    out[18:18 + 6n]           Jacobian J (6, n), row-major, rows [v; w]
    out[18 + 6n:18 + 7n]      gravity torque tau_gc (n,), N m

The DH table is an ``(n, 4)`` array of rows ``[alpha, a, d, offset]`` (:func:`dh_array`), the
links' inertial data an ``(n, 4)`` array ``[mass, com (3,)]``
(:func:`pcle_cli.sim.mtm_urdf.gravity_table`), gravity a (3,) acceleration (m/s^2).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pcle_cli.jit import kernel

Array = NDArray[np.float64]


def state_size(n: int) -> int:
    """Length of :func:`mtm_state`'s output for ``n`` joints."""
    return 18 + 7 * n


def dh_array(links: tuple) -> Array:  # type: ignore[type-arg]
    """The ``(n, 4)`` table ``[alpha, a, d, offset]`` of standard-DH rows (``DHLink``), read-only."""
    out = np.array([[lk.alpha_rad, lk.a_m, lk.d_m, lk.offset_rad] for lk in links], dtype=float).reshape(-1, 4)
    out.flags.writeable = False
    return out


@kernel
def mtm_state(qqd: Array, dh: Array, inertial: Array, gravity: Array, out: Array) -> None:  # pragma: no cover - compiled
    """Handle pose, twist, Jacobian and gravity torque at ``qqd = [q; qd]`` (2n,) into ``out``.

    Frame ``i`` is ``frame_{i-1} Rz(q_i + offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; joint ``i``
    turns about ``z_{i-1}`` through ``o_{i-1}``, so column ``i`` of ``J`` is
    ``[z_{i-1} x (p - o_{i-1}); z_{i-1}]``, and the torque that holds the links ``j >= i``
    against gravity is ``z_{i-1} . sum_j (c_j - o_{i-1}) x (-m_j g)``.
    """
    n = dh.shape[0]
    axes = np.empty((n, 3))
    origins = np.empty((n, 3))
    coms = np.empty((n, 3))
    # the running frame: rotation columns (x, y, z) and origin
    x0, x1, x2 = 1.0, 0.0, 0.0
    y0, y1, y2 = 0.0, 1.0, 0.0
    z0, z1, z2 = 0.0, 0.0, 1.0
    o0, o1, o2 = 0.0, 0.0, 0.0
    for i in range(n):
        axes[i, 0], axes[i, 1], axes[i, 2] = z0, z1, z2
        origins[i, 0], origins[i, 1], origins[i, 2] = o0, o1, o2
        th = qqd[i] + dh[i, 3]
        c, s = math.cos(th), math.sin(th)
        # Rz(theta): x' = c x + s y, y' = -s x + c y (the URDF frame of link i)
        ax0, ax1, ax2 = c * x0 + s * y0, c * x1 + s * y1, c * x2 + s * y2
        ay0, ay1, ay2 = c * y0 - s * x0, c * y1 - s * x1, c * y2 - s * x2
        cx, cy, cz = inertial[i, 1], inertial[i, 2], inertial[i, 3]
        coms[i, 0] = o0 + (cx * ax0 + cy * ay0 + cz * z0)
        coms[i, 1] = o1 + (cx * ax1 + cy * ay1 + cz * z1)
        coms[i, 2] = o2 + (cx * ax2 + cy * ay2 + cz * z2)
        # Tz(d) Tx(a): the origin moves by d z + a x'
        d, a = dh[i, 2], dh[i, 1]
        o0 = o0 + (a * ax0 + d * z0)
        o1 = o1 + (a * ax1 + d * z1)
        o2 = o2 + (a * ax2 + d * z2)
        # Rx(alpha): y'' = ca y' + sa z, z'' = -sa y' + ca z
        ca, sa = math.cos(dh[i, 0]), math.sin(dh[i, 0])
        by0, by1, by2 = ca * ay0 + sa * z0, ca * ay1 + sa * z1, ca * ay2 + sa * z2
        bz0, bz1, bz2 = ca * z0 - sa * ay0, ca * z1 - sa * ay1, ca * z2 - sa * ay2
        x0, x1, x2 = ax0, ax1, ax2
        y0, y1, y2 = by0, by1, by2
        z0, z1, z2 = bz0, bz1, bz2
    out[0], out[1], out[2] = o0, o1, o2
    out[3], out[4], out[5] = x0, y0, z0
    out[6], out[7], out[8] = x1, y1, z1
    out[9], out[10], out[11] = x2, y2, z2
    t = 12
    jv = 18
    jw = 18 + 3 * n
    tg = 18 + 6 * n
    for r in range(6):
        out[t + r] = 0.0
    for i in range(n):
        a0, a1, a2 = axes[i, 0], axes[i, 1], axes[i, 2]
        r0, r1, r2 = o0 - origins[i, 0], o1 - origins[i, 1], o2 - origins[i, 2]
        v0 = a1 * r2 - a2 * r1
        v1 = a2 * r0 - a0 * r2
        v2 = a0 * r1 - a1 * r0
        out[jv + i] = v0
        out[jv + n + i] = v1
        out[jv + 2 * n + i] = v2
        out[jw + i] = a0
        out[jw + n + i] = a1
        out[jw + 2 * n + i] = a2
        w = qqd[n + i]
        out[t] += v0 * w
        out[t + 1] += v1 * w
        out[t + 2] += v2 * w
        out[t + 3] += a0 * w
        out[t + 4] += a1 * w
        out[t + 5] += a2 * w
    # gravity: suffix sums of the masses and their first moments, from the tip down
    g0, g1, g2 = gravity[0], gravity[1], gravity[2]
    mass = 0.0
    s0 = s1 = s2 = 0.0
    for i in range(n - 1, -1, -1):
        m = inertial[i, 0]
        mass += m
        s0 += m * coms[i, 0]
        s1 += m * coms[i, 1]
        s2 += m * coms[i, 2]
        # first moment about the joint's origin, then its torque under the weight -g
        u0 = s0 - mass * origins[i, 0]
        u1 = s1 - mass * origins[i, 1]
        u2 = s2 - mass * origins[i, 2]
        m0 = -(u1 * g2 - u2 * g1)
        m1 = -(u2 * g0 - u0 * g2)
        m2 = -(u0 * g1 - u1 * g0)
        out[tg + i] = axes[i, 0] * m0 + axes[i, 1] * m1 + axes[i, 2] * m2
