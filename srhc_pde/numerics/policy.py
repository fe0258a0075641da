"""The best policy over the robot's actual commands: maximize the success probability.

With command c moving the robot at speed s_c and turning at ω_c, the probability of reaching
the goal before a wall under the best feedback over the finite command set solves the monotone
HJB equation

    max_c [ s_c (cos θ, sin θ)·∇p + ω_c ∂θ p ] + ½ σ² ∂θθ p = 0,   p = goal data on E, 0 on ∂D.

Each command's generator is discretized by the same monotone scheme as g (rows
Σ_j r^c_ij (p_j − p_i)), so the discrete problem is the optimal-stopping-free control of a Markov
chain, solved by policy iteration: evaluate the current policy (one linear solve, warm-started),
then let every node take the command whose generator row is largest at the current p (keeping
its command on ties). Values never decrease between iterations (up to solver tolerance) and the
iteration stops when the policy stops changing. It starts from the best policy of the grid with
twice the spacing and half the headings (that one from the quantized ω* policy). While many nodes
still change command, a policy is evaluated only to a loose residual (``optimistic``: the policy
those evaluations lead to is then improved with exact ones, so the result is the same). Measured
(``validation/bench_policy.py``, slow profile): from the coarse start 19.9 s against 24.5 s on the
left leg at the default resolution, 95.7 s against 97.4 s on the benchmark room at 4 mm; from the
quantized ω* (no coarse start) 74 s against 122 s on that room at 6 mm.

Success alone does not price time: over open floor p* ≈ 1 whatever the command, so the commands
there tie and the policy an iteration ends at may circle (a changed room's did, until its run's
600 s ran out, once the evaluations' tolerances changed the iteration's path). By default the
policy therefore maximizes the probability of reaching the goal before a wall and before an
exponential clock of rate :data:`POLICY_DISCOUNT` (its rate added to every row's diagonal), and
the policy found is then evaluated without the clock: ``g`` is its success probability.

A row of the scheme depends only on its own node's coefficients, so every command's system is
assembled once (per heading resolution of the angular multigrid) and a policy's system is a row
gather from them (:class:`PolicySystems`): no assembly per iteration.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..core.field import Field
from .orderings import HeadingLevels

__all__ = ["best_policy", "PolicySystems", "OPTIMISTIC_UNTIL", "LOOSE_STEP", "POLICY_COARSEST",
           "POLICY_DISCOUNT"]


class PolicySystems(HeadingLevels):
    """The systems of a policy over the commands, by row selection (no assembly per policy).

    Every row of the monotone scheme depends only on its own node's coefficients, so the system
    of a policy (command index per unknown) is, row by row, the system of that row's command.
    Each command's system is assembled once per heading resolution and kept stacked; a policy's
    system is a CSR row gather. ``system(n_theta)`` and ``quadrant_ordering(n_theta)`` make this a
    ``family`` for the angular multigrid solver, coarse levels taking the policy injected to
    ``n_theta`` headings as :class:`~srhc_pde.numerics.assembly.Discretization` does with coefficient arrays.
    ``discount`` (1/s) is added to every row's diagonal: the rate of :func:`best_policy`'s clock.
    """

    def __init__(self, grid, labels, profile, sigma, goal_value=1.0, scheme: str = "aligned", domain=None,
                 discount: float = 0.0):
        self.grid, self.labels, self.profile, self.discount = grid, labels, profile, float(discount)
        self.sigma, self.goal_value, self.scheme, self.domain = sigma, goal_value, scheme, domain
        self._stacked: dict[int, tuple] = {}
        self._order: dict[int, tuple | None] = {}  # each level's sweep ordering, None: flat order
        self._current: dict[int, object] = {}
        self.policy = None

    def stacked(self, n_theta: int):
        """``(V, B, system)``: every command's matrix stacked by rows ``(C·n, n)``, right-hand sides
        ``(C, n)``, and one command's LinearSystem (unknowns and Dirichlet values are shared).

        Each command's coefficients are constants, so its regular rows come from tables and its
        system is in sweep order (:class:`~srhc_pde.numerics.assembly.Discretization`); where any
        command's cannot be (σ not constant, no regular row at this level) all are assembled in
        flat order, so that the rows of one policy always line up."""
        from .assembly import Discretization

        nt = int(n_theta)
        if nt not in self._stacked:
            prof = self.profile

            def assembled(from_tables):
                families = [Discretization(self.grid, self.labels, float(prof.speeds[c]), self.sigma,
                                           float(prof.rates[c]), self.goal_value, self.scheme, self.domain,
                                           from_tables=from_tables) for c in range(len(prof.commands))]
                return [f.system(nt) for f in families], [f.sweep_order(nt) for f in families]

            systems, orders = assembled(None)
            if any(o is None for o in orders) and any(o is not None for o in orders):
                systems, orders = assembled(False)
            if self.discount:  # the clock's rate on every row's diagonal (each row has its entry there)
                for system in systems:
                    system.A.setdiag(system.A.diagonal() + self.discount)
            self._order[nt] = orders[0]
            self._stacked[nt] = (sp.vstack([s.A for s in systems], format="csr"),
                                 np.stack([s.b for s in systems]), systems[0])
        return self._stacked[nt]

    def sweep_order(self, n_theta: int | None = None):
        """The commands' common sweep ordering at ``n_theta`` headings, None where their systems
        are in flat order (:meth:`stacked`)."""
        nt = self.level(n_theta)
        self.stacked(nt)
        return self._order[nt]

    def set_policy(self, policy: np.ndarray) -> None:
        """Command index per unknown of the full-resolution system."""
        self.policy = np.asarray(policy, dtype=np.int64)
        self._current = {}

    def gains(self, p: np.ndarray) -> np.ndarray:
        """Every command's generator row at ``p``: ``(n, C)`` of ``b_c − A_c p``."""
        V, B, _ = self.stacked(self.n_theta)
        return (B - (V @ p).reshape(B.shape)).T

    def system(self, n_theta: int | None = None):
        """The current policy's LinearSystem at ``n_theta`` headings (default: the grid's)."""
        from .assembly import LinearSystem

        nt = self.level(n_theta)
        if nt not in self._current:
            V, B, one = self.stacked(nt)
            pi = self._policy_at(nt)
            n = len(pi)
            self._current[nt] = LinearSystem(V[pi * n + np.arange(n)], B[pi, np.arange(n)], one.unknowns,
                                             one.node_values)
        return self._current[nt]

    def _policy_at(self, nt: int) -> np.ndarray:
        flat = self.natural(self.n_theta, self.policy)
        return self.layout(nt, flat.reshape(-1, self.n_theta)[:, :: self.n_theta // nt].ravel())

    def level_unknowns(self, n_theta: int) -> np.ndarray:
        return self.stacked(n_theta)[2].unknowns  # the same for every policy: no policy needed


def _coarse_start(field: Field, profile, model, goal_value, progress, solver, solver_options):
    """Initial policy from the best policy on the grid with twice the spacing and half the headings
    (itself started from the quantized ω*: a second, coarser level saved no iterations there).

    Returns the command of the nearest coarse node at every node (measured: 7 instead of 8 fine
    iterations on the left leg against :meth:`Field.command`'s best-corner rule, which is used
    where the nearest coarse node is not interior), the quantized ω* where both are undefined;
    the coarse p* at every node (flat, bilinear and linear in θ: the first solve's initial guess;
    :meth:`Field.probability` took 2.9 s of the benchmark room's 33 s there); and the coarse level's
    iteration record in a list. ``(None, None, [])`` when the grid is too coarse (under 32
    headings, or a goal under two coarse cells)."""
    from ..core.errors import SrhcError
    from ..core.feedback import node_commands
    from .fieldsolve import solve_field

    grid = field.grid
    if grid.n_theta % 2 or grid.n_theta // 2 < 16:
        return None, None, []
    try:
        coarse = solve_field(field.domain, model, h=2 * grid.h, n_theta=grid.n_theta // 2,
                             scheme=field.meta.get("scheme", "aligned"))
    except SrhcError:  # e.g. the goal would be under two coarse cells
        return None, None, []
    pc = best_policy(coarse, profile, model, goal_value, progress=progress, coarse_start=False, solver=solver,
                     **solver_options)
    q = grid.states()
    # the nearest coarse node's command (exact where the nodes coincide); the coarse field's
    # command rule where that node is not interior
    cg = pc.grid
    c = pc.policy[cg.nearest_nodes(q)].astype(np.int64)
    off = c < 0
    c[off] = pc.command(q[off])
    c = c.reshape(grid.shape)
    del q
    values = np.clip(pc.grid.resample(pc.g, grid), 0.0, 1.0)  # (a first guess: not Field.probability)
    pim = pc.meta["policy_iteration"]
    levels = [{"h": coarse.grid.h, "n_theta": coarse.grid.n_theta, "iterations": pim["iterations"],
               "changed": [r["changed"] for r in pim["history"]], "wall_s": pim["wall_s"]}]
    return np.where(c >= 0, c, node_commands(field, profile)), values, levels


#: Fewest headings on a coarse level of the angular multigrid in ``best_policy``'s evaluations
#: (the field solves' default is 32). Its coarse levels are assembled once and serve every
#: evaluation, and a policy's chain, unlike g's, has long excursions that the sweeps alone do not
#: shorten: on the re-planning room at 4 mm / 32 headings (slow profile) an exact evaluation took
#: 26–39 steps with no coarse level and 4–5 with levels of 16 and 8 headings (best policy 59.5 s
#: against 96.9 s, one run each; 16 alone: 6–12 steps, 80.4 s); on the left leg at the default
#: resolution 1–5 steps either way (27.5–31.7 s, within the machine's noise).
POLICY_COARSEST = 8

#: The rate (1/s) of :func:`best_policy`'s clock. Without one, p* ≈ 1 over open floor whatever
#: the command, the commands there tie, and the policy the iteration ends at can circle: flying
#: a changed room's best policy (a test's 1.2 m room with a new box, 8 mm / 16 headings, octoroach,
#: seed 5) the robot reached the goal in 92 s, and wandered until its 600 s ran out once the loose
#: evaluations' tolerances (:data:`LOOSE_STEP`) changed the iteration's path; with this clock it
#: arrived in 66 s both ways. The policy found gives up at most the rate times its mean time to
#: the goal of success (1e-3 for 100 s).
POLICY_DISCOUNT = 1e-5

#: ``best_policy``'s evaluations are loose (``optimistic``) while more than this fraction of the
#: nodes change command in an iteration.
OPTIMISTIC_UNTIL = 1e-3

#: A loose evaluation after which no node changes command is a fixed point of the loose values
#: only: the evaluations after it are this much tighter, still loose while many nodes change
#: (until as tight as the solver's ``tol``). Measured on the benchmark room with the blocked
#: scenario's box (4 mm / 32 headings, slow profile, no clock, scratch): exact evaluations from
#: there took 8 of 12 iterations, 6 solver steps each while 280 000 nodes still changed command;
#: with this ladder 2 of 13, 20 solver steps in all against 35.
LOOSE_STEP = 1e-2


def best_policy(field: Field, profile, model, goal_value=1.0, max_iter: int = 20, initial=None,
                progress=None, coarse_start: bool = True, solver: str = "auto", optimistic: float | None = 1e-3,
                discount: float | None = None, **solver_options) -> Field:
    """Policy iteration for the success-maximizing command field on one leg.

    Parameters
    ----------
    field : Field
        The leg's solved field (grid, labels, scheme; its ω* gives the initial policy).
    profile : RobotProfile
    model : DubinsModel
        Supplies σ.
    goal_value : float or callable
        Goal data (chaining: the next leg's p*).
    max_iter : int
        Most exact evaluations (the loose ones of ``optimistic`` not counted; at most as many again).
    initial : (nx, ny, nθ) int array, optional
        Starting policy (default: see ``coarse_start``).
    coarse_start : bool
        Start from the best policy on the grid with twice the spacing and half the headings
        (measured: 7 instead of 11 iterations on the fine grid of the left leg, each the expensive kind), instead
        of from the quantized ω*. The coarse iterations are in ``meta["policy_iteration"]["levels"]``.
    solver : str
        Linear solver of every policy-evaluation step, a name from :data:`srhc_pde.numerics.solvers.SOLVERS`;
        ``solver_options`` as for :func:`~srhc_pde.numerics.solvers.make_solver`, the angular
        multigrid's ``coarsest`` level :data:`POLICY_COARSEST` unless given.
    optimistic : float or None
        Relative residual of the evaluations while more than :data:`OPTIMISTIC_UNTIL` of the nodes
        change command (when looser than the solver's ``tol``; :data:`LOOSE_STEP` times tighter
        after each loose one that changes nothing); from then on, and always for the last, every
        evaluation is to ``tol``, and the iteration stops only after an exact one changes
        nothing. None: every evaluation exact (p* then differs by up to 4.4e-7 and the
        command at some tied nodes, measured).
    discount : float, optional
        Rate (1/s) of a clock that ends the run, default :data:`POLICY_DISCOUNT`: the policy
        maximizes the probability of reaching the goal before a wall *and* before the clock, so
        that where commands tie on success (open floor, where any command gets there in the end)
        the faster way wins. 0: success alone, whatever the time (then the tie-breaks of the
        iteration's path decide how directly the robot goes).

    Returns
    -------
    Field
        ``g`` = p*, the success probability of the policy found (with a clock, evaluated without
        it: at most the clock's rate times the mean time to the goal below the success-only
        optimum), ``policy`` = the optimal command index per node, ``omega_nodes`` = that
        command's achieved rate; ``meta["policy_iteration"]`` has the iterations (and how many
        were exact), the number of nodes that changed command at each, and the values'
        monotonicity check (between successive exact evaluations).
    """
    from ..core.feedback import node_commands
    from .solvers import make_solver

    say = progress or (lambda m: None)
    solver_options.setdefault("coarsest", POLICY_COARSEST)
    grid, labels = field.grid, field.labels
    scheme = field.meta.get("scheme", "aligned")
    sigma = model.sigma if model.sigma_is_constant else (lambda q: model.sigma_at(q[:, 0], q[:, 1], q[:, 2]))
    if discount is None:
        discount = POLICY_DISCOUNT
    if not (isinstance(discount, (int, float)) and np.isfinite(discount) and discount >= 0):
        from ..core.errors import ArgumentError

        raise ArgumentError(f"discount must be a finite rate >= 0 (1/s), got {discount!r}")
    discount = float(discount)
    family = PolicySystems(grid, labels, profile, sigma, goal_value, scheme, field.domain, discount)
    unknowns = family.stacked(grid.n_theta)[2].unknowns
    t0 = time.perf_counter()
    levels, guess = [], None
    if initial is None and coarse_start:
        initial, guess, levels = _coarse_start(field, profile, model, goal_value, progress, solver,
                                               {**solver_options, "discount": discount})
        if initial is not None:
            say(f"fine grid (h = {grid.h:g} mm, n_theta = {grid.n_theta}) from the coarse best policy")
    policy = node_commands(field, profile) if initial is None else np.asarray(initial)
    pi = policy.ravel()[unknowns].astype(np.int64)
    pi[pi < 0] = profile.neutral
    rows = np.arange(len(pi))
    p = None
    x0 = None if guess is None else guess[unknowns]
    slv = make_solver(solver, **solver_options)
    loose = None  # one command: no policy to improve, so nothing to evaluate loosely
    if optimistic and optimistic > slv.tol and len(profile.commands) > 1:
        loose = make_solver(solver, **{**solver_options, "tol": optimistic})
    history = []
    min_increase = np.inf
    n_exact = 0
    for it in range(1, 2 * max_iter + 1):
        family.set_policy(pi)
        system = family.system()
        exact = loose is None
        p_new, stats = (slv if exact else loose)(system.A, system.b, x0=x0 if p is None else p, family=family)
        if p is not None and exact and history[-1]["exact"]:  # values never decrease between exact evaluations
            min_increase = min(min_increase, float((p_new - p).min()))
        p = p_new
        # improvement: the command with the largest generator row (b_c − A_c p) at every node
        gains = family.gains(p)
        best = gains.argmax(axis=1)
        current = gains[rows, pi]
        tol = 1e-9 * np.maximum(1.0, np.abs(gains).max(axis=1))
        improve = gains[rows, best] > current + tol
        changed = int(improve.sum())
        history.append({"iteration": it, "changed": changed, "solver_iterations": stats["iterations"],
                        "residual": stats["residual"], "exact": exact, "tol": (slv if exact else loose).tol})
        say(f"policy iteration {it}{'' if exact else ' (loose)'}: {changed:,} nodes change command")
        if changed == 0 and exact:
            break
        if loose is not None and changed == 0 and loose.tol * LOOSE_STEP > slv.tol:
            loose = make_solver(solver, **{**solver_options, "tol": loose.tol * LOOSE_STEP})
        elif loose is not None and changed <= OPTIMISTIC_UNTIL * len(pi):
            loose = None  # few changes left: evaluate exactly from now on
        pi = np.where(improve, best, pi)
        n_exact += exact
        if n_exact >= max_iter:
            break
    if discount:  # the success of the policy found, without the clock (p from the last one, + 1–3 steps)
        A = system.A.copy()
        A.setdiag(A.diagonal() - discount)
        p, stats = slv(A, system.b, x0=p, family=family)
        del A
    full_policy = np.full(grid.size, -1, dtype=np.int8)
    full_policy[unknowns] = pi
    full_policy = full_policy.reshape(grid.shape)
    g = np.clip(system.full(p), 0.0, 1.0).reshape(grid.shape)
    rate = np.where(full_policy >= 0, profile.rates[np.maximum(full_policy, 0)], 0.0)
    meta = {"model": model.describe(), "scheme": scheme, "profile": profile.name, "command_names": profile.names,
            "discount": discount,
            "stats": {**stats, "assembly_s": 0.0},
            "policy_iteration": {"iterations": len(history), "exact_iterations": sum(h["exact"] for h in history),
                                 "converged": history[-1]["changed"] == 0 and history[-1]["exact"],
                                 "history": history, "min_value_increase": min_increase, "levels": levels,
                                 "wall_s": time.perf_counter() - t0}}
    return Field(field.domain, grid, g, rate, labels, meta, policy=full_policy, method="max-success",
                 goal_value=None if callable(goal_value) else float(goal_value))
