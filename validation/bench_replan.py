"""Re-planning benchmark (issue 27): recovery, changed arenas and re-plan latency, judged against
the true arena.

The room is ``clutter`` (``validation/arenas.py``: an L-shaped 1.6 m x 1.2 m room with two boxes
and a round obstacle), flown by the slow-turning profile ``octoroach_slow`` with its 30 mm
half-width, 3 Hz feedback, blocking re-plans (charged as time standing still), at the default
resolution unless ``--h``/``--n-theta`` say otherwise. Every run is judged against the TRUE arena:
the tracked point touching a wall or an obstacle (also one that appeared) fails it, as do not
being at the goal within 3x the fixed plan's median time to goal and more than 20 re-plans (the run
ends at the 21st). The JSON is written after every section (``"complete": false`` until the last).

1. **recovery** — the plan flown without re-planning (a SwitchingController that stops for good
   when the robot leaves its leg) and with the re-planner (``replan="on_change"``).
2. **changed** — an 80 mm box appears across the planned route (on the leg between the L's
   corner and the second box), (a) while the robot is on leg 1, (b) while it is on the leg the
   box blocks, in its first quarter, the box's centre 3/4 of the leg's chord (about 150 mm)
   ahead of it; with and without re-planning. Runs entering the new box are counted.
   With ``--background-changes`` the re-planning runs are flown with background re-plans instead
   (in real time while one runs, as in the latency section, the box moved up to 10 mm each way per
   run so that no run finds its changed arena solved), and their latency is reported per scenario
   (with ``--horizon room`` also the seconds to the new room leg, after any stopgap).
3. **latency** — every blocking re-plan's seconds (the step's ``replan_s``: the route, the domains
   and every solve of the re-plan), split by whether it solved a new leg shape or reused solved
   fields only; and, flown with background re-plans (``blocking=False``, ``--sections latency``),
   the wall seconds from the event (the step that started the re-plan) to the first command of a
   new leg, which may come before the re-plan's later legs are solved (the first new leg first).
   While a background re-plan runs or the robot stands still, the simulation keeps to real time
   (one pose every 1/3 s); otherwise it runs as fast as it can. Encoding and transfer to a robot
   are not included here (the station's are measured by ``validation/stationloop.py``).

With ``--horizon room`` the re-planner flies one leg over the room by its best policy
(``Replanner(horizon="room")``, at its own resolution unless ``--h``/``--n-theta`` say otherwise),
and the box appears where it would for the planner's legs: when the robot comes within 2ε of the
legs' waypoint 1 (earlier), or in the first quarter of the blocked leg's chord (up to a tenth
before it, within 60 mm of it); a run whose robot goes another way gets no box
(``box_appeared`` counts those that did).

Runs are spread over ``--workers`` processes (each its own Replanner; the field cache on disk is
shared). Writes ``validation/results/bench_replan.json``.

    python -m validation.bench_replan                     # 400 + 2 x 200 runs, about 30 min
    python -m validation.bench_replan --runs 60 --changed-runs 30 --h 4 --n-theta 16   # a quick look
    python -m validation.bench_replan --sections latency --latency-runs 16 --workers 1
    python -m validation.bench_replan --horizon room --output validation/results/bench_replan_room.json
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from validation.arenas import REQUESTS, write_clutter
from validation.common import commit, save_result

HZ = 3.0
BOX_MM = 80.0
BLOCKED_LEG = 5
MAX_REPLANS = 20


def _replanner(cfg):
    from srhc_pde.planning.arena import load_arena
    from srhc_pde.planning.planner import PlanSettings
    from srhc_pde.planning.replanner import Replanner

    with tempfile.TemporaryDirectory(prefix="bench_replan_") as tmp:
        arena = load_arena(write_clutter(tmp))
    settings = PlanSettings(leg_width_mm=cfg["width"]) if cfg.get("width") else None
    return Replanner(arena, REQUESTS["clutter"][1], profile=cfg["profile"], settings=settings, cache_dir=cfg["cache"],
                     resolution=cfg["resolution"], inflate=cfg.get("inflate"), horizon=cfg.get("horizon", "legs"))


def box_on_chord(a, b, frac: float):
    """The :data:`BOX_MM` box centred on the chord ``a`` → ``b`` (mm), ``frac`` of the way along it."""
    import shapely

    c = np.asarray(a, float) + frac * (np.asarray(b, float) - np.asarray(a, float))
    return shapely.box(c[0] - BOX_MM / 2, c[1] - BOX_MM / 2, c[0] + BOX_MM / 2, c[1] + BOX_MM / 2)


def _runs(args):
    """One worker's share: ``(cfg, kind, seeds)`` → list of per-run records."""
    import shapely
    import shapely.affinity

    from srhc_pde.core.controller import SwitchingController
    from srhc_pde.montecarlo.arenarun import fly_in_arena
    from srhc_pde.planning.planner import plan_route

    cfg, kind, seeds = args
    r = _replanner(cfg)
    start = REQUESTS["clutter"][0]
    # the planner's waypoints (the first plan's, with legs), which place the box; a room leg has none
    wps = plan_route(r.arena(), start, REQUESTS["clutter"][1], r.settings).waypoints
    a, b = wps[BLOCKED_LEG], wps[BLOCKED_LEG + 1]  # the chord of the leg the box blocks
    room = r.horizon == "room"
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        replanning = kind.endswith("replan")
        scenario = kind.split(":")[0]
        # flown with background re-plans: the latency section, and the changed arenas with --background-changes
        jitter = bool(cfg.get("background_changes")) and scenario in ("earlier", "blocked")
        background = replanning and (scenario == "latency" or jitter)
        ctrl = r.controller(start, blocking=not background) if replanning else None
        base = ctrl.legs if ctrl is not None else r.plan(start)
        fixed = None if replanning else SwitchingController([p.leg for p in base], r.profile)
        flown = _Capped(ctrl) if replanning else fixed
        state = {"box": None, "entered": False, "latency": [], "solved": r.counts["solved"], "event": None,
                 "wall": time.perf_counter(), "replanning": False, "follower_wait": 0.0, "policy_event": None,
                 "policy_latency": []}

        def on_step(t, q, cmd, state=state):
            solved = r.counts["solved"]
            if cmd.replan_s > 0:
                state["latency"].append((cmd.replan_s, solved - state["solved"]))
            if background:
                _background_latency(ctrl, cmd, state, solved)
            state["solved"] = solved
            if state["box"] is None and scenario in ("earlier", "blocked"):
                frac, off = _along(a, b, q)
                if room:  # where a robot flying the legs would be
                    at = (np.hypot(*(q[:2] - wps[1])) < 40.0 if scenario == "earlier"
                          else -0.1 <= frac < 0.25 and off < 60.0)
                else:
                    leg = cmd.leg if ctrl is None else _plan_index(ctrl, base)
                    at = leg == 1 if scenario == "earlier" else leg == BLOCKED_LEG and frac < 0.25
                if at:  # blocked: its centre 0.75 of the chord ahead of the robot, never over it
                    state["box"] = box_on_chord(a, b, 0.5 if scenario == "earlier" else max(frac, 0.0) + 0.75)
                    if jitter:  # moved up to 10 mm each way, so that no run finds its changed arena solved
                        state["box"] = shapely.affinity.translate(
                            state["box"], *np.random.default_rng([int(seed), 7]).uniform(-10.0, 10.0, 2))
                    state["box_id"] = r.update_arena(add=[state["box"]])[0]
                    state["box_t"] = t
            if state["box"] is not None and state["box"].covers(shapely.Point(q[0], q[1])):
                state["entered"] = True

        outcome = fly_in_arena(flown, start, r.model.sigma, lambda: r.free()[0], 1.0 / HZ, rng, cfg["t_max"],
                               on_step=on_step, end_on_stop=not replanning)
        replans = ctrl.replans if ctrl is not None else 0
        true = r.free()[0]
        near = float(shapely.distance(true.boundary, shapely.points(outcome.path[:, :2])).min())
        entered = state["entered"] or (outcome.reason == "touched" and state["box"] is not None
                                       and state["box"].buffer(1.0).covers(shapely.Point(*outcome.path[-1, :2])))
        failed = {}
        if not outcome.success:  # where and on what leg a run failed, and the controller's last words
            end = outcome.path[-1]
            failed = {"end_pose": [round(float(end[0]), 1), round(float(end[1]), 1), round(math.degrees(end[2]), 0)]}
            if ctrl is not None:
                failed.update(leg=ctrl.legs[ctrl.leg].leg.name, events=[e for _, e in ctrl.events[-3:]])
            if outcome.reason.startswith("ended"):  # how far some turning command could still turn the robot
                failed["turn_room_deg"] = next((deg for deg in (180, 135, 90, 45) if r.clears(end, math.radians(deg))), 0)
        out.append({**failed, "seed": int(seed), "success": bool(outcome.success and replans <= MAX_REPLANS),
                    "reason": outcome.reason if replans <= MAX_REPLANS else "over 20 re-plans",
                    "time_s": outcome.time_s, "replans": replans, "replan_s": outcome.replan_s,
                    "latency": state["latency"], "follower_wait_s": state["follower_wait"],
                    "policy_latency": state["policy_latency"],
                    "entered_new_obstacle": bool(entered),
                    "box_appeared": state["box"] is not None, "closest_wall_mm": near})
        if state.get("box_id"):
            r.update_arena(remove=[state["box_id"]])
    return out, dict(r.counts)


