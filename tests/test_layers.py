"""The import layers of elsd_core, and no import cycles between its modules.

Every module is parsed (not imported) with ``ast``; each import of an elsd_core module,
including those inside functions, is mapped to the top-level subpackage (or top-level
module) it names, and a lower layer importing a higher one fails with the file, line and
import. Import cycles fail too, over the imports that run when a module is imported (those
at module level, class bodies included); imports inside functions run on first use and
may close a cycle.
"""

from __future__ import annotations

import ast
import itertools
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "elsd_core"

# The layers of elsd_core, lowest first. A module may import from its own subpackage and
# from any lower layer, never from a higher one; the subpackages of one layer import
# nothing of each other. Why each layer sits where it does (the imports that need it):
LAYERS: list[set[str]] = [
    {"compiled", "geometry", "threads"},  # leaves: the Numba decorator; segment geometry
    #                                      (CAL, clipping); how torch is imported (OpenMP wait policy)
    {"model"},  # the network: compiled loops (peak regression), geometry (line pooling)
    {"peers"},  # other detectors: M-LSD builds its network from model.mlsd; OpenCV LSD / FLD
    {"data"},  # images, datasets, synthetic engine: geometry; adaptation checks lines with
    #            peers.classical (LSD)
    {"io"},  # results files (HDF5, settings, merge, pairs, overlays): nothing of the layers
    #          below; above data so that it may read what data lists
    {"inference"},  # the Detector and what follows the network (decode, refine, describe,
    #                 match): model (network, configs), data (images in), io, compiled kernels
    {"deploy"},  # export and backends: the OnnxDetector runs an exported model with
    #              inference's torch-free preprocessing, NumPy decoding and refinement; export
    #              traces model on data's synthetic images
    {"runs"},  # runs over collections (folders, videos, pair lists, Ray): inference's Detector
    #            and matching over data's images into io's results files; Ray actors load
    #            deploy's OnnxDetector
    {"evaluation"},  # runs inference's Detector over data's datasets, caches in io, scores
    #                  peers as baselines
    {"train"},  # model, data, inference.decode (dynamic lines), evaluation metrics (validation)
    {"api"},  # the public API over all of them
]

# The package's root (elsd_core/__init__.py) defines __version__ and imports the public API
# lazily (its __getattr__ imports api): any module may import __version__ from it, nothing
# else. The root and api.py themselves, the public API, may import anything.
ROOT_NAMES_ALLOWED = {"__version__"}
EXEMPT_IMPORTERS = {PACKAGE, f"{PACKAGE}.api"}

# Imports that run up the layers and are not fixed yet: (importing module, imported module).
ALLOWED_UPWARD: set[tuple[str, str]] = set()


