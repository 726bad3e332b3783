"""The mid-level velocity QP: limits, exactness when feasible, failures never raise."""

from __future__ import annotations

import numpy as np
import pytest

from pcle_cli.control.qp import VelocityQP, sher_like_jacobian

QL = np.array([-0.02, -0.02, -0.04, -0.5, -3.1416])
QU = np.array([0.02, 0.02, 0.02, 0.5, 3.1416])
VU = np.array([0.005, 0.005, 0.005, 0.5, 1.0])
DT = 0.005


@pytest.fixture
def qp() -> VelocityQP:
    return VelocityQP(QL, QU, -VU, VU, DT)


def test_recovers_exact_velocity_when_feasible(qp: VelocityQP) -> None:
    J = sher_like_jacobian(tilt_rad=0.2)
    q = np.array([0.0, 0.001, -0.01, 0.2, 0.1])
    qd_true = np.array([1e-3, -2e-3, 5e-4, 0.05, -0.3])
    sol = qp.solve(J, J @ qd_true, q)
    assert sol.found and sol.status == "optimal"
    assert np.allclose(sol.qd, qd_true, rtol=1e-4, atol=1e-8)
    assert np.allclose(J @ sol.qd, J @ qd_true, atol=1e-7)
    assert sol.solve_time_s > 0


def test_respects_velocity_and_position_limits(qp: VelocityQP) -> None:
    J = sher_like_jacobian()
    rng = np.random.default_rng(5)
    for _ in range(50):
        q = rng.uniform(QL, QU)
        q[0] = QU[0] - 1e-5  # x nearly at its upper limit
        xd = rng.normal(scale=1.0, size=6) * 100  # far beyond every limit
        xd[0] = 10.0
        sol = qp.solve(J, xd, q)
        assert sol.found
        assert np.all(sol.qd <= VU + 1e-12) and np.all(sol.qd >= -VU - 1e-12)
        q_next = q + sol.qd * DT
        assert np.all(q_next <= QU + 1e-12) and np.all(q_next >= QL - 1e-12)
        assert sol.qd[0] <= 1e-5 / DT + 1e-12


def test_weights_prefer_translation(qp: VelocityQP) -> None:
    J = sher_like_jacobian()
    xd = np.array([1e-3, 0, 0, 0, 0, 0.2])
    w = np.array([1000.0, 1000, 1000, 1, 1, 1])
    sol = qp.solve(J, xd, np.zeros(5), weights=w)
    assert sol.found and abs((J @ sol.qd)[0] - 1e-3) < 1e-6


@pytest.mark.parametrize(
    "J, xd, q, weights",
    [
        (sher_like_jacobian(), [np.nan, 0, 0, 0, 0, 0], np.zeros(5), None),
        (sher_like_jacobian(), np.zeros(6), [0, 0, np.inf, 0, 0], None),
        (np.full((6, 5), np.nan), np.zeros(6), np.zeros(5), None),
        (sher_like_jacobian(), np.zeros(6), np.zeros(5), [1, 1, 1, 1, 1, -1]),
        (np.zeros((6, 4)), np.zeros(6), np.zeros(5), None),
        (sher_like_jacobian(), np.zeros(3), np.zeros(5), None),
        (sher_like_jacobian(), np.zeros(6), [0.5, 0, 0, 0, 0], None),  # x 0.48 m past its limit: empty box
        ("not a matrix", np.zeros(6), np.zeros(5), None),
    ],
)
def test_failures_give_zero_velocity(qp: VelocityQP, J, xd, q, weights) -> None:
    sol = qp.solve(J, xd, q, weights)
    assert not sol.found
    assert np.array_equal(sol.qd, np.zeros(5))
    assert sol.status and sol.status != "optimal"


def test_empty_box_status_names_the_joint(qp: VelocityQP) -> None:
    sol = qp.solve(sher_like_jacobian(), np.zeros(6), [0, 0, 0, 0.9, 0])
    assert not sol.found and "infeasible" in sol.status and "joint 3" in sol.status


def test_bad_construction_refused() -> None:
    with pytest.raises(ValueError):
        VelocityQP(QU, QL, -VU, VU, DT)
    with pytest.raises(ValueError):
        VelocityQP(QL, QU, -VU, VU, 0.0)


def test_bench_stage_registered() -> None:
    from pcle_cli import bench

    stages = bench.discover()
    assert "qp" in stages
    run = stages["qp"].setup()
    assert run().found


