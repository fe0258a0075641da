"""A simulated robot for loopback tests and benchmarks: the project's simulator on the other end of the wire.

A test and benchmark helper, not part of what a robot installs; it needs only numpy and the
numpy-only parts of srhc_pde, so it also runs in the robot's numpy-only venv (CI's loopback check).

Sends its pose as ``t,x,y,theta`` datagrams at ``rate`` Hz of simulated time (``speedup`` times
faster in wall time), receives ``t,name,left,right`` command datagrams and applies the latest
command's achieved rate and speed (from the bundle's robot profile) to the stochastic Dubins
car with the bundle's noise (:func:`srhc_pde.montecarlo.paths.simulate_open_loop`). A command
older than its run time (``run_ms`` of simulated time) lapses to Stop, as on the robot.

    python -m validation.simrobot --bundle B --send udp://127.0.0.1:9000 --listen udp://127.0.0.1:9001

:func:`loopback` (``python -m validation.simrobot --loopback --bundle B``) runs ``srhc-robot``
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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["main", "Faults", "simulate", "free_udp_port", "udp_receiver", "loopback"]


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
    from srhc_pde.core.bundle import load_bundle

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


@dataclass(frozen=True)
class Faults:
    """What the wire does to the simulated robot's pose datagrams (probabilities per datagram;
    times are simulated seconds)."""

    loss: float = 0.0  #: dropped
    duplicate: float = 0.0  #: sent twice
    reorder: float = 0.0  #: held back and sent after the next one
    burst_at: float | None = None  #: before this pose, ``burst`` extra datagrams at once
    burst: int = 0  #: slightly older copies of the pose, every tenth one garbage
    sink_outage: tuple[float, float] | None = None  #: the command socket is closed in this interval
    clock_jumps: tuple[tuple[float, float], ...] = ()  #: (from time, seconds added to the stamps)


def simulate(bundle, send, listen, rate=3.0, speedup=1.0, seed=0, max_t=300.0, run_ms=500, faults=Faults(),
             finished=None, patience: int = 3, track=None) -> dict:
    """Fly the simulated robot against a runtime: poses to ``send``, commands from ``listen``.

    Ends after ``max_t`` simulated seconds, when ``finished()`` says so, or when the runtime
    answered ``patience`` consecutive delivered poses with Stop or not at all (outside a sink
    outage). ``track``, a list, receives ``(t, x, y, theta)`` of every pose. Returns the final
    state and what was sent and received.
    """
    from srhc_robot.transports import udp_address

    from srhc_pde.core.bundle import load_bundle
    from srhc_pde.montecarlo.paths import simulate_open_loop

    b = bundle if hasattr(bundle, "legs") else load_bundle(bundle)
    prof = b.profile
    dest = udp_address(send)

    def bind():
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(udp_address(listen))
        sock.setblocking(False)
        return sock

    out, inp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), bind()
    rng, fault_rng = np.random.default_rng(seed), np.random.default_rng(seed + 1)
    q = np.array([b.start], float)
    t, dt, period = 0.0, 0.01, 1.0 / rate
    cmd_name, cmd_t = "Stop", -1e9
    names = {c.name: c for c in prof.commands}
    unanswered, started, held = 0, False, None
    stats = {"poses": 0, "dropped": 0, "duplicated": 0, "reordered": 0, "burst": 0, "commands": 0}
    while t < max_t and not (finished is not None and finished()):
        outage = faults.sink_outage is not None and faults.sink_outage[0] <= t < faults.sink_outage[1]
        if outage and inp is not None:
            inp.close()
            inp = None
        elif not outage and inp is None:
            inp = bind()
        stamp = t + sum(d for at, d in faults.clock_jumps if t >= at)
        if track is not None:
            track.append((t, float(q[0, 0]), float(q[0, 1]), float(q[0, 2])))
        line = f"{stamp:.6f},{q[0, 0]:.4f},{q[0, 1]:.4f},{q[0, 2]:.6f}".encode()
        if faults.burst_at is not None and faults.burst_at <= t < faults.burst_at + period:
            for i in range(faults.burst):
                out.sendto(b"burst" if i % 10 == 9 else
                           f"{stamp - (faults.burst - i) * 1e-6:.6f},{q[0, 0]:.4f},{q[0, 1]:.4f},{q[0, 2]:.6f}".encode(),
                           dest)
            stats["burst"] += faults.burst
        delivered = True
        if fault_rng.random() < faults.loss:
            stats["dropped"] += 1
            delivered = False
        elif held is None and fault_rng.random() < faults.reorder:
            held, delivered = line, False
            stats["reordered"] += 1
        else:
            out.sendto(line, dest)
            stats["poses"] += 1
            if fault_rng.random() < faults.duplicate:
                out.sendto(line, dest)
                stats["duplicated"] += 1
        if held is not None and delivered:
            out.sendto(held, dest)
            held = None
        answered = False
        wall_next = time.monotonic() + period / speedup
        while time.monotonic() < wall_next:  # the command answering this pose, until the period ends
            try:
                data = inp.recv(256) if inp is not None else None
            except (BlockingIOError, ConnectionRefusedError):
                data = None
            if data is None:
                time.sleep(0.0005)
                continue
            fields = data.decode(errors="replace").strip().split(",")
            if len(fields) == 4:
                stats["commands"] += 1
                cmd_name, cmd_t = fields[1], t
                answered = answered or cmd_name in names
        c = names.get(cmd_name) if t - cmd_t <= run_ms / 1000 else None
        if c is not None:
            started = True
            q = simulate_open_loop(q, c.rate, c.speed, b.model, period, rng, dt=dt)[1][:, -1]
        if delivered and not outage and started:
            unanswered = 0 if answered else unanswered + 1
            if unanswered >= patience:
                break
        t += period
        time.sleep(max(0.0, wall_next - time.monotonic()))
    if inp is not None:
        inp.close()
    out.close()
    return {"t": t, "x": float(q[0, 0]), "y": float(q[0, 1]), "theta": float(q[0, 2])} | stats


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
    result = simulate(args.bundle, args.send, args.listen, args.rate, args.speedup, args.seed, args.max_t,
                      args.run_ms)
    if args.result:
        with open(args.result, "w") as fh:
            json.dump(result, fh)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
