"""The house rules of the package tree (docs/ARCHITECTURE.md), checked by walking the source with ``ast``.

- no ``from X import _name`` of another module's private name;
- no import cycle, neither at module level nor through imports inside functions (an import under
  ``if TYPE_CHECKING:`` is not executed and does not count; importing ``a.b.c`` also runs the
  ``__init__`` of ``a.b``, which counts);
- nothing inside radiomap imports an old (deprecated) module path of :mod:`radiomap.compat`;
- paper reproductions (``radiomap.pipelines``) never import each other;
- every package imports only the packages the architecture page allows;
- no module over 600 lines without a stated reason (``Long module:`` in its docstring);
- core modules (``radiomap.io`` and its submodules, ``radiomap.config``, ...) import no package at module
  level: a core module that needs a package (``radiomap.io.sionna`` builds ``tracing`` paths) imports it
  inside the function that needs it, so importing the core never pulls the packages in.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import radiomap
from radiomap.compat import MOVED

ROOT = Path(radiomap.__file__).parent
MAX_LINES = 600


def _is_core(m: str) -> bool:
    """Core modules: those of :data:`CORE` and the submodules of the ``radiomap.io`` package."""
    return m in CORE or m.startswith("radiomap.io.")

# package (first level below radiomap) -> packages it may import (besides itself and the core modules)
CORE = {"radiomap", "radiomap.blas", "radiomap.jit", "radiomap.results", "radiomap.config", "radiomap.constants", "radiomap.io", "radiomap.ply", "radiomap.compat"}
ALLOWED: dict[str, set[str]] = {
    "geometry": set(),
    "scene": {"geometry"},
    "scenes": {"scene"},
    "tracing": {"geometry"},
    "channel": {"geometry", "tracing"},
    "bounds": {"geometry", "channel"},
    "estimation": {"geometry", "channel"},
    "positioning": {"geometry", "mapping"},
    "mapping": {"geometry"},
    "metrics": {"geometry", "mapping"},
    "datasets": {"geometry"},
    "slam": {"geometry", "bounds", "datasets", "metrics"},
    "learning": {"geometry", "scene", "tracing", "channel", "positioning", "mapping", "metrics"},
    "render": {"geometry", "scene", "tracing", "mapping"},
    "sweep": set(),
    "pipelines": {"geometry", "scene", "scenes", "tracing", "channel", "bounds", "estimation", "learning", "positioning",
                  "mapping", "metrics", "datasets", "slam", "render", "sweep"},
    "cli": {"geometry", "scene", "scenes", "tracing", "channel", "bounds", "estimation", "learning", "positioning", "mapping",
            "metrics", "datasets", "slam", "render", "sweep", "pipelines"},
}


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted(ROOT.rglob("*.py")):
        rel = f.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the nodes inside ``if TYPE_CHECKING:`` blocks."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            t = node.test
            name = t.id if isinstance(t, ast.Name) else t.attr if isinstance(t, ast.Attribute) else None
            if name == "TYPE_CHECKING":
                for sub in node.body:
                    skip.update(id(n) for n in ast.walk(sub))
    return skip


def _imports(name: str) -> list[tuple[str, list[str], int]]:
    """(absolute module, imported names, line) of every executed import statement of a module."""
    path = MODULES[name]
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_nodes(tree)
    pkg = name if _is_package(name) else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                out.append((a.name, [], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                if node.level > 1:
                    base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((mod, [a.name for a in node.names], node.lineno))
    return out


def _edges(name: str) -> set[str]:
    """Modules that importing ``name`` executes directly (submodules named in ``from pkg import sub`` and the
    ``__init__`` of every package on the way, except ``name``'s own ancestors)."""
    own = set()
    parts = name.split(".")
    for k in range(1, len(parts)):
        own.add(".".join(parts[:k]))
    if _is_package(name):
        own.add(name)
    out = set()
    for mod, names, _ in _imports(name):
        if not mod.startswith("radiomap"):
            continue
        targets = [f"{mod}.{n}" for n in names if f"{mod}.{n}" in MODULES] or [mod]
        if len(targets) < len(names) and mod in MODULES:
            targets.append(mod)  # names that are not submodules come from the package itself
        for t in targets:
            tp = t.split(".")
            for k in range(1, len(tp) + 1):
                anc = ".".join(tp[:k])
                if anc in MODULES and anc not in own and anc != name:
                    out.add(anc)
    return out


GRAPH = {m: _edges(m) for m in MODULES}


def test_no_private_names_imported_across_modules():
    bad = []
    for m in MODULES:
        for mod, names, line in _imports(m):
            if not mod.startswith("radiomap") or mod == m:
                continue
            for n in names:
                if n.startswith("_") and not (n.startswith("__") and n.endswith("__")):
                    bad.append(f"{MODULES[m].relative_to(ROOT.parent)}:{line}: from {mod} import {n}")
    assert not bad, "private names imported across modules:\n" + "\n".join(bad)


def _sccs(graph: dict[str, set[str]]) -> list[list[str]]:
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v: str) -> None:  # Tarjan, iterative over an explicit stack of iterators
        work = [(v, iter(sorted(graph.get(v, ()))))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        while work:
            node, it = work[-1]
            for w in it:
                if w not in graph:
                    continue
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    cycles = [c for c in _sccs(GRAPH) if len(c) > 1 or c[0] in GRAPH[c[0]]]
    assert not cycles, "import cycles (module level or inside functions):\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_cycle_finder_finds_a_planted_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert [c for c in _sccs(g) if len(c) > 1] == [["a", "b", "c"]]


def test_no_old_import_paths_inside_radiomap():
    bad = []
    for m in MODULES:
        if m == "radiomap.compat":
            continue
        for mod, names, line in _imports(m):
            hits = [mod] if mod in MOVED else []
            hits += [f"{mod}.{n}" for n in names if f"{mod}.{n}" in MOVED]
            bad += [f"{MODULES[m].relative_to(ROOT.parent)}:{line}: imports {h}" for h in hits]
    assert not bad, "old import paths (see radiomap.compat):\n" + "\n".join(bad)


def test_old_import_paths_are_not_files():
    still = [old for old in MOVED if old in MODULES]
    assert not still, f"compat aliases shadowed by real modules: {still}"


def test_pipelines_never_import_each_other():
    pipes = {m for m in MODULES if m.startswith("radiomap.pipelines.")}
    bad = [f"{m} -> {t}" for m in pipes for t in GRAPH[m] if t in pipes]
    assert not bad, "pipelines import each other:\n" + "\n".join(bad)


def _package_of(m: str) -> str:
    parts = m.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_packages_import_only_what_the_architecture_allows():
    bad = []
    for m in MODULES:
        if _is_core(m):
            continue
        pk = _package_of(m)
        assert pk in ALLOWED, f"{m}: package {pk!r} is not on the architecture page (tests/test_architecture.py)"
        for t in GRAPH[m]:
            tp = _package_of(t)
            if _is_core(t) or tp == pk or tp in ALLOWED[pk]:
                continue
            bad.append(f"{m} -> {t}")
    assert not bad, "imports the architecture does not allow:\n" + "\n".join(sorted(bad))


def _module_level_imports(name: str) -> list[tuple[str, int]]:
    """(absolute module, line) of the imports a module runs when it is imported (not those inside functions)."""
    path = MODULES[name]
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_nodes(tree)
    pkg = name if _is_package(name) else name.rpartition(".")[0]
    out = []
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if id(node) in skip or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else [])) if node.level else (node.module or "")
            out += [(f"{mod}.{a.name}" if f"{mod}.{a.name}" in MODULES else mod, node.lineno) for a in node.names]
        else:
            todo.extend(ast.iter_child_nodes(node))
    return out


