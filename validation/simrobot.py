"""A simulated robot for loopback tests and benchmarks: the project's simulator on the other end of the wire.

A test and benchmark helper, not part of what a robot installs; it needs only numpy and the
numpy-only parts of srhc_pde, so it also runs in the robot's numpy-only venv (CI's loopback check).

Sends its pose as ``t,x,y,theta`` datagrams at ``rate`` Hz of simulated time (``speedup`` times
faster in wall time), receives ``t,name,left,right`` command datagrams and applies the latest
command's achieved rate and speed (from the bundle's robot profile) to the stochastic Dubins
car with the bundle's noise (:func:`srhc_pde.montecarlo.simulate_open_loop`). A command
older than its run time (``run_ms`` of simulated time) lapses to Stop, as on the robot.

    python validation/simrobot.py --bundle B --send udp://127.0.0.1:9000 --listen udp://127.0.0.1:9001

:func:`loopback` (``python validation/simrobot.py --loopback --bundle B``) runs ``srhc-robot``
from the same interpreter against this simulated robot and checks that the mission completes:
the end-to-end test of the runtime, also what CI runs in the robot's numpy-only venv.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["main", "free_udp_port", "udp_receiver", "loopback"]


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


def loopback(bundle, workdir=None, speedup: float = 10.0, seed: int = 3, python: str = sys.executable) -> dict:
    """``srhc-robot`` (run by ``python``) against the simulated robot over loopback UDP, 3 Hz poses
    of simulated time ``speedup`` times faster in wall time.

    Returns ``{"returncode", "stderr", "end" (the robot's final state), "goal" (the final goal
    centre and radius), "log" (the runtime's CSV log lines), "complete"}``; ``complete`` says the
    runtime reported the mission complete with the robot in the final goal disc (within one
    pose period of motion).
    """
    from srhc_pde.bundle import load_bundle

    work = Path(workdir or tempfile.mkdtemp())
    p_pose, p_cmd = free_udp_port(), free_udp_port()
    log, result = work / "run.csv", work / "sim.json"
    robot = subprocess.Popen([python, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                              f"udp://127.0.0.1:{p_pose}", "--commands", f"udp://127.0.0.1:{p_cmd}", "--log", str(log),
                              "--max-wall", "60"], stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    subprocess.run([python, __file__, "--bundle", str(bundle), "--send", f"udp://127.0.0.1:{p_pose}", "--listen",
                    f"udp://127.0.0.1:{p_cmd}", "--speedup", str(speedup), "--seed", str(seed), "--result",
                    str(result)], capture_output=True, text=True, timeout=120)
    err = robot.communicate(timeout=60)[1]
    end = json.loads(result.read_text()) if result.is_file() else None
    b = load_bundle(bundle)
    last = b.legs[-1]
    gx, gy = last.goal_world()
    radius = last.domain.goal.radius
    step = max(b.profile.speeds) / 3.0  # one pose period of motion
    inside = end is not None and math.hypot(end["x"] - gx, end["y"] - gy) <= radius + step
    return {"returncode": robot.returncode, "stderr": err, "end": end, "goal": [gx, gy, radius],
            "log": log.read_text().splitlines() if log.is_file() else [],
            "complete": robot.returncode == 0 and "mission complete" in err and inside}


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if "--loopback" in argv:
        p = argparse.ArgumentParser(description="srhc-robot against the simulated robot over loopback")
        p.add_argument("--loopback", action="store_true")
        p.add_argument("--bundle", required=True)
        p.add_argument("--seed", type=int, default=3)
        args = p.parse_args(argv)
        r = loopback(args.bundle, seed=args.seed)
        print(f"srhc-robot loopback: returncode {r['returncode']}, end {r['end']}, final goal {r['goal']}, "
              f"{len(r['log'])} log lines: {'mission complete' if r['complete'] else 'FAILED'}")
        if not r["complete"]:
            print(r["stderr"], file=sys.stderr)
        return 0 if r["complete"] else 1
    from srhc_robot.transports import udp_address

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

    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    inp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    inp.bind(udp_address(args.listen))
    inp.setblocking(False)
    rng = np.random.default_rng(args.seed)
    q = np.array([b.start], float)
    t, dt, period = 0.0, 0.01, 1.0 / args.rate
    cmd_name, cmd_t = "Stop", -1e9
    names = {c.name: c for c in prof.commands}
    stops_after_go = 0
    started = False
    while t < args.max_t:
        out.sendto(f"{t:.4f},{q[0, 0]:.4f},{q[0, 1]:.4f},{q[0, 2]:.6f}".encode(), udp_address(args.send))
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
