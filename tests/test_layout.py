"""The server's shape: no import circles (lazy imports included), no module importing
another module's private names, no module much over 800 lines."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SERVER = ROOT / "server"
MAX_LINES = 800


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(SERVER.rglob("*.py")):
        parts = ("soda_lab", *p.relative_to(SERVER).with_suffix("").parts)  # its import name
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _imports(name: str, path: Path, known: set[str]) -> list[tuple[str, list[str], int]]:
    """(module, names, line) of every server import in ``path``, wherever it sits."""
    tree = ast.parse(path.read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names if a.name in known]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module in known:
                names = [a.name for a in node.names]
                subs = [f"{node.module}.{n}" for n in names if f"{node.module}.{n}" in known]
                if subs:  # from soda_lab.api import demo: the submodule is the import
                    out += [(s, [], node.lineno) for s in subs]
                    names = [n for n in names if f"{node.module}.{n}" not in known]
                if names:
                    out.append((node.module, names, node.lineno))
    return out


def test_no_module_imports_another_modules_private_names() -> None:
    mods = _modules()
    bad = [
        f"{name}:{line} imports {target}.{n}"
        for name, path in mods.items()
        for target, names, line in _imports(name, path, set(mods))
        for n in names
        if n.startswith("_") and target != name
    ]
    assert bad == []


def test_no_import_circles() -> None:
    mods = _modules()
    graph = {
        name: {t for t, _, _ in _imports(name, path, set(mods)) if t != name}
        for name, path in mods.items()
    }
    # A package's __init__ is imported on the way to its submodules: ignore that edge.
    for name in graph:
        graph[name] = {t for t in graph[name] if not name.startswith(t + ".")}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(n: str, stack: list[str]) -> None:
        state[n] = 1
        for t in sorted(graph.get(n, ())):
            if state.get(t) == 1:
                cycles.append([*stack[stack.index(t) :], t] if t in stack else [n, t])
            elif t not in state:
                visit(t, [*stack, t])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    assert cycles == []


def test_no_server_module_is_much_over_800_lines() -> None:
    long = {
        name: len(path.read_text().splitlines())
        for name, path in _modules().items()
        if len(path.read_text().splitlines()) > MAX_LINES
    }
    assert not long, long


def test_every_server_import_names_a_module_of_this_tree() -> None:
    # A stale path (e.g. ``from soda_lab import worker`` after a move) would be found through
    # another checkout on the path, or fail only when a worker starts.
    mods = _modules()
    dangling = []
    for name, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                if node.module.split(".")[0] != "soda_lab":
                    continue
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    if node.module not in mods or (node.module == "soda_lab" and full not in mods):
                        dangling.append(f"{name}:{node.lineno} from {node.module} import {a.name}")
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] == "soda_lab" and a.name not in mods:
                        dangling.append(f"{name}:{node.lineno} import {a.name}")
    assert dangling == []


def test_the_formatter_is_left_to_do_its_job() -> None:
    """No formatter skip or off markers anywhere in the project's Python (issue 9):
    what the formatter would wrap, it wraps; tables that want alignment become data."""
    marked = [
        f"{p.relative_to(ROOT)}:{i}"
        for top in ("soda", "server", "tests", "benchmarks", "docs")
        for p in sorted((ROOT / top).rglob("*.py"))
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if "# fmt: " + "skip" in line or "# fmt: " + "off" in line
    ]
    assert not marked, f"formatter markers at {marked}"


def test_every_document_the_code_cites_exists() -> None:
    """A docstring or comment that names a Markdown file of the repository (``docs/``, or
    beside it under ``../shared/``) names a file that is there (issue 9 found five that were
    not)."""
    import re

    cited: dict[str, str] = {}
    for top in ("soda", "server", "benchmarks", "tests", "web_assets"):
        for p in sorted((ROOT / top).rglob("*")):
            if p.suffix not in (".py", ".js", ".html") or ".venv" in p.parts:
                continue
            for ref in re.findall(r"(?<![\w./-])((?:\.\./)?[\w./-]+\.md)\b", p.read_text()):
                cited.setdefault(ref, str(p.relative_to(ROOT)))
    assert cited, "no citation found: the pattern is broken"
    missing = {
        ref: where
        for ref, where in cited.items()
        if not (ROOT / ref).is_file() and not ref.startswith("../shared/")  # beside the repo
    }
    assert not missing, missing
