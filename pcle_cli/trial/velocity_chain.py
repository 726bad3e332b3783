"""The control tick's velocity chain in one compiled call: safety guards, QP, joint limits, SHER target.

After the framework has stepped, a control tick of a robot-held framework runs four kernels one
after another, each behind its own Python method and its own input checks:

1. :meth:`SafetyMonitor.command <pcle_cli.control.safety.SafetyMonitor.command>` — the guarded tip
   twist (:func:`~pcle_cli.control.safety_kernels.command_guards`);
2. :meth:`VelocityQP.solve <pcle_cli.control.qp.VelocityQP.solve>` — the joint velocity
   (:func:`~pcle_cli.control.qp_kernels.assemble_and_solve`, its box solver);
3. :meth:`SafetyMonitor.joint_velocity <pcle_cli.control.safety.SafetyMonitor.joint_velocity>` —
   the velocity clipped to the limits and the integrated setpoint
   (:func:`~pcle_cli.control.safety_kernels.joint_limits`);
4. :meth:`SherRobot.set_joint_targets <pcle_cli.sim.robot.SherRobot.set_joint_targets>` with
   :meth:`SafetyMonitor.joint_target <pcle_cli.control.safety.SafetyMonitor.joint_target>` — the
   setpoint as the SHER's target (:func:`~pcle_cli.sim.robot_kernels.set_target`).

On a quiet tick — the monitor enabled, no cause pending or active, the inputs of the loop's usual
types, the box backend — nothing between them is decided in Python, so :func:`velocity_chain`
makes the four calls from one kernel (:func:`_chain`) and does the methods' bookkeeping itself
(issue 15: 0.1–2.1 ms less per simulated second, by framework, in alternated segments of one trial;
docs/performance.md, tenth round). It returns
``None`` without having changed anything when the tick is not quiet, or when a kernel reports
anything but success (a guard acting on the twist, a QP that the box solver did not solve); the
loop then runs the four methods, which compute the same from scratch. The result is the same
bytes as the methods' (``tests/test_velocity_chain.py``, and every loop test through the loop).

It reads the monitor's, the QP's and the robot's arrays directly, as the fused framework ticks
read their sources' (``frameworks/compose.py``); it sits in the trial layer, above all three.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pcle_cli.control import qp as _qp
from pcle_cli.control import qp_kernels as _qk
from pcle_cli.control import safety_kernels as _sk
from pcle_cli.jit import kernel
from pcle_cli.sim import robot_kernels as _rk

_ND = np.ndarray
_F64 = np.dtype(np.float64)
_NONE: frozenset[str] = frozenset()

#: :func:`_chain`'s answers: done, or where it stopped (nothing kept from that kernel on).
DONE, GUARDED, QP_NOT_SOLVED, NOT_FINITE_TARGET = 0, 1, 2, 3


@kernel
def _chain(xd_des: np.ndarray, tip_R: np.ndarray, word: int, max_advance_m_s: float, xd: np.ndarray,
           J: np.ndarray, q: np.ndarray, ones: np.ndarray, qp_lim: np.ndarray, dt_s: float, damping: float,
           P: np.ndarray, c: np.ndarray, box: np.ndarray, qd_qp: np.ndarray, q_cmd: np.ndarray,
           joint_lim: np.ndarray, qd: np.ndarray, x: np.ndarray, k: np.ndarray) -> int:  # pragma: no cover - compiled
    """The four kernels of a quiet tick in order; returns :data:`DONE` or where it stopped.

    ``xd`` gets the guarded twist, ``qd_qp`` the QP's solution, ``qd`` the clipped velocity;
    ``q_cmd`` is integrated in place and becomes the target in the robot's state ``x``. A stop
    at :data:`GUARDED` or :data:`QP_NOT_SOLVED` has changed only scratch buffers that the
    methods fill again (``xd``, the QP's ``P``, ``c``, ``box`` and ``qd_qp``).
    """
    if _sk.command_guards(xd_des, tip_R, word, max_advance_m_s, xd) != 0:
        return GUARDED
    if _qk.assemble_and_solve(J, xd, q, ones, False, qp_lim, dt_s, damping, P, c, box, qd_qp, True,
                              _qp._PRIMAL_TOL, _qp._DUAL_TOL, _qp._MAX_ITER, _qp._BOX_TOL) != _qk.OK:
        return QP_NOT_SOLVED
    # a solved QP's velocity is finite (assemble_and_solve checks), so joint_limits reports nothing
    _sk.joint_limits(qd_qp, True, q, q_cmd, joint_lim, dt_s, True, False, True, qd)
    if not _rk.set_target(x, k, q_cmd):
        return NOT_FINITE_TARGET
    return DONE


def velocity_chain(monitor: Any, qp: Any, robot: Any, obs: Any, xd_des: Any,
                   axial_mode: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(xd, qd)`` of a quiet tick, the guarded twist and the joint velocity (the target sent to
    the robot), or ``None`` (run the methods).

    The same as ``monitor.command(obs, xd_des, axial_mode)``, then ``qp.solve(robot.jacobian(),
    xd, obs.q)``, ``monitor.joint_velocity(obs, ...)`` and ``robot.set_joint_targets(
    monitor.joint_target())``, when ``None`` is not returned.
    """
    q = obs.q
    tip_R = obs.tip_R
    q_cmd = monitor._q_cmd
    if not (monitor.state == "ENABLED" and not monitor._rejected and not monitor._pending and not monitor.causes
            and monitor.use_kernels and monitor._joint_lim is not None and obs is monitor._accepted_obs
            and qp.backend == "box" and q_cmd is not None
            and type(xd_des) is _ND and xd_des.dtype is _F64 and xd_des.shape == (6,)
            and type(tip_R) is _ND and tip_R.dtype is _F64 and tip_R.shape == (3, 3)
            and type(q) is _ND and q.dtype is _F64 and q.shape == (5,) == q_cmd.shape == monitor._shape_n
            and qp._q_shape == (5,)):
        return None
    word = _sk.G_EXPLORE if axial_mode == "explore" else 0
    if monitor.image_guards:
        word |= _sk.G_IMAGE_GUARDS
    J = robot.jacobian()
    xd = np.empty(6)
    qd = np.empty(5)
    code = _chain(xd_des, tip_R, word, monitor.max_advance_m_s, xd, J, q, qp._ones, qp._lim, qp.dt_s, qp.damping,
                  qp._P, qp._c, qp._box, qp._qd, q_cmd, monitor._joint_lim, qd, robot._x, robot._k)
    if code == DONE:
        # the methods' bookkeeping on a quiet tick: no response, no cause, the QP's failure count reset
        monitor.responses = _NONE
        monitor._qp_failures = 0
        return xd, qd
    if code == NOT_FINITE_TARGET:  # as set_joint_targets (the setpoint is clipped, so never in practice)
        raise ValueError("q_des must be finite")
    return None
