"""Planner benchmark: plan, fields, predicted and simulated success on the test arenas.

For each arena of ``arenas.py`` (the slalom room as polygons and as a 5 mm/pixel map_server map,
and the wall course rebuilt as an arena) at the default resolution: plan time, legs, the field
solves with 1 and with 2 workers (fresh caches), the mission success predicted by the chained
closed-loop PDE and measured by Monte Carlo at 3 Hz (1000 runs, 95 % interval), and the recorded
runs' pose samples outside the true arena (0: no run touches a wall or obstacle before it ends).
Writes ``results/bench_plan.json`` and ``results/bench_plan_<arena>.png``.

    python -m validation.bench_plan [--runs 1000] [--arenas slalom,slalom_map,wall_course]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path


from validation.arenas import REQUESTS, wall_course_arena, write_room_map, write_slalom
from validation.common import RESULTS, save_result


def arena_by_name(name: str, folder: Path):
    from srhc_pde.planning.arena import load_arena

    if name == "slalom":
        return load_arena(write_slalom(folder))
    if name == "slalom_map":
        return load_arena(write_room_map(folder))
    if name == "wall_course":
        return wall_course_arena()
    raise SystemExit(f"unknown arena {name!r}; valid: {', '.join(REQUESTS)}")


def main(argv=None) -> int:
    from srhc_pde.missions.mission import load_mission
    from srhc_pde.planning.evaluate import plan_and_evaluate
    from srhc_pde.missions.fields import solve_mission_fields

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=1000)
    p.add_argument("--arenas", default="slalom,slalom_map,wall_course")
    args = p.parse_args(argv)
    rows = []
    for name in args.arenas.split(","):
        work = Path(tempfile.mkdtemp(prefix=f"bench_plan_{name}_"))
        arena = arena_by_name(name, work)
        start, goal = REQUESTS[name]
        t0 = time.perf_counter()
        doc = plan_and_evaluate(arena, start, goal, work / "out", runs=args.runs, workers=2, cache_dir=work / "cache2",
                                progress=lambda m: print(f"  [{name}] {m}", flush=True))
        total_s = time.perf_counter() - t0
        shutil.copy(work / "out" / "plan.png", RESULTS / f"bench_plan_{name}.png")
        t1 = time.perf_counter()
        solve_mission_fields(load_mission(work / "out" / "mission.toml"), workers=1, cache_dir=work / "cache1")
        fields_1 = time.perf_counter() - t1
        mc = doc["montecarlo"]
        rows.append({"arena": name, "legs": len(doc["legs"]), "path_mm": doc["path_length_mm"],
                     "clearance_mm": doc["clearance_mm"], "plan_s": doc["plan_s"], "fields_s_1_worker": fields_1,
                     "fields_s_2_workers": doc["fields_s"], "plan_and_fields_s_2_workers": doc["plan_s"] + doc["fields_s"],
                     "evaluate_total_s": total_s, "unknowns": sum(leg["unknowns"] for leg in doc["legs"]),
                     "pde_success": doc["pde_mission_success"], "mc_success": mc["success"], "mc_ci95": mc["ci95"],
                     "mc_runs": mc["runs"], "mc_undecided": mc["undecided"],
                     "samples_outside_arena": mc["recorded_samples_outside_free_space"],
                     "recorded_runs": mc["recorded_runs"]})
        shutil.rmtree(work, ignore_errors=True)
    print()
    print(f"{'arena':<12} {'legs':>4} {'path mm':>8} {'plan s':>7} {'fields 1w':>9} {'fields 2w':>9} {'PDE':>6} "
          f"{'MC 3 Hz [95 %]':>22} {'outside':>7}")
    for r in rows:
        print(f"{r['arena']:<12} {r['legs']:>4} {r['path_mm']:>8.0f} {r['plan_s']:>7.2f} {r['fields_s_1_worker']:>9.1f} "
              f"{r['fields_s_2_workers']:>9.1f} {r['pde_success']:>6.3f} {r['mc_success']:>7.3f} "
              f"[{r['mc_ci95'][0]:.3f}, {r['mc_ci95'][1]:.3f}] {r['samples_outside_arena']:>7d}")
    save_result("bench_plan", {"runs": args.runs, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
