"""Typed, frozen run profiles: built-in defaults < profile YAML < CLI overrides.

A profile is a tree of frozen pydantic models. Unknown keys, wrong types and
out-of-range values are refused with a :class:`~pcle_cli.errors.ConfigError` whose
message names the key path, for example::

    focus.thresholds.t2: must be in (t1, 1], got 1.4

Units are in the key names (``_hz``, ``_s``, ``_um``, ``_mm``, ``_m``, ``_n``); SI
is used inside the library, conversions happen where a value is read.
Each subsystem owns its section module in this package (``sim``, ``focus``, ``control``,
``operator``, ``interactive``, ``record``); add fields to your own section only. ``faults`` holds the
fault grammar that ``safety.faults`` and ``--inject`` are validated with.
"""

from __future__ import annotations

import copy
import difflib
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, Field, ValidationError, model_validator

from pcle_cli.errors import ConfigError
from pcle_cli.profile.base import NonNegFloat, PosFloat, PosInt, Section, UnitFloat
from pcle_cli.profile.control import ControlConfig, CooperativeConfig, SafetyConfig, TeleopConfig
from pcle_cli.profile.focus import FocusConfig, ThresholdsConfig
from pcle_cli.profile.interactive import SPECIAL_KEYS, InteractiveConfig, KeyTuple
from pcle_cli.profile.operator import OperatorConfig, TaskConfig
from pcle_cli.profile.record import RecordConfig
from pcle_cli.profile.ros import RosConfig
from pcle_cli.profile.sim import (EyeConfig, ImagingConfig, LoopConfig, PatientConfig, PatientStep, RobotConfig,
                                  TipForceConfig, TissueConfig)
from pcle_cli.profile.yaml_numbers import dump_yaml, load_yaml


__all__ = [
    "ConfigError",
    "ControlConfig",
    "CooperativeConfig",
    "EyeConfig",
    "FocusConfig",
    "ImagingConfig",
    "InteractiveConfig",
    "KeyTuple",
    "LoopConfig",
    "NonNegFloat",
    "OperatorConfig",
    "PatientConfig",
    "PatientStep",
    "PosFloat",
    "PosInt",
    "Profile",
    "RecordConfig",
    "RobotConfig",
    "RosConfig",
    "SPECIAL_KEYS",
    "SafetyConfig",
    "Section",
    "TaskConfig",
    "TeleopConfig",
    "ThresholdsConfig",
    "TipForceConfig",
    "TissueConfig",
    "UnitFloat",
    "build_profile",
    "builtin_profile_names",
    "deep_merge",
    "dotted_to_nested",
    "load_profile",
    "load_yaml",
    "parse_set_option",
    "profile_dirs",
    "profile_to_dict",
    "profile_yaml",
]


class Profile(Section):
    """The whole resolved profile."""

    name: str = "default"
    seed: Annotated[int, Field(ge=0)] = 0
    loop: LoopConfig = LoopConfig()
    robot: RobotConfig = RobotConfig()
    eye: EyeConfig = EyeConfig()
    tissue: TissueConfig = TissueConfig()
    tip_force: TipForceConfig = TipForceConfig()
    patient: PatientConfig = PatientConfig()
    imaging: ImagingConfig = ImagingConfig()
    focus: FocusConfig = FocusConfig()
    cooperative: CooperativeConfig = CooperativeConfig()
    teleop: TeleopConfig = TeleopConfig()
    operator: OperatorConfig = OperatorConfig()
    task: TaskConfig = TaskConfig()
    control: ControlConfig = ControlConfig()
    safety: SafetyConfig = SafetyConfig()
    interactive: InteractiveConfig = InteractiveConfig()
    record: RecordConfig = RecordConfig()
    ros: RosConfig = RosConfig()

    @model_validator(mode="after")
    def _mtm_step_fits_the_loop(self) -> Profile:
        control_hz, physics_hz = self.loop.control_hz, self.loop.physics_hz
        mtm_hz = self.teleop.mtm_step_hz
        if mtm_hz is not None and (physics_hz % mtm_hz != 0 or mtm_hz % control_hz != 0):
            raise ValueError(f"teleop.mtm_step_hz ({mtm_hz}) must divide loop.physics_hz ({physics_hz}) and be a "
                             f"multiple of loop.control_hz ({control_hz}); for example {control_hz} or {physics_hz}")
        return self


# --------------------------------------------------------------------------- loading


def profile_dirs() -> list[Path]:
    """Folders searched for built-in profiles: the installed copy, then the source tree."""
    here = Path(__file__).resolve().parent.parent  # pcle_cli/
    return [d for d in (here / "_profiles", here.parent / "profiles") if d.is_dir()]


