"""The project's import graph, read with ``ast`` (nothing is imported): which ``src/shapepose``
files a script runs, directly or transitively, and which modules each module imports."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGE = "shapepose"


def module_path(name: str) -> Path | None:
    """The file of module ``shapepose.a.b`` (``a/b.py`` or ``a/b/__init__.py``), or None when the
    name is not a project module (e.g. a function imported with ``from shapepose.x import f``)."""
    parts = name.split(".")
    if parts[0] != PACKAGE:
        return None
    base = SRC.joinpath(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def module_name(path: Path) -> str:
    """``src/shapepose/a/b.py`` -> ``shapepose.a.b`` (``__init__.py`` names its package)."""
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path) -> set[str]:
    """Project modules that ``path`` imports anywhere (top level or inside functions)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        found.update(name for name in names if module_path(name) is not None)
    return found


def _with_packages(name: str) -> list[str]:
    """``shapepose.a.b`` -> the packages Python runs first, then the module itself."""
    parts = name.split(".")
    return [".".join(parts[:k]) for k in range(1, len(parts) + 1)]


def files_run_by(script: Path) -> set[Path]:
    """Every project source file that running ``script`` imports, directly or transitively
    (packages' ``__init__.py`` included)."""
    seen: set[str] = set()
    todo = sorted(imported_modules(script))
    while todo:
        for name in _with_packages(todo.pop()):
            if name in seen:
                continue
            seen.add(name)
            todo.extend(sorted(imported_modules(module_path(name))))
    return {module_path(name) for name in seen}


def project_modules() -> list[Path]:
    """Every module file under ``src/shapepose``."""
    return sorted((SRC / PACKAGE).rglob("*.py"))
