"""Orderings of the unknowns for transport sweeps: Gauss–Seidel passes that follow the direction
of motion, so the chain's jumps (downstream) are mostly already updated when a row is visited.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import ArgumentError
from ..core.grid import Grid

__all__ = ["sweep_orderings", "quadrant_ordering"]


def sweep_orderings(grid: Grid, unknowns: np.ndarray) -> list[np.ndarray]:
    """Extra unknown orderings for transport sweeps: the lattice order with y reversed.

    The natural order (x, then y, then θ, ascending) sweeps forward for headings with
    cos θ < 0, sin θ < 0 and backward for cos θ > 0, sin θ > 0; the y-reversed order covers
    the two other quadrants. Returns permutations ``perm`` (new position → unknown index).
    """
    i, j, k = grid.unravel(unknowns)
    return [np.argsort(grid.ravel(i, grid.ny - 1 - j, k), kind="stable")]


def quadrant_ordering(grid: Grid, unknowns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One ordering in which a single Gauss–Seidel pass sweeps every heading downstream.

    Unknowns are grouped by heading quadrant; each group is ordered so that a forward (or
    backward) pass over it visits the nodes in the direction of motion: (−,−) natural order
    forward, (+,+) natural backward, (−,+) y-reversed forward, (+,−) y-reversed backward.

    Returns
    -------
    perm : (n,) int
        New position → unknown index.
    bounds : (5,) int
        Row ranges of the four groups in the new order.
    forward : (4,) bool
        Sweep direction of each group.
    """
    nt = grid.n_theta
    c, s = np.cos(grid.theta), np.sin(grid.theta)
    east, north = c >= -1e-12, s >= -1e-12  # the schemes' own sign convention for cos, sin = 0
    group = np.where(~east & ~north, 0, np.where(east & north, 1, np.where(~east & north, 2, 3)))  # per heading
    # every interior planar node carries all headings, so an order of the planar nodes and of the
    # headings gives the order of the unknowns (no sort over all of them)
    planar = np.asarray(unknowns[::nt]) // nt
    if len(planar) * nt != len(unknowns):
        raise ArgumentError("quadrant_ordering needs every heading of each interior planar node")
    i, j = np.divmod(planar, grid.ny)
    orders = (np.arange(len(planar)), np.argsort(i * grid.ny + (grid.ny - 1 - j), kind="stable"))  # natural, y reversed
    parts = [(orders[g >= 2][:, None] * nt + np.flatnonzero(group == g)[None, :]).ravel() for g in range(4)]
    perm = np.concatenate(parts)
    bounds = np.concatenate([[0], np.cumsum([len(q) for q in parts])])
    return perm, bounds, np.array([True, False, True, False])
