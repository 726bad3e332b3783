"""The float fast paths of the input devices against the straightforward numpy formulas, bit for bit.

The reference functions here are the previous (vectorised) implementations, kept verbatim;
the fast paths must give the same bytes, signed zeros included.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcle_cli.control.haptics import compliance_wrench, haptic_torque
from pcle_cli.control.spatial import rodrigues, rot_from_rodrigues
from pcle_cli.control.teleop import TeleopMapping, _rotvec
from pcle_cli.operator.hand import HandleImpedance, MTMHand, _norm_gt
from pcle_cli.operator.model import HandIntent
from pcle_cli.profile import CooperativeConfig, OperatorConfig
from pcle_cli.sim.force_sensor import ForceSensor
from pcle_cli.sim.mtm_urdf import MTM_DH, _const_part, _rz, dh_forward_kinematics
from pcle_cli.sim import tissue_kernels as tk
from pcle_cli.sim.tissue import RetinaSurface

ROT_Z90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _same(a: object, b: object) -> bool:
    return np.asarray(a, dtype=float).tobytes() == np.asarray(b, dtype=float).tobytes()


# ---------------------------------------------------------------- references (previous code)
def ref_fk(q: np.ndarray) -> np.ndarray:
    M = np.eye(4)
    for link, qi in zip(MTM_DH, np.asarray(q, dtype=float).ravel(), strict=True):
        M = M @ _rz(qi + link.offset_rad) @ _const_part(link)
    return M


def ref_clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


class RefMTMHand:
    def __init__(self, cfg: OperatorConfig, beta: float, R: np.ndarray) -> None:
        self.cfg, self.beta, self.R = cfg, beta, R
        self.k, self.b = cfg.hand_stiffness_n_per_m, cfg.hand_damping_n_s_per_m
        self.clutch = False
        self.x_hand_m = np.zeros(3)
        self.centre_m = np.zeros(3)

    def reset(self, p: np.ndarray) -> None:
        self.x_hand_m = np.asarray(p, dtype=float).copy()
        self.centre_m = self.x_hand_m.copy()
        self.clutch = False

    def step(self, intent: HandIntent, mtm_p_m: np.ndarray, mtm_v_m_s: np.ndarray, dt_s: float):
        cfg = self.cfg
        radius = cfg.mtm_workspace_radius_mm * 1e-3
        if not self.clutch:
            # the learned inverse of the scaling, then signal-dependent noise (operator/hand.py)
            v_hand = (self.R @ intent.velocity_m_s) * (intent.hand_gain / self.beta)
            v_hand = v_hand + cfg.motor_noise_fraction * math.sqrt(sum(a * a for a in v_hand)) * intent.motor_noise
            self.x_hand_m = self.x_hand_m + v_hand * dt_s
            if np.linalg.norm(self.x_hand_m - self.centre_m) > radius:
                self.clutch = True
        if self.clutch:
            back = self.centre_m - self.x_hand_m
            dist = float(np.linalg.norm(back))
            step = cfg.mtm_reposition_speed_mm_s * 1e-3 * dt_s
            v_hand = back / dist * min(step, dist) / dt_s if dist > 0 else np.zeros(3)
            self.x_hand_m = self.x_hand_m + v_hand * dt_s
            if dist <= max(0.05 * radius, step):
                self.clutch = False
        lead = ref_clip_norm(self.x_hand_m - np.asarray(mtm_p_m, dtype=float), cfg.max_hand_force_n / self.k)
        self.x_hand_m = np.asarray(mtm_p_m, dtype=float) + lead
        x_rel = lead + self.R @ intent.tremor_m
        v_rel = v_hand + self.R @ intent.tremor_v_m_s - np.asarray(mtm_v_m_s, dtype=float)
        force = ref_clip_norm(self.k * x_rel + self.b * v_rel, cfg.max_hand_force_n)
        return force, self.clutch, self.x_hand_m.copy()


def ref_handle_force(hand: HandleImpedance, lead: np.ndarray, intent: HandIntent, v_handle: np.ndarray,
                     dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    cfg = hand.cfg
    v = intent.velocity_m_s
    target = intent.hand_gain * np.asarray(v, dtype=float) / hand.alpha / hand.k  # the learned lead
    a = 1.0 - math.exp(-dt_s / cfg.grip_time_constant_s)
    lead = ref_clip_norm(lead + a * (target - lead), cfg.max_hand_force_n / hand.k)
    x_rel = lead + intent.tremor_m
    v_rel = v + intent.tremor_v_m_s - np.asarray(v_handle, dtype=float)
    sdn = cfg.motor_noise_fraction * hand.k * math.sqrt(sum(d * d for d in lead))  # signal-dependent noise
    return ref_clip_norm(hand.k * x_rel + hand.b * v_rel + sdn * intent.motor_noise, cfg.max_hand_force_n), lead


def _intent(rng: np.random.Generator, speed: float, tremor: float) -> HandIntent:
    v = rng.normal(size=3) * speed
    if rng.random() < 0.1:
        v[rng.integers(3)] = -0.0  # signed zeros go through the identity fast path too
    return HandIntent(t_s=0.0, v_lateral_m_s=v, v_axial_m_s=np.zeros(3), tremor_m=rng.normal(size=3) * tremor,
                      tremor_v_m_s=rng.normal(size=3) * tremor * 30, pedal=True, done=False,
                      hand_gain=1.0 + 0.1 * rng.normal(), motor_noise=rng.normal(size=3))


# ---------------------------------------------------------------- tests
def test_fk_bit_identical() -> None:
    rng = np.random.default_rng(0)
    lo = np.array([lk.q_min_rad for lk in MTM_DH])
    hi = np.array([lk.q_max_rad for lk in MTM_DH])
    offsets = np.array([lk.offset_rad for lk in MTM_DH])
    qs = [np.zeros(7), -np.zeros(7), -offsets, np.full(7, np.pi / 2), *rng.uniform(lo, hi, size=(2000, 7)),
          *rng.uniform(-10, 10, size=(500, 7))]
    for q in qs:
        assert _same(dh_forward_kinematics(q), ref_fk(q))
    with pytest.raises(ValueError):
        dh_forward_kinematics(np.zeros(6))


def test_norm_gt_is_numpy_decision() -> None:
    rng = np.random.default_rng(1)
    for _ in range(5000):
        v = rng.normal(size=3) * 10.0 ** rng.uniform(-6, 3)
        n = float(np.linalg.norm(v))
        for limit in (n, np.nextafter(n, 0.0), np.nextafter(n, 1.0), n * (1 + 1e-15), n * 0.5, n * 2.0, 0.0):
            assert _norm_gt(v.tolist(), limit) == (n > limit)
    assert not _norm_gt([math.nan, 0.0, 0.0], 1.0)
    assert _norm_gt([math.inf, 0.0, 0.0], 1.0)
    with np.errstate(over="ignore"):
        cases = [(v, limit, bool(np.linalg.norm(v) > limit))
                 for v in ([1e-310, 0.0, 0.0], [1e-150, 0.0, 0.0], [0.0, -0.0, 0.0], [1e200, 1e200, 0.0])
                 for limit in (0.0, 1e-300, 1.0, math.inf)]
        for v, limit, expected in cases:
            assert _norm_gt(v, limit) == expected


@pytest.mark.parametrize("R", [np.eye(3), ROT_Z90], ids=["identity", "rotz90"])
def test_mtm_hand_bit_identical(R: np.ndarray) -> None:
    cfg = OperatorConfig()
    rng = np.random.default_rng(2)
    fast, ref = MTMHand(cfg, 0.015, R), RefMTMHand(cfg, 0.015, R)
    p = rng.normal(size=3) * 0.1
    fast.reset(p)
    ref.reset(p)
    clutches = clipped = 0
    for i in range(3000):
        intent = _intent(rng, 2e-3 if i % 500 < 400 else 2e-4, 5e-5)
        # the MTM lags the hand, now and then by more than the force limit allows
        p = ref.x_hand_m + rng.normal(size=3) * (2e-3 if i % 7 else 2e-2)
        v = rng.normal(size=3) * 0.02
        f_ref, c_ref, x_ref = ref.step(intent, p, v, 0.005)
        act = fast.step(intent, p, v, 0.005)
        assert _same(act.force_n, f_ref) and act.clutch == c_ref and _same(act.hand_p_m, x_ref)
        assert _same(fast.x_hand_m, ref.x_hand_m) and fast.clutch == ref.clutch
        clutches += c_ref
        clipped += np.isclose(np.linalg.norm(f_ref), cfg.max_hand_force_n)
    assert clutches > 10 and clipped > 10  # both rare branches were exercised


def test_handle_force_bit_identical() -> None:
    cfg = OperatorConfig()
    rng = np.random.default_rng(3)
    hand = HandleImpedance(cfg, 500e-6)
    lead = np.zeros(3)
    clipped = 0
    for i in range(3000):
        intent = _intent(rng, 2e-4 if i % 300 < 250 else 5e-3, 5e-5)
        v_handle = rng.normal(size=3) * 2e-4
        f_ref, lead = ref_handle_force(hand, lead, intent, v_handle, 0.005)
        f = hand.force_n(intent, np.zeros(3), v_handle, 0.005)
        assert _same(f, f_ref) and _same(hand.lead_m, lead)
        clipped += np.isclose(np.linalg.norm(lead), cfg.max_hand_force_n / hand.k)
    assert clipped > 10


# ---------------------------------------------------------------- teleop and haptics
def ref_tracking_error(beta: float, R: np.ndarray, p_m0: np.ndarray, p_s0: np.ndarray, p_mtm: np.ndarray,
                       R_mtm: np.ndarray, p_sher: np.ndarray, R_sher: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R_inv = R.T.copy()
    eps = beta * (R_inv @ (p_mtm - p_m0)) - (p_sher - p_s0)
    theta = rodrigues(R_sher.T @ R_inv @ R_mtm)
    return eps, R_sher @ theta


def test_rotvec_bit_identical() -> None:
    rng = np.random.default_rng(4)
    mats = [np.eye(3), rot_from_rodrigues([np.pi, 0.0, 0.0]), 1.001 * np.eye(3)]
    for scale in (1e-14, 1e-9, 1e-4, 0.1, 1.0, 3.0, np.pi - 1e-3):
        for w in rng.normal(size=(300, 3)):
            mats.append(rot_from_rodrigues(w / np.linalg.norm(w) * scale))
    # not quite rotations (both branches), and near pi (the scipy fallback)
    mats += [rot_from_rodrigues(rng.normal(size=3)) + rng.normal(size=(3, 3)) * 1e-3 for _ in range(300)]
    mats += [rot_from_rodrigues(w / np.linalg.norm(w) * 3.1) for w in rng.normal(size=(100, 3))]
    for M in mats:
        assert _same(_rotvec(M), rodrigues(M))


@pytest.mark.parametrize("R", [np.eye(3), ROT_Z90], ids=["identity", "rotz90"])
def test_tracking_error_and_haptics_bit_identical(R: np.ndarray) -> None:
    rng = np.random.default_rng(5)
    m = TeleopMapping(0.015, R)
    p_m0, p_s0 = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.01
    m.anchor(p_m0, p_s0)
    for _ in range(2000):
        p_mtm, p_sher = p_m0 + rng.normal(size=3) * 0.01, p_s0 + rng.normal(size=3) * 1e-4
        if rng.random() < 0.1:
            p_mtm[rng.integers(3)] = p_m0[0]  # exact zeros in the differences
        R_sher = rot_from_rodrigues(rng.normal(size=3) * 0.3)
        R_mtm = R @ R_sher @ rot_from_rodrigues(rng.normal(size=3) * 10.0 ** rng.uniform(-9, -1))
        eps, theta = m.tracking_error(p_mtm, R_mtm, p_sher, R_sher)
        eps_ref, theta_ref = ref_tracking_error(0.015, R, p_m0, p_s0, p_mtm, R_mtm, p_sher, R_sher)
        # the compiled tracking error: the same formulas, rounding apart (angles to 1e-15 rad
        # absolute: a tiny rotation's vector carries the products' rounding of R_err)
        np.testing.assert_allclose(eps, eps_ref, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(theta, theta_ref, rtol=1e-12, atol=1e-15)
        e_m, th_m = m.error_in_mtm(eps, theta)
        assert _same(e_m, R @ eps / 0.015) and _same(th_m, R @ theta)
        assert _same(m.error_in_mtm(eps, theta, unscale=False)[0], R @ eps)
        v = rng.normal(size=3) * 0.01
        W = compliance_wrench(e_m, th_m, v, 50.0, 5.0, 0.2)
        assert _same(W, -np.concatenate([50.0 * e_m + 5.0 * v, 0.2 * th_m]))
        J, tau = rng.normal(size=(6, 7)), rng.normal(size=7)
        assert _same(haptic_torque(J, W, tau), J.T @ W + tau)
    _, theta_tool = m.tracking_error(p_mtm, R_mtm, p_sher, R_sher, frame="tool")
    np.testing.assert_allclose(theta_tool, rodrigues(R_sher.T @ R.T.copy() @ R_mtm), rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------- force sensor
def test_force_sensor_bit_identical() -> None:
    cfg = CooperativeConfig(force_bias_n=0.01, torque_bias_nm=1e-4)
    a, b = ForceSensor(cfg, np.random.default_rng(6)), ForceSensor(cfg, np.random.default_rng(6))
    b.resolution = [cfg.force_resolution_n, 0.0, cfg.force_resolution_n, cfg.torque_resolution_nm, 0.0, -1.0]
    rng = np.random.default_rng(7)
    for sensor in (a, b):
        for _ in range(3000):
            w = rng.normal(size=6) * 10.0 ** rng.uniform(-5, 0)
            w[rng.integers(6)] = 0.0
            state = sensor._rng.bit_generator.state
            reading = sensor.measure(w.tolist())
            sensor._rng.bit_generator.state = state  # the same noise for the reference
            raw = w + sensor.bias + sensor._rng.normal(0.0, 1.0, size=6) * sensor.noise_std
            res = sensor.resolution
            ref = np.where(res > 0, np.round(raw / np.where(res > 0, res, 1.0)) * res, raw)
            assert _same(reading, ref)
    with pytest.raises(ValueError):
        a.measure([0.0, np.inf, 0.0, 0.0, 0.0, 0.0])


def test_shared_float_helpers_match_numpy() -> None:
    from pcle_cli.control.floats import clip, floats3, rotate3

    rng = np.random.default_rng(11)
    R = rot_from_rodrigues(np.array([0.2, -0.4, 0.9]))
    for v in [rng.normal(size=3), [1, 2, 3], (0.5, -0.0, 2.0), np.arange(3, dtype=np.float32), [np.inf, 0.0, 1.0]]:
        want = np.asarray(v, dtype=float).reshape(3)
        assert floats3(v) == want.tolist() and all(type(a) is float for a in floats3(v))
        with np.errstate(invalid="ignore"):  # inf * 0 in the non-finite case, on both sides
            assert _same(rotate3(R, False, v), R @ want)
            assert _same(rotate3(np.eye(3), True, v), np.eye(3) @ want)
    # clip is np.clip with array bounds, as the QP and the monitor used it (scalar bounds keep
    # the signed zero of v instead: numpy's two paths differ there)
    for v, lo, hi in [(0.3, -1.0, 1.0), (-2.0, -1.0, 1.0), (2.0, -1.0, 1.0), (-0.0, 0.0, 1.0), (0.0, -1.0, -0.0)]:
        assert _same(clip(v, lo, hi), np.clip(np.array([v]), np.array([lo]), np.array([hi]))[0])


@pytest.mark.parametrize("writer", ["reference", "compiled"])
def test_vectorised_csv_equals_row_by_row_formatting(writer: str) -> None:
    """Both CSV writers (the whole-array Python one and the compiled one the recorder uses) give the
    bytes of ``_fmt`` applied value by value."""
    from pcle_cli.trial.csv_kernels import csv_text
    from pcle_cli.trial.recorder import TRAJ_COLUMNS, _fmt, csv_text_reference

    _csv_text = csv_text_reference if writer == "reference" else csv_text

    rng = np.random.default_rng(15)
    k = len(TRAJ_COLUMNS)
    a = rng.normal(size=(500, k)) * 10.0 ** rng.integers(-8, 8, size=(500, k))
    a[::7, 3] = np.nan
    a[:, -1] = rng.integers(0, 5, 500)
    a[:, 2] = np.round(a[:, 2])
    a[5, 5], a[6, 6], a[7, 7], a[8, 8], a[9, 9], a[10, 10] = -0.0, np.inf, 1e15, 1e16, -3.0, -np.inf
    # values repeated down their columns (written once, their text reused): whole rows, runs in
    # some columns, and repeats that differ only in the sign of zero or that are NaN
    a[100:140] = a[99]
    a[200:260, 0:4] = a[199, 0:4]
    a[300:305, 1] = -0.0
    a[305:310, 1] = 0.0
    a[310:315, 1] = np.nan
    a[315:320, 2] = 7.0
    a[320:330, 4] = [0.1, 0.1, -0.1, -0.1, 0.1, 1.0, 1.0, 2.5, 2.5, 1e15]
    expected = ",".join(TRAJ_COLUMNS) + "\n" + "".join(",".join(_fmt(v) for v in row) + "\n" for row in a)
    assert _csv_text(TRAJ_COLUMNS, a) == expected
    for part in (a[:1], a[:2], a[99:101], np.full((3, k), np.nan), np.zeros((4, k))):
        assert _csv_text(TRAJ_COLUMNS, part) == ",".join(TRAJ_COLUMNS) + "\n" + "".join(
            ",".join(_fmt(v) for v in row) + "\n" for row in part)
    assert _csv_text(TRAJ_COLUMNS, np.asfortranarray(a)) == expected  # any memory layout
    assert _csv_text(TRAJ_COLUMNS, np.zeros((0, k))) == ",".join(TRAJ_COLUMNS) + "\n"


def _ref_height_slope(s: RetinaSurface, x: float, y: float) -> tuple[float, float, float]:
    """The previous one-point height and slope (fresh arrays, no buffers)."""
    if s.shape == "plane":
        base, bx, by = -s.radius_m, 0.0, 0.0
    else:
        s2 = s.radius_m * s.radius_m - x * x - y * y
        if s2 > 0.0:
            sq = math.sqrt(s2)
            base, bx, by = -sq, x / sq, y / sq
        else:
            base, bx, by = 0.0, 0.0, 0.0
    arg = s._kx * x + s._ky * y + s._phi
    sn = np.sin(arg) * s._coef
    return (base + float(np.cos(arg) @ s._coef), bx - float(sn @ s._kx), by - float(sn @ s._ky))


def _close_hs(got: tuple[float, float, float], want: tuple[float, float, float]) -> bool:
    """Height to 1e-17 m and slope to 1e-15 (the compiled mode sums against numpy's dot products)."""
    return abs(got[0] - want[0]) <= 1e-17 and abs(got[1] - want[1]) <= 1e-15 and abs(got[2] - want[2]) <= 1e-15


@pytest.mark.parametrize("shape", ["sphere", "plane"])
def test_ray_query_fast_path_matches_the_sampled_path(shape: str) -> None:
    """The compiled height and slope = the numpy formulas to rounding; signed_ray_distance (compiled,
    one bracket) = the general sampled path (ray_distance / from below) to 1e-12 m, misses alike."""
    s = RetinaSurface(0.011, 40e-6, 0.8e-3, np.random.default_rng(1), shape=shape)
    rng = np.random.default_rng(2)
    compiled = 0
    for i in range(1500):
        xy = rng.normal(0.0, 2e-3, 2)
        x, y = float(xy[0]), float(xy[1])
        hs = s._height_slope_scalar(x, y)
        assert _close_hs(hs, _ref_height_slope(s, x, y))
        assert s._height_slope_scalar(x, y) == hs  # the memo
        assert abs(s._height_scalar(x, y) - s.height(x, y)) <= 1e-17
        assert s._height_scalar(x, y) == hs[0]  # height alone = the height of height-and-slope
        for zx, zy in ((0.0, y), (-0.0, y), (x, -0.0)):  # signed zeros are never served from the memo
            got = s._height_slope_scalar(zx, zy)
            want = _ref_height_slope(s, zx, zy)
            assert _close_hs(got, want) and math.copysign(1.0, got[1]) == math.copysign(1.0, want[1])
        z = float(s.height(x, y)) + float(rng.normal(0.0, 1e-3))
        o = np.array([x, y, z])
        if i % 3 == 0:
            d = np.array([0.0, 0.0, -1.0])
        elif i % 3 == 1:
            d = np.array([rng.normal(0.0, 1e-4), rng.normal(0.0, 1e-4), -1.0])
        else:
            d = rng.normal(0.0, 1.0, 3)
        got = s.signed_ray_distance(o, d)
        compiled += tk.signed_ray(s._modes, s._params, x, y, z, *d.tolist()) == got
        if s.signed_height(o) > 0.0:
            want = s.ray_distance(o, d)
        else:
            want = -s.ray_distance_from_below(o, -d)
        if math.isinf(want):
            assert got == want, (i, got, want)
        else:
            assert abs(got - want) <= 1e-12 and math.copysign(1.0, got) == math.copysign(1.0, want), (i, got, want)
    assert compiled > 900  # the vertical and near-vertical rays take the kernel
