"""The compiled paths of the frameworks' tick against their Python references.

- :meth:`TeleopMapping.twist` (one kernel) against ``desired_velocity(*tracking_error(...))``;
- the step gate's pose ring (a preallocated ring, grown when full) against the former deque;
- the hybrid-teleop and hybrid-cooperative ticks fused into one kernel (``ComposedFramework._fused_step``)
  against the same framework through its sources' Python paths, over a closed-loop trace;
- Algorithm 1's clip and sign on floats against ``np.clip`` and ``np.sign``.
"""

from __future__ import annotations

from collections import deque

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pcle_cli.control.teleop import TeleopMapping, desired_velocity
from pcle_cli.focus.optimizer import _sign, clip_float
from pcle_cli.focus.step_judge import StepGate
from pcle_cli.frameworks.base import FrameworkContext, Observation
from pcle_cli.frameworks.compose import hybrid_cooperative, hybrid_teleop
from pcle_cli.profile import load_profile


@pytest.mark.parametrize("lock", [True, False])
def test_teleop_twist_equals_the_two_step_python_form(lock: bool) -> None:
    rng = np.random.default_rng(3)
    for k in range(300):
        R_ms = Rotation.from_rotvec(rng.normal(size=3)).as_matrix() if k % 3 else np.eye(3)
        m = TeleopMapping(0.015, R_ms)
        m.anchor(rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3))
        p_mtm, p_sher = rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3)
        R_mtm = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        R_sher = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        if k % 7 == 0:  # near pi: the closed form hands over to rodrigues
            R_mtm = R_ms @ R_sher @ Rotation.from_rotvec([0.0, 0.0, np.pi - 1e-4]).as_matrix()
        limit = [1e-3, 2e-3, np.inf][k % 3]
        eps, theta = m.tracking_error(p_mtm, R_mtm, p_sher, R_sher)
        want = desired_velocity(eps, theta, 0.005, max_linear_m_s=limit)
        if lock:
            want[3:] = 0.0
        got = m.twist(p_mtm, R_mtm, p_sher, R_sher, 0.005, limit, lock)
        scale = np.abs(want).max() + 1e-300
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12 * scale)
        if lock:
            assert np.all(got[3:] == 0.0)
        m.anchor(p_mtm, p_sher)  # re-anchored: the kernel's parameters follow
        np.testing.assert_allclose(m.twist(p_mtm, R_mtm, p_sher, R_sher, 0.005, limit, True)[:3], 0.0, atol=1e-18)


def test_teleop_twist_follows_anchors_set_from_outside_and_a_new_beta() -> None:
    m = TeleopMapping(0.015)
    m.anchor(np.zeros(3), np.zeros(3))
    m.twist(np.zeros(3), np.eye(3), np.zeros(3), np.eye(3), 0.005, np.inf, True)
    m._p_mtm0 = np.array([0.01, 0.0, 0.0])  # as the MTM device kernel writes back a new anchor
    m.beta = 0.03
    got = m.twist(np.zeros(3), np.eye(3), np.zeros(3), np.eye(3), 0.005, np.inf, True)
    np.testing.assert_allclose(got, [-0.03 * 0.01 / 0.005, 0, 0, 0, 0, 0], rtol=1e-14)
    m.clutch(True, np.zeros(3), np.array([1e-3, 0.0, 0.0]))  # clutched: the held position, through Python
    np.testing.assert_allclose(m.twist(np.zeros(3), np.eye(3), np.zeros(3), np.eye(3), 0.005, np.inf, True),
                               [1e-3 / 0.005, 0, 0, 0, 0, 0], rtol=1e-14)


def _deque_reference(calls: list[tuple[int, np.ndarray]], history: int) -> list[tuple[int, tuple[float, ...]]]:
    poses: deque[tuple[int, tuple[float, ...]]] = deque()
    for tick, p in calls:
        poses.append((tick, tuple(p.tolist())))
        while len(poses) > 2 and poses[1][0] < tick - history:
            poses.popleft()
    return list(poses)


