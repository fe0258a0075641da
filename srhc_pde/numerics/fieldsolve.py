"""``solve_field``: domain + model → Field, the package's main entry point."""

from __future__ import annotations

import dataclasses
import time
from ..core.resources import package_version

import numpy as np

from ..core.domain import Domain
from ..core.errors import ArgumentError, GridError, SolverError
from ..core.field import Field, FieldKind, omega_from_g
from ..core.grid import Grid, classify_nodes
from ..core.model import DubinsModel
from .assembly import SCHEMES, Discretization, GoalValue
from ..core.patch import GoalPatch
from .goalpatch import edge_values, patch_domain, patch_start
from .solvers import make_solver

__all__ = ["solve_field", "add_goal_patch", "goal_patch_grid", "default_resolution", "make_grid", "DEFAULT_SCHEME", "DEFAULT_H", "DEFAULT_N_THETA", "MAX_PRINCIPLE_TOL"]

DEFAULT_SCHEME = "aligned"
#: Default resolution, chosen by measurement (validation/results/bench_solve.json): the aligned
#: scheme at h = 1 mm, nθ = 64 meets RMS ≤ 0.008 and max ≤ 0.04 against the Monte Carlo
#: reference on all three canonical domains (about 3 s a solve on this project's 2-core machines:
#: validation/results/bench_solve_layout.json).
DEFAULT_H = 1.0
DEFAULT_N_THETA = 64
#: Round-off allowance for 0 ≤ g ≤ 1, plus ten times the solver's tolerance (the algebraic error it
#: leaves); anything further out is a solver failure.
MAX_PRINCIPLE_TOL = 1e-7


def default_resolution(domain: Domain) -> tuple[float, int]:
    """The default ``(h mm, nθ)`` for a domain."""
    return DEFAULT_H, DEFAULT_N_THETA


def make_grid(domain: Domain, h: float | None = None, n_theta: int | None = None) -> Grid:
    """The grid covering ``domain`` at the given (or default) resolution, with its checks.

    Raises
    ------
    GridError
        Non-positive h, too few headings, or a goal radius under two grid cells.
    """
    dh, dn = default_resolution(domain)
    h = dh if h is None else h
    n_theta = dn if n_theta is None else n_theta
    if isinstance(n_theta, float) and n_theta.is_integer():
        n_theta = int(n_theta)
    if not isinstance(n_theta, (int, np.integer)) or n_theta < 4:
        raise GridError(f"n_theta must be an integer >= 4, got {n_theta!r}")
    grid = Grid.covering(domain.region.bounds, h, int(n_theta))
    if domain.goal.radius < 2 * grid.h:
        raise GridError(
            f"domain {domain.name!r}: goal radius {domain.goal.radius:g} mm is under two grid cells "
            f"(h = {grid.h:g} mm); use h <= {domain.goal.radius / 2:g} mm"
        )
    return grid


