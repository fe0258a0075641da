"""Benchmark Monte Carlo throughput (path-steps per second) with 1 and 2 workers.

Fixed workload: 12 start states on the straight domain (its whole length, headings toward the
goal), 32 768 paths each, dt = 0.01 s. Prints a table and writes
``validation/results/bench_montecarlo.json``.
"""

from __future__ import annotations

import sys

import numpy as np


from validation.common import ROOT, save_result


def main() -> int:
    import srhc_pde
    from srhc_pde.montecarlo.fieldestimate import hit_probability_mc

    d = srhc_pde.load_domain(ROOT / "meshes" / "straight.toml")
    m = srhc_pde.DubinsModel()
    q = np.array([[x, y, 0.0] for x in (0.0, 50.0, 100.0, 150.0) for y in (-20.0, 0.0, 20.0)])
    rows = []
    for workers in (1, 2):
        r = hit_probability_mc(d, m, q, 32768, seed=1, workers=workers)
        rows.append({"workers": workers, "path_steps": int(r.steps), "wall_s": r.wall_s,
                     "path_steps_per_s": r.steps / r.wall_s})
        print(f"workers {workers}: {r.steps:,} path-steps in {r.wall_s:.2f} s = {r.steps / r.wall_s / 1e6:.1f} M/s",
              flush=True)
    print(f"speed-up with 2 workers: {rows[1]['path_steps_per_s'] / rows[0]['path_steps_per_s']:.2f}x")
    out = {"rows": rows}
    save_result("bench_montecarlo", out, depends_on_scheme=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
