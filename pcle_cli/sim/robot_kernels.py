"""Compiled kernels of the SHER (:mod:`pcle_cli.sim.robot`): command path, motor recurrence, kinematics.

The robot keeps its per-tick state in one float64 array fixed at setup (``x``, see
:data:`X_Q` ...), its per-joint constants in another (``k``, see :data:`K_RATE` ...), and the
kinematics of one joint state in a third (``kin``, see :data:`KIN_P` ...); the kernels read
and write those arrays in place, so one physics tick of ``exact`` stepping is one call.

The arithmetic is the Python code it replaces, operation for operation (IEEE order, no fused
multiply-adds, see :mod:`pcle_cli.jit`): Python's ``max(a, b)`` is ``b if b > a else a`` and
``min(a, b)`` is ``b if b < a else a`` (signed zeros and ties as in Python), the quantiser is
``rint`` (round half to even, keeping the sign of zero, as ``np.round``).
"""

from __future__ import annotations

import math

import numpy as np

from pcle_cli.jit import kernel

# ---------------------------------------------------------------- layouts
#: Offsets in the state array ``x`` (32 floats): five joints each of the joint positions and
#: velocities of the exact recurrence, the clipped target, the rate-limited reference, the
#: motor target after quantiser and backlash, and the motor's velocity target; then the jammed
#: joint (fault injection; -1: none) and the position it is held at.
X_Q, X_QD, X_TARGET, X_REF, X_OUT, X_VEL, X_BLOCKED, X_BLOCKED_AT = 0, 5, 10, 15, 20, 25, 30, 31
X_SIZE = 32
#: Offsets in the constants array ``k`` (34 floats): five joints each of the rate limit per tick
#: (``v_max dt``), the resolution, half the backlash, the lower and upper limits and ``v_max``;
#: then the physics time step, the motor's position and velocity gains and the velocity
#: feed-forward switch (1.0: on).
K_RATE, K_STEP, K_HALF, K_LOWER, K_UPPER, K_VMAX, K_DT, K_KP, K_KD, K_FEEDFORWARD = 0, 5, 10, 15, 20, 25, 30, 31, 32, 33
K_SIZE = 34
#: Offsets in the kinematics array ``kin`` (51 floats) of one joint state: lens position (3),
#: lens rotation (3 x 3, row-major; column 2 is the optical axis), handle position (3), the
#: geometric Jacobian (6 x 5, row-major: linear rows then angular) and the lens twist
#: ``J qd`` (linear then angular velocity).
KIN_P, KIN_R, KIN_HANDLE, KIN_J, KIN_TWIST = 0, 3, 12, 15, 45
KIN_SIZE = 51
#: The geometry array ``geom``: base height, tilt lever (tilt offset + probe length), tilt offset.
GEOM_BASE, GEOM_LEVER, GEOM_TILT_OFFSET = 0, 1, 2


