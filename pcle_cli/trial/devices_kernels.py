"""Compiled kernel of :class:`pcle_cli.trial.devices.MTMDevice`: one teleoperation tick at the MTM.

:func:`mtm_device_tick` fuses, on preallocated arrays, what one control tick of the MTM side
does after the arm's state is read: the hand on the handle (:class:`~pcle_cli.operator.hand.MTMHand`
``.step``: the intended hand position, the workspace clutch, the impedance force), the
teleoperation clutch and anchors (:meth:`~pcle_cli.control.teleop.TeleopMapping.clutch`), the
tracking error (:meth:`~pcle_cli.control.teleop.TeleopMapping.tracking_error` and
``error_in_mtm``), the compliance wrench (:func:`~pcle_cli.control.haptics.compliance_wrench`) and
the joint torque ``J^T W + tau_gc`` clipped to the efforts
(:meth:`~pcle_cli.sim.mtm.VirtualMTM.apply_torque`). The formulas are those of the Python
classes, in the same order (the results agree to rounding; ``tests/test_kernels_mtm.py`` pins
the kernel against them). The honesty boundary is the classes': the controller part uses only
the MTM's measured pose, twist, Jacobian and gravity torque, the SHER's forward kinematics and
the pedal.

Arrays (float64):

``state`` (:data:`STATE_SIZE`): ``[0:3]`` intended hand position, ``[3:6]`` workspace centre,
``[6]`` hand clutch (0/1), ``[7:10]`` ``p_MTM,0``, ``[10:13]`` ``p_SHER,0``, ``[13:16]`` held
SHER position, ``[16]`` hold set (0/1), ``[17]`` mapping clutched (0/1), ``[18]`` anchored (0/1).

``par`` (``PAR_SIZE + n``): ``[0]`` hand's beta, ``[1:10]`` hand's ``R_mtm_sher`` (row-major),
``[10]`` hand stiffness, ``[11]`` hand damping, ``[12]`` workspace radius (m), ``[13]`` max hand
force (N), ``[14]`` reposition speed (m/s), ``[15]`` motor-noise fraction, ``[16]`` mapping's
beta, ``[17:26]`` mapping's ``R_mtm_sher``, ``[26]`` ``k_p``, ``[27]`` ``b``, ``[28]`` ``k_r``,
``[29:29+n]`` joint efforts (N m).

``kin``: the MTM's state vector (pose, twist, Jacobian, gravity torque:
:func:`pcle_cli.sim.mtm_kernels.mtm_state`).

``out`` (``3 + 3 n``): ``[0:3]`` hand force on the handle (N, MTM base; zeros if not finite),
``[3:3+n]`` the clipped joint torque (N m; zeros before clipping if not finite), ``[3+n:3+2n]``
the hand force's joint torque ``J_v^T f`` (zeros for a zero force) and ``[3+2n:3+3n]`` the sum of
the two, as :meth:`~pcle_cli.sim.mtm.VirtualMTM.apply_commands` would form them (the same
products and sums in the same order, so the same floats: ``tests/test_kernels_mtm.py``).

The return value is a bit set: 1 pedal (the hand's clutch), 2 anchors re-taken, 4 hold taken.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pcle_cli.jit import kernel

Array = NDArray[np.float64]

STATE_SIZE = 19
PAR_SIZE = 29
#: Return bits of :func:`mtm_device_tick`.
PEDAL, ANCHORED, HELD = 1, 2, 4


@kernel
def _rotvec(R: Array, out: Array) -> None:  # pragma: no cover - compiled
    """Rotation vector of the (3, 3) ``R`` into ``out`` (3,): the closed form of
    :func:`pcle_cli.control.teleop._rotvec`; near pi scipy's quaternion route (``as_rotvec``)."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    w0 = 0.5 * (R[2, 1] - R[1, 2])
    w1 = 0.5 * (R[0, 2] - R[2, 0])
    w2 = 0.5 * (R[1, 0] - R[0, 1])
    if -0.99 < c <= 1.0 + 1e-12:
        s = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if s < 1e-12:
            out[0], out[1], out[2] = w0, w1, w2
            return
        f = math.atan2(s, min(c, 1.0)) / s
        out[0], out[1], out[2] = w0 * f, w1 * f, w2 * f
        return
    # scipy's Rotation.from_matrix (Shepperd's choice of the largest term) then as_rotvec
    qv = np.empty(4)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    choice = 3
    best = tr
    for i in range(3):
        if R[i, i] > best:
            best = R[i, i]
            choice = i
    if choice != 3:
        i = choice
        j = (i + 1) % 3
        k = (j + 1) % 3
        qv[i] = 1.0 - tr + 2.0 * R[i, i]
        qv[j] = R[j, i] + R[i, j]
        qv[k] = R[k, i] + R[i, k]
        qv[3] = R[k, j] - R[j, k]
    else:
        qv[0] = R[2, 1] - R[1, 2]
        qv[1] = R[0, 2] - R[2, 0]
        qv[2] = R[1, 0] - R[0, 1]
        qv[3] = 1.0 + tr
    nq = math.sqrt(qv[0] * qv[0] + qv[1] * qv[1] + qv[2] * qv[2] + qv[3] * qv[3])
    for i in range(4):
        qv[i] /= nq
    if qv[3] < 0.0:
        for i in range(4):
            qv[i] = -qv[i]
    angle = 2.0 * math.atan2(math.sqrt(qv[0] * qv[0] + qv[1] * qv[1] + qv[2] * qv[2]), qv[3])
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0
    else:
        scale = angle / math.sin(angle / 2.0)
    out[0], out[1], out[2] = scale * qv[0], scale * qv[1], scale * qv[2]


