"""The best success any controller can have in the re-planning benchmark's scenarios (issue 27).

``bench_replan`` counts a run a success when the tracked point reaches the goal disc without
touching a wall or obstacle of the true arena. Over every feedback controller of the profile's
commands, that probability is at most p*, the best-policy success (policy iteration on the HJB
equation, :func:`~srhc_pde.numerics.policy.best_policy`) solved on the room's free space with the
scenario's obstacle in it. p* is an upper bound for the benchmark's figure because it allows

- continuous feedback (3 Hz sample-and-hold can only do worse);
- no time limit and no cap on re-plans;
- the obstacle known from the start: a controller that learns of it later is one of the
  controllers p* ranges over.

Two bounds per scenario: ``point``, on the true free space (the benchmark's rule), and ``body``,
on the free space less the profile's half-width (``success_with_half_width``, the rule a planner
that keeps the body off the walls flies by). Scenarios, as ``bench_replan`` flies them:

- **recovery**: the room as it is, from the start pose;
- **earlier**: the box at the middle of the blocked leg's chord, from the start pose;
- **blocked**: the box 3/4 of the blocked leg's chord from its start, evaluated where the robot
  stands when it appears: at its first step on that leg, so on the goal disc of the leg before
  (up to a tenth of the chord behind the start, ±15 mm across, ±30° about the leg's heading);
  reported as min / mean / max over those poses. Its region is
  the L's horizontal arm east of x = 700 mm (finer grids fit): leaving it there counts as a
  failure, which lowers the bound only for a path that would turn back west of it.

The grids are coarser than the default resolution (the whole room at h = 1 mm and 64 headings is
90 M unknowns); ``--levels`` gives two or more to see how far the bound moves under refinement.

    python -m validation.success_bound                                   # h 4 mm / 32 headings
    python -m validation.success_bound --scenarios blocked --levels 4:32 2:64
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time

import numpy as np

from validation.arenas import REQUESTS, write_clutter
from validation.bench_replan import BLOCKED_LEG, box_on_chord
from validation.common import RESULTS, save_result

#: the blocked scenario's region: the horizontal arm east of this x (mm)
ARM_WEST_MM = 700.0
#: where the robot stands when the box appears: fractions of the chord, mm across it, degrees off it
STOP_FRACS, STOP_ACROSS_MM, STOP_HEADINGS_DEG = (-0.1, -0.05, 0.0), (-15.0, 0.0, 15.0), (-30.0, -15.0, 0.0, 15.0, 30.0)


def _room():
    from srhc_pde.planning.arena import load_arena

    with tempfile.TemporaryDirectory(prefix="success_bound_") as tmp:
        return load_arena(write_clutter(tmp))


def scenario_region(scenario: str, rule: str, half_width: float):
    """``(free space, start states (k, 3))`` of a scenario under a rule (``point`` or ``body``)."""
    import shapely

    from srhc_pde.planning.arena import eroded
    from srhc_pde.planning.planner import plan_route

    room = _room()
    start, goal = REQUESTS["clutter"]
    wps = plan_route(room.inflated(half_width), start, goal).waypoints  # the Replanner's first plan
    a, b = wps[BLOCKED_LEG], wps[BLOCKED_LEG + 1]
    free = room.free
    if scenario == "earlier":
        free = free.difference(box_on_chord(a, b, 0.5))
    if scenario == "blocked":
        free = free.difference(box_on_chord(a, b, 0.75))
    if rule == "body":
        free = eroded(free, half_width)
    if scenario != "blocked":
        return free, np.array([start])
    x0, y0, x1, y1 = room.bounds
    free = free.intersection(shapely.box(ARM_WEST_MM, y0, x1, y1))
    phi = math.atan2(b[1] - a[1], b[0] - a[0])
    across = np.array([-math.sin(phi), math.cos(phi)])
    states = [(*(a + f * (b - a) + d * across), phi + math.radians(t))
              for f in STOP_FRACS for d in STOP_ACROSS_MM for t in STOP_HEADINGS_DEG]
    return free, np.array(states)


def bound(scenario: str, rule: str, h: float, n_theta: int, profile, model) -> dict:
    """p* of one scenario and rule at one resolution, at its start states."""
    from srhc_pde.numerics.fieldsolve import solve_field
    from srhc_pde.numerics.policy import best_policy
    from srhc_pde.planning.planner import PlanSettings, room_domain

    free, states = scenario_region(scenario, rule, profile.half_width_mm or 0.0)
    domain = room_domain(free, REQUESTS["clutter"][1], PlanSettings().goal_radius_mm, f"clutter-{scenario}-{rule}")
    t0 = time.perf_counter()
    field = solve_field(domain, model, h=h, n_theta=n_theta)
    best = best_policy(field, profile, model, discount=0.0)  # success alone: no time limit
    p = best.probability(states)
    pim = best.meta["policy_iteration"]
    return {"scenario": scenario, "rule": rule, "h": h, "n_theta": n_theta, "unknowns": field.stats["unknowns"],
            "states": len(states), "p_min": float(p.min()), "p_mean": float(p.mean()), "p_max": float(p.max()),
            "p": p.round(4).tolist(), "policy_iterations": pim["iterations"], "converged": pim["converged"],
            "wall_s": time.perf_counter() - t0}


def _measured() -> dict:
    """The benchmark's committed figures: ``{scenario: (success, success_with_half_width)}``."""
    import json

    out = {}
    for name in ("bench_replan", "bench_replan_blocked"):
        path = RESULTS / f"{name}.json"
        if not path.is_file():
            continue
        sections = json.loads(path.read_text())["sections"]
        entries = {"recovery": sections.get("recovery"), **sections.get("changed", {})}
        for k, v in entries.items():
            if v:
                out[k] = (v["replan"]["success"], v["replan"]["success_with_half_width"], name)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=["recovery", "earlier", "blocked"],
                   choices=["recovery", "earlier", "blocked"])
    p.add_argument("--rules", nargs="+", default=["point", "body"], choices=["point", "body"])
    p.add_argument("--levels", nargs="+", default=["4:32"], help="grids as H:NTHETA (mm, headings)")
    p.add_argument("--profile", default="octoroach_slow")
    p.add_argument("--output", default=None, help="result file (default validation/results/success_bound.json)")
    args = p.parse_args(argv)
    from srhc_pde.core.commands import load_profile
    from srhc_pde.core.model import DubinsModel

    profile = load_profile(args.profile)
    model = DubinsModel(*(profile.model or (20.0, 0.25)))
    levels = [(float(s.split(":")[0]), int(s.split(":")[1])) for s in args.levels]
    measured = _measured()
    rows = []
    print(f"{'scenario':<9} {'rule':<5} {'h':>3} {'nθ':>3} {'unknowns':>10} {'p* min':>7} {'mean':>6} {'max':>6} "
          f"{'PI':>3} {'s':>5} | measured (re-planning)")
    for scenario in args.scenarios:
        for rule in args.rules:
            for h, nt in levels:
                row = bound(scenario, rule, h, nt, profile, model)
                rows.append(row)
                m = measured.get(scenario)
                seen = f"{m[0 if rule == 'point' else 1]:.3f} ({m[2]})" if m else "-"
                print(f"{scenario:<9} {rule:<5} {h:>3g} {nt:>3} {row['unknowns']:>10,} {row['p_min']:>7.3f} "
                      f"{row['p_mean']:>6.3f} {row['p_max']:>6.3f} {row['policy_iterations']:>3} {row['wall_s']:>5.0f} | "
                      f"{seen}", flush=True)
                save_result("success_bound", {"profile": args.profile, "model": model.describe(),
                                              "half_width_mm": profile.half_width_mm, "rows": rows,
                                              "measured": {k: list(v) for k, v in measured.items()}},
                            path=args.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