def solve_field(domain: Domain, model: DubinsModel, h: float | None = None, n_theta: int | None = None,
                *, scheme: str = DEFAULT_SCHEME, solver: str = "auto", method: str = "pde", progress=None,
                goal_patch: GoalPatch | None = None, **solver_options) -> Field:
    """Solve the backward Kolmogorov equation for g on one domain.

    Parameters
    ----------
    domain : Domain
    model : DubinsModel
    h : float, optional
        Grid spacing in mm (default: :func:`default_resolution`).
    n_theta : int, optional
        Number of headings.
    scheme : str
        Discretization, a name from :data:`srhc_pde.numerics.assembly.SCHEMES`.
    solver : str
        Linear solver, a name from :data:`srhc_pde.numerics.solvers.SOLVERS`.
    method : str
        ``"pde"`` (this package's solve) or ``"montecarlo"``: the original offline procedure, g at
        every node by Monte Carlo (options ``n_paths`` (default 500), ``dt``, ``seed``, ``workers``,
        ``scheduler`` for a Dask cluster);
        expensive by nature, it reports its projected run time through ``progress`` first.
    progress : callable, optional
        Called with a short message at each stage (the CLI prints them).
    goal_patch : GoalPatch, optional
        Also solve on a finer grid around the goal disc (:mod:`srhc_pde.core.patch`); the field's
        :meth:`~srhc_pde.core.field.Field.probability` reads from it near the goal. ``method="pde"`` only.
    **solver_options
        ``tol``, ``maxiter``, ``accel``, ``direct_limit``, ``amg_options``, ``coarsest``,
        ``coarse_sweeps`` (see :class:`~srhc_pde.numerics.solvers.Solver`).

    Returns
    -------
    Field
        With ``stats``: ``unknowns``, ``nonzeros``, ``iterations``, ``residual``, ``assembly_s``,
        ``setup_s``, ``solve_s``, ``max_principle_violation``.

    Raises
    ------
    GridError, SolverError, ValueError
        Bad resolution, unknown scheme or solver, or a solve that fails its checks.
    """
    say = progress or (lambda msg: None)
    if method == "montecarlo":
        from ..montecarlo.fieldestimate import montecarlo_field

        mc_opts = {k: solver_options.pop(k) for k in ("n_paths", "dt", "seed", "workers", "scheduler")
                   if k in solver_options}
        if solver_options or goal_patch is not None:
            extra = sorted(solver_options) + (["goal_patch"] if goal_patch is not None else [])
            raise ArgumentError(f"options {extra} do not apply to method='montecarlo'")
        field = montecarlo_field(domain, model, make_grid(domain, h, n_theta), progress=progress, **mc_opts)
        field.meta["package_version"] = package_version()
        return field
    if method != "pde":
        raise ArgumentError(f"unknown method {method!r}; valid methods: pde, montecarlo")
    if scheme not in SCHEMES:
        raise ArgumentError(f"unknown scheme {scheme!r}; valid schemes: {', '.join(sorted(SCHEMES))}")
    slv = make_solver(solver, **solver_options)
    grid = make_grid(domain, h, n_theta)
    where = None if goal_patch is None else goal_patch_grid(domain, grid, goal_patch)  # checked before any work
    field = _solve_pde(domain, model, grid, scheme, slv, say)
    return field if goal_patch is None else _add_patch(field, model, goal_patch, where, slv, say)


def add_goal_patch(field: Field, model: DubinsModel, goal_patch: GoalPatch, *, solver: str = "auto",
                   progress=None, **solver_options) -> Field:
    """``field`` with a goal patch (:mod:`srhc_pde.core.patch`) solved with ``field``'s g on its edges.

    Parameters
    ----------
    field : Field
        A PDE hit-probability field of ``model`` (:func:`solve_field`); its scheme is the patch's.
    model : DubinsModel
    goal_patch : GoalPatch
    solver, progress, **solver_options
        As for :func:`solve_field`.

    Raises
    ------
    ArgumentError, GridError
        Not a plain g field, or a patch no finer than the field or too coarse for the goal.
    """
    if field.kind is not FieldKind.HIT_PROBABILITY or field.method != "pde" or field.goal_value != 1.0:
        raise ArgumentError("goal patches are solved for PDE fields of g (solve_field), not this field")
    if field.meta.get("scheme") not in SCHEMES:
        raise ArgumentError(f"unknown scheme {field.meta.get('scheme')!r} in the field's metadata")
    if field.meta.get("model") != model.describe():
        raise ArgumentError(f"the field was solved for the model {field.meta.get('model')}, not {model.describe()}")
    where = goal_patch_grid(field.domain, field.grid, goal_patch)
    return _add_patch(field, model, goal_patch, where, make_solver(solver, **solver_options),
                      progress or (lambda msg: None))


