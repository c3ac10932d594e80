"""bcp_jax imports no module of its own in a circle.

Every `import` and `from ... import` of every bcp_jax module counts, at the top level and inside
functions alike: a deferred import hides a circle from Python but not from a reader. Nothing is
imported here; the files are parsed.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "bcp_jax"


def module_names() -> dict[str, Path]:
    """Dotted name -> file of every module of the package (`bcp_jax.base` for base/__init__.py)."""
    names = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join(parts)] = path
    return names


def imported_modules(path: Path, name: str, known: set[str]) -> set[str]:
    """The package's modules that the file `path` (module `name`) imports anywhere in its body.

    `from bcp_jax.base import load_policy` imports the package `bcp_jax.base`; `from bcp_jax
    import checkpoint` imports the module `bcp_jax.checkpoint`. A module's own parent packages,
    which Python runs first, are not counted: they are no choice of the module's author.
    """
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = name.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                source = ".".join([*base, *([node.module] if node.module else [])])
            else:
                source = node.module or ""
            targets = [source, *(f"{source}.{alias.name}" for alias in node.names)]
        else:
            continue
        for target in targets:
            # the longest known module the dotted target names
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name and not name.startswith(target + "."):
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    names = module_names()
    known = set(names)
    return {name: imported_modules(path, name, known) for name, path in names.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as [a, b, ..., a], or None (depth-first search, three colours)."""
    state = dict.fromkeys(graph, "new")
    stack: list[str] = []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for other in sorted(graph[node]):
            if state[other] == "open":
                return [*stack[stack.index(other):], other]
            if state[other] == "new" and (cycle := visit(other)):
                return cycle
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(graph):
        if state[node] == "new" and (cycle := visit(node)):
            return cycle
    return None


def test_the_checker_finds_a_circle_and_none_where_there_is_none():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_bcp_jax_has_no_import_circle():
    graph = import_graph()
    assert "bcp_jax.eval.registry" in graph and "bcp_jax.cli.evaluate" in graph
    cycle = find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_the_library_does_not_import_its_command_lines():
    # bcp_jax.cli.* may import the library; the library never imports a command line
    graph = import_graph()
    for name, targets in graph.items():
        if not name.startswith("bcp_jax.cli"):
            assert not {t for t in targets if t.startswith("bcp_jax.cli")}, name
