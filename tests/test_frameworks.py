"""The framework registry, its contract checker over every entry, and the honesty boundary."""

from __future__ import annotations

import json
from dataclasses import fields

import numpy as np
import pytest

from pcle_cli.frameworks.base import OBSERVATION_FIELDS, Observation
from pcle_cli.frameworks.checker import FrameworkContractError, check_framework, synthetic_observations
from pcle_cli.frameworks.registry import UnknownFrameworkError, all_specs, get_spec

BUILT_INS = ("manual", "cooperative", "hybrid-cooperative", "teleop", "hybrid-teleop")


def test_registry_has_the_five_modes() -> None:
    assert tuple(all_specs())[:5] == BUILT_INS


@pytest.mark.parametrize("name", list(all_specs()))
def test_every_registered_framework_passes_the_contract(name: str) -> None:
    check_framework(get_spec(name).factory)


def test_checker_catches_a_broken_framework() -> None:
    class Broken:
        name, lateral, axial = "broken", "admittance", "operator"

        def reset(self, context, obs):
            pass

        def step(self, obs):
            from pcle_cli.frameworks.base import Command
            return Command(xd_des=np.full(6, np.nan))

    with pytest.raises(FrameworkContractError, match="finite"):
        check_framework(Broken)


def test_unknown_name_suggests_close_names() -> None:
    with pytest.raises(UnknownFrameworkError, match="did you mean hybrid-teleop"):
        get_spec("hybrid-telop")


def test_import_path_framework() -> None:
    spec = get_spec("pcle_cli.frameworks.compose:teleop")
    assert spec.lateral == "teleop" and spec.axial == "operator"


def test_observation_has_no_truth_fields() -> None:
    forbidden = ("clearance", "contact", "eye", "tissue", "truth", "surface", "distance", "indent")
    names = [f.name for f in fields(Observation)]
    assert names == list(OBSERVATION_FIELDS)
    assert not [n for n in names if any(w in n for w in forbidden)]


def test_observation_fields_are_pinned() -> None:
    """The measured channels a controller may read; a new one changes this list on purpose."""
    assert OBSERVATION_FIELDS == (
        "t_s", "q", "qd", "tip_p", "tip_R", "wrench_ee", "wrench_t_s", "mtm_p", "mtm_R", "mtm_v", "mtm_t_s",
        "pedal", "frame", "frame_t_s", "frame_index", "frame_cr", "tip_force_n",
    )
    obs = Observation(t_s=0.0, q=np.zeros(5), qd=np.zeros(5), tip_p=np.zeros(3), tip_R=np.eye(3), wrench_ee=np.zeros(6),
                      wrench_t_s=0.0, mtm_p=None, mtm_R=None, mtm_v=None, mtm_t_s=-1.0, pedal=False, frame=None,
                      frame_t_s=-1.0, frame_index=-1, frame_cr=0.0)
    assert obs.tip_force_n is None  # no tip force sensor unless one is fitted


def test_fast_observation_is_the_dataclass_instance() -> None:
    """``observation(...)`` (the loop's constructor) builds what ``Observation(...)`` builds, field for field."""
    import inspect

    from pcle_cli.control.observation import observation

    assert tuple(inspect.signature(observation).parameters) == OBSERVATION_FIELDS
    values = dict(t_s=0.25, q=np.arange(5.0), qd=np.ones(5), tip_p=np.zeros(3), tip_R=np.eye(3),
                  wrench_ee=np.zeros(6), wrench_t_s=0.2, mtm_p=np.ones(3), mtm_R=np.eye(3), mtm_v=None, mtm_t_s=0.1,
                  pedal=True, frame=None, frame_t_s=0.15, frame_index=9, frame_cr=0.4, tip_force_n=np.ones(3))
    ref, fast = Observation(**values), observation(*values.values())
    assert type(fast) is Observation and list(vars(fast)) == list(vars(ref)) == list(OBSERVATION_FIELDS)
    assert all(getattr(fast, k) is v for k, v in values.items())
    assert repr(fast) == repr(ref)
    with pytest.raises(AttributeError):  # still frozen
        fast.t_s = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("name", BUILT_INS)
