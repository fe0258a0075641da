"""The package's shape: an acyclic import graph (lazy imports included), and the public API."""

import ast
from pathlib import Path

import srhc_pde

PACKAGE = Path(srhc_pde.__file__).parent


def import_graph() -> dict[str, set[str]]:
    """Module → the package modules it imports anywhere (top level or inside functions)."""
    mods = {p.stem for p in PACKAGE.glob("*.py")}
    graph = {m: set() for m in mods}
    for m in mods:
        for node in ast.walk(ast.parse((PACKAGE / f"{m}.py").read_text())):
            names = []
            if isinstance(node, ast.ImportFrom):
                if node.level == 1:
                    names = [node.module.split(".")[0]] if node.module else [a.name for a in node.names]
                elif node.module and node.module.startswith("srhc_pde."):
                    names = [node.module.split(".")[1]]
            elif isinstance(node, ast.Import):
                names = [a.name.split(".")[1] for a in node.names if a.name.startswith("srhc_pde.")]
            graph[m] |= {n for n in names if n in mods and n != m}
    return graph


def find_cycle(graph) -> list[str]:
    state, stack = {}, []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in state and (found := visit(v)):
                return found
        state[u] = 2
        stack.pop()
        return []

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return []


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) == []


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    assert graph["controller"] and graph["mission"]  # the parser sees imports at all
    cycle = find_cycle(graph)
    assert not cycle, " -> ".join(cycle)


def test_public_api_at_the_top_level():
    for name in srhc_pde.__all__:
        assert getattr(srhc_pde, name) is not None, name
    assert srhc_pde.load_mission("wall_course").name == "wall_course"
    assert callable(srhc_pde.SwitchingController.from_mission)
    assert callable(srhc_pde.hit_probability_mc)
