"""Imports only go down: shoal <- agents, netem, viz <- fleet (DESIGN.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("shoal", "agents", "netem", "viz", "fleet")
ALLOWED = {
    "shoal": set(),
    "agents": {"shoal"},
    "netem": {"shoal"},
    "viz": {"shoal"},
    "fleet": {"shoal", "agents", "netem", "viz"},
}


def project_imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found |= {n.split(".")[0] for n in names if n.split(".")[0] in PACKAGES}
    return found


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_point_down(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"package {package} has no modules"
    for f in files:
        bad = project_imports(f) - ALLOWED[package] - {package}
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}: only {sorted(ALLOWED[package])}"


def test_the_checker_sees_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import agents.vehicle\nfrom viz.mcap_io import x\nimport numpy\n")
    assert project_imports(f) == {"agents", "viz"}
