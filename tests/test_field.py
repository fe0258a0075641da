"""Invariants, symmetry, monotonicity, convergence and Monte Carlo agreement of solved fields."""

import dataclasses

import numpy as np
import pytest
from conftest import random_states

import srhc_pde
from srhc_pde import Domain, GoalDisc
from srhc_pde.core.grid import GOAL, WALL
from srhc_pde.montecarlo.fieldestimate import hit_probability_mc
from srhc_pde.numerics.solvers import Solver


@pytest.mark.parametrize("name", ["straight", "left", "right"])
def test_invariants(coarse_fields, name):
    f = coarse_fields[name]
    assert f.g.min() >= 0.0 and f.g.max() <= 1.0
    assert np.all(f.g[f.labels == GOAL] == 1.0)
    assert np.all(f.g[f.labels == WALL] == 0.0)
    assert np.all(np.isfinite(f.omega_nodes))
    assert f.stats["residual"] <= Solver().tol
    for key in ("unknowns", "iterations", "residual", "assembly_s", "setup_s", "solve_s"):
        assert key in f.stats


def test_evaluation_rules(coarse_fields, domains, rng):
    f = coarse_fields["straight"]
    q = random_states(domains["straight"], 200, rng)
    for shift in (2 * np.pi, -4 * np.pi, 10 * np.pi):
        assert np.allclose(f.probability(q), f.probability(q + [0, 0, shift]), atol=1e-12)
        assert np.allclose(f.omega(q), f.omega(q + [0, 0, shift]), atol=1e-9)
    out = np.array([[-40.0, 0.0, 0.0], [0.0, 60.0, 1.0], [300.0, 0.0, 2.0]])
    assert np.all(f.probability(out) == 0.0) and np.all(np.isnan(f.omega(out)))
    goal = np.array([[200.0, 0.0, 0.0], [205.0, 10.0, 3.0]])
    assert np.all(f.probability(goal) == 1.0) and np.all(f.omega(goal) == 0.0)
    assert np.isnan(f.probability([[np.nan, 0.0, 0.0]])[0])
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        f.probability(np.zeros((4, 2)))


def test_interpolation_exact_at_nodes_linear_in_space_cubic_in_theta(coarse_fields):
    f = coarse_fields["straight"]
    gr = f.grid
    i, j, k = 20, 12, 5
    node = np.array([[gr.x[i], gr.y[j], gr.theta[k]]])
    assert f.probability(node)[0] == pytest.approx(f.g[i, j, k], abs=1e-14)
    mid = np.array([[gr.x[i] + 0.25 * gr.h, gr.y[j], gr.theta[k]]])
    assert f.probability(mid)[0] == pytest.approx(0.75 * f.g[i, j, k] + 0.25 * f.g[i + 1, j, k], abs=1e-14)
    # between headings: the Lagrange polynomial through headings k-1 ... k+2, written out
    t = 0.3
    between = np.array([[gr.x[i], gr.y[j], gr.theta[k] + t * gr.dtheta]])
    ks = [k - 1, k, k + 1, k + 2]
    lagrange = sum(f.g[i, j, kk] * np.prod([(t - (m - k)) / ((kk - k) - (m - k)) for m in ks if m != kk]) for kk in ks)
    assert f.probability(between)[0] == pytest.approx(lagrange, abs=1e-14)
    # and ω* stays linear in θ (the controller's interpolation)
    w = f.omega_nodes
    assert f.omega(between)[0] == pytest.approx((1 - t) * w[i, j, k] + t * w[i, j, k + 1], abs=1e-12)


def test_mirror_symmetry(domains, model, rng):
    """g_right(x, y, θ) = g_left(x, −y, −θ); the grids mirror exactly, so it holds to solver tolerance
    (here a tight one, 1e-10, to test the structure rather than the default stop)."""
    left, right = (srhc_pde.solve_field(domains[n], model, h=2.0, n_theta=32, tol=1e-10) for n in ("left", "right"))
    q = random_states(domains["left"], 300, rng)
    qm = q * [1, -1, -1]
    gl = left.probability(q)
    assert np.max(np.abs(gl - right.probability(qm))) < 1e-8
    # ω* = σ² ∂θ log g inherits the solver's absolute error divided by g: compare where g is not tiny
    ok = gl > 1e-3
    assert ok.sum() > 50
    assert np.max(np.abs(left.omega(q) + right.omega(qm))[ok]) < 1e-6


