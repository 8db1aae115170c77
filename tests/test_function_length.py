"""No function or method over MAX_LINES lines in gcs/, sim/, protocols/, fleetbase/ (generated code aside).

A long function is where concerns pile up (the old 261-line service loop); the limit keeps each one
readable and testable on its own."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs", "sim", "protocols", "fleetbase")
GENERATED = ("protocols/mavlink/",)
MAX_LINES = 100


def long_functions(path: Path, max_lines: int = MAX_LINES):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > max_lines:
                yield node.name, node.lineno, n


def test_no_function_over_the_limit():
    bad = []
    files = [f for pkg in PACKAGES for f in (ROOT / pkg).rglob("*.py")
             if not any(f.relative_to(ROOT).as_posix().startswith(g) for g in GENERATED)]
    assert len(files) > 50
    for f in files:
        bad += [f"{f.relative_to(ROOT)}:{line} {name}() is {n} lines" for name, line, n in long_functions(f)]
    assert not bad, "\n".join(bad)


def test_checker_counts_lines(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("def short():\n    return 1\n\n\ndef long():\n" + "    x = 1\n" * 120 + "    return x\n")
    assert [(name, n) for name, _, n in long_functions(p)] == [("long", 122)]
