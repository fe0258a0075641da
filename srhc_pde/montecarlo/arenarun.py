"""One simulated run of any controller through an arena, judged against the true geometry.

:func:`fly_in_arena` steps a controller (``step(x, y, theta, t) -> Command``: a
:class:`~srhc_pde.core.controller.SwitchingController`, or a re-planning controller) at the
feedback rate and moves the stochastic Dubins car between pose updates with the command's
achieved rate and speed (Euler–Maruyama, ``dt``). A run fails when the tracked point leaves the
free space (touches a wall or an obstacle, checked at every step of the motion), when the
controller ends it (``controller.ended``), or at ``t_max``; it succeeds when the controller
reports the final goal. Seconds a step spent re-planning (``Command.replan_s``) pass with the
robot standing still, as do Stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["RunOutcome", "fly_in_arena"]


@dataclass(frozen=True)
class RunOutcome:
    """How one run ended.

    Attributes
    ----------
    success : bool
    time_s : float
        Simulated time at the end (re-planning and stops included).
    reason : str
        ``"goal"``, ``"touched"`` (the tracked point left the free space), ``"ended: …"`` (the
        controller's own verdict), ``"stopped: …"`` (with ``end_on_stop``) or ``"timeout"``.
    replan_s : float
        Total seconds the controller spent re-planning inside ``step``.
    stops : int
        Pose updates answered with Stop.
    path : (k, 3) array
        The pose at every update.
    """

    success: bool
    time_s: float
    reason: str
    replan_s: float
    stops: int
    path: np.ndarray = field(repr=False)


def fly_in_arena(controller, start, sigma: float, free, hold_s: float, rng, t_max: float, dt: float = 0.01,
                 on_step=None, end_on_stop: bool = False) -> RunOutcome:
    """Fly ``controller`` from ``start`` ``(x, y, θ)`` with heading noise ``sigma`` (rad/√s) in the
    free space ``free`` (a shapely geometry, or a callable giving the geometry now).

    ``end_on_stop``: a Stop ends the run as a failure (``"stopped: <reason>"``), for a controller
    that never re-plans (a plain SwitchingController stops for good when the robot leaves its leg).

    ``on_step(t, pose, command)``, optional, runs after every pose update (a benchmark adds an
    obstacle there, say); the free space is read again after it.
    """
    import shapely

    q = np.array(start, float)
    t, replan_s, stops = 0.0, 0.0, 0
    k = max(1, int(round(hold_s / dt)))
    sq = sigma * math.sqrt(dt)
    path = []

    def free_now():
        geom = free() if callable(free) else free
        shapely.prepare(geom)
        return geom

    geom = free_now()
    while True:
        path.append(q.copy())
        cmd = controller.step(q[0], q[1], q[2], t)
        if on_step is not None:
            on_step(t, q.copy(), cmd)
            geom = free_now()
        t += cmd.replan_s
        replan_s += cmd.replan_s
        if cmd.done:
            return RunOutcome(True, t, "goal", replan_s, stops, np.array(path))
        ended = getattr(controller, "ended", "")
        if ended:
            return RunOutcome(False, t, f"ended: {ended}", replan_s, stops, np.array(path))
        if t >= t_max:
            return RunOutcome(False, t, "timeout", replan_s, stops, np.array(path))
        if cmd.index < 0:  # Stop: the robot stands still until the next pose update
            if end_on_stop:
                return RunOutcome(False, t, f"stopped: {cmd.reason}", replan_s, stops, np.array(path))
            stops += 1
            t += hold_s
            continue
        dth = cmd.rate * dt + sq * rng.standard_normal(k)
        theta = q[2] + np.concatenate([[0.0], np.cumsum(dth)])
        xs = q[0] + np.cumsum(cmd.speed * dt * np.cos(theta[:-1]))
        ys = q[1] + np.cumsum(cmd.speed * dt * np.sin(theta[:-1]))
        inside = shapely.contains_xy(geom, xs, ys)
        if not inside.all():
            n = int(np.argmin(inside))
            path.append(np.array([xs[n], ys[n], theta[n + 1]]))
            return RunOutcome(False, t + (n + 1) * dt, "touched", replan_s, stops, np.array(path))
        q = np.array([xs[-1], ys[-1], theta[-1]])
        t += k * dt
