"""Best policy over the robot's commands: policy iteration and the max-success controller."""

import numpy as np
import pytest
from conftest import MESHES

from srhc_pde import Field, SrhcError
from srhc_pde.numerics.closedloop import closed_loop_field
from srhc_pde.core.commands import CommandSpec, RobotProfile, load_profile
from srhc_pde.core.controller import SwitchingController
from srhc_pde.core.geometry import Pose
from srhc_pde.core.legs import Leg
from srhc_pde.montecarlo.fieldestimate import hit_probability_mc
from srhc_pde.numerics.assembly import Discretization
from srhc_pde.numerics.policy import PolicySystems, best_policy


@pytest.fixture(scope="module")
def slow():
    return load_profile(MESHES / "profiles" / "octoroach_slow.toml")


@pytest.fixture(scope="module")
def best(medium_fields, slow, model):
    """Success alone (no clock), whose p* the properties below are of."""
    return {n: best_policy(medium_fields[n], slow, model, discount=0.0) for n in ("left", "right")}


def test_converges_monotonically(best, coarse_fields, slow, model):
    for pf in best.values():
        it = pf.meta["policy_iteration"]
        assert it["converged"] and it["iterations"] <= 10
        changed = [h["changed"] for h in it["history"]]
        assert changed[-1] == 0 and changed[0] > 0
    # exact policy iteration never lowers a value; solved to 1e-12 the decrease is round-off (at the
    # default tol it is the solver's algebraic error, measured up to ~50x the relative residual)
    it = best_policy(coarse_fields["left"], slow, model, tol=1e-12, discount=0.0).meta["policy_iteration"]
    assert it["converged"] and it["iterations"] >= 3
    assert it["min_value_increase"] > -10 * 1e-12


def test_dominates_fixed_policies(best, medium_fields, slow, model):
    f = medium_fields["left"]
    p_star = best["left"].g
    omega_q = closed_loop_field(f, slow, model).g
    straight = closed_loop_field(f, slow, model, commands=np.full(f.grid.shape, slow.names.index("Straight"))).g
    assert np.all(p_star >= omega_q - 1e-7) and np.all(p_star >= straight - 1e-7)
    assert (p_star - omega_q).max() > 0.05  # with slow turns the best policy is much better somewhere


def test_single_command_reduces_to_the_linear_solve(coarse_fields, model):
    only = RobotProfile("one", (CommandSpec("Go", -np.inf, np.inf, True, True, (1, 1), 0.1, 15.0),))
    f = coarse_fields["straight"]
    # both solved to a 1e-12 stop: the same discrete solution (their solvers' hierarchies differ)
    pf = best_policy(f, only, model, tol=1e-12, discount=0.0)
    lin = closed_loop_field(f, only, model, commands=np.zeros(f.grid.shape, int), tol=1e-12)
    assert pf.meta["policy_iteration"]["iterations"] == 1
    assert np.allclose(pf.g, lin.g, rtol=0, atol=1e-10)


def test_mirror_symmetry_of_the_policy(best, slow):
    """right(x, y, θ) = left(x, −y, −θ), with clockwise and counter-clockwise swapped."""
    swap = np.array([int(np.flatnonzero(np.isclose(slow.rates, -r) & np.isclose(slow.speeds, v))[0])
                     for r, v in zip(slow.rates, slow.speeds)])
    L, R = best["left"], best["right"]
    gr = L.grid
    mirrored_j = (-(gr.y) / gr.h - R.grid.j0).round().astype(int)
    k_m = (-np.arange(gr.n_theta)) % gr.n_theta
    right_as_left = R.policy[:, mirrored_j][:, :, k_m]
    inside = L.policy >= 0
    mapped = np.where(right_as_left >= 0, swap[np.maximum(right_as_left, 0)], -1)
    decided = inside & (np.abs(L.g - R.g[:, mirrored_j][:, :, k_m]) < 1e-6)
    agree = (mapped == L.policy)[decided & (L.g > 1e-3)]
    assert agree.mean() > 0.99, agree.mean()  # ties between commands may break either way


