"""The field operator applied without storing most of its rows (optional: needs numba).

With constant coefficients (the uncontrolled g: one speed, one σ, no drift) a row of any scheme
here depends only on its heading, except within one jump of a wall or the goal circle. A
:class:`StencilOperator` keeps one table of jump rates per heading for those *regular* rows and
assembles only the others (the band along the boundary and the goal, a sixth of the rows on the
canonical courses) as CSR. Its products and its Gauss–Seidel passes are compiled with numba and
read a tenth of the memory an assembled matrix needs, so a solve needs neither the assembly of the
regular rows nor the copy of the matrix in sweep order (:class:`~srhc_pde.numerics.sweeps.QuadrantSmoother`).

The operator is the assembled matrix to round-off (same rates, same rows; tested entry by entry
against :func:`~srhc_pde.numerics.assembly.build_system`), and :class:`StencilSmoother` visits the
rows in the same order as :class:`~srhc_pde.numerics.sweeps.QuadrantSmoother`, so a solve takes
the same steps. Without numba, or with ``SRHC_PDE_MATRIX_FREE=0`` in the environment, everything
is assembled as before.

numba compiles the kernels on first use and caches them on disk (``NUMBA_CACHE_DIR`` to choose
where); later processes load them.
"""

from __future__ import annotations

import os

import numpy as np

from ..core.grid import INTERIOR, Grid

__all__ = ["StencilOperator", "StencilSmoother", "available", "regular_rows"]


def available() -> bool:
    """Whether the matrix-free operator can be used: numba imports and ``SRHC_PDE_MATRIX_FREE`` is not 0."""
    if os.environ.get("SRHC_PDE_MATRIX_FREE", "1").strip() in ("0", "false", "no", "off"):
        return False
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


