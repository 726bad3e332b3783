"""The simulated operator: delay line, perception, pursuit, focus keeping, hands, population."""

from __future__ import annotations

import numpy as np
import pytest

from pcle_cli.operator.hand import HandleImpedance, ManualHand, MTMHand
from pcle_cli.operator.model import HandIntent, Operator
from pcle_cli.operator.path import TaskPath
from pcle_cli.operator.perception import DelayLine, Perception
from pcle_cli.operator.population import draw_users
from pcle_cli.profile import OperatorConfig

DT_S = 1.0 / 200.0
FRAME_HZ = 60


def sharpness(d_um: float) -> float:
    """Synthetic CR against distance: peak 0.61 at 690 um, 0.45 at ~510 um (DESIGN §4)."""
    return 0.05 + 0.56 * np.exp(-(((d_um - 690.0) / 300.0) ** 2))


def brightness(d_um: float) -> float:
    """Synthetic mean intensity: dark far away, near saturation in contact."""
    return float(np.clip(0.95 * np.exp(-max(d_um, 0.0) / 1200.0), 0.0, 1.0))


def simulate(cfg: OperatorConfig, path: TaskPath, d0_um: float, duration_s: float, seed: int = 0, tremor: bool = True, xy0=None):
    """An ideal kinematic probe that integrates the operator's intended velocity."""
    op = Operator(cfg, path, np.random.default_rng(seed))
    z = d0_um * 1e-6
    xy = (path.start_xy_m if xy0 is None else np.asarray(xy0, dtype=float)).copy()
    frame, frame_t, frame_cr = None, -1.0, 0.0
    log = []
    for k in range(int(round(duration_s / DT_S))):
        t = k * DT_S
        trem = op.tremor.displacement_m(t) if tremor else np.zeros(3)
        d_um = (z + trem[2]) * 1e6
        if k == 0 or (k * FRAME_HZ) // 200 != ((k - 1) * FRAME_HZ) // 200:
            frame = np.full((8, 8), brightness(d_um), np.float32)
            frame_t, frame_cr = t, sharpness(d_um)
        it = op.step(t, frame, frame_t, frame_cr, np.r_[xy, z])
        z += it.v_axial_m_s[2] * DT_S
        xy = xy + it.v_lateral_m_s[:2] * DT_S
        log.append((t, d_um, xy.copy(), it))
        if it.done:
            break
    return op, log


def test_delay_line_returns_value_from_t_minus_delay() -> None:
    line: DelayLine[float] = DelayLine(0.2)
    for k in range(200):
        t = k * DT_S
        line.push(t, t)
        got = line.at(t)
        if t < 0.2 - 1e-9:
            assert got is None
        else:
            assert got == pytest.approx(t - 0.2, abs=1e-9)
    assert len(line) <= 0.2 / DT_S + 2
    with pytest.raises(ValueError):
        line.push(0.0, 0.0)


