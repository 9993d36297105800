"""The package's layout: no import cycles (function-level imports included), package data that ships."""

import ast
from importlib import resources
from pathlib import Path

import drskel

PACKAGE = Path(drskel.__file__).resolve().parent


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, modules: set[str]) -> set[str]:
    """drskel modules that ``path`` imports anywhere in its body (a function-level import counts too)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
        else:
            continue
        found.update(t for t in targets if t in modules and t != name)
    return found


def import_graph() -> dict[str, set[str]]:
    files = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    # A package's __init__ is not an edge target of "from drskel.x import y" for submodule y.
    return {name: imported_modules(path, set(files)) - {"drskel"} for name, path in files.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_package_has_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_render_scene_ships_as_package_data():
    scene = resources.files("drskel.viz") / "scenes" / "sdf_default.json"
    assert scene.is_file()
    from drskel.viz import render

    assert Path(str(scene)).resolve() == render.DEFAULT_SETTINGS.resolve()


def test_the_subpackages_have_no_import_cycle():
    # The folders are the data flow (io -> fields -> fit -> skeleton -> eval -> viz -> cli): no package imports
    # one that imports it back. A ``__main__`` is the entry shim that hands over to drskel.cli, not a layer.
    def package(module: str) -> str:
        return ".".join(module.split(".")[:2])

    graph: dict[str, set[str]] = {}
    for module, targets in import_graph().items():
        if not module.endswith("__main__"):
            graph.setdefault(package(module), set()).update(package(t) for t in targets if package(t) != package(module))
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle between packages: " + " -> ".join(cycle)
