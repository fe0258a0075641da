"""``srhc-pde plan``: plan a mission through an arena, solve its fields, predict and simulate its success.

:func:`plan_and_evaluate` plans the route (:mod:`srhc_pde.planning.planner`), writes the mission
(``mission.toml``, ``profile.toml``, ``legs/*.toml``) and reads it back, so everything after uses
exactly the files ``srhc-pde mission`` and ``srhc-pde export`` will read; solves the legs' fields
through the cache in parallel (local processes or Dask), predicts the mission's success by the
chained closed-loop PDE and measures it by Monte Carlo at the mission's feedback rate, and
writes ``plan.png`` and ``plan.json``.

A simulated run fails when it leaves its leg's domain; the domains lie inside the arena's free
space, so no run can touch a wall or an obstacle before it fails. ``plan.json`` also counts, in
the recorded runs, the pose samples that fall outside the free space (a check: it must be 0).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..core.files import atomic_write

__all__ = ["plan_and_evaluate"]


def plan_and_evaluate(arena, start, goal, out_dir, profile="octoroach", model=None, settings=None, runs: int = 1000,
                      seed: int = 0, workers: int = 1, scheduler=None, cache_dir=None, resolution=(None, None),
                      feedback_hz: float = 3.0, progress=None) -> dict:
    """Plan, write, solve and evaluate (see the module docstring); returns what ``plan.json`` holds."""
    from ..montecarlo.missionsim import simulate_mission
    from ..core.controller import SwitchingController
    from ..missions.mission import leg_starts, load_mission, write_mission
    from ..missions.evaluation import mission_success_pde
    from .planner import mission_from_plan, plan_route
    from ..plots import plot_plan
    from ..missions.fields import mission_legs, solve_mission_fields

    say = progress or (lambda m: None)
    out = Path(out_dir)
    plan = plan_route(arena, start, goal, settings)  # a bad request fails before anything is written
    say(f"route: {plan.path_length_mm:.0f} mm with clearance {plan.clearance_mm:g} mm, {len(plan.domains)} legs, "
        f"planned in {plan.plan_s:.2f} s")
    mission = mission_from_plan(plan, profile, model, feedback_hz=feedback_hz, resolution=resolution)
    mission = load_mission(write_mission(mission, out))
    t0 = time.perf_counter()
    solves = solve_mission_fields(mission, workers=workers, scheduler=scheduler, cache_dir=cache_dir, progress=say)
    fields_s = time.perf_counter() - t0
    legs = mission_legs(mission, cache_dir=cache_dir)
    say("closed-loop success probability (PDE, chained)")
    starts = leg_starts(mission, legs)
    p_pde = mission_success_pde(legs, mission.profile, mission.model, starts[0])
    say(f"Monte Carlo: {runs} runs at {mission.feedback_hz:g} Hz feedback")
    mc = simulate_mission(SwitchingController(legs, mission.profile), legs, mission.model, mission.start, runs,
                          hold_s=1.0 / mission.feedback_hz, seed=seed, workers=workers, scheduler=scheduler, record=50)
    outside = 0
    for run in mc.trajectories:
        ok = np.isfinite(run["x"])
        outside += int((~arena.contains(np.column_stack([run["x"][ok], run["y"][ok]]))).sum())
    doc = {
        "arena": arena.name, "source": arena.source, "start": list(plan.start), "goal": list(plan.goal),
        "profile": mission.profile.name, "model": mission.model.describe(), "feedback_hz": mission.feedback_hz,
        "clearance_mm": plan.clearance_mm, "path": plan.path.tolist(), "path_length_mm": plan.path_length_mm,
        "waypoints": plan.waypoints.tolist(), "plan_s": plan.plan_s, "fields_s": fields_s, "workers": workers,
        "legs": [{"index": i, "domain": leg.field.domain.name, "area_mm2": leg.field.domain.region.area,
                  "unknowns": leg.field.stats.get("unknowns"), "solve_s": solves[leg.field.domain.name]["total_s"],
                  "from_cache": solves[leg.field.domain.name]["cached"]} for i, leg in enumerate(legs)],
        "pde_mission_success": p_pde,
        "montecarlo": {"runs": runs, "success": mc.p, "ci95": [mc.low, mc.high], "undecided": mc.undecided,
                       "legs_completed": [float(np.mean(mc.legs_done > i)) for i in range(len(legs))],
                       "recorded_runs": len(mc.trajectories), "recorded_samples_outside_free_space": outside},
        "mission_file": str(out / "mission.toml"),
    }
    plot_plan(plan, legs, mc.trajectories, mc.success, out / "plan.png",
              title=f"{arena.name}: {len(legs)} legs; PDE {p_pde:.3f}, Monte Carlo {mc.p:.3f} "
                    f"[{mc.low:.3f}, {mc.high:.3f}] at {mission.feedback_hz:g} Hz")
    text = json.dumps(doc, indent=1)
    atomic_write(out / "plan.json", lambda tmp: tmp.write_text(text))
    return doc
