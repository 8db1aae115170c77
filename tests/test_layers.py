"""Layering, checked on every module of gcs, sim and protocols:

* protocols imports neither gcs, sim nor fleetbase (it is the bottom layer);
* fleetbase (transport, config helper, user errors) imports neither gcs nor sim;
* sim never imports gcs (the simulator must not borrow the controller);
* in gcs, only the harness package gcs.lab imports sim;
* the import graph between modules has no cycles.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("protocols", "fleetbase", "sim", "gcs")
GENERATED = ("protocols/mavlink/",)  # generated dialect module (pymavlink's mavgen): no project imports


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            rel = f.relative_to(ROOT).as_posix()
            if not any(rel.startswith(g) for g in GENERATED):
                out[_module_name(f)] = f
    return out


def _imports(path: Path, module: str = ""):
    """(imported module, line) for every import in the file; relative imports resolved against ``module``."""
    tree = ast.parse(path.read_text())
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                if not is_pkg:
                    base = base[:-1]
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield mod, node.lineno
            for a in node.names:  # `from pkg import submodule`
                yield f"{mod}.{a.name}", node.lineno


MODULES = _modules()


def _top(mod: str) -> str:
    return mod.split(".")[0]


def _allowed(importer: str, imported: str) -> bool:
    src, dst = _top(importer), _top(imported)
    if src == "protocols":
        return dst not in ("gcs", "sim", "fleetbase")
    if src == "fleetbase":
        return dst not in ("gcs", "sim")
    if src == "sim":
        return dst != "gcs"
    if src == "gcs" and dst == "sim":
        return importer == "gcs.lab" or importer.startswith("gcs.lab.")
    return True


def test_every_package_has_modules():
    for pkg in PACKAGES:
        assert any(_top(m) == pkg for m in MODULES), pkg
    assert len(MODULES) > 50  # the walk found the tree, not an empty folder


@pytest.mark.parametrize("pkg", PACKAGES)
def test_layering(pkg):
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line} imports {imp}"
           for m in MODULES if _top(m) == pkg for imp, line in _imports(MODULES[m], m) if not _allowed(m, imp)]
    assert not bad, bad


def _graph() -> dict[str, set[str]]:
    g = {}
    for m, f in MODULES.items():
        deps = set()
        for imp, _ in _imports(f, m):
            if imp in MODULES and imp != m:
                deps.add(imp)
        g[m] = deps
    return g


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan), each a cycle of modules."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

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
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _is_package_edge(a: str, b: str) -> bool:
    # a package's __init__ re-exporting its own submodules, and the submodule importing a sibling through
    # the package, is the ordinary Python package shape, not a layering cycle
    return a.startswith(b + ".") or b.startswith(a + ".")


def test_import_graph_has_no_cycles():
    g = _graph()
    g = {m: {d for d in deps if not _is_package_edge(m, d)} for m, deps in g.items()}
    assert not _cycles(g), _cycles(g)


def test_checker_catches_a_violation(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("import os\nfrom gcs.control import fuzzy\nfrom . import x\n")
    got = list(_imports(p, "sim.m"))
    assert ("gcs.control", 2) in got and ("gcs.control.fuzzy", 2) in got
    assert ("sim.x", 3) in got
    assert not _allowed("sim.world", "gcs.control")
    assert not _allowed("gcs.io.service", "sim.rover")
    assert _allowed("gcs.lab.closedloop", "sim.kinematics")
    assert not _allowed("protocols.codec", "gcs")
    assert not _allowed("protocols.codec", "fleetbase.links")
    assert not _allowed("fleetbase.links", "sim.rover")


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
