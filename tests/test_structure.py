"""The layout's rules (docs/architecture.md), checked on the source text: imports, layers, path gates, long
functions.

Static: every module of the project is parsed (not imported), so a rule broken inside a function that no test
runs is still seen.
"""

from __future__ import annotations

import ast
import re
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "vehicles", "bridge", "autopilot", "vehicle_sim", "hil")
# The autopilot's pure core: what the loop runs, with no wire and no ground station.
CORE = (
    "autopilot.types",
    "autopilot.core",
    "autopilot.commander",
    "autopilot.estimation",
    "autopilot.guidance",
    "autopilot.control",
    "autopilot.allocation",
    "autopilot.failsafe",
    "autopilot.kinds",
)
# Function-local imports of project modules allowed, and why: none. Optional third-party packages imported
# lazily are not project modules and are not counted here.
LOCAL_IMPORT_OK: set[tuple[str, str]] = set()
MAX_FUNCTION_LINES = 80
LONG_MARK = "# long:"  # a function over MAX_FUNCTION_LINES says why in a comment that starts so


def module_name(p: Path) -> str:
    parts = p.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in sorted((REPO / pkg).rglob("*.py")):
            out[module_name(p)] = p
    return out


@cache
def tree(name: str) -> ast.Module:
    return ast.parse(modules()[name].read_text())


def _resolve(target: str) -> str | None:
    """The project module an import names (a module, or the package that holds the imported name)."""
    mods = modules()
    while target:
        if target in mods:
            return target
        target = target.rpartition(".")[0]
    return None


def imports(name: str, top_level_only: bool = False) -> list[tuple[str, int, bool]]:
    """(project module imported, line, inside a function) for each import of module `name`."""
    out = []

    def visit(node, in_func):
        for child in ast.iter_child_nodes(node):
            f = in_func or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                for a in child.names:
                    m = _resolve(a.name)
                    if m:
                        out.append((m, child.lineno, in_func))
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                for a in child.names:
                    m = _resolve(f"{child.module}.{a.name}") or _resolve(child.module)
                    if m:
                        out.append((m, child.lineno, in_func))
            elif isinstance(child, ast.ImportFrom) and child.level:
                base = name if modules()[name].name == "__init__.py" else name.rpartition(".")[0]
                for _ in range(child.level - 1):
                    base = base.rpartition(".")[0]
                mod = f"{base}.{child.module}" if child.module else base
                for a in child.names:
                    m = _resolve(f"{mod}.{a.name}") or _resolve(mod)
                    if m:
                        out.append((m, child.lineno, in_func))
            visit(child, f)

    visit(tree(name), False)
    return [(m, ln, f) for m, ln, f in out if m != name and not (top_level_only and f)]


def _is_within(mod: str, prefixes) -> bool:
    return any(mod == p or mod.startswith(p + ".") for p in prefixes)


def import_circles() -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), parents' __init__ edges excluded."""
    graph = {m: sorted({t for t, _, _ in imports(m) if not m.startswith(t + ".")}) for m in modules()}
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            strong(v)
    return out


def test_no_import_circles():
    assert import_circles() == []


def test_autopilot_imports_neither_the_simulator_nor_hil():
    bad = [
        f"{m}:{ln} -> {t}"
        for m in modules()
        if _is_within(m, ("autopilot",))
        for t, ln, _ in imports(m)
        if _is_within(t, ("vehicle_sim", "hil"))
    ]
    assert bad == []


def _third_party(name: str) -> set[str]:
    out = set()
    for node in ast.walk(tree(name)):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_the_core_imports_neither_the_ground_station_face_nor_pymavlink():
    """Transitively: nothing the core reaches imports autopilot.gcs or pymavlink."""
    seen, todo, bad = set(), [m for m in modules() if _is_within(m, CORE)], []
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        if _is_within(m, ("autopilot.gcs",)) or "pymavlink" in _third_party(m):
            bad.append(m)
        todo.extend(t for t, _, _ in imports(m))
    assert sorted(bad) == []


GATE = re.compile(r"\btype\([\w.]+\)\s+is\b")


def test_no_type_is_path_gates():
    bad = [
        f"{m}:{i}"
        for m, p in modules().items()
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if GATE.search(line)
    ]
    assert bad == []


def test_no_function_local_imports_of_project_modules():
    bad = [
        f"{m}:{ln} -> {t}"
        for m in modules()
        for t, ln, inside in imports(m)
        if inside and (m, t) not in LOCAL_IMPORT_OK
    ]
    assert bad == []


def test_long_functions_say_why():
    bad = []
    for m, p in modules().items():
        lines = p.read_text().splitlines()
        for node in ast.walk(tree(m)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                body = lines[node.lineno - 1 : node.end_lineno]
                if n > MAX_FUNCTION_LINES and not any(s.strip().startswith(LONG_MARK) for s in body):
                    bad.append(f"{m}.{node.name} ({n} lines)")
    assert bad == []
