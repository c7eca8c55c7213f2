"""The package's import graph, read from the code: no cycle, and no module imports a floor above its own.

The floors, lowest first (a module may import its own floor and any below it)::

    base      config, config_schema, config_reference, model, qp, cpus, descriptor, cache, resources,
              progress, _version          what the user wrote, the model, the condensed QP, plumbing
    solvers   solvers/                   the solver kinds: tables, cost, twin, explicit laws, analysis
    design    design                     the numbers of each joint (stage 2)
    tune      tune                       design requests resolved into weights, ``fjgen tune``;
                                         ``load_config`` (parse, then resolve) lives here
    emit      vectors, loop, timing, emit  self-test vectors, the closed loop of the law, the
                                         real-time verdict on the target, rendering (stage 3)
    build     cffi_build, target         the host module, the Cortex-M builds on QEMU (stage 4)
    sim       sim/                       ONE closed loop: plant, sensors, faults (the model),
                                         controllers, the C engine and its build, metrics, plots
    studies   studies/                   MANY closed loops and their reports: sweep, robustness,
                                         paper, state and offset studies, the fault study
    top       cli, the package facade ``fjgen``

Every ``import`` and ``from ... import`` counts, at module level or inside a function, relative ones
resolved against the importing module's package; ``from . import x`` names the submodule ``x`` when
there is one. Imports under ``if TYPE_CHECKING:`` are left out: they are never executed and name
types for mypy only. Importing a submodule is an edge to that submodule alone (its package's
``__init__`` runs too, but what ``__init__`` imports is its own node's edges).
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "codegen" / "fjgen"

#: floor name -> the modules on it (a name ending in "." is every module of that subpackage)
FLOORS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "base",
        (
            "fjgen._version",
            "fjgen.config",
            "fjgen.config_schema",
            "fjgen.config_reference",
            "fjgen.model",
            "fjgen.qp",
            "fjgen.cpus",
            "fjgen.descriptor",
            "fjgen.cache",
            "fjgen.resources",
            "fjgen.progress",
        ),
    ),
    ("solvers", ("fjgen.solvers", "fjgen.solvers.")),
    ("design", ("fjgen.design",)),
    ("tune", ("fjgen.tune",)),
    ("emit", ("fjgen.vectors", "fjgen.loop", "fjgen.timing", "fjgen.emit")),
    ("build", ("fjgen.cffi_build", "fjgen.target")),
    ("sim", ("fjgen.sim", "fjgen.sim.")),
    ("studies", ("fjgen.studies", "fjgen.studies.")),
    ("top", ("fjgen.cli", "fjgen")),
)


def _modules() -> dict[str, tuple[Path, bool]]:
    """Dotted name -> (file, is a package ``__init__``) for every module of the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the statements inside ``if TYPE_CHECKING:`` blocks."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = getattr(test, "id", None) or getattr(test, "attr", "")
            if name == "TYPE_CHECKING":
                for stmt in node.body:
                    skip.update(id(n) for n in ast.walk(stmt))
    return skip


def import_graph(missing: list[str] | None = None) -> dict[str, set[str]]:
    """Module -> the package modules it imports (see the module docstring for what counts); the
    imports of fjgen modules that do not exist are appended to ``missing``."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, (path, is_pkg) in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        skip = _type_checking_nodes(tree)
        package = name if is_pkg else name.rpartition(".")[0]
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    origin = ".".join(base + ([node.module] if node.module else []))
                else:
                    origin = node.module or ""
                subs = [f"{origin}.{a.name}" for a in node.names if f"{origin}.{a.name}" in mods]
                targets = subs if len(subs) == len(node.names) else [origin, *subs]
            else:
                continue
            if missing is not None and (targets[0] == "fjgen" or targets[0].startswith("fjgen.")):
                missing += [f"{name} imports {t}" for t in targets[:1] if t not in mods]
            graph[name].update(t for t in targets if t in mods and t != name)
    return graph


def floor_of(module: str) -> int:
    """Index of the floor ``module`` is on (FLOORS); AssertionError for a module no floor names."""
    best = None
    for i, (_, names) in enumerate(FLOORS):
        for pattern in names:
            if module == pattern or (pattern.endswith(".") and module.startswith(pattern)):
                best = i
    assert best is not None, f"{module} is on no floor of tests/test_layering.py FLOORS: add it to one"
    return best


def _components(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                out.append(sorted(comp))
    return out


def test_the_graph_reader_sees_known_edges() -> None:
    """The reader finds imports at module level, inside functions and relative ones."""
    graph = import_graph()
    assert "fjgen.config_schema" in graph["fjgen.config"]  # module level, relative
    assert "fjgen.solvers.twin" in graph["fjgen.solvers.analysis"]  # ``from . import twin``
    assert "fjgen.emit" in graph["fjgen"]  # inside a function of the facade


def test_every_package_import_names_a_module() -> None:
    """A moved module leaves no import of its old place behind (the graph would not see it)."""
    missing: list[str] = []
    import_graph(missing)
    assert not missing, "imports of fjgen modules that do not exist: " + "; ".join(missing)


def test_component_finder_finds_a_planted_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert sorted(map(tuple, _components(graph))) == [("a", "b", "c"), ("d",)]


def test_no_import_cycle() -> None:
    cycles = [c for c in _components(import_graph()) if len(c) > 1]
    assert not cycles, "import cycles in codegen/fjgen: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_every_module_imports_only_its_floor_or_lower() -> None:
    graph = import_graph()
    up = [
        f"{m} ({FLOORS[floor_of(m)][0]}) imports {t} ({FLOORS[floor_of(t)][0]})"
        for m in sorted(graph)
        for t in sorted(graph[m])
        if floor_of(t) > floor_of(m)
    ]
    assert not up, "imports up a floor:\n" + "\n".join(up)
