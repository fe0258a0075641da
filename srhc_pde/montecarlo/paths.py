"""The Feynman–Kac path kernel (DESIGN §5): Euler–Maruyama paths of the noisy Dubins car.

Euler–Maruyama on  dx = s cos θ dt, dy = s sin θ dt, dθ = ω dt + σ dW  with an explicit
``numpy.random.Generator``. Exits are detected on the straight segment of every step, against
every boundary edge (outer boundary and holes) and the goal circle, so a path that crosses a
corner between two samples is not missed; the x–y path is C¹, so the remaining bias is O(dt).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["simulate_paths", "advance", "ClearanceMap", "clearance_map", "simulate_open_loop"]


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


#: The clearance maps of the domains simulated lately, by the domain's digest (a few MB each).
_CLEARANCE_MAPS: dict[str, ClearanceMap] = {}
_CLEARANCE_MAPS_KEPT = 16


def clearance_map(domain) -> ClearanceMap:
    """The :class:`ClearanceMap` of ``domain``'s region, built once per geometry (the last
    ``_CLEARANCE_MAPS_KEPT`` geometries are kept)."""
    key = domain.region.digest()
    cm = _CLEARANCE_MAPS.pop(key, None) or ClearanceMap(domain.region)
    _CLEARANCE_MAPS[key] = cm  # most recently used last
    while len(_CLEARANCE_MAPS) > _CLEARANCE_MAPS_KEPT:
        del _CLEARANCE_MAPS[next(iter(_CLEARANCE_MAPS))]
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
    from ..core.domain import Domain, GoalDisc
    from ..core.geometry import Region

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
