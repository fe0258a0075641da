"""Boundary-aware evaluation of grid fields near walls and the goal.

Trilinear interpolation in a cell with a wall or goal corner mixes in that corner's Dirichlet
value (0 or 1) whatever the heading, so a state 0.5 mm inside a wall and heading inward would
read half its value. Here such states look ahead along their direction of motion, as the
aligned scheme's chain does: the ray from the state meets the next lattice line (x or y,
whichever it reaches first) at L. If the ray leaves D or enters the goal before L, the value
is the boundary value (0, or the goal's value); otherwise it is the value at L, interpolated
along the lattice line between the two nodes bracketing L (linearly in θ between the two grid
headings). Where the bracket beyond a boundary is on the side the motion heads for, the exact
boundary crossing and its value replace that node; where it is on the side the motion leaves
(the boundary value would be wrong there), the other lattice line is used, or failing that
the interior bracket's value. The heading's diffusion over this distance (at most √2·h) is neglected: an O(h)
error, against the O(1) error of interpolating across the boundary.

numpy only.
"""

from __future__ import annotations

import numpy as np

from .grid import INTERIOR

__all__ = ["needs_lookahead", "lookahead"]


def needs_lookahead(field, q: np.ndarray) -> np.ndarray:
    """Mask of states whose (x, y) cell has a corner that is not an interior node."""
    i, j = field.grid.cells(q)[:2]
    interior = field.labels == INTERIOR
    return ~(interior[i, j] & interior[i + 1, j] & interior[i, j + 1] & interior[i + 1, j + 1])


def _on_line(field, values, q, use_x, goal_value):
    """Look ahead to the next vertical (``use_x``) or horizontal lattice line.

    Returns ``(value, upstream)``: ``upstream`` marks states whose landing point sits beside a
    node beyond a boundary on the upstream side (the heading points away from that boundary, so
    its boundary value is not the value there); their ``value`` is the interior bracket's.
    """
    gr, dom = field.grid, field.domain
    h = gr.h
    n = len(q)
    x, y, th = q[:, 0], q[:, 1], q[:, 2]
    c, s = np.cos(th), np.sin(th)
    along = np.where(use_x, c, s)
    pos = np.where(use_x, x, y) / h
    line = np.where(along > 0, np.floor(pos + 1e-12) + 1, np.ceil(pos - 1e-12) - 1) * h
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (line - np.where(use_x, x, y)) / along
    p0 = q[:, :2]
    L = p0 + d[:, None] * np.column_stack([c, s])
    t_ev, goal_ev = dom.first_event(p0, L)
    value = np.empty(n)
    upstream = np.zeros(n, dtype=bool)
    exited = t_ev <= 1.0
    value[exited] = np.where(goal_ev[exited], 1.0 if goal_value is not None else np.nan, 0.0)
    live = np.flatnonzero(~exited)
    Lx, Ly = L[live, 0], L[live, 1]
    ux = use_x[live]
    # bracket nodes a (lower coordinate) and b (upper) on the landing line
    ia = np.where(ux, np.rint(Lx / h), np.floor(Lx / h + 1e-12)).astype(np.int64) - gr.i0
    ja = np.where(ux, np.floor(Ly / h + 1e-12), np.rint(Ly / h)).astype(np.int64) - gr.j0
    ib, jb = ia + (~ux), ja + ux
    ia, ib = np.clip(ia, 0, gr.nx - 1), np.clip(ib, 0, gr.nx - 1)
    ja, jb = np.clip(ja, 0, gr.ny - 1), np.clip(jb, 0, gr.ny - 1)
    t_line = np.clip(np.where(ux, Ly / h - (ja + gr.j0), Lx / h - (ia + gr.i0)), 0.0, 1.0)
    ft = np.mod(th[live], 2 * np.pi) / gr.dtheta
    k0 = np.floor(ft).astype(np.int64) % gr.n_theta
    k1 = (k0 + 1) % gr.n_theta
    wt = ft - np.floor(ft)
    va = (1 - wt) * values[ia, ja, k0] + wt * values[ia, ja, k1]
    vb = (1 - wt) * values[ib, jb, k0] + wt * values[ib, jb, k1]
    a_in = field.labels[ia, ja] == INTERIOR
    b_in = field.labels[ib, jb] == INTERIOR
    val = (1 - t_line) * va + t_line * vb
    lateral = np.where(ux, s[live], c[live])  # motion along the line: towards b when > 0
    for in_self, in_other, v_self, v_other, frac, ii, jj, towards in (
        (a_in, b_in, va, vb, t_line, ib, jb, lateral > 0),
        (b_in, a_in, vb, va, 1 - t_line, ia, ja, lateral < 0),
    ):
        m = np.flatnonzero(in_self & ~in_other)
        if len(m) == 0:
            continue
        down, up = m[towards[m]], m[~towards[m]]
        upstream[live[up]] = True
        val[up] = v_self[up]
        if len(down) == 0:
            continue
        node_xy = np.column_stack([gr.x[ii[down]], gr.y[jj[down]]])
        t_c, goal_c = dom.first_event(L[live[down]], node_xy)
        found = np.isfinite(t_c)
        pos = frac[down] * h
        lam = np.where(found, pos / np.maximum(pos + np.where(found, t_c, 0.0) * (h - pos), 1e-12), frac[down])
        if goal_value is None:
            bval = np.where(goal_c, v_other[down], 0.0)
        else:
            bval = np.where(goal_c, goal_value, 0.0)
        bval = np.where(found, bval, v_other[down])
        val[down] = (1 - lam) * v_self[down] + lam * bval
    value[live] = val
    return value, upstream


def lookahead(field, values: np.ndarray, q: np.ndarray, goal_value: float | None = 1.0) -> np.ndarray:
    """Boundary-aware value of the node array ``values`` ``(nx, ny, nθ)`` at states ``q`` ``(n, 3)``.

    ``goal_value`` is the value where the look-ahead enters the goal; ``None`` takes the goal
    node's value instead (chained fields, whose goal data vary).
    """
    h = field.grid.h
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = []
        for coord, comp in ((q[:, 0], c), (q[:, 1], s)):
            pos = coord / h
            line = np.where(comp > 0, np.floor(pos + 1e-12) + 1, np.ceil(pos - 1e-12) - 1) * h
            dist.append(np.where(np.abs(comp) > 1e-12, (line - coord) / comp, np.inf))
    first_x = dist[0] <= dist[1]
    out, upstream = _on_line(field, values, q, first_x, goal_value)
    if upstream.any():
        # the nearer line sits beside a boundary the heading points away from: use the other line
        # where it has a finite distance and no such problem
        r = np.flatnonzero(upstream & np.isfinite(np.where(first_x, dist[1], dist[0])))
        if len(r):
            v2, up2 = _on_line(field, values, q[r], ~first_x[r], goal_value)
            out[r[~up2]] = v2[~up2]
    if goal_value is None and np.any(np.isnan(out)):
        bad = np.isnan(out)
        out[bad] = field.grid.interpolate(values, q[bad])
    return out
