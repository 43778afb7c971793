"""The core reaches built-in plugins only through entry points, never by import."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import REPO

PLUGIN_PACKAGES = {"problems", "generators", "refiners"}


def test_core_never_imports_a_builtin_plugin():
    offenders = []
    for path in sorted((REPO / "bench").rglob("*.py")):
        tree = ast.parse(Path(path).read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                modules = [node.module]
            else:
                continue
            for module in modules:
                if module.split(".")[0] in PLUGIN_PACKAGES:
                    offenders.append(f"{path.relative_to(REPO)}:{node.lineno} imports {module}")
    assert not offenders, offenders


def test_builtins_register_through_entry_points():
    import tomllib

    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    problems = pyproject["project"]["entry-points"]["bench.problems"]
    assert problems == {"tabletop": "problems.tabletop:Tabletop",
                        "twocar": "problems.twocar:TwoCar"}
