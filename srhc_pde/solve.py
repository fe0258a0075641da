"""Linear solvers for the field equations, chosen by name (DESIGN §4).

``make_solver(name, **options)`` returns a :class:`Solver`; ``solver(A, b)`` returns the
solution and a statistics dict. Every solve checks the *true* relative residual
‖b − Ax‖/‖b‖ itself (pyamg's GMRES reports preconditioned residuals) and restarts the
Krylov method from the current iterate until it meets the tolerance or the iteration budget
is spent; then it raises :class:`~srhc_pde.errors.SolverError`.

Solvers
-------
``auto``   ``direct`` below ``direct_limit`` unknowns (default 20 000), else ``rs``.
``direct`` SuperLU (scipy). Exact to round-off; memory and time grow fast with size.
``rs``     Classical Ruge–Stüben AMG (pyamg) as a preconditioner for GMRES.
``air``    Approximate ideal restriction AMG (pyamg), made for upwinded advection.
``sa``     Smoothed aggregation, non-symmetric variant (pyamg).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import SolverError

__all__ = ["Solver", "make_solver", "SOLVERS"]

SOLVERS = ("auto", "direct", "rs", "air", "sa")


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
            return "direct" if n <= self.direct_limit else "rs"
        return self.name

    def setup(self, A):
        """Build (and keep) the AMG hierarchy for ``A``; returns the setup time in s."""
        import pyamg

        t0 = time.perf_counter()
        name = self.resolved_name(A.shape[0])
        if name == "rs":
            self.hierarchy = pyamg.ruge_stuben_solver(A, **self.amg_options)
        elif name == "air":
            self.hierarchy = pyamg.air_solver(A, **{"filter_operator": (True, 1e-4), **self.amg_options})
        elif name == "sa":
            self.hierarchy = pyamg.smoothed_aggregation_solver(A, **{"symmetry": "nonsymmetric", **self.amg_options})
        else:
            raise ValueError(f"solver {name!r} has no AMG set-up")
        return time.perf_counter() - t0

    def __call__(self, A, b, x0=None, reuse: bool = False):
        """Solve ``A x = b``.

        Parameters
        ----------
        A : scipy.sparse matrix, b : (n,) array
        x0 : (n,) array, optional
            Initial guess for the iterative solvers.
        reuse : bool
            Keep the hierarchy from an earlier :meth:`setup` (same matrix, new right-hand side).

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
            setup_s = 0.0 if (reuse and self.hierarchy is not None) else self.setup(A)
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
            stats.update(setup_s=setup_s, solve_s=time.perf_counter() - t0, iterations=its,
                         levels=len(ml.levels), operator_complexity=float(ml.operator_complexity()))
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
