"""Linear solvers for the field equations, chosen by name (DESIGN §4).

``make_solver(name, **options)`` returns a :class:`Solver`; ``solver(A, b)`` returns the
solution and a statistics dict. Every solve checks the *true* relative residual
‖b − Ax‖/‖b‖ itself (pyamg's GMRES reports preconditioned residuals) and restarts the
Krylov method from the current iterate until it meets the tolerance or the iteration budget
is spent; then it raises :class:`~srhc_pde.errors.SolverError`.

Solvers
-------
``auto``   ``direct`` below ``direct_limit`` unknowns (default 20 000), else ``sweep``.
``direct`` SuperLU (scipy). Exact to round-off; memory and time grow fast with size.
``sweep``  GMRES preconditioned by transport sweeps: Gauss–Seidel forward and backward in the
           unknown ordering, and again in each extra ordering the caller gives (the assembly
           gives the ordering with y reversed). Upwind transport along a heading only looks
           downstream, so the four sweeps (x±, y±) invert the transport of each heading quadrant
           exactly and leave the weak θ coupling to GMRES. No set-up beyond one permuted copy of A.
``rs``     Classical Ruge–Stüben AMG (pyamg) as a preconditioner for GMRES.
``air``    Approximate ideal restriction AMG (pyamg), made for upwinded advection.
``sa``     Smoothed aggregation, non-symmetric variant (pyamg).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import SolverError

__all__ = ["Solver", "SweepPreconditioner", "make_solver", "SOLVERS"]

SOLVERS = ("auto", "direct", "sweep", "rs", "air", "sa")


@dataclass
class Solver:
    """A configured solver; call it as ``solver(A, b) -> (x, stats)``.

    Parameters
    ----------
    name : str
        One of :data:`SOLVERS`.
    tol : float
        Required true relative residual.
    maxiter : int
        Krylov iteration budget, over all restarts.
    accel : str
        Krylov method for the AMG solvers (``gmres``, ``bicgstab``, ``fgmres``).
    direct_limit : int
        Largest system ``auto`` solves directly.
    amg_options : dict
        Passed to the pyamg solver factory.
    """

    name: str = "auto"
    tol: float = 1e-10
    maxiter: int = 400
    accel: str = "gmres"
    direct_limit: int = 20_000
    amg_options: dict = field(default_factory=dict)
    hierarchy: object = field(default=None, repr=False)

    def __post_init__(self):
        if self.name not in SOLVERS:
            raise ValueError(f"unknown solver {self.name!r}; valid solvers: {', '.join(SOLVERS)}")
        if not (0 < self.tol < 1):
            raise ValueError(f"solver tol must be in (0, 1), got {self.tol!r}")

    def resolved_name(self, n: int) -> str:
        """The concrete method used for ``n`` unknowns."""
        if self.name == "auto":
            return "direct" if n <= self.direct_limit else "sweep"
        return self.name

    def setup(self, A, orderings=()):
        """Build (and keep) the preconditioner for ``A``; returns the set-up time in s."""
        import pyamg

        t0 = time.perf_counter()
        name = self.resolved_name(A.shape[0])
        if name == "sweep":
            self.hierarchy = SweepPreconditioner(A, orderings)
        elif name == "rs":
            self.hierarchy = pyamg.ruge_stuben_solver(A, **self.amg_options)
        elif name == "air":
            self.hierarchy = pyamg.air_solver(A, **{"filter_operator": (True, 1e-4), **self.amg_options})
        elif name == "sa":
            self.hierarchy = pyamg.smoothed_aggregation_solver(A, **{"symmetry": "nonsymmetric", **self.amg_options})
        else:
            raise ValueError(f"solver {name!r} has no set-up")
        return time.perf_counter() - t0

    def __call__(self, A, b, x0=None, reuse: bool = False, orderings=()):
        """Solve ``A x = b``.

        Parameters
        ----------
        A : scipy.sparse matrix, b : (n,) array
        x0 : (n,) array, optional
            Initial guess for the iterative solvers.
        reuse : bool
            Keep the hierarchy from an earlier :meth:`setup` (same matrix, new right-hand side).
        orderings : sequence of (n,) int arrays
            Extra unknown orderings (permutations) for the ``sweep`` preconditioner.

        Returns
        -------
        x : (n,) array
        stats : dict
            ``method``, ``unknowns``, ``nonzeros``, ``setup_s``, ``solve_s``, ``iterations``,
            ``residual`` (true, relative), plus ``levels`` and ``operator_complexity`` for AMG.
        """
        n = A.shape[0]
        name = self.resolved_name(n)
        bnorm = float(np.linalg.norm(b)) or 1.0
        stats = {"method": name, "unknowns": int(n), "nonzeros": int(A.nnz)}
        if name == "direct":
            import scipy.sparse.linalg as spla

            t0 = time.perf_counter()
            x = spla.spsolve(A.tocsc(), b)
            stats.update(setup_s=0.0, solve_s=time.perf_counter() - t0, iterations=1)
        else:
            setup_s = 0.0 if (reuse and self.hierarchy is not None) else self.setup(A, orderings)
            ml = self.hierarchy
            t0 = time.perf_counter()
            x = np.zeros(n) if x0 is None else np.array(x0, float)
            its, inner_tol = 0, self.tol
            while its < self.maxiter:
                res: list = []
                x = ml.solve(b, x0=x, tol=inner_tol, accel=self.accel, maxiter=self.maxiter - its, residuals=res)
                its += max(len(res) - 1, 1)
                true = np.linalg.norm(b - A @ x) / bnorm
                if true <= self.tol:
                    break
                # the Krylov method measured a different (preconditioned) residual: ask it for more
                inner_tol *= min(0.5, 0.5 * self.tol / true)
            stats.update(setup_s=setup_s, solve_s=time.perf_counter() - t0, iterations=its)
            if hasattr(ml, "levels"):
                stats.update(levels=len(ml.levels), operator_complexity=float(ml.operator_complexity()))
        residual = float(np.linalg.norm(b - A @ x) / bnorm)
        stats["residual"] = residual
        if not np.all(np.isfinite(x)):
            raise SolverError(f"{name} solver returned non-finite values ({n} unknowns)")
        if residual > self.tol:
            raise SolverError(
                f"{name} solver reached true relative residual {residual:.2e} > tol {self.tol:.1e} "
                f"after {stats['iterations']} iterations; raise maxiter or try another solver ({', '.join(SOLVERS)})"
            )
        return x, stats


def make_solver(name: str = "auto", **options) -> Solver:
    """A :class:`Solver` by name; unknown names or options raise ``ValueError``."""
    try:
        return Solver(name, **options)
    except TypeError as exc:
        raise ValueError(f"bad solver option: {exc}") from None


class SweepPreconditioner:
    """Gauss–Seidel transport sweeps, forward and backward, in the matrix ordering and in each
    extra ordering; used as a GMRES preconditioner through :meth:`solve` (same calling
    convention as a pyamg hierarchy's ``solve``)."""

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

    @staticmethod
    def _gs(M, x, b):
        from pyamg import amg_core

        n = M.shape[0]
        amg_core.gauss_seidel(M.indptr, M.indices, M.data, x, b, 0, n, 1)
        amg_core.gauss_seidel(M.indptr, M.indices, M.data, x, b, n - 1, -1, -1)

    def apply(self, r):
        """One preconditioner application: all sweeps from a zero guess."""
        r = np.ascontiguousarray(r, dtype=float)
        z = np.zeros(self.n)
        self._gs(self.A, z, r)
        for perm, Ap in self.copies:
            zp, rp = z[perm], r[perm]
            self._gs(Ap, zp, rp)
            z[perm] = zp
        return z

    def solve(self, b, x0, tol, accel, maxiter, residuals):
        """GMRES (scipy, restarted every 60) preconditioned by :meth:`apply`."""
        import scipy.sparse.linalg as spla

        M = spla.LinearOperator((self.n, self.n), matvec=self.apply, dtype=float)
        restart = 60

        def count(_):
            residuals.append(0.0)

        residuals.append(0.0)
        x, _ = spla.gmres(self.A, b, x0=x0, rtol=tol, atol=0.0, restart=restart,
                          maxiter=max(1, -(-maxiter // restart)), M=M, callback=count, callback_type="pr_norm")
        return x
