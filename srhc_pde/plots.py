"""Figures (matplotlib is imported here only, with the non-interactive Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .field import Field, atomic_write

__all__ = ["plot_field_slices"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _outline(ax, domain):
    for loop in domain.region.loops:
        closed = np.vstack([loop, loop[:1]])
        ax.plot(closed[:, 0], closed[:, 1], "k-", lw=1.5)
    t = np.linspace(0, 2 * np.pi, 100)
    cx, cy = domain.goal.center
    ax.plot(cx + domain.goal.radius * np.cos(t), cy + domain.goal.radius * np.sin(t), "w--", lw=1)


def plot_field_slices(field: Field, path, headings_deg=(0.0, 90.0, -90.0), omega: bool = True) -> Path:
    """g (and ω*) on (x, y) slices at fixed headings, the layout of the paper's Figure 4.

    Parameters
    ----------
    field : Field
    path : str or Path
        Output PNG (written atomically).
    headings_deg : sequence of float
        Headings of the slices, degrees.
    omega : bool
        Add a second row with ω* (rad/s).
    """
    plt = _pyplot()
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
        if omega:
            w = field.omega(q).reshape(X.shape)
            lim = max(0.2, float(np.nanpercentile(np.abs(w), 95)) if np.isfinite(w).any() else 0.2)
            ax = axes[1, col]
            im = ax.pcolormesh(X, Y, np.ma.masked_invalid(w), vmin=-lim, vmax=lim, cmap="RdBu_r", shading="auto")
            _outline(ax, field.domain)
            ax.set_title(f"ω* (rad/s) at θ = {hd:g}°")
            ax.set_aspect("equal")
            ax.set_xlabel("x (mm)")
            fig.colorbar(im, ax=ax, shrink=0.8)
    path = Path(path)
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return path
