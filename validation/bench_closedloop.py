"""Benchmark one closed-loop evaluation of a leg: the quantized ω* controller's success field
(``closed_loop_field``) at the default resolution, each case in a fresh process, after the leg's
own field solve (not timed). Prints a table and writes JSON to
``validation/results/bench_closedloop.json`` (with the commit and machine it measured).

    python -m validation.bench_closedloop                         # left and a 140 × 200 mm corridor leg
    python -m validation.bench_closedloop --profiles octoroach octoroach_slow --repeat 3
    python -m validation.bench_closedloop --against /tmp/before   # A/B, alternating, against another tree
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time
from pathlib import Path

from validation.common import RESULTS, ROOT, commit, machine, run_in_tree, stamp, write_json

CASES = ("left", "corridor")


def _domain(name: str):
    import srhc_pde

    if name == "corridor":  # a planned open-floor leg of the default plan settings
        from srhc_pde.planning.planner import PlanSettings, leg_domain
        from shapely.geometry import box

        s = PlanSettings()
        return leg_domain(box(-500, -500, 1000, 500), (0.0, 0.0), (200.0, 0.0), s, "corridor", "bench").domain
    return srhc_pde.load_domain(ROOT / "meshes" / f"{name}.toml")


def run_case(name: str, profile: str) -> dict:
    import srhc_pde

    d = _domain(name)
    model = srhc_pde.DubinsModel()
    field = srhc_pde.solve_field(d, model)
    prof = srhc_pde.load_profile(profile)
    t0 = time.perf_counter()
    cl = srhc_pde.closed_loop_field(field, prof, model)
    total = time.perf_counter() - t0
    st = cl.stats
    return {"case": name, "profile": profile, "unknowns": st["unknowns"], "assembly_s": st["assembly_s"],
            "setup_s": st["setup_s"], "solve_s": st["solve_s"], "total_s": total, "iterations": st["iterations"],
            "field_total_s": sum(field.stats[k] for k in ("assembly_s", "setup_s", "solve_s")),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    p.add_argument("--profiles", nargs="+", default=["octoroach", "octoroach_slow"])
    p.add_argument("--repeat", type=int, default=3, help="fresh processes per case; the median total is kept")
    p.add_argument("--json", default=str(RESULTS / "bench_closedloop.json"))
    p.add_argument("--against", metavar="TREE", help="also run each case with the package of this tree "
                   "(a checkout of another commit), alternating with this one")
    p.add_argument("--case", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(*args.case)))
        return 0
    trees = [("this", ROOT)] + ([("against", Path(args.against).resolve())] if args.against else [])
    rows = []
    print(f"{'case':<9} {'profile':<15} {'tree':<8} {'unknowns':>10} {'assembly':>8} {'set-up':>7} {'solve':>7} "
          f"{'total':>7} {'its':>4} {'peak MB':>8}   totals")
    for case in args.cases:
        for prof in args.profiles:
            runs = {name: [] for name, _ in trees}
            for _ in range(args.repeat):
                for name, tree in trees:  # alternating, so both trees see the same machine load
                    runs[name].append(run_in_tree(tree, "validation.bench_closedloop", ["--case", case, prof]))
                    if runs[name][-1] is None:
                        return 1
            for name, _ in trees:
                med = sorted(runs[name], key=lambda r: r["total_s"])[(len(runs[name]) - 1) // 2]
                rows.append({**med, "tree": name, "totals_s": [r["total_s"] for r in runs[name]],
                             "median_total_s": statistics.median(r["total_s"] for r in runs[name])})
                r = rows[-1]
                print(f"{case:<9} {prof:<15} {name:<8} {r['unknowns']:>10,} {r['assembly_s']:>8.2f} "
                      f"{r['setup_s']:>7.2f} {r['solve_s']:>7.2f} {r['total_s']:>7.2f} {r['iterations']:>4d} "
                      f"{r['peak_rss_mb']:>8.0f}   " + " ".join(f"{t:.2f}" for t in r["totals_s"]), flush=True)
            if args.against:
                print(f"  median total, this tree / against: {rows[-2]['total_s'] / rows[-1]['total_s']:.2f}",
                      flush=True)
    print(machine())
    doc = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "repeat": args.repeat, "rows": rows}
    if args.against:
        doc.update(against=str(trees[1][1]), against_commit=commit(trees[1][1]))
    write_json(args.json, stamp("bench_closedloop", doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
