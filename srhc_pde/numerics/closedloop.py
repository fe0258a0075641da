"""The implemented controller in closed loop, by PDE: success probabilities (DESIGN §6).

With the quantized command c(q) at every node, the success probability p solves the
closed-loop backward equation

    s_c(q) (cos θ, sin θ)·∇p + ω_c(q) ∂θ p + ½ σ² ∂θθ p = 0,   p = goal data on ∂E, 0 on ∂D,

assembled by the same operator and solver as g (in the default aligned scheme the chain's jumps
follow each command's arc; in the upwind scheme the θ-drift is upwinded). Chaining legs
backwards (p_i's goal data = p_{i+1} at the same world state) gives the probability that the
whole mission succeeds. The command at a node is the quantized ω* *at that node*; the
simulated controller quantizes the interpolated ω*, which differs only within a cell of a
command boundary. The Monte Carlo counterpart is :mod:`srhc_pde.montecarlo.missionsim`.
"""

from __future__ import annotations

import time

import numpy as np

from ..core.errors import ArgumentError
from ..core.feedback import node_commands
from ..core.field import Field, FieldKind
from ..core.grid import INTERIOR
from ..core.legs import Leg, chained_goal

__all__ = ["closed_loop_field", "prepare_closed_loop", "ClosedLoopProblem", "mission_success_fields",
           "extrapolated_success", "CLOSED_LOOP_TOL"]

#: The closed-loop solve's stop (true relative residual) unless the solver options give ``tol``.
#: 1e-6 by measurement against solves to 1e-12 (scratch, default resolution; the fields' 1e-8 is
#: for ω*, a derivative of log g, which a closed loop does not take): on the left, right and a
#: 140 × 200 mm corridor leg, both profiles, p moves by at most 6.7e-5 (the 1e-8 stop: 9.0e-7) in
#: one or two steps fewer (5–6 instead of 6–8); chained, the 8-leg slow-profile plan through the clutter
#: room's mission success by 5.0e-6 and its fields by at most 7.3e-5 (48 steps instead of 58, the
#: chain 27.6 s against 33.2 s), the 13-leg slalom's by 7.4e-6 (70 steps instead of 85). The
#: closed-loop PDE's own error against Monte Carlo is up to 0.048 (README, "Known limits").
CLOSED_LOOP_TOL = 1e-6


def closed_loop_field(field: Field, profile, model, goal_value=1.0, commands: np.ndarray | None = None,
                      solver: str = "auto", *, h: float | None = None, n_theta: int | None = None,
                      **solver_options) -> Field:
    """Success probability of a fixed command policy on one leg, as a Field (``g`` = p).

    Parameters
    ----------
    field : Field
        The leg's solved field (grid, labels, ω*).
    profile : RobotProfile
    model : DubinsModel
        Supplies σ (the speed and turn rate come from the commands).
    goal_value : float or callable
        Dirichlet data on the goal (chaining: the next leg's success probability).
    commands : (nx, ny, nθ) int array, optional
        Command index per node; default the quantized ω* (:func:`node_commands`).
    solver, **solver_options
        As for :func:`~srhc_pde.numerics.solvers.make_solver`; ``tol`` defaults to
        :data:`CLOSED_LOOP_TOL`.
    h, n_theta : optional
        Solve on this grid instead of the field's, each node commanded as the controller commands
        at that state (:func:`~srhc_pde.core.feedback.applied_commands`: the quantized *interpolated*
        ω*, the neutral command where it is undefined). The chain's sideways spread is first order
        in h, so a finer grid predicts the same controller better near walls: at h = 0.5 mm
        against 1 mm (nθ = 64), 24 instead of 22 of 30 start states inside the Monte Carlo 99 %
        interval, errors up to 0.027 instead of 0.048, at four times the unknowns and about 30 s a
        leg (``validation/closed_loop_check.py --finer 0.5:64``). Keep nθ with h: with too few
        headings for h the arcs' heading interpolation outgrows the noise and the solve warns
        (:class:`~srhc_pde.core.errors.HeadingResolutionWarning`; at h = 0.5 mm, nθ = 32 on 41–65 % of
        the rows, and one start state with Monte Carlo 0.013 then reads exactly 0).
    """
    return prepare_closed_loop(field, profile, model, commands, solver, h=h, n_theta=n_theta,
                               **solver_options).solve(goal_value)


