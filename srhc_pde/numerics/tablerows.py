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


def table_matrix(grid: Grid, pflat: np.ndarray, perm: np.ndarray, regular: np.ndarray, table, irregular_rows,
                 block: int = 1 << 18, classes: np.ndarray | None = None):
    """The CSR matrix in the order ``perm`` (position → assembled unknown number).

    Parameters
    ----------
    grid : Grid
    pflat : (P,) int64
        Planar flat index of each interior planar node (rank order).
    perm : (n,) int64
        The row and column order: position → unknown number ``rank·nθ + k``.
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

    Returns
    -------
    scipy.sparse.csr_matrix
        Column indices unsorted within a row (Gauss–Seidel and products do not need them sorted).
    """
    import scipy.sparse as sp

    nt, n = grid.n_theta, len(perm)
    rank_of = np.full(grid.nx * grid.ny, -1, dtype=np.int64)
    rank_of[pflat] = np.arange(len(pflat))
    position = np.empty(n, dtype=np.int64)
    position[perm] = np.arange(n)
    off, head, rate, diag = table
    used = rate != 0  # the table's jumps come first in each heading's row (regular_rows)
    width = 1 + used.sum(axis=1)  # entries of a regular row, by heading (diagonal first)
    first, ip, ind, dat = irregular_rows
    itype = np.int32 if n < 2**31 else np.int64
    r, k = np.divmod(perm, nt)
    reg = regular[r]
    local = np.where(reg, 0, first[r] + k)
    indptr = np.zeros(n + 1, dtype=np.int64)  # written once, block by block (no copies to join)
    t = k if classes is None else classes[perm] * nt + k  # table row of each position
    np.cumsum(np.where(reg, width[t], ip[local + 1] - ip[local]), out=indptr[1:])
    del r, k, t, local
    indices = np.empty(int(indptr[-1]), dtype=itype)
    data = np.empty(len(indices))
    for lo in range(0, n, block):
        r, k = np.divmod(perm[lo:lo + block], nt)
        start = indptr[lo:lo + len(r)]
        ri, ii = np.flatnonzero(reg[lo:lo + block]), np.flatnonzero(~reg[lo:lo + block])
        at, kr = start[ri], k[ri]
        if classes is not None:
            kr = kr + classes[perm[lo:lo + block][ri]] * nt
        indices[at] = lo + ri
        data[at] = diag[kr]
        base = pflat[r[ri]]
        for e in range(off.shape[1]):
            rows = np.flatnonzero(used[kr, e])
            ke = kr[rows]
            indices[at[rows] + 1 + e] = position[rank_of[base[rows] + off[ke, e]] * nt + head[ke, e]]
            data[at[rows] + 1 + e] = -rate[ke, e]
        # the other rows: their CSR rows, columns renumbered
        local = first[r[ii]] + k[ii]
        lens = ip[local + 1] - ip[local]
        step = np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens, lens)
        src, dst = np.repeat(ip[local], lens) + step, np.repeat(start[ii], lens) + step
        indices[dst] = position[ind[src]]
        data[dst] = dat[src]
    A = sp.csr_matrix((data, indices, indptr.astype(itype)), shape=(n, n))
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
