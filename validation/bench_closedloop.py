"""Benchmark one closed-loop evaluation of a leg: the quantized ω* controller's success field
(``closed_loop_field``) at the default resolution, each case in a fresh process, after the leg's
own field solve (not timed). Prints a table and writes JSON to
``validation/results/bench_closedloop.json`` (with the commit and machine it measured).

    python -m validation.bench_closedloop                         # left and a 140 × 200 mm corridor leg
    python -m validation.bench_closedloop --profiles octoroach octoroach_slow --repeat 3
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

from validation.common import RESULTS, ROOT, machine, stamp, write_json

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
    p.add_argument("--case", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(*args.case)))
        return 0
    rows = []
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    print(f"{'case':<9} {'profile':<15} {'unknowns':>10} {'assembly':>8} {'set-up':>7} {'solve':>7} {'total':>7} "
          f"{'its':>4} {'peak MB':>8}   totals")
    for case in args.cases:
        for prof in args.profiles:
            runs = []
            for _ in range(args.repeat):
                out = subprocess.run([sys.executable, "-m", "validation.bench_closedloop", "--case", case, prof],
                                     capture_output=True, text=True, env=env, cwd=ROOT)
                if out.returncode != 0:
                    print(out.stderr, file=sys.stderr)
                    return 1
                runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
            med = sorted(runs, key=lambda r: r["total_s"])[(len(runs) - 1) // 2]
            rows.append({**med, "totals_s": [r["total_s"] for r in runs],
                         "median_total_s": statistics.median(r["total_s"] for r in runs)})
            r = rows[-1]
            print(f"{case:<9} {prof:<15} {r['unknowns']:>10,} {r['assembly_s']:>8.2f} {r['setup_s']:>7.2f} "
                  f"{r['solve_s']:>7.2f} {r['total_s']:>7.2f} {r['iterations']:>4d} {r['peak_rss_mb']:>8.0f}   "
                  + " ".join(f"{t:.2f}" for t in r["totals_s"]), flush=True)
    print(machine())
    write_json(args.json, stamp("bench_closedloop", {"date": time.strftime("%Y-%m-%d %H:%M:%S"),
                                                     "repeat": args.repeat, "rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
