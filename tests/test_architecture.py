"""The package's shape, held by parsing its source: an acyclic import graph (lazy imports
included), layers that import only downwards, the numpy-only robot boundary, no private name used
across modules, and the public API at the top level."""

import ast
import sys
from pathlib import Path

import srhc_pde

PACKAGE = Path(srhc_pde.__file__).parent
REPO = PACKAGE.parent
RUNTIME = REPO / "runtime" / "srhc_robot"
VALIDATION = REPO / "validation"

#: The floors, lowest first: a module may import its own floor and the ones below it. ``core`` is
#: what the robot imports (numpy and the standard library only); ``plots`` and ``parallel`` are
#: services the layers above use; ``report`` and ``cli`` are the faces.
LAYERS = ("core", "formats", "parallel", "montecarlo", "numerics", "plots", "viz", "missions", "planning", "lab",
          "live", "station", "inputs", "report", "cli")
#: What the robot side may import besides ``srhc_pde.core``, numpy and the standard library: the
#: optional transport extras, only inside the runtime's transports.
ROBOT_EXTRAS = {"transports": {"serial", "motioncapture"}}


def module_name(path: Path, root: Path, prefix: str) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    parts = parts[:-1] if parts[-1] == "__init__" else parts
    return ".".join((prefix, *parts)) if parts else prefix


def imports(path: Path, module: str) -> set[str]:
    """The absolute names ``module`` (the file ``path``) imports anywhere, lazily or not: modules,
    and ``module.name`` for ``from module import name``."""
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            elif node.module == "__future__":
                continue
            else:
                target = node.module
            out |= {f"{target}.{a.name}" for a in node.names}  # a module, or a name in one
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


def package_modules() -> dict[str, Path]:
    return {module_name(p, PACKAGE, "srhc_pde"): p for p in PACKAGE.rglob("*.py")}


def import_graph() -> dict[str, set[str]]:
    """Module → the package modules it imports anywhere (top level or inside functions)."""
    mods = package_modules()
    graph = {}
    for m, path in mods.items():
        targets = set()
        for name in imports(path, m):
            while name and name not in mods:  # `from .x import f` names the module x
                name = name.rpartition(".")[0]
            if name and name != m and name != "srhc_pde":
                targets.add(name)
        graph[m] = targets
    return graph


def layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:
        return -1  # srhc_pde/__init__.py: the public surface, above everything
    return LAYERS.index(parts[1])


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


def test_the_parser_sees_lazy_and_relative_imports(tmp_path):
    (tmp_path / "pkg" / "sub").mkdir(parents=True)
    f = tmp_path / "pkg" / "sub" / "m.py"
    f.write_text("from .n import x\nfrom ..core import grid\ndef f():\n    from ..other.o import y\n    import scipy\n")
    assert imports(f, "pkg.sub.m") == {"pkg.sub.n.x", "pkg.core.grid", "pkg.other.o.y", "scipy"}
    init = tmp_path / "pkg" / "sub" / "__init__.py"
    init.write_text("from .m import f\n")
    assert imports(init, "pkg.sub") == {"pkg.sub.m.f"}


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    assert graph["srhc_pde.core.controller"] and graph["srhc_pde.missions.mission"]  # the parser sees imports at all
    cycle = find_cycle(graph)
    assert not cycle, " -> ".join(cycle)


def test_every_module_is_on_a_floor():
    for m in package_modules():
        if m != "srhc_pde":
            assert m.split(".")[1] in LAYERS, f"{m} is in no layer of {LAYERS}"


def test_layers_import_only_downwards():
    upward = [f"{m} -> {t}" for m, targets in import_graph().items() for t in targets
              if layer(m) >= 0 and layer(t) > layer(m)]
    assert not upward, "imports from a higher layer:\n" + "\n".join(sorted(upward))


