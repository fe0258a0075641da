"""Benchmark the field solve: cost and accuracy over refinements of the canonical domains.

Each case runs in a fresh subprocess, so its timings include a cold start and its peak
resident memory is its own. Accuracy is measured against the committed Monte Carlo reference
(validation/reference/mc_<domain>.json, 20 000 paths per state; its own 95 % half-width is up
to 0.007, so RMS errors near 0.003 are at its noise floor): RMS and max error at the states
≥ 5 mm from walls, and max error at the states 0.1–5 mm from a wall. Prints a table, writes
JSON (with the commit and machine it measured) to ``validation/results/bench_solve.json`` and
a plot of error against unknowns and against seconds to ``validation/results/bench_solve.png``.

    python validation/bench_solve.py                              # all domains, aligned and upwind
    python validation/bench_solve.py --domains left --levels 4:16 2:32
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "validation" / "results"


def run_case(domain: str, h: float, n_theta: int, scheme: str, solver: str, tol: float | None = None) -> dict:
    """Solve one case in this process and return its statistics (used by the subprocess)."""
    import pyamg  # noqa: F401  (imports are start-up, not solve time)
    import scipy.sparse.linalg  # noqa: F401

    import srhc_pde
    from srhc_pde import aligned  # noqa: F401

    d = srhc_pde.load_domain(ROOT / "meshes" / f"{domain}.toml")
    t0 = time.perf_counter()
    f = srhc_pde.solve_field(d, srhc_pde.DubinsModel(), h=h, n_theta=n_theta, scheme=scheme, solver=solver,
                             **({} if tol is None else {"tol": tol}))
    total = time.perf_counter() - t0
    st = f.stats
    acc = {}
    if domain in ("straight", "left", "right"):
        from srhc_pde.report import _errors, load_reference

        acc = {k: v for k, v in _errors(f, load_reference(domain)).items() if k != "g"}
    return {**acc,
        "domain": domain, "h": h, "n_theta": n_theta, "scheme": scheme, "solver": st["method"],
        "unknowns": st["unknowns"], "nonzeros": st["nonzeros"], "assembly_s": st["assembly_s"],
        "setup_s": st["setup_s"], "solve_s": st["solve_s"], "total_s": total, "iterations": st["iterations"],
        "residual": st["residual"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                               text=True).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def save_result(name: str, doc: dict) -> Path:
    """Write ``doc`` (with the commit and machine added) to ``validation/results/<name>.json``."""
    doc = {"benchmark": name, "commit": _commit(), "machine": machine(), **doc}
    path = RESULTS / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)
    print(f"wrote {path}")
    return path


def machine() -> dict:
    return {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine()}


COLUMNS = [("domain", "{:<8}"), ("scheme", "{:<8}"), ("h", "{:>4g}"), ("n_theta", "{:>4d}"), ("unknowns", "{:>10,}"),
           ("nonzeros", "{:>11,}"), ("assembly_s", "{:>8.2f}"), ("setup_s", "{:>7.2f}"), ("solve_s", "{:>7.2f}"),
           ("total_s", "{:>7.2f}"), ("iterations", "{:>5d}"), ("residual", "{:>8.1e}"), ("peak_rss_mb", "{:>8.0f}"),
           ("rms_far", "{:>7.4f}"), ("max_far", "{:>7.4f}"), ("max_near", "{:>7.4f}"), ("max_near_goal", "{:>7.4f}")]
HEADERS = ["domain", "scheme", "h mm", "nθ", "unknowns", "nonzeros", "assembly", "set-up", "solve", "total", "its",
           "residual", "peak MB", "RMS err", "max err", "max near", "max goal"]


def table(rows) -> str:
    widths = [max(len(hd), *(len(fmt.format(r[k])) for r in rows)) for (k, fmt), hd in zip(COLUMNS, HEADERS)]
    lines = [" | ".join(hd.rjust(w) for hd, w in zip(HEADERS, widths)),
             "-|-".join("-" * w for w in widths)]
    for r in rows:
        lines.append(" | ".join(fmt.format(r[k]).rjust(w) for (k, fmt), w in zip(COLUMNS, widths)))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domains", nargs="+", default=["straight", "left", "right"])
    p.add_argument("--levels", nargs="+", default=["4:16", "2:32", "1:64"], help="h:n_theta pairs")
    p.add_argument("--schemes", nargs="+", default=None, help="schemes (default: the default scheme and upwind)")
    p.add_argument("--solver", default="auto")
    p.add_argument("--tol", type=float, default=None, help="solver tolerance (default: the solver's)")
    p.add_argument("--json", default=str(RESULTS / "bench_solve.json"))
    p.add_argument("--case", nargs=5, metavar=("DOMAIN", "H", "NTHETA", "SCHEME", "SOLVER"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.case:
        d, h, n, scheme, solver = args.case
        print(json.dumps(run_case(d, float(h), int(n), scheme, solver, args.tol)))
        return 0
    from srhc_pde.pipeline import DEFAULT_SCHEME

    schemes = args.schemes or list(dict.fromkeys([DEFAULT_SCHEME, "upwind"]))
    rows = []
    print(" | ".join(HEADERS), flush=True)
    for domain in args.domains:
        for scheme in schemes:
            for level in args.levels:
                h, n = level.split(":")
                out = subprocess.run([sys.executable, __file__, "--case", domain, h, n, scheme, args.solver]
                                     + ([] if args.tol is None else ["--tol", str(args.tol)]),
                                     capture_output=True, text=True)
                if out.returncode != 0:
                    print(out.stderr, file=sys.stderr)
                    return 1
                rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
                print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(f"solver {args.solver}, {machine()}")
    print(table(rows))
    result = {"benchmark": "bench_solve", "commit": _commit(), "tol": args.tol, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
              "machine": machine(), "rows": rows}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(args.json).with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, args.json)
    print(f"wrote {args.json}")
    if rows and "rms_far" in rows[0]:
        png = Path(args.json).with_suffix(".png")
        plot(rows, png)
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