def test_pose_ring_keeps_what_the_deque_kept_and_grows() -> None:
    rng = np.random.default_rng(4)
    gate = StepGate(0.01, 1 / 60, 0.005, 1e-6, 5e-6, clock_hz=600)
    cap = len(gate._rt)
    calls = []
    ticks = np.concatenate([np.arange(0, 900, 3), np.full(3 * cap, 900), np.arange(903, 2000, 3),
                            rng.integers(0, 2000, 200)])  # in order, many on one tick (the ring fills), out of order
    for tick in ticks:
        p = rng.normal(size=3)
        gate.track(int(tick) / 600, p, np.array([0.0, 0.0, 1.0]))
        calls.append((gate.ticks(int(tick) / 600), p))
        if len(calls) % 97 == 0:
            assert gate._poses == _deque_reference(calls, gate.history_ticks)
    assert len(gate._rt) > cap  # it grew
    assert gate._poses == _deque_reference(calls, gate.history_ticks)


def _trace_observations(seconds: float = 6.0) -> list[Observation]:
    """A hybrid-teleop observation stream: the MTM sweeps, the clearance wanders, frames at 60 Hz with latency."""
    rng = np.random.default_rng(5)
    R = np.diag([1.0, -1.0, -1.0])
    obs, shown = [], (None, -1.0, -1, 0.0)
    for k in range(int(seconds * 200)):
        t = k * 0.005
        if k % 3 == 0 and k >= 6:
            j = k // 3 - 2
            cr = 0.2 + 0.3 * (0.5 + 0.5 * np.sin(0.7 * j * 0.0167)) + rng.normal(0, 0.01)
            shown = (np.zeros((4, 4), np.float32), (j - 0) / 60.0, j, float(cr))
        tip = np.array([1e-3 * np.sin(t), 1e-3 * np.cos(0.7 * t), 0.0107 + 50e-6 * np.sin(1.3 * t)])
        mtm = np.array([0.05 * np.sin(0.5 * t), 0.03 * t, 0.01 * np.cos(t)])
        pedal = 2.0 < t < 2.4
        R_mtm = Rotation.from_rotvec([0.1 * np.sin(t), 0.05, 0.0]).as_matrix() @ R  # near the probe's
        obs.append(Observation(t_s=t, q=np.zeros(5), qd=np.zeros(5), tip_p=tip, tip_R=R, wrench_ee=rng.normal(0, [0.3, 0.3, 0.3, 0.01, 0.01, 0.01]),
                               wrench_t_s=t, mtm_p=mtm, mtm_R=R_mtm, mtm_v=np.zeros(3), mtm_t_s=t, pedal=pedal,
                               frame=shown[0], frame_t_s=shown[1], frame_index=shown[2], frame_cr=shown[3]))
    return obs


def _prior() -> object:
    """A curved prior over a 3 mm triangle: the trace's tip goes in and out of its region."""
    from pcle_cli.focus.prior_model import QuadricModel
    from pcle_cli.focus.region import Region

    return QuadricModel((40.0, 35.0, -3.0, 0.02, -0.01, 0.0107), region=Region.equilateral_triangle(3e-3))


@pytest.mark.parametrize("prior", [False, True])
@pytest.mark.parametrize("make", [hybrid_teleop, hybrid_cooperative])
@pytest.mark.parametrize("lock", [True, False])
def test_fused_hybrid_tick_equals_the_sources_python_paths(lock: bool, make, prior: bool) -> None:  # type: ignore[no-untyped-def]
    """The fused tick gives the Python paths' commands and gate, bit for bit (with a prior model too:
    its normal is handed to the kernel)."""
    prof = load_profile("default", {"control.lock_orientation": lock})
    ctx = FrameworkContext(prof, 0.005, 1 / 60, clock_hz=600, prior=_prior() if prior else None)
    trace = _trace_observations()
    fused, plain = make(), make()
    plain._fused_step = None
    fused.reset(ctx, trace[0])
    plain.reset(ctx, trace[0])
    taken = 0
    original = fused._fused_step

    def counting(obs: Observation, lk: bool):  # type: ignore[no-untyped-def]
        nonlocal taken
        out = original(obs, lk)
        taken += out is not None
        return out

    fused._fused_step = counting
    modes = set()
    for o in trace:
        a, b = fused.step(o), plain.step(o)
        assert a.axial_mode == b.axial_mode and a.info == b.info
        np.testing.assert_array_equal(a.xd_des, b.xd_des)
        modes.add(a.axial_mode)
    ga, gb = fused.axial_source.gate, plain.axial_source.gate
    assert (ga.done_tick, ga.ticks_left, ga._axial_prev) == (gb.done_tick, gb.ticks_left, gb._axial_prev)
    assert ga._poses == gb._poses
    assert taken > len(trace) // 3 and "operator" in modes and len(modes) > 1, (taken, modes)