def _reference_solve(qp: VelocityQP, J: np.ndarray, xd: np.ndarray, q: np.ndarray, w: np.ndarray | None = None):
    """The straightforward formulation: fresh matrices, qpsolvers.solve_qp, np.clip."""
    from qpsolvers import solve_qp

    w = np.ones(6) if w is None else w
    lb, ub = qp.bounds(q)
    Jw = J * (w * w)[:, None]
    P = J.T @ Jw + qp.damping * np.eye(qp.n)
    qd = solve_qp(P, -(Jw.T @ xd), lb=lb, ub=ub, solver="daqp")
    return None if qd is None else np.clip(qd, lb, ub)


def test_solution_equal_to_the_straightforward_formulation(qp: VelocityQP) -> None:
    """The compiled solve equals fresh matrices through qpsolvers' DAQP within rounding (1e-12 of the limits)."""
    rng = np.random.default_rng(11)
    for k in range(300):
        J = sher_like_jacobian(tilt_rad=float(rng.uniform(-0.4, 0.4)))
        q = rng.uniform(QL, QU)
        if k % 5 == 0:
            q[rng.integers(5)] = QU[0]  # at a limit: a zero bound
        xd = rng.normal(scale=[3e-3, 3e-3, 3e-3, 0.2, 0.2, 0.2])
        w = None if k % 3 else rng.uniform(0.5, 2.0, 6)
        sol = qp.solve(J, xd, q, weights=w)
        want = _reference_solve(qp, J, xd, q, w)
        assert sol.found and want is not None
        assert np.allclose(sol.qd, want, rtol=0.0, atol=1e-12 * VU)


def test_box_bounds_lists_equal_bounds(qp: VelocityQP) -> None:
    rng = np.random.default_rng(12)
    for _ in range(200):
        q = rng.uniform(QL * 1.2, QU * 1.2)
        lb, ub = qp.bounds(q)
        lb_l, ub_l = qp._bounds_lists(q.tolist())
        assert np.array(lb_l).tobytes() == lb.tobytes() and np.array(ub_l).tobytes() == ub.tobytes()


def test_direct_daqp_and_qpsolvers_backends_agree_bit_for_bit() -> None:
    """DAQP called directly gets the arrays qpsolvers would pass it: the same solution bytes."""
    direct = VelocityQP(QL, QU, -VU, VU, 0.005, backend="daqp")
    via = VelocityQP(QL, QU, -VU, VU, 0.005, backend="qpsolvers")
    assert direct.backend == "daqp" and via.backend == "qpsolvers"
    rng = np.random.default_rng(21)
    for k in range(100):
        J = sher_like_jacobian(tilt_rad=float(rng.uniform(-0.4, 0.4)))
        q = rng.uniform(QL, QU)
        if k % 4 == 0:
            q[rng.integers(5)] = QL[0]
        xd = rng.normal(scale=[3e-3, 3e-3, 3e-3, 0.2, 0.2, 0.2])
        a, b = direct.solve(J, xd, q), via.solve(J, xd, q)
        assert a.found and b.found and a.qd.tobytes() == b.qd.tobytes()
    with pytest.raises(ValueError, match="backend"):
        VelocityQP(QL, QU, -VU, VU, 0.005, backend="osqp")


def test_kept_buffers_give_fresh_solutions() -> None:
    """The buffers are refilled every solve; every solution equals a fresh solver's, bit for bit."""
    limits = ((-0.02, -0.02, -0.04, -0.5, -3.1416), (0.02, 0.02, 0.02, 0.5, 3.1416),
              (-0.005, -0.005, -0.005, -0.5, -1.0), (0.005, 0.005, 0.005, 0.5, 1.0), 0.005)
    kept = VelocityQP(*limits)
    rng = np.random.default_rng(7)
    q = np.array([0.001, -0.002, -0.01, 0.1, 0.3])
    for i in range(60):
        J = sher_like_jacobian(tilt_rad=0.1 if i % 7 else 0.3)  # mostly repeating, sometimes another J
        xd = rng.normal(scale=[0.003, 0.003, 0.003, 0.2, 0.2, 0.2])
        w = np.abs(rng.normal(size=6)) if i % 5 == 0 else None
        got = kept.solve(J, xd, q, w)
        want = VelocityQP(*limits).solve(J, xd, q, w)
        assert got.found and got.qd.tobytes() == want.qd.tobytes(), i
