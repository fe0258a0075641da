"""Near-goal accuracy (issue 16): where the error comes from, and what a finer goal patch buys.

For each canonical domain, against the committed reference's near-goal states (2–15 mm from the
goal disc's edge, headed within ±30° of grazing it):

1. *nodes or evaluation*: Monte Carlo (20 000 paths) at the grid node nearest each state, against
   the default field's value at that node;
2. *the evaluation bound*: at the worst of those states, Monte Carlo at the nodes the field
   interpolates from, interpolated the same way (what exact node values would give);
3. *a goal patch* (:mod:`srhc_pde.core.patch`, ``--h``): the same scheme on a finer grid over
   D ∩ (goal ± (R + 20 mm)), with the default field's g as Dirichlet data where paths cross the
   patch's artificial edges; its near-goal errors as the patched field reads them, and — a
   prototype, not the package's method — with its values written back into the default grid's
   nodes within 12 mm of the goal's edge (blended out by 18 mm), as they are and
   Richardson-extrapolated (2·g_fine − g_default).

Writes ``validation/results/near_goal_check.json``.

    python -m validation.near_goal_check [--h 0.5 0.25]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


from validation.common import save_result

MARGIN = 20.0  # mm of patch around the goal disc (the GoalPatch default)


def written_back(coarse, fine, model, factor: float):
    """The default field with the patch's values (``factor`` 1) or their Richardson extrapolation
    (``factor`` 2) at its nodes within 12 mm of the goal's edge, blended out by 18 mm."""
    from srhc_pde.core.field import Field, omega_from_g
    from srhc_pde.core.grid import INTERIOR

    cg, fg = coarse.grid, fine.grid
    X, Y = np.meshgrid(cg.x, cg.y, indexing="ij")
    (cx, cy), r = coarse.domain.goal.center, coarse.domain.goal.radius
    fi, fj = np.rint(X / fg.h - fg.i0).astype(int), np.rint(Y / fg.h - fg.j0).astype(int)
    ok = (fi >= 0) & (fi < fg.nx) & (fj >= 0) & (fj < fg.ny) & (coarse.labels == INTERIOR)
    ok &= (np.abs(X - cx) <= r + MARGIN - 3) & (np.abs(Y - cy) <= r + MARGIN - 3)
    ii, jj = np.nonzero(ok)
    keep = fine.labels[fi[ii, jj], fj[ii, jj]] == INTERIOR
    ii, jj = ii[keep], jj[keep]
    w = np.clip((18.0 - (np.hypot(X - cx, Y - cy) - r)[ii, jj]) / 6.0, 0.0, 1.0)[:, None]
    g = coarse.g.copy()
    g[ii, jj] = np.clip(coarse.g[ii, jj] + factor * w * (fine.g[fi[ii, jj], fj[ii, jj]] - coarse.g[ii, jj]), 0, 1)
    return Field(coarse.domain, cg, g, omega_from_g(g, model.sigma**2, cg.dtheta), coarse.labels, dict(coarse.meta))


def evaluation_bound(field, d, model, q, pq, workers: int) -> dict:
    """At the worst near-goal state: Monte Carlo (20 000 paths) at the nodes the field interpolates
    from there (2 × 2 planar nodes × 4 headings), interpolated as the field does — the error that
    remains with exact node values."""
    from srhc_pde.montecarlo.fieldestimate import hit_probability_mc

    g = field.probability(q)
    s = int(np.argmax(np.abs(g - pq)))
    gr = field.grid
    i, j, k = (v[0] for v in gr.cells(q[s: s + 1])[:3])
    nodes = np.array([(i + di, j + dj, (k + dk) % gr.n_theta)
                      for di in (0, 1) for dj in (0, 1) for dk in (-1, 0, 1, 2)])
    states = np.column_stack([gr.x[nodes[:, 0]], gr.y[nodes[:, 1]], gr.theta[nodes[:, 2]]])
    mc = hit_probability_mc(d, model, states, 20000, seed=78, workers=workers)
    values = field.g.copy()
    values[nodes[:, 0], nodes[:, 1], nodes[:, 2]] = mc.p
    return {"state": q[s].tolist(), "mc": float(pq[s]), "field": float(g[s]), "nodes": len(nodes),
            "interpolated_mc": float(field.grid.interpolate(values, q[s: s + 1], cubic_theta=True)[0]),
            "node_errors_max": float(np.abs(field.g[nodes[:, 0], nodes[:, 1], nodes[:, 2]] - mc.p).max())}