@dataclass(frozen=True)
class Import:
    file: str  # relative to the repository
    line: int
    source: str  # importing module
    target: str  # imported module (elsd_core, or a module or package under it)
    names: tuple[str, ...]  # for ``from X import a, b``: a, b
    lazy: bool  # inside a function (or under ``if TYPE_CHECKING``)

    def __str__(self) -> str:
        what = f"from {self.target} import {', '.join(self.names)}" if self.names else f"import {self.target}"
        return f"{self.file}:{self.line}: {what}"


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted((ROOT / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_type_checking(node: ast.AST) -> bool:
    test = node.test if isinstance(node, ast.If) else None
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(module: str, path: Path) -> list[Import]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    is_package = path.name == "__init__.py"
    rel = str(path.relative_to(ROOT))
    found: list[Import] = []

    def add(node, target: str, names: tuple[str, ...], lazy: bool) -> None:
        if target == PACKAGE or target.startswith(PACKAGE + "."):
            found.append(Import(rel, node.lineno, module, target, names, lazy))

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            child_lazy = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.body:
                    visit(ast.Module(body=[sub], type_ignores=[]), True)
                for sub in child.orelse:
                    visit(ast.Module(body=[sub], type_ignores=[]), lazy)
                continue
            if isinstance(child, ast.Import):
                for alias in child.names:
                    add(child, alias.name, (), lazy)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = module.split(".") if is_package else module.split(".")[:-1]
                    base = base[: len(base) - (child.level - 1)]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                names = tuple(a.name for a in child.names)
                submodules = [n for n in names if f"{target}.{n}" in MODULES]
                for n in submodules:  # ``from elsd_core.io import h5``: the module h5
                    add(child, f"{target}.{n}", (n,), lazy)
                rest = tuple(n for n in names if n not in submodules)
                if rest:
                    add(child, target, rest, lazy)
            visit(child, child_lazy)

    visit(tree, False)
    return found


IMPORTS = [imp for module, path in MODULES.items() for imp in _imports(module, path)]


def _unit(module: str) -> str:
    """The top-level subpackage or module of an elsd_core module ("" for the root)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _layer(unit: str) -> int:
    for i, layer in enumerate(LAYERS):
        if unit in layer:
            return i
    raise AssertionError(f"{PACKAGE}.{unit} is in no layer: add it to LAYERS in {__file__}")


def test_every_subpackage_has_a_layer():
    units = {_unit(m) for m in MODULES} - {""} - {_unit(m) for m in EXEMPT_IMPORTERS}
    for unit in sorted(units):
        _layer(unit)
    named = set().union(*LAYERS) - {"api"}
    assert named <= units, f"LAYERS names what is not in {PACKAGE}: {sorted(named - units)}"


def test_no_import_runs_up_the_layers():
    bad = []
    for imp in IMPORTS:
        if imp.source in EXEMPT_IMPORTERS:
            continue
        src, dst = _unit(imp.source), _unit(imp.target)
        if dst == "":
            if set(imp.names) - ROOT_NAMES_ALLOWED:
                bad.append(f"{imp}  ({PACKAGE}'s root gives only {', '.join(sorted(ROOT_NAMES_ALLOWED))})")
            continue
        if src == dst or (imp.source, imp.target) in ALLOWED_UPWARD:
            continue
        ls, ld = _layer(src), _layer(dst)
        if ld > ls:
            bad.append(f"{imp}  ({src} imports {dst}, a higher layer)")
        elif ld == ls:
            bad.append(f"{imp}  ({src} and {dst} share a layer and import nothing of each other)")
    assert not bad, "imports that run up the layers (see LAYERS in tests/test_layers.py):\n" + "\n".join(bad)


def test_allow_list_is_current():
    upward = {(i.source, i.target) for i in IMPORTS}
    stale = sorted(ALLOWED_UPWARD - upward)
    assert not stale, f"ALLOWED_UPWARD lists imports that are gone: {stale}"


def _cycles(edges: dict[str, dict[str, Import]]) -> list[list[str]]:
    """One cycle per back edge found by a depth-first search (as module lists, first = last)."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []
    found = []

    def dfs(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, {})):
            if state.get(nxt) == 1:
                found.append(stack[stack.index(nxt) :] + [nxt])
            elif nxt not in state:
                dfs(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            dfs(node)
    return found


def test_no_import_cycles_between_modules():
    edges: dict[str, dict[str, Import]] = {}
    for imp in IMPORTS:
        if not imp.lazy and imp.target != imp.source and imp.target in MODULES:
            edges.setdefault(imp.source, {}).setdefault(imp.target, imp)
    cycles = _cycles(edges)
    shown = ["\n".join(f"  {edges[a][b]}" for a, b in itertools.pairwise(c)) for c in cycles]
    assert not cycles, (
        "module-level import cycles (import one of them inside a function, or move "
        "what they share into a module both import):\n" + "\n\n".join(shown)
    )


def test_the_checks_see_function_level_imports_and_cycles():
    """The parser finds imports inside functions, and the search finds a cycle."""
    lazy = [i for i in IMPORTS if i.lazy]
    assert lazy and any(i.source == f"{PACKAGE}.train.data" for i in lazy)
    fake = Import("x.py", 1, "a", "b", (), False)
    assert _cycles({"a": {"b": fake}, "b": {"c": fake}, "c": {"a": fake}}) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b": fake}, "b": {}}) == []
