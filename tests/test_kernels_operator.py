"""The operator's kernels against the formulas they replace (vision, tremor, path tracking, coverage)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from pcle_cli.operator.model import HandIntent, MotorNoise, _intent
from pcle_cli.operator.path import TaskPath
from pcle_cli.operator.tremor import PREFETCH_SAMPLES, Tremor, _tremor_clock, _tremor_samples
from pcle_cli.operator.vision import LUMINANCE_FLOOR, NormalisedBlur, VisibleContrast
from pcle_cli.profile import OperatorConfig

FIELD_DEG = 14.0


def _reference_power(model: NormalisedBlur | VisibleContrast, image: np.ndarray) -> np.ndarray:
    """The weighted power as numpy wrote it before the kernels (crop, mean, contrast, window, rfft2)."""
    img = np.asarray(image, dtype=np.float64)
    model.weighted_power(image)  # (prepares the tables for this shape)
    h, w = model._shape
    top, left = (img.shape[0] - h) // 2, (img.shape[1] - w) // 2
    img = img[top:top + h, left:left + w]
    mean = float(img.mean())
    c = (img - mean) / max(mean, LUMINANCE_FLOOR)
    spec = np.fft.rfft2(c * model._window)
    return (spec.real**2 + spec.imag**2) * (model._weight * model._norm)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_vision_kernels_give_the_numpy_percept_to_rounding(dtype) -> None:
    rng = np.random.default_rng(0)
    blur = NormalisedBlur(FIELD_DEG, 2.5, 0.01)
    contrast = VisibleContrast(FIELD_DEG)
    for sigma in (0.5, 1.0, 3.0):
        frame = (0.1 + 0.05 * gaussian_filter(rng.random((181, 181)), sigma, mode="wrap")).astype(dtype)
        ref = _reference_power(blur, frame)
        fine, coarse = float(np.sum(ref[blur._fine])), float(np.sum(ref[blur._coarse]))
        got_fine, got_coarse = blur.energies(frame)
        assert got_fine == pytest.approx(fine, rel=1e-12) and got_coarse == pytest.approx(coarse, rel=1e-12)
        np.testing.assert_allclose(blur.weighted_power(frame), ref, rtol=1e-12, atol=1e-13 * ref.max())
        ref_c = _reference_power(contrast, frame)
        assert contrast(frame) == pytest.approx(math.sqrt(float(np.sum(ref_c))), rel=1e-12)
    # A different frame size re-prepares the tables (no stale buffers).
    small = rng.random((64, 50)).astype(dtype)
    ref = _reference_power(blur, small)
    assert blur.energies(small)[0] == pytest.approx(float(np.sum(ref[blur._fine])), rel=1e-12)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("shape", [(512, 512), (513, 300), (301, 511), (260, 100)])
def test_binning_in_the_contrast_kernel_gives_the_same_bits(dtype, shape) -> None:
    """A frame binned once goes through _binned_windowed_contrast: the same contrast and energies,
    bit for bit, as the numpy binning followed by _windowed_contrast."""
    rng = np.random.default_rng(3)
    frame = (0.2 + 0.1 * gaussian_filter(rng.random(shape), 1.5, mode="wrap")).astype(dtype)
    fused, plain = NormalisedBlur(FIELD_DEG, 2.5, 0.01), NormalisedBlur(FIELD_DEG, 2.5, 0.01)
    got = fused.energies(frame)
    assert fused._one_bin
    plain.energies(frame)
    plain._one_bin = False  # the general path: numpy binning, then the crop's kernel
    want = plain.energies(frame)
    assert got == want
    assert fused._contrast.tobytes() == plain._contrast.tobytes()
    # A frame that needs no binning or two levels takes the general path.
    for other in ((200, 256), (1030, 600)):
        m = NormalisedBlur(FIELD_DEG, 2.5, 0.01)
        m.energies(rng.random(other).astype(dtype))
        assert not m._one_bin


def test_tremor_clock_block_follows_the_direct_evaluation() -> None:
    tr = Tremor(OperatorConfig(), np.random.default_rng(4))
    args = (tr._w, tr._ph, tr._wm, tr._phm, tr._a, tr._dm, tr._f, tr._wd, tr._phd, tr._ad, tr._adw)
    scale = 1e-6 * (OperatorConfig().tremor_um + OperatorConfig().drift_um)
    for k0 in (0, 123, 1600, 20000):
        times = np.arange(k0, k0 + PREFETCH_SAMPLES) / 200
        d, v, d_ref, v_ref = (np.zeros((PREFETCH_SAMPLES, 3)) for _ in range(4))
        _tremor_clock(times, 1 / 200, *args, d, v)
        _tremor_samples(times, *args, d_ref, v_ref)
        assert d[0].tobytes() == d_ref[0].tobytes()  # the block's first sample is the direct one
        # Rounding of the rotation plus that of the direct formula's phase (|w t| eps): ~1e-13 at 100 s.
        assert np.max(np.abs(d - d_ref)) <= 1e-12 * scale
        assert np.max(np.abs(v - v_ref)) <= 1e-12 * scale * 2 * np.pi * 12
        parts = tr._parts(times)
        np.testing.assert_array_equal(d_ref, parts[0] + parts[2])  # the direct kernel is numpy's formula


def _tracker_reference(path: TaskPath, tol: float, window: float, points: list[tuple[float, float]]):
    """PathTracker.update_xy as written in Python before the kernel: (s_m, visited, done) after each point."""
    s_m, visited, done = 0.0, 1, False
    vertex_s = path.point_s_m.tolist()
    out = []
    for px, py in points:
        s = path.closest_xy(px, py, s_m, s_m + window)[0]
        s_m = max(s_m, s)
        while visited < len(vertex_s) and s_m >= vertex_s[visited] - tol:
            visited += 1
        if visited == len(vertex_s):
            ex, ey = px - path._end_x, py - path._end_y
            if math.sqrt(ex * ex + ey * ey) <= tol:
                done = True
        out.append((s_m, visited, done))
    return out


@pytest.mark.parametrize("closed", [True, False])
def test_tracker_kernel_is_the_python_tracker(closed) -> None:
    rng = np.random.default_rng(1)
    path = TaskPath(np.array([[0.0, 0.0], [2e-3, 0.0], [2e-3, 1.5e-3], [0.5e-3, 2e-3]]), closed=closed)
    # Walk the path with noise, slowly enough for the tracker's window.
    s_walk = np.linspace(0.0, path.length_m, 900)
    points = [tuple((path.point_at(s) + rng.normal(0.0, 3e-5, 2)).tolist()) for s in s_walk]
    points += [tuple(path.end_xy_m.tolist())] * 3
    tracker = path.tracker(1e-4)
    ref = _tracker_reference(path, 1e-4, tracker.window_m, points)
    for (px, py), (s_ref, visited_ref, done_ref) in zip(points, ref):
        tx, ty = tracker.look_ahead_xy(px, py, 5e-4)
        assert (tracker.s_m, tracker.visited, tracker.done) == (s_ref, visited_ref, done_ref)
        assert (tx, ty) == path.point_at_xy(s_ref + 5e-4)
    assert tracker.done


def test_coverage_in_batches_is_the_coverage_point_by_point() -> None:
    rng = np.random.default_rng(2)
    path = TaskPath.triangle(np.zeros(2), 1e-3)
    one, batched = path.coverage(1e-4), path.coverage(1e-4)
    s_walk = np.linspace(0.0, path.length_m, 1500)
    points = [(path.point_at(s) + rng.normal(0.0, 4e-5, 2)).tolist() for s in s_walk]
    points += [path.end_xy_m.tolist()] * 2
    fractions = []
    for k, (px, py) in enumerate(points):
        fractions.append(one.update_xy(px, py))
        batched.add_xy(px, py)
        if k % 397 == 0:  # reads in between flush the pending positions
            assert batched.fraction == fractions[-1] and batched.complete == one.complete
    assert batched.fraction == one.fraction and batched.covered_m == one.covered_m
    assert one.complete and batched.complete
    assert fractions == sorted(fractions)


def test_motor_noise_blocks_are_the_generators_stream() -> None:
    """Block draws give exactly the OU update with three fresh draws per step."""
    rng = np.random.default_rng(5)
    noise = MotorNoise(0.05, np.random.default_rng(5))
    x = rng.standard_normal(3)
    t_prev = 0.0
    assert noise.sample(0.0).tobytes() == x.tobytes()
    for k in range(1, 2500):
        t = k / 200
        a = math.exp(-(t - t_prev) / 0.05)
        x = a * x + math.sqrt(1.0 - a * a) * rng.standard_normal(3)
        t_prev = t
        assert noise.sample(t).tobytes() == x.tobytes()


def test_fast_intent_is_the_dataclass() -> None:
    z = np.arange(3.0)
    fields = (0.5, z, z + 1, z + 2, z + 3, True, False, "track", "climb", 1e-3, 1.1, z + 4)
    fast, slow = _intent(*fields), HandIntent(*fields)
    assert type(fast) is HandIntent and repr(fast) == repr(slow)
    np.testing.assert_array_equal(fast.velocity_m_s, slow.velocity_m_s)
    with pytest.raises(AttributeError):
        fast.phase = "done"  # still frozen


def _frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(8)
    tex = gaussian_filter(rng.random((181, 181)), 1.0, mode="wrap")
    return [(0.08 + 0.04 * gaussian_filter(tex, s)).astype(np.float32) for s in np.linspace(0.0, 4.0, n)]


def test_step_kernel_is_see_then_act() -> None:
    """Operator.step (one kernel) gives the intents of see, percept and act called one by one."""
    from pcle_cli.operator.model import Operator

    cfg = OperatorConfig()
    path = TaskPath.triangle(np.zeros(2), 1e-3)
    fused, parts = (Operator(cfg, path, np.random.default_rng(6)) for _ in range(2))
    frames = _frames(12)
    tip = np.array([0.0, 0.5e-3, 0.01])
    for k in range(900):
        t = k / 200
        frame = None if k < 20 else frames[(k // 4) % len(frames)]
        a = fused.step(t, frame, float(k // 4), 0.1, tip)
        parts.see(t, frame, float(k // 4), 0.1, tip)
        b = parts.act(t, parts.perception.percept(t))
        assert repr(a) == repr(b), k
        tip = tip + np.r_[a.velocity_m_s[:2], 0.0] / 200  # follow its own command
    assert fused.phase == parts.phase and fused.tracker.s_m == parts.tracker.s_m


def test_step_through_the_compiled_entry_equals_the_dispatcher() -> None:
    """Operator.step calls _step's compiled entry point once it has it: the same intents as the
    dispatcher on every tick, and the entry is looked up again after a tick with work for Python."""
    import os

    from pcle_cli.operator.model import Operator, _step

    cfg = OperatorConfig(reaction_delay_s=0.05)
    path = TaskPath.triangle(np.zeros(2), 1e-3)
    entry, dispatched = (Operator(cfg, path, np.random.default_rng(9)) for _ in range(2))
    frames = _frames(6)
    tip = np.array([0.0, 0.5e-3, 0.01])
    used_entry = 0
    for k in range(3000):  # long enough for draws to refill and the tremor's block to roll over
        t = k / 200
        frame = frames[(k // 4) % len(frames)]
        dispatched._step_entry = None
        b = dispatched.step(t, frame, float(k // 4), 0.1, tip)
        used_entry += entry._step_entry is not None and entry._step_entry is not _step
        a = entry.step(t, frame, float(k // 4), 0.1, tip)
        assert repr(a) == repr(b), k
        tip = tip + np.r_[a.velocity_m_s[:2], 0.0] / 200
    if os.environ.get("NUMBA_DISABLE_JIT", "0") == "0":
        assert used_entry > 2900
    assert entry._st.tobytes() == dispatched._st.tobytes()


@pytest.mark.parametrize("reaction_delay_s", [0.05, 0.25])
def test_axial_kernel_equals_the_python_reference(reaction_delay_s) -> None:
    """The axial decision in the tick kernel (use_kernels) against Operator._axial in Python: the same
    intents, modes and state, tick for tick, over frames that go sharp, blurred, dark and bright."""
    from pcle_cli.operator.model import _AXIAL_MODES, Operator

    cfg = OperatorConfig(reaction_delay_s=reaction_delay_s)
    path = TaskPath.triangle(np.zeros(2), 1e-3)
    fast, ref = (Operator(cfg, path, np.random.default_rng(11)) for _ in range(2))
    ref.use_kernels = False
    frames = _frames(8)
    frames += [0.02 * frames[0], np.clip(6.0 * frames[3], 0, 1).astype(np.float32), 0.3 * frames[-1]]
    rng = np.random.default_rng(2)
    order = rng.integers(0, len(frames), 400)
    tip = np.array([0.0, 0.5e-3, 0.01])
    modes = set()
    for k in range(4000):
        t = k / 200
        frame = None if k < 10 else frames[order[(k // 10) % len(order)]]
        if k % 2:  # both entry points: step, and see + act
            a = fast.step(t, frame, float(k // 4), 0.1, tip)
            b = ref.step(t, frame, float(k // 4), 0.1, tip)
        else:
            fast.see(t, frame, float(k // 4), 0.1, tip)
            ref.see(t, frame, float(k // 4), 0.1, tip)
            a = fast.act(t, fast.perception.percept(t))
            b = ref.act(t, ref.perception.percept(t))
        assert repr(a) == repr(b), k
        assert fast._ax.tobytes() == ref._ax.tobytes(), k
        modes.add(a.axial_mode)
        tip = tip + np.r_[a.velocity_m_s[:2], 0.0] / 200
    assert modes >= {"climb", "search", "advance"}, modes  # the test reaches the state machine's branches
    assert set(_AXIAL_MODES) >= modes


def test_a_look_leaves_the_microscope_kernel_its_two_draws() -> None:
    """A look (two draws in Python) between two ticks never leaves the microscope kernel fewer than
    two draws: it used to read past the array once in a while (two operators of one seed then
    disagreed); the position noise is the stream's draws in order."""
    from pcle_cli.operator.perception import SEE_NO_DRAWS, Perception, _see

    cfg = OperatorConfig()
    per = Perception(cfg, np.random.default_rng(5))
    frame = _frames(1)[0]
    tip = np.array([0.0, 0.0, 0.0])
    for k in range(3000):
        t = k / 200
        per.see(t, frame, float(k), 0.1, tip)  # a new frame every tick: a look at every integration time
        assert int(per._normal._state[0]) + 2 <= per._normal._buf.shape[0], k
    # Exactly two draws left before a tick with a look: the look takes them, then refills.
    per._normal._state[0] = per._normal._buf.shape[0] - 2
    per.see(20.0, frame, -1.0, 0.1, tip)
    assert per._look_t_s == 20.0 and int(per._normal._state[0]) + 2 <= per._normal._buf.shape[0]
    # The kernel refuses to read past the draws (nothing updated).
    pos = per._pos.copy()
    per._normal._state[0] = per._normal._buf.shape[0] - 1
    flags = _see(100.0, 0.0, 0.0, 0.0, 0.0, False, per._pos, per._sd_m, per._normal._buf, per._normal._state,
                 per._ring_t, per._ring_v, per._ring)
    assert flags == SEE_NO_DRAWS and per._pos.tobytes() == pos.tobytes()


def test_delay_line_ring_grows_and_refuses_time_going_back() -> None:
    from pcle_cli.operator.perception import _RING_SLOTS, Perception

    per = Perception(OperatorConfig(reaction_delay_s=0.25), np.random.default_rng(0))
    tip = np.array([1e-3, 2e-3, 0.0])
    n = 3 * _RING_SLOTS
    times = np.arange(n) * (0.5 / n)  # all within one delay: every percept stays on the line
    for t in times:
        per.see(float(t), None, 0.0, 0.0, tip)
    assert per._ring[1] == n and per._ring_t.shape[0] > n
    assert per.percept(0.2) is None  # nothing is 0.25 s old yet
    seen = per.percept(0.25 + float(times[100]))  # (queries in time order, as the loop's)
    assert seen is not None and seen.t_s == float(times[100])
    assert seen.tip_xy_m.tolist() == pytest.approx(tip[:2].tolist(), abs=1e-3)
    with pytest.raises(ValueError, match="backwards"):
        per.see(0.1, None, 0.0, 0.0, tip)
