"""Profiles: precedence, validation messages with key paths, and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pcle_cli.errors import ConfigError
from pcle_cli.profile import Profile, load_profile


def test_default_profile_resolves_to_builtin_defaults() -> None:
    prof = load_profile("default")
    assert isinstance(prof, Profile)
    assert prof.focus.thresholds.t1 == 0.10 and prof.focus.thresholds.t2 == 0.47
    assert prof.loop.physics_hz % prof.loop.control_hz == 0


def test_precedence_profile_then_overrides(tmp_path) -> None:
    f = tmp_path / "p.yaml"
    f.write_text("focus:\n  gain_um: 7\nteleop:\n  beta: 0.02\n")
    prof = load_profile(str(f), {"focus.gain_um": 9})
    assert prof.focus.gain_um == 9          # CLI beats profile
    assert prof.teleop.beta == 0.02         # profile beats built-in
    assert prof.teleop.k_p_n_per_m == 50.0  # built-in where neither says


def test_profiles_are_frozen() -> None:
    prof = load_profile()
    with pytest.raises(Exception):
        prof.seed = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"focus.thresholds.t2": 1.4}, "focus.thresholds.t2: must be in (t1, 1], got 1.4"),
        ({"focus.thresholds.t1": 0.5}, "focus.thresholds.t2: must be in (t1, 1]"),
        ({"focus.gain_um": -1}, "focus.gain_um: must be greater than 0"),
        ({"focus.gian_um": 1}, "focus.gian_um: unknown key; did you mean 'gain_um'?"),
        ({"loop.control_hz": 7}, "loop.control_hz: must divide loop.physics_hz (600)"),
        ({"loop.imaging_hz": 70}, "loop.imaging_hz: must divide loop.physics_hz (600)"),
        ({"teleop.beta": "fast"}, "teleop.beta: must be a valid number"),
        ({"robot.joint_lower": [0, 1]}, "robot.joint_lower: too few items"),
    ],
)
def test_bad_values_name_the_key_path(overrides, message) -> None:
    with pytest.raises(ConfigError) as exc:
        load_profile("default", overrides)
    assert message in str(exc.value)


def test_malformed_yaml_is_refused(tmp_path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("focus: [unclosed\n")
    with pytest.raises(ConfigError, match="malformed YAML"):
        load_profile(str(f))


def test_profile_show_json(cli) -> None:
    res = cli("profile", "show", "--json", "--set", "focus.gain_um=12")
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["focus"]["gain_um"] == 12


@pytest.mark.parametrize(
    "args",
    [
        ("profile", "show", "no-such-profile"),
        ("profile", "show", "--set", "focus.thresholds.t2=1.4"),
        ("profile", "show", "--bogus"),
        ("no-such-command",),
    ],
)
def test_bad_input_exits_2_with_one_line(cli, args) -> None:
    res = cli(*args)
    assert res.exit_code == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "Traceback" not in res.output


def test_version(cli) -> None:
    res = cli("--version")
    assert res.exit_code == 0 and "pcle" in res.stdout


def test_libyaml_emitter_writes_what_the_python_emitter_writes(tmp_path: Path) -> None:
    """A run's profile.yaml is the same text whichever emitter PyYAML has (profile.profile_yaml)."""
    import yaml

    from pcle_cli.profile import build_profile, load_profile, profile_to_dict, profile_yaml
    from pcle_cli.studies.study import StudyOptions, plan_study

    if not getattr(yaml, "__with_libyaml__", False):
        pytest.skip("PyYAML was built without libyaml")
    profiles = [load_profile(p) for p in sorted((Path(__file__).parents[1] / "profiles").glob("*.yaml"))]
    profiles += [build_profile(j.profile) for j in plan_study(load_profile(), StudyOptions(users=14, out=tmp_path))]
    extra = {"a": "text: with a colon", "b": "x" * 120, "c": [1e-300, float("inf"), -0.0, 12], "d": None, "e": "é"}
    for data in [profile_to_dict(p) for p in profiles] + [extra]:
        assert yaml.dump(data, Dumper=yaml.CSafeDumper, sort_keys=False) == yaml.safe_dump(data, sort_keys=False)
    assert profile_yaml(profiles[0]) == yaml.safe_dump(profile_to_dict(profiles[0]), sort_keys=False)
    assert len(profiles) > 50


def test_libyaml_loader_reads_what_the_python_loader_reads() -> None:
    import yaml

    from pcle_cli.profile import yaml_numbers

    if yaml_numbers.CNumberLoader is None:
        pytest.skip("PyYAML was built without libyaml")
    texts = [p.read_text(encoding="utf-8") for p in sorted((Path(__file__).parents[1] / "profiles").glob("*.yaml"))]
    texts.append("a: 1e6\nb: 1.0e1\nc: 1_000.5\nd: inf\ne: .inf\nf: '1e6'\ng: 12\nh: true\ni: null\nj: [1E-3, -Infinity]\n")
    for text in texts:
        py = yaml.load(text, Loader=yaml_numbers.NumberLoader)  # noqa: S506
        c = yaml.load(text, Loader=yaml_numbers.CNumberLoader)  # noqa: S506
        assert repr(py) == repr(c)
    assert yaml_numbers.load_yaml("x: 1e6")["x"] == 1e6
