"""Figures (matplotlib is imported here only, with the non-interactive Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .core.field import Field
from .core.files import atomic_write

__all__ = ["plot_field_slices", "plot_mission_run", "plot_mission_fan", "plot_identification", "plot_plan"]


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> Path:
    """Write ``fig`` as a PNG at ``path`` (atomically: whole or not at all) and close it."""
    path = Path(path)
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    finally:
        pyplot().close(fig)
    return path


def _outline(ax, domain):
    for loop in domain.region.loops:
        closed = np.vstack([loop, loop[:1]])
        ax.plot(closed[:, 0], closed[:, 1], "k-", lw=1.5)
    t = np.linspace(0, 2 * np.pi, 100)
    cx, cy = domain.goal.center
    ax.plot(cx + domain.goal.radius * np.cos(t), cy + domain.goal.radius * np.sin(t), "w--", lw=1)


def plot_field_slices(field: Field, path, headings_deg=(0.0, 90.0, -90.0), omega: bool = True,
                      commands: list | None = None) -> Path:
    """g (and ω*) on (x, y) slices at fixed headings, the layout of the paper's Figure 4.

    Parameters
    ----------
    field : Field
    path : str or Path
        Output PNG (written atomically).
    headings_deg : sequence of float
        Headings of the slices, degrees.
    omega : bool
        Add a second row with ω* (rad/s), or for a best-policy field the optimal command map.
    commands : list of str, optional
        Command names for the map's legend (default: indices).
    """
    plt = pyplot()
    gr = field.grid
    X, Y = np.meshgrid(gr.x, gr.y, indexing="ij")
    rows = 2 if omega else 1
    fig, axes = plt.subplots(rows, len(headings_deg), figsize=(4.2 * len(headings_deg), 3.6 * rows),
                             squeeze=False, constrained_layout=True)
    for col, hd in enumerate(headings_deg):
        q = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, np.radians(hd))])
        g = field.probability(q).reshape(X.shape)
        ax = axes[0, col]
        im = ax.pcolormesh(X, Y, g, vmin=0, vmax=1, cmap="viridis", shading="auto")
        _outline(ax, field.domain)
        ax.set_title(f"{field.domain.name}: g at θ = {hd:g}°")
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        fig.colorbar(im, ax=ax, shrink=0.8)
        if omega and field.policy is not None:  # best-policy field: the optimal command map
            cmd = field.command(q).reshape(X.shape).astype(float)
            cmd[cmd < 0] = np.nan
            names = commands or [str(i) for i in range(int(np.nanmax(cmd)) + 1)]
            ax = axes[1, col]
            im = ax.pcolormesh(X, Y, np.ma.masked_invalid(cmd), vmin=-0.5, vmax=len(names) - 0.5,
                               cmap=plt.get_cmap("coolwarm", len(names)), shading="auto")
            _outline(ax, field.domain)
            ax.set_title(f"optimal command at θ = {hd:g}°")
            ax.set_aspect("equal")
            ax.set_xlabel("x (mm)")
            cb = fig.colorbar(im, ax=ax, shrink=0.8, ticks=range(len(names)))
            cb.ax.set_yticklabels(names, fontsize=7)
        elif omega:
            w = field.omega(q).reshape(X.shape)
            lim = max(0.2, float(np.nanpercentile(np.abs(w), 95)) if np.isfinite(w).any() else 0.2)
            ax = axes[1, col]
            im = ax.pcolormesh(X, Y, np.ma.masked_invalid(w), vmin=-lim, vmax=lim, cmap="RdBu_r", shading="auto")
            _outline(ax, field.domain)
            ax.set_title(f"ω* (rad/s) at θ = {hd:g}°")
            ax.set_aspect("equal")
            ax.set_xlabel("x (mm)")
            fig.colorbar(im, ax=ax, shrink=0.8)
    return save_figure(fig, path)


def _course(ax, legs, waypoints):
    """Domains, goal discs and waypoints; the axes keep to the course's extent (runs that wander
    beyond it are cut at its edge, not allowed to zoom the figure out)."""
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for leg in legs:
        dom = leg.field.domain
        for loop in dom.region.loops:
            w = leg.pose.points_to_world(np.vstack([loop, loop[:1]]))
            ax.plot(w[:, 0], w[:, 1], "k-", lw=1.0, alpha=0.6)
            lo, hi = np.minimum(lo, w.min(axis=0)), np.maximum(hi, w.max(axis=0))
        cx, cy = leg.goal_world()
        t = np.linspace(0, 2 * np.pi, 60)
        r = dom.goal.radius
        ax.plot(cx + r * np.cos(t), cy + r * np.sin(t), "r:", lw=0.8)
    ax.plot(waypoints[:, 0], waypoints[:, 1], "r*", ms=9, label="waypoints")
    pad = 0.03 * float(np.max(hi - lo))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_autoscale_on(False)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")


def plot_mission_run(legs, waypoints, run: dict, profile, path, title: str = "") -> Path:
    """The paper's Figure 5 for one simulated run: the path over the course (domains, goal discs,
    waypoints), the motor gains against time, and x, y and θ against time."""
    plt = pyplot()
    fig = plt.figure(figsize=(12, 7), constrained_layout=True)
    gs = fig.add_gridspec(3, 2, width_ratios=[1.5, 1])
    ax = fig.add_subplot(gs[:, 0])
    _course(ax, legs, waypoints)
    ok = np.isfinite(run["x"])
    ax.plot(run["x"][ok], run["y"][ok], "b-", lw=1.5, label="path")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "path over the course")
    t = run["t"][ok]
    cmd = run["command"][ok]
    gains = np.array([profile.commands[c].gains if c >= 0 else profile.stop_gains for c in cmd], float)
    a1 = fig.add_subplot(gs[0, 1])
    a1.step(t, gains[:, 0], where="post", label="left")
    a1.step(t, gains[:, 1], where="post", label="right")
    a1.set_ylabel("motor gain")
    a1.legend(fontsize=8)
    a2 = fig.add_subplot(gs[1, 1], sharex=a1)
    a2.plot(t, run["x"][ok], label="x")
    a2.plot(t, run["y"][ok], label="y")
    a2.set_ylabel("mm")
    a2.legend(fontsize=8)
    a3 = fig.add_subplot(gs[2, 1], sharex=a1)
    a3.plot(t, np.degrees(run["theta"][ok]), "g-")
    a3.set_ylabel("θ (deg)")
    a3.set_xlabel("t (s)")
    return save_figure(fig, path)


def plot_mission_fan(legs, waypoints, runs: list, success, path, title: str = "") -> Path:
    """Simulated trajectories over the course, successes in blue and failures in red."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 5), constrained_layout=True)
    _course(ax, legs, waypoints)
    for run, ok in zip(runs, success):
        m = np.isfinite(run["x"])
        ax.plot(run["x"][m], run["y"][m], "-", color="tab:blue" if ok else "tab:red", lw=0.6, alpha=0.5)
    ax.set_title(title or f"{len(runs)} simulated runs (blue: success, red: failure)")
    return save_figure(fig, path)


