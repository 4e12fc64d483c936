"""The package's imports go one way: no module imports one that imports it back
(directly or round a longer circle, at the top or inside a function), the library
does not import the command line or the bench, and data_synth imports no fitshade.

Read from the source, not by importing it: an import inside a function is an edge
too (it is how circles hide)."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("fitshade", "data_synth")


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _type_checking_only(node, parents) -> bool:
    """Whether `node` sits under `if TYPE_CHECKING:` (no import at run time)."""
    for parent in parents.get(node, ()):
        if isinstance(parent, ast.If) and "TYPE_CHECKING" in ast.unparse(parent.test):
            return True
    return False


def _imports(path: pathlib.Path, modules: set[str]) -> set[str]:
    """The package modules that the module at `path` imports."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text())
    parents: dict = {}
    stack = [(tree, ())]
    while stack:
        node, above = stack.pop()
        parents[node] = above
        for child in ast.iter_child_nodes(node):
            stack.append((child, (*above, node)))
    found = set()
    for node in ast.walk(tree):
        if _type_checking_only(node, parents):
            continue
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            # `from package import submodule` imports the submodule.
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules
                       else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _graph() -> dict[str, set[str]]:
    paths = [p for package in PACKAGES for p in (ROOT / package).rglob("*.py")]
    modules = {_module_name(p) for p in paths}
    return {_module_name(p): _imports(p, modules) for p in paths}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return components


@pytest.fixture(scope="module")
def graph():
    return _graph()


def test_the_graph_is_read(graph):
    # A reader that found nothing would pass every check below.
    assert "fitshade.fitting" in graph["fitshade.selection"]
    assert "fitshade.solvers" in graph["fitshade.fitting"]


def test_no_import_circles(graph):
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_one():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [
        ["a", "b", "c"]]


def test_the_library_imports_neither_the_command_nor_the_bench(graph):
    for module, targets in graph.items():
        if module.startswith(("fitshade.cli", "fitshade.bench")) or (
                module == "fitshade.__main__"):  # `python -m fitshade` is the command
            continue
        for layer in ("fitshade.cli", "fitshade.bench"):
            assert not any(t == layer or t.startswith(layer + ".") for t in targets), (
                module, layer)


def test_data_synth_is_independent_of_fitshade(graph):
    for module, targets in graph.items():
        if module.startswith("data_synth"):
            assert not any(t.startswith("fitshade") for t in targets), module
