"""Feynman–Kac Monte Carlo: hit probabilities of the goal before the walls (DESIGN §5).

Euler–Maruyama on  dx = s cos θ dt, dy = s sin θ dt, dθ = ω dt + σ dW  with an explicit
``numpy.random.Generator``. Exits are detected on the straight segment of every step, against
every boundary edge (outer boundary and holes) and the goal circle, so a path that crosses a
corner between two samples is not missed; the x–y path is C¹, so the remaining bias is O(dt).

Work is split into tasks of about ``CHUNK`` paths (chunks of one state's paths, or groups of
whole states when there are fewer paths per state); each task draws from
``SeedSequence(seed, spawn_key=(first state, chunk))``, so results for a given seed do not
depend on the number of workers.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from .errors import ArgumentError

__all__ = ["MonteCarloResult", "hit_probability_mc", "wilson_interval", "simulate_paths", "advance", "CHUNK"]

CHUNK = 16384


def wilson_interval(hits, n, confidence: float = 0.95):
    """Wilson score interval for a binomial proportion; returns ``(low, high)`` arrays."""
    from statistics import NormalDist

    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    hits, n = np.asarray(hits, float), np.asarray(n, float)
    p = hits / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return np.clip(np.minimum(centre - half, p), 0, 1), np.clip(np.maximum(centre + half, p), 0, 1)


@dataclass(frozen=True)
class MonteCarloResult:
    """Hit-probability estimates at ``m`` start states.

    Attributes
    ----------
    p, low, high : (m,) arrays
        Estimate and Wilson 95 % interval.
    hits, undecided : (m,) int arrays
        Paths that reached the goal; paths still inside D \\ E at the time horizon (counted in
        neither hits nor misses' favour: they are reported, and count as not hitting in ``p``).
    n_paths : int
    steps : int
        Path-steps simulated in total.
    wall_s : float
    """

    p: np.ndarray
    low: np.ndarray
    high: np.ndarray
    hits: np.ndarray
    undecided: np.ndarray
    n_paths: int
    steps: int
    wall_s: float

    def interval(self, confidence: float):
        """Wilson interval at another confidence level."""
        return wilson_interval(self.hits, self.n_paths, confidence)


def simulate_paths(domain, model, q0, n: int, dt: float, t_max: float, rng, feedback=None,
                   hold_s: float | None = None, record_every: int = 0, block: int = 32):
    """Simulate ``n`` paths from each start state until they hit the goal, leave D, or time runs out.

    Paths advance in blocks of up to ``block`` Euler–Maruyama steps: a path farther from every
    wall and from the goal than it can travel in the block takes all of them at once (its
    increments drawn together and summed); only paths that could meet the boundary in the block
    are checked, step by step, by exact segment crossings. The distribution is that of the
    plain step-by-step scheme.

    Parameters
    ----------
    domain, model
        The leg's domain and the model (speed v, σ).
    q0 : (3,) or (m, 3) array
        Start state(s) (x mm, y mm, θ rad), local frame; paths are state-major (rows
        ``i·n … i·n + n − 1`` start from state ``i``).
    n : int
        Paths per start state.
    dt : float
        Step, s.
    t_max : float
        Time horizon, s.
    rng : numpy.random.Generator
    feedback : callable, optional
        ``feedback(q (k, 3)) -> omega (k,)`` or ``-> (omega, speed)``; None is the uncontrolled
        process (ω = 0, speed v).
    hold_s : float, optional
        Evaluate the feedback only every ``hold_s`` seconds and hold it in between (a sampled
        controller); None evaluates it every step.
    record_every : int
        If > 0, also return the states of every path every ``record_every`` steps.
    block : int
        Steps per block (see above).

    Returns
    -------
    outcome : (m·n,) int8
        1 hit the goal, 0 left D, -1 undecided at ``t_max``.
    steps : int
        Path-steps simulated.
    trajectory : list of (n, 3) arrays
        Only with ``record_every`` (NaN after a path ends).
    """
    q = np.repeat(np.asarray(q0, float).reshape(-1, 3), n, axis=0)
    n = len(q)
    outcome = np.full(n, -1, dtype=np.int8)
    in_goal = domain.goal.contains(q[:, :2])
    outcome[in_goal] = 1
    alive = np.flatnonzero(~in_goal)
    n_steps = int(math.ceil(t_max / dt))
    if feedback is not None:
        hold = 1 if hold_s is None else max(1, int(round(hold_s / dt)))
    else:
        hold = n_steps + 1
    omega = np.zeros(n)
    speed = np.full(n, model.v)
    traj = [q.copy()] if record_every else []
    steps = step = 0
    while len(alive) and step < n_steps:
        K = min(block, n_steps - step, hold - step % hold)
        if record_every:
            K = min(K, record_every - step % record_every)
        if feedback is not None and step % hold == 0:
            out = feedback(q[alive])
            if isinstance(out, tuple):
                omega[alive], speed[alive] = out
            else:
                omega[alive] = out
        q[alive], res, taken = advance(q[alive], omega[alive], speed[alive], model, K, dt, rng, domain)
        steps += int(taken.sum())
        decided = res >= 0
        outcome[alive[decided]] = res[decided]
        alive = alive[~decided]
        step += K
        if record_every and step % record_every == 0:
            snap = q.copy()
            snap[outcome >= 0] = np.nan
            traj.append(snap)
    return (outcome, steps, traj) if record_every else (outcome, steps)


class ClearanceMap:
    """A conservative lower bound of the distance to the walls, looked up on a raster.

    Cell values are the exact distance at the cell centre minus half the cell diagonal, so for
    any point in the cell the true distance is at least the value; cells whose centre is outside
    the region, and points outside the raster, read 0 (so a positive value also proves the point
    is inside). Replaces an exact distance computation (cost ∝ number of edges) by one lookup.
    """

    def __init__(self, region, cell: float = 2.0):
        x0, y0, x1, y1 = region.bounds
        self.x0, self.y0, self.cell = x0, y0, float(cell)
        self.nx = max(1, int(np.ceil((x1 - x0) / cell)))
        self.ny = max(1, int(np.ceil((y1 - y0) / cell)))
        cx = x0 + (np.arange(self.nx) + 0.5) * cell
        cy = y0 + (np.arange(self.ny) + 0.5) * cell
        X, Y = np.meshgrid(cx, cy, indexing="ij")
        centres = np.column_stack([X.ravel(), Y.ravel()])
        d = region.distance_to_boundary(centres) - cell / np.sqrt(2.0)
        d[~region.contains(centres)] = 0.0
        self.values = np.maximum(d, 0.0).reshape(self.nx, self.ny)

    def __call__(self, p: np.ndarray) -> np.ndarray:
        i = np.floor((p[:, 0] - self.x0) / self.cell).astype(np.int64)
        j = np.floor((p[:, 1] - self.y0) / self.cell).astype(np.int64)
        ok = (i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny)
        out = np.zeros(len(p))
        out[ok] = self.values[i[ok], j[ok]]
        return out


def clearance_map(domain) -> ClearanceMap:
    """The domain's :class:`ClearanceMap`, built once per domain object."""
    cm = getattr(domain, "_clearance_map", None)
    if cm is None:
        cm = ClearanceMap(domain.region)
        object.__setattr__(domain, "_clearance_map", cm)
    return cm


def advance(q, omega, speed, model, K: int, dt: float, rng, domain, goal: bool = True, noise=None):
    """Advance states ``q (n, 3)`` by ``K`` Euler–Maruyama steps with fixed ω and speed per path.

    A state that starts outside D has left it: it ends at once (result 0 after 0 steps). Paths
    that cannot reach a wall or the goal within the block (their distance exceeds K·speed·dt)
    take all steps at once; the others are checked step by step with exact segment crossings
    against the walls and, when ``goal`` is true, the goal circle.

    ``noise`` (n, K) float32, optional, replaces the standard normals drawn from ``rng`` (so that
    callers can give every path its own row of one draw).

    Returns
    -------
    q_new : (n, 3)
        States after the block (for decided paths: the end of the block's path, not the exit point).
    result : (n,) int8
        1 entered the goal, 0 crossed a wall, -1 neither.
    taken : (n,) int
        Steps each path took before its event (K if none).
    """
    n = len(q)
    sqdt = math.sqrt(dt)
    sig = model.sigma if model.sigma_is_constant else model.sigma_at(q[:, 0], q[:, 1], q[:, 2])
    sig_col = sig if np.ndim(sig) == 0 else sig[:, None]
    # heading increments of the K steps (the last one gives the heading after the block); the
    # normals are drawn in float32 (their resolution, 6e-8, is far below the noise they model)
    if noise is None:
        noise = rng.standard_normal((n, K), dtype=np.float32)
    incr = np.asarray(noise, dtype=np.float32).astype(np.float64)
    incr *= sig_col * sqdt
    incr += (omega * dt)[:, None]
    np.cumsum(incr, axis=1, out=incr)
    last = q[:, 2] + incr[:, -1]
    theta = np.empty((n, K))
    theta[:, 0] = q[:, 2]
    theta[:, 1:] = q[:, 2:3] + incr[:, :-1]
    # the moves within a block in float32 (SIMD trigonometry is ~20x faster; over a block of a few
    # mm its rounding, ~1e-6 mm, is far below anything the model resolves), added to float64 starts
    ds = (speed * dt).astype(np.float32)[:, None]
    th32 = theta.astype(np.float32)
    step = np.cos(th32)
    step *= ds
    np.cumsum(step, axis=1, out=step)
    px = q[:, 0:1] + step
    step = np.sin(th32, out=th32)
    step *= ds
    np.cumsum(step, axis=1, out=step)
    py = q[:, 1:2] + step
    center, radius = np.asarray(domain.goal.center, float), domain.goal.radius
    reach = speed * dt * K * (1 + 1e-9) + 1e-9
    clearance = clearance_map(domain)(q[:, :2])
    if goal:
        clearance = np.minimum(clearance, np.hypot(q[:, 0] - center[0], q[:, 1] - center[1]) - radius)
    risky = clearance <= reach
    taken = np.full(n, K)
    result = np.full(n, -1, dtype=np.int8)
    idx = np.flatnonzero(risky)
    if len(idx):
        # a clearance above the reach proves a start inside D; the risky ones are checked exactly
        outside = ~domain.region.contains(q[idx, :2])
        result[idx[outside]] = 0
        taken[idx[outside]] = 0
        idx = idx[~outside]
        clearance_idx = clearance[idx]
    if len(idx):
        sx = np.column_stack([q[idx, 0], px[idx]])
        sy = np.column_stack([q[idx, 1], py[idx]])
        # a path cannot meet the boundary during its first `safe` steps (it moves speed·dt per step)
        safe = np.floor(np.maximum(clearance_idx, 0.0) / (speed[idx] * dt * (1 + 1e-9))).astype(np.int64)
        pending = np.arange(len(idx))
        for k in range(K):
            if len(pending) == 0:
                break
            check = pending[safe[pending] <= k]
            if len(check) == 0:
                continue
            a = np.column_stack([sx[check, k], sy[check, k]])
            b = np.column_stack([sx[check, k + 1], sy[check, k + 1]])
            t_event, hit = domain.first_event(a, b, goal)
            gone = np.isfinite(t_event) & ~hit
            done = hit | gone
            result[idx[check[hit]]] = 1
            result[idx[check[gone]]] = 0
            taken[idx[check[done]]] = k + 1
            if done.any():
                pending = np.setdiff1d(pending, check[done], assume_unique=True)
    return np.column_stack([px[:, -1], py[:, -1], last]), result, taken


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


def run_tasks(func, jobs: list, workers: int = 1, scheduler=None):
    """Yield ``func(job)`` for every job, in order: in this process, on a local process pool
    (``workers > 1``), or on a Dask distributed cluster (``scheduler``: an address such as
    ``tcp://host:8786`` or a ``distributed.Client``; needs the ``cluster`` extra)."""
    if scheduler is not None:
        try:
            from distributed import Client
        except ImportError:
            raise ArgumentError("a Dask scheduler needs the optional 'cluster' extra: pip install 'srhc-pde[cluster]'") from None
        client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
        try:
            futures = client.map(func, jobs, pure=False)
            for fut in futures:
                yield fut.result()
        finally:
            if client is not scheduler:
                client.close()
        return
    workers = max(1, min(int(workers), len(jobs), os.cpu_count() or 1))
    if workers == 1:
        yield from map(func, jobs)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        yield from pool.map(func, jobs, chunksize=max(1, len(jobs) // (8 * workers)))


def _progress_bar(say, label: str):
    """A progress callback that reports every 10 % of the tasks (and the elapsed time)."""
    t0 = time.perf_counter()
    last = [-1]

    def report(done, total):
        tenth = int(10 * done / total)
        if tenth != last[0]:
            last[0] = tenth
            say(f"{label}: [{'#' * tenth}{'.' * (10 - tenth)}] {done}/{total} tasks, {time.perf_counter() - t0:.0f} s")

    return report


def _interior_states(grid, labels) -> tuple[np.ndarray, np.ndarray]:
    from .grid import INTERIOR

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

    Returns a :class:`~srhc_pde.field.Field` like the PDE backend (ω* from the noisy g by the
    same formula), with ``stats`` holding the paths, path-steps, undecided paths and wall time.
    Before the full run it reports the projected run time through ``progress``.
    """
    from .field import Field, omega_from_g
    from .grid import GOAL, classify_nodes

    say = progress or (lambda m: None)
    labels = classify_nodes(grid, domain)
    flat, states = _interior_states(grid, labels)
    est = estimate_field_cost(domain, model, grid, labels, n_paths, dt, workers, sample=min(100, len(states)),
                              seed=seed + 1, scheduler=scheduler)
    say(f"Monte Carlo field: {len(states):,} nodes x {n_paths} paths; projected {est['projected_s']:.0f} s "
        f"({est['steps_per_path']:.0f} steps per path at {est['path_steps_per_s'] / 1e6:.1f} M path-steps/s)")
    r = hit_probability_mc(domain, model, states, n_paths, dt=dt, seed=seed, workers=workers, scheduler=scheduler,
                           progress=_progress_bar(say, "Monte Carlo field") if progress else None)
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
    meta = {"model": model.describe(), "scheme": "montecarlo", "stats": stats, "method": "montecarlo"}
    return Field(domain, grid, g, omega_from_g(g, sigma2, grid.dtheta), labels, meta)


def simulate_open_loop(q0, rate: float, speed: float, model, duration: float, rng, dt: float = 0.01,
                       sample_dt: float | None = None):
    """Paths in free space (no walls) under one constant command: the open-loop runs the model is
    identified from, and the simulated robot's motion between pose updates.

    Parameters
    ----------
    q0 : (3,) or (m, 3)
        Start states (mm, mm, rad).
    rate, speed
        The command's achieved angular rate (rad/s) and speed (mm/s).
    model : DubinsModel
        Supplies σ.
    duration, dt : float
        Simulated time and Euler–Maruyama step (s).
    sample_dt : float, optional
        Record the states every ``sample_dt`` (a multiple of dt); default: only the end.

    Returns
    -------
    t : (k,) array and q : (m, k, 3) array
        Sample times and states (the start included when sampling).
    """
    from .domain import Domain, GoalDisc
    from .geometry import Region

    q = np.asarray(q0, float).reshape(-1, 3).copy()
    reach = abs(speed) * duration + 100.0
    lo, hi = q[:, :2].min(axis=0) - reach, q[:, :2].max(axis=0) + reach
    free = Domain("free", Region(np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])),
                  GoalDisc((hi[0] - 10.0, hi[1] - 10.0), 1.0))
    n_steps = int(round(duration / dt))
    every = n_steps if sample_dt is None else max(1, int(round(sample_dt / dt)))
    omega, spd = np.full(len(q), rate), np.full(len(q), speed)
    times, states = ([0.0], [q.copy()]) if sample_dt is not None else ([], [])
    done = 0
    while done < n_steps:
        K = min(every, n_steps - done)
        q, _, _ = advance(q, omega, spd, model, K, dt, rng, free, goal=False)
        done += K
        if sample_dt is not None or done == n_steps:
            times.append(done * dt)
            states.append(q.copy())
    return np.array(times), np.stack(states, axis=1)
