"""The mission Monte Carlo: a policy in the loop over a mission's legs (DESIGN §6).

:func:`simulate_mission` runs the mission with a policy in the loop (commands held between pose
updates at the feedback rate, or updated every step), switching legs when a pose update finds
the robot inside the current goal disc (:func:`switch_legs`, the rule of
:meth:`~srhc_pde.core.controller.SwitchingController.step`); success = reaching the final goal
without crossing the current leg's walls, and a run outside its current leg's domain has failed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..core.errors import ArgumentError
from ..core.legs import to_next_frame
from ..parallel import run_tasks
from .paths import advance
from .statistics import wilson_interval

__all__ = ["simulate_mission", "MissionRuns", "switch_legs", "legs_in_goal"]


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
        :class:`~srhc_pde.core.controller.SwitchingController`); where it returns -1 the profile's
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
