"""Layers import downward only, at module level and inside functions alike.

From the bottom up (a module may import its own layer and those below it):

- base: `_lazy`, `runtime`, `errors` and `checks` (a user's values checked, wherever they
  came from), `paths` (checks of the paths users give), `interrupts` (Ctrl-C),
  `defaults` (plain data), `compiled` and `cache` (exports and the compilation
  cache: they know nothing of the model)
- model: `model/`
- uq: `uq/` (distributions of inputs, copulas, summaries)
- solver: `solver/`
- config: `config_io` (what every TOML config shares: sweeps and design studies)
- execution: `execution/` (sessions, executors, worker processes, Dask: where segments of
  members are solved; it knows no sweep config and no store)
- sweep: `sweep/` (it draws nothing: `run_sweep` returns the table and run facts)
- plots: `plots/` (figures of tables; the studies draw theirs with it)
- studies: `studies/`, `experiments/`, `peers/`
- api: the package's `__init__` (which re-exports the model's and the solver's API, the
  readers of a finished sweep, and the notebook's front door) and `api/` (`run_sweep`,
  `design`: a sweep with the CLI's outputs, a design study)
- front: `cli`, `commands/` (a module per command), `bench/`

`plots` sits below `studies`, not beside the CLI: the report, the design studies and the
experiments draw their own figures. What matters holds: the sweep never draws.

The checker parses every module's AST: `import` and `from ... import` statements wherever
they stand (relative and absolute), and the submodules named in a package's lazy map
(`_lazy.lazy_getattr`). It is run below on the package, and on a scratch copy with an
upward import planted, to show it catches one.

Within a layer, no two modules import each other, however indirectly, and however late (a
function body's import that only dodges a circle says that the two share a contract that
belongs to one of them): the graph of every import the checker reads has no circle, which
a scratch copy with one planted shows it would find.
"""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

import pytest

PACKAGE = "lugre_jax"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("_lazy", "runtime", "errors", "checks", "paths", "interrupts", "defaults",
              "compiled", "cache")),
    ("model", ("model",)),
    ("uq", ("uq",)),
    ("solver", ("solver",)),
    ("config", ("config_io",)),
    ("execution", ("execution",)),
    ("sweep", ("sweep",)),
    ("plots", ("plots",)),
    ("studies", ("studies", "experiments", "peers")),
    ("api", ("", "api")),  # "": the package's __init__
    ("front", ("cli", "commands", "bench")),
)


def modules(root: Path) -> dict[str, Path]:
    """{dotted module name: file} of the package at `root`."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = (root.name, *path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def layer(module: str) -> int | None:
    """The rank of `module`'s layer in `LAYERS` (None: it has no declared place)."""
    rest = module.removeprefix(PACKAGE).removeprefix(".")
    best, rank = -1, None
    for i, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if prefix == "" and rest == "":
                return i
            if prefix and (rest == prefix or rest.startswith(prefix + ".")) and len(prefix) > best:
                best, rank = len(prefix), i
    return rank


def _lazy_maps(tree: ast.Module) -> list[str]:
    """The submodules of a package's `lazy_getattr(__name__, NAMES)` map (relative)."""
    dicts = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict):
            for target in node.targets:
                if isinstance(target, ast.Name):
                    dicts[target.id] = node.value
    out = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "lazy_getattr"
                and len(node.args) == 2 and isinstance(node.args[1], ast.Name)):  # fmt: skip
            table = dicts.get(node.args[1].id)
            for value in table.values if table is not None else ():
                if isinstance(value, ast.Constant) and isinstance(value.value, str):
                    out.append(value.value)
    return out


def imports(module: str, path: Path, known: dict[str, Path], *,
            tree: ast.Module | None = None) -> list[tuple[int, str]]:  # fmt: skip
    """(line, module of this package) for every import in `path` (or in `tree`, a part of
    it), wherever it stands; line 0 for a lazy map's."""
    tree = ast.parse(path.read_text(), str(path)) if tree is None else tree
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]

    def resolve(name: str) -> str:
        while name not in known and "." in name:  # a name imported from a module
            name = name.rpartition(".")[0]
        return name

    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, resolve(a.name)) for a in node.names
                    if a.name.split(".")[0] == PACKAGE]  # fmt: skip
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            elif node.module and node.module.split(".")[0] == PACKAGE:
                target = node.module
            else:
                continue
            out += [(node.lineno, resolve(f"{target}.{a.name}")) for a in node.names]
    if path.name == "__init__.py":
        out += [(0, resolve(f"{package}.{name}")) for name in _lazy_maps(tree)]
    return out


def upward_imports(root: Path) -> list[str]:
    """Every import in the package at `root` of a module in a higher layer, as
    'file:line: module (layer) imports target (layer)'."""
    known = modules(root)
    names = [name for name, _ in LAYERS]
    found = []
    for module, path in known.items():
        own = layer(module)
        for line, target in imports(module, path, known):
            theirs = layer(target)
            if own is not None and theirs is not None and theirs > own:
                found.append(f"{path.relative_to(root.parent)}:{line}: {module} ({names[own]}) "
                             f"imports {target} ({names[theirs]})")  # fmt: skip
    return found


def test_every_module_has_a_layer():
    unplaced = [m for m in modules(ROOT) if layer(m) is None]
    assert unplaced == [], f"give these a place in LAYERS: {unplaced}"


