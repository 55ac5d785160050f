"""The layering of the code, read statically: no module imports one in a higher layer, directly
or through another module, counting imports inside functions; the two processes never reach
each other.  A process talks to the other only over MAVLink (see DESIGN.md).

Layers, bottom to top:

0. shared ground: maths, configuration, the MAVLink link and transport, the shared protocol
   pieces (parameters, commands, streams) and shared option definitions;
1. the mixer (airframe, allocation, motors);
2. the two processes, ``companion`` and ``sitl_plant``, which never import each other;
3. the command line and orchestration: anything that imports both processes.

Each package is one layer (LAYERS below); a package that is not classified fails the test, which
asks for its layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("eigenquad_core", "mixer", "companion", "sitl_plant", "eigenquad")

# A package is one layer: the layering of modules is then also a layering of packages, so no
# package imports one that imports it back (mixer once imported eigenquad.config while eigenquad
# imported mixer).  "pkg.*" classifies every module of a package.
LAYERS = {
    "eigenquad_core.*": 0,
    "mixer.*": 1,
    "companion.*": 2,
    "sitl_plant.*": 2,
    "eigenquad.*": 3,
}
# Packages of layer 2 that must not reach each other, directly or through anything.
PROCESSES = ("companion", "sitl_plant")


def layer_of(module: str) -> int | None:
    """The layer of a module of ours from LAYERS (None: not classified)."""
    return LAYERS.get(module.split(".")[0] + ".*")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _ours(name: str, modules: set[str]) -> str | None:
    """The module of ours an imported name refers to: itself, or its longest known prefix
    (``from pkg import name`` names a module or an attribute of pkg)."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(path: Path, module: str, modules: set[str]) -> set[str]:
    """Modules of ours that ``module`` imports anywhere in its source (module level, inside
    functions and classes), relative imports resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                head = parts[:len(parts) - node.level + 1]
                base = ".".join(head + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names] + [base]
        for name in names:
            target = _ours(name, modules)
            if target is not None and target != module:
                found.add(target)
    return found


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    modules = set(files)
    return {m: _imports(p, m, modules) for m, p in files.items()}


GRAPH = _graph()


def _chains(start: str) -> dict[str, list[str]]:
    """Every module reachable from ``start``, with one shortest import chain to it."""
    chains = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for m in frontier:
            for dep in sorted(GRAPH[m]):
                if dep not in chains:
                    chains[dep] = chains[m] + [dep]
                    nxt.append(dep)
        frontier = nxt
    return chains


def test_every_module_has_a_layer():
    unknown = sorted(m for m in GRAPH if layer_of(m) is None)
    assert not unknown, (f"modules without a layer: {', '.join(unknown)}; add the package to "
                         "LAYERS in tests/test_layers.py (0 shared ground, 1 mixer, 2 a process, "
                         "3 the command line and anything that imports both processes)")


def test_the_graph_sees_imports_inside_functions():
    # eigenquad.cli imports eigenquad.sim only inside _run_sim, and sim imports the plant.
    assert "eigenquad.sim" in GRAPH["eigenquad.cli"]
    assert "sitl_plant.plant" in _chains("eigenquad.sim")


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_no_module_reaches_a_higher_layer(module):
    own = layer_of(module)
    if own is None:
        pytest.skip("not classified (see test_every_module_has_a_layer)")
    higher = {dep: chain for dep, chain in _chains(module).items()
              if (layer_of(dep) if layer_of(dep) is not None else -1) > own}
    assert not higher, "\n".join(
        f"layer {own} module {module} reaches layer {layer_of(dep)} module {dep}: "
        + " -> ".join(chain) for dep, chain in sorted(higher.items()))


@pytest.mark.parametrize("process", PROCESSES)
def test_processes_never_reach_each_other(process):
    others = tuple(p for p in PROCESSES if p != process)
    bad = []
    for module in GRAPH:
        if module.split(".")[0] != process:
            continue
        for dep, chain in _chains(module).items():
            if dep.split(".")[0] in others:
                bad.append(" -> ".join(chain))
    assert not bad, f"{process} reaches another process:\n" + "\n".join(sorted(bad))
