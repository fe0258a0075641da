"""The ``srhc-pde`` command line.

Each subcommand has an ``add_*`` function for its arguments and a handler; ``main(argv)``
returns the exit code: 0 done; 2 bad input (one line on stderr naming the problem, no partial
output file); 1 an internal error (a bug: a short message, the traceback with ``--debug``);
130 interrupted. Output to a closed pipe (``srhc-pde ... | head``) ends quietly.

``-o/--output`` names a file for commands that write one file (solve, plot, export-vtk,
export, identify) and a directory for those that write several (mission, plan, validate).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from . import __version__
from .core.errors import SrhcError

__all__ = ["main"]

DESCRIPTION = ("Stochastic receding horizon control of a noisy Dubins-car robot: solve a leg's success-probability "
               "field g and the feedback omega* by PDE, evaluate and export missions, identify the robot, validate.")

#: Monte Carlo processes by default, as in the library (``--workers 2`` on a 2-core machine).
DEFAULT_WORKERS = 1
DOMAIN_HELP = "domain TOML file, or a built-in domain: straight, left, right"
PROFILE_HELP = "robot profile TOML file, or a built-in profile: octoroach, octoroach_slow"
MISSION_HELP = "mission TOML file, or the built-in mission wall_course"
CACHE_HELP = "field cache directory (default $SRHC_PDE_CACHE, else ~/.cache/srhc_pde)"
MCAP_HELP = ("also write {file} for Foxglove: the scene, the fields and the recorded runs played back (needs "
             "the viz extra: pip install 'srhc-pde[viz]')")
INFLATE_HELP = ("keep the tracked point MM off walls and obstacles (default: the profile's half_width_mm; 0: the "
                "paper's point robot)")


def _eprint(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _progress():
    t0 = time.perf_counter()
    return lambda m: _eprint(f"[{time.perf_counter() - t0:6.1f} s] {m}")


def _output_file(path) -> Path:
    out = Path(path)
    if not out.parent.is_dir():
        raise SrhcError(f"{out}: output directory {out.parent} does not exist")
    return out


def _write_text(path: Path, text: str) -> None:
    from .core.files import atomic_write

    atomic_write(path, lambda tmp: tmp.write_text(text))


def _add_workers(p, what: str):
    p.add_argument("--workers", type=int, default=DEFAULT_WORKERS, help=f"local processes for {what}")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help=f"run {what} on this Dask cluster instead (the 'cluster' extra; same seeds, same results)")


def _model(args):
    from .core.commands import load_profile
    from .core.model import DubinsModel

    v, sigma = args.v, args.sigma
    if args.profile:
        found = load_profile(args.profile).model
        if found is None:
            raise SrhcError(f"{args.profile}: the profile has no [model] table (v, sigma)")
        v = found[0] if v is None else v
        sigma = found[1] if sigma is None else sigma
    return DubinsModel(v=20.0 if v is None else v, sigma=0.25 if sigma is None else sigma)


def _stats_table(stats: dict) -> str:
    keys = [("unknowns", "unknowns", "{:,}"), ("nonzeros", "nonzeros", "{:,}"), ("method", "solver", "{}"),
            ("assembly_s", "assembly (s)", "{:.2f}"), ("setup_s", "set-up (s)", "{:.2f}"),
            ("solve_s", "solve (s)", "{:.2f}"), ("iterations", "iterations", "{}"),
            ("residual", "true residual", "{:.1e}"), ("max_principle_violation", "outside [0,1] by", "{:.1e}")]
    lines = []
    for key, label, fmt in keys:
        if key in stats:
            lines.append(f"  {label:<18} {fmt.format(stats[key])}")
    return "\n".join(lines)


# -- solve ------------------------------------------------------------------------------------
def add_solve(p):
    from .numerics.assembly import SCHEMES
    from .numerics.fieldsolve import DEFAULT_H, DEFAULT_N_THETA, DEFAULT_SCHEME
    from .numerics.solvers import SOLVERS, Solver

    p.add_argument("domain", help=DOMAIN_HELP)
    p.add_argument("--h", type=float, default=DEFAULT_H, help="grid spacing, mm")
    p.add_argument("--n-theta", type=int, default=DEFAULT_N_THETA, help="number of headings")
    p.add_argument("--scheme", default=DEFAULT_SCHEME, choices=sorted(SCHEMES), help="discretization scheme")
    p.add_argument("--solver", default="auto", choices=SOLVERS,
                   help="linear solver (auto: angular multigrid, direct up to 2 000 unknowns)")
    p.add_argument("--tol", type=float, default=Solver.tol, help="true relative residual to reach")
    p.add_argument("--v", type=float, default=None, help="forward speed, mm/s (default 20, or the profile's)")
    p.add_argument("--sigma", type=float, default=None, help="heading noise, rad/sqrt(s) (default 0.25, or the "
                   "profile's)")
    p.add_argument("--profile", default=None, help="take v and sigma from this profile's [model] (srhc-pde "
                   "identify): " + PROFILE_HELP)
    p.add_argument("--method", default="pde", choices=("pde", "montecarlo"),
                   help="pde, or montecarlo: the original method, g at every node by sampling")
    p.add_argument("--n-paths", type=int, default=500, help="paths per node for --method montecarlo")
    p.add_argument("--seed", type=int, default=0, help="random seed for --method montecarlo")
    _add_workers(p, "--method montecarlo")
    _add_goal_patch(p)
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="field file to write (.npz)")


def _add_goal_patch(p):
    from .core.patch import GoalPatch

    p.add_argument("--goal-patch-h", type=float, default=None, metavar="MM",
                   help="also solve on a finer grid around the goal (e.g. 0.25), for the probabilities near it")
    p.add_argument("--goal-patch-margin", type=float, default=GoalPatch.margin, metavar="MM",
                   help="the goal patch reaches this far beyond the goal's edge")


def _goal_patch(args):
    from .core.patch import GoalPatch

    return None if args.goal_patch_h is None else GoalPatch(args.goal_patch_h, args.goal_patch_margin)


def cmd_solve(args) -> int:
    from .formats.domainfile import load_domain
    from .numerics.fieldsolve import solve_field

    out = _output_file(args.output)
    domain = load_domain(args.domain)
    if args.method == "montecarlo":
        opts = {"n_paths": args.n_paths, "seed": args.seed, "workers": args.workers, "scheduler": args.scheduler,
                "goal_patch": _goal_patch(args)}
    else:
        opts = {"solver": args.solver, "tol": args.tol, "scheme": args.scheme, "goal_patch": _goal_patch(args)}
    field = solve_field(domain, _model(args), args.h, args.n_theta, method=args.method, progress=_progress(),
                        **opts)
    field.save(out)
    gr = field.grid
    print(f"{domain.name}: h = {gr.h:g} mm, n_theta = {gr.n_theta}, {field.method} "
          f"({field.meta['scheme']}) -> {out}")
    print(_stats_table(field.stats))
    _print_patch(field)
    return 0


def _print_patch(field):
    if field.patch is not None:
        pg, spec = field.patch.grid, field.goal_patch
        print(f"goal patch: h = {pg.h:g} mm, n_theta = {pg.n_theta}, within {spec.margin:g} mm of the goal")
        print(_stats_table(field.patch.stats))


# -- check ------------------------------------------------------------------------------------
def add_check(p):
    from .inputs import KINDS

    p.add_argument("file", help="any input file: domain, arena (or a map_server YAML map), mission, profile (TOML), "
                                "field or bundle (.npz); or a built-in domain, mission or profile name")
    p.add_argument("--kind", choices=list(KINDS), default=None,
                   help="read the file as this kind (default: told from what it holds)")
    p.add_argument("--h", type=float, default=None, help="grid spacing to check a domain against, mm "
                                                         "(default: the default resolution)")
    p.add_argument("--n-theta", type=int, default=None, help="number of headings for a domain's grid "
                                                             "(default: the default resolution)")


def cmd_check(args) -> int:
    from .inputs import describe

    print("\n".join(describe(args.file, args.kind, args.h, args.n_theta)))
    return 0


# -- info -------------------------------------------------------------------------------------
def add_info(p):
    p.add_argument("file", help="field file or controller bundle (.npz)")


def _print_bundle(path: Path) -> None:
    from .core.bundle import load_bundle

    t0 = time.perf_counter()
    b = load_bundle(path)
    checked = b.verify()
    verify_s = time.perf_counter() - t0
    m = b.manifest
    prof, model = m["profile"], m["model"]
    x, y, th = m["start"]
    print(f"{path}: srhc-pde bundle of mission {m.get('mission')!r} (format version {m['version']}, written by "
          f"srhc-pde {m.get('package_version') or 'unknown'})")
    print(f"  profile          {prof.get('name')!r}: {', '.join(c['name'] for c in prof['commands'])}")
    print(f"  model            v = {model['v']:g} mm/s, sigma = {model['sigma']:g} rad/sqrt(s); feedback "
          f"{m['feedback_hz']:g} Hz")
    print(f"  start            x = {x:g} mm, y = {y:g} mm, theta = {math.degrees(th):g} deg")
    print(f"  legs             {len(m['legs'])}, on {len(m['fields'])} distinct fields")
    for k, le in enumerate(m["legs"]):
        px, py, phi = le["pose"]
        print(f"    leg {k:<3} {le.get('name', '')!r:<24} field {le['field']}, placed at ({px:g}, {py:g}) mm, "
              f"{math.degrees(phi):g} deg")
    for i, fe in enumerate(m["fields"]):
        g = fe["grid"]
        shape = f"{g['nx']} x {g['ny']} x {g['n_theta']}"
        print(f"    field {i:<2} domain {fe['domain']['name']!r}, h = {g['h']:g} mm, n_theta = {g['n_theta']} ({shape}), "
              f"{'best policy' if fe['policy'] else 'omega*'}, {len(fe['digests'])} records")
    print(f"  size             {path.stat().st_size / 1e6:.2f} MB")
    n_records = sum(len(fe["digests"]) for fe in m["fields"])
    print(f"  checksums        verified: the manifest and all {n_records} records (SHA-256 of {checked / 1e6:.2f} MB "
          f"stored, {verify_s:.2f} s)")


def cmd_info(args) -> int:
    from .core.field import Field
    from .inputs import recognise

    kind, path = recognise(args.file)
    if kind == "bundle":
        _print_bundle(path)
        return 0
    if kind != "field":
        raise SrhcError(f"{path}: a {kind} file; info describes field files and bundles (srhc-pde check describes "
                        "every kind)")
    f = Field.load(path)
    gr = f.grid
    print(f"{path}: {f.kind.value} field of domain {f.domain.name!r} (geometry {f.domain.digest()})")
    print(f"  model            {f.meta.get('model')}")
    print(f"  scheme           {f.meta.get('scheme')}  method {f.method}")
    print(f"  grid             h = {gr.h:g} mm, n_theta = {gr.n_theta}, {gr.nx} x {gr.ny} x {gr.n_theta}")
    print(f"  g                min {f.g.min():.3g}, max {f.g.max():.3g}")
    print(f"  written by       srhc-pde {f.meta.get('package_version')}")
    print(_stats_table(f.stats))
    _print_patch(f)
    return 0


# -- export-vtk -------------------------------------------------------------------------------
def add_export_vtk(p):
    p.add_argument("field", help="field file (.npz)")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="VTK file to write (.vtu or .vtk)")


def cmd_export_vtk(args) -> int:
    from .core.field import Field
    from .formats.vtk import export_vtk

    out = _output_file(args.output)
    if out.suffix not in (".vtu", ".vtk"):
        raise SrhcError(f"{out}: VTK output must end in .vtu or .vtk")
    export_vtk(Field.load(args.field), out)
    print(f"wrote {out}")
    return 0


# -- plot -------------------------------------------------------------------------------------
def add_plot(p):
    p.add_argument("field", help="field file (.npz)")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="PNG file to write")


def cmd_plot(args) -> int:
    from .core.field import Field
    from .plots import plot_field_slices

    out = _output_file(args.output)
    field = Field.load(args.field)
    plot_field_slices(field, out, commands=field.meta.get("command_names"))
    print(f"wrote {out}")
    return 0


# -- mission ----------------------------------------------------------------------------------
def add_mission(p):
    from .core.controller import MODES

    p.add_argument("mission", help=MISSION_HELP)
    p.add_argument("-o", "--output", default="mission_out", metavar="DIR", help="output directory")
    p.add_argument("--runs", type=int, default=1000, help="Monte Carlo runs per controller")
    p.add_argument("--continuous-runs", type=int, default=None, help="runs with continuous feedback (default: --runs)")
    p.add_argument("--seed", type=int, default=0,
                   help="Monte Carlo seed (results for a seed do not depend on --workers or --scheduler)")
    _add_workers(p, "the Monte Carlo runs")
    p.add_argument("--cache", default=None, help=CACHE_HELP)
    p.add_argument("--mode", default=None, choices=MODES,
                   help="controller: omega (quantized omega*) or max_success (default: the mission's)")
    p.add_argument("--compare", nargs="*", default=None, metavar="PROFILE",
                   help="also compare p*, the quantized omega* and the max-success controllers per leg and for the "
                        "mission, for the mission's profile and each PROFILE given (comparison.md, .json)")
    p.add_argument("--closed-loop-h", type=float, default=None, metavar="MM",
                   help="grid spacing of the closed-loop PDE predictions (default: the fields'); 0.5 roughly halves "
                        "their error near walls at about four times the time, and the summary adds both grids' "
                        "predictions extrapolated to h -> 0")
    p.add_argument("--mcap", action="store_true", help=MCAP_HELP.format(file="mission.mcap"))


def cmd_mission(args) -> int:
    import dataclasses

    from .core.commands import load_profile
    from .missions.mission import load_mission
    from .missions.evaluation import evaluate_mission, summary_markdown

    if args.runs < 1:
        raise SrhcError(f"--runs must be >= 1, got {args.runs}")
    if args.closed_loop_h is not None and not args.closed_loop_h > 0:  # also catches nan
        raise SrhcError(f"--closed-loop-h must be a spacing > 0 mm, got {args.closed_loop_h}")
    mission = load_mission(args.mission)
    if args.mode is not None:
        mission = dataclasses.replace(mission, mode=args.mode)
    # read the profiles first: a bad one fails before any work
    compare = None if args.compare is None else [load_profile(p) for p in args.compare]
    say = _progress()
    summary = evaluate_mission(mission, args.output, runs=args.runs, continuous_runs=args.continuous_runs,
                               seed=args.seed, workers=args.workers, cache_dir=args.cache, scheduler=args.scheduler,
                               progress=say, closed_loop_h=args.closed_loop_h, mcap=args.mcap)
    print(summary_markdown(summary))
    print(f"wrote {args.output}/summary.md, summary.json, figure5.png, fan.png, fan_pure_pursuit.png"
          + (", mission.mcap" if args.mcap else ""))
    if compare is not None:
        from .missions.comparison import compare_controllers, comparison_markdown

        doc = compare_controllers(mission, compare, runs=args.runs, seed=args.seed, workers=args.workers,
                                  cache_dir=args.cache, scheduler=args.scheduler, progress=say)
        md = f"# Controllers compared on mission {mission.name}\n\n" + comparison_markdown(doc)
        out = Path(args.output)
        _write_text(out / "comparison.json", json.dumps(doc, indent=1))
        _write_text(out / "comparison.md", md)
        print(md)
        print(f"wrote {out}/comparison.md, comparison.json")
    return 0


# -- plan -------------------------------------------------------------------------------------
def add_plan(p):
    p.add_argument("arena", help="arena TOML file (walls and obstacles, a mesh, or a ROS map_server map)")
    p.add_argument("--start", nargs=3, type=float, required=True, metavar=("X", "Y", "THETA_DEG"),
                   help="start pose: mm, mm, degrees")
    p.add_argument("--goal", nargs=2, type=float, required=True, metavar=("X", "Y"), help="goal point, mm")
    p.add_argument("--profile", default="octoroach", help=PROFILE_HELP)
    p.add_argument("--inflate", type=float, default=None, metavar="MM", help=INFLATE_HELP)
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory")
    p.add_argument("--runs", type=int, default=1000, help="Monte Carlo runs at the mission's feedback rate")
    p.add_argument("--seed", type=int, default=0, help="Monte Carlo seed")
    p.add_argument("--h", type=float, default=None, help="grid spacing of the fields, mm (default: the default "
                   "resolution)")
    p.add_argument("--n-theta", type=int, default=None, help="headings of the fields (default: the default resolution)")
    _add_workers(p, "the field solves and the Monte Carlo runs")
    p.add_argument("--cache", default=None, help=CACHE_HELP)
    p.add_argument("--mcap", action="store_true", help=MCAP_HELP.format(file="plan.mcap"))


def cmd_plan(args) -> int:
    import math

    from .core.commands import load_profile
    from .planning.arena import half_width, load_arena
    from .planning.evaluate import plan_and_evaluate

    if args.runs < 1:
        raise SrhcError(f"--runs must be >= 1, got {args.runs}")
    profile = load_profile(args.profile)
    arena = load_arena(args.arena).inflated(half_width(profile, args.inflate))
    x, y, th = args.start
    doc = plan_and_evaluate(arena, (x, y, math.radians(th)), tuple(args.goal), args.output, profile=profile,
                            runs=args.runs, seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                            cache_dir=args.cache, resolution=(args.h, args.n_theta), progress=_progress(),
                            mcap=args.mcap)
    mc = doc["montecarlo"]
    print(f"{doc['arena']}: {len(doc['legs'])} legs, path {doc['path_length_mm']:.0f} mm (clearance "
          f"{doc['clearance_mm']:g} mm), planned in {doc['plan_s']:.2f} s, fields in {doc['fields_s']:.1f} s")
    print(f"  predicted success (closed-loop PDE, chained, continuous feedback)  {doc['pde_mission_success']:.3f}")
    print(f"  Monte Carlo at the mission's {doc['feedback_hz']:g} Hz feedback ({mc['runs']} runs)    {mc['success']:.3f} "
          f"[{mc['ci95'][0]:.3f}, {mc['ci95'][1]:.3f}], {mc['undecided']} undecided")
    if not doc["profile_identified"]:
        print(f"  note: the profile {doc['profile']!r} was never identified from this robot's logs: its turn rates and "
              "speeds are assumptions (srhc-pde identify)")
    print(f"wrote {args.output}/mission.toml, legs/, profile.toml, plan.png, plan.json")
    return 0


# -- station ----------------------------------------------------------------------------------
def add_station(p):
    p.add_argument("arena", help="arena TOML file (walls and obstacles, a mesh, or a ROS map_server map)")
    p.add_argument("--start", nargs=3, type=float, required=True, metavar=("X", "Y", "THETA_DEG"),
                   help="the start pose the robot's bundle was planned from: mm, mm, degrees")
    p.add_argument("--goal", nargs=2, type=float, required=True, metavar=("X", "Y"), help="goal point, mm")
    p.add_argument("--listen", default="tcp://127.0.0.1:8750", metavar="tcp://HOST:PORT",
                   help="where srhc-robot --station connects (loopback unless told otherwise)")
    p.add_argument("--changes", default=None, metavar="udp://HOST:PORT",
                   help="where arena-change datagrams (JSON: add, remove, replace) arrive")
    p.add_argument("--profile", default="octoroach", help=PROFILE_HELP)
    p.add_argument("--inflate", type=float, default=None, metavar="MM", help=INFLATE_HELP)
    p.add_argument("-o", "--output", default=None, metavar="LOGDIR", help="write station.jsonl (every pose, event, "
                   "change and message) here")
    p.add_argument("--key", default=None, metavar="FILE", help="shared key: every link message signed (HMAC-SHA256) "
                   "and checked; give srhc-robot the same file")
    p.add_argument("--h", type=float, default=None, help="grid spacing of new fields, mm (default: the default "
                   "resolution; the bundle's fields must have been solved at the same)")
    p.add_argument("--n-theta", type=int, default=None, help="headings of new fields (default: the default resolution)")
    p.add_argument("--horizon", default="legs", choices=["legs", "room"],
                   help="legs: the planner's legs flown by quantized omega* (default); room: one leg over the room "
                   "flown by the best policy over the profile's commands (a policy iteration per arena change, about "
                   "a minute on 2 cores for a 1.6 m room, a stopgap leg flown meanwhile; cached); every field then at "
                   "4 mm / 32 headings unless --h / --n-theta say otherwise")
    p.add_argument("--max-wall", type=float, default=None, help="stop after this many seconds")
    _add_workers(p, "new fields")
    p.add_argument("--cache", default=None, help=CACHE_HELP)
    p.add_argument("--foxglove", type=int, default=None, metavar="PORT", help="also serve the live view for "
                   "Foxglove on ws://127.0.0.1:PORT (arena, plan, poses, commands; the viz extra)")


def cmd_station(args) -> int:
    import math

    from .core.link import read_key
    from .planning.arena import load_arena
    from .planning.replanner import Replanner
    from .station import Station, address

    listen = address(args.listen, "tcp")
    changes = address(args.changes, "udp") if args.changes else None
    key = read_key(args.key) if args.key else None
    replanner = Replanner(load_arena(args.arena), tuple(args.goal), profile=args.profile, inflate=args.inflate,
                          cache_dir=args.cache, workers=args.workers, scheduler=args.scheduler,
                          resolution=(args.h, args.n_theta), horizon=args.horizon)
    x, y, th = args.start
    say = _progress()
    say(f"planning from ({x:g}, {y:g}) to ({args.goal[0]:g}, {args.goal[1]:g}) mm (half-width {replanner.inflate:g} mm)")
    station = Station(replanner, (x, y, math.radians(th)), listen, changes, key, args.output, say=say,
                      foxglove=args.foxglove)
    say(f"listening on tcp://{station.address[0]}:{station.address[1]}"
        + (f", arena changes on udp://{changes[0]}:{changes[1]}" if changes else "")
        + (", messages signed" if key else "")
        + (f", live view on ws://127.0.0.1:{station.view.port}" if station.view is not None else ""))
    import signal

    def interrupt(signum, frame):  # SIGTERM (a service manager's stop) ends the station as SIGINT does
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        reason = station.run(args.max_wall)
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(f"station: {reason}; " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in station.counts.items()))
    return 0


# -- export -----------------------------------------------------------------------------------
def add_export(p):
    p.add_argument("mission", help=MISSION_HELP)
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="bundle file to write (.npz)")
    p.add_argument("--cache", default=None, help=CACHE_HELP)


def cmd_export(args) -> int:
    from .core.bundle import write_bundle
    from .missions.mission import load_mission
    from .core.resources import package_version
    from .missions.fields import mission_legs

    out = _output_file(args.output)
    mission = load_mission(args.mission)
    legs = mission_legs(mission, cache_dir=args.cache, progress=_progress())
    write_bundle(out, legs, mission.profile, mission.model, mission.start, mission.feedback_hz, mission.name,
                 package_version())
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, {len(legs)} legs)")
    return 0


# -- identify ---------------------------------------------------------------------------------
def add_identify(p):
    p.add_argument("logs", nargs="+", help="open-loop logs: the package's CSV (run,t,x,y,theta,command), ROS bags "
                   "(.bag, ROS 2 bag folders, .mcap), Motive or Vicon CSV exports, or srhc-robot logs")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="robot profile TOML to write")
    p.add_argument("--profile", default="octoroach",
                   help="base profile whose commands' ranges and gains are kept: " + PROFILE_HELP)
    p.add_argument("--json", default=None, metavar="FILE", help="also write the estimates and intervals as JSON")
    p.add_argument("--figure", default=None, metavar="FILE", help="also write observed vs simulated paths (PNG)")
    p.add_argument("--units", default="mm", choices=("mm", "m"), help="position units in the logs")
    p.add_argument("--angles", default="rad", choices=("rad", "deg"), help="heading units in the logs")
    p.add_argument("--gap", type=float, default=1.0, help="split runs at sampling gaps longer than this, s")
    lab = p.add_argument_group("lab formats (see 'Bringing your lab's data' in the README)")
    lab.add_argument("--topic", default=None, help="bag: the pose topic (PoseStamped, TransformStamped, TFMessage "
                     "or Odometry)")
    lab.add_argument("--command-topic", default=None, help="bag: a std_msgs/String topic with the command labels")
    lab.add_argument("--child-frame", default=None, help="bag, TFMessage topic: the robot's child frame")
    lab.add_argument("--body", default=None, help="Motive or Vicon export: the rigid body / subject name")
    lab.add_argument("--markers", default=None, metavar="FRONT,BACK",
                     help="Vicon Trajectories export: two markers of the body, heading back to front")
    lab.add_argument("--up-axis", default=None, choices=("x", "y", "z"),
                     help="Motive export: the up axis, when the header does not say (Motive's default: y)")
    lab.add_argument("--commands", default=None, metavar="FILE",
                     help="command labels as t_start,t_end,command intervals (formats without a command column)")
    lab.add_argument("--label", default=None, help="one command label for the whole of each file")
    lab.add_argument("--heading-offset", type=float, default=None, metavar="DEG",
                     help="add this to every measured heading: the angle from the tracked body's x axis to the "
                          "robot's forward direction (default: refuse when the straight runs travel more than "
                          "10 degrees off their measured heading, naming the offset to give)")


def cmd_identify(args) -> int:
    from .core.commands import load_profile
    from .lab.identify import MAX_HEADING_OFFSET_DEG, heading_offset, identify, with_heading_offset, write_profile
    from .lab.readers import read_lab_logs

    for path in (args.output, args.json, args.figure):
        if path:
            _output_file(path)
    base = load_profile(args.profile)
    markers = tuple(m.strip() for m in args.markers.split(",")) if args.markers else None
    runs = read_lab_logs(args.logs, topic=args.topic, command_topic=args.command_topic, child_frame=args.child_frame,
                         commands=args.commands, label=args.label, body=args.body, markers=markers,
                         up_axis=args.up_axis, units=args.units, angles=args.angles, gap_s=args.gap)
    if args.heading_offset is not None:
        if not math.isfinite(args.heading_offset):
            raise SrhcError(f"--heading-offset must be a finite number of degrees, got {args.heading_offset!r}")
        runs = with_heading_offset(runs, math.radians(args.heading_offset))
    off, straight, n = heading_offset(runs)
    if args.heading_offset is None and abs(math.degrees(off)) > MAX_HEADING_OFFSET_DEG:
        raise SrhcError(f"the {straight!r} runs travel {math.degrees(off):.1f} degrees off their measured heading "
                        f"({n} sample intervals): the tracked body's x axis is not the robot's forward direction; "
                        f"run again with --heading-offset {math.degrees(off):.1f}")
    res = identify(runs, gap_s=args.gap)
    updated = write_profile(args.output, base, res)
    print(f"{len(runs)} runs, labels {', '.join(res.runs['labels'])}")
    given = "" if args.heading_offset is None else f" after --heading-offset {args.heading_offset:g}"
    print(f"  heading: the {straight!r} runs travel {math.degrees(off):+.2f} degrees off the measured heading{given}")
    print(f"  v     = {res.v:8.3f} mm/s     95 % CI [{res.v_ci[0]:.3f}, {res.v_ci[1]:.3f}]  "
          f"(from {res.runs['speed_from']!r})")
    print(f"  sigma = {res.sigma:8.4f} rad/sqrt(s) 95 % CI [{res.sigma_ci[0]:.4f}, {res.sigma_ci[1]:.4f}]")
    print(f"  {'label':<26} {'rate rad/s':>10} {'95 % CI':>20} {'speed mm/s':>10} {'95 % CI':>18} runs")
    for lab, c in res.commands.items():
        print(f"  {lab:<26} {c['rate']:10.4f} [{c['rate_ci'][0]:8.4f}, {c['rate_ci'][1]:8.4f}] {c['speed']:10.3f} "
              f"[{c['speed_ci'][0]:7.3f}, {c['speed_ci'][1]:7.3f}] {c['runs']:4d}")
    print(f"wrote {args.output} (updated commands: {', '.join(updated) or 'none'})")
    if args.json:
        _write_text(Path(args.json), json.dumps(res.to_json(), indent=1))
        print(f"wrote {args.json}")
    if args.figure:
        from .plots import plot_identification

        plot_identification(runs, res, args.figure)
        print(f"wrote {args.figure}")
    return 0


# -- validate ---------------------------------------------------------------------------------
def add_validate(p):
    p.add_argument("--quick", action="store_true", help="fewer convergence and cost cases (what the tests run)")
    p.add_argument("-o", "--output", default="validation_report", metavar="DIR", help="output directory")
    p.add_argument("--benchmark", default=None, metavar="FILE",
                   help="a bench_solve.json to show as the solver benchmark section "
                        "(validation/results/bench_solve.json in a checkout)")
    _add_workers(p, "the Monte Carlo")
    _add_goal_patch(p)


def cmd_validate(args) -> int:
    from .report import build_report

    doc = build_report(args.output, quick=args.quick, workers=args.workers, scheduler=args.scheduler,
                       benchmark=args.benchmark, progress=_progress(), goal_patch=_goal_patch(args))
    hl = doc["accuracy_per_cost"]["headline"]
    rows = list(doc["pde_vs_mc"].items()) + [(f"{n} + goal patch", a) for n, a in doc.get("pde_vs_mc_goal_patch", {}).items()]
    for n, a in rows:
        print(f"{n:<9} RMS {a['rms_far']:.4f}  max {a['max_far']:.4f}  near-wall max {a['max_near']:.4f}  "
              f"near-goal max {a['max_near_goal']:.4f}  inside MC 99 % interval {a['inside99']:.0%}")
    print(f"headline: 500-path Monte Carlo field {hl['cost_ratio']:,.0f}x the PDE's cost on the same grid "
          f"(RMS {hl['mc500_rms']:.4f} vs PDE {hl['pde_rms']:.4f})")
    print(f"wrote {args.output}/report.md and report.json")
    return 0


# -- cache ------------------------------------------------------------------------------------
def add_cache(p):
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name, help_ in (("list", "the entries, least recently used first, and their total size"),
                        ("prune", "remove entries unused for --older-than DAYS, then the least recently used beyond "
                                  "--max-mb MB"),
                        ("clear", "remove every entry")):
        q = sub.add_parser(name, help=help_, description=help_, formatter_class=_HelpFormatter)
        q.add_argument("--cache", default=None, help=CACHE_HELP)
        if name == "prune":
            q.add_argument("--older-than", type=float, default=None, metavar="DAYS", help="remove entries unused for "
                                                                                          "this many days")
            q.add_argument("--max-mb", type=float, default=None, metavar="MB", help="then keep the cache within this size")


def cmd_cache(args) -> int:
    from .missions.cache import MAX_MB_VARIABLE, cache_entries, default_cache_dir, max_cache_mb, prune_cache

    where = Path(args.cache) if args.cache else default_cache_dir()
    cap = max_cache_mb()
    if args.action == "list":
        entries = cache_entries(where)
        now = time.time()
        for e in entries:
            print(f"{e.size / 1e6:8.1f} MB  used {(now - e.last_used) / 86400:6.1f} days ago  {e.path.name}")
        print(f"{where}: {len(entries)} entries, {sum(e.size for e in entries) / 1e6:.1f} MB"
              + (f" (capped at {cap:g} MB{'' if os.environ.get(MAX_MB_VARIABLE, '').strip() else ' by default'}: {MAX_MB_VARIABLE})"
                 if cap is not None else f" (no cap: {MAX_MB_VARIABLE}=none)"))
        return 0
    if args.action == "prune" and args.older_than is None and args.max_mb is None:
        raise SrhcError("cache prune: say what to remove: --older-than DAYS, --max-mb MB or both (or use cache clear)")
    removed, in_use = prune_cache(where, older_than_days=getattr(args, "older_than", None),
                                  max_mb=getattr(args, "max_mb", None), everything=args.action == "clear")
    left = cache_entries(where)
    print(f"{where}: removed {len(removed)} entries ({sum(e.size for e in removed) / 1e6:.1f} MB); "
          f"{len(left)} left ({sum(e.size for e in left) / 1e6:.1f} MB)"
          + (f"; {len(in_use)} in use by another process, kept" if in_use else ""))
    return 0


# -- watch ------------------------------------------------------------------------------------
def add_watch(p):
    p.add_argument("--pose", required=True, metavar="SOURCE", help="where the poses come from: any srhc-robot "
                   "--pose source (udp://HOST:PORT, stdin, replay:FILE, mocap:KIND://HOST?body=NAME)")
    p.add_argument("--bundle", required=True, metavar="B", help="the controller bundle the robot flies")
    p.add_argument("--port", type=int, default=8765, help="Foxglove WebSocket port (ws://HOST:PORT)")
    p.add_argument("--host", default="127.0.0.1", help="interface to serve on (loopback unless told otherwise)")
    p.add_argument("--max-wall", type=float, default=None, help="stop after this many seconds")


def cmd_watch(args) -> int:
    from .live import watch

    counts = watch(args.pose, args.bundle, args.port, args.host, args.max_wall, progress=_progress())
    print("watch: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    return 0


# -- log2mcap ---------------------------------------------------------------------------------
def add_log2mcap(p):
    p.add_argument("log", metavar="LOG", help="an srhc-robot --log CSV file")
    p.add_argument("--bundle", required=True, metavar="B", help="the controller bundle the robot flew")
    p.add_argument("--station-log", default=None, metavar="JSONL",
                   help="the ground station's station.jsonl of the same run (new plans, invalidations, changes)")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="the MCAP file to write (replaced)")


def cmd_log2mcap(args) -> int:
    from .lab.mcaplog import log_to_mcap

    done = log_to_mcap(args.log, args.bundle, args.output, args.station_log)
    print(f"wrote {done.path}: {done.steps} control steps, {done.events} events"
          + (f"; skipped {done.skipped_rows} unreadable log rows" if done.skipped_rows else "")
          + (f"; skipped {done.skipped_station_lines} unreadable station lines" if done.skipped_station_lines else ""))
    return 0


COMMANDS = {
    "solve": (add_solve, cmd_solve, "solve a domain's field g and the feedback omega*"),
    "check": (add_check, cmd_check, "validate any input file (domain, arena, mission, profile, field, bundle) and "
                                    "say what it holds"),
    "info": (add_info, cmd_info, "describe a field file or a controller bundle (checksums verified)"),
    "export-vtk": (add_export_vtk, cmd_export_vtk, "export a field for ParaView"),
    "plot": (add_plot, cmd_plot, "plot g and omega* at three headings"),
    "mission": (add_mission, cmd_mission, "solve, simulate and evaluate a mission (figures and summary)"),
    "identify": (add_identify, cmd_identify, "identify v, sigma and command rates from open-loop logs"),
    "export": (add_export, cmd_export, "export a mission's controller bundle for the robot runtime"),
    "plan": (add_plan, cmd_plan, "plan a mission through an arena or map: path, legs, fields, predicted success"),
    "station": (add_station, cmd_station, "ground station: re-plan in flight and stream new legs to srhc-robot "
                                          "--station"),
    "watch": (add_watch, cmd_watch, "serve a live view of a flying robot and its plan for Foxglove (WebSocket)"),
    "log2mcap": (add_log2mcap, cmd_log2mcap, "turn an srhc-robot log (with its bundle and the station's log) into "
                                             "an MCAP file for Foxglove"),
    "validate": (add_validate, cmd_validate, "build the validation report (PDE vs Monte Carlo, convergence, cost)"),
    "cache": (add_cache, cmd_cache, "list, prune or clear the field cache"),
}


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default, unless it has none (None, a flag) or its help already says it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default is None or action.default is False or action.default == argparse.SUPPRESS \
                or "default" in text:
            return text
        return super()._get_help_string(action)


#: Commands that run in the robot's numpy-only install (``pip install --no-deps srhc-pde``): bundles,
#: fields and profiles are read with numpy alone.
NUMPY_ONLY = ("check", "info")
#: What the other commands need beyond numpy (import names).
FULL_INSTALL = ("scipy", "pyamg", "meshio", "matplotlib", "shapely", "yaml", "PIL")


def missing_dependencies() -> list[str]:
    """The full install's packages that cannot be imported here (none in a full install)."""
    import importlib.util

    def absent(name: str) -> bool:
        try:
            return importlib.util.find_spec(name) is None
        except (ImportError, ValueError):
            return True

    return [m for m in FULL_INSTALL if absent(m)]