def builtin_profile_names() -> list[str]:
    """Names of the built-in profiles (``default``, ``paper``, ...)."""
    names: set[str] = set()
    for d in profile_dirs():
        names.update(p.stem for p in d.glob("*.yaml"))
    return sorted(names)


def _profile_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ConfigError(f"profile file {name_or_path!r} not found; give a path to a YAML file or one of: {', '.join(builtin_profile_names())}")
        return p
    for d in profile_dirs():
        cand = d / f"{name_or_path}.yaml"
        if cand.is_file():
            return cand
    names = builtin_profile_names()
    close = difflib.get_close_matches(name_or_path, names, n=3)
    hint = f"did you mean {', '.join(close)}?" if close else f"built-in profiles: {', '.join(names)}"
    raise ConfigError(f"unknown profile {name_or_path!r}; {hint}")


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = load_yaml(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"profile {path}: malformed YAML{where}; fix the syntax") from None
    except OSError as exc:
        raise ConfigError(f"profile {path}: cannot read ({exc.strerror})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"profile {path}: top level must be a mapping of sections, got {type(data).__name__}")
    return data


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Return ``base`` updated recursively by ``over`` (neither is modified)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def dotted_to_nested(overrides: dict[str, Any]) -> dict[str, Any]:
    """Turn ``{"focus.thresholds.t2": 0.5}`` into ``{"focus": {"thresholds": {"t2": 0.5}}}``."""
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    model: Any = Profile
    for part in loc:
        fields = getattr(model, "model_fields", None)
        if fields is None or part not in fields:
            return None
        ann = fields[part].annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    return model


def _format_error(err: Any) -> str:
    loc = tuple(err["loc"])
    path = ".".join(str(p) for p in loc)
    kind = err["type"]
    value = err.get("input")
    if kind == "extra_forbidden":
        parent = _model_at(tuple(loc[:-1]))
        valid = sorted(parent.model_fields) if parent is not None else []
        close = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        hint = f"did you mean {close[0]!r}?" if close else f"valid keys: {', '.join(valid)}"
        return f"{path}: unknown key; {hint}"
    if kind == "missing" and loc and isinstance(loc[-1], int):
        return f"{'.'.join(str(p) for p in loc[:-1])}: too few items (item {loc[-1]} missing)"
    if kind == "too_long":
        return f"{path}: too many items, got {value!r}"
    msg = str(err["msg"])
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    msg = msg.replace("Input should be", "must be")
    if not loc:  # a check across sections (the profile's own validator) names its fields itself
        return msg
    if "got" not in msg and kind != "missing":
        msg = f"{msg}, got {value!r}"
    return f"{path}: {msg}"


def build_profile(data: dict[str, Any]) -> Profile:
    """Validate a nested mapping into a :class:`Profile` or raise :class:`ConfigError`."""
    try:
        return Profile.model_validate(_lists_to_tuples(data))
    except ValidationError as exc:
        raise ConfigError(_format_error(exc.errors()[0])) from None


def _lists_to_tuples(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _lists_to_tuples(v) for k, v in data.items()}
    if isinstance(data, list):
        return tuple(_lists_to_tuples(v) for v in data)
    return data


def load_profile(name_or_path: str = "default", overrides: dict[str, Any] | None = None) -> Profile:
    """Resolve a profile: built-in defaults < the named profile or file < ``overrides``.

    ``overrides`` may use dotted keys (``{"focus.gain_um": 10}``) or nested mappings.
    """
    path = _profile_path(name_or_path)
    data = _read_yaml(path)
    data.setdefault("name", path.stem)
    if overrides:
        data = deep_merge(data, dotted_to_nested(overrides))
    return build_profile(data)


def profile_to_dict(profile: Profile) -> dict[str, Any]:
    """A plain, JSON- and YAML-safe mapping of the resolved profile."""
    return _tuples_to_lists(profile.model_dump(mode="python"))


def profile_yaml(profile: Profile) -> str:
    """The resolved profile as YAML text (what a run directory's ``profile.yaml`` holds)."""
    return dump_yaml(profile_to_dict(profile))


def _tuples_to_lists(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _tuples_to_lists(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_tuples_to_lists(v) for v in data]
    return data


def parse_set_option(items: list[str]) -> dict[str, Any]:
    """Parse repeated ``--set key.path=value`` options; values are read as YAML scalars.

    Every number Python's ``float()`` reads is a number (``1e6``, ``1.0e1``): see
    :mod:`pcle_cli.profile.yaml_numbers`.
    """
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. --set focus.gain_um=10")
        key, _, raw = item.partition("=")
        try:
            out[key.strip()] = load_yaml(raw)
        except yaml.YAMLError:
            raise ConfigError(f"--set {item!r}: value is not valid YAML") from None
    return out
