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
iteration stops when the policy stops changing. It starts from the quantized ω* policy.
"""

from __future__ import annotations

import time

import numpy as np

from .field import Field

__all__ = ["best_policy"]


def best_policy(field: Field, profile, model, goal_value=1.0, max_iter: int = 20, initial=None,
                progress=None, **solver_options) -> Field:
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
    initial : (nx, ny, nθ) int array, optional
        Starting policy (default: the quantized ω*).

    Returns
    -------
    Field
        ``g`` = p*, ``policy`` = the optimal command index per node, ``omega_nodes`` = that
        command's achieved rate; ``meta["policy_iteration"]`` has the iterations, the number of
        nodes that changed command at each, and the values' monotonicity check.
    """
    from .closedloop import node_commands
    from .operator import Discretization
    from .solve import make_solver

    say = progress or (lambda m: None)
    grid, labels = field.grid, field.labels
    scheme = field.meta.get("scheme", "aligned")
    sigma = model.sigma if model.sigma_is_constant else (lambda q: model.sigma_at(q[:, 0], q[:, 1], q[:, 2]))
    n_cmd = len(profile.commands)
    # each command's generator rows, assembled once
    t0 = time.perf_counter()
    per_command = [Discretization(grid, labels, profile.speeds[c], sigma, omega=profile.rates[c],
                                  goal_value=goal_value, scheme=scheme, domain=field.domain).system()
                   for c in range(n_cmd)]
    unknowns = per_command[0].unknowns
    policy = node_commands(field, profile) if initial is None else np.asarray(initial)
    pi = policy.ravel()[unknowns].copy()
    pi[pi < 0] = profile.neutral
    p = None
    history = []
    min_increase = np.inf
    for it in range(1, max_iter + 1):
        family = Discretization(grid, labels, profile.speeds[pi], sigma, omega=profile.rates[pi],
                                goal_value=goal_value, scheme=scheme, domain=field.domain)
        system = family.system()
        p_new, stats = make_solver(**solver_options)(system.A, system.b, x0=p, family=family)
        if p is not None:
            min_increase = min(min_increase, float((p_new - p).min()))
        p = p_new
        # improvement: the command with the largest generator row (b_c − A_c p) at every node
        gains = np.stack([s.b - s.A @ p for s in per_command], axis=1)
        best = gains.argmax(axis=1)
        current = gains[np.arange(len(pi)), pi]
        tol = 1e-9 * np.maximum(1.0, np.abs(gains).max(axis=1))
        improve = gains[np.arange(len(pi)), best] > current + tol
        changed = int(improve.sum())
        history.append({"iteration": it, "changed": changed, "solver_iterations": stats["iterations"],
                        "residual": stats["residual"]})
        say(f"policy iteration {it}: {changed:,} nodes change command")
        if changed == 0:
            break
        pi = np.where(improve, best, pi)
    full_policy = np.full(grid.size, -1, dtype=np.int8)
    full_policy[unknowns] = pi
    full_policy = full_policy.reshape(grid.shape)
    g = np.clip(system.full(p), 0.0, 1.0).reshape(grid.shape)
    rate = np.where(full_policy >= 0, profile.rates[np.maximum(full_policy, 0)], 0.0)
    meta = {"model": model.describe(), "scheme": scheme, "method": "max-success", "profile": profile.name,
            "command_names": profile.names,
            "stats": {**stats, "assembly_s": 0.0}, "goal_value": float(goal_value) if not callable(goal_value) else None,
            "policy_iteration": {"iterations": len(history), "converged": history[-1]["changed"] == 0,
                                 "history": history, "min_value_increase": min_increase,
                                 "wall_s": time.perf_counter() - t0}}
    return Field(field.domain, grid, g, rate, labels, meta, policy=full_policy)
