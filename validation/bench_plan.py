"""Planner benchmark: plan, fields, predicted and simulated success on the test arenas.

For each arena of ``arenas.py`` (the slalom room as polygons and as a 5 mm/pixel map_server map,
and the wall course rebuilt as an arena) at the default resolution: plan time, legs, the field
solves with 1 and with 2 workers (fresh caches), the mission success predicted by the chained
closed-loop PDE and measured by Monte Carlo at 3 Hz (1000 runs, 95 % interval), and the recorded
runs' pose samples outside the true arena (0: no run touches a wall or obstacle before it ends).
Writes ``results/bench_plan.json`` and ``results/bench_plan_<arena>.png``.

    python -m validation.bench_plan [--runs 1000] [--arenas slalom,slalom_map,wall_course]

``--yardstick`` instead times the whole ``plan`` of the slalom room (route, fields from a cold
cache, chained closed-loop PDE, 1000 Monte Carlo runs, files; 2 workers) and then the same with
the warm cache, each in a fresh process, as the benchmark measured it at 2425d02 (point robot:
no inflation; 100 mm legs) and with today's default leg width (140 mm; still the point robot, as
the slalom's 39 mm gaps leave no route for the OctoRoACH's half-width);
``--against TREE`` runs the same, alternating, with another checkout's package. Writes
``results/bench_plan_yardstick.json``.

    python -m validation.bench_plan --yardstick --against /tmp/before
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path


from validation.arenas import REQUESTS, wall_course_arena, write_room_map, write_slalom
from validation.common import RESULTS, ROOT, commit, machine, run_in_tree, save_result, stamp, write_json

#: the yardstick's settings: (name, leg width mm or None for today's default, inflate mm or None for
#: the profile's half-width). The slalom's gaps are too narrow for the OctoRoACH's half-width (no
#: route: a 39 mm gap), so today's defaults are measured for the tracked point with 140 mm legs.
YARDSTICK = (("2425d02", 100.0, 0.0), ("140 mm", None, 0.0))


def yardstick_case(cache: str, leg_width: str, inflate: str) -> dict:
    """One whole slalom ``plan`` in this process (the subprocess of ``--yardstick``), with the
    time at which each phase began (from the progress messages)."""
    import json

    from srhc_pde.core.commands import load_profile
    from srhc_pde.planning.arena import half_width
    from srhc_pde.planning.evaluate import plan_and_evaluate
    from srhc_pde.planning.planner import PlanSettings

    work = Path(tempfile.mkdtemp(prefix="bench_plan_yardstick_"))
    arena = arena_by_name("slalom", work)
    arena = arena.inflated(half_width(load_profile("octoroach"), None if inflate == "none" else float(inflate)))
    settings = PlanSettings() if leg_width == "none" else PlanSettings(leg_width_mm=float(leg_width))
    start, goal = REQUESTS["slalom"]
    marks = []
    t0 = time.perf_counter()
    doc = plan_and_evaluate(arena, start, goal, work / "out", settings=settings, runs=1000, workers=2,
                            cache_dir=cache, progress=lambda m: marks.append((time.perf_counter() - t0, m[:40])))
    total = time.perf_counter() - t0
    shutil.rmtree(work, ignore_errors=True)
    phase = {"closed-loop": "pde_start_s", "Monte Carlo": "mc_start_s"}
    out = {"total_s": total, "legs": len(doc["legs"]), "fields_s": doc["fields_s"], "plan_s": doc["plan_s"],
           "cached": sum(leg["from_cache"] for leg in doc["legs"]), "pde_success": doc["pde_mission_success"],
           "mc_success": doc["montecarlo"]["success"]}
    for t, m in marks:
        for key, name in phase.items():
            if m.startswith(key) and name not in out:
                out[name] = t
    print(json.dumps(out))
    return out


def yardstick(against: str | None, repeat: int, settings=None, out=None) -> int:
    """Cold and warm whole plans of the slalom room, fresh processes, alternating between trees."""
    trees = [("this", ROOT)] + ([("against", Path(against).resolve())] if against else [])
    rows = []
    print(f"{'settings':<9} {'tree':<8} {'cache':<5} {'legs':>4} {'total s':>8} {'before MC':>9} {'fields':>7} "
          f"{'PDE':>6} {'MC':>6} {'P(PDE)':>7} {'P(MC)':>6}")
    for name, width, inflate in YARDSTICK:
        if settings and name not in settings:
            continue
        for rep in range(repeat):
            for tree_name, tree in trees:
                cache = tempfile.mkdtemp(prefix="bench_plan_cache_")
                for state in ("cold", "warm"):
                    r = run_in_tree(tree, "validation.bench_plan", ["--yardstick-case", cache, width or "none",
                                                                    "none" if inflate is None else inflate])
                    if r is None:
                        return 1
                    # the route, fields and chained PDE until the Monte Carlo starts (a tree that solves the
                    # chain beside the fields has no separate PDE phase)
                    before_mc = r.get("mc_start_s", r["total_s"])
                    pde = before_mc - r["pde_start_s"] if "pde_start_s" in r else None
                    mc = r["total_s"] - before_mc
                    rows.append({"settings": name, "tree": tree_name, "cache": state, "repeat": rep,
                                 "before_mc_s": before_mc, "pde_s": pde, "mc_s": mc, **r})
                    print(f"{name:<9} {tree_name:<8} {state:<5} {r['legs']:>4} {r['total_s']:>8.1f} {before_mc:>9.1f} "
                          f"{r['fields_s']:>7.1f} {'—' if pde is None else f'{pde:.1f}':>6} {mc:>6.1f} "
                          f"{r['pde_success']:>7.3f} {r['mc_success']:>6.3f}", flush=True)
                shutil.rmtree(cache, ignore_errors=True)
    print(machine())
    doc = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "repeat": repeat, "rows": rows}
    if against:
        doc.update(against=str(trees[1][1]), against_commit=commit(trees[1][1]))
    write_json(out or RESULTS / "bench_plan_yardstick.json", stamp("bench_plan_yardstick", doc))
    return 0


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
    p.add_argument("--yardstick", action="store_true", help="time whole cold and warm plans of the slalom room")
    p.add_argument("--against", metavar="TREE", help="with --yardstick: also run another checkout's package")
    p.add_argument("--repeat", type=int, default=1, help="with --yardstick: runs of each case")
    p.add_argument("--json", default=None, help="with --yardstick: the result file (default "
                   "results/bench_plan_yardstick.json)")
    p.add_argument("--settings", nargs="+", choices=[y[0] for y in YARDSTICK], help="with --yardstick: only these")
    p.add_argument("--yardstick-case", nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.yardstick_case:
        yardstick_case(*args.yardstick_case)
        return 0
    if args.yardstick:
        return yardstick(args.against, args.repeat, args.settings, args.json)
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
