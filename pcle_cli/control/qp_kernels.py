"""Compiled kernels of the velocity QP (:mod:`pcle_cli.control.qp`): problem assembly and a box-QP solver.

:func:`assemble_and_solve` does one tick's work on arrays fixed at setup: the finiteness check
of the inputs, the merged velocity box, ``P = J^T W^2 J + lambda I`` and ``c = -J^T W^2 xd``,
and (optionally) the solve by :func:`box_qp`, then the checks and the clip of the solution.

:func:`box_qp` is a dual active-set method for the strictly convex box-constrained QP
``min 1/2 x^T P x + c^T x  s.t.  lb <= x <= ub`` -- the algorithm DAQP runs (Arnström, Bemporad
and Axehill, "A dual active-set solver for embedded quadratic programming using recursive
LDL^T updates", IEEE TAC 2022), specialised to simple bounds: start from the unconstrained
minimiser; while some bound is violated by more than ``primal_tol``, add the most violated one
to the working set; whenever the equality-constrained solution of the working set has a
multiplier below ``-dual_tol``, step the dual iterate towards it and drop the first multiplier
that reaches zero. Each working set's equality-constrained problem is solved afresh
(a Cholesky factor of the free block, at most 5 x 5 here). With DAQP's own tolerances
(``primal_tol = 1e-6`` absolute, ``dual_tol = 1e-12``) it ends on the same working set as DAQP
and so on the same solution within rounding (tests/test_kernels_control.py checks this on
random problems with active bounds).
"""

from __future__ import annotations

import numpy as np

from pcle_cli.jit import kernel

#: Return codes of :func:`assemble_and_solve`.
OK = 0
NONFINITE_INPUT = 1
NEGATIVE_WEIGHT = 2
EMPTY_BOX = 3
NOT_CONVERGED = 4  # the box solver gave up (iteration limit, a non-positive pivot): the caller asks DAQP
OUTSIDE_BOX = 5
NONFINITE_SOLUTION = 6
ASSEMBLED = 7  # solve=False: the problem is in P, c, box; the caller solves it


@kernel
def _eqp(P, c, lb, ub, act, x, mu, L, rhs, n):  # pragma: no cover - compiled
    """Solve the working set's equality-constrained problem; ``False`` on a non-positive pivot.

    ``act[j]`` is 0 (free), 1 (at ``ub``) or -1 (at ``lb``). Fills ``x`` and the multipliers
    ``mu`` (>= 0 when dual feasible; 0 for free variables).
    """
    free = np.empty(n, np.int64)
    m = 0
    for j in range(n):
        if act[j] == 0:
            free[m] = j
            m += 1
        elif act[j] > 0:
            x[j] = ub[j]
        else:
            x[j] = lb[j]
    # rhs = -(c_F + P_FA x_A); Cholesky of P_FF (lower, row by row)
    for a in range(m):
        i = free[a]
        s = -c[i]
        for k in range(n):
            if act[k] != 0:
                s -= P[i, k] * x[k]
        rhs[a] = s
        for b in range(a + 1):
            v = P[i, free[b]]
            for k in range(b):
                v -= L[a, k] * L[b, k]
            if a == b:
                if not v > 0.0:
                    return False
                L[a, a] = np.sqrt(v)
            else:
                L[a, b] = v / L[b, b]
    for a in range(m):  # forward: L y = rhs
        v = rhs[a]
        for k in range(a):
            v -= L[a, k] * rhs[k]
        rhs[a] = v / L[a, a]
    for a in range(m - 1, -1, -1):  # backward: L^T z = y
        v = rhs[a]
        for k in range(a + 1, m):
            v -= L[k, a] * rhs[k]
        rhs[a] = v / L[a, a]
    for a in range(m):
        x[free[a]] = rhs[a]
    for j in range(n):
        if act[j] == 0:
            mu[j] = 0.0
        else:
            g = c[j]
            for k in range(n):
                g += P[j, k] * x[k]
            mu[j] = -g if act[j] > 0 else g
    return True


