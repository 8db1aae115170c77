"""Layering: protocols imports neither gcs nor sim; sim never imports gcs; the
controller core (gcs.control, gcs.mapping, gcs.fleet) and the service I/O (gcs.io)
never import sim."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0], node.lineno


RULES = [
    ("protocols", {"gcs", "sim"}),
    ("sim", {"gcs"}),
    ("gcs/control", {"sim"}),
    ("gcs/mapping", {"sim"}),
    ("gcs/fleet", {"sim"}),
    ("gcs/io", {"sim"}),
]


@pytest.mark.parametrize("folder,forbidden", RULES)
def test_layering(folder, forbidden):
    files = list((ROOT / folder).rglob("*.py"))
    if folder in ("protocols", "sim", "gcs/control"):
        assert files, f"{folder} has no modules"
    bad = [f"{f.relative_to(ROOT)}:{line} imports {mod}" for f in files for mod, line in _imports(f) if mod in forbidden]
    assert not bad, bad


def test_checker_catches_a_violation(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("import os\nfrom gcs.control import fuzzy\n")
    assert ("gcs", 2) in list(_imports(p))
