"""Benchmark the MCAP files for Foxglove (issue 30): size and time to write them against the time
of the run that produced them.

Two runs, each with a warm field cache (a first run fills it and is not counted), each in a
fresh process, with and without ``--mcap``:

- the wall-course mission (``srhc-pde mission wall_course --mcap``, the demo, 1000 runs a
  controller, 2 workers);
- a planned 13-leg mission (``srhc-pde plan`` through the slalom room for the tracked point,
  1000 Monte Carlo runs, 2 workers).

``mcap_s`` is the writer's own time (from the run's JSON); ``run_s`` is the whole command
without ``--mcap``. The issue's bound: writing adds at most 10 % of the run, or 2 s where the run
is under 20 s. Writes ``validation/results/bench_mcap.json``.

    python -m validation.bench_mcap
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from validation.arenas import REQUESTS, write_slalom
from validation.common import RESULTS, machine, stamp, write_json


def _run(argv: list[str]) -> float:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "srhc_pde.cli", *argv], capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"srhc-pde {' '.join(argv)} failed:\n{out.stderr}")
    return time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default=str(RESULTS / "bench_mcap.json"))
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = ["--cache", str(tmp / "cache"), "--workers", "2"]
        (sx, sy, sth), (gx, gy) = REQUESTS["slalom"]
        cases = {
            "wall_course mission": (["mission", "wall_course"], "summary.json", "mission.mcap"),
            "slalom plan (13 legs)": (["plan", str(write_slalom(tmp)), "--start", str(sx), str(sy), str(math.degrees(sth)),
                                       "--goal", str(gx), str(gy), "--inflate", "0"], "plan.json", "plan.mcap"),
        }
        for name, (cmd, doc_name, mcap_name) in cases.items():
            _run(cmd + ["-o", str(tmp / "warm")] + cache)  # fills the cache
            run_s = _run(cmd + ["-o", str(tmp / "plain")] + cache)
            with_s = _run(cmd + ["-o", str(tmp / "mcap"), "--mcap"] + cache)
            doc = json.loads((tmp / "mcap" / doc_name).read_text())
            size = (tmp / "mcap" / mcap_name).stat().st_size
            bound = 2.0 if run_s < 20 else 0.1 * run_s
            rows.append({"case": name, "run_s": run_s, "with_mcap_s": with_s, "mcap_s": doc["mcap_s"],
                         "mcap_mb": size / 1e6, "bound_s": bound, "within_bound": doc["mcap_s"] <= bound,
                         "legs": len(doc["legs"])})
            r = rows[-1]
            print(f"{name:<22} run {run_s:6.1f} s, with --mcap {with_s:6.1f} s; writing {r['mcap_s']:.2f} s "
                  f"({100 * r['mcap_s'] / run_s:.1f} %), {r['mcap_mb']:.1f} MB; bound {bound:.1f} s: "
                  f"{'met' if r['within_bound'] else 'NOT met'}", flush=True)
    print(machine())
    write_json(args.json, stamp("bench_mcap", {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