def _along(a, b, q) -> tuple[float, float]:
    """How far along the chord ``a`` → ``b`` the pose ``q`` is (a fraction of it) and how far off it (mm)."""
    d = b - a
    frac = float(np.dot(q[:2] - a, d) / np.dot(d, d))
    return frac, abs(float(d[0] * (q[1] - a[1]) - d[1] * (q[0] - a[0]))) / float(np.hypot(*d))


class _Capped:
    """The re-planning controller, its run ended after :data:`MAX_REPLANS` re-plans (a failure by
    the benchmark's rules whatever follows, so the rest of it need not be flown)."""

    def __init__(self, ctrl):
        self.ctrl = ctrl

    def step(self, x, y, theta, t):
        return self.ctrl.step(x, y, theta, t)

    @property
    def ended(self) -> str:
        return self.ctrl.ended or (f"over {MAX_REPLANS} re-plans" if self.ctrl.replans > MAX_REPLANS else "")


def _background_latency(ctrl, cmd, state, solved) -> None:
    """Record the wall seconds from a background re-plan's start to the first command of a new leg
    (and how many fields were solved meanwhile), and the seconds the robot stands at the end of a
    re-plan's first leg waiting for its later legs; keep to real time while one runs or the robot
    stands.

    A re-plan starts when the controller goes from not re-planning to re-planning: one that
    publishes its first leg and goes on solving the others is the same re-plan until it ends (at
    bcc690e and before, its continuation was counted as another re-plan, timed to the robot's
    switch to the next leg: up to 12 s of wall time with five fields solved, most of it flying)."""
    now = time.perf_counter()
    if state["event"] is None and ctrl.replanning and not state["replanning"]:
        state["event"] = (now, {id(p) for p in ctrl.legs}, state["solved"])
        state["policy_event"] = state["event"]
    elif state["event"] is not None and cmd.index >= 0 and id(ctrl.legs[ctrl.leg]) not in state["event"][1]:
        t0, _, solved0 = state["event"]
        state["latency"].append((now - t0, solved - solved0))
        state["event"] = None
    pe, cur = state["policy_event"], ctrl.legs[ctrl.leg]
    if pe is not None and cmd.index >= 0 and id(cur) not in pe[1] and cur.leg.field.policy is not None:
        state["policy_latency"].append(now - pe[0])  # horizon room: a new room leg flown (after any stopgap)
        state["policy_event"] = None
    if cmd.index < 0 and ctrl.partial:  # at the end of a first leg, its followers still solving
        state["follower_wait"] += 1.0 / HZ  # kept to real time while it stands
    state["replanning"] = ctrl.replanning
    if ctrl.replanning or cmd.index < 0:
        time.sleep(max(0.0, 1.0 / HZ - (now - state["wall"])))
    state["wall"] = time.perf_counter()