def test_save_load_and_controller_mode(best, slow, tmp_path):
    pf = best["left"]
    back = Field.load(pf.save(tmp_path / "p.npz"))
    assert np.array_equal(back.policy, pf.policy)
    ctrl = SwitchingController([Leg(back, Pose(0.0, 0.0, 0.0))], slow)
    q = np.array([[10.0, 0.0, 0.2], [60.0, 20.0, 1.2], [120.0, 100.0, 1.7]])
    idx = ctrl.command_indices(0, q)
    for qi, ii in zip(q, idx):
        ctrl.reset()
        cmd = ctrl.step(*qi, 0.0)
        assert cmd.index == ii and cmd.name in slow.names


def test_monte_carlo_of_the_max_success_controller_agrees(best, medium_fields, slow, model):
    """The max-success controller in continuous closed loop: Monte Carlo vs p* within the 99.9 %
    interval plus the scheme's own error (bounded here by 0.05, the closed-loop scheme's known
    discretization error at h = 2 mm for bang-bang command fields)."""
    pf = best["left"]
    q = np.array([[0.0, 0.0, 0.0], [40.0, -20.0, 0.5], [100.0, 60.0, 1.5]])

    class Policy:
        def __call__(self, qq):
            c = pf.command(qq)
            c = np.where(c < 0, slow.neutral, c)
            return slow.rates[c], slow.speeds[c]

    mc = hit_probability_mc(pf.domain, model, q, 1500, feedback=Policy(), seed=9, workers=2)
    low, high = mc.interval(0.999)
    p = pf.probability(q)
    assert np.all((p >= low - 0.05) & (p <= high + 0.05)), (p, mc.p)


def test_command_map_figure(best, tmp_path):
    from srhc_pde.cli import main

    path = best["left"].save(tmp_path / "p.npz")
    assert main(["plot", str(path), "-o", str(tmp_path / "map.png")]) == 0
    assert (tmp_path / "map.png").read_bytes()[:4] == b"\x89PNG"


