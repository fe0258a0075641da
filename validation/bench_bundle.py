"""Robot bundles for long missions: size per leg, robot memory and start-up for 5, 10 and 20 legs,
leg-switch time, commands against the previous bundle format, the wall course's Monte Carlo.

- The leg: a 350 x 100 mm corridor at 30 degrees (35 000 mm², its bounding box mostly outside
  it) at the default resolution, solved once; an N-leg mission chains N copies stored as N
  distinct fields (a planned mission shares none).
- Memory and start-up: ``srhc-robot`` over loopback UDP flown along the whole chain (poses at
  3 Hz of simulated time, as fast as it answers), VmRSS after start-up and VmHWM at the end.
- Leg switch: in-process controller steps along the chain at about 20 poses a second (the next
  leg's field is read ahead on a background thread); the steps that switch legs, timed.
- Commands: at 20 000 random states per wall-course field, the controller over the bundle
  against a controller over the fields as the previous format (version 1) loaded them
  (float16 ω*, g via uint16), command by command.
- The wall course at 3 Hz by Monte Carlo, controller over the bundle's fields, 1000 runs.

    python -m validation.bench_bundle
"""

from __future__ import annotations

import dataclasses
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


from validation.common import save_result, scratch_dir
from validation.simrobot import free_udp_port, udp_receiver

ANGLE = math.radians(30.0)
LENGTH, WIDTH, GOAL_AT = 350.0, 100.0, 290.0


def corridor():
    from srhc_pde.core.domain import Domain, GoalDisc
    from srhc_pde.core.geometry import Region

    c, s = math.cos(ANGLE), math.sin(ANGLE)
    local = np.array([[-30.0, -WIDTH / 2], [LENGTH - 30.0, -WIDTH / 2], [LENGTH - 30.0, WIDTH / 2], [-30.0, WIDTH / 2]])
    rot = np.column_stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]])
    return Domain("diagonal", Region(rot), GoalDisc((GOAL_AT * c, GOAL_AT * s), 20.0))


def chain(field, n):
    from srhc_pde.core.geometry import Pose
    from srhc_pde.core.legs import Leg

    step = np.array([math.cos(ANGLE), math.sin(ANGLE)]) * GOAL_AT
    return [Leg(dataclasses.replace(field), Pose(*(k * step), 0.0), f"{k}:diagonal") for k in range(n)]


def poses_along(n_legs, speed=20.0, hz=3.0):
    """World poses (t, x, y, theta) from the start to the last goal, on the chain's axis."""
    total = n_legs * GOAL_AT
    s = np.arange(0.0, total + speed / hz, speed / hz)
    return [(k / hz, si * math.cos(ANGLE), si * math.sin(ANGLE), ANGLE) for k, si in enumerate(s)]


def fly_robot(bundle: Path, n_legs: int) -> dict:
    p_pose, p_cmd = free_udp_port(), free_udp_port()
    rx = udp_receiver(p_cmd, 5.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                             f"udp://127.0.0.1:{p_pose}", "--commands", f"udp://127.0.0.1:{p_cmd}", "--timeout", "5"],
                            stderr=subprocess.PIPE, text=True)
    proc.stderr.readline()  # the ready line
    startup = time.perf_counter() - t0

    def status(key):
        return next(int(line.split()[1]) for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines()
                    if line.startswith(key)) / 1024

    rss_start = hwm = status("VmRSS")
    for t, x, y, th in poses_along(n_legs):
        tx.sendto(f"{t:.4f},{x:.3f},{y:.3f},{th:.5f}".encode(), ("127.0.0.1", p_pose))
        try:
            rx.recvfrom(256)
            hwm = status("VmHWM")  # the peak so far (the runtime exits at the final goal)
        except (socket.timeout, FileNotFoundError, StopIteration):
            break
    err = proc.communicate(timeout=20)[1]
    return {"startup_s": startup, "rss_start_mb": rss_start, "peak_rss_mb": hwm,
            "mission_complete": "mission complete" in err, "stderr_tail": err.strip().splitlines()[-1:]}


def switch_times(bundle: Path, n_legs: int, pace_s: float = 0.05) -> list[float]:
    from srhc_pde.core.bundle import load_bundle

    c = load_bundle(bundle).controller()
    out = []
    for t, x, y, th in poses_along(n_legs):
        before = c.leg
        t0 = time.perf_counter()
        c.step(x, y, th, t)
        dt = time.perf_counter() - t0
        if c.leg != before:
            out.append(dt)
        if c.done:
            break
        time.sleep(pace_s)
    return out


