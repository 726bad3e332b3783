"""Compiled per-tick checks of the safety monitor (:mod:`pcle_cli.control.safety`).

The monitor's arithmetic of one tick runs in three kernels over the observation's arrays and
buffers fixed at setup; the event and state-machine logic stays in Python and runs fully only
when a check trips (a non-zero flag word):

- :func:`input_checks` (``pre_step``): finiteness of every observed quantity, the tracking
  error of the joint setpoint, the frame/F-T/MTM watchdogs and the MTM jump detector;
- :func:`command_guards` (``command``): the stop-lateral / stop-axial / no-advance guards and
  the advance-rate bound on the framework's twist;
- :func:`joint_limits` (``joint_velocity``): the clip to the velocity and position limits and
  the integration of the joint setpoint.

Each gives the values of the monitor's former float code within rounding (the same IEEE
operations; sums and dot products in a fixed order).
"""

from __future__ import annotations

import numpy as np

from pcle_cli.jit import kernel

# Flag bits of input_checks.
NONFINITE = 1
TRACKING = 2
FRAME_STALE = 4
FRAME_TIMEOUT = 8
FORCE_STALE = 16
MTM_STALE = 32
MTM_JUMP = 64

# Lateral kinds as kernel codes.
LATERAL_CODES = {"hand": 0, "admittance": 1, "teleop": 2}

# Indices of the parameter vector of input_checks.
P_STALE_S, P_TIMEOUT_S, P_STREAM_TIMEOUT_S, P_MTM_MAX_SPEED, P_TRACK_LIMIT_M = range(5)
N_PARAMS = 5

# Indices of the MTM jump detector's state (valid, t_s, p[3]) and of the output vector.
S_VALID, S_T, S_P = 0, 1, 2
O_ERR_MAX, O_ERR_JOINT = 0, 1

# Bits of command_guards' input word and of its output.
G_STREAM_STALE = 1
G_FRAME_STALE = 2
G_NO_ADVANCE = 4
G_EXPLORE = 8
G_IMAGE_GUARDS = 16
R_STOP_LATERAL = 1
R_STOP_AXIAL = 2
R_NO_ADVANCE = 4
R_EXPLORE_GUARD = 8
R_NONFINITE = 16


@kernel
def _sum_into(total, a):  # pragma: no cover - compiled
    for v in a.flat:
        total += v
    return total


