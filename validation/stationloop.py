"""The ground station end to end over loopback: ``srhc-pde station``, ``srhc-robot --station`` and the
simulated robot in separate processes, and an obstacle datagram sent mid-run.

A 1200 x 600 mm room with a box; the mission planned and exported by ``srhc-pde plan`` and
``export`` (4 mm grid, 16 headings: seconds a field); the link signed with a key. While the
robot is on an early leg a datagram adds an 80 x 120 mm obstacle across a later leg (after a
malformed one, which must be ignored). Passes when the robot completes the mission at the goal,
its path never enters the obstacle, it flew the plans the station sent, and nothing was refused.

    python -m validation.stationloop                                  # this interpreter for everything
    robot/bin/python validation/stationloop.py --srhc-pde full/bin/srhc-pde   # CI: the robot numpy-only

Only numpy and the numpy-only parts of srhc_pde are imported here, so it runs in the robot's venv.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a file (the robot's venv has the package, not this checkout)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from validation.simrobot import free_udp_port, simulate  # noqa: E402

__all__ = ["run", "main", "ARENA", "BOX"]

ARENA = ('name = "room"\n[boundary]\npolygon = [[0, 0], [1200, 0], [1200, 600], [0, 600]]\n'
         'holes = [[[500, 0], [700, 0], [700, 250], [500, 250]]]\n')
START, GOAL = ("100", "300", "0"), ("1100", "300")
#: the obstacle that appears: across the route's last third (mm)
BOX = [[860, 260], [940, 260], [940, 380], [860, 380]]
KEY = b"stationloop-key-0123456789"


def free_tcp_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _inside_box(x: float, y: float) -> bool:
    return BOX[0][0] <= x <= BOX[1][0] and BOX[0][1] <= y <= BOX[2][1]


def _wait_listening(station, err: Path, timeout_s: float = 180.0) -> None:
    """Wait until the station says it listens (it has made its first plan), or has exited."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and station.poll() is None and "listening on" not in err.read_text():
        time.sleep(0.1)


def _watch_live(port: int, seen: dict) -> None:
    """Count what the station's live view sends (``seen``: topic → messages; ``events``: kinds)."""
    from validation.foxclient import FoxgloveClient

    client = FoxgloveClient(port, wait_s=30)
    client.subscribe("/arena", "/legs", "/robot/pose", "/robot/command", "/events")
    while (m := client.receive(20.0)) is not None:
        seen[m[0]] = seen.get(m[0], 0) + 1
        if m[0] == "/events":
            seen.setdefault("events", []).append(m[2]["kind"])
    client.close()


