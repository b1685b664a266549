"""mission/ is the leaf of the package map (docs/mission.md, "Layout"): it imports nothing of
ours and its modules import each other without a cycle, counting imports inside functions
and under TYPE_CHECKING (ast, not the runtime import system, so a lazy import cannot hide one)."""
from __future__ import annotations

import ast
from pathlib import Path

import mission

PACKAGE = Path(mission.__file__).parent
OURS = {"wire", "onboard", "sitl_bridge", "ground", "trainer", "export", "bench", "modn", "benchmarks"}


def _imports(path: Path) -> set[str]:
    """Modules of mission/ (short names) and our other top-level packages that ``path`` imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:  # from . import x / from .x import y
                if node.module:
                    found.add(node.module.split(".")[0])
                else:
                    found.update(alias.name for alias in node.names)
            elif node.module:
                parts = node.module.split(".")
                found.add(parts[1] if parts[0] == "mission" and len(parts) > 1 else parts[0])
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                found.add(parts[1] if parts[0] == "mission" and len(parts) > 1 else parts[0])
    return found


def _graph() -> dict[str, set[str]]:
    modules = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__"}
    return {p.stem: _imports(p) & modules for p in PACKAGE.glob("*.py") if p.stem != "__init__"}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return (path + [node])[(path + [node]).index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt, path + [node])):
                return found
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (found := visit(start, [])):
            return found
    return None


def test_mission_imports_nothing_of_ours():
    for path in PACKAGE.glob("*.py"):
        assert not _imports(path) & OURS, f"{path.name} imports {sorted(_imports(path) & OURS)}"


def test_mission_modules_have_no_import_cycle():
    assert _cycle(_graph()) is None, " -> ".join(_cycle(_graph()))


def test_the_cycle_finder_sees_a_function_level_cycle(tmp_path):
    # the cycle that was there: scenario -> safety (inside a method) -> env -> scenario
    graph = {"scenario": {"safety"}, "safety": {"env"}, "env": {"scenario"}, "grid": set()}
    cycle = _cycle(graph)
    assert cycle[0] == cycle[-1] and set(cycle) == {"scenario", "safety", "env"} and len(cycle) == 4
    src = tmp_path / "x.py"
    src.write_text("def f():\n    from .safety import home_action_table\n")
    assert _imports(src) == {"safety"}