@kernel
def command_path(x: np.ndarray, k: np.ndarray, exact: bool) -> None:  # pragma: no cover - compiled
    """One physics tick of the command path (rate limit, quantiser, backlash, limits) in ``x``.

    A jammed joint (``x[X_BLOCKED]``) is held at ``x[X_BLOCKED_AT]``. With ``exact``, the motor
    recurrence follows for the same tick (:func:`motor_step`'s arithmetic).
    """
    dt = k[K_DT]
    kp = k[K_KP]
    kd = k[K_KD]
    feedforward = k[K_FEEDFORWARD] != 0.0
    blocked = x[X_BLOCKED]
    for j in range(5):
        ms = k[K_RATE + j]
        ref = x[X_REF + j]
        out = x[X_OUT + j]
        # r = ref + min(max(target - ref, -ms), ms)
        d = x[X_TARGET + j] - ref
        if -ms > d:
            d = -ms
        if ms < d:
            d = ms
        r = ref + d
        step = k[K_STEP + j]
        inp = np.rint(r / step) * step
        half = k[K_HALF + j]
        # o = min(max(out, inp - half), inp + half), then min(max(o, lo), hi)
        o = out
        a = inp - half
        if a > o:
            o = a
        a = inp + half
        if a < o:
            o = a
        a = k[K_LOWER + j]
        if a > o:
            o = a
        a = k[K_UPPER + j]
        if a < o:
            o = a
        if blocked == j:  # injected fault: the joint is jammed where it stopped
            o = x[X_BLOCKED_AT]
        vm = k[K_VMAX + j]
        vt = 0.0
        if feedforward:  # the step rate as the velocity target, min(max(., -vm), vm)
            vt = (o - out) / dt
            if -vm > vt:
                vt = -vm
            if vm < vt:
                vt = vm
        x[X_REF + j] = r
        x[X_OUT + j] = o
        x[X_VEL + j] = vt
        if exact:
            q = x[X_Q + j]
            v = x[X_QD + j]
            rhs = kp * ((o - q) / dt) + v + kd * (vt - v)
            if rhs > vm:
                rhs = vm
            elif rhs < -vm:
                rhs = -vm
            x[X_QD + j] = rhs
            x[X_Q + j] = q + dt * rhs


@kernel
def motor_step(x: np.ndarray, k: np.ndarray) -> None:  # pragma: no cover - compiled
    """PyBullet's motor constraint as a recurrence, one tick: ``rhs = kp ((q_t - q) / dt) + qd +
    kd (qd_t - qd)`` clipped to ``+-v_max``, then ``q += dt rhs``."""
    dt = k[K_DT]
    kp = k[K_KP]
    kd = k[K_KD]
    for j in range(5):
        q = x[X_Q + j]
        v = x[X_QD + j]
        vm = k[K_VMAX + j]
        rhs = kp * ((x[X_OUT + j] - q) / dt) + v + kd * (x[X_VEL + j] - v)
        if rhs > vm:
            rhs = vm
        elif rhs < -vm:
            rhs = -vm
        x[X_QD + j] = rhs
        x[X_Q + j] = q + dt * rhs


