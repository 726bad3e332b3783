"""The mid-level optimizer (paper §II-C): a joint-velocity QP at the control rate.

::

    min_qd  || W (J qd - xd_des) ||^2 + lambda ||qd||^2
    s.t.    qd_L <= qd <= qd_U   and   q_L <= q + qd dt <= q_U

The two constraints are merged into one box ``max(qd_L, (q_L - q)/dt) <= qd <=
min(qd_U, (q_U - q)/dt)``; a small damping ``lambda`` keeps the Hessian positive definite
near singular configurations. One compiled kernel (:mod:`pcle_cli.control.qp_kernels`) checks
the inputs, assembles the problem in buffers fixed at setup and solves it with DAQP's dual
active-set algorithm specialised to simple bounds (the default ``backend="box"``, the same
solution as DAQP within rounding); when that solver gives up, and with ``backend="daqp"``,
DAQP itself is called directly (``daqp.solve`` with the arrays qpsolvers would hand it);
qpsolvers is the last fallback (``backend="qpsolvers"``, or when the ``daqp`` module cannot be
used) and is imported only then. :meth:`VelocityQP.solve` never raises: non-finite input, an empty box (a joint beyond its range by more than one
period of its speed limit) or a backend failure give ``found=False``, zero velocity and a
status string, in the spirit of qpsolvers' own ``Solution`` and exception hierarchy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from ctypes import c_int

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcle_cli.control import qp_kernels as _k
from pcle_cli.frozen import frozen_instance

try:
    import daqp as _daqp
except ImportError:  # pragma: no cover - daqp is a dependency; qpsolvers then picks a backend
    _daqp = None

#: QP backends: the compiled box solver (DAQP's algorithm for simple bounds; DAQP when it gives
#: up), DAQP called directly, or DAQP through qpsolvers (the fallback).
BACKENDS: tuple[str, ...] = ("box", "daqp", "qpsolvers")

Array = NDArray[np.float64]

#: Tolerance (in joint units) on the box when the returned velocity is checked.
_BOX_TOL = 1e-9
#: The box solver's tolerances: DAQP's defaults (a bound violated by at most ``_PRIMAL_TOL`` is
#: left inactive, as DAQP does), and its iteration limit before DAQP is asked instead.
_PRIMAL_TOL = 1e-6
_DUAL_TOL = 1e-12
_MAX_ITER = 50
_F64 = np.dtype(np.float64)
_ND = np.ndarray
_SHAPE6 = (6,)


@dataclass(frozen=True)
class QPSolution:
    """Result of one solve: ``qd`` (n,) is zero whenever ``found`` is False."""

    found: bool
    qd: Array
    status: str
    solve_time_s: float


class VelocityQP:
    """Joint-velocity QP with joint position and velocity limits.

    Parameters
    ----------
    q_lower, q_upper : (n,) joint position limits (m or rad).
    qd_lower, qd_upper : (n,) joint velocity limits (m/s or rad/s).
    dt_s : control period, s (the paper's 200 Hz gives 0.005).
    damping : ``lambda``, the velocity regularisation weight.
    """

    def __init__(
        self,
        q_lower: ArrayLike,
        q_upper: ArrayLike,
        qd_lower: ArrayLike,
        qd_upper: ArrayLike,
        dt_s: float,
        damping: float = 1e-6,
        backend: str = "box",
    ) -> None:
        self.q_lower = np.asarray(q_lower, dtype=float).ravel().copy()
        self.q_upper = np.asarray(q_upper, dtype=float).ravel().copy()
        self.qd_lower = np.asarray(qd_lower, dtype=float).ravel().copy()
        self.qd_upper = np.asarray(qd_upper, dtype=float).ravel().copy()
        n = self.q_lower.size
        if not all(a.size == n for a in (self.q_upper, self.qd_lower, self.qd_upper)):
            raise ValueError("VelocityQP: all limit vectors must have the same length")
        for name, lo, hi in (("q", self.q_lower, self.q_upper), ("qd", self.qd_lower, self.qd_upper)):
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
                raise ValueError(f"VelocityQP: {name} limits must be finite with lower <= upper")
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"VelocityQP: dt_s must be positive, got {dt_s}")
        if not (np.isfinite(damping) and damping > 0):
            raise ValueError(f"VelocityQP: damping must be positive, got {damping}")
        if backend not in BACKENDS:
            raise ValueError(f"VelocityQP: backend must be one of {BACKENDS}, got {backend!r}")
        #: ``"box"`` (compiled), ``"daqp"`` (direct) or ``"qpsolvers"``; a direct DAQP call that cannot
        #: be made switches to qpsolvers.
        self.backend = backend if _daqp is not None or backend == "box" else "qpsolvers"
        self.n = n
        self.dt_s = float(dt_s)
        self.damping = float(damping)
        self._q_lower_l = self.q_lower.tolist()
        self._q_upper_l = self.q_upper.tolist()
        self._qd_lower_l = self.qd_lower.tolist()
        self._qd_upper_l = self.qd_upper.tolist()
        # The problem's buffers, refilled in place by solve(); DAQP wants C-contiguous float64.
        self._lim = np.ascontiguousarray(np.stack([self.q_lower, self.q_upper, self.qd_lower, self.qd_upper]))
        self._P = np.empty((n, n))
        self._c = np.empty(n)
        self._box = np.empty((2, n))  # the merged (lb, ub) of this tick
        self._qd = np.empty(n)  # the box solver's solution (copied out)
        self._ones = np.ones(1)  # the kernel's weights argument when there are none (not read)
        self._lb = np.empty(n)
        self._ub = np.empty(n)
        self._J_shape = (6, n)
        self._q_shape = (n,)
        self._problem = None  # the qpsolvers Problem over the same buffers (built on first use)
        # DAQP's form: no general constraints, n simple bounds (what qpsolvers passes for lb/ub only)
        self._A0 = np.zeros((0, n))
        self._sense = np.zeros(n, dtype=c_int)

    def bounds(self, q: ArrayLike) -> tuple[Array, Array]:
        """The merged velocity box ``(lb, ub)`` at the joint position ``q``."""
        qv = np.asarray(q, dtype=float).ravel()
        lb = np.maximum(self.qd_lower, (self.q_lower - qv) / self.dt_s)
        ub = np.minimum(self.qd_upper, (self.q_upper - qv) / self.dt_s)
        return lb, ub

    def _bounds_lists(self, q: list[float]) -> tuple[list[float], list[float]]:
        # bounds() on Python floats: IEEE subtraction and division per element give the same
        # values as numpy's elementwise ufuncs; np.maximum(a, b) is ``a if a > b else b`` and
        # np.minimum(a, b) ``a if a < b else b`` (ties, e.g. signed zeros, give b), without six
        # ufunc dispatches.
        dt = self.dt_s
        lb = [a if a > b else b for a, b in zip(self._qd_lower_l, [(lo - v) / dt for lo, v in zip(self._q_lower_l, q)])]
        ub = [a if a < b else b for a, b in zip(self._qd_upper_l, [(hi - v) / dt for hi, v in zip(self._q_upper_l, q)])]
        return lb, ub

    def _fail(self, status: str, t0: float) -> QPSolution:
        return QPSolution(False, np.zeros(self.n), status, time.perf_counter() - t0)

    def solve(
        self,
        J: ArrayLike,
        xd_des: ArrayLike,
        q: ArrayLike,
        weights: ArrayLike | None = None,
    ) -> QPSolution:
        """Solve for the joint velocity; never raises.

        Parameters
        ----------
        J : (6, n) Jacobian, rows ``[v; w]`` in the base frame.
        xd_des : (6,) desired twist ``[v; w]``.
        q : (n,) current joint position.
        weights : (6,) optional non-negative task weights (``W = diag(weights)``).

        Notes
        -----
        One compiled kernel (:func:`pcle_cli.control.qp_kernels.assemble_and_solve`) checks
        the inputs, fills the buffers ``P``, ``c`` and the box allocated once, and -- with the
        ``box`` backend -- solves the problem with its dual active-set box solver; DAQP
        (direct, or through qpsolvers) solves the same buffers with the other backends, and
        whenever the box solver gives up.
        """
        t0 = time.perf_counter()
        if (weights is None and self.backend == "box" and type(J) is _ND and type(xd_des) is _ND and type(q) is _ND
                and J.dtype is _F64 and xd_des.dtype is _F64 and q.dtype is _F64 and J.shape == self._J_shape
                and xd_des.shape == _SHAPE6 and q.shape == self._q_shape):
            # The loop's call: (6, n) J, (6,) twist, (n,) q, no weights, the box solver.
            qd = self._qd
            code = _k.assemble_and_solve(J, xd_des, q, self._ones, False, self._lim, self.dt_s, self.damping,
                                         self._P, self._c, self._box, qd, True, _PRIMAL_TOL, _DUAL_TOL,
                                         _MAX_ITER, _BOX_TOL)
            if code == 0:  # _k.OK
                return frozen_instance(QPSolution, {"found": True, "qd": qd.copy(), "status": "optimal",
                                                    "solve_time_s": time.perf_counter() - t0})
            return self._solve_general(J, xd_des, q, None, t0)
        return self._solve_general(J, xd_des, q, weights, t0)

    def _solve_general(self, J: ArrayLike, xd_des: ArrayLike, q: ArrayLike, weights: ArrayLike | None,
                       t0: float) -> QPSolution:
        """:meth:`solve` for inputs of any type and every outcome (the statuses, the DAQP fallback)."""
        n = self.n
        try:
            Jm = J if type(J) is np.ndarray and J.dtype is _F64 else np.asarray(J, dtype=float)
            x = xd_des if type(xd_des) is np.ndarray and xd_des.dtype is _F64 else np.asarray(xd_des, dtype=float)
            qv = q if type(q) is np.ndarray and q.dtype is _F64 else np.asarray(q, dtype=float)
            w = None if weights is None else np.asarray(weights, dtype=float).ravel()
        except (TypeError, ValueError) as exc:
            return self._fail(f"bad input: {exc}", t0)
        if x.ndim != 1:
            x = x.ravel()
        if qv.ndim != 1:
            qv = qv.ravel()
        if (Jm.ndim != 2 or Jm.shape[1] != n or x.size != Jm.shape[0] or qv.size != n
                or (w is not None and w.size != x.size)):
            w_shape = (x.size,) if w is None else w.shape
            return self._fail(
                f"bad input: shapes J {Jm.shape}, xd {x.shape}, q {qv.shape}, weights {w_shape} for n={n}", t0
            )
        box = self._box
        code = _k.assemble_and_solve(Jm, x, qv, self._ones if w is None else w, w is not None, self._lim,
                                     self.dt_s, self.damping, self._P, self._c, box, self._qd,
                                     self.backend == "box", _PRIMAL_TOL, _DUAL_TOL, _MAX_ITER, _BOX_TOL)
        if code == _k.OK:
            return QPSolution(True, self._qd.copy(), "optimal", time.perf_counter() - t0)
        if code == _k.NONFINITE_INPUT:
            return self._fail("non-finite input", t0)
        if code == _k.NEGATIVE_WEIGHT:
            return self._fail("bad input: negative task weight", t0)
        if code == _k.EMPTY_BOX:
            lb, ub = box[0].tolist(), box[1].tolist()
            bad = max(range(n), key=lambda i: lb[i] - ub[i])
            return self._fail(f"infeasible: joint {bad} outside its range (q={qv.tolist()[bad]:.6g})", t0)
        if code == _k.OUTSIDE_BOX:
            return self._fail("solver returned a velocity outside the box", t0)
        if code == _k.NONFINITE_SOLUTION:
            return self._fail("solver returned a non-finite solution", t0)
        # ASSEMBLED (a DAQP backend) or NOT_CONVERGED (the box solver gave up): DAQP solves the buffers.
        self._lb[:] = box[0]
        self._ub[:] = box[1]
        sol = None
        if self.backend in ("box", "daqp") and _daqp is not None:
            try:
                sol, _, exitflag, _ = _daqp.solve(self._P, self._c, self._A0, self._ub, self._lb, self._sense)
            except (TypeError, AttributeError):  # an incompatible daqp module: qpsolvers from now on
                self.backend = "qpsolvers"
            except (ValueError, ArithmeticError) as exc:
                return self._fail(f"solver error: {type(exc).__name__}: {exc}", t0)
            else:
                if exitflag <= 0 or sol is None:
                    return self._fail("solver found no solution", t0)
        if sol is None:
            sol = self._solve_qpsolvers()
            if isinstance(sol, str):
                return self._fail(sol, t0)
        qd = np.asarray(sol, dtype=float).ravel()
        if qd.size != n:
            return self._fail("solver returned a non-finite solution", t0)
        qd = qd.copy()
        code = _k.check_and_clip(qd, box, _BOX_TOL)
        if code == _k.NONFINITE_SOLUTION:
            return self._fail("solver returned a non-finite solution", t0)
        if code == _k.OUTSIDE_BOX:
            return self._fail("solver returned a velocity outside the box", t0)
        return QPSolution(True, qd, "optimal", time.perf_counter() - t0)

    def _solve_qpsolvers(self) -> Array | str:
        """The filled problem through qpsolvers' DAQP interface: the solution, or a failure status."""
        from qpsolvers import Problem, solve_problem
        from qpsolvers.exceptions import QPError

        if self._problem is None:
            self._problem = Problem(self._P, self._c, lb=self._lb, ub=self._ub)
        try:
            sol = solve_problem(self._problem, "daqp")
        except (QPError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            return f"solver error: {type(exc).__name__}: {exc}"
        if not sol.found or sol.x is None:
            return "solver found no solution"
        return sol.x


# --------------------------------------------------------------------------- bench


def sher_like_jacobian(tilt_rad: float = 0.1, probe_m: float = 0.04, offset_m: float = 0.03) -> Array:
    """A realistic SHER (x, y, z, tilt, roll) tip Jacobian (6, 5) for benchmarks and tests.

    Prismatic x, y, z; tilt about the base x axis at a pivot ``offset_m + probe_m`` above
    the tip; roll about the probe axis (the tip lies on it, so the roll angle does not
    enter).
    """
    c, s = np.cos(tilt_rad), np.sin(tilt_rad)
    R_tilt = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    axis = R_tilt @ np.array([0.0, 0.0, -1.0])
    r = (offset_m + probe_m) * axis
    J = np.zeros((6, 5))
    J[:3, :3] = np.eye(3)
    ex = np.array([1.0, 0.0, 0.0])
    J[:3, 3] = np.cross(ex, r)
    J[3:, 3] = ex
    J[3:, 4] = axis
    return J


def _bench_setup():
    qp = VelocityQP(
        (-0.02, -0.02, -0.04, -0.5, -3.1416),
        (0.02, 0.02, 0.02, 0.5, 3.1416),
        (-0.005, -0.005, -0.005, -0.5, -1.0),
        (0.005, 0.005, 0.005, 0.5, 1.0),
        0.005,
    )
    J = sher_like_jacobian()
    rng = np.random.default_rng([0, 4])
    q = np.array([0.001, -0.002, -0.01, 0.1, 0.3])
    xds = rng.normal(scale=[0.003, 0.003, 0.003, 0.2, 0.2, 0.2], size=(64, 6))
    state = {"i": 0}

    def run() -> QPSolution:
        state["i"] = (state["i"] + 1) % len(xds)
        return qp.solve(J, xds[state["i"]], q)

    return run


#: Timed stages for ``pcle bench`` (name -> (setup, description)); ``pcle_cli.bench`` collects them.
BENCH_STAGES = {"qp": (_bench_setup, "velocity QP (compiled box solver, DAQP fallback), SHER 6x5 Jacobian, one solve")}
