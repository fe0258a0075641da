"""Re-plan latency over the ground station link (issue 27): from an arena-change datagram to the
robot's first command on a new leg, encoding and transfer included.

Separate processes over loopback, as ``validation/stationloop.py`` runs them: ``srhc-pde station``
(default resolution unless ``--h``/``--n-theta`` say otherwise), ``srhc-robot --station`` and the
simulated robot in real time (a pose every 1/3 s). Two scenarios, each trial a fresh station and robot:

- *blocked* (``--trials``): when the robot is 40 % of the way along leg 1, a datagram adds an
  80 x 120 mm box across that leg 110 mm ahead of it: the station Stops it and re-plans from its
  pose (new leg shapes to solve), sends the new legs (records and placements), and the robot
  flies them. The trials share the station's field cache in pairs: the first of a pair starts
  from the plan's fields only (cold), the second flies the same scenario again (warm: its shapes
  may be solved already, but the robot does not hold them, so their records are still sent).
- *passing* (``--passing-trials``): someone steps into the route and out again. As soon as the robot
  flies, a datagram adds the stationloop's box across a later leg; the station re-plans the rest
  and sends it (new shapes) while the robot flies on. When the robot has acknowledged that plan, a
  second datagram removes the box: the rest is re-planned again, now with shapes the robot holds
  (its bundle's), so the message carries placement-only records. The passing trials share one
  field cache, so that after the first the detour's fields load rather than solve and the removal
  comes while the robot is still on leg 1 (a removal after the robot passed waypoint 1 re-plans
  from a detour waypoint, with new shapes: such a trial is listed but not counted as placement-only). The robot flies on its valid leg
  and switches to the new rest at the waypoint, so the figure is the datagram → the robot holding
  that plan (its acknowledgement, as the station logs it), not a first command.

Each trial says how many fields its station solved. The figures, per trial (wall clock of one machine):

- ``replan_s``: the datagram sent → the station's plan message sent (route, domains, solves,
  encoding the records);
- ``link_s``: that message sent → the robot flying it (transfer, checksums, decode; the robot's
  own clock at the swap, which its report carries: the station may read the report later); for
  *passing*, → the station receiving the robot's acknowledgement;
- ``latency_s``: the datagram sent → the robot flying a new leg (the sum; the robot's first command
  of it follows in the same control step); for *passing*, → the robot holding the new plan;
- ``whole_replan_s``: the datagram sent → the station sending the whole re-plan (later than the
  first message when that carried only the first new leg, ``partial``).

    python -m validation.bench_link                    # 4 blocked and 2 passing trials, default resolution
    python -m validation.bench_link --h 4 --n-theta 16 --trials 2 --passing-trials 1   # a quick look

Writes ``validation/results/bench_link.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from validation.common import commit, save_result
from validation.simrobot import free_udp_port, simulate
from validation.stationloop import ARENA, BOX, GOAL, KEY, START, free_tcp_port

BOX_MM = (80.0, 120.0)
AHEAD_MM = 110.0


def _send(port: int, change: dict) -> float:
    """Send one arena-change datagram; the wall time it was sent."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        t = time.time()
        s.sendto(json.dumps(change).encode(), ("127.0.0.1", port))
    return t


