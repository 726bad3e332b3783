"""The compiled kernels of the control tick (k-control): QP, safety monitor, hybrid law, against the reference code."""

from __future__ import annotations

from ctypes import c_int

import numpy as np
import pytest

from pcle_cli.control import qp_kernels
from pcle_cli.control.qp import VelocityQP, sher_like_jacobian

daqp = pytest.importorskip("daqp")

QL = np.array([-0.02, -0.02, -0.04, -0.5, -3.1416])
QU = np.array([0.02, 0.02, 0.02, 0.5, 3.1416])
VU = np.array([0.005, 0.005, 0.005, 0.5, 1.0])
DT = 0.005


def _daqp(P: np.ndarray, c: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    n = c.size
    x, _, flag, _ = daqp.solve(P, c, np.zeros((0, n)), ub.copy(), lb.copy(), np.zeros(n, dtype=c_int))
    assert flag > 0
    return np.asarray(x)


def test_box_qp_equals_daqp_on_random_problems_with_active_bounds() -> None:
    """The box solver and DAQP give the same solution to 1e-12 (scaled) on random SPD problems."""
    rng = np.random.default_rng(2026)
    n_active = 0
    for k in range(3000):
        n = int(rng.integers(1, 7))
        A = rng.normal(size=(n + 2, n)) * rng.uniform(0.01, 10.0, n)
        P = A.T @ A + 1e-6 * np.eye(n)
        c = rng.normal(size=n) * rng.uniform(0.1, 10.0)
        lb = -rng.uniform(0.0, 2.0, n)
        ub = rng.uniform(0.0, 2.0, n)
        if k % 4 == 0:
            lb[rng.integers(n)] = 0.0  # a zero bound, as at a joint limit
        if k % 7 == 0:  # a box pinned on one side, and a degenerate (equal) one
            j = int(rng.integers(n))
            lb[j] = ub[j]
        x = np.empty(n)
        it = qp_kernels.box_qp(P, c, lb, ub, x, 1e-6, 1e-12, 50)
        assert it > 0, k
        want = _daqp(P, c, lb, ub)
        scale = 1.0 + np.abs(want).max()
        assert np.allclose(np.clip(x, lb, ub), np.clip(want, lb, ub), rtol=0.0, atol=1e-12 * scale * np.linalg.cond(P) ** 0.5 + 1e-12), k
        n_active += int(np.any(np.isclose(want, lb) | np.isclose(want, ub)))
    assert n_active > 1000  # most problems have active bounds


def test_box_qp_leaves_small_violations_inactive_as_daqp() -> None:
    """A bound violated by less than DAQP's primal tolerance stays inactive in both solvers."""
    P = np.eye(2) * 2.0
    for d, active in ((0.99e-6, False), (1.01e-6, True)):
        c = -2.0 * np.array([1.0 + d, -0.5])
        lb, ub = -np.ones(2), np.ones(2)
        x = np.empty(2)
        assert qp_kernels.box_qp(P, c, lb, ub, x, 1e-6, 1e-12, 50) > 0
        want = _daqp(P, c, lb, ub)
        assert np.allclose(x, want, rtol=0.0, atol=1e-15)
        assert (x[0] == 1.0) == active


def test_box_qp_gives_up_on_a_non_positive_definite_matrix() -> None:
    x = np.empty(2)
    assert qp_kernels.box_qp(-np.eye(2), np.ones(2), -np.ones(2), np.ones(2), x, 1e-6, 1e-12, 50) == -1


def test_box_backend_equals_daqp_backend_on_sher_problems() -> None:
    """The velocity QP with the compiled solver equals DAQP on the SHER's Jacobian, limits active or not."""
    box = VelocityQP(QL, QU, -VU, VU, DT)
    direct = VelocityQP(QL, QU, -VU, VU, DT, backend="daqp")
    assert box.backend == "box" and direct.backend == "daqp"
    rng = np.random.default_rng(99)
    clipped = 0
    for k in range(2000):
        J = sher_like_jacobian(tilt_rad=float(rng.uniform(-0.4, 0.4)))
        q = rng.uniform(QL, QU)
        if k % 3 == 0:
            q[rng.integers(5)] = QU[0] - rng.uniform(0, 1e-5)
        xd = rng.normal(scale=[3e-3, 3e-3, 3e-3, 0.2, 0.2, 0.2]) * (10.0 if k % 2 else 1.0)
        w = None if k % 5 else rng.uniform(0.5, 2.0, 6)
        a, b = box.solve(J, xd, q, w), direct.solve(J, xd, q, w)
        assert a.found == b.found and a.status == b.status, k
        assert np.allclose(a.qd, b.qd, rtol=0.0, atol=1e-12 * VU), (k, a.qd - b.qd)
        lb, ub = box.bounds(q)
        clipped += int(np.any((a.qd == lb) | (a.qd == ub)))
    assert clipped > 500


def test_qp_solution_is_a_fresh_array() -> None:
    qp = VelocityQP(QL, QU, -VU, VU, DT)
    J = sher_like_jacobian()
    a = qp.solve(J, np.full(6, 1e-3), np.zeros(5))
    keep = a.qd.copy()
    qp.solve(J, np.full(6, -1e-3), np.zeros(5))
    assert np.array_equal(a.qd, keep)


# --------------------------------------------------------------------------- safety monitor

from pcle_cli.control.safety import SafetyLimits, SafetyMonitor  # noqa: E402
from pcle_cli.frameworks.base import Observation  # noqa: E402
from pcle_cli.profile import SafetyConfig  # noqa: E402

LIMITS = SafetyLimits(QL, QU, VU, 0.07, 3e-6)
_BAD = np.array([np.nan, np.inf, -np.inf, 1e300, 0.5, -0.5])


def _monitor_pair(lateral: str, **cfg):
    out = []
    for use in (True, False):
        events: list = []
        m = SafetyMonitor(SafetyConfig(**cfg), LIMITS, DT, 1 / 60, lateral=lateral, image_guards=True,
                          on_event=lambda t, kind, _e=events, **d: _e.append((t, kind, d)))
        m.use_kernels = use
        m.enable(0.0)
        out.append((m, events))
    return out


def _observation(rng: np.random.Generator, k: int, p_bad: float, q_prev: np.ndarray, with_tip_force: bool) -> Observation:
    def vec(n: int, scale: float = 0.01) -> np.ndarray:
        v = rng.uniform(-scale, scale, n)
        mask = rng.random(n) < p_bad
        v[mask] = rng.choice(_BAD, int(mask.sum()))
        return v

    t = k * DT
    stale = float(rng.choice([0.0, 0.0, 0.0, 0.01, 0.04, 0.15, 0.3]))
    q = q_prev + (vec(5, 2e-6) if rng.random() < 0.99 else vec(5, 1e-3))  # mostly tracking, rarely a jump
    frames = [np.linspace(0, 1, 64, dtype=np.float32).reshape(8, 8), np.zeros((8, 8), np.float32),
              np.ones((8, 8), np.float32), np.full((8, 8), np.nan, np.float32)]
    mtm_p = None if rng.random() < 0.05 else vec(3, 0.002)
    return Observation(t_s=t, q=q, qd=vec(5), tip_p=vec(3), tip_R=np.diag([1.0, -1.0, -1.0]) if k % 2 else np.eye(3),
                       wrench_ee=vec(6), wrench_t_s=t - stale * 0.2, mtm_p=mtm_p, mtm_R=np.eye(3),
                       mtm_v=vec(3), mtm_t_s=t - stale * 0.2 - (DT if k % 3 == 0 else 0.0), pedal=bool(k % 11 == 0),
                       frame=frames[int(rng.choice(4, p=[0.8, 0.07, 0.07, 0.06]))], frame_t_s=t - stale,
                       frame_index=k // 3, frame_cr=0.3,
                       tip_force_n=(vec(3, 0.01) if with_tip_force else None))


@pytest.mark.parametrize("lateral", ["teleop", "admittance", "hand"])
def test_monitor_kernels_equal_the_python_reference(lateral: str) -> None:
    """Same observations through the kernel path and the Python path: same events, states, outputs (1e-15)."""
    for seed in range(30):
        rng = np.random.default_rng([seed, 17])
        (mk, ek), (mp, ep) = _monitor_pair(lateral, tip_force_limit_mn=7.5)
        p_bad = float(rng.choice([0.0, 0.0, 0.02, 0.1]))
        q = np.zeros(5)
        for k in range(120):
            o = _observation(rng, k, p_bad, q, with_tip_force=seed % 3 == 0)
            xd = rng.normal(scale=1e-3, size=6)
            if rng.random() < p_bad:
                xd[rng.integers(6)] = np.nan
            mode = str(rng.choice(["gradient", "explore", "operator"]))
            qd = rng.normal(scale=3e-3, size=5)
            if rng.random() < p_bad:
                qd[rng.integers(5)] = rng.choice(_BAD)
            found = bool(rng.random() > p_bad)
            res = []
            for m in (mk, mp):
                seen = m.pre_step(o)
                v = m.command(o, None if seen is None else xd, mode)
                w = m.joint_velocity(o, qd, found, "test")
                res.append((seen is None, None if seen is None else seen.pedal, v, w, m.joint_target(), m.state,
                            m.causes, m.responses))
            a, b = res
            assert a[0] == b[0] and a[1] == b[1] and a[5:] == b[5:], (seed, k)
            for x, y in zip(a[2:5], b[2:5]):
                assert (x is None) == (y is None)
                if x is not None:
                    assert np.allclose(x, y, rtol=1e-15, atol=1e-18), (seed, k)
            if a[4] is not None:
                q = a[4].copy()
        assert ek == ep, seed


def test_monitor_kernel_path_is_taken() -> None:
    """The usual observation goes through the kernels (no silent fall-back to Python)."""
    (mk, _), _ = _monitor_pair("teleop")
    calls = []
    mk._pre_step_python = lambda *a, **k: calls.append(a)  # type: ignore[method-assign]
    rng = np.random.default_rng(0)
    assert mk.pre_step(_observation(rng, 1, 0.0, np.zeros(5), False)) is not None
    assert not calls


# --------------------------------------------------------------------------- hybrid law, step gate, Algorithm 2

from pcle_cli.control.hybrid import axial_twist, hybrid_twist, hybrid_velocity, projections, unit_normal  # noqa: E402


def test_hybrid_twist_equals_the_matrix_law() -> None:
    rng = np.random.default_rng(8)
    for _ in range(2000):
        n = unit_normal(rng.normal(size=3))
        xd_c = rng.normal(scale=1e-3, size=6)
        v = float(rng.normal(scale=1e-3))
        want = hybrid_velocity(*projections(n)[:1], xd_c, projections(n)[1], axial_twist(n, v))
        got = hybrid_twist(n, xd_c, v)
        assert np.allclose(got, want, rtol=0.0, atol=1e-13 * (np.abs(xd_c).max() + abs(v)))


def test_step_gate_pose_lookup_equals_the_scan() -> None:
    """pose_at by bisection gives the pose the former linear scan gave (ticks in order or not)."""
    from pcle_cli.focus.step_judge import StepGate

    rng = np.random.default_rng(9)
    for ordered in (True, False):
        gate = StepGate(0.01, 1 / 60, 0.005, 1e-6, 5e-6, clock_hz=600)
        times = np.arange(400) * 0.005
        if not ordered:
            times = times[rng.permutation(400)][:50]
        recorded = []
        for t in times:
            p = rng.normal(size=3)
            gate.track(float(t), p, np.array([0.0, 0.0, 1.0]))
            recorded.append((gate.ticks(t), p.copy()))
        kept = recorded[-len(gate._poses):]
        for t in rng.uniform(-0.1, 2.1, 200):
            tick = gate.ticks(t)
            best = None
            for tk, p in kept:
                if tk <= tick:
                    best = p
                else:
                    break
            want = kept[0][1] if best is None else best
            assert np.array_equal(gate.pose_at(float(t)), want)


def test_admittance_kernel_equals_the_adjoint_formula() -> None:
    from scipy.spatial.transform import Rotation

    from pcle_cli.control.admittance import admittance_velocity
    from pcle_cli.control.spatial import adjoint

    rng = np.random.default_rng(10)
    for k in range(1000):
        R = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        p = rng.normal(scale=0.05, size=3)
        F = rng.normal(size=6)
        a, ar = float(rng.uniform(1e-5, 1e-3)), (0.0 if k % 2 else float(rng.uniform(0, 1e-2)))
        want = adjoint(R, p) @ np.concatenate([a * F[:3], ar * F[3:]])
        got = admittance_velocity(a, F, R, p, alpha_rot_rad_s_per_nm=ar)
        assert np.allclose(got, want, rtol=0.0, atol=1e-14 * (np.abs(want).max() + 1e-300))
        assert np.array_equal(admittance_velocity(a, list(F), R.tolist(), list(p), ar), want)  # other types: numpy


def test_qp_falls_back_to_daqp_when_the_box_solver_gives_up(monkeypatch: pytest.MonkeyPatch) -> None:
    """An iteration limit the box solver cannot meet: DAQP solves the same buffers (its bytes exactly)."""
    import pcle_cli.control.qp as qp_module

    monkeypatch.setattr(qp_module, "_MAX_ITER", 0)
    box = VelocityQP(QL, QU, -VU, VU, DT)
    direct = VelocityQP(QL, QU, -VU, VU, DT, backend="daqp")
    rng = np.random.default_rng(13)
    for _ in range(50):
        J = sher_like_jacobian(tilt_rad=float(rng.uniform(-0.4, 0.4)))
        q = rng.uniform(QL, QU)
        xd = rng.normal(scale=[3e-3, 3e-3, 3e-3, 0.2, 0.2, 0.2]) * 10.0
        a, b = box.solve(J, xd, q), direct.solve(J, xd, q)
        assert a.found and b.found and a.qd.tobytes() == b.qd.tobytes()
