"""The direction-aligned cut-cell scheme (``scheme="aligned"``).

A monotone Markov-chain discretization of  s (cos θ, sin θ)·∇p + ω ∂θ p + ½σ² ∂θθ p  that
removes the two dominant errors of axis-split upwinding, cross-wind numerical diffusion and the
staircase boundary.

*Transport.* From node (x_i, y_j) with heading θ_k, moving at speed s and turning at ω (the
closed-loop command's achieved rate; ω = 0 for the uncontrolled g), the chain jumps along the
arc of the motion to its end point L on the m-th lattice line ahead (x = x_i ± m·h when the
chord direction φ = θ + ωτ/2 has |cos φ| ≥ |sin φ|, else y = y_j ± m·h; m = 3 by default, chosen
by measurement), at chord length δ = m·h / max(|cos φ|, |sin φ|), arriving with heading θ + ωτ
after the arc's time τ (rate 1/τ; for ω = 0 the arc is the straight ray and τ = δ/s). The value
at L is the linear interpolation between the two lattice nodes on that line that bracket it
(weights 1 − t and t) and, when turning, between the two headings that bracket θ + ωτ. Headings
along an axis or a diagonal land exactly on nodes. The interpolation adds a cross-wind variance
of at most h²/4 per jump, i.e. a numerical cross-wind diffusion of at most s·h/(8m) per unit
time, against up to s·h/(2√2) for the axis split; the price is an along-wind diffusion s·δ/2,
which moves the robot's arrival time but not its path, and matters less. Carrying the turn on
the arc (rather than as a separate θ-drift) keeps position and heading moving together: with a
θ-drift of its own the chain's heading and position advance at independent random times, and
through a sharp turn that timing jitter becomes lateral spread (measured: the closed-loop
errors against Monte Carlo halved where the controller turns hard; validation/README.md).

*Cut cells.* Where the ray leaves D or enters the goal disc before reaching L (found exactly by
segment crossing against the polygon edges and the goal circle), the jump goes to that exit
point instead: a fraction u < 1 of the chord, rate 1/(uτ), value 0 on a wall and the goal data
on the goal. Where
L is inside but its downstream bracketing node is beyond the boundary (the motion heads for that
wall or the goal, so the boundary value is the right one there), L's value interpolates between
the interior node and the point where the boundary crosses the bracket. Where the *upstream*
bracket is beyond a boundary the heading points away from it and its boundary value would be
wrong: the jump lands one lattice line nearer (down to the first line, where for walls along
lattice lines this cannot happen; elsewhere the interior node's value is taken).

*The goal circle.* Its curvature adds two cases a straight wall does not have. A near-tangent ray
can land beside a node in the disc while heading along or out of the circle where the landing
line enters it; the goal value is the wrong limit there, and the row is treated as an upstream
one. A ray exactly tangent to the circle — every lattice line tangent to a goal whose centre and
radius are whole grid steps, as on the canonical courses — neither enters nor misses: half the
paths from just before the tangent point bend into the disc, so that jump reaches the goal with
probability 1/2 and lands otherwise (before: a certain hit, which made g ≈ 1 along the whole
tangent line where Monte Carlo gives 0.51–0.55; tests/test_accuracy.py). Nodes on the circle are
solved for like interior nodes (their value depends on the heading; :func:`~srhc_pde.core.grid.classify_nodes`).

*Consistency.* Every jump is a convex combination of targets whose mean displacement is
the motion over the jump: rate × mean displacement = s·sinc(ωτ/2)(cos φ, sin φ) and ω for the
heading, within O(h) of the drift, so the chain is consistent; its extra (numerical) covariance
is O(h) per unit time and mostly along the motion. All weights are non-negative: an M-matrix,
the discrete maximum principle, and an exact exit probability of the chain. The noise enters as
central θ-diffusion, rate σ²/(2Δθ²) to each neighbouring heading, less half the heading variance
per unit time the landing's interpolation between two headings already adds (f(1 − f)Δθ² per
jump at fraction f; clipped at zero, which at nθ = 64 happens only below h ≈ 0.25 mm and at
nθ = 32 at some h between 0.5 and 1 mm — on more than 1 % of the rows the scheme warns,
:class:`~srhc_pde.core.errors.HeadingResolutionWarning`), so that
the chain's heading variance is σ² per unit time rather than up to 30 % more (measured: that
excess alone cost the closed loop up to 0.01 of success probability near walls).
"""