def version1_field(f):
    """A field as the previous bundle format stored and loaded it."""
    om = np.clip(f.omega_nodes, -6e4, 6e4).astype(np.float16)
    g = (np.round(np.clip(f.g, 0, 1) * 65535).astype(np.uint16) * np.float32(1 / 65535)).astype(np.float16)
    return dataclasses.replace(f, g=g, omega_nodes=om, method="bundle")


def main() -> int:
    from srhc_pde.core.bundle import load_bundle, write_bundle
    from srhc_pde.missions.cache import cached_field
    from srhc_pde.montecarlo.missionsim import simulate_mission
    from srhc_pde.core.commands import load_profile
    from srhc_pde.core.controller import SwitchingController
    from srhc_pde.core.legs import Leg
    from srhc_pde.missions.mission import load_mission
    from srhc_pde.core.model import DubinsModel
    from srhc_pde.missions.fields import mission_legs

    tmp = scratch_dir("bench_bundle_")
    model, profile = DubinsModel(), load_profile("octoroach")
    field = cached_field(corridor(), model)
    rows = []
    for n in (5, 10, 20):
        path = write_bundle(tmp / f"chain{n}.npz", chain(field, n), profile, model, (0.0, 0.0, ANGLE), 3.0, f"chain{n}")
        r = {"legs": n, "bundle_mb": path.stat().st_size / 1e6, "mb_per_leg": path.stat().st_size / 1e6 / n}
        r.update(fly_robot(path, n))
        if n == 10:
            sw = switch_times(path, n)
            r.update(switch_ms_median=1e3 * float(np.median(sw)), switch_ms_max=1e3 * float(np.max(sw)),
                     switches=len(sw))
        rows.append(r)
        print(f"{n:>3} legs: {r['bundle_mb']:.1f} MB ({r['mb_per_leg']:.2f} MB/leg), start-up {r['startup_s']:.2f} s, "
              f"RSS {r['rss_start_mb']:.0f} MB at start, peak {r['peak_rss_mb']:.0f} MB, "
              f"complete {r['mission_complete']}" + (f", switch median {r['switch_ms_median']:.2f} ms, max "
                                                     f"{r['switch_ms_max']:.2f} ms ({r['switches']} switches)"
                                                     if n == 10 else ""), flush=True)
    # commands against the previous format, and the Monte Carlo, on the wall course
    mission = load_mission("wall_course")
    legs = mission_legs(mission)
    wc = write_bundle(tmp / "wall_course.npz", legs, mission.profile, mission.model, mission.start, 3.0, "wall_course")
    b = load_bundle(wc)
    rng = np.random.default_rng(0)
    same = total = 0
    where = []
    for k, leg in enumerate(legs[:4]):  # the three distinct fields (legs 0, 2, 3) and a shared one
        old = SwitchingController([Leg(version1_field(leg.field), leg.pose)], mission.profile)
        new_leg = b.legs[k]
        new = SwitchingController([Leg(new_leg.field, new_leg.pose)], mission.profile)
        d = leg.field.domain
        x0, y0, x1, y1 = d.region.bounds
        pts = np.column_stack([rng.uniform(x0, x1, 60000), rng.uniform(y0, y1, 60000)])
        pts = pts[d.contains(pts) & ~d.goal.contains(pts)][:20000]
        q = np.column_stack([pts, rng.uniform(-np.pi, np.pi, len(pts))])
        w = np.array([leg.pose.to_world(qi[None])[0] for qi in q])
        for wi in w:
            old.reset()
            new.reset()
            a, c = old.step(*wi, 0.0), new.step(*wi, 0.0)
            total += 1
            if a.name == c.name:
                same += 1
            elif len(where) < 10:
                where.append({"leg": k, "state": wi.tolist(), "v1": a.name, "v2": c.name})
    print(f"commands equal to the version-1 bundle's at {same}/{total} random states ({same / total:.5f})")
    fields = [Leg(b.legs[k].field, b.legs[k].pose) for k in range(len(b.legs))]
    mc = simulate_mission(SwitchingController(fields, b.profile), fields, b.model, b.start, 1000, hold_s=1 / 3,
                          seed=0, workers=2)
    print(f"wall course at 3 Hz over the bundle's fields: {mc.p:.3f} [{mc.low:.3f}, {mc.high:.3f}] (1000 runs)")
    save_result("bench_bundle", {"rows": rows, "leg_area_mm2": corridor().region.area,
                                 "wall_course_bundle_mb": wc.stat().st_size / 1e6,
                                 "commands_same": same, "commands_total": total, "commands_differ_at": where,
                                 "wall_course_mc_3hz": {"p": mc.p, "ci95": [mc.low, mc.high], "runs": 1000}},
                depends_on_scheme=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
