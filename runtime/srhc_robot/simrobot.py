"""A simulated robot for loopback tests: the project's simulator on the other end of the wire.

Sends its pose as ``t,x,y,theta`` datagrams at ``rate`` Hz of simulated time (``speedup`` times
faster in wall time), receives ``t,name,left,right`` command datagrams and applies the latest
command's achieved rate and speed (from the bundle's robot profile) to the stochastic Dubins
car with the bundle's noise (:func:`srhc_pde.montecarlo.simulate_open_loop`). A command
older than its run time (``run_ms`` of simulated time) lapses to Stop, as on the robot.

    python -m srhc_robot.simrobot --bundle B --send udp://127.0.0.1:9000 --listen udp://127.0.0.1:9001
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import time

import numpy as np

__all__ = ["main", "free_udp_port", "udp_receiver"]


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that is free now (for loopback tests and benchmarks)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    port = s.getsockname()[1]
    s.close()
    return port


def udp_receiver(port: int, timeout: float, host: str = "127.0.0.1") -> socket.socket:
    """A UDP socket bound to ``host:port`` with a receive timeout (the command side of a loopback run)."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind((host, port))
    rx.settimeout(timeout)
    return rx


def main(argv=None) -> int:
    from srhc_pde.bundle import load_bundle
    from srhc_pde.montecarlo import simulate_open_loop

    p = argparse.ArgumentParser(description="simulated robot over UDP")
    p.add_argument("--bundle", required=True)
    p.add_argument("--send", required=True, help="udp://HOST:PORT of the runtime's pose socket")
    p.add_argument("--listen", required=True, help="udp://HOST:PORT to receive commands on")
    p.add_argument("--rate", type=float, default=3.0, help="pose rate, Hz of simulated time")
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-t", type=float, default=300.0, help="simulated seconds before giving up")
    p.add_argument("--run-ms", type=int, default=500)
    p.add_argument("--result", default=None, help="write the final state as JSON here")
    args = p.parse_args(argv)
    b = load_bundle(args.bundle)
    prof = b.profile

    def addr(url):
        host, port = url[len("udp://"):].rsplit(":", 1)
        return host, int(port)

    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    inp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    inp.bind(addr(args.listen))
    inp.setblocking(False)
    rng = np.random.default_rng(args.seed)
    q = np.array([b.start], float)
    t, dt, period = 0.0, 0.01, 1.0 / args.rate
    cmd_name, cmd_t = "Stop", -1e9
    names = {c.name: c for c in prof.commands}
    stops_after_go = 0
    started = False
    while t < args.max_t:
        out.sendto(f"{t:.4f},{q[0, 0]:.4f},{q[0, 1]:.4f},{q[0, 2]:.6f}".encode(), addr(args.send))
        wall_next = time.monotonic() + period / args.speedup
        # wait for the command answering this pose (or the period to pass)
        while time.monotonic() < wall_next:
            try:
                data, _ = inp.recvfrom(256)
            except BlockingIOError:
                time.sleep(0.0005)
                continue
            fields = data.decode().strip().split(",")
            if len(fields) == 4:
                cmd_name, cmd_t = fields[1], t
        c = names.get(cmd_name) if t - cmd_t <= args.run_ms / 1000 else None
        if c is None:
            if started:
                stops_after_go += 1
        else:
            started = True
            stops_after_go = 0
            q = simulate_open_loop(q, c.rate, c.speed, b.model, period, rng, dt=dt)[1][:, -1]
        if started and stops_after_go >= 3:
            break
        t += period
        time.sleep(max(0.0, wall_next - time.monotonic()))
    result = {"t": t, "x": float(q[0, 0]), "y": float(q[0, 1]), "theta": float(q[0, 2])}
    if args.result:
        with open(args.result, "w") as fh:
            json.dump(result, fh)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
