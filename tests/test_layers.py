"""The layer rule: no import runs upward, and no two modules import each other.

The folders of ``pcle_cli`` read like the block diagram of ``docs/architecture.md``. Each
module belongs to one layer, and may import only from its own layer and from the layers that
:data:`MAY_IMPORT` lists for it. Imports inside functions count as well: a lazy import that
runs upward is still an upward dependency.

::

    base (errors, atomic, profile, plots, jit, cache_dir, environment, frozen)
      < focus < control < frameworks
      focus < sim;  control, sim < operator
      frameworks, sim, operator < trial < studies
      trial < interactive;  trial < bench;  trial < ros
      studies, interactive, bench, ros < commands < cli

The test parses every module with :mod:`ast`, so it needs no import of the package.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pcle_cli"

#: Layer of each top-level name under ``pcle_cli`` (a module or a subpackage).
LAYER_OF: dict[str, str] = {
    "__init__": "base", "errors": "base", "atomic": "base", "profile": "base", "plots": "base", "jit": "base",
    "cache_dir": "base", "environment": "base", "frozen": "base",
    "focus": "focus", "control": "control", "frameworks": "frameworks",
    "sim": "sim", "operator": "operator",
    "trial": "trial", "studies": "studies", "interactive": "interactive", "bench": "bench",
    "ros": "ros",
    "commands": "commands", "cli": "cli", "__main__": "cli",
}

_BELOW_TRIAL = {"base", "focus", "control", "frameworks", "sim", "operator"}

#: The layers each layer may import from, besides itself.
MAY_IMPORT: dict[str, set[str]] = {
    "base": set(),
    "focus": {"base"},
    "control": {"base", "focus"},
    "frameworks": {"base", "focus", "control"},
    "sim": {"base", "focus"},
    "operator": {"base", "focus", "control", "sim"},
    "trial": set(_BELOW_TRIAL),
    "studies": _BELOW_TRIAL | {"trial"},
    "interactive": _BELOW_TRIAL | {"trial"},
    "bench": _BELOW_TRIAL | {"trial"},
    "ros": _BELOW_TRIAL | {"trial"},
    "commands": _BELOW_TRIAL | {"trial", "studies", "interactive", "bench", "ros"},
    "cli": _BELOW_TRIAL | {"trial", "studies", "interactive", "bench", "ros", "commands"},
}


def _module_name(path: Path, root: Path = PACKAGE) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, root: Path = PACKAGE) -> set[str]:
    """Every ``pcle_cli`` module that ``path`` imports, anywhere in the file."""
    this = _module_name(path, root)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "pcle_cli")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "pcle_cli":
                continue
            out.add(mod)
            # ``from pcle_cli.x import y`` may name the submodule pcle_cli.x.y
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                if (root.parent / Path(*sub.split("."))).with_suffix(".py").exists() or \
                        (root.parent / Path(*sub.split(".")) / "__init__.py").exists():
                    out.add(sub)
    out.discard(this)
    return out


def _graph() -> dict[str, set[str]]:
    return {_module_name(p): _imports(p) for p in sorted(PACKAGE.rglob("*.py"))}


def _layer(module: str) -> str:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    return LAYER_OF[top]


def test_every_module_has_a_layer() -> None:
    missing = sorted({m.split(".")[1] for m in _graph() if "." in m} - set(LAYER_OF))
    assert not missing, f"give these a layer in LAYER_OF: {missing}"


def test_no_import_runs_upward() -> None:
    bad = []
    for mod, deps in _graph().items():
        for dep in sorted(deps):
            src, dst = _layer(mod), _layer(dep)
            if dst != src and dst not in MAY_IMPORT[src]:
                bad.append(f"{mod} ({src}) imports {dep} ({dst})")
    assert not bad, "imports that run upward:\n" + "\n".join(bad)


def test_no_circular_imports() -> None:
    """No cycle between modules, package ``__init__`` files included."""
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if d not in graph:
                continue
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "circular imports:\n" + "\n".join(cycles)


def test_the_rule_catches_a_lazy_upward_import(tmp_path: Path) -> None:
    """The checker itself: a relative and a lazy import from focus into trial are both found."""
    pkg = tmp_path / "pcle_cli"
    (pkg / "focus").mkdir(parents=True)
    (pkg / "trial").mkdir()
    for f in (pkg / "__init__.py", pkg / "focus" / "__init__.py", pkg / "trial" / "__init__.py", pkg / "trial" / "loop.py",
              pkg / "focus" / "cr.py"):
        f.write_text("")
    mod = pkg / "focus" / "bad.py"
    mod.write_text("from . import cr\n\ndef f():\n    from pcle_cli.trial import loop\n    return loop\n")
    deps = _imports(mod, pkg)
    assert {"pcle_cli.focus.cr", "pcle_cli.trial", "pcle_cli.trial.loop"} <= deps
    assert any(_layer(d) not in MAY_IMPORT[_layer("pcle_cli.focus.bad")] | {"focus"} for d in deps)