@kernel
def set_target(x: np.ndarray, k: np.ndarray, q_des: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Clip ``q_des`` (5,) to the limits into the target of ``x``; ``False`` (nothing written) when
    a value is not finite. The clip is max then min with ties going to the bound, as ``np.clip``."""
    for j in range(5):
        if not math.isfinite(q_des[j]):
            return False
    for j in range(5):
        v = q_des[j]
        lo = k[K_LOWER + j]
        hi = k[K_UPPER + j]
        v = v if v > lo else lo
        x[X_TARGET + j] = v if v < hi else hi
    return True


@kernel
def _mm3(a: tuple, b: tuple) -> tuple:  # pragma: no cover - compiled
    """The 3 x 3 product ``a @ b`` of row-major 9-tuples, each entry the sum of its three products in order."""
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


@kernel
def kinematics(q: np.ndarray, qd: np.ndarray, geom: np.ndarray, kin: np.ndarray) -> None:  # pragma: no cover
    """Lens pose, handle position, Jacobian and lens twist of the joint state ``(q, qd)`` into ``kin``.

    Carriage ``(q0, q1, base + q2)``; the tilt turns about base x, the roll about the shaft:
    ``R = R_x(tilt) R_z(-roll) diag(1, -1, -1)``, lens = carriage + ``R_x(tilt) (0, 0, -lever)``,
    handle = carriage + ``R_x(tilt) (0, 0, -tilt_offset)``: the products of the matrices written
    out, every term in order (zero terms included, so signed zeros come out as from numpy's
    products). The Jacobian depends on the tilt alone; the twist is ``J qd`` row by row.
    """
    c = math.cos(q[3])
    s = math.sin(q[3])
    cr = math.cos(-q[4])
    sr = math.sin(-q[4])
    base = geom[GEOM_BASE]
    lever = geom[GEOM_LEVER]
    off = geom[GEOM_TILT_OFFSET]
    rx = (1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
    rz = (cr, -sr, 0.0, sr, cr, 0.0, 0.0, 0.0, 1.0)
    flip = (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)
    R = _mm3(_mm3(rx, rz), flip)
    for i in range(9):
        kin[KIN_R + i] = R[i]
    x0 = q[0]
    y0 = q[1]
    z0 = base + q[2]
    for a, at in ((-lever, KIN_P), (-off, KIN_HANDLE)):
        # carriage + R_x(tilt) @ (0, 0, a)
        kin[at + 0] = x0 + (rx[0] * 0.0 + rx[1] * 0.0 + rx[2] * a)
        kin[at + 1] = y0 + (rx[3] * 0.0 + rx[4] * 0.0 + rx[5] * a)
        kin[at + 2] = z0 + (rx[6] * 0.0 + rx[7] * 0.0 + rx[8] * a)
    # J: the carriage moves the lens one to one; tilt column = x × arm = (0, lever c, lever s);
    # roll axis R_x(tilt) (0, 0, -1) = (0, s, -c)
    for i in range(30):
        kin[KIN_J + i] = 0.0
    kin[KIN_J + 0] = 1.0
    kin[KIN_J + 6] = 1.0
    kin[KIN_J + 8] = lever * c
    kin[KIN_J + 12] = 1.0
    kin[KIN_J + 13] = lever * s
    kin[KIN_J + 18] = 1.0
    kin[KIN_J + 24] = s
    kin[KIN_J + 29] = -c
    for i in range(6):
        acc = kin[KIN_J + 5 * i] * qd[0]
        for j in range(1, 5):
            acc += kin[KIN_J + 5 * i + j] * qd[j]
        kin[KIN_TWIST + i] = acc


@kernel
def lens_frame_inputs(kin: np.ndarray, clearance_m: float, eye_center: np.ndarray, eye_offset: np.ndarray,
                      anchor_p: np.ndarray, rate_hz: float, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The arithmetic of :meth:`~pcle_cli.sim.world.World.imaging_inputs` for a frame whose exposure start is known.

    From the lens pose in ``kin`` (``p`` and the optical axis ``R[:, 2]``), the finite clearance,
    the eye's centre and offset (base frame), the lens position relative to the eye at the
    exposure start ``anchor_p`` and ``rate_hz`` (physics ticks per second over the ticks since
    then): ``out[0:2]`` the eye-frame (x, y) where the axis meets the retina, ``out[2:4]`` the
    (x, y) of the lens velocity relative to the eye with its axial part removed, ``out[4:7]``
    the lens position relative to the eye now (the next frame's exposure start). The same
    operations in the same order as the NumPy code (``p + c axis - centre``, ``((p - offset) -
    anchor) rate``, ``v - (v . axis) axis``, the dot product by BLAS as NumPy's ``@``), so the same
    floats (``tests/test_kernels_physics.py``).
    """
    p0, p1, p2 = kin[KIN_P], kin[KIN_P + 1], kin[KIN_P + 2]
    a = np.empty(3)
    a[0], a[1], a[2] = kin[KIN_R + 2], kin[KIN_R + 5], kin[KIN_R + 8]
    out[0] = (p0 + clearance_m * a[0]) - eye_center[0]
    out[1] = (p1 + clearance_m * a[1]) - eye_center[1]
    r0, r1, r2 = p0 - eye_offset[0], p1 - eye_offset[1], p2 - eye_offset[2]
    v = np.empty(3)
    v[0], v[1], v[2] = (r0 - anchor_p[0]) * rate_hz, (r1 - anchor_p[1]) * rate_hz, (r2 - anchor_p[2]) * rate_hz
    d = np.dot(v, a)
    out[2] = v[0] - d * a[0]
    out[3] = v[1] - d * a[1]
    out[4], out[5], out[6] = r0, r1, r2
