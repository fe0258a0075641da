"""Orderings of the unknowns for transport sweeps: Gauss–Seidel passes that follow the direction
of motion, so the chain's jumps (downstream) are mostly already updated when a row is visited.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from ..core.errors import ArgumentError
from ..core.grid import Grid

__all__ = ["sweep_orderings", "quadrant_ordering", "MultigridFamily", "HeadingLevels"]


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


class MultigridFamily(Protocol):
    """One problem at its own and at coarser heading resolutions: what the angular multigrid
    (:class:`~srhc_pde.numerics.sweeps.AngularMultigrid`) and the sweep preconditioner need.

    Implemented by :class:`~srhc_pde.numerics.assembly.Discretization` (one set of coefficients)
    and :class:`~srhc_pde.numerics.policy.PolicySystems` (a policy over the commands), both
    through :class:`HeadingLevels`.
    """

    grid: Grid

    @property
    def n_theta(self) -> int: ...

    def system(self, n_theta: int | None = None):
        """The assembled :class:`~srhc_pde.numerics.assembly.LinearSystem` at ``n_theta`` headings."""

    def quadrant_ordering(self, n_theta: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def orderings(self, n_theta: int | None = None) -> list[np.ndarray]: ...

    def natural(self, n_theta: int, v: np.ndarray) -> np.ndarray:
        """A vector over the level's unknowns (its system's order) in flat order (planar node major, θ fastest)."""

    def layout(self, n_theta: int, v: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`natural`."""

    def add_layout(self, n_theta: int, x: np.ndarray, v: np.ndarray) -> None:
        """``x += layout(n_theta, v)``, in place."""


class HeadingLevels:
    """The orderings of a :class:`MultigridFamily`, from the unknowns of each level (computed once
    per level). Subclasses set ``grid`` and define ``system(n_theta)``, and may override
    :meth:`level_unknowns` when the unknowns are known without assembling the level's system."""

    grid: Grid

    @property
    def n_theta(self) -> int:
        return self.grid.n_theta

    def level(self, n_theta: int | None) -> int:
        """``n_theta``, or the grid's own heading count for None."""
        return self.grid.n_theta if n_theta is None else int(n_theta)

    def level_unknowns(self, n_theta: int) -> np.ndarray:
        return self.system(n_theta).unknowns

    def sweep_order(self, n_theta: int | None = None):
        """``(perm, bounds, forward)`` of :func:`quadrant_ordering` when the level's system is
        written in that order (``perm``: position → unknown number in flat order); None (here)
        when it is in flat order. Subclasses whose systems come in sweep order override it."""
        return None

    def natural(self, n_theta: int, v: np.ndarray) -> np.ndarray:
        """``v`` over the level's unknowns (its system's order) in flat order (planar node major, θ fastest)."""
        order = self.sweep_order(n_theta)
        if order is None:
            return v
        out = np.empty_like(v)
        out[order[0]] = v
        return out

    def layout(self, n_theta: int, v: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`natural`: ``v`` in flat order to the level system's order."""
        order = self.sweep_order(n_theta)
        return v if order is None else v[order[0]]

    def add_layout(self, n_theta: int, x: np.ndarray, v: np.ndarray, piece: int = 1 << 18) -> None:
        """``x += layout(n_theta, v)`` in place, gathered ``piece`` entries at a time (no
        temporary as long as ``x``)."""
        order = self.sweep_order(n_theta)
        if order is None:
            x += v
            return
        perm = order[0]
        buf = np.empty(min(piece, len(x)))
        for lo in range(0, len(x), piece):
            hi = min(lo + piece, len(x))
            x[lo:hi] += np.take(v, perm[lo:hi], out=buf[:hi - lo], mode="clip")  # ("raise" buffers)

    def quadrant_ordering(self, n_theta: int | None = None):
        """:func:`quadrant_ordering` of the level at ``n_theta`` (default: the grid's); the identity
        for a system already in that order."""
        nt = self.level(n_theta)
        order = self.sweep_order(nt)
        if order is not None:
            return np.arange(order[1][-1]), order[1], order[2]
        cache = self.__dict__.setdefault("_quadrant_orderings", {})
        if nt not in cache:
            cache[nt] = quadrant_ordering(dataclasses.replace(self.grid, n_theta=nt), self.level_unknowns(nt))
        return cache[nt]

    def orderings(self, n_theta: int | None = None) -> list[np.ndarray]:
        """Sweep orderings (:func:`sweep_orderings`) of the level at ``n_theta``."""
        nt = self.level(n_theta)
        return sweep_orderings(dataclasses.replace(self.grid, n_theta=nt), self.level_unknowns(nt))