def test_core_modules_import_no_package_at_module_level():
    bad = []
    for m in MODULES:
        if not _is_core(m) or m == "radiomap":
            continue
        for mod, line in _module_level_imports(m):
            if mod.startswith("radiomap") and not _is_core(mod) and _package_of(mod) in ALLOWED:
                bad.append(f"{MODULES[m].relative_to(ROOT.parent)}:{line}: imports {mod} at module level")
    assert not bad, "core modules importing packages at module level:\n" + "\n".join(bad)


def test_core_rule_finds_a_planted_import(tmp_path, monkeypatch):
    f = tmp_path / "planted.py"
    f.write_text("from radiomap.tracing import Paths\n\ndef g():\n    from radiomap.mapping import RadioCloud\n")
    monkeypatch.setitem(MODULES, "radiomap.io.planted", f)
    assert _module_level_imports("radiomap.io.planted") == [("radiomap.tracing", 1)]


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_length(name):
    path = MODULES[name]
    src = path.read_text()
    n = src.count("\n")
    if n <= MAX_LINES:
        return
    doc = ast.get_docstring(ast.parse(src)) or ""
    assert "Long module:" in doc, f"{path.relative_to(ROOT.parent)} has {n} lines (> {MAX_LINES}) and no " \
                                  f"'Long module:' reason in its docstring"


def _page_rows() -> dict[str, str]:
    page = (ROOT.parent / "docs" / "ARCHITECTURE.md").read_text()
    rows = {}
    for line in page.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("`"):
            rows[cells[0].split()[0].strip("`")] = line
    return rows


def test_architecture_page_describes_every_package_and_module():
    rows = _page_rows()
    assert set(rows) == set(ALLOWED), f"packages on the page {sorted(rows)} vs in the test {sorted(ALLOWED)}"
    missing = []
    for m in MODULES:
        parts = m.split(".")
        if len(parts) == 3 and parts[1] in rows and parts[2] not in ("__init__",):
            if f"`{parts[2]}`" not in rows[parts[1]]:
                missing.append(m)
        elif len(parts) == 2 and _is_package(m) and parts[1] not in rows and m not in CORE and parts[1] != "data":
            missing.append(m)
    assert not missing, f"docs/ARCHITECTURE.md does not describe {missing}"


def test_architecture_page_states_the_allowed_imports():
    rows = _page_rows()
    for pk, allowed in ALLOWED.items():
        cell = rows[pk].strip().strip("|").split("|")[2]
        if pk in ("pipelines", "cli"):
            continue  # "every package above" / "everything"
        named = {w.strip("`, ") for w in cell.split() if w.startswith("`")}
        assert named == allowed, f"{pk}: the page allows {sorted(named)}, the test {sorted(allowed)}"