from __future__ import annotations

import numpy as np

from ..core.errors import ArgumentError, warn_heading_resolution
from ..core.geometry import circle_touch
from ..core.grid import GOAL, INTERIOR, WALL, Grid
from .stencil import Stencil, theta_rates

__all__ = ["aligned_stencil"]


def _boundary_hit(p0, p1, domain):
    """First boundary event on segments p0→p1: (t, kind) with t = inf where none."""
    t, into_goal = domain.first_event(p0, p1)
    return t, np.where(into_goal, GOAL, WALL).astype(np.int8)


def _arc(theta, omega, speed, m: int, h: float, iterations: int = 6):
    """The arc of constant turn rate from heading ``theta`` that ends on the ``m``-th lattice line.

    Moving at ``speed`` and turning at ``omega`` for a time τ, the robot's displacement is the
    chord s·τ·sinc(ωτ/2) in direction φ = θ + ωτ/2. The landing line is the m-th line of the
    major axis of φ, at chord length δ = m·h / max(|cos φ|, |sin φ|); τ solves that equation by
    fixed-point iteration (the map is a contraction with factor ≈ |ω|τ/2). Returns φ, δ, the
    time τ consistent with that chord, and the heading change ωτ at landing.
    """
    def big(a):
        return np.maximum(np.abs(np.cos(a)), np.abs(np.sin(a)))

    tau = m * h / (speed * big(theta))
    for _ in range(iterations):
        half = 0.5 * omega * tau
        tau = m * h / (big(theta + half) * speed * np.sinc(half / np.pi))
    half = 0.5 * omega * tau
    phi = theta + half
    delta = m * h / big(phi)
    return phi, delta, delta / (speed * np.sinc(half / np.pi)), 2.0 * half


def aligned_stencil(grid: Grid, labels: np.ndarray, unknowns: np.ndarray, *, speed, sigma, omega,
                    domain=None, cells: int = 3) -> Stencil:
    """Rates of the direction-aligned cut-cell scheme (see the module docstring).

    ``cells`` is how many lattice lines ahead the jump lands. Rows whose landing point sits
    between an interior node and a node beyond a boundary on the *upstream* side (where the
    boundary value 0 would be wrong: the heading points away from that wall) land one line
    nearer instead, down to one line; if even that fails they take the interior node's value.
    """
    if domain is None:
        raise ArgumentError("the aligned scheme needs the domain (exact boundary crossings)")
    n = len(unknowns)
    speed = np.broadcast_to(np.asarray(speed, float), (n,))
    omega = np.broadcast_to(np.asarray(omega, float), (n,))
    if np.any(speed <= 0):
        raise ArgumentError("the aligned scheme needs a positive speed at every node")
    w = 4 if np.any(omega) else 2  # transport columns (arcs land between two headings)
    k = unknowns % grid.n_theta
    targets = np.empty((n, w + 2), dtype=np.int64)
    rates = np.empty((n, w + 2))
    targets[:, w] = unknowns + (k + 1) % grid.n_theta - k
    targets[:, w + 1] = unknowns + (k - 1) % grid.n_theta - k
    # the turn rate is carried by the arc jumps: only the noise moves θ on its own
    rates[:, w], rates[:, w + 1] = theta_rates(sigma, 0.0, grid.dtheta)
    exit_rates = np.zeros((n, 1))
    exit_states = np.zeros((n, 1, 3))
    exit_kinds = np.full((n, 1), WALL, dtype=np.int8)
    spread = np.zeros(n)
    on_goal = np.zeros(n, dtype=bool)
    rows = np.arange(n)
    for m in range(int(cells), 0, -1):
        T, R, er, es, ek, sp, bad, on = _transport_rows(grid, labels, unknowns[rows], speed[rows], omega[rows], domain,
                                                    m, turning=w == 4, last=m == 1)
        targets[rows, :w], rates[rows, :w] = T, R
        exit_rates[rows, 0], exit_states[rows, 0], exit_kinds[rows, 0] = er, es, ek
        spread[rows] = sp
        on_goal[rows] = on
        rows = rows[bad]
        if len(rows) == 0:
            break
    # the landing's heading interpolation already spreads θ: take that variance off the diffusion
    clipped = float(np.mean(0.5 * spread > rates[:, w])) if n else 0.0
    if clipped > 0.01:
        warn_heading_resolution(f"aligned scheme: at {clipped:.0%} of the rows the landing's interpolation between "
                                f"headings spreads θ more than the noise (σ² per unit time), so the chain's heading "
                                f"variance is too large there (Δθ = {grid.dtheta:.3g} rad, jumps of {int(cells)} cells "
                                f"at h = {grid.h:g} mm): use more headings (n_theta) or a larger h")
    rates[:, w] = np.maximum(rates[:, w] - 0.5 * spread, 0.0)
    rates[:, w + 1] = np.maximum(rates[:, w + 1] - 0.5 * spread, 0.0)
    # a node on the goal circle heading into the disc is in the goal: its row reads the goal value
    # (one exit at the transport rate; an exit "at distance 0" would need an unbounded rate)
    rates[on_goal, w:] = 0.0
    return Stencil(targets, rates, exit_rates, exit_states, exit_kinds)


