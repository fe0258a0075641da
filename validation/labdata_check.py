"""Identification from every lab format against the known values of the trajectories written into it.

Simulates open-loop runs of three commands (20 runs of 10 s each at 50 Hz, 0.5 mm and 0.005 rad
pose noise; ``tests/labfiles.py``), writes the same samples as the package's CSV, ROS 1 and ROS 2
bags, a bare MCAP, Motive and Vicon exports and the runtime's log, identifies from each and prints
v, σ and the rates against the true values. Writes ``validation/results/labdata_check.json``.

    python -m validation.labdata_check
"""

from __future__ import annotations

import sys
import time


from validation.common import save_result, scratch_dir, wall_course_file
from validation.labfiles import MODEL, TRUE, all_formats, trajectories


def fly_and_identify(seeds=(3, 4, 5, 6)) -> dict:
    """Fly the wall course over loopback (``simrobot``: the default profile's rates and speeds, the
    bundle's σ), then identify from the runtime's logs: the closed-loop commands are the labels."""
    import subprocess

    from validation.simrobot import loopback

    from srhc_pde.core.commands import load_profile
    from srhc_pde.lab.identify import identify
    from srhc_pde.lab.readers import read_lab_logs

    work = scratch_dir("labdata_check_")
    wall_course_file(work)
    subprocess.run([sys.executable, "-m", "srhc_pde.cli", "export", str(work / "wc.toml"), "-o", str(work / "b.npz")],
                   check=True, capture_output=True)
    logs = []
    for seed in seeds:
        r = loopback(work / "b.npz", workdir=work, seed=seed)
        logs.append(work / f"run{seed}.csv")
        logs[-1].write_text("\n".join(r["log"]) + "\n")
    res = identify(read_lab_logs(logs), bootstrap=200)
    prof = load_profile("octoroach")
    print(f"flown: {len(seeds)} wall-course missions over loopback, identified from the runtime's logs "
          f"(truth: sigma 0.25, the profile's rates and speeds):")
    print(f"  sigma {res.sigma:.4f} [{res.sigma_ci[0]:.4f}, {res.sigma_ci[1]:.4f}]")
    out = {"sigma": res.sigma, "sigma_ci": list(res.sigma_ci), "commands": {}}
    for c in prof.commands:
        got = res.commands.get(c.name)
        if got is None:
            continue
        out["commands"][c.name] = {"true_rate": c.rate, "rate": got["rate"], "rate_ci": list(got["rate_ci"]),
                                   "true_speed": c.speed, "speed": got["speed"], "time_s": got["time_s"]}
        print(f"  {c.name:<24} rate {got['rate']:+.3f} (true {c.rate:+.1f}) [{got['rate_ci'][0]:+.3f}, "
              f"{got['rate_ci'][1]:+.3f}], speed {got['speed']:.2f} (true {c.speed:g}) mm/s, {got['time_s']:.0f} s")
    return out


def main() -> int:
    from srhc_pde.lab.identify import identify
    from srhc_pde.lab.readers import read_lab_logs

    runs = trajectories(seed=1, n_runs=20, duration=10.0)
    rows = {}
    print(f"truth: v {MODEL.v:g} mm/s, sigma {MODEL.sigma:g} rad/sqrt(s), rates "
          + ", ".join(f"{k} {r:+g}" for k, (r, _) in TRUE.items()))
    print(f"{'format':<38} {'runs':>4} {'v':>8} {'sigma':>7} " + " ".join(f"{k[:12]:>12}" for k in TRUE) + "  read s")
    for name, (paths, opts) in all_formats(scratch_dir("labdata_formats_"), runs).items():
        t0 = time.perf_counter()
        got = read_lab_logs(paths, **opts)
        read_s = time.perf_counter() - t0
        res = identify(got, bootstrap=200)
        rows[name] = {"runs": len(got), "v": res.v, "v_ci": list(res.v_ci), "sigma": res.sigma,
                      "sigma_ci": list(res.sigma_ci), "read_s": read_s,
                      "rates": {k: res.commands[k]["rate"] for k in TRUE},
                      "speeds": {k: res.commands[k]["speed"] for k in TRUE}}
        print(f"{name:<38} {len(got):>4} {res.v:8.3f} {res.sigma:7.4f} "
              + " ".join(f"{res.commands[k]['rate']:+12.4f}" for k in TRUE) + f"  {read_s:6.2f}")
    flown = fly_and_identify()
    ref = rows["package CSV"]
    worst = max(abs(r[key] - ref[key]) for r in rows.values() for key in ("v", "sigma"))
    print(f"largest difference from the package CSV's v or sigma: {worst:.2e}")
    save_result("labdata_check", {"truth": {"v": MODEL.v, "sigma": MODEL.sigma, "rates": {k: r for k, (r, _) in
                                                                                            TRUE.items()}},
                                  "formats": rows, "largest_difference_from_csv": worst, "flown": flown},
                depends_on_scheme=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
