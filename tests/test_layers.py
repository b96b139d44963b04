"""Import layers of bsi_icp: a module imports only from its own layer or a layer below, and no
modules import each other in a circle. Every import counts, function-level (lazy) ones too.

Layers, top to bottom (a module's layer is the longest entry that names it or a package above it):

    cli/commands → sweep/report → registration/deform/rotations → mesh/metrics → sv algorithms → sv backends → sv → errors

Algorithms 1 and 2 (``sv.algorithm``) drive the backends, and re-solve an uncertified round
with an exact one, so they sit above them. ``bsi_icp`` itself (the package ``__init__``) is the
top: its ``register`` attribute imports the registration stack, and ``warmup`` (the set-up's
kernel compilation) runs all of it. ``viz`` (plain arrays to pictures) and ``certificate`` (the
guarantee recomputed from written files) sit with mesh; ``atomic`` (file writes), ``config_io``
(YAML with line numbers), ``version`` and ``jit_cache`` (numba's cache state) import only
``errors`` and sit with it, so that every layer can use them. Importing ``a.b.c`` runs
``a/__init__`` and ``a/b/__init__``; those implicit imports are not edges here.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "bsi_icp"

LAYERS = (  # top to bottom
    ("cli/commands", ("bsi_icp", "bsi_icp.cli", "bsi_icp.commands", "bsi_icp.warmup")),
    ("sweep/report", ("bsi_icp.sweep", "bsi_icp.report")),
    ("registration/deform/rotations", ("bsi_icp.registration", "bsi_icp.deform", "bsi_icp.rotations",
                                       "bsi_icp.rotation_files")),
    ("mesh/metrics", ("bsi_icp.mesh", "bsi_icp.metrics", "bsi_icp.certificate", "bsi_icp.viz")),
    ("sv algorithms", ("bsi_icp.sv.algorithm",)),
    ("sv backends", ("bsi_icp.sv.solvers",)),
    ("sv", ("bsi_icp.sv",)),
    ("errors", ("bsi_icp.errors", "bsi_icp.atomic", "bsi_icp.config_io", "bsi_icp.version", "bsi_icp.jit_cache")),
)

# Imports that break the layers today and are being removed in open work, each with the reason.
# An entry that no longer matches an import fails the test too, so the list only shrinks.
PENDING_UPWARD: dict[tuple[str, str], str] = {}
PENDING_CIRCLES: dict[frozenset, str] = {}


@dataclass(frozen=True)
class Import:
    source: str     # importing module
    target: str     # imported module
    where: str      # file:line


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_imports(root: Path = PACKAGE) -> tuple[set[str], list[Import]]:
    """All modules under ``root`` and every import between them (as written, at any depth)."""
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    modules = set(files)
    edges = []
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                # ``from a import b``: the submodule a.b where it is one, else a itself
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            where = f"{path.relative_to(root.parent)}:{node.lineno}"
            for t in dict.fromkeys(targets):
                while t and t not in modules and t.startswith("bsi_icp"):
                    t = t.rpartition(".")[0]   # ``import a.b.C``-style names down to their module
                if t in modules and t != mod:
                    edges.append(Import(mod, t, where))
    return modules, edges


def layer_of(mod: str) -> int | None:
    """Index in LAYERS (0 is the top) of the longest entry naming ``mod`` or a package above it."""
    best, depth = None, -1
    for i, (_, names) in enumerate(LAYERS):
        for name in names:
            covers = mod == name or (name != "bsi_icp" and mod.startswith(name + "."))
            if covers and len(name) > depth:
                best, depth = i, len(name)
    return best


def upward(edges: list[Import]) -> list[Import]:
    return [e for e in edges if layer_of(e.target) < layer_of(e.source)]


def circles(modules: set[str], edges: list[Import]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    succ: dict[str, set[str]] = {m: set() for m in modules}
    for e in edges:
        succ[e.source].add(e.target)
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(succ[v]):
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

    for m in sorted(modules):
        if m not in index:
            visit(m)
    return out


def _describe(comp: list[str], edges: list[Import]) -> str:
    inside = set(comp)
    return "circle " + ", ".join(comp) + ": " + "; ".join(
        f"{e.where} {e.source} -> {e.target}" for e in edges if e.source in inside and e.target in inside)


def test_every_module_has_a_layer():
    modules, _ = package_imports()
    assert not [m for m in sorted(modules) if layer_of(m) is None], "add the module to LAYERS in tests/test_layers.py"


def test_no_import_goes_up_a_layer():
    _, edges = package_imports()
    bad = [e for e in upward(edges) if (e.source, e.target) not in PENDING_UPWARD]
    assert not bad, "imports from a higher layer:\n" + "\n".join(
        f"  {e.where}: {e.source} ({LAYERS[layer_of(e.source)][0]}) imports {e.target} "
        f"({LAYERS[layer_of(e.target)][0]})" for e in bad)
    stale = set(PENDING_UPWARD) - {(e.source, e.target) for e in edges}
    assert not stale, f"these imports are gone; remove them from PENDING_UPWARD: {sorted(stale)}"


def test_no_circle_of_imports():
    modules, edges = package_imports()
    found = circles(modules, edges)
    bad = [c for c in found if frozenset(c) not in PENDING_CIRCLES]
    assert not bad, "modules that import each other:\n" + "\n".join("  " + _describe(c, edges) for c in bad)
    stale = set(PENDING_CIRCLES) - {frozenset(c) for c in found}
    assert not stale, f"these circles are gone; remove them from PENDING_CIRCLES: {[sorted(c) for c in stale]}"


def test_the_check_sees_lazy_upward_imports_and_circles(tmp_path):
    # a package with a function-level upward import (mesh -> registration) and a two-module circle
    root = tmp_path / "bsi_icp"
    for d in ("mesh", "registration", "sweep"):
        (root / d).mkdir(parents=True)
        (root / d / "__init__.py").write_text("")
    (root / "__init__.py").write_text("")
    (root / "mesh" / "io.py").write_text("def f():\n    from ..registration import api\n")
    (root / "registration" / "api.py").write_text("from bsi_icp.mesh.io import f\n")
    (root / "sweep" / "config.py").write_text("from bsi_icp.sweep.plan import x\n")
    (root / "sweep" / "plan.py").write_text("def g():\n    from . import config\n")
    modules, edges = package_imports(root)
    assert [(e.source, e.target, e.where) for e in upward(edges)] == [
        ("bsi_icp.mesh.io", "bsi_icp.registration.api", "bsi_icp/mesh/io.py:2")]
    assert circles(modules, edges) == [["bsi_icp.mesh.io", "bsi_icp.registration.api"],
                                       ["bsi_icp.sweep.config", "bsi_icp.sweep.plan"]]