def _landing(phi, m: int, grid: Grid):
    """Where rays in directions ``phi`` meet the m-th lattice line of their major axis.

    Returns cos φ and sin φ (round-off zeros cleaned), the flat offsets of the two bracketing
    nodes on the landing line (A upstream, B downstream, laterally; B = A where the ray lands on
    A) and the landing point's fraction of the way from A to B.
    """
    cos_p, sin_p = np.cos(phi), np.sin(phi)
    cos_p[np.abs(cos_p) < 1e-12] = 0.0
    sin_p[np.abs(sin_p) < 1e-12] = 0.0
    ac, as_ = np.abs(cos_p), np.abs(sin_p)
    xmajor = ac >= as_
    cross = m * np.minimum(ac, as_) / np.maximum(ac, as_)  # cross-wind offset, in cells
    whole = np.floor(cross + 1e-12).astype(np.int64)
    tt = np.clip(cross - whole, 0.0, 1.0)
    sx = np.where(cos_p >= 0, 1, -1)
    sy = np.where(sin_p >= 0, 1, -1)
    step_x, step_y, _ = grid.strides
    major = np.where(xmajor, sx * step_x, sy * step_y) * m
    minor = np.where(xmajor, sy * step_y, sx * step_x)
    dA = major + whole * minor
    return cos_p, sin_p, dA, dA + np.where(tt > 0, minor, 0), tt


def _heading_weights(f, rows):
    """Weights of the two headings bracketing the landing heading (one column when not turning)."""
    return np.ones((len(rows), 1)) if f is None else np.stack([1 - f[rows], f[rows]], axis=1)


def _heading_spread(rates, f):
    """Variance per unit time, in units of Δθ², of the landing's interpolation between headings."""
    return np.zeros(len(rates)) if f is None else (rates @ np.ones(rates.shape[1])) * f * (1 - f)


def _jump_geometry(theta, omega, speed, m: int, grid: Grid, turning: bool):
    """Per heading (or per row): cos φ, sin φ, bracket offsets A and B, fraction t, chord δ, time τ
    and heading change of the jump landing on the m-th line (straight rays when not turning)."""
    if turning:
        phi, delta, tau, turn = _arc(theta, omega, speed, m, grid.h)
        cos_p, sin_p, dA, dB, tt = _landing(phi, m, grid)
    else:
        cos_p, sin_p, dA, dB, tt = _landing(theta, m, grid)
        delta = m * grid.h / np.maximum(np.abs(cos_p), np.abs(sin_p))
        tau, turn = delta / speed, np.zeros(np.shape(theta))
    return cos_p, sin_p, dA, dB, tt, delta, tau, turn


