"""Rows of piecewise-constant operators from per-heading tables, assembled in sweep order.

With constant coefficients (the uncontrolled g: one speed, one σ, no drift) a row of any scheme
here depends only on its heading, except within one jump of a wall or the goal circle; with
coefficients constant within classes (a closed loop: one speed and turn rate per command), only
on its heading and class. Those *regular* rows are written from one table of jump rates per
class and heading (:func:`regular_rows`), and only the band along the walls and the goal (a fifth
of the rows at the default resolution on the canonical courses) goes through the scheme's
cut-cell code.

The matrix is written directly in the quadrant order the smoother sweeps
(:func:`~srhc_pde.numerics.orderings.quadrant_ordering`), so the angular multigrid needs no
reordered copy of it (:class:`~srhc_pde.numerics.sweeps.QuadrantSmoother` with an identity
ordering). It is the assembled matrix of :func:`~srhc_pde.numerics.assembly.build_system`
with its rows and columns permuted (tested entry by entry).
"""

from __future__ import annotations

import numpy as np

from ..core.grid import INTERIOR, Grid

__all__ = ["regular_rows", "table_matrix"]


def table_matrix(grid: Grid, pflat: np.ndarray, layout, regular: np.ndarray, table, irregular_rows,
                 block: int = 1 << 18, classes: np.ndarray | None = None, dtype=np.float64):
    """The CSR matrix in the quadrant order ``layout`` (:func:`~srhc_pde.numerics.orderings.quadrant_layout`).

    Parameters
    ----------
    grid : Grid
    pflat : (P,) int64
        Planar flat index of each interior planar node (rank order).
    layout : SweepLayout
        Within group g, position ``bounds[g] + i·m + j`` holds the group's i-th planar node
        (``layout.planar(g)[i]``) at its j-th heading (``layout.heads[g][j]``).
    regular : (P,) bool
        Planar nodes whose rows come from ``table`` (:func:`regular_rows`).
    table : tuple
        ``(offset, heading, rate, diagonal)`` from :func:`regular_rows`.
    irregular_rows : tuple
        ``(first, indptr, indices, data)``: the other planar nodes' rows as CSR in heading order
        (``first[rank]`` their first row, −1 for regular nodes), columns numbered as unknowns.
    block : int
        Rows written at a time (bounds the temporaries).
    classes : (n,) int array, optional
        Class of each unknown (by unknown number): a regular row of class c at heading k is the
        table's row ``c·nθ + k``. None: one class.
    dtype
        Of the matrix entries.

    Returns
    -------
    scipy.sparse.csr_matrix
        Column indices unsorted within a row (Gauss–Seidel and products do not need them sorted).

    Notes
    -----
    Written group by group in blocks of planar nodes, so that a block's headings are a second
    array axis: with one class the table's entries are the same down each column and are
    broadcast, not gathered, and a column's position is looked up in a (nθ, P) table of positions
    whose rows a block reads almost in order (0.5–0.75× the time of looking positions up per row by
    unknown number, scratch, warm; the same matrix entry by entry).
    """
    import scipy.sparse as sp

    bounds = layout.bounds
    nt, n, P = grid.n_theta, layout.size, len(pflat)
    itype = np.int32 if n < 2**31 else np.int64
    rank_of = np.full(grid.nx * grid.ny, -1, dtype=itype)
    rank_of[pflat] = np.arange(P, dtype=itype)
    groups = []  # (first position, headings m, the headings, the planar nodes in order)
    where = np.empty((nt, P), dtype=itype)  # where[k, rank]: the position of unknown rank·nθ + k
    for g, heads in enumerate(layout.heads):
        b0, m = int(bounds[g]), len(heads)
        if m:
            order = layout.planar(g)
            where[heads[:, None], order[None, :]] = b0 + np.arange(P)[None, :] * m + np.arange(m)[:, None]
            groups.append((b0, m, heads, order))
    where = where.ravel()
    off, head, rate, diag = table
    used = rate != 0  # the table's jumps come first in each heading's row (regular_rows)
    width = 1 + used.sum(axis=1)  # entries of a regular row, by table row (diagonal first)
    first, ip, ind, dat = irregular_rows
    cls = None if classes is None else classes.reshape(P, nt)
    step = max(1, block // nt)

    def blocks():
        for b0, m, heads, order in groups:
            for lo in range(0, P, step):
                R = order[lo:lo + step]
                yield b0, m, heads, R, b0 + (lo + np.arange(len(R)))[:, None] * m + np.arange(m)[None, :]

    def table_row(R, heads):  # (len(R), m) table rows, or (1, m) with one class
        return heads[None, :] if cls is None else cls[R][:, heads] * nt + heads[None, :]

    indptr = np.zeros(n + 1, dtype=np.int64)  # row lengths first, then summed in place
    for b0, m, heads, R, rows in blocks():
        lens = np.broadcast_to(width[table_row(R, heads)], rows.shape).copy()
        ii = np.flatnonzero(~regular[R])
        loc = first[R[ii]][:, None] + heads[None, :]
        lens[ii] = ip[loc + 1] - ip[loc]
        indptr[1 + rows.ravel()] = lens.ravel()
    np.cumsum(indptr, out=indptr)
    nnz = int(indptr[-1])
    indices = np.empty(nnz, dtype=itype)
    data = np.empty(nnz, dtype=dtype)
    for b0, m, heads, R, rows in blocks():
        reg = regular[R]
        ri, ii = np.flatnonzero(reg), np.flatnonzero(~reg)
        at = indptr[rows[ri]]
        t = table_row(R[ri], heads)
        indices[at] = rows[ri]
        data[at] = diag[t]
        base = pflat[R[ri]][:, None]
        for e in range(off.shape[1]):
            if cls is None:  # one class: the same jump down each column
                cols = used[heads, e]
                te = heads[cols][None, :]
                dst = at[:, cols] + 1 + e
                nb = rank_of[base + off[te, e]]
            else:
                u = used[t, e]
                te = t[u]
                dst = at[u] + 1 + e
                nb = rank_of[np.broadcast_to(base, t.shape)[u] + off[te, e]]
            indices[dst] = where[head[te, e] * P + nb]
            data[dst] = -rate[te, e]
        # the other rows: their CSR rows, columns renumbered
        loc = (first[R[ii]][:, None] + heads[None, :]).ravel()
        lens = ip[loc + 1] - ip[loc]
        within = np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens, lens)
        src, dst = np.repeat(ip[loc], lens) + within, np.repeat(indptr[rows[ii].ravel()], lens) + within
        r2, k2 = np.divmod(ind[src], nt)
        indices[dst] = where[k2 * P + r2]
        data[dst] = dat[src]
    A = sp.csr_matrix((data, indices, indptr.astype(itype) if nnz < 2**31 else indptr), shape=(n, n))
    A.has_sorted_indices = False
    return A


