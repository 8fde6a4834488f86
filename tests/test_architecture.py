"""The package's layers (docs/architecture.md): imports only go downwards, there is no import
cycle, no function-level import of a package module, no private name imported across modules, and
``native`` is the only importer of the C++ extension."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import optistrain

ROOT = Path(optistrain.__file__).parent

# Layer of each top-level part of the package; a module may import only from its own layer or below.
LAYERS = {"version": 0, "settings": 0, "native": 0, "_core": 0, "synthetic": 1, "data": 1, "io": 2,
          "analysis": 3, "app": 4, "__init__": 5, "__main__": 5}


def modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__" and len(parts) > 1:
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = modules()


def resolve(module: str, node: ast.ImportFrom) -> list[str]:
    """The package modules an ImportFrom node refers to (module names relative to the package)."""
    path = MODULES[module]
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    if node.level == 0:
        if not (node.module or "").startswith("optistrain"):
            return []
        base = (node.module or "").split(".")[1:]
    else:
        base = package[: len(package) - (node.level - 1)] + ((node.module or "").split(".") if node.module else [])
    targets = []
    for alias in node.names:
        candidate = ".".join(base + [alias.name])
        targets.append(candidate if candidate in MODULES or alias.name == "_core" else ".".join(base))
    return [t for t in targets if t]


def imports_of(module: str):
    """(target module, imported name, line, at module level?) for every package import."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            for target, alias in zip(resolve(module, node), node.names):
                yield target, alias.name, node.lineno, id(node) in top or _in_guard(tree, node)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("optistrain"):
                    yield ".".join(alias.name.split(".")[1:]), alias.name, node.lineno, id(node) in top


def _in_guard(tree: ast.Module, node) -> bool:
    # imports inside a module-level `if`/`try` (version switches) count as module level
    return any(isinstance(top, (ast.If, ast.Try)) and node in ast.walk(top) for top in tree.body)


def layer(module: str) -> int:
    return LAYERS[module.split(".")[0]]


def test_every_module_has_a_layer():
    assert set(m.split(".")[0] for m in MODULES) <= set(LAYERS), set(m.split(".")[0] for m in MODULES) - set(LAYERS)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_downwards_only(module):
    for target, name, line, _ in imports_of(module):
        if module in ("__init__", "__main__"):
            continue
        assert layer(target) <= layer(module), f"{module}:{line} imports {target} (layer {layer(target)} > " \
                                               f"{layer(module)})"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_function_level_package_imports_and_no_private_names(module):
    for target, name, line, at_top in imports_of(module):
        if module == "__init__" and target == "synthetic":
            continue  # the lazy import of the generator, on purpose
        assert at_top, f"{module}:{line} imports {target} inside a function"
        if name != "_core":
            assert not name.startswith("_") or name == "__version__", f"{module}:{line} imports private {name}"


def test_only_native_imports_the_extension():
    importers = {m for m in MODULES for target, name, _, _ in imports_of(m) if name == "_core" or target == "_core"}
    assert importers == {"native"}


def test_no_import_cycles():
    graph = {m: {t for t, _, _, _ in imports_of(m) if t in MODULES and t != m} for m in MODULES}
    # a package __init__ importing its own submodules is not a cycle through them
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for t in graph[m]:
            if t == "" or m == "" or t.startswith(m + ".") and MODULES[m].name == "__init__.py":
                continue
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack + [m, t]))
            if state.get(t) is None:
                visit(t, stack + [m])
        state[m] = 2

    for m in graph:
        if m not in ("__init__", "__main__") and state.get(m) is None:
            visit(m, [])


def test_synthetic_is_imported_only_when_used():
    import subprocess
    import sys

    code = "import sys, optistrain; print('optistrain.synthetic' in sys.modules); optistrain.synthetic; " \
           "print('optistrain.synthetic' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "True"]
