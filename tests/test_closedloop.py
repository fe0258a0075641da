"""Closed-loop success probability: PDE against Monte Carlo, chaining, and the mission simulator."""

import numpy as np
import pytest
from conftest import MESHES

import srhc_pde
from srhc_pde.core.commands import load_profile
from srhc_pde.core.controller import SwitchingController
from srhc_pde.core.errors import ArgumentError
from srhc_pde.core.feedback import CommandFeedback
from srhc_pde.core.geometry import Pose
from srhc_pde.core.grid import GOAL
from srhc_pde.core.legs import Leg
from srhc_pde.montecarlo.fieldestimate import hit_probability_mc
from srhc_pde.montecarlo.missionsim import simulate_mission
from srhc_pde.numerics.closedloop import CLOSED_LOOP_TOL, closed_loop_field, extrapolated_success, mission_success_fields


@pytest.fixture(scope="module")
def profile():
    return load_profile(MESHES / "profiles" / "octoroach_slow.toml")


def test_closed_loop_pde_agrees_with_monte_carlo(domains, model, profile):
    """The slow-turning profile makes success far from 1, so the comparison has teeth. Bound:
    99.9 % Wilson half-width plus the scheme's own error estimate 1.5·|p_h − p_2h|."""
    d = domains["left"]
    f2, f4 = (srhc_pde.solve_field(d, model, h=h, n_theta=n) for h, n in ((2.0, 32), (4.0, 16)))
    p2, p4 = closed_loop_field(f2, profile, model), closed_loop_field(f4, profile, model)
    q = np.array([[0.0, 0.0, 0.0], [20.0, 10.0, 0.5], [90.0, 0.0, 1.2], [70.0, -20.0, 0.3]])
    mc = hit_probability_mc(d, model, q, 2000, feedback=CommandFeedback(f2, profile), seed=5, workers=2)
    low, high = mc.interval(0.999)
    g, g4 = p2.probability(q), p4.probability(q)
    assert np.all((mc.p > 0.05) | (g < 0.1))
    assert 0.1 < np.mean(mc.p) < 0.95, mc.p  # not a trivial all-succeed case
    bound = np.where(g > mc.p, high - mc.p, mc.p - low) + 1.5 * np.abs(g - g4)
    assert np.all(np.abs(g - mc.p) <= bound), (g, mc.p, bound)
    # the same controller (f2's) solved on a grid twice as fine: within the interval plus its own estimate
    fine = closed_loop_field(f2, profile, model, h=1.0).probability(q)
    bound = np.where(fine > mc.p, high - mc.p, mc.p - low) + 1.5 * np.abs(fine - g)
    assert np.all(np.abs(fine - mc.p) <= bound), (fine, mc.p, bound)


def test_closed_loop_on_another_grid_commands_as_the_controller(coarse_fields, model, profile):
    """On another grid each node gets the controller's command at that state (quantized
    interpolated ω*); on the field's own grid, away from walls and goal (no look-ahead), that is
    the node's own command."""
    from srhc_pde.core.feedback import command_indices, node_commands
    from srhc_pde.core.grid import INTERIOR
    from srhc_pde.core.lookahead import needs_lookahead

    f = coarse_fields["left"]
    fine = closed_loop_field(f, profile, model, h=f.grid.h / 2)
    assert fine.grid.h == f.grid.h / 2 and fine.grid.n_theta == f.grid.n_theta
    nodes = fine.grid.nodes_labelled(fine.labels, INTERIOR)
    q = fine.grid.node_states(nodes)
    idx = command_indices(f, profile, q)
    expected = profile.rates[np.where(idx < 0, profile.neutral, idx)]
    assert np.array_equal(fine.omega_nodes.ravel()[nodes], expected)
    assert 0.0 <= fine.g.min() and fine.g.max() <= 1.0

    nodes = f.grid.nodes_labelled(f.labels, INTERIOR)
    q = f.grid.node_states(nodes)
    plain = ~needs_lookahead(f, q)
    same = closed_loop_field(f, profile, model, h=f.grid.h)
    assert plain.mean() > 0.5
    assert np.array_equal(same.omega_nodes.ravel()[nodes][plain],
                          profile.rates[node_commands(f, profile).ravel()[nodes][plain]])
    with pytest.raises(ArgumentError, match="not both"):
        closed_loop_field(f, profile, model, commands=node_commands(f, profile), h=1.0)


