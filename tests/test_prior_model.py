"""The quadric prior model and the registration region: fit, normal, storage, refusals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from pcle_cli.errors import ModelError
from pcle_cli.focus.prior_model import QuadricModel
from pcle_cli.focus.region import Region

UM = 1e-6
#: A bowl like the inside of a 12 mm-radius eye near its pole, slightly tilted, at z = 50 mm.
TRUE = np.array([1 / (2 * 0.012), 1 / (2 * 0.0125), 3.0, 0.02, -0.015, 0.050])


def true_z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    a, b, c, d, e, f = TRUE
    return a * x * x + b * y * y + c * x * y + d * x + e * y + f


def perimeter_points(region: Region, per_side: int) -> np.ndarray:
    v = region.vertices_m
    pts = [v[i] + (v[(i + 1) % len(v)] - v[i]) * t for i in range(len(v)) for t in np.linspace(0, 1, per_side, endpoint=False)]
    return np.asarray(pts)


def test_recovers_a_known_quadric_from_noisy_samples() -> None:
    rng = np.random.default_rng([0, 5])
    region = Region.equilateral_triangle(3e-3, center_xy_m=(0.5e-3, -0.3e-3))
    # interior and perimeter samples, 2 um noise
    xy = np.vstack([perimeter_points(region, 20), rng.uniform(-1e-3, 1e-3, (40, 2)) + [0.5e-3, -0.3e-3]])
    noise_m = 2 * UM
    z = true_z(xy[:, 0], xy[:, 1]) + rng.normal(0, noise_m, len(xy))
    model = QuadricModel.fit(np.column_stack([xy, z]), region=region)
    assert model.coefficients[:2] == pytest.approx(TRUE[:2], rel=0.05)
    assert model.coefficients[5] == pytest.approx(TRUE[5], abs=3 * UM)
    assert 0.6 * noise_m < model.rms_residual_m < 1.3 * noise_m
    gx, gy = np.meshgrid(np.linspace(-1e-3, 2e-3, 25), np.linspace(-1.5e-3, 1.5e-3, 25))
    inside = region.contains(gx, gy)
    err = model(gx[inside], gy[inside]) - true_z(gx[inside], gy[inside])
    assert np.max(np.abs(err)) < 3 * UM
    assert 1.0 <= model.condition_number < 100


def test_twenty_perimeter_samples_of_the_triangle_fit_well() -> None:
    """The paper's layout: 20 in-focus points on a 3 mm triangle's perimeter, 5 um noise."""
    rng = np.random.default_rng([0, 6])
    region = Region.equilateral_triangle(3e-3)
    xy = perimeter_points(region, 7)[:20]
    z = true_z(xy[:, 0], xy[:, 1]) + rng.normal(0, 5 * UM, len(xy))
    model = QuadricModel.fit(np.column_stack([xy, z]), region=region)
    gx, gy = np.meshgrid(np.linspace(-1.5e-3, 1.5e-3, 31), np.linspace(-1.5e-3, 1.5e-3, 31))
    inside = region.contains(gx, gy)
    rms_truth = np.sqrt(np.mean((model(gx[inside], gy[inside]) - true_z(gx[inside], gy[inside])) ** 2))
    assert rms_truth < 10 * UM


def test_exact_fit_and_vectorised_eval() -> None:
    xy = np.random.default_rng([0, 7]).uniform(-2e-3, 2e-3, (12, 2))
    model = QuadricModel.fit(np.column_stack([xy, true_z(xy[:, 0], xy[:, 1])]))
    assert model.coefficients == pytest.approx(TRUE, rel=1e-6, abs=1e-9)
    assert model.rms_residual_m < 1e-12
    assert isinstance(model(0.0, 0.0), float)
    assert model(np.zeros((3, 4)), np.zeros((3, 4))).shape == (3, 4)


def test_normal_points_towards_the_probe_and_is_orthogonal_to_the_surface() -> None:
    model = QuadricModel(TRUE)
    n = model.normal(1e-3, -0.5e-3)
    assert n.shape == (3,) and np.linalg.norm(n) == pytest.approx(1.0) and n[2] > 0
    # orthogonal to the surface tangents (finite differences)
    h = 1e-7
    p0 = np.array([1e-3, -0.5e-3, model(1e-3, -0.5e-3)])
    tx = np.array([1e-3 + h, -0.5e-3, model(1e-3 + h, -0.5e-3)]) - p0
    ty = np.array([1e-3, -0.5e-3 + h, model(1e-3, -0.5e-3 + h)]) - p0
    assert abs(n @ tx) / h < 1e-4 and abs(n @ ty) / h < 1e-4  # a wrong normal gives ~0.1
    assert model.normal(np.zeros(5), np.zeros(5)).shape == (5, 3)
    flat = QuadricModel((0, 0, 0, 0, 0, 0.01))
    assert flat.normal(0.3, 0.2) == pytest.approx([0, 0, 1])
    assert flat.height_above_m(np.array([0.0, 0.0, 0.0105])) == pytest.approx(0.5e-3)


def test_fewer_than_six_points_refused() -> None:
    pts = np.random.default_rng([0, 8]).uniform(size=(5, 3))
    with pytest.raises(ModelError, match="at least 6 points.*got 5"):
        QuadricModel.fit(pts)


@pytest.mark.parametrize(
    ("layout", "match"),
    [
        ("line", "on one line"),
        ("two-lines", "on one conic"),
        ("circle", "on one conic"),
        ("same-point", "share one lateral position"),
    ],
)
def test_degenerate_layouts_refused(layout: str, match: str) -> None:
    t = np.linspace(0, 1, 20)
    if layout == "line":
        xy = np.column_stack([t * 1e-3, 2 * t * 1e-3 + 1e-4])
    elif layout == "two-lines":  # only two sides of the triangle in focus
        v = Region.equilateral_triangle(3e-3).vertices_m
        xy = np.vstack([v[0] + np.outer(t, v[1] - v[0]), v[1] + np.outer(t[1:], v[2] - v[1])])
    elif layout == "circle":
        xy = 1.5e-3 * np.column_stack([np.cos(2 * np.pi * t[:-1]), np.sin(2 * np.pi * t[:-1])])
    else:
        xy = np.tile([1e-3, 1e-3], (10, 1))
    z = true_z(xy[:, 0], xy[:, 1])
    with pytest.raises(ModelError, match=match):
        QuadricModel.fit(np.column_stack([xy, z]))


def test_non_finite_points_refused() -> None:
    pts = np.random.default_rng([0, 9]).uniform(size=(8, 3))
    pts[3, 2] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        QuadricModel.fit(pts)


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_save_load_round_trip(tmp_path, suffix: str) -> None:
    region = Region.equilateral_triangle(3e-3)
    xy = perimeter_points(region, 7)
    model = QuadricModel.fit(np.column_stack([xy, true_z(xy[:, 0], xy[:, 1]) + 1e-6 * np.sin(np.arange(len(xy)))]), region)
    path = model.save(tmp_path / f"prior{suffix}")
    text = path.read_text()
    data = json.loads(text) if suffix == ".json" else yaml.safe_load(text)
    assert data["frame"] == "sher_base" and data["units"] == "m"
    back = QuadricModel.load(path)
    np.testing.assert_array_equal(back.coefficients, model.coefficients)
    np.testing.assert_array_equal(back.samples_m, model.samples_m)
    np.testing.assert_allclose(back.region.vertices_m, region.vertices_m)
    assert back.rms_residual_m == model.rms_residual_m
    assert back.condition_number == model.condition_number
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temp file


def test_save_refuses_unknown_suffix(tmp_path) -> None:
    with pytest.raises(ModelError, match="unknown file type"):
        QuadricModel(TRUE).save(tmp_path / "prior.txt")


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda d: d.update(frame="world"), "frame"),
        (lambda d: d.update(units="mm"), "units"),
        (lambda d: d["coefficients"].pop("c"), "coefficients.c"),
        (lambda d: d["coefficients"].update(a="big"), "coefficients.a"),
        (lambda d: d.update(region=[[0, 0], [1, 1]]), "at least 3 vertices"),
        (lambda d: d.update(colour="red"), "colour"),
        (lambda d: d.update(kind="something-else"), "kind"),
    ],
)
def test_bad_files_name_the_problem(tmp_path, mutate, match: str) -> None:
    data = QuadricModel(TRUE, region=Region.equilateral_triangle()).to_dict()
    mutate(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ModelError, match=match):
        QuadricModel.load(path)


def test_missing_and_malformed_files(tmp_path) -> None:
    with pytest.raises(ModelError, match="not found; make one with `pcle register"):
        QuadricModel.load(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("coefficients: [unclosed\n")
    with pytest.raises(ModelError, match="malformed YAML at line"):
        QuadricModel.load(bad)
    badj = tmp_path / "bad.json"
    badj.write_text("{not json")
    with pytest.raises(ModelError, match="malformed JSON"):
        QuadricModel.load(badj)
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n- 2\n")
    with pytest.raises(ModelError, match="top level must be a mapping"):
        QuadricModel.load(lst)


# ---------------------------------------------------------------- region

def test_triangle_region_contains_with_margin() -> None:
    tri = Region.equilateral_triangle(3e-3)
    assert tri.perimeter_m == pytest.approx(9e-3)
    assert tri.area_m2 == pytest.approx(np.sqrt(3) / 4 * 9e-6)
    assert tri.contains(0.0, 0.0) is True
    top = tri.vertices_m[0]
    assert tri.contains(top[0], top[1] + 0.2e-3) is False
    assert tri.contains(top[0], top[1] + 0.2e-3, margin_m=0.3e-3) is True
    pts = np.array([[0.0, 0.0], [5e-3, 5e-3]])
    np.testing.assert_array_equal(tri.contains(pts[:, 0], pts[:, 1]), [True, False])
    # orientation does not matter
    assert Region(tri.vertices_m[::-1]).contains(0.0, 0.0) is True


def test_region_refuses_bad_vertices() -> None:
    with pytest.raises(ModelError, match="at least 3 vertices"):
        Region(np.zeros((2, 2)))
    with pytest.raises(ModelError, match="zero area"):
        Region(np.array([[0, 0], [1e-3, 1e-3], [2e-3, 2e-3]]))
    with pytest.raises(ModelError, match=r"\(N, 2\)"):
        Region(np.zeros((4, 3)))


def test_region_point_queries_do_not_import_matplotlib() -> None:
    """A run with a prior asks the region one point per tick: matplotlib (0.2-0.3 s to import) stays
    out of it; an array query still gets matplotlib's answer (fails if the Path is made eagerly)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from pcle_cli.focus.region import Region\n"
        "r = Region.equilateral_triangle(3e-3)\n"
        "assert r.contains(0.0, 0.0, 1e-4) and not r.contains(5e-3, 0.0, 1e-4)\n"
        "assert 'matplotlib' not in sys.modules, 'a point query imported matplotlib'\n"
        "import numpy as np\n"
        "got = r.contains(np.array([0.0, 5e-3]), np.array([0.0, 0.0]))\n"
        "assert got.tolist() == [True, False] and 'matplotlib' in sys.modules\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr


