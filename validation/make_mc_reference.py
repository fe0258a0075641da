"""Generate the converged Monte Carlo reference used to measure field accuracy.

For each canonical domain: ``--far`` states at least 5 mm from every wall (half with random
headings, half heading roughly toward the goal: the bearing to the goal ± 0.5 rad) and
``--near`` states 0.1–5 mm from a wall with random headings, each estimated with
``--paths`` paths (default 20 000; Wilson 95 % half-width ≤ 0.007). Writes
``validation/reference/mc_<domain>.json`` with the states, estimates, intervals, settings and
the commit. Runs for several minutes; the result is committed so tests and benchmarks reuse it.

``--add-near-goal N`` appends N states to each existing file instead, flagged ``near_goal``:
2–15 mm from the goal disc's edge and ≥ 5 mm from walls, headed within ±30° of grazing the disc
(the tangent from the state, either side), where g changes fastest.

    python -m validation.make_mc_reference [--workers 2] [--domains straight left right]
    python -m validation.make_mc_reference --add-near-goal 24
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
from validation.common import ROOT

OUT = ROOT / "validation" / "reference"


def sample_states(domain, n_far: int, n_near: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """States and a 'near wall' flag (see the module docstring)."""
    x0, y0, x1, y1 = domain.region.bounds
    cx, cy = domain.goal.center

    def draw(ok, count):
        got = []
        if count == 0:
            return np.zeros((0, 2))
        while len(got) < count:
            p = np.column_stack([rng.uniform(x0, x1, 2000), rng.uniform(y0, y1, 2000)])
            keep = domain.contains(p) & ~domain.goal.contains(p)
            p = p[keep]
            p = p[ok(domain.region.distance_to_boundary(p))]
            got.extend(p.tolist())
        return np.array(got[:count])

    far = draw(lambda d: d >= 5.0, n_far)
    half = n_far // 2
    th_far = rng.uniform(-np.pi, np.pi, n_far)
    bearing = np.arctan2(cy - far[half:, 1], cx - far[half:, 0])
    th_far[half:] = bearing + rng.uniform(-0.5, 0.5, n_far - half)
    near = draw(lambda d: (d >= 0.1) & (d <= 5.0), n_near)
    th_near = rng.uniform(-np.pi, np.pi, n_near)
    q = np.vstack([np.column_stack([far, th_far]), np.column_stack([near, th_near])])
    return q, np.r_[np.zeros(n_far, bool), np.ones(n_near, bool)]


def sample_near_goal(domain, n: int, rng) -> np.ndarray:
    """``n`` near-goal states (see the module docstring)."""
    (cx, cy), r = domain.goal.center, domain.goal.radius
    got = []
    while len(got) < n:
        s = rng.uniform(2.0, 15.0, 4000)
        phi = rng.uniform(-np.pi, np.pi, 4000)
        p = np.column_stack([cx + (r + s) * np.cos(phi), cy + (r + s) * np.sin(phi)])
        keep = domain.contains(p) & (domain.region.distance_to_boundary(p) >= 5.0)
        for (x, y), si in zip(p[keep], s[keep]):
            bearing = np.arctan2(cy - y, cx - x)
            graze = np.arcsin(r / (r + si)) * rng.choice([-1.0, 1.0])
            got.append([x, y, bearing + graze + rng.uniform(-np.pi / 6, np.pi / 6)])
    q = np.array(got[:n])
    q[:, 2] = (q[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return q


def add_near_goal(args, model, commit) -> int:
    import srhc_pde
    from srhc_pde.montecarlo.fieldestimate import hit_probability_mc

    for k, name in enumerate(args.domains):
        path = OUT / f"mc_{name}.json"
        doc = json.loads(path.read_text())
        if any(doc.get("near_goal", [])):
            print(f"{name}: already has near-goal states; regenerate the file to change them")
            continue
        domain = srhc_pde.load_domain(ROOT / "meshes" / f"{name}.toml")
        q = sample_near_goal(domain, args.add_near_goal, np.random.default_rng(args.seed + 500 + k))
        t0 = time.perf_counter()
        r = hit_probability_mc(domain, model, q, args.paths, dt=args.dt, seed=args.seed + 600 + k, workers=args.workers)
        wall = time.perf_counter() - t0
        n_old = len(doc["p"])
        doc["near_goal"] = [False] * n_old + [True] * len(q)
        for key, new in (("states", q.tolist()), ("near_wall", [False] * len(q)), ("p", r.p.tolist()),
                         ("low", r.low.tolist()), ("high", r.high.tolist()), ("undecided", r.undecided.tolist())):
            doc[key] = doc[key] + new
        doc["near_goal_added"] = {"n_paths": args.paths, "dt": args.dt, "seed": args.seed + 600 + k,
                                  "commit": commit, "wall_s": wall, "path_steps": r.steps}
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc))
        os.replace(tmp, path)
        print(f"{name}: +{len(q)} near-goal states x {args.paths} paths in {wall:.0f} s, max half-width "
              f"{np.max(r.high - r.low) / 2:.4f}, p from {r.p.min():.3f} to {r.p.max():.3f} -> {path}", flush=True)
    return 0


def main(argv=None) -> int:
    import srhc_pde
    from srhc_pde.montecarlo.fieldestimate import hit_probability_mc

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domains", nargs="+", default=["straight", "left", "right"])
    p.add_argument("--far", type=int, default=60)
    p.add_argument("--near", type=int, default=20)
    p.add_argument("--paths", type=int, default=20000)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--add-near-goal", type=int, default=0, metavar="N")
    args = p.parse_args(argv)
    model = srhc_pde.DubinsModel()
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    if args.add_near_goal:
        return add_near_goal(args, model, commit)
    OUT.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(args.domains):
        domain = srhc_pde.load_domain(ROOT / "meshes" / f"{name}.toml")
        q, near = sample_states(domain, args.far, args.near, np.random.default_rng(args.seed + k))
        t0 = time.perf_counter()
        r = hit_probability_mc(domain, model, q, args.paths, dt=args.dt, seed=args.seed + 100 + k, workers=args.workers)
        wall = time.perf_counter() - t0
        doc = {"domain": name, "model": model.describe(), "n_paths": args.paths, "dt": args.dt, "seed": args.seed,
               "commit": commit, "wall_s": wall, "path_steps": r.steps, "states": q.tolist(),
               "near_wall": near.tolist(), "near_goal": [False] * len(q), "p": r.p.tolist(), "low": r.low.tolist(), "high": r.high.tolist(),
               "undecided": r.undecided.tolist()}
        path = OUT / f"mc_{name}.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc))
        os.replace(tmp, path)
        print(f"{name}: {len(q)} states x {args.paths} paths in {wall:.0f} s "
              f"({r.steps / wall / 1e6:.1f} M path-steps/s), max half-width {np.max(r.high - r.low) / 2:.4f}, "
              f"undecided {int(r.undecided.sum())} -> {path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
