"""The dependency rules of docs/ARCHITECTURE.md, checked on every module's imports.

Imports inside functions count too: a lazy import still makes the dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: package -> top-level modules it must never import
FORBIDDEN = {
    "models": {"ray", "mlflow", "pipeline", "workers", "storage", "classical", "tqdm", "pyarrow"},
    "storage": {"ray", "mlflow", "pipeline", "workers", "classical"},
    "classical": {"ray", "mlflow", "pipeline", "workers", "storage"},
    "workers": {"mlflow", "pipeline", "classical"},
}


def imported_roots(path: Path) -> set[str]:
    """Top-level names of every absolute import in ``path``."""
    roots = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_imported_roots_sees_lazy_and_dotted_imports(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("import a.b\nfrom c.d import e\n\ndef f():\n    import ray\n    from . import x\n")
    assert imported_roots(f) == {"a", "c", "ray"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_follow_the_layering(package: str) -> None:
    bad = [
        f"{path.relative_to(ROOT)} imports {root}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for root in sorted(imported_roots(path) & FORBIDDEN[package])
    ]
    assert not bad, "\n".join(bad)
