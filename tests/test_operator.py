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


def blur_px(d_um: float) -> float:
    """Synthetic defocus: Gaussian blur sigma [px] growing with the distance from 690 um.

    With the texture below, the operator's default percept (normalised blur) falls off about as
    on the simulation's imager's frames (-0.6 at 600 um, -0.8 at 800 um, -2 at 900 um from the
    peak; the simulated imager's: -0.9, -1.3, -3.2).
    """
    return 0.3 + abs(d_um - 690.0) / 150.0


def brightness(d_um: float) -> float:
    """Synthetic mean intensity: dark far away, near saturation in contact."""
    return float(np.clip(0.95 * np.exp(-max(d_um, 0.0) / 1200.0), 0.0, 1.0))


def _texture() -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    # cells of a few px on the 181 px output grid of the simulated imager
    tex = gaussian_filter(np.random.default_rng(42).random((181, 181)), 1.0, mode="wrap")
    return 0.5 + (tex - tex.mean()) / tex.std() * 0.15


_TEXTURE = _texture()
_BANK: dict[int, np.ndarray] = {}


def textured_frame(d_um: float) -> np.ndarray:
    """A real image: a fixed tissue texture blurred by the synthetic defocus, at the synthetic brightness."""
    from scipy.ndimage import gaussian_filter

    key = int(round(d_um / 10.0))
    if key not in _BANK:
        img = gaussian_filter(_TEXTURE, blur_px(key * 10.0), mode="wrap")
        _BANK[key] = (img / img.mean() * brightness(key * 10.0)).astype(np.float32)
    return _BANK[key]


def practice(lo_um: float = 0.0, hi_um: float = 2500.0, n: int = 26) -> list[np.ndarray]:
    return [textured_frame(d) for d in np.linspace(lo_um, hi_um, n)]


