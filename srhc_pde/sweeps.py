"""Transport-sweep smoothing and angular multigrid for the field equations (DESIGN §4).

*Sweeps.* In every scheme here a node's transport jump goes downstream only, so for the
headings of one quadrant (signs of cos θ and sin θ) Gauss–Seidel in the matching lattice order
solves the transport exactly. Forward and backward Gauss–Seidel in the natural order (x, y, θ
ascending) and in the order with y reversed cover the four quadrants ("4 sweeps").

*Angular multigrid.* What sweeps leave is the coupling between headings through θ-diffusion,
which grows under refinement (the θ-jump rate σ²/Δθ² grows faster than the transport rate
s/h). Those errors are smooth in θ, so the coarse levels keep the spatial grid and halve nθ,
rediscretizing the operator (same scheme, injected coefficients); restriction is full
weighting in θ and prolongation linear interpolation in θ. A V-cycle with one 4-sweep smoothing
before and after each coarse correction preconditions GMRES; iteration counts stay flat when
h and Δθ are refined together (4, 5, 6 on the straight domain from 25 k to 1.6 M unknowns).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SweepSmoother", "SweepPreconditioner", "AngularMultigrid", "gmres_solve"]


def _gs(M, x, b):
    from pyamg import amg_core

    n = M.shape[0]
    amg_core.gauss_seidel(M.indptr, M.indices, M.data, x, b, 0, n, 1)
    amg_core.gauss_seidel(M.indptr, M.indices, M.data, x, b, n - 1, -1, -1)


class SweepSmoother:
    """Forward and backward Gauss–Seidel in the matrix order and in each extra ordering."""

    def __init__(self, A, orderings=()):
        A = A.tocsr()
        A.sort_indices()
        self.A = A
        self.n = A.shape[0]
        self.copies = []
        for perm in orderings:
            perm = np.asarray(perm, dtype=np.int64)
            Ap = A[perm][:, perm].tocsr()
            Ap.sort_indices()
            self.copies.append((perm, Ap))

    def smooth(self, x, r, times: int = 1):
        """``times`` rounds of all sweeps on ``A x = r``, in place; returns ``x``."""
        for _ in range(times):
            _gs(self.A, x, r)
            for perm, Ap in self.copies:
                xp, rp = x[perm], r[perm]
                _gs(Ap, xp, rp)
                x[perm] = xp
        return x


def gmres_solve(A, b, x0, tol, maxiter, residuals, apply_m):
    """Restarted GMRES (scipy, restart 60) with preconditioner ``apply_m``; counts iterations."""
    import scipy.sparse.linalg as spla

    n = A.shape[0]
    M = spla.LinearOperator((n, n), matvec=apply_m, dtype=float)
    restart = 60
    residuals.append(0.0)
    x, _ = spla.gmres(A, b, x0=x0, rtol=tol, atol=0.0, restart=restart, maxiter=max(1, -(-maxiter // restart)),
                      M=M, callback=lambda _: residuals.append(0.0), callback_type="pr_norm")
    return x


class SweepPreconditioner:
    """GMRES preconditioned by one round of the four sweeps (no coarse levels)."""

    def __init__(self, A, orderings=()):
        self.smoother = SweepSmoother(A, orderings)
        self.A = self.smoother.A

    def apply(self, r):
        return self.smoother.smooth(np.zeros(self.smoother.n), np.ascontiguousarray(r, dtype=float))

    def solve(self, b, x0, tol, accel, maxiter, residuals):
        return gmres_solve(self.A, b, x0, tol, maxiter, residuals, self.apply)


class AngularMultigrid:
    """Angular multigrid V-cycle (see the module docstring) as a GMRES preconditioner.

    Parameters
    ----------
    A : sparse matrix
        The fine operator, unknowns ordered planar node major, θ fastest, every planar node
        carrying all nθ headings.
    n_theta : int
    family
        Has ``system(n_theta)`` (the rediscretized LinearSystem) and ``orderings(n_theta)``.
    coarsest : int
        Stop halving nθ below this (and where nθ is odd).
    coarse_sweeps : int
        Sweep rounds on the coarsest level.
    """

    def __init__(self, A, n_theta: int, family, coarsest: int = 16, coarse_sweeps: int = 4):
        self.levels = [(n_theta, SweepSmoother(A, family.orderings(n_theta)))]
        nt = n_theta
        while nt % 2 == 0 and nt // 2 >= max(coarsest, 4):
            nt //= 2
            sysc = family.system(nt)
            self.levels.append((nt, SweepSmoother(sysc.A, family.orderings(nt))))
        self.coarse_sweeps = coarse_sweeps
        self.A = self.levels[0][1].A

    def operator_complexity(self) -> float:
        """Nonzeros over all levels / nonzeros of the fine level."""
        return sum(sm.A.nnz for _, sm in self.levels) / self.levels[0][1].A.nnz

    def __repr__(self):
        rows = "\n".join(f"  {lvl:>5} | {nt:>4} | {sm.n:>10,} | {sm.A.nnz:>11,}"
                         for lvl, (nt, sm) in enumerate(self.levels))
        return f"AngularMultigrid\n  level |   nθ |   unknowns |    nonzeros\n{rows}"

    @staticmethod
    def _prolong(ec, nt_coarse):
        E = ec.reshape(-1, nt_coarse)
        F = np.empty((E.shape[0], 2 * nt_coarse))
        F[:, 0::2] = E
        F[:, 1::2] = 0.5 * (E + np.roll(E, -1, axis=1))
        return F.ravel()

    @staticmethod
    def _restrict(rf, nt_fine):
        R = rf.reshape(-1, nt_fine)
        odd = R[:, 1::2]
        return (0.5 * R[:, 0::2] + 0.25 * odd + 0.25 * np.roll(odd, 1, axis=1)).ravel()

    def _vcycle(self, level, r):
        nt, sm = self.levels[level]
        x = np.zeros(len(r))
        if level == len(self.levels) - 1:
            return sm.smooth(x, r, self.coarse_sweeps)
        sm.smooth(x, r)
        ec = self._vcycle(level + 1, np.ascontiguousarray(self._restrict(r - sm.A @ x, nt)))
        x += self._prolong(ec, nt // 2)
        return sm.smooth(x, r)

    def apply(self, r):
        return self._vcycle(0, np.ascontiguousarray(r, dtype=float))

    def solve(self, b, x0, tol, accel, maxiter, residuals):
        return gmres_solve(self.A, b, x0, tol, maxiter, residuals, self.apply)
