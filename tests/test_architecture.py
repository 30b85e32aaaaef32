"""The import graph: arrows one way (docs/architecture.md, "Import rules").

Every module of the first-party packages is parsed with ``ast`` (imports inside functions and under
``TYPE_CHECKING`` count: a deferred import is still a dependency). ``pbss_engine.cli`` loads the
``pbss.plugins`` entry points of pyproject.toml, so it gets an edge to each plugin module: a plugin
that imports the module loading it closes a cycle.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pbss_engine", "pbss_viz", "pbss_ros", "grippers")
LOADER = "pbss_engine.cli"  # the module that loads the plugins
# where argparse may be imported: the command line layers
CLI_MODULES = ("pbss_engine.cli", "pbss_viz.cli", "pbss_ros.commands")


def module_files(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of ``packages`` under ``root``."""
    found = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The first-party module ``name`` refers to: itself, or the longest module prefix of it."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> dict[str, set[str]]:
    """First-party modules ``module`` imports -> the names of what it imports (``import x`` or
    ``from x import y``; ``from pkg import sub`` is an import of the submodule ``pkg.sub``); also
    third-party top-level names, under the key ``"<third>.NAME"``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: dict[str, set[str]] = {}
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = module.split(".")[: len(module.split(".")) - node.level + (1 if is_pkg else 0)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        for t in targets:
            hit = _resolve(t, modules)
            if hit is not None and hit != module:
                out.setdefault(hit, set()).add(t)
            elif hit is None:
                out.setdefault(f"<third>.{t.split('.')[0]}", set()).add(t)
    return out


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """module -> the first-party modules it imports (plus the plugin edges of ``LOADER``)."""
    modules = module_files(root, packages)
    graph = {m: {t for t in imports_of(m, p, modules) if not t.startswith("<third>.")} for m, p in modules.items()}
    pyproject = root / "pyproject.toml"
    if LOADER in graph and pyproject.is_file():
        eps = tomllib.loads(pyproject.read_text()).get("project", {}).get("entry-points", {})
        for target in eps.get("pbss.plugins", {}).values():
            hit = _resolve(target.split(":")[0], modules)
            if hit is not None:
                graph[LOADER].add(hit)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan), each as one cycle
    through it (``a -> b -> ... -> a``), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[set[str]] = []
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(graph) + 100))

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(_cycle_through(min(comp), graph, comp) for comp in comps)


def _cycle_through(start: str, graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A shortest cycle from ``start`` back to it inside ``comp`` (breadth first)."""
    prev: dict[str, str] = {}
    frontier, seen = [start], {start}
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    chain = [v]
                    while chain[-1] != start:
                        chain.append(prev[chain[-1]])
                    return [*reversed(chain), start]
                if w not in seen:
                    seen.add(w)
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"{start} is in a component without a cycle back to it")


GRAPH = import_graph(ROOT, PACKAGES)
MODULES = module_files(ROOT, PACKAGES)


def test_the_graph_sees_every_module_and_its_deferred_imports() -> None:
    assert {"pbss_engine.orchestration.run_folder", "pbss_engine.cli", "pbss_engine.cli.args", "pbss_viz.cli",
            "pbss_ros.commands", "grippers"} <= set(GRAPH)
    assert "pbss_engine.cli.progress" in GRAPH["pbss_engine.cli.args"]  # a function-level import
    assert {"pbss_viz.commands", "pbss_ros.commands"} <= GRAPH[LOADER]  # the plugin edges


def test_no_import_cycle() -> None:
    found = cycles(GRAPH)
    assert not found, "import cycles (move the shared name down into a module both can import):\n" + "\n".join(
        " -> ".join(c) for c in found)


def test_the_engine_never_imports_viz_or_ros() -> None:
    bad = sorted(f"{m} -> {t}" for m, ts in GRAPH.items() if m.split(".")[0] == "pbss_engine"
                 for t in ts if t.split(".")[0] in ("pbss_viz", "pbss_ros") and m != LOADER)
    assert not bad, bad
    # the loader's only way to them is the entry point, never an import statement
    direct = imports_of(LOADER, MODULES[LOADER], MODULES)
    assert not [t for t in direct if t.split(".")[0] in ("pbss_viz", "pbss_ros")]


def test_argparse_only_in_the_command_line_modules() -> None:
    bad = sorted(m for m, p in MODULES.items() if "<third>.argparse" in imports_of(m, p, MODULES)
                 and not any(m == c or m.startswith(c + ".") for c in CLI_MODULES))
    assert not bad, f"argparse outside the CLI layers {CLI_MODULES}: {bad}"


