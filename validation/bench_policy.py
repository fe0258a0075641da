"""Policy iteration with optimistic (loose) evaluations against exact ones (``best_policy``'s
``optimistic``), slow-turning profile: the canonical left leg at the default resolution and the
re-planning benchmark's room (``Replanner(horizon="room")``'s leg: the clutter room less the 30 mm
half-width) at 4 mm / 32 headings. Each case is run ``--repeat`` times alternating the two, in this
process after one solve of the field (its assembly and solve are not timed); prints a table with
the median seconds, the evaluations (all and exact), the largest difference in p* and the nodes
whose command differs, and writes ``validation/results/bench_policy.json``.

    python -m validation.bench_policy --repeat 3
    python -m validation.bench_policy --against /tmp/before --repeat 2   # A/B: the default policy iteration
                                                                           # in fresh processes, alternating trees

With ``--against`` each case runs ``best_policy`` with its defaults in fresh processes (this tree's
package and the other's, alternating; the field solve not timed), and the table gives the median
seconds of both, the linear-solver steps of each fine evaluation, and the largest difference in p*
and the commands that differ between the trees (written to ``bench_policy_ab.json`` unless
``--json`` says otherwise).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from validation.common import RESULTS, ROOT, commit, run_in_tree, save_result


def _cases(half_width: float):
    import srhc_pde
    from srhc_pde.planning.planner import room_domain
    from validation.arenas import REQUESTS
    from validation.success_bound import scenario_region

    yield "left", srhc_pde.load_domain(ROOT / "meshes" / "left.toml"), (None, None)
    free, _ = scenario_region("recovery", "body", half_width)
    yield "clutter room", room_domain(free, REQUESTS["clutter"][1], 20.0, "clutter-room"), (4.0, 32)


def _profile_and_model():
    import srhc_pde
    from srhc_pde.core.commands import load_profile

    prof = load_profile("octoroach_slow")
    return prof, srhc_pde.DubinsModel(*(prof.model or (20.0, 0.25)))


def run_case(name: str, out: str) -> dict:
    """One default ``best_policy`` of case ``name`` in this process; p* and the policy to ``out`` (.npz)."""
    import srhc_pde
    from srhc_pde.numerics.policy import best_policy

    prof, model = _profile_and_model()
    domain, (h, nt) = next((d, hn) for n, d, hn in _cases(prof.half_width_mm or 0.0) if n == name)
    field = srhc_pde.solve_field(domain, model, h=h, n_theta=nt)
    t0 = time.perf_counter()
    best = best_policy(field, prof, model)
    seconds = time.perf_counter() - t0
    np.savez(out, g=best.g, policy=best.policy)
    it = best.meta["policy_iteration"]
    return {"case": name, "unknowns": field.stats["unknowns"], "s": seconds, "evaluations": it["iterations"],
            "exact_evaluations": it["exact_iterations"],
            "solver_steps": [r["solver_iterations"] for r in it["history"]],
            "coarse_wall_s": sum(level["wall_s"] for level in it["levels"])}


def _against(tree: Path, repeat: int, path) -> int:
    import tempfile

    trees = [("this", ROOT), ("against", tree.resolve())]
    rows = []
    print(f"{'case':<13} {'tree':<8} {'unknowns':>10} | {'median s':>8} {'evals':>5} | solver steps of each evaluation")
    with tempfile.TemporaryDirectory(prefix="bench_policy_") as tmp:
        for name, _, _ in _cases(_profile_and_model()[0].half_width_mm or 0.0):
            runs = {t: [] for t, _ in trees}
            for k in range(repeat):
                for t, where in trees:  # alternating, so both trees see the same machine load
                    r = run_in_tree(where, "validation.bench_policy", ["--case", name, f"{tmp}/{t}.npz"])
                    if r is None:
                        return 1
                    runs[t].append(r)
            a, b = (np.load(f"{tmp}/{t}.npz") for t, _ in trees)
            inside = a["policy"] >= 0
            for t, _ in trees:
                last = runs[t][-1]
                rows.append({**last, "tree": t, "s_all": [r["s"] for r in runs[t]],
                             "median_s": float(np.median([r["s"] for r in runs[t]]))})
                print(f"{name:<13} {t:<8} {last['unknowns']:>10,} | {rows[-1]['median_s']:>8.1f} "
                      f"{last['evaluations']:>5} | {last['solver_steps']}", flush=True)
            diff = {"max_abs_dp": float(np.abs(a["g"] - b["g"]).max()),
                    "commands_differ": int((a["policy"] != b["policy"])[inside].sum()),
                    "interior_nodes": int(inside.sum())}
            rows[-2].update(diff)
            print(f"  this / against {rows[-2]['median_s'] / rows[-1]['median_s']:.2f}; max |dp*| "
                  f"{diff['max_abs_dp']:.1e}, commands differ at {diff['commands_differ']:,} of "
                  f"{diff['interior_nodes']:,} nodes", flush=True)
    prof, model = _profile_and_model()
    save_result("bench_policy_ab", {"profile": prof.name, "model": model.describe(), "repeat": repeat,
                                    "against": str(tree), "against_commit": commit(tree), "rows": rows}, path)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--against", metavar="TREE", type=Path, help="A/B the default policy iteration against the "
                   "package of this tree (a checkout of another commit)")
    p.add_argument("--json", default=None, help="with --against: the result file (default "
                   f"{RESULTS / 'bench_policy_ab.json'})")
    p.add_argument("--case", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(*args.case)))
        return 0
    if args.against:
        return _against(args.against, args.repeat, args.json)
    import srhc_pde
    from srhc_pde.numerics.policy import best_policy

    prof, model = _profile_and_model()
    rows = []
    print(f"{'case':<13} {'unknowns':>10} | {'exact s':>8} {'evals':>5} | {'optimistic s':>12} {'evals (exact)':>13} | "
          f"{'ratio':>5} {'max |dp|':>9} {'commands differ':>15}")
    for name, domain, (h, nt) in _cases(prof.half_width_mm or 0.0):
        field = srhc_pde.solve_field(domain, model, h=h, n_theta=nt)
        times = {"exact": [], "optimistic": []}
        out = {}
        for _ in range(args.repeat):
            for how, opt in (("exact", None), ("optimistic", 1e-3)):
                t0 = time.perf_counter()
                out[how] = best_policy(field, prof, model, optimistic=opt)
                times[how].append(time.perf_counter() - t0)
        a, b = out["exact"], out["optimistic"]
        inside = a.policy >= 0
        row = {"case": name, "h": field.grid.h, "n_theta": field.grid.n_theta, "unknowns": field.stats["unknowns"],
               **{f"{k}_s": times[k] for k in times},
               **{f"{k}_median_s": float(np.median(times[k])) for k in times},
               "exact_evaluations": a.meta["policy_iteration"]["iterations"],
               "optimistic_evaluations": b.meta["policy_iteration"]["iterations"],
               "optimistic_exact_evaluations": b.meta["policy_iteration"]["exact_iterations"],
               "max_abs_dp": float(np.abs(a.g - b.g).max()),
               "commands_differ": int((a.policy != b.policy)[inside].sum()), "interior_nodes": int(inside.sum())}
        rows.append(row)
        print(f"{name:<13} {row['unknowns']:>10,} | {row['exact_median_s']:>8.1f} {row['exact_evaluations']:>5} | "
              f"{row['optimistic_median_s']:>12.1f} {row['optimistic_evaluations']:>6} ({row['optimistic_exact_evaluations']:>2}) "
              f"     | {row['optimistic_median_s'] / row['exact_median_s']:>5.2f} {row['max_abs_dp']:>9.1e} "
              f"{row['commands_differ']:>15,}", flush=True)
    save_result("bench_policy", {"profile": prof.name, "model": model.describe(), "repeat": args.repeat, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
