"""benchmarks/ scripts use the packages as a user would (docs/architecture.md, "Which package
may import which"): no sys.path edits, no private (underscore) names of our modules."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = sorted((ROOT / "benchmarks").glob("*.py"))


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def problems(source: str) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and node.attr == "path" and isinstance(node.value, ast.Name) \
                and node.value.id == "sys":
            found.append(f"line {node.lineno}: sys.path")
        elif isinstance(node, ast.ImportFrom):
            found += [f"line {node.lineno}: imports {a.name}" for a in node.names if _private(a.name)]
            if node.module and any(_private(p) for p in node.module.split(".")):
                found.append(f"line {node.lineno}: imports from {node.module}")
        elif isinstance(node, ast.Import):
            found += [f"line {node.lineno}: imports {a.name}" for a in node.names if any(_private(p) for p in a.name.split("."))]
        elif isinstance(node, ast.Attribute) and _private(node.attr) and \
                not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
            found.append(f"line {node.lineno}: reads .{node.attr} of another object")
    return sorted(found, key=lambda s: int(s.split(":")[0].split()[1]))


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_benchmark_scripts_use_public_names_only(script):
    assert problems(script.read_text(encoding="utf-8")) == []


def test_the_check_catches_each_kind():
    src = ("import sys\nsys.path.insert(0, '.')\nfrom bench.bench_report import _versions\n"
           "import export._hidden\nagent._next_setpoint = 1\nself._mine = 2\n")
    assert problems(src) == ["line 2: sys.path", "line 3: imports _versions", "line 4: imports export._hidden",
                             "line 5: reads ._next_setpoint of another object"]
