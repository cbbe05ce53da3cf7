"""The package's imports go one way: a walk of every module's import statements (those inside
functions too, which is where a cycle hides; not those under ``if TYPE_CHECKING:``, which never
run) finds no cycle between the modules of ``fluidbench/``."""

import ast
from pathlib import Path

import fluidbench

ROOT = Path(fluidbench.__file__).resolve().parent


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, modules: set[str], me: str | None = None) -> set[str]:
    """The fluidbench modules ``path`` (module ``me``) imports; ``from pkg import mod`` names
    ``pkg.mod``."""
    tree = ast.parse(path.read_text(), str(path))
    typing_only = {id(node) for block in ast.walk(tree) if isinstance(block, ast.If)
                   and "TYPE_CHECKING" in ast.unparse(block.test) for node in ast.walk(block)}
    me = me or module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parent, *([base] if base else [])])
            names = [base, *(f"{base}.{alias.name}" for alias in node.names)]
        else:
            continue
        found |= {n for n in names if n in modules and n != me}
    return found


def import_graph() -> dict[str, set[str]]:
    paths = {module_name(p): p for p in ROOT.rglob("*.py")}
    return {name: imports_of(path, set(paths)) for name, path in paths.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each as a path."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph[v]:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_module_of_the_package_imports_back_into_itself():
    loops = cycles(import_graph())
    assert not loops, "import cycles: " + "; ".join(" <-> ".join(c) for c in loops)


def test_the_walk_sees_a_cycle_where_there_is_one():
    graph = import_graph()
    graph["fluidbench.bench.results"] = graph["fluidbench.bench.results"] | {
        "fluidbench.bench.report"}
    assert any("fluidbench.bench.report" in c and "fluidbench.bench.results" in c
               for c in cycles(graph))


def test_imports_inside_functions_count_and_typing_ones_do_not(tmp_path):
    module = tmp_path / "x.py"
    module.write_text("from typing import TYPE_CHECKING\n"
                      "def f():\n    from fluidbench.bench import report\n"
                      "if TYPE_CHECKING:\n    from fluidbench.bench import plots\n"
                      "from . import results\n")
    modules = {"fluidbench.bench.report", "fluidbench.bench.plots", "fluidbench.bench",
               "fluidbench.bench.results"}
    assert imports_of(module, modules, "fluidbench.bench.x") == {
        "fluidbench.bench", "fluidbench.bench.report", "fluidbench.bench.results"}


def test_the_catalog_lists_every_shipped_experiment_with_its_family():
    from fluidbench.bench import catalog, experiment

    shipped = experiment.experiment_files()
    assert set(catalog.EXPERIMENTS) == set(shipped)
    for name, family in catalog.EXPERIMENTS.items():
        assert experiment.load(name).workload == family, name
        assert set(experiment.load(name).variants) <= set(catalog.FAMILIES[family].variants)