def test_no_module_imports_a_higher_layer():
    assert upward_imports(ROOT) == []


def test_the_checker_reads_every_kind_of_import():
    """Module level, function bodies, relative, absolute and lazy maps: each is seen (the
    engine imports the store, a sweep worker the compiled solves, and so on)."""
    known = modules(ROOT)
    seen = {m: {t for _, t in imports(m, p, known)} for m, p in known.items()}
    assert "lugre_jax.sweep.store" in seen["lugre_jax.sweep.engine"]  # relative, module level
    assert "lugre_jax.compiled" in seen["lugre_jax.model.steady"]  # in a function
    assert "lugre_jax.model.names" in seen["lugre_jax.peers.cvodes"]  # absolute, in a function
    assert "lugre_jax.sweep.engine" in seen["lugre_jax.sweep"]  # a lazy map


# Where an upward import is planted, what, and the line the checker should report.
PLANTED = {
    "a function body, relative": (
        "model/steady.py", "\n\ndef _planted():\n    from ..sweep import engine\n",
        "lugre_jax.model.steady (model) imports lugre_jax.sweep.engine (sweep)"),
    "module level, absolute": (
        "solver/status.py", "\nimport lugre_jax.studies.design\n",
        "lugre_jax.solver.status (solver) imports lugre_jax.studies.design (studies)"),
    "a name from a module": (
        "sweep/engine.py", "\nfrom ..plots import sweep_figure\n",
        "lugre_jax.sweep.engine (sweep) imports lugre_jax.plots (plots)"),
    "a base module": (
        "compiled.py", "\ndef _planted():\n    from .solver import settings\n",
        "lugre_jax.compiled (base) imports lugre_jax.solver.settings (solver)"),
}


def scratch_copy(tmp_path: Path) -> Path:
    """A copy of the package to plant imports in."""
    copy = tmp_path / PACKAGE
    shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return copy


def plant(copy: Path, file: str, text: str) -> None:
    with open(copy / file, "a") as handle:
        handle.write(text)


@pytest.mark.parametrize("where", list(PLANTED))
def test_a_planted_upward_import_is_caught(tmp_path, where):
    file, text, expected = PLANTED[where]
    copy = scratch_copy(tmp_path)
    assert upward_imports(copy) == []
    plant(copy, file, text)
    (found,) = upward_imports(copy)
    assert found.startswith(f"{PACKAGE}/{file}:") and expected in found


def _module_level_graph(root: Path) -> dict[str, set[str]]:
    """The imports run when a module is imported: outside functions, classes and
    `if TYPE_CHECKING:` blocks, lazy maps left out."""
    known = modules(root)
    graph = {}
    for module, path in known.items():
        body = [node for node in ast.parse(path.read_text()).body
                if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)
                and not (isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test))]
        found = imports(module, path, known, tree=ast.Module(body=body, type_ignores=[]))
        graph[module] = {target for line, target in found if line and target != module}
    return graph


def test_no_import_cycles_at_module_level():
    graph = _module_level_graph(ROOT)
    state: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                raise AssertionError(" → ".join([*path[path.index(nxt):], nxt]))
            if nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])


def import_graph(root: Path) -> dict[str, set[str]]:
    """{module: the modules of the package it imports}, every import the checker reads:
    module level, function bodies, lazy maps."""
    known = modules(root)
    return {module: {target for _, target in imports(module, path, known) if target != module}
            for module, path in known.items()}  # fmt: skip


def circles(graph: dict[str, set[str]]) -> list[str]:
    """One circle of each strongly connected part of `graph` that has one, as
    'a → b → a' (Tarjan's algorithm, then a shortest way back to the part's first module)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    parts = []

    def connect(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                connect(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            part = []
            while not part or part[-1] != node:
                part.append(stack.pop())
            if len(part) > 1:
                parts.append(set(part))

    for node in sorted(graph):
        if node not in index:
            connect(node)
    found = []
    for part in parts:
        start = min(part)
        paths, seen = [[start]], {start}
        while paths:  # breadth first, inside the part, back to `start`
            path = paths.pop(0)
            nxt = sorted(graph[path[-1]] & part)
            if start in nxt:
                found.append(" → ".join([*path, start]))
                break
            for step in nxt:
                if step not in seen:
                    seen.add(step)
                    paths.append([*path, step])
    return sorted(found)


def test_no_import_circles_function_bodies_included():
    assert circles(import_graph(ROOT)) == []


# Where a circle is planted, what, and the circle the checker should report.
PLANTED_CIRCLES = {
    "a function body": (
        "cache.py", "\n\ndef _planted():\n    from . import compiled\n",
        "lugre_jax.cache → lugre_jax.compiled → lugre_jax.cache"),
    "module level, within a package": (
        "execution/session.py", "\nfrom .executors import InProcess  # noqa: E402\n",
        "lugre_jax.execution.executors → lugre_jax.execution.session → "
        "lugre_jax.execution.executors"),
}


@pytest.mark.parametrize("where", list(PLANTED_CIRCLES))
def test_a_planted_circle_is_caught(tmp_path, where):
    file, text, expected = PLANTED_CIRCLES[where]
    copy = scratch_copy(tmp_path)
    before = circles(import_graph(copy))
    assert expected not in before
    plant(copy, file, text)
    assert set(circles(import_graph(copy))) - set(before) == {expected}

