"""The layering of the code, read statically: no module imports one in a higher layer, directly
or through another module, counting imports inside functions; the two processes never reach
each other.  A process talks to the other only over MAVLink (see DESIGN.md).

Layers, bottom to top:

0. shared ground: maths, configuration, the MAVLink link and transport, the shared protocol
   pieces (parameters, commands, streams) and shared option definitions;
1. the mixer (airframe, allocation, motors);
2. the two processes, ``companion`` and ``sitl_plant``, which never import each other;
3. the command line and orchestration: anything that imports both processes.

Every module of ours has an entry in LAYERS below (a package move renames entries); a module
that is not classified fails the test, which asks for its layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("eigenquad", "mixer", "companion", "sitl_plant")

# module -> layer; "pkg.*" classifies every module of a package not named explicitly.
LAYERS = {
    "eigenquad": 0,  # the package itself (its __init__)
    "eigenquad.quaternion": 0,
    "eigenquad.config": 0,
    "eigenquad.environment": 0,
    "eigenquad.samples": 0,
    "eigenquad.link": 0,
    "eigenquad.transport": 0,
    "eigenquad.scenario": 0,
    "eigenquad.options": 0,
    "eigenquad.params": 0,
    "eigenquad.commands": 0,
    "eigenquad.streams": 0,
    "eigenquad.signing": 0,
    "eigenquad.tlog_frames": 0,
    "eigenquad.flightlog": 0,
    "eigenquad.flightlog_tlog": 0,
    "eigenquad.flightlog_ulog": 0,
    "eigenquad.flightlog_dataflash": 0,
    "mixer.*": 1,
    "companion.*": 2,
    "sitl_plant.*": 2,
    "eigenquad.cli": 3,
    "eigenquad.sim": 3,
    "eigenquad.fly": 3,
    "eigenquad.metrics": 3,
    "eigenquad.bench_control": 3,
    "eigenquad.bench_fixes": 3,
    "eigenquad.bench_sitl": 3,
    "eigenquad.startup_bound": 3,
    "eigenquad.transport_bound": 3,
    "eigenquad.bench_recovery": 3,
    "eigenquad.bench_campaign": 3,
    "eigenquad.campaign": 3,
    "eigenquad.campaign_run": 3,
    "eigenquad.campaign_report": 3,
    "eigenquad.describe": 3,
    "eigenquad.replay": 3,
    "eigenquad.replay_controller": 3,
    "eigenquad.replay_plant": 3,
    "eigenquad.bench_replay": 3,
}
# Packages of layer 2 that must not reach each other, directly or through anything.
PROCESSES = ("companion", "sitl_plant")


def layer_of(module: str) -> int | None:
    """The layer of a module of ours from LAYERS (None: not classified)."""
    if module in LAYERS:
        return LAYERS[module]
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
    assert not unknown, (f"modules without a layer: {', '.join(unknown)}; add each to LAYERS in "
                         "tests/test_layers.py (0 shared ground, 1 mixer, 2 a process, 3 the "
                         "command line and anything that imports both processes)")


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
