"""Best policy over the commands: policy iteration per canonical leg and the wall course.

For each profile (default and slow-turning) and canonical leg at the default resolution:
policy-iteration count and time, p* and the quantized-ω* success from the leg's start, and
p* against continuous-feedback Monte Carlo of the max-success controller at the start states
(``--runs`` each). Then the wall course at 3 Hz by Monte Carlo for both controllers. Prints a
table and writes ``validation/results/policy_check.json``.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np


from validation.common import ROOT, save_result


def main(runs: int = 4000) -> int:
    import srhc_pde
    from srhc_pde.numerics.closedloop import closed_loop_field
    from srhc_pde.montecarlo.missionsim import simulate_mission
    from srhc_pde.core.commands import load_profile
    from srhc_pde.core.controller import SwitchingController
    from srhc_pde.core.feedback import CommandFeedback
    from srhc_pde.missions.mission import load_mission
    from srhc_pde.montecarlo.fieldestimate import hit_probability_mc
    from srhc_pde.numerics.policy import best_policy
    from srhc_pde.missions.fields import mission_legs

    model = srhc_pde.DubinsModel()
    out = {"legs": [], "wall_course": []}
    q0 = np.array([[0.0, 0.0, 0.0], [10.0, 10.0, 0.3], [10.0, -10.0, -0.3]])
    for prof_name in ("octoroach", "octoroach_slow"):
        prof = load_profile(ROOT / "meshes" / "profiles" / f"{prof_name}.toml")
        for name in ("straight", "left", "right"):
            f = srhc_pde.solve_field(srhc_pde.load_domain(ROOT / "meshes" / f"{name}.toml"), model)
            t0 = time.perf_counter()
            pf = best_policy(f, prof, model)
            wall = time.perf_counter() - t0
            pq = closed_loop_field(f, prof, model).probability(q0)
            mc = hit_probability_mc(pf.domain, model, q0, runs, feedback=CommandFeedback(pf, prof), seed=3, workers=2)
            row = {"profile": prof_name, "leg": name, "iterations": pf.meta["policy_iteration"]["iterations"],
                   "changed": [h["changed"] for h in pf.meta["policy_iteration"]["history"]], "wall_s": wall,
                   "p_star": pf.probability(q0).tolist(), "p_omega_quantized": pq.tolist(), "mc_max_success": mc.p.tolist(),
                   "max_abs_diff": float(np.abs(pf.probability(q0) - mc.p).max())}
            out["legs"].append(row)
            print(f"{prof_name:<15} {name:<9} PI {row['iterations']:2d} its {wall:5.1f} s | p* {row['p_star'][0]:.4f} "
                  f"| omega-quantized {row['p_omega_quantized'][0]:.4f} | MC max-success {row['mc_max_success'][0]:.4f} "
                  f"| max |p* - MC| {row['max_abs_diff']:.4f}", flush=True)
        mission = dataclasses.replace(load_mission(ROOT / "meshes" / "wall_course.toml"), profile=prof)
        for mode in ("omega", "max_success"):
            legs = mission_legs(dataclasses.replace(mission, mode=mode))
            ctrl = SwitchingController(legs, prof)
            r = simulate_mission(ctrl, legs, model, mission.start, 1000, hold_s=1 / 3, seed=11, workers=2)
            out["wall_course"].append({"profile": prof_name, "mode": mode, "success_3hz": r.p, "ci95": [r.low, r.high]})
            print(f"wall course, {prof_name}, {mode}: 3 Hz success {r.p:.3f} [{r.low:.3f}, {r.high:.3f}]", flush=True)
    save_result("policy_check", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
