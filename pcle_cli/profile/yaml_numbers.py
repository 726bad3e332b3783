"""YAML reading with every number Python's ``float()`` reads: ``1e6``, ``1.0e1``, ``1_000.5``, ``inf``, ``nan``; and YAML writing.

PyYAML resolves plain scalars by the YAML 1.1 rules, whose float pattern needs a dot and a
signed exponent: ``1e6`` and ``1.0e1`` stay strings there, and a profile key set to them
would be refused as "not a valid number". :class:`NumberLoader` adds a resolver for the
float forms ``float()`` accepts; ints, booleans, nulls and quoted strings resolve as before.
Non-finite values are then refused by the profile's validation, with the key named.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

_DIGITS = r"[0-9](?:_?[0-9])*"
#: The plain scalars that ``float()`` reads (case-insensitive exponents, inf/infinity/nan, underscores).
FLOAT_PATTERN = re.compile(
    rf"""^[-+]?(?:(?:{_DIGITS}(?:\.(?:{_DIGITS})?)?|\.{_DIGITS})(?:[eE][-+]?{_DIGITS})?|inf|infinity|nan)$""",
    re.IGNORECASE | re.VERBOSE,
)


class NumberLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also resolves every ``float()`` number (see the module docstring)."""


#: The same loader on libyaml's parser when PyYAML was built with it (about 8x faster on a
#: profile: 1.7 against 13 ms). Resolvers and constructors are PyYAML's own Python classes in
#: both, so they give the same objects (tests/test_profile.py checks the built-in profiles).
CNumberLoader: type | None = None
if getattr(yaml, "__with_libyaml__", False):
    class CNumberLoader(yaml.CSafeLoader):  # type: ignore[no-redef]
        """:class:`NumberLoader` on libyaml's parser."""


def _construct_float(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> float:
    text = loader.construct_scalar(node)
    try:
        return float(str(text).replace("_", ""))
    except ValueError:  # YAML 1.1 forms float() does not read: .inf, .nan, 1:30 (base 60)
        return yaml.SafeLoader.construct_yaml_float(loader, node)


for _loader in (NumberLoader, CNumberLoader):
    if _loader is not None:
        _loader.add_implicit_resolver("tag:yaml.org,2002:float", FLOAT_PATTERN, list("-+0123456789.iInN"))
        _loader.add_constructor("tag:yaml.org,2002:float", _construct_float)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` with :class:`NumberLoader` (on libyaml's parser when there is one)."""
    return yaml.load(text, Loader=CNumberLoader or NumberLoader)  # noqa: S506 - SafeLoader subclasses


def dump_yaml(data: Any) -> str:
    """``yaml.safe_dump(data, sort_keys=False)``, on libyaml's emitter when PyYAML was built with it.

    The representer is PyYAML's Python ``SafeRepresenter`` in both, so numbers are formatted
    alike; the two emitters gave the same text for every built-in profile and every participant
    profile of a study (``tests/test_profile.py``), so a run's ``profile.yaml`` does not depend on
    which one wrote it. About 4x faster on a profile (2.7 against 11.3 ms; issue 15, eighteenth
    round: a study writes one per trial).
    """
    dumper = yaml.CSafeDumper if getattr(yaml, "__with_libyaml__", False) else yaml.SafeDumper
    return yaml.dump(data, Dumper=dumper, sort_keys=False)