def test_framework_refuses_the_truth_object(name: str) -> None:
    from types import SimpleNamespace

    fw = get_spec(name).make()
    obs = synthetic_observations(3)
    from pcle_cli.frameworks.base import FrameworkContext
    from pcle_cli.profile import load_profile

    prof = load_profile()
    fw.reset(FrameworkContext(prof, 0.005, 1 / 60), obs[0])
    truth = SimpleNamespace(t_s=0.0, clearance_m=7e-4, contact=False, tip_p=obs[0].tip_p)
    with pytest.raises(TypeError):
        fw.step(truth)


def test_hybrid_projects_axial_out_of_the_operator_command() -> None:
    """In a hybrid framework with CR between T1 and T2 the operator's axial push is removed."""
    from dataclasses import replace

    from pcle_cli.frameworks.base import FrameworkContext
    from pcle_cli.profile import load_profile

    prof = load_profile()
    fw = get_spec("hybrid-cooperative").make()
    obs = synthetic_observations(2)
    o = replace(obs[0], wrench_ee=np.array([0.0, 0.0, 1.0, 0, 0, 0]), frame_cr=0.6)  # push along the shaft only
    fw.reset(FrameworkContext(prof, 0.005, 1 / 60), o)
    cmd = fw.step(o)
    assert cmd.axial_mode == "hold"
    assert np.allclose(cmd.xd_des[:3], 0.0, atol=1e-12)
    coop = get_spec("cooperative").make()
    coop.reset(FrameworkContext(prof, 0.005, 1 / 60), o)
    assert abs(coop.step(o).xd_des[2]) > 0  # the non-hybrid one passes it through


def test_frameworks_cli_json(cli) -> None:
    res = cli("frameworks", "--json")
    assert res.exit_code == 0, res.output
    names = [f["name"] for f in json.loads(res.stdout)["frameworks"]]
    assert names[:5] == list(BUILT_INS)


def test_framework_context_holds_only_controller_sections() -> None:
    from pcle_cli.frameworks.base import CONTROLLER_SECTIONS, FrameworkContext
    from pcle_cli.profile import load_profile

    ctx = FrameworkContext(load_profile("default"), 1 / 200, 1 / 60)
    assert set(vars(ctx.profile)) == set(CONTROLLER_SECTIONS)
    for truth in ("tissue", "imaging", "operator", "eye", "loop", "task"):
        assert not hasattr(ctx.profile, truth)


def test_a_plugin_composition_of_sources_without_the_locked_methods_steps() -> None:
    """A ComposedFramework of a plugin's sources that define only ``velocity`` / ``combine`` passes
    the contract, and its twist is locked (the generic path once called a helper that was gone)."""
    from pcle_cli.frameworks.compose import AdmittanceLateral, ComposedFramework, OperatorAxial

    class PlainLateral:  # what a plugin writes: no velocity_locked
        kind = "admittance"

        def reset(self, context, obs):
            pass

        def velocity(self, obs):
            return np.array([1e-4, 0.0, 0.0, 0.0, 0.0, 0.3])

    class PlainAxial:  # and no combine_locked
        kind = "operator"

        def reset(self, context, obs):
            pass

        def combine(self, obs, xd_lateral):
            return np.asarray(xd_lateral) + np.array([0.0, 0.0, 0.0, 0.2, 0.0, 0.0]), "operator", {}

    assert not hasattr(PlainLateral, "velocity_locked") and not hasattr(PlainAxial, "combine_locked")
    for lateral, axial in ((PlainLateral(), PlainAxial()), (PlainLateral(), OperatorAxial()),
                           (AdmittanceLateral(), PlainAxial())):
        fw = ComposedFramework("plugin", lateral, axial)
        check_framework(lambda fw=fw: fw)
        from pcle_cli.frameworks.base import FrameworkContext
        from pcle_cli.profile import load_profile

        obs = synthetic_observations(1)[0]
        fw.reset(FrameworkContext(load_profile(), 0.005, 1 / 60), obs)
        xd = fw.step(obs).xd_des
        assert np.all(np.isfinite(xd)) and np.all(xd[3:] == 0.0)  # the default profile locks the orientation
