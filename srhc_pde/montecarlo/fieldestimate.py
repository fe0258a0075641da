"""Feynman–Kac Monte Carlo estimates of g: hit probabilities of the goal before the walls at
given states, and a whole field by sampling (the original method, DESIGN §5).

Work is split into tasks of about ``CHUNK`` paths (chunks of one state's paths, or groups of
whole states when there are fewer paths per state); each task draws from
``SeedSequence(seed, spawn_key=(first state, chunk))``, so results for a given seed do not
depend on the number of workers.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..core.errors import ArgumentError
from ..parallel import progress_bar, run_tasks
from .paths import simulate_paths
from .statistics import MonteCarloResult, wilson_interval

__all__ = ["CHUNK", "hit_probability_mc", "default_horizon", "estimate_field_cost", "montecarlo_field"]


CHUNK = 16384


def _task(args):
    domain, model, q0, n, dt, t_max, seed, key, feedback, hold_s = args
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))
    outcome, steps = simulate_paths(domain, model, q0, n, dt, t_max, rng, feedback, hold_s)
    out = outcome.reshape(-1, n)
    return key, (out == 1).sum(axis=1), (out == -1).sum(axis=1), steps


def _tasks(q, n_paths, args, seed):
    """Work units of about CHUNK paths: chunks of one state's paths, or groups of whole states.
    The split depends only on the states and n_paths, so results do not depend on the workers."""
    tasks = []
    if n_paths >= CHUNK:
        for i, q0 in enumerate(q):
            for c, start in enumerate(range(0, n_paths, CHUNK)):
                tasks.append((i, 1, (args[0], args[1], q0, min(CHUNK, n_paths - start), *args[2:4], seed, (i, c),
                                     *args[4:])))
    else:
        group = max(1, CHUNK // n_paths)
        for i in range(0, len(q), group):
            block = q[i:i + group]
            tasks.append((i, len(block), (args[0], args[1], block, n_paths, *args[2:4], seed, (i, 0), *args[4:])))
    return tasks


def _check_inputs(domain, q, n_paths, dt):
    q = np.asarray(q, dtype=float)
    if q.ndim == 1 and q.shape == (3,):
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != 3:
        raise ArgumentError(f"start states must be an (m, 3) array of (x mm, y mm, theta rad), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        row = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
        raise ArgumentError(f"start state {row} is not finite: {q[row].tolist()}")
    outside = ~domain.contains(q[:, :2])
    if outside.any():
        row = int(np.flatnonzero(outside)[0])
        raise ArgumentError(f"start state {row} at ({q[row, 0]:g}, {q[row, 1]:g}) mm is outside domain {domain.name!r}")
    if int(n_paths) != n_paths or n_paths < 1:
        raise ArgumentError(f"n_paths must be an integer >= 1, got {n_paths!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ArgumentError(f"dt must be finite and > 0 s, got {dt!r}")
    return q


def default_horizon(domain, model) -> float:
    """A time horizon (s) long enough for almost every path to decide: 20 × diameter / v."""
    x0, y0, x1, y1 = domain.region.bounds
    return 20.0 * math.hypot(x1 - x0, y1 - y0) / model.v


def hit_probability_mc(domain, model, q, n_paths: int, dt: float = 0.01, seed: int = 0, workers: int = 1,
                       t_max: float | None = None, feedback=None, hold_s: float | None = None,
                       progress=None, scheduler=None) -> MonteCarloResult:
    """Monte Carlo estimate of g(q) = P[reach the goal before leaving D | start at q].

    Parameters
    ----------
    domain : Domain
    model : DubinsModel
    q : (m, 3) array
        Start states (x mm, y mm, θ rad) inside D.
    n_paths : int
        Paths per start state (≥ 1).
    dt : float
        Euler–Maruyama step, s (> 0).
    seed : int
        Seed; the result for a seed is the same for any ``workers``.
    workers : int
        Processes (1 runs in this process).
    t_max : float, optional
        Horizon, s (default :func:`default_horizon`); paths still inside then are ``undecided``.
    feedback, hold_s
        A feedback law and its hold time, see :func:`simulate_paths` (``workers > 1`` needs a
        picklable feedback).
    progress : callable, optional
        Called with ``(done_tasks, total_tasks)``.
    scheduler : str or distributed.Client, optional
        Run the tasks on a Dask cluster instead (same tasks and seeds: same result).

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    ValueError
        ``n_paths < 1``, ``dt <= 0``, non-finite states or states outside D.
    """
    q = _check_inputs(domain, q, n_paths, dt)
    n_paths = int(n_paths)
    t_max = default_horizon(domain, model) if t_max is None else float(t_max)
    tasks = _tasks(q, n_paths, (domain, model, dt, t_max, feedback, hold_s), seed)
    t0 = time.perf_counter()
    hits = np.zeros(len(q), dtype=np.int64)
    undecided = np.zeros(len(q), dtype=np.int64)
    steps = 0
    where = {t[2][7]: (t[0], t[1]) for t in tasks}
    jobs = [t[2] for t in tasks]
    for done, (key, h, u, s) in enumerate(run_tasks(_task, jobs, workers, scheduler), 1):
        first, count = where[key]
        hits[first:first + count] += h
        undecided[first:first + count] += u
        steps += s
        if progress is not None:
            progress(done, len(jobs))
    low, high = wilson_interval(hits, n_paths)
    return MonteCarloResult(hits / n_paths, low, high, hits, undecided, n_paths, steps, time.perf_counter() - t0)


def _interior_states(grid, labels) -> tuple[np.ndarray, np.ndarray]:
    from ..core.grid import INTERIOR

    flat = grid.nodes_labelled(labels, INTERIOR)
    return flat, grid.node_states(flat)


def estimate_field_cost(domain, model, grid, labels, n_paths: int, dt: float = 0.01, workers: int = 1,
                        sample: int = 200, seed: int = 0, scheduler=None) -> dict:
    """Projected cost of the Monte Carlo field method on ``grid``, measured on a random subset.

    Runs ``n_paths`` paths from ``sample`` random interior nodes, measures the mean path length
    (steps) and the throughput (path-steps/s), and extrapolates to every interior node.

    Returns
    -------
    dict
        ``nodes``, ``sample``, ``steps_per_path``, ``path_steps_per_s``, ``projected_s``.
    """
    _, states = _interior_states(grid, labels)
    rng = np.random.default_rng(seed)
    pick = states[rng.choice(len(states), size=min(sample, len(states)), replace=False)]
    r = hit_probability_mc(domain, model, pick, n_paths, dt=dt, seed=seed, workers=workers, scheduler=scheduler)
    steps_per_path = r.steps / (len(pick) * n_paths)
    rate = r.steps / r.wall_s
    return {"nodes": int(len(states)), "sample": int(len(pick)), "steps_per_path": float(steps_per_path),
            "path_steps_per_s": float(rate), "sample_s": float(r.wall_s),
            "projected_s": float(len(states) * n_paths * steps_per_path / rate)}


def montecarlo_field(domain, model, grid, n_paths: int = 500, dt: float = 0.01, seed: int = 0, workers: int = 1,
                     progress=None, scheduler=None):
    """The original offline method: g at every interior node by Monte Carlo (``n_paths`` each).

    Returns a :class:`~srhc_pde.core.field.Field` like the PDE backend (ω* from the noisy g by the
    same formula), with ``stats`` holding the paths, path-steps, undecided paths and wall time.
    Before the full run it reports the projected run time through ``progress``.
    """
    from ..core.field import Field, omega_from_g
    from ..core.grid import GOAL, classify_nodes

    say = progress or (lambda m: None)
    labels = classify_nodes(grid, domain)
    flat, states = _interior_states(grid, labels)
    est = estimate_field_cost(domain, model, grid, labels, n_paths, dt, workers, sample=min(100, len(states)),
                              seed=seed + 1, scheduler=scheduler)
    say(f"Monte Carlo field: {len(states):,} nodes x {n_paths} paths; projected {est['projected_s']:.0f} s "
        f"({est['steps_per_path']:.0f} steps per path at {est['path_steps_per_s'] / 1e6:.1f} M path-steps/s)")
    r = hit_probability_mc(domain, model, states, n_paths, dt=dt, seed=seed, workers=workers, scheduler=scheduler,
                           progress=progress_bar(say, "Monte Carlo field") if progress else None)
    g = np.zeros(grid.size)
    g[grid.nodes_labelled(labels, GOAL)] = 1.0
    g[flat] = r.p
    g = g.reshape(grid.shape)
    sigma2 = model.sigma ** 2 if model.sigma_is_constant else None
    if sigma2 is None:
        X, Y, T = np.meshgrid(grid.x, grid.y, grid.theta, indexing="ij")
        sigma2 = model.sigma_at(X, Y, T) ** 2
    stats = {"method": "montecarlo", "unknowns": int(len(states)), "n_paths": int(n_paths), "dt": dt,
             "path_steps": int(r.steps), "undecided": int(r.undecided.sum()), "solve_s": r.wall_s,
             "assembly_s": 0.0, "setup_s": 0.0, "iterations": 0, "residual": float("nan"),
             "max_half_width": float(np.max(r.high - r.low) / 2)}
    meta = {"model": model.describe(), "scheme": "montecarlo", "stats": stats}
    return Field(domain, grid, g, omega_from_g(g, sigma2, grid.dtheta), labels, meta, method="montecarlo")
