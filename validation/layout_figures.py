"""The package's shape in numbers: modules per layer, import edges from ``core/`` outwards, private
names used across modules, internal imports inside functions, and functions over 80 lines (the
rules themselves are tests: ``tests/test_architecture.py``). ``--tree DIR`` measures another
checkout (a flat older layout counts as one layer).

    python -m validation.layout_figures
    python -m validation.layout_figures --tree /tmp/before
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import Counter
from pathlib import Path

from validation.common import ROOT


def figures(tree: Path) -> dict:
    pkg = tree / "srhc_pde"
    files = sorted(p for p in pkg.rglob("*.py") if "meshes" not in p.parts)
    layers = Counter()
    long_functions, lazy, total, core_out = [], 0, 0, []
    for p in files:
        rel = p.relative_to(pkg)
        layer = rel.parts[0] if len(rel.parts) > 1 else "top level"
        if p.name != "__init__.py":
            layers[layer] += 1
        tree_ = ast.parse(p.read_text())
        top = {id(n) for n in tree_.body}
        for node in ast.walk(tree_):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > 80:
                long_functions.append((node.end_lineno - node.lineno + 1, f"{rel}:{node.name}"))
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("srhc_pde")):
                total += 1
                lazy += id(node) not in top
                if layer == "core" and node.level >= 2:
                    core_out.append(f"{rel}:{node.lineno}")
    return {"modules_per_layer": dict(sorted(layers.items())), "internal_imports": total,
            "internal_imports_inside_functions": lazy, "core_imports_outwards": core_out,
            "functions_over_80_lines": sorted(long_functions, reverse=True)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tree", default=str(ROOT), help="the checkout to measure (default: this one)")
    f = figures(Path(p.parse_args(argv).tree))
    print("modules per layer: " + ", ".join(f"{k} {v}" for k, v in f["modules_per_layer"].items()))
    print(f"internal import statements: {f['internal_imports']}, inside functions: "
          f"{f['internal_imports_inside_functions']}")
    print(f"imports from core/ outwards: {len(f['core_imports_outwards'])} {f['core_imports_outwards'] or ''}")
    print("functions over 80 lines: " + "; ".join(f"{name} {n}" for n, name in f["functions_over_80_lines"]))
    print("private names across modules: see tests/test_architecture.py (must be 0); repeated blocks: duplicates")
    return 0


if __name__ == "__main__":
    sys.exit(main())
