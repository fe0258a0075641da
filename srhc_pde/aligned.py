"""The direction-aligned cut-cell scheme (``scheme="aligned"``).

A monotone Markov-chain discretization of  s (cos θ, sin θ)·∇p + ω ∂θ p + ½σ² ∂θθ p  that
removes the two dominant errors of axis-split upwinding, cross-wind numerical diffusion and the
staircase boundary.

*Transport.* From node (x_i, y_j) with heading θ_k the chain jumps along the direction of
motion to the point L where the ray meets the m-th lattice line ahead (x = x_i ± m·h when
|cos θ| ≥ |sin θ|, else y = y_j ± m·h; m = 3 by default, chosen by measurement), at distance
δ = m·h / max(|cos θ|, |sin θ|) and rate s/δ. The value at L is the linear interpolation between
the two lattice nodes on that line that bracket it (weights 1 − t and t). Headings along an axis
or a diagonal land exactly on nodes. The interpolation adds a cross-wind variance of at most
h²/4 per jump, i.e. a numerical cross-wind diffusion of at most s·h/(8m) per unit time, against
up to s·h/(2√2) for the axis split; the price is an along-wind diffusion s·δ/2, which moves
the robot's arrival time but not its path, and matters less.

*Cut cells.* Where the ray leaves D or enters the goal disc before reaching L (found exactly by
segment crossing against the polygon edges and the goal circle), the jump goes to that exit
point instead: distance d < δ, rate s/d, value 0 on a wall and the goal data on the goal. Where
L is inside but its downstream bracketing node is beyond the boundary (the motion heads for that
wall or the goal, so the boundary value is the right one there), L's value interpolates between
the interior node and the point where the boundary crosses the bracket. Where the *upstream*
bracket is beyond a boundary the heading points away from it and its boundary value would be
wrong: the jump lands one lattice line nearer (down to the first line, where for walls along
lattice lines this cannot happen; elsewhere the interior node's value is taken).

*Consistency.* Every jump is a convex combination of targets whose mean displacement is exactly
the motion over the jump: rate × mean displacement = s (cos θ, sin θ), so the chain's drift is
exact and its extra (numerical) covariance is O(h) per unit time and mostly along the motion. All
weights are non-negative: an M-matrix, the discrete maximum principle, and an exact exit
probability of the chain. θ-terms are those of the upwind scheme (central diffusion,
Scharfetter–Gummel drift).
"""

from __future__ import annotations

import numpy as np

from .geometry import circle_entry, segment_crossing
from .grid import GOAL, INTERIOR, WALL, Grid
from .stencil import Stencil, theta_rates

__all__ = ["aligned_stencil"]


def _boundary_hit(p0, p1, domain):
    """First boundary event on segments p0→p1: (t, kind) with t = inf where none."""
    edges = domain.region.edges
    t_wall = segment_crossing(p0, p1, edges)
    t_goal = circle_entry(p0, p1, domain.goal.center, domain.goal.radius)
    goal_first = t_goal <= t_wall
    t = np.where(goal_first, t_goal, t_wall)
    kind = np.where(goal_first, GOAL, WALL).astype(np.int8)
    return t, kind


def aligned_stencil(grid: Grid, labels: np.ndarray, unknowns: np.ndarray, *, speed, sigma, omega,
                    domain=None, cells: int = 3) -> Stencil:
    """Rates of the direction-aligned cut-cell scheme (see the module docstring).

    ``cells`` is how many lattice lines ahead the jump lands. Rows whose landing point sits
    between an interior node and a node beyond a boundary on the *upstream* side (where the
    boundary value 0 would be wrong: the heading points away from that wall) land one line
    nearer instead, down to one line; if even that fails they take the interior node's value.
    """
    if domain is None:
        raise ValueError("the aligned scheme needs the domain (exact boundary crossings)")
    n = len(unknowns)
    speed = np.broadcast_to(np.asarray(speed, float), (n,))
    k = unknowns % grid.n_theta
    targets = np.empty((n, 4), dtype=np.int64)
    rates = np.empty((n, 4))
    targets[:, 2] = unknowns + (k + 1) % grid.n_theta - k
    targets[:, 3] = unknowns + (k - 1) % grid.n_theta - k
    rates[:, 2], rates[:, 3] = theta_rates(sigma, omega, grid.dtheta)
    exit_rates = np.zeros((n, 1))
    exit_states = np.zeros((n, 1, 3))
    exit_kinds = np.full((n, 1), WALL, dtype=np.int8)
    T, R, er, es, ek, bad = _transport_rows(grid, labels, unknowns, speed, domain, int(cells), last=cells == 1)
    targets[:, :2], rates[:, :2] = T, R
    exit_rates[:, 0], exit_states[:, 0], exit_kinds[:, 0] = er, es, ek
    rows = np.flatnonzero(bad)
    for m in range(int(cells) - 1, 0, -1):
        if len(rows) == 0:
            break
        T, R, er, es, ek, bad = _transport_rows(grid, labels, unknowns[rows], speed[rows], domain, m, last=m == 1)
        targets[rows, :2], rates[rows, :2] = T, R
        exit_rates[rows, 0], exit_states[rows, 0], exit_kinds[rows, 0] = er, es, ek
        rows = rows[bad]
    return Stencil(targets, rates, exit_rates, exit_states, exit_kinds)