@kernel
def _norm3(a0: float, a1: float, a2: float) -> float:  # pragma: no cover - compiled
    return math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)


@kernel
def mtm_device_tick(kin: Array, v_lat: Array, v_ax: Array, tremor: Array, tremor_v: Array,
                    noise: Array, hand_gain: float, dt_s: float, p_sher: Array, R_sher: Array,
                    state: Array, par: Array, out: Array) -> int:  # pragma: no cover - compiled
    """One MTM-side control tick (see the module doc for the arrays); returns the bit set."""
    n = par.shape[0] - PAR_SIZE
    # ---------------------------------------------------------------- measured MTM state
    pm0, pm1, pm2 = kin[0], kin[1], kin[2]
    vm0, vm1, vm2 = kin[12], kin[13], kin[14]
    # ---------------------------------------------------------------- the hand (MTMHand.step)
    beta_h = par[0]
    Rh = par[1:10]
    k, b = par[10], par[11]
    radius, f_max, speed, mnf = par[12], par[13], par[14], par[15]
    x0, x1, x2 = state[0], state[1], state[2]
    c0, c1, c2 = state[3], state[4], state[5]
    clutch = state[6] != 0.0
    h0 = h1 = h2 = 0.0
    if not clutch:
        scale = hand_gain / beta_h
        u0, u1, u2 = v_lat[0] + v_ax[0], v_lat[1] + v_ax[1], v_lat[2] + v_ax[2]
        h0 = (Rh[0] * u0 + Rh[1] * u1 + Rh[2] * u2) * scale
        h1 = (Rh[3] * u0 + Rh[4] * u1 + Rh[5] * u2) * scale
        h2 = (Rh[6] * u0 + Rh[7] * u1 + Rh[8] * u2) * scale
        sdn = mnf * _norm3(h0, h1, h2)
        h0, h1, h2 = h0 + sdn * noise[0], h1 + sdn * noise[1], h2 + sdn * noise[2]
        x0, x1, x2 = x0 + h0 * dt_s, x1 + h1 * dt_s, x2 + h2 * dt_s
        if _norm3(x0 - c0, x1 - c1, x2 - c2) > radius:
            clutch = True
    if clutch:
        k0, k1, k2 = c0 - x0, c1 - x1, c2 - x2
        dist = _norm3(k0, k1, k2)
        step = speed * dt_s
        if dist > 0:
            move = min(step, dist)
            h0, h1, h2 = k0 / dist * move / dt_s, k1 / dist * move / dt_s, k2 / dist * move / dt_s
        else:
            h0 = h1 = h2 = 0.0
        x0, x1, x2 = x0 + h0 * dt_s, x1 + h1 * dt_s, x2 + h2 * dt_s
        if dist <= max(0.05 * radius, step):
            clutch = False
    # the hand cannot lead the handle by more than its force limit allows
    l0, l1, l2 = x0 - pm0, x1 - pm1, x2 - pm2
    lim = f_max / k
    nl = _norm3(l0, l1, l2)
    if nl > lim:
        s_ = lim / nl
        l0, l1, l2 = l0 * s_, l1 * s_, l2 * s_
    state[0], state[1], state[2] = pm0 + l0, pm1 + l1, pm2 + l2
    state[6] = 1.0 if clutch else 0.0
    tr0 = Rh[0] * tremor[0] + Rh[1] * tremor[1] + Rh[2] * tremor[2]
    tr1 = Rh[3] * tremor[0] + Rh[4] * tremor[1] + Rh[5] * tremor[2]
    tr2 = Rh[6] * tremor[0] + Rh[7] * tremor[1] + Rh[8] * tremor[2]
    tv0 = Rh[0] * tremor_v[0] + Rh[1] * tremor_v[1] + Rh[2] * tremor_v[2]
    tv1 = Rh[3] * tremor_v[0] + Rh[4] * tremor_v[1] + Rh[5] * tremor_v[2]
    tv2 = Rh[6] * tremor_v[0] + Rh[7] * tremor_v[1] + Rh[8] * tremor_v[2]
    f0 = k * (l0 + tr0) + b * (h0 + tv0 - vm0)
    f1 = k * (l1 + tr1) + b * (h1 + tv1 - vm1)
    f2 = k * (l2 + tr2) + b * (h2 + tv2 - vm2)
    nf = _norm3(f0, f1, f2)
    if nf > f_max:
        s_ = f_max / nf
        f0, f1, f2 = f0 * s_, f1 * s_, f2 * s_
    if math.isfinite(f0 + f1 + f2):
        out[0], out[1], out[2] = f0, f1, f2
    else:
        out[0] = out[1] = out[2] = 0.0
    pedal = clutch
    code = PEDAL if pedal else 0
    # ---------------------------------------------------------------- the mapping's clutch
    ps0, ps1, ps2 = p_sher[0], p_sher[1], p_sher[2]
    was_clutched = state[17] != 0.0
    if pedal and not was_clutched:
        state[13], state[14], state[15] = ps0, ps1, ps2
        state[16] = 1.0
        code |= HELD
    elif not pedal and (was_clutched or state[18] == 0.0):
        state[7], state[8], state[9] = pm0, pm1, pm2
        state[10], state[11], state[12] = ps0, ps1, ps2
        state[16] = 0.0
        state[18] = 1.0
        code |= ANCHORED
    state[17] = 1.0 if pedal else 0.0
    # ---------------------------------------------------------------- the compliance wrench
    bv = par[27]
    if pedal:
        w0, w1, w2 = -(bv * vm0), -(bv * vm1), -(bv * vm2)
        w3 = w4 = w5 = -0.0
    else:
        beta = par[16]
        Rm = par[17:26]
        kp, kr = par[26], par[28]
        # eps = beta R^-1 (p_MTM - p_MTM,0) - (p_SHER - p_SHER,0), with R^-1 = R^T
        d0, d1, d2 = pm0 - state[7], pm1 - state[8], pm2 - state[9]
        e0 = beta * (Rm[0] * d0 + Rm[3] * d1 + Rm[6] * d2) - (ps0 - state[10])
        e1 = beta * (Rm[1] * d0 + Rm[4] * d1 + Rm[7] * d2) - (ps1 - state[11])
        e2 = beta * (Rm[2] * d0 + Rm[5] * d1 + Rm[8] * d2) - (ps2 - state[12])
        # R_err = R_SHER^T R^T R_MTM; theta = R_SHER rotvec(R_err)
        A = np.empty((3, 3))  # R^T R_MTM
        for i in range(3):
            for j in range(3):
                A[i, j] = Rm[i] * kin[3 + j] + Rm[3 + i] * kin[6 + j] + Rm[6 + i] * kin[9 + j]
        E = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                E[i, j] = R_sher[0, i] * A[0, j] + R_sher[1, i] * A[1, j] + R_sher[2, i] * A[2, j]
        th = np.empty(3)
        _rotvec(E, th)
        g0 = R_sher[0, 0] * th[0] + R_sher[0, 1] * th[1] + R_sher[0, 2] * th[2]
        g1 = R_sher[1, 0] * th[0] + R_sher[1, 1] * th[1] + R_sher[1, 2] * th[2]
        g2 = R_sher[2, 0] * th[0] + R_sher[2, 1] * th[1] + R_sher[2, 2] * th[2]
        # into the MTM base: eps_m = R eps / beta, theta_m = R theta
        em0 = (Rm[0] * e0 + Rm[1] * e1 + Rm[2] * e2) / beta
        em1 = (Rm[3] * e0 + Rm[4] * e1 + Rm[5] * e2) / beta
        em2 = (Rm[6] * e0 + Rm[7] * e1 + Rm[8] * e2) / beta
        tm0 = Rm[0] * g0 + Rm[1] * g1 + Rm[2] * g2
        tm1 = Rm[3] * g0 + Rm[4] * g1 + Rm[5] * g2
        tm2 = Rm[6] * g0 + Rm[7] * g1 + Rm[8] * g2
        w0, w1, w2 = -(kp * em0 + bv * vm0), -(kp * em1 + bv * vm1), -(kp * em2 + bv * vm2)
        w3, w4, w5 = -(kr * tm0), -(kr * tm1), -(kr * tm2)
    # ---------------------------------------------------------------- tau = J^T W + tau_gc, clipped
    jv = 18
    tg = 18 + 6 * n
    total = 0.0
    for i in range(n):
        tau = (kin[jv + i] * w0 + kin[jv + n + i] * w1 + kin[jv + 2 * n + i] * w2
               + kin[jv + 3 * n + i] * w3 + kin[jv + 4 * n + i] * w4 + kin[jv + 5 * n + i] * w5) + kin[tg + i]
        out[3 + i] = tau
        total += tau
    finite = math.isfinite(total)
    for i in range(n):
        e = par[PAR_SIZE + i]
        x = out[3 + i] if finite else 0.0
        out[3 + i] = -e if x < -e else (e if x > e else x)
    # ---------------------------------------------------------------- the hand's torque J_v^T f, and the sum
    fx, fy, fz = out[0], out[1], out[2]
    zero_force = fx == 0.0 and fy == 0.0 and fz == 0.0
    for i in range(n):
        h = 0.0 if zero_force else kin[jv + i] * fx + kin[jv + n + i] * fy + kin[jv + 2 * n + i] * fz
        out[3 + n + i] = h
        out[3 + 2 * n + i] = out[3 + i] + h
    return code