class StencilOperator:
    """``A`` of one discretization level: regular rows from per-heading tables, the others as CSR.

    The unknowns are those of the assembled system (every interior planar node with all headings)
    in the *sweep layout*: by heading quadrant (:func:`~srhc_pde.numerics.orderings.heading_groups`),
    then planar node, then heading, so that a Gauss–Seidel pass over one quadrant streams through
    its own quarter of the vector. :attr:`perm` maps it to the assembled system's order
    (:meth:`natural`, :meth:`layout`).

    Parameters
    ----------
    grid : Grid
        The level's grid (its ``n_theta``).
    pflat : (P,) int64
        Planar flat index (``i·ny + j``) of each interior planar node, increasing.
    table : tuple
        ``(offset (nθ, E) int64, heading (nθ, E) int64, rate (nθ, E) float, diagonal (nθ,) float)``:
        the jumps of a regular row with heading k go to the planar node ``pflat + offset`` at
        heading ``heading`` with ``rate`` (0 for padding), and its diagonal is ``diagonal[k]``.
    irregular : (P,) int64
        First CSR row of each irregular planar node's nθ rows (heading order), −1 for regular nodes.
    csr : tuple
        ``(indptr, indices, data)`` of the irregular rows, columns numbered as in the assembled
        system (planar rank · nθ + heading).
    nnz : int
        Nonzeros of the assembled matrix (for statistics).
    """

    dtype = np.dtype(float)

    def __init__(self, grid: Grid, pflat, table, irregular, csr, nnz: int):
        from .orderings import heading_groups

        nt, P = grid.n_theta, len(pflat)
        self.n_theta, self.pflat = nt, np.ascontiguousarray(pflat, dtype=np.int64)
        n = P * nt
        self.shape, self.nnz = (n, n), int(nnz)
        group, self.forward = heading_groups(grid)
        # quadrant groups are runs of headings: (+,+) from 0, (−,+), (−,−), (+,−) up to 2π
        self.groups = [(g, int(ks[0]), int(ks[-1]) + 1) for g in range(4) if len(ks := np.flatnonzero(group == g))]
        if any(hi - lo != np.count_nonzero(group == g) for g, lo, hi in self.groups):
            raise ValueError("heading quadrants are not runs of headings")  # pragma: no cover - by construction
        base = np.zeros(nt, dtype=np.int64)  # sweep-layout index of (rank r, heading k): base[k] + r·stride[k]
        stride = np.zeros(nt, dtype=np.int64)
        start = 0
        for g, lo, hi in sorted(self.groups, key=lambda q: q[1]):
            base[lo:hi] = start + np.arange(hi - lo)
            stride[lo:hi] = hi - lo
            start += P * (hi - lo)
        self.base, self.stride = base, stride
        position = self.natural(np.arange(n, dtype=np.int64))  # sweep-layout position of each unknown
        self.perm = np.empty(n, dtype=np.int64)  # and its inverse: position → assembled unknown number
        self.perm[position] = np.arange(n)
        rank_of = np.full(grid.nx * grid.ny, -1, dtype=np.int64)
        rank_of[self.pflat] = np.arange(P)
        off, head, rate, diag = table
        self.table = (np.ascontiguousarray(off), base[head], stride[head], np.ascontiguousarray(rate),
                      1.0 / np.asarray(diag, float))
        self.rank_of = rank_of
        self.irregular = np.ascontiguousarray(irregular, dtype=np.int64)
        indptr, indices, data = csr
        r, k = np.divmod(np.asarray(indices, dtype=np.int64), nt)
        self.csr = (np.ascontiguousarray(indptr, dtype=np.int64), base[k] + r * stride[k],
                    np.ascontiguousarray(data, dtype=float))

    def natural(self, v) -> np.ndarray:
        """``v`` (sweep layout) in the assembled system's order (planar node major, heading fastest)."""
        P, nt = len(self.pflat), self.n_theta
        out = np.empty((P, nt), dtype=np.asarray(v).dtype)
        start = 0
        for g, lo, hi in sorted(self.groups, key=lambda q: q[1]):
            out[:, lo:hi] = v[start:start + P * (hi - lo)].reshape(P, hi - lo)
            start += P * (hi - lo)
        return out.ravel()

    def layout(self, v) -> np.ndarray:
        """``v`` (assembled order) in the sweep layout; inverse of :meth:`natural`."""
        V = np.asarray(v).reshape(len(self.pflat), self.n_theta)
        return np.concatenate([V[:, lo:hi].ravel() for g, lo, hi in sorted(self.groups, key=lambda q: q[1])])

    def _args(self):
        return (self.pflat, self.rank_of, *self.table, self.base, self.stride, self.irregular, *self.csr)

    def matvec(self, x) -> np.ndarray:
        """``A x`` (sweep layout)."""
        from ._kernels import matvec

        y = np.empty(self.shape[0])
        matvec(np.ascontiguousarray(x, dtype=float), y, *self._args())
        return y

    def __matmul__(self, x):
        return self.matvec(x)

    @property
    def regular_fraction(self) -> float:
        """Share of the rows taken from the tables."""
        return float(np.mean(self.irregular < 0)) if len(self.irregular) else 0.0

    def tocsr(self):
        """The matrix in the sweep layout (scipy CSR, sorted column indices), from products with
        unit vectors' blocks: for the solvers that need an assembled matrix, and for tests."""
        import scipy.sparse as sp

        from ._kernels import columns

        n = self.shape[0]
        counts = np.zeros(n, dtype=np.int64)
        width = self.table[0].shape[1] + 1
        cols = np.full((n, max(width, int(np.max(np.diff(self.csr[0]), initial=0)))), -1, dtype=np.int64)
        vals = np.zeros(cols.shape)
        columns(cols, vals, counts, *self._args())
        keep = cols >= 0
        rows = np.repeat(np.arange(n), keep.sum(axis=1))
        A = sp.csr_matrix((vals[keep], (rows, cols[keep])), shape=self.shape)  # sums duplicates
        A.sort_indices()
        return A


