"""The solver's stopping tolerance against the algebraic error it leaves in g and in ω* (issue 16's speed lever).

For the canonical domains and a 300 x 200 mm room with one obstacle at the default resolution,
and the closed-loop field of the left leg, with the default scheme, solves once at ``tol = 1e-12`` (the reference) and at
each candidate tolerance (the true relative residual the solver stops at), and prints the
largest |g - g_ref| over all nodes, the iterations and the solve time (setup + Krylov; the same
assembled system, so the times compare within the run). For the canonical domains also ω* =
σ² ∂θ log g: the fraction of interior nodes whose quantized command (default profile) differs
from the reference's, over all of them and over those with g > 1e-3. Writes
``validation/results/tolerance_check.json``.

    python -m validation.tolerance_check [--tols 1e-10 1e-8 1e-7 1e-6]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


from validation.common import ROOT, save_result

ROOM = ROOT / "validation" / "room.toml"


def cases():
    import srhc_pde
    from srhc_pde.numerics.closedloop import closed_loop_field
    from srhc_pde.core.commands import load_profile
    from srhc_pde.formats.domainfile import load_domain
    from srhc_pde.core.grid import classify_nodes
    from srhc_pde.numerics.assembly import Discretization
    from srhc_pde.numerics.fieldsolve import DEFAULT_SCHEME, make_grid

    model = srhc_pde.DubinsModel()
    for name in ("straight", "left", "right", "room"):
        d = load_domain(ROOM if name == "room" else name)
        grid = make_grid(d)
        fam = Discretization(grid, classify_nodes(grid, d), model.v, model.sigma, scheme=DEFAULT_SCHEME, domain=d)
        yield name, fam, fam.system(), grid
    left = srhc_pde.solve_field(load_domain("left"), model)
    prof = load_profile("octoroach")
    ref = closed_loop_field(left, prof, model, tol=1e-12)
    yield "left, closed loop", None, (left, prof, model, ref), None


def commands(system, x, grid, labels):
    """Quantized ω* command per interior node (default profile) and g there."""
    import srhc_pde
    from srhc_pde.core.commands import load_profile
    from srhc_pde.core.field import omega_from_g
    from srhc_pde.core.grid import INTERIOR

    g = np.clip(system.full(x), 0, 1).reshape(grid.shape)
    om = omega_from_g(g, srhc_pde.DubinsModel().sigma ** 2, grid.dtheta)
    interior = labels == INTERIOR
    return load_profile("octoroach").quantize(om[interior]), g[interior]


def main(argv=None) -> int:

    from srhc_pde.numerics.closedloop import closed_loop_field
    from srhc_pde.numerics.solvers import make_solver

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tols", type=float, nargs="+", default=[1e-10, 1e-8, 1e-7, 1e-6])
    args = p.parse_args(argv)
    rows = []
    print(f"{'case':<20} {'unknowns':>10} {'tol':>7} {'its':>4} {'solve s':>8} {'max |g - g_ref|':>16}")
    for name, fam, system, grid in cases():
        if fam is None:  # closed loop: solved by closed_loop_field itself
            left, prof, model, ref = system
            g_ref, n = ref.g, int(ref.meta["stats"]["unknowns"])
            runs = []
            for tol in args.tols:
                f = closed_loop_field(left, prof, model, tol=tol)
                st = f.meta["stats"]
                runs.append((tol, st["iterations"], st["setup_s"] + st["solve_s"], float(np.abs(f.g - g_ref).max()), None))
        else:
            n = system.A.shape[0]
            x_ref, _ = make_solver("auto", tol=1e-12)(system.A, system.b, family=fam)
            cmd_ref = commands(system, x_ref, grid, fam.labels) if name != "room" else None
            runs = []
            for tol in args.tols:
                t0 = time.perf_counter()
                x, st = make_solver("auto", tol=tol)(system.A, system.b, family=fam)
                secs = time.perf_counter() - t0
                cmp = None
                if cmd_ref is not None:
                    c, _ = commands(system, x, grid, fam.labels)
                    differ = c != cmd_ref[0]
                    cmp = {"all": float(differ.mean()), "g_above_1e-3": float(differ[cmd_ref[1] > 1e-3].mean())}
                runs.append((tol, st["iterations"], secs, float(np.abs(x - x_ref).max()), cmp))
        for tol, its, secs, err, cmp in runs:
            rows.append({"case": name, "unknowns": n, "tol": tol, "iterations": its, "solve_s": secs,
                         "max_abs_error": err, "commands_differ": cmp})
            extra = "" if cmp is None else f"   commands differ at {cmp['all']:.2e} of nodes ({cmp['g_above_1e-3']:.1e} where g > 1e-3)"
            print(f"{name:<20} {n:>10,} {tol:>7.0e} {its:>4} {secs:>8.2f} {err:>16.2e}{extra}", flush=True)
    save_result("tolerance_check", {"rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
