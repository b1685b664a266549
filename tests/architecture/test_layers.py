"""The layers of docs/architecture.md, checked on the code: every import of every module
(module-level and inside functions, relative ones resolved) is read with ast; no arrow may go
against the allowed-imports table, no package may be in a cycle, and no module may be in an
import cycle with modules of its own package."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# package -> the packages of ours it may import (docs/architecture.md, "Which package may
# import which"). A package missing from the tree (e.g. wire/ or ground/ before they exist) is fine.
ALLOWED = {
    "mission": set(),
    "wire": {"mission"},
    "onboard": {"mission", "wire"},
    "sitl_bridge": {"mission", "wire"},
    "ground": {"mission", "wire", "onboard", "sitl_bridge"},
    "trainer": {"mission"},
    "export": {"mission", "trainer", "onboard"},
    "bench": {"mission", "wire", "onboard", "export"},
    "report": {"mission"},
    "adapters": {"mission"},
    "modn": {"mission", "wire", "onboard", "sitl_bridge", "ground", "trainer", "export", "bench", "report"},
}
PACKAGES = tuple(ALLOWED)

# What the companion install cannot hold (docs/architecture.md, "Layers"): base-station libraries.
BASE_STATION_ONLY = {"torch", "onnx", "onnxruntime", "matplotlib", "tqdm", "ray"}
NO_BASE_STATION = {"mission", "wire", "onboard"}

# Violations that today's code still has, each removed by a branch of the same restructuring
# step; the lead empties these after the merge (a listed violation that is gone fails too, so
# the lists cannot go stale).
KNOWN_ARROWS: set = set()
KNOWN_CYCLES: set = set()


# ---------------------------------------------------------------------------- reading imports
def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
           (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _walk_runtime(tree: ast.AST):
    """Every node, skipping `if TYPE_CHECKING:` bodies (those imports never run)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                stack.extend(child.orelse)
                continue
            stack.append(child)


def imports_of(path: Path, name: str, is_package: bool, known: set[str]) -> set[str]:
    """The modules of ours that the module `name` (file `path`) imports, wherever the import
    statement sits. `from a import b` names a.b when that is a module, else a."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    here = name if is_package else name.rpartition(".")[0]
    out: set[str] = set()
    for node in _walk_runtime(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here.split(".") if here else []
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            targets = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in known else stem for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # `import a.b.c` of a name inside a module, or not ours
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def third_party_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out = set()
    for node in _walk_runtime(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
    return out


def module_graph(root: Path, packages=PACKAGES) -> tuple[dict[str, set[str]], dict[str, Path]]:
    files = {}
    for pkg in packages:
        if (root / pkg / "__init__.py").is_file():
            for f in sorted((root / pkg).rglob("*.py")):
                files[module_name(f, root)] = f
    known = set(files)
    graph = {m: imports_of(f, m, f.name == "__init__.py", known) for m, f in files.items()}
    return graph, files


def package_of(module: str) -> str:
    return module.split(".")[0]


def cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """Strongly connected components with more than one node (Tarjan), or a self-loop."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
            if len(comp) > 1 or v in graph.get(v, ()):
                out.append(frozenset(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


# ---------------------------------------------------------------------------- the checks
@pytest.fixture(scope="module")
def graph():
    return module_graph(ROOT)


def test_no_arrow_against_the_layers(graph):
    modules, _ = graph
    bad = {(m, t) for m, targets in modules.items() for t in targets
           if package_of(t) != package_of(m) and package_of(t) not in ALLOWED[package_of(m)]}
    assert bad - KNOWN_ARROWS == set(), "imports against docs/architecture.md: " + \
        ", ".join(f"{m} -> {t}" for m, t in sorted(bad - KNOWN_ARROWS))
    assert KNOWN_ARROWS - bad == set(), f"fixed, take them off KNOWN_ARROWS: {sorted(KNOWN_ARROWS - bad)}"


def test_nothing_but_modn_imports_modn_or_ground(graph):
    modules, _ = graph
    bad = sorted((m, t) for m, ts in modules.items() for t in ts
                 if package_of(t) in ("modn", "ground") and package_of(m) not in ("modn", package_of(t)))
    assert bad == []


def test_packages_form_no_cycle(graph):
    modules, _ = graph
    packages: dict[str, set[str]] = {}
    for m, ts in modules.items():
        packages.setdefault(package_of(m), set()).update(package_of(t) for t in ts if package_of(t) != package_of(m))
    assert cycles(packages) == []


def test_no_import_cycle_inside_a_package(graph):
    modules, _ = graph
    inside = {m: {t for t in ts if package_of(t) == package_of(m)} for m, ts in modules.items()}
    found = set(cycles(inside))
    # a known cycle may shrink or split while it is being removed; it may not grow
    unknown = {c for c in found if not any(c <= k for k in KNOWN_CYCLES)}
    assert unknown == set(), "import cycles: " + "; ".join(" <-> ".join(sorted(c)) for c in unknown)
    gone = {k for k in KNOWN_CYCLES if not any(c <= k for c in found)}
    assert gone == set(), f"fixed, take them off KNOWN_CYCLES: {[sorted(k) for k in gone]}"


def test_the_companion_layers_use_no_base_station_library(graph):
    _, files = graph
    bad = {m: sorted(third_party_of(f) & BASE_STATION_ONLY) for m, f in files.items() if package_of(m) in NO_BASE_STATION}
    assert {m: libs for m, libs in bad.items() if libs} == {}


def test_the_table_is_the_one_in_docs_architecture():
    """The allowed-imports table above and the one in docs/architecture.md say the same."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `(\w+)/` \| ([^|]*) \|", text, flags=re.M)
    documented = {pkg: set(re.findall(r"`(\w+)`", allowed)) for pkg, allowed in rows}
    assert documented == ALLOWED


# ---------------------------------------------------------------------------- the reader itself
def test_the_reader_sees_function_level_and_relative_imports(tmp_path):
    """A cycle hidden in a function through a relative import, and an arrow against the layers
    inside a function, are both found (so the checks above can fail)."""
    (tmp_path / "mission").mkdir()
    (tmp_path / "mission" / "__init__.py").write_text("")
    (tmp_path / "mission" / "a.py").write_text("from . import b\n")
    (tmp_path / "mission" / "b.py").write_text("def f():\n    from .a import thing\n    import onboard.x\n")
    (tmp_path / "onboard").mkdir()
    (tmp_path / "onboard" / "__init__.py").write_text("")
    (tmp_path / "onboard" / "x.py").write_text("from typing import TYPE_CHECKING\n"
                                               "if TYPE_CHECKING:\n    from mission.a import thing\n")
    modules, _ = module_graph(tmp_path, ("mission", "onboard"))
    assert modules["mission.a"] == {"mission.b"}
    assert modules["mission.b"] == {"mission.a", "onboard.x"}
    assert modules["onboard.x"] == set()  # type-checking imports never run
    assert cycles({m: {t for t in ts if package_of(t) == "mission"} for m, ts in modules.items()}) == \
        [frozenset({"mission.a", "mission.b"})]
