"""Accuracy against the committed Monte Carlo reference, and near-wall evaluation."""

import numpy as np
import pytest

import srhc_pde
from srhc_pde.montecarlo.fieldestimate import hit_probability_mc
from srhc_pde.report import load_reference


def reference(name):
    """States, estimates, and the 'far' flag (>= 5 mm from walls, not a near-goal state)."""
    ref = load_reference(name)
    return ref["states"], ref["p"], ref["far"]


@pytest.mark.parametrize("name", ["straight", "left", "right"])
def test_aligned_beats_upwind_at_equal_unknowns(domains, model, name):
    """At h = 2 mm, nθ = 32 (same grid, same unknowns) the aligned scheme's RMS error against the
    20 000-path reference (95 % half-width ≤ 0.007) is at least 1.5× smaller than upwind's."""
    q, p, far = reference(name)
    rms = {}
    for scheme in ("upwind", "aligned"):
        f = srhc_pde.solve_field(domains[name], model, h=2.0, n_theta=32, scheme=scheme)
        e = f.probability(q[far]) - p[far]
        rms[scheme] = float(np.sqrt(np.mean(e**2)))
    assert rms["aligned"] * 1.5 <= rms["upwind"], rms
    assert rms["aligned"] < 0.025, rms


def test_near_wall_evaluation(coarse_fields, domains, model):
    """States 0.1–1 mm below the straight domain's top wall: heading out they exit at once (g ≈ 0);
    heading in, g agrees with Monte Carlo instead of being dragged to the wall's 0."""
    d = domains["straight"]
    f = srhc_pde.solve_field(d, model, h=2.0, n_theta=32)
    gaps = np.array([0.1, 0.4, 1.0])
    out = np.column_stack([np.full(3, 120.0), 50.0 - gaps, np.full(3, np.pi / 2)])
    assert np.all(f.probability(out) < 0.01)
    inward = np.column_stack([np.full(3, 120.0), 50.0 - gaps, np.full(3, -0.35)])
    mc = hit_probability_mc(d, model, inward, 4000, seed=11)
    low, high = mc.interval(0.999)
    g = f.probability(inward)
    assert np.all(mc.p > 0.3), mc.p  # a state heading inward near the wall is far from 0
    assert np.all((g >= low - 0.04) & (g <= high + 0.04)), (g, mc.p)
    # the omega* near the wall is finite and steers away from it (clockwise, negative) when heading along it
    along = np.column_stack([np.full(3, 120.0), 50.0 - gaps, np.full(3, 0.0)])
    assert np.all(np.isfinite(f.omega(along))) and np.all(f.omega(along) < 0)


def test_near_goal_heading_away_reads_zero(domains, model):
    """1 mm outside the goal circle heading straight away, the interpolation must not borrow the goal's 1."""
    d = domains["straight"]
    f = srhc_pde.solve_field(d, model, h=2.0, n_theta=32)
    q = np.array([[179.0, 0.0, np.pi], [200.0, -21.0, -np.pi / 2]])
    assert np.all(f.probability(q) < 0.02), f.probability(q)


def test_lattice_line_tangent_to_the_goal(medium_fields, domains, model):
    """Nodes on y = ±20 mm heading +x run along a lattice line tangent to the straight domain's goal
    disc: about half their paths bend into it (Monte Carlo 0.51–0.55). Counting the touch as a hit
    gave 0.62–0.90 here, rising towards the tangent point; grazing now reaches the goal with
    probability 1/2 at the tangent point. Bound: the 99.9 % Monte Carlo half-width (≤ 0.026) plus
    the scheme's error near the goal at h = 2 mm (≈ 0.04)."""
    f = medium_fields["straight"]
    xs = np.array([170.0, 180.0, 190.0, 196.0])
    q = np.column_stack([xs, np.full(4, 20.0), np.zeros(4)])
    mc = hit_probability_mc(domains["straight"], model, q, 4000, seed=5)
    i = np.searchsorted(f.grid.x, xs)
    for y in (20.0, -20.0):  # both tangent lines (the field is mirror symmetric)
        g = f.g[i, np.searchsorted(f.grid.y, y), 0]
        assert np.all(np.abs(g - mc.p) <= 0.07), (y, g, mc.p)