def prepare_closed_loop(field: Field, profile, model, commands: np.ndarray | None = None, solver: str = "auto", *,
                        h: float | None = None, n_theta: int | None = None, set_up: bool = True,
                        **solver_options) -> "ClosedLoopProblem":
    """The closed-loop system of :func:`closed_loop_field` assembled and its solver set up, before
    the goal data are known (they enter only the right-hand side): a chained leg is prepared while
    the next leg solves (:func:`~srhc_pde.missions.fields.closed_loop_legs` on two workers).
    Arguments as for :func:`closed_loop_field`; :meth:`ClosedLoopProblem.solve` takes the goal data.
    ``set_up=False`` leaves the solver's set-up to :meth:`ClosedLoopProblem.set_up` (or the solve)."""
    from .assembly import DEFERRED, Discretization
    from .solvers import make_solver

    grid, labels = field.grid, field.labels
    if h is not None or n_theta is not None:
        if commands is not None:
            raise ArgumentError("commands are given per node of the field's grid: pass commands or h / n_theta, "
                                "not both")
        grid, labels, cmd = _controller_on_grid(field, profile, h, n_theta)
    else:
        cmd = node_commands(field, profile) if commands is None else np.asarray(commands, dtype=np.int64)
    flat = cmd.ravel()
    unknowns = grid.nodes_labelled(labels, INTERIOR)
    c = flat[unknowns]
    if np.any(c < 0):
        raise ArgumentError("every interior node needs a command (ω* undefined somewhere)")
    sigma = model.sigma if model.sigma_is_constant else (lambda q: model.sigma_at(q[:, 0], q[:, 1], q[:, 2]))
    t0 = time.perf_counter()
    family = Discretization(grid, labels, profile.speeds[c], sigma, omega=profile.rates[c], goal_value=DEFERRED,
                            scheme=field.meta.get("scheme", "upwind"), domain=field.domain, classes=c)
    slv = make_solver(solver, **{"tol": CLOSED_LOOP_TOL, **solver_options})
    slv.assemble_ahead(family)
    system = family.system()
    assembly_s = time.perf_counter() - t0
    rate = np.where(cmd >= 0, profile.rates[np.maximum(cmd, 0)], 0.0)
    meta = {"model": model.describe(), "scheme": field.meta.get("scheme"), "profile": profile.name}
    problem = ClosedLoopProblem(field.domain, grid, labels, rate, meta, family, system, slv, assembly_s)
    if set_up:
        problem.set_up()
    return problem