def stats(e):
    return {"rms": float(np.sqrt(np.mean(e**2))), "max": float(np.abs(e).max())}


def main(argv=None) -> int:
    import srhc_pde
    from srhc_pde.formats.domainfile import load_domain
    from srhc_pde.montecarlo.fieldestimate import hit_probability_mc
    from srhc_pde.report import load_reference

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--h", type=float, nargs="+", default=[0.5, 0.25], help="patch spacings, mm")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    model = srhc_pde.DubinsModel()
    out = {}
    for name in ("straight", "left", "right"):
        d, ref = load_domain(name), load_reference(name)
        goal, far = ref["near_goal"], ref["far"]
        q, pq = ref["states"][goal], ref["p"][goal]
        coarse = srhc_pde.solve_field(d, model)
        gr = coarse.grid
        i, j, k = gr.nearest_nodes(q)
        nodes = np.column_stack([gr.x[i], gr.y[j], gr.theta[k]])
        mc = hit_probability_mc(d, model, nodes, 20000, seed=77, workers=args.workers)
        row = {"default": stats(coarse.probability(q) - pq), "nodes": stats(coarse.g[i, j, k] - mc.p)}
        print(f"{name}: default near-goal RMS {row['default']['rms']:.4f} max {row['default']['max']:.4f}; at the "
              f"nearest nodes, node value vs Monte Carlo there: RMS {row['nodes']['rms']:.4f} max "
              f"{row['nodes']['max']:.4f}", flush=True)
        row["evaluation_bound"] = evaluation_bound(coarse, d, model, q, pq, args.workers)
        b = row["evaluation_bound"]
        print(f"  worst state {np.round(b['state'], 2).tolist()}: Monte Carlo {b['mc']:.3f}, field {b['field']:.3f}, "
              f"Monte Carlo at its {b['nodes']} nodes interpolated as the field does {b['interpolated_mc']:.3f}",
              flush=True)
        for h in args.h:
            t0 = time.perf_counter()
            patched = srhc_pde.add_goal_patch(coarse, model, srhc_pde.GoalPatch(h, MARGIN))
            fine, n, secs = patched.patch, patched.patch.stats["unknowns"], time.perf_counter() - t0
            r = {"unknowns": n, "seconds": secs, "patched": stats(patched.probability(q) - pq)}
            for label, factor in (("written_back", 1.0), ("richardson", 2.0)):
                f2 = written_back(coarse, fine, model, factor)
                e = f2.probability(ref["states"]) - ref["p"]
                r[label] = stats(e[goal]) | {"far_rms": float(np.sqrt(np.mean(e[far] ** 2)))}
            row[f"patch_h{h:g}"] = r
            print(f"  goal patch h = {h:g} mm ({n:,} unknowns, {secs:.1f} s): patched RMS {r['patched']['rms']:.4f} max "
                  f"{r['patched']['max']:.4f}; written back {r['written_back']['rms']:.4f} / "
                  f"{r['written_back']['max']:.4f}; Richardson {r['richardson']['rms']:.4f} / "
                  f"{r['richardson']['max']:.4f} (far RMS {r['richardson']['far_rms']:.4f})", flush=True)
        out[name] = row
    save_result("near_goal_check", {"domains": out, "margin_mm": MARGIN})
    return 0


if __name__ == "__main__":
    sys.exit(main())