#: Wall clearance (in grid steps) beyond which :func:`regular_rows` does not measure it: far more
#: than a jump of any scheme here (at most five steps) plus the two-cell margin.
CLEARANCE_CAP = 32


def regular_rows(grid: Grid, labels: np.ndarray, pflat: np.ndarray, domain, probe, n_classes: int = 1):
    """Which interior planar nodes have the regular rows of a piecewise-constant scheme, and its table.

    ``probe(ranks, c)`` returns the :class:`~srhc_pde.numerics.stencil.Stencil` of all headings of
    the planar nodes of those ranks with the coefficients of class ``c`` (of ``n_classes``). The
    rows of the node farthest from the walls and the goal circle (or of the first node at least
    :data:`CLEARANCE_CAP` steps from both) are the table; a node is regular
    if it is farther than the table's longest jump (over all classes) plus two cells from both, and
    every node a jump of any class reaches is interior.

    Returns
    -------
    regular : (P,) bool
    table : tuple or None
        ``(offset (C·nθ, E) int64, heading (C·nθ, E) int64, rate (C·nθ, E) float, diagonal (C·nθ,) float)``:
        the jumps of a regular row of class c at heading k (table row ``c·nθ + k``) go to the planar
        node ``pflat + offset`` (flat planar index) at heading ``heading`` with ``rate`` (0 for
        padding), and its diagonal is ``diagonal[c·nθ + k]``. None when not even the farthest node
        is regular.
    """
    nt, ny = grid.n_theta, grid.ny
    P = len(pflat)
    none = (np.zeros(P, dtype=bool), None)
    if P == 0 or n_classes == 0:
        return none
    pts = grid.points()[pflat]
    cx, cy = domain.goal.center
    # clearances are needed only up to far beyond any jump: capped, each wall edge is measured to
    # the nodes near it alone (the table is the same from any node that far from the boundary)
    clearance = np.minimum(domain.region.distance_to_boundary(pts, upto=CLEARANCE_CAP * grid.h),
                           np.abs(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - domain.goal.radius))
    r0 = int(np.argmax(clearance))
    stencils = [probe(np.array([r0]), c) for c in range(n_classes)]
    if any(st.exit_rates is not None and np.any(st.exit_rates > 0) for st in stencils):
        return none
    u0 = np.tile(pflat[r0] * nt + np.arange(nt), n_classes)
    E0 = max(st.rates.shape[1] for st in stencils)
    T = np.concatenate([np.pad(st.targets, ((0, 0), (0, E0 - st.targets.shape[1])), constant_values=u0[0])
                        for st in stencils])
    R = np.concatenate([np.pad(st.rates, ((0, 0), (0, E0 - st.rates.shape[1]))) for st in stencils])
    dp = T // nt - pflat[r0]  # planar flat offsets of the jumps, and the same as lattice steps:
    di, dj = np.divmod(T // nt, ny)
    di, dj = di - pflat[r0] // ny, dj - pflat[r0] % ny
    used = (R > 0) & (T != u0[:, None])  # a jump to the node itself only lowers the diagonal
    reach = float(np.max(np.hypot(di, dj)[used], initial=0.0)) * grid.h
    regular = clearance > reach + 2 * grid.h
    # every node a regular row jumps to must be interior (expected that far from the boundary; checked)
    i, j = np.divmod(pflat, ny)
    lab = np.asarray(labels)
    for a, c in set(zip(di[used].tolist(), dj[used].tolist())):
        ii, jj = i + a, j + c
        inside = (ii >= 0) & (ii < grid.nx) & (jj >= 0) & (jj < ny)
        ok = np.zeros(P, dtype=bool)
        ok[inside] = lab[ii[inside], jj[inside]] == INTERIOR
        regular &= ok
    if not regular[r0]:
        return none
    E = int(used.sum(axis=1).max())
    off = np.zeros((len(R), E), dtype=np.int64)
    head = np.tile(np.tile(np.arange(nt), n_classes)[:, None], (1, E))
    rate = np.zeros((len(R), E))
    for k in range(len(R)):
        e = np.flatnonzero(used[k])
        off[k, :len(e)] = dp[k, e]
        head[k, :len(e)] = T[k, e] % nt
        rate[k, :len(e)] = R[k, e]
    diag = np.where(used, R, 0.0) @ np.ones(R.shape[1])  # the probe has no exits (returned above)
    return regular, (off, head, rate, diag)