def trial(work: Path, cache: Path, bundle: Path, res: list, seed: int, scenario: str = "blocked") -> dict:
    """One station, robot and simulated robot in ``scenario`` (``blocked`` or ``passing``, see the
    module docstring)."""
    from srhc_pde.core.bundle import load_bundle

    cli = [sys.executable, "-m", "srhc_pde.cli"]
    legs = load_bundle(bundle).controller().legs
    a, b = np.array(legs[0].goal_world()), np.array(legs[1].goal_world())
    port, changes = free_tcp_port(), free_udp_port()
    log_dir = Path(tempfile.mkdtemp(prefix="log", dir=work))
    station = subprocess.Popen(cli + ["station", str(work / "room.toml"), "--start", *START, "--goal", *GOAL,
                                      "--listen", f"tcp://127.0.0.1:{port}", "--changes", f"udp://127.0.0.1:{changes}",
                                      "--key", str(work / "key"), "-o", str(log_dir), "--cache", str(cache),
                                      "--max-wall", "150", *res], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    p_pose, p_cmd = free_udp_port(), free_udp_port()
    robot = subprocess.Popen([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                              f"udp://127.0.0.1:{p_pose}", "--commands", f"udp://127.0.0.1:{p_cmd}", "--station",
                              f"tcp://127.0.0.1:{port}", "--key", str(work / "key"), "--max-wall", "140"],
                             stderr=subprocess.PIPE, text=True)
    track, sent = [], {}
    log_file = log_dir / "station.jsonl"

    def records():
        return [json.loads(line) for line in log_file.read_text().splitlines()] if log_file.is_file() else []

    def acked(after: float):
        """The first plan the station sent after ``after`` and the robot's acknowledgement of it."""
        log = [e for e in records() if e["t"] > after]
        plan = next((e for e in log if e["kind"] == "plan"), None)
        ack = plan and next((e for e in log if e["kind"] == "ack" and e["ack"] == plan["seq"]), None)
        return plan, ack

    def watch():
        """blocked: send the box when the robot is 40 % along leg 1. passing: add the box as soon
        as the robot flies, and remove it when the robot holds the re-plan."""
        while "t" not in sent:
            if track and scenario == "passing":
                if "add" not in sent:
                    sent["add"] = _send(changes, {"add": {"box": BOX}})
                elif acked(sent["add"])[1] is not None:
                    sent["t"] = _send(changes, {"remove": ["box"]})
            elif track:
                p = np.array(track[-1][1:3])
                if float(np.dot(p - a, b - a) / np.dot(b - a, b - a)) >= 0.4:
                    d = (b - a) / np.linalg.norm(b - a)
                    c = p + AHEAD_MM * d
                    n = np.array([-d[1], d[0]])
                    w, h = BOX_MM[0] / 2, BOX_MM[1] / 2
                    box = [list(map(float, c + sx * w * d + sy * h * n)) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
                    sent["t"] = _send(changes, {"add": {"box": box}})
            time.sleep(0.01)

    def finished():
        """blocked: the robot flies a new plan, and the station has sent the whole re-plan (not only its
        first new leg), 2 s ago. passing: the robot acknowledged the plan after the removal 2 s ago. Or
        60 s passed since the (last) datagram."""
        if "t" not in sent:
            return time.time() > sent.get("add", math.inf) + 60
        if time.time() > sent["t"] + 60:
            return True
        if scenario == "passing":
            ack = acked(sent["t"])[1]
            return ack is not None and time.time() > ack["t"] + 2.0
        log = [e for e in records() if e["t"] > sent["t"]]
        flying = [e for e in log if e["kind"] == "event" and "flying plan" in str(e.get("what"))]
        whole = [e for e in log if e["kind"] == "plan" and not e.get("partial")]
        return bool(flying and whole) and time.time() > max(flying[0]["t"], whole[0]["t"]) + 2.0

    time.sleep(3.0)  # the station plans (its fields from the cache) and listens
    threading.Thread(target=watch, daemon=True).start()
    simulate(bundle, f"udp://127.0.0.1:{p_pose}", f"udp://127.0.0.1:{p_cmd}", speedup=1.0, seed=seed, max_t=300,
             patience=10_000, track=track, finished=finished)
    for proc in (robot, station):  # SIGTERM: each ends as after Ctrl-C (the station logs its counts)
        proc.terminate()
        proc.communicate(timeout=60)
    log = records()
    t0 = sent.get("t")
    plans = [e for e in log if e["kind"] == "plan" and t0 is not None and e["t"] > t0]
    end = next((e for e in log if e["kind"] == "end"), {})
    row = {"scenario": scenario, "seed": seed, "box_sent": t0 is not None, "plans_after": len(plans),
           "first_plan": {k: plans[0].get(k) for k in ("generation", "switch", "partial", "records", "bytes")} if plans else None,
           "solved": end.get("replanner", {}).get("solved"), "reused": end.get("replanner", {}).get("reused")}
    if scenario == "passing":
        if "add" in sent:
            plan, ack = acked(sent["add"])
            row["add"] = {"records": plan and plan["records"], "latency_s": ack and ack["t"] - sent["add"]}
        plan, ack = acked(t0) if t0 is not None else (None, None)
        if ack is not None:
            row.update(replan_s=plan["t"] - t0, link_s=ack["t"] - plan["t"], latency_s=ack["t"] - t0)
        return row
    flying = [{**e, "t": e.get("robot_wall") or e["t"]} for e in log  # when the robot swapped (one machine's clock)
              if e["kind"] == "event" and "flying plan" in str(e.get("what")) and t0 is not None and e["t"] > t0]
    if plans and flying:
        row.update(replan_s=plans[0]["t"] - t0, link_s=flying[0]["t"] - plans[0]["t"], latency_s=flying[0]["t"] - t0)
    whole = [e for e in plans if not e.get("partial")]
    if whole:
        row["whole_replan_s"] = whole[0]["t"] - t0  # the datagram → the whole re-plan sent
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=4, help="blocked trials (in cold/warm pairs)")
    p.add_argument("--passing-trials", type=int, default=2, help="passing trials")
    p.add_argument("--h", type=float, default=None)
    p.add_argument("--n-theta", type=int, default=None)
    p.add_argument("--output", default=None, help="result file (default validation/results/bench_link.json)")
    args = p.parse_args(argv)
    measured = commit()
    res = (["--h", str(args.h)] if args.h else []) + (["--n-theta", str(args.n_theta)] if args.n_theta else [])
    with tempfile.TemporaryDirectory(prefix="bench_link_") as tmp:
        work = Path(tmp)
        (work / "room.toml").write_text(ARENA)
        (work / "key").write_bytes(KEY)
        cache = work / "cache"
        cli = [sys.executable, "-m", "srhc_pde.cli"]
        common = [str(work / "room.toml"), "--start", *START, "--goal", *GOAL]
        t = time.perf_counter()
        subprocess.run(cli + ["plan", *common, "-o", str(work / "plan"), "--runs", "10", "--cache", str(cache), *res],
                       check=True, capture_output=True)
        bundle = work / "b.npz"
        subprocess.run(cli + ["export", str(work / "plan" / "mission.toml"), "-o", str(bundle), "--cache", str(cache)],
                       check=True, capture_output=True)
        print(f"planned and exported in {time.perf_counter() - t:.0f} s", flush=True)
        rows = []
        runs = [("blocked", k) for k in range(args.trials)] + [("passing", k) for k in range(args.passing_trials)]
        for scenario, k in runs:
            cold = k % 2 == 0 if scenario == "blocked" else k == 0  # the plan's fields only
            if cold:
                trial_cache = work / f"cache_{scenario}{k}"
                shutil.copytree(cache, trial_cache)
            row = trial(work, trial_cache, bundle, res, seed=k // 2 if scenario == "blocked" else k, scenario=scenario)
            row["cache"] = "cold" if cold else "warm"
            rows.append(row)
            print(f"{scenario} trial {k}: " + ", ".join(f"{key} {v:.2f}" if isinstance(v, float) else f"{key} {v}"
                                                        for key, v in row.items()), flush=True)
    ok = [r for r in rows if "latency_s" in r]
    blocked = [r for r in ok if r["scenario"] == "blocked"]

    def pct(values):
        return {"n": len(values), "p50_s": float(np.percentile(values, 50)) if values else None,
                "p95_s": float(np.percentile(values, 95)) if values else None}

    doc = {"arena": "stationloop room", "resolution": [args.h, args.n_theta], "trials": rows,
           "latency_new_leg_shape": pct([r["latency_s"] for r in blocked if r["solved"]]),
           # the station solved nothing but the robot did not hold the fields: their records were sent
           "latency_station_cache_only": pct([r["latency_s"] for r in blocked if not r["solved"]]),
           # passing: datagram → the robot holding a plan of placement-only records
           "latency_placement_only": pct([r["latency_s"] for r in ok if r["scenario"] == "passing"
                                          and r["first_plan"]["records"] == 0]),
           "link_s": pct([r["link_s"] for r in blocked]), "measured_commit": measured}
    for key in ("latency_new_leg_shape", "latency_station_cache_only", "latency_placement_only", "link_s"):
        v = doc[key]
        if v["n"]:
            print(f"{key}: n {v['n']}, p50 {v['p50_s']:.3f} s, p95 {v['p95_s']:.3f} s")
    save_result("bench_link", doc, path=args.output)
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