@kernel
def input_checks(t_s, q, qd, tip_p, tip_R, wrench, wrench_t_s, mtm_p, mtm_R, mtm_v, mtm_t_s, frame_t_s,
                 frame_cr, frame_sum, tip_force, q_cmd, scale, params, lateral, track, frame_index,
                 enabled_t_s, mtm_state, out):  # pragma: no cover - compiled
    """The flag word of one tick's input checks (see the module); updates ``mtm_state``.

    Arrays that are absent (``mtm_*``, ``tip_force``, ``q_cmd``) come as empty arrays.
    ``track`` asks for the tracking-error check (a setpoint exists and the state is not
    FAULT); ``out`` gets the largest tracking error [m] and its (first) joint.
    """
    # One running sum: any NaN/inf (or an overflowing sum) makes it non-finite.
    total = t_s
    total = _sum_into(total, q)
    total = _sum_into(total, qd)
    total = _sum_into(total, tip_p)
    total = _sum_into(total, tip_R)
    total = _sum_into(total, wrench)
    total += wrench_t_s
    total = _sum_into(total, mtm_p)
    total = _sum_into(total, mtm_R)
    total = _sum_into(total, mtm_v)
    total += mtm_t_s + frame_t_s + frame_cr + frame_sum
    total = _sum_into(total, tip_force)
    if not np.isfinite(total):
        return NONFINITE
    flags = 0
    if lateral == 0:
        return flags
    if track:
        err_max = -1.0
        j_max = 0
        for j in range(q.shape[0]):
            e = abs(q[j] - q_cmd[j]) * scale[j]
            if e > err_max:
                err_max = e
                j_max = j
        out[O_ERR_MAX] = err_max
        out[O_ERR_JOINT] = j_max
        if err_max > params[P_TRACK_LIMIT_M]:
            flags |= TRACKING
    # before the first frame has come through the pipeline, its age counts from power-on
    age = t_s - (frame_t_s if frame_index >= 0 else enabled_t_s)
    if age > params[P_STALE_S] + 1e-9:
        flags |= FRAME_STALE
    if age > params[P_TIMEOUT_S] + 1e-9:
        flags |= FRAME_TIMEOUT
    stream_limit = params[P_STREAM_TIMEOUT_S] - 1e-9
    if lateral == 1 and t_s - wrench_t_s >= stream_limit:
        flags |= FORCE_STALE
    if lateral == 2:
        if t_s - mtm_t_s >= stream_limit:
            flags |= MTM_STALE
        if mtm_p.shape[0] == 3:
            valid = mtm_state[S_VALID] != 0.0
            newer = mtm_t_s > mtm_state[S_T]
            if valid and newer:
                dx = mtm_p[0] - mtm_state[S_P]
                dy = mtm_p[1] - mtm_state[S_P + 1]
                dz = mtm_p[2] - mtm_state[S_P + 2]
                speed = np.sqrt(dx * dx + dy * dy + dz * dz) / (mtm_t_s - mtm_state[S_T])
                if speed > params[P_MTM_MAX_SPEED]:
                    flags |= MTM_JUMP
            if not valid or newer:
                mtm_state[S_VALID] = 1.0
                mtm_state[S_T] = mtm_t_s
                mtm_state[S_P] = mtm_p[0]
                mtm_state[S_P + 1] = mtm_p[1]
                mtm_state[S_P + 2] = mtm_p[2]
    return flags


@kernel
def command_guards(xd_des, tip_R, word, max_advance_m_s, out):  # pragma: no cover - compiled
    """The guarded twist of ``command`` into ``out`` (6,); returns the response bits.

    ``word`` holds the pending causes that act on the twist (``G_*`` bits). A non-finite
    twist gives ``R_NONFINITE`` (and ``out`` untouched).
    """
    total = 0.0
    for i in range(6):
        total += xd_des[i]
    if not np.isfinite(total):
        return R_NONFINITE
    resp = 0
    ax = tip_R[0, 2]
    ay = tip_R[1, 2]
    az = tip_R[2, 2]
    vx = xd_des[0]
    vy = xd_des[1]
    vz = xd_des[2]
    wx = xd_des[3]
    wy = xd_des[4]
    wz = xd_des[5]
    if word & G_STREAM_STALE:
        d = ax * vx + ay * vy + az * vz
        vx, vy, vz = ax * d, ay * d, az * d
        wx = wy = wz = 0.0
        resp |= R_STOP_LATERAL
    if word & G_FRAME_STALE:
        d = ax * vx + ay * vy + az * vz
        vx, vy, vz = vx - ax * d, vy - ay * d, vz - az * d
        resp |= R_STOP_AXIAL
    adv = ax * vx + ay * vy + az * vz
    no_advance = (word & G_NO_ADVANCE) != 0
    if adv > 0.0 and (word & G_EXPLORE):
        resp |= R_EXPLORE_GUARD
        no_advance = True
    if no_advance:
        resp |= R_NO_ADVANCE  # armed: any advance is removed
        if adv > 0.0:
            vx, vy, vz = vx - ax * adv, vy - ay * adv, vz - az * adv
    adv = ax * vx + ay * vy + az * vz
    if (word & G_IMAGE_GUARDS) and adv > max_advance_m_s:
        e = adv - max_advance_m_s
        vx, vy, vz = vx - ax * e, vy - ay * e, vz - az * e
    out[0] = vx
    out[1] = vy
    out[2] = vz
    out[3] = wx
    out[4] = wy
    out[5] = wz
    return resp


