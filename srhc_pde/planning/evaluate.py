"""``srhc-pde plan``: plan a mission through an arena, solve its fields, predict and simulate its success.

:func:`plan_and_evaluate` plans the route (:mod:`srhc_pde.planning.planner`), writes the mission
(``mission.toml``, ``profile.toml``, ``legs/*.toml``) and reads it back, so everything after uses
exactly the files ``srhc-pde mission`` and ``srhc-pde export`` will read; solves the legs' fields
through the cache in parallel (local processes or Dask), predicts the mission's success by the
chained closed-loop PDE and measures it by Monte Carlo at the mission's feedback rate, and
writes ``plan.png`` and ``plan.json``.

A simulated run fails when it leaves its leg's domain; the domains lie inside the arena's free
space, so no run can touch a wall or an obstacle before it fails. ``plan.json`` also counts, in
the recorded runs, the pose samples that fall outside the true free space (a check: it must be
0) and those nearer a wall than the half-width the plan was inflated by (also 0: the domains lie
in the inflated free space).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from ..core.errors import ArgumentError
from ..core.files import staged_files

__all__ = ["plan_and_evaluate"]


def plan_and_evaluate(arena, start, goal, out_dir, profile="octoroach", model=None, settings=None, runs: int = 1000,
                      seed: int = 0, workers: int = 1, scheduler=None, cache_dir=None, resolution=(None, None),
                      feedback_hz: float = 3.0, progress=None, mcap: bool = False) -> dict:
    """Plan, write, solve and evaluate (see the module docstring); returns what ``plan.json`` holds.
    With ``mcap`` also ``plan.mcap`` for Foxglove (the arena, route, legs, fields and recorded runs:
    :mod:`srhc_pde.viz`; needs the viz extra, checked before any work)."""
    from ..missions.mission import load_mission, write_mission
    from .planner import PlanSettings, mission_from_plan, plan_route

    say = progress or (lambda m: None)
    out = Path(out_dir)
    if int(runs) != runs or runs < 1:
        raise ArgumentError(f"runs must be a whole number >= 1, got {runs!r}")
    _check_resolution(resolution, (settings or PlanSettings()).goal_radius_mm)
    if mcap:
        from ..viz.scene import foxglove_sdk

        foxglove_sdk()
    plan = plan_route(arena, start, goal, settings)  # a bad request fails before anything is written
    say(f"route: {plan.path_length_mm:.0f} mm with clearance {plan.clearance_mm:g} mm, {len(plan.domains)} legs, "
        f"planned in {plan.plan_s:.2f} s")
    mission = mission_from_plan(plan, profile, model, feedback_hz=feedback_hz, resolution=resolution)
    # the files appear in out_dir together at the end, or not at all
    with staged_files(out) as stage:
        return _solve_and_evaluate(arena, plan, load_mission(write_mission(mission, stage)), stage, out, runs, seed,
                                   workers, scheduler, cache_dir, say, mcap)


def _check_resolution(resolution, goal_radius: float) -> None:
    """The fields' ``(h, n_theta)`` checked as a leg's grid will be (h, headings, the goal radius
    against h), before the route is planned."""
    from ..core.domain import Domain, GoalDisc
    from ..core.geometry import Region
    from ..numerics.fieldsolve import make_grid

    r = 4 * goal_radius
    square = Region(np.array([[-r, -r], [r, -r], [r, r], [-r, r]]))
    make_grid(Domain("the planned legs", square, GoalDisc((0.0, 0.0), goal_radius)), *resolution)


def _solve_and_evaluate(arena, plan, mission, stage: Path, out: Path, runs, seed, workers, scheduler, cache_dir,
                        say, mcap=False) -> dict:
    """The work of :func:`plan_and_evaluate` on the mission written in ``stage`` (which becomes ``out``)."""
    from ..core.controller import SwitchingController
    from ..missions.evaluation import mission_success_pde
    from ..missions.fields import mission_legs, solve_mission_fields
    from ..missions.mission import leg_starts
    from ..montecarlo.missionsim import simulate_mission
    from ..plots import plot_plan
    from .arena import Arena

    t0 = time.perf_counter()
    solves = solve_mission_fields(mission, workers=workers, scheduler=scheduler, cache_dir=cache_dir, progress=say)
    fields_s = time.perf_counter() - t0
    legs = mission_legs(mission, cache_dir=cache_dir)
    say("closed-loop success probability (PDE, chained)")
    starts = leg_starts(mission, legs)
    p_pde = mission_success_pde(legs, mission.profile, mission.model, starts[0], cache_dir, workers)
    say(f"Monte Carlo: {runs} runs at {mission.feedback_hz:g} Hz feedback")
    mc = simulate_mission(SwitchingController(legs, mission.profile), legs, mission.model, mission.start, runs,
                          hold_s=1.0 / mission.feedback_hz, seed=seed, workers=workers, scheduler=scheduler, record=50)
    # the recorded runs against the true arena (the tracked point), and against the half-width
    true = Arena(arena.name, arena.uninflated, arena.source) if arena.uninflated is not None else arena
    outside = closer = 0
    for run in mc.trajectories:
        ok = np.isfinite(run["x"])
        xy = np.column_stack([run["x"][ok], run["y"][ok]])
        outside += int((~true.contains(xy)).sum())
        closer += int((~arena.contains(xy)).sum())
    doc = {
        "arena": arena.name, "source": arena.source, "inflation_mm": arena.inflation_mm,
        "start": {"x_mm": float(plan.start[0]), "y_mm": float(plan.start[1]),
                  "theta_deg": math.degrees(float(plan.start[2]))},
        "goal": {"x_mm": float(plan.goal[0]), "y_mm": float(plan.goal[1])},
        "profile": mission.profile.name, "profile_identified": mission.profile.identified,
        "model": {"v_mm_s": mission.model.v, "sigma_rad_sqrt_s": mission.model.sigma}, "feedback_hz": mission.feedback_hz,
        "clearance_mm": plan.clearance_mm, "path_mm": plan.path.tolist(), "path_length_mm": plan.path_length_mm,
        "waypoints_mm": plan.waypoints.tolist(), "plan_s": plan.plan_s, "fields_s": fields_s, "workers": workers,
        "legs": [{"index": i, "domain": leg.field.domain.name, "area_mm2": leg.field.domain.region.area,
                  "unknowns": leg.field.stats.get("unknowns"), "solve_s": solves[leg.field.domain.name]["total_s"],
                  "from_cache": solves[leg.field.domain.name]["cached"]} for i, leg in enumerate(legs)],
        "pde_mission_success": p_pde,
        "pde_feedback": "continuous",  # the chained closed-loop PDE assumes feedback at every instant
        "montecarlo": {"runs": runs, "feedback_hz": mission.feedback_hz, "success": mc.p, "ci95": [mc.low, mc.high],
                       "undecided": mc.undecided,
                       "legs_completed": [float(np.mean(mc.legs_done > i)) for i in range(len(legs))],
                       "recorded_runs": len(mc.trajectories), "recorded_samples_outside_free_space": outside,
                       "recorded_samples_within_half_width": closer},
        "mission_file": str(out / "mission.toml"),
    }
    plot_plan(plan, legs, mc.trajectories, mc.success, stage / "plan.png",
              title=f"{arena.name}: {len(legs)} legs; PDE (continuous feedback) {p_pde:.3f}, Monte Carlo at "
                    f"{mission.feedback_hz:g} Hz {mc.p:.3f} [{mc.low:.3f}, {mc.high:.3f}]")
    if mcap:
        from ..viz.mcapfile import write_scene_mcap

        say("writing plan.mcap")
        t0 = time.perf_counter()
        write_scene_mcap(stage / "plan.mcap", legs, mission.profile, mc.trajectories, mc.success,
                         arena_free=true.free, arena_source=str(arena.source or ""),
                         path_mm=plan.path, waypoints_mm=plan.waypoints)
        doc["mcap_s"] = time.perf_counter() - t0
    (stage / "plan.json").write_text(json.dumps(doc, indent=1))
    return doc