def _percentiles(v) -> dict:
    """p50, p95 and the values of ``v``: (seconds, fields solved meanwhile) pairs."""
    s = [x for x, _ in v]
    return {"n": len(v), "p50_s": float(np.percentile(s, 50)) if v else None,
            "p95_s": float(np.percentile(s, 95)) if v else None,
            "values": sorted([round(x, 3), n] for x, n in v)}


def _plan_index(ctrl, base) -> int:
    """Which leg of the original plan the robot flies: the current leg if it is one of them, else
    -1 (a recovery leg)."""
    cur = ctrl.legs[ctrl.leg]
    return next((k for k, p in enumerate(base) if p is cur), -1)


def _spread(cfg, kind, runs, workers, seed0):
    seeds = np.arange(seed0, seed0 + runs)
    parts = [(cfg, kind, list(seeds[k::workers])) for k in range(workers)]
    from srhc_pde.parallel import one_thread_each

    with ProcessPoolExecutor(workers, initializer=one_thread_each) as pool:
        results = list(pool.map(_runs, parts))
    rows = sorted((row for part, _ in results for row in part), key=lambda row: row["seed"])
    counts = {key: sum(c[key] for _, c in results) for key in results[0][1]}
    return rows, counts


def summary(rows, half_width: float) -> dict:
    from srhc_pde.montecarlo.statistics import wilson_interval

    n = len(rows)
    k = sum(row["success"] for row in rows)
    lo, hi = wilson_interval(k, n)
    times = [row["time_s"] for row in rows if row["success"]]
    reasons = {}
    for row in rows:
        key = row["reason"].split(":")[0]
        reasons[key] = reasons.get(key, 0) + 1
    return {"runs": n, "success": k / n, "ci95": [lo, hi], "median_time_to_goal_s": float(np.median(times)) if times else None,
            "reasons": reasons, "entered_new_obstacle": sum(row["entered_new_obstacle"] for row in rows),
            "box_appeared": sum(row["box_appeared"] for row in rows),
            "replans_mean": float(np.mean([row["replans"] for row in rows])),
            "success_with_half_width": sum(row["success"] and row["closest_wall_mm"] >= half_width for row in rows) / n,
            "failures": [{k: row[k] for k in ("seed", "reason", "end_pose", "leg", "events", "replans", "closest_wall_mm",
                                              "turn_room_deg")
                          if k in row} for row in rows if not row["success"]]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=400, help="recovery runs, each with and without re-planning")
    p.add_argument("--changed-runs", type=int, default=200, help="runs per changed-arena scenario and controller")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--h", type=float, default=None)
    p.add_argument("--n-theta", type=int, default=None)
    p.add_argument("--width", type=float, default=None, help="PlanSettings.leg_width_mm (default: the default)")
    p.add_argument("--profile", default="octoroach_slow")
    p.add_argument("--inflate", type=float, default=None,
                   help="the planning clearance (mm; default: the profile's half-width, which judges the runs either way)")
    p.add_argument("--horizon", default="legs", choices=["legs", "room"],
                   help="Replanner(horizon=): the planner's legs, or one best-policy leg over the room")
    p.add_argument("--latency-runs", type=int, default=16, help="runs flown with background re-plans (latency)")
    p.add_argument("--sections", default="recovery,changed", help="any of recovery, changed, latency")
    p.add_argument("--scenarios", default="earlier,blocked", help="the changed-arena scenarios to run")
    p.add_argument("--background-changes", action="store_true",
                   help="fly the changed-arena scenarios with background re-plans in real time while one runs (the "
                        "box moved up to 10 mm each way per run), and report their latency")
    p.add_argument("--cache", default=None, help="field cache (default: a fresh one, uncapped and removed at the end)")
    p.add_argument("--output", default=None, help="result file (default validation/results/bench_replan.json)")
    args = p.parse_args(argv)
    from srhc_pde.missions.cache import MAX_MB_VARIABLE

    if args.cache is not None:
        return _bench(args, args.cache)
    cache = tempfile.mkdtemp(prefix="bench_replan_cache_")
    os.environ[MAX_MB_VARIABLE] = "none"  # a temporary cache (17 GB at the default resolution): uncapped, then removed
    try:
        return _bench(args, cache)
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def _bench(args, cache: str) -> int:
    from srhc_pde.planning.planner import PlanSettings

    measured = commit()  # the code that runs (the file is stamped when it is written, maybe later)
    cfg = {"profile": args.profile, "cache": cache, "resolution": (args.h, args.n_theta), "width": args.width,
           "inflate": args.inflate, "t_max": math.inf, "horizon": args.horizon,
           "background_changes": args.background_changes}
    t0 = time.perf_counter()
    r = _replanner(cfg)
    half = r.profile.half_width_mm or 0.0  # the runs are judged with the robot's own half-width
    tp = time.perf_counter()
    plan = r.plan(REQUESTS["clutter"][0])
    first_plan_s = time.perf_counter() - tp
    r.flush()  # the workers' re-planners find the plan's fields in the cache
    print(f"plan: {len(plan)} legs, fields in {first_plan_s:.1f} s ({r.counts['solved']} solved)", flush=True)
    doc = {"arena": "clutter", "profile": args.profile, "half_width_mm": half, "inflate_mm": r.inflate, "feedback_hz": HZ,
           "horizon": args.horizon, "resolution": list(cfg["resolution"]), "field_resolution": list(r.resolution),
           "leg_width_mm": args.width or PlanSettings().leg_width_mm, "legs": len(plan),
           "first_plan_s": first_plan_s, "workers": args.workers, "sections": {}}
    # the time limit: 3x the fixed plan's median time to goal
    fixed, _ = _spread({**cfg, "t_max": 1e4}, "recovery:fixed", args.runs, args.workers, 0)
    times = [row["time_s"] for row in fixed if row["success"]]
    t_max = 3.0 * float(np.median(times)) if times else 3.0 * 1e3
    cfg["t_max"] = t_max
    doc["t_max_s"] = t_max
    doc["complete"] = False  # written after every section, so that a stopped run keeps what it measured
    out = args.output
    lat = []
    if "recovery" in args.sections:
        t1 = time.perf_counter()
        rows, counts = _spread(cfg, "recovery:replan", args.runs, args.workers, 0)
        doc["sections"]["recovery"] = {"fixed": summary(fixed, half), "replan": summary(rows, half),
                                       "replan_counts": counts, "wall_s": time.perf_counter() - t1}
        lat += [x for row in rows for x in row["latency"]]
        print(f"recovery: fixed {doc['sections']['recovery']['fixed']['success']:.3f}, re-planning "
              f"{doc['sections']['recovery']['replan']['success']:.3f} ({time.perf_counter() - t1:.0f} s)", flush=True)
        save_result("bench_replan", {**doc, "measured_commit": measured}, path=out)
    if "changed" in args.sections:
        doc["sections"]["changed"] = {}
        for scenario in args.scenarios.split(","):
            t1 = time.perf_counter()
            entry = {}
            for who in ("fixed", "replan"):
                rows, counts = _spread(cfg, f"{scenario}:{who}", args.changed_runs, args.workers, 10_000)
                entry[who] = summary(rows, half)
                if who == "replan":
                    entry["replan_counts"] = counts
                    if args.background_changes:
                        entry["background_latency"] = _percentiles([x for row in rows for x in row["latency"]])
                        entry["new_policy_leg_s"] = sorted(round(x, 2) for row in rows for x in row["policy_latency"])
                        entry["follower_wait_s"] = [row["follower_wait_s"] for row in rows]
                    else:
                        lat += [x for row in rows for x in row["latency"]]
            entry["wall_s"] = time.perf_counter() - t1
            doc["sections"]["changed"][scenario] = entry
            print(f"changed ({scenario}): fixed {entry['fixed']['success']:.3f} entered {entry['fixed']['entered_new_obstacle']}, "
                  f"re-planning {entry['replan']['success']:.3f} entered {entry['replan']['entered_new_obstacle']} "
                  f"({entry['wall_s']:.0f} s)", flush=True)
            if args.background_changes:
                bl = entry["background_latency"]
                print(f"  background: event to a new leg n {bl['n']}, p50 {bl['p50_s']}, p95 {bl['p95_s']} s; to a new "
                      f"room leg {entry['new_policy_leg_s']} s", flush=True)
            save_result("bench_replan", {**doc, "measured_commit": measured}, path=out)
    background = []
    if "latency" in args.sections:
        t1 = time.perf_counter()
        rows, counts = _spread(cfg, "latency:replan", args.latency_runs, args.workers, 20_000)
        background = [x for row in rows for x in row["latency"]]
        waits = [row["follower_wait_s"] for row in rows]
        doc["sections"]["latency"] = {"replan": summary(rows, half), "replan_counts": counts,
                                      "follower_wait_s": waits, "wall_s": time.perf_counter() - t1}
        print(f"latency: {len(background)} background re-plans in {args.latency_runs} runs "
              f"({time.perf_counter() - t1:.0f} s); standing at a first leg's end for its followers: "
              f"{sum(w > 0 for w in waits)} runs, {sum(waits):.1f} s in all, at most {max(waits):.1f} s", flush=True)

    def split(values):
        return {"new_leg_shape": _percentiles([(x, n) for x, n in values if n]),
                "reused_fields_only": _percentiles([(x, n) for x, n in values if not n])}

    doc["latency"] = {**split(lat), "background": split(background),
                      "includes": "blocking: the whole re-plan (route, leg domains, every field solve or load); "
                                  "background: wall seconds from the step that started it to the first command "
                                  "of a new leg; neither encoding nor transfer (see validation/stationloop.py)"}
    doc["wall_s"] = time.perf_counter() - t0
    print()
    print(f"{'section':<18} {'controller':<8} {'runs':>5} {'success [95 %]':>24} {'median t s':>10} {'entered':>7} "
          f"{'w/ half-width':>13}")
    for name, sec in doc["sections"].items():
        entries = {f"changed/{k}": v for k, v in sec.items()} if name == "changed" else {name: sec}
        for label, entry in entries.items():
            for who in (w for w in ("fixed", "replan") if w in entry):
                s = entry[who]
                med = f"{s['median_time_to_goal_s']:.0f}" if s["median_time_to_goal_s"] else "-"
                print(f"{label:<18} {who:<8} {s['runs']:>5} {s['success']:>8.3f} [{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}] "
                      f"{med:>10} {s['entered_new_obstacle']:>7} {s['success_with_half_width']:>13.3f}")
    for how, part in (("blocking", doc["latency"]), ("background", doc["latency"]["background"])):
        for k in ("new_leg_shape", "reused_fields_only"):
            v = part[k]
            if v["n"]:
                print(f"latency ({how}) {k}: n {v['n']}, p50 {v['p50_s']:.2f} s, p95 {v['p95_s']:.2f} s; "
                      f"slowest {v['values'][-3:]} (s, fields solved)")
    print(f"total {doc['wall_s']:.0f} s")
    doc["measured_commit"], doc["complete"] = measured, True
    save_result("bench_replan", doc, path=out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
