"""Linear solvers for the field equations, chosen by name (DESIGN §4).

``make_solver(name, **options)`` returns a :class:`Solver`; ``solver(A, b)`` returns the
solution and a statistics dict. Every solve checks the *true* relative residual
‖b − Ax‖/‖b‖ itself (pyamg's GMRES reports preconditioned residuals) and restarts the
Krylov method from the current iterate until it meets the tolerance or the iteration budget
is spent; then it raises :class:`~srhc_pde.core.errors.SolverError`.

Solvers
-------
``auto``   ``direct`` up to ``direct_limit`` unknowns (default 2 000), else ``angular`` when the
           discretization family is given, else ``sweep``.
``direct`` SuperLU (scipy). Exact to round-off; memory and time grow fast with size (measured on the
           left domain: 3 680 unknowns 0.28 s against angular's 0.05 s, 17 760 unknowns 3.3 s
           against 0.03 s).
``angular`` The stationary iteration with an angular-multigrid V-cycle (θ-coarsened
           rediscretizations smoothed by transport sweeps, :mod:`srhc_pde.numerics.sweeps`), GMRES with it
           as preconditioner where a step contracts too little. Needs the discretization
           ``family``. Steps flat under refinement.
``sweep``  The same with the four transport sweeps alone (no coarse levels; they contract too
           little for the stationary phase, so in effect GMRES; iterations grow under refinement).
``rs``     Classical Ruge–Stüben AMG (pyamg) as a preconditioner for GMRES.
``air``    Approximate ideal restriction AMG (pyamg), made for upwinded advection.
``sa``     Smoothed aggregation, non-symmetric variant (pyamg).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from ..core.errors import ArgumentError, SolverError
from .orderings import MultigridFamily
from .sweeps import norm, residual_vector

__all__ = ["Solver", "make_solver", "SOLVERS"]

SOLVERS = ("auto", "direct", "angular", "sweep", "rs", "air", "sa")


@dataclass(frozen=True)
class Solver:
    """Solver settings (immutable); call it as ``solver(A, b) -> (x, stats)``.

    The preconditioner built for a matrix is a separate object (:meth:`setup`), so one settings
    object serves any number of systems; pass ``preconditioner=`` to reuse one for a new
    right-hand side of the same matrix.

    Parameters
    ----------
    name : str
        One of :data:`SOLVERS`.
    tol : float
        Required true relative residual. 1e-8 by measurement (``validation/tolerance_check.py``,
        default scheme and resolution, against a solve to 1e-12): g moves by at most 5.5e-7 on the
        canonical domains, 3.1e-7 in a 300 × 200 mm room and 1.4e-8 in the left leg's closed-loop
        field, and the quantized ω* command changes at 0.016–0.057 % of the interior nodes, none
        where g > 1e-3 (at 1e-10: 1.2e-10 – 9.8e-9 and 0.0001–0.001 %), in 1–2 fewer steps. A
        looser 1e-6 moves commands where g > 1e-3 (0.0001–0.0006 % of those nodes) and at
        0.24–0.79 % of all. (Closed-loop fields, which take no ω*, stop at
        :data:`~srhc_pde.numerics.closedloop.CLOSED_LOOP_TOL` unless told.)
    maxiter : int
        Krylov iteration budget, over all restarts.
    accel : str
        Krylov method for the AMG solvers (``gmres``, ``bicgstab``, ``fgmres``).
    direct_limit : int
        Largest system ``auto`` solves directly.
    amg_options : dict
        Passed to the pyamg solver factory.
    coarsest, coarse_sweeps : int
        Angular multigrid: fewest headings on a level, and smoothing rounds there. 32 and 3 by
        measurement (left leg, fresh processes): at nθ = 64 one coarse level of 32 headings solves
        in the same 6 steps as two (32 and 16) and saves assembling and setting up the third
        (total 3.7–3.9 s against 4.5–5.3 s); at nθ = 128 three levels take 7 steps (two took 14);
        at nθ ≤ 32 the sweeps alone take 5–6 on the canonical legs. Where steps contract slowly
        (large rooms, some closed loops) the hierarchy adds coarser levels itself, below
        ``coarsest`` (:meth:`~srhc_pde.numerics.sweeps.AngularMultigrid.deepen`).
    """

    name: str = "auto"
    tol: float = 1e-8
    maxiter: int = 400
    accel: str = "gmres"
    direct_limit: int = 2_000
    amg_options: dict = field(default_factory=dict)
    coarsest: int = 32
    coarse_sweeps: int = 3

    def __post_init__(self):
        if self.name not in SOLVERS:
            raise ArgumentError(f"unknown solver {self.name!r}; valid solvers: {', '.join(SOLVERS)}")
        if not (0 < self.tol < 1):
            raise ArgumentError(f"solver tol must be in (0, 1), got {self.tol!r}")
        if int(self.maxiter) != self.maxiter or self.maxiter < 1:
            raise ArgumentError(f"solver maxiter must be an integer >= 1, got {self.maxiter!r}")

    def resolved_name(self, n: int, family: MultigridFamily | None = None) -> str:
        """The concrete method used for ``n`` unknowns."""
        if self.name == "auto":
            if n <= self.direct_limit:
                return "direct"
            return "angular" if family is not None else "sweep"
        return self.name

    def assemble_ahead(self, family) -> None:
        """Start assembling the coarse levels that :meth:`setup` will need for the angular solver
        on a second thread (:meth:`~srhc_pde.numerics.assembly.Discretization.assemble_ahead`),
        before ``family.system()`` assembles the grid's own level on this one: the set-up then
        waits for what is left of them. Not where this process has one thread to itself
        (:func:`~srhc_pde.parallel.solve_threads`: the package's process pools, where it slowed
        the slalom's chained closed loops on two workers from 17.4 to 23.6 s). It costs the
        memory of both assemblies at once (the left field: a 365 MB peak against 302 MB, at
        0.89× the time), so the field solves, whose peak is the solve's, do not use it; closed
        loops and goal patches do."""
        from ..parallel import solve_threads
        from .sweeps import COARSE_DTYPE, coarse_levels

        if self.resolved_name(family.grid.size, family) == "angular" and solve_threads() >= 2:
            family.assemble_ahead(coarse_levels(family.n_theta, self.coarsest), COARSE_DTYPE)

    def setup(self, A, family: MultigridFamily | None = None):
        """The preconditioner (hierarchy) for ``A``, with ``setup_s`` set on it; None for ``direct``."""
        from .sweeps import AngularMultigrid, SweepPreconditioner

        t0 = time.perf_counter()
        name = self.resolved_name(A.shape[0], family)
        if name == "direct":
            return None
        if name == "angular":
            if family is None:
                raise ArgumentError("the angular solver needs the discretization family (use solve_field)")
            ml = AngularMultigrid(A, family.n_theta, family, self.coarsest, self.coarse_sweeps)
        elif name == "sweep":
            ml = SweepPreconditioner(A, family.orderings(family.n_theta) if family is not None else ())
        elif name in ("rs", "air", "sa"):
            import pyamg  # (only here: the angular solver needs one kernel of it, sweeps.gauss_seidel)

            if name == "rs":
                ml = pyamg.ruge_stuben_solver(A, **self.amg_options)
            elif name == "air":
                ml = pyamg.air_solver(A, **{"filter_operator": (True, 1e-4), **self.amg_options})
            else:
                ml = pyamg.smoothed_aggregation_solver(A, **{"symmetry": "nonsymmetric", **self.amg_options})
        else:
            raise ArgumentError(f"solver {name!r} has no set-up; valid solvers: {', '.join(SOLVERS)}")
        ml.setup_s = time.perf_counter() - t0
        return ml

    def __call__(self, A, b, x0=None, family: MultigridFamily | None = None, preconditioner=None):
        """Solve ``A x = b``.

        Parameters
        ----------
        A : scipy.sparse matrix, b : (n,) array
        x0 : (n,) array, optional
            Initial guess for the iterative solvers.
        family : MultigridFamily, optional
            The discretization ``A`` came from (:class:`~srhc_pde.numerics.assembly.Discretization`): the
            sweep orderings and θ-coarsened operators for ``sweep`` and ``angular``.
        preconditioner : optional
            From an earlier :meth:`setup` for the same ``A`` (its set-up time is not counted again).

        Returns
        -------
        x : (n,) array
        stats : dict
            ``method``, ``unknowns``, ``nonzeros``, ``setup_s``, ``solve_s``, ``iterations``,
            ``residual`` (true, relative), for the iterative methods ``krylov_residuals`` (the
            Krylov method's own residual norm after each iteration, relative to the first) and
            ``krylov_info`` (its last exit code: 0 converged to its tolerance, > 0 stopped at its
            iteration budget), plus ``levels`` and ``operator_complexity`` for AMG.
        """
        n = A.shape[0]
        name = self.resolved_name(n, family)
        bnorm = norm(b) or 1.0
        stats = {"method": name, "unknowns": int(n), "nonzeros": int(A.nnz)}
        if name == "direct":
            import scipy.sparse.linalg as spla

            t0 = time.perf_counter()
            x = spla.spsolve(A.tocsc(), b)
            stats.update(setup_s=0.0, solve_s=time.perf_counter() - t0, iterations=1)
        else:
            ml = preconditioner if preconditioner is not None else self.setup(A, family)
            setup_s = 0.0 if preconditioner is not None else ml.setup_s
            t0 = time.perf_counter()
            x = None if x0 is None else np.array(x0, float)  # (None: zeros the solve drops after its first step)
            its, inner_tol, history, info = 0, self.tol, [], 0
            while its < self.maxiter:
                res: list = []
                x, info = _krylov(ml, b, x, inner_tol, self.accel, self.maxiter - its, res)
                its += max(len(res) - 1, 1)
                history += [float(r) for r in res[1:]]
                true = norm(residual_vector(A, x, b)) / bnorm
                if true <= self.tol:
                    break
                # the Krylov method measured a different (preconditioned) residual: ask it for more
                inner_tol *= min(0.5, 0.5 * self.tol / true)
            first = history[0] if history and history[0] > 0 else 1.0
            stats.update(setup_s=setup_s, solve_s=time.perf_counter() - t0, iterations=its,
                         krylov_residuals=[r / first for r in history], krylov_info=int(info))
            if hasattr(ml, "levels"):
                stats.update(levels=len(ml.levels), operator_complexity=float(ml.operator_complexity()))
        residual = norm(residual_vector(A, x, b)) / bnorm
        stats["residual"] = residual
        if not np.all(np.isfinite(x)):
            raise SolverError(f"{name} solver returned non-finite values ({n} unknowns)")
        if residual > self.tol:
            raise SolverError(
                f"{name} solver reached true relative residual {residual:.2e} > tol {self.tol:.1e} "
                f"after {stats['iterations']} iterations; raise maxiter or try another solver ({', '.join(SOLVERS)})"
            )
        return x, stats


def _krylov(ml, b, x0, tol, accel, maxiter, residuals):
    """One Krylov solve with preconditioner ``ml``: ``(x, info)``; ``residuals`` gets the norms."""
    from .sweeps import KrylovPreconditioner

    if isinstance(ml, KrylovPreconditioner):
        return ml.solve(b, x0, tol, maxiter, residuals)
    # pyamg's hierarchies: their solve() records the residual norms and reports no exit code
    x = ml.solve(b, x0=x0, tol=tol, accel=accel, maxiter=maxiter, residuals=residuals)
    return x, int(len(residuals) - 1 >= maxiter)


def make_solver(name: str = "auto", **options) -> Solver:
    """A :class:`Solver` by name; unknown names or options raise ``ValueError``."""
    try:
        return Solver(name, **options)
    except TypeError as exc:
        valid = ", ".join(f.name for f in fields(Solver) if f.name != "name")
        raise ArgumentError(f"bad solver option ({exc}); valid options: {valid}") from None
