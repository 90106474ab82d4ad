"""The package layers (docs/architecture.md): no package imports one in a higher layer, and the
package import graph has no cycle.

Every ``import``/``from ... import`` in ``src/accmocap`` is read with :mod:`ast`, including the ones
inside functions (a lazy import is still a dependency) and under ``if TYPE_CHECKING``.  A package is
the first name below ``accmocap`` (``accmocap/errors.py`` is the package ``errors``; the top-level
``accmocap/__init__.py`` is the public API, ``accmocap``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "accmocap"

# Bottom to top.  A package may import packages of its own layer or lower ones; the graph must stay
# acyclic, which inside a layer the cycle check guards.  The README's stage table names this order.
LAYERS: list[tuple[str, set[str]]] = [
    ("foundation", {"errors", "flags", "_version", "_optional", "_jit"}),
    ("body model", {"model"}),
    ("kinematics", {"kinematics"}),
    ("solver kernels and file formats", {"angles", "io"}),
    ("fusion, simulation, metrics and plots, export", {"fuse", "simulate", "report", "export"}),
    ("capture methods, human motion, calibration", {"methods", "separate", "estimate", "humanmotion",
                                                    "calibrate"}),
    ("motion resolver", {"motions"}),
    ("pipeline", {"capture"}),
    ("streaming, live view, batch", {"stream", "live", "batch"}),
    ("experiments and diagnostics", {"experiments"}),
    ("public API", {"accmocap"}),
    ("command line", {"cli", "__main__"}),
]
LAYER_OF = {pkg: i for i, (_, pkgs) in enumerate(LAYERS) for pkg in pkgs}


def package_of(module: str) -> str:
    """``accmocap.io.tables`` -> ``io``; ``accmocap`` -> ``accmocap``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "accmocap"


def module_name(path: Path, src: Path = SRC) -> tuple[str, bool]:
    """Dotted name of a source file and whether it is a package's ``__init__``."""
    rel = path.relative_to(src.parent).with_suffix("")
    parts = list(rel.parts)
    is_pkg = parts[-1] == "__init__"
    if is_pkg:
        parts = parts[:-1]
    return ".".join(parts), is_pkg


def imported_modules(path: Path, src: Path = SRC) -> list[tuple[str, int]]:
    """(absolute accmocap module, line) for every import in one file."""
    name, is_pkg = module_name(path, src)
    package = name.split(".") if is_pkg else name.split(".")[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.split(".")[0] == "accmocap"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "accmocap":
                continue
            if target == "accmocap" or node.module is None:
                # ``from . import x`` / ``from .. import x``: x may be a subpackage
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    where = src.parent / Path(*sub.split("."))
                    is_module = where.is_dir() or where.with_suffix(".py").is_file()
                    out.append((sub if is_module else target, node.lineno))
            else:
                out.append((target, node.lineno))
    return out


def package_graph(src: Path = SRC) -> dict[str, dict[str, list[str]]]:
    """package -> imported package -> ["file:line", ...] (imports within a package left out)."""
    graph: dict[str, dict[str, list[str]]] = {}
    for path in sorted(src.rglob("*.py")):
        mod, _ = module_name(path, src)
        pkg = package_of(mod)
        graph.setdefault(pkg, {})
        for target, line in imported_modules(path, src):
            tpkg = package_of(target)
            if tpkg != pkg:
                graph[pkg].setdefault(tpkg, []).append(f"{path.relative_to(src.parent)}:{line}")
    return graph


def upward_imports(graph, layer_of) -> list[str]:
    bad = []
    for pkg, deps in graph.items():
        for dep, where in deps.items():
            if layer_of[dep] > layer_of[pkg]:
                bad.append(f"{pkg} (layer {layer_of[pkg]}) imports {dep} (layer {layer_of[dep]}) at "
                           + ", ".join(where))
    return bad


def find_cycle(graph) -> list[str] | None:
    """One cycle of the package graph as [a, b, ..., a], or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for dep in graph.get(node, {}):
            if state.get(dep) == 1:
                return stack[stack.index(dep):] + [dep]
            if state.get(dep) is None:
                found = visit(dep)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_every_package_has_a_layer():
    graph = package_graph()
    missing = sorted((set(graph) | {d for deps in graph.values() for d in deps}) - set(LAYER_OF))
    assert not missing, f"packages without a layer in tests/test_layers.py LAYERS: {missing}"


def test_no_upward_import():
    bad = upward_imports(package_graph(), LAYER_OF)
    assert not bad, "imports from a lower layer to a higher one:\n" + "\n".join(bad)


def test_no_import_cycle_between_packages():
    cycle = find_cycle(package_graph())
    assert cycle is None, "packages import each other: " + " -> ".join(cycle)


def test_the_checks_can_fail(tmp_path):
    """The walker on a made-up tree: a low package importing a high one (lazily, inside a function)
    is reported as upward, and two same-layer packages importing each other as a cycle."""
    root = tmp_path / "accmocap"
    for d in ("model", "capture", "fuse", "simulate"):
        (root / d).mkdir(parents=True)
        (root / d / "__init__.py").write_text("")
    (root / "__init__.py").write_text("")
    (root / "model" / "body.py").write_text("def f():\n    from ..capture import pipeline\n")
    (root / "fuse" / "a.py").write_text("from ..simulate import b\n")
    (root / "simulate" / "b.py").write_text("from accmocap.fuse import a\n")
    graph = package_graph(root)
    assert upward_imports(graph, LAYER_OF) == [
        "model (layer 1) imports capture (layer 7) at accmocap/model/body.py:2"]
    assert find_cycle(graph) in (["fuse", "simulate", "fuse"], ["simulate", "fuse", "simulate"])


def test_readme_names_the_layer_order():
    readme = (SRC.parents[1] / "README.md").read_text()
    for name, _ in LAYERS:
        assert name in readme, f"README.md's layer order does not name the layer '{name}'"


if __name__ == "__main__":   # print the graph: python tests/test_layers.py
    for pkg, deps in sorted(package_graph().items(), key=lambda kv: LAYER_OF.get(kv[0], -1)):
        print(f"{LAYER_OF.get(pkg)} {pkg}: {', '.join(sorted(deps))}")
    pytest.main([__file__, "-q"])