def test_perception_is_delayed_and_noisy() -> None:
    cfg = OperatorConfig(reaction_delay_s=0.1, perception_noise=0.02, position_noise_um=20.0)
    per = Perception(cfg, np.random.default_rng(1))
    frame = np.full((16, 16), 0.4, np.float32)
    seen = []
    for k in range(400):
        t = k * DT_S
        per.see(t, frame, frame_t_s=float(k // 3), frame_cr=0.5, tip_p_m=np.array([t * 1e-3, 0.0, 0.0]))
        p = per.percept(t)
        if k < 20:
            assert p is None
        else:
            assert p.t_s == pytest.approx(t - 0.1)
            seen.append(p)
    sharp = np.array([p.sharpness for p in seen])
    assert abs(sharp.mean() - 0.5) < 0.01 and 0.01 < sharp.std() < 0.03
    assert abs(np.mean([p.brightness for p in seen]) - 0.4) < 0.01
    err_um = np.array([(p.tip_xy_m[0] - p.t_s * 1e-3) * 1e6 for p in seen])
    assert 1.0 < err_um.std() < 60.0
    # No image: nothing to perceive.
    per.see(2.5, None, 0.0, float("nan"), np.zeros(3))
    assert per.percept(2.7).has_image is False


def test_pursuit_goes_round_and_reports_done() -> None:
    cfg = OperatorConfig(tremor_um=0.0, drift_um=0.0)
    path = TaskPath.triangle(np.zeros(2), 1.5e-3)
    op, log = simulate(cfg, path, d0_um=690.0, duration_s=60.0, tremor=False)
    t_done = log[-1][0]
    assert log[-1][3].done
    expected = path.length_m / (cfg.speed_mm_s * 1e-3)
    assert 0.9 * expected < t_done < 1.35 * expected
    xy = np.array([row[2] for row in log])
    # It visits every vertex and stays close to the path.
    for v in path.vertices:
        assert np.min(np.linalg.norm(xy - v, axis=1)) < 1.5e-4
    dist = [path.closest(p)[2] for p in xy[::20]]
    assert max(dist) < 1.5e-4
    # After done the operator stops and releases the pedal.
    last = op.act(t_done + DT_S, op.perception.percept(t_done))
    assert last.done and not last.pedal and np.allclose(last.velocity_m_s, 0.0)


def test_pursuit_approaches_start_first() -> None:
    cfg = OperatorConfig(tremor_um=0.0, drift_um=0.0)
    path = TaskPath.triangle(np.zeros(2), 1.0e-3)
    _, log = simulate(cfg, path, d0_um=690.0, duration_s=40.0, tremor=False, xy0=np.zeros(2))
    phases = [row[3].phase for row in log]
    assert phases.index("approach") < phases.index("track")
    assert log[-1][3].done


def test_waits_when_image_poor_but_not_forever() -> None:
    cfg = OperatorConfig(patience_s=2.0, patience_fraction=0.3)
    path = TaskPath.triangle(np.zeros(2), 3e-3)
    op = Operator(cfg, path, np.random.default_rng(0))
    assert op.speed_factor(0.0, 0.6) == 1.0
    assert op.speed_factor(0.0, 0.1) == 0.0
    assert op.speed_factor(1.9, 0.1) == 0.0
    assert op.speed_factor(2.1, 0.1) == pytest.approx(0.3)
    assert 0.0 < op.speed_factor(2.2, 0.35) < 1.0


def test_patience_also_ends_a_crawl_just_above_poor() -> None:
    """Sharpness stuck just above sharp_poor gives a near-zero speed: patience must end it too.

    (A registration scan over a low-contrast patch of tissue crawled at under 1 % of the speed
    for two minutes before this rule counted such a crawl.)
    """
    cfg = OperatorConfig(patience_s=2.0, patience_fraction=0.3, sharp_poor=0.25, sharp_good=0.47)
    op = Operator(cfg, TaskPath.triangle(np.zeros(2), 3e-3), np.random.default_rng(0))
    assert op.speed_factor(0.0, 0.26) < 0.01
    assert op.speed_factor(1.9, 0.26) < 0.01
    assert op.speed_factor(2.1, 0.26) == pytest.approx(0.3)
    assert op.speed_factor(2.2, 0.40) > 0.3  # a better image: its own, faster pace
    assert op.speed_factor(2.3, 0.26) < 0.01  # the crawl starts again, and so does the patience


def test_axial_from_far_advances_then_hovers_at_peak() -> None:
    cfg = OperatorConfig()
    path = TaskPath.triangle(np.zeros(2), 3e-3)
    _, log = simulate(cfg, path, d0_um=2500.0, duration_s=30.0, tremor=False)
    d = np.array([row[1] for row in log])
    modes = [row[3].axial_mode for row in log[60:400]]
    assert "advance" in modes
    assert d[400] < d[0] - 200
    tail = d[-1600:]  # the last 8 s
    assert abs(tail.mean() - 690.0) < 60.0
    assert tail.std() < 60.0
    assert d.min() > 400.0  # never near contact


def test_axial_from_contact_retracts_then_hovers() -> None:
    cfg = OperatorConfig()
    path = TaskPath.triangle(np.zeros(2), 3e-3)
    _, log = simulate(cfg, path, d0_um=0.0, duration_s=25.0, tremor=False)
    d = np.array([row[1] for row in log])
    assert log[60][3].axial_mode == "retract"
    assert log[60][3].v_axial_m_s[2] > 0
    tail = d[-1600:]
    assert abs(tail.mean() - 690.0) < 60.0 and tail.std() < 60.0


def test_axial_with_tremor_stays_mostly_in_range() -> None:
    cfg = OperatorConfig()
    path = TaskPath.triangle(np.zeros(2), 3e-3)
    op, log = simulate(cfg, path, d0_um=690.0, duration_s=25.0, tremor=True, seed=2)
    d = np.array([row[1] for row in log[1000:]])
    trem_z = np.array([op.tremor.displacement_m(row[0])[2] for row in log[1000:]]) * 1e6
    # Hovering error is of the size of the tremor, not runaway.
    assert abs(d.mean() - 690.0) < 120.0
    assert d.std() < 2.5 * trem_z.std() + 40.0


def _intent(v, trem=(0.0, 0.0, 0.0), trem_v=(0.0, 0.0, 0.0)) -> HandIntent:
    z = np.zeros(3)
    return HandIntent(0.0, np.asarray(v, float), z, np.asarray(trem, float), np.asarray(trem_v, float), True, False)


def test_handle_impedance_steady_state_under_admittance() -> None:
    cfg = OperatorConfig(max_hand_force_n=3.0)
    alpha = 500e-6  # m/s per N
    hand = HandleImpedance(cfg, alpha)
    v = np.array([2e-4, -1e-4, 0.0])
    f_ss, lead_ss = hand.steady_state(v)
    assert np.allclose(f_ss, v / alpha)
    assert np.allclose(lead_ss, v / (alpha * cfg.hand_stiffness_n_per_m))
    x, xd = np.zeros(3), np.zeros(3)
    for _ in range(2000):  # admittance robot: handle moves at alpha F
        f = hand.force_n(_intent(v), x, xd, DT_S)
        xd = alpha * f
        x = x + xd * DT_S
    assert np.allclose(xd, v, rtol=1e-3)
    assert np.allclose(f, v / alpha, rtol=1e-3)
    assert np.allclose(hand.lead_m, lead_ss, rtol=1e-3)
    # Force limit: a velocity needing more than max_hand_force_n is capped.
    slow = HandleImpedance(cfg, 10e-6)
    for _ in range(500):
        f = slow.force_n(_intent([2e-4, 0, 0]), np.zeros(3), np.zeros(3), DT_S)
    assert np.linalg.norm(f) == pytest.approx(3.0)
    # Tremor against a still handle becomes K x + B v.
    still = HandleImpedance(cfg, alpha)
    f = still.force_n(_intent([0, 0, 0], trem=(1e-4, 0, 0), trem_v=(0, 1e-3, 0)), np.zeros(3), np.zeros(3), DT_S)
    assert f == pytest.approx([cfg.hand_stiffness_n_per_m * 1e-4, cfg.hand_damping_n_s_per_m * 1e-3, 0.0])


def test_manual_hand_is_intent_plus_tremor() -> None:
    hand = ManualHand(OperatorConfig(), np.array([0.0, 0.0, 0.01]))
    p, R = hand.step(_intent([1e-3, 0, 0], trem=(0, 5e-5, 0)), 0.1)
    assert p == pytest.approx([1e-4, 5e-5, 0.01])
    assert np.allclose(R, np.eye(3))


def test_mtm_hand_scales_and_clutches() -> None:
    cfg = OperatorConfig(mtm_workspace_radius_mm=20.0)
    beta = 0.015
    hand = MTMHand(cfg, beta)
    hand.reset(np.zeros(3))
    x, clutches = np.zeros(3), 0
    v = np.array([2e-4, 0.0, 0.0])
    was = False
    for _ in range(4000):  # 20 s; a light MTM that follows the hand force
        act = hand.step(_intent(v), x, np.zeros(3), DT_S)
        x = x + act.force_n / cfg.hand_stiffness_n_per_m * 0.5
        clutches += int(act.clutch and not was)
        was = act.clutch
    # Hand motion per unit probe motion is 1 / beta; 20 s at 0.2 mm/s = 4 mm probe = 267 mm hand.
    assert clutches >= 10
    assert np.linalg.norm(hand.x_hand_m - hand.centre_m) <= 20e-3 + 1e-9
    moving = MTMHand(cfg, beta)
    moving.reset(np.zeros(3))
    act = moving.step(_intent(v), np.zeros(3), np.zeros(3), DT_S)
    assert act.force_n[0] > 0 and not act.clutch
    assert act.hand_p_m[0] == pytest.approx(v[0] / beta * DT_S)


def test_population_deterministic_and_spread() -> None:
    cfg = OperatorConfig()
    a = draw_users(cfg, 14, seed=11)
    b = draw_users(cfg, 14, seed=11)
    c = draw_users(cfg, 14, seed=12)
    assert a == b and a != c
    assert draw_users(cfg, 3, seed=11) == a[:3]
    speeds = np.array([u.speed_mm_s for u in a])
    assert len(set(speeds)) == 14 and 0.1 < speeds.mean() < 0.3
    delays = np.array([u.reaction_delay_s for u in draw_users(cfg, 200, seed=1)])
    assert abs(delays.mean() - 0.2) < 0.01 and 0.015 < delays.std() < 0.035
    assert all(u.tremor_band_hz == cfg.tremor_band_hz for u in a)


def test_familiarised_operator_handles_a_dim_imager(monkeypatch) -> None:
    """With an imager whose in-focus frame is dim (mean ~0.07), familiarisation keeps focus."""
    d_tab = np.array([0, 50, 300, 510, 690, 900, 1160, 2340, 2500.0])
    b_tab = np.array([0.25, 0.196, 0.146, 0.097, 0.069, 0.047, 0.031, 0.009, 0.008])
    c_tab = np.array([0.05, 0.109, 0.124, 0.257, 0.536, 0.224, 0.109, 0.05, 0.05])
    monkeypatch.setitem(globals(), "brightness", lambda d: float(np.interp(d, d_tab, b_tab)))
    monkeypatch.setitem(globals(), "sharpness", lambda d: float(np.interp(d, d_tab, c_tab)))
    orig = Operator.__init__

    def init(self, *a, **k):
        orig(self, *a, **k)
        self.familiarise(np.full((64, 64), 0.069, np.float32))
        assert self.focus_brightness == pytest.approx(0.069, abs=1e-6)

    monkeypatch.setattr(Operator, "__init__", init)
    _, log = simulate(OperatorConfig(), TaskPath.triangle(np.zeros(2), 3e-3), d0_um=0.0, duration_s=25.0, tremor=False)
    tail = np.array([row[1] for row in log[-1600:]])
    assert abs(tail.mean() - 690.0) < 60.0 and tail.std() < 60.0


def test_normal_draws_are_the_generators_sequence() -> None:
    from pcle_cli.operator.perception import NormalDraws

    one_by_one = np.random.default_rng(3)
    draws = NormalDraws(np.random.default_rng(3), block=7)
    for _ in range(50):
        assert draws.next() == one_by_one.standard_normal()
    pair = one_by_one.standard_normal(2).tolist()
    assert [draws.next(), draws.next()] == pair


def test_brightness_is_bitwise_the_mean_of_the_central_field() -> None:
    from pcle_cli.operator.perception import BRIGHTNESS_FIELD, BRIGHTNESS_STRIDE

    per = Perception(OperatorConfig(), np.random.default_rng(0))
    rng = np.random.default_rng(4)
    for shape in [(181, 181), (100, 37), (8, 8), (181, 181, 3)]:
        for dtype in (np.float32, np.float64, np.uint8):
            frame = (rng.random(shape) * (255 if dtype == np.uint8 else 1)).astype(dtype)
            for f in (frame, np.asfortranarray(frame), frame[::-1]):
                sub = f[::BRIGHTNESS_STRIDE, ::BRIGHTNESS_STRIDE]
                h, w = sub.shape[:2]
                yy, xx = np.ogrid[:h, :w]
                r = BRIGHTNESS_FIELD * min(h, w)
                expected = float(np.mean(sub[(yy - (h - 1) / 2) ** 2 + (xx - (w - 1) / 2) ** 2 <= r * r]))
                assert per.brightness_of(f) == expected


def test_position_error_is_the_exact_ornstein_uhlenbeck_update() -> None:
    """Cached decay factors and float arithmetic give exactly the straightforward update."""
    from pcle_cli.operator.perception import POSITION_NOISE_TAU_S

    cfg = OperatorConfig(position_noise_um=20.0)
    per = Perception(cfg, np.random.default_rng(9))
    rng = np.random.default_rng(9)
    sd = cfg.position_noise_um * 1e-6
    err = sd * rng.standard_normal(2)
    times = [k / 200 for k in range(600)] + [3.01, 3.0105, 3.5]
    tip = np.array([1e-3, -2e-3, 5e-3])
    for i, t in enumerate(times):
        per.see(t, None, 0.0, 0.0, tip)
        if i:
            a = float(np.exp(-(t - times[i - 1]) / POSITION_NOISE_TAU_S))
            err = a * err + sd * np.sqrt(1 - a * a) * rng.standard_normal(2)
        assert per._line._buf[-1][1].tip_xy_m.tobytes() == (tip[:2] + err).tobytes()
