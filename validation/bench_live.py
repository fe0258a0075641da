"""Benchmark the live view (issue 30): the delay from a pose line to its message on the Foxglove
WebSocket, and the viewer's resident memory.

``srhc-pde watch --pose udp://… --bundle B --port P`` runs in its own process on the wall-course
bundle (default resolution); this process sends pose datagrams at each rate, and a Foxglove
WebSocket client (subscribed to ``/robot/pose``) stamps each pose message when it arrives. The
delay is arrival minus send on this process's clock: it includes the UDP hop, the controller
step the viewer makes for the pose, and the encoding and the socket. The viewer's peak resident
memory (VmHWM) is read from /proc at the end of each rate's run, beside that of a process that
loads the same bundle, its controller and its fields without the Foxglove SDK. Writes
``validation/results/bench_live.json``.

    python -m validation.bench_live [--rates 3 50] [--poses 300]
"""

from __future__ import annotations

import argparse
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from validation.common import RESULTS, machine, stamp, write_json


def _free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _vm(pid: int, key: str = "VmHWM") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return float(line.split()[1]) / 1024.0
    return float("nan")


def _bundle(folder: Path) -> Path:
    from srhc_pde.cli import main as pde_main
    from srhc_pde.missions.mission import relocated_mission_text

    (folder / "wc.toml").write_text(relocated_mission_text("wall_course"))
    out = folder / "wc.npz"
    if pde_main(["export", str(folder / "wc.toml"), "-o", str(out)]) != 0:
        raise SystemExit("export failed")
    return out


def run_rate(bundle: Path, rate_hz: float, n: int) -> dict:
    from srhc_pde.core.bundle import load_bundle
    from validation.foxclient import FoxgloveClient

    x0, y0, th0 = load_bundle(bundle).start
    udp, ws_port = _free_port(socket.SOCK_DGRAM), _free_port()
    viewer = subprocess.Popen([sys.executable, "-m", "srhc_pde.cli", "watch", "--pose", f"udp://127.0.0.1:{udp}",
                               "--bundle", str(bundle), "--port", str(ws_port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        client = FoxgloveClient(ws_port, wait_s=60)
        client.subscribe("/robot/pose")
        time.sleep(0.5)
        sent, got = {}, {}

        def receive():
            while len(got) < n:
                m = client.receive(3.0)
                if m is None:
                    return
                k = round(m[2].pose.position.y * 1e3 - y0)  # the pose's index, in mm of y
                got.setdefault(k, m[3])

        rx = threading.Thread(target=receive)
        rx.start()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        period = 1.0 / rate_hz
        t_next = time.perf_counter()
        for k in range(n):
            # a slow drift sideways: the pose index k rides in y (1 mm a pose), heading unchanged
            line = f"{k * period:.6f},{x0 + 0.2 * k:.3f},{y0 + k:.3f},{th0:.5f}"
            sent[k] = time.perf_counter()
            tx.sendto(line.encode("ascii"), ("127.0.0.1", udp))
            t_next += period
            time.sleep(max(0.0, t_next - time.perf_counter()))
        rx.join()
        client.close()
        rss = _vm(viewer.pid)
        delays = np.array([(got[k] - sent[k]) * 1e3 for k in sent if k in got])
    finally:
        viewer.terminate()
        viewer.wait(10)
    return {"rate_hz": rate_hz, "poses": n, "received": int(len(delays)),
            "p50_ms": float(np.percentile(delays, 50)), "p99_ms": float(np.percentile(delays, 99)),
            "max_ms": float(delays.max()), "viewer_peak_rss_mb": rss}


def _baseline(bundle: Path) -> float:
    """Peak RSS (MB, VmHWM: ru_maxrss of a child carries its parent's) of a process that loads the
    bundle, steps its controller once and decodes every leg's field, as the viewer does, without
    the Foxglove SDK."""
    code = ("import sys; from srhc_pde.core.bundle import load_bundle; b = load_bundle(sys.argv[1]); "
            "c = b.controller(); c.step(*b.start, 0.0); [leg.field for leg in b.legs]; "
            "print([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1])")
    out = subprocess.run([sys.executable, "-c", code, str(bundle)], capture_output=True, text=True, check=True)
    return float(out.stdout.split()[-1]) / 1024.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", nargs="+", type=float, default=[3.0, 50.0])
    p.add_argument("--poses", type=int, default=300)
    p.add_argument("--json", default=str(RESULTS / "bench_live.json"))
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        bundle = _bundle(Path(tmp))
        base = _baseline(bundle)
        rows = [run_rate(bundle, r, args.poses) for r in args.rates]
    print(f"{'rate Hz':>7} {'poses':>6} {'received':>8} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'viewer MB':>9}")
    for r in rows:
        print(f"{r['rate_hz']:>7g} {r['poses']:>6d} {r['received']:>8d} {r['p50_ms']:>7.2f} {r['p99_ms']:>7.2f} "
              f"{r['max_ms']:>7.2f} {r['viewer_peak_rss_mb']:>9.0f}")
    print(f"the same bundle, controller and fields without the viewer: {base:.0f} MB; {machine()}")
    write_json(args.json, stamp("bench_live", {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "rows": rows,
                                              "controller_only_peak_rss_mb": base,
                                              "median_p50_ms": statistics.median(r["p50_ms"] for r in rows)},
                                depends_on_scheme=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
