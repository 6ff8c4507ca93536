"""The package's layout rules (docs/ARCHITECTURE.md, "Layers"): imports point down the layers,
no import circles, no private name used outside its module, no function-local imports of the
package's own modules (they hid circles before)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "toonface"

# lower number = lower layer; a module may import only from its own layer or below
LAYERS = {
    "version": 0, "types": 0, "errors": 0,
    "io": 1, "geom": 1, "landmarks": 2, "render": 2,
    "stylize": 3, "fit": 3,
    "templates": 4,
    "avatar": 5, "avatar_import": 6, "pipeline": 6,
    "apps": 7, "__init__": 8, "__main__": 8,
}


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer_of(module: str) -> int:
    parts = module.split(".")
    key = parts[1] if len(parts) > 1 else "__init__"
    return LAYERS[key]


def package_imports(tree: ast.AST):
    """(imported module, names, lineno, at module level) for each import of toonface itself."""
    top_level = {id(n) for n in getattr(tree, "body", [])}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "toonface":
            yield node.module, [a.name for a in node.names], node.lineno, id(node) in top_level
        elif isinstance(node, ast.ImportFrom) and node.level:
            yield "." * node.level + (node.module or ""), [a.name for a in node.names], node.lineno, id(node) in top_level
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "toonface":
                    yield a.name, [], node.lineno, id(node) in top_level


def all_modules():
    return {module_name(p): ast.parse(p.read_text(), str(p)) for p in sorted(SRC.rglob("*.py"))}


MODULES = all_modules()


def resolve(target: str, names: list[str]) -> list[str]:
    """The package modules an import statement loads (``from toonface.x import y`` may name a
    submodule y)."""
    out = [target]
    for n in names:
        if f"{target}.{n}" in MODULES:
            out.append(f"{target}.{n}")
    return out


def test_no_relative_imports_and_no_function_local_package_imports():
    bad = []
    for mod, tree in MODULES.items():
        for target, names, line, top in package_imports(tree):
            if target.startswith("."):
                bad.append(f"{mod}:{line} relative import {target}")
            elif not top and mod != "toonface.__main__":
                bad.append(f"{mod}:{line} function-local import of {target}")
    assert not bad, "\n".join(bad)


def test_imports_point_down_the_layers():
    bad = []
    for mod, tree in MODULES.items():
        for target, names, line, _ in package_imports(tree):
            for dep in resolve(target, names):
                if dep == "toonface" or dep not in MODULES:
                    continue
                if layer_of(dep) > layer_of(mod):
                    bad.append(f"{mod}:{line} imports {dep} from a higher layer")
    assert not bad, "\n".join(bad)


def test_no_import_circles():
    graph = {mod: set() for mod in MODULES}
    for mod, tree in MODULES.items():
        for target, names, _, _ in package_imports(tree):
            for dep in resolve(target, names):
                if dep in MODULES and dep != mod and dep != "toonface":
                    graph[mod].add(dep)
    # packages import nothing but their own modules' names here: treat a package's __init__ as
    # depending on what it imports, as any module
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "\n".join(cycles)


def test_no_private_names_across_modules():
    bad = []
    for mod, tree in MODULES.items():
        for target, names, line, _ in package_imports(tree):
            for n in names:
                if n.startswith("_") and not n.startswith("__"):
                    bad.append(f"{mod}:{line} imports private {target}.{n}")
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                base = node.value
                if isinstance(base, ast.Name) and base.id not in ("self", "cls") and base.id in _module_aliases(tree):
                    bad.append(f"{mod}:{node.lineno} uses private {base.id}.{node.attr}")
    assert not bad, "\n".join(bad)


def _module_aliases(tree) -> set[str]:
    """Local names bound to package modules (``from toonface.landmarks import topology as mpt``)."""
    names = set()
    for target, imported, _, _ in package_imports(tree):
        for n in imported:
            if f"{target}.{n}" in MODULES:
                names.add(n)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("toonface"):
            for a in node.names:
                if f"{node.module}.{a.name}" in MODULES and a.asname:
                    names.add(a.asname)
    return names


@pytest.mark.parametrize("package", sorted({m.split(".")[1] for m in MODULES if m.count(".") >= 2}))
def test_every_layer_is_known(package):
    assert package in LAYERS, f"toonface.{package} has no layer in tests/test_layout.py"