def test_all_straight_policy_reduces_to_g(coarse_fields, model):
    """With every node commanding Straight (rate 0 at the model speed) the closed-loop equation is
    the open-loop one: p = g."""
    prof = load_profile(MESHES / "profiles" / "octoroach.toml")
    f = coarse_fields["straight"]
    straight = np.full(f.grid.shape, prof.names.index("Straight"))
    p = closed_loop_field(f, prof, model, commands=straight, tol=1e-8)  # g's stop, not CLOSED_LOOP_TOL
    assert np.allclose(p.g, f.g, atol=1e-8)


@pytest.mark.parametrize("profile", ["octoroach", "octoroach_slow"])
def test_the_closed_loop_stop_leaves_p_near_a_tight_solve(medium_fields, model, profile):
    """The closed loop stops at CLOSED_LOOP_TOL unless told: its true residual meets it, and p
    lies within 1e-4 of a solve to 1e-12 (at the default resolution the measured worst case was
    6.7e-5)."""
    prof = load_profile(profile)
    f = medium_fields["left"]
    p = closed_loop_field(f, prof, model)
    ref = closed_loop_field(f, prof, model, tol=1e-12)
    assert p.meta["stats"]["residual"] <= CLOSED_LOOP_TOL
    assert p.meta["stats"]["iterations"] < ref.meta["stats"]["iterations"]
    assert np.abs(p.g - ref.g).max() <= 1e-4


def test_chaining_multiplies_through(coarse_fields, model):
    """Two identical legs in a row: chained success from the start ≤ single-leg success, and the
    chained goal data are the next leg's probabilities."""
    prof = load_profile(MESHES / "profiles" / "octoroach.toml")
    f = coarse_fields["straight"]
    legs = [Leg(f, Pose(0.0, 0.0, 0.0)), Leg(f, Pose(200.0, 0.0, 0.0))]
    chained = mission_success_fields(legs, prof, model)
    single = closed_loop_field(f, prof, model)
    q0 = np.array([[0.0, 0.0, 0.0]])
    assert chained[0].probability(q0)[0] <= single.probability(q0)[0] + 1e-9
    assert chained[0].goal_value is None and chained[1].goal_value == 1.0
    # at a goal node of leg 0 the value is leg 1's probability at the same world state
    i, j = np.argwhere(f.labels == GOAL)[0]
    q_goal = np.array([[f.grid.x[i], f.grid.y[j], 0.0]])
    assert chained[0].g[i, j, 0] == pytest.approx(chained[1].probability(q_goal - [200.0, 0.0, 0.0])[0], abs=1e-9)


def test_mission_simulation_seed_and_workers(coarse_fields, model):
    prof = load_profile(MESHES / "profiles" / "octoroach.toml")
    legs = [Leg(coarse_fields["straight"], Pose(0.0, 0.0, 0.0)), Leg(coarse_fields["left"], Pose(200.0, 0.0, 0.0))]
    c = SwitchingController(legs, prof)
    a = simulate_mission(c, legs, model, (0.0, 0.0, 0.0), 300, seed=4, workers=1, chunk=100, record=3)
    b = simulate_mission(c, legs, model, (0.0, 0.0, 0.0), 300, seed=4, workers=2, chunk=100)
    assert np.array_equal(a.success, b.success) and np.array_equal(a.legs_done, b.legs_done)
    assert 0.5 < a.p <= 1.0 and a.low <= a.p <= a.high
    run = a.trajectories[0]
    assert set(run) == {"t", "x", "y", "theta", "leg", "command"}
    assert np.all(np.diff(run["t"]) > 0)
    with pytest.raises(ValueError, match="n_runs"):
        simulate_mission(c, legs, model, (0.0, 0.0, 0.0), 0)


