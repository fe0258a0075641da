"""How much of the closed-loop PDE's deficit near walls is its numerical cross-wind diffusion.

The aligned scheme's landing interpolation spreads the chain sideways: a variance of
h²·t(1 − t) per jump across the landing line (t: the landing point's fraction between the
bracketing nodes), i.e. a lateral diffusivity h·s·t(1 − t)·max(|cos φ|, |sin φ|)/(2m), about
0.45 mm²/s averaged over the 64 headings at h = 1 mm, m = 3, s = 20 mm/s (at most s·h/(8m)).
The physical robot has none. This script runs closed-loop Monte Carlo (continuous
feedback, the quantized ω* controller) at the states where the closed-loop PDE misses Monte
Carlo worst (``closed_loop_check.json``), once as the model says and once with an added
lateral Brownian motion of diffusivity ``--diffusion`` (variance 2·D per unit time across the
heading; a path that the added motion carries out of D counts as a wall hit, into the goal as a
hit). If the PDE's deficit is that diffusion, the perturbed Monte Carlo lands near the PDE.
Prints a table and writes ``validation/results/cross_diffusion_check.json``.

    python -m validation.cross_diffusion_check [--diffusion 0.25 0.5] [--runs 10000]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


from validation.common import ROOT, save_result


def lateral_mc(domain, model, feedback, q0, runs: int, diffusion: float, rng, dt: float = 0.01,
               t_max: float = 60.0) -> float:
    """Closed-loop success from ``q0`` with an extra lateral diffusion (see the module docstring)."""
    from srhc_pde.montecarlo.paths import advance

    q = np.repeat(np.asarray(q0, float)[None], runs, axis=0)
    outcome = np.full(runs, -1, dtype=np.int8)
    alive = np.arange(runs)
    for _ in range(int(round(t_max / dt))):
        if len(alive) == 0:
            break
        omega, speed = feedback(q[alive])
        qn, res, _ = advance(q[alive], omega, speed, model, 1, dt, rng, domain)
        if diffusion > 0:
            xi = rng.standard_normal(len(alive)) * np.sqrt(2 * diffusion * dt)
            qn[:, 0] -= np.sin(qn[:, 2]) * xi
            qn[:, 1] += np.cos(qn[:, 2]) * xi
            res = np.where((res < 0) & ~domain.contains(qn[:, :2]), 0, res)
            res = np.where((res < 0) & domain.goal.contains(qn[:, :2]), 1, res)
        q[alive] = qn
        done = res >= 0
        outcome[alive[done]] = res[done]
        alive = alive[~done]
    return float(np.mean(outcome == 1))


def main(argv=None) -> int:
    import srhc_pde
    from srhc_pde.core.commands import load_profile
    from srhc_pde.core.feedback import CommandFeedback

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--diffusion", type=float, nargs="+", default=[0.25, 0.5], help="mm²/s")
    p.add_argument("--runs", type=int, default=10000)
    p.add_argument("--worst", type=int, default=5, help="how many of the worst states")
    p.add_argument("--seed", type=int, default=11)
    args = p.parse_args(argv)
    check = json.loads((ROOT / "validation" / "results" / "closed_loop_check.json").read_text())
    profile = load_profile(ROOT / "meshes" / "profiles" / f"{check['profile']}.toml")
    model = srhc_pde.DubinsModel()
    rows = sorted(check["rows"], key=lambda r: -abs(r["pde"] - r["mc"]))[: args.worst]
    feedbacks = {}
    out = []
    t0 = time.perf_counter()
    print(f"closed-loop success, {args.runs} runs per state; D = lateral diffusivity added to Monte Carlo (mm²/s)")
    print("domain   |  x mm   y mm  θ rad |   PDE  |  MC (D = 0) | " + " | ".join(f"MC D = {d:g}" for d in args.diffusion))
    for r in rows:
        name = r["domain"]
        if name not in feedbacks:
            d = srhc_pde.load_domain(ROOT / "meshes" / f"{name}.toml")
            feedbacks[name] = (d, CommandFeedback(srhc_pde.solve_field(d, model), profile))
        d, fb = feedbacks[name]
        rng = np.random.default_rng(args.seed)
        mc = {D: lateral_mc(d, model, fb, r["state"], args.runs, D, rng) for D in [0.0, *args.diffusion]}
        out.append({"domain": name, "state": r["state"], "pde": r["pde"], "mc_check": r["mc"],
                    "mc_by_diffusion": {str(D): v for D, v in mc.items()}})
        x, y, th = r["state"]
        print(f"{name:<8} | {x:6.1f} {y:6.1f} {th:6.2f} | {r['pde']:.4f} |   {mc[0.0]:.4f}    | "
              + " | ".join(f"  {mc[D]:.4f}  " for D in args.diffusion), flush=True)
    save_result("cross_diffusion_check", {"profile": profile.name, "runs": args.runs, "rows": out,
                                          "wall_s": time.perf_counter() - t0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
