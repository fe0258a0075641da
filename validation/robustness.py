"""Robustness under bad input, faults and load: every reader fuzzed, the field cache under faults,
``srhc-robot`` over loopback with a faulty wire, signals and a soak.

    python -m validation.robustness                  # about 5 minutes: 1-minute soak
    python -m validation.robustness --soak-minutes 10 --examples 1500

1. **Readers** (``tests/fuzzing.py``, the inputs of ``tests/test_fuzz.py``): per reader, how many
   inputs were tried, valid, refused cleanly (an ``SrhcError`` / ``ValueError`` with a one-line
   message), and anything else (another exception, a multi-line message, over 20 s = a hang).
2. **Field cache**: two processes solving the same entry at once; a process SIGKILLed between
   writing an entry and renaming it into place; truncated and bit-flipped entries; a cache path
   under a file; a full disk (a child with ``RLIMIT_FSIZE``); a read-only directory. Each must give
   the same field as a clean solve, and a warning where the cache could not be used.
3. **Runtime faults**: the exported wall course (h = 2 mm, 32 headings) flown by the simulated
   robot (``validation/simrobot.py``, 3 Hz poses, 10x faster than real time) through pose loss,
   duplicates, reordering, a burst of 1000 datagrams, a command sink that disappears and comes
   back, and the pose clock jumping back and forward; then SIGINT/SIGTERM at random moments.
   Per case: mission outcome, commands/s, step latency p50/p99 (the runtime's log), resident
   memory at start and end, log lines lost (the runtime's count against the file).
4. **Soak**: poses at 500 Hz for ``--soak-minutes`` (the robot moving back and forth in the first
   leg), the same figures.

Writes ``validation/results/robustness.json``; with ``--only`` the other sections already there
are kept (each section records the commit it measured).
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np


from validation.common import RESULTS, commit, save_result, scratch_dir, wall_course_file
from validation.simrobot import Faults, free_udp_port, simulate


# -- 1. readers -----------------------------------------------------------------------------------
def fuzz_readers(examples: int, work: Path) -> dict:
    from validation.fuzzing import field_and_bundle_bytes, one_line, readers
    from hypothesis import HealthCheck, given, settings

    def alarm(signum, frame):
        raise TimeoutError("reader took over 20 s")

    previous = signal.signal(signal.SIGALRM, alarm)
    out = {}
    work.mkdir(parents=True)
    try:
        for name, (strategy, read) in readers(*field_and_bundle_bytes(work), work / "lab").items():
            folder = work / name.replace(" ", "_").replace("/", "_")
            folder.mkdir()
            tally = collections.Counter()
            other: dict[str, str] = {}
            slowest = 0.0

            @settings(max_examples=examples, deadline=None, database=None, suppress_health_check=list(HealthCheck))
            @given(x=strategy)
            def run(x):
                nonlocal slowest
                t0 = time.perf_counter()
                signal.alarm(20)
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        got = read(folder, x)
                except TimeoutError:
                    tally["hang"] += 1
                    return
                except Exception as exc:  # the defect this counts
                    tally["other exception"] += 1
                    other.setdefault(type(exc).__name__, " ".join(str(exc).split())[:200])
                    return
                finally:
                    signal.alarm(0)
                    slowest = max(slowest, time.perf_counter() - t0)
                if isinstance(got, Exception):
                    tally["refused cleanly" if one_line(got) else "multi-line message"] += 1
                else:
                    tally["valid"] += 1

            run()
            out[name] = {"tried": sum(tally.values()), **dict(tally), "slowest_s": round(slowest, 3),
                         "other_examples": other}
            print(f"  {name:<22} {out[name]['tried']:>5} tried: " +
                  ", ".join(f"{v} {k}" for k, v in tally.items()) + f"; slowest {slowest:.2f} s", flush=True)
    finally:
        signal.signal(signal.SIGALRM, previous)
    return out


# -- 2. the field cache ---------------------------------------------------------------------------
CHILD = """
import sys, warnings, hashlib
warnings.simplefilter("always")
from srhc_pde.missions.cache import cached_field
from srhc_pde.formats.domainfile import load_domain
from srhc_pde.core.model import DubinsModel
f = cached_field(load_domain("straight"), DubinsModel(v=20.0, sigma=0.25), h=4.0, n_theta=16, cache_dir=sys.argv[1])
print(hashlib.sha256(f.g.tobytes()).hexdigest())
"""


def _child(cache_dir, preamble="", **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", preamble + CHILD, str(cache_dir)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def cache_faults(work: Path) -> dict:
    import hashlib

    from srhc_pde.missions.cache import cached_field, field_cache_path
    from srhc_pde.formats.domainfile import load_domain
    from srhc_pde.core.model import DubinsModel

    d, model = load_domain("straight"), DubinsModel(v=20.0, sigma=0.25)
    ref = hashlib.sha256(cached_field(d, model, h=4.0, n_theta=16, cache_dir=work / "ref").g.tobytes()).hexdigest()
    entry = lambda c: field_cache_path(d, model, 4.0, 16, c)  # noqa: E731
    out = {}

    def record(case, digests, warned, extra=None):
        ok = all(x == ref for x in digests)
        out[case] = {"correct_field": ok, "warning": warned, **(extra or {})}
        print(f"  {case:<40} field {'correct' if ok else 'WRONG'}, warning: {warned}" +
              ("".join(f", {k} {v}" for k, v in (extra or {}).items())), flush=True)

    # two processes solving the same entry at once
    c = work / "concurrent"
    procs = [_child(c) for _ in range(2)]
    res = [p.communicate(timeout=300) for p in procs]
    again = _child(c).communicate(timeout=300)
    record("two processes at once", [r[0].strip() for r in res] + [again[0].strip()],
           any("RuntimeWarning" in r[1] for r in res), {"entries": len(list(c.glob("*.npz"))),
                                                       "second_run_solved_again": "RuntimeWarning" in again[1]})
    # SIGKILL between writing the entry and renaming it into place
    c = work / "killed"
    slow_rename = "import os, time\n_r = os.replace\nos.replace = lambda a, b: (time.sleep(30), _r(a, b))\n"
    p = _child(c, slow_rename)
    t0 = time.monotonic()
    while not list(c.glob(".*.npz")) and time.monotonic() - t0 < 300:
        time.sleep(0.05)
    time.sleep(0.5)  # the temporary file is complete, the rename is sleeping
    p.kill()
    p.communicate()
    left, exists = len(list(c.glob(".*.npz"))), entry(c).is_file()
    after = _child(c).communicate(timeout=300)
    record("SIGKILL before the rename", [after[0].strip()], "RuntimeWarning" in after[1],
           {"entry_after_kill": exists, "temporary_files_left": left})
    # damaged entries
    for case, damage in (("truncated entry", lambda b: b[: len(b) // 3]),
                         ("bit-flipped entry", lambda b: b[:2000] + bytes([b[2000] ^ 0x10]) + b[2001:])):
        c = work / case.replace(" ", "_")
        _child(c).communicate(timeout=300)
        entry(c).write_bytes(damage(entry(c).read_bytes()))
        r = _child(c).communicate(timeout=300)
        fresh = _child(c).communicate(timeout=300)
        record(case, [r[0].strip(), fresh[0].strip()], "solving again" in r[1],
               {"repaired": "RuntimeWarning" not in fresh[1]})
    # a cache that cannot be written
    blocker = work / "a_file"
    blocker.write_text("not a directory")
    r = _child(blocker / "cache").communicate(timeout=300)
    record("cache path under a file", [r[0].strip()], "continuing without it" in r[1])
    full = ("import resource, signal\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (65536, 65536))\n")
    p = _child(work / "full", full)
    r = p.communicate(timeout=300)
    record("full disk (RLIMIT_FSIZE 64 KB)", [r[0].strip()], "continuing without it" in r[1],
           {"partial_files_left": len(list((work / "full").glob("*")))})
    ro = work / "read_only"
    ro.mkdir()
    ro.chmod(0o555)
    if os.geteuid() == 0:
        out["read-only directory"] = {"skipped": "running as root, which writes to a 0555 directory anyway"}
        print("  read-only directory: skipped (root ignores the mode)")
    else:
        r = _child(ro).communicate(timeout=300)
        record("read-only directory", [r[0].strip()], "continuing without it" in r[1])
    return out


# -- 3. the runtime -------------------------------------------------------------------------------
def export_bundle(work: Path) -> Path:
    wall_course_file(work)
    bundle = work / "wc.npz"
    subprocess.run([sys.executable, "-m", "srhc_pde.cli", "export", str(work / "wc.toml"), "-o", str(bundle)],
                   check=True, capture_output=True)
    return bundle


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class Runtime:
    """``srhc-robot`` in its own process, with its resident memory sampled every 0.2 s."""

    def __init__(self, bundle, work: Path, name: str, timeout_s=1.0, signal_at=None):
        self.p_pose, self.p_cmd = free_udp_port(), free_udp_port()
        self.log = work / f"{name}.csv"
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                                      f"udp://127.0.0.1:{self.p_pose}", "--commands", f"udp://127.0.0.1:{self.p_cmd}",
                                      "--log", str(self.log), "--timeout", str(timeout_s), "--max-wall", "900"],
                                     stderr=subprocess.PIPE, text=True)
        self.timer = None
        if signal_at is not None:  # (signal, seconds after the process started)
            self.timer = threading.Timer(signal_at[1], lambda: self.proc.send_signal(signal_at[0]))
            self.timer.start()
        self.ready_line = self.proc.stderr.readline()
        self.ready_s = time.monotonic() - self.t0
        self.rss = []
        threading.Thread(target=self._sample, daemon=True).start()

    def _sample(self):
        while self.proc.poll() is None:
            r = rss_mb(self.proc.pid)
            if r is not None:
                self.rss.append(r)
            time.sleep(0.2)

    def finish(self, timeout=60) -> dict:
        if self.timer is not None:
            self.timer.join()
        err = self.ready_line + self.proc.communicate(timeout=timeout)[1]
        wall = time.monotonic() - self.t0 - self.ready_s
        summary = err.strip().splitlines()[-1] if err.strip() else ""
        counts = {}
        if "; " in summary:
            for part in summary.split("; ")[1].split(", "):
                n, _, key = part.partition(" ")
                if n.isdigit():
                    counts[key.replace(" ", "_")] = int(n)
        rows = self.log.read_text().splitlines() if self.log.is_file() else []
        cmds = [r for r in rows[1:] if ",event," not in r]
        lat = np.array([float(r.rsplit(",", 1)[1]) for r in cmds if r.rsplit(",", 1)[1].strip()])
        last = cmds[-1].split(",") if cmds else []
        return {"returncode": self.proc.returncode, "traceback": "Traceback" in err, "summary": summary,
                "counts": counts, "commands": len(cmds), "commands_per_s": len(cmds) / wall if wall > 0 else 0.0,
                "latency_p50_us": float(np.median(lat)) if len(lat) else None,
                "latency_p99_us": float(np.percentile(lat, 99)) if len(lat) else None,
                "rss_start_mb": self.rss[0] if self.rss else None, "rss_end_mb": self.rss[-1] if self.rss else None,
                "log_lines": len(rows), "log_lines_lost": (counts.get("log_lines", 0) - len(rows)) if counts else None,
                "last_logged": (last[7], last[10]) if len(last) > 10 else None}


def in_final_goal(bundle, state) -> bool:
    from srhc_pde.core.bundle import load_bundle

    b = load_bundle(bundle)
    gx, gy = b.legs[-1].goal_world()
    step = max(b.profile.speeds) / 3.0  # one pose period of motion
    return math.hypot(state["x"] - gx, state["y"] - gy) <= b.legs[-1].domain.goal.radius + step


CASES = {
    "no fault": Faults(),
    "pose loss 10 %": Faults(loss=0.10),
    "pose loss 50 %": Faults(loss=0.50),
    "duplicates 30 %": Faults(duplicate=0.30),
    "reordering 20 %": Faults(reorder=0.20),
    "burst of 1000 at 5 s": Faults(burst_at=5.0, burst=1000),
    "sink gone 8-12 s": Faults(sink_outage=(8.0, 12.0)),
    "clock back 30 s at 6 s": Faults(clock_jumps=((6.0, -30.0),)),
    "clock forward 1000 s at 6 s": Faults(clock_jumps=((6.0, 1000.0),)),
}


def defects(r: dict, before_loop: bool = False) -> list[str]:
    """What the runtime did wrong in one run (empty: nothing). ``before_loop``: it was stopped
    before its control loop started, so it has sent nothing and logged nothing."""
    out = []
    if r["returncode"] != 0 or r["traceback"]:
        out.append(f"exit {r['returncode']}{' with a traceback' if r['traceback'] else ''}")
    if before_loop:
        if r["commands"]:
            out.append(f"{r['commands']} commands logged before the loop started")
        return out
    if r["log_lines_lost"] != 0:
        out.append(f"{r['log_lines_lost']} log lines lost")
    if r["last_logged"] is None or r["last_logged"][0] != "Stop":
        out.append(f"last command {r['last_logged']} is not Stop")
    return out


def runtime_faults(bundle, work: Path, signals: int, seed: int, runs: int) -> dict:
    out = {}
    for i, (case, faults) in enumerate(CASES.items()):
        results = []
        for j in range(runs):
            rt = Runtime(bundle, work, f"case{i}-{j}")
            sim = simulate(bundle, f"udp://127.0.0.1:{rt.p_pose}", f"udp://127.0.0.1:{rt.p_cmd}", speedup=10.0,
                           seed=seed + 10 * i + j, max_t=200.0, faults=faults,
                           finished=lambda: rt.proc.poll() is not None)
            if rt.proc.poll() is None:  # the simulated robot gave up (it left a domain): the runtime stops
                rt.proc.terminate()
            r = rt.finish()
            r.update(sim=sim, complete=bool("mission complete" in r["summary"] and in_final_goal(bundle, sim)),
                     defects=defects(r))
            results.append(r)
        agg = {"runs": runs, "complete": sum(r["complete"] for r in results),
               "not_complete_because": [next((row.split(",", 10)[10] for row in reversed(
                   (work / f"case{i}-{j}.csv").read_text().splitlines()) if ",Stop," in row and "loop ended" not in row),
                   "?") for j, r in enumerate(results) if not r["complete"]],
               "defects": [d for r in results for d in r["defects"]]}
        for key in ("commands_per_s", "latency_p50_us", "latency_p99_us", "rss_start_mb", "rss_end_mb"):
            agg[key] = float(np.mean([r[key] for r in results]))
        agg["log_lines_lost"] = sum(r["log_lines_lost"] or 0 for r in results)
        agg["counts"] = {k: sum(r["counts"].get(k, 0) for r in results) for k in results[0]["counts"]}
        agg["sim"] = [r["sim"] for r in results]
        out[case] = agg
        print(f"  {case:<28} complete {agg['complete']}/{runs}, {agg['commands_per_s']:5.1f} cmd/s, latency p50 "
              f"{agg['latency_p50_us']:.0f} µs p99 {agg['latency_p99_us']:.0f} µs, RSS {agg['rss_start_mb']:.0f} -> "
              f"{agg['rss_end_mb']:.0f} MB, log lines lost {agg['log_lines_lost']}, defects {agg['defects'] or 'none'}"
              + (f"; not complete: {agg['not_complete_because']}" if agg["not_complete_because"] else ""), flush=True)
    rng = np.random.default_rng(seed)
    for k in range(signals):
        sig = (signal.SIGINT, signal.SIGTERM)[k % 2]
        at = float(rng.uniform(0.0, 0.3) if k < 2 else rng.uniform(1.0, 6.0))  # s after the process started
        rt = Runtime(bundle, work, f"signal{k}", signal_at=(sig, at))
        sim = {}
        if rt.proc.poll() is None and rt.ready_line.startswith("srhc-robot: '"):
            sim = simulate(bundle, f"udp://127.0.0.1:{rt.p_pose}", f"udp://127.0.0.1:{rt.p_cmd}", speedup=10.0,
                           seed=seed + 100 + k, max_t=200.0, finished=lambda: rt.proc.poll() is not None)
        r = rt.finish()
        before_loop = r["commands"] == 0 and "outside the control loop" in r["summary"]
        # before the interpreter reaches srhc-robot's first line (its first ~35 ms) nothing of ours can
        # catch a signal: Python's default handling ends the process, which has sent nothing (listed,
        # not counted as a defect)
        in_startup = (r["returncode"] in (1, -sig.value) and r["commands"] == 0
                      and not rt.ready_line.startswith("srhc-robot:"))
        found = [] if in_startup else defects(r, before_loop)
        before_loop = before_loop or in_startup
        ended = before_loop or (r["last_logged"] is not None and r["last_logged"][0] == "Stop"
                                and sig.name in r["last_logged"][1])
        r.update(signal=sig.name, after_start_s=at, ready_s=rt.ready_s, before_loop=before_loop,
                 in_interpreter_startup=in_startup, sim=sim,
                 ended_with_stop=bool(ended), defects=found + ([] if ended else ["did not end with Stop"]))
        out[f"{sig.name} at {at:.2f} s"] = r
        what = ("in interpreter start-up, killed, nothing sent" if in_startup else "before the loop, nothing sent"
                if before_loop else f"last command {r['last_logged']}")
        print(f"  {sig.name} {at:.2f} s after start (ready at {rt.ready_s:.2f} s): exit {r['returncode']}, {what}, "
              f"log lines lost {r['log_lines_lost']}, defects {r['defects'] or 'none'}", flush=True)
    return out


def soak(bundle, work: Path, minutes: float, rate: float = 500.0) -> dict:
    from srhc_pde.core.bundle import load_bundle

    b = load_bundle(bundle)
    x0, y0, th0 = b.start
    rt = Runtime(bundle, work, "soak", timeout_s=5.0)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", rt.p_cmd))
    rx.settimeout(0.5)
    received = collections.Counter()

    def receive():
        while rt.proc.poll() is None:
            try:
                received[rx.recv(256).decode().split(",")[1]] += 1
            except (socket.timeout, IndexError):
                pass

    threading.Thread(target=receive, daemon=True).start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n = int(minutes * 60 * rate)
    start = time.monotonic()
    late = 0
    for i in range(n):
        t = i / rate
        s = 5.0 * math.sin(2 * math.pi * t / 4.0)  # ±5 mm along the start heading, 4 s period: ≤ 8 mm/s
        tx.sendto(f"{t:.6f},{x0 + s * math.cos(th0):.4f},{y0 + s * math.sin(th0):.4f},{th0:.6f}".encode(),
                  ("127.0.0.1", rt.p_pose))
        wait = start + (i + 1) / rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        else:
            late += 1
    sent_s = time.monotonic() - start
    time.sleep(0.5)
    rt.proc.send_signal(signal.SIGTERM)
    r = rt.finish()
    r.update(minutes=minutes, rate_hz=rate, sent=n, send_seconds=sent_s, sender_late=late,
             received=dict(received), rss_max_mb=max(rt.rss) if rt.rss else None)
    print(f"  {minutes:g} min at {rate:g} Hz: {n} poses sent in {sent_s:.1f} s, {r['commands']} commands logged "
          f"({r['commands_per_s']:.0f}/s), latency p50 {r['latency_p50_us']:.0f} µs p99 {r['latency_p99_us']:.0f} µs, "
          f"RSS {r['rss_start_mb']:.1f} -> {r['rss_end_mb']:.1f} MB (max {r['rss_max_mb']:.1f}), log lines lost "
          f"{r['log_lines_lost']}, counts {r['counts']}", flush=True)
    return r


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--examples", type=int, default=300, help="fuzzed inputs per reader (default 300)")
    p.add_argument("--soak-minutes", type=float, default=1.0, help="soak length (default 1; the issue's soak: 10)")
    p.add_argument("--runs", type=int, default=3, help="missions per runtime fault (default 3)")
    p.add_argument("--signals", type=int, default=6, help="SIGINT/SIGTERM trials (default 6)")
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--only", choices=["readers", "cache", "runtime", "soak"], action="append")
    args = p.parse_args(argv)
    only = set(args.only or ["readers", "cache", "runtime", "soak"])
    work = scratch_dir("robustness-")
    old = RESULTS / "robustness.json"
    doc = {k: v for k, v in json.loads(old.read_text()).items() if k in ("readers", "cache", "runtime", "soak")} \
        if args.only and old.is_file() else {}
    measured = {"commit": commit(), "settings": vars(args)}
    if "readers" in only:
        print(f"1. readers, {args.examples} inputs each")
        doc["readers"] = measured | {"results": fuzz_readers(args.examples, work / "readers")}
    if "cache" in only:
        print("2. field cache under faults")
        doc["cache"] = measured | {"results": cache_faults(work / "cache")}
    if only & {"runtime", "soak"}:
        bundle = export_bundle(work)
        if "runtime" in only:
            print("3. srhc-robot under faults (wall course, h = 2 mm, 32 headings, 3 Hz poses at 10x)")
            doc["runtime"] = measured | {"results": runtime_faults(bundle, work, args.signals, args.seed, args.runs)}
        if "soak" in only:
            print(f"4. soak: poses at 500 Hz for {args.soak_minutes:g} min")
            doc["soak"] = measured | {"results": soak(bundle, work, args.soak_minutes)}
    save_result("robustness", doc, depends_on_scheme=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