def test_too_few_headings_for_h_warn(coarse_fields, model, profile):
    """Below h ≈ Δθ²·s/(12σ²) the arcs' interpolation between headings spreads θ more than the
    noise (the θ-diffusion is clipped at zero): the solve warns. At the field's own grid it does
    not, and the multigrid's coarser heading levels never do (they only precondition)."""
    import warnings

    f = coarse_fields["left"]
    with pytest.warns(srhc_pde.HeadingResolutionWarning, match="more headings"):
        closed_loop_field(f, profile, model, h=4.0, n_theta=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error", srhc_pde.HeadingResolutionWarning)
        # a coarse level of 8 headings at h = 4 mm would warn (80 % of its rows) if it were the solution
        p = closed_loop_field(f, profile, model, coarsest=8)
    assert p.meta["stats"]["levels"] == 2


def test_extrapolated_success_is_first_order_richardson_clipped():
    # an error c·h cancels exactly: p_h = p + c·h at h = 1 and 0.5 (r = 2), and at 1 and 0.25 (r = 4)
    p, c = np.array([0.9, 0.5, 0.02]), np.array([-0.05, 0.03, 0.01])
    for hf in (0.5, 0.25):
        assert np.allclose(extrapolated_success(p + c * hf, p + c * 1.0, hf, 1.0), p)
    assert extrapolated_success(0.999, 0.99, 0.5, 1.0) == 1.0 and extrapolated_success(0.01, 0.03, 0.5, 1.0) == 0.0
    for hf, hc in ((1.0, 1.0), (2.0, 1.0), (0.0, 1.0)):
        with pytest.raises(ArgumentError, match="0 < h_fine < h_coarse"):
            extrapolated_success(0.5, 0.5, hf, hc)


def test_chained_closed_loop_fields_are_cached_by_everything_they_depend_on(coarse_fields, model, tmp_path,
                                                                            monkeypatch):
    """closed_loop_legs: the second call loads what the first solved (the same fields, no solve);
    moving the last leg re-solves the first (its goal data changed) but not the last (goal 1);
    another profile re-solves both; unchained legs of one field share one entry, the chain's last
    leg's (also goal 1)."""
    from srhc_pde.missions.fields import closed_loop_legs
    from srhc_pde.numerics import closedloop

    prof = load_profile(MESHES / "profiles" / "octoroach.toml")
    f = coarse_fields["straight"]
    legs = [Leg(f, Pose(0.0, 0.0, 0.0)), Leg(f, Pose(200.0, 0.0, 0.0))]
    want = mission_success_fields(legs, prof, model)
    first = closed_loop_legs(legs, prof, model, tmp_path)
    for a, b in zip(first, want):
        assert np.array_equal(a.field.g, b.g)
    solves = []
    real = closedloop.closed_loop_field
    monkeypatch.setattr(closedloop, "closed_loop_field", lambda *a, **k: solves.append(1) or real(*a, **k))
    again = closed_loop_legs(legs, prof, model, tmp_path)
    assert not solves and all(np.array_equal(a.field.g, b.field.g) for a, b in zip(again, first))
    moved = [legs[0], Leg(f, Pose(200.0, 5.0, 0.0))]
    closed_loop_legs(moved, prof, model, tmp_path)
    assert len(solves) == 1  # leg 0 only
    closed_loop_legs(legs, load_profile(MESHES / "profiles" / "octoroach_slow.toml"), model, tmp_path)
    assert len(solves) == 3
    alone = closed_loop_legs(legs, prof, model, tmp_path, chained=False)
    assert len(solves) == 3 and alone[0].field is alone[1].field
    assert np.array_equal(alone[0].field.g, first[1].field.g)
    assert len(list(tmp_path.glob("closed-*.npz"))) == 5  # 2 + leg 0 moved + 2 of the other profile


def test_a_chain_on_two_workers_is_the_chain_solved_in_order(coarse_fields, model, tmp_path):
    """closed_loop_legs(workers=2): each leg's system is prepared on one process while the next leg
    solves on the other; the fields are bitwise those of the chain solved in order, also when a
    leg in the middle comes from the cache (its neighbours then solve on either side of it)."""
    from srhc_pde.missions.fields import closed_loop_legs

    prof = load_profile(MESHES / "profiles" / "octoroach_slow.toml")
    f, g = coarse_fields["straight"], coarse_fields["left"]
    legs = [Leg(f, Pose(0.0, 0.0, 0.0)), Leg(g, Pose(200.0, 0.0, 0.0)), Leg(f, Pose(290.0, 90.0, 1.5707963)),
            Leg(f, Pose(290.0, 290.0, 1.5707963))]
    want = mission_success_fields(legs, prof, model)
    assert 0.05 < want[0].probability(np.zeros((1, 3)))[0] < 0.95  # the chain's goal data matter
    got = closed_loop_legs(legs, prof, model, tmp_path, workers=2)
    for again in (False, True):
        for a, b in zip(got, want):
            assert np.array_equal(a.field.g, b.g) and np.array_equal(a.field.omega_nodes, b.omega_nodes)
        if not again:  # only leg 2's entry kept: legs 3, then 1 and 0, solve around it
            keep = got[2].field.meta["cache_key"]
            for path in list(tmp_path.glob("closed-*.npz")):
                if keep not in path.name:
                    path.unlink()
            (kept,) = tmp_path.glob("closed-*.npz")
            inode = kept.stat().st_ino  # (loading touches an entry; storing replaces it with a new file)
            got = closed_loop_legs(legs, prof, model, tmp_path, workers=2)
    assert kept.stat().st_ino == inode  # loaded, not solved and stored again
    assert len(list(tmp_path.glob("closed-*.npz"))) == 4


def test_a_closed_loop_prepared_before_its_goal_data_is_the_same_field(coarse_fields, model, profile):
    """prepare_closed_loop assembles and sets up without the goal data; solve adds them (to b and
    the goal nodes only): the field of closed_loop_field, and solved once."""
    from srhc_pde.numerics.closedloop import prepare_closed_loop

    f = coarse_fields["left"]
    goal = lambda q: 0.3 + 0.5 * np.cos(q[:, 2]) ** 2  # noqa: E731 - varies over the goal
    problem = prepare_closed_loop(f, profile, model)
    got, want = problem.solve(goal), closed_loop_field(f, profile, model, goal_value=goal)
    assert np.array_equal(got.g, want.g)
    goal_nodes = np.repeat(f.labels.ravel() == GOAL, f.grid.n_theta)
    assert np.allclose(got.g.ravel()[goal_nodes], goal(f.grid.node_states(np.flatnonzero(goal_nodes))))
    for after in (lambda: problem.solve(1.0), lambda: problem.goal_states):
        with pytest.raises(ArgumentError, match="solved already"):
            after()


def test_legs_alone_on_two_workers_are_the_legs_solved_in_turn(coarse_fields, model, tmp_path):
    """closed_loop_legs(chained=False, workers=2) solves the distinct legs side by side: the same
    fields, bitwise, one per distinct field (legs of one field share it)."""
    from srhc_pde.missions.fields import closed_loop_legs

    prof = load_profile(MESHES / "profiles" / "octoroach_slow.toml")
    f, g = coarse_fields["straight"], coarse_fields["left"]
    legs = [Leg(f, Pose(0.0, 0.0, 0.0)), Leg(g, Pose(200.0, 0.0, 0.0)), Leg(f, Pose(290.0, 90.0, 1.5707963))]
    got = closed_loop_legs(legs, prof, model, tmp_path, chained=False, workers=2)
    for a, field in zip(got, (f, g, f)):
        assert np.array_equal(a.field.g, closed_loop_field(field, prof, model).g)
    assert got[0].field is got[2].field and len(list(tmp_path.glob("closed-*.npz"))) == 2