class StencilSmoother:
    """The passes of :class:`~srhc_pde.numerics.sweeps.QuadrantSmoother` on a :class:`StencilOperator`:
    each pass sweeps every heading quadrant once in its downstream lattice order (the second pass
    takes the quadrants in reverse order), rows visited in the same order, without a reordered
    copy of the matrix."""

    def __init__(self, A: StencilOperator, grid: Grid, passes: int = 2):
        self.A = A
        self.n = A.shape[0]
        self.passes = passes
        i, j = np.divmod(A.pflat, grid.ny)
        natural = np.arange(len(A.pflat), dtype=np.int64)
        yrev = np.argsort(i * grid.ny + (grid.ny - 1 - j), kind="stable").astype(np.int64)
        self.blocks = [(natural if g < 2 else yrev, lo, hi, bool(A.forward[g])) for g, lo, hi in A.groups]

    def smooth(self, x, r, times: int = 1):
        """``times`` × ``passes`` passes on ``A x = r`` (sweep layout), in place; returns ``x``."""
        from ._kernels import gauss_seidel

        args = self.A._args()
        r = np.ascontiguousarray(r, dtype=float)
        for t in range(times * self.passes):
            for order, lo, hi, fwd in (self.blocks if t % 2 == 0 else self.blocks[::-1]):
                gauss_seidel(x, r, order, lo, hi, fwd, *args)
        return x


def regular_rows(grid: Grid, labels: np.ndarray, pflat: np.ndarray, domain, probe):
    """Which interior planar nodes have the regular rows of a constant-coefficient scheme, and their table.

    ``probe(ranks)`` returns the :class:`~srhc_pde.numerics.stencil.Stencil` of all headings of the
    planar nodes of those ranks. The rows of the node farthest from the walls and the goal circle
    are the table; a node is regular if it is farther than that table's longest jump plus two
    cells from both, and every node its jumps reach is interior.

    Returns
    -------
    regular : (P,) bool
    table : tuple or None
        As :class:`StencilOperator` takes it; None when not even the farthest node is regular.
    nnz_per_row : (nθ,) int
        Nonzeros of a regular row at each heading, diagonal included.
    """
    nt, ny = grid.n_theta, grid.ny
    P = len(pflat)
    pts = grid.points()[pflat]
    cx, cy = domain.goal.center
    clearance = np.minimum(domain.region.distance_to_boundary(pts),
                           np.abs(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - domain.goal.radius))
    none = (np.zeros(P, dtype=bool), None, None)
    if P == 0:
        return none
    r0 = int(np.argmax(clearance))
    st = probe(np.array([r0]))
    if st.exit_rates is not None and np.any(st.exit_rates > 0):
        return none
    u0 = pflat[r0] * nt + np.arange(nt)
    T, R = st.targets, st.rates
    dp = T // nt - pflat[r0]
    di, dj = np.divmod(dp + pflat[r0], ny)
    i0, j0 = divmod(int(pflat[r0]), ny)
    di, dj = di - i0, dj - j0
    used = (R > 0) & (T != u0[:, None])  # a jump to the node itself only lowers the diagonal
    reach = float(np.max(np.hypot(di, dj)[used], initial=0.0)) * grid.h
    regular = clearance > reach + 2 * grid.h
    # every node a regular row jumps to must be interior (it is, that far from the boundary: checked)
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
    off = np.zeros((nt, E), dtype=np.int64)
    head = np.tile(np.arange(nt)[:, None], (1, E))
    rate = np.zeros((nt, E))
    nnz = np.ones(nt, dtype=np.int64)
    for k in range(nt):
        e = np.flatnonzero(used[k])
        off[k, :len(e)] = dp[k, e]
        head[k, :len(e)] = T[k, e] % nt
        rate[k, :len(e)] = R[k, e]
        nnz[k] += len(np.unique(T[k, e]))
    diag = np.where(used, R, 0.0) @ np.ones(R.shape[1])
    if st.exit_rates is not None and st.exit_rates.size:
        diag = diag + st.exit_rates @ np.ones(st.exit_rates.shape[1])
    return regular, (off, head, rate, diag), nnz
