"""Monotone discretization of the backward Kolmogorov operator (DESIGN §2–§3).

For the generator  L p = s(q)(cos θ, sin θ)·∇p + ω(q) ∂θ p + ½ σ(q)² ∂θθ p  on (D \\ E) × S¹,
p = goal value on E, p = 0 outside D, every scheme here writes each interior row as

    Σ_j r_j (p_j − p_i) = 0,    r_j ≥ 0,

the generator of a continuous-time Markov chain on the nodes (Kushner–Dupuis). The
matrix is then an M-matrix with zero row sums before the Dirichlet nodes are eliminated,
the discrete maximum principle holds, and the discrete solution is exactly the probability
that the chain reaches the goal before the walls.

A *scheme* is a function ``scheme(grid, labels, unknowns, *, speed, sigma, omega, domain) -> Stencil``
that returns the jump rates out of every interior node. Schemes are chosen by name from
:data:`SCHEMES`; coefficients (speed, θ-drift, noise) and the goal's Dirichlet data are inputs,
so the same assembly serves the uncontrolled field, closed-loop solves and chained missions.

Schemes
-------
``upwind``
    Axis-split first-order upwinding: the x jump goes to the neighbour in the direction of
    sign(cos θ) at rate s|cos θ|/h, likewise y; θ uses the central second difference
    (rate σ²/(2Δθ²) to each neighbour); a θ-drift ω (closed loop) enters by Scharfetter–Gummel
    exponential fitting (:func:`theta_rates`), monotone for any ω. Consistent to first order in h
    (second order in Δθ where ω = 0); walls and goal are the staircase of node labels.
``aligned`` (the default, :mod:`srhc_pde.numerics.aligned`)
    Jumps along each heading's arc to where it crosses the next grid line, interpolated there,
    with the walls and the goal circle found on the arcs themselves (not on the node staircase).
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from dataclasses import dataclass
from typing import Callable, Union

import numpy as np
import scipy.sparse as sp

from ..core.errors import ArgumentError, GridError, heading_warnings
from ..core.grid import GOAL, INTERIOR, WALL, Grid
from .orderings import HeadingLevels
from .stencil import Stencil, theta_rates

__all__ = ["LinearSystem", "NodeValues", "Discretization", "SCHEMES", "SCHEME_REVISION", "GoalValue", "GoalTerms",
           "DEFERRED", "assemble", "build_system", "upwind_stencil", "level_warnings", "small_pages"]


GoalValue = Union[float, Callable[[np.ndarray], np.ndarray]]


class _Deferred:
    def __repr__(self):
        return "DEFERRED"


#: ``goal_value=DEFERRED``: the goal's data are given after assembly. The system's ``b`` and node
#: values then hold the walls' data alone, and its :attr:`LinearSystem.goal` terms add the goal's
#: (:meth:`LinearSystem.with_goal`), so that a chained leg's matrix and hierarchy can be built
#: before the next leg's success is known.
DEFERRED = _Deferred()


@dataclass(frozen=True)
class GoalTerms:
    """The goal's part of a system's right-hand side, for goal data given after assembly.

    Attributes
    ----------
    rows, weights : (m,) int64, float
        Row (in the system's order) and jump rate of every jump that lands on the goal.
    which : (m,) int64
        The state of ``states`` each jump lands on.
    nodes : (k,) int64
        The goal nodes (flat grid index); the first k ``states`` are theirs.
    states : (s, 3) float
        Where the goal data are needed: the goal nodes, then the exits onto the goal circle.
    """

    rows: np.ndarray
    weights: np.ndarray
    which: np.ndarray
    nodes: np.ndarray
    states: np.ndarray

    def apply(self, b: np.ndarray, node_values: "NodeValues", goal_value: GoalValue):
        """``(b, node_values)`` with the goal's data ``goal_value`` added (new ones)."""
        v = _boundary_values(goal_value, self.states)
        b = b + np.bincount(self.rows, weights=self.weights * v[self.which], minlength=len(b))
        dense = node_values.dense()
        dense[self.nodes] = v[:len(self.nodes)]
        return b, NodeValues.of(dense)


@dataclass(frozen=True)
class NodeValues:
    """Dirichlet values at the grid nodes, kept as the nonzero ones: on a field only the goal's
    nodes carry data (the walls' go into ``b``), and a ``(grid.size,)`` array would stay in
    memory for the whole solve (20 MB of a default left field's).

    Attributes
    ----------
    size : int
        Grid nodes.
    nodes : (k,) int64
        Flat index of each node with a nonzero value.
    values : (k,) float
    """

    size: int
    nodes: np.ndarray
    values: np.ndarray

    @classmethod
    def of(cls, dense: np.ndarray) -> "NodeValues":
        """The nonzero entries of a ``(grid.size,)`` array."""
        nodes = np.flatnonzero(dense)
        return cls(len(dense), nodes, dense[nodes])

    def dense(self) -> np.ndarray:
        """The ``(grid.size,)`` array (a new one)."""
        out = np.zeros(self.size)
        out[self.nodes] = self.values
        return out


class _GoalCollector:
    """Collects :class:`GoalTerms` while rows are assembled with ``goal_value=DEFERRED``."""

    def __init__(self, grid: Grid, labels):
        self.grid, self.labels = grid, np.asarray(labels).ravel()
        self.nodes = np.flatnonzero(grid.node_labels(labels) == GOAL)
        self.parts, self.exit_states, self.n_states = [], [], len(self.nodes)

    def jumps(self, rows, rates, targets):
        """Jumps (rows, rates) to Dirichlet nodes ``targets``: those on goal nodes are kept."""
        at = self.labels[targets // self.grid.n_theta] == GOAL
        self.parts.append((rows[at], rates[at], np.searchsorted(self.nodes, targets[at])))

    def exits(self, rows, rates, states):
        """Exits (rows, rates) onto the goal circle at ``states``."""
        self.parts.append((rows, rates, self.n_states + np.arange(len(states))))
        self.exit_states.append(states)
        self.n_states += len(states)

    def terms(self, position=None) -> GoalTerms:
        """The terms, their rows renumbered by ``position`` (assembled number → row) if given."""
        rows, weights, which = (np.concatenate([np.zeros(0, dtype=dt)] + [p[k] for p in self.parts])
                                for k, dt in enumerate((np.int64, float, np.int64)))
        states = np.concatenate([self.grid.node_states(self.nodes).reshape(-1, 3)]
                                + [s.reshape(-1, 3) for s in self.exit_states])
        return GoalTerms(rows if position is None else position[rows], weights, which, self.nodes, states)


@dataclass(frozen=True)
class LinearSystem:
    """``A p = b`` over the interior unknowns, with what is needed to rebuild the grid field.

    Attributes
    ----------
    A : scipy.sparse.csr_matrix
        ``(n, n)`` M-matrix, unknowns in increasing flat-index order (θ fastest), or in the sweep
        order of :func:`build_table_system`.
    b : (n,) float
        Right-hand side carrying the eliminated Dirichlet values.
    unknowns : (n,) int
        Flat grid index of each unknown (increasing, except in the sweep order; int32 there
        where the grid has under 2³¹ nodes).
    node_values : NodeValues
        Dirichlet values at the non-interior nodes (0 on walls, goal data on goal nodes); a
        ``(grid.size,)`` array given here is kept as its nonzero entries.
    goal : GoalTerms or None
        The goal's part of ``b`` still to add (:meth:`with_goal`) when assembled with
        ``goal_value=DEFERRED`` (``b`` and ``node_values`` then lack the goal's data); else None.
    """

    A: sp.csr_matrix
    b: np.ndarray
    unknowns: np.ndarray
    node_values: NodeValues
    goal: GoalTerms | None = None

    def __post_init__(self):
        if not isinstance(self.node_values, NodeValues):
            object.__setattr__(self, "node_values", NodeValues.of(np.asarray(self.node_values, dtype=float)))

    def with_goal(self, goal_value: GoalValue) -> "LinearSystem":
        """This system (assembled with ``goal_value=DEFERRED``) with the goal's data added."""
        if self.goal is None:
            raise ArgumentError("the system's goal data are already in it (assembled without DEFERRED)")
        b, node_values = self.goal.apply(self.b, self.node_values, goal_value)
        return dataclasses.replace(self, b=b, node_values=node_values, goal=None)

    def full(self, p: np.ndarray) -> np.ndarray:
        """The grid-shaped field: ``p`` at the unknowns, Dirichlet values elsewhere (flat)."""
        out = self.node_values.dense()
        out[self.unknowns] = p
        return out


def _as_interior(value, n: int, what: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    if not np.all(np.isfinite(arr)):
        raise ArgumentError(f"{what} must be finite at every interior node")
    return arr


def upwind_stencil(grid: Grid, labels: np.ndarray, unknowns: np.ndarray, *, speed, sigma, omega,
                   domain=None) -> Stencil:
    """Axis-split upwind rates (see the module docstring)."""
    nt = grid.n_theta
    step_x, step_y, _ = grid.strides
    k = grid.unravel(unknowns)[2]
    # per-heading tables, gathered by k (cheaper than trigonometry per node)
    cos_t, sin_t = np.cos(grid.theta), np.sin(grid.theta)
    cos_t[np.abs(cos_t) < 1e-12] = 0.0
    sin_t[np.abs(sin_t) < 1e-12] = 0.0
    dx_t = np.where(cos_t >= 0, step_x, -step_x)
    dy_t = np.where(sin_t >= 0, step_y, -step_y)
    kp_t = (np.arange(nt) + 1) % nt - np.arange(nt)
    km_t = (np.arange(nt) - 1) % nt - np.arange(nt)
    dth = grid.dtheta
    targets = np.empty((len(unknowns), 4), dtype=np.int64)
    targets[:, 0] = unknowns + dx_t[k]
    targets[:, 1] = unknowns + dy_t[k]
    targets[:, 2] = unknowns + kp_t[k]
    targets[:, 3] = unknowns + km_t[k]
    rates = np.empty((len(unknowns), 4))
    rates[:, 0] = speed * (np.abs(cos_t) / grid.h)[k]
    rates[:, 1] = speed * (np.abs(sin_t) / grid.h)[k]
    rates[:, 2], rates[:, 3] = theta_rates(sigma, omega, dth)
    return Stencil(targets, rates)


def _aligned(cells):
    def scheme(*args, **kwargs):
        from .aligned import aligned_stencil

        return aligned_stencil(*args, cells=cells, **kwargs)

    return scheme


#: ``aligned`` lands three lattice lines ahead (chosen by measurement against Monte Carlo:
#: see validation/README.md); ``aligned1`` and ``aligned2`` are kept for comparison.
# Bump when a scheme's discrete equations change: cached fields of another revision are not reused.
# 2: the aligned scheme's θ-diffusion gives up the heading spread of its arc landings.
# 3: grazing the goal circle is not reaching it; nodes on the circle are solved for.
SCHEME_REVISION = 3


SCHEMES: dict[str, Callable[..., Stencil]] = {"upwind": upwind_stencil, "aligned": _aligned(3),
                                              "aligned1": _aligned(1), "aligned2": _aligned(2)}


def _boundary_values(goal_value: GoalValue, states: np.ndarray, where: str = "goal") -> np.ndarray:
    if callable(goal_value):
        v = np.asarray(goal_value(states), dtype=float).reshape(len(states))
    else:
        v = np.full(len(states), float(goal_value))
    if not np.all(np.isfinite(v) & (v >= 0) & (v <= 1)):
        raise ArgumentError(f"{where} values must be probabilities in [0, 1]")
    return v


#: Rows assembled at a time by :func:`build_system`. The stencil's temporaries then stay a few MB
#: and are reused instead of growing the process by several hundred MB, which a fresh process pays
#: for in page faults (measured on the default left leg: 2.7 s for the stencil in one piece,
#: 0.6–0.7 s in pieces of 2^18 rows; 2^16 rows 0.8 s).
ASSEMBLY_ROWS = 1 << 18


def assemble(grid: Grid, labels: np.ndarray, unknowns: np.ndarray, stencil: Stencil,
             goal_value: GoalValue = 1.0, wall_value: GoalValue = 0.0) -> LinearSystem:
    """Turn a stencil of jump rates into the linear system over the interior unknowns.

    Parameters
    ----------
    grid, labels
        The grid and its ``(nx, ny)`` node labels from :func:`~srhc_pde.core.grid.classify_nodes`.
    unknowns : (n,) int64
        Flat indices of the interior nodes, increasing.
    stencil : Stencil
        Rates out of each unknown, in the same order.
    goal_value : float or callable
        Dirichlet value on the goal: a probability, or ``f(states (m, 3)) -> (m,)``
        (chained missions take it from the next leg's field), or :data:`DEFERRED` (given later:
        :meth:`LinearSystem.with_goal`).
    wall_value : float or callable
        Dirichlet value where the chain leaves D, likewise (0: the walls; a goal patch's artificial
        edges carry the enclosing field's values, :mod:`srhc_pde.core.patch`).
    """
    index, node_values, goal = _numbering(grid, labels, unknowns, goal_value)
    walls = _Walls(grid, labels, wall_value)
    rows = np.arange(len(unknowns))
    return _system([_rows(index, node_values, stencil, goal_value, rows, len(unknowns), walls, goal)], unknowns,
                   node_values, goal)


def _numbering(grid: Grid, labels, unknowns, goal_value):
    """Unknown number of every grid node (−1 if not an unknown), the Dirichlet node values, and
    the collector of the goal's terms when ``goal_value`` is :data:`DEFERRED` (else None)."""
    index = np.full(grid.size, -1, dtype=np.int64)
    index[unknowns] = np.arange(len(unknowns))
    node_values = np.zeros(grid.size)
    if goal_value is DEFERRED:
        return index, node_values, _GoalCollector(grid, labels)
    goal_nodes = np.flatnonzero(grid.node_labels(labels) == GOAL)
    if len(goal_nodes):
        node_values[goal_nodes] = _boundary_values(goal_value, grid.node_states(goal_nodes))
    return index, node_values, None


@dataclass(frozen=True)
class _Walls:
    """The Dirichlet data beyond the walls: ``value`` (float or callable of states) and which grid
    nodes are wall nodes; :attr:`zero` when it is the constant 0 (nothing to add)."""

    grid: Grid
    labels: np.ndarray
    value: GoalValue = 0.0

    @property
    def zero(self) -> bool:
        return not callable(self.value) and float(self.value) == 0.0

    def at_nodes(self, flat: np.ndarray) -> np.ndarray:
        """The data at flat node indices (0 at goal nodes, whose data come from the node values)."""
        out = np.zeros(len(flat))
        wall = self.labels.ravel()[flat // self.grid.n_theta] == WALL
        if wall.any():
            out[wall] = _boundary_values(self.value, self.grid.node_states(flat[wall]), "wall")
        return out


def _rows(index, node_values, stencil: Stencil, goal_value, rows: np.ndarray, n_unknowns: int, walls: _Walls,
          deferred: _GoalCollector | None = None):
    """The block of the stencil's rows, the unknowns ``rows``: ``(entries per row, column indices,
    values, right-hand side)``, each row's columns sorted with duplicates summed. With ``deferred``
    (goal data given later) the jumps onto the goal go there instead of into the right-hand side."""
    T, R = stencil.targets, stencil.rates
    n = len(T)
    if np.any(R < 0):
        raise ArgumentError("a monotone scheme needs non-negative jump rates")
    col = index[T]
    interior = (col >= 0) & (R > 0)
    diag = R @ np.ones(R.shape[1])  # row sums (a matrix-vector product: 5x faster than sum(axis=1))
    rb, cb = np.nonzero((col < 0) & (R > 0))
    vals = node_values[T[rb, cb]]
    if deferred is not None:
        deferred.jumps(rows[rb], R[rb, cb], T[rb, cb])
    if not walls.zero:
        vals = vals + walls.at_nodes(T[rb, cb])
    b = np.bincount(rb, weights=R[rb, cb] * vals, minlength=n)
    if stencil.exit_rates is not None and stencil.exit_rates.size:
        Re = stencil.exit_rates
        diag = diag + Re @ np.ones(Re.shape[1])
        goal = (stencil.exit_kinds == GOAL) & (Re > 0)
        wall = (stencil.exit_kinds != GOAL) & (Re > 0) & (not walls.zero)
        if deferred is not None and goal.any():
            er, ec = np.nonzero(goal)
            deferred.exits(rows[er], Re[er, ec], stencil.exit_states[er, ec])
            goal = np.zeros_like(goal)  # their data come later
        if goal.any() or wall.any():
            vals = np.zeros(Re.shape)
            if goal.any():
                vals[goal] = _boundary_values(goal_value, stencil.exit_states[goal])
            vals[wall] = _boundary_values(walls.value, stencil.exit_states[wall], "wall")
            b = b + (Re * vals) @ np.ones(Re.shape[1])
    K = R.shape[1]
    data = np.empty((n, K + 1))
    data[:, 0], data[:, 1:] = diag, -R
    cols = np.empty((n, K + 1), dtype=np.int64)
    cols[:, 0], cols[:, 1:] = rows, col
    keep = np.empty((n, K + 1), dtype=bool)
    keep[:, 0], keep[:, 1:] = True, interior
    counts = keep.view(np.uint8) @ np.ones(K + 1, np.uint8)  # entries per row (≤ K + 1)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    block = sp.csr_matrix((data[keep], cols[keep], indptr), shape=(n, n_unknowns))
    block.sum_duplicates()  # also sorts the column indices
    return np.diff(block.indptr), block.indices, block.data, b


def _system(blocks, unknowns, node_values, deferred: _GoalCollector | None = None) -> LinearSystem:
    """The LinearSystem of row blocks from :func:`_rows`, in order."""
    n = len(unknowns)
    nnz = sum(len(blk[1]) for blk in blocks)
    itype = np.int32 if max(n, nnz) < 2**31 else np.int64
    indptr = np.zeros(n + 1, dtype=itype)
    np.cumsum(np.concatenate([blk[0] for blk in blocks]), out=indptr[1:])
    indices = np.concatenate([blk[1] for blk in blocks]).astype(itype, copy=False)
    data = np.concatenate([blk[2] for blk in blocks])
    A = sp.csr_matrix((data, indices, indptr), shape=(n, n))
    A.has_sorted_indices = True
    return LinearSystem(A, np.concatenate([blk[3] for blk in blocks]), unknowns, node_values,
                        None if deferred is None else deferred.terms())


def build_system(grid: Grid, labels: np.ndarray, speed, sigma, omega=0.0, goal_value: GoalValue = 1.0,
                 scheme: str = "upwind", domain=None, wall_value: GoalValue = 0.0) -> LinearSystem:
    """Assemble the system for given coefficients, :data:`ASSEMBLY_ROWS` rows at a time.

    Parameters
    ----------
    grid, labels
        Grid and node labels.
    speed, sigma, omega
        Forward speed (mm/s), noise (rad/√s) and θ-drift (rad/s): scalars or ``(n,)`` arrays
        over the interior nodes in flat-index order. A callable of the states ``(n, 3)``
        is evaluated there.
    goal_value, wall_value
        Dirichlet data on the goal and beyond the walls (see :func:`assemble`).
    scheme : str
        A name from :data:`SCHEMES`.
    domain : Domain, optional
        The domain the labels came from; schemes with exact boundary crossings need it.
    """
    if scheme not in SCHEMES:
        raise ArgumentError(f"unknown scheme {scheme!r}; valid schemes: {', '.join(sorted(SCHEMES))}")
    unknowns = grid.nodes_labelled(labels, INTERIOR)
    if len(unknowns) == 0:
        raise GridError("the grid has no interior node: refine it")
    n = len(unknowns)
    states = None
    coef = {}
    for what, value in (("speed", speed), ("sigma", sigma), ("omega", omega)):
        if callable(value):
            states = grid.node_states(unknowns) if states is None else states
            value = value(states)
        coef[what] = _as_interior(value, n, what)
    index, node_values, deferred = _numbering(grid, labels, unknowns, goal_value)
    walls = _Walls(grid, labels, wall_value)
    blocks = []
    for lo in range(0, n, ASSEMBLY_ROWS):
        part = slice(lo, lo + ASSEMBLY_ROWS)
        stencil = SCHEMES[scheme](grid, labels, unknowns[part], domain=domain,
                                  **{k: v[part] for k, v in coef.items()})
        rows = np.arange(lo, min(lo + ASSEMBLY_ROWS, n))
        blocks.append(_rows(index, node_values, stencil, goal_value, rows, n, walls, deferred))
    return _system(blocks, unknowns, node_values, deferred)


def build_table_system(grid: Grid, labels: np.ndarray, speed, sigma: float, goal_value: GoalValue = 1.0,
                       scheme: str = "upwind", domain=None, wall_value: GoalValue = 0.0, omega=0.0,
                       classes: np.ndarray | None = None, dtype=np.float64):
    """The system of :func:`build_system` for piecewise-constant coefficients, in the sweep
    (quadrant) order, with its regular rows written from per-heading tables
    (:mod:`srhc_pde.numerics.tablerows`).

    Parameters
    ----------
    speed, omega : float, or (n,) arrays over the interior unknowns (flat order) with ``classes``
    sigma : float
    classes : (n,) int array, optional
        A class per interior unknown within which speed and omega are constant (a closed loop's
        command index); checked. None: speed and omega are scalars.
    dtype
        Of the matrix entries (float32 for a coarse multigrid level: :meth:`Discretization.operator`).

    Returns
    -------
    system : LinearSystem or None
        Rows, columns, ``b`` and ``unknowns`` in the order of ``layout``; None where no row is
        regular (then use :func:`build_system`).
    layout : SweepLayout
        :func:`~srhc_pde.numerics.orderings.quadrant_layout` of the assembled unknowns (its
        ``perm`` maps a position here to the assembled unknown number).
    """
    from .orderings import quadrant_layout
    from .tablerows import regular_rows, table_matrix

    if scheme not in SCHEMES:
        raise ArgumentError(f"unknown scheme {scheme!r}; valid schemes: {', '.join(sorted(SCHEMES))}")
    unknowns = grid.nodes_labelled(labels, INTERIOR)
    nt, n = grid.n_theta, len(unknowns)
    pflat = unknowns[::nt] // nt
    if n == 0 or len(pflat) * nt != n:
        return None, None
    heading = np.arange(nt)
    speed, omega, classes, per_class = _class_values(speed, omega, classes, n)

    def stencil(ranks, cls=None):
        rows = (ranks[:, None] * nt + heading).ravel()
        m = len(rows)
        if cls is not None:
            s, w = per_class[0][cls], per_class[1][cls]
        else:
            s, w = (speed, omega) if classes is None else (speed[rows], omega[rows])
        return SCHEMES[scheme](grid, labels, unknowns[rows], domain=domain,
                               speed=_as_interior(s, m, "speed"), sigma=_as_interior(sigma, m, "sigma"),
                               omega=_as_interior(w, m, "omega"))

    regular, table = regular_rows(grid, labels, pflat, domain, stencil, len(per_class[0]))
    if table is None:
        return None, None
    index, node_values, deferred = _numbering(grid, labels, unknowns, goal_value)
    walls = _Walls(grid, labels, wall_value)
    irr = np.flatnonzero(~regular)
    b = np.zeros(n)
    counts, indices, data = [np.zeros(1, dtype=np.int64)], [np.zeros(0, dtype=np.int32)], [np.zeros(0)]
    step = max(1, (ASSEMBLY_ROWS // 4) // nt)  # planar nodes a block: a quarter of build_system's rows (peak memory)
    for lo in range(0, len(irr), step):
        ranks = irr[lo:lo + step]
        rows = (ranks[:, None] * nt + heading).ravel()
        c, i, v, rhs = _rows(index, node_values, stencil(ranks), goal_value, rows, n, walls, deferred)
        counts.append(c)
        indices.append(i)  # (int32 where scipy numbers them so; int64 beyond)
        data.append(v)
        b[rows] = rhs
    del index
    node_values = NodeValues.of(node_values)  # (before the matrix is written: peak memory)
    first = np.full(len(pflat), -1, dtype=np.int64)
    first[irr] = np.arange(len(irr)) * nt
    irregular = (first, np.cumsum(np.concatenate(counts)), np.concatenate(indices), np.concatenate(data))
    del counts, indices, data  # (the blocks, once joined)
    layout = quadrant_layout(grid, unknowns)
    A = table_matrix(grid, pflat, layout, regular, table, irregular, classes=classes, dtype=dtype)
    del irregular
    perm = layout.perm
    b, unknowns = b[perm], unknowns[perm].astype(np.int32 if grid.size < 2**31 else np.int64)  # (kept for the solve)
    terms = None
    if deferred is not None:  # the goal's rows renumbered to positions in the sweep order
        position = np.empty(n, dtype=np.int64)
        position[perm] = np.arange(n)
        terms = deferred.terms(position)
    return LinearSystem(A, b, unknowns, node_values, terms), layout


def _class_values(speed, omega, classes, n):
    """Speed and omega (scalars, or over the n unknowns), the classes (renumbered over those in
    use; None for scalars), and the speed and omega of each class (checked constant there)."""
    if classes is None:
        if np.ndim(speed) or np.ndim(omega):
            raise ArgumentError("coefficients given per node need their classes")
        return (float(speed), float(omega), None,
                (np.array([float(speed)]), np.array([float(omega)])))
    classes = np.asarray(classes)
    if classes.shape != (n,) or not np.can_cast(classes, np.int64, "safe") or n and classes.min() < 0:
        raise ArgumentError(f"classes must be {n} non-negative integers, one per interior unknown")
    classes = classes.astype(np.int64, copy=False)
    used = np.bincount(classes, minlength=1) > 0
    classes = (np.cumsum(used) - 1)[classes]  # numbered 0 … C − 1 over the classes in use
    speed, omega = _as_interior(speed, n, "speed"), _as_interior(omega, n, "omega")
    C = int(used.sum())
    per = []
    for v in (speed, omega):
        table = np.zeros(C)
        table[classes] = v
        if not np.array_equal(table[classes], v):
            raise ArgumentError("speed and omega must be constant within each class")
        per.append(table)
    return speed, omega, classes, tuple(per)


@contextlib.contextmanager
def level_warnings(n_theta: int, n_theta_fine: int):
    """Assembly of the level with ``n_theta`` headings: a coarse multigrid level only preconditions,
    so its :class:`~srhc_pde.core.errors.HeadingResolutionWarning` is not the solution's and is dropped
    (in this thread only: another may be assembling the grid's own level meanwhile)."""
    with heading_warnings(n_theta == n_theta_fine):
        yield


_PAGES = {"lock": threading.Lock(), "inside": 0, "before": None}  # small_pages across threads


@contextlib.contextmanager
def small_pages():
    """Arrays allocated inside are not marked for transparent huge pages.

    numpy asks the kernel for huge pages on every array of 4 MB or more. Where the kernel then
    compacts memory when such an array is first written (THP defrag ``madvise``, the default of
    many distributions and of this machine), writing a fresh matrix stalls: a default left leg's
    closed-loop ``table_matrix`` took 0.61 s with them against 0.34 s without (line profile, two
    levels; its diagonal's scattered first writes 367 ms against 66 ms). An assembly's arrays are
    written once and then streamed by the sweeps, which gain nothing measurable from huge pages
    (the same solve times either way). numpy's switch is process-wide: the first of overlapping
    assemblies (threads) turns it off and the last one out restores it.
    """
    core = getattr(np, "_core", None) or np.core  # numpy 2 / 1
    switch = getattr(core.multiarray, "_set_madvise_hugepage", None)
    if switch is None:  # pragma: no cover - a numpy without the switch
        yield
        return
    with _PAGES["lock"]:
        if _PAGES["inside"] == 0:
            _PAGES["before"] = switch(False)
        _PAGES["inside"] += 1
    try:
        yield
    finally:
        with _PAGES["lock"]:
            _PAGES["inside"] -= 1
            if _PAGES["inside"] == 0:
                switch(_PAGES["before"])


class Discretization(HeadingLevels):
    """One problem (grid, labels, coefficients, goal data, scheme), assembled on demand at its own
    and at coarser heading resolutions (the angular multigrid levels).

    Coefficients are scalars, callables of the states ``(n, 3)``, or arrays over the interior
    unknowns of the full-resolution grid (flat order); arrays are injected to a coarser nθ
    (every ``nθ / nθ_coarse``-th heading).

    ``from_tables``: write the regular rows from per-heading tables and the whole matrix in sweep
    order (:func:`build_table_system`); its systems are then in that order (:meth:`natural` and
    :meth:`layout` convert). Default: where σ is a constant, speed and θ-drift are constants or
    constant within each of the given ``classes`` (an int array over the interior unknowns, as
    the coefficient arrays: a closed loop's command per node), and the domain is given; False
    assembles every row in flat order (:func:`build_system`).
    """

    def __init__(self, grid: Grid, labels: np.ndarray, speed, sigma, omega=0.0, goal_value: GoalValue = 1.0,
                 scheme: str = "upwind", domain=None, wall_value: GoalValue = 0.0, from_tables: bool | None = None,
                 classes: np.ndarray | None = None):
        self.grid, self.labels, self.scheme, self.domain = grid, labels, scheme, domain
        scalar = [not callable(v) and np.ndim(v) == 0 for v in (speed, sigma, omega)]
        piecewise = scalar[1] and (classes is not None or (scalar[0] and scalar[2]))
        if from_tables and not (piecewise and domain is not None):
            raise ArgumentError("rows from tables need a constant sigma, speed and omega constant or constant "
                                "within given classes, and the domain")
        self.from_tables = piecewise and domain is not None if from_tables is None else bool(from_tables)
        self._orderings: dict = {}  # n_theta → SweepLayout, or None (flat order)
        self.coef = {"speed": speed, "sigma": sigma, "omega": omega}
        self.classes = classes
        self.goal_value, self.wall_value = goal_value, wall_value
        self._systems: dict[int, LinearSystem] = {}
        self._ahead: dict = {}  # n_theta → (dtype, Future of its LinearSystem): assemble_ahead

    def _coarse(self, value, n_theta: int):
        if callable(value) or np.ndim(value) == 0:
            return value
        arr = np.asarray(value)
        step = self.grid.n_theta // n_theta
        return arr.reshape(-1, self.grid.n_theta)[:, ::step].ravel()

    def system(self, n_theta: int | None = None) -> LinearSystem:
        """The assembled system at ``n_theta`` headings (default: the grid's); cached."""
        nt = self.level(n_theta)
        self._settle(nt)
        if nt not in self._systems:
            self._systems[nt] = self._assemble(nt)
        return self._systems[nt]

    def assemble_ahead(self, levels, dtype=np.float32) -> None:
        """Start assembling these coarse levels' matrices (:meth:`operator` in ``dtype``) on a
        second thread, so that they are written while this thread assembles the grid's own level:
        most of an assembly is numpy work that lets other threads run. :meth:`operator` then waits
        for its level's matrix (and raises what its assembly raised)."""
        from concurrent.futures import ThreadPoolExecutor

        todo = [nt for nt in map(self.level, levels) if nt != self.grid.n_theta and nt not in self._ahead]
        if not todo:
            return
        pool = ThreadPoolExecutor(1, thread_name_prefix="srhc-coarse-level")
        for nt in todo:
            self._ahead[nt] = (np.dtype(dtype), pool.submit(self._assemble, nt, dtype))
        pool.shutdown(wait=False)

    def _settle(self, nt: int) -> None:
        """Wait for a level :meth:`assemble_ahead` is writing (its order is recorded at the end)."""
        if nt in self._ahead:
            self._ahead[nt][1].result()

    def level_unknowns(self, n_theta: int) -> np.ndarray:
        """The level's interior unknowns in its system's order, from the labels (a coarse level's
        system is not kept)."""
        nt = self.level(n_theta)
        self._settle(nt)
        if nt in self._systems:
            return self._systems[nt].unknowns
        if nt not in self._orderings:
            self.system(nt)
            return self._systems[nt].unknowns
        flat = dataclasses.replace(self.grid, n_theta=nt).nodes_labelled(self.labels, INTERIOR)
        layout = self._orderings[nt]
        return flat if layout is None else flat[layout.perm]

    def operator(self, n_theta: int, dtype=np.float32) -> sp.csr_matrix:
        """A coarse level's matrix in ``dtype``, assembled without keeping its system (a coarse
        multigrid level needs only its matrix; its right-hand side and node values would stay in
        memory for the whole solve). The grid's own level keeps its cached system."""
        nt = self.level(n_theta)
        system = self._systems.get(nt) if nt == self.grid.n_theta else self._systems.pop(nt, None)
        ahead = self._ahead.pop(nt, None)
        if ahead is not None:
            done = ahead[1].result()
            system = done if system is None and ahead[0] == np.dtype(dtype) else system
        if system is None:
            system = self._assemble(nt, dtype)
        return system.A.astype(dtype, copy=False)

    def _assemble(self, nt: int, dtype=np.float64) -> LinearSystem:
        """The system at ``nt`` headings (matrix entries in ``dtype``); records its sweep order."""
        if self.grid.n_theta % nt:
            raise ValueError(f"n_theta {nt} does not divide {self.grid.n_theta}")
        grid = dataclasses.replace(self.grid, n_theta=nt)
        c = {k: self._coarse(v, nt) for k, v in self.coef.items()}
        with level_warnings(nt, self.grid.n_theta), small_pages():
            system = ordering = None
            if self.from_tables:
                system, ordering = build_table_system(grid, self.labels, c["speed"], c["sigma"], self.goal_value,
                                                      self.scheme, self.domain, self.wall_value, c["omega"],
                                                      None if self.classes is None
                                                      else self._coarse(self.classes, nt), dtype=dtype)
            if system is None:
                system = build_system(grid, self.labels, c["speed"], c["sigma"], c["omega"], self.goal_value,
                                      self.scheme, self.domain, self.wall_value)
        self._orderings[nt] = ordering
        return system

    def sweep_order(self, n_theta: int | None = None):
        """The :class:`~srhc_pde.numerics.orderings.SweepLayout` of the level's system when it is in
        sweep order (rows from tables), None when it is in flat order."""
        nt = self.level(n_theta)
        self._settle(nt)
        if nt not in self._orderings:
            self.system(nt)
        return self._orderings[nt]