def _needs_full_install(name: str, missing: list[str]):
    def handler(args) -> int:
        raise SrhcError(f"needs the full install ({', '.join(missing)} missing here): pip install srhc-pde")

    return handler


def build_parser(missing: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; with ``missing`` dependencies (default: those of this install) the commands
    that need them only say so, and ``--help`` says which commands work."""
    missing = missing_dependencies() if missing is None else missing
    description = DESCRIPTION
    if missing:
        description += (f" This is the robot's numpy-only install ({', '.join(missing)} missing): "
                        f"{' and '.join(NUMPY_ONLY)} work here (bundles, profiles, fields); the other commands "
                        "need the full install: pip install srhc-pde")
    parser = argparse.ArgumentParser(prog="srhc-pde", description=description)
    parser.add_argument("--version", action="version", version=f"srhc-pde {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an internal error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (add, handler, help_) in COMMANDS.items():
        if missing and name not in NUMPY_ONLY:
            # no options at all (not even --help): whatever follows is taken, and the handler says one line
            p = sub.add_parser(name, help=f"{help_} [needs the full install]", add_help=False, prefix_chars="\0")
            p.add_argument("rest", nargs="*", help=argparse.SUPPRESS)
            p.set_defaults(handler=_needs_full_install(name, missing))
            continue
        p = sub.add_parser(name, help=help_, description=help_, formatter_class=_HelpFormatter)
        add(p)
        p.set_defaults(handler=handler)
    return parser


def _quiet_stdout() -> None:
    """After a closed pipe: whatever is still buffered for stdout goes nowhere, so exit stays quiet."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is not a file descriptor (captured in tests)
        pass


def main(argv=None) -> int:
    """Run the CLI; returns the exit code (see the module docstring)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its usage line
        return int(exc.code or 0)
    try:
        code = args.handler(args)
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        _quiet_stdout()
        return 0
    except (SrhcError, OSError) as exc:
        _eprint(f"srhc-pde {args.command}: error: {exc}")
        return 2
    except KeyboardInterrupt:
        _eprint(f"srhc-pde {args.command}: interrupted")
        return 130
    except Exception as exc:  # a bug, not bad input
        if args.debug:
            import traceback

            traceback.print_exc()
        _eprint(f"srhc-pde {args.command}: internal error: {type(exc).__name__}: {exc}"
                + ("" if args.debug else " (run with --debug for the traceback)"))
        return 1


if __name__ == "__main__":
    sys.exit(main())