def _robot_violations(files: dict[str, Path], extras=lambda m: set()) -> list[str]:
    allowed = set(sys.stdlib_module_names) | {"numpy"}
    bad = []
    for m, path in files.items():
        for name in imports(path, m):
            top = name.split(".")[0]
            if name.startswith("srhc_pde.core") or name == "srhc_pde" or top == "srhc_robot":
                continue
            if top in allowed or top in extras(m):
                continue
            bad.append(f"{m} imports {name}")
    return bad


def test_the_robot_side_imports_only_core_numpy_and_the_standard_library():
    core = {m: p for m, p in package_modules().items() if m.startswith("srhc_pde.core")}
    runtime = {module_name(p, RUNTIME, "srhc_robot"): p for p in RUNTIME.glob("*.py")}
    assert len(core) > 10 and len(runtime) >= 4
    bad = _robot_violations(core) + _robot_violations(
        runtime, lambda m: ROBOT_EXTRAS.get(m.rpartition(".")[2], set()))
    assert not bad, "\n".join(bad)
    # the check can fail: scipy in a core module is caught
    assert _robot_violations({"srhc_pde.core.x": PACKAGE / "numerics" / "solvers.py"})


def test_importing_the_robot_side_loads_only_what_the_boundary_allows():
    """The same rule as above, at run time: import every core and runtime module in a fresh
    process and list what got loaded (lazy imports elsewhere cannot hide here)."""
    import subprocess

    core = sorted(m for m in package_modules() if m.startswith("srhc_pde.core"))
    runtime = sorted(module_name(p, RUNTIME, "srhc_robot") for p in RUNTIME.glob("*.py"))
    code = ("import importlib, sys\n"
            f"for m in {core + runtime!r}:\n    importlib.import_module(m)\n"
            "print('\\n'.join(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    allowed = set(sys.stdlib_module_names) | {"numpy", "srhc_robot"}
    loaded = out.stdout.split()
    outside = sorted(m for m in loaded if m.split(".")[0] not in allowed | {"srhc_pde"} and not m.startswith("_"))
    upward = sorted(m for m in loaded if m.startswith("srhc_pde.") and not m.startswith("srhc_pde.core"))
    assert "numpy" in loaded and "srhc_pde.core.bundle" in loaded
    assert not outside and not upward, f"loaded beyond the boundary: {outside + upward}"


def _private_uses(paths: list[Path]) -> list[str]:
    """``from m import _name`` of another module, and ``obj._name`` where ``_name`` is defined only in
    other files (``self``/``cls`` and dunders aside)."""
    defined: dict[Path, set[str]] = {}
    trees = {p: ast.parse(p.read_text()) for p in paths}
    for p, tree in trees.items():
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                names.add(node.attr)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                names.add(node.id)
        defined[p] = names
    everywhere = set().union(*defined.values())
    bad = []
    for p, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith(("srhc_pde", "srhc_robot"))):
                bad += [f"{p.relative_to(REPO)}:{node.lineno} imports {a.name}" for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
            elif (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                  and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
                  and node.attr not in defined[p] and node.attr in everywhere):
                bad.append(f"{p.relative_to(REPO)}:{node.lineno} uses .{node.attr}")
    return bad


def test_no_private_name_is_used_across_modules(tmp_path):
    paths = sorted(PACKAGE.rglob("*.py")) + sorted(RUNTIME.glob("*.py")) + sorted(VALIDATION.rglob("*.py"))
    bad = _private_uses(paths)
    assert not bad, "\n".join(bad)
    # the check can fail
    (tmp_path / "a.py").write_text("def _helper():\n    pass\n")
    (tmp_path / "b.py").write_text("from .a import _helper\nimport a\na._helper()\n")
    global REPO
    repo, REPO = REPO, tmp_path
    try:
        assert len(_private_uses([tmp_path / "a.py", tmp_path / "b.py"])) == 2
    finally:
        REPO = repo


def test_public_api_at_the_top_level():
    for name in srhc_pde.__all__:
        assert getattr(srhc_pde, name) is not None, name
    assert srhc_pde.load_mission("wall_course").name == "wall_course"
    assert callable(srhc_pde.SwitchingController.from_mission)
    assert callable(srhc_pde.hit_probability_mc)