@kernel
def box_qp(P, c, lb, ub, x, primal_tol, dual_tol, max_iter):  # pragma: no cover - compiled
    """Minimise ``1/2 x^T P x + c^T x`` on ``lb <= x <= ub`` into ``x``; the iterations, or -1 (see the module).

    ``P`` must be symmetric positive definite; -1 means the iteration limit or a non-positive
    pivot (the caller then uses another solver).
    """
    n = x.shape[0]
    act = np.zeros(n, np.int64)
    lam = np.zeros(n)
    mu = np.zeros(n)
    L = np.zeros((n, n))
    rhs = np.zeros(n)
    it = 0
    while it < max_iter:
        it += 1
        if not _eqp(P, c, lb, ub, act, x, mu, L, rhs, n):
            return -1
        blocking = -1
        t_min = np.inf
        for j in range(n):
            if act[j] != 0 and mu[j] < -dual_tol:
                t = lam[j] / (lam[j] - mu[j])
                if t < t_min:
                    t_min = t
                    blocking = j
        if blocking >= 0:  # dual step towards mu; the first multiplier to reach zero leaves
            for j in range(n):
                if act[j] != 0:
                    lam[j] += t_min * (mu[j] - lam[j])
            act[blocking] = 0
            lam[blocking] = 0.0
            continue
        for j in range(n):
            lam[j] = mu[j] if act[j] != 0 else 0.0
        worst = -1
        side = 0
        v_max = primal_tol
        for j in range(n):
            if act[j] == 0:
                v = x[j] - ub[j]
                if v > v_max:
                    v_max, worst, side = v, j, 1
                v = lb[j] - x[j]
                if v > v_max:
                    v_max, worst, side = v, j, -1
        if worst < 0:
            return it
        act[worst] = side
        lam[worst] = 0.0
    return -1


@kernel
def assemble_and_solve(J, xd, q, w, use_w, lim, dt, damping, P, c, box, qd, solve, primal_tol, dual_tol,
                       max_iter, box_tol):  # pragma: no cover - compiled
    """One solve of the velocity QP (see the module docstring); returns a code (``OK`` ...).

    ``lim`` is ``(4, n)``: joint lower, upper, velocity lower, upper limits. Fills ``box``
    ``(2, n)`` (the merged ``lb``, ``ub``), ``P`` and ``c``; with ``solve`` also ``qd`` (the
    solution clipped to the box).
    """
    m, n = J.shape
    total = 0.0  # one running sum: any inf/nan (or an overflow) makes it non-finite
    for i in range(m):
        for j in range(n):
            total += J[i, j]
    for i in range(m):
        total += xd[i]
    for j in range(n):
        total += q[j]
    if use_w:
        for i in range(m):
            total += w[i]
    if not np.isfinite(total):
        return NONFINITE_INPUT
    if use_w:
        for i in range(m):
            if w[i] < 0.0:
                return NEGATIVE_WEIGHT
    empty = False
    for j in range(n):
        a = lim[2, j]
        b = (lim[0, j] - q[j]) / dt
        box[0, j] = a if a > b else b  # np.maximum's tie rule
        a = lim[3, j]
        b = (lim[1, j] - q[j]) / dt
        box[1, j] = a if a < b else b  # np.minimum's tie rule
        if box[0, j] > box[1, j]:
            empty = True
    if empty:
        return EMPTY_BOX
    for j in range(n):
        for k in range(n):
            s = 0.0
            for i in range(m):
                if use_w:
                    s += J[i, j] * (J[i, k] * (w[i] * w[i]))
                else:
                    s += J[i, j] * J[i, k]
            P[j, k] = s + damping if j == k else s
        s = 0.0
        for i in range(m):
            if use_w:
                s += (J[i, j] * (w[i] * w[i])) * xd[i]
            else:
                s += J[i, j] * xd[i]
        c[j] = -s
    if not solve:
        return ASSEMBLED
    lb = box[0]
    ub = box[1]
    if box_qp(P, c, lb, ub, qd, primal_tol, dual_tol, max_iter) < 0:
        return NOT_CONVERGED
    return check_and_clip(qd, box, box_tol)


@kernel
def check_and_clip(qd, box, box_tol):  # pragma: no cover - compiled
    """A solver's ``qd``: finite, inside the box within ``box_tol``, then clipped to it (in place)."""
    n = qd.shape[0]
    s = 0.0
    for j in range(n):
        s += qd[j]
    if not np.isfinite(s):
        return NONFINITE_SOLUTION
    for j in range(n):
        if qd[j] < box[0, j] - box_tol or qd[j] > box[1, j] + box_tol:
            return OUTSIDE_BOX
    for j in range(n):
        v = qd[j]
        lo = box[0, j]
        hi = box[1, j]
        r = v if v > lo else lo
        qd[j] = r if r < hi else hi
    return OK
