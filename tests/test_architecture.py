"""The architecture rules of docs/architecture.md, checked on the source.

* The package layering: every import between units of ``src/cadless`` (a subpackage or a
  top-level module), counting function-local and ``TYPE_CHECKING`` imports, goes to a
  unit of the same or a lower layer, and the unit graph has no cycle.
* No function over 80 lines, but for the known offenders below, each at most its length
  today (the list only shrinks).
"""

from __future__ import annotations

import ast
import collections
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "cadless"

#: Layers, lowest first (docs/architecture.md "Import rules"); a unit may import units of
#: its own layer or below, never above. Top-level modules not named here are core (layer 0).
LAYERS: dict[str, int] = {
    "cadless.robot": 1,
    "cadless.scan": 2, "cadless.segment": 2,
    "cadless.select": 3, "cadless.poses": 3, "cadless.fuse": 3,
    "cadless.toolpath": 4, "cadless.evaluate": 4, "cadless.gaps": 4,
    "cadless.config": 5,
    "cadless.configdoc": 6, "cadless.report": 6,
    "cadless.pipeline": 7, "cadless.export": 7, "cadless.benchmark": 7, "cadless.view": 7,
    "cadless.live": 7, "cadless.batch": 7, "cadless.serve": 7, "cadless.rescan": 7, "cadless.scan_until": 7,
    "cadless.cli": 8, "cadless.cli_service": 8, "cadless.cli_rescan": 8, "cadless.cli_choices": 8,
    "cadless.fuzz": 9,   # drives the command line
}
APP_LAYER = 7

#: Functions over 80 lines today, with their length: split them (then drop the entry).
KNOWN_LONG: dict[str, int] = {}
MAX_FUNCTION_LINES = 80


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _unit(module: str) -> str:
    """``cadless.toolpath.plan`` -> ``cadless.toolpath``; ``cadless.geometry`` stays."""
    return ".".join(module.split(".")[:2])


def _imports() -> dict[str, set[str]]:
    """Module -> the cadless modules it imports anywhere in its body."""
    modules = {_module_name(p): p for p in PKG.rglob("*.py")}
    out: dict[str, set[str]] = collections.defaultdict(set)
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("cadless"):
                for alias in node.names:  # "from cadless import o3d_lazy" names a module
                    sub = f"{node.module}.{alias.name}"
                    out[name].add(sub if sub in modules else node.module)
            elif isinstance(node, ast.Import):
                out[name].update(a.name for a in node.names if a.name.startswith("cadless"))
    return out


def _unit_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = collections.defaultdict(set)
    for src, targets in _imports().items():
        for dst in targets:
            if dst != "cadless" and src != "cadless" and _unit(src) != _unit(dst):
                graph[_unit(src)].add(_unit(dst))
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (its nodes in order), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state and (found := visit(w)) is not None:
                return found
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state and (found := visit(v)) is not None:
            return found
    return None


def test_no_import_cycle_between_packages():
    cycle = _cycle(_unit_graph())
    assert cycle is None, "import cycle between packages (function-local imports count): " + " -> ".join(cycle)


def test_imports_follow_the_layers():
    bad = sorted(f"{src} (layer {LAYERS.get(src, 0)}) imports {dst} (layer {LAYERS.get(dst, 0)})"
                 for src, targets in _unit_graph().items() for dst in targets
                 if LAYERS.get(dst, 0) > LAYERS.get(src, 0))
    assert not bad, "imports against docs/architecture.md's layers:\n" + "\n".join(bad)


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_library_code_does_not_import_the_application():
    """Nothing below the application layer imports pipeline, cli, view, bench or fuzz."""
    app = {u for u, layer in LAYERS.items() if layer >= APP_LAYER}
    bad = sorted(f"{src} -> {dst}" for src, targets in _unit_graph().items() if LAYERS.get(src, 0) < APP_LAYER
                 for dst in targets if dst in app)
    assert not bad, bad


def _long_functions() -> dict[str, int]:
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    out[f"{path.relative_to(PKG).as_posix()}:{node.name}"] = lines
    return out


def test_no_new_function_over_80_lines():
    long = _long_functions()
    new = {k: v for k, v in long.items() if k not in KNOWN_LONG}
    grown = {k: (v, KNOWN_LONG[k]) for k, v in long.items() if k in KNOWN_LONG and v > KNOWN_LONG[k]}
    assert not new, f"functions over {MAX_FUNCTION_LINES} lines (split them): {new}"
    assert not grown, f"known long functions that grew (lines now, then): {grown}"


def test_the_known_long_list_is_current():
    """An entry that was split (or renamed) leaves the list, so that it keeps shrinking."""
    gone = sorted(set(KNOWN_LONG) - set(_long_functions()))
    assert not gone, f"no longer over {MAX_FUNCTION_LINES} lines: drop them from KNOWN_LONG: {gone}"


@pytest.mark.parametrize("module", ["cadless.trajectory", "cadless.jobspec", "cadless.camera", "cadless.spatial",
                                    "cadless.geometry", "cadless.errors", "cadless.safeio"])
def test_leaf_modules_import_only_core(module):
    """The types between stages live in leaves that import no stage package."""
    stages = {u for u, layer in LAYERS.items() if layer > 0}
    bad = sorted(d for d in _imports()[module] if _unit(d) in stages)
    assert not bad, f"{module} imports stage modules {bad}"


#: Files whose function-local imports need no comment each: cli.py defers every command's
#: modules to when it runs (its module docstring says so); the others are owned elsewhere.
UNCOMMENTED_IMPORTS_OK = ("cli.py",
                          "robot/execution/")                  # issue 14 (helper collide)


def test_every_deferred_import_says_why():
    """A function-local import is for start-up time (or an optional extra): one comment says so,
    on its line, above it, or on another line of its block of imports."""
    bare = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).as_posix()
        if rel.startswith(UNCOMMENTED_IMPORTS_OK):
            continue
        src = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(src), str(path))):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)):
                    first, last = sub.lineno - 1, sub.end_lineno - 1
                    while first > 0 and src[first - 1].lstrip().startswith(("import ", "from ")):
                        first -= 1
                    while last + 1 < len(src) and src[last + 1].lstrip().startswith(("import ", "from ")):
                        last += 1
                    block = src[first - 1:last + 1]
                    if not any("#" in line for line in block):
                        bare.append(f"{rel}:{sub.lineno}: {src[sub.lineno - 1].strip()}")
    assert not bare, "function-local imports without a reason (move them up, or say why):\n" + "\n".join(bare)