def _transport_rows(grid: Grid, labels, unknowns, speed, omega, domain, m: int, turning: bool, last: bool):
    """Arc jumps landing ``m`` lattice lines ahead for the given unknowns.

    Returns targets (n, 4) — the two bracketing nodes on the landing line (A upstream, B
    downstream, laterally), each at the two headings bracketing the landing heading; (n, 2)
    when not ``turning`` —, rates, exit rate (n,), exit state (n, 3), exit kind (n,), the
    variance per unit time, in units of Δθ², that the heading interpolation adds (n,), and the
    mask of rows with an upstream-side boundary bracket (resolved here only when ``last``), and
    the mask of rows whose node is on the goal circle heading into the disc.
    """
    nt, h = grid.n_theta, grid.h
    n = len(unknowns)
    i, j, k = grid.unravel(unknowns)
    theta = grid.theta[k]
    if n and speed.min() == speed.max() and omega.min() == omega.max():  # one arc per heading: tables
        geo = [v[k] for v in _jump_geometry(grid.theta, omega[0], speed[0], m, grid, turning)]
    else:
        geo = _jump_geometry(theta, omega, speed, m, grid, turning)
    cos_p, sin_p, dA, dB, tt, delta, tau, turn = geo
    if turning:  # the landing heading θ + ωτ, between headings k + a and k + a + 1 (fraction f)
        shift = turn / grid.dtheta
        a = np.floor(shift + 1e-12).astype(np.int64)
        f = np.clip(shift - a, 0.0, 1.0)
        k1 = (k + a) % nt
        dk1, dk2 = k1 - k, (k1 + 1) % nt - k
    else:
        f = None
    A, B = unknowns + dA, unknowns + dB
    rate = 1.0 / tau
    if f is None:  # columns A, B
        targets, rates = np.stack([A, B], axis=1), rate[:, None] * np.stack([1 - tt, tt], axis=1)
    else:  # columns A and B, each at the two bracketing headings
        targets = np.stack([A + dk1, A + dk2, B + dk1, B + dk2], axis=1)
        rates = rate[:, None] * np.stack([(1 - tt) * (1 - f), (1 - tt) * f, tt * (1 - f), tt * f], axis=1)
    w = targets.shape[1] // 2
    exit_rate = np.zeros(n)
    exit_state = np.zeros((n, 3))
    exit_kind = np.full(n, WALL, dtype=np.int8)
    bad = np.zeros(n, dtype=bool)
    on_goal = np.zeros(n, dtype=bool)

    # only nodes within one jump of the boundary or the goal can need cut-cell treatment
    reach = np.sqrt(2.0) * m * h * (1 + 1e-9)
    cx, cy = domain.goal.center
    ij = grid.planar_index(unknowns)
    planar = np.unique(ij)
    pts = grid.points()[planar]
    near_planar = domain.region.near_boundary(pts, reach) | (
        np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - domain.goal.radius <= reach)
    sel = np.flatnonzero(np.isin(ij, planar[near_planar]))
    if len(sel) == 0:
        return targets, rates, exit_rate, exit_state, exit_kind, _heading_spread(rates, f), bad, on_goal
    e = np.stack([cos_p[sel], sin_p[sel]], axis=1)
    p0 = np.stack([grid.x[i[sel]], grid.y[j[sel]]], axis=1)
    land = p0 + delta[sel, None] * e
    t_ray, kind_ray = _boundary_hit(p0, land, domain)
    # a landing point on the boundary to round-off is an exit there
    on_edge = ~(t_ray <= 1.0) & ~domain.contains(land)
    t_ray[on_edge], kind_ray[on_edge] = 1.0, WALL
    exits = t_ray <= 1.0
    ex = sel[exits]
    frac = np.maximum(t_ray[exits], 1e-9 * h / delta[ex])  # of the chord (and, to O(ωτ)², of the time)
    rates[ex] = 0.0
    targets[ex] = unknowns[ex, None]  # unused (rate 0); the landing may be off the grid
    exit_rate[ex] = rate[ex] / frac
    at_start = (t_ray[exits] == 0.0) & (kind_ray[exits] == GOAL)
    on_goal[ex[at_start]] = True
    exit_rate[ex[at_start]] = rate[ex[at_start]]
    exit_state[ex, :2] = p0[exits] + (frac * delta[ex])[:, None] * e[exits]
    exit_state[ex, 2] = np.mod(theta[ex] + frac * turn[ex], 2 * np.pi)
    exit_kind[ex] = kind_ray[exits]

    # landing inside, but one bracketing node beyond the boundary
    rest = sel[~exits]
    # a ray exactly tangent to the goal circle (a lattice line tangent to it): half the paths from a
    # state just before the tangent point bend into the disc, half away, so the jump reaches the goal
    # with probability 1/2 there (the mean of the two one-sided limits) instead of 1 or 0
    p_rest, land_rest = p0[~exits], land[~exits]
    t_touch = circle_touch(p_rest, land_rest, (cx, cy), domain.goal.radius)
    touched = np.isfinite(t_touch)
    touch = rest[touched]
    touch_at = p_rest[touched] + t_touch[touched, None] * (land_rest[touched] - p_rest[touched])
    node_labels = labels.ravel()
    a_in = node_labels[A[rest] // nt] == INTERIOR
    b_in = node_labels[B[rest] // nt] == INTERIOR
    # downstream side (B beyond): the heading points at that boundary, whose value is exact there;
    # interpolate between A and the crossing point W. On the curved goal circle the heading can
    # point along or out of the disc at W although B is inside (near-tangent rays): the goal value
    # is then the wrong limit, and such rows land nearer, or on the first line take A's value.
    down = rest[a_in & ~b_in]
    grazing = down[:0]
    if len(down):
        L = land_rest[a_in & ~b_in]
        nxy = grid.node_states(B[down])[:, :2]
        t_c, kind_c = _boundary_hit(L, nxy, domain)
        W = L + np.where(np.isfinite(t_c), t_c, 0.0)[:, None] * (nxy - L)
        heading = theta[down] + turn[down]
        outward = (kind_c == GOAL) & (np.cos(heading) * (W[:, 0] - cx) + np.sin(heading) * (W[:, 1] - cy) >= 0)
        ok = np.isfinite(t_c) & ~outward
        grazing = down[np.isfinite(t_c) & outward]
        pos = tt[down] * h  # distance of L from A along the landing line
        lam = pos / np.maximum(pos + t_c * (h - pos), 1e-12)
        idx = down[ok]
        lam = lam[ok]
        rates[idx, :w] = (rate[idx] * (1 - lam))[:, None] * _heading_weights(f, idx)
        rates[idx, w:] = 0.0
        targets[idx, w:] = targets[idx, :w]
        exit_rate[idx] = rate[idx] * lam
        exit_state[idx, :2] = W[ok]
        exit_state[idx, 2] = np.mod(heading[ok], 2 * np.pi)
        exit_kind[idx] = kind_c[ok]
    # upstream side (A beyond): the heading points away from that boundary; land nearer instead
    up = rest[~a_in & b_in]
    if last:
        rates[up, w:] = rate[up][:, None] * _heading_weights(f, up)
        rates[up, :w] = 0.0
        targets[up, :w] = targets[up, w:]
        rates[grazing, :w] = rate[grazing][:, None] * _heading_weights(f, grazing)
        rates[grazing, w:] = 0.0
        targets[grazing, w:] = targets[grazing, :w]
    else:
        bad[up] = True
        bad[grazing] = True
    plain = ~np.isin(touch, np.concatenate([up, down]))
    touch, touch_at = touch[plain], touch_at[plain]
    rates[touch] *= 0.5
    exit_rate[touch] = 0.5 * rate[touch]
    exit_state[touch, :2] = touch_at
    exit_state[touch, 2] = np.mod(theta[touch], 2 * np.pi)
    exit_kind[touch] = GOAL
    return targets, rates, exit_rate, exit_state, exit_kind, _heading_spread(rates, f), bad, on_goal
