"""Benchmark the robot runtime over loopback UDP with the demo bundle.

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
import tempfile
import time
from pathlib import Path

import numpy as np


from validation.common import ROOT, save_result
from validation.simrobot import free_udp_port, udp_receiver


def main() -> int:
    from srhc_pde.montecarlo.missionsim import simulate_mission
    from srhc_pde.core.controller import SwitchingController
    from srhc_pde.missions.mission import load_mission

    tmp = Path(tempfile.mkdtemp())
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