#: Length of :func:`handle_device_tick`'s parameter vector.
HANDLE_PAR_SIZE = 24


@kernel
def handle_device_tick(v_lat: Array, v_ax: Array, tremor: Array, tremor_v: Array, noise: Array, hand_gain: float,
                       dt_s: float, handle_v: Array, R: Array, sensor_noise: Array, lead: Array, par: Array,
                       out: Array) -> int:  # pragma: no cover - compiled
    """One cooperative tick of :class:`~pcle_cli.trial.devices.HandleDevice`: hand force, then the sensor.

    The hand's force (:meth:`~pcle_cli.operator.hand.HandleImpedance.force_n`, base frame; its
    lead ``lead`` (3,) is updated in place), turned into the end-effector frame (``R^T f``), and
    the sensor's reading of ``[f; 0]`` (:meth:`~pcle_cli.sim.force_sensor.NoisyQuantisedSensor.measure`
    with the unit normal draws ``sensor_noise`` (6,)) into ``out`` (6,). ``par``: ``[0]`` alpha
    (m/s/N), ``[1]`` hand stiffness, ``[2]`` hand damping, ``[3]`` grip time constant (s),
    ``[4]`` max hand force (N), ``[5]`` motor-noise fraction, ``[6:12]`` sensor bias, ``[12:18]``
    noise std, ``[18:24]`` resolution (0: none). Returns 1 when the true wrench is not finite
    (``out`` is then not written), else 0.
    """
    alpha, k, b, tau_g, f_max, mnf = par[0], par[1], par[2], par[3], par[4], par[5]
    u0, u1, u2 = v_lat[0] + v_ax[0], v_lat[1] + v_ax[1], v_lat[2] + v_ax[2]
    t0, t1, t2 = hand_gain * u0 / alpha / k, hand_gain * u1 / alpha / k, hand_gain * u2 / alpha / k
    a = 1.0 - math.exp(-dt_s / tau_g)
    d0, d1, d2 = lead[0] + a * (t0 - lead[0]), lead[1] + a * (t1 - lead[1]), lead[2] + a * (t2 - lead[2])
    lim = f_max / k
    nd = _norm3(d0, d1, d2)
    if nd > lim:
        s_ = lim / nd
        d0, d1, d2 = d0 * s_, d1 * s_, d2 * s_
    lead[0], lead[1], lead[2] = d0, d1, d2
    sdn = mnf * k * math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    f0 = k * (d0 + tremor[0]) + b * (u0 + tremor_v[0] - handle_v[0]) + sdn * noise[0]
    f1 = k * (d1 + tremor[1]) + b * (u1 + tremor_v[1] - handle_v[1]) + sdn * noise[1]
    f2 = k * (d2 + tremor[2]) + b * (u2 + tremor_v[2] - handle_v[2]) + sdn * noise[2]
    nf = _norm3(f0, f1, f2)
    if nf > f_max:
        s_ = f_max / nf
        f0, f1, f2 = f0 * s_, f1 * s_, f2 * s_
    w = np.empty(6)
    w[0] = R[0, 0] * f0 + R[1, 0] * f1 + R[2, 0] * f2
    w[1] = R[0, 1] * f0 + R[1, 1] * f1 + R[2, 1] * f2
    w[2] = R[0, 2] * f0 + R[1, 2] * f1 + R[2, 2] * f2
    w[3] = w[4] = w[5] = 0.0
    if not math.isfinite(w[0] + w[1] + w[2]):
        return 1
    for i in range(6):
        x = w[i] + par[6 + i] + sensor_noise[i] * par[12 + i]
        res = par[18 + i]
        if res > 0:
            x = np.rint(x / res) * res
        out[i] = x
    return 0
