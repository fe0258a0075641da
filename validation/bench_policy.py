"""Policy iteration with optimistic (loose) evaluations against exact ones (``best_policy``'s
``optimistic``), slow-turning profile: the canonical left leg at the default resolution and the
re-planning benchmark's room (``Replanner(horizon="room")``'s leg: the clutter room less the 30 mm
half-width) at 4 mm / 32 headings. Each case is run ``--repeat`` times alternating the two, in this
process after one solve of the field (its assembly and solve are not timed); prints a table with
the median seconds, the evaluations (all and exact), the largest difference in p* and the nodes
whose command differs, and writes ``validation/results/bench_policy.json``.

    python -m validation.bench_policy --repeat 3
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from validation.common import ROOT, save_result


def _cases(half_width: float):
    import srhc_pde
    from srhc_pde.planning.planner import room_domain
    from validation.arenas import REQUESTS
    from validation.success_bound import scenario_region

    yield "left", srhc_pde.load_domain(ROOT / "meshes" / "left.toml"), (None, None)
    free, _ = scenario_region("recovery", "body", half_width)
    yield "clutter room", room_domain(free, REQUESTS["clutter"][1], 20.0, "clutter-room"), (4.0, 32)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    import srhc_pde
    from srhc_pde.core.commands import load_profile
    from srhc_pde.numerics.policy import best_policy

    prof = load_profile("octoroach_slow")
    model = srhc_pde.DubinsModel(*(prof.model or (20.0, 0.25)))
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
