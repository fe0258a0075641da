"""Orderings of the unknowns for transport sweeps: Gauss–Seidel passes that follow the direction
of motion, so the chain's jumps (downstream) are mostly already updated when a row is visited.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..core.errors import ArgumentError
from ..core.grid import Grid

__all__ = ["sweep_orderings", "quadrant_ordering", "quadrant_layout", "SweepLayout", "MultigridFamily", "HeadingLevels"]


def sweep_orderings(grid: Grid, unknowns: np.ndarray) -> list[np.ndarray]:
    """Extra unknown orderings for transport sweeps: the lattice order with y reversed.

    The natural order (x, then y, then θ, ascending) sweeps forward for headings with
    cos θ < 0, sin θ < 0 and backward for cos θ > 0, sin θ > 0; the y-reversed order covers
    the two other quadrants. Returns permutations ``perm`` (new position → unknown index).
    """
    i, j, k = grid.unravel(unknowns)
    return [np.argsort(grid.ravel(i, grid.ny - 1 - j, k), kind="stable")]


@dataclass(frozen=True, eq=False)
class SweepLayout:
    """Where the unknowns of one heading level sit in its system's order, without an n-long
    permutation: group ``g`` holds positions ``bounds[g]:bounds[g + 1]``, a ``(P, len(heads[g]))``
    block of the interior planar nodes (rows, in the planar order ``planar(g)``: ranks) by the
    group's headings ``heads[g]`` (θ fastest).

    The quadrant order (:func:`quadrant_layout`) has four groups over two planar orders (natural
    and y reversed); the flat order (:meth:`flat`: planar node major, θ fastest) one group of all
    headings. The angular multigrid restricts and prolongs between levels block by block
    (:meth:`gather`), so that no n-long permutation or reordered copy of a vector is needed.

    Attributes
    ----------
    n_theta : int
    heads : tuple of int arrays
        Each group's headings, in their order within a block row.
    orders : tuple
        Each group's planar order, ``(P,)`` ranks, or None for the natural order (``arange(P)``).
    bounds : (groups + 1,) int array
    forward : (groups,) bool array
        Sweep direction of each group.
    planar_nodes : int
        P.
    """

    n_theta: int
    heads: tuple
    orders: tuple
    bounds: np.ndarray
    forward: np.ndarray
    planar_nodes: int

    @classmethod
    def flat(cls, planar_nodes: int, n_theta: int) -> "SweepLayout":
        """The flat order: planar node major (ranks ascending), θ fastest."""
        return cls(n_theta, (np.arange(n_theta),), (None,), np.array([0, planar_nodes * n_theta]), np.array([True]),
                   planar_nodes)

    @property
    def size(self) -> int:
        return int(self.bounds[-1])

    def planar(self, g: int) -> np.ndarray:
        """Group ``g``'s planar nodes (ranks) in its order."""
        order = self.orders[g]
        return np.arange(self.planar_nodes) if order is None else order

    @property
    def perm(self) -> np.ndarray:
        """Position → unknown number ``rank·nθ + k`` (n long: built on each call)."""
        return np.concatenate([(self.planar(g)[:, None] * self.n_theta + h[None, :]).ravel()
                               for g, h in enumerate(self.heads)])

    def block(self, v: np.ndarray, g: int) -> np.ndarray:
        """Group ``g``'s part of ``v`` (this layout's order) as its ``(P, len(heads[g]))`` block (a view)."""
        return v[self.bounds[g]:self.bounds[g + 1]].reshape(self.planar_nodes, len(self.heads[g]))

    @functools.cached_property
    def _where(self):
        group, column = np.empty(self.n_theta, dtype=np.int64), np.empty(self.n_theta, dtype=np.int64)
        for g, h in enumerate(self.heads):
            group[h], column[h] = g, np.arange(len(h))
        inverse = tuple(None if o is None else np.argsort(o) for o in self.orders)
        return group, column, inverse

    def gather(self, v: np.ndarray, headings: np.ndarray, order: np.ndarray | None) -> np.ndarray:
        """``v`` (this layout's order) at ``headings`` of every planar node: ``(P, len(headings))``,
        its rows in the planar order ``order`` (ranks; None: natural)."""
        group, column, inverse = self._where
        out = np.empty((self.planar_nodes, len(headings)), dtype=v.dtype)
        g_of = group[headings]
        for g in np.unique(g_of):
            sel = np.flatnonzero(g_of == g)
            vals = self.block(v, g)[:, column[headings[sel]]]
            mine = self.orders[g]
            if mine is not order:  # rows from this group's planar order to ``order``
                rows = inverse[g] if order is None else order if mine is None else inverse[g][order]
                vals = vals[rows]
            out[:, sel] = vals
        return out


