"""The direction of imports (docs/ARCHITECTURE.md): no project file imports a file that
imports it back, and the library packages (``semreg``, ``localization``) never import
``evaluation`` outside the command layer. Read from the source with ``ast``, so lazy
imports inside functions and ``TYPE_CHECKING`` blocks count too."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("semreg", "localization", "evaluation")
#: Library modules allowed to import ``evaluation``: none (docs/ARCHITECTURE.md).
EVALUATION_USERS: set[str] = set()


def _modules() -> dict[str, Path]:
    mods: dict[str, Path] = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


def _imports(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The project modules ``name`` imports anywhere in its file."""

    def resolve(target: str) -> str | None:
        while target and target not in mods:
            target = target.rpartition(".")[0]
        return target or None

    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package[: len(package) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        for t in targets:
            r = resolve(t)
            if r is not None and r != name:
                out.add(r)
    return out


@functools.cache
def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: _imports(m, p, mods) for m, p in mods.items()}


def test_import_graph_is_read() -> None:
    g = _graph()
    # the reader sees lazy imports: the command layer imports the demo inside its function
    assert "evaluation.demo" in g["semreg.online.cli"]
    assert "localization.pipeline" in g["localization"]


def test_no_file_imports_a_file_that_imports_it_back() -> None:
    g = _graph()
    circles = sorted(
        (a, b)
        for a, deps in g.items()
        for b in deps
        if a < b
        and a in g.get(b, set())
        # a package's __init__ re-exporting its own submodules is not a circle
        and not (b.startswith(a + ".") or a.startswith(b + "."))
    )
    assert circles == []


def test_library_packages_never_import_evaluation() -> None:
    g = _graph()
    users = {
        m
        for m, deps in g.items()
        if m.split(".")[0] in ("semreg", "localization")
        and m.rpartition(".")[2] != "cli"  # the command layer calls experiments
        and any(d.split(".")[0] == "evaluation" for d in deps)
    }
    assert users == EVALUATION_USERS
    assert not any(m.startswith("localization") for m in users)