class ClosedLoopProblem:
    """A closed-loop system assembled and set up (:func:`prepare_closed_loop`), solved once for
    its goal data by :meth:`solve`."""

    def __init__(self, domain, grid, labels, rate, meta, family, system, solver, assembly_s):
        self.domain, self.grid, self.labels, self.rate, self.meta = domain, grid, labels, rate, meta
        self._parts = [family, system, solver, None]
        self.assembly_s = assembly_s

    def set_up(self) -> None:
        """Set the solver up (the multigrid hierarchy), if not done yet."""
        family, system, slv, ml = self._check()
        if ml is None:
            self._parts[3] = slv.setup(system.A, family)

    def _check(self):
        if self._parts is None:
            raise ArgumentError("this closed-loop problem is solved already; prepare it again")
        return self._parts

    @property
    def goal_states(self) -> np.ndarray:
        """``(s, 3)``: the local states where :meth:`solve` needs the goal data."""
        return self._check()[1].goal.states

    def solve(self, goal_value=1.0) -> Field:
        """The success field with ``goal_value`` on the goal: a float, a callable as for
        :func:`closed_loop_field`, or the ``(s,)`` values at :attr:`goal_states`. Once: the system
        and hierarchy are let go (memory)."""
        self.set_up()
        family, system, slv, ml = self._check()
        self._parts = None
        scalar = not callable(goal_value) and np.ndim(goal_value) == 0
        if not scalar and not callable(goal_value):  # the values at the goal states
            values = np.asarray(goal_value, dtype=float)
            if values.shape != (len(system.goal.states),):
                raise ArgumentError(f"goal values must be one per goal state ({len(system.goal.states)}), "
                                    f"got shape {values.shape}")
            goal_value = lambda q: values  # noqa: E731 - evaluated at exactly those states
        system = system.with_goal(goal_value)
        p, stats = slv(system.A, system.b, family=family, preconditioner=ml)
        stats.update(assembly_s=self.assembly_s, setup_s=0.0 if ml is None else ml.setup_s)
        del family, ml
        full = np.clip(system.full(p), 0.0, 1.0).reshape(self.grid.shape)
        meta = {**self.meta, "stats": stats}
        return Field(self.domain, self.grid, full, self.rate, self.labels, meta, kind=FieldKind.CLOSED_LOOP,
                     method="closed-loop", goal_value=float(goal_value) if scalar else None)


def _controller_on_grid(field: Field, profile, h, n_theta):
    """Grid, labels and per-node command index of the controller of ``field`` on another grid."""
    from ..core.feedback import applied_commands
    from ..core.grid import classify_nodes
    from .fieldsolve import make_grid

    grid = make_grid(field.domain, field.grid.h if h is None else h, field.grid.n_theta if n_theta is None else n_theta)
    labels = classify_nodes(grid, field.domain)
    nodes = grid.nodes_labelled(labels, INTERIOR)
    cmd = np.full(grid.size, -1, dtype=np.int64)
    cmd[nodes] = applied_commands(field, profile, grid.node_states(nodes))
    return grid, labels, cmd.reshape(grid.shape)


def mission_success_fields(legs, profile, model, **solver_options) -> list[Field]:
    """Chained closed-loop success fields, last leg first solved: ``out[i]`` is P[finish the mission
    from leg i], with leg i's goal data taken from ``out[i + 1]``. ``solver_options`` (and ``h``,
    ``n_theta`` for a finer closed-loop grid) go to :func:`closed_loop_field`."""
    out: list[Field | None] = [None] * len(legs)
    for i in range(len(legs) - 1, -1, -1):
        goal = 1.0 if i == len(legs) - 1 else chained_goal(legs[i], Leg(out[i + 1], legs[i + 1].pose))
        out[i] = closed_loop_field(legs[i].field, profile, model, goal_value=goal, **solver_options)
    return out


def extrapolated_success(p_fine, p_coarse, h_fine: float, h_coarse: float):
    """Closed-loop success probabilities extrapolated to h → 0 from two grids (Richardson, first order).

    The closed-loop PDE's error near walls is first order in h (the landing interpolation's
    sideways spread; README, "Known limits"), so with the same controller solved at ``h_coarse``
    and ``h_fine`` the leading error cancels in  p_fine + (p_fine − p_coarse) / (r − 1),
    r = h_coarse / h_fine, clipped to [0, 1]. Measured on the 30 start states of
    ``validation/closed_loop_check.py`` (h = 1 and 0.5 mm): largest error against 10 000-run
    Monte Carlo 0.048 (h = 1) and 0.027 (h = 0.5) → 0.006.

    Raises
    ------
    ArgumentError
        ``h_fine`` not below ``h_coarse``.
    """
    if not 0 < h_fine < h_coarse:
        raise ArgumentError(f"extrapolation needs 0 < h_fine < h_coarse, got h_fine = {h_fine:g} mm, "
                            f"h_coarse = {h_coarse:g} mm")
    r = h_coarse / h_fine
    pf, pc = np.asarray(p_fine, float), np.asarray(p_coarse, float)
    return np.clip(pf + (pf - pc) / (r - 1.0), 0.0, 1.0)
