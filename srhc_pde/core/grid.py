"""The (x, y, θ) grid and the classification of its nodes.

Nodes sit on the lattice ``x_i = h·(i0 + i)``, ``y_j = h·(j0 + j)`` (multiples of h, so that a
domain and its mirror image get mirrored grids) and ``θ_k = 2πk/nθ``, k = 0 … nθ−1
(periodic, no duplicated endpoint). Arrays over the grid have shape ``(nx, ny, nθ)`` in C
order: θ varies fastest, so θ-lines are contiguous and the flat index of node (i, j, k)
is ``(i·ny + j)·nθ + k``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from .errors import GridError

__all__ = ["Grid", "NodeLabel", "WALL", "INTERIOR", "GOAL", "MAX_NODES", "classify_nodes"]


class NodeLabel(enum.IntEnum):
    """What a planar node is (the values stored in field files' ``labels``)."""

    WALL = 0  #: outside D or on its boundary: g = 0
    INTERIOR = 1  #: an unknown of the PDE
    GOAL = 2  #: inside the goal disc: g = the goal value


WALL, INTERIOR, GOAL = NodeLabel.WALL, NodeLabel.INTERIOR, NodeLabel.GOAL

#: The largest grid accepted (nodes): far beyond what the solver fits in memory, and what a file
#: may claim before anything is allocated for it.
MAX_NODES = 200_000_000


@dataclass(frozen=True)
class Grid:
    """A tensor grid over a rectangle of the plane times the circle.

    Parameters
    ----------
    i0, j0 : int
        Lattice index of the first node in x and y (the node is at ``h·i0``, ``h·j0`` mm).
    nx, ny : int
        Nodes in x and y.
    h : float
        Spacing in mm.
    n_theta : int
        Headings.
    """

    i0: int
    j0: int
    nx: int
    ny: int
    h: float
    n_theta: int

    def __post_init__(self):
        if not (math.isfinite(self.h) and self.h > 0):
            raise GridError(f"grid spacing h must be finite and > 0 mm, got {self.h!r}")
        if int(self.n_theta) != self.n_theta or self.n_theta < 4:
            raise GridError(f"n_theta must be an integer >= 4, got {self.n_theta!r}")
        if self.nx < 2 or self.ny < 2:
            raise GridError(f"grid needs at least 2 nodes in x and y, got {self.nx} x {self.ny}")
        if self.nx * self.ny * self.n_theta > MAX_NODES:
            raise GridError(f"h = {self.h:g} mm with n_theta = {self.n_theta} gives {self.nx} x {self.ny} x "
                            f"{self.n_theta} nodes, over the {MAX_NODES:.0e} allowed; use a coarser grid")
        object.__setattr__(self, "h", float(self.h))
        object.__setattr__(self, "n_theta", int(self.n_theta))

    @classmethod
    def covering(cls, bounds, h: float, n_theta: int) -> "Grid":
        """The smallest lattice grid covering ``bounds = (xmin, ymin, xmax, ymax)``."""
        try:
            h = float(h)
        except (TypeError, ValueError):
            raise GridError(f"grid spacing h must be a number in mm, got {h!r}") from None
        if not (math.isfinite(h) and h > 0):
            raise GridError(f"grid spacing h must be finite and > 0 mm, got {h!r}")
        xmin, ymin, xmax, ymax = bounds
        eps = 1e-9
        i0, i1 = math.floor(xmin / h + eps), math.ceil(xmax / h - eps)
        j0, j1 = math.floor(ymin / h + eps), math.ceil(ymax / h - eps)
        return cls(i0, j0, i1 - i0 + 1, j1 - j0 + 1, h, n_theta)

    @property
    def x(self) -> np.ndarray:
        """Node x coordinates (mm), ``(nx,)``."""
        return self.h * (self.i0 + np.arange(self.nx))

    @property
    def y(self) -> np.ndarray:
        """Node y coordinates (mm), ``(ny,)``."""
        return self.h * (self.j0 + np.arange(self.ny))

    @property
    def theta(self) -> np.ndarray:
        """Headings (rad), ``(nθ,)``, θ_k = 2πk/nθ."""
        return 2 * np.pi * np.arange(self.n_theta) / self.n_theta

    @property
    def dtheta(self) -> float:
        """Heading spacing 2π/nθ (rad)."""
        return 2 * np.pi / self.n_theta

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(nx, ny, nθ)``."""
        return (self.nx, self.ny, self.n_theta)

    @property
    def size(self) -> int:
        """Number of nodes."""
        return self.nx * self.ny * self.n_theta

    def points(self) -> np.ndarray:
        """Planar node positions, ``(nx·ny, 2)``, x-major like the node arrays."""
        X, Y = np.meshgrid(self.x, self.y, indexing="ij")
        return np.column_stack([X.ravel(), Y.ravel()])

    def states(self) -> np.ndarray:
        """All node states ``(size, 3)`` (x, y, θ) in flat-index order."""
        X, Y, T = np.meshgrid(self.x, self.y, self.theta, indexing="ij")
        return np.column_stack([X.ravel(), Y.ravel(), T.ravel()])

    # -- index arithmetic: the only place that knows the flat layout -------------------------
    def unravel(self, flat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(i, j, k)`` of flat node indices."""
        ij, k = np.divmod(np.asarray(flat), self.n_theta)
        i, j = np.divmod(ij, self.ny)
        return i, j, k

    def ravel(self, i, j, k) -> np.ndarray:
        """Flat node indices of ``(i, j, k)``."""
        return (np.asarray(i) * self.ny + np.asarray(j)) * self.n_theta + np.asarray(k)

    @property
    def strides(self) -> tuple[int, int, int]:
        """Flat-index step of one node in x, y and θ (θ does not wrap: add it modulo nθ)."""
        return self.ny * self.n_theta, self.n_theta, 1

    def node_states(self, flat) -> np.ndarray:
        """States ``(n, 3)`` (x, y, θ) of flat node indices."""
        i, j, k = self.unravel(flat)
        return np.column_stack([self.x[i], self.y[j], self.theta[k]])

    def planar_index(self, flat) -> np.ndarray:
        """Index of each flat node's planar node in ``labels.ravel()`` / :meth:`points`."""
        return np.asarray(flat) // self.n_theta

    def node_labels(self, labels: np.ndarray) -> np.ndarray:
        """The planar ``labels (nx, ny)`` repeated over the headings: one label per node, ``(size,)``."""
        return np.repeat(np.asarray(labels).ravel(), self.n_theta)

    def nodes_labelled(self, labels: np.ndarray, label: int) -> np.ndarray:
        """Flat indices of the nodes with ``label`` (e.g. the unknowns: ``INTERIOR``), ascending."""
        return np.flatnonzero(self.node_labels(labels) == label)

    def cells(self, q: np.ndarray):
        """The cell of each state ``q (n, 3)``: lower-corner indices ``i, j`` (clipped to the grid,
        so states outside extrapolate from the edge cell), heading index ``k`` below θ (periodic),
        and the fractions ``tx, ty, tt`` in [0, 1] of the way to the next node.
        Non-finite coordinates must be masked by the caller."""
        fx = (q[:, 0] / self.h) - self.i0
        fy = (q[:, 1] / self.h) - self.j0
        ft = np.mod(q[:, 2], 2 * np.pi) / self.dtheta
        i = np.clip(np.floor(fx).astype(np.int64), 0, self.nx - 2)
        j = np.clip(np.floor(fy).astype(np.int64), 0, self.ny - 2)
        k = np.floor(ft).astype(np.int64) % self.n_theta
        return i, j, k, np.clip(fx - i, 0, 1), np.clip(fy - j, 0, 1), ft - np.floor(ft)

    def interpolate(self, values: np.ndarray, q: np.ndarray, cubic_theta: bool = False) -> np.ndarray:
        """The node array ``values (nx, ny, nθ)`` at states ``q (n, 3)``.

        Bilinear in (x, y); in θ linear, or with ``cubic_theta`` the 4-point Lagrange interpolation
        over headings k − 1 … k + 2 (θ is periodic, so the stencil never leaves the grid, and it is
        symmetric about the cell, so mirrored fields stay mirrored). States outside the grid
        extrapolate from its edge cell (:meth:`cells`); non-finite rows give finite garbage that
        the caller masks."""
        gr = self
        q = np.where(np.isfinite(q), q, 0.0)
        i, j, k, tx, ty, t = gr.cells(q)
        if cubic_theta:
            heading = {-1: -t * (t - 1) * (t - 2) / 6, 0: (t + 1) * (t - 1) * (t - 2) / 2,
                       1: -(t + 1) * t * (t - 2) / 2, 2: (t + 1) * t * (t - 1) / 6}
        else:
            heading = {0: 1 - t, 1: t}
        out = np.zeros(len(q))
        for di, wx in ((0, 1 - tx), (1, tx)):
            for dj, wy in ((0, 1 - ty), (1, ty)):
                w = wx * wy
                for dk, wt in heading.items():
                    out += w * wt * values[i + di, j + dj, (k + dk) % gr.n_theta]
        return out

    def resample(self, values: np.ndarray, grid: "Grid", nodes: np.ndarray | None = None) -> np.ndarray:
        """The node array ``values (nx, ny, nθ)`` of this grid at the nodes of another ``grid``
        (flat indices ``nodes``, any order; default all, flat order): bilinear in (x, y) and
        linear in θ, as :meth:`interpolate`, but with the planar weights worked out once per
        planar node of ``grid`` for all headings (an initial guess on a finer or coarser grid: a
        goal patch's 3.7 M nodes in 0.1–0.2 s, against 2.9 s for ``Field.probability`` there)."""
        nt = self.n_theta
        planar, k = np.divmod(np.arange(grid.size) if nodes is None else np.asarray(nodes), grid.n_theta)
        used = np.zeros(grid.nx * grid.ny, dtype=bool)
        used[planar] = True
        at = np.flatnonzero(used)
        i, j, _, tx, ty, _ = self.cells(np.column_stack([grid.x[at // grid.ny], grid.y[at % grid.ny],
                                                         np.zeros(len(at))]))
        rows = np.zeros((len(at), nt))  # the planar nodes in use, at every heading of this grid
        for di, wx in ((0, 1 - tx), (1, tx)):
            for dj, wy in ((0, 1 - ty), (1, ty)):
                rows += (wx * wy)[:, None] * values[i + di, j + dj]
        rows = rows.ravel()
        first = (np.cumsum(used) - 1)[planar] * nt  # each node's row
        if nt % grid.n_theta == 0:  # its headings are among this grid's
            first += k * (nt // grid.n_theta)
            return rows[first]
        ft = k * (nt / grid.n_theta)
        k0 = np.floor(ft).astype(np.int64)
        t = ft - k0
        out = (1 - t) * rows[first + k0 % nt]
        out += t * rows[first + (k0 + 1) % nt]
        return out

    def cell(self, x: float, y: float, theta: float):
        """:meth:`cells` for one state, in plain Python floats (the control loop's path), with the
        same operations, so the two agree to the last bit."""
        fx = x / self.h - self.i0
        fy = y / self.h - self.j0
        ft = (theta % (2 * math.pi)) / self.dtheta
        i = min(max(math.floor(fx), 0), self.nx - 2)
        j = min(max(math.floor(fy), 0), self.ny - 2)
        k = math.floor(ft) % self.n_theta
        return i, j, k, min(max(fx - i, 0.0), 1.0), min(max(fy - j, 0.0), 1.0), ft - math.floor(ft)

    def nearest_nodes(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(i, j, k)`` of the node nearest each state ``q (n, 3)`` (clipped to the grid)."""
        i = np.clip(np.rint(q[:, 0] / self.h - self.i0).astype(np.int64), 0, self.nx - 1)
        j = np.clip(np.rint(q[:, 1] / self.h - self.j0).astype(np.int64), 0, self.ny - 1)
        k = np.rint(np.mod(q[:, 2], 2 * np.pi) / self.dtheta).astype(np.int64) % self.n_theta
        return i, j, k

    def refined(self, factor: int = 2) -> "Grid":
        """The grid with h and 2π/nθ divided by ``factor`` over the same lattice box."""
        return Grid(self.i0 * factor, self.j0 * factor, (self.nx - 1) * factor + 1, (self.ny - 1) * factor + 1,
                    self.h / factor, self.n_theta * factor)

    def describe(self) -> dict:
        """JSON-able description."""
        return {"i0": self.i0, "j0": self.j0, "nx": self.nx, "ny": self.ny, "h": self.h, "n_theta": self.n_theta}


def classify_nodes(grid: Grid, domain) -> np.ndarray:
    """Label each planar node ``WALL`` (outside D or on ∂D), ``INTERIOR`` or ``GOAL`` (in E).

    Nodes on the goal circle itself are ``INTERIOR``: their value depends on the heading (into the
    disc it is reached at once, along or away from it not), so they are solved for rather than held
    at the goal value, which would make every lattice line tangent to the disc a certain hit.

    Returns
    -------
    (nx, ny) int8 array
    """
    pts = grid.points()
    inside = domain.region.contains(pts)
    # nodes on the boundary (to round-off) belong to ∂D, where g = 0
    on_edge = np.zeros_like(inside)
    on_edge[inside] = domain.region.distance_to_boundary(pts[inside]) <= 1e-9 * grid.h
    inside &= ~on_edge
    labels = np.full(len(pts), WALL, dtype=np.int8)
    labels[inside] = INTERIOR
    labels[inside & domain.goal.contains(pts) & ~domain.goal.on_circle(pts)] = GOAL
    return labels.reshape(grid.nx, grid.ny)
