"""Benchmark the robot runtime over loopback UDP with the demo bundle.

``--paced`` instead flies a simulated robot (:mod:`validation.simrobot`) in real time against
``srhc-robot`` at each pose rate (``--rates``, default 3, 20 and 50 Hz) over the wall course and
over a 13-leg mission planned through the slalom room (legs as short as the planner makes them),
and reports the control step's latency (p50, p99, max, from the runtime's log), the Stops it
sent while a leg was still being decoded, and the decode time of every leg's field measured
in-process; ``--against TREE`` runs the same flights with another commit's runtime, alternating.
Writes ``validation/results/bench_runtime_paced.json``.

    python -m validation.bench_runtime --paced --against /tmp/before

Exports the wall-course bundle at the default resolution (fields from the cache), starts
``srhc-robot`` in its own process, sends it the poses of simulated runs as datagrams and reads
the answers. Measures: per-step latency from datagram received to command bytes written (the
runtime's own log column, median and 99th percentile), start-up time (process start to ready),
peak resident memory of the runtime process (VmHWM), and the bundle size. Prints a table and
writes ``validation/results/bench_runtime.json``.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


from validation.common import ROOT, commit, save_result, scratch_dir
from validation.simrobot import free_udp_port, udp_receiver


def _paced_bundles(tmp: Path) -> dict[str, Path]:
    """The wall course and the planned 13-leg slalom mission at the default resolution, exported."""
    from srhc_pde.missions.mission import write_mission
    from srhc_pde.planning.arena import load_arena
    from srhc_pde.planning.planner import plan_mission
    from validation.arenas import write_slalom

    slalom = plan_mission(load_arena(write_slalom(tmp)), (60.0, 300.0, 0.0), (940.0, 300.0), profile="octoroach",
                          inflate=0)
    missions = {"wall_course": ROOT / "meshes" / "wall_course.toml", "slalom": write_mission(slalom, tmp / "slalom")}
    out = {}
    for name, mission in missions.items():
        out[name] = tmp / f"{name}.npz"
        subprocess.run([sys.executable, "-m", "srhc_pde.cli", "export", str(mission), "-o", str(out[name])],
                       check=True, capture_output=True)
    return out


def _decode_times(bundle: Path) -> list[dict]:
    """Each field's decode in this process (the runtime's work at a leg switch), seconds."""
    from srhc_pde.core.bundle import load_bundle

    b = load_bundle(bundle)
    rows = []
    for i, fe in enumerate(b.manifest["fields"]):
        t0 = time.perf_counter()
        f = b.legs.decode(i)
        rows.append({"field": i, "domain": fe["domain"]["name"], "nodes": int(f.g.size),
                     "decode_s": time.perf_counter() - t0})
    return rows


def _fly(bundle: Path, rate: float, tree: Path, work: Path) -> dict:
    """One real-time flight of the simulated robot against srhc-robot from ``tree``."""
    from validation.simrobot import simulate

    p_pose, p_cmd = free_udp_port(), free_udp_port()
    log = work / f"{bundle.stem}-{rate:g}-{tree.name}.csv"
    log.unlink(missing_ok=True)
    env = {**__import__("os").environ, "PYTHONPATH": f"{tree}:{tree / 'runtime'}"}
    proc = subprocess.Popen([sys.executable, "-P", "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                             f"udp://127.0.0.1:{p_pose}", "--commands", f"udp://127.0.0.1:{p_cmd}", "--log", str(log),
                             "--timeout", "5"], stderr=subprocess.PIPE, text=True, env=env, cwd=work)
    proc.stderr.readline()  # the ready line
    t0 = time.perf_counter()
    end = simulate(bundle, f"udp://127.0.0.1:{p_pose}", f"udp://127.0.0.1:{p_cmd}", rate=rate, speedup=1.0, seed=3,
                   max_t=400.0)
    wall = time.perf_counter() - t0
    proc.terminate()
    proc.communicate(timeout=10)
    rows = [r.split(",") for r in log.read_text().splitlines()[1:]]
    lat = np.array([float(r[-1]) for r in rows if r[-1].strip()]) / 1e3  # ms
    legs = max(int(r[5]) for r in rows)
    waiting = sum("being decoded" in ",".join(r[10:-1]) for r in rows)
    return {"steps": int(len(lat)), "p50_ms": float(np.median(lat)), "p99_ms": float(np.percentile(lat, 99)),
            "max_ms": float(lat.max()), "last_leg": legs, "decode_stops": int(waiting), "flight_s": wall,
            "end": end}


def paced(args) -> int:
    tmp = scratch_dir("bench_runtime_")
    bundles = {k: v for k, v in _paced_bundles(tmp).items() if k in args.missions}
    trees = [("this", ROOT)] + ([("against", Path(args.against).resolve())] if args.against else [])
    decode = {name: _decode_times(b) for name, b in bundles.items()}
    for name, rows in decode.items():
        d = [r["decode_s"] for r in rows]
        print(f"{name}: {len(rows)} fields, decode median {np.median(d) * 1e3:.0f} ms, max {max(d) * 1e3:.0f} ms "
              f"(largest {max(r['nodes'] for r in rows):,} nodes)")
    rows = []
    print(f"{'mission':<12} {'rate':>5} {'tree':<8} {'steps':>6} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
          f"{'last leg':>8} {'decode stops':>12}")
    for name, bundle in bundles.items():
        for rate in args.rates:
            for label, tree in trees:  # alternating, so both trees see the same machine load
                r = {"mission": name, "rate_hz": rate, "tree": label, **_fly(bundle, rate, tree, tmp)}
                rows.append(r)
                print(f"{name:<12} {rate:>5g} {label:<8} {r['steps']:>6} {r['p50_ms']:>7.2f} {r['p99_ms']:>7.2f} "
                      f"{r['max_ms']:>7.2f} {r['last_leg']:>8} {r['decode_stops']:>12}", flush=True)
    save_result("bench_runtime_paced", {"rows": rows, "decode": decode,
                                        "against": str(trees[1][1]) if args.against else None,
                                        "against_commit": commit(trees[1][1]) if args.against else None},
                path=args.json, depends_on_scheme=False)
    return 0


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--paced", action="store_true", help="real-time flights at --rates (see the module docstring)")
    p.add_argument("--rates", type=float, nargs="+", default=[3.0, 20.0, 50.0])
    p.add_argument("--against", metavar="TREE", help="another commit's source tree for --paced")
    p.add_argument("--missions", nargs="+", choices=["wall_course", "slalom"], default=["wall_course", "slalom"],
                   help="the missions flown by --paced")
    p.add_argument("--json", default=None, help="where --paced writes (default results/bench_runtime_paced.json)")
    args = p.parse_args(argv)
    if args.paced:
        return paced(args)
    return unpaced()


def unpaced() -> int:
    from srhc_pde.montecarlo.missionsim import simulate_mission
    from srhc_pde.core.controller import SwitchingController
    from srhc_pde.missions.mission import load_mission

    tmp = scratch_dir("bench_runtime_")
    bundle = tmp / "wall_course.npz"
    subprocess.run([sys.executable, "-m", "srhc_pde.cli", "export", str(ROOT / "meshes" / "wall_course.toml"), "-o",
                    str(bundle)], check=True, capture_output=True)
    mission = load_mission(ROOT / "meshes" / "wall_course.toml")
    ctrl = SwitchingController.from_mission(mission)
    runs = simulate_mission(ctrl, ctrl.legs, mission.model, mission.start, 20, record=20, seed=5).trajectories
    p_pose, p_cmd = free_udp_port(), free_udp_port()
    rx = udp_receiver(p_cmd, 2.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    log = tmp / "run.csv"
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                             f"udp://127.0.0.1:{p_pose}", "--commands", f"udp://127.0.0.1:{p_cmd}", "--log", str(log),
                             "--timeout", "5"], stderr=subprocess.PIPE, text=True)
    proc.stderr.readline()  # the ready line
    startup = time.perf_counter() - t0
    sent = 0
    t_offset = 0.0
    for run in runs:
        ok = np.isfinite(run["x"])
        for t, x, y, th in zip(run["t"][ok], run["x"][ok], run["y"][ok], run["theta"][ok]):
            tx.sendto(f"{t + t_offset:.4f},{x:.3f},{y:.3f},{th:.5f}".encode(), ("127.0.0.1", p_pose))
            rx.recvfrom(256)
            sent += 1
        t_offset += float(run["t"][ok][-1]) + 1.0
        # a new run starts from the start pose: that is a jump (one Stop), then control resumes
    hwm_kb = next(int(line.split()[1]) for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines()
                  if line.startswith("VmHWM"))
    proc.terminate()
    proc.communicate(timeout=10)
    lat = []
    for row in log.read_text().splitlines()[1:]:
        f = row.rsplit(",", 1)
        if f[-1].strip():
            lat.append(float(f[-1]))
    lat = np.array(lat)
    res = {"poses": sent,
           "latency_median_us": float(np.median(lat)), "latency_p99_us": float(np.percentile(lat, 99)),
           "latency_max_us": float(lat.max()), "startup_s": startup, "peak_rss_mb": hwm_kb / 1024,
           "bundle_mb": bundle.stat().st_size / 1e6}
    print(f"srhc-robot over loopback UDP, {sent} poses of {len(runs)} simulated wall-course runs:")
    print(f"  latency (datagram received -> command written): median {res['latency_median_us']:.1f} µs, "
          f"p99 {res['latency_p99_us']:.1f} µs, max {res['latency_max_us']:.0f} µs")
    print(f"  start-up {res['startup_s']:.2f} s, peak resident memory {res['peak_rss_mb']:.1f} MB, "
          f"bundle {res['bundle_mb']:.1f} MB")
    save_result("bench_runtime", res, depends_on_scheme=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
