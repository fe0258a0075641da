"""Benchmark ``SwitchingController.step`` in-process on the wall-course mission.

Replays the poses of simulated runs (3 Hz samples) through the controller and times each call
with ``time.perf_counter_ns``. Prints median, 99th percentile and max, and writes
``validation/results/bench_controller.json``.

    python -m validation.bench_controller [--poses 20000]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


from validation.common import ROOT, save_result


def main(argv=None) -> int:
    from srhc_pde.montecarlo.missionsim import simulate_mission
    from srhc_pde.core.controller import SwitchingController
    from srhc_pde.missions.mission import load_mission

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mission", default=str(ROOT / "meshes" / "wall_course.toml"))
    p.add_argument("--poses", type=int, default=20000)
    p.add_argument("--json", default=str(ROOT / "validation" / "results" / "bench_controller.json"))
    args = p.parse_args(argv)
    mission = load_mission(args.mission)
    ctrl = SwitchingController.from_mission(mission)
    runs = simulate_mission(ctrl, ctrl.legs, mission.model, mission.start, 200, record=200, seed=3).trajectories
    poses = []
    for r in runs:
        ok = np.isfinite(r["x"])
        poses.append(np.column_stack([r["t"][ok], r["x"][ok], r["y"][ok], r["theta"][ok]]))
    times = []
    while sum(len(t) for t in times) < args.poses:
        for run in poses:
            ctrl.reset()
            lat = np.empty(len(run))
            for i, (t, x, y, th) in enumerate(run.tolist()):
                t0 = time.perf_counter_ns()
                ctrl.step(x, y, th, t)
                lat[i] = time.perf_counter_ns() - t0
            times.append(lat)
    lat_us = np.concatenate(times)[: args.poses] / 1e3
    res = {"poses": int(len(lat_us)), "median_us": float(np.median(lat_us)), "p99_us": float(np.percentile(lat_us, 99)),
           "max_us": float(lat_us.max())}
    print(f"SwitchingController.step over {res['poses']} poses of simulated wall-course runs:")
    print(f"  median {res['median_us']:.1f} µs   p99 {res['p99_us']:.1f} µs   max {res['max_us']:.1f} µs")
    save_result("bench_controller", res, path=args.json, depends_on_scheme=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
