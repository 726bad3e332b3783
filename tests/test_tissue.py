"""The analytic retina: exact ray distances, normals, relief statistics, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcle_cli.profile import EyeConfig, TissueConfig
from pcle_cli.sim.tissue import RetinaSurface

R_M = 0.014


def _surface(amplitude_um: float = 100.0, shape: str = "sphere", seed: int = 3) -> RetinaSurface:
    tissue = TissueConfig(relief_amplitude_um=amplitude_um, surface=shape)
    return RetinaSurface.from_config(EyeConfig(), tissue, np.random.default_rng(seed))


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def test_inner_radius_from_profile() -> None:
    s = _surface(0.0)
    assert s.radius_m == pytest.approx(R_M)
    assert s.height(0.0, 0.0) == pytest.approx(-R_M, abs=1e-15)


@pytest.mark.parametrize("direction", [(0, 0, -1), (0.2, -0.1, -1), (-0.5, 0.3, -0.6)])
def test_flat_plane_clearance_exact(direction) -> None:
    s = _surface(0.0, "plane")
    o = np.array([1e-3, -2e-3, -R_M + 2.5e-3])
    d = _unit(direction)
    expected = (o[2] + R_M) / -d[2]
    assert s.ray_distance(o, d) == pytest.approx(expected, abs=1e-7)
    assert abs(s.ray_distance(o, d) - expected) < 1e-10


@pytest.mark.parametrize("origin,direction", [
    ((0.0, 0.0, -0.0115), (0, 0, -1)),
    ((2e-3, 1e-3, -0.010), (0.1, 0.05, -1)),
    ((-3e-3, 4e-3, -0.005), (-0.4, 0.2, -0.5)),
    ((0.0, 0.0, -0.005), (1.0, 0.0, -0.2)),  # nearly sideways, meets the wall far from the pole
])
def test_bare_sphere_clearance_exact(origin, direction) -> None:
    s = _surface(0.0, "sphere")
    o = np.asarray(origin, dtype=float)
    d = _unit(direction)
    # |o + t d|^2 = R^2, the positive root (o is inside the sphere)
    b = float(o @ d)
    c = float(o @ o) - R_M**2
    expected = -b + math.sqrt(b * b - c)
    assert abs(s.ray_distance(o, d) - expected) < 1e-7


def test_relief_hit_lies_on_surface_and_normal_is_gradient() -> None:
    s = _surface(100.0)
    rng = np.random.default_rng(0)
    for _ in range(10):
        o = np.array([*rng.uniform(-3e-3, 3e-3, 2), -0.0115])
        d = _unit([*rng.uniform(-0.3, 0.3, 2), -1.0])
        t = s.ray_distance(o, d)
        hit = o + t * d
        assert abs(hit[2] - s.height(hit[0], hit[1])) < 1e-10
    x, y, e = 1.2e-3, -0.7e-3, 1e-7
    fx = (s.height(x + e, y) - s.height(x - e, y)) / (2 * e)
    fy = (s.height(x, y + e) - s.height(x, y - e)) / (2 * e)
    n = s.normal(x, y)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert np.allclose(n, _unit([-fx, -fy, 1.0]), atol=1e-6)


def test_bare_sphere_normal_points_to_centre() -> None:
    s = _surface(0.0)
    x, y = 4e-3, -2e-3
    p = np.array([x, y, s.height(x, y)])
    assert np.allclose(s.normal(x, y), -p / np.linalg.norm(p), atol=1e-12)


def test_vectorised_height_matches_scalar() -> None:
    s = _surface(100.0)
    xs = np.linspace(-5e-3, 5e-3, 7)
    ys = np.linspace(-4e-3, 3e-3, 7)
    grid = s.height(xs[:, None], ys[None, :])
    assert grid.shape == (7, 7)
    assert grid[2, 5] == pytest.approx(s.height(xs[2], ys[5]), abs=1e-15)
    assert grid[2, 5] == pytest.approx(s._height_scalar(xs[2], ys[5]), abs=1e-15)


def test_relief_amplitude_and_correlation() -> None:
    s = _surface(100.0)
    g = np.linspace(-5e-3, 5e-3, 201)
    r = s.relief(g[:, None], g[None, :])
    assert 25e-6 < r.std() < 75e-6  # standard deviation is half the amplitude
    assert 60e-6 < np.abs(r).max() < 250e-6
    flat = _surface(0.0)
    assert np.all(flat.relief(g, g) == 0.0)


def test_same_seed_same_relief_other_seed_differs() -> None:
    a, b, c = _surface(seed=5), _surface(seed=5), _surface(seed=6)
    pts = np.linspace(-3e-3, 3e-3, 13)
    assert np.array_equal(a.height(pts, pts), b.height(pts, pts))
    assert not np.allclose(a.height(pts, pts), c.height(pts, pts))


def test_origin_in_tissue_and_misses() -> None:
    s = _surface(0.0, "plane")
    below = np.array([0.0, 0.0, -R_M - 1e-4])
    assert s.ray_distance(below, [0, 0, -1]) == 0.0
    assert s.ray_distance_from_below(below, [0, 0, 1]) == pytest.approx(1e-4, abs=1e-10)
    assert math.isinf(s.ray_distance([0, 0, -0.01], [0, 0, 1]))
    with pytest.raises(ValueError):
        s.ray_distance([0, 0, -0.01], [0, 0, 0])


@pytest.mark.parametrize("shape", ["sphere", "plane"])
def test_signed_ray_distance_is_the_two_step_query(shape: str) -> None:
    """The one-query clearance (compiled when one bracket does) equals signed_height + ray_distance /
    -ray_distance_from_below (the sampled path in Python) to the root's tolerance."""
    s = _surface(shape=shape)
    rng = np.random.default_rng(4)
    seen_below = seen_above = 0
    for _ in range(200):
        x, y = rng.uniform(-2e-3, 2e-3, 2)
        o = np.array([x, y, float(s.height(x, y)) + rng.uniform(-3e-4, 2e-3)])
        d = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), -1.0])
        d /= np.linalg.norm(d)
        if s.signed_height(o) > 0.0:
            expected = s.ray_distance(o, d)
            seen_above += 1
        else:
            expected = -s.ray_distance_from_below(o, -d)
            seen_below += 1
        got = s.signed_ray_distance(o, d)
        assert abs(got - expected) <= 1e-12 and math.copysign(1.0, got) == math.copysign(1.0, expected)
    assert seen_above > 20 and seen_below > 20
