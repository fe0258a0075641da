"""The implemented controller in closed loop: success probabilities and simulation (DESIGN §6).

*PDE.* With the quantized command c(q) at every node, the success probability p solves the
closed-loop backward equation

    s_c(q) (cos θ, sin θ)·∇p + ω_c(q) ∂θ p + ½ σ² ∂θθ p = 0,   p = goal data on ∂E, 0 on ∂D,

assembled by the same operator and solver as g (in the default aligned scheme the chain's jumps
follow each command's arc; in the upwind scheme the θ-drift is upwinded). Chaining legs
backwards (p_i's goal data = p_{i+1} at the same world state) gives the probability that the
whole mission succeeds. The command at a node is the quantized ω* *at that node*; the
simulated controller quantizes the interpolated ω*, which differs only within a cell of a
command boundary.

*Monte Carlo.* :func:`simulate_mission` runs the mission with a policy in the loop (commands
held between pose updates at the feedback rate, or updated every step), switching legs when
a pose update finds the robot inside the current goal disc (:func:`switch_legs`, the rule of
:meth:`~srhc_pde.controller.SwitchingController.step`); success = reaching the final goal
without crossing the current leg's walls, and a run outside its current leg's domain has failed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .errors import ArgumentError
from .feedback import node_commands
from .field import Field, FieldKind
from .grid import INTERIOR
from .legs import Leg, chained_goal, to_next_frame
from .montecarlo import advance, run_tasks, wilson_interval

__all__ = ["closed_loop_field", "mission_success_fields", "extrapolated_success", "simulate_mission", "MissionRuns",
           "switch_legs", "legs_in_goal"]


def closed_loop_field(field: Field, profile, model, goal_value=1.0, commands: np.ndarray | None = None,
                      solver: str = "auto", *, h: float | None = None, n_theta: int | None = None,
                      **solver_options) -> Field:
    """Success probability of a fixed command policy on one leg, as a Field (``g`` = p).

    Parameters
    ----------
    field : Field
        The leg's solved field (grid, labels, ω*).
    profile : RobotProfile
    model : DubinsModel
        Supplies σ (the speed and turn rate come from the commands).
    goal_value : float or callable
        Dirichlet data on the goal (chaining: the next leg's success probability).
    commands : (nx, ny, nθ) int array, optional
        Command index per node; default the quantized ω* (:func:`node_commands`).
    h, n_theta : optional
        Solve on this grid instead of the field's, each node commanded as the controller commands
        at that state (:func:`~srhc_pde.feedback.applied_commands`: the quantized *interpolated*
        ω*, the neutral command where it is undefined). The chain's sideways spread is first order
        in h, so a finer grid predicts the same controller better near walls: at h = 0.5 mm
        against 1 mm (nθ = 64), 24 instead of 22 of 30 start states inside the Monte Carlo 99 %
        interval, errors up to 0.027 instead of 0.048, at four times the unknowns and about 30 s a
        leg (``validation/closed_loop_check.py --finer 0.5:64``). Keep nθ with h: with too few
        headings for h the arcs' heading interpolation outgrows the noise and the solve warns
        (:class:`~srhc_pde.errors.HeadingResolutionWarning`; at h = 0.5 mm, nθ = 32 on 41–65 % of
        the rows, and one start state with Monte Carlo 0.013 then reads exactly 0).
    """
    from .operator import Discretization
    from .solve import make_solver

    grid, labels = field.grid, field.labels
    if h is not None or n_theta is not None:
        if commands is not None:
            raise ArgumentError("commands are given per node of the field's grid: pass commands or h / n_theta, "
                                "not both")
        grid, labels, cmd = _controller_on_grid(field, profile, h, n_theta)
    else:
        cmd = node_commands(field, profile) if commands is None else np.asarray(commands, dtype=np.int64)
    flat = cmd.ravel()
    unknowns = grid.nodes_labelled(labels, INTERIOR)
    c = flat[unknowns]
    if np.any(c < 0):
        raise ArgumentError("every interior node needs a command (ω* undefined somewhere)")
    sigma = model.sigma if model.sigma_is_constant else (lambda q: model.sigma_at(q[:, 0], q[:, 1], q[:, 2]))
    t0 = time.perf_counter()
    family = Discretization(grid, labels, profile.speeds[c], sigma, omega=profile.rates[c], goal_value=goal_value,
                            scheme=field.meta.get("scheme", "upwind"), domain=field.domain)
    system = family.system()
    assembly_s = time.perf_counter() - t0
    p, stats = make_solver(solver, **solver_options)(system.A, system.b, family=family)
    stats["assembly_s"] = assembly_s
    full = np.clip(system.full(p), 0.0, 1.0).reshape(grid.shape)
    rate = np.where(cmd >= 0, profile.rates[np.maximum(cmd, 0)], 0.0)
    meta = {"model": model.describe(), "scheme": field.meta.get("scheme"), "stats": stats, "method": "closed-loop",
            "profile": profile.name, "goal_value": float(goal_value) if not callable(goal_value) else None}
    return Field(field.domain, grid, full, rate, labels, meta, kind=FieldKind.CLOSED_LOOP)


def _controller_on_grid(field: Field, profile, h, n_theta):
    """Grid, labels and per-node command index of the controller of ``field`` on another grid."""
    from .feedback import applied_commands
    from .grid import classify_nodes
    from .pipeline import make_grid

    grid = make_grid(field.domain, field.grid.h if h is None else h, field.grid.n_theta if n_theta is None else n_theta)
    labels = classify_nodes(grid, field.domain)
    nodes = grid.nodes_labelled(labels, INTERIOR)
    cmd = np.full(grid.size, -1, dtype=np.int64)
    cmd[nodes] = applied_commands(field, profile, grid.node_states(nodes))
    return grid, labels, cmd.reshape(grid.shape)


def mission_success_fields(legs, profile, model, **solver_options) -> list[Field]:
    """Chained closed-loop success fields, last leg first solved: ``out[i]`` is P[finish the mission
    from leg i], with leg i's goal data taken from ``out[i + 1]``. ``solver_options`` (and ``h``,
    ``n_theta`` for a finer closed-loop grid) go to :func:`closed_loop_field`."""
    out: list[Field | None] = [None] * len(legs)
    for i in range(len(legs) - 1, -1, -1):
        goal = 1.0 if i == len(legs) - 1 else chained_goal(legs[i], Leg(out[i + 1], legs[i + 1].pose))
        out[i] = closed_loop_field(legs[i].field, profile, model, goal_value=goal, **solver_options)
    return out


def extrapolated_success(p_fine, p_coarse, h_fine: float, h_coarse: float):
    """Closed-loop success probabilities extrapolated to h → 0 from two grids (Richardson, first order).

    The closed-loop PDE's error near walls is first order in h (the landing interpolation's
    sideways spread; README, "Known limits"), so with the same controller solved at ``h_coarse``
    and ``h_fine`` the leading error cancels in  p_fine + (p_fine − p_coarse) / (r − 1),
    r = h_coarse / h_fine, clipped to [0, 1]. Measured on the 30 start states of
    ``validation/closed_loop_check.py`` (h = 1 and 0.5 mm): largest error against 10 000-run
    Monte Carlo 0.048 (h = 1) and 0.027 (h = 0.5) → 0.006.

    Raises
    ------
    ArgumentError
        ``h_fine`` not below ``h_coarse``.
    """
    if not 0 < h_fine < h_coarse:
        raise ArgumentError(f"extrapolation needs 0 < h_fine < h_coarse, got h_fine = {h_fine:g} mm, "
                            f"h_coarse = {h_coarse:g} mm")
    r = h_coarse / h_fine
    pf, pc = np.asarray(p_fine, float), np.asarray(p_coarse, float)
    return np.clip(pf + (pf - pc) / (r - 1.0), 0.0, 1.0)


@dataclass(frozen=True)
class MissionRuns:
    """Outcome of simulated missions.

    Attributes
    ----------
    success : (n,) bool
    legs_done : (n,) int
        Legs completed by each run.
    time_s : (n,) float
        Time of success or failure (NaN if undecided at the horizon: see :attr:`undecided`).
    p, low, high : float
        Success rate and its Wilson 95 % interval.
    trajectories : list
        For the first ``record`` runs: dicts with arrays ``t``, ``x``, ``y``, ``theta`` (world;
        NaN after the run ended), ``leg`` and ``command``, at every pose update.
    """

    success: np.ndarray
    legs_done: np.ndarray
    time_s: np.ndarray
    p: float
    low: float
    high: float
    trajectories: list
    wall_s: float

    @property
    def undecided(self) -> int:
        """Runs still going at the horizon (neither at the final goal nor out of a domain); they
        count as failures in ``p``."""
        return int(np.sum(~self.success & np.isnan(self.time_s)))


def switch_legs(legs, leg: np.ndarray, q: np.ndarray, runs: np.ndarray) -> np.ndarray:
    """A pose update's leg switches, in place, as :meth:`SwitchingController.step` does them.

    Every run in ``runs`` that is inside its current leg's goal moves to the next leg (its state
    mapped into that leg's frame), and again while it is inside the new leg's goal; a run inside
    the final goal stays on the last leg. ``leg (n,)`` and local states ``q (n, 3)`` are updated.

    Returns
    -------
    (len(runs),) bool
        The runs that are inside the final goal (the mission is done).
    """
    n_legs = len(legs)
    runs = np.asarray(runs, dtype=np.int64)
    done = np.zeros(len(runs), dtype=bool)
    pending = np.arange(len(runs))
    for _ in range(n_legs):
        r = runs[pending]
        inside = legs_in_goal(legs, leg[r], q[r])
        pending, r = pending[inside], r[inside]
        if len(r) == 0:
            break
        last = leg[r] == n_legs - 1
        done[pending[last]] = True
        pending, r = pending[~last], r[~last]
        from_leg = leg[r]  # the groups are taken before any run moves, so no run moves twice
        for li in np.unique(from_leg):
            m = r[from_leg == li]
            q[m] = to_next_frame(legs[li], legs[li + 1])(q[m])
            leg[m] = li + 1
    return done


def _run_chunk(args):
    policy, legs, model, start, n, dt, hold_s, t_max, seed, key, record = args
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))
    n_legs = len(legs)
    world = np.tile(np.asarray(start, float), (n, 1))
    leg = np.zeros(n, dtype=np.int64)
    q = legs[0].pose.to_local(world)
    status = np.full(n, -1, dtype=np.int8)
    t_end = np.full(n, np.nan)
    cmd = np.full(n, -1, dtype=np.int64)
    hold = 1 if hold_s is None else max(1, int(round(hold_s / dt)))
    n_steps = int(math.ceil(t_max / dt))
    rates, speeds = policy.profile.rates, policy.profile.speeds
    rec = min(record, n)
    traj = {"t": [], "x": [], "y": [], "theta": [], "leg": [], "command": []}
    step = 0
    while step < n_steps and np.any(status < 0):
        running = np.flatnonzero(status < 0)
        # pose update: switch legs while inside the current goal, then choose commands
        done = switch_legs(legs, leg, q, running)
        status[running[done]] = 1
        t_end[running[done]] = step * dt
        running = running[~done]
        for li in np.unique(leg[running]):
            m = running[leg[running] == li]
            c = policy.command_indices(int(li), q[m])
            cmd[m] = np.where(c < 0, policy.profile.neutral, c)
        if rec:
            w = np.array([legs[leg[i]].pose.to_world(q[i:i + 1])[0] for i in range(rec)])
            w[status[:rec] >= 0] = np.nan
            for k, v in zip(("t", "x", "y", "theta"), (np.full(rec, step * dt), w[:, 0], w[:, 1], w[:, 2])):
                traj[k].append(v)
            traj["leg"].append(leg[:rec].copy())
            traj["command"].append(np.where(status[:rec] < 0, cmd[:rec], -1))
        K = min(hold, n_steps - step)
        # one draw for every run of the chunk: run i's heading noise is row i whatever the others do
        noise = rng.standard_normal((n, K), dtype=np.float32)
        for li in np.unique(leg[running]):
            m = running[leg[running] == li]
            final = li == n_legs - 1
            q[m], res, taken = advance(q[m], rates[cmd[m]], speeds[cmd[m]], model, K, dt, rng, legs[li].field.domain,
                                       goal=bool(final), noise=noise[m])
            status[m[res == 0]] = 0
            status[m[res == 1]] = 1
            ended = res >= 0
            t_end[m[ended]] = (step + taken[ended]) * dt
        step += K
    legs_done = np.where(status == 1, n_legs, leg)
    trajectories = []
    if rec:
        arr = {k: np.array(v) for k, v in traj.items()}
        for i in range(rec):
            trajectories.append({k: arr[k][:, i] for k in arr})
    return key, status == 1, legs_done, t_end, trajectories


def legs_in_goal(legs, leg_idx: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Mask of local states ``q`` inside the goal disc of their leg."""
    out = np.zeros(len(q), dtype=bool)
    for li in np.unique(leg_idx):
        m = leg_idx == li
        out[m] = legs[li].field.domain.goal.contains(q[m, :2])
    return out