def test_policy_systems_match_assembly_with_per_node_coefficients(coarse_fields, slow, model, rng):
    """Row gathers from the commands' systems (rows from tables, in sweep order) = the system
    assembled row by row with the policy's per-node speeds and turn rates (flat order), entry by
    entry after the permutation, at the fine and a coarse heading level."""
    f = coarse_fields["right"]
    fam = PolicySystems(f.grid, f.labels, slow, model.sigma, goal_value=0.7, domain=f.domain)
    unknowns = fam.stacked(f.grid.n_theta)[2].unknowns
    flat = rng.integers(0, len(slow.commands), len(unknowns))  # a policy in flat (natural) order
    fam.set_policy(fam.layout(f.grid.n_theta, flat))
    ref = Discretization(f.grid, f.labels, slow.speeds[flat], model.sigma, omega=slow.rates[flat], goal_value=0.7,
                         scheme="aligned", domain=f.domain)
    for nt in (f.grid.n_theta, f.grid.n_theta // 2):
        got, want = fam.system(nt), ref.system(nt)
        assert fam.quadrant_ordering(nt)[0].tolist() == list(range(len(got.unknowns)))  # already in sweep order
        assert not np.array_equal(got.unknowns, want.unknowns)
        pos = np.searchsorted(want.unknowns, got.unknowns)  # want is in flat order
        assert np.array_equal(want.unknowns[pos], got.unknowns)
        assert np.array_equal(fam.natural(nt, np.arange(len(pos)))[pos], np.arange(len(pos)))
        assert abs(got.A - want.A[pos][:, pos]).max() < 1e-12
        assert np.allclose(got.b, want.b[pos], rtol=0, atol=1e-12)


def test_every_linear_solver_gives_the_same_best_policy(coarse_fields, model):
    """best_policy takes the linear solver by name like solve_field (sweep too)."""
    prof = load_profile(MESHES / "profiles" / "octoroach_slow.toml")
    f = coarse_fields["left"]
    # exact evaluations: the loose ones' path depends on the solver's iterates, and a node where
    # commands tie (g = 1) may then end on either
    ref = best_policy(f, prof, model, solver="angular", coarse_start=False, tol=1e-12, optimistic=None)
    other = best_policy(f, prof, model, solver="sweep", coarse_start=False, tol=1e-12, optimistic=None)
    assert np.max(np.abs(other.g - ref.g)) < 1e-8
    assert np.array_equal(other.policy, ref.policy)
    assert other.meta["policy_iteration"]["history"][0]["solver_iterations"] > 1
    with pytest.raises(SrhcError, match="valid solvers"):
        best_policy(f, prof, model, solver="magic")


def test_optimistic_evaluations_give_the_exact_iterations_policy(medium_fields, slow, model):
    f = medium_fields["left"]
    exact = best_policy(f, slow, model, optimistic=None, coarse_start=False, tol=1e-10)
    fast = best_policy(f, slow, model, coarse_start=False, tol=1e-10)
    it = fast.meta["policy_iteration"]
    assert it["converged"] and not it["history"][0]["exact"] and it["history"][-1]["exact"]
    assert it["exact_iterations"] < exact.meta["policy_iteration"]["exact_iterations"]
    assert np.abs(fast.g - exact.g).max() < 1e-8
    inside = exact.policy >= 0
    assert (fast.policy == exact.policy)[inside & (exact.g > 1e-6)].mean() > 0.9999  # ties may break either way


def test_a_loose_evaluation_that_changes_nothing_tightens_the_next(medium_fields, slow, model, monkeypatch):
    """A loose evaluation after which no node changes command is only a fixed point of the loose
    values: the next evaluation is LOOSE_STEP times tighter (not exact at once), and the iteration
    still ends on an exact one that changes nothing, at the exact iterations' values."""
    from srhc_pde.numerics import policy

    f = medium_fields["left"]
    exact = best_policy(f, slow, model, optimistic=None, coarse_start=False, tol=1e-12)
    monkeypatch.setattr(policy, "OPTIMISTIC_UNTIL", 0.0)  # loose until a loose fixed point, then the ladder
    run = best_policy(f, slow, model, coarse_start=False, tol=1e-12, optimistic=1e-2)
    hist = run.meta["policy_iteration"]["history"]
    loose = [h for h in hist if not h["exact"]]
    steps = [(a, b) for a, b in zip(hist, hist[1:]) if not a["exact"] and a["changed"] == 0]
    assert steps, [(h["changed"], h["tol"]) for h in hist]
    for a, b in steps:
        assert b["tol"] == pytest.approx(a["tol"] * policy.LOOSE_STEP) or (b["exact"] and b["tol"] == 1e-12)
    assert loose[0]["tol"] == 1e-2 and min(h["tol"] for h in loose) < 1e-2
    assert hist[-1]["exact"] and hist[-1]["changed"] == 0
    assert np.abs(run.g - exact.g).max() < 1e-8


def test_the_policys_clock_costs_little_success_and_the_iterations_path_does_not_matter(medium_fields, slow, model):
    """With the clock (POLICY_DISCOUNT) the policy found succeeds (its g, evaluated without the
    clock) within the clock's rate times a leg's time of the success-only p*, never above it; a
    faster clock trades more success for time; and the default's values are the same whichever
    way the iteration goes (loose or exact evaluations)."""
    from srhc_pde.core.errors import ArgumentError
    from srhc_pde.numerics.policy import POLICY_DISCOUNT

    f = medium_fields["left"]
    free = best_policy(f, slow, model, discount=0.0, coarse_start=False, tol=1e-12)  # (algebraic error ≪ 1e-7)
    timed = best_policy(f, slow, model, coarse_start=False, tol=1e-12)
    faster = best_policy(f, slow, model, discount=1e-2, coarse_start=False, tol=1e-12)
    assert timed.meta["discount"] == POLICY_DISCOUNT and free.meta["discount"] == 0.0
    gap, gap_faster = free.g - timed.g, free.g - faster.g
    assert gap.min() > -1e-7 and gap.max() < POLICY_DISCOUNT * 600.0  # (a 250 mm leg at 20 mm/s: far under 600 s)
    assert gap_faster.min() > -1e-7 and gap_faster.max() > 10 * max(gap.max(), 1e-7)
    other = best_policy(f, slow, model, coarse_start=False, optimistic=None, tol=1e-12)
    assert np.abs(other.g - timed.g).max() < 1e-6
    with pytest.raises(ArgumentError, match="discount"):
        best_policy(f, slow, model, discount=-1.0)
