"""Benchmark the field solve: cost and accuracy over refinements of the canonical domains.

Each case runs in a fresh subprocess, so its timings include a cold start and its peak
resident memory is its own. Accuracy is measured against the committed Monte Carlo reference
(validation/reference/mc_<domain>.json, 20 000 paths per state; its own 95 % half-width is up
to 0.007, so RMS errors near 0.003 are at its noise floor): RMS and max error at the states
≥ 5 mm from walls, and max error at the states 0.1–5 mm from a wall. Prints a table, writes
JSON (with the commit and machine it measured) to ``validation/results/bench_solve.json`` and
a plot of error against unknowns and against seconds to ``validation/results/bench_solve.png``.

"total" is solve_field's wall time in the fresh process (assembly, set-up, solve, checks, and any
import it makes itself: the solver's, pyamg or its kernel alone); "process" is the whole subprocess
as the parent timed it (interpreter start, every import, reading the domain, exit). (Before
issue 29's kernel import, the case imported pyamg and scipy.sparse.linalg before the clock
started, so "total" left them out.)

The machine is shared and noisy (one case's total varies by 30 % between runs), so for timing
``--repeat N`` runs each case N times and keeps the median, and ``--against TREE`` runs the same
cases from another commit's source tree (``git worktree add /tmp/before <commit>``), alternating
with this tree's, and prints the ratio of the median totals.

    python -m validation.bench_solve                              # all domains, aligned and upwind
    python -m validation.bench_solve --domains left --levels 4:16 2:32
    python -m validation.bench_solve --levels 1:64 --schemes aligned --repeat 3 \
        --domains straight left right validation/room.toml --against /tmp/before
    python -m validation.bench_solve --levels 1:64 --schemes aligned --goal-patch 0.25 \
        --against . --json validation/results/bench_goal_patch.json   # the patch's cost and accuracy
    python -m validation.bench_solve --levels 1:64 --schemes aligned --goal-patch 0.25 --patch-against \
        --against /tmp/before                                     # the patch's cost, A/B
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path
from validation.common import RESULTS, ROOT, commit, machine, run_in_tree, stamp, write_json



def run_case(domain: str, h: float, n_theta: int, scheme: str, solver: str, tol: float | None = None,
             goal_patch: float | None = None) -> dict:
    """Solve one case in this process and return its statistics (used by the subprocess); with
    ``goal_patch`` (mm) the field also gets a goal patch of that spacing, timed in the total."""
    import importlib

    import srhc_pde

    try:  # the scheme's module, wherever the measured tree keeps it
        importlib.import_module("srhc_pde.numerics.aligned")
    except ImportError:
        importlib.import_module("srhc_pde.aligned")

    d = srhc_pde.load_domain(domain if domain.endswith(".toml") else ROOT / "meshes" / f"{domain}.toml")
    t0 = time.perf_counter()
    f = srhc_pde.solve_field(d, srhc_pde.DubinsModel(), h=h, n_theta=n_theta, scheme=scheme, solver=solver,
                             goal_patch=None if goal_patch is None else srhc_pde.GoalPatch(goal_patch),
                             **({} if tol is None else {"tol": tol}))
    total = time.perf_counter() - t0
    patch = {}
    if f.patch is not None:
        ps = f.patch.stats
        patch = {"patch_h": goal_patch, "patch_unknowns": ps["unknowns"],
                 "patch_s": ps["assembly_s"] + ps["setup_s"] + ps["solve_s"], "patch_iterations": ps["iterations"]}
    st = f.stats
    acc = {}
    if domain in ("straight", "left", "right"):
        from srhc_pde import report

        errors = getattr(report, "reference_errors", None) or getattr(report, "_errors")  # older trees: _errors
        acc = {k: v for k, v in errors(f, report.load_reference(domain)).items() if k != "g"}
    return {**acc, **patch,
        "domain": Path(domain).stem, "h": h, "n_theta": n_theta, "scheme": scheme, "solver": st["method"],
        "unknowns": st["unknowns"], "nonzeros": st["nonzeros"], "assembly_s": st["assembly_s"],
        "setup_s": st["setup_s"], "solve_s": st["solve_s"], "total_s": total, "iterations": st["iterations"],
        "residual": st["residual"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "package": str(Path(srhc_pde.__file__).parent),
    }


def _run_subprocess(tree: Path, case: list, tol, goal_patch=None) -> dict | None:
    """One case in a fresh process importing the package from ``tree``; None (stderr shown) on failure."""
    return run_in_tree(tree, "validation.bench_solve", ["--case", *case] + ([] if tol is None else ["--tol", tol])
                       + ([] if goal_patch is None else ["--goal-patch", goal_patch]))


def _median_run(runs: list, tree: str) -> dict:
    """The run with the median total time, with every run's total."""
    ordered = sorted(runs, key=lambda r: r["total_s"])
    return {**ordered[(len(ordered) - 1) // 2], "totals_s": [r["total_s"] for r in runs], "tree": tree}


COLUMNS = [("domain", "{:<8}"), ("scheme", "{:<8}"), ("h", "{:>4g}"), ("n_theta", "{:>4d}"), ("unknowns", "{:>10,}"),
           ("nonzeros", "{:>11,}"), ("assembly_s", "{:>8.2f}"), ("setup_s", "{:>7.2f}"), ("solve_s", "{:>7.2f}"),
           ("total_s", "{:>7.2f}"), ("process_s", "{:>7.2f}"), ("iterations", "{:>5d}"), ("residual", "{:>8.1e}"), ("peak_rss_mb", "{:>8.0f}"),
           ("rms_far", "{:>7.4f}"), ("max_far", "{:>7.4f}"), ("max_near", "{:>7.4f}"), ("max_near_goal", "{:>7.4f}"),
           ("patch_h", "{:>5g}"), ("patch_unknowns", "{:>10,}"), ("patch_s", "{:>7.2f}")]
HEADERS = ["domain", "scheme", "h mm", "nθ", "unknowns", "nonzeros", "assembly", "set-up", "solve", "total", "process",
           "its",
           "residual", "peak MB", "RMS err", "max err", "max near", "max goal", "patch h", "patch unknowns", "patch s"]


def table(rows) -> str:
    def cell(r, k, fmt):  # domains without a Monte Carlo reference have no accuracy columns
        return fmt.format(r[k]) if k in r else "-"

    widths = [max(len(hd), *(len(cell(r, k, fmt)) for r in rows)) for (k, fmt), hd in zip(COLUMNS, HEADERS)]
    lines = [" | ".join(hd.rjust(w) for hd, w in zip(HEADERS, widths)),
             "-|-".join("-" * w for w in widths)]
    for r in rows:
        lines.append(" | ".join(cell(r, k, fmt).rjust(w) for (k, fmt), w in zip(COLUMNS, widths)))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domains", nargs="+", default=["straight", "left", "right"],
                   help="canonical domain names or domain files (e.g. validation/room.toml)")
    p.add_argument("--levels", nargs="+", default=["4:16", "2:32", "1:64"], help="h:n_theta pairs")
    p.add_argument("--schemes", nargs="+", default=None, help="schemes (default: the default scheme and upwind)")
    p.add_argument("--solver", default="auto")
    p.add_argument("--tol", type=float, default=None, help="solver tolerance (default: the solver's)")
    p.add_argument("--repeat", type=int, default=1,
                   help="fresh processes per case; the row is the one with the median total (all totals kept)")
    p.add_argument("--against", metavar="TREE",
                   help="source tree of another commit (e.g. a git worktree): its cases alternate with this tree's "
                        "in the same run and the table gives this tree's median total over that tree's")
    p.add_argument("--goal-patch", type=float, default=None, metavar="MM",
                   help="give every field a goal patch of this spacing (timed in the total; this tree only, "
                        "unless --patch-against)")
    p.add_argument("--patch-against", action="store_true",
                   help="give the --against tree's fields the goal patch too (to compare the patch's cost)")
    p.add_argument("--json", default=str(RESULTS / "bench_solve.json"))
    p.add_argument("--case", nargs=5, metavar=("DOMAIN", "H", "NTHETA", "SCHEME", "SOLVER"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.case:
        d, h, n, scheme, solver = args.case
        print(json.dumps(run_case(d, float(h), int(n), scheme, solver, args.tol, args.goal_patch)))
        return 0
    from srhc_pde.numerics.fieldsolve import DEFAULT_SCHEME

    schemes = args.schemes or list(dict.fromkeys([DEFAULT_SCHEME, "upwind"]))
    rows = []
    print(" | ".join(HEADERS), flush=True)
    trees = [("this", ROOT)] + ([("against", Path(args.against).resolve())] if args.against else [])
    ratios = []
    for domain in [str(Path(d).resolve()) if d.endswith(".toml") else d for d in args.domains]:
        for scheme in schemes:
            for level in args.levels:
                h, n = level.split(":")
                runs = {name: [] for name, _ in trees}
                for _ in range(args.repeat):
                    for name, tree in trees:  # alternating, so both trees see the same machine load
                        runs[name].append(_run_subprocess(tree, [domain, h, n, scheme, args.solver], args.tol,
                                                          args.goal_patch if name == "this" or args.patch_against
                                                          else None))
                        if runs[name][-1] is None:
                            return 1
                for name, _ in trees:
                    rows.append(_median_run(runs[name], name))
                    print(table(rows[-1:]).splitlines()[-1] + ("" if name == "this" else "   (against)"), flush=True)
                if args.against:
                    ratios.append({"domain": Path(domain).stem, "scheme": scheme, "h": float(h), "n_theta": int(n),
                                   "ratio": rows[-2]["total_s"] / rows[-1]["total_s"]})
                    print(f"  median total, this tree / against: {ratios[-1]['ratio']:.2f}", flush=True)
    print()
    print(f"solver {args.solver}, {machine()}")
    print(table([r for r in rows if r["tree"] == "this"]))
    result = stamp("bench_solve", {"tol": args.tol, "date": time.strftime("%Y-%m-%d %H:%M:%S"), "repeat": args.repeat,
                                   "goal_patch": args.goal_patch, "patch_against": args.patch_against, "rows": rows})
    if args.against:
        result.update(against=str(trees[1][1]), against_commit=commit(trees[1][1]), ratios=ratios)
    write_json(args.json, result)
    if rows and "rms_far" in rows[0]:
        png = Path(args.json).with_suffix(".png")
        plot([r for r in rows if r["tree"] == "this" and "rms_far" in r], png)
        print(f"wrote {png}")
    return 0


def plot(rows, path: Path) -> None:
    """Error against unknowns and against seconds, one line per domain and scheme."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    keys = sorted({(r["domain"], r["scheme"]) for r in rows})
    for domain, scheme in keys:
        rs = sorted((r for r in rows if r["domain"] == domain and r["scheme"] == scheme), key=lambda r: r["unknowns"])
        style = "-o" if scheme != "upwind" else "--s"
        for ax, x in zip(axes, ("unknowns", "total_s")):
            ax.loglog([r[x] for r in rs], [r["rms_far"] for r in rs], style, label=f"{domain} {scheme}")
    for ax, xl in zip(axes, ("unknowns", "wall time, s (assembly + set-up + solve)")):
        ax.axhline(0.008, color="k", lw=0.8, ls=":")
        ax.set_xlabel(xl)
        ax.set_ylabel("RMS error in g vs Monte Carlo")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title("error per unknown (dotted: target 0.008)")
    axes[1].set_title("error per second")
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