def _short_straight(radius):
    return Domain("short", srhc_pde.Region(np.array([[-30, -50], [130, -50], [130, 50], [-30, 50]], float)),
                  GoalDisc((100.0, 0.0), radius))


def test_monotone_in_goal_radius_and_noise(model):
    q = np.array([[0.0, 0.0, 0.0], [40.0, 10.0, 0.1], [60.0, -5.0, -0.2]])
    g = [srhc_pde.solve_field(_short_straight(r), model, h=2.0, n_theta=32).probability(q) for r in (10.0, 15.0, 20.0)]
    assert np.all(g[0] < g[1]) and np.all(g[1] < g[2]), g
    d = _short_straight(15.0)
    gs = [srhc_pde.solve_field(d, dataclasses.replace(model, sigma=s), h=2.0, n_theta=32).probability(q)
          for s in (0.15, 0.25, 0.4)]
    assert np.all(gs[0] > gs[1]) and np.all(gs[1] > gs[2]), gs


def test_state_dependent_sigma(model):
    d = _short_straight(15.0)
    const = srhc_pde.solve_field(d, model, h=4.0, n_theta=16)
    same = srhc_pde.solve_field(d, srhc_pde.DubinsModel(20.0, lambda x, y, t: 0.25 + 0 * x), h=4.0, n_theta=16)
    assert np.allclose(const.g, same.g, atol=1e-9)
    bad = srhc_pde.DubinsModel(20.0, lambda x, y, t: 0.25 - 0.01 * x)
    with pytest.raises(srhc_pde.ModelError, match="finite and > 0"):
        srhc_pde.solve_field(d, bad, h=4.0, n_theta=16)


@pytest.mark.parametrize("scheme,expected", [("upwind", 1.36), ("aligned", 2.03)])
def test_observed_convergence_order(model, scheme, expected):
    """Self-convergence under joint refinement of h and Δθ (6 → 3 → 1.5 mm, 12 → 24 → 48 headings):
    successive differences shrink at the observed order this docstring reports, 1.36 for upwind
    (first order, pre-asymptotic) and 2.03 for aligned, within ±0.15. The states are nodes of all
    three grids, so no interpolation enters."""
    d = _short_straight(20.0)
    s = np.pi / 6
    q = np.array([[0.0, 0.0, 0.0], [18.0, 12.0, -s], [48.0, -12.0, s], [72.0, 18.0, -s], [12.0, -24.0, s]])
    levels = [(6.0, 12), (3.0, 24), (1.5, 48)]
    g = [srhc_pde.solve_field(d, model, h=h, n_theta=n, scheme=scheme).probability(q) for h, n in levels]
    d1, d2 = np.linalg.norm(g[0] - g[1]), np.linalg.norm(g[1] - g[2])
    order = np.log2(d1 / d2)
    assert abs(order - expected) <= 0.15, f"{scheme}: observed order {order:.2f} (differences {d1:.3g}, {d2:.3g})"


def test_agrees_with_monte_carlo(medium_fields, coarse_fields, domains, model):
    """PDE vs a small Feynman–Kac estimate: |g_h − p_MC| within the 99.9 % Wilson half-width plus the
    first-order scheme's own error estimate 1.5·|g_2h − g_h| (h = 2 mm, 2h = 4 mm)."""
    d = domains["straight"]
    q = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [50.0, 20.0, -0.3], [150.0, -30.0, 0.5], [120.0, 10.0, 0.0]])
    mc = hit_probability_mc(d, model, q, 3000, dt=0.01, seed=7)
    low, high = mc.interval(0.999)
    g, g2 = medium_fields["straight"].probability(q), coarse_fields["straight"].probability(q)
    assert np.all(mc.undecided == 0)
    bound = np.where(g > mc.p, high - mc.p, mc.p - low) + 1.5 * np.abs(g2 - g)
    assert np.all(np.abs(g - mc.p) <= bound), (g, mc.p, bound)
    assert np.all(np.abs(g - mc.p) < 0.1)