def run(work, srhc_pde=None, robot_python: str = sys.executable, speedup: float = 10.0, seed: int = 2,
        foxglove: bool = False, horizon: str = "legs") -> dict:
    """Run it in ``work``; returns the figures and ``passed`` (see the module docstring).
    ``srhc_pde``: the command of the full install (default: this interpreter's ``-m srhc_pde.cli``).
    ``foxglove``: the station also serves the live view, and a client watches it all along
    (``live``: the topics it received and how often). ``horizon="room"``: the station flies one leg
    over the room by its best policy (``srhc-pde station --horizon room``), so the robot's bundle is
    not the station's plan and the room leg is sent at once, and again after the change."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    cli = [srhc_pde] if srhc_pde else [sys.executable, "-m", "srhc_pde.cli"]
    arena, cache, key = work / "room.toml", work / "cache", work / "key"
    arena.write_text(ARENA)
    key.write_bytes(KEY)
    res = ["--h", "4", "--n-theta", "16"]
    common = [str(arena), "--start", *START, "--goal", *GOAL]
    subprocess.run(cli + ["plan", *common, "-o", str(work / "plan"), "--runs", "10", "--cache", str(cache), *res],
                   check=True, capture_output=True)
    bundle = work / "b.npz"
    subprocess.run(cli + ["export", str(work / "plan" / "mission.toml"), "-o", str(bundle), "--cache", str(cache)],
                   check=True, capture_output=True)
    port, changes, ws = free_tcp_port(), free_udp_port(), free_tcp_port()
    station_err = open(work / "station.err", "w")
    station = subprocess.Popen(cli + ["station", *common, "--listen", f"tcp://127.0.0.1:{port}", "--changes",
                                      f"udp://127.0.0.1:{changes}", "--key", str(key), "-o", str(work / "log"),
                                      "--cache", str(cache), "--max-wall", "150", "--horizon", horizon, *res]
                               + (["--foxglove", str(ws)] if foxglove else []),
                               stdout=subprocess.PIPE, stderr=station_err, text=True)
    live: dict = {}
    if foxglove:
        threading.Thread(target=_watch_live, args=(ws, live), daemon=True).start()
    _wait_listening(station, work / "station.err")  # it plans first (a room's policy iteration: seconds)
    p_pose, p_cmd = free_udp_port(), free_udp_port()
    robot = subprocess.Popen([robot_python, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                              f"udp://127.0.0.1:{p_pose}", "--commands", f"udp://127.0.0.1:{p_cmd}", "--station",
                              f"tcp://127.0.0.1:{port}", "--key", str(key), "--max-wall", "120"],
                             stderr=subprocess.PIPE, text=True)
    time.sleep(1.5)
    sent_at = []

    def obstacle():
        time.sleep(2.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"{not json", ("127.0.0.1", changes))
            sent_at.append(time.time())
            s.sendto(json.dumps({"add": {"box": BOX}}).encode(), ("127.0.0.1", changes))

    threading.Thread(target=obstacle, daemon=True).start()
    track = []
    end = simulate(bundle, f"udp://127.0.0.1:{p_pose}", f"udp://127.0.0.1:{p_cmd}", speedup=speedup, seed=seed,
                   max_t=600, patience=200 if horizon == "legs" else 1000, track=track)  # a room's re-plan: ~7 s
    robot_err = robot.communicate(timeout=60)[1]
    station.terminate()
    out = station.communicate(timeout=60)[0]
    station_err.close()
    err = (work / "station.err").read_text()
    log_file = work / "log" / "station.jsonl"
    log = [json.loads(line) for line in log_file.read_text().splitlines()] if log_file.is_file() else []
    kinds = [e["kind"] for e in log]
    got = re.search(r"station link: .*?(\d+) plans", robot_err)
    plans = [e for e in log if e["kind"] == "plan"]
    flown = [e for e in log if e["kind"] == "event" and "flying plan" in str(e.get("what"))]
    entered = sum(_inside_box(x, y) for _, x, y, _ in track)
    doc = {"complete": "mission complete" in robot_err, "end": end, "poses_in_obstacle": entered,
           "plans_sent": len(plans), "plans_received": int(got.group(1)) if got else None, "plans_flown": len(flown),
           "hello_matches_plan": any(e["kind"] == "hello" and e["matches_plan"] for e in log),
           "changes": kinds.count("change"), "malformed_changes": kinds.count("malformed_change"),
           "refused": kinds.count("refused") + kinds.count("refused_message"),
           "station_logged_its_end": "end" in kinds,  # terminated (SIGTERM), it still closes its log
           # from the obstacle datagram to the station's log of the robot flying the first plan after it
           "change_to_first_new_leg_s": next((e["t"] - sent_at[0] for e in flown if sent_at and e["t"] > sent_at[0]),
                                             None),
           "robot_stderr": robot_err, "station_stdout": out, "station_stderr": err, "live": dict(live)}
    doc["passed"] = bool(doc["complete"] and entered == 0 and doc["plans_sent"] >= 1
                         and doc["plans_received"] == doc["plans_sent"] and doc["plans_flown"] >= 1
                         and doc["hello_matches_plan"] == (horizon == "legs") and doc["changes"] == 1 and doc["malformed_changes"] == 1
                         and doc["refused"] == 0 and abs(end["x"] - 1100) < 30 and abs(end["y"] - 300) < 30)
    return doc


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--srhc-pde", default=None, help="the full install's srhc-pde (default: this interpreter's)")
    p.add_argument("--horizon", default="legs", choices=["legs", "room"], help="the station's horizon")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="stationloop-") as tmp:
        doc = run(tmp, args.srhc_pde, horizon=args.horizon)
    print(f"station loopback: {'passed' if doc['passed'] else 'FAILED'}; complete {doc['complete']}, "
          f"{doc['plans_sent']} plans sent, {doc['plans_received']} received, {doc['plans_flown']} flown, "
          f"{doc['poses_in_obstacle']} poses in the obstacle, change to first new leg "
          f"{doc['change_to_first_new_leg_s']} s")
    if not doc["passed"]:
        print(doc["robot_stderr"], doc["station_stderr"], sep="\n", file=sys.stderr)
    return 0 if doc["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