def simulate(cfg: OperatorConfig, path: TaskPath, d0_um: float, duration_s: float, seed: int = 0, tremor: bool = True,
             xy0=None, frame_of=None):
    """An ideal kinematic probe that integrates the operator's intended velocity (familiarised first)."""
    frame_of = textured_frame if frame_of is None else frame_of
    op = Operator(cfg, path, np.random.default_rng(seed))
    op.familiarise([frame_of(d) for d in np.linspace(*cfg.practice_clearances_um, cfg.practice_frames_n)])
    z = d0_um * 1e-6
    xy = (path.start_xy_m if xy0 is None else np.asarray(xy0, dtype=float)).copy()
    frame, frame_t = None, -1.0
    log = []
    for k in range(int(round(duration_s / DT_S))):
        t = k * DT_S
        trem = op.tremor.displacement_m(t) if tremor else np.zeros(3)
        d_um = (z + trem[2]) * 1e6
        if k == 0 or (k * FRAME_HZ) // 200 != ((k - 1) * FRAME_HZ) // 200:
            frame = frame_of(d_um)
            frame_t = t
        it = op.step(t, frame, frame_t, float("nan"), np.r_[xy, z])  # the operator never reads the CR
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
    cfg = OperatorConfig(reaction_delay_s=0.1, weber_fraction=0.1, position_noise_um=20.0)
    per = Perception(cfg, np.random.default_rng(1))
    frame = textured_frame(690.0)
    true = per.vision.log_percept(frame)
    seen = []
    for k in range(1200):
        t = k * DT_S
        per.see(t, frame, frame_t_s=float(k // 3), frame_cr=0.5, tip_p_m=np.array([t * 1e-3, 0.0, 0.0]))
        p = per.percept(t)
        if k < 20:
            assert p is None
        else:
            assert p.t_s == pytest.approx(t - 0.1)
            seen.append(p)
    sharp = np.array([p.sharpness for p in seen])
    looks = np.unique(sharp)  # one look per visual_integration_s, held in between
    assert 50 <= len(looks) <= 60
    assert abs(looks.mean() - true) < 0.04 and 0.07 < looks.std() < 0.13
    assert abs(np.mean([p.brightness for p in seen]) - frame[::8, ::8].mean()) < 0.02
    err_um = np.array([(p.tip_xy_m[0] - p.t_s * 1e-3) * 1e6 for p in seen])
    assert 1.0 < err_um.std() < 60.0
    # No image: nothing to perceive.
    per.see(6.5, None, 0.0, float("nan"), np.zeros(3))
    assert per.percept(6.7).has_image is False


def test_looks_at_one_frame_are_the_looks_one_by_one() -> None:
    """Familiarisation's batched looks give look()'s values bit for bit, across a refill of the draws,
    and leave the draws where n looks leave them (fails if a look's draws or their order change)."""
    cfg = OperatorConfig(weber_fraction=0.1, brightness_noise=0.02)
    a, b = Perception(cfg, np.random.default_rng(4)), Perception(cfg, np.random.default_rng(4))

    def one_look(p: Perception, frame: np.ndarray) -> tuple[float, float]:  # a look, as the model defines it
        sharp = p.vision.log_percept(frame) + cfg.weber_fraction * p._normal.next()
        bright = p._brightness(frame) + cfg.brightness_noise * p._normal.next()
        p._normal._ensure(2)
        return float(sharp), float(min(max(bright, 0.0), 1.0))

    for frame, n in ((textured_frame(690.0), 5), (textured_frame(1200.0), 700), (textured_frame(0.0), 3)):
        one_by_one = [one_look(a, frame) for _ in range(n)]
        assert b.looks(frame, n) == one_by_one
        assert a.look(frame) == b.look(frame)
    assert a._normal.next() == b._normal.next()
    assert b.looks(textured_frame(690.0), 0) == []


def test_pursuit_goes_round_and_reports_done() -> None:
    cfg = OperatorConfig(tremor_um=0.0, drift_um=0.0)
    path = TaskPath.triangle(np.zeros(2), 1.5e-3)
    op, log = simulate(cfg, path, d0_um=690.0, duration_s=60.0, tremor=False)
    t_done = log[-1][0]
    assert log[-1][3].done
    expected = path.length_m / (cfg.speed_mm_s * 1e-3)
    # slower than the nominal speed while the image looks less than "sharp enough" to it
    assert 0.9 * expected < t_done < 2.0 * expected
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
    op.sharp_poor, op.sharp_good = -3.0, -2.5
    assert op.speed_factor(0.0, -2.0) == 1.0
    assert op.speed_factor(0.0, -3.5) == 0.0
    assert op.speed_factor(1.9, -3.5) == 0.0
    assert op.speed_factor(2.1, -3.5) == pytest.approx(0.3)
    assert 0.0 < op.speed_factor(2.2, -2.75) < 1.0


def test_patience_also_ends_a_crawl_just_above_poor() -> None:
    """Sharpness stuck just above the poor level gives a near-zero speed: patience must end it too.

    (A registration scan over a low-contrast patch of tissue crawled at under 1 % of the speed
    for two minutes before this rule counted such a crawl.)
    """
    cfg = OperatorConfig(patience_s=2.0, patience_fraction=0.3)
    op = Operator(cfg, TaskPath.triangle(np.zeros(2), 3e-3), np.random.default_rng(0))
    op.sharp_poor, op.sharp_good = -3.0, -2.5  # levels in log visible contrast
    assert op.speed_factor(0.0, -2.98) < 0.01
    assert op.speed_factor(1.9, -2.98) < 0.01
    assert op.speed_factor(2.1, -2.98) == pytest.approx(0.3)
    assert op.speed_factor(2.2, -2.70) > 0.3  # a better image: its own, faster pace
    assert op.speed_factor(2.3, -2.98) < 0.01  # the crawl starts again, and so does the patience


def test_axial_from_far_advances_then_hovers_at_peak() -> None:
    cfg = OperatorConfig()
    path = TaskPath.triangle(np.zeros(2), 3e-3)
    _, log = simulate(cfg, path, d0_um=2500.0, duration_s=30.0, tremor=False)
    d = np.array([row[1] for row in log])
    modes = [row[3].axial_mode for row in log[60:400]]
    assert "advance" in modes
    assert d[400] < d[0] - 200
    tail = d[-1600:]  # the last 8 s
    # Hovers where the image looks "sharp enough" to it: with Weber-fraction noise on a
    # perceptual measure that is a band of about +-150 um about the peak, not the peak itself.
    assert abs(tail.mean() - 690.0) < 150.0
    assert tail.std() < 80.0
    assert d.min() > 400.0  # never near contact


def test_axial_from_contact_retracts_then_hovers() -> None:
    cfg = OperatorConfig()
    path = TaskPath.triangle(np.zeros(2), 3e-3)
    _, log = simulate(cfg, path, d0_um=0.0, duration_s=25.0, tremor=False)
    d = np.array([row[1] for row in log])
    assert log[60][3].axial_mode == "retract"
    assert log[60][3].v_axial_m_s[2] > 0
    tail = d[-1600:]
    assert abs(tail.mean() - 690.0) < 150.0 and tail.std() < 80.0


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


def test_familiarised_operator_handles_a_dim_imager() -> None:
    """With an imager whose in-focus frame is dim (mean ~0.07), familiarisation keeps focus."""
    d_tab = np.array([0, 50, 300, 510, 690, 900, 1160, 2340, 2500.0])
    b_tab = np.array([0.25, 0.196, 0.146, 0.097, 0.069, 0.047, 0.031, 0.009, 0.008])

    def dim(d_um: float) -> np.ndarray:
        f = textured_frame(d_um)
        return (f / f.mean() * np.interp(d_um, d_tab, b_tab)).astype(np.float32)

    op, log = simulate(OperatorConfig(), TaskPath.triangle(np.zeros(2), 3e-3), d0_um=0.0, duration_s=25.0,
                       tremor=False, frame_of=dim)
    assert 0.04 < op.focus_brightness < 0.12  # learned from its looks, not the 0.5 prior
    tail = np.array([row[1] for row in log[-1600:]])
    assert abs(tail.mean() - 690.0) < 170.0 and tail.std() < 80.0


def test_percept_takes_the_displayed_frame_never_the_cr() -> None:
    """Same frames, wildly different CR values handed in: the operator's every intent is identical."""
    cfg = OperatorConfig()
    runs = []
    for cr in (float("nan"), 0.0, 0.99):
        op = Operator(cfg, TaskPath.triangle(np.zeros(2), 3e-3), np.random.default_rng(5))
        op.familiarise(practice())
        out = []
        for k in range(600):
            t = k * DT_S
            d = 900.0 - 0.2 * k
            it = op.step(t, textured_frame(d), float(k // 3) / 60.0, cr, np.array([0.0, 0.0, d * 1e-6]))
            out.append(np.r_[it.v_lateral_m_s, it.v_axial_m_s])
        runs.append(np.array(out))
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])
    # ...while the image does matter: a blurrier sequence gives other intents.
    op = Operator(cfg, TaskPath.triangle(np.zeros(2), 3e-3), np.random.default_rng(5))
    op.familiarise(practice())
    other = [op.step(k * DT_S, textured_frame(2000.0), float(k // 3) / 60.0, 0.5, np.zeros(3)).v_axial_m_s
             for k in range(600)]
    assert not np.array_equal(np.array(other), runs[0][:, 3:])


def test_sharpness_levels_are_learned_from_own_noisy_looks() -> None:
    frames = practice()
    levels = []
    for seed in range(4):
        op = Operator(OperatorConfig(), TaskPath.triangle(np.zeros(2), 3e-3), np.random.default_rng(seed))
        op.familiarise(frames)
        levels.append(op.sharp_good)
        assert op.sharp_good - op.sharp_poor == pytest.approx(2 * 0.15)
    assert len(set(levels)) == 4  # each operator's own noise sets its standard
    true_best = max(Operator(OperatorConfig(), TaskPath.triangle(np.zeros(2), 3e-3),
                             np.random.default_rng(0)).perception.vision.log_percept(f) for f in frames)
    assert all(abs(g + 2 * 0.15 - true_best) < 0.5 for g in levels)


def test_no_dimensionless_operator_level_is_a_controller_threshold() -> None:
    from pcle_cli.profile import load_profile

    prof = load_profile("default")
    thresholds = {prof.focus.thresholds.t1, prof.focus.thresholds.t2}
    units = ("_mm_s", "_mm", "_um", "_s", "_hz", "_n", "_n_per_m", "_n_s_per_m", "_deg")
    dimensionless = {k: v for k, v in OperatorConfig().model_dump().items()
                     if not k.endswith(units) or k.endswith("_jnd_n")}
    assert {"weber_fraction", "good_jnd_n", "poor_jnd_n", "dark_ratio", "brightness_focus"} <= set(dimensionless)
    for name, value in dimensionless.items():
        for v in (value if isinstance(value, tuple) else (value,)):
            if isinstance(v, float):
                assert all(abs(v - t) > 1e-9 for t in thresholds), (name, v)
    assert not hasattr(OperatorConfig(), "sharp_good") and not hasattr(OperatorConfig(), "perception_noise")


def test_operator_package_imports_no_controller_metric() -> None:
    """operator/ shares no code with the image pipeline's CR or the auto-focus (DESIGN §2)."""
    import ast
    from pathlib import Path

    import pcle_cli.operator as pkg

    banned = ("pcle_cli.focus",)
    for path in Path(pkg.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            for n in names:
                assert not n.startswith(banned), f"{path.name} imports {n}"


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
    """The perception kernel gives the straightforward update (to rounding), draw for draw."""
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
        seen = per._slot_percept(int((per._ring[0] + per._ring[1] - 1) % per._ring_t.shape[0])).tip_xy_m
        # The kernel's exponential is libm's, numpy's may differ in the last bit: rounding only.
        np.testing.assert_allclose(seen, tip[:2] + err, rtol=0, atol=1e-15 * (abs(tip).max() + sd))


def test_motor_noise_and_gain_error_act_where_the_hand_acts() -> None:
    """One parameter set: the MTM hand's velocity and the handle force carry the same
    signal-dependent noise fraction and gain error; the device then scales them."""
    from dataclasses import replace

    cfg = OperatorConfig(motor_noise_fraction=0.1, hand_gain_error=0.2)
    v = np.array([2e-4, 0.0, 0.0])
    noise = np.array([0.0, 1.0, 0.0])
    it = replace(_intent(v), hand_gain=1.2, motor_noise=noise)
    beta = 0.015
    act = MTMHand(cfg, beta).step(it, np.zeros(3), np.zeros(3), DT_S)
    v_hand = act.hand_p_m / DT_S
    assert v_hand[0] == pytest.approx(1.2 * v[0] / beta)            # the learned gain, not the exact inverse
    assert v_hand[1] == pytest.approx(0.1 * 1.2 * v[0] / beta)      # noise grows with the command
    assert MTMHand(cfg, beta).step(replace(_intent(np.zeros(3)), motor_noise=noise), np.zeros(3), np.zeros(3),
                                   DT_S).hand_p_m == pytest.approx(np.zeros(3))  # no command, no SDN
    alpha = 500e-6
    hand = HandleImpedance(cfg, alpha)
    for _ in range(3000):
        f = hand.force_n(it, np.zeros(3), np.zeros(3), DT_S)
    assert f[0] == pytest.approx(1.2 * v[0] / alpha + cfg.hand_damping_n_s_per_m * v[0], rel=1e-6)  # still handle
    assert f[1] == pytest.approx(0.1 * 1.2 * v[0] / alpha, rel=1e-3)


def test_gain_error_adapts_and_noise_is_seeded() -> None:
    cfg = OperatorConfig(hand_gain_error=0.2, gain_adaptation_tau_s=10.0)
    a = Operator(cfg, TaskPath.triangle(np.zeros(2), 3e-3), np.random.default_rng(3))
    b = Operator(cfg, TaskPath.triangle(np.zeros(2), 3e-3), np.random.default_rng(3))
    first, later = a.act(0.0, None), a.act(20.0, None)
    assert first.hand_gain == pytest.approx(1.2) and later.hand_gain == pytest.approx(1 + 0.2 * np.exp(-2))
    b.act(0.0, None)
    np.testing.assert_array_equal(b.act(20.0, None).motor_noise, later.motor_noise)
    ns = np.array([a.motor.sample(20.0 + 0.05 * k) for k in range(4000)])
    assert 0.8 < ns.std() < 1.2