def goal_patch_grid(domain: Domain, grid: Grid, goal_patch: GoalPatch) -> tuple[Domain, Grid]:
    """The domain and grid of ``goal_patch`` on ``domain`` enclosed by ``grid``, checked (no solve).

    Raises
    ------
    ArgumentError, GridError
        A patch no finer than ``grid``, or too coarse for the goal radius.
    """
    if goal_patch.h >= grid.h:
        raise ArgumentError(f"a goal patch must be finer than the field: patch h = {goal_patch.h:g} mm, "
                            f"field h = {grid.h:g} mm")
    pd = patch_domain(domain, goal_patch)
    return pd, make_grid(pd, goal_patch.h, grid.n_theta if goal_patch.n_theta is None else goal_patch.n_theta)


def _add_patch(field: Field, model: DubinsModel, goal_patch: GoalPatch, where, slv, say) -> Field:
    """``field`` with the patch solved on ``where`` = (domain, grid) from :func:`goal_patch_grid`."""
    pd, pgrid = where
    say(f"goal patch: h = {goal_patch.h:g} mm within {goal_patch.margin:g} mm of the goal")
    field = dataclasses.replace(field, patch=None, goal_patch=None)  # a patch already there is replaced, not used
    patch = _solve_pde(pd, model, pgrid, field.meta["scheme"], slv, say, wall_value=edge_values(field), start=field)
    return dataclasses.replace(field, patch=patch, goal_patch=goal_patch)


def _solve_pde(domain: Domain, model: DubinsModel, grid: Grid, scheme: str, slv, say,
               wall_value: GoalValue = 0.0, start: Field | None = None) -> Field:
    """The PDE solve of :func:`solve_field` on one grid (``wall_value``: data beyond the walls).

    ``start``: an enclosing field (a goal patch's). Its g starts the solve (4 → 3 steps for the
    left domain's 0.25 mm patch), and the coarse levels are assembled beside the patch's own
    (:meth:`~srhc_pde.numerics.solvers.Solver.assemble_ahead`; a patch's peak is not a solve's)."""
    t0 = time.perf_counter()
    labels = classify_nodes(grid, domain)
    sigma = model.sigma if model.sigma_is_constant else (lambda q: model.sigma_at(q[:, 0], q[:, 1], q[:, 2]))
    family = Discretization(grid, labels, model.v, sigma, scheme=scheme, domain=domain, wall_value=wall_value)
    if start is not None:
        slv.assemble_ahead(family)
    system = family.system()
    assembly_s = time.perf_counter() - t0
    x0 = None if start is None else patch_start(start, grid, system.unknowns)
    n = system.A.shape[0]
    say(f"assembled {n:,} unknowns ({system.A.nnz:,} nonzeros) in {assembly_s:.2f} s; solving with "
        f"{slv.resolved_name(n, family)}")
    p, stats = slv(system.A, system.b, x0=x0, family=family)
    del x0
    violation = float(max(0.0, -p.min(), p.max() - 1.0))
    allowance = MAX_PRINCIPLE_TOL + 10 * getattr(slv, "tol", 0.0)
    if violation > allowance:
        raise SolverError(
            f"solution leaves [0, 1] by {violation:.2e} (> {allowance:g}): the discrete maximum "
            "principle is violated, so the solve is not trustworthy; tighten tol or change solver"
        )
    g = system.full(p)
    del family, system, p  # both levels' matrices go before g and ω* are written (peak memory)
    g = np.clip(g, 0.0, 1.0, out=g).reshape(grid.shape)
    if model.sigma_is_constant:
        sigma2 = model.sigma**2
    else:
        X, Y, T = np.meshgrid(grid.x, grid.y, grid.theta, indexing="ij")
        sigma2 = model.sigma_at(X, Y, T) ** 2
    omega = omega_from_g(g, sigma2, grid.dtheta)
    stats.update(assembly_s=assembly_s, max_principle_violation=violation)
    say(f"set up and solved in {stats['setup_s'] + stats['solve_s']:.2f} s (set-up {stats['setup_s']:.2f} s, solve "
        f"{stats['solve_s']:.2f} s; {stats['iterations']} iterations, residual {stats['residual']:.1e})")
    meta = {"model": model.describe(), "scheme": scheme, "stats": stats, "package_version": package_version()}
    return Field(domain, grid, g, omega, labels, meta)
