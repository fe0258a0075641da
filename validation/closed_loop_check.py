"""Closed-loop PDE against closed-loop Monte Carlo, per canonical leg (issue target: agreement
within the 99 % interval at ≥ 90 % of start states, ≥ 10 000 runs per state).

For each canonical domain, at the default resolution and with the given profile: the quantized
ω* controller's success probability from the closed-loop PDE, and from Monte Carlo with
continuous feedback (commands updated every 0.01 s step) at ``--states`` start states (half
random, half heading roughly toward the goal, all ≥ 5 mm from walls), ``--runs`` runs each; and,
beside it, Monte Carlo with the feedback sampled at 3 Hz. Prints a table and writes
``validation/results/closed_loop_check.json``.

    python -m validation.closed_loop_check [--profile meshes/profiles/octoroach_slow.toml]
    python -m validation.closed_loop_check --finer 0.5:64 0.5:32

``--finer H:NTHETA`` also solves each closed loop on that grid (the same controller: each node
commanded as the controller commands at that state, ``closed_loop_field(..., h=H, n_theta=NTHETA)``)
and reports it against the same Monte Carlo runs as extra columns; with the default nθ, also both
grids' values extrapolated to h → 0 (``extrapolated_success``, as ``srhc-pde mission
--closed-loop-h`` reports them).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


from validation.common import ROOT, save_result
from validation.make_mc_reference import sample_states


def agreement(pde, mc, low, high) -> tuple[int, float]:
    """Start states with the PDE inside the Monte Carlo 99 % interval, and the largest |PDE − MC|."""
    return int(((pde >= low) & (pde <= high)).sum()), float(np.abs(pde - mc).max())


def main(argv=None) -> int:
    import srhc_pde
    from srhc_pde.numerics.closedloop import closed_loop_field, extrapolated_success
    from srhc_pde.core.commands import load_profile
    from srhc_pde.core.feedback import CommandFeedback
    from srhc_pde.montecarlo.fieldestimate import hit_probability_mc
    from srhc_pde.numerics.fieldsolve import DEFAULT_H, DEFAULT_N_THETA

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profile", default=str(ROOT / "meshes" / "profiles" / "octoroach.toml"))
    p.add_argument("--states", type=int, default=10)
    p.add_argument("--runs", type=int, default=10000)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--finer", nargs="*", default=[], metavar="H:NTHETA",
                   help="also solve the closed loop on these grids (spacing mm : headings)")
    p.add_argument("--json", default=str(ROOT / "validation" / "results" / "closed_loop_check.json"))
    args = p.parse_args(argv)
    profile = load_profile(args.profile)
    model = srhc_pde.DubinsModel()
    rows = []
    solve_s: dict = {}
    for k, name in enumerate(("straight", "left", "right")):
        d = srhc_pde.load_domain(ROOT / "meshes" / f"{name}.toml")
        f = srhc_pde.solve_field(d, model)
        pcl = closed_loop_field(f, profile, model)
        finer = {}
        for level in args.finer:
            h, nt = level.split(":")
            t1 = time.perf_counter()
            finer[level] = closed_loop_field(f, profile, model, h=float(h), n_theta=int(nt))
            solve_s.setdefault(level, []).append(time.perf_counter() - t1)
        q, _ = sample_states(d, args.states, 0, np.random.default_rng(args.seed + k))
        fb = CommandFeedback(f, profile)
        t0 = time.perf_counter()
        cont = hit_probability_mc(d, model, q, args.runs, feedback=fb, seed=args.seed + 10 + k, workers=args.workers)
        sampled = hit_probability_mc(d, model, q, args.runs, feedback=fb, hold_s=1 / 3, seed=args.seed + 20 + k,
                                     workers=args.workers)
        wall = time.perf_counter() - t0
        lo99, hi99 = cont.interval(0.99)
        pde = pcl.probability(q)
        inside = (pde >= lo99) & (pde <= hi99)
        at = {h: fl.probability(q) for h, fl in finer.items()}
        for i in range(len(q)):
            rows.append({"domain": name, "state": q[i].tolist(), "pde": float(pde[i]), "mc": float(cont.p[i]),
                         "mc_low99": float(lo99[i]), "mc_high99": float(hi99[i]), "inside99": bool(inside[i]),
                         "mc_3hz": float(sampled.p[i]), "pde_finer": {lv: float(v[i]) for lv, v in at.items()}})
        print(f"{name}: PDE inside the 99 % interval at {inside.sum()}/{len(q)} states; max |PDE - MC| "
              f"{np.abs(pde - cont.p).max():.4f}; mean MC {cont.p.mean():.3f} (3 Hz: {sampled.p.mean():.3f}); "
              f"MC {wall:.0f} s", flush=True)
        for level, v in at.items():
            n_in, worst = agreement(v, cont.p, lo99, hi99)
            print(f"{name}, closed loop at h:nθ = {level}: inside at {n_in}/{len(q)}; max |PDE - MC| {worst:.4f}; "
                  f"{solve_s[level][-1]:.0f} s", flush=True)
    print()
    print("domain   |  x mm   y mm  θ rad |   PDE  |  MC cont [99 % CI]       | in? | MC 3 Hz")
    for r in rows:
        x, y, th = r["state"]
        print(f"{r['domain']:<8} | {x:6.1f} {y:6.1f} {th:6.2f} | {r['pde']:.4f} | {r['mc']:.4f} "
              f"[{r['mc_low99']:.4f}, {r['mc_high99']:.4f}] | {'yes' if r['inside99'] else 'no ':3} | {r['mc_3hz']:.4f}")
    frac = float(np.mean([r["inside99"] for r in rows]))
    print(f"\nPDE inside the Monte Carlo 99 % interval at {frac:.0%} of {len(rows)} start states")
    summary = {}
    for level in args.finer:
        mc, lo, hi = (np.array([r[k] for r in rows]) for k in ("mc", "mc_low99", "mc_high99"))
        n_in, worst = agreement(np.array([r["pde_finer"][level] for r in rows]), mc, lo, hi)
        summary[level] = {"inside99": n_in, "max_error": worst, "solve_s": solve_s[level]}
        print(f"closed loop at h:nθ = {level}: inside at {summary[level]['inside99']}/{len(rows)}, "
              f"max |PDE - MC| {summary[level]['max_error']:.4f}, {max(solve_s[level]):.0f} s a leg at most")
        h, nt = float(level.split(":")[0]), int(level.split(":")[1])
        if nt == DEFAULT_N_THETA and h < DEFAULT_H:  # the same headings: extrapolate both grids to h -> 0
            ex = extrapolated_success([r["pde_finer"][level] for r in rows], [r["pde"] for r in rows], h, DEFAULT_H)
            for r, v in zip(rows, ex):
                r.setdefault("pde_extrapolated", {})[level] = float(v)
            n_in, worst = agreement(ex, mc, lo, hi)
            summary[f"{level} extrapolated"] = {"inside99": n_in, "max_error": worst}
            print(f"  extrapolated to h -> 0 from h = {DEFAULT_H:g} and {h:g} mm: inside at {n_in}/{len(rows)}, "
                  f"max |PDE - MC| {worst:.4f}")
    save_result("closed_loop_check", {"profile": profile.name, "runs": args.runs, "fraction_inside99": frac,
                                      "finer": summary, "rows": rows}, path=args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