@kernel
def joint_limits(cand, use_cand, q, q_cmd, lim, dt, use_q, reset_cmd, use_cmd, out):  # pragma: no cover - compiled
    """Clip ``cand`` to the velocity and position limits into ``out``; integrate ``q_cmd`` in place.

    Returns 1 when ``cand`` is not finite, whether or not ``use_cand`` asks to use it (then
    zero velocity is clipped, as without ``use_cand``), else 0.

    ``lim`` is ``(3, n)``: joint lower, upper limits and speed limits. With ``use_q`` the
    position limits of this tick apply (``(lo - q)/dt <= out <= (hi - q)/dt``, each side
    widened to include 0); ``reset_cmd`` first sets the setpoint to ``q`` clipped to the limits;
    with ``use_cmd`` the setpoint integrates ``out``. ``np.clip``'s and ``np.minimum``'s tie rules
    (the second operand on ties, signed zeros).
    """
    n = out.shape[0]
    bad = 0
    total = 0.0  # checked whether or not it is used (a non-finite solution is reported in every state)
    for j in range(cand.shape[0]):
        total += cand[j]
    if not np.isfinite(total):
        bad = 1
        use_cand = False
    for j in range(n):
        m = lim[2, j]
        v = cand[j] if use_cand else 0.0
        lo = -m
        r = v if v > lo else lo
        v = r if r < m else m
        if use_q:
            a = (lim[0, j] - q[j]) / dt
            lo = a if a < 0.0 else 0.0
            b = (lim[1, j] - q[j]) / dt
            hi = b if b > 0.0 else 0.0
            r = v if v > lo else lo
            v = r if r < hi else hi
            if reset_cmd:
                x = q[j]
                r = x if x > lim[0, j] else lim[0, j]
                q_cmd[j] = r if r < lim[1, j] else lim[1, j]
        out[j] = v
        if use_cmd:
            x = q_cmd[j] + v * dt
            r = x if x > lim[0, j] else lim[0, j]
            q_cmd[j] = r if r < lim[1, j] else lim[1, j]
    return bad


@kernel
def frame_statistics(img: np.ndarray, level: float, out: np.ndarray) -> None:
    """One pass over a frame's pixels (2-D float32, C-contiguous): the image guards' statistics and the mean.

    ``out`` (4,) gets ``[sum, sum of squares, min, count of pixels >= level]``, the sums in
    float64 (``sum`` is non-finite whenever a pixel is). Each column's sums are accumulated down
    the rows, so the inner loop runs across a row with independent accumulators and vectorises,
    and the column sums are then added in column order. (Until issue 15's tenth round the sums
    ran in index order through one accumulator, whose add-to-add latency bound the kernel: 39
    against 16 us on a 181 x 181 frame. The sum's last bits differ between the two orders; both
    are within the bound :func:`~pcle_cli.control.safety._std_below` assumes, which holds for
    any order.) The column sums are allocated here, of the rows' length: the optimiser then
    knows that they do not overlap the frame (until the twelfth round they were the caller's
    scratch, and the pass took 22-23 against 12-17 us warm, 25 against 19-20 us in the loop, the
    same values). Replaces four NumPy passes (:func:`pcle_cli.control.safety._frame_sum`,
    ``np.count_nonzero``, ``min``, the dot of :func:`~pcle_cli.control.safety._std_below`) and
    the recorder's ``img.mean()``.
    """
    h, w = img.shape
    s1 = np.zeros(w)
    s2 = np.zeros(w)
    lo = np.full(w, np.inf)
    at = np.zeros(w)
    for i in range(h):
        row = img[i]
        for j in range(w):
            x = np.float64(row[j])
            s1[j] += x
            s2[j] += x * x
            lo[j] = x if x < lo[j] else lo[j]
            at[j] += 1.0 if x >= level else 0.0
    t1 = 0.0
    t2 = 0.0
    m = np.inf
    count = 0.0
    for j in range(w):
        t1 += s1[j]
        t2 += s2[j]
        m = lo[j] if lo[j] < m else m
        count += at[j]
    out[0] = t1
    out[1] = t2
    out[2] = m
    out[3] = count