def test_point_evaluations_on_floats_give_the_array_paths_bits() -> None:
    """The control tick's one-point evaluations (gradient, normal, height) on Python floats are the
    same bits as the NumPy path on 0-d arrays; fails if an operation is reordered (a perturbed
    coefficient or a fused sum would show in the last place of some of the 2,000 points)."""
    rng = np.random.default_rng(7)
    model = QuadricModel(np.array([41.3, 38.9, -2.2, 0.013, -0.021, 0.0107]) * rng.uniform(0.9, 1.1, 6))
    a, b, c, d, e, f = model.coefficients
    for x, y, z in rng.uniform(-2e-3, 2e-3, (2000, 3)).tolist():
        xa, ya = np.asarray(x), np.asarray(y)
        gx_ref, gy_ref = 2 * a * xa + c * ya + d, 2 * b * ya + c * xa + e
        assert model.gradient(x, y) == (float(gx_ref), float(gy_ref))
        m_ref = a * xa * xa + b * ya * ya + c * xa * ya + d * xa + e * ya + f
        assert model(x, y) == float(m_ref)
        h_ref = float((z - m_ref) / np.sqrt(1.0 + gx_ref * gx_ref + gy_ref * gy_ref))
        assert model.height_above_m(np.array([x, y, z])) == h_ref
        n = model.normal(x, y)
        n_ref = model.normal(np.array([x]), np.array([y]))[0]
        assert np.allclose(n, n_ref, rtol=0, atol=1e-15)
        norm = math.sqrt(float(gx_ref) ** 2 + float(gy_ref) ** 2 + 1.0)
        assert n.tolist() == [-float(gx_ref) / norm, -float(gy_ref) / norm, 1.0 / norm]
    with pytest.raises(ValueError):
        model.coefficients[0] = 1.0  # read-only: the float copy cannot go stale