def plot_identification(runs, res, path, seed: int = 0) -> Path:
    """The paper's Figure 1: observed open-loop paths against simulated sample paths of the
    identified model, one panel per command label, each path shifted to start at the origin
    heading +x."""
    from .core.model import DubinsModel
    from .montecarlo.paths import simulate_open_loop

    plt = pyplot()
    labels = sorted({r.label for r in runs})
    fig, axes = plt.subplots(1, len(labels), figsize=(4.5 * len(labels), 4.2), squeeze=False, constrained_layout=True)
    rng = np.random.default_rng(seed)
    model = DubinsModel(res.v, res.sigma)
    for ax, lab in zip(axes[0], labels):
        mine = [r for r in runs if r.label == lab]
        dur = float(np.median([r.t[-1] - r.t[0] for r in mine]))
        c = res.commands[lab]
        t, q = simulate_open_loop(np.zeros((len(mine), 3)), c["rate"], c["speed"], model, dur, rng, sample_dt=0.1)
        for k in range(len(mine)):
            ax.plot(q[k, :, 0], q[k, :, 1], color="tab:orange", lw=0.8, alpha=0.7, label="simulated" if k == 0 else None)
        for k, r in enumerate(mine):
            ph = r.theta[0]
            dx, dy = r.x - r.x[0], r.y - r.y[0]
            ax.plot(np.cos(ph) * dx + np.sin(ph) * dy, -np.sin(ph) * dx + np.cos(ph) * dy, color="tab:blue", lw=0.8,
                    alpha=0.7, label="observed" if k == 0 else None)
        ax.set_aspect("equal")
        ax.set_title(f"{lab}: rate {c['rate']:.3f} rad/s, {c['speed']:.1f} mm/s")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_plan(plan, legs, runs: list, success, path, title: str = "") -> Path:
    """A planned mission: the arena's free space (walls and obstacles), the reference path, the
    waypoints and goal discs, the leg domains, and simulated runs (blue: success, red: failure)."""
    plt = pyplot()
    x0, y0, x1, y1 = plan.arena.bounds
    fig, ax = plt.subplots(figsize=(10, 10 * max(0.3, (y1 - y0) / max(x1 - x0, 1e-9))), constrained_layout=True)
    ax.set_facecolor("0.6")  # walls and obstacles dark, the free space light
    for poly in getattr(plan.arena.free, "geoms", [plan.arena.free]):  # a Polygon or MultiPolygon
        for k, ring in enumerate((poly.exterior, *poly.interiors)):
            xy = np.asarray(ring.coords)
            ax.fill(xy[:, 0], xy[:, 1], color="white" if k == 0 else "0.6", zorder=0)
            ax.plot(xy[:, 0], xy[:, 1], "k-", lw=1.2, zorder=1)
    cmap = plt.get_cmap("tab10")
    for i, dom in enumerate(plan.domains):
        for loop in dom.region.loops:
            xy = np.vstack([loop, loop[:1]])
            ax.plot(xy[:, 0], xy[:, 1], "-", color=cmap(i % 10), lw=0.9, alpha=0.8, zorder=2)
        t = np.linspace(0, 2 * np.pi, 60)
        cx, cy = dom.goal.center
        ax.plot(cx + dom.goal.radius * np.cos(t), cy + dom.goal.radius * np.sin(t), "r:", lw=0.9, zorder=3)
    for run, ok in zip(runs, success):
        m = np.isfinite(run["x"])
        ax.plot(run["x"][m], run["y"][m], "-", color="tab:blue" if ok else "tab:red", lw=0.5, alpha=0.5, zorder=4)
    ax.plot(plan.path[:, 0], plan.path[:, 1], "k--", lw=1.0, label="reference path", zorder=5)
    ax.plot(plan.waypoints[:, 0], plan.waypoints[:, 1], "r*", ms=9, label="waypoints", zorder=6)
    ax.set_xlim(x0 - 10, x1 + 10)
    ax.set_ylim(y0 - 10, y1 + 10)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or f"{plan.arena.name}: {len(plan.domains)} legs")
    return save_figure(fig, path)