def _transport_rows(grid: Grid, labels, unknowns, speed, domain, m: int, last: bool):
    """Transport jumps landing ``m`` lattice lines ahead for the given unknowns.

    Returns targets (n, 2), rates (n, 2), exit rate (n,), exit state (n, 3), exit kind (n,), and
    the mask of rows with an upstream-side boundary bracket (resolved here only when ``last``).
    """
    nt, ny, h = grid.n_theta, grid.ny, grid.h
    n = len(unknowns)
    ij, k = np.divmod(unknowns, nt)
    i, j = np.divmod(ij, ny)
    cos_t, sin_t = np.cos(grid.theta), np.sin(grid.theta)
    cos_t[np.abs(cos_t) < 1e-12] = 0.0
    sin_t[np.abs(sin_t) < 1e-12] = 0.0
    ac, as_ = np.abs(cos_t), np.abs(sin_t)
    xmajor_t = ac >= as_
    big_t = np.maximum(ac, as_)
    cross = m * np.minimum(ac, as_) / big_t  # cross-wind offset of the landing point, in cells
    whole = np.floor(cross + 1e-12).astype(np.int64)
    t_t = np.clip(cross - whole, 0.0, 1.0)
    sx_t = np.where(cos_t >= 0, 1, -1)
    sy_t = np.where(sin_t >= 0, 1, -1)
    # flat offsets of the bracketing nodes on the landing line: A upstream, B downstream (laterally)
    major = np.where(xmajor_t, sx_t * ny * nt, sy_t * nt) * m
    minor = np.where(xmajor_t, sy_t * nt, sx_t * ny * nt)
    dA_t = major + whole * minor
    # B only matters when the landing point is strictly between the nodes; where it lands on A,
    # B = A keeps the stencil on the grid
    dB_t = dA_t + np.where(t_t > 0, minor, 0)
    delta_t = m * h / big_t

    tt, delta = t_t[k], delta_t[k]
    rate = speed / delta
    A = unknowns + dA_t[k]
    B = unknowns + dB_t[k]
    targets = np.column_stack([A, B])
    rates = np.column_stack([rate * (1 - tt), rate * tt])
    exit_rate = np.zeros(n)
    exit_state = np.zeros((n, 3))
    exit_kind = np.full(n, WALL, dtype=np.int8)
    bad = np.zeros(n, dtype=bool)

    # only nodes within one jump of the boundary or the goal can need cut-cell treatment
    reach = np.sqrt(2.0) * m * h * (1 + 1e-9)
    cx, cy = domain.goal.center
    planar = np.unique(ij)
    px, py = grid.x[planar // ny], grid.y[planar % ny]
    near_planar = (domain.region.distance_to_boundary(np.column_stack([px, py])) <= reach) | (
        np.hypot(px - cx, py - cy) - domain.goal.radius <= reach)
    sel = np.flatnonzero(np.isin(ij, planar[near_planar]))
    if len(sel) == 0:
        return targets, rates, exit_rate, exit_state, exit_kind, bad
    th = grid.theta[k[sel]]
    e = np.column_stack([np.cos(th), np.sin(th)])
    p0 = np.column_stack([grid.x[i[sel]], grid.y[j[sel]]])
    land = p0 + delta[sel, None] * e
    t_ray, kind_ray = _boundary_hit(p0, land, domain)
    # a landing point on the boundary to round-off is an exit there
    on_edge = ~(t_ray <= 1.0) & ~domain.contains(land)
    t_ray[on_edge], kind_ray[on_edge] = 1.0, WALL
    exits = t_ray <= 1.0
    ex = sel[exits]
    d = np.maximum(t_ray[exits] * delta[ex], 1e-9 * h)
    rates[ex] = 0.0
    targets[ex] = unknowns[ex, None]  # unused (rate 0); the landing may be off the grid
    exit_rate[ex] = speed[ex] / d
    exit_state[ex, :2] = p0[exits] + d[:, None] * e[exits]
    exit_state[ex, 2] = th[exits]
    exit_kind[ex] = kind_ray[exits]

    # landing inside, but one bracketing node beyond the boundary
    rest = sel[~exits]
    node_labels = labels.ravel()
    a_in = node_labels[A[rest] // nt] == INTERIOR
    b_in = node_labels[B[rest] // nt] == INTERIOR
    # downstream side (B beyond): the heading points at that boundary, whose value is exact there;
    # interpolate between A and the crossing point W
    down = rest[a_in & ~b_in]
    if len(down):
        L = land[~exits][a_in & ~b_in]
        nxy = _node_xy(grid, B[down])
        t_c, kind_c = _boundary_hit(L, nxy, domain)
        ok = np.isfinite(t_c)
        pos = tt[down] * h  # distance of L from A along the landing line
        lam = pos / np.maximum(pos + t_c * (h - pos), 1e-12)
        idx = down[ok]
        rates[idx, 0] = rate[idx] * (1 - lam[ok])
        rates[idx, 1] = 0.0
        targets[idx, 1] = A[idx]
        exit_rate[idx] = rate[idx] * lam[ok]
        exit_state[idx, :2] = L[ok] + t_c[ok, None] * (nxy[ok] - L[ok])
        exit_state[idx, 2] = grid.theta[k[idx]]
        exit_kind[idx] = kind_c[ok]
    # upstream side (A beyond): the heading points away from that boundary; land nearer instead
    up = rest[~a_in & b_in]
    if last:
        rates[up, 1] = rate[up]
        rates[up, 0] = 0.0
        targets[up, 0] = B[up]
    else:
        bad[up] = True
    return targets, rates, exit_rate, exit_state, exit_kind, bad


def _node_xy(grid: Grid, flat: np.ndarray) -> np.ndarray:
    ij = flat // grid.n_theta
    return np.column_stack([grid.x[ij // grid.ny], grid.y[ij % grid.ny]])