def simulate_mission(policy, legs, model, start, n_runs: int, dt: float = 0.01, hold_s: float | None = 1 / 3,
                     t_max: float | None = None, seed: int = 0, workers: int = 1, record: int = 0,
                     chunk: int = 2000, scheduler=None) -> MissionRuns:
    """Monte Carlo of a whole mission with ``policy`` in the loop.

    Parameters
    ----------
    policy
        Has ``profile`` and ``command_indices(leg, q_local (n, 3)) -> (n,)`` (e.g.
        :class:`~srhc_pde.controller.SwitchingController`); where it returns -1 the profile's
        neutral command is used.
    legs : sequence of Leg
    model : DubinsModel
        σ of the noise (speed and turn rate come from the commands).
    start : (3,) world state
    n_runs : int
    dt : float
        Integration step, s.
    hold_s : float or None
        Time between pose updates (1/3 s for 3 Hz); None updates every step (continuous feedback).
    t_max : float, optional
        Horizon, s (default 10 × the waypoint path length / slowest speed).
    seed, workers
        Results for a seed do not depend on ``workers``.
    scheduler : str or distributed.Client, optional
        Run the chunks on a Dask cluster instead (same result).
    record : int
        Keep the trajectories of the first ``record`` runs.
    """
    if int(n_runs) != n_runs or n_runs < 1:
        raise ArgumentError(f"n_runs must be an integer >= 1, got {n_runs!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ArgumentError(f"dt must be finite and > 0 s, got {dt!r}")
    if t_max is None:
        pts = [np.asarray(start[:2], float)] + [np.array(leg.goal_world()) for leg in legs]
        length = sum(float(np.hypot(*(b - a))) for a, b in zip(pts, pts[1:]))
        t_max = 10.0 * length / float(min(policy.profile.speeds))
    tasks = []
    for c, s in enumerate(range(0, int(n_runs), chunk)):
        n = min(chunk, int(n_runs) - s)
        tasks.append((policy, legs, model, tuple(start), n, dt, hold_s, t_max, seed, (c,), record if c == 0 else 0))
    t0 = time.perf_counter()
    results = sorted(run_tasks(_run_chunk, tasks, workers, scheduler), key=lambda r: r[0])
    success = np.concatenate([r[1] for r in results])
    legs_done = np.concatenate([r[2] for r in results])
    t_end = np.concatenate([r[3] for r in results])
    low, high = wilson_interval(success.sum(), len(success))
    return MissionRuns(success, legs_done, t_end, float(success.mean()), float(low), float(high),
                       results[0][4], time.perf_counter() - t0)