def test_plugins_use_the_cli_helpers_not_the_loader() -> None:
    """The plugins may use pbss_engine.cli.args / .progress / .output, never the parser or main."""
    for plugin in ("pbss_viz", "pbss_ros"):
        bad = sorted(m for m, ts in GRAPH.items() if m.split(".")[0] == plugin and LOADER in ts)
        assert not bad, bad


# -- the checker itself finds what it should ------------------------------------------------------


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


def test_a_cycle_through_a_function_level_import_is_found(tmp_path: Path) -> None:
    root = _package(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from pkg.b import f\n",
        "pkg/b.py": "def f():\n    from pkg import c\n",
        "pkg/c.py": "import typing\nif typing.TYPE_CHECKING:\n    from .a import X\n",
        "pkg/d.py": "from pkg import a\n",
    })
    graph = import_graph(root, ("pkg",))
    assert graph["pkg.b"] == {"pkg.c"} and graph["pkg.c"] == {"pkg.a"} and graph["pkg.d"] == {"pkg.a"}
    assert cycles(graph) == [["pkg.a", "pkg.b", "pkg.c", "pkg.a"]]


def test_no_cycle_in_a_one_way_package(tmp_path: Path) -> None:
    root = _package(tmp_path, {
        "pkg/__init__.py": "from pkg.a import x\n",
        "pkg/a.py": "import pkg.b as b\nx = b\n",
        "pkg/b.py": "import json\n",
    })
    assert cycles(import_graph(root, ("pkg",))) == []


@pytest.mark.parametrize("text", ["from . import b\n", "from .b import y\n", "import pkg.b.y\n"])
def test_relative_and_attribute_imports_resolve_to_the_module(tmp_path: Path, text: str) -> None:
    root = _package(tmp_path, {"pkg/__init__.py": "", "pkg/a.py": text, "pkg/b.py": "y = 1\n"})
    assert import_graph(root, ("pkg",))["pkg.a"] == {"pkg.b"}


# -- the stages: the engine drawn as layers, arrows pointing down only ------------------------------

# lowest first; a module may import modules of its own stage and of the stages before it. A stage is
# a subpackage of pbss_engine or a top-level module; ``metric.movement`` (the paper's score, which
# trials use to stop decided trials) sits below trials, the rest of ``metric`` (extension metrics,
# which read trajectories) above them. docs/architecture.md draws the same list.
STAGES = (
    "errors", "transforms", "progress", "fileio", "cache",  # cross-cutting
    "sim",  # the simulator interface and its backends
    "metric.movement",  # the paper's movement score
    "mesh", "gripper", "sampling",  # the inputs and candidates
    "trials",  # scene, protocol, runner: candidates -> trajectories
    "metric",  # extension metrics over trajectories
    "config",  # the run configuration (every stage's options)
    "io",  # every file format
    "orchestration",  # a run and a batch through the stages, where trials run
    "eval",  # evaluation of finished runs
    "api",  # the Python API
    "cli",  # the command line
)


def stage_of(module: str) -> str | None:
    """The stage of an engine module (None for the package root, a lazy facade of every stage)."""
    parts = module.split(".")
    if parts[0] != "pbss_engine" or len(parts) == 1:
        return None
    if ".".join(parts[1:3]) in STAGES:
        return ".".join(parts[1:3])
    return parts[1]


def test_every_engine_module_has_a_stage() -> None:
    missing = sorted(m for m in MODULES if stage_of(m) not in (*STAGES, None))
    assert not missing, f"modules outside the stages of {__name__}.STAGES (add the stage where it belongs): {missing}"


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """Every import of a module from a stage above its own, as ``a (stage) -> b (stage)``."""
    rank = {s: i for i, s in enumerate(STAGES)}
    out = []
    for m, ts in graph.items():
        sm = stage_of(m)
        for t in ts:
            st = stage_of(t)
            if sm in rank and st in rank and rank[st] > rank[sm]:
                out.append(f"{m} ({sm}) -> {t} ({st})")
    return sorted(out)


def test_the_stages_import_downwards_only() -> None:
    bad = upward_imports(GRAPH)
    assert not bad, "imports up the stages (docs/architecture.md):\n" + "\n".join(bad)


def test_the_stage_check_finds_an_upward_import() -> None:
    graph = {"pbss_engine.mesh.load": {"pbss_engine.trials.scene", "pbss_engine.errors"},
             "pbss_engine.trials.runner": {"pbss_engine.metric.movement"},
             "pbss_engine.metric.movement": {"pbss_engine.metric.hold"}}
    assert upward_imports(graph) == [
        "pbss_engine.mesh.load (mesh) -> pbss_engine.trials.scene (trials)",
        "pbss_engine.metric.movement (metric.movement) -> pbss_engine.metric.hold (metric)",
    ]
    assert stage_of("pbss_engine") is None and stage_of("pbss_engine.cli.commands.run") == "cli"