def quadrant_layout(grid: Grid, unknowns: np.ndarray) -> SweepLayout:
    """The quadrant order of the interior unknowns (flat order, every planar node carrying all
    headings), in which a single Gauss–Seidel pass sweeps every heading downstream.

    Unknowns are grouped by heading quadrant; each group is ordered so that a forward (or
    backward) pass over it visits the nodes in the direction of motion: (−,−) natural order
    forward, (+,+) natural backward, (−,+) y-reversed forward, (+,−) y-reversed backward.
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
    reverse = np.argsort(i * grid.ny + (grid.ny - 1 - j), kind="stable")  # y reversed
    heads = tuple(np.flatnonzero(group == g) for g in range(4))
    bounds = np.concatenate([[0], np.cumsum([len(planar) * len(h) for h in heads])])
    return SweepLayout(nt, heads, (None, None, reverse, reverse), bounds, np.array([True, False, True, False]),
                       len(planar))


def quadrant_ordering(grid: Grid, unknowns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`quadrant_layout` as a permutation.

    Returns
    -------
    perm : (n,) int
        New position → unknown index.
    bounds : (5,) int
        Row ranges of the four groups in the new order.
    forward : (4,) bool
        Sweep direction of each group.
    """
    layout = quadrant_layout(grid, unknowns)
    return layout.perm, layout.bounds, layout.forward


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

    def operator(self, n_theta: int, dtype=np.float32):
        """A coarse level's matrix in ``dtype`` (the multigrid keeps only it)."""

    def quadrant_ordering(self, n_theta: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def orderings(self, n_theta: int | None = None) -> list[np.ndarray]: ...

    def natural(self, n_theta: int, v: np.ndarray) -> np.ndarray:
        """A vector over the level's unknowns (its system's order) in flat order (planar node major, θ fastest)."""

    def layout(self, n_theta: int, v: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`natural`."""

    def vector_layout(self, n_theta: int) -> SweepLayout:
        """Where the level's unknowns sit in its system's order."""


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

    def operator(self, n_theta: int, dtype=np.float32):
        """The level's matrix in ``dtype``, for a coarse multigrid level (which only preconditions:
        its precision does not change the solution, only, slightly, each correction).
        :class:`~srhc_pde.numerics.assembly.Discretization` assembles it without keeping the rest of its system."""
        return self.system(n_theta).A.astype(dtype, copy=False)

    def sweep_order(self, n_theta: int | None = None) -> SweepLayout | None:
        """The :func:`quadrant_layout` of the level's unknowns when its system is written in that
        order; None (here) when it is in flat order. Subclasses whose systems come in sweep order
        override it."""
        return None

    def vector_layout(self, n_theta: int) -> SweepLayout:
        """Where the level's unknowns sit in its system's order: its sweep order, or the flat order."""
        order = self.sweep_order(n_theta)
        if order is not None:
            return order
        nt = self.level(n_theta)
        flat = self.__dict__.setdefault("_flat_layouts", {})  # (asked for twice a V-cycle)
        if nt not in flat:
            planar = len(self.level_unknowns(self.n_theta)) // self.n_theta  # the same planar nodes at every level
            flat[nt] = SweepLayout.flat(planar, nt)
        return flat[nt]

    def natural(self, n_theta: int, v: np.ndarray) -> np.ndarray:
        """``v`` over the level's unknowns (its system's order) in flat order (planar node major, θ fastest)."""
        order = self.sweep_order(n_theta)
        if order is None:
            return v
        out = np.empty_like(v)
        out[order.perm] = v
        return out

    def layout(self, n_theta: int, v: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`natural`: ``v`` in flat order to the level system's order."""
        order = self.sweep_order(n_theta)
        return v if order is None else v[order.perm]

    def quadrant_ordering(self, n_theta: int | None = None):
        """:func:`quadrant_ordering` of the level at ``n_theta`` (default: the grid's); the identity
        for a system already in that order."""
        nt = self.level(n_theta)
        order = self.sweep_order(nt)
        if order is not None:
            return np.arange(order.size), order.bounds, order.forward
        cache = self.__dict__.setdefault("_quadrant_orderings", {})
        if nt not in cache:
            cache[nt] = quadrant_ordering(dataclasses.replace(self.grid, n_theta=nt), self.level_unknowns(nt))
        return cache[nt]

    def orderings(self, n_theta: int | None = None) -> list[np.ndarray]:
        """Sweep orderings (:func:`sweep_orderings`) of the level at ``n_theta``."""
        nt = self.level(n_theta)
        return sweep_orderings(dataclasses.replace(self.grid, n_theta=nt), self.level_unknowns(nt))