def test_float_clip_and_sign_equal_numpy() -> None:
    vals = [0.0, -0.0, 1e-6, -1e-6, 3e-5, -3e-5, 1e300, -np.inf, np.inf, np.nan, 2e-5, -2e-5]
    for v in vals:
        got, want = _sign(v), float(np.sign(v))
        assert (got == want and np.signbit(got) == np.signbit(want)) or (np.isnan(got) and np.isnan(want))
        got, want = clip_float(v, -2e-5, 2e-5), float(np.clip(v, -2e-5, 2e-5))
        assert (got == want and np.signbit(got) == np.signbit(want)) or (np.isnan(got) and np.isnan(want))


def test_the_fused_ticks_call_the_kernels_of_the_classes() -> None:
    """No copies: the fused ticks' building blocks are the kernels next to teleop, admittance, hybrid, step gate."""
    from pcle_cli.control import admittance, hybrid, teleop
    from pcle_cli.focus import step_judge
    from pcle_cli.frameworks import compose_kernels

    for module, name in ((teleop, "_teleop_twist_kernel"), (admittance, "_admittance"), (hybrid, "_hybrid_twist"),
                         (step_judge, "_record_pose")):
        assert getattr(compose_kernels, name) is getattr(module, name), name


def test_every_kernel_module_keys_the_cache_folder(tmp_path: Path) -> None:
    """KERNEL_MODULES lists exactly the modules that declare kernels, and a change to any of them is a new folder."""
    import os
    import re
    import shutil

    from pcle_cli import jit

    package = Path(jit.__file__).resolve().parent
    declaring = {".".join(f.relative_to(package).with_suffix("").parts) for f in package.rglob("*.py")
                 if re.search(r"^@kernel\b", f.read_text(encoding="utf-8"), re.M)}
    assert declaring | {"jit"} == set(jit.KERNEL_MODULES)
    assert os.environ["NUMBA_CACHE_DIR"].endswith(jit.kernel_sources_tag())
    for name in jit.KERNEL_MODULES:
        dst = tmp_path.joinpath(*name.split(".")).with_suffix(".py")
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(package.joinpath(*name.split(".")).with_suffix(".py"), dst)
    assert jit.kernel_sources_tag(tmp_path) == jit.kernel_sources_tag()
    changed = tmp_path / "control" / "hybrid.py"
    changed.write_text(changed.read_text(encoding="utf-8") + "\n", encoding="utf-8")
    assert jit.kernel_sources_tag(tmp_path) != jit.kernel_sources_tag()


def test_region_point_test_on_floats_equals_the_vectorised_one() -> None:
    """Region._contains_point (Algorithm 2's per-tick check) against matplotlib's polygon test + edge distance."""
    from pcle_cli.focus.region import Region

    rng = np.random.default_rng(5)
    for region in (Region.equilateral_triangle(3e-3, (0.001, -0.002), 0.3),
                   Region(np.array([[0.0, 0.0], [2e-3, 0.0], [2e-3, 1e-3], [1e-3, 0.4e-3], [0.0, 1e-3]]))):
        pts = rng.uniform(-3e-3, 3e-3, (4000, 2)) + region.vertices_m.mean(axis=0)
        pts = np.vstack([pts, region.vertices_m, region.vertices_m + 1e-12])  # vertices and near them
        for margin in (1e-6, 1e-4, 5e-4):
            want = region.contains(pts[:, 0], pts[:, 1], margin)
            got = [region.contains(float(x), float(y), margin) for x, y in pts]
            assert got == want.tolist()


def test_model_normal_on_floats_equals_the_array_formula() -> None:
    from pcle_cli.focus.prior_model import QuadricModel

    rng = np.random.default_rng(6)
    for _ in range(20):
        m = QuadricModel(rng.normal(0, 1, 6) * [30, 30, 20, 0.1, 0.1, 0.01])
        for x, y in rng.uniform(-2e-3, 2e-3, (50, 2)):
            got = m.normal(float(x), float(y))
            want = m.normal(np.array([x]), np.array([y]))[0]
            np.testing.assert_array_equal(got, want)
